"""The controller FMU's variables and its ``modelDescription.xml`` (FMI 2.0).

The value references and start values come from the C header
``fmu/smcspo_controller/sources/smcspo_vr.h`` (the single source of truth the
C code compiles against); names, units and descriptions are declared here in
:data:`VARIABLES`. :func:`model_description_xml` writes the FMI 2.0
co-simulation model description from both. Pure: no fmpy, no build.

Naming: per-joint variables are structured arrays ``q[1]`` ... ``q[7]``
(``variableNamingConvention="structured"``), joint ``j`` being the plant's
``j``-th movable joint from the base (docs/conventions.md).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

from smcspo.common.errors import FmuError
from smcspo.fmu.model_xml import unit_lines

REPO_ROOT = Path(__file__).resolve().parents[1]
#: The C sources of the controller FMU.
CONTROLLER_SOURCE_DIR = REPO_ROOT / "fmu" / "smcspo_controller"
#: The header with the value references and start values.
VR_HEADER = CONTROLLER_SOURCE_DIR / "sources" / "smcspo_vr.h"
#: Model identifier (library and ``.fmu`` name).
MODEL_IDENTIFIER = "smcspo_controller"
#: Fixed maximum number of joints compiled into the FMU (``n_joints`` <= this).
MAX_JOINTS = 7
#: Model identifier of the FMI 3.0 variant (the same controller, array variables).
MODEL_IDENTIFIER_FMI3 = "smcspo_controller_fmi3"
#: Model identifier of the FMI 3.0 variant with scalar variables ``q_1`` ... (``--fmi3 --scalars``).
MODEL_IDENTIFIER_FMI3_SCALARS = "smcspo_controller_fmi3_scalars"
#: C sources listed in ``<SourceFiles>`` (under ``sources/`` in the FMU).
SOURCE_FILES = ("fmi2_smcspo.c", "smcspo_core.c")
HEADER_FILES = ("smcspo_core.h", "smcspo_vr.h")
#: The FMI 3.0 variant adds these (a layer over the FMI 2.0 wrapper).
SOURCE_FILES_FMI3 = ("fmi3_smcspo.c",)
HEADER_FILES_FMI3 = ("fmi3_common.inc", "fmi3_unsupported.inc")
#: Value reference of the FMI 3.0 independent variable ``time`` (VR_TIME3 in fmi3_smcspo.c).
VR_TIME3 = 9000

#: Integer parameters with coded values: variable name -> ((item name, description), ...), codes 1, 2, ...
#: They are FMI Integers (not Enumerations) so that masters without Enumeration support
#: (libcosim, ecos) can set them; the codes are in each variable's description.
CODES: dict[str, tuple[tuple[str, str], ...]] = {
    "cost_function": (
        ("es", "error square (46): J = g^2"),
        ("ie", "integrated error: mean of |g| over the window (trapezoid)"),
        ("ise", "integrated squared error: mean of g^2 over the window"),
        ("tise", "time-weighted ISE (47): mean of t g^2 over the window, t since the start"),
    ),
    "cost_unit": (
        ("rad", "g in rad, rad/s"),
        ("deg", "g scaled by 180/pi (deg, deg/s) before squaring"),
    ),
    "omega_unit": (
        ("rad_per_sample", "omega in rad per sample"),
        ("hz", "omega in Hz, converted as 2 pi f dt rad/sample"),
    ),
    "es_mode": (
        ("per_joint", "one ES loop and one lambda_d per joint"),
        ("shared", "one ES loop and one lambda_d for all joints"),
    ),
    "es_update": (
        ("sample", "the paper's ES (24)-(26), one update per sample"),
        ("cycle", "one ES step per pair of cycles of a periodic task (cycle_samples, cycle_offset)"),
    ),
}


def code_of(variable: str, item: str) -> int:
    """The Integer code of ``item`` for the coded parameter ``variable`` (e.g. ``es_mode``, ``shared`` -> 2)."""
    items = [name for name, _ in CODES[variable]]
    if item not in items:
        raise FmuError(f"{variable} = {item!r}: not one of {', '.join(items)}")
    return items.index(item) + 1


def codes_text(variable: str) -> str:
    """``"1 = es, 2 = ie, ..."`` for a coded parameter."""
    return ", ".join(f"{i} = {name}" for i, (name, _) in enumerate(CODES[variable], start=1))


#: Units: name -> base-unit exponents (FMI 2.0 <BaseUnit>).
UNITS: dict[str, dict[str, int]] = {
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "kg.m2": {"kg": 1, "m": 2},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "s": {"s": 1},
    "1/s": {"s": -1},
}

#: Real types: name -> (quantity, unit).
REAL_TYPES: dict[str, tuple[str, str]] = {
    "Angle": ("Angle", "rad"),
    "AngularVelocity": ("AngularVelocity", "rad/s"),
    "AngularAcceleration": ("AngularAcceleration", "rad/s2"),
    "Torque": ("Torque", "N.m"),
    "MomentOfInertia": ("MomentOfInertia", "kg.m2"),
    "RotationalDampingConstant": ("RotationalDampingConstant", "N.m.s/rad"),
    "Time": ("Time", "s"),
    "Rate": ("Rate", "1/s"),
}


@dataclass(frozen=True)
class Var:
    """One FMU variable (or one per joint when ``per_joint``).

    ``macro`` is the ``VR_*`` name in ``smcspo_vr.h``; ``start`` a literal or
    the name of an ``SMCSPO_START_*`` macro; ``kind`` the FMI 2.0 type
    ("Real", "Integer", "Boolean" or an enumeration type name).
    """

    name: str
    macro: str
    kind: str
    causality: str
    description: str
    per_joint: bool = False
    declared_type: str | None = None
    start: str | None = None
    min: str | None = None
    max: str | None = None


def _p(name, macro, kind, description, **kw) -> Var:
    return Var(name, macro, kind, "parameter", description, **kw)


#: All variables, in modelDescription order.
VARIABLES: tuple[Var, ...] = (
    # --- inputs, per joint
    Var("q", "VR_Q", "Real", "input", "measured position x1 = q(t_k) of joint {j}",
        per_joint=True, declared_type="Angle", start="0"),
    Var("qd", "VR_QD", "Real", "input",
        "measured velocity x2 = qd(t_k) of joint {j}; used only by the ES cost (xtilde2 = xhat2 - qd)",
        per_joint=True, declared_type="AngularVelocity", start="0"),
    Var("q_ref", "VR_Q_REF", "Real", "input", "desired position x_d of joint {j}",
        per_joint=True, declared_type="Angle", start="0"),
    Var("qd_ref", "VR_QD_REF", "Real", "input", "desired velocity x_d' of joint {j}",
        per_joint=True, declared_type="AngularVelocity", start="0"),
    Var("qdd_ref", "VR_QDD_REF", "Real", "input", "desired acceleration x_d'' of joint {j}",
        per_joint=True, declared_type="AngularAcceleration", start="0"),
    # --- outputs, per joint
    Var("tau", "VR_TAU", "Real", "output",
        "torque of joint {j} to apply over [t_k, t_k + dt], clipped to +-tau_max (connect to the plant)",
        per_joint=True, declared_type="Torque"),
    Var("tau_cmd", "VR_TAU_CMD", "Real", "output", "torque of joint {j} before clipping, (5)-(6)",
        per_joint=True, declared_type="Torque"),
    Var("saturated", "VR_SATURATED", "Boolean", "output", "true when tau of joint {j} was clipped (tau != tau_cmd)",
        per_joint=True),
    Var("lambda_d", "VR_LAMBDA_D", "Real", "output",
        "SMCSPO gain lambda_d(k) of joint {j} used at this step (23): observer and surface poles at -lambda_d",
        per_joint=True, declared_type="Rate"),
    Var("lambda_hat", "VR_LAMBDA_HAT", "Real", "output",
        "extremum-seeking estimate lambda_hat(k) of joint {j} (lambda_d without the dither), (25)",
        per_joint=True, declared_type="Rate"),
    Var("cost", "VR_COST_J", "Real", "output",
        "ES cost J(k) of joint {j}, (46)/(47) and Table II, from g = w1 ehat' + w2 ehat + w3 xtilde2 "
        "in the unit chosen by cost_unit (shared ES: the shared cost, on every joint)", per_joint=True),
    Var("cost_hp", "VR_COST_HP", "Real", "output",
        "high-passed cost eta(k) = J(k) - (1 + h) zeta(k) that ES demodulates, (24)-(25) "
        "(shared mode: the shared loop's)",
        per_joint=True),
    Var("xhat1", "VR_XHAT1", "Real", "output", "observer position estimate xhat1 of joint {j} used at this step, (9)",
        per_joint=True, declared_type="Angle"),
    Var("xhat2", "VR_XHAT2", "Real", "output", "observer velocity estimate xhat2 of joint {j} used at this step, (10)",
        per_joint=True, declared_type="AngularVelocity"),
    Var("xhat3", "VR_XHAT3", "Real", "output",
        "observer state xhat3 of joint {j} used at this step, (11) (unit rad/s^1.5)", per_joint=True),
    Var("psi_hat", "VR_PSI_HAT", "Real", "output",
        "estimated perturbation psi_hat = alpha3 (alpha3 xhat2 - xhat3) of joint {j}, (12)",
        per_joint=True, declared_type="AngularAcceleration"),
    Var("s_hat", "VR_S_HAT", "Real", "output", "estimated sliding surface s_hat of joint {j}, (17)/(28)",
        per_joint=True, declared_type="AngularVelocity"),
    # --- parameters, scalar
    _p("n_joints", "VR_N_JOINTS", "Integer",
       f"number of joints used, 1..{MAX_JOINTS}; variables of joints beyond it are ignored (outputs 0)",
       start=str(MAX_JOINTS), min="1", max=str(MAX_JOINTS)),
    _p("dt", "VR_DT", "Real",
       "sampling period of the controller; the communication step size must equal it",
       declared_type="Time", start="SMCSPO_START_DT"),
    _p("es_enabled", "VR_ES_ENABLED", "Boolean",
       "extremum seeking on; off: lambda_d stays at lambda_d_ini", start="SMCSPO_START_ES_ENABLED"),
    _p("es_mode", "VR_ES_MODE", "Integer", "per_joint: one lambda_d per joint; shared: one for all joints",
       start="1", min="1", max="2"),
    _p("shared_cost_joint", "VR_SHARED_COST_JOINT", "Integer",
       "shared ES mode: 0 = the sum of the joints' costs drives the shared lambda_d, j = joint j's cost",
       start="0", min="0", max=str(MAX_JOINTS)),
    _p("h", "VR_H", "Real", "ES high-pass filter (z - 1)/(z + h), 0 <= h < 1, (24)", start="SMCSPO_START_H"),
    _p("omega", "VR_OMEGA", "Real", "ES modulation frequency, in the unit chosen by omega_unit, (25)-(26)",
       start="SMCSPO_START_OMEGA"),
    _p("omega_unit", "VR_OMEGA_UNIT", "Integer", "unit of omega: rad_per_sample or hz (omega = 2 pi f dt)",
       start="1", min="1", max="2"),
    _p("alpha", "VR_ALPHA", "Real", "ES dither amplitude on lambda_d, (26)", declared_type="Rate",
       start="SMCSPO_START_ALPHA"),
    _p("gamma", "VR_GAMMA", "Real", "ES adaptation gain, (25) (descending the cost)", start="SMCSPO_START_GAMMA"),
    _p("cost_function", "VR_COST", "Integer", "ES cost: es (46), ie, ise or tise (47), Table II",
       start="SMCSPO_START_COST", min="1", max="4"),
    _p("cost_unit", "VR_COST_UNIT", "Integer", "unit of the errors in the cost: rad or deg", start="1", min="1",
       max="2"),
    _p("w1", "VR_W1", "Real", "cost weight of ehat' (estimated velocity error), (46)", start="SMCSPO_START_W1"),
    _p("w2", "VR_W2", "Real", "cost weight of ehat (estimated position error), (46)", start="SMCSPO_START_W2"),
    _p("w3", "VR_W3", "Real", "cost weight of xtilde2 = xhat2 - qd (observer velocity error), (46)",
       start="SMCSPO_START_W3"),
    _p("window_samples", "VR_WINDOW_SAMPLES", "Integer",
       "cost window N in samples (ie, ise, tise: trapezoid mean over [t_k - N dt, t_k])", start="1", min="1"),
    _p("lambda_start", "VR_LAMBDA_START", "Real",
       "start-up gain: lambda_d in force is max(lambda_d, lambda_start (1 - t/t_start)) until t_start, "
       "psi_hat kept continuous across gain changes; 0 = off (the paper's start)", declared_type="Rate",
       start="SMCSPO_START_LAMBDA_START"),
    _p("t_start", "VR_T_START", "Real", "length of the start-up gain schedule", declared_type="Time",
       start="SMCSPO_START_T_START"),
    _p("fade_start", "VR_FADE_START", "Real", "dither fade: the dither amplitude is alpha until fade_start",
       declared_type="Time", start="SMCSPO_START_FADE_START"),
    _p("fade_end", "VR_FADE_END", "Real",
       "dither fade: the amplitude falls linearly to 0 at fade_end, where ES stops; 0 = no fade (the paper)",
       declared_type="Time", start="SMCSPO_START_FADE_END"),
    _p("es_update", "VR_ES_UPDATE", "Integer",
       "ES law: sample (the paper) or cycle (dither +-alpha one cycle each, lambda_hat -= gamma "
       "(C_+ - C_-)/(C_+ + C_-) after each pair of cycles, C the cycle's mean cost)", start="1", min="1", max="2"),
    _p("cycle_samples", "VR_CYCLE_SAMPLES", "Integer",
       "es_update = cycle: samples per cycle of the task (>= 2)", start="0", min="0"),
    _p("cycle_offset", "VR_CYCLE_OFFSET", "Integer",
       "es_update = cycle: first sample of cycle 0 (the start-up hold before it)", start="0", min="0"),
    _p("cycle_target", "VR_CYCLE_TARGET", "Real",
       "es_update = cycle: ES freezes once a cycle's mean cost is below it; 0 = never",
       start="SMCSPO_START_CYCLE_TARGET"),
    _p("cycle_settle", "VR_CYCLE_SETTLE", "Real",
       "es_update = cycle: ES freezes after a pair whose |C_+ - C_-|/(C_+ + C_-) is below it (settled); 0 = never",
       start="SMCSPO_START_CYCLE_SETTLE"),
    _p("cycle_rearm", "VR_CYCLE_REARM", "Real",
       "es_update = cycle: a frozen ES re-arms once a cycle's mean cost exceeds (1 + cycle_rearm) times the cost "
       "it froze at; 0 = never", start="SMCSPO_START_CYCLE_REARM"),
    # --- parameters, per joint
    _p("J", "VR_J", "Real", "decoupled inertia J of joint {j} in the model (4), > 0", per_joint=True,
       declared_type="MomentOfInertia", start="SMCSPO_START_J"),
    _p("B", "VR_B", "Real", "decoupled damping B of joint {j} in the model (4)", per_joint=True,
       declared_type="RotationalDampingConstant", start="SMCSPO_START_B"),
    _p("eps_o", "VR_EPS_O", "Real", "observer boundary layer eps_o of joint {j}, (15), > 0", per_joint=True,
       declared_type="Angle", start="SMCSPO_START_EPS_O"),
    _p("eps_c", "VR_EPS_C", "Real", "sliding-surface boundary layer eps_c of joint {j}, (19), > 0", per_joint=True,
       declared_type="AngularVelocity", start="SMCSPO_START_EPS_C"),
    _p("tau_max", "VR_TAU_MAX", "Real",
       "torque limit of joint {j}: tau is clipped to [-tau_max, tau_max] (start 1e6: effectively none)",
       per_joint=True, declared_type="Torque", start="SMCSPO_START_TAU_MAX"),
    _p("lambda_d_ini", "VR_LAMBDA_D_INI", "Real",
       "initial gain lambda_hat(0) of joint {j} (ES off: the fixed lambda_d)",
       per_joint=True, declared_type="Rate", start="SMCSPO_START_LAMBDA_D_INI"),
    _p("lambda_min", "VR_LAMBDA_MIN", "Real", "ES projection: lower bound of lambda_hat of joint {j}, > alpha",
       per_joint=True, declared_type="Rate", start="SMCSPO_START_LAMBDA_MIN"),
    _p("lambda_max", "VR_LAMBDA_MAX", "Real", "ES projection: upper bound of lambda_hat of joint {j}",
       per_joint=True, declared_type="Rate", start="SMCSPO_START_LAMBDA_MAX"),
)


def read_vr_header(path: Path = VR_HEADER) -> dict[str, str]:
    """The ``#define NAME VALUE`` lines of ``smcspo_vr.h`` as a dict of strings."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise FmuError(f"cannot read the controller FMU's value-reference header {path}: {exc}") from exc
    defs = dict(re.findall(r"^#define\s+(\w+)\s+(\S+)", text, flags=re.M))
    if "SMCSPO_GUID_FORMAT" in defs:
        defs["SMCSPO_GUID_FORMAT"] = re.search(r'#define\s+SMCSPO_GUID_FORMAT\s+"([^"]+)"', text).group(1)
    return defs


def guid(defs: dict[str, str] | None = None) -> str:
    """The GUID the C code expects (``SMCSPO_GUID_FORMAT`` with :data:`MAX_JOINTS`)."""
    defs = defs or read_vr_header()
    fmt = defs["SMCSPO_GUID_FORMAT"]
    return re.sub(r"%0(\d)x", lambda m: format(MAX_JOINTS, f"0{m.group(1)}x"), fmt)


@dataclass(frozen=True)
class ScalarVariable:
    """One scalar variable as it appears in the model description."""

    name: str
    value_reference: int
    kind: str
    causality: str
    description: str
    joint: int | None  # 1-based, or None for scalars
    base: str  # the Var's name


def scalar_variables(defs: dict[str, str] | None = None) -> list[ScalarVariable]:
    """Expand :data:`VARIABLES` into scalar variables with value references."""
    defs = defs or read_vr_header()
    out: list[ScalarVariable] = []
    for v in VARIABLES:
        description = v.description + (f"; Integer code: {codes_text(v.name)}" if v.name in CODES else "")
        if v.macro not in defs:
            raise FmuError(f"{VR_HEADER}: no #define {v.macro} for variable {v.name!r}")
        base = int(defs[v.macro])
        if v.per_joint:
            for j in range(1, MAX_JOINTS + 1):
                out.append(ScalarVariable(f"{v.name}[{j}]", base + j, v.kind, v.causality,
                                          description.format(j=j), j, v.name))
        else:
            out.append(ScalarVariable(v.name, base, v.kind, v.causality, description, None, v.name))
    vrs = [(s.value_reference, s.kind in ("Real",), s.kind) for s in out]
    if len({(vr, k) for vr, _, k in vrs}) != len(vrs):
        raise FmuError("controller FMU: duplicate value references in smcspo_vr.h")
    return out


def _start_literal(v: Var, defs: dict[str, str]) -> str | None:
    if v.start is None:
        return None
    s = defs.get(v.start, v.start).rstrip("f")
    if v.kind == "Boolean":
        return "true" if s in ("1", "true") else "false"
    return s


#: What the model description of every variant says of the controller (FMI 2.0 and 3.0; XML-escaped).
_DESCRIPTION = ("SMCSPO (sliding mode control with sliding perturbation observer) joint-space controller "
                "whose gain lambda_d is tuned online by extremum seeking; sampled-data, period dt; "
                f"up to {MAX_JOINTS} joints (n_joints)")
_AUTHOR = '  author="smcspo-cosim" version="1.0" generationTool="smcspo-cosim fmu/controller_model.py"'


def _definitions_xml(defs: dict[str, str], real_type: str) -> list[str]:
    """The unit and type definitions, log categories and default experiment every variant's model
    description has, as lines; ``real_type`` spells one Real type of :data:`REAL_TYPES` (a format with
    ``name``, ``quantity``, ``unit``) in the FMI version's syntax."""
    lines = ["  <UnitDefinitions>", *unit_lines(UNITS), "  </UnitDefinitions>", "  <TypeDefinitions>"]
    for name, (quantity, unit) in REAL_TYPES.items():
        lines.append(real_type.format(name=name, quantity=quantity, unit=escape(unit)))
    return lines + [
        "  </TypeDefinitions>",
        "  <LogCategories>",
        '    <Category name="logStatusError" description="errors: bad parameters, wrong step size or call order"/>',
        '    <Category name="logAll" description="everything"/>',
        "  </LogCategories>",
        f'  <DefaultExperiment startTime="0" stepSize="{defs["SMCSPO_START_DT"]}"/>',
    ]


def model_description_xml(defs: dict[str, str] | None = None) -> str:
    """The FMI 2.0 co-simulation ``modelDescription.xml`` of the controller FMU."""
    defs = defs or read_vr_header()
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<fmiModelDescription fmiVersion="2.0" modelName="smcspo_controller"',
        f'  guid="{guid(defs)}"',
        f'  description="{_DESCRIPTION}."',
        _AUTHOR,
        '  variableNamingConvention="structured" numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" needsExecutionTool="false"',
        '    canHandleVariableCommunicationStepSize="false" canInterpolateInputs="false"',
        '    maxOutputDerivativeOrder="0" canRunAsynchronuously="false"',
        '    canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="false"',
        '    canGetAndSetFMUstate="true" canSerializeFMUstate="true" providesDirectionalDerivative="false">',
        "    <SourceFiles>",
        *[f'      <File name="{f}"/>' for f in SOURCE_FILES],
        "    </SourceFiles>",
        "  </CoSimulation>",
        *_definitions_xml(defs, '    <SimpleType name="{name}"><Real quantity="{quantity}" unit="{unit}"/>'
                                '</SimpleType>'),
        "  <ModelVariables>",
    ]
    by_name = {v.name: v for v in VARIABLES}
    outputs: list[int] = []
    for index, sv in enumerate(scalar_variables(defs), start=1):
        v = by_name[sv.base]
        attrs = [f'name="{sv.name}"', f'valueReference="{sv.value_reference}"',
                 f'description="{escape(sv.description)}"', f'causality="{sv.causality}"']
        if sv.causality == "parameter":
            attrs += ['variability="fixed"', 'initial="exact"']
        elif sv.causality == "input":  # sampled at t_k; continuous so any plant output connects
            attrs += ['variability="continuous"']
        else:
            attrs += ['variability="discrete"', 'initial="calculated"']
            outputs.append(index)
        start = _start_literal(v, defs) if sv.causality != "output" else None
        elem_attrs = []
        elem = v.kind
        if v.declared_type:
            elem_attrs.append(f'declaredType="{v.declared_type}"')
            elem_attrs.append(f'unit="{escape(REAL_TYPES[v.declared_type][1])}"')
        if v.min is not None:
            elem_attrs.append(f'min="{v.min}"')
        if v.max is not None:
            elem_attrs.append(f'max="{v.max}"')
        if start is not None:
            elem_attrs.append(f'start="{start}"')
        lines.append(f"    <!-- {index} -->")
        lines.append(f'    <ScalarVariable {" ".join(attrs)}>')
        lines.append(f'      <{elem} {" ".join(elem_attrs)}/>'.replace("  />", "/>").replace(" />", "/>"))
        lines.append("    </ScalarVariable>")
    lines += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    # Outputs depend on all inputs (no 'dependencies' attribute): reading an output
    # after setting an input takes the sample of the current step (direct feedthrough).
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines += ["    </Outputs>", "    <InitialUnknowns>"]
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


_FMI3_TYPE = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}


def _fmi3_variability(v: Var) -> list[str]:
    if v.causality == "parameter":
        return ['variability="fixed"', 'initial="exact"']
    if v.causality == "input":
        return ['variability="continuous"' if v.kind == "Real" else 'variability="discrete"']
    return ['variability="discrete"', 'initial="calculated"']


def _fmi3_type_attrs(v: Var) -> list[str]:
    out = [f'declaredType="{v.declared_type}"'] if v.declared_type else []
    if v.min is not None:
        out.append(f'min="{v.min}"')
    if v.max is not None:
        out.append(f'max="{v.max}"')
    return out


def fmi3_scalar_name(name: str) -> str:
    """The FMI 3.0 scalars variant's name of an FMI 2.0 variable: ``q[2]`` -> ``q_2``."""
    return name.replace("[", "_").replace("]", "")


def build_description_xml(scalars: bool = False) -> str:
    """``sources/buildDescription.xml`` of the FMI 3.0 controller (its C sources and definitions)."""
    ident = MODEL_IDENTIFIER_FMI3_SCALARS if scalars else MODEL_IDENTIFIER_FMI3
    files = "".join(f'\n      <SourceFile name="{f}"/>' for f in SOURCE_FILES_FMI3 + SOURCE_FILES)
    define = '\n      <PreprocessorDefinition name="SMCSPO_FMI3_SCALARS" value="1"/>' if scalars else ""
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier="{ident}">\n    <SourceFileSet language="C99">{files}{define}\n'
            f'    </SourceFileSet>\n  </BuildConfiguration>\n</fmiBuildDescription>\n')


def model_description_xml_fmi3(defs: dict[str, str] | None = None, *, scalars: bool = False) -> str:
    """The FMI 3.0 co-simulation ``modelDescription.xml``: each per-joint variable is one array.

    ``q`` is a Float64 array of :data:`MAX_JOINTS` elements with the value
    reference of its block (``VR_Q``); element ``j`` is the FMI 2.0 variable
    ``q[j]``. Scalars, units, start values and descriptions as in FMI 2.0.
    With ``scalars`` every element is its own scalar variable ``q_j`` with the
    FMI 2.0 value reference (:data:`MODEL_IDENTIFIER_FMI3_SCALARS`), for masters
    without FMI 3.0 arrays.
    """
    defs = defs or read_vr_header()
    ident = MODEL_IDENTIFIER_FMI3_SCALARS if scalars else MODEL_IDENTIFIER_FMI3
    shape = "every per-joint value a scalar variable (q_1 ...)" if scalars else \
        f"per-joint variables are arrays of {MAX_JOINTS}"
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="3.0" modelName="{ident}"',
        f'  instantiationToken="{guid(defs)}"',
        f'  description="{_DESCRIPTION}; {shape}."',
        _AUTHOR,
        '  variableNamingConvention="structured">',
        f'  <CoSimulation modelIdentifier="{ident}" needsExecutionTool="false"',
        '    canHandleVariableCommunicationStepSize="false" canGetAndSetFMUState="true" canSerializeFMUState="true"',
        '    providesDirectionalDerivative="false" providesAdjointDerivatives="false" hasEventMode="false"',
        '    providesIntermediateUpdate="false" canReturnEarlyAfterIntermediateUpdate="false"/>',
        *_definitions_xml(defs, '    <Float64Type name="{name}" quantity="{quantity}" unit="{unit}"/>'),
        "  <ModelVariables>",
        f'    <Float64 name="time" valueReference="{VR_TIME3}" causality="independent" variability="continuous" '
        'description="simulation time" declaredType="Time"/>',
    ]
    outputs: list[int] = []
    if scalars:
        by_name = {v.name: v for v in VARIABLES}
        for sv in scalar_variables(defs):
            v = by_name[sv.base]
            attrs = [f'name="{fmi3_scalar_name(sv.name)}"', f'valueReference="{sv.value_reference}"',
                     f'description="{escape(sv.description)}"', f'causality="{sv.causality}"']
            attrs += _fmi3_variability(v)
            if v.causality == "output":
                outputs.append(sv.value_reference)
            attrs += _fmi3_type_attrs(v)
            start = _start_literal(v, defs) if v.causality != "output" else None
            if start is not None:
                attrs.append(f'start="{start}"')
            lines.append(f'    <{_FMI3_TYPE[v.kind]} {" ".join(attrs)}/>')
    for v in () if scalars else VARIABLES:
        vr = int(defs[v.macro])
        description = v.description + (f"; Integer code: {codes_text(v.name)}" if v.name in CODES else "")
        description = description.replace(" of joint {j}", " per joint").replace("joint {j}", "each joint")
        attrs = [f'name="{v.name}"', f'valueReference="{vr}"', f'description="{escape(description)}"',
                 f'causality="{v.causality}"']
        attrs += _fmi3_variability(v)
        if v.causality == "output":
            outputs.append(vr)
        attrs += _fmi3_type_attrs(v)
        start = _start_literal(v, defs) if v.causality != "output" else None
        if start is not None:
            attrs.append(f'start="{" ".join([start] * MAX_JOINTS) if v.per_joint else start}"')
        elem = _FMI3_TYPE[v.kind]
        if v.per_joint:
            lines.append(f'    <{elem} {" ".join(attrs)}>')
            lines.append(f'      <Dimension start="{MAX_JOINTS}"/>')
            lines.append(f"    </{elem}>")
        else:
            lines.append(f'    <{elem} {" ".join(attrs)}/>')
    lines += ["  </ModelVariables>", "  <ModelStructure>"]
    lines += [f'    <Output valueReference="{vr}"/>' for vr in outputs]
    lines += [f'    <InitialUnknown valueReference="{vr}"/>' for vr in outputs]
    lines += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


def write_model_description(path: str | Path, fmi_version: str = "2.0", *, scalars: bool = False) -> Path:
    """Write the model description (FMI ``"2.0"`` or ``"3.0"``, with ``scalars`` the FMI 3.0 scalars
    variant) to ``path`` (only if it changed); return the path."""
    path = Path(path)
    if fmi_version not in ("2.0", "3.0"):
        raise FmuError(f"fmi_version must be '2.0' or '3.0', got {fmi_version!r}")
    text = (model_description_xml() if fmi_version == "2.0" else
            model_description_xml_fmi3(scalars=scalars))
    _write_text(path, text)
    return path


def write_build_description(path: str | Path, *, scalars: bool = False) -> Path:
    """Write the FMI 3.0 ``buildDescription.xml`` to ``path`` (only if it changed); return the path."""
    path = Path(path)
    _write_text(path, build_description_xml(scalars))
    return path


def _write_text(path: Path, text: str) -> None:
    if not path.is_file() or path.read_text() != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def readme_variable_table(defs: dict[str, str] | None = None) -> str:
    """The variable table of ``fmu/smcspo_controller/README.md`` (one row per variable of
    :data:`VARIABLES`, ``[j]`` for the per-joint ones); regenerate it with
    ``python -m smcspo.fmu.controller_model``."""
    defs = defs or read_vr_header()
    rows = ["| variable | causality | type | unit | start | meaning |", "|---|---|---|---|---|---|"]
    for v in VARIABLES:
        unit = REAL_TYPES[v.declared_type][1] if v.declared_type else ""
        start = _start_literal(v, defs) if v.causality != "output" else ""
        text = v.description + (f"; code {codes_text(v.name)}" if v.name in CODES else "")
        name = f"{v.name}[j]" if v.per_joint else v.name
        cell = text.format(j="j").replace("|", "\\|")  # a pipe inside a cell would split it
        rows.append(f"| `{name}` | {v.causality} | {v.kind} | {unit} | {start or ''} | {cell} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":  # python -m smcspo.fmu.controller_model: print the README's variable table
    print(readme_variable_table(), end="")
