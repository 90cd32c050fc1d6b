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
reach (it knows the load at once; the servos' backlash and dead band are left out: at best). The SLP stops
after `--iterations`: more iterations can only lower the figure (10 g, detected after 2: 0.73 % L after 10,
0.35 after 20).

A compensation that sees the load only through the tip does not know it at once: the first rows of a swing
show the tip's acceleration, which a heavier load raises only a little (a hanging tip mass pulls toward the
axis at most g r / L_eff however heavy: on the twin 7.5, 10 and 15 g move the tip 5.7, 6.2 and 6.8 mm by the
row the demo detects them). `--masses` answers several loads with the same tensions for `--common-rows` rows
from the first correction on (a scenario tree) and each with its own after, minimising the largest excess of
a load's error over its own best (each load's SLP alone first): what not telling the loads apart for that
long costs at least.

    scripts/with_env.sh python scripts/load_oracle.py [--config roboarm_twin] [--mass 0.01]
        [--masses 0.0075,0.01,0.015 --common-rows 3] [--tensions T1 .. T6] [--detections 1,2,3] [--latency 0]
        [--horizon 40] [--iterations 30] [--json out.json]

The default pose: the twin's IK answer for the clock demo's 100 mm circle half way round, where the demo
puts the load on (tip 98 mm from the axis). About 2 min a detection at the default 30 iterations on one
core (10: 30 s, and not converged); a tree of three loads about 4 times that, after the three loads alone.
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
from contarm_sim.solver import ConvergenceError, Loads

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


def best_compensation(twin: Twin, tensions, mass, detected: int, latency: int, horizon: int,
                      iterations: int, progress=None, common: int = 0, own_bounds=None) -> dict:
    """The SLP (module doc). `mass` one load [kg], or several: the loads a compensation that has seen only
    the first rows of the swing cannot yet tell apart (scenarios), answered with the same tensions for
    `common` rows from the first correction on and each its own after (a scenario tree), minimising the
    largest excess of a scenario's largest error over `own_bounds` [m] (each load's own best, known from the
    detection: this function for that load alone; 0 for one load: its largest error): what not knowing which
    load it is costs at least. Returns the largest error per axis from JUDGED_FROM rows after the
    detection [m], uncompensated and compensated, and the acting tensions' corrections (horizon, n) [N],
    each per scenario (a list) where `mass` is a list."""
    config = twin.config
    n = config.n_tendons
    pre, top = config.actuation.pretension, config.actuation.tension_max
    rate = config.actuation.tension_rate
    if rate is None:
        raise ValueError(f"{config.name} has no actuation.servo: no speed limit to bound the compensation by")
    masses = [float(m) for m in np.atleast_1d(mass)]
    scenarios = len(masses)
    common = min(max(int(common), 0), horizon) if scenarios > 1 else 0
    step = rate * twin.dt
    tensions = np.asarray(tensions, float)
    # rows 0.. after the load is hung on (row 0 shows it first); the first correction acts from row `first`
    first = detected + 1 + latency
    # each scenario's rod at the row before the first correction, to re-simulate only the horizon from there
    rods = []
    for load in masses:
        rod = copy.deepcopy(twin.rod)
        for row in np.repeat(tensions[None], first, axis=0):
            for _ in range(twin.substeps):
                rod.step(Loads(row, np.zeros(3), np.zeros(3), load, True))
        rods.append(rod)
    judged = np.arange(detected + JUDGED_FROM - first, horizon)     # horizon rows judged (row first + j)
    if len(judged) == 0 or judged[0] < 0:
        raise ValueError("the horizon must reach past the judged rows, and the correction start before them")

    def error_of(s, extra):
        return twin.run(rods[s], tensions + extra, masses[s]) - twin.rest

    own = np.zeros(scenarios) if own_bounds is None else np.asarray(own_bounds, float).reshape(scenarios)

    def worst(errs):     # the largest excess of a scenario's largest error over its own best
        return float(max(np.abs(e[judged]).max() - b for e, b in zip(errs, own)))

    nv = horizon * n
    # the LP's unknowns: the common rows' changes, then each scenario's own rows', then the excess t;
    # scenario s's changes v_s (horizon n) = select[s] @ unknowns
    own_rows = (horizon - common) * n
    width = common * n + scenarios * own_rows
    select = np.zeros((scenarios, nv, width + 1))
    for s in range(scenarios):
        select[s, :common * n, :common * n] = np.eye(common * n)
        at = common * n + s * own_rows
        select[s, common * n:, at:at + own_rows] = np.eye(own_rows)
    extras = [np.zeros((horizon, n)) for _ in masses]
    errs = uncompensated = [error_of(s, extras[s]) for s in range(scenarios)]
    best, radius, delta = worst(errs), 1.0, 0.1
    over = " over each load's own best" if scenarios > 1 else ""
    lo, hi = pre - tensions, top - tensions
    # dw[j] = sum_{m <= j} v[m]: v the change each row, |v| <= step (the servo's speed), w within the range
    cumulative = np.kron(np.tril(np.ones((horizon, horizon))), np.eye(n))
    for iteration in range(iterations):
        rows_ub, bounds_ub = [], []
        for s in range(scenarios):
            extra, err = extras[s], errs[s]
            responses = np.zeros((n, horizon, 3))
            for i in range(n):
                sign = 1.0 if np.all(extra[:, i] + delta <= hi[i]) else -1.0
                for probe in (sign * delta, -sign * delta, sign * delta / 4):   # one the rod's solver follows
                    moved = extra.copy()
                    moved[:, i] += probe
                    try:
                        responses[i] = (error_of(s, moved) - err) / probe
                        break
                    except ConvergenceError:
                        continue
                else:
                    raise ConvergenceError(f"the rod's response to tendon {i + 1} could not be measured about "
                                           f"iteration {iteration + 1}'s answer")
            # G[r, axis, (m, i)]: row r's response to a unit change of tendon i held from row m on
            G = np.zeros((horizon, 3, nv))
            for m in range(horizon):
                for i in range(n):
                    G[m:, :, m * n + i] = responses[i, :horizon - m, :]
            G = np.einsum("rav,vw->raw", G, select[s])
            for r in judged:
                for axis in range(3):
                    row = G[r, axis].copy()
                    row[-1] = -1.0                  # |error| <= own best + t
                    negative = -G[r, axis]
                    negative[-1] = -1.0
                    rows_ub += [row, negative]
                    bounds_ub += [own[s] - err[r, axis], own[s] + err[r, axis]]
            flat = extra.ravel()
            block = cumulative @ select[s]
            changes = np.diff(np.vstack([np.zeros(n), extra]), axis=0).ravel()
            rows_ub += [block, -block, select[s], -select[s]]
            bounds_ub += [np.minimum(np.tile(hi, horizon) - flat, radius),
                          np.minimum(flat - np.tile(lo, horizon), radius), step - changes, step + changes]
        A = np.vstack([np.atleast_2d(r) for r in rows_ub])
        b = np.concatenate([np.atleast_1d(v) for v in bounds_ub])
        cost = np.zeros(width + 1)
        cost[-1] = 1.0
        answer = linprog(cost, A_ub=A, b_ub=b, bounds=[(None, None)] * (width + 1), method="highs")
        if answer.status != 0:
            radius /= 2
            continue
        trials = [extras[s] + (cumulative @ select[s] @ answer.x).reshape(horizon, n) for s in range(scenarios)]
        try:
            trial_errs = [error_of(s, trials[s]) for s in range(scenarios)]
        except ConvergenceError:       # a step the rod's solver could not follow: too large, as a worse one
            radius /= 2
            continue
        if progress:
            progress(f"detected after {detected}, iteration {iteration + 1}/{iterations}: "
                     f"{worst(trial_errs) * 1000:.2f} mm (best {best * 1000:.2f}{over})")
        if worst(trial_errs) < best:
            extras, errs, best, radius = trials, trial_errs, worst(trial_errs), min(2 * radius, 2.0)
        else:
            radius /= 2
    out = {"uncompensated_m": [np.abs(e[judged]).max(axis=0).tolist() for e in uncompensated],
           "compensated_m": [np.abs(e[judged]).max(axis=0).tolist() for e in errs],
           "corrections_N": [e.tolist() for e in extras]}
    return out if np.ndim(mass) else {key: value[0] for key, value in out.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="roboarm_twin", help="arm file with actuation.servo")
    parser.add_argument("--mass", type=float, default=0.010, help="the tip load [kg]")
    parser.add_argument("--masses", help="several loads [kg], comma separated, that the compensation cannot tell "
                                         "apart for --common-rows rows: the same tensions for all of them until then")
    parser.add_argument("--common-rows", type=int, default=0, help="with --masses: rows from the first correction "
                                                                   "on that answer every load alike")
    parser.add_argument("--tensions", type=float, nargs="+", default=list(HALF_WAY), help="the pose [N]")
    parser.add_argument("--detections", default="1,2,3", help="rows after the load's first, comma separated")
    parser.add_argument("--latency", type=int, default=0, help="rows between the detection and the first command "
                                                               "that answers it, beyond the next")
    parser.add_argument("--horizon", type=int, default=40, help="rows from the first correction")
    parser.add_argument("--iterations", type=int, default=30, help="SLP iterations (each can only lower the figure)")
    parser.add_argument("--dt", type=float, default=0.03, help="sample time [s]")
    parser.add_argument("--substeps", type=int, default=6, help="rod steps a sample")
    parser.add_argument("--json", help="write the table here")
    args = parser.parse_args(argv)
    config = load_config(args.config)
    if len(args.tensions) != config.n_tendons:
        parser.error(f"--tensions needs {config.n_tendons} values")
    config.check_tensions(np.asarray(args.tensions, float), "--tensions")
    try:
        masses = [float(v) for v in args.masses.split(",")] if args.masses else [args.mass]
    except ValueError:
        parser.error(f"--masses must be numbers [kg] separated by commas, got {args.masses!r}")
    if not (all(np.isfinite(m) and m > 0 for m in masses) and args.latency >= 0 and args.horizon > JUDGED_FROM
            and args.iterations >= 0 and 0 <= args.common_rows <= args.horizon):
        parser.error("masses > 0, --latency >= 0, --horizon > 5, --iterations >= 0 and 0 <= --common-rows <= "
                     "--horizon")
    twin = Twin(config, args.tensions, args.dt, args.substeps)
    L = config.length
    radius = np.linalg.norm(twin.rest[:2]) * 1000
    loads = ", ".join(f"{m * 1000:g}" for m in masses)
    alike = f", answered alike for {args.common_rows} rows" if len(masses) > 1 else ""
    print(f"{config.name}: {loads} g hung on the tip at rest (tip {radius:.0f} "
          f"mm from the axis){alike}; the servos {config.actuation.tension_rate * args.dt:.3f} N a sample; "
          f"corrections {args.latency} rows after the next")
    tree = len(masses) > 1
    print("| detected after [rows] | load [g] | uncompensated from 5 after [% L] | best compensation [% L] | largest "
          "correction [N] |" + (" the load known from the detection [% L] |" if tree else ""))
    print("|---|---|---|---|---|" + ("---|" if tree else ""))
    rows = []
    pct = lambda v: np.round(np.asarray(v) / L * 100, 2).tolist()   # noqa: E731
    for detected in (int(v) for v in args.detections.split(",")):
        started = time.perf_counter()
        progress = lambda text: print(f"\r{text}", end="", file=sys.stderr, flush=True)   # noqa: E731
        alone = None
        if tree:   # each load's own best first: what the tree's answer is measured against
            alone = [best_compensation(twin, args.tensions, load, detected, args.latency, args.horizon,
                                       args.iterations, progress=progress)["compensated_m"] for load in masses]
            print(file=sys.stderr)
        out = best_compensation(twin, args.tensions, masses, detected, args.latency, args.horizon,
                                args.iterations, common=args.common_rows, progress=progress,
                                own_bounds=None if alone is None else [max(v) for v in alone])
        print(file=sys.stderr)
        for s, load in enumerate(masses):
            largest = float(np.max(np.abs(out["corrections_N"][s])))
            rows.append({"detected_after": detected, "latency": args.latency, "mass_kg": load,
                         "common_rows": args.common_rows if tree else 0,
                         **{key: value[s] for key, value in out.items()},
                         **({"known_from_detection_m": alone[s]} if tree else {}),
                         "seconds": round(time.perf_counter() - started, 1)})
            print(f"| {detected} | {load * 1000:g} | {pct(out['uncompensated_m'][s])} | "
                  f"{pct(out['compensated_m'][s])} | {largest:.2f} |" + (f" {pct(alone[s])} |" if tree else ""))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"arguments": vars(args), "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
