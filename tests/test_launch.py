"""Every launch file of contarm_bringup under the real `ros2 launch`: topics flow, two namespaced graphs
run side by side on one domain, and a terminal's Ctrl-C (SIGINT to the whole process group) ends every
node with exit code 0.

ros2cli and launch are not on PyPI: `../shared/ros2-tools` holds them built unchanged from their
sources with an install script; with neither it nor a ROS 2 install these tests skip and say so.
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from ros_harness import reliable
from sensor_msgs.msg import JointState

pytestmark = pytest.mark.topic
ROOT = Path(__file__).resolve().parent.parent
# the tools beside the project (../shared/ros2-tools), or where CONTARM_ROS2_TOOLS points
TOOLS = Path(os.environ.get("CONTARM_ROS2_TOOLS", ROOT.parent / "shared" / "ros2-tools"))


@pytest.fixture(scope="session")
def ros2_env(tmp_path_factory) -> dict[str, str]:
    """The environment in which `ros2 launch` runs: a ROS install's, or ros2-tools installed for the session."""
    if shutil.which("ros2") and subprocess.run(["ros2", "launch", "--help"], capture_output=True).returncode == 0:
        return dict(os.environ)
    if not (TOOLS / "install.sh").is_file():
        pytest.skip(f"no `ros2 launch`: neither a ROS 2 install nor {TOOLS} (the upstream tools built from source; "
                    "CONTARM_ROS2_TOOLS names another place)")
    # where `make setup` installed them (install.sh does nothing if they are up to date there)
    prefix = ROOT / "build" / "ros2-tools"
    done = subprocess.run(["bash", str(TOOLS / "install.sh"), str(prefix)], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    printed = subprocess.run(["bash", "-c", f"source {prefix}/setup.bash >/dev/null && env -0"],
                             capture_output=True, timeout=60, check=True).stdout
    env = dict(line.split("=", 1) for line in printed.decode().split("\0") if "=" in line)
    env["ROS_LOG_DIR"] = os.environ.get("ROS_LOG_DIR", str(tmp_path_factory.mktemp("ros2_log")))
    return env


def launch(processes, env, launch_file: str, label: str, **arguments):
    command = ["ros2", "launch", "contarm_bringup", launch_file, *(f"{k}:={v}" for k, v in arguments.items())]
    return processes.start(command, label, env)


def ctrl_c(process, timeout: float = 30.0) -> str:
    """SIGINT to the launch's whole process group, as a terminal's Ctrl-C; its output once it exited."""
    os.killpg(process.pid, signal.SIGINT)
    assert process.wait(timeout) == 0, process.log()
    return process.log()


def every_node_exited_cleanly(log: str, executables) -> None:
    for executable in executables:
        assert re.search(rf"\[INFO\] \[{executable}-\d+\]: process has finished cleanly", log), \
            f"{executable} did not exit 0:\n{log[-4000:]}"
    assert "process has died" not in log, log[-4000:]
    assert "Failed to publish log message to rosout" not in log, log[-4000:]


@pytest.mark.untimed
def test_launch_files_show_their_arguments(ros2_env):
    for name in ("sim", "hardware", "vision", "record"):
        shown = subprocess.run(["ros2", "launch", "contarm_bringup", f"{name}.launch.py", "--show-args"],
                               env=ros2_env, capture_output=True, text=True, timeout=60)
        assert shown.returncode == 0, shown.stderr
        assert "'namespace'" in shown.stdout and "'params_file'" in shown.stdout, shown.stdout


@pytest.mark.untimed
def test_two_namespaced_simulations_side_by_side(processes, probe, ros2_env, small_forward_model):
    forward, _ = small_forward_model
    # nodes of earlier tests can linger in the domain's graph (a process killed without saying goodbye
    # stays until its DDS lease ends): what leaked is judged among the names that came with the launches
    before = set(probe.node.get_fully_qualified_node_names())
    graphs = {ns: launch(processes, ros2_env, "sim.launch.py", ns, namespace=ns, config="roboarm_1section",
                         forward_model=forward) for ns in ("arm1", "arm2")}
    seen = {ns: probe.collector(PointStamped, f"/{ns}/ee_position", reliable()) for ns in graphs}
    probe.spin_until(lambda: all(len(v) > 5 for v in seen.values()), 60.0, "ee_position from both graphs")
    probe.spin_until(lambda: {f"/{ns}/{n}" for ns in graphs for n in ("cosserat", "narx", "planner")}
                     <= set(probe.node.get_fully_qualified_node_names()), 30.0, "every node of both graphs")
    names = set(probe.node.get_fully_qualified_node_names()) - before
    assert "/cosserat" not in names, names   # nothing leaked out of the namespaces
    for ns, process in graphs.items():
        every_node_exited_cleanly(ctrl_c(process), ("cosserat_node", "narx_node", "planner_node"))


def test_hardware_vision_and_record_launch_files(processes, probe, ros2_env, small_forward_model, tmp_path):
    from contarm_vision.rig import default_rig

    forward, _ = small_forward_model
    calibration = tmp_path / "stereo.yaml"
    default_rig().to_yaml(calibration)
    emulator = processes.start_node("contarm_hw", "emulate", "--config", "roboarm_1section", "--ids", "1,2,3",
                                    label="emulate")
    port = emulator.wait_for_log(r"(/dev/\S+)").group(1)
    states = probe.collector(JointState, "/lab/actuator_state", reliable())
    hardware = launch(processes, ros2_env, "hardware.launch.py", "hardware", namespace="lab",
                      config="roboarm_1section", forward_model=forward, port=port, calibration=calibration)
    vision_diagnostics = probe.collector(DiagnosticArray, "/cams/diagnostics", reliable())
    vision = launch(processes, ros2_env, "vision.launch.py", "vision", namespace="cams", calibration=calibration)
    bag = tmp_path / "bag"
    record = launch(processes, ros2_env, "record.launch.py", "record", namespace="lab", output=bag)
    probe.spin_until(lambda: len(states) > 5, 60.0, "actuator_state from the hardware graph")
    probe.spin_until(lambda: vision_diagnostics, 30.0, "diagnostics from the vision graph")
    # every node of the hardware graph up (its services served) before Ctrl-C: in one clean-clone run
    # narx_node was still importing torch when it came (KeyboardInterrupt, exit -2)
    from contarm_interfaces.srv import ForwardKinematics, PlanPath

    for service, name in ((ForwardKinematics, "/lab/forward_kinematics"), (PlanPath, "/lab/plan_path")):
        probe.wait_for_service(probe.node.create_client(service, name), timeout=60.0)
    probe.spin_for(1.0)   # the recorder has discovered and recorded a while
    every_node_exited_cleanly(ctrl_c(record), ("recorder_node",))
    assert (bag / "metadata.yaml").is_file()
    every_node_exited_cleanly(ctrl_c(vision), ("stereo_node",))
    log = ctrl_c(hardware)
    every_node_exited_cleanly(log, ("roboarm_node", "stereo_node", "narx_node", "planner_node"))
    assert "home reached, torque off" in log
