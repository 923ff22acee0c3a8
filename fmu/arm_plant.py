"""Our arm FMU as a plant: build it from source when needed and wrap it in :class:`plant.fmu_plant.FmuPlant`.

:func:`arm_fmu_plant` maps our arm FMU's variables (``tau[i]``, ``q[i]``,
``qd[i]``, ``tau_applied[i]``, ``q0[i]``, ``qd0[i]``, friction, armature,
gravity, effort limits) onto a generic :class:`~plant.fmu_plant.FmuPlant`;
:func:`fmu_plant_from_config` builds either that or a user FMU from a
scenario's ``[plant.fmu]`` table.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from smcspo.common.errors import FmuError, PlantError
from smcspo.plant.fmu_plant import FmuMapping, FmuPlant


def arm_fmu_plant(robot: str = "kuka_iiwa", dt: float = 0.002, *,
              viscous=0.0, coulomb=0.0, coulomb_velocity_scale: float | None = None,
              armature=0.0, n_substeps: int | None = None, gravity: float | Sequence[float] = 9.81,
              effort_limit=None, payload_mass: float = 0.0, payload_offset=(0.0, 0.0, 0.0),
              payload_t_attach: float = 0.0, enforce_limits: bool = False, build: bool = True,
              fmu_path: str | Path | None = None,
              fmi_version: str = "2.0") -> FmuPlant:
    """Our arm FMU for ``robot`` (``"kuka_iiwa"``, ``"indy7"``), built from source if missing.

    Parameters
    ----------
    viscous : float or (n,)
        Viscous joint friction, N m s/rad (default 0, like PyBullet with no joint damping).
    coulomb : float or (n,)
        Coulomb friction torque, N m, smoothed as ``coulomb * tanh(qd / coulomb_velocity_scale)``.
    coulomb_velocity_scale : float, optional
        rad/s (FMU default 0.05).
    armature : float or (n,)
        Rotor inertia added to the mass-matrix diagonal, kg m^2 (default 0).
    n_substeps : int, optional
        RK4 sub-steps per ``dt`` (FMU default 2).
    gravity : float or 3-vector
        Magnitude along ``-z`` (m/s^2) or a base-frame vector.
    effort_limit : float or (n,), optional
        Torque saturation, N m (default the URDF's effort limits).
    payload_mass, payload_offset, payload_t_attach : float, 3 floats, float
        A point mass (kg) at ``payload_offset`` (m, the last link's frame) that the last
        link carries from the first step starting at ``t >= payload_t_attach`` (s);
        the same model as ``PyBulletOptions.payload_*``. Default: none.
    enforce_limits : bool
        After every step clip ``qd`` to the URDF speed limits and stop a joint at
        its position limits (``q`` on the limit, outward ``qd = 0``); the same model
        as ``PyBulletOptions.enforce_limits``. Default off (no limits).
    build : bool
        Build the FMU from source when it is missing or out of date (cached).
    fmu_path : path, optional
        Use this already built arm FMU instead.
    fmi_version : "2.0" or "3.0"
        Which interface of our arm FMU to run (same model and results).
    """
    from smcspo.fmu.arm_build import arm_model_identifier, build_arm_fmu, DEFAULT_OUT_DIR
    from smcspo.plant.robots import get_robot

    info = get_robot(robot)
    n = info.n_joints
    if fmu_path is None:
        suffix = "" if fmi_version == "2.0" else "_fmi3"
        fmu_path = (build_arm_fmu(robot, fmi_version=fmi_version).fmu if build
                    else DEFAULT_OUT_DIR / f"{arm_model_identifier(robot)}{suffix}.fmu")
        if not Path(fmu_path).is_file():
            raise FmuError(f"arm FMU {fmu_path} is missing; build it with: smcspo fmu build --robot {robot}"
                           + (" --fmi3" if fmi_version != "2.0" else ""))
    def vec(x, name):
        a = np.broadcast_to(np.asarray(x, dtype=float), (n,)) if np.ndim(x) == 0 else np.asarray(x, float)
        if a.shape != (n,) or not np.all(np.isfinite(a)):
            raise PlantError(f"{name} must be a number or {n} numbers for {robot}, got {x!r}")
        return a

    g = np.asarray(gravity, dtype=float)
    g = np.array([0.0, 0.0, -float(g)]) if g.shape == () else g
    if g.shape != (3,):
        raise PlantError(f"gravity must be a magnitude (m/s^2) or a 3-vector, got {gravity!r}")
    eff = vec(info.effort_limit if effort_limit is None else effort_limit, "effort_limit")
    params: dict = {}
    for block, val in (("viscous", vec(viscous, "viscous")), ("coulomb", vec(coulomb, "coulomb")),
                       ("armature", vec(armature, "armature")), ("effort_limit", eff)):
        for i in range(n):
            params[f"{block}[{i+1}]"] = float(val[i])
    for k in range(3):
        params[f"gravity[{k+1}]"] = float(g[k])
    off = np.asarray(payload_offset, dtype=float)
    if not (np.isfinite(payload_mass) and payload_mass >= 0):
        raise PlantError(f"payload_mass must be >= 0 kg, got {payload_mass!r}")
    if off.shape != (3,) or not np.all(np.isfinite(off)):
        raise PlantError(f"payload_offset must be 3 finite numbers (m, last link's frame), got {payload_offset!r}")
    if not (np.isfinite(payload_t_attach) and payload_t_attach >= 0):
        raise PlantError(f"payload_t_attach must be >= 0 s, got {payload_t_attach!r}")
    if payload_mass > 0:
        params["payload_mass"] = float(payload_mass)
        params["payload_t_attach"] = float(payload_t_attach)
        for k in range(3):
            params[f"payload_offset[{k+1}]"] = float(off[k])
    if not isinstance(enforce_limits, bool):
        raise PlantError(f"enforce_limits must be true or false, got {enforce_limits!r}")
    if enforce_limits:
        params["enforce_limits"] = 1.0
    if coulomb_velocity_scale is not None:
        params["coulomb_velocity_scale"] = float(coulomb_velocity_scale)
    if n_substeps is not None:
        params["n_substeps"] = int(n_substeps)
    idx = lambda b: tuple(f"{b}[{i+1}]" for i in range(n))  # noqa: E731
    mapping = FmuMapping(
        torque_inputs=idx("tau"), position_outputs=idx("q"), velocity_outputs=idx("qd"),
        applied_torque_outputs=idx("tau_applied"), initial_position_parameters=idx("q0"),
        initial_velocity_parameters=idx("qd0"), parameters=params, joint_names=info.joint_names,
        lower=tuple(info.lower), upper=tuple(info.upper), velocity_limit=tuple(info.velocity_limit),
        effort_limit=tuple(eff))
    plant = FmuPlant(fmu_path, mapping, dt, strict=True)
    plant.robot = info
    return plant

#: Keys of a scenario's ``[plant.fmu]`` table for our arm FMU (see :func:`fmu_plant_from_config`).
ROBOT_KEYS = ("robot", "viscous", "coulomb", "coulomb_velocity_scale", "armature", "n_substeps",
              "gravity", "effort_limit", "payload_mass", "payload_offset", "payload_t_attach", "enforce_limits",
              "fmi_version", "dt")

def fmu_plant_from_config(config: Mapping, base_dir: str | Path | None = None,
                dt: float | None = None, where: str = "[plant.fmu]") -> FmuPlant:
    """An FmuPlant from a scenario table.

    Either our arm FMU, ``{robot = "indy7", viscous = 0.1, ...}`` (keys
    :data:`ROBOT_KEYS`, passed to :func:`arm_fmu_plant`), or a user FMU,
    ``{path = "my_plant.fmu", torque_inputs = [...], ...}`` (the keys of
    :class:`FmuMapping`; a relative ``path`` is resolved against ``base_dir``,
    e.g. the scenario file's directory). ``dt`` overrides the table's ``dt``.
    """
    if not isinstance(config, Mapping):
        raise FmuError(f"{where}: expected a table, got {config!r}")
    dt = dt if dt is not None else config.get("dt")
    if "robot" in config:
        unknown = sorted(set(config) - set(ROBOT_KEYS))
        if unknown:
            raise FmuError(f"{where}: unknown keys {unknown} for our arm FMU; known: {', '.join(ROBOT_KEYS)}")
        kw = {k: config[k] for k in ROBOT_KEYS if k in config and k not in ("robot", "dt")}
        return arm_fmu_plant(str(config["robot"]), dt=0.002 if dt is None else float(dt), **kw)
    if "path" not in config:
        raise FmuError(f"{where}: give either robot = \"kuka_iiwa\"|\"indy7\" (our arm FMU) or "
                       f"path = \"file.fmu\" with the variable mapping")
    path = Path(str(config["path"]))
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    mapping = FmuMapping.from_dict({k: v for k, v in config.items() if k not in ("path", "dt")}, where)
    return FmuPlant(path, mapping, dt)

