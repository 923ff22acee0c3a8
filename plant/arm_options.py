"""The arm options our own plants share, checked the same way on each (PyBullet, MuJoCo).

The sample time and gravity; per-joint values (armature, viscous and Coulomb friction: one
number for every joint or one per joint, finite, >= 0) and the payload (a point mass on the
last link from ``payload_t_attach`` on). The scenario checks these before anything starts
(``orchestrator.runtime.scenario``); a plant built directly from Python gets the same rules
here, as :class:`common.errors.PlantError`, and so is the stability of their explicit friction step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from smcspo.common.errors import PlantError


def sample_time(dt) -> float:
    """``dt`` (s) as a positive finite float, or :class:`PlantError` naming it."""
    try:
        value = float(dt)
    except (TypeError, ValueError):
        raise PlantError(f"dt must be a number of seconds, got {dt!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise PlantError(f"dt must be a positive number of seconds, got {dt!r}")
    return value


def gravity_vector(gravity) -> np.ndarray:
    """Gravity as a 3-vector (m/s^2): a magnitude means ``(0, 0, -g)``."""
    g = np.asarray(gravity, dtype=float)
    if g.shape == ():
        g = np.array([0.0, 0.0, -float(g)])
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise PlantError(f"gravity must be a magnitude (m/s^2) or a 3-vector, got {gravity!r}")
    return g


def per_joint_option(spec, name: str, unit: str, joint_names: Sequence[str]) -> np.ndarray:
    """``spec`` (a number or one per joint, each finite and >= 0, in ``unit``) as an array ``(n,)``."""
    n = len(joint_names)
    a = np.asarray(spec, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,) or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise PlantError(f"options.{name} must be >= 0 {unit}, a number or {n} numbers "
                         f"(joints {list(joint_names)}), got {spec!r}")
    return a


def resolve_payload(options) -> tuple[float, np.ndarray, float] | None:
    """``(mass kg, offset m (3,), t_attach s)`` of ``options.payload_*``, or None when there is no payload."""
    m, t_at = options.payload_mass, options.payload_t_attach
    if isinstance(m, bool) or not isinstance(m, (int, float)) or not (math.isfinite(m) and m >= 0):
        raise PlantError(f"options.payload_mass must be >= 0 kg, got {m!r}")
    off = np.asarray(options.payload_offset, dtype=float)
    if off.shape != (3,) or not np.all(np.isfinite(off)):
        raise PlantError(f"options.payload_offset must be 3 finite numbers (m, flange frame), got "
                         f"{options.payload_offset!r}")
    if isinstance(t_at, bool) or not isinstance(t_at, (int, float)) or not (math.isfinite(t_at) and t_at >= 0):
        raise PlantError(f"options.payload_t_attach must be >= 0 s, got {t_at!r}")
    if m == 0:
        return None
    return float(m), off, float(t_at)



def check_friction_step(mass_matrix: np.ndarray, step_slope: np.ndarray, joint_names: Sequence[str], *,
                        what: str, step: str, formula: str, remedy: str) -> None:
    """Refuse friction that an explicit friction step makes unstable: :class:`PlantError` naming the joints.

    ``mass_matrix`` is ``M + A`` (kg m^2, (n, n), armature included) at the pose checked;
    ``step_slope`` is, per joint, the step length times the friction torque's slope in qd
    (``h * d tau_f / d qd``, kg m^2). The step is stable while
    ``step_slope * ((M + A)^-1)_jj <= 2``. The message says ``what`` is unstable at
    ``step`` (s), the ``formula`` of ``step_slope`` and the ``remedy``.
    """
    factor = step_slope * np.diag(np.linalg.inv(mass_matrix))
    if np.any(factor > 2.0):
        bad = {joint_names[i]: round(float(factor[i]), 3) for i in np.flatnonzero(factor > 2.0)}
        raise PlantError(f"{what} unstable under the explicit friction step at {step} s: "
                         f"{formula} * ((M + A)^-1)_jj = {bad} (> 2); {remedy}")


def joint_friction_torque(qd, viscous, coulomb, coulomb_velocity_scale: float) -> np.ndarray:
    """``viscous qd + coulomb tanh(qd / coulomb_velocity_scale)``, N m, (n,): what the joints lose."""
    qd = np.asarray(qd, dtype=float)
    return viscous * qd + coulomb * np.tanh(qd / coulomb_velocity_scale)


def checked_reset_state(plant, q0, qd0, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ``(q0, qd0)`` of a reset (rad, rad/s; ``qd0`` None: zeros), checked.

    The shapes and finiteness by ``plant.check_vector``; :class:`PlantError` when ``q0``
    is outside the position limits ``lower .. upper`` (rad), naming the joints.
    """
    q0 = plant.check_vector("q0", q0, "rad")
    qd0 = np.zeros(plant.n_joints) if qd0 is None else plant.check_vector("qd0", qd0, "rad/s")
    out = (q0 < lower) | (q0 > upper)
    if np.any(out):
        names = [plant.joint_names[i] for i in np.flatnonzero(out)]
        raise PlantError(f"q0 is outside the position limits of joints {names}: "
                         f"q0 = {q0.tolist()} rad, limits {lower.tolist()} .. {upper.tolist()}")
    return q0, qd0
