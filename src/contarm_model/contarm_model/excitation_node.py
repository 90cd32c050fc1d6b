"""excitation_node: the paper's identification excitation as a tendon_command stream.

    ros2 run contarm_model excitation_node --ros-args -p config:=roboarm -p samples:=6000 -p seed:=1
    excitation_node --ros-args -p dt:=0.03 -p samples:=0        # until shut down

Publishes contarm_interfaces/TendonCommand (tension mode) every `dt` seconds
(every `period` seconds where that is set: a lockstep simulator faster than real time):
per section a sum-of-sines bending moment spread over the section's tendons
with the least total tension (contarm_sim's Excitation, the same as datagen),
always within the config's tension limits. After `samples` commands it sends
the pre-tension, logs 'excitation finished' and exits 0; on SIGINT/SIGTERM it
stops likewise. With the same config, dt, samples and seed it sends exactly
the commands `datagen` uses.
"""
from __future__ import annotations

import sys

import numpy as np
import rclpy
from contarm_common.ros.params import ParameterError, declare_validated
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from contarm_interfaces.msg import TendonCommand


class ExcitationNode(Node):
    def __init__(self) -> None:
        super().__init__("excitation")
        from contarm_common.arm import ConfigError, load_config
        from contarm_sim.actuation import Excitation, MomentDistributor

        p = declare_validated(self, {
            "config": ("roboarm", "arm configuration: a YAML path or a shipped name", None),
            "dt": (0.03, "sample time [s]", (0.001, 10.0)),
            "period": (0.0, "wall-clock time between commands [s] (0: dt). Only for a lockstep simulator, which "
                       "takes one sample per command: a shorter period sends the same commands sooner; the bag's "
                       "stamps are then `period` apart: read it with its dt (train --dt)",
                       lambda v: v == 0 or 0.001 <= v <= 10.0 or "must be 0 (dt) or 0.001-10 s"),
            "samples": (6000, "commands to send (0: until shut down)", (0, 10 ** 9)),
            "seed": (0, "seed of the excitation", (0, 2 ** 31 - 1)),
            "sines": (Excitation.n_sines, "sines per moment component", (1, 100)),
            "f_min": (Excitation.f_min, "lowest frequency [Hz]", (1e-4, 100.0)),
            "f_max": (0.5, "highest frequency [Hz]", (1e-4, 100.0)),
            "amplitude": (Excitation.amplitude, "peak moment, fraction of the largest reachable in every direction", (0.01, 1.0)),
            "start_delay": (0.0, "seconds to wait before the first command (after min_subscribers)", (0.0, 60.0)),
            "min_subscribers": (0, "first wait until tendon_command has this many matched subscriptions (e.g. 2: "
                                "the arm and a recorder), then start_delay more for their side of the match, so "
                                "that no command is lost", (0, 100)),
        })
        if p["f_min"] > p["f_max"]:
            raise ParameterError("parameter 'f_min' must not exceed 'f_max'")
        try:
            self.config = load_config(p["config"])
            self.distributor = MomentDistributor(self.config)
        except (ConfigError, ValueError) as error:
            raise ParameterError(f"parameter 'config': {error}") from None
        self.excitation = Excitation(p["sines"], p["f_min"], p["f_max"], p["amplitude"])
        self.dt, self.samples, self.seed = p["dt"], p["samples"], p["seed"]
        self.period = p["period"] or self.dt   # [s] between commands on the wall clock
        self.k = 0
        self.finished = False
        # the same commands as `datagen` with this seed and sample count; unlimited runs repeat a long one
        t = np.arange(self.samples or 100_000) * self.dt
        self.sequence = self.excitation.tensions(self.distributor, t, self.seed)
        self.pub = self.create_publisher(TendonCommand, "tendon_command",
                                         QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        self.delay_left = p["start_delay"]
        self.min_subscribers = p["min_subscribers"]
        self.timer = self.create_timer(self.period, self._tick)
        pace = "" if self.period == self.dt else f", sent every {self.period:g} s (lockstep)"
        self.get_logger().info(f"excitation of {self.config.name}: {self.samples or 'unlimited'} samples every "
                               f"{self.dt:g} s{pace}, seed {self.seed}")

    def tensions_at(self, k: int) -> np.ndarray:
        return self.sequence[k % len(self.sequence)]

    def send(self, values) -> None:
        msg = TendonCommand(mode=TendonCommand.MODE_TENSION, names=self.config.tendon_names,
                            values=[float(v) for v in values])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(msg)

    def _tick(self) -> None:
        if self.finished:
            return
        if self.k == 0 and self.pub.get_subscription_count() < self.min_subscribers:
            return  # reliable but volatile: a command sent before a subscriber matched would be lost to it
        if self.delay_left > 0:
            self.delay_left -= self.period
            return
        if self.samples and self.k >= self.samples:
            self.finish()
            return
        self.send(self.tensions_at(self.k))
        self.k += 1

    def finish(self) -> None:
        if not self.finished:
            self.finished = True
            if self.context.ok():  # after SIGINT the context may be down already
                self.send(np.full(self.config.n_tendons, self.config.actuation.pretension))
            self.get_logger().info(f"excitation finished after {self.k} samples")


def main(args=None) -> int:
    rclpy.init(args=args)
    try:
        node = ExcitationNode()
    except ParameterError as error:
        print(f"excitation_node: {error}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        while rclpy.ok() and not node.finished:
            rclpy.spin_once(node, timeout_sec=0.1)
        # let the last messages go out
        for _ in range(5):
            rclpy.spin_once(node, timeout_sec=0.02)
    except (KeyboardInterrupt, ExternalShutdownException):
        node.finish()
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
