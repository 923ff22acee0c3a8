/*
 * FMI 2.0 co-simulation wrapper of the SMCSPO + ES controller (smcspo_core.c).
 *
 * Step semantics (see the README section "The controller as an FMU"):
 * the controller is sampled-data with period dt. A *sample* of step k maps
 * the inputs present at communication point t_k to the outputs of step k
 * (tau_k, ...) without changing the state; fmi2DoStep(t_k, dt) commits it
 * (advances observer, cost window and ES to k+1). A sample is taken
 *   - when an output is read after an input was set at t_k (direct
 *     feedthrough: a Gauss-Seidel master gets tau_k before stepping), or
 *   - at the latest by fmi2DoStep(t_k, dt), from the inputs set before it.
 * After fmi2DoStep returns, the outputs stay those of step k (the torque to
 * hold over [t_k, t_k+1]) until an input is set again. So both
 *   set q_k -> doStep(t_k) -> get tau_k -> plant doStep with tau_k   and
 *   set q_k -> get tau_k -> doStep(t_k) -> plant doStep with tau_k
 * reproduce the Python controller's lock-step exactly.
 * The communication step size must equal the parameter dt.
 *
 * Only libc and libm are used.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "smcspo_core.h"
#include "smcspo_vr.h"

typedef enum { MODE_INSTANTIATED, MODE_INIT, MODE_STEP, MODE_TERMINATED, MODE_ERROR } smcspo_mode;

typedef struct {
    smcspo_params p;
    smcspo_state s;
    smcspo_inputs u;
    smcspo_outputs y;        /* outputs shown by fmi2Get* */
    smcspo_state next;       /* state at k+1 of the pending sample */
    double f_new[SMCSPO_N];  /* cost integrand f(k) of the pending sample */
    int pending;             /* y/next/f_new hold a sample of step s.k not yet committed */
    int inputs_dirty;        /* an input was set since the last sample */
    int sampled_once;        /* any sample taken since initialisation */
    double t_start;
    long ring_len;           /* doubles in ring */
} smcspo_core_state;

typedef struct {
    smcspo_core_state c;
    double *ring;            /* cost history, n_joints * window_samples doubles */
    smcspo_mode mode;
    int logging_on;
    char *instance_name;
    fmi2CallbackFunctions cb;
} smcspo_instance;

/* ---------- logging ---------- */

static void log_msg(smcspo_instance *inst, fmi2Status status, const char *category, const char *fmt, ...) {
    char buf[1024];
    va_list ap;
    size_t i;
    if (!inst || !inst->cb.logger) return;
    if (status == fmi2OK && !inst->logging_on) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    for (i = 0; buf[i]; i++)
        if (buf[i] == '%') buf[i] = '#'; /* the message is passed as a format string */
    inst->cb.logger(inst->cb.componentEnvironment, inst->instance_name, status, category, buf);
}

#define LOG_ERROR(inst, ...) log_msg((inst), fmi2Error, "logStatusError", __VA_ARGS__)

static fmi2Status fail(smcspo_instance *inst, const char *fn, const char *fmt, const char *detail) {
    LOG_ERROR(inst, fmt, fn, detail);
    return fmi2Error;
}

static void guid_of_build(char *guid, size_t size) {
    snprintf(guid, size, SMCSPO_GUID_FORMAT, SMCSPO_MAX_JOINTS);
}

/* ---------- defaults (start values, as in modelDescription.xml) ---------- */

static void set_start_values(smcspo_core_state *c) {
    smcspo_params *p = &c->p;
    int j;
    memset(c, 0, sizeof *c);
    p->n_joints = SMCSPO_MAX_JOINTS;
    p->dt = SMCSPO_START_DT;
    for (j = 0; j < SMCSPO_N; j++) {
        p->J[j] = SMCSPO_START_J;
        p->B[j] = SMCSPO_START_B;
        p->eps_o[j] = SMCSPO_START_EPS_O;
        p->eps_c[j] = SMCSPO_START_EPS_C;
        p->tau_max[j] = SMCSPO_START_TAU_MAX;
        p->lambda_d_ini[j] = SMCSPO_START_LAMBDA_D_INI;
        p->lambda_min[j] = SMCSPO_START_LAMBDA_MIN;
        p->lambda_max[j] = SMCSPO_START_LAMBDA_MAX;
    }
    p->es_enabled = SMCSPO_START_ES_ENABLED;
    p->es_mode = SMCSPO_ES_PER_JOINT;
    p->shared_cost_joint = 0;
    p->h = SMCSPO_START_H;
    p->omega = SMCSPO_START_OMEGA;
    p->omega_unit = SMCSPO_OMEGA_RAD_PER_SAMPLE;
    p->alpha = SMCSPO_START_ALPHA;
    p->gamma = SMCSPO_START_GAMMA;
    p->cost = SMCSPO_START_COST;
    p->cost_unit = SMCSPO_COST_UNIT_RAD;
    p->w1 = SMCSPO_START_W1;
    p->w2 = SMCSPO_START_W2;
    p->w3 = SMCSPO_START_W3;
    p->window_samples = 1;
    p->lambda_start = SMCSPO_START_LAMBDA_START;
    p->t_start = SMCSPO_START_T_START;
    p->fade_start = SMCSPO_START_FADE_START;
    p->fade_end = SMCSPO_START_FADE_END;
    p->es_update = SMCSPO_ES_UPDATE_SAMPLE;
    p->cycle_samples = 0;
    p->cycle_offset = 0;
    p->cycle_target = SMCSPO_START_CYCLE_TARGET;
    p->cycle_settle = SMCSPO_START_CYCLE_SETTLE;
    p->cycle_rearm = SMCSPO_START_CYCLE_REARM;
}

/* ---------- value references ---------- */

typedef enum { K_NONE, K_PARAM, K_INPUT, K_OUTPUT } var_kind;

/* Per-joint index of vr in the array starting at base, or -1. */
static int joint_of(fmi2ValueReference vr, unsigned base) {
    if (vr > base && vr <= base + SMCSPO_MAX_JOINTS) return (int)(vr - base - 1);
    return -1;
}

static double *real_ref(smcspo_core_state *c, fmi2ValueReference vr, var_kind *kind) {
    int j;
    smcspo_params *p = &c->p;
    *kind = K_PARAM;
    switch (vr) {
    case VR_DT: return &p->dt;
    case VR_H: return &p->h;
    case VR_OMEGA: return &p->omega;
    case VR_ALPHA: return &p->alpha;
    case VR_GAMMA: return &p->gamma;
    case VR_W1: return &p->w1;
    case VR_W2: return &p->w2;
    case VR_W3: return &p->w3;
    case VR_LAMBDA_START: return &p->lambda_start;
    case VR_T_START: return &p->t_start;
    case VR_FADE_START: return &p->fade_start;
    case VR_FADE_END: return &p->fade_end;
    case VR_CYCLE_TARGET: return &p->cycle_target;
    case VR_CYCLE_SETTLE: return &p->cycle_settle;
    case VR_CYCLE_REARM: return &p->cycle_rearm;
    default: break;
    }
#define ARR(base, arr, k) if ((j = joint_of(vr, (base))) >= 0) { *kind = (k); return &(arr)[j]; }
    ARR(VR_J, p->J, K_PARAM)
    ARR(VR_B, p->B, K_PARAM)
    ARR(VR_EPS_O, p->eps_o, K_PARAM)
    ARR(VR_EPS_C, p->eps_c, K_PARAM)
    ARR(VR_TAU_MAX, p->tau_max, K_PARAM)
    ARR(VR_LAMBDA_D_INI, p->lambda_d_ini, K_PARAM)
    ARR(VR_LAMBDA_MIN, p->lambda_min, K_PARAM)
    ARR(VR_LAMBDA_MAX, p->lambda_max, K_PARAM)
    ARR(VR_Q, c->u.q, K_INPUT)
    ARR(VR_QD, c->u.qd, K_INPUT)
    ARR(VR_Q_REF, c->u.q_ref, K_INPUT)
    ARR(VR_QD_REF, c->u.qd_ref, K_INPUT)
    ARR(VR_QDD_REF, c->u.qdd_ref, K_INPUT)
    ARR(VR_TAU, c->y.tau, K_OUTPUT)
    ARR(VR_TAU_CMD, c->y.tau_cmd, K_OUTPUT)
    ARR(VR_LAMBDA_D, c->y.lambda_d, K_OUTPUT)
    ARR(VR_LAMBDA_HAT, c->y.lambda_hat, K_OUTPUT)
    ARR(VR_COST_J, c->y.cost, K_OUTPUT)
    ARR(VR_COST_HP, c->y.cost_hp, K_OUTPUT)
    ARR(VR_XHAT1, c->y.xhat1, K_OUTPUT)
    ARR(VR_XHAT2, c->y.xhat2, K_OUTPUT)
    ARR(VR_XHAT3, c->y.xhat3, K_OUTPUT)
    ARR(VR_PSI_HAT, c->y.psi_hat, K_OUTPUT)
    ARR(VR_S_HAT, c->y.s_hat, K_OUTPUT)
    *kind = K_NONE;
    return NULL;
}

static int *int_ref(smcspo_core_state *c, fmi2ValueReference vr, var_kind *kind) {
    int j;
    smcspo_params *p = &c->p;
    *kind = K_PARAM;
    switch (vr) {
    case VR_N_JOINTS: return &p->n_joints;
    case VR_ES_MODE: return &p->es_mode;
    case VR_SHARED_COST_JOINT: return &p->shared_cost_joint;
    case VR_OMEGA_UNIT: return &p->omega_unit;
    case VR_COST: return &p->cost;
    case VR_COST_UNIT: return &p->cost_unit;
    case VR_WINDOW_SAMPLES: return &p->window_samples;
    case VR_ES_UPDATE: return &p->es_update;
    case VR_CYCLE_SAMPLES: return &p->cycle_samples;
    case VR_CYCLE_OFFSET: return &p->cycle_offset;
    case VR_ES_ENABLED: return &p->es_enabled; /* Boolean */
    default: break;
    }
    ARR(VR_SATURATED, c->y.saturated, K_OUTPUT) /* Boolean */
#undef ARR
    *kind = K_NONE;
    return NULL;
}

/* ---------- sampling ---------- */

static int params_ok(smcspo_instance *inst, const char *fn) {
    char msg[512];
    if (smcspo_validate(&inst->c.p, msg, sizeof msg) != 0) {
        LOG_ERROR(inst, "%s: invalid parameter: %s", fn, msg);
        return 0;
    }
    return 1;
}

/* Take the sample of step s.k from the current inputs (does not commit).
 * Returns 0, or -1 (logged) for a non-finite input or a diverged state. */
static int take_sample(smcspo_instance *inst, const char *fn) {
    smcspo_core_state *c = &inst->c;
    static const char *names[5] = {"q", "qd", "q_ref", "qd_ref", "qdd_ref"};
    const double *arrs[5];
    int a, j;
    arrs[0] = c->u.q; arrs[1] = c->u.qd; arrs[2] = c->u.q_ref; arrs[3] = c->u.qd_ref; arrs[4] = c->u.qdd_ref;
    for (a = 0; a < 5; a++)
        for (j = 0; j < c->p.n_joints; j++)
            if (!isfinite(arrs[a][j])) {
                LOG_ERROR(inst, "%s: input %s[%d] = %g is not finite (step k = %ld)", fn, names[a], j + 1,
                          arrs[a][j], c->s.k);
                return -1;
            }
    if (inst->mode == MODE_INIT) { /* preview of step 0 from the parameters set so far */
        smcspo_state s0;
        smcspo_reset(&c->p, &s0, NULL);
        smcspo_sample(&c->p, &s0, NULL, &c->u, &c->y, &c->next, c->f_new);
    } else {
        smcspo_sample(&c->p, &c->s, inst->ring, &c->u, &c->y, &c->next, c->f_new);
    }
    for (j = 0; j < c->p.n_joints; j++)
        if (!(isfinite(c->y.tau_cmd[j]) && isfinite(c->next.xhat1[j]) && isfinite(c->next.xhat2[j]) &&
              isfinite(c->next.xhat3[j]) && isfinite(c->next.lambda_d[j]) && isfinite(c->y.cost[j]))) {
            LOG_ERROR(inst, "%s: the controller state of joint %d became non-finite (diverged) at step k = %ld; "
                      "check J, B, eps_o, eps_c and lambda_d for this plant", fn, j + 1, c->s.k);
            return -1;
        }
    c->pending = 1;
    c->inputs_dirty = 0;
    c->sampled_once = 1;
    return 0;
}

static fmi2Status ensure_outputs(smcspo_instance *inst, const char *fn) {
    smcspo_core_state *c = &inst->c;
    if (inst->mode == MODE_INIT) {
        if (!params_ok(inst, fn)) return fmi2Error;
        if (take_sample(inst, fn) != 0) return fmi2Error;
        c->pending = 0; /* a preview only; exitInitializationMode resets */
        return fmi2OK;
    }
    if (inst->mode != MODE_STEP) return fmi2OK;
    if (!c->pending && (c->inputs_dirty || !c->sampled_once) && take_sample(inst, fn) != 0) return fmi2Error;
    return fmi2OK;
}

/* ---------- FMI 2.0 API ---------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    (void)nCategories;
    (void)categories;
    if (!inst) return fmi2Error;
    inst->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    smcspo_instance *inst;
    const char *name = instanceName ? instanceName : "smcspo_controller";
    char guid[64];
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->allocateMemory || !functions->freeMemory) return NULL;
    inst = (smcspo_instance *)functions->allocateMemory(1, sizeof *inst);
    if (!inst) return NULL;
    memset(inst, 0, sizeof *inst);
    inst->cb = *functions;
    inst->logging_on = loggingOn ? 1 : 0;
    inst->instance_name = (char *)functions->allocateMemory(strlen(name) + 1, 1);
    if (!inst->instance_name) {
        functions->freeMemory(inst);
        return NULL;
    }
    strcpy(inst->instance_name, name);
    if (fmuType != fmi2CoSimulation) {
        LOG_ERROR(inst, "fmi2Instantiate: this FMU supports co-simulation only (fmuType = fmi2CoSimulation)");
        goto fail;
    }
    guid_of_build(guid, sizeof guid);
    if (!fmuGUID || strcmp(fmuGUID, guid) != 0) {
        LOG_ERROR(inst, "fmi2Instantiate: GUID %s does not match this binary (%s); rebuild the FMU",
                  fmuGUID ? fmuGUID : "(null)", guid);
        goto fail;
    }
    set_start_values(&inst->c);
    inst->mode = MODE_INSTANTIATED;
    return inst;
fail:
    functions->freeMemory(inst->instance_name);
    functions->freeMemory(inst);
    return NULL;
}

static void free_ring(smcspo_instance *inst) {
    if (inst->ring) inst->cb.freeMemory(inst->ring);
    inst->ring = NULL;
    inst->c.ring_len = 0;
}

void fmi2FreeInstance(fmi2Component comp) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    fmi2CallbackFreeMemory fr;
    if (!inst) return;
    fr = inst->cb.freeMemory;
    free_ring(inst);
    fr(inst->instance_name);
    fr(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (!inst) return fmi2Error;
    if (inst->mode != MODE_INSTANTIATED)
        return fail(inst, "fmi2SetupExperiment", "%s: only allowed after fmi2Instantiate or fmi2Reset%s", "");
    inst->c.t_start = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    if (!inst) return fmi2Error;
    if (inst->mode != MODE_INSTANTIATED)
        return fail(inst, "fmi2EnterInitializationMode", "%s: only allowed after fmi2Instantiate or fmi2Reset%s", "");
    inst->mode = MODE_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    smcspo_core_state *c;
    long len;
    if (!inst) return fmi2Error;
    c = &inst->c;
    if (inst->mode != MODE_INIT)
        return fail(inst, "fmi2ExitInitializationMode", "%s: not in initialization mode%s", "");
    if (!params_ok(inst, "fmi2ExitInitializationMode")) {
        inst->mode = MODE_ERROR;
        return fmi2Error;
    }
    free_ring(inst);
    len = (long)c->p.n_joints * (long)c->p.window_samples;
    inst->ring = (double *)inst->cb.allocateMemory((size_t)len, sizeof(double));
    if (!inst->ring) {
        LOG_ERROR(inst, "fmi2ExitInitializationMode: cannot allocate the cost window (window_samples = %d)",
                  c->p.window_samples);
        inst->mode = MODE_ERROR;
        return fmi2Error;
    }
    c->ring_len = len;
    smcspo_reset(&c->p, &c->s, inst->ring);
    c->pending = 0;
    c->sampled_once = 0;
    c->inputs_dirty = 1;
    inst->mode = MODE_STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component comp) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    if (!inst) return fmi2Error;
    if (inst->mode != MODE_STEP) {
        LOG_ERROR(inst, "fmi2Terminate: only allowed after fmi2ExitInitializationMode (the instance is %s)",
                  inst->mode == MODE_TERMINATED ? "already terminated"
                  : inst->mode == MODE_ERROR ? "in error: call fmi2Reset or fmi2FreeInstance"
                  : "not initialized");
        return fmi2Error;
    }
    inst->mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    if (!inst) return fmi2Error;
    free_ring(inst);
    set_start_values(&inst->c);
    inst->mode = MODE_INSTANTIATED;
    return fmi2OK;
}

/* --- get --- */

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    size_t i;
    int need_outputs = 0;
    if (!inst) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        var_kind kind;
        if (!real_ref(&inst->c, vr[i], &kind)) {
            LOG_ERROR(inst, "fmi2GetReal: unknown Real value reference %u", (unsigned)vr[i]);
            return fmi2Error;
        }
        if (kind == K_OUTPUT) need_outputs = 1;
    }
    if (need_outputs && ensure_outputs(inst, "fmi2GetReal") != fmi2OK) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        var_kind kind;
        value[i] = *real_ref(&inst->c, vr[i], &kind);
    }
    return fmi2OK;
}

static fmi2Status get_ints(smcspo_instance *inst, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                           int *value, int boolean) {
    size_t i;
    int need_outputs = 0;
    for (i = 0; i < nvr; i++) {
        var_kind kind;
        int is_bool_vr = (vr[i] == VR_ES_ENABLED) || joint_of(vr[i], VR_SATURATED) >= 0;
        if (!int_ref(&inst->c, vr[i], &kind) || is_bool_vr != boolean) {
            LOG_ERROR(inst, "%s: unknown %s value reference %u", fn, boolean ? "Boolean" : "Integer", (unsigned)vr[i]);
            return fmi2Error;
        }
        if (kind == K_OUTPUT) need_outputs = 1;
    }
    if (need_outputs && ensure_outputs(inst, fn) != fmi2OK) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        var_kind kind;
        value[i] = *int_ref(&inst->c, vr[i], &kind);
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    if (!inst) return fmi2Error;
    return get_ints(inst, "fmi2GetInteger", vr, nvr, (int *)value, 0);
}

fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    int tmp[64];
    size_t i, done = 0;
    if (!inst) return fmi2Error;
    while (done < nvr) { /* fmi2Boolean is int, but keep it explicit */
        size_t m = nvr - done < 64 ? nvr - done : 64;
        if (get_ints(inst, "fmi2GetBoolean", vr + done, m, tmp, 1) != fmi2OK) return fmi2Error;
        for (i = 0; i < m; i++) value[done + i] = tmp[i] ? fmi2True : fmi2False;
        done += m;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    (void)value;
    if (!inst) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    LOG_ERROR(inst, "fmi2GetString: this FMU has no String variables (value reference %u)", (unsigned)vr[0]);
    return fmi2Error;
}

/* --- set --- */

static fmi2Status check_settable(smcspo_instance *inst, const char *fn, fmi2ValueReference vr, var_kind kind) {
    if (kind == K_NONE) {
        LOG_ERROR(inst, "%s: unknown value reference %u", fn, (unsigned)vr);
        return fmi2Error;
    }
    if (kind == K_OUTPUT) {
        LOG_ERROR(inst, "%s: value reference %u is an output and cannot be set", fn, (unsigned)vr);
        return fmi2Error;
    }
    if (kind == K_PARAM && inst->mode != MODE_INSTANTIATED && inst->mode != MODE_INIT) {
        LOG_ERROR(inst, "%s: value reference %u is a fixed parameter; set it before fmi2ExitInitializationMode",
                  fn, (unsigned)vr);
        return fmi2Error;
    }
    if (inst->mode == MODE_TERMINATED || inst->mode == MODE_ERROR) {
        LOG_ERROR(inst, "%s: the FMU is terminated or in error; call fmi2Reset", fn);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    size_t i;
    if (!inst) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        var_kind kind;
        double *ptr = real_ref(&inst->c, vr[i], &kind);
        if (check_settable(inst, "fmi2SetReal", vr[i], kind) != fmi2OK) return fmi2Error;
        *ptr = value[i];
        if (kind == K_INPUT) {
            inst->c.inputs_dirty = 1;
            inst->c.pending = 0;
        }
    }
    return fmi2OK;
}

static fmi2Status set_ints(smcspo_instance *inst, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                           const int *value, int boolean) {
    size_t i;
    for (i = 0; i < nvr; i++) {
        var_kind kind;
        int is_bool_vr = (vr[i] == VR_ES_ENABLED) || joint_of(vr[i], VR_SATURATED) >= 0;
        int *ptr = int_ref(&inst->c, vr[i], &kind);
        if (ptr && is_bool_vr != boolean) kind = K_NONE;
        if (check_settable(inst, fn, vr[i], kind) != fmi2OK) return fmi2Error;
        *ptr = boolean ? (value[i] ? 1 : 0) : value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    if (!inst) return fmi2Error;
    return set_ints(inst, "fmi2SetInteger", vr, nvr, (const int *)value, 0);
}

fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    size_t i;
    if (!inst) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int v = value[i] ? 1 : 0;
        if (set_ints(inst, "fmi2SetBoolean", vr + i, 1, &v, 1) != fmi2OK) return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    (void)value;
    if (!inst) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    LOG_ERROR(inst, "fmi2SetString: this FMU has no String variables (value reference %u)", (unsigned)vr[0]);
    return fmi2Error;
}

/* --- FMU state: a copy of the core state and the cost window --- */

typedef struct {
    smcspo_core_state c;
    smcspo_mode mode;
    long ring_len;
    double ring[1]; /* ring_len doubles */
} smcspo_snapshot;

static size_t snapshot_size(long ring_len) {
    return sizeof(smcspo_snapshot) + (size_t)(ring_len > 0 ? ring_len : 0) * sizeof(double);
}

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    smcspo_snapshot *snap;
    if (!inst || !FMUstate) return fmi2Error;
    snap = (smcspo_snapshot *)*FMUstate;
    if (snap && snap->ring_len != inst->c.ring_len) {
        inst->cb.freeMemory(snap);
        snap = NULL;
    }
    if (!snap) snap = (smcspo_snapshot *)inst->cb.allocateMemory(1, snapshot_size(inst->c.ring_len));
    if (!snap) return fail(inst, "fmi2GetFMUstate", "%s: out of memory%s", "");
    snap->c = inst->c;
    snap->mode = inst->mode;
    snap->ring_len = inst->c.ring_len;
    if (inst->c.ring_len > 0) memcpy(snap->ring, inst->ring, (size_t)inst->c.ring_len * sizeof(double));
    *FMUstate = snap;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    const smcspo_snapshot *snap = (const smcspo_snapshot *)FMUstate;
    if (!inst || !snap) return fmi2Error;
    if (snap->ring_len != inst->c.ring_len) {
        double *ring = NULL;
        if (snap->ring_len > 0) {
            ring = (double *)inst->cb.allocateMemory((size_t)snap->ring_len, sizeof(double));
            if (!ring) return fail(inst, "fmi2SetFMUstate", "%s: out of memory%s", "");
        }
        free_ring(inst);
        inst->ring = ring;
    }
    inst->c = snap->c;
    inst->mode = snap->mode;
    if (snap->ring_len > 0) memcpy(inst->ring, snap->ring, (size_t)snap->ring_len * sizeof(double));
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    if (!inst || !FMUstate) return fmi2Error;
    if (*FMUstate) inst->cb.freeMemory(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t *size) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    const smcspo_snapshot *snap = (const smcspo_snapshot *)FMUstate;
    if (!inst || !snap || !size) return fmi2Error;
    *size = snapshot_size(snap->ring_len);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    const smcspo_snapshot *snap = (const smcspo_snapshot *)FMUstate;
    if (!inst || !snap) return fmi2Error;
    if (size < snapshot_size(snap->ring_len))
        return fail(inst, "fmi2SerializeFMUstate", "%s: buffer too small%s", "");
    memcpy(serializedState, snap, snapshot_size(snap->ring_len));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    smcspo_snapshot head;
    void *snap;
    if (!inst || !FMUstate || !serializedState) return fmi2Error;
    if (size < sizeof head) return fail(inst, "fmi2DeSerializeFMUstate", "%s: data too short%s", "");
    memcpy(&head, serializedState, sizeof head);
    if (head.ring_len < 0 || size != snapshot_size(head.ring_len))
        return fail(inst, "fmi2DeSerializeFMUstate", "%s: data is not a state of this FMU%s", "");
    snap = inst->cb.allocateMemory(1, size);
    if (!snap) return fail(inst, "fmi2DeSerializeFMUstate", "%s: out of memory%s", "");
    memcpy(snap, serializedState, size);
    if (*FMUstate) inst->cb.freeMemory(*FMUstate);
    *FMUstate = snap;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return fail((smcspo_instance *)comp, "fmi2GetDirectionalDerivative", "%s: not provided by this FMU%s", "");
}

/* --- co-simulation --- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return fail((smcspo_instance *)comp, "fmi2SetRealInputDerivatives",
                "%s: not supported (canInterpolateInputs = false)%s", "");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return fail((smcspo_instance *)comp, "fmi2GetRealOutputDerivatives",
                "%s: not supported (maxOutputDerivativeOrder = 0)%s", "");
}

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentCommunicationPoint) {
    smcspo_instance *inst = (smcspo_instance *)comp;
    smcspo_core_state *c;
    double expected;
    (void)noSetFMUStatePriorToCurrentCommunicationPoint;
    if (!inst) return fmi2Error;
    c = &inst->c;
    if (inst->mode != MODE_STEP) {
        LOG_ERROR(inst, "fmi2DoStep: call fmi2ExitInitializationMode first (or fmi2Reset after an error)");
        return fmi2Error;
    }
    if (!(fabs(communicationStepSize - c->p.dt) <= 1e-9 * c->p.dt)) {
        LOG_ERROR(inst, "fmi2DoStep: communication step size %.17g s differs from the controller's sampling period "
                  "dt = %.17g s; set the master's step size to dt (or the parameter dt to the step size)",
                  communicationStepSize, c->p.dt);
        return fmi2Error;
    }
    expected = c->t_start + (double)c->s.k * c->p.dt;
    if (!(fabs(currentCommunicationPoint - expected) <= 1e-3 * c->p.dt)) {
        LOG_ERROR(inst, "fmi2DoStep: communication point t = %.17g s is not the next sample time %.17g s "
                  "(start time + k dt with k = %ld); steps must be consecutive and of size dt",
                  currentCommunicationPoint, expected, c->s.k);
        return fmi2Error;
    }
    if (!c->pending && take_sample(inst, "fmi2DoStep") != 0) return fmi2Error;
    smcspo_commit_ring(&c->p, c->s.k, inst->ring, c->f_new);
    c->s = c->next;
    c->pending = 0;
    c->inputs_dirty = 0; /* outputs stay those of step k until an input is set */
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component comp) {
    return fail((smcspo_instance *)comp, "fmi2CancelStep", "%s: fmi2DoStep never returns fmi2Pending%s", "");
}

static fmi2Status no_status(fmi2Component comp, const char *fn) {
    return fail((smcspo_instance *)comp, fn, "%s: no asynchronous status (fmi2DoStep never returns fmi2Pending)%s", "");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s; (void)value;
    return no_status(c, "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    smcspo_instance *inst = (smcspo_instance *)c;
    if (inst && s == fmi2LastSuccessfulTime && value) { /* time reached by the last fmi2DoStep */
        *value = inst->c.t_start + (double)inst->c.s.k * inst->c.p.dt;
        return fmi2OK;
    }
    return no_status(c, "fmi2GetRealStatus");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value;
    return no_status(c, "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    smcspo_instance *inst = (smcspo_instance *)c;
    if (inst && s == fmi2Terminated && value) {
        *value = fmi2False;
        return fmi2OK;
    }
    return no_status(c, "fmi2GetBooleanStatus");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value;
    return no_status(c, "fmi2GetStringStatus");
}
