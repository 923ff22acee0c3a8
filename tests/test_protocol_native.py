"""The C wire codec (orchestrator/runtime/protocol_native.c) against the Python one, its reference.

The per-step paths (SAMPLE and COMMAND: encode, fast decode, the reused COMMAND frame) must accept
exactly the messages the Python paths accept, return the same step, time and values, and write
the same bytes. Checked on every rule of docs/protocol.md (header fields, lengths, NaN/inf,
``saturated``) and on thousands of random mutations of good messages.
"""

import os
import struct
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from smcspo.common.buildcache import compiler
from smcspo.common.errors import ProtocolError
from smcspo.orchestrator.runtime import protocol_native
from smcspo.orchestrator.runtime.protocol import COMMAND_FIELDS, HEADER_SIZE, Codec, MessageKind, Role

N = 7
RUN = "run-native"


def _pair(role=Role.PLANT, n=N):
    nat, py = Codec(RUN, n, role), Codec(RUN, n, role, native=False)
    if not nat.native:
        pytest.skip(f"the C codec does not serve here: {protocol_native.status()}")
    assert not py.native
    return nat, py


def test_the_c_codec_builds_where_there_is_a_compiler():
    if compiler() is None:
        pytest.skip("no C compiler")
    assert protocol_native.status() == "native", protocol_native.status()
    assert Codec(RUN, N).native


def _decode(codec, kind, buf, step):
    """(step, t, values) or the ProtocolError's text."""
    fn = codec.decode_sample if kind is MessageKind.SAMPLE else codec.decode_command
    try:
        s, t, v = fn(buf, step)
    except ProtocolError as exc:
        return str(exc)
    return s, t, np.array(v)


def _same(a, b, what):
    if isinstance(a, str) or isinstance(b, str):
        assert a == b, what
        return
    assert a[:2] == b[:2], what
    assert_array_equal(a[2], b[2], err_msg=what)


def _mutations(good: bytes, rng, count: int):
    """Messages near ``good``: one to three bytes changed, cut or grown, one value NaN/inf/huge."""
    yield good
    for _ in range(count):
        b = bytearray(good)
        r = rng.random()
        if r < 0.5:
            for _ in range(rng.integers(1, 4)):
                b[rng.integers(0, len(b))] = rng.integers(0, 256)
        elif r < 0.65:
            b = b[:rng.integers(0, len(b))]
        elif r < 0.75:
            b += bytes(rng.integers(0, 256, rng.integers(1, 16)).tolist())
        else:
            i = rng.integers(0, (len(b) - HEADER_SIZE) // 8)
            value = rng.choice([np.nan, np.inf, -np.inf, 1e308, -0.0, 5e-324, 0.5, 1.0])
            struct.pack_into("<d", b, HEADER_SIZE + 8 * i, value)
        yield bytes(b)


@pytest.mark.filterwarnings("ignore:invalid value encountered in dot", "ignore:overflow encountered in multiply")
@pytest.mark.parametrize("kind", [MessageKind.SAMPLE, MessageKind.COMMAND], ids=lambda k: k.name)
def test_fast_decoders_accept_and_reject_alike(kind):
    nat, py = _pair(Role.CONTROLLER if kind is MessageKind.SAMPLE else Role.PLANT)
    rng = np.random.default_rng(7)
    sender = Codec(RUN, N, Role.PLANT if kind is MessageKind.SAMPLE else Role.CONTROLLER)
    accepted = rejected = 0
    for step in (0, 5, 2**40):
        if kind is MessageKind.SAMPLE:
            good = sender.sample(step, step * 0.002, *rng.normal(size=(3, N)))
        else:
            arrays = list(rng.normal(size=(len(COMMAND_FIELDS), N)))
            arrays[2] = (rng.random(N) > 0.5).astype(float)
            good = sender.command(step, step * 0.002, arrays)
        for buf in _mutations(good, rng, 1500):
            for expect in (step, step + 1):
                a, b = _decode(nat, kind, buf, expect), _decode(py, kind, buf, expect)
                _same(a, b, f"{kind.name} {buf.hex()} expecting step {expect}")
                if isinstance(a, str):
                    rejected += 1
                else:
                    accepted += 1
    assert accepted > 500 and rejected > 3000  # both outcomes well exercised


def test_decoded_values_are_a_read_only_view_valid_until_the_next_decode():
    nat, _ = _pair(Role.CONTROLLER)
    sender = Codec(RUN, N, Role.PLANT)
    q = np.arange(N, dtype=float)
    _, _, v1 = nat.decode_sample(sender.sample(0, 0.0, q, q, q), 0)
    assert not v1.flags.writeable
    first = v1.copy()
    _, _, v2 = nat.decode_sample(sender.sample(1, 0.002, q + 1, q, q), 1)
    assert_array_equal(v2[:N], q + 1)
    assert not np.array_equal(v1, first)  # the same buffer: copy what must outlive the next decode


def _encode(codec, kind, step, t, arrays):
    try:
        if kind is MessageKind.SAMPLE:
            return codec.sample(step, t, *arrays)
        return codec.command(step, t, arrays)
    except Exception as exc:  # noqa: BLE001 - the two must fail alike
        return type(exc).__name__


def _arrays_like(rng, count, n=N):
    """Float64 arrays, and the other things callers pass: float32, ints, bools, lists, strided
    and 2-D arrays, wrong lengths, None."""
    base = [rng.normal(size=n) for _ in range(count)]
    yield base
    yield [a.astype(np.float32) for a in base]
    yield [a.tolist() for a in base]
    yield [np.ascontiguousarray(np.repeat(a, 2)[::2]) for a in base]
    yield [np.repeat(a, 2)[::2] for a in base]  # strided views
    yield [a.reshape(1, n) for a in base]
    yield [a.astype(">f8") for a in base]
    yield base[:-1] + [np.zeros(n, dtype=bool)]
    yield base[:-1] + [np.zeros(n, dtype=np.int64)]
    yield base[:-1] + [np.zeros(n + 1)]
    yield base[:-1] + [None]
    yield base[:-1]


@pytest.mark.parametrize("kind", [MessageKind.SAMPLE, MessageKind.COMMAND], ids=lambda k: k.name)
def test_encoders_write_the_same_bytes(kind):
    nat, py = _pair()
    rng = np.random.default_rng(3)
    count = 3 if kind is MessageKind.SAMPLE else len(COMMAND_FIELDS)
    for arrays in _arrays_like(rng, count):
        for step, t in ((0, 0.0), (7, 0.014), (np.int64(9), np.float64(0.018)), (3.0, 1), (-1, float("nan"))):
            a, b = _encode(nat, kind, step, t, arrays), _encode(py, kind, step, t, arrays)
            assert a == b, (kind.name, step, t, [getattr(x, "dtype", type(x)) for x in arrays])
    if kind is MessageKind.COMMAND:
        a = list(_arrays_like(rng, count))[0]
        assert nat.command(1, 0.002, tuple(a)) == py.command(1, 0.002, a)


def test_command_frame_finish_writes_the_same_bytes():
    nat, py = _pair(Role.CONTROLLER)
    fn, fp = nat.command_frame(), py.command_frame()
    rows = np.random.default_rng(5).normal(size=(len(COMMAND_FIELDS), N))
    fn.fields[...] = rows
    fp.fields[...] = rows
    for step, t in ((0, 0.0), (12, 0.024), (np.int64(3), np.float64(0.006))):
        assert fn.finish(step, t) == fp.finish(step, t)


def test_without_the_c_codec_the_python_codec_serves():
    code = ("from smcspo.orchestrator.runtime import protocol_native as p; "
            "from smcspo.orchestrator.runtime.protocol import Codec; "
            "print(p.status(), Codec('r', 3).native)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, protocol_native.ENV: "python"}).stdout
    assert out.split() == [f"{protocol_native.ENV}=python", "False"]
