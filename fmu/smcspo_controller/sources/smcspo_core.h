/*
 * SMCSPO + extremum seeking: the pure numerical core of the controller FMU.
 *
 * Implements exactly the step of docs/conventions.md ("One step, in order"),
 * the same as the Python controller (controller/adaptive.py), so the two
 * agree to 1e-9 (tests/test_controller_fmu*.py keeps them together).
 * No FMI, no I/O, no allocation here: plain structs and one pure function
 * smcspo_sample() that maps (parameters, state at k, inputs at k) to
 * (outputs of step k, state at k+1). The FMI 2.0 wrapper is fmi2_smcspo.c.
 *
 * Units: rad, rad/s, rad/s^2, N m, kg m^2, N m s/rad, s; lambda_d in 1/s.
 */
#ifndef SMCSPO_CORE_H
#define SMCSPO_CORE_H

#ifndef SMCSPO_MAX_JOINTS
#define SMCSPO_MAX_JOINTS 7
#endif

#define SMCSPO_N SMCSPO_MAX_JOINTS

/* Enumerations (values as in modelDescription.xml). */
enum { SMCSPO_COST_ES = 1, SMCSPO_COST_IE = 2, SMCSPO_COST_ISE = 3, SMCSPO_COST_TISE = 4 };
enum { SMCSPO_OMEGA_RAD_PER_SAMPLE = 1, SMCSPO_OMEGA_HZ = 2 };
enum { SMCSPO_COST_UNIT_RAD = 1, SMCSPO_COST_UNIT_DEG = 2 };
enum { SMCSPO_ES_PER_JOINT = 1, SMCSPO_ES_SHARED = 2 };
enum { SMCSPO_ES_UPDATE_SAMPLE = 1, SMCSPO_ES_UPDATE_CYCLE = 2 };

/* Parameters (fixed during a run). Per-joint arrays use entries [0, n). */
typedef struct {
    int n_joints;                  /* number of joints used, 1..SMCSPO_MAX_JOINTS */
    double dt;                     /* sampling period, s */
    double J[SMCSPO_N];            /* decoupled inertia, kg m^2, > 0 */
    double B[SMCSPO_N];            /* decoupled damping, N m s/rad */
    double eps_o[SMCSPO_N];        /* observer boundary layer, rad, > 0 */
    double eps_c[SMCSPO_N];        /* sliding-surface boundary layer, rad/s, > 0 */
    double tau_max[SMCSPO_N];      /* torque limit, N m, > 0 */
    double lambda_d_ini[SMCSPO_N]; /* initial gain lambda_d, 1/s, > 0 */
    int es_enabled;                /* 0: lambda_d stays at lambda_d_ini */
    int es_mode;                   /* SMCSPO_ES_PER_JOINT or SMCSPO_ES_SHARED */
    int shared_cost_joint;         /* shared mode: 0 = sum of joint costs, j = joint j (1-based) */
    double h;                      /* high-pass filter pole, (24) */
    double omega;                  /* modulation frequency, unit per omega_unit */
    int omega_unit;                /* SMCSPO_OMEGA_* */
    double alpha;                  /* dither amplitude, 1/s, (26) */
    double gamma;                  /* adaptation gain, (25) */
    double lambda_min[SMCSPO_N];   /* projection bounds of lambda_hat, 1/s */
    double lambda_max[SMCSPO_N];
    int cost;                      /* SMCSPO_COST_* */
    int cost_unit;                 /* SMCSPO_COST_UNIT_* */
    double w1, w2, w3;             /* cost weights, (46) */
    int window_samples;            /* N >= 1 (cost window) */
    /* Start-up gain schedule (not in the paper; docs/controller.md, Start-up): the gain in
     * force is max(lambda_d, lambda_start (1 - t/t_start)) until t_start, and while
     * t_k < t_start every gain change keeps psi_hat (12) continuous (xhat3 re-set). */
    double lambda_start;           /* 1/s, >= 0; 0 = off (the paper's start) */
    double t_start;                /* s, > 0 */
    /* Dither fade (not in the paper): with fade_end > 0 the dither amplitude of step k is
     * alpha w(k dt), w = 1 up to fade_start, linear to 0 at fade_end (ES then stops). */
    double fade_start;             /* s, 0 <= fade_start < fade_end */
    double fade_end;               /* s; 0 = no fade */
    /* ES over the cycles of a periodic task (not in the paper; controller/es.py, docs/controller.md):
     * cycle c = samples cycle_offset + c M .. + M - 1 (M = cycle_samples); lambda_d = lambda_hat
     * - alpha (-1)^c; after an odd cycle lambda_hat -= gamma (C_c - C_{c-1})/(C_c + C_{c-1}), C_c the
     * cycle's mean cost, projected; frozen at a cycle's lambda_d once its C_c < cycle_target > 0, or
     * after a pair's step once its |C_+ - C_-|/(C_+ + C_-) < cycle_settle > 0; a frozen seeker re-arms
     * once a cycle's C_c > (1 + cycle_rearm) C_f (C_f the cost it froze at), cycle_rearm > 0. */
    int es_update;                 /* SMCSPO_ES_UPDATE_SAMPLE (the paper's (24)-(26)) or _CYCLE */
    int cycle_samples;             /* M >= 2 with es_update = cycle */
    int cycle_offset;              /* first sample of cycle 0, >= 0 */
    double cycle_target;           /* cost units, >= 0; 0 = no freeze */
    double cycle_settle;           /* in [0, 1); 0 = no freeze when settled */
    double cycle_rearm;            /* fraction, >= 0; 0 = never re-arm */
} smcspo_params;

/* Explicit controller state at sample k (before step k). */
typedef struct {
    long k;                        /* index of the next sample */
    int initialised;               /* 0 until the first step after a reset */
    double xhat1[SMCSPO_N], xhat2[SMCSPO_N], xhat3[SMCSPO_N];
    double lambda_hat[SMCSPO_N];   /* lambda_hat(k) per ES channel (shared: all equal) */
    double lambda_d[SMCSPO_N];     /* lambda_d(k) in force at step k */
    double zeta[SMCSPO_N];         /* zeta(k-1) per ES channel, (24) */
    double cost_prev[SMCSPO_N];    /* J(k-1) per ES channel */
    double cycle_sum[SMCSPO_N];    /* es_update = cycle: sum of J over the current cycle */
    double cycle_minus[SMCSPO_N];  /* the mean cost of the last even (-alpha) cycle; frozen: C_f */
    double cycle_frozen[SMCSPO_N]; /* 1.0 once frozen by cycle_target, else 0.0 */
} smcspo_state;

/* Inputs of one sample. */
typedef struct {
    double q[SMCSPO_N], qd[SMCSPO_N];
    double q_ref[SMCSPO_N], qd_ref[SMCSPO_N], qdd_ref[SMCSPO_N];
} smcspo_inputs;

/* Outputs of step k (estimates are the values the control law used). */
typedef struct {
    double tau[SMCSPO_N], tau_cmd[SMCSPO_N];
    int saturated[SMCSPO_N];
    double lambda_d[SMCSPO_N], lambda_hat[SMCSPO_N];
    double cost[SMCSPO_N], cost_hp[SMCSPO_N];
    double xhat1[SMCSPO_N], xhat2[SMCSPO_N], xhat3[SMCSPO_N];
    double psi_hat[SMCSPO_N], s_hat[SMCSPO_N];
} smcspo_outputs;

/*
 * Cost history: the integrand values f(k-N) ... f(k-1) per joint, N =
 * window_samples, in a ring (slot (k mod N) holds f(k-N)). Samples before
 * k = 0 are 0. Storage is owned by the caller: n_joints * N doubles,
 * joint j's ring at ring[j * N].
 */

/* Validate p. Returns 0 if valid; otherwise writes a message naming the
 * parameter into msg (size msg_size) and returns -1. */
int smcspo_validate(const smcspo_params *p, char *msg, unsigned long msg_size);

/* The modulation frequency in rad/sample. */
double smcspo_omega_rad_per_sample(const smcspo_params *p);

/* The state after a reset (k = 0, lambda_d(0) per (26)). */
void smcspo_reset(const smcspo_params *p, smcspo_state *s, double *ring);

/*
 * Step k: from p, the state s at k, the cost history ring and the inputs u,
 * compute the outputs y of step k (ring == NULL: all history is 0), the state next at k+1 and the integrand
 * f_new[j] = f(k) to store into the ring on commit. Pure: s and ring are
 * not modified (next may not alias s).
 */
void smcspo_sample(const smcspo_params *p, const smcspo_state *s, const double *ring,
                   const smcspo_inputs *u, smcspo_outputs *y, smcspo_state *next,
                   double f_new[SMCSPO_N]);

/* Commit step k: store f_new into the ring (overwriting f(k-N)). */
void smcspo_commit_ring(const smcspo_params *p, long k, double *ring, const double f_new[SMCSPO_N]);

/*
 * In-process entry point (controller/native.py calls it through ctypes; the
 * FMU does not use it): one committed step in a single call. The buffers are
 * the caller's and fixed for its lifetime, so a step passes one pointer.
 */
typedef struct {
    const smcspo_params *p;
    smcspo_state *s;        /* state at k, replaced by the state at k+1 on success */
    double *ring;           /* cost history (see above), n_joints * window_samples doubles */
    const smcspo_inputs *u; /* inputs of sample k */
    smcspo_outputs *y;      /* outputs of step k */
    smcspo_state *next;     /* scratch (must not alias s) */
    double *f_new;          /* scratch, SMCSPO_N doubles */
    double *out;            /* 11 * n_joints doubles: tau, tau_cmd, lambda_d, lambda_hat, cost, cost_hp,
                               xhat1, xhat2, xhat3, psi_hat, s_hat (rows of n_joints) */
} smcspo_step_buffers;

/*
 * Step k = smcspo_sample with the caller's dither index k and TISE time t (s)
 * instead of s->k (which keeps indexing the cost ring), then the ring commit
 * and s = next; outputs copied to b->out. Same arithmetic as smcspo_sample.
 * Returns 0; 1 if t or an input is not finite, 2 if the new state or the
 * outputs are not finite (diverged); on 1 or 2 nothing is committed.
 */
int smcspo_step(smcspo_step_buffers *b, long k, double t);

#endif
