"""roboarm_node: the RoboArm driver as a ROS 2 node.

    ros2 run contarm_hw roboarm_node --ros-args -p port:=/dev/ttyUSB0 -p baud:=1000000

Subscribes `tendon_command` (servo-position mode: ticks through the limits;
tension mode: a PI loop on the load-cell tensions drives the servo goals).
Publishes at `rate` `actuator_state` (servo angle [rad], speed [rad/s], tension
[N]), `diagnostics` (per servo and the link) and `events` (clipped or refused
commands, tension limit, slack, watchdog, alarms, link lost/restored, shutdown).
An alarmed servo stays stopped until `~/reset_alarms` (std_srvs/Trigger) succeeds.
Watchdog: no command for `watchdog_hold` s holds, for `watchdog_home` s relaxes
to home at `home_speed`. On shutdown: home at the safe speed, then torque off.

At start the servos' Return Delay Time is set to `return_delay` (default 0 us,
factory 500 us) where it differs: a cycle's seven transactions each wait it out,
and at the factory value a 100 Hz cycle does not fit its 10 ms. Their Compliance
Margins are set to `compliance_margin` (default 0 ticks, factory 1): with a
margin the horn stops anywhere within it of its goal, on the side it came from,
and repeated commands leave the tendons a tick or two apart (10 mN a tick at the
RoboArm's springs, several mm at the two-section tip).

Scheduling: the cycle runs in a thread of its own, on a fixed grid of start instants (every
1/`rate` from the first, as ros2_control's controller manager; contarm_common.realtime.CycleClock): a
cycle that overruns its period moves none of the later ones, the next starts at once if its instant
passed by at most a quarter period and otherwise the instants passed are skipped (`cycles_skipped` in
the diagnostics). The thread asks for SCHED_FIFO at `thread_priority` (default 50, as ros2_control's
controller manager; 0: normal scheduling), so that the machine's other work does not make it late;
where that is not permitted the node says so and runs at normal priority. The executor's thread
(commands, the reset service) asks for the same priority (at normal priority on a loaded machine a
command stamped 10 ms ahead was taken after its stamp); the two share the bus one transaction
attempt at a time, in turn (contarm_hw.link.TurnLock), and the node's state under a lock.

Step limit: a goal moves at most `max_step` ticks per cycle period (1/`rate`)
of time, however fast commands come (a command is written on arrival with the
fraction of the step its time since the last write allows). Tension: the
measured load-cell tension is the hard stop: a tendon read at or above
`tension_max` is never tightened, one above it is loosened `tension_backoff`
ticks per cycle (TENSION_LIMIT event). Stale commands: a command older than
`max_command_age` on arrival is dropped with a COMMAND_STALE event (judged by
its stamp, which needs synchronised clocks across machines, or by
`command_age_by:=arrival`, contarm_common/command_age.py). The subscription
keeps one command (reliable, depth 1): after an outage only the newest queued
command can arrive, and it too is judged by its age. A command stamped ahead
(judged by stamp) waits and acts from the first cycle whose sample instant is
at or after its stamp (DESIGN.md, "Stamps"; contarm_common.command_age.CommandSchedule):
a cycle writes its goals first and then reads, and `actuator_state` is stamped
with the reads' middle, so a cycle writes the commands stamped up to the instant
its reads will stand for (its start plus the median of the last 8 cycles' offsets
from start to that instant) and the state it publishes shows every command stamped at or
before its stamp. (Judged at the cycle's start instead, a command stamped
between the start and the reads' instant acted a cycle later than the state
stamped after it said; the planner, sending mid-way between the states' stamps,
then sent onto the cycles' starts, and which cycle acted on a command came down
to jitter: 10 ms, 2 mm of the 100 mm circle, from run to run.)
"""
from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque

import numpy as np
from contarm_common.command_age import JUDGEMENTS, CommandAgeGate, CommandSchedule
from contarm_common.commands import CommandError, in_arm_order
from contarm_common.realtime import FIFO_PRIORITY_MAX, CycleClock, request_fifo_priority
from contarm_common.ros.node_main import log_at_severity, run_node
from contarm_common.ros.params import ParameterError, declare_validated
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy._rclpy_pybind11 import RCLError
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from contarm_hw import control_table as ct
from contarm_hw import protocol
from contarm_hw.driver import HardwareError, RoboArmDriver
from contarm_hw.link import LinkError, SerialLink
from contarm_hw.safety import SafetyLimits, TensionLoop, Watchdog
from contarm_interfaces.msg import ArmEvent, TendonCommand

MAX_SPEED_RAD_S = round(ct.MAX_SPEED_RPM * 2 * math.pi / 60.0, 2)   # 6.18: no-load, 12 V


def _ints(n: int):
    return lambda v: (len(v) == n and all(0 <= x <= ct.AX12_TICKS for x in v)) or \
        f"needs {n} values in 0..{ct.AX12_TICKS}"


class RoboArmNode(Node):
    def __init__(self) -> None:
        super().__init__("roboarm")
        from contarm_common.arm import ConfigError, load_config
        from contarm_common.servo import ServoModel

        p0 = declare_validated(self, {"config": ("roboarm", "arm configuration: tendons and tension limits", None)})
        try:
            self.config = load_config(p0["config"])
        except ConfigError as error:
            raise ParameterError(f"parameter 'config': {error}") from None
        n = self.config.n_tendons
        self.servo_model = ServoModel(self.config)
        act = self.config.actuation
        # default position limits: the ticks of zero tension and of the tension maximum (spring model)
        low = int(max(0, np.floor(self.servo_model.ticks(np.array([0.0] * n))[0])))
        high = int(min(ct.AX12_TICKS, np.ceil(self.servo_model.ticks(np.array([act.tension_max] * n))[0])))
        params = declare_validated(self, {
            "port": ("", "serial port of the PIC32 bridge (required)", lambda v: bool(v) or "is required"),
            "baud": (1_000_000, "baud rate", (1200, 4_000_000)),
            "servo_ids": (list(range(1, n + 1)),
                          "Dynamixel id per tendon, in the config's tendon order",
                          lambda v: (len(v) == n and len(set(v)) == n and all(0 <= x <= 253 for x in v))
                          or f"needs {n} distinct ids in 0..253"),
            "loadcell_id": (100, "Protocol 1.0 id of the load-cell board", (0, 253)),
            "position_min": ([low] * n, "lowest goal per servo [ticks]", _ints(n)),
            "position_max": ([high] * n, "highest goal per servo [ticks]", _ints(n)),
            "max_step": (30.0, "largest goal change per cycle [ticks]", (0.1, float(ct.AX12_TICKS))),
            "limit_mode": ("clip", "a command outside the limits: clip or refuse",
                           lambda v: v in ("clip", "refuse") or "must be clip or refuse"),
            "tension_max": (act.tension_max, "measured tension [N] at or above which a tendon is never tightened "
                            "(above it: loosened)", (0.0, 100.0)),
            "tension_backoff": (2.0, "ticks per cycle a tendon measured above tension_max is loosened",
                                (0.0, float(ct.AX12_TICKS))),
            "max_command_age": (0.1, "drop a tendon_command older than this on arrival [s]; 0 = never",
                                (0.0, 3600.0)),
            "command_age_by": ("stamp", "how a command's age is judged: 'stamp' (arrival - header stamp; machines "
                               "need synchronised clocks) or 'arrival' (delay beyond the fastest seen)",
                               lambda v: v in JUDGEMENTS or f"must be one of {JUDGEMENTS}"),
            "tension_slack": (0.5 * act.pretension, "a tendon below this tension is slack [N]", (0.0, 100.0)),
            "watchdog_hold": (0.5, "no command for this long: hold [s]", (0.01, 3600.0)),
            "watchdog_home": (5.0, "no command for this long: relax to home [s]", (0.01, 3600.0)),
            "home_speed": (0.5, "servo speed going home [rad/s]", (0.01, MAX_SPEED_RAD_S)),
            "run_speed": (5.0, "servo moving speed while commanded [rad/s] (the AX-12A turns at most 59 rpm = "
                          "6.18 rad/s at 12 V)", (0.01, MAX_SPEED_RAD_S)),
            "kp": (20.0, "tension loop proportional gain [ticks/N]", (0.0, 10000.0)),
            "ki": (40.0, "tension loop integral gain [ticks/(N s)]", (0.0, 10000.0)),
            "tension_deadband": (-1.0, "tension loop: a tension error within this counts as none [N] (the servo "
                                 "holds whole ticks: a loop acting on the leftover of a tick walks the goal up "
                                 "and down); -1: a tick's tension by the spring model",
                                 lambda v: v == -1.0 or 0.0 <= v <= 10.0 or "must be -1 or in [0, 10] N"),
            "rate": (33.3, "control and publishing rate [Hz]", (0.1, 1000.0)),
            "timeout": (0.01, "reply timeout per transaction [s]", (0.0005, 1.0)),
            "return_delay": (0, "the servos' Return Delay Time [us], written at start where it differs (e-Manual "
                             "address 5; factory 500: seven transactions a cycle wait it, too long for 100 Hz); "
                             "-1 leaves it", lambda v: (v == -1 or (0 <= v <= 508 and v % 2 == 0))
                             or "must be -1 or an even number of microseconds in 0..508"),
            "compliance_margin": (0, "the servos' CW and CCW Compliance Margin [ticks], written at start (e-Manual "
                                  "addresses 26-27, factory 1: the horn stops anywhere within it of its goal, so "
                                  "the same goals leave the servos up to 2 ticks apart by the way they came); "
                                  "-1 leaves it", (-1, 255)),
            "retries": (2, "resends after a timeout", (0, 10)),
            "start_patience": (2.0, "how long a device that does not answer its start-up PING is pinged again "
                               "before the node fails naming it [s] (a bus just powered answers late)",
                               (0.0, 60.0)),
            "thread_priority": (50, "SCHED_FIFO priority of the cycle's thread and the executor's (as ros2_control's "
                                "controller manager: 50); 0: normal scheduling. Needs root, CAP_SYS_NICE or `ulimit -r`; "
                                "refused, the node warns and runs at normal priority", (0, FIFO_PRIORITY_MAX)),
            "gil_switch_interval": (0.0005, "[s] the interpreter's thread switch interval (sys.setswitchinterval, "
                                    "for this process): how long the cycle's thread, wanting the GIL back after "
                                    "a wait on the bus, waits at most for the executor's thread (commands, "
                                    "services) to hand it over (Python's default: 5 ms, half a 100 Hz cycle)",
                                    (1e-5, 0.1)),
        })
        if params["watchdog_hold"] > params["watchdog_home"]:
            raise ParameterError("parameter 'watchdog_hold' must not exceed 'watchdog_home'")
        if params["tension_backoff"] > params["max_step"]:
            raise ParameterError("parameter 'tension_backoff' must not exceed 'max_step'")
        try:
            self.safety = SafetyLimits(np.array(params["position_min"], float), np.array(params["position_max"], float),
                                       params["max_step"], params["tension_max"], params["tension_slack"],
                                       params["limit_mode"],
                                       params["tension_backoff"])
        except ValueError as error:
            raise ParameterError(str(error)) from None
        self.p = params
        sys.setswitchinterval(params["gil_switch_interval"])
        self.names = self.config.tendon_names
        self.dt = 1.0 / params["rate"]
        try:
            self.link = SerialLink(params["port"], params["baud"], params["timeout"], params["retries"])
            self.driver = RoboArmDriver(self.link, params["servo_ids"], params["loadcell_id"], self.safety,
                                        cycle_period=self.dt)
            self.driver.start(params["run_speed"], None if params["return_delay"] < 0 else params["return_delay"],
                              None if params["compliance_margin"] < 0 else params["compliance_margin"],
                              patience_s=params["start_patience"])
        except (LinkError, HardwareError) as error:
            raise ParameterError(str(error)) from None
        self.watchdog = Watchdog(params["watchdog_hold"], params["watchdog_home"])
        deadband = params["tension_deadband"]
        if deadband < 0:
            deadband = self.servo_model.newton_per_tick
        self.tension_loop = TensionLoop(n, params["kp"], params["ki"], self.dt, deadband=deadband)
        self.age_gate = CommandAgeGate(params["max_command_age"], params["command_age_by"])
        self.mode = None              # TendonCommand mode of the last command
        # the last accepted command, by its mode: servo goals [ticks] or target tensions [N] (the other None)
        self.goal_ticks: np.ndarray | None = None
        self.target_tensions: np.ndarray | None = None
        self.schedule = CommandSchedule()   # commands stamped ahead, until their stamp
        self.link_up = True
        self.cycles = 0
        self.command_latency = deque(maxlen=1000)  # [s] message arrival -> its SYNC_WRITE written
        self.tight: set[int] = set()   # servos held at the tension limit (events on change only)
        self.backed_off: set[int] = set()
        self.slack: set[int] = set()
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        # commands: reliable (none lost on a good link) but only the newest kept: a deep queue would
        # replay the past after an outage
        newest_command = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
        self.state_pub = self.create_publisher(JointState, "actuator_state", reliable)
        self.diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", reliable)
        self.event_pub = self.create_publisher(ArmEvent, "events", reliable)
        self.create_subscription(TendonCommand, "tendon_command", self._on_command, newest_command)
        self.create_service(Trigger, "~/reset_alarms", self._reset_alarms)
        # the bus, the goals and the schedule: the cycle's thread and the executor's (commands, the service)
        self._lock = threading.RLock()
        # [s] a cycle's start to its reads' instant (actuator_state's stamp): the median of the last cycles'
        self.read_offsets: deque[float] = deque(maxlen=8)
        self.read_offset = 0.0
        self.clock = CycleClock(self.dt, time.monotonic() + self.dt)
        self._stop = threading.Event()
        # the cycle in a thread of its own, not on a timer of the executor: rclpy's executor takes ready
        # timers before ready subscriptions and starts a timer's next call at once after an overrun, so
        # the cycle drifted (0.45 ms a cycle on a loaded machine) and a command that came during one
        # waited behind the next. Both threads under SCHED_FIFO: on a busy machine a normally scheduled
        # cycle came every 10-17 ms for 10 ms asked (a servo goal a cycle late moved the tip by
        # millimetres where a command steps fast), and a normally scheduled executor (this thread:
        # contarm_common.ros.node_main spins the node here) took a command stamped 10 ms ahead after its
        # stamp, so that it acted a cycle late, for a quarter of a path at a time
        self.realtime, scheduling = request_fifo_priority(params["thread_priority"])
        self._scheduling = threading.Event()
        self.cycle_thread = threading.Thread(target=self._run_cycles, name="roboarm_cycle", daemon=True)
        self.cycle_thread.start()
        self._scheduling.wait(5.0)
        self.get_logger().info(f"driving {n} servos {params['servo_ids']} and load cells {params['loadcell_id']} on "
                               f"{params['port']} at {params['baud']} baud, {params['rate']:g} Hz")

    def _run_cycles(self) -> None:
        """The cycle's thread: SCHED_FIFO where permitted, one cycle per instant of the clock's grid."""
        # the priority the node's thread got (inherited) or, where that was refused, asked again and logged
        self.realtime, scheduling = request_fifo_priority(self.p["thread_priority"])
        (self.get_logger().warning if self.p["thread_priority"] and not self.realtime
         else self.get_logger().info)(f"scheduling: {scheduling}")
        self._scheduling.set()
        start = self.clock.instant(0)
        while not self._stop.wait(max(0.0, start - time.monotonic())):
            try:
                self._cycle()
            except RCLError:
                return      # the context shut down under the cycle (the process is ending)
            except Exception as error:  # noqa: BLE001 (a failed cycle must not end the arm's cycles)
                self.get_logger().error(f"cycle failed: {error!r}")
            start = self.clock.next_start(time.monotonic())

    # -- commands ----------------------------------------------------------------------------
    def _event(self, kind: int, severity: int, message: str, values=(), indices=()) -> None:
        event = ArmEvent(kind=kind, severity=severity, source=self.get_fully_qualified_name(), message=message,
                         tendon_names=[self.names[k] for k in indices],
                         device_ids=[int(self.p["servo_ids"][k]) for k in indices],
                         values=[float(v) for v in values])
        event.header.stamp = self.get_clock().now().to_msg()
        self.event_pub.publish(event)
        log_at_severity(self.get_logger(), severity, message)

    def _refuse(self, reason: str) -> None:
        self._event(ArmEvent.KIND_COMMAND_REFUSED, ArmEvent.SEVERITY_WARN, f"refused tendon_command: {reason}")

    def _on_command(self, msg: TendonCommand) -> None:
        arrived = time.perf_counter()
        with self._lock:
            self._handle_command(msg, arrived)

    def _handle_command(self, msg: TendonCommand, arrived: float) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        verdict = self.age_gate.judge(stamp, self.get_clock().now().nanoseconds * 1e-9)
        if verdict.stale:
            self._event(ArmEvent.KIND_COMMAND_STALE, ArmEvent.SEVERITY_WARN, self.age_gate.explain(verdict),
                        values=[verdict.age, self.age_gate.max_age])
            return
        try:
            values = in_arm_order(msg.values, msg.names, self.names)
        except CommandError as error:
            return self._refuse(str(error))
        if msg.mode == TendonCommand.MODE_SERVO_POSITION:
            if np.any(values < 0) or np.any(values > ct.AX12_TICKS):
                return self._refuse(f"servo positions outside 0..{ct.AX12_TICKS} ticks")
        elif msg.mode == TendonCommand.MODE_TENSION:
            if np.any(values < 0) or np.any(values > self.p["tension_max"]):
                return self._refuse(f"tensions outside [0, {self.p['tension_max']:g}] N")
        else:
            return self._refuse(f"unknown mode {msg.mode}")
        if self.age_gate.judged_by == "stamp" and stamp > self.get_clock().now().nanoseconds * 1e-9:
            # stamped ahead: it acts from the first cycle at or after its stamp (DESIGN.md, "Stamps")
            try:
                self.schedule.add(stamp, (msg.mode, values))
            except OverflowError as error:
                return self._refuse(str(error))
            return
        self._apply(msg.mode, values, arrived)

    def _apply(self, mode: int, values: np.ndarray, arrived: float) -> None:
        """A checked command takes over: the goals (servo mode: written at once) or the tension targets."""
        if mode == TendonCommand.MODE_TENSION and self.mode != mode:
            self.tension_loop.reset()
        self.mode = mode
        servo_mode = mode == TendonCommand.MODE_SERVO_POSITION
        self.goal_ticks, self.target_tensions = (values, None) if servo_mode else (None, values)
        if self.watchdog.state in ("hold", "home"):
            self.driver.set_speed(self.p["run_speed"])
        self.watchdog.command(time.monotonic())
        if mode == TendonCommand.MODE_SERVO_POSITION and self.link_up:
            # position mode: the goals go out at once, not at the next cycle
            try:
                decision, _ = self.driver.command(values)
            except LinkError as error:
                self._event(ArmEvent.KIND_LINK_LOST, ArmEvent.SEVERITY_ERROR, f"serial link lost: {error}")
                self.link_up = False
                return
            self.command_latency.append(time.perf_counter() - arrived)
            self._report(decision)

    # -- the control cycle -------------------------------------------------------------------------
    def _goals(self) -> np.ndarray | None:
        state = self.watchdog.update(time.monotonic())
        if state == "hold":
            self._event(ArmEvent.KIND_WATCHDOG_HOLD, ArmEvent.SEVERITY_WARN,
                        f"no tendon_command for {self.p['watchdog_hold']:g} s: holding")
        elif state == "home":
            self._event(ArmEvent.KIND_WATCHDOG_HOME, ArmEvent.SEVERITY_WARN,
                        f"no tendon_command for {self.p['watchdog_home']:g} s: relaxing to home")
            self.driver.set_speed(self.p["home_speed"])
        if self.watchdog.state == "home":
            return np.full(len(self.names), self.driver.home)
        if self.watchdog.state != "ok" or (self.goal_ticks is None and self.target_tensions is None):
            return None  # hold: the goals stay where they are
        if self.goal_ticks is not None:
            # sent on arrival; again each cycle only while the step limit still holds it back
            return self.goal_ticks if np.any(np.abs(self.driver.goals - self.goal_ticks) > 1e-9) else None
        tensions = self.driver.tensions
        if tensions is None:
            return None
        base = self.servo_model.ticks(self.target_tensions)
        return self.tension_loop.goals(base, self.target_tensions, tensions)

    def _cycle(self) -> None:
        """One cycle: the goals out, the reads in, the state published. The goals' part and the readings'
        are under the node's lock; the reads between them are not (a servo command arriving meanwhile is
        written between two of their transactions: the link's lock)."""
        started = time.monotonic()
        with self._lock:
            # the commands due by the instant this cycle's reads will stand for (what its actuator_state is
            # stamped with), so that the state shows every command stamped at or before its stamp
            due = self.schedule.due(self.get_clock().now().nanoseconds * 1e-9 + self.read_offset)
            if due is not None:
                self._apply(*due, time.perf_counter())
            try:
                if not self.link_up:
                    self.link.reconnect()
                    self.link_up = True
                    self._event(ArmEvent.KIND_LINK_RESTORED, ArmEvent.SEVERITY_OK, f"{self.link.port} answers again")
                decision, write_seconds = self.driver.write_cycle(self._goals())
            except LinkError as error:
                return self._link_lost(error)
        try:
            readings = self.driver.read_state()
        except LinkError as error:
            with self._lock:
                return self._link_lost(error)
        with self._lock:
            self._take_readings(self.driver.take_readings(readings, decision, write_seconds), started)

    def _link_lost(self, error: LinkError) -> None:
        if self.link_up:
            self._event(ArmEvent.KIND_LINK_LOST, ArmEvent.SEVERITY_ERROR, f"serial link lost: {error}")
        self.link_up = False
        self._publish_diagnostics(None)

    def _take_readings(self, result, started: float) -> None:
        self.cycles += 1
        if np.isfinite(result.read_instant):
            self.read_offsets.append(min(max(result.read_instant - started, 0.0), self.dt))
            self.read_offset = float(np.median(self.read_offsets))
        if result.decision is not None and result.decision.refused:
            self._report(result.decision)
        self._report_tensions(result.decision)
        if not any(r.answered for r in result.servos) and self.link_up:
            self._event(ArmEvent.KIND_LINK_LOST, ArmEvent.SEVERITY_ERROR, "no servo answered this cycle")
        for k in result.new_alarms:
            self._event(ArmEvent.KIND_SERVO_ALARM, ArmEvent.SEVERITY_ERROR,
                        f"servo {self.p['servo_ids'][k]} ({self.names[k]}) alarm: "
                        f"{protocol.error_text(result.servos[k].error)}; stopped until reset", indices=[k])
        self._publish_state(result)
        self._publish_diagnostics(result)

    def _reset_alarms(self, request, response):
        """The explicit reset an alarmed servo needs: torque limit back, torque on, if the fault is gone."""
        with self._lock:
            return self._reset_alarms_now(response)

    def _reset_alarms_now(self, response):
        alarmed = sorted(self.driver.alarmed)
        if not alarmed:
            response.success, response.message = True, "no servo is in alarm"
            return response
        try:
            cleared = [k for k in alarmed if self.driver.reset_alarm(k)]
        except LinkError as error:
            response.success, response.message = False, f"serial link lost: {error}"
            return response
        for k in cleared:
            self._event(ArmEvent.KIND_ALARM_RESET, ArmEvent.SEVERITY_OK,
                        f"servo {self.p['servo_ids'][k]} ({self.names[k]}) alarm reset", indices=[k])
        still = [self.p["servo_ids"][k] for k in alarmed if k not in cleared]
        response.success = not still
        response.message = (f"reset servos {[self.p['servo_ids'][k] for k in cleared]}"
                            + (f"; servos {still} still report an alarm and stay stopped" if still else ""))
        return response

    def _report(self, decision) -> None:
        """Events for a command the safety layer changed or refused (once per command)."""
        if decision is None:
            return
        if decision.refused:
            self._event(ArmEvent.KIND_COMMAND_REFUSED, ArmEvent.SEVERITY_WARN, "; ".join(decision.reasons),
                        indices=decision.clipped)
        elif decision.clipped and self.mode == TendonCommand.MODE_SERVO_POSITION:
            self._event(ArmEvent.KIND_COMMAND_CLIPPED, ArmEvent.SEVERITY_WARN, "; ".join(decision.reasons),
                        values=decision.goals, indices=decision.clipped)

    def _report_tensions(self, decision) -> None:
        """TENSION_LIMIT and TENDON_SLACK when a tendon reaches the state, not every cycle it stays."""
        tight = set(decision.tension_limited) if decision is not None else self.tight
        backed_off = set(decision.backed_off) if decision is not None else set()
        if backed_off - self.backed_off:
            new = sorted(backed_off - self.backed_off)
            tensions = self.driver.tensions
            self._event(ArmEvent.KIND_TENSION_LIMIT, ArmEvent.SEVERITY_WARN,
                        f"tendons {[self.names[k] for k in new]} measured above the tension limit "
                        f"{self.p['tension_max']:g} N: loosened", values=[tensions[k] for k in new], indices=new)
        self.backed_off = backed_off
        tensions = self.driver.tensions
        slack = set() if tensions is None else set(np.flatnonzero(tensions < self.p["tension_slack"]).tolist())
        if tight - self.tight:
            new = sorted(tight - self.tight)
            self._event(ArmEvent.KIND_TENSION_LIMIT, ArmEvent.SEVERITY_WARN,
                        f"tendons {[self.names[k] for k in new]} at the tension limit {self.p['tension_max']:g} N: "
                        "not tightened further", indices=new)
        if slack - self.slack:
            new = sorted(slack - self.slack)
            self._event(ArmEvent.KIND_TENDON_SLACK, ArmEvent.SEVERITY_WARN,
                        f"tendons {[self.names[k] for k in new]} below {self.p['tension_slack']:g} N: slack",
                        values=[tensions[k] for k in new], indices=new)
        self.tight, self.slack = tight, slack

    def _publish_state(self, result) -> None:
        positions = np.array([r.position for r in result.servos])
        state = JointState(name=self.names,
                           position=[float(v) for v in self.servo_model.ticks_to_rad(positions)],
                           velocity=[float(r.speed) for r in result.servos],
                           effort=[float(v) for v in (result.tensions if result.tensions is not None
                                                      else np.full(len(self.names), np.nan))])
        # stamped with the instant the readings stand for (DESIGN.md, "Stamps"), the middle of the
        # reads, not the cycle's end: on this clock, that many monotonic seconds ago
        ago = max(0.0, time.monotonic() - result.read_instant) if np.isfinite(result.read_instant) else 0.0
        state.header.stamp = (self.get_clock().now() - Duration(seconds=ago)).to_msg()
        self.state_pub.publish(state)

    def _publish_diagnostics(self, result) -> None:
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        stats, parser = self.link.stats, self.link.parser.stats
        link = DiagnosticStatus(name="roboarm: link", hardware_id=self.link.port,
                                level=DiagnosticStatus.OK if self.link_up else DiagnosticStatus.ERROR,
                                message="ok" if self.link_up else "lost")
        link.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("transactions", stats.transactions), ("timeouts", stats.timeouts), ("retries", stats.retries),
            ("bad_checksums", parser.bad_checksum), ("garbage_bytes", parser.garbage_bytes),
            ("reconnects", stats.reconnects), ("cycles", self.cycles), ("cycles_skipped", self.clock.skipped),
            ("command_to_write_p99_ms", f"{np.percentile(self.command_latency, 99) * 1000:.3f}"
             if self.command_latency else "nan"))]
        array.status.append(link)
        if result is not None:
            for k, reading in enumerate(result.servos):
                alarmed = k in self.driver.alarmed
                level = DiagnosticStatus.ERROR if alarmed or not reading.answered else DiagnosticStatus.OK
                status = DiagnosticStatus(name=f"roboarm: servo {self.p['servo_ids'][k]} ({self.names[k]})",
                                          hardware_id=str(self.p["servo_ids"][k]), level=level,
                                          message="alarm: " + protocol.error_text(reading.error) if alarmed else
                                          "no answer" if not reading.answered else "ok")
                status.values = [KeyValue(key="position_ticks", value=f"{reading.position:.0f}"),
                                 KeyValue(key="goal_ticks", value=f"{self.driver.goals[k]:.0f}"),
                                 KeyValue(key="load", value=f"{reading.load:.3f}")]
                array.status.append(status)
        self.diag_pub.publish(array)

    def destroy_node(self) -> None:
        """Home at the safe speed, then torque off; then the node goes."""
        try:
            try:
                self._event(ArmEvent.KIND_SHUTDOWN, ArmEvent.SEVERITY_OK, "going home, then torque off")
            except RCLError:  # SIGINT already shut the context down: the arm still goes home
                print("roboarm_node: going home, then torque off", file=sys.stderr)
            self._stop.set()
            self.cycle_thread.join(timeout=2.0)
            arrived = self.driver.go_home(self.p["home_speed"], timeout=10.0)
            self.driver.torque(False)
            self.get_logger().info("home reached, torque off" if arrived else "torque off (home not reached)")
        except (LinkError, AttributeError) as error:
            self.get_logger().error(f"shutdown on a broken link: {error}")
        finally:
            self.link.close()
            super().destroy_node()


def main(args=None) -> int:
    return run_node(RoboArmNode, "roboarm_node", args)


if __name__ == "__main__":
    sys.exit(main())
