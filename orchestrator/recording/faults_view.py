"""What a recording holds besides the steps themselves: each timed fault of the run as its own entity
under :data:`FAULTS_PATH` (active 0/1 on the timeline, and the on/off events).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from smcspo.orchestrator.recording.schema import FAULTS_PATH


def send_fault(rr, rec, i: int, f: Mapping[str, Any], dt: float) -> None:
    """Fault ``i`` (a :func:`orchestrator.runtime.faults.fault_summary` entry) as ``/faults/<i>_<name>``:
    its ``active`` series and its ``event`` text log at the steps it turns on and off."""
    base = f"{FAULTS_PATH}/{i}_{f['name']}"
    rec.log(f"{base}/active", rr.SeriesLines(names=f"{f['name']} active"), static=True)
    k0, k1 = f.get("first_step"), f.get("last_step")
    if k0 is None:
        steps, values = np.array([0]), np.array([0.0])
    else:
        ends = {k1 + 1} if f.get("t_end") is not None else set()  # None: to the end of the run
        steps = np.array(sorted({0, max(0, k0 - 1), k0, k1} | ends))
        values = ((steps >= k0) & (steps <= k1)).astype(float)
    t_ns = np.round(steps * dt * 1e9).astype(np.int64).astype("timedelta64[ns]")
    rec.send_columns(f"{base}/active",
                     indexes=[rr.TimeColumn("step", sequence=steps),
                              rr.TimeColumn("sim_time", duration=t_ns)],
                     columns=rr.Scalars.columns(scalars=values))
    if k0 is None:
        return
    what = (f"{f['signal']} joint {f['joint']}: {f['kind']}"
            + ("" if f['kind'] == "stuck" else f" {f['value']:g}"))
    edges = [(k0, f"fault on: {what}")] + [(k1 + 1, f"fault off: {what}") for _ in ends]
    for k, text in edges:
        rec.set_time("step", sequence=int(k))
        rec.set_time("sim_time", duration=float(k * dt))
        rec.log(f"{base}/event", rr.TextLog(text, level="WARN"))
    rec.reset_time()
