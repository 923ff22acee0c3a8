/* Serial-chain rigid-body dynamics: RNEA (bias forces, inverse dynamics),
 * CRBA (mass matrix), Cholesky solve, RK4. See arm_dynamics.h.
 *
 * Frames: body i is the frame of joint i after its rotation q_i about
 * ARM_AXIS[i]; its orientation relative to the parent body is
 * E_i = ARM_JOINT_R[i] * Rot(axis_i, q_i) (child -> parent), origin ARM_JOINT_P[i].
 * References: Craig, "Introduction to Robotics", recursive Newton-Euler;
 * Featherstone, "Rigid Body Dynamics Algorithms", ch. 5-6 (RNEA, CRBA). */
#include <math.h>
#include <string.h>

#include "arm_dynamics.h"

typedef double v3[3];
typedef double m3[9]; /* row-major */

static inline void cross(const double *a, const double *b, double *c) {
    double x = a[1] * b[2] - a[2] * b[1];
    double y = a[2] * b[0] - a[0] * b[2];
    double z = a[0] * b[1] - a[1] * b[0];
    c[0] = x; c[1] = y; c[2] = z;
}
static inline double dot(const double *a, const double *b) {
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}
static inline void mv(const double *M, const double *x, double *y) { /* y = M x */
    double a = M[0] * x[0] + M[1] * x[1] + M[2] * x[2];
    double b = M[3] * x[0] + M[4] * x[1] + M[5] * x[2];
    double c = M[6] * x[0] + M[7] * x[1] + M[8] * x[2];
    y[0] = a; y[1] = b; y[2] = c;
}
static inline void mtv(const double *M, const double *x, double *y) { /* y = M^T x */
    double a = M[0] * x[0] + M[3] * x[1] + M[6] * x[2];
    double b = M[1] * x[0] + M[4] * x[1] + M[7] * x[2];
    double c = M[2] * x[0] + M[5] * x[1] + M[8] * x[2];
    y[0] = a; y[1] = b; y[2] = c;
}

/* E_i(q) = JOINT_R * Rot(axis, q) (Rodrigues). */
static void joint_rotation(int i, double q, double *E) {
    const double *k = ARM_AXIS[i];
    double c = cos(q), s = sin(q), v = 1.0 - c;
    double R[9] = {
        c + k[0] * k[0] * v,        k[0] * k[1] * v - k[2] * s, k[0] * k[2] * v + k[1] * s,
        k[1] * k[0] * v + k[2] * s, c + k[1] * k[1] * v,        k[1] * k[2] * v - k[0] * s,
        k[2] * k[0] * v - k[1] * s, k[2] * k[1] * v + k[0] * s, c + k[2] * k[2] * v};
    const double *A = ARM_JOINT_R[i];
    for (int r = 0; r < 3; ++r)
        for (int col = 0; col < 3; ++col)
            E[3 * r + col] = A[3 * r] * R[col] + A[3 * r + 1] * R[3 + col] + A[3 * r + 2] * R[6 + col];
}

int arm_n_joints(void) { return ARM_N; }

/* Inertial parameters of the bodies: the URDF's, the last one optionally carrying a point
 * payload (mass m_p at r_p in its frame): mass m + m_p, centre of mass (m c + m_p r_p) / (m + m_p),
 * inertia about it by the parallel-axis theorem. */
typedef struct {
    double mass[ARM_N];
    double com[ARM_N][3];
    double I[ARM_N][9];
} bodies;

static void parallel_axis(double m, const double *d, double *I) { /* I += m (|d|^2 E - d d^T) */
    double dd = dot(d, d);
    for (int r = 0; r < 3; ++r)
        for (int s = 0; s < 3; ++s) I[3 * r + s] += m * ((r == s ? dd : 0.0) - d[r] * d[s]);
}

static void make_bodies(double payload_mass, const double *payload_offset, bodies *b) {
    memcpy(b->mass, ARM_MASS, sizeof b->mass);
    memcpy(b->com, ARM_COM, sizeof b->com);
    memcpy(b->I, ARM_I_COM, sizeof b->I);
    if (!(payload_mass > 0.0)) return;
    const int e = ARM_N - 1;
    double m = ARM_MASS[e], mt = m + payload_mass, c[3], d1[3], d2[3];
    for (int r = 0; r < 3; ++r) c[r] = (m * ARM_COM[e][r] + payload_mass * payload_offset[r]) / mt;
    for (int r = 0; r < 3; ++r) { d1[r] = ARM_COM[e][r] - c[r]; d2[r] = payload_offset[r] - c[r]; }
    parallel_axis(m, d1, b->I[e]);
    parallel_axis(payload_mass, d2, b->I[e]);
    b->mass[e] = mt;
    memcpy(b->com[e], c, sizeof c);
}

static const double NO_OFFSET[3] = {0.0, 0.0, 0.0};

/* Recursive Newton-Euler. qd or qdd may be NULL (zero). */
static void rnea(const bodies *B, const double E[ARM_N][9], const double *qd, const double *qdd,
                 const double *gravity, double *tau) {
    v3 w[ARM_N], wd[ARM_N], a[ARM_N], F[ARM_N], N[ARM_N];
    v3 wp = {0, 0, 0}, wdp = {0, 0, 0}, ap;
    ap[0] = -gravity[0]; ap[1] = -gravity[1]; ap[2] = -gravity[2]; /* base accelerates "up" */
    for (int i = 0; i < ARM_N; ++i) {
        const double *k = ARM_AXIS[i], *p = ARM_JOINT_P[i], *c = B->com[i], *I = B->I[i];
        double qdi = qd ? qd[i] : 0.0, qddi = qdd ? qdd[i] : 0.0;
        v3 t, u, Rw;
        /* angular velocity / acceleration of body i, in body i */
        mtv(E[i], wp, Rw);
        for (int r = 0; r < 3; ++r) w[i][r] = Rw[r] + k[r] * qdi;
        mtv(E[i], wdp, t);
        cross(Rw, k, u);
        for (int r = 0; r < 3; ++r) wd[i][r] = t[r] + u[r] * qdi + k[r] * qddi;
        /* linear acceleration of the origin of body i: R^T (a_p + wd_p x p + w_p x (w_p x p)) */
        cross(wp, p, t); cross(wp, t, u); cross(wdp, p, t);
        for (int r = 0; r < 3; ++r) t[r] += u[r] + ap[r];
        mtv(E[i], t, a[i]);
        /* centre-of-mass acceleration, Newton and Euler */
        v3 ac, wc;
        cross(w[i], c, wc); cross(w[i], wc, u); cross(wd[i], c, t);
        for (int r = 0; r < 3; ++r) ac[r] = a[i][r] + t[r] + u[r];
        for (int r = 0; r < 3; ++r) F[i][r] = B->mass[i] * ac[r];
        v3 Iw, Iwd;
        mv(I, w[i], Iw); mv(I, wd[i], Iwd); cross(w[i], Iw, u);
        for (int r = 0; r < 3; ++r) N[i][r] = Iwd[r] + u[r];
        memcpy(wp, w[i], sizeof wp); memcpy(wdp, wd[i], sizeof wdp); memcpy(ap, a[i], sizeof ap);
    }
    v3 f = {0, 0, 0}, n = {0, 0, 0}; /* force/moment of body i+1 on body i, in body i+1 */
    for (int i = ARM_N - 1; i >= 0; --i) {
        v3 fi, ni, t, Ef, En;
        if (i < ARM_N - 1) {
            mv(E[i + 1], f, Ef); mv(E[i + 1], n, En);
            cross(ARM_JOINT_P[i + 1], Ef, t);
            for (int r = 0; r < 3; ++r) { fi[r] = F[i][r] + Ef[r]; ni[r] = N[i][r] + En[r] + t[r]; }
        } else {
            memcpy(fi, F[i], sizeof fi); memcpy(ni, N[i], sizeof ni);
        }
        cross(B->com[i], F[i], t);
        for (int r = 0; r < 3; ++r) ni[r] += t[r];
        tau[i] = dot(ARM_AXIS[i], ni);
        memcpy(f, fi, sizeof f); memcpy(n, ni, sizeof n);
    }
}

/* Composite-rigid-body algorithm. */
static void crba(const bodies *B, const double E[ARM_N][9], double *M) {
    /* composite inertia of bodies i..N-1 in body i: mass m, first moment h = m c, inertia Io about origin */
    double m[ARM_N]; v3 h[ARM_N]; m3 Io[ARM_N];
    for (int i = 0; i < ARM_N; ++i) {
        const double *c = B->com[i], *I = B->I[i];
        double mi = B->mass[i], cc = dot(c, c);
        m[i] = mi;
        for (int r = 0; r < 3; ++r) h[i][r] = mi * c[r];
        for (int r = 0; r < 3; ++r)
            for (int s = 0; s < 3; ++s)
                Io[i][3 * r + s] = I[3 * r + s] + mi * ((r == s ? cc : 0.0) - c[r] * c[s]);
    }
    for (int i = ARM_N - 1; i > 0; --i) { /* add body i's composite to its parent i-1 */
        const double *Ei = E[i], *p = ARM_JOINT_P[i];
        v3 hE; mv(Ei, h[i], hE);
        double A[9], B[9];
        for (int r = 0; r < 3; ++r) /* A = Ei Io Ei^T */
            for (int s = 0; s < 3; ++s) {
                double acc = 0.0;
                for (int k = 0; k < 3; ++k) acc += Ei[3 * r + k] * (Io[i][3 * k] * Ei[3 * s] + Io[i][3 * k + 1] * Ei[3 * s + 1] + Io[i][3 * k + 2] * Ei[3 * s + 2]);
                B[3 * r + s] = acc;
            }
        memcpy(A, B, sizeof A);
        double pp = dot(p, p), ph = dot(p, hE);
        for (int r = 0; r < 3; ++r)
            for (int s = 0; s < 3; ++s) /* I' = A - m [p][p] - [p][hE] - [hE][p] */
                A[3 * r + s] += m[i] * ((r == s ? pp : 0.0) - p[r] * p[s])
                              + (r == s ? 2.0 * ph : 0.0) - p[r] * hE[s] - hE[r] * p[s];
        m[i - 1] += m[i];
        for (int r = 0; r < 3; ++r) h[i - 1][r] += hE[r] + m[i] * p[r];
        for (int k = 0; k < 9; ++k) Io[i - 1][k] += A[k];
    }
    for (int i = 0; i < ARM_N; ++i) {
        const double *k = ARM_AXIS[i];
        v3 n, f, t;
        mv(Io[i], k, n);            /* moment about the origin of body i */
        cross(k, h[i], f);          /* force: axis x first moment */
        M[i * ARM_N + i] = dot(k, n);
        for (int j = i - 1; j >= 0; --j) { /* carry the spatial force to body j */
            v3 Ef, En;
            mv(E[j + 1], f, Ef); mv(E[j + 1], n, En);
            cross(ARM_JOINT_P[j + 1], Ef, t);
            for (int r = 0; r < 3; ++r) { f[r] = Ef[r]; n[r] = En[r] + t[r]; }
            M[j * ARM_N + i] = M[i * ARM_N + j] = dot(ARM_AXIS[j], n);
        }
    }
}

static void rotations(const double *q, double E[ARM_N][9]) {
    for (int i = 0; i < ARM_N; ++i) joint_rotation(i, q[i], E[i]);
}

void arm_rnea(const double *q, const double *qd, const double *qdd, const double *gravity, double *tau) {
    double E[ARM_N][9];
    bodies B;
    make_bodies(0.0, NO_OFFSET, &B);
    rotations(q, E);
    rnea(&B, E, qd, qdd, gravity, tau);
}

void arm_mass_matrix(const double *q, double *M) {
    double E[ARM_N][9];
    bodies B;
    make_bodies(0.0, NO_OFFSET, &B);
    rotations(q, E);
    crba(&B, E, M);
}

int arm_forward_dynamics(const arm_model_params *p, const double *q, const double *qd,
                         const double *tau, double *qdd) {
    double E[ARM_N][9], M[ARM_N * ARM_N], b[ARM_N];
    bodies B;
    make_bodies(p->payload_mass, p->payload_offset, &B);
    rotations(q, E);
    crba(&B, E, M);
    rnea(&B, E, qd, NULL, p->gravity, b);
    for (int i = 0; i < ARM_N; ++i) {
        double fr = p->viscous[i] * qd[i];
        if (p->coulomb[i] != 0.0) fr += p->coulomb[i] * tanh(qd[i] / p->coulomb_vscale);
        b[i] = tau[i] - b[i] - fr;
        M[i * ARM_N + i] += p->armature[i];
    }
    /* Cholesky M = L L^T in place (lower triangle), then two triangular solves. */
    for (int j = 0; j < ARM_N; ++j) {
        double d = M[j * ARM_N + j];
        for (int k = 0; k < j; ++k) d -= M[j * ARM_N + k] * M[j * ARM_N + k];
        if (!(d > 0.0)) return -1;
        d = sqrt(d);
        M[j * ARM_N + j] = d;
        for (int i = j + 1; i < ARM_N; ++i) {
            double s = M[i * ARM_N + j];
            for (int k = 0; k < j; ++k) s -= M[i * ARM_N + k] * M[j * ARM_N + k];
            M[i * ARM_N + j] = s / d;
        }
    }
    for (int i = 0; i < ARM_N; ++i) {
        double s = b[i];
        for (int k = 0; k < i; ++k) s -= M[i * ARM_N + k] * b[k];
        b[i] = s / M[i * ARM_N + i];
    }
    for (int i = ARM_N - 1; i >= 0; --i) {
        double s = b[i];
        for (int k = i + 1; k < ARM_N; ++k) s -= M[k * ARM_N + i] * b[k];
        b[i] = s / M[i * ARM_N + i];
    }
    memcpy(qdd, b, sizeof b);
    return 0;
}

int arm_forward_dynamics_flat(const double *viscous, const double *coulomb, const double *armature,
                              double coulomb_vscale, const double *gravity, const double *q,
                              const double *qd, const double *tau, double *qdd) {
    return arm_forward_dynamics_payload_flat(viscous, coulomb, armature, coulomb_vscale, gravity, 0.0, NO_OFFSET,
                                             q, qd, tau, qdd);
}

int arm_forward_dynamics_payload_flat(const double *viscous, const double *coulomb, const double *armature,
                                      double coulomb_vscale, const double *gravity, double payload_mass,
                                      const double *payload_offset, const double *q, const double *qd,
                                      const double *tau, double *qdd) {
    arm_model_params p;
    memcpy(p.viscous, viscous, sizeof p.viscous);
    memcpy(p.coulomb, coulomb, sizeof p.coulomb);
    memcpy(p.armature, armature, sizeof p.armature);
    p.coulomb_vscale = coulomb_vscale;
    memcpy(p.gravity, gravity, sizeof p.gravity);
    p.payload_mass = payload_mass;
    memcpy(p.payload_offset, payload_offset, sizeof p.payload_offset);
    return arm_forward_dynamics(&p, q, qd, tau, qdd);
}

int arm_rk4_step(const arm_model_params *p, double h, double *q, double *qd, const double *tau) {
    double k1q[ARM_N], k1v[ARM_N], k2q[ARM_N], k2v[ARM_N], k3q[ARM_N], k3v[ARM_N], k4q[ARM_N], k4v[ARM_N];
    double qt[ARM_N], vt[ARM_N];
    memcpy(k1q, qd, sizeof k1q);
    if (arm_forward_dynamics(p, q, qd, tau, k1v)) return -1;
    for (int i = 0; i < ARM_N; ++i) { qt[i] = q[i] + 0.5 * h * k1q[i]; vt[i] = qd[i] + 0.5 * h * k1v[i]; }
    memcpy(k2q, vt, sizeof k2q);
    if (arm_forward_dynamics(p, qt, vt, tau, k2v)) return -1;
    for (int i = 0; i < ARM_N; ++i) { qt[i] = q[i] + 0.5 * h * k2q[i]; vt[i] = qd[i] + 0.5 * h * k2v[i]; }
    memcpy(k3q, vt, sizeof k3q);
    if (arm_forward_dynamics(p, qt, vt, tau, k3v)) return -1;
    for (int i = 0; i < ARM_N; ++i) { qt[i] = q[i] + h * k3q[i]; vt[i] = qd[i] + h * k3v[i]; }
    memcpy(k4q, vt, sizeof k4q);
    if (arm_forward_dynamics(p, qt, vt, tau, k4v)) return -1;
    for (int i = 0; i < ARM_N; ++i) {
        q[i] += h / 6.0 * (k1q[i] + 2.0 * k2q[i] + 2.0 * k3q[i] + k4q[i]);
        qd[i] += h / 6.0 * (k1v[i] + 2.0 * k2v[i] + 2.0 * k3v[i] + k4v[i]);
    }
    return 0;
}

void arm_enforce_limits(double *q, double *qd) {
    for (int i = 0; i < ARM_N; ++i) {
        const double v = ARM_VELOCITY_LIMIT[i];
        if (v > 0.0) qd[i] = qd[i] > v ? v : (qd[i] < -v ? -v : qd[i]);
        if (q[i] > ARM_UPPER[i]) { q[i] = ARM_UPPER[i]; if (qd[i] > 0.0) qd[i] = 0.0; }
        else if (q[i] < ARM_LOWER[i]) { q[i] = ARM_LOWER[i]; if (qd[i] < 0.0) qd[i] = 0.0; }
    }
}
