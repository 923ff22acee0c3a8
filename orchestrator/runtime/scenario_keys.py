"""Every scenario key, typed: the one description of the scenario format.

:data:`KEYS` maps each dotted key (``table.key``, ``table.sub.key``) to a :class:`Key`: its type
(a name in :data:`TYPES`, each a JSON Schema fragment), default, unit, meaning and rule. From it come

- the check of each value, type and rule, with the refusal's wording
  (:func:`orchestrator.runtime.scenario_check.check`, which the table parsers call);

- :data:`SCHEMA`, the nested table -> keys map the parser checks every file against (unknown keys
  refused with a close-match suggestion, :func:`orchestrator.runtime.scenario_tables._check_keys`);
- ``docs/scenarios.md`` and ``smcspo scenarios --keys`` (:func:`markdown`);
- the JSON Schema of a scenario file (:func:`json_schema`, ``smcspo scenarios --schema``, shipped as
  ``orchestrator/runtime/scenario.schema.json``) that an editor's TOML support uses for completion
  and checks.

Each key's rule (bounds, whole numbers, non-empty, a pattern, the words a refusal says) is data of
its :class:`Key`: :func:`orchestrator.runtime.scenario_check.check` checks a value against it (a
per-joint list's length is the robot's joint count, which the parser gives it), the JSON Schema and
the docs carry it. The ``[controller]`` keys that are fields of
:class:`controller.config.ControllerConfig` (made by :func:`C`) take their type, unit and rule from
the controller's own table, :data:`controller.config.RULES`, and their defaults from the dataclass;
the controller checks them (:func:`controller.config.check_field`, which ``check`` calls for them).
The rules between keys are :func:`orchestrator.runtime.scenario.parse_scenario`'s, table by table
(listed in its module's docstring), and the controller's (``ControllerConfig``'s docstring); the
values of your FMU's variable mapping and the faults are checked by the FMU plant and the faults
parser (:data:`CHECKED_ELSEWHERE`). Tests keep ``docs/scenarios.md`` equal to
:func:`markdown` (regenerate with ``smcspo scenarios --keys > docs/scenarios.md``) and the shipped
JSON Schema equal to :func:`json_schema` (``smcspo scenarios --schema > orchestrator/runtime/scenario.schema.json``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, NamedTuple

from smcspo.controller.config import RULES as CONTROLLER_RULES
from smcspo.controller.config import ControllerConfig, bounds_text

_FROM_CONFIG = object()   # default: the ControllerConfig field's

_NUMBER: dict = {"type": "number"}
_PER_JOINT: dict = {"anyOf": [_NUMBER, {"type": "array", "items": _NUMBER, "minItems": 1}]}

#: The types of scenario values, each as a JSON Schema fragment (``enum:a,b`` is one of those words).
TYPES: dict[str, dict] = {
    "string": {"type": "string"},
    "number": _NUMBER,
    "integer": {"type": "integer"},
    "boolean": {"type": "boolean"},
    "per_joint": _PER_JOINT,   # one number for every joint, or one per joint
    "arm": {"anyOf": [{"const": "robot"}, _PER_JOINT]},   # "robot": the robot's own values
    "vector3": {"type": "array", "items": _NUMBER, "minItems": 3, "maxItems": 3},
    "joint_damping": {"anyOf": [{"enum": ["none", "urdf"]}, _PER_JOINT]},
    "names": {"anyOf": [{"type": "string"}, {"type": "array", "items": {"type": "string"}}]},
    "table": {"type": "object"},
    "sum_or_joint": {"anyOf": [{"const": "sum"}, {"type": "integer"}]},   # "sum", or a joint index
    "pin_cpus": {"anyOf": [{"enum": ["auto", "off"]},
                           {"type": "array", "items": {"type": "integer", "minimum": 0},
                            "minItems": 2, "maxItems": 2}]},
    "faults": {"type": "array", "items": {"type": "object"}},
}


class Key(NamedTuple):
    """One scenario key: its type (a name in :data:`TYPES` or ``enum:a,b,...``), default, unit, meaning,
    and the rule its value keeps beyond its type, as data (each number of a per-joint value keeps it
    too; the joint count of ``per_joint`` and ``arm`` is the robot's):

    - ``gt``, ``ge``, ``lt``, ``le``: the value ``>``, ``>=``, ``<``, ``<=`` that bound;
    - ``whole``: numbers with whole values (counts; ``4096.0`` is one);
    - ``nonempty``: a string that is not blank; ``pattern``: a string in which this regular
      expression is found (``re.search``, as JSON Schema's ``pattern``);
    - ``says``: how a refusal names the rule in words: for a number or a word of ``enum:``, what
      follows the rule in parentheses (its unit, what 0 means); for a string, what it must be.

    :func:`orchestrator.runtime.scenario_check.check` checks a value against type and rule;
    :func:`json_schema` and :func:`markdown` carry the same rule."""

    type: str
    default: object
    unit: str
    meaning: str
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    whole: bool = False
    nonempty: bool = False
    pattern: str | None = None
    says: str = ""


K = Key


def C(field: str, default: object, meaning: str) -> Key:
    """The key ``controller.FIELD`` of a field of :class:`controller.config.ControllerConfig`: its type,
    unit and rule are the field's, from :data:`controller.config.RULES` (the controller checks them)."""
    r = CONTROLLER_RULES[field]
    kind = f"enum:{','.join(r.words)}" if r.kind == "enum" else r.kind
    return Key(kind, default, r.unit, meaning, gt=r.gt, ge=r.ge, lt=r.lt, le=r.le)


KEYS: dict[str, Key] = {
    "scenario.name": K("string", "the file name", "", "a word used in run ids and recording names",
        pattern=r"^[^/\\ ]+$", says="a non-empty word usable in a file name"),
    "scenario.description": K("string", "\"\"", "", "one line for `smcspo scenarios`"),
    "robot.name": K("string", "\"kuka_iiwa\"", "",
        "`kuka_iiwa` or `indy7` (plant.robots); `fakeN` with plant.kind = \"fake\""),
    "robot.urdf": K("string", "none", "",
        "any serial revolute arm: path of its URDF (relative to the scenario file) or "
                   "`pybullet_data:REL`; instead of robot.name (plant/robots/README.md, Your own arm)",
        nonempty=True, says="the path of a URDF file (a string)"),
    "plant.kind": K("enum:pybullet,fmu,mujoco,fake", "\"pybullet\"", "",
        "`pybullet`, `fmu` (our arm FMU or plant.fmu.path), `mujoco` or `fake` (tests)"),
    "plant.gravity": K("number", 9.81, "m/s^2", "gravity along -z"),
    "plant.armature": K("arm", 0.0, "kg m^2",
        "reflected rotor inertia per joint, PyBullet, MuJoCo and our arm FMU (not your FMU); "
        "\"robot\": the robot's geared model", ge=0),
    "plant.viscous": K("arm", 0.0, "N m s/rad",
        "viscous joint friction per joint, PyBullet, MuJoCo and our arm FMU (not your FMU); "
        "\"robot\": the robot's geared model", ge=0),
    "plant.coulomb": K("per_joint", 0.0, "N m",
        "Coulomb friction per joint, every plant (not your FMU): coulomb tanh(qd / coulomb_velocity_scale)", ge=0),
    "plant.coulomb_velocity_scale": K("number", 0.05, "rad/s",
        "smoothing of the Coulomb friction, every plant (not your FMU)", gt=0),
    "plant.payload_mass": K("number", 0.0, "kg",
        "a payload on the last link, PyBullet, MuJoCo and our arm FMU (not your FMU)", ge=0),
    "plant.payload_offset": K("vector3", "[0, 0, 0]", "m", "payload position in the last link's frame",
        says="m, in the last link's frame"),
    "plant.payload_t_attach": K("number", 0.0, "s", "time from which the payload acts", ge=0),
    "plant.enforce_limits": K("boolean", "false", "",
        "clip speeds and stop joints at their limits (our arm FMU's model), every plant"),
    "plant.friction_scale_after": K("number", 1.0, "x",
        "PyBullet plant: viscous and Coulomb friction times this from friction_t_change on (1 = no change)", ge=0),
    "plant.friction_t_change": K("number", 0.0, "s", "PyBullet plant: time of the friction change", ge=0),
    "plant.pybullet.link_damping": K("number", 0.0, "-", "PyBullet's per-link linear and angular damping", ge=0),
    "plant.pybullet.joint_damping": K("joint_damping", "\"none\"", "N m s/rad",
        "PyBullet joint damping: \"none\", \"urdf\" or values", ge=0),
    "plant.pybullet.num_solver_iterations": K("integer", 50, "-", "PyBullet constraint-solver iterations", ge=1),
    "plant.pybullet.num_substeps": K("integer", 0, "-", "PyBullet sub-steps per dt", ge=0),
    "plant.pybullet.armature": K("per_joint", 0.0, "kg m^2", "armature for PyBullet only (prefer plant.armature)",
        ge=0),
    "plant.pybullet.viscous": K("per_joint", 0.0, "N m s/rad", "PyBullet only (prefer plant.viscous)", ge=0),
    "plant.pybullet.coulomb": K("per_joint", 0.0, "N m", "PyBullet only (prefer plant.coulomb)", ge=0),
    "plant.pybullet.coulomb_velocity_scale": K("number", 0.05, "rad/s",
        "PyBullet only (prefer plant.coulomb_velocity_scale)", gt=0),
    "plant.pybullet.payload_mass": K("number", 0.0, "kg", "PyBullet only (prefer plant.payload_mass)", ge=0),
    "plant.pybullet.payload_offset": K("vector3", "[0, 0, 0]", "m", "PyBullet only (prefer plant.payload_offset)",
        says="m, in the last link's frame"),
    "plant.pybullet.payload_t_attach": K("number", 0.0, "s", "PyBullet only (prefer plant.payload_t_attach)", ge=0),
    "plant.pybullet.enforce_limits": K("boolean", "false", "", "PyBullet only (prefer plant.enforce_limits)"),
    "plant.pybullet.friction_scale_after": K("number", 1.0, "x", "as plant.friction_scale_after", ge=0),
    "plant.pybullet.friction_t_change": K("number", 0.0, "s", "as plant.friction_t_change", ge=0),
    "plant.fmu.path": K("string", "our arm FMU", "", "a plant FMU (FMI 2.0/3.0 co-simulation) to run instead"),
    "plant.fmu.viscous": K("per_joint", 0.0, "N m s/rad", "our arm FMU: viscous friction (prefer plant.viscous)", ge=0),
    "plant.fmu.coulomb": K("per_joint", 0.0, "N m",
        "our arm FMU: Coulomb friction, coulomb tanh(qd / coulomb_velocity_scale)", ge=0),
    "plant.fmu.coulomb_velocity_scale": K("number", 0.05, "rad/s", "our arm FMU: smoothing of the Coulomb friction",
        gt=0),
    "plant.fmu.armature": K("per_joint", 0.0, "kg m^2", "our arm FMU: armature (prefer plant.armature)", ge=0),
    "plant.fmu.n_substeps": K("integer", 2, "-", "our arm FMU: RK4 sub-steps per dt", ge=1),
    "plant.fmu.payload_mass": K("number", 0.0, "kg", "our arm FMU only (prefer plant.payload_mass)", ge=0),
    "plant.fmu.payload_offset": K("vector3", "[0, 0, 0]", "m", "our arm FMU only (prefer plant.payload_offset)",
        says="m, in the last link's frame"),
    "plant.fmu.payload_t_attach": K("number", 0.0, "s", "our arm FMU only (prefer plant.payload_t_attach)", ge=0),
    "plant.fmu.enforce_limits": K("boolean", "false", "", "our arm FMU only (prefer plant.enforce_limits)"),
    "plant.fmu.torque_inputs": K("names", "required with path", "",
        "your FMU: its torque input variables, one per joint"),
    "plant.fmu.position_outputs": K("names", "required with path", "", "your FMU: joint position outputs (rad)"),
    "plant.fmu.velocity_outputs": K("names", "required with path", "", "your FMU: joint velocity outputs (rad/s)"),
    "plant.fmu.applied_torque_outputs": K("names", "none", "", "your FMU: outputs of the torque actually applied"),
    "plant.fmu.initial_position_parameters": K("names", "none", "", "your FMU: parameters set to q0 at reset"),
    "plant.fmu.initial_velocity_parameters": K("names", "none", "", "your FMU: parameters set to qd0 at reset"),
    "plant.fmu.parameters": K("table", "{}", "", "your FMU: other parameters, name = value"),
    "plant.fmu.joint_names": K("names", "the torque inputs' names", "", "your FMU: joint names"),
    "plant.fmu.lower": K("per_joint", "-inf", "rad", "your FMU: position limits"),
    "plant.fmu.upper": K("per_joint", "inf", "rad", "your FMU: position limits"),
    "plant.fmu.velocity_limit": K("per_joint", "inf", "rad/s", "your FMU: declared speed limits"),
    "plant.fmu.effort_limit": K("per_joint", "inf", "N m",
        "your FMU: torque limits (the controller's tau_max default)"),
    "plant.mujoco.integrator": K("enum:RK4,implicitfast,implicit,Euler", "\"RK4\"", "",
        "MuJoCo's integrator: RK4, implicitfast, implicit, Euler (plant/robots/README.md)"),
    "plant.mujoco.n_substeps": K("integer", 1, "-", "MuJoCo steps per dt", ge=1),
    "time.dt": K("number", 0.002, "s", "sampling interval of plant and controller", gt=0),
    "time.duration": K("number", 6.0, "s", "length of the run (round(duration/dt) steps)", gt=0),
    "initial.q0": K("per_joint", "the robot's q_initial", "rad", "initial joint positions (or q0_deg)"),
    "initial.q0_deg": K("per_joint", "-", "deg", "initial joint positions in degrees"),
    "initial.qd0": K("per_joint", 0.0, "rad/s", "initial joint velocities"),
    "trajectory.kind": K("enum:cubic,hold,cycles", "\"cubic\"", "",
        "`cubic` (hold, third-order move, hold), `hold` or `cycles` "
                        "(hold, then move, hold, return, hold, `cycles` times)"),
    "trajectory.t_hold": K("number", 1.0, "s", "hold at q0 before the move (the start-up phase of the summary)", ge=0),
    "trajectory.t_move": K("number", 5.0, "s", "duration of the move", gt=0),
    "trajectory.q_goal": K("arm", "q0", "rad", "goal; \"robot\": the robot's default goal"),
    "trajectory.q_goal_deg": K("per_joint", "-", "deg", "goal in degrees"),
    "trajectory.goal_offset_deg": K("per_joint", "-", "deg", "goal as an offset from q0"),
    "trajectory.cycles": K("integer", 1, "", "kind `cycles`: number of move-and-return cycles",
        ge=1, says="number of move-and-return cycles"),
    "controller.implementation": K("enum:python,fmu", "\"python\"", "",
        "`python` (AdaptiveController) or `fmu` (the controller FMU)"),
    "controller.fmu_path": K("string", "ours, built from source", "",
        "implementation \"fmu\": this controller FMU (FMI 2.0) instead"),
    "controller.identified": K("string", "-", "",
        "file with [controller] J, B (`smcspo identify`); \"auto\": the committed one"),
    "controller.identified_table": K("enum:controller,recommended", "\"controller\"", "",
        "table of that file: `controller` (the fit) or `recommended`"),
    "controller.J": C("J", "required", "decoupled inertia per joint, model (4)"),
    "controller.B": C("B", _FROM_CONFIG, "decoupled damping per joint"),
    "controller.eps_o": C("eps_o", _FROM_CONFIG, "observer boundary layer of xtilde1, (15)"),
    "controller.eps_c": C("eps_c", _FROM_CONFIG, "control boundary layer of s_hat, (19)"),
    "controller.tau_max": C("tau_max", "the plant's effort limits", "torque limit per joint (`inf`: none)"),
    "controller.lambda_d_ini": C("lambda_d_ini", _FROM_CONFIG, "initial gain lambda_hat(0), rule (23)"),
    "controller.es_enabled": C("es_enabled", _FROM_CONFIG, "extremum seeking (24)-(26) on"),
    "controller.es_mode": C("es_mode", _FROM_CONFIG, "`per_joint` (a gain per joint) or `shared` (one gain)"),
    "controller.shared_cost": C("shared_cost", _FROM_CONFIG,
        "shared mode: `sum` of the joints' costs or a joint index (0-based)"),
    "controller.h": C("h", _FROM_CONFIG, "ES high-pass (z-1)/(z+h), (24)"),
    "controller.omega": C("omega", _FROM_CONFIG, "ES dither frequency (below pi rad/sample)"),
    "controller.omega_unit": C("omega_unit", _FROM_CONFIG, "`rad_per_sample` or `hz`"),
    "controller.alpha": C("alpha", _FROM_CONFIG, "ES dither amplitude, (26)"),
    "controller.gamma": C("gamma", _FROM_CONFIG, "ES adaptation gain, (25)"),
    "controller.lambda_min": C("lambda_min", _FROM_CONFIG, "ES projection: lower bound of lambda_hat (> alpha)"),
    "controller.lambda_max": C("lambda_max", _FROM_CONFIG,
        "ES projection: upper bound of lambda_hat (> lambda_min)"),
    "controller.cost": C("cost", _FROM_CONFIG, "ES cost: `es` (46), `ie`, `ise` or `tise` (47)"),
    "controller.weights": C("weights", _FROM_CONFIG, "(w1, w2, w3) of (46)"),
    "controller.window_samples": C("window_samples", _FROM_CONFIG, "cost window N"),
    "controller.cost_unit": C("cost_unit", _FROM_CONFIG, "errors in the cost in `rad` or `deg`"),
    "controller.lambda_start": C("lambda_start", _FROM_CONFIG,
        "start-up gain schedule (0 = off): lambda_d >= lambda_start (1 - t/t_start)"),
    "controller.t_start": C("t_start", _FROM_CONFIG, "length of the start-up gain schedule"),
    "controller.fade_start": C("fade_start", _FROM_CONFIG,
        "dither fade: full dither until fade_start (0 <= fade_start < fade_end)"),
    "controller.fade_end": C("fade_end", _FROM_CONFIG, "dither fade: none from fade_end on, ES frozen (0 = no fade)"),
    "controller.es_update": C("es_update", _FROM_CONFIG,
        "`sample` (the paper's ES every step) or `cycle` (one ES step per "
                             "pair of cycles of a `cycles` trajectory; gamma then in 1/s)"),
    "controller.cycle_samples": C("cycle_samples", "from the trajectory",
        "es_update `cycle`: samples per cycle (>= 2)"),
    "controller.cycle_offset": C("cycle_offset", "from the trajectory", "es_update `cycle`: first sample of cycle 0"),
    "controller.cycle_target": C("cycle_target", _FROM_CONFIG,
        "es_update `cycle`: freeze once a cycle's mean cost "
                                "is below it (0 = never)"),
    "controller.cycle_settle": C("cycle_settle", _FROM_CONFIG, "es_update `cycle`: freeze after a pair of cycles whose "
                                "\\|C+ - C-\\|/(C+ + C-) is below it, settled (0 = never)"),
    "controller.cycle_rearm": C("cycle_rearm", _FROM_CONFIG,
        "es_update `cycle`: a frozen ES re-arms once a cycle's mean cost "
                               "exceeds (1 + cycle_rearm) x the cost it froze at (0 = never)"),
    "controller.kernel": C("kernel", _FROM_CONFIG, "`auto`, `native` (C), `modular` or `fused` (numpy)"),
    "runtime.step_deadline_s": K("number", 5.0, "s", "longest wait for the next message once running", gt=0),
    "runtime.startup_timeout_s": K("number", 60.0, "s", "longest wait for both participants to say hello", gt=0),
    "runtime.actuation_delay_steps": K("enum:0,1", 0, "steps", "0, or 1: the torque of step k acts over step k+1"),
    "runtime.realtime": K("boolean", "false", "", "pace the steps to the wall clock"),
    "runtime.grant_window": K("integer", 1, "steps", "how far the plant may run ahead of the orchestrator's checks",
        ge=1, le=1024),
    "runtime.report_every": K("integer", "min(8, grant_window)", "steps", "batch size of the plant's reports", ge=1),
    "runtime.pin_cpus": K("pin_cpus", "\"auto\"", "", "`auto`, `off` or [plant CPU, controller CPU]"),
    "runtime.transport": K("enum:queued,lowlatency", "\"queued\"", "",
        "Zenoh's unicast transport: `queued` (a slow extra reader never "
                          "stalls the run) or `lowlatency` (faster; docs/protocol.md, Congestion and loss)",
        says="Zenoh's unicast transport, the same for every process of the run"),
    "launcher.template": K("string", "\"{command}\"", "", "how to start a participant, e.g. \"ssh {host} {command}\"",
        pattern=r"\{command\}", says="a string containing {command}"),
    "launcher.hosts.plant": K("string", "-", "", "host of the plant for {host}",
        nonempty=True, says="a host name (a non-empty string)"),
    "launcher.hosts.controller": K("string", "-", "", "host of the controller for {host}",
        nonempty=True, says="a host name (a non-empty string)"),
    "recording.enabled": K("boolean", "true", "", "write recordings/<run id>-<UTC>.rrd (run id: <scenario>-<12 hex>)"),
    "recording.path": K("string", "-", "", "record to this file instead", nonempty=True, says="a file path string"),
    "imperfections.q_noise_std": K("per_joint", "off", "rad", "Gaussian noise on each measured position",
        ge=0, says="rad; 0 = off"),
    "imperfections.encoder_counts_per_rev": K("per_joint", "off", "counts",
        "encoder resolution per joint (2 pi / counts rad), whole numbers >= 1",
        whole=True, ge=1, says="counts per revolution; leave the key out for an ideal sensor"),
    "imperfections.torque_rate_limit": K("per_joint", "off", "N m/s", "largest torque change per second per joint",
        ge=0, says="N m/s; 0 = off"),
    "imperfections.seed": K("integer", 0, "-", "seed of the noise generator (re-seeded at every reset)", ge=0),
    "faults": K("faults", "none", "", "[[faults]] entries: signal, joint, kind, ... (orchestrator/runtime/faults.py)"),
    "security.dir": K("string", "-", "", "secure mode, as --secure DIR: the directory `smcspo secure init` made "
                     "(relative to the scenario's folder, else the working directory; docs/security.md)",
        nonempty=True, says="the directory `smcspo secure init` made"),
}


#: dotted key -> (default, unit, meaning), as :data:`KEYS` without the types.
KEY_DOCS: dict[str, tuple[object, str, str]] = {k: (v.default, v.unit, v.meaning) for k, v in KEYS.items()}


def _nested(keys) -> dict[str, Any]:
    """``{"a.b": ...}`` keys as nested tables ``{"a": {"b": None}}`` (a leaf is None), in their order."""
    out: dict[str, Any] = {}
    for key in keys:
        *tables, leaf = key.split(".")
        node = out
        for t in tables:
            node = node.setdefault(t, {})
        node[leaf] = None
    return out


#: table -> its keys (a nested table is a key whose value is a dict of its own keys; a leaf is None):
#: what the parser accepts. ``faults`` is a list of tables, checked by orchestrator.runtime.faults.
SCHEMA: dict[str, Any] = _nested(KEYS)


def schema_keys() -> list[str]:
    """Every dotted key :data:`SCHEMA` accepts, in its order."""
    out: list[str] = []

    def walk(prefix: str, schema) -> None:
        for key, sub in schema.items():
            if isinstance(sub, dict):
                walk(f"{prefix}{key}.", sub)
            else:
                out.append(f"{prefix}{key}")

    walk("", SCHEMA)
    return out


def type_schema(name: str) -> dict:
    """The JSON Schema fragment of a type name of :data:`TYPES` (``enum:a,b``: one of those words;
    words that are whole numbers are integers)."""
    if name.startswith("enum:"):
        words = name[len("enum:"):].split(",")
        return {"enum": [int(w) if w.isdigit() else w for w in words]}
    return dict(TYPES[name])


#: The keys of [plant.fmu] that map your FMU's variables (plant.fmu_plant.FmuMapping checks them).
FMU_MAPPING_KEYS = ("torque_inputs", "position_outputs", "velocity_outputs", "applied_torque_outputs",
                    "initial_position_parameters", "initial_velocity_parameters", "parameters",
                    "joint_names", "lower", "upper", "velocity_limit", "effort_limit")

#: JSON Schema's names of the bounds of :class:`Key`.
_BOUNDS = (("gt", "exclusiveMinimum"), ("ge", "minimum"), ("lt", "exclusiveMaximum"), ("le", "maximum"))

#: Where the values of the keys the generic checker does not read are checked (key or table prefix -> checker).
CHECKED_ELSEWHERE: dict[str, str] = {
    "faults": "orchestrator.runtime.faults.parse_faults",
    **{f"plant.fmu.{k}": "plant.fmu_plant.FmuMapping" for k in FMU_MAPPING_KEYS},
}


def checked_elsewhere(key: str) -> str | None:
    """The checker of ``key``'s value when it is not :func:`orchestrator.runtime.scenario_check.check`
    (your FMU's variable mapping, the faults), else None."""
    return next((v for k, v in CHECKED_ELSEWHERE.items() if key == k or (k.endswith(".") and key.startswith(k))),
                None)


def key_schema(key: str) -> dict:
    """The JSON Schema fragment of one key: its type with its rule (bounds, whole numbers,
    non-empty, pattern), also on each number of a per-joint value."""
    k = KEYS[key]
    bounds = {name: getattr(k, field) for field, name in _BOUNDS if getattr(k, field) is not None}
    if k.type in ("number", "integer"):
        return {"type": k.type, **bounds}
    if k.type == "sum_or_joint":
        return {"anyOf": [{"const": "sum"}, {"type": "integer", **bounds}]}
    if k.type in ("per_joint", "arm", "joint_damping"):
        item = {"type": "integer" if k.whole else "number", **bounds}
        per_joint = {"anyOf": [item, {"type": "array", "items": item, "minItems": 1}]}
        words = {"arm": {"const": "robot"}, "joint_damping": {"enum": ["none", "urdf"]}}.get(k.type)
        return {"anyOf": [words, per_joint]} if words else per_joint
    if k.type == "string" and (k.nonempty or k.pattern):
        return {"type": "string", "minLength": 1, "pattern": k.pattern or r"\S"}
    return type_schema(k.type)


def rule_text(key: str) -> str:
    """The rule of ``key`` beyond its type, as docs/scenarios.md shows it (``""``: none)."""
    k = KEYS[key]
    words = ["whole"] if k.whole else []
    if k.type == "integer" and k.ge is not None and k.le is not None:
        words.append(f"in {k.ge}..{k.le}")
    elif (k.gt, k.ge) != (None, None) and (k.lt, k.le) != (None, None):
        words.append(bounds_text(k))
    else:
        words += [f"{op} {getattr(k, field)}" for field, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
                  if getattr(k, field) is not None]
    if k.type == "string" and k.says:
        words.append(k.says)
    elif k.pattern:
        words.append(f"matches `{k.pattern}`")
    elif k.nonempty:
        words.append("not blank")
    return ", ".join(words)


def json_schema() -> dict:
    """The JSON Schema (draft 2020-12) of a scenario file: every table with its keys, their types,
    rules and meanings; unknown keys are refused (``additionalProperties: false``). The rules
    between keys (and the joint count of a per-joint list) are the parser's only."""
    def table(node: dict, prefix: str) -> dict:
        props = {}
        for key, sub in node.items():
            dotted = f"{prefix}{key}"
            if isinstance(sub, dict):
                props[key] = table(sub, f"{dotted}.")
                continue
            k = KEYS[dotted]
            unit = f" ({k.unit})" if k.unit and k.unit != "-" else ""
            props[key] = {**key_schema(dotted),
                          "description": f"{k.meaning}{unit}; default: {default_of(dotted)}"}
        return {"type": "object", "properties": props, "additionalProperties": False}

    out = {"$schema": "https://json-schema.org/draft/2020-12/schema",
           "title": "smcspo-cosim scenario",
           "description": "A scenario file of smcspo-cosim (docs/scenarios.md); generated by "
                          "`smcspo scenarios --schema` from orchestrator/runtime/scenario_keys.py."}
    out.update(table(SCHEMA, ""))
    return out


def json_schema_text() -> str:
    """:func:`json_schema` as the text of the shipped ``scenario.schema.json``."""
    return json.dumps(json_schema(), indent=2) + "\n"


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
        field = {f.name: f for f in dataclasses.fields(ControllerConfig)}[key.split(".", 1)[1]]
        return _fmt(field.default)
    return str(default)


def _type_text(name: str) -> str:
    """A type name of :data:`KEYS` as docs/scenarios.md shows it."""
    if name.startswith("enum:"):
        return "one of " + ", ".join(f"`{w}`" for w in name[len("enum:"):].split(","))
    return name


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
        "",
        "The types: `per_joint` is one number for every joint or a list of one per joint; `arm` is",
        "`per_joint` or the word `\"robot\"` (the robot's own values); `names` one variable name or a",
        "list; `vector3` three numbers; `sum_or_joint` the word `\"sum\"` or a joint index; `one of ...`",
        "one of those words. Numbers are finite (your FMU's limits and `controller.tau_max` may be",
        "`inf`). The rule column is what a value must keep beyond its type (each number of a per-joint",
        "value too): bounds, `whole` numbers (counts), what a string must be. The rules of the",
        "`[controller]` keys that configure the controller are the controller's own",
        "(controller/config.py, `RULES`), which checks them; your FMU's variable mapping",
        "(`plant.fmu.torque_inputs`, ...) is checked by the FMU plant. The rules between keys (`q0` or",
        "`q0_deg`, `report_every <= grant_window`, `cycles` with kind `cycles` only, `lambda_min > alpha`,",
        "...) are `smcspo run`'s checks, listed in orchestrator/runtime/scenario.py and, for the",
        "controller's, in the docstring of `ControllerConfig` (controller/config.py).",
        "",
        "## Editor support",
        "",
        "The same key description gives a JSON Schema of a scenario file: `smcspo scenarios --schema`",
        "prints it, and the package ships it as `orchestrator/runtime/scenario.schema.json`. An editor's",
        "TOML support (Even Better TOML in VS Code, or any editor using taplo) then completes keys, shows",
        "their meaning and marks unknown keys and wrong types: put a first line",
        "`#:schema ./scenario.schema.json` in your scenario file after",
        "`smcspo scenarios --schema > scenario.schema.json`. In a checkout, `.taplo.toml` already maps",
        "`orchestrator/scenarios/*.toml` to the shipped schema. The schema carries the types, the allowed",
        "words and the rule column below (bounds, integers, non-empty strings, also on each number of a",
        "per-joint list); the number of joints of a per-joint list and the rules between keys remain",
        "`smcspo run`'s checks.",
    ]
    table = None
    for key in schema_keys():
        top = key.split(".")[0]
        if top != table:
            table = top
            lines += ["", f"## [{top}]", "", "| key | type | rule | default | unit | meaning |",
                      "|---|---|---|---|---|---|"]
        k = KEYS[key]
        rule = rule_text(key) or "-"
        lines.append(f"| `{key}` | {_type_text(k.type)} | {rule} | {default_of(key)} | {k.unit or '-'} | {k.meaning} |")
    return "\n".join(lines) + "\n"
