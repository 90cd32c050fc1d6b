"""planner_node: plans paths around obstacles and tracks them with the arm.

    ros2 run contarm_planner planner_node --ros-args -p config:=roboarm

Serves `plan_path` (contarm_interfaces/PlanPath) and the `track_path` action
(contarm_interfaces/TrackPath). Tendon sequences come from narx_node's
`inverse_kinematics`; closed-loop Jacobians from its `forward_kinematics`.
Tracking streams `tendon_command` at the sample time, reads `ee_position`
after each point, and publishes feedback per point, `planned_path` and the
`obstacles` markers (latched, for RViz) and `events` (path started/finished/
canceled, load detected/compensated/removed, contact detected). A cancel holds
the last command. One goal at a time: the arm has one end effector.
"""
from __future__ import annotations

import math
import os
import re
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np
import rclpy.duration
import rclpy.time
from contarm_common.realtime import FIFO_PRIORITY_MAX, CollectionPauses, normal_scheduling, request_fifo_priority
from contarm_common.ros.helper_thread import HelperNodeThread
from contarm_common.ros.node_main import log_at_severity, run_node
from contarm_common.ros.params import DYNAMIC, ParameterError, declare_validated
from geometry_msgs.msg import Point, PointStamped, PoseStamped, Vector3
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import Marker, MarkerArray

from contarm_interfaces.action import TrackPath
from contarm_interfaces.msg import ArmEvent, TendonCommand
from contarm_interfaces.srv import ForwardKinematics, InverseKinematics, PlanPath
from contarm_planner.avoidance import Obstacle, UnreachableError, check_clear, clearance
from contarm_planner.geometry import PathError
from contarm_planner.learning import (IterativeLearning, LoadOnRepeatedRun, learned_run_watch, save_learning_record,
                                     smoothing_half_width)
from contarm_planner.planning import LINE, POLYLINE, PathSpec, discretise
from contarm_planner.shaping import (SHAPERS, Shaper, identification_step, identify_mode, on_sample_clock,
                                     residual_amplitude, shape_path)
from contarm_planner import tracking
from contarm_planner.tracking import (LOAD_COMPENSATIONS, InverseUnavailable, TrackingSession, TrackingSettings,
                                      fill_by_stamp, finite_jacobians, perturbation_steps, schedule_origin,
                                      tracking_errors)

PACES = ("clock", "measurement")
# TrackingEvent kind -> ArmEvent kind and severity
TRACKING_EVENTS = {
    tracking.LOAD_DETECTED: (ArmEvent.KIND_LOAD_DETECTED, ArmEvent.SEVERITY_WARN),
    tracking.LOAD_COMPENSATED: (ArmEvent.KIND_LOAD_COMPENSATED, ArmEvent.SEVERITY_OK),
    tracking.LOAD_REMOVED: (ArmEvent.KIND_LOAD_REMOVED, ArmEvent.SEVERITY_OK),
    tracking.CONTACT_DETECTED: (ArmEvent.KIND_CONTACT_DETECTED, ArmEvent.SEVERITY_WARN),
    tracking.COMPENSATION_FAILED: (ArmEvent.KIND_INFO, ArmEvent.SEVERITY_ERROR),
}


RESULT_AFTER_FEEDBACK = 0.05   # [s] between a goal's last feedback and its result (_let_feedback_go)


class PlanError(RuntimeError):
    """A plan or a tracking step that cannot be done; the message goes to the caller."""


@dataclass
class Plan:
    points: np.ndarray        # (n, 3) [m]
    commands: np.ndarray      # (n, r) or (0, r) without tendons
    predicted: np.ndarray     # (n, 3) forward-model positions of the commands
    errors: np.ndarray        # (n,) |predicted - planned|
    control_points: np.ndarray
    length: float
    clearance: float


def _xyz(p) -> np.ndarray:
    return np.array([p.x, p.y, p.z], float)


def _point(v) -> Point:
    return Point(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _vector(v) -> Vector3:
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def spec_from_msg(msg) -> PathSpec:
    return PathSpec(type=int(msg.type), start=_xyz(msg.start), target=_xyz(msg.target),
                    waypoints=np.array([_xyz(w) for w in msg.waypoints]).reshape(-1, 3),
                    center=_xyz(msg.center), normal=_xyz(msg.normal), side_direction=_xyz(msg.side_direction),
                    radius=float(msg.radius), width=float(msg.width), height=float(msg.height),
                    num_points=int(msg.num_points))


def obstacles_from_msgs(msgs) -> list[Obstacle]:
    return [Obstacle(m.id or f"obstacle_{k}", _xyz(m.center), float(m.diameter), float(m.safety_width))
            for k, m in enumerate(msgs)]


def _unreachable_text(message: str, points: np.ndarray, names, what: str) -> str:
    """narx_node's answer about its target k, told in the user's terms: which point, where (mm), how far off."""
    found = re.search(r"target (\d+)", message)
    if not found or int(found.group(1)) >= len(points):
        return f"unreachable: {message}"
    k = int(found.group(1))
    name = names[k] if names is not None else f"point {k} of the {what}"
    where = "(" + ", ".join(f"{v * 1000:.1f}" for v in points[k]) + ") mm"
    outside = re.search(r"is ([\d.]+ mm from the trained workspace.*)$", message)
    if outside:
        return f"unreachable: the {name} {where} is {outside.group(1)}"
    short = re.search(r"largest predicted error ([\d.]+ mm).*(above the tolerance [\d.]+ mm)", message)
    if short:
        return f"unreachable: the {name} {where}: predicted error {short.group(1)}, {short.group(2)}"
    return f"unreachable: the {name} {where}: {message}"


class MeasurementListener(HelperNodeThread):
    """ee_position on a helper node with a single-threaded executor of its own, in a thread of its own
    (contarm_common.ros.helper_thread), started at once.

    The planner's MultiThreadedExecutor (threads for the long track_path goal, the services and the
    re-plans) dispatched a subscription's callback 30-60 ms late at the median and up to 2 s late
    (measured: a lockstep arm's answer waited for 33 ms median, 330 ms p90; 1.4 ms with a
    SingleThreadedExecutor), which made every point of a measurement-paced goal wait that long and
    a clock-paced goal miss its measurements; a sample handled late is a point without a measurement
    at its deadline, hence the priority. `topic`: the planner's resolved name."""

    def __init__(self, owner: Node, topic: str, callback, qos, priority: int = 0) -> None:
        super().__init__(owner, "measurements", "ee_position listener", priority)
        self.node.create_subscription(PointStamped, topic, callback, qos)
        self.start()


class PlannerNode(Node):
    def __init__(self) -> None:
        super().__init__("planner")
        p = declare_validated(self, {
            "config": ("roboarm", "arm configuration: tendons, tension limits, L", None),
            "sample_time": (0.03, "default time between path points [s]", (0.001, 10.0)),
            "pace": ("clock", "clock: one point per sample time; measurement: the next point as soon as the "
                     "point's ee_position arrives (a lockstep simulator runs faster than real time)",
                     lambda v: v in PACES or f"must be one of {PACES}"),
            "command_lead": (0.01, "clock pace: each command is stamped this long after the instant its schedule "
                             "sends it at [s] (a send a few ms late keeps its stamp); the arm "
                             "acts on a command at its first sample at or after the stamp (DESIGN.md, Stamps), so "
                             "delivery jitter below the lead does not change which of the arm's samples acts on "
                             "it and repeated runs repeat (0: stamped when sent, the sample after its arrival). "
                             "Keep it below half a sample time: the planner sends mid-way between the arm's ticks",
                             (0.0, 1.0)),
            "approach_time": (1.0, "ramp from the last command to the path's first [s]", (0.0, 60.0)),
            "settle_time": (0.5, "hold at the path's first point before tracking [s]", (0.0, 60.0)),
            "arm_wait": (10.0, "longest wait at a goal's start for an arm (a node publishing actuator_state) "
                         "to subscribe tendon_command [s]", (0.0, 600.0)),
            "measurement_timeout": (2.0, "longest wait for a point's ee_position with pace=measurement [s]",
                                    (0.001, 10.0)),
            "measurement_grace": (0.006, "clock pace: how long past a point's deadline (the next point's schedule) "
                                  "its ee_position is still waited for before the next command goes out without it "
                                  "[s], at most a fifth of the sample time (the command must still reach the arm's "
                                  "tick, half a sample after the schedule; the twin's samples come after the "
                                  "deadline when a load slows its solve)", (0.0, 0.05)),
            "ik_tolerance": (0.0005, "position tolerance asked of inverse_kinematics [m]", (1e-6, 0.1)),
            "ik_max_error": (0.002, "largest predicted error of a planned command the planner accepts when "
                             "inverse_kinematics could not refine to ik_tolerance [m]", (1e-6, 0.1)),
            "ik_sequence": (False, "ask inverse_kinematics for the sequence form (commands refined for the "
                            "model's dynamics between points) instead of settled points", None),
            "service_timeout": (120.0, "longest wait for a model service [s]", (0.1, 3600.0)),
            "detour": ("horizontal", "obstacle detours: horizontal (sideways, for a tip on a shell about z) or any "
                       "(the 3-D perpendicular through the obstacle centre)",
                       lambda v: v in ("horizontal", "any") or "must be 'horizontal' or 'any'"),
            "avoidance_margin": (0.1, "control points at (1 + margin) x the safety-zone radius", (0.0, 10.0)),
            "selection_weights": ([1.0, 1.0, 1.0], "weights of length, energy, smoothness in path selection",
                                  lambda v: (len(v) == 3 and all(x >= 0 for x in v)) or "needs 3 values >= 0"),
            "energy_points": (20, "path points whose tensions estimate a candidate's energy", (2, 1000)),
            "closed_loop_gain": (0.3, "integral gain of the closed-loop correction", (0.01, 1.5)),
            "learning_gain": (0.65, "iterative learning (track_path learning_runs): fraction of a run's error "
                              "corrected in the next run (in clock pace runs differ by the schedule's phase "
                              "against the arm's clock and by friction: a gain below 1 averages that out; the "
                              "twin's 100 mm circle at run 8: 0.40 / 0.55 / 0.33 % L at 0.5, 0.38 / 0.48 / 0.34 "
                              "at 0.65 and 0.8; with vision 0.38 / 0.50 / 0.34 at 0.65, 0.50 / 0.77 / 0.34 at 0.8)",
                              (0.01, 1.5)),
            "learning_lead": (-1, "iterative learning: the arm's lag behind its commands [samples] that the "
                              "corrections lead by; -1: estimated from the first run", (-1, 10)),
            "learning_mode": ("measured", "iterative learning: measured: the arm's first mode identified from "
                              "the first run's ring-down (the rest after it), the update the lifted one through "
                              "its response; none: the errors learned as they are (P-type, lead and filter)",
                              lambda v: v in ("measured", "none") or "must be 'measured' or 'none'"),
            "learning_bandwidth": (-1.0, "iterative learning: the corrections are learned below this frequency "
                                   "[Hz] (a zero-phase moving average; 0: no filter); -1: no filter with a "
                                   "measured mode (the lifted update has the arm's gain and phase there), 0.5 Hz "
                                   "without one (an error at a resonance learned with the quasi-static model's "
                                   "gain grows from run to run)", (-1.0, 100.0)),
            "learning_regularisation": (0.2, "iterative learning with a measured mode: mu of the lifted update, "
                                        "relative to its largest diagonal (larger: slower, safer; fast errors "
                                        "are chased less)", (1e-6, 100.0)),
            "learning_rest": (20.0, "iterative learning: the longest the last command is held between runs [s] "
                              "(each run must start from an arm at rest to repeat: on the twin, after 5 s a run "
                              "came 7-10 mm off the one before with the same commands, after 15 s 0.3 mm); the "
                              "rest ends sooner once the arm is still (learning_still)", (0.0, 120.0)),
            "learning_still": (0.001, "iterative learning: the rest between runs ends once the tip moved less than "
                               "this [m] (peak to peak of its 5-sample average) over the last second (and 1 s "
                               "has passed); 0: always the whole learning_rest", (0.0, 0.1)),
            "learning_run_up": (30, "iterative learning: samples before a run's first point whose commands "
                                "are learned too, so that the arm is moving when the path starts (about a period "
                                "of the arm's first mode: 0.9 s at 33 Hz)", (0, 300)),
            "learning_load_regularisation": (0.03, "iterative learning with compensate_load: mu of the load "
                                             "compensation's ringing cancellation, relative to its largest "
                                             "diagonal (0: the load's static offset only, no cancellation; "
                                             "smaller: faster cancellation with larger corrections, always within "
                                             "the tension limits; the twin's 10 g load in clock pace, x / y: 1.42-1.55 "
                                             "/ 0.92-0.96 % L at 0.03 in two runs; 0.01 rang up on the graph with the "
                                             "watch before (24 % L) and in a replay with an earlier form of its "
                                             "pendulum fit (12 % L); corrections up to about 3 times its sag at "
                                             "0.03 by scripts/load_bound.py)", (0.0, 100.0)),
            "load_tension_rate": (-1.0, "iterative learning with compensate_load: the fastest a tendon's "
                                  "tension may change under the load's compensation [N/s]; a larger step "
                                  "is spread over samples and the watch counts what was sent (the AX-12 turns "
                                  "no faster: asked more, the arm got less than the compensation's model of it "
                                  "assumed, and the shortfall was read as more load). -1: the arm file's "
                                  "servo speed through spool and spring (none without actuation.servo); 0: "
                                  "no limit", (-1.0, 1000.0)),
            "learning_record": ("", "iterative learning with compensate_load: a directory where each run in "
                                "which a load was seen is written (learning_record_<ns>.npz: the learner's path, "
                                "Jacobians and corrections, the commands sent, the measured tip, what the load "
                                "watch fitted and sent) for scripts/load_replay.py; empty: none",
                                lambda v: v == "" or os.path.isdir(v) or "must be empty or an existing directory"),
            "jacobian_step": (0.01, "input step of the finite-difference Jacobians [input unit]", (1e-6, 10.0)),
            "load_allowed_error": (0.004, "|X_real - X_est| above which a load is suspected [m] (settable at run "
                                   "time: read when a goal starts)", (1e-5, 1.0), DYNAMIC),
            "load_compensation": ("replan", "replan: aim the rest of the path off by the measured displacement, "
                                  "turned with the azimuth, and re-plan it (repeated while the error stays); "
                                  "offset: the paper's dT = T_sent - IK(X_real) added once",
                                  lambda v: v in LOAD_COMPENSATIONS or f"must be one of {LOAD_COMPENSATIONS}", DYNAMIC),
            "load_consecutive": (3, "samples in a row above the allowed error to detect a load", (1, 1000)),
            "load_watch_patience": (0.0, "clock pace: how long after a row's interval (its next command's stamp) the "
                                    "load watch still waits for the row's sample before it counts the row as "
                                    "missing [s], at least until 1-2 rows on (0: just that); the rows after it wait "
                                    "behind it (the watch sees them in order). Set it to cover the measurement's "
                                    "latency: with the simulated cameras a row's sample comes 60 ms after its "
                                    "command's stamp (median; p99 109, max 160: their 50 ms and stereo_node's "
                                    "work) and given up 3 rows on, about 50 ms after the interval, 5 % of rows "
                                    "went unseen by the watch, once 24 in a row while a load swung the tip 60 mm "
                                    "off (the demo's vision graph sets 0.15)", (0.0, 2.0)),
            "contact_window": (5, "samples over which contact (no motion) is judged", (1, 1000)),
            "contact_min_motion": (0.003, "expected motion over the window that makes contact testable [m]",
                                   (1e-5, 1.0)),
            "contact_moved_fraction": (0.2, "contact when the tip moves less than this fraction of the "
                                       "expected motion", (0.01, 0.99)),
            "frame_id": ("contarm_base", "frame of the published path and markers", lambda v: bool(v) or "empty"),
            "thread_priority": (40, "SCHED_FIFO priority of a goal's command stream and of the ee_position "
                                "listener (below a driver's 50 on the same machine, as ros2_control's controller "
                                "manager); 0: normal scheduling. The worker beside the stream (re-plans, the "
                                "learning's updates) runs at one below it while it works. Needs root, CAP_SYS_NICE or "
                                "`ulimit -r`; refused, the node warns and streams at normal priority",
                                (0, FIFO_PRIORITY_MAX)),
            "gil_switch_interval": (0.0005, "[s] the interpreter's thread switch interval (sys.setswitchinterval, "
                                    "for this process): how long the command stream's thread, wanting the GIL, "
                                    "waits at most for another thread (an executor's callbacks) to hand it over. At "
                                    "Python's 5 ms the twin graph's commands went out 4-9 ms late every few rows "
                                    "while the load watch worked; at 0.5 ms 0.12 ms median, 2.7 p90", (1e-5, 0.1)),
        })
        from contarm_common.arm import ConfigError, load_config

        try:
            self.config = load_config(p["config"])
        except ConfigError as error:
            raise ParameterError(f"parameter 'config': {error}") from None
        self.p = p
        sys.setswitchinterval(p["gil_switch_interval"])
        self.names = self.config.tendon_names
        act = self.config.actuation
        self.low = np.full(len(self.names), act.tension_min)
        self.high = np.full(len(self.names), act.tension_max)
        self.last_command = np.full(len(self.names), act.pretension)
        self.frame_id = p["frame_id"]

        group = ReentrantCallbackGroup()
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.command_pub = self.create_publisher(TendonCommand, "tendon_command", reliable)
        self.path_pub = self.create_publisher(Path, "planned_path", latched)
        self.marker_pub = self.create_publisher(MarkerArray, "obstacles", latched)
        self.event_pub = self.create_publisher(ArmEvent, "events", reliable)
        self.fk_client = self.create_client(ForwardKinematics, "forward_kinematics", callback_group=group)
        self.ik_client = self.create_client(InverseKinematics, "inverse_kinematics", callback_group=group)
        self.create_service(PlanPath, "plan_path", self._plan_path, callback_group=group)
        self._tracking = threading.Lock()
        self._position_cv = threading.Condition()
        self._position = np.full(3, np.nan)
        # [ns] the shortest interval between two ee_position stamps seen: the arm's sample period, at most
        # (a lost sample only lengthens an interval); None until two samples came
        self._arm_period_ns: int | None = None
        self._position_stamp = -1  # [ns] header stamp of the latest ee_position
        self._measurement_log: list | None = None   # (stamp [ns], position) of every ee_position of a goal
        self._point_stamps: list[int] = []          # [ns] each path point's command stamp, in order
        self._row_period_ns: int | None = None      # [ns] the goal's sample time: how long a row measures
        self._samples_timely = True
        self._marker_ids: list[str] = []
        self._send_times: list[float] | None = None   # [s] monotonic send time of each command of a goal
        self._send_lateness = 0.0   # [s] how long after its schedule the latest command went out
        self._replans = ThreadPoolExecutor(1, thread_name_prefix="replan")   # load re-plans beside the loop
        self._schedule_slips = 0
        # last: its thread spins at once, and an ee_position already on the wire is handled before this
        # constructor returns (created before the state above, the first callback raised AttributeError, the
        # listener's thread died with it and the planner heard no measurement again; seen in a CI run)
        self._measurements = MeasurementListener(self, self.resolve_topic_name("ee_position"), self._on_position,
                                                 reliable, priority=p["thread_priority"])
        self.add_on_set_parameters_callback(self._on_parameters)
        # feedback per point: a history deep enough that a slow client misses none of a path's points
        self.action = ActionServer(self, TrackPath, "track_path", execute_callback=self._execute,
                                   goal_callback=self._on_goal, cancel_callback=lambda _: CancelResponse.ACCEPT,
                                   callback_group=group,
                                   feedback_pub_qos_profile=QoSProfile(depth=1000,
                                                                      reliability=ReliabilityPolicy.RELIABLE))
        self.get_logger().info(f"planning for {self.config.name} ({len(self.names)} tendons, "
                               f"L = {self.config.length:.3f} m), pace {p['pace']}")

    # -- plumbing ------------------------------------------------------------------
    def _on_parameters(self, params) -> SetParametersResult:
        for param in params:
            if param.name == "load_allowed_error":
                if not (isinstance(param.value, float) and 1e-5 <= param.value <= 1.0):
                    return SetParametersResult(successful=False, reason="load_allowed_error must be within "
                                                                        "[1e-05, 1] m")
                continue
            if param.name != "load_compensation":
                return SetParametersResult(successful=False, reason=f"{param.name} is read-only")
            if param.value not in LOAD_COMPENSATIONS:
                return SetParametersResult(successful=False,
                                           reason=f"load_compensation must be one of {LOAD_COMPENSATIONS}")
        for param in params:
            self.p[param.name] = param.value  # read when the next goal starts
        return SetParametersResult(successful=True)

    def destroy_node(self) -> None:
        self._measurements.close()
        super().destroy_node()

    def _on_position(self, msg: PointStamped) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with self._position_cv:
            if self._measurement_log is not None:
                self._measurement_log.append((stamp, _xyz(msg.point)))
            if stamp > self._position_stamp >= 0 and (self._arm_period_ns is None or
                                                      stamp - self._position_stamp < self._arm_period_ns):
                self._arm_period_ns = stamp - self._position_stamp
            if stamp >= self._position_stamp:  # a late, older sample never replaces a newer one
                self._position, self._position_stamp = _xyz(msg.point), stamp
                self._position_cv.notify_all()

    def _event(self, kind: int, severity: int, message: str, values=()) -> None:
        event = ArmEvent(kind=kind, severity=severity, source=self.get_fully_qualified_name(), message=message,
                         tendon_names=self.names if len(values) == len(self.names) else [],
                         values=[float(v) for v in values])
        event.header.stamp = self.get_clock().now().to_msg()
        self.event_pub.publish(event)
        log_at_severity(self.get_logger(), severity, message)

    def _call(self, client, request, what: str):
        """A model service call from a worker thread; one resend on timeout (the calls are idempotent)."""
        timeout = self.p["service_timeout"]
        # as long as a call may take: on a loaded machine discovery of a node started beside this one took
        # over 10 s (CI: "not available" 1 s after narx_node said it was serving)
        if not client.wait_for_service(timeout_sec=timeout):
            raise PlanError(f"{what}: service {client.srv_name} is not available (is narx_node running?)")
        for attempt in range(2):
            done = threading.Event()
            future = client.call_async(request)
            future.add_done_callback(lambda _: done.set())
            if done.wait(timeout if attempt else min(timeout, max(5.0, timeout / 2))):
                return future.result()
            client.remove_pending_request(future)
        raise PlanError(f"{what}: no answer from {client.srv_name} within {timeout:g} s")

    def _command_msg(self, values: np.ndarray, stamp=None) -> TendonCommand:
        msg = TendonCommand(mode=TendonCommand.MODE_TENSION, names=self.names, values=[float(v) for v in values])
        msg.header.stamp = (stamp or self.get_clock().now()).to_msg()
        return msg

    def _ik(self, targets: np.ndarray, sequence: bool, what: str, names=None, max_error: float | None = None):
        """Tensions for the targets; UnreachableError naming the point (`names[k]`, else 'point k of
        the <what>') and how far off it is. A refinement that stops short of `ik_tolerance` is taken
        when its largest predicted error is at most `max_error` [m] (default `ik_max_error`)."""
        request = InverseKinematics.Request(targets=[_point(t) for t in targets], refine=True,
                                            sequence=bool(sequence), tolerance=self.p["ik_tolerance"])
        response = self._call(self.ik_client, request, what)
        errors = np.asarray(response.predicted_errors, float)
        refined_short = (not response.success and len(response.commands) == len(targets) and len(errors)
                         and errors.max() <= (self.p["ik_max_error"] if max_error is None else max_error))
        if not response.success and not refined_short:
            raise UnreachableError(_unreachable_text(response.message, targets, names, what))
        commands = np.array([c.values for c in response.commands], float)
        if commands.shape != (len(targets), len(self.names)) or response.commands[0].mode != TendonCommand.MODE_TENSION:
            raise PlanError(f"{what}: inverse_kinematics answered {commands.shape} values in mode "
                            f"{response.commands[0].mode}; the planner needs tensions for {len(self.names)} tendons")
        predicted = np.array([_xyz(p) for p in response.predicted_positions], float)
        return commands, predicted, np.asarray(response.predicted_errors, float)

    # -- planning --------------------------------------------------------------------
    def _check_reachable(self, points: np.ndarray, names) -> None:
        """UnreachableError when a point lies outside the model's trained workspace (a cheap
        unrefined query: only the workspace is judged here, not the precision)."""
        request = InverseKinematics.Request(targets=[_point(t) for t in points], refine=False, sequence=False,
                                            tolerance=1.0)
        response = self._call(self.ik_client, request, "reachability")
        if not response.success:
            raise UnreachableError(_unreachable_text(response.message, points, names, "path"))

    def plan(self, spec_msg, obstacle_msgs, skip_tendons: bool = False) -> Plan:
        spec = spec_from_msg(spec_msg)
        obstacles = obstacles_from_msgs(obstacle_msgs)
        if spec.type in (LINE, POLYLINE):
            # the user's own points first, by name (before candidate paths are searched)
            corners = np.array([spec.start] + (list(spec.waypoints) if spec.type == POLYLINE else [])
                               + [spec.target], float)
            if np.all(np.isfinite(corners)):   # (not finite: discretise names the point)
                self._check_reachable(corners, ["start"] + [f"waypoint {k}" for k in range(len(corners) - 2)]
                                      + ["target"])
        energy = None
        if not skip_tendons:
            def energy(points: np.ndarray) -> float:
                rows = np.unique(np.linspace(0, len(points) - 1, self.p["energy_points"]).round().astype(int))
                commands, _, _ = self._ik(points[rows], False, "energy of a candidate path")
                return float(np.sum(commands) * len(points) / len(rows))
        geometry = discretise(spec, obstacles, energy=energy, margin=self.p["avoidance_margin"],
                              weights=tuple(self.p["selection_weights"]), detour=self.p["detour"])
        points = geometry.points
        if skip_tendons:   # no tendon sequence, but the path must still be one the arm can reach
            self._check_reachable(points, None)
            commands = np.zeros((0, len(self.names)))
            predicted, errors = np.zeros((0, 3)), np.zeros(0)
        else:
            commands, predicted, errors = self._ik(points, self.p["ik_sequence"], "tendon sequence")
        return Plan(points, commands, predicted, errors, geometry.control_points, geometry.length,
                    geometry.clearance)

    def _path_msg(self, points: np.ndarray, stamp) -> Path:
        path = Path()
        path.header.stamp, path.header.frame_id = stamp, self.frame_id
        for p in points:
            pose = PoseStamped()
            pose.header = path.header
            pose.pose.position = _point(p)
            pose.pose.orientation.w = 1.0
            path.poses.append(pose)
        return path

    def _publish_plan(self, points: np.ndarray, obstacles) -> None:
        stamp = self.get_clock().now().to_msg()
        self.path_pub.publish(self._path_msg(points, stamp))
        markers = MarkerArray()
        clear = Marker(action=Marker.DELETEALL)
        clear.header.stamp, clear.header.frame_id = stamp, self.frame_id
        markers.markers.append(clear)
        for k, o in enumerate(obstacles):
            for layer, (diameter, alpha) in enumerate(((o.diameter, 0.9), (2 * o.zone_radius, 0.25))):
                m = Marker(ns="obstacles" if layer == 0 else "safety_zones", id=k, type=Marker.SPHERE,
                           action=Marker.ADD)
                m.header.stamp, m.header.frame_id = stamp, self.frame_id
                m.pose.position = _point(o.center)
                m.pose.orientation.w = 1.0
                m.scale = _vector([diameter] * 3)
                m.color.r, m.color.g, m.color.b, m.color.a = (0.8, 0.1, 0.1, alpha) if layer == 0 else \
                    (1.0, 0.6, 0.0, alpha)
                m.text = o.id
                markers.markers.append(m)
        self.marker_pub.publish(markers)

    def _plan_path(self, request, response):
        try:
            plan = self.plan(request.spec, request.obstacles, request.skip_tendons)
        except (PathError, UnreachableError, PlanError) as error:
            response.success, response.message = False, str(error)
            return response
        response.path = self._path_msg(plan.points, self.get_clock().now().to_msg())
        response.commands = [self._command_msg(c) for c in plan.commands]
        response.predicted_positions = [_point(p) for p in plan.predicted]
        response.predicted_errors = [float(e) for e in plan.errors]
        response.control_points = [_point(c) for c in plan.control_points]
        response.path_length, response.min_clearance = plan.length, plan.clearance
        response.success = True
        response.message = f"{len(plan.points)} points, {plan.length * 1000:.1f} mm" + (
            f", largest predicted error {plan.errors.max() * 1000:.3f} mm" if len(plan.errors) else "")
        return response

    # -- tracking ------------------------------------------------------------------------
    def _on_goal(self, goal) -> GoalResponse:
        if self._tracking.locked():
            self.get_logger().warning("rejected a track_path goal: already tracking")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _goal_plan(self, goal) -> tuple[Plan, list[Obstacle]]:
        obstacles = obstacles_from_msgs(goal.obstacles)
        if goal.path.poses:
            points = np.array([_xyz(p.pose.position) for p in goal.path.poses], float)
            if not np.all(np.isfinite(points)):
                raise PathError("the given path has non-finite points")
            if goal.commands:
                commands = np.array([c.values for c in goal.commands], float)
                if commands.shape != (len(points), len(self.names)):
                    raise PathError(f"{len(goal.commands)} commands of {commands.shape[1:]} values for "
                                    f"{len(points)} points and {len(self.names)} tendons")
                if any(c.mode != TendonCommand.MODE_TENSION for c in goal.commands):
                    raise PathError("the planner tracks tension-mode commands only")
                if not np.all(np.isfinite(commands)) or np.any(commands < self.low - 1e-9) or \
                        np.any(commands > self.high + 1e-9):
                    raise PathError(f"commands outside [{self.low[0]:g}, {self.high[0]:g}] N or not finite")
                predicted = self._steady_state(commands, "predicted positions")
                errors = np.linalg.norm(predicted - points, axis=1)
            else:
                commands, predicted, errors = self._ik(points, self.p["ik_sequence"], "tendon sequence")
            check_clear(points, obstacles)
            length = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
            return Plan(points, commands, predicted, errors, np.zeros((0, 3)), length,
                        clearance(points, obstacles)), obstacles
        return self.plan(goal.spec, goal.obstacles), obstacles

    def _steady_state(self, commands: np.ndarray, what: str) -> np.ndarray:
        """(n, 3) forward-model positions of held commands, from narx_node."""
        response = self._call(self.fk_client, ForwardKinematics.Request(
            evaluation=ForwardKinematics.Request.EVALUATE_STEADY_STATE,
            inputs=[self._command_msg(c) for c in commands]), what)
        if not response.success:
            raise PlanError(f"forward_kinematics: {response.message}")
        return np.array([_xyz(q) for q in response.positions])

    def _model_mode(self, commands: np.ndarray, dt: float):
        """The arm's first mode as the forward model has it: its free run (narx_node's sequence form)
        after the path's largest step of commands, held long enough to ring out."""
        try:
            before, after = identification_step(commands)
        except ValueError as error:
            raise PlanError(f"input_shaping: {error}") from None
        settle, samples = 150, 200
        inputs = [before] * settle + [after] * samples
        response = self._call(self.fk_client, ForwardKinematics.Request(
            evaluation=ForwardKinematics.Request.EVALUATE_SEQUENCE,
            inputs=[self._command_msg(c) for c in inputs]), "the model's step response")
        if not response.success:
            raise PlanError(f"forward_kinematics: {response.message}")
        positions = np.array([_xyz(q) for q in response.positions])[settle:]
        try:
            return identify_mode(positions, dt)
        except ValueError as error:
            raise PlanError(f"input_shaping: the forward model's step response shows no mode to shape against "
                            f"({error}); a model with output feedback (train --nb > 0) has the arm's ringing") \
                from None

    def _jacobians(self, commands: np.ndarray) -> np.ndarray:
        steps = perturbation_steps(commands, self.low, self.high, self.p["jacobian_step"])
        r = len(self.names)
        inputs = [commands[k] for k in range(len(commands))]
        for k in range(len(commands)):
            for i in range(r):
                moved = commands[k].copy()
                moved[i] += steps[k, i]
                inputs.append(moved)
        positions = self._steady_state(np.array(inputs), "closed-loop Jacobians")
        n = len(commands)
        return finite_jacobians(positions[:n], positions[n:].reshape(n, r, 3), steps)

    def _wait_for_arm(self, timeout: float) -> bool:
        """Until an arm (a node publishing actuator_state: cosserat_node, roboarm_node) subscribes
        tendon_command. Commands sent before discovery matched the arm's reader are lost to it: a
        path's approach went unseen and the tracking started from wherever the arm was."""
        state_topic = self.resolve_topic_name("actuator_state")
        deadline = time.monotonic() + timeout
        while True:
            arms = {(i.node_namespace, i.node_name) for i in self.get_publishers_info_by_topic(state_topic)}
            listening = {(i.node_namespace, i.node_name)
                         for i in self.get_subscriptions_info_by_topic(self.command_pub.topic_name)}
            if arms & listening:
                return True
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)

    def _send(self, values: np.ndarray, scheduled: float | None = None) -> int:
        """Publish a command; returns its stamp [ns]: only an ee_position stamped later measures it. In
        clock pace the stamp is `command_lead` after the instant the schedule sent it at (`scheduled`,
        monotonic [s]; default now): the instant it is to act, whether this send came on time, a few
        ms late (a late send stamped from its own time would land a sample later on the arm) or early (a
        point re-timed after a stall, _on_schedule)."""
        now = self.get_clock().now()
        sent = time.monotonic()
        if self._send_times is not None:   # taken with the stamp: a slow publish must not shift it
            self._send_times.append(sent)
        self._send_lateness = 0.0 if scheduled is None else sent - scheduled
        if self.p["pace"] == "clock":   # stamped for its schedule, sent late or (re-timed, _on_schedule) early
            ahead = self.p["command_lead"] - (0.0 if scheduled is None else sent - scheduled)
            now = now + rclpy.duration.Duration(nanoseconds=int(round(ahead * 1e9)))
        self.command_pub.publish(self._command_msg(values, now))
        self.last_command = np.asarray(values, float).copy()
        return now.nanoseconds

    def _on_schedule(self, t0: float, k: int, dt: float) -> float:
        """The schedule's origin for sending point k at t0 + k dt (tracking.schedule_origin: moved on by
        whole samples after a stall of over half a sample, counted in the result's schedule_slips), so that
        a stall is never caught up by commands sent back to back and the commands keep their phase to the
        arm's sample instants. Moved to `now` instead (before 2026-12-25), a stall of half a sample (the
        twin's graph, two rows after a load's detection: its fit beside the slower loaded solve) left every
        later command stamped just after an instant of the twin's, acting at the next: their samples came
        after each next command's deadline, 46 rows of one run, and the load watch saw each of them a row
        late. Re-timed by whole samples, one row's. Either way the arm holds a command a tick longer than
        the watch's rows say (the rows then lag the load's swing by a tick): of three runs with such a
        slip, two rang up (the plan over 4 times the static correction: 5.0 and 4.1 % L in x)."""
        t0, slipped = schedule_origin(t0, k, dt, time.monotonic())
        self._schedule_slips += int(slipped)
        return t0

    def _measure(self, sent_ns: int, deadline: float, pace: str) -> np.ndarray:
        """The latest ee_position stamped at or after the command (a lockstep simulator stamps its
        answer with the command's stamp): wait for the first one (measurement pace) or, in clock pace,
        until the deadline or the row's last sample, whichever comes first: one stamped within an arm
        sample period of the row's end (sent_ns + the goal's sample time; no later one can fall in the
        row, fill_by_stamp), so that what the row's measurement feeds (the load watch's fit: up to 12 ms
        on the twin at a detection) runs as the sample comes, not after the deadline in the 15 ms before
        the next command's tick (on the twin's graph a command computed there came after its tick once,
        acted a sample late, and the compensation rang up); with none by the deadline, up to
        `measurement_grace` more for the first fresh one (a load slows the twin's solve: its first rows'
        samples came after the deadline, and a compensation planned without them went out a row stale,
        3.5 % L), while the row before's came by then. NaN when none came; a late sample of an earlier
        command is never taken for this one."""
        with self._position_cv:
            if pace == "measurement":
                self._position_cv.wait_for(lambda: self._position_stamp >= sent_ns,
                                           timeout=max(0.0, deadline - time.monotonic()))
            else:
                row_end = sent_ns + self._row_period_ns if self._row_period_ns else None
                while time.monotonic() < deadline:
                    if row_end is not None and self._arm_period_ns is not None and \
                            self._position_stamp >= max(sent_ns, row_end - self._arm_period_ns):
                        break
                    self._position_cv.wait(timeout=max(0.0, deadline - time.monotonic()))
                # none yet: a grace past the deadline, while the arm's samples come within it (a camera's,
                # 50 ms late, never do: waited for every row, it only made each next command later)
                if self._position_stamp < sent_ns and self._row_period_ns and self._samples_timely:
                    grace = min(self.p["measurement_grace"], 0.2 * self._row_period_ns * 1e-9)
                    self._position_cv.wait_for(lambda: self._position_stamp >= sent_ns,
                                               timeout=max(0.0, deadline + grace - time.monotonic()))
                self._samples_timely = self._position_stamp >= sent_ns
            fresh = self._position_stamp >= sent_ns
            return self._position.copy() if fresh else np.full(3, np.nan)

    def _hold(self, start: np.ndarray, end: np.ndarray, steps: int, dt: float, goal_handle, work=None,
              shift: float = 0.0, until=None):
        """Ramp linearly from start to end over `steps` samples. work: (k, callable) called right after
        sample k's command (within that sample's slack). shift [s]: the schedule moved by that much
        over the ramp, a fraction of it per sample (onto the arm's clock: _aligned_start), so that no
        interval changes by more than shift / steps. until: (k, predicate) ends the hold early, after
        sample k or later, once predicate() is true. Returns the time the next sample is due
        (monotonic [s]), False when canceled."""
        t0 = time.monotonic()
        for k in range(steps):
            if goal_handle.is_cancel_requested:
                return False
            t0 = self._on_schedule(t0, k, dt)
            self._send(start + (end - start) * min(1.0, (k + 1) / max(1, steps)),
                       scheduled=t0 + k * dt + shift * k / steps)
            if work is not None and k == max(0, work[0]):
                work[1]()
            delay = t0 + (k + 1) * dt + shift * (k + 1) / steps - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if until is not None and k + 1 >= until[0] and until[1]():
                return t0 + (k + 1) * dt + shift * (k + 1) / steps
        return t0 + steps * dt + (shift if steps else 0.0)

    def _still(self, since_ns: int, dt: float) -> bool:
        """The tip moved less than learning_still over the last second (peak to peak of a 5-sample moving
        average of the ee_position samples stamped since `since_ns`, at least 80 % of them there)."""
        window = int(round(1.0 / dt))
        now = self.get_clock().now().nanoseconds
        with self._position_cv:
            recent = np.array([xyz for stamp, xyz in (self._measurement_log or [])
                               if stamp >= max(since_ns, now - 10 ** 9)]).reshape(-1, 3)
        if len(recent) < max(5, 0.8 * window):
            return False
        smooth = np.cumsum(recent, axis=0)
        smooth = (smooth[5:] - smooth[:-5]) / 5
        return bool(np.max(np.ptp(smooth, axis=0)) < self.p["learning_still"])

    def _execute(self, goal_handle):
        if not self._tracking.acquire(blocking=False):
            goal_handle.abort()
            return TrackPath.Result(success=False, message="already tracking")
        # the command stream under SCHED_FIFO for the goal (this thread is the executor's worker: given back
        # as it came); the threads it starts (the re-plan pool's) start at normal priority (_beside raises
        # theirs while they work). At normal priority on a busy 2-core machine (the arm's graph and a busy
        # loop beside it) commands came up to 48-97 ms apart for 30 ms
        realtime, scheduling = request_fifo_priority(self.p["thread_priority"], inherited=False)
        if self.p["thread_priority"] and not realtime:
            self.get_logger().warning(f"track_path's command stream: {scheduling}", once=True)
        # the garbage collector's pauses in the goal (every thread stopped; a full collection of this process
        # takes tens of ms), logged with its end: 2026-12-25, the twin graph's five goals 0.3-1.2 ms at most,
        # none a full one, so not what delayed its commands (contarm_common.realtime)
        pauses = CollectionPauses()
        try:
            return self._track(goal_handle)
        except Exception as error:  # noqa: BLE001 (a bug must end the goal, not leave the client waiting)
            self.get_logger().error(f"track_path failed: {error!r}")
            goal_handle.abort()
            return TrackPath.Result(success=False, message=f"internal error: {error!r}",
                                    arm_length=self.config.length)
        finally:
            with self._position_cv:
                self._measurement_log = None
            pauses.close()
            self.get_logger().info(f"track_path: {pauses.summary()}")
            if realtime:
                normal_scheduling()
            self._tracking.release()

    def _track(self, goal_handle):
        goal = goal_handle.request
        L = self.config.length
        result = TrackPath.Result(arm_length=L)
        result.residual_vibration = _vector([math.nan] * 3)
        result.mode_frequency = result.mode_damping = math.nan
        dt = goal.sample_time or self.p["sample_time"]
        shaping = goal.input_shaping.strip().lower()
        shaping = "" if shaping == "none" else shaping
        refusal = None
        if not (math.isfinite(dt) and 0.001 <= dt <= 10.0):
            refusal = f"sample_time must be within [0.001, 10] s, got {goal.sample_time}"
        elif shaping and shaping not in SHAPERS:
            refusal = f"input_shaping must be '', 'zv' or 'zvd', got {goal.input_shaping!r}"
        elif shaping and (goal.closed_loop or goal.compensate_load):
            refusal = "input_shaping is open loop only (a correction on top would undo the shaper's cancellation)"
        elif not (math.isfinite(goal.residual_time) and 0.0 <= goal.residual_time <= 60.0):
            refusal = f"residual_time must be within [0, 60] s, got {goal.residual_time}"
        elif goal.learning_runs > 100:
            refusal = f"learning_runs must be at most 100, got {goal.learning_runs}"
        elif goal.learning_runs > 1 and (goal.closed_loop or shaping):
            refusal = ("learning_runs is open loop within each run (the learning is the correction): not with "
                       "closed_loop or input_shaping (compensate_load: against the run before, from the third run)")
        if refusal:
            goal_handle.abort()
            result.message = refusal
            self.get_logger().warning(f"track_path refused: {refusal}")
            return result
        try:
            plan, obstacles = self._goal_plan(goal)
            if shaping:
                mode = self._model_mode(plan.commands, dt)
                shaper = Shaper.for_mode(mode, shaping)
                points, commands = shape_path(plan.points, plan.commands, shaper, dt, self.low, self.high)
                extra = len(points) - len(plan.points)
                plan = replace(plan, points=points, commands=commands,
                               predicted=np.vstack([plan.predicted, np.repeat(plan.predicted[-1:], extra, axis=0)]),
                               errors=np.concatenate([plan.errors, np.repeat(plan.errors[-1:], extra)]))
                result.mode_frequency, result.mode_damping = mode.frequency, mode.damping
                result.shaping_delay = shaper.duration
                self.get_logger().info(f"input shaping {shaping} on the model's mode {mode.frequency:.3f} Hz, "
                                       f"zeta {mode.damping:.3f}: {extra} samples longer")
            learning = goal.learning_runs > 1
            jacobians = self._jacobians(plan.commands) if goal.closed_loop or goal.compensate_load or learning \
                else None
        except (PathError, UnreachableError, PlanError) as error:
            goal_handle.abort()
            result.message = str(error)
            self.get_logger().warning(f"track_path refused: {error}")
            return result
        if not self._wait_for_arm(self.p["arm_wait"]):
            goal_handle.abort()
            result.message = (f"no arm listens: no node that publishes actuator_state subscribes "
                              f"{self.command_pub.topic_name} within {self.p['arm_wait']:g} s")
            self.get_logger().warning(f"track_path refused: {result.message}")
            return result
        self._publish_plan(plan.points, obstacles)
        self._send_times, self._schedule_slips = [], 0
        self._row_period_ns = int(round(dt * 1e9))
        self._samples_timely = True   # the latest row's sample came by its deadline or within the grace
        with self._position_cv:
            self._measurement_log, self._point_stamps = [], []
        if learning:
            return self._track_learning(goal_handle, int(goal.learning_runs), plan, jacobians, dt, result,
                                        goal.compensate_load)
        settings = TrackingSettings(
            closed_loop=goal.closed_loop, compensate_load=goal.compensate_load,
            load_compensation=self.p["load_compensation"],   # read once: a change applies to the next goal
            closed_loop_gain=self.p["closed_loop_gain"], load_allowed_error=self.p["load_allowed_error"],
            load_consecutive=self.p["load_consecutive"], contact_window=self.p["contact_window"],
            contact_min_motion=self.p["contact_min_motion"], contact_moved_fraction=self.p["contact_moved_fraction"],
            ik_sequence=self.p["ik_sequence"])
        pace = self.p["pace"]
        # on the clock a load re-plan runs beside the loop (the arm is never held for it); paced by the
        # measurements (lockstep: the simulated arm waits) it is solved in place
        session = TrackingSession(plan.points, plan.commands, plan.predicted, jacobians, self.low, self.high,
                                  settings, self._solve_inverse, self.config.base_position[:2],
                                  asynchronous=pace == "clock")
        replanning = None    # (request, future) of the re-plan under way
        n = len(session)
        self._event(ArmEvent.KIND_PATH_STARTED, ArmEvent.SEVERITY_OK, f"tracking {n} points ({settings.mode})")
        approach = int(round(self.p["approach_time"] / dt))
        settle = int(round(self.p["settle_time"] / dt))
        if not self._hold(self.last_command.copy(), plan.commands[0], approach, dt, goal_handle):
            return self._finish_canceled(goal_handle, result, plan, session.measured, 0)
        # in clock pace the path goes half a sample after the arm's ticks (_aligned_start), the settle
        # moving the schedule there: a command never races the tick that applies it, runs of a path repeat
        shift = self._aligned_start(dt) - time.monotonic() if pace == "clock" and settle > 0 else 0.0
        due = self._hold(plan.commands[0], plan.commands[0], settle, dt, goal_handle, shift=shift)
        if due is False:
            return self._finish_canceled(goal_handle, result, plan, session.measured, 0)
        t0 = due if settle > 0 else time.monotonic()
        while not session.done:
            k = session.k
            if goal_handle.is_cancel_requested:
                return self._finish_canceled(goal_handle, result, plan, session.measured, k)
            if replanning is not None and replanning[1].done():
                replanning = self._switch_in_replan(session, *replanning)
            command = session.command()
            if pace == "clock":
                t0 = self._on_schedule(t0, k, dt)
            sent_ns = self._send(command, scheduled=t0 + k * dt)
            self._point_stamps.append(sent_ns)
            deadline = t0 + (k + 1) * dt
            if pace == "measurement":
                deadline = time.monotonic() + self.p["measurement_timeout"]
            measured = self._measure(sent_ns, deadline, pace)
            outcome = session.observe(measured)
            if outcome.replan is not None:
                replanning = (outcome.replan, self._beside(
                    self._solve_inverse, outcome.replan.targets, outcome.replan.sequence, tracking.LOAD_REPLAN))
            for event in outcome.events:
                kind, severity = TRACKING_EVENTS[event.kind]
                self._event(kind, severity, event.message, values=event.values)
            if outcome.stop:
                self._send(outcome.hold)
            self._publish_feedback(goal_handle, k, n, plan, session.measured, command, sent_ns,
                                   session.load_carried, session.contact_seen)
            if outcome.stop:
                goal_handle.abort()
                self._fill_result(result, plan, session.measured, k + 1)
                result.message = f"contact detected at point {k}; stopped pushing"
                return result
            if pace == "clock":
                delay = deadline - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
        if pace == "clock":
            self._await_samples_through(self._point_stamps[-1] + int(dt * 1e9), 10 * dt)
        if goal.residual_time > 0:
            held = self._residual_samples(plan.commands[-1], int(round(goal.residual_time / dt)), dt, pace,
                                          goal_handle)
            if held is None:
                return self._finish_canceled(goal_handle, result, plan, session.measured, n)
            result.residual_vibration = _vector(residual_amplitude(held, 0))
        self._let_feedback_go()
        goal_handle.succeed()
        self._fill_result(result, plan, session.measured, n)
        return self._finished(result, f"tracked {n} points ({settings.mode})")

    def _await_samples_through(self, stamp_ns: int, timeout: float) -> None:
        """Until a sample stamped at or after `stamp_ns` has come (at most `timeout` s): the last points'
        samples may still be on their way (an arm whose state is computed after its reads, e.g. the
        hardware path's simulated rod, answers 0.1-0.2 s late on a loaded machine), and they are
        matched by stamp into the result."""
        with self._position_cv:
            self._position_cv.wait_for(lambda: self._position_stamp >= stamp_ns, timeout=timeout)

    def _let_feedback_go(self) -> None:
        """A moment before a goal's result: rclpy's action client drops the feedback it takes after the
        result (topic and service are separate DDS streams), and a measurement-paced goal publishes its
        last points' feedback within milliseconds of it (a CI run lost the last 5 of 60)."""
        time.sleep(RESULT_AFTER_FEEDBACK)

    def _finished(self, result, message: str):
        """A succeeded goal's result: its message (with the points measured too late, if any) and the
        path-finished event."""
        result.success = True
        result.message = message + (
            f"; {result.points_unmeasured} without a measurement in time" if result.points_unmeasured else "")
        self._event(ArmEvent.KIND_PATH_FINISHED, ArmEvent.SEVERITY_OK, result.message,
                    values=[result.max_abs_error.x, result.max_abs_error.y, result.max_abs_error.z])
        return result

    def _track_learning(self, goal_handle, runs: int, plan: Plan, jacobians: np.ndarray, dt: float, result,
                        compensate_load: bool = False):
        """The path `runs` times with iterative learning (contarm_planner.learning): each run a ramp to its
        first command, the settle, a run-up of `learning_run_up` samples at the first point, the points
        open loop, then the last command held `learning_rest` (the run's last samples come in, the arm's
        ringing decays: a run must start from the same state to be repeatable); the run's measured
        errors (matched by stamp) correct the next run's commands. The commands stream at every sample
        throughout, between runs too. The result's statistics are the last run's. With `compensate_load`,
        a load is detected against where the run before puts the tip and
        compensated within the run (LoadOnRepeatedRun), from the third run (the first has nothing to
        compare with, the second measures how well runs repeat); a run with a load is not learned from,
        and the next starts compensating the load it ended with."""
        pace, n, run_up = self.p["pace"], len(plan.points), int(self.p["learning_run_up"])
        lead = int(self.p["learning_lead"])
        rate = self._load_tension_rate(dt)
        points = np.vstack([np.repeat(plan.points[:1], run_up, axis=0), plan.points])
        learner = IterativeLearning(
            points, np.vstack([np.repeat(plan.commands[:1], run_up, axis=0), plan.commands]),
            np.concatenate([np.repeat(jacobians[:1], run_up, axis=0), jacobians]), self.low, self.high,
            gain=self.p["learning_gain"], lead=None if lead < 0 else lead,
            smoothing=smoothing_half_width(self._learning_bandwidth(None), dt), lead_in=run_up, dt=dt,
            regularisation=self.p["learning_regularisation"])
        mode = f"open loop, {runs} runs of iterative learning" + (", load compensation" if compensate_load else "")
        self._event(ArmEvent.KIND_PATH_STARTED, ArmEvent.SEVERITY_OK, f"tracking {n} points ({mode})")
        approach = int(round(self.p["approach_time"] / dt))
        settle = int(round(self.p["settle_time"] / dt))
        path_measured, late = np.full((n, 3), np.nan), 0
        upcoming, rests = learner.commands(), []
        repeatability = None   # [m] how far the last run without a load came from where the run before said
        carried = None         # the load's displacement a run ended with (azimuth frame [m]): on in the next
        for run in range(runs):
            commands = upcoming
            if not self._hold(self.last_command.copy(), commands[0], approach, dt, goal_handle):
                return self._finish_canceled(goal_handle, result, plan, path_measured, 0, late=0)
            # every run on the same phase of the arm's sample clock (clock pace, as _track): with a free
            # phase the 30-point circle's runs differed by up to half a sample of motion, 0.7 % L
            shift = self._aligned_start(dt) - time.monotonic() if pace == "clock" and settle > 0 else 0.0
            due = self._hold(commands[0], commands[0], settle, dt, goal_handle, shift=shift)
            if due is False:
                return self._finish_canceled(goal_handle, result, plan, path_measured, 0, late=0)
            with self._position_cv:
                self._measurement_log, self._point_stamps = [], []
            measured = np.full((len(points), 3), np.nan)
            expected, change = learner.expected_positions(), learner.expected_change()
            watch = self._load_watch(learner, expected, change, repeatability, carried) \
                if compensate_load and repeatability is not None else None
            if watch is not None:
                # in clock pace the loaded mode's search (7-10 ms a row on the twin's graph, between a sample and
                # the next command: from the load on the stream went 5.3 ms late median, 13.8 at most) after the
                # next command: that command through the mode the row before chose (LoadOnRepeatedRun.search_mode)
                watch.mode_search_beside = pace == "clock"
            observed, filled_late = 0, set()   # the rows the watch has seen, and those it had filled late
            # what went out row by row, how late [s], and whether its sample came in time (a learning record's)
            run_commands, run_lateness, run_in_time = [], [], []

            def row_command(k: int, commands=commands, watch=watch) -> np.ndarray:
                """Row k's command: the learned one, with a load seen in this run compensated from then on."""
                if watch is None or not watch.onsets:
                    return commands[k]
                wanted = watch.compensation(k)
                if rate is None:
                    return learner.command_at(k, wanted)
                # no faster than the servos turn (from the command before it): the watch counts what the arm gets
                command, delivered = learner.command_within_rate(
                    k, wanted, watch.sent[k - 1] if k > 0 else np.zeros(3), self.last_command, rate, allocate=True)
                watch.deliver(k, delivered)
                return command

            upcoming_row = None   # the next row's command, worked out in the slack of the row before
            deferred = False      # the watch's rows left for after the next command went out
            watch_seconds = 0.0   # [s] the latest in-time row's watch work and next command (an estimate of the next)
            t0 = due if settle > 0 else time.monotonic()
            for k in range(len(points)):
                if goal_handle.is_cancel_requested:
                    self._late_measurements(measured, k)
                    return self._finish_canceled(goal_handle, result, plan, measured[run_up:],
                                                 max(0, k - run_up), late=0)
                command = row_command(k) if upcoming_row is None else upcoming_row
                if pace == "clock":
                    t0 = self._on_schedule(t0, k, dt)
                run_commands.append(np.array(command, float))
                sent_ns = self._send(command, scheduled=t0 + k * dt)
                run_lateness.append(self._send_lateness)
                self._point_stamps.append(sent_ns)
                if watch is not None and deferred:   # the row before's sample came after its deadline: seen now
                    observed = self._watch_rows(watch, measured, k, observed, filled_late, waiting=2)
                if watch is not None and pace == "clock":
                    # with the command out: the mode search the latest row left, and the responses the next
                    # rows' fits will read, built until half the sample is gone (LoadOnRepeatedRun.prepare)
                    watch.search_mode()
                    watch.prepare(until=t0 + (k + 0.5) * dt)
                deadline = t0 + (k + 1) * dt if pace == "clock" else time.monotonic() + self.p["measurement_timeout"]
                measured[k] = self._measure(sent_ns, deadline, pace)
                # a sample not there by the deadline (and its grace: the twin's solve slows with a load on), or
                # one whose watch work would not be done by `command_lead` after it (the work of the row before
                # as the estimate: the next command must reach the arm's tick, half a sample after its schedule),
                # leaves the watch's rows for after the next command: done here, their fit (up to 12 ms at a
                # detection) delayed the command past its tick, and a late row shifted every later one a tick
                came = bool(np.all(np.isfinite(measured[k])))
                run_in_time.append(came)
                deferred = pace == "clock" and (
                    not came or time.monotonic() + watch_seconds > deadline + self.p["command_lead"])
                started = time.monotonic()
                if watch is not None and not deferred:
                    observed = self._watch_rows(watch, measured, k, observed, filled_late)
                if k >= run_up:
                    self._publish_feedback(goal_handle, k - run_up, n, plan, measured[run_up:], command,
                                           sent_ns, watch is not None and watch.loaded, False)
                # the next row's command worked out now, in the sample's slack, so that at its schedule it
                # only goes out (worked out there, after the watch's fit, a command went 3-15 ms late at a
                # load and once came after its tick on the twin)
                upcoming_row = row_command(k + 1) if k + 1 < len(points) else None
                if not deferred:
                    watch_seconds = time.monotonic() - started
                if pace == "clock":
                    delay = deadline - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
            if watch is not None:
                watch.search_mode()              # the last row's (clock pace), so that the run's fit is whole
            # the last command held (streamed) while the run's last samples come in and the arm comes to rest
            # (until it is still, at most `rest`); what the run taught is worked out beside the hold after that
            # (a worker thread; the mode is measured from the ring-down): nothing waits for it
            final = run + 1 == runs
            rest = max(3, settle if final else int(round(self.p["learning_rest"] / dt)))
            rest_from = self.get_clock().now().nanoseconds
            learned: dict = {}

            def learn(run=run, measured=measured, rest_from=rest_from, learned=learned, watch=watch,
                      expected=expected, change=change, filled_late=filled_late, run_commands=run_commands,
                      run_lateness=run_lateness, run_in_time=run_in_time):
                started = time.perf_counter()
                try:
                    learn_now(run, measured, rest_from, learned, watch, expected, change, filled_late, run_commands,
                              run_lateness, run_in_time)
                finally:
                    learned["seconds"] = time.perf_counter() - started

            def learn_now(run, measured, rest_from, learned, watch, expected, change, filled_late, run_commands,
                          run_lateness, run_in_time):
                if run == 0 and runs > 1 and self.p["learning_mode"] == "measured":
                    with self._position_cv:
                        ring = [(stamp, xyz) for stamp, xyz in (self._measurement_log or []) if stamp >= rest_from]
                    # on the sample clock by stamp: lost samples (camera frames) must not shorten the period
                    ring = on_sample_clock(np.array([stamp * 1e-9 for stamp, _ in ring]),
                                           np.array([xyz for _, xyz in ring]).reshape(-1, 3), dt)
                    self._learning_mode(learner, ring, dt, result)
                if pace == "clock" and self._point_stamps:
                    # the last points' samples, as a plain goal waits for them: the final run's statistics are
                    # worked out two samples into its hold, and on the hardware path under CI's load a last
                    # point's sample came later (counted unmeasured here, heard by the test's own client)
                    self._await_samples_through(self._point_stamps[-1] + int(dt * 1e9), 10 * dt)
                missing = ~np.all(np.isfinite(measured), axis=1)
                recording = self.p["learning_record"] and watch is not None and watch.onsets and learner.mode is not None
                if recording:   # what the watch saw and the samples it was paired from, before the match by stamp
                    with self._position_cv:
                        timing = {"watched": measured.copy(), "command_stamps": list(self._point_stamps),
                                  "send_lateness": list(run_lateness), "in_time": list(run_in_time),
                                  "samples": list(self._measurement_log or [])}
                self._late_measurements(measured, len(points))
                if recording:
                    self._record_learning(learner, watch, run_commands, measured, timing)
                filled = np.zeros(len(points), bool)
                filled[list(filled_late)] = True       # matched late already, for the load watch
                learned["late"] = int(np.sum(((missing & np.all(np.isfinite(measured), axis=1)) | filled)[run_up:]))
                off = np.linalg.norm(measured - expected, axis=1)[run_up:]
                if np.any(np.isfinite(off)):
                    learned["expectation"] = (float(np.nanmax(off)),
                                              float(np.max(np.linalg.norm(change, axis=1)[run_up:])))
                try:
                    learned["stats"] = tracking_errors(plan.points, measured[run_up:], self.config.length)
                except ValueError:
                    return   # no point was measured: nothing to learn from
                if run + 1 < runs:
                    # a run with a load (come, gone or carried) is not learned from: its errors are the load's
                    # and its compensation's, which the next run's expectation cannot follow (learned on, a load
                    # left on made the next runs 12-17 % L off on the twin, and learning from a run that carried
                    # it throughout, 6-8 %); the next run repeats the commands, its watch starting with the load
                    # the run ended with
                    if watch is None or not watch.onsets:
                        learner.update(measured)
                    learned["next"] = learner.commands()

            last = self.last_command.copy()   # the run's last command (with a load's compensation, if any)
            still = None if final or self.p["learning_still"] <= 0 else (
                min(rest, int(round(1.0 / dt))), lambda rest_from=rest_from: self._still(rest_from, dt))
            job: list = []
            # the last run's statistics within its final hold (its length is the settle's, as a plain goal's)
            work = (min(rest - 1, max(3, rest - 10)), lambda: job.append(self._beside(learn))) if final else None
            if self._hold(last, last, rest, dt, goal_handle, until=still, work=work) is False:
                return self._finish_canceled(goal_handle, result, plan, measured[run_up:], n)
            rests.append((self.get_clock().now().nanoseconds - rest_from) * 1e-9)
            job = job or [self._beside(learn)]
            while not job[0].done():   # (5-80 ms) held on meanwhile
                if not self._hold(last, last, 1, dt, goal_handle):
                    return self._finish_canceled(goal_handle, result, plan, measured[run_up:], n)
            job[0].result()   # its own errors end the goal (as internal errors)
            path_measured, late = measured[run_up:], learned.get("late", 0)
            if "stats" not in learned:
                goal_handle.abort()
                self._fill_result(result, plan, path_measured, n, late)
                result.message = f"learning run {run + 1}: no point was measured"
                return result
            stats, upcoming = learned["stats"], learned.get("next")
            if "expectation" in learned and (watch is None or not watch.onsets):
                repeatability = learned["expectation"][0]
            carried = watch.displacement.copy() if watch is not None and watch.loaded else None
            result.run_max_abs_error_percent.append(_vector([stats[a]["max_pct_L"] for a in "xyz"]))
            self.get_logger().info(f"learning run {run + 1}/{runs}: max error " + " / ".join(
                f"{stats[a]['max_pct_L']:.3f}" for a in "xyz") + f" % L (learned from in "
                f"{learned.get('seconds', 0.0) * 1000:.1f} ms, beside the hold)" + (
                    "; the tip within {:.1f} mm of where the run before said (the learning's change: up to "
                    "{:.1f} mm)".format(*(1000 * v for v in learned["expectation"])) if "expectation" in learned else "")
                + f"; rested {rests[-1]:.1f} s" + (
                    f"; a load's displacement {np.linalg.norm(watch.displacement) * 1000:.1f} mm fitted through "
                    f"its mode at {watch.frequency_fraction:g} of the free arm's frequency"
                    if watch is not None and watch.onsets else ""))
        self._let_feedback_go()
        goal_handle.succeed()
        self._fill_result(result, plan, path_measured, n, late)
        result.learning_lead = int(learner.lead or 0)
        return self._finished(result, f"tracked {n} points ({mode}; the last run's errors, lead "
                                      f"{result.learning_lead} samples)")

    def _watch_rows(self, watch: LoadOnRepeatedRun, measured: np.ndarray, k: int, observed: int,
                    filled_late: set, waiting: int = 1) -> int:
        """Rows observed..k to the load watch, in order, their events published: a row without a
        measurement at its deadline gets the sample stamped in its interval if that came since (the
        dynamic twin's samples arrive late by a few ms when a load slows its solve; the row goes into
        `filled_late`); a row still without one `waiting` rows before k (called at row k's deadline: 1, a
        sample later; right after row k's command, a row earlier: 2) and `load_watch_patience` after its
        interval is observed as missing. Returns the rows seen so far."""
        now_ns = self.get_clock().now().nanoseconds
        patience_ns = int(self.p["load_watch_patience"] * 1e9)
        with self._position_cv:
            log = list(self._measurement_log[-3 * (k + 2 - observed) - 3:]) if self._measurement_log else []
        stamps = self._point_stamps
        filled_late.update(fill_by_stamp(measured, log, stamps, stamps[1:], range(observed, min(k, len(stamps) - 1)),
                                         period=self._row_period_ns))
        ends = {row: self._row_end_ns(row) for row in range(observed, min(k, len(stamps) - 1) + 1)}
        # rows beyond the first still waited for (its sample may still come) wait behind it
        for row in range(observed, tracking.rows_to_watch(measured, observed, k, waiting, ends, now_ns, patience_ns)):
            for kind, message, values in watch.observe(row, measured[row]):
                self._event(*TRACKING_EVENTS[kind], message, values=values)
            observed = row + 1
        return observed

    def _row_end_ns(self, row: int) -> int:
        """[ns] the end of a row's interval: the next command's stamp (the row's sample is the last stamped
        before it), or a sample time after the row's own."""
        stamps = self._point_stamps
        if row + 1 < len(stamps):
            return stamps[row + 1]
        return stamps[row] + (self._row_period_ns or 0)

    def _load_watch(self, learner: IterativeLearning, expected: np.ndarray, change: np.ndarray,
                    repeatability: float, carried=None) -> LoadOnRepeatedRun | None:
        """The load detector and compensator of a learning run (LoadOnRepeatedRun), from the third on:
        the tip expected where the last run put it, moved by what the learning changed, within the
        `repeatability` the runs before showed (the second run is the first with an expectation to
        measure it by); a change of the load judged over a period of the learned mode (without one:
        the consecutive samples), the loaded arm's mode fitted from it. `expected`, `change`: the
        learner's expected_positions and expected_change for this run."""
        if not np.any(np.isfinite(expected)):
            return None
        return learned_run_watch(learner, expected, change, self.p["load_allowed_error"], self.p["load_consecutive"],
                                 self.p["learning_load_regularisation"], repeatability, self.config, carried=carried)

    def _record_learning(self, learner: IterativeLearning, watch: LoadOnRepeatedRun, commands, measured,
                         timing: dict) -> None:
        """A learned run with a load, written to the `learning_record` directory for replay
        (scripts/load_replay.py), with its timing (save_learning_record); in the worker beside the hold,
        never in the command stream."""
        path = os.path.join(self.p["learning_record"], f"learning_record_{time.time_ns()}.npz")
        samples = timing["samples"]
        try:
            save_learning_record(path, learner, watch, commands, measured, self.config.name, timing={
                "watched": timing["watched"], "command_stamps": np.array(timing["command_stamps"], np.int64),
                "send_lateness": np.array(timing["send_lateness"], float),
                "in_time": np.array(timing["in_time"], bool),
                "sample_stamps": np.array([stamp for stamp, _ in samples], np.int64),
                "sample_positions": np.array([xyz for _, xyz in samples], float).reshape(-1, 3)})
        except (OSError, ValueError) as error:
            self.get_logger().error(f"learning_record: {path} not written: {error}")
            return
        self.get_logger().info(f"learning_record: the run with its load written to {path}")

    def _load_tension_rate(self, dt: float) -> float | None:
        """[N a sample] the load compensation's largest tension change (parameter load_tension_rate), None
        for no limit."""
        value = float(self.p["load_tension_rate"])
        if value < 0:
            value = self.config.actuation.tension_rate or 0.0
        return value * dt if value > 0 else None

    def _aligned_start(self, dt: float) -> float:
        """The monotonic time within half a sample of now that lies half a sample after the arm's ticks
        (the latest ee_position's stamp plus whole samples); now when none has arrived. A schedule from
        there sends each command mid-way between two of the arm's ticks (cosserat_node's timer,
        roboarm_node's cycle, a camera's frames), where the jitter of either side matters least."""
        now = time.monotonic()
        with self._position_cv:
            stamp = self._position_stamp
        if stamp < 0:
            return now
        # the sample's stamp is the instant of the state it shows (DESIGN.md), the arm's tick; its arrival
        # comes later by the arm's computation (the dynamic rod: 1-20 ms), too uneven to time from
        tick = now - (self.get_clock().now().nanoseconds - stamp) * 1e-9
        phase = tick + 0.5 * dt
        return phase + round((now - phase) / dt) * dt

    def _learning_bandwidth(self, mode) -> float:
        """[Hz] the learning filter's: the parameter, or with -1 none with a mode (0.5 Hz without)."""
        value = float(self.p["learning_bandwidth"])
        if value >= 0:
            return value
        return 0.0 if mode is not None else 0.5

    def _learning_mode(self, learner: IterativeLearning, ring: np.ndarray, dt: float, result) -> None:
        """The arm's mode from its ring-down after the first run (ee_position while the last command was
        held): the learning goes through its response from now on (the lifted update), its filter
        to the bandwidth for a mode."""
        try:
            mode = identify_mode(ring.reshape(-1, 3), dt)
        except ValueError as error:
            self.get_logger().info(f"learning: no mode in the first run's ring-down ({error}); learning the "
                                   f"errors as they are, below {self._learning_bandwidth(None):g} Hz")
            return
        learner.set_mode(mode.frequency, mode.damping)
        learner.smoothing = smoothing_half_width(self._learning_bandwidth(mode), dt)
        result.mode_frequency, result.mode_damping = mode.frequency, mode.damping
        bandwidth = self._learning_bandwidth(mode)
        self.get_logger().info(f"learning through the arm's mode {mode.frequency:.3f} Hz, zeta {mode.damping:.3f} "
                               f"(its ring-down after the first run)" + (f", below {bandwidth:g} Hz" if bandwidth else ""))

    def _residual_samples(self, command: np.ndarray, count: int, dt: float, pace: str, goal_handle):
        """(m, 3) every ee_position stamped while the last command is held for `count` samples after the
        path (by stamp: a sample that came after its deadline counts too); None when canceled."""
        t0 = time.monotonic()
        first = None
        for k in range(count):
            if goal_handle.is_cancel_requested:
                return None
            if pace == "clock":
                t0 = self._on_schedule(t0, k, dt)
            sent_ns = self._send(command, scheduled=t0 + k * dt)
            first = sent_ns if first is None else first
            deadline = t0 + (k + 1) * dt if pace == "clock" else time.monotonic() + self.p["measurement_timeout"]
            self._measure(sent_ns, deadline, pace)
            if pace == "clock":
                delay = deadline - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
        with self._position_cv:
            held = [xyz for stamp, xyz in (self._measurement_log or []) if first is not None and stamp >= first]
        return np.array(held).reshape(-1, 3)

    def _beside(self, work, *args):
        """`work(*args)` in the worker beside the command stream (a future): under SCHED_FIFO one below the
        stream's priority while it runs, normal scheduling after. The two share the interpreter's lock:
        a normally scheduled worker that the machine's other work preempted while holding it held the
        stream up with it (a learning update of 15-60 ms beside the hold between runs gave gaps of
        60-97 ms between commands, 2-3 samples, on the hardware path with a busy loop beside it)."""
        priority = max(0, self.p["thread_priority"] - 1)

        def run():
            realtime, _ = request_fifo_priority(priority, inherited=False)
            try:
                return work(*args)
            finally:
                if realtime:
                    normal_scheduling()
        return self._replans.submit(run)

    def _switch_in_replan(self, session: TrackingSession, request, future) -> None:
        """A finished re-plan into the session, its events published; returns None (none under way)."""
        try:
            events = session.apply_replan(request, future.result())
        except InverseUnavailable as failure:
            events = session.replan_failed(request, str(failure))
        for event in events:
            kind, severity = TRACKING_EVENTS[event.kind]
            self._event(kind, severity, event.message, values=event.values)
        return None

    def _solve_inverse(self, targets: np.ndarray, sequence: bool, purpose: str) -> np.ndarray:
        """TrackingSession's inverse model: narx_node's inverse_kinematics. A load re-plan takes the
        refinement's best wherever it stops short: aimed-off targets near the edge of what the arm
        reaches are missed by a few mm, which beats keeping the whole tail the load's 50 mm off (the
        next detection adds what is left)."""
        try:
            short_ok = math.inf if purpose == tracking.LOAD_REPLAN else None
            return self._ik(targets, sequence, purpose, max_error=short_ok)[0]
        except (UnreachableError, PlanError) as failure:
            raise InverseUnavailable(str(failure)) from None

    def _publish_feedback(self, goal_handle, k, n, plan, measured, command, sent_ns, load, contact) -> None:
        """Feedback for point k; its command carries the stamp it was sent with (pairs with ee_position)."""
        error = measured[k] - plan.points[k]
        sent = self._command_msg(command, rclpy.time.Time(nanoseconds=sent_ns, clock_type=self.get_clock().clock_type))
        feedback = TrackPath.Feedback(index=k, total=n, planned=_point(plan.points[k]), measured=_point(measured[k]),
                                      error=_vector(error), error_norm=float(np.linalg.norm(error)),
                                      command=sent, load_detected=load,
                                      contact_detected=contact)
        goal_handle.publish_feedback(feedback)

    def _late_measurements(self, measured: np.ndarray, count: int) -> int:
        """Points 0..count-1 get the latest ee_position stamped between their command and the next one
        (the state their command produced, by DESIGN.md's stamp rule), whether it came in time or
        later: what the result and the learning judge, as an independent client matching stamps
        would; returns how many had none in time. Stops logging the goal's measurements."""
        with self._position_cv:
            log, self._measurement_log = self._measurement_log or [], None
        stamps = self._point_stamps[:count]
        if not log or not stamps:
            return 0
        # the last point's interval as long as the one before it (what follows is the hold after the path)
        ends = stamps[1:] + [stamps[-1] + (stamps[-1] - stamps[-2] if len(stamps) > 1 else 10 ** 9)]
        return len(fill_by_stamp(measured, log, stamps, ends, range(len(stamps)), latest=True,
                                 period=self._row_period_ns))

    def _fill_result(self, result, plan: Plan, measured: np.ndarray, count: int, late: int | None = None) -> None:
        """late: the points measured late when the caller matched them already (None: matched here)."""
        result.points_measured_late = self._late_measurements(measured, count) if late is None else late
        result.points_sent = count
        result.planned = [_point(p) for p in plan.points[:count]]
        result.measured = [_point(m) for m in measured[:count]]
        result.points_unmeasured = int(np.sum(~np.all(np.isfinite(measured[:count]), axis=1)))
        result.schedule_slips = int(self._schedule_slips)
        times = self._send_times or []
        result.max_command_gap = float(np.max(np.diff(times))) if len(times) > 1 else 0.0
        try:
            stats = tracking_errors(plan.points[:count], measured[:count], self.config.length)
        except ValueError:  # no point was measured
            keys = ("max", "mae", "rmse", "max_pct_L", "mae_pct_L", "rmse_pct_L")
            stats = {a: dict.fromkeys(keys, math.nan) for a in "xyz"}
        for field, key in (("max_abs_error", "max"), ("mean_abs_error", "mae"), ("rms_error", "rmse")):
            setattr(result, field, _vector([stats[a][key] for a in "xyz"]))
            setattr(result, field + "_percent", _vector([stats[a][key + "_pct_L"] for a in "xyz"]))

    def _finish_canceled(self, goal_handle, result, plan, measured, count, late: int | None = None):
        goal_handle.canceled()
        self._fill_result(result, plan, measured, count, late)
        result.canceled = True
        result.message = f"canceled after {count} points; holding the last command"
        self._event(ArmEvent.KIND_PATH_CANCELED, ArmEvent.SEVERITY_WARN, result.message)
        return result


def main(args=None) -> int:
    return run_node(PlannerNode, "planner_node", args, threads=4)


if __name__ == "__main__":
    sys.exit(main())
