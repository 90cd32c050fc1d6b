"""The RoboArm driver against the emulator, through a real pseudo-terminal.

- Full control cycle (one SYNC_WRITE of six goals, six READs of position, speed
  and load, one READ of the six tensions) at 115200 baud and at 1 Mbps: the
  emulator holds each reply for its byte time on the line, so the figures
  include what the wire would cost. Sustained rate = 1 / p99 cycle time.
- roboarm_node: a tendon_command's SYNC_WRITE written after the message arrives
  (the node measures it and reports the p99 in `diagnostics`), at 1 Mbps while
  it cycles at 33.3 Hz, with 500 commands at 50 Hz; and from its publish to its
  goal on the wire (the bus served in this process, each SYNC_WRITE timed as it
  comes off the line), which counts the wait before the node takes the message too.
- roboarm_node's cycle on a busy machine: 100 Hz against the emulator, tension commands at 33 Hz, one
  busy loop per core beside it at nice 0, 20 s: the spacing of its `actuator_state` stamps (the
  instants of its reads), with the cycle's thread under SCHED_FIFO 50 (the default `thread_priority`)
  and at normal priority (0), side by side (SCHED_FIFO needs root, CAP_SYS_NICE or `ulimit -r`: where it
  is refused the figure says so).
Goals (issue #6): write within 2 ms (p99); 33 Hz at 115200 baud, 100 Hz at 1 Mbps.
"""
from __future__ import annotations

import contextlib
import tempfile
import time
from pathlib import Path

import numpy as np


def _cycles(baud: int, n: int = 300) -> dict:
    from contarm_common.arm import load_config
    from contarm_hw.driver import RoboArmDriver
    from contarm_hw.emulator import BusEmulator, PtyServer
    from contarm_hw.link import SerialLink
    from contarm_hw.safety import SafetyLimits

    server = PtyServer(BusEmulator(load_config("roboarm"), baud=baud)).start()
    try:
        # a reply of 12 bytes takes 1 ms at 115200 baud: allow a few
        link = SerialLink(server.port, baud, timeout=max(0.005, 40 * 10 / baud), retries=1)
        driver = RoboArmDriver(link, [1, 2, 3, 4, 5, 6], 100,
                               SafetyLimits(np.full(6, 495.0), np.full(6, 886.0), 30.0, 4.0, 0.02))
        driver.start(5.0)
        times, missing = [], 0
        for k in range(n):
            goals = 600 + 80 * np.sin(np.arange(6) + 0.05 * k)
            started = time.perf_counter()
            result = driver.cycle(goals)
            times.append(time.perf_counter() - started)
            missing += sum(not r.answered for r in result.servos) + (result.tensions is None)
        ms = np.array(times) * 1000
        return {"baud": baud, "cycles": n, "p50_ms": round(float(np.percentile(ms, 50)), 3),
                "p99_ms": round(float(np.percentile(ms, 99)), 3), "max_ms": round(float(ms.max()), 3),
                "sustained_hz": round(1000.0 / float(np.percentile(ms, 99)), 1), "missing_replies": missing,
                "timeouts": link.stats.timeouts}
    finally:
        server.close()


@contextlib.contextmanager
def _roboarm_graph(node_name: str, emulator_args=(), params=None, port=None):
    """`emulate` on a pty and roboarm_node on it (`params` beside the port), each its own process, and a
    probe node of this process: yields (probe, the roboarm_node process). `port`: a bus already served
    (no `emulate`)."""
    import rclpy
    from contarm_bringup.graph import ProcessGroup, ros_args
    from contarm_common.domains import use_own_domain
    from contarm_common.executables import find_executable

    use_own_domain()
    group = ProcessGroup(Path(tempfile.mkdtemp(prefix="contarm_hw_bench_")))
    rclpy.init()
    probe = rclpy.create_node(node_name)
    try:
        if port is None:
            emulator = group.start([find_executable("contarm_hw", "emulate"), *emulator_args], "emulate")
            port = emulator.wait_for_log(r"(/dev/\S+)").group(1)
        roboarm = group.start([find_executable("contarm_hw", "roboarm_node"),
                               *ros_args({"port": port, **(params or {})})], "roboarm")
        roboarm.wait_for_log("driving")
        yield probe, roboarm
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
        group.stop_all()


def _node_latency() -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from contarm_interfaces.msg import TendonCommand

    from contarm_common.arm import load_config
    from contarm_hw import control_table as ct
    from contarm_hw import protocol as p
    from contarm_hw.emulator import BusEmulator, PtyServer

    # the bus served here, so that each goal's SYNC_WRITE is timed on the wire against its publish
    server = PtyServer(BusEmulator(load_config("roboarm"))).start()
    published: list[tuple[float, int]] = []     # (time.monotonic() at publish, servo 1's goal [ticks])
    with contextlib.ExitStack() as stack:
        stack.callback(server.close)
        node, _ = stack.enter_context(_roboarm_graph("hw_bench", params={"watchdog_hold": 5.0, "watchdog_home": 10.0},
                                                     port=server.port))
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        diagnostics = []
        node.create_subscription(DiagnosticArray, "diagnostics", diagnostics.append, reliable)
        pub = node.create_publisher(TendonCommand, "tendon_command", reliable)
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        for k in range(500):
            values = [float(550 + 40 * np.sin(0.05 * k + j)) for j in range(6)]
            published.append((time.monotonic(), int(round(values[0]))))
            pub.publish(TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, values=values))
            end = time.monotonic() + 0.02
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.005)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        link = [s for d in diagnostics for s in d.status if s.name == "roboarm: link"][-1]
        values = {kv.key: kv.value for kv in link.values}
        emulator = server.emulator
        writes = [(at, p.from_u16(rows[1])) for packet, at in zip(list(emulator.received), list(emulator.received_at))
                  if packet.code == p.SYNC_WRITE for address, rows in [p.parse_sync_write(packet.params)]
                  if address == ct.GOAL_POSITION and 1 in rows]
    # publish -> its goal on the wire: what the node's own figure (arrival -> written) leaves out, the time
    # the message waits to be taken (in the executor's queue behind a cycle, before the cycle had a thread
    # of its own)
    # a goal written within 0.1 s of its publish (the sine repeats its goals 2.5 s on: a command the node
    # never took, its one-deep queue holding the newer, must not be matched to a later one's)
    wire, superseded = [], 0
    for sent, goal in published:
        later = [at for at, written in writes if sent <= at <= sent + 0.1 and written == goal]
        if later:
            wire.append(later[0] - sent)
        else:
            superseded += 1
    wire_ms = np.array(wire) * 1000
    return {"commands": 500, "command_to_write_p99_ms": float(values["command_to_write_p99_ms"]),
            "publish_to_wire_p50_ms": round(float(np.median(wire_ms)), 3),
            "publish_to_wire_p99_ms": round(float(np.percentile(wire_ms, 99)), 3),
            "publish_to_wire_max_ms": round(float(wire_ms.max()), 3), "commands_matched_on_the_wire": len(wire),
            "commands_not_on_the_wire_within_100_ms": superseded,
            "cycles": int(values["cycles"]), "timeouts": int(values["timeouts"])}


def _cycle_under_load(priority: int, seconds: float = 20.0) -> dict:
    import os
    import subprocess
    import sys

    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from contarm_interfaces.msg import TendonCommand

    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 1)]
    try:
        params = {"config": "roboarm_1section", "rate": 100.0, "thread_priority": priority}
        with _roboarm_graph("hw_cycle_bench", ("--config", "roboarm_1section", "--ids", "1,2,3"),
                            params) as (node, roboarm):
            scheduling = roboarm.wait_for_log(r"scheduling: ([^\n]+)").group(1)
            reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
            stamps: list[float] = []
            node.create_subscription(JointState, "actuator_state",
                                     lambda m: stamps.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec),
                                     reliable)
            pub = node.create_publisher(TendonCommand, "tendon_command", reliable)
            started, sent = time.monotonic(), 0
            while time.monotonic() - started < seconds:
                t = time.monotonic() - started
                if t >= sent * 0.03:   # a tension circle, 2 s a turn, on the three tendons
                    values = 0.6 + 0.4 * np.sin(2 * np.pi * t / 2.0 + np.array([0.0, 2.09, 4.19]))
                    message = TendonCommand(mode=TendonCommand.MODE_TENSION, values=[float(v) for v in values])
                    message.header.stamp = node.get_clock().now().to_msg()
                    pub.publish(message)
                    sent += 1
                rclpy.spin_once(node, timeout_sec=0.002)
    finally:
        for loop in busy:
            loop.kill()
    spacing = np.diff(np.array(stamps[50:])) * 1000
    return {"thread_priority": priority, "scheduling": scheduling, "busy_loops": len(busy),
            "cycles": int(len(spacing)), "spacing_p50_ms": round(float(np.median(spacing)), 2),
            "spacing_p95_ms": round(float(np.percentile(spacing, 95)), 2),
            "spacing_p99_ms": round(float(np.percentile(spacing, 99)), 2),
            "spacing_max_ms": round(float(spacing.max()), 2), "over_15_ms": int(np.sum(spacing > 15.0))}


def run() -> dict:
    return {"cycle_115200": _cycles(115_200), "cycle_1M": _cycles(1_000_000), "node": _node_latency(),
            "cycle_under_load_sched_fifo_50": _cycle_under_load(50), "cycle_under_load_normal": _cycle_under_load(0),
            "goals": {"command_to_write_p99_ms_max": 2.0, "hz_at_115200_min": 33.0, "hz_at_1M_min": 100.0}}
