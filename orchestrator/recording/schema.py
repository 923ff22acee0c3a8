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
SCHEMA_VERSION = 2


#: Rerun application id of every smcspo recording.
APPLICATION_ID = "smcspo-cosim"


#: Default number of steps buffered between two writes to the file. It bounds
#: what a SIGKILL of the orchestrator can lose (0.5 s of simulated time at 2 ms).
DEFAULT_FLUSH_EVERY = 250


#: Default decimation of the 3D robot's joint transforms: one pose every this
#: many steps (every 40 ms of simulated time at 2 ms, also the rows of /view; the joint angles
#: themselves are recorded at every step).
DEFAULT_ROBOT_EVERY = 20


#: Per-joint :class:`StepRecord` fields at full precision (float64, every step): what replaying
#: the controller (its inputs) and the plant (the torques), the report and ``smcspo compare``
#: read. One ``Scalars`` entity, :data:`EXACT_PATH`, holds them all: instance ``i * n + j`` is
#: field ``i`` of joint ``j``, and the last instance is ``t`` (one row per step: a Rerun row
#: costs about 30 bytes of row id and index beside its values, so one entity, not one per signal).
EXACT_FIELDS: tuple[str, ...] = ("q", "q_ref", "qd", "qd_ref", "qdd_ref", "tau_cmd", "tau", "tau_applied", "lambda_d")


EXACT_PATH = "/exact"


#: Per-joint fields stored as float32 (every step): the controller's internal signals, which no
#: replay feeds back and whose last digits say nothing (``smcspo replay --controller --check``
#: compares them at float32). Component ``smcspo:float32`` of :data:`FLOAT32_PATH` (field ``i`` of
#: joint ``j`` at ``i * n + j``, then :data:`FLOAT32_STEP_FIELDS`); ``saturated`` is the bool
#: component ``smcspo:saturated`` of the same entity. Rerun plots only float64 scalars, so these
#: are not drawn; the viewer's copies are in :data:`VIEW_PATH`.
FLOAT32_FIELDS: tuple[str, ...] = ("xhat1", "xhat2", "xhat3", "psi_hat", "s_hat", "lambda_hat", "cost", "cost_hp")


FLOAT32_STEP_FIELDS: tuple[str, ...] = ("exchange_latency_s", "step_wall_s")


FLOAT32_PATH = "/float32"


FLOAT32_COMPONENT = "smcspo:float32"


SATURATED_COMPONENT = "smcspo:saturated"


#: What the viewer draws besides :data:`EXACT_PATH`: one ``Scalars`` entity, every ``robot_every``
#: steps (40 ms at the defaults), float64, each quantity in the unit its panel title names
#: (deg for positions and errors, as the PNG plots): (name, unit) in instance order, joint-major
#: within each (instance ``i * n + j``).
VIEW_FIELDS: tuple[tuple[str, str], ...] = (("q", "deg"), ("q_ref", "deg"), ("error", "deg"), ("lambda_hat", "1/s"),
                                            ("cost", "cost unit"))


VIEW_PATH = "/view"


#: Line colours (RGB) and widths in the per-joint ES panels: ``lambda_d`` (the gain in
#: force, dither included) thin and light so that ``lambda_hat`` reads through it.
ES_STYLE: dict[str, tuple[tuple[int, int, int], float]] = {
    "lambda_d": ((170, 170, 170), 1.0), "lambda_hat": ((44, 160, 44), 2.5), "cost": ((148, 103, 189), 1.5)}


#: Colours of the joints in panels of every joint (matplotlib's tab10).
JOINT_COLORS: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
    (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))


def controller_setting(scenario_text: str, key: str, default: str, overrides=()) -> str:
    """``[controller] key`` of a scenario's TOML text with its ``controller.key=value`` overrides
    applied (the last wins), or ``default``."""
    import tomllib

    try:
        value = tomllib.loads(scenario_text or "").get("controller", {}).get(key, default)
    except (tomllib.TOMLDecodeError, AttributeError):
        value = default
    for o in overrides or ():
        name, _, text = str(o).partition("=")
        if name.strip() == f"controller.{key}":
            value = text.strip().strip('"').strip("'")
    return str(value)


#: The unit of the ES cost ``J`` of each cost function (docs/conventions.md, "Cost functions"),
#: with ``{u}`` the unit of its errors (``rad`` or ``deg``): ``g`` adds the error and its rates
#: as numbers in that unit (and that unit per second), as the paper does.
COST_UNITS = {"es": "{u}^2", "ie": "{u}", "ise": "{u}^2", "tise": "s {u}^2"}


def cost_unit_label(scenario_text: str, overrides=()) -> str:
    """The unit of a run's ES cost, e.g. ``s rad^2`` for the default ``tise`` cost with errors in rad."""
    cost = controller_setting(scenario_text, "cost", "tise", overrides)
    unit = controller_setting(scenario_text, "cost_unit", "rad", overrides)
    return COST_UNITS.get(cost, "{u}-based").format(u=unit)


def cycles_of(scenario_text: str) -> bool:
    """Whether a scenario's TOML text has a ``[trajectory] kind = "cycles"`` (a periodic task)."""
    import tomllib

    try:
        return tomllib.loads(scenario_text or "").get("trajectory", {}).get("kind") == "cycles"
    except (tomllib.TOMLDecodeError, AttributeError):
        return False


#: Per-step scalars of a StepRecord, in the order of the logging buffer's columns after ``k``
#: (``t`` is the last instance of :data:`EXACT_PATH`, the others are in :data:`FLOAT32_PATH`).
STEP_FIELDS: tuple[str, ...] = ("t", "exchange_latency_s", "step_wall_s")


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


_PACKAGES = ("smcspo-cosim", "numpy", "rerun-sdk", "pybullet", "mujoco", "fmpy", "eclipse-zenoh",
             "matplotlib", "scipy", "pin")


_BOOL_FIELDS = frozenset({"saturated"})


#: Every per-joint StepRecord field, in the order of the logging buffer's columns.
#: The float ones first, ``saturated`` (bool) last: one buffered row is their raw bytes.
_JOINT_FIELDS: tuple[str, ...] = EXACT_FIELDS + FLOAT32_FIELDS + ("saturated",)


_FLOAT_INDEX = {name: i for i, name in enumerate(_JOINT_FIELDS[:-1])}


_F8_SET = {np.dtype(np.float64)}


_STEP_INDEX = {name: i + 1 for i, name in enumerate(STEP_FIELDS)}  # column 0 is k


_tobytes = np.ndarray.tobytes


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

