"""Build FMI co-simulation FMUs from C sources with cmake + gcc (generic, cached).

One function, :func:`build_fmu`, turns a directory of C sources into an
``.fmu`` file: cmake configure -> cmake build -> zip the shared library with
``modelDescription.xml`` under ``binaries/<platform>/``. It is used for our
robot-arm plant FMU (``fmu/arm``, see :func:`build_arm_fmu`) and is meant to
be reused as is for any other FMU of the project (the controller FMU).

The source directory's contract
-------------------------------
``source_dir/CMakeLists.txt`` must build a **shared library target named
``${FMI_MODEL_IDENTIFIER}``** (no ``lib`` prefix: set
``set_target_properties(${FMI_MODEL_IDENTIFIER} PROPERTIES PREFIX "")``). The
builder passes these cache variables:

``FMI_MODEL_IDENTIFIER``
    The model identifier (also the library's file name without ``.so``).
``FMI_HEADERS_DIR``
    The directory holding the FMI headers fmpy ships
    (``fmi2Functions.h``, ``fmi3Functions.h``, ...): ``<fmpy>/c-code``.
``CMAKE_BUILD_TYPE``
    ``Release``.
``CMAKE_LIBRARY_OUTPUT_DIRECTORY``
    Where the builder picks the library up from.
plus any ``extra_cmake_defs`` the caller gives.

``modelDescription.xml`` is ``source_dir/modelDescription.xml`` unless the
caller passes ``model_description`` (a path, e.g. a generated one). Its
``fmiVersion`` picks the binaries folder (``linux64`` for FMI 2.0,
``x86_64-linux`` for FMI 3.0).

Caching: the build is skipped when the output ``.fmu`` exists and a hash of
every input (all files under ``source_dir``, the model description, the
extra definitions and files, the FMI headers, this builder's version) equals
the one recorded at the last build. Build trees go under
``<build>/fmu-build/<model_identifier>/``, FMUs under ``<build>/fmu/`` by
default, where ``<build>`` is ``$SMCSPO_BUILD_DIR`` or ``<repo>/build``
(git-ignored). Concurrent builds of the same FMU are serialised by a file lock.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from smcspo.common.errors import FmuError
from smcspo.common.buildcache import build_root, file_lock

#: Bump when the build recipe changes, so cached FMUs are rebuilt.
BUILDER_VERSION = "2"

REPO_ROOT = Path(__file__).resolve().parents[1]
#: Root of all build output: ``$SMCSPO_BUILD_DIR`` if set, else ``<repo>/build``.
BUILD_DIR = build_root()
#: Default directory of the built ``.fmu`` files.
DEFAULT_OUT_DIR = BUILD_DIR / "fmu"
#: Default root of the cmake build trees.
DEFAULT_BUILD_ROOT = BUILD_DIR / "fmu-build"
#: Sources of our robot-arm plant FMU.
ARM_SOURCE_DIR = REPO_ROOT / "fmu" / "arm"

_INSTALL_HINT = "install them with: apt-get install cmake gcc libc6-dev"
_SKIP_DIRS = {"__pycache__", ".git", "build"}


def fmi_headers_dir() -> Path:
    """The directory of the FMI 2.0/3.0 C headers fmpy ships (``<fmpy>/c-code``)."""
    try:
        import fmpy
    except ImportError as exc:  # pragma: no cover - fmpy is a dependency
        raise FmuError("fmpy is not installed; it provides the FMI headers: pip install fmpy") from exc
    path = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (path / "fmi2Functions.h").is_file():
        raise FmuError(f"fmpy's FMI headers are missing: no fmi2Functions.h in {path}; reinstall fmpy")
    return path


def check_toolchain() -> dict[str, str]:
    """Return the paths of ``cmake`` and the C compiler; raise :class:`FmuError` if missing."""
    found = {"cmake": shutil.which("cmake"), "cc": shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")}
    missing = [name for name, path in found.items() if not path]
    if missing:
        names = ", ".join("a C compiler (gcc)" if m == "cc" else m for m in missing)
        raise FmuError(f"cannot build FMUs from source: {names} not found on PATH; {_INSTALL_HINT}")
    return {k: str(v) for k, v in found.items()}


def _fmi_version(model_description: bytes, where: Path) -> str:
    m = re.search(rb'fmiVersion\s*=\s*"([^"]+)"', model_description)
    if not m:
        raise FmuError(f"{where}: no fmiVersion attribute in the model description")
    return m.group(1).decode()


def _platform_folder(fmi_version: str) -> str:
    import fmpy

    if fmi_version.startswith("3."):
        return fmpy.platform_tuple
    if fmi_version == "2.0":
        return fmpy.platform
    raise FmuError(f"unsupported fmiVersion {fmi_version!r}: the builder makes FMI 2.0 and 3.0 FMUs")


def _shared_lib_suffix() -> str:
    return {"darwin": ".dylib", "win32": ".dll"}.get(sys.platform, ".so")


#: The CMake include the CMakeLists.txt of our FMUs share, in the folder above their own.
COMMON_CMAKE = "fmu_common.cmake"
#: The C includes the FMI 3.0 interfaces of our FMUs share (the logging and refusals every one
#: writes alike, and the functions none supports), in ``fmu/``; each FMU carries a copy in its sources/.
SHARED_FMI3_INCLUDES = {name: REPO_ROOT / "fmu" / name for name in ("fmi3_common.inc", "fmi3_unsupported.inc")}


def fmu_source_file(name: str, own_dir: Path) -> Path:
    """Where the FMU source ``name`` is: one of :data:`SHARED_FMI3_INCLUDES`, else in ``own_dir``."""
    return SHARED_FMI3_INCLUDES.get(name, own_dir / name)


def _hash_inputs(source_dir: Path, model_description: bytes, defs: Mapping[str, str],
                 extra_files: Mapping[str, Path], model_identifier: str) -> str:
    h = hashlib.sha256()
    h.update(f"builder={BUILDER_VERSION};id={model_identifier};py={sys.platform}\n".encode())
    for root, dirs, files in os.walk(source_dir):
        dirs[:] = sorted(d for d in dirs if d not in _SKIP_DIRS)
        for name in sorted(files):
            if name.endswith((".pyc", ".fmu", ".so", ".o")):
                continue
            p = Path(root) / name
            h.update(str(p.relative_to(source_dir)).encode() + b"\0" + p.read_bytes() + b"\0")
    common = source_dir.parent / COMMON_CMAKE  # the CMake include our FMUs share
    if common.is_file():
        h.update(b"common\0" + common.read_bytes() + b"\0")
    h.update(b"md\0" + model_description)
    for k in sorted(defs):
        h.update(f"def {k}={defs[k]}\n".encode())
        v = Path(str(defs[k]))
        if v.is_dir():  # a generated include dir: hash its contents too
            for p in sorted(v.iterdir()):
                if p.is_file():
                    h.update(p.name.encode() + b"\0" + p.read_bytes())
    for k in sorted(extra_files):
        h.update(f"file {k}\0".encode() + Path(extra_files[k]).read_bytes())
    headers = fmi_headers_dir()
    for p in sorted(headers.glob("*.h")):
        h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


def _run(cmd: list[str], cwd: Path, what: str, model_identifier: str) -> None:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise FmuError(f"building FMU {model_identifier!r}: cannot run {cmd[0]!r} ({exc}); {_INSTALL_HINT}") from exc
    if proc.returncode != 0:
        lines = (proc.stdout + "\n" + proc.stderr).strip().splitlines()
        tail = "\n".join(lines[-25:])
        raise FmuError(
            f"building FMU {model_identifier!r}: {what} failed (exit {proc.returncode}); "
            f"command: {' '.join(cmd)}\nlast lines of its output:\n{tail}"
        )


def build_fmu(
    source_dir: str | Path,
    model_identifier: str,
    out_dir: str | Path | None = None,
    *,
    model_description: str | Path | None = None,
    extra_cmake_defs: Mapping[str, str] | None = None,
    extra_files: Mapping[str, str | Path] | None = None,
    build_dir: str | Path | None = None,
    force: bool = False,
) -> Path:
    """Build ``<out_dir>/<model_identifier>.fmu`` from C sources; return its path.

    Parameters
    ----------
    source_dir : path
        Directory with ``CMakeLists.txt`` (see the module docstring for its contract).
    model_identifier : str
        The FMU's model identifier: the shared library's name and the ``.fmu``'s stem.
        Must equal ``modelIdentifier`` in the model description.
    out_dir : path, optional
        Where the ``.fmu`` goes; default ``<build>/fmu`` (see the module docstring).
    model_description : path, optional
        The ``modelDescription.xml`` to package; default ``source_dir/modelDescription.xml``.
    extra_cmake_defs : mapping, optional
        More ``-D NAME=VALUE`` cache definitions (values hashed; a value that
        is a directory has its files hashed too, e.g. a generated include dir).
    extra_files : mapping, optional
        ``{path inside the FMU: file}`` added to the archive (e.g. ``"documentation/index.html"``).
    build_dir : path, optional
        cmake build tree; default ``<build>/fmu-build/<model_identifier>``.
    force : bool
        Rebuild even if the cache says the FMU is up to date.

    Returns
    -------
    pathlib.Path
        The ``.fmu`` file.

    Raises
    ------
    FmuError
        cmake or gcc missing (says how to install them), the sources or the model
        description missing, or the build failing (with the compiler's last lines).
    """
    source_dir = Path(source_dir).resolve()
    if not (source_dir / "CMakeLists.txt").is_file():
        raise FmuError(f"building FMU {model_identifier!r}: no CMakeLists.txt in {source_dir}")
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", model_identifier):
        raise FmuError(f"model identifier {model_identifier!r} is not a C identifier")
    md_path = Path(model_description) if model_description is not None else source_dir / "modelDescription.xml"
    if not md_path.is_file():
        raise FmuError(f"building FMU {model_identifier!r}: model description {md_path} not found")
    md_bytes = md_path.read_bytes()
    if f'modelIdentifier="{model_identifier}"'.encode() not in md_bytes:
        raise FmuError(
            f"building FMU {model_identifier!r}: {md_path} does not declare "
            f'modelIdentifier="{model_identifier}"'
        )
    fmi_version = _fmi_version(md_bytes, md_path)
    platform_folder = _platform_folder(fmi_version)
    defs = {k: str(v) for k, v in (extra_cmake_defs or {}).items()}
    files = {k: Path(v) for k, v in (extra_files or {}).items()}
    for k, v in files.items():
        if not v.is_file():
            raise FmuError(f"building FMU {model_identifier!r}: extra file {v} (for {k}) not found")

    out_dir = Path(out_dir) if out_dir is not None else DEFAULT_OUT_DIR
    build_dir = Path(build_dir) if build_dir is not None else DEFAULT_BUILD_ROOT / model_identifier
    fmu_path = (out_dir / f"{model_identifier}.fmu").resolve()
    digest = _hash_inputs(source_dir, md_bytes, defs, files, model_identifier)
    stamp_path = build_dir / "smcspo-build-stamp.json"
    if not force and fmu_path.is_file() and stamp_path.is_file():
        try:
            stamp = json.loads(stamp_path.read_text())
        except (OSError, ValueError):
            stamp = {}
        if stamp.get("hash") == digest and stamp.get("fmu") == str(fmu_path):
            return fmu_path

    tools = check_toolchain()
    build_dir.mkdir(parents=True, exist_ok=True)
    with file_lock(build_dir / "smcspo-build.lock"):
        # another process may have finished the same build while we waited
        if not force and fmu_path.is_file() and stamp_path.is_file():
            try:
                if json.loads(stamp_path.read_text()).get("hash") == digest:
                    return fmu_path
            except (OSError, ValueError):
                pass
        _build_locked(tools, source_dir, build_dir, model_identifier, defs, md_bytes, platform_folder,
                      files, out_dir, fmu_path)
        stamp_path.write_text(json.dumps({"hash": digest, "fmu": str(fmu_path)}))
    return fmu_path


def _build_locked(tools, source_dir, build_dir, model_identifier, defs, md_bytes, platform_folder,
                  files, out_dir, fmu_path) -> None:
    lib_dir = build_dir / "lib"
    configure = [
        tools["cmake"], "-S", str(source_dir), "-B", str(build_dir),
        f"-DFMI_MODEL_IDENTIFIER={model_identifier}",
        f"-DFMI_HEADERS_DIR={fmi_headers_dir()}",
        "-DCMAKE_BUILD_TYPE=Release",
        f"-DCMAKE_LIBRARY_OUTPUT_DIRECTORY={lib_dir}",
        f"-DCMAKE_C_COMPILER={tools['cc']}",
    ] + [f"-D{k}={v}" for k, v in sorted(defs.items())]
    _run(configure, build_dir, "cmake configure", model_identifier)
    _run([tools["cmake"], "--build", str(build_dir), "--parallel", "2"], build_dir, "cmake build", model_identifier)
    lib = lib_dir / f"{model_identifier}{_shared_lib_suffix()}"
    if not lib.is_file():
        raise FmuError(
            f"building FMU {model_identifier!r}: the build finished but {lib} is missing; the CMakeLists.txt "
            f"must build a SHARED library target named ${{FMI_MODEL_IDENTIFIER}} with PREFIX \"\""
        )

    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = fmu_path.with_suffix(".fmu.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", md_bytes)
        zf.write(lib, f"binaries/{platform_folder}/{lib.name}")
        for arcname, path in sorted(files.items()):
            zf.write(path, arcname)
    os.replace(tmp, fmu_path)


# --------------------------------------------------------------------------- our arm FMU

def arm_model_identifier(robot: str) -> str:
    """The model identifier of our arm FMU for ``robot``: ``<key>_arm`` (``kuka_iiwa`` ->
    ``kuka_iiwa_arm``; a URDF arm's key carries its content hash, ``panda_9c27cf8463_arm``,
    so an edited URDF gets its own FMU and build tree)."""
    return f"{_robot(robot).key}_arm"


def arm_urdf_path(robot: str) -> Path:
    """The URDF the arm FMU of ``robot`` is generated from: the robot registry's
    (:func:`plant.robots.get_robot`), the same file the PyBullet plant loads."""
    return Path(_robot(robot).urdf_path)


def _robot(robot: str):
    from smcspo.common.errors import PlantError
    from smcspo.plant.robots import KNOWN_ROBOTS, get_robot, is_urdf_spec

    if robot not in KNOWN_ROBOTS and not is_urdf_spec(robot):
        raise FmuError(f"unknown robot {robot!r} for the arm FMU; known: {', '.join(KNOWN_ROBOTS)} "
                       "(or the path of a URDF file, ending in .urdf)")
    try:
        return get_robot(robot)
    except PlantError as exc:
        raise FmuError(f"arm FMU: {exc}") from None


@dataclass(frozen=True)
class ArmBuild:
    """What :func:`build_arm_fmu` produced.

    Attributes
    ----------
    fmu : Path
        The co-simulation FMU (``<robot>_arm.fmu`` for FMI 2.0,
        ``<robot>_arm_fmi3.fmu`` for FMI 3.0).
    dynamics_lib : Path
        The same dynamics code as a plain shared library (``arm_*`` C functions,
        for tests via ctypes; not part of the FMU).
    """

    fmu: Path
    dynamics_lib: Path


def build_arm_fmu(robot: str, out_dir: str | Path | None = None, *, fmi_version: str = "2.0",
                  scalars: bool = False, force: bool = False) -> ArmBuild:
    """Generate the parameters of ``robot``'s arm FMU from its URDF and build it.

    Parameters
    ----------
    robot : str
        A registry name (``"kuka_iiwa"``, ``"indy7"``) or a URDF path
        (:func:`plant.robots.get_robot`).
    out_dir : path, optional
        Where the ``.fmu`` goes (default ``<build>/fmu``).
    fmi_version : "2.0" or "3.0"
        Interface of the FMU; the model is the same.
    scalars : bool
        FMI 3.0 only: every element a scalar variable (``q_1`` ...;
        ``<robot>_arm_fmi3_scalars.fmu``) instead of one array per block
        (``<robot>_arm_fmi3.fmu``), for masters without FMI 3.0 arrays.
    force : bool
        Rebuild even when the cache says it is up to date.

    Returns the ``.fmu`` path and the test-only dynamics library. Cached like
    :func:`build_fmu`. The FMU carries its complete C sources under ``sources/``
    (the generated ``arm_params.h`` included; FMI 2.0 lists them in
    ``<SourceFiles>``, FMI 3.0 in ``sources/buildDescription.xml``), so a master
    can build a binary for its own platform from them.
    """
    from smcspo.fmu.arm_model import (ARM_HEADERS, ARM_SOURCES, FMI3_SCALARS_SUFFIX, FMI3_SUFFIX,
                                      generate_arm_sources, load_chain)

    if fmi_version not in ("2.0", "3.0"):
        raise FmuError(f"fmi_version must be '2.0' or '3.0', got {fmi_version!r}")
    if scalars and fmi_version != "3.0":
        raise FmuError("scalars: the scalar variant is an FMI 3.0 one (FMI 2.0 has only scalar variables)")
    urdf = arm_urdf_path(robot)
    if not urdf.is_file():
        raise FmuError(f"URDF of robot {robot!r} not found at {urdf}")
    base_id = arm_model_identifier(robot)
    suffix = "" if fmi_version == "2.0" else FMI3_SCALARS_SUFFIX if scalars else FMI3_SUFFIX
    model_identifier = f"{base_id}{suffix}"
    build_dir = DEFAULT_BUILD_ROOT / model_identifier
    gen_dir = DEFAULT_BUILD_ROOT / f"{base_id}-generated"
    with _locked_dir(DEFAULT_BUILD_ROOT, f"{base_id}-generated.lock"):
        generate_arm_sources(load_chain(urdf), base_id, gen_dir)
    tag = "" if fmi_version == "2.0" else "3s" if scalars else "3"
    md = gen_dir / f"modelDescription{tag}.xml"
    defs = {"ARM_GENERATED_DIR": str(gen_dir), "ARM_FMI_VERSION": fmi_version[0],
            "ARM_FMI3_SCALARS": "ON" if scalars else "OFF"}
    extra = {f"sources/{name}": fmu_source_file(name, gen_dir if name == "arm_params.h" else ARM_SOURCE_DIR)
             for name in ARM_SOURCES[fmi_version] + ARM_HEADERS[fmi_version]}
    if fmi_version == "3.0":
        extra["sources/buildDescription.xml"] = gen_dir / f"buildDescription{tag}.xml"
    lib = build_dir / "lib" / f"{model_identifier}_dynamics{_shared_lib_suffix()}"
    fmu = build_fmu(ARM_SOURCE_DIR, model_identifier, out_dir, model_description=md,
                    extra_cmake_defs=defs, extra_files=extra, build_dir=build_dir, force=force)
    if not lib.is_file():  # cached FMU from an older tree: rebuild once
        fmu = build_fmu(ARM_SOURCE_DIR, model_identifier, out_dir, model_description=md,
                        extra_cmake_defs=defs, extra_files=extra, build_dir=build_dir, force=True)
    return ArmBuild(fmu=fmu, dynamics_lib=lib)


@contextlib.contextmanager
def _locked_dir(root: Path, name: str):
    root.mkdir(parents=True, exist_ok=True)
    with file_lock(root / name):
        yield
