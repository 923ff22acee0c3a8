"""Wire protocol: round trips, every rejection, and the documented hex dumps."""

import hashlib
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from smcspo.common.errors import ProtocolError
from smcspo.orchestrator.runtime.protocol import (
    COMMAND_FIELDS, HEADER_SIZE, HEADER_STRUCT, PROTOCOL_VERSION, Codec, EndCode, Keys, MessageKind, Role,
    examples_markdown, parse_hexdump, payload_size, run_tag, worked_examples,
)

ROOT = Path(__file__).resolve().parents[1]
N = 7
RNG = np.random.default_rng(20261213)


@pytest.fixture
def codec():
    return Codec("run-a", N, Role.PLANT)


def _cmd_arrays():
    arrays = [RNG.normal(size=N) for _ in COMMAND_FIELDS]
    arrays[2] = (RNG.random(N) > 0.5).astype(float)
    return arrays


def test_sample_round_trip_is_bit_exact(codec):
    q, qd, tau = RNG.normal(size=(3, N))
    buf = codec.sample(12, 0.024, q, qd, tau)
    assert len(buf) == HEADER_SIZE + payload_size(MessageKind.SAMPLE, N) == 48 + 24 * N
    m = codec.decode(buf, MessageKind.SAMPLE, 12)
    assert (m.step, m.t) == (12, 0.024)
    # raw float64 on the wire: equality, not closeness
    assert_array_equal(m.q, q)
    assert_array_equal(m.qd, qd)
    assert_array_equal(m.tau_applied, tau)


def test_command_round_trip_keeps_every_field(codec):
    arrays = _cmd_arrays()
    buf = codec.command(3, 0.006, arrays)
    m = codec.decode(buf, MessageKind.COMMAND, 3)
    for i, name in enumerate(COMMAND_FIELDS):
        assert_array_equal(m.field(name), arrays[i], err_msg=name)
    assert_array_equal(m.tau, arrays[0])


def test_hello_grant_end_round_trip(codec):
    sha = hashlib.sha256(b"s").digest()
    names = tuple(f"j{i}" for i in range(N))
    h = codec.decode(codec.hello(123, sha, "plant", names), MessageKind.HELLO)
    assert (h.role, h.pid, h.scenario_sha256, h.name, h.joint_names) == (Role.PLANT, 123, sha, "plant", names)
    g = codec.decode(codec.grant(5, 0.01), MessageKind.GRANT, 5)
    assert (g.step, g.t) == (5, 0.01)
    e = codec.decode(codec.end(9, 0.018, EndCode.OK))
    assert (e.kind, e.step, e.code) == (MessageKind.END, 9, EndCode.OK)
    a = codec.decode(codec.end(4, 0.008, EndCode.DEADLINE, Role.CONTROLLER, "late at step 4"))
    assert (a.kind, a.code, a.role, a.reason) == (MessageKind.ABORT, EndCode.DEADLINE, Role.CONTROLLER,
                                                  "late at step 4")


def _patch(buf: bytes, **fields) -> bytes:
    names = ("magic", "version", "kind", "tag", "step", "t", "n", "role", "plen")
    vals = dict(zip(names, HEADER_STRUCT.unpack_from(buf)))
    vals.update(fields)
    return HEADER_STRUCT.pack(*(vals[k] for k in names)) + buf[HEADER_SIZE:]


@pytest.mark.parametrize("case, expect", [
    ("version", "protocol version"),
    ("magic", "bad magic"),
    ("kind", "unknown message kind"),
    ("short", "shorter than"),
    ("truncated", "payload is"),
    ("declared", "payload is"),
    ("joints", "joints, expected"),
    ("run", "another run"),
    ("step", "unexpected SAMPLE for step"),
    ("nan", "NaN or inf"),
    ("inf", "NaN or inf"),
    ("time", "time is not finite"),
    ("wrong_kind", "unexpected GRANT"),
    ("role", "unknown sender role"),
])
@pytest.mark.filterwarnings("ignore:invalid value encountered in dot")  # inf * 0 in the finiteness check
def test_every_rejection_raises_protocol_error(codec, case, expect):
    good = codec.sample(1, 0.002, np.zeros(N), np.zeros(N), np.zeros(N))
    bad = {
        "version": lambda: _patch(good, version=PROTOCOL_VERSION + 1),
        "magic": lambda: _patch(good, magic=b"XXXX"),
        "kind": lambda: _patch(good, kind=99),
        "short": lambda: good[:20],
        "truncated": lambda: good[:-8],
        "declared": lambda: _patch(good, plen=8),
        "joints": lambda: Codec("run-a", N - 1).sample(1, 0.002, *np.zeros((3, N - 1))),
        "run": lambda: Codec("run-b", N).sample(1, 0.002, *np.zeros((3, N))),
        "step": lambda: codec.sample(2, 0.004, *np.zeros((3, N))),
        "nan": lambda: codec.sample(1, 0.002, np.full(N, np.nan), np.zeros(N), np.zeros(N)),
        "inf": lambda: codec.sample(1, 0.002, np.zeros(N), np.zeros(N), np.full(N, np.inf)),
        "time": lambda: codec.sample(1, float("nan"), *np.zeros((3, N))),
        "wrong_kind": lambda: codec.grant(1, 0.002),
        "role": lambda: _patch(good, role=7),
    }[case]()
    with pytest.raises(ProtocolError, match=expect):
        codec.decode(bad, MessageKind.SAMPLE, 1)
    with pytest.raises(ProtocolError, match=expect):  # the participants' fast path: the same reason
        codec.decode_sample(bad, 1)


@pytest.mark.parametrize("case, expect", [
    ("saturated", "'saturated' must be 0 or 1"),
    ("denormal", "'saturated' must be 0 or 1"),
    ("nan", "NaN or inf"),
    ("step", "unexpected COMMAND for step"),
    ("truncated", "payload is"),
    ("run", "another run"),
    ("role", "unknown sender role"),
    ("wrong_kind", "unexpected SAMPLE"),
])
@pytest.mark.filterwarnings("ignore:invalid value encountered in dot")
def test_command_fast_decoder_rejects_what_decode_rejects(codec, case, expect):
    arrays = _cmd_arrays()
    good = codec.command(3, 0.006, arrays)

    def with_field(i, value):
        a = list(arrays)
        a[i] = np.full(N, value)
        return codec.command(3, 0.006, a)

    bad = {
        "saturated": lambda: with_field(2, 0.5),
        "denormal": lambda: with_field(2, 5e-324),  # x * x == 0 underflows: still not 0 or 1
        "nan": lambda: with_field(7, np.nan),
        "step": lambda: codec.command(4, 0.008, arrays),
        "truncated": lambda: good[:-8],
        "run": lambda: Codec("run-b", N).command(3, 0.006, arrays),
        "role": lambda: _patch(good, role=7),
        "wrong_kind": lambda: codec.sample(3, 0.006, *np.zeros((3, N))),
    }[case]()
    with pytest.raises(ProtocolError, match=expect):
        codec.decode(bad, MessageKind.COMMAND, 3)
    with pytest.raises(ProtocolError, match=expect):
        codec.decode_command(bad, 3)


def test_fast_decoders_return_the_decoded_values(codec):
    arrays = _cmd_arrays()
    arrays[2] = np.array([0.0, -0.0, 1.0, 0.0, 1.0, 1.0, 0.0])  # -0.0 * -0.0 == -0.0: accepted by both
    buf = codec.command(3, 0.006, arrays)
    step, t, values = codec.decode_command(buf, 3)
    assert (step, t) == (3, 0.006)
    assert_array_equal(values.reshape(len(COMMAND_FIELDS), N), codec.decode(buf, MessageKind.COMMAND, 3).values)
    q, qd, tau = RNG.normal(size=(3, N))
    step, t, values = codec.decode_sample(codec.sample(8, 0.016, q, qd, tau), 8)
    assert (step, t) == (8, 0.016)
    assert_array_equal(values, np.concatenate((q, qd, tau)))
    assert codec.decode_grant(Codec("run-a", N, Role.ORCHESTRATOR).grant(5, 0.01)) == 5
    for bad, expect in ((codec.grant(5, float("inf")), "time is not finite"),
                        (codec.sample(5, 0.01, *np.zeros((3, N))), "unexpected SAMPLE"),
                        (Codec("run-b", N).grant(5, 0.01), "another run")):
        with pytest.raises(ProtocolError, match=expect):
            codec.decode_grant(bad)


def test_encoder_fast_path_writes_the_general_path_bytes(codec):
    """float64 arrays are written as their bytes; anything else goes through np.concatenate: same bytes."""
    arrays = _cmd_arrays()
    fast = codec.command(3, 0.006, arrays)
    as_lists = codec.command(3, 0.006, [a.tolist() for a in arrays])  # no dtype: the general path
    as_float32 = codec.command(3, 0.006, [a.astype(np.float32) for a in arrays])
    assert fast == as_lists
    assert as_float32 == codec.command(3, 0.006, [a.astype(np.float32).astype(float) for a in arrays])
    assert fast[HEADER_SIZE:] == np.concatenate(arrays).astype("<f8").tobytes()
    q, qd, tau = RNG.normal(size=(3, N))
    assert codec.sample(2, 0.004, q, qd, tau) == codec.sample(2, 0.004, q.tolist(), qd.tolist(), tau.tolist())
    assert codec.sample(2, 0.004, q, qd, tau)[HEADER_SIZE:] == np.concatenate((q, qd, tau)).tobytes()


def test_saturated_must_be_boolean(codec):
    arrays = _cmd_arrays()
    arrays[2] = np.full(N, 0.5)
    with pytest.raises(ProtocolError, match="saturated"):
        codec.decode(codec.command(0, 0.0, arrays))


def test_encoders_check_shapes(codec):
    with pytest.raises(ProtocolError):
        codec.sample(0, 0.0, np.zeros(N - 1), np.zeros(N), np.zeros(N))
    with pytest.raises(ProtocolError):
        codec.command(0, 0.0, _cmd_arrays()[:-1])
    with pytest.raises(ProtocolError):  # 15 arrays, one too short
        codec.command(0, 0.0, _cmd_arrays()[:-1] + [np.zeros(N - 1)])
    with pytest.raises(ProtocolError, match="run id"):
        Codec("bad/run", N)


def test_keys_are_namespaced_by_run_id():
    a, b = Keys("run-a"), Keys("run-b")
    assert a.sample == "smcspo/run-a/sample" and b.sample == "smcspo/run-b/sample"
    assert a.alive(Role.PLANT) == "smcspo/run-a/alive/plant"
    assert run_tag("run-a") != run_tag("run-b") and len(run_tag("run-a")) == 16


def test_hello_abort_and_scenario_are_on_keys_of_the_senders_role():
    k = Keys("run-a")
    assert (k.hello(Role.PLANT), k.abort(Role.CONTROLLER), k.scenario(Role.PLANT)) == (
        "smcspo/run-a/hello/plant", "smcspo/run-a/abort/controller", "smcspo/run-a/scenario/plant")
    assert k.role_of(k.hello(Role.CONTROLLER)) is Role.CONTROLLER and k.role_of(k.grant) is None
    with pytest.raises(ProtocolError, match="per-role keys"):
        k.hello(Role.ORCHESTRATOR)


def test_start_names_the_admitted_sessions_and_only_the_orchestrator_sends_it():
    orch, plant = Codec("run-a", N, Role.ORCHESTRATOR), Codec("run-a", N, Role.PLANT)
    m = plant.decode(orch.start("a" * 32, "b1"), MessageKind.START)
    assert ((m.plant, m.controller, m.session(Role.PLANT), m.session(Role.CONTROLLER))
            == ("a" * 32, "b1", "a" * 32, "b1"))
    with pytest.raises(ProtocolError, match="START from role PLANT"):
        orch.decode(plant.start("a", "b"))
    with pytest.raises(ProtocolError, match="longer than 32"):
        orch.start("a" * 33, "b")
    with pytest.raises(ProtocolError, match="unexpected START"):
        plant.decode(orch.start("a", "b"), MessageKind.GRANT)


def test_header_layout_matches_the_doc():
    assert HEADER_SIZE == 48 == struct.calcsize("<4sHH16sqdHHI")


def _doc_examples() -> dict[str, bytes]:
    text = (ROOT / "docs" / "protocol.md").read_text()
    return {name: parse_hexdump(body) for name, body in re.findall(r"```hex (\w+)\n(.*?)```", text, flags=re.S)}


def test_doc_examples_decode_and_are_current():
    doc = _doc_examples()
    code = worked_examples()
    assert set(doc) == set(code) == {k.name for k in MessageKind}
    codec = Codec("example", 2)
    for name, buf in doc.items():
        assert buf == code[name], (f"docs/protocol.md example {name} is stale: "
                                   "regenerate with python -m smcspo.orchestrator.runtime.protocol")
        assert codec.decode(buf).__class__.__name__ in ("Hello", "Grant", "Sample", "Command", "End",
                                                        "Observation", "Start")
    assert examples_markdown().strip() in (ROOT / "docs" / "protocol.md").read_text()


def _records(count, k0=4, dt=0.002):
    from smcspo.orchestrator.runtime.protocol import observation_record_size
    rec = RNG.normal(size=(count, observation_record_size(N)))
    rec[:, 0] = np.arange(k0, k0 + count) * dt
    sat = 2 + (3 + 2) * N  # column of 'saturated'
    rec[:, sat:sat + N] = RNG.random((count, N)) > 0.5
    return rec


def test_observation_round_trip_keeps_every_step_and_field(codec):
    from smcspo.orchestrator.runtime.protocol import OBSERVATION_COLUMNS, SAMPLE_FIELDS, observation_payload_size
    rec = _records(5)
    buf = codec.observation(4, 0.008, 9, rec)
    assert len(buf) == HEADER_SIZE + observation_payload_size(N, 5) == 48 + 16 + 5 * 8 * (2 + 18 * N)
    m = codec.decode(buf, MessageKind.OBSERVATION, 4)
    assert (m.step, m.t, m.count, m.produced) == (4, 0.008, 5, 9)
    assert_array_equal(m.records, rec)  # raw float64: equality
    for i, name in enumerate(SAMPLE_FIELDS + COMMAND_FIELDS):
        assert_array_equal(m.column(name, N), rec[:, 2 + i * N: 2 + (i + 1) * N], err_msg=name)
    assert len(OBSERVATION_COLUMNS) == 2 + 18
    empty = codec.decode(codec.observation(9, 0.018, 9, rec[:0]), MessageKind.OBSERVATION, 9)
    assert (empty.count, empty.produced, empty.records.shape) == (0, 9, (0, 2 + 18 * N))


@pytest.mark.parametrize("case, expect", [
    ("nan", "NaN or inf"),
    ("saturated", "saturated"),
    ("produced", "before its last step"),
    ("count", "payload is"),
    ("truncated", "payload is"),
    ("prefix", "shorter than"),
    ("reserved", "reserved"),
    ("step", "unexpected OBSERVATION for step"),
    ("run", "another run"),
])
def test_observation_rejections(codec, case, expect):
    rec = _records(3)
    good = codec.observation(4, 0.008, 6, rec)
    if case == "nan":
        rec[1, 5] = np.nan
        bad = codec.observation(4, 0.008, 6, rec)
    elif case == "saturated":
        rec[2, 2 + 5 * N] = 0.5
        bad = codec.observation(4, 0.008, 6, rec)
    elif case == "produced":
        bad = codec.observation(4, 0.008, 5, rec)  # the batch holds step 6, the plant says it produced 5
    elif case == "count":  # claims 4 steps, carries 3
        bad = good[:HEADER_SIZE] + struct.pack("<IIq", 4, 0, 6) + good[HEADER_SIZE + 16:]
    elif case == "truncated":
        bad = good[:-8]
    elif case == "prefix":
        bad = _patch(good[:HEADER_SIZE + 8], plen=8)
    elif case == "reserved":
        bad = good[:HEADER_SIZE] + struct.pack("<IIq", 3, 1, 6) + good[HEADER_SIZE + 16:]
    elif case == "step":
        bad = codec.observation(3, 0.006, 6, rec)
    else:
        bad = Codec("run-b", N).observation(4, 0.008, 6, rec)
    assert codec.decode(good, MessageKind.OBSERVATION, 4).count == 3
    with pytest.raises(ProtocolError, match=expect):
        codec.decode(bad, MessageKind.OBSERVATION, 4)


def test_command_frame_gives_the_bytes_of_codec_command():
    """The controller participant fills a reusable CommandFrame: byte for byte Codec.command."""
    from smcspo.orchestrator.runtime.protocol import COMMAND_FIELDS, Codec, MessageKind, Role

    rng = np.random.default_rng(7)
    codec = Codec("frame-run", 7, Role.CONTROLLER)
    frame = codec.command_frame()
    assert frame.fields.shape == (len(COMMAND_FIELDS), 7)
    for step in (0, 1, 12345):
        arrays = [rng.standard_normal(7) for _ in COMMAND_FIELDS]
        arrays[2] = (rng.random(7) > 0.5).astype(float)  # saturated
        frame.fields[...] = arrays
        t = step * 0.002
        msg = frame.finish(step, t)
        assert msg == codec.command(step, t, arrays)
        m = Codec("frame-run", 7, Role.PLANT).decode(msg, MessageKind.COMMAND, step)
        assert m.step == step and m.t == t
