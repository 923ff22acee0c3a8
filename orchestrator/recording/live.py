"""A Rerun viewer to watch a run while it runs, and the web viewer's address.

:class:`LiveViewer` starts the ``rerun`` CLI of the installed rerun-sdk as its
own process: the native viewer (a window; needs a display), or with
``web=True`` Rerun's web viewer served over HTTP beside a gRPC proxy
(``rerun --serve-web``), no display needed. Each listens for the SDK on a gRPC
port of its own; the recorder adds a :class:`rerun.GrpcSink` to that port
beside its file sink (:class:`~orchestrator.recording.recorder.Recorder`'s
``live``), so the stream leaves on Rerun's own network thread, never on the
step path, and the ``.rrd`` file is written as without a viewer. The proxy keeps
what it was sent for a browser that opens the page later.

:func:`web_viewer_url` is the one place that spells the address a browser opens:
Rerun's web viewer page shows nothing (its welcome page) unless the page's
``url`` query names the gRPC proxy that holds the recording.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.parse

from smcspo.common.errors import RecordingError

#: How long the viewer process may take to open its gRPC port, s.
START_TIMEOUT_S = 20.0


def rerun_executable() -> list[str]:
    """The ``rerun`` CLI of the installed rerun-sdk: its binary itself (the ``rerun_cli`` package's,
    so that stopping or losing our child stops the viewer, not a wrapper script), else the ``rerun``
    beside this Python or on PATH, else ``python -m rerun``."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        binary = os.path.join(os.path.dirname(spec.origin), "rerun")
        if os.access(binary, os.X_OK):
            return [binary]
    beside = os.path.join(os.path.dirname(sys.executable), "rerun")
    if os.access(beside, os.X_OK):
        return [beside]
    exe = shutil.which("rerun")
    return [exe] if exe else [sys.executable, "-m", "rerun"]


def has_display(env: dict[str, str] | None = None) -> bool:
    """True when a native window can be opened (X11/Wayland on Linux; always elsewhere)."""
    env = os.environ if env is None else env
    if sys.platform.startswith("linux"):
        return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))
    return True


def browser_host(bind: str) -> str:
    """The host name a browser uses for a server bound to ``bind``."""
    if bind in ("127.0.0.1", "::1", "localhost"):
        return "localhost"
    return "<this host>" if bind in ("0.0.0.0", "::") else bind


def grpc_proxy_url(host: str, grpc_port: int) -> str:
    """Rerun's address of a gRPC proxy: ``rerun+http://HOST:PORT/proxy``."""
    return f"rerun+http://{host}:{int(grpc_port)}/proxy"


def web_viewer_url(bind: str, web_port: int, grpc_port: int) -> str:
    """The page that shows the recording: the web viewer on ``web_port`` told to open the gRPC
    proxy on ``grpc_port`` (``http://HOST:WEB/?url=rerun%2Bhttp%3A%2F%2FHOST%3AGRPC%2Fproxy``)."""
    host = browser_host(bind)
    proxy = urllib.parse.quote(grpc_proxy_url(host, grpc_port), safe="")
    return f"http://{host}:{int(web_port)}/?url={proxy}"


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def check_port(port: int, what: str) -> int:
    if not isinstance(port, int) or not 0 <= port <= 65535:
        raise RecordingError(f"{what} {port}: not a TCP port (0..65535)")
    return port


def port_in_use(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host if host not in ("localhost",) else "127.0.0.1", port))
        except OSError:
            return True
    return False


def wait_for_port(host: str, port: int, proc: subprocess.Popen, timeout: float, what: str) -> None:
    """Block until ``host:port`` accepts a TCP connection; :class:`RecordingError` if ``proc`` exits
    first or ``timeout`` s pass."""
    deadline = time.monotonic() + timeout
    while True:
        if proc.poll() is not None:
            raise RecordingError(f"the Rerun viewer exited with code {proc.returncode} before it "
                                 f"listened on {host}:{port} ({what})")
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return
        except OSError:
            pass
        if time.monotonic() > deadline:
            raise RecordingError(f"the Rerun viewer did not listen on {host}:{port} within {timeout:g} s ({what})")
        time.sleep(0.05)


def die_with_parent() -> None:
    """``preexec_fn`` of a web viewer: Linux ends it (SIGTERM) when the process that started it dies,
    also by SIGKILL, so a killed ``smcspo`` never leaves a server behind. A no-op elsewhere."""
    try:
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass


def viewer_preexec(web: bool):
    """``preexec_fn`` of a live viewer: the lowest CPU priority (nice 19, ``SCHED_IDLE`` where
    Linux has it), so it runs on what the run's processes leave (a real-time run's participants
    and recorder come first); a web viewer also dies with its parent (:func:`die_with_parent`)."""
    def preexec() -> None:
        try:
            os.nice(19)
            if hasattr(os, "SCHED_IDLE"):
                os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        except OSError:
            pass
        if web:
            die_with_parent()
    return preexec


def _normal_priority(pid: int) -> None:
    """Give every thread of a viewer started at the lowest priority (:func:`viewer_preexec`) the normal
    scheduler back, so that it gets the CPU to exit: a ``SCHED_IDLE`` process runs only on what the
    rest of the machine leaves, and a browser drawing the web viewer can leave it nothing for seconds."""
    if not hasattr(os, "SCHED_OTHER"):
        return
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return
    for tid in tids:
        try:
            if os.sched_getscheduler(tid) == getattr(os, "SCHED_IDLE", -1):
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass  # the thread has ended, or the policy may not be changed here: it exits as it is


def stop_process(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    """Terminate a viewer started in its own session (its whole process group), then kill it if it lingers
    (a viewer at the lowest priority gets the normal scheduler back first, to exit in time)."""
    import signal

    if proc.poll() is not None:
        return
    _normal_priority(proc.pid)
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except (OSError, AttributeError):
        proc.terminate()
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (OSError, AttributeError):
            proc.kill()
        proc.wait()


class LiveViewer:
    """A Rerun viewer process that a run streams to while it runs.

    ``web=False``: the native viewer (``rerun --port G``), which needs a display;
    ``web=True``: the web viewer on ``bind:web_port`` and its gRPC proxy on
    ``bind:G`` (``rerun --serve-web``). ``G`` is a free port chosen here.
    :attr:`grpc_url` is what a recorder streams to; :attr:`url` (web) is the page
    to open. :meth:`stop` ends the viewer; the native viewer's window is left
    open when ``keep_window`` (the user closes it).

    Raises
    ------
    RecordingError
        No display for the native viewer, a web port already in use, or a viewer
        that does not start.
    """

    def __init__(self, *, web: bool = False, bind: str = "127.0.0.1", web_port: int = 9090):
        self.web = bool(web)
        self.bind = bind
        self.web_port = check_port(int(web_port), "--web-port")
        if not self.web and not has_display():
            raise RecordingError("no display: $DISPLAY and $WAYLAND_DISPLAY are unset, so the Rerun viewer "
                                 "cannot open a window here; add --web to watch the run in a browser "
                                 "(the web viewer, served on 127.0.0.1)")
        connect_host = "127.0.0.1" if bind in ("0.0.0.0", "::", "localhost") else bind
        if self.web and port_in_use(connect_host, self.web_port):
            raise RecordingError(f"--web-port {self.web_port}: the port is in use on {bind}; pass another "
                                 "--web-port (a free one, e.g. 9091)")
        self.grpc_port = free_port(connect_host)
        cmd = rerun_executable()
        if self.web:
            cmd += ["--serve-web", "--bind", bind, "--port", str(self.grpc_port),
                    "--web-viewer-port", str(self.web_port)]
        else:
            cmd += ["--port", str(self.grpc_port)]
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.DEVNULL, start_new_session=True,
                                         preexec_fn=viewer_preexec(self.web))
        except OSError as exc:
            raise RecordingError(f"cannot start the Rerun viewer ({' '.join(cmd)}): {exc}") from exc
        try:
            wait_for_port(connect_host, self.grpc_port, self.proc, START_TIMEOUT_S, "its gRPC port")
            if self.web:
                wait_for_port(connect_host, self.web_port, self.proc, START_TIMEOUT_S, "the web viewer's HTTP port")
        except BaseException:
            stop_process(self.proc)
            raise
        #: What the recorder streams to (the SDK connects from this machine).
        self.grpc_url = grpc_proxy_url(connect_host, self.grpc_port)
        #: The page that shows the run (web), else None.
        self.url = web_viewer_url(bind, self.web_port, self.grpc_port) if self.web else None

    def describe(self) -> str:
        if self.web:
            return f"watch the run live in a browser: {self.url} (served on {self.bind})"
        return f"streaming the run live to the Rerun viewer (gRPC port {self.grpc_port})"

    def wait(self) -> int:
        """Wait for the viewer to exit (its window closed, or Ctrl-C); return its exit code."""
        try:
            return self.proc.wait()
        finally:
            self.stop()

    def stop(self, keep_window: bool = False) -> None:
        """End the viewer (the web server always; the native window unless ``keep_window``)."""
        if keep_window and not self.web:
            return
        stop_process(self.proc)
