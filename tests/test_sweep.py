"""`smcspo sweep` on a real Dask cluster.

The cluster is the one a user would start: `dask scheduler` and two
`dask worker` processes (one thread each, no nanny) on loopback, on free
ports; every process a test starts is killed at its end, also on failure.
Runs are short (fractions of a simulated second).
"""

import csv
import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from smcspo.orchestrator.commands.cli import main
from smcspo.orchestrator.experiments import sweep, sweep_report
from smcspo.orchestrator.experiments.engine import Engine
from smcspo.orchestrator.recording import read_recording
from smcspo.orchestrator.recording.export import read_table, write_table

DASK = [sys.executable, "-m", "dask"]
SMCSPO = [sys.executable, "-P", "-m", "smcspo"]


class Cluster:
    """`dask scheduler` + `dask worker` x n on 127.0.0.1; :meth:`stop` kills them all."""

    def __init__(self, tmp: Path, n_workers: int = 2, timeout_s: float = 60.0):
        self.procs: dict[str, subprocess.Popen] = {}
        self.tmp = tmp
        sched_file = tmp / "scheduler.json"
        log = open(tmp / "dask.log", "w")
        try:
            self.procs["scheduler"] = subprocess.Popen(
                DASK + ["scheduler", "--host", "127.0.0.1", "--port", "0", "--dashboard-address", "127.0.0.1:0",
                        "--scheduler-file", str(sched_file)], stdout=log, stderr=log, cwd=tmp)
            deadline = time.monotonic() + timeout_s
            while not sched_file.exists() or not sched_file.read_text().strip():
                assert time.monotonic() < deadline, (tmp / "dask.log").read_text()[-2000:]
                assert self.procs["scheduler"].poll() is None, (tmp / "dask.log").read_text()[-2000:]
                time.sleep(0.1)
            time.sleep(0.1)
            self.address = json.loads(sched_file.read_text())["address"]
            for i in range(1, n_workers + 1):
                self.procs[f"w{i}"] = subprocess.Popen(
                    DASK + ["worker", self.address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                            "--host", "127.0.0.1", "--name", f"w{i}"], stdout=log, stderr=log, cwd=tmp)
            from distributed import Client
            self.client = Client(self.address, timeout=timeout_s)
            self.client.wait_for_workers(n_workers, timeout=timeout_s)
        except BaseException:
            self.stop()
            raise

    def worker_address(self, name: str) -> str:
        return next(a for a, w in self.client.scheduler_info()["workers"].items() if w["name"] == name)

    def stop(self) -> None:
        client = getattr(self, "client", None)
        if client is not None:
            client.close()
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
    yield c
    c.stop()


def write_spec(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def fake_spec(path: Path, duration: float, robots, *, more_set=(), more_grid: str = "") -> Path:
    """A sweep spec of the fake scenario over the robots ``fake<N>`` (N in ``robots``), each point
    ``time.duration = duration`` s and the ``more_set`` overrides; ``more_grid``: further grid lines."""
    sets = json.dumps([f"time.duration={duration}", *more_set])
    names = json.dumps([f"fake{n}" for n in robots])
    return write_spec(path, f'[sweep]\nscenario = "fake"\nset = {sets}\n[grid]\n"robot.name" = {names}\n{more_grid}')


def sweep_json(capsys, args) -> tuple[int, dict]:
    capsys.readouterr()
    rc = main(["sweep", *args, "--json"])
    out = capsys.readouterr().out
    return rc, json.loads(out)


def run_json(capsys, args) -> dict:
    capsys.readouterr()
    rc = main(["run", "--in-process", "--no-record", "--json", *args])
    assert rc == 0
    return json.loads(capsys.readouterr().out)


# --------------------------------------------------------------------------- SPEC


def test_points_are_the_grid_product_and_seeded_draws(tmp_path):
    spec = sweep.load_spec(write_spec(tmp_path / "s.toml", """
[sweep]
scenario = "fake"
[grid]
"robot.name" = ["fake2", "fake3"]
[grid.controller]
J = [0.5, 1.0, 2.0]
[random]
samples = 2
seed = 7
"plant.gravity" = { uniform = [9.0, 10.0] }
"controller.eps_o" = { choice = [0.05, 0.1] }
"""))
    assert spec.keys == ("robot.name", "controller.J", "plant.gravity", "controller.eps_o")
    pts = sweep.points(spec)
    assert len(pts) == spec.n_points == 2 * 3 * 2
    assert [(p.values["robot.name"], p.values["controller.J"]) for p in pts[::2]] == [
        (r, j) for r in ("fake2", "fake3") for j in (0.5, 1.0, 2.0)]
    # every grid cell gets the same draws (common random numbers), reproducible from the seed
    g = [(p.values["plant.gravity"], p.values["controller.eps_o"]) for p in pts]
    assert g[0:2] == g[2:4] == g[10:12] and g[0] != g[1]
    assert all(9.0 <= x <= 10.0 for x, _ in g)
    assert [p.overrides for p in sweep.points(spec)] == [p.overrides for p in pts]
    assert pts[1].overrides[0] == 'robot.name="fake2"' and pts[1].overrides[2] == f"plant.gravity={g[1][0]!r}"


@pytest.mark.parametrize("body, message", [
    ('[grid]\n"controller.lambda_dd" = [1.0]', "controller.lambda_dd"),          # not a scenario key
    ('[grid]\n"controller.eps_o" = [0.05, -1.0]', "point 1"),                       # a bad value
    ('[grid]\n"robot.name" = ["kuka_iiwa", "ur5"]', "ur5"),
    ('[grid]\n"controller.eps_o" = []', "non-empty list"),
    ('[random]\nsamples = 3\n"plant.gravity" = { gauss = [1, 2] }', "uniform"),
    ('[random]\nsamples = 0\n"plant.gravity" = { normal = [9.8, 0.1] }', "random.samples"),
    ('[random]\nsamples = 2\n"plant.gravity" = { uniform = [10, 9] }', "lo <= hi"),
    ('[sweep]\nscenario = "default"', "sweeps nothing"),
    ('[grid]\n"recording.enabled" = [true]', "recording"),
    ('[grids]\n"plant.gravity" = [9.8]', "unknown table [grids]"),
    ('[grid]\n"plant.gravity" = [9.8]\n[random]\nsamples = 2\n"plant.gravity" = { normal = [9.8, 0.1] }',
     "swept twice"),
])
def test_bad_spec_is_rejected_before_anything_runs(tmp_path, capsys, body, message):
    spec = write_spec(tmp_path / "bad.toml", '[sweep]\nset = ["time.duration=0.1"]\n' + body
                      if not body.startswith("[sweep]") else body)
    out = tmp_path / "out"
    rc = main(["sweep", str(spec), "--workers", "0", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "smcspo sweep: error:" in err and message in err, err
    assert not out.exists()


def test_bad_engine_options_exit_2(tmp_path, capsys):
    spec = write_spec(tmp_path / "s.toml", '[sweep]\nscenario = "fake"\n[grid]\n"robot.name" = ["fake2"]')
    assert main(["sweep", str(spec), "--scheduler", "localhost:8786", "--out", str(tmp_path / "o")]) == 2
    assert "PROTOCOL://HOST:PORT" in capsys.readouterr().err
    assert main(["sweep", "--resume", str(tmp_path / "nothing")]) == 2
    assert "spec.toml" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_failed_and_aborted_points_are_rows(tmp_path, capsys):
    # step deadline 1 us: the first step misses its deadline, the run aborts
    spec = fake_spec(tmp_path / "s.toml", 0.05, (2, 3), more_grid='"runtime.step_deadline_s" = [5.0, 1e-6]')
    prep = sweep.prepare(str(spec), str(tmp_path / "o"), None)
    # point 2's plant cannot be built (what a checked scenario can still do at run time, e.g. a broken FMU)
    prep.scenarios[2] = dataclasses.replace(prep.scenarios[2], plant_kind="nonexistent")
    with Engine.serial() as eng:
        summary = sweep.run_sweep(prep, eng)
    rows, _ = sweep.read_results(tmp_path / "o")
    assert [r["status"] for r in rows] == ["completed", "aborted", "failed", "aborted"]
    assert "deadline" in rows[1]["error"] and rows[1]["steps"] == 0
    assert "not buildable" in rows[2]["error"] and rows[2]["trajectory_sha256"] is None
    assert summary["failed"] == 3 and summary["completed"] == 1
    assert summary["by_status"] == {"completed": 1, "aborted": 2, "failed": 1, "lost": 0}


# --------------------------------------------------------------------------- on a Dask cluster


def test_sweep_on_a_cluster_matches_smcspo_run_per_point(cluster, tmp_path, capsys):
    spec = write_spec(tmp_path / "spec.toml", """
[sweep]
scenario = "default"
set = ["time.duration=0.2", "trajectory.t_hold=0.05", "trajectory.t_move=0.15"]
[grid]
"robot.name" = ["kuka_iiwa", "indy7"]
"plant.kind" = ["pybullet", "fmu", "mujoco"]
[random]
samples = 1
seed = 3
"controller.lambda_d_ini" = { uniform = [60.0, 150.0] }
""")
    out = tmp_path / "out"
    rc, summary = sweep_json(capsys, [str(spec), "--scheduler", cluster.address, "--out", str(out), "--record"])
    assert rc == 0, summary
    assert summary["points"] == 6 and summary["completed"] == 6 and summary["failed"] == 0
    assert (out / "spec.toml").read_text() == spec.read_text()
    rows, meta = sweep.read_results(out)
    assert meta["keys"] == ["robot.name", "plant.kind", "controller.lambda_d_ini"]
    assert {r["worker"] for r in rows} <= {cluster.worker_address("w1"), cluster.worker_address("w2")}
    with open(out / "results.csv", newline="") as fh:
        csv_rows = list(csv.DictReader(fh))
    assert len(csv_rows) == 6
    for r, c in zip(rows, csv_rows):
        assert r["status"] == "completed" and r["error"] is None
        # the point's own `smcspo run`: the same trajectory, bit for bit
        sets = []
        for k in meta["keys"]:
            sets += ["--set", f"{k}={sweep.toml_literal(r[k])}"]
        for s in ("time.duration=0.2", "trajectory.t_hold=0.05", "trajectory.t_move=0.15"):
            sets += ["--set", s]
        ref = run_json(capsys, sets)
        assert r["trajectory_sha256"] == ref["trajectory_sha256"]
        assert r["steps"] == ref["steps"] == 100
        # every per-joint figure of the summary is a column, named joint_<i>.<figure>
        for i, j in enumerate(ref["joints"], start=1):
            for fig, v in j.items():
                if fig != "name":
                    assert r[f"joint_{i}.{fig}"] == v
        assert r["joint_names"] == ",".join(j["name"] for j in ref["joints"])
        assert c["trajectory_sha256"] == r["trajectory_sha256"]
        assert float(c["controller.lambda_d_ini"]) == r["controller.lambda_d_ini"]
        assert float(c["joint_1.rmse_deg"]) == r["joint_1.rmse_deg"]
        # --record: the point's recording, in DIR
        rec = read_recording(out / r["recording"])
        assert rec.n_steps == 100 and rec.status == "completed"
    assert rows[0]["robot.name"] == "kuka_iiwa" and rows[3]["robot.name"] == "indy7"
    assert [r["plant.kind"] for r in rows[:3]] == ["pybullet", "fmu", "mujoco"]
    assert len({r["trajectory_sha256"] for r in rows}) == 6

    # the report: one PNG per figure and key, a markdown table with a row per point
    assert main(["sweep", "report", str(out)]) == 0
    md = (out / "report.md").read_text()
    assert md.count("\n| ") == 1 + 6
    pngs = sorted(p.name for p in (out / "plots").glob("*.png"))
    assert "rmse_deg--controller.lambda_d_ini.png" in pngs and "rmse_deg--robot.name.png" in pngs
    assert all((out / "plots" / p).stat().st_size > 1000 for p in pngs)


def test_resume_runs_only_what_is_not_done(cluster, tmp_path, capsys):
    spec = fake_spec(tmp_path / "spec.toml", 0.1, range(2, 7))
    out = tmp_path / "out"
    rc, first = sweep_json(capsys, [str(spec), "--scheduler", cluster.address, "--out", str(out)])
    assert rc == 0 and first["ran"] == 5
    rows, meta = sweep.read_results(out)
    # as if the sweep had been stopped before points 1 and 3 finished, and point 4 had been lost
    kept = [r for r in rows if r["point"] not in (1, 3)]
    kept[-1] = {**kept[-1], "status": "lost", "error": "KilledWorker: ..."}
    cols = sweep.table_columns(kept, meta["keys"])
    write_table(cols, out / "results.parquet", "parquet", metadata=meta)
    assert main(["sweep", str(spec), "--scheduler", cluster.address, "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    rc, again = sweep_json(capsys, ["--resume", str(out), "--scheduler", cluster.address])
    assert rc == 0 and again["ran"] == 3 and again["skipped"] == 2 and again["completed"] == 5
    rows2, _ = sweep.read_results(out)
    assert [r["point"] for r in rows2] == [0, 1, 2, 3, 4]
    for p in (0, 2):  # untouched, down to their wall times and run ids
        assert rows2[p] == rows[p]
    for p in (1, 3, 4):
        assert rows2[p]["run_id"] != rows[p]["run_id"]
        assert rows2[p]["trajectory_sha256"] == rows[p]["trajectory_sha256"]
    # a resumed sweep with nothing left runs nothing
    rc, none = sweep_json(capsys, ["--resume", str(out), "--workers", "0"])
    assert rc == 0 and none["ran"] == 0 and none["skipped"] == 5


def test_a_killed_worker_loses_no_point(tmp_path, capsys):
    """SIGKILL a worker while it runs points: the scheduler re-runs them on the other one."""
    c = Cluster(tmp_path)
    sweeper = None
    try:
        names = [f"fake{n}" for n in range(2, 8)]
        # paced: 0.6 s of wall time per point
        spec = fake_spec(tmp_path / "spec.toml", 0.6, range(2, 8), more_set=["runtime.realtime=true"])
        out = tmp_path / "out"
        sweeper = subprocess.Popen(SMCSPO + ["sweep", str(spec), "--scheduler", c.address, "--out", str(out),
                                             "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        w1 = c.worker_address("w1")
        deadline = time.monotonic() + 60
        held = ()
        while time.monotonic() < deadline and sweeper.poll() is None:
            done = len(read_table(out / "results.parquet")[0]) if (out / "results.parquet").exists() else 0
            held = c.client.processing(workers=[w1]).get(w1, ())
            if done >= 1 and held:
                c.procs["w1"].send_signal(signal.SIGKILL)
                break
            time.sleep(0.05)
        assert held, "w1 never held a point while the sweep ran"
        lost = {int(k.split("-")[2]) for k in held}
        so, se = sweeper.communicate(timeout=60)
        assert sweeper.returncode == 0, se[-2000:]
        summary = json.loads(so)
        assert summary["completed"] == len(names)
        rows, _ = sweep.read_results(out)
        assert [r["point"] for r in rows] == list(range(len(names)))
        w2 = c.worker_address("w2")
        for p in lost:  # the points w1 held were run again, by w2
            assert rows[p]["worker"] == w2 and rows[p]["status"] == "completed"
    finally:
        if sweeper is not None and sweeper.poll() is None:
            sweeper.kill()
            sweeper.communicate()
        c.stop()
    # the re-run points are the same runs: each as `smcspo run` gives it (pacing changes no number)
    for r in rows:
        ref = run_json(capsys, ["fake", "--set", f'robot.name="{r["robot.name"]}"', "--duration", "0.6"])
        assert r["trajectory_sha256"] == ref["trajectory_sha256"]


def test_local_cluster_workers_option(tmp_path, capsys):
    spec = fake_spec(tmp_path / "spec.toml", 0.05, (2, 3, 4))
    rc, summary = sweep_json(capsys, [str(spec), "--workers", "2", "--out", str(tmp_path / "a")])
    assert rc == 0 and summary["completed"] == 3 and "2 worker" in summary["engine"]
    rc, serial = sweep_json(capsys, [str(spec), "--workers", "0", "--out", str(tmp_path / "b")])
    assert rc == 0 and serial["engine"].startswith("serial")
    a, _ = sweep.read_results(tmp_path / "a")
    b, _ = sweep.read_results(tmp_path / "b")
    assert [r["trajectory_sha256"] for r in a] == [r["trajectory_sha256"] for r in b]
    assert {r["worker"] for r in b} == {"local"}


def test_distributed_points_run_through_zenoh(tmp_path, capsys):
    """--distributed: each point is `smcspo run` (plant and controller processes over Zenoh); same numbers."""
    spec = fake_spec(tmp_path / "spec.toml", 0.1, (2, 3))
    rc, zen = sweep_json(capsys, [str(spec), "--workers", "0", "--distributed", "--out", str(tmp_path / "z")])
    assert rc == 0 and zen["completed"] == 2
    rc, here = sweep_json(capsys, [str(spec), "--workers", "0", "--out", str(tmp_path / "i")])
    z, _ = sweep.read_results(tmp_path / "z")
    i, _ = sweep.read_results(tmp_path / "i")
    assert [r["mode"] for r in z] == ["distributed"] * 2 and [r["mode"] for r in i] == ["in-process"] * 2
    assert [r["trajectory_sha256"] for r in z] == [r["trajectory_sha256"] for r in i]


# --------------------------------------------------------------------------- paper and tune on the engine


def _without_wall_times(x):
    if isinstance(x, dict):
        return {k: _without_wall_times(v) for k, v in x.items() if k not in ("wall_time_s", "command")}
    if isinstance(x, list):
        return [_without_wall_times(v) for v in x]
    return x


def test_paper_on_a_cluster_gives_the_serial_results(cluster, tmp_path, capsys):
    common = ["paper", "--quick", "--costs", "tise"]
    assert main([*common, "--out", str(tmp_path / "serial")]) == 0
    assert main([*common, "--scheduler", cluster.address, "--out", str(tmp_path / "dask")]) == 0
    a = json.loads((tmp_path / "serial" / "results.json").read_text())
    b = json.loads((tmp_path / "dask" / "results.json").read_text())
    assert list(a) == list(b)
    assert _without_wall_times(a) == _without_wall_times(b)
    def n_lines(name):
        return (tmp_path / name / "report.md").read_text().count("\n")
    assert n_lines("serial") == n_lines("dask")


def test_tune_several_costs_on_a_cluster(cluster, capsys):
    quick = ["--max-iterations", "2", "--set", "time.duration=0.8", "--set", "trajectory.t_hold=0.2",
             "--set", "trajectory.t_move=0.6"]
    capsys.readouterr()
    assert main(["tune", "paper-sim", "--cost", "ise", "tise", "--scheduler", cluster.address, "--json", *quick]) == 0
    both = json.loads(capsys.readouterr().out)
    assert [r["cost"] for r in both] == ["ise", "tise"]
    for r in both:
        assert main(["tune", "paper-sim", "--cost", r["cost"], "--json", *quick]) == 0
        alone = json.loads(capsys.readouterr().out)
        assert _without_wall_times(alone) == _without_wall_times(r)


def test_robustness_study_on_a_cluster_gives_the_serial_rows(cluster, tmp_path):
    common = ["robustness", "--quick", "--payloads", "0", "3", "--friction", "1", "--noise", "on",
              "--controllers", "smcspo_tuned", "ctc_nominal"]
    assert main([*common, "--out", str(tmp_path / "serial")]) == 0
    assert main([*common, "--scheduler", cluster.address, "--out", str(tmp_path / "dask")]) == 0
    a = json.loads((tmp_path / "serial" / "robustness.json").read_text())
    b = json.loads((tmp_path / "dask" / "robustness.json").read_text())
    assert len(a["runs"]) == 4 and _without_wall_times(a) == _without_wall_times(b)


def test_report_axes_name_their_units_and_mark_the_other_swept_key(tmp_path, monkeypatch):
    """The plots used to label their axes with raw column names, and points of the other swept key
    (the robot here) looked the same."""
    import matplotlib.figure

    spec = fake_spec(tmp_path / "s.toml", 0.02, (2, 3), more_grid='"runtime.step_deadline_s" = [5.0, 10.0]')
    prep = sweep.prepare(str(spec), str(tmp_path / "o"), None)
    with Engine.serial() as eng:
        sweep.run_sweep(prep, eng)
    drawn = {}
    real = matplotlib.figure.Figure.savefig

    def keep(fig, fname, *a, **kw):
        ax = fig.axes[0]
        legend = ax.get_legend()
        drawn[Path(fname).name] = (ax.get_xlabel(), ax.get_ylabel(), {ln.get_marker() for ln in ax.get_lines()},
                                   [t.get_text() for t in legend.get_texts()] if legend else [])
        return real(fig, fname, *a, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    sweep_report.report(tmp_path / "o")
    xlabel, ylabel, markers, legend = drawn["rmse_deg--runtime.step_deadline_s.png"]
    assert xlabel == "runtime.step_deadline_s (s)" and ylabel == "RMS tracking error (deg)"
    assert len(markers) == 2  # one per robot
    assert "robot.name=fake2" in legend and "robot.name=fake3" in legend
    assert drawn["wall_time_s--robot.name.png"][1] == "wall time of the run (s)"
