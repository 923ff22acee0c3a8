"""The PyBullet plant: a fixed-base arm from a URDF, torque-driven, DIRECT mode.

This module is the project's one chokepoint for PyBullet: every ``pybullet``
call goes through :meth:`PyBulletPlant._call`, which checks that the plant's
own physics client is still connected and turns PyBullet's exceptions into
:class:`common.errors.PlantError`.

What the plant does, and why (the "torque control done right" list):

- **Own client.** Each instance connects its own DIRECT-mode physics server
  and passes ``physicsClientId`` to every call, so several plants in one
  process do not interfere.
- **Inertias from the file.** The URDF is loaded with
  ``URDF_USE_INERTIA_FROM_FILE``; without it PyBullet recomputes inertias
  from the collision shapes. Fixed base (``useFixedBase=True``). A URDF arm
  (``get_robot("arm.urdf")``) is loaded from its normalised copy
  (:meth:`plant.robots.RobotInfo.pybullet_urdf`): locked gripper joints made
  fixed, and links without ``<inertial>`` given an explicit zero one, which
  is the URDF spec's default (PyBullet alone would give them 1 kg).
- **Velocity motors off.** PyBullet creates a velocity motor on every joint
  that holds it still; the plant disables them once after loading and again
  at every reset with ``VELOCITY_CONTROL`` and force 0.
- **Torque every step.** ``TORQUE_CONTROL`` forces act for one
  ``stepSimulation`` only, so :meth:`step` sends the torque every step
  (zero-order hold over ``dt``).
- **Link damping set explicitly.** PyBullet damps every link by default with
  ``linearDamping = angularDamping = 0.04`` (a velocity-proportional plus
  velocity-squared force on each link, not part of any rigid-body model).
  :attr:`PyBulletOptions.link_damping` defaults to **0**: the arm is then pure
  rigid-body dynamics, which the FMU plant and an independent rigid-body
  library can reproduce, and every damping the controller sees is one we
  chose. ``link_damping=0.04`` restores PyBullet's default.
- **Joint damping handled explicitly.** PyBullet reads ``<dynamics
  damping>`` from the URDF and *does apply it*, as an explicit torque
  ``-d * qd(t_k)`` added at the start of each step (checked: the first-step
  acceleration equals ``-d M^-1 qd``). The KUKA URDF gives ``d = 0.5`` N m s/rad
  on every joint; on its wrist joint 7 the free-joint inverse inertia
  ``(M^-1)_77`` is about 1/(9.6e-4 kg m^2), so ``dt d (M^-1)_77`` is 1.05 at
  ``q_initial``: the explicit update multiplies ``qd`` by about -0.05 per step
  (a sign flip, not the decay ``exp(-1.05)`` of a continuous model), and the
  identified ``J_7`` comes out near 0 (``J - d dt``). The plant refuses
  damping with a factor above 2 (unstable) and reports the factors in
  :attr:`PyBulletPlant.damping_step_factor`. :attr:`PyBulletOptions.joint_damping`
  therefore defaults to ``"none"`` (0 on every joint, set with
  ``changeDynamics(jointDamping=0)``); ``"urdf"`` applies the URDF's values,
  a number or an array applies those (N m s/rad, a stated assumption). The
  Indy-7 URDF has no damping, so both settings agree there.
- **Solver.** Joints move freely except at their URDF position limits, which
  PyBullet enforces as unilateral constraints solved with
  ``numSolverIterations`` (50, PyBullet's default, set explicitly);
  ``numSubSteps = 0`` (one integration step per ``dt``). The integrator is
  PyBullet's semi-implicit Euler on the Featherstone forward dynamics:
  ``qd(t+dt) = qd + dt qdd(q, qd, tau)``, then ``q(t+dt) = q + dt qd(t+dt)``.
  Velocity limits are declared in :attr:`joints`, not enforced, unless
  :attr:`PyBulletOptions.enforce_limits` (then both limits follow our arm FMU's model).
- **Determinism.** No randomness, no contacts, no wall clock: the same torque
  sequence from the same reset gives bit-identical samples, run after run,
  on the same instance and across instances (tested).

Model access (:meth:`mass_matrix`, :meth:`gravity_torque`,
:meth:`inverse_dynamics`) reads the plant's internals for tests and
identification checks. **The controller must never use it**: the controller
knows only ``J``, ``B`` and the measured samples.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from smcspo.common.errors import PlantError
from smcspo.plant.arm_options import (check_friction_step, checked_reset_state, gravity_vector, joint_friction_torque,
                                      per_joint_option, resolve_payload, sample_time)
from smcspo.plant.base import Plant, PlantSample
from smcspo.plant.pybullet_model import PyBulletModelAccess
from smcspo.plant.robots import RobotInfo, get_robot

from smcspo.plant.pybullet_options import (  # noqa: F401 (re-exported)
    PYBULLET_DEFAULT_LINK_DAMPING, JointDamping, PyBulletOptions)


def _import_pybullet():
    """``import pybullet`` without its "pybullet build time: ..." line.

    The extension prints it with C stdio when first imported (on stderr); stdout's and
    stderr's file descriptors point at /dev/null for the import and C's buffers are
    flushed before they are restored, so the line never reaches a terminal or a pipe.
    A failing import still raises (a Python exception, not a C message).
    """
    import sys

    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    import ctypes
    import os

    saved: list[tuple[int, int]] = []
    try:
        for stream, fd in ((sys.stdout, 1), (sys.stderr, 2)):
            try:
                if stream is not None:
                    stream.flush()
                saved.append((fd, os.dup(fd)))
            except (OSError, ValueError, AttributeError):  # no such descriptor: leave it
                pass
        if saved:
            devnull = os.open(os.devnull, os.O_WRONLY)
            for fd, _ in saved:
                os.dup2(devnull, fd)
            os.close(devnull)
        try:
            import pybullet
        except ImportError as exc:  # pragma: no cover - pybullet is a dependency
            raise PlantError("pybullet is not importable; install it with `pip install pybullet`") from exc
        finally:
            if saved:
                try:
                    ctypes.CDLL(None).fflush(None)
                except (OSError, AttributeError):  # pragma: no cover - no libc symbol table
                    pass
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)
    return pybullet


class PyBulletPlant(PyBulletModelAccess, Plant):
    """A fixed-base arm simulated by PyBullet, driven by joint torques.

    Parameters
    ----------
    robot : str or RobotInfo
        Registry name (``"kuka_iiwa"``, ``"indy7"``; see :mod:`plant.robots`)
        or a :class:`plant.robots.RobotInfo`.
    dt : float
        Step, s (default 0.002).
    gravity : float or sequence of 3 floats
        Gravity, m/s^2: a magnitude along ``-z`` of the world (default 9.81)
        or a world vector.
    options : PyBulletOptions, optional
        Damping and solver settings (defaults documented there).

    Notes
    -----
    After construction the arm is at ``q_home`` at rest; call :meth:`reset`
    before the first :meth:`step`.
    """

    def __init__(self, robot: str | RobotInfo = "kuka_iiwa", dt: float = 0.002,
                 gravity: float | Sequence[float] = 9.81,
                 options: PyBulletOptions | None = None):
        self._pb = _import_pybullet()
        self._client: int | None = None
        self.robot = robot if isinstance(robot, RobotInfo) else get_robot(robot)
        self.options = options if options is not None else PyBulletOptions()
        self.dt = sample_time(dt)
        self.gravity = gravity_vector(gravity)
        self.joints = self.robot.joint_specs()
        self._tau_max = self.effort_limits
        self._tau_max_list = self._tau_max.tolist()
        self._lower = np.array([j.lower for j in self.joints])
        self._upper = np.array([j.upper for j in self.joints])
        self.joint_damping = self._resolve_joint_damping(self.options.joint_damping)
        self.armature = self._resolve_armature(self.options.armature)
        self._armature_on = bool(np.any(self.armature > 0))
        self.viscous = self._resolve_armature(self.options.viscous, "viscous", "N m s/rad")
        self.coulomb = self._resolve_armature(self.options.coulomb, "coulomb", "N m")
        vs = self.options.coulomb_velocity_scale
        if isinstance(vs, bool) or not isinstance(vs, (int, float)) or not (math.isfinite(vs) and vs > 0):
            raise PlantError(f"options.coulomb_velocity_scale must be > 0 rad/s, got {vs!r}")
        self._friction0 = (self.viscous, self.coulomb)
        fs, ft = self.options.friction_scale_after, self.options.friction_t_change
        for name, val, ok in (("friction_scale_after", fs, "> 0 (x viscous and coulomb; 1: no change)"),
                              ("friction_t_change", ft, ">= 0 s")):
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) or not (
                    val > 0 if name == "friction_scale_after" else val >= 0):
                raise PlantError(f"options.{name} must be {ok}, got {val!r}")
        #: (scale, t) of the friction change, None without one
        self._friction_change = (float(fs), float(ft)) if fs != 1.0 else None
        self._friction_changed = False
        self._friction_on = bool(np.any(self.viscous > 0) or np.any(self.coulomb > 0))
        self._payload = self._resolve_payload()
        self._payload_on = False
        if not isinstance(self.options.enforce_limits, bool):
            raise PlantError(f"options.enforce_limits must be True or False, got {self.options.enforce_limits!r}")
        self._limits_on = self.options.enforce_limits
        self._vmax = np.array([j.velocity_limit for j in self.joints])
        #: ``dt * d_j * (M^-1)_jj`` at ``q_initial`` (0 without damping); above 1
        #: PyBullet's explicit damping flips the joint's velocity sign each step.
        self.damping_step_factor = np.zeros(self.n_joints)
        opts = self.options
        if not (np.isfinite(opts.link_damping) and opts.link_damping >= 0.0):
            raise PlantError(f"options.link_damping must be >= 0, got {opts.link_damping!r}")
        if int(opts.num_solver_iterations) < 1 or int(opts.num_substeps) < 0:
            raise PlantError("options.num_solver_iterations must be >= 1 and num_substeps >= 0, "
                             f"got {opts.num_solver_iterations!r}, {opts.num_substeps!r}")

        pb = self._pb
        try:
            self._client = pb.connect(pb.DIRECT)
        except pb.error as exc:
            raise PlantError(f"could not start a PyBullet DIRECT physics client: {exc}") from None
        if self._client < 0:
            self._client = None
            raise PlantError("could not start a PyBullet DIRECT physics client")
        try:
            self._setup()
        except BaseException:
            self.close()
            raise
        self._k: int | None = None  # step count since reset; None before the first reset

    # ------------------------------------------------------------------ #
    # chokepoint
    # ------------------------------------------------------------------ #
    def _call(self, fn, *args, **kwargs):
        """Call ``pybullet.<fn>`` on this plant's client; errors become PlantError."""
        if self._client is None:
            raise PlantError(f"PyBullet plant ({self.robot.name}) is closed; create a new one")
        try:
            return getattr(self._pb, fn)(*args, physicsClientId=self._client, **kwargs)
        except self._pb.error as exc:
            connected = False
            try:
                connected = bool(self._pb.isConnected(physicsClientId=self._client))
            except self._pb.error:
                pass
            if not connected:
                raise PlantError(f"PyBullet client of the {self.robot.name} plant is disconnected "
                                 f"(in {fn}): {exc}") from None
            raise PlantError(f"pybullet.{fn} failed for the {self.robot.name} plant: {exc}") from None

    def _setup(self) -> None:
        opts = self.options
        self._call("resetSimulation")
        self._call("setGravity", *self.gravity.tolist())
        self._call("setPhysicsEngineParameter", fixedTimeStep=self.dt,
                   numSolverIterations=int(opts.num_solver_iterations),
                   numSubSteps=int(opts.num_substeps),
                   deterministicOverlappingPairs=1)
        self._payload_on = self._payload is not None and self._payload[2] <= 0.0
        self._body = self._load_body(self._payload_on)
        self._check_damping_step()
        self._check_friction_step()

    def _load_body(self, with_payload: bool) -> int:
        """Load the arm (with the payload link if asked), map its joints, set its damping, motors off."""
        pb, opts = self._pb, self.options
        if with_payload:
            body = self._load_with_payload_link()
        else:
            body = self._call("loadURDF", str(self.robot.pybullet_urdf()), useFixedBase=True,
                              flags=pb.URDF_USE_INERTIA_FROM_FILE)
        # map the registry's joint names to PyBullet joint indices
        index = {}
        for i in range(self._call("getNumJoints", body)):
            info = self._call("getJointInfo", body, i)
            index[info[1].decode()] = (i, info[2])
        missing = [n for n in self.robot.joint_names if n not in index]
        if missing:
            raise PlantError(f"{self.robot.urdf_path}: PyBullet found no joints {missing}")
        self._idx = [index[n][0] for n in self.robot.joint_names]
        bad = [n for n in self.robot.joint_names if index[n][1] != pb.JOINT_REVOLUTE]
        if bad:
            raise PlantError(f"{self.robot.urdf_path}: joints {bad} are not revolute")
        for link in [-1] + list(range(self._call("getNumJoints", body))):
            self._call("changeDynamics", body, link,
                       linearDamping=float(opts.link_damping),
                       angularDamping=float(opts.link_damping))
        for i, d in zip(self._idx, self.joint_damping):
            self._call("changeDynamics", body, i, jointDamping=float(d))
        if self.options.enforce_limits:  # our limit model only: PyBullet's constraints out of the way
            for i, lo, hi in zip(self._idx, self._lower.tolist(), self._upper.tolist()):
                self._call("changeDynamics", body, i, jointLowerLimit=lo - 100.0, jointUpperLimit=hi + 100.0)
        self._call("setJointMotorControlArray", body, self._idx, pb.VELOCITY_CONTROL,
                   forces=[0.0] * len(self._idx))
        return body

    def _check_damping_step(self) -> None:
        """Refuse joint damping that PyBullet's explicit update makes unstable.

        PyBullet applies ``-d qd(t_k)`` over the whole step, so a joint alone
        evolves as ``qd <- (1 - dt d (M^-1)_jj) qd``: for ``dt d (M^-1)_jj > 1``
        the velocity flips sign every step, for ``> 2`` it grows. Checked at
        ``q_initial`` (the free-joint inverse inertia ``(M^-1)_jj``).
        """
        if not np.any(self.joint_damping > 0):
            return
        q = np.asarray(self.robot.q_initial, dtype=float)
        inv_m = np.diag(np.linalg.inv(self.mass_matrix(q)))
        factor = self.dt * self.joint_damping * inv_m
        if np.any(factor > 2.0):
            bad = {self.joint_names[i]: round(float(factor[i]), 3) for i in np.flatnonzero(factor > 2.0)}
            raise PlantError(
                f"options.joint_damping is unstable under PyBullet's explicit damping at dt = {self.dt} s: "
                f"dt * d * (M^-1)_jj = {bad} (> 2); lower the damping or dt")
        self.damping_step_factor = factor

    def _disable_velocity_motors(self) -> None:
        self._call("setJointMotorControlArray", self._body, self._idx,
                   self._pb.VELOCITY_CONTROL, forces=[0.0] * len(self._idx))

    def _resolve_armature(self, spec, name: str = "armature", unit: str = "kg m^2") -> np.ndarray:
        """A per-joint ``>= 0`` option (armature, viscous, coulomb) as an (n,) array."""
        a = per_joint_option(spec, name, unit, self.joint_names)
        if name == "armature" and np.any(a > 0) and self.options.link_damping != 0.0:
            raise PlantError("options.armature needs options.link_damping = 0: PyBullet's link damping "
                             "is not a joint torque, so the armature cannot be added exactly with it")
        return a

    def _resolve_payload(self):
        """(mass kg, offset m (3,), t_attach s) or None when there is no payload."""
        return resolve_payload(self.options)

    def _load_with_payload_link(self) -> int:
        """Load the URDF with a link ``smcspo_payload`` (the point mass) fixed to the last link at the offset."""
        import os
        import tempfile
        import xml.etree.ElementTree as ET

        src = Path(self.robot.pybullet_urdf())
        try:
            tree = ET.parse(src)
        except (OSError, ET.ParseError) as exc:
            raise PlantError(f"cannot read {src} to add the payload link: {exc}") from None
        root = tree.getroot()
        for el in root.iter():  # the copy lives elsewhere: meshes by absolute path
            fn = el.get("filename")
            if fn and "://" not in fn and not os.path.isabs(fn):
                el.set("filename", str((src.parent / fn).resolve()))
        last = self.robot.joint_names[-1]
        joint = next((j for j in root.findall("joint") if j.get("name") == last), None)
        if joint is None or joint.find("child") is None:
            raise PlantError(f"{src}: no joint {last!r} with a child link to carry the payload")
        flange = joint.find("child").get("link")
        link = ET.SubElement(root, "link", name="smcspo_payload")
        inertial = ET.SubElement(link, "inertial")
        ET.SubElement(inertial, "origin", xyz="0 0 0", rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=repr(self._payload[0]))
        ET.SubElement(inertial, "inertia", ixx="0", ixy="0", ixz="0", iyy="0", iyz="0", izz="0")
        fixed = ET.SubElement(root, "joint", name="smcspo_payload_joint", type="fixed")
        ET.SubElement(fixed, "parent", link=flange)
        ET.SubElement(fixed, "child", link="smcspo_payload")
        ET.SubElement(fixed, "origin", xyz=" ".join(repr(float(x)) for x in self._payload[1]), rpy="0 0 0")
        fd, tmp = tempfile.mkstemp(suffix=".urdf", prefix="smcspo-payload-")
        try:
            with os.fdopen(fd, "wb") as f:
                tree.write(f)
            return self._call("loadURDF", tmp, useFixedBase=True, flags=self._pb.URDF_USE_INERTIA_FROM_FILE)
        finally:
            os.unlink(tmp)

    def _set_payload(self, on: bool) -> None:
        """Swap in the arm with (or without) the payload at the current state.

        PyBullet's inverse dynamics and mass matrix are computed on a tree it
        builds once per body, which ``changeDynamics`` does not update; a fresh
        body keeps every query consistent with the simulated arm.
        """
        if self._payload is None or on == self._payload_on:
            return
        q, qd = self._read_state()
        old = self._body
        self._body = self._load_body(on)
        self._call("removeBody", old)
        for i, qi, qdi in zip(self._idx, q.tolist(), qd.tolist()):
            self._call("resetJointState", self._body, i, targetValue=qi, targetVelocity=qdi)
        self._disable_velocity_motors()
        self._payload_on = on

    def _set_friction(self, changed: bool) -> None:
        """The friction before (``changed`` False) or after the change of ``friction_t_change``."""
        v0, c0 = self._friction0
        s = self._friction_change[0] if changed else 1.0
        self.viscous, self.coulomb = v0 * s, c0 * s
        self._friction_on = bool(np.any(self.viscous > 0) or np.any(self.coulomb > 0))
        self._friction_changed = changed

    def _check_friction_step(self) -> None:
        """Refuse friction that the explicit step makes unstable (see PyBulletOptions.coulomb)."""
        if not self._friction_on:
            return
        q = np.asarray(self.robot.q_initial, dtype=float)
        M = self.mass_matrix(q)
        M[np.diag_indices_from(M)] += self.armature
        s = max(1.0, self._friction_change[0]) if self._friction_change is not None else 1.0
        v0, c0 = self._friction0
        slope = s * (v0 + c0 / float(self.options.coulomb_velocity_scale))
        check_friction_step(M, self.dt * slope, self.joint_names, what="options.viscous/coulomb are",
                            step=f"dt = {self.dt}", formula="dt * (viscous + coulomb / coulomb_velocity_scale)",
                            remedy="lower the friction, raise coulomb_velocity_scale or the armature, or lower dt")

    def friction_torque(self, qd) -> np.ndarray:
        """``viscous qd + coulomb tanh(qd / coulomb_velocity_scale)``, N m, (n,): what the joints lose."""
        return joint_friction_torque(qd, self.viscous, self.coulomb, float(self.options.coulomb_velocity_scale))

    def _resolve_joint_damping(self, spec: JointDamping) -> np.ndarray:
        n = self.n_joints
        if isinstance(spec, str):
            if spec == "none":
                return np.zeros(n)
            if spec == "urdf":
                return np.array(self.robot.joint_damping, dtype=float)
            raise PlantError(f"options.joint_damping must be 'none', 'urdf', a number or "
                             f"{n} numbers (N m s/rad), got {spec!r}")
        d = np.broadcast_to(np.asarray(spec, dtype=float), (n,)).copy() \
            if np.ndim(spec) == 0 else np.asarray(spec, dtype=float)
        if d.shape != (n,) or not np.all(np.isfinite(d)) or np.any(d < 0):
            raise PlantError(f"options.joint_damping must be >= 0 with shape ({n},), got {spec!r}")
        return d

    # ------------------------------------------------------------------ #
    # the Plant interface
    # ------------------------------------------------------------------ #
    def reset(self, q0, qd0=None) -> PlantSample:
        """Put the arm at ``q0`` (rad) with ``qd0`` (rad/s, default 0), ``t = 0``.

        Raises :class:`PlantError` for a wrong shape, a non-finite value or a
        position outside the joint limits.
        """
        q0, qd0 = checked_reset_state(self, q0, qd0, self._lower, self._upper)
        for i, q, qd in zip(self._idx, q0.tolist(), qd0.tolist()):
            self._call("resetJointState", self._body, i, targetValue=q, targetVelocity=qd)
        self._disable_velocity_motors()
        if self._payload is not None:
            self._set_payload(self._payload[2] <= 0.0)
        if self._friction_change is not None:
            self._set_friction(self._friction_change[1] <= 0.0)
        self._k = 0
        q, qd = self._read_state()
        self._q, self._qd = q, qd
        return PlantSample(t=0.0, q=q, qd=qd, tau_applied=np.zeros(self.n_joints))

    def step(self, tau) -> PlantSample:
        """Apply ``tau`` (N m, clipped to the effort limits) over one ``dt``; return the sample at ``t + dt``.

        ``tau_applied`` in the returned sample is the clipped torque.
        """
        if self._k is None:
            raise PlantError(f"{self.robot.name} plant: call reset(q0, qd0) before step()")
        # the checks of Plant.check_torque, on Python floats (numpy ufuncs on
        # 7-element arrays cost more than the physics step itself)
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.n_joints,):
            self.check_torque(tau)  # raises the standard message
        values = tau.tolist()
        if not all(map(math.isfinite, values)):
            self.check_torque(tau)
        if (self._payload is not None and not self._payload_on
                and self._k * self.dt >= self._payload[2] - 1e-9 * self.dt):
            self._set_payload(True)  # the first step with t_k >= payload_t_attach
        if (self._friction_change is not None and not self._friction_changed
                and self._k * self.dt >= self._friction_change[1] - 1e-9 * self.dt):
            self._set_friction(True)  # the first step with t_k >= friction_t_change
        applied = [hi if x > hi else (-hi if x < -hi else x) for x, hi in zip(values, self._tau_max_list)]
        if self._armature_on:
            sent = self._with_armature(applied)
        elif self._friction_on:
            sent = (np.array(applied) - self.friction_torque(self._qd)).tolist()
        else:
            sent = applied
        pb, cid = self._pb, self._client
        try:  # the hot path calls pybullet directly; a failure is named by _call below
            pb.setJointMotorControlArray(self._body, self._idx, pb.TORQUE_CONTROL, forces=sent,
                                         physicsClientId=cid)
            pb.stepSimulation(physicsClientId=cid)
            states = pb.getJointStates(self._body, self._idx, physicsClientId=cid)
        except (pb.error, TypeError):
            self._call("setJointMotorControlArray", self._body, self._idx, pb.TORQUE_CONTROL, forces=sent)
            self._call("stepSimulation")
            states = self._call("getJointStates", self._body, self._idx)
        self._k += 1
        q, qd = np.array([s[0] for s in states]), np.array([s[1] for s in states])
        if self._limits_on:
            q, qd = self._enforce_limits(q, qd)
        self._q, self._qd = q, qd
        return PlantSample(t=self._k * self.dt, q=q, qd=qd, tau_applied=np.array(applied))

    def _enforce_limits(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The joint-limit model (PyBulletOptions.enforce_limits), written back into PyBullet if it acted."""
        q2 = np.minimum(np.maximum(q, self._lower), self._upper)
        qd2 = np.minimum(np.maximum(qd, -self._vmax), self._vmax)
        qd2 = np.where((q > self._upper) & (qd2 > 0) | (q < self._lower) & (qd2 < 0), 0.0, qd2)
        changed = np.flatnonzero((q2 != q) | (qd2 != qd))
        for j in changed:
            self._call("resetJointState", self._body, self._idx[j], targetValue=float(q2[j]),
                       targetVelocity=float(qd2[j]))
        if changed.size:
            self._disable_velocity_motors()
        return q2, qd2

    def _with_armature(self, applied: list[float]) -> list[float]:
        """The torque to send so PyBullet's step integrates the arm with its armature.

        ``qdd = (M(q) + A)^-1 (tau - f(qd) - h(q, qd) - d qd)`` at the step's start
        state (``f`` the friction); PyBullet then integrates ``M^-1 (sent - h - d qd) = qdd``.
        """
        q, qd = self._q, self._qd
        M = self.mass_matrix(q)
        M[np.diag_indices_from(M)] += self.armature
        h = np.array(self._call("calculateInverseDynamics", self._body, q.tolist(), qd.tolist(),
                                [0.0] * self.n_joints), dtype=float)
        tau = np.array(applied)
        if self._friction_on:
            tau = tau - self.friction_torque(qd)
        qdd = np.linalg.solve(M, tau - h - self.joint_damping * qd)
        return (tau - self.armature * qdd).tolist()

    def _read_state(self) -> tuple[np.ndarray, np.ndarray]:
        states = self._call("getJointStates", self._body, self._idx)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    @property
    def t(self) -> float:
        """Time of the latest sample, s (0 right after reset)."""
        return 0.0 if self._k is None else self._k * self.dt

    def close(self) -> None:
        """Disconnect this plant's physics client (idempotent)."""
        if self._client is not None:
            try:
                self._pb.disconnect(physicsClientId=self._client)
            except self._pb.error:
                pass
            self._client = None

    def __del__(self):  # best effort; close() is the contract
        try:
            self.close()
        except Exception:
            pass
