"""Every declared variable of every FMU we build, got and set through fmpy's low-level API.

For each FMU (arm FMI 2.0, 3.0 arrays, 3.0 scalars; controller FMI 2.0, 3.0
arrays, 3.0 scalars; reference FMI 2.0) this walks ``modelDescription.xml``
and, in every state where the standard allows it (Initialization Mode, Step
Mode before and after a step, Terminated; sets also in Instantiated):

- gets each variable alone, then all variables of its type in one call in a
  shuffled order, FMI 3.0 ``time`` among them, then each with ``time``; the
  values of one call equal those got alone (bit for bit, NaN never);
- sets each variable whose causality and variability allow it in that state
  (FMI 2.0 section 3.2.3 / FMI 3.0 section 2.3.1: parameters with
  ``initial = exact`` before Step Mode, inputs always), alone and all together,
  to its start value.

A master that gets ``payload_mass`` of the FMI 3.0 arm, or ``time`` together
with other variables of the FMI 3.0 controller, failed before. Also here: every
``<Unit>`` has its ``<BaseUnit>``; each FMU, stripped of its binaries and rebuilt
by fmpy from its own ``sources/``, gives the same outputs bit for bit; the three
variants of the arm and of the controller give the same bits; the FMI 3.0
controller's messages name FMI 3.0 calls; the controller README lists every
variable; ``smcspo fmu build --fmi3 --scalars`` and its errors.
"""

from __future__ import annotations

import random
import shutil
import zipfile
from xml.etree import ElementTree

import numpy as np
import pytest

from smcspo.common.errors import FmuError

DT = 0.002
VARIANTS = ["arm-2", "arm-3", "arm-3s", "controller-2", "controller-3", "controller-3s", "reference-2"]


def build(variant: str):
    """The FMU file of a variant (built from source, cached)."""
    kind, version = variant.split("-")
    try:
        if kind == "arm":
            from smcspo.fmu.arm_build import build_arm_fmu

            return build_arm_fmu("kuka_iiwa", fmi_version="2.0" if version == "2" else "3.0",
                                 scalars=version == "3s").fmu
        if kind == "controller":
            from smcspo.fmu.controller_fmu import build_controller_fmu

            return build_controller_fmu(fmi_version="2.0" if version == "2" else "3.0", scalars=version == "3s")
        from smcspo.fmu.reference_fmu import build_reference_fmu

        return build_reference_fmu()
    except FmuError as exc:  # pragma: no cover - no toolchain
        pytest.skip(f"cannot build the FMUs here: {exc}")


@pytest.fixture(scope="module", params=VARIANTS)
def fmu(request):
    return request.param, build(request.param)


# --------------------------------------------------------------------------- the walk

_TYPES2 = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean"}
_TYPES3 = {"Float64": "Float64", "Int32": "Int32", "Boolean": "Boolean"}


def _size(v) -> int:
    n = 1
    for d in getattr(v, "dimensions", None) or []:
        n *= int(d.start)
    return n


def _start(v):
    """The start value(s) of a variable as a list of Python values of its type."""
    parts = str(v.start).split()
    conv = {"Real": float, "Float64": float, "Integer": int, "Enumeration": int, "Int32": int,
            "Boolean": lambda s: s in ("true", "1")}[v.type]
    return [conv(p) for p in parts]


class Walker:
    """One instance of an FMU driven through its states, collecting what fails."""

    def __init__(self, path, tmp_path, seed=0):
        from fmpy import extract, read_model_description

        self.md = read_model_description(str(path))
        self.v3 = self.md.fmiVersion.startswith("3.")
        self.dir = str(path) if path.is_dir() else extract(str(path), unzipdir=str(tmp_path / "x"))
        self.rng = random.Random(seed)
        self.problems: list[str] = []
        self.log: list[str] = []
        kinds = _TYPES3 if self.v3 else _TYPES2
        self.vars = [v for v in self.md.modelVariables if v.type in kinds]
        other = [v.name for v in self.md.modelVariables if v.type not in kinds]
        assert not other, f"variables of a type the walk does not cover: {other}"
        self.time = next((v for v in self.vars if v.causality == "independent"), None)

    def open(self):
        ident = self.md.coSimulation.modelIdentifier
        if self.v3:
            from fmpy.fmi3 import FMU3Slave

            self.fmu = FMU3Slave(guid=self.md.instantiationToken, unzipDirectory=self.dir,
                                 modelIdentifier=ident, instanceName="walk")
            self.fmu.instantiate(loggingOn=True, logMessage=lambda env, status, cat, msg: self.log.append(
                msg.decode() if isinstance(msg, bytes) else str(msg)))
        else:
            from fmpy.fmi2 import FMU2Slave

            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir, modelIdentifier=ident,
                                 instanceName="walk")
            self.fmu.instantiate()
        return self

    def _kind(self, v) -> str:
        return (_TYPES3 if self.v3 else _TYPES2)[v.type]

    def _get(self, kind, vs):
        f = getattr(self.fmu, f"get{kind}")
        vrs = [v.valueReference for v in vs]
        if self.v3:
            return list(f(vrs, nValues=sum(_size(v) for v in vs)))
        return list(f(vrs))

    def _set(self, kind, vs, values):
        getattr(self.fmu, f"set{kind}")([v.valueReference for v in vs], values)

    def get_all(self, state: str) -> None:
        by_kind: dict[str, list] = {}
        for v in self.vars:
            by_kind.setdefault(self._kind(v), []).append(v)
        alone = {}
        for v in self.vars:
            try:
                alone[v.name] = self._get(self._kind(v), [v])
            except Exception as exc:
                self.problems.append(f"{state}: get {v.name} (vr {v.valueReference}) alone: {exc}")
        for kind, vs in by_kind.items():
            order = vs[:]
            self.rng.shuffle(order)
            groups = [("all", order)]
            if self.time is not None and kind == "Float64":
                groups += [(f"{v.name} with time", [v, self.time] if i % 2 else [self.time, v])
                           for i, v in enumerate(vs) if v is not self.time]
            for label, group in groups:
                try:
                    values = self._get(kind, group)
                except Exception as exc:
                    self.problems.append(f"{state}: get {kind} {label} ({len(group)} variables): {exc}")
                    continue
                m = 0
                for v in group:
                    got = values[m:m + _size(v)]
                    m += _size(v)
                    if v.name in alone and not np.array_equal(np.asarray(got, float), np.asarray(alone[v.name], float)):
                        self.problems.append(f"{state}: {v.name} got with {label}: {got} != alone {alone[v.name]}")
                    if kind in ("Float64", "Real") and not np.all(np.isfinite(got)):
                        self.problems.append(f"{state}: {v.name} = {got} is not finite")

    def settable(self, state: str):
        """Variables the standard lets a master set in ``state`` (start value known)."""
        out = []
        for v in self.vars:
            if v.start is None or v.causality == "independent":
                continue
            if v.causality == "input":
                out.append(v)
            elif v.causality == "parameter" and state != "step":
                if v.variability in ("fixed", "tunable") and v.initial in (None, "exact", "approx"):
                    out.append(v)
            elif v.causality == "parameter" and state == "step" and v.variability == "tunable":
                out.append(v)
        return out

    def set_all(self, state: str) -> None:
        vs = self.settable(state)
        for v in vs:
            try:
                self._set(self._kind(v), [v], _start(v))
            except Exception as exc:
                self.problems.append(f"{state}: set {v.name} (vr {v.valueReference}) alone: {exc}")
        by_kind: dict[str, list] = {}
        for v in vs:
            by_kind.setdefault(self._kind(v), []).append(v)
        for kind, group in by_kind.items():
            self.rng.shuffle(group)
            try:
                self._set(kind, group, [x for v in group for x in _start(v)])
            except Exception as exc:
                self.problems.append(f"{state}: set {kind} all {len(group)} together: {exc}")

    def run(self) -> list[str]:
        f = self.fmu
        self.set_all("instantiated")
        if self.v3:
            f.enterInitializationMode(startTime=0.0)
        else:
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
        self.set_all("initialization")
        self.get_all("initialization")
        f.exitInitializationMode()
        self.get_all("step (before the first step)")
        self.set_all("step")
        f.doStep(currentCommunicationPoint=0.0, communicationStepSize=DT)
        self.get_all("step (after a step)")
        self.set_all("step")
        f.doStep(currentCommunicationPoint=DT, communicationStepSize=DT)
        f.terminate()
        self.get_all("terminated")
        return self.problems

    def trace_inputs(self):
        """The inputs and parameters :meth:`trace` sets: ``[(variable, values)]``."""
        kind = "Float64" if self.v3 else "Real"
        inputs = [v for v in self.vars if v.causality == "input" and self._kind(v) == kind]
        out, m = [], 0
        for v in inputs:
            out.append((v, [0.01 * (m + i + 1) for i in range(_size(v))]))
            m += _size(v)
        for v in self.vars:  # the reference FMU has no inputs: make it move at once
            if v.name.startswith("q_goal"):
                out.append((v, [0.1] * _size(v)))
            elif v.name == "t_hold":
                out.append((v, [0.0]))
        return out

    def trace(self, steps: int = 100) -> dict[str, np.ndarray]:
        """Float outputs of ``steps`` steps under constant inputs ``0.01 m`` (m = 1, 2, ... over the
        input elements; the reference moving to ``q_goal = 0.1`` from t = 0): ``{name: (steps, size)}``."""
        kind = "Float64" if self.v3 else "Real"
        outputs = [v for v in self.vars if v.causality == "output" and self._kind(v) == kind]
        f = self.fmu
        if self.v3:
            f.enterInitializationMode(startTime=0.0)
        else:
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
        for v, values in self.trace_inputs():
            self._set(kind, [v], values)
        f.exitInitializationMode()
        rows = []
        for k in range(steps):  # communication points k DT, as fmusim steps (its step sizes vary by ulps)
            f.doStep(currentCommunicationPoint=k * DT, communicationStepSize=(k + 1) * DT - k * DT)
            rows.append(self._get(kind, outputs))
        f.terminate()
        rows = np.array(rows)
        out, m = {}, 0
        for v in outputs:
            out[v.name] = rows[:, m:m + _size(v)]
            m += _size(v)
        return out

    def close(self):
        try:
            self.fmu.freeInstance()
        finally:
            shutil.rmtree(self.dir, ignore_errors=True)


def test_every_variable_can_be_got_and_set_alone_and_with_others(fmu, tmp_path):
    variant, path = fmu
    w = Walker(path, tmp_path).open()
    try:
        problems = w.run()
    finally:
        w.close()
    assert not problems, f"{variant}: {len(problems)} problems:\n" + "\n".join(problems[:20])
    assert len(w.vars) >= 15, variant


def test_every_unit_has_its_base_unit(fmu):
    variant, path = fmu
    with zipfile.ZipFile(path) as zf:
        root = ElementTree.fromstring(zf.read("modelDescription.xml"))
    units = root.findall("UnitDefinitions/Unit")
    assert units, variant
    lacking = [u.get("name") for u in units if u.find("BaseUnit") is None]
    assert not lacking, f"{variant}: <Unit> without <BaseUnit>: {lacking}"
    used = {e.get("unit") for e in root.iter() if e.get("unit")}
    assert used <= {u.get("name") for u in units}, (variant, used)


def test_the_fmi3_arm_payload_and_limit_variables_work_with_arrays(tmp_path):
    """payload_mass (1), payload_offset (3 values), payload_t_attach, enforce_limits: set, then got back."""
    w = Walker(build("arm-3"), tmp_path).open()
    try:
        by = {v.name: v for v in w.vars}
        f = w.fmu
        names = ["payload_mass", "payload_offset", "payload_t_attach", "enforce_limits"]
        vrs = [by[n].valueReference for n in names]
        f.setFloat64(vrs, [1.5, 0.0, 0.0, 0.1, 0.25, 1.0])
        f.enterInitializationMode(startTime=0.0)
        assert f.getFloat64(vrs + [by["time"].valueReference], nValues=7) == [1.5, 0.0, 0.0, 0.1, 0.25, 1.0, 0.0]
    finally:
        w.close()


def test_fmi3_controller_messages_name_fmi3_calls(tmp_path):
    """A call in a wrong state is refused with a message naming the FMI 3.0 call, not its FMI 2.0 twin."""
    from fmpy.fmi1 import FMICallException

    w = Walker(build("controller-3"), tmp_path).open()
    try:
        w.fmu.enterInitializationMode(startTime=0.0)
        with pytest.raises(FMICallException):
            w.fmu.enterInitializationMode(startTime=0.0)
        with pytest.raises(FMICallException):
            w.fmu.getFloat64([123456])
    finally:
        w.close()
    assert any("fmi3EnterInitializationMode" in m for m in w.log), w.log
    assert any("fmi3GetFloat64: unknown Float64 value reference 123456" in m for m in w.log), w.log
    assert not [m for m in w.log if "fmi2" in m], w.log


@pytest.mark.slow
def test_a_source_fmu_rebuilt_by_fmpy_runs_to_the_same_results(fmu, tmp_path):
    """Each FMU carries its complete C sources: a copy without ``binaries/``, compiled by fmpy's
    ``build_platform_binary`` from ``<SourceFiles>`` (FMI 2.0) or ``sources/buildDescription.xml``
    (FMI 3.0) and nothing else of ours, gives the same outputs, bit for bit, over 100 steps."""
    from fmpy.build import build_platform_binary

    if shutil.which("cmake") is None:  # pragma: no cover - the toolchain builds our FMUs too
        pytest.skip("cmake not found")
    variant, path = fmu
    src = tmp_path / "src"
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        assert any(n.startswith("sources/") and n.endswith(".c") for n in names), (variant, names)
        for name in names:
            if not name.startswith("binaries/"):
                zf.extract(name, src)
    assert not (src / "binaries").exists()
    build_dir = tmp_path / "build"
    build_dir.mkdir()
    build_platform_binary(src, build_dir=build_dir)
    assert list((src / "binaries").rglob("*.so")), variant
    runs = []
    for p in (path, src):
        w = Walker(p, tmp_path / f"run{len(runs)}").open()
        try:
            runs.append(w.trace())
        finally:
            if p is path:
                w.close()
            else:
                w.fmu.freeInstance()
    assert len(runs[0]) >= 3 and max(np.ptp(x) for x in runs[0].values()) > 0, variant   # outputs that move
    assert runs[1].keys() == runs[0].keys()
    for name in runs[0]:
        np.testing.assert_array_equal(runs[1][name], runs[0][name], err_msg=f"{variant}: {name}")


def test_the_controller_readme_lists_every_variable():
    """fmu/smcspo_controller/README.md's table is the one generated from the variable list."""
    from smcspo.fmu.controller_model import CONTROLLER_SOURCE_DIR, VARIABLES, readme_variable_table

    readme = (CONTROLLER_SOURCE_DIR / "README.md").read_text()
    table = readme_variable_table()
    assert table in readme, ("fmu/smcspo_controller/README.md's variable table is stale: replace it with the output "
                             "of python -m smcspo.fmu.controller_model")
    for v in VARIABLES:
        assert f"| `{v.name}" in readme, v.name


def test_the_fmi3_arm_with_a_payload_and_limits_runs_like_the_fmi2_arm():
    """Our FMU plant adapter on the FMI 3.0 arm with a payload and enforced limits (it failed at step 0):
    the FMI 2.0 arm's numbers, bit for bit."""
    from smcspo.fmu.arm_plant import arm_fmu_plant

    build("arm-3")
    runs = []
    for version in ("2.0", "3.0"):
        plant = arm_fmu_plant("kuka_iiwa", dt=DT, fmi_version=version, payload_mass=2.0,
                              payload_offset=(0.0, 0.02, 0.1), payload_t_attach=0.01, enforce_limits=True)
        try:
            s = plant.reset(np.full(7, 0.1), np.zeros(7))
            q = [s.q.copy()]
            for k in range(30):
                q.append(plant.step(np.full(7, 0.5 * np.sin(k))).q.copy())
        finally:
            plant.close()
        runs.append(np.array(q))
    np.testing.assert_array_equal(runs[1], runs[0])
    assert np.abs(runs[0][-1] - runs[0][0]).max() > 1e-4


def test_the_fmi3_model_descriptions_describe_the_model_not_a_variable():
    from fmpy import read_model_description

    texts = {v: read_model_description(str(build(v))).description for v in ("arm-2", "arm-3", "arm-3s")}
    assert texts["arm-2"].startswith("Rigid-body serial-chain dynamics of"), texts
    for v in ("arm-3", "arm-3s"):
        assert texts[v].startswith(texts["arm-2"]), (v, texts[v])


def test_fmu_build_scalars_flag(capsys):
    from smcspo.orchestrator.commands.cli import main

    build("arm-3s"), build("controller-3s")
    assert main(["fmu", "build", "--robot", "kuka_iiwa", "--fmi3", "--scalars"]) == 0
    out = capsys.readouterr().out.split()
    assert [p.rsplit("/", 1)[1] for p in out] == ["kuka_iiwa_arm.fmu", "kuka_iiwa_arm_fmi3_scalars.fmu"]
    assert main(["fmu", "build", "--controller", "--fmi3", "--scalars"]) == 0
    assert capsys.readouterr().out.split()[1].endswith("smcspo_controller_fmi3_scalars.fmu")
    assert main(["fmu", "build", "--controller", "--scalars"]) == 2
    assert "--scalars selects the FMI 3.0 variant" in capsys.readouterr().err
    assert main(["fmu", "build", "--reference", "--fmi3"]) == 2
    assert "FMI 2.0 only" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["arm", "controller"])
def test_the_three_variants_give_the_same_bits(kind, tmp_path):
    """FMI 2.0, FMI 3.0 arrays and FMI 3.0 scalars of one FMU: the same outputs under the same inputs."""
    runs = {}
    for version in ("2", "3", "3s"):
        w = Walker(build(f"{kind}-{version}"), tmp_path / version).open()
        try:
            runs[version] = np.hstack(list(w.trace(50).values()))   # block-major columns in every variant
        finally:
            w.close()
    assert runs["2"].shape[1] >= 28
    np.testing.assert_array_equal(runs["3"], runs["2"])
    np.testing.assert_array_equal(runs["3s"], runs["2"])
