"""What the best compensation of a step load can leave on an arm with one lightly damped mode, as
contarm_planner.learning.load_residual_bound works it out (the load and the loaded mode known exactly,
the corrections planned with the whole future known): the largest error from 5 samples after the
detection on, and the largest correction, for detections n rows after the load's first (the row that
shows its first sample of motion: the clock demo's "detected after [samples]" less one) and the
regularisations mu of LoadOnRepeatedRun. Sizes are relative to the load's static displacement; with
`--displacement` and `--arm-length` also in mm and % L.

    scripts/with_env.sh python scripts/load_bound.py [--frequency 0.92] [--damping 0.09] [--delay 0]
        [--dt 0.03] [--displacement 0.055] [--arm-length 0.59] [--json out.json]

The defaults are the twin's (roboarm_twin, 10 g at the tip: the free arm's mode 1.31 Hz, zeta 0.11, by
the planner's ring-down; the loaded mode 0.7 of it; the tip sags 45-55 mm; the mode's delay 0 samples, as
the planner's learning estimates it on the twin, estimate_delay: until 2026-12-24 this script assumed 2,
the lead of the planned points, and its bounds were those of a compensation two samples later). A bound
of the one-mode model; what the twin's own rod allows at the servos' limits: scripts/load_oracle.py.
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from contarm_planner.learning import load_residual_bound


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frequency", type=float, default=0.92, help="the loaded mode [Hz]")
    parser.add_argument("--damping", type=float, default=0.09, help="its damping ratio")
    parser.add_argument("--delay", type=int, default=0, help="samples from a command to its response")
    parser.add_argument("--dt", type=float, default=0.03, help="sample time [s]")
    parser.add_argument("--displacement", type=float, default=0.055, help="the load's static displacement [m]")
    parser.add_argument("--arm-length", type=float, default=0.59, help="L [m]")
    parser.add_argument("--detections", default="1,2,3,4,6", help="samples after the load, comma separated")
    parser.add_argument("--regularisations", default="inf,1,0.3,0.1,0.03,0.01", help="mu values")
    parser.add_argument("--json", help="write the table here")
    args = parser.parse_args(argv)
    rows = []
    print(f"a step load of {args.displacement * 1000:.0f} mm through a {args.frequency:g} Hz mode (zeta "
          f"{args.damping:g}), corrections {args.delay} samples late, dt {args.dt * 1000:g} ms; L "
          f"{args.arm_length * 1000:.0f} mm")
    print("| detected after [samples] | mu | largest error from 5 samples after [x load / mm / % L] | "
          "largest correction [x load / mm] |")
    print("|---|---|---|---|")
    for detected in (int(v) for v in args.detections.split(",")):
        for mu in (float(v) for v in args.regularisations.split(",")):
            error, correction = load_residual_bound(args.frequency, args.damping, args.delay, args.dt, detected, mu)
            mm, pct = error * args.displacement * 1000, error * args.displacement / args.arm_length * 100
            rows.append({"detected_after": detected, "mu": mu, "error_rel": error, "error_mm": mm,
                         "error_pct_L": pct, "correction_rel": correction})
            print(f"| {detected} | {mu:g} | {error:.3f} / {mm:.1f} / {pct:.2f} | {correction:.2f} / "
                  f"{correction * args.displacement * 1000:.0f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"arguments": vars(args), "rows": rows}, f, indent=1,
                      default=lambda v: None if isinstance(v, float) and not np.isfinite(v) else v)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
