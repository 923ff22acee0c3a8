"""Every scenario key with its default, unit and meaning: the source of ``docs/scenarios.md``.

``KEY_DOCS`` maps the dotted key (``table.key``, ``table.sub.key``) to ``(default, unit,
meaning)``; the defaults of ``[controller]`` keys that are fields of
:class:`controller.adaptive.ControllerConfig` are read from the dataclass. A test keeps
``KEY_DOCS`` equal to the keys :data:`orchestrator.runtime.scenario.SCHEMA` accepts and
``docs/scenarios.md`` equal to :func:`markdown` (regenerate it with
``smcspo scenarios --keys > docs/scenarios.md``).
"""

from __future__ import annotations

import dataclasses
import math

_FROM_CONFIG = object()   # default: the ControllerConfig field's

KEY_DOCS: dict[str, tuple[object, str, str]] = {
    "scenario.name": ("the file name", "", "a word used in run ids and recording names"),
    "scenario.description": ("\"\"", "", "one line for `smcspo scenarios`"),
    "robot.name": ("\"kuka_iiwa\"", "", "`kuka_iiwa` or `indy7` (plant.robots); `fakeN` with plant.kind = \"fake\""),
    "robot.urdf": ("none", "", "any serial revolute arm: path of its URDF (relative to the scenario file) or "
                   "`pybullet_data:REL`; instead of robot.name (plant/robots/README.md, Your own arm)"),
    "plant.kind": ("\"pybullet\"", "", "`pybullet`, `fmu` (our arm FMU or plant.fmu.path), `mujoco` or `fake` (tests)"),
    "plant.gravity": (9.81, "m/s^2", "gravity along -z"),
    "plant.armature": (0.0, "kg m^2",
        "reflected rotor inertia per joint, PyBullet, MuJoCo and our arm FMU (not your FMU); "
        "\"robot\": the robot's geared model"),
    "plant.viscous": (0.0, "N m s/rad",
        "viscous joint friction per joint, PyBullet, MuJoCo and our arm FMU (not your FMU); "
        "\"robot\": the robot's geared model"),
    "plant.coulomb": (0.0, "N m",
        "Coulomb friction per joint, every plant (not your FMU): coulomb tanh(qd / coulomb_velocity_scale)"),
    "plant.coulomb_velocity_scale": (0.05, "rad/s", "smoothing of the Coulomb friction, every plant (not your FMU)"),
    "plant.payload_mass": (0.0, "kg", "a payload on the last link, PyBullet, MuJoCo and our arm FMU (not your FMU)"),
    "plant.payload_offset": ("[0, 0, 0]", "m", "payload position in the last link's frame"),
    "plant.payload_t_attach": (0.0, "s", "time from which the payload acts"),
    "plant.friction_scale_after": (1.0, "x",
        "PyBullet plant: viscous and Coulomb friction times this from friction_t_change on (1 = no change)"),
    "plant.friction_t_change": (0.0, "s", "PyBullet plant: time of the friction change"),
    "plant.enforce_limits": ("false", "",
        "clip speeds and stop joints at their limits (our arm FMU's model), every plant"),
    "plant.pybullet.link_damping": (0.0, "-", "PyBullet's per-link linear and angular damping"),
    "plant.pybullet.joint_damping": ("\"none\"", "N m s/rad", "PyBullet joint damping: \"none\", \"urdf\" or values"),
    "plant.pybullet.num_solver_iterations": (50, "-", "PyBullet constraint-solver iterations"),
    "plant.pybullet.num_substeps": (0, "-", "PyBullet sub-steps per dt"),
    "plant.pybullet.armature": (0.0, "kg m^2", "armature for PyBullet only (prefer plant.armature)"),
    "plant.pybullet.viscous": (0.0, "N m s/rad", "PyBullet only (prefer plant.viscous)"),
    "plant.pybullet.coulomb": (0.0, "N m", "PyBullet only (prefer plant.coulomb)"),
    "plant.pybullet.coulomb_velocity_scale": (0.05, "rad/s", "PyBullet only (prefer plant.coulomb_velocity_scale)"),
    "plant.pybullet.payload_mass": (0.0, "kg", "PyBullet only (prefer plant.payload_mass)"),
    "plant.pybullet.payload_offset": ("[0, 0, 0]", "m", "PyBullet only (prefer plant.payload_offset)"),
    "plant.pybullet.payload_t_attach": (0.0, "s", "PyBullet only (prefer plant.payload_t_attach)"),
    "plant.pybullet.friction_scale_after": (1.0, "x", "as plant.friction_scale_after"),
    "plant.pybullet.friction_t_change": (0.0, "s", "as plant.friction_t_change"),
    "plant.pybullet.enforce_limits": ("false", "", "PyBullet only (prefer plant.enforce_limits)"),
    "plant.fmu.path": ("our arm FMU", "", "a plant FMU (FMI 2.0/3.0 co-simulation) to run instead"),
    "plant.fmu.viscous": (0.0, "N m s/rad", "our arm FMU: viscous friction (prefer plant.viscous)"),
    "plant.fmu.coulomb": (0.0, "N m", "our arm FMU: Coulomb friction, coulomb tanh(qd / coulomb_velocity_scale)"),
    "plant.fmu.coulomb_velocity_scale": (0.05, "rad/s", "our arm FMU: smoothing of the Coulomb friction"),
    "plant.fmu.armature": (0.0, "kg m^2", "our arm FMU: armature (prefer plant.armature)"),
    "plant.fmu.n_substeps": (2, "-", "our arm FMU: RK4 sub-steps per dt"),
    "plant.fmu.payload_mass": (0.0, "kg", "our arm FMU only (prefer plant.payload_mass)"),
    "plant.fmu.payload_offset": ("[0, 0, 0]", "m", "our arm FMU only (prefer plant.payload_offset)"),
    "plant.fmu.payload_t_attach": (0.0, "s", "our arm FMU only (prefer plant.payload_t_attach)"),
    "plant.fmu.enforce_limits": ("false", "", "our arm FMU only (prefer plant.enforce_limits)"),
    "plant.fmu.torque_inputs": ("required with path", "", "your FMU: its torque input variables, one per joint"),
    "plant.fmu.position_outputs": ("required with path", "", "your FMU: joint position outputs (rad)"),
    "plant.fmu.velocity_outputs": ("required with path", "", "your FMU: joint velocity outputs (rad/s)"),
    "plant.fmu.applied_torque_outputs": ("none", "", "your FMU: outputs of the torque actually applied"),
    "plant.fmu.initial_position_parameters": ("none", "", "your FMU: parameters set to q0 at reset"),
    "plant.fmu.initial_velocity_parameters": ("none", "", "your FMU: parameters set to qd0 at reset"),
    "plant.fmu.parameters": ("{}", "", "your FMU: other parameters, name = value"),
    "plant.fmu.joint_names": ("the torque inputs' names", "", "your FMU: joint names"),
    "plant.fmu.lower": ("-inf", "rad", "your FMU: position limits"),
    "plant.fmu.upper": ("inf", "rad", "your FMU: position limits"),
    "plant.fmu.velocity_limit": ("inf", "rad/s", "your FMU: declared speed limits"),
    "plant.fmu.effort_limit": ("inf", "N m", "your FMU: torque limits (the controller's tau_max default)"),
    "plant.mujoco.integrator": ("\"RK4\"", "",
        "MuJoCo's integrator: RK4, implicitfast, implicit, Euler (plant/robots/README.md)"),
    "plant.mujoco.n_substeps": (1, "-", "MuJoCo steps per dt"),
    "time.dt": (0.002, "s", "sampling interval of plant and controller"),
    "time.duration": (6.0, "s", "length of the run (round(duration/dt) steps)"),
    "initial.q0": ("the robot's q_initial", "rad", "initial joint positions (or q0_deg)"),
    "initial.q0_deg": ("-", "deg", "initial joint positions in degrees"),
    "initial.qd0": (0.0, "rad/s", "initial joint velocities"),
    "trajectory.kind": ("\"cubic\"", "", "`cubic` (hold, third-order move, hold), `hold` or `cycles` "
                        "(hold, then move, hold, return, hold, `cycles` times)"),
    "trajectory.cycles": (1, "", "kind `cycles`: number of move-and-return cycles"),
    "trajectory.t_hold": (1.0, "s", "hold at q0 before the move (the start-up phase of the summary)"),
    "trajectory.t_move": (5.0, "s", "duration of the move"),
    "trajectory.q_goal": ("q0", "rad", "goal; \"robot\": the robot's default goal"),
    "trajectory.q_goal_deg": ("-", "deg", "goal in degrees"),
    "trajectory.goal_offset_deg": ("-", "deg", "goal as an offset from q0"),
    "controller.implementation": ("\"python\"", "", "`python` (AdaptiveController) or `fmu` (the controller FMU)"),
    "controller.fmu_path": ("ours, built from source", "",
        "implementation \"fmu\": this controller FMU (FMI 2.0) instead"),
    "controller.identified": ("-", "", "file with [controller] J, B (`smcspo identify`); \"auto\": the committed one"),
    "controller.identified_table": ("\"controller\"", "",
        "table of that file: `controller` (the fit) or `recommended`"),
    "controller.J": ("required", "kg m^2", "decoupled inertia per joint, model (4)"),
    "controller.B": (_FROM_CONFIG, "N m s/rad", "decoupled damping per joint"),
    "controller.eps_o": (_FROM_CONFIG, "rad", "observer boundary layer of xtilde1, (15)"),
    "controller.eps_c": (_FROM_CONFIG, "rad/s", "control boundary layer of s_hat, (19)"),
    "controller.tau_max": ("the plant's effort limits", "N m", "torque limit per joint"),
    "controller.lambda_d_ini": (_FROM_CONFIG, "1/s", "initial gain lambda_hat(0), rule (23)"),
    "controller.es_enabled": (_FROM_CONFIG, "", "extremum seeking (24)-(26) on"),
    "controller.es_mode": (_FROM_CONFIG, "", "`per_joint` (a gain per joint) or `shared` (one gain)"),
    "controller.shared_cost": (_FROM_CONFIG, "", "shared mode: `sum` of the joints' costs or a joint index (0-based)"),
    "controller.h": (_FROM_CONFIG, "-", "ES high-pass (z-1)/(z+h), (24)"),
    "controller.omega": (_FROM_CONFIG, "omega_unit", "ES dither frequency"),
    "controller.omega_unit": (_FROM_CONFIG, "", "`rad_per_sample` or `hz`"),
    "controller.alpha": (_FROM_CONFIG, "1/s", "ES dither amplitude, (26)"),
    "controller.gamma": (_FROM_CONFIG, "1/(s^2 [J])", "ES adaptation gain, (25)"),
    "controller.lambda_min": (_FROM_CONFIG, "1/s", "ES projection: lower bound of lambda_hat"),
    "controller.lambda_max": (_FROM_CONFIG, "1/s", "ES projection: upper bound of lambda_hat"),
    "controller.cost": (_FROM_CONFIG, "", "ES cost: `es` (46), `ie`, `ise` or `tise` (47)"),
    "controller.weights": (_FROM_CONFIG, "-", "(w1, w2, w3) of (46)"),
    "controller.window_samples": (_FROM_CONFIG, "samples", "cost window N"),
    "controller.cost_unit": (_FROM_CONFIG, "", "errors in the cost in `rad` or `deg`"),
    "controller.lambda_start": (_FROM_CONFIG, "1/s",
        "start-up gain schedule (0 = off): lambda_d >= lambda_start (1 - t/t_start)"),
    "controller.t_start": (_FROM_CONFIG, "s", "length of the start-up gain schedule"),
    "controller.fade_start": (_FROM_CONFIG, "s", "dither fade: full dither until fade_start"),
    "controller.fade_end": (_FROM_CONFIG, "s", "dither fade: none from fade_end on, ES frozen (0 = no fade)"),
    "controller.es_update": (_FROM_CONFIG, "", "`sample` (the paper's ES every step) or `cycle` (one ES step per "
                             "pair of cycles of a `cycles` trajectory; gamma then in 1/s)"),
    "controller.cycle_samples": ("from the trajectory", "samples", "es_update `cycle`: samples per cycle"),
    "controller.cycle_offset": ("from the trajectory", "samples", "es_update `cycle`: first sample of cycle 0"),
    "controller.cycle_target": (_FROM_CONFIG, "cost units", "es_update `cycle`: freeze once a cycle's mean cost "
                                "is below it (0 = never)"),
    "controller.cycle_settle": (_FROM_CONFIG, "", "es_update `cycle`: freeze after a pair of cycles whose "
                                "\\|C+ - C-\\|/(C+ + C-) is below it, settled (0 = never)"),
    "controller.cycle_rearm": (_FROM_CONFIG, "", "es_update `cycle`: a frozen ES re-arms once a cycle's mean cost "
                               "exceeds (1 + cycle_rearm) x the cost it froze at (0 = never)"),
    "controller.kernel": (_FROM_CONFIG, "", "`auto`, `native` (C), `modular` or `fused` (numpy)"),
    "runtime.step_deadline_s": (5.0, "s", "longest wait for the next message once running"),
    "runtime.startup_timeout_s": (60.0, "s", "longest wait for both participants to say hello"),
    "runtime.actuation_delay_steps": (0, "steps", "0, or 1: the torque of step k acts over step k+1"),
    "runtime.realtime": ("false", "", "pace the steps to the wall clock"),
    "runtime.grant_window": (1, "steps", "how far the plant may run ahead of the orchestrator's checks"),
    "runtime.report_every": ("min(8, grant_window)", "steps", "batch size of the plant's reports"),
    "runtime.pin_cpus": ("\"auto\"", "", "`auto`, `off` or [plant CPU, controller CPU]"),
    "runtime.transport": ("\"queued\"", "", "Zenoh's unicast transport: `queued` (a slow extra reader never "
                          "stalls the run) or `lowlatency` (faster; docs/protocol.md, Congestion and loss)"),
    "imperfections.q_noise_std": ("off", "rad", "Gaussian noise on each measured position"),
    "imperfections.encoder_counts_per_rev": ("off", "counts",
        "encoder resolution per joint (2 pi / counts rad), whole numbers >= 1"),
    "imperfections.torque_rate_limit": ("off", "N m/s", "largest torque change per second per joint"),
    "imperfections.seed": (0, "-", "seed of the noise generator (re-seeded at every reset)"),
    "faults": ("none", "", "[[faults]] entries: signal, joint, kind, ... (orchestrator/runtime/faults.py)"),
    "launcher.template": ("\"{command}\"", "", "how to start a participant, e.g. \"ssh {host} {command}\""),
    "launcher.hosts.plant": ("-", "", "host of the plant for {host}"),
    "launcher.hosts.controller": ("-", "", "host of the controller for {host}"),
    "recording.enabled": ("true", "", "write recordings/<run id>-<UTC>.rrd (run id: <scenario>-<12 hex>)"),
    "recording.path": ("-", "", "record to this file instead"),
    "security.dir": ("-", "", "secure mode, as --secure DIR: the directory `smcspo secure init` made "
                     "(relative to the scenario's folder, else the working directory; docs/security.md)"),
}


def schema_keys() -> list[str]:
    """Every dotted key :data:`orchestrator.runtime.scenario.SCHEMA` accepts, in its order."""
    from smcspo.orchestrator.runtime.scenario import SCHEMA

    out: list[str] = []

    def walk(prefix: str, schema) -> None:
        items = schema.items() if isinstance(schema, dict) else ((k, None) for k in schema)
        for key, sub in items:
            if isinstance(sub, (tuple, list, dict)):
                walk(f"{prefix}{key}.", sub)
            else:
                out.append(f"{prefix}{key}")

    walk("", SCHEMA)
    return out


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    if isinstance(v, str):
        return f"\"{v}\""
    if isinstance(v, tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def default_of(key: str) -> str:
    default = KEY_DOCS[key][0]
    if default is _FROM_CONFIG:
        from smcspo.controller.adaptive import ControllerConfig

        field = {f.name: f for f in dataclasses.fields(ControllerConfig)}[key.split(".", 1)[1]]
        return _fmt(field.default)
    return str(default)


def markdown() -> str:
    """The text of ``docs/scenarios.md``."""
    lines = [
        "# Scenario keys",
        "",
        "<!-- Generated by `smcspo scenarios --keys` from orchestrator/runtime/scenario_keys.py;",
        "     tests/test_scenario_keys.py checks that it is up to date. -->",
        "",
        "A scenario is a TOML file of these tables; every key is optional unless its default",
        "says otherwise. `smcspo scenarios` lists the shipped scenarios; `--set table.key=value`",
        "overrides any key on the command line. Unknown keys are refused with a suggestion.",
    ]
    table = None
    for key in schema_keys():
        top = key.split(".")[0]
        if top != table:
            table = top
            lines += ["", f"## [{top}]", "", "| key | default | unit | meaning |", "|---|---|---|---|"]
        _, unit, meaning = KEY_DOCS[key]
        lines.append(f"| `{key}` | {default_of(key)} | {unit or '-'} | {meaning} |")
    return "\n".join(lines) + "\n"
