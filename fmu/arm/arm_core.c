/* FMI-version-independent logic of the arm FMU; see arm_core.h. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "arm_core.h"

const char *arm_core_mode_name(arm_mode m) {
    switch (m) {
    case ARM_ST_INSTANTIATED: return "instantiated";
    case ARM_ST_INIT: return "initialization mode";
    case ARM_ST_STEP: return "step mode";
    case ARM_ST_TERMINATED: return "terminated";
    default: return "error (a step failed; only reset or free the instance)";
    }
}

static void saturate(arm_data *d);

/* Before and during initialization the outputs are the start values: q = q0, qd = qd0,
 * tau_applied = the saturated tau, qdd computed from them on the first read. */
static void init_outputs(arm_data *d) {
    memcpy(d->r + ARM_VR_Q, d->r + ARM_VR_Q0, ARM_N * sizeof(double));
    memcpy(d->r + ARM_VR_QD, d->r + ARM_VR_QD0, ARM_N * sizeof(double));
    saturate(d);
    d->qdd_valid = 0;
}

void arm_core_defaults(arm_data *d) {
    memset(d, 0, sizeof *d);
    for (int i = 0; i < ARM_N; ++i) d->r[ARM_VR_EFFORT_LIMIT + i] = ARM_EFFORT_LIMIT[i];
    d->r[ARM_VR_COULOMB_VSCALE] = ARM_DEFAULT_COULOMB_VSCALE;
    d->r[ARM_VR_GRAVITY + 2] = -9.81;
    d->n_substeps = ARM_DEFAULT_SUBSTEPS;
    d->mode = ARM_ST_INSTANTIATED;
    init_outputs(d);
}

static void model_params(const arm_data *d, arm_model_params *p) {
    memcpy(p->viscous, d->r + ARM_VR_VISCOUS, sizeof p->viscous);
    memcpy(p->coulomb, d->r + ARM_VR_COULOMB, sizeof p->coulomb);
    memcpy(p->armature, d->r + ARM_VR_ARMATURE, sizeof p->armature);
    p->coulomb_vscale = d->r[ARM_VR_COULOMB_VSCALE];
    memcpy(p->gravity, d->r + ARM_VR_GRAVITY, sizeof p->gravity);
    /* the payload acts from the first step starting at t >= payload_t_attach */
    const double t_at = d->r[ARM_VR_PAYLOAD_T_ATTACH];
    p->payload_mass = d->time >= t_at - 1e-9 * (1.0 + fabs(t_at)) ? d->r[ARM_VR_PAYLOAD_MASS] : 0.0;
    memcpy(p->payload_offset, d->r + ARM_VR_PAYLOAD_OFFSET, sizeof p->payload_offset);
}

static void saturate(arm_data *d) {
    for (int i = 0; i < ARM_N; ++i) {
        double t = d->r[ARM_VR_TAU + i], lim = d->r[ARM_VR_EFFORT_LIMIT + i];
        if (lim > 0.0) t = t > lim ? lim : (t < -lim ? -lim : t);
        d->r[ARM_VR_TAU_APPLIED + i] = t;
    }
}

int arm_core_check_set(const arm_data *d, unsigned vr, double value, char *err, size_t n) {
    if (vr >= ARM_N_REALS) { snprintf(err, n, "unknown Float64 value reference %u", vr); return -1; }
    int is_input = vr < ARM_VR_TAU + ARM_N;
    int is_param = vr >= ARM_VR_Q0;
    if (!is_input && !is_param) { snprintf(err, n, "value reference %u is an output", vr); return -1; }
    if (is_param && d->mode != ARM_ST_INSTANTIATED && d->mode != ARM_ST_INIT) {
        snprintf(err, n, "parameter (value reference %u) is fixed after initialization", vr);
        return -1;
    }
    if (d->mode == ARM_ST_TERMINATED || d->mode == ARM_ST_ERROR) {
        snprintf(err, n, "value reference %u cannot be set: the instance is %s", vr, arm_core_mode_name(d->mode));
        return -1;
    }
    if (!isfinite(value)) { snprintf(err, n, "value reference %u: value is not finite", vr); return -1; }
    return 0;
}

int arm_core_set_real(arm_data *d, unsigned vr, double value, char *err, size_t n) {
    if (arm_core_check_set(d, vr, value, err, n)) return -1;
    d->r[vr] = value;
    if (d->mode == ARM_ST_INSTANTIATED || d->mode == ARM_ST_INIT) {
        init_outputs(d);
    } else if (vr < ARM_VR_TAU + ARM_N) {
        d->qdd_valid = 0;
        saturate(d);
    }
    return 0;
}

/* 0 when d is in mode m; else -1 with "rule (the instance is <its mode><hint>)" in err. */
static int check_mode(const arm_data *d, arm_mode m, const char *rule, const char *hint, char *err, size_t n) {
    if (d->mode == m) return 0;
    snprintf(err, n, "%s (the instance is %s%s)", rule, arm_core_mode_name(d->mode), hint);
    return -1;
}
#define ONLY_INSTANTIATED "only allowed in the instantiated state"
#define ONLY_STEP "only allowed in step mode, after initialization"

int arm_core_set_substeps(arm_data *d, int value, char *err, size_t n) {
    if (d->mode != ARM_ST_INSTANTIATED && d->mode != ARM_ST_INIT) {
        snprintf(err, n, "n_substeps is fixed after initialization (the instance is %s)", arm_core_mode_name(d->mode));
        return -1;
    }
    d->n_substeps = value;
    return 0;
}

int arm_core_setup(arm_data *d, double t_start, char *err, size_t n) {
    if (check_mode(d, ARM_ST_INSTANTIATED, ONLY_INSTANTIATED, "", err, n)) return -1;
    d->time = t_start;
    return 0;
}

int arm_core_enter_init(arm_data *d, char *err, size_t n) {
    if (check_mode(d, ARM_ST_INSTANTIATED, ONLY_INSTANTIATED, "; reset it first", err, n)) return -1;
    d->mode = ARM_ST_INIT;
    init_outputs(d);
    return 0;
}

int arm_core_terminate(arm_data *d, char *err, size_t n) {
    if (check_mode(d, ARM_ST_STEP, ONLY_STEP, "", err, n)) return -1;
    d->mode = ARM_ST_TERMINATED;
    return 0;
}

static int check_params(const arm_data *d, char *err, size_t n) {
    if (d->n_substeps < 1) { snprintf(err, n, "n_substeps = %d, must be >= 1", d->n_substeps); return -1; }
    if (!(d->r[ARM_VR_COULOMB_VSCALE] > 0.0)) {
        snprintf(err, n, "coulomb_velocity_scale = %g, must be > 0", d->r[ARM_VR_COULOMB_VSCALE]);
        return -1;
    }
    for (int i = 0; i < ARM_N; ++i) {
        if (d->r[ARM_VR_ARMATURE + i] < 0.0 || d->r[ARM_VR_VISCOUS + i] < 0.0 || d->r[ARM_VR_COULOMB + i] < 0.0) {
            snprintf(err, n, "armature[%d], viscous[%d] and coulomb[%d] must be >= 0", i + 1, i + 1, i + 1);
            return -1;
        }
    }
    return 0;
}

int arm_core_exit_init(arm_data *d, char *err, size_t n) {
    if (check_mode(d, ARM_ST_INIT, "not in initialization mode", "", err, n)) return -1;
    if (check_params(d, err, n)) return -1;
    init_outputs(d);
    arm_model_params p;
    model_params(d, &p);
    if (arm_forward_dynamics(&p, d->r + ARM_VR_Q, d->r + ARM_VR_QD, d->r + ARM_VR_TAU_APPLIED, d->r + ARM_VR_QDD)) {
        snprintf(err, n, "mass matrix not positive definite at q0");
        return -1;
    }
    d->qdd_valid = 1;
    d->mode = ARM_ST_STEP;
    return 0;
}

int arm_core_do_step(arm_data *d, double t, double H, char *err, size_t n) {
    if (check_mode(d, ARM_ST_STEP, ONLY_STEP, "", err, n)) return -1;
    if (!(H > 0.0)) { snprintf(err, n, "communication step size %g must be > 0", H); return -1; }
    if (fabs(t - d->time) > 1e-9 * (1.0 + fabs(t))) {
        snprintf(err, n, "currentCommunicationPoint %.17g differs from the FMU time %.17g", t, d->time);
        return -1;
    }
    arm_model_params p;
    model_params(d, &p);
    saturate(d);
    const double h = H / d->n_substeps;
    double *q = d->r + ARM_VR_Q, *qd = d->r + ARM_VR_QD;
    for (int k = 0; k < d->n_substeps; ++k) {
        if (arm_rk4_step(&p, h, q, qd, d->r + ARM_VR_TAU_APPLIED)) {
            d->mode = ARM_ST_ERROR;
            snprintf(err, n, "t = %g: mass matrix not positive definite (state not finite?)", t);
            return -1;
        }
    }
    if (d->r[ARM_VR_ENFORCE_LIMITS] != 0.0) arm_enforce_limits(q, qd);
    for (int i = 0; i < ARM_N; ++i) {
        if (!isfinite(q[i]) || !isfinite(qd[i])) {
            d->mode = ARM_ST_ERROR;
            snprintf(err, n, "t = %g: state of joint %d is not finite (q = %g, qd = %g)", t, i + 1, q[i], qd[i]);
            return -1;
        }
    }
    d->time = t + H;
    d->qdd_valid = 0;
    return 0;
}

int arm_core_refresh_qdd(arm_data *d, char *err, size_t n) {
    if (d->qdd_valid || (d->mode != ARM_ST_STEP && d->mode != ARM_ST_INIT)) return 0;
    if (d->mode == ARM_ST_INIT && check_params(d, err, n)) return -1;
    arm_model_params p;
    model_params(d, &p);
    saturate(d);
    if (arm_forward_dynamics(&p, d->r + ARM_VR_Q, d->r + ARM_VR_QD, d->r + ARM_VR_TAU_APPLIED, d->r + ARM_VR_QDD)) {
        snprintf(err, n, "t = %g: mass matrix not positive definite", d->time);
        return -1;
    }
    d->qdd_valid = 1;
    return 0;
}

/* ---------------------------------------------------------------- FMU state snapshots */

static int state_alloc(void **s, char *err, size_t n) {
    if (!*s) {
        *s = malloc(sizeof(arm_data));
        if (!*s) { snprintf(err, n, "out of memory"); return -1; }
    }
    return 0;
}

int arm_core_state_get(const arm_data *d, void **s, char *err, size_t n) {
    if (state_alloc(s, err, n)) return -1;
    memcpy(*s, d, sizeof(arm_data));
    return 0;
}

void arm_core_state_set(arm_data *d, const void *s) { memcpy(d, s, sizeof(arm_data)); }

void arm_core_state_free(void **s) {
    if (s && *s) { free(*s); *s = NULL; }
}

size_t arm_core_state_size(void) { return sizeof(arm_data); }

int arm_core_state_serialize(const void *s, void *bytes, size_t size, char *err, size_t n) {
    if (!s || size < sizeof(arm_data)) { snprintf(err, n, "buffer too small"); return -1; }
    memcpy(bytes, s, sizeof(arm_data));
    return 0;
}

int arm_core_state_deserialize(const void *bytes, size_t size, void **s, char *err, size_t n) {
    if (size != sizeof(arm_data)) { snprintf(err, n, "size %zu, expected %zu", size, sizeof(arm_data)); return -1; }
    if (state_alloc(s, err, n)) return -1;
    memcpy(*s, bytes, sizeof(arm_data));
    return 0;
}
