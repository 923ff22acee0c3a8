"""Campaigns: parameter sweeps and Monte Carlo studies of full runs, as one table of results.

A sweep SPEC is TOML::

    [sweep]
    scenario = "default"                 # shipped name, or a scenario file (relative to the SPEC)
    set = ["time.duration=3.0"]          # optional: overrides applied to every point
    description = "..."                  # optional

    [grid]                               # full factorial, last key fastest
    "controller.lambda_d_ini" = [20.0, 60.0, 150.0]
    "robot.name" = ["kuka_iiwa", "indy7"]

    [random]                             # Monte Carlo: `samples` draws of every key
    samples = 8
    seed = 1
    "controller.eps_o" = { uniform = [0.02, 0.1] }
    "plant.gravity" = { normal = [9.81, 0.05] }     # mean, standard deviation
    "controller.cost" = { choice = ["tise", "ise"] }

Any scenario key (``table.key`` as in ``smcspo run --set``) can be swept,
``robot.name`` and ``plant.kind`` included; keys may also be written as
nested TOML tables (``[grid.controller] lambda_d_ini = [...]``). With both
tables, every grid cell is run with the same ``samples`` random draws
(common random numbers, so the cells compare draw by draw); the draws come
from ``numpy.random.default_rng(seed)``. Points are numbered ``0 .. N-1``:
``cell * samples + sample``.

Every point is checked exactly as ``smcspo run`` checks a scenario (the
scenario loaded with the point's overrides) before anything runs; a bad SPEC,
key or value is one :class:`~common.errors.ScenarioError` naming the SPEC,
the point and the reason. Each point is then a full run through the
project's runtime: in-process by default (:func:`run_point` on a worker:
plant, controller and orchestrator on threads of the worker process, the
same code and numbers as ``smcspo run --in-process``), or through Zenoh
(``distributed``: ``smcspo run`` as a subprocess of the worker, which starts
its plant and controller processes).

The results (``DIR/results.parquet``, ``DIR/results.csv``) hold one row per
point, written again after every finished point, so an interrupted sweep
keeps what it finished and ``--resume DIR`` runs only the rest. Columns:
``point``; one per swept key, named by the key; ``status`` (``completed``;
``aborted``: the run stopped early, e.g. diverged or a deadline missed;
``failed``: the point raised before or around its run; ``lost``: the
engine could not run it, e.g. it killed every worker it was given);
``error``; ``trajectory_sha256``; ``wall_time_s`` (the run) and
``point_wall_time_s`` (building plant and controller, run, recording);
``worker``; every other field of the ``smcspo run --json`` summary
(nested ones as ``table.field``), and every per-joint figure as
``joint_<i>.<figure>`` (joints numbered from 1 in the plant's order; their
names in ``joint_names``), whatever figures the summary holds.
"""

from __future__ import annotations

import copy
import datetime as _dt
import hashlib
import itertools
import json
import math
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import tomllib
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smcspo.common.errors import ParticipantError, ScenarioError, SmcspoError
from smcspo.orchestrator.recording.export import Column, cell_text, read_table, toml_literal, write_table

#: Tables of a SPEC and the keys of its [sweep] table.
SPEC_TABLES = ("sweep", "grid", "random")
SWEEP_KEYS = ("scenario", "set", "description")
DISTRIBUTIONS = ("uniform", "normal", "choice")
#: Scenario tables a sweep may not vary (it decides them: --record, the per-point run ids).
FORBIDDEN_TABLES = ("recording",)

#: Point statuses (the ``status`` column).
STATUSES = ("completed", "aborted", "failed", "lost")

#: Columns before the swept keys, and the first ones after them.
HEAD_COLUMNS = ("point",)
RESULT_COLUMNS = ("status", "error", "trajectory_sha256", "wall_time_s", "point_wall_time_s", "worker",
                  "recording", "run_id", "joint_names")

RESULTS_PARQUET = "results.parquet"
RESULTS_CSV = "results.csv"
SPEC_COPY = "spec.toml"
SWEEP_META = "sweep.json"


# --------------------------------------------------------------------------- #
# SPEC
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class Distribution:
    """How ``[random]`` draws one key: ``uniform [lo, hi]``, ``normal [mu, sigma]`` or ``choice [...]``."""

    key: str
    kind: str
    params: tuple


@dataclass(frozen=True)
class SweepSpec:
    """A parsed SPEC (see the module docstring); ``text`` is the file as written."""

    path: Path
    text: str
    scenario: str
    base_overrides: tuple[str, ...]
    description: str
    grid: tuple[tuple[str, tuple], ...]
    samples: int
    seed: int
    random: tuple[Distribution, ...]

    @property
    def keys(self) -> tuple[str, ...]:
        """The swept keys, grid first, in the order the SPEC gives them."""
        return tuple(k for k, _ in self.grid) + tuple(d.key for d in self.random)

    @property
    def n_points(self) -> int:
        cells = math.prod(len(v) for _, v in self.grid) if self.grid else 1
        return cells * (self.samples if self.random else 1)

    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()


@dataclass(frozen=True)
class Point:
    """One run of a sweep: its number, the swept values, and the ``table.key=value`` overrides."""

    index: int
    values: dict
    overrides: tuple[str, ...]

    def describe(self) -> str:
        return ", ".join(f"{k}={toml_literal(v)}" for k, v in self.values.items())


def _flatten(table: dict, prefix: str, is_leaf: Callable[[Any], bool]) -> list[tuple[str, Any]]:
    out = []
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and not is_leaf(v):
            out += _flatten(v, f"{key}.", is_leaf)
        else:
            out.append((key, v))
    return out


def _is_distribution(v: Any) -> bool:
    return isinstance(v, dict) and any(k in DISTRIBUTIONS for k in v)


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def load_spec(path: str | os.PathLike[str], text: str | None = None, base_dir: Path | None = None) -> SweepSpec:
    """Read and check a SPEC file; ScenarioError naming the file, the key and the reason.

    ``text`` replaces the file's contents (a resumed sweep reads its copy);
    ``base_dir`` is where a relative ``sweep.scenario`` path is looked up
    (default: the SPEC's directory).
    """
    p = Path(path)
    where = str(p)
    if text is None:
        try:
            text = p.read_text()
        except OSError as exc:
            raise ScenarioError(f"sweep SPEC {where}: cannot read: {exc.strerror or exc}") from exc
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: not valid TOML: {exc}") from exc
    for t in raw:
        if t not in SPEC_TABLES:
            raise ScenarioError(f"{where}: unknown table [{t}]; a sweep SPEC has [sweep], [grid] and [random]")
        if not isinstance(raw[t], dict):
            raise ScenarioError(f"{where}: {t!r} must be a table ([{t}])")

    sw = raw.get("sweep", {})
    for k in sw:
        if k not in SWEEP_KEYS:
            raise ScenarioError(f"{where}: unknown key sweep.{k}; [sweep] takes {', '.join(SWEEP_KEYS)}")
    scenario = sw.get("scenario", "default")
    if not isinstance(scenario, str) or not scenario:
        raise ScenarioError(f"{where}: sweep.scenario must be a scenario name or file, got {scenario!r}")
    base = base_dir if base_dir is not None else p.resolve().parent
    if (base / scenario).is_file():
        scenario = str((base / scenario).resolve())
    base_set = sw.get("set", [])
    if not isinstance(base_set, list) or not all(isinstance(s, str) and "=" in s for s in base_set):
        raise ScenarioError(f"{where}: sweep.set must be a list of \"table.key=value\" strings, got {base_set!r}")
    description = sw.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(f"{where}: sweep.description must be a string")

    grid = []
    for key, values in _flatten(raw.get("grid", {}), "", lambda v: False):
        if not isinstance(values, list) or not values:
            raise ScenarioError(f"{where}: grid {key!r} must be a non-empty list of values, got {values!r}")
        grid.append((key, tuple(values)))

    rnd = dict(raw.get("random", {}))
    samples = rnd.pop("samples", None)
    seed = rnd.pop("seed", 0)
    dists = []
    for key, d in _flatten(rnd, "", _is_distribution):
        if not _is_distribution(d) or len(d) != 1:
            raise ScenarioError(f"{where}: random {key!r} must be one of {{ uniform = [lo, hi] }}, "
                                f"{{ normal = [mu, sigma] }}, {{ choice = [...] }}, got {d!r}")
        kind, prm = next(iter(d.items()))
        if not isinstance(prm, list):
            raise ScenarioError(f"{where}: random {key!r}: {kind} takes a list, got {prm!r}")
        if kind == "uniform" and not (len(prm) == 2 and all(map(_finite, prm)) and prm[0] <= prm[1]):
            raise ScenarioError(f"{where}: random {key!r}: uniform = [lo, hi] takes two finite numbers, lo <= hi; "
                                f"got {prm!r}")
        if kind == "normal" and not (len(prm) == 2 and all(map(_finite, prm)) and prm[1] >= 0):
            raise ScenarioError(f"{where}: random {key!r}: normal = [mu, sigma] takes two finite numbers, "
                                f"sigma >= 0; got {prm!r}")
        if kind == "choice" and not prm:
            raise ScenarioError(f"{where}: random {key!r}: choice takes a non-empty list")
        dists.append(Distribution(key, kind, tuple(prm)))
    if dists or samples is not None:
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise ScenarioError(f"{where}: random.samples must be an integer >= 1 (how many draws), got {samples!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ScenarioError(f"{where}: random.seed must be an integer >= 0, got {seed!r}")
        if not dists:
            raise ScenarioError(f"{where}: [random] draws {samples} samples of no key; add e.g. "
                                '"controller.eps_o" = { uniform = [0.02, 0.1] }')
    if not grid and not dists:
        raise ScenarioError(f"{where}: the SPEC sweeps nothing: give a [grid] and/or a [random] table")

    keys = [k for k, _ in grid] + [d.key for d in dists]
    base_keys = {s.partition("=")[0].strip() for s in base_set}
    for k in keys:
        if "." not in k:
            raise ScenarioError(f"{where}: swept key {k!r} must be table.key, e.g. controller.lambda_d_ini "
                                "(quote it in TOML: \"controller.lambda_d_ini\" = [...])")
        if k.split(".")[0] in FORBIDDEN_TABLES:
            raise ScenarioError(f"{where}: {k!r} cannot be swept: the sweep decides recording (--record)")
        if keys.count(k) > 1:
            raise ScenarioError(f"{where}: {k!r} is swept twice (in [grid] and [random]?); keep one")
        if k in base_keys:
            raise ScenarioError(f"{where}: {k!r} is both swept and set in sweep.set; keep one")
    return SweepSpec(path=p, text=text, scenario=scenario, base_overrides=tuple(base_set),
                     description=description, grid=tuple(grid), samples=int(samples or 1), seed=int(seed),
                     random=tuple(dists))


def points(spec: SweepSpec) -> list[Point]:
    """Every point of ``spec``, numbered (see the module docstring)."""
    cells = list(itertools.product(*(v for _, v in spec.grid))) if spec.grid else [()]
    draws: list[dict] = [{}]
    if spec.random:
        rng = np.random.default_rng(spec.seed)
        draws = []
        for _ in range(spec.samples):
            d = {}
            for dist in spec.random:
                if dist.kind == "uniform":
                    d[dist.key] = float(rng.uniform(dist.params[0], dist.params[1]))
                elif dist.kind == "normal":
                    d[dist.key] = float(rng.normal(dist.params[0], dist.params[1]))
                else:
                    d[dist.key] = copy.deepcopy(dist.params[int(rng.integers(len(dist.params)))])
            draws.append(d)
    out = []
    for cell in cells:
        for draw in draws:
            values = {k: v for (k, _), v in zip(spec.grid, cell)}
            values.update(draw)
            ov = tuple(f"{k}={toml_literal(v)}" for k, v in values.items())
            out.append(Point(len(out), values, ov))
    return out


def check_points(spec: SweepSpec, pts: Sequence[Point]) -> list:
    """Load and check the scenario of every point, as ``smcspo run`` would; return the Scenarios.

    Raises ScenarioError naming the SPEC and the first bad point.
    """
    from smcspo.orchestrator.runtime.scenario import check_scenario_runs, load_scenario

    out = []
    for pt in pts:
        try:
            scn = load_scenario(spec.scenario, list(spec.base_overrides) + list(pt.overrides))
            check_scenario_runs(scn)
        except SmcspoError as exc:
            raise ScenarioError(f"{spec.path}: point {pt.index} ({pt.describe()}): {exc}") from exc
        out.append(scn)
    return out


# --------------------------------------------------------------------------- #
# One point (runs on a worker)
# --------------------------------------------------------------------------- #
def run_point(scn, run_id: str, distributed: bool = False, record: bool = False) -> dict:
    """Run one point to the end; never raises for the point's own failures.

    Returns ``{"status", "error", "summary" (the run's --json summary or None),
    "point_wall_time_s", "rrd" (the recording's bytes when ``record``, else None)}``.
    The recording travels back as bytes, so workers need no file system in
    common with the client.
    """
    t0 = time.perf_counter()
    tmp = tempfile.mkdtemp(prefix="smcspo-point-") if record else None
    rrd_path = os.path.join(tmp, "point.rrd") if tmp else None
    out = {"status": "failed", "error": "", "summary": None, "point_wall_time_s": float("nan"), "rrd": None}
    try:
        if distributed:
            summary = _run_through_zenoh(scn, run_id, rrd_path)
        else:
            summary = _run_in_process(scn, run_id, rrd_path)
        ok = summary.get("status") == "completed"
        out["status"] = "completed" if ok else "aborted"
        out["error"] = "" if ok else str(summary.get("error") or summary.get("status"))
        out["summary"] = summary
        if rrd_path is not None and os.path.isfile(rrd_path):
            with open(rrd_path, "rb") as fh:
                out["rrd"] = fh.read()
    except SmcspoError as exc:  # the project's own errors say what went wrong
        out["status"], out["error"] = "failed", str(exc)
    except Exception as exc:  # noqa: BLE001 - a failed point is a row, not the end of the sweep
        out["status"], out["error"] = "failed", f"{type(exc).__name__}: {exc}"
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        out["point_wall_time_s"] = time.perf_counter() - t0
    return out


def _run_in_process(scn, run_id: str, rrd_path: str | None) -> dict:
    from smcspo.orchestrator.recording.recorder import open_sink
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario, run_summary

    sink = open_sink(scn, rrd_path, run_id, "in-process")
    result = run_in_process_scenario(scn, run_id, sink)
    return run_summary(result, scn, "in-process", realtime=scn.realtime)


def _run_through_zenoh(scn, run_id: str, rrd_path: str | None) -> dict:
    """``smcspo run`` (distributed: plant and controller processes over Zenoh) as a subprocess."""
    cmd = [sys.executable, "-P", "-m", "smcspo", "run", scn.source, "--run-id", run_id, "--json"]
    for o in scn.overrides:
        cmd += ["--set", o]
    cmd += ["--record", rrd_path] if rrd_path else ["--no-record"]
    proc = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True)
    if proc.returncode in (0, 1) and proc.stdout.strip():
        summary = json.loads(proc.stdout)
        if summary.get("status", "").startswith("aborted"):
            summary.setdefault("error", summary["status"].partition(": ")[2])
            summary["status"] = "aborted"
        return summary
    tail = " ".join(proc.stderr.strip().splitlines()[-3:]) or f"exit code {proc.returncode}"
    raise ParticipantError(f"smcspo run exited with code {proc.returncode}: {tail}")


# --------------------------------------------------------------------------- #
# Rows and the table
# --------------------------------------------------------------------------- #
def _flat(prefix: str, value: Any, out: dict) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flat(f"{prefix}.{k}" if prefix else str(k), v, out)
    else:
        out[prefix] = value


def make_row(pt: Point, result: dict | None, worker: str, error: str = "") -> dict:
    """The table row of a point from :func:`run_point`'s result (None: the engine lost it)."""
    row: dict[str, Any] = {"point": pt.index, **pt.values}
    if result is None:
        row.update(status="lost", error=error, worker=worker)
        return row
    row.update(status=result["status"], error=result["error"] or None, worker=worker,
               point_wall_time_s=result["point_wall_time_s"])
    s = result.get("summary")
    if not s:
        return row
    joints = s.get("joints") or []
    row["joint_names"] = ",".join(str(j.get("name", "")) for j in joints)
    for k, v in s.items():
        if k in ("joints", "status", "error", "recording") or k in row:
            continue
        _flat(k, v, row)
    for i, j in enumerate(joints, start=1):
        for k, v in j.items():
            if k != "name":
                _flat(f"joint_{i}.{k}", v, row)
    return row


def table_columns(rows: Sequence[dict], keys: Sequence[str]) -> list[Column]:
    """Columns of the results table: point, the swept keys, the results, then the rest in first-seen order."""
    order: list[str] = list(HEAD_COLUMNS) + list(keys) + list(RESULT_COLUMNS)
    seen = set(order)
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                order.append(k)
    return [Column(name, [r.get(name) for r in rows]) for name in order]


def write_results(out: Path, rows: Sequence[dict], spec: SweepSpec) -> None:
    """Write ``results.parquet`` then ``results.csv`` (rows by point), each atomically."""
    rows = sorted(rows, key=lambda r: r["point"])
    cols = table_columns(rows, spec.keys)
    meta = {"keys": list(spec.keys), "points": spec.n_points, "spec_sha256": spec.sha256()}
    write_table(cols, out / RESULTS_PARQUET, "parquet", metadata=meta)
    write_table(cols, out / RESULTS_CSV, "csv")


def read_results(out: Path) -> tuple[list[dict], dict]:
    return read_table(out / RESULTS_PARQUET)


# --------------------------------------------------------------------------- #
# The sweep
# --------------------------------------------------------------------------- #
def default_out_dir(root: str = "recordings") -> Path:
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return Path(root) / f"sweep-{stamp}-{uuid.uuid4().hex[:6]}"


@dataclass(frozen=True)
class Prepared:
    """A checked sweep, ready to run: what :func:`prepare` returns."""

    spec: SweepSpec
    points: list
    scenarios: list
    out: Path
    done_rows: list          # rows kept from a previous run of this sweep (--resume)


def prepare(spec_path: str | None, out: str | None, resume: str | None) -> Prepared:
    """Check the SPEC and every point (nothing runs, nothing is written); ScenarioError if bad.

    ``resume``: a sweep directory; its ``spec.toml`` is the SPEC (``spec_path``,
    if given, must have the same text) and its points with a row other than
    ``lost`` are not run again.
    """
    done: list[dict] = []
    if resume is not None:
        d = Path(resume)
        copy_path = d / SPEC_COPY
        if not copy_path.is_file():
            raise ScenarioError(f"--resume {d}: no {SPEC_COPY} there; is it a sweep directory (--out of smcspo sweep)?")
        text = copy_path.read_text()
        meta = _read_meta(d)
        if spec_path is not None and Path(spec_path).read_text() != text:
            raise ScenarioError(f"--resume {d}: {spec_path} differs from the sweep's {copy_path}; "
                                "resume with the same SPEC (or none), or start a new sweep with --out")
        spec = load_spec(copy_path, text=text, base_dir=Path(meta.get("spec_dir", d)))
        pts = points(spec)
        if (d / RESULTS_PARQUET).is_file():
            rows, _ = read_results(d)
            by_point = {pt.index: pt for pt in pts}
            for r in rows:
                pt = by_point.get(r.get("point"))
                if pt is None or any(_differs(r.get(k), v) for k, v in pt.values.items()):
                    raise ScenarioError(f"--resume {d}: row of point {r.get('point')} does not match {copy_path}; "
                                        "the table belongs to another SPEC")
                if r.get("status") != "lost":
                    done.append(r)
        out_dir = d
    else:
        if spec_path is None:
            raise ScenarioError("give a sweep SPEC file (smcspo sweep SPEC.toml), or --resume DIR")
        spec = load_spec(spec_path)
        pts = points(spec)
        out_dir = Path(out) if out is not None else default_out_dir()
        if (out_dir / RESULTS_PARQUET).exists() or (out_dir / SPEC_COPY).exists():
            raise ScenarioError(f"--out {out_dir} already holds a sweep; continue it with --resume {out_dir} "
                                "or give another --out")
    scenarios = check_points(spec, pts)
    return Prepared(spec, pts, scenarios, out_dir, done)


def _differs(stored: Any, value: Any) -> bool:
    """Whether a value read back from the table is not the point's swept value."""
    if isinstance(value, tuple):
        value = list(value)
    if stored == value:
        return False
    if isinstance(stored, float) and isinstance(value, float) and math.isnan(stored) and math.isnan(value):
        return False
    return not (isinstance(stored, str) and stored == cell_text(value))  # a column kept as text


def _read_meta(d: Path) -> dict:
    try:
        return json.loads((d / SWEEP_META).read_text())
    except (OSError, ValueError):
        return {}


class SweepProgress:
    """``[#####.....] 5/8 points, 1 failed, ETA 12 s`` on stderr (only on a terminal)."""

    def __init__(self, total: int, skipped: int, enabled: bool, stream=None):
        self.total, self.skipped, self.enabled = total, skipped, enabled
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = time.perf_counter()

    def __call__(self, done: int, failed: int) -> None:
        if not self.enabled:
            return
        ran = done - self.skipped
        left = self.total - done
        el = time.perf_counter() - self.t0
        eta = f"ETA {el / ran * left:.0f} s" if ran > 0 and left else ("done" if not left else "ETA ?")
        width = 30
        fill = int(width * done / max(self.total, 1))
        self.stream.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {done}/{self.total} points, "
                          f"{failed} failed, {eta}  ")
        if not left:
            self.stream.write("\n")
        self.stream.flush()


def run_sweep(prep: Prepared, engine, *, distributed: bool = False, record: bool = False,
              progress: SweepProgress | None = None, write_every_s: float = 0.5) -> dict:
    """Run every point of ``prep`` not already done on ``engine``; write the table; return the summary.

    The table is rewritten at most every ``write_every_s`` seconds while points
    finish, and once at the end (also when interrupted).
    """
    t0 = time.perf_counter()
    out = prep.out
    out.mkdir(parents=True, exist_ok=True)
    if not (out / SPEC_COPY).exists():
        (out / SPEC_COPY).write_text(prep.spec.text)
        (out / SWEEP_META).write_text(json.dumps({
            "spec_source": str(prep.spec.path.resolve()), "spec_dir": str(prep.spec.path.resolve().parent),
            "scenario": prep.spec.scenario, "keys": list(prep.spec.keys), "points": prep.spec.n_points,
            "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}, indent=1) + "\n")
    rows = {r["point"]: r for r in prep.done_rows}
    todo = [pt for pt in prep.points if pt.index not in rows]
    token = uuid.uuid4().hex[:8]
    run_ids = [re.sub(r"[^A-Za-z0-9_-]", "_", f"{prep.scenarios[pt.index].name[:30]}-p{pt.index}-{token}")
               for pt in todo]
    args = [(prep.scenarios[pt.index], rid, distributed, record) for pt, rid in zip(todo, run_ids)]
    keys = [f"smcspo-point-{pt.index}-{token}" for pt in todo]

    def n_failed() -> int:
        return sum(1 for r in rows.values() if r.get("status") != "completed")

    if progress is not None:
        progress(len(rows), n_failed())
    last_write = 0.0
    try:
        for oc in engine.imap(run_point, args, keys=keys):
            pt = todo[oc.index]
            if oc.ok:
                res = oc.value
                row = make_row(pt, res, oc.worker)
                row["run_id"] = run_ids[oc.index]
                if res.get("rrd") is not None:
                    name = f"point-{pt.index:04d}.rrd"
                    (out / name).write_bytes(res["rrd"])
                    row["recording"] = name
            else:
                row = make_row(pt, None, oc.worker, oc.error)
            rows[pt.index] = row
            if progress is not None:
                progress(len(rows), n_failed())
            if time.perf_counter() - last_write >= write_every_s:
                write_results(out, rows.values(), prep.spec)
                last_write = time.perf_counter()
    finally:
        if rows:
            write_results(out, rows.values(), prep.spec)
    counts = {s: sum(1 for r in rows.values() if r.get("status") == s) for s in STATUSES}
    return {"points": prep.spec.n_points, "completed": counts["completed"],
            "failed": prep.spec.n_points - counts["completed"], "by_status": counts,
            "ran": len(todo), "skipped": len(prep.done_rows), "wall_time_s": time.perf_counter() - t0,
            "out": str(out), "engine": engine.description, "host": socket.gethostname()}
