"""Built-in plants by kind name (``"pybullet"``, ``"fmu"``, ``"mujoco"``), for the CLI and the benchmarks.

A scenario builds its plant from its own tables
(:meth:`orchestrator.runtime.scenario.Scenario.build_plant`); this is the
short form with each plant's defaults.
"""

from __future__ import annotations

from smcspo.common.errors import ScenarioError
from smcspo.plant.base import Plant

#: Plant kinds :func:`make_plant` builds.
PLANT_KINDS = ("pybullet", "fmu", "mujoco")


def make_plant(kind: str, robot: str, dt: float = 0.002, geared: bool = False) -> Plant:
    """A plant of ``kind`` (``"pybullet"``, ``"fmu"``, ``"mujoco"``) for ``robot``, with its default options
    (``geared``: the robot's geared model, its armature and viscous friction from
    :mod:`plant.robots`, as scenarios select with ``[plant] armature = viscous = "robot"``).

    Heavy imports (pybullet, fmpy, mujoco) happen here. ``"fmu"`` is our arm FMU
    (:func:`fmu.arm_plant.arm_fmu_plant`), built from source if missing.
    """
    if kind not in PLANT_KINDS:
        raise ScenarioError(f"plant kind must be one of {', '.join(PLANT_KINDS)}, got {kind!r}")
    gear = _geared_options(robot) if geared else {}
    if kind == "pybullet":
        from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant

        return PyBulletPlant(robot, dt=dt, options=PyBulletOptions(**gear)) if gear else PyBulletPlant(robot, dt=dt)
    if kind == "fmu":
        try:
            from smcspo.fmu.arm_plant import arm_fmu_plant
        except ImportError as exc:
            raise ScenarioError(f"plant kind 'fmu': the FMU plant is not available ({exc})") from None
        return arm_fmu_plant(robot, dt=dt, **gear)
    from smcspo.plant.mujoco_plant import MuJoCoOptions, MuJoCoPlant

    return MuJoCoPlant(robot, dt=dt, options=MuJoCoOptions(**gear)) if gear else MuJoCoPlant(robot, dt=dt)


def _geared_options(robot: str) -> dict[str, list[float]]:
    """The plant options of ``robot``'s geared model: its armature and viscous friction (:mod:`plant.robots`)."""
    from smcspo.plant.robots import get_robot

    info = get_robot(robot)
    return {"armature": info.armature.tolist(), "viscous": info.viscous.tolist()}
