"""Several hosts: orchestrator, plant and controller each in its own Linux network namespace.

Four namespaces are made for the test (removed again in a ``finally``, also
when the test fails): one per participant, each with a veth whose peer sits
in a fourth "switch" namespace on a Linux bridge. Addresses 10.200.7.1-3/24
exist only inside those namespaces; nothing is added to the host's own
namespace. Zenoh runs over TCP between them; the run must give the same
``trajectory_sha256`` as the same scenario on loopback.
"""

import json
import subprocess
import sys
import uuid

import pytest

from netns_helpers import bridged_namespaces

pytestmark = pytest.mark.netns

SMCSPO = [sys.executable, "-P", "-m", "smcspo"]
SUBNET = "10.200.7"
ROLES = ("orch", "plant", "ctrl")


@pytest.fixture
def namespaces():
    with bridged_namespaces(ROLES, SUBNET) as names:
        yield names


def test_three_namespaces_give_the_loopback_trajectory(namespaces, tmp_path):
    scenario = ["default", "--duration", "0.3"]
    loop = subprocess.run(SMCSPO + ["run", *scenario, "--json", "--no-record"], capture_output=True, text=True,
                          timeout=180)
    assert loop.returncode == 0, loop.stderr[-2000:]
    expected = json.loads(loop.stdout)["trajectory_sha256"]

    run_id = f"netns-{uuid.uuid4().hex[:8]}"
    orch_ep = f"tcp/{SUBNET}.1:7447"
    procs = []

    def start(role, args):
        p = subprocess.Popen(["ip", "netns", "exec", namespaces[role], *SMCSPO, *args], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        procs.append(p)
        return p

    try:
        orch = start("orch", ["orchestrate", *scenario, "--run-id", run_id, "--listen", orch_ep, "--json",
                              "--no-record"])
        start("plant", ["plant", *scenario, "--run-id", run_id, "--connect", orch_ep,
                        "--listen", f"tcp/{SUBNET}.2:0"])
        start("ctrl", ["controller", *scenario, "--run-id", run_id, "--connect", orch_ep,
                       "--listen", f"tcp/{SUBNET}.3:0"])
        out, err = orch.communicate(timeout=180)
        assert orch.returncode == 0, err[-3000:]
        summary = json.loads(out)
        assert summary["steps"] == 150
        assert summary["trajectory_sha256"] == expected
        for p in procs[1:]:
            p.communicate(timeout=30)
            assert p.returncode == 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            try:
                p.communicate(timeout=10)
            except (subprocess.TimeoutExpired, ValueError):
                pass


def test_run_with_the_netns_launcher_template(namespaces):
    """`smcspo run` inside the orchestrator's namespace starts the others with `ip netns exec {host}`."""
    scenario = ["fake", "--duration", "0.5"]
    loop = subprocess.run(SMCSPO + ["run", *scenario, "--json"], capture_output=True, text=True, timeout=120)
    assert loop.returncode == 0, loop.stderr[-2000:]
    cmd = ["ip", "netns", "exec", namespaces["orch"], *SMCSPO, "run", *scenario, "--json",
           "--listen", f"tcp/{SUBNET}.1:7447",
           "--set", 'launcher.template="ip netns exec {host} {command}"',
           "--set", f'launcher.hosts.plant="{namespaces["plant"]}"',
           "--set", f'launcher.hosts.controller="{namespaces["ctrl"]}"']
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate(timeout=10)
    assert p.returncode == 0, err[-3000:]
    s = json.loads(out)
    assert s["participant_exit"] == {"plant": 0, "controller": 0}
    assert s["trajectory_sha256"] == json.loads(loop.stdout)["trajectory_sha256"]
