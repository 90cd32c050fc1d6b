"""contarm_common.ros.action_client: a goal sent from one thread while an executor spins the client in
another is answered, where rclpy's own ActionClient (Jazzy) can drop the answer (ros2/rclpy#1123)."""
from __future__ import annotations

import threading
import time

import pytest
import rclpy
from contarm_common.ros.action_client import ThreadSafeActionClient
from rclpy.action import ActionClient, ActionServer, GoalResponse
from rclpy.executors import SingleThreadedExecutor

from contarm_interfaces.action import TrackPath

pytestmark = pytest.mark.topic
PAUSE = 0.3   # [s] after the server decided a goal, before rclpy records its request (PausedHandle)


class PausedHandle:
    """The client's rcl handle with a pause after a goal request is sent, before rclpy records its
    sequence number: what the GIL's switch to the executor's thread does there on a loaded machine
    (5 ms at a time), made long enough to happen every time: until the server has decided the goal
    (`decided`, set by its goal callback; at most 10 s on a loaded machine) and PAUSE more for its
    answer to reach the client's executor (a fixed pause alone was once shorter than a loaded CI
    machine's server took to answer, and rclpy then recorded the goal in time)."""

    def __init__(self, handle, decided: threading.Event) -> None:
        self._handle = handle
        self._decided = decided
        self.pause = False

    def send_goal_request(self, request):
        sequence = self._handle.send_goal_request(request)
        if self.pause:
            self._decided.wait(10.0)
            time.sleep(PAUSE)
        return sequence

    def __getattr__(self, name):
        return getattr(self._handle, name)


def answered_after_a_pause(client_type, name: str) -> tuple[bool, bool]:
    """(the handshake goal answered, the goal sent with the pause answered within 1.5 s)."""
    server_node = rclpy.create_node(f"{name}_server")
    client_node = rclpy.create_node(f"{name}_client")
    decided = threading.Event()

    def reject(goal):   # answered at once, nothing executed
        decided.set()
        return GoalResponse.REJECT

    ActionServer(server_node, TrackPath, f"{name}_track_path", execute_callback=lambda handle: TrackPath.Result(),
                 goal_callback=reject)
    client = client_type(client_node, TrackPath, f"{name}_track_path")
    handle = PausedHandle(client._client_handle, decided)
    client._client_handle = handle
    executor = SingleThreadedExecutor()
    executor.add_node(server_node)
    executor.add_node(client_node)
    spinning = threading.Thread(target=executor.spin, daemon=True)
    spinning.start()
    try:
        assert client.wait_for_server(timeout_sec=20.0)
        # rmw_fastrtps drops responses until the server has matched the client's response reader:
        # goals without the pause until one is answered, so that only the race is left
        handshake = False
        for _ in range(10):
            future = client.send_goal_async(TrackPath.Goal())
            deadline = time.monotonic() + 2.0
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.01)
            if future.done():
                handshake = True
                break
        decided.clear()
        handle.pause = True
        future = client.send_goal_async(TrackPath.Goal())
        deadline = time.monotonic() + 1.5   # answered in milliseconds when it is not dropped
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        return handshake, future.done() and future.result().accepted is False
    finally:
        executor.shutdown()
        spinning.join(5.0)
        client_node.destroy_node()
        server_node.destroy_node()


def test_a_goal_answered_while_it_is_recorded_is_dropped_by_rclpy_and_kept_by_ours(rclpy_context):
    handshake, answered = answered_after_a_pause(ActionClient, "plain")
    assert handshake, "no goal of rclpy's ActionClient was answered before the pause"
    assert not answered, "rclpy's ActionClient kept it: the race this guards against is gone"
    handshake, answered = answered_after_a_pause(ThreadSafeActionClient, "safe")
    assert handshake, "no goal of ours was answered before the pause"
    assert answered
