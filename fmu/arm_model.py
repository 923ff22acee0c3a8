"""URDF -> serial-chain parameters -> generated C header and modelDescription.xml.

The arm FMU (``fmu/arm``) is compiled once per robot. This module takes the
robot's URDF (the same file the PyBullet plant loads), reduced to a serial
chain of revolute joints with one rigid body after each by
:func:`plant.robots.urdf.serial_chain` (links attached by ``fixed`` joints
merged into the body they hang from), and writes

* ``arm_params.h``: joint count, constant joint placements, axes, inertial
  parameters, limits and the value-reference layout, included by the C code;
* ``modelDescription.xml``: the FMI 2.0 co-simulation description whose
  variables follow that layout.

Conventions (the C code relies on them): body ``i`` (1-based in names,
0-based in arrays) is the frame of joint ``i`` after rotating by ``q_i``
about ``axis_i``; its parent is body ``i - 1`` (body ``-1`` is the fixed
base). ``joint_R[i]``, ``joint_p[i]`` place joint ``i``'s frame at ``q = 0``
in its parent body frame (rotation matrix, row-major, and origin in m).
Inertial parameters are per body in its own frame: mass (kg), centre of mass
``com`` (m), rotational inertia about the centre of mass ``I_com`` (kg m^2).
"""

from __future__ import annotations

import hashlib
import os
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcspo.common.errors import FmuError

_MOVABLE = {"revolute", "continuous"}


@dataclass(frozen=True)
class ChainJoint:
    """One revolute joint of the chain with the body it moves.

    Attributes
    ----------
    name : str
        URDF joint name.
    R : ndarray (3, 3)
        Rotation of the joint frame at ``q = 0`` relative to the parent body frame.
    p : ndarray (3,)
        Origin of the joint frame in the parent body frame, m.
    axis : ndarray (3,)
        Unit rotation axis in the joint frame.
    lower, upper, velocity, effort : float
        URDF limits (rad, rad, rad/s, N m); continuous joints get +-inf positions.
    damping, friction : float
        URDF ``<dynamics>`` values (N m s/rad, N m); informative only.
    mass : float
        Body mass, kg (0 allowed).
    com : ndarray (3,)
        Centre of mass in the body frame, m.
    I_com : ndarray (3, 3)
        Rotational inertia about the centre of mass, body axes, kg m^2.
    """

    name: str
    R: np.ndarray
    p: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    velocity: float
    effort: float
    damping: float
    friction: float
    mass: float
    com: np.ndarray
    I_com: np.ndarray


@dataclass(frozen=True)
class ArmChain:
    """A fixed-base serial chain read from a URDF (see :func:`load_chain`)."""

    robot_name: str
    urdf_path: Path
    joints: tuple[ChainJoint, ...]

    @property
    def n(self) -> int:
        return len(self.joints)


def load_chain(urdf_path: str | Path) -> ArmChain:
    """Read a fixed-base serial chain of revolute joints from a URDF.

    Uses the project's URDF parser (:func:`plant.robots.urdf.serial_chain`,
    which merges links attached by ``fixed`` joints into their body); raises
    :class:`FmuError` for joints other than revolute/continuous.
    """
    from smcspo.plant.robots.urdf import serial_chain

    urdf_path = Path(urdf_path)
    try:
        sc = serial_chain(urdf_path)
    except FmuError:
        raise
    except Exception as exc:
        raise FmuError(f"cannot build the arm FMU from URDF {urdf_path}: {exc}") from exc
    joints = []
    for i in range(sc.n):
        if sc.joint_types[i] not in _MOVABLE:
            raise FmuError(
                f"URDF {urdf_path}: joint {sc.joint_names[i]!r} has type {sc.joint_types[i]!r}; "
                f"the arm FMU supports revolute and continuous joints only"
            )
        axis = np.asarray(sc.axis[i], dtype=float)
        joints.append(ChainJoint(
            name=sc.joint_names[i], R=np.asarray(sc.origin_R[i], float), p=np.asarray(sc.origin_xyz[i], float),
            axis=axis / np.linalg.norm(axis),
            lower=float(sc.lower[i]), upper=float(sc.upper[i]), velocity=float(sc.velocity_limit[i]),
            effort=float(sc.effort_limit[i]), damping=float(sc.damping[i]), friction=float(sc.friction[i]),
            mass=float(sc.mass[i]), com=np.asarray(sc.com[i], float), I_com=np.asarray(sc.inertia[i], float),
        ))
    return ArmChain(robot_name=sc.name, urdf_path=urdf_path, joints=tuple(joints))


# --------------------------------------------------------------------------- value references

@dataclass(frozen=True)
class ArmLayout:
    """Value references of the arm FMU for ``n`` joints (Real variables unless noted).

    Blocks of ``n``: ``tau`` (input, N m), ``q`` (output, rad), ``qd`` (output,
    rad/s), ``qdd`` (output, rad/s^2), ``tau_applied`` (output, N m), then the
    parameters ``q0``, ``qd0``, ``viscous`` (N m s/rad), ``coulomb`` (N m),
    ``armature`` (kg m^2), ``effort_limit`` (N m); then the scalars
    ``coulomb_velocity_scale`` (rad/s), ``gravity[1..3]`` (m/s^2),
    ``payload_mass`` (kg), ``payload_offset[1..3]`` (m, last body's frame),
    ``payload_t_attach`` (s), ``enforce_limits`` (0/1) and the Integer ``n_substeps``.
    """

    n: int

    BLOCKS = ("tau", "q", "qd", "qdd", "tau_applied", "q0", "qd0", "viscous", "coulomb", "armature", "effort_limit")

    def vr(self, block: str, i: int = 0) -> int:
        return self.BLOCKS.index(block) * self.n + i

    @property
    def vr_coulomb_vscale(self) -> int:
        return len(self.BLOCKS) * self.n

    @property
    def vr_gravity(self) -> int:
        return len(self.BLOCKS) * self.n + 1

    @property
    def vr_payload_mass(self) -> int:
        return len(self.BLOCKS) * self.n + 4

    @property
    def vr_payload_offset(self) -> int:
        return len(self.BLOCKS) * self.n + 5

    @property
    def vr_payload_t_attach(self) -> int:
        return len(self.BLOCKS) * self.n + 8

    @property
    def vr_enforce_limits(self) -> int:
        return len(self.BLOCKS) * self.n + 9

    @property
    def n_reals(self) -> int:
        return len(self.BLOCKS) * self.n + 10

    @property
    def vr_n_substeps(self) -> int:
        return self.n_reals


#: Defaults of the scalar parameters.
DEFAULT_SUBSTEPS = 2
DEFAULT_COULOMB_VSCALE = 0.05  # rad/s: tanh(qd / v_s) reaches 0.76 at qd = v_s
DEFAULT_GRAVITY = (0.0, 0.0, -9.81)


def _c_array(values, fmt="%.17g") -> str:
    return "{" + ", ".join(fmt % float(v) for v in np.ravel(values)) + "}"


def params_header(chain: ArmChain, model_identifier: str) -> str:
    """Text of ``arm_params.h`` for ``chain``."""
    n = chain.n
    L = ArmLayout(n)
    J = chain.joints
    lines = [
        f"/* Generated by fmu/arm_model.py from {chain.urdf_path.name} (robot {chain.robot_name}). Do not edit. */",
        "#ifndef ARM_PARAMS_H", "#define ARM_PARAMS_H", "",
        f"#define ARM_N {n}",
        f'#define ARM_MODEL_IDENTIFIER "{model_identifier}"',
        f'#define ARM_GUID "{model_guid(chain, model_identifier)}"',
        f"#define ARM_N_REALS {L.n_reals}",
    ]
    for b in ArmLayout.BLOCKS:
        lines.append(f"#define ARM_VR_{b.upper()} {L.vr(b)}")
    lines += [
        f"#define ARM_VR_COULOMB_VSCALE {L.vr_coulomb_vscale}",
        f"#define ARM_VR_GRAVITY {L.vr_gravity}",
        f"#define ARM_VR_PAYLOAD_MASS {L.vr_payload_mass}",
        f"#define ARM_VR_PAYLOAD_OFFSET {L.vr_payload_offset}",
        f"#define ARM_VR_PAYLOAD_T_ATTACH {L.vr_payload_t_attach}",
        f"#define ARM_VR_ENFORCE_LIMITS {L.vr_enforce_limits}",
        f"#define ARM_VR_N_SUBSTEPS {L.vr_n_substeps}",
        f"#define ARM_DEFAULT_SUBSTEPS {DEFAULT_SUBSTEPS}",
        f"#define ARM_DEFAULT_COULOMB_VSCALE {DEFAULT_COULOMB_VSCALE!r}",
        "",
        "/* Joint frame at q = 0 in the parent body frame: rotation (row-major) and origin (m). */",
        f"static const double ARM_JOINT_R[ARM_N][9] = {{{', '.join(_c_array(j.R) for j in J)}}};",
        f"static const double ARM_JOINT_P[ARM_N][3] = {{{', '.join(_c_array(j.p) for j in J)}}};",
        f"static const double ARM_AXIS[ARM_N][3] = {{{', '.join(_c_array(j.axis) for j in J)}}};",
        "/* Bodies in their own frame: mass (kg), centre of mass (m), inertia about the CoM (kg m^2). */",
        f"static const double ARM_MASS[ARM_N] = {_c_array([j.mass for j in J])};",
        f"static const double ARM_COM[ARM_N][3] = {{{', '.join(_c_array(j.com) for j in J)}}};",
        f"static const double ARM_I_COM[ARM_N][9] = {{{', '.join(_c_array(j.I_com) for j in J)}}};",
        f"static const double ARM_EFFORT_LIMIT[ARM_N] = {_c_array([j.effort for j in J])};",
        "/* URDF joint limits: position (rad), speed (rad/s), enforced when enforce_limits != 0. */",
        f"static const double ARM_LOWER[ARM_N] = {_c_array([j.lower for j in J])};",
        f"static const double ARM_UPPER[ARM_N] = {_c_array([j.upper for j in J])};",
        f"static const double ARM_VELOCITY_LIMIT[ARM_N] = {_c_array([j.velocity for j in J])};",
        "",
        "#endif",
    ]
    return "\n".join(lines) + "\n"


def model_guid(chain: ArmChain, model_identifier: str) -> str:
    """A GUID derived from the chain's parameters (changes when the URDF does)."""
    h = hashlib.sha256(model_identifier.encode())
    for j in chain.joints:
        h.update(j.name.encode())
        for a in (j.R, j.p, j.axis, j.com, j.I_com, [j.mass, j.effort, j.lower, j.upper, j.velocity]):
            h.update(np.asarray(a, dtype=float).tobytes())
    return "{" + str(uuid.UUID(h.hexdigest()[:32])) + "}"


@dataclass(frozen=True)
class _Var:
    name: str
    vr: int
    causality: str
    variability: str
    description: str
    unit: str | None = None
    start: float | int | None = None
    initial: str | None = None
    integer: bool = False


def _variables(chain: ArmChain) -> list[_Var]:
    """The arm FMU's variables in model-description order (see :class:`ArmLayout`)."""
    n = chain.n
    L = ArmLayout(n)
    J = chain.joints
    v: list[_Var] = []
    for i, j in enumerate(J):
        v.append(_Var(f"tau[{i+1}]", L.vr("tau", i), "input", "continuous", f"torque command of joint {j.name}",
                      "N.m", 0.0))
    for block, unit, desc in (
        ("q", "rad", "position of joint {}"),
        ("qd", "rad/s", "velocity of joint {}"),
        ("qdd", "rad/s2", "acceleration of joint {} at the end of the step under the held torque"),
        ("tau_applied", "N.m", "torque applied to joint {} after saturation at effort_limit"),
    ):
        for i, j in enumerate(J):
            v.append(_Var(f"{block}[{i+1}]", L.vr(block, i), "output", "continuous", desc.format(j.name), unit,
                          initial="calculated"))
    for block, unit, desc, vals in [
        ("q0", "rad", "initial position of joint {}", [0.0] * n),
        ("qd0", "rad/s", "initial velocity of joint {}", [0.0] * n),
        ("viscous", "N.m.s/rad", "viscous friction coefficient of joint {}", [0.0] * n),
        ("coulomb", "N.m", "Coulomb friction torque of joint {} (smoothed by tanh(qd/coulomb_velocity_scale))",
         [0.0] * n),
        ("armature", "kg.m2", "rotor inertia reflected to joint {} (added to the mass-matrix diagonal)", [0.0] * n),
        ("effort_limit", "N.m", "torque saturation of joint {} (URDF effort limit; <= 0 disables)",
         [j.effort for j in J]),
    ]:
        for i, j in enumerate(J):
            v.append(_Var(f"{block}[{i+1}]", L.vr(block, i), "parameter", "fixed", desc.format(j.name), unit,
                          vals[i], "exact"))
    v.append(_Var("coulomb_velocity_scale", L.vr_coulomb_vscale, "parameter", "fixed",
                  "velocity scale v_s of the smooth Coulomb friction tanh(qd/v_s)", "rad/s",
                  DEFAULT_COULOMB_VSCALE, "exact"))
    for k, axis in enumerate("xyz"):
        v.append(_Var(f"gravity[{k+1}]", L.vr_gravity + k, "parameter", "fixed",
                      f"gravity acceleration, base-frame {axis} component", "m/s2", DEFAULT_GRAVITY[k], "exact"))
    v.append(_Var("payload_mass", L.vr_payload_mass, "parameter", "fixed",
                  "point mass carried by the last link from payload_t_attach on (0: none)", "kg", 0.0, "exact"))
    for k, axis in enumerate("xyz"):
        v.append(_Var(f"payload_offset[{k+1}]", L.vr_payload_offset + k, "parameter", "fixed",
                      f"payload position in the last link's frame, {axis}", "m", 0.0, "exact"))
    v.append(_Var("payload_t_attach", L.vr_payload_t_attach, "parameter", "fixed",
                  "time from which the payload acts (the first step starting at t >= it)", "s", 0.0, "exact"))
    v.append(_Var("enforce_limits", L.vr_enforce_limits, "parameter", "fixed",
                  "1: after every step clip qd to the URDF speed limits and stop a joint at its position "
                  "limits (q on the limit, outward qd = 0); 0: no limits", None, 0.0, "exact"))
    v.append(_Var("n_substeps", L.vr_n_substeps, "parameter", "fixed",
                  "classical RK4 sub-steps per doStep (>= 1)", None, DEFAULT_SUBSTEPS, "exact", integer=True))
    return v


#: Units: name -> SI base-unit exponents (``<BaseUnit>``, so that masters comparing units, e.g.
#: OMSimulator, accept the connections to the controller FMU, which declares the same).
UNITS: dict[str, dict[str, int]] = {
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "kg.m2": {"kg": 1, "m": 2},
    "m/s2": {"m": 1, "s": -2},
    "s": {"s": 1},
    "kg": {"kg": 1},
    "m": {"m": 1},
}

#: C sources of the arm FMU (under ``fmu/arm``; ``arm_params.h`` is generated), as the FMUs carry them
#: under ``sources/``.
ARM_SOURCES = {"2.0": ("arm_fmi2.c", "arm_core.c", "arm_dynamics.c"),
               "3.0": ("arm_fmi3.c", "arm_core.c", "arm_dynamics.c")}
ARM_HEADERS = {"2.0": ("arm_core.h", "arm_dynamics.h", "arm_params.h"),
               "3.0": ("arm_core.h", "arm_dynamics.h", "arm_params.h", "arm_fmi3_unsupported.inc")}
#: Suffix of the model identifier of each FMI 3.0 variant (arrays, or scalars with ``--scalars``).
FMI3_SUFFIX = "_fmi3"
FMI3_SCALARS_SUFFIX = "_fmi3_scalars"


def _esc(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace('"', "&quot;")


def scalar_name(name: str) -> str:
    """The name of an FMI 2.0 element variable in the FMI 3.0 scalars variant: ``q[2]`` -> ``q_2``."""
    return name.replace("[", "_").replace("]", "")


def units_xml() -> str:
    """The ``<Unit>`` elements (each with its ``<BaseUnit>``), same text in FMI 2.0 and 3.0."""
    return "\n".join(f'    <Unit name="{u}"><BaseUnit {" ".join(f"{k}={chr(34)}{e}{chr(34)}" for k, e in x.items())}/>'
                     f"</Unit>" for u, x in UNITS.items())


def model_description_xml(chain: ArmChain, model_identifier: str, fmi_version: str = "2.0", *,
                          scalars: bool = False) -> str:
    """Text of the co-simulation ``modelDescription.xml`` (FMI ``"2.0"`` or ``"3.0"``) for ``chain``.

    Both versions have the same variables and value references; FMI 3.0 adds the
    independent variable ``time`` (value reference ``ArmLayout.vr_n_substeps + 1``).
    FMI 3.0 declares each block of per-joint values as one array, or with ``scalars`` every
    element as its own scalar named ``q_1`` ... (value reference as in FMI 2.0), for masters
    without FMI 3.0 arrays.
    """
    if fmi_version not in ("2.0", "3.0"):
        raise FmuError(f"fmi_version must be '2.0' or '3.0', got {fmi_version!r}")
    if scalars and fmi_version != "3.0":
        raise FmuError("the scalars variant is an FMI 3.0 one (FMI 2.0 has scalar variables only)")
    n = chain.n
    variables = _variables(chain)
    base_id = model_identifier.removesuffix(FMI3_SCALARS_SUFFIX).removesuffix(FMI3_SUFFIX)
    guid = model_guid(chain, base_id)
    joints = ", ".join(j.name for j in chain.joints)
    model_desc = (f"Rigid-body serial-chain dynamics of {_esc(chain.robot_name)} ({n} joints: {joints}) from "
                  f"{chain.urdf_path.name}; RNEA bias + CRBA mass matrix + Cholesky, viscous/Coulomb friction and "
                  f"armature, classical RK4 with n_substeps per doStep")
    units = units_xml()
    tau_vrs = [x.vr for x in variables if x.causality == "input"]

    def deps_of(x: _Var) -> list[int]:
        block = x.name.split("[")[0]
        if block in ("q", "qd"):
            return []  # no direct feedthrough: the state only
        if block == "qdd":
            return tau_vrs
        return [tau_vrs[int(x.name.split("[")[1][:-1]) - 1]]

    outputs = [x for x in variables if x.causality == "output"]
    by_name = {x.name: x for x in variables}

    def init_deps_of(x: _Var) -> list[str] | None:
        """The knowns an output depends on in Initialization Mode (None: all of them). q and qd
        follow q0 and qd0 there, not the torque: so a master sees no algebraic loop through the
        controller when it initializes the closed loop (OMSimulator solves one otherwise)."""
        block, index = x.name.split("[")
        if block in ("q", "qd"):
            return [f"{block}0[{index}"]
        if block == "tau_applied":
            return [f"tau[{index}", f"effort_limit[{index}"]
        return None

    lines = []
    if fmi_version == "2.0":
        index = {x.name: k + 1 for k, x in enumerate(variables)}
        vr_index = {x.vr: index[x.name] for x in variables if not x.integer}
        for x in variables:
            attrs = (f'name="{x.name}" valueReference="{x.vr}" causality="{x.causality}" '
                     f'variability="{x.variability}"' + (f' initial="{x.initial}"' if x.initial else "") +
                     f' description="{_esc(x.description)}"')
            if x.integer:
                inner = f'<Integer start="{int(x.start)}" min="1"/>'
            else:
                inner = "<Real" + (f' unit="{x.unit}"' if x.unit else "") + \
                        (f' start="{float(x.start)!r}"' if x.start is not None else "") + "/>"
            lines.append(f"    <ScalarVariable {attrs}>\n      {inner}\n    </ScalarVariable>")
        out = "\n".join(f'      <Unknown index="{index[x.name]}" dependencies="'
                         f'{" ".join(str(vr_index[d]) for d in deps_of(x))}"/>' for x in outputs)
        init = "\n".join(
            f'      <Unknown index="{index[x.name]}"' +
            ("" if init_deps_of(x) is None else f' dependencies="{" ".join(str(index[d]) for d in init_deps_of(x))}"')
            + "/>" for x in outputs)
        return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="{model_identifier}"
  guid="{guid}"
  description="{model_desc}"
  generationTool="smcspo-cosim fmu/arm_model.py"
  variableNamingConvention="structured"
  numberOfEventIndicators="0">
  <CoSimulation
    modelIdentifier="{model_identifier}"
    canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"
    canNotUseMemoryManagementFunctions="true">
    <SourceFiles>
{chr(10).join(f'      <File name="{f}"/>' for f in ARM_SOURCES["2.0"])}
    </SourceFiles>
  </CoSimulation>
  <UnitDefinitions>
{units}
  </UnitDefinitions>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.002"/>
  <ModelVariables>
{chr(10).join(lines)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{out}
    </Outputs>
    <InitialUnknowns>
{init}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""
    # FMI 3.0: each block of per-joint variables (and gravity) is one Float64 array whose value
    # reference is that of its first element; ``q[j]`` of FMI 2.0 is element j of the array ``q``.
    vr_time = ArmLayout(n).vr_n_substeps + 1
    lines.append(f'    <Float64 name="time" valueReference="{vr_time}" causality="independent" '
                 f'variability="continuous" unit="s" description="simulation time"/>')
    if scalars:
        tau_of = {x.name.split("[")[1]: x.vr for x in variables if x.causality == "input"}
        out_lines, init_lines = [], []
        for x in variables:
            attrs = (f'name="{scalar_name(x.name)}" valueReference="{x.vr}" causality="{x.causality}" '
                     f'variability="{x.variability}"' + (f' initial="{x.initial}"' if x.initial else "") +
                     f' description="{_esc(x.description)}"')
            if x.integer:
                lines.append(f'    <Int32 {attrs} start="{int(x.start)}" min="1"/>')
                continue
            lines.append(f"    <Float64 {attrs}" + (f' unit="{x.unit}"' if x.unit else "") +
                         (f' start="{float(x.start)!r}"' if x.start is not None else "") + "/>")
            if x.causality == "output":
                block, index = x.name.split("[")
                deps = ("" if block in ("q", "qd") else " ".join(str(v) for v in tau_of.values()) if block == "qdd"
                        else str(tau_of[index]))
                out_lines.append(f'    <Output valueReference="{x.vr}" dependencies="{deps}"/>')
                ideps = init_deps_of(x)
                init_lines.append(f'    <InitialUnknown valueReference="{x.vr}"' + (
                    "" if ideps is None else f' dependencies="{" ".join(str(by_name[d].vr) for d in ideps)}"') + "/>")
        out, init = "\n".join(out_lines), "\n".join(init_lines)
    else:
        blocks: dict[str, list[_Var]] = {}
        for x in variables:
            blocks.setdefault(x.name.split("[")[0], []).append(x)
        first = chain.joints[0].name
        for block, xs in blocks.items():
            x = xs[0]
            array = "[" in x.name
            desc = ("gravity acceleration in the base frame (x, y, z)" if block == "gravity" else
                    "payload position in the last link's frame (x, y, z)" if block == "payload_offset" else
                    x.description.replace(f"joint {first}", "each joint") if array else x.description)
            attrs = (f'name="{block}" valueReference="{x.vr}" causality="{x.causality}" '
                     f'variability="{x.variability}"' +
                     (f' initial="{x.initial}"' if x.initial else "") + f' description="{_esc(desc)}"')
            if x.integer:
                lines.append(f'    <Int32 {attrs} start="{int(x.start)}" min="1"/>')
                continue
            start = " ".join(repr(float(y.start)) for y in xs) if x.start is not None else None
            head = (f"    <Float64 {attrs}" + (f' unit="{x.unit}"' if x.unit else "") +
                    (f' start="{start}"' if start is not None else ""))
            lines.append(head + (f'>\n      <Dimension start="{len(xs)}"/>\n    </Float64>' if array else "/>"))
        tau0 = blocks["tau"][0].vr
        out_blocks = [b for b, xs in blocks.items() if xs[0].causality == "output"]
        out = "\n".join(f'    <Output valueReference="{blocks[b][0].vr}" dependencies="'
                         f'{"" if b in ("q", "qd") else tau0}"/>' for b in out_blocks)
        def init_deps3(b: str) -> str:
            ideps = init_deps_of(blocks[b][0])
            if ideps is None:
                return ""
            return f' dependencies="{" ".join(str(blocks[d.split("[")[0]][0].vr) for d in ideps)}"'

        init = "\n".join(f'    <InitialUnknown valueReference="{blocks[b][0].vr}"{init_deps3(b)}/>'
                         for b in out_blocks)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="3.0"
  modelName="{model_identifier}"
  instantiationToken="{guid}"
  description="{model_desc}{'; every element a scalar variable (q_1, ...)' if scalars else ''}"
  generationTool="smcspo-cosim fmu/arm_model.py"
  variableNamingConvention="structured">
  <CoSimulation
    modelIdentifier="{model_identifier}"
    canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUState="true"
    canSerializeFMUState="true"
    hasEventMode="false"
    providesIntermediateUpdate="false"/>
  <UnitDefinitions>
{units}
  </UnitDefinitions>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.002"/>
  <ModelVariables>
{chr(10).join(lines)}
  </ModelVariables>
  <ModelStructure>
{out}
{init}
  </ModelStructure>
</fmiModelDescription>
"""


def _write_if_changed(path: Path, text: str) -> None:
    if not path.is_file() or path.read_text() != text:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)  # atomic: concurrent builds never read a half-written file


def build_description_xml(model_identifier: str, sources, definitions: dict[str, str] | None = None) -> str:
    """Text of ``sources/buildDescription.xml`` (FMI 3.0 source FMU): one C99 source-file set."""
    defs = "".join(f'\n      <PreprocessorDefinition name="{k}" value="{v}"/>' for k, v in (definitions or {}).items())
    files = "".join(f'\n      <SourceFile name="{f}"/>' for f in sources)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiBuildDescription fmiVersion="3.0">
  <BuildConfiguration modelIdentifier="{model_identifier}">
    <SourceFileSet language="C99">{files}{defs}
    </SourceFileSet>
  </BuildConfiguration>
</fmiBuildDescription>
"""


def generate_arm_sources(chain: ArmChain, model_identifier: str, out_dir: str | Path) -> Path:
    """Write ``arm_params.h``, ``modelDescription.xml`` (FMI 2.0, ``model_identifier``),
    ``modelDescription3.xml`` (FMI 3.0, ``<model_identifier>_fmi3``, arrays),
    ``modelDescription3s.xml`` (FMI 3.0, ``<model_identifier>_fmi3_scalars``) and the FMI 3.0
    ``buildDescription3.xml`` / ``buildDescription3s.xml`` into ``out_dir``; return it."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    id3, id3s = f"{model_identifier}{FMI3_SUFFIX}", f"{model_identifier}{FMI3_SCALARS_SUFFIX}"
    _write_if_changed(out_dir / "arm_params.h", params_header(chain, model_identifier))
    _write_if_changed(out_dir / "modelDescription.xml", model_description_xml(chain, model_identifier, "2.0"))
    _write_if_changed(out_dir / "modelDescription3.xml", model_description_xml(chain, id3, "3.0"))
    _write_if_changed(out_dir / "modelDescription3s.xml", model_description_xml(chain, id3s, "3.0", scalars=True))
    _write_if_changed(out_dir / "buildDescription3.xml", build_description_xml(id3, ARM_SOURCES["3.0"]))
    _write_if_changed(out_dir / "buildDescription3s.xml",
                      build_description_xml(id3s, ARM_SOURCES["3.0"], {"ARM_FMI3_SCALARS": "1"}))
    return out_dir
