"""The main() every contarm node shares: start, spin, stop cleanly.

A node whose construction fails with one of `startup_errors` (a bad parameter,
a missing file) prints one line `<name>: <reason>` and exits 2, without a
traceback; SIGINT/SIGTERM end the spin and the node is destroyed before
rclpy shuts down, and the process exits 0. `threads` > 1 spins a
MultiThreadedExecutor (a node whose callbacks wait on service responses, e.g.
an action server, needs one).

Signals: rclpy's own handler would shut the context down on the first SIGINT,
before the node's last words ("shutting down", roboarm_node's "going home") reach
/rosout ("Failed to publish log message to rosout: publisher's context is
invalid"). So rclpy installs none here: SIGINT and SIGTERM raise
KeyboardInterrupt in the spin, the node logs and is destroyed on a live
context, then rclpy shuts down. Further SIGINT/SIGTERM during that cleanup are
ignored: under `ros2 launch` a terminal's Ctrl-C reaches a node twice (from the
terminal and from launch), and the second one must not cut the cleanup short
(it did, with exit code -2).
"""
from __future__ import annotations

import signal
import sys
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from contarm_common.ros.params import ParameterError


def log_at_severity(logger, severity: int, message: str) -> None:
    """Log at an ArmEvent severity (0 ok, 1 warn, 2 error). rclpy refuses one call site
    logging at two severities ("Logger severity cannot be changed between calls"), so each
    severity has its own call."""
    if severity <= 0:
        logger.info(message)
    elif severity == 1:
        logger.warning(message)
    else:
        logger.error(message)


def _interrupt(signum, frame) -> None:
    # ignored from the first one on, before anything unwinds: `ros2 launch` on Ctrl-C may deliver a second
    # SIGINT (the group's and its own) while the first unwinds, and one that landed before the except
    # clause below ignored them interrupted the cleanup (roboarm_node exited -2 in a CI launch test)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    raise KeyboardInterrupt(signal.Signals(signum).name)


def run_node(factory: Callable[[], Node], name: str, args=None,
             startup_errors: tuple[type[BaseException], ...] = (ParameterError,), threads: int = 1) -> int:
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)
    node = None
    try:
        try:
            node = factory()
        except startup_errors as error:
            print(f"{name}: {error}", file=sys.stderr)
            return 2
        executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok():
            # back in Python at least every 0.1 s, so that the signal handlers above run even in a
            # node with nothing to wake its wait set (no timer: narx_node, planner_node)
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)   # the cleanup below runs to its end
        if node is not None:
            node.get_logger().info("shutting down")
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
