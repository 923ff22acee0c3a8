"""Baseline joint-space controllers to compare SMCSPO against (pure numpy).

Every controller here has the interface of
:class:`controller.adaptive.AdaptiveController`:
``step(k, t, q, qd, q_ref, qd_ref, qdd_ref) -> ControlOutput``, ``reset()``,
``get_state()`` / ``set_state(state)``, so the lock-step runtime can drive any
of them in place of SMCSPO. Units: rad, rad/s, rad/s^2, N m, s; arrays shape
``(n,)`` in the plant's joint order; errors are measured minus desired,
``e = q - q_ref`` (docs/conventions.md).

The fields of :class:`~controller.adaptive.ControlOutput` that only SMCSPO+ES
has are filled with finite, documented stand-ins (the wire protocol rejects
NaN), never with made-up estimates:

======================  =====================================================
field                   value for a baseline
======================  =====================================================
``lambda_d``            the fixed design bandwidth where one exists (plain
                        SMC: ``c``), else 0
``lambda_hat``          same as ``lambda_d``
``cost``, ``cost_hp``   0 (no extremum seeking)
``xhat1``               the measured ``q`` (no observer)
``xhat2``               the velocity the law used (measured or differenced)
``xhat3``, ``psi_hat``  0 (no perturbation estimate)
``s_hat``               the law's sliding variable (plain SMC), else 0
======================  =====================================================

Controllers
-----------
:class:`PDController`
    Independent-joint PD, ``tau = -Kp e - Kd e_dot``; gravity is **not**
    compensated (so a loaded joint settles with ``e = g_j / Kp_j``).
:class:`PlainSMC`
    Boundary-layer sliding mode control on the measured state with the same
    decoupled model ``J``, ``B`` as SMCSPO but **without** the perturbation
    observer: the perturbation (gravity, coupling) is fought by the switching
    gain ``K`` alone.
:class:`ComputedTorqueController`
    ``tau = M(q) (qdd_ref - Kd e_dot - Kp e) + h(q, qd)`` with the exact model
    supplied as callables (an ideal reference: it reads the plant's model,
    which no practical controller here may do).

The fixed-gain SMCSPO of the paper ("manually tuned") is
:class:`controller.adaptive.AdaptiveController` with ``es_enabled=False``; it
is not repeated here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from smcspo.controller.adaptive import ControlOutput
from smcspo.common.errors import ParameterError

#: Model callables of :class:`ComputedTorqueController`.
MassMatrixFn = Callable[[np.ndarray], np.ndarray]
BiasFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _per_joint(name: str, value, n: int, *, positive: bool = False,
               nonnegative: bool = False) -> np.ndarray:
    """Broadcast ``value`` to shape ``(n,)`` and validate it; raise ParameterError naming ``name``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number or {n} numbers, got {value!r}") from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ParameterError(f"{name} must be a scalar or have shape ({n},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite, got {arr.tolist()}")
    if positive and np.any(arr <= 0.0):
        raise ParameterError(f"{name} must be > 0 on every joint, got {arr.tolist()}")
    if nonnegative and np.any(arr < 0.0):
        raise ParameterError(f"{name} must be >= 0 on every joint, got {arr.tolist()}")
    return arr.copy()


def _check_sample(n: int, **vectors) -> list[np.ndarray]:
    out = []
    for name, v in vectors.items():
        a = np.asarray(v, dtype=float)
        if a.shape != (n,):
            raise ParameterError(f"{name} must have shape ({n},), got {a.shape}")
        out.append(a)
    return out


def _sat(y: np.ndarray) -> np.ndarray:
    """Saturation ``clip(y, -1, 1)``, the boundary-layer function of (15)/(19)."""
    return np.clip(y, -1.0, 1.0)


def _output(tau_cmd: np.ndarray, tau_max: np.ndarray, *, lambda_d: np.ndarray,
            q: np.ndarray, v: np.ndarray, s: np.ndarray) -> ControlOutput:
    """Clip ``tau_cmd`` to ``+-tau_max`` and fill a ControlOutput with the baseline stand-ins."""
    tau = np.clip(tau_cmd, -tau_max, tau_max)
    zeros = np.zeros_like(tau)
    return ControlOutput(
        tau=tau, tau_cmd=tau_cmd.copy(), saturated=tau != tau_cmd,
        lambda_d=lambda_d.copy(), lambda_hat=lambda_d.copy(),
        cost=zeros.copy(), cost_hp=zeros.copy(),
        xhat1=q.copy(), xhat2=v.copy(), xhat3=zeros.copy(), psi_hat=zeros.copy(),
        s_hat=s.copy(),
    )


def pd_gains_from_model(J, B, omega_n, zeta=1.0) -> tuple[np.ndarray, np.ndarray]:
    """PD gains that place the decoupled model's closed-loop poles.

    With the decoupled joint model ``J qdd + B qd = tau`` (4) and
    ``tau = -Kp e - Kd e_dot``, the error obeys
    ``J e'' + (B + Kd) e' + Kp e = 0``; choosing ``Kp = J omega_n^2`` and
    ``Kd = 2 zeta omega_n J - B`` gives ``s^2 + 2 zeta omega_n s + omega_n^2``.

    Parameters
    ----------
    J, B : array_like (n,)
        Decoupled inertia (kg m^2) and damping (N m s/rad).
    omega_n : float or array_like (n,)
        Natural frequency, rad/s.
    zeta : float or array_like (n,)
        Damping ratio (1 = critical).

    Returns
    -------
    Kp : ndarray (n,)
        N m/rad.
    Kd : ndarray (n,)
        N m s/rad (clipped at 0 if ``B`` alone exceeds the target damping).
    """
    J = np.atleast_1d(np.asarray(J, dtype=float))
    n = J.size
    J = _per_joint("J", J, n, positive=True)
    B = _per_joint("B", B, n, nonnegative=True)
    wn = _per_joint("omega_n", omega_n, n, positive=True)
    z = _per_joint("zeta", zeta, n, positive=True)
    return J * wn**2, np.maximum(2.0 * z * wn * J - B, 0.0)


@dataclass(frozen=True)
class PDConfig:
    """Independent-joint PD gains.

    Attributes
    ----------
    Kp : ndarray (n,)
        Proportional gain, N m/rad.
    Kd : ndarray (n,)
        Derivative gain on the measured velocity error, N m s/rad.
    tau_max : ndarray (n,)
        Torque limit, N m (the output is clipped and ``saturated`` reported).
    """

    Kp: np.ndarray
    Kd: np.ndarray
    tau_max: np.ndarray


class _Stateless:
    """The state interface (``reset`` / ``get_state`` / ``set_state``) of a controller without state."""

    def reset(self) -> None:
        """No internal state."""

    def get_state(self) -> dict:
        return {}

    def set_state(self, state: dict) -> None:
        if state:
            raise ParameterError(f"{type(self).__name__} has no state; got keys {sorted(state)}")


class PDController(_Stateless):
    """Independent-joint PD on the measured state, gravity not compensated.

    ``tau = clip(-Kp (q - q_ref) - Kd (qd - qd_ref), -tau_max, tau_max)``;
    ``qdd_ref`` is ignored (no feed-forward). The measured joint velocity
    ``qd`` the plant reports is used as is.

    Parameters
    ----------
    Kp, Kd : float or array_like (n,)
        Gains, N m/rad and N m s/rad (>= 0).
    tau_max : float or array_like (n,)
        Torque limits, N m (> 0).
    n : int, optional
        Joint count when every argument is a scalar.
    """

    name = "pd"

    def __init__(self, Kp, Kd, tau_max, n: int | None = None):
        n = n if n is not None else max(np.size(Kp), np.size(Kd), np.size(tau_max))
        self.n = int(n)
        self.config = PDConfig(Kp=_per_joint("Kp", Kp, self.n, nonnegative=True),
                               Kd=_per_joint("Kd", Kd, self.n, nonnegative=True),
                               tau_max=_per_joint("tau_max", tau_max, self.n, positive=True))

    def step(self, k, t, q, qd, q_ref, qd_ref, qdd_ref) -> ControlOutput:
        """Torque for sample ``k`` (N m); see the class docstring."""
        q, qd, q_ref, qd_ref, _ = _check_sample(self.n, q=q, qd=qd, q_ref=q_ref, qd_ref=qd_ref,
                                                 qdd_ref=qdd_ref)
        c = self.config
        tau_cmd = -c.Kp * (q - q_ref) - c.Kd * (qd - qd_ref)
        return _output(tau_cmd, c.tau_max, lambda_d=np.zeros(self.n), q=q, v=qd,
                       s=np.zeros(self.n))


@dataclass(frozen=True)
class PlainSMCConfig:
    """Boundary-layer SMC without observer.

    Attributes
    ----------
    J, B : ndarray (n,)
        Decoupled inertia (kg m^2) and damping (N m s/rad), the same model SMCSPO uses.
    c : ndarray (n,)
        Sliding-surface slope, 1/s (``s = e_dot + c e``).
    K : ndarray (n,)
        Switching gain, rad/s^2; must exceed the perturbation bound (3) for
        sliding outside the layer.
    eps_c : ndarray (n,)
        Boundary layer of ``s``, rad/s.
    tau_max : ndarray (n,)
        Torque limit, N m.
    velocity : str
        ``"measured"`` (the plant's ``qd``) or ``"difference"`` (a first-order
        low-pass filtered backward difference of the measured ``q``).
    velocity_cutoff_hz : float
        Cut-off of that low-pass filter, Hz (used with ``"difference"``).
    dt : float
        Sample time, s (used with ``"difference"``).
    """

    J: np.ndarray
    B: np.ndarray
    c: np.ndarray
    K: np.ndarray
    eps_c: np.ndarray
    tau_max: np.ndarray
    velocity: str = "measured"
    velocity_cutoff_hz: float = 50.0
    dt: float = 0.002


class PlainSMC:
    """Sliding mode control with a boundary layer on the measured state, no observer.

    With the decoupled model (4), ``x'' = tau/J - (B/J) x' + psi``, the law

    ``s = e_dot + c e``,
    ``tau = J (qdd_ref - c e_dot - K sat(s / eps_c)) + B v``

    gives ``s' = -K sat(s/eps_c) + psi``: ``psi`` (gravity, coupling,
    model error) is rejected only by the switching term, so inside the layer
    ``s -> eps_c psi / K`` and the position error settles at
    ``e = eps_c psi / (K c)`` for a constant ``psi``. This is SMCSPO's law (21)
    without ``psi_hat`` and with the measured state in place of the observer's.

    ``v`` is the measured velocity ``qd`` (``velocity="measured"``, default)
    or ``v_k = v_{k-1} + a ((q_k - q_{k-1})/dt - v_{k-1})``, a first-order
    low-pass of the backward difference with ``a = 1 - exp(-2 pi f_c dt)``
    (``velocity="difference"``; ``v_0 = 0``).

    Parameters
    ----------
    J, B, c, K, eps_c, tau_max : float or array_like (n,)
        See :class:`PlainSMCConfig`.
    velocity : {"measured", "difference"}
    velocity_cutoff_hz : float
    dt : float
    n : int, optional
        Joint count when every argument is a scalar.
    """

    name = "smc"

    def __init__(self, J, B, c, K, eps_c, tau_max, velocity: str = "measured",
                 velocity_cutoff_hz: float = 50.0, dt: float = 0.002, n: int | None = None):
        n = int(n if n is not None else max(np.size(x) for x in (J, B, c, K, eps_c, tau_max)))
        if velocity not in ("measured", "difference"):
            raise ParameterError(f"velocity must be 'measured' or 'difference', got {velocity!r}")
        if not (np.isfinite(dt) and dt > 0):
            raise ParameterError(f"dt must be a positive number of seconds, got {dt!r}")
        if not (np.isfinite(velocity_cutoff_hz) and velocity_cutoff_hz > 0):
            raise ParameterError(f"velocity_cutoff_hz must be > 0 Hz, got {velocity_cutoff_hz!r}")
        self.n = n
        self.config = PlainSMCConfig(
            J=_per_joint("J", J, n, positive=True), B=_per_joint("B", B, n, nonnegative=True),
            c=_per_joint("c", c, n, positive=True), K=_per_joint("K", K, n, positive=True),
            eps_c=_per_joint("eps_c", eps_c, n, positive=True),
            tau_max=_per_joint("tau_max", tau_max, n, positive=True),
            velocity=velocity, velocity_cutoff_hz=float(velocity_cutoff_hz), dt=float(dt))
        self._a = 1.0 - np.exp(-2.0 * np.pi * self.config.velocity_cutoff_hz * self.config.dt)
        self.reset()

    def reset(self) -> None:
        """Forget the velocity filter (next step re-initialises it)."""
        self._q_prev: np.ndarray | None = None
        self._v = np.zeros(self.n)

    def get_state(self) -> dict:
        return {"q_prev": None if self._q_prev is None else self._q_prev.copy(), "v": self._v.copy()}

    def set_state(self, state: dict) -> None:
        qp = state["q_prev"]
        self._q_prev = None if qp is None else np.asarray(qp, dtype=float).copy()
        self._v = np.asarray(state["v"], dtype=float).copy()

    def _velocity(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        if self.config.velocity == "measured":
            return qd
        if self._q_prev is not None:
            raw = (q - self._q_prev) / self.config.dt
            self._v = self._v + self._a * (raw - self._v)
        self._q_prev = q.copy()
        return self._v.copy()

    def step(self, k, t, q, qd, q_ref, qd_ref, qdd_ref) -> ControlOutput:
        """Torque for sample ``k`` (N m); see the class docstring."""
        q, qd, q_ref, qd_ref, qdd_ref = _check_sample(self.n, q=q, qd=qd, q_ref=q_ref,
                                                       qd_ref=qd_ref, qdd_ref=qdd_ref)
        c = self.config
        v = self._velocity(q, qd)
        e, e_dot = q - q_ref, v - qd_ref
        s = e_dot + c.c * e                                          # (17) on the measured state
        tau_cmd = c.J * (qdd_ref - c.c * e_dot - c.K * _sat(s / c.eps_c)) + c.B * v
        return _output(tau_cmd, c.tau_max, lambda_d=c.c, q=q, v=v, s=s)


@dataclass(frozen=True)
class CTCConfig:
    """Computed-torque gains.

    Attributes
    ----------
    Kp : ndarray (n,)
        1/s^2 (an acceleration per rad of error).
    Kd : ndarray (n,)
        1/s.
    tau_max : ndarray (n,)
        N m.
    """

    Kp: np.ndarray
    Kd: np.ndarray
    tau_max: np.ndarray


class ComputedTorqueController(_Stateless):
    """Computed-torque (inverse-dynamics) control with a supplied exact model.

    ``tau = M(q) (qdd_ref - Kd e_dot - Kp e) + h(q, qd)``, ``e = q - q_ref``,
    with ``h = C(q, qd) qd + g(q)`` (plus any joint friction the model
    includes). With the exact model and continuous time the error obeys
    ``e'' + Kd e' + Kp e = 0``; with the zero-order hold of the lock-step
    runtime the residual is of order ``dt`` (the torque is held while
    ``M(q)`` and ``h`` change over the step).

    Parameters
    ----------
    mass_matrix : callable ``M(q) -> (n, n)``
        Joint-space mass matrix, kg m^2.
    bias : callable ``h(q, qd) -> (n,)``
        Coriolis/centrifugal + gravity torque, N m.
    Kp, Kd : float or array_like (n,)
        Outer-loop gains, 1/s^2 and 1/s (>= 0).
    tau_max : float or array_like (n,)
        Torque limits, N m.
    n : int
        Joint count.
    """

    name = "ctc"

    def __init__(self, mass_matrix: MassMatrixFn, bias: BiasFn, Kp, Kd, tau_max, n: int):
        if not callable(mass_matrix) or not callable(bias):
            raise ParameterError("mass_matrix and bias must be callables M(q) and h(q, qd)")
        self.n = int(n)
        self._M, self._h = mass_matrix, bias
        self.config = CTCConfig(Kp=_per_joint("Kp", Kp, self.n, nonnegative=True),
                                Kd=_per_joint("Kd", Kd, self.n, nonnegative=True),
                                tau_max=_per_joint("tau_max", tau_max, self.n, positive=True))

    def step(self, k, t, q, qd, q_ref, qd_ref, qdd_ref) -> ControlOutput:
        """Torque for sample ``k`` (N m); see the class docstring."""
        q, qd, q_ref, qd_ref, qdd_ref = _check_sample(self.n, q=q, qd=qd, q_ref=q_ref,
                                                       qd_ref=qd_ref, qdd_ref=qdd_ref)
        c = self.config
        e, e_dot = q - q_ref, qd - qd_ref
        a = qdd_ref - c.Kd * e_dot - c.Kp * e
        M = np.asarray(self._M(q), dtype=float)
        h = np.asarray(self._h(q, qd), dtype=float)
        if M.shape != (self.n, self.n) or h.shape != (self.n,):
            raise ParameterError(f"model callables returned M {M.shape}, h {h.shape}; "
                                 f"expected ({self.n}, {self.n}) and ({self.n},)")
        tau_cmd = M @ a + h
        return _output(tau_cmd, c.tau_max, lambda_d=np.zeros(self.n), q=q, v=qd,
                       s=np.zeros(self.n))
