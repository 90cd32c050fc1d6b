"""Six AX-12s and the load-cell board on one emulated bus, served on a pseudo-terminal.

What it models (AX-12 e-Manual): the control table of each servo (EEPROM and
RAM areas, read-only registers refused with the range error bit), motion toward
GOAL_POSITION at MOVING_SPEED (0 = the no-load maximum, 114 rpm), PRESENT_SPEED
and PRESENT_LOAD with their direction bit, the alarm shutdown (an error bit in
ALARM_SHUTDOWN switches the torque off and sets TORQUE_LIMIT to 0 until it is
written again), status return level, and the byte time of the line at the
configured baud. Tensions come from the tendon-spring model of the positions
(contarm_sim.actuation.ServoModel, the simulator's own) and are served by the
load-cell device. Faults: dropped, corrupted and delayed replies, servos that
stop answering, stalled servos (they do not move), and overload.
"""
from __future__ import annotations

import contextlib
import os
import random
import select
import threading
import time
import tty
from dataclasses import dataclass, field

import numpy as np

from contarm_hw import control_table as ct
from contarm_hw import protocol as p

MAX_SPEED_TICKS_S = ct.MAX_SPEED_RPM / ct.SPEED_UNIT_RPM * ct.TICKS_PER_S_PER_SPEED_UNIT
# model number, firmware, the reserved gaps and the present-state registers cannot be written
READ_ONLY = {0, 1, 2, 10, 15, 19, 20, 21, 22, 23, *range(ct.PRESENT_POSITION, ct.LOCK)}


@dataclass
class Faults:
    drop: float = 0.0                 # probability a reply is not sent
    corrupt: float = 0.0              # probability a reply has one byte flipped
    delay: float = 0.0                # [s] added before every reply
    silent: set = field(default_factory=set)    # ids that never answer
    stalled: set = field(default_factory=set)   # servos that do not move
    overload: set = field(default_factory=set)  # servos reporting overload (alarm shutdown)
    seed: int = 0


class EmulatedServo:
    def __init__(self, ident: int, position: float = 500.0) -> None:
        t = bytearray(ct.TABLE_SIZE)
        t[ct.MODEL_NUMBER:ct.MODEL_NUMBER + 2] = p.u16(ct.AX12_MODEL)
        t[ct.FIRMWARE_VERSION] = 24
        t[ct.ID] = ident
        t[ct.BAUD_RATE] = 1
        t[ct.RETURN_DELAY_TIME] = 250
        t[ct.CCW_ANGLE_LIMIT:ct.CCW_ANGLE_LIMIT + 2] = p.u16(1023)
        t[ct.TEMPERATURE_LIMIT] = 70
        t[ct.MIN_VOLTAGE_LIMIT], t[ct.MAX_VOLTAGE_LIMIT] = 60, 140
        t[ct.MAX_TORQUE:ct.MAX_TORQUE + 2] = p.u16(1023)
        t[ct.STATUS_RETURN_LEVEL] = 2
        t[ct.ALARM_LED] = t[ct.ALARM_SHUTDOWN] = p.ERROR_OVERHEATING | p.ERROR_OVERLOAD
        t[ct.TORQUE_LIMIT:ct.TORQUE_LIMIT + 2] = p.u16(1023)
        t[ct.PRESENT_VOLTAGE], t[ct.PRESENT_TEMPERATURE] = 120, 35
        t[ct.GOAL_POSITION:ct.GOAL_POSITION + 2] = p.u16(int(position))
        t[ct.PUNCH:ct.PUNCH + 2] = p.u16(32)
        self.table = t
        self.position = float(position)
        self.speed = 0.0          # ticks/s, signed
        self.alarm = 0            # error bits of an active alarm
        self.writes: list[tuple[int, bytes]] = []  # (address, data) received, for tests
        self.registered: tuple[int, bytes] | None = None  # a REG_WRITE waiting for ACTION

    def word(self, address: int) -> int:
        return p.from_u16(self.table, address)

    def step(self, dt: float, stalled: bool, overload: bool, load: float) -> None:
        if overload:
            self.alarm |= p.ERROR_OVERLOAD
        if self.alarm & self.table[ct.ALARM_SHUTDOWN]:
            self.table[ct.TORQUE_ENABLE] = 0
            self.table[ct.TORQUE_LIMIT:ct.TORQUE_LIMIT + 2] = p.u16(0)
        moving = self.table[ct.TORQUE_ENABLE] and self.word(ct.TORQUE_LIMIT) > 0 and not stalled
        previous = self.position
        if moving:
            goal = float(self.word(ct.GOAL_POSITION))
            speed_word = self.word(ct.MOVING_SPEED)
            rate = MAX_SPEED_TICKS_S if speed_word == 0 else speed_word * ct.TICKS_PER_S_PER_SPEED_UNIT
            delta = np.clip(goal - self.position, -rate * dt, rate * dt)
            self.position += float(delta)
        self.speed = (self.position - previous) / dt if dt > 0 else 0.0
        self.table[ct.PRESENT_POSITION:ct.PRESENT_POSITION + 2] = p.u16(int(round(self.position)))
        speed_units = self.speed / ct.TICKS_PER_S_PER_SPEED_UNIT
        self.table[ct.PRESENT_SPEED:ct.PRESENT_SPEED + 2] = p.u16(ct.to_signed_magnitude(round(speed_units)))
        self.table[ct.PRESENT_LOAD:ct.PRESENT_LOAD + 2] = p.u16(ct.to_signed_magnitude(round(load * 1023)))
        self.table[ct.MOVING] = int(abs(self.word(ct.GOAL_POSITION) - self.position) > 1 and moving)

    @staticmethod
    def _writable(address: int, data: bytes) -> bool:
        end = address + len(data)
        return end <= ct.TABLE_SIZE and not any(k in READ_ONLY for k in range(address, end))

    def write(self, address: int, data: bytes) -> int:
        """Apply a WRITE; returns the status error bits."""
        return self._apply(address, data) if self._writable(address, data) else p.ERROR_RANGE

    def register(self, address: int, data: bytes) -> int:
        """REG_WRITE: checked now, applied by ACTION (REGISTERED reads 1 meanwhile)."""
        if not self._writable(address, data):
            return p.ERROR_RANGE
        self.registered = (address, bytes(data))
        self.table[ct.REGISTERED] = 1
        return 0

    def action(self) -> None:
        if self.registered is not None:
            address, data = self.registered
            self.registered = None
            self.table[ct.REGISTERED] = 0
            self._apply(address, data)

    def _apply(self, address: int, data: bytes) -> int:
        end = address + len(data)
        if address <= ct.GOAL_POSITION + 1 and end > ct.GOAL_POSITION:
            goal = bytearray(self.table[ct.GOAL_POSITION:ct.GOAL_POSITION + 2])
            for k, value in enumerate(data):
                if ct.GOAL_POSITION <= address + k < ct.GOAL_POSITION + 2:
                    goal[address + k - ct.GOAL_POSITION] = value
            g = p.from_u16(goal)
            if not self.word(ct.CW_ANGLE_LIMIT) <= g <= self.word(ct.CCW_ANGLE_LIMIT):
                return p.ERROR_ANGLE_LIMIT
        self.table[address:end] = data
        self.writes.append((address, bytes(data)))
        if address <= ct.TORQUE_LIMIT + 1 and end > ct.TORQUE_LIMIT and self.word(ct.TORQUE_LIMIT) > 0:
            self.alarm = 0  # writing the torque limit again clears the alarm (e-Manual, Alarm Shutdown)
        return 0


class EmulatedLoadCell:
    def __init__(self, ident: int) -> None:
        self.table = bytearray(ct.LOADCELL_TABLE_SIZE)
        self.table[0:2] = p.u16(ct.LOADCELL_MODEL)
        self.table[ct.ID] = ident

    def set_tensions(self, tensions: np.ndarray) -> None:
        for k, value in enumerate(tensions[:ct.LOADCELL_CHANNELS]):
            units = int(round(min(max(value, 0.0), 65.535) / ct.TENSION_UNIT_N))
            self.table[ct.LOADCELL_TENSIONS + 2 * k:ct.LOADCELL_TENSIONS + 2 * k + 2] = p.u16(units)


class BusEmulator:
    """The bus behind the PIC32: answers instruction packets like the devices would."""

    def __init__(self, config, servo_ids=(1, 2, 3, 4, 5, 6), loadcell_id: int = ct.LOADCELL_DEFAULT_ID,
                 faults: Faults | None = None, baud: int = 1_000_000, start_position: float = 500.0,
                 overload_tension: float | None = None) -> None:
        from contarm_sim.actuation import ServoModel

        self.model = ServoModel(config)
        self.servo_ids = list(servo_ids)
        self.servos = {i: EmulatedServo(i, start_position) for i in self.servo_ids}
        self.loadcell = EmulatedLoadCell(loadcell_id)
        self.loadcell_id = loadcell_id
        self.faults = faults or Faults()
        self.rng = random.Random(self.faults.seed)
        self.baud = baud
        self.tension_max = config.actuation.tension_max
        self.overload_tension = overload_tension or 1.5 * self.tension_max
        self.parser = p.PacketParser()
        self.received: list[p.Packet] = []
        self._lock = threading.Lock()
        self._last = time.monotonic()
        self.tensions = np.zeros(len(self.servo_ids))
        self.physics(0.0)

    # -- physics ---------------------------------------------------------------------------
    def physics(self, dt: float) -> None:
        positions = np.array([self.servos[i].position for i in self.servo_ids])
        self.tensions = self.model.tensions(np.clip(positions, 0, 1023))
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
    def handle(self, packet: p.Packet) -> bytes | None:
        """The reply to one instruction packet (None: no reply)."""
        self.received.append(packet)
        if packet.ident == p.BROADCAST_ID:
            if packet.code == p.SYNC_WRITE:
                try:
                    address, rows = p.parse_sync_write(packet.params)
                except p.ProtocolError:
                    return None
                for ident, data in rows.items():
                    if ident in self.servos:
                        self.servos[ident].write(address, data)
            elif packet.code == p.ACTION:
                for servo in self.servos.values():
                    servo.action()
            return None
        if packet.ident in self.faults.silent:
            return None
        if packet.ident in self.servos:
            return self._servo(self.servos[packet.ident], packet)
        if packet.ident == self.loadcell_id:
            return self._table(self.loadcell.table, packet, 0)
        return None

    def _servo(self, servo: EmulatedServo, packet: p.Packet) -> bytes | None:
        level = servo.table[ct.STATUS_RETURN_LEVEL]
        alarm = servo.alarm
        if packet.code == p.PING:
            return p.status(packet.ident, alarm)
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
            return p.status(packet.ident, alarm | error) if level >= 2 else None
        if packet.code == p.ACTION:
            servo.action()
            return p.status(packet.ident, alarm) if level >= 2 else None
        if packet.code == p.RESET:
            servo.__init__(packet.ident, servo.position)
            return p.status(packet.ident, 0)
        return p.status(packet.ident, alarm | p.ERROR_INSTRUCTION)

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

    def feed(self, data: bytes) -> list[bytes]:
        """Bytes from the host -> replies, after the faults."""
        with self._lock:
            self.advance()
            replies = []
            for packet in self.parser.feed(data):
                reply = self.handle(packet)
                if reply is None:
                    continue
                if self.rng.random() < self.faults.drop:
                    continue
                if self.rng.random() < self.faults.corrupt:
                    k = self.rng.randrange(2, len(reply))
                    reply = reply[:k] + bytes([reply[k] ^ 0x5A]) + reply[k + 1:]
                replies.append(reply)
            return replies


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
            # a pty moves bytes at once; the wire does not: the request's bytes arrived over
            # len(data) byte times, and each reply takes its own on the way back
            incoming = len(data) * line_byte_time
            replies = self.emulator.feed(data)
            if not replies and incoming > 0:
                time.sleep(incoming)
            for reply in replies:
                delay = incoming + self.emulator.faults.delay + len(reply) * line_byte_time
                incoming = 0.0
                if delay > 0:
                    time.sleep(delay)
                os.write(self.master, reply)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
