"""The in-process fast path gives the message path's runs bit for bit, with its checks and failures.

``run_fast`` (one thread, no messages) against ``run_in_process`` (orchestrator and participants
over the in-process bus): every recorded field of every step, the errors (who, which step, how many
steps kept), the plant-side hooks, and the native FMU+FMU loop against the Python loop. No timing
is asserted.
"""

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from smcspo.orchestrator.runtime.fakes import FakeController, FakePlant, FakeTrajectory
from smcspo.orchestrator.runtime.inprocess import run_fast
from smcspo.orchestrator.runtime.orchestrator import ListSink, OrchestratorConfig
from smcspo.orchestrator.runtime.participants import run_in_process
from smcspo.orchestrator.runtime.protocol import EndCode, Role
from smcspo.orchestrator.runtime.records import STEP_ARRAY_FIELDS

NJ = 3
NAMES = tuple(f"fake_joint_{i + 1}" for i in range(NJ))
Q0 = np.array([0.1, -0.2, 0.3])


def config(n_steps):
    return OrchestratorConfig("fast", n_steps, 0.002, NAMES, hashlib.sha256(b"fast").digest(),
                              step_deadline_s=2.0, startup_timeout_s=10.0, grant_window=16, report_every=8)


def both(n_steps, make_plant, make_controller, delay=0):
    out = {}
    for name, runner in (("messages", run_in_process), ("fast", run_fast)):
        sink = ListSink()
        res = runner(config(n_steps), make_plant(), Q0, np.zeros(NJ), make_controller(), FakeTrajectory(NJ),
                     sink=sink, actuation_delay_steps=delay)
        out[name] = (res, sink)
    return out


def assert_same_records(a: ListSink, b: ListSink):
    assert len(a.records) == len(b.records)
    for ra, rb in zip(a.records, b.records):
        assert (ra.k, ra.t) == (rb.k, rb.t)
        for f in STEP_ARRAY_FIELDS:
            assert_array_equal(getattr(ra, f), getattr(rb, f), err_msg=f"step {ra.k} {f}")


@pytest.mark.parametrize("delay", [0, 1])
def test_fast_path_records_the_message_paths_run_bit_for_bit(delay):
    r = both(300, lambda: FakePlant(NJ), lambda: FakeController(NJ), delay)
    (rm, sm), (rf, sf) = r["messages"], r["fast"]
    assert rm.ok and rf.ok and rf.steps == 300 and sf.status == "completed"
    assert rf.trajectory_sha256() == rm.trajectory_sha256()
    assert_same_records(sm, sf)
    assert_array_equal(rf.q_ref, rm.q_ref)
    assert_array_equal(rf.lambda_d, rm.lambda_d)


def test_a_failing_plant_ends_the_run_as_its_abort_does():
    r = both(100, lambda: FakePlant(NJ, fail_at_step=40), lambda: FakeController(NJ))
    (rm, sm), (rf, sf) = r["messages"], r["fast"]
    for res in (rm, rf):
        assert not res.ok and res.end_code == EndCode.PARTICIPANT_ERROR and res.blamed == Role.PLANT
    assert rf.steps == rm.steps == 40
    assert str(rf.error) == str(rm.error)  # "plant failed at step 40: PlantError: ..."
    assert_same_records(sm, sf)
    assert sf.status.startswith("aborted")


class NanController(FakeController):
    """A controller whose torque turns NaN at ``bad_step`` (or whose 'saturated' is not 0/1)."""

    def __init__(self, bad_step, what="nan"):
        super().__init__(NJ)
        self.bad_step, self.what = bad_step, what

    def step(self, k, t, q, qd, q_ref, qd_ref, qdd_ref):
        out = super().step(k, t, q, qd, q_ref, qd_ref, qdd_ref)
        if k != self.bad_step:
            return out
        if self.what == "nan":
            return dataclasses.replace(out, tau=np.full(NJ, np.nan))
        return dataclasses.replace(out, saturated=np.full(NJ, 0.5))


@pytest.mark.parametrize("what", ["nan", "saturated"])
def test_an_invalid_command_stops_the_run_at_its_step_naming_the_controller(what):
    sink = ListSink()
    res = run_fast(config(100), FakePlant(NJ), Q0, np.zeros(NJ), NanController(30, what), FakeTrajectory(NJ),
                   sink=sink)
    assert not res.ok and res.blamed == Role.CONTROLLER and res.error.step == 30
    assert res.steps == 30 and len(sink.records) == 30
    assert ("NaN or inf" if what == "nan" else "'saturated' must be 0 or 1") in str(res.error)
    # the message path never lets such a COMMAND through either: the same 30 steps are kept
    ref = ListSink()
    rm = run_in_process(OrchestratorConfig("fast", 100, 0.002, NAMES, hashlib.sha256(b"fast").digest(),
                                           step_deadline_s=0.5, startup_timeout_s=10.0),
                        FakePlant(NJ), Q0, np.zeros(NJ), NanController(30, what), FakeTrajectory(NJ), sink=ref)
    assert not rm.ok and rm.steps == 30
    assert_same_records(ref, sink)


def test_plant_hooks_see_every_command_and_sample_in_order():
    class Hook:
        def __init__(self):
            self.commands, self.samples = [], []

        def on_command(self, k, tau):
            self.commands.append(k)
            return tau * 0.5

        def on_sample(self, k, s):
            self.samples.append(k)
            return s

    hook = Hook()
    plant = FakePlant(NJ)
    sink = ListSink()
    res = run_fast(config(50), plant, Q0, np.zeros(NJ), FakeController(NJ), FakeTrajectory(NJ), sink=sink,
                   plant_hooks=[hook])
    assert res.ok and hook.commands == list(range(49)) and hook.samples == list(range(50))
    for k, tau in enumerate(plant.taus):  # the plant got what the hook returned
        assert_array_equal(tau, np.clip(sink.records[k].tau * 0.5, -50, 50))


def test_native_fmu_loop_equals_the_python_loop_and_the_message_path():
    pytest.importorskip("fmpy")
    from smcspo.orchestrator.runtime.runs import orchestrator_config
    from smcspo.orchestrator.runtime.scenario import load_scenario

    scn = load_scenario("default", ["time.duration=0.6", 'plant.kind="fmu"', 'controller.implementation="fmu"'])
    res = {}
    for name, native in (("native", True), ("python", False), ("messages", None)):
        plant, ctrl = scn.build_plant(), scn.build_controller()
        sink = ListSink()
        try:
            args = (orchestrator_config(scn, f"fmu-{name}"), plant, scn.q0, scn.qd0, ctrl, scn.build_trajectory())
            if native is None:
                r = run_in_process(*args, sink=sink)
            else:
                r = run_fast(*args, sink=sink, native=native)
        finally:
            ctrl.close()
            plant.close()
        assert r.ok, r.error
        res[name] = (r, sink)
    assert res["native"][0].trajectory_sha256() == res["python"][0].trajectory_sha256() \
        == res["messages"][0].trajectory_sha256()
    assert_same_records(res["native"][1], res["python"][1])
    assert_same_records(res["native"][1], res["messages"][1])


def test_a_realtime_plant_keeps_the_slots_itself_with_its_grants_issued_ahead():
    # realtime: the orchestrator grants REALTIME_GRANT_WINDOW steps ahead of its checks (no GRANT
    # waits for its slot), the plant releases sample k at its own slot t_0 + k dt, and the run is
    # the one without real time, step for step
    from smcspo.orchestrator.runtime.protocol import REALTIME_GRANT_WINDOW

    n, dt = 150, 0.002
    runs = {}
    for rt in (False, True):
        cfg = dataclasses.replace(config(n), realtime=rt, grant_window=1, report_every=1)
        runs[rt] = run_in_process(cfg, FakePlant(NJ), Q0, np.zeros(NJ), FakeController(NJ), FakeTrajectory(NJ))
    res = runs[True]
    assert res.ok and res.steps == n
    assert res.trajectory_sha256() == runs[False].trajectory_sha256()
    assert REALTIME_GRANT_WINDOW == 2
    sched = res.grant_wall[0] + np.arange(n) * dt
    # grants ahead of their slots (step 0 and 1 are granted at the start)
    assert np.median(res.grant_wall[2:] - sched[2:]) < -dt / 2
    # ... and yet no step completed before its slot: the plant held each sample until then
    assert np.all(res.done_wall >= sched)
    # the whole run took its n slots (paced), not less
    assert res.done_wall[-1] - res.grant_wall[0] >= (n - 1) * dt
    # the step time is the plant's, from each slot to its COMMAND (the orchestrator's view beside it)
    tm = res.timing()
    assert tm["step_time_clock"].startswith("plant")
    assert np.all(res.exchange_latency > 0) and res.exchange_latency.shape == (n,)
    assert tm["step_time_s"]["p50"] == np.percentile(res.exchange_latency, 50)
    assert tm["report_time_s"]["p50"] > 0


def test_pacer_releases_no_step_before_its_slot_and_realtime_setup_never_raises():
    from smcspo.orchestrator.runtime.pacer import Pacer, RealtimeSettings, enter_realtime, jitter_summary

    p = Pacer(0.001, spin_s=50e-6)
    p.start()
    t = [p.wait(k) for k in range(20)]
    assert all(t[k] >= p.t_start + k * 0.001 for k in range(20))
    assert all(x >= 0 for x in p.lateness_s) and jitter_summary(p.lateness_s)["count"] == 20
    notes = enter_realtime(RealtimeSettings(policy="none", lock_memory=False, cpu=None, timer_slack_ns=None,
                                            freeze_heap=False, switch_interval_s=None))
    assert notes == []
    notes = enter_realtime(RealtimeSettings(policy="bogus", lock_memory=False, timer_slack_ns=None,
                                            freeze_heap=False, switch_interval_s=None))
    assert len(notes) == 1 and "unknown" in notes[0]


_RT_CHILD = """
import os, threading, gc
from smcspo.orchestrator.runtime.pacer import RealtimeSettings, enter_realtime, leave_realtime
ev = threading.Event()
before = threading.Thread(target=ev.wait); before.start()
notes = enter_realtime(RealtimeSettings(policy="fifo", priority=5, lock_memory=False, timer_slack_ns=None))
if not notes[0].endswith(": applied"):
    print("SKIP", notes[0]); ev.set(); raise SystemExit(0)
after = threading.Thread(target=ev.wait); after.start()
pol = {t: os.sched_getscheduler(int(t)) for t in os.listdir("/proc/self/task")}
import sys
print("FROZEN", gc.get_freeze_count() > 0, sys.getswitchinterval() < 1e-3)
leave_realtime()
print("BACK", all(os.sched_getscheduler(int(t)) == os.SCHED_OTHER for t in os.listdir("/proc/self/task")),
      gc.get_freeze_count() == 0, sys.getswitchinterval() == 0.005)
ev.set()
print("FIFO", len(pol) >= 3 and all(p == os.SCHED_FIFO for p in pol.values()))
"""


def test_realtime_reaches_every_thread_those_before_and_after_and_leaving_undoes_it():
    # Zenoh's rx/tx threads carry every lock-step message: left at SCHED_OTHER they queue behind the
    # machine's other work (SCHED_RESET_ON_FORK would also reset threads started later)
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _RT_CHILD], capture_output=True, text=True, timeout=60,
                         cwd=str(Path(__file__).resolve().parents[1]))
    assert out.returncode == 0, out.stderr[-2000:]
    if out.stdout.startswith("SKIP"):
        pytest.skip(out.stdout.strip())
    assert ("FIFO True" in out.stdout and "FROZEN True True" in out.stdout
            and "BACK True True True" in out.stdout), out.stdout


def test_a_plant_wrapper_with_faults_is_stepped_through_its_own_step(tmp_path):
    """A forwarding wrapper (faults, imperfections) around an FMU plant: the fast path must not call the
    wrapped plant's step_into or its native loop past the wrapper; it gives the message path's run."""
    pytest.importorskip("fmpy")
    from pathlib import Path

    import smcspo.orchestrator.runtime.scenario as scenario_mod
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario
    from smcspo.orchestrator.runtime.scenario import load_scenario

    text = (Path(scenario_mod.__file__).parent.parent / "scenarios" / "default.toml").read_text()
    path = tmp_path / "faulty.toml"
    path.write_text(text + '\n[[faults]]\nsignal = "tau"\njoint = 2\nkind = "bias"\nvalue = 5.0\nt_start = 0.1\n'
                    '\n[[faults]]\nsignal = "q"\njoint = "all"\nkind = "noise"\nvalue = 0.001\nt_start = 0.2\n')
    over = ["time.duration=0.4", 'plant.kind="fmu"', 'controller.implementation="fmu"']
    clean = run_in_process_scenario(load_scenario("default", over), "clean")
    scn = load_scenario(str(path), over)
    res = {p: run_in_process_scenario(scn, f"faults-{p}", path=p) for p in ("fast", "messages")}
    assert all(r.ok for r in res.values())
    assert res["fast"].trajectory_sha256() == res["messages"].trajectory_sha256() != clean.trajectory_sha256()
