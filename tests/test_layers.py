"""The module layers hold: imports point only downward, and foreign APIs stay in their adapters.

Layers, top to bottom (docs/architecture.md):

    smcspo.__main__ (``python -m smcspo``)
    smcspo (the package's __init__: re-exports the Python API)
    orchestrator.api (the Python API)
    orchestrator.commands
    orchestrator.experiments | orchestrator.bench
    orchestrator.recording
    orchestrator.runtime
    fmu
    plant | controller
    common

A module may import its own package and any layer below it; packages on the
same row do not import each other. Every import counts, also one inside a
function. ``controller`` imports none of Zenoh, PyBullet, fmpy or Rerun, and
only ``orchestrator.runtime`` imports Zenoh, only ``plant.mujoco_plant`` MuJoCo. Every part is a subpackage of the one
installed package ``smcspo`` (``smcspo.controller``, ...); the layers below are named without
that prefix, and a bare ``import controller`` (the old top-level names) is a violation.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "controller", "plant", "fmu", "orchestrator")

#: Layer groups and their rank (higher may import lower).
LAYERS: dict[str, int] = {
    "common": 0,
    "orchestrator": 0,  # the package itself holds only __version__
    "controller": 1,
    "plant": 1,
    "fmu": 2,
    "orchestrator.runtime": 3,
    "orchestrator.recording": 4,
    "orchestrator.experiments": 5,
    "orchestrator.bench": 5,
    "orchestrator.commands": 6,
    "orchestrator.api": 7,  # the Python API (docs/api.md), re-exported by the package itself
    "": 8,  # the package smcspo itself: __init__.py at the repository root
    "__main__": 9,  # `python -m smcspo` runs the CLI
}
PREFIX = "smcspo"
FOREIGN_FORBIDDEN_IN_CONTROLLER = ("zenoh", "pybullet", "pybullet_data", "fmpy", "rerun", "mujoco")
#: Foreign APIs behind one chokepoint module each: the only module that may import them.
CHOKEPOINTS = {"mujoco": "smcspo.plant.mujoco_plant", "mcap": "smcspo.orchestrator.recording.mcap_export",
               "mcap_ros2": "smcspo.orchestrator.recording.mcap_export"}


def group_of(module: str) -> str:
    """The layer group of a dotted module name: the longest key of :data:`LAYERS` it starts with."""
    if module == PREFIX:
        return ""
    if not module.startswith(PREFIX + "."):
        raise KeyError(module)
    module = module[len(PREFIX) + 1:]
    best = None
    for g in LAYERS:
        if g and (module == g or module.startswith(g + ".")) and len(g) > len(best or ""):
            best = g
    if best is None:
        raise KeyError(module)
    return best


def module_name(path: Path, root: Path = ROOT) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = [PREFIX, *rel.parts]
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """Every ``(line, imported module)`` in ``source``, relative imports resolved."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            # ``from pkg import submodule`` imports the submodule too
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
    return out


def ours(name: str) -> bool:
    return name.split(".")[0] == PREFIX


def resolve(name: str, known: set[str]) -> str | None:
    """The module of ours that ``name`` names (``pkg.mod.attr`` -> ``pkg.mod``), or None."""
    while name:
        if name in known:
            return name
        name = name.rpartition(".")[0]
    return None


def violations(files: dict[str, tuple[str, bool]]) -> list[str]:
    """Layer violations among ``{module: (source, is_package)}``."""
    known = set(files)
    bad = []
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, (src, is_pkg) in files.items():
        g = group_of(mod)
        for line, name in imports_of(src, mod, is_pkg):
            top = name.split(".")[0]
            if top in PACKAGES:
                bad.append(f"{mod}:{line} imports {name}: the old top-level name; import {PREFIX}.{name}")
            if g == "controller" and top in FOREIGN_FORBIDDEN_IN_CONTROLLER:
                bad.append(f"{mod}:{line} imports {name}: the controller core imports no foreign API")
            if top == "zenoh" and group_of(mod) != "orchestrator.runtime":
                bad.append(f"{mod}:{line} imports zenoh outside orchestrator.runtime")
            if top in CHOKEPOINTS and mod != CHOKEPOINTS[top]:
                bad.append(f"{mod}:{line} imports {top} outside its chokepoint {CHOKEPOINTS[top]}")
            if not ours(name):
                continue
            target = resolve(name, known)
            if target is None or target == mod:
                continue
            tg = group_of(target)
            if tg != g and target != f"{PREFIX}.orchestrator" and LAYERS[tg] >= LAYERS[g]:
                bad.append(f"{mod}:{line} imports {target} ({tg} is not below {g})")
            graph[mod].add(target)
    bad += [f"circular import: {' -> '.join(c)}" for c in cycles(graph)]
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Import cycles between modules (package ``__init__`` -> own submodule edges excluded)."""
    edges = {m: {t for t in ts if not t.startswith(m + ".")} for m, ts in graph.items()}
    found, state, stack = [], {}, []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in sorted(edges.get(m, ())):
            if state.get(t) == 1:
                found.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)
    return found


def project_files() -> dict[str, tuple[str, bool]]:
    files = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if "build" in path.relative_to(ROOT).parts:
                continue
            files[module_name(path)] = (path.read_text(), path.name == "__init__.py")
    for name in ("__init__.py", "__main__.py"):
        files[module_name(ROOT / name)] = ((ROOT / name).read_text(), name == "__init__.py")
    return files


def test_the_project_keeps_its_layers():
    files = project_files()
    assert len(files) > 40  # the scan found the tree
    assert violations(files) == []


@pytest.mark.parametrize("mod, src, expect", [
    ("smcspo.plant.base", "from smcspo.orchestrator.runtime.protocol import X\n", "not below plant"),
    ("smcspo.controller.es", "def f():\n    import smcspo.plant.base\n", "not below controller"),
    ("smcspo.controller.es", "import pybullet\n", "imports no foreign API"),
    ("smcspo.fmu.arm_build", "import zenoh\n", "zenoh outside orchestrator.runtime"),
    ("smcspo.plant.pybullet_plant", "def f():\n    import mujoco\n", "mujoco outside its chokepoint"),
    ("smcspo.orchestrator.runtime.protocol", "from smcspo.orchestrator.recording import Recorder\n", "not below"),
    ("smcspo.orchestrator.bench.lockstep", "from smcspo.orchestrator.experiments import paper\n", "not below"),
    ("smcspo.orchestrator.commands.run", "import smcspo\n", "not below"),
    ("smcspo.plant.base", "from common.errors import X\n", "the old top-level name"),
])
def test_the_checker_catches_each_kind_of_violation(mod, src, expect):
    files = {"smcspo.plant.base": ("", False), "smcspo.orchestrator.runtime.protocol": ("", False),
             "smcspo.orchestrator.recording": ("", True), "smcspo.orchestrator.experiments.paper": ("", False),
             "smcspo.orchestrator.experiments": ("", True), "smcspo.controller.es": ("", False),
             "smcspo.fmu.arm_build": ("", False), "smcspo.orchestrator.bench.lockstep": ("", False),
             "smcspo.orchestrator.commands.run": ("", False), "smcspo": ("", True),
             "smcspo.plant.pybullet_plant": ("", False)}
    files[mod] = (src, False)
    found = violations(files)
    assert any(expect in v for v in found), found


def test_the_checker_finds_a_cycle_inside_a_package():
    files = {"smcspo.controller.a": ("from smcspo.controller import b\n", False),
             "smcspo.controller.b": ("import smcspo.controller.a\n", False)}
    assert any("circular" in v for v in violations(files))


def test_relative_imports_are_resolved():
    assert ("smcspo.orchestrator.runtime.protocol" in
            [n for _, n in imports_of("from .protocol import X\n", "smcspo.orchestrator.runtime.scenario", False)])
