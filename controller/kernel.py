"""The fused step: conventions.md items 1-10 as a few dense linear stages.

Why: numpy ufunc calls on 7-element arrays cost ~0.7 us each on this machine,
and the modular step (:class:`controller.smcspo.Smcspo` +
:class:`controller.es.ExtremumSeeker` + :class:`controller.costs.WindowedCost`)
needs ~70 of them. Here the step is rewritten around its only nonlinearities,
the three saturations (15), (19) and the torque clip: between them everything
is linear in the step's signals with coefficients ``const_j * lambda_j^p``,
``p in {1/2, 1, 2}``. Each linear stage is one dense matrix-vector product over
all joints (block-diagonal matrices of per-joint constants, built once), fed
with the signals and with their products by the needed powers of ``lambda_d``
(one elementwise multiply per stage, the powers recomputed by one ``power`` call
whenever ``lambda_d`` changes). The algebra is exact; results agree with the
literal formulas to rounding (tests: rtol 1e-10 against a scalar reference).

Stages (``s`` = signal rows of the work array ``W``, each of shape (n,)):

1. ``sat_o = sat((xhat1 - x1)/eps_o)``, ``ehat``, ``v = xhat2 - xd'``,
   ``xtilde1``, ``xtilde2``                                      (15), (17)
2. ``s_hat = v - k1 sat_o + c ehat``, ``sat_c = sat(s_hat/eps_c)``,
   ``psi_hat = alpha3^2 xhat2 - alpha3 xhat3``                   (28), (19), (12)
3. ``tau_cmd = J (-K sat_c - 3 lambda^2 xtilde1 - c v + xd'' - psi_hat) + B xhat2``,
   ``tau = clip(tau_cmd)``                                       (21), (5)-(6)
4. forward-Euler update (9)-(11) with ``alpha3 ubar_applied = (tau - B xhat2)/J``,
   and the cost signal ``g`` (46).
"""

from __future__ import annotations

import math

import numpy as np

# ---- rows of the work array ---------------------------------------------------------
X1, X2, X3 = 0, 1, 2                                  # observer state (committed)
XD, XDV, Q, QD, XDD = 3, 4, 5, 6, 7                   # inputs, in concatenation order
SO, E, X2C, X3C, V, XT1, XT2 = range(8, 15)           # stage 1
P_LSO, P_LE, P_LX2, P_SX3 = range(15, 19)             # lambda*sat_o, lambda*ehat, lambda*xhat2, sqrt(lambda)*xhat3
SC, XT1C, VC, SHAT, PSI = range(19, 24)               # stage 2
P_LSC, P_L2XT1, P_LV = range(24, 27)                  # lambda*sat_c, lambda^2*xtilde1, lambda*v
TAUC, TAU, SOC, PSIC, X2C2 = range(27, 32)            # stage 3
P_STAU, P_L2SO, P_SPSI, P_SX2 = range(32, 36)         # sqrt(l)*tau, l^2*sat_o, sqrt(l)*psi_hat, sqrt(l)*xhat2
X1N, X2N, X3N, G = range(36, 40)                      # stage 4
J_, ZETA, JPREV, ETA, ZETA_N, JPREV_N, LAM, LH = range(40, 48)   # extremum seeking
NROWS = 48
#: Powers of lambda_d multiplying the factor rows of stages 2, 3, 4 (in row order).
LAMBDA_POWERS = np.array([1.0, 1.0, 1.0, 0.5, 1.0, 2.0, 1.0, 0.5, 2.0, 0.5, 0.5])
#: Rows of ControlOutput, in its field order (saturated computed apart).
OUTPUT_ROWS = np.array([TAU, TAUC, LAM, LH, J_, ETA, X1, X2, X3, PSI, SHAT])


class _Stage:
    """Block-diagonal linear map ``W[out rows] = A @ W[:n_in rows]`` of per-joint coefficients."""

    def __init__(self, n: int, out_rows: range, n_in_rows: int) -> None:
        self.n = n
        self.out0 = out_rows[0]
        self.A = np.zeros((len(out_rows) * n, n_in_rows * n))
        self._ar = np.arange(n)

    def set(self, out_row: int, in_row: int, coef) -> None:
        n = self.n
        r = (out_row - self.out0) * n + self._ar
        c = in_row * n + self._ar
        self.A[r, c] += np.broadcast_to(np.asarray(coef, dtype=float), (n,))


class FusedStep:
    """One controller step over ``n`` joints (see module docstring); state in ``self.W``.

    Parameters are validated arrays from :class:`controller.adaptive.ControllerConfig`.
    """

    def __init__(self, *, J, B, eps_o, eps_c, tau_max, dt, weights, scale, h) -> None:
        n = len(J)
        self.n = n
        J = np.asarray(J, float)
        B = np.asarray(B, float)
        eo = np.asarray(eps_o, float)
        ec = np.asarray(eps_c, float)
        w1, w2, w3 = (w * scale for w in weights)
        r3 = 1.0 / math.sqrt(3.0)
        self.W = np.zeros((NROWS, n))
        self.w = self.W.reshape(-1)
        self.tau_max = np.array(tau_max, float)
        self.neg_tau_max = -self.tau_max
        self.ones = np.ones(n)
        self.m_ones = -self.ones
        self.Lam = np.zeros((len(LAMBDA_POWERS), n))

        s1 = _Stage(n, range(SO, XT2 + 1), 8)
        s1.set(SO, X1, 1.0 / eo)
        s1.set(SO, Q, -1.0 / eo)                       # (xhat1 - x1)/eps_o, saturated below (15)
        s1.set(E, X1, 1.0)
        s1.set(E, XD, -1.0)                            # ehat = xhat1 - xd
        s1.set(X2C, X2, 1.0)
        s1.set(X3C, X3, 1.0)
        s1.set(V, X2, 1.0)
        s1.set(V, XDV, -1.0)                           # xhat2 - xd'
        s1.set(XT1, X1, 1.0)
        s1.set(XT1, Q, -1.0)                           # xtilde1 = xhat1 - x1
        s1.set(XT2, X2, 1.0)
        s1.set(XT2, QD, -1.0)                          # xtilde2 = xhat2 - x2 (cost only)

        s2 = _Stage(n, range(SC, PSI + 1), P_SX3 + 1)
        for row, f in ((SC, 1.0 / ec), (SHAT, 1.0)):   # s_hat = (xhat2 - k1 sat_o - xd') + c ehat  (28)
            s2.set(row, V, f)
            s2.set(row, P_LSO, -3.0 * eo * f)          # k1 = 3 lambda eps_o                         (23)
            s2.set(row, P_LE, f)                       # c = lambda
        s2.set(XT1C, XT1, 1.0)
        s2.set(VC, V, 1.0)
        s2.set(PSI, P_LX2, 1.0 / 3.0)                  # psi_hat = alpha3^2 xhat2 - alpha3 xhat3      (12)
        s2.set(PSI, P_SX3, -r3)                        # alpha3 = sqrt(lambda/3)

        s3 = _Stage(n, range(TAUC, X2C2 + 1), P_LV + 1)
        for row in (TAUC, TAU):                        # tau = J alpha3 ubar + B xhat2, (21) in (5)-(6)
            s3.set(row, P_LSC, -J * ec)                #   -K sat_c, K = lambda eps_c
            s3.set(row, P_L2XT1, -3.0 * J)             #   xtilde1 {k2/eo + c k1/eo - k1^2/eo^2} = -3 lambda^2 xtilde1
            s3.set(row, P_LV, -J)                      #   -c (xhat2 - xd')
            s3.set(row, XDD, J)                        #   + xd''
            s3.set(row, PSI, -J)                       #   - psi_hat
            s3.set(row, X2, B)                         #   + B xhat2
        s3.set(SOC, SO, 1.0)
        s3.set(PSIC, PSI, 1.0)
        s3.set(X2C2, X2, 1.0)

        s4 = _Stage(n, range(X1N, G + 1), P_SX2 + 1)
        s4.set(X1N, X1, 1.0)                           # (9)  xhat1 += dt (xhat2 - k1 sat_o)
        s4.set(X1N, X2, dt)
        s4.set(X1N, P_LSO, -3.0 * dt * eo)
        s4.set(X2N, X2, 1.0 - dt * B / J)              # (10) xhat2 += dt (-k2 sat_o + alpha3 ubar_a + psi_hat)
        s4.set(X2N, P_L2SO, -3.0 * dt * eo)            #      k2 = 3 eps_o lambda^2
        s4.set(X2N, TAU, dt / J)                       #      alpha3 ubar_a = (tau - B xhat2)/J
        s4.set(X2N, PSI, dt)
        s4.set(X3N, X3, 1.0)                           # (11) xhat3 += dt alpha3 (psi_hat + alpha3 ubar_a)
        s4.set(X3N, P_SPSI, dt * r3)
        s4.set(X3N, P_STAU, dt * r3 / J)
        s4.set(X3N, P_SX2, -dt * r3 * B / J)
        s4.set(G, V, w1)                               # (46) g = w1 ehat' + w2 ehat + w3 xtilde2
        s4.set(G, P_LSO, -3.0 * eo * w1)               #      ehat' = xhat2 - k1 sat_o - xd'
        s4.set(G, E, w2)
        s4.set(G, XT2, w3)
        self.A1, self.A2, self.A3, self.A4 = s1.A, s2.A, s3.A, s4.A

        self._m_h = np.full(n, -float(h))
        self._m_1h = np.full(n, -(1.0 + float(h)))

        W = self.W
        w = self.w
        # views used by step(), made once
        self.in_flat = w[XD * n:(XDD + 1) * n]
        self.w1_in = w[:(XDD + 1) * n]
        self.w1_out = w[SO * n:(XT2 + 1) * n]
        self.w2_in = w[:(P_SX3 + 1) * n]
        self.w2_out = w[SC * n:(PSI + 1) * n]
        self.w3_in = w[:(P_LV + 1) * n]
        self.w3_out = w[TAUC * n:(X2C2 + 1) * n]
        self.w4_in = w[:(P_SX2 + 1) * n]
        self.w4_out = w[X1N * n:(G + 1) * n]
        self.F2, self.P2 = W[SO:X3C + 1], W[P_LSO:P_SX3 + 1]
        self.F3, self.P3 = W[SC:VC + 1], W[P_LSC:P_LV + 1]
        self.F4, self.P4 = W[TAU:X2C2 + 1], W[P_STAU:P_SX2 + 1]
        self.L2, self.L3, self.L4 = self.Lam[0:4], self.Lam[4:7], self.Lam[7:11]
        self.xhat = W[X1:X3 + 1]
        self.xhat_new = W[X1N:X3N + 1]
        self.es_state = W[ZETA:JPREV + 1]
        self.es_state_new = W[ZETA_N:JPREV_N + 1]
        (self.x1, self.x2, self.x3, self.so, self.sc, self.tau_cmd, self.tau, self.g, self.J,
         self.eta, self.lambda_d, self.lambda_hat, self.psi_hat, self.s_hat) = (
            W[X1], W[X2], W[X3], W[SO], W[SC], W[TAUC], W[TAU], W[G], W[J_], W[ETA], W[LAM],
            W[LH], W[PSI], W[SHAT])
        self._powers = LAMBDA_POWERS[:, None]

    def set_lambda(self, lambda_d) -> None:
        """Item 1: ``lambda_d`` in force (1/s) and the powers the stages need (23)."""
        lam = self.lambda_d
        lam[...] = lambda_d
        np.power(lam, self._powers, out=self.Lam)

    def control(self, q, qd, q_ref, qd_ref, qdd_ref, initialise: bool) -> None:
        """Items 2-8 into the work array (state rows untouched unless ``initialise``)."""
        W = self.W
        np.concatenate((q_ref, qd_ref, q, qd, qdd_ref), out=self.in_flat)
        if initialise:                                             # item 2
            W[X1] = W[Q]
            W[X2:X3 + 1] = 0.0
        one = self.ones
        mone = self.m_ones
        np.dot(self.A1, self.w1_in, out=self.w1_out)               # stage 1
        so = self.so
        np.maximum(so, mone, out=so)                               # sat (15)
        np.minimum(so, one, out=so)
        np.multiply(self.L2, self.F2, out=self.P2)
        np.dot(self.A2, self.w2_in, out=self.w2_out)               # stage 2: s_hat, psi_hat
        sc = self.sc
        np.maximum(sc, mone, out=sc)                               # sat (19)
        np.minimum(sc, one, out=sc)
        np.multiply(self.L3, self.F3, out=self.P3)
        np.dot(self.A3, self.w3_in, out=self.w3_out)               # stage 3: tau_cmd
        tau = self.tau
        np.maximum(tau, self.neg_tau_max, out=tau)                 # clip to +-tau_max
        np.minimum(tau, self.tau_max, out=tau)
        np.multiply(self.L4, self.F4, out=self.P4)
        np.dot(self.A4, self.w4_in, out=self.w4_out)               # stage 4: xhat(k+1), g

    def filter(self) -> None:
        """(24): ``zeta(k)``, ``eta(k)`` and the next ``J_prev`` from ``self.J`` (= ``J(k)``).

        Elementwise (not a matrix product) so that equal costs give bit-equal gains
        across joints (shared mode)."""
        W = self.W
        zn = W[ZETA_N]
        np.multiply(W[ZETA], self._m_h, out=zn)
        np.add(zn, W[JPREV], out=zn)                           # (24) zeta(k) = -h zeta(k-1) + J(k-1)
        np.multiply(zn, self._m_1h, out=self.eta)
        np.add(self.eta, self.J, out=self.eta)                 # eta(k) = J(k) - (1+h) zeta(k)
        W[JPREV_N] = self.J

    def commit(self) -> None:
        """Item 9 and (24): the new observer and filter states become current."""
        self.xhat[...] = self.xhat_new
        self.es_state[...] = self.es_state_new
