"""A helper node of an owner node's, spun by a single-threaded executor of its own in a thread of its own.

Work that must not wait behind the owner's callbacks goes on it: rclpy runs one callback at a time
per executor thread and takes the ready timers before the ready subscriptions, so a callback there
is held up by whatever the owner's executor runs (planner_node's `ee_position` listener; cosserat_node's
clock, whose samples would otherwise hold its command subscription back). The helper node takes no
global arguments (a launch file's `__node:=` would otherwise rename it too) and lives in the owner's
namespace and context; give it the owner's resolved topic names.
"""
from __future__ import annotations

import threading

import rclpy

from contarm_common.realtime import request_fifo_priority


class HelperNodeThread:
    """`node`: `<owner's name>_<suffix>`; add its timers or subscriptions, then `start()`; `close()`
    before the owner is destroyed. `priority`: SCHED_FIFO of the thread where permitted (0: normal
    scheduling; the thread logs which it got); `label` names the thread's work in its log lines."""

    def __init__(self, owner, suffix: str, label: str, priority: int = 0,
                 start_parameter_services: bool = True) -> None:
        from rclpy.executors import SingleThreadedExecutor

        self.label, self.priority = label, priority
        self.node = rclpy.create_node(f"{owner.get_name()}_{suffix}", namespace=owner.get_namespace(),
                                      use_global_arguments=False, context=owner.context,
                                      start_parameter_services=start_parameter_services)
        self.executor = SingleThreadedExecutor(context=owner.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, name=suffix, daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException, ShutdownException

        realtime, scheduling = request_fifo_priority(self.priority, inherited=False)
        log = self.node.get_logger()
        (log.warning if self.priority and not realtime else log.info)(f"{self.label}: {scheduling}")
        while not self._stop.is_set() and self.node.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except (ShutdownException, ExternalShutdownException):
                return   # the process's shutdown
            except Exception as error:  # noqa: BLE001 (one failed callback must not end the thread's work)
                self.node.get_logger().error(f"{self.label} callback failed: {error!r}")

    def close(self) -> None:
        """Stop the thread and wait for it before the executor and the node go: a node destroyed under a
        thread still waiting on it aborted the process on Ctrl-C ("terminate called without an active
        exception", exit -6), once in a launch test."""
        self._stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
