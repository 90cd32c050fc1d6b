"""cosserat_node: the simulated arm, a stand-in for roboarm_node.

    ros2 run contarm_sim cosserat_node --ros-args -p config:=roboarm
    cosserat_node --ros-args -p rate:=33.3 -p noise_std:=0.0005

Subscribes `tendon_command` (contarm_interfaces/TendonCommand, tension mode, or
servo-position mode through the config's servo model). At `rate` it advances
the actuator lag and the rod (below) and publishes
`ee_position` (geometry_msgs/PointStamped, with optional Gaussian noise),
`actuator_state` (sensor_msgs/JointState: servo angle [rad], tension [N]) and
`backbone` (nav_msgs/Path, base, spacers and tip). With `lockstep` there is
no timer: each accepted command advances the arm by one sample (1/rate) and
publishes at once, stamped with the command's own stamp (the state that command
produced: a late message is never taken for a newer command's answer), so a run
is deterministic and goes as fast as the commands come (far faster than real
time when the sender does not wait). A bad command is rejected
with a logged reason and an ArmEvent on `events`; a solver failure keeps the
last good state. `tip_mass`, `tip_force`, `noise_std` and `obstacle` (a rigid
sphere the tip sticks to on contact, contarm_sim/contact.py) can be changed at
run time (`ros2 param set`). With `cameras` each sample's image pair of the tip
LED is rendered and published `camera_latency` s after the instant it shows
(stamped with that instant: a camera's exposure, readout and transfer; settable
at run time too). With `tension_source:=measured` the rod follows the
tensions measured on `measured_tensions` (JointState effort) instead of
`tendon_command`: remapped to roboarm_node's actuator_state against the
emulator, the hardware graph drives the simulated arm. On its clock (not
lockstep) a tendon_command older than `max_command_age` on arrival is dropped
with a COMMAND_STALE event, as roboarm_node does (contarm_common/command_age.py),
and only the newest queued command is kept. Stamps (DESIGN.md): on its clock a
command acts from the first sample instant at or after its stamp (zero: the next
one; contarm_common.command_age.CommandSchedule; one that arrives after that instant
was simulated acts from the next, logged and counted), and every sample's messages are
stamped with that sample's instant, taken before the solve, so `ee_position`
stamped t shows the latest command stamped at or before t that had arrived by t. By default
(`dynamics:=true`) the rod is the dynamic one (contarm_sim/dynamics.py: inertia, Kelvin-Voigt
damping, air drag, tendon friction, the arm file's `dynamics` and `backbone.damping`), advanced
in whole sub-steps of each sample (on the clock, or one sample per command in lockstep);
`dynamics:=false` solves the quasi-static shape of each sample instead;
the rigid obstacle is then the dynamic rod's (the tip sticks where it met the
sphere, its momentum taken by the impact; DynamicRod.step).
"""
from __future__ import annotations

import math
import sys
import threading

import numpy as np
from contarm_common.arm import ConfigError, load_config
from contarm_common.command_age import JUDGEMENTS, CommandAgeGate, CommandSchedule, sample_instants
from contarm_common.commands import CommandError, in_arm_order
from contarm_common.ros.helper_thread import HelperNodeThread
from contarm_common.ros.node_main import run_node
from contarm_common.ros.params import DYNAMIC, EMPTY_DOUBLES, ParameterError, declare_validated
from contarm_common.servo import ServoModel
from geometry_msgs.msg import PointStamped, PoseStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.time import Time
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, JointState

from contarm_interfaces.msg import ArmEvent, TendonCommand
from contarm_sim.actuation import ActuatorLag, ServoActuator
from contarm_sim.contact import SphereObstacle, StickingContact
from contarm_sim.dynamics import DEFAULT_STEP, DynamicRod, DynamicsSettings
from contarm_sim.solver import ConvergenceError, Loads, StaticSolver, quaternion_from_matrix

MAX_SIMULATED = 100   # [samples] the most a late timer callback catches up (sample_instants)
STATIC_STEP = 0.015   # [m] the quasi-static rod's step by default (its tip within 5e-9 m of 3.75 mm steps)


def command_tensions(msg: TendonCommand, names: list[str], config, servo: ServoModel) -> np.ndarray:
    """Validated tensions [N] in config order from a TendonCommand; raises CommandError."""
    values = in_arm_order(msg.values, msg.names, names)
    if msg.mode == TendonCommand.MODE_TENSION:
        tensions = values
    elif msg.mode == TendonCommand.MODE_SERVO_POSITION:
        try:
            tensions = servo.tensions(values)
        except ValueError as error:
            raise CommandError(str(error)) from None
    else:
        raise CommandError(f"unknown mode {msg.mode}")
    try:
        return config.check_tensions(tensions)
    except ValueError as error:
        raise CommandError(str(error)) from None


OBSTACLE_NEEDS = "needs x, y, z, radius [m] with 0 <= radius <= 1 (or nothing: none)"


def valid_obstacle(value) -> bool:
    """[] (none) or [x, y, z, radius] finite with radius in [0, 1] m (0: none)."""
    return len(value) == 0 or (len(value) == 4 and all(math.isfinite(x) for x in value) and 0.0 <= value[3] <= 1.0)


class CosseratNode(Node):
    def __init__(self, **node_options) -> None:
        """`node_options`: rclpy Node's keyword arguments (e.g. parameter_overrides, for a node run
        in-process); `ros2 run` passes none."""
        super().__init__("cosserat", **node_options)
        p = declare_validated(self, {
            "config": ("roboarm", "arm configuration: a YAML path or a shipped name", None),
            "rate": (33.3, "publishing and simulation rate [Hz]", (0.1, 1000.0)),
            "noise_std": (0.0, "std of Gaussian noise added to ee_position [m]", (0.0, 0.1), DYNAMIC),
            "tip_mass": (0.0, "mass carried at the tip [kg]", (0.0, 1.0), DYNAMIC),
            "tip_force": ([0.0, 0.0, 0.0], "dead tip force in contarm_base [N]",
                          lambda v: (len(v) == 3 and all(math.isfinite(x) for x in v)) or "need 3 finite numbers",
                          DYNAMIC),
            "gravity": (True, "apply the config's gravity", None),
            "time_constant": (-1.0, "actuator lag [s]; -1 = the config's, 0 = none", (-1.0, 100.0)),
            "integration_step": (-1.0, "largest integration step of the rod solver [m]; -1 = the solver's "
                                 "default (0.015 quasi-static, 0.03 dynamic: contarm_sim.dynamics.DEFAULT_STEP)",
                                 (-1.0, 0.1)),
            "seed": (0, "seed of the output noise", (0, 2 ** 31 - 1)),
            "cameras": ("none", "publish camera/left|right/image_raw of the tip LED: 'none', 'default' the "
                        "simulated rig of contarm_vision, or a stereo calibration YAML (vision in the loop)",
                        lambda v: bool(v) or "empty: say 'none'"),
            "camera_latency": (0.0, "with cameras: each image pair is published this long [s] after the sample "
                               "instant it shows and is stamped with (a camera's exposure, readout and transfer; "
                               "0: as soon as it is rendered)", (0.0, 1.0), DYNAMIC),
            "lockstep": (False, "advance one sample per accepted command instead of on a timer", None),
            "max_command_age": (0.1, "on the clock (not lockstep): drop a tendon_command older than this on "
                                "arrival [s]; 0 = never", (0.0, 3600.0)),
            "command_age_by": ("stamp", "how a command's age is judged: 'stamp' (arrival - header stamp; machines "
                               "need synchronised clocks) or 'arrival' (delay beyond the fastest seen)",
                               lambda v: v in JUDGEMENTS or f"must be one of {JUDGEMENTS}"),
            "tension_source": ("command", "what drives the rod: 'command' (tendon_command) or 'measured' (the effort "
                               "[N] of sensor_msgs/JointState on measured_tensions, e.g. roboarm_node's "
                               "actuator_state against the emulator: the hardware path)",
                               lambda v: v in ("command", "measured") or "must be command or measured"),
            "obstacle": (EMPTY_DOUBLES, "rigid sphere the tip sticks to on contact: centre x, y, z and radius [m] "
                         "in contarm_base; unset: none (at run time a radius of 0 removes it)",
                         lambda v: valid_obstacle(v) or OBSTACLE_NEEDS, DYNAMIC),
            "frame_id": ("contarm_base", "frame of the published positions", lambda v: bool(v) or "empty"),
            "dynamics": (True, "the dynamic rod (inertia, damping, drag, tendon friction: contarm_sim/dynamics.py, "
                         "the arm file's dynamics and backbone.damping blocks) in sub-steps of each sample; false: "
                         "the quasi-static shape (the paper's comparison, the fast option)", None),
        })
        try:
            self.config = load_config(p["config"])
        except ConfigError as error:
            raise ParameterError(f"parameter 'config': {error}") from None
        self.names = self.config.tendon_names
        self.servo = ServoModel(self.config)
        if -1.0 < p["integration_step"] < 1e-4:
            raise ParameterError(f"parameter 'integration_step': {p['integration_step']} m; it must be -1 (the "
                                 "solver's default) or within [1e-4, 0.1] m")
        static_step = STATIC_STEP if p["integration_step"] < 0 else p["integration_step"]
        self.solver = StaticSolver(self.config, step=static_step)
        tc = self.config.actuation.time_constant if p["time_constant"] < 0 else p["time_constant"]
        pre = self.config.actuation.pretension
        # the actuation box in time: the arm file's servo dynamics if it has them, else the first-order lag
        self.lag = (ServoActuator(self.config, np.full(len(self.names), pre)) if self.config.actuation.servo
                    else ActuatorLag(tc, np.full(len(self.names), pre)))
        self.commanded = np.full(len(self.names), pre)
        self.schedule = CommandSchedule()
        self._last_instant: int | None = None    # [ns] the last sample instant on the clock whose command was chosen
        # on the clock, the inputs' callbacks (this node's executor) run beside the samples' (the clock's thread):
        # the schedule and _last_instant under one lock, a sample's tick and a parameter's change under another
        self._inputs_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self.unpublished_samples = 0   # simulated on the clock but not published: the node fell behind
        self.lost_samples = 0          # on the clock's schedule but not simulated (a clock step)
        self.late_commands = 0   # arrived after the sample instant their stamp named had been simulated
        self.dt = 1.0 / p["rate"]
        self.gravity = p["gravity"]
        self.frame_id = p["frame_id"]
        self.noise_std = p["noise_std"]
        self.tip_mass = p["tip_mass"]
        self.tip_force = np.array(p["tip_force"], float)
        self.rng = np.random.default_rng(p["seed"])
        self.camera_latency = p["camera_latency"]
        self.rod = None
        self.contact = self._contact_for(p["obstacle"]) if not p["dynamics"] else None
        if p["dynamics"]:
            # sub-steps of the arm file's time_step or shorter, a whole number per sample
            substeps = max(1, math.ceil(self.dt / self.config.dynamics.time_step - 1e-9))
            self.substeps = substeps
            self.rod = DynamicRod(self.config, DynamicsSettings.from_config(self.config, time_step=self.dt / substeps),
                                  step=DEFAULT_STEP if p["integration_step"] < 0 else p["integration_step"])
            self.solution = self.rod.rest(self._loads(self.lag.state))
            self.rod.obstacle = self._sphere(p["obstacle"])
        else:
            self.solution = self._solve(self._loads(self.lag.state))
        self.add_on_set_parameters_callback(self._on_parameters)

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.ee_pub = self.create_publisher(PointStamped, "ee_position", reliable)
        self.state_pub = self.create_publisher(JointState, "actuator_state", reliable)
        self.backbone_pub = self.create_publisher(Path, "backbone", reliable)
        self.event_pub = self.create_publisher(ArmEvent, "events", reliable)
        self.lockstep = p["lockstep"]
        self.age_gate = CommandAgeGate(0.0 if self.lockstep else p["max_command_age"], p["command_age_by"])
        if p["tension_source"] == "measured":
            self.create_subscription(JointState, "measured_tensions", self._on_measured, reliable)
        else:
            # lockstep answers every command, so none may fall out of the queue while a slow solve
            # runs; on the clock only the newest matters (a deep queue would replay the past after
            # an outage)
            every = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
            newest = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
            self.create_subscription(TendonCommand, "tendon_command", self._on_command,
                                     every if self.lockstep else newest)
        self.rig = None
        if p["cameras"] != "none":
            try:
                from contarm_vision.camera import CalibrationError, StereoCalibration
                from contarm_vision.render import render_leds
                from contarm_vision.rig import default_rig
            except ImportError:
                raise ParameterError("parameter 'cameras' needs contarm_vision installed") from None
            try:
                self.rig = default_rig() if p["cameras"] == "default" else StereoCalibration.from_yaml(p["cameras"])
            except CalibrationError as error:
                raise ParameterError(f"parameter 'cameras': {error}") from None
            from rclpy.qos import qos_profile_sensor_data

            self.render_leds = render_leds
            self.image_pubs = {side: self.create_publisher(Image, f"camera/{side}/image_raw", qos_profile_sensor_data)
                               for side in ("left", "right")}
        # on the clock the samples run on a timer of a helper node (`<name>_clock`: no topics, no parameters),
        # spun by an executor of its own in a thread of its own; this node's executor takes the inputs and the
        # parameters. In one executor a command that came while a sample's solve outlasted the sample period
        # (the dynamic rod's first steps with a load put on, two camera images rendered beside it) waited, and
        # rclpy takes the ready timers first: the next instant went without it and it acted a sample after its
        # stamp ("came after it" below), on the twin's and the vision graph's load runs at the first
        # compensation command after the detection.
        self._sampler = None
        self.timer = None
        if not self.lockstep:
            self._sampler = HelperNodeThread(self, "clock", "clock", start_parameter_services=False)
            self.timer = self._sampler.node.create_timer(self.dt, self._on_clock)
        self.get_logger().info(
            f"simulating {self.config.name} ({len(self.names)} tendons, L = {self.config.length:.3f} m) "
            f"at {p['rate']:g} Hz" + (" (lockstep: one sample per command)" if self.lockstep else "")
            + (", servo dynamics" if self.config.actuation.servo else f", lag {tc:g} s")
            + (f", dynamics in {self.substeps} sub-steps of {self.dt / self.substeps * 1000:.2f} ms"
               if self.rod is not None else ", quasi-static"))
        if self._sampler is not None:
            self._sampler.start()   # last: its first sample may come at once

    @staticmethod
    def _sphere(obstacle) -> SphereObstacle | None:
        if len(obstacle) == 0 or obstacle[3] <= 0:
            return None
        return SphereObstacle(tuple(float(v) for v in obstacle[:3]), float(obstacle[3]))

    def _contact_for(self, obstacle) -> StickingContact | None:
        sphere = self._sphere(obstacle)
        return None if sphere is None else StickingContact(self.solver, sphere)

    def _solve(self, loads: Loads):
        return self.contact.solve(loads) if self.contact is not None else self.solver.solve(loads)

    def _loads(self, tensions) -> Loads:
        return Loads(np.asarray(tensions, float), self.tip_force.copy(), np.zeros(3), self.tip_mass, self.gravity)

    def _on_parameters(self, params) -> SetParametersResult:
        updates = {}
        for param in params:
            if param.name == "tip_mass":
                if not (isinstance(param.value, float) and 0.0 <= param.value <= 1.0):
                    return SetParametersResult(successful=False, reason="tip_mass must be within [0, 1] kg")
                updates["tip_mass"] = param.value
            elif param.name == "camera_latency":
                if not (isinstance(param.value, float) and 0.0 <= param.value <= 1.0):
                    return SetParametersResult(successful=False, reason="camera_latency must be within [0, 1] s")
                updates["camera_latency"] = param.value
            elif param.name == "noise_std":
                if not (isinstance(param.value, float) and 0.0 <= param.value <= 0.1):
                    return SetParametersResult(successful=False, reason="noise_std must be within [0, 0.1] m")
                updates["noise_std"] = param.value
            elif param.name == "obstacle":
                value = list(param.value) if param.value is not None else []
                if not (valid_obstacle(value) and all(isinstance(v, float) for v in value)):
                    return SetParametersResult(successful=False, reason=f"obstacle {OBSTACLE_NEEDS}")
                if self.rod is not None:
                    updates["obstacle"] = self._sphere(value)   # the dynamic rod's next step meets it
                else:
                    updates["contact"] = self._contact_for(value)
            elif param.name == "tip_force":
                value = list(param.value) if param.value is not None else []
                if len(value) != 3 or not all(isinstance(v, float) and math.isfinite(v) for v in value):
                    return SetParametersResult(successful=False, reason="tip_force needs 3 finite numbers [N]")
                updates["tip_force"] = np.array(value, float)
            else:
                return SetParametersResult(successful=False, reason=f"{param.name} is read-only")
        with self._state_lock:   # between two samples, never within one
            for name, value in updates.items():
                setattr(self.rod if name == "obstacle" else self, name, value)
        for name, value in updates.items():
            self.get_logger().info(f"{name} set to {value}")
        return SetParametersResult(successful=True)

    def _event(self, kind: int, severity: int, message: str, values=()) -> None:
        event = ArmEvent(kind=kind, severity=severity, source=self.get_fully_qualified_name(),
                         message=message, values=[float(v) for v in values])
        event.header.stamp = self.get_clock().now().to_msg()
        self.event_pub.publish(event)

    def _on_command(self, msg: TendonCommand) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        verdict = self.age_gate.judge(stamp, self.get_clock().now().nanoseconds * 1e-9)
        if verdict.stale:
            message = self.age_gate.explain(verdict)
            self.get_logger().warning(message)
            self._event(ArmEvent.KIND_COMMAND_STALE, ArmEvent.SEVERITY_WARN, message,
                        values=[verdict.age, self.age_gate.max_age])
            return
        try:
            tensions = command_tensions(msg, self.names, self.config, self.servo)
            if not self.lockstep:   # on the clock: from the first sample instant at or after its stamp
                # judged by arrival the sender's clock is not ours: its stamps say nothing of when to act
                by_stamp = self.age_gate.judged_by == "stamp"
                with self._inputs_lock:
                    self.schedule.add(stamp if by_stamp else 0.0, tensions)
                    chosen_through = self._last_instant
                if by_stamp and chosen_through is not None and stamp * 1e9 <= chosen_through:
                    # the instant it was stamped for is simulated already: it acts from the next one, a
                    # sample (or more) later than its stamp says (a sender whose stamps race our ticks)
                    self.late_commands += 1
                    self.get_logger().warning(
                        f"a tendon_command stamped {(chosen_through - stamp * 1e9) * 1e-6:.1f} ms before the "
                        f"last sample instant simulated came after it: it acts from the next instant, later than "
                        f"its stamp says ({self.late_commands} so far)",
                        throttle_duration_sec=1.0)
                return
        except CommandError as error:
            self._refuse("tendon_command", error)
            return
        except OverflowError as error:
            self._refuse("tendon_command", CommandError(f"dropped: {error}"))
            return
        self.commanded = tensions
        self._accepted(msg.header.stamp)

    def _on_measured(self, msg: JointState) -> None:
        """Measured tendon tensions (JointState effort [N], by name) drive the rod."""
        try:
            if len(msg.effort) != len(msg.name) or sorted(msg.name) != sorted(self.names):
                raise CommandError(f"needs effort for each of {self.names}, got names {list(msg.name)} and "
                                   f"{len(msg.effort)} efforts")
            order = {name: k for k, name in enumerate(msg.name)}
            tensions = np.array([msg.effort[order[name]] for name in self.names], float)
            if not np.all(np.isfinite(tensions)):
                raise CommandError(f"efforts not finite: {tensions.tolist()}")
            # a measured tension may sit a little outside the command limits (load-cell noise, slack)
            act = self.config.actuation
            self.commanded = np.clip(tensions, 0.0, act.tension_max)
        except CommandError as error:
            self._refuse("measured_tensions", error)
            return
        self._accepted(msg.header.stamp)

    def _refuse(self, topic: str, error: CommandError) -> None:
        self.get_logger().warning(f"rejected {topic}: {error}")
        self._event(ArmEvent.KIND_COMMAND_REFUSED, ArmEvent.SEVERITY_WARN, f"rejected {topic}: {error}")

    def _accepted(self, stamp) -> None:
        """A new input is in: with lockstep it advances the arm one sample, answered with its stamp."""
        if self.lockstep:
            self._tick(stamp if (stamp.sec or stamp.nanosec) else None)

    def _on_clock(self) -> None:
        """The sample instants on the timer: the state at each, stamped with it (taken before the solve,
        so a command arriving during the solve is not in a state stamped after it), from the command
        due by then (CommandSchedule). The instants are the timer's own schedule, not when its callback
        ran (sample_instants): on a loaded machine a callback comes late by up to a sample, and the
        command a sample reflects would then depend on that lateness."""
        now = self.get_clock().now().nanoseconds
        until = self.timer.time_until_next_call()
        nominal = now + until - self.timer.timer_period_ns if until is not None else now
        instants = sample_instants(self._last_instant, min(nominal, now), self.timer.timer_period_ns,
                                   max_simulated=MAX_SIMULATED)
        if instants.unpublished:
            self.unpublished_samples += instants.unpublished
            self.get_logger().warning(
                f"{instants.unpublished} sample(s) simulated but not published: the timer's callback came that "
                f"late (the rod moved on meanwhile; its measurements of that time are lost; "
                f"{self.unpublished_samples} so far)")
        if instants.lost:
            self.lost_samples += instants.lost
            self.get_logger().warning(f"{instants.lost} sample instant(s) lost: the clock stepped or the callback "
                                      f"came over {MAX_SIMULATED} samples late (the rod did not move over them; "
                                      f"{self.lost_samples} so far)")
        for k, instant in enumerate(instants.simulated):
            with self._inputs_lock:   # the command for this instant chosen: one that comes later acts next
                due = self.schedule.due(instant * 1e-9)
                self._last_instant = instant
            if due is not None:
                self.commanded = due
            stamp = Time(nanoseconds=instant, clock_type=self.get_clock().clock_type).to_msg()
            with self._state_lock:
                self._tick(stamp, publish=k >= instants.unpublished)

    def _tick(self, stamp=None, publish: bool = True) -> None:
        previous = self.lag.state.copy()
        commanded = self.commanded   # the sample's input, whatever measured tensions come meanwhile
        try:
            if self.rod is None:
                tensions = self.lag.step(commanded, self.dt)
                if publish or self.contact is not None:   # the quasi-static shape has no past but the contact's
                    self.solution = self._solve(self._loads(tensions))
            else:   # the lag and the rod advance together, sub-step by sub-step
                for _ in range(self.substeps):
                    self.solution = self.rod.step(self._loads(self.lag.step(commanded, self.dt / self.substeps)))
        except (ConvergenceError, ValueError) as error:
            self.lag.state = previous  # keep the last good state
            self.get_logger().error(f"solver failed, keeping the last shape: {error}")
            self._event(ArmEvent.KIND_INFO, ArmEvent.SEVERITY_ERROR, f"solver failed: {error}")
        if publish:
            self._publish(stamp)

    def _publish(self, stamp=None) -> None:
        stamp = stamp or self.get_clock().now().to_msg()
        tip = self.solution.tip_position
        if self.noise_std > 0:
            tip = tip + self.rng.normal(0.0, self.noise_std, 3)
        point = PointStamped()
        point.header.stamp = stamp
        point.header.frame_id = self.frame_id
        point.point.x, point.point.y, point.point.z = (float(v) for v in tip)
        self.ee_pub.publish(point)

        tensions = self.solution.loads.tensions
        state = JointState(name=self.names,
                           position=self.servo.ticks_to_rad(self.servo.ticks(tensions)).tolist(),
                           effort=tensions.tolist())
        state.header.stamp = stamp
        self.state_pub.publish(state)

        shape = Path()
        shape.header.stamp = stamp
        shape.header.frame_id = self.frame_id
        rows = np.concatenate([[0], self.solution.spacer_index])
        for row in rows:
            pose = PoseStamped()
            pose.header = shape.header
            x, y, z = (float(v) for v in self.solution.positions[row])
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = x, y, z
            qw, qx, qy, qz = quaternion_from_matrix(self.solution.rotations[row])
            pose.pose.orientation.x, pose.pose.orientation.y = qx, qy
            pose.pose.orientation.z, pose.pose.orientation.w = qz, qw
            shape.poses.append(pose)
        self.backbone_pub.publish(shape)
        if self.rig is not None:
            self._publish_images(stamp, self.solution.tip_position)  # the cameras see the true tip

    def _publish_images(self, stamp, tip) -> None:
        pair = []
        for side, camera in (("left", self.rig.left), ("right", self.rig.right)):
            frame = self.render_leds(camera, np.asarray(tip)[None], rng=self.rng)
            msg = Image(height=frame.shape[0], width=frame.shape[1], encoding="mono8", step=frame.shape[1],
                        data=frame.tobytes())
            msg.header.stamp = stamp
            msg.header.frame_id = f"camera_{side}"
            pair.append((side, msg))
        shown = stamp.sec + 1e-9 * stamp.nanosec
        wait = self.camera_latency - (self.get_clock().now().nanoseconds * 1e-9 - shown)
        if wait <= 0.0:
            self._send_images(pair)
            return
        timer = None
        host = self if self._sampler is None else self._sampler.node   # the node whose executor runs the sample

        def release():   # a one-shot timer per pair: the pair goes out `camera_latency` after its instant
            timer.cancel()
            host.destroy_timer(timer)
            self._send_images(pair)

        timer = host.create_timer(wait, release)

    def _send_images(self, pair) -> None:
        for side, msg in pair:
            self.image_pubs[side].publish(msg)


    def destroy_node(self) -> None:
        if self._sampler is not None:
            self._sampler.close()
        super().destroy_node()


def main(args=None) -> int:
    return run_node(CosseratNode, "cosserat_node", args, startup_errors=(ParameterError, ConvergenceError))


if __name__ == "__main__":
    sys.exit(main())
