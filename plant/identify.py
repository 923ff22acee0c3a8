"""Identification of each joint's decoupled inertia ``J_j`` and damping ``B_j`` (eq. 4).

The controller's model of joint ``j`` is eq. (4),
``J_j qdd_j + B_j qd_j = tau_j + J_j psi_j``: everything else (gravity,
coupling, Coriolis) is the perturbation ``psi_j`` the observer estimates.
This module estimates ``J_j`` and ``B_j`` by *exciting the plant through the
plant interface only* (:meth:`plant.base.Plant.reset` / ``step``): it reads
no model internals, so it works on any :class:`plant.base.Plant` (PyBullet,
an FMU).

Method (per pose ``q0``; all numbers are parameters of :class:`IdentifyConfig`):

1. **Probe** (gain design only). From rest at ``q0``, one step with zero
   torque and one step with a torque pulse ``delta_j`` on joint ``j``; the
   difference of the velocities after one step is
   ``dt * (M^-1)_jj * delta_j`` (gravity cancels). ``Jp_j = 1 / (M^-1)_jj``
   is the joint's inertia with every other joint free, a lower bound of the
   locked-joint inertia ``M_jj``; it sets the PD gains below so that the
   loop is stable and equally fast on every joint whatever its inertia
   (KUKA's wrist is 1e-3 kg m^2, its shoulder 3 kg m^2).
2. **Hold.** Every joint is held at ``q0`` by a PD with natural frequency
   ``f_hold`` (Hz): stiffness ``Kp = J_gain w^2`` and damping
   ``Kd = 2 zeta Jp w``, plus an integral term that runs during the settling
   phase only and then stays constant (it learns the gravity torque, so the
   arm sits at ``q0`` itself, not sagged by ``g/Kp``). Pass 1 uses
   ``J_gain = Jp``; pass 2 (``passes = 2``) uses pass 1's fitted ``J``
   (about ``M_jj``), so the held joints get the designed bandwidth; the
   damping stays on ``Jp`` for the sampled loop's stability (see
   ``_excite_and_fit``).
3. **Excite.** Joint ``j`` alone switches to a soft PD (``f_test``) and gets a
   Schroeder-phased multi-sine torque (``f_min .. f_max``) on top, scaled so
   that its static deflection is ``q_amp`` rad; the other joints stay stiffly
   held (their bandwidth ``f_hold`` is well above ``f_max``), so joint ``j``
   sees the locked-joint inertia ``M_jj(q0)``.
4. **Fit, integral form (no differentiation of noise).** Over each sample
   interval the ODE ``J qdd + B qd + k (q - q0) + c = tau`` integrates (exactly
   but for the trapezoid on the ``k`` term) to ``J (qd[k+1] - qd[k]) + B (q[k+1] - q[k]) + k int(q - q0) + c dt =
   tau_k dt`` (``tau`` is held over the interval). Summing over windows of
   ``window`` intervals gives one row per window; least squares on the
   regressor ``[dqd, dq, int(q - q0), dt]`` gives ``J``, ``B``, the stiffness
   ``k`` (the gravity gradient, which would otherwise bias ``J``) and the
   constant ``c`` (gravity at ``q0``). The applied torque is the plant's
   reported ``tau_applied`` (after saturation).

Residuals (coupling, Coriolis, the variation of gravity beyond linear) are
reported per joint as an RMS torque and as ``r2``.

Which ``J`` to control with: the fit estimates the locked-joint inertia
``M_jj``, which is what eq. (4) describes, but on arms without rotor
inertia the decoupled SMCSPO loop diverges with it (``M^-1 diag(M_jj)`` has
eigenvalues up to 11-17 along the default moves). :func:`free_inertia_along`
measures the smaller free-joint inertia along a move; ``smcspo identify
--move-to`` writes ``0.7 x`` its minimum to the file's ``[recommended]``
table (see ``benchmarks/closed_loop_probe.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, asdict
from pathlib import Path
from typing import Callable

import numpy as np

from smcspo.common.errors import ParameterError, PlantError
from smcspo.common.toml_text import toml_literal
from smcspo.plant.base import Plant


@dataclass(frozen=True)
class IdentifyConfig:
    """Settings of :func:`identify` (defaults are those of the committed files).

    Attributes
    ----------
    t_settle : float
        Hold time before each excitation, s (the integral term learns gravity).
    t_excite : float
        Excitation time per joint, s (at least one period of ``f_min``).
    f_min, f_max : float
        Multi-sine band, Hz. ``n_sines`` frequencies, harmonics of ``f_min``
        spread evenly over the band.
    n_sines : int
        Number of sine components.
    q_amp : float
        Static deflection the excitation torque would cause on the soft PD, rad.
    f_hold, zeta_hold : float
        Natural frequency (Hz) and damping ratio of the stiff hold PD.
    f_test, zeta_test : float
        Same for the excited joint's soft PD.
    w_integral : float
        Integral-action corner, rad/s (``Ki = Kp * w_integral``), settle phase only.
    probe_fraction : float
        Probe pulse, as a fraction of the joint's effort limit.
    window : int
        Sample intervals summed per regression row (1 = every sample).
    passes : int
        Identification passes; pass 1 designs its PD gains on the probe's
        ``Jp`` (a lower bound, so the held joints are softer than designed),
        each later pass on the previous pass's fitted ``J`` (about ``M_jj``).
    """

    t_settle: float = 0.6
    t_excite: float = 4.0
    f_min: float = 0.25
    f_max: float = 2.0
    n_sines: int = 8
    q_amp: float = 0.05
    f_hold: float = 10.0
    zeta_hold: float = 0.8
    f_test: float = 1.0
    zeta_test: float = 1.0
    w_integral: float = 5.0
    probe_fraction: float = 0.02
    window: int = 1
    passes: int = 2

    def validate(self) -> None:
        for name in ("t_settle", "t_excite", "f_min", "f_max", "q_amp", "f_hold", "zeta_hold",
                     "f_test", "zeta_test", "probe_fraction"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ParameterError(f"identify: {name} must be a positive number, got {v!r}")
        if self.w_integral < 0:
            raise ParameterError(f"identify: w_integral must be >= 0, got {self.w_integral!r}")
        if self.f_max <= self.f_min:
            raise ParameterError(f"identify: f_max ({self.f_max}) must exceed f_min ({self.f_min})")
        if self.f_max >= self.f_hold / 2:
            raise ParameterError(f"identify: f_max ({self.f_max} Hz) must stay below half of f_hold "
                                 f"({self.f_hold} Hz) so the held joints stay locked")
        if int(self.n_sines) < 1 or int(self.window) < 1 or int(self.passes) < 1:
            raise ParameterError("identify: n_sines, window and passes must be >= 1")
        if self.t_excite * self.f_min < 1.0 - 1e-9:
            raise ParameterError(f"identify: t_excite ({self.t_excite} s) must cover one period of "
                                 f"f_min ({self.f_min} Hz)")


@dataclass
class IdentifyResult:
    """Per-joint estimates and fit quality.

    Attributes (arrays shape (n,))
    ------------------------------
    J : kg m^2, decoupled inertia (fit).
    B : N m s/rad, decoupled damping (fit, may be slightly negative).
    stiffness : N m/rad, the fitted ``k`` (gravity gradient about ``q0``).
    offset : N m, the fitted constant ``c`` (gravity torque at ``q0``).
    J_probe : kg m^2, ``1/(M^-1)_jj`` from the one-step probe (joints free).
    residual_rms : N m, RMS of the fit residual (torque units).
    tau_rms : N m, RMS of the regressed torque (for scale).
    r2 : 1 - residual variance / torque variance.
    q_dev_max : rad, largest deviation from ``q0`` of any joint during the excitation of ``j``.
    tau_peak : N m, largest torque applied to ``j`` during its excitation.
    """

    joint_names: tuple[str, ...]
    q0: np.ndarray
    dt: float
    J: np.ndarray
    B: np.ndarray
    stiffness: np.ndarray
    offset: np.ndarray
    J_probe: np.ndarray
    residual_rms: np.ndarray
    tau_rms: np.ndarray
    r2: np.ndarray
    q_dev_max: np.ndarray
    tau_peak: np.ndarray
    config: IdentifyConfig = field(default_factory=IdentifyConfig)


def multisine(t: np.ndarray, f_min: float, f_max: float, n_sines: int) -> np.ndarray:
    """Unit-peak Schroeder-phased multi-sine at ``t`` (s); frequencies evenly in ``[f_min, f_max]`` Hz.

    Frequencies are rounded to harmonics of ``f_min`` so the signal is periodic
    with period ``1/f_min``; the peak is normalised over one period.
    """
    n = int(n_sines)
    harmonics = np.unique(np.round(np.linspace(1.0, f_max / f_min, n)).astype(int))
    freqs = harmonics * f_min
    m = len(freqs)
    phases = -np.pi * np.arange(1, m + 1) * np.arange(0, m) / m  # Schroeder
    def raw(tt):
        tt = np.asarray(tt, dtype=float)[..., None]
        return np.sum(np.cos(2 * np.pi * freqs * tt + phases), axis=-1) / m
    period = np.linspace(0.0, 1.0 / f_min, 4001)
    peak = float(np.max(np.abs(raw(period))))
    return raw(t) / peak


def probe_inverse_inertia(plant: Plant, q0: np.ndarray, fraction: float = 0.02) -> np.ndarray:
    """``(M^-1)_jj`` at ``q0`` per joint (1/(kg m^2)) from one-step torque pulses, via reset/step only.

    ``qd(dt)`` with a pulse ``delta`` on joint ``j`` minus ``qd(dt)`` without it
    is ``dt (M^-1)_jj delta`` to first order in ``dt`` (exactly, for a
    semi-implicit Euler plant).
    """
    n = plant.n_joints
    zero = np.zeros(n)
    plant.reset(q0, zero)
    base = plant.step(zero).qd
    out = np.empty(n)
    for j in range(n):
        delta = fraction * plant.effort_limits[j]
        tau = zero.copy()
        tau[j] = delta
        plant.reset(q0, zero)
        qd = plant.step(tau).qd
        out[j] = (qd[j] - base[j]) / (plant.dt * delta)
    if not np.all(np.isfinite(out)) or np.any(out <= 0):
        raise PlantError(f"identify: the probe found a non-positive inverse inertia {out.tolist()}; "
                         "is the plant torque-driven and free to move at q0?")
    return out


def free_inertia_along(plant: Plant, q_start, q_goal, n_poses: int = 11,
                       fraction: float = 0.02) -> np.ndarray:
    """Smallest free-joint inertia ``1/(M^-1)_jj`` per joint over a straight joint-space move, kg m^2.

    Probes (:func:`probe_inverse_inertia`, reset/step only) at ``n_poses``
    poses evenly from ``q_start`` to ``q_goal`` (rad) and keeps each joint's
    minimum. This is the stability-relevant inertia of the decoupled
    controller: with ``J = diag(J_j)`` the true input gain relative to the
    assumed one is ``M(q)^-1 J``; its largest eigenvalue sets how much faster
    than designed the observer/controller loop runs on the arm's stiffest
    coupled mode. With ``J_j = M_jj`` it reaches 8-17 on these arms (the
    loop diverges at any useful ``lambda_d``); with ``J_j`` = this minimum it
    stays about 2 along the move (measured, benchmarks/closed_loop_probe.py).
    """
    q_start = np.asarray(q_start, dtype=float)
    q_goal = np.asarray(q_goal, dtype=float)
    return np.min([1.0 / probe_inverse_inertia(plant, q_start + (q_goal - q_start) * s, fraction)
                   for s in np.linspace(0.0, 1.0, int(n_poses))], axis=0)


def _fit_joint(q, qd, tau, q0j, dt, window):
    """Integral-form least squares of one joint; returns (theta, residual_rms, tau_rms, r2)."""
    dqd = np.diff(qd)
    dq = np.diff(q)
    iq = 0.5 * (q[1:] + q[:-1] - 2 * q0j) * dt  # trapezoid of (q - q0)
    rhs = tau * dt
    A = np.column_stack([dqd, dq, iq, np.full_like(dq, dt)])
    if window > 1:
        m = (len(rhs) // window) * window
        A = A[:m].reshape(-1, window, 4).sum(axis=1)
        rhs = rhs[:m].reshape(-1, window).sum(axis=1)
    # scale columns for conditioning
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    theta_s, *_ = np.linalg.lstsq(A / scale, rhs, rcond=None)
    theta = theta_s / scale
    res = rhs - A @ theta
    # in torque units: divide each row by its duration
    row_dt = dt * window
    res_t = res / row_dt
    tau_rows = rhs / row_dt
    tau_rms = float(np.sqrt(np.mean(tau_rows ** 2)))
    var = float(np.var(tau_rows))
    r2 = 1.0 - float(np.var(res_t)) / var if var > 0 else float("nan")
    return theta, float(np.sqrt(np.mean(res_t ** 2))), tau_rms, r2


def identify(plant: Plant, q0, config: IdentifyConfig | None = None,
             joints: list[int] | None = None,
             progress: Callable[[int, int], None] | None = None) -> IdentifyResult:
    """Estimate every joint's decoupled ``J_j`` (kg m^2) and ``B_j`` (N m s/rad) at pose ``q0`` (rad).

    Uses only ``plant.reset`` / ``plant.step`` (see the module docstring for
    the method). ``joints`` limits the excitation to some joints (the others
    get NaN); default all. ``progress(done, total)``: called after each joint's
    excitation, ``total = passes * len(joints)``.
    """
    cfg = config or IdentifyConfig()
    cfg.validate()
    n, dt = plant.n_joints, plant.dt
    q0 = np.asarray(q0, dtype=float)
    if q0.shape != (n,) or not np.all(np.isfinite(q0)):
        raise ParameterError(f"identify: q0 must be {n} finite angles (rad) for joints "
                             f"{list(plant.joint_names)}, got {q0.tolist()}")
    joints = list(range(n)) if joints is None else list(joints)

    inv_m = probe_inverse_inertia(plant, q0, cfg.probe_fraction)
    J_probe = 1.0 / inv_m
    J_gain = J_probe
    total, done = int(cfg.passes) * len(joints), [0]

    def joint_done() -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0], total)

    for _ in range(int(cfg.passes)):
        res = _excite_and_fit(plant, q0, cfg, joints, J_gain, J_probe, joint_done)
        # the next pass designs its gains on the fitted (locked-joint) inertia;
        # never below the probe's bound, which keeps the loop stable
        J_gain = np.where(np.isfinite(res["J"]), np.maximum(res["J"], J_probe), J_probe)
    return IdentifyResult(joint_names=tuple(plant.joint_names), q0=q0, dt=dt,
                          J_probe=J_probe, config=cfg, **res)


def _excite_and_fit(plant: Plant, q0: np.ndarray, cfg: IdentifyConfig, joints: list[int],
                    J_gain: np.ndarray, J_probe: np.ndarray,
                    joint_done: Callable[[], None] = lambda: None) -> dict:
    """One identification pass: stiffness designed on ``J_gain``, damping on ``J_probe`` (kg m^2).

    Why the damping uses the probe's (free-joint) inertia: at high frequency
    the held joints are not locked, and the explicit velocity feedback of a
    sampled PD is stable only while ``dt * eig(M^-1 Kd) < 2``; with
    ``Kd ~ J_probe`` the diagonal of ``M^-1 Kd`` is ``2 zeta w dt`` (0.2 at the
    defaults) and its largest eigenvalue stays below 2 for these arms, while
    ``Kd ~ M_jj`` makes it up to 6x larger (the KUKA's shoulder and elbow
    pass: measured unstable). The stiffness margin is far larger
    (``dt^2 eig(M^-1 Kp) < 4``), so ``Kp`` can use the locked inertia and the
    held joints get the designed bandwidth ``f_hold``.
    """
    n, dt = plant.n_joints, plant.dt
    w_h, w_t = 2 * np.pi * cfg.f_hold, 2 * np.pi * cfg.f_test
    kp_hold = J_gain * w_h ** 2
    kd_hold = 2 * cfg.zeta_hold * J_probe * w_h
    ki_hold = kp_hold * cfg.w_integral

    n_settle = int(round(cfg.t_settle / dt))
    n_exc = int(round(cfg.t_excite / dt))
    t_exc = np.arange(n_exc) * dt
    shape = multisine(t_exc, cfg.f_min, cfg.f_max, cfg.n_sines)
    tau_max = plant.effort_limits

    res = {k: np.full(n, np.nan) for k in
           ("J", "B", "stiffness", "offset", "residual_rms", "tau_rms", "r2", "q_dev_max", "tau_peak")}
    for j in joints:
        kp, kd = kp_hold.copy(), kd_hold.copy()
        sample = plant.reset(q0, np.zeros(n))
        integ = np.zeros(n)
        for _ in range(n_settle):  # PID hold; the integral learns gravity
            e = q0 - sample.q
            integ += ki_hold * e * dt
            sample = plant.step(np.clip(kp * e - kd * sample.qd + integ, -tau_max, tau_max))
        kp[j] = J_gain[j] * w_t ** 2
        kd[j] = 2 * cfg.zeta_test * J_gain[j] * w_t
        amp = kp[j] * cfg.q_amp
        q_log = np.empty(n_exc + 1)
        qd_log = np.empty(n_exc + 1)
        tau_log = np.empty(n_exc)
        q_log[0], qd_log[0] = sample.q[j], sample.qd[j]
        dev = 0.0
        for k in range(n_exc):
            tau = kp * (q0 - sample.q) - kd * sample.qd + integ
            tau[j] += amp * shape[k]
            sample = plant.step(tau)
            tau_log[k] = sample.tau_applied[j]
            q_log[k + 1], qd_log[k + 1] = sample.q[j], sample.qd[j]
            dev = max(dev, float(np.max(np.abs(sample.q - q0))))
        if not (np.all(np.isfinite(q_log)) and np.all(np.isfinite(qd_log))):
            raise PlantError(f"identify: joint {plant.joint_names[j]} diverged during excitation")
        theta, rr, tr, r2 = _fit_joint(q_log, qd_log, tau_log, q0[j], dt, int(cfg.window))
        res["J"][j], res["B"][j], res["stiffness"][j], res["offset"][j] = theta
        res["residual_rms"][j], res["tau_rms"][j], res["r2"][j] = rr, tr, r2
        res["q_dev_max"][j] = dev
        res["tau_peak"][j] = float(np.max(np.abs(tau_log)))
        joint_done()
    return res


# --------------------------------------------------------------------------- #
# TOML output (scenarios read [controller] J, B)
# --------------------------------------------------------------------------- #
METHOD = ("multi-sine torque on one joint at a time, the others held by a stiff PD "
          "(gains from one-step probes); integral-form least squares of "
          "[dqd, dq, int(q - q0), dt] -> tau dt")


#: Closed-loop settings found stable on every joint of both robots on PyBullet
#: (benchmarks/closed_loop_probe.py, 1 s hold + 5 s cubic move q_initial -> q_goal).
RECOMMENDED_KAPPA = 0.7
RECOMMENDED = {"eps_o": 0.05, "eps_c": 0.05, "lambda_d_ini": 150.0}


def recommended_table(J_free_min: np.ndarray, q_goal: np.ndarray, n_poses: int) -> dict:
    """The ``[recommended]`` table: ``J = RECOMMENDED_KAPPA * J_free_min``, ``B = 0`` and the closed-loop settings."""
    return {
        "note": ("controller settings for the move q0 -> q_goal_rad that keep every joint stable on "
                 "this plant (benchmarks/closed_loop_probe.py); J = kappa * J_free_min, where J_free_min "
                 "is the smallest probed 1/(M^-1)_jj over the move. The fitted [controller] J (about "
                 "M_jj) makes the decoupled loop diverge on these arms."),
        "J": (RECOMMENDED_KAPPA * J_free_min).tolist(),
        "B": [0.0] * len(J_free_min),
        **RECOMMENDED,
        "kappa": RECOMMENDED_KAPPA,
        "J_free_min": J_free_min.tolist(),
        "q_goal_rad": np.asarray(q_goal, dtype=float).tolist(),
        "n_poses": int(n_poses),
    }


def to_toml(result: IdentifyResult, robot: str, plant: str, pose_name: str = "q_initial",
            plant_options: dict | None = None, model_check: dict | None = None,
            recommended: dict | None = None) -> str:
    """The identification file: ``[controller] J, B`` plus ``[identification]`` metadata.

    ``recommended`` (optional, see :func:`recommended_table`) goes to
    ``[recommended]``. ``model_check`` (optional) goes to ``[identification.model_check]``: values
    read from the plant's model for comparison only (e.g. the mass-matrix
    diagonal), never used by the fit.

    ``[controller] B`` is the fit clamped at 0 (a negative damping is a fit
    artefact of a plant without damping); the raw fit is ``B_fit``.
    """
    B = np.maximum(result.B, 0.0)
    lines = [
        f"# Decoupled joint model (eq. 4) of {robot} on the {plant} plant, identified by",
        "# `smcspo identify` through the plant interface only (reset/step).",
        "# J in kg m^2, B in N m s/rad, per joint in plant order. Generated file.",
        "",
        "[controller]",
        f"J = {toml_literal(result.J)}",
        f"B = {toml_literal(B)}",
        "",
        "[identification]",
        f"robot = {toml_literal(robot)}",
        f"plant = {toml_literal(plant)}",
        f"joint_names = {toml_literal(list(result.joint_names))}",
        f"pose = {toml_literal(pose_name)}",
        f"q0_rad = {toml_literal(result.q0)}",
        f"dt = {toml_literal(result.dt)}",
        f"method = {toml_literal(METHOD)}",
        f"B_fit = {toml_literal(result.B)}",
        f"stiffness_Nm_per_rad = {toml_literal(result.stiffness)}",
        f"offset_Nm = {toml_literal(result.offset)}",
        f"J_probe = {toml_literal(result.J_probe)}",
        f"residual_rms_Nm = {toml_literal(result.residual_rms)}",
        f"tau_rms_Nm = {toml_literal(result.tau_rms)}",
        f"r2 = {toml_literal(result.r2)}",
        f"q_dev_max_rad = {toml_literal(result.q_dev_max)}",
        f"tau_peak_Nm = {toml_literal(result.tau_peak)}",
        "",
        "[identification.config]",
    ]
    for k, v in asdict(result.config).items():
        lines.append(f"{k} = {toml_literal(v)}")
    for title, table in (("identification.plant_options", plant_options),
                         ("identification.model_check", model_check), ("recommended", recommended)):
        if table:
            lines += ["", f"[{title}]"]
            for k, v in table.items():
                lines.append(f"{k} = {toml_literal(v)}")
    return "\n".join(lines) + "\n"


def load_identified(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Read an identification file; return ``(J, B, identification_metadata)``."""
    import tomllib

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ParameterError(f"identification file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from None
    try:
        J = np.array(data["controller"]["J"], dtype=float)
        B = np.array(data["controller"]["B"], dtype=float)
    except KeyError as exc:
        raise ParameterError(f"{path}: missing [controller] {exc.args[0]}") from None
    return J, B, data.get("identification", {})


def identified_path(robot: str, plant: str = "pybullet") -> Path:
    """Where the identification of ``robot`` on ``plant`` (``"pybullet"``, ``"pybullet-geared"``) lives.

    A registry robot's is committed (``plant/robots/identified/<robot>-<plant>.toml``);
    a URDF arm's is cached beside its normalised URDF,
    ``<build>/robots/<key>/identified-<plant>.toml`` (the key carries the
    file's content hash, so an edited URDF is identified again).
    """
    from smcspo.plant.robots import get_robot, is_urdf_spec, robot_cache_dir

    if is_urdf_spec(robot):
        return robot_cache_dir(get_robot(robot)) / f"identified-{plant}.toml"
    return Path(__file__).resolve().parent / "robots" / "identified" / f"{robot}-{plant}.toml"


def ensure_identified(robot: str, geared: bool = False,
                      log: Callable[[str], None] | None = None) -> Path:
    """The identification file of ``robot`` on PyBullet (its geared model with ``geared``),
    identified now if it is a URDF arm's and not cached yet.

    A URDF arm is identified on first use, exactly as ``smcspo identify
    --robot PATH.urdf [--geared] --out default`` would (at ``q_initial``,
    default :class:`IdentifyConfig`, through the plant interface only), and
    written to :func:`identified_path`; a file lock makes a second process
    wait for the first one's result instead of identifying again. A cached
    file made for another file content or another geared model (the rule
    changed) is identified again. ``log``
    receives one line before a (slow, ~10 s) identification starts.
    """
    import dataclasses
    import os

    from smcspo.common.buildcache import file_lock
    from smcspo.plant.robots import get_robot

    kind = "pybullet-geared" if geared else "pybullet"
    path = identified_path(robot, kind)
    info = get_robot(robot)
    if not info.from_urdf:
        return path
    options = {"armature": info.armature.tolist(), "viscous": info.viscous.tolist()} if geared else {}

    def current() -> bool:  # cached, and for this file and this geared model
        import tomllib
        try:
            opts = tomllib.loads(path.read_text())["identification"]["plant_options"]
        except (OSError, KeyError, tomllib.TOMLDecodeError):
            return False
        return opts.get("urdf_sha256") == info.urdf_sha256 and all(
            np.allclose(opts.get(k, 0.0), v, rtol=1e-12, atol=0) for k, v in options.items())

    if current():
        return path
    with file_lock(path.with_suffix(".lock")):
        if current():
            return path
        from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant

        options = PyBulletOptions(**options)
        if log is not None:
            log(f"identifying J, B of {info.urdf_path.name} ({kind}, first use; cached in {path})")
        plant = PyBulletPlant(info, options=options)
        try:
            q0 = np.asarray(info.q_initial, dtype=float)
            result = identify(plant, q0)
            M_jj = np.diag(plant.mass_matrix(q0))
        finally:
            plant.close()
        opts = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                for k, v in dataclasses.asdict(options).items()}
        opts["urdf"] = str(info.urdf_path)
        opts["urdf_sha256"] = info.urdf_sha256
        check = {"note": "plant model's mass-matrix diagonal at q0, for comparison only",
                 "M_jj": M_jj.tolist(), "J_over_M_jj_minus_1": (result.J / M_jj - 1.0).tolist()}
        text = to_toml(result, robot=info.name, plant="pybullet", plant_options=opts, model_check=check)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, path)
    return path
