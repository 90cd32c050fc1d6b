"""The planner's load compensation in closed loop on the dynamic twin, without ROS or a clock: seconds a case.

The twin's rod (contarm_sim.dynamics, the arm file's damping and tendon friction) at rest at a pose, its servos
(contarm_sim.actuation.ServoActuator: the AX-12's speed, dead band and backlash) between the commands and the
tendons; a mass hung on the tip at row `--put`. In the loop, as planner_node runs them in a learned run: the
load watch (contarm_planner.learning.LoadOnRepeatedRun, the planner's settings: the clock demo's detection after
`--consecutive` rows over the allowed error, the loaded mode and the hanging arm's correction gain, mu
`--mu`) and the learning's commands within the servos' speed (IterativeLearning.command_within_rate, the rod's
own static Jacobian at the pose, the planner's damped least squares). Each row: the command from what the
watch has seen, the servos and the rod stepped one sample, the tip observed.

`--known` gives the watch the load exactly from its detection on (the displacement and the correction gain
from the rod's static shapes with and without the mass, the loaded mode from the rod's own step response, as
the planner measures a mode: contarm_planner.shaping.identify_mode):
what the plan leaves when the fit has nothing to learn, beside what the fit leaves. scripts/load_oracle.py
is the bound on any compensation (the rod's own response, the servos' speed); this is the planner's.

    scripts/with_env.sh python scripts/load_loop.py [--config roboarm_twin] [--mass 0.01] [--tensions T1 .. T6]
        [--rows 60] [--put 10] [--consecutive 1] [--allowed-error 0.004] [--repeatability 0.001] [--mu 0.03]
        [--reach 2] [--mode HZ ZETA] [--known] [--free-fit] [--scaled-rate] [--offset-free] [--mode-search-beside]
        [--json out.json] [--trace]

The default pose: the clock demo's circle half way round, where the demo puts the load on (load_oracle's).
The largest error per axis from 5 rows after the detection, as issue 17's goal [% L]. The arm holds still here;
the demo's arm moves along its circle, which this leaves out.
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
import time

import numpy as np

from contarm_common.arm import load_config, resolve_config_path
from contarm_planner.learning import IterativeLearning, learned_run_watch, mode_impulse_response
from contarm_planner.shaping import identify_mode
from contarm_sim.actuation import ServoActuator
from contarm_sim.solver import Loads

from load_oracle import HALF_WAY, JUDGED_FROM, Twin

PROBE = 0.01            # [m] the task-space correction whose step response the modes are fitted to
PROBE_ROWS = 90        # 2.7 s: the loaded mode's (0.9 Hz) three half periods and more


def _loads(tensions, mass: float) -> Loads:
    return Loads(np.clip(np.asarray(tensions, float), 0.0, None), np.zeros(3), np.zeros(3), mass, True)


def substeps_of(config, dt: float) -> int:
    """The rod's sub-steps a row of `dt` [s], as cosserat_node takes them (ceil(dt / time_step))."""
    return max(1, int(np.ceil(dt / config.dynamics.time_step - 1e-9)))


def static_jacobian(config, tensions: np.ndarray, dt: float, substeps: int, step: float = 0.02) -> np.ndarray:
    """(3, n) dX/dT of the rod at rest at `tensions` [m/N], by forward differences of rest shapes."""
    rest = Twin(config, tensions, dt, substeps).rest
    columns = []
    for i in range(len(tensions)):
        moved = np.array(tensions, float)
        moved[i] += step
        columns.append((Twin(config, moved, dt, substeps).rest - rest) / step)
    return np.array(columns).T


def learning(config, tensions, jacobian: np.ndarray, points: np.ndarray, dt: float, mode=None) -> IterativeLearning:
    """The planner's learning (its default damped least squares) on the points (rows, 3), held at `tensions`."""
    rows = len(points)
    low, high = np.full(config.n_tendons, config.actuation.pretension), np.full(config.n_tendons,
                                                                                config.actuation.tension_max)
    return IterativeLearning(points, np.repeat(np.asarray(tensions, float)[None], rows, axis=0),
                             np.repeat(jacobian[None], rows, axis=0), low, high, dt=dt, mode=mode)


def learner_inputs(config, tensions, jacobian: np.ndarray, correction: np.ndarray) -> np.ndarray:
    """du the planner's learning sends for a task-space correction at the pose (IterativeLearning.command_at)."""
    return learning(config, tensions, jacobian, np.zeros((2, 3)), 0.03).command_at(0, correction) - np.asarray(tensions, float)


def step_response(twin: Twin, tensions, du, mass: float, rows: int) -> np.ndarray:
    """(rows, 3) the tip's move after the acting tensions step by du [m], the arm at rest with `mass`."""
    rod = copy.deepcopy(twin.rod)
    rest = rod.rest(_loads(tensions, mass)).tip_position
    return twin.run(rod, np.repeat((np.asarray(tensions, float) + du)[None], rows, axis=0), mass) - rest


def arm_at_pose(config, tensions, mass: float, dt: float, substeps: int) -> dict:
    """What the script knows of the arm at the pose, from the rod itself: the static Jacobian, the free and
    the loaded mode, the load's static displacement (azimuth frame) and the loaded correction gain."""
    twin = Twin(config, tensions, dt, substeps)
    jacobian = static_jacobian(config, np.asarray(tensions, float), dt, substeps)
    radial = twin.rest[:2] - np.asarray(config.base_position[:2], float)
    azimuth = float(np.arctan2(radial[1], radial[0]))
    c, s = np.cos(azimuth), np.sin(azimuth)
    to_azimuth = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    probe = to_azimuth.T @ np.array([PROBE, 0.0, 0.0])       # a radial correction
    du = learner_inputs(config, tensions, jacobian, probe)
    free = step_response(twin, tensions, du, 0.0, PROBE_ROWS) @ to_azimuth.T
    loaded = step_response(twin, tensions, du, mass, PROBE_ROWS) @ to_azimuth.T
    rod = copy.deepcopy(twin.rod)
    loaded_rest = rod.rest(_loads(tensions, mass)).tip_position
    moved = copy.deepcopy(twin.rod).rest(_loads(np.asarray(tensions) + du, mass)).tip_position
    gain = float(((moved - loaded_rest) @ to_azimuth.T)[0] / (jacobian @ du @ to_azimuth.T)[0])
    # the modes as the planner measures them (its learning_mode: identify_mode on a ring-down)
    free_mode, loaded_mode = (identify_mode(free, dt), identify_mode(loaded, dt))
    free_mode, loaded_mode = (free_mode.frequency, free_mode.damping), (loaded_mode.frequency, loaded_mode.damping)
    return {"twin": twin, "jacobian": jacobian, "azimuth_rad": azimuth, "free_mode": free_mode,
            "loaded_mode": loaded_mode, "displacement_m": to_azimuth @ (loaded_rest - twin.rest),
            "correction_gain": gain}


def run(config, tensions, mass: float, rows: int, put: int, consecutive: int, allowed_error: float,
        repeatability: float, mu: float, reach: float, known: bool, dt: float = 0.03, trace=None,
        mode: tuple[float, float] | None = None, free_fit: bool = False, scaled_rate: bool = False,
        latency: int = 0, offset_free: bool = False, mode_search_beside: bool = False) -> dict:
    """One case (module doc); `mode` (frequency [Hz], damping ratio) in place of the free arm's as measured here
    (e.g. the one the planner logged from its ring-down); `latency`: the rows a measurement reaches the watch
    after the one it was taken on (0: before the next command, as the clock-pace planner aligns it). As planner_node by default; `free_fit`: the load's
    displacement, mode and gain fitted apart (no pendulum_length: the planner before 2026-12-24's
    eighteenth session), `scaled_rate`: a compensation over the servos' speed scaled back along its
    direction (command_within_rate without allocate), `offset_free`: the plan anchored at the latest measured
    row's misfit (LoadOnRepeatedRun's); `mode_search_beside`: the loaded mode's search after the next command,
    as planner_node in clock pace (LoadOnRepeatedRun.search_mode)."""
    substeps = substeps_of(config, dt)
    arm = arm_at_pose(config, tensions, mass, dt, substeps)
    if mode is not None:
        arm["free_mode"] = (float(mode[0]), float(mode[1]))
    twin = arm["twin"]
    n = rows
    points = np.repeat(twin.rest[None], n, axis=0)
    learner = learning(config, tensions, arm["jacobian"], points, dt, mode=arm["free_mode"])
    learner.delay = 0                        # estimate_delay's answer on the twin (README, planning)
    frequency = arm["free_mode"][0]
    watch = learned_run_watch(learner, points, np.zeros((n, 3)), allowed_error, consecutive, mu, repeatability,
                              config, free_fit=free_fit, offset_free=offset_free)
    watch.reach = float(reach)
    watch.mode_search_beside = mode_search_beside and not known    # `known` sets the mode itself
    if known:
        fraction = arm["loaded_mode"][0] / frequency
        watch._impulses[fraction] = mode_impulse_response(n, dt, arm["loaded_mode"][0], arm["loaded_mode"][1])
        fit = watch._refit

        def told(k: int) -> None:      # the fit bypassed: the load as the rod has it, from the detection on
            fit(k)
            if watch.onsets:
                watch.onsets[-1] = put
                watch._use_mode(fraction)
                watch.steps = arm["displacement_m"][None].copy()
                watch.correction_gain = arm["correction_gain"]
                watch._tied_fit = False            # the steps as given, not the pendulum's per-row pull

        watch._refit = told
    servo = ServoActuator(config, np.asarray(tensions, float))
    rod = copy.deepcopy(twin.rod)
    rate = config.actuation.tension_rate * dt if config.actuation.tension_rate else None
    last, tips, detected = np.asarray(tensions, float).copy(), np.zeros((n, 3)), None
    for k in range(n):
        command = np.asarray(tensions, float)
        if watch.onsets:
            wanted = watch.compensation(k)
            if rate is None:
                command = learner.command_at(k, wanted)
            else:
                command, delivered = learner.command_within_rate(k, wanted, watch.sent[k - 1] if k else np.zeros(3),
                                                                 last, rate, allocate=not scaled_rate)
                watch.deliver(k, delivered)
        last = command
        watch.search_mode()      # the row before's, left for after this command (mode_search_beside)
        for _ in range(substeps):   # the servos with the rod's sub-steps, as cosserat_node steps them
            acting = servo.step(command, dt / substeps)
            state = rod.step(_loads(acting, mass if k >= put else 0.0))
        tips[k] = state.tip_position
        if k >= latency:     # the measurement of row k - latency reaches the watch now
            for kind, _, _ in watch.observe(k - latency, tips[k - latency]):
                if detected is None and kind == "load_detected":
                    detected = k - latency
        if trace:
            trace(k, tips[k] - twin.rest, watch)
    error = np.abs(tips - twin.rest) / config.length * 100
    held = twin.run(twin.rod, np.repeat(np.asarray(tensions, float)[None], n - put, axis=0), mass)
    uncompensated = np.abs(np.vstack([np.repeat(twin.rest[None], put, axis=0), held]) - twin.rest) / config.length * 100
    out = {"mass_kg": mass, "put_row": put, "known": known, "mu": mu, "consecutive": consecutive, "reach": reach,
           "free_fit": free_fit, "scaled_rate": scaled_rate, "latency": latency, "offset_free": offset_free,
           "mode_search_beside": mode_search_beside,
           "free_mode": arm["free_mode"], "loaded_mode": arm["loaded_mode"],
           "displacement_mm": (arm["displacement_m"] * 1000).tolist(), "correction_gain": arm["correction_gain"],
           "detected_after_samples": None if detected is None else detected - put + 1,
           "fitted_displacement_mm": (watch.displacement * 1000).tolist(), "fitted_gain": watch.correction_gain,
           "static_only_from": watch.static_from}
    if detected is not None:
        out["max_pct_L_from_5_after_detection"] = error[detected + JUDGED_FROM:].max(axis=0).tolist()
        out["max_pct_L_whole"] = error[put:].max(axis=0).tolist()
        out["uncompensated_max_pct_L_from_5_after_detection"] = uncompensated[detected + JUDGED_FROM:].max(axis=0).tolist()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="roboarm_twin")
    p.add_argument("--mass", type=float, default=0.01, help="[kg] hung on the tip at row --put")
    p.add_argument("--tensions", type=float, nargs="+", default=list(HALF_WAY), help="[N] the pose held")
    p.add_argument("--rows", type=int, default=60)
    p.add_argument("--put", type=int, default=10)
    p.add_argument("--consecutive", type=int, default=1, help="rows over the allowed error (the clock demo's: 1)")
    p.add_argument("--allowed-error", type=float, default=0.004, help="[m] (planner load_allowed_error)")
    p.add_argument("--repeatability", type=float, default=0.001, help="[m] the runs' own spread")
    p.add_argument("--mu", type=float, default=0.03, help="planner learning_load_regularisation")
    p.add_argument("--reach", type=float, default=2.0, help="LoadOnRepeatedRun reach")
    p.add_argument("--mode", type=float, nargs=2, metavar=("HZ", "ZETA"),
                   help="the free arm's mode the learning uses (default: identify_mode on the rod's step response)")
    p.add_argument("--known", action="store_true", help="the load given exactly from the detection on")
    p.add_argument("--latency", type=int, default=0, help="[samples] a measurement reaches the watch this late")
    p.add_argument("--mode-search-beside", action="store_true",
                   help="the loaded mode's search after the next command, as planner_node in clock pace")
    p.add_argument("--free-fit", action="store_true",
                   help="the load's displacement, mode and gain fitted apart (no pendulum: the fit before)")
    p.add_argument("--scaled-rate", action="store_true",
                   help="a compensation over the servos' speed scaled back along its direction (before)")
    p.add_argument("--offset-free", action="store_true",
                   help="the plan anchored at the latest measured row's misfit (LoadOnRepeatedRun offset_free)")
    p.add_argument("--trace", action="store_true", help="print each row after the load: error, fit, sent [mm]")
    p.add_argument("--json", help="write the result here")
    args = p.parse_args(argv)
    config = load_config(resolve_config_path(args.config))
    if len(args.tensions) != config.n_tendons or not 0 <= args.put < args.rows - JUDGED_FROM - 1:
        p.error(f"--tensions needs {config.n_tendons} values and --put must leave {JUDGED_FROM + 1} rows after it")

    def trace(k, error, watch):
        if args.trace and k >= args.put - 1:
            print(f"row {k}: error {np.round(error * 1000, 1).tolist()} mm, fitted {np.round(watch.displacement * 1000, 1).tolist()}"
                  f" mm, gain {watch.correction_gain:.3f}, sent {np.round(watch.sent[k] * 1000, 1).tolist()} mm",
                  file=sys.stderr)

    started = time.perf_counter()
    out = run(config, args.tensions, args.mass, args.rows, args.put, args.consecutive, args.allowed_error,
              args.repeatability, args.mu, args.reach, args.known, trace=trace, mode=args.mode,
              free_fit=args.free_fit, scaled_rate=args.scaled_rate, latency=args.latency,
              offset_free=args.offset_free, mode_search_beside=args.mode_search_beside)
    out["seconds"] = round(time.perf_counter() - started, 1)
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
