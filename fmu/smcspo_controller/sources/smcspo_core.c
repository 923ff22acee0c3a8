/*
 * SMCSPO + extremum seeking, one controller step (docs/conventions.md).
 * Equation numbers are the paper's (smcspo-es-paper.txt).
 *
 * Floating-point note: the expressions below follow the modular Python
 * implementation (controller/smcspo.py, es.py, costs.py) operation by
 * operation, including its exact closed forms of rule (23) (the bracket of
 * (21) is -3 lambda^2; alpha3 ubar_applied = u + (tau - tau_cmd)/J), so the
 * two round alike. AdaptiveController's fused kernel (controller/kernel.py)
 * is the same algebra summed in another order (BLAS): the FMU and it agree
 * to rounding (tests: 1e-9 bound, measured ~1e-13). Build without
 * -ffast-math and with -ffp-contract=off.
 */
#include "smcspo_core.h"

#include <math.h>
#include <stdio.h>

static const double SMCSPO_PI = 3.14159265358979323846;

static double sat1(double y) { /* sat(y) = clip(y, -1, 1), (15) and (19) */
    if (y > 1.0) return 1.0;
    if (y < -1.0) return -1.0;
    return y;
}

static double clip(double x, double lo, double hi) {
    if (x < lo) return lo;
    if (x > hi) return hi;
    return x;
}

/* Dither amplitude of step dk, 1/s: alpha, or alpha w(dk dt) with the fade (smcspo_params). */
static double dither_at(const smcspo_params *p, double dk) {
    double t, w;
    if (p->fade_end == 0.0) return p->alpha;
    t = dk * p->dt;
    if (t <= p->fade_start) w = 1.0;
    else if (t >= p->fade_end) w = 0.0;
    else w = (p->fade_end - t) / (p->fade_end - p->fade_start);
    return p->alpha * w;
}

double smcspo_omega_rad_per_sample(const smcspo_params *p) {
    if (p->omega_unit == SMCSPO_OMEGA_HZ) return 2.0 * SMCSPO_PI * p->omega * p->dt;
    return p->omega;
}

#define FAIL(...) do { snprintf(msg, msg_size, __VA_ARGS__); return -1; } while (0)

int smcspo_validate(const smcspo_params *p, char *msg, unsigned long msg_size) {
    int j, n = p->n_joints;
    if (n < 1 || n > SMCSPO_N)
        FAIL("n_joints = %d is out of range: this FMU supports 1..%d joints", n, SMCSPO_N);
    if (!(isfinite(p->dt) && p->dt > 0.0))
        FAIL("dt = %g s must be finite and > 0 (the controller's sampling period)", p->dt);
    for (j = 0; j < n; j++) {
        if (!(isfinite(p->J[j]) && p->J[j] > 0.0))
            FAIL("J[%d] = %g kg.m2 must be finite and > 0 (decoupled inertia of joint %d)", j + 1, p->J[j], j + 1);
        if (!isfinite(p->B[j]))
            FAIL("B[%d] = %g N.m.s/rad must be finite (decoupled damping of joint %d)", j + 1, p->B[j], j + 1);
        if (!(isfinite(p->eps_o[j]) && p->eps_o[j] > 0.0))
            FAIL("eps_o[%d] = %g rad must be finite and > 0 (observer boundary layer of joint %d)", j + 1, p->eps_o[j], j + 1);
        if (!(isfinite(p->eps_c[j]) && p->eps_c[j] > 0.0))
            FAIL("eps_c[%d] = %g must be finite and > 0 (sliding-surface boundary layer of joint %d)", j + 1, p->eps_c[j], j + 1);
        if (!(p->tau_max[j] > 0.0) || isnan(p->tau_max[j]))
            FAIL("tau_max[%d] = %g N.m must be > 0 (torque limit of joint %d)", j + 1, p->tau_max[j], j + 1);
        if (!(isfinite(p->lambda_d_ini[j]) && p->lambda_d_ini[j] > 0.0))
            FAIL("lambda_d_ini[%d] = %g 1/s must be finite and > 0", j + 1, p->lambda_d_ini[j]);
    }
    if (p->es_mode != SMCSPO_ES_PER_JOINT && p->es_mode != SMCSPO_ES_SHARED)
        FAIL("es_mode = %d must be 1 (per_joint) or 2 (shared)", p->es_mode);
    if (p->shared_cost_joint < 0 || p->shared_cost_joint > n)
        FAIL("shared_cost_joint = %d must be 0 (sum of the joints' costs) or a joint 1..%d", p->shared_cost_joint, n);
    if (p->cost < SMCSPO_COST_ES || p->cost > SMCSPO_COST_TISE)
        FAIL("cost = %d must be 1 (es), 2 (ie), 3 (ise) or 4 (tise)", p->cost);
    if (p->cost_unit != SMCSPO_COST_UNIT_RAD && p->cost_unit != SMCSPO_COST_UNIT_DEG)
        FAIL("cost_unit = %d must be 1 (rad) or 2 (deg)", p->cost_unit);
    if (p->omega_unit != SMCSPO_OMEGA_RAD_PER_SAMPLE && p->omega_unit != SMCSPO_OMEGA_HZ)
        FAIL("omega_unit = %d must be 1 (rad_per_sample) or 2 (hz)", p->omega_unit);
    if (!(isfinite(p->w1) && isfinite(p->w2) && isfinite(p->w3)))
        FAIL("weights w1, w2, w3 = (%g, %g, %g) must be finite", p->w1, p->w2, p->w3);
    if (p->window_samples < 1)
        FAIL("window_samples = %d must be >= 1", p->window_samples);
    if (!(isfinite(p->lambda_start) && p->lambda_start >= 0.0))
        FAIL("lambda_start = %g 1/s must be finite and >= 0 (0 = no start-up schedule)", p->lambda_start);
    if (!(isfinite(p->t_start) && p->t_start > 0.0))
        FAIL("t_start = %g s must be finite and > 0 (length of the start-up schedule)", p->t_start);
    if (p->es_update != SMCSPO_ES_UPDATE_SAMPLE && p->es_update != SMCSPO_ES_UPDATE_CYCLE)
        FAIL("es_update = %d must be 1 (sample) or 2 (cycle)", p->es_update);
    if (p->cycle_samples < 0 || p->cycle_offset < 0)
        FAIL("cycle_samples = %d and cycle_offset = %d must be >= 0 (samples)", p->cycle_samples, p->cycle_offset);
    if (!(isfinite(p->cycle_target) && p->cycle_target >= 0.0))
        FAIL("cycle_target = %g must be finite and >= 0 (cost units; 0 = no freeze)", p->cycle_target);
    if (!(isfinite(p->cycle_settle) && p->cycle_settle >= 0.0 && p->cycle_settle < 1.0))
        FAIL("cycle_settle = %g must be in [0, 1) (a pair's |C+ - C-|/(C+ + C-) below which ES freezes; 0 = never)",
             p->cycle_settle);
    if (!(isfinite(p->cycle_rearm) && p->cycle_rearm >= 0.0))
        FAIL("cycle_rearm = %g must be finite and >= 0 (the cost rise above the frozen cost that re-arms ES, a "
             "fraction; 0 = never)", p->cycle_rearm);
    if (p->es_update == SMCSPO_ES_UPDATE_CYCLE) {
        if (p->cycle_samples < 2)
            FAIL("es_update = cycle needs cycle_samples >= 2 (samples per cycle of the task), got %d",
                 p->cycle_samples);
        if (p->fade_end != 0.0)
            FAIL("es_update = cycle has no dither fade (it freezes by cycle_target): set fade_end = 0");
    }
    if (!(isfinite(p->fade_start) && isfinite(p->fade_end)) ||
        (p->fade_end != 0.0 && !(p->fade_start >= 0.0 && p->fade_start < p->fade_end)))
        FAIL("the dither fade needs 0 <= fade_start < fade_end (s; fade_end = 0: no fade), got %g, %g",
             p->fade_start, p->fade_end);
    /* ES settings are checked whether ES is on or not (as controller/es.py does) */
    {
        double om = smcspo_omega_rad_per_sample(p);
        if (!(isfinite(p->h) && p->h >= 0.0 && p->h < 1.0))
            FAIL("h = %g must be in [0, 1) (high-pass filter (z-1)/(z+h))", p->h);
        if (!(isfinite(om) && om > 0.0 && om < SMCSPO_PI))
            FAIL("omega = %g (%s) is %g rad/sample; it must be in (0, pi) rad/sample", p->omega,
                 p->omega_unit == SMCSPO_OMEGA_HZ ? "Hz" : "rad/sample", om);
        if (!(isfinite(p->alpha) && p->alpha >= 0.0))
            FAIL("alpha = %g 1/s must be finite and >= 0 (dither amplitude)", p->alpha);
        if (!(isfinite(p->gamma) && p->gamma >= 0.0))
            FAIL("gamma = %g must be finite and >= 0 (adaptation gain)", p->gamma);
        for (j = 0; j < n; j++) {
            if (!(isfinite(p->lambda_min[j]) && p->lambda_min[j] > p->alpha))
                FAIL("lambda_min[%d] = %g 1/s must be finite and > alpha = %g so that lambda_d > 0", j + 1,
                     p->lambda_min[j], p->alpha);
            if (!(isfinite(p->lambda_max[j]) && p->lambda_max[j] > p->lambda_min[j]))
                FAIL("lambda_max[%d] = %g 1/s must be finite and > lambda_min[%d] = %g", j + 1, p->lambda_max[j],
                     j + 1, p->lambda_min[j]);
            if (p->es_enabled && (p->lambda_d_ini[j] < p->lambda_min[j] || p->lambda_d_ini[j] > p->lambda_max[j]))
                FAIL("lambda_d_ini[%d] = %g 1/s must lie in [lambda_min, lambda_max] = [%g, %g] when ES is on",
                     j + 1, p->lambda_d_ini[j], p->lambda_min[j], p->lambda_max[j]);
        }
        if (p->es_mode == SMCSPO_ES_SHARED) {
            for (j = 1; j < n; j++) {
                if (p->lambda_d_ini[j] != p->lambda_d_ini[0] || p->lambda_min[j] != p->lambda_min[0] ||
                    p->lambda_max[j] != p->lambda_max[0])
                    FAIL("es_mode = shared needs the same lambda_d_ini, lambda_min and lambda_max for every joint "
                         "(joint %d differs from joint 1)", j + 1);
            }
        }
    }
    return 0;
}

void smcspo_reset(const smcspo_params *p, smcspo_state *s, double *ring) {
    int j, i, n = p->n_joints, N = p->window_samples;
    s->k = 0;
    s->initialised = 0;
    for (j = 0; j < SMCSPO_N; j++) {
        s->xhat1[j] = s->xhat2[j] = s->xhat3[j] = 0.0;
        s->zeta[j] = 0.0;      /* zeta(-1) = 0 */
        s->cost_prev[j] = 0.0; /* J(-1) = 0 */
        s->cycle_sum[j] = s->cycle_minus[j] = s->cycle_frozen[j] = 0.0;
        s->lambda_hat[j] = (j < n) ? p->lambda_d_ini[j] : 0.0;  /* lambda_hat(0) */
        /* lambda_d(0) = lambda_hat(0) + alpha cos(0), (26); ES off: lambda_d_ini;
         * over cycles: - alpha in cycle 0, no dither before it */
        if (j < n && p->es_enabled && p->es_update == SMCSPO_ES_UPDATE_CYCLE)
            s->lambda_d[j] = s->lambda_hat[j] + (p->cycle_offset == 0 ? -p->alpha : 0.0);
        else
            s->lambda_d[j] = (j < n && p->es_enabled) ? s->lambda_hat[j] + p->alpha * cos(0.0) : s->lambda_hat[j];
        /* the start-up schedule's gain at t = 0 */
        if (j < n && p->lambda_start > 0.0 && p->lambda_start > s->lambda_d[j]) s->lambda_d[j] = p->lambda_start;
    }
    if (ring)
        for (j = 0; j < n; j++)
            for (i = 0; i < N; i++) ring[j * N + i] = 0.0;
}

/* ES over cycles at step kk for channel ch from its cost Jc (smcspo_params; the same
 * operations as controller/es.py ExtremumSeeker.adapt_cycle). */
static void cycle_update(const smcspo_params *p, const smcspo_state *s, smcspo_state *next, int ch,
                         double Jc, long kk) {
    const long M = p->cycle_samples, i = kk - p->cycle_offset, i1 = i + 1;
    double lh = s->lambda_hat[ch], csum = s->cycle_sum[ch], minus = s->cycle_minus[ch];
    double frozen = s->cycle_frozen[ch], d;
    if (i >= 0) {
        csum = csum + Jc;
        if ((i + 1) % M == 0) {                /* the last sample of cycle c = i / M */
            const double C = csum / (double)M; /* C_c, the cycle's mean cost */
            csum = 0.0;
            if (frozen != 0.0) {
                if (p->cycle_rearm > 0.0 && C > (1.0 + p->cycle_rearm) * minus) { /* re-arm: the arm changed */
                    frozen = 0.0;
                    if ((i / M) % 2 == 0) minus = C;
                }
            } else {
                if (p->cycle_target > 0.0 && C < p->cycle_target) { /* freeze at this cycle's gain */
                    frozen = 1.0;
                    minus = C;
                    lh = clip(s->lambda_d[ch], p->lambda_min[ch], p->lambda_max[ch]);
                } else if ((i / M) % 2 == 0) {
                    minus = C;
                } else { /* a pair: C_- at -alpha, C_+ = C at +alpha */
                    const double den = C + minus;
                    const double r = den > 0.0 ? (C - minus) / den : 0.0;
                    lh = clip(lh - p->gamma * r, p->lambda_min[ch], p->lambda_max[ch]);
                    if (p->cycle_settle > 0.0 && fabs(r) < p->cycle_settle) { /* settled: freeze after the step */
                        frozen = 1.0;
                        minus = 0.5 * den;
                    }
                }
            }
        }
    }
    d = (i1 < 0) ? 0.0 : (((i1 / M) % 2 == 0) ? -p->alpha : p->alpha);
    next->cycle_sum[ch] = csum;
    next->cycle_minus[ch] = minus;
    next->cycle_frozen[ch] = frozen;
    next->lambda_hat[ch] = lh;
    next->lambda_d[ch] = lh + (frozen != 0.0 ? 0.0 : d);
}

/* Step k with the TISE time t_k (s) and the dither index dk = k given apart from s->k
 * (smcspo_sample passes s->k dt and s->k; smcspo_step the caller's k and t). */
static void sample_at(const smcspo_params *p, const smcspo_state *s, const double *ring,
                      const smcspo_inputs *u, smcspo_outputs *y, smcspo_state *next,
                      double f_new[SMCSPO_N], const double t_k, const double dk) {
    const int n = p->n_joints, N = p->window_samples;
    const double dt = p->dt;
    const double unit_scale = (p->cost_unit == SMCSPO_COST_UNIT_DEG) ? 180.0 / SMCSPO_PI : 1.0;
    double cost[SMCSPO_N];
    int j;

    *next = *s;
    for (j = 0; j < SMCSPO_N; j++) {
        y->tau[j] = y->tau_cmd[j] = 0.0;
        y->saturated[j] = 0;
        y->lambda_d[j] = y->lambda_hat[j] = y->cost[j] = y->cost_hp[j] = 0.0;
        y->xhat1[j] = y->xhat2[j] = y->xhat3[j] = y->psi_hat[j] = y->s_hat[j] = 0.0;
        f_new[j] = 0.0;
        cost[j] = 0.0;
    }

    for (j = 0; j < n; j++) {
        const double x1 = u->q[j], x2 = u->qd[j];
        const double xd = u->q_ref[j], xd_dot = u->qd_ref[j], xd_ddot = u->qdd_ref[j];
        const double eps_o = p->eps_o[j], eps_c = p->eps_c[j];
        /* 1. gains, rule (23): k1 = 3 lambda eps_o, K = lambda eps_c, k2 = lambda k1 = 3 lambda^2 eps_o,
         *    alpha3 = sqrt(lambda/3), c = lambda; and the bracket of (20)/(21),
         *    k2/eps_o + c k1/eps_o - k1^2/eps_o^2 = 3 lambda^2 + 3 lambda^2 - 9 lambda^2 = -3 lambda^2. */
        const double lam = s->lambda_d[j];
        const double k1 = lam * (3.0 * eps_o);
        const double minus_K = lam * (-eps_c);
        const double lam2 = lam * lam;
        const double k2 = lam2 * (3.0 * eps_o);
        const double bracket = lam2 * -3.0;
        const double alpha3 = sqrt(lam * (1.0 / 3.0));
        const double c = lam;
        /* 2. initialisation at the first step after a reset */
        const double xhat1 = s->initialised ? s->xhat1[j] : x1;
        const double xhat2 = s->initialised ? s->xhat2[j] : 0.0;
        const double xhat3 = s->initialised ? s->xhat3[j] : 0.0;
        double xtilde1, xtilde2, sat_o, psi_hat, ehat, v, k1so, ehat_dot, s_hat, u_a3, tau_cmd, tau;
        double ua, r1, r2, r3, g, f, Jk;

        /* 3. observer error and sat (15) */
        xtilde1 = xhat1 - x1;
        xtilde2 = xhat2 - x2; /* for the cost only */
        sat_o = sat1(xtilde1 * (1.0 / eps_o));
        /* 4. perturbation estimate, (12) read as algebraic */
        psi_hat = alpha3 * (alpha3 * xhat2 - xhat3);
        /* 5. estimated sliding surface (17)/(28), alpha1 = 0 */
        ehat = xhat1 - xd;
        v = xhat2 - xd_dot;
        k1so = k1 * sat_o;
        ehat_dot = v - k1so;                 /* xhat2 - k1 sat_o - xd' */
        s_hat = ehat_dot + c * ehat;
        /* 6. control (21), as u = alpha3 ubar:
         *    -K sat(s_hat/eps_c) + xtilde1 {bracket} - c (xhat2 - xd') + xd'' - psi_hat */
        u_a3 = minus_K * sat1(s_hat * (1.0 / eps_c));
        u_a3 = u_a3 + bracket * xtilde1;
        u_a3 = u_a3 - c * v;
        u_a3 = u_a3 + xd_ddot;
        u_a3 = u_a3 - psi_hat;
        /* 7. torque (5)-(6) with the decoupled model (4): J alpha3 ubar + B xhat2, then clipping */
        tau_cmd = p->J[j] * u_a3 + p->B[j] * xhat2;
        tau = clip(tau_cmd, -p->tau_max[j], p->tau_max[j]);
        /* 8. cost signal (46), scaled to cost_unit, and the integrand of Table II's cost */
        g = ehat_dot * (p->w1 * unit_scale) + ehat * (p->w2 * unit_scale);
        g = g + xtilde2 * (p->w3 * unit_scale);
        switch (p->cost) {
        case SMCSPO_COST_IE: f = fabs(g); break;
        case SMCSPO_COST_TISE: f = (g * t_k) * g; break; /* (47) */
        default: f = g * g; break;
        }
        if (p->cost == SMCSPO_COST_ES) {
            Jk = f;
        } else if (N == 1) {
            /* trapezoid over [t_{k-1}, t_k] divided by dt */
            Jk = ((ring ? ring[j] : 0.0) + f) * 0.5;
        } else {
            /* trapezoid over [t_{k-N}, t_k] divided by N dt (mean over the window) */
            const double *r = ring ? ring + (long)j * N : 0;
            double inner = 0.0;
            long i;
            for (i = 1; i < N; i++) inner += r ? r[(s->k + i) % N] : 0.0; /* f(k-N+1) ... f(k-1) */
            Jk = (inner + 0.5 * ((r ? r[s->k % N] : 0.0) + f)) / (double)N;
        }
        f_new[j] = f;
        cost[j] = Jk;

        /* 9. observer update, forward Euler, (9)-(11) simultaneous, driven by the applied input:
         *    ua = alpha3 ubar_applied = u + (tau - tau_cmd)/J = (tau - B xhat2)/J;
         *    (11) alpha3^2 (alpha3 xhat2 + ubar_applied - xhat3) = alpha3 (psi_hat + ua) by (12). */
        ua = u_a3 + (tau - tau_cmd) * (1.0 / p->J[j]);
        r1 = xhat2 - k1so;                   /* (9)  */
        r3 = ua + psi_hat;
        r2 = r3 - k2 * sat_o;                /* (10) */
        r3 = r3 * alpha3;                    /* (11) */
        next->xhat1[j] = xhat1 + r1 * dt;
        next->xhat2[j] = xhat2 + r2 * dt;
        next->xhat3[j] = xhat3 + r3 * dt;

        y->tau[j] = tau;
        y->tau_cmd[j] = tau_cmd;
        y->saturated[j] = (tau != tau_cmd);
        y->lambda_d[j] = lam;
        y->lambda_hat[j] = s->lambda_hat[j];
        y->cost[j] = Jk;
        y->xhat1[j] = xhat1;
        y->xhat2[j] = xhat2;
        y->xhat3[j] = xhat3;
        y->psi_hat[j] = psi_hat;
        y->s_hat[j] = s_hat;
    }
    next->initialised = 1;
    next->k = s->k + 1;

    /* 10. extremum seeking (24)-(26), minimising, with projection */
    {
        const double h = p->h, om = smcspo_omega_rad_per_sample(p);
        int channels = (p->es_mode == SMCSPO_ES_SHARED) ? 1 : n;
        int ch;
        for (ch = 0; ch < channels; ch++) {
            double Jc, zeta, eta;
            if (p->es_mode == SMCSPO_ES_SHARED) {
                if (p->shared_cost_joint == 0) {
                    Jc = 0.0;
                    for (j = 0; j < n; j++) Jc += cost[j];
                } else {
                    Jc = cost[p->shared_cost_joint - 1];
                }
            } else {
                Jc = cost[ch];
            }
            zeta = s->zeta[ch] * -h + s->cost_prev[ch]; /* (24) */
            eta = zeta * -(1.0 + h) + Jc;                /* eta = J - (1+h) zeta: J high-passed by (z-1)/(z+h) */
            next->zeta[ch] = zeta;
            next->cost_prev[ch] = Jc;
            if (p->es_enabled && p->es_update == SMCSPO_ES_UPDATE_CYCLE) {
                cycle_update(p, s, next, ch, Jc, (long)dk);
            } else if (p->es_enabled) {
                /* (25), descending: lambda_hat(k+1) = P(lambda_hat(k) - gamma alpha cos(omega k) eta(k)) */
                double lh = s->lambda_hat[ch] + eta * (-p->gamma * dither_at(p, dk) * cos(om * dk));
                lh = clip(lh, p->lambda_min[ch], p->lambda_max[ch]);
                next->lambda_hat[ch] = lh;
                next->lambda_d[ch] = lh + dither_at(p, dk + 1.0) * cos(om * (dk + 1.0)); /* (26) */
            }
            if (p->es_mode == SMCSPO_ES_SHARED) {
                for (j = 0; j < n; j++) {
                    y->cost[j] = Jc; /* the shared cost, on every joint */
                    y->cost_hp[j] = eta;
                    next->zeta[j] = next->zeta[0];
                    next->cost_prev[j] = next->cost_prev[0];
                    next->lambda_hat[j] = next->lambda_hat[0];
                    next->lambda_d[j] = next->lambda_d[0];
                    next->cycle_sum[j] = next->cycle_sum[0];
                    next->cycle_minus[j] = next->cycle_minus[0];
                    next->cycle_frozen[j] = next->cycle_frozen[0];
                }
            } else {
                y->cost_hp[ch] = eta;
            }
        }
    }

    /* 11. start-up gain schedule with bumpless transfer (smcspo_params) */
    if (p->lambda_start > 0.0) {
        double f = 1.0 - (t_k + dt) / p->t_start;
        double floor_lam;
        if (f < 0.0) f = 0.0;
        floor_lam = p->lambda_start * f;
        for (j = 0; j < n; j++) {
            const double base = p->es_enabled ? next->lambda_d[j] : p->lambda_d_ini[j];
            const double lam_new = (base >= floor_lam) ? base : floor_lam;
            if (t_k < p->t_start) {
                const double a_old = sqrt(s->lambda_d[j] * (1.0 / 3.0));
                const double psi = a_old * (a_old * next->xhat2[j] - next->xhat3[j]); /* (12), old gain */
                const double a_new = sqrt(lam_new * (1.0 / 3.0));
                next->xhat3[j] = a_new * next->xhat2[j] - psi / a_new;              /* same psi_hat */
            }
            next->lambda_d[j] = lam_new;
        }
    }
}

void smcspo_sample(const smcspo_params *p, const smcspo_state *s, const double *ring,
                   const smcspo_inputs *u, smcspo_outputs *y, smcspo_state *next,
                   double f_new[SMCSPO_N]) {
    sample_at(p, s, ring, u, y, next, f_new, (double)s->k * p->dt, (double)s->k);
}

void smcspo_commit_ring(const smcspo_params *p, long k, double *ring, const double f_new[SMCSPO_N]) {
    int j, n = p->n_joints, N = p->window_samples;
    if (p->cost == SMCSPO_COST_ES) return;
    for (j = 0; j < n; j++) ring[(long)j * N + k % N] = f_new[j];
}

/* One committed step for in-process callers (see smcspo_core.h). */
int smcspo_step(smcspo_step_buffers *b, long k, double t) {
    const smcspo_params *p = b->p;
    const smcspo_inputs *u = b->u;
    const smcspo_outputs *y = b->y;
    const smcspo_state *nx = b->next;
    const int n = p->n_joints;
    double *o = b->out;
    int j;
    if (!isfinite(t)) return 1;
    for (j = 0; j < n; j++)
        if (!(isfinite(u->q[j]) && isfinite(u->qd[j]) && isfinite(u->q_ref[j]) && isfinite(u->qd_ref[j]) &&
              isfinite(u->qdd_ref[j])))
            return 1;
    sample_at(p, b->s, b->ring, u, b->y, b->next, b->f_new, t, (double)k);
    for (j = 0; j < n; j++)
        if (!(isfinite(y->tau_cmd[j]) && isfinite(nx->xhat1[j]) && isfinite(nx->xhat2[j]) &&
              isfinite(nx->xhat3[j]) && isfinite(nx->lambda_d[j]) && isfinite(y->cost[j])))
            return 2;
    smcspo_commit_ring(p, b->s->k, b->ring, b->f_new);
    *b->s = *nx;
    for (j = 0; j < n; j++) {
        o[j] = y->tau[j];
        o[n + j] = y->tau_cmd[j];
        o[2 * n + j] = y->lambda_d[j];
        o[3 * n + j] = y->lambda_hat[j];
        o[4 * n + j] = y->cost[j];
        o[5 * n + j] = y->cost_hp[j];
        o[6 * n + j] = y->xhat1[j];
        o[7 * n + j] = y->xhat2[j];
        o[8 * n + j] = y->xhat3[j];
        o[9 * n + j] = y->psi_hat[j];
        o[10 * n + j] = y->s_hat[j];
    }
    return 0;
}
