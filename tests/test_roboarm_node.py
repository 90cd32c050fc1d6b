"""roboarm_node at the topic level against `emulate` on a pseudo-terminal: commands become SYNC_WRITEs
and positions, the watchdog holds and homes, shutdown goes home with the torque off, faults are
reported while it keeps publishing, and a missing servo stops it at start with one line."""
from __future__ import annotations

import os
import subprocess
import time

import numpy as np
import pytest
import rclpy.duration
import rclpy.time
from contarm_hw.link import SerialLink
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ros_harness import fifo_permitted, reliable
from sensor_msgs.msg import JointState

from contarm_hw import control_table as ct
from contarm_hw import protocol as p
from contarm_interfaces.msg import ArmEvent, TendonCommand

pytestmark = pytest.mark.topic
FAST = {"watchdog_hold": 0.3, "watchdog_home": 1.0, "home_speed": 3.0, "rate": 50.0, "timeout": 0.02}


def start_emulator(processes, *args):
    emulator = processes.start_node("contarm_hw", "emulate", *args, label="emulate")
    port = emulator.wait_for_log(r"(/dev/\S+)").group(1)
    return emulator, port


def read_positions(port):
    link = SerialLink(port, 1_000_000, timeout=0.05)
    try:
        out = []
        for ident in range(1, 7):
            reply = link.transact(p.read(ident, ct.PRESENT_POSITION, 2))
            torque = link.transact(p.read(ident, ct.TORQUE_ENABLE, 1))
            out.append((p.from_u16(reply.params), torque.params[0]))
        return out
    finally:
        link.close()


def test_commands_watchdog_and_shutdown(processes, probe):
    _, port = start_emulator(processes, "--start-position", "520")
    states = probe.collector(JointState, "actuator_state", reliable())
    events = probe.collector(ArmEvent, "events", reliable())
    diagnostics = probe.collector(DiagnosticArray, "diagnostics", reliable())
    node = processes.start_node("contarm_hw", "roboarm_node", label="roboarm", params={"port": port, **FAST})
    node.wait_for_log("driving 6 servos")
    # the cycle's thread (a thread of its own) and the main thread (the executor's spin: commands, services)
    # under SCHED_FIFO 50 where that is permitted, the middleware's threads (started before) at normal
    # priority, as util-linux's chrt reads them from the kernel; else the node's warning says it runs at
    # normal priority
    node.wait_for_log("scheduling: ")
    policies = {int(tid): subprocess.run(["chrt", "-p", tid], capture_output=True, text=True, check=True).stdout
                for tid in os.listdir(f"/proc/{node.pid}/task")}
    fifo = [tid for tid, text in policies.items() if "SCHED_FIFO" in text]
    if fifo_permitted():
        assert node.pid in fifo and len(fifo) == 2, policies
        assert all("priority: 50" in policies[tid] for tid in fifo), policies
        assert len(policies) > 2 and any("SCHED_OTHER" in text for text in policies.values()), policies
        node.wait_for_log("scheduling: SCHED_FIFO priority 50")
    else:
        assert not fifo, policies
        node.wait_for_log("not permitted")
    probe.spin_until(lambda: len(states) > 3 and diagnostics, 10.0, "actuator_state and diagnostics")
    # started where the servos were: no jump (520 ticks -> +0.10 rad from home 500)
    assert np.allclose(states[-1].position, (520 - 500) * np.radians(300) / 1023, atol=0.01)
    assert all(np.isfinite(states[-1].effort)) and len(states[-1].name) == 6

    pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
    probe.wait_for_subscribers(pub)
    goal = [560.0, 540.0, 520.0, 600.0, 530.0, 2000.0]  # the last outside 0..1023: refused
    probe.publish_until(pub, TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, values=goal),
                        lambda: any(e.kind == ArmEvent.KIND_COMMAND_REFUSED for e in events), 5.0, "refusal")
    goal[5] = 580.0
    want = (np.array(goal) - 500) * np.radians(300) / 1023
    for _ in range(10):  # keep commanding (the watchdog holds after 0.3 s of silence)
        pub.publish(TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, values=goal))
        probe.spin_for(0.1)
    probe.spin_until(lambda: np.allclose(states[-1].position, want, atol=0.01), 5.0, "positions reach the goals")
    # silence: hold, then home
    probe.spin_until(lambda: any(e.kind == ArmEvent.KIND_WATCHDOG_HOLD for e in events), 3.0, "watchdog hold")
    probe.spin_until(lambda: any(e.kind == ArmEvent.KIND_WATCHDOG_HOME for e in events), 3.0, "watchdog home")
    probe.spin_until(lambda: np.allclose(states[-1].position, 0.0, atol=0.01), 5.0, "relaxed to home")
    # a new command after home is followed again
    for _ in range(5):
        pub.publish(TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, values=[530.0] * 6))
        probe.spin_for(0.1)
    probe.spin_until(lambda: np.allclose(states[-1].position, 30 * np.radians(300) / 1023, atol=0.01), 5.0,
                     "following again")
    assert node.stop() == 0
    assert all(abs(pos - 500) <= 3 and torque == 0 for pos, torque in read_positions(port))


def test_tension_mode_closes_the_loop_on_the_load_cells(processes, probe):
    _, port = start_emulator(processes)
    states = probe.collector(JointState, "actuator_state", reliable())
    processes.start_node("contarm_hw", "roboarm_node", label="roboarm",
                         params={"port": port, **FAST, "watchdog_hold": 5.0, "watchdog_home": 10.0}
                         ).wait_for_log("driving")
    pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
    probe.wait_for_subscribers(pub)
    target = [1.0, 0.3, 0.05, 0.5, 0.05, 0.8]
    probe.publish_until(pub, TendonCommand(mode=TendonCommand.MODE_TENSION, values=target),
                        lambda: states and np.allclose(states[-1].effort, target, atol=0.02), 10.0,
                        "tensions at their targets")


def test_faults_are_reported_and_publishing_goes_on(processes, probe):
    _, port = start_emulator(processes, "--corrupt", "0.1", "--drop", "0.01", "--stalled", "2", "--seed", "3")
    states = probe.collector(JointState, "actuator_state", reliable())
    diagnostics = probe.collector(DiagnosticArray, "diagnostics", reliable())
    processes.start_node("contarm_hw", "roboarm_node", label="roboarm", params={"port": port, **FAST}
                         ).wait_for_log("driving")
    pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
    probe.wait_for_subscribers(pub)
    # commands go on until the node has published 50 states: with servo 2 silent each cycle waits out
    # its timeouts, and a stream that stopped earlier would let the watchdog (1 s) take the arm home
    # while the states are still counted (what a clean-clone run's 0.19 rad for servo 1 looks like: 555
    # ticks is 0.28 rad; locally the hold came 1.4 s after the start, with 51 states at the check)
    started = time.monotonic()   # at least 1 s of commands (20 at 50 ms), as before
    probe.publish_until(pub, TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, values=[555.0] * 6),
                        lambda: len(states) > 50 and time.monotonic() - started >= 1.0, 10.0,
                        "50 actuator_state messages under faults", every=0.05)
    link = [s for d in diagnostics for s in d.status if s.name == "roboarm: link"][-1]
    counts = {kv.key: float(kv.value) for kv in link.values}
    assert counts["bad_checksums"] > 0 and counts["retries"] > 0
    assert counts["command_to_write_p99_ms"] < 50.0  # written on arrival (the bench measures it)
    stalled = np.array([s.position[1] for s in states[-10:]])
    stalled = stalled[np.isfinite(stalled)]  # a reply lost after every retry reads as NaN, never as a guess
    assert len(stalled) > 0 and np.allclose(stalled, 0.0, atol=0.01)  # servo 2 (home, 500) never moved
    moved = np.array([s.position[0] for s in states[-10:]])
    assert np.nanmax(moved) > 0.2  # the others followed the command


def test_a_missing_servo_stops_the_node_at_start(processes):
    _, port = start_emulator(processes, "--silent", "3")
    node = processes.start_node("contarm_hw", "roboarm_node", label="roboarm",
                                params={"port": port, "timeout": 0.05, "retries": 0})
    assert node.wait(20.0) == 2
    assert "no answer from ids [3]" in node.log()


def test_a_bus_that_answers_late_at_power_up_is_waited_for(processes, probe):
    """The emulator's devices answer nothing for their first 1.5 s (a bus still powering up; CI once saw a
    freshly started emulator answer late on a loaded machine): the node pings again within
    `start_patience` and drives the arm, where one cycle's transaction (20 ms, no retry) would give up."""
    states = probe.collector(JointState, "actuator_state", reliable())
    _, port = start_emulator(processes, "--boot-time", "1.5")
    node = processes.start_node("contarm_hw", "roboarm_node", label="roboarm",
                                params={"port": port, **FAST, "retries": 0, "start_patience": 5.0})
    node.wait_for_log("driving 6 servos", timeout=20.0)
    probe.spin_until(lambda: len(states) > 3, 10.0, "actuator_state after a late start")
    assert all(np.isfinite(states[-1].position))


def test_an_alarm_stops_the_servo_until_an_explicit_reset(processes, probe):
    from std_srvs.srv import Trigger

    _, port = start_emulator(processes, "--overload", "4")
    diagnostics = probe.collector(DiagnosticArray, "diagnostics", reliable())
    processes.start_node("contarm_hw", "roboarm_node", label="roboarm", params={"port": port, **FAST}
                         ).wait_for_log("servo 4 .* alarm: overload; stopped until reset")

    def servo_4():
        return [s for d in diagnostics for s in d.status if s.name.startswith("roboarm: servo 4 ")]

    probe.spin_until(lambda: servo_4() and servo_4()[-1].level == DiagnosticStatus.ERROR, 10.0,
                     "servo 4 in alarm on diagnostics")
    assert "overload" in servo_4()[-1].message
    reset = probe.node.create_client(Trigger, "roboarm/reset_alarms")
    probe.wait_for_service(reset)
    response = probe.call(reset, Trigger.Request())
    assert not response.success and "[4] still report an alarm" in response.message
    probe.spin_for(0.3)
    assert servo_4()[-1].level == DiagnosticStatus.ERROR  # still stopped: the overload has not gone


# -- servo safety per cycle, stale commands, measured tension (issue 13) ---------------------------

def _in_process_bus(**kw):
    """An emulated bus served from the test process, so every SYNC_WRITE it takes off the line can be
    checked with its arrival time."""
    from contarm_common.arm import load_config
    from contarm_hw.emulator import BusEmulator, Faults, PtyServer

    return PtyServer(BusEmulator(load_config("roboarm"), [1, 2, 3, 4, 5, 6], 100, Faults(), **kw)).start()


def _goal_writes_of_all(emulator):
    """(time [s], {servo id: goal [ticks]}) of every goal SYNC_WRITE the bus received."""
    out = []
    for packet, at in zip(list(emulator.received), list(emulator.received_at)):
        if packet.code == p.SYNC_WRITE:
            address, rows = p.parse_sync_write(packet.params)
            if address == ct.GOAL_POSITION:
                out.append((at, {ident: p.from_u16(data) for ident, data in rows.items()}))
    return out


def _goal_writes(emulator):
    """(time [s], goal of servo 1 [ticks]) of every goal SYNC_WRITE the bus received."""
    return [(at, goals[1]) for at, goals in _goal_writes_of_all(emulator) if 1 in goals]


def test_the_step_limit_holds_per_cycle_period_whatever_the_command_rate(processes, probe):
    """A 200 Hz stream of one far goal against a 30 ms cycle and max_step 30: on the wire, the goal of
    servo 1 never moves more than max_step per elapsed cycle period (a whole step for writes within one
    period; 1 tick of rounding and 20 ms of pty/scheduling jitter allowed, a loaded 2-core machine's: CI
    once saw 1.003x the allowance with 10 ms over a long span; the defect, a whole step per write at the
    command rate, was 2x and more)."""
    server = _in_process_bus(start_position=500.0)
    try:
        max_step, period = 30.0, 0.030
        processes.start_node("contarm_hw", "roboarm_node", label="roboarm",
                             params={"port": server.port, "rate": 1.0 / period, "max_step": max_step,
                                     "position_max": [900] * 6, "watchdog_hold": 2.0, "watchdog_home": 5.0,
                                     "timeout": 0.02}).wait_for_log("driving")
        pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
        probe.wait_for_subscribers(pub)
        far = TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, values=[850.0] + [500.0] * 5)
        before = len(_goal_writes(server.emulator))
        # the stream counts from the node's first write of it (a CI run lost its first 0.75 s while the
        # node's reader had not matched ours yet)
        probe.publish_until(pub, far, lambda: any(goal > 500 for _, goal in _goal_writes(server.emulator)[before:]),
                            10.0, "the node's first goal write toward 850", every=0.005)
        for _ in range(160):   # 0.8 s at 200 Hz
            pub.publish(far)
            probe.spin_for(0.005)
        writes = _goal_writes(server.emulator)[before:]
        assert len(writes) > 30
        worst = 0.0
        for i in range(len(writes)):
            for j in range(i + 1, len(writes)):
                span = writes[j][0] - writes[i][0]
                allowed = max_step * max(1.0, (span + 0.020) / period) + 1.0
                worst = max(worst, abs(writes[j][1] - writes[i][1]) / allowed)
        in_one_period = max(abs(writes[j][1] - writes[i][1]) for i in range(len(writes))
                            for j in range(i + 1, len(writes)) if writes[j][0] - writes[i][0] <= period)
        print(f"{len(writes)} goal writes; the largest change within one {period * 1000:.0f} ms period "
              f"{in_one_period} ticks (max_step {max_step:g}); worst {worst:.2f} x the allowance")
        assert worst <= 1.0, f"goal change {worst:.2f} x the allowed step"
        assert writes[-1][1] > 650   # and it still gets there at about max_step per cycle
    finally:
        server.close()


def _stamped(probe, values, age: float) -> TendonCommand:
    msg = TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, values=values)
    msg.header.stamp = (probe.node.get_clock().now() - rclpy.duration.Duration(seconds=age)).to_msg()
    return msg


@pytest.mark.parametrize("judged_by", ["stamp", "arrival"])
def test_commands_older_than_max_command_age_are_dropped_with_an_event(processes, probe, judged_by):
    server = _in_process_bus(start_position=500.0)
    try:
        events = probe.collector(ArmEvent, "events", reliable())
        processes.start_node("contarm_hw", "roboarm_node", label="roboarm",
                             params={"port": server.port, **FAST, "watchdog_hold": 2.0, "watchdog_home": 5.0,
                                     "max_command_age": 0.1, "command_age_by": judged_by}).wait_for_log("driving")
        pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
        probe.wait_for_subscribers(pub)
        # fresh commands, a stream until followed (by arrival they teach the link's offset); a burst of
        # ten was not enough under load: the first arrived 122 ms late (dropped as stale) and the
        # depth-1 subscription kept only it of the rest
        deadline = time.monotonic() + 15.0
        while server.emulator.servos[1].word(ct.GOAL_POSITION) != 520:
            assert time.monotonic() < deadline, "fresh commands were never followed"
            pub.publish(_stamped(probe, [520.0] * 6, 0.0))
            probe.spin_for(0.02)
        for _ in range(5):    # and a few more, so that the arrival judgement has seen the link
            pub.publish(_stamped(probe, [520.0] * 6, 0.0))
            probe.spin_for(0.02)
        for _ in range(5):    # what an outage leaves queued: 600 ms old (well past delivery jitter under load)
            pub.publish(_stamped(probe, [560.0] * 6, 0.6))
            probe.spin_for(0.02)
        # the subscription keeps only the newest command: on a busy machine one of the five may be
        # overwritten before its callback runs; every one that reaches it is dropped
        probe.spin_until(lambda: any(e.kind == ArmEvent.KIND_COMMAND_STALE for e in events), 5.0,
                         "COMMAND_STALE events")
        probe.spin_for(0.3)
        stale = [e for e in events if e.kind == ArmEvent.KIND_COMMAND_STALE]
        # by stamp the age is the 600 ms (+ delivery); by arrival it is measured against the fastest
        # delivery seen so far, which may itself have been slow: above the limit either way. Every event is
        # a command over the limit; a fresh one delivered over 100 ms late on a loaded machine is one too
        # (2026-12-24 CI: 306 ms by stamp), so the old ones are looked for among them, not alone
        low = 0.55 if judged_by == "stamp" else 0.1
        assert all(e.values[0] > 0.1 and e.values[1] == pytest.approx(0.1) for e in stale), \
            [e.values[0] for e in stale]
        assert any(low < e.values[0] < 1.0 for e in stale), [e.values[0] for e in stale]
        assert all(goal != 560 for _, goal in _goal_writes(server.emulator))   # never written
        pub.publish(_stamped(probe, [540.0] * 6, 0.0))
        probe.spin_until(lambda: server.emulator.servos[1].word(ct.GOAL_POSITION) == 540, 5.0, "fresh again")
    finally:
        server.close()


def test_a_command_stamped_ahead_acts_from_the_first_cycle_at_or_after_its_stamp(processes, probe):
    """DESIGN.md, "Stamps": a goal stamped 0.4 s ahead reaches the bus no earlier than its stamp (and
    within a cycle or two of it); one without a stamp goes out on arrival."""
    server = _in_process_bus(start_position=500.0)
    try:
        processes.start_node("contarm_hw", "roboarm_node", label="roboarm",
                             params={"port": server.port, **FAST, "watchdog_hold": 5.0,
                                     "watchdog_home": 10.0}).wait_for_log("driving")
        pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
        probe.wait_for_subscribers(pub)
        probe.publish_until(pub, TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, values=[510.0] * 6),
                            lambda: server.emulator.servos[1].word(ct.GOAL_POSITION) == 510, 5.0, "the unstamped goal")
        ahead = _stamped(probe, [530.0] * 6, -0.4)            # an age of -0.4 s: 0.4 s in the future
        due = time.monotonic() + 0.4                            # the same instant on the bus's clock
        pub.publish(ahead)
        probe.spin_until(lambda: server.emulator.servos[1].word(ct.GOAL_POSITION) == 530, 5.0, "the stamped goal")
        first = min(at for at, goal in _goal_writes(server.emulator) if goal == 530)
        assert due - 0.01 <= first <= due + 0.15, first - due   # 10 ms: the two clocks read apart
    finally:
        server.close()



def _stamp_s(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def test_a_state_stamped_at_or_after_a_command_shows_it_however_the_stamp_falls_in_the_cycle(processes, probe):
    """DESIGN.md, "Stamps": a measurement stamped t reflects the latest command stamped at or before t.
    A cycle writes its goals and then reads; its actuator_state is stamped with the reads' middle. Each
    command here is stamped between a cycle's start and that instant (where the old rule, due by the
    cycle's start, wrote it a cycle later than the state stamped after it): its goal must be on the wire
    before the reads of the first state stamped at or after it, and not before the reads of the last
    state stamped more than a cycle before it."""
    server = _in_process_bus(start_position=500.0)
    try:
        rate = 50.0
        dt = 1.0 / rate
        states = probe.collector(JointState, "actuator_state", reliable())
        processes.start_node("contarm_hw", "roboarm_node", label="roboarm",
                             params={"port": server.port, **FAST, "rate": rate, "watchdog_hold": 5.0,
                                     "watchdog_home": 10.0}).wait_for_log("driving")
        pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
        probe.wait_for_subscribers(pub)
        probe.spin_until(lambda: len(states) >= 30, 10.0, "30 actuator states")
        emulator = server.emulator
        clock_offset = min(time.time() - time.monotonic() for _ in range(5))   # ROS stamps - monotonic
        # where in a cycle its reads' instant lies: the cycle's first packet (servo 1's READ: no goal is
        # written while nothing is commanded) to the state's stamp, from the bus's own arrival times
        starts = [at for packet, at in zip(list(emulator.received), list(emulator.received_at))
                  if packet.code == p.READ and packet.ident == 1]
        stamps = np.array([_stamp_s(s.header) - clock_offset for s in list(states)[5:]])
        into = [t - max(a for a in starts if a <= t) for t in stamps if any(a <= t for a in starts)]
        offset = float(np.median(into))
        assert offset > 0.0015, f"the reads' instant {offset * 1e3:.2f} ms into the cycle: too near its start"
        late = []
        for k in range(6):
            last = _stamp_s(states[-1].header) - clock_offset
            # a state instant about 0.2 s on (the cycle keeps its grid), and a stamp between its cycle's
            # start and it
            target = last + round(0.2 / dt) * dt
            stamp = target - 0.5 * offset
            goal = 510.0 + 4 * k
            msg = TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, values=[goal] * 6)
            msg.header.stamp = rclpy.time.Time(seconds=stamp + clock_offset).to_msg()
            pub.publish(msg)
            probe.spin_until(lambda: any(_stamp_s(s.header) - clock_offset > stamp + 2 * dt for s in list(states)),
                             5.0, "two states after the stamp")
            written = min(at for at, g in _goal_writes(emulator) if g == goal)
            after = [_stamp_s(s.header) - clock_offset for s in list(states)]
            first_after = min(t for t in after if t >= stamp)
            # that state's reads began after the write (the reads of servo 1 that began its cycle)
            reads_began = max(a for a in [at for packet, at in zip(list(emulator.received), list(emulator.received_at))
                                          if packet.code == p.READ and packet.ident == 1] if a <= first_after)
            if written >= reads_began:
                late.append(f"command {k}: its goal went out {(written - first_after) * 1e3:.1f} ms after the "
                            f"instant of the first state stamped after it")
            assert written > stamp - dt, f"command {k}: written {(stamp - written) * 1e3:.1f} ms before its stamp"
        # the node judges by the cycles' recent offsets, the reads' instant jitters with the replies: one of
        # six may miss on a loaded machine; judged at the cycle's start every one goes out a cycle late
        assert len(late) <= 1, late
    finally:
        server.close()


def test_the_cycle_keeps_its_grid_when_cycles_overrun(processes, probe):
    """roboarm_node's cycle starts on a fixed grid (contarm_common.realtime.CycleClock): against a bus that
    answers 1.8 ms late (a cycle of seven transactions, about 13 ms, overruns the 10 ms period) the states'
    stamps stay on one 10 ms grid, every other instant skipped and counted, where a timer that starts the
    next callback at once after an overrun (rclpy's) drifts by the overrun every cycle."""
    _, port = start_emulator(processes, "--delay", "0.0018")
    states = probe.collector(JointState, "actuator_state", reliable())
    diagnostics = probe.collector(DiagnosticArray, "diagnostics", reliable())
    processes.start_node("contarm_hw", "roboarm_node", label="roboarm",
                         params={"port": port, **FAST, "rate": 100.0}).wait_for_log("driving")
    probe.spin_until(lambda: len(states) >= 80, 15.0, "80 actuator states")
    stamps = np.array([_stamp_s(s.header) for s in list(states)[10:]])
    gaps = np.diff(stamps)
    assert np.median(gaps) > 0.0155, f"median gap {np.median(gaps) * 1e3:.2f} ms: the cycles did not overrun"
    # each stamp's place on the 10 ms grid, about the mean place (taken around the circle: no wrap at the
    # edges): a cycle starts at its grid instant or up to late_allowed (2.5 ms) after it, and its reads'
    # middle moves with the replies; a drifting timer's places go round the whole period
    turn = np.exp(2j * np.pi * (stamps / 0.010 % 1.0))
    places = np.angle(turn / np.mean(turn)) / (2 * np.pi) * 0.010
    # (measured: 10 % to 90 % within 2.6-4.5 ms on the grid, 7-8 ms on the timer; a uniform spread's is 8)
    low, high = np.percentile(places, [10, 90])
    assert high - low < 0.006, (f"the states' places on the 10 ms grid spread over {(high - low) * 1e3:.1f} ms: "
                                f"{np.round(np.percentile(places, [0, 10, 25, 50, 75, 90, 100]) * 1e3, 2)} ms")
    link = [s for d in list(diagnostics) for s in d.status if s.name == "roboarm: link"][-1]
    skipped = {kv.key: kv.value for kv in link.values}["cycles_skipped"]
    assert int(skipped) > 20, skipped


def test_actuator_state_is_stamped_within_the_reads_it_shows(processes, probe):
    """DESIGN.md, "Stamps": a state is stamped with the instant it shows. Each actuator_state lies
    inside one cycle's reads on the wire (servo 1's READ to the load cell's, as the bus received
    them), not at the cycle's end after the last reply was parsed."""
    server = _in_process_bus(start_position=500.0)
    try:
        states = probe.collector(JointState, "actuator_state", reliable())
        processes.start_node("contarm_hw", "roboarm_node", label="roboarm",
                             params={"port": server.port, **FAST, "watchdog_hold": 5.0,
                                     "watchdog_home": 10.0}).wait_for_log("driving")
        probe.spin_until(lambda: len(states) >= 40, 10.0, "40 actuator states")
        # ROS stamps are the system clock; the bus's arrival times time.monotonic(): one offset
        offset = min(time.time() - time.monotonic() for _ in range(5))
        emulator = server.emulator
        arrivals = [(packet.ident, at) for packet, at in zip(list(emulator.received), list(emulator.received_at))
                    if packet.code == p.READ]
        windows, start = [], None
        for ident, at in arrivals:
            if ident == 1:
                start = at
            elif ident == emulator.loadcell_id and start is not None:
                windows.append((start, at))
                start = None
        stamps = [s.header.stamp.sec + s.header.stamp.nanosec * 1e-9 - offset for s in list(states)[5:]]
        assert len(windows) >= 40
        tolerance = 0.0005   # [s] the two clocks' reads apart
        outside = [t for t in stamps if not any(a - tolerance <= t <= b + tolerance for a, b in windows)]
        assert not outside, f"{len(outside)} of {len(stamps)} stamps outside every cycle's reads"
    finally:
        server.close()


def test_the_measured_tension_is_the_hard_stop_with_a_stiffer_spring(processes, probe):
    """Load cells on a spring 60 % stiffer than the config's: the model's position limit would reach
    6.4 N against a 4 N maximum. The node stops tightening at the measured maximum and loosens a
    tendon measured above it, with a TENSION_LIMIT event."""
    server = _in_process_bus(start_position=500.0, stiffness=[320.0] * 6)
    try:
        states = probe.collector(JointState, "actuator_state", reliable())
        events = probe.collector(ArmEvent, "events", reliable())
        processes.start_node("contarm_hw", "roboarm_node", label="roboarm",
                             params={"port": server.port, **FAST, "watchdog_hold": 5.0, "watchdog_home": 10.0,
                                     "max_step": 10.0}).wait_for_log("driving")
        pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
        probe.wait_for_subscribers(pub)
        for _ in range(60):   # ask for the top of the position range for 1.2 s
            pub.publish(TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, values=[1023.0] + [500.0] * 5))
            probe.spin_for(0.02)
        probe.spin_until(lambda: any(e.kind == ArmEvent.KIND_TENSION_LIMIT for e in events), 5.0, "tension limit")
        probe.spin_for(0.5)
        tensions = np.array([s.effort[0] for s in states if np.isfinite(s.effort[0])])
        # two cycles' steps past the reading at most (a step is 10 ticks x 320 N/m x 10 mm x 5.1 mrad = 0.16 N):
        # the goal written on the last reading below the maximum, and the one before it still under way when that
        # reading was taken (a cycle right after a late one; a CI run measured 4.202 N against one step's 4.2)
        print(f"largest measured tension {tensions.max():.3f} N against the 4 N maximum "
              f"(the spring model's position limit would give {0.05 + 3.2 * (885 - 500) * 0.00512:.2f} N)")
        assert tensions.max() <= 4.0 + 2 * 0.164, tensions.max()
        assert 3.6 < tensions[-5:].mean() <= 4.2   # held at the maximum, give or take a step
        assert server.emulator.servos[1].position < 760   # 4 N on the stiff spring is 741 ticks, far below 1023
    finally:
        server.close()


@pytest.mark.parametrize("margin, deadband, holds", [(-1, -1.0, True), (1, 0.0, False)],
                         ids=["defaults", "factory-margin-no-deadband"])
def test_at_rest_the_tension_loop_settles_on_a_tick_and_holds_it(processes, probe, margin, deadband, holds):
    """A constant tension command on springs 3 % stiffer than the config's (the feed-forward a little
    off, the integrator makes up the rest): the servos sit on whole ticks, so a tension is held to a
    tick's quantum (206 N/m x 10 mm x 5.12 mrad: 10.5 mN). With the node's defaults (the servos'
    compliance margin written 0, the loop deaf to errors within a quantum) every servo settles on
    one tick and stays (the goal written each cycle is that tick); with the factory margin 1 and no
    deadband, the goals walk up and down a tick for as long as the command stands."""
    server = _in_process_bus(start_position=500.0, stiffness=[206.0] * 6)
    try:
        states = probe.collector(JointState, "actuator_state", reliable())
        params = {"port": server.port, **FAST, "watchdog_hold": 20.0, "watchdog_home": 30.0}
        if margin >= 0:
            params |= {"compliance_margin": margin, "tension_deadband": deadband}
        processes.start_node("contarm_hw", "roboarm_node", label="roboarm", params=params).wait_for_log("driving")
        assert all(s.table[ct.CW_COMPLIANCE_MARGIN] == s.table[ct.CCW_COMPLIANCE_MARGIN] == max(margin, 0)
                   for s in server.emulator.servos.values())
        pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
        probe.wait_for_subscribers(pub)
        target = np.array([1.23, 0.41, 0.77, 0.58, 0.96, 0.35])
        probe.publish_until(pub, TendonCommand(mode=TendonCommand.MODE_TENSION, values=target.tolist()),
                            lambda: states and np.allclose(states[-1].effort, target, atol=0.03), 10.0,
                            "tensions near their targets")
        probe.spin_for(4.0)                      # the integrator's slow part (ki 40 ticks/(N s))

        def goals_unchanged_for(seconds: float) -> bool:
            writes = [(t, goals) for t, goals in _goal_writes_of_all(server.emulator) if len(goals) == 6]
            recent = [goals for t, goals in writes if t >= time.monotonic() - seconds]
            return bool(recent) and all(goals == recent[-1] for goals in recent)

        # on a loaded machine the last tick of the approach can come later (seen in CI: servo 1 612 -> 613
        # inside the window): up to 6 s more until no goal has changed for 1.5 s (a walk never stops)
        deadline = time.monotonic() + 6.0
        while time.monotonic() < deadline and not goals_unchanged_for(1.5):
            probe.spin_for(0.25)
        quantum = 206.0 * 0.010 * np.radians(300) / 1023
        settled_at = time.monotonic()
        probe.spin_for(5.0)   # the walk is slow: the integrator moves a goal 0.2 ticks/s on a 5 mN error
        late = [goals for t, goals in _goal_writes_of_all(server.emulator) if t >= settled_at and len(goals) == 6]
        distinct = [sorted({goals[ident] for goals in late}) for ident in range(1, 7)]
        tensions = np.array([s.effort for s in states[-20:]])
        print(f"margin {margin}, deadband {deadband}: {len(late)} goal writes in 5 s after settling, each "
              f"servo's goals {distinct}; tension errors "
              f"{np.round((tensions[-1] - target) * 1000, 1).tolist()} mN (a quantum: {quantum * 1000:.1f} mN)")
        assert late
        if holds:
            assert all(len(d) == 1 for d in distinct), distinct
            assert np.all(np.abs(tensions - target) <= quantum), tensions - target
        else:
            assert any(len(d) >= 2 for d in distinct), distinct
    finally:
        server.close()
