"""``smcspo recover FILE``: finalise a recording whose writer was killed (``kill -9``, power loss).

A killed orchestrator leaves every step up to its last flush (at most 250 steps
are lost) in a file without Rerun's footer, which ``rerun rrd verify`` refuses.
This rewrites it with its footer (in place, or to ``--out``): the same steps,
read back and compared before anything is replaced.
"""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser("recover", help="finalise a recording left without footer by a killed run",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE", help="an smcspo .rrd recording")
    p.add_argument("--out", metavar="PATH", help="write the recovered recording here (default: in place)")
    p.set_defaults(handler=_handler)


def _handler(args) -> int:
    from smcspo.orchestrator.recording import recover_recording

    r = recover_recording(args.file, args.out)
    if r.already_complete:
        print(f"{args.file} is complete (it has its footer): {r.steps} steps; nothing to recover")
    else:
        dropped = f", {r.dropped_partial_steps} steps of a batch cut by the kill dropped" \
            if r.dropped_partial_steps else ""
        print(f"recovered {r.path}: {r.steps} steps{dropped}; `rerun rrd verify {r.path}` accepts it")
    return 0
