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
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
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
    return w.fmi2Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, functions,
                             visible, loggingOn);
}

void fmi2FreeInstance(fmi2Component c)
{
    if (c && loaded) w.fmi2FreeInstance(c);
}

/* Every other function takes a component, which exists only once the wrapper is loaded. */
#define FORWARD(name, params, args) \
    fmi2Status name params { return loaded ? w.name args : fmi2Error; }

FORWARD(fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]), (c, on, n, cat))
FORWARD(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start,
                              fmi2Boolean stopDef, fmi2Real stop), (c, tolDef, tol, start, stopDef, stop))
FORWARD(fmi2EnterInitializationMode, (fmi2Component c), (c))
FORWARD(fmi2ExitInitializationMode, (fmi2Component c), (c))
FORWARD(fmi2Terminate, (fmi2Component c), (c))
FORWARD(fmi2Reset, (fmi2Component c), (c))
FORWARD(fmi2GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]), (c, vr, n, v))
FORWARD(fmi2GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]), (c, vr, n, v))
FORWARD(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]), (c, vr, n, v))
FORWARD(fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]), (c, vr, n, v))
FORWARD(fmi2SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]), (c, vr, n, v))
FORWARD(fmi2SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]), (c, vr, n, v))
FORWARD(fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]), (c, vr, n, v))
FORWARD(fmi2SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]), (c, vr, n, v))
FORWARD(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))
FORWARD(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))
FORWARD(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))
FORWARD(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *size), (c, s, size))
FORWARD(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size), (c, s, b, size))
FORWARD(fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s), (c, b, size, s))
FORWARD(fmi2GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                       const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                       fmi2Real dz[]), (c, u, nu, z, nz, dv, dz))
FORWARD(fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                      const fmi2Integer order[], const fmi2Real v[]), (c, vr, n, order, v))
FORWARD(fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], fmi2Real v[]), (c, vr, n, order, v))
FORWARD(fmi2DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior), (c, t, h, noSetPrior))
FORWARD(fmi2CancelStep, (fmi2Component c), (c))
FORWARD(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), (c, k, v))
FORWARD(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), (c, k, v))
FORWARD(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (c, k, v))
FORWARD(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (c, k, v))
FORWARD(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (c, k, v))
