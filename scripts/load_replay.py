"""A learned run with a load, replayed on the twin's rod: the planner's load watch on the moving path, seconds a case.

planner_node writes a learned run in which its load watch saw a load (`-p learning_record:=DIR`, one .npz per
run: the learner's path, references, Jacobians and corrections, the commands sent, the measured tip). This
replays that run on the dynamic rod (contarm_sim.dynamics, its servos contarm_sim.actuation.ServoActuator, the
arm at rest at the run's first command): first without a load (the expected positions, and how near the
recorded tip the replay comes before the load: the replay's faithfulness), then with `--mass` hung on the tip
at row `--put` (default: where the watch dated the recorded load), the planner's watch and the learning's
commands within the servos' speed in the loop, as planner_node runs them (learning.learned_run_watch,
IterativeLearning.command_within_rate). What scripts/load_loop.py does for an arm held still, on the path the
arm moves along, with the forward model's Jacobians the graph's learning used.

    scripts/with_env.sh python scripts/load_replay.py RECORD [--config NAME] [--mass 0.01] [--put ROW]
        [--put-substep S] [--mu 0.03] [--free-fit] [--scaled-rate] [--rod-jacobians] [--offset-free]
        [--mode-search-beside] [--trace] [--json out.json]
    scripts/with_env.sh python scripts/load_replay.py RECORD --rod-check    # the record's commands on the rod

`--rod-jacobians`: the compensation mapped through the rod's own static Jacobians at the run's commands (the
learned commands unchanged): what the forward model's Jacobian error costs. `--put-substep S`: the mass goes
on at the rod's sub-step S of row --put (of 6 on the twin: dt / time_step), as the graph's does at any instant
within a row (tests/data/twin_learning_record.npz: 1.60 / 0.90 / 0.31 at S 0, 1.49 / 0.66 / 0.32 at 2, 2.26 /
0.69 / 0.42 at 4, detected a sample later). Largest error per axis from 5 rows
after the detection [% L], against the path's points, beside the replay's own without a load, and from the
fixed row 7 after the load (a detection sooner or later moves the first figure's first row with it).
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
import time

import numpy as np

from contarm_common.arm import load_config, resolve_config_path
from contarm_planner.learning import IterativeLearning, learned_run_watch, load_learning_record
from contarm_sim.actuation import ServoActuator

from load_loop import _loads, static_jacobian, substeps_of
from load_oracle import JUDGED_FROM, Twin


def learner_of(record: dict, jacobians=None) -> IterativeLearning:
    """The run's learner, its corrections as recorded (the commands it gives are the run's before the load)."""
    learner = IterativeLearning(record["points"], record["references"],
                                record["jacobians"] if jacobians is None else jacobians, record["low"],
                                record["high"], gain=record["gain"], damping=record["damping"],
                                lead_in=record["lead_in"], mode=(record["mode_frequency"], record["mode_damping"]),
                                dt=record["dt"], regularisation=record["regularisation"])
    learner.offsets = record["offsets"].copy()
    learner.delay = record["delay"]
    return learner


def rod_learner(config, record: dict, learner: IterativeLearning) -> IterativeLearning:
    """A learner whose references are the run's learned commands and whose Jacobians are the rod's own at
    them: its compensation goes through the rod's map, its commands before the load are the run's."""
    commands = learner.commands()
    substeps = substeps_of(config, record["dt"])
    rows = len(commands)
    jacobians = np.zeros((rows, 3, commands.shape[1]))
    every = list(range(0, rows, 2)) + ([rows - 1] if (rows - 1) % 2 else [])
    for k in every:
        jacobians[k] = static_jacobian(config, commands[k], record["dt"], substeps)
    for k in range(1, rows - 1, 2):                      # between two computed rows: their mean
        if k not in every:
            jacobians[k] = 0.5 * (jacobians[k - 1] + jacobians[k + 1])
    out = IterativeLearning(record["points"], commands, jacobians, record["low"], record["high"],
                            gain=record["gain"], damping=record["damping"], lead_in=record["lead_in"],
                            mode=(record["mode_frequency"], record["mode_damping"]), dt=record["dt"],
                            regularisation=record["regularisation"])
    out.delay = record["delay"]
    return out


def on_the_rod(twin, first_command, command_of, rows: int, mass: float, put: int, observe=None,
               put_substep: int = 0) -> np.ndarray:
    """(rows, 3) the tip [m] of the twin's rod (at rest at `first_command`) driven through its servos by
    command_of(k) each row, `mass` [kg] hung on from row `put`'s sub-step `put_substep` (of twin.substeps:
    the graph's mass goes on at any instant within a row); observe(k, tip) after each row."""
    rod, servo = copy.deepcopy(twin.rod), ServoActuator(twin.config, first_command)
    tips = np.zeros((rows, 3))
    for k in range(rows):
        command = command_of(k)
        for i in range(twin.substeps):   # the servos with the rod's sub-steps, as cosserat_node steps them
            acting = servo.step(command, twin.dt / twin.substeps)
            state = rod.step(_loads(acting, mass if (k, i) >= (put, put_substep) else 0.0))
        tips[k] = state.tip_position
        if observe is not None:
            observe(k, tips[k])
    return tips


def replay(config, record: dict, mass: float, put: int, mu: float | None = None, free_fit: bool = False,
           scaled_rate: bool = False, rod_jacobians: bool = False, trace=None, offset_free: bool = False,
           put_substep: int = 0, mode_search_beside: bool = False) -> dict:
    """One case (module doc); `mode_search_beside`: the loaded mode's search after the next command, as
    planner_node in clock pace (LoadOnRepeatedRun.search_mode)."""
    dt = record["dt"]
    substeps = substeps_of(config, dt)
    learner = learner_of(record)
    commands = learner.commands()
    if rod_jacobians:
        learner = rod_learner(config, record, learner)
    rows = len(commands)
    if not 0 < put < rows - JUDGED_FROM - 2:
        raise ValueError(f"put must be within (0, {rows - JUDGED_FROM - 2}), got {put}")
    rate = config.actuation.tension_rate * dt if config.actuation.tension_rate else None
    twin = Twin(config, commands[0], dt, substeps)
    if not 0 <= put_substep < substeps:
        raise ValueError(f"put_substep must be within [0, {substeps - 1}] (the rod's sub-steps a row), "
                         f"got {put_substep}")

    def run(command_of, observe=None, load: float = 0.0) -> np.ndarray:
        return on_the_rod(twin, commands[0], command_of, rows, load, put, observe, put_substep)

    free = run(lambda k: commands[k])
    watch = learned_run_watch(learner, free, np.zeros((rows, 3)), record["allowed_error"], record["consecutive"],
                              record["cancel_ringing"] if mu is None else mu, record["repeatability"], config,
                              free_fit=free_fit, offset_free=offset_free)
    watch.mode_search_beside = mode_search_beside
    state = {"last": commands[0].copy(), "detected": None}

    def command_of(k: int) -> np.ndarray:
        command = commands[k]
        if watch.onsets:
            wanted = watch.compensation(k)
            if rate is None:
                command = learner.command_at(k, wanted)
            else:
                command, delivered = learner.command_within_rate(k, wanted, watch.sent[k - 1], state["last"], rate,
                                                                 allocate=not scaled_rate)
                watch.deliver(k, delivered)
        state["last"] = command
        watch.search_mode()      # the row before's, left for after this command (mode_search_beside)
        return command

    def observe(k: int, tip: np.ndarray) -> None:
        for kind, _, _ in watch.observe(k, tip):
            if kind == "load_detected" and state["detected"] is None:
                state["detected"] = k
        if trace:
            trace(k, tip - free[k], watch)

    tips = run(command_of, observe, mass)
    points = record["points"]
    error = np.abs(tips - points) / config.length * 100
    own = np.abs(free - points) / config.length * 100
    measured = record["measured"][:put]
    seen = np.all(np.isfinite(measured), axis=1)
    out = {"mass_kg": mass, "put_row": put, "mu": watch.cancel_ringing, "free_fit": free_fit,
           "scaled_rate": scaled_rate, "rod_jacobians": rod_jacobians,
           "offset_free": offset_free, "mode_search_beside": mode_search_beside,
           "replay_off_the_record_before_the_load_mm": float(np.max(np.linalg.norm(free[:put][seen] - measured[seen],
                                                                                  axis=1)) * 1000),
           "detected_after_samples": None if state["detected"] is None else state["detected"] - put + 1,
           "fitted_displacement_mm": (watch.displacement * 1000).tolist(), "fitted_gain": watch.correction_gain,
           "fitted_mode_fraction": watch.frequency_fraction, "static_only_from": watch.static_from}
    if state["detected"] is not None:
        judged = slice(state["detected"] + JUDGED_FROM, rows)
        out["max_pct_L_from_5_after_detection"] = error[judged].max(axis=0).tolist()
        out["without_load_max_pct_L_same_rows"] = own[judged].max(axis=0).tolist()
    # from a fixed row, put + 2 + JUDGED_FROM (5 after the twin graph's usual detection, 3 samples after the
    # load: its row put + 2): a detection sooner or later moves the figure above's first row with it
    out["max_pct_L_from_7_after_the_load"] = error[put + 2 + JUDGED_FROM:].max(axis=0).tolist()
    return out


def rod_check(config, record: dict, mass: float, put: int, off_mm: float = 3.0) -> dict:
    """The record's own commands re-run on the rod (its servos, `mass` hung on at row `put`), against the tip
    the graph measured, row by row: |rod(k) - measured(k)| and |rod(k + 1) - measured(k)| [mm]. A row whose
    sample is more than `off_mm` from the rod's state at its row and under half as far from the next row's
    is one the graph paired with a sample a row late (on the demo's circle the tip moves 6.3 mm a row): the
    first such row after the load is `first_late_row` (None: none)."""
    dt = record["dt"]
    substeps = substeps_of(config, dt)
    commands, measured = record["commands"], record["measured"]
    if not 0 < put < len(commands):
        raise ValueError(f"put must be within (0, {len(commands)}), got {put}")
    tips = on_the_rod(Twin(config, commands[0], dt, substeps), commands[0], lambda k: commands[k], len(commands),
                      mass, put)
    same = np.linalg.norm(tips - measured, axis=1) * 1000
    late = np.full(len(commands), np.nan)
    late[:-1] = np.linalg.norm(tips[1:] - measured[:-1], axis=1) * 1000
    flagged = [k for k in range(put, len(commands) - 1)
               if np.isfinite(same[k]) and same[k] > off_mm and late[k] < 0.5 * same[k]]
    seen = np.isfinite(same[:put])
    return {"mass_kg": mass, "put_row": put, "before_the_load_max_mm": float(np.max(same[:put][seen])),
            "first_late_row": flagged[0] if flagged else None,
            "rod_vs_measured_mm": np.round(same, 2).tolist(), "next_row_vs_measured_mm": np.round(late, 2).tolist()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("record", help="a planner learning_record .npz")
    p.add_argument("--config", help="the arm file (default: the record's)")
    p.add_argument("--mass", type=float, default=0.01, help="[kg] hung on the tip at row --put")
    p.add_argument("--put", type=int, help="the row the mass goes on (default: the recorded load's onset)")
    p.add_argument("--put-substep", type=int, default=0,
                   help="the rod sub-step of row --put the mass goes on at (0: the row's start)")
    p.add_argument("--mu", type=float, help="the watch's cancel_ringing (default: the record's)")
    p.add_argument("--free-fit", action="store_true", help="the load's displacement, mode and gain fitted apart")
    p.add_argument("--scaled-rate", action="store_true",
                   help="a compensation over the servos' speed scaled back along its direction")
    p.add_argument("--rod-jacobians", action="store_true",
                   help="the compensation through the rod's own static Jacobians at the run's commands")
    p.add_argument("--offset-free", action="store_true",
                   help="the plan anchored at the latest measured row's misfit (LoadOnRepeatedRun offset_free)")
    p.add_argument("--mode-search-beside", action="store_true",
                   help="the loaded mode's search after the next command, as planner_node in clock pace")
    p.add_argument("--rod-check", action="store_true",
                   help="instead: the record's own commands re-run on the rod against the tip the graph measured "
                        "(rod_check: a sample paired a row late)")
    p.add_argument("--trace", action="store_true", help="print each row after the load: error, fit [mm]")
    p.add_argument("--json", help="write the result here")
    args = p.parse_args(argv)
    try:
        record = load_learning_record(args.record)
    except ValueError as error:
        p.error(str(error))
    config = load_config(resolve_config_path(args.config or record["config"]))
    if record["references"].shape[1] != config.n_tendons:
        p.error(f"the record has {record['references'].shape[1]} inputs, {config.name} {config.n_tendons} tendons")
    onsets = [int(o) for o in record["onsets"] if o >= 0]
    put = args.put if args.put is not None else (onsets[0] if onsets else None)
    if put is None:
        p.error("the record has no dated load: give --put")

    def trace(k, deviation, watch):
        if args.trace and k >= put - 1:
            print(f"row {k}: off the unloaded replay {np.round(deviation * 1000, 1).tolist()} mm, fitted "
                  f"{np.round(watch.displacement * 1000, 1).tolist()} mm, gain {watch.correction_gain:.3f}, mode "
                  f"{watch.frequency_fraction:.2f} of the free arm's, sent "
                  f"{np.round(watch.sent[k] * 1000, 1).tolist()} mm", file=sys.stderr)

    started = time.perf_counter()
    if args.rod_check:
        try:
            out = rod_check(config, record, args.mass, put)
        except ValueError as error:
            p.error(str(error))
        per_row = ("rod_vs_measured_mm", "next_row_vs_measured_mm")
        print(json.dumps({key: value for key, value in out.items() if key not in per_row}))
        for k in range(max(0, put - 2), min(len(record["commands"]), put + 20)):
            print(f"row {k}: rod {out['rod_vs_measured_mm'][k]} mm off the sample, the next row's rod "
                  f"{out['next_row_vs_measured_mm'][k]} mm", file=sys.stderr)
        if args.json:
            with open(args.json, "w") as f:
                json.dump(out, f, indent=1)
        return 0
    try:
        out = replay(config, record, args.mass, put, mu=args.mu, free_fit=args.free_fit,
                     scaled_rate=args.scaled_rate, rod_jacobians=args.rod_jacobians, trace=trace,
                     offset_free=args.offset_free, put_substep=args.put_substep,
                     mode_search_beside=args.mode_search_beside)
    except ValueError as error:
        p.error(str(error))
    out["seconds"] = round(time.perf_counter() - started, 1)
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
