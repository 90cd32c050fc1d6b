"""Commander: a Python API for a running contarm graph (plan, track, set_tip_mass, forward, inverse).

demo, report and the topic-level tests drive the graph through it; results are plain objects
(dataclasses of numpy arrays in SI units), not messages.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from contarm_bringup.own_measurement import received_at


class PlanError(RuntimeError):
    """A request the graph refused (plan_path, forward or inverse kinematics): the message says why."""


@dataclass
class PlanResult:
    points: np.ndarray            # (N, 3) [m] the path in contarm_base
    commands: np.ndarray          # (N, r) tendon tensions [N] (empty with skip_tendons)
    predicted_errors: np.ndarray  # (N,) [m]
    control_points: np.ndarray    # (k, 3) [m] of the obstacle avoidance
    length: float                 # [m]
    clearance: float              # [m] to the nearest safety zone (inf: none)
    message: str


@dataclass
class TrackResult:
    success: bool
    message: str
    points_sent: int
    planned: np.ndarray           # (N, 3) [m]
    measured: np.ndarray          # (N, 3) [m], NaN where no measurement came
    max_abs_error: np.ndarray     # (3,) [m] per axis
    rms_error: np.ndarray         # (3,) [m]
    max_abs_error_percent: np.ndarray  # (3,) [% of L]
    points_unmeasured: int = 0    # points with no measurement stamped in their sample (not in the statistics)
    points_measured_late: int = 0  # points whose measurement came after their sample (matched by stamp)
    schedule_slips: int = 0       # clock pace: stalls after which the schedule moved on
    max_command_gap: float = 0.0  # [s] largest interval between consecutive commands
    residual_vibration: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # (3,) [m] after the path
    mode_frequency: float = math.nan   # [Hz] the mode input shaping worked against
    mode_damping: float = math.nan
    shaping_delay: float = 0.0         # [s] the shaper's length
    run_max_abs_error_percent: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # per learning run
    learning_lead: int = 0             # [samples] the lag the learning corrected ahead by


@dataclass
class InverseResult:
    success: bool                 # False: some predicted error above the tolerance
    message: str
    values: np.ndarray            # (N, r) tendon values in the model's mode
    predicted: np.ndarray         # (N, 3) [m] forward-model prediction for them
    errors: np.ndarray            # (N,) [m]


def point_msg(v):
    from geometry_msgs.msg import Point

    return Point(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def xyz(p) -> list[float]:
    return [p.x, p.y, p.z]


def circle(center, radius: float, num_points: int = 100, normal=(0.0, 0.0, 1.0)):
    """A PathSpec of a circle: centre [m], radius [m], axis `normal`."""
    from geometry_msgs.msg import Vector3

    from contarm_interfaces.msg import PathSpec

    spec = PathSpec(type=PathSpec.TYPE_CIRCLE, radius=float(radius), num_points=int(num_points))
    spec.center = point_msg(center)
    spec.normal = Vector3(x=float(normal[0]), y=float(normal[1]), z=float(normal[2]))
    return spec


def line(start, target, num_points: int = 100):
    """A PathSpec of a straight line from start to target [m]."""
    from contarm_interfaces.msg import PathSpec

    return PathSpec(type=PathSpec.TYPE_LINE, start=point_msg(start), target=point_msg(target),
                    num_points=int(num_points))


class RunCounter:
    """Which learning run a track_path feedback belongs to (0, 1, ...): its index starts again with each
    run of a `learning_runs` goal. Call it with each feedback, in order; `index` is the latest point's."""

    def __init__(self) -> None:
        self.run, self.index = 0, -1

    def __call__(self, feedback) -> int:
        if feedback.index < self.index:
            self.run += 1
        self.index = int(feedback.index)
        return self.run


class StreamLog:
    """`tendon_command` and a position topic as this process receives them, for judging a run by its own
    measurements (contarm_bringup.own_measurement): per command its arrival [s, system clock: the
    instant this process's DDS reader received it, `received_at`] and stamp [s]; per position its stamp
    [s] and values. Appended from the executor; read after a run (`since` a mark)."""

    def __init__(self) -> None:
        self.commands: list[tuple[float, float]] = []                  # (arrival, stamp)
        self.positions: list[tuple[float, float, float, float]] = []   # (stamp, x, y, z)

    @staticmethod
    def _seconds(stamp) -> float:
        return stamp.sec + 1e-9 * stamp.nanosec

    def on_command(self, msg, message_info) -> None:
        self.commands.append((received_at(message_info), self._seconds(msg.header.stamp)))

    def on_position(self, msg) -> None:
        self.positions.append((self._seconds(msg.header.stamp), msg.point.x, msg.point.y, msg.point.z))

    def arrays(self):
        """(command arrivals, command stamps, position stamps, positions (m, 3)) as numpy arrays."""
        c = np.array(self.commands, float).reshape(-1, 2)
        p = np.array(self.positions, float).reshape(-1, 4)
        return c[:, 0], c[:, 1], p[:, 0], p[:, 1:]


class Commander:
    """A Python handle on a running contarm graph, in the spirit of nav2_simple_commander's
    BasicNavigator: one rclpy node of its own, spun in a background thread, with the graph's
    services and actions as blocking calls that return plain objects.

        commander = Commander()
        commander.wait_until_ready()
        plan = commander.plan(circle(center=(0, 0, 0.29), radius=0.02))
        run = commander.track(circle(center=(0, 0, 0.29), radius=0.02), closed_loop=True)
        commander.set_tip_mass(0.010)
        tips = commander.forward([[1.0, 0.05, 0.05]])          # [m], one row per input
        answer = commander.inverse([[0.01, 0.0, 0.29]])        # tensions [N] and predicted errors [m]
        commander.close()

    `events` collects every ArmEvent; `backbone` is the latest backbone shape (N, 3) [m].
    Names are relative, so a Commander in a namespace (`ROS_NAMESPACE` or `namespace=`) drives
    that namespace's graph."""

    def __init__(self, namespace: str = "", node_name: str = "contarm_commander") -> None:
        import rclpy
        from nav_msgs.msg import Path as PathMsg
        from rcl_interfaces.srv import SetParameters
        from contarm_common.ros.action_client import ThreadSafeActionClient
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from contarm_interfaces.action import TrackPath
        from contarm_interfaces.msg import ArmEvent
        from contarm_interfaces.srv import PlanPath

        self._owns_context = not rclpy.ok()   # a program's own Commander starts (and stops) rclpy
        if self._owns_context:
            rclpy.init()
        self.node = rclpy.create_node(node_name, namespace=namespace or None)
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        # called from this thread, spun in self._spin's: rclpy's ActionClient would drop a response taken
        # before its request was on record (contarm_common.ros.action_client)
        self._track_client = ThreadSafeActionClient(self.node, TrackPath, "track_path",
                                                    feedback_sub_qos_profile=deep)
        self._plan_client = self.node.create_client(PlanPath, "plan_path")
        self._arm_parameters = self.node.create_client(SetParameters, "cosserat/set_parameters")
        self._planner_parameters = self.node.create_client(SetParameters, "planner/set_parameters")
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.events: list = []
        self._clients: dict = {}
        self.backbone = None
        self.node.create_subscription(ArmEvent, "events", self.events.append, reliable)
        self.node.create_subscription(PathMsg, "backbone", self._on_backbone, reliable)
        # one thread: rclpy's MultiThreadedExecutor delivered planner_node's ee_position tens of ms late
        # at the median and up to 2 s (planner_node's note); this node's callbacks never block
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._stopping = threading.Event()
        self._spin = threading.Thread(target=self._spin_until_closed, daemon=True)
        self._spin.start()

    def _spin_until_closed(self) -> None:
        # spun in short slices until close() asks, so close() can join this thread before the executor is
        # shut down: Executor.shutdown destroys its guard conditions while a spin() in another thread may
        # still be in its last spin_once (rclpy InvalidHandle "destruction was requested", seen in CI)
        import rclpy

        while not self._stopping.is_set() and rclpy.ok(context=self.node.context):
            self.executor.spin_once(timeout_sec=0.05)

    def record_streams(self, position_topic: str = "ee_position") -> StreamLog:
        """Subscribe `tendon_command` and `position_topic` (the arm's truth, or what the cameras saw)
        into a StreamLog of this client's own; every message from now on."""
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from contarm_interfaces.msg import TendonCommand

        log = StreamLog()
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)   # the arm's and stereo_node's
        self.node.create_subscription(TendonCommand, "tendon_command", log.on_command, deep)
        self.node.create_subscription(PointStamped, position_topic, log.on_position, deep)
        return log

    def _on_backbone(self, msg) -> None:
        self.backbone = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in msg.poses])

    def close(self) -> None:
        import rclpy

        self._stopping.set()
        self._spin.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        if self._owns_context:
            rclpy.try_shutdown()

    @staticmethod
    def _wait(future, timeout: float, what: str):
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout):
            raise TimeoutError(f"{what}: no answer within {timeout:g} s")
        return future.result()

    def wait_until_ready(self, timeout: float = 60.0) -> None:
        """Until planner_node's action and services and cosserat_node's parameters answer; TimeoutError."""
        from contarm_interfaces.action import TrackPath
        from contarm_interfaces.msg import PathSpec

        if not self._track_client.wait_for_server(timeout_sec=timeout):
            raise TimeoutError("planner_node's track_path action did not appear")
        from rcl_interfaces.srv import SetParameters

        for client in (self._plan_client, self._arm_parameters, self._planner_parameters):
            if not client.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f"service {client.srv_name} did not appear")
        # a request that changes nothing, until its response arrives: rmw_fastrtps drops responses while
        # the server has not matched this client's response reader, and a first real request hangs (seen
        # in CI on a loaded machine: "set cosserat tip_mass: no answer within 10 s")
        deadline = time.monotonic() + timeout
        for client in (self._arm_parameters, self._planner_parameters):
            self._until_answered(lambda: client.call_async(SetParameters.Request(parameters=[])), deadline,
                                 f"{client.srv_name}")
        # the same for the action: a goal the planner refuses at once
        refused = TrackPath.Goal(spec=PathSpec(type=PathSpec.TYPE_CIRCLE, radius=-1.0))
        handle = self._until_answered(lambda: self._track_client.send_goal_async(refused), deadline,
                                      "track_path goal")
        if handle.accepted:
            self._wait(handle.get_result_async(), timeout, "track_path result")

    def _until_answered(self, request, deadline: float, what: str):
        """The answer to `request()` (a future), sent again every 3 s until one comes or `deadline`."""
        while True:
            try:
                return self._wait(request(), 3.0, what)
            except TimeoutError:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{what}: no answer by the deadline") from None

    @staticmethod
    def _parameter_request(name: str, value):
        from rcl_interfaces.msg import Parameter
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter as Value

        return SetParameters.Request(parameters=[Parameter(name=name, value=Value(name, value=value)
                                                           .get_parameter_value())])

    def request_tip_mass(self, mass: float):
        """Ask cosserat_node for a tip mass; returns the future (never wait on it in a callback)."""
        return self._arm_parameters.call_async(self._parameter_request("tip_mass", float(mass)))

    def set_load_compensation(self, mode: str) -> None:
        self.set_parameter("planner", "load_compensation", mode)

    def set_parameter(self, node: str, name: str, value) -> None:
        """Set one parameter of another node (a node of this graph, by name)."""
        from rcl_interfaces.srv import SetParameters

        client = self._arm_parameters if node == "cosserat" else self._planner_parameters if node == "planner" else \
            self.node.create_client(SetParameters, f"{node}/set_parameters")
        # sent again once if unanswered: setting a parameter to a value twice is setting it once
        result = self._until_answered(lambda: client.call_async(self._parameter_request(name, value)),
                                      time.monotonic() + 10.0, f"set {node} {name}")
        if not result.results[0].successful:
            raise RuntimeError(f"{node} refused {name} = {value}: {result.results[0].reason}")

    def set_tip_mass(self, mass: float) -> None:
        self.set_parameter("cosserat", "tip_mass", float(mass))

    def plan_path(self, request, timeout: float = 300.0):
        return self._wait(self._plan_client.call_async(request), timeout, "plan_path")

    def track_path(self, goal, on_feedback=None, timeout: float = 300.0):
        sent = self._wait(self._track_client.send_goal_async(goal, feedback_callback=on_feedback), 60.0,
                          "track_path goal")
        if not sent.accepted:
            raise RuntimeError("track_path goal rejected")
        return self._wait(sent.get_result_async(), timeout, "track_path result").result

    # -- plain-object calls ----------------------------------------------------------------
    def plan(self, spec, obstacles=(), skip_tendons: bool = False, timeout: float = 300.0) -> PlanResult:
        """plan_path for a PathSpec (see `circle`, `line`) and Obstacle messages; PlanError when refused."""
        from contarm_interfaces.srv import PlanPath

        response = self.plan_path(PlanPath.Request(spec=spec, obstacles=list(obstacles), skip_tendons=skip_tendons),
                                  timeout)
        if not response.success:
            raise PlanError(response.message)
        return PlanResult(
            points=np.array([xyz(p.pose.position) for p in response.path.poses]).reshape(-1, 3),
            commands=np.array([c.values for c in response.commands], float).reshape(len(response.commands), -1),
            predicted_errors=np.array(response.predicted_errors, float),
            control_points=np.array([xyz(c) for c in response.control_points]).reshape(-1, 3),
            length=float(response.path_length), clearance=float(response.min_clearance), message=response.message)

    def track(self, spec=None, closed_loop: bool = False, compensate_load: bool = False, obstacles=(),
              sample_time: float = 0.0, on_feedback=None, timeout: float = 300.0, input_shaping: str = "",
              residual_time: float = 0.0, learning_runs: int = 0) -> TrackResult:
        """track_path of a PathSpec; `on_feedback(feedback)` runs in the executor (never block in it).
        `input_shaping` ("zv", "zvd"), `residual_time` [s] and `learning_runs`: see the TrackPath action."""
        from contarm_interfaces.action import TrackPath

        goal = TrackPath.Goal(spec=spec, obstacles=list(obstacles), closed_loop=closed_loop,
                              compensate_load=compensate_load, sample_time=sample_time, input_shaping=input_shaping,
                              residual_time=residual_time, learning_runs=int(learning_runs))
        result = self.track_path(goal, (lambda msg: on_feedback(msg.feedback)) if on_feedback else None, timeout)
        return TrackResult(
            success=bool(result.success), message=result.message, points_sent=int(result.points_sent),
            planned=np.array([xyz(p) for p in result.planned]).reshape(-1, 3),
            measured=np.array([xyz(p) for p in result.measured]).reshape(-1, 3),
            max_abs_error=np.array(xyz(result.max_abs_error)), rms_error=np.array(xyz(result.rms_error)),
            max_abs_error_percent=np.array(xyz(result.max_abs_error_percent)),
            points_unmeasured=int(result.points_unmeasured), points_measured_late=int(result.points_measured_late),
            schedule_slips=int(result.schedule_slips),
            max_command_gap=float(result.max_command_gap),
            residual_vibration=np.array(xyz(result.residual_vibration)), mode_frequency=float(result.mode_frequency),
            mode_damping=float(result.mode_damping), shaping_delay=float(result.shaping_delay),
            run_max_abs_error_percent=np.array([xyz(v) for v in result.run_max_abs_error_percent]).reshape(-1, 3),
            learning_lead=int(result.learning_lead))

    def forward(self, inputs, sequence: bool = False, timeout: float = 60.0) -> np.ndarray:
        """forward_kinematics: tendon tensions [N] (N, r) -> tip positions (N, 3) [m] (steady state, or
        with `sequence` the model's free run over them); PlanError when refused."""
        from contarm_interfaces.msg import TendonCommand
        from contarm_interfaces.srv import ForwardKinematics

        request = ForwardKinematics.Request(inputs=[TendonCommand(mode=TendonCommand.MODE_TENSION,
                                                                  values=[float(v) for v in row])
                                                    for row in np.atleast_2d(np.asarray(inputs, float))])
        request.evaluation = (ForwardKinematics.Request.EVALUATE_SEQUENCE if sequence
                              else ForwardKinematics.Request.EVALUATE_STEADY_STATE)
        response = self._wait(self._service(ForwardKinematics, "forward_kinematics").call_async(request), timeout,
                              "forward_kinematics")
        if not response.success:
            raise PlanError(response.message)
        return np.array([xyz(p) for p in response.positions]).reshape(-1, 3)

    def inverse(self, targets, refine: bool = True, tolerance: float = 0.0, timeout: float = 120.0) -> InverseResult:
        """inverse_kinematics: target positions (N, 3) [m] -> tendon values and predicted errors. A
        refused request raises PlanError; one above its tolerance comes back with `success` False."""
        from contarm_interfaces.srv import InverseKinematics

        request = InverseKinematics.Request(targets=[point_msg(t) for t in np.atleast_2d(np.asarray(targets, float))],
                                            refine=refine, tolerance=tolerance)
        response = self._wait(self._service(InverseKinematics, "inverse_kinematics").call_async(request), timeout,
                              "inverse_kinematics")
        if not response.success and not response.commands:
            raise PlanError(response.message)
        return InverseResult(success=bool(response.success), message=response.message,
                             values=np.array([c.values for c in response.commands], float),
                             predicted=np.array([xyz(p) for p in response.predicted_positions]).reshape(-1, 3),
                             errors=np.array(response.predicted_errors, float))

    def _service(self, srv_type, name: str):
        if name not in self._clients:
            self._clients[name] = self.node.create_client(srv_type, name)
            if not self._clients[name].wait_for_service(timeout_sec=30.0):
                raise TimeoutError(f"service {name} did not appear")
        return self._clients[name]
