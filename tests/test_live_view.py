"""Watching runs in Rerun's web viewer, checked in a real browser (headless Chromium).

The web viewer page shows a recording only when its ``url`` query names the gRPC proxy that
holds it; a page without it is Rerun's welcome page and fetches nothing. So each test opens
the printed address in Chromium and watches the proxy's TCP connections (``ss -ti``): the
test passes when the browser's connection has been sent the recording's bytes, i.e. the
viewer received the run, not merely that a port is open.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

import pytest

from smcspo.orchestrator.recording.live import web_viewer_url

SMCSPO = [sys.executable, "-P", "-m", "smcspo"]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


def test_the_web_viewer_address_names_the_grpc_proxy():
    url = web_viewer_url("127.0.0.1", 9090, 41259)
    assert url == "http://localhost:9090/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A41259%2Fproxy"
    q = urllib.parse.parse_qs(urllib.parse.urlparse(url).query)
    assert q["url"] == ["rerun+http://localhost:41259/proxy"]


def test_view_without_a_display_or_without_a_recording_says_what_to_do(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    p = subprocess.run([*SMCSPO, "run", "fake", "--view", "--duration", "0.1", "--record", str(tmp_path / "a.rrd")],
                       capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert p.returncode == 2 and "--web" in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert not (tmp_path / "a.rrd").exists()
    p = subprocess.run([*SMCSPO, "run", "fake", "--view", "--web", "--no-record", "--duration", "0.1"],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2 and "drop --no-record" in p.stderr, p.stderr


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux's")
def test_a_viewer_being_stopped_gets_the_normal_scheduler_back_to_exit_in_time(monkeypatch):
    from smcspo.orchestrator.recording.live import stop_process, viewer_preexec

    # a stand-in viewer with a second thread, started as live viewers are (nice 19, SCHED_IDLE), that
    # ignores SIGTERM: stop_process must hand every thread the normal scheduler before it waits
    code = ("import signal, threading, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
            "threading.Thread(target=time.sleep, args=(60,), daemon=True).start(); print('up', flush=True); "
            "time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=viewer_preexec(web=False))
    try:
        assert proc.stdout.readline().strip() == "up"
        tids = [int(t) for t in os.listdir(f"/proc/{proc.pid}/task")]
        assert len(tids) == 2 and {os.sched_getscheduler(t) for t in tids} == {os.SCHED_IDLE}
        seen = {}
        real_killpg = os.killpg

        def killpg(pgid, sig):  # what each thread runs at when the signal goes out
            if sig == signal.SIGTERM:
                seen.update({t: os.sched_getscheduler(t) for t in tids})
            real_killpg(pgid, sig)

        monkeypatch.setattr(os, "killpg", killpg)
        stop_process(proc, timeout=0.5)
        monkeypatch.undo()
        assert seen == {t: os.SCHED_OTHER for t in tids}
        assert proc.returncode == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _grpc_port(url: str) -> int:
    proxy = urllib.parse.parse_qs(urllib.parse.urlparse(url).query)["url"][0]
    return int(re.fullmatch(r"rerun\+http://[^:]+:(\d+)/proxy", proxy).group(1))


def _bytes_sent_to_clients(port: int) -> int:
    """The most bytes acknowledged on one established connection to ``port`` (server side)."""
    out = subprocess.run(["ss", "-tniH", "state", "established", f"( sport = :{port} )"],
                         capture_output=True, text=True).stdout
    return max((int(b) for b in re.findall(r"bytes_acked:(\d+)", out)), default=0)


class Browser:
    """Headless Chromium showing one page until closed."""

    def __init__(self, url: str, profile: Path):
        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
             "--enable-unsafe-swiftshader", "--window-size=1280,800", f"--user-data-dir={profile}",
             "--remote-debugging-port=0", url],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)

    def close(self):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()


def _wait_fetched(port: int, at_least: int, timeout: float = 150.0) -> int:
    deadline = time.monotonic() + timeout
    best = 0
    while time.monotonic() < deadline:
        best = max(best, _bytes_sent_to_clients(port))
        if best >= at_least:
            return best
        time.sleep(0.5)
    return best


def _read_url(stream, pattern: str, timeout: float = 120.0) -> tuple[str, list[str]]:
    lines, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = stream.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(pattern, line)
        if m:
            return m.group(1), lines
    raise AssertionError(f"no viewer address printed: {''.join(lines)}")


def _listeners(port: int) -> set[int]:
    out = subprocess.run(["ss", "-ltnpH", f"sport = :{port}"], capture_output=True, text=True).stdout
    return {int(p) for p in re.findall(r"pid=(\d+)", out)}


def _stop(proc, *ports: int):
    """Ctrl-C (smcspo stops its viewer), then kill whatever is left, the viewer on ``ports`` too."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    for port in ports:  # a viewer left behind would be the failure; do not let it outlive the test
        for pid in _listeners(port):
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("rec")
    path = d / "run.rrd"
    subprocess.run([*SMCSPO, "run", "default", "--in-process", "--duration", "1.0", "--record", str(path)],
                   check=True, capture_output=True, timeout=300, cwd=d)
    return path


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="needs Chromium (Debian's chromium package; .ci/run installs it)")
def test_replay_web_prints_an_address_that_shows_the_recording_in_a_browser(recording, tmp_path):
    port = _free_port()
    proc = subprocess.Popen([*SMCSPO, "replay", str(recording), "--web", "--web-port", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    browser = None
    try:
        url, _ = _read_url(proc.stderr, r"open (http://\S+)")
        assert url.startswith(f"http://localhost:{port}/?url=")
        browser = Browser(url, tmp_path / "profile")
        size = recording.stat().st_size
        got = _wait_fetched(_grpc_port(url), at_least=size // 2)
        assert got >= size // 2, f"the browser was sent {got} bytes of the {size}-byte recording"
    finally:
        if browser is not None:
            browser.close()
        _stop(proc, port, *([_grpc_port(url)] if "url" in locals() else []))
    assert not _listeners(port), "the web viewer outlived smcspo replay"


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="needs Chromium (Debian's chromium package; .ci/run installs it)")
def test_run_view_web_streams_a_realtime_distributed_run_to_a_browser_and_still_records_it(tmp_path):
    rec = tmp_path / "live.rrd"
    port = _free_port()
    proc = subprocess.Popen([*SMCSPO, "run", "default", "--realtime", "--duration", "6", "--view", "--web",
                             "--web-port", str(port), "--record", str(rec), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            cwd=tmp_path)
    browser = None
    try:
        url, _ = _read_url(proc.stderr, r"watch the run live in a browser: (http://\S+)")
        assert url.startswith(f"http://localhost:{port}/?url=")
        browser = Browser(url, tmp_path / "profile")       # opened while the run runs
        got = _wait_fetched(_grpc_port(url), at_least=200_000)
        _read_url(proc.stderr, r"(the run stays in the web viewer)", timeout=120)  # the run has ended
        size = rec.stat().st_size
        got = _wait_fetched(_grpc_port(url), at_least=size // 2, timeout=60)
        assert got >= size // 2, f"the browser was sent {got} bytes of the {size}-byte run"
        os.killpg(proc.pid, signal.SIGINT)                  # Ctrl-C ends the viewer; the run's code stays
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0
        import json

        summary = json.loads(out)
        assert summary["status"] == "completed" and summary["steps"] == 3000
    finally:
        if browser is not None:
            browser.close()
        _stop(proc, port, *([_grpc_port(url)] if "url" in locals() else []))
    assert not _listeners(port), "the web viewer outlived smcspo run"
    from smcspo.orchestrator.recording import read_recording

    assert read_recording(rec).n_steps == 3000
