"""Reading a recording back: :func:`read_recording` into a :class:`RecordedRun` of numpy arrays.

Rerun's own reader (:class:`rerun.chunk.RrdReader`) does the parsing; the
schema version is checked. :func:`recover_recording` rewrites a file whose
writer was killed (no footer) into one ``rerun rrd verify`` accepts.
"""

from __future__ import annotations

import json
import os
import subprocess
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from smcspo.common.errors import RecordingError
from smcspo.orchestrator.recording.schema import (APPLICATION_ID, EXACT_FIELDS, EXACT_PATH, FAULTS_PATH,
                                                  FLOAT32_COMPONENT, FLOAT32_FIELDS, FLOAT32_PATH,
                                                  FLOAT32_STEP_FIELDS, PROP_END, PROP_ENVIRONMENT, PROP_METADATA,
                                                  PROP_RUN, PROP_SCENARIO, SATURATED_COMPONENT, SCHEMA_VERSION,
                                                  _rerun)
from smcspo.orchestrator.runtime.records import StepRecord


# --------------------------------------------------------------------------- #
# Reader
# --------------------------------------------------------------------------- #
@dataclass
class RecordedRun:
    """A recording read back: properties and one numpy array per recorded signal.

    Per-joint arrays have shape ``(N, n)`` (steps x joints, joint order),
    per-step arrays ``(N,)``, sorted by step. Units as in :class:`StepRecord`.
    """

    path: Path
    schema_version: int
    scenario_name: str
    scenario_text: str
    joint_names: tuple[str, ...]
    dt: float
    metadata: dict[str, Any]
    environment: dict[str, Any]
    run: dict[str, Any]
    status: str | None  # None: the run never closed (killed) - see ``complete``
    has_footer: bool
    k: np.ndarray
    signals: dict[str, np.ndarray] = field(repr=False)
    dropped_partial_steps: int = 0
    #: timed faults: entity name under ``/faults`` -> (steps, 0/1 active) as logged (its edges)
    faults: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)

    @property
    def n_steps(self) -> int:
        return int(self.k.shape[0])

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def complete(self) -> bool:
        """True when the recorder was closed (the ``end`` property exists)."""
        return self.status is not None

    def __getattr__(self, name: str) -> np.ndarray:
        signals = self.__dict__.get("signals", {})
        if name in signals:
            return signals[name]
        raise AttributeError(name)

    def step_record(self, i: int) -> StepRecord:
        """The :class:`StepRecord` of row ``i`` (``k = self.k[i]``)."""
        s = self.signals
        kwargs = {name: s[name][i].copy() for name in _joint_field_names()}
        return StepRecord(k=int(self.k[i]), t=float(s["t"][i]),
                          exchange_latency_s=float(s["exchange_latency_s"][i]),
                          step_wall_s=float(s["step_wall_s"][i]), **kwargs)


def _joint_field_names() -> list[str]:
    return list(EXACT_FIELDS) + list(FLOAT32_FIELDS) + ["saturated"]


def _first(values: Any) -> Any:
    return values[0] if isinstance(values, list) and len(values) == 1 else values


def read_recording(path: str | os.PathLike[str]) -> RecordedRun:
    """Read an smcspo ``.rrd`` file with Rerun's reader (:class:`rerun.chunk.RrdReader`).

    A file without footer (the writer was killed) is read too; steps present
    in only some entities (a batch cut by the kill) are dropped and counted in
    ``dropped_partial_steps``.

    Raises
    ------
    RecordingError
        The file does not exist, Rerun cannot read it (not an .rrd file, or
        written by an incompatible Rerun version), it is not an smcspo
        recording, its schema version is not :data:`SCHEMA_VERSION`, or its
        steps are duplicated / not contiguous.
    """
    p = Path(path)
    chunks, has_footer = _read_chunks(p)
    props, series = _collect(p, chunks)
    run = props.get(PROP_RUN)
    if run is None or run.get("application") != APPLICATION_ID:
        raise RecordingError(f"{p} is not an smcspo recording (no '{PROP_RUN}' recording property)")
    version = run.get("schema_version")
    if version != SCHEMA_VERSION:
        raise RecordingError(
            f"{p} uses recording schema version {version}, this smcspo reads version {SCHEMA_VERSION} "
            f"(written with Rerun {run.get('rerun_version')}); read it with the smcspo version that wrote it, "
            "or re-record the run")
    names = run.get("joint_names")
    joint_names = (names,) if isinstance(names, str) else tuple(names)
    n = len(joint_names)

    wanted = {(EXACT_PATH, "Scalars:scalars"): len(EXACT_FIELDS) * n + 1,
              (FLOAT32_PATH, FLOAT32_COMPONENT): len(FLOAT32_FIELDS) * n + len(FLOAT32_STEP_FIELDS),
              (FLOAT32_PATH, SATURATED_COMPONENT): n}
    gathered = {key: _gather(p, series, key, width, n) for key, width in wanted.items()}
    common, dropped = _common_steps(p, gathered)
    signals = _signals(gathered, common, n)
    end = props.get(PROP_END)
    scenario = props.get(PROP_SCENARIO, {})
    meta = props.get(PROP_METADATA, {})
    env = props.get(PROP_ENVIRONMENT, {})
    return RecordedRun(
        path=p, schema_version=int(version), scenario_name=str(run.get("scenario_name", "")),
        scenario_text=str(scenario.get("text", "")), joint_names=joint_names, dt=float(run["dt"]),
        metadata=json.loads(meta["json"]) if "json" in meta else {},
        environment=json.loads(env["json"]) if "json" in env else {},
        run=run, status=None if end is None else str(end.get("status")), has_footer=has_footer,
        k=common.astype(np.int64), signals=signals, dropped_partial_steps=dropped,
        faults={ep.removeprefix(FAULTS_PATH + "/").removesuffix("/active"): (st, v[:, 0])
                for ep, (st, v) in ((ep, _gather(p, series, (ep, c), 1, n)) for ep, c in series
                                    if ep.startswith(FAULTS_PATH + "/") and ep.endswith("/active"))})


def _read_chunks(p: Path) -> tuple[list, bool]:
    """The chunks of the smcspo recording store in ``p`` (Rerun's reader, its one chokepoint here) and
    whether the file has its footer (False: the writer was killed)."""
    rr = _rerun()
    if not p.is_file():
        raise RecordingError(f"recording {p} does not exist")
    has_footer = True
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            reader = rr.chunk.RrdReader(p)
            stores = reader.recordings()
            if not stores:
                raise RecordingError(f"{p} holds no recording (only {len(reader.blueprints())} blueprint store(s))")
            store = next((s for s in stores if s.application_id == APPLICATION_ID), stores[0])
            chunks = list(reader.stream(store=store))
        has_footer = not any("no footer" in str(w.message) for w in caught)
    except RecordingError:
        raise
    except Exception as exc:  # noqa: BLE001 - the Rerun chokepoint
        if _is_rrd_of_this_rerun(p):  # our Rerun's file, cut short (a killed writer, a copy cut off)
            raise RecordingError(
                f"Rerun {rr.__version__} cannot read {p}: {exc}. The file is a Rerun 0.41 recording cut short "
                f"(its writer was killed, or the copy is incomplete): `smcspo recover {p}` rewrites it with every "
                "intact step") from exc
        raise RecordingError(
            f"Rerun {rr.__version__} cannot read {p}: {exc}. It is not an .rrd file, or it was written by an "
            f"incompatible Rerun version (this smcspo reads files of Rerun 0.41; `rerun rrd migrate {p}` "
            "upgrades files of older versions)") from exc
    return chunks, has_footer


def _collect(p: Path, chunks) -> tuple[dict, dict]:
    """The recording properties (name -> their last row) and the per-step series of the entities
    read back: (entity, component) -> [(steps, values (m, width))] in file order."""
    props: dict[str, dict[str, Any]] = {}
    series: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
    for chunk in chunks:
        ep = chunk.entity_path
        if ep.startswith("/__properties/"):
            rows = chunk.to_record_batch().to_pylist()
            if rows:
                props[ep.removeprefix("/__properties/")] = {
                    key: _first(val) for key, val in rows[-1].items() if not key.startswith("rerun.")}
            continue
        if chunk.is_static or "step" not in chunk.timeline_names:
            continue
        if ep not in (EXACT_PATH, FLOAT32_PATH) and not ep.startswith(FAULTS_PATH + "/"):
            continue  # the viewer's copies, the 3D poses, the fault events
        rb = chunk.to_record_batch()
        for component in ("Scalars:scalars", FLOAT32_COMPONENT, SATURATED_COMPONENT):
            if component not in rb.schema.names:
                continue
            col = rb.column(component)
            offsets = col.offsets.to_numpy()
            lengths = np.diff(offsets)
            if lengths.size and not np.all(lengths == lengths[0]):
                raise RecordingError(f"{p}: entity {ep} has rows of different widths; the file is corrupt")
            width = int(lengths[0]) if lengths.size else 0
            vals = col.values.to_numpy(zero_copy_only=False)[offsets[0]:offsets[-1]].reshape(-1, max(width, 1))
            series.setdefault((ep, component), []).append((rb.column("step").to_numpy(), vals))
    return props, series


def _gather(p: Path, series: dict, key: tuple[str, str], width: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """One series' steps and values, in step order; its width checked for ``n`` joints."""
    parts = series.get(key)
    if not parts:
        return np.empty(0, dtype=np.int64), np.empty((0, width))
    steps = np.concatenate([s for s, _ in parts])
    vals = np.concatenate([v for _, v in parts])
    order = np.argsort(steps, kind="stable")
    if vals.shape[1] != width:
        raise RecordingError(f"{p}: {key[0]} ({key[1]}) has {vals.shape[1]} values per step, expected "
                             f"{width} for {n} joints")
    return steps[order], vals[order]


def _common_steps(p: Path, gathered: dict) -> tuple[np.ndarray, int]:
    """The steps every series holds (contiguous, none twice) and how many steps only some hold
    (a batch cut by a kill: dropped)."""
    for (path, _), (steps, _) in gathered.items():
        if steps.size and np.any(np.diff(steps) == 0):
            dup = int(steps[np.flatnonzero(np.diff(steps) == 0)[0]])
            raise RecordingError(f"{p}: step {dup} is recorded twice in {path}; the file is corrupt")
    step_sets = [steps for steps, _ in gathered.values()]
    common = step_sets[0]
    for st in step_sets[1:]:
        common = np.intersect1d(common, st, assume_unique=True)
    union = np.unique(np.concatenate(step_sets))
    dropped = int(union.size - common.size)
    if common.size and np.any(np.diff(common) != 1):
        gap = int(common[np.flatnonzero(np.diff(common) != 1)[0]])
        raise RecordingError(f"{p}: the steps after {gap} are missing; the file is corrupt")
    return common, dropped


def _signals(gathered: dict, common: np.ndarray, n: int) -> dict[str, np.ndarray]:
    """Every recorded signal over the ``common`` steps: exact float64 fields, float32 fields (as float64,
    exactly), ``saturated``, and the tracking error ``e = q - q_ref``."""
    def kept(key):
        steps, vals = gathered[key]
        return vals[np.isin(steps, common, assume_unique=True)]

    signals: dict[str, np.ndarray] = {}
    exact = kept((EXACT_PATH, "Scalars:scalars")).astype(np.float64, copy=False)
    for i, name in enumerate(EXACT_FIELDS):
        signals[name] = np.ascontiguousarray(exact[:, i * n:(i + 1) * n])
    signals["t"] = np.ascontiguousarray(exact[:, -1])
    f32 = kept((FLOAT32_PATH, FLOAT32_COMPONENT)).astype(np.float64)  # float32 values, exactly
    for i, name in enumerate(FLOAT32_FIELDS):
        signals[name] = np.ascontiguousarray(f32[:, i * n:(i + 1) * n])
    for i, name in enumerate(FLOAT32_STEP_FIELDS):
        signals[name] = np.ascontiguousarray(f32[:, len(FLOAT32_FIELDS) * n + i])
    signals["saturated"] = kept((FLOAT32_PATH, SATURATED_COMPONENT)).astype(bool)
    signals["error"] = signals["q"] - signals["q_ref"]  # e = q - q_ref (docs/conventions.md)
    return signals


def _is_rrd_of_this_rerun(p: Path) -> bool:
    """The file starts as Rerun 0.41 writes a recording: the ``RRF2`` magic and a header whose
    version bytes are ours (another version's file goes to ``rerun rrd migrate``)."""
    try:
        with open(p, "rb") as f:
            head = f.read(8)
    except OSError:
        return False
    return head[:4] == b"RRF2" and head[4:6] == bytes((0, 41))


# --------------------------------------------------------------------------- #
# Recovery
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class Recovered:
    """What :func:`recover_recording` did: the file written, its steps, and the steps dropped
    (present in only some entities: the batch the kill cut)."""

    path: Path
    steps: int
    dropped_partial_steps: int
    already_complete: bool


def recover_recording(path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None) -> Recovered:
    """Rewrite a recording whose writer was killed (no footer) into one ``rerun rrd verify`` accepts.

    Rerun's own ``rrd merge --continue-on-error`` (the ``rerun`` command of the rerun-sdk package)
    reads every intact message and writes them again with a footer; the result is read back
    with :func:`read_recording` and must hold the same steps before it replaces anything.
    ``out`` None: in place (through a temporary file in the same folder, then an atomic rename).
    A file that already has its footer is left as it is.
    """
    import shutil
    import sys
    import tempfile

    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"recording {p} does not exist")
    try:
        before = read_recording(p)  # RecordingError: not an .rrd, not ours
    except RecordingError:
        before = None  # e.g. the last message was cut by the kill: Rerun's merge skips it
    dest = Path(out) if out is not None else p
    if before is not None and before.has_footer:
        if dest != p:
            shutil.copyfile(p, dest)
        return Recovered(dest, before.n_steps, before.dropped_partial_steps, True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent if dest.parent.parts else ".")
    os.close(fd)
    os.unlink(tmp)  # rerun writes it anew
    try:
        proc = subprocess.run([sys.executable, "-m", "rerun_cli", "rrd", "merge", "--continue-on-error",
                               str(p), "-o", tmp], capture_output=True, text=True, timeout=600, check=False)
        if proc.returncode != 0 or not os.path.isfile(tmp):
            raise RecordingError(f"Rerun could not rewrite {p} (rerun rrd merge exited {proc.returncode}: "
                                 f"{proc.stderr.strip()[-500:]})")
        try:
            after = read_recording(tmp)
        except RecordingError as exc:
            raise RecordingError(f"{p} cannot be recovered: {exc}") from exc
        if not after.has_footer or (before is not None and after.n_steps != before.n_steps):
            raise RecordingError(f"rewriting {p} gave {after.n_steps} steps (footer: {after.has_footer}), "
                                 f"the file holds {before.n_steps if before else '?'}; {p} is left as it was")
        os.replace(tmp, dest)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return Recovered(dest, after.n_steps, after.dropped_partial_steps, False)
