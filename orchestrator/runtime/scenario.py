"""Scenarios: what one run is, as TOML data parsed into dataclasses.

A scenario file has these tables (every key optional unless said; see
``orchestrator/scenarios/default.toml`` for a commented example)::

    [scenario]   name, description
    [robot]      name = "kuka_iiwa" | "indy7"
    [plant]      kind = "pybullet" | "fmu" | "mujoco", gravity (m/s^2); properties of the arm that
                 apply to whichever plant runs: armature (kg m^2), viscous (N m s/rad),
                 coulomb (N m), coulomb_velocity_scale (rad/s) (friction
                 viscous qd + coulomb tanh(qd / coulomb_velocity_scale)); payload_mass (kg),
                 payload_offset (m, flange frame), payload_t_attach (s): a point mass the
                 last link picks up; enforce_limits (true: the URDF position and speed limits
                 act after every step, the same model on both plants);
                 friction_scale_after, friction_t_change (s): from that time viscous and
                 coulomb are that many times their values (PyBullet plant only)
    [plant.pybullet]  link_damping, joint_damping, num_solver_iterations, num_substeps,
                 armature, viscous, coulomb, coulomb_velocity_scale
    [plant.fmu]  path (a user FMU; default: our arm FMU for the robot), the variable
                 mapping of plant.fmu_plant.FmuMapping (torque_inputs, ...), and for
                 our FMU: viscous, coulomb, armature, n_substeps
    [plant.mujoco]  integrator = "RK4" | "implicitfast" | "implicit" | "Euler", n_substeps
                 (plant.mujoco_plant; the [plant] keys above apply to it as they are)
    [time]       dt (s, default 0.002), duration (s)
    [initial]    q0 (rad) or q0_deg; qd0 (rad/s). Default: the robot's q_initial, at rest
    [trajectory] kind = "cubic" | "hold" | "cycles"; t_hold, t_move (s);
                 goal: q_goal (rad) | q_goal_deg | goal_offset_deg (added to q0);
                 cycles (kind "cycles": that many moves to the goal and back, each
                 followed by a hold of t_hold, after the start-up hold)
    [controller] implementation = "python" (AdaptiveController, default) | "fmu" (the C
                 controller FMU through fmu.controller_fmu.FmuController),
                 fmu_path = "path/to/controller.fmu" (with "fmu": that controller FMU, FMI 2.0
                 or 3.0, instead of the one built from source; smcspo run --ssp sets it),
                 identified = "path/to/identified.toml" (J, B from `smcspo identify`),
                 identified_table = "controller" (the fit) | "recommended" (J, B, eps_o,
                 eps_c, lambda_d_ini found stable in closed loop)
                 and any field of controller.adaptive.ControllerConfig
                 (J, B, eps_o, eps_c, tau_max, lambda_d_ini, es_enabled, ...)
    [runtime]    step_deadline_s, startup_timeout_s, actuation_delay_steps (0|1), realtime,
                 grant_window (1 = grant k+1 once step k is checked; W: up to W steps ahead),
                 report_every (B: the plant reports steps to the orchestrator in batches of
                 <= B steps; 1 <= B <= grant_window; default min(8, grant_window)),
                 pin_cpus = "auto" (default: participants that `smcspo run` starts on this
                 machine each claim a CPU no other participant here holds, when this
                 process may use >= 2 and the run is not realtime; orchestrator/runtime/cpus.py)
                 | "off" | [plant, controller],
                 transport = "queued" (default) | "lowlatency" (Zenoh's unicast transport)
    [launcher]   template (e.g. "ssh {host} {command}"), [launcher.hosts] plant, controller
    [recording]  enabled, path
    [imperfections]  sensor and drive effects of a real arm on either plant (all off by
                 default; plant.imperfections): q_noise_std (rad, per joint or one number),
                 encoder_counts_per_rev, torque_rate_limit (N m/s), seed
    [[faults]]   timed faults at the plant participant (orchestrator/runtime/faults.py):
                 signal = "q"|"qd"|"tau", joint = 1-based | "all", kind = "bias"|"scale"|
                 "override"|"stuck"|"noise"|"dropout", value, t_start, t_end (s), seed
    [security]   dir (secure mode, as ``--secure DIR``: the directory ``smcspo secure init``
                 made; relative to the scenario file's folder, else to the working directory)

Unknown keys are rejected with a close-match suggestion; every error is a
:class:`~common.errors.ScenarioError` naming the file, the key and the
reason, raised before anything starts. Command-line overrides
(``--plant``, ``--robot``, ``--duration``, ``--dt``, ``--set table.key=value``)
are applied to the raw tables before validation, so they are checked the same way;
an error about a key a flag set names that flag (``--duration -3.0: time.duration:
...``) instead of the file. The physics options of ``[plant]`` and its sub-tables are
checked against the rule table ``_PLANT_RULES``; what only the plant's model can check
(PyBullet's damping stable at ``dt``) :func:`check_plant_builds` checks by building it.
"""

from __future__ import annotations

import copy
import difflib
import math
import sys
import tomllib
from pathlib import Path

import numpy as np

from smcspo.common.errors import ParameterError, PlantError, ScenarioError, SmcspoError
from smcspo.orchestrator.runtime.scenario_model import (_FMU_MAPPING_KEYS, REPO_ROOT, SCENARIO_DIR, SCHEMA, Scenario,
                                                 scenario_path)


def _check_keys(where: str, table: dict, schema, prefix: str) -> None:
    allowed = schema if isinstance(schema, (tuple, list)) else tuple(schema)
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if key not in allowed:
            hint = difflib.get_close_matches(key, allowed, n=1)
            raise ScenarioError(f"{where}: unknown key {dotted!r}"
                                + (f"; did you mean '{prefix}{hint[0]}'?" if hint
                                   else f"; allowed in [{prefix.rstrip('.')}]: {', '.join(allowed)}"))
        sub = schema.get(key) if isinstance(schema, dict) else None
        if isinstance(sub, (tuple, list, dict)):
            if not isinstance(value, dict):
                raise ScenarioError(f"{where}: {dotted!r} must be a table")
            _check_keys(where, value, sub, f"{dotted}.")


def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string


def apply_override(raw: dict, assignment: str, where: str) -> None:
    """Apply ``table.key=value`` (value in TOML syntax; a bare word is a string) to ``raw``."""
    path, sep, value = assignment.partition("=")
    path = path.strip()
    if not sep or not path or "." not in path:
        raise ScenarioError(f"{where}: override {assignment!r} must look like table.key=value "
                            f"(e.g. controller.eps_o=0.1)")
    *tables, key = path.split(".")
    node = raw
    for t in tables:
        node = node.setdefault(t, {})
        if not isinstance(node, dict):
            raise ScenarioError(f"{where}: override {assignment!r}: {t!r} is not a table")
    if tables == ["robot"] and key in _ROBOT_KEYS:  # robot.name and robot.urdf replace each other
        for other in _ROBOT_KEYS:
            node.pop(other, None)
    node[key] = _parse_value(value.strip())


#: The two ways of naming the robot ([robot] name = registry name, urdf = file); exclusive.
_ROBOT_KEYS = ("name", "urdf")


class _Reader:
    """Typed access to one raw table with file/key-naming errors."""

    def __init__(self, where: str, raw: dict, table: str):
        self.where, self.table = where, table
        self.d = raw.get(table, {})

    def err(self, key: str, reason: str) -> ScenarioError:
        return ScenarioError(f"{self.where}: {self.table}.{key}: {reason}")

    def get(self, key, default=None):
        return self.d.get(key, default)

    def number(self, key, default, *, positive=False, minimum=None):
        v = self.d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.err(key, f"must be a finite number, got {v!r}")
        if positive and v <= 0:
            raise self.err(key, f"must be > 0, got {v!r}")
        if minimum is not None and v < minimum:
            raise self.err(key, f"must be >= {minimum}, got {v!r}")
        return float(v)

    def choice(self, key, default, choices):
        v = self.d.get(key, default)
        if v not in choices:
            hint = difflib.get_close_matches(str(v), [str(c) for c in choices], n=1)
            raise self.err(key, f"must be one of {list(choices)}, got {v!r}"
                           + (f"; did you mean {hint[0]!r}?" if hint else ""))
        return v

    def boolean(self, key, default):
        v = self.d.get(key, default)
        if not isinstance(v, bool):
            raise self.err(key, f"must be true or false, got {v!r}")
        return v

    def vector(self, key, n, *, scale=1.0):
        v = self.d[key]
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            v = [v] * n
        if not isinstance(v, list) or len(v) != n or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
            raise self.err(key, f"must be {n} finite numbers (one per joint), got {v!r}")
        return tuple(float(x) * scale for x in v)


def _resolve_path(text: str, base: Path) -> Path:
    p = Path(text)
    if p.is_absolute():
        return p
    for root in (base, REPO_ROOT, Path.cwd()):
        if (root / p).is_file():
            return (root / p).resolve()
    return (base / p).resolve()


def load_scenario(name_or_path: str | None = None, overrides: list[str] | tuple[str, ...] = ()) -> Scenario:
    """Read, override and validate a scenario; raise ScenarioError naming file, key and reason."""
    path = scenario_path(name_or_path)
    where = str(path)
    try:
        text = path.read_text()
        raw = tomllib.loads(text)
    except OSError as exc:
        raise ScenarioError(f"{where}: cannot read: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: not valid TOML: {exc}") from exc
    raw = copy.deepcopy(raw)
    for o in overrides:
        apply_override(raw, o, _flag_of(o))
    try:
        return parse_scenario(raw, where, text, tuple(overrides), base=path.parent)
    except ScenarioError as exc:
        raise _blame_flag(exc, where, overrides) from exc


class FlagOverride(str):
    """A ``table.key=value`` override set by a command-line flag; ``flag`` is that flag as typed
    (``--duration -3.0``), so that an error about its key names the flag, not the scenario file."""

    flag: str | None

    def __new__(cls, text: str, flag: str | None = None):
        obj = super().__new__(cls, text)
        obj.flag = flag
        return obj


def _flag_of(override: str) -> str:
    """How the user gave ``override``: its flag, or ``--set table.key=value``."""
    return getattr(override, "flag", None) or f"--set {override}"


def _blame_flag(exc: ScenarioError, where: str, overrides) -> ScenarioError:
    """``exc`` with the flag that set the key it names in place of the file ``where``.

    Messages of :func:`parse_scenario` read ``WHERE: table.key: reason`` (or ``WHERE:
    [controller]: key reason`` for the controller's own checks); when an override set that
    key, the last one that did is named instead of the file."""
    import re

    msg, prefix = str(exc), f"{where}: "
    if not overrides or not msg.startswith(prefix):
        return exc
    rest = msg[len(prefix):]
    m = (re.match(r"\[(\w+)\]: (\w+)\b", rest) or re.match(r"([\w.]+): ", rest)
         or re.match(r"unknown key '([\w.]+)'", rest))
    if m is None:
        return exc
    key = f"{m.group(1)}.{m.group(2)}" if m.lastindex == 2 else m.group(1)
    for o in reversed(tuple(overrides)):
        if o.partition("=")[0].strip() == key:
            return ScenarioError(f"{_flag_of(o)}: {rest}")
    return exc


def parse_scenario(raw: dict, where: str, text: str = "", overrides: tuple[str, ...] = (),
                   base: Path | None = None) -> Scenario:
    base = base or Path.cwd()
    _check_keys(where, raw, SCHEMA, "")

    sc = _Reader(where, raw, "scenario")
    name = sc.get("name", Path(where).stem)
    if not isinstance(name, str) or not name or any(c in name for c in "/\\ "):
        raise sc.err("name", f"must be a non-empty word usable in a file name, got {name!r}")

    rb = _Reader(where, raw, "robot")
    pl = _Reader(where, raw, "plant")
    plant_kind = pl.choice("kind", "pybullet", ("pybullet", "fmu", "mujoco", "fake"))
    fmu = dict(pl.get("fmu", {}))
    pyb = dict(pl.get("pybullet", {}))
    user_fmu = plant_kind == "fmu" and "path" in fmu and any(k in fmu for k in _FMU_MAPPING_KEYS)
    # [plant] armature (reflected rotor inertia, kg m^2 per joint) is a property of
    # the arm, so it applies to whichever plant runs: PyBullet adds it exactly
    # (PyBulletOptions.armature), our FMU natively (its armature parameters).
    # "robot" for [plant] armature or viscous: the robot's geared model
    # (plant.robots.RobotInfo.armature / .viscous), so one scenario serves every robot.
    geared = False

    robot_sha = ""
    if "urdf" in rb.d:
        # any serial revolute arm from its URDF (plant.robots.get_robot): the scenario's
        # robot is the file's absolute path, its content hash part of the scenario's hash
        if "name" in rb.d:
            raise rb.err("urdf", "give [robot] name (a registry robot) or urdf (a file), not both")
        if plant_kind == "fake":
            raise rb.err("urdf", 'a fake plant takes robot.name = "fakeN", not a URDF')
        spec = rb.d["urdf"]
        if not isinstance(spec, str) or not spec:
            raise rb.err("urdf", f"must be the path of a URDF file (a string), got {spec!r}")
        from smcspo.plant.robots import PYBULLET_DATA_PREFIX, get_robot, is_urdf_spec, resolve_urdf
        if not is_urdf_spec(spec):
            raise rb.err("urdf", f"must name a .urdf file (or pybullet_data:REL.urdf), got {spec!r}")
        try:
            path = resolve_urdf(spec, base)
            urdf_info = get_robot(str(path))
        except PlantError as exc:
            raise rb.err("urdf", str(exc)) from None
        # pybullet_data:REL stays as written: each host finds its own PyBullet's copy
        robot_key = spec if spec.startswith(PYBULLET_DATA_PREFIX) else str(path)
        robot_sha = urdf_info.urdf_sha256
    elif plant_kind != "fake":
        try:
            robot_key = rb.choice("name", "kuka_iiwa", ("kuka_iiwa", "indy7"))
        except ScenarioError as exc:
            raise ScenarioError(f"{exc} (or any serial arm's URDF: robot.urdf = \"PATH.urdf\", "
                                f"--robot PATH.urdf)") from None

    def _geared(key: str):
        if plant_kind == "fake":
            raise pl.err(key, '"robot" needs a registry robot (kuka_iiwa, indy7) or a URDF arm, not a fake plant')
        from smcspo.plant.robots import get_robot as _get
        return [float(x) for x in getattr(_get(robot_key), key)]

    # your own FMU (plant.fmu.path with its variable mapping) is its own model of the arm: the
    # arm properties of [plant] describe the arm PyBullet and our arm FMU simulate, and do not
    # reach it (a shipped scenario's geared model stays with those plants); set by a flag, a
    # property that would change something is refused, naming where your FMU takes it instead
    if user_fmu:
        _check_user_fmu_options(where, raw.get("plant", {}), fmu, overrides)
        _check_fmu_mapping(where, fmu)  # its shape first: the number of joints comes from it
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
    mjc = _mujoco_options(where, raw, pyb)
    limits = None  # the robot's joint position limits (rad), where the plant is ours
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
    n = len(joint_names)
    gravity = pl.number("gravity", 9.81)
    if plant_kind == "fmu" and "path" in fmu:
        fp = _resolve_path(str(fmu["path"]), base)
        if not fp.is_file():
            raise ScenarioError(f"{where}: plant.fmu.path: FMU {fp} does not exist")
        fmu["path"] = str(fp)

    tm = _Reader(where, raw, "time")
    dt = tm.number("dt", 0.002, positive=True)
    duration = tm.number("duration", 6.0, positive=True)
    if round(duration / dt) < 1:
        raise tm.err("duration", f"{duration} s is shorter than one step of dt = {dt} s")

    ini = _Reader(where, raw, "initial")
    if "q0" in ini.d and "q0_deg" in ini.d:
        raise ini.err("q0", "give q0 (rad) or q0_deg, not both")
    if "q0" in ini.d:
        q0 = ini.vector("q0", n)
    elif "q0_deg" in ini.d:
        q0 = ini.vector("q0_deg", n, scale=math.pi / 180.0)
    else:
        if len(q_initial) != n:  # your FMU has another number of joints than the robot
            raise ini.err("q0", f"your FMU (plant.fmu.path) has {n} joints, the robot {robot!r} whose q_initial "
                                f"is the default has {len(q_initial)}: set initial.q0 (rad) or initial.q0_deg, "
                                f"{n} values")
        q0 = tuple(float(x) for x in q_initial)
    if user_fmu:
        for key, bad in (("lower", lambda q, b: q < b), ("upper", lambda q, b: q > b)):
            bound = fmu.get(key)
            if isinstance(bound, (int, float)) and not isinstance(bound, bool):
                bound = [bound] * n
            if isinstance(bound, list) and len(bound) == n and all(_is_number(b) for b in bound):
                out = [i for i, (q, b) in enumerate(zip(q0, bound)) if bad(q, b)]
                if out:
                    raise ini.err("q0" if "q0" in ini.d or "q0_deg" not in ini.d else "q0_deg",
                                  f"joints {[joint_names[i] for i in out]} start outside plant.fmu.{key} "
                                  f"({[bound[i] for i in out]} rad): q0 = {list(q0)} rad")
    if limits is not None and not user_fmu and len(limits[0]) == n:
        out = [i for i in range(n) if not limits[0][i] <= q0[i] <= limits[1][i]]
        if out:  # both plants refuse such a start at reset: say so now, naming the key
            key = "q0_deg" if "q0_deg" in ini.d else "q0"
            deg = lambda x: round(math.degrees(float(x)), 4)  # noqa: E731
            raise ini.err(key, f"joints {[joint_names[i] for i in out]} start outside their position limits: "
                               f"q0 = {[deg(q0[i]) for i in out]} deg, limits "
                               f"{[(deg(limits[0][i]), deg(limits[1][i])) for i in out]} deg")
    qd0 = ini.vector("qd0", n) if "qd0" in ini.d else (0.0,) * n

    tr = _Reader(where, raw, "trajectory")
    traj_kind = tr.choice("kind", "cubic", ("cubic", "hold", "cycles"))
    t_hold = tr.number("t_hold", 1.0, minimum=0.0)
    t_move = tr.number("t_move", 5.0, positive=True)
    cycles = tr.get("cycles", 1)
    if "cycles" in tr.d and traj_kind != "cycles":
        raise tr.err("cycles", f'applies to kind = "cycles" only (kind is {traj_kind!r})')
    if isinstance(cycles, bool) or not isinstance(cycles, int) or cycles < 1:
        raise tr.err("cycles", f"must be an integer >= 1 (number of move-and-return cycles), got {cycles!r}")
    goals = [k for k in ("q_goal", "q_goal_deg", "goal_offset_deg") if k in tr.d]
    if len(goals) > 1:
        raise tr.err(goals[1], f"give only one of q_goal, q_goal_deg, goal_offset_deg (got {goals})")
    if not goals:
        q_goal = q0
    elif goals[0] == "q_goal" and tr.d["q_goal"] == "robot":
        # the robot's default move (plant.robots.RobotInfo.q_goal), so one
        # scenario serves every robot: `--robot indy7` is a flag, not a file
        if robot_goal is None:
            raise tr.err("q_goal", '"robot" needs a registry robot (kuka_iiwa, indy7) or a URDF arm, not a fake plant')
        if len(robot_goal) != n:
            raise tr.err("q_goal", f'"robot" is the goal of {robot!r} ({len(robot_goal)} joints), your FMU '
                                   f"(plant.fmu.path) has {n}: set trajectory.q_goal, q_goal_deg or "
                                   f"goal_offset_deg, {n} values")
        q_goal = robot_goal
    elif goals[0] == "q_goal":
        q_goal = tr.vector("q_goal", n)
    elif goals[0] == "q_goal_deg":
        q_goal = tr.vector("q_goal_deg", n, scale=math.pi / 180.0)
    else:
        off = tr.vector("goal_offset_deg", n, scale=math.pi / 180.0)
        q_goal = tuple(a + b for a, b in zip(q0, off))

    ct = _Reader(where, raw, "controller")
    controller = {k: v for k, v in ct.d.items()
                  if k not in ("implementation", "fmu_path", "identified", "identified_table")}
    implementation = ct.choice("implementation", "python", ("python", "fmu"))
    if implementation == "fmu" and plant_kind == "fake":
        raise ct.err("implementation", '"fmu" needs a real plant (plant.kind "pybullet" or "fmu"), not "fake"')
    controller_fmu_path = None
    if "fmu_path" in ct.d:
        if implementation != "fmu":
            raise ct.err("fmu_path", 'applies to implementation = "fmu" only')
        cp = _resolve_path(str(ct.d["fmu_path"]), base)
        if not cp.is_file():
            raise ct.err("fmu_path", f"controller FMU {cp} does not exist")
        controller_fmu_path = str(cp)
    identified_path = None
    table = ct.choice("identified_table", "controller", ("controller", "recommended"))
    if "identified_table" in ct.d and "identified" not in ct.d:
        raise ct.err("identified_table", "needs identified = FILE")
    if "identified" in ct.d:
        if ct.d["identified"] == "auto":
            # the committed identification of this robot on PyBullet (our arm FMU is
            # the same rigid-body model: plant/robots/identified/)
            # (a URDF arm's: identified on first use and cached, plant.identify.ensure_identified)
            from smcspo.plant.identify import ensure_identified
            try:
                ip = ensure_identified(robot, geared, log=lambda line: print(line, file=sys.stderr))
            except SmcspoError as exc:
                raise ct.err("identified", f"identifying {robot}: {exc}") from None
        else:
            ip = _resolve_path(str(ct.d["identified"]), base)
        identified_path = str(ip)
        try:
            ident = tomllib.loads(ip.read_text())
        except OSError as exc:
            raise ct.err("identified", f"cannot read {ip}: {exc.strerror or exc} "
                                       f"(run `smcspo identify` or give J and B)") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ct.err("identified", f"{ip} is not valid TOML: {exc}") from exc
        idc = ident.get(table, {})
        for k in ("J", "B"):
            if k not in idc:
                raise ct.err("identified", f"{ip} has no [{table}] {k}")
            controller.setdefault(k, idc[k])
        if table == "recommended":  # the closed-loop settings found stable with these J, B
            for k in ("eps_o", "eps_c", "lambda_d_ini"):
                if k in idc:
                    controller.setdefault(k, idc[k])
        names = ident.get("identification", {}).get("joint_names")
        if names is not None and tuple(names) != joint_names:
            raise ct.err("identified", f"{ip} was identified for joints {names}, the plant has {list(joint_names)}")
    if controller.get("es_update") == "cycle" and traj_kind == "cycles":
        # the cycle-synchronous seeker's cycles are the reference's: one sample more or less
        # and each cycle's cost would mix two phases of the task
        from smcspo.controller.trajectory import cycle_period
        for key, seconds in (("cycle_samples", cycle_period(t_move, t_hold)), ("cycle_offset", t_hold)):
            steps = round(seconds / dt)
            if abs(steps * dt - seconds) > 1e-9 * max(1.0, seconds):
                raise tr.err("t_hold" if key == "cycle_offset" else "t_move",
                             f"es_update = \"cycle\" needs the cycle ({key}: {seconds} s) to be a whole "
                             f"number of steps of dt = {dt} s")
            controller.setdefault(key, int(steps))
    if "J" not in controller:
        raise ct.err("J", "is required (decoupled inertia per joint, kg m^2): give J and B or identified = FILE")
    limit = fmu.get("effort_limit") if user_fmu else None
    if isinstance(limit, (int, float)) and not isinstance(limit, bool):
        limit = [limit] * n
    if isinstance(limit, list) and len(limit) == n and all(_is_number(x) for x in limit):
        effort = np.asarray(limit, dtype=float)  # your FMU's torque limits: the controller's default
    elif "tau_max" not in controller and len(effort) != n:
        raise ct.err("tau_max", f"the robot {robot!r}'s effort limits ({len(effort)} joints) do not fit your "
                                f"FMU's {n} joints: set controller.tau_max (N m) or plant.fmu.effort_limit")
    controller.setdefault("tau_max", [float(x) for x in effort])
    if plant_kind == "fake":
        controller.setdefault("B", 0.1)
    try:
        from smcspo.controller.adaptive import ControllerConfig
        ControllerConfig.from_mapping(controller, dt=dt, n_joints=n)
    except ParameterError as exc:
        raise ScenarioError(f"{where}: [controller]: {exc}") from exc
    except ImportError:  # pragma: no cover - the controller package is part of the project
        pass

    rt = _Reader(where, raw, "runtime")
    deadline = rt.number("step_deadline_s", 5.0, positive=True)
    startup = rt.number("startup_timeout_s", 60.0, positive=True)
    delay = rt.get("actuation_delay_steps", 0)
    if delay not in (0, 1) or isinstance(delay, bool):
        raise rt.err("actuation_delay_steps", f"must be 0 or 1, got {delay!r}")
    realtime = rt.boolean("realtime", False)
    window = rt.get("grant_window", 1)
    if isinstance(window, bool) or not isinstance(window, int) or not 1 <= window <= 1024:
        raise rt.err("grant_window", f"must be an integer in 1..1024, got {window!r}")
    report_every = rt.get("report_every", min(8, window))
    if isinstance(report_every, bool) or not isinstance(report_every, int) or not 1 <= report_every <= window:
        raise rt.err("report_every", f"must be an integer in 1..grant_window ({window}), got {report_every!r}")
    from smcspo.orchestrator.runtime.zenoh_transport import DEFAULT_TRANSPORT, TRANSPORTS
    transport = rt.get("transport", DEFAULT_TRANSPORT)
    if transport not in TRANSPORTS:
        raise rt.err("transport", f"must be one of {', '.join(map(repr, TRANSPORTS))} (Zenoh's unicast transport, "
                                  f"the same for every process of the run), got {transport!r}")
    pin = rt.get("pin_cpus", "auto")
    if isinstance(pin, list) and len(pin) == 2 and all(
            isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in pin):
        pin = (int(pin[0]), int(pin[1]))
    elif pin not in ("auto", "off"):
        raise rt.err("pin_cpus", f'must be "auto", "off" or [plant_cpu, controller_cpu] (CPU numbers >= 0), '
                                 f"got {pin!r}")

    la = _Reader(where, raw, "launcher")
    template = la.get("template", "{command}")
    if not isinstance(template, str) or "{command}" not in template:
        raise la.err("template", f"must be a string containing {{command}}, got {template!r}")
    hosts = dict(la.get("hosts", {}))
    for role, host in hosts.items():
        if not isinstance(host, str) or not host.strip():
            raise ScenarioError(f"{where}: launcher.hosts.{role}: must be a host name (a non-empty string), "
                                f"got {host!r}")
    if "{host}" in template and not hosts:
        raise la.err("hosts", "the template uses {host}: give [launcher.hosts] plant = ..., controller = ...")

    rec = _Reader(where, raw, "recording")
    rec_enabled = rec.boolean("enabled", True)
    rec_path = rec.get("path")
    if rec_path is not None and (not isinstance(rec_path, str) or not rec_path.strip()):
        raise rec.err("path", f"must be a file path string, got {rec_path!r}")

    se = _Reader(where, raw, "security")
    security_dir = se.get("dir")
    if security_dir is not None:
        if not isinstance(security_dir, str) or not security_dir:
            raise se.err("dir", f"must be the directory `smcspo secure init` made, got {security_dir!r}")
        p = Path(security_dir).expanduser()
        security_dir = str(p if p.is_absolute() else (base / p if (base / p).is_dir() else Path.cwd() / p).resolve())
        if not Path(security_dir).is_dir():
            raise se.err("dir", f"{security_dir} is missing (not a directory): make it with `smcspo secure init DIR` "
                                f"(or drop [security] dir)")

    _check_plant_options(where, pyb, fmu, n, shared=set(raw.get("plant", {})))
    if plant_kind == "fmu" and "path" in fmu:
        _check_fmu_file(where, fmu)

    imperfections = _parse_imperfections(where, raw, n)
    from smcspo.orchestrator.runtime.faults import parse_faults
    faults = parse_faults(raw.get("faults"), n, where)

    desc = sc.get("description", "")
    return Scenario(
        name=name, description=str(desc), robot=robot, plant_kind=plant_kind, gravity=gravity,
        pybullet_options=pyb, fmu_options=fmu, dt=dt, duration=duration, q0=q0, qd0=qd0,
        trajectory_kind=traj_kind, t_hold=t_hold, t_move=t_move, q_goal=q_goal, cycles=int(cycles),
        controller=controller, identified_path=identified_path, step_deadline_s=deadline,
        startup_timeout_s=startup, actuation_delay_steps=int(delay), realtime=realtime, grant_window=window,
        report_every=report_every, pin_cpus=pin, controller_implementation=implementation,
        launcher_template=template, launcher_hosts=hosts, recording_enabled=rec_enabled,
        recording_path=rec_path, joint_names=joint_names, source=where, text=text,
        overrides=tuple(overrides), controller_fmu_path=controller_fmu_path,
        imperfections=imperfections, faults=faults, security_dir=security_dir, robot_sha256=robot_sha,
        mujoco_options=mjc, zenoh_transport=transport)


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
    if "integrator" in mj.d:
        from smcspo.plant.mujoco_plant import INTEGRATORS  # pure constants; mujoco itself is imported on build
        out["integrator"] = mj.choice("integrator", None, INTEGRATORS)
    if "n_substeps" in mj.d:
        reason = _integer_rule(1)(mj.d["n_substeps"], 0)
        if reason is not None:
            raise ScenarioError(f"{where}: plant.mujoco.n_substeps: {reason}, got {mj.d['n_substeps']!r}")
        out["n_substeps"] = mj.d["n_substeps"]
    return out


def _parse_imperfections(where: str, raw: dict, n: int):
    """``[imperfections]`` as a plant.imperfections.Imperfections (None when absent or all off)."""
    if "imperfections" not in raw:
        return None
    from smcspo.plant.imperfections import Imperfections

    im = _Reader(where, raw, "imperfections")
    vectors = {}
    for key, unit in (("q_noise_std", "rad"), ("encoder_counts_per_rev", "counts per revolution"),
                      ("torque_rate_limit", "N m/s")):
        if key in im.d:
            v = im.vector(key, n)
            if key == "encoder_counts_per_rev":
                if any(x < 1 or x != int(x) for x in v):
                    raise im.err(key, f"must be whole numbers >= 1 ({unit}; leave the key out for an ideal "
                                      f"sensor), got {im.d[key]!r}")
            elif any(x < 0 for x in v):
                raise im.err(key, f"must be >= 0 ({unit}; 0 = off), got {list(v)}")
            vectors[key] = v
    seed = im.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise im.err("seed", f"must be an integer >= 0, got {seed!r}")
    imp = Imperfections(seed=seed, **vectors)
    return imp if imp.active else None


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(x) -> bool:
    return _is_number(x) and math.isfinite(x)


def _per_joint_rule(positive: bool = False, unit: str = ""):
    """A rule: one finite number >= 0 (> 0 with ``positive``) or ``n`` of them."""
    rule = "> 0" if positive else ">= 0"

    def check(v, n):
        values = v if isinstance(v, list) else [v]
        if (isinstance(v, list) and len(v) != n) or not values or not all(
                _finite(x) and (x > 0 if positive else x >= 0) for x in values):
            return f"must be a finite number {rule} or {n} of them (one per joint{', ' + unit if unit else ''})"
        return None
    return check


def _number_rule(rule: str, unit: str):
    """A rule: one finite number ``> 0`` or ``>= 0``."""
    def check(v, n):
        if not _finite(v) or not (v > 0 if rule == "> 0" else v >= 0):
            return f"must be a finite number {rule}" + (f" ({unit})" if unit else "")
        return None
    return check


def _integer_rule(minimum: int):
    def check(v, n):
        if not isinstance(v, int) or isinstance(v, bool) or v < minimum:
            return f"must be an integer >= {minimum}"
        return None
    return check


def _vector3(v, n):
    if not (isinstance(v, list) and len(v) == 3 and all(_finite(x) for x in v)):
        return "must be 3 finite numbers (m, in the last link's frame)"
    return None


def _boolean(v, n):
    return None if isinstance(v, bool) else "must be true or false"


def _joint_damping(v, n):
    if v in ("none", "urdf"):
        return None
    if isinstance(v, str):
        return f'must be "none", "urdf", a finite number >= 0 or {n} of them (N m s/rad)'
    return _per_joint_rule()(v, n)


#: Every physics option of [plant], [plant.pybullet] and [plant.fmu]: key -> rule (value, n joints)
#: -> the reason it is refused, or None. Checked here, before anything starts, not inside the plant.
_PLANT_RULES = {
    "armature": _per_joint_rule(unit="kg m^2"),
    "viscous": _per_joint_rule(unit="N m s/rad"),
    "coulomb": _per_joint_rule(unit="N m"),
    "coulomb_velocity_scale": _number_rule("> 0", "rad/s"),
    "payload_mass": _number_rule(">= 0", "kg"),
    "payload_offset": _vector3,
    "payload_t_attach": _number_rule(">= 0", "s"),
    "enforce_limits": _boolean,
    "link_damping": _number_rule(">= 0", ""),
    "joint_damping": _joint_damping,
    "num_solver_iterations": _integer_rule(1),
    "num_substeps": _integer_rule(0),
    "n_substeps": _integer_rule(1),
    "friction_scale_after": _number_rule(">= 0", "x"),
    "friction_t_change": _number_rule(">= 0", "s"),
}


def _check_plant_options(where: str, pyb: dict, fmu: dict, n: int, shared: set) -> None:
    """Every physics option of [plant.pybullet] and [plant.fmu] against :data:`_PLANT_RULES` (NaN,
    inf, a negative damping or a string fail here, before anything starts). A key given in
    [plant] (``shared``: copied into both tables) is named ``plant.KEY``, else ``plant.TABLE.KEY``."""
    for table, opts in (("plant.pybullet", pyb), ("plant.fmu", fmu)):
        for key, value in opts.items():
            rule = _PLANT_RULES.get(key)
            reason = rule(value, n) if rule is not None else None
            if reason is not None:
                name = f"plant.{key}" if key in shared else f"{table}.{key}"
                raise ScenarioError(f"{where}: {name}: {reason}, got {value!r}")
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


def close_controller(controller) -> None:
    """Release a controller built by :meth:`Scenario.build_controller` (the FMU's instance)."""
    close = getattr(controller, "close", None)
    if close is not None:
        close()


def scenario_overrides_from_args(args) -> list[str]:
    """``table.key=value`` strings from the common flags (``--plant``, ``--robot``, ``--duration``,
    ``--dt``, ``--realtime``, ``--delay``, ``--deadline``, ``--set``), each a :class:`FlagOverride`
    naming its flag (what an error about that key names)."""
    out: list[str] = []
    if getattr(args, "plant", None):
        out.append(FlagOverride(f'plant.kind="{args.plant}"', f"--plant {args.plant}"))
    if getattr(args, "robot", None):
        from smcspo.plant.robots import PYBULLET_DATA_PREFIX, is_urdf_spec  # pure, light
        if is_urdf_spec(args.robot):
            spec = args.robot if args.robot.startswith(PYBULLET_DATA_PREFIX) else str(Path(args.robot).resolve())
            out.append(FlagOverride(f"robot.urdf={_toml_string(spec)}", f"--robot {args.robot}"))
        else:
            out.append(FlagOverride(f'robot.name="{args.robot}"', f"--robot {args.robot}"))
    if getattr(args, "duration", None) is not None:
        out.append(FlagOverride(f"time.duration={args.duration!r}", f"--duration {args.duration!r}"))
    if getattr(args, "dt", None) is not None:
        out.append(FlagOverride(f"time.dt={args.dt!r}", f"--dt {args.dt!r}"))
    if getattr(args, "realtime", False):
        out.append(FlagOverride("runtime.realtime=true", "--realtime"))
    if getattr(args, "delay", None) is not None:
        out.append(FlagOverride(f"runtime.actuation_delay_steps={args.delay}", f"--delay {args.delay}"))
    if getattr(args, "deadline", None) is not None:
        out.append(FlagOverride(f"runtime.step_deadline_s={args.deadline!r}", f"--deadline {args.deadline!r}"))
    if getattr(args, "controller", None) in ("python", "fmu"):
        out.append(FlagOverride(f'controller.implementation="{args.controller}"', f"--controller {args.controller}"))
    out.extend(getattr(args, "set", None) or [])
    return out


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def add_scenario_arguments(parser, positional: bool = True) -> None:
    """The scenario argument and override flags shared by run/controller/plant/orchestrate."""
    if positional:
        parser.add_argument("scenario", nargs="?", default="default",
                            help="scenario name (shipped) or TOML file (default: default)")
    else:
        parser.add_argument("--scenario", default="default", help="scenario name or TOML file")
    parser.add_argument("--plant", choices=("pybullet", "fmu", "mujoco", "fake"), help="override plant.kind")
    parser.add_argument("--robot", metavar="NAME|PATH.urdf",
                        help="override the robot: a registry name (robot.name: kuka_iiwa, indy7) or any serial "
                             "revolute arm's URDF (robot.urdf: a path ending in .urdf, or pybullet_data:REL)")
    parser.add_argument("--duration", type=float, help="override time.duration, s")
    parser.add_argument("--dt", type=float, help="override time.dt, s")
    parser.add_argument("--delay", type=int, choices=(0, 1), help="override runtime.actuation_delay_steps")
    parser.add_argument("--deadline", type=float, help="override runtime.step_deadline_s, s")
    parser.add_argument("--controller", choices=("python", "fmu"),
                        help="override controller.implementation (python: AdaptiveController, fmu: the C FMU)")
    parser.add_argument("--set", action="append", metavar="TABLE.KEY=VALUE",
                        help="override any scenario key (TOML value), repeatable")


def check_scenario_runs(scn: Scenario) -> None:
    """Build the controller config once so a bad controller table fails before any process starts."""
    try:
        scn.controller_config()
    except SmcspoError as exc:
        raise ScenarioError(f"{scn.source}: [controller]: {exc}") from exc


def check_plant_builds(scn: Scenario) -> None:
    """Build the scenario's plant and reset it at ``q0``, then close it: the checks only the
    model can make (PyBullet's explicit joint damping and friction steps stable at this ``dt``,
    a user FMU that instantiates) fail here, before any process starts, as a ScenarioError
    naming the scenario key (``options.joint_damping`` of the plant is ``plant.pybullet.joint_damping``,
    or the flag that set it). For ``smcspo run`` on this machine (about 0.2 s for PyBullet); a
    plant started on another host is that host's to check."""
    import re

    try:
        raw_plant = tomllib.loads(scn.text).get("plant", {}) if scn.text else {}
    except tomllib.TOMLDecodeError:
        raw_plant = {}
    shared = set(raw_plant) | {o.partition("=")[0].strip()[len("plant."):] for o in scn.overrides
                               if o.partition("=")[0].strip().count(".") == 1
                               and o.startswith("plant.")}

    def named(message: str) -> str:
        table = "plant.pybullet" if scn.plant_kind == "pybullet" else "plant.fmu"
        m = re.match(r"options\.(\w+)", message)
        key = (f"plant.{m.group(1)}" if m.group(1) in shared else f"{table}.{m.group(1)}") if m else "plant"
        return f"{scn.source}: {key}: {message}"

    try:
        plant = scn.build_plant()
    except SmcspoError as exc:
        raise _blame_flag(ScenarioError(named(str(exc))), scn.source, scn.overrides) from exc
    try:
        plant.reset(np.asarray(scn.q0, dtype=float), np.asarray(scn.qd0, dtype=float))
    except SmcspoError as exc:
        raise _blame_flag(ScenarioError(f"{scn.source}: initial.q0: {exc}"), scn.source, scn.overrides) from exc
    finally:
        plant.close()


#: The model's names, for callers of this module (a Scenario and where scenario files live).
__all__ = ["Scenario", "SCHEMA", "SCENARIO_DIR", "REPO_ROOT", "scenario_path", "load_scenario", "parse_scenario",
           "apply_override", "close_controller", "scenario_overrides_from_args", "add_scenario_arguments",
           "check_scenario_runs", "check_plant_builds"]
