"""Servo model, actuator lag, least-tension distribution and excitation."""
from __future__ import annotations

import math

import numpy as np
import pytest
from contarm_common.arm import load_config
from contarm_common.servo import ServoModel
from contarm_sim.actuation import ActuatorLag, Excitation, MomentDistributor
from scipy.optimize import linprog


@pytest.fixture(scope="module")
def config():
    return load_config("roboarm")


def test_servo_model_round_trip_and_limits(config):
    servo = ServoModel(config)
    assert np.allclose(servo.tensions([500.0] * 6), config.actuation.pretension)
    tensions = np.array([0.05, 1.0, 2.0, 3.0, 4.0, 0.5])
    assert np.allclose(servo.tensions(servo.ticks(tensions)), tensions)
    # k r per radian of spool: 200 N/m * 0.01 m = 2 N/rad, 300 deg over 1023 ticks
    one_rad = 1023 / math.radians(300)
    assert servo.tensions([500 + one_rad] * 6)[0] == pytest.approx(0.05 + 2.0)
    assert servo.tensions([0.0] * 6)[0] == 0.0  # slack, never negative
    with pytest.raises(ValueError, match="within"):
        servo.tensions([1024.0] * 6)
    with pytest.raises(ValueError, match="expected 6"):
        servo.tensions([500.0])


def test_first_order_lag():
    lag = ActuatorLag(0.1, [0.0])
    out = [lag.step([1.0], 0.03)[0] for _ in range(100)]
    assert out[0] == pytest.approx(1 - math.exp(-0.3))
    assert out[9] == pytest.approx(1 - math.exp(-3.0))
    assert ActuatorLag(0.0, [0.0]).step([2.0], 0.03)[0] == 2.0


def test_distribution_gives_the_moment_with_least_total_tension(config):
    distributor = MomentDistributor(config)
    rng = np.random.default_rng(0)
    for _ in range(30):
        moments = rng.uniform(-1, 1, (2, 2)) * 0.5 * distributor.max_moment[:, None]
        tensions = distributor.tensions(moments)
        for j, (idx, _, _) in enumerate(distributor.sections):
            tau = tensions[idx]
            b = sum(t * np.cross([0, 0, 1.0], config.tendons[i].position)[:2] for t, i in zip(tau, idx))
            assert np.allclose(b, moments[j], atol=1e-12)
            assert tau.min() == pytest.approx(config.actuation.pretension)
            # the linear program gives the same least total
            A = np.array([np.cross([0, 0, 1.0], config.tendons[i].position)[:2] for i in idx]).T
            lp = linprog(np.ones(3), A_eq=A, b_eq=moments[j],
                         bounds=[(config.actuation.pretension, config.actuation.tension_max)] * 3)
            assert tau.sum() == pytest.approx(lp.fun, rel=1e-9)


def test_distribution_refuses_unreachable_moments(config):
    distributor = MomentDistributor(config)
    with pytest.raises(ValueError, match="tension_max"):
        distributor.tensions([[1.0, 0.0], [0.0, 0.0]])


def test_excitation_is_within_limits_and_deterministic(config):
    distributor = MomentDistributor(config)
    t = np.arange(2000) * 0.03
    first = Excitation().tensions(distributor, t, seed=5)
    assert first.shape == (2000, 6)
    assert first.min() >= config.actuation.pretension - 1e-12
    assert first.max() <= config.actuation.tension_max + 1e-12
    assert np.array_equal(first, Excitation().tensions(distributor, t, seed=5))
    assert not np.array_equal(first, Excitation().tensions(distributor, t, seed=6))
    # it moves: every tendon spans a good part of the range its amplitude allows
    span = Excitation.amplitude * (config.actuation.tension_max - config.actuation.pretension)
    assert np.all(first.max(axis=0) - first.min(axis=0) > 0.5 * span)
    with pytest.raises(ValueError):
        Excitation(amplitude=1.5)


def test_batch_distribution_moments_and_saved_moment_arms(config):
    distributor = MomentDistributor(config)
    rng = np.random.default_rng(4)
    angle = rng.uniform(0, 2 * math.pi, (200, 2))
    moments = rng.uniform(0, 0.95, (200, 2, 1)) * distributor.max_moment[None, :, None] * \
        np.stack([np.cos(angle), np.sin(angle)], axis=2)
    batch = distributor.distribute(moments)
    assert np.allclose(batch, [distributor.tensions(m) for m in moments], atol=1e-12)
    assert np.allclose(distributor.moments(batch), moments, atol=1e-12)  # b = A tau gives them back
    for idx, _, _ in distributor.sections:  # the slackest tendon of each section at pretension
        assert np.allclose(batch[:, idx].min(axis=1), config.actuation.pretension)
    # beyond reach: saturated at tension_max by distribute, refused by tensions
    far = np.array([[[10 * distributor.max_moment[0], 0.0], [0.0, 0.0]]])
    assert distributor.distribute(far).max() == pytest.approx(config.actuation.tension_max)
    with pytest.raises(ValueError, match="tension_max"):
        distributor.tensions(far[0])
    # rebuilt from the moment arms alone (as a model file keeps them): the same distribution
    again = MomentDistributor.from_moment_arms(distributor.arms, distributor.low, distributor.high,
                                               distributor.n_tendons)
    assert np.array_equal(again.distribute(moments), batch)
    idx, A = distributor.arms[0]
    with pytest.raises(ValueError, match="cannot bend it in every direction"):
        MomentDistributor.from_moment_arms([(idx, np.vstack([A[0], A[0]]))], 0.05, 4.0, 6)
    with pytest.raises(ValueError, match="2 x 3"):
        MomentDistributor.from_moment_arms([(idx, A[:, :2])], 0.05, 4.0, 6)
    with pytest.raises(ValueError, match="pretension < tension_max"):
        MomentDistributor.from_moment_arms(distributor.arms, 4.0, 0.05, 6)


def test_the_servo_actuator_ramps_a_tension_step_at_the_spring_rate_of_the_speed_limit():
    """roboarm's spring (k 200 N/m, spool r 10 mm) behind a 59 rpm servo: a tension step rises at
    k r w = 200 * 0.01 * (59 * 2 pi / 60) = 12.36 N/s until the goal's margin (1 tick = 0.01 N)."""
    import copy

    import yaml
    from contarm_common.arm import parse_config, resolve_config_path

    from contarm_sim.actuation import ServoActuator

    data = copy.deepcopy(yaml.safe_load(resolve_config_path("roboarm").read_text()))
    data["actuation"]["servo"] = {"max_speed_rpm": 59.0, "compliance_margin": 1.0}
    config = parse_config(data)
    pre = config.actuation.pretension
    actuator = ServoActuator(config, np.full(6, pre))
    target = np.array([1.05, pre, pre, pre, pre, pre])
    dt = 0.002
    rate = 200.0 * 0.01 * 59 * 2 * np.pi / 60
    tensions = np.array([actuator.step(target, dt)[0] for _ in range(100)])
    t = np.arange(1, 101) * dt
    rising = tensions < 1.05 - 0.02 - rate * dt
    assert np.allclose(tensions[rising], pre + rate * t[rising], rtol=1e-9)
    assert abs(tensions[-1] - 1.05) <= 200 * 0.01 * np.radians(300 / 1023) + 1e-12   # within one tick
    assert np.allclose(actuator.state[1:], pre)


def test_the_twin_config_is_roboarm_with_the_servo_dynamics():
    """roboarm_twin.yaml: only the name and the actuation.servo block differ from roboarm.yaml."""
    import yaml

    arm, twin = load_config("roboarm"), load_config("roboarm_twin")
    assert twin.actuation.servo is not None and arm.actuation.servo is None
    # the servos as roboarm_node drives them: it writes their compliance margin 0 at start (factory 1)
    assert twin.actuation.servo.max_speed_rpm == 59.0 and twin.actuation.servo.compliance_margin == 0.0
    arm_yaml, twin_yaml = yaml.safe_load(arm.source), yaml.safe_load(twin.source)
    del twin_yaml["actuation"]["servo"]
    twin_yaml["name"] = arm_yaml["name"]
    assert twin_yaml == arm_yaml


def test_datagen_drives_the_arm_through_the_servo_dynamics_of_the_twin():
    """With actuation.servo the applied tensions follow the servos: no tension changes faster in a
    sample than the spring at the spool's speed limit allows, k r (59 rpm) dt, plus the backlash."""
    from contarm_sim.datagen import generate

    twin, arm = load_config("roboarm_twin"), load_config("roboarm")
    dt = 0.03
    _, commands, applied, _, _ = generate(twin, 120, dt, 4, Excitation(amplitude=0.9), 0.02)
    _, _, lagged, _, _ = generate(arm, 120, dt, 4, Excitation(amplitude=0.9), 0.02)
    act = twin.actuation
    speed_rad_s = 59.0 * 2 * math.pi / 60
    bound = act.tendon_stiffness * act.spool_radius * (speed_rad_s * dt + twin.actuation.servo.backlash) + 1e-9
    assert np.max(np.abs(np.diff(applied, axis=0))) <= bound
    assert np.max(np.abs(np.diff(lagged, axis=0))) > bound        # the lag alone would move faster
    assert np.max(np.abs(applied - lagged)) > 0.05                # the servos trail the commands [N]
