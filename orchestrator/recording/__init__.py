"""Recording: runs to Rerun ``.rrd`` files and back, replays and reports.

- :mod:`.schema`: what a recording holds (entity paths, properties, schema
  version, provenance); the Rerun chokepoint.
- :mod:`.recorder`: :class:`Recorder` writes one run.
- :mod:`.reader`: :func:`read_recording` reads one back as numpy arrays.
- :mod:`.robot_view`: the 3D arm and the viewer blueprint.
- :mod:`.replay`: re-drive a plant or a controller from a recording; open the viewer.
- :mod:`.report`: per-joint figures and plots of a recording.
- :mod:`.rerun_run`: the recorded scenario again, with changes, for ``smcspo rerun``.
- :mod:`.compare`: runs side by side, aligned on ``step``.

May import :mod:`orchestrator.runtime` and the layers below it (fmu, plant,
controller, common); nothing above (experiments, bench, commands).
The names of the first four modules are re-exported here.
"""

from smcspo.orchestrator.recording.schema import (
    SCHEMA_VERSION, APPLICATION_ID, DEFAULT_FLUSH_EVERY, DEFAULT_ROBOT_EVERY, EXACT_FIELDS, EXACT_PATH,
    FLOAT32_FIELDS, FLOAT32_STEP_FIELDS, FLOAT32_PATH, VIEW_FIELDS, VIEW_PATH, STEP_FIELDS, ROBOT_PATH,
    ROBOT_JOINTS_PATH, ROBOT_TF_STATIC_PATH, Q_COLOR, Q_REF_COLOR, PROP_RUN, PROP_SCENARIO, PROP_METADATA,
    PROP_ENVIRONMENT, PROP_END, package_versions, git_commit)
from smcspo.orchestrator.recording.robot_view import robot_view_eye, build_blueprint
from smcspo.orchestrator.recording.recorder import Recorder
from smcspo.orchestrator.recording.reader import RecordedRun, Recovered, read_recording, recover_recording

__all__ = [
    "SCHEMA_VERSION",
    "APPLICATION_ID",
    "DEFAULT_FLUSH_EVERY",
    "DEFAULT_ROBOT_EVERY",
    "EXACT_FIELDS",
    "EXACT_PATH",
    "FLOAT32_FIELDS",
    "FLOAT32_STEP_FIELDS",
    "FLOAT32_PATH",
    "VIEW_FIELDS",
    "VIEW_PATH",
    "STEP_FIELDS",
    "ROBOT_PATH",
    "ROBOT_JOINTS_PATH",
    "ROBOT_TF_STATIC_PATH",
    "Q_COLOR",
    "Q_REF_COLOR",
    "PROP_RUN",
    "PROP_SCENARIO",
    "PROP_METADATA",
    "PROP_ENVIRONMENT",
    "PROP_END",
    "package_versions",
    "git_commit",
    "robot_view_eye",
    "build_blueprint",
    "Recorder",
    "RecordedRun",
    "Recovered",
    "read_recording",
    "recover_recording",
]
