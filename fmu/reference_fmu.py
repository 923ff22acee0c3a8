"""The joint-reference FMU: hold, cubic move, hold (``fmu/reference``), as a third FMU of the loop.

Any FMI master can then run the closed loop plant FMU + controller FMU +
reference FMU with no code of ours (an SSP package, :mod:`fmu.ssp`, wires the
three). Its outputs ``q_ref[j]``, ``qd_ref[j]``, ``qdd_ref[j]`` are
:class:`controller.trajectory.CubicTrajectory` at the FMU's time (the same
float64 operations); parameters ``q_start[j]``, ``q_goal[j]`` (rad),
``t_hold``, ``t_move`` (s). A hold is ``q_goal = q_start``. Up to
:data:`MAX_JOINTS` joints; unused joints output 0.
"""

from __future__ import annotations

from pathlib import Path

from smcspo.common.buildcache import REPO_ROOT
from smcspo.fmu.model_xml import fmi2_model_structure_xml, units_to_variables_xml

#: The C sources of the reference FMU.
REFERENCE_SOURCE_DIR = REPO_ROOT / "fmu" / "reference"
MODEL_IDENTIFIER = "smcspo_reference"
MAX_JOINTS = 7
#: Must equal REF_GUID in reference.c.
GUID = "{9b1f6a40-3c2e-4d57-8e0a-5f2b7c1d0e07}"
VR = {"t_hold": 1, "t_move": 2, "q_start": 100, "q_goal": 200, "q_ref": 300, "qd_ref": 400, "qdd_ref": 500}

#: The units of its variables: {name: {base unit: exponent}}.
UNITS = {"s": {"s": 1}, "rad": {"rad": 1}, "rad/s": {"rad": 1, "s": -1}, "rad/s2": {"rad": 1, "s": -2}}

_DESCRIPTIONS = {
    "q_start": ("parameter", "rad", "start position of joint {j}, held until t_hold"),
    "q_goal": ("parameter", "rad", "goal position of joint {j}, reached at t_hold + t_move and held"),
    "q_ref": ("output", "rad", "reference position x_d of joint {j} at the FMU's time"),
    "qd_ref": ("output", "rad/s", "reference velocity x_d' of joint {j}"),
    "qdd_ref": ("output", "rad/s2", "reference acceleration x_d'' of joint {j}"),
}


def model_description_xml() -> str:
    """The FMI 2.0 co-simulation ``modelDescription.xml`` of the reference FMU."""
    rows = []
    outputs = []

    def add(name, vr, causality, unit, description, start=None):
        attrs = [f'name="{name}"', f'valueReference="{vr}"', f'causality="{causality}"',
                 f'description="{description}"']
        attrs += (['variability="fixed"', 'initial="exact"'] if causality == "parameter"
                  else ['variability="continuous"', 'initial="calculated"'])
        real = f'<Real unit="{unit}"' + (f' start="{start}"' if start is not None else "") + "/>"
        rows.append(f'    <ScalarVariable {" ".join(attrs)}>\n      {real}\n    </ScalarVariable>')
        if causality == "output":
            outputs.append(len(rows))

    add("t_hold", VR["t_hold"], "parameter", "s", "time held at q_start before the move, >= 0", "1.0")
    add("t_move", VR["t_move"], "parameter", "s", "duration of the cubic move, > 0", "5.0")
    for block, (causality, unit, text) in _DESCRIPTIONS.items():
        for j in range(1, MAX_JOINTS + 1):
            add(f"{block}[{j}]", VR[block] + j, causality, unit, text.format(j=j),
                "0.0" if causality == "parameter" else None)
    unknowns = "\n".join(f'      <Unknown index="{i}" dependencies=""/>' for i in outputs)
    initial = "\n".join(f'      <Unknown index="{i}"/>' for i in outputs)
    description = ("Joint reference: hold at q_start until t_hold, cubic move to q_goal over t_move, hold "
                   f"(up to {MAX_JOINTS} joints)")
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{MODEL_IDENTIFIER}" guid="{GUID}"
  description="{description}"
  generationTool="smcspo-cosim fmu/reference_fmu.py" variableNamingConvention="structured"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" needsExecutionTool="false"
    canHandleVariableCommunicationStepSize="false" canInterpolateInputs="false" maxOutputDerivativeOrder="0"
    canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false">
    <SourceFiles>
      <File name="reference.c"/>
    </SourceFiles>
  </CoSimulation>
{units_to_variables_xml(UNITS, 7, rows)}
{fmi2_model_structure_xml(unknowns, initial)}
</fmiModelDescription>
"""


def build_reference_fmu(out_dir: str | Path | None = None, *, force: bool = False) -> Path:
    """Build ``smcspo_reference.fmu`` from ``fmu/reference`` (cached); return its path."""
    from smcspo.fmu.arm_build import DEFAULT_BUILD_ROOT, build_fmu

    build_dir = DEFAULT_BUILD_ROOT / MODEL_IDENTIFIER
    md = build_dir / "generated" / "modelDescription.xml"
    text = model_description_xml()
    if not md.is_file() or md.read_text() != text:
        md.parent.mkdir(parents=True, exist_ok=True)
        md.write_text(text)
    return build_fmu(REFERENCE_SOURCE_DIR, MODEL_IDENTIFIER, out_dir, model_description=md,
                     extra_files={"sources/reference.c": REFERENCE_SOURCE_DIR / "reference.c"},
                     build_dir=build_dir, force=force)
