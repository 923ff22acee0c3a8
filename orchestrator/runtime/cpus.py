"""Where the participants run: one CPU each (Linux affinity), chosen so that runs do not pile up.

The lock-step exchange runs one participant at a time, so the plant and the
controller gain from a CPU each: their caches stay theirs and the scheduler
never migrates them (measured on 2 cores, default scenario: 3,196-3,248
steps/s pinned against 2,714-2,749 unpinned; docs/protocol.md, Performance).

``runtime.pin_cpus`` (scenario) and ``--cpus`` (``smcspo plant`` /
``smcspo controller``):

- ``"auto"`` (default; not in ``--realtime`` runs, see :func:`participant_cpus`):
  each participant `smcspo run` starts on this machine claims a CPU that no other participant on this
  machine holds: an exclusive
  ``flock`` on ``<tmp>/smcspo-cpus/cpu<N>.lock`` (the folder: ``$SMCSPO_CPU_CLAIMS_DIR`` if set,
  so tests and separate groups of runs can keep their claims apart), held for the process's life
  (the kernel drops it when the process ends, also on a crash). The plant and
  the controller of one run so get two different CPUs, and several runs at
  once spread over the machine; when every CPU is claimed, or this process
  may use only one, the participant stays unpinned.
- ``"off"``: nobody is pinned.
- ``[plant_cpu, controller_cpu]`` / ``--cpus LIST``: those CPUs, no claim.

Participants started on another host (launcher hosts) or by hand (``--join``)
are pinned only if their own command line says so.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from smcspo.common.errors import ParticipantError, ScenarioError

#: Where the CPU claims live (one lock file per CPU, shared by every user's runs).
CLAIM_DIR = Path(tempfile.gettempdir()) / "smcspo-cpus"
#: Environment variable naming another claims folder (read at each claim; a test sets its own).
CLAIM_DIR_ENV = "SMCSPO_CPU_CLAIMS_DIR"


def claims_folder() -> Path:
    """The claims folder: ``$SMCSPO_CPU_CLAIMS_DIR`` or :data:`CLAIM_DIR`."""
    env = os.environ.get(CLAIM_DIR_ENV)
    return Path(env) if env else CLAIM_DIR

_held: list[int] = []  # file descriptors of this process's claims (closing one releases it)


def cpu_list(text: str) -> tuple[int, ...] | str:
    """Parse ``--cpus``: ``auto`` or a CPU list (``0``, ``0,2``, ``2-3``); argparse reports a bad one."""
    if text.strip() == "auto":
        return "auto"
    cpus: set[int] = set()
    try:
        for part in text.split(","):
            lo, sep, hi = part.strip().partition("-")
            a = int(lo)
            b = int(hi) if sep else a
            if a < 0 or b < a:
                raise ValueError(part)
            cpus.update(range(a, b + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a CPU list (auto, or CPU numbers >= 0, e.g. 0 or 0,2 or 2-3)") from None
    return tuple(sorted(cpus))


def add_cpu_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cpus", type=cpu_list, metavar="LIST",
                   help="run this process on these CPUs only (Linux affinity), e.g. 1 or 2-3, or `auto`: "
                        "a CPU no other participant here holds (what `smcspo run` passes: runtime.pin_cpus)")


def allowed_cpus() -> list[int]:
    """The CPUs this process may run on (sorted); empty where Linux affinity is missing."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return []


def _set_affinity(cpus: tuple[int, ...]) -> None:
    try:  # every thread already running (numpy's BLAS pool, say); later ones (Zenoh's) inherit it
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            os.sched_setaffinity(tid, cpus)
        except OSError:  # a thread that just ended
            pass
    os.sched_setaffinity(0, cpus)


def claim_cpu(claim_dir: Path | None = None) -> int | None:
    """Pin this process to the first allowed CPU that no other process holds; return it, or None.

    None (nothing changed) when this process may use fewer than two CPUs or
    every one is held. The claim lasts until the process ends.
    """
    import fcntl

    cpus = allowed_cpus()
    if len(cpus) < 2:
        return None
    d = Path(claim_dir) if claim_dir is not None else claims_folder()
    try:
        if not d.is_dir():
            d.mkdir(exist_ok=True)
            os.chmod(d, 0o1777)  # every user's runs claim here (sticky, as /tmp; mkdir's mode is umasked)
    except OSError:
        if not d.is_dir():
            return None  # no place for claims (read-only tmp): stay unpinned
    for c in cpus:
        try:
            fd = os.open(d / f"cpu{c}.lock", os.O_RDONLY | os.O_CREAT, 0o666)
        except OSError:
            continue  # another user's file we cannot open: treat as held
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _held.append(fd)
        _set_affinity((c,))
        return c
    return None


def apply_cpu_affinity(cpus: tuple[int, ...] | str | None, who: str) -> int | tuple[int, ...] | None:
    """Pin this process (and the threads it starts later: Zenoh's) as ``--cpus`` says.

    ``None``: nothing. ``"auto"``: :func:`claim_cpu`. A tuple: those CPUs
    (ParticipantError naming the missing ones if this process may not use
    them). Returns what was applied (None: unpinned).
    """
    if not cpus:
        return None
    if not hasattr(os, "sched_setaffinity"):
        raise ParticipantError(f"{who}: --cpus needs Linux CPU affinity, which this system lacks; leave it out")
    if cpus == "auto":
        return claim_cpu()
    allowed = set(allowed_cpus())
    if not set(cpus) <= allowed:
        raise ParticipantError(f"{who}: --cpus {','.join(map(str, cpus))}: CPU(s) "
                               f"{','.join(map(str, sorted(set(cpus) - allowed)))} not available to this "
                               f"process (available: {','.join(map(str, sorted(allowed)))})")
    _set_affinity(tuple(cpus))
    return tuple(cpus)


def participant_cpus(scn, realtime: bool = False) -> dict[str, int | str]:
    """The ``--cpus`` of each participant `smcspo run` starts on this machine (``runtime.pin_cpus``).

    ``"auto"``: ``"auto"`` for the plant and the controller when this process
    may use at least two CPUs and the run is not ``realtime``; ``"off"``:
    none; a pair: those CPUs, checked here (ScenarioError naming the missing
    ones). Participants started on another host (launcher hosts) get nothing.

    Why not in realtime runs: pinned, a participant cannot move to the free
    CPU when the (unniced, pacing) orchestrator runs on its own, and the tail
    suffers. Measured on a 2-CPU machine, default scenario, 4 s ``--realtime``, 2 CPUs:
    deadline misses in 4 of 7 runs pinned (2-3 each, max step time up to
    4.8 ms), in none of 7 unpinned (max step time 1.1-1.8 ms); median step
    time 558-576 against 573-668 us.
    """
    pin = scn.pin_cpus
    if pin == "auto" and realtime:
        pin = "off"
    if pin == "off":
        out: dict[str, int | str] = {}
    elif pin == "auto":
        out = {"plant": "auto", "controller": "auto"} if len(allowed_cpus()) >= 2 else {}
    else:
        out = {"plant": pin[0], "controller": pin[1]}
        if not hasattr(os, "sched_getaffinity"):
            raise ScenarioError(f"{scn.source}: runtime.pin_cpus: CPU affinity needs Linux; set it to \"off\"")
        allowed = set(allowed_cpus())
        missing = sorted({c for r, c in out.items() if not scn.launcher_hosts.get(r)} - allowed)
        if missing:
            raise ScenarioError(f"{scn.source}: runtime.pin_cpus: CPU(s) {missing} not available here "
                                f"(available: {sorted(allowed)}); use \"auto\" or \"off\"")
    return {role: cpu for role, cpu in out.items() if not scn.launcher_hosts.get(role)}


def bench_cpus(scn) -> dict[str, int]:
    """Concrete CPUs for a benchmark's two sides, placed as ``participant_cpus`` would place a lone run:
    ``"auto"`` becomes the first two allowed CPUs (a benchmark runs alone)."""
    out = participant_cpus(scn)
    if "auto" in out.values():
        cpus = allowed_cpus()
        return {"plant": cpus[0], "controller": cpus[1]}
    return {r: int(c) for r, c in out.items()}
