"""The Arrow layout of a batch of recorded steps (docs/recording.md): its schema (the two timelines,
:data:`EXACT_PATH` float64 Scalars, :data:`FLOAT32_PATH` float32 and bool components), the record
batch made of the steps a :class:`~orchestrator.recording.recorder.Recorder` buffered, and the
viewer's copies (:data:`VIEW_PATH`) of every ``robot_every``-th step.
"""

from __future__ import annotations

import numpy as np

from smcspo.orchestrator.recording.schema import (_FLOAT_INDEX, _STEP_INDEX, EXACT_PATH, FLOAT32_COMPONENT,
                                                  FLOAT32_PATH, SATURATED_COMPONENT, VIEW_FIELDS, VIEW_PATH)


def batch_schema(pa):
    """The Arrow schema of one batch of steps."""
    def data_field(path: str, component: str, value_type, archetype: bytes | None = None,
                   component_type: bytes | None = None):
        meta = {b"rerun:kind": b"data", b"rerun:entity_path": path.encode(), b"rerun:component": component.encode()}
        if archetype is not None:
            meta[b"rerun:archetype"] = archetype
        if component_type is not None:
            meta[b"rerun:component_type"] = component_type
        return pa.field(f"{path}:{component}", pa.list_(value_type), metadata=meta)

    return pa.schema([
        pa.field("step", pa.int64(), metadata={b"rerun:kind": b"index", b"rerun:index_name": b"step"}),
        pa.field("sim_time", pa.duration("ns"),
                 metadata={b"rerun:kind": b"index", b"rerun:index_name": b"sim_time"}),
        data_field(EXACT_PATH, "Scalars:scalars", pa.float64(), b"rerun.archetypes.Scalars",
                   b"rerun.components.Scalar"),
        data_field(FLOAT32_PATH, FLOAT32_COMPONENT, pa.float32()),
        data_field(FLOAT32_PATH, SATURATED_COMPONENT, pa.bool_())])


def batch_columns(pa, schema, offsets: dict, batch: list[tuple], exact_idx, f32_idx, f32_step_idx):
    """The buffered ``batch`` (per step: its joint arrays with ``saturated``, its scalars) as one Arrow
    record batch of ``schema``; also the steps ``k``, their times (ns) and joint arrays ``(m, fields, n)``.
    ``offsets``: list offsets per row width, for up to a whole batch."""
    rows, scalars = zip(*batch)
    jb = np.concatenate([f for f, _ in rows])           # (m, fields, n)
    sat = np.concatenate([b for _, b in rows])          # (m, n) bool
    m = len(jb)
    sc = np.concatenate(scalars)                        # (m, 1 + len(STEP_FIELDS)): k (exact), t, ...
    k = sc[:, 0].astype(np.int64)
    t = sc[:, _STEP_INDEX["t"]]
    t_ns = np.round(t * 1e9).astype(np.int64)
    exact = np.concatenate([jb[:, exact_idx].reshape(m, -1), t[:, None]], axis=1)
    f32 = np.concatenate([jb[:, f32_idx].reshape(m, -1), sc[:, f32_step_idx]], axis=1).astype(np.float32)

    def lists(vals: np.ndarray):
        return pa.ListArray.from_arrays(offsets[vals.shape[1]].slice(0, m + 1), pa.array(vals.reshape(-1)))

    cols = [pa.array(k), pa.array(t_ns.astype("timedelta64[ns]")), lists(exact), lists(f32), lists(sat)]
    return k, t_ns, jb, pa.RecordBatch.from_arrays(cols, schema=schema)


def send_view(rr, rec, k: np.ndarray, t_ns: np.ndarray, jb: np.ndarray) -> None:
    """The viewer's copies (:data:`VIEW_FIELDS`) of the steps ``k`` (every ``robot_every``-th)."""
    q, q_ref = jb[:, _FLOAT_INDEX["q"]], jb[:, _FLOAT_INDEX["q_ref"]]
    values = {"q": np.rad2deg(q), "q_ref": np.rad2deg(q_ref), "error": np.rad2deg(q - q_ref)}
    view = np.concatenate([values[f] if f in values else jb[:, _FLOAT_INDEX[f]] for f, _ in VIEW_FIELDS], axis=1)
    rec.send_columns(
        VIEW_PATH, indexes=[rr.TimeColumn("step", sequence=k),
                            rr.TimeColumn("sim_time", duration=t_ns.astype("timedelta64[ns]"))],
        columns=rr.Scalars.columns(scalars=view.reshape(-1)).partition([view.shape[1]] * len(k)))
