"""``smcspo ssp export SCENARIO OUT.ssp``: the scenario's closed loop as an SSP package for any FMI master.

The package (:mod:`fmu.ssp`) holds our arm FMU of the scenario's robot (its
friction, armature, gravity, ``q0``/``qd0``), the controller FMU with the
scenario's controller settings, and the reference FMU with its move; the
connections close the loop. Masters run it as a Jacobi loop (every FMU steps
from the values of ``t_k``): the plant applies ``tau_{k-1}`` over
``[t_k, t_{k+1}]``, which is our runtime with ``--delay 1``; ``smcspo run
--ssp OUT.ssp`` runs the package in our runtime with that delay. docs/fmi.md
says how to load it in OMSimulator, libcosim, ecos, FMPy or Simulink.

The scenario's plant may be ``pybullet`` or ``fmu``: the package always holds
our arm FMU (PyBullet is not an FMU); a user FMU (``[plant.fmu] path``) cannot
be packaged (its parameters are not ours to map).
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

from smcspo.common.errors import ScenarioError


def register(subparsers) -> None:
    from smcspo.orchestrator.runtime.scenario import add_scenario_arguments

    p = subparsers.add_parser("ssp",
                              help="export the closed loop as an SSP package (plant, controller, reference FMUs)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="ssp_command", metavar="ACTION")
    e = sub.add_parser("export", help="write SCENARIO's closed loop to OUT.ssp",
                       description="Build the three FMUs (cached) and write an SSP 1.0 package of the loop.")
    add_scenario_arguments(e)
    e.add_argument("out", type=Path, help="the .ssp file to write")
    e.add_argument("--variant", choices=("fmi2", "fmi3-scalars"), default="fmi2",
                   help="the FMUs the package holds: fmi2 (default; every master, and smcspo run --ssp) or "
                        "fmi3-scalars (the FMI 3.0 plant and controller with scalar variables q_1 ..., for "
                        "FMI 3.0 masters without array support; the reference stays FMI 2.0)")
    e.set_defaults(handler=_export)
    p.set_defaults(handler=lambda args: (p.print_help(), 0)[1])


def loop_from_scenario(scn, variant: str = "fmi2"):
    """The :class:`fmu.ssp.SspLoop` of a scenario (builds the three FMUs, cached).

    ``variant`` ``"fmi3-scalars"`` packages the FMI 3.0 scalars variants of the arm and the
    controller (variables ``q_1`` ...) with the FMI 2.0 reference."""
    from smcspo.fmu.arm_plant import arm_fmu_plant
    from smcspo.fmu.controller_fmu import build_controller_fmu, fmu_parameters
    from smcspo.fmu.reference_fmu import MAX_JOINTS as REF_MAX
    from smcspo.fmu.reference_fmu import build_reference_fmu
    from smcspo.fmu.ssp import CONTROLLER, PLANT, REFERENCE, SspComponent, SspLoop

    if scn.plant_kind == "fake":
        raise ScenarioError(f"{scn.source}: the fake plant is not an FMU; an SSP needs plant.kind pybullet or fmu "
                            "(the package holds our arm FMU of the robot)")
    opts = dict(scn.fmu_options)
    if "path" in opts:
        raise ScenarioError(f"{scn.source}: [plant.fmu] path = {opts['path']}: only our arm FMU can be packaged "
                            "(its parameters are mapped from the scenario); remove path to use it")
    if scn.trajectory_kind == "cycles":
        raise ScenarioError(f'{scn.source}: trajectory kind "cycles": the reference FMU plays one hold-move-hold '
                            f'(kind "cubic" or "hold"); run this scenario with `smcspo run` instead')
    n = scn.n_joints
    if n > REF_MAX:
        raise ScenarioError(f"{scn.source}: {n} joints; the reference FMU has at most {REF_MAX}")
    plant = arm_fmu_plant(scn.robot, dt=scn.dt, gravity=scn.gravity, **opts)
    try:
        pparams = dict(plant.mapping.parameters)
        plant_fmu = Path(plant.info.path)
    finally:
        plant.close()
    for j in range(n):
        pparams[f"q0[{j + 1}]"] = float(scn.q0[j])
        pparams[f"qd0[{j + 1}]"] = float(scn.qd0[j])
    goal = scn.q0 if scn.trajectory_kind == "hold" else scn.q_goal
    rparams: dict = {"t_hold": float(scn.t_hold), "t_move": float(scn.t_move)}
    for j in range(n):
        rparams[f"q_start[{j + 1}]"] = float(scn.q0[j])
        rparams[f"q_goal[{j + 1}]"] = float(goal[j])
    cparams = fmu_parameters(scn.controller_config())
    controller_fmu = build_controller_fmu()
    if variant == "fmi3-scalars":
        from smcspo.fmu.arm_build import build_arm_fmu
        from smcspo.fmu.arm_model import scalar_name

        plant_fmu = build_arm_fmu(scn.robot, fmi_version="3.0", scalars=True).fmu
        controller_fmu = build_controller_fmu(fmi_version="3.0", scalars=True)
        pparams = {scalar_name(k): v for k, v in pparams.items()}
        cparams = {scalar_name(k): v for k, v in cparams.items()}
    elif variant != "fmi2":
        raise ScenarioError(f"SSP variant {variant!r}: one of fmi2, fmi3-scalars")
    comps = {
        PLANT: SspComponent(PLANT, plant_fmu, pparams),
        CONTROLLER: SspComponent(CONTROLLER, controller_fmu, cparams),
        REFERENCE: SspComponent(REFERENCE, build_reference_fmu(), rparams),
    }
    return SspLoop(name=scn.name, n_joints=n, dt=scn.dt, start_time=0.0, stop_time=scn.n_steps * scn.dt,
                   components=comps, variant=variant)


def _export(args) -> int:
    from smcspo.fmu.ssp import write_ssp
    from smcspo.orchestrator.runtime.scenario import check_scenario_runs, load_scenario, scenario_overrides_from_args

    scn = load_scenario(args.scenario, scenario_overrides_from_args(args))
    check_scenario_runs(scn)
    if args.out.suffix != ".ssp":
        raise ScenarioError(f"{args.out}: the package must end in .ssp")
    print(write_ssp(args.out, loop_from_scenario(scn, args.variant)))
    return 0


# --------------------------------------------------------------------------- SSP -> scenario

def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int,)):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return "[" + ", ".join(_toml(v) for v in value) + "]"


def scenario_toml_from_ssp(loop, where: str) -> str:
    """A scenario (TOML text) that runs the SSP loop in our runtime, ``actuation_delay_steps = 1``.

    The plant must be our arm FMU of a known robot (model identifier ``<robot>_arm``); its
    parameters become ``[plant.fmu]`` keys (the FMU file itself is the package's), the
    controller's become ``[controller]`` (with ``fmu_path``, the package's controller FMU),
    the reference's ``[trajectory]`` (a cubic move from ``q0``).
    """
    from smcspo.fmu.controller_fmu import controller_config_fields
    from smcspo.fmu.ssp import CONTROLLER, PLANT, REFERENCE, model_identifier
    from smcspo.plant.robots import KNOWN_ROBOTS as ROBOTS, get_robot

    pl, ct, rf = (loop.components[r] for r in (PLANT, CONTROLLER, REFERENCE))
    ident = model_identifier(pl.fmu)
    robot = ident.removesuffix("_arm")
    if ident.endswith("_arm") and robot not in ROBOTS and re.fullmatch(r".+_[0-9a-f]{10}", robot):
        raise ScenarioError(f"{where}: the plant FMU {ident!r} is the arm FMU of a URDF arm; the package does "
                            "not carry the URDF, so smcspo run --ssp runs packages of kuka_iiwa and indy7 only: "
                            "run the scenario with --robot PATH.urdf instead")
    if not ident.endswith("_arm") or robot not in ROBOTS:
        raise ScenarioError(f"{where}: the plant FMU {ident!r} is not our arm FMU of a known robot "
                            f"({', '.join(f'{r}_arm' for r in ROBOTS)}); smcspo run --ssp runs packages written "
                            "by smcspo ssp export")
    info = get_robot(robot)
    n = loop.n_joints
    if n != info.n_joints:
        raise ScenarioError(f"{where}: {n} joints are connected, {robot} has {info.n_joints}")
    p = pl.parameters

    def vec(params, base, default=None):
        vals = []
        for j in range(n):
            key = f"{base}[{j + 1}]"
            if key not in params and default is None:
                raise ScenarioError(f"{where}: no value for {key}")
            vals.append(float(params.get(key, default if default is not None else 0.0)))
        return vals

    g = [float(p.get(f"gravity[{k}]", d)) for k, d in ((1, 0.0), (2, 0.0), (3, -9.81))]
    if g[0] != 0.0 or g[1] != 0.0:
        raise ScenarioError(f"{where}: plant gravity {g}: only gravity along -z is supported by a scenario")
    eff = vec(p, "effort_limit", -1.0)
    urdf_eff = [float(x) for x in info.effort_limit]
    if any(e not in (-1.0, u) for e, u in zip(eff, urdf_eff)):
        raise ScenarioError(f"{where}: plant effort_limit {eff} differs from {robot}'s URDF limits {urdf_eff}; "
                            "a scenario uses the URDF's")
    fmu_keys = {"path": str(pl.fmu), "viscous": vec(p, "viscous", 0.0), "coulomb": vec(p, "coulomb", 0.0),
                "armature": vec(p, "armature", 0.0)}
    if "coulomb_velocity_scale" in p:
        fmu_keys["coulomb_velocity_scale"] = float(p["coulomb_velocity_scale"])
    if "n_substeps" in p:
        fmu_keys["n_substeps"] = int(p["n_substeps"])
    q0, qd0 = vec(p, "q0"), vec(p, "qd0", 0.0)
    r = rf.parameters
    q_start, q_goal = vec(r, "q_start"), vec(r, "q_goal")
    if q_start != q0:
        raise ScenarioError(f"{where}: the reference starts at {q_start}, the plant at q0 = {q0}; "
                            "our runtime's reference starts at q0")
    cfg = controller_config_fields(ct.parameters)
    if int(ct.parameters.get("n_joints", n)) != n:
        raise ScenarioError(f"{where}: the controller's n_joints = {ct.parameters.get('n_joints')}, "
                            f"but {n} joints are connected")
    duration = loop.stop_time - loop.start_time
    lines = [
        f"# Generated from the SSP package {where} by smcspo run --ssp.",
        "[scenario]", f"name = {_toml(_word(loop.name))}", f"description = {_toml('SSP package ' + where)}",
        "[robot]", f"name = {_toml(robot)}",
        "[plant]", 'kind = "fmu"', f"gravity = {_toml(-g[2])}",
        "[plant.fmu]", *[f"{k} = {_toml(v)}" for k, v in fmu_keys.items()],
        "[time]", f"dt = {_toml(loop.dt)}", f"duration = {_toml(duration)}",
        "[initial]", f"q0 = {_toml(q0)}", f"qd0 = {_toml(qd0)}",
        "[trajectory]", 'kind = "cubic"', f"t_hold = {_toml(float(r.get('t_hold', 1.0)))}",
        f"t_move = {_toml(float(r.get('t_move', 5.0)))}", f"q_goal = {_toml(q_goal)}",
        "[controller]", 'implementation = "fmu"', f"fmu_path = {_toml(str(ct.fmu))}",
        *[f"{k} = {_toml(v)}" for k, v in cfg.items()],
        "[runtime]", "actuation_delay_steps = 1",
        "[recording]", "enabled = false", "",
    ]
    return "\n".join(lines)


def _word(name: str) -> str:
    out = "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "ssp"
    return out[:60]


def scenario_from_ssp(path: str | Path, work_dir: str | Path) -> Path:
    """Extract the package to ``work_dir`` and write ``work_dir/scenario.toml``; return its path."""
    from smcspo.fmu.ssp import read_ssp

    work = Path(work_dir)
    loop = read_ssp(path, work)
    text = scenario_toml_from_ssp(loop, str(path))
    out = work / "scenario.toml"
    out.write_text(text)
    return out
