/* Native loader of an SSMM FMU (Linux): the FMU's binaries/linux64/<model>.so.
 *
 * pythonfmu's wrapper (shipped beside this file as libpythonfmu-export.so) embeds CPython but is
 * not linked against libpython, and every Python extension module it imports needs Python's
 * symbols in the global scope. FMI hosts open an FMU with RTLD_LOCAL, so in a host that is not
 * a Python process neither holds. This loader, at the first fmi2Instantiate,
 *   1. unless the process already has Python (a Python host), chooses a Python (resolve_python
 *      below: $SSMM_LIBPYTHON, the build's Python if it still exists, a python3.X on PATH),
 *      opens its libpython with RTLD_GLOBAL and starts the interpreter with its home set
 *      (start_python), so the standard library always matches the libpython;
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
 * every call before the registration or after fmi2Reset, goes through pythonfmu as before. An
 * input with a declared range (FAST_RANGED, bounds from ssmm_fast_ranges) is written here only
 * when the value lies in it; otherwise the call goes to Python, which refuses it with fmi2Error,
 * naming the variable and its range, and nothing is set. Once its model is built the slave may also register compiled code (ssmm_native_register,
 * from ssmm_core/components/native_step.py): fmi2DoStep then runs the model's step without Python, and a
 * read of outputs waiting to be recomputed runs its compiled update; when either refuses
 * (nonzero: a non-finite input, say, with nothing changed), the call goes to Python, which does
 * the same work with the checks that say what is wrong.
 *
 * Calls no FMU may crash or hang on (docs/fmu-guide.md, "Calls refused"). Every call first looks
 * its component up in a registry of live instances (below): a freed or unknown pointer is
 * compared, never dereferenced, and the call returns fmi2Error; a second fmi2FreeInstance is
 * ignored, with a line on stderr. Each instance tracks the FMI 2.0 co-simulation state machine
 * (instantiated, initialization mode, initialized, terminated): a call outside the states that
 * allow it (fmi2DoStep before fmi2ExitInitializationMode or after fmi2Terminate, a set after
 * fmi2Terminate, ...) returns fmi2Error with one line through the host's logger, and changes
 * nothing. fmi2DoStep also refuses a communication point that is not the FMU's current time (the
 * end of the last step, or the time of a restored FMU state: FMI 2.0 section 4.2.2) and a
 * step longer than the slave's bound (ssmm_step_bound: the plant and the drivetrain sub-step,
 * so a huge step would block the host for hours). The Python slave refuses what only it can
 * judge (a fixed parameter set once initialised) through ssmm_refuse: the call returns fmi2Error.
 */
#define _GNU_SOURCE
#ifdef SSMM_HAVE_PYTHON_H
#define PY_SSIZE_T_CLEAN
#include <Python.h>  /* types and the PyConfig layout only: every call goes through dlsym */
#endif
#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "fmi2Functions.h"

#ifndef SSMM_LIBPYTHON
#define SSMM_LIBPYTHON ""   /* the build's Python had no shared libpython */
#endif
#ifndef SSMM_PYTHON_VERSION
#define SSMM_PYTHON_VERSION "3"
#endif
#ifndef SSMM_PYTHON_HOME
#define SSMM_PYTHON_HOME ""        /* the build's Python's base prefix (its standard library) */
#endif
#ifndef SSMM_PYTHON_EXECUTABLE
#define SSMM_PYTHON_EXECUTABLE ""  /* the build's Python: its environment exists while this does */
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

/* what ssmm_fast_register publishes, per value reference: the Real's slot in `reals` and its mode;
 * FAST_RANGED: a set must lie in [lo, hi] of ssmm_fast_ranges (else Python refuses it, naming it) */
enum { FAST_GET = 1, FAST_SET = 2, FAST_MARKS_STALE = 4, FAST_LAZY = 8, FAST_RANGED = 16 };
typedef struct {
    double *reals;        /* the values of the Real variables (and Integer ones, as doubles: not served here) */
    const int32_t *slot;  /* value reference -> slot in reals */
    const uint8_t *mode;  /* value reference -> FAST_* bits */
    int32_t *stale;       /* nonzero: the FAST_LAZY outputs wait for Python to recompute them */
    size_t n_vr;          /* value references 0 .. n_vr - 1 are in the table */
    const double *lo, *hi;  /* value reference -> the closed range a FAST_RANGED set admits, or NULL */
} fast_table;

/* a compiled step and output update of the model (ssmm_core/components/native_step.py): 0 done, nonzero
 * refused with nothing changed (then the call goes through Python, which says why) */
typedef int32_t (*native_step_fn)(int64_t *ctx, double t, double h);
typedef int32_t (*native_refresh_fn)(int64_t *ctx);
typedef struct {
    native_step_fn step;        /* fmi2DoStep, or NULL */
    native_refresh_fn refresh;  /* recomputes the FAST_LAZY outputs, or NULL */
    int64_t *ctx;               /* the caller-owned context both take */
} native_model;

/* the FMI 2.0 co-simulation states a call may be made in (FMI 2.0 section 4.2.4), as bits */
typedef enum { INSTANTIATED, INITIALIZATION_MODE, INITIALIZED, TERMINATED } phase;
static const char *const PHASE_NAME[] = {"instantiated (fmi2EnterInitializationMode not called yet)",
                                         "in initialization mode (fmi2ExitInitializationMode not called yet)",
                                         "initialized", "terminated (fmi2Terminate was called)"};
#define IN(p) (1u << (p))

typedef struct {
    fmi2Component inner;  /* the wrapper's component */
    fast_table fast;      /* fast.reals == NULL: no fast path */
    native_model native;  /* native.ctx == NULL: none */
    phase phase;          /* where the instance is in the state machine; a refused call leaves it */
    double time;          /* the FMU's current time (s), where the next fmi2DoStep starts; NaN: not known yet */
    double max_step;      /* the largest communication step a call may take (s; ssmm_step_bound) */
    char max_step_why[160];
    int refused;          /* the slave refused the call being forwarded (ssmm_refuse): fmi2Error */
    fmi2CallbackFunctions callbacks;  /* the host's (copied): the logger of this loader's messages */
    char name[160];
} instance;

/* the instance whose call is being forwarded to the Python slave (set around each forwarded call):
 * the one the slave's ssmm_* calls below act on */
static __thread instance *calling;

/* Called by the Python slave (through ctypes) while this loader forwards a call (it does so in
 * fmi2EnterInitializationMode and fmi2ExitInitializationMode); returns 1 if the table was taken.
 * The buffers stay owned by the slave, which keeps them alive (and in place) until fmi2Reset or
 * fmi2FreeInstance. */
int ssmm_fast_register(double *reals, const int32_t *slot, const uint8_t *mode, int32_t *stale,
                       size_t n_vr)
{
    if (!calling || !reals || !slot || !mode || !stale) return 0;
    calling->fast = (fast_table){reals, slot, mode, stale, n_vr, NULL, NULL};
    return 1;
}

/* Called by the Python slave right after ssmm_fast_register: per value reference, the closed
 * range [lo, hi] a FAST_RANGED input admits (an open end already moved one float64 inside, so
 * NaN and every value outside fail `lo <= v && v <= hi`). Owned and kept alive by the slave. */
int ssmm_fast_ranges(const double *lo, const double *hi)
{
    if (!calling || !calling->fast.reals || !lo || !hi) return 0;
    calling->fast.lo = lo;
    calling->fast.hi = hi;
    return 1;
}

/* Called by the Python slave once its model is built (during fmi2ExitInitializationMode);
 * returns 1 if taken. ctx stays owned (alive, in place, up to date) by the slave. */
int ssmm_native_register(native_step_fn step, native_refresh_fn refresh, int64_t *ctx)
{
    if (!calling || !calling->fast.reals || !ctx) return 0;
    calling->native = (native_model){step, refresh, ctx};
    return 1;
}

/* Called by the Python slave when it refuses the call being forwarded (it has logged why): the
 * call returns fmi2Error (pythonfmu 0.7 has no way to say so itself). */
void ssmm_refuse(void)
{
    if (calling) calling->refused = 1;
}

/* Called by the Python slave at fmi2ExitInitializationMode: fmi2DoStep refuses a communication
 * step longer than max_step (s); `why` says where the bound comes from. Returns 1 if taken. */
int ssmm_step_bound(double max_step, const char *why)
{
    if (!calling || !(max_step > 0)) return 0;
    calling->max_step = max_step;
    snprintf(calling->max_step_why, sizeof calling->max_step_why, "%s", why ? why : "");
    return 1;
}

/* The FMU's current time, for the Python slave's FMU state (NaN outside a forwarded call). */
double ssmm_time(void)
{
    return calling ? calling->time : NAN;
}

/* Called by the Python slave when it restores an FMU state (fmi2SetFMUstate): its time. */
int ssmm_set_time(double t)
{
    if (!calling) return 0;
    calling->time = t;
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
        if ((f->mode[vr[k]] & FAST_RANGED) && !(f->lo && f->lo[vr[k]] <= v[k] && v[k] <= f->hi[vr[k]])) return 0;
        marks |= f->mode[vr[k]] & FAST_MARKS_STALE;
    }
    for (size_t k = 0; k < n; k++) f->reals[f->slot[vr[k]]] = v[k];
    if (marks) *f->stale = 1;
    return 1;
}

static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
static int loaded;

/* msg to the host's FMI logger (status fmi2Error), else (or also: to_stderr) on stderr */
static void log_error(const fmi2CallbackFunctions *f, fmi2String instance, int to_stderr, const char *msg)
{
    char escaped[8192];
    if (to_stderr || !f || !f->logger) {
        fprintf(stderr, "%s: %s\n", instance ? instance : "SSMM FMU", msg);
        fflush(stderr);
    }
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

/* a failure to load: on stderr and through the host's logger */
static void report(const fmi2CallbackFunctions *f, fmi2String instance, const char *fmt, ...)
{
    char msg[4096];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    log_error(f, instance, 1, msg);
}

/* a call refused: one line through the instance's logger (stderr without one); fmi2Error */
static fmi2Status refuse(const instance *i, const char *fmt, ...)
{
    char msg[4096];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    log_error(&i->callbacks, i->name, 0, msg);
    return fmi2Error;
}

static void finalize_python(void)
{
    if (w.finalize) w.finalize();
}

static int python_in_process(void)
{
    return dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL;
}

/* ---- which Python: resolved before the interpreter starts ----------------------------------
 * In order: $SSMM_LIBPYTHON (home: $SSMM_PYTHONHOME, else found above the library); the build's
 * Python recorded in the loader (SSMM_PYTHON_EXECUTABLE, SSMM_LIBPYTHON, SSMM_PYTHON_HOME) if its
 * executable and libpython still exist; the first python3.X (then python3) on the host's PATH of
 * the FMU's Python version whose environment has numpy, scipy and numba (asked for its libpython,
 * home and site-packages). What was chosen and why is published to the Python side
 * (ssmm_loader_resolution, read by fmu_src/_fmu_bundle.py, which logs it through the FMI logger). */
#define PATH_MAX_ 4096
static struct {
    const char *how;                 /* "python-host", "SSMM_LIBPYTHON", "recorded", "PATH" */
    char executable[PATH_MAX_];
    char libpython[PATH_MAX_];
    char home[PATH_MAX_];            /* the installation holding the standard library */
    char site_packages[4 * PATH_MAX_];  /* the chosen Python's, ':'-separated ("PATH" only) */
    char tried[4 * PATH_MAX_];       /* candidates refused, and why */
} chosen = {"python-host"};
static char resolution_json[16 * PATH_MAX_];

static int exists(const char *path) { return path && *path && access(path, F_OK) == 0; }

static void note_tried(const char *fmt, ...)
{
    size_t used = strlen(chosen.tried);
    if (used + 3 >= sizeof chosen.tried) return;
    if (used) { strcat(chosen.tried, "; "); used += 2; }
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(chosen.tried + used, sizeof chosen.tried - used, fmt, ap);
    va_end(ap);
}

/* The installation above libpython that holds lib/python3.X/os.py (up to three levels up). */
static void home_above(const char *libpython, char *home, size_t n)
{
    char dir[PATH_MAX_], probe[PATH_MAX_ + 64];
    snprintf(dir, sizeof dir, "%s", libpython);
    for (int up = 0; up < 4; up++) {
        char *slash = strrchr(dir, '/');
        if (!slash || slash == dir) return;
        *slash = '\0';
        snprintf(probe, sizeof probe, "%s/lib/python" SSMM_PYTHON_VERSION "/os.py", dir);
        if (exists(probe)) { snprintf(home, n, "%s", dir); return; }
    }
}

/* What a candidate Python says of itself, one line each: version, libpython, base prefix,
 * site-packages (':'-separated), missing requirements (','-separated). No single quotes. */
static const char PROBE[] =
    "import importlib.util as u, os, site, sys, sysconfig as c\n"
    "v = c.get_config_var\n"
    "n = v(\"INSTSONAME\") or v(\"LDLIBRARY\") or \"\"\n"
    "lib = [os.path.join(d, n) for d in (v(\"LIBDIR\"), sys.base_prefix + \"/lib\")\n"
    "       if v(\"Py_ENABLE_SHARED\") and d and n and os.path.isfile(os.path.join(d, n))]\n"
    "sp = site.getsitepackages() + ([site.getusersitepackages()] if site.ENABLE_USER_SITE else [])\n"
    "print(\"%d.%d\" % sys.version_info[:2]); print(lib[0] if lib else \"\"); print(sys.base_prefix)\n"
    "print(os.pathsep.join(sp)); print(sys.executable)\n"
    "print(\",\".join(m for m in (\"numpy\", \"scipy\", \"numba\") if u.find_spec(m) is None))\n";

/* Run `exe -c PROBE`, its stdout into out; 1 if it exited 0. */
static int ask_python(const char *exe, char *out, size_t n)
{
    int fd[2];
    if (pipe(fd) != 0) return 0;
    pid_t pid = fork();
    if (pid < 0) { close(fd[0]); close(fd[1]); return 0; }
    if (pid == 0) {  /* only async-signal-safe calls until exec */
        int null = open("/dev/null", O_RDWR);
        dup2(fd[1], 1);
        if (null >= 0) { dup2(null, 0); dup2(null, 2); }
        close(fd[0]);
        char *argv[] = {(char *)exe, "-c", (char *)PROBE, NULL};
        execv(exe, argv);
        _exit(127);
    }
    close(fd[1]);
    size_t used = 0;
    ssize_t got;
    while (used + 1 < n && (got = read(fd[0], out + used, n - 1 - used)) > 0) used += (size_t)got;
    out[used] = '\0';
    close(fd[0]);
    int status = 0;
    while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {}
    return WIFEXITED(status) && WEXITSTATUS(status) == 0;
}

static int take_candidate(const char *exe)
{
    char out[8 * PATH_MAX_];
    if (!ask_python(exe, out, sizeof out)) { note_tried("%s: did not run", exe); return 0; }
    char *line[6] = {0};
    char *cursor = out;
    for (int k = 0; k < 6; k++) {
        line[k] = cursor;
        char *nl = cursor ? strchr(cursor, '\n') : NULL;
        if (!nl) { cursor = NULL; if (k < 5) line[k + 1] = NULL; break; }
        *nl = '\0';
        cursor = nl + 1;
    }
    for (int k = 0; k < 6; k++) if (!line[k]) { note_tried("%s: unreadable answer", exe); return 0; }
    if (strcmp(line[0], SSMM_PYTHON_VERSION) != 0) {
        note_tried("%s: Python %s, not " SSMM_PYTHON_VERSION, exe, line[0]);
        return 0;
    }
    if (!*line[1]) { note_tried("%s: no shared libpython", exe); return 0; }
    if (*line[5]) { note_tried("%s: lacks %s", exe, line[5]); return 0; }
    snprintf(chosen.libpython, sizeof chosen.libpython, "%s", line[1]);
    snprintf(chosen.home, sizeof chosen.home, "%s", line[2]);
    snprintf(chosen.site_packages, sizeof chosen.site_packages, "%s", line[3]);
    snprintf(chosen.executable, sizeof chosen.executable, "%s", *line[4] ? line[4] : exe);
    chosen.how = "PATH";
    return 1;
}

static int search_path(void)
{
    const char *path = getenv("PATH");
    if (!path || !*path) { note_tried("PATH is empty"); return 0; }
    const char *names[] = {"python" SSMM_PYTHON_VERSION, "python3"};
    for (int k = 0; k < 2; k++) {
        for (const char *dir = path; *dir;) {
            const char *colon = strchr(dir, ':');
            size_t len = colon ? (size_t)(colon - dir) : strlen(dir);
            char exe[PATH_MAX_];
            snprintf(exe, sizeof exe, "%.*s/%s", (int)len, len ? dir : ".", names[k]);
            if (access(exe, X_OK) == 0 && take_candidate(exe)) return 1;
            dir += len + (colon ? 1 : 0);
        }
    }
    return 0;
}

static int resolve_python(void)
{
    const char *lib = getenv("SSMM_LIBPYTHON"), *home = getenv("SSMM_PYTHONHOME");
    if (lib && *lib) {
        chosen.how = "SSMM_LIBPYTHON";
        snprintf(chosen.libpython, sizeof chosen.libpython, "%s", lib);
        if (home && *home) snprintf(chosen.home, sizeof chosen.home, "%s", home);
        else home_above(lib, chosen.home, sizeof chosen.home);
        return 1;
    }
    if (exists(SSMM_PYTHON_EXECUTABLE) && exists(SSMM_LIBPYTHON)) {
        chosen.how = "recorded";
        snprintf(chosen.executable, sizeof chosen.executable, "%s", SSMM_PYTHON_EXECUTABLE);
        snprintf(chosen.libpython, sizeof chosen.libpython, "%s", SSMM_LIBPYTHON);
        snprintf(chosen.home, sizeof chosen.home, "%s", SSMM_PYTHON_HOME);
        if (home && *home) snprintf(chosen.home, sizeof chosen.home, "%s", home);
        return 1;
    }
    note_tried("the build's Python %s: %s", *SSMM_PYTHON_EXECUTABLE ? SSMM_PYTHON_EXECUTABLE : "(none "
               "recorded)", exists(SSMM_PYTHON_EXECUTABLE) ? "its libpython " SSMM_LIBPYTHON " is gone" : "gone");
    return search_path();
}

static void json_string(char **out, char *end, const char *key, const char *value, int last)
{
    *out += snprintf(*out, (size_t)(end - *out), "\"%s\": \"", key);
    for (const char *c = value; *c && *out < end - 8; c++) {
        if (*c == '"' || *c == '\\') *(*out)++ = '\\';
        if ((unsigned char)*c < 0x20) { *out += snprintf(*out, (size_t)(end - *out), "\\u%04x", *c); continue; }
        *(*out)++ = *c;
    }
    *out += snprintf(*out, (size_t)(end - *out), "\"%s", last ? "}" : ", ");
}

/* JSON: how the loader chose the Python this process runs the FMU in (read by _fmu_bundle). */
const char *ssmm_loader_resolution(void)
{
    char *out = resolution_json, *end = resolution_json + sizeof resolution_json;
    out += snprintf(out, (size_t)(end - out), "{");
    json_string(&out, end, "how", chosen.how, 0);
    json_string(&out, end, "executable", chosen.executable, 0);
    json_string(&out, end, "libpython", chosen.libpython, 0);
    json_string(&out, end, "home", chosen.home, 0);
    json_string(&out, end, "site_packages", chosen.site_packages, 0);
    json_string(&out, end, "tried", chosen.tried, 1);
    return resolution_json;
}

/* Start the interpreter with its home set, so the standard library and lib-dynload come from
 * the installation of the libpython loaded, whatever python3 the host's PATH leads to (CPython
 * otherwise derives its home from PATH). PyConfig.home, not PYTHONHOME: it applies to this
 * embedded interpreter only, not to the host's environment and its child processes. pythonfmu's
 * wrapper then finds Python initialised and uses it as it is. */
static int start_python(void *lib, const fmi2CallbackFunctions *f, fmi2String instance)
{
    if (!*chosen.home) return 1;  /* unknown: pythonfmu's Py_Initialize computes it */
#ifdef SSMM_HAVE_PYTHON_H
    void (*init_config)(PyConfig *) = (void (*)(PyConfig *))dlsym(lib, "PyConfig_InitPythonConfig");
    PyStatus (*set_string)(PyConfig *, wchar_t **, const char *) =
        (PyStatus (*)(PyConfig *, wchar_t **, const char *))dlsym(lib, "PyConfig_SetBytesString");
    PyStatus (*initialize)(const PyConfig *) = (PyStatus (*)(const PyConfig *))dlsym(lib, "Py_InitializeFromConfig");
    void (*clear)(PyConfig *) = (void (*)(PyConfig *))dlsym(lib, "PyConfig_Clear");
    int (*failed)(PyStatus) = (int (*)(PyStatus))dlsym(lib, "PyStatus_Exception");
    void *(*save_thread)(void) = (void *(*)(void))dlsym(lib, "PyEval_SaveThread");
    if (!init_config || !set_string || !initialize || !clear || !failed || !save_thread) {
        report(f, instance, "%s lacks the PyConfig API of Python " SSMM_PYTHON_VERSION, chosen.libpython);
        return 0;
    }
    PyConfig config;
    init_config(&config);
    config.install_signal_handlers = 0;  /* SIGINT and friends stay the host's */
    config.parse_argv = 0;
    PyStatus status = set_string(&config, &config.home, chosen.home);
    if (!failed(status)) status = initialize(&config);
    clear(&config);
    if (failed(status)) {
        report(f, instance, "Python " SSMM_PYTHON_VERSION " (home %s) failed to start: %s", chosen.home,
               status.err_msg ? status.err_msg : "unknown error");
        return 0;
    }
    save_thread();  /* release the GIL: pythonfmu takes it per call (PyGILState_Ensure) */
#else  /* built without Python.h: the pre-3.8 API, deprecated but present */
    void (*set_home)(const wchar_t *) = (void (*)(const wchar_t *))dlsym(lib, "Py_SetPythonHome");
    wchar_t *(*decode)(const char *, size_t *) = (wchar_t *(*)(const char *, size_t *))dlsym(lib, "Py_DecodeLocale");
    if (set_home && decode) set_home(decode(chosen.home, NULL));
#endif
    return 1;
}

static int open_libpython(const fmi2CallbackFunctions *f, fmi2String instance)
{
    if (!resolve_python()) {
        report(f, instance, "this FMU runs its model in Python " SSMM_PYTHON_VERSION " with numpy, scipy "
               "and numba, and found none: %s. Install them into a Python " SSMM_PYTHON_VERSION " on PATH "
               "('pythonfmu deploy -f <fmu>' or pip), or set SSMM_LIBPYTHON to the full path of its "
               "libpython" SSMM_PYTHON_VERSION ".so.1.0 (python -c \"import sysconfig; "
               "print(sysconfig.get_config_var('LIBDIR'))\" prints its folder) and SSMM_FMU_SITE_PACKAGES "
               "to its site-packages folder(s)", chosen.tried);
        return 0;
    }
    void *lib = dlopen(chosen.libpython, RTLD_NOW | RTLD_GLOBAL);
    if (!lib) {
        const int by_variable = strcmp(chosen.how, "SSMM_LIBPYTHON") == 0;
        report(f, instance, "cannot load libpython from %s%s: %s. Set SSMM_LIBPYTHON to the full path "
               "of libpython" SSMM_PYTHON_VERSION ".so.1.0 of a Python " SSMM_PYTHON_VERSION " that has "
               "numpy, scipy and numba", by_variable ? "SSMM_LIBPYTHON=" : "", chosen.libpython, dlerror());
        return 0;
    }
    return start_python(lib, f, instance);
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

/* ---- the registry of live instances ---------------------------------------------------------
 * A host holds this loader's `instance` pointers. Every call looks its pointer up among the live
 * ones before touching it: a freed or unknown pointer is compared, never dereferenced, and the
 * call refused (a second fmi2FreeInstance is ignored), with a line on stderr (the host's logger
 * belongs to an instance that is gone). The last FREED_KEPT freed instances stay allocated, so
 * that a new instance does not get a freed one's address and a late call with it is recognised
 * as a call on a freed instance (an older address may have been reused by then). */
#define FREED_KEPT 1024
static pthread_mutex_t registry_lock = PTHREAD_MUTEX_INITIALIZER;
static instance **live;
static size_t n_live, live_capacity;
static instance *freed[FREED_KEPT];
static size_t n_freed;  /* freed[n_freed % FREED_KEPT] is the next to reuse */

static int enlist(instance *i)
{
    int ok = 1;
    pthread_mutex_lock(&registry_lock);
    if (n_live == live_capacity) {
        size_t capacity = live_capacity ? 2 * live_capacity : 16;
        instance **grown = realloc(live, capacity * sizeof *grown);
        if (grown) { live = grown; live_capacity = capacity; } else ok = 0;
    }
    if (ok) live[n_live++] = i;
    pthread_mutex_unlock(&registry_lock);
    return ok;
}

/* lock held: the index of c among the live instances, or -1 */
static long live_index(const void *c)
{
    for (size_t k = 0; k < n_live; k++)
        if (live[k] == c) return (long)k;
    return -1;
}

/* the message for a pointer that is not a live instance */
static void not_live(const void *c, const char *call, const char *what)
{
    char name[sizeof ((instance *)0)->name] = "";
    int was_freed = 0;
    pthread_mutex_lock(&registry_lock);
    for (size_t k = 0; k < FREED_KEPT && !was_freed; k++)
        if (freed[k] && freed[k] == c) {
            was_freed = 1;
            snprintf(name, sizeof name, "%s", freed[k]->name);
        }
    pthread_mutex_unlock(&registry_lock);
    if (was_freed)
        fprintf(stderr, "%s: %s on an instance that fmi2FreeInstance freed: %s\n", name, call, what);
    else
        fprintf(stderr, "SSMM FMU: %s on %p, which is not an instance of this FMU (never instantiated, or "
                "freed): %s\n", call, c, what);
    fflush(stderr);
}

/* the live instance c, or NULL (the call is refused: it says so on stderr) */
static instance *live_instance(fmi2Component c, const char *call)
{
    pthread_mutex_lock(&registry_lock);
    long k = live_index(c);
    instance *i = k >= 0 ? live[k] : NULL;
    pthread_mutex_unlock(&registry_lock);
    if (!i) not_live(c, call, "refused (fmi2Error)");
    return i;
}

/* c taken off the live instances (NULL if it is not one): no other call finds it any more */
static instance *delist(fmi2Component c)
{
    pthread_mutex_lock(&registry_lock);
    long k = live_index(c);
    instance *i = k >= 0 ? live[k] : NULL;
    if (i) live[k] = live[--n_live];
    pthread_mutex_unlock(&registry_lock);
    return i;
}

/* i, freed by the wrapper, kept among the last FREED_KEPT freed instances */
static void retire(instance *i)
{
    pthread_mutex_lock(&registry_lock);
    instance *oldest = freed[n_freed % FREED_KEPT];
    freed[n_freed++ % FREED_KEPT] = i;
    pthread_mutex_unlock(&registry_lock);
    free(oldest);
}

/* i in one of the phases `allowed` (IN bits), else the call is refused: one log line */
static int in_phase(const instance *i, unsigned allowed, const char *call, const char *when)
{
    if (allowed & IN(i->phase)) return 1;
    refuse(i, "%s refused: the instance is %s; FMI 2.0 allows it %s", call, PHASE_NAME[i->phase], when);
    return 0;
}

/* `status = expr`, a call forwarded to the wrapper with `calling` set (the slave's ssmm_* calls
 * act on i); fmi2Error if the slave refused it (ssmm_refuse) */
#define FORWARDED(i, status, expr) do { \
        instance *outer_ = calling; \
        calling = (i); \
        (i)->refused = 0; \
        status = (expr); \
        calling = outer_; \
        if ((i)->refused && status < fmi2Error) status = fmi2Error; \
    } while (0)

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
    c->phase = INSTANTIATED;
    c->time = NAN;
    c->max_step = INFINITY;
    if (functions) c->callbacks = *functions;
    snprintf(c->name, sizeof c->name, "%s", instanceName ? instanceName : "SSMM FMU");
    c->inner = w.fmi2Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, functions,
                                 visible, loggingOn);
    if (!c->inner || !enlist(c)) {
        if (c->inner) {
            w.fmi2FreeInstance(c->inner);
            report(functions, instanceName, "out of memory");
        }
        free(c);
        return NULL;
    }
    return c;
}

void fmi2FreeInstance(fmi2Component c)
{
    if (!c) return;
    instance *i = delist(c);
    if (!i) {
        not_live(c, "fmi2FreeInstance", "ignored");
        return;
    }
    w.fmi2FreeInstance(i->inner);
    i->inner = NULL;
    i->fast = (fast_table){0};
    i->native = (native_model){0};
    retire(i);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stopDef, fmi2Real stop)
{
    instance *i = live_instance(c, "fmi2SetupExperiment");
    if (!i || !in_phase(i, IN(INSTANTIATED), "fmi2SetupExperiment", "before fmi2EnterInitializationMode"))
        return fmi2Error;
    fmi2Status s;
    FORWARDED(i, s, w.fmi2SetupExperiment(i->inner, tolDef, tol, start, stopDef, stop));
    if (s <= fmi2Warning) i->time = start;
    return s;
}

/* a call that moves the instance from phase `from` to `to` when it succeeds */
static fmi2Status transition(fmi2Component c, fmi2Status (*call)(fmi2Component), const char *name,
                             phase from, phase to, const char *when)
{
    instance *i = live_instance(c, name);
    if (!i || !in_phase(i, IN(from), name, when)) return fmi2Error;
    fmi2Status s;
    FORWARDED(i, s, call(i->inner));
    if (s <= fmi2Warning) i->phase = to;
    return s;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    return transition(c, w.fmi2EnterInitializationMode, "fmi2EnterInitializationMode", INSTANTIATED,
                      INITIALIZATION_MODE, "once after fmi2Instantiate or fmi2Reset");
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    return transition(c, w.fmi2ExitInitializationMode, "fmi2ExitInitializationMode", INITIALIZATION_MODE,
                      INITIALIZED, "after fmi2EnterInitializationMode, once");
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    instance *i = live_instance(c, "fmi2Terminate");
    if (!i || !in_phase(i, IN(INITIALIZED), "fmi2Terminate", "after fmi2ExitInitializationMode, once"))
        return fmi2Error;
    i->native = (native_model){0};  /* the slave releases its model: only the values remain */
    fmi2Status s;
    FORWARDED(i, s, w.fmi2Terminate(i->inner));
    if (s <= fmi2Warning) i->phase = TERMINATED;
    return s;
}

/* a reset drops the registered buffers: the wrapper builds a new Python slave */
fmi2Status fmi2Reset(fmi2Component c)
{
    instance *i = live_instance(c, "fmi2Reset");
    if (!i) return fmi2Error;
    i->fast = (fast_table){0};
    i->native = (native_model){0};
    i->phase = INSTANTIATED;
    i->time = NAN;
    i->max_step = INFINITY;
    fmi2Status s;
    FORWARDED(i, s, w.fmi2Reset(i->inner));
    return s;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{
    instance *i = live_instance(c, "fmi2GetReal");
    if (!i) return fmi2Error;
    if (fast_get(i, vr, n, v)) return fmi2OK;
    fmi2Status s;
    FORWARDED(i, s, w.fmi2GetReal(i->inner, vr, n, v));
    return s;
}

#define SETTABLE (IN(INSTANTIATED) | IN(INITIALIZATION_MODE) | IN(INITIALIZED))
#define SETTABLE_WHEN "before fmi2Terminate (fmi2Reset starts over)"

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[])
{
    instance *i = live_instance(c, "fmi2SetReal");
    if (!i || !in_phase(i, SETTABLE, "fmi2SetReal", SETTABLE_WHEN)) return fmi2Error;
    if (fast_set(i, vr, n, v)) return fmi2OK;
    fmi2Status s;
    FORWARDED(i, s, w.fmi2SetReal(i->inner, vr, n, v));
    return s;
}

/* The bound on one call's communication step, and where a step must start (FMI 2.0 section 4.2.2:
 * the communication point is the FMU's current time, the end of the last step, or the time of a
 * restored FMU state). TIME_TOLERANCE is relative: a host that computes t = n h rather than
 * summing the steps differs from the sum by a few ulps, a deliberate jump by much more. */
#define TIME_TOLERANCE 1e-9

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{
    instance *i = live_instance(c, "fmi2DoStep");
    if (!i || !in_phase(i, IN(INITIALIZED), "fmi2DoStep", "between fmi2ExitInitializationMode and fmi2Terminate"))
        return fmi2Error;
    if (h > i->max_step)
        return refuse(i, "fmi2DoStep(t = %.15g s, h = %g s) refused: a communication step of this FMU is at "
                      "most %g s (%s); take shorter steps", t, h, i->max_step, i->max_step_why);
    if (!isfinite(t) || (!isnan(i->time) && !(fabs(t - i->time) <= TIME_TOLERANCE * fmax(fabs(i->time), h))))
        return refuse(i, "fmi2DoStep(t = %.15g s) refused: the FMU's current time is %.15g s, and a step "
                      "starts there (FMI 2.0, 4.2.2: the end of the last step; fmi2SetFMUstate goes back "
                      "to a saved one)", t, i->time);
    fmi2Status s;
    if (i->native.step && i->native.step(i->native.ctx, t, h) == 0) s = fmi2OK;
    else FORWARDED(i, s, w.fmi2DoStep(i->inner, t, h, noSetPrior));
    if (s <= fmi2Warning) i->time = t + h;
    return s;
}

/* A String the wrapper could not produce (a failed Python call) is "" rather than NULL: some hosts
 * read what they get whatever the status (the ecos CLI strlen()s it and dies with SIGSEGV). */
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[])
{
    instance *i = live_instance(c, "fmi2GetString");
    if (!i) return fmi2Error;
    for (size_t k = 0; k < n; k++) v[k] = NULL;
    fmi2Status s;
    FORWARDED(i, s, w.fmi2GetString(i->inner, vr, n, v));
    for (size_t k = 0; k < n; k++)
        if (!v[k]) v[k] = "";
    return s;
}

/* Every other function: forwarded to the live instance, in the phases `allowed`. */
#define FORWARD(name, allowed, when, params, args) \
    fmi2Status name params { \
        instance *i = live_instance(c, #name); \
        if (!i || !in_phase(i, allowed, #name, when)) return fmi2Error; \
        fmi2Component inner = i->inner; \
        fmi2Status status_; \
        FORWARDED(i, status_, w.name args); \
        return status_; }
#define ANY (IN(INSTANTIATED) | IN(INITIALIZATION_MODE) | IN(INITIALIZED) | IN(TERMINATED))

FORWARD(fmi2SetDebugLogging, ANY, "", (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]), (inner, on, n, cat))
FORWARD(fmi2GetInteger, ANY, "", (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]), (inner, vr, n, v))
FORWARD(fmi2GetBoolean, ANY, "", (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]), (inner, vr, n, v))
FORWARD(fmi2SetInteger, SETTABLE, SETTABLE_WHEN, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]), (inner, vr, n, v))
FORWARD(fmi2SetBoolean, SETTABLE, SETTABLE_WHEN, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]), (inner, vr, n, v))
FORWARD(fmi2SetString, SETTABLE, SETTABLE_WHEN, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]), (inner, vr, n, v))
FORWARD(fmi2GetFMUstate, ANY, "", (fmi2Component c, fmi2FMUstate *s), (inner, s))
FORWARD(fmi2SetFMUstate, ANY, "", (fmi2Component c, fmi2FMUstate s), (inner, s))
FORWARD(fmi2FreeFMUstate, ANY, "", (fmi2Component c, fmi2FMUstate *s), (inner, s))
FORWARD(fmi2SerializedFMUstateSize, ANY, "", (fmi2Component c, fmi2FMUstate s, size_t *size), (inner, s, size))
FORWARD(fmi2SerializeFMUstate, ANY, "", (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size), (inner, s, b, size))
FORWARD(fmi2DeSerializeFMUstate, ANY, "", (fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s), (inner, b, size, s))
FORWARD(fmi2GetDirectionalDerivative, ANY, "", (fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                       const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                       fmi2Real dz[]), (inner, u, nu, z, nz, dv, dz))
FORWARD(fmi2SetRealInputDerivatives, ANY, "", (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                      const fmi2Integer order[], const fmi2Real v[]), (inner, vr, n, order, v))
FORWARD(fmi2GetRealOutputDerivatives, ANY, "", (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], fmi2Real v[]), (inner, vr, n, order, v))
FORWARD(fmi2CancelStep, ANY, "", (fmi2Component c), (inner))
FORWARD(fmi2GetStatus, ANY, "", (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), (inner, k, v))
FORWARD(fmi2GetRealStatus, ANY, "", (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), (inner, k, v))
FORWARD(fmi2GetIntegerStatus, ANY, "", (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (inner, k, v))
FORWARD(fmi2GetBooleanStatus, ANY, "", (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (inner, k, v))
FORWARD(fmi2GetStringStatus, ANY, "", (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (inner, k, v))
