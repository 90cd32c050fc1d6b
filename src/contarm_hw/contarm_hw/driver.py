"""The RoboArm driver: six AX-12s and the load-cell board behind the PIC32 bridge (no ROS).

start(): ping every configured id (fail with one line naming the missing ones),
read the present positions and make them the goals (no jump), set a safe moving
speed, torque on. command(): safety-checked goals out in one SYNC_WRITE, at most
`max_step` per `cycle_period` of time however often it is called (StepBudget).
cycle(): one SYNC_WRITE of the six goals (after the safety layer; a tendon
measured above its maximum is loosened even with no new command), a READ of
position, speed and load per servo (the AX-12 has no sync read), a READ of the
six tensions. A servo reporting an alarm (overload,
overheating, input voltage) is stopped (its goal held) until reset_alarm().
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from contarm_common.servo import SERVO_HOME_TICKS

from contarm_hw import control_table as ct
from contarm_hw import protocol as p
from contarm_hw.link import SerialLink
from contarm_hw.safety import Decision, SafetyLimits, StepBudget


class HardwareError(RuntimeError):
    """A device that does not answer at start, or a bus that cannot be used."""


@dataclass
class ServoReading:
    position: float = float("nan")   # [ticks]
    speed: float = float("nan")      # [rad/s]
    load: float = float("nan")       # fraction of max torque, signed
    error: int = 0
    answered: bool = False


@dataclass
class CycleResult:
    decision: Decision | None
    servos: list[ServoReading]
    tensions: np.ndarray | None      # [N]
    write_seconds: float = 0.0
    new_alarms: list[int] = field(default_factory=list)   # servo indices
    # [s, time.monotonic()] the reads' span: the first request sent, the last reply in. The state
    # they show is of the midpoint (what actuator_state is stamped with), not of the cycle's end
    read_started: float = float("nan")
    read_finished: float = float("nan")

    @property
    def read_instant(self) -> float:
        """[s, time.monotonic()] the instant the readings stand for: the middle of their span."""
        return 0.5 * (self.read_started + self.read_finished)


class RoboArmDriver:
    def __init__(self, link: SerialLink, servo_ids, loadcell_id: int, safety: SafetyLimits,
                 home: float = SERVO_HOME_TICKS, cycle_period: float = 0.03) -> None:
        self.link = link
        self.ids = [int(i) for i in servo_ids]
        self.loadcell_id = int(loadcell_id)
        self.safety = safety
        self.home = float(home)
        self.goals = np.full(len(self.ids), self.home)
        self.alarmed: set[int] = set()   # servo indices stopped by an alarm
        self.tensions: np.ndarray | None = None
        self.budget = StepBudget(safety.max_step, cycle_period)   # max_step per cycle_period [s]

    # -- start and stop ----------------------------------------------------------------------
    def start(self, speed_rad_s: float, return_delay_us: int | None = None,
              compliance_margin: int | None = None, patience_s: float = 2.0) -> np.ndarray:
        """Ping every device, read the positions, set the speed, torque on. `return_delay_us`: the
        servos' Return Delay Time (e-Manual address 5, 2 us per unit; factory 500 us) written where it
        differs (EEPROM: not rewritten at every start); None leaves it. `compliance_margin`: the CW and
        CCW Compliance Margin [ticks] (addresses 26, 27; RAM, factory 1) written to every servo; None
        leaves it. `patience_s`: how long [s] a device that does not answer is pinged again
        (`ping_all`) before start fails naming it."""
        missing = self.ping_all(patience_s)
        if missing:
            raise HardwareError(f"no answer from ids {missing} on {self.link.port} at {self.link.baud} baud")
        if return_delay_us is not None:
            self.set_return_delay(return_delay_us)
        if compliance_margin is not None:
            self.set_compliance_margin(compliance_margin)
        positions = np.array([self.read_servo(i).position for i in self.ids])
        if not np.all(np.isfinite(positions)):
            raise HardwareError(f"could not read the present positions: {positions.tolist()}")
        self.goals = positions.copy()  # even outside the limits: the safety layer steps them in
        self.set_speed(speed_rad_s)
        self.write_goals(self.goals)
        self.torque(True)
        self.tensions = self.read_tensions()
        return positions

    def ping_all(self, patience_s: float) -> list[int]:
        """The ids (servos, then the load cells) that did not answer a PING within `patience_s` [s].
        Each is asked at least once, through the link's timeout and retries (tuned for a running
        cycle, 10 ms x 3 by default), and asked again until it answers or the time is up: a bus just
        powered, or an emulator just started on a loaded machine, answers its first pings late."""
        if not patience_s >= 0:
            raise ValueError(f"patience must be >= 0 s, got {patience_s}")
        deadline = time.monotonic() + patience_s
        missing = self.ids + [self.loadcell_id]
        while True:
            missing = [i for i in missing if self.link.transact(p.ping(i)) is None]
            if not missing or time.monotonic() >= deadline:
                return missing
            time.sleep(min(0.01, max(0.0, deadline - time.monotonic())))

    def set_return_delay(self, microseconds: int) -> None:
        """Each servo's Return Delay Time to `microseconds` (even, 0..508), written only where it differs.
        Seven transactions a cycle wait it out before each reply: at the factory 500 us a 100 Hz cycle
        of six servos and the load cells takes 9.8 ms against the emulator, 6.1 ms at 0 (measured)."""
        units = int(microseconds) // 2
        if not (0 <= units <= 254 and microseconds % 2 == 0):
            raise ValueError(f"return delay must be an even number of microseconds in 0..508, got {microseconds}")
        for ident in self.ids:
            reply = self.link.transact(p.read(ident, ct.RETURN_DELAY_TIME, 1))
            if reply is None or len(reply.params) != 1:
                raise HardwareError(f"servo {ident} did not report its return delay")
            if reply.params[0] != units and self.link.transact(
                    p.write(ident, ct.RETURN_DELAY_TIME, bytes([units]))) is None:
                raise HardwareError(f"servo {ident} did not acknowledge its return delay")

    def set_compliance_margin(self, ticks: int) -> None:
        """Both Compliance Margins of every servo to `ticks` (0..255), each write acknowledged. Within
        the margin of its goal the horn gets no torque (e-Manual, Compliance): it stops anywhere in
        goal +- margin, on the side it came from, so at the factory 1 the same goals leave a servo up
        to 2 ticks apart by the way it came; at 0 it holds the goal tick itself."""
        if not 0 <= int(ticks) <= 255 or int(ticks) != ticks:
            raise ValueError(f"compliance margin must be an integer number of ticks in 0..255, got {ticks}")
        for ident in self.ids:
            # CW (26) and CCW (27) are adjacent: one WRITE of two bytes
            if self.link.transact(p.write(ident, ct.CW_COMPLIANCE_MARGIN, bytes([int(ticks)] * 2))) is None:
                raise HardwareError(f"servo {ident} did not acknowledge its compliance margin")

    def set_speed(self, rad_s: float) -> None:
        word = ct.moving_speed_word(rad_s)
        self.link.send(p.sync_write(ct.MOVING_SPEED, 2, {i: p.u16(word) for i in self.ids}))

    def torque(self, on: bool) -> None:
        self.link.send(p.sync_write(ct.TORQUE_ENABLE, 1, {i: bytes([int(on)]) for i in self.ids}))

    def reset_alarm(self, index: int) -> bool:
        """Re-arm a servo after an alarm: torque limit back to its maximum, torque on; True if it answered."""
        ident = self.ids[index]
        ok = self.link.transact(p.write(ident, ct.TORQUE_LIMIT, p.u16(1023))) is not None
        ok = ok and self.link.transact(p.write(ident, ct.TORQUE_ENABLE, b"\x01")) is not None
        reading = self.read_servo(ident)
        if ok and reading.answered and not reading.error & p.ALARM_ERRORS:
            self.alarmed.discard(index)
            self.goals[index] = np.clip(reading.position, self.safety.position_min[index],
                                        self.safety.position_max[index])
            return True
        return False

    def go_home(self, speed_rad_s: float, timeout: float = 10.0, tolerance: float = 3.0) -> bool:
        """Relax every servo to home at a safe speed; True when all arrived."""
        self.set_speed(speed_rad_s)
        self.goals = np.clip(np.full(len(self.ids), self.home), self.safety.position_min, self.safety.position_max)
        self.write_goals(self.goals)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            positions = np.array([self.read_servo(i).position for i in self.ids])
            if np.all(np.abs(positions - self.goals) <= tolerance):
                return True
            time.sleep(0.02)
        return False

    # -- bus operations -------------------------------------------------------------------------
    def write_goals(self, goals: np.ndarray) -> float:
        rows = {i: p.u16(int(round(g))) for k, (i, g) in enumerate(zip(self.ids, goals)) if k not in self.alarmed}
        if not rows:
            return 0.0
        return self.link.send(p.sync_write(ct.GOAL_POSITION, 2, rows))

    def read_servo(self, ident: int) -> ServoReading:
        reply = self.link.transact(p.read(ident, ct.PRESENT_POSITION, 6))
        if reply is None or len(reply.params) != 6:
            return ServoReading(error=0 if reply is None else reply.code)
        data = reply.params
        return ServoReading(float(p.from_u16(data, 0)), ct.speed_rad_s(p.from_u16(data, 2)),
                            ct.load_fraction(p.from_u16(data, 4)), reply.code, True)

    def read_tensions(self) -> np.ndarray | None:
        reply = self.link.transact(p.read(self.loadcell_id, ct.LOADCELL_TENSIONS, 2 * ct.LOADCELL_CHANNELS))
        if reply is None or len(reply.params) != 2 * ct.LOADCELL_CHANNELS:
            return None
        return np.array([p.from_u16(reply.params, 2 * k) * ct.TENSION_UNIT_N for k in range(len(self.ids))])

    def command(self, requested: np.ndarray, now: float | None = None) -> tuple[Decision, float]:
        """Safety-checked goals out in one SYNC_WRITE; (decision, seconds the write took).
        `now` [s, time.monotonic()]: when, for the step budget."""
        now = time.monotonic() if now is None else now
        decision = self.safety.apply(requested, self.goals, self.tensions, self.budget.allowance(now))
        if decision.refused:
            return decision, 0.0
        goals = decision.goals.copy()
        for k in self.alarmed:
            goals[k] = self.goals[k]
        self.goals = goals
        self.budget.wrote(now)
        return decision, self.write_goals(self.goals)

    def cycle(self, requested: np.ndarray | None) -> CycleResult:
        """One control cycle: safety-checked goals out (if any), servo states and tensions in
        (write_cycle, read_state, take_readings, which a caller sharing the driver between threads runs
        apart: the reads need no other lock than the link's)."""
        decision, write_seconds = self.write_cycle(requested)
        return self.take_readings(self.read_state(), decision, write_seconds)

    def write_cycle(self, requested: np.ndarray | None) -> tuple[Decision | None, float]:
        """A cycle's goals out, safety-checked: (decision, seconds the write took); (None, 0) holding."""
        if requested is None and self.tensions is not None and np.any(self.tensions > self.safety.tension_max):
            requested = self.goals.copy()  # holding, but a tendon is over its maximum: the safety loosens it
        return self.command(requested) if requested is not None else (None, 0.0)

    def read_state(self) -> CycleResult:
        """A cycle's reads, the servos' states and the tensions, with their span; the driver unchanged."""
        read_started = time.monotonic()
        servos = [self.read_servo(i) for i in self.ids]
        tensions = self.read_tensions()
        return CycleResult(None, servos, tensions, 0.0, [], read_started, time.monotonic())

    def take_readings(self, result: CycleResult, decision: Decision | None, write_seconds: float) -> CycleResult:
        """The reads taken in: the tensions the safety judges by, a servo that reports an alarm stopped."""
        servos, tensions = result.servos, result.tensions
        if tensions is not None:
            self.tensions = tensions
        new_alarms = []
        for k, reading in enumerate(servos):
            if reading.answered and reading.error & p.ALARM_ERRORS and k not in self.alarmed:
                self.alarmed.add(k)
                self.goals[k] = reading.position if np.isfinite(reading.position) else self.goals[k]
                new_alarms.append(k)
        return CycleResult(decision, servos, tensions, write_seconds, new_alarms, result.read_started,
                           result.read_finished)
