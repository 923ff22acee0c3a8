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

#define FMI3_FMU_NAME ARM_MODEL_IDENTIFIER
#define FMI3_FMU_TYPES "Float64/Int32"
#include "fmi3_common.inc"

typedef struct {
    fmi3_logger lg; /* first: an instance is its logger for fmi3_fail */
    arm_data d;
    int logging;
    char err[300]; /* the message of the last arm_core call that failed */
} arm3_instance;

/* The status of an arm_core call given a->err (ARM_ERR): fmi3OK when it returned 0, else its message
 * logged under fn. */
#define ARM_ERR(a) (a)->err, sizeof (a)->err
static fmi3Status core_status(arm3_instance *a, const char *fn, int rc) {
    return rc ? fmi3_fail(a, fn, "%s", a->err) : fmi3OK;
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
            fmi3_fail(inst, fn, "unknown Float64 value reference %u%s", (unsigned)vr[k],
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
        fmi3_fail(inst, fn, "nValues = %zu, but the value references name %zu values (joint arrays have %d)",
                  nv, m, ARM_N);
        return -1;
    }
    return 0;
}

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
    fmi3_logger tmp = {env, log};
    if (!token || strcmp(token, ARM_GUID) != 0) {
        fmi3_fail(&tmp, "fmi3InstantiateCoSimulation", "instantiationToken %s does not match %s (rebuild the FMU)",
                  token ? token : "(null)", ARM_GUID);
        return NULL;
    }
    if (eventModeUsed) {
        fmi3_fail(&tmp, "fmi3InstantiateCoSimulation", "event mode is not supported (hasEventMode=false)");
        return NULL;
    }
    arm3_instance *a = (arm3_instance *)calloc(1, sizeof *a);
    if (!a) return NULL;
    a->lg = tmp;
    a->logging = logging ? 1 : 0;
    arm_core_defaults(&a->d);
    return a;
}

void fmi3FreeInstance(fmi3Instance inst) { free(inst); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance inst, fmi3Boolean tolDef, fmi3Float64 tol, fmi3Float64 tStart,
                                       fmi3Boolean stopDef, fmi3Float64 tStop) {
    (void)tolDef; (void)tol; (void)stopDef; (void)tStop;
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    return core_status(a, "fmi3EnterInitializationMode",
                       arm_core_setup(&a->d, tStart, ARM_ERR(a)) || arm_core_enter_init(&a->d, ARM_ERR(a)));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance inst) {
    arm3_instance *a = (arm3_instance *)inst;
    return a ? core_status(a, "fmi3ExitInitializationMode", arm_core_exit_init(&a->d, ARM_ERR(a))) : fmi3Error;
}

fmi3Status fmi3EnterStepMode(fmi3Instance inst) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    return a->d.mode == ARM_ST_STEP ? fmi3OK : fmi3_fail(inst, "fmi3EnterStepMode", "not initialized");
}

fmi3Status fmi3Terminate(fmi3Instance inst) {
    arm3_instance *a = (arm3_instance *)inst;
    return a ? core_status(a, "fmi3Terminate", arm_core_terminate(&a->d, ARM_ERR(a))) : fmi3Error;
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
            if (arm_core_refresh_qdd(&a->d, ARM_ERR(a))) return fmi3_fail(inst, "fmi3GetFloat64", "%s", a->err);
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
    size_t m = 0;
    for (size_t k = 0; k < nvr; ++k) {
        if (vr[k] == ARM_VR_TIME) return fmi3_fail(inst, "fmi3SetFloat64", "time cannot be set");
        for (size_t e = 0; e < arm3_extent(vr[k]); ++e, ++m)
            if (arm_core_set_real(&a->d, vr[k] + (unsigned)e, v[m], ARM_ERR(a)))
                return fmi3_fail(inst, "fmi3SetFloat64", "%s", a->err);
    }
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 v[], size_t nv) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    for (size_t k = 0; k < nvr && k < nv; ++k) {
        if (vr[k] != ARM_VR_N_SUBSTEPS) return fmi3_fail(inst, "fmi3GetInt32", "unknown Int32 value reference %u", (unsigned)vr[k]);
        v[k] = a->d.n_substeps;
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 v[], size_t nv) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    for (size_t k = 0; k < nvr && k < nv; ++k) {
        if (vr[k] != ARM_VR_N_SUBSTEPS) return fmi3_fail(inst, "fmi3SetInt32", "unknown Int32 value reference %u", (unsigned)vr[k]);
        if (arm_core_set_substeps(&a->d, v[k], ARM_ERR(a))) return fmi3_fail(inst, "fmi3SetInt32", "%s", a->err);
    }
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance inst, fmi3Float64 t, fmi3Float64 H, fmi3Boolean noSetPrior,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    (void)noSetPrior;
    arm3_instance *a = (arm3_instance *)inst;
    if (!a) return fmi3Error;
    int rc = arm_core_do_step(&a->d, t, H, ARM_ERR(a));
    fmi3_plain_step_flags(eventHandlingNeeded, terminateSimulation, earlyReturn);
    if (lastSuccessfulTime) *lastSuccessfulTime = a->d.time;
    return core_status(a, "fmi3DoStep", rc);
}

/* FMU state: arm_core_state_* (a heap copy of arm_data). */
fmi3Status fmi3GetFMUState(fmi3Instance inst, fmi3FMUState *s) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a || !s) return fmi3Error;
    return core_status(a, "fmi3GetFMUState", arm_core_state_get(&a->d, s, ARM_ERR(a)));
}
fmi3Status fmi3SetFMUState(fmi3Instance inst, fmi3FMUState s) {
    arm3_instance *a = (arm3_instance *)inst;
    if (!a || !s) return fmi3Error;
    arm_core_state_set(&a->d, s);
    return fmi3OK;
}
fmi3Status fmi3FreeFMUState(fmi3Instance inst, fmi3FMUState *s) {
    (void)inst;
    arm_core_state_free(s);
    return fmi3OK;
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance inst, fmi3FMUState s, size_t *size) {
    (void)inst; (void)s;
    *size = arm_core_state_size();
    return fmi3OK;
}
fmi3Status fmi3SerializeFMUState(fmi3Instance inst, fmi3FMUState s, fmi3Byte bytes[], size_t size) {
    char err[300]; /* inst may be NULL here */
    if (!arm_core_state_serialize(s, bytes, size, err, sizeof err)) return fmi3OK;
    return fmi3_fail(inst, "fmi3SerializeFMUState", "%s", err);
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance inst, const fmi3Byte bytes[], size_t size, fmi3FMUState *s) {
    char err[300]; /* inst may be NULL here */
    if (!arm_core_state_deserialize(bytes, size, s, err, sizeof err)) return fmi3OK;
    return fmi3_fail(inst, "fmi3DeserializeFMUState", "%s", err);
}

#include "fmi3_unsupported.inc"
