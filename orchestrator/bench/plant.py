"""Speed of one plant step, per plant kind and robot, in one run.

:func:`measure` times :meth:`plant.base.Plant.step` as the orchestrator calls
it (torque validation and clipping, torque send, the physics step, the
state read and the :class:`plant.base.PlantSample`), for every requested
plant kind (``"pybullet"``, ``"fmu"``, ``"mujoco"``, see
:func:`orchestrator.runtime.plants.make_plant`) and robot, and the ratios FMU / PyBullet and
MuJoCo / PyBullet per robot when those kinds are in the same run. The torque is a PD hold around
``q_initial`` (gains from the interface-only probe of :mod:`plant.identify`), so every plant steps through
the same kind of motion near its initial pose; the kinds of one robot are
timed interleaved, repeat by repeat, and each keeps its best repeat. No timing
asserts anywhere: this is a measurement. ``smcspo bench`` can call :func:`measure`.
"""

from __future__ import annotations

import os
import time
from typing import Sequence

import numpy as np

from smcspo.plant.base import Plant
from smcspo.orchestrator.runtime.plants import make_plant
from smcspo.plant.identify import probe_inverse_inertia
from smcspo.plant.robots import KNOWN_ROBOTS, get_robot


class _Timer:
    """Times blocks of ``plant.step`` under a PD hold around ``q0`` (gains from the interface-only probe)."""

    def __init__(self, plant: Plant, q0: np.ndarray, f_hold: float = 5.0):
        self.plant, self.q0 = plant, q0
        J = 1.0 / probe_inverse_inertia(plant, q0)
        w = 2 * np.pi * f_hold
        self.kp, self.kd = J * w ** 2, 2 * J * w
        self.best = float("inf")

    def block(self, n_steps: int) -> float:
        """Reset at ``q0``, run ``n_steps`` steps; return (and keep the best) mean s per step."""
        plant, q0, kp, kd = self.plant, self.q0, self.kp, self.kd
        s = plant.reset(q0, np.zeros(plant.n_joints))
        spent = 0.0
        for _ in range(n_steps):
            tau = kp * (q0 - s.q) - kd * s.qd
            t0 = time.perf_counter()
            s = plant.step(tau)
            spent += time.perf_counter() - t0
        self.best = min(self.best, spent / n_steps)
        return spent / n_steps


def step_us(plant: Plant, q0: np.ndarray, n_steps: int = 2000, repeats: int = 3,
            f_hold: float = 5.0) -> float:
    """Best-of-``repeats`` mean wall time of one ``plant.step`` (microseconds).

    Each repeat resets at ``q0`` and runs ``n_steps`` steps of a PD hold
    (``f_hold`` Hz); only the ``step`` calls are timed.
    """
    timer = _Timer(plant, q0, f_hold)
    for _ in range(repeats):
        timer.block(n_steps)
    return timer.best * 1e6


def measure(kinds: Sequence[str] | None = None, robots: Sequence[str] = KNOWN_ROBOTS,
            n_steps: int = 2000, repeats: int = 3, dt: float = 0.002) -> dict:
    """Time one step of each plant kind for each robot, in this process, now.

    ``kinds`` defaults to ``("pybullet", "fmu", "mujoco")``; a kind that cannot be
    created (e.g. the FMU cannot be built here, mujoco is not installed) gets a row
    with ``"error"`` instead of ``"step_us"`` and does not stop the others.

    Returns
    -------
    dict
        ``{"rows": [{"kind", "robot", "n_joints", "step_us"}...],
        "ratios": [{"robot", "fmu_over_pybullet", "fmu_us", "pybullet_us"}...],
        "mujoco_ratios": [{"robot", "mujoco_over_pybullet", "mujoco_us", "pybullet_us"}...],
        "n_steps", "repeats", "dt", "load_average_1min"}``; each ratio only for robots
        measured with both kinds.
    """
    from smcspo.common.errors import SmcspoError

    kinds = ("pybullet", "fmu", "mujoco") if kinds is None else tuple(kinds)
    rows = []
    for robot in robots:
        q0 = np.array(get_robot(robot).q_initial)
        timers, robot_rows = [], []
        try:
            for kind in kinds:
                row = {"kind": kind, "robot": robot, "n_joints": len(q0)}
                robot_rows.append(row)
                try:
                    plant = make_plant(kind, robot, dt)
                except (SmcspoError, ImportError, OSError) as exc:
                    if kind == "pybullet":
                        raise
                    row["error"] = f"{type(exc).__name__}: {exc}"
                    continue
                timers.append((row, _Timer(plant, q0)))
            # interleave the kinds repeat by repeat, so load changes hit them alike
            for _ in range(repeats):
                for _, timer in timers:
                    timer.block(n_steps)
            for row, timer in timers:
                row["step_us"] = timer.best * 1e6
        finally:
            for _, timer in timers:
                timer.plant.close()
        rows.extend(robot_rows)
    ratios = []
    by = {(r["kind"], r["robot"]): r["step_us"] for r in rows if "step_us" in r}
    for robot in robots:
        if ("fmu", robot) in by and ("pybullet", robot) in by:
            ratios.append({"robot": robot, "fmu_us": by[("fmu", robot)],
                           "pybullet_us": by[("pybullet", robot)],
                           "fmu_over_pybullet": by[("fmu", robot)] / by[("pybullet", robot)]})
    mujoco_ratios = [{"robot": robot, "mujoco_us": by[("mujoco", robot)], "pybullet_us": by[("pybullet", robot)],
                      "mujoco_over_pybullet": by[("mujoco", robot)] / by[("pybullet", robot)]}
                     for robot in robots if ("mujoco", robot) in by and ("pybullet", robot) in by]
    return {"rows": rows, "ratios": ratios, "mujoco_ratios": mujoco_ratios, "n_steps": n_steps,
            "repeats": repeats, "dt": dt, "load_average_1min": os.getloadavg()[0]}


def format_table(result: dict) -> str:
    """The result of :func:`measure` as a plain-text table."""
    lines = [f"one plant step (Plant.step: torque send + physics + state read), "
             f"best of {result['repeats']} x {result['n_steps']} steps, dt = {result['dt']} s",
             f"{'kind':<10} {'robot':<10} {'joints':>6} {'step_us':>10}"]
    for r in result["rows"]:
        if "step_us" in r:
            lines.append(f"{r['kind']:<10} {r['robot']:<10} {r['n_joints']:>6} {r['step_us']:>10.1f}")
        else:
            lines.append(f"{r['kind']:<10} {r['robot']:<10} {r['n_joints']:>6}   not measured: {r['error']}")
    for r in result["ratios"]:
        lines.append(f"ratio FMU / PyBullet, {r['robot']}: {r['fmu_over_pybullet']:.2f} "
                     f"({r['fmu_us']:.1f} us / {r['pybullet_us']:.1f} us)")
    for r in result.get("mujoco_ratios", ()):
        lines.append(f"ratio MuJoCo / PyBullet, {r['robot']}: {r['mujoco_over_pybullet']:.2f} "
                     f"({r['mujoco_us']:.1f} us / {r['pybullet_us']:.1f} us)")
    if result.get("load_average_1min") is not None:
        lines.append(f"load average (1 min) at the end: {result['load_average_1min']:.2f}")
    return "\n".join(lines)
