"""``smcspo secure init DIR``: the certificates and Zenoh settings of secure mode.

Writes a run CA and, for each role (orchestrator, plant, controller), a
folder ``DIR/<role>/`` with the CA's certificate, the role's certificate and
private key, and the role's Zenoh settings (mutual TLS; access control that
lets the role publish and subscribe only its own keys). The CA's private key
is not kept. Use the directory with ``--secure DIR`` on ``run``, ``plant``,
``controller`` and ``orchestrate`` (or ``[security] dir`` in a scenario);
a host needs only the folder of the role it runs. See docs/security.md.
"""

from __future__ import annotations

import argparse
import os


def register(subparsers) -> None:
    p = subparsers.add_parser("secure", help="secure mode: make a run CA and a certificate per role",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="secure_command", metavar="ACTION", required=True)
    init = sub.add_parser("init", help="write a run CA, a certificate and key per role, and their Zenoh settings",
                          description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    init.add_argument("dir", metavar="DIR", help="a new (or empty) directory")
    init.add_argument("--days", type=int, default=None,
                      help="days the certificates stay valid (default 30)")
    init.set_defaults(handler=handle_init)


def handle_init(args) -> int:
    from smcspo.orchestrator.runtime.security import DEFAULT_DAYS, ROLE_FILES, ROLES, init_secure_dir

    made = init_secure_dir(args.dir, DEFAULT_DAYS if args.days is None else args.days)
    root = os.path.abspath(made.path)
    print(f"{root}: run CA {made.ca_name!r}, certificates valid until {made.not_after:%Y-%m-%d %H:%M} UTC "
          "(the CA's private key is not kept)")
    for role in ROLES:
        print(f"  {os.path.join(root, role)}/  {' '.join(ROLE_FILES)}  (certificate CN {made.common_names[role]})")
    print("A host needs only the folder of the role it runs, at the same path; keep key.pem private.")
    print(f"Local run:  smcspo run --secure {root}")
    print(f"Two hosts:  smcspo run --join --secure {root} --listen tls/0.0.0.0:7447 --host ADDRESS")
    return 0
