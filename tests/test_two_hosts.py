"""The graph split over two hosts (network namespaces joined by a veth pair), the link cut for 5 s
while a circle is tracked in clock pace: the graph recovers by itself, no stale command is executed,
nothing is restarted.

Host a is the arm (cosserat_node on its clock, recorder_node recording what arrives there), host b
the planner and the model (planner_node in clock pace, narx_node, a track_path client). Discovery is
ROS 2's SUBNET default over the link, and Fast DDS uses UDP only (FASTDDS_BUILTIN_TRANSPORTS=UDPv4):
two namespaces on one machine share /dev/shm, and shared memory would carry the samples past a cut
link, which two real machines cannot do.
"""
from __future__ import annotations

import json
import os
import re
import time

import numpy as np
import pytest
from contarm_bringup.graph import ros_args
from contarm_common.executables import find_executable
from contarm_planner.cases import ring_height
from netns import TwoHosts
from rosbags.highlevel import AnyReader

pytestmark = pytest.mark.topic
ARM = "roboarm_1section"
MAX_AGE = 0.1          # [s] cosserat_node's max_command_age
POINTS, SAMPLE = 300, 0.03


def node(hosts, side, package, executable, params):
    return hosts.command(side, [find_executable(package, executable), *ros_args(params, None, None)])


def track(processes, hosts, env, workspace, points, label):
    return processes.start(hosts.command("b", [
        "python3", os.path.join(os.path.dirname(__file__), "nodes", "track_client.py"),
        "--radius", 0.02, "--height", ring_height(workspace, 0.02), "--points", points,
        "--sample-time", SAMPLE, "--timeout", 120]), label, env)


def result_of(client) -> dict:
    assert client.wait(90.0) == 0, client.log()
    return json.loads(re.search(r"^result (.*)$", client.log(), re.M).group(1))


def test_a_cut_link_between_two_hosts_recovers_and_executes_no_stale_command(processes, small_forward_model,
                                                                             tmp_path):
    """A circle of 150 points (4.5 s) is cut 1.5 s in for 5 s: its last commands are sent into the
    outage, and the newest command the arm gets after the restore is itself 2-3 s old. A second
    circle after the restore shows the graph working again with nothing restarted."""
    forward, workspace = small_forward_model
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
    env.pop("ROS_STATIC_PEERS", None)
    bag = tmp_path / "arm_side"
    with TwoHosts() as hosts:
        try:
            started = {
                "sim": processes.start(node(hosts, "a", "contarm_sim", "cosserat_node", {
                    "config": ARM, "rate": 1.0 / SAMPLE, "time_constant": 0.0, "max_command_age": MAX_AGE,
                    "dynamics": False}),
                    "sim", env),
                "recorder": processes.start(node(hosts, "a", "contarm_bringup", "recorder_node", {
                    "output": str(bag), "topics": ["/tendon_command", "/actuator_state", "/events"]}),
                    "recorder", env),
                "narx": processes.start(node(hosts, "b", "contarm_model", "narx_node", {
                    "forward_model": str(forward), "config": ARM}), "narx", env),
                "planner": processes.start(node(hosts, "b", "contarm_planner", "planner_node", {
                    "config": ARM, "pace": "clock", "approach_time": 0.3, "settle_time": 0.3}), "planner", env),
            }
            started["sim"].wait_for_log("simulating")
            started["narx"].wait_for_log("serving", 60.0)
            started["planner"].wait_for_log("planning for", 60.0)
            # the arm side's witness must hear host b's commands before the cut: the recorder subscribes to
            # /tendon_command once it has discovered the planner's publisher across the link, which took 9 s
            # in one CI run (its bag then began after the cut, and no queued command could be seen arriving)
            started["recorder"].wait_for_log(r"recording /tendon_command", 60.0)
            pids = {name: p.pid for name, p in started.items()}
            first = track(processes, hosts, env, workspace, 150, "first")
            first.wait_for_log("goal accepted", 90.0)
            time.sleep(1.5)                    # tracking across the link
            cut_at = time.time()
            hosts.cut()
            time.sleep(5.0)                    # the first circle ends in here
            hosts.restore()
            restored_at = time.time()
            cut_short = result_of(first)
            time.sleep(1.0)
            second = result_of(track(processes, hosts, env, workspace, 100, "second"))
            running = {name: p.running and p.pid == pids[name] for name, p in started.items()}
            assert started["recorder"].stop() == 0
        finally:
            processes.stop_all()

    assert all(running.values()), running                  # nothing restarted, nothing died
    assert cut_short["points_sent"] == 150, cut_short["message"]
    assert second["success"] and second["points_sent"] == 100, second["message"]
    measured = np.isfinite(np.array(second["measured"], float)[:, 0])
    # ee_position flows back from the arm's host: the planner measures points again. How many is not
    # this test's figure: in clock pace the planner keeps a sample only if one stamped after its
    # command arrives before the next deadline, so points go unmeasured on a good link too (16-98 %
    # measured here, run to run: issue #17)
    print(f"second circle: {measured.mean():.0%} of the points with a measurement")
    assert measured.sum() >= 5, "the planner gets no measurements after the cut"

    commands, states, stale_events = [], [], []
    with AnyReader([bag]) as reader:
        for connection, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            if connection.topic == "/tendon_command":
                stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                commands.append((t_ns * 1e-9, stamp, np.array(msg.values)))
            elif connection.topic == "/actuator_state":
                states.append((t_ns * 1e-9, np.array(msg.effort)))
            elif connection.topic == "/events" and msg.kind == 20:   # ArmEvent.KIND_COMMAND_STALE
                stale_events.append(msg.values[0])
    # what the outage left queued reached host a after the restore, late
    stale = [(arrived, values) for arrived, stamp, values in commands if arrived - stamp > MAX_AGE]
    fresh_after = [(arrived, values) for arrived, stamp, values in commands
                   if arrived > restored_at + 0.5 and arrived - stamp < MAX_AGE / 2]
    print(f"{len(commands)} commands reached the arm, {len(stale)} of them more than {MAX_AGE * 1000:.0f} ms late "
          f"(the oldest {max((a - s for a, s, _ in commands), default=0) * 1000:.0f} ms); "
          f"{len(stale_events)} COMMAND_STALE events (ages {np.round(stale_events, 3).tolist()} s)")
    assert stale, "the cut left no queued commands: the test did not reproduce the outage"
    assert all(cut_at < arrived for arrived, _ in stale)
    # each of them the arm's callback got was dropped. How many reach the callback is DDS's business:
    # the arm's subscription keeps depth 1 (0 or 1 COMMAND_STALE events here, run to run)
    assert all(age > MAX_AGE for age in stale_events)
    # none was executed: no tension the arm applied equals a late command's (the circle's are distinct)
    for arrived, values in stale:
        assert not any(t >= arrived and np.allclose(effort, values, rtol=0, atol=1e-12) for t, effort in states)
    # fresh commands after the restore were executed
    executed = sum(any(t >= arrived and np.allclose(effort, values, rtol=0, atol=1e-12) for t, effort in states)
                   for arrived, values in fresh_after)
    assert fresh_after and executed >= 0.8 * len(fresh_after), (executed, len(fresh_after))
