"""`make demo`: the main job of contarm, in simulation, through the real ROS 2 graph.

    demo [--config roboarm] [--out runs/<timestamp>] [--models runs/models]

1. Models: identification data from `datagen` and forward + inverse NARX models
   from `train`, cached under runs/models/<config>-<key>/ (key: the config file,
   the data and training recipe) and reused while those are unchanged.
2. The graph: cosserat_node (lockstep: one sample per command), narx_node,
   planner_node (paced by the measurements) and recorder_node (a bag of every
   topic), each a process, all stopped on exit and on Ctrl-C.
3. Runs through the `track_path` action: a circle open loop and closed loop; the
   paper's obstacle case (plan_path, then tracked); a 10 g tip mass put on
   cosserat_node mid-circle: uncompensated, the paper's tendon offset dT, and
   contarm's re-planning around the load's displacement.
4. runs/<timestamp>/: metrics.json, PNG plots (3D planned vs measured with the
   obstacle, error over time per axis, backbone snapshots), the bag and the logs;
   a summary table beside the paper's numbers is printed.
5. Clock pace (`--clock all`, the default; `only`, `none`): issue 17's goals on the
   twin, the hardware path and with vision in the loop, every arm on its clock and
   the planner in clock pace, judged by the demo's own subscriptions
   (contarm_bringup.clock_goals): runs/<timestamp>/clock/ (goals.md, clock.json,
   clock_<graph>.png); the goals table is printed.
"""
from __future__ import annotations

import hashlib
import json
import os
import signal
import sys
import time
import traceback
from dataclasses import replace
from datetime import datetime
from pathlib import Path

import numpy as np
from contarm_common.cli import OneLineParser
from contarm_common.domains import use_own_domain as claim_own_domain
from contarm_common.domains import watch_hint
from contarm_common.executables import run_in_process
from contarm_planner.cases import PAPER, circle_case, obstacle_case

from contarm_bringup.commander import Commander, RunCounter, point_msg, xyz
from contarm_bringup.graph import ProcessGroup
from contarm_bringup.recipes import DataRecipe, TrainingRecipe
from contarm_bringup.tracking_graph import PLANNER_PARAMS, start_graph  # noqa: F401 (report, scripts use demo's)

# the paper's protocol (6000 samples, 0.03 s, sum of sines), at half the reachable moment: wider than
# datagen's default amplitude (0.3), because a 10 g load must be compensated with bends the unloaded
# arm only makes at up to r = 0.3 m
DATA = DataRecipe(samples=6000, seed=1, amplitude=0.5)
TRAINING = TrainingRecipe(na=2, nb=0, hidden=(40,), per_output=True, max_fail=25, weight_decay=1e-3)
CIRCLE_RADIUS = 0.1   # [m], the floor; the paper's 300 mm is beyond this arm model's shell
LOAD_POINTS_MEASURED = 5   # points from 10 after the mass took effect that a load run must measure
LOAD_MASS = 0.010     # [kg]


def parse_args(argv):
    p = OneLineParser(prog="demo", description=__doc__.split("\n")[0])
    p.add_argument("--config", default="roboarm", help="arm YAML file, or a shipped name")
    p.add_argument("--out", type=Path, help="run directory (default runs/<timestamp>)")
    p.add_argument("--models", type=Path, default=Path("runs/models"), help="model cache directory")
    p.add_argument("--samples", type=int, default=6000, help="identification samples")
    p.add_argument("--quiet", action="store_true", help="no progress bars from datagen and train")
    p.add_argument("--clock", choices=("all", "none", "only"), default="all",
                   help="the clock-pace goals (twin, hardware path, vision) after the lockstep table (all), "
                        "not at all (none) or alone (only)")
    p.add_argument("--clock-graphs", default="twin,hardware,vision",
                   help="which clock-pace graphs, comma separated (twin, hardware, vision)")
    p.add_argument("--learning-runs", type=int, default=8, help="runs of the clock-pace learning goals (2..20)")
    args = p.parse_args(argv)
    graphs = [g.strip() for g in args.clock_graphs.split(",") if g.strip()]
    unknown = sorted(set(graphs) - {"twin", "hardware", "vision"})
    if unknown or not graphs:
        p.error(f"--clock-graphs: {unknown[0] if unknown else 'none given'}: choose from twin, hardware, vision")
    if not 2 <= args.learning_runs <= 20:
        p.error("--learning-runs must be within 2..20")
    args.clock_graphs = graphs
    return args


def step(text: str) -> None:
    print(f"[demo {time.strftime('%H:%M:%S')}] {text}", flush=True)


# -- models ------------------------------------------------------------------------------------
def model_key(config_text: str, data: DataRecipe, training: TrainingRecipe) -> str:
    from contarm_sim.actuation import Excitation
    from contarm_sim.datagen import DATA_VERSION

    recipe = {"config": config_text, "data": data.to_json(), "train": training.to_json(),
              "excitation": [Excitation.n_sines, Excitation.f_min, Excitation.f_max, Excitation.amplitude],
              "data_version": DATA_VERSION}
    return hashlib.sha256(json.dumps(recipe, sort_keys=True).encode()).hexdigest()[:12]


class ToolFailed(RuntimeError):
    """A project tool run by the demo exited non-zero (its own output says why)."""

    def __init__(self, tool: str, status: int) -> None:
        super().__init__(f"{tool} exited with {status}")
        self.tool, self.status = tool, status


def run_tool(package: str, executable: str, *args) -> None:
    """A project tool's main in this process; ToolFailed when it exits non-zero or raises (its
    traceback then printed: a tool's own errors are one line and an exit status)."""
    try:
        status = run_in_process(package, executable, args)
    except Exception:  # noqa: BLE001 (the demo names the tool and stops, as for an exit status)
        traceback.print_exc()
        status = 1
    if status != 0:
        raise ToolFailed(executable, status)


def ensure_models(config_path: Path, name: str, cache: Path, samples: int, quiet: bool,
                  training: TrainingRecipe = TRAINING, dynamics: bool = False) -> Path:
    """The forward and inverse models of DATA (with `samples` samples; `dynamics`: from the dynamic
    rod) trained by `training`, from the cache when the same arm, data and recipe made them before."""
    data_recipe = replace(DATA, samples=samples, dynamics=dynamics)
    key = model_key(config_path.read_text(), data_recipe, training)
    home = cache / f"{name}-{key}"
    done = home / "ready.json"
    if done.exists():
        step(f"models: reusing {home}")
        return home
    home.mkdir(parents=True, exist_ok=True)
    extra = ["--quiet"] if quiet else []
    data = home / "data.npz"
    step(f"models: generating {samples} identification samples -> {data}")
    # the tools' own mains, in this process (another interpreter's imports cost about 2 s a tool)
    run_tool("contarm_sim", "datagen", "--config", config_path, *data_recipe.args(), "--out", data, *extra)
    timings = {}
    for direction in ("forward", "inverse"):
        step(f"models: training the {direction} model")
        started = time.monotonic()
        run_tool("contarm_model", "train", "--data", data, "--direction", direction, "--out", home / direction,
                 *training.args(), *extra)
        timings[direction] = round(time.monotonic() - started, 1)
    done.write_text(json.dumps({"key": key, "train_seconds": timings, "data": data_recipe.to_json(),
                                "train": training.to_json()}, indent=2))
    return home


# -- the graph -----------------------------------------------------------------------------------
def run_summary(result) -> dict:
    return {
        "success": bool(result.success), "message": result.message, "points": int(result.points_sent),
        "max_abs_error_m": xyz(result.max_abs_error), "mae_m": xyz(result.mean_abs_error),
        "rmse_m": xyz(result.rms_error), "max_pct_L": xyz(result.max_abs_error_percent),
        "mae_pct_L": xyz(result.mean_abs_error_percent), "rmse_pct_L": xyz(result.rms_error_percent),
        "planned": [xyz(p) for p in result.planned], "measured": [xyz(p) for p in result.measured],
        "points_unmeasured": int(result.points_unmeasured), "points_measured_late": int(result.points_measured_late),
        "schedule_slips": int(result.schedule_slips),
        "max_command_gap_s": float(result.max_command_gap),
    }


def circle_goal(case: dict, closed_loop=False, compensate_load=False, learning_runs: int = 0):
    from geometry_msgs.msg import Vector3

    from contarm_interfaces.action import TrackPath
    from contarm_interfaces.msg import PathSpec

    goal = TrackPath.Goal(closed_loop=closed_loop, compensate_load=compensate_load, learning_runs=int(learning_runs))
    goal.spec.type = PathSpec.TYPE_CIRCLE
    goal.spec.center = point_msg(case["center"])
    goal.spec.radius = case["radius"]
    goal.spec.normal = Vector3(x=0.0, y=0.0, z=1.0)
    goal.spec.num_points = case["num_points"]
    return goal


class Runs:
    """The tracked runs of one graph: each a track_path goal, its summary kept in `metrics['runs']`."""

    def __init__(self, client: Commander, metrics: dict, arm_length: float) -> None:
        self.client, self.metrics, self.L = client, metrics, arm_length
        self.snapshots: dict[str, list] = {}
        metrics.setdefault("runs", {})

    def tracked(self, name: str, goal, feedback=None, require_success: bool = True) -> dict:
        step(f"run: {name}")
        t0 = time.monotonic()
        shots = self.snapshots.setdefault(name, [])
        failures = []
        client = self.client

        def on_feedback(msg):  # runs in the executor: never raise, never block
            try:
                k = msg.feedback.index
                if k % 25 == 0 and client.backbone is not None:
                    shots.append({"index": int(k), "backbone": client.backbone.tolist()})
                if feedback:
                    feedback(msg.feedback)
            except Exception as error:  # noqa: BLE001 (reported after the run)
                failures.append(repr(error))

        result = client.track_path(goal, on_feedback)
        if failures:
            raise RuntimeError(f"{name}: feedback handling failed: {failures[0]}")
        summary = run_summary(result)
        summary["wall_s"] = round(time.monotonic() - t0, 2)
        if require_success and not result.success:
            raise RuntimeError(f"{name}: {result.message}")
        self.metrics["runs"][name] = summary
        step(f"      max error {np.round(summary['max_pct_L'], 3).tolist()} % L, "
             f"RMSE {np.round(np.array(summary['rmse_m']) * 1000, 3).tolist()} mm")
        return summary

    def obstacle(self, obstacle: dict) -> dict:
        """The paper's obstacle case: plan_path around it, then track the plan."""
        from contarm_interfaces.action import TrackPath
        from contarm_interfaces.msg import Obstacle, PathSpec
        from contarm_interfaces.srv import PlanPath

        request = PlanPath.Request()
        request.spec.type = PathSpec.TYPE_LINE
        request.spec.start, request.spec.target = point_msg(obstacle["start"]), point_msg(obstacle["target"])
        request.spec.num_points = obstacle["num_points"]
        request.obstacles = [Obstacle(id="paper", center=point_msg(obstacle["center"]), diameter=obstacle["diameter"],
                                      safety_width=obstacle["safety_width"])]
        step("plan: the paper's obstacle case")
        planned = self.client.plan_path(request)
        if not planned.success:
            raise RuntimeError(f"plan_path: {planned.message}")
        self.metrics["obstacle_plan"] = {
            "control_points_mm": [np.round(np.array(xyz(c)) * 1000, 2).tolist() for c in planned.control_points],
            "min_clearance_mm": planned.min_clearance * 1000, "path_length_mm": planned.path_length * 1000,
            "message": planned.message}
        goal = TrackPath.Goal(path=planned.path, commands=planned.commands, obstacles=request.obstacles)
        return self.tracked("obstacle", goal)

    def load(self, name: str, circle: dict, compensate: bool, mode: str = "replan", mass: float = LOAD_MASS,
             requested_at: int | None = None, attempts: int = 3, learning_runs: int = 0) -> dict:
        """The circle with `mass` put on the tip after point `requested_at` (default: half way); with
        `learning_runs` > 1 the circle learned over that many runs, the mass put on in the last.

        The mass is a parameter request to cosserat_node, answered between two commands: on a loaded
        machine it has taken effect 15 points late (of 50), leaving nothing to measure "from 10 points
        after it is put on". Such a run says nothing about compensation and is tracked again (up to
        `attempts` times); `attempts` in the summary says how many it took."""
        for attempt in range(1, attempts + 1):
            self.snapshots.pop(name, None)   # a retried run's backbone snapshots are its own
            summary = self._load_once(name, circle, compensate, mode, mass, requested_at, learning_runs)
            summary["attempts"] = attempt
            if summary["points_after_load"] >= LOAD_POINTS_MEASURED:
                break
            step(f"run: {name}: the mass took effect at point {summary['load_on_at_point']} of "
                 f"{len(summary['measured'])}, too late to measure; again")
        return summary

    def _load_once(self, name, circle, compensate, mode, mass, requested_at, learning_runs=0) -> dict:
        client = self.client
        detections = []
        state = {"future": None}
        runs = RunCounter()
        last_run = max(0, int(learning_runs) - 1)
        requested_at = circle["num_points"] // 2 - 1 if requested_at is None else requested_at

        def feedback(fb):
            if runs(fb) < last_run:
                return
            if fb.index >= requested_at and state["future"] is None:
                state["future"] = client.request_tip_mass(mass)  # never wait in a callback
                # answered once set (between two of the simulator's samples): the next point's shows it
                state["future"].add_done_callback(lambda _: state.setdefault("answered_at", runs.index + 1))
            if fb.load_detected and not detections:
                detections.append(int(fb.index))

        client.set_tip_mass(0.0)
        client.set_load_compensation(mode)
        summary = self.tracked(name, circle_goal(circle, compensate_load=compensate, learning_runs=learning_runs),
                               feedback)
        client.set_tip_mass(0.0)
        planned_pts, measured_pts = np.array(summary["planned"]), np.array(summary["measured"])
        error = np.abs(measured_pts - planned_pts)
        # the sample the mass took effect: the first after the request whose error jumps well above
        # the run's error before it (the simulator applies the parameter between two commands)
        norms = np.linalg.norm(measured_pts - planned_pts, axis=1)
        before = float(np.nanmax(norms[:requested_at + 1]))
        jumped = [k for k in range(requested_at + 1, len(norms)) if norms[k] > max(0.002, 3 * before)]
        on_at = jumped[0] if jumped else requested_at + 1
        if learning_runs > 1 and "answered_at" in state:
            # a learned run's error before the load is no yardstick for a jump: the point after the
            # simulator's answer to the parameter request (within a sample of it)
            on_at = int(state["answered_at"])
        summary["load_mass_kg"] = mass
        summary["load_requested_after_point"] = requested_at
        summary["load_on_at_point"] = on_at
        summary["detected_at_point"] = detections[0] if detections else None
        summary["detected_after_samples"] = (detections[0] - on_at + 1) if detections else None
        after = error[on_at + 10:]
        summary["points_after_load"] = len(after)
        summary["max_pct_L_after_compensation"] = (100 * np.nanmax(after, axis=0) / self.L).tolist() \
            if len(after) else [float("nan")] * 3
        return summary


def run_demo(args) -> int:
    from contarm_common.arm import ConfigError, load_config, resolve_config_path

    try:
        config_path = resolve_config_path(args.config)
        config = load_config(config_path)
    except ConfigError as error:
        print(f"demo: {error}", file=sys.stderr)
        return 2
    L = config.length
    out = args.out or Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S")
    try:
        out.mkdir(parents=True, exist_ok=False)
    except FileExistsError:
        print(f"demo: {out} exists: give another --out (a run never overwrites one)", file=sys.stderr)
        return 2
    except OSError as error:
        print(f"demo: cannot create {out}: {error.strerror}", file=sys.stderr)
        return 2
    started = time.monotonic()
    try:
        models = ensure_models(config_path, config.name, args.models, args.samples, args.quiet)
    except ToolFailed as error:
        print(f"demo: {error.tool} failed (exit {error.status}) while making the models; its output is above",
              file=sys.stderr)
        return 2
    forward_meta = json.loads((models / "forward" / "model.json").read_text())
    workspace = np.asarray(forward_meta["workspace_points"], float).reshape(-1, 3)
    circle = circle_case(workspace, CIRCLE_RADIUS)
    obstacle = obstacle_case(workspace)

    use_own_domain()
    metrics = {"config": config.name, "arm_length_m": L, "models": str(models),
               "model_training": json.loads((models / "ready.json").read_text()),
               "forward_model_test_free_run": forward_meta["metrics"]["test"]["free_run"],
               "cases": {"circle": circle, "obstacle": obstacle}, "paper": PAPER, "runs": {}}
    if args.clock != "only":
        status = lockstep_runs(config_path, models, out, metrics, circle, obstacle, L)
        if status:
            return status
    clock = None
    if args.clock != "none":
        try:
            clock = clock_runs(args, config, config_path, models, out, circle)
        except ToolFailed as error:
            print(f"demo: {error.tool} failed (exit {error.status}) while making the twin's models; its output is "
                  "above", file=sys.stderr)
            return 2
        except (RuntimeError, TimeoutError, OSError, ValueError) as error:
            first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            print(f"demo: clock pace: {first_line} (node logs: {out}/clock/*_logs/*.log)", file=sys.stderr)
            return 2
    if clock is not None:
        metrics["clock"] = clock["summary"]
    metrics["wall_s"] = round(time.monotonic() - started, 1)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1, default=float))
    figures = []
    if args.clock != "only":
        from contarm_planner.plots import demo_plots

        figures = demo_plots(metrics, out)
        print(summary_table(metrics))
    if clock is not None:
        figures += clock["plots"]
        print(clock["table"])
    step(f"wrote {out}/metrics.json, {len(figures)} plots" + (f", bag {out / 'bag'}" if args.clock != "only" else "")
         + f" ({metrics['wall_s']} s)")
    return 0


def lockstep_runs(config_path: Path, models: Path, out: Path, metrics: dict, circle: dict, obstacle: dict,
                  L: float) -> int:
    """The paper's cases in lockstep (deterministic, beside the paper's tables); 0, or 2 on a failure."""
    group = ProcessGroup(out)
    client = None
    try:
        step("graph: starting cosserat_node, narx_node, planner_node, recorder_node")
        recorder = start_graph(group, config_path, models, out)
        client = Commander()
        client.wait_until_ready()
        recorder.wait_for_log("recording", timeout=30.0)
        runs = Runs(client, metrics, L)
        runs.tracked("circle_open_loop", circle_goal(circle))
        runs.tracked("circle_closed_loop", circle_goal(circle, closed_loop=True))
        runs.obstacle(obstacle)
        runs.load("load_uncompensated", circle, False)
        runs.load("load_paper_offset", circle, True, "offset")   # the paper's dT, computed once
        runs.load("load_compensated", circle, True, "replan")     # contarm: re-planned around the displacement
        metrics["events"] = [{"kind": int(e.kind), "severity": int(e.severity), "source": e.source,
                              "message": e.message} for e in client.events]
        metrics["snapshots"] = runs.snapshots
    except (RuntimeError, TimeoutError, OSError) as error:
        # one line; the nodes' own output is in their log files
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        print(f"demo: {first_line} (node logs: {out}/*.log)", file=sys.stderr)
        return 2
    finally:
        if client is not None:
            client.close()
        group.stop_all()
    return 0


def clock_runs(args, config, config_path: Path, models: Path, out: Path, circle: dict) -> dict:
    """issue 17's goals in clock pace (contarm_bringup.clock_goals): the twin and vision graphs on
    models identified on the twin (`<config>_twin` when it exists, cached like the others), the
    hardware path on the demo's; returns {"table", "plots", "summary"} and writes out/clock/."""
    from contarm_common.arm import ConfigError, resolve_config_path

    from contarm_bringup import clock_goals

    where = out / "clock"
    where.mkdir(exist_ok=True)
    results, contacts = {}, {}
    twin_models = twin_path = None
    if {"twin", "vision"} & set(args.clock_graphs):
        try:
            twin_path = resolve_config_path(f"{config.name}_twin") if config.actuation.servo is None else config_path
        except ConfigError:
            twin_path = config_path   # no twin file: this arm's own, with the dynamic rod
        step(f"clock pace: the twin's models ({twin_path.stem}, data from the dynamic rod)")
        twin_models = ensure_models(twin_path, twin_path.stem, args.models, args.samples, args.quiet, dynamics=True)
        meta = json.loads((twin_models / "forward" / "model.json").read_text())
        twin_circle = circle_case(np.asarray(meta["workspace_points"], float).reshape(-1, 3), CIRCLE_RADIUS)
    calibration = None
    for which in args.clock_graphs:
        if which == "vision" and calibration is None:
            step("clock pace: calibrating the simulated rig from rendered checkerboards")
            calibration = clock_goals.calibrate_rig(run_tool, where / "rig")
        step(f"clock pace: the {clock_goals.TITLES[which]} graph")
        graph = clock_goals.run_graph(
            which, where, config_path if which == "hardware" else twin_path,
            models if which == "hardware" else twin_models, circle if which == "hardware" else twin_circle,
            config.length, learning_runs=args.learning_runs, calibration=calibration)
        results[which], contacts[which] = graph.runs, graph.contact_result
    summary = clock_goals.write(results, where, args.learning_runs, config.length, contacts)
    table = (f"\ncontarm demo, clock pace ({args.learning_runs} learning runs; every figure from the demo's own "
             f"subscriptions to tendon_command and the true tip)\n"
             + clock_goals.goals_table(results, args.learning_runs, contacts))
    (where / "goals.md").write_text(table + "\n")
    return {"table": table, "plots": summary["plots"], "summary": summary}


def use_own_domain() -> None:
    """This graph on a domain claimed for it on this host unless one is set (two graphs on one domain
    would answer each other's goals); discovery as the user set it."""
    claim_own_domain()
    step(f"ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}: {watch_hint()}")


def summary_table(metrics: dict) -> str:
    L = metrics["arm_length_m"]
    rows = ["| run | max error x/y/z [% L] (load runs: from 10 points after it is put on) | RMSE x/y/z [mm] | "
            "paper max [% L] |", "|---|---|---|---|"]
    paper = {"circle_open_loop": PAPER["circle_max_pct_L"], "circle_closed_loop": "(open loop only)",
             "obstacle": "-", "load_uncompensated": "-", "load_paper_offset": PAPER["load_max_pct_L"],
             "load_compensated": PAPER["load_max_pct_L"]}
    for name, run in metrics["runs"].items():
        values = run.get("max_pct_L_after_compensation", run["max_pct_L"])
        ref = paper.get(name, "-")
        ref = " / ".join(f"{v:.2f}" for v in ref) if isinstance(ref, list) else ref
        rows.append(f"| {name} | {' / '.join(f'{v:.3f}' for v in values)} | "
                    f"{' / '.join(f'{v * 1000:.3f}' for v in run['rmse_m'])} | {ref} |")
    lines = ["", f"contarm demo, {metrics['config']} (L = {L * 1000:.0f} mm), circle radius "
             f"{metrics['cases']['circle']['radius'] * 1000:.0f} mm, 100 points", *rows]
    plan = metrics.get("obstacle_plan")
    if plan:
        lines.append(f"obstacle case: control point {plan['control_points_mm']} mm (paper (42, 72, 500) mm), "
                     f"least clearance {plan['min_clearance_mm']:.2f} mm")
    load = metrics["runs"].get("load_compensated")
    if load:
        lines.append(f"10 g load at point {load['load_on_at_point']}: detected after {load['detected_after_samples']} samples; "
                     f"max error after compensation (from 10 points after) "
                     f"{' / '.join(f'{v:.2f}' for v in load['max_pct_L_after_compensation'])} % L")
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    # Ctrl-C: stop the graph through the finally blocks, then exit 130
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        return run_demo(args)
    except KeyboardInterrupt:
        print("demo: interrupted; the graph was stopped", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
