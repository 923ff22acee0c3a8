"""Intruder Zenoh sessions for the secure-mode tests (a helper script, not a test module).

An intruder is a raw Zenoh session - not the project's transport, and with no
access control of its own - that connects to a run's endpoints, subscribes
to the run's keys and publishes well-formed forged messages (the right run
tag, the current steps, absurd values) on them. Kinds (``--kind``):

- ``tcp``: plain TCP, no TLS;
- ``nocert``: TLS trusting the run CA (its certificate is public) but with no
  client certificate;
- ``othercert``: a role certificate of another ``smcspo secure init`` directory;
- ``role:<r>``: the run's own certificate of role ``r``, used for what ``r`` may not do:
  it publishes only on the channels ``r`` does not publish and subscribes only to
  the channels that are not ``r``'s inputs;
- ``forge:<r>``: the run's own certificate of role ``r``, used for what a second holder
  of it may do: it publishes well-formed forgeries on exactly the channels ``r`` publishes
  (a valid HELLO of ``r`` - the scenario's sha256 and joints from ``--sha``, ``--joints-of`` -
  and one naming the other participant; SAMPLE/COMMAND/OBSERVATION of the current step, which
  it follows from the grant key when ``r`` may read it; START, GRANT, END, ABORT), and reads
  nothing; ``claim:<r>:<as>``: certificate ``r``, only a valid HELLO of role ``as`` (``plant``
  or ``controller``), on ``as``'s key and on ``r``'s own (a squatter at start-up);
- ``reader``: plain TCP, subscribes to everything, publishes nothing (the positive
  control in an insecure run).

Run as ``python tests/zenoh_intruder.py --run-id ID --connect EP ... --kind K ...``:
it prints ``ready`` once its sessions are open, forges until its standard input
closes (or ``--seconds`` pass), then prints one JSON line per intruder:
``{"kind", "received": {channel: count}, "tokens": [...], "published": n}``.
Only messages from other sessions are counted (``allowed_origin = REMOTE``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("ZENOH_RUNTIME", "(rx: (worker_threads: 1))")

import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from smcspo.orchestrator.runtime.protocol import COMMAND_FIELDS, Codec, EndCode, Role  # noqa: E402
from smcspo.orchestrator.runtime.security import PUBLISHES, ROLES, SUBSCRIBES  # noqa: E402

CHANNELS = ("hello/plant", "hello/controller", "scenario/plant", "scenario/controller", "grant", "sample", "command",
            "observation", "control", "abort/plant", "abort/controller")
_ROLE = {"orchestrator": Role.ORCHESTRATOR, "plant": Role.PLANT, "controller": Role.CONTROLLER}


def _config(kind: str, connect: list[str], secure_dir: str | None, other_dir: str | None,
            transport: str = "queued"):
    """A session that links to a run's peers: it must use the run's unicast transport (``runtime.transport``)."""
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "true")  # learn every peer it can, to try each
    if transport == "lowlatency":
        c.insert_json5("transport/unicast/lowlatency", "true")
        c.insert_json5("transport/unicast/qos/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    proto = "tcp" if kind in ("tcp", "reader") else "tls"
    c.insert_json5("connect/endpoints", json.dumps([f"{proto}/{e.partition('/')[2]}" for e in connect]))
    tls = {"verify_name_on_connect": False}
    if kind == "nocert":
        tls["root_ca_certificate"] = str(Path(secure_dir) / "plant" / "ca.pem")
    elif kind == "othercert":
        folder = Path(other_dir) / "plant"
        tls.update(root_ca_certificate=str(Path(secure_dir) / "plant" / "ca.pem"),
                   connect_certificate=str(folder / "cert.pem"), connect_private_key=str(folder / "key.pem"),
                   enable_mtls=True)
    elif kind.startswith(("role:", "forge:", "claim:")):
        folder = Path(secure_dir) / kind.split(":")[1]
        tls.update(root_ca_certificate=str(folder / "ca.pem"), connect_certificate=str(folder / "cert.pem"),
                   connect_private_key=str(folder / "key.pem"), listen_certificate=str(folder / "cert.pem"),
                   listen_private_key=str(folder / "key.pem"), enable_mtls=True)
    if proto == "tls":
        c.insert_json5("transport/link/tls", json.dumps(tls))
    return c


def channels_of(kind: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(channels it subscribes to, channels it publishes on) for an intruder ``kind``."""
    if kind == "reader":
        return CHANNELS, ()
    if kind.startswith("role:"):
        r = kind[5:]
        return (tuple(c for c in CHANNELS if c not in SUBSCRIBES[r]),
                tuple(c for c in CHANNELS if c not in PUBLISHES[r]))
    if kind.startswith("forge:"):
        return (), PUBLISHES[kind[6:]]
    if kind.startswith("claim:"):
        r, as_ = kind.split(":")[1:]
        return (), tuple(dict.fromkeys((f"hello/{as_}", f"hello/{r}" if r != "orchestrator" else f"hello/{as_}")))
    return CHANNELS, CHANNELS


class Intruder:
    """One intruder session: subscribed, and forging on a thread until :meth:`stop`."""

    def __init__(self, kind: str, run_id: str, n_joints: int, connect: list[str], secure_dir: str | None = None,
                 other_dir: str | None = None, period_s: float = 0.005, sha: bytes = bytes(32),
                 joint_names: tuple[str, ...] = ()):
        self.kind, self.run_id, self.n = kind, run_id, n_joints
        self.sha, self.joint_names = sha, tuple(joint_names) or tuple(f"j{i}" for i in range(n_joints))
        self.step = 0  # the latest grant heard (forge:plant, forge:controller)
        self.received: dict[str, int] = {}
        self.tokens: list[str] = []
        self.published = 0
        self._stop = threading.Event()
        self._period = period_s
        # two sessions, so that what the reader hears is never its own forgery (liveliness
        # subscribers have no allowed_origin): both connect to the run, not to each other
        # (a certified intruder's tokens are not counted, so it keeps to one session)
        self.session = zenoh.open(_config(kind, connect, secure_dir, other_dir))
        certified = kind.startswith(("role:", "forge:", "claim:"))
        self.forger = self.session if certified else zenoh.open(_config(kind, connect, secure_dir, other_dir))
        self.subscribe_to, self.publish_on = channels_of(kind)
        remote = zenoh.Locality.REMOTE
        self._subs = [self.session.declare_subscriber(f"smcspo/{run_id}/{ch}", self._counter(ch),
                                                      allowed_origin=remote) for ch in self.subscribe_to]
        self._subs.append(self.session.liveliness().declare_subscriber(
            f"smcspo/{run_id}/alive/*", lambda s: self.tokens.append(str(s.key_expr)), history=True))
        # forged presence of every role but its own (a second token of its own role is what a
        # stolen certificate may do, and would only confuse the liveness of this test's run)
        own = kind[5:] if kind.startswith("role:") else None
        if kind.startswith(("forge:", "claim:")):
            self.publish_on = tuple(self.publish_on)
            if kind in ("forge:plant", "forge:controller"):  # follow the run's step from its grants
                self._subs.append(self.session.declare_subscriber(f"smcspo/{run_id}/grant", self._grant,
                                                                  allowed_origin=remote))
            own = "all"  # no forged presence: a second token of its own role only confuses liveliness
        self._tokens = [] if not self.publish_on or own == "all" else [
            self.forger.liveliness().declare_token(f"smcspo/{run_id}/alive/{r}") for r in ROLES if r != own]
        self._thread = threading.Thread(target=self._forge, daemon=True)
        self._thread.start()

    def _grant(self, sample) -> None:
        buf = sample.payload.to_bytes()
        if len(buf) == 48 and buf[6] == 2:  # a GRANT: the header's step
            self.step = max(self.step, int.from_bytes(buf[24:32], "little", signed=True))

    def _counter(self, ch: str):
        def on_sample(sample) -> None:
            self.received[ch] = self.received.get(ch, 0) + 1
        return on_sample

    def _forge(self) -> None:
        if not self.publish_on:
            return
        if self.kind.startswith(("forge:", "claim:")):
            return self._forge_certified()
        keys = {ch: f"smcspo/{self.run_id}/{ch}" for ch in self.publish_on}
        n, remote = self.n, zenoh.Locality.REMOTE
        big = np.full(n, 1e6)
        sender = {"grant": Role.ORCHESTRATOR, "control": Role.ORCHESTRATOR, "sample": Role.PLANT,
                  "observation": Role.PLANT, "command": Role.CONTROLLER}
        codecs = {ch: Codec(self.run_id, n, sender.get(ch, Role.PLANT)) for ch in keys}
        k = 0
        while not self._stop.wait(self._period):
            t = 0.002 * k
            msgs = {}
            for ch in keys:
                codec = codecs[ch]
                if ch.startswith("hello/"):
                    msgs[ch] = Codec(self.run_id, n, _ROLE[ch[6:]]).hello(4242, bytes(32), "intruder",
                                                                            tuple(f"j{i}" for i in range(n)))
                elif ch == "grant":
                    msgs[ch] = codec.grant(10_000_000, 0.0)
                elif ch == "sample":
                    msgs[ch] = codec.sample(k, t, big, big, big)
                elif ch == "command":
                    msgs[ch] = codec.command(k, t, [big] * len(COMMAND_FIELDS))
                elif ch == "observation":
                    msgs[ch] = codec.observation(k, t, k, np.zeros((1, 2 + 18 * n)))
                elif ch == "control":
                    msgs[ch] = codec.end(k, t, EndCode.OK)
                else:
                    msgs[ch] = codec.end(k, t, EndCode.PARTICIPANT_ERROR, Role.CONTROLLER, "intruder", abort=True)
            for ch, m in msgs.items():
                try:
                    self.forger.put(keys[ch], m, allowed_destination=remote)
                    self.published += 1
                except Exception:  # noqa: BLE001 - an intruder keeps trying
                    pass
            k += 1

    def _forge_certified(self) -> None:
        """Forgeries a second holder of a role's certificate may publish (``forge:``, ``claim:``)."""
        n, run = self.n, self.run_id
        codecs = {r: Codec(run, n, r) for r in (Role.ORCHESTRATOR, Role.PLANT, Role.CONTROLLER)}
        other = {Role.PLANT: Role.CONTROLLER, Role.CONTROLLER: Role.PLANT}
        pubs = {ch: self.forger.declare_publisher(f"smcspo/{run}/{ch}") for ch in self.publish_on}
        big = np.full(n, 1e3)
        fake_id = str(self.forger.zid())
        t0 = time.monotonic()
        while not self._stop.wait(self._period):
            k = self.step if self.kind in ("forge:plant", "forge:controller") else int((time.monotonic() - t0) / 0.002)
            msgs = []
            for ch in self.publish_on:
                base, _, label = ch.partition("/")
                if base == "hello":
                    role = _ROLE[self.kind.split(":")[2] if self.kind.startswith("claim:") else label]
                    msgs.append((ch, codecs[role].hello(4242, self.sha, "squatter", self.joint_names)))
                    if self.kind.startswith("forge:"):  # naming the other participant on its own key
                        msgs.append((ch, codecs[other[role]].hello(4242, self.sha, "squatter", self.joint_names)))
                elif base == "abort":
                    role = _ROLE[label]
                    for r in (role, other[role]):
                        msgs.append((ch, codecs[r].end(k, 0.002 * k, EndCode.PARTICIPANT_ERROR, r, "forged",
                                                       abort=True)))
                elif base == "scenario":
                    msgs.append((ch, b'{"forged": true}'))
                elif ch == "sample":
                    msgs += [(ch, codecs[Role.PLANT].sample(j, 0.002 * j, big, big, big)) for j in (k, k + 1)]
                elif ch == "command":
                    msgs += [(ch, codecs[Role.CONTROLLER].command(j, 0.002 * j, [big] * len(COMMAND_FIELDS)))
                             for j in (k - 1, k) if j >= 0]
                elif ch == "observation":
                    msgs.append((ch, codecs[Role.PLANT].observation(k, 0.002 * k, k, np.zeros((0, 2 + 18 * n)))))
                elif ch == "grant":
                    orch = codecs[Role.ORCHESTRATOR]
                    msgs += [(ch, orch.start(fake_id, fake_id)), (ch, orch.grant(k + 1, 0.002 * (k + 1))),
                             (ch, orch.grant(10_000, 20.0))]
                elif ch == "control":
                    orch = codecs[Role.ORCHESTRATOR]
                    msgs += [(ch, orch.end(k, 0.002 * k, EndCode.OK, Role.NONE, "forged end")),
                             (ch, orch.end(k, 0.002 * k, EndCode.PARTICIPANT_ERROR, Role.PLANT, "forged", abort=True))]
            for ch, m in msgs:
                try:  # identified, as the project's sessions are: its own session id in the source info
                    pubs[ch].put(m, source_info=zenoh.SourceInfo(pubs[ch].id, self.published + 1))
                    self.published += 1
                except Exception:  # noqa: BLE001 - an intruder keeps trying
                    pass

    def stop(self) -> dict:
        self._stop.set()
        self._thread.join(5.0)
        report = {"kind": self.kind, "received": dict(self.received), "tokens": sorted(set(self.tokens)),
                  "published": self.published, "subscribed": list(self.subscribe_to),
                  "forged": list(self.publish_on)}
        for session in {id(s): s for s in (self.forger, self.session)}.values():
            try:
                session.close()
            except Exception:  # noqa: BLE001
                pass
        return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--run-id", required=True)
    ap.add_argument("--joints", type=int, default=7)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--kind", action="append", default=[])
    ap.add_argument("--secure", help="the run's secure directory (for its CA and role certificates)")
    ap.add_argument("--other", help="another secure directory (othercert)")
    ap.add_argument("--seconds", type=float, default=120.0, help="stop after this long at the latest")
    ap.add_argument("--sha", default="00" * 32, help="scenario sha256 (hex) of the HELLOs of forge: and claim:")
    ap.add_argument("--joint-name", action="append", default=[], help="joint names of those HELLOs")
    a = ap.parse_args(argv)
    intruders = [Intruder(k, a.run_id, a.joints, a.connect, a.secure, a.other, sha=bytes.fromhex(a.sha),
                          joint_names=tuple(a.joint_name)) for k in a.kind]
    print("ready", flush=True)
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    done.wait(a.seconds)
    for it in intruders:
        print(json.dumps(it.stop()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
