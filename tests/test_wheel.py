"""The built wheel, installed into a fresh virtual environment and run from a user's folder.

The folder holds the user's own ``plant.py``, ``controller.py``, ``common.py``, ``fmu.py``,
``orchestrator.py`` (each exits the interpreter if anything imports it) and a ``build/``
folder: the runs must never import them nor write there. The wheel is built once
(``pip wheel .``); the environment is new, with this environment's third-party packages made
visible through a ``.pth`` line (so no download is needed) and the wheel installed without
dependencies. Caches must land in the user's cache directory, nothing may be added to
site-packages by the runs, and ``pip uninstall`` must leave nothing behind.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHADOWS = ("plant", "controller", "common", "fmu", "orchestrator")

pytestmark = pytest.mark.slow


def _tracked_sources() -> set[str]:
    """The package's files in the checkout: what the wheel must carry (tests and docs excluded)."""
    out = subprocess.run(["git", "-C", str(ROOT), "ls-files", *SHADOWS, "__init__.py", "__main__.py"],
                         capture_output=True, text=True, check=True).stdout.split()
    return {p for p in out if not p.endswith(".png")}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    if not (ROOT / ".git").exists():
        pytest.skip("needs the git checkout (its file list is the reference)")
    out = tmp_path_factory.mktemp("wheel")
    # built from a copy of the tracked files (as a clean clone has them): a stale build/ of the
    # checkout cannot slip into the wheel, and the checkout gets no build/lib
    src = tmp_path_factory.mktemp("src")
    files = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=True).stdout
    for rel in filter(None, files.decode().split("\0")):
        if (ROOT / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, src / rel)
    p = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(src)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    (whl,) = out.glob("smcspo_cosim-*.whl")
    return whl


def test_the_wheel_holds_one_package_and_every_source_file_it_needs(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"smcspo"}
    shipped = {n.removeprefix("smcspo/") for n in names if n.startswith("smcspo/")}
    missing = sorted(_tracked_sources() - shipped)
    assert missing == [], f"the wheel leaves out {missing}"
    extra = sorted(n for n in shipped if not n.endswith(".py") and n not in _tracked_sources())
    assert extra == [], f"the wheel ships files that are not sources of the package: {extra}"
    assert not any(n.startswith(("smcspo/tests/", "smcspo/build/", "smcspo/docs/")) for n in names)


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory):
    """(python, env, user folder, site-packages) of a fresh venv with the wheel installed."""
    base = tmp_path_factory.mktemp("fresh")
    venv = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    # this environment's third-party packages, read-only for the new one (no download)
    (site / "_deps_of_the_test_env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    before = {p.name for p in site.iterdir()}
    p = subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "-q", str(wheel)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    added = {p.name for p in site.iterdir()} - before
    assert {a for a in added if not a.endswith(".dist-info")} == {"smcspo"}, added
    user = base / "user"
    (user / "build").mkdir(parents=True)
    for name in SHADOWS:
        (user / f"{name}.py").write_text(f'raise SystemExit("the user\'s own {name}.py was imported")\n')
    env = {k: v for k, v in os.environ.items() if not k.startswith(("SMCSPO_", "PYTHON"))}
    env.update(PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}", XDG_CACHE_HOME=str(base / "cache"),
               HOME=str(base / "home"), MPLBACKEND="Agg")
    return py, env, user, site, base / "cache" / "smcspo"


def _files(d: Path) -> set[str]:
    return {str(p.relative_to(d)) for p in d.rglob("*")}


def test_runs_from_a_user_folder_that_shadows_every_part_name(installed):
    py, env, user, site, cache = installed
    smcspo = str(py.parent / "smcspo")
    site_before = _files(site)

    def sh(*args, timeout=600) -> subprocess.CompletedProcess:
        p = subprocess.run(args, capture_output=True, text=True, timeout=timeout, cwd=user, env=env)
        assert p.returncode == 0, f"{' '.join(args)}: rc {p.returncode}\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}"
        assert "was imported" not in p.stderr + p.stdout
        assert "native C kernel is not available" not in p.stderr, p.stderr
        return p

    def run_json(*args) -> dict:
        return json.loads(sh(smcspo, "run", *args, "--json").stdout)

    # the README's main command: the default scenario, distributed over Zenoh, recorded
    main = run_json()
    assert main["status"] == "completed" and main["steps"] == 4500
    assert main["trajectory_sha256"].startswith("21bfa442")
    assert list((user / "recordings").glob("*.rrd"))
    sh(smcspo, "fmu", "build", "--all", "--controller", "--reference")
    sh(smcspo, "fmu", "build", "--all", "--controller", "--fmi3")
    assert run_json("--plant", "fmu", "--duration", "1", "--no-record")["status"] == "completed"
    assert run_json("--controller", "fmu", "--duration", "1", "--no-record")["status"] == "completed"
    panda = run_json("--robot", "pybullet_data:franka_panda/panda.urdf", "--duration", "1.5", "--no-record")
    assert panda["status"] == "completed" and len(panda["joints"]) == 7
    sh(smcspo, "paper", "--quick", "--out", "paper")
    assert (user / "paper" / "report.md").is_file()
    (user / "spec.toml").write_text('[sweep]\nscenario = "default"\nset = ["time.duration=0.5"]\n'
                                    '[grid]\n"controller.lambda_d_ini" = [20.0, 40.0]\n')
    sh(smcspo, "sweep", "spec.toml", "--workers", "2", "--out", "sweep")
    assert (user / "sweep" / "results.parquet").is_file()
    sh(smcspo, "secure", "init", "pki")
    secure = run_json("--secure", "pki", "--duration", "0.5", "--no-record")
    assert secure["status"] == "completed"
    # the caches went to the user's cache directory; nothing was written in site-packages or build/
    assert any(p.suffix == ".so" for p in (cache / "native").iterdir())
    assert list((cache / "fmu").rglob("*.fmu"))
    assert _files(site) == site_before, sorted(_files(site) ^ site_before)[:20]
    assert list((user / "build").iterdir()) == []
    # and pip uninstall leaves nothing of ours behind
    p = subprocess.run([str(py), "-m", "pip", "uninstall", "-y", "-q", "smcspo-cosim"], capture_output=True,
                       text=True, timeout=120, env=env)
    assert p.returncode == 0, p.stderr
    left = sorted(n.name for n in site.iterdir() if n.name.lower().startswith(("smcspo", "build")))
    assert left == []
