/* What the FMI 3.0 interfaces of every FMU of this project share (fmu/arm/arm_fmi3.c,
 * fmu/smcspo_controller/sources/fmi3_smcspo.c): the error logging, fmi3GetVersion, the refusal of
 * model exchange and scheduled execution, the step flags of a co-simulation step that never
 * returns early, and the "not supported" answer of fmi3_unsupported.inc. One file for every FMU,
 * copied into each FMU's sources/ (fmu/arm_build.py hashes it with the FMU's own sources).
 *
 * The includer includes fmi3Functions.h first, defines FMI3_FMU_NAME (the FMU as error messages
 * name it) and FMI3_FMU_TYPES (the variable types it supports, e.g. "Float64/Int32"), and starts
 * its instance struct with an fmi3_logger, so that a pointer to an instance is one to its logger. */

#if !defined(FMI3_FMU_NAME) || !defined(FMI3_FMU_TYPES)
#error "define FMI3_FMU_NAME and FMI3_FMU_TYPES before including fmi3_common.inc"
#endif

/* The master's logger; the first member of every instance struct. */
typedef struct {
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} fmi3_logger;

/* Log "fn: <message>" as an error through the instance's logger (none: nothing is logged); returns
 * fmi3Error. inst is an instance, or an fmi3_logger before there is one, or NULL. */
static fmi3Status fmi3_fail(fmi3Instance inst, const char *fn, const char *fmt, ...) {
    const fmi3_logger *lg = (const fmi3_logger *)inst;
    if (lg && lg->log) {
        char buf[512];
        int k = snprintf(buf, sizeof buf, "%s: ", fn);
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(buf + k, sizeof buf - (size_t)k, fmt, ap);
        va_end(ap);
        lg->log(lg->env, fmi3Error, "logStatusError", buf);
    }
    return fmi3Error;
}

/* The answer of every function of fmi3_unsupported.inc. */
static fmi3Status fmi3_unsupported(fmi3Instance inst, const char *fn) {
    return fmi3_fail(inst, fn, "not supported by %s (co-simulation, %s only)", FMI3_FMU_NAME, FMI3_FMU_TYPES);
}
#define FMI3_UNSUPPORTED fmi3_unsupported

/* A co-simulation step of these FMUs needs no event handling, never ends the simulation and never
 * returns early: the flags fmi3DoStep reports (each pointer may be NULL). */
static void fmi3_plain_step_flags(fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                                  fmi3Boolean *earlyReturn) {
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String resources,
                                          fmi3Boolean visible, fmi3Boolean logging,
                                          fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    fmi3_logger tmp = {env, log};
    (void)name; (void)token; (void)resources; (void)visible; (void)logging;
    fmi3_fail(&tmp, "fmi3InstantiateModelExchange", "%s supports co-simulation only", FMI3_FMU_NAME);
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String resources,
                                               fmi3Boolean visible, fmi3Boolean logging,
                                               fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                               fmi3ClockUpdateCallback clock, fmi3LockPreemptionCallback lock,
                                               fmi3UnlockPreemptionCallback unlock) {
    fmi3_logger tmp = {env, log};
    (void)name; (void)token; (void)resources; (void)visible; (void)logging; (void)clock; (void)lock; (void)unlock;
    fmi3_fail(&tmp, "fmi3InstantiateScheduledExecution", "%s supports co-simulation only", FMI3_FMU_NAME);
    return NULL;
}
