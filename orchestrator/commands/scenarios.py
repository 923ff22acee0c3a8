"""``smcspo scenarios``: the shipped scenarios with their descriptions (``--keys``: every key; ``--schema``: the
JSON Schema of a scenario file, for an editor's TOML support)."""

from __future__ import annotations

import argparse
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser("scenarios", help="list the shipped scenarios (--keys: every scenario key)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--keys", action="store_true",
                   help="print every scenario key with its default, unit and meaning (docs/scenarios.md)")
    p.add_argument("--schema", action="store_true",
                   help="print the JSON Schema of a scenario file (the shipped scenario.schema.json; an editor's "
                        "TOML support reads it: docs/scenarios.md)")
    p.set_defaults(handler=_handler)


def _handler(args) -> int:
    if args.schema:
        from smcspo.orchestrator.runtime.scenario_keys import json_schema_text

        sys.stdout.write(json_schema_text())
        return 0
    if args.keys:
        from smcspo.orchestrator.runtime.scenario_keys import markdown

        sys.stdout.write(markdown())
        return 0
    import tomllib

    from smcspo.orchestrator.runtime.scenario import SCENARIO_DIR

    rows = []
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            rows.append((path.stem, f"(unreadable: {exc})", ""))
            continue
        sc = data.get("scenario", {})
        rec = "on" if data.get("recording", {}).get("enabled", True) else "off"
        rows.append((sc.get("name", path.stem), sc.get("description", ""), rec))
    width = max(len(r[0]) for r in rows)
    print(f"{'scenario':<{width}}  recording  description")
    for name, desc, rec in rows:
        print(f"{name:<{width}}  {rec:<9}  {desc}")
    print("\nrun one with `smcspo run NAME` (or a path to your own TOML file); every key: `smcspo scenarios --keys`")
    return 0
