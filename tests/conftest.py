"""Fixtures for topic-level tests: an isolated DDS domain per test session,
node processes that are always stopped (their logs printed when a test fails),
and a probe node in the test process."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from ros_harness import GraphProbe, ProcessGroup  # noqa: E402

TESTS_DIR = Path(__file__).parent
NODES_DIR = TESTS_DIR / "nodes"


def _session_domain_id() -> int:
    """A DDS domain of this session's own (Fast DDS allows 0..232): from the pid,
    unless CONTARM_TEST_DOMAIN_ID says otherwise."""
    if "CONTARM_TEST_DOMAIN_ID" in os.environ:
        return int(os.environ["CONTARM_TEST_DOMAIN_ID"])
    return 100 + os.getpid() % 100


@pytest.fixture(scope="session", autouse=True)
def ros_isolation(tmp_path_factory):
    """Every process of this session talks on its own domain, on this host only."""
    os.environ["ROS_DOMAIN_ID"] = str(_session_domain_id())
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_LOG_DIR"] = str(tmp_path_factory.mktemp("ros_log"))
    os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    os.environ["PYTHONUNBUFFERED"] = "1"
    yield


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
