"""The AX-12 motion model against the e-Manual's figures: 59 rpm no-load at 12 V, 1023 ticks over
300 degrees, the compliance margin as a dead band; backlash; the servo actuator's tension ramp."""
import math
from dataclasses import replace

import numpy as np
import pytest
from contarm_common.arm import load_config, parse_config
from contarm_common.servo import ServoMotion, ticks_per_second

# 59 rpm = 354 deg/s; 1023 ticks per 300 deg -> 1207.1 ticks/s
DATASHEET_TICKS_PER_S = 59 * 360 / 60 * 1023 / 300


def test_the_no_load_speed_in_ticks():
    assert ticks_per_second(59.0) == pytest.approx(DATASHEET_TICKS_PER_S, rel=1e-12)


def test_a_step_goal_moves_at_the_speed_limit_and_stops_within_the_margin():
    motion = ServoMotion(1, compliance_margin=3.0, start=500.0)
    dt, positions = 0.001, []
    for _ in range(400):
        positions.append(motion.step(np.array([800.0]), dt)[0])
    positions = np.array(positions)
    t = np.arange(1, 401) * dt
    moving = positions < 797.0 - DATASHEET_TICKS_PER_S * dt
    assert np.allclose(positions[moving], 500.0 + DATASHEET_TICKS_PER_S * t[moving], atol=1e-9)
    assert 800.0 - 3.0 <= positions[-1] <= 800.0 and positions.max() <= 800.0        # no overshoot
    arrival = t[np.argmax(positions >= 797.0)]
    assert arrival == pytest.approx(297.0 / DATASHEET_TICKS_PER_S, abs=dt)
    # a goal inside the margin does not move it
    before = motion.horn.copy()
    motion.step(np.array([positions[-1] + 2.0]), dt)
    assert np.array_equal(motion.horn, before)
    # a slower moving speed is obeyed
    slow = ServoMotion(1, start=0.0)
    assert slow.step(np.array([1000.0]), 0.1, speed=300.0)[0] == pytest.approx(30.0)


def test_backlash_holds_the_spool_until_the_horn_crosses_it():
    motion = ServoMotion(1, backlash=10.0, start=500.0)
    motion.step(np.array([600.0]), 1.0)                      # out: the spool trails by half the band
    assert motion.horn[0] == pytest.approx(600.0) and motion.spool[0] == pytest.approx(595.0)
    motion.step(np.array([592.0]), 1.0)                      # back by 8: within the band the spool stays
    assert motion.spool[0] == pytest.approx(595.0)
    motion.step(np.array([580.0]), 1.0)                      # on back: it is pushed from the other side
    assert motion.spool[0] == pytest.approx(585.0)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="max_speed_rpm"):
        ServoMotion(1, max_speed_rpm=0.0)
    with pytest.raises(ValueError, match="backlash"):
        ServoMotion(1, backlash=-1.0)


def test_the_servo_block_of_an_arm_file():
    import copy

    import yaml
    from contarm_common.arm import resolve_config_path

    data = yaml.safe_load(resolve_config_path("roboarm").read_text())
    assert load_config("roboarm").actuation.servo is None          # the lag unless the file asks
    data = copy.deepcopy(data)
    data["actuation"]["servo"] = {"max_speed_rpm": 59.0, "compliance_margin": 1, "backlash": math.radians(300) / 1023}
    spec = parse_config(data).actuation.servo
    assert spec.max_speed_rpm == 59.0 and spec.backlash_ticks == pytest.approx(1.0)


def test_the_input_operators_are_the_margin_and_half_the_backlash_through_the_spool_and_spring():
    from contarm_common.servo import servo_input_operators

    # roboarm_twin: 200 N/m spring, 10 mm spool; a tick is 300 deg / 1023 (e-Manual, Goal Position); compliance
    # margin 0 (so the half tick of whole-tick positions), backlash 0.005 rad at the spool
    tick_newton = 200.0 * 0.010 * math.radians(300.0) / 1023.0
    assert tick_newton == pytest.approx(0.010237, abs=1e-6)
    dead_band, play = servo_input_operators(load_config("roboarm_twin"))
    assert dead_band == pytest.approx(0.5 * tick_newton, rel=1e-12)
    assert play == pytest.approx(200.0 * 0.010 * 0.005 / 2, rel=1e-12)   # k r (backlash / 2): 5 mN
    config = load_config("roboarm_twin")
    servo = replace(config.actuation.servo, compliance_margin=2)
    wide = replace(config, actuation=replace(config.actuation, servo=servo))
    assert servo_input_operators(wide)[0] == pytest.approx(2 * tick_newton, rel=1e-12)
    with pytest.raises(ValueError, match="no servo block"):
        servo_input_operators(load_config("roboarm"))
