"""The ``[robot]`` and ``[plant]`` tables: the robot (a registry name or a URDF), its joints, the
arm's properties copied into each plant's options (:func:`_parse_plant`, resolved into an
:class:`_Arm`); every physics option checked against its rule in the key table (:func:`_check_plant_options`,
through :func:`orchestrator.runtime.scenario_check.check`), the MuJoCo options, and the checks of your own
FMU (``plant.fmu.path``: the file, its variable mapping, the arm properties that do not reach it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcspo.common.errors import PlantError, ScenarioError, SmcspoError
from smcspo.orchestrator.runtime.scenario_check import check
from smcspo.orchestrator.runtime.scenario_model import _FMU_MAPPING_KEYS
from smcspo.orchestrator.runtime.scenario_tables import _flag_of, _Reader, _resolve_path


#: The [plant] keys that are properties of the arm, applied by every plant (their checks:
#: _check_plant_options, on the copies in pybullet's and fmu's options).
_ARM_KEYS = ("armature", "viscous", "coulomb", "coulomb_velocity_scale", "payload_mass", "payload_offset",
             "payload_t_attach", "enforce_limits")


def _mujoco_options(where: str, raw: dict, pyb: dict) -> dict:
    """The MuJoCo plant's options (plant.mujoco_plant.MuJoCoOptions): the [plant] keys of the arm,
    as resolved for the other plants ("robot" replaced by the robot's values), and [plant.mujoco]."""
    plant = raw.get("plant", {})
    out = {k: pyb[k] for k in _ARM_KEYS if k in plant}
    mj = _Reader(where, plant, "mujoco")
    mj.table = "plant.mujoco"
    for key in ("integrator", "n_substeps"):
        if key in mj.d:
            out[key] = mj.value(key)
    return out


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_plant_options(where: str, pyb: dict, fmu: dict, n: int, shared: set) -> None:
    """Every physics option of [plant.pybullet] and [plant.fmu] against its type and rule in the key
    table (NaN, inf, a negative damping or a string fail here, before anything starts; your FMU's
    path and variable mapping are checked by :func:`_check_fmu_file`). A key given in [plant]
    (``shared``: copied into both tables) is named ``plant.KEY``, else ``plant.TABLE.KEY``."""
    for table, opts in (("plant.pybullet", pyb), ("plant.fmu", fmu)):
        for key, value in opts.items():
            if key != "path" and key not in _FMU_MAPPING_KEYS:
                check(where, f"{table}.{key}", value, n, name=f"plant.{key}" if key in shared else None)
    arm = pyb.get("armature", 0.0)
    if pyb.get("link_damping", 0.0) != 0.0 and not _is_off(arm):
        arm_key = 'plant' if 'armature' in shared else 'plant.pybullet'
        raise ScenarioError(f"{where}: plant.pybullet.link_damping: must be 0 when {arm_key}"
                            f".armature is set (PyBullet's link damping is not a joint torque, so the armature "
                            f"cannot be added exactly with it), got {pyb['link_damping']!r}")



def _is_off(v) -> bool:
    """A value of an arm property that changes nothing: 0, false, a list of zeros, [0, 0, 0]."""
    values = v if isinstance(v, list) else [v]
    return all(x is False or (_is_number(x) and x == 0) for x in values)


def _check_user_fmu_options(where: str, plant: dict, fmu: dict, overrides) -> None:
    """Your own FMU: [plant.fmu] keys of our arm FMU, and [plant] arm properties set by a flag to
    anything but "off", are refused, naming where your FMU takes such a value."""
    for key in (*_ARM_KEYS, "n_substeps"):
        if key in fmu:
            raise ScenarioError(f"{where}: plant.fmu.{key}: applies to our arm FMU only, not to your FMU "
                                f"(plant.fmu.path with its variable mapping); set your FMU's own parameter in "
                                f"plant.fmu.parameters = {{ name = value }}")
    flagged = {o.partition("=")[0].strip(): o for o in overrides}
    for key in _ARM_KEYS:
        o = flagged.get(f"plant.{key}")
        if o is not None and key in plant and not _is_off(plant[key]):
            raise ScenarioError(f"{_flag_of(o)}: plant.{key}: PyBullet and our arm FMU apply it, your FMU "
                                f"(plant.fmu.path) models its own arm; set your FMU's own parameter in "
                                f"plant.fmu.parameters = {{ name = value }}")


def _check_fmu_file(where: str, fmu: dict) -> None:
    """plant.fmu.path must be a co-simulation FMU with a binary for this platform, and the
    variable mapping (if any) must name its variables: read from its modelDescription.xml."""
    from smcspo.plant.fmi import read_fmu
    from smcspo.plant.fmu_plant import resolve_mapping

    try:
        info = read_fmu(fmu["path"], validate=False)
    except SmcspoError as exc:
        raise ScenarioError(f"{where}: plant.fmu.path: {exc}") from exc
    mapping = {k: v for k, v in fmu.items() if k in _FMU_MAPPING_KEYS}
    if mapping:
        mapping = _check_fmu_mapping(where, fmu)
        try:
            resolve_mapping(info, mapping)
        except SmcspoError as exc:
            raise _mapping_error(where, exc) from exc


def _mapping_error(where: str, exc: Exception) -> ScenarioError:
    """A variable-mapping error named by the ``plant.fmu`` key it is about (else ``plant.fmu.path``)."""
    import re

    named = [k for k in re.findall(r"'(\w+)'", str(exc)) if k in _FMU_MAPPING_KEYS]
    return ScenarioError(f"{where}: plant.fmu.{named[0] if named else 'path'}: {exc}")


def _check_fmu_mapping(where: str, fmu: dict):
    """The variable mapping of [plant.fmu] (plant.fmu_plant.FmuMapping): its keys, types and lengths."""
    from smcspo.plant.fmu_plant import FmuMapping

    try:
        return FmuMapping.from_dict({k: v for k, v in fmu.items() if k in _FMU_MAPPING_KEYS}, "[plant.fmu]")
    except SmcspoError as exc:
        raise _mapping_error(where, exc) from exc


@dataclass
class _Arm:
    """What ``[robot]`` and ``[plant]`` resolve to, for the tables read after them."""

    plant_kind: str
    fmu: dict
    pyb: dict
    user_fmu: bool
    geared: bool
    robot_sha: str
    robot: str
    joint_names: tuple
    q_initial: np.ndarray
    effort: np.ndarray
    robot_goal: tuple | None
    limits: tuple | None  # the robot's joint position limits (rad), where the plant is ours
    gravity: float
    mjc: dict

    @property
    def n(self) -> int:
        return len(self.joint_names)


def _robot_key(rb: _Reader, plant_kind: str, base: Path) -> tuple[str | None, str]:
    """``[robot]``: the robot's key (a registry name, a URDF's path or ``pybullet_data:REL``) and the
    URDF's content hash (``""`` for a registry robot); ``(None, "")`` for a fake plant."""
    if "urdf" in rb.d:
        # any serial revolute arm from its URDF (plant.robots.get_robot): the scenario's
        # robot is the file's absolute path, its content hash part of the scenario's hash
        if "name" in rb.d:
            raise rb.err("urdf", "give [robot] name (a registry robot) or urdf (a file), not both")
        if plant_kind == "fake":
            raise rb.err("urdf", 'a fake plant takes robot.name = "fakeN", not a URDF')
        spec = rb.value("urdf")
        from smcspo.plant.robots import PYBULLET_DATA_PREFIX, get_robot, is_urdf_spec, resolve_urdf
        if not is_urdf_spec(spec):
            raise rb.err("urdf", f"must name a .urdf file (or pybullet_data:REL.urdf), got {spec!r}")
        try:
            path = resolve_urdf(spec, base)
            urdf_info = get_robot(str(path))
        except PlantError as exc:
            raise rb.err("urdf", str(exc)) from None
        # pybullet_data:REL stays as written: each host finds its own PyBullet's copy
        return (spec if spec.startswith(PYBULLET_DATA_PREFIX) else str(path)), urdf_info.urdf_sha256
    if plant_kind != "fake":
        try:
            return rb.choice("name", "kuka_iiwa", ("kuka_iiwa", "indy7")), ""
        except ScenarioError as exc:
            raise ScenarioError(f"{exc} (or any serial arm's URDF: robot.urdf = \"PATH.urdf\", "
                                f"--robot PATH.urdf)") from None
    return None, ""


def _arm_properties(where: str, raw: dict, pl: _Reader, pyb: dict, fmu: dict, plant_kind: str,
                    robot_key: str | None, user_fmu: bool) -> bool:
    """Copy the arm's properties of ``[plant]`` into the options of each plant (``pyb``, ``fmu``;
    not into your own FMU's) and say whether the robot's geared model was asked for (``"robot"``).

    [plant] armature (reflected rotor inertia, kg m^2 per joint) is a property of the arm, so it
    applies to whichever plant runs: PyBullet adds it exactly (PyBulletOptions.armature), our FMU
    natively (its armature parameters). "robot" for [plant] armature or viscous: the robot's
    geared model (plant.robots.RobotInfo.armature / .viscous), so one scenario serves every robot."""
    geared = False

    def _geared(key: str):
        if plant_kind == "fake":
            raise pl.err(key, '"robot" needs a registry robot (kuka_iiwa, indy7) or a URDF arm, not a fake plant')
        from smcspo.plant.robots import get_robot as _get
        return [float(x) for x in getattr(_get(robot_key), key)]

    fmu_shared = {} if user_fmu else fmu  # where the [plant] arm properties go for the FMU plant
    if "armature" in raw.get("plant", {}):
        for sub, table in (("pybullet", pyb), ("fmu", fmu)):
            if "armature" in table:
                raise ScenarioError(f"{where}: plant.{sub}.armature: is also given in [plant] (plant.armature); "
                                    "keep one")
        value = raw["plant"]["armature"]
        if value == "robot":
            value, geared = _geared("armature"), True
        pyb["armature"] = fmu_shared["armature"] = value
    # friction is the arm's too, the same model on both plants (PyBulletOptions.viscous/coulomb)
    for key in ("viscous", "coulomb", "coulomb_velocity_scale"):
        if key in raw.get("plant", {}):
            for sub, table in (("pybullet", pyb), ("fmu", fmu)):
                if key in table:
                    raise ScenarioError(f"{where}: plant.{sub}.{key}: is also given in [plant] (plant.{key}); "
                                        "keep one")
            value = raw["plant"][key]
            if key == "viscous" and value == "robot":
                value = _geared("viscous")
            pyb[key] = fmu_shared[key] = value
    for key in ("payload_mass", "payload_offset", "payload_t_attach", "enforce_limits"):
        if key in raw.get("plant", {}):
            for sub, table in (("pybullet", pyb), ("fmu", fmu)):
                if key in table:
                    raise ScenarioError(f"{where}: plant.{sub}.{key}: is also given in [plant] (plant.{key}); "
                                        "keep one")
            pyb[key] = fmu_shared[key] = raw["plant"][key]
    for key in ("friction_scale_after", "friction_t_change"):   # a changed arm: PyBullet only
        if key in raw.get("plant", {}):
            if key in pyb:
                raise pl.err(key, "is given both in [plant] and in [plant.pybullet]; keep one")
            pyb[key] = raw["plant"][key]
    if "friction_scale_after" in pyb and plant_kind != "pybullet" and pyb["friction_scale_after"] != 1.0:
        raise pl.err("friction_scale_after", f"acts on the pybullet plant only (our arm FMU's friction is a fixed "
                     f"parameter), and the plant is {plant_kind!r}: set plant.kind = \"pybullet\" (--plant pybullet) "
                     "or drop the key")
    return geared


def _parse_plant(where: str, raw: dict, overrides, base: Path) -> _Arm:
    """``[robot]`` and ``[plant]`` with its sub-tables: the robot's joints and the plant's options."""
    rb = _Reader(where, raw, "robot")
    pl = _Reader(where, raw, "plant")
    plant_kind = pl.choice("kind", "pybullet")
    fmu = dict(pl.get("fmu", {}))
    pyb = dict(pl.get("pybullet", {}))
    user_fmu = plant_kind == "fmu" and "path" in fmu and any(k in fmu for k in _FMU_MAPPING_KEYS)
    robot_key, robot_sha = _robot_key(rb, plant_kind, base)

    # your own FMU (plant.fmu.path with its variable mapping) is its own model of the arm: the
    # arm properties of [plant] describe the arm PyBullet and our arm FMU simulate, and do not
    # reach it (a shipped scenario's geared model stays with those plants); set by a flag, a
    # property that would change something is refused, naming where your FMU takes it instead
    if user_fmu:
        _check_user_fmu_options(where, raw.get("plant", {}), fmu, overrides)
        _check_fmu_mapping(where, fmu)  # its shape first: the number of joints comes from it
    geared = _arm_properties(where, raw, pl, pyb, fmu, plant_kind, robot_key, user_fmu)
    mjc = _mujoco_options(where, raw, pyb)
    limits = None
    if plant_kind == "fake":
        robot = rb.get("name", "fake3")
        if not (isinstance(robot, str) and robot.startswith("fake") and robot[4:].isdigit()):
            raise rb.err("name", f"a fake plant takes robot 'fakeN' (N joints), got {robot!r}")
        joint_names = tuple(f"fake_joint_{i + 1}" for i in range(int(robot[4:])))
        q_initial = np.zeros(len(joint_names))
        effort = np.full(len(joint_names), 50.0)
        robot_goal = None
    else:
        from smcspo.plant.robots import get_robot  # pure: no PyBullet
        robot = robot_key
        info = get_robot(robot)
        joint_names = tuple(info.joint_names)
        q_initial = np.asarray(info.q_initial, dtype=float)
        robot_goal = tuple(float(x) for x in info.q_goal)
        effort = np.asarray(info.effort_limit, dtype=float)
        limits = (np.asarray(info.lower, dtype=float), np.asarray(info.upper, dtype=float))
        if plant_kind == "fmu" and fmu.get("joint_names"):
            joint_names = tuple(fmu["joint_names"])
        elif (user_fmu and isinstance(fmu.get("torque_inputs"), list)
              and len(fmu["torque_inputs"]) != len(joint_names)):
            joint_names = tuple(str(x) for x in fmu["torque_inputs"])  # as FmuPlant names them
    gravity = pl.number("gravity", 9.81)
    if plant_kind == "fmu" and "path" in fmu:
        fp = _resolve_path(str(fmu["path"]), base)
        if not fp.is_file():
            raise ScenarioError(f"{where}: plant.fmu.path: FMU {fp} does not exist")
        fmu["path"] = str(fp)
    return _Arm(plant_kind=plant_kind, fmu=fmu, pyb=pyb, user_fmu=user_fmu, geared=geared, robot_sha=robot_sha,
                robot=robot, joint_names=joint_names, q_initial=q_initial, effort=effort, robot_goal=robot_goal,
                limits=limits, gravity=gravity, mjc=mjc)
