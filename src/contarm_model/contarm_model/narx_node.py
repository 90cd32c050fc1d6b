"""narx_node: the identified models as ROS 2 services, and a running estimate.

    ros2 run contarm_model narx_node --ros-args -p forward_model:=runs/fk -p inverse_model:=runs/ik
    narx_node --ros-args -p forward_model:=runs/fk -p config:=roboarm

Services:
  forward_kinematics (contarm_interfaces/ForwardKinematics): tendon inputs, one
    sample or a sequence, to positions (free run from rest, or steady state).
  inverse_kinematics (contarm_interfaces/InverseKinematics): targets to tendon
    inputs within the limits, with the forward model's predicted positions and
    errors; targets outside the trained workspace are refused.
Topic: ee_position_estimate (geometry_msgs/PointStamped), the forward model run
  over the tendon_command stream (one step per command).
Bad requests get success = false and a message; the node keeps serving.
"""
from __future__ import annotations

import math
import sys

import numpy as np
from contarm_common.commands import CommandError, in_arm_order
from contarm_common.ros.node_main import run_node
from contarm_common.ros.params import ParameterError, declare_validated
from contarm_common.servo import AX12_TICKS, SERVO_HOME_TICKS
from geometry_msgs.msg import Point, PointStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from contarm_interfaces.msg import TendonCommand
from contarm_interfaces.srv import ForwardKinematics, InverseKinematics
from contarm_model.inverse import InverseKinematics as Ik
from contarm_model.inverse import WorkspaceError
from contarm_model.modelio import ModelError, load_model
from contarm_model.narx import input_operators, limit_threads

MODES = {"tension": TendonCommand.MODE_TENSION, "servo_position": TendonCommand.MODE_SERVO_POSITION}


class RequestError(ValueError):
    """A service request or command that cannot be served; the reason goes back to the caller."""


class NarxNode(Node):
    def __init__(self) -> None:
        super().__init__("narx")
        p = declare_validated(self, {
            "forward_model": ("", "forward model directory (required)", lambda v: bool(v) or "is required"),
            "inverse_model": ("", "inverse model directory ('' = refinement from the forward model only)", None),
            "config": ("roboarm", "arm configuration: tension limits, names, L", None),
            "workspace_tolerance": (0.02, "largest distance of a target from trained positions [m]", (1e-4, 1.0)),
            "ik_tolerance": (0.001, "position tolerance of the IK refinement [m]", (1e-6, 0.1)),
            "frame_id": ("contarm_base", "frame of ee_position_estimate", lambda v: bool(v) or "empty"),
            "ik_prior_weight": (0.0, "pull of the IK answer toward the inputs of the nearest trained position "
                                "(0: least total tension only)", (0.0, 1000.0)),
            "ik_continuity": (30000.0, "weight of the squared change of each input between consecutive targets of a "
                              "path (over its upper limit), beside the least-tension term: the answers follow one "
                              "branch of a redundant arm's solutions instead of jumping between them (0: each target "
                              "alone)", (0.0, 1e7)),
            "max_sequence": (5000, "longest sequence a request may carry", (1, 1000000)),
            "threads": (1, "torch threads for the models", (1, 256)),
        })
        # one thread: these networks are small, and OpenMP workers spinning beside the executor on a
        # 2-core machine made a 30-point IK take minutes instead of 0.35 s
        limit_threads(p["threads"])
        try:
            self.forward, self.forward_meta = load_model(p["forward_model"], direction="forward")
            self.inverse, self.inverse_meta = (load_model(p["inverse_model"], direction="inverse")
                                               if p["inverse_model"] else (None, None))
        except ModelError as error:
            raise ParameterError(str(error)) from None
        from contarm_common.arm import ConfigError, load_config

        try:
            self.config = load_config(p["config"])
        except ConfigError as error:
            raise ParameterError(f"parameter 'config': {error}") from None
        meta = self.forward_meta
        if meta["input_names"] != self.config.tendon_names:
            raise ParameterError(f"forward model inputs {meta['input_names']} are not the arm's tendons "
                                 f"{self.config.tendon_names}")
        if not math.isclose(meta["arm_length"], self.config.length, rel_tol=1e-6):
            raise ParameterError(f"the forward model is for L = {meta['arm_length']} m, the config's L is "
                                 f"{self.config.length} m")
        if self.inverse_meta and self.inverse_meta["output_names"] != meta["input_names"]:
            raise ParameterError("the inverse model's outputs are not the forward model's inputs")
        self.mode = MODES[meta["actuation_mode"]]
        act = self.config.actuation
        if self.mode == TendonCommand.MODE_TENSION:
            low, high = np.full(self.config.n_tendons, act.tension_min), np.full(self.config.n_tendons, act.tension_max)
            self.rest = np.full(self.config.n_tendons, act.pretension)
        else:
            low, high = np.zeros(self.config.n_tendons), np.full(self.config.n_tendons, AX12_TICKS)
            self.rest = np.full(self.config.n_tendons, SERVO_HOME_TICKS)
        self.low, self.high = low, high
        trained_inputs = meta.get("workspace_inputs")   # [N] or [ticks], the model's input unit
        self.ik = Ik(self.forward, low, high, np.asarray(meta.get("workspace_points", []), float).reshape(-1, 3),
                     self.inverse, workspace_tolerance=p["workspace_tolerance"],
                     workspace_inputs=None if trained_inputs is None else np.asarray(trained_inputs, float),
                     prior_weight=p["ik_prior_weight"], continuity=p["ik_continuity"])
        if len(self.ik.workspace) == 0:
            raise ParameterError("the forward model carries no workspace points; retrain it with train")
        self.ik_tolerance = p["ik_tolerance"]
        self.frame_id = p["frame_id"]
        self.max_sequence = p["max_sequence"]
        self.dt = float(meta["dt"])
        # running estimate over the command stream
        lag = self.forward.spec.max_lag
        self.u_hist = np.repeat(self.rest[None], lag, axis=0)
        self.y_hist = np.repeat(self.ik.steady_state(self.rest), lag, axis=0)
        self.input_state = np.vstack([self.rest, self.rest])   # the input operators' state before u_hist[0]

        # deep queues: a burst of commands must not overwrite unread ones (KEEP_LAST)
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.estimate_pub = self.create_publisher(PointStamped, "ee_position_estimate", reliable)
        self.create_subscription(TendonCommand, "tendon_command", self._on_command, reliable)
        self.create_service(ForwardKinematics, "forward_kinematics", self._forward_kinematics)
        self.create_service(InverseKinematics, "inverse_kinematics", self._inverse_kinematics)
        self.get_logger().info(
            f"serving {p['forward_model']} ({self.forward.n_parameters} parameters)"
            + (f" and {p['inverse_model']}" if self.inverse else "") + f" for {self.config.name}")

    # -- validation ------------------------------------------------------------
    def _inputs(self, commands) -> np.ndarray:
        if not commands:
            raise RequestError("no inputs given")
        if len(commands) > self.max_sequence:
            raise RequestError(f"{len(commands)} inputs exceed max_sequence {self.max_sequence}")
        names = self.config.tendon_names
        rows = []
        for k, command in enumerate(commands):
            if command.mode != self.mode:
                raise RequestError(f"input {k}: mode {command.mode}, the model takes mode {self.mode}")
            try:
                values = in_arm_order(command.values, command.names, names)
            except CommandError as error:
                raise RequestError(f"input {k}: {error}") from None
            if np.any(values < self.low - 1e-9) or np.any(values > self.high + 1e-9):
                raise RequestError(f"input {k}: values outside [{self.low[0]:g}, {self.high[0]:g}]")
            rows.append(values)
        return np.array(rows)

    def _command(self, values: np.ndarray) -> TendonCommand:
        command = TendonCommand(mode=self.mode, names=self.config.tendon_names, values=[float(v) for v in values])
        command.header.stamp = self.get_clock().now().to_msg()
        return command

    # -- services ------------------------------------------------------------
    def _forward_kinematics(self, request, response):
        try:
            inputs = self._inputs(request.inputs)
            if request.evaluation == ForwardKinematics.Request.EVALUATE_SEQUENCE:
                positions = self.ik.sequence(inputs, self.rest)
            elif request.evaluation == ForwardKinematics.Request.EVALUATE_STEADY_STATE:
                positions = self.ik.steady_state(inputs)
            else:
                raise RequestError(f"unknown evaluation {request.evaluation}")
        except RequestError as error:
            response.success, response.message = False, str(error)
            return response
        response.positions = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in positions]
        response.success, response.sample_time = True, self.dt
        return response

    def _inverse_kinematics(self, request, response):
        try:
            if not request.targets:
                raise RequestError("no targets given")
            if len(request.targets) > self.max_sequence:
                raise RequestError(f"{len(request.targets)} targets exceed max_sequence {self.max_sequence}")
            targets = np.array([[t.x, t.y, t.z] for t in request.targets], float)
            if not np.all(np.isfinite(targets)):
                raise RequestError("targets not finite")
            if not (math.isfinite(request.tolerance) and request.tolerance >= 0):
                raise RequestError("tolerance must be >= 0")
            tolerance = request.tolerance or self.ik_tolerance
            answer = self.ik.solve(targets, self.rest, refine=request.refine, tolerance=tolerance,
                                   dynamic=request.sequence)
        except (RequestError, WorkspaceError) as error:
            response.success, response.message = False, str(error)
            return response
        response.commands = [self._command(c) for c in answer.commands]
        response.predicted_positions = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in answer.predicted]
        response.predicted_errors = [float(e) for e in answer.errors]
        worst = float(answer.errors.max())
        # the commands and predictions are filled either way, so a caller can see how far off they are
        response.success = worst <= tolerance
        response.message = f"largest predicted error {worst * 1000:.3f} mm" + (
            "" if response.success else f" at target {int(np.argmax(answer.errors))}: above the tolerance "
            f"{tolerance * 1000:.3f} mm" + ("" if self.inverse is not None or request.refine else
                                            " (no inverse model loaded: ask with refine)"))
        return response

    # -- running estimate ----------------------------------------------------------
    def _on_command(self, msg: TendonCommand) -> None:
        try:
            (values,) = self._inputs([msg])
        except RequestError as error:
            self.get_logger().warning(f"ignored tendon_command for the estimate: {error}")
            return
        # histories hold u(k-lag+1..k) and y(k-lag+1..k); predict y(k+1), where this command takes the arm
        # the input operators' state carried past the row that leaves the window (contarm_model.narx)
        _, self.input_state = input_operators(self.forward.spec, self.u_hist[:1], self.input_state)
        self.u_hist = np.vstack([self.u_hist[1:], values])
        window = np.vstack([self.u_hist, self.u_hist[-1:]])  # the last row is not used (input delay 1)
        estimate = self.forward.free_run(window, self.y_hist, input_initial=self.input_state)[-1]
        self.y_hist = np.vstack([self.y_hist[1:], estimate])
        point = PointStamped()
        point.header.stamp = self.get_clock().now().to_msg()
        point.header.frame_id = self.frame_id
        point.point.x, point.point.y, point.point.z = (float(v) for v in estimate)
        self.estimate_pub.publish(point)


def main(args=None) -> int:
    return run_node(NarxNode, "narx_node", args, startup_errors=(ParameterError,))


if __name__ == "__main__":
    sys.exit(main())
