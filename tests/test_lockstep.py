"""Orchestration with fake participants over the in-process transport.

Asserts the order of the steps and the data each participant received, and
the failure paths (deadline, a participant's own error, a participant that
dies, start-up), with no PyBullet and no network.
"""

import contextlib
import hashlib
import threading
import time

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from smcspo.common.errors import ParticipantError
from smcspo.orchestrator.runtime.fakes import FakeController, FakePlant, FakeTrajectory
from smcspo.orchestrator.runtime.orchestrator import ListSink, Orchestrator, OrchestratorConfig
from smcspo.orchestrator.runtime.participants import (EXIT_ABORTED, EXIT_ERROR, EXIT_OK, ParticipantConfig,
                                                      run_in_process)
from smcspo.orchestrator.runtime.protocol import (Codec, EndCode, Keys, MessageKind, PROTOCOL_VERSION, Role,
                                                 observation_record_size)
from smcspo.orchestrator.runtime.transport import InProcessBus

NJ = 3
SHA = hashlib.sha256(b"lockstep test").digest()
NAMES = tuple(f"fake_joint_{i + 1}" for i in range(NJ))
Q0 = np.array([0.1, -0.2, 0.3])


def config(n_steps=50, run_id="lockstep", **kw):
    kw.setdefault("step_deadline_s", 5.0)
    kw.setdefault("startup_timeout_s", 10.0)
    return OrchestratorConfig(run_id, n_steps, 0.002, NAMES, SHA, **kw)


def run(n_steps=50, plant=None, controller=None, delay=0, bus=None, **kw):
    plant = plant or FakePlant(NJ)
    controller = controller or FakeController(NJ)
    sink = ListSink()
    res = run_in_process(config(n_steps, **kw), plant, Q0, np.zeros(NJ), controller, FakeTrajectory(NJ),
                         sink=sink, actuation_delay_steps=delay, bus=bus)
    return res, sink, plant, controller


def test_steps_in_order_and_each_participant_got_the_right_data():
    res, sink, plant, ctrl = run(50)
    assert res.ok, res.error
    assert res.steps == 50 and sink.status == "completed"
    assert [r.k for r in sink.records] == list(range(50))
    assert res.participant_exit == {"plant": EXIT_OK, "controller": EXIT_OK}
    # the controller saw samples 0..49 in order, each exactly the one the orchestrator recorded
    assert [s[0] for s in ctrl.seen] == list(range(50))
    for (k, t, q, qd), rec in zip(ctrl.seen, sink.records):
        assert t == pytest.approx(k * 0.002, abs=0, rel=1e-15)
        assert_array_equal(q, rec.q)
        assert_array_equal(qd, rec.qd)
    assert_array_equal(sink.records[0].q, Q0)
    # the plant applied tau_k to produce sample k+1, for k = 0..48, and nothing else
    assert len(plant.taus) == 49
    for k, tau in enumerate(plant.taus):
        assert_array_equal(tau, sink.records[k].tau)
        assert_array_equal(sink.records[k + 1].tau_applied, tau)
    # the recorded reference is the trajectory at t_k
    traj = FakeTrajectory(NJ)
    for rec in sink.records[::7]:
        assert_array_equal(rec.q_ref, traj.sample(rec.t)[0])


def test_one_step_actuation_delay_applies_the_previous_torque():
    res, sink, plant, _ = run(30, delay=1)
    assert res.ok
    assert_array_equal(plant.taus[0], np.zeros(NJ))  # tau_{-1} = 0
    for k in range(1, len(plant.taus)):
        assert_array_equal(plant.taus[k], sink.records[k - 1].tau)


def test_deterministic_and_grant_window_does_not_change_the_trajectory():
    a = run(200)[0]
    b = run(200)[0]
    c = run(200, grant_window=16)[0]
    assert a.ok and b.ok and c.ok
    assert a.trajectory_sha256() == b.trajectory_sha256() == c.trajectory_sha256()
    # and the hash is of the measured q, float64 little-endian, step-major
    assert a.trajectory_sha256() == hashlib.sha256(a.q.astype("<f8").tobytes()).hexdigest()


def test_foreign_malformed_duplicate_messages_are_counted_and_ignored():
    clean = run(40)[0]
    bus = InProcessBus()
    keys = Keys("lockstep")
    intruder = bus.endpoint()
    own = Codec("lockstep", NJ, Role.CONTROLLER)
    foreign = Codec("another-run", NJ, Role.PLANT)
    fake_plant = Codec("lockstep", NJ, Role.PLANT)
    sent = {}

    def batch(step, produced, t=None, value=0.0):
        rec = np.full((1, observation_record_size(NJ)), value)
        rec[0, 0] = step * 0.002 if t is None else t
        return rec, produced

    def inject(k):
        if k == 5:
            # the orchestrator expects OBSERVATION 5 now: sample 5 is out (granted after step 4 was
            # checked), command 5 is being computed. Five bad batches, one per check:
            intruder.publish(keys.observation, foreign.observation(5, 0.01, 5, batch(5, 5)[0]))  # another run
            intruder.publish(keys.observation, fake_plant.observation(5, 0.01, 5, batch(5, 5, value=np.nan)[0]))
            intruder.publish(keys.observation, fake_plant.observation(2, 0.004, 5, batch(2, 5)[0]))  # duplicate
            intruder.publish(keys.observation, fake_plant.observation(9, 0.018, 9, batch(9, 9)[0]))  # gap
            intruder.publish(keys.observation, fake_plant.observation(5, 0.01, 5, batch(5, 5, t=0.0105)[0]))
            z = np.zeros(NJ)
            intruder.publish(keys.sample, foreign.sample(6, 0.012, z, z, z))            # another run
            intruder.publish(keys.sample, own.sample(6, 0.012, np.full(NJ, np.nan), z, z))  # NaN
            intruder.publish(keys.command, sent["cmd2"])                                 # duplicate
            bad = bytearray(own.grant(6, 0.012))
            bad[4:6] = (PROTOCOL_VERSION + 1).to_bytes(2, "little")                     # wrong version
            intruder.publish(keys.grant, bytes(bad))

    ctrl = FakeController(NJ, on_step=inject)
    # a copy of the real command of step 2, to replay later as a duplicate
    spy = bus.endpoint()
    spy.subscribe(keys.command)

    orig_step = ctrl.step

    def step(k, *a):
        out = orig_step(k, *a)
        if k == 2:
            from smcspo.orchestrator.runtime.participants import command_arrays
            sent["cmd2"] = own.command(2, 0.004, command_arrays(out, *FakeTrajectory(NJ).sample(0.004)))
        return out

    ctrl.step = step
    res, sink, _, _ = run(40, controller=ctrl, bus=bus)
    intruder.close()
    spy.close()
    assert res.ok, res.error
    assert res.trajectory_sha256() == clean.trajectory_sha256()
    assert len(sink.records) == 40
    # orchestrator: the five bad batches (it no longer sees SAMPLE/COMMAND); plant: duplicate command,
    # bad grant; controller: foreign sample, NaN sample, bad grant (it listens to GRANT to learn
    # who the orchestrator is)
    assert sum(res.rejected.values()) == 5, res.rejected
    assert sum(res.participants["plant"].rejected.values()) == 2, res.participants["plant"].rejected
    assert sum(res.participants["controller"].rejected.values()) == 3


def release_on_abort(bus, release, run_id="lockstep"):
    """Set ``release`` (un-hang a fake controller) once the orchestrator publishes ABORT: the hung
    participant then exits at once instead of after the orchestrator's linger and the join timeout."""
    spy = bus.endpoint()
    spy.subscribe(Keys(run_id).control)

    def watch():
        while not release.is_set():
            if spy.recv(0.1) is not None:
                release.set()
        spy.close()

    threading.Thread(target=watch, daemon=True).start()


@contextlib.contextmanager
def released_on_abort():
    """``(bus, release)``: an in-process bus on whose ABORT ``release`` is set (what a hung fake
    participant waits on, :func:`release_on_abort`); set anyway when the block ends."""
    release = threading.Event()
    bus = InProcessBus()
    release_on_abort(bus, release)
    try:
        yield bus, release
    finally:
        release.set()


def test_silent_controller_misses_the_deadline_named_with_its_step():
    with released_on_abort() as (bus, release):
        res, sink, _, _ = run(50, controller=FakeController(NJ, hang_at_step=10, release=release),
                              step_deadline_s=0.3, bus=bus)
    assert not res.ok
    assert isinstance(res.error, ParticipantError)
    assert "controller" in str(res.error) and "step 10" in str(res.error)
    assert res.end_code == EndCode.DEADLINE and res.blamed == Role.CONTROLLER
    assert res.steps == 10 and [r.k for r in sink.records] == list(range(10))
    assert sink.status.startswith("aborted")
    assert res.participant_exit["plant"] == EXIT_ABORTED


def test_hung_plant_is_named_at_the_first_step_it_did_not_complete():
    """A plant stuck inside its physics step after COMMAND 10 (producing sample 11): step 10 is
    complete and reported (it is recorded before the plant steps), sample 11 never comes: the
    plant is named at step 11, not the controller (which answered every sample it got)."""
    with released_on_abort() as (bus, release):
        plant = FakePlant(NJ)
        inner = plant.step

        def step(tau):
            if len(plant.taus) == 10:  # the 11th step: from sample 10 with tau_10 to sample 11
                release.wait(10.0)
            return inner(tau)

        plant.step = step
        res, sink, _, _ = run(50, plant=plant, step_deadline_s=0.5, bus=bus)
    assert not res.ok
    assert res.end_code == EndCode.DEADLINE and res.blamed == Role.PLANT, res.error
    assert "plant missed the 0.5 s deadline at step 11" in str(res.error)
    assert res.steps == 11 and [r.k for r in sink.records] == list(range(11))


def test_plant_error_ends_the_run_naming_the_plant():
    res, sink, _, _ = run(50, plant=FakePlant(NJ, fail_at_step=7))
    assert not res.ok
    assert "plant" in str(res.error) and "step 7" in str(res.error)
    assert res.end_code == EndCode.PARTICIPANT_ERROR and res.blamed == Role.PLANT
    assert res.steps == 7 and len(sink.records) == 7
    assert res.participant_exit == {"plant": EXIT_ERROR, "controller": EXIT_ABORTED}


def test_dead_controller_is_detected_by_liveliness():
    res, sink, _, _ = run(50, controller=FakeController(NJ, crash_at_step=20))
    assert not res.ok
    assert res.end_code == EndCode.DIED and res.blamed == Role.CONTROLLER
    assert "controller died at step 20" in str(res.error)
    assert res.steps == 20 and len(sink.records) == 20
    assert res.participant_exit["plant"] == EXIT_ABORTED


def test_startup_timeout_names_the_missing_participants():
    bus = InProcessBus()
    sink = ListSink()
    ep = bus.endpoint()
    res = Orchestrator(ep, config(10, startup_timeout_s=0.2), sink=sink).run()
    ep.close()
    assert not res.ok and res.end_code == EndCode.STARTUP_TIMEOUT
    assert "controller" in str(res.error) and "plant" in str(res.error)
    assert res.steps == 0 and sink.status.startswith("aborted")


def test_participant_with_another_scenario_is_refused():
    other = ParticipantConfig("lockstep", hashlib.sha256(b"other").digest(), NAMES, 0.002,
                              startup_timeout_s=5.0, silence_timeout_s=5.0)
    res = run_in_process(config(10), FakePlant(NJ), Q0, np.zeros(NJ), FakeController(NJ), FakeTrajectory(NJ),
                         participant_config=other)
    assert not res.ok and res.end_code == EndCode.MISMATCH
    assert "another scenario" in str(res.error)
    assert set(res.participant_exit.values()) <= {EXIT_ABORTED}


def test_a_refused_participant_is_told_which_scenario_keys_differ():
    from smcspo.orchestrator.runtime.scenario import load_scenario

    ours = load_scenario(None)
    theirs = load_scenario(None, ["controller.lambda_d_ini=31.5", "time.duration=4"])
    other = ParticipantConfig("lockstep", theirs.sha256(), NAMES, 0.002, startup_timeout_s=5.0,
                              silence_timeout_s=5.0, scenario_json=theirs.physics_json())
    res = run_in_process(config(10, scenario_json=ours.physics_json()), FakePlant(NJ), Q0, np.zeros(NJ),
                         FakeController(NJ), FakeTrajectory(NJ), participant_config=other)
    assert not res.ok and res.end_code == EndCode.MISMATCH
    msg = str(res.error)
    assert "another scenario" in msg
    assert "controller.lambda_d_ini: participant 31.5" in msg
    assert f"orchestrator {ours.controller['lambda_d_ini']}" in msg
    assert "duration: participant 4" in msg
    assert "trajectory" not in msg and "joint_names" not in msg  # only what differs


def test_two_runs_on_one_bus_do_not_interfere():
    bus = InProcessBus()
    out = {}

    def go(run_id, n):
        out[run_id] = run(n, bus=bus, run_id=run_id)[0]

    threads = [threading.Thread(target=go, args=(rid, n)) for rid, n in (("run-one", 60), ("run-two", 80))]
    for th in threads:
        th.start()
    for th in threads:
        th.join(60)
    alone = run(60)[0]
    assert out["run-one"].ok and out["run-two"].ok
    assert out["run-one"].steps == 60 and out["run-two"].steps == 80
    assert out["run-one"].trajectory_sha256() == alone.trajectory_sha256()
    assert sum(out["run-one"].rejected.values()) == 0 == sum(out["run-two"].rejected.values())


@pytest.mark.parametrize("window, every, n_steps", [(16, 8, 203), (16, 16, 50), (4, 3, 31), (1, 1, 17)])
def test_batched_reports_record_every_step_once_and_do_not_change_the_trajectory(window, every, n_steps):
    ref = run(n_steps)[0]
    res, sink, _, _ = run(n_steps, grant_window=window, report_every=every)
    assert res.ok, res.error
    assert [r.k for r in sink.records] == list(range(n_steps))  # every step once, in order
    assert res.trajectory_sha256() == ref.trajectory_sha256()
    assert sum(res.rejected.values()) == 0
    plant = res.participants["plant"]
    # at least ceil(n / B) batches (more when the plant waits for a grant or goes idle); the last,
    # partial one (n_steps not a multiple of B) was flushed too, or the run would not have ended
    assert plant.batches >= -(-n_steps // every)
    for rec in sink.records[::5]:  # the plant's own measurement of the exchange, wall s
        assert 0.0 <= rec.exchange_latency_s < 5.0


def test_report_every_must_fit_the_grant_window():
    with pytest.raises(ParticipantError, match="report_every"):
        config(10, grant_window=4, report_every=5)


def test_batched_silent_controller_is_named_with_its_step():
    with released_on_abort() as (bus, release):
        res, sink, _, _ = run(50, controller=FakeController(NJ, hang_at_step=10, release=release),
                              step_deadline_s=0.4, grant_window=16, report_every=8, bus=bus)
    assert res.end_code == EndCode.DEADLINE and res.blamed == Role.CONTROLLER, res.error
    assert "controller missed" in str(res.error) and "step 10" in str(res.error)
    # steps 8 and 9 were in the open batch: the plant's idle report delivered them
    assert res.steps == 10 and [r.k for r in sink.records] == list(range(10))


def test_batched_plant_error_keeps_the_partial_batch():
    res, sink, _, _ = run(50, plant=FakePlant(NJ, fail_at_step=13), grant_window=16, report_every=8)
    assert res.end_code == EndCode.PARTICIPANT_ERROR and res.blamed == Role.PLANT
    assert "plant" in str(res.error) and "step 13" in str(res.error)
    # steps 8..12 were in the open batch when the plant failed: flushed before its ABORT
    assert res.steps == 13 and [r.k for r in sink.records] == list(range(13))


def test_batched_dead_controller_step_is_exact():
    res, sink, _, _ = run(50, controller=FakeController(NJ, crash_at_step=21), grant_window=16, report_every=8)
    assert res.end_code == EndCode.DIED and res.blamed == Role.CONTROLLER
    assert "controller died at step 21" in str(res.error)
    assert res.steps == 21 and len(sink.records) == 21


def test_orchestrator_rejects_a_batch_beyond_its_grant():
    # the orchestrator alone: its plant is this test; the batch claims a sample that was never granted
    from smcspo.orchestrator.runtime.transport import Delivery
    bus = InProcessBus()
    keys = Keys("lockstep")
    orch_ep, fake = bus.endpoint(), bus.endpoint()
    fake.subscribe(keys.grant)
    fake.watch_presence(keys.alive_all)
    codec = Codec("lockstep", NJ, Role.PLANT)
    sink = ListSink()
    cfg = config(40, grant_window=4, report_every=2, step_deadline_s=0.5)
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("res", Orchestrator(orch_ep, cfg, sink=sink).run()))
    th.start()
    tokens = [fake.declare_presence(keys.alive(r)) for r in (Role.PLANT, Role.CONTROLLER)]
    for name, role in (("plant", Role.PLANT), ("controller", Role.CONTROLLER)):
        fake.publish(keys.hello(role), Codec("lockstep", NJ, role).hello(1, SHA, name, NAMES))
    while True:  # the first grant: min(n, W) - 1 = 3
        ev = fake.recv(5.0)
        assert ev is not None
        if type(ev) is Delivery and ev.key == keys.grant and ev.payload[6] != MessageKind.START:
            assert codec.decode(ev.payload).step == 3
            break

    def rec(k0, count):
        r = np.zeros((count, observation_record_size(NJ)))
        r[:, 0] = np.arange(k0, k0 + count) * 0.002
        return r

    fake.publish(keys.observation, codec.observation(0, 0.0, 4, rec(0, 2)))   # sample 4 not granted
    fake.publish(keys.observation, codec.observation(0, 0.0, 3, rec(0, 3)))   # 3 steps > report_every
    fake.publish(keys.observation, codec.observation(0, 0.0, 2, rec(0, 2)))   # good: steps 0, 1
    fake.publish(keys.observation, codec.observation(2, 0.004, 1, rec(2, 0)))  # produced went back
    fake.subscribe(keys.control)
    t_end = time.monotonic() + 10.0
    while True:  # leave when the orchestrator gives up (deadline ABORT), so it need not linger
        assert time.monotonic() < t_end
        ev = fake.recv(0.05)
        if ev is None:  # the plant's heartbeat: alive, sample 2 out, waiting for command 2
            fake.publish(keys.observation, codec.observation(2, 0.004, 2, rec(2, 0)))
        elif type(ev) is Delivery and ev.key == keys.control:
            break
    for t in tokens:
        t.undeclare()
    th.join(10.0)
    fake.close()
    orch_ep.close()
    res = out["res"]
    assert res.steps == 2 and [r.k for r in sink.records] == [0, 1]
    assert sum(res.rejected.values()) == 3, res.rejected
    assert res.end_code == EndCode.DEADLINE and res.blamed == Role.CONTROLLER  # produced 2 == next step


def test_a_batch_longer_than_one_message_is_split_and_still_recorded_once():
    """report_every beyond max_observation_records: consecutive messages, each <= MAX_MESSAGE_BYTES."""
    from smcspo.orchestrator.runtime.protocol import MAX_MESSAGE_BYTES, max_observation_records

    chunk = max_observation_records(NJ)
    every = chunk * 2 + 5
    bus = InProcessBus()
    tap = bus.endpoint()
    tap.subscribe(Keys("lockstep").observation)  # into the tap's inbox, read after the run
    n_steps = every * 2 + 7
    ref = run(n_steps)[0]
    res, sink, _, _ = run(n_steps, bus=bus, grant_window=every, report_every=every)
    assert res.ok, res.error
    assert [r.k for r in sink.records] == list(range(n_steps))
    assert res.trajectory_sha256() == ref.trajectory_sha256()
    assert sum(res.rejected.values()) == 0
    sizes = []
    while (ev := tap.recv(0.0)) is not None:
        sizes.append(len(ev.payload))
    assert max(sizes) <= MAX_MESSAGE_BYTES
    assert max(sizes) == 48 + 16 + 8 * chunk * observation_record_size(NJ)  # full chunks were sent
    assert res.participants["plant"].batches >= 3 * 2


@pytest.mark.parametrize("key", ["observation", "grant", "sample", "command"])
def test_a_lost_message_is_sent_again_and_the_run_completes_unchanged(key):
    """Zenoh drops for a receiver that falls behind (congestion control DROP): the 5th message on
    ``key`` never arrives. The plant sends unacknowledged reports and its waiting SAMPLE again, the
    controller answers a repeated SAMPLE with its COMMAND again, the orchestrator repeats a GRANT an
    idle plant never got: same trajectory, every step recorded once."""
    clean, _, _, _ = run(60, grant_window=4, report_every=2)
    bus = InProcessBus()
    deliver, seen = bus._deliver, {"n": 0}

    def lossy(k, payload, sender=""):
        if k == f"smcspo/lockstep/{key}":
            seen["n"] += 1
            if seen["n"] == 5:
                return
        deliver(k, payload, sender)

    bus._deliver = lossy
    res, sink, _, _ = run(60, bus=bus, grant_window=4, report_every=2)
    assert res.ok, res.error
    assert seen["n"] > 5
    assert [r.k for r in sink.records] == list(range(60))
    assert res.trajectory_sha256() == clean.trajectory_sha256()
    assert res.participants["plant"].resent > 0 or key == "grant"


JOINTS = ("j1", "j2")


def test_a_repeated_grant_from_the_orchestrator_is_ignored_and_any_other_is_rejected():
    """The orchestrator re-sends the current GRANT to an idle plant; that copy is no rejection.
    The same GRANT from another session, or an older one, still is."""
    from smcspo.common.errors import ProtocolError
    from smcspo.orchestrator.runtime.participants import PlantParticipant

    bus = InProcessBus()
    cfg = ParticipantConfig("lockstep", b"\0" * 32, JOINTS, 0.002)
    p = PlantParticipant(bus.endpoint(), cfg, FakePlant(len(JOINTS), 0.002), np.zeros(len(JOINTS)),
                         np.zeros(len(JOINTS)))
    p.on_start()
    codec, key = Codec("lockstep", len(JOINTS)), p.keys.grant
    p.on_input(key, Codec("lockstep", len(JOINTS), Role.ORCHESTRATOR).start(p.transport.id, "ctrl"),
               sender="orch")  # pins the orchestrator's session
    p.on_input(key, codec.grant(3, 0.006), sender="orch")
    assert p.granted == 3
    p.on_input(key, codec.grant(3, 0.006), sender="orch")
    assert p.repeated_grants == 1 and p.granted == 3
    with pytest.raises(ProtocolError, match="unexpected GRANT"):
        p.on_input(key, codec.grant(3, 0.006), sender="intruder")
    with pytest.raises(ProtocolError, match="unexpected GRANT"):
        p.on_input(key, codec.grant(2, 0.004), sender="orch")


def test_a_plant_waiting_for_its_grant_steps_ahead_and_publishes_the_sample_only_when_granted():
    """Granted one step at a time (real-time runs), the plant steps as soon as COMMAND k is in and
    step k is reported, and holds sample k+1 until GRANT k+1: the same plant.step calls, once each."""
    from smcspo.orchestrator.runtime.participants import PlantParticipant
    from smcspo.orchestrator.runtime.protocol import COMMAND_FIELDS

    bus = InProcessBus()
    cfg = ParticipantConfig("lockstep", b"\0" * 32, JOINTS, 0.002, n_steps=3, grant_window=1, report_every=1)
    plant = FakePlant(len(JOINTS), 0.002)
    watch = bus.endpoint()
    p = PlantParticipant(bus.endpoint(), cfg, plant, np.zeros(len(JOINTS)), np.zeros(len(JOINTS)))
    watch.subscribe(p.keys.sample)
    watch.subscribe(p.keys.observation)
    p.on_start()
    codec = Codec("lockstep", len(JOINTS))

    def delivered():
        out = []
        while (ev := watch.recv(0.0)) is not None:
            out.append(ev.key.rsplit("/", 1)[1])
        return out

    def command(k, value):
        arrays = [np.zeros(len(JOINTS)) for _ in COMMAND_FIELDS]
        arrays[0][:] = value  # tau
        return codec.command(k, k * 0.002, arrays)

    p.on_input(p.keys.grant, Codec("lockstep", len(JOINTS), Role.ORCHESTRATOR).start(p.transport.id, "ctrl"),
               sender="orch")
    p.on_input(p.keys.grant, codec.grant(0, 0.0), sender="orch")
    assert delivered() == ["sample"] and plant.taus == []
    p.on_input(p.keys.command, command(0, 1.5), sender="ctrl")
    # step 0 reported, the plant already stepped with tau_0, sample 1 held back
    assert delivered() == ["observation"] and len(plant.taus) == 1 and p.next_k == 1
    assert_array_equal(plant.taus[0], [1.5, 1.5])
    p.on_input(p.keys.grant, codec.grant(1, 0.002), sender="orch")
    assert delivered() == ["sample"] and len(plant.taus) == 1 and p.next_k == 2
    p.on_input(p.keys.command, command(1, -2.0), sender="ctrl")
    p.on_input(p.keys.grant, codec.grant(2, 0.004), sender="orch")
    assert delivered() == ["observation", "sample"] and len(plant.taus) == 2
    p.on_input(p.keys.command, command(2, 3.0), sender="ctrl")
    # the last step: reported, and no step past the run's end
    assert delivered() == ["observation"] and len(plant.taus) == 2


def test_a_plant_that_is_never_idle_forgets_the_reports_its_grants_acknowledge():
    """The plant keeps its reports for a re-send until a GRANT says their steps are checked
    (GRANT g: every step before g - W + 1); a plant that is never idle drops them as the grants
    come, so what it holds stays within the window instead of growing with the run."""
    from smcspo.orchestrator.runtime.participants import PlantParticipant
    from smcspo.orchestrator.runtime.protocol import COMMAND_FIELDS

    n_steps, window = 200, 4
    bus = InProcessBus()
    cfg = ParticipantConfig("lockstep", b"\0" * 32, JOINTS, 0.002, n_steps=n_steps, grant_window=window,
                            report_every=1)
    p = PlantParticipant(bus.endpoint(), cfg, FakePlant(len(JOINTS), 0.002), np.zeros(len(JOINTS)),
                         np.zeros(len(JOINTS)))
    p.on_start()
    codec = Codec("lockstep", len(JOINTS))
    arrays = [np.zeros(len(JOINTS)) for _ in COMMAND_FIELDS]
    p.on_input(p.keys.grant, Codec("lockstep", len(JOINTS), Role.ORCHESTRATOR).start(p.transport.id, "ctrl"),
               sender="orch")
    p.on_input(p.keys.grant, codec.grant(window - 1, (window - 1) * 0.002), sender="orch")
    held = []
    for k in range(n_steps - window):
        p.on_input(p.keys.command, codec.command(k, k * 0.002, arrays), sender="ctrl")
        p.on_input(p.keys.grant, codec.grant(k + window, (k + window) * 0.002), sender="orch")  # step k checked
        held.append(len(p._unacked))
        assert all(last >= k + 1 for last, _ in p._unacked)  # none of the acknowledged ones
    assert max(held) <= window
