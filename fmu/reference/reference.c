/* FMI 2.0 co-simulation FMU of the joint reference: hold, cubic move, hold.
 *
 * Outputs q_ref[j], qd_ref[j], qdd_ref[j] (j = 1 .. REF_N) at the FMU's time t,
 * the same float64 operations as controller/trajectory.py CubicTrajectory:
 *   t <= t_hold:                q_start, 0, 0
 *   t >= t_hold + t_move:       q_goal, 0, 0
 *   else, s = (t - t_hold) / T: q_start + s^2 (3 - 2 s) d, 6 s (1 - s) / T d, (6 - 12 s) / T^2 d
 * with d = q_goal - q_start, T = t_move. The communication step H is fixed (the
 * first one); the FMU's time after k steps is t_start + k H, computed so and not
 * accumulated from the master's time points (a sum of k steps of 0.002 s drifts
 * by ulps and would move the acceleration jump at t_hold by one step). After
 * fmi2DoStep the outputs are those at the new time; in Initialization Mode those
 * at the start time. A hold is q_goal = q_start. Only libc is used. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define REF_N 7
#define REF_GUID "{9b1f6a40-3c2e-4d57-8e0a-5f2b7c1d0e07}"
/* value references (modelDescription.xml) */
#define VR_T_HOLD 1
#define VR_T_MOVE 2
#define VR_Q_START 100 /* + j, j = 1 .. REF_N */
#define VR_Q_GOAL 200
#define VR_Q_REF 300
#define VR_QD_REF 400
#define VR_QDD_REF 500

typedef enum { ST_INSTANTIATED, ST_INIT, ST_STEP, ST_TERMINATED, ST_ERROR } ref_mode;

typedef struct {
    double t_hold, t_move, t_start, time, h; /* h: the fixed communication step, 0 before the first */
    long k;                                 /* steps done */
    double q_start[REF_N], q_goal[REF_N], q[REF_N], qd[REF_N], qdd[REF_N];
    ref_mode mode;
    fmi2CallbackFunctions cb;
    char name[128];
} ref_instance;

static fmi2Status fail(ref_instance *r, const char *fn, const char *fmt, ...) {
    char buf[512];
    int k;
    va_list ap;
    if (!r || !r->cb.logger) return fmi2Error;
    k = snprintf(buf, sizeof buf, "%s: ", fn);
    va_start(ap, fmt);
    vsnprintf(buf + k, sizeof buf - (size_t)k, fmt, ap);
    va_end(ap);
    r->cb.logger(r->cb.componentEnvironment, r->name, fmi2Error, "logStatusError", "%s", buf);
    return fmi2Error;
}

static const char *mode_name(ref_mode m) {
    switch (m) {
    case ST_INSTANTIATED: return "instantiated";
    case ST_INIT: return "initialization mode";
    case ST_STEP: return "step mode";
    case ST_TERMINATED: return "terminated";
    default: return "error";
    }
}

static void evaluate(ref_instance *r) {
    const double t = r->time, T = r->t_move;
    int j;
    if (t <= r->t_hold || t >= r->t_hold + T) {
        const double *q = t <= r->t_hold ? r->q_start : r->q_goal;
        for (j = 0; j < REF_N; j++) { r->q[j] = q[j]; r->qd[j] = 0.0; r->qdd[j] = 0.0; }
        return;
    }
    {
        const double s = (t - r->t_hold) / T;
        const double pos = s * s * (3.0 - 2.0 * s), vel = 6.0 * s * (1.0 - s) / T, acc = (6.0 - 12.0 * s) / (T * T);
        for (j = 0; j < REF_N; j++) {
            const double d = r->q_goal[j] - r->q_start[j];
            r->q[j] = r->q_start[j] + pos * d;
            r->qd[j] = vel * d;
            r->qdd[j] = acc * d;
        }
    }
}

/* Start values of the parameters (the modelDescription's), instantiated, outputs at them. */
static void set_start_values(ref_instance *r) {
    r->t_hold = 1.0;
    r->t_move = 5.0;
    r->mode = ST_INSTANTIATED;
    evaluate(r);
}

/* 0 when r is in mode m; else logs "fn: rule (the instance is <its mode>)" and returns -1. */
static int check_mode(ref_instance *r, const char *fn, ref_mode m, const char *rule) {
    if (r->mode == m) return 0;
    fail(r, fn, "%s (the instance is %s)", rule, mode_name(r->mode));
    return -1;
}
#define ONLY_INSTANTIATED "only allowed in the instantiated state"
#define ONLY_STEP "only allowed in step mode"

static double *real_ref(ref_instance *r, fmi2ValueReference vr, int *is_param) {
    *is_param = 1;
    if (vr == VR_T_HOLD) return &r->t_hold;
    if (vr == VR_T_MOVE) return &r->t_move;
#define ARR(base, arr, p) if (vr > (base) && vr <= (base) + REF_N) { *is_param = (p); return &(arr)[vr - (base) - 1]; }
    ARR(VR_Q_START, r->q_start, 1)
    ARR(VR_Q_GOAL, r->q_goal, 1)
    ARR(VR_Q_REF, r->q, 0)
    ARR(VR_QD_REF, r->qd, 0)
    ARR(VR_QDD_REF, r->qdd, 0)
#undef ARR
    return NULL;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    (void)on; (void)n; (void)cats;
    return c ? fmi2OK : fmi2Error;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String location,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    ref_instance tmp, *r;
    (void)location; (void)visible; (void)logging;
    if (!cb) return NULL;
    memset(&tmp, 0, sizeof tmp);
    tmp.cb = *cb;
    snprintf(tmp.name, sizeof tmp.name, "%s", name ? name : "reference");
    if (type != fmi2CoSimulation) {
        fail(&tmp, "fmi2Instantiate", "co-simulation only");
        return NULL;
    }
    if (!guid || strcmp(guid, REF_GUID) != 0) {
        fail(&tmp, "fmi2Instantiate", "GUID %s does not match %s (rebuild the FMU)", guid ? guid : "(null)", REF_GUID);
        return NULL;
    }
    r = (ref_instance *)calloc(1, sizeof *r);
    if (!r) return NULL;
    *r = tmp;
    set_start_values(r);
    return r;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real tStart,
                               fmi2Boolean stopDef, fmi2Real tStop) {
    ref_instance *r = (ref_instance *)c;
    (void)tolDef; (void)tol; (void)stopDef; (void)tStop;
    if (!r || check_mode(r, "fmi2SetupExperiment", ST_INSTANTIATED, ONLY_INSTANTIATED)) return fmi2Error;
    r->t_start = r->time = tStart;
    evaluate(r);
    return fmi2OK;
}

/* A life-cycle call that only changes the mode: from mode `from` (else the error "fn: rule ...") to `to`. */
static fmi2Status move_mode(fmi2Component c, const char *fn, ref_mode from, const char *rule, ref_mode to) {
    ref_instance *r = (ref_instance *)c;
    if (!r || check_mode(r, fn, from, rule)) return fmi2Error;
    r->mode = to;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    return move_mode(c, "fmi2EnterInitializationMode", ST_INSTANTIATED, ONLY_INSTANTIATED, ST_INIT);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    ref_instance *r = (ref_instance *)c;
    if (!r || check_mode(r, "fmi2ExitInitializationMode", ST_INIT, "not in initialization mode")) return fmi2Error;
    if (!(isfinite(r->t_hold) && r->t_hold >= 0.0 && isfinite(r->t_move) && r->t_move > 0.0)) {
        r->mode = ST_ERROR;
        return fail(r, "fmi2ExitInitializationMode", "t_hold = %g s must be >= 0 and t_move = %g s > 0",
                    r->t_hold, r->t_move);
    }
    r->mode = ST_STEP;
    evaluate(r);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { return move_mode(c, "fmi2Terminate", ST_STEP, ONLY_STEP, ST_TERMINATED); }

fmi2Status fmi2Reset(fmi2Component c) {
    ref_instance *r = (ref_instance *)c;
    fmi2CallbackFunctions cb;
    char name[128];
    if (!r) return fmi2Error;
    cb = r->cb;
    memcpy(name, r->name, sizeof name);
    memset(r, 0, sizeof *r);
    r->cb = cb;
    memcpy(r->name, name, sizeof name);
    set_start_values(r);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    ref_instance *r = (ref_instance *)c;
    size_t k;
    int p;
    if (!r) return fmi2Error;
    for (k = 0; k < n; k++) {
        double *x = real_ref(r, vr[k], &p);
        if (!x) return fail(r, "fmi2GetReal", "unknown Real value reference %u", (unsigned)vr[k]);
        v[k] = *x;
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    ref_instance *r = (ref_instance *)c;
    size_t k;
    int p;
    if (!r) return fmi2Error;
    for (k = 0; k < n; k++) {
        double *x = real_ref(r, vr[k], &p);
        if (!x) return fail(r, "fmi2SetReal", "unknown Real value reference %u", (unsigned)vr[k]);
        if (!p) return fail(r, "fmi2SetReal", "value reference %u is an output", (unsigned)vr[k]);
        if (r->mode != ST_INSTANTIATED && r->mode != ST_INIT)
            return fail(r, "fmi2SetReal", "parameter (value reference %u) is fixed after initialization",
                        (unsigned)vr[k]);
        if (!isfinite(v[k])) return fail(r, "fmi2SetReal", "value reference %u: value is not finite", (unsigned)vr[k]);
        *x = v[k];
    }
    if (r->mode == ST_INIT || r->mode == ST_INSTANTIATED) {
        if (r->t_move > 0.0) evaluate(r);
    }
    return fmi2OK;
}

#define NO_VARS(T, fn, type)                                                                        \
    fmi2Status fn(fmi2Component c, const fmi2ValueReference vr[], size_t n, T v[]) {                \
        (void)vr; (void)v;                                                                          \
        return n ? fail((ref_instance *)c, #fn, "the FMU has no " type " variables") : fmi2OK;     \
    }
NO_VARS(fmi2Integer, fmi2GetInteger, "Integer")
NO_VARS(const fmi2Integer, fmi2SetInteger, "Integer")
NO_VARS(fmi2Boolean, fmi2GetBoolean, "Boolean")
NO_VARS(const fmi2Boolean, fmi2SetBoolean, "Boolean")
NO_VARS(fmi2String, fmi2GetString, "String")
NO_VARS(const fmi2String, fmi2SetString, "String")

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; return fail((ref_instance *)c, "fmi2GetFMUstate", "not supported"); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)s; return fail((ref_instance *)c, "fmi2SetFMUstate", "not supported"); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; return fail((ref_instance *)c, "fmi2FreeFMUstate", "not supported"); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { (void)s; (void)n; return fail((ref_instance *)c, "fmi2SerializedFMUstateSize", "not supported"); }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { (void)s; (void)b; (void)n; return fail((ref_instance *)c, "fmi2SerializeFMUstate", "not supported"); }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { (void)b; (void)n; (void)s; return fail((ref_instance *)c, "fmi2DeSerializeFMUstate", "not supported"); }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[],
                                        size_t nz, const fmi2Real dv[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    return fail((ref_instance *)c, "fmi2GetDirectionalDerivative", "not supported");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]) {
    (void)vr; (void)n; (void)o; (void)v;
    return fail((ref_instance *)c, "fmi2SetRealInputDerivatives", "the FMU has no inputs");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]) {
    (void)vr; (void)n; (void)o; (void)v;
    return fail((ref_instance *)c, "fmi2GetRealOutputDerivatives", "not supported (maxOutputDerivativeOrder = 0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real H, fmi2Boolean noSetPrior) {
    ref_instance *r = (ref_instance *)c;
    (void)noSetPrior;
    if (!r || check_mode(r, "fmi2DoStep", ST_STEP, ONLY_STEP)) return fmi2Error;
    if (!(H > 0.0)) return fail(r, "fmi2DoStep", "communication step size %g must be > 0", H);
    if (r->k == 0) r->h = H;
    if (fabs(H - r->h) > 1e-9 * r->h)
        return fail(r, "fmi2DoStep", "communication step size %.17g s differs from the first one, %.17g s "
                    "(fixed step only)", H, r->h);
    if (fabs(t - r->time) > 1e-3 * r->h)
        return fail(r, "fmi2DoStep", "communication point %.17g s is not the FMU time %.17g s (steps must be "
                    "consecutive)", t, r->time);
    r->k += 1;
    r->time = r->t_start + (double)r->k * r->h;
    evaluate(r);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return fail((ref_instance *)c, "fmi2CancelStep", "doStep is never asynchronous"); }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) { (void)s; (void)v; return fail((ref_instance *)c, "fmi2GetStatus", "not supported"); }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    ref_instance *r = (ref_instance *)c;
    if (r && s == fmi2LastSuccessfulTime && v) { *v = r->time; return fmi2OK; }
    return fail(r, "fmi2GetRealStatus", "only fmi2LastSuccessfulTime is supported");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) { (void)s; (void)v; return fail((ref_instance *)c, "fmi2GetIntegerStatus", "not supported"); }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    ref_instance *r = (ref_instance *)c;
    if (r && s == fmi2Terminated && v) { *v = fmi2False; return fmi2OK; }
    return fail(r, "fmi2GetBooleanStatus", "only fmi2Terminated is supported");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) { (void)s; (void)v; return fail((ref_instance *)c, "fmi2GetStringStatus", "not supported"); }
