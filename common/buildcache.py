"""Where native builds go, and the lock that serialises them.

Every build of ours (the native controller kernel, the arm plant FMUs, the
controller FMU) writes below one root, :func:`build_root`, and serialises on
:func:`file_lock` so concurrent processes never see a half-written library.
Standard library only.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

#: The root of the package ``smcspo``: the source checkout in a development install, the
#: installed package folder (``site-packages/smcspo``) from a wheel. The C sources live below it.
REPO_ROOT = Path(__file__).resolve().parents[1]


def is_checkout(root: Path = REPO_ROOT) -> bool:
    """True when the package runs from its source checkout (``pip install -e .``), not a wheel."""
    return (root / "pyproject.toml").is_file() and (root / "tests").is_dir()


def build_root() -> Path:
    """The root of every build output and cache (native kernels, FMUs, identified robots).

    ``$SMCSPO_CACHE_DIR`` when set (``$SMCSPO_BUILD_DIR``, its older name, too); else
    ``<checkout>/build`` in a source checkout; else the user's cache directory
    (``platformdirs.user_cache_dir("smcspo")``: ``~/.cache/smcspo`` on Linux). Never a folder
    inside an installed package: ``pip uninstall`` leaves nothing behind there.
    """
    env = os.environ.get("SMCSPO_CACHE_DIR") or os.environ.get("SMCSPO_BUILD_DIR")
    if env:
        return Path(env)
    if is_checkout():
        return REPO_ROOT / "build"
    import platformdirs

    return Path(platformdirs.user_cache_dir("smcspo", appauthor=False))


def compiler() -> str | None:
    """Path of the C compiler (``$CC``, else ``gcc``, else ``cc``), or None."""
    return shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")


@contextlib.contextmanager
def file_lock(path: Path):
    """An exclusive advisory lock on ``path``, held for the ``with`` block.

    Concurrent processes share the build root; every build under
    :func:`build_root` takes this lock on its own lock file first.
    """
    with open(path, "a+") as fh:
        try:
            import fcntl

            fcntl.flock(fh, fcntl.LOCK_EX)
        except ImportError:  # pragma: no cover - non-POSIX
            pass
        yield
