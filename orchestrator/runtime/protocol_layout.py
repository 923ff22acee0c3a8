"""The wire format's layout: constants, message kinds and roles, key expressions, message objects.

What every message looks like on the wire (header and payload sizes, field order, the
per-role keys) without encoding or checking anything: the specification is the docstring of
:mod:`orchestrator.runtime.protocol` and ``docs/protocol.md``. The encoder and validating
decoder are :mod:`.protocol_codec`; what receivers do with a refused message is
:mod:`.protocol_rejections`.
"""

from __future__ import annotations

import enum
import hashlib
import re
import struct
from dataclasses import dataclass

import numpy as np

from smcspo.common.errors import ProtocolError

PROTOCOL_VERSION = 3
MAGIC = b"SMCS"
HEADER_STRUCT = struct.Struct("<4sHH16sqdHHI")
HEADER_SIZE = HEADER_STRUCT.size  # 48
HELLO_STRUCT = struct.Struct("<I32s32s")
NAME_SIZE = 32
END_STRUCT = struct.Struct("<HH252s")
START_STRUCT = struct.Struct("<32s32s")
#: Longest transport id START carries (a Zenoh id is at most 32 hex digits).
SESSION_ID_SIZE = 32
MAX_JOINTS = 64
OBS_STRUCT = struct.Struct("<IIq")
#: Most steps one OBSERVATION may carry (``runtime.report_every`` <= ``grant_window`` <= this).
MAX_BATCH = 1024
#: Grant window of a realtime run: GRANT ``g`` goes out once step ``g - 2`` is checked, a whole
#: period before slot ``g``; the plant releases each sample at its own clock's slot.
REALTIME_GRANT_WINDOW = 2
#: Largest message a participant sends, bytes. Zenoh's low-latency transport (``runtime.transport =
#: "lowlatency"``, ``orchestrator/runtime/zenoh_transport.py``) lost the first message above ~45 KB a session
#: sent, so a plant splits an OBSERVATION batch into messages of at most
#: :func:`max_observation_records` steps. Decoders accept any valid size.
MAX_MESSAGE_BYTES = 32 * 1024

#: Names of the arrays in a SAMPLE payload, in wire order.
SAMPLE_FIELDS: tuple[str, ...] = ("q", "qd", "tau_applied")
#: Names of the arrays in a COMMAND payload, in wire order. ``saturated`` is
#: carried as float64 0.0/1.0; the others are the fields of
#: ``controller.adaptive.ControlOutput`` and the reference at t_k.
COMMAND_FIELDS: tuple[str, ...] = (
    "tau", "tau_cmd", "saturated", "lambda_d", "lambda_hat", "cost", "cost_hp",
    "xhat1", "xhat2", "xhat3", "psi_hat", "s_hat", "q_ref", "qd_ref", "qdd_ref",
)

#: Columns of one OBSERVATION record, in wire order: ``t`` (s), ``exchange_latency_s`` (the
#: plant's wall time from publishing SAMPLE k, realtime: from its slot, to receiving COMMAND k), then the SAMPLE arrays
#: and the COMMAND arrays of the step, each of ``n`` values.
OBSERVATION_COLUMNS: tuple[str, ...] = ("t", "exchange_latency_s") + SAMPLE_FIELDS + COMMAND_FIELDS


def observation_record_size(n_joints: int) -> int:
    """float64 values in one OBSERVATION record: ``2 + 18 n``."""
    return 2 + (len(SAMPLE_FIELDS) + len(COMMAND_FIELDS)) * n_joints


def max_observation_records(n_joints: int) -> int:
    """Most steps one OBSERVATION message of :data:`MAX_MESSAGE_BYTES` holds (31 for 7 joints)."""
    return max(1, (MAX_MESSAGE_BYTES - HEADER_SIZE - OBS_STRUCT.size) // (8 * observation_record_size(n_joints)))


_RUN_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


class MessageKind(enum.IntEnum):
    HELLO = 1
    GRANT = 2
    SAMPLE = 3
    COMMAND = 4
    END = 5
    ABORT = 6
    OBSERVATION = 7
    START = 8


class Role(enum.IntEnum):
    ORCHESTRATOR = 0
    CONTROLLER = 1
    PLANT = 2
    NONE = 0xFFFF

    @property
    def label(self) -> str:
        return self.name.lower()


class EndCode(enum.IntEnum):
    """Why a run ended (the ``code`` of END/ABORT)."""

    OK = 0
    DEADLINE = 1        # a participant missed the per-step deadline
    DIED = 2            # a participant's liveliness token disappeared
    PARTICIPANT_ERROR = 3  # a participant reported an error (ABORT)
    MISMATCH = 4        # hello did not match (scenario, n_joints, joint names)
    STARTUP_TIMEOUT = 5
    INTERRUPTED = 6


def validate_run_id(run_id: str) -> str:
    """Return ``run_id`` if it is 1-64 characters of ``[A-Za-z0-9_-]``, else raise ProtocolError."""
    if not isinstance(run_id, str) or not _RUN_ID_RE.match(run_id):
        raise ProtocolError(
            f"run id {run_id!r} is invalid: use 1-64 characters of letters, digits, '_' or '-'"
        )
    return run_id



def run_tag(run_id: str) -> bytes:
    """The 16-byte header tag of a run id: ``blake2b(run_id, digest_size=16)``."""
    return hashlib.blake2b(validate_run_id(run_id).encode(), digest_size=16).digest()


@dataclass(frozen=True)
class Keys:
    """Zenoh key expressions of one run, all under ``smcspo/<run_id>/``."""

    run_id: str

    def __post_init__(self) -> None:
        validate_run_id(self.run_id)

    @property
    def prefix(self) -> str:
        return f"smcspo/{self.run_id}"

    def hello(self, role: "Role") -> str:
        """HELLO of a participant (``hello/plant``, ``hello/controller``)."""
        return f"{self.prefix}/hello/{_participant(role).label}"

    @property
    def grant(self) -> str:
        """GRANT (and START, before the first GRANT) from the orchestrator."""
        return f"{self.prefix}/grant"

    @property
    def sample(self) -> str:
        return f"{self.prefix}/sample"

    @property
    def command(self) -> str:
        return f"{self.prefix}/command"

    @property
    def observation(self) -> str:
        """OBSERVATION batches from the plant to the orchestrator."""
        return f"{self.prefix}/observation"

    def scenario(self, role: "Role") -> str:
        """A participant's scenario physics description (canonical JSON, UTF-8), before each HELLO."""
        return f"{self.prefix}/scenario/{_participant(role).label}"

    @property
    def control(self) -> str:
        """END/ABORT from the orchestrator."""
        return f"{self.prefix}/control"

    def abort(self, role: "Role") -> str:
        """ABORT from a participant."""
        return f"{self.prefix}/abort/{_participant(role).label}"

    @property
    def legacy_hello(self) -> str:
        """Where a participant of protocol version 2 says HELLO (the orchestrator answers it with
        an ABORT it can read, saying which version this side speaks)."""
        return f"{self.prefix}/hello"

    def role_of(self, key: str) -> "Role | None":
        """The participant role a per-role key (``.../hello/plant``) belongs to, else None."""
        return _LABELS.get(key.rpartition("/")[2])

    def alive(self, role: Role) -> str:
        """Liveliness token of a participant."""
        return f"{self.prefix}/alive/{role.label}"

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/*"


def _participant(role: Role) -> Role:
    if role not in (Role.PLANT, Role.CONTROLLER):
        raise ProtocolError(f"per-role keys are the participants' (plant, controller), not {role!r}")
    return role


_LABELS = {"plant": Role.PLANT, "controller": Role.CONTROLLER}

#: Longest scenario description the orchestrator reads (bytes); a longer one is ignored.
SCENARIO_JSON_MAX = 1 << 20


# --------------------------------------------------------------------------- messages


@dataclass(slots=True)
class Hello:
    role: Role
    n_joints: int
    pid: int
    scenario_sha256: bytes
    name: str
    joint_names: tuple[str, ...]


@dataclass(slots=True)
class Grant:
    step: int
    t: float


@dataclass(slots=True)
class Sample:
    """Plant sample k: ``q`` (rad), ``qd`` (rad/s), ``tau_applied`` (N m) at ``t``."""

    step: int
    t: float
    q: np.ndarray
    qd: np.ndarray
    tau_applied: np.ndarray


@dataclass(slots=True)
class Command:
    """Controller output of step k; ``values[i]`` is the array ``COMMAND_FIELDS[i]``.

    ``values`` has shape (15, n) (a read-only view of the wire bytes after decoding).
    """

    step: int
    t: float
    values: np.ndarray

    def field(self, name: str) -> np.ndarray:
        return self.values[COMMAND_FIELDS.index(name)]

    @property
    def tau(self) -> np.ndarray:
        return self.values[0]


@dataclass(slots=True)
class End:
    """END (``kind = END``, code OK) or ABORT. ``step`` = steps completed / failing step."""

    kind: MessageKind
    step: int
    code: EndCode
    role: Role
    reason: str


@dataclass(slots=True)
class Start:
    """START: the transport ids of the sessions the orchestrator admitted for the run."""

    plant: str
    controller: str

    def session(self, role: Role) -> str:
        return self.plant if role == Role.PLANT else self.controller


@dataclass(slots=True)
class Observation:
    """Steps ``step .. step+count-1`` as the plant saw them, and how far it has got.

    ``records`` has shape ``(count, 2 + 18 n)`` (a read-only view of the wire
    bytes), columns :data:`OBSERVATION_COLUMNS`: per step ``t`` (s),
    ``exchange_latency_s``, then ``q, qd, tau_applied`` of SAMPLE k and the 15
    arrays of COMMAND k. ``produced`` is the highest SAMPLE index the plant had
    published when it sent the batch (``>= step + count - 1``; -1 none).
    """

    step: int
    t: float
    count: int
    produced: int
    records: np.ndarray

    def column(self, name: str, n_joints: int) -> np.ndarray:
        """``(count, n)`` array of a per-joint column (or ``(count,)`` for t / exchange_latency_s)."""
        if name == "t":
            return self.records[:, 0]
        if name == "exchange_latency_s":
            return self.records[:, 1]
        i = (SAMPLE_FIELDS + COMMAND_FIELDS).index(name)
        return self.records[:, 2 + i * n_joints: 2 + (i + 1) * n_joints]


Message = Hello | Grant | Sample | Command | End | Observation | Start


def payload_size(kind: MessageKind, n_joints: int) -> int:
    """Payload bytes a message of ``kind`` must carry for ``n_joints`` joints."""
    if kind == MessageKind.HELLO:
        return HELLO_STRUCT.size + NAME_SIZE * n_joints
    if kind == MessageKind.GRANT:
        return 0
    if kind == MessageKind.SAMPLE:
        return 8 * len(SAMPLE_FIELDS) * n_joints
    if kind == MessageKind.COMMAND:
        return 8 * len(COMMAND_FIELDS) * n_joints
    if kind == MessageKind.OBSERVATION:
        return OBS_STRUCT.size  # plus count records (see observation_payload_size)
    if kind == MessageKind.START:
        return START_STRUCT.size
    return END_STRUCT.size  # END, ABORT


def observation_payload_size(n_joints: int, count: int) -> int:
    """Payload bytes of an OBSERVATION of ``count`` steps: ``16 + 8 count (2 + 18 n)``."""
    return OBS_STRUCT.size + 8 * count * observation_record_size(n_joints)


def _fixed_str(text: str, size: int) -> bytes:
    raw = text.encode("utf-8")[:size]
    return raw + b"\0" * (size - len(raw))


def _unfixed_str(raw: bytes) -> str:
    return raw.rstrip(b"\0").decode("utf-8", errors="replace")


