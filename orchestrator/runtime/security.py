"""Secure mode: a run CA, one certificate per role, Zenoh mutual TLS and Zenoh access control.

No cryptography of this project's own: the certificates are made with the
``cryptography`` package, the links are Zenoh's ``tls/`` links (rustls, TLS
1.3) with client certificates required, and who may publish or subscribe to
what is Zenoh's access control (``access_control``), which identifies the
remote end of each link by the common name (CN) of its certificate.

:func:`init_secure_dir` writes a directory with one folder per role
(:data:`ROLES`)::

    DIR/orchestrator/ca.pem      the run CA's certificate (the same in every folder)
    DIR/orchestrator/cert.pem    this role's certificate, signed by the run CA
    DIR/orchestrator/key.pem     this role's private key (mode 0600)
    DIR/orchestrator/zenoh.json5 the Zenoh settings of this role: transport/link/tls and
                                 access_control (JSON, so JSON5; paths relative to the folder)
    DIR/plant/...  DIR/controller/...

The CA's private key is never written: once the three certificates are
signed, nobody can issue another certificate of this CA, so the three
folders are the whole trust domain of the runs that use ``DIR``. A host
needs only the folder of the role it runs.

The access control (:func:`access_control`) is the same in every folder and
is enforced by every participant on every link: a message or declaration is
allowed only if the CN of the link's certificate names a role and the key is
one the protocol gives that role (:data:`PUBLISHES`, :data:`SUBSCRIBES`,
liveliness tokens ``alive/<role>``); everything else is denied (Zenoh's
``default_permission = "deny"``). Keys are written ``smcspo/*/<channel>``:
the rules hold for every run id, since a directory is made before a run id
exists.

:func:`apply_secure_settings` is the one place a ``zenoh.Config`` gets
them (called by :func:`orchestrator.runtime.zenoh_transport.zenoh_config`).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from smcspo.common.errors import SecurityError

#: The roles of a run, each with its own certificate.
ROLES: tuple[str, ...] = ("orchestrator", "plant", "controller")

#: Channels (``smcspo/<run_id>/<channel>``, :class:`orchestrator.runtime.protocol.Keys`) each
#: role publishes on. HELLO, a participant's ABORT and the scenario description (sent with HELLO,
#: read only to name the key of a mismatch) are on keys of the sender's role, so a certificate can
#: announce, abort or describe only its own role. START goes on the grant key.
PUBLISHES: dict[str, tuple[str, ...]] = {
    "orchestrator": ("grant", "control"),
    "plant": ("sample", "observation", "hello/plant", "scenario/plant", "abort/plant"),
    "controller": ("command", "hello/controller", "scenario/controller", "abort/controller"),
}
#: Channels each role subscribes to (its inputs).
SUBSCRIBES: dict[str, tuple[str, ...]] = {
    "orchestrator": ("observation", "hello/plant", "hello/controller", "scenario/plant", "scenario/controller",
                     "abort/plant", "abort/controller"),
    "plant": ("grant", "command", "control"),
    # the controller takes the grant key for START (which sessions the run admitted)
    "controller": ("sample", "grant", "control"),
}
#: The files of one role's folder.
ROLE_FILES: tuple[str, ...] = ("ca.pem", "cert.pem", "key.pem", "zenoh.json5")
SETTINGS_FILE = "zenoh.json5"
#: Days a directory's certificates stay valid unless told otherwise.
DEFAULT_DAYS = 30

_TLS_PATH_KEYS = ("root_ca_certificate", "listen_certificate", "listen_private_key",
                  "connect_certificate", "connect_private_key")


def _keys(channels) -> list[str]:
    return [f"smcspo/*/{c}" for c in channels]


def common_name(role: str, tag: str) -> str:
    """The certificate CN of ``role`` in the directory tagged ``tag``.

    Under the reserved top-level domain ``.invalid`` (RFC 2606), which no
    public certificate authority issues names in: Zenoh's TLS client also
    trusts the public Web PKI roots, and a certificate from one of them can
    therefore never carry a CN the access control knows.
    """
    return f"{role}.{tag}.smcspo.invalid"


def access_control(cns: dict[str, str]) -> dict:
    """Zenoh ``access_control`` settings: each role (by certificate CN) its keys, the rest denied.

    Flows are seen from the node that applies the rules: ``ingress`` is what a
    peer of that CN sends us, ``egress`` what we send it. Per role ``r``:

    - ingress ``put`` only on the channels ``r`` publishes; egress ``put`` only on its inputs;
    - ingress ``declare_subscriber`` only on its inputs (a wider expression such as
      ``smcspo/**`` is not included in any rule and so denied); egress only for the
      channels ``r`` publishes (our subscriptions it can feed);
    - ingress liveliness token only ``alive/r``; liveliness tokens, subscribers and
      queries on ``alive/*`` both ways.
    """
    rules, subjects, policies = [], [], []
    for r in ROLES:
        ids = []

        def rule(name: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> None:
            rid = f"{r}-{name}"
            rules.append({"id": rid, "messages": messages, "flows": flows, "permission": "allow",
                          "key_exprs": key_exprs})
            ids.append(rid)

        rule("puts", ["put"], ["ingress"], _keys(PUBLISHES[r]))
        rule("receives", ["put"], ["egress"], _keys(SUBSCRIBES[r]))
        rule("subscribes", ["declare_subscriber"], ["ingress"], _keys(SUBSCRIBES[r]))
        rule("feeds", ["declare_subscriber"], ["egress"], _keys(PUBLISHES[r]))
        rule("token", ["liveliness_token"], ["ingress"], [f"smcspo/*/alive/{r}"])
        rule("sees-tokens", ["liveliness_token"], ["egress"], ["smcspo/*/alive/*"])
        rule("watches", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress", "egress"],
             ["smcspo/*/alive/*"])
        subjects.append({"id": r, "cert_common_names": [cns[r]]})
        policies.append({"id": f"{r}-policy", "rules": ids, "subjects": [r]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def role_settings(cns: dict[str, str]) -> dict:
    """The ``zenoh.json5`` of a role folder (paths relative to the folder)."""
    tls = {"root_ca_certificate": "ca.pem",
           "listen_certificate": "cert.pem", "listen_private_key": "key.pem",
           "connect_certificate": "cert.pem", "connect_private_key": "key.pem",
           # a listener accepts only peers that present a certificate of the run CA
           "enable_mtls": True,
           # the hosts are not known when the directory is made, so a certificate names a
           # role, not a host: a peer is identified by its CN through the access control
           "verify_name_on_connect": False}
    return {"transport": {"link": {"protocols": ["tls"], "tls": tls}}, "access_control": access_control(cns)}


@dataclass(frozen=True)
class SecureDir:
    """What :func:`init_secure_dir` made.

    Attributes
    ----------
    path : Path
    ca_name : str
        The run CA's CN.
    common_names : dict of str to str
        Role -> certificate CN.
    not_after : datetime
        When the certificates expire (UTC).
    """

    path: Path
    ca_name: str
    common_names: dict
    not_after: _dt.datetime


def _x509():
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError as exc:  # pragma: no cover - a dependency
        raise SecurityError("the `cryptography` package is not importable; "
                            "install it with `pip install cryptography`") from exc
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def _write_private(path: Path, data: bytes, mode: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def init_secure_dir(path: str | os.PathLike, days: int = DEFAULT_DAYS) -> SecureDir:
    """Make a run CA and a certificate and key per role; write the Zenoh settings of each role.

    Parameters
    ----------
    path : path
        A directory that does not exist yet or is empty (nothing is overwritten).
    days : int
        Validity of the certificates, days (>= 1).

    Raises
    ------
    SecurityError
        ``path`` holds files already, cannot be written, or ``days`` < 1.
    """
    x509, hashes, serialization, ec, eku, oid = _x509()
    if not isinstance(days, int) or days < 1:
        raise SecurityError(f"certificate validity must be at least 1 day, got {days!r}")
    root = Path(path)
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise SecurityError(f"{root} exists and is not an empty directory; secure init never overwrites: "
                            "give a new directory")
    try:
        root.mkdir(parents=True, exist_ok=True)
        os.chmod(root, 0o700)
    except OSError as exc:
        raise SecurityError(f"cannot create {root}: {exc.strerror or exc}") from exc
    tag = secrets.token_hex(6)
    now = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0)
    not_before, not_after = now - _dt.timedelta(minutes=5), now + _dt.timedelta(days=days)

    def name(cn: str):
        return x509.Name([x509.NameAttribute(oid.COMMON_NAME, cn)])

    def key_usage(**on):
        flags = dict.fromkeys(("digital_signature", "content_commitment", "key_encipherment", "data_encipherment",
                               "key_agreement", "key_cert_sign", "crl_sign", "encipher_only", "decipher_only"),
                              False)
        return x509.KeyUsage(**{**flags, **on})

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = f"smcspo run CA {tag}"
    ca = (x509.CertificateBuilder().subject_name(name(ca_name)).issuer_name(name(ca_name))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(not_before).not_valid_after(not_after)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(key_usage(key_cert_sign=True, crl_sign=True), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .sign(ca_key, hashes.SHA256()))
    ca_pem = ca.public_bytes(serialization.Encoding.PEM)
    cns = {r: common_name(r, tag) for r in ROLES}
    settings = json.dumps(role_settings(cns), indent=2) + "\n"
    try:
        for r in ROLES:
            key = ec.generate_private_key(ec.SECP256R1())
            cert = (x509.CertificateBuilder().subject_name(name(cns[r])).issuer_name(ca.subject)
                    .public_key(key.public_key()).serial_number(x509.random_serial_number())
                    .not_valid_before(not_before).not_valid_after(not_after)
                    .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                    .add_extension(key_usage(digital_signature=True), critical=True)
                    # each certificate both listens (server) and connects (client)
                    .add_extension(x509.ExtendedKeyUsage([eku.SERVER_AUTH, eku.CLIENT_AUTH]), critical=False)
                    .add_extension(x509.SubjectAlternativeName([x509.DNSName(cns[r])]), critical=False)
                    .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                                   critical=False)
                    .sign(ca_key, hashes.SHA256()))
            folder = root / r
            folder.mkdir(mode=0o700)
            _write_private(folder / "key.pem", key.private_bytes(
                serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()), 0o600)
            _write_private(folder / "cert.pem", cert.public_bytes(serialization.Encoding.PEM), 0o644)
            _write_private(folder / "ca.pem", ca_pem, 0o644)
            _write_private(folder / SETTINGS_FILE, settings.encode(), 0o644)
    except OSError as exc:
        raise SecurityError(f"cannot write the secure directory {root}: {exc.strerror or exc}") from exc
    return SecureDir(root, ca_name, cns, not_after)


def role_folder(path: str | os.PathLike, role: str) -> Path:
    """``DIR/<role>``: the files a host running ``role`` needs."""
    if role not in ROLES:
        raise SecurityError(f"unknown role {role!r}; roles are {', '.join(ROLES)}")
    return Path(path).expanduser().resolve() / role


def load_role_settings(path: str | os.PathLike, role: str) -> dict:
    """The Zenoh settings of ``role`` from ``DIR/<role>/``, file paths made absolute, checked.

    Checked before Zenoh sees them, so a wrong directory is one clear error and
    not a TLS handshake failure later: every file is there, the certificate is
    signed by the folder's CA, is in its validity period, and its CN is the one
    the access control gives ``role``.

    Raises
    ------
    SecurityError
        naming the file and what to do.
    """
    x509, _, _, ec, _, oid = _x509()
    folder = role_folder(path, role)
    hint = (f"copy the folder {role}/ of the directory made by `smcspo secure init` to {folder}, "
            "or make one with `smcspo secure init DIR`")
    for f in ROLE_FILES:
        if not (folder / f).is_file():
            raise SecurityError(f"--secure {path}: {folder / f} is missing; {hint}")
    try:
        settings = json.loads((folder / SETTINGS_FILE).read_text())
        tls = dict(settings["transport"]["link"]["tls"])
        acl = settings["access_control"]
        protocols = settings["transport"]["link"]["protocols"]
        subject = next(s for s in acl["subjects"] if s["id"] == role)
        expected_cn = subject["cert_common_names"][0]
    except (OSError, ValueError, KeyError, TypeError, IndexError, StopIteration) as exc:
        raise SecurityError(f"--secure {path}: {folder / SETTINGS_FILE} is not the Zenoh settings "
                            f"`smcspo secure init` writes ({type(exc).__name__}: {exc}); {hint}") from exc
    try:
        cns = {s["id"]: s["cert_common_names"][0] for s in acl["subjects"]}
        current = acl == access_control(cns)
    except (KeyError, TypeError, IndexError):
        current = False
    if not current:
        raise SecurityError(f"--secure {path}: the access-control rules in {folder / SETTINGS_FILE} are not "
                            "the ones this version of smcspo needs (wire protocol "
                            f"{_protocol_version()}: a directory made by an older `smcspo secure init`?); make a "
                            "new directory with `smcspo secure init DIR` and copy its folders again")
    for k in _TLS_PATH_KEYS:
        p = Path(str(tls.get(k, "")))
        tls[k] = str(p if p.is_absolute() else folder / p)
        if not Path(tls[k]).is_file():
            raise SecurityError(f"--secure {path}: {SETTINGS_FILE} names {k} = {tls[k]}, which does not exist")
    try:
        ca = x509.load_pem_x509_certificate(Path(tls["root_ca_certificate"]).read_bytes())
        cert = x509.load_pem_x509_certificate(Path(tls["listen_certificate"]).read_bytes())
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, OSError) as exc:
        raise SecurityError(f"--secure {path}: {tls['listen_certificate']} is not a certificate signed by "
                            f"{tls['root_ca_certificate']} ({exc}); {hint}") from exc
    cns = [a.value for a in cert.subject.get_attributes_for_oid(oid.COMMON_NAME)]
    if cns != [expected_cn]:
        raise SecurityError(f"--secure {path}: {tls['listen_certificate']} is the certificate of {cns}, "
                            f"not of the {role} ({expected_cn}); {hint}")
    now = _dt.datetime.now(_dt.timezone.utc)
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
        raise SecurityError(f"--secure {path}: {tls['listen_certificate']} is valid from "
                            f"{cert.not_valid_before_utc:%Y-%m-%d %H:%M} to {cert.not_valid_after_utc:%Y-%m-%d %H:%M} "
                            "UTC, not now; make a new directory with `smcspo secure init DIR`")
    return {"transport/link/protocols": protocols, "transport/link/tls": tls, "access_control": acl}


def _protocol_version() -> int:
    from smcspo.orchestrator.runtime.protocol import PROTOCOL_VERSION

    return PROTOCOL_VERSION


def apply_secure_settings(conf, path: str | os.PathLike, role: str) -> None:
    """Insert ``role``'s TLS and access-control settings of ``DIR`` into the ``zenoh.Config`` ``conf``."""
    for key, value in load_role_settings(path, role).items():
        conf.insert_json5(key, json.dumps(value))


def is_secure_endpoint(endpoint: str) -> bool:
    """Whether a Zenoh endpoint is a TLS one (``tls/host:port``)."""
    return endpoint.partition("/")[0] == "tls"


def check_secure_endpoints(endpoints, what: str) -> None:
    """Raise SecurityError unless every endpoint is ``tls/``."""
    for e in endpoints:
        if not is_secure_endpoint(e):
            raise SecurityError(f"{what} {e}: a secure run uses only tls/ endpoints "
                                f"(e.g. tls/{e.partition('/')[2] or '127.0.0.1:7447'})")
