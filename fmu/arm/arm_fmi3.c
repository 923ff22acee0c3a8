/* FMI 3.0 co-simulation interface of the robot-arm FMU (same model as arm_fmi2.c).
 *
 * Plain FMI C API, no event mode, no intermediate update, no early return.
 * Float64 variables and the Int32 n_substeps. Each block of per-joint
 * variables (tau, q, qd, qdd, tau_applied, q0, qd0, viscous, coulomb,
 * armature, effort_limit) is one array of ARM_N elements, and gravity one of
 * 3, whose value reference is that of its first element in FMI 2.0 (element j
 * is the FMI 2.0 "q[j]"); coulomb_velocity_scale, n_substeps and the
 * independent variable "time" (ARM_VR_TIME) are scalars. The model and its
 * stepping live in arm_core.c / arm_dynamics.c. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "arm_core.h"

#define ARM_VR_TIME (ARM_VR_N_SUBSTEPS + 1)

typedef struct {
    arm_data d;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    int logging;
} arm3_instance;

static fmi3Status arm3_fail(fmi3Instance inst, const char *fn, const char *fmt, ...) {
    arm3_instance *a = (arm3_instance *)inst;
    if (a && a->log) {
        char buf[512];
        int k = snprintf(buf, sizeof buf, "%s: ", fn);
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(buf + k, sizeof buf - (size_t)k, fmt, ap);
        va_end(ap);
        a->log(a->env, fmi3Error, "logStatusError", buf);
    }
    return fmi3Error;
}

/* Elements of the Float64 variable with value reference vr (an array's first element), or 0 if none.
 * Built with ARM_FMI3_SCALARS (the "--scalars" variant) every Float64 variable is a scalar whose value
 * reference is the FMI 2.0 one. */
static size_t arm3_extent(fmi3ValueReference vr) {
    if (vr == ARM_VR_TIME) return 1;
#ifdef ARM_FMI3_SCALARS
    return vr < ARM_N_REALS ? 1 : 0;
#else
    if (vr < ARM_VR_COULOMB_VSCALE) return vr % ARM_N == 0 ? ARM_N : 0;
    if (vr == ARM_VR_GRAVITY || vr == ARM_VR_PAYLOAD_OFFSET) return 3;
    if (vr == ARM_VR_COULOMB_VSCALE || vr == ARM_VR_PAYLOAD_MASS || vr == ARM_VR_PAYLOAD_T_ATTACH ||
        vr == ARM_VR_ENFORCE_LIMITS) return 1;
    return 0;
#endif
}

/* Check that the arrays named by vr[] have nv elements in all; 0 or -1 (logged). */
static int arm3_count(fmi3Instance inst, const char *fn, const fmi3ValueReference vr[], size_t nvr, size_t nv) {
    size_t k, m = 0;
    for (k = 0; k < nvr; ++k) {
        size_t e = arm3_extent(vr[k]);
        if (!e) {
            arm3_fail(inst, fn, "unknown Float64 value reference %u%s", (unsigned)vr[k],
#ifdef ARM_FMI3_SCALARS
                      "");
#else
                      " (arrays are named by their first element)");
#endif
            return -1;
        }
        m += e;
    }
    if (m != nv) {
        arm3_fail(inst, fn, "nValues = %zu, but the value references name %zu values (joint arrays have %d)",
                  nv, m, ARM_N);
        return -1;
    }
    return 0;
}

static fmi3Status arm3_unsupported(fmi3Instance inst, const char *fn) {
    return arm3_fail(inst, fn, "not supported by %s (co-simulation, Float64/Int32 only)", ARM_MODEL_IDENTIFIER);
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance inst, fmi3Boolean on, size_t n, const fmi3String cats[]) {
    (void)n; (void)cats;
    if (!inst) return fmi3Error;
    ((arm3_instance *)inst)->logging = on ? 1 : 0;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resources,
                                         fmi3Boolean visible, fmi3Boolean logging, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed, const fmi3ValueReference req[],
                                         size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback upd) {
    (void)name; (void)resources; (void)visible; (void)earlyReturnAllowed; (void)req; (void)nreq; (void)upd;
    arm3_instance tmp = {0};
    tmp.env = env;
    tmp.log = log;
    if (!token || strcmp(token, ARM_GUID) != 0) {
        arm3_fail(&tmp, "fmi3InstantiateCoSimulation", "instantiationToken %s does not match %s (rebuild the FMU)",
                  token ? token : "(null)", ARM_GUID);
        return NULL;
    }
    if (eventModeUsed) {
        arm3_fail(&tmp, "fmi3InstantiateCoSimulation", "event mode is not supported (hasEventMode=false)");
        return NULL;
    }
    arm3_instance *a = (arm3_instance *)calloc(1, sizeof *a);
    if (!a) return NULL;
    a->env = env;
    a->log = log;
    a->logging = logging ? 1 : 0;
    arm_core_defaults(&a->d);
    return a;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String resources,
                                          fmi3Boolean visible, fmi3Boolean logging,
                                          fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    (void)name; (void)token; (void)resources; (void)visible; (void)logging;
    arm3_instance tmp = {0};
    tmp.env = env;
    tmp.log = log;
    arm3_fail(&tmp, "fmi3InstantiateModelExchange", "%s supports co-simulation only", ARM_MODEL_IDENTIFIER);
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String resources,
                                               fmi3Boolean visible, fmi3Boolean logging,
                                               fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                               fmi3ClockUpdateCallback clock, fmi3LockPreemptionCallback lock,
                                               fmi3UnlockPreemptionCallback unlock) {
    (void)name; (void)token; (void)resources; (void)visible; (void)logging; (void)clock; (void)lock; (void)unlock;
    arm3_instance tmp = {0};
    tmp.env = env;
    tmp.log = log;
    arm3_fail(&tmp, "fmi3InstantiateScheduledExecution", "%s supports co-simulation only", ARM_MODEL_IDENTIFIER);
    return NULL;
}

void fmi3FreeInstance(fmi3Instance inst) { free(inst); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance inst, fmi3Boolean tolDef, fmi3Float64 tol, fmi3Float64 tStart,
                                       fmi3Boolean stopDef, fmi3Float64 tStop) {
    (void)tolDef; (void)tol; (void)stopDef; (void)tStop;
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    char err[300];
    if (arm_core_setup(&a->d, tStart, err, sizeof err) || arm_core_enter_init(&a->d, err, sizeof err))
        return arm3_fail(inst, "fmi3EnterInitializationMode", "%s", err);
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance inst) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    char err[300];
    if (arm_core_exit_init(&a->d, err, sizeof err)) return arm3_fail(inst, "fmi3ExitInitializationMode", "%s", err);
    return fmi3OK;
}

fmi3Status fmi3EnterStepMode(fmi3Instance inst) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    return a->d.mode == ARM_ST_STEP ? fmi3OK : arm3_fail(inst, "fmi3EnterStepMode", "not initialized");
}

fmi3Status fmi3Terminate(fmi3Instance inst) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    char err[300];
    if (arm_core_terminate(&a->d, err, sizeof err)) return arm3_fail(inst, "fmi3Terminate", "%s", err);
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance inst) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    arm_core_defaults(&a->d);
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[], size_t nv) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    if (arm3_count(inst, "fmi3GetFloat64", vr, nvr, nv)) return fmi3Error;
    for (size_t k = 0; k < nvr; ++k) {
        if (vr[k] >= ARM_VR_QDD && vr[k] < ARM_VR_QDD + ARM_N && !a->d.qdd_valid) {
            char err[300];
            if (arm_core_refresh_qdd(&a->d, err, sizeof err)) return arm3_fail(inst, "fmi3GetFloat64", "%s", err);
            break;
        }
    }
    size_t m = 0;
    for (size_t k = 0; k < nvr; ++k) {
        if (vr[k] == ARM_VR_TIME) { v[m++] = a->d.time; continue; }
        for (size_t e = 0; e < arm3_extent(vr[k]); ++e) v[m++] = a->d.r[vr[k] + e];
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 v[], size_t nv) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    if (arm3_count(inst, "fmi3SetFloat64", vr, nvr, nv)) return fmi3Error;
    char err[300];
    size_t m = 0;
    for (size_t k = 0; k < nvr; ++k) {
        if (vr[k] == ARM_VR_TIME) return arm3_fail(inst, "fmi3SetFloat64", "time cannot be set");
        for (size_t e = 0; e < arm3_extent(vr[k]); ++e, ++m)
            if (arm_core_set_real(&a->d, vr[k] + (unsigned)e, v[m], err, sizeof err))
                return arm3_fail(inst, "fmi3SetFloat64", "%s", err);
    }
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 v[], size_t nv) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    for (size_t k = 0; k < nvr && k < nv; ++k) {
        if (vr[k] != ARM_VR_N_SUBSTEPS) return arm3_fail(inst, "fmi3GetInt32", "unknown Int32 value reference %u", (unsigned)vr[k]);
        v[k] = a->d.n_substeps;
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 v[], size_t nv) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    for (size_t k = 0; k < nvr && k < nv; ++k) {
        if (vr[k] != ARM_VR_N_SUBSTEPS) return arm3_fail(inst, "fmi3SetInt32", "unknown Int32 value reference %u", (unsigned)vr[k]);
        char err[300];
        if (arm_core_set_substeps(&a->d, v[k], err, sizeof err)) return arm3_fail(inst, "fmi3SetInt32", "%s", err);
    }
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance inst, fmi3Float64 t, fmi3Float64 H, fmi3Boolean noSetPrior,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    (void)noSetPrior;
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    char err[300];
    int rc = arm_core_do_step(&a->d, t, H, err, sizeof err);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = a->d.time;
    return rc ? arm3_fail(inst, "fmi3DoStep", "%s", err) : fmi3OK;
}

/* FMU state: a heap copy of arm_data. */
fmi3Status fmi3GetFMUState(fmi3Instance inst, fmi3FMUState *s) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a || !s) return fmi3Error;
    if (!*s) {
        *s = malloc(sizeof(arm_data));
        if (!*s) return arm3_fail(inst, "fmi3GetFMUState", "out of memory");
    }
    memcpy(*s, &a->d, sizeof(arm_data));
    return fmi3OK;
}
fmi3Status fmi3SetFMUState(fmi3Instance inst, fmi3FMUState s) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a || !s) return fmi3Error;
    memcpy(&a->d, s, sizeof(arm_data));
    return fmi3OK;
}
fmi3Status fmi3FreeFMUState(fmi3Instance inst, fmi3FMUState *s) {
    (void)inst;
    if (s && *s) { free(*s); *s = NULL; }
    return fmi3OK;
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance inst, fmi3FMUState s, size_t *size) {
    (void)inst; (void)s;
    *size = sizeof(arm_data);
    return fmi3OK;
}
fmi3Status fmi3SerializeFMUState(fmi3Instance inst, fmi3FMUState s, fmi3Byte bytes[], size_t size) {
    if (!s || size < sizeof(arm_data)) return arm3_fail(inst, "fmi3SerializeFMUState", "buffer too small");
    memcpy(bytes, s, sizeof(arm_data));
    return fmi3OK;
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance inst, const fmi3Byte bytes[], size_t size, fmi3FMUState *s) {
    if (size != sizeof(arm_data)) return arm3_fail(inst, "fmi3DeserializeFMUState", "size %zu, expected %zu", size, sizeof(arm_data));
    if (!*s) {
        *s = malloc(sizeof(arm_data));
        if (!*s) return arm3_fail(inst, "fmi3DeserializeFMUState", "out of memory");
    }
    memcpy(*s, bytes, sizeof(arm_data));
    return fmi3OK;
}

#define FMI3_UNSUPPORTED arm3_unsupported
#include "fmi3_unsupported.inc"
