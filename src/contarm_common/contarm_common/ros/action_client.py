"""An rclpy ActionClient safe to call from one thread while an executor spins it in another.

rclpy 7.1 (Jazzy) sends a goal, cancel or result request and only then records its sequence number;
a response that the executor's thread takes in between is dropped ("Ignoring unexpected goal response.
There may be more than one action server ...") and the request's future never completes
(ros2/rclpy#1123; fixed upstream by a lock, rclpy#1308 / #1519, not in the Jazzy wheels pinned here).
Seen in CI: `report`'s obstacle goal, answered by planner_node in 1.7 s, "no answer within 60 s".
`ThreadSafeActionClient` holds one lock while a request is sent and recorded and while responses
are taken, so a response is taken only once its request is on record.
"""
from __future__ import annotations

import threading

from rclpy.action import ActionClient


class ThreadSafeActionClient(ActionClient):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._request_lock = threading.RLock()

    def send_goal_async(self, goal, feedback_callback=None, goal_uuid=None):
        with self._request_lock:
            return super().send_goal_async(goal, feedback_callback=feedback_callback, goal_uuid=goal_uuid)

    def _cancel_goal_async(self, goal_handle):
        with self._request_lock:
            return super()._cancel_goal_async(goal_handle)

    def _get_result_async(self, goal_handle):
        with self._request_lock:
            return super()._get_result_async(goal_handle)

    def take_data(self):
        with self._request_lock:
            return super().take_data()
