"""The emulator behaves as the AX-12 e-Manual says, checked through the pty with raw bytes.

Expected packets are written out by hand from the e-Manual's packet format
(FF FF ID LEN ERR/INST P.. CHK, CHK = ~(ID + LEN + ... ) & 0xFF), not built with
contarm's codec, and the speeds from the datasheet (AX-12A: 59 rpm no load at 12 V).
"""
import math
import statistics
import time

import numpy as np
import pytest
import serial
from contarm_common.arm import load_config
from contarm_hw.emulator import BusEmulator, EmulatedServo, Faults, PtyServer
from contarm_hw.link import SerialLink

from contarm_hw import control_table as ct

IDS = [1, 2, 3, 4, 5, 6]


@pytest.fixture
def bus():
    server = PtyServer(BusEmulator(load_config("roboarm"), IDS, 100, Faults(), baud=1_000_000,
                                   start_position=500.0, overload_time=0.3)).start()
    yield server
    server.close()


@pytest.fixture
def port(bus):
    line = serial.Serial(bus.port, 1_000_000, timeout=0)
    yield line
    line.close()


def exchange(line, request: bytes, wait: float = 0.03) -> bytes:
    """Write raw bytes, collect whatever comes back within `wait` seconds."""
    line.reset_input_buffer()
    line.write(request)
    line.flush()
    deadline, out = time.monotonic() + wait, b""
    while time.monotonic() < deadline:
        out += line.read(64)
        time.sleep(0.001)
    return out


def frame(body: list[int]) -> bytes:
    """FF FF + body + checksum, the e-Manual's rule written out."""
    return bytes([0xFF, 0xFF, *body, (~sum(body)) & 0xFF])


def test_ping_example_of_the_manual(port):
    # e-Manual PING example: FF FF 01 02 01 FB -> FF FF 01 02 00 FC
    assert exchange(port, bytes.fromhex("FFFF010201FB")) == bytes.fromhex("FFFF010200FC")


def test_a_bad_checksum_is_answered_with_the_checksum_bit_and_not_executed(port, bus):
    # WRITE LED=1 to id 2 with a wrong checksum byte
    good = frame([0x02, 0x04, 0x03, 0x19, 0x01])
    bad = good[:-1] + bytes([good[-1] ^ 0x01])
    assert exchange(port, bad) == bytes.fromhex("FFFF020210EB")   # ~(2 + 2 + 0x10) = 0xEB
    assert bus.emulator.servos[2].table[ct.LED] == 0
    assert exchange(port, good) == frame([0x02, 0x02, 0x00])
    assert bus.emulator.servos[2].table[ct.LED] == 1


@pytest.mark.parametrize("address, data, error", [
    (ct.MOVING_SPEED, [2000 & 0xFF, 2000 >> 8], 0x08),    # 2000 > 1023: range
    (ct.TORQUE_ENABLE, [5], 0x08),                        # 0/1 only
    (ct.STATUS_RETURN_LEVEL, [3], 0x08),
    (ct.PRESENT_POSITION, [0, 0], 0x08),                  # read-only
    (ct.GOAL_POSITION, [0x00, 0x04], 0x08),               # 1024: out of the register's range
])
def test_out_of_range_writes_are_refused_and_change_nothing(port, bus, address, data, error):
    servo = bus.emulator.servos[1]
    before = bytes(servo.table)
    reply = exchange(port, frame([0x01, 3 + len(data), 0x03, address, *data]))
    assert reply == frame([0x01, 0x02, error])
    assert bytes(servo.table)[:ct.PRESENT_POSITION] == before[:ct.PRESENT_POSITION]


def test_a_goal_outside_the_angle_limits_gets_the_angle_limit_bit(port, bus):
    assert exchange(port, frame([0x01, 0x05, 0x03, ct.CW_ANGLE_LIMIT, 200, 0])) == frame([0x01, 0x02, 0x00])
    assert exchange(port, frame([0x01, 0x05, 0x03, ct.GOAL_POSITION, 150, 0])) == frame([0x01, 0x02, 0x02])
    assert bus.emulator.servos[1].word(ct.GOAL_POSITION) == 500


def test_one_byte_of_a_two_byte_register_joins_the_other_byte(port, bus):
    servo = bus.emulator.servos[3]   # goal 500 = 0x01F4
    # low byte only: 0x20 -> goal 0x0120 = 288, the high byte as it stood
    assert exchange(port, frame([0x03, 0x04, 0x03, ct.GOAL_POSITION, 0x20])) == frame([0x03, 0x02, 0x00])
    assert servo.word(ct.GOAL_POSITION) == 0x0120
    # high byte only: 0x04 -> 0x0420 = 1056 > 1023: refused, nothing changes
    assert exchange(port, frame([0x03, 0x04, 0x03, ct.GOAL_POSITION + 1, 0x04])) == frame([0x03, 0x02, 0x08])
    assert servo.word(ct.GOAL_POSITION) == 0x0120


def test_broadcast_write_reaches_every_servo_and_nobody_answers(port, bus):
    assert exchange(port, frame([0xFE, 0x04, 0x03, ct.LED, 0x01]), wait=0.05) == b""
    assert all(s.table[ct.LED] == 1 for s in bus.emulator.servos.values())


def test_reset_restores_the_factory_table(port, bus):
    servo = bus.emulator.servos[4]
    assert exchange(port, frame([0x04, 0x04, 0x03, ct.RETURN_DELAY_TIME, 10])) == frame([0x04, 0x02, 0x00])
    assert exchange(port, frame([0x04, 0x02, 0x06])) == frame([0x04, 0x02, 0x00])   # RESET
    assert servo.table[ct.ID] == 1 and servo.table[ct.BAUD_RATE] == 1 and servo.table[ct.RETURN_DELAY_TIME] == 250
    assert exchange(port, frame([0x04, 0x02, 0x01])) == b""   # nobody is id 4 any more


def test_lock_protects_the_eeprom(port, bus):
    assert exchange(port, frame([0x05, 0x04, 0x03, ct.LOCK, 1])) == frame([0x05, 0x02, 0x00])
    assert exchange(port, frame([0x05, 0x04, 0x03, ct.RETURN_DELAY_TIME, 0])) == frame([0x05, 0x02, 0x08])
    assert exchange(port, frame([0x05, 0x04, 0x03, ct.LED, 1])) == frame([0x05, 0x02, 0x00])  # RAM is not locked


def test_no_load_speed_is_the_ax12a_59_rpm_and_moving_speed_0_means_it():
    # 59 rpm = 354 deg/s = 1207 ticks/s at 1023 ticks per 300 degrees (datasheet, not our constants)
    expected = 59.0 * 360.0 / 60.0 * 1023.0 / 300.0
    for word in (0, 1023, 600):
        servo = EmulatedServo(1, 0.0)
        servo.table[ct.TORQUE_ENABLE] = 1
        servo.table[ct.GOAL_POSITION:ct.GOAL_POSITION + 2] = bytes([1023 & 0xFF, 1023 >> 8])
        servo.table[ct.MOVING_SPEED:ct.MOVING_SPEED + 2] = bytes([word & 0xFF, word >> 8])
        servo.step(0.2, stalled=False, overload=False, load=0.0)
        # 600 x 0.111 rpm = 66.6 rpm is still above what the motor gives
        assert servo.position == pytest.approx(0.2 * expected, rel=1e-3), word
    slow = EmulatedServo(1, 0.0)
    slow.table[ct.TORQUE_ENABLE] = 1
    slow.table[ct.GOAL_POSITION:ct.GOAL_POSITION + 2] = bytes([1023 & 0xFF, 1023 >> 8])
    slow.table[ct.MOVING_SPEED:ct.MOVING_SPEED + 2] = bytes([100, 0])   # 11.1 rpm
    slow.step(0.2, stalled=False, overload=False, load=0.0)
    assert slow.position == pytest.approx(0.2 * 11.1 * 6.0 * 1023.0 / 300.0, rel=1e-3)


@pytest.mark.parametrize("margin", [0, 1, 3])
def test_where_a_horn_stops_does_not_depend_on_how_often_the_host_polls(margin):
    """The compliance margin (e-Manual: no torque within it of the goal) stops the horn at its edge on the side
    it came from, whether the host's packets come every millisecond or one comes after half a second (the
    servo's own controller stops it): within one controller period's travel, and never past the goal."""
    def stop(polls: int, goal: int, start: float) -> float:
        servo = EmulatedServo(1, start)
        servo.table[ct.TORQUE_ENABLE] = 1
        servo.table[ct.CW_COMPLIANCE_MARGIN] = servo.table[ct.CCW_COMPLIANCE_MARGIN] = margin
        servo.table[ct.GOAL_POSITION:ct.GOAL_POSITION + 2] = bytes([goal & 0xFF, goal >> 8])
        servo.table[ct.MOVING_SPEED:ct.MOVING_SPEED + 2] = bytes([100, 0])   # 11.1 rpm
        for _ in range(polls):
            servo.step(0.5 / polls, stalled=False, overload=False, load=0.0)
        return servo.position

    per_ms = 100 * 0.111 * 360.0 / 60.0 * 1023.0 / 300.0 * 1e-3   # 0.23 ticks (e-Manual: 0.111 rpm a unit)
    edge = max(margin, 0.5)      # margin 0: within half an encoder tick, where PRESENT_POSITION reads the goal
    for start, side in ((480.0, -1.0), (640.0, 1.0)):      # 80 ticks: 0.35 s at 11.1 rpm
        often, once = stop(500, 560, start), stop(1, 560, start)
        for position in (often, once):
            offset = (position - 560) * side              # how far short of the goal, on the side it came from
            assert edge - per_ms < offset <= edge and offset >= 0.0, (margin, start, position)
        assert once == pytest.approx(often, abs=per_ms)


def test_the_return_delay_is_applied_before_each_reply(bus):
    link = SerialLink(bus.port, 1_000_000, timeout=0.05, retries=0)
    ping = frame([0x06, 0x02, 0x01])

    def median_latency() -> float:
        samples = []
        for _ in range(40):
            started = time.perf_counter()
            assert link.transact(ping) is not None
            samples.append(time.perf_counter() - started)
        return statistics.median(samples)

    factory = median_latency()   # 250 x 2 us = 500 us
    assert link.transact(frame([0x06, 0x04, 0x03, ct.RETURN_DELAY_TIME, 0])).code == 0
    none = median_latency()
    link.close()
    # 250 x 2 us = 0.5 ms; the medians' difference measured 0.29-1.5 ms (pty scheduling blurs it)
    assert 0.15e-3 < factory - none < 1.5e-3


def test_a_host_at_the_wrong_baud_gets_no_reply(bus):
    wrong = SerialLink(bus.port, 57_600, timeout=0.03, retries=1)
    assert wrong.transact(frame([0x01, 0x02, 0x01])) is None
    wrong.close()
    right = SerialLink(bus.port, 1_000_000, timeout=0.03, retries=1)
    assert right.transact(frame([0x01, 0x02, 0x01])) is not None
    right.close()


def test_a_stalled_servo_keeps_moving_its_load_rises_and_it_overloads(bus):
    bus.emulator.faults.stalled.add(2)
    link = SerialLink(bus.port, 1_000_000, timeout=0.03)
    assert link.transact(frame([0x02, 0x05, 0x03, ct.TORQUE_LIMIT, 0x00, 0x02])).code == 0   # 512
    assert link.transact(frame([0x02, 0x04, 0x03, ct.TORQUE_ENABLE, 1])).code == 0
    assert link.transact(frame([0x02, 0x05, 0x03, ct.GOAL_POSITION, 0x58, 0x02])).code == 0  # 600
    time.sleep(0.25)
    moving = link.transact(frame([0x02, 0x04, 0x02, ct.MOVING, 1]))
    load = link.transact(frame([0x02, 0x04, 0x02, ct.PRESENT_LOAD, 2]))
    assert moving.params == b"\x01" and moving.code == 0
    assert ct.signed_magnitude(load.params[0] | load.params[1] << 8) == 512   # at its torque limit (CCW)
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        status = link.transact(frame([0x02, 0x02, 0x01]))
        if status is not None and status.code & 0x20:
            break
        time.sleep(0.02)
    assert status.code & 0x20   # overload
    torque = link.transact(frame([0x02, 0x04, 0x02, ct.TORQUE_ENABLE, 1]))
    assert torque.params == b"\x00"   # alarm shutdown switched it off
    link.close()


def test_load_cells_follow_their_own_spring_not_the_config():
    config = load_config("roboarm")
    stiff = [260.0, 200.0, 200.0, 200.0, 200.0, 200.0]
    emulator = BusEmulator(config, IDS, 100, Faults(), start_position=700.0, stiffness=stiff)
    # T = pretension + k r angle; 200 ticks = 200 * 300/1023 degrees
    angle = math.radians(200 * 300.0 / 1023.0)
    expected = np.maximum(0.0, 0.05 + np.array(stiff) * 0.010 * angle)
    assert np.allclose(emulator.tensions, expected, atol=1e-9)
    assert emulator.tensions[0] > emulator.tensions[1]
    with pytest.raises(ValueError):
        BusEmulator(config, IDS, 100, Faults(), stiffness=[200.0] * 5)
