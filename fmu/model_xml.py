"""The parts of a ``modelDescription.xml`` that every FMU of this project writes alike.

The arm FMU (:mod:`fmu.arm_model`), the controller FMU (:mod:`fmu.controller_model`) and the
reference FMU (:mod:`fmu.reference_fmu`) each generate their model description; the unit
definitions, the block from ``<UnitDefinitions>`` to ``<ModelVariables>`` and the FMI 2.0
``<ModelStructure>`` are spelled here once, each line indented as it stands inside
``<fmiModelDescription>`` (the same text in FMI 2.0 and 3.0 unless named FMI 2.0).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from xml.sax.saxutils import escape


def unit_lines(units: Mapping[str, Mapping[str, int]]) -> list[str]:
    """One ``<Unit>`` element (with its ``<BaseUnit>`` exponents) per unit ``{name: {base unit: exponent}}``."""
    lines = []
    for name, exps in units.items():
        attrs = " ".join(f'{k}="{e}"' for k, e in exps.items())
        lines.append(f'    <Unit name="{escape(name)}"><BaseUnit {attrs}/></Unit>')
    return lines


def units_to_variables_xml(units: Mapping[str, Mapping[str, int]], stop_time: float | str,
                           variables: Iterable[str]) -> str:
    """``<UnitDefinitions>``, the ``<DefaultExperiment>`` (from 0 to ``stop_time`` s, step 0.002 s) and
    ``<ModelVariables>`` holding the ``variables`` (one XML text each), without a final newline."""
    return "\n".join([
        "  <UnitDefinitions>", *unit_lines(units), "  </UnitDefinitions>",
        f'  <DefaultExperiment startTime="0" stopTime="{stop_time}" stepSize="0.002"/>',
        "  <ModelVariables>", *variables, "  </ModelVariables>",
    ])


def fmi2_model_structure_xml(outputs: str, initial_unknowns: str) -> str:
    """The FMI 2.0 ``<ModelStructure>``: the ``<Unknown>`` lines of the outputs and of the initial unknowns."""
    return "\n".join(["  <ModelStructure>", "    <Outputs>", outputs, "    </Outputs>",
                      "    <InitialUnknowns>", initial_unknowns, "    </InitialUnknowns>", "  </ModelStructure>"])
