"""SSP (System Structure and Parameterization 1.0) packages of the closed loop: write and read.

An ``.ssp`` is a zip with ``SystemStructure.ssd`` (components, connectors,
connections, parameter values, default experiment) and the FMUs under
``resources/``. The loop :func:`write_ssp` packages is the one every FMI
master can run with no code of ours::

    reference (smcspo_reference.fmu) --q_ref, qd_ref, qdd_ref--> controller (smcspo_controller.fmu)
    plant (<robot>_arm.fmu)          --q, qd------------------->  controller
    controller                       --tau--------------------->  plant

Parameter values are inline in the SSD (``ssd:ParameterValues`` holding one
``ssv:ParameterSet`` per component, all named :data:`PARAMETER_SET`); the
default experiment carries the step size (``stepSize`` is not an SSP 1.0
attribute, so as libcosim's ``osp:FixedStepAlgorithm`` annotation, and on the
system as OMSimulator's ``org.openmodelica`` ``oms:FixedStepMaster``, without
which OMSimulator 3.0 does not import the package).
libcosim (``CosimExecution.from_ssp_file``) and ecos
(``EcosSimulation(ssp_path=...)``, ``init(parameter_set="initialValues")``)
load it unchanged. :func:`read_ssp` reads a package of that shape back (for
``smcspo run --ssp``) and refuses any other shape with a message saying what
differs.

Pure file handling: no fmpy (the FMUs' model descriptions are read from the
zip with the standard library), no runtime.
"""

from __future__ import annotations

import math
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree
from xml.sax.saxutils import quoteattr

from smcspo.common.errors import FmuError

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "https://opensimulationplatform.com/SSP/1.0",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}
#: The FMU variants a package can hold: FMI 2.0 (every master), or the FMI 3.0 plant and controller
#: with scalar variables ``q_1`` ... (``smcspo fmu build --fmi3 --scalars``) beside the FMI 2.0 reference.
VARIANTS = ("fmi2", "fmi3-scalars")
#: The name of every component's parameter set (ecos applies a set by name at init).
PARAMETER_SET = "initialValues"
SSD_NAME = "SystemStructure.ssd"
#: Component names and the model identifiers the controller and the reference have.
PLANT, CONTROLLER, REFERENCE = "plant", "controller", "reference"
CONTROLLER_IDENTIFIER = "smcspo_controller"
REFERENCE_IDENTIFIER = "smcspo_reference"

Value = float | int | bool


@dataclass(frozen=True)
class SspComponent:
    """One FMU of the loop: its file and the parameter values the package sets."""

    name: str
    fmu: Path
    parameters: dict[str, Value] = field(default_factory=dict)


@dataclass(frozen=True)
class SspLoop:
    """The closed loop of an SSP package (see the module docstring).

    ``components`` maps :data:`PLANT`, :data:`CONTROLLER`, :data:`REFERENCE`
    to their :class:`SspComponent`; ``n_joints`` joints are connected; times in s.
    """

    name: str
    n_joints: int
    dt: float
    start_time: float
    stop_time: float
    components: dict[str, SspComponent]
    variant: str = "fmi2"


def loop_connections(n: int, variant: str = "fmi2") -> list[tuple[str, str, str, str]]:
    """``(start element, start connector, end element, end connector)`` of the loop for ``n`` joints
    (``variant`` ``"fmi3-scalars"``: the plant's and the controller's variables are ``q_j``, ...)."""
    if variant not in VARIANTS:
        raise FmuError(f"SSP variant {variant!r}: one of {', '.join(VARIANTS)}")
    el = (lambda b, j: f"{b}_{j}") if variant == "fmi3-scalars" else (lambda b, j: f"{b}[{j}]")
    out = []
    for j in range(1, n + 1):
        out.append((PLANT, el("q", j), CONTROLLER, el("q", j)))
        out.append((PLANT, el("qd", j), CONTROLLER, el("qd", j)))
        for b in ("q_ref", "qd_ref", "qdd_ref"):
            out.append((REFERENCE, f"{b}[{j}]", CONTROLLER, el(b, j)))
        out.append((CONTROLLER, el("tau", j), PLANT, el("tau", j)))
    return out


def _xml_value(value: Value) -> tuple[str, str]:
    if isinstance(value, bool):
        return "Boolean", "true" if value else "false"
    if isinstance(value, int):
        return "Integer", str(value)
    x = float(value)
    if math.isnan(x):
        raise FmuError("SSP export: a parameter value is NaN")
    return "Real", ("INF" if x > 0 else "-INF") if math.isinf(x) else repr(x)


def ident_name(name: str) -> str:
    """``name`` as an identifier (``paper-sim`` -> ``paper_sim``): OMSimulator refuses a model or
    system name that is not one."""
    out = re.sub(r"\W", "_", name, flags=re.ASCII)
    return out if re.match(r"[A-Za-z_]", out) else f"_{out}"


_VARIANT_TEXT = {"fmi2": "FMI 2.0 (plant, controller, reference)",
                 "fmi3-scalars": "FMI 3.0 with scalar variables (plant, controller), FMI 2.0 (reference)"}


def ssd_xml(loop: SspLoop) -> str:
    """The text of ``SystemStructure.ssd`` for ``loop`` (components at ``resources/<name>.fmu``)."""
    conns = loop_connections(loop.n_joints, loop.variant)
    kinds: dict[str, dict[str, str]] = {c: {} for c in loop.components}
    for a, ca, b, cb in conns:
        kinds[a][ca] = "output"
        kinds[b][cb] = "input"
    xmlns = " ".join(f'xmlns:{k}="{v}"' for k, v in NS.items())
    name = ident_name(loop.name)
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f"<ssd:SystemStructureDescription {xmlns} name={quoteattr(name)} version=\"1.0\">",
           f"  <ssd:System name={quoteattr(name)} "
           'description="closed loop: reference -> controller; plant -> controller -> plant; FMU variant: '
           f'{_VARIANT_TEXT[loop.variant]}">',
           "    <ssd:Elements>"]
    for name, comp in loop.components.items():
        out.append(f'      <ssd:Component name="{name}" source="resources/{name}.fmu" '
                   'type="application/x-fmu-sharedlibrary">')
        out.append("        <ssd:Connectors>")
        for conn, kind in kinds[name].items():
            out.append(f'          <ssd:Connector name="{conn}" kind="{kind}"><ssc:Real/></ssd:Connector>')
        for pname, value in comp.parameters.items():
            out.append(f'          <ssd:Connector name="{pname}" kind="parameter">'
                       f"<ssc:{_xml_value(value)[0]}/></ssd:Connector>")
        out.append("        </ssd:Connectors>")
        out += ["        <ssd:ParameterBindings>", "          <ssd:ParameterBinding>",
                "            <ssd:ParameterValues>",
                f'              <ssv:ParameterSet version="1.0" name="{PARAMETER_SET}">',
                "                <ssv:Parameters>"]
        for pname, value in comp.parameters.items():
            kind, text = _xml_value(value)
            out.append(f'                  <ssv:Parameter name="{pname}"><ssv:{kind} value="{text}"/></ssv:Parameter>')
        out += ["                </ssv:Parameters>", "              </ssv:ParameterSet>",
                "            </ssd:ParameterValues>", "          </ssd:ParameterBinding>",
                "        </ssd:ParameterBindings>", "      </ssd:Component>"]
    out += ["    </ssd:Elements>", "    <ssd:Connections>"]
    out += [f'      <ssd:Connection startElement="{a}" startConnector="{ca}" endElement="{b}" endConnector="{cb}"/>'
            for a, ca, b, cb in conns]
    out += ["    </ssd:Connections>",
            "    <ssd:Annotations>",
            '      <ssc:Annotation type="org.openmodelica">',
            "        <oms:Annotations><oms:SimulationInformation>",
            f'          <oms:FixedStepMaster description="oms-ma" stepSize="{loop.dt!r}"/>',
            "        </oms:SimulationInformation></oms:Annotations>",
            "      </ssc:Annotation>",
            "    </ssd:Annotations>",
            "  </ssd:System>",
            f'  <ssd:DefaultExperiment startTime="{loop.start_time!r}" stopTime="{loop.stop_time!r}">',
            "    <ssd:Annotations>",
            '      <ssc:Annotation type="com.opensimulationplatform">',
            f'        <osp:Algorithm><osp:FixedStepAlgorithm baseStepSize="{loop.dt!r}"/></osp:Algorithm>',
            "      </ssc:Annotation>", "    </ssd:Annotations>", "  </ssd:DefaultExperiment>",
            "</ssd:SystemStructureDescription>", ""]
    return "\n".join(out)


def write_ssp(path: str | Path, loop: SspLoop) -> Path:
    """Write ``loop`` as an SSP package at ``path`` (``.ssp``); return the path.

    Raises
    ------
    FmuError
        A component's FMU is missing, the loop lacks a component, or the file cannot be written.
    """
    path = Path(path)
    if set(loop.components) != {PLANT, CONTROLLER, REFERENCE}:
        raise FmuError(f"SSP export: the loop needs the components {PLANT}, {CONTROLLER}, {REFERENCE}; "
                       f"got {sorted(loop.components)}")
    for comp in loop.components.values():
        if not Path(comp.fmu).is_file():
            raise FmuError(f"SSP export: the {comp.name} FMU {comp.fmu} does not exist")
    text = ssd_xml(loop)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part")
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(SSD_NAME, text)
            for name, comp in loop.components.items():
                zf.write(comp.fmu, f"resources/{name}.fmu")
        tmp.replace(path)
    except OSError as exc:
        raise FmuError(f"SSP export: cannot write {path}: {exc.strerror or exc}") from exc
    return path


# --------------------------------------------------------------------------- reading

def _q(tag: str) -> str:
    prefix, local = tag.split(":")
    return f"{{{NS[prefix]}}}{local}"


def _parse_value(elem, where: str) -> Value:
    for kind in ("Real", "Integer", "Boolean"):
        v = elem.find(_q(f"ssv:{kind}"))
        if v is not None:
            text = v.get("value", "")
            try:
                if kind == "Real":
                    return float(text)
                if kind == "Integer":
                    return int(text)
                if text not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                return text in ("true", "1")
            except ValueError:
                raise FmuError(f"{where}: {kind} value {text!r} is not valid") from None
    raise FmuError(f"{where}: only Real, Integer and Boolean parameter values are supported")


def _parameter_set(pset, where: str) -> dict[str, Value]:
    out: dict[str, Value] = {}
    params = pset.find(_q("ssv:Parameters"))
    for p in (params if params is not None else []):
        name = p.get("name")
        if not name:
            raise FmuError(f"{where}: a parameter without a name")
        out[name] = _parse_value(p, f"{where}: parameter {name!r}")
    return out


def model_identifier(fmu: Path) -> str:
    """The co-simulation model identifier in an FMU's model description (read from the zip)."""
    try:
        with zipfile.ZipFile(fmu) as zf:
            md = zf.read("modelDescription.xml").decode("utf-8", errors="replace")
    except (OSError, KeyError, zipfile.BadZipFile) as exc:
        raise FmuError(f"{fmu}: not an FMU ({exc})") from exc
    m = re.search(r'<CoSimulation\b[^>]*\bmodelIdentifier="([^"]+)"', md)
    if not m:
        raise FmuError(f"{fmu}: not a co-simulation FMU (no CoSimulation modelIdentifier)")
    return m.group(1)


def read_ssp(path: str | Path, extract_dir: str | Path) -> SspLoop:
    """Read an SSP package of the shape :func:`write_ssp` writes; its FMUs are extracted to ``extract_dir``.

    Components are recognised by their FMUs' model identifiers (``smcspo_controller``,
    ``smcspo_reference``, the third is the plant); the connections must be exactly
    :func:`loop_connections` for some number of joints.

    Raises
    ------
    FmuError
        Not a zip, no ``SystemStructure.ssd``, invalid XML, a missing FMU, other components or
        connections than the loop's, or no step size (naming what is wrong).
    """
    path = Path(path)
    where = str(path)
    if not zipfile.is_zipfile(path):
        raise FmuError(f"{where}: not an SSP package (an .ssp is a zip with {SSD_NAME})")
    out_dir = Path(extract_dir)
    with zipfile.ZipFile(path) as zf:
        if SSD_NAME not in zf.namelist():
            raise FmuError(f"{where}: no {SSD_NAME} at the top level of the package")
        try:
            root = ElementTree.fromstring(zf.read(SSD_NAME))
        except ElementTree.ParseError as exc:
            raise FmuError(f"{where}: {SSD_NAME} is not valid XML: {exc}") from exc
        system = root.find(_q("ssd:System"))
        elements = system.find(_q("ssd:Elements")) if system is not None else None
        if elements is None:
            raise FmuError(f"{where}: {SSD_NAME} has no ssd:System/ssd:Elements")
        found: dict[str, SspComponent] = {}
        names: dict[str, str] = {}   # SSD component name -> role
        for comp in elements.findall(_q("ssd:Component")):
            cname, source = comp.get("name"), comp.get("source")
            if not cname or not source:
                raise FmuError(f"{where}: a component without name or source")
            target = out_dir / f"{cname}.fmu"
            try:
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(zf.read(source))
            except KeyError:
                raise FmuError(f"{where}: component {cname!r}: {source} is not in the package") from None
            params = _component_parameters(zf, comp, where, cname)
            ident = model_identifier(target)
            if ident.startswith(f"{CONTROLLER_IDENTIFIER}_"):
                raise FmuError(f"{where}: component {cname!r} is the controller FMU variant {ident}; "
                               "smcspo run --ssp runs packages of FMI 2.0 FMUs (the other variants are for other "
                               "masters): write one with smcspo ssp export SCENARIO OUT.ssp")
            role = {CONTROLLER_IDENTIFIER: CONTROLLER, REFERENCE_IDENTIFIER: REFERENCE}.get(ident, PLANT)
            if role in found:
                raise FmuError(f"{where}: two {role} components ({_names_of(names, role)} and {cname!r}); "
                               f"the loop has one plant, one {CONTROLLER_IDENTIFIER} and one {REFERENCE_IDENTIFIER}")
            names[cname] = role
            found[role] = SspComponent(role, target, params)
        missing = [r for r in (PLANT, CONTROLLER, REFERENCE) if r not in found]
        if missing:
            raise FmuError(f"{where}: no {', '.join(missing)} component (the loop needs a plant FMU, "
                           f"{CONTROLLER_IDENTIFIER}.fmu and {REFERENCE_IDENTIFIER}.fmu; "
                           "write one with: smcspo ssp export SCENARIO OUT.ssp)")
        conns = _connections(system, names, where)
        n = sum(1 for c in conns if c[0] == CONTROLLER)
        expected = set(loop_connections(n))
        if n < 1 or conns != expected:
            extra = sorted(conns - expected)[:4]
            lacking = sorted(expected - conns)[:4]
            raise FmuError(f"{where}: the connections are not the closed loop smcspo runs "
                           f"(controller tau[j] -> plant tau[j], plant q[j], qd[j] and reference q_ref[j], "
                           f"qd_ref[j], qdd_ref[j] -> controller, j = 1..n); unexpected: {extra or 'none'}, "
                           f"missing: {lacking or 'none'}")
        start, stop, dt = 0.0, None, None
        exp = root.find(_q("ssd:DefaultExperiment"))
        if exp is not None:
            start = float(exp.get("startTime", 0.0))
            stop = float(exp.get("stopTime")) if exp.get("stopTime") else None
            algo = exp.find(f".//{_q('osp:FixedStepAlgorithm')}")
            if algo is not None and algo.get("baseStepSize"):
                dt = float(algo.get("baseStepSize"))
    ctl_dt = found[CONTROLLER].parameters.get("dt")
    if dt is None:
        dt = ctl_dt
    if dt is None or stop is None:
        raise FmuError(f"{where}: the step size (osp:FixedStepAlgorithm baseStepSize or the controller's dt) "
                       "and the DefaultExperiment stopTime are needed")
    if ctl_dt is not None and abs(float(ctl_dt) - dt) > 1e-12 * dt:
        raise FmuError(f"{where}: the step size {dt} s differs from the controller's dt = {ctl_dt} s")
    name = root.get("name") or path.stem
    return SspLoop(name=name, n_joints=n, dt=float(dt), start_time=start, stop_time=stop, components=found)


def _component_parameters(zf: zipfile.ZipFile, comp, where: str, cname: str) -> dict[str, Value]:
    """A component's parameter values: its ssd:ParameterBindings, inline or in a file of the package."""
    params: dict[str, Value] = {}
    bindings = comp.find(_q("ssd:ParameterBindings"))
    for binding in (bindings if bindings is not None else []):
        if binding.get("source"):
            try:
                pset = ElementTree.fromstring(zf.read(binding.get("source")))
            except (KeyError, ElementTree.ParseError) as exc:
                raise FmuError(f"{where}: component {cname!r}: parameter file "
                               f"{binding.get('source')}: {exc}") from exc
        else:
            values = binding.find(_q("ssd:ParameterValues"))
            pset = values.find(_q("ssv:ParameterSet")) if values is not None else None
        if pset is not None:
            params.update(_parameter_set(pset, f"{where}: component {cname!r}"))
    return params


def _connections(system, names: dict[str, str], where: str) -> set[tuple]:
    """The system's connections as (start role, connector, end role, connector)."""
    conns = set()
    cx = system.find(_q("ssd:Connections"))
    for c in (cx if cx is not None else []):
        try:
            conns.add((names[c.get("startElement")], c.get("startConnector"),
                       names[c.get("endElement")], c.get("endConnector")))
        except KeyError:
            raise FmuError(f"{where}: a connection names an unknown component "
                           f"({c.get('startElement')!r} -> {c.get('endElement')!r})") from None
    return conns


def _names_of(names: dict[str, str], role: str) -> str:
    return ", ".join(repr(k) for k, v in names.items() if v == role)
