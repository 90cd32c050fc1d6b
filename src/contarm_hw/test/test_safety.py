"""The safety layer's decisions."""
import numpy as np
import pytest

from contarm_hw.safety import SafetyLimits, TensionLoop, Watchdog


def limits(mode="clip"):
    return SafetyLimits(np.full(3, 100.0), np.full(3, 900.0), max_step=20.0, tension_max=4.0,
                        tension_slack=0.02, mode=mode)


def test_clip_limits_and_step():
    d = limits().apply(np.array([50.0, 905.0, 510.0]), np.array([110.0, 895.0, 500.0]), None)
    assert np.allclose(d.goals, [100.0, 900.0, 510.0])
    assert d.clipped == [0, 1] and not d.refused
    far = limits().apply(np.array([800.0, 500.0, 500.0]), np.array([500.0, 500.0, 500.0]), None)
    assert np.allclose(far.goals, [520.0, 500.0, 500.0]) and far.clipped == [0]


def test_refuse_mode_sends_nothing_new():
    d = limits("refuse").apply(np.array([50.0, 500.0, 500.0]), np.array([300.0, 300.0, 300.0]), None)
    assert d.refused and np.allclose(d.goals, 300.0) and d.clipped == [0]
    assert limits().apply(np.array([np.nan, 1.0, 1.0]), np.full(3, 300.0), None).refused


def test_tension_limit_stops_tightening_but_allows_release():
    current = np.full(3, 500.0)
    d = limits().apply(np.array([510.0, 490.0, 510.0]), current, np.array([4.1, 4.2, 1.0]))
    assert np.allclose(d.goals, [500.0, 490.0, 510.0])
    assert d.tension_limited == [0]
    slack = limits().apply(current, current, np.array([0.0, 1.0, 1.0]))
    assert slack.slack == [0]


def test_goals_never_leave_the_limits():
    rng = np.random.default_rng(0)
    lim, goals = limits(), np.full(3, 500.0)
    for _ in range(500):
        d = lim.apply(rng.uniform(-500, 1500, 3), goals, rng.uniform(0, 5, 3))
        assert np.all(d.goals >= 100) and np.all(d.goals <= 900)
        assert np.all(np.abs(d.goals - goals) <= 20 + 1e-9)
        goals = d.goals


def test_bad_limits_are_refused():
    with pytest.raises(ValueError):
        SafetyLimits(np.full(3, 500.0), np.full(3, 400.0), 10, 4, 0.01)
    with pytest.raises(ValueError):
        SafetyLimits(np.zeros(3), np.full(3, 1100.0), 10, 4, 0.01)


def test_watchdog_hold_then_home():
    w = Watchdog(0.5, 2.0)
    assert w.update(10.0) is None  # no command yet: nothing to watch
    w.command(10.0)
    assert w.update(10.4) is None
    assert w.update(10.6) == "hold" and w.update(10.7) is None
    assert w.update(12.1) == "home"
    w.command(12.2)
    assert w.state == "ok" and w.update(12.3) is None


def test_tension_loop_integrates_the_error():
    loop = TensionLoop(2, kp=10.0, ki=20.0, dt=0.1)
    goals = loop.goals(np.array([500.0, 500.0]), np.array([1.0, 1.0]), np.array([0.5, 1.0]))
    assert np.allclose(goals, [500 + 5 + 1.0, 500.0])
    goals = loop.goals(np.array([500.0, 500.0]), np.array([1.0, 1.0]), np.array([0.5, 1.0]))
    assert goals[0] == pytest.approx(500 + 5 + 2.0)


def test_a_servo_outside_its_limits_is_stepped_in_not_jumped():
    lim, goals = limits(), np.array([40.0, 500.0, 950.0])
    for _ in range(3):
        d = lim.apply(np.array([500.0, 500.0, 500.0]), goals, None)
        assert np.all(np.abs(d.goals - goals) <= 20 + 1e-9)
        goals = d.goals
    assert np.allclose(goals, [100.0, 500.0, 890.0])  # 40 -> 60 -> 80 -> 100 (in range), 950 -> 890
