"""Where independent runs execute: in this process, or on a Dask cluster.

The one place that talks to Dask (``dask.distributed``): every other module
hands an :class:`Engine` a picklable function and its argument tuples and
gets the results back, and every failure of Dask's own machinery (a scheduler
that cannot be reached, a cluster that will not start) becomes an
:class:`~common.errors.EngineError` with what to do about it.

Three engines, one interface:

- :meth:`Engine.serial`: one task after the other in this process (no Dask);
- :meth:`Engine.local`: a local Dask cluster of ``N`` worker processes with
  one thread each (``LocalCluster``), started here and stopped on
  :meth:`Engine.close`;
- :meth:`Engine.connect`: an existing cluster, unchanged: a scheduler started
  with ``dask scheduler`` and workers with ``dask worker ADDRESS`` on any
  number of hosts (the project installed on each).

Tasks are the functions of modules of this project (Dask pickles them by
reference, so each worker imports the same code). One worker thread runs one
simulation at a time: a run is single-threaded Python/C and several in one
process would only contend for the GIL.

Failures. A task's own errors are the caller's business (the sweep turns them
into rows); what reaches Dask is re-submitted ``retries`` times. A worker that
dies (killed, out of memory, a crash in C) has the tasks it held re-run on the
others by the scheduler; a task that has taken down
``distributed.scheduler.allowed-failures`` workers (Dask's default: 3) is
given up as ``KilledWorker`` and reported as not ok.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from smcspo.common.errors import EngineError

#: Re-submissions of a task whose failure reached Dask (not counting re-runs
#: after a worker died, which the scheduler does on its own).
DEFAULT_RETRIES = 2

#: Seconds to wait for a scheduler to answer, and for an existing cluster to have a worker.
CONNECT_TIMEOUT_S = 10.0

_ADDRESS = re.compile(r"^(tcp|tls|ws|wss|ucx)://(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+):\d{1,5}$")


@dataclass(frozen=True)
class Outcome:
    """What became of one task.

    Attributes
    ----------
    index : int
        Position of the task in the submitted sequence.
    ok : bool
        The task returned (``value``) rather than failed (``error``).
    value : object
        What the function returned.
    error : str
        Why there is no value: the exception, or the workers it took down.
    worker : str
        Address of the Dask worker that ran it; ``"local"`` in this process.
    """

    index: int
    ok: bool
    value: Any = None
    error: str = ""
    worker: str = ""


def _run_task(fn: Callable, args: tuple) -> tuple[Any, str]:
    """The task a worker runs: ``fn(*args)``, with the worker's address."""
    try:
        from distributed import get_worker
        where = get_worker().address
    except (ImportError, ValueError):  # not inside a Dask worker
        where = "local"
    return fn(*args), where


def check_scheduler_address(address: str) -> str:
    """``address`` if it is a Dask scheduler address (``tcp://HOST:PORT``), else EngineError."""
    if not isinstance(address, str) or not _ADDRESS.match(address.strip()):
        raise EngineError(f"--scheduler {address!r}: not a Dask scheduler address; give PROTOCOL://HOST:PORT, "
                          "e.g. tcp://10.0.0.5:8786 (what `dask scheduler` prints as 'Scheduler at:')")
    return address.strip()


def default_workers() -> int:
    """The CPUs this process may use (the local cluster's default size)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def add_engine_arguments(parser, *, default: str) -> None:
    """``--workers N`` / ``--scheduler ADDRESS`` (mutually exclusive); ``default`` says what neither means."""
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, metavar="N",
                   help="run the independent runs on a local Dask cluster of N worker processes "
                        f"(0: one after the other in this process, no Dask; default: {default})")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="run them on the existing Dask cluster of this scheduler, e.g. tcp://10.0.0.5:8786 "
                        "(workers started with `dask worker ADDRESS`, this project installed on them)")


def engine_from_args(args, *, default_workers_: int | None = None) -> Engine:
    """The engine of ``--workers`` / ``--scheduler`` (neither: ``default_workers_``, None = one per CPU)."""
    workers, scheduler = getattr(args, "workers", None), getattr(args, "scheduler", None)
    if workers is not None and workers < 0:
        raise EngineError(f"--workers {workers}: must be >= 0")
    if workers is None and scheduler is None:
        workers = default_workers_
    return Engine.from_options(workers, scheduler)


class Engine:
    """Runs independent tasks: serially here, or on a Dask cluster (see the module docstring).

    Use as a context manager, or call :meth:`close`. :attr:`description` says
    where the tasks run (for logs and summaries).
    """

    def __init__(self, client=None, cluster=None, description: str = "serial (this process)"):
        self._client = client
        self._cluster = cluster
        self.description = description

    # ------------------------------------------------------------------ construction
    @classmethod
    def serial(cls) -> Engine:
        """Every task in this process, one after the other, in order."""
        return cls()

    @classmethod
    def local(cls, workers: int) -> Engine:
        """A local Dask cluster of ``workers`` processes (one thread each), on loopback."""
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise EngineError(f"--workers {workers!r}: must be an integer >= 1")
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:  # pragma: no cover - a dependency of the project
            raise EngineError(f"Dask distributed is not installed ({exc}); pip install 'dask[distributed]'") from exc
        try:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
        except Exception as exc:  # noqa: BLE001 - the Dask chokepoint
            raise EngineError(f"could not start a local Dask cluster of {workers} workers: {exc}") from exc
        try:
            client = Client(cluster)
        except Exception as exc:  # noqa: BLE001
            cluster.close()
            raise EngineError(f"could not connect to the local Dask cluster: {exc}") from exc
        return cls(client, cluster, f"local Dask cluster, {workers} worker process(es)")

    @classmethod
    def connect(cls, address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> Engine:
        """The existing Dask cluster whose scheduler listens at ``address`` (left running on close)."""
        address = check_scheduler_address(address)
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover
            raise EngineError(f"Dask distributed is not installed ({exc}); pip install 'dask[distributed]'") from exc
        try:
            client = Client(address, timeout=timeout_s)
        except Exception as exc:  # noqa: BLE001 - OSError/TimeoutError from the comm layer
            raise EngineError(
                f"cannot reach a Dask scheduler at {address} ({exc}). Start one with `dask scheduler`, "
                f"workers with `dask worker {address}` (this project installed on them), "
                "or use --workers N for a local cluster") from exc
        try:
            client.wait_for_workers(1, timeout=timeout_s)
        except Exception as exc:  # noqa: BLE001 - TimeoutError
            client.close()
            raise EngineError(f"the Dask scheduler at {address} has no worker after {timeout_s:g} s; "
                              f"start some with `dask worker {address}`") from exc
        n = len(client.scheduler_info().get("workers", {}))
        return cls(client, None, f"Dask cluster at {address}, {n} worker(s)")

    @classmethod
    def from_options(cls, workers: int | None = None, scheduler: str | None = None) -> Engine:
        """``--scheduler ADDRESS``: that cluster; else ``--workers N`` (0: serial; None: one per CPU)."""
        if scheduler is not None and workers is not None:
            raise EngineError("give --workers N (a local cluster) or --scheduler ADDRESS (an existing one), not both")
        if scheduler is not None:
            return cls.connect(scheduler)
        if workers is None:
            workers = default_workers()
        if isinstance(workers, int) and not isinstance(workers, bool) and workers == 0:
            return cls.serial()
        return cls.local(workers)

    # ------------------------------------------------------------------ use
    @property
    def is_serial(self) -> bool:
        return self._client is None

    def imap(self, fn: Callable, args_list: Sequence[tuple], *, keys: Sequence[str] | None = None,
             retries: int = DEFAULT_RETRIES) -> Iterator[Outcome]:
        """Run ``fn(*args)`` for each tuple; yield an :class:`Outcome` per task as each finishes.

        Serially, an exception of ``fn`` is an outcome that is not ok (the
        others still run); on Dask, so is a task given up after ``retries``
        re-submissions or after killing workers. ``keys`` name the tasks on
        the cluster (unique strings; default: Dask's own). Leaving the
        iteration early (an exception, Ctrl-C) cancels what has not run.
        """
        if self._client is None:
            for i, args in enumerate(args_list):
                try:
                    value, where = _run_task(fn, tuple(args))
                except Exception as exc:  # noqa: BLE001 - reported as an outcome
                    yield Outcome(i, False, error=f"{type(exc).__name__}: {exc}", worker="local")
                else:
                    yield Outcome(i, True, value=value, worker=where)
            return
        from distributed import as_completed

        futures = []
        index = {}
        try:
            for i, args in enumerate(args_list):
                kw = {"key": keys[i]} if keys is not None else {}
                f = self._client.submit(_run_task, fn, tuple(args), pure=False, retries=retries, **kw)
                futures.append(f)
                index[f.key] = i
            for f in as_completed(futures):
                i = index[f.key]
                if f.status == "finished":
                    try:
                        value, where = f.result()
                    except Exception as exc:  # noqa: BLE001 - lost between finishing and gathering
                        yield Outcome(i, False, error=f"{type(exc).__name__}: {exc}")
                        continue
                    yield Outcome(i, True, value=value, worker=where)
                else:
                    exc = f.exception() if f.status == "error" else None
                    why = f"{type(exc).__name__}: {exc}" if exc is not None else f"task {f.status}"
                    yield Outcome(i, False, error=why)
        finally:
            pending = [f for f in futures if not f.done()]
            if pending:
                try:
                    self._client.cancel(pending)
                except Exception:  # noqa: BLE001 - best effort on the way out
                    pass

    def map(self, fn: Callable, args_list: Sequence[tuple], *, retries: int = 0,
            done: Callable[[int], None] | None = None) -> list:
        """``[fn(*args) for args in args_list]``, in order (see :meth:`run_all`)."""
        return self.run_all([(fn, tuple(args)) for args in args_list], retries=retries, done=done)

    def run_all(self, calls: Sequence[tuple[Callable, tuple]], *, retries: int = 0,
                done: Callable[[int], None] | None = None) -> list:
        """``[fn(*args) for fn, args in calls]``, in order; the first exception of a call is raised as is.

        The calls are submitted in order (put the longest first: a cluster
        starts them in that order). ``done(i)`` is called as call ``i``
        finishes. ``retries`` defaults to 0: an exception of the project's
        own code is the same on every try (a dead worker's calls are re-run
        regardless). On an exception the calls not yet run are cancelled.
        """
        if self._client is None:
            out = []
            for i, (fn, args) in enumerate(calls):
                out.append(fn(*args))
                if done is not None:
                    done(i)
            return out
        from distributed import as_completed

        futures = [self._client.submit(_run_task, fn, tuple(args), pure=False, retries=retries)
                   for fn, args in calls]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for f in as_completed(futures):
                if f.status != "finished":
                    f.result()  # raises the call's exception (or CancelledError)
                if done is not None:
                    done(index[f.key])
            return [value for value, _ in self._client.gather(futures)]
        finally:
            pending = [f for f in futures if not f.done()]
            if pending:
                self._client.cancel(pending)

    def close(self) -> None:
        """Disconnect; stop the local cluster if this engine started one."""
        client, cluster = self._client, self._cluster
        self._client = self._cluster = None
        if client is not None:
            try:
                client.close()
            except Exception:  # noqa: BLE001 - closing is best effort
                pass
        if cluster is not None:
            try:
                cluster.close()
            except Exception:  # noqa: BLE001
                pass

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
