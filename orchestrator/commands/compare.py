"""``smcspo compare A.rrd B.rrd [...]``: put recorded runs side by side.

Every run after the first is compared with the first (the reference) on the
steps both hold (aligned on step): per joint and per signal (q, e = q - q_ref
in deg; tau in N m; lambda_d in 1/s) the largest and the RMS difference, the
first step where it exceeds the tolerance, and the scenario keys that differ.
Default tolerances: q and e 1 deg/s x dt (0.002 deg at dt = 2 ms), tau 1e-3 N m,
lambda_d 1e-3 1/s; change one with --tol q=0.01, or compare bit for bit with
--exact. Runs of different lengths are compared on their common steps (and it
says so); runs of different joints or dt are refused (exit code 2).

Writes PNG overlays (q.png, e.png, tau.png, lambda_d.png, q_diff.png) and
compare.rrd, one Rerun recording holding every run, into --out (default
<A stem>-compare/ next to A); --view opens compare.rrd in the Rerun viewer,
whose layout overlays the same signal of every run in one panel per joint
(--web serves the web viewer instead, no display needed).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("compare", help="compare recorded runs per joint and signal, aligned on step",
                              description=__doc__.split("\n\n", 1)[1],
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", metavar="FILE", help="smcspo .rrd recordings; the first is the reference")
    p.add_argument("--out", type=Path, default=None, help="folder for the PNG overlays and compare.rrd")
    p.add_argument("--tol", action="append", default=[], metavar="SIGNAL=VALUE",
                   help="tolerance of the first differing step for q, e (deg), tau (N m) or lambda_d (1/s); "
                        "repeatable")
    p.add_argument("--exact", action="store_true", help="every tolerance 0: the first step that differs at all")
    p.add_argument("--no-plots", action="store_true", help="write no PNG and no compare.rrd (not with --view)")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--view", action="store_true", help="open compare.rrd in the Rerun viewer")
    view.add_argument("--web", action="store_true", help="serve compare.rrd in the Rerun web viewer")
    p.set_defaults(handler=handle)


def handle(args) -> int:
    from smcspo.common.errors import RecordingError
    from smcspo.orchestrator.recording import compare, read_recording, replay

    if len(args.files) < 2:
        raise RecordingError("compare needs at least two recordings (the first is the reference)")
    if args.no_plots and (args.view or args.web):
        raise RecordingError("--view and --web open the compare.rrd that --no-plots does not write")
    if args.view and not replay.has_display():
        raise RecordingError("no display: $DISPLAY and $WAYLAND_DISPLAY are unset, so the Rerun viewer cannot "
                             "open a window here; use --web to serve the web viewer instead")
    runs = [read_recording(f) for f in args.files]
    tol = compare.parse_tolerances(args.tol, runs[0].dt, exact=args.exact)
    diffs = compare.compare_runs(runs, tol)
    plots: dict = {}
    overlay = None
    if not args.no_plots:
        out = args.out if args.out is not None else runs[0].path.with_name(runs[0].path.stem + "-compare")
        plots = compare.write_plots(runs, out)
        overlay = compare.write_overlay_recording(runs, Path(out) / compare.OVERLAY_FILE)
    if args.json:
        print(json.dumps(compare.comparison_dict(diffs, plots, overlay), indent=2))
    else:
        print(compare.format_comparison(diffs))
        for name, path in plots.items():
            print(f"  {name:<9} {path}")
        if overlay is not None:
            print(f"  overlay   {overlay}  (smcspo compare ... --view, or rerun {overlay})")
    if overlay is not None and (args.view or args.web):
        return replay.open_rrd(overlay, web=args.web)
    return 0
