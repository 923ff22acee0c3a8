"""``smcspo export FILE.rrd --format parquet|csv|mcap [--out PATH]``: a recording as a per-step table or a ROS 2 bag.

parquet, csv: one row per step, one column per signal and joint (``q.<joint> [rad]``, ...,
units in the names; Parquet also keeps them as column metadata), for pandas,
MATLAB and spreadsheets. mcap: a ROS 2 bag in MCAP (``/joint_states`` and the
controller's signals, docs/recording.md) for Foxglove, PlotJuggler and ``ros2 bag play``.
The format defaults to the suffix of ``--out``, else Parquet; the output defaults to the
recording's path with the format's suffix.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("export", help="a recording (.rrd) as a per-step Parquet or CSV table, or a ROS 2 "
                                             "bag (MCAP)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recording", help="the .rrd file of a run")
    p.add_argument("--format", choices=("parquet", "csv", "mcap"),
                   help="table format, or mcap: a ROS 2 bag (default: from --out, else parquet)")
    p.add_argument("--out", metavar="PATH", help="output file (default: the recording's path, new suffix)")
    p.set_defaults(handler=handle)


def handle(args) -> int:
    from smcspo.orchestrator.recording.export import export_recording

    fmt = args.format
    if fmt is None:
        suffix = Path(args.out).suffix.lstrip(".") if args.out else ""
        fmt = suffix if suffix in ("parquet", "csv", "mcap") else "parquet"
    path = export_recording(args.recording, fmt, args.out)
    print(f"wrote {path}")
    return 0
