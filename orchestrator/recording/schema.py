"""What a recording holds: entity paths, property names, the schema version, and the run's provenance.

The layout of every ``.rrd`` file the project writes (docs/recording.md has
the table). Units are SI (docs/conventions.md): rad, rad/s, N m, s. The Rerun
SDK itself is imported only through :func:`_rerun` (the Rerun chokepoint).
"""

from __future__ import annotations

import datetime as _dt
import json
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from smcspo.common.errors import RecordingError

#: Version of the entity/property layout written by this module (docs/recording.md).
#: Bump it whenever an entity path, a component or a property key changes meaning.
SCHEMA_VERSION = 1


#: Rerun application id of every smcspo recording.
APPLICATION_ID = "smcspo-cosim"


#: Default number of steps buffered between two writes to the file. It bounds
#: what a SIGKILL of the orchestrator can lose (0.5 s of simulated time at 2 ms).
DEFAULT_FLUSH_EVERY = 250


#: Default decimation of the 3D robot's joint transforms: one pose every this
#: many steps (every 20 ms of simulated time at 2 ms; the joint angles
#: themselves are recorded at every step).
DEFAULT_ROBOT_EVERY = 10


#: Per-joint :class:`StepRecord` fields recorded as one entity with one
#: instance per joint (joint order), with their entity path. ``q`` and
#: ``q_ref`` are additionally split per joint (see :data:`PER_JOINT_FIELDS`).
MULTI_JOINT_FIELDS: tuple[tuple[str, str], ...] = (
    ("qd", "/state/qd"),
    ("qd_ref", "/reference/qd_ref"),
    ("qdd_ref", "/reference/qdd_ref"),
    ("tau_cmd", "/torque/tau_cmd"),
    ("tau", "/torque/tau"),
    ("tau_applied", "/torque/tau_applied"),
    ("saturated", "/torque/saturated"),
    ("xhat1", "/observer/xhat1"),
    ("xhat2", "/observer/xhat2"),
    ("xhat3", "/observer/xhat3"),
    ("psi_hat", "/observer/psi_hat"),
    ("s_hat", "/observer/s_hat"),
    ("lambda_d", "/es/lambda_d"),
    ("lambda_hat", "/es/lambda_hat"),
    ("cost", "/es/cost"),
    ("cost_hp", "/es/cost_hp"),
)


#: Derived per-joint signal: ``e = q - q_ref`` (rad), docs/conventions.md.
ERROR_PATH = "/tracking/error"


#: Per-joint fields recorded as one single-scalar entity per joint, so the
#: blueprint can put ``q`` and ``q_ref`` of one joint in one panel.
PER_JOINT_FIELDS: tuple[str, ...] = ("q", "q_ref")


#: ES signals recorded a second time as one single-scalar entity per joint
#: (``/joints/<joint>/<field>``, beside their ``/es/...`` entity of all joints), so the
#: blueprint can give each joint one ``lambda_d``/``lambda_hat`` panel and one cost panel.
PER_JOINT_ES_FIELDS: tuple[str, ...] = ("lambda_d", "lambda_hat", "cost")


#: Line colours (RGB) and widths in the per-joint ES panels: ``lambda_d`` (the gain in
#: force, dither included) thin and light so that ``lambda_hat`` reads through it.
ES_STYLE: dict[str, tuple[tuple[int, int, int], float]] = {
    "lambda_d": ((170, 170, 170), 1.0), "lambda_hat": ((44, 160, 44), 2.5), "cost": ((148, 103, 189), 1.5)}


def cost_unit_of(scenario_text: str) -> str:
    """``rad`` or ``deg``: the ``[controller] cost_unit`` of a scenario's TOML text (default rad)."""
    import tomllib

    try:
        return str(tomllib.loads(scenario_text or "").get("controller", {}).get("cost_unit", "rad"))
    except (tomllib.TOMLDecodeError, AttributeError):
        return "rad"


def cycles_of(scenario_text: str) -> bool:
    """Whether a scenario's TOML text has a ``[trajectory] kind = "cycles"`` (a periodic task)."""
    import tomllib

    try:
        return tomllib.loads(scenario_text or "").get("trajectory", {}).get("kind") == "cycles"
    except (tomllib.TOMLDecodeError, AttributeError):
        return False


#: Per-step scalars: StepRecord field -> entity path.
STEP_FIELDS: tuple[tuple[str, str], ...] = (
    ("t", "/timing/t"),
    ("exchange_latency_s", "/timing/exchange_latency_s"),
    ("step_wall_s", "/timing/step_wall_s"),
)


#: Timed faults of the scenario: ``/faults/<i>_<signal>_<kind>_j<joint>/active``, a 0/1
#: step series (1 while the fault acts), and ``/faults/<i>_.../event``, a text entry at the
#: first and one past the last active step.
FAULTS_PATH = "/faults"


#: A ``cycles`` trajectory's one point per completed cycle (orchestrator.recording.cycles):
#: ``/cycles/cost`` (the cycle's mean ES cost ``J``, cost units) and ``/cycles/lambda_d`` (1/s),
#: at the cycle's last step, on the ``step``, ``sim_time`` and ``cycle`` (1-based) timelines.
CYCLES_PATH = "/cycles"


#: Entity under which the URDF robot model is logged (static).
ROBOT_PATH = "/robot"


#: Entity holding the animated joint transforms (one row per joint per pose).
ROBOT_JOINTS_PATH = "/robot/joint_transforms"


#: Entity holding the URDF's static transforms.
ROBOT_TF_STATIC_PATH = "/robot/tf_static"


#: Line colours (RGB) of ``q`` and ``q_ref`` in every joint's panel.
Q_COLOR = (31, 119, 180)


Q_REF_COLOR = (255, 127, 14)


#: Names of the recording properties (``/__properties/<name>``).
PROP_RUN = "smcspo"


PROP_SCENARIO = "scenario"


PROP_METADATA = "metadata"


PROP_ENVIRONMENT = "environment"


PROP_END = "end"


_PACKAGES = ("smcspo-cosim", "numpy", "rerun-sdk", "pybullet", "fmpy", "eclipse-zenoh",
             "matplotlib", "scipy", "pin")


_BOOL_FIELDS = frozenset({"saturated"})


#: Every per-joint StepRecord field, in the order of the logging buffer's columns.
#: The float ones first, ``saturated`` (bool) last: one buffered row is their raw bytes.
_JOINT_FIELDS: tuple[str, ...] = tuple(
    name for name, _ in MULTI_JOINT_FIELDS if name not in _BOOL_FIELDS) + PER_JOINT_FIELDS + ("saturated",)


_FLOAT_INDEX = {name: i for i, name in enumerate(_JOINT_FIELDS[:-1])}


_F8_SET = {np.dtype(np.float64)}


_STEP_INDEX = {name: i + 1 for i, (name, _) in enumerate(STEP_FIELDS)}  # column 0 is k


_tobytes = np.ndarray.tobytes


def joint_path(joint_name: str, field_name: str) -> str:
    """Entity path of a per-joint single-scalar signal (``q`` or ``q_ref``)."""
    return f"/joints/{joint_name}/{field_name}"


def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _rerun():
    """Import Rerun lazily (it is heavy) and turn an import failure into RecordingError."""
    try:
        import rerun as rr
    except ImportError as exc:  # pragma: no cover - rerun-sdk is a hard dependency
        raise RecordingError(
            f"cannot import the Rerun SDK ({exc}); install rerun-sdk==0.41.* (pip install -e .)"
        ) from exc
    return rr


def package_versions() -> dict[str, str]:
    """Installed versions of the packages a run depends on (``""`` when absent)."""
    from importlib import metadata as md

    out: dict[str, str] = {}
    for name in _PACKAGES:
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = ""
    return out


def git_commit() -> tuple[str, bool]:
    """``(commit, dirty)`` of the source tree this package runs from, or ``("", False)``."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return "", False
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                              capture_output=True, text=True, timeout=5, check=False)
        if head.returncode != 0:
            return "", False
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=5, check=False)
        return head.stdout.strip(), bool(status.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return "", False


def _json_default(obj: Any) -> Any:
    """JSON for numpy arrays/scalars and paths in metadata; ``str`` for anything else."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    return str(obj)


def _property_values(values: Mapping[str, Any]) -> dict[str, Any]:
    """Values Rerun's ``AnyValues`` can hold: str/bool/int/float or flat lists of them.

    ``None`` is dropped; anything else (dicts, mixed lists, objects) is stored
    as its JSON text. The exact caller dict is always kept in ``json`` too.
    """
    out: dict[str, Any] = {}
    for key, val in values.items():
        if val is None:
            continue
        if isinstance(val, (bool, int, float, str)):
            out[key] = val
        elif isinstance(val, (list, tuple)) and val and all(isinstance(v, str) for v in val):
            out[key] = list(val)
        elif (isinstance(val, (list, tuple)) and val
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in val)):
            out[key] = [float(v) for v in val]
        else:
            out[key] = json.dumps(val, default=_json_default, sort_keys=True)
    return out

