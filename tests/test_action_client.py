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
PAUSE = 0.3   # [s] between sending a goal request and rclpy recording it


class PausedHandle:
    """The client's rcl handle with a pause after a goal request is sent, before rclpy records its
    sequence number: what the GIL's switch to the executor's thread does there on a loaded machine
    (5 ms at a time), made long enough to happen every time."""

    def __init__(self, handle) -> None:
        self._handle = handle
        self.pause = 0.0

    def send_goal_request(self, request):
        sequence = self._handle.send_goal_request(request)
        time.sleep(self.pause)
        return sequence

    def __getattr__(self, name):
        return getattr(self._handle, name)


def answered_after_a_pause(client_type, name: str) -> tuple[bool, bool]:
    """(the handshake goal answered, the goal sent with the pause answered within 1.5 s)."""
    server_node = rclpy.create_node(f"{name}_server")
    client_node = rclpy.create_node(f"{name}_client")
    ActionServer(server_node, TrackPath, f"{name}_track_path", execute_callback=lambda handle: TrackPath.Result(),
                 goal_callback=lambda goal: GoalResponse.REJECT)   # answered at once, nothing executed
    client = client_type(client_node, TrackPath, f"{name}_track_path")
    handle = PausedHandle(client._client_handle)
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
        handle.pause = PAUSE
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
    assert handshake and not answered, "rclpy's ActionClient kept it: the race this guards against is gone"
    handshake, answered = answered_after_a_pause(ThreadSafeActionClient, "safe")
    assert handshake and answered
