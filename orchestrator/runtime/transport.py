"""One transport interface, two implementations (in-process here, Zenoh in zenoh_transport).

A transport moves opaque ``bytes`` between participants by key expression and
reports the presence (liveliness) of participants. Everything a participant
receives arrives in one inbox, in arrival order, and is taken with
:meth:`Transport.recv` and a timeout, so each participant is a single loop:

- :class:`Delivery` ``(key, payload)``: a message published on a key the
  endpoint subscribed to (with :meth:`Transport.subscribe`);
- :class:`Presence` ``(key, alive)``: a liveliness token matching a
  :meth:`Transport.watch_presence` expression appeared (``alive=True``; also
  for tokens that already existed) or disappeared (its owner closed or died).

Key expressions are ``/``-separated chunks; ``*`` matches one chunk and
``**`` any number (Zenoh's rules, the subset the runtime uses).

The in-process transport (:class:`InProcessBus` + :class:`InProcessTransport`)
connects endpoints living in one Python process (participants on threads)
with exactly the same semantics: it is what ``smcspo run --in-process`` and
the orchestration tests use.
"""

from __future__ import annotations

import abc
import queue
import threading
from typing import Callable, NamedTuple

from smcspo.common.errors import TransportError


class Delivery(NamedTuple):
    """A message: its key, its bytes, and who sent it (``sender``: the sending session's id when
    the publisher identifies itself, see :meth:`Transport.publisher`; ``""`` when unknown)."""

    key: str
    payload: bytes
    sender: str = ""


class Presence(NamedTuple):
    key: str
    alive: bool


class Wake(NamedTuple):
    """Put in the inbox by :meth:`Transport.wake` (a direct handler asks the loop to look)."""


Event = Delivery | Presence | Wake


def key_matches(expr: str, key: str) -> bool:
    """Whether concrete ``key`` matches key expression ``expr`` (``*``: one chunk, ``**``: any)."""
    e, k = expr.split("/"), key.split("/")

    def match(i: int, j: int) -> bool:
        while i < len(e):
            if e[i] == "**":
                return any(match(i + 1, jj) for jj in range(j, len(k) + 1))
            if j >= len(k) or (e[i] != "*" and e[i] != k[j]):
                return False
            i, j = i + 1, j + 1
        return j == len(k)

    return match(0, 0)


class PresenceToken(abc.ABC):
    @abc.abstractmethod
    def undeclare(self) -> None:
        """Withdraw the token (idempotent)."""


class Transport(abc.ABC):
    """What a participant needs from the network.

    Publishing never blocks on the receiver's processing: a receiver that
    cannot keep up loses messages (Zenoh: congestion control DROP on every
    publisher but the run's last words, see :meth:`publisher`), the others
    do not; delivery between two endpoints that keep up is reliable and in
    order (Zenoh: reliable, express).
    """

    #: This endpoint's id as receivers see it in :attr:`Delivery.sender` (Zenoh: the session's zid).
    id: str = ""

    @abc.abstractmethod
    def publisher(self, key: str, identify: bool = False, critical: bool = False) -> Callable[[bytes], None]:
        """Declare a publisher on concrete ``key``; return its ``put(payload)`` function.

        ``identify``: receivers learn this endpoint's :attr:`id` as the ``sender`` of
        each message (Zenoh: the sample's source info; a few microseconds a message,
        so the per-step SAMPLE/COMMAND exchange does not use it). ``critical``: a
        message that must not be dropped for a slow receiver (END/ABORT: Zenoh blocks,
        bounded by its ``wait_before_close``, instead of dropping).
        """

    def publish(self, key: str, payload: bytes, identify: bool = True, critical: bool = True) -> None:
        """Publish once on ``key`` (declares a publisher the first time)."""
        pubs = self.__dict__.setdefault("_pubs", {})
        put = pubs.get(key)
        if put is None:
            put = pubs[key] = self.publisher(key, identify=identify, critical=critical)
        put(payload)

    @abc.abstractmethod
    def subscribe(self, key_expr: str, handler: Callable[..., None] | None = None,
                  with_sender: bool = False) -> None:
        """Receive messages published on keys matching ``key_expr``.

        Without ``handler`` they go to the inbox as :class:`Delivery`. With
        one, a transport that has receive threads of its own (Zenoh) calls
        ``handler(key, payload)`` (``handler(key, payload, sender)`` with
        ``with_sender``) directly on them (no hand-off; the handler
        must be thread-safe and quick); one without (in-process) still queues
        a :class:`Delivery` and the owner's loop calls the handler. Either
        way the handler sees every message once, in order.
        """

    def wake(self) -> None:
        """Put a :class:`Wake` event in the inbox (thread-safe)."""
        self._inbox.put(Wake())

    def enqueue(self, delivery: Delivery) -> None:
        """Put ``delivery`` in the inbox (thread-safe): what a subscription without a handler does,
        for a handler that passes on only some of its messages."""
        self._inbox.put(delivery)

    def recv(self, timeout: float | None) -> Event | None:
        """Next inbox event, waiting at most ``timeout`` s (None: forever); None on timeout.

        Every transport keeps its events in ``self._inbox`` (a thread-safe queue).
        """
        try:
            if timeout is not None and timeout <= 0:
                return self._inbox.get_nowait()
            return self._inbox.get(timeout=timeout)
        except queue.Empty:
            return None

    @abc.abstractmethod
    def declare_presence(self, key: str) -> PresenceToken:
        """Declare a liveliness token on ``key``; it vanishes when undeclared or the endpoint closes/dies."""

    @abc.abstractmethod
    def watch_presence(self, key_expr: str) -> None:
        """Report tokens matching ``key_expr`` (existing and future) as :class:`Presence` events."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release everything (idempotent); this endpoint's tokens disappear."""

    def __enter__(self) -> "Transport":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------- in-process


class InProcessBus:
    """The shared medium of in-process endpoints (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subs: list[tuple[str, "InProcessTransport"]] = []
        self._watchers: list[tuple[str, "InProcessTransport"]] = []
        self._tokens: dict[int, tuple[str, "InProcessTransport"]] = {}
        self._next_token = 0
        # key -> endpoints subscribed (cache, rebuilt on subscribe/close)
        self._routes: dict[str, tuple["InProcessTransport", ...]] = {}

    def endpoint(self) -> "InProcessTransport":
        return InProcessTransport(self)

    def _route(self, key: str) -> tuple["InProcessTransport", ...]:
        r = self._routes.get(key)
        if r is None:
            with self._lock:
                r = tuple(ep for expr, ep in self._subs if key_matches(expr, key))
                self._routes[key] = r
        return r

    def _deliver(self, key: str, payload: bytes, sender: str = "") -> None:
        for ep in self._route(key):
            ep._inbox.put(Delivery(key, payload, sender))

    def _add_sub(self, expr: str, ep: "InProcessTransport") -> None:
        with self._lock:
            self._subs.append((expr, ep))
            self._routes.clear()

    def _add_watch(self, expr: str, ep: "InProcessTransport") -> None:
        with self._lock:
            self._watchers.append((expr, ep))
            existing = [key for key, _ in self._tokens.values() if key_matches(expr, key)]
        for key in existing:
            ep._inbox.put(Presence(key, True))

    def _add_token(self, key: str, ep: "InProcessTransport") -> int:
        with self._lock:
            tid = self._next_token
            self._next_token += 1
            self._tokens[tid] = (key, ep)
            watchers = [w for expr, w in self._watchers if key_matches(expr, key)]
        for w in watchers:
            w._inbox.put(Presence(key, True))
        return tid

    def _drop_token(self, tid: int) -> None:
        with self._lock:
            entry = self._tokens.pop(tid, None)
            if entry is None:
                return
            key = entry[0]
            watchers = [w for expr, w in self._watchers if key_matches(expr, key)]
        for w in watchers:
            w._inbox.put(Presence(key, False))

    def _drop_endpoint(self, ep: "InProcessTransport") -> None:
        with self._lock:
            self._subs = [(e, x) for e, x in self._subs if x is not ep]
            self._watchers = [(e, x) for e, x in self._watchers if x is not ep]
            self._routes.clear()
            mine = [tid for tid, (_, x) in self._tokens.items() if x is ep]
        for tid in mine:
            self._drop_token(tid)


class _InProcessToken(PresenceToken):
    def __init__(self, bus: InProcessBus, tid: int):
        self._bus, self._tid, self._done = bus, tid, False

    def undeclare(self) -> None:
        if not self._done:
            self._done = True
            self._bus._drop_token(self._tid)


class InProcessTransport(Transport):
    """An endpoint on an :class:`InProcessBus` (one per participant)."""

    _count = 0
    _count_lock = threading.Lock()

    def __init__(self, bus: InProcessBus):
        self._bus = bus
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._closed = False
        with InProcessTransport._count_lock:
            InProcessTransport._count += 1
            self.id = f"inproc-{InProcessTransport._count}"

    def _check_open(self) -> None:
        if self._closed:
            raise TransportError("in-process transport endpoint is closed")

    def publisher(self, key: str, identify: bool = False, critical: bool = False) -> Callable[[bytes], None]:
        self._check_open()
        bus = self._bus
        sender = self.id if identify else ""

        def put(payload: bytes) -> None:
            if self._closed:
                raise TransportError(f"cannot publish on {key}: endpoint closed")
            bus._deliver(key, bytes(payload), sender)

        return put

    def subscribe(self, key_expr: str, handler: Callable[..., None] | None = None,
                  with_sender: bool = False) -> None:
        self._check_open()
        self._bus._add_sub(key_expr, self)

    def declare_presence(self, key: str) -> PresenceToken:
        self._check_open()
        return _InProcessToken(self._bus, self._bus._add_token(key, self))

    def watch_presence(self, key_expr: str) -> None:
        self._check_open()
        self._bus._add_watch(key_expr, self)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._bus._drop_endpoint(self)
