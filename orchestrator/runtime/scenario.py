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
...``) instead of the file.

Where each kind of rule lives:

- a key's own rule (its type, bounds, integer or whole numbers, allowed words, one number per
  joint, a non-blank string): data in the key table :data:`.scenario_keys.KEYS`, checked by the
  one checker :func:`.scenario_check.check` (through :class:`.scenario_tables._Reader` and
  :func:`.scenario_plant._check_plant_options`) and carried by the JSON Schema and docs/scenarios.md;
- the rule of a controller key that is a field of ``ControllerConfig``: data in the controller's own
  table ``controller.config.RULES`` (which ``KEYS`` reads), checked by ``ControllerConfig`` when
  :func:`_parse_controller` builds it (``WHERE: [controller]: KEY must be ...``); the rules between
  its fields are listed in ``ControllerConfig``'s docstring; your FMU's variable mapping:
  ``plant.fmu_plant.FmuMapping``; ``[[faults]]``: :mod:`.faults`;
- what only the plant's model can check (PyBullet's damping stable at ``dt``, a user FMU that
  instantiates): :func:`check_plant_builds`, by building it;
- the cross-key rules, written by hand in the table parsers (this module and :mod:`.scenario_plant`):

  - ``[robot]``: ``name`` or ``urdf``, not both; a fake plant takes ``fakeN``, not a URDF; ``name``
    a registry robot unless the plant is fake; ``urdf`` names a ``.urdf`` file that reads;
  - ``[plant]``: an arm property in ``[plant]`` and in ``[plant.pybullet]``/``[plant.fmu]`` (keep
    one); ``"robot"`` needs a registry or URDF robot; ``friction_scale_after`` on PyBullet only;
    ``plant.pybullet.link_damping`` 0 when an armature is set; your FMU (``plant.fmu.path``): the
    file exists and its mapping names its variables, our arm FMU's keys and flags setting arm
    properties refused;
  - ``[time]``: ``duration`` at least one step of ``dt``;
  - ``[initial]``: ``q0`` or ``q0_deg``, not both; ``q0`` inside the position limits (the robot's
    or your FMU's ``lower``/``upper``); the robot's default ``q0`` only for its own joint count;
  - ``[trajectory]``: ``cycles`` with kind ``"cycles"`` only; one of ``q_goal``, ``q_goal_deg``,
    ``goal_offset_deg``; the goal ``"robot"`` needs a registry robot with the plant's joint count;
  - ``[controller]``: ``implementation = "fmu"`` needs a real plant; ``fmu_path`` with
    ``implementation = "fmu"`` only, an existing file; ``identified_table`` needs ``identified``,
    a readable file with ``J``, ``B`` of the plant's joints; ``J`` required; ``es_update = "cycle"``
    needs a cycle of whole steps; the default ``tau_max`` from the robot's limits or your FMU's;
  - ``[runtime]``: ``report_every <= grant_window``;
  - ``[launcher]``: a template using ``{host}`` needs ``[launcher.hosts]``;
  - ``[security]``: ``dir`` an existing directory.

Where the parts live: :mod:`.scenario_model` (:class:`Scenario`, the table schema ``SCHEMA``,
where scenario files live), :mod:`.scenario_tables` (reading raw tables, overrides, the flag
an error names), :mod:`.scenario_plant` (the ``[robot]`` and ``[plant]`` tables and your own FMU's
checks), :mod:`.scenario_flags` (the command-line flags), :mod:`.scenario_keys` (every key's type,
rule, default, unit and meaning), :mod:`.scenario_check` (the one checker of a key's value); this
module reads each table in turn (:func:`parse_scenario`).
"""

from __future__ import annotations

import copy
import math
import sys
import tomllib
from pathlib import Path

import numpy as np

from smcspo.common.errors import ParameterError, ScenarioError, SmcspoError
from smcspo.controller.config import ControllerConfig
from smcspo.orchestrator.runtime.scenario_check import check
from smcspo.orchestrator.runtime.scenario_flags import add_scenario_arguments, scenario_overrides_from_args
from smcspo.orchestrator.runtime.scenario_model import REPO_ROOT, SCENARIO_DIR, SCHEMA, Scenario, scenario_path
from smcspo.orchestrator.runtime.scenario_plant import (_Arm, _check_fmu_file, _check_plant_options, _is_number,
                                                        _parse_plant)
from smcspo.orchestrator.runtime.scenario_tables import (FlagOverride, _blame_flag, _check_keys, _flag_of, _Reader,
                                                         _resolve_path, apply_override)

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


def parse_scenario(raw: dict, where: str, text: str = "", overrides: tuple[str, ...] = (),
                   base: Path | None = None) -> Scenario:
    """Validate the raw tables of a scenario (overrides applied) into a :class:`Scenario`; each
    table is read in turn, those after ``[plant]`` knowing the robot's joints."""
    base = base or Path.cwd()
    _check_keys(where, raw, SCHEMA, "")

    sc = _Reader(where, raw, "scenario")
    name = sc.value("name", Path(where).stem)

    arm = _parse_plant(where, raw, overrides, base)
    dt, duration = _parse_time(where, raw)
    q0, qd0 = _parse_initial(where, raw, arm)
    traj_kind, t_hold, t_move, cycles, q_goal = _parse_trajectory(where, raw, arm, q0)
    controller, implementation, controller_fmu_path, identified_path = _parse_controller(
        where, raw, arm, base, dt, traj_kind, t_hold, t_move)
    rt = _parse_runtime(where, raw)
    template, hosts = _parse_launcher(where, raw)
    rec_enabled, rec_path = _parse_recording(where, raw)
    security_dir = _parse_security(where, raw, base)

    n = arm.n
    _check_plant_options(where, arm.pyb, arm.fmu, n, shared=set(raw.get("plant", {})))
    if arm.plant_kind == "fmu" and "path" in arm.fmu:
        _check_fmu_file(where, arm.fmu)

    imperfections = _parse_imperfections(where, raw, n)
    from smcspo.orchestrator.runtime.faults import parse_faults
    faults = parse_faults(raw.get("faults"), n, where)

    desc = sc.get("description", "")
    return Scenario(
        name=name, description=str(desc), robot=arm.robot, plant_kind=arm.plant_kind, gravity=arm.gravity,
        pybullet_options=arm.pyb, fmu_options=arm.fmu, dt=dt, duration=duration, q0=q0, qd0=qd0,
        trajectory_kind=traj_kind, t_hold=t_hold, t_move=t_move, q_goal=q_goal, cycles=int(cycles),
        controller=controller, identified_path=identified_path, step_deadline_s=rt["deadline"],
        startup_timeout_s=rt["startup"], actuation_delay_steps=int(rt["delay"]), realtime=rt["realtime"],
        grant_window=rt["window"], report_every=rt["report_every"], pin_cpus=rt["pin"],
        controller_implementation=implementation,
        launcher_template=template, launcher_hosts=hosts, recording_enabled=rec_enabled,
        recording_path=rec_path, joint_names=arm.joint_names, source=where, text=text,
        overrides=tuple(overrides), controller_fmu_path=controller_fmu_path,
        imperfections=imperfections, faults=faults, security_dir=security_dir, robot_sha256=arm.robot_sha,
        mujoco_options=arm.mjc, zenoh_transport=rt["transport"])


def _parse_time(where: str, raw: dict) -> tuple[float, float]:
    """``[time]``: ``dt`` and ``duration`` (s), at least one step."""
    tm = _Reader(where, raw, "time")
    dt = tm.number("dt", 0.002)
    duration = tm.number("duration", 6.0)
    if round(duration / dt) < 1:
        raise tm.err("duration", f"{duration} s is shorter than one step of dt = {dt} s")
    return dt, duration


def _parse_initial(where: str, raw: dict, arm: _Arm) -> tuple[tuple, tuple]:
    """``[initial]``: ``q0`` (rad) and ``qd0`` (rad/s), inside the joints' limits."""
    n, fmu, joint_names = arm.n, arm.fmu, arm.joint_names
    ini = _Reader(where, raw, "initial")
    if "q0" in ini.d and "q0_deg" in ini.d:
        raise ini.err("q0", "give q0 (rad) or q0_deg, not both")
    if "q0" in ini.d:
        q0 = ini.vector("q0", n)
    elif "q0_deg" in ini.d:
        q0 = ini.vector("q0_deg", n, scale=math.pi / 180.0)
    else:
        if len(arm.q_initial) != n:  # your FMU has another number of joints than the robot
            raise ini.err("q0", f"your FMU (plant.fmu.path) has {n} joints, the robot {arm.robot!r} whose "
                                f"q_initial is the default has {len(arm.q_initial)}: set initial.q0 (rad) or "
                                f"initial.q0_deg, {n} values")
        q0 = tuple(float(x) for x in arm.q_initial)
    if arm.user_fmu:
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
    limits = arm.limits
    if limits is not None and not arm.user_fmu and len(limits[0]) == n:
        out = [i for i in range(n) if not limits[0][i] <= q0[i] <= limits[1][i]]
        if out:  # both plants refuse such a start at reset: say so now, naming the key
            key = "q0_deg" if "q0_deg" in ini.d else "q0"

            def deg(x):
                return round(math.degrees(float(x)), 4)
            raise ini.err(key, f"joints {[joint_names[i] for i in out]} start outside their position limits: "
                               f"q0 = {[deg(q0[i]) for i in out]} deg, limits "
                               f"{[(deg(limits[0][i]), deg(limits[1][i])) for i in out]} deg")
    qd0 = ini.vector("qd0", n) if "qd0" in ini.d else (0.0,) * n
    return q0, qd0


def _parse_trajectory(where: str, raw: dict, arm: _Arm, q0: tuple):
    """``[trajectory]``: its kind, ``t_hold``, ``t_move`` (s), ``cycles`` and the goal (rad)."""
    n, robot_goal = arm.n, arm.robot_goal
    tr = _Reader(where, raw, "trajectory")
    traj_kind = tr.choice("kind", "cubic")
    t_hold = tr.number("t_hold", 1.0)
    t_move = tr.number("t_move", 5.0)
    if "cycles" in tr.d and traj_kind != "cycles":
        raise tr.err("cycles", f'applies to kind = "cycles" only (kind is {traj_kind!r})')
    cycles = tr.value("cycles", 1)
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
            raise tr.err("q_goal", f'"robot" is the goal of {arm.robot!r} ({len(robot_goal)} joints), your FMU '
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
    return traj_kind, t_hold, t_move, cycles, q_goal


def _identified(ct: _Reader, controller: dict, base: Path, arm: _Arm) -> str:
    """``controller.identified``: fill J and B (with ``identified_table = "recommended"`` also eps_o,
    eps_c, lambda_d_ini) from that file, unless the table gives them; the file's path."""
    table = ct.choice("identified_table", "controller")
    if ct.d["identified"] == "auto":
        # the committed identification of this robot on PyBullet (our arm FMU is
        # the same rigid-body model: plant/robots/identified/)
        # (a URDF arm's: identified on first use and cached, plant.identify.ensure_identified)
        from smcspo.plant.identify import ensure_identified
        try:
            ip = ensure_identified(arm.robot, arm.geared, log=lambda line: print(line, file=sys.stderr))
        except SmcspoError as exc:
            raise ct.err("identified", f"identifying {arm.robot}: {exc}") from None
    else:
        ip = _resolve_path(str(ct.d["identified"]), base)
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
    if names is not None and tuple(names) != arm.joint_names:
        raise ct.err("identified", f"{ip} was identified for joints {names}, the plant has {list(arm.joint_names)}")
    return str(ip)


def _parse_controller(where: str, raw: dict, arm: _Arm, base: Path, dt: float, traj_kind: str,
                      t_hold: float, t_move: float):
    """``[controller]``: the controller's table (defaults filled: identified J and B, the cycle of a
    cycle-synchronous seeker, the torque limits), checked by ``ControllerConfig``; its
    implementation, the controller FMU's path and the identified file's path."""
    n, plant_kind = arm.n, arm.plant_kind
    ct = _Reader(where, raw, "controller")
    controller = {k: v for k, v in ct.d.items()
                  if k not in ("implementation", "fmu_path", "identified", "identified_table")}
    implementation = ct.choice("implementation", "python")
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
    ct.choice("identified_table", "controller")
    if "identified_table" in ct.d and "identified" not in ct.d:
        raise ct.err("identified_table", "needs identified = FILE")
    if "identified" in ct.d:
        identified_path = _identified(ct, controller, base, arm)
    if controller.get("es_update") == "cycle" and traj_kind == "cycles":
        # the cycle-synchronous seeker's cycles are the reference's: one sample more or less
        # and each cycle's cost would mix two phases of the task
        from smcspo.controller.trajectory import cycle_period
        tr = _Reader(where, raw, "trajectory")
        for key, seconds in (("cycle_samples", cycle_period(t_move, t_hold)), ("cycle_offset", t_hold)):
            steps = round(seconds / dt)
            if abs(steps * dt - seconds) > 1e-9 * max(1.0, seconds):
                raise tr.err("t_hold" if key == "cycle_offset" else "t_move",
                             f"es_update = \"cycle\" needs the cycle ({key}: {seconds} s) to be a whole "
                             f"number of steps of dt = {dt} s")
            controller.setdefault(key, int(steps))
    if "J" not in controller:
        raise ct.err("J", "is required (decoupled inertia per joint, kg m^2): give J and B or identified = FILE")
    effort = arm.effort
    limit = arm.fmu.get("effort_limit") if arm.user_fmu else None
    if isinstance(limit, (int, float)) and not isinstance(limit, bool):
        limit = [limit] * n
    if isinstance(limit, list) and len(limit) == n and all(_is_number(x) for x in limit):
        effort = np.asarray(limit, dtype=float)  # your FMU's torque limits: the controller's default
    elif "tau_max" not in controller and len(effort) != n:
        raise ct.err("tau_max", f"the robot {arm.robot!r}'s effort limits ({len(effort)} joints) do not fit your "
                                f"FMU's {n} joints: set controller.tau_max (N m) or plant.fmu.effort_limit")
    controller.setdefault("tau_max", [float(x) for x in effort])
    if plant_kind == "fake":
        controller.setdefault("B", 0.1)
    try:
        ControllerConfig.from_mapping(controller, dt=dt, n_joints=n)
    except ParameterError as exc:
        raise ScenarioError(f"{where}: [controller]: {exc}") from exc
    return controller, implementation, controller_fmu_path, identified_path


def _parse_runtime(where: str, raw: dict) -> dict:
    """``[runtime]``: deadlines, delay, realtime, the grant window and report batches, transport, CPUs."""
    rt = _Reader(where, raw, "runtime")
    deadline = rt.number("step_deadline_s", 5.0)
    startup = rt.number("startup_timeout_s", 60.0)
    delay = rt.value("actuation_delay_steps", 0)
    realtime = rt.boolean("realtime", False)
    window = rt.value("grant_window", 1)
    report_every = rt.value("report_every", min(8, window))
    if report_every > window:
        raise rt.err("report_every", f"must be an integer in 1..grant_window ({window}), got {report_every!r}")
    from smcspo.orchestrator.runtime.zenoh_transport import DEFAULT_TRANSPORT
    transport = rt.choice("transport", DEFAULT_TRANSPORT)
    pin = rt.value("pin_cpus", "auto")
    return dict(deadline=deadline, startup=startup, delay=delay, realtime=realtime, window=window,
                report_every=report_every, transport=transport, pin=pin)


def _parse_launcher(where: str, raw: dict) -> tuple[str, dict]:
    """``[launcher]``: the command template and the hosts of the plant and the controller."""
    la = _Reader(where, raw, "launcher")
    template = la.value("template", "{command}")
    hosts = dict(la.get("hosts", {}))
    for role, host in hosts.items():
        check(where, f"launcher.hosts.{role}", host)
    if "{host}" in template and not hosts:
        raise la.err("hosts", "the template uses {host}: give [launcher.hosts] plant = ..., controller = ...")
    return template, hosts


def _parse_recording(where: str, raw: dict) -> tuple[bool, str | None]:
    """``[recording]``: on or off, and the file's path."""
    rec = _Reader(where, raw, "recording")
    rec_enabled = rec.boolean("enabled", True)
    rec_path = rec.value("path") if "path" in rec.d else None
    return rec_enabled, rec_path


def _parse_security(where: str, raw: dict, base: Path) -> str | None:
    """``[security]``: the directory of secure mode, resolved (the scenario's folder, else the working one)."""
    se = _Reader(where, raw, "security")
    security_dir = se.value("dir") if "dir" in se.d else None
    if security_dir is not None:
        p = Path(security_dir).expanduser()
        security_dir = str(p if p.is_absolute() else (base / p if (base / p).is_dir() else Path.cwd() / p).resolve())
        if not Path(security_dir).is_dir():
            raise se.err("dir", f"{security_dir} is missing (not a directory): make it with `smcspo secure init DIR` "
                                f"(or drop [security] dir)")
    return security_dir


def _parse_imperfections(where: str, raw: dict, n: int):
    """``[imperfections]`` as a plant.imperfections.Imperfections (None when absent or all off)."""
    if "imperfections" not in raw:
        return None
    from smcspo.plant.imperfections import Imperfections

    im = _Reader(where, raw, "imperfections")
    vectors = {key: im.vector(key, n) for key in ("q_noise_std", "encoder_counts_per_rev", "torque_rate_limit")
               if key in im.d}
    seed = im.value("seed", 0)
    imp = Imperfections(seed=seed, **vectors)
    return imp if imp.active else None

def close_controller(controller) -> None:
    """Release a controller built by :meth:`Scenario.build_controller` (the FMU's instance)."""
    close = getattr(controller, "close", None)
    if close is not None:
        close()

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
           "check_scenario_runs", "check_plant_builds", "FlagOverride"]
