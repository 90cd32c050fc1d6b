"""The paper's open-loop pipeline on the dynamic twin (issue 15), beside the paper's RoboArm figures.

    scripts/with_env.sh python scripts/twin_pipeline.py [--out runs/twin] [--samples 6000] [--quasi-static]
        [--config roboarm_twin] [--nb 2 --hidden 20] [--input-dead-band 0.0051 --input-play 0.005] [--pace clock]
        [--shaping zvd] [--residual-time 2]
        [--steady-ik] [--learning-runs 6] [--load] [--load-left-on]

1. identification data: `datagen --dynamics` (the demo's protocol: seed 1, amplitude 0.5);
2. forward and inverse models with the demo's recipe (`demo.TRAINING`), and the forward model's
   free-run errors on the test block (the paper's FD figure, Table II);
3. a 100 mm circle, open loop and closed loop, through the graph: cosserat_node -p dynamics:=true
   in lockstep, narx_node, planner_node (paced by the measurements), by the Commander; with `--pace
   clock` the simulator on its clock and the planner in clock pace; with `--shaping` the open-loop
   circle once more with input shaping; each open-loop run holds its end `--residual-time` to measure
   the vibration left (`--steady-ik`: the planner's IK per point at steady state, for a forward model
   with output feedback whose sequence IK cannot follow the circle); with `--learning-runs N` the
   circle once more with iterative learning over N runs (track_path learning_runs, plot
   <out>/learning.png); with `--load` the circle with compensate_load and a 10 g tip mass put on half
   way (the demo's case; with --learning-runs in the last of as many learning runs), its error from 5
   samples after the detection, beside the same without compensation (plot <out>/load.png); with
   `--load-left-on` the learned circle once more, the mass put on in the run before the last two and
   left on, each run's max error.

Writes <out>/twin.json and prints both tables. `--quasi-static` runs the same on today's
quasi-static simulator for the side-by-side.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from contarm_bringup import demo
from contarm_bringup.commander import Commander, RunCounter, circle
from contarm_bringup.graph import ProcessGroup
from contarm_common.arm import load_config, resolve_config_path
from contarm_common.executables import find_executable
from contarm_planner.cases import circle_case

PAPER_FD_MAX_PCT_L = (3.72, 3.55, 3.04)         # RoboArm forward dynamics (paper)
PAPER_CIRCLE_MAX_PCT_L = (8.3, 7.1, 1.5)        # RoboArm circle, open loop (paper)


def run(package: str, tool: str, *args) -> str:
    command = [str(find_executable(package, tool)), *map(str, args)]
    return subprocess.run(command, check=True, capture_output=True, text=True).stdout


def plot_learning(path: Path, open_loop, learned, arm_length: float) -> None:
    """Error per axis over the circle, open loop against the learning's last run, and each run's max."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for label, run, style in (("open loop", open_loop, "--"), ("learning, last run", learned, "-")):
        error = (run.measured - run.planned) / arm_length * 100
        for a, color in zip(range(3), ("tab:red", "tab:green", "tab:blue")):
            axes[0].plot(error[:, a], style, color=color, label=f"{'xyz'[a]}, {label}")
    axes[0].set(xlabel="path point (one per 30 ms)", ylabel="error [% L]", title="measured - planned")
    axes[0].legend(fontsize=7, ncol=2)
    runs = np.asarray(learned.run_max_abs_error_percent)
    for a, color in zip(range(3), ("tab:red", "tab:green", "tab:blue")):
        axes[1].plot(np.arange(1, len(runs) + 1), runs[:, a], "o-", color=color, label="xyz"[a])
        axes[1].axhline(np.nanmax(np.abs(open_loop.measured - open_loop.planned)[:, a]) / arm_length * 100,
                        color=color, ls=":", lw=1)
    axes[1].set(xlabel="run", ylabel="max error [% L]", title="iterative learning (dotted: open loop)")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def load_left_on(client, spec, runs: int, points: int):
    """The circle learned over `runs` runs with compensate_load, 10 g put on half way into run runs - 2 (of
    1..runs) and left on: the result (each run's max error in run_max_abs_error_percent)."""
    state, counter = {"future": None}, RunCounter()

    def feedback(fb):   # never block in a callback
        if counter(fb) == runs - 3 and fb.index >= points // 2 - 1 and state["future"] is None:
            state["future"] = client.request_tip_mass(demo.LOAD_MASS)

    client.set_tip_mass(0.0)
    try:
        return client.track(spec, timeout=1800.0, learning_runs=runs, compensate_load=True, on_feedback=feedback)
    finally:
        client.set_tip_mass(0.0)


def plot_load(path: Path, loaded: dict, unloaded: dict, arm_length: float) -> None:
    """Error per axis over the circle with a 10 g load put on, compensated against not, the load's
    onset and the detection marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for label, run, style in (("compensate_load", loaded, "-"), ("uncompensated", unloaded, "--")):
        error = (np.array(run["measured"]) - np.array(run["planned"])) / arm_length * 100
        for a, ax in enumerate(axes):
            ax.plot(error[:, a], style, label=label)
    for a, ax in enumerate(axes):
        ax.axvline(loaded["load_on_at_point"], color="k", lw=1, label="10 g on (the simulator's answer)")
        if loaded["detected_at_point"] is not None:
            ax.axvline(loaded["detected_at_point"], color="tab:red", lw=1, ls=":", label="load detected")
        ax.set_ylabel(f"{'xyz'[a]} error [% L]")
    axes[0].legend(fontsize=8)
    axes[0].set_title("100 mm circle on the twin, clock pace, the learned run with a 10 g load put on")
    axes[-1].set_xlabel("path point (one per 30 ms)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/twin"))
    parser.add_argument("--samples", type=int, default=6000)
    parser.add_argument("--quasi-static", action="store_true", help="today's simulator instead of the twin")
    parser.add_argument("--config", default="roboarm_twin",
                        help="arm file (default roboarm_twin: roboarm with the servo dynamics)")
    parser.add_argument("--nb", type=int, help="forward model: output lags fed back (trained on its free run); "
                                               "default the demo's recipe")
    parser.add_argument("--hidden", type=int, help="forward model: hidden units (with --nb: one shared network)")
    parser.add_argument("--input-play", type=float, help="forward model: the inputs' play operator's half-width [N] "
                                                       "(train --input-play; with --nb: half the servos' "
                                                       "backlash, contarm_common.servo.servo_input_operators)")
    parser.add_argument("--input-dead-band", type=float,
                        help="forward model: the inputs' dead band's half-width [N] (train --input-dead-band; "
                             "the servos' margin, contarm_common.servo.servo_input_operators)")
    parser.add_argument("--pace", choices=("measurement", "clock"), default="measurement",
                        help="measurement: lockstep simulator; clock: the simulator on its clock, the planner too")
    parser.add_argument("--shaping", choices=("zv", "zvd"), help="also track the circle with input shaping")
    parser.add_argument("--residual-time", type=float, default=2.0, help="[s] held after each open-loop run")
    parser.add_argument("--steady-ik", action="store_true", help="planner ik_sequence false")
    parser.add_argument("--load", action="store_true", help="also the 10 g load case with compensate_load")
    parser.add_argument("--load-left-on", action="store_true",
                        help="with --learning-runs: also the learned circle with 10 g put on half way into the run "
                             "before the last two and left on (each run's max error)")
    parser.add_argument("--learning-runs", type=int, default=0, help="also track the circle with iterative "
                                                                     "learning over this many runs")
    args = parser.parse_args(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    config_path = resolve_config_path(args.config)
    config = load_config(config_path)
    dynamic = not args.quasi_static
    started = time.monotonic()
    data = out / "data.npz"
    if not data.exists():
        print(f"[twin] datagen {'--dynamics ' if dynamic else ''}{args.samples} samples", flush=True)
        run("contarm_sim", "datagen", "--config", config_path, *demo.DATA.args()[2:], "--samples", args.samples,
            "--out", data, "--quiet", *(["--dynamics"] if dynamic else []))
    for direction in ("forward", "inverse"):
        if not (out / direction / "model.json").exists():
            print(f"[twin] train {direction}", flush=True)
            recipe = demo.TRAINING
            if direction == "forward" and args.nb is not None:
                recipe = replace(recipe, nb=args.nb, per_output=False, hidden=(args.hidden or 20,))
            elif direction == "forward" and args.hidden:
                recipe = replace(recipe, hidden=(args.hidden,))
            if direction == "forward" and args.input_play is not None:
                recipe = replace(recipe, input_play=args.input_play)
            if direction == "forward" and args.input_dead_band is not None:
                recipe = replace(recipe, input_dead_band=args.input_dead_band)
            run("contarm_model", "train", "--data", data, "--direction", direction, "--out", out / direction,
                *recipe.args(), "--quiet")
    fd = json.loads(run("contarm_model", "evaluate", "--model", out / "forward", "--data", data, "--json"))
    fd_max = [fd["free_run"][a]["max_pct_L"] for a in "xyz"]
    meta = json.loads((out / "forward" / "model.json").read_text())
    workspace = np.asarray(meta["workspace_points"], float).reshape(-1, 3)
    case = circle_case(workspace, demo.CIRCLE_RADIUS)

    demo.use_own_domain()
    group = ProcessGroup(out / "logs")
    client = None
    try:
        clock = args.pace == "clock"
        planner = {**demo.PLANNER_PARAMS, "pace": args.pace, **({"ik_sequence": False} if args.steady_ik else {})}
        demo.start_graph(group, config_path, out, out, cosserat={"dynamics": dynamic, "lockstep": not clock},
                         planner=planner, record=False)
        client = Commander()
        client.wait_until_ready()
        spec = circle(case["center"], case["radius"], case["num_points"])
        result = client.track(spec, timeout=1800.0, residual_time=args.residual_time)
        closed = client.track(spec, closed_loop=True, timeout=1800.0)
        shaped = (client.track(spec, timeout=1800.0, input_shaping=args.shaping, residual_time=args.residual_time)
                  if args.shaping else None)
        learned = client.track(spec, timeout=1800.0, learning_runs=args.learning_runs) \
            if args.learning_runs > 1 else None
        learning = args.learning_runs if args.learning_runs > 1 else 0
        loaded = demo.Runs(client, {}, config.length).load("load", case, compensate=True, learning_runs=learning) \
            if args.load else None
        # the same without compensation: what the mass does to the learned (or open-loop) circle
        unloaded = demo.Runs(client, {}, config.length).load("load_uncompensated", case, compensate=False,
                                                              learning_runs=learning) if args.load else None
        left_on = load_left_on(client, spec, learning, case["num_points"]) if args.load_left_on and learning else None
    finally:
        if client is not None:
            client.close()
        group.stop_all()
    L = config.length
    for name, run_result in (("open loop", result), ("closed loop", closed)):
        if not len(run_result.measured):    # refused or failed before a point went out: say why
            print(f"[twin] the circle {name} tracked no point: {run_result.message}", file=sys.stderr)
            return 1
    circle_max = (np.nanmax(np.abs(result.measured - result.planned), axis=0) / L * 100).tolist()
    closed_max = (np.nanmax(np.abs(closed.measured - closed.planned), axis=0) / L * 100).tolist()
    figures = {"model": "dynamic twin" if dynamic else "quasi-static", "config": config.name,
               "samples": args.samples, "forward_spec": meta["spec"], "forward_training": meta["training"],
               "fd_free_run_max_pct_L": fd_max, "paper_fd_max_pct_L": PAPER_FD_MAX_PCT_L,
               "circle_open_loop_max_pct_L": circle_max, "paper_circle_max_pct_L": PAPER_CIRCLE_MAX_PCT_L,
               "circle_success": result.success, "circle_message": result.message,
               "circle_closed_loop_max_pct_L": closed_max, "circle_closed_loop_message": closed.message,
               "pace": args.pace, "circle_points": int(case["num_points"]),
               "circle_residual_vibration_mm": (result.residual_vibration * 1e3).tolist(),
               "circle_points_unmeasured": [result.points_unmeasured, closed.points_unmeasured],
               "circle_max_command_gap_s": [result.max_command_gap, closed.max_command_gap],
               "wall_s": round(time.monotonic() - started, 1)}
    if shaped is not None:
        figures.update(shaped_message=shaped.message, shaping=args.shaping,
                       shaped_max_pct_L=(np.nanmax(np.abs(shaped.measured - shaped.planned), axis=0) / L * 100).tolist(),
                       shaped_residual_vibration_mm=(shaped.residual_vibration * 1e3).tolist(),
                       shaped_mode_hz=shaped.mode_frequency, shaped_mode_damping=shaped.mode_damping,
                       shaping_delay_s=shaped.shaping_delay)
    if learned is not None:
        figures.update(learning_message=learned.message, learning_runs=args.learning_runs,
                       learning_lead=learned.learning_lead,
                       learning_run_max_pct_L=learned.run_max_abs_error_percent.tolist(),
                       learning_max_pct_L=(np.nanmax(np.abs(learned.measured - learned.planned), axis=0) / L * 100
                                           ).tolist(),
                       learning_points_unmeasured=learned.points_unmeasured,
                       learning_max_command_gap_s=learned.max_command_gap)
    (out / "twin.json").write_text(json.dumps(figures, indent=1))
    if learned is not None:
        plot_learning(out / "learning.png", result, learned, L)
    if loaded is not None:
        planned, measured = np.array(loaded["planned"]), np.array(loaded["measured"])
        detected = loaded["detected_at_point"]
        after = np.abs(measured - planned)[detected + 5:] if detected is not None else np.zeros((0, 3))
        figures.update(load_detected_after_samples=loaded["detected_after_samples"],
                       load_on_at_point=loaded["load_on_at_point"],
                       load_whole_path_max_pct_L=loaded["max_pct_L"],
                       load_max_pct_L_from_5_after_detection=(np.nanmax(after, axis=0) / L * 100).tolist()
                       if len(after) else None,
                       load_max_command_gap_s=loaded["max_command_gap_s"], load_message=loaded["message"])
        plain = np.abs(np.array(unloaded["measured"]) - np.array(unloaded["planned"]))
        figures.update(load_uncompensated_whole_path_max_pct_L=unloaded["max_pct_L"],
                       load_uncompensated_on_at_point=unloaded["load_on_at_point"],
                       load_uncompensated_max_pct_L_from_5_after_detection=(
                           np.nanmax(plain[detected + 5:], axis=0) / L * 100).tolist() if detected is not None else None)
        (out / "twin.json").write_text(json.dumps(figures, indent=1))
        plot_load(out / "load.png", loaded, unloaded, L)
        print(f"the same, uncompensated: on at point {unloaded['load_on_at_point']}; max [% L] whole path "
              f"{np.round(unloaded['max_pct_L'], 3).tolist()}, from 5 samples after the compensated run's detection "
              f"{figures['load_uncompensated_max_pct_L_from_5_after_detection']} (plot {out / 'load.png'})")
        print(f"10 g load, compensate_load: on at point {loaded['load_on_at_point']}, detected "
              f"{loaded['detected_after_samples']} samples later; max [% L] whole path "
              f"{np.round(loaded['max_pct_L'], 3).tolist()}, from 5 samples after the detection "
              f"{figures['load_max_pct_L_from_5_after_detection']}; largest command gap "
              f"{loaded['max_command_gap_s'] * 1000:.1f} ms")
    if left_on is not None:
        figures["load_left_on_run_max_pct_L"] = left_on.run_max_abs_error_percent.tolist()
        (out / "twin.json").write_text(json.dumps(figures, indent=1))
        print(f"10 g put on half way into run {args.learning_runs - 2} of {args.learning_runs} and left on: max "
              f"[% L] per run {np.round(left_on.run_max_abs_error_percent, 2).tolist()}; {left_on.message}")
    print(f"forward model, free run, max [% L] x/y/z: {np.round(fd_max, 3).tolist()} (paper RoboArm "
          f"{list(PAPER_FD_MAX_PCT_L)})")
    print(f"100 mm circle, open loop, max [% L] x/y/z: {np.round(circle_max, 3).tolist()} (paper RoboArm "
          f"{list(PAPER_CIRCLE_MAX_PCT_L)}); {result.message}")
    print(f"the same circle, closed loop, max [% L] x/y/z: {np.round(closed_max, 3).tolist()}; {closed.message}")
    print(f"vibration left {args.residual_time:g} s after the open-loop circle [mm]: "
          f"{np.round(result.residual_vibration * 1e3, 3).tolist()}")
    if learned is not None:
        print(f"iterative learning, {args.learning_runs} runs (lead {learned.learning_lead} samples), max [% L] per "
              f"run: {np.round(learned.run_max_abs_error_percent, 3).tolist()}; {learned.message}; largest command "
              f"gap {learned.max_command_gap * 1000:.1f} ms")
    if shaped is not None:
        print(f"with {args.shaping} on the model's mode {shaped.mode_frequency:.3f} Hz (zeta {shaped.mode_damping:.3f}, "
              f"+{shaped.shaping_delay:.2f} s): max [% L] {np.round(figures['shaped_max_pct_L'], 3).tolist()}, "
              f"vibration left [mm] {np.round(shaped.residual_vibration * 1e3, 3).tolist()}; {shaped.message}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
