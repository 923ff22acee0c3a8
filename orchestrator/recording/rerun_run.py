"""Re-running a recorded scenario closed loop, with changes (``smcspo rerun``).

A recording keeps the scenario's exact TOML text and the command-line
overrides it ran with (docs/recording.md). :func:`rerun_scenario` re-parses
them with further overrides (``plant.kind="fmu"``, ``controller.eps_o=0.1``,
...) appended, so the new run is the recorded one with exactly those changes;
the caller runs it through the normal runtime and records it with
:func:`rerun_metadata` naming the source and the changes.
:func:`reproduction` says whether a re-run that changes nothing that
determines the trajectory reproduced the source bit for bit.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smcspo.common.errors import RecordingError, ScenarioError
from smcspo.orchestrator.recording import RecordedRun


def recorded_source(run: RecordedRun) -> str | None:
    """The scenario file the recorded run was loaded from (``metadata["scenario_source"]``), if it was a file."""
    source = run.metadata.get("scenario_source")
    return source if isinstance(source, str) and source and not source.startswith("<") else None


def rerun_scenario(run: RecordedRun, changes: list[str] | tuple[str, ...] = ()):
    """The recorded scenario with ``changes`` (``table.key=value`` strings) applied after the recorded overrides.

    Relative paths in the text resolve against the recorded scenario file's
    folder, as they did when the run was recorded. The returned scenario's
    ``source`` is that recorded file and its ``overrides`` the recorded ones
    followed by ``changes``, so a re-run of a re-run keeps the whole chain.

    Raises
    ------
    ScenarioError
        No scenario text in the recording, invalid TOML, or an invalid change
        (unknown key, bad value), named as ``smcspo run --set`` would.
    """
    from smcspo.orchestrator.recording.replay import recorded_scenario

    recorded = tuple(str(o) for o in run.metadata.get("overrides") or ())
    changed = dataclasses.replace(run, metadata={**run.metadata, "overrides": list(recorded) + list(changes)})
    scn = recorded_scenario(changed)
    return dataclasses.replace(scn, source=recorded_source(run) or f"<recording {run.path}>")


def physics_unchanged(run: RecordedRun, scn) -> bool:
    """True when ``scn`` determines the same trajectory as the recorded scenario re-parsed now.

    Compares :meth:`Scenario.sha256` (robot, plant and its options, dt,
    duration, initial state, reference, controller table, actuation delay).
    """
    from smcspo.orchestrator.recording.replay import recorded_scenario

    try:
        return recorded_scenario(run).sha256() == scn.sha256()
    except ScenarioError:  # the recorded scenario no longer parses as it is: the changes made it run
        return False


def rerun_metadata(run: RecordedRun, changes: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """Recording metadata naming the source recording and the changes of a re-run."""
    return {"rerun_of": str(run.path.resolve()), "rerun_of_run_id": run.metadata.get("run_id"),
            "rerun_of_trajectory_sha256": trajectory_sha256(run.q), "rerun_changes": list(changes)}


def default_rerun_path(run: RecordedRun) -> Path:
    """``<source folder>/<source stem>-rerun-<UTC>.rrd``."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return run.path.with_name(f"{run.path.stem}-rerun-{stamp}.rrd")


def check_output_path(run: RecordedRun, out: str | Path) -> Path:
    """``out`` as a Path; a :class:`RecordingError` if it is the source recording itself."""
    p = Path(out)
    if p.exists() and p.resolve() == run.path.resolve():
        raise RecordingError(f"--out {out} is the recording being re-run; give the re-run another file")
    return p


def trajectory_sha256(q: np.ndarray) -> str:
    """sha256 of ``q`` (float64 little-endian, step-major): the ``trajectory_sha256`` of ``smcspo run``."""
    return hashlib.sha256(np.ascontiguousarray(q, dtype="<f8").tobytes()).hexdigest()


@dataclass(frozen=True)
class Reproduction:
    """A re-run's measured ``q`` against the source recording's.

    Attributes
    ----------
    steps : int
        Steps compared: those both runs hold, from step 0.
    source_steps, rerun_steps : int
        Steps of the source recording and of the re-run.
    identical : bool
        Same step count and ``q`` equal bit for bit (``trajectory_sha256`` equal).
    source_sha256, rerun_sha256 : str
        ``trajectory_sha256`` of the source and of the re-run (over all their steps).
    first_step : int or None
        First step where ``q`` differs (None: none within the common steps).
    max_abs_q_deg : float
        Largest ``|q_rerun - q_source|`` over the common steps, deg.
    """

    steps: int
    source_steps: int
    rerun_steps: int
    identical: bool
    source_sha256: str
    rerun_sha256: str
    first_step: int | None
    max_abs_q_deg: float

    @property
    def source_reproduced(self) -> bool:
        """Every step the source holds reproduced bit for bit (a source cut short may hold fewer)."""
        return self.identical or (self.first_step is None and self.steps == self.source_steps)

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "source_reproduced": self.source_reproduced}


def reproduction(run: RecordedRun, q_rerun: np.ndarray) -> Reproduction:
    """Compare the measured ``q`` (N, n) of a re-run with the source recording's, step by step from 0."""
    if q_rerun.ndim != 2 or q_rerun.shape[1] != run.n_joints:
        raise ScenarioError(f"the re-run has {q_rerun.shape[-1]} joints, {run.path} has {run.n_joints}")
    m = min(run.n_steps, q_rerun.shape[0])
    diff = np.abs(q_rerun[:m] - run.q[:m])
    bad = np.flatnonzero(np.any(diff != 0, axis=1))
    src, new = trajectory_sha256(run.q), trajectory_sha256(q_rerun)
    return Reproduction(steps=m, source_steps=run.n_steps, rerun_steps=int(q_rerun.shape[0]),
                        identical=src == new, source_sha256=src, rerun_sha256=new,
                        first_step=int(run.k[bad[0]]) if bad.size else None,
                        max_abs_q_deg=float(np.degrees(diff.max())) if diff.size else 0.0)


def format_reproduction(run: RecordedRun, res: Reproduction) -> str:
    """One or two lines saying whether the re-run reproduced the source."""
    if res.identical:
        return f"reproduces {run.path} bit for bit (trajectory_sha256 {res.rerun_sha256})"
    if res.source_reproduced:
        status = run.status if run.complete else "never closed"
        return (f"{run.path} holds {run.n_steps} steps (status: {status}), the re-run {res.rerun_steps}; the "
                f"{res.steps} steps both hold are identical bit for bit")
    where = "" if res.first_step is None else f", first at step {res.first_step}"
    return (f"DOES NOT reproduce {run.path}: q differs by up to {res.max_abs_q_deg:.3g} deg over "
            f"{res.steps} steps{where} (source trajectory_sha256 {res.source_sha256}, re-run "
            f"{res.rerun_sha256}); a file the scenario reads (identified J/B, an FMU) or the code "
            "changed since the recording was made")
