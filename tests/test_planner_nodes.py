"""planner_node at the topic level: plan_path and track_path against cosserat_node + narx_node
(a small model trained in the test), bad requests, cancel."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from contarm_planner.cases import ring_height, shell_height
from geometry_msgs.msg import Point, PointStamped, PoseStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.action import ActionClient
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import action_handshake, fifo_permitted, fifo_threads, reliable
from visualization_msgs.msg import MarkerArray

from contarm_interfaces.action import TrackPath
from contarm_interfaces.msg import ArmEvent, Obstacle, PathSpec, TendonCommand
from contarm_interfaces.srv import PlanPath

pytestmark = pytest.mark.topic
CONFIG = "roboarm_1section"
RADIUS = 0.02  # the 1-section arm's training data covers r <= ~30 mm densely
FAST = {"approach_time": 0.1, "settle_time": 0.1, "ik_tolerance": 0.0005}


@pytest.fixture
def forward_model(small_forward_model):
    return small_forward_model


def start_graph(processes, forward, pace="measurement"):
    processes.start_node("contarm_sim", "cosserat_node", label="sim",
                         params={"config": CONFIG, "lockstep": True, "dynamics": False}).wait_for_log("simulating")
    processes.start_node("contarm_model", "narx_node", label="narx",
                         params={"forward_model": str(forward), "config": CONFIG}).wait_for_log("serving")
    return processes.start_node("contarm_planner", "planner_node", label="planner",
                                params={"config": CONFIG, "pace": pace, "ik_sequence": True, **FAST})


@pytest.fixture
def graph(processes, probe, forward_model):
    forward, workspace = forward_model
    planner = start_graph(processes, forward)
    planner.wait_for_log("planning for")
    plan = probe.node.create_client(PlanPath, "plan_path")
    probe.wait_for_service(plan)
    track = ActionClient(probe.node, TrackPath, "track_path", feedback_sub_qos_profile=reliable())
    action_handshake(probe, track, REFUSED)
    return plan, track, workspace


REFUSED = TrackPath.Goal(spec=PathSpec(type=PathSpec.TYPE_CIRCLE, radius=-1.0))   # refused at once


def point(v):
    return Point(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def circle_spec(workspace, n=30):
    spec = PathSpec(type=PathSpec.TYPE_CIRCLE, radius=RADIUS, num_points=n)
    spec.center = point([0.0, 0.0, ring_height(workspace, RADIUS)])
    return spec


FEEDBACK_TOPIC = "track_path/_action/feedback"


def feedback_tap(probe) -> list:
    """Every TrackPath feedback message on the action's feedback topic, heard by a subscription of this
    test's own (reliable, deep, matched before any goal; one per probe). rclpy's ActionClient drops
    feedback it takes after the goal's result (a separate DDS stream): at nice 19 on a loaded CI
    machine it took the result with 44 of 60 feedbacks still queued, though every one had arrived."""
    if not hasattr(probe, "track_feedback"):
        probe.track_feedback = probe.collector(TrackPath.Impl.FeedbackMessage, FEEDBACK_TOPIC, reliable(5000))
        probe.wait_for_matched_publishers(FEEDBACK_TOPIC)
        probe.spin_for(0.2)   # our reader matched by the server's writer too, not only the other way round
    return probe.track_feedback


def run_goal(probe, track, goal, timeout=120.0, on_feedback=None, cancel_after=None):
    """The goal's result and every feedback of it, in the order published (from `feedback_tap`);
    `on_feedback` and `cancel_after` see the action client's feedback as it comes."""
    tap = feedback_tap(probe)
    feedback = []

    def collect(msg):
        feedback.append(msg.feedback)
        if on_feedback:
            on_feedback(msg.feedback)

    sent = track.send_goal_async(goal, feedback_callback=collect)
    probe.spin_until(lambda: sent.done(), 20.0, "goal response")
    handle = sent.result()
    assert handle.accepted
    if cancel_after is not None:
        probe.spin_until(lambda: len(feedback) >= cancel_after, timeout, "feedback before cancel")
        canceled = handle.cancel_goal_async()
        probe.spin_until(lambda: canceled.done(), 20.0, "cancel response")
    result = handle.get_result_async()
    probe.spin_until(lambda: result.done(), timeout, "track_path result")
    done = result.result().result
    goal_id = bytes(handle.goal_id.uuid)

    def of_this_goal():
        return [m.feedback for m in tap if bytes(m.goal_id.uuid) == goal_id]

    # feedback travels on its own topic: the last points' may land after the result
    deadline = time.monotonic() + 5.0
    while len(of_this_goal()) < done.points_sent and time.monotonic() < deadline:
        probe.spin_for(0.05)
    return done, of_this_goal()


@pytest.mark.untimed
def test_plan_path_circle_and_obstacle_line(graph, probe):
    plan, _, workspace = graph
    response = probe.call(plan, PlanPath.Request(spec=circle_spec(workspace)), timeout=120.0)
    assert response.success, response.message
    assert len(response.path.poses) == 30 and len(response.commands) == 30
    assert response.path.header.frame_id == "contarm_base"
    assert max(response.predicted_errors) < 0.002
    assert math.isinf(response.min_clearance)
    values = np.array([c.values for c in response.commands])
    assert np.all(values >= 0.05 - 1e-9) and np.all(values <= 4.0 + 1e-9)

    # a line across the workspace with an obstacle on it: planned around, clear of the zone
    a, b = np.array([-0.02, -0.01]), np.array([0.02, 0.01])
    start = [*a, shell_height(workspace, a)]
    target = [*b, shell_height(workspace, b)]
    center = [0.0, 0.0005, shell_height(workspace, np.zeros(2))]
    request = PlanPath.Request(spec=PathSpec(type=PathSpec.TYPE_LINE, start=point(start), target=point(target),
                                             num_points=40),
                               obstacles=[Obstacle(id="ball", center=point(center), diameter=0.004,
                                                   safety_width=0.003)])
    response = probe.call(plan, request, timeout=120.0)
    assert response.success, response.message
    assert len(response.control_points) == 1 and response.min_clearance >= 0
    pts = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in response.path.poses])
    assert np.min(np.linalg.norm(pts - center, axis=1)) >= 0.005 - 1e-9


BAD_PLAN_REQUESTS = [
    (PathSpec(type=PathSpec.TYPE_CIRCLE, radius=0.0), [], "radius"),
    (PathSpec(type=PathSpec.TYPE_LINE, start=Point(x=math.nan), target=Point(x=0.1)), [], "not finite"),
    (PathSpec(type=PathSpec.TYPE_LINE, start=Point(x=0.0, z=0.29), target=Point(x=0.01, z=0.29)),
     [Obstacle(id="o", center=Point(x=0.0, z=0.29), diameter=0.01, safety_width=0.0)], "start lies inside"),
    (PathSpec(type=PathSpec.TYPE_CIRCLE, radius=0.05, center=Point(z=-0.5)), [], "workspace"),
    (PathSpec(type=9), [], "unknown path type"),
]


@pytest.mark.untimed
def test_bad_plans_unreachable_paths_and_bad_goals_are_refused(graph, probe):
    """On one planner: each bad plan_path request refused with its reason named, reachability checked
    whatever the flag and named in the user's terms, each bad track_path goal refused."""
    plan, _, _ = graph
    for spec, obstacles, words in BAD_PLAN_REQUESTS:
        response = probe.call(plan, PlanPath.Request(spec=spec, obstacles=obstacles), timeout=60.0)
        assert not response.success and words in response.message, (words, response.message)
    check_reachability(graph, probe)
    check_bad_goals(graph, probe)


@pytest.mark.untimed
def test_track_path_open_and_closed_loop(graph, probe):
    _, track, workspace = graph
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    paths = probe.collector(PathMsg, "planned_path", latched)
    markers = probe.collector(MarkerArray, "obstacles", latched)
    events = probe.collector(ArmEvent, "events", reliable())
    commands = probe.collector(TendonCommand, "tendon_command", reliable())
    for closed in (False, True):
        result, feedback = run_goal(probe, track, TrackPath.Goal(spec=circle_spec(workspace, n=60),
                                                                 closed_loop=closed))
        assert result.success, result.message
        assert result.points_sent == 60 and len(result.measured) == 60
        # every point's feedback, in order, as published (heard on the feedback topic itself: rclpy's
        # action client drops what it takes after the result, 44 of 60 once in CI at nice 19)
        indices = [f.index for f in feedback]
        assert indices == list(range(60)), indices
        assert result.arm_length == pytest.approx(0.295)
        worst = max(result.max_abs_error_percent.x, result.max_abs_error_percent.y, result.max_abs_error_percent.z)
        print(f"closed loop {closed}: max error {worst:.3f} % L")
        assert 0 < worst < 1.0, worst  # a small model, a 20 mm circle: within 1 % of L (3 mm)
        assert result.rms_error.x <= result.max_abs_error.x
        # each point's feedback carries the stamp its command was sent with (pairs with ee_position)
        sent_stamps = {(c.header.stamp.sec, c.header.stamp.nanosec) for c in commands}
        assert all((f.command.header.stamp.sec, f.command.header.stamp.nanosec) in sent_stamps for f in feedback)
    probe.spin_until(lambda: paths and markers, 10.0, "planned_path and obstacles")
    assert len(paths[-1].poses) == 60
    # the finished event is published just before the result; on a loaded machine it may land after it
    probe.spin_until(lambda: [e.kind for e in events].count(ArmEvent.KIND_PATH_FINISHED) >= 2, 10.0,
                     "both path-finished events")
    kinds = [e.kind for e in events]
    assert kinds.count(ArmEvent.KIND_PATH_STARTED) == 2 and kinds.count(ArmEvent.KIND_PATH_FINISHED) == 2
    assert all(c.mode == TendonCommand.MODE_TENSION and len(c.values) == 3 for c in commands)


def check_reachability(graph, probe):
    plan, _, workspace = graph
    start = [0.0, 0.0, ring_height(workspace, RADIUS)]
    far = PathSpec(type=PathSpec.TYPE_LINE, start=point(start), target=point([0.0, 2.0, 0.3]), num_points=100)
    for skip in (True, False):
        response = probe.call(plan, PlanPath.Request(spec=far, skip_tendons=skip), timeout=60.0)
        assert not response.success, response.message
        assert response.message.startswith("unreachable: the target (0.0, 2000.0, 300.0) mm is "), response.message
        assert "mm from the trained workspace" in response.message
    circle = PathSpec(type=PathSpec.TYPE_CIRCLE, radius=0.05, center=point([0.0, 0.0, -0.5]), num_points=20)
    response = probe.call(plan, PlanPath.Request(spec=circle, skip_tendons=True), timeout=60.0)
    assert not response.success and "point 0 of the path" in response.message, response.message
    ok = probe.call(plan, PlanPath.Request(spec=circle_spec(workspace), skip_tendons=True), timeout=60.0)
    assert ok.success and not ok.commands, ok.message


@pytest.mark.untimed
def test_inverse_kinematics_above_its_tolerance_is_no_success(graph, probe):
    """narx_node with only a forward model, asked without refinement: the rest input is 10s of mm off."""
    from contarm_interfaces.srv import InverseKinematics

    _, _, workspace = graph
    ik = probe.node.create_client(InverseKinematics, "inverse_kinematics")
    probe.wait_for_service(ik)
    edge = workspace[np.argmax(np.linalg.norm(workspace[:, :2], axis=1))]
    response = probe.call(ik, InverseKinematics.Request(targets=[point(edge)], refine=False, tolerance=0.001))
    assert not response.success and "above the tolerance 1.000 mm" in response.message, response.message
    assert len(response.commands) == 1 and response.predicted_errors[0] > 0.001   # still filled
    refined = probe.call(ik, InverseKinematics.Request(targets=[point(edge)], refine=True, tolerance=0.001))
    assert refined.success == (refined.predicted_errors[0] <= 0.001), refined.message


def check_bad_goals(graph, probe):
    _, track, workspace = graph
    result, _ = run_goal(probe, track, TrackPath.Goal(spec=PathSpec(type=PathSpec.TYPE_CIRCLE, radius=-1.0)))
    assert not result.success and "radius" in result.message
    goal = TrackPath.Goal(spec=circle_spec(workspace), sample_time=-1.0)
    result, _ = run_goal(probe, track, goal)
    assert not result.success and "sample_time" in result.message
    path = PathMsg()
    path.poses = [PoseStamped() for _ in range(3)]
    bad = TrackPath.Goal(path=path, commands=[TendonCommand(values=[99.0, 0.1, 0.1])] * 3)
    result, _ = run_goal(probe, track, bad)
    assert not result.success and "outside" in result.message
    for goal, words in ((TrackPath.Goal(spec=circle_spec(workspace), input_shaping="zx"), "input_shaping must be"),
                        (TrackPath.Goal(spec=circle_spec(workspace), input_shaping="zvd", closed_loop=True),
                         "open loop only"),
                        (TrackPath.Goal(spec=circle_spec(workspace), residual_time=-1.0), "residual_time"),
                        # this graph's model has no output feedback: its step response does not ring
                        (TrackPath.Goal(spec=circle_spec(workspace), input_shaping="zv"), "no mode to shape against")):
        result, _ = run_goal(probe, track, goal)
        assert not result.success and words in result.message, (words, result.message)


def test_cancel_holds_the_last_command(processes, probe, forward_model):
    forward, workspace = forward_model
    start_graph(processes, forward, pace="clock").wait_for_log("planning for")
    track = ActionClient(probe.node, TrackPath, "track_path", feedback_sub_qos_profile=reliable())
    action_handshake(probe, track, REFUSED)
    commands = probe.collector(TendonCommand, "tendon_command", reliable())
    goal = TrackPath.Goal(spec=circle_spec(workspace, n=100), sample_time=0.03)
    result, feedback = run_goal(probe, track, goal, cancel_after=10)
    assert result.canceled and not result.success
    assert 10 <= result.points_sent < 100
    sent = len(commands)
    probe.spin_for(0.5)
    assert len(commands) == sent  # nothing more is sent: the arm holds the last command


def test_a_goal_waits_for_the_arm_to_listen_and_is_refused_without_one(processes, probe, forward_model):
    """Commands sent before discovery matched the arm's reader are lost to it (the approach went unseen
    and the path started from wherever the arm was: 1.5 % L instead of 0.08 % L in this test's circle,
    1 run in 3): the planner starts a goal only once an arm subscribes tendon_command."""
    forward, workspace = forward_model
    processes.start_node("contarm_model", "narx_node", label="narx",
                         params={"forward_model": str(forward), "config": CONFIG}).wait_for_log("serving")
    processes.start_node("contarm_planner", "planner_node", label="planner",
                         params={"config": CONFIG, "pace": "measurement", "arm_wait": 1.0, **FAST}
                         ).wait_for_log("planning for")
    track = ActionClient(probe.node, TrackPath, "track_path", feedback_sub_qos_profile=reliable())
    action_handshake(probe, track, REFUSED)
    result, feedback = run_goal(probe, track, TrackPath.Goal(spec=circle_spec(workspace, n=20)))
    assert not result.success and "no arm listens" in result.message, result.message
    assert not feedback


def start_clock_graph(processes, probe, forward, **planner):
    """cosserat_node (its default dynamic rod) on its own 33 Hz clock, narx_node, planner_node in clock
    pace with `planner` parameters; returns the track_path client, handshaken."""
    processes.start_node("contarm_sim", "cosserat_node", label="sim",
                         params={"config": CONFIG, "rate": 1 / 0.03}).wait_for_log("dynamics in")
    processes.start_node("contarm_model", "narx_node", label="narx",
                         params={"forward_model": str(forward), "config": CONFIG}).wait_for_log("serving")
    planner_process = processes.start_node("contarm_planner", "planner_node", label="planner",
                                           params={"config": CONFIG, "pace": "clock", **FAST, **planner})
    planner_process.wait_for_log("planning for")
    track = ActionClient(probe.node, TrackPath, "track_path", feedback_sub_qos_profile=reliable())
    action_handshake(probe, track, REFUSED)
    return track, planner_process


def test_clock_pace_reports_its_gaps_never_bursts_and_never_holds_the_arm_for_a_replan(processes, probe,
                                                                                         forward_model):
    """Against cosserat_node (the dynamic rod, its default) on its own 33 Hz clock. A circle: the
    result's largest command gap is the one the commands' own stamps show, consecutive commands are never closer than a quarter
    sample (a stall is not caught up in a burst; a gap above 1.5 samples comes with a schedule slip),
    each point's measurement is a sample of the simulator's stamped between its command and the next
    (late ones matched by stamp, as this test hears them itself), and the points without one are
    counted (as many as the result's NaN points). Then a
    10 g tip mass put on mid-path with compensate_load: detected, and its re-plan runs beside the
    loop, so the command stream never stops for it (before: a hold of the inverse model's solve
    time)."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    forward, workspace = forward_model
    track, planner = start_clock_graph(processes, probe, forward)
    commands = probe.collector(TendonCommand, "tendon_command", reliable(1000))
    arrivals = []   # [ns] on the ROS clock, with each command's stamp
    probe.node.create_subscription(TendonCommand, "tendon_command", lambda c: arrivals.append(
        (probe.node.get_clock().now().nanoseconds, c.header.stamp.sec * 10 ** 9 + c.header.stamp.nanosec)),
        reliable(1000))
    positions = probe.collector(PointStamped, "ee_position", reliable(1000))
    events = probe.collector(ArmEvent, "events", reliable())
    # the planner's threads under SCHED_FIFO as the kernel shows them: the ee_position listener's at rest,
    # the command stream's too during a goal (its executor worker, given back after it)
    permitted = fifo_permitted(40)
    streaming = []
    at_rest = fifo_threads(planner.pid)
    result, _ = run_goal(probe, track, TrackPath.Goal(spec=circle_spec(workspace, n=40), sample_time=0.03),
                         on_feedback=lambda fb: fb.index == 20 and streaming.append(fifo_threads(planner.pid)))
    assert result.success, result.message
    probe.spin_for(0.3)
    after = fifo_threads(planner.pid)
    if permitted:
        assert at_rest == [40] and streaming == [[40, 40]] and after == [40], (at_rest, streaming, after)
    else:
        assert at_rest == after == [] and streaming == [[]], (at_rest, streaming, after)
        planner.wait_for_log("track_path's command stream: SCHED_FIFO 40 not permitted")
    stamps = np.array([c.header.stamp.sec + 1e-9 * c.header.stamp.nanosec for c in commands])
    gaps = np.diff(stamps)
    assert len(stamps) >= 40 + 6                   # approach, settle and the path's 40 points
    # the stamps are the schedule's instants (plus command_lead), so a gap in the schedule (a slip) shows in
    # the sends the result measures (which a late send can only widen)
    assert result.max_command_gap >= gaps.max() - 0.003, (gaps.max(), result.max_command_gap)
    assert gaps.min() > 0.03 / 4, gaps.min()
    assert result.max_command_gap <= 1.5 * 0.03 or result.schedule_slips >= 1
    # each command stamped command_lead (10 ms by default) after the instant its schedule sent it at: the
    # path's stamps lie on the schedule's 30 ms grid whatever the sends' jitter (off it only where the
    # schedule slipped, by whole samples), never more than the lead ahead of their arrival here (but the
    # point a slip re-timed, sent now for its new slot: up to half a sample more), and most arrive before
    # their stamp (CI, loaded: a median of 4.8 ms ahead), so delivery jitter does not decide which of
    # the arm's samples acts on them
    path = np.diff(np.sort(stamps)[-40:])
    assert np.sum(np.abs(path - 0.03) > 2e-4) <= result.schedule_slips, (path, result.schedule_slips)
    ahead = np.array([stamp - arrival for arrival, stamp in arrivals]) * 1e-6   # [ms]
    assert len(ahead) >= 40 and np.all(ahead <= 10.0 + 15.0) and np.median(ahead) > 0.0, \
        np.percentile(ahead, [0, 50, 100])
    assert np.sum(ahead > 10.0) <= result.schedule_slips, (np.sort(ahead)[-5:], result.schedule_slips)
    measured = np.array([[p.x, p.y, p.z] for p in result.measured])
    assert result.points_unmeasured == int(np.sum(np.isnan(measured[:, 0])))
    # every point's measurement is the simulator's sample stamped between its command and the next
    # (by stamp, late ones included): matched against what this test heard itself
    heard = sorted(((p.header.stamp.sec * 10 ** 9 + p.header.stamp.nanosec, vector(p.point)) for p in positions),
                   key=lambda item: item[0])
    sent = sorted(c.header.stamp.sec * 10 ** 9 + c.header.stamp.nanosec for c in commands)[-40:]
    # cosserat_node's writer keeps 10 samples (KEEP_LAST, reliable): a reader stalled longer than that on a
    # loaded machine loses samples, this test's as well as the planner's, so a measurement this test did not
    # hear is judged by the gap in the simulator's 30 ms sample train around its interval
    heard_stamps = np.array([stamp for stamp, _ in heard])
    missed = []
    for k, (start, end) in enumerate(zip(sent, sent[1:] + [2 * sent[-1] - sent[-2]])):
        inside = [xyz for stamp, xyz in heard if start <= stamp < end]
        if np.isnan(measured[k, 0]):
            assert not inside or k >= 37, k   # the last points' samples may come after the result
        elif not any(np.abs(measured[k] - xyz).max() < 1e-12 for xyz in inside):
            # one of them (the planner took the newest at its deadline; another may follow before the next
            # send), unless this test lost the window's sample: then the train has a hole beside it
            near = heard_stamps[(heard_stamps >= start - 0.03e9) & (heard_stamps < end + 0.03e9)]
            lost = len(near) < 2 or np.diff(np.concatenate(([start - 0.03e9], near, [end + 0.03e9]))).max() > 0.045e9
            assert lost, (k, measured[k], inside)
            missed.append(k)
    assert len(missed) <= 5, missed
    print(f"circle: largest gap {result.max_command_gap * 1000:.1f} ms, {result.schedule_slips} slips, "
          f"{result.points_unmeasured} of 40 points unmeasured, {result.points_measured_late} measured late, "
          f"{len(missed)} samples this test lost")

    parameters = probe.node.create_client(SetParameters, "cosserat/set_parameters")
    probe.wait_for_service(parameters)
    mass = SetParameters.Request(parameters=[Parameter(name="tip_mass", value=ParameterValue(
        type=ParameterType.PARAMETER_DOUBLE, double_value=0.01))])
    put_on = []

    def on_feedback(feedback):
        if feedback.index == 10 and not put_on:
            put_on.append(parameters.call_async(mass))

    events.clear()
    commands.clear()
    goal = TrackPath.Goal(spec=circle_spec(workspace, n=50), sample_time=0.03, compensate_load=True)
    loaded, _ = run_goal(probe, track, goal, on_feedback=on_feedback)
    probe.spin_for(0.3)
    kinds = [e.kind for e in events]
    assert put_on and ArmEvent.KIND_LOAD_DETECTED in kinds, (loaded.message, kinds)
    detected = events[kinds.index(ArmEvent.KIND_LOAD_DETECTED)]
    answered = [e for e in events[kinds.index(ArmEvent.KIND_LOAD_DETECTED):]
                if e.kind in (ArmEvent.KIND_LOAD_COMPENSATED, ArmEvent.KIND_INFO)]   # switched in, or refused
    assert answered, kinds

    def seconds(stamp):
        return stamp.sec + 1e-9 * stamp.nanosec

    # the re-plan ran beside the loop: commands went out between the detection and the switch-in
    # (solved in the loop, both events came out together with none between; the gap was then the
    # solve time: 188 ms here with this small model, 1-3 s with the demo's)
    t_detected, t_answered = seconds(detected.header.stamp), seconds(answered[0].header.stamp)
    between = [c for c in commands if t_detected < seconds(c.header.stamp) < t_answered]
    assert t_answered - t_detected >= 0.02 and between, (t_answered - t_detected, len(between))
    assert loaded.max_command_gap < 0.5, loaded.max_command_gap
    print(f"load: re-plan {(t_answered - t_detected) * 1000:.0f} ms with {len(between)} commands sent meanwhile; "
          f"largest command gap {loaded.max_command_gap * 1000:.0f} ms, {loaded.schedule_slips} slips")


def vector(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def rod_ringing_frequency(config, rest, pulled, dt=0.03, samples=100) -> float:
    """[Hz] the dynamic rod's own ringing after a step of the tensions (contarm_sim's DynamicRod in
    this process, the node's settings): from the mean-crossings of the tip's swing, nothing of the
    shaping code."""
    from contarm_sim.dynamics import DynamicRod, DynamicsSettings
    from contarm_sim.solver import Loads

    rod = DynamicRod(config, DynamicsSettings.from_config(config, time_step=dt / 6))
    rod.rest(Loads(rest))
    tips = np.array([[rod.step(Loads(pulled)) for _ in range(6)][-1].tip_position for _ in range(samples)])
    swing = tips[:, np.argmax(np.ptp(tips, axis=0))]
    crossings = np.flatnonzero(np.diff(np.sign(swing - swing[-30:].mean())) != 0)
    return (len(crossings) - 1) / (2 * (crossings[-1] - crossings[0]) * dt)


@pytest.mark.untimed
def test_input_shaping_leaves_less_vibration_after_a_fast_move_on_the_dynamic_rod(processes, probe,
                                                                                   small_dynamic_forward_model):
    """The one-section twin (cosserat_node's default dynamic rod, lockstep) with a forward model with
    output feedback: a tendon stepped over 3 samples. With input_shaping zvd the planner identifies
    the mode from the model (within 15 % of the rod's own ringing, counted in this test: 3.95 against 3.99 Hz), the move
    ends the ZVD shaper's length later (its closed form, the damped period), and the vibration left
    over the 2 s after it is under a third of the unshaped move's (run second, after a return to
    rest)."""
    from contarm_common.arm import load_config
    from contarm_sim.solver import Loads, StaticSolver

    config = load_config(CONFIG)
    processes.start_node("contarm_sim", "cosserat_node", label="sim",
                         params={"config": CONFIG, "lockstep": True, "rate": 1 / 0.03}).wait_for_log("dynamics in")
    processes.start_node("contarm_model", "narx_node", label="narx",
                         params={"forward_model": str(small_dynamic_forward_model), "config": CONFIG}
                         ).wait_for_log("serving")
    processes.start_node("contarm_planner", "planner_node", label="planner",
                         params={"config": CONFIG, "pace": "measurement", **FAST})
    track = ActionClient(probe.node, TrackPath, "track_path")
    action_handshake(probe, track, REFUSED)
    rest = np.full(3, config.actuation.pretension)
    pulled = np.array([1.0, rest[1], rest[2]])
    solver = StaticSolver(config)

    def goal_for(commands, **fields):
        path = PathMsg()
        for c in commands:
            pose = PoseStamped()
            pose.pose.position = point(solver.solve(Loads(c)).tip_position)
            path.poses.append(pose)
        return TrackPath.Goal(path=path, commands=[TendonCommand(values=list(c)) for c in commands],
                              sample_time=0.03, **fields)

    move = [rest + (pulled - rest) * min(1.0, k / 3) for k in range(6)]
    shaped, _ = run_goal(probe, track, goal_for(move, input_shaping="zvd", residual_time=2.0))
    assert shaped.success, shaped.message
    back, _ = run_goal(probe, track, goal_for([pulled] + [rest] * 3, input_shaping="zvd", residual_time=3.0))
    assert back.success, back.message
    plain, _ = run_goal(probe, track, goal_for(move, residual_time=2.0))
    assert plain.success, plain.message

    rod_frequency = rod_ringing_frequency(config, rest, pulled)
    print(f"rod {rod_frequency:.3f} Hz; model mode {shaped.mode_frequency:.3f} Hz zeta {shaped.mode_damping:.3f}; "
          f"left after the move [mm]: plain {np.round(1e3 * vector(plain.residual_vibration), 3)}, zvd "
          f"{np.round(1e3 * vector(shaped.residual_vibration), 3)} (+{shaped.shaping_delay:.3f} s)")
    assert abs(shaped.mode_frequency / rod_frequency - 1) < 0.15, (shaped.mode_frequency, rod_frequency)
    damped_period = 1 / (shaped.mode_frequency * math.sqrt(1 - shaped.mode_damping ** 2))
    assert shaped.shaping_delay == pytest.approx(damped_period, rel=1e-9)
    assert shaped.points_sent >= len(move) + int(damped_period / 0.03)
    assert math.isnan(plain.mode_frequency) and plain.shaping_delay == 0.0 and plain.points_sent == len(move)
    assert vector(plain.residual_vibration).max() > 1e-3        # unshaped, the rod rings by millimetres
    assert vector(shaped.residual_vibration).max() < vector(plain.residual_vibration).max() / 3


def test_iterative_learning_in_clock_pace_lowers_the_error_and_compensates_a_load_put_on_in_a_run(processes, probe,
                                                                                                 forward_model,
                                                                                                 tmp_path):
    """learning_runs on the dynamic rod (cosserat_node's default) on its own 33 Hz clock, the planner
    in clock pace: the quasi-static model's circle lags and rings on the dynamic arm; over five runs
    the learning (through the mode it measures on the arm) halves the largest error of the run on
    every axis that has one, judged here from what this test hears itself
    (each point's ee_position stamped between its command and the next). Commands stream every sample
    from the first approach to the last hold, between runs too (no gap above 1.5 samples but for a
    slip the result reports). Then, on the same graph, a load put on in a learned run
    (check_a_load_put_on_in_a_learned_run)."""
    forward, workspace = forward_model
    # the one-section arm rings at about 4 Hz (zeta ~0.14): 1 s of rest between runs lets it settle
    track, _ = start_clock_graph(processes, probe, forward, learning_rest=1.0, learning_record=str(tmp_path))
    commands = probe.collector(TendonCommand, "tendon_command", reliable(5000))
    positions = probe.collector(PointStamped, "ee_position", reliable(5000))
    refused, _ = run_goal(probe, track, TrackPath.Goal(spec=circle_spec(workspace, n=30), learning_runs=3,
                                                       closed_loop=True))
    assert not refused.success and "learning_runs" in refused.message
    runs, n = 5, 30
    for attempt in range(2):
        commands.clear()
        result, _ = run_goal(probe, track, TrackPath.Goal(spec=circle_spec(workspace, n=n), sample_time=0.03,
                                                          learning_runs=runs), timeout=180.0)
        assert result.success, result.message
        # a goal whose schedule slipped (the machine stalled the planner: it skipped points, so the runs are no
        # repetitions; seen once in CI, the last run 1.04 % L after 0.27) is run once more to judge the learning
        if result.schedule_slips == 0:
            break
        print(f"the schedule slipped {result.schedule_slips} time(s): the goal once more")
    probe.spin_for(0.3)
    per_run = np.array([vector(v) for v in result.run_max_abs_error_percent])
    assert per_run.shape == (runs, 3)
    # the mode measured on the arm (its ring-down after the first run): the rod rings at 3.99 Hz
    # (counted in the input-shaping test below)
    assert abs(result.mode_frequency / 3.99 - 1) < 0.25, result.mode_frequency
    stamps = np.array(sorted(c.header.stamp.sec * 10 ** 9 + c.header.stamp.nanosec for c in commands))
    gaps = np.diff(stamps) * 1e-9
    assert gaps.min() > 0.03 / 4 and (gaps.max() <= 1.5 * 0.03 or result.schedule_slips >= 1), \
        (gaps.min(), gaps.max(), result.schedule_slips)
    # the last run's points are the last n commands before the final hold: find them by value
    sent = np.array([c.values for c in sorted(commands, key=lambda c: (c.header.stamp.sec, c.header.stamp.nanosec))])
    planned = np.array([vector(p) for p in result.planned])
    heard = sorted(((p.header.stamp.sec * 10 ** 9 + p.header.stamp.nanosec, vector(p.point)) for p in positions),
                   key=lambda item: item[0])
    hold = max(3, int(round(FAST["settle_time"] / 0.03)))
    last_points = stamps[len(stamps) - hold - n:len(stamps) - hold]
    assert np.allclose(sent[len(sent) - hold - 1], sent[-1])          # the hold after the last point
    errors = []
    for k, (start, end) in enumerate(zip(last_points, list(last_points[1:]) + [last_points[-1] + 30_000_000])):
        inside = [xyz for stamp, xyz in heard if start <= stamp < end]
        if inside:
            errors.append(np.abs(inside[-1] - planned[k]))
    assert len(errors) >= 2 * n // 3        # the rod's clock against the planner's: a sample may fall outside
    own = np.max(errors, axis=0) / result.arm_length * 100
    first, last = per_run[0], per_run[-1]
    moving = first > 0.1        # the axes with something to learn
    assert np.any(moving), first
    assert np.all(last[moving] < first[moving] / 2), (per_run, result.schedule_slips, result.max_command_gap,
                                                      result.points_unmeasured, result.points_measured_late)
    assert np.all(own[moving] < first[moving] / 2 + 0.05), (own, per_run)   # the same, as heard here
    print(f"learning, max error per run [% L]: {np.round(per_run, 3).tolist()}; heard here, last run "
          f"{np.round(own, 3).tolist()}; lead {result.learning_lead} samples; largest gap {gaps.max() * 1000:.1f} ms")
    check_a_load_put_on_in_a_learned_run(probe, track, workspace, tmp_path)   # on the same graph (its start: 10 s)


def check_a_load_put_on_in_a_learned_run(probe, track, workspace, record_dir):
    """compensate_load with learning_runs on the dynamic rod on its clock, the planner in clock pace: the
    quasi-static model is millimetres off on the dynamic arm (a detector against it would fire with no
    load), so a load is judged against where the run before put the tip. Three runs, a 30 g tip mass
    put on a sixth of the way into the last: no load event before it, detected within a few samples of
    the simulator's answer, compensated (events), and the last third of the path's error under three
    quarters of what the mass does to the arm at rest (the statics solver's, at the last command). The
    commands stream every sample throughout. The run with the load is written to `learning_record`
    (the planner's parameter): a record that loads, whose commands are the last run's as this test heard
    them on tendon_command."""
    from contarm_common.arm import load_config, resolve_config_path
    from contarm_sim.solver import Loads, StaticSolver
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    events = probe.collector(ArmEvent, "events", reliable())
    commands = probe.collector(TendonCommand, "tendon_command", reliable(5000))
    parameters = probe.node.create_client(SetParameters, "cosserat/set_parameters")
    probe.wait_for_service(parameters)

    def tip_mass(value):
        return SetParameters.Request(parameters=[Parameter(name="tip_mass", value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=value))])

    assert probe.call(parameters, tip_mass(0.0)).results[0].successful   # matched before it counts (a first call waits)
    # 30 g: at the circle's tensions (about 0.64 N on the loaded tendon) 10 g sags the small arm 3.6 mm,
    # under the detector's 4 mm
    runs, n, MASS = 3, 40, 0.03
    state = {"run": 0, "index": -1, "future": None, "answered": None}

    def on_answer(_):
        state["answered"] = probe.node.get_clock().now().nanoseconds

    def on_feedback(feedback):   # the index starts again with each run
        if feedback.index < state["index"]:
            state["run"] += 1
        state["index"] = feedback.index
        if state["run"] == runs - 1 and feedback.index == n // 6 and state["future"] is None:
            state["requested"] = probe.node.get_clock().now().nanoseconds
            state["future"] = parameters.call_async(tip_mass(MASS))
            state["future"].add_done_callback(on_answer)

    try:
        result, _ = run_goal(probe, track, TrackPath.Goal(spec=circle_spec(workspace, n=n), sample_time=0.03,
                                                          learning_runs=runs, compensate_load=True),
                             on_feedback=on_feedback, timeout=180.0)
    finally:
        probe.call(parameters, tip_mass(0.0))
    assert result.success, result.message
    assert state["answered"] is not None, "the tip mass was not set"
    probe.spin_for(0.3)

    def ns(stamp):
        return stamp.sec * 10 ** 9 + stamp.nanosec

    load_events = [e for e in events if e.kind in (ArmEvent.KIND_LOAD_DETECTED, ArmEvent.KIND_LOAD_COMPENSATED,
                                                   ArmEvent.KIND_LOAD_REMOVED)]
    messages = [e.message for e in load_events]
    assert all(ns(e.header.stamp) > state["requested"] for e in load_events), messages   # none without a load
    assert [e.kind for e in load_events][:2] == [ArmEvent.KIND_LOAD_DETECTED, ArmEvent.KIND_LOAD_COMPENSATED], \
        messages
    delay = (ns(load_events[0].header.stamp) - state["answered"]) * 1e-9
    # the mass lowers the small rod's mode to about 2 Hz: its sag passes the detector's threshold (4 mm and
    # the runs' repeatability) within 0.1-0.2 s, then 3 samples in a row
    assert delay < 0.5, delay
    # what the mass does at rest, at the last command: the statics, with and without it
    last = np.array(sorted(commands, key=lambda c: ns(c.header.stamp))[-1].values)
    solver = StaticSolver(load_config(resolve_config_path(CONFIG)))
    sag = float(np.linalg.norm(solver.solve(Loads(last, tip_mass=MASS)).tip_position
                               - solver.solve(Loads(last)).tip_position))
    planned = np.array([vector(p) for p in result.planned])
    measured = np.array([vector(p) for p in result.measured])
    tail = np.linalg.norm(measured - planned, axis=1)[2 * n // 3:]
    # uncompensated the tip would sit a whole sag off and ring about it (the mass drops on at once); the
    # compensation's model of the arm is the unloaded mode (4 Hz; the mass brings it to about 2 Hz)
    assert np.nanmax(tail) < 0.75 * sag, (np.round(tail * 1000, 2), sag * 1000, messages)
    gaps = np.diff(np.array(sorted(ns(c.header.stamp) for c in commands))) * 1e-9
    assert gaps.max() <= 1.5 * 0.03 or result.schedule_slips >= 1, (gaps.max(), result.schedule_slips)
    from contarm_planner.learning import load_learning_record

    records = sorted(record_dir.glob("learning_record_*.npz"))
    assert len(records) == 1, records
    record = load_learning_record(records[0])
    heard = np.array([c.values for c in sorted(commands, key=lambda c: ns(c.header.stamp))])
    rows = len(record["commands"])
    # the last run's rows: the record's commands among the last ones heard, in order (its final hold after)
    tail_heard = heard[-(rows + 200):]
    first = int(np.argmin([np.abs(tail_heard[i:i + rows] - record["commands"]).max()
                           for i in range(len(tail_heard) - rows + 1)]))
    np.testing.assert_allclose(tail_heard[first:first + rows], record["commands"], atol=1e-9)
    assert record["onsets"].size >= 1 and record["config"] == load_config(resolve_config_path(CONFIG)).name
    print(f"load in a learned run: detected {delay * 1000:.0f} ms after the mass was set, {len(load_events)} load "
          f"events; the path's last third within {np.nanmax(tail) * 1000:.2f} mm (the mass sags the arm at rest "
          f"{sag * 1000:.2f} mm); largest gap {gaps.max() * 1000:.1f} ms")
