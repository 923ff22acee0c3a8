"""The wire format's encoder and its validating decoder (:class:`Codec`, :class:`CommandFrame`).

Every validation rule of ``docs/protocol.md`` is here: :meth:`Codec.decode` checks a message
of any kind and raises :class:`~common.errors.ProtocolError` naming the first rule it breaks;
the per-step fast paths (:meth:`Codec.decode_sample`, :meth:`Codec.decode_command`,
:meth:`Codec.decode_grant`) accept exactly the same messages without building a message object
and hand a failing one to :meth:`Codec.decode` for its reason. The encoders write the layout of
:mod:`.protocol_layout`; SAMPLE and COMMAND payloads are their float64 arrays' own bytes.

Where the C codec builds (:mod:`.protocol_native`), each per-step path (SAMPLE and COMMAND,
encode and fast decode, :meth:`CommandFrame.finish`) is one call into it, with the same rules and
bytes; the Python fast paths below are the reference and serve where it does not build
(:attr:`Codec.native` says which serves).
"""

from __future__ import annotations

import math
import struct
import warnings

import numpy as np

from smcspo.common.errors import ProtocolError
from smcspo.orchestrator.runtime import protocol_native
from smcspo.orchestrator.runtime.protocol_layout import (
    COMMAND_FIELDS, END_STRUCT, HEADER_SIZE, HEADER_STRUCT, HELLO_STRUCT, MAGIC, MAX_BATCH, MAX_JOINTS, NAME_SIZE,
    OBS_STRUCT, PROTOCOL_VERSION, SAMPLE_FIELDS, SESSION_ID_SIZE, START_STRUCT, Command, End, EndCode, Grant, Hello,
    Message, MessageKind, Observation, Role, Sample, Start, _fixed_str, _unfixed_str, observation_record_size,
    payload_size, run_tag, validate_run_id,
)


class Codec:
    """Encoder and validating decoder for one run and one joint count.

    Parameters
    ----------
    run_id : str
        The run this codec speaks for; messages of another run are rejected.
    n_joints : int
        Joint count ``n`` of every array.
    role : Role
        The sender role written into the headers this codec encodes.
    native : bool, optional
        ``False``: the Python per-step paths even where the C codec builds (the reference, for
        tests and benchmarks); default: the C codec where it builds (:mod:`.protocol_native`).
    """

    def __init__(self, run_id: str, n_joints: int, role: Role = Role.NONE, native: bool = True):
        if not 1 <= int(n_joints) <= MAX_JOINTS:
            raise ProtocolError(f"n_joints = {n_joints} is out of range 1..{MAX_JOINTS}")
        self.run_id = validate_run_id(run_id)
        self.tag = run_tag(run_id)
        self.n = int(n_joints)
        self.role = Role(role)
        self._sizes = {k: payload_size(k, self.n) for k in MessageKind}
        self._rec = observation_record_size(self.n)
        self._zeros = {MessageKind.SAMPLE: np.zeros(len(SAMPLE_FIELDS) * self.n),
                       MessageKind.COMMAND: np.zeros(len(COMMAND_FIELDS) * self.n)}
        # fast paths (the per-step messages): the constant header bytes of each kind as this codec
        # encodes them (magic, version, kind, run tag | n_joints, role, payload_len) and as it
        # accepts them (the first 24 bytes; the rest is unpacked and compared)
        self._head_pre = {k: _HEAD_PRE.pack(MAGIC, PROTOCOL_VERSION, int(k), self.tag) for k in MessageKind}
        self._head_post = {k: _HEAD_POST.pack(self.n, int(self.role), self._sizes[k]) for k in MessageKind}
        self._sat = slice(HEADER_SIZE + 16 * self.n, HEADER_SIZE + 24 * self.n)
        self._sat_struct = struct.Struct(f"<{self.n}d")
        self._init_native(native)

    def _init_native(self, native: bool) -> None:
        """The C codec's calls and the buffers its decoder fills (one per kind; the values a fast
        decoder returns are a read-only view of it, valid until the next decode of that kind)."""
        nat = protocol_native.load() if native else None
        #: True when the C codec serves the per-step paths (:mod:`.protocol_native`)
        self.native = nat is not None
        self._nat_decode = nat.decode_into if nat is not None else None
        self._nat_encode = nat.encode if nat is not None else None
        self._nat_finish = nat.finish if nat is not None else None
        self._out, self._out_view = {}, {}
        for k in (MessageKind.SAMPLE, MessageKind.COMMAND):
            self._out[k] = np.zeros(self._sizes[k] // 8)
            view = self._out[k].view()
            view.flags.writeable = False
            self._out_view[k] = view

    # ------------------------------------------------------------------ encode
    def _header(self, kind: MessageKind, step: int, t: float) -> bytes:
        return HEADER_STRUCT.pack(MAGIC, PROTOCOL_VERSION, int(kind), self.tag, int(step),
                                  float(t), self.n, int(self.role), self._sizes[kind])

    def hello(self, pid: int, scenario_sha256: bytes, name: str,
              joint_names: tuple[str, ...] | list[str]) -> bytes:
        if len(joint_names) != self.n:
            raise ProtocolError(f"hello carries {len(joint_names)} joint names, expected {self.n}")
        if len(scenario_sha256) != 32:
            raise ProtocolError("scenario_sha256 must be 32 bytes")
        body = HELLO_STRUCT.pack(int(pid) & 0xFFFFFFFF, bytes(scenario_sha256), _fixed_str(name, 32))
        names = b"".join(_fixed_str(j, NAME_SIZE) for j in joint_names)
        return self._header(MessageKind.HELLO, 0, 0.0) + body + names

    def grant(self, step: int, t: float) -> bytes:
        return self._header(MessageKind.GRANT, step, t)

    def start(self, plant: str, controller: str) -> bytes:
        """START naming the admitted plant's and controller's transport ids."""
        ids = []
        for who, sid in (("plant", plant), ("controller", controller)):
            raw = str(sid).encode("ascii", errors="replace")
            if not raw or len(raw) > SESSION_ID_SIZE:
                raise ProtocolError(f"START: the {who}'s session id {sid!r} is empty or longer than "
                                    f"{SESSION_ID_SIZE} characters")
            ids.append(raw + b"\0" * (SESSION_ID_SIZE - len(raw)))
        return self._header(MessageKind.START, 0, 0.0) + START_STRUCT.pack(*ids)

    def sample(self, step: int, t: float, q, qd, tau_applied) -> bytes:
        if self._nat_encode is not None:
            k = MessageKind.SAMPLE
            msg = self._nat_encode(self._head_pre[k], step, t, self._head_post[k], self._sizes[k],
                                   (q, qd, tau_applied))
            if msg is not None:
                return msg
        try:  # fast path: float64 arrays are their own wire bytes (the same bytes as below)
            if {q.dtype, qd.dtype, tau_applied.dtype} == _F8_ONLY:
                k = MessageKind.SAMPLE
                body = b"".join((q.tobytes(), qd.tobytes(), tau_applied.tobytes()))
                if len(body) == self._sizes[k]:
                    return b"".join((self._head_pre[k], _STEP_T.pack(int(step), float(t)),
                                     self._head_post[k], body))
        except AttributeError:  # not arrays: the general path below
            pass
        arr = np.concatenate((q, qd, tau_applied)).astype("<f8", copy=False)
        if arr.shape != (3 * self.n,):
            raise ProtocolError(f"sample arrays must each have shape ({self.n},)")
        return self._header(MessageKind.SAMPLE, step, t) + arr.tobytes()

    def command(self, step: int, t: float, arrays) -> bytes:
        """Encode COMMAND ``step`` from the 15 arrays of :data:`COMMAND_FIELDS`, in order."""
        if self._nat_encode is not None and len(arrays) == len(COMMAND_FIELDS):
            k = MessageKind.COMMAND
            msg = self._nat_encode(self._head_pre[k], step, t, self._head_post[k], self._sizes[k], arrays)
            if msg is not None:
                return msg
        try:  # fast path: float64 arrays are their own wire bytes (the same bytes as below)
            if len(arrays) == len(COMMAND_FIELDS) and {a.dtype for a in arrays} == _F8_ONLY:
                k = MessageKind.COMMAND
                body = b"".join(map(_TOBYTES, arrays))
                if len(body) == self._sizes[k]:
                    return b"".join((self._head_pre[k], _STEP_T.pack(int(step), float(t)),
                                     self._head_post[k], body))
        except (AttributeError, TypeError):  # not arrays: the general path below
            pass
        arr = np.concatenate(arrays).astype("<f8", copy=False)
        if arr.shape != (len(COMMAND_FIELDS) * self.n,):
            raise ProtocolError(
                f"command needs {len(COMMAND_FIELDS)} arrays of shape ({self.n},), "
                f"got {arr.size} values"
            )
        return self._header(MessageKind.COMMAND, step, t) + arr.tobytes()

    def command_frame(self) -> "CommandFrame":
        """A reusable COMMAND buffer whose :attr:`CommandFrame.fields` the sender fills in place."""
        return CommandFrame(self)

    def observation(self, step: int, t: float, produced: int, records: np.ndarray) -> bytes:
        """Encode OBSERVATION of steps ``step .. step+len(records)-1``.

        ``records``: float64 array ``(count, 2 + 18 n)`` in :data:`OBSERVATION_COLUMNS`
        order (C-contiguous rows; a slice of a preallocated buffer is fine: one copy, into the message).
        """
        count = len(records)
        if records.ndim != 2 or records.shape[1] != self._rec or count > MAX_BATCH:
            raise ProtocolError(f"observation records must have shape (<= {MAX_BATCH}, {self._rec}), "
                                f"got {records.shape}")
        head = HEADER_STRUCT.pack(MAGIC, PROTOCOL_VERSION, int(MessageKind.OBSERVATION), self.tag, int(step),
                                  float(t), self.n, int(self.role),
                                  OBS_STRUCT.size + 8 * count * self._rec)
        return b"".join((head, OBS_STRUCT.pack(count, 0, int(produced)), records.tobytes()))

    def end(self, step: int, t: float, code: EndCode = EndCode.OK, role: Role = Role.NONE,
            reason: str = "", abort: bool | None = None) -> bytes:
        """Encode END (``code == OK``) or ABORT (otherwise, or ``abort=True``)."""
        is_abort = (code != EndCode.OK) if abort is None else abort
        kind = MessageKind.ABORT if is_abort else MessageKind.END
        body = END_STRUCT.pack(int(code), int(role), _fixed_str(reason, 252))
        return self._header(kind, step, t) + body

    # ------------------------------------------------------------------ decode
    def decode_sample(self, buf: bytes, expect_step: int) -> tuple[int, float, np.ndarray]:
        """SAMPLE ``expect_step`` as ``(step, t, values)``, ``values`` the ``3 n`` float64 of the payload.

        ``values[:n]`` is ``q`` (rad), ``values[n:2n]`` ``qd`` (rad/s), ``values[2n:]``
        ``tau_applied`` (N m): a read-only view of ``buf``. The same checks as
        :meth:`decode` (a message that fails one is decoded by :meth:`decode`,
        which raises its :class:`ProtocolError`); no message object is built.
        With the C codec ``values`` is a read-only view of this codec's SAMPLE buffer instead,
        valid until its next ``decode_sample``.
        """
        kind = MessageKind.SAMPLE
        if self._nat_decode is not None:
            t = self._nat_decode(buf, expect_step, self._head_pre[kind], self.n, self._sizes[kind], -1,
                                 self._out[kind])
            if t is not None:
                return expect_step, t, self._out_view[kind]
        elif len(buf) == HEADER_SIZE + self._sizes[kind] and buf[:24] == self._head_pre[kind]:
            step, t, n, role, plen = _HEAD_TAIL.unpack_from(buf, 24)
            if (step == expect_step and n == self.n and plen == self._sizes[kind] and role in _ROLES
                    and _isfinite(t)):
                values = _frombuffer(buf, _F8, plen >> 3, HEADER_SIZE)
                if _isfinite(values.dot(self._zeros[kind])):
                    return step, t, values
        m = self.decode(buf, kind, expect_step)  # raises the reason
        return m.step, m.t, np.concatenate((m.q, m.qd, m.tau_applied))  # pragma: no cover

    def decode_command(self, buf: bytes, expect_step: int) -> tuple[int, float, np.ndarray]:
        """COMMAND ``expect_step`` as ``(step, t, values)``, ``values`` the ``15 n`` float64 of the payload.

        ``values[i n:(i + 1) n]`` is the array :data:`COMMAND_FIELDS` ``[i]`` (``tau``
        first): a read-only view of ``buf``. The same checks as :meth:`decode`
        (a message that fails one is decoded by :meth:`decode`, which raises its
        :class:`ProtocolError`); no message object is built. With the C codec ``values`` is a
        read-only view of this codec's COMMAND buffer instead, valid until its next ``decode_command``.
        """
        kind = MessageKind.COMMAND
        if self._nat_decode is not None:
            t = self._nat_decode(buf, expect_step, self._head_pre[kind], self.n, self._sizes[kind], 2,
                                 self._out[kind])
            if t is not None:
                return expect_step, t, self._out_view[kind]
        elif len(buf) == HEADER_SIZE + self._sizes[kind] and buf[:24] == self._head_pre[kind]:
            step, t, n, role, plen = _HEAD_TAIL.unpack_from(buf, 24)
            if (step == expect_step and n == self.n and plen == self._sizes[kind] and role in _ROLES
                    and _isfinite(t)):
                values = _frombuffer(buf, _F8, plen >> 3, HEADER_SIZE)
                # finite values: x * x == x <=> x in {0, 1} <=> x == 0.0 or x == 1.0 (-0.0 == 0.0)
                if (_isfinite(values.dot(self._zeros[kind]))
                        and _SAT_VALUES.issuperset(self._sat_struct.unpack_from(buf, self._sat.start))):
                    return step, t, values
        m = self.decode(buf, kind, expect_step)  # raises the reason
        return m.step, m.t, m.values.reshape(-1)  # pragma: no cover

    def decode_grant(self, buf: bytes) -> int:
        """The step of a GRANT (the same checks as :meth:`decode`, which raises for a bad one)."""
        kind = MessageKind.GRANT
        if len(buf) == HEADER_SIZE and buf[:24] == self._head_pre[kind]:
            step, t, n, role, plen = _HEAD_TAIL.unpack_from(buf, 24)
            if n == self.n and plen == 0 and role in _ROLES and _isfinite(t):
                return step
        return self.decode(buf, kind).step

    def decode(self, buf: bytes, expect_kind: MessageKind | None = None,
               expect_step: int | None = None) -> Message:
        """Decode and validate one message; raise :class:`ProtocolError` if it is not acceptable.

        Checks, in order: length >= header, magic, version, known kind,
        ``expect_kind``, run tag, n_joints, payload length (declared and
        actual), ``expect_step``, finiteness of ``t`` and of every float64 value.
        """
        if len(buf) < HEADER_SIZE:
            raise ProtocolError(f"message of {len(buf)} bytes is shorter than the {HEADER_SIZE}-byte header")
        magic, version, kind, tag, step, t, n, role, plen = _unpack_header(buf)
        if magic != MAGIC:
            raise ProtocolError(f"bad magic {magic!r}, expected {MAGIC!r}")
        if version != PROTOCOL_VERSION:
            raise ProtocolError(f"protocol version {version}, this side speaks {PROTOCOL_VERSION}")
        kind = _KINDS.get(kind)
        if kind is None:
            raise ProtocolError(f"unknown message kind {_unpack_header(buf)[2]}")
        if expect_kind is not None and kind != expect_kind:
            raise ProtocolError(f"unexpected {kind.name}, expected {MessageKind(expect_kind).name}")
        if tag != self.tag:
            raise ProtocolError(f"{kind.name} of another run (run tag {tag.hex()}, expected {self.tag.hex()})")
        if n != self.n:
            raise ProtocolError(f"{kind.name} for {n} joints, expected {self.n}")
        want = self._sizes[kind]
        count = 0
        if kind is MessageKind.OBSERVATION:
            if len(buf) < HEADER_SIZE + want:
                raise ProtocolError(f"OBSERVATION payload is {len(buf) - HEADER_SIZE} bytes, "
                                    f"shorter than its {want}-byte count/produced prefix")
            count, reserved, produced = OBS_STRUCT.unpack_from(buf, HEADER_SIZE)
            if count > MAX_BATCH or reserved != 0:
                raise ProtocolError(f"OBSERVATION: count {count} (max {MAX_BATCH}) or reserved {reserved} "
                                    "(must be 0) is invalid")
            want += 8 * count * self._rec
        if plen != want or len(buf) != HEADER_SIZE + want:
            raise ProtocolError(
                f"{kind.name} payload is {len(buf) - HEADER_SIZE} bytes (declared {plen}), expected {want}"
            )
        if expect_step is not None and step != expect_step:
            raise ProtocolError(f"unexpected {kind.name} for step {step}, expected step {expect_step}")
        if not _isfinite(t):
            raise ProtocolError(f"{kind.name} step {step}: time is not finite ({t})")
        sender = _ROLES.get(role)
        if sender is None:
            raise ProtocolError(f"{kind.name}: unknown sender role {role}")
        if kind is MessageKind.SAMPLE or kind is MessageKind.COMMAND:
            values = np.frombuffer(buf, dtype="<f8", offset=HEADER_SIZE)
            # all finite <=> values . 0 == 0 (NaN*0 and inf*0 are NaN; no overflow is possible);
            # one BLAS call, 3x faster than isfinite().all() on these sizes
            if not _isfinite(values.dot(self._zeros[kind])):
                raise ProtocolError(f"{kind.name} step {step} carries a NaN or inf value")
            nj = self.n
            if kind is MessageKind.SAMPLE:
                return Sample(step, t, values[:nj], values[nj:2 * nj], values[2 * nj:])
            values = values.reshape(len(COMMAND_FIELDS), nj)
            sat = values[2]
            if not (sat * sat == sat).all():  # x^2 == x  <=>  x in {0, 1}
                raise ProtocolError(f"COMMAND step {step}: 'saturated' must be 0 or 1, got {sat.tolist()}")
            return Command(step, t, values)
        if kind is MessageKind.OBSERVATION:
            rec = self._rec
            values = np.frombuffer(buf, dtype="<f8", offset=HEADER_SIZE + OBS_STRUCT.size)
            if not np.isfinite(values).all():
                raise ProtocolError(f"OBSERVATION of steps {step}..{step + count - 1} carries a NaN or inf value")
            records = values.reshape(count, rec)
            nj = self.n
            sat = records[:, 2 + (len(SAMPLE_FIELDS) + 2) * nj: 2 + (len(SAMPLE_FIELDS) + 3) * nj]
            if not (sat * sat == sat).all():
                raise ProtocolError(f"OBSERVATION steps {step}..{step + count - 1}: 'saturated' must be 0 or 1")
            if produced < step + count - 1 or step < 0:
                raise ProtocolError(f"OBSERVATION: produced = {produced} is before its last step "
                                    f"{step + count - 1} (or step {step} < 0)")
            return Observation(step, t, count, produced, records)
        if kind is MessageKind.GRANT:
            return Grant(step, t)
        if kind is MessageKind.START:
            if sender is not Role.ORCHESTRATOR:
                raise ProtocolError(f"START from role {sender.name}, expected ORCHESTRATOR")
            plant, controller = (raw.rstrip(b"\0") for raw in START_STRUCT.unpack_from(buf, HEADER_SIZE))
            if not plant or not controller or not (plant + controller).isascii():
                raise ProtocolError("START: a session id is empty or not ASCII")
            return Start(plant.decode(), controller.decode())
        if kind is MessageKind.HELLO:
            pid, sha, name = HELLO_STRUCT.unpack_from(buf, HEADER_SIZE)
            off = HEADER_SIZE + HELLO_STRUCT.size
            names = tuple(_unfixed_str(buf[off + i * NAME_SIZE: off + (i + 1) * NAME_SIZE])
                          for i in range(self.n))
            if sender not in (Role.CONTROLLER, Role.PLANT):
                raise ProtocolError(f"HELLO from role {sender.name}, expected CONTROLLER or PLANT")
            return Hello(sender, n, pid, sha, _unfixed_str(name), names)
        code, blamed, reason = END_STRUCT.unpack_from(buf, HEADER_SIZE)
        try:
            code = EndCode(code)
            blamed = Role(blamed)
        except ValueError:
            raise ProtocolError(f"{kind.name}: unknown code {code} or role {blamed}") from None
        return End(kind, step, code, blamed, _unfixed_str(reason))


# inf * 0 in the finiteness dot product above warns; the message is rejected anyway
warnings.filterwarnings("ignore", "invalid value encountered in dot", RuntimeWarning, __name__)
_unpack_header = HEADER_STRUCT.unpack_from
_KINDS = {int(k): k for k in MessageKind}
_ROLES = {int(r): r for r in Role}
_isfinite = math.isfinite
_HEAD_PRE = struct.Struct("<4sHH16s")   # header bytes 0..23
_STEP_T = struct.Struct("<qd")          # header bytes 24..39
_HEAD_POST = struct.Struct("<HHI")      # header bytes 40..47
_HEAD_TAIL = struct.Struct("<qdHHI")    # header bytes 24..47
_F8 = np.dtype("<f8")
_F8_ONLY = {_F8}
_TOBYTES = np.ndarray.tobytes
_frombuffer = np.frombuffer
_SAT_VALUES = frozenset((0.0, 1.0))


class CommandFrame:
    """One COMMAND message built in place: the same bytes as :meth:`Codec.command`.

    :attr:`fields` is a float64 view ``(15, n)`` of the payload, rows in
    :data:`COMMAND_FIELDS` order; fill it, then :meth:`finish` writes step and
    ``t`` into the header and returns the message (a copy: the frame is reused).
    Nothing is checked here (the receiver's decoder checks everything); values
    written are float64 as they are.
    """

    def __init__(self, codec: Codec):
        kind = MessageKind.COMMAND
        self._buf = bytearray(HEADER_SIZE + codec._sizes[kind])
        self._buf[:24] = codec._head_pre[kind]
        self._buf[40:48] = codec._head_post[kind]
        self.fields = np.frombuffer(self._buf, dtype="<f8", offset=HEADER_SIZE).reshape(len(COMMAND_FIELDS), codec.n)
        self._nat_finish = codec._nat_finish

    def finish(self, step: int, t: float) -> bytes:
        if self._nat_finish is not None:
            return self._nat_finish(self._buf, step, t)
        _STEP_T.pack_into(self._buf, 24, step, t)
        return bytes(self._buf)
