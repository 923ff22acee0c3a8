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

CHANNELS = ("hello", "scenario", "grant", "sample", "command", "observation", "control", "abort")
_ROLE = {"orchestrator": Role.ORCHESTRATOR, "plant": Role.PLANT, "controller": Role.CONTROLLER}


def _config(kind: str, connect: list[str], secure_dir: str | None, other_dir: str | None):
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "true")  # learn every peer it can, to try each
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
    elif kind.startswith("role:"):
        folder = Path(secure_dir) / kind[5:]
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
    return CHANNELS, CHANNELS


class Intruder:
    """One intruder session: subscribed, and forging on a thread until :meth:`stop`."""

    def __init__(self, kind: str, run_id: str, n_joints: int, connect: list[str], secure_dir: str | None = None,
                 other_dir: str | None = None, period_s: float = 0.005):
        self.kind, self.run_id, self.n = kind, run_id, n_joints
        self.received: dict[str, int] = {}
        self.tokens: list[str] = []
        self.published = 0
        self._stop = threading.Event()
        self._period = period_s
        # two sessions, so that what the reader hears is never its own forgery (liveliness
        # subscribers have no allowed_origin): both connect to the run, not to each other
        # (a certified intruder's tokens are not counted, so it keeps to one session)
        self.session = zenoh.open(_config(kind, connect, secure_dir, other_dir))
        self.forger = (self.session if kind.startswith("role:")
                       else zenoh.open(_config(kind, connect, secure_dir, other_dir)))
        self.subscribe_to, self.publish_on = channels_of(kind)
        remote = zenoh.Locality.REMOTE
        self._subs = [self.session.declare_subscriber(f"smcspo/{run_id}/{ch}", self._counter(ch),
                                                      allowed_origin=remote) for ch in self.subscribe_to]
        self._subs.append(self.session.liveliness().declare_subscriber(
            f"smcspo/{run_id}/alive/*", lambda s: self.tokens.append(str(s.key_expr)), history=True))
        # forged presence of every role but its own (a second token of its own role is what a
        # stolen certificate may do, and would only confuse the liveness of this test's run)
        own = kind[5:] if kind.startswith("role:") else None
        self._tokens = [] if not self.publish_on else [
            self.forger.liveliness().declare_token(f"smcspo/{run_id}/alive/{r}") for r in ROLES if r != own]
        self._thread = threading.Thread(target=self._forge, daemon=True)
        self._thread.start()

    def _counter(self, ch: str):
        def on_sample(sample) -> None:
            self.received[ch] = self.received.get(ch, 0) + 1
        return on_sample

    def _forge(self) -> None:
        if not self.publish_on:
            return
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
                if ch == "hello":
                    msgs[ch] = codec.hello(4242, bytes(32), "intruder", tuple(f"j{i}" for i in range(n)))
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
    a = ap.parse_args(argv)
    intruders = [Intruder(k, a.run_id, a.joints, a.connect, a.secure, a.other) for k in a.kind]
    print("ready", flush=True)
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    done.wait(a.seconds)
    for it in intruders:
        print(json.dumps(it.stop()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
