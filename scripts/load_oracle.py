"""What the best compensation of a tip load can leave on the dynamic twin itself, at the servos' limits: the
arm held at rest at a pose, the load hung on the tip at row 0 (a mass, as cosserat_node's tip_mass), told on
row `detected` (the rows counted from the first that shows it, as the clock demo's "detected after" less one),
answered from the command after that one (`--latency` more rows later); the tendons' acting tensions then
chosen, with the load's whole future known, to minimise the largest |error| per axis from 5 rows after the
detection over the horizon, within [pretension, tension_max] and changing no faster than the AX-12 turns
(Actuation.tension_rate a sample). Solved by successive linear programming on the twin's own rod
(contarm_sim.dynamics: the rod's response to each tendon's acting tension measured about the current
answer, an LP (HiGHS) within a trust region, the answer re-simulated and kept if better), so the figure is
the twin's, not a model's: a bound on what any compensation that learns the load only from the tip can
reach (it knows the load at once; the servos' backlash and dead band are left out: at best).

    scripts/with_env.sh python scripts/load_oracle.py [--config roboarm_twin] [--mass 0.01]
        [--tensions T1 .. T6] [--detections 1,2,3] [--latency 0] [--horizon 40] [--iterations 10]
        [--json out.json]

The default pose: the twin's IK answer for the clock demo's 100 mm circle half way round, where the demo
puts the load on (tip 98 mm from the axis). 1-2 min a detection on one core.
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
import time

import numpy as np
from scipy.optimize import linprog

from contarm_common.arm import load_config
from contarm_sim.dynamics import DynamicRod, DynamicsSettings
from contarm_sim.solver import Loads

JUDGED_FROM = 5          # rows after the detection, as issue 17's load goal
HALF_WAY = (0.0503, 0.4939, 0.5278, 0.2084, 0.5849, 0.1279)   # [N] the demo circle's point 49 (roboarm_twin)


class Twin:
    """The rod at rest at `tensions`, stepped sample by sample with given acting tensions."""

    def __init__(self, config, tensions, dt: float, substeps: int) -> None:
        self.config, self.dt = config, dt
        settings = DynamicsSettings.from_config(config, time_step=dt / substeps)
        self.substeps = substeps
        self.rod = DynamicRod(config, settings)
        self.rest = self.rod.rest(Loads(np.asarray(tensions, float), np.zeros(3), np.zeros(3), 0.0, True)).tip_position

    def run(self, rod, acting: np.ndarray, mass: float) -> np.ndarray:
        """(rows, 3) the tip after each row of acting tensions (rows, n), the mass on throughout [m]."""
        rod = copy.deepcopy(rod)
        tips = []
        for row in acting:
            for _ in range(self.substeps):
                state = rod.step(Loads(np.clip(row, 0.0, None), np.zeros(3), np.zeros(3), mass, True))
            tips.append(state.tip_position.copy())
        return np.array(tips)


def best_compensation(twin: Twin, tensions, mass: float, detected: int, latency: int, horizon: int,
                      iterations: int, progress=None) -> dict:
    """The SLP (module doc). Returns the largest error per axis from JUDGED_FROM rows after the detection
    [m], uncompensated and compensated, and the acting tensions' corrections (horizon, n) [N]."""
    config = twin.config
    n = config.n_tendons
    pre, top = config.actuation.pretension, config.actuation.tension_max
    rate = config.actuation.tension_rate
    if rate is None:
        raise ValueError(f"{config.name} has no actuation.servo: no speed limit to bound the compensation by")
    step = rate * twin.dt
    tensions = np.asarray(tensions, float)
    # rows 0.. after the load is hung on (row 0 shows it first); the first correction acts from row `first`
    first = detected + 1 + latency
    # the rod at the row before the first correction, to re-simulate only the horizon from there
    rod = copy.deepcopy(twin.rod)
    for row in np.repeat(tensions[None], first, axis=0):
        for _ in range(twin.substeps):
            rod.step(Loads(row, np.zeros(3), np.zeros(3), mass, True))
    judged = np.arange(detected + JUDGED_FROM - first, horizon)     # horizon rows judged (row first + j)
    if len(judged) == 0 or judged[0] < 0:
        raise ValueError("the horizon must reach past the judged rows, and the correction start before them")

    def error_of(extra):
        return twin.run(rod, tensions + extra, mass) - twin.rest

    def worst(err):
        return float(np.abs(err[judged]).max())

    extra = np.zeros((horizon, n))
    err = uncompensated = error_of(extra)
    best, radius, delta = worst(err), 1.0, 0.1
    lo, hi = pre - tensions, top - tensions
    # dw[j] = sum_{m <= j} v[m]: v the change each row, |v| <= step (the servo's speed), w within the range
    cumulative = np.kron(np.tril(np.ones((horizon, horizon))), np.eye(n))
    for iteration in range(iterations):
        responses = np.zeros((n, horizon, 3))
        for i in range(n):
            moved = extra.copy()
            sign = 1.0 if np.all(moved[:, i] + delta <= hi[i]) else -1.0
            moved[:, i] += sign * delta
            responses[i] = (error_of(moved) - err) / (sign * delta)
        # G[r, axis, (m, i)]: row r's response to a unit change of tendon i held from row m on
        G = np.zeros((horizon, 3, horizon * n))
        for m in range(horizon):
            for i in range(n):
                G[m:, :, m * n + i] = responses[i, :horizon - m, :]
        nv = horizon * n
        rows_ub, bounds_ub = [], []
        for r in judged:
            for axis in range(3):
                row = np.zeros(nv + 1)
                row[:nv], row[-1] = G[r, axis], -1.0
                rows_ub += [row, np.r_[-G[r, axis], -1.0]]
                bounds_ub += [-err[r, axis], err[r, axis]]
        flat = extra.ravel()
        block = np.hstack([cumulative, np.zeros((nv, 1))])
        own = np.diff(np.vstack([np.zeros(n), extra]), axis=0).ravel()
        identity = np.hstack([np.eye(nv), np.zeros((nv, 1))])
        A = np.vstack([np.array(rows_ub), block, -block, identity, -identity])
        b = np.concatenate([bounds_ub, np.minimum(np.tile(hi, horizon) - flat, radius),
                            np.minimum(flat - np.tile(lo, horizon), radius), step - own, step + own])
        cost = np.zeros(nv + 1)
        cost[-1] = 1.0
        answer = linprog(cost, A_ub=A, b_ub=b, bounds=[(None, None)] * nv + [(0, None)], method="highs")
        if answer.status != 0:
            radius /= 2
            continue
        trial = extra + (cumulative @ answer.x[:nv]).reshape(horizon, n)
        trial_err = error_of(trial)
        if progress:
            progress(f"detected after {detected}, iteration {iteration + 1}/{iterations}: "
                     f"{worst(trial_err) * 1000:.2f} mm (best {best * 1000:.2f})")
        if worst(trial_err) < best:
            extra, err, best, radius = trial, trial_err, worst(trial_err), min(2 * radius, 2.0)
        else:
            radius /= 2
    return {"uncompensated_m": np.abs(uncompensated[judged]).max(axis=0).tolist(),
            "compensated_m": np.abs(err[judged]).max(axis=0).tolist(), "corrections_N": extra.tolist()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="roboarm_twin", help="arm file with actuation.servo")
    parser.add_argument("--mass", type=float, default=0.010, help="the tip load [kg]")
    parser.add_argument("--tensions", type=float, nargs="+", default=list(HALF_WAY), help="the pose [N]")
    parser.add_argument("--detections", default="1,2,3", help="rows after the load's first, comma separated")
    parser.add_argument("--latency", type=int, default=0, help="rows between the detection and the first command "
                                                               "that answers it, beyond the next")
    parser.add_argument("--horizon", type=int, default=40, help="rows from the first correction")
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--dt", type=float, default=0.03, help="sample time [s]")
    parser.add_argument("--substeps", type=int, default=6, help="rod steps a sample")
    parser.add_argument("--json", help="write the table here")
    args = parser.parse_args(argv)
    config = load_config(args.config)
    if len(args.tensions) != config.n_tendons:
        parser.error(f"--tensions needs {config.n_tendons} values")
    config.check_tensions(np.asarray(args.tensions, float), "--tensions")
    if not (args.mass > 0 and args.latency >= 0 and args.horizon > JUDGED_FROM and args.iterations >= 0):
        parser.error("--mass > 0, --latency >= 0, --horizon > 5 and --iterations >= 0")
    twin = Twin(config, args.tensions, args.dt, args.substeps)
    L = config.length
    radius = np.linalg.norm(twin.rest[:2]) * 1000
    print(f"{config.name}: {args.mass * 1000:g} g hung on the tip at rest (tip {radius:.0f} "
          f"mm from the axis); the servos {config.actuation.tension_rate * args.dt:.3f} N a sample; corrections "
          f"{args.latency} rows after the next")
    print("| detected after [rows] | uncompensated from 5 after [% L] | best compensation [% L] | largest "
          "correction [N] |")
    print("|---|---|---|---|")
    rows = []
    for detected in (int(v) for v in args.detections.split(",")):
        started = time.perf_counter()
        out = best_compensation(twin, args.tensions, args.mass, detected, args.latency, args.horizon,
                                args.iterations,
                                progress=lambda text: print(f"\r{text}", end="", file=sys.stderr, flush=True))
        print(file=sys.stderr)
        pct = lambda v: np.round(np.asarray(v) / L * 100, 2).tolist()   # noqa: E731
        largest = float(np.max(np.abs(out["corrections_N"])))
        rows.append({"detected_after": detected, "latency": args.latency, **out,
                     "seconds": round(time.perf_counter() - started, 1)})
        print(f"| {detected} | {pct(out['uncompensated_m'])} | {pct(out['compensated_m'])} | {largest:.2f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"arguments": vars(args), "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
