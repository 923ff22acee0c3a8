"""What the wire codec costs per message (``smcspo bench``'s ``codec_*``).

Each figure is encoding, decoding and validating one message of ``n`` joints with the calls the
participants make (:mod:`orchestrator.runtime.participants`): a SAMPLE through
:meth:`Codec.sample` and :meth:`Codec.decode_sample`, a COMMAND through a reused
:class:`CommandFrame` (:meth:`CommandFrame.finish`) and
:meth:`Codec.decode_command`. The figure is the best of ``repeats`` timings of ``number`` calls
(the least disturbed by other work on the machine), in microseconds.

- ``codec_sample_us``, ``codec_command_us``: one SAMPLE, one COMMAND (the controller computes
  straight into the frame's fields, ``step_into``, so encoding a COMMAND is
  :meth:`CommandFrame.finish`);
- ``codec_us``: the larger of the two;
- ``codec_command_from_arrays_us``: a COMMAND whose 15 arrays are first copied into the frame
  (a controller without ``step_into``);
- ``codec_full_decode_us``: :meth:`Codec.decode` of a COMMAND (the general path, which builds a
  message object), for comparison;
- ``codec_impl``: ``"native"`` when the C codec (:mod:`orchestrator.runtime.protocol_native`)
  served, else why the Python one did; ``codec_python_*``: the same figures of the Python per-step
  paths (``Codec(native=False)``, the reference), measured in the same call.
"""

from __future__ import annotations

import timeit

import numpy as np

from smcspo.orchestrator.runtime import protocol_native
from smcspo.orchestrator.runtime.protocol import COMMAND_FIELDS, Codec, MessageKind, Role

RUN_ID = "bench-codec"


def measure(n_joints: int = 7, number: int = 20000, repeats: int = 5) -> dict:
    """The ``codec_*`` figures (us per message, best of ``repeats``), and ``codec_python_*``."""
    out = _measure(n_joints, number, repeats, native=True)
    out["codec_impl"] = protocol_native.status()
    py = _measure(n_joints, number, repeats, native=False)
    out.update({k.replace("codec_", "codec_python_", 1): v for k, v in py.items() if k != "codec_n_joints"})
    return out


def _measure(n_joints: int, number: int, repeats: int, native: bool) -> dict:
    plant = Codec(RUN_ID, n_joints, Role.PLANT, native=native)
    ctrl = Codec(RUN_ID, n_joints, Role.CONTROLLER, native=native)
    rng = np.random.default_rng(0)
    q, qd, tau = (rng.standard_normal(n_joints) for _ in range(3))
    arrays = [rng.standard_normal(n_joints) for _ in COMMAND_FIELDS]
    arrays[COMMAND_FIELDS.index("saturated")] = np.zeros(n_joints)
    frame = ctrl.command_frame()
    fields = frame.fields

    def sample() -> None:
        ctrl.decode_sample(plant.sample(5, 0.01, q, qd, tau), 5)

    for i, a in enumerate(arrays):
        fields[i] = a

    def command() -> None:
        plant.decode_command(frame.finish(5, 0.01), 5)

    def command_from_arrays() -> None:
        for i, a in enumerate(arrays):
            fields[i] = a
        plant.decode_command(frame.finish(5, 0.01), 5)

    msg = ctrl.command(5, 0.01, arrays)

    def full() -> None:
        plant.decode(msg, MessageKind.COMMAND, 5)

    def best(fn) -> float:
        return min(timeit.repeat(fn, number=number, repeat=repeats)) / number * 1e6

    out = {"codec_sample_us": best(sample), "codec_command_us": best(command),
           "codec_command_from_arrays_us": best(command_from_arrays), "codec_full_decode_us": best(full),
           "codec_n_joints": n_joints}
    out["codec_us"] = max(out["codec_sample_us"], out["codec_command_us"])
    return out
