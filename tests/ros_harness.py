"""Topic-level test harness: real node processes over real DDS.

ros2 launch / launch_testing are not installable here, so tests start the
installed node executables as processes themselves (`NodeProcess`), and talk
to them from an rclpy node in the test process (`GraphProbe`). Every wait has
a timeout and polls a condition; nothing sleeps a fixed time.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import rclpy
from contarm_bringup.graph import GraphTimeout as HarnessTimeout  # noqa: F401
from contarm_bringup.graph import NodeProcess, ProcessGroup, ros_args  # noqa: F401
from contarm_common.executables import find_executable  # noqa: F401 (part of the harness API)
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy


def run_tool(package: str, name: str, *args, timeout: float = 600.0) -> subprocess.CompletedProcess:
    """Run an installed command-line tool to completion; fail the test with the end of its output.

    Past `timeout`, or when the test is interrupted (pytest-timeout), the tool first gets SIGTERM,
    so that it stops what it started itself (`report` stops its graph's nodes, which run in
    sessions of their own), then its process group SIGKILL."""
    command = [str(find_executable(package, name)), *map(str, args)]
    with subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          start_new_session=True) as process:
        try:
            stdout, stderr = process.communicate(timeout=timeout)
        except BaseException as error:
            stdout, stderr = _stop_tool(process)
            if isinstance(error, subprocess.TimeoutExpired):
                raise HarnessTimeout(f"{name} still running after {timeout} s; its output ends:\n"
                                     f"{stdout[-3000:]}\n{stderr[-3000:]}") from None
            raise
    result = subprocess.CompletedProcess(command, process.returncode, stdout, stderr)
    # a tool's progress goes to stdout and its errors to stderr: the end of both
    assert result.returncode == 0, f"{name} exited with {result.returncode}:\n{stdout[-3000:]}\n{stderr[-3000:]}"
    return result


def _stop_tool(process: subprocess.Popen, grace: float = 30.0) -> tuple[str, str]:
    for sig, wait in ((signal.SIGTERM, grace), (signal.SIGKILL, grace)):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, sig)
        try:
            stdout, stderr = process.communicate(timeout=wait)
            return stdout or "", stderr or ""
        except subprocess.TimeoutExpired:
            continue
    return "", "(its output could not be read: a process outside its group holds the pipe)"


class GraphProbe:
    """An rclpy node in the test process, with waits that spin until a condition holds."""

    def __init__(self, name: str = "test_probe") -> None:
        self.node: Node = rclpy.create_node(name)
        self.subscriptions: dict[str, object] = {}
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.01, max(0.0, end - time.monotonic())))

    def spin_until(self, condition: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise HarnessTimeout(f"timed out after {timeout} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.01)

    def wait_for_subscribers(self, publisher, count: int = 1, timeout: float = 20.0) -> None:
        self.spin_until(lambda: publisher.get_subscription_count() >= count, timeout,
                        f"{count} subscriber(s) on {publisher.topic_name}")

    def publish_until(self, publisher, message, condition: Callable[[], bool], timeout: float, what: str,
                      every: float = 0.1) -> int:
        """Publish `message` every `every` s until condition() holds (its answer seen); the number sent.
        Our writer matching a node's reader (wait_for_subscribers) does not mean that reader has matched
        our writer yet: until it has, a volatile reader drops what we send (seen in CI: a single message
        lost, and 0.75 s of a 200 Hz stream). For a first message whose answer the test then judges."""
        deadline, sent = time.monotonic() + timeout, 0
        while not condition():
            if time.monotonic() > deadline:
                raise HarnessTimeout(f"timed out after {timeout} s ({sent} sent) waiting for {what}")
            publisher.publish(message)
            sent += 1
            self.spin_for(every)
        return sent

    def wait_for_publishers(self, topic: str, count: int = 1, timeout: float = 20.0) -> None:
        self.spin_until(lambda: self.node.count_publishers(topic) >= count, timeout,
                        f"{count} publisher(s) on {topic}")

    def wait_for_service(self, client, timeout: float = 20.0) -> None:
        self.spin_until(client.service_is_ready, timeout, f"service {client.srv_name}")

    def call(self, client, request, timeout: float = 20.0, resend_after: float = 5.0):
        """Call a service and wait for the answer. The request is sent again after
        `resend_after` s without one: rmw_fastrtps drops a response when the server has not
        matched the client's response reader yet (seen on a loaded machine as 'failed to send
        response (timeout)'), and our services are idempotent."""
        deadline = time.monotonic() + timeout
        while True:
            future = client.call_async(request)
            wait = min(resend_after, deadline - time.monotonic())
            try:
                self.spin_until(future.done, max(wait, 0.0), f"a response from {client.srv_name}")
                return future.result()
            except HarnessTimeout:
                client.remove_pending_request(future)
                if time.monotonic() >= deadline:
                    raise HarnessTimeout(f"no response from {client.srv_name} within {timeout} s") from None

    def collector(self, msg_type, topic: str, qos: QoSProfile | int = 100) -> list:
        """Subscribe and return the list the messages are appended to."""
        received: list = []
        self.subscriptions[topic] = self.node.create_subscription(msg_type, topic, received.append, qos)
        return received

    def wait_for_matched_publishers(self, topic: str, count: int = 1, timeout: float = 20.0) -> None:
        """Until `count` publishers are matched with our subscription on `topic` (made by collector)."""
        subscription = self.subscriptions[topic]
        self.spin_until(lambda: subscription.get_publisher_count() >= count, timeout,
                        f"{count} matched publisher(s) on {topic}")


def fifo_permitted(priority: int = 50) -> bool:
    """Whether a process started from here may use SCHED_FIFO at `priority`, as the kernel answers a
    child that asks (root in a container may lack CAP_SYS_NICE; a user may have an RLIMIT_RTPRIO)."""
    ask = f"import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({priority}))"
    return subprocess.run([sys.executable, "-c", ask], capture_output=True).returncode == 0


SCHED_FIFO = 1   # the policy's number in /proc/<pid>/task/<tid>/stat (linux/sched.h)


def fifo_threads(pid: int) -> list[int]:
    """The rt_priority of each of process `pid`'s threads that runs under SCHED_FIFO, as the kernel
    shows it in /proc/<pid>/task/<tid>/stat (proc(5): fields 40 rt_priority and 41 policy, counted
    after the parenthesised command name, which may hold spaces)."""
    priorities = []
    for stat in Path(f"/proc/{pid}/task").glob("*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue   # a thread that ended meanwhile
        # fields[0] is field 3 (state): field n is fields[n - 3]
        if int(fields[41 - 3]) & 0xFF == SCHED_FIFO:
            priorities.append(int(fields[40 - 3]))
    return sorted(priorities)


def reliable(depth: int = 1000) -> QoSProfile:
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


def action_handshake(probe: GraphProbe, client, refused_goal, timeout: float = 60.0) -> None:
    """Until a goal round trip works with an action server: sends `refused_goal` (one the server
    refuses at once, so nothing runs) until its goal response arrives, then waits for its result.
    rmw_fastrtps drops a response while the server has not matched the client's response reader
    ("failed to send response (timeout)"): an action client's first real goal would hang."""
    deadline = time.monotonic() + timeout
    probe.spin_until(client.server_is_ready, timeout, "the action server")
    while True:
        sent = client.send_goal_async(refused_goal)
        try:
            probe.spin_until(sent.done, min(3.0, max(0.0, deadline - time.monotonic())), "a goal response")
            break
        except HarnessTimeout:
            if time.monotonic() >= deadline:
                raise HarnessTimeout(f"no goal response from the action server within {timeout} s") from None
    handle = sent.result()
    if handle.accepted:   # it ends at once; its result response may be dropped the same way: do not hang on it
        result = handle.get_result_async()
        with contextlib.suppress(HarnessTimeout):
            probe.spin_until(result.done, 5.0, "the refused goal's result")
