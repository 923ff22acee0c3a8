"""The per-step wire codec in C (``protocol_native.c``): built on first use, else the Python codec.

:class:`~orchestrator.runtime.protocol_codec.Codec`'s per-step paths (SAMPLE and COMMAND,
encoded and decoded) each make one call into this CPython extension module when it is
available: the same rules and the same bytes as the Python paths beside them, which remain
the reference and the fallback (``tests/test_protocol_native.py`` holds the two equal on every
rule of docs/protocol.md and on random messages). Why C: in a running step a Python fast path
that takes 3 us in a warm loop took 15-30 us (the caches are cold after the transport's own
work; numpy's calls cost most), so the codec cost about as much as the network round trip
(docs/protocol.md, Performance).

The module is compiled with the project's C compiler against this interpreter's headers
(``sysconfig``'s ``include``) and cached under the build root
(:func:`common.buildcache.build_root`), keyed by a hash of the source, the flags and the
interpreter's ABI; concurrent builds are serialised by a file lock. Without a compiler, without
``Python.h`` (Debian: ``apt-get install python3-dev``), on a big-endian host, or with
``SMCSPO_WIRE_CODEC=python`` in the environment, :func:`load` returns None and the Python codec
runs (:func:`status` says why).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.machinery
import importlib.util
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

from smcspo.common.buildcache import build_root, compiler, file_lock

SOURCE = Path(__file__).with_name("protocol_native.c")
MODULE = "_smcspo_wire"
CFLAGS = ("-O2", "-shared", "-fPIC", "-std=gnu99", "-Wall", "-Wextra", "-fno-strict-aliasing")
#: ``SMCSPO_WIRE_CODEC=python`` keeps the Python codec (``native``, the default: C where it builds).
ENV = "SMCSPO_WIRE_CODEC"


def module_path() -> Path:
    """Where the compiled module is cached (its name carries the hash of source, flags and ABI)."""
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    h = hashlib.sha256(SOURCE.read_bytes() + " ".join(CFLAGS).encode() + suffix.encode()
                       + sys.version.encode()).hexdigest()[:16]
    return build_root() / "native" / f"{MODULE}-{h}{suffix}"


def _build(path: Path) -> str | None:
    """Compile the module to ``path``; None, or why it could not be built."""
    cc = compiler()
    if cc is None:
        return "no C compiler (install gcc: apt-get install gcc)"
    include = sysconfig.get_paths().get("include") or ""
    if not (Path(include) / "Python.h").is_file():
        return f"no Python.h in {include or '(unknown)'} (Debian: apt-get install python3-dev)"
    path.parent.mkdir(parents=True, exist_ok=True)
    with file_lock(path.parent / f"{MODULE}.lock"):
        if path.is_file():  # built by another process while we waited
            return None
        tmp = path.with_name(f"{MODULE}.{os.getpid()}.tmp.so")
        cmd = [cc, *CFLAGS, f"-I{include}", str(SOURCE), "-o", str(tmp)]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        except OSError as exc:
            return f"cannot run the C compiler {cc!r}: {exc}"
        if proc.returncode != 0:
            tmp.unlink(missing_ok=True)
            tail = " | ".join((proc.stdout + proc.stderr).strip().splitlines()[-3:])
            return f"compiling {SOURCE.name} failed (exit {proc.returncode}): {tail}"
        os.replace(tmp, path)
    return None


@functools.lru_cache(maxsize=None)
def _load() -> tuple[object | None, str]:
    if os.environ.get(ENV, "native").strip().lower() == "python":
        return None, f"{ENV}=python"
    if sys.byteorder != "little":
        return None, "a big-endian host (the wire is little-endian)"
    try:
        path = module_path()
        if not path.is_file():
            why = _build(path)
            if why is not None:
                return None, why
        spec = importlib.util.spec_from_file_location(MODULE, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    except (OSError, ImportError) as exc:
        return None, f"cannot build or load {SOURCE.name}: {exc}"
    return mod, "native"


def load():
    """The compiled module (functions ``decode_into``, ``encode``, ``finish``), or None."""
    return _load()[0]


def status() -> str:
    """``"native"`` when the C codec serves, else why the Python codec does."""
    return _load()[1]
