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
    d = limits().apply(np.array([510.0, 490.0, 510.0]), current, np.array([4.0, 4.0, 1.0]))
    assert np.allclose(d.goals, [500.0, 490.0, 510.0])   # at the maximum: held, released freely
    assert d.tension_limited == [0] and d.backed_off == []
    slack = limits().apply(current, current, np.array([0.0, 1.0, 1.0]))
    assert slack.slack == [0]


def test_a_tendon_measured_above_its_maximum_is_loosened():
    """The measured tension is the hard stop, whatever the spring model: above the maximum the goal
    steps back (loosens) by the backoff each cycle, even when the command asks to hold or tighten;
    a request that loosens further is kept."""
    current = np.full(3, 500.0)
    d = limits().apply(np.array([510.0, 500.0, 480.0]), current, np.array([4.5, 4.01, 4.8]))
    assert np.allclose(d.goals, [498.0, 498.0, 480.0])
    assert d.backed_off == [0, 1] and d.tension_limited == [0]
    # never below the lower position limit
    low = limits().apply(np.full(3, 101.0), np.full(3, 101.0), np.full(3, 5.0))
    assert np.allclose(low.goals, 100.0)
    # and within the step budget of a write that comes a fraction of a cycle after the last
    part = limits().apply(current, current, np.array([5.0, 1.0, 1.0]), max_change=0.5)
    assert np.allclose(part.goals, [499.5, 500.0, 500.0])


def test_step_budget_bounds_the_change_per_cycle_period_whatever_the_write_rate():
    """Writes at 1 kHz against a 30 ms cycle with max_step 30: over any span the goal moves at most
    max_step * span / period (+ nothing per write), the closed form of a rate limit of 1000 ticks/s."""
    from contarm_hw.safety import StepBudget

    lim = SafetyLimits(np.zeros(1), np.full(1, 1023.0), max_step=30.0, tension_max=4.0, tension_slack=0.0)
    budget = StepBudget(30.0, 0.030)
    goal, history = np.array([500.0]), []
    for k in range(200):
        now = k * 0.001
        goal = lim.apply(np.array([1000.0]), goal, None, budget.allowance(now)).goals
        budget.wrote(now)
        history.append((now, goal[0]))
    times, goals = np.array(history).T
    assert goals[-1] == pytest.approx(500.0 + 30.0 + 199 * 1.0)   # the first write takes a whole step
    for i in range(len(times)):
        for j in range(i + 1, min(len(times), i + 60)):
            assert goals[j] - goals[i] <= 30.0 * (times[j] - times[i]) / 0.030 + 1e-9
    assert StepBudget(30.0, 0.030).allowance(5.0) == 30.0
    with pytest.raises(ValueError):
        StepBudget(0.0, 0.03)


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


def test_the_integrator_holds_within_its_deadband_on_a_servo_that_sits_on_whole_ticks():
    """A tendon whose spring is 3 % stiffer than the feed-forward's model, its servo on whole ticks
    (tension = k_true r (round(goal) - home) 300deg/1023 + pretension). The tension it can hold is
    quantised by k_true r 300deg/1023 (10.5 mN): without a deadband the loop never settles on the
    leftover error and the goal walks a tick up and down for ever; with a quantum of deadband (the
    model's: 3 % short of the true one) it settles within one quantum of the target and stays."""
    import math

    rad_per_tick, home, pretension = math.radians(300) / 1023, 500.0, 0.3
    k_model, radius = 200.0, 0.010
    k_true = 1.03 * k_model
    quantum = k_true * radius * rad_per_tick

    def plant(goal):
        return pretension + k_true * radius * (round(goal) - home) * rad_per_tick

    target = np.array([1.234])
    base = home + (target - pretension) / (k_model * radius * rad_per_tick)   # the feed-forward (wrong by 3 %)
    for deadband, settles in ((0.0, False), (k_model * radius * rad_per_tick, True)):
        loop = TensionLoop(1, kp=20.0, ki=40.0, dt=0.01, deadband=deadband)
        ticks = []
        goal = loop.goals(base, target, np.array([plant(home)]))
        for _ in range(3000):                      # 30 s at 100 Hz
            goal = loop.goals(base, target, np.array([plant(goal[0])]))
            ticks.append(round(goal[0]))
        late = ticks[1000:]                        # after 10 s
        changes = sum(a != b for a, b in zip(late, late[1:]))
        if settles:
            assert changes == 0, changes
            assert abs(plant(late[-1]) - target[0]) <= quantum
        else:
            assert changes >= 4, changes           # the limit cycle
    with pytest.raises(ValueError, match="deadband"):
        TensionLoop(1, 1.0, 1.0, 0.01, deadband=-0.1)
