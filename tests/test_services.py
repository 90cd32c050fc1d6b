"""contarm_interfaces services and actions across processes over Fast DDS."""
from __future__ import annotations

import pytest
from conftest import NODES_DIR
from contarm_interfaces.msg import TendonCommand
from contarm_interfaces.srv import ForwardKinematics
from ros_harness import reliable

pytestmark = [pytest.mark.topic, pytest.mark.untimed]


@pytest.fixture
def echo(processes):
    node = processes.start_script(NODES_DIR / "echo_node.py", label="echo")
    node.wait_for_log("echo ready")
    return node


def test_forward_kinematics_service_across_processes(echo, probe):
    client = probe.node.create_client(ForwardKinematics, "forward_kinematics")
    probe.wait_for_service(client)
    request = ForwardKinematics.Request(evaluation=ForwardKinematics.Request.EVALUATE_SEQUENCE)
    request.inputs = [TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, values=[500.0 + k] * 6)
                      for k in range(50)]
    response = probe.call(client, request)
    assert response.success, response.message
    assert len(response.positions) == 50
    assert [p.x for p in response.positions] == [6 * (500.0 + k) for k in range(50)]
    assert {p.y for p in response.positions} == {6.0}
    assert {p.z for p in response.positions} == {float(TendonCommand.MODE_SERVO_POSITION)}
    assert response.sample_time == pytest.approx(0.03)

    empty = probe.call(client, ForwardKinematics.Request())
    assert not empty.success and "no inputs" in empty.message


def test_tendon_commands_round_trip_across_processes(echo, probe):
    pub = probe.node.create_publisher(TendonCommand, "ping", reliable())
    received = probe.collector(TendonCommand, "pong", reliable())
    probe.wait_for_subscribers(pub)
    probe.wait_for_publishers("/pong")
    for i in range(100):
        pub.publish(TendonCommand(values=[float(i)] * 6))
    probe.spin_until(lambda: len(received) == 100, 20, "100 echoed commands")
    assert [m.values[0] for m in received] == [float(i) for i in range(100)]
