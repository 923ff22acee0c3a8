"""Fault injection on real distributed runs: kill -9 and SIGSTOP of each process, junk, replayed,
duplicated and foreign messages on every key, a slow extra subscriber, 8 runs at once.

Each case asserts the run's outcome (status, exit code), the blamed role and step, that the
recording verifies (``rerun rrd verify``, after ``smcspo recover`` when the orchestrator itself
was killed), and that the recorded steps are those of an undisturbed run (the same ``q``, bit for
bit; the same ``trajectory_sha256`` when the run completes). The runs use the ``fake`` scenario
paced to the wall clock (``--realtime``, 500 steps/s), so a fault lands at a chosen step: a passive
Zenoh session on the orchestrator's endpoint (loopback) follows the GRANTs. Every process is
killed at the end of its test (conftest.spawn). No timing is asserted: the bounds below are only
there so that a hung run fails instead of hanging the suite.
"""

import contextlib
import json
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from smcspo.common.errors import RecordingError
from smcspo.orchestrator.runtime.protocol import Codec, EndCode, Keys, MessageKind, Role
from smcspo.orchestrator.recording import read_recording
from smcspo.orchestrator.runtime.scenario import load_scenario
from smcspo.orchestrator.runtime.transport import Delivery
from smcspo.orchestrator.runtime.zenoh_transport import ZenohSettings, ZenohTransport, free_tcp_port

SMCSPO = [sys.executable, "-P", "-m", "smcspo"]
DURATION = 3.0           # s simulated: 1500 steps, 3 s of wall time at --realtime
DEADLINE = 1.0           # runtime.step_deadline_s of the faulty runs, s
N_STEPS = int(round(DURATION / 0.002))
OVERRIDES = [f"time.duration={DURATION}", f"runtime.step_deadline_s={DEADLINE}"]
SEED = int(os.environ.get("SMCSPO_FAULT_SEED", "18"))


@pytest.fixture(scope="module")
def reference():
    """The undisturbed run (in-process; the same trajectory bit for bit as a distributed one)."""
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario

    res = run_in_process_scenario(load_scenario("fake", OVERRIDES), "reference")
    assert res.ok and res.steps == N_STEPS
    return res


class Run:
    """``smcspo run fake --realtime`` listening on its own loopback port, recording to ``tmp_path``."""

    def __init__(self, spawn, tmp_path, name, extra=()):
        self.run_id = f"fault-{name}-{os.getpid()}"
        self.ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.rec = tmp_path / f"{name}.rrd"
        self.keys = Keys(self.run_id)
        args = ["run", "fake", "--realtime", "--json", "--run-id", self.run_id, "--listen", self.ep,
                "--record", str(self.rec), *extra]
        for o in OVERRIDES:
            args += ["--set", o]
        self.proc = spawn(SMCSPO + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def participants(self, timeout=60.0) -> dict[str, int]:
        """{role: pid} of the plant and the controller this run started."""
        found, end = {}, time.monotonic() + timeout
        while len(found) < 2 and time.monotonic() < end:
            assert self.proc.poll() is None, self.proc.communicate()
            try:
                children = open(f"/proc/{self.proc.pid}/task/{self.proc.pid}/children").read().split()
            except OSError:
                children = []
            for c in map(int, children):
                try:
                    argv = open(f"/proc/{c}/cmdline", "rb").read().split(b"\0")
                    # python -P -m smcspo ROLE ...
                    role = argv[argv.index(b"smcspo") + 1].decode()
                    if role in ("plant", "controller"):
                        found[role] = c
                except (OSError, IndexError, ValueError):
                    pass
            time.sleep(0.05)
        assert len(found) == 2, f"participants not found: {found}"
        return found

    def finish(self, timeout=90.0) -> tuple[int, dict, str]:
        out, err = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, json.loads(out), err


class Tap:
    """A passive Zenoh session on the run's endpoint: follows GRANT and END/ABORT, keeps what it saw."""

    def __init__(self, run: Run, keys=("grant", "control")):
        self.run = run
        self.codec = Codec(run.run_id, 7, Role.NONE)
        self.tr = ZenohTransport(ZenohSettings(connect=(run.ep,)))
        self.granted = -1
        self.control = None
        for k in keys:
            self.tr.subscribe(getattr(run.keys, k))

    def pump(self, timeout: float) -> None:
        from smcspo.common.errors import ProtocolError

        ev = self.tr.recv(timeout)
        while ev is not None:
            if type(ev) is Delivery and ev.key == self.run.keys.grant:
                try:
                    g = self.codec.decode(ev.payload, MessageKind.GRANT).step
                except ProtocolError:  # the intruder's junk
                    g = -1
                if g < N_STEPS:  # not the intruder's forged GRANT far ahead
                    self.granted = max(self.granted, g)
            elif type(ev) is Delivery and ev.key == self.run.keys.control:
                self.control = ev.payload
            ev = self.tr.recv(0.0)

    def wait_grant(self, step: int, timeout=60.0) -> int:
        end = time.monotonic() + timeout
        while self.granted < step:
            assert time.monotonic() < end, f"the run did not reach step {step} (granted {self.granted})"
            assert self.run.proc.poll() is None, self.run.proc.communicate()
            self.pump(0.05)
        return self.granted

    def wait_control(self, timeout=30.0) -> None:
        end = time.monotonic() + timeout
        while self.control is None and time.monotonic() < end and self.run.proc.poll() is None:
            self.pump(0.05)

    def close(self):
        self.tr.close()


def wait_listening(run: Run, timeout=60.0) -> None:
    """Until the orchestrator accepts TCP connections on its endpoint (so a session opened now
    connects at once, during the start-up)."""
    import socket

    host, port = run.ep.split("/", 1)[1].rsplit(":", 1)
    end = time.monotonic() + timeout
    while True:
        try:
            socket.create_connection((host, int(port)), timeout=1.0).close()
            return
        except OSError:
            assert time.monotonic() < end and run.proc.poll() is None, "the orchestrator never listened"
            time.sleep(0.05)


def assert_prefix_of_reference(rec_path, steps, reference):
    """The recording holds steps 0..steps-1, those of the undisturbed run, and verifies."""
    run = read_recording(rec_path)
    assert run.n_steps == steps
    assert_array_equal(run.k, np.arange(steps))
    assert_array_equal(run.q, reference.q[:steps])
    v = subprocess.run(["rerun", "rrd", "verify", str(rec_path)], capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stderr
    return run


def gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] == "Z"
    except OSError:
        return True


def wait_gone(pids, timeout=30.0) -> None:
    end = time.monotonic() + timeout
    while not all(gone(p) for p in pids):
        assert time.monotonic() < end, f"orphans left running: {[p for p in pids if not gone(p)]}"
        time.sleep(0.05)


@contextlib.contextmanager
def granted_at_a_random_step(spawn, tmp_path, name: str, *, seed: str | None = None, first: int = 100,
                             participants: bool = True):
    """Start the run ``name`` and a :class:`Tap` on it, and wait for the GRANT of a step drawn from
    ``[first, N_STEPS - 300]`` (seeded by ``seed``, default ``name``). Yields ``(run, pids, tap, at, g)``:
    the plant's and the controller's pids (when ``participants``), the tap, the step drawn and the
    grant seen; the tap is closed afterwards."""
    at = random.Random(f"{SEED}-{seed or name}").randint(first, N_STEPS - 300)
    run = Run(spawn, tmp_path, name)
    pids = run.participants() if participants else {}
    tap = Tap(run)
    try:
        yield run, pids, tap, at, tap.wait_grant(at)
    finally:
        tap.close()


# --------------------------------------------------------------------------- kill -9


@pytest.mark.parametrize("victim", ["plant", "controller"])
def test_kill9_of_a_participant_names_it_at_its_step(spawn, tmp_path, reference, victim):
    with granted_at_a_random_step(spawn, tmp_path, f"kill-{victim}") as (run, pids, _, at, g):
        os.kill(pids[victim], signal.SIGKILL)
        code, s, err = run.finish()
    assert code == 1, err[-2000:]
    m = re.search(rf"{victim} died at step (\d+) \(its liveliness token vanished\)", s["error"])
    assert m, (at, s["error"])
    k = int(m.group(1))
    assert s["blamed"] == victim and s["end_code"] == "DIED"
    assert s["steps"] == k >= g - 1, (at, g, k)  # GRANT g went out once step g-2 was checked (window 2)
    other = "controller" if victim == "plant" else "plant"
    assert s["participant_exit"] == {victim: -9, other: 3}  # the other was aborted, not reaped
    wait_gone(pids.values())
    assert_prefix_of_reference(run.rec, k, reference)


def test_kill9_of_the_orchestrator_leaves_a_complete_recording(spawn, tmp_path, reference):
    """A real-time run records through a recorder process (orchestrator.recording.process_sink): when
    the orchestrator is killed the recorder reads the end of its pipe and closes the file itself, with
    every step it was given and an error status, so nothing needs `smcspo recover`."""
    with granted_at_a_random_step(spawn, tmp_path, "kill-orchestrator", first=300) as (run, pids, _, _, g):
        run.proc.send_signal(signal.SIGKILL)
        run.proc.communicate(timeout=30)
    wait_gone(pids.values())  # both participants notice and exit: no orphans
    deadline = time.monotonic() + 60
    while True:  # the orphaned recorder process finishes the file on its own
        try:
            after = read_recording(run.rec)
            if after.has_footer:
                break
        except RecordingError:
            pass
        assert time.monotonic() < deadline, "the recorder process did not close the file"
        time.sleep(0.2)
    assert after.status.startswith("error: the orchestrator's process ended")
    # every step the orchestrator checked before it died: the grant window is 2 (realtime,
    # REALTIME_GRANT_WINDOW), and GRANT g went out once step g-2 was checked (and was handed to the
    # recorder before); a few more may have completed between the grant and the kill (2 ms a step)
    assert g - 1 <= after.n_steps <= g + 50, (g, after.n_steps)
    proc = subprocess.run(SMCSPO + ["recover", str(run.rec)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "nothing to recover" in proc.stdout + proc.stderr, proc.stdout + proc.stderr
    assert_prefix_of_reference(run.rec, after.n_steps, reference)


# --------------------------------------------------------------------------- SIGSTOP


@pytest.mark.parametrize("victim", ["plant", "controller"])
def test_a_frozen_participant_is_named_at_the_first_step_it_did_not_complete(spawn, tmp_path, reference, victim):
    with granted_at_a_random_step(spawn, tmp_path, f"stop-{victim}") as (run, pids, tap, at, g):
        try:
            os.kill(pids[victim], signal.SIGSTOP)
            tap.wait_control()  # the orchestrator's ABORT: thaw it so that it sees the ABORT and exits
            os.kill(pids[victim], signal.SIGCONT)
            code, s, err = run.finish()
        finally:
            os.kill(pids[victim], signal.SIGCONT) if not gone(pids[victim]) else None
    assert code == 1, err[-2000:]
    m = re.search(rf"{victim} missed the {DEADLINE} s deadline at step (\d+)", s["error"])
    assert m, (victim, at, s["error"])
    k = int(m.group(1))
    assert s["blamed"] == victim and s["end_code"] == "DEADLINE"
    # k: the first step not completed when the deadline passed (the grant of step g went out once
    # step g-2 was checked: REALTIME_GRANT_WINDOW = 2). Every step before it is recorded; once thawed,
    # the victim may still complete the step it held (its partial batch is taken while the
    # orchestrator waits for it)
    assert k >= g - 1, (at, g, k)
    assert s["steps"] >= k, (k, s["steps"])
    assert set(s["participant_exit"].values()) <= {1, 3}, s["participant_exit"]  # exited, not reaped
    wait_gone(pids.values())
    assert_prefix_of_reference(run.rec, s["steps"], reference)


def test_a_briefly_frozen_orchestrator_does_not_end_the_run(spawn, tmp_path, reference):
    """SIGSTOP of the orchestrator for longer than the step deadline (shorter than the participants'
    silence timeout): after SIGCONT it blames nobody and the run completes with the same trajectory."""
    with granted_at_a_random_step(spawn, tmp_path, "stop-orchestrator", seed="stop-orch",
                                  participants=False) as (run, *_):
        run.proc.send_signal(signal.SIGSTOP)
        time.sleep(2 * DEADLINE)
        run.proc.send_signal(signal.SIGCONT)
        code, s, err = run.finish()
    assert code == 0, err[-2000:]
    assert s["status"] == "completed" and s["trajectory_sha256"] == reference.trajectory_sha256()
    assert_prefix_of_reference(run.rec, N_STEPS, reference)


# --------------------------------------------------------------------------- bad messages


def session_config(run: Run):
    """The run's own Zenoh settings (low-latency transport, gossip: it meets the plant and the
    controller too), connected to the orchestrator's endpoint. It listens nowhere and its Zenoh id
    is the greatest, so it opens every link itself (``greater-zid``) and no peer opens one to it at
    the same moment, which Zenoh's low-latency transport does not survive (zenoh_transport.py)."""
    import uuid

    from smcspo.orchestrator.runtime.zenoh_transport import zenoh_config

    conf = zenoh_config(ZenohSettings(connect=(run.ep,)))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("id", json.dumps("ffff" + uuid.uuid4().hex[:28]))
    return conf


KEYS = ("hello/plant", "hello/controller", "scenario/plant", "scenario/controller", "grant", "sample", "command",
        "observation", "control", "abort/plant", "abort/controller", "hello")  # "hello": version 2's key


class Intruder:
    """Another Zenoh session on the run's endpoint that knows the run id: captures the run's own
    messages (with their source info) and publishes junk, messages of another run, well-formed
    forgeries, replays (also with the captured source info) and duplicates on every key."""

    def __init__(self, run: Run):
        import zenoh  # the raw API: to re-send captured source info as the attacker would

        self.run, self.keys = run, run.keys
        self.z = zenoh
        for _ in range(3):  # until the orchestrator's HELLO subscription is seen (a live link to it)
            self.session = zenoh.open(session_config(run))
            probe = self.session.declare_publisher(run.keys.hello(Role.PLANT))
            end = time.monotonic() + 5.0
            while not probe.matching_status.matching and time.monotonic() < end:
                time.sleep(0.02)
            if probe.matching_status.matching:
                break
            self.session.close()
        else:
            raise AssertionError("the intruder never reached the orchestrator")
        self.captured: dict[str, list] = {k: [] for k in KEYS}
        self._lock = threading.Lock()
        self.sent = 0

        def keep(sample):
            key = str(sample.key_expr)[len(self.keys.prefix) + 1:]
            with self._lock:
                if key in self.captured and len(self.captured[key]) < 50:
                    self.captured[key].append((sample.payload.to_bytes(), sample.source_info))

        self.sub = self.session.declare_subscriber(f"{self.keys.prefix}/**", keep)
        self.pubs = {k: self.session.declare_publisher(f"{self.keys.prefix}/{k}") for k in KEYS}

    def put(self, key, payload, source_info=None):
        self.pubs[key].put(payload, source_info=source_info) if source_info else self.pubs[key].put(payload)
        self.sent += 1

    def junk_round(self, rng: random.Random, step: int) -> None:
        other = Codec("another-run", 7, Role.ORCHESTRATOR)
        own = {r: Codec(self.run.run_id, 7, r) for r in Role}
        z7 = np.zeros(7)
        for key in KEYS:
            self.put(key, rng.randbytes(rng.choice((0, 1, 47, 48, 300))))           # junk
            bad = bytearray(own[Role.ORCHESTRATOR].grant(step, step * 0.002))
            bad[24:32] = rng.randbytes(8)
            self.put(key, bytes(bad))                                            # corrupt header
        self.put("grant", other.grant(step + 1, (step + 1) * 0.002))             # another run
        self.put("grant", own[Role.ORCHESTRATOR].grant(10**7, 2e4))               # forged, far ahead
        self.put("grant", own[Role.ORCHESTRATOR].grant(step + 2, (step + 2) * 0.002))  # forged, next
        self.put("control", own[Role.ORCHESTRATOR].end(step, step * 0.002, EndCode.OK, Role.NONE, "forged end"))
        self.put("control", other.end(step, step * 0.002, EndCode.OK, Role.NONE, "another run's end"))
        for r in (Role.PLANT, Role.CONTROLLER):
            for key in ("abort/plant", "abort/controller"):  # its own role's key and the other's
                self.put(key, own[r].end(step, step * 0.002, EndCode.PARTICIPANT_ERROR, r, "forged abort",
                                         abort=True))
        self.put("abort/plant", other.end(step, step * 0.002, EndCode.PARTICIPANT_ERROR, Role.PLANT, "x", abort=True))
        self.put("hello/plant", own[Role.PLANT].hello(1, bytes(32), "plant",
                                                      [f"fake_joint_{i + 1}" for i in range(7)]))
        self.put("sample", other.sample(step, step * 0.002, z7, z7, z7))
        self.put("sample", own[Role.PLANT].sample(step, step * 0.002, np.full(7, np.nan), z7, z7))
        self.put("observation", own[Role.PLANT].observation(0, 0.0, 0, np.zeros((0, 2 + 18 * 7))))
        with self._lock:
            captured = {k: list(v) for k, v in self.captured.items()}
        for key, msgs in captured.items():  # replays (old) and duplicates (the latest), as captured
            for payload, info in msgs[:2] + msgs[-1:]:
                self.put(key, payload)
                if info is not None:
                    self.put(key, payload, source_info=info)

    def close(self):
        self.session.close()


def test_junk_replayed_duplicated_and_foreign_messages_change_nothing(spawn, tmp_path, reference):
    """On every key, during start-up and during the run: counted, ignored, the same trajectory."""
    rng = random.Random(f"{SEED}-junk")
    run = Run(spawn, tmp_path, "junk")
    wait_listening(run)
    intruder = Intruder(run)
    tap = Tap(run)
    try:
        step = 0
        while run.proc.poll() is None and tap.granted < N_STEPS - 50:
            intruder.junk_round(rng, max(tap.granted, 0))  # from start-up (nothing granted yet) to the end
            tap.pump(0.02)
            step += 1
        code, s, err = run.finish()
    finally:
        intruder.close()
        tap.close()
    assert code == 0, err[-3000:]
    assert s["status"] == "completed" and s["steps"] == N_STEPS
    assert s["trajectory_sha256"] == reference.trajectory_sha256()
    assert s["rejected_messages"] > 0, (intruder.sent, err[-3000:])
    # grouped by reason: a handful of lines, not one per step
    assert len(s["rejections"]) < 40, "\n".join(d["reason"] for d in s["rejections"])
    assert sum(d["count"] for d in s["rejections"]) == s["rejected_messages"]
    assert_prefix_of_reference(run.rec, N_STEPS, reference)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["insecure", "secure"])
def test_a_slow_extra_subscriber_does_not_stall_the_run(spawn, tmp_path, mode):
    """A monitoring session reading the run's keys with a 10 ms callback, on the default transport:
    the run completes with the undisturbed trajectory and nobody is blamed. Insecure: a session of
    no role reading every key; secure: one holding the orchestrator's certificate, reading what that
    role may (the plant's OBSERVATION batches, HELLO, ABORT).

    The default is Zenoh's queued transport, where congestion control DROP loses messages for the
    slow reader only. Over the low-latency one (``runtime.transport = "lowlatency"``) Zenoh writes
    straight to each link's socket: measured, 10 s (5000 steps) fake run, insecure reader: the run
    stalls at step ~2900 (a deadline, blamed on a participant). See docs/protocol.md, Congestion
    and loss, and benchmarks/bench_slow_reader.py."""
    import zenoh

    from smcspo.orchestrator.commands.cli import main as cli_main
    from smcspo.orchestrator.runtime.zenoh_transport import zenoh_config

    # insecure: long enough for the low-latency transport to stall (its sockets' buffers fill at
    # ~2900 steps); secure: shorter, the same property
    overrides = ["time.duration=10" if mode == "insecure" else "time.duration=4"]
    port = free_tcp_port()
    run_id = f"fault-slow-{mode}-{os.getpid()}"
    args = ["run", "fake", "--json", "--no-record", "--run-id", run_id, "--set", overrides[0]]
    if mode == "secure":
        secure = tmp_path / "sec"
        assert cli_main(["secure", "init", str(secure)]) == 0
        ep = f"tls/127.0.0.1:{port}"
        args += ["--secure", str(secure)]
        reader = ZenohSettings(connect=(ep,), secure_dir=str(secure), role="orchestrator")
        keys = [f"smcspo/{run_id}/{ch}" for ch in ("observation", "hello/plant", "hello/controller", "abort/plant")]
    else:
        ep = f"tcp/127.0.0.1:{port}"
        reader = ZenohSettings(connect=(ep,))
        keys = [f"smcspo/{run_id}/**"]
    proc = spawn(SMCSPO + args + ["--listen", ep], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_listening(type("R", (), {"ep": ep, "proc": proc})())  # (TCP, under TLS too)
    seen = [0]

    def slow(sample):
        seen[0] += 1
        time.sleep(0.01)

    session = zenoh.open(zenoh_config(reader))
    try:
        subs = [session.declare_subscriber(k, slow) for k in keys]
        out, err = proc.communicate(timeout=300)
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
    assert proc.returncode == 0, err[-3000:]
    s = json.loads(out)
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario

    ref = run_in_process_scenario(load_scenario("fake", overrides), "ref-slow")
    assert s["status"] == "completed" and s["steps"] == ref.steps and "blamed" not in s
    assert s["trajectory_sha256"] == ref.trajectory_sha256()
    assert seen[0] > 0  # it did subscribe and receive


@pytest.mark.slow
def test_eight_runs_at_once_all_complete_with_the_same_trajectory(spawn):
    ref = None
    args = ["run", "fake", "--duration", "2", "--no-record", "--json"]
    ps = [spawn(SMCSPO + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(8)]
    shas = []
    for p in ps:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-2000:]
        s = json.loads(out)
        assert s["status"] == "completed" and s["steps"] == 1000
        shas.append(s["trajectory_sha256"])
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario

    ref = run_in_process_scenario(load_scenario("fake", ["time.duration=2"]), "ref8").trajectory_sha256()
    assert shas == [ref] * 8
