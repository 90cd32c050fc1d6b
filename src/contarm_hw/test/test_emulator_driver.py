"""Driver, link and safety against the emulator, through a real pseudo-terminal."""
import time

import numpy as np
import pytest
from contarm_common.arm import load_config
from contarm_hw.driver import HardwareError, RoboArmDriver
from contarm_hw.emulator import BusEmulator, Faults, PtyServer
from contarm_hw.link import LinkError, SerialLink
from contarm_hw.safety import SafetyLimits

from contarm_hw import control_table as ct
from contarm_hw import protocol as p

IDS = [1, 2, 3, 4, 5, 6]


@pytest.fixture
def bus(request):
    faults = getattr(request, "param", None) or Faults()
    server = PtyServer(BusEmulator(load_config("roboarm"), IDS, 100, faults, baud=1_000_000,
                                   start_position=510.0)).start()
    yield server
    server.close()


def driver_for(server, **kw):
    link = SerialLink(server.port, 1_000_000, timeout=0.02, retries=kw.pop("retries", 2))
    limits = SafetyLimits(np.full(6, 480.0), np.full(6, 700.0), max_step=kw.pop("max_step", 40.0),
                          tension_max=4.0, tension_slack=0.02)
    return RoboArmDriver(link, IDS, 100, limits)


def test_start_reads_positions_and_sets_them_as_goals(bus):
    driver = driver_for(bus)
    positions = driver.start(speed_rad_s=2.0)
    assert np.allclose(positions, 510.0)
    assert np.allclose(driver.goals, 510.0)  # no jump
    servo = bus.emulator.servos[1]
    assert servo.table[ct.TORQUE_ENABLE] == 1
    assert servo.word(ct.GOAL_POSITION) == 510
    assert servo.word(ct.MOVING_SPEED) == ct.moving_speed_word(2.0)
    assert driver.tensions is not None and np.all(driver.tensions > 0)


def test_start_sets_the_return_delay_once_and_replies_come_sooner(bus):
    """Return Delay Time (address 5, 2 us per unit, factory 250 = 500 us, e-Manual): written where it
    differs, left where it is already right; a read's round trip shortens by much of the 500 us saved
    (the 10th percentile of 40 round trips: the machine's stalls only ever add time). Not all of it: the
    link polls an empty port every 0.2 ms (plus the sleep's own overshoot), so a reply that comes sooner
    is seen up to a poll later; measured idle 0.24-0.28 ms saved (the 0.3 asked until 2026-12-24 failed
    once in CI): more than 0.15 ms asked, where an unchanged delay saves nothing."""
    def round_trip(link):
        times = []
        for _ in range(40):
            started = time.perf_counter()
            link.transact(p.read(1, ct.PRESENT_POSITION, 2))
            times.append(time.perf_counter() - started)
        return float(np.percentile(times, 10))

    driver = driver_for(bus)
    assert all(servo.table[ct.RETURN_DELAY_TIME] == 250 for servo in bus.emulator.servos.values())
    slow = round_trip(driver.link)
    driver.start(2.0, return_delay_us=0)
    assert all(servo.table[ct.RETURN_DELAY_TIME] == 0 for servo in bus.emulator.servos.values())
    assert slow - round_trip(driver.link) > 0.00015
    packets = bus.emulator.parser.stats.packets
    driver.set_return_delay(0)                                   # already right: read, not written
    assert bus.emulator.parser.stats.packets - packets == len(IDS)
    with pytest.raises(ValueError, match="even"):
        driver.set_return_delay(3)


def _stop_positions(driver, bus, goal: int) -> tuple[float, float]:
    """Where servo 1's horn stops at `goal` [ticks] coming from 20 ticks below, then from 20 above."""
    def settle(target):
        driver.write_goals(np.full(6, float(target)))
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:   # each read moves the emulated horns on by the time since
            reading = driver.read_servo(1)
            if bus.emulator.servos[1].speed == 0.0 and abs(reading.position - target) <= 1:
                break
        return bus.emulator.servos[1].position

    settle(goal - 20)
    from_below = settle(goal)
    settle(goal + 20)
    return from_below, settle(goal)


def test_start_sets_the_compliance_margin_and_a_goal_is_held_from_either_side(bus):
    """CW/CCW Compliance Margin (addresses 26/27, factory 1, e-Manual): no torque while the horn is
    within the margin of its goal, so at 1 it stops a tick short on the side it came from (the same
    goal, two positions 2 ticks apart); written 0 at start, it stops at the goal from either side."""
    # slow (0.5 rad/s, 98 ticks/s): the horn moves about 0.1 tick between two reads of this loop, so
    # where within the margin it stops is the margin's doing, not the step's
    driver = driver_for(bus)
    driver.start(0.5)                                            # None: the factory margin stays
    assert all(s.table[ct.CW_COMPLIANCE_MARGIN] == s.table[ct.CCW_COMPLIANCE_MARGIN] == 1
               for s in bus.emulator.servos.values())
    from_below, from_above = _stop_positions(driver, bus, 560)
    assert 559.0 <= from_below < 559.5 and 560.5 < from_above <= 561.0, (from_below, from_above)
    driver.start(0.5, compliance_margin=0)
    assert all(s.table[ct.CW_COMPLIANCE_MARGIN] == s.table[ct.CCW_COMPLIANCE_MARGIN] == 0
               for s in bus.emulator.servos.values())
    from_below, from_above = _stop_positions(driver, bus, 560)
    assert abs(from_above - 560) < 0.5 and abs(from_below - 560) < 0.5, (from_below, from_above)
    assert driver.read_servo(1).position == 560
    with pytest.raises(ValueError, match="0..255"):
        driver.set_compliance_margin(256)


@pytest.mark.parametrize("bus", [Faults(silent={3, 100})], indirect=True)
def test_missing_devices_are_named_at_start(bus):
    started = time.monotonic()
    with pytest.raises(HardwareError, match=r"no answer from ids \[3, 100\]"):
        driver_for(bus, retries=0).start(2.0, patience_s=0.3)
    assert time.monotonic() - started >= 0.3   # asked again for the whole patience, then named


@pytest.mark.parametrize("bus", [Faults(boot_time=0.4)], indirect=True)
def test_a_bus_that_answers_late_after_power_up_is_waited_for_at_start(bus):
    """Nothing answers for the first 0.4 s (a bus still powering up): a cycle's transaction (20 ms, no
    retry here) gives up long before; start pings again within its patience, then starts as usual."""
    with pytest.raises(HardwareError, match=r"no answer from ids \[1, 2, 3, 4, 5, 6, 100\]"):
        driver_for(bus, retries=0).start(2.0, patience_s=0.0)
    driver = driver_for(bus, retries=0)
    assert np.allclose(driver.start(2.0, patience_s=2.0), 510.0)
    assert bus.emulator.servos[1].table[ct.TORQUE_ENABLE] == 1
    with pytest.raises(ValueError, match="patience"):
        driver.ping_all(-1.0)


def test_one_sync_write_per_cycle_and_the_servos_move(bus):
    driver = driver_for(bus)
    driver.start(5.0)
    before = len(bus.emulator.received)
    result = driver.cycle(np.array([540.0, 530.0, 520.0, 510.0, 505.0, 600.0]))
    packets = list(bus.emulator.received)[before:]
    syncs = [q for q in packets if q.code == p.SYNC_WRITE]
    assert len(syncs) == 1
    address, rows = p.parse_sync_write(syncs[0].params)
    assert address == ct.GOAL_POSITION and sorted(rows) == IDS
    assert p.from_u16(rows[6]) == 550  # 600 asked, 40 ticks per cycle allowed from 510
    reads = [q for q in packets if q.code == p.READ]
    assert sorted({q.ident for q in reads}) == IDS + [100]
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        result = driver.cycle(np.array([540.0, 530.0, 520.0, 510.0, 505.0, 600.0]))
        if all(abs(r.position - g) < 0.5 for r, g in zip(result.servos, driver.goals)) and driver.goals[5] == 600:
            break
    assert np.allclose([r.position for r in result.servos], [540, 530, 520, 510, 505, 600], atol=1.0)
    # tension follows the spring model: the tightest tendon is the one wound furthest
    assert int(np.argmax(result.tensions)) == 5


@pytest.mark.parametrize("bus", [Faults(corrupt=0.1, drop=0.01, stalled={2}, seed=4)], indirect=True)
def test_faults_are_counted_and_goals_stay_within_limits(bus):
    driver = driver_for(bus, retries=3)
    driver.start(5.0)
    rng = np.random.default_rng(1)
    for _ in range(60):
        result = driver.cycle(rng.uniform(300, 900, 6))
        assert np.all(driver.goals >= 480) and np.all(driver.goals <= 700)
    assert bus.emulator.servos[2].position == pytest.approx(510.0)  # stalled: never moved
    stats = driver.link.stats
    assert stats.retries > 0 and driver.link.parser.stats.bad_checksum > 0
    for q in bus.emulator.received:  # nothing outside the limits ever reached the bus
        if q.code == p.SYNC_WRITE:
            address, rows = p.parse_sync_write(q.params)
            if address == ct.GOAL_POSITION:
                assert all(480 <= p.from_u16(v) <= 700 for v in rows.values())
    assert sum(r.answered for r in result.servos) >= 4


def test_overload_alarm_stops_the_servo_until_reset(bus):
    driver = driver_for(bus)
    driver.start(5.0)
    bus.emulator.faults.overload.add(4)
    new = []
    for _ in range(5):
        new += driver.cycle(np.full(6, 560.0)).new_alarms
    assert new == [3] and 3 in driver.alarmed
    servo = bus.emulator.servos[4]
    assert servo.table[ct.TORQUE_ENABLE] == 0 and servo.word(ct.TORQUE_LIMIT) == 0
    assert not driver.reset_alarm(3)  # still overloaded: stays stopped
    bus.emulator.faults.overload.clear()
    assert driver.reset_alarm(3) and 3 not in driver.alarmed
    assert servo.table[ct.TORQUE_ENABLE] == 1


def test_go_home_then_torque_off(bus):
    driver = driver_for(bus)
    driver.start(5.0)
    for _ in range(20):
        driver.cycle(np.full(6, 600.0))
    assert driver.go_home(speed_rad_s=5.0, timeout=5.0)
    driver.torque(False)
    time.sleep(0.05)
    assert all(abs(s.position - 500) <= 3 and s.table[ct.TORQUE_ENABLE] == 0
               for s in bus.emulator.servos.values())


def test_an_unplugged_port_is_reported():
    with pytest.raises(LinkError, match="cannot open"):
        SerialLink("/dev/does-not-exist", 115200)


def test_a_port_that_fails_mid_run_raises_link_error_and_reconnects(bus):
    import serial

    state = {"broken": False, "opened": 0}

    def factory(port, baud, **kw):
        state["opened"] += 1
        real = serial.Serial(port, baud, **kw)
        original = real.write

        def write(data):
            if state["broken"]:
                raise serial.SerialException("device reports readiness to read but returned no data")
            return original(data)

        real.write = write
        return real

    link = SerialLink(bus.port, 1_000_000, timeout=0.02, serial_factory=factory)
    assert link.transact(p.ping(1)) is not None
    state["broken"] = True
    with pytest.raises(LinkError, match="readiness"):
        link.transact(p.ping(1))
    assert link.serial is None  # closed: the next use reconnects first
    state["broken"] = False
    link.reconnect()
    assert link.transact(p.ping(1)) is not None and link.stats.reconnects == 1 and state["opened"] == 2


def test_reg_write_waits_for_action(bus):
    link = SerialLink(bus.port, 1_000_000, timeout=0.02)
    servo = bus.emulator.servos[2]
    assert link.transact(p.instruction(2, p.REG_WRITE, bytes([ct.GOAL_POSITION]) + p.u16(600))).code == 0
    assert servo.word(ct.GOAL_POSITION) == 510 and servo.table[ct.REGISTERED] == 1
    link.send(p.instruction(p.BROADCAST_ID, p.ACTION))
    deadline = time.monotonic() + 1.0
    while servo.word(ct.GOAL_POSITION) != 600 and time.monotonic() < deadline:
        time.sleep(0.005)
    assert servo.word(ct.GOAL_POSITION) == 600 and servo.table[ct.REGISTERED] == 0
    # a register that cannot be written is refused at REG_WRITE, nothing waits
    assert link.transact(p.instruction(2, p.REG_WRITE, bytes([ct.PRESENT_POSITION, 0, 0]))).code == p.ERROR_RANGE
    link.close()


def test_closing_a_pty_server_twice_leaves_descriptors_opened_since_alone():
    import os

    server = PtyServer(BusEmulator(load_config("roboarm"), IDS, 100, Faults(), baud=1_000_000)).start()
    numbers = (server.master, server._slave)
    server.close()
    reused = [os.open(os.devnull, os.O_RDONLY) for _ in range(4)]   # the lowest free numbers: the pty's
    try:
        assert set(numbers) <= set(reused)
        server.close()
        for fd in reused:
            os.fstat(fd)   # still open: OSError (EBADF) if the second close closed the pty's old numbers
    finally:
        for fd in reused:
            os.close(fd)
