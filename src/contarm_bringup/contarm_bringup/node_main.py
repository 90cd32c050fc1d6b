"""The main() every contarm node shares: start, spin, stop cleanly.

A node whose construction fails with one of `startup_errors` (a bad parameter,
a missing file) prints one line `<name>: <reason>` and exits 2, without a
traceback; SIGINT/SIGTERM end the spin and the node is destroyed before
rclpy shuts down. `threads` > 1 spins a MultiThreadedExecutor (a node whose
callbacks wait on service responses, e.g. an action server, needs one).
"""
from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

from contarm_bringup.params import ParameterError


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


def run_node(factory: Callable[[], Node], name: str, args=None,
             startup_errors: tuple[type[BaseException], ...] = (ParameterError,), threads: int = 1) -> int:
    rclpy.init(args=args)
    try:
        node = factory()
    except startup_errors as error:
        print(f"{name}: {error}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        if threads > 1:
            executor = MultiThreadedExecutor(num_threads=threads)
            executor.add_node(node)
            executor.spin()
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        node.get_logger().info("shutting down")
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
