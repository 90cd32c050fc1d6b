"""Fixtures for topic-level tests: a DDS domain of this session's own,
node processes that are always stopped (their logs printed when a test fails),
and a probe node in the test process."""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest
from contarm_common.domains import claim_domain

sys.path.insert(0, str(Path(__file__).parent))

from ros_harness import GraphProbe, ProcessGroup, run_tool  # noqa: E402

TESTS_DIR = Path(__file__).parent
NODES_DIR = TESTS_DIR / "nodes"


@pytest.fixture(scope="session", autouse=True)
def ros_isolation(tmp_path_factory):
    """Every process of this session talks on a domain claimed for it (held until the session
    ends, so a second test run on this host gets another), on this host only.
    CONTARM_TEST_DOMAIN_ID names one instead."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    claims = []
    if "CONTARM_TEST_DOMAIN_ID" in os.environ:
        os.environ["ROS_DOMAIN_ID"] = os.environ["CONTARM_TEST_DOMAIN_ID"]
    else:
        # a claim keeps out whoever claims too; a graph that does not (another project's) is seen
        # by listening: a domain with nodes on it is kept claimed, so as not to be tried again
        for _ in range(5):
            claims.append(claim_domain())
            if not foreign_nodes(claims[-1].domain_id):
                break
        os.environ["ROS_DOMAIN_ID"] = str(claims[-1].domain_id)
    os.environ["ROS_LOG_DIR"] = str(tmp_path_factory.mktemp("ros_log"))
    os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    os.environ["PYTHONUNBUFFERED"] = "1"
    yield
    for claim in claims:
        claim.release()


def foreign_nodes(domain_id: int, listen_s: float = 1.5) -> list[str]:
    """Names of the nodes already on `domain_id` (this host), listened for in a context of its own."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        node = rclpy.create_node("contarm_domain_check", context=context, start_parameter_services=False)
        deadline = time.monotonic() + listen_s
        names = []
        while time.monotonic() < deadline and not names:
            time.sleep(0.1)
            names = [n for n in node.get_node_names() if n != "contarm_domain_check"]
        node.destroy_node()
        return names
    finally:
        rclpy.shutdown(context=context)


@pytest.fixture(scope="session")
def rclpy_context(ros_isolation):
    import rclpy

    rclpy.init()
    yield
    rclpy.try_shutdown()


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    setattr(item, f"rep_{report.when}", report)


@pytest.fixture
def processes(request, tmp_path):
    """Start node processes; all are stopped after the test, logs shown on failure."""
    log_dir = tmp_path / "logs"
    log_dir.mkdir()
    group = ProcessGroup(log_dir)
    yield group
    group.stop_all()
    failed = any(getattr(request.node, f"rep_{when}", None) is not None
                 and getattr(request.node, f"rep_{when}").failed for when in ("setup", "call"))
    if failed and group.processes:
        print("\n===== logs of the node processes =====\n" + group.logs())


@pytest.fixture
def probe(rclpy_context, request):
    node = GraphProbe("probe_" + "".join(c if c.isalnum() else "_" for c in request.node.name)[:40])
    yield node
    node.close()


SMALL_ARM = "roboarm_1section"


@pytest.fixture(scope="session")
def small_dynamic_forward_model(tmp_path_factory):
    """A small forward model with output feedback (na = nb = 2, contarm's default simulation-error
    training) of the one-section arm's dynamic rod (datagen --dynamics), trained once per session:
    its free run rings as the rod does. The excitation reaches 5 Hz, past the rod's 4 Hz mode: with the
    default 0.5 Hz the mode is barely in the data, and the models of seeds 4-6 rang at 4.5-6.1 Hz (5.1-5.8
    once datagen stepped the actuator with the rod), with 5 Hz at 3.87-3.95. Returns the model directory."""
    base = tmp_path_factory.mktemp("small_dynamic_models")
    data = base / "data.npz"
    run_tool("contarm_sim", "datagen", "--config", SMALL_ARM, "--dynamics", "--samples", 1500, "--seed", 4,
             "--f-max", 5.0, "--out", data, "--quiet")
    run_tool("contarm_model", "train", "--data", data, "--direction", "forward", "--out", base / "forward",
             "--na", 2, "--nb", 2, "--hidden", 8, "--quiet")
    return base / "forward"


@pytest.fixture(scope="session")
def small_forward_model(tmp_path_factory):
    """A small forward model of the one-section arm, trained once per session:
    (model directory, its trained workspace points (N, 3) [m])."""
    import json

    import numpy as np

    base = tmp_path_factory.mktemp("small_models")
    data = base / "data.npz"
    run_tool("contarm_sim", "datagen", "--config", SMALL_ARM, "--samples", 2000, "--seed", 3, "--out", data,
             "--quiet")
    run_tool("contarm_model", "train", "--data", data, "--direction", "forward", "--out", base / "forward",
             "--na", 2, "--nb", 0, "--hidden", 16, "--epochs", 80, "--quiet")
    meta = json.loads((base / "forward" / "model.json").read_text())
    return base / "forward", np.asarray(meta["workspace_points"], float).reshape(-1, 3)
