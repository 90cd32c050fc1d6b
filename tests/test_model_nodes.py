"""narx_node and excitation_node at the topic level, with small models trained in the test."""
from __future__ import annotations

import time

import numpy as np
import pytest
from contarm_common.arm import load_config
from contarm_model.data import load_npz
from contarm_model.inverse import InverseKinematics as Ik
from contarm_model.modelio import load_model
from contarm_sim.actuation import Excitation, MomentDistributor
from geometry_msgs.msg import Point, PointStamped
from ros_harness import reliable, run_tool

from contarm_interfaces.msg import TendonCommand
from contarm_interfaces.srv import ForwardKinematics, InverseKinematics

pytestmark = pytest.mark.topic
CONFIG = "roboarm_1section"


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    base = tmp_path_factory.mktemp("models")
    data = base / "data.npz"
    run_tool("contarm_sim", "datagen", "--config", CONFIG, "--samples", 1500, "--seed", 2, "--out", data, "--quiet")
    for direction in ("forward", "inverse"):
        run_tool("contarm_model", "train", "--data", data, "--direction", direction, "--out", base / direction,
            "--na", 2, "--nb", 0, "--hidden", 12, "--epochs", 60, "--quiet")
    return base / "forward", base / "inverse", data


@pytest.fixture(scope="module")
def play_model(models):
    """A forward model with output feedback and the inputs' dead band and play operators (a servo's margin
    and backlash)."""
    _, _, data = models
    out = data.parent / "forward_play"
    run_tool("contarm_model", "train", "--data", data, "--direction", "forward", "--out", out, "--na", 2, "--nb", 2,
             "--hidden", 6, "--epochs", 30, "--simulation-epochs", 5, "--input-play", 0.05,
             "--input-dead-band", 0.02, "--quiet")
    return out


@pytest.fixture
def narx(processes, probe, models):
    forward, inverse, _ = models
    node = processes.start_node("contarm_model", "narx_node", label="narx",
                                params={"forward_model": str(forward), "inverse_model": str(inverse),
                                        "config": CONFIG})
    node.wait_for_log("serving")
    fk = probe.node.create_client(ForwardKinematics, "forward_kinematics")
    ik = probe.node.create_client(InverseKinematics, "inverse_kinematics")
    probe.wait_for_service(fk)
    probe.wait_for_service(ik)
    return node, fk, ik


def commands(rows):
    return [TendonCommand(mode=TendonCommand.MODE_TENSION, values=[float(v) for v in r]) for r in rows]


@pytest.mark.untimed
def test_forward_kinematics_single_and_sequence(narx, probe, models):
    node, fk, _ = narx
    forward, _, data_path = models
    model, meta = load_model(forward)
    config = load_config(CONFIG)
    helper = Ik(model, np.full(3, 0.05), np.full(3, 4.0), np.asarray(meta["workspace_points"]))
    rest = np.full(3, config.actuation.pretension)
    data = load_npz(data_path)
    sequence = data.u[100:160]

    response = probe.call(fk, ForwardKinematics.Request(evaluation=ForwardKinematics.Request.EVALUATE_SEQUENCE,
                                                        inputs=commands(sequence)))
    assert response.success, response.message
    got = np.array([[p.x, p.y, p.z] for p in response.positions])
    assert np.allclose(got, helper.sequence(sequence, rest), atol=1e-12)
    assert response.sample_time == pytest.approx(0.03)
    # the model follows the simulator (trained on it): within a few mm over this stretch
    assert np.max(np.abs(got[5:] - data.y[101:161][5:])) < 0.02

    single = probe.call(fk, ForwardKinematics.Request(evaluation=ForwardKinematics.Request.EVALUATE_STEADY_STATE,
                                                      inputs=commands([[1.0, 0.05, 0.05]])))
    assert single.success and len(single.positions) == 1
    assert np.allclose([single.positions[0].x, single.positions[0].y, single.positions[0].z],
                       helper.steady_state(np.array([1.0, 0.05, 0.05]))[0], atol=1e-12)


@pytest.mark.untimed
def test_inverse_kinematics_matches_targets(narx, probe, models):
    node, fk, ik = narx
    _, _, data_path = models
    data = load_npz(data_path)
    targets = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in data.y[300:306]]
    response = probe.call(ik, InverseKinematics.Request(targets=targets, refine=True, tolerance=0.0005), timeout=60)
    assert response.success, response.message
    assert len(response.commands) == 6 and len(response.predicted_errors) == 6
    values = np.array([c.values for c in response.commands])
    assert values.min() >= 0.05 - 1e-9 and values.max() <= 4.0 + 1e-9
    assert max(response.predicted_errors) < 0.002
    # the tensions reach the targets in the forward model (steady state)
    check = probe.call(fk, ForwardKinematics.Request(evaluation=ForwardKinematics.Request.EVALUATE_STEADY_STATE,
                                                     inputs=list(response.commands)))
    reached = np.array([[p.x, p.y, p.z] for p in check.positions])
    assert np.allclose(np.linalg.norm(reached - data.y[300:306], axis=1), response.predicted_errors, atol=1e-9)


@pytest.mark.untimed
def test_inverse_kinematics_with_a_moment_space_inverse(processes, probe, models, tmp_path):
    """An inverse trained with --output-space moments, served by narx_node: its own answers
    (refine false) are least-tension distributions, the refined ones reach the targets."""
    forward, _, data_path = models
    inverse = tmp_path / "inverse_moments"
    run_tool("contarm_model", "train", "--data", data_path, "--direction", "inverse", "--output-space", "moments",
             "--out", inverse, "--na", 2, "--nb", 0, "--hidden", 12, "--epochs", 60, "--quiet")
    processes.start_node("contarm_model", "narx_node", label="narx_moments",
                         params={"forward_model": str(forward), "inverse_model": str(inverse),
                                 "config": CONFIG}).wait_for_log("serving")
    ik = probe.node.create_client(InverseKinematics, "inverse_kinematics")
    probe.wait_for_service(ik)
    data = load_npz(data_path)
    targets = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in data.y[300:306]]
    learned = probe.call(ik, InverseKinematics.Request(targets=targets, refine=False), timeout=60)
    assert learned.success, learned.message
    values = np.array([c.values for c in learned.commands])
    assert np.allclose(values.min(axis=1), 0.05) and values.max() <= 4.0 + 1e-9  # the slackest at pretension
    refined = probe.call(ik, InverseKinematics.Request(targets=targets, refine=True, tolerance=0.0005), timeout=60)
    assert refined.success and max(refined.predicted_errors) < 0.002, refined.message


BAD_REQUESTS = [
    ("fk", ForwardKinematics.Request(), "no inputs"),
    ("fk", ForwardKinematics.Request(inputs=[TendonCommand(values=[1.0, 1.0])]), "expected 3 values"),
    ("fk", ForwardKinematics.Request(inputs=[TendonCommand(values=[1.0, 1.0, float("nan")])]), "not finite"),
    ("fk", ForwardKinematics.Request(inputs=[TendonCommand(values=[1.0, 1.0, 9.0])]), "outside"),
    ("fk", ForwardKinematics.Request(inputs=[TendonCommand(mode=1, values=[500.0] * 3)]), "mode"),
    ("ik", InverseKinematics.Request(), "no targets"),
    ("ik", InverseKinematics.Request(targets=[Point(x=float("nan"))]), "not finite"),
    ("ik", InverseKinematics.Request(targets=[Point(x=2.0, y=0.0, z=0.0)]), "from the trained workspace"),
]


@pytest.mark.untimed
def test_bad_requests_are_refused_and_the_node_keeps_serving(narx, probe):
    """Each bad request in turn on one node: refused with its reason, a good one answered after it."""
    node, fk, ik = narx
    for service, request_, reason in BAD_REQUESTS:
        client = fk if service == "fk" else ik
        response = probe.call(client, request_)
        assert not response.success and reason in response.message, (reason, response.message)
        ok = probe.call(fk, ForwardKinematics.Request(inputs=commands([[0.05, 0.05, 0.05]])))
        assert ok.success and node.running, reason


@pytest.mark.untimed
def test_estimate_follows_the_command_stream(narx, probe, models):
    node, fk, _ = narx
    _, _, data_path = models
    data = load_npz(data_path)
    estimates = probe.collector(PointStamped, "ee_position_estimate", reliable())
    pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
    probe.wait_for_subscribers(pub)
    probe.wait_for_matched_publishers("ee_position_estimate")
    stream = data.u[200:240]
    for msg in commands(stream):  # a command stream at about 100 Hz
        pub.publish(msg)
        probe.spin_for(0.01)
    probe.spin_until(lambda: len(estimates) == len(stream), 20, "an estimate per command")
    got = np.array([[e.point.x, e.point.y, e.point.z] for e in estimates])
    expected = probe.call(fk, ForwardKinematics.Request(inputs=commands(stream)))
    # the stream estimate k is the sequence prediction one sample later (the command acts next sample)
    sequence = np.array([[p.x, p.y, p.z] for p in expected.positions])
    assert np.allclose(got[:-1], sequence[1:], atol=1e-12)


@pytest.mark.untimed
def test_the_estimate_carries_the_input_operators_state_through_the_stream(processes, probe, models, play_model):
    """With a dead band and a play operator on its inputs the running estimate keeps the operators' state
    past its lag window: the estimates are one free run of the model over the whole stream from the node's
    rest (the operators run over every command since), also after the reversals that a window started
    afresh would read differently."""
    _, _, data_path = models
    model, meta = load_model(play_model)
    assert model.spec.input_play == 0.05 and model.spec.input_dead_band == 0.02 and model.spec.nb == 2
    node = processes.start_node("contarm_model", "narx_node", label="narx_play",
                                params={"forward_model": str(play_model), "config": CONFIG})
    node.wait_for_log("serving")
    estimates = probe.collector(PointStamped, "ee_position_estimate", reliable())
    pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
    probe.wait_for_subscribers(pub)
    probe.wait_for_matched_publishers("ee_position_estimate")
    stream = load_npz(data_path).u[300:360]
    reversals = int(np.sum(np.diff(np.sign(np.diff(stream, axis=0)), axis=0) != 0))
    assert reversals > 5, reversals
    config = load_config(CONFIG)
    rest = np.full(3, config.actuation.pretension)
    # the rest command until the node answers: its reader drops what comes before it has matched our
    # writer (ros_harness.publish_until); those it took are rows of the free run below, at rest
    probe.publish_until(pub, commands([rest])[0], lambda: len(estimates) > 0, 20, "an estimate of the rest")
    probe.spin_for(0.5)
    held = len(estimates)
    for msg in commands(stream):
        pub.publish(msg)
        probe.spin_for(0.01)
    probe.spin_until(lambda: len(estimates) == held + len(stream), 20, "an estimate per command")
    got = np.array([[e.point.x, e.point.y, e.point.z] for e in estimates[held:]])
    # the node starts at rest (pretension held, its steady state) and predicts where each command takes the arm
    start = Ik(model, np.full(3, 0.05), np.full(3, 4.0), np.asarray(meta["workspace_points"])).steady_state(rest)[0]
    lag = model.spec.max_lag
    inputs = np.vstack([np.repeat(rest[None], lag - 1 + held, axis=0), stream, stream[-1:]])
    expected = model.free_run(inputs, np.repeat(start[None], lag, axis=0))[lag:lag + held + len(stream)]
    assert np.allclose(got, expected[held:], atol=1e-12), np.abs(got - expected[held:]).max()
    # a window started afresh at each command (the operators at rest at its first row) is not what the node gives
    fresh = []
    for j in range(held, held + len(stream)):
        window = inputs[j:j + lag + 1]
        fresh.append(model.free_run(window, expected[j - lag:j] if j >= lag else np.vstack(
            [np.repeat(start[None], lag - j, axis=0), expected[:j]]))[-1])
    assert np.abs(np.array(fresh) - got).max() > 1e-6


@pytest.mark.untimed
def test_bad_model_path_stops_the_node_with_one_line(processes, tmp_path):
    node = processes.start_node("contarm_model", "narx_node", params={"forward_model": str(tmp_path)})
    assert node.wait() == 2
    assert "not a model directory" in node.log() and "Traceback" not in node.log()


@pytest.mark.untimed
def test_excitation_node_sends_the_datagen_excitation_and_stops(processes, probe):
    received = probe.collector(TendonCommand, "tendon_command", reliable(1000))
    node = processes.start_node("contarm_model", "excitation_node", label="excitation",
                                params={"config": "roboarm", "samples": 60, "dt": 0.01, "seed": 3,
                                        "start_delay": 0.5, "min_subscribers": 1})
    probe.spin_until(lambda: not node.running, 30, "the excitation node to finish")
    assert node.returncode == 0 and "excitation finished after 60 samples" in node.log()
    probe.spin_until(lambda: len(received) == 61, 10, "60 commands and the final pre-tension")
    values = np.array([m.values for m in received])
    config = load_config("roboarm")
    expected = Excitation().tensions(MomentDistributor(config), np.arange(60) * 0.01, seed=3)
    assert np.allclose(values[:60], expected)
    assert np.allclose(values[60], config.actuation.pretension)
    assert values.min() >= config.actuation.tension_min and values.max() <= config.actuation.tension_max
    assert list(received[0].names) == config.tendon_names


def test_excitation_node_with_a_period_sends_the_same_samples_sooner(processes, probe):
    """period < dt (for a lockstep simulator): the commands of the dt = 0.03 s excitation, sent every 5 ms."""
    arrivals = []
    received = probe.collector(TendonCommand, "tendon_command", reliable(1000))
    probe.node.create_subscription(TendonCommand, "tendon_command", lambda m: arrivals.append(time.monotonic()),
                                   reliable(1000))
    node = processes.start_node("contarm_model", "excitation_node", label="excitation",
                                params={"config": "roboarm", "samples": 80, "dt": 0.03, "period": 0.005,
                                        "seed": 3, "min_subscribers": 2})
    probe.spin_until(lambda: not node.running, 30, "the excitation node to finish")
    assert node.returncode == 0 and "sent every 0.005 s" in node.log()
    probe.spin_until(lambda: len(received) == 81, 10, "80 commands and the final pre-tension")
    expected = Excitation().tensions(MomentDistributor(load_config("roboarm")), np.arange(80) * 0.03, seed=3)
    assert np.allclose(np.array([m.values for m in received])[:80], expected)
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in received[:80]])
    assert np.median(np.diff(stamps)) == pytest.approx(0.005, abs=0.002)     # the wall clock's, 5 ms apart
    assert arrivals[79] - arrivals[0] < 79 * 0.03 / 2                          # sooner than in real time
