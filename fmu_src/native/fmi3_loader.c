/* Native loader of an SSMM FMI 3.0 FMU (Linux): the FMU's binaries/x86_64-linux/<model>.so.
 *
 * The FMI 3.0 twin of fmi2_loader.c, which it includes: the same choice and start of Python
 * (resolve_python, start_python), the same registry of live instances, the same fast path of the
 * Float64 variables (ssmm_fast_register, fast_get, fast_set: fmi3Float64 and fmi3ValueReference
 * are fmi2Real and fmi2ValueReference) and the same compiled step (ssmm_native_register). Here the
 * wrapped binary is pythonfmu3's FMI 3.0 wrapper (libpythonfmu-export.so of pythonfmu3), and the
 * host's calls are the FMI 3.0 co-simulation API. harness/fmu/native.py links this file with a
 * version script that exports only the fmi3* and ssmm_* functions: the FMI 2.0 functions of the
 * included file are compiled but hidden (this binary is no FMI 2.0 FMU).
 *
 * What differs from FMI 2.0:
 *   - the experiment (start time) comes with fmi3EnterInitializationMode (no SetupExperiment);
 *   - the logger is fmi3LogMessageCallback: the included file's messages reach it through an
 *     fmi2-shaped adapter (log_adapter);
 *   - co-simulation only, in step mode: no event mode, no intermediate update, no early return
 *     (the model description says hasEventMode = providesIntermediateUpdate = false); every
 *     Model Exchange, Scheduled Execution, clock, configuration-mode and derivative function
 *     returns fmi3Error with one log line;
 *   - fmi3DoStep's output arguments: no event, no termination request, no early return, and
 *     lastSuccessfulTime the end of the step (its start when the step was refused).
 * For the master's compiled loop (harness/cosim/loop.py), which calls FMI 2.0-shaped functions,
 * ssmm_loop_do_step / ssmm_loop_get_float64 / ssmm_loop_set_float64 are fmi3DoStep,
 * fmi3GetFloat64 and fmi3SetFloat64 with the FMI 2.0 argument lists.
 */
#include "fmi2_loader.c"

#include "fmi3Functions.h"

#define FMI3_WRAPPED(X) \
    X(fmi3InstantiateCoSimulation) X(fmi3FreeInstance) X(fmi3EnterInitializationMode) \
    X(fmi3ExitInitializationMode) X(fmi3Terminate) X(fmi3Reset) X(fmi3SetDebugLogging) \
    X(fmi3GetFloat64) X(fmi3SetFloat64) X(fmi3GetInt32) X(fmi3SetInt32) X(fmi3GetBoolean) \
    X(fmi3SetBoolean) X(fmi3GetString) X(fmi3SetString) X(fmi3DoStep) \
    X(fmi3GetFMUState) X(fmi3SetFMUState) X(fmi3FreeFMUState) X(fmi3SerializedFMUStateSize) \
    X(fmi3SerializeFMUState) X(fmi3DeserializeFMUState)

static struct {
#define POINTER3(name) name##TYPE *name;
    FMI3_WRAPPED(POINTER3)
#undef POINTER3
} w3;

/* the host's logger of one instance (or of a call before the instance exists) */
typedef struct {
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} host_logger;

/* an instance of the included file with its host's FMI 3.0 logger: callbacks.logger is
 * log_adapter and callbacks.componentEnvironment points at `host` (same allocation) */
typedef struct {
    instance base;  /* first: an instance3 * is an instance * (the registry frees it as one) */
    host_logger host;
    int logging_on;  /* fmi3Instantiate's loggingOn, then fmi3SetDebugLogging's */
} instance3;

/* The wrapper's messages to the host, as FMI 2.0 hosts see them from the FMI 2.0 FMUs: status OK
 * ones (the note on which Python runs the FMU) only with logging on; every other status always. */
static void wrapper_log(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    const instance3 *c = env;
    if (c && c->host.log && (status != fmi3OK || c->logging_on))
        c->host.log(c->host.env, status, category, message);
}

/* the included file's fmi2-shaped logging, to the FMI 3.0 logger: `fmt` is escaped ('%%') */
static void log_adapter(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                        fmi2String category, fmi2String fmt, ...)
{
    const host_logger *h = env;
    char msg[8192];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    (void)name;
    if (h && h->log) h->log(h->env, (fmi3Status)status, category, msg);
}

static fmi2CallbackFunctions adapted(const host_logger *h)
{
    fmi2CallbackFunctions f = {0};
    if (h->log) {
        f.logger = log_adapter;
        f.componentEnvironment = (fmi2ComponentEnvironment)h;
    }
    return f;
}

static int open_wrapper3(const fmi2CallbackFunctions *f, fmi2String name)
{
    Dl_info self;
    char path[4096];
    if (!dladdr((void *)&open_wrapper3, &self) || !self.dli_fname) {
        report(f, name, "cannot find the FMU's binaries folder (dladdr failed)");
        return 0;
    }
    const char *slash = strrchr(self.dli_fname, '/');
    int dir_len = slash ? (int)(slash - self.dli_fname) : 1;
    snprintf(path, sizeof path, "%.*s/%s", dir_len, slash ? self.dli_fname : ".", WRAPPER_FILE);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        report(f, name, "cannot load pythonfmu3's wrapper %s: %s", path, dlerror());
        return 0;
    }
#define RESOLVE3(fn) \
    if (!(w3.fn = (fn##TYPE *)dlsym(lib, #fn))) { report(f, name, "%s lacks %s", path, #fn); return 0; }
    FMI3_WRAPPED(RESOLVE3)
#undef RESOLVE3
    w.finalize = (void (*)(void))dlsym(lib, "finalizePythonInterpreter");
    atexit(finalize_python);  /* registered after the wrapper's static destructors: runs first */
    return 1;
}

static int ensure_loaded3(const fmi2CallbackFunctions *f, fmi2String name)
{
    pthread_mutex_lock(&load_lock);
    if (!loaded)
        loaded = (python_in_process() || open_libpython(f, name)) && open_wrapper3(f, name);
    pthread_mutex_unlock(&load_lock);
    return loaded;
}

static const char *const PHASE3_NAME[] = {"instantiated (fmi3EnterInitializationMode not called yet)",
                                          "in initialization mode (fmi3ExitInitializationMode not called yet)",
                                          "in step mode", "terminated (fmi3Terminate was called)"};

static int in_phase3(const instance *i, unsigned allowed, const char *call, const char *when)
{
    if (allowed & IN(i->phase)) return 1;
    refuse(i, "%s refused: the instance is %s; FMI 3.0 allows it %s", call, PHASE3_NAME[i->phase], when);
    return 0;
}

/* ---- the FMI 3.0 API --------------------------------------------------------------------- */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String token, fmi3String resourcePath,
                                         fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed, const fmi3ValueReference required[],
                                         size_t nRequired, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    host_logger host = {env, logMessage};
    fmi2CallbackFunctions f = adapted(&host);
    if (!ensure_loaded3(&f, instanceName)) return NULL;
    instance3 *c = calloc(1, sizeof *c);
    if (!c) {
        report(&f, instanceName, "out of memory");
        return NULL;
    }
    c->host = host;
    c->logging_on = loggingOn;
    c->base.phase = INSTANTIATED;
    c->base.time = NAN;
    c->base.max_step = INFINITY;
    c->base.callbacks = adapted(&c->host);
    snprintf(c->base.name, sizeof c->base.name, "%s", instanceName ? instanceName : "SSMM FMU");
    /* no event mode, no intermediate update (the model description declares neither) */
    c->base.inner = w3.fmi3InstantiateCoSimulation(instanceName, token, resourcePath, visible, loggingOn,
                                                   fmi3False, fmi3False, required, nRequired, c,
                                                   wrapper_log, NULL);
    (void)eventModeUsed, (void)earlyReturnAllowed, (void)intermediateUpdate;
    if (!c->base.inner || !enlist(&c->base)) {
        if (c->base.inner) {
            w3.fmi3FreeInstance(c->base.inner);
            report(&f, instanceName, "out of memory");
        }
        free(c);
        return NULL;
    }
    return c;
}

void fmi3FreeInstance(fmi3Instance c)
{
    if (!c) return;
    instance *i = delist(c);
    if (!i) {
        not_live(c, "fmi3FreeInstance", "ignored");
        return;
    }
    w3.fmi3FreeInstance(i->inner);
    i->inner = NULL;
    i->fast = (fast_table){0};
    i->native = (native_model){0};
    retire(i);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDef, fmi3Float64 tol, fmi3Float64 start,
                                       fmi3Boolean stopDef, fmi3Float64 stop)
{
    instance *i = live_instance(c, "fmi3EnterInitializationMode");
    if (!i || !in_phase3(i, IN(INSTANTIATED), "fmi3EnterInitializationMode", "once after fmi3Instantiate or fmi3Reset"))
        return fmi3Error;
    fmi3Status s;
    FORWARDED(i, s, w3.fmi3EnterInitializationMode(i->inner, tolDef, tol, start, stopDef, stop));
    if (s <= fmi3Warning) {
        i->phase = INITIALIZATION_MODE;
        i->time = start;
    }
    return s;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c)
{
    instance *i = live_instance(c, "fmi3ExitInitializationMode");
    if (!i || !in_phase3(i, IN(INITIALIZATION_MODE), "fmi3ExitInitializationMode",
                         "after fmi3EnterInitializationMode, once"))
        return fmi3Error;
    fmi3Status s;
    FORWARDED(i, s, w3.fmi3ExitInitializationMode(i->inner));
    if (s <= fmi3Warning) i->phase = INITIALIZED;
    return s;
}

fmi3Status fmi3Terminate(fmi3Instance c)
{
    instance *i = live_instance(c, "fmi3Terminate");
    if (!i || !in_phase3(i, IN(INITIALIZED), "fmi3Terminate", "after fmi3ExitInitializationMode, once"))
        return fmi3Error;
    i->native = (native_model){0};  /* the slave releases its model: only the values remain */
    fmi3Status s;
    FORWARDED(i, s, w3.fmi3Terminate(i->inner));
    if (s <= fmi3Warning) i->phase = TERMINATED;
    return s;
}

fmi3Status fmi3Reset(fmi3Instance c)
{
    instance *i = live_instance(c, "fmi3Reset");
    if (!i) return fmi3Error;
    i->fast = (fast_table){0};
    i->native = (native_model){0};
    i->phase = INSTANTIATED;
    i->time = NAN;
    i->max_step = INFINITY;
    fmi3Status s;
    FORWARDED(i, s, w3.fmi3Reset(i->inner));
    return s;
}

/* scalars only (no arrays declared): nValues == nValueReferences */
fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv)
{
    instance *i = live_instance(c, "fmi3GetFloat64");
    if (!i) return fmi3Error;
    if (nv == n && fast_get(i, vr, n, v)) return fmi3OK;
    fmi3Status s;
    FORWARDED(i, s, w3.fmi3GetFloat64(i->inner, vr, n, v, nv));
    return s;
}

#define SETTABLE3_WHEN "before fmi3Terminate (fmi3Reset starts over)"

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[], size_t nv)
{
    instance *i = live_instance(c, "fmi3SetFloat64");
    if (!i || !in_phase3(i, SETTABLE, "fmi3SetFloat64", SETTABLE3_WHEN)) return fmi3Error;
    if (nv == n && fast_set(i, vr, n, v)) return fmi3OK;
    fmi3Status s;
    FORWARDED(i, s, w3.fmi3SetFloat64(i->inner, vr, n, v, nv));
    return s;
}

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetPrior,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    fmi3Boolean ignored_event, ignored_terminate, ignored_early;
    fmi3Float64 ignored_time;
    eventHandlingNeeded = eventHandlingNeeded ? eventHandlingNeeded : &ignored_event;
    terminateSimulation = terminateSimulation ? terminateSimulation : &ignored_terminate;
    earlyReturn = earlyReturn ? earlyReturn : &ignored_early;
    lastSuccessfulTime = lastSuccessfulTime ? lastSuccessfulTime : &ignored_time;
    *eventHandlingNeeded = *terminateSimulation = *earlyReturn = fmi3False;
    *lastSuccessfulTime = t;
    instance *i = live_instance(c, "fmi3DoStep");
    if (!i || !in_phase3(i, IN(INITIALIZED), "fmi3DoStep", "between fmi3ExitInitializationMode and fmi3Terminate"))
        return fmi3Error;
    if (h > i->max_step)
        return (fmi3Status)refuse(i, "fmi3DoStep(t = %.15g s, h = %g s) refused: a communication step of this FMU is at "
                      "most %g s (%s); take shorter steps", t, h, i->max_step, i->max_step_why);
    if (!isfinite(t) || (!isnan(i->time) && !(fabs(t - i->time) <= TIME_TOLERANCE * fmax(fabs(i->time), h))))
        return (fmi3Status)refuse(i, "fmi3DoStep(t = %.15g s) refused: the FMU's current time is %.15g s, and a step "
                      "starts there (FMI 3.0: the end of the last step; fmi3SetFMUState goes back "
                      "to a saved one)", t, i->time);
    fmi3Status s;
    if (i->native.step && i->native.step(i->native.ctx, t, h) == 0) s = fmi3OK;
    else FORWARDED(i, s, w3.fmi3DoStep(i->inner, t, h, noSetPrior, eventHandlingNeeded, terminateSimulation,
                                       earlyReturn, lastSuccessfulTime));
    *eventHandlingNeeded = *earlyReturn = fmi3False;
    if (s <= fmi3Warning) {
        i->time = t + h;
        *lastSuccessfulTime = t + h;
    } else {
        *lastSuccessfulTime = t;
    }
    return s;
}

/* A String the wrapper could not produce is "" rather than NULL (as fmi2GetString) */
fmi3Status fmi3GetString(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3String v[], size_t nv)
{
    instance *i = live_instance(c, "fmi3GetString");
    if (!i) return fmi3Error;
    for (size_t k = 0; k < nv; k++) v[k] = NULL;
    fmi3Status s;
    FORWARDED(i, s, w3.fmi3GetString(i->inner, vr, n, v, nv));
    for (size_t k = 0; k < nv; k++)
        if (!v[k]) v[k] = "";
    return s;
}

/* Every other supported function: forwarded to the live instance, in the phases `allowed`. */
#define FORWARD3(name, allowed, when, params, args) \
    fmi3Status name params { \
        instance *i = live_instance(c, #name); \
        if (!i || !in_phase3(i, allowed, #name, when)) return fmi3Error; \
        fmi3Instance inner = i->inner; \
        fmi3Status status_; \
        FORWARDED(i, status_, w3.name args); \
        return status_; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cat[])
{
    instance *i = live_instance(c, "fmi3SetDebugLogging");
    if (!i) return fmi3Error;
    ((instance3 *)i)->logging_on = on;
    fmi3Status s;
    FORWARDED(i, s, w3.fmi3SetDebugLogging(i->inner, on, n, cat));
    return s;
}
FORWARD3(fmi3GetInt32, ANY, "", (fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Int32 v[], size_t nv), (inner, vr, n, v, nv))
FORWARD3(fmi3GetBoolean, ANY, "", (fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Boolean v[], size_t nv), (inner, vr, n, v, nv))
FORWARD3(fmi3SetInt32, SETTABLE, SETTABLE3_WHEN, (fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Int32 v[], size_t nv), (inner, vr, n, v, nv))
FORWARD3(fmi3SetBoolean, SETTABLE, SETTABLE3_WHEN, (fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Boolean v[], size_t nv), (inner, vr, n, v, nv))
FORWARD3(fmi3SetString, SETTABLE, SETTABLE3_WHEN, (fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3String v[], size_t nv), (inner, vr, n, v, nv))
FORWARD3(fmi3GetFMUState, ANY, "", (fmi3Instance c, fmi3FMUState *s), (inner, s))
FORWARD3(fmi3SetFMUState, ANY, "", (fmi3Instance c, fmi3FMUState s), (inner, s))
FORWARD3(fmi3FreeFMUState, ANY, "", (fmi3Instance c, fmi3FMUState *s), (inner, s))
FORWARD3(fmi3SerializedFMUStateSize, ANY, "", (fmi3Instance c, fmi3FMUState s, size_t *size), (inner, s, size))
FORWARD3(fmi3SerializeFMUState, ANY, "", (fmi3Instance c, fmi3FMUState s, fmi3Byte b[], size_t size), (inner, s, b, size))
FORWARD3(fmi3DeserializeFMUState, ANY, "", (fmi3Instance c, const fmi3Byte b[], size_t size, fmi3FMUState *s), (inner, b, size, s))

/* What the model description does not declare: one log line (stderr for an unknown instance), fmi3Error. */
#define UNSUPPORTED(name, params) \
    fmi3Status name params { \
        instance *i = live_instance(c, #name); \
        if (i) refuse(i, "%s: not supported (a co-simulation FMU in step mode, without event mode, " \
                      "clocks or derivatives: docs/fmu-guide.md, FMI 3.0)", #name); \
        return fmi3Error; }
#define VRS const fmi3ValueReference vr[], size_t n

UNSUPPORTED(fmi3EnterEventMode, (fmi3Instance c))
UNSUPPORTED(fmi3EnterStepMode, (fmi3Instance c))
UNSUPPORTED(fmi3EnterConfigurationMode, (fmi3Instance c))
UNSUPPORTED(fmi3ExitConfigurationMode, (fmi3Instance c))
UNSUPPORTED(fmi3EnterContinuousTimeMode, (fmi3Instance c))
UNSUPPORTED(fmi3EvaluateDiscreteStates, (fmi3Instance c))
UNSUPPORTED(fmi3UpdateDiscreteStates, (fmi3Instance c, fmi3Boolean *a, fmi3Boolean *b, fmi3Boolean *d,
                                       fmi3Boolean *e, fmi3Boolean *f, fmi3Float64 *g))
UNSUPPORTED(fmi3CompletedIntegratorStep, (fmi3Instance c, fmi3Boolean a, fmi3Boolean *b, fmi3Boolean *d))
UNSUPPORTED(fmi3SetTime, (fmi3Instance c, fmi3Float64 t))
UNSUPPORTED(fmi3SetContinuousStates, (fmi3Instance c, const fmi3Float64 x[], size_t n))
UNSUPPORTED(fmi3GetContinuousStateDerivatives, (fmi3Instance c, fmi3Float64 x[], size_t n))
UNSUPPORTED(fmi3GetEventIndicators, (fmi3Instance c, fmi3Float64 x[], size_t n))
UNSUPPORTED(fmi3GetContinuousStates, (fmi3Instance c, fmi3Float64 x[], size_t n))
UNSUPPORTED(fmi3GetNominalsOfContinuousStates, (fmi3Instance c, fmi3Float64 x[], size_t n))
UNSUPPORTED(fmi3GetNumberOfEventIndicators, (fmi3Instance c, size_t *n))
UNSUPPORTED(fmi3GetNumberOfContinuousStates, (fmi3Instance c, size_t *n))
UNSUPPORTED(fmi3GetFloat32, (fmi3Instance c, VRS, fmi3Float32 v[], size_t nv))
UNSUPPORTED(fmi3GetInt8, (fmi3Instance c, VRS, fmi3Int8 v[], size_t nv))
UNSUPPORTED(fmi3GetUInt8, (fmi3Instance c, VRS, fmi3UInt8 v[], size_t nv))
UNSUPPORTED(fmi3GetInt16, (fmi3Instance c, VRS, fmi3Int16 v[], size_t nv))
UNSUPPORTED(fmi3GetUInt16, (fmi3Instance c, VRS, fmi3UInt16 v[], size_t nv))
UNSUPPORTED(fmi3GetUInt32, (fmi3Instance c, VRS, fmi3UInt32 v[], size_t nv))
UNSUPPORTED(fmi3GetInt64, (fmi3Instance c, VRS, fmi3Int64 v[], size_t nv))
UNSUPPORTED(fmi3GetUInt64, (fmi3Instance c, VRS, fmi3UInt64 v[], size_t nv))
UNSUPPORTED(fmi3GetBinary, (fmi3Instance c, VRS, size_t sizes[], fmi3Binary v[], size_t nv))
UNSUPPORTED(fmi3GetClock, (fmi3Instance c, VRS, fmi3Clock v[]))
UNSUPPORTED(fmi3SetFloat32, (fmi3Instance c, VRS, const fmi3Float32 v[], size_t nv))
UNSUPPORTED(fmi3SetInt8, (fmi3Instance c, VRS, const fmi3Int8 v[], size_t nv))
UNSUPPORTED(fmi3SetUInt8, (fmi3Instance c, VRS, const fmi3UInt8 v[], size_t nv))
UNSUPPORTED(fmi3SetInt16, (fmi3Instance c, VRS, const fmi3Int16 v[], size_t nv))
UNSUPPORTED(fmi3SetUInt16, (fmi3Instance c, VRS, const fmi3UInt16 v[], size_t nv))
UNSUPPORTED(fmi3SetUInt32, (fmi3Instance c, VRS, const fmi3UInt32 v[], size_t nv))
UNSUPPORTED(fmi3SetInt64, (fmi3Instance c, VRS, const fmi3Int64 v[], size_t nv))
UNSUPPORTED(fmi3SetUInt64, (fmi3Instance c, VRS, const fmi3UInt64 v[], size_t nv))
UNSUPPORTED(fmi3SetBinary, (fmi3Instance c, VRS, const size_t sizes[], const fmi3Binary v[], size_t nv))
UNSUPPORTED(fmi3SetClock, (fmi3Instance c, VRS, const fmi3Clock v[]))
UNSUPPORTED(fmi3GetNumberOfVariableDependencies, (fmi3Instance c, fmi3ValueReference vr, size_t *n))
UNSUPPORTED(fmi3GetVariableDependencies, (fmi3Instance c, fmi3ValueReference d, size_t a[], fmi3ValueReference b[],
                                          size_t e[], fmi3DependencyKind k[], size_t n))
UNSUPPORTED(fmi3GetDirectionalDerivative, (fmi3Instance c, VRS, const fmi3ValueReference k[], size_t nk,
                                           const fmi3Float64 seed[], size_t ns, fmi3Float64 s[], size_t nss))
UNSUPPORTED(fmi3GetAdjointDerivative, (fmi3Instance c, VRS, const fmi3ValueReference k[], size_t nk,
                                       const fmi3Float64 seed[], size_t ns, fmi3Float64 s[], size_t nss))
UNSUPPORTED(fmi3GetIntervalDecimal, (fmi3Instance c, VRS, fmi3Float64 v[], fmi3IntervalQualifier q[]))
UNSUPPORTED(fmi3GetIntervalFraction, (fmi3Instance c, VRS, fmi3UInt64 a[], fmi3UInt64 b[], fmi3IntervalQualifier q[]))
UNSUPPORTED(fmi3GetShiftDecimal, (fmi3Instance c, VRS, fmi3Float64 v[]))
UNSUPPORTED(fmi3GetShiftFraction, (fmi3Instance c, VRS, fmi3UInt64 a[], fmi3UInt64 b[]))
UNSUPPORTED(fmi3SetIntervalDecimal, (fmi3Instance c, VRS, const fmi3Float64 v[]))
UNSUPPORTED(fmi3SetIntervalFraction, (fmi3Instance c, VRS, const fmi3UInt64 a[], const fmi3UInt64 b[]))
UNSUPPORTED(fmi3SetShiftDecimal, (fmi3Instance c, VRS, const fmi3Float64 v[]))
UNSUPPORTED(fmi3SetShiftFraction, (fmi3Instance c, VRS, const fmi3UInt64 a[], const fmi3UInt64 b[]))
UNSUPPORTED(fmi3GetOutputDerivatives, (fmi3Instance c, VRS, const fmi3Int32 orders[], fmi3Float64 v[], size_t nv))
UNSUPPORTED(fmi3ActivateModelPartition, (fmi3Instance c, fmi3ValueReference clock, fmi3Float64 t))

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String token, fmi3String resourcePath,
                                          fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
                                          fmi3LogMessageCallback logMessage)
{
    host_logger host = {env, logMessage};
    fmi2CallbackFunctions f = adapted(&host);
    report(&f, instanceName, "this FMU is for co-simulation only (fmi3InstantiateCoSimulation)");
    (void)token, (void)resourcePath, (void)visible, (void)loggingOn;
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String token, fmi3String resourcePath,
                                               fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lock, fmi3UnlockPreemptionCallback unlock)
{
    host_logger host = {env, logMessage};
    fmi2CallbackFunctions f = adapted(&host);
    report(&f, instanceName, "this FMU is for co-simulation only (fmi3InstantiateCoSimulation)");
    (void)token, (void)resourcePath, (void)visible, (void)loggingOn, (void)clockUpdate, (void)lock, (void)unlock;
    return NULL;
}

/* ---- FMI 2.0-shaped entry points of the master's compiled loop (harness/cosim/loop.py) ---- */

int ssmm_loop_do_step(fmi3Instance c, double t, double h, int noSetPrior)
{
    fmi3Boolean event, terminate, early;
    fmi3Float64 last;
    return (int)fmi3DoStep(c, t, h, noSetPrior != 0, &event, &terminate, &early, &last);
}

int ssmm_loop_get_float64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[])
{
    return (int)fmi3GetFloat64(c, vr, n, v, n);
}

int ssmm_loop_set_float64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[])
{
    return (int)fmi3SetFloat64(c, vr, n, v, n);
}
