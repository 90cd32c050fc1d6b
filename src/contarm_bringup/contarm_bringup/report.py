"""`make report`: the paper's results reproduced end to end through the ROS 2 graph, beside its numbers.

    report [--steps data,models,...] [--out runs/report-<timestamp>] [--fast] [--config roboarm]

Steps (each can run alone; one that needs another's result runs that one first;
a failed step is reported and the rest still run):

  data         the paper's protocol through the graph: excitation_node -> cosserat_node (lockstep),
               recorded by recorder_node; the bag is the dataset (checked against `datagen`)
  models       forward (model selection grid) and inverse NARX models from that bag (Table II, Fig. 14/15)
  disturbance  the forward model under 11 % random input disturbance (Table V)
  scalability  one, two and three sections, same protocol and recipe (Table VI)
  tracking     planner_node: a circle open and closed loop (Table III, Fig. 16), the obstacle case (Fig. 17)
  load         a 10 g tip mass mid-circle: uncompensated, the paper's dT, re-planned (Fig. 21); contact
               with a rigid obstacle put on the circle (cosserat_node `obstacle`, a sticking contact)
  vision       the circle with ee_position from stereo_node on the simulator's camera images, the
               rig calibrated from rendered checkerboards first
  hardware     the circle through roboarm_node against `emulate` on a pty, the simulated rod driven
               by the load cells' tensions (cosserat_node tension_source:=measured)
  twin         the paper's identification on the dynamic twin (roboarm_twin: rod dynamics, tendon
               friction, servo dynamics; cosserat_node dynamics:=true, lockstep): data through the graph,
               a forward model with output feedback, beside the paper's RoboArm (its circle: the clock step)
  clock        issue 17's goals in clock pace (contarm_bringup.clock_goals, as `make demo`): every arm on
               its clock, the planner in clock pace, judged by the report's own subscriptions: the
               circle open loop and learned, the 10 g load and the contact on the twin (its models from
               the twin step), the hardware path and vision in the loop; error over time per axis with
               the events marked (--fast: the twin only, 2 learning runs, no load)

Writes runs/report-<timestamp>/: report.md and report.html (one table per paper table: ours, the
paper's, the ratio), figures/*.png, metrics.json (every number), logs/ and the bags. --fast runs
small data and small models (the test of this command); its numbers mean nothing.
"""
from __future__ import annotations

import html
import io
import json
import math
import os
import platform
import re
import shlex
import signal
import sys
import time
import traceback
from dataclasses import dataclass, field, replace
from datetime import datetime
from pathlib import Path

import numpy as np
from contarm_common.arm import load_config
from contarm_common.cli import OneLineParser
from contarm_common.executables import find_executable, run_in_process
from contarm_common.servo import servo_input_operators
from contarm_planner.cases import PAPER, circle_case, obstacle_case

from contarm_bringup import clock_goals, demo
from contarm_bringup.clock_goals import HARDWARE_SIM, HARDWARE_SIM_REMAPS
from contarm_bringup.graph import ProcessGroup, ros_args
from contarm_bringup.recipes import TrainingRecipe

STEPS = ("data", "models", "disturbance", "scalability", "tracking", "load", "vision", "hardware", "twin", "clock")
SEED = 1
SAMPLE_TIME = 0.03   # [s] the paper's protocol
# [s] wall-clock time between the excitation's commands into a lockstep simulator, which answers each
# with the next sample whatever the wall clock (the samples stay SAMPLE_TIME apart): the quasi-static
# rod solves in about 1 ms, the dynamic twin's 6 sub-steps take about 7 ms (datagen --dynamics: 152/s)
LOCKSTEP_PERIOD = {"quasi-static": 0.01, "dynamic": 0.015}
# the paper's numbers (paper-notes.md), [x, y, z] unless said
PAPER_TABLES = {
    "fk_max_pct_L": [0.67, 0.30, 0.88],
    "fk_rmse_mm": [1.48, 1.54, 2.30],
    "fk_mae_mm": [5.4, 4.1, 3.0],          # as printed (above the RMSE: one of the two is mislabelled)
    "ik_max_N": {"s2_t1": 0.012, "s2_t2": 0.018, "s2_t3": 0.004},   # RoboArm tendons 2, 4, 6
    "circle_max_pct_L": PAPER["circle_max_pct_L"],
    "circle_mae_pct_L": PAPER["circle_mae_pct_L"],
    "disturbance_max_pct_L": [3.55, 2.19, 1.69],
    "mae_1section_pct_L": [0.33, 0.15, 0.28],
    "mae_3section_pct_L": [2.50, 2.40, 1.78],
    "load_max_pct_L": PAPER["load_max_pct_L"],
    "roboarm_circle_max_pct_L": [8.3, 7.1, 1.5],
    "roboarm_fd_max_pct_L": [3.72, 3.55, 3.04],
    "obstacle_control_point_mm": PAPER["obstacle_control_point_mm"],
}
AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Profile:
    samples: int
    forward: TrainingRecipe
    grid: list           # `contarm train --grid` entries (KEY=V1,V2) over the forward recipe
    inverse: TrainingRecipe
    scalability_samples: int
    circle_points: int
    obstacle_points: int
    demo_samples: int
    demo_train: TrainingRecipe = demo.TRAINING
    hardware_samples: int = 6000
    twin_samples: int = 6000
    # the twin's forward model: output feedback, trained on its free run (contarm train's default for nb > 0)
    twin_forward: TrainingRecipe = TrainingRecipe(na=2, nb=2, hidden=(20,), max_fail=10, weight_decay=1e-3)
    twin_circle_radius: float = demo.CIRCLE_RADIUS   # [m]; --fast: smaller, inside its few samples' workspace
    # a model identified on disturbed inputs: more input lags to average the noise out
    disturbance: TrainingRecipe = TrainingRecipe(na=6, nb=0, hidden=(20,), per_output=True, max_fail=25,
                                                 weight_decay=1e-3)
    # the clock step: which graphs, how many learning runs, with the 10 g load (twin, vision: clock_goals.GOALS)
    # and the contact run (twin), as make demo
    clock_graphs: tuple = ("twin", "hardware", "vision")
    clock_learning_runs: int = clock_goals.LEARNING_RUNS
    clock_load: bool = True
    # planner parameters of the clock step beside clock_goals' (--fast: its models' loose ik_tolerance, and
    # a fixed 1 s rest between learning runs instead of waiting for a still tip)
    clock_planner: tuple = ()


FULL = Profile(
    samples=6000,
    forward=TrainingRecipe(na=2, nb=0, per_output=True, max_fail=25, weight_decay=1e-3),
    grid=["hidden=20,40"],
    # past tensions as regressors (paper Sec. 3.1, T(k) = f'(X.., T(k-1..k-na)): the paper's na is the
    # inverse model's --nb, the lags of its output), predicted as each
    # section's moment and distributed with least total tension (no kink for the network to place)
    inverse=TrainingRecipe(na=2, nb=3, hidden=(30,), activation="relu", per_output=True, restarts=2, max_fail=25,
                           weight_decay=1e-5, output_space="moments"),
    scalability_samples=6000, circle_points=100, obstacle_points=100, demo_samples=6000)
FAST = Profile(
    samples=300, forward=TrainingRecipe(na=2, nb=0, max_fail=4, epochs=40), grid=["hidden=4,6"],
    inverse=TrainingRecipe(na=2, nb=1, hidden=(4,), max_fail=4, epochs=40, output_space="moments"),
    scalability_samples=300, circle_points=50, obstacle_points=30, demo_samples=3000,
    demo_train=TrainingRecipe(na=2, nb=0, hidden=(8,), max_fail=6, epochs=60),
    hardware_samples=200, disturbance=TrainingRecipe(na=3, nb=0, hidden=(4,), max_fail=4, epochs=40),
    twin_samples=450, twin_forward=TrainingRecipe(na=2, nb=1, hidden=(4,), max_fail=4, epochs=40),
    twin_circle_radius=0.05,
    clock_graphs=("twin",), clock_learning_runs=2, clock_load=False,
    clock_planner=(("ik_tolerance", 0.1), ("learning_rest", 1.0), ("learning_still", 0.0)))


class StepFailed(RuntimeError):
    """A step that could not finish; the report notes it and goes on with the others."""


def say(text: str) -> None:
    print(f"[report {time.strftime('%H:%M:%S')}] {text}", flush=True)


def finite(values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in np.ravel(values))


@dataclass
class Table:
    title: str
    columns: list
    rows: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def add(self, *cells) -> None:
        self.rows.append(list(cells))

    def to_json(self) -> dict:
        return {"title": self.title, "columns": self.columns, "rows": self.rows, "notes": self.notes}


def fmt(value, digits=3) -> str:
    if value is None:
        return "-"
    if isinstance(value, str):
        return value
    if isinstance(value, (list, tuple)):
        return " / ".join(fmt(v, digits) for v in value)
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}f}" if abs(value) >= 10 ** -digits or value == 0 else f"{value:.2e}"


def ratio(ours, paper):
    """ours / paper per axis (None where the paper has no number)."""
    if paper is None:
        return None
    return [float(o) / float(p) if p else None for o, p in zip(ours, paper)]


class Report:
    def __init__(self, out: Path, profile: Profile, config: str, fast: bool, quiet: bool,
                 models: Path = Path("runs/models")) -> None:
        from contarm_common.arm import load_config, resolve_config_path

        self.out, self.profile, self.fast, self.quiet, self.model_cache = out, profile, fast, quiet, models
        self.config_path = resolve_config_path(config)
        self.config = load_config(self.config_path)
        self.L = self.config.length
        self.figures_dir = out / "figures"
        self.logs_dir = out / "logs"
        for d in (self.figures_dir, self.logs_dir):
            d.mkdir(parents=True, exist_ok=True)
        self.metrics: dict = {"config": self.config.name, "arm_length_m": self.L, "fast": fast, "seed": SEED,
                              "machine": machine(), "steps": {}, "tables": {}, "paper": PAPER_TABLES}
        self.commands: list[dict] = []
        self.tables: dict[str, Table] = {}
        self.figures: list[tuple[str, str]] = []   # (caption, path relative to out)
        self.results: dict = {}
        self.current = ""

    # -- plumbing ---------------------------------------------------------------------------------
    def run(self, package: str, executable: str, *args: str, capture: bool = False) -> str:
        """Run one command line tool of the project; its stdout is returned (capture) or logged. In this
        process (the installed executable's own main: 26 tools in --fast, each another interpreter's 2 s
        of imports otherwise); the commands are logged as a user would type them."""
        shown = f"{executable} " + " ".join(shlex.quote(str(a)) for a in args)
        self.commands.append({"step": self.current, "command": shown})
        log = self.logs_dir / f"{self.current}.log"
        with log.open("a") as handle, open(os.devnull, "w") as devnull:
            handle.write(f"$ {shown}\n")
            handle.flush()
            started = time.monotonic()
            captured = io.StringIO()
            try:
                status = run_in_process(package, executable, args, stdout=captured if capture else handle,
                                        stderr=devnull if self.quiet else None)
            except Exception as error:  # noqa: BLE001 (the tool's failure is the step's, with its traceback)
                handle.write(traceback.format_exc())
                raise StepFailed(f"`{shown}` raised {type(error).__name__}: {error} (log: {log})") from error
            handle.write(f"(exit {status}, {time.monotonic() - started:.1f} s)\n")
        if status != 0:
            raise StepFailed(f"`{shown}` exited with {status} (log: {log})")
        return captured.getvalue() if capture else ""

    def record_graph(self, group: ProcessGroup) -> None:
        """The command line of every node a graph step started (for the report's Commands)."""
        for process in group.processes:
            shown = " ".join([Path(process.command[0]).name, *map(shlex.quote, process.command[1:])])
            self.commands.append({"step": self.current, "command": shown})

    def figure(self, caption: str, path: Path) -> None:
        self.figures.append((caption, str(path.relative_to(self.out))))

    def table(self, key: str, table: Table) -> Table:
        self.tables[key] = table
        return table

    def need(self, name: str):
        if name not in self.results:
            self.step(name)
        if self.results.get(name) is None:
            raise StepFailed(f"needs the {name} step, which failed")
        return self.results[name]

    def step(self, name: str) -> None:
        if name in self.metrics["steps"]:
            return
        outer = self.current
        self.current = name
        say(f"step {name}: started")
        started = time.monotonic()
        entry = {"status": "running"}
        self.metrics["steps"][name] = entry
        try:
            self.results[name] = getattr(self, f"step_{name}")()
            entry["status"] = "ok"
        except Exception as error:  # noqa: BLE001 (any failure of one step is reported; the rest still run)
            self.results[name] = None
            entry["status"] = "failed"
            entry["error"] = str(error)
            (self.logs_dir / f"{name}.traceback").write_text(traceback.format_exc())
            say(f"step {name}: FAILED: {error}")
        entry["wall_s"] = round(time.monotonic() - started, 1)
        say(f"step {name}: {entry['status']} in {entry['wall_s']} s")
        self.current = outer

    def sized_forward(self) -> TrainingRecipe:
        """The forward recipe with the hidden size Table II's grid chooses at most (one size: no grid)."""
        return replace(self.profile.forward, hidden=(6,) if self.fast else (40,))

    def train(self, data, direction: str, out: Path, recipe: TrainingRecipe, grid: list | None = None,
              config=None) -> dict:
        args = ["--data", data, "--direction", direction, "--out", out, *recipe.args(), "--seed", "0"]
        if grid:
            args += ["--grid", *grid]
        if config:
            args += ["--config", config]
        if self.quiet:
            args.append("--quiet")
        started = time.monotonic()
        self.run("contarm_model", "train", *args)
        meta = json.loads((Path(out) / "model.json").read_text())
        return {"dir": str(out), "seconds": round(time.monotonic() - started, 1), "meta": meta}

    def evaluate(self, model: Path, data, *extra, plots: Path | None = None, config=None) -> dict:
        args = ["--model", model, "--data", data, "--json", *extra]
        if plots:
            args += ["--plots", plots]
        if config:
            args += ["--config", config]
        return json.loads(self.run("contarm_model", "evaluate", *args, capture=True))

    def record_excitation(self, group: ProcessGroup, bag: Path, n: int, topics: list, where: str,
                          config_path: Path | None = None, period: float = SAMPLE_TIME) -> None:
        """recorder_node on `topics`, then excitation_node's n samples (the paper's protocol, seed SEED) into
        the arm already running in `group`, one every `period` s of wall clock (below SAMPLE_TIME only for
        a lockstep simulator); returns once the bag is closed."""
        recorder = group.start([find_executable("contarm_bringup", "recorder_node"),
                                *ros_args({"output": str(bag), "topics": topics, "discovery_period": 0.2})],
                               "recorder")
        recorder.wait_for_log("recording", 30)
        # the recorder subscribes a topic once discovery shows it a publisher: the arm's answers too
        # (under load that came 3 s after the commands' and cost the first 39 samples); the
        # commands' publisher is the excitation node, not started yet
        for topic in topics:
            if topic != "/tendon_command":
                recorder.wait_for_log(re.escape(f"recording {topic} ["), 30)
        # min_subscribers: the arm and the recorder matched before the first command, so none is lost
        excitation = group.start([find_executable("contarm_model", "excitation_node"),
                                  *ros_args({"config": str(config_path or self.config_path), "samples": n,
                                             "seed": SEED, "dt": SAMPLE_TIME, "period": period,
                                             "start_delay": 2.0, "min_subscribers": 2})], "excitation")
        pace = "" if period == SAMPLE_TIME else f", sent every {period:g} s (lockstep)"
        say(f"{self.current}: {n} samples at {SAMPLE_TIME:g} s{pace} {where} (about {n * period + 3:.0f} s)")
        t0 = time.monotonic()
        deadline, shown = t0 + n * period * 3 + 60, t0
        while excitation.running:
            if time.monotonic() > deadline:
                raise StepFailed("excitation_node did not finish")
            time.sleep(0.1)   # its end noticed within 0.1 s (the recording stops after it)
            if not self.quiet and time.monotonic() - shown >= 2.0:
                shown = time.monotonic()
                elapsed = shown - t0
                print(f"\r  {self.current}: {min(n, int(max(0.0, elapsed - 2.0) / period))} / {n} samples sent "
                      f"({elapsed:.0f} s)", end="", flush=True)
        if not self.quiet:
            print()
        if excitation.returncode != 0:
            raise StepFailed(f"excitation_node exited with {excitation.returncode}")
        time.sleep(0.5)  # the last answers reach the recorder (the arm answers within a sample)
        recorder.send_signal(signal.SIGINT)
        recorder.wait(30)

    def record_from_simulator(self, graph: str, simulator: dict, bag: Path, n: int, topics: list, where: str,
                              config_path: Path | None = None) -> None:
        """cosserat_node with the `simulator` parameters (lockstep), and record_excitation's n samples into
        it, faster than real time (LOCKSTEP_PERIOD)."""
        assert simulator.get("lockstep"), "faster than real time needs a lockstep simulator"
        period = LOCKSTEP_PERIOD["dynamic" if simulator.get("dynamics") else "quasi-static"]
        group = ProcessGroup(self.logs_dir / graph)
        try:
            # quasi-static unless the step asks for the twin (the paper's protocol is on the static rod)
            sim = group.start([find_executable("contarm_sim", "cosserat_node"),
                               *ros_args({"dynamics": False, **simulator})], "cosserat")
            sim.wait_for_log("simulating", 60)
            self.record_excitation(group, bag, n, topics, where, config_path=config_path, period=period)
        finally:
            self.record_graph(group)
            group.stop_all()

    # -- 1. data through the graph ------------------------------------------------------------------
    def step_data(self) -> dict:
        bag = self.out / "data_bag"
        n = self.profile.samples
        cfg = str(self.config_path)
        self.record_from_simulator("data_graph", {"config": cfg, "lockstep": True, "rate": 1.0 / SAMPLE_TIME}, bag, n,
                                   ["/tendon_command", "/ee_position", "/actuator_state"], "through the graph")
        from contarm_model.data import save_npz
        from contarm_model.datasets import load_dataset

        # lockstep answers carry their command's stamp: paired by stamp, y(k) the state before u(k) acts;
        # the stamps are LOCKSTEP_PERIOD apart, the samples SAMPLE_TIME
        data = load_dataset(str(bag), arm_length=self.L, lockstep=True, dt=SAMPLE_TIME)
        dataset = save_npz(data, self.out / "data_from_bag.npz")
        # the same protocol through `datagen` (no graph): the bag must hold the same arm
        reference = self.out / "datagen_reference.npz"
        self.run("contarm_sim", "datagen", "--config", cfg, "--samples", n, "--seed", SEED, "--out", reference,
                 *(["--quiet"] if self.quiet else []))
        ref = load_dataset(str(reference))
        # the dataset's first command is datagen's sample `first` (the bag's first command has no earlier
        # answer, and one sent before the recorder subscribed would be missing): compare from there
        first = int(np.argmin(np.linalg.norm(ref.u - data.u[0], axis=1)))
        m = min(len(ref) - first, len(data))
        difference = float(np.max(np.abs(ref.y[first:first + m] - data.y[:m]))) if m > 0 else float("nan")
        info = {"bag": str(bag), "dataset": str(dataset), "samples": len(data),
                "dt": data.dt, "first_command": first, "max_difference_to_datagen_m": difference}
        table = self.table("data", Table("Identification data (paper Sec. 2): through the graph",
                                         ["quantity", "ours", "paper"]))
        table.add("commands sent", n, 6000)
        table.add("samples from the bag (90 % train incl. validation / 10 % test)", len(data), 6000)
        table.add("sample time [s]", data.dt, 0.03)
        table.add("largest difference of the recorded positions to `datagen` [mm]", difference * 1000, None)
        self.metrics["data"] = info
        return info

    def dataset(self) -> str:
        return self.need("data")["dataset"]

    # -- 2. models -------------------------------------------------------------------------------------
    def step_models(self) -> dict:
        data, cfg = self.dataset(), str(self.config_path)
        home = self.out / "models"
        forward = self.train(data, "forward", home / "forward", self.profile.forward, self.profile.grid, cfg)
        grid_md = home / "forward" / "grid.md"
        fk = self.evaluate(home / "forward", data, plots=self.figures_dir / "forward", config=cfg)
        inverse = self.train(data, "inverse", home / "inverse", self.profile.inverse, config=cfg)
        ik = self.evaluate(home / "inverse", data, "--forward", home / "forward", plots=self.figures_dir / "inverse",
                           config=cfg)
        for path in sorted((self.figures_dir / "forward").glob("*.png")):
            self.figure(f"Forward model (Fig. 14/15): {path.stem}", path)
        for path in sorted((self.figures_dir / "inverse").glob("*.png")):
            self.figure(f"Inverse model: {path.stem}", path)
        free, one = fk["free_run"], fk["one_step"]
        ours_max = [free[a]["max_pct_L"] for a in AXES]
        ours_rmse = [free[a]["rmse"] * 1000 for a in AXES]
        ours_mae = [free[a]["mae"] * 1000 for a in AXES]
        t = self.table("fk", Table("Table II: forward kinematics on the test block (free run), x / y / z",
                                   ["metric", "ours", "paper", "ours / paper"]))
        t.add("max error [% L]", ours_max, PAPER_TABLES["fk_max_pct_L"], ratio(ours_max, PAPER_TABLES["fk_max_pct_L"]))
        t.add("RMSE [mm]", ours_rmse, PAPER_TABLES["fk_rmse_mm"], ratio(ours_rmse, PAPER_TABLES["fk_rmse_mm"]))
        t.add("MAE [mm] (paper as printed)", ours_mae, PAPER_TABLES["fk_mae_mm"],
              ratio(ours_mae, PAPER_TABLES["fk_mae_mm"]))
        t.add("one-step max error [% L]", [one[a]["max_pct_L"] for a in AXES], None, None)
        spec = forward["meta"]["spec"]
        t.notes.append(f"chosen by validation from the grid {self.profile.grid} on {self.profile.forward}; "
                       f"{spec}; trained in {forward['seconds']} s (wall, incl. the grid)")
        if grid_md.exists():
            self.metrics["model_selection_markdown"] = grid_md.read_text()
        names = list(ik["one_step"].keys())
        t2 = self.table("ik", Table("Inverse model: max tension error on the test block [N]",
                                    ["tendon", "one step", "free run", "paper", "one step / paper"]))
        for name in names:
            paper = PAPER_TABLES["ik_max_N"].get(name)
            one_max, free_max = ik["one_step"][name]["max"], ik["free_run"][name]["max"]
            t2.add(name, one_max, free_max, paper, one_max / paper if paper else None)
        check = ik.get("forward_check", {})
        if check:
            t2.notes.append("forward model's position for the inverse model's tensions (free run), max error "
                            + fmt([check[a]["max"] * 1000 for a in AXES if a in check]) + " mm")
        t2.notes.append("paper: tendons 2, 4, 6 of RoboArm (section 2 here); one step = series-parallel, past "
                        "tensions measured. Six tensions for a 3-D position are not unique, so the free run drifts "
                        "along the redundant direction; the IK service refines through the forward model instead.")
        info = {"forward": str(home / "forward"), "inverse": str(home / "inverse"), "fk": fk, "ik": ik,
                "train_seconds": {"forward": forward["seconds"], "inverse": inverse["seconds"]}}
        self.metrics["models"] = info
        return info

    # -- 3. disturbance ------------------------------------------------------------------------------------
    def step_disturbance(self) -> dict:
        models = self.need("models")
        data, cfg = self.dataset(), str(self.config_path)
        disturbed = ["--input-disturbance", "0.11", "--disturbance-seed", str(SEED)]
        metrics = self.evaluate(Path(models["forward"]), data, *disturbed, plots=self.figures_dir / "disturbance",
                                config=cfg)
        for path in sorted((self.figures_dir / "disturbance").glob("*.png")):
            self.figure(f"Forward model with 11 % input disturbance: {path.stem}", path)
        # a model identified on disturbed inputs (another noise draw), with more input lags to average it out
        robust = self.train(data, "forward", self.out / "models" / "forward-disturbed",
                            replace(self.profile.disturbance, input_disturbance=0.11, disturbance_seed=0))
        robust_metrics = self.evaluate(Path(robust["dir"]), data, *disturbed, config=cfg)
        t = self.table("disturbance", Table("Table V: forward model with 11 % random input disturbance (free run on "
                                            "the test block), x / y / z", ["model", "max error [% L]", "RMSE [mm]",
                                                                          "paper max [% L]", "max ours / paper"]))
        for label, m in (("trained on clean data (Table II's)", metrics),
                         (f"trained on disturbed inputs ({self.profile.disturbance})", robust_metrics)):
            ours = [m["free_run"][a]["max_pct_L"] for a in AXES]
            t.add(label, ours, [m["free_run"][a]["rmse"] * 1000 for a in AXES], PAPER_TABLES["disturbance_max_pct_L"],
                  ratio(ours, PAPER_TABLES["disturbance_max_pct_L"]))
        t.notes.append("uniform noise of +-11 % of each tendon's amplitude on the inputs the model sees (seed 1 on "
                       "the test block); the positions are the arm's for the undisturbed inputs, so the error is "
                       "mostly the arm's own response to a disturbance the model cannot see")
        info = {"clean_model": metrics, "disturbed_model": robust_metrics}
        self.metrics["disturbance"] = info
        return info

    # -- 4. scalability --------------------------------------------------------------------------------------
    def step_scalability(self) -> dict:
        out = {}
        t = self.table("scalability", Table("Table VI: one, two and three sections (free-run MAE on the test "
                                            "block, x / y / z)", ["arm", "MAE [% L]", "max [% L]", "paper MAE [% L]",
                                                                   "MAE ours / paper"]))
        for name, paper in (("roboarm_1section", PAPER_TABLES["mae_1section_pct_L"]), ("roboarm", None),
                            ("roboarm_3section", PAPER_TABLES["mae_3section_pct_L"])):
            data = self.out / "scalability" / f"{name}.npz"
            data.parent.mkdir(exist_ok=True)
            self.run("contarm_sim", "datagen", "--config", name, "--samples", self.profile.scalability_samples,
                     "--seed", SEED, "--out", data, *(["--quiet"] if self.quiet else []))
            model = self.train(data, "forward", self.out / "scalability" / f"{name}-forward",
                               self.sized_forward())
            metrics = self.evaluate(Path(model["dir"]), data)
            mae = [metrics["free_run"][a]["mae_pct_L"] for a in AXES]
            mx = [metrics["free_run"][a]["max_pct_L"] for a in AXES]
            t.add(name, mae, mx, paper, ratio(mae, paper))
            out[name] = {"free_run": metrics["free_run"], "train_seconds": model["seconds"]}
        t.notes.append("datagen, same excitation and seed, same recipe (hidden 40); the paper's two-section MAE is "
                       "Table II's")
        self.metrics["scalability"] = out
        return out

    # -- 5./6. tracking graphs -------------------------------------------------------------------------------
    def tracking_models(self) -> Path:
        """The planner's models: demo's recipe (identified at amplitude 0.5, cached under runs/models)."""
        if "tracking_models" not in self.results:
            self.commands.append({"step": self.current, "command": "datagen " + " ".join(demo.DATA.args()) +
                                  f"; train {self.profile.demo_train} (forward and inverse)"})
            self.results["tracking_models"] = demo.ensure_models(
                self.config_path, self.config.name, self.model_cache, self.profile.demo_samples, self.quiet,
                self.profile.demo_train)
        return self.results["tracking_models"]

    def cases(self, models: Path) -> dict:
        meta = json.loads((models / "forward" / "model.json").read_text())
        workspace = np.asarray(meta["workspace_points"], float).reshape(-1, 3)
        circle = circle_case(workspace, demo.CIRCLE_RADIUS)
        circle["num_points"] = self.profile.circle_points
        obstacle = obstacle_case(workspace)
        obstacle["num_points"] = self.profile.obstacle_points
        return {"circle": circle, "obstacle": obstacle}

    def graph_session(self, name: str, body, *, cosserat=None, cosserat_remaps=None, planner=None, extra=None,
                      models: Path | None = None, config_path: Path | None = None):
        """Start the tracking graph (plus `extra(group)` nodes), run body(runs, cases), stop it all; the
        demo's models and the report's arm unless given."""
        models = models or self.tracking_models()
        cases = self.cases(self.tracking_models())   # every step tracks the same paths
        group = ProcessGroup(self.logs_dir / f"{name}_graph")
        client = None
        sub = {"cases": cases, "runs": {}}
        try:
            if extra:
                extra(group)
            demo.start_graph(group, config_path or self.config_path, models, self.out / name, cosserat=cosserat,
                             cosserat_remaps=cosserat_remaps, planner=planner, record=False)
            client = demo.Commander()
            client.wait_until_ready()
            runs = demo.Runs(client, sub, self.L)
            body(runs, cases)
            sub["snapshots"] = runs.snapshots
            sub["events"] = [{"kind": int(e.kind), "source": e.source, "message": e.message} for e in client.events]
        except (RuntimeError, TimeoutError) as error:
            (self.logs_dir / f"{name}_graph.log").write_text(group.logs())
            raise StepFailed(f"{error}") from None
        finally:
            if client is not None:
                client.close()
            self.record_graph(group)
            group.stop_all()
        from contarm_planner.plots import demo_plots

        for path in demo_plots(sub, self.figures_dir):
            self.figure(f"{name}: {path.stem}", path)
        return sub

    def step_tracking(self) -> dict:
        def body(runs, cases):
            runs.tracked("circle_open_loop", demo.circle_goal(cases["circle"]))
            runs.tracked("circle_closed_loop", demo.circle_goal(cases["circle"], closed_loop=True))
            runs.obstacle(cases["obstacle"])

        sub = self.graph_session("tracking", body)
        open_, closed = sub["runs"]["circle_open_loop"], sub["runs"]["circle_closed_loop"]
        t = self.table("circle", Table(f"Table III: circle r = {demo.CIRCLE_RADIUS * 1000:.0f} mm, "
                                       f"{self.profile.circle_points} points, x / y / z [% L]",
                                       ["run", "max error", "MAE", "paper max (open loop)", "paper MAE",
                                        "max ours / paper"]))
        for label, run in (("open loop", open_), ("closed loop", closed)):
            t.add(label, run["max_pct_L"], run["mae_pct_L"], PAPER_TABLES["circle_max_pct_L"],
                  PAPER_TABLES["circle_mae_pct_L"], ratio(run["max_pct_L"], PAPER_TABLES["circle_max_pct_L"]))
        t.notes.append("the paper's circle (r = 300 mm) lies beyond this 590 mm arm's reach on its shell; "
                       "centre and height from the model's training positions")
        ob = sub["runs"]["obstacle"]
        plan = sub["obstacle_plan"]
        t3 = self.table("obstacle", Table("Fig. 17: the obstacle case (paper x-y, lifted onto the arm's shell)",
                                          ["quantity", "ours", "paper"]))
        t3.add("control point [mm]", plan["control_points_mm"][0] if plan["control_points_mm"] else None,
               PAPER_TABLES["obstacle_control_point_mm"])
        t3.add("least clearance to the safety zone [mm]", plan["min_clearance_mm"], None)
        t3.add("tracking max error [% L]", ob["max_pct_L"], None)
        t3.add("tracking RMSE [mm]", [v * 1000 for v in ob["rmse_m"]], None)
        self.metrics["tracking"] = without_snapshots(sub)
        return sub

    def step_load(self) -> dict:
        def body(runs, cases):
            circle = cases["circle"]
            runs.load("load_uncompensated", circle, False)
            runs.load("load_paper_offset", circle, True, "offset")
            runs.load("load_compensated", circle, True, "replan")
            runs.metrics["contact"] = self.contact_run(runs, circle)

        sub = self.graph_session("load", body)
        t = self.table("load", Table("Fig. 21: 10 g carried from mid-circle, max error from 10 points after it is "
                                     "put on, x / y / z [% L]",
                                     ["run", "max error", "detected after [samples]", "paper", "ours / paper"]))
        for label, key in (("uncompensated", "load_uncompensated"), ("paper's dT (computed once)",
                                                                     "load_paper_offset"),
                           ("contarm: re-planned", "load_compensated")):
            run = sub["runs"][key]
            paper = PAPER_TABLES["load_max_pct_L"] if key != "load_uncompensated" else None
            t.add(label, run["max_pct_L_after_compensation"], run["detected_after_samples"], paper,
                  ratio(run["max_pct_L_after_compensation"], paper))
        contact = sub["contact"]
        t2 = self.table("contact", Table("Contact with a rigid obstacle (sphere on the circle, sticking contact)",
                                         ["quantity", "ours", "paper"]))
        t2.add("tip first held by the obstacle at point", contact["onset_point"], None)
        t2.add("contact detected at point", contact["detected_point"], None)
        t2.add("samples from contact to detection", contact["samples_to_detection"], None)
        t2.add("tip motion after detection [mm]", contact["motion_after_detection_mm"], None)
        t2.notes.append("the paper detects contact (inputs change, dX ~ 0) but gives no figure")
        self.metrics["load"] = without_snapshots(sub)
        return sub

    def contact_run(self, runs, circle) -> dict:
        """The circle with a rigid sphere on it: the tip sticks, the planner must see it and stop pushing."""
        from contarm_planner.geometry import circle as circle_points

        points = circle_points(circle["center"], circle["radius"], (0.0, 0.0, 1.0), circle["num_points"])
        centre, radius = clock_goals.sphere_on_path(points, circle["num_points"] // 2)
        runs.client.set_parameter("cosserat", "obstacle", [*map(float, centre), radius])
        runs.client.set_load_compensation("replan")
        try:
            summary = runs.tracked("contact", demo.circle_goal(circle, compensate_load=True), require_success=False)
        finally:
            runs.client.set_parameter("cosserat", "obstacle", [0.0, 0.0, 0.0, 0.0])
        measured = np.array(summary["measured"])
        depth = np.linalg.norm(measured - centre, axis=1) - radius
        held = [k for k in range(len(depth)) if np.isfinite(depth[k]) and depth[k] < 1e-4]
        detected = re.search(r"contact detected at point (\d+)", summary["message"])
        onset = held[0] if held else None
        k_det = int(detected.group(1)) if detected else None
        rows = [k for k in range(len(measured)) if np.all(np.isfinite(measured[k]))]
        last = rows[-1] if rows else None
        motion = (float(np.linalg.norm(measured[last] - measured[k_det])) * 1000
                  if k_det is not None and last is not None else None)
        return {"sphere_center_m": centre.tolist(), "sphere_radius_m": radius, "onset_point": onset,
                "detected_point": k_det, "message": summary["message"],
                "samples_to_detection": (k_det - onset + 1) if onset is not None and k_det is not None else None,
                "motion_after_detection_mm": motion}

    # -- 7. vision in the loop --------------------------------------------------------------------------------
    def step_vision(self) -> dict:
        calibration = clock_goals.calibrate_rig(self.run, self.out / "vision", boards=12 if self.fast else 20,
                                                seed=SEED)
        truth: dict = {}   # stamp -> the simulator's true tip
        seen: dict = {}    # stereo position -> its stamp (the same as the image's and the truth's)

        def extra(group):
            group.start([find_executable("contarm_vision", "stereo_node"),
                         *ros_args({"calibration": str(calibration)})], "stereo")

        def body(runs, cases):
            from geometry_msgs.msg import PointStamped
            from rclpy.qos import QoSProfile, ReliabilityPolicy

            deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
            stamp = lambda m: (m.header.stamp.sec, m.header.stamp.nanosec)  # noqa: E731
            runs.client.node.create_subscription(
                PointStamped, "ee_position_truth",
                lambda m: truth.__setitem__(stamp(m), [m.point.x, m.point.y, m.point.z]), deep)
            runs.client.node.create_subscription(
                PointStamped, "ee_position", lambda m: seen.__setitem__((m.point.x, m.point.y, m.point.z), stamp(m)),
                deep)
            runs.tracked("vision_circle_open_loop", demo.circle_goal(cases["circle"]))

        saved = clock_goals.use_large_image_profile()   # no lost frame (each held the lockstep loop)
        try:
            sub = self.graph_session("vision", body, cosserat={"cameras": "default"},
                                     cosserat_remaps={"ee_position": "ee_position_truth"}, extra=extra)
        finally:
            clock_goals.restore_environment(saved)
        run = sub["runs"]["vision_circle_open_loop"]
        planned, measured = np.array(run["planned"]), np.array(run["measured"])
        # each point's true tip: the simulator's sample with the stamp of the stereo position the planner took
        true_points = np.array([truth.get(seen.get(tuple(m)), [np.nan] * 3) for m in measured])
        t = self.table("vision", Table("Vision in the loop: the circle with ee_position from stereo_node, "
                                       "x / y / z", ["quantity", "ours", "paper (RoboArm circle max)"]))
        t.add("max error seen by the cameras [% L]", run["max_pct_L"], PAPER_TABLES["roboarm_circle_max_pct_L"])
        out = {"run": run, "calibration": str(calibration), "points_with_truth":
               int(np.sum(np.all(np.isfinite(true_points), axis=1)))}
        if out["points_with_truth"] == 0:
            raise StepFailed("no stereo position could be matched to the simulator's truth by stamp")
        true_error = 100 * np.nanmax(np.abs(true_points - planned), axis=0) / self.L
        vision_error = np.sqrt(np.nanmean((measured - true_points) ** 2, axis=0)) * 1000
        t.add("max error of the true tip [% L]", true_error.tolist(), None)
        t.add("stereo minus true tip, RMS [mm]", vision_error.tolist(), None)
        t.add("points matched to the truth", out["points_with_truth"], None)
        out.update(true_max_pct_L=true_error.tolist(), vision_rms_mm=vision_error.tolist())
        t.notes.append("rig calibrated from 20 rendered checkerboard pairs and registered to the base on "
                       "calibration LEDs (calibrate stereo / base); images mono8 rendered by cosserat_node")
        self.metrics["vision"] = out
        return out

    # -- 8. hardware path ----------------------------------------------------------------------------------------
    def hardware_graph(self, group: ProcessGroup, planner: bool) -> None:
        """emulate on a pty, roboarm_node on it, cosserat_node following the load cells' tensions."""
        cfg = str(self.config_path)
        clock_goals.hardware_graph(group, self.config_path)
        if not planner:  # graph_session starts its own cosserat_node
            group.start([find_executable("contarm_sim", "cosserat_node"),
                         *ros_args({"config": cfg, **HARDWARE_SIM}, HARDWARE_SIM_REMAPS)],
                        "cosserat").wait_for_log("simulating", 30)  # publishing before the recorder starts

    def step_hardware(self) -> dict:
        planner = {**demo.PLANNER_PARAMS, "pace": "clock"}
        sub = self.graph_session("hardware", lambda runs, cases: runs.tracked(
            "hardware_circle_open_loop", demo.circle_goal(cases["circle"])),
            extra=lambda group: self.hardware_graph(group, planner=True), planner=planner,
            cosserat=HARDWARE_SIM, cosserat_remaps=HARDWARE_SIM_REMAPS)
        run = sub["runs"]["hardware_circle_open_loop"]
        # on a graph of its own: on the circle's, roboarm_node's watchdog relaxed the arm to home during
        # the excitation's start (no command for 5 s after the circle) and ee_position missed 6 samples
        identification = self.hardware_identification()
        t = self.table("hardware", Table("Hardware path: through roboarm_node and the emulator, x / y / z [% L]",
                                         ["quantity", "ours (emulator)", "paper (RoboArm, the real arm)"]))
        t.add("circle, max error", run["max_pct_L"], PAPER_TABLES["roboarm_circle_max_pct_L"])
        t.add("circle, MAE", run["mae_pct_L"], None)
        t.add("forward model identified through this path, free-run max error", identification["max_pct_L"],
              PAPER_TABLES["roboarm_fd_max_pct_L"])
        t.notes.append("planner_node (clock pace, 30 ms) -> tendon_command -> roboarm_node (tension loop on the "
                       "load cells, 100 Hz, 1 Mbaud) -> Dynamixel packets on a pty -> emulate (servos, tendon springs) "
                       "-> load-cell tensions -> actuator_state -> cosserat_node (tension_source measured) -> "
                       "ee_position; "
                       "the identification sends the data step's excitation through the same path, recorded, in real "
                       "time")
        t.notes.append("not measured: the paper's inverse dynamics on RoboArm in motor positions (50 units): the "
                       "emulator's servos follow their goals exactly, so that error would say nothing")
        self.metrics["hardware"] = {"run": run, "identification": identification}
        return run

    def hardware_identification(self) -> dict:
        """The paper's protocol through the hardware graph, recorded, then a forward model from it."""
        bag = self.out / "hardware_bag"
        n = self.profile.hardware_samples
        group = ProcessGroup(self.logs_dir / "hardware_identification")
        try:
            self.hardware_graph(group, planner=False)
            self.record_excitation(group, bag, n, ["/tendon_command", "/ee_position"],
                                   "through roboarm_node and the emulator")
        finally:
            self.record_graph(group)
            group.stop_all()
        from contarm_model.data import save_npz
        from contarm_model.datasets import load_dataset

        # ee_position comes at roboarm_node's 100 Hz: on the 0.03 s sample clock of the commands, from the
        # first command to the last (the excitation's closing pretension), not the hold recorded after it
        data = load_dataset(str(bag), arm_length=self.L, dt=0.03)
        data = data.slice(0, min(len(data), n + 1))
        dataset = save_npz(data, self.out / "hardware_data.npz")
        model = self.train(dataset, "forward", self.out / "models" / "hardware-forward",
                           self.sized_forward())
        metrics = self.evaluate(Path(model["dir"]), dataset, plots=self.figures_dir / "hardware_forward")
        for path in sorted((self.figures_dir / "hardware_forward").glob("*.png")):
            self.figure(f"Forward model identified through the hardware path: {path.stem}", path)
        return {"samples": len(data), "free_run": metrics["free_run"],
                "max_pct_L": [metrics["free_run"][a]["max_pct_L"] for a in AXES]}

    # -- 9. the dynamic twin -------------------------------------------------------------------------------------
    def twin_config(self) -> Path:
        """The report's arm as a twin: its own file if that has servo dynamics, roboarm_twin for roboarm,
        else the report's arm with the dynamic rod and its first-order lag."""
        from contarm_common.arm import resolve_config_path

        if self.config.actuation.servo is None and self.config.name == "roboarm":
            return resolve_config_path("roboarm_twin")
        return self.config_path

    def step_twin(self) -> dict:
        twin = self.twin_config()
        n = self.profile.twin_samples
        bag = self.out / "twin_bag"
        self.record_from_simulator("twin_data_graph", {"config": str(twin), "lockstep": True, "dynamics": True,
                                                       "rate": 1.0 / 0.03}, bag, n,
                                   ["/tendon_command", "/ee_position"], "through the dynamic twin", config_path=twin)
        from contarm_model.data import save_npz
        from contarm_model.datasets import load_dataset

        data = load_dataset(str(bag), arm_length=self.L, lockstep=True, dt=SAMPLE_TIME)
        dataset = save_npz(data, self.out / "twin_data.npz")
        # the planner's models (the demo's recipe: no output feedback, so its IK inverts a static map) and
        # the identification figure's model with output feedback, trained on its free run
        models = self.out / "models" / "twin"
        planner_forward = self.train(dataset, "forward", models / "forward", self.profile.demo_train, config=str(twin))
        self.train(dataset, "inverse", models / "inverse", self.profile.demo_train, config=str(twin))
        recipe = self.profile.twin_forward
        twin_config = load_config(twin)
        if twin_config.actuation.servo is not None and recipe.input_play is None and recipe.input_dead_band is None:
            # the servos' margin and backlash as the inputs' dead band and play (README, Identification)
            dead_band, play = servo_input_operators(twin_config)
            recipe = replace(recipe, input_dead_band=dead_band, input_play=play)
        forward = self.train(dataset, "forward", self.out / "models" / "twin-feedback", recipe, config=str(twin))
        fd = forward["meta"]["metrics"]["test"]   # train's own evaluation of the test block
        if not self.fast:   # the plots (--fast: the tables only, the test's time)
            self.evaluate(self.out / "models" / "twin-feedback", dataset, plots=self.figures_dir / "twin_forward",
                          config=str(twin))
            for path in sorted((self.figures_dir / "twin_forward").glob("*.png")):
                self.figure(f"Forward model of the dynamic twin (output feedback): {path.stem}", path)
        fd_max = [fd["free_run"][a]["max_pct_L"] for a in AXES]
        training = forward["meta"]["training"]
        t = self.table("twin", Table(f"The dynamic twin ({Path(twin).stem}: rod dynamics, tendon friction, servo "
                                     "dynamics), x / y / z [% L]",
                                     ["quantity", "ours (twin)", "paper (RoboArm, the real arm)", "ours / paper"]))
        fd_static_max = [planner_forward["meta"]["metrics"]["test"]["free_run"][a]["max_pct_L"] for a in AXES]
        t.add("forward model with output feedback, free-run max error (test block)", fd_max,
              PAPER_TABLES["roboarm_fd_max_pct_L"], ratio(fd_max, PAPER_TABLES["roboarm_fd_max_pct_L"]))
        t.add("forward model without output feedback (the planner's), free-run max error", fd_static_max,
              PAPER_TABLES["roboarm_fd_max_pct_L"], ratio(fd_static_max, PAPER_TABLES["roboarm_fd_max_pct_L"]))
        t.notes.append(f"data: excitation_node -> cosserat_node (dynamics:=true, lockstep) -> recorder_node, {n} "
                       f"samples; forward model {forward['meta']['spec']['na']} input / "
                       f"{forward['meta']['spec']['nb']} output lags, trained {training.get('training')} "
                       f"({training.get('simulation_epochs', 0)} simulation-error epochs)")
        t.notes.append("the twin's damping, friction and servo values are assumed (roboarm_twin.yaml says which); "
                       "the paper's figures are the physical arm's; the circle on the twin (open loop and closed, "
                       "in clock pace as the arm runs): the clock step's table")
        out = {"config": str(twin), "samples": len(data), "fd_max_pct_L": fd_max,
               "fd_without_feedback_max_pct_L": fd_static_max, "forward_training": training}
        self.metrics["twin"] = out
        return {**out, "models": models}

    # -- 10. clock pace --------------------------------------------------------------------------------------------
    def step_clock(self) -> dict:
        """issue 17's goals table in clock pace (clock_goals.run_graph per graph, as the demo's)."""
        graphs = self.profile.clock_graphs
        runs = self.profile.clock_learning_runs
        where = self.out / "clock"
        where.mkdir(parents=True, exist_ok=True)
        twin = self.need("twin") if {"twin", "vision"} & set(graphs) else None
        calibration = None
        results, contacts = {}, {}
        for which in graphs:
            if which == "hardware":
                config_path, models = self.config_path, self.tracking_models()
                radius = demo.CIRCLE_RADIUS
            else:
                config_path, models = Path(twin["config"]), twin["models"]
                radius = self.profile.twin_circle_radius
            meta = json.loads((models / "forward" / "model.json").read_text())
            case = dict(circle_case(np.asarray(meta["workspace_points"], float).reshape(-1, 3), radius),
                        num_points=self.profile.circle_points)
            if which == "vision" and calibration is None:
                calibration = self.out / "vision" / "stereo.yaml"   # the vision step's rig, when it ran
                if not calibration.exists():
                    calibration = clock_goals.calibrate_rig(self.run, where / "rig", boards=12 if self.fast else 20,
                                                            seed=SEED)
            say(f"clock: the {clock_goals.TITLES[which]} graph ({runs} learning runs)")
            self.commands.append({"step": self.current, "command": f"clock_goals.run_graph({which!r}, learning_runs="
                                  f"{runs}, load={self.profile.clock_load})"})
            try:
                graph = clock_goals.run_graph(which, where, config_path, models, case, self.L, learning_runs=runs,
                                              calibration=calibration, planner=dict(self.profile.clock_planner),
                                              load=None if self.profile.clock_load else False,   # None: per graph
                                              contact=None if self.profile.clock_load else False)
            except (RuntimeError, TimeoutError) as error:
                raise StepFailed(f"{which}: {error}") from None
            results[which], contacts[which] = graph.runs, graph.contact_result
        summary = clock_goals.write(results, where, runs, self.L, contacts)
        (where / "goals.md").write_text(clock_goals.goals_table(results, runs, contacts,
                                                                radius=self.profile.twin_circle_radius) + "\n")
        for path in summary["plots"]:
            self.figure(f"clock pace, {Path(path).stem}: error over time per axis (own measurement), the load's "
                        f"put-on and detection marked where it ran", Path(path))
        t = self.table("clock", Table("Clock pace (issue 17's goals; every arm on its clock, own measurements), "
                                      "max per axis x / y / z [% L]",
                                      ["case", *(clock_goals.TITLES[g] for g in graphs), "bound"]))
        verdicts = summary["verdicts"]
        t.add("circle, open loop", *(results[g]["circle_open_loop"].max_pct_L for g in graphs),
              "the paper's RoboArm (real arm, open loop): " + fmt(PAPER_TABLES["roboarm_circle_max_pct_L"], 1))
        t.add(f"circle, closed loop (iterative learning, run {runs})",
              *(results[g]["circle_learned"].max_pct_L for g in graphs),
              "; ".join(f"{g}: {_bound(verdicts[g]['closed_loop'])}" for g in graphs))
        if all("load" in verdicts[g] for g in graphs):
            t.add("10 g load, from 5 samples after detection", *(verdicts[g]["load"]["value"] for g in graphs),
                  "; ".join(f"{g}: {_bound(verdicts[g]['load'])}" for g in graphs))
        t.add("largest command gap [samples], by arrival", *(verdicts[g]["gaps"]["value"] for g in graphs),
              "; ".join(f"{g}: {_bound(verdicts[g]['gaps'])}" for g in graphs))
        t.notes.append(f"the whole table with the detections and the contact: clock/goals.md; every figure: "
                       f"clock/clock.json ({runs} learning runs)")
        self.metrics["clock"] = {k: v for k, v in summary.items() if k != "runs"}
        return summary

    # -- writing ------------------------------------------------------------------------------------------------
    def goals(self) -> Table:
        t = Table("Goals of the report", ["goal", "rows", "met"])
        checks = []

        def half(key, row_label, ours, paper):
            if ours is not None and paper is not None and finite(ours):
                checks.append((f"at most half the paper's: {key}", row_label,
                               all(o <= 0.5 * p for o, p in zip(ours, paper))))

        m = self.metrics
        if "models" in m:
            free = m["models"]["fk"]["free_run"]
            half("FK max error", "Table II", [free[a]["max_pct_L"] for a in AXES], PAPER_TABLES["fk_max_pct_L"])
            half("FK RMSE", "Table II", [free[a]["rmse"] * 1000 for a in AXES], PAPER_TABLES["fk_rmse_mm"])
            ik = m["models"]["ik"]["one_step"]
            half("IK max tension error (one step)", "inverse",
                 [ik[n]["max"] for n in PAPER_TABLES["ik_max_N"] if n in ik],
                 [v for n, v in PAPER_TABLES["ik_max_N"].items() if n in ik])
        if "disturbance" in m:
            best = m["disturbance"]["disturbed_model"]["free_run"]
            half("FK with 11 % disturbance (model trained on disturbed inputs)", "Table V",
                 [best[a]["max_pct_L"] for a in AXES], PAPER_TABLES["disturbance_max_pct_L"])
        if "scalability" in m:
            for name, key in (("roboarm_1section", "mae_1section_pct_L"), ("roboarm_3section", "mae_3section_pct_L")):
                if name in m["scalability"]:
                    half(f"MAE {name}", "Table VI", [m["scalability"][name]["free_run"][a]["mae_pct_L"] for a in AXES],
                         PAPER_TABLES[key])
        if "tracking" in m:
            runs = m["tracking"]["runs"]
            half("circle open loop", "Table III", runs["circle_open_loop"]["max_pct_L"],
                 PAPER_TABLES["circle_max_pct_L"])
            closed = runs["circle_closed_loop"]["max_pct_L"]
            checks.append(("closed loop at most a quarter of the paper's open loop", "Table III",
                           all(o <= 0.25 * p for o, p in zip(closed, PAPER_TABLES["circle_max_pct_L"]))))
        if "load" in m:
            half("10 g after compensation (re-planned)", "Fig. 21",
                 m["load"]["runs"]["load_compensated"]["max_pct_L_after_compensation"], PAPER_TABLES["load_max_pct_L"])
        for graph, verdicts in m.get("clock", {}).get("verdicts", {}).items():   # issue 17's, in clock pace
            for key, what in (("closed_loop", "closed loop"), ("load", "10 g load from 5 samples after detection"),
                              ("gaps", "largest command gap")):
                if key in verdicts:
                    checks.append((f"clock pace, {clock_goals.TITLES[graph]}: {what} {_bound(verdicts[key])}",
                                   "issue 17", bool(verdicts[key]["met"])))
        for goal, rows, met in checks:
            t.add(goal, rows, bool(met))
        return t

    def write(self, wall: float) -> None:
        self.metrics["wall_s"] = round(wall, 1)
        self.metrics["commands"] = self.commands
        goals = self.goals()
        self.tables["goals"] = goals
        self.metrics["tables"] = {k: v.to_json() for k, v in self.tables.items()}
        self.metrics["figures"] = [{"caption": c, "path": p} for c, p in self.figures]
        (self.out / "metrics.json").write_text(json.dumps(self.metrics, indent=1, default=float))
        fast = ", FAST variant (small data and models: the numbers mean nothing)" if self.fast else ""
        lines = ["# contarm report: the paper's results through the ROS 2 graph", "",
                 f"{datetime.now():%Y-%m-%d %H:%M}, arm `{self.config.name}` (L = {self.L * 1000:.0f} mm), "
                 f"seed {SEED}{fast}; "
                 f"whole report {wall / 60:.1f} min.", "",
                 "Paper: Parvaresh & Moosavian, Robotica 2021 (simulation rows unless marked RoboArm). "
                 "Ratios are ours / paper's: below 1 is better.", "", "## Steps", "",
                 "| step | status | wall time [s] | note |", "|---|---|---|---|"]
        for name in STEPS:
            entry = self.metrics["steps"].get(name)
            if entry:
                lines.append(f"| {name} | {entry['status']} | {entry['wall_s']} | {entry.get('error', '')} |")
        for key, table in self.tables.items():
            lines += ["", f"## {table.title}", "", "| " + " | ".join(table.columns) + " |",
                      "|" + "---|" * len(table.columns)]
            for row in table.rows:
                lines.append("| " + " | ".join(fmt(c) for c in row) + " |")
            for note in table.notes:
                lines += ["", f"*{note}*"]
            if key == "fk" and self.metrics.get("model_selection_markdown"):
                lines += ["", "Model selection (forward, by validation free-run RMSE):", "",
                          self.metrics["model_selection_markdown"].strip()]
        lines += ["", "## Figures", ""]
        for caption, path in self.figures:
            lines += [f"![{caption}]({path})", "", f"*{caption}*", ""]
        lines += ["## Commands", "", "```"]
        lines += [f"[{c['step']}] {c['command']}" for c in self.commands]
        lines += ["```", "", "## Machine", "", "```", json.dumps(self.metrics["machine"], indent=1), "```", ""]
        text = "\n".join(lines)
        (self.out / "report.md").write_text(text)
        (self.out / "report.html").write_text(markdown_to_html(text, "contarm report"))


def _bound(verdict: dict) -> str:
    """'<= 0.50 / 0.50 / 0.23' of a clock_goals verdict."""
    bound = verdict["bound"]
    return "<= " + (" / ".join(f"{b:.2f}" for b in bound) if isinstance(bound, (list, tuple)) else f"{bound:g}")


def without_snapshots(sub: dict) -> dict:
    return {k: v for k, v in sub.items() if k != "snapshots"}


def machine() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    def installed(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "not installed"

    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
            "torch": installed("torch"), "rclpy": installed("rclpy"),
            "ros_distro": os.environ.get("ROS_DISTRO", "")}


def markdown_to_html(text: str, title: str) -> str:
    """A standalone HTML page of the report's Markdown (Python-Markdown, with its tables and
    fenced-code extensions: the two the report uses beyond the core syntax)."""
    import markdown

    body = markdown.markdown(text, extensions=["tables", "fenced_code"], output_format="html")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse}"
            "td,th{border:1px solid #bbb;padding:3px 8px}img{max-width:100%}</style></head><body>\n"
            f"{body}\n</body></html>\n")


def parse_args(argv):
    p = OneLineParser(prog="report", description=__doc__.split("\n")[0])
    p.add_argument("--steps", default="all", help=f"comma-separated steps of {', '.join(STEPS)} (default all)")
    p.add_argument("--out", type=Path, help="report directory (default runs/report-<timestamp>)")
    p.add_argument("--config", default="roboarm", help="arm YAML file, or a shipped name")
    p.add_argument("--models", type=Path, default=Path("runs/models"),
                   help="cache of the planner's models (shared with `demo`)")
    p.add_argument("--fast", action="store_true", help="small data and models (the test of this command)")
    p.add_argument("--quiet", action="store_true", help="no progress from the tools it runs")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    steps = list(STEPS) if args.steps in ("all", "") else [s.strip() for s in args.steps.split(",") if s.strip()]
    unknown = [s for s in steps if s not in STEPS]
    if unknown:
        print(f"report: unknown step(s) {', '.join(unknown)}; steps are {', '.join(STEPS)}", file=sys.stderr)
        return 2
    out = args.out or Path("runs") / f"report-{datetime.now():%Y%m%d-%H%M%S}"
    if out.exists() and any(out.iterdir()):
        print(f"report: {out} exists and is not empty", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    from contarm_common.arm import ConfigError

    try:
        report = Report(out, FAST if args.fast else FULL, args.config, args.fast, args.quiet, args.models)
    except ConfigError as error:
        print(f"report: {error}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    demo.use_own_domain()
    started = time.monotonic()
    say(f"steps {', '.join(steps)} -> {out}")
    try:
        for name in steps:
            report.step(name)
    except KeyboardInterrupt:
        say("interrupted; writing what was done")
        report.write(time.monotonic() - started)
        return 130
    report.write(time.monotonic() - started)
    failed = [n for n, e in report.metrics["steps"].items() if e["status"] != "ok"]
    say(f"wrote {out}/report.md, report.html, metrics.json, {len(report.figures)} figures "
        f"({(time.monotonic() - started) / 60:.1f} min)" + (f"; FAILED: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
