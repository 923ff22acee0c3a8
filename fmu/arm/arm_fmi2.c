/* FMI 2.0 co-simulation interface of the robot-arm FMU.
 *
 * Plain FMI C API: no dependency on any master (fmpy or other). The model and
 * its stepping live in arm_core.c / arm_dynamics.c; value references and
 * defaults in the generated arm_params.h / modelDescription.xml
 * (fmu/arm_model.py). */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "arm_core.h"

typedef struct {
    arm_data d;
    fmi2CallbackFunctions cb;
    char *name;
    int logging;
    char err[300];  /* the message of the last arm_core call that failed */
} arm_instance;

static void log_msg(arm_instance *a, fmi2Status st, const char *cat, const char *fmt, ...) {
    if (!a || !a->cb.logger) return;
    if (st == fmi2OK && !a->logging) return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    a->cb.logger(a->cb.componentEnvironment, a->name, st, cat, "%s", buf);
}

static fmi2Status fail(arm_instance *a, const char *fn, const char *fmt, ...) {
    char buf[400];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    log_msg(a, fmi2Error, "logStatusError", "%s: %s", fn, buf);
    return fmi2Error;
}

/* The status of an arm_core call given a->err (ARM_ERR): fmi2OK when it returned 0, else its message
 * logged under fn. */
#define ARM_ERR(a) (a)->err, sizeof (a)->err
static fmi2Status core_status(arm_instance *a, const char *fn, int rc) {
    return rc ? fail(a, fn, "%s", a->err) : fmi2OK;
}

/* ---------------------------------------------------------------- common functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    (void)n; (void)cats;
    if (!c) return fmi2Error;
    ((arm_instance *)c)->logging = on ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String location,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    (void)location; (void)visible;
    if (!cb || !name) return NULL;
    arm_instance tmp = {0};
    tmp.cb = *cb;
    tmp.name = (char *)name;
    if (type != fmi2CoSimulation) {
        log_msg(&tmp, fmi2Error, "logStatusError", "fmi2Instantiate: %s supports co-simulation only", ARM_MODEL_IDENTIFIER);
        return NULL;
    }
    if (!guid || strcmp(guid, ARM_GUID) != 0) {
        log_msg(&tmp, fmi2Error, "logStatusError", "fmi2Instantiate: GUID %s does not match %s (rebuild the FMU)",
                guid ? guid : "(null)", ARM_GUID);
        return NULL;
    }
    arm_instance *a = (arm_instance *)calloc(1, sizeof *a);
    if (!a) return NULL;
    a->cb = *cb;
    a->name = (char *)malloc(strlen(name) + 1);
    if (!a->name) { free(a); return NULL; }
    strcpy(a->name, name);
    a->logging = logging ? 1 : 0;
    arm_core_defaults(&a->d);
    return a;
}

void fmi2FreeInstance(fmi2Component c) {
    arm_instance *a = (arm_instance *)c;
    if (!a) return;
    free(a->name);
    free(a);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real tStart,
                               fmi2Boolean stopDef, fmi2Real tStop) {
    (void)tolDef; (void)tol; (void)stopDef; (void)tStop;
    arm_instance *a = (arm_instance *)c;
    return a ? core_status(a, "fmi2SetupExperiment", arm_core_setup(&a->d, tStart, ARM_ERR(a))) : fmi2Error;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    arm_instance *a = (arm_instance *)c;
    return a ? core_status(a, "fmi2EnterInitializationMode", arm_core_enter_init(&a->d, ARM_ERR(a))) : fmi2Error;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    arm_instance *a = (arm_instance *)c;
    return a ? core_status(a, "fmi2ExitInitializationMode", arm_core_exit_init(&a->d, ARM_ERR(a))) : fmi2Error;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    arm_instance *a = (arm_instance *)c;
    return a ? core_status(a, "fmi2Terminate", arm_core_terminate(&a->d, ARM_ERR(a))) : fmi2Error;
}

fmi2Status fmi2Reset(fmi2Component c) {
    arm_instance *a = (arm_instance *)c;
    if (!a) return fmi2Error;
    arm_core_defaults(&a->d);
    return fmi2OK;
}

static int vr_ok(fmi2ValueReference vr) { return vr < ARM_N_REALS; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    arm_instance *a = (arm_instance *)c;
    if (!a) return fmi2Error;
    for (size_t k = 0; k < n; ++k) {
        if (vr[k] >= ARM_VR_QDD && vr[k] < ARM_VR_QDD + ARM_N && !a->d.qdd_valid) {
            if (arm_core_refresh_qdd(&a->d, ARM_ERR(a))) return fail(a, "fmi2GetReal", "%s", a->err);
            break;
        }
    }
    for (size_t k = 0; k < n; ++k) {
        if (!vr_ok(vr[k])) return fail(a, "fmi2GetReal", "unknown Real value reference %u", (unsigned)vr[k]);
        v[k] = a->d.r[vr[k]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    arm_instance *a = (arm_instance *)c;
    if (!a) return fmi2Error;
    for (size_t k = 0; k < n; ++k)
        if (arm_core_set_real(&a->d, vr[k], v[k], ARM_ERR(a))) return fail(a, "fmi2SetReal", "%s", a->err);
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    arm_instance *a = (arm_instance *)c;
    if (!a) return fmi2Error;
    for (size_t k = 0; k < n; ++k) {
        if (vr[k] != ARM_VR_N_SUBSTEPS) return fail(a, "fmi2GetInteger", "unknown Integer value reference %u", (unsigned)vr[k]);
        v[k] = a->d.n_substeps;
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    arm_instance *a = (arm_instance *)c;
    if (!a) return fmi2Error;
    for (size_t k = 0; k < n; ++k) {
        if (vr[k] != ARM_VR_N_SUBSTEPS) return fail(a, "fmi2SetInteger", "unknown Integer value reference %u", (unsigned)vr[k]);
        if (arm_core_set_substeps(&a->d, v[k], ARM_ERR(a))) return fail(a, "fmi2SetInteger", "%s", a->err);
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)vr; (void)v;
    return n ? fail((arm_instance *)c, "fmi2GetBoolean", "the FMU has no Boolean variables") : fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)vr; (void)v;
    return n ? fail((arm_instance *)c, "fmi2SetBoolean", "the FMU has no Boolean variables") : fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)vr; (void)v;
    return n ? fail((arm_instance *)c, "fmi2GetString", "the FMU has no String variables") : fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)vr; (void)v;
    return n ? fail((arm_instance *)c, "fmi2SetString", "the FMU has no String variables") : fmi2OK;
}

/* FMU state: arm_core_state_* (a heap copy of arm_data). */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) {
    arm_instance *a = (arm_instance *)c;
    if (!a || !s) return fmi2Error;
    return core_status(a, "fmi2GetFMUstate", arm_core_state_get(&a->d, s, ARM_ERR(a)));
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) {
    arm_instance *a = (arm_instance *)c;
    if (!a || !s) return fmi2Error;
    arm_core_state_set(&a->d, s);
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) {
    (void)c;
    arm_core_state_free(s);
    return fmi2OK;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size) {
    (void)c; (void)s;
    *size = arm_core_state_size();
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte bytes[], size_t size) {
    char err[300]; /* c may be NULL here */
    if (!arm_core_state_serialize(s, bytes, size, err, sizeof err)) return fmi2OK;
    return fail((arm_instance *)c, "fmi2SerializeFMUstate", "%s", err);
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *s) {
    char err[300]; /* c may be NULL here */
    if (!arm_core_state_deserialize(bytes, size, s, err, sizeof err)) return fmi2OK;
    return fail((arm_instance *)c, "fmi2DeSerializeFMUstate", "%s", err);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    return fail((arm_instance *)c, "fmi2GetDirectionalDerivative", "not provided (providesDirectionalDerivative=false)");
}

/* ---------------------------------------------------------------- co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real v[]) {
    (void)vr; (void)n; (void)order; (void)v;
    return fail((arm_instance *)c, "fmi2SetRealInputDerivatives", "not supported (canInterpolateInputs=false)");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real v[]) {
    (void)vr; (void)n; (void)order; (void)v;
    return fail((arm_instance *)c, "fmi2GetRealOutputDerivatives", "not supported (maxOutputDerivativeOrder=0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real H, fmi2Boolean noSetPrior) {
    (void)noSetPrior;
    arm_instance *a = (arm_instance *)c;
    return a ? core_status(a, "fmi2DoStep", arm_core_do_step(&a->d, t, H, ARM_ERR(a))) : fmi2Error;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return fail((arm_instance *)c, "fmi2CancelStep", "doStep never runs asynchronously");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    (void)s; (void)v;
    return fail((arm_instance *)c, "fmi2GetStatus", "not supported");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    arm_instance *a = (arm_instance *)c;
    if (a && s == fmi2LastSuccessfulTime) { *v = a->d.time; return fmi2OK; }
    return fail(a, "fmi2GetRealStatus", "only fmi2LastSuccessfulTime is supported");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    (void)s; (void)v;
    return fail((arm_instance *)c, "fmi2GetIntegerStatus", "not supported");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    arm_instance *a = (arm_instance *)c;
    if (a && s == fmi2Terminated) { *v = fmi2False; return fmi2OK; }
    return fail(a, "fmi2GetBooleanStatus", "only fmi2Terminated is supported");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    (void)s; (void)v;
    return fail((arm_instance *)c, "fmi2GetStringStatus", "not supported");
}
