"""The host's own wake-up latency beside a real-time run (``smcspo bench --realtime-60``'s ``cyclictest``).

:func:`run` starts ``cyclictest`` (Debian's ``rt-tests``; ``.ci/run`` installs it) with the run's
period and priority: one thread, ``SCHED_FIFO`` at :attr:`RealtimeSettings.priority`
(:mod:`orchestrator.runtime.pacer`), ``mlockall``, an absolute-deadline ``clock_nanosleep``
every ``dt``, for as long as the run. What it measures is what the host alone costs a timed
wake-up (the kernel, other processes, SMIs): beside our step times it says which part of a late
step is the machine's. Without cyclictest (or without the right to use SCHED_FIFO), the result
is a note saying so, and the bench carries on.

Figures (``us``): ``max_latency_us``, ``avg_latency_us``, ``min_latency_us``, ``over_1ms``
(wake-ups later than 1 ms: the histogram's overflows) and ``over_200us``, ``samples``.
"""

from __future__ import annotations

import re
import shutil
import subprocess

HISTOGRAM_US = 1000  # the histogram's range: its overflows are the wake-ups later than 1 ms


def run(duration_s: float, period_s: float, priority: int = 50) -> dict:
    """Run cyclictest for ``duration_s`` at ``period_s`` and SCHED_FIFO ``priority``; its figures or a note."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return {"skipped": "cyclictest not found: install Debian's rt-tests (apt-get install rt-tests)"}
    cmd = [exe, "-m", "-q", "-t", "1", "-p", str(int(priority)), "-i", str(max(1, round(period_s * 1e6))),
           "-D", f"{max(1, round(duration_s))}s", "-h", str(HISTOGRAM_US)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s + 60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return {"skipped": f"cyclictest failed to run: {exc}", "command": " ".join(cmd)}
    out = parse(proc.stdout)
    if proc.returncode != 0 or "max_latency_us" not in out:
        return {"skipped": f"cyclictest exited with code {proc.returncode}: "
                           f"{(proc.stderr or proc.stdout).strip()[-300:]}", "command": " ".join(cmd)}
    out["command"] = " ".join(cmd)
    return out


def parse(text: str) -> dict:
    """The figures of cyclictest's ``-q -h N`` output (one thread): its summary lines and histogram."""
    out: dict = {}
    summary = {"Min Latencies": "min_latency_us", "Avg Latencies": "avg_latency_us",
               "Max Latencies": "max_latency_us", "Histogram Overflows": "over_1ms",
               "Total": "samples"}
    over_200 = 0
    for line in text.splitlines():
        m = re.match(r"#\s*([A-Za-z ]+):\s*([0-9]+)", line)
        if m and m.group(1).strip() in summary:
            out[summary[m.group(1).strip()]] = int(m.group(2))
            continue
        m = re.match(r"^([0-9]+)\s+([0-9]+)\s*$", line)
        if m and int(m.group(1)) > 200:
            over_200 += int(m.group(2))
    if "max_latency_us" in out:
        out["over_200us"] = over_200 + out.get("over_1ms", 0)
    return out
