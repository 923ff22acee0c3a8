"""A validated scenario as data: :class:`Scenario`, the table schema it is checked against, and where scenario
files live.

The file format is described in :mod:`orchestrator.runtime.scenario`, which
parses and checks a TOML file into a :class:`Scenario`; a :class:`Scenario`
builds the run's plant, controller and reference.
"""

from __future__ import annotations

import difflib
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from smcspo.common.errors import ScenarioError
from smcspo.orchestrator.runtime.scenario_keys import FMU_MAPPING_KEYS
from smcspo.orchestrator.runtime.scenario_keys import SCHEMA as _KEY_SCHEMA

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"


REPO_ROOT = Path(__file__).resolve().parents[2]


_FMU_MAPPING_KEYS = FMU_MAPPING_KEYS


#: table -> allowed keys, made from the typed key description (orchestrator/runtime/scenario_keys.py)
SCHEMA: dict[str, Any] = _KEY_SCHEMA


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (SI units; arrays are tuples so the object is hashable data).

    ``source`` is the file it came from (or ``<default>``); ``text`` its TOML
    text; ``overrides`` the ``table.key=value`` strings applied on top.
    """

    name: str
    description: str
    robot: str
    plant_kind: str
    gravity: float
    pybullet_options: dict
    fmu_options: dict
    dt: float
    duration: float
    q0: tuple[float, ...]
    qd0: tuple[float, ...]
    trajectory_kind: str
    t_hold: float
    t_move: float
    q_goal: tuple[float, ...]
    controller: dict            # ControllerConfig fields (J, B resolved), without dt
    identified_path: str | None
    step_deadline_s: float
    startup_timeout_s: float
    actuation_delay_steps: int
    realtime: bool
    grant_window: int
    report_every: int
    pin_cpus: str | tuple[int, int]   # "auto" | "off" | (plant CPU, controller CPU)
    controller_implementation: str
    launcher_template: str
    launcher_hosts: dict
    recording_enabled: bool
    recording_path: str | None
    joint_names: tuple[str, ...]
    source: str
    text: str
    overrides: tuple[str, ...] = field(default=())
    controller_fmu_path: str | None = None   # implementation "fmu": this controller FMU instead of ours built
    imperfections: Any = None          # plant.imperfections.Imperfections, or None (off)
    faults: tuple = field(default=())  # orchestrator.runtime.faults.Fault, in list order
    security_dir: str | None = None   # [security] dir, resolved (secure mode), or None
    robot_sha256: str = ""            # [robot] urdf: SHA-256 (hex) of the file; "" for a registry robot
    zenoh_transport: str = "queued"   # runtime.transport: Zenoh's unicast transport, "queued" or "lowlatency"
    cycles: int = 1                   # trajectory kind "cycles": number of move-and-return cycles
    mujoco_options: dict = field(default_factory=dict)   # plant.mujoco_plant.MuJoCoOptions fields

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_steps(self) -> int:
        """Steps ``k = 0 .. n_steps-1``: ``round(duration / dt)``."""
        return int(round(self.duration / self.dt))

    def physics_dict(self) -> dict:
        """Everything that determines the trajectory (what :meth:`sha256` hashes)."""
        return {
            "robot": self.robot, "plant_kind": self.plant_kind, "gravity": self.gravity,
            "pybullet_options": self.pybullet_options, "fmu_options": self.fmu_options,
            "dt": self.dt, "duration": self.duration, "q0": self.q0, "qd0": self.qd0,
            "trajectory": [self.trajectory_kind, self.t_hold, self.t_move, self.q_goal]
            + ([self.cycles] if self.trajectory_kind == "cycles" else []),
            "controller": self.controller, "actuation_delay_steps": self.actuation_delay_steps,
            "joint_names": self.joint_names,
            **({"urdf_sha256": self.robot_sha256} if self.robot_sha256 else {}),
            **({"imperfections": self.imperfections.as_dict()} if self.imperfections is not None else {}),
            **({"faults": [f.as_dict() for f in self.faults]} if self.faults else {}),
            **({"mujoco_options": self.mujoco_options} if self.plant_kind == "mujoco" else {}),
        }

    def physics_json(self) -> bytes:
        """:meth:`physics_dict` as canonical JSON (UTF-8): what :meth:`sha256` hashes."""
        return json.dumps(self.physics_dict(), sort_keys=True, default=_jsonable).encode()

    def sha256(self) -> bytes:
        """32-byte hash of :meth:`physics_json`; participants must agree on it."""
        return hashlib.sha256(self.physics_json()).digest()

    # ------------------------------------------------------------------ builders
    def build_plant(self):
        """The plant this scenario names (imports PyBullet / fmpy here, not at module import),
        seen through its ``[imperfections]`` (plant.imperfections.ImperfectPlant) and with its
        ``[[faults]]`` (orchestrator.runtime.faults.FaultyPlant) when it has any."""
        plant = self.build_physics_plant()
        try:
            if self.imperfections is not None:
                from smcspo.plant.imperfections import ImperfectPlant
                plant = ImperfectPlant(plant, self.imperfections)
            if self.faults:
                from smcspo.orchestrator.runtime.faults import FaultyPlant
                plant = FaultyPlant(plant, self.faults)
        except BaseException:
            plant.close()
            raise
        return plant

    def build_physics_plant(self):
        """The bare plant (physics only: no sensor/drive imperfections, no faults)."""
        if self.plant_kind == "pybullet":
            from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant
            return PyBulletPlant(self.robot, dt=self.dt, gravity=self.gravity,
                                 options=PyBulletOptions(**self.pybullet_options))
        if self.plant_kind == "fmu":
            from smcspo.fmu.arm_plant import arm_fmu_plant
            from smcspo.plant.fmu_plant import FmuPlant
            opts = dict(self.fmu_options)
            path = opts.pop("path", None)
            if path is None:  # our arm FMU: its own keyword arguments, no variable mapping
                return arm_fmu_plant(self.robot, dt=self.dt, gravity=self.gravity, **opts)
            mapping = {k: opts.pop(k) for k in list(opts) if k in _FMU_MAPPING_KEYS}
            if mapping:
                if opts:
                    raise ScenarioError(
                        f"{self.source}: [plant.fmu] {sorted(opts)} apply only to our arm FMU (no path); "
                        "for your own FMU set its parameters in plant.fmu.parameters = { name = value }")
                return FmuPlant(path, mapping, dt=self.dt)
            return arm_fmu_plant(self.robot, dt=self.dt, gravity=self.gravity,
                                      fmu_path=path, **opts)
        if self.plant_kind == "mujoco":
            from smcspo.plant.mujoco_plant import MuJoCoOptions, MuJoCoPlant
            return MuJoCoPlant(self.robot, dt=self.dt, gravity=self.gravity,
                               options=MuJoCoOptions(**self.mujoco_options))
        if self.plant_kind == "fake":
            from smcspo.orchestrator.runtime.fakes import FakePlant
            return FakePlant(self.n_joints, self.dt)
        raise ScenarioError(f"{self.source}: plant.kind {self.plant_kind!r} is not buildable")

    def controller_config(self):
        from smcspo.controller.adaptive import ControllerConfig
        return ControllerConfig.from_mapping(self.controller, dt=self.dt, n_joints=self.n_joints)

    def build_controller(self):
        """The controller: ``controller.implementation`` "python" (AdaptiveController) or "fmu"
        (FmuController: builds/caches the controller FMU; call its ``close()`` at the end, see
        :func:`close_controller`). ``plant.kind = "fake"``: the PD stand-in of lockstep_fakes."""
        if self.plant_kind == "fake":
            from smcspo.orchestrator.runtime.fakes import FakeController
            return FakeController(self.n_joints)
        if self.controller_implementation == "fmu":
            from smcspo.fmu.controller_fmu import FmuController
            return FmuController(self.controller_config(), self.controller_fmu_path)
        from smcspo.controller.adaptive import AdaptiveController
        return AdaptiveController(self.controller_config())

    def build_trajectory(self):
        """The reference (``plant.kind = "fake"``: a sine per joint)."""
        if self.plant_kind == "fake":
            from smcspo.orchestrator.runtime.fakes import FakeTrajectory
            return FakeTrajectory(self.n_joints)
        from smcspo.controller.trajectory import ConstantTrajectory, CubicTrajectory, CyclesTrajectory
        if self.trajectory_kind == "hold":
            return ConstantTrajectory(self.q0)
        if self.trajectory_kind == "cycles":
            return CyclesTrajectory(self.q0, self.q_goal, self.t_hold, self.t_move, self.cycles)
        return CubicTrajectory(self.q0, self.q_goal, self.t_hold, self.t_move)

    @property
    def urdf_path(self) -> str | None:
        if self.plant_kind == "fake":
            return None
        from smcspo.plant.robots import get_robot
        info = get_robot(self.robot)
        # a URDF arm: the normalised copy (mesh paths absolute, locked joints fixed)
        return str(info.pybullet_urdf() if info.from_urdf else info.urdf_path)


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, tuple):
        return list(x)
    return str(x)


def scenario_path(name_or_path: str | None) -> Path:
    """Resolve ``default`` / a shipped scenario name / a file path to an existing file."""
    if name_or_path is None:
        name_or_path = "default"
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.is_file():
        return p.resolve()
    shipped = SCENARIO_DIR / f"{name_or_path}.toml"
    if shipped.is_file():
        return shipped
    if p.is_file():
        return p.resolve()
    names = sorted(x.stem for x in SCENARIO_DIR.glob("*.toml"))
    hint = difflib.get_close_matches(str(name_or_path), names, n=1)
    raise ScenarioError(
        f"scenario {name_or_path!r}: no such file and no shipped scenario of that name"
        + (f"; did you mean {hint[0]!r}?" if hint else "") + f" (shipped: {', '.join(names)})")

