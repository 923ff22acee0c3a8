"""The Zenoh transport: THE chokepoint of the ``zenoh`` API in this project.

Every call into ``zenoh`` is here; a ``zenoh.ZError`` (or any failure of the
binding) becomes a :class:`common.errors.TransportError` naming what was
being done.

Default session configuration (:func:`zenoh_config`): peer mode, multicast
scouting off (no traffic leaves the given endpoints), gossip scouting on so
peers that connect to a common peer also connect to each other directly, no
router. Of two peers that learn of each other by gossip only the one with
the greater Zenoh id opens the link (``autoconnect_strategy``
``greater-zid``): when both opened it at once, Zenoh's low-latency transport
closed both links in 3 of 8 trials here and the run never started. The
unicast transport (scenario key ``runtime.transport``, :data:`TRANSPORTS`) is
Zenoh's queued one by default, with :data:`QUEUE_BATCHES` batches per link
queue: congestion control DROP then loses messages for a receiver that does
not keep up only, so a slow extra reader never stalls a run. Zenoh's
low-latency one (``"lowlatency"``: ``transport/unicast/lowlatency``, which
needs ``qos/enabled = false``: one priority, no batching) writes straight to
each link's socket, and a reader slow enough to fill its socket blocks every
publisher to it: the run stalls (docs/protocol.md, Congestion and loss).
Measured on a quiet 2-CPU machine, default scenario distributed, plant and
controller pinned to a core each, 3 runs each, it gave 3,196-3,248 steps/s
against 2,714-2,749 with the queued transport (a raw ping-pong 143 against
157 us unpinned, 93 us pinned). Three runs of ``benchmarks/bench_slow_reader.py``
(three alternating pairs each) gave the queued one a median 0.79 of the
low-latency one's steps/s at load 2-4, 1.45 and 0.94 at load 6-7, and a reader
sleeping 10 ms per message stalled the low-latency run every time, the queued
one never (docs/protocol.md, Design choices): hence the default. Every peer of a run must agree on the
transport (a ``--zenoh-config`` file is taken as it is, so set it there too, or
leave both out). With the low-latency transport Zenoh lost
the first message above ~45 KB a session sent (a 50 KB message after a few
small ones, in every trial), so no message of this project exceeds
:data:`orchestrator.runtime.protocol.MAX_MESSAGE_BYTES` (32 KiB; OBSERVATION batches
are split) and ``tests/test_transport.py`` checks that one of that
size arrives first time. The orchestrator listens on ``tcp/127.0.0.1:<port>``; the controller
and the plant connect to it (``--connect``) and listen on
``tcp/127.0.0.1:0`` (a free port), so the plant-controller exchange - the
critical path of a step - goes over its own direct TCP link.
``--listen``/``--connect`` replace the endpoints; ``--zenoh-config FILE.json5``
starts from a Zenoh configuration file instead of the defaults (the
endpoint flags still apply on top).

Secure mode (``--secure DIR``, :mod:`orchestrator.runtime.security`): the
role's TLS settings and access control from ``DIR/<role>/`` go on top of
all that, only ``tls/`` endpoints are accepted (the defaults above become
``tls/127.0.0.1:0``), and Zenoh opens and accepts no link of another
protocol (``transport/link/protocols = ["tls"]``).

Receive style. Measured with zenoh-python 1.10 on a 2-CPU machine
(two processes, 232-byte ping / 900-byte pong, express publishers, 5000
round trips, loopback TCP): callback into a ``queue.SimpleQueue`` 6084 rt/s,
FIFO channel ``recv()`` 5897 rt/s, ring channel 6108 rt/s, everything done
inside the callback 6090 rt/s: equal within noise. Callback + SimpleQueue is
used because it is the only one that gives a receive with a timeout (the
channels' ``recv()`` has none) and merges all keys and liveliness events into
one ordered inbox.
"""

from __future__ import annotations

import json
import os
import queue
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from smcspo.common.errors import SecurityError, TransportError
from smcspo.orchestrator.runtime.transport import Delivery, Presence, PresenceToken, Transport


#: Zenoh's async runtime with one receive worker instead of one per core: measured on this
#: 2-core machine (default scenario, distributed, 3 processes) 1977/1977 steps/s against
#: 1378/1403 with Zenoh's default; the lock-step exchange is a chain of single messages, so
#: more receive workers only compete for the cores the plant and controller need. Set
#: ZENOH_RUNTIME yourself to override (Zenoh's own syntax).
DEFAULT_ZENOH_RUNTIME = "(rx: (worker_threads: 1))"

#: Zenoh's unicast transports a run may use (scenario key ``runtime.transport``; every process of a
#: run must use the same). ``queued``: Zenoh's default, a queue per link, so congestion control DROP
#: loses messages for a slow receiver only; ``lowlatency``: written straight to each link's socket,
#: faster, but a reader slow enough to fill its socket blocks the publisher (docs/protocol.md).
TRANSPORTS: tuple[str, ...] = ("queued", "lowlatency")
DEFAULT_TRANSPORT = "queued"
#: Batches each link's queue holds (the priority the project publishes at) on the queued transport.
#: Measured on the loaded 2-core machine (load 9), bursts of 50 small messages, 5 rounds: Zenoh's
#: default 2 lost 0, 12, 2, 16, 16 of 50 (congestion control DROP), 16 lost none.
QUEUE_BATCHES = 16

#: Of two gossip-discovered peers only the greater Zenoh id connects (see the module docstring).
AUTOCONNECT_STRATEGY = {"peer": {"to_router": "always", "to_peer": "greater-zid"}}


def _zenoh():
    if not os.environ.get("ZENOH_RUNTIME"):  # read by Zenoh when its runtime starts (first session)
        os.environ["ZENOH_RUNTIME"] = DEFAULT_ZENOH_RUNTIME
    try:
        import zenoh
    except ImportError as exc:  # pragma: no cover - a dependency
        raise TransportError("eclipse-zenoh is not importable; install it with `pip install eclipse-zenoh`") from exc
    return zenoh


@dataclass(frozen=True)
class ZenohSettings:
    """Where a session listens and connects, and an optional base config file.

    Attributes
    ----------
    listen : tuple of str
        Zenoh endpoints to listen on (``tcp/127.0.0.1:7447``); empty: the default
        of the role (see :func:`zenoh_config`).
    connect : tuple of str
        Endpoints to connect to.
    config_file : str or None
        A Zenoh JSON5 configuration file to start from.
    secure_dir : str or None
        Secure mode: the directory of ``smcspo secure init`` whose ``role`` folder is used.
    role : str or None
        ``"orchestrator"``, ``"plant"`` or ``"controller"``; needed with ``secure_dir``.
    transport : str
        One of :data:`TRANSPORTS` (ignored with ``config_file``: the file says).
    """

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    secure_dir: str | None = None
    role: str | None = None
    transport: str = DEFAULT_TRANSPORT

    def cli_args(self) -> list[str]:
        """The command-line flags that reproduce these settings."""
        out: list[str] = []
        for e in self.listen:
            out += ["--listen", e]
        for e in self.connect:
            out += ["--connect", e]
        if self.config_file:
            out += ["--zenoh-config", str(self.config_file)]
        if self.secure_dir:
            out += ["--secure", str(self.secure_dir)]
        return out


def check_endpoint(endpoint: str) -> str:
    """Validate a Zenoh endpoint's shape (``proto/address``); raise TransportError otherwise."""
    proto, sep, addr = endpoint.partition("/")
    if not sep or not proto or not addr:
        raise TransportError(f"Zenoh endpoint {endpoint!r} is not of the form proto/address, e.g. tcp/127.0.0.1:7447")
    return endpoint


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on ``host`` a moment ago (for the orchestrator's listen endpoint)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def zenoh_config(settings: ZenohSettings, default_listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)):
    """Build a ``zenoh.Config`` from ``settings`` (peer mode, multicast scouting off, no router)."""
    zenoh = _zenoh()
    try:
        if settings.config_file:
            path = Path(settings.config_file)
            if not path.is_file():
                raise TransportError(f"Zenoh config file {path} does not exist (--zenoh-config)")
            conf = zenoh.Config.from_file(str(path))
        else:
            conf = zenoh.Config()
            conf.insert_json5("mode", '"peer"')
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("scouting/gossip/enabled", "true")
            conf.insert_json5("scouting/gossip/autoconnect_strategy", json.dumps(AUTOCONNECT_STRATEGY))
            if settings.transport == "lowlatency":
                conf.insert_json5("transport/unicast/lowlatency", "true")
                conf.insert_json5("transport/unicast/qos/enabled", "false")
            else:
                if settings.transport != "queued":
                    raise TransportError(f"unknown Zenoh transport {settings.transport!r}; use one of "
                                         f"{', '.join(TRANSPORTS)}")
                # 16 batches (Zenoh's most; 2 by default) in each link's queue of our priority: a
                # burst (a split OBSERVATION, START + GRANT) never meets a full queue on a loaded
                # machine, so DROP loses messages for a receiver that does not keep up only
                conf.insert_json5("transport/link/tx/queue/size/data", str(QUEUE_BATCHES))
        if settings.secure_dir:
            default_listen = tuple(e.replace("tcp/", "tls/", 1) for e in default_listen)
        listen = tuple(check_endpoint(e) for e in settings.listen) or (
            () if settings.config_file else default_listen)
        if settings.secure_dir:
            from smcspo.orchestrator.runtime.security import apply_secure_settings, check_secure_endpoints

            check_secure_endpoints(listen, "--listen")
            check_secure_endpoints(settings.connect, "--connect")
            apply_secure_settings(conf, settings.secure_dir, settings.role or "")
        if listen or not settings.config_file:
            conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if settings.connect:
            conf.insert_json5("connect/endpoints",
                              json.dumps([check_endpoint(e) for e in settings.connect]))
    except (TransportError, SecurityError):
        raise
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError and the binding's own errors
        raise TransportError(f"invalid Zenoh configuration ({settings}): {exc}") from exc
    return conf


def _sender(sample) -> str:
    """The zid of the session that published ``sample`` ("" when it did not say: its source info).

    Without TLS and access control (insecure mode) this is what the sender claims, not a proof.
    The text of each zid is made once (:data:`_ZID_TEXT`): 0.5 us a message instead of 1.0 here."""
    info = sample.source_info
    if info is None:
        return ""
    zid = info.source_id.zid
    text = _ZID_TEXT.get(zid)
    if text is None:
        if len(_ZID_TEXT) >= 1024:  # a run hears a handful of sessions; a flood of forged ids stays bounded
            _ZID_TEXT.clear()
        text = _ZID_TEXT[zid] = str(zid)
    return text


#: zenoh.ZenohId -> its text, for :func:`_sender`
_ZID_TEXT: dict = {}


class _ZenohToken(PresenceToken):
    def __init__(self, token):
        self._token = token

    def undeclare(self) -> None:
        if self._token is not None:
            tok, self._token = self._token, None
            try:
                tok.undeclare()
            except Exception:  # noqa: BLE001 - session may already be closed
                pass


class ZenohTransport(Transport):
    """A Zenoh session behind the :class:`~orchestrator.runtime.transport.Transport` interface.

    Parameters
    ----------
    settings : ZenohSettings
        Endpoints and optional config file.
    default_listen : tuple of str
        Listen endpoints when ``settings.listen`` is empty.
    """

    def __init__(self, settings: ZenohSettings = ZenohSettings(),
                 default_listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)):
        zenoh = _zenoh()
        self._z = zenoh
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._entities: list = []
        self._closed = False
        conf = zenoh_config(settings, default_listen)
        #: secure mode (TLS and access control; the keys a session may use are the role's only)
        self.secure = bool(settings.secure_dir)
        try:
            self._session = zenoh.open(conf)
        except Exception as exc:  # noqa: BLE001
            raise TransportError(f"cannot open a Zenoh session with {settings}: {exc}") from exc

    def _call(self, what: str, fn, *args, **kwargs):
        if self._closed:
            raise TransportError(f"cannot {what}: Zenoh transport is closed")
        try:
            return fn(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - zenoh.ZError and binding errors
            raise TransportError(f"Zenoh failed to {what}: {exc}") from exc

    @property
    def zid(self) -> str:
        return str(self._session.zid())

    @property
    def id(self) -> str:
        """This session's Zenoh id (what receivers see as :attr:`Delivery.sender`)."""
        return self.zid

    def publisher(self, key: str, identify: bool = False, critical: bool = False) -> Callable[[bytes], None]:
        z = self._z
        # Congestion control. BLOCK (the publisher waits while a receiver's queue is full) lets one
        # slow extra subscriber throttle or stall the whole run; DROP drops for that receiver only
        # (each link has its own queue, and the lock-step exchange never fills the queue of a
        # receiver that keeps up: one message in flight; a lost one is sent again, participants.py).
        # END/ABORT (``critical``) still block, bounded by Zenoh's ``wait_before_close``. Only the
        # queued transport applies it: the low-latency one writes straight to the socket (measured
        # in docs/protocol.md, Congestion and loss). Ping-pong, 3 x 3000 round trips, 7 joints:
        # BLOCK 340/336/339 us, DROP 343/340/342 us.
        pub = self._call(f"declare a publisher on {key}", self._session.declare_publisher, key,
                         express=True,
                         congestion_control=z.CongestionControl.BLOCK if critical else z.CongestionControl.DROP,
                         reliability=z.Reliability.RELIABLE)
        self._entities.append(pub)
        raw_put = pub.put
        if identify:
            # the sample's source info names this session (zid, what receivers see as the sender).
            # One SourceInfo for every message (its sequence number stays 1; nothing reads it):
            # building one per message cost 3 us of a ping-pong round trip here (146-160 against
            # 150-163 us; attaching and reading the source info cost 23-28 us of 125-176 us)
            info = z.SourceInfo(pub.id, 1)

            def put(payload: bytes) -> None:
                try:
                    raw_put(payload, source_info=info)
                except Exception as exc:  # noqa: BLE001
                    raise TransportError(f"Zenoh failed to publish on {key}: {exc}") from exc

            return put

        def put(payload: bytes) -> None:
            try:
                raw_put(payload)
            except Exception as exc:  # noqa: BLE001
                raise TransportError(f"Zenoh failed to publish on {key}: {exc}") from exc

        return put

    def subscribe(self, key_expr: str, handler: Callable[..., None] | None = None,
                  with_sender: bool = False) -> None:
        if handler is not None:
            if with_sender:
                def on_sample(sample) -> None:
                    handler(str(sample.key_expr), sample.payload.to_bytes(), _sender(sample))
            elif "*" in key_expr:
                def on_sample(sample) -> None:
                    handler(str(sample.key_expr), sample.payload.to_bytes())
            else:
                def on_sample(sample) -> None:
                    handler(key_expr, sample.payload.to_bytes())
        else:
            put = self._inbox.put

            def on_sample(sample) -> None:
                put(Delivery(str(sample.key_expr), sample.payload.to_bytes(), _sender(sample)))

        sub = self._call(f"subscribe to {key_expr}", self._session.declare_subscriber, key_expr, on_sample)
        self._entities.append(sub)

    def declare_presence(self, key: str) -> PresenceToken:
        tok = self._call(f"declare the liveliness token {key}",
                         lambda: self._session.liveliness().declare_token(key))
        return _ZenohToken(tok)

    def watch_presence(self, key_expr: str) -> None:
        put = self._inbox.put
        put_kind = self._z.SampleKind.PUT

        def on_token(sample) -> None:
            put(Presence(str(sample.key_expr), sample.kind == put_kind))

        sub = self._call(f"watch liveliness of {key_expr}",
                         lambda: self._session.liveliness().declare_subscriber(key_expr, on_token, history=True))
        self._entities.append(sub)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except Exception:  # noqa: BLE001 - best effort on shutdown
                pass
        self._entities.clear()
        try:
            self._session.close()
        except Exception as exc:  # noqa: BLE001
            raise TransportError(f"Zenoh failed to close the session: {exc}") from exc
