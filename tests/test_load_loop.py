"""scripts/load_loop.py: the planner's load watch in closed loop on the dynamic twin (no ROS, no clock)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from contarm_common.arm import load_config, resolve_config_path
from contarm_sim.solver import Loads, StaticSolver

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import load_loop  # noqa: E402
from load_oracle import HALF_WAY  # noqa: E402

MASS = 0.01   # kg, issue 17's load


@pytest.fixture(scope="module")
def twin():
    return load_config(resolve_config_path("roboarm_twin"))


def test_the_arm_at_the_pose_agrees_with_the_static_solver(twin):
    """The load's displacement and the loaded arm's correction gain that --known gives the watch, from the
    dynamic rod's rest shapes, against the quasi-static solver's (its own discretisation; the dynamic rest
    starts from its shape), and the gain against the hanging mass's closed form: the tip's distance from the
    axis shrinks by the same ratio as its response to the tendons (x_loaded = g x_free about the axis)."""
    arm = load_loop.arm_at_pose(twin, np.array(HALF_WAY), MASS, 0.03, 6)
    solver = StaticSolver(twin)
    free = solver.solve(Loads(np.array(HALF_WAY), tip_mass=0.0, gravity=True)).tip_position
    loaded = solver.solve(Loads(np.array(HALF_WAY), tip_mass=MASS, gravity=True)).tip_position
    azimuth = arm["azimuth_rad"]
    c, s = np.cos(azimuth), np.sin(azimuth)
    sag = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) @ (loaded - free)
    np.testing.assert_allclose(arm["displacement_m"], sag, atol=1.5e-3)
    assert arm["displacement_m"][0] < -0.03             # toward the axis: the hanging mass's pull
    # the gain: the loaded arm's move for the same tensions against the free arm's, by the static solver
    du = load_loop.learner_inputs(twin, np.array(HALF_WAY), arm["jacobian"], np.array([c, s, 0.0]) * 0.01)
    free_move = solver.solve(Loads(np.array(HALF_WAY) + du, tip_mass=0.0, gravity=True)).tip_position - free
    loaded_move = solver.solve(Loads(np.array(HALF_WAY) + du, tip_mass=MASS, gravity=True)).tip_position - loaded
    ratio = float(np.dot(loaded_move[:2], [c, s]) / np.dot(free_move[:2], [c, s]))
    assert arm["correction_gain"] == pytest.approx(ratio, abs=0.05)
    assert 0.4 < arm["correction_gain"] < 0.7
    radius = float(np.linalg.norm(free[:2] - np.asarray(twin.base_position[:2])))
    assert arm["correction_gain"] == pytest.approx(1.0 + arm["displacement_m"][0] / radius, abs=0.03)
    assert arm["loaded_mode"][0] < 0.8 * arm["free_mode"][0]   # more mass, the same stiffness: a lower mode


def test_the_watch_detects_and_compensates_in_the_loop(twin):
    """The planner's watch as planner_node builds it (the hanging mass fitted as a pendulum for the swing's
    first half period, the compensation planned at the correction gain and allocated within the servos'
    speed tendon by tendon) against the same watch fitting displacement, mode and gain apart with the
    compensation scaled back to the speed (the planner before): detected within 3 samples, and from 5 samples
    after it within 2 % L where the free fit leaves over 2.5 (1.63 against 3.04 % L, 2026-12-25, the servos
    stepped with the rod's sub-steps; 1.60 against 2.83 stepped once a sample); on the
    load's 4th row (the pendulum fit's first) the displacement within 20 % of the rod's static sag, where the
    free fit, held to twice the deviation seen, has under 60 % of it."""
    from contarm_planner.learning import LOADED_MODE_MIN_ROWS

    fourth = 10 + LOADED_MODE_MIN_ROWS - 1
    seen = {}

    def tracer(name):
        def trace(k, error, watch):
            if k == fourth:
                seen[name] = watch.displacement.copy() * 1000
        return trace

    out = load_loop.run(twin, np.array(HALF_WAY), MASS, rows=40, put=10, consecutive=1, allowed_error=0.004,
                        repeatability=0.001, mu=0.03, reach=2.0, known=False, trace=tracer("now"))
    before = load_loop.run(twin, np.array(HALF_WAY), MASS, rows=40, put=10, consecutive=1, allowed_error=0.004,
                           repeatability=0.001, mu=0.03, reach=2.0, known=False, free_fit=True, scaled_rate=True,
                           trace=tracer("before"))
    for case in (out, before):
        assert case["detected_after_samples"] is not None and case["detected_after_samples"] <= 3
    uncompensated = np.array(out["uncompensated_max_pct_L_from_5_after_detection"])
    compensated = np.array(out["max_pct_L_from_5_after_detection"])
    # a step load on a lightly damped arm swings to nearly twice its static sag (about 7.7 % L here)
    assert uncompensated[0] > 10.0
    assert compensated.max() < 2.0 and compensated[0] < 0.7 * before["max_pct_L_from_5_after_detection"][0]
    sag = np.array(out["displacement_mm"])
    assert np.linalg.norm(seen["now"] - sag) < 0.2 * np.linalg.norm(sag), (seen, sag)
    assert np.linalg.norm(seen["before"]) < 0.6 * np.linalg.norm(sag), (seen, sag)
    assert np.linalg.norm(np.array(out["fitted_displacement_mm"]) - sag) < 10.0
    assert out["fitted_gain"] == pytest.approx(out["correction_gain"], abs=0.05)


def test_the_pendulum_ties_the_loaded_mode_to_the_gain_as_the_rod_does(twin):
    """The tied fit's physics against the twin's rod: a tip mass on a hanging arm adds the stiffness m g / L_e
    toward the axis (L_e = 5/6 L, a cantilever's geometric stiffness for a tip tension) and its mass, so the
    loaded mode's fraction of the free one is 1 / sqrt(g + (1 - g) beta), beta = L_e (2 pi f)^2 / g0. With the
    rod's own correction gain and free mode that fraction is within 5 % of the rod's own loaded mode (each
    measured by a ring-down, load_loop.arm_at_pose), for 5 and 10 g."""
    from contarm_planner.learning import PENDULUM_LENGTH

    for mass in (0.005, 0.01):
        arm = load_loop.arm_at_pose(twin, np.array(HALF_WAY), mass, 0.03, 6)
        g, f = arm["correction_gain"], arm["free_mode"][0]
        beta = PENDULUM_LENGTH * twin.length * (2 * np.pi * f) ** 2 / float(np.linalg.norm(twin.gravity))
        predicted = 1.0 / np.sqrt(g + (1.0 - g) * beta)
        assert predicted == pytest.approx(arm["loaded_mode"][0] / f, rel=0.05), (mass, predicted, arm["loaded_mode"], f)
