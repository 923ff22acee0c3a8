"""The transport interface: in-process and Zenoh (loopback) behave the same."""

import time

import pytest

from smcspo.common.errors import TransportError
from smcspo.orchestrator.runtime.transport import Delivery, InProcessBus, Presence, key_matches


@pytest.mark.parametrize("expr, key, ok", [
    ("a/b/c", "a/b/c", True), ("a/*/c", "a/b/c", True), ("a/*", "a/b/c", False),
    ("a/**", "a/b/c", True), ("a/**/c", "a/c", True), ("a/b", "a/b/c", False), ("a/x/c", "a/b/c", False),
])
def test_key_matching(expr, key, ok):
    assert key_matches(expr, key) is ok


def _next(tr, kind, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ev = tr.recv(0.1)
        if isinstance(ev, kind):
            return ev
    raise AssertionError(f"no {kind.__name__} within {timeout} s")


def _exercise(a, b):
    """Pub/sub in order, presence appear/vanish, recv timeout: the contract both implementations meet."""
    b.subscribe("t/run/*")
    b.watch_presence("t/run/alive/*")
    tok = a.declare_presence("t/run/alive/a")
    ev = _next(b, Presence)
    assert ev == Presence("t/run/alive/a", True)
    time.sleep(0.2)  # let the subscription reach the publisher (Zenoh)
    put = a.publisher("t/run/x")
    for i in range(50):
        put(i.to_bytes(2, "little"))
    got = [_next(b, Delivery) for _ in range(50)]
    assert [int.from_bytes(d.payload, "little") for d in got] == list(range(50))
    assert {d.key for d in got} == {"t/run/x"}
    a.publish("t/other/x", b"not for b")
    assert b.recv(0.2) is None
    tok.undeclare()
    assert _next(b, Presence) == Presence("t/run/alive/a", False)


def test_in_process_transport_contract():
    bus = InProcessBus()
    a, b = bus.endpoint(), bus.endpoint()
    try:
        _exercise(a, b)
        b.close()
        with pytest.raises(TransportError):
            b.subscribe("x")
    finally:
        a.close()
        b.close()


def test_in_process_close_withdraws_tokens():
    bus = InProcessBus()
    a, b = bus.endpoint(), bus.endpoint()
    a.declare_presence("r/alive/a")
    b.watch_presence("r/alive/*")
    assert _next(b, Presence).alive
    a.close()
    assert _next(b, Presence) == Presence("r/alive/a", False)
    b.close()


def test_zenoh_transport_contract_on_loopback():
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohSettings, ZenohTransport, free_tcp_port

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    a = ZenohTransport(ZenohSettings(listen=(ep,)))
    b = ZenohTransport(ZenohSettings(connect=(ep,)))
    try:
        _exercise(a, b)
    finally:
        b.close()
        a.close()


def test_zenoh_direct_handler_and_bad_endpoint():
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohSettings, ZenohTransport, free_tcp_port

    with pytest.raises(TransportError, match="proto/address"):
        ZenohTransport(ZenohSettings(connect=("127.0.0.1:7447",)))
    with pytest.raises(TransportError, match="does not exist"):
        ZenohTransport(ZenohSettings(config_file="/nonexistent/zenoh.json5"))
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    a = ZenohTransport(ZenohSettings(listen=(ep,)))
    b = ZenohTransport(ZenohSettings(connect=(ep,)))
    got = []
    try:
        b.subscribe("h/k", lambda key, payload: (got.append((key, payload)), b.wake()))
        b.watch_presence("h/alive")
        a.declare_presence("h/alive")
        _next(b, Presence)
        time.sleep(0.2)
        a.publish("h/k", b"direct")
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            b.recv(0.1)
        assert got == [("h/k", b"direct")]
    finally:
        b.close()
        a.close()


def test_zenoh_config_file_is_the_base_and_flags_apply_on_top(tmp_path):
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohSettings, ZenohTransport, free_tcp_port

    port = free_tcp_port()
    conf = tmp_path / "peer.json5"
    # (the queue size the defaults give: a burst of 50 meets no full queue on a loaded machine)
    conf.write_text('{ mode: "peer", scouting: { multicast: { enabled: false } },\n'
                    '  transport: { link: { tx: { queue: { size: { data: 16 } } } } },\n'
                    f'  listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }} }}\n')
    a = ZenohTransport(ZenohSettings(config_file=str(conf)))
    b = ZenohTransport(ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",)))
    try:
        _exercise(a, b)
    finally:
        b.close()
        a.close()


@pytest.mark.parametrize("transport", ["queued", "lowlatency"])
def test_zenoh_transports_and_the_largest_message_arrives_first_time(transport):
    """The default transport is Zenoh's queued one, ``runtime.transport = "lowlatency"`` the low-latency
    one. That lost the first message above ~45 KB a session sent (measured with zenoh 1.10): every
    message of the project stays within MAX_MESSAGE_BYTES, and one of exactly that size, sent first,
    must arrive on both (this catches a Zenoh upgrade that lowers the limit)."""
    from smcspo.orchestrator.runtime.protocol import MAX_MESSAGE_BYTES
    from smcspo.orchestrator.runtime.zenoh_transport import (DEFAULT_TRANSPORT, ZenohSettings, ZenohTransport,
                                                             free_tcp_port, zenoh_config)

    assert DEFAULT_TRANSPORT == ZenohSettings().transport == "queued"
    conf = zenoh_config(ZenohSettings(transport=transport))
    low = transport == "lowlatency"
    assert conf.get_json("transport/unicast/lowlatency") == ("true" if low else "false")
    assert conf.get_json("transport/unicast/qos/enabled") == ("false" if low else "true")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    a = ZenohTransport(ZenohSettings(listen=(ep,), transport=transport))
    b = ZenohTransport(ZenohSettings(connect=(ep,), transport=transport))
    try:
        b.subscribe("big/k")
        b.watch_presence("big/alive")
        token = a.declare_presence("big/alive")
        assert _next(b, Presence).alive
        time.sleep(0.2)
        put = a.publisher("big/k")
        big = bytes(range(256)) * (MAX_MESSAGE_BYTES // 256)
        assert len(big) == MAX_MESSAGE_BYTES
        put(big)
        put(b"small")
        got = [_next(b, Delivery, 5.0).payload for _ in range(2)]
        assert got == [big, b"small"]
        token.undeclare()
    finally:
        b.close()
        a.close()


_GOSSIP_PEER = """
import sys, time
from smcspo.orchestrator.runtime.transport import Presence
from smcspo.orchestrator.runtime.zenoh_transport import ZenohSettings, ZenohTransport
me, other, ep = sys.argv[1:4]
tr = ZenohTransport(ZenohSettings(connect=(ep,)))
token = tr.declare_presence(me)
tr.watch_presence(other)
deadline, seen = time.monotonic() + 5.0, False
while not seen and time.monotonic() < deadline:
    ev = tr.recv(0.1)
    seen = isinstance(ev, Presence) and ev.alive
print("seen" if seen else "not seen", flush=True)
time.sleep(0.5)  # stay until the other side saw us too
token.undeclare()
tr.close()
"""


def test_zenoh_gossip_peers_find_each_other_every_time():
    """Two processes that connect to a third must link directly (the plant and the controller via
    the orchestrator). Without the greater-zid autoconnect strategy both opened the link at once
    and the low-latency transport closed both in 3 of 8 trials (this test, 4 trials, failed 1 run in 3);
    here 8 trials must all link."""
    import subprocess
    import sys

    from smcspo.orchestrator.runtime.zenoh_transport import ZenohSettings, ZenohTransport, free_tcp_port

    for trial in range(8):
        ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        hub = ZenohTransport(ZenohSettings(listen=(ep,)))
        try:
            b, c = f"g{trial}/alive/b", f"g{trial}/alive/c"
            procs = [subprocess.Popen([sys.executable, "-c", _GOSSIP_PEER, me, other, ep], stdout=subprocess.PIPE,
                                      text=True) for me, other in ((b, c), (c, b))]
            outs = [p.communicate(timeout=30)[0].strip() for p in procs]
            assert outs == ["seen", "seen"], f"trial {trial}: {outs}"
        finally:
            hub.close()
