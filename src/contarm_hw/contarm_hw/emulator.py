"""Six AX-12s and the load-cell board on one emulated bus, served on a pseudo-terminal.

What it models, from the AX-12/AX-12A e-Manual (not from the driver):
- the control table of each servo (EEPROM and RAM areas, factory values); a WRITE
  is checked as a whole: read-only registers, values outside a register's range
  (control_table.WRITABLE), or EEPROM while LOCK = 1, are refused with the range
  bit and change nothing; a goal outside CW..CCW ANGLE LIMIT with the angle-limit
  bit. A write of one byte of a two-byte register joins the register's other byte
  as it stands and the joined word is what is checked and stored;
- an instruction packet with a wrong checksum is answered with the checksum bit
  (and not executed); a broadcast (id 0xFE) WRITE, REG_WRITE, ACTION or
  SYNC_WRITE is applied by every servo and answered by none; RESET restores the
  factory table (id 1, 1 Mbps): two servos with one id then collide on the bus;
- motion toward GOAL_POSITION at MOVING_SPEED, never faster than the AX-12A's
  no-load 59 rpm (MOVING_SPEED 0 means that maximum), stopping within the
  compliance margin (contarm_common.servo.ServoMotion, the simulator's servo model too), where the
  servo's own controller stops it whatever the host's polling: a horn moved on by the time since the
  last packet stops within one controller period (CONTROL_PERIOD_S) of the margin's edge, not at the goal
  a long gap would otherwise carry it to; PRESENT_SPEED and PRESENT_LOAD with their direction bit;
  MOVING = 1 while the goal is not reached;
- a stalled servo (blocked horn) keeps MOVING = 1, its load rises to its torque
  limit, and after `overload_time` at that limit it raises the overload error; the
  alarm shutdown (an error bit in ALARM_SHUTDOWN switches the torque off and sets
  TORQUE_LIMIT to 0 until it is written again);
- the return delay (RETURN_DELAY_TIME, 2 us per unit) before every reply, the
  byte time of the line, STATUS_RETURN_LEVEL, and the line rate: a host whose
  baud differs from a device's BAUD_RATE by more than 3 % gets no reply from it
  (the pty's line settings tell the host's baud).
Tensions come from the emulator's own spool-and-spring model per channel
(`TendonSprings`; a stiffness per channel may differ from the arm config's, so a
spring-model mismatch with the node is visible) and are served by the load-cell
device. Faults: dropped, corrupted and delayed replies, servos that stop
answering, stalled servos, and overload.
"""
from __future__ import annotations

import contextlib
from collections import deque
import fcntl
import math
import os
import random
import select
import struct
import termios
import threading
import time
import tty
from dataclasses import dataclass, field

import numpy as np
from contarm_common.servo import SERVO_HOME_TICKS

from contarm_hw import control_table as ct
from contarm_hw import protocol as p

MAX_SPEED_TICKS_S = ct.MAX_SPEED_RPM / ct.SPEED_UNIT_RPM * ct.TICKS_PER_S_PER_SPEED_UNIT
BAUD_TOLERANCE = 0.03          # a UART frame still decodes within about 3 % of the rate
STALL_RISE_S = 0.2             # [s] a blocked servo's load climbs to its torque limit (assumed)
# [s] the servo's position loop (assumed: the e-Manual gives none; the horn moves at most 1.2 ticks in it at
# 59 rpm): the horn stops in the period it comes within the margin, however long since the host's last packet
CONTROL_PERIOD_S = 0.001
HISTORY = 20_000               # packets (and writes per servo) kept for tests: 25 s of a 100 Hz cycle


def travel_until_stopped(distance: float, margin: float, rate: float, dt: float) -> float:
    """[ticks] how far a horn `distance` ticks from its goal (beyond `margin`) moves in dt [s] at `rate`
    [ticks/s]: toward the goal, one controller period (CONTROL_PERIOD_S) at a time, until the period that
    brings it within the margin (ServoMotion.move, stepped at the servo's own rate), never past the goal."""
    per_period = rate * CONTROL_PERIOD_S
    if distance <= margin or per_period <= 0 or dt <= 0:
        return 0.0
    to_stop = math.ceil((distance - margin) / per_period - 1e-9) * per_period
    return min(rate * dt, to_stop, distance)


@dataclass
class Faults:
    drop: float = 0.0                 # probability a reply is not sent
    corrupt: float = 0.0              # probability a reply has one byte flipped
    delay: float = 0.0                # [s] added before every reply
    silent: set = field(default_factory=set)    # ids that never answer
    stalled: set = field(default_factory=set)   # servos that cannot move (blocked horn)
    overload: set = field(default_factory=set)  # servos reporting overload (alarm shutdown)
    seed: int = 0
    boot_time: float = 0.0            # [s] after the emulator's creation during which nothing answers


def factory_table(ident: int = 1, position: float = SERVO_HOME_TICKS) -> bytearray:
    """An AX-12A's control table at power-up with the factory EEPROM (e-Manual, Control Table)."""
    t = bytearray(ct.TABLE_SIZE)
    t[ct.MODEL_NUMBER:ct.MODEL_NUMBER + 2] = p.u16(ct.AX12_MODEL)
    t[ct.FIRMWARE_VERSION] = 24
    t[ct.ID] = ident
    t[ct.BAUD_RATE] = 1
    t[ct.RETURN_DELAY_TIME] = 250
    t[ct.CCW_ANGLE_LIMIT:ct.CCW_ANGLE_LIMIT + 2] = p.u16(ct.AX12_TICKS)
    t[ct.TEMPERATURE_LIMIT] = 70
    t[ct.MIN_VOLTAGE_LIMIT], t[ct.MAX_VOLTAGE_LIMIT] = 60, 140
    t[ct.MAX_TORQUE:ct.MAX_TORQUE + 2] = p.u16(1023)
    t[ct.STATUS_RETURN_LEVEL] = 2
    t[ct.ALARM_LED] = t[ct.ALARM_SHUTDOWN] = p.ERROR_OVERHEATING | p.ERROR_OVERLOAD   # 36
    t[ct.CW_COMPLIANCE_MARGIN] = t[ct.CCW_COMPLIANCE_MARGIN] = 1
    t[ct.CW_COMPLIANCE_SLOPE] = t[ct.CCW_COMPLIANCE_SLOPE] = 32
    t[ct.TORQUE_LIMIT:ct.TORQUE_LIMIT + 2] = p.u16(1023)
    t[ct.PRESENT_VOLTAGE], t[ct.PRESENT_TEMPERATURE] = 120, 35
    t[ct.GOAL_POSITION:ct.GOAL_POSITION + 2] = p.u16(int(round(position)))
    t[ct.PRESENT_POSITION:ct.PRESENT_POSITION + 2] = p.u16(int(round(position)))
    t[ct.PUNCH:ct.PUNCH + 2] = p.u16(32)
    return t


class EmulatedServo:
    def __init__(self, ident: int, position: float = SERVO_HOME_TICKS, overload_time: float = 1.0) -> None:
        self.table = factory_table(ident, position)
        self.position = float(position)
        self.speed = 0.0          # ticks/s, signed
        self.alarm = 0            # error bits of an active alarm
        self.overload_time = float(overload_time)   # [s] at the torque limit before the overload error
        self.stall_load = 0.0     # fraction of full torque a blocked servo pushes with
        self.stalled_for = 0.0    # [s] at its torque limit
        self.writes: deque[tuple[int, bytes]] = deque(maxlen=HISTORY)  # (address, data) applied, for tests
        self.registered: tuple[int, bytes] | None = None  # a REG_WRITE waiting for ACTION

    @property
    def ident(self) -> int:
        return self.table[ct.ID]

    def reset(self) -> None:
        """RESET: the factory table (id 1, 1 Mbps, ...); the horn stays where it is."""
        self.table = factory_table(1, self.position)
        self.registered, self.alarm, self.stalled_for, self.stall_load = None, 0, 0.0, 0.0

    def word(self, address: int) -> int:
        return p.from_u16(self.table, address)

    def step(self, dt: float, stalled: bool, overload: bool, load: float) -> None:
        if overload:
            self.alarm |= p.ERROR_OVERLOAD
        if self.alarm & self.table[ct.ALARM_SHUTDOWN]:
            self.table[ct.TORQUE_ENABLE] = 0
            self.table[ct.TORQUE_LIMIT:ct.TORQUE_LIMIT + 2] = p.u16(0)
        torque_on = bool(self.table[ct.TORQUE_ENABLE]) and self.word(ct.TORQUE_LIMIT) > 0
        goal = float(self.word(ct.GOAL_POSITION))
        error = goal - self.position
        margin = self.table[ct.CCW_COMPLIANCE_MARGIN if error > 0 else ct.CW_COMPLIANCE_MARGIN]
        driving = torque_on and abs(error) > max(margin, 0.5)
        previous = self.position
        if driving and not stalled:
            speed_word = self.word(ct.MOVING_SPEED)
            rate = MAX_SPEED_TICKS_S if speed_word == 0 else min(MAX_SPEED_TICKS_S,
                                                                 speed_word * ct.TICKS_PER_S_PER_SPEED_UNIT)
            self.position += math.copysign(travel_until_stopped(abs(error), max(margin, 0.5), rate, dt), error)
        self.speed = (self.position - previous) / dt if dt > 0 else 0.0
        limit = self.word(ct.TORQUE_LIMIT) / 1023.0
        if driving and stalled:
            # blocked: the controller pushes harder until it reaches its torque limit, then overloads
            self.stall_load = min(limit, self.stall_load + limit * dt / STALL_RISE_S)
            self.stalled_for = self.stalled_for + dt if self.stall_load >= limit else 0.0
            if self.stalled_for >= self.overload_time:
                self.alarm |= p.ERROR_OVERLOAD
            load = math.copysign(self.stall_load, error)
        else:
            self.stall_load, self.stalled_for = 0.0, 0.0
        self.table[ct.PRESENT_POSITION:ct.PRESENT_POSITION + 2] = p.u16(int(round(self.position)))
        speed_units = self.speed / ct.TICKS_PER_S_PER_SPEED_UNIT
        self.table[ct.PRESENT_SPEED:ct.PRESENT_SPEED + 2] = p.u16(ct.to_signed_magnitude(round(speed_units)))
        self.table[ct.PRESENT_LOAD:ct.PRESENT_LOAD + 2] = p.u16(ct.to_signed_magnitude(round(load * 1023)))
        self.table[ct.MOVING] = int(driving)

    def check(self, address: int, data: bytes) -> tuple[int, bytearray | None]:
        """(error bits, the table as this write would leave it); the table is untouched."""
        end = address + len(data)
        if not data or end > ct.TABLE_SIZE:
            return p.ERROR_RANGE, None
        if self.table[ct.LOCK] and address < ct.EEPROM_END:
            return p.ERROR_RANGE, None   # EEPROM locked until power-off
        table = bytearray(self.table)
        table[address:end] = data
        touched = set(range(address, end))
        covered = set()
        for register, (size, low, high) in ct.WRITABLE.items():
            span = set(range(register, register + size))
            if not span & touched:
                continue
            covered |= span & touched
            value = table[register] if size == 1 else p.from_u16(table, register)
            if not low <= value <= high:
                return p.ERROR_RANGE, None
        if touched - covered:   # read-only or reserved addresses
            return p.ERROR_RANGE, None
        goal_touched = touched & {ct.GOAL_POSITION, ct.GOAL_POSITION + 1}
        if goal_touched and not p.from_u16(table, ct.CW_ANGLE_LIMIT) <= p.from_u16(table, ct.GOAL_POSITION) \
                <= p.from_u16(table, ct.CCW_ANGLE_LIMIT):
            return p.ERROR_ANGLE_LIMIT, None
        return 0, table

    def write(self, address: int, data: bytes) -> int:
        """Apply a WRITE; returns the status error bits (nothing changes on an error)."""
        error, table = self.check(address, data)
        if error:
            return error
        self.table = table
        self.writes.append((address, bytes(data)))
        if address <= ct.TORQUE_LIMIT + 1 and address + len(data) > ct.TORQUE_LIMIT and self.word(ct.TORQUE_LIMIT):
            self.alarm = 0  # writing the torque limit again clears the alarm (e-Manual, Alarm Shutdown)
            self.stalled_for = 0.0
        return 0

    def register(self, address: int, data: bytes) -> int:
        """REG_WRITE: checked now, applied by ACTION (REGISTERED reads 1 meanwhile)."""
        error, _ = self.check(address, data)
        if error:
            return error
        self.registered = (address, bytes(data))
        self.table[ct.REGISTERED] = 1
        return 0

    def action(self) -> bool:
        """ACTION: apply the registered write; False when none was registered."""
        if self.registered is None:
            return False
        address, data = self.registered
        self.registered = None
        self.table[ct.REGISTERED] = 0
        self.write(address, data)
        return True


class EmulatedLoadCell:
    def __init__(self, ident: int) -> None:
        self.table = bytearray(ct.LOADCELL_TABLE_SIZE)
        self.table[0:2] = p.u16(ct.LOADCELL_MODEL)
        self.table[ct.ID] = ident

    def set_tensions(self, tensions: np.ndarray) -> None:
        for k, value in enumerate(tensions[:ct.LOADCELL_CHANNELS]):
            units = int(round(min(max(value, 0.0), 65.535) / ct.TENSION_UNIT_N))
            self.table[ct.LOADCELL_TENSIONS + 2 * k:ct.LOADCELL_TENSIONS + 2 * k + 2] = p.u16(units)


class TendonSprings:
    """The emulator's own tendon model, per channel: a spool of radius r winding a tendon through a
    spring of stiffness k, taut at `pretension` with the servo at `home_ticks`:

        T = max(0, pretension + k r (ticks - home_ticks) * 300 deg / 1023)

    Written from the mechanism, not shared with the node; `stiffness` may differ per channel from
    the arm config's, as a real spring does."""

    def __init__(self, stiffness, spool_radius: float, pretension: float, home_ticks: float = SERVO_HOME_TICKS) -> None:
        self.stiffness = np.asarray(stiffness, float)
        if self.stiffness.ndim != 1 or np.any(self.stiffness <= 0) or spool_radius <= 0:
            raise ValueError("tendon stiffness per channel and spool radius must be > 0")
        self.spool_radius, self.pretension, self.home_ticks = float(spool_radius), float(pretension), home_ticks

    def tensions(self, ticks) -> np.ndarray:
        spool_angle = (np.asarray(ticks, float) - self.home_ticks) * math.radians(ct.POSITION_RANGE_DEG) / ct.AX12_TICKS
        return np.maximum(0.0, self.pretension + self.stiffness * self.spool_radius * spool_angle)


class BusEmulator:
    """The bus behind the PIC32: answers instruction packets like the devices would.

    `servos` maps each servo's power-up id to it (for tests); on the bus a device is found by
    the id in its control table, which WRITE and RESET may change."""

    def __init__(self, config, servo_ids=(1, 2, 3, 4, 5, 6), loadcell_id: int = ct.LOADCELL_DEFAULT_ID,
                 faults: Faults | None = None, baud: int = 1_000_000, start_position: float = SERVO_HOME_TICKS,
                 overload_tension: float | None = None, stiffness=None, overload_time: float = 1.0) -> None:
        self.servo_ids = list(servo_ids)
        act = config.actuation
        k = np.full(len(self.servo_ids), act.tendon_stiffness) if stiffness is None else np.asarray(stiffness, float)
        if k.shape != (len(self.servo_ids),):
            raise ValueError(f"{k.size} stiffnesses for {len(self.servo_ids)} servos")
        self.springs = TendonSprings(k, act.spool_radius, act.pretension)
        self.servos = {i: EmulatedServo(i, start_position, overload_time) for i in self.servo_ids}
        for servo in self.servos.values():
            servo.table[ct.BAUD_RATE] = ct.baud_register(baud)
        self.loadcell = EmulatedLoadCell(loadcell_id)
        self.loadcell_baud = float(baud)
        self.faults = faults or Faults()
        self.rng = random.Random(self.faults.seed)
        self.baud = baud
        self.host_baud: float | None = None   # the host's line rate, when the pty tells it
        self.tension_max = act.tension_max
        self.overload_tension = overload_tension or 1.5 * self.tension_max
        self.parser = p.PacketParser(keep_bad=True)
        # the latest packets, for tests: bounded, as a process that serves a bus for minutes must not grow
        # (unbounded, the lists' tens of thousands of packets made each of the cyclic collector's full passes
        # longer, and the replies late, as the demo's hardware path went on)
        self.received: deque[p.Packet] = deque(maxlen=HISTORY)
        self.received_at: deque[float] = deque(maxlen=HISTORY)   # [s] time.monotonic() each was taken off the line
        self._lock = threading.Lock()
        self._last = time.monotonic()
        self._answers_from = self._last + self.faults.boot_time   # [s, time.monotonic()] powered up
        self.tensions = np.zeros(len(self.servo_ids))
        self.physics(0.0)

    @property
    def loadcell_id(self) -> int:
        return self.loadcell.table[ct.ID]

    # -- physics ---------------------------------------------------------------------------
    def physics(self, dt: float) -> None:
        positions = np.array([self.servos[i].position for i in self.servo_ids])
        self.tensions = self.springs.tensions(positions)
        for k, i in enumerate(self.servo_ids):
            load = min(1.0, self.tensions[k] / self.overload_tension)
            self.servos[i].step(dt, i in self.faults.stalled,
                                i in self.faults.overload or self.tensions[k] > self.overload_tension, load)
        self.loadcell.set_tensions(self.tensions)

    def advance(self) -> None:
        now = time.monotonic()
        self.physics(now - self._last)
        self._last = now

    # -- protocol ------------------------------------------------------------------------------
    def _hears(self, device_baud: float) -> bool:
        return self.host_baud is None or abs(self.host_baud - device_baud) <= BAUD_TOLERANCE * device_baud

    def _listening(self) -> list[EmulatedServo]:
        """Servos whose UART decodes the host's bytes (their BAUD_RATE matches the host's line)."""
        return [s for s in self.servos.values() if self._hears(ct.baud_of(s.table[ct.BAUD_RATE]))]

    def handle(self, packet: p.Packet) -> list[tuple[bytes, float]]:
        """The replies to one instruction packet: (bytes, return delay [s]) per device that answers."""
        self.received.append(packet)
        self.received_at.append(time.monotonic())
        servos = self._listening()
        if packet.ident == p.BROADCAST_ID:
            if packet.checksum_ok:
                self._broadcast(packet, servos)
            return []   # a broadcast is never answered
        if packet.ident in self.faults.silent or time.monotonic() < self._answers_from:
            return []
        replies = []
        for servo in servos:
            if servo.ident == packet.ident:
                reply = self._servo(servo, packet)
                if reply is not None:
                    replies.append((reply, servo.table[ct.RETURN_DELAY_TIME] * ct.RETURN_DELAY_UNIT_S))
        if packet.ident == self.loadcell_id and self._hears(self.loadcell_baud):
            error = 0 if packet.checksum_ok else p.ERROR_CHECKSUM
            replies.append((p.status(packet.ident, error) if error else self._table(self.loadcell.table, packet, 0),
                            self.loadcell.table[ct.RETURN_DELAY_TIME] * ct.RETURN_DELAY_UNIT_S))
        if len(replies) > 1:
            # two devices with one id answer at once: the bytes collide on the wire
            mixed = bytes(a | b for a, b in zip(replies[0][0], replies[1][0]))
            return [(mixed, min(delay for _, delay in replies))]
        return replies

    def _broadcast(self, packet: p.Packet, servos: list[EmulatedServo]) -> None:
        if packet.code == p.SYNC_WRITE:
            try:
                address, rows = p.parse_sync_write(packet.params)
            except p.ProtocolError:
                return
            for servo in servos:
                if servo.ident in rows:
                    servo.write(address, rows[servo.ident])
        elif packet.code in (p.WRITE, p.REG_WRITE) and packet.params:
            for servo in servos:
                (servo.write if packet.code == p.WRITE else servo.register)(packet.params[0], packet.params[1:])
        elif packet.code == p.ACTION:
            for servo in servos:
                servo.action()
        elif packet.code == p.RESET:
            for servo in servos:
                servo.reset()

    def _servo(self, servo: EmulatedServo, packet: p.Packet) -> bytes | None:
        level = servo.table[ct.STATUS_RETURN_LEVEL]
        alarm = servo.alarm
        ident = servo.ident
        if not packet.checksum_ok:
            return p.status(ident, alarm | p.ERROR_CHECKSUM) if level >= 1 else None
        if packet.code == p.PING:
            return p.status(ident, alarm)   # PING is answered at every status return level
        if packet.code == p.READ:
            reply = self._table(servo.table, packet, alarm)
            return reply if level >= 1 else None
        if packet.code in (p.WRITE, p.REG_WRITE):
            if not packet.params:
                error = p.ERROR_INSTRUCTION
            elif packet.code == p.WRITE:
                error = servo.write(packet.params[0], packet.params[1:])
            else:
                error = servo.register(packet.params[0], packet.params[1:])
            # a WRITE that changed the id answers with the new one
            return p.status(servo.ident if not error else ident, alarm | error) if level >= 2 else None
        if packet.code == p.ACTION:
            error = 0 if servo.action() else p.ERROR_INSTRUCTION   # ACTION with nothing registered
            return p.status(ident, alarm | error) if level >= 2 else None
        if packet.code == p.RESET:
            servo.reset()
            return p.status(ident, 0)  # answered from the old id, before the new table takes effect
        return p.status(ident, alarm | p.ERROR_INSTRUCTION)

    @staticmethod
    def _table(table: bytearray, packet: p.Packet, alarm: int) -> bytes:
        if packet.code == p.PING:
            return p.status(packet.ident, 0)
        if packet.code != p.READ or len(packet.params) != 2:
            return p.status(packet.ident, alarm | p.ERROR_INSTRUCTION)
        address, length = packet.params
        if address + length > len(table):
            return p.status(packet.ident, alarm | p.ERROR_RANGE)
        return p.status(packet.ident, alarm, bytes(table[address:address + length]))

    def feed(self, data: bytes) -> list[tuple[bytes, float]]:
        """Bytes from the host -> replies after the faults: (bytes, return delay [s]) each."""
        with self._lock:
            self.advance()
            replies = []
            for packet in self.parser.feed(data):
                for reply, delay in self.handle(packet):
                    if self.rng.random() < self.faults.drop:
                        continue
                    if self.rng.random() < self.faults.corrupt:
                        k = self.rng.randrange(2, len(reply))
                        reply = reply[:k] + bytes([reply[k] ^ 0x5A]) + reply[k + 1:]
                    replies.append((reply, delay))
            return replies


TCGETS2 = getattr(termios, "TCGETS2", 0x802C542A)   # Linux: struct termios2, 44 bytes, speeds at 36..43
BAUD_OF_CODE = {getattr(termios, name): int(name[1:]) for name in dir(termios)
                if name.startswith("B") and name[1:].isdigit()}


def line_baud(fd: int) -> float | None:
    """The line rate [bit/s] a host set on a tty (termios2 for any rate, else the Bxxx code)."""
    with contextlib.suppress(OSError):
        output_speed = struct.unpack("I", fcntl.ioctl(fd, TCGETS2, bytes(44))[40:44])[0]
        if output_speed:
            return float(output_speed)
    try:
        code = termios.tcgetattr(fd)[5]
    except termios.error:
        return None
    return float(BAUD_OF_CODE[code]) if code in BAUD_OF_CODE else None


class PtyServer:
    """Serves a BusEmulator on a pseudo-terminal; `port` is the path a host opens."""

    def __init__(self, emulator: BusEmulator) -> None:
        self.emulator = emulator
        self.master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(self.master)
        self.port = os.ttyname(slave)
        self._slave = slave  # kept open so the pty survives hosts closing and reopening it
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, name="ax12-emulator", daemon=True)

    def start(self) -> "PtyServer":
        self.thread.start()
        return self

    def _serve(self) -> None:
        line_byte_time = 10.0 / self.emulator.baud  # start + 8 data + stop bits
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.005)
            if not ready:
                with self.emulator._lock:
                    self.emulator.advance()
                continue
            try:
                data = os.read(self.master, 4096)
            except OSError:
                continue
            self.emulator.host_baud = line_baud(self._slave)
            # a pty moves bytes at once; the wire does not: the request's bytes arrived over
            # len(data) byte times, and each reply waits its device's return delay and takes its
            # own byte times on the way back
            incoming = len(data) * line_byte_time
            replies = self.emulator.feed(data)
            if not replies and incoming > 0:
                time.sleep(incoming)
            for reply, return_delay in replies:
                delay = incoming + return_delay + self.emulator.faults.delay + len(reply) * line_byte_time
                incoming = 0.0
                if delay > 0:
                    time.sleep(delay)
                os.write(self.master, reply)

    def close(self) -> None:
        """Stops the serving thread, then closes the pty once: a second close() does nothing (closing
        the numbers again would close whatever descriptors the process opened with them since, e.g. the
        next PtyServer's master, and its host would read EIO)."""
        self._stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout=2.0)
        if self.thread.is_alive():   # its descriptors stay open: a reused number would be served by it
            raise RuntimeError("the emulator's thread did not stop within 2 s; its pty is left open")
        fds, self.master, self._slave = (self.master, self._slave), -1, -1
        for fd in fds:
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
