"""The MuJoCo plant: a fixed-base arm from a URDF, compiled by MuJoCo, torque-driven.

This module is the project's one chokepoint for MuJoCo (the ``mujoco`` package):
it alone imports it, and every call that can fail goes through
:meth:`MuJoCoPlant._call`, which turns MuJoCo's exceptions into
:class:`common.errors.PlantError`.

What the plant is, and why:

- **The same URDF, MuJoCo's compiler.** The file the PyBullet plant loads
  (:meth:`plant.robots.RobotInfo.pybullet_urdf`: a registry robot's own URDF, a
  URDF arm's normalised copy with locked joints fixed and inconsistent inertia
  tensors repaired) is read with ``mujoco.MjSpec.from_string``, MuJoCo's own
  URDF parser. Its ``<visual>`` and ``<collision>`` elements are dropped
  before (no contacts are simulated, and meshes in formats MuJoCo does not
  read would refuse the file); static links are kept as bodies of their own
  (``fusestatic = false``) so the payload link below stays separate.
- **Torque control, nothing hidden.** The torque, clipped to the URDF's
  effort limits, is written to ``qfrc_applied`` (no actuators). MuJoCo's URDF
  import turns ``<dynamics damping friction>`` into joint damping and dry
  friction loss (xArm6 has both); the plant sets both to zero, and the
  polynomial damping too, then puts in only what the scenario states:
  ``armature`` as MuJoCo's ``dof_armature`` (added to the mass-matrix
  diagonal), ``viscous`` as ``dof_damping`` (a passive force inside each
  integrator stage; treated implicitly by ``implicit``/``implicitfast``).
  All constraints are disabled (``mjDSBL_CONSTRAINT``: no contacts, no joint
  limit constraints), as on our arm FMU: without ``enforce_limits`` the
  joints move freely; with it the limit model of the other two plants acts
  after every step (``q`` clipped to the position limits with outward ``qd``
  set to 0, ``qd`` clipped to the speed limits).
- **Coulomb friction**, the shared smooth model ``coulomb tanh(qd /
  coulomb_velocity_scale)``: MuJoCo has no such force, so the plant subtracts
  it from ``qfrc_applied`` at the start of each sub-step, from that
  sub-step's velocity (explicit in the friction, like the PyBullet plant's
  step). Refused where that explicit step is unstable:
  ``h (coulomb / coulomb_velocity_scale) ((M + A)^-1)_jj > 2`` at
  ``q_initial`` with ``h = dt / n_substeps``.
- **Payload.** A body ``smcspo_payload`` (a point mass: no rotational inertia)
  fixed to the last link at ``payload_offset`` is part of the model from the
  start with mass 0; its mass is set to ``payload_mass`` for the first step
  with ``t_k >= payload_t_attach`` (MuJoCo recomputes the composite inertia,
  gravity and Coriolis terms from ``body_mass`` at every step).
- **Integrator and sub-steps.** ``integrator`` is one of MuJoCo's: ``"RK4"``,
  ``"implicitfast"``, ``"implicit"``, ``"Euler"`` (semi-implicit Euler);
  ``n_substeps`` MuJoCo steps of ``dt / n_substeps`` make one ``dt``. The
  default (:data:`DEFAULT_INTEGRATOR`, :data:`DEFAULT_SUBSTEPS`) is chosen
  from the accuracy/speed table in ``plant/robots/README.md``.
- **Determinism.** No contacts, no randomness, one thread: the same torque
  sequence from the same reset gives bit-identical samples on the same
  machine, run after run and across instances.

Model access (:meth:`MuJoCoPlant.mass_matrix`, :meth:`bias_torque`,
:meth:`forward_dynamics`) reads MuJoCo's internals for tests and
identification checks. **The controller must never use it.**
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from smcspo.common.errors import PlantError
from smcspo.plant.arm_options import (check_friction_step, checked_reset_state, gravity_vector, joint_friction_torque,
                                      per_joint_option, resolve_payload, sample_time)
from smcspo.plant.base import Plant, PlantSample
from smcspo.plant.robots import RobotInfo, get_robot

#: MuJoCo's integrators by their MJCF names (``<option integrator=...>``).
INTEGRATORS = ("RK4", "implicitfast", "implicit", "Euler")
#: Defaults of ``[plant.mujoco]``, from the measured table in plant/robots/README.md.
DEFAULT_INTEGRATOR = "RK4"
DEFAULT_SUBSTEPS = 1
#: The payload body's name in the compiled model.
PAYLOAD_BODY = "smcspo_payload"


@dataclass(frozen=True)
class MuJoCoOptions:
    """Physics options of a :class:`MuJoCoPlant` (the scenario's ``[plant]`` keys, same meaning
    as on the PyBullet plant and our arm FMU, and ``[plant.mujoco]``).

    Attributes
    ----------
    integrator : str
        One of :data:`INTEGRATORS` (default :data:`DEFAULT_INTEGRATOR`).
    n_substeps : int
        MuJoCo steps per ``dt``, >= 1 (default :data:`DEFAULT_SUBSTEPS`).
    armature : float or sequence of n floats
        Reflected rotor inertia, kg m^2 per joint (0: the bare URDF).
    viscous : float or sequence of n floats
        Viscous joint friction, N m s/rad.
    coulomb : float or sequence of n floats
        Coulomb friction, N m: ``coulomb tanh(qd / coulomb_velocity_scale)``.
    coulomb_velocity_scale : float
        rad/s (default 0.05, as on the other plants).
    payload_mass : float
        A point mass the last link picks up, kg (0: none).
    payload_offset : sequence of 3 floats
        Its position in the last link's frame (the flange), m.
    payload_t_attach : float
        s: the first step with ``t_k >= payload_t_attach`` carries it.
    enforce_limits : bool
        The URDF position and speed limits act after every step (off by default).
    """

    integrator: str = DEFAULT_INTEGRATOR
    n_substeps: int = DEFAULT_SUBSTEPS
    armature: float | Sequence[float] = 0.0
    viscous: float | Sequence[float] = 0.0
    coulomb: float | Sequence[float] = 0.0
    coulomb_velocity_scale: float = 0.05
    payload_mass: float = 0.0
    payload_offset: Sequence[float] = (0.0, 0.0, 0.0)
    payload_t_attach: float = 0.0
    enforce_limits: bool = False


#: MuJoCo's latest warning text (its own warning handler would print it and append it to
#: MUJOCO_LOG.TXT in the working directory; the plant reports it in its error instead).
_last_warning: list[str] = []


def _keep_warning(text: str) -> None:
    _last_warning[:] = [str(text).strip()]


def import_mujoco():
    """The ``mujoco`` module, or a :class:`PlantError` saying how to install it.

    Installs a warning handler (when none is set) that keeps MuJoCo's warning for the
    plant's error message instead of printing it and writing ``MUJOCO_LOG.TXT``.
    """
    try:
        import mujoco
    except ImportError as exc:
        raise PlantError(f"plant kind 'mujoco' needs the mujoco package ({exc}); "
                         "install it with `pip install mujoco`") from None
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_keep_warning)
    return mujoco


def mujoco_version() -> str:
    """The installed MuJoCo's version string (for run metadata and the bench)."""
    return str(import_mujoco().__version__)


def urdf_for_mujoco(info: RobotInfo) -> str:
    """The URDF text MuJoCo compiles for ``info``: its PyBullet file without visual and
    collision geometry, with a ``<mujoco><compiler>`` element (``fusestatic = false``)."""
    src = info.pybullet_urdf()
    try:
        root = ET.parse(src).getroot()
    except (OSError, ET.ParseError) as exc:
        raise PlantError(f"cannot read {src} for MuJoCo: {exc}") from None
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
    for el in root.findall("mujoco"):
        root.remove(el)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", discardvisual="true", fusestatic="false", angle="radian")
    return ET.tostring(root, encoding="unicode")


class MuJoCoPlant(Plant):
    """A fixed-base arm simulated by MuJoCo, driven by joint torques.

    Parameters
    ----------
    robot : str or RobotInfo
        Registry name (``"kuka_iiwa"``, ``"indy7"``), a URDF spec (``PATH.urdf``,
        ``pybullet_data:REL``) or a :class:`plant.robots.RobotInfo`.
    dt : float
        Step, s (default 0.002).
    gravity : float or sequence of 3 floats
        m/s^2: a magnitude along ``-z`` of the world (default 9.81) or a vector.
    options : MuJoCoOptions, optional
        Integrator, sub-steps, friction, armature, payload, limits.
    """

    def __init__(self, robot: str | RobotInfo = "kuka_iiwa", dt: float = 0.002,
                 gravity: float | Sequence[float] = 9.81, options: MuJoCoOptions | None = None):
        self._mj = import_mujoco()
        self._model = self._data = None
        self._k: int | None = None
        self.robot = robot if isinstance(robot, RobotInfo) else get_robot(robot)
        self.options = opts = options if options is not None else MuJoCoOptions()
        self.dt = sample_time(dt)
        self.gravity = gravity_vector(gravity)
        self.joints = self.robot.joint_specs()
        self._tau_max = self.effort_limits
        self._neg_tau_max = -self._tau_max
        self._lower = np.array([j.lower for j in self.joints])
        self._upper = np.array([j.upper for j in self.joints])
        self._vmax = np.array([j.velocity_limit for j in self.joints])
        if opts.integrator not in INTEGRATORS:
            raise PlantError(f"options.integrator must be one of {', '.join(INTEGRATORS)}, got {opts.integrator!r}")
        ns = opts.n_substeps
        if isinstance(ns, bool) or not isinstance(ns, int) or ns < 1:
            raise PlantError(f"options.n_substeps must be an integer >= 1, got {ns!r}")
        self.n_substeps = ns
        self.armature = self._per_joint(opts.armature, "armature", "kg m^2")
        self.viscous = self._per_joint(opts.viscous, "viscous", "N m s/rad")
        self.coulomb = self._per_joint(opts.coulomb, "coulomb", "N m")
        vs = opts.coulomb_velocity_scale
        if isinstance(vs, bool) or not isinstance(vs, (int, float)) or not (math.isfinite(vs) and vs > 0):
            raise PlantError(f"options.coulomb_velocity_scale must be > 0 rad/s, got {vs!r}")
        self._vs = float(vs)
        self._coulomb_on = bool(np.any(self.coulomb > 0))
        self._payload = self._resolve_payload()
        if not isinstance(opts.enforce_limits, bool):
            raise PlantError(f"options.enforce_limits must be True or False, got {opts.enforce_limits!r}")
        self._limits_on = opts.enforce_limits
        self._build()
        self._check_coulomb_step()

    # ------------------------------------------------------------------ #
    # chokepoint
    # ------------------------------------------------------------------ #
    def _call(self, fn, *args):
        """Call ``mujoco.<fn>(*args)``; MuJoCo's exceptions become PlantError naming the call."""
        if self._model is None:
            raise PlantError(f"{self.robot.name} MuJoCo plant is closed")
        try:
            return getattr(self._mj, fn)(*args)
        except (ValueError, TypeError, RuntimeError, self._mj.FatalError) as exc:
            raise PlantError(f"{self.robot.name} MuJoCo plant: mujoco.{fn} failed: {exc}") from None

    def _build(self) -> None:
        mj = self._mj
        try:
            spec = mj.MjSpec.from_string(urdf_for_mujoco(self.robot))
        except (ValueError, RuntimeError, mj.FatalError) as exc:
            raise PlantError(f"MuJoCo cannot read the URDF of {self.robot.name} ({self.robot.urdf_path}): "
                             f"{exc}") from None
        spec.option.timestep = self.dt / self.n_substeps
        spec.option.gravity = self.gravity.tolist()
        spec.option.integrator = getattr(mj.mjtIntegrator, "mjINT_" + self.options.integrator.upper())
        spec.option.disableflags |= int(mj.mjtDisableBit.mjDSBL_CONSTRAINT)
        names = [j.name for j in spec.joints]
        if names != list(self.joint_names):
            raise PlantError(f"MuJoCo compiled {self.robot.urdf_path} with joints {names}, "
                             f"expected {list(self.joint_names)}")
        for j, a, b in zip(spec.joints, self.armature.tolist(), self.viscous.tolist()):
            j.armature = a
            j.damping = [b, 0.0, 0.0]     # linear damping only (MuJoCo's polynomial terms 0)
            j.frictionloss = 0.0
        if self._payload is not None:
            flange = spec.joints[-1].parent
            # the point mass sits at the body's origin (ipos 0; MuJoCo would otherwise infer one)
            flange.add_body(name=PAYLOAD_BODY, pos=self._payload[1].tolist(), ipos=[0.0, 0.0, 0.0],
                            mass=0.0, inertia=[0.0, 0.0, 0.0], explicitinertial=True)
        try:
            self._model = spec.compile()
        except (ValueError, RuntimeError, mj.FatalError) as exc:
            raise PlantError(f"MuJoCo cannot compile {self.robot.name} ({self.robot.urdf_path}): {exc}") from None
        m = self._model
        if m.nq != self.n_joints or m.nv != self.n_joints:
            raise PlantError(f"MuJoCo compiled {self.robot.name} with nq = {m.nq}, nv = {m.nv}; "
                             f"expected {self.n_joints} hinge joints")
        self._data = self._call("MjData", m)
        self._probe = self._call("MjData", m)   # model access, never the simulated state
        self._payload_id = m.body(PAYLOAD_BODY).id if self._payload is not None else None

    def _per_joint(self, spec, name: str, unit: str) -> np.ndarray:
        return per_joint_option(spec, name, unit, self.joint_names)

    def _resolve_payload(self):
        return resolve_payload(self.options)

    def _set_payload(self, on: bool) -> None:
        if self._payload is not None:
            self._model.body_mass[self._payload_id] = self._payload[0] if on else 0.0

    def _check_coulomb_step(self) -> None:
        if not self._coulomb_on:
            return
        M = self.mass_matrix(np.asarray(self.robot.q_initial, dtype=float)) + np.diag(self.armature)
        h = self.dt / self.n_substeps
        check_friction_step(M, h * (self.coulomb / self._vs), self.joint_names, what="options.coulomb is",
                            step=f"dt / n_substeps = {h}", formula="h * coulomb / coulomb_velocity_scale",
                            remedy="lower the friction, raise coulomb_velocity_scale, the armature or "
                                   "[plant.mujoco] n_substeps")

    def friction_torque(self, qd) -> np.ndarray:
        """``viscous qd + coulomb tanh(qd / coulomb_velocity_scale)``, N m, (n,): what the joints lose."""
        return joint_friction_torque(qd, self.viscous, self.coulomb, self._vs)

    # ------------------------------------------------------------------ #
    # the Plant interface
    # ------------------------------------------------------------------ #
    def reset(self, q0, qd0=None) -> PlantSample:
        """Put the arm at ``q0`` (rad) with ``qd0`` (rad/s, default 0), ``t = 0``.

        Raises :class:`PlantError` for a wrong shape, a non-finite value or a
        position outside the joint limits.
        """
        if self._model is None:
            raise PlantError(f"{self.robot.name} MuJoCo plant is closed")
        q0, qd0 = checked_reset_state(self, q0, qd0, self._lower, self._upper)
        d = self._data
        self._call("mj_resetData", self._model, d)
        d.qpos[:] = q0
        d.qvel[:] = qd0
        if self._payload is not None:
            self._set_payload(self._payload[2] <= 0.0)
        self._payload_on = self._payload is not None and self._payload[2] <= 0.0
        self._call("mj_forward", self._model, d)
        self._k = 0
        return PlantSample(t=0.0, q=d.qpos.copy(), qd=d.qvel.copy(), tau_applied=np.zeros(self.n_joints))

    def step(self, tau) -> PlantSample:
        """Apply ``tau`` (N m, clipped to the effort limits) over one ``dt``; return the sample at ``t + dt``."""
        if self._k is None:
            raise PlantError(f"{self.robot.name} plant: call reset(q0, qd0) before step()")
        if self._model is None:
            raise PlantError(f"{self.robot.name} MuJoCo plant is closed")
        # the checks of Plant.check_torque on Python floats (numpy ufuncs on 7-element arrays cost
        # as much as MuJoCo's step itself); the standard message when they fail
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.n_joints,) or not all(map(math.isfinite, tau.tolist())):
            self.check_torque(tau)
        if self._payload is not None and not self._payload_on \
                and self._k * self.dt >= self._payload[2] - 1e-9 * self.dt:
            self._set_payload(True)  # the first step with t_k >= payload_t_attach
            self._payload_on = True
        applied = np.minimum(np.maximum(tau, self._neg_tau_max), self._tau_max)
        m, d, mj = self._model, self._data, self._mj
        t_before = d.time
        try:
            if self._coulomb_on:
                for _ in range(self.n_substeps):
                    d.qfrc_applied[:] = applied - self.coulomb * np.tanh(d.qvel / self._vs)
                    mj.mj_step(m, d)
            else:
                d.qfrc_applied[:] = applied
                mj.mj_step(m, d, self.n_substeps)
        except (ValueError, RuntimeError, mj.FatalError) as exc:
            raise PlantError(f"{self.robot.name} MuJoCo plant, step {self._k}: mujoco.mj_step failed: {exc}") from None
        if not d.time > t_before:
            # MuJoCo found a non-finite or huge position, velocity or acceleration, warned and
            # reset the data (time 0): no further step from it
            t = self._k * self.dt
            self._k = None
            said = f" (MuJoCo: {_last_warning[0]})" if _last_warning else ""
            raise PlantError(f"{self.robot.name} MuJoCo plant, t = {t:g} s: the state or the acceleration is "
                             f"not finite: the simulation diverged{said}; lower the torque or dt")
        q, qd = d.qpos.copy(), d.qvel.copy()
        self._k += 1
        if self._limits_on:
            q, qd = self._enforce_limits(q, qd)
        return PlantSample(t=self._k * self.dt, q=q, qd=qd, tau_applied=applied)

    def _enforce_limits(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The joint-limit model of ``enforce_limits`` (the other plants' own), written back into MuJoCo."""
        q2 = np.minimum(np.maximum(q, self._lower), self._upper)
        qd2 = np.minimum(np.maximum(qd, -self._vmax), self._vmax)
        qd2 = np.where((q > self._upper) & (qd2 > 0) | (q < self._lower) & (qd2 < 0), 0.0, qd2)
        if np.any(q2 != q) or np.any(qd2 != qd):
            self._data.qpos[:] = q2
            self._data.qvel[:] = qd2
        return q2, qd2

    @property
    def t(self) -> float:
        """Time of the latest sample, s (0 right after reset)."""
        return 0.0 if self._k is None else self._k * self.dt

    def close(self) -> None:
        """Release the model and data (idempotent)."""
        self._model = self._data = self._probe = None
        self._k = None

    # ------------------------------------------------------------------ #
    # model access: tests and identification checks only, never the controller
    # ------------------------------------------------------------------ #
    def _probe_at(self, q, qd, tau=None):
        p = self._probe
        p.qpos[:] = self.check_vector("q", q, "rad")
        p.qvel[:] = np.zeros(self.n_joints) if qd is None else self.check_vector("qd", qd, "rad/s")
        p.qfrc_applied[:] = 0.0 if tau is None else self.check_vector("tau", tau, "N m")
        self._call("mj_forward", self._model, p)
        return p

    def mass_matrix(self, q) -> np.ndarray:
        """MODEL ACCESS (not for the controller): the rigid-body mass matrix ``M(q)``, kg m^2, (n, n),
        without the armature (as the PyBullet plant's); MuJoCo integrates ``M(q) + diag(armature)``."""
        p = self._probe_at(q, None)
        M = np.zeros((self.n_joints, self.n_joints))
        self._call("mj_fullM", self._model, p, M)
        M[np.diag_indices_from(M)] -= self.armature
        return M

    def bias_torque(self, q, qd) -> np.ndarray:
        """MODEL ACCESS (not for the controller): ``C(q, qd) qd + g(q)``, N m, (n,) (MuJoCo's ``qfrc_bias``)."""
        return self._probe_at(q, qd).qfrc_bias.copy()

    def gravity_torque(self, q) -> np.ndarray:
        """MODEL ACCESS (not for the controller): ``g(q)``, N m, (n,)."""
        return self.bias_torque(q, np.zeros(self.n_joints))

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        """MODEL ACCESS (not for the controller): what the plant integrates, rad/s^2, (n,):
        ``qdd = (M + A)^-1 (tau - C qd - g - viscous qd - coulomb tanh(qd / v_s))`` (MuJoCo's ``qacc``)."""
        qd = self.check_vector("qd", qd, "rad/s")
        tau = self.check_vector("tau", tau, "N m")
        return self._probe_at(q, qd, tau - self.coulomb * np.tanh(qd / self._vs)).qacc.copy()
