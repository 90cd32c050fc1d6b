"""Clock pace on the hardware path and with vision in the loop, judged by what this test hears itself.

Hardware path: `emulate` (the AX-12s and the load-cell board on a pty) -> roboarm_node (its tension
loop on the load cells) -> cosserat_node following the measured tensions -> ee_position; the planner
in clock pace. Vision: cosserat_node (the dynamic rod) on its clock rendering the simulated rig's
camera images `camera_latency` after the instants they show, stereo_node triangulating the LED for
the planner, the simulator's true tip on ee_position_truth for this test. Short paths on the
one-section arm with the session's small model; each point is judged by the latest sample stamped
between its command and the next (contarm_bringup.own_measurement), command gaps by arrival here.
"""
from __future__ import annotations

import re

import numpy as np
import pytest
from contarm_bringup.own_measurement import largest_gap, point_errors, received_at, run_commands
from contarm_planner.cases import ring_height
from geometry_msgs.msg import Point, PointStamped
from rclpy.action import ActionClient
from ros_harness import action_handshake, reliable

from contarm_interfaces.action import TrackPath
from contarm_interfaces.msg import PathSpec, TendonCommand

pytestmark = pytest.mark.topic
CONFIG = "roboarm_1section"
RADIUS = 0.02
DT = 0.03
PLANNER = {"config": CONFIG, "pace": "clock", "approach_time": 0.1, "settle_time": 0.1, "ik_tolerance": 0.0005,
           "learning_rest": 1.0, "learning_run_up": 15}
REFUSED = TrackPath.Goal(spec=PathSpec(type=PathSpec.TYPE_CIRCLE, radius=-1.0))


def vector(v):
    return np.array([v.x, v.y, v.z])


def seconds(stamp):
    return stamp.sec + 1e-9 * stamp.nanosec


def circle_goal(workspace, n, **fields):
    spec = PathSpec(type=PathSpec.TYPE_CIRCLE, radius=RADIUS, num_points=n)
    spec.center = Point(x=0.0, y=0.0, z=float(ring_height(workspace, RADIUS)))
    return TrackPath.Goal(spec=spec, sample_time=DT, **fields)


class Heard:
    """tendon_command (arrival here, stamp) and a position topic (stamp, xyz), as this test hears them.
    A command's arrival is the instant this process's DDS reader received it (`received_at`), not the
    later one the callback ran at: that adds the test's own executor, normally scheduled beside the
    graph on a loaded machine (in one CI run 48.2 ms between callbacks in the vision graph)."""

    def __init__(self, probe, position_topic):
        self.probe = probe
        self.commands, self.positions = [], []
        commands = probe.node.create_subscription(
            TendonCommand, "tendon_command",
            lambda m, info: self.commands.append((received_at(info), seconds(m.header.stamp))),
            reliable(5000))
        probe.spin_until(lambda: commands.get_publisher_count() >= 1, 20.0, "the planner's tendon_command")
        positions = probe.node.create_subscription(
            PointStamped, position_topic, lambda m: self.positions.append((seconds(m.header.stamp), *vector(m.point))),
            reliable(5000))
        probe.spin_until(lambda: positions.get_publisher_count() >= 1, 20.0, f"a publisher of {position_topic}")

    def judge(self, result, first_stamp):
        """The run whose first command is stamped `first_stamp`: (own point errors, largest arrival gap)."""
        commands = np.array(self.commands)
        planned = np.array([vector(p) for p in result.planned])
        stamps = run_commands(commands[:, 1], first_stamp, len(planned))
        # the last points' samples may still be on their way
        self.probe.spin_until(lambda: self.positions and self.positions[-1][0] >= stamps[-1] + DT, 3.0,
                              "a sample stamped after the run")
        positions = np.array(self.positions)
        start = int(np.searchsorted(commands[:, 1], stamps[0] - 1e-9))
        errors = point_errors(stamps, planned, positions[:, 0], positions[:, 1:], DT)
        return errors, largest_gap(commands[start:start + len(planned), 0])


def track(probe, client, goal, timeout=180.0, every_run=False):
    """The goal's result and the stamp of its last run's first command (index 0's feedback); with
    `every_run`, the stamps of every run's first command."""
    starts = []

    def collect(msg):
        if msg.feedback.index == 0:
            starts.append(seconds(msg.feedback.command.header.stamp))

    sent = client.send_goal_async(goal, feedback_callback=collect)
    probe.spin_until(lambda: sent.done(), 20.0, "goal response")
    assert sent.result().accepted
    result = sent.result().get_result_async()
    probe.spin_until(lambda: result.done(), timeout, "track_path result")
    probe.spin_for(0.3)
    answer = result.result()
    assert len(starts) == max(1, goal.learning_runs), (f"{len(starts)} runs' first feedback heard; the goal's "
                                                       f"status {answer.status}: {answer.result.message}")
    return answer.result, (starts if every_run else starts[-1])


RUN_REPEATED = re.compile(r"learning run (\d+)/\d+: .*the tip within ([\d.]+) mm of where the run before said "
                          r"\(the learning's change: up to ([\d.]+) mm\)")


def runs_not_repeated(planner_log: str) -> list[int]:
    """The last goal's runs whose tip came farther from where the run before said than the learning's
    whole change, by over 0.5 mm (planner_node's log): runs of an arm that did not repeat."""
    last = planner_log[planner_log.rfind("runs of iterative learning)"):]
    return [int(k) for k, off, change in RUN_REPEATED.findall(last) if float(off) > float(change) + 0.5]


def planner_graph(processes, probe, forward, **planner):
    processes.start_node("contarm_model", "narx_node", label="narx",
                         params={"forward_model": str(forward), "config": CONFIG}).wait_for_log("serving")
    processes.start_node("contarm_planner", "planner_node", label="planner",
                         params={**PLANNER, **planner}).wait_for_log("planning for")
    client = ActionClient(probe.node, TrackPath, "track_path", feedback_sub_qos_profile=reliable(1000))
    action_handshake(probe, client, REFUSED)
    return client


def test_the_hardware_path_tracks_on_the_clock_and_learns_without_a_gap(processes, probe, small_forward_model):
    """Through roboarm_node and the emulator on a pty: a circle open loop, then three learning runs.
    Each point the planner measured it measured with a sample stamped between its command and the
    next, as heard here; the points without one are counted alike (at most a fifth); no command gap
    above 1.5 samples by arrival here (or a slip the result reports); the learning leaves the last
    run no worse than open loop by the points' 90th percentile error per axis, and its largest error
    within the arm's one-point glitches of it (the hardware path is not repeatable to better than a few
    mm: the figures are printed)."""
    forward, workspace = small_forward_model
    emulator = processes.start_node("contarm_hw", "emulate", "--config", CONFIG, "--ids", "1,2,3", label="emulate")
    port = emulator.wait_for_log(r"(/dev/\S+)").group(1)
    processes.start_node("contarm_hw", "roboarm_node", label="roboarm",
                         params={"config": CONFIG, "port": port, "rate": 100.0}).wait_for_log("driving")
    processes.start_node("contarm_sim", "cosserat_node", label="sim",
                         params={"config": CONFIG, "tension_source": "measured", "time_constant": 0.0,
                                 "lockstep": True, "dynamics": False},
                         remaps={"measured_tensions": "actuator_state",
                                 "actuator_state": "sim/actuator_state"}).wait_for_log("simulating")
    client = planner_graph(processes, probe, forward)
    heard = Heard(probe, "ee_position")
    n = 30

    def sample_spacing(errors, first_stamp) -> np.ndarray:
        """[ms] between consecutive samples heard during the run (by stamp)."""
        samples = np.array(sorted(p[0] for p in heard.positions))
        start = errors.times[0] + first_stamp
        return np.diff(samples[(samples >= start) & (samples < start + errors.times[-1] + DT)]) * 1000

    def judged(goal):
        """The goal's (result, first stamp, own errors, largest gap); once more if too many points went
        unmeasured. A point this test finds unmeasured is an interval of a sample time in which
        roboarm_node published no sample at all (its 100 Hz cycle stalled: 241 ms on the graph's first
        goal while the rod's first solves ran, seven stalls of 30-90 ms in one CI run), which is the
        machine's scheduling; the test is of the planner's bookkeeping of such points."""
        for attempt in range(2):
            result, first_stamp = track(probe, client, goal)
            assert result.success, result.message
            errors, largest = heard.judge(result, first_stamp)
            spacing = sample_spacing(errors, first_stamp)
            if errors.points_unmeasured <= n // 5:
                break
            print(f"{errors.points_unmeasured} points unmeasured, the samples stopped for "
                  f"{np.round(np.sort(spacing)[::-1][:errors.points_unmeasured]).tolist()} ms: the goal once more")
        return result, first_stamp, errors, largest

    open_loop, first, own_open, gap_open = judged(circle_goal(workspace, n))
    learned, last_first, own, gap = judged(circle_goal(workspace, n, learning_runs=3))
    first_stamps = {False: first, True: last_first}
    L = learned.arm_length
    for result, errors, largest in ((open_loop, own_open, gap_open), (learned, own, gap)):
        # a point without a sample is counted, here and by the planner alike (roboarm_node's cycle can
        # stall past a sample time on a loaded machine: it publishes about every 10 ms)
        spacing = sample_spacing(errors, first_stamps[result is learned])
        assert errors.points_unmeasured <= n // 5, (errors.points_unmeasured, np.round(np.sort(spacing)[::-1]).tolist())
        # the planner waits 10 samples for the last points' samples, this test 3 s: on the graph's first
        # goal the rod's first solves (compiled on first use) answer the load cells seconds late
        assert result.points_unmeasured >= errors.points_unmeasured, (result.points_unmeasured,
                                                                      errors.points_unmeasured)
        if result is learned:
            assert result.points_unmeasured == errors.points_unmeasured, (result.points_unmeasured,
                                                                          errors.points_unmeasured)
        assert largest <= 1.5 * DT or result.schedule_slips >= 1, (largest, result.max_command_gap, result.schedule_slips)
        # each point the planner measured, it measured with a sample stamped between its command and the
        # next (DESIGN.md's stamp rule), as heard here
        measured = np.array([vector(p) for p in result.measured])
        planned_stamps = errors.times + first_stamps[result is learned]
        ends = np.append(planned_stamps[1:], planned_stamps[-1] + DT)
        positions = np.array(heard.positions)
        for k in np.flatnonzero(np.all(np.isfinite(measured), axis=1)):
            inside = positions[(positions[:, 0] >= planned_stamps[k] - 1e-6) & (positions[:, 0] < ends[k] + 1e-6), 1:]
            assert len(inside) and np.min(np.linalg.norm(inside - measured[k], axis=1)) < 1e-9, k
    # the learning judged by the point errors' 90th percentile per axis (all but the worst 3 of 30 points):
    # under load a single point at a tendon handover (one tendon let down to its floor as the next takes
    # up) comes 2-4 mm (0.7-1.35 % L) off in about one goal in six, open loop alike (roboarm_node's cycle
    # late by a few ms while the tension loop hands over; 2 of 11 goals with two busy loops beside, once
    # in an open-loop goal: 1.25 / 1.35 % L), which no learning can repeat; the maximum is held to that
    open_max, last_max = own_open.max_abs() / L * 100, own.max_abs() / L * 100
    open_p90, last_p90 = own_open.percentile_abs(90) / L * 100, own.percentile_abs(90) / L * 100
    assert np.all(last_p90 <= open_p90 + 0.5), (open_p90, last_p90)
    assert np.all(last_max <= open_max + 1.5), (open_max, last_max)
    print(f"hardware path, clock pace: open loop {np.round(open_max, 3).tolist()} % L "
          f"(90th percentile {np.round(open_p90, 3).tolist()}), learning run 3 {np.round(last_max, 3).tolist()} "
          f"({np.round(last_p90, 3).tolist()}) (per run, the planner's: "
          f"{np.round([vector(v) for v in learned.run_max_abs_error_percent], 3).tolist()}); largest gaps "
          f"{gap_open * 1000:.1f} / {gap * 1000:.1f} ms")


def test_vision_in_the_loop_on_the_clock_learns_and_a_doubled_camera_latency_does_not_diverge(
        processes, probe, small_forward_model, tmp_path):
    """The dynamic rod on its clock, ee_position from stereo_node on its rendered images (50 ms after
    their instants, then 100 ms): over five learning runs, each from rest, with either latency (the
    learning matches samples by stamp, so a later camera only makes them later: no divergence at 2x),
    every axis above 0.5 % L open loop is at least halved in the last run, as the cameras see it and as
    the true tip is, and no axis ends worse than open loop; the commands stream without a gap above 1.5
    samples. The learning presumes an arm that repeats: a goal whose schedule slipped or whose runs the
    planner found not repeated is run once more (printed), and that one is judged."""
    from contarm_vision.rig import default_rig
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    import os
    from pathlib import Path

    from ament_index_python.packages import get_package_share_directory

    forward, workspace = small_forward_model
    calibration = tmp_path / "stereo.yaml"
    default_rig().to_yaml(calibration)
    # the project's Fast DDS profile for the image pairs (README, "Large images over Fast DDS")
    profile = str(Path(get_package_share_directory("contarm_bringup")) / "config" / "fastdds_large_images.xml")
    env = {**os.environ, "FASTDDS_DEFAULT_PROFILES_FILE": profile, "FASTRTPS_DEFAULT_PROFILES_FILE": profile}
    processes.start_node("contarm_vision", "stereo_node", label="stereo", env=env,
                         params={"calibration": str(calibration)}).wait_for_log("tracking the LED")
    processes.start_node("contarm_sim", "cosserat_node", label="sim", env=env,
                         params={"config": CONFIG, "rate": 1 / DT, "cameras": "default", "camera_latency": 0.05},
                         remaps={"ee_position": "ee_position_truth"}).wait_for_log("dynamics in")
    # the dynamic rod rings on after a run: each run starts from rest (the planner's defaults: the rest
    # ends once the tip moved < 1 mm over a second, at most 20 s); a fixed 1 s rest, enough for the quasi-
    # static rod of the hardware path, left runs 2.5-3.5 mm apart (the rod not yet still)
    client = planner_graph(processes, probe, forward, learning_rest=20.0, learning_still=0.001)
    planner = next(p for p in processes.processes if p.label == "planner")
    heard = Heard(probe, "ee_position_truth")
    seen = probe.collector(PointStamped, "ee_position", reliable(5000))
    parameters = probe.node.create_client(SetParameters, "cosserat/set_parameters")
    probe.wait_for_service(parameters)
    n, runs = 30, 5
    figures = {}
    for latency in (0.05, 0.10):
        answer = probe.call(parameters, SetParameters.Request(parameters=[Parameter(
            name="camera_latency", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=latency))]))
        assert answer.results[0].successful
        for attempt in range(2):
            learned, firsts = track(probe, client, circle_goal(workspace, n, learning_runs=runs), every_run=True)
            assert learned.success, learned.message
            # a goal whose runs were no repetitions is run once more to judge the learning: its schedule
            # slipped (the machine stalled the planner: points skipped; seen in CI, a run 13 mm off the one
            # before), or the planner found a run's tip farther from where the run before said than the
            # learning had changed it (seen in CI after the simulator skipped 10 samples: every run 2.6-3.4
            # mm off, the learning's change 1.2-2.6 mm; 0.5-0.7 mm in a goal that repeats)
            unrepeated = runs_not_repeated(planner.log())
            if learned.schedule_slips == 0 and not unrepeated:
                break
            print(f"the schedule slipped {learned.schedule_slips} time(s), runs {unrepeated} did not repeat: "
                  "the goal once more")
        own, gap = heard.judge(learned, firsts[-1])
        own_open, _ = heard.judge(learned, firsts[0])       # the first run is the open loop
        per_run = np.array([vector(v) for v in learned.run_max_abs_error_percent])   # seen by the cameras
        last = own.max_abs() / learned.arm_length * 100                              # the true tip
        open_loop = own_open.max_abs() / learned.arm_length * 100
        assert own.points_unmeasured <= n // 10
        assert gap <= 1.5 * DT or learned.schedule_slips >= 1, (gap, learned.max_command_gap, learned.schedule_slips)
        moving = per_run[0] > 0.1
        assert np.any(moving), per_run
        # each run from rest, so runs repeat (with a 1 s rest they often did not: the planner found a run's
        # tip 2.5-3.5 mm from where the run before said, in 3 of 4 goals, the rod not yet still; from rest
        # 10 of 10 goals repeated locally, x and y falling run by run to 0.12-0.22 and 0.13-0.32 of open
        # loop). So: every axis above 0.5 % L open loop at least halved in the last run, seen by the cameras
        # and by the true tip, and no axis worse than open loop. Open loop is the first run's true tip as
        # heard here: the cameras' figure for it leaves out the points whose stereo position came too late
        # (in one CI run y 1.17 % L where the next run, corrected nowhere near its peak, had 1.73)
        assert own_open.points_unmeasured <= n // 10
        big = open_loop > 0.5
        assert np.any(big), (per_run, open_loop)
        assert np.all(per_run[-1][big] <= open_loop[big] / 2), (latency, per_run, open_loop)
        assert np.all(last[big] <= open_loop[big] / 2), (latency, open_loop, last)
        assert np.all(per_run[-1][moving] <= per_run[0][moving] + 0.1), (latency, per_run)
        figures[latency] = (per_run.round(3).tolist(), open_loop.round(3).tolist(), last.round(3).tolist(),
                            round(gap * 1000, 1))
    # the cameras saw the tip: stamps of stereo positions are the simulator's sample instants
    truth = {round(p[0], 6) for p in heard.positions}
    assert sum(round(seconds(m.header.stamp), 6) in truth for m in seen) >= len(seen) * 0.9
    print(f"vision in the loop, clock pace: per camera latency [s]: (per run seen by the cameras [% L], the "
          f"true tip's first and last run [% L], largest gap [ms]) {figures}")


def test_contact_on_the_clock_is_detected_the_push_stopped_and_the_arm_held(processes, probe, small_forward_model):
    """The dynamic rod on its clock, the planner in clock pace: a rigid sphere (cosserat_node `obstacle`,
    the tip sticks where it meets it) put on the path the tip took open loop, a third of the way. With
    compensate_load (and the model-based load detector out of the way: the small model is millimetres
    off the dynamic rod) the planner sees the inputs move while the tip does not, stops the goal with a
    CONTACT_DETECTED event within a few samples of the tip meeting the sphere (as heard here: the first
    true sample on its surface), and stops pushing: after the detected point's command the only command
    is the run's own from the detector's window back (5 points: what the tip stood still over), held;
    over the next 0.5 s the tip moves at most as far as the path did over that window (the hold can
    release it from the sphere: some runs backed off 1.5-2.1 mm, most stayed stuck, 0.00 mm), and
    no sample is ever inside the sphere."""
    from contarm_bringup.clock_goals import sphere_on_path
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    from contarm_interfaces.msg import ArmEvent

    forward, workspace = small_forward_model
    processes.start_node("contarm_sim", "cosserat_node", label="sim",
                         params={"config": CONFIG, "rate": 1 / DT}).wait_for_log("dynamics in")
    processes.start_node("contarm_model", "narx_node", label="narx",
                         params={"forward_model": str(forward), "config": CONFIG}).wait_for_log("serving")
    processes.start_node("contarm_planner", "planner_node", label="planner",
                         params={**PLANNER, "load_allowed_error": 0.1}).wait_for_log("planning for")
    client = ActionClient(probe.node, TrackPath, "track_path", feedback_sub_qos_profile=reliable(1000))
    action_handshake(probe, client, REFUSED)
    heard = Heard(probe, "ee_position")
    events = probe.collector(ArmEvent, "events", reliable())
    sent = probe.collector(TendonCommand, "tendon_command", reliable(5000))
    n = 40
    open_loop, first = track(probe, client, circle_goal(workspace, n))
    assert open_loop.success, open_loop.message
    went, _ = heard.judge(open_loop, first)
    planned_open = np.array([vector(p) for p in open_loop.planned])
    path = np.where(np.isfinite(went.error), planned_open + went.error, planned_open)   # where the tip went
    centre, radius = sphere_on_path(path, n // 3)
    parameters = probe.node.create_client(SetParameters, "cosserat/set_parameters")
    probe.wait_for_service(parameters)

    def obstacle(values):
        return SetParameters.Request(parameters=[Parameter(name="obstacle", value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[float(v) for v in values]))])

    assert probe.call(parameters, obstacle([*centre, radius])).results[0].successful
    probe.spin_for(1.5)                    # the rod rings down after the open-loop goal
    try:
        result, contact_first = track(probe, client, circle_goal(workspace, n, compensate_load=True), timeout=60.0)
        probe.spin_for(0.5)
        held_until = probe.node.get_clock().now().nanoseconds * 1e-9
    finally:
        probe.call(parameters, obstacle([0.0, 0.0, 0.0, 0.0]))
    assert not result.success and "contact detected at point" in result.message, result.message
    assert any(e.kind == ArmEvent.KIND_CONTACT_DETECTED for e in events), [e.message for e in events]
    detected = int(result.message.split("contact detected at point ")[1].split(";")[0])
    samples = np.array(heard.positions)
    during = samples[(samples[:, 0] >= contact_first) & (samples[:, 0] < held_until)]
    depth = np.linalg.norm(during[:, 1:] - centre, axis=1) - radius
    assert depth.min() > -1e-4, depth.min()                          # never inside the rigid sphere
    on = np.flatnonzero(depth < 1e-4)
    assert len(on), "the tip never met the sphere"
    onset = int((during[on[0], 0] - contact_first) // DT)            # the point in effect when it met it
    # the detector judges motion over its window (5 samples): detected within a window and a few of meeting it
    assert 0 <= detected - onset <= 10, (onset, detected)
    # the push stopped: the run's commands up to the detected point, then only the one from the window back
    window = 5                                                       # planner_node's contact_window
    run = [m for m in sent if seconds(m.header.stamp) >= contact_first - 1e-6]
    assert len(run) >= detected + 2, (len(run), detected)
    hold = np.array(run[detected - window].values)
    assert all(np.allclose(m.values, hold, atol=1e-9) for m in run[detected + 1:]), [
        np.round(m.values, 4).tolist() for m in run[detected - window:]]
    after = during[during[:, 0] >= contact_first + (detected + 1) * DT, 1:]
    motion = np.max(np.linalg.norm(after - after[0], axis=1))
    planned = np.array([vector(p) for p in result.planned])
    backed_off = np.linalg.norm(planned[detected] - planned[detected - window])   # [m] the window's travel
    # held where the hold puts it, not pushed on or sent elsewhere (the setup's figures in the message)
    assert motion <= backed_off, (motion, backed_off, onset, detected, centre.round(4).tolist(),
                                  path[n // 3:n // 3 + 2].round(4).tolist())
    print(f"contact on the clock: the tip on the sphere from point {onset}, detected at {detected}, "
          f"{1000 * motion:.2f} mm of motion over the 0.5 s hold (the window's path {1000 * backed_off:.1f} mm)")
