"""Network namespaces for the several-hosts tests (tests/test_netns.py, tests/test_security.py).

:func:`bridged_namespaces` makes one namespace per host, each with a veth ``eth0`` whose peer sits
on a Linux bridge in one more "switch" namespace, and the addresses ``SUBNET.1``, ``SUBNET.2``, ...
in host order; nothing is added to the machine's own namespace, and every namespace is removed
again when the block ends (also when the test fails). Without root or ``ip`` the test is skipped.
"""

import contextlib
import os
import shutil
import subprocess
import uuid

import pytest


def ip(*args, check=True):
    """``ip ARGS`` (iproute2), its output captured."""
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=check)


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be made here, or None."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        return "needs root to create network namespaces"
    if shutil.which("ip") is None:
        return "`ip` (iproute2) is not installed"
    probe = f"smcspo-probe-{uuid.uuid4().hex[:6]}"
    try:
        r = ip("netns", "add", probe, check=False)
        if r.returncode != 0:
            return f"`ip netns add` failed: {r.stderr.strip()}"
    finally:
        ip("netns", "del", probe, check=False)
    return None


@contextlib.contextmanager
def bridged_namespaces(hosts, subnet: str):
    """One namespace per name of ``hosts`` on one bridge, ``subnet``.1, .2, ... in that order; yields
    host -> namespace name."""
    reason = netns_unavailable()
    if reason:
        pytest.skip(reason)
    tag = uuid.uuid4().hex[:6]
    names = {h: f"smcspo-{tag}-{h}" for h in hosts}
    switch = f"smcspo-{tag}-sw"
    made = []
    try:
        for ns in (*names.values(), switch):
            ip("netns", "add", ns)
            made.append(ns)
            ip("-n", ns, "link", "set", "lo", "up")
        ip("-n", switch, "link", "add", "br0", "type", "bridge")
        ip("-n", switch, "link", "set", "br0", "up")
        for i, h in enumerate(hosts, start=1):
            ns = names[h]
            ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", f"p-{h}", "netns", switch)
            ip("-n", switch, "link", "set", f"p-{h}", "master", "br0")
            ip("-n", switch, "link", "set", f"p-{h}", "up")
            ip("-n", ns, "addr", "add", f"{subnet}.{i}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up")
        yield names
    finally:
        for ns in made:
            ip("netns", "del", ns, check=False)
        left = ip("netns", "list", check=False).stdout
        assert tag not in left, f"namespaces left behind: {left}"
