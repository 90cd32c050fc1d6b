"""contarm_common.ros.node_main.run_node: a node's cleanup runs to its end however many SIGINTs and
SIGTERMs follow the first (`ros2 launch` on Ctrl-C may deliver two), and the process exits 0. A race:
with the handlers ignored only in run_node's except clause this failed 1 run in 3 here (a signal while the
first unwound the spin), none in 6 since the handler ignores them itself."""
import signal
import subprocess
import sys
import time

CHILD = """
import sys, time
from contarm_common.ros.node_main import run_node
from rclpy.node import Node

class Slow(Node):
    def __init__(self):
        super().__init__("slow_cleanup", use_global_arguments=False)
        self.spinning = self.create_timer(0.01, self.ready)

    def ready(self):   # once spinning: a signal before run_node holds the node would leave nothing to clean up
        self.spinning.cancel()
        print("ready", flush=True)

    def destroy_node(self):
        print("cleaning", flush=True)
        time.sleep(0.6)          # a servo going home before torque off
        print("cleaned", flush=True)
        super().destroy_node()

sys.exit(run_node(Slow, "slow"))
"""


def test_signals_after_the_first_do_not_interrupt_the_cleanup():
    child = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        # the first, then one every 0.2 ms for 0.3 s: some land while the first unwinds, the rest in the cleanup
        child.send_signal(signal.SIGINT)
        end = time.monotonic() + 0.3
        while time.monotonic() < end and child.poll() is None:
            child.send_signal(signal.SIGINT)
            time.sleep(0.0002)
        out, err = child.communicate(timeout=20)
    finally:
        child.kill()
    assert child.returncode == 0, err
    assert "cleaning" in out and "cleaned" in out, (out, err)
    assert "Traceback" not in err, err
