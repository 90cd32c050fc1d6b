"""Clock pace: issue 17's goals table, measured by the client's own subscriptions (`demo`; `report`
shares its hardware graph and rig calibration).

Three graphs, each with the arm on its own clock and planner_node in clock pace (one point per
sample, nothing waits for the planner):

  twin      cosserat_node, the dynamic twin (roboarm_twin: rod dynamics, tendon friction, servo
            dynamics), with models identified on the twin (`datagen --dynamics`)
  hardware  emulate (six AX-12s and the load-cell board on a pty) -> roboarm_node (100 Hz, 1 Mbaud)
            -> the load cells' tensions -> cosserat_node following them (the quasi-static rod),
            with the demo's models
  vision    the twin on its clock rendering the simulated rig's images (`camera_latency`),
            stereo_node (calibrated from rendered checkerboards) giving the planner ee_position; the
            true tip (`ee_position_truth`) judges the run

On each: the 100 mm circle open loop; the closed-loop mode, iterative learning over `runs` runs
(within a run the twin's lag and ringing are beyond a 30 ms correction: measured, README); on the
twin and with vision the 10 g load put on half way into the last learned run with compensate_load;
on the twin a rigid sphere on the path (contact). Every figure is the client's own
(contarm_bringup.own_measurement): `tendon_command` and the position topic as they arrive, each
point judged by the latest sample stamped between its command and the next, gaps by arrival.
Plain functions around a Commander; the graphs are processes of a ProcessGroup.
"""
from __future__ import annotations

import json
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from contarm_bringup.own_measurement import largest_gap, point_errors, run_commands

DT = 0.03                 # [s] the sample time of the models and the planner
LOAD_MASS = 0.010         # [kg]
AFTER_DETECTION = 5       # samples: the load's figure starts this many after the detection
LEARNING_RUNS = 8
CAMERA_LATENCY = 0.05     # [s] the simulated cameras' (exposure + readout + transfer of a 30 fps USB camera)
# issue 17's floors per graph: closed-loop max per axis [% L], the load's from 5 samples after the
# detection [% L], the largest command gap [samples]
GOALS = {"twin": {"closed_loop_pct_L": 0.5, "quarter_of_open_loop": True, "load_pct_L": 1.0, "gap_samples": 1.5},
         "hardware": {"closed_loop_pct_L": 0.5, "quarter_of_open_loop": False, "load_pct_L": None,
                      "gap_samples": 1.5},
         "vision": {"closed_loop_pct_L": 0.8, "quarter_of_open_loop": False, "load_pct_L": 1.5, "gap_samples": 1.5}}
TITLES = {"twin": "twin (sim)", "hardware": "hardware path (emulate)", "vision": "with vision (simulated cameras)"}
# cosserat_node on the hardware path: the rod follows roboarm_node's measured tensions, one shape per
# actuator_state (100 Hz; the servo lag is the emulator's), its own actuator_state out of the way
HARDWARE_SIM = {"tension_source": "measured", "time_constant": 0.0, "lockstep": True, "dynamics": False}
HARDWARE_SIM_REMAPS = {"measured_tensions": "actuator_state", "actuator_state": "sim/actuator_state"}
PROFILE_VARIABLES = ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE")   # Fast DDS 3.x, 2.x
# the hardware path's rests between learning runs: a fixed 3 s. Ended once the tip was still (1 mm over 1 s,
# at once on the rod that follows the load cells), consecutive runs came 6.5-10.5 mm apart with the same
# commands; after 3 s, 3.3-4.2 mm (as far as plain goals with their 1.5 s approach and settle)
HARDWARE_PLANNER = {"learning_still": 0.0, "learning_rest": 3.0}
# a load in a learned run told from the expectation on one sample: a step load swings the tip through the
# arm's mode before any correction acts, so each sample of waiting adds to what no compensation can take
# back (scripts/load_bound.py: exactly compensated at mu 1, the twin's 10 g leaves 1.6 % L detected on the
# row after its first, 2.55 % L a row later, 4.6 % L three rows later); on the twin and with vision no
# watched run without a load saw an event (the threshold holds the runs' repeatability), and a one-sample
# glitch is not answered with more than twice its size (LoadOnRepeatedRun's reach); 2 samples
# (tracking_graph.PLANNER_PARAMS) detected 4-6 after it
CLOCK_PLANNER = {"pace": "clock", "load_consecutive": 1}
# with vision too: until 2026-12-25 it took two samples, after a deviation of one sample (5-5.6 mm at the same
# point of runs 7 and 8, 2026-12-24) was taken for a load. Not the cameras': the stereo positions against the
# true tip at the same stamps, a whole vision graph run (5329 pairs), median 0.20 mm, max 0.47 mm, no sample
# off its neighbours by more than 0.42 mm; the tip itself had moved (a run 8 4.1 mm off what run 7 said, in
# the true tip's figures too), as a command acting a sample late moves it, which cosserat_node's clock thread
# ended. On one sample, two runs of the vision graph: no event in 12 watched runs without a load, the load
# told 6 samples after it, 3.87-3.94 % L in x from 5 after (4.44-4.49 over the whole run); on two, three runs:
# told 7 after, 5.12-6.00 (5.46-6.29).
# with vision the load watch waits for a row's sample up to 0.15 s after the row's interval: the cameras'
# samples come 60 ms after their command's stamp (median; p99 109, max 160 ms in a vision graph run), and
# given up 3 rows on (planner_node's default) 5 % of rows went unseen by the watch; in one run of
# 2026-12-25 (15:20) 24 rows in a row while the load swung the tip 60 mm off (detected after 25)
VISION_PLANNER = {"load_watch_patience": 0.15}
CONTACT_LOAD_ALLOWED_ERROR = 0.1   # [m] during the contact run: no load detection
CONTACT_REST = 3.0                 # [s] before it: the twin's 1.3 Hz mode (zeta ~0.1) rings down
PLANNER_LOAD_ALLOWED_ERROR = 0.003   # [m] tracking_graph.PLANNER_PARAMS', restored after


def step(text: str) -> None:
    print(f"[clock {time.strftime('%H:%M:%S')}] {text}", flush=True)


@dataclass
class Judged:
    """One goal's run judged by the client's own measurements."""
    name: str
    max_pct_L: list            # per axis, the whole run (the last of a learning goal)
    rmse_mm: list
    points: int
    points_unmeasured: int     # points whose interval held no sample (counted against the run)
    max_gap_s: float           # largest interval between the run's commands, by arrival
    planner_max_pct_L: list    # what the planner reported, for comparison
    planner_max_gap_s: float
    message: str
    times: list = field(default_factory=list)     # [s] per point from the run's first command
    errors: list = field(default_factory=list)    # [m] per point (x, y, z), NaN unmeasured
    run_max_pct_L: list = field(default_factory=list)   # the planner's per learning run
    load: dict | None = None

    def to_json(self) -> dict:
        out = dict(self.__dict__)
        out.pop("times"), out.pop("errors")
        return out


def judge(log, name: str, result, first: tuple[int, float], arm_length: float, marks: dict | None = None) -> Judged:
    """A finished goal from the StreamLog: `first` = (index, stamp [s]) of the first feedback heard of
    the run judged (the last run of a learning goal); its commands are the recorded ones from there."""
    arrivals, stamps, sample_stamps, positions = log.arrays()
    index, stamp = first
    at = int(np.argmin(np.abs(stamps - stamp)))
    if abs(stamps[at] - stamp) > 1e-6 or at < index:
        raise RuntimeError(f"{name}: the run's command stamped {stamp:.6f} s was not heard on tendon_command "
                           f"with the {index} before it")
    planned = np.asarray(result.planned, float)
    n = len(planned)
    commands = run_commands(stamps, stamps[at - index], n)
    errors = point_errors(commands, planned, sample_stamps, positions, DT)
    start = int(np.searchsorted(stamps, commands[0] - 1e-9))
    L = arm_length
    judged = Judged(
        name=name, max_pct_L=(errors.max_abs() / L * 100).tolist(), rmse_mm=(errors.rms() * 1000).tolist(),
        points=n, points_unmeasured=errors.points_unmeasured, max_gap_s=largest_gap(arrivals[start:start + n]),
        planner_max_pct_L=np.asarray(result.max_abs_error_percent, float).tolist(),
        planner_max_gap_s=float(result.max_command_gap), message=result.message,
        times=errors.times.tolist(), errors=errors.error.tolist(),
        run_max_pct_L=np.asarray(result.run_max_abs_error_percent, float).tolist())
    if marks:
        on, detected = marks.get("on_at_point"), marks.get("detected_at_point")
        after = errors.max_abs(detected + AFTER_DETECTION) if detected is not None else np.full(3, np.nan)
        judged.load = {"mass_kg": LOAD_MASS, "on_at_point": on, "detected_at_point": detected,
                       "detected_after_samples": (detected - on + 1) if detected is not None and on is not None
                       else None,
                       "max_pct_L_from_5_after_detection": (after / L * 100).tolist(),
                       "events": marks.get("events", [])}
    return judged


def sphere_on_path(points: np.ndarray, k: int) -> tuple[np.ndarray, float]:
    """A rigid sphere (centre [m], radius [m]) for the contact case: its centre on the path 1.2 radii
    past point k along the path, so the tip meets it near k; at least 20 mm and 2.5 point spacings in
    radius, so the tip takes several samples to pass it (the contact detector's window is 5). The
    direction of travel at k is the chord from two points before it to two after: on a measured path
    one sample can lag (a run's tip moved 0.7 mm from point 13 to 14 where the path steps 3 mm, and
    the one-step tangent put the sphere beside the path's start)."""
    points = np.asarray(points, float)
    if not 0 <= k < len(points) - 1:
        raise ValueError(f"point {k} has no point after it on a path of {len(points)}")
    radius = max(0.02, 2.5 * float(np.nanmedian(np.linalg.norm(np.diff(points, axis=0), axis=1))))
    chord = points[min(k + 2, len(points) - 1)] - points[max(k - 2, 0)]
    return points[k] + 1.2 * radius * chord / np.linalg.norm(chord), radius


class ClockRuns:
    """The goals of one graph through a Commander, each judged by its StreamLog."""

    def __init__(self, client, log, arm_length: float, center, radius: float, points: int) -> None:
        from contarm_bringup.commander import circle

        self.client, self.log, self.L = client, log, arm_length
        self.spec = circle(center, radius, points)
        self.runs: dict[str, Judged] = {}
        self.contact_result: dict | None = None

    def _track(self, name: str, learning_runs: int = 0, load: bool = False) -> Judged:
        from contarm_bringup.commander import RunCounter

        step(f"run: {name}" + (f" ({learning_runs} learning runs)" if learning_runs > 1 else ""))
        counter, last = RunCounter(), max(0, learning_runs - 1)
        state: dict = {"first": None, "future": None, "detected": None}
        half = self.spec.num_points // 2 - 1

        def feedback(fb):   # in the executor: never block
            run = counter(fb)
            if run < last:
                return
            if state["first"] is None:
                stamp = fb.command.header.stamp
                state["first"] = (int(fb.index), stamp.sec + 1e-9 * stamp.nanosec)
            if load and fb.index >= half and state["future"] is None:
                state["future"] = self.client.request_tip_mass(LOAD_MASS)
                # the simulator sets it between two samples: the point after the answer shows it
                state["future"].add_done_callback(lambda _: state.setdefault("on_at_point", counter.index + 1))
            if load and fb.load_detected and state["detected"] is None:
                state["detected"] = int(fb.index)

        if load:
            self.client.set_tip_mass(0.0)
        events_before = len(self.client.events)
        try:
            result = self.client.track(self.spec, compensate_load=load, learning_runs=learning_runs,
                                       on_feedback=feedback, timeout=1800.0)
        finally:
            if load:
                self.client.set_tip_mass(0.0)
        if not result.success:
            raise RuntimeError(f"{name}: {result.message}")
        if state["first"] is None:
            raise RuntimeError(f"{name}: no feedback of the run judged arrived")
        marks = None
        if load:
            marks = {"on_at_point": state.get("on_at_point"), "detected_at_point": state["detected"],
                     "events": [e.message for e in self.client.events[events_before:]
                                if "load" in e.message.lower()]}
        judged = judge(self.log, name, result, state["first"], self.L, marks)
        self.runs[name] = judged
        step(f"      max error {np.round(judged.max_pct_L, 3).tolist()} % L (own measurement; the planner's "
             f"{np.round(judged.planner_max_pct_L, 3).tolist()}), largest command gap "
             f"{judged.max_gap_s * 1000:.1f} ms, {judged.points_unmeasured} points unmeasured")
        if judged.load:
            step(f"      load on at point {judged.load['on_at_point']}, detected at "
                 f"{judged.load['detected_at_point']}; from {AFTER_DETECTION} samples after it "
                 f"{np.round(judged.load['max_pct_L_from_5_after_detection'], 3).tolist()} % L")
        return judged

    def goals(self, learning_runs: int, with_load: bool, with_contact: bool = False) -> None:
        self._track("circle_open_loop")
        if with_contact:
            self.contact()
        self._track("circle_learned", learning_runs)
        if with_load:
            self._track("load_compensated", learning_runs, load=True)

    def contact(self) -> dict:
        """The circle with compensate_load and a rigid sphere half way on the path the tip took open
        loop (cosserat_node `obstacle`: the tip sticks where it meets it): the planner must see the tip
        stop while its inputs move, stop pushing, hold and say so. Judged here: the first sample of the
        tip on the sphere (within one path step of its surface), the planner's detection, how far the tip
        moved while held (0.5 s) and how near the sphere's surface it stayed."""
        from contarm_planner.geometry import circle as circle_points

        step("run: contact (a rigid sphere on the circle, compensate_load)")
        c, r = np.array([self.spec.center.x, self.spec.center.y, self.spec.center.z]), self.spec.radius
        points = circle_points(c, r, (0.0, 0.0, 1.0), self.spec.num_points)
        path_step = float(np.linalg.norm(points[1] - points[0]))   # [m] the planned move per sample
        if "circle_open_loop" in self.runs:   # where the tip goes (the twin's open loop is 4 % L off the plan)
            went = points + np.asarray(self.runs["circle_open_loop"].errors, float)
            points = np.where(np.isfinite(went), went, points)
        centre, radius = sphere_on_path(points, self.spec.num_points // 2)
        self.client.set_parameter("cosserat", "obstacle", [*map(float, centre), radius])
        events_before = len(self.client.events)
        state: dict = {"first": None}

        def feedback(fb):
            if state["first"] is None:
                stamp = fb.command.header.stamp
                state["first"] = (int(fb.index), stamp.sec + 1e-9 * stamp.nanosec)

        try:
            # the load detector judges against the model, which is centimetres off the twin: here only the
            # contact detector (the inputs move the model, the tip does not) is asked for
            self.client.set_parameter("planner", "load_allowed_error", CONTACT_LOAD_ALLOWED_ERROR)
            time.sleep(CONTACT_REST)   # the arm rings down from the run before (the same start as open loop)
            result = self.client.track(self.spec, compensate_load=True, on_feedback=feedback, timeout=600.0)
            time.sleep(0.5)   # the hold after the abort: its samples come in
        finally:
            removed = self.client.node.get_clock().now().nanoseconds * 1e-9
            self.client.set_parameter("cosserat", "obstacle", [0.0, 0.0, 0.0, 0.0])
            self.client.set_parameter("planner", "load_allowed_error", float(PLANNER_LOAD_ALLOWED_ERROR))
        arrivals, stamps, sample_stamps, positions = self.log.arrays()
        if state["first"] is None:
            raise RuntimeError("contact: no feedback arrived")
        index, first = state["first"]
        t0 = stamps[int(np.argmin(np.abs(stamps - first)))] - index * DT
        on = (sample_stamps >= t0 - 1e-6)
        depth = np.linalg.norm(positions[on] - centre, axis=1) - radius
        # on the sphere from the first sample within one path step of its surface: the tip reaches it before
        # the next sample, and on the dynamic rod it bounces a few mm off before the pin holds (measured: 3.8 mm
        # off at one sample at 11.6 mm per sample, then 0.5-3.5 mm off for 7 samples, within 0.1 mm after)
        touch = max(1e-4, path_step)
        touching = np.flatnonzero(depth < touch)
        found = re.search(r"contact detected at point (\d+)", result.message)
        detected = int(found.group(1)) if found else None
        onset = int(np.floor((sample_stamps[on][touching[0]] - t0) / DT + 1e-6)) if len(touching) else None
        # the hold (the command from contact_window points before) until the sphere is taken away
        after = on & (sample_stamps >= t0 + ((detected or 0) + 1) * DT) & (sample_stamps < removed)
        moved = (float(np.max(np.linalg.norm(positions[after] - positions[after][0], axis=1))) * 1000
                 if detected is not None and after.any() else None)
        pressed = (float(np.min(np.linalg.norm(positions[after] - centre, axis=1) - radius)) * 1000
                   if detected is not None and after.any() else None)
        out = {"sphere_center_m": centre.tolist(), "sphere_radius_m": radius, "onset_point": onset,
               "detected_point": detected, "samples_to_detection": (detected - onset + 1)
               if detected is not None and onset is not None else None,
               "motion_after_detection_mm": moved, "nearest_the_sphere_after_detection_mm": pressed,
               "message": result.message, "success": bool(result.success),
               "events": [e.message for e in self.client.events[events_before:] if "contact" in e.message.lower()]}
        self.contact_result = out
        step(f"      tip on the sphere from point {onset}, contact detected at {detected}; held, the tip moved "
             f"{moved if moved is None else round(moved, 2)} mm in the {0.5:g} s after it, at least "
             f"{pressed if pressed is None else round(pressed, 2)} mm off the sphere's surface; {result.message}")
        return out


def hardware_graph(group, config_path: Path) -> None:
    """emulate on a pty and roboarm_node on it (100 Hz): the hardware path up to the load cells."""
    from contarm_common.executables import find_executable

    from contarm_bringup.graph import ros_args

    cfg = str(config_path)
    # the emulated bus under SCHED_FIFO (where permitted) above roboarm_node's cycle (50), as a device
    # answers after its return delay whatever the host's load
    emulator = group.start([find_executable("contarm_hw", "emulate"), "--config", cfg, "--priority", "60"], "emulate")
    port = emulator.wait_for_log(r"(/dev/\S+)", 30).group(1)
    group.start([find_executable("contarm_hw", "roboarm_node"),
                 *ros_args({"port": port, "config": cfg, "rate": 100.0})], "roboarm").wait_for_log("driving", 30)


def use_large_image_profile() -> dict:
    """The project's Fast DDS profile (32 MiB shared-memory segments) for the processes started from
    now on, in this process's environment; returns what to give `restore_environment`. A 640x480 pair
    does not fit Fast DDS's 0.5 MiB default segment, and a frame sent over UDP in fragments is lost
    with any one of them (README, "Large images over Fast DDS")."""
    from ament_index_python.packages import get_package_share_directory

    saved = {name: os.environ.get(name) for name in PROFILE_VARIABLES}
    profile = Path(get_package_share_directory("contarm_bringup")) / "config" / "fastdds_large_images.xml"
    os.environ.update({name: str(profile) for name in PROFILE_VARIABLES})
    return saved


def restore_environment(saved: dict) -> None:
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


def calibrate_rig(run_tool, out: Path, boards: int = 20, seed: int = 1) -> Path:
    """The simulated rig calibrated as a lab would: rendered checkerboards (calibrate stereo), then the
    base registered on calibration LEDs (calibrate base). `run_tool(package, executable, *args)`."""
    calibration = out / "stereo.yaml"
    run_tool("contarm_vision", "render", "boards", "--count", str(boards), "--seed", str(seed), "--out",
             out / "boards")
    run_tool("contarm_vision", "calibrate", "stereo", "--images", out / "boards", "--out", calibration)
    run_tool("contarm_vision", "render", "leds", "--calibration-leds", "--seed", str(seed), "--out", out / "leds")
    run_tool("contarm_vision", "calibrate", "base", "--calibration", calibration, "--images", out / "leds",
             "--out", calibration)
    return calibration


def run_graph(which: str, out: Path, config_path: Path, models: Path, case: dict, arm_length: float, *,
              learning_runs: int = LEARNING_RUNS, calibration: Path | None = None,
              camera_latency: float = CAMERA_LATENCY, planner: dict | None = None, load: bool | None = None,
              contact: bool | None = None) -> ClockRuns:
    """One graph's goals (which: twin, hardware, vision); the 10 g load where GOALS has a bound for it and
    the contact run on the twin unless `load` / `contact` say otherwise; the graph is stopped on return."""
    from contarm_common.executables import find_executable

    from contarm_bringup.tracking_graph import PLANNER_PARAMS, start_graph
    from contarm_bringup.commander import Commander
    from contarm_bringup.graph import ProcessGroup, ros_args

    group = ProcessGroup(out / f"{which}_logs")
    client = None
    saved_env: dict = {}
    planner = {**PLANNER_PARAMS, **CLOCK_PLANNER, **(planner or {})}
    try:
        if which == "twin":
            start_graph(group, config_path, models, out, cosserat={"dynamics": True, "lockstep": False},
                        planner=planner, record=False)
        elif which == "hardware":
            planner = {**planner, **HARDWARE_PLANNER}
            hardware_graph(group, config_path)
            start_graph(group, config_path, models, out, cosserat=HARDWARE_SIM,
                        cosserat_remaps=HARDWARE_SIM_REMAPS, planner=planner, record=False)
        elif which == "vision":
            # 640x480 pairs at 33 Hz: Fast DDS's 0.5 MiB shared-memory segment does not hold a pair, and
            # a frame sent over UDP in fragments is lost with any one of them (29 of 100 points had no
            # position without the project's profile); README "Large images over Fast DDS"
            saved_env = use_large_image_profile()
            planner = {**planner, **VISION_PLANNER}
            group.start([find_executable("contarm_vision", "stereo_node"),
                         *ros_args({"calibration": str(calibration)})], "stereo")
            start_graph(group, config_path, models, out,
                        cosserat={"dynamics": True, "lockstep": False, "cameras": "default",
                                  "camera_latency": camera_latency},
                        cosserat_remaps={"ee_position": "ee_position_truth"}, planner=planner, record=False)
        else:
            raise ValueError(f"no graph {which!r}")
        client = Commander()
        client.wait_until_ready()
        log = client.record_streams("ee_position_truth" if which == "vision" else "ee_position")
        runs = ClockRuns(client, log, arm_length, case["center"], case["radius"], case["num_points"])
        runs.goals(learning_runs, with_load=GOALS[which]["load_pct_L"] is not None if load is None else load,
                   with_contact=which == "twin" if contact is None else contact)
        return runs
    finally:
        if client is not None:
            client.close()
        group.stop_all()
        restore_environment(saved_env)


def verdicts(which: str, runs: dict[str, Judged]) -> dict:
    """Each goal of the graph: the figure, the bound, met or not."""
    goal, out = GOALS[which], {}
    open_loop, learned = runs["circle_open_loop"].max_pct_L, runs["circle_learned"].max_pct_L
    bound = [goal["closed_loop_pct_L"]] * 3
    if goal["quarter_of_open_loop"]:
        bound = [min(b, max(o / 4, 0.1)) if o > 0.1 else b for b, o in zip(bound, open_loop)]
    out["closed_loop"] = {"value": learned, "bound": bound, "met": all(v <= b for v, b in zip(learned, bound))}
    if goal["load_pct_L"] is not None and "load_compensated" in runs:
        load = runs["load_compensated"].load
        value = load["max_pct_L_from_5_after_detection"]
        out["load"] = {"value": value, "bound": [goal["load_pct_L"]] * 3,
                       "met": all(np.isfinite(value)) and all(v <= goal["load_pct_L"] for v in value)}
    gaps = max(r.max_gap_s for r in runs.values()) / DT
    out["gaps"] = {"value": gaps, "bound": goal["gap_samples"], "met": gaps <= goal["gap_samples"]}
    return out


def _cells(values) -> str:
    return " / ".join(f"{v:.2f}" for v in values) if values is not None else "-"


def goals_table(results: dict[str, dict[str, Judged]], learning_runs: int, contacts: dict | None = None,
                radius: float = 0.1) -> str:
    """issue 17's table: the graphs as columns, each figure with its bound and whether it is met;
    `contacts` per graph: ClockRuns.contact's figures; `radius` [m] the circle's (the issue's: 100 mm)."""
    graphs = [g for g in ("twin", "hardware", "vision") if g in results]
    judged = {g: verdicts(g, results[g]) for g in graphs}
    head = ["| case (clock pace, own measurements) | " + " | ".join(TITLES[g] for g in graphs) + " |",
            "|---|" + "---|" * len(graphs)]

    def row(label, cell):
        return f"| {label} | " + " | ".join(cell(g) for g in graphs) + " |"

    def verdict(v, bound_text):
        return f"{_cells(v['value'])} (<= {bound_text}: {'met' if v['met'] else 'NOT met'})"

    lines = head + [
        row(f"{radius * 1000:.0f} mm circle, open loop, max per axis [% L]",
            lambda g: _cells(results[g]["circle_open_loop"].max_pct_L)),
        row(f"the same, closed loop (iterative learning, run {learning_runs}), max per axis [% L]",
            lambda g: verdict(judged[g]["closed_loop"], _cells(judged[g]["closed_loop"]["bound"]))),
        row("10 g load, from 5 samples after detection [% L]",
            lambda g: verdict(judged[g]["load"], f"{GOALS[g]['load_pct_L']:g}") if "load" in judged[g] else "-"),
        row("10 g load, detected after [samples]",
            lambda g: str(results[g]["load_compensated"].load["detected_after_samples"])
            if "load_compensated" in results[g] else "-"),
        row("largest command gap [samples], by arrival",
            lambda g: f"{judged[g]['gaps']['value']:.2f} (<= 1.5: {'met' if judged[g]['gaps']['met'] else 'NOT met'})"),
        row("points without a sample (all runs)",
            lambda g: str(sum(r.points_unmeasured for r in results[g].values()))),
    ]
    contacts = contacts or {}
    if any(contacts.get(g) for g in graphs):
        def contact(g):
            c = contacts.get(g)
            if not c:
                return "-"
            if c["detected_point"] is None:
                return f"NOT detected ({c['message']})"
            moved = "-" if c["motion_after_detection_mm"] is None else f"{c['motion_after_detection_mm']:.2f}"
            if c["onset_point"] is None or c["detected_point"] < c["onset_point"]:
                # the planner stopped the arm before the tip reached the sphere: no contact, yet held
                touched = "never" if c["onset_point"] is None else f"from point {c['onset_point']}"
                return (f"FALSE detection at point {c['detected_point']}, the tip not on the sphere ({touched}); "
                        f"the hold moved the tip {moved} mm in 0.5 s")
            return (f"on the sphere from point {c['onset_point']}, detected {c['samples_to_detection']} samples "
                    f"later; held (the command from 5 points before): the tip moved {moved} mm in 0.5 s")
        lines.append(row("contact with a rigid sphere: detected, the push stopped", contact))
    return "\n".join(lines)


def plot_graph(which: str, runs: dict[str, Judged], out: Path, arm_length: float) -> Path:
    """Error over time per axis [% L] from the own measurements: open loop, the learned run, the load run
    with its put-on and detection marked, and the goal's bound."""
    from contarm_planner.plots import _pyplot

    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8.0, 6.4))
    colours = {"circle_open_loop": "tab:gray", "circle_learned": "tab:blue", "load_compensated": "tab:red"}
    labels = {"circle_open_loop": "open loop", "circle_learned": "learned (last run)",
              "load_compensated": "10 g load, compensated (last learned run)"}
    bound = GOALS[which]["closed_loop_pct_L"]
    for name, judged in runs.items():
        t, e = np.asarray(judged.times), np.asarray(judged.errors).reshape(-1, 3) / arm_length * 100
        for axis, ax in enumerate(axes):
            ax.plot(t, e[:, axis], color=colours.get(name, "black"), linewidth=1.0,
                    label=labels.get(name, name) if axis == 0 else None)
        if judged.load:
            for key, text, row in (("on_at_point", "load on", 0.95), ("detected_at_point", "detected", 0.85)):
                if judged.load[key] is not None:
                    for ax in axes:
                        ax.axvline(judged.load[key] * DT, color="tab:red", linestyle="--", linewidth=0.8)
                    axes[0].annotate(text, (judged.load[key] * DT, row), xycoords=("data", "axes fraction"),
                                     xytext=(3, 0), textcoords="offset points", fontsize=8, va="top")
    for axis, ax in enumerate(axes):
        ax.axhline(bound, color="tab:green", linewidth=0.6, linestyle=":")
        ax.axhline(-bound, color="tab:green", linewidth=0.6, linestyle=":")
        ax.set_ylabel(f"e_{'xyz'[axis]} [% L]")
    axes[0].legend(fontsize=7, loc="upper left")
    axes[-1].set_xlabel("time from the run's first command [s]")
    axes[0].set_title(f"{TITLES[which]}: clock pace, error per point (own measurement); dotted: +-{bound:g} % L",
                      fontsize=9)
    fig.tight_layout()
    path = out / f"clock_{which}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write(results: dict[str, dict[str, Judged]], out: Path, learning_runs: int, arm_length: float,
          contacts: dict | None = None) -> dict:
    """clock.json (every figure, per sample series left out) and one plot per graph."""
    figures = {g: {name: j.to_json() for name, j in runs.items()} for g, runs in results.items()}
    summary = {"learning_runs": learning_runs, "dt_s": DT, "goals": GOALS, "contact": contacts or {},
               "verdicts": {g: verdicts(g, runs) for g, runs in results.items()}, "runs": figures,
               "plots": [str(plot_graph(g, runs, out, arm_length)) for g, runs in results.items()]}
    (out / "clock.json").write_text(json.dumps(summary, indent=1, default=_json_default))
    return summary


def _json_default(value):
    """numpy scalars as Python numbers (NaN stays NaN, as json writes a float's)."""
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    raise TypeError(type(value).__name__)
