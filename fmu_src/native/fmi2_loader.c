/* Native loader of an SSMM FMU (Linux): the FMU's binaries/linux64/<model>.so.
 *
 * pythonfmu's wrapper (shipped beside this file as libpythonfmu-export.so) embeds CPython but is
 * not linked against libpython, and every Python extension module it imports needs Python's
 * symbols in the global scope. FMI hosts open an FMU with RTLD_LOCAL, so in a host that is not
 * a Python process neither holds. This loader, at the first fmi2Instantiate,
 *   1. opens libpython with RTLD_GLOBAL unless the process already has Python (a Python host):
 *      $SSMM_LIBPYTHON, else the path recorded at build time (SSMM_LIBPYTHON below), else the
 *      library's soname on the system search path;
 *   2. opens the wrapper beside this file and forwards every fmi2 function to it;
 *   3. registers an atexit handler that calls the wrapper's finalizePythonInterpreter while its
 *      interpreter state is still alive. Without it, pythonfmu 0.7's ELF destructor resets a
 *      namespace-scope std::shared_ptr that the C++ static destructors (registered when the
 *      wrapper was loaded, so run after this handler) have already destroyed: a write to freed
 *      heap that glibc may abort on at exit ("corrupted double-linked list").
 * Every failure is logged through the host's FMI logger and on stderr, saying what to set.
 *
 * Fast path of fmi2GetReal / fmi2SetReal. The component the host holds is this loader's own
 * `instance`, which wraps the wrapper's. While the wrapper runs fmi2EnterInitializationMode or
 * fmi2ExitInitializationMode, the Python slave (fmu_src/_slave_base.py) calls
 * ssmm_fast_register with the buffer its Real variables live in: then a get or set of Real
 * variables the table marks readable (not an output waiting to be recomputed) or settable (an
 * input) reads or writes that buffer here, without entering Python; every other call, and
 * every call before the registration or after fmi2Reset, goes through pythonfmu as before.
 * Once its model is built the slave may also register compiled code (ssmm_native_register,
 * from ssmm_core/native_step.py): fmi2DoStep then runs the model's step without Python, and a
 * read of outputs waiting to be recomputed runs its compiled update; when either refuses
 * (nonzero: a non-finite input, say, with nothing changed), the call goes to Python, which does
 * the same work with the checks that say what is wrong.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef SSMM_LIBPYTHON
#define SSMM_LIBPYTHON ""   /* the build's Python had no shared libpython */
#endif
#ifndef SSMM_PYTHON_VERSION
#define SSMM_PYTHON_VERSION "3"
#endif
#define WRAPPER_FILE "libpythonfmu-export.so"

/* every function the wrapper exports, called through these pointers once it is loaded */
#define FMI2_WRAPPED(X) \
    X(fmi2SetDebugLogging) X(fmi2Instantiate) X(fmi2FreeInstance) X(fmi2SetupExperiment) \
    X(fmi2EnterInitializationMode) X(fmi2ExitInitializationMode) X(fmi2Terminate) X(fmi2Reset) \
    X(fmi2GetReal) X(fmi2GetInteger) X(fmi2GetBoolean) X(fmi2GetString) \
    X(fmi2SetReal) X(fmi2SetInteger) X(fmi2SetBoolean) X(fmi2SetString) \
    X(fmi2GetFMUstate) X(fmi2SetFMUstate) X(fmi2FreeFMUstate) X(fmi2SerializedFMUstateSize) \
    X(fmi2SerializeFMUstate) X(fmi2DeSerializeFMUstate) X(fmi2GetDirectionalDerivative) \
    X(fmi2SetRealInputDerivatives) X(fmi2GetRealOutputDerivatives) X(fmi2DoStep) X(fmi2CancelStep) \
    X(fmi2GetStatus) X(fmi2GetRealStatus) X(fmi2GetIntegerStatus) X(fmi2GetBooleanStatus) \
    X(fmi2GetStringStatus)

static struct {
#define POINTER(name) name##TYPE *name;
    FMI2_WRAPPED(POINTER)
#undef POINTER
    void (*finalize)(void);
} w;

/* what ssmm_fast_register publishes, per value reference: the Real's slot in `reals` and its mode */
enum { FAST_GET = 1, FAST_SET = 2, FAST_MARKS_STALE = 4, FAST_LAZY = 8 };
typedef struct {
    double *reals;        /* the values of the Real variables (and Integer ones, as doubles: not served here) */
    const int32_t *slot;  /* value reference -> slot in reals */
    const uint8_t *mode;  /* value reference -> FAST_* bits */
    int32_t *stale;       /* nonzero: the FAST_LAZY outputs wait for Python to recompute them */
    size_t n_vr;          /* value references 0 .. n_vr - 1 are in the table */
} fast_table;

/* a compiled step and output update of the model (ssmm_core/native_step.py): 0 done, nonzero
 * refused with nothing changed (then the call goes through Python, which says why) */
typedef int32_t (*native_step_fn)(int64_t *ctx, double t, double h);
typedef int32_t (*native_refresh_fn)(int64_t *ctx);
typedef struct {
    native_step_fn step;        /* fmi2DoStep, or NULL */
    native_refresh_fn refresh;  /* recomputes the FAST_LAZY outputs, or NULL */
    int64_t *ctx;               /* the caller-owned context both take */
} native_model;

typedef struct {
    fmi2Component inner;  /* the wrapper's component */
    fast_table fast;      /* fast.reals == NULL: no fast path */
    native_model native;  /* native.ctx == NULL: none */
} instance;

/* the instance whose Python slave may register now (set around the calls that may register) */
static __thread instance *registering;

/* Called by the Python slave (through ctypes) while this loader forwards a call that may
 * register; returns 1 if the table was taken. The buffers stay owned by the slave, which keeps
 * them alive (and in place) until fmi2Reset or fmi2FreeInstance. */
int ssmm_fast_register(double *reals, const int32_t *slot, const uint8_t *mode, int32_t *stale,
                       size_t n_vr)
{
    if (!registering || !reals || !slot || !mode || !stale) return 0;
    registering->fast = (fast_table){reals, slot, mode, stale, n_vr};
    return 1;
}

/* Called by the Python slave once its model is built (during fmi2ExitInitializationMode);
 * returns 1 if taken. ctx stays owned (alive, in place, up to date) by the slave. */
int ssmm_native_register(native_step_fn step, native_refresh_fn refresh, int64_t *ctx)
{
    if (!registering || !registering->fast.reals || !ctx) return 0;
    registering->native = (native_model){step, refresh, ctx};
    return 1;
}

static int fast_get(const instance *c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{
    const fast_table *f = &c->fast;
    if (!f->reals) return 0;
    for (size_t k = 0; k < n; k++) {
        if (vr[k] >= f->n_vr) return 0;
        const uint8_t m = f->mode[vr[k]];
        if (!(m & FAST_GET)) return 0;
        if ((m & FAST_LAZY) && *f->stale) {  /* recompute them natively, or ask Python */
            if (!c->native.refresh || c->native.refresh(c->native.ctx) != 0) return 0;
            *f->stale = 0;
        }
        v[k] = f->reals[f->slot[vr[k]]];
    }
    return 1;
}

static int fast_set(const instance *c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[])
{
    const fast_table *f = &c->fast;
    if (!f->reals) return 0;
    int marks = 0;
    for (size_t k = 0; k < n; k++) {  /* all or nothing: Python names a variable it refuses */
        if (vr[k] >= f->n_vr || !(f->mode[vr[k]] & FAST_SET)) return 0;
        marks |= f->mode[vr[k]] & FAST_MARKS_STALE;
    }
    for (size_t k = 0; k < n; k++) f->reals[f->slot[vr[k]]] = v[k];
    if (marks) *f->stale = 1;
    return 1;
}

static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
static int loaded;

static void report(const fmi2CallbackFunctions *f, fmi2String instance, const char *fmt, ...)
{
    char msg[4096], escaped[8192];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    fprintf(stderr, "%s: %s\n", instance ? instance : "SSMM FMU", msg);
    fflush(stderr);
    if (f && f->logger) {  /* the message is a printf format for the host: escape '%' */
        size_t j = 0;
        for (size_t i = 0; msg[i] && j < sizeof escaped - 2; i++) {
            if (msg[i] == '%') escaped[j++] = '%';
            escaped[j++] = msg[i];
        }
        escaped[j] = '\0';
        f->logger(f->componentEnvironment, instance, fmi2Error, "logStatusError", escaped);
    }
}

static void finalize_python(void)
{
    if (w.finalize) w.finalize();
}

static int python_in_process(void)
{
    return dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL;
}

static int open_libpython(const fmi2CallbackFunctions *f, fmi2String instance)
{
    const char *chosen = getenv("SSMM_LIBPYTHON");
    const char *recorded = SSMM_LIBPYTHON;
    if (chosen && *chosen) {
        if (dlopen(chosen, RTLD_NOW | RTLD_GLOBAL)) return 1;
        report(f, instance, "cannot load libpython from SSMM_LIBPYTHON=%s: %s", chosen, dlerror());
        return 0;
    }
    char first_error[1024] = "no libpython was recorded at build time";
    if (*recorded) {
        if (dlopen(recorded, RTLD_NOW | RTLD_GLOBAL)) return 1;
        snprintf(first_error, sizeof first_error, "%s", dlerror());
        const char *soname = strrchr(recorded, '/');  /* the same library elsewhere on this machine */
        if (soname && dlopen(soname + 1, RTLD_NOW | RTLD_GLOBAL)) return 1;
    }
    report(f, instance, "this FMU runs its model in Python " SSMM_PYTHON_VERSION " and cannot load "
           "libpython (%s). Set SSMM_LIBPYTHON to the full path of libpython" SSMM_PYTHON_VERSION
           ".so.1.0 of a Python " SSMM_PYTHON_VERSION " that has numpy, scipy, numba and pythonfmu "
           "installed (python -c \"import sysconfig; print(sysconfig.get_config_var('LIBDIR'))\" "
           "prints its folder)", first_error);
    return 0;
}

static int open_wrapper(const fmi2CallbackFunctions *f, fmi2String instance)
{
    Dl_info self;
    char path[4096];
    if (!dladdr((void *)&open_wrapper, &self) || !self.dli_fname) {
        report(f, instance, "cannot find the FMU's binaries folder (dladdr failed)");
        return 0;
    }
    const char *slash = strrchr(self.dli_fname, '/');
    int dir_len = slash ? (int)(slash - self.dli_fname) : 1;
    snprintf(path, sizeof path, "%.*s/%s", dir_len, slash ? self.dli_fname : ".", WRAPPER_FILE);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        report(f, instance, "cannot load pythonfmu's wrapper %s: %s", path, dlerror());
        return 0;
    }
#define RESOLVE(name) \
    if (!(w.name = (name##TYPE *)dlsym(lib, #name))) { \
        report(f, instance, "%s lacks %s", path, #name); return 0; }
    FMI2_WRAPPED(RESOLVE)
#undef RESOLVE
    w.finalize = (void (*)(void))dlsym(lib, "finalizePythonInterpreter");
    atexit(finalize_python);  /* registered after the wrapper's static destructors: runs first */
    return 1;
}

static int ensure_loaded(const fmi2CallbackFunctions *f, fmi2String instance)
{
    pthread_mutex_lock(&load_lock);
    if (!loaded)
        loaded = (python_in_process() || open_libpython(f, instance)) && open_wrapper(f, instance);
    pthread_mutex_unlock(&load_lock);
    return loaded;
}

/* ---- the FMI 2.0 API --------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    if (!ensure_loaded(functions, instanceName)) return NULL;
    instance *c = calloc(1, sizeof *c);
    if (!c) {
        report(functions, instanceName, "out of memory");
        return NULL;
    }
    c->inner = w.fmi2Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, functions,
                                 visible, loggingOn);
    if (!c->inner) {
        free(c);
        return NULL;
    }
    return c;
}

void fmi2FreeInstance(fmi2Component c)
{
    if (!c) return;
    if (loaded) w.fmi2FreeInstance(((instance *)c)->inner);
    free(c);
}

/* the calls during which the Python slave may register its buffers (a reset drops them: the
 * wrapper builds a new Python slave) */
#define REGISTERING(name) \
    fmi2Status name(fmi2Component c) { \
        if (!c || !loaded) return fmi2Error; \
        instance *i = c; \
        registering = i; \
        fmi2Status s = w.name(i->inner); \
        registering = NULL; \
        return s; }
REGISTERING(fmi2EnterInitializationMode)
REGISTERING(fmi2ExitInitializationMode)
#undef REGISTERING

fmi2Status fmi2Reset(fmi2Component c)
{
    if (!c || !loaded) return fmi2Error;
    instance *i = c;
    i->fast = (fast_table){0};
    i->native = (native_model){0};
    return w.fmi2Reset(i->inner);
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    if (!c || !loaded) return fmi2Error;
    instance *i = c;
    i->native = (native_model){0};  /* the slave releases its model: only the values remain */
    return w.fmi2Terminate(i->inner);
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{
    if (!c || !loaded) return fmi2Error;
    if (fast_get(c, vr, n, v)) return fmi2OK;
    return w.fmi2GetReal(((instance *)c)->inner, vr, n, v);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[])
{
    if (!c || !loaded) return fmi2Error;
    if (fast_set(c, vr, n, v)) return fmi2OK;
    return w.fmi2SetReal(((instance *)c)->inner, vr, n, v);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{
    if (!c || !loaded) return fmi2Error;
    instance *i = c;
    if (i->native.step && i->native.step(i->native.ctx, t, h) == 0) return fmi2OK;
    return w.fmi2DoStep(i->inner, t, h, noSetPrior);
}

/* Every other function takes a component, which exists only once the wrapper is loaded. */
#define FORWARD(name, params, args) \
    fmi2Status name params { \
        if (!c || !loaded) return fmi2Error; \
        fmi2Component inner = ((instance *)c)->inner; \
        return w.name args; }

FORWARD(fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]), (inner, on, n, cat))
FORWARD(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start,
                              fmi2Boolean stopDef, fmi2Real stop), (inner, tolDef, tol, start, stopDef, stop))
FORWARD(fmi2GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]), (inner, vr, n, v))
FORWARD(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]), (inner, vr, n, v))
FORWARD(fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]), (inner, vr, n, v))
FORWARD(fmi2SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]), (inner, vr, n, v))
FORWARD(fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]), (inner, vr, n, v))
FORWARD(fmi2SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]), (inner, vr, n, v))
FORWARD(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (inner, s))
FORWARD(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (inner, s))
FORWARD(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (inner, s))
FORWARD(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *size), (inner, s, size))
FORWARD(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size), (inner, s, b, size))
FORWARD(fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s), (inner, b, size, s))
FORWARD(fmi2GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                       const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                       fmi2Real dz[]), (inner, u, nu, z, nz, dv, dz))
FORWARD(fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                      const fmi2Integer order[], const fmi2Real v[]), (inner, vr, n, order, v))
FORWARD(fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], fmi2Real v[]), (inner, vr, n, order, v))
FORWARD(fmi2CancelStep, (fmi2Component c), (inner))
FORWARD(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), (inner, k, v))
FORWARD(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), (inner, k, v))
FORWARD(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (inner, k, v))
FORWARD(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (inner, k, v))
FORWARD(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (inner, k, v))
