"""Run a scenario from Python and plot joint 2's tracking and the ES gain.

    python examples/run_and_plot.py [--scenario default] [--duration 9] [--out run.png]
"""

import argparse

import matplotlib

matplotlib.use("Agg")  # files only, no window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import smcspo  # noqa: E402

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--duration", type=float, default=None, help="s of simulated time (default: the scenario's)")
    ap.add_argument("--out", default="run.png")
    args = ap.parse_args()

    overrides = {} if args.duration is None else {"time.duration": args.duration}
    run = smcspo.run(args.scenario, set=overrides)
    print(f"{run.status}: {run.n_steps} steps, trajectory_sha256 {run.trajectory_sha256[:12]}")

    j = 1  # joint 2 (0-based column)
    fig, (ax_q, ax_e, ax_l) = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    ax_q.plot(run.t, np.rad2deg(run.q[:, j]), label="q")
    ax_q.plot(run.t, np.rad2deg(run.q_ref[:, j]), "--", label="q_ref")
    ax_q.set_ylabel("deg")
    ax_q.set_title(f"{run.joint_names[j]}: position (deg)")
    ax_q.legend()
    ax_e.plot(run.t, np.rad2deg(run.e[:, j]))
    ax_e.set_ylabel("deg")
    ax_e.set_title("tracking error e = q - q_ref (deg)")
    ax_l.plot(run.t, run.lambda_d[:, j])
    ax_l.set_ylabel(run.units["lambda_d"])
    ax_l.set_title(f"ES gain lambda_d ({run.units['lambda_d']})")
    ax_l.set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
