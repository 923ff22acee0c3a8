"""Secure mode: `smcspo secure init`, `--secure DIR`, mutual TLS and Zenoh access control.

Real Zenoh sessions on loopback and across network namespaces. An intruder
(``tests/zenoh_intruder.py``: a raw Zenoh session with no access control of
its own, forging well-formed messages of the run on every key it may not
use) must see 0 messages and change nothing: the run completes with the
``trajectory_sha256`` of an undisturbed run and no participant ever receives
(so never has to reject) a forged message. Each intruder kind also has a
positive control, so these tests fail if the intruder is harmless by
construction: the same reader sees the messages of an insecure run, and in
the access-control matrix a role's certificate does deliver and receive
exactly the keys of that role.

A second holder of a role's certificate (``forge:`` and ``claim:`` intruders) does get its
role's messages through access control: those tests check that the run's sessions refuse them
for their session (one session per role, START) and that the run completes unchanged, or, when it
squats its own role first at start-up, that only the admitted session is heard.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import socket
import ssl
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from netns_helpers import bridged_namespaces

from smcspo.orchestrator.commands.cli import main as cli_main
from smcspo.orchestrator.runtime.security import PUBLISHES, ROLE_FILES, ROLES, SUBSCRIBES

SMCSPO = [sys.executable, "-P", "-m", "smcspo"]
INTRUDER = [sys.executable, str(Path(__file__).with_name("zenoh_intruder.py"))]
#: Intruder groups, one run each: no valid certificate of the run (forging from before start-up); a
#: valid certificate of each role (joining a running realtime run: certified sessions arriving while
#: the plant and the controller link up sometimes kept that link from forming, and the run did not
#: start - an availability limit docs/security.md states, not a leak).
GROUPS = {"uncertified": ("tcp", "nocert", "othercert"),
          "wrong-role": ("role:orchestrator", "role:plant", "role:controller")}
SCENARIO = ["fake", "--duration", "1"]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(
    [str(Path(__file__).resolve().parents[1])] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))}


@pytest.fixture(scope="module")
def secure_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("sec") / "run"
    assert cli_main(["secure", "init", str(d)]) == 0
    return d


@pytest.fixture(scope="module")
def other_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("other") / "run"
    assert cli_main(["secure", "init", str(d)]) == 0
    return d


SCENARIO_RUNNING = ["fake", "--duration", "3", "--realtime"]  # 3 s of wall time for intruders to join


@pytest.fixture(scope="module")
def undisturbed_sha() -> dict[str, str]:
    """trajectory_sha256 of SCENARIO and SCENARIO_RUNNING, in-process."""
    out = {}
    for group, scn in (("uncertified", SCENARIO), ("wrong-role", SCENARIO_RUNNING[:3])):
        p = subprocess.run(SMCSPO + ["run", *scn, "--in-process", "--json", "--no-record"], capture_output=True,
                           text=True, timeout=120)
        assert p.returncode == 0, p.stderr[-2000:]
        out[group] = json.loads(p.stdout)["trajectory_sha256"]
    return out


def join_args(group: str) -> list[str]:
    """The scenario and output flags of a --join run with intruders of ``group``."""
    return (SCENARIO + ["--json"]) if group == "uncertified" else SCENARIO_RUNNING


def wait_until_running(orch: subprocess.Popen) -> None:
    """Read the orchestrator's stderr until both participants are ready (the run then starts)."""
    ready = set()
    while ready != {"plant", "controller"}:
        line = orch.stderr.readline()
        assert line, "the orchestrator ended before its participants were ready"
        for role in ("plant", "controller"):
            if line.startswith(f"orchestrator: {role} ready"):
                ready.add(role)


class Procs:
    """Child processes of one test, all killed at the end (also on failure or timeout)."""

    def __init__(self):
        self.procs: list[subprocess.Popen] = []

    def start(self, cmd, **kw) -> subprocess.Popen:
        p = subprocess.Popen(cmd, stdin=kw.pop("stdin", subprocess.DEVNULL), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=ENV, start_new_session=True, **kw)
        self.procs.append(p)
        return p

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, 9)
                except OSError:
                    p.kill()
            try:
                p.communicate(timeout=10)
            except (subprocess.TimeoutExpired, ValueError):
                pass


@pytest.fixture
def procs():
    ps = Procs()
    try:
        yield ps
    finally:
        ps.close()


def start_intruders(procs: Procs, run_id: str, connect: str, kinds, secure: Path, other: Path | None,
                    prefix: list[str] = (), scenario: list[str] | None = None):
    cmd = [*prefix, *INTRUDER, "--run-id", run_id, "--connect", connect, "--secure", str(secure),
           "--seconds", "150"]
    if scenario is not None:  # the HELLOs of forge: and claim: intruders are valid for this scenario
        scn = scenario_of(scenario)
        cmd += ["--sha", scn.sha256().hex()] + [f"--joint-name={j}" for j in scn.joint_names]
    if other is not None:
        cmd += ["--other", str(other)]
    for k in kinds:
        cmd += ["--kind", k]
    p = procs.start(cmd, stdin=subprocess.PIPE)
    assert p.stdout.readline().strip() == "ready", p.stderr.read()[-2000:]
    return p


def scenario_of(args: list[str]):
    """The scenario the command-line arguments ``args`` (``fake --duration 1 ...``) give."""
    import argparse

    from smcspo.orchestrator.runtime.scenario import add_scenario_arguments, load_scenario, scenario_overrides_from_args

    ap = argparse.ArgumentParser()
    add_scenario_arguments(ap)
    ap.add_argument("--realtime", action="store_true")
    a = ap.parse_args(args)
    return load_scenario(a.scenario, scenario_overrides_from_args(a))


def intruder_reports(p: subprocess.Popen) -> dict[str, dict]:
    out, err = p.communicate(input="", timeout=60)
    assert p.returncode == 0, err[-2000:]
    reports = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    return {r["kind"]: r for r in reports}


def join_commands(orch: subprocess.Popen) -> tuple[dict[str, list[str]], list[str]]:
    """Read `smcspo run --join`'s stderr up to its participant lines: (role -> argv, every line read)."""
    cmds: dict[str, list[str]] = {}
    lines: list[str] = []
    while len(cmds) < 2 or not any("copy to each" in x for x in lines):
        line = orch.stderr.readline()
        assert line, f"the orchestrator ended before printing its participants: {''.join(lines)}"
        lines.append(line)
        for role in ("plant", "controller"):
            if line.startswith(f"  {role}: "):
                cmds[role] = shlex.split(line.split(": ", 1)[1])
    return cmds, lines


# --------------------------------------------------------------------------- sockets of a process tree


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                ppid = int(Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if ppid == pid:
                out.append(int(d))
    return out


def process_tree(pid: int) -> list[int]:
    tree, todo = [], [pid]
    while todo:
        p = todo.pop()
        tree.append(p)
        todo += _children(p)
    return tree


def listening_sockets(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket ``pid`` listens on (IPv4 and IPv6)."""
    inodes = set()
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    except OSError:
        return []
    out = []
    for table, v6 in (("tcp", False), ("tcp6", True)):
        try:
            rows = Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            f = row.split()
            if f[3] != "0A" or f[9] not in inodes:  # 0A: LISTEN
                continue
            hexaddr, hexport = f[1].split(":")
            raw = bytes.fromhex(hexaddr)
            if v6:
                addr = socket.inet_ntop(socket.AF_INET6, b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
            else:
                addr = socket.inet_ntop(socket.AF_INET, raw[::-1])
            out.append((addr, int(hexport, 16)))
    return out


def tree_listeners(root: subprocess.Popen, n_processes: int, timeout: float = 60.0) -> dict[int, list]:
    """Listening sockets of each process of ``root``'s tree, once ``n_processes`` of them listen."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = {p: listening_sockets(p) for p in process_tree(root.pid)}
        found = {p: s for p, s in found.items() if s}
        if len(found) >= n_processes:
            return found
        assert root.poll() is None, root.stderr.read()[-2000:]
        time.sleep(0.1)
    raise AssertionError(f"fewer than {n_processes} processes listened within {timeout} s: {found}")


def tls_handshake(port: int, ca: Path, folder: Path | None) -> str:
    """``"accepted"`` if a TLS client (with ``folder``'s certificate, or none) keeps its link, else ``"refused"``.

    In TLS 1.3 the server checks the client's certificate after the client's
    handshake is done, so the verdict is the first read: an alert or a close is
    a refusal; silence (the server waits for Zenoh's first message) is acceptance.
    """
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.check_hostname = False
    ctx.load_verify_locations(str(ca))
    if folder is not None:
        ctx.load_cert_chain(str(folder / "cert.pem"), str(folder / "key.pem"))
    with socket.create_connection(("127.0.0.1", port), timeout=5) as raw:
        try:
            with ctx.wrap_socket(raw) as s:
                s.settimeout(0.5)
                return "refused" if s.recv(1) == b"" else "accepted"
        except TimeoutError:
            return "accepted"
        except (ssl.SSLError, ConnectionError):
            return "refused"


# --------------------------------------------------------------------------- secure init and bad input


def test_secure_init_makes_a_ca_and_one_certificate_per_role(tmp_path, capsys):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    d = tmp_path / "sec"
    assert cli_main(["secure", "init", str(d), "--days", "2"]) == 0
    out = capsys.readouterr().out
    assert "smcspo run --join --secure" in out
    assert sorted(p.name for p in d.iterdir()) == sorted(ROLES)
    ca = None
    cns = set()
    for role in ROLES:
        folder = d / role
        assert sorted(p.name for p in folder.iterdir()) == sorted(ROLE_FILES)
        assert (folder / "key.pem").stat().st_mode & 0o077 == 0, "a private key must be readable by its owner only"
        this_ca = (folder / "ca.pem").read_bytes()
        assert ca in (None, this_ca)
        ca = this_ca
        cert = x509.load_pem_x509_certificate((folder / "cert.pem").read_bytes())
        cert.verify_directly_issued_by(x509.load_pem_x509_certificate(ca))
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
        assert cn.startswith(f"{role}.") and cn.endswith(".invalid")
        assert 1 < (cert.not_valid_after_utc - cert.not_valid_before_utc).days <= 2
        cns.add(cn)
        settings = json.loads((folder / "zenoh.json5").read_text())
        tls = settings["transport"]["link"]["tls"]
        assert tls["enable_mtls"] is True and settings["transport"]["link"]["protocols"] == ["tls"]
        acl = settings["access_control"]
        assert acl["enabled"] is True and acl["default_permission"] == "deny"
        assert {s["id"]: s["cert_common_names"] for s in acl["subjects"]}[role] == [cn]
    assert len(cns) == 3
    # the CA's private key is not kept: the only private keys are the three role keys
    keys = [p for p in d.rglob("*") if p.is_file() and b"PRIVATE KEY" in p.read_bytes()]
    assert sorted(p.parent.name for p in keys) == sorted(ROLES)
    assert all(p.name == "key.pem" for p in keys)


def test_secure_init_never_overwrites(tmp_path, capsys):
    d = tmp_path / "sec"
    assert cli_main(["secure", "init", str(d)]) == 0
    before = {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}
    capsys.readouterr()
    assert cli_main(["secure", "init", str(d)]) == 2
    assert "never overwrites" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in d.rglob("*") if p.is_file()} == before


def test_bad_secure_input_is_one_error_with_exit_2(tmp_path, secure_dir, other_dir, capsys):
    def err(argv):
        capsys.readouterr()
        assert cli_main(argv) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1, lines
        return lines[0]

    base = ["run", *SCENARIO, "--no-record"]
    assert "only tls/ endpoints" in err(base + ["--secure", str(secure_dir), "--listen", "tcp/127.0.0.1:7447"])
    assert "only tls/ endpoints" in err(["plant", *SCENARIO, "--run-id", "x", "--secure", str(secure_dir),
                                         "--connect", "tcp/127.0.0.1:7447"])
    missing = err(base + ["--secure", str(tmp_path / "nothing")])
    assert "orchestrator" in missing and "is missing" in missing and "secure init" in missing
    # a folder holding another role's certificate, or a certificate of another run CA
    mixed = tmp_path / "mixed"
    shutil.copytree(secure_dir / "plant", mixed / "controller")
    assert "not of the controller" in err(["controller", *SCENARIO, "--run-id", "x", "--secure", str(mixed)])
    shutil.copytree(secure_dir / "plant", mixed / "plant")
    shutil.copy(other_dir / "plant" / "cert.pem", mixed / "plant" / "cert.pem")
    assert "not a certificate signed by" in err(["plant", *SCENARIO, "--run-id", "x", "--secure", str(mixed)])
    # the scenario's [security] dir is checked the same way
    assert "is missing" in err(base + ["--set", f'security.dir="{tmp_path / "nowhere"}"'])
    # a directory whose rules give the participants protocol 2's shared keys (hello, abort, scenario)
    old = tmp_path / "old"
    shutil.copytree(secure_dir, old)
    conf = old / "plant" / "zenoh.json5"
    conf.write_text(conf.read_text().replace('"smcspo/*/hello/plant"', '"smcspo/*/hello"'))
    assert "older `smcspo secure init`" in err(["plant", *SCENARIO, "--run-id", "x", "--secure", str(old)])


def test_access_control_gives_each_role_the_keys_the_runtime_uses(monkeypatch):
    """Every key a participant publishes or subscribes to in a run is one the access control gives its role."""
    from smcspo.orchestrator.runtime import transport as tr
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario
    from smcspo.orchestrator.runtime.scenario import load_scenario

    used: dict[int, dict[str, set]] = {}

    def spy(name):
        orig = getattr(tr.InProcessTransport, name)

        def wrapper(self, key, *a, **kw):
            used.setdefault(id(self), {}).setdefault(name, set()).add(key)
            return orig(self, key, *a, **kw)
        monkeypatch.setattr(tr.InProcessTransport, name, wrapper)

    for name in ("publisher", "subscribe", "declare_presence", "watch_presence"):
        spy(name)
    # as in secure mode (outside it the orchestrator also listens on protocol 2's HELLO key, to answer it)
    monkeypatch.setattr(tr.InProcessTransport, "secure", True, raising=False)
    result = run_in_process_scenario(load_scenario("fake", ["time.duration=0.05"]), "acl-spy", path="messages")
    assert result.ok, result.error
    by_role = {}
    for ops in used.values():
        (token,) = ops["declare_presence"]
        by_role[token.rsplit("/", 1)[1]] = ops
    assert sorted(by_role) == sorted(ROLES)
    for role, ops in by_role.items():
        channels = {op: {k.split("/", 2)[2] for k in keys} for op, keys in ops.items()}
        assert channels["subscribe"] == set(SUBSCRIBES[role]), role
        assert channels["publisher"] <= set(PUBLISHES[role]), role
        assert channels["declare_presence"] == {f"alive/{role}"}
        assert channels["watch_presence"] <= {"alive/*", f"alive/{role}"} | {f"alive/{r}" for r in ROLES}


# --------------------------------------------------------------------------- real sessions


def test_access_control_matrix_with_real_sessions(secure_dir, other_dir):
    """Each certificate delivers and receives exactly its role's keys; no certificate, nothing."""
    import zenoh

    from smcspo.orchestrator.runtime.zenoh_transport import ZenohSettings, ZenohTransport, free_tcp_port
    from zenoh_intruder import CHANNELS, _config

    run = f"m{uuid.uuid4().hex[:8]}"
    eps = {r: f"tls/127.0.0.1:{free_tcp_port()}" for r in ROLES}
    got: dict[str, set] = {r: set() for r in ROLES}
    legit, intr = {}, {}
    try:
        for r in ROLES:
            connect = () if r == "orchestrator" else (eps["orchestrator"],)
            legit[r] = ZenohTransport(ZenohSettings(listen=(eps[r],), connect=connect, secure_dir=str(secure_dir),
                                                    role=r))
            for ch in SUBSCRIBES[r]:
                legit[r].subscribe(f"smcspo/{run}/{ch}", lambda key, msg, r=r: got[r].add(msg.decode()))
        kinds = ("nocert", "othercert", "tcp") + tuple(f"role:{r}" for r in ROLES)
        heard = {k: set() for k in kinds}
        for k in kinds:
            conf = _config(k, list(eps.values()), str(secure_dir), str(other_dir))
            intr[k] = s = zenoh.open(conf)
            for ch in CHANNELS:
                s.declare_subscriber(f"smcspo/{run}/{ch}", lambda x, k=k: heard[k].add(x.payload.to_bytes().decode()),
                                     allowed_origin=zenoh.Locality.REMOTE)
        # what access control must let through (and nothing else)
        want_legit = {r: {f"legit:{ch}" for x in ROLES if x != r for ch in PUBLISHES[x] if ch in SUBSCRIBES[r]}
                      | {f"{k}:{ch}" for k in kinds if k.startswith("role:") for ch in PUBLISHES[k[5:]]
                         if ch in SUBSCRIBES[r]} for r in ROLES}
        want_heard = {k: ({f"legit:{ch}" for ch in SUBSCRIBES[k[5:]] if any(ch in PUBLISHES[x] for x in ROLES)}
                          if k.startswith("role:") else set()) for k in kinds}
        assert all(want_heard[f"role:{r}"] for r in ROLES) and all(want_legit.values())  # the test can fail
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            for r in ROLES:
                for ch in PUBLISHES[r]:
                    legit[r].publish(f"smcspo/{run}/{ch}", f"legit:{ch}".encode())
            for k, s in intr.items():
                for ch in CHANNELS:
                    s.put(f"smcspo/{run}/{ch}", f"{k}:{ch}".encode(), allowed_destination=zenoh.Locality.REMOTE)
            if all(want_legit[r] <= got[r] for r in ROLES) and all(want_heard[k] <= heard[k] for k in kinds):
                break
            time.sleep(0.05)
        time.sleep(0.3)  # anything sent with the last round has arrived by now
        assert got == want_legit
        assert heard == want_heard
    finally:
        for s in intr.values():
            s.close()
        for t in legit.values():
            t.close()


def test_local_runs_listen_on_loopback_only_and_secure_listeners_want_a_certificate(procs, secure_dir):
    """`smcspo run` (no --listen) listens on loopback only; with --secure every listener is TLS with a client
    certificate; the same reader that sees the insecure run's messages is refused by the secure one."""
    run_args = ["run", "fake", "--duration", "5", "--realtime", "--json", "--no-record"]
    sha = {}
    for mode in ("insecure", "secure"):
        extra = ["--secure", str(secure_dir)] if mode == "secure" else []
        run_id = f"loop-{mode}-{uuid.uuid4().hex[:6]}"
        orch = procs.start(SMCSPO + run_args + extra + ["--run-id", run_id])
        listeners = tree_listeners(orch, 3)
        addrs = {a for socks in listeners.values() for a, _ in socks}
        assert addrs == {"127.0.0.1"}, listeners
        orch_port = listeners[orch.pid][0][1]
        proto = "tls" if mode == "secure" else "tcp"
        if mode == "secure":
            for pid, socks in listeners.items():
                for _, port in socks:
                    assert tls_handshake(port, secure_dir / "plant" / "ca.pem", None) == "refused", (pid, port)
                    assert tls_handshake(port, secure_dir / "plant" / "ca.pem", secure_dir / "plant") == "accepted"
        reader = start_intruders(procs, run_id, f"{proto}/127.0.0.1:{orch_port}",
                                 ["reader"] if mode == "insecure" else ["tcp", "nocert"], secure_dir, None)
        out, err = orch.communicate(timeout=120)
        assert orch.returncode == 0, err[-3000:]
        sha[mode] = json.loads(out)["trajectory_sha256"]
        seen = intruder_reports(reader)
        if mode == "insecure":
            assert sum(seen["reader"]["received"].values()) > 0, seen  # the reader works
        else:
            for kind, rep in seen.items():
                assert rep["received"] == {} and rep["tokens"] == [], rep
    assert sha["secure"] == sha["insecure"]


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_intruders_see_nothing_and_change_nothing_on_loopback(procs, secure_dir, other_dir, undisturbed_sha, group):
    """A secure --join run on loopback, with intruders forging (see GROUPS for when they start)."""
    from smcspo.orchestrator.runtime.zenoh_transport import free_tcp_port

    run_id = f"intr-{uuid.uuid4().hex[:8]}"
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    orch = procs.start(SMCSPO + ["run", *join_args(group), "--join", "--secure", str(secure_dir), "--listen", ep,
                                 "--run-id", run_id, "--no-record"])
    cmds, lines = join_commands(orch)
    assert not any("warning" in x for x in lines), lines
    before = group == "uncertified"
    intruders = start_intruders(procs, run_id, ep, GROUPS[group], secure_dir, other_dir) if before else None
    parts = {role: procs.start(cmd) for role, cmd in cmds.items()}
    if not before:
        wait_until_running(orch)
        intruders = start_intruders(procs, run_id, ep, GROUPS[group], secure_dir, other_dir)
    summary, err, perr = finish_run(orch, parts)
    assert summary["status"] == "completed" and summary["trajectory_sha256"] == undisturbed_sha[group]
    for role, e in perr.items():
        assert "reject" not in e, e[-2000:]  # no forged message ever reached a participant
    assert "reject" not in err
    check_intruder_reports(intruder_reports(intruders), GROUPS[group])


def finish_run(orch: subprocess.Popen, parts: dict) -> tuple[dict, str, dict]:
    """Wait for the orchestrator and the participants: (summary, orchestrator stderr, role -> stderr)."""
    out, err = orch.communicate(timeout=180)
    if not out.lstrip().startswith("{"):  # the text summary: "completed: N steps ..." .. "trajectory_sha256 X"
        lines = out.splitlines()
        sha = [x.split()[1] for x in lines if x.startswith("trajectory_sha256 ")]
        out = json.dumps({"status": lines[0].split(":")[0] if lines else "", "trajectory_sha256": sha[:1] and sha[0]})
    perr = {}
    for role, p in parts.items():
        if orch.returncode != 0 and p.poll() is None:
            p.kill()
        perr[role] = p.communicate(timeout=60)[1]
    assert orch.returncode == 0, err[-3000:] + "".join(f"\n--- {r}:\n{e[-2000:]}" for r, e in perr.items())
    for role, p in parts.items():
        assert p.returncode == 0, perr[role][-2000:]
    return json.loads(out), err, perr


def check_intruder_reports(seen: dict, kinds) -> None:
    assert sorted(seen) == sorted(kinds)
    for kind, rep in seen.items():
        assert rep["published"] > 0, rep  # it did try
        assert rep["received"] == {}, rep
        if not kind.startswith("role:"):
            assert rep["tokens"] == [], rep  # not even the run's presence


# --------------------------------------------------------------------------- network namespaces

SUBNET = "10.200.9"
HOSTS = ("orch", "plant", "ctrl", "intr")


@pytest.fixture
def hosts():
    """Four namespaces on one bridge (a fifth): orchestrator, plant, controller, intruder."""
    with bridged_namespaces(HOSTS, SUBNET) as names:
        yield names


def only_folder(ns: str, secure: Path, copy: Path, role: str, cmd: list[str]) -> list[str]:
    """``cmd`` in namespace ``ns`` seeing at ``secure`` only ``role``'s folder (copied from ``copy``), as a
    host would to which only that folder was copied (a tmpfs over ``secure`` in the command's own mount
    namespace, which `ip netns exec` makes)."""
    script = (f"mount -t tmpfs tmpfs {shlex.quote(str(secure))} && "
              f"cp -r {shlex.quote(str(copy / role))} {shlex.quote(str(secure / role))} && "
              f"ls {shlex.quote(str(secure))} >&2 && exec {shlex.join(cmd)}")
    return ["ip", "netns", "exec", ns, "sh", "-c", script]


@pytest.mark.netns
@pytest.mark.parametrize("group", sorted(GROUPS))
def test_intruders_see_nothing_and_change_nothing_across_namespaces(procs, hosts, secure_dir, other_dir, tmp_path,
                                                                   undisturbed_sha, group):
    """Orchestrator, plant, controller and intruder on four hosts; each participant host has only its folder."""
    copy = tmp_path / "copy"
    shutil.copytree(secure_dir, copy)
    run_id = f"ns-{uuid.uuid4().hex[:8]}"
    ep = f"tls/{SUBNET}.1:7447"
    orch = procs.start(["ip", "netns", "exec", hosts["orch"], *SMCSPO, "run", *join_args(group), "--join",
                        "--secure", str(secure_dir), "--listen", "tls/0.0.0.0:7447", "--host", f"{SUBNET}.1",
                        "--run-id", run_id, "--no-record"])
    cmds, lines = join_commands(orch)
    assert not any("warning" in x for x in lines), lines
    copy_line = next(x for x in lines if "copy to each" in x)
    assert f"{secure_dir / 'plant'}/" in copy_line and f"{secure_dir / 'controller'}/" in copy_line
    for role, cmd in cmds.items():
        assert cmd[cmd.index("--secure") + 1] == str(secure_dir) and f"--connect={ep}" in "=".join(cmd)
    intruder_cmd = dict(procs=procs, run_id=run_id, connect=ep, kinds=GROUPS[group], secure=secure_dir,
                        other=other_dir, prefix=["ip", "netns", "exec", hosts["intr"]])
    before = group == "uncertified"
    intruders = start_intruders(**intruder_cmd) if before else None
    parts = {role: procs.start(only_folder(hosts["plant" if role == "plant" else "ctrl"], secure_dir, copy, role,
                                           cmd)) for role, cmd in cmds.items()}
    if not before:
        wait_until_running(orch)
        intruders = start_intruders(**intruder_cmd)
    summary, err, perr = finish_run(orch, parts)
    assert summary["status"] == "completed" and summary["trajectory_sha256"] == undisturbed_sha[group]
    for role, e in perr.items():
        assert e.splitlines()[0] == role, e[-2000:]  # its host saw only its own folder
        assert "reject" not in e, e[-2000:]
    check_intruder_reports(intruder_reports(intruders), GROUPS[group])
    assert sorted(p.name for p in secure_dir.iterdir()) == sorted(ROLES)  # the tmpfs stayed in its namespace


@pytest.mark.netns
def test_join_warns_once_when_insecure_on_a_non_loopback_address(procs, hosts, secure_dir):
    """An insecure --join run on 0.0.0.0 prints one warning line; the same run in secure mode none."""
    for extra, listen, warnings in (([], "tcp/0.0.0.0:7447", 1), (["--secure", str(secure_dir)],
                                                                  "tls/0.0.0.0:7448", 0)):
        orch = procs.start(["ip", "netns", "exec", hosts["orch"], *SMCSPO, "run", *SCENARIO, "--join", *extra,
                            "--listen", listen, "--host", f"{SUBNET}.1", "--no-record"])
        if extra:
            _, lines = join_commands(orch)
        else:
            lines = []
            while not any(x.startswith("  controller: ") for x in lines):
                line = orch.stderr.readline()
                assert line, "".join(lines)
                lines.append(line)
        found = [x for x in lines if "warning" in x]
        assert len(found) == warnings, lines
        if warnings:
            assert "anyone who reaches the port can read and steer the run" in found[0]
        orch.kill()
        orch.communicate(timeout=30)


# --------------------------------------------------------------------------- a second holder of a role's certificate

#: at start-up, before the participants: each certificate announcing a role that is not its own (the
#: plant's as the controller, ...), and the orchestrator's forging START, GRANT, END and ABORT
SQUAT_OTHER = ("claim:plant:controller", "claim:controller:plant", "claim:orchestrator:plant",
               "claim:orchestrator:controller", "forge:orchestrator")
#: mid-run: each certificate forging every kind its role publishes, on its own role's keys
FORGE_OWN = ("forge:plant", "forge:controller", "forge:orchestrator")


def test_a_role_certificate_cannot_announce_another_role_at_start_up(procs, secure_dir, other_dir, undisturbed_sha):
    """Squatters with each role's certificate claim the other roles before the participants start: the
    run completes with the undisturbed trajectory; their HELLOs that got through access control (on their
    own role's key) were refused for naming another role."""
    from smcspo.orchestrator.runtime.zenoh_transport import free_tcp_port

    run_id = f"squat-{uuid.uuid4().hex[:8]}"
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    orch = procs.start(SMCSPO + ["run", *SCENARIO, "--json", "--join", "--secure", str(secure_dir), "--listen", ep,
                                 "--run-id", run_id, "--no-record"])
    cmds, _ = join_commands(orch)
    for role, cmd in cmds.items():
        assert "--orchestrator-id" in cmd, cmd
    squatters = start_intruders(procs, run_id, ep, SQUAT_OTHER, secure_dir, other_dir, scenario=SCENARIO)
    time.sleep(1.0)  # their HELLOs reach the orchestrator before the participants'
    parts = {role: procs.start(cmd) for role, cmd in cmds.items()}
    summary, err, perr = finish_run(orch, parts)
    assert summary["status"] == "completed" and summary["trajectory_sha256"] == undisturbed_sha["uncertified"]
    assert "refused_sessions" not in summary, summary
    reasons = [r["reason"] for r in summary["rejections"]]
    for wrong, key in (("CONTROLLER", "plant"), ("PLANT", "controller")):
        assert any(f"HELLO naming role {wrong} on the {key}'s key" in r for r in reasons), reasons
    for role, e in perr.items():  # the orchestrator certificate's START, GRANT and END reached them: refused
        assert "not the orchestrator" in e or "not the run's first" in e, e[-2000:]
    reports = intruder_reports(squatters)
    assert all(r["published"] > 0 for r in reports.values()), reports


@pytest.mark.parametrize("role", ["plant", "controller"])
def test_a_second_holder_of_a_role_certificate_at_start_up_is_the_only_one_heard(procs, secure_dir, other_dir,
                                                                                 role):
    """A squatter with the role's own certificate says a valid HELLO of it first: the orchestrator admits
    it and hears nothing of the real participant, which START refuses (it exits naming the session that
    holds its role; its HELLO, if it came, is counted); the run ends blaming the role at step 0 (the
    squatter never steps)."""
    from smcspo.orchestrator.runtime.zenoh_transport import free_tcp_port

    run_id = f"own-{uuid.uuid4().hex[:8]}"
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    args = [*SCENARIO, "--deadline", "1"]
    orch = procs.start(SMCSPO + ["run", *args, "--json", "--join", "--secure", str(secure_dir), "--listen", ep,
                                 "--run-id", run_id, "--no-record"])
    cmds, _ = join_commands(orch)
    squatter = start_intruders(procs, run_id, ep, [f"claim:{role}:{role}"], secure_dir, other_dir, scenario=args)
    time.sleep(1.0)
    parts = {r: procs.start(cmd) for r, cmd in cmds.items()}
    out, err = orch.communicate(timeout=120)
    perr = {r: p.communicate(timeout=60)[1] for r, p in parts.items()}
    summary = json.loads(out)
    assert summary["blamed"] == role and summary["steps"] == 0, (summary.get("error"), err[-2000:])
    # the real participant was refused by START (which named the squatter) and exited saying so
    assert parts[role].returncode == 1 and "refused: session" in perr[role] and f"holds the {role} role" in perr[role]
    # if its HELLO reached the orchestrator before that, it was refused as a second claimant and counted
    # (the run may start on the squatter's HELLO and the real one's token, before the real HELLO arrives)
    refused = summary.get("refused_sessions", {})
    assert refused in ({}, {role: 1}), summary
    if refused:
        assert any(f"HELLO for role {role.upper()}" in r["reason"] and "not the admitted one" in r["reason"]
                   for r in summary["rejections"]), summary["rejections"]
    intruder_reports(squatter)


def test_second_holders_of_each_role_certificate_forging_mid_run_change_nothing(procs, secure_dir, other_dir,
                                                                               undisturbed_sha):
    """Once the run is running, a session with each role's certificate forges every kind that role
    publishes (SAMPLE, OBSERVATION, COMMAND of the current step, HELLO, ABORT, START, GRANT, END): each
    reaches its receivers through access control and is refused there for its session; the run completes
    with the undisturbed trajectory."""
    from smcspo.orchestrator.runtime.zenoh_transport import free_tcp_port

    run_id = f"forge-{uuid.uuid4().hex[:8]}"
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    orch = procs.start(SMCSPO + ["run", *SCENARIO_RUNNING, "--join", "--secure", str(secure_dir), "--listen", ep,
                                 "--run-id", run_id, "--no-record"])
    cmds, _ = join_commands(orch)
    parts = {role: procs.start(cmd) for role, cmd in cmds.items()}
    wait_until_running(orch)
    forgers = start_intruders(procs, run_id, ep, FORGE_OWN, secure_dir, other_dir, scenario=SCENARIO_RUNNING)
    summary, err, perr = finish_run(orch, parts)
    assert summary["status"] == "completed" and summary["trajectory_sha256"] == undisturbed_sha["wrong-role"]
    assert "SAMPLE from session" in perr["controller"] and "not the admitted plant" in perr["controller"], \
        perr["controller"][-3000:]
    assert "not the admitted controller" in perr["plant"] or "not the orchestrator" in perr["plant"], \
        perr["plant"][-3000:]
    assert "not the admitted one" in err, err[-3000:]  # the orchestrator refused the forged HELLO/ABORT/...
    reports = intruder_reports(forgers)
    assert all(r["published"] > 0 for r in reports.values()), reports
