"""One session per role: the orchestrator admits one session to each participant role at start-up,
names them in START, and every receiver takes each message kind only from the admitted session.

In-process (the same orchestrator, participants and protocol as the distributed run, over the
in-process bus, where a session is a bus endpoint): a second session that claims a taken role is
refused and counted, and what it forges mid-run changes nothing; a participant's ABORT during
start-up ends the run with its reason. With real processes: a frozen plant is blamed at the first
step it did not complete. The same with real Zenoh sessions and certificates is in
``tests/test_security.py``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid

import numpy as np

from smcspo.orchestrator.runtime.fakes import FakeController, FakePlant, FakeTrajectory
from smcspo.orchestrator.runtime.orchestrator import ListSink, Orchestrator, OrchestratorConfig
from smcspo.orchestrator.runtime.participants import EXIT_OK, run_in_process
from smcspo.orchestrator.runtime.protocol import (COMMAND_FIELDS, Codec, EndCode, Keys, MessageKind, Role,
                                                  observation_record_size)
from smcspo.orchestrator.runtime.transport import Delivery, InProcessBus

NJ = 3
SHA = bytes(range(32))
NAMES = tuple(f"fake_joint_{i + 1}" for i in range(NJ))
RUN = "sessions"


def config(n_steps=400, **kw):
    kw.setdefault("step_deadline_s", 5.0)
    kw.setdefault("startup_timeout_s", 10.0)
    return OrchestratorConfig(RUN, n_steps, 0.002, NAMES, SHA, **kw)


def run(bus=None, n_steps=400):
    sink = ListSink()
    res = run_in_process(config(n_steps), FakePlant(NJ), np.array([0.1, -0.2, 0.3]), np.zeros(NJ),
                         FakeController(NJ), FakeTrajectory(NJ), sink=sink, bus=bus)
    return res


class Squatter:
    """Another session of the bus that knows the run: once the run has started it claims the plant
    and the controller roles (valid HELLOs) and forges, for every GRANT it hears, SAMPLE, COMMAND and
    OBSERVATION of the granted steps, ABORTs of both participants and a START and GRANT of its own."""

    def __init__(self, bus: InProcessBus):
        self.ep = bus.endpoint()
        self.keys = Keys(RUN)
        self.ep.subscribe(self.keys.grant)
        self.ep.subscribe(self.keys.control)
        self.sent = 0
        self.started = threading.Event()
        self._thread = threading.Thread(target=self._work, daemon=True)
        self._thread.start()

    def _work(self) -> None:
        keys, ep = self.keys, self.ep
        c = {r: Codec(RUN, NJ, r) for r in (Role.ORCHESTRATOR, Role.PLANT, Role.CONTROLLER)}
        big = np.full(NJ, 50.0)
        cmd = [big] * len(COMMAND_FIELDS)
        cmd[COMMAND_FIELDS.index("saturated")] = np.zeros(NJ)
        end = time.monotonic() + 60.0
        while time.monotonic() < end:
            ev = ep.recv(1.0)
            if type(ev) is not Delivery or ev.sender == ep.id:  # not its own forgeries
                continue
            if ev.key == keys.control:
                return
            kind = ev.payload[6]
            if kind == MessageKind.START:
                self.started.set()
                continue
            if kind != MessageKind.GRANT or not self.started.is_set():
                continue
            g = c[Role.ORCHESTRATOR].decode(ev.payload, MessageKind.GRANT).step
            msgs = [(keys.hello(r), c[r].hello(7, SHA, "squatter", NAMES)) for r in (Role.PLANT, Role.CONTROLLER)]
            for k in (g - 1, g, g + 1):
                if k >= 0:
                    msgs += [(keys.sample, c[Role.PLANT].sample(k, 0.002 * k, big, big, big)),
                             (keys.command, c[Role.CONTROLLER].command(k, 0.002 * k, cmd))]
            rec = np.zeros((1, observation_record_size(NJ)))
            rec[0, 0] = 0.002 * g
            msgs += [(keys.observation, c[Role.PLANT].observation(g, 0.002 * g, g, rec)),
                     (keys.grant, c[Role.ORCHESTRATOR].start(ep.id, ep.id)),
                     (keys.grant, c[Role.ORCHESTRATOR].grant(g + 1, 0.002 * (g + 1)))]
            msgs += [(keys.abort(r), c[r].end(g, 0.002 * g, EndCode.PARTICIPANT_ERROR, r, "forged", abort=True))
                     for r in (Role.PLANT, Role.CONTROLLER)]
            for key, m in msgs:
                ep.publish(key, m)  # identified: its own session id, as any session's
                self.sent += 1

    def join(self) -> None:
        self._thread.join(10.0)


def test_a_second_session_is_refused_each_role_and_what_it_forges_mid_run_changes_nothing():
    reference = run()
    assert reference.ok, reference.error
    bus = InProcessBus()
    squatter = Squatter(bus)
    res = run(bus)
    squatter.join()
    assert squatter.started.is_set() and squatter.sent > 1000  # it was there, from the start to the end
    assert res.ok, res.error
    assert res.participant_exit == {"plant": EXIT_OK, "controller": EXIT_OK}
    assert res.trajectory_sha256() == reference.trajectory_sha256()
    # refused as a second claimant of each role, counted once per session
    assert res.refused_sessions == {"plant": 1, "controller": 1}
    assert res.summary()["refused_sessions"] == {"plant": 1, "controller": 1}
    assert "refused_sessions" not in reference.summary()
    # every forged kind reached its receiver and was refused there for its sender
    plant, ctrl = res.participants["plant"].rejections.counts, res.participants["controller"].rejections.counts
    assert any("COMMAND" in r and "not the admitted controller" in r for r in plant), plant
    assert any("GRANT from session" in r and "not the orchestrator" in r for r in plant), plant
    assert any("second START" in r for r in plant), plant
    assert any("SAMPLE from session" in r and "not the admitted plant" in r for r in ctrl), ctrl
    orch = res.rejected
    for what in ("HELLO for role PLANT", "HELLO for role CONTROLLER", "OBSERVATION for role PLANT",
                 "ABORT for role PLANT", "ABORT for role CONTROLLER"):
        assert any(r.startswith(what) and "not the admitted one" in r for r in orch), (what, orch)


def _orchestrator_alone(cfg):
    bus = InProcessBus()
    orch_ep, fake = bus.endpoint(), bus.endpoint()
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("res", Orchestrator(orch_ep, cfg, sink=ListSink()).run()))
    th.start()
    return th, out, fake, Keys(RUN)


def test_a_participants_abort_during_start_up_ends_the_run_with_its_reason():
    """Said by the session that announced the role, before the run started: taken, not 'unidentified'."""
    th, out, fake, keys = _orchestrator_alone(config(startup_timeout_s=20.0))
    tokens = [fake.declare_presence(keys.alive(r)) for r in (Role.PLANT, Role.CONTROLLER)]
    plant = Codec(RUN, NJ, Role.PLANT)
    fake.publish(keys.hello(Role.PLANT), plant.hello(1, SHA, "plant", NAMES))
    # on the controller's key, naming the plant: refused; then the plant's own
    fake.publish(keys.abort(Role.CONTROLLER), plant.end(0, 0.0, EndCode.PARTICIPANT_ERROR, Role.PLANT, "x", abort=True))
    fake.publish(keys.abort(Role.PLANT), plant.end(0, 0.0, EndCode.PARTICIPANT_ERROR, Role.PLANT,
                                                   "could not load the arm", abort=True))
    t0 = time.monotonic()
    th.join(30.0)
    for tok in tokens:
        tok.undeclare()
    res = out["res"]
    assert time.monotonic() - t0 < 15.0  # not the start-up timeout
    assert (res.end_code, res.blamed) == (EndCode.PARTICIPANT_ERROR, Role.PLANT), res.error
    assert "could not load the arm" in str(res.error)
    assert any("on the controller's key" in r for r in res.rejected), res.rejected


def test_a_hello_on_the_wrong_roles_key_is_refused():
    th, out, fake, keys = _orchestrator_alone(config(startup_timeout_s=1.5))
    ctrl = Codec(RUN, NJ, Role.CONTROLLER)
    fake.publish(keys.hello(Role.PLANT), ctrl.hello(1, SHA, "controller", NAMES))
    th.join(30.0)
    res = out["res"]
    assert res.end_code == EndCode.STARTUP_TIMEOUT and "no hello from controller, plant" in str(res.error)
    assert any("HELLO naming role CONTROLLER on the plant's key" in r for r in res.rejected), res.rejected


# --------------------------------------------------------------------------- real processes

SMCSPO = [sys.executable, "-P", "-m", "smcspo"]


def _children(pid: int) -> list[tuple[int, str]]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = open(f"/proc/{d}/stat").read()
                cmd = open(f"/proc/{d}/cmdline", "rb").read().split(b"\0")
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append((int(d), " ".join(x.decode() for x in cmd)))
    return out


def test_a_frozen_plant_is_blamed_at_the_first_step_it_did_not_complete(tmp_path):
    """SIGSTOP of the plant past the deadline: steps it completed but reported only once resumed (with
    the ABORT) are recorded, and the step named is the one after them."""
    from smcspo.orchestrator.runtime.zenoh_transport import free_tcp_port

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    orch = subprocess.Popen(SMCSPO + ["run", "fake", "--duration", "600", "--deadline", "1", "--json", "--no-record",
                                      "--run-id", f"frozen-{uuid.uuid4().hex[:6]}", "--listen", ep,
                                      "--set", "runtime.grant_window=32", "--set", "runtime.report_every=16"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60.0
        plant = None
        while plant is None and time.monotonic() < deadline:
            plant = next((pid for pid, cmd in _children(orch.pid) if " smcspo plant " in f" {cmd} "), None)
            time.sleep(0.2)
        assert plant is not None, "no plant process"
        time.sleep(3.0)  # well into the run (a loaded machine starts it late: the run takes 10 min)
        os.kill(plant, signal.SIGSTOP)
        time.sleep(2.5)
        os.kill(plant, signal.SIGCONT)
        out, err = orch.communicate(timeout=60)
    finally:
        if orch.poll() is None:
            os.killpg(orch.pid, signal.SIGKILL)
            orch.communicate()
    s = json.loads(out)
    assert s["end_code"] == "DEADLINE" and s["blamed"] == "plant", (s.get("error"), err[-2000:])
    assert s["steps"] > 0
    assert f"deadline at step {s['steps']} " in s["error"], s["error"]


def test_a_version_2_participant_is_told_in_a_message_it_can_read():
    """Its HELLO on version 2's shared key: answered with a GRANT (it takes the orchestrator from the
    first one) and an ABORT in version 2's layout naming both versions; the run ends as a mismatch."""
    th, out, fake, keys = _orchestrator_alone(config(startup_timeout_s=20.0))
    fake.subscribe(keys.grant)
    fake.subscribe(keys.control)
    old = bytearray(Codec(RUN, NJ, Role.PLANT).hello(1, SHA, "plant", NAMES))
    old[4:6] = (2).to_bytes(2, "little")
    fake.publish(keys.legacy_hello, bytes(old))
    th.join(30.0)
    res = out["res"]
    assert (res.end_code, res.blamed) == (EndCode.MISMATCH, Role.PLANT), res.error
    assert "plant speaks protocol version 2, this orchestrator 3" in str(res.error)
    got = []
    while (ev := fake.recv(0.5)) is not None:
        if type(ev) is Delivery:
            got.append((ev.key, ev.payload))
    v2 = [(k, p) for k, p in got if p[4:6] == (2).to_bytes(2, "little")]
    assert [k for k, _ in v2] == [keys.grant, keys.control], got
    # what a version-2 codec reads: the same layout as this one's ABORT, but for its version
    abort = bytearray(v2[1][1])
    abort[4:6] = (3).to_bytes(2, "little")
    m = Codec(RUN, NJ).decode(bytes(abort), MessageKind.ABORT)
    assert m.code == EndCode.MISMATCH and "install the same smcspo version" in m.reason


def test_the_controller_takes_start_from_the_grant_key_and_drops_the_plants_grants_unwoken():
    """The controller listens to the grant key for START only: the orchestrator's GRANTs (the
    plant's) are dropped by the receiving thread's handler, so they never wake its loop; START,
    and a GRANT from anyone else (rejected by the loop), still reach the loop's inbox."""
    from smcspo.orchestrator.runtime.participants import ControllerParticipant, ParticipantConfig

    tr = InProcessBus().endpoint()
    cfg = ParticipantConfig("grant-key", bytes(32), ("a", "b"), 0.002, orchestrator_id="orch-zid")
    part = ControllerParticipant(tr, cfg, controller=FakeController(2), trajectory=FakeTrajectory(2))
    orch = Codec("grant-key", 2, Role.ORCHESTRATOR)
    key = part.keys.grant
    part._grant_key_input(key, orch.grant(3, 0.006), "orch-zid")
    assert tr.recv(0.0) is None  # dropped, nothing queued
    start = orch.start("plant-zid", "ctrl-zid")
    for payload, sender in ((start, "orch-zid"), (orch.grant(4, 0.008), "someone-else")):
        part._grant_key_input(key, payload, sender)
        assert tr.recv(0.0) == Delivery(key, payload, sender)
