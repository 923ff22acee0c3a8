"""Our FMUs in two masters built from their upstream sources: the Modelica Association's fmusim
(FMI 2.0 and 3.0) and OMSimulator 3.0.0 (FMI 2.0, SSP).

Neither installs from a package registry here; both come prebuilt in ``shared/tools`` beside the
checkout (``<checkout>/../shared/tools``, or ``$SMCSPO_TOOLS_DIR``; its README says how they were
built). The tests skip
with the reason when that folder is absent, unpack the archives once into a temporary directory
and run the masters as separate processes, loading our ``.fmu`` / ``.ssp`` files as a user of
those tools would; nothing of ours runs inside them.

- **fmusim** (C, Reference-FMUs 31d7d40) runs every FMU variant (arm FMI 2.0, 3.0 arrays, 3.0
  scalars; controller likewise; reference) on its own under constant inputs from a CSV file; its
  output CSV equals the same FMU driven through fmpy's low-level API (to the 16 digits fmusim
  prints). Its runtime libraries are Debian packages (``libxml2 libminizip1
  libsundials-cvode6``), which ``.ci/run`` installs.
- **OMSimulator** imports the SSP package ``smcspo ssp export`` writes (paper-sim, 3 s), steps it
  with ``oms_doStep`` and gives our runtime's ``--delay 0`` trajectory (its master propagates the
  controller's feedthrough output to the plant within the step), every connection accepted (the
  units of both ends carry ``<BaseUnit>``).
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest

from test_fmu_variables import DT, VARIANTS, Walker, build

REPO_ROOT = Path(__file__).resolve().parents[1]
#: ``../shared/tools`` beside the checkout; ``$SMCSPO_TOOLS_DIR`` names another folder (a worktree elsewhere).
TOOLS = Path(os.environ.get("SMCSPO_TOOLS_DIR") or REPO_ROOT.parent / "shared" / "tools")
FMUSIM_TGZ = "fmusim-31d7d40.tgz"
OMS_TGZ = "omsimulator-3.0.0-install.tgz"
STEPS = 100
TOL_DEG = 1e-9


def _unpack(name: str, tmp_path_factory) -> Path:
    archive = TOOLS / name
    if not archive.is_file():
        pytest.skip(f"{archive} not found: the prebuilt third-party masters live in ../shared/tools "
                    "beside the checkout")
    out = tmp_path_factory.mktemp(name.split("-")[0])
    with tarfile.open(archive) as tf:
        tf.extractall(out, filter="data")
    return out


@pytest.fixture(scope="session")
def fmusim(tmp_path_factory) -> Path:
    exe = _unpack(FMUSIM_TGZ, tmp_path_factory) / "reffmus" / "build_fmusim" / "fmusim"
    proc = subprocess.run([str(exe), "--version"], capture_output=True, text=True, timeout=30)
    if proc.returncode != 0:
        pytest.skip(f"fmusim does not start ({proc.stderr.strip()[:200]}); it needs "
                    "apt-get install libxml2 libminizip1 libsundials-cvode6 (.ci/run installs them)")
    return exe


@pytest.fixture(scope="session")
def oms_lib(tmp_path_factory) -> Path:
    return _unpack(OMS_TGZ, tmp_path_factory) / "oms_install" / "lib" / "x86_64-linux-gnu"


# --------------------------------------------------------------------------- fmusim

def _write_inputs(path: Path, walker: Walker) -> list[str]:
    """An fmusim input CSV holding :meth:`Walker.trace_inputs`' inputs (constant); returns the
    ``--start-value NAME VALUE`` arguments for its parameters."""
    cols, row, starts = ["time"], [], []
    for v, values in walker.trace_inputs():
        text = " ".join(repr(x) for x in values)
        if v.causality == "input":
            cols.append(v.name)
            row.append(text)
        else:
            starts += ["--start-value", v.name, text]
    with path.open("w", newline="") as f:
        w = csv.writer(f, quoting=csv.QUOTE_NONNUMERIC)
        w.writerow(cols)
        w.writerow([0.0] + row)   # one row: held (two rows would be interpolated, +-1 ulp)
    return starts


def _read_outputs(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    return {name: np.array([[float(x) for x in r[i].split()] for r in body]) for i, name in enumerate(head)}


@pytest.mark.parametrize("variant", VARIANTS)
def test_fmusim_runs_every_fmu_like_fmpy(variant, fmusim, tmp_path):
    fmu = build(variant)
    w = Walker(fmu, tmp_path).open()
    try:
        ref = w.trace(STEPS)
        inputs = tmp_path / "inputs.csv"
        starts = _write_inputs(inputs, w)
    finally:
        w.close()
    out = tmp_path / "out.csv"
    cmd = [str(fmusim), "--interface-type", "cs", "--stop-time", repr(STEPS * DT), "--output-interval", repr(DT),
           "--input-file", str(inputs), "--output-file", str(out), *starts, str(fmu)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"{variant}: fmusim failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    got = _read_outputs(out)
    assert len(got["time"]) == STEPS + 1, (variant, len(got["time"]))
    for name, x in ref.items():
        y = got[name][1:]   # row 0: after initialization; row k: after the k-th step
        scale = float(np.max(np.abs(x))) or 1.0
        np.testing.assert_allclose(y, x, rtol=1e-15, atol=1e-15 * scale, err_msg=f"{variant}: {name}")
    assert max(np.ptp(x) for x in ref.values()) > 0   # a run worth comparing


# --------------------------------------------------------------------------- OMSimulator

_OMS_DRIVER = r"""
import json, sys
lib, ssp, steps, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
sys.path.insert(0, lib)
from OMSimulator.capi import capi
oms = capi()
oms.setTempDirectory(out + ".tmp")
model, status = oms.importFile(ssp)
if status != 0:
    sys.exit(f"importFile status {status}")
system = model + "." + model
oms.setResultFile(model, "")
for call in ("instantiate", "initialize"):
    if getattr(oms, call)(model) != 0:
        sys.exit(f"{call} failed")
n = int(sys.argv[5])
get = lambda: [oms.getReal(f"{system}.plant.q[{j}]")[0] for j in range(1, n + 1)]
q = [get()]
for k in range(steps - 1):
    if oms.doStep(model) != 0:
        sys.exit(f"doStep {k} failed")
    q.append(get())
oms.terminate(model)
oms.delete(model)
json.dump(q, open(out, "w"))
"""


@pytest.mark.slow
def test_omsimulator_imports_our_ssp_and_runs_it_like_delay_0(oms_lib, tmp_path):
    from smcspo.fmu.ssp import write_ssp
    from smcspo.orchestrator.commands.ssp import loop_from_scenario
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario
    from smcspo.orchestrator.runtime.scenario import load_scenario

    scenario = load_scenario("paper-sim", ['plant.kind="fmu"', 'controller.implementation="fmu"',
                                           "runtime.actuation_delay_steps=0", "time.duration=3.0"])
    ssp = write_ssp(tmp_path / "paper-sim.ssp", loop_from_scenario(scenario))
    out = tmp_path / "q.json"
    env = dict(os.environ, LD_LIBRARY_PATH=str(oms_lib))
    proc = subprocess.run([sys.executable, "-c", _OMS_DRIVER, str(oms_lib), str(ssp), str(scenario.n_steps), str(out),
                           str(scenario.n_joints)], capture_output=True, text=True, timeout=300, env=env,
                          cwd=tmp_path)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"OMSimulator failed:\n{log[-3000:]}"
    assert "Unit mismatch" not in log and "error:" not in log, log[-3000:]
    q = np.array(json.loads(out.read_text()))
    run = run_in_process_scenario(scenario, "oms-reference")
    assert run.ok, run.error
    err = np.rad2deg(np.abs(q - run.q)).max(axis=0)
    assert (err <= TOL_DEG).all(), f"OMSimulator vs our --delay 0 run: max |dq| per joint {err} deg"
    assert np.rad2deg(abs(run.q[-1, 1] - scenario.q0[1])) > 5.0   # the move happened
