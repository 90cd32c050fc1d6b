"""TrackingSession without ROS, against a linear arm X = X0 + A T whose every answer is closed form."""
import numpy as np
import pytest

from contarm_planner import tracking
from contarm_planner.tracking import InverseUnavailable, TrackingSession, TrackingSettings

X0 = np.array([0.0, 0.0, 0.29])
A = np.array([[0.004, -0.002, -0.002],       # [m/N]: three tendons 120 deg apart
              [0.0, 0.0035, -0.0035],
              [-0.0004, -0.0004, -0.0004]])
LOW, HIGH = np.zeros(3), np.full(3, 20.0)


def model(tensions):
    return X0 + A @ np.asarray(tensions, float)


def inverse(targets, sequence=False, purpose=""):
    return np.linalg.solve(A, (np.atleast_2d(targets) - X0).T).T


def circle_path(n=40, amplitude=2.0):
    """A quarter circle of tensions about 10 N (amplitude [N]), and its exact tip positions."""
    angle = np.linspace(0.0, np.pi / 2, n)
    commands = 10.0 + amplitude * np.stack([np.cos(angle), np.sin(angle), -np.cos(angle)], axis=1)
    return np.array([model(c) for c in commands]), commands


def session(settings, points=None, commands=None, solve=inverse):
    if points is None:
        points, commands = circle_path()
    jacobians = np.repeat(A[None], len(points), axis=0)
    return TrackingSession(points, commands, points.copy(), jacobians, LOW, HIGH, settings, solve)


def run(s, arm):
    """Drives the session with `arm(k, command) -> measured`; returns the outcomes."""
    outcomes = []
    while not s.done:
        k = s.k
        outcomes.append(s.observe(arm(k, s.command())))
    return outcomes


def kinds(outcomes):
    return [event.kind for outcome in outcomes for event in outcome.events]


def test_open_loop_sends_the_plan_and_raises_nothing_on_an_exact_model():
    s = session(TrackingSettings())
    outcomes = run(s, lambda k, command: model(command))
    assert np.array_equal(s.sent, s.planned_commands)
    assert not kinds(outcomes) and s.k == len(s) and s.done


def test_closed_loop_error_decays_as_the_integral_law_says():
    """Measured = model + bias b. With c += -g e and J du = M c, M = J J^T (J J^T + lambda I)^-1,
    the error obeys e(k+1) = (I - g M) e(k) exactly (no clipping, |c| < max_offset)."""
    bias = np.array([0.003, -0.002, 0.0005])
    gain = 0.4
    s = session(TrackingSettings(closed_loop=True, closed_loop_gain=gain))
    run(s, lambda k, command: model(command) + bias)
    lam = 1e-2 * np.trace(A @ A.T) + 1e-18
    M = A @ A.T @ np.linalg.inv(A @ A.T + lam * np.eye(3))
    expected = [bias]
    for _ in range(len(s) - 1):
        expected.append((np.eye(3) - gain * M) @ expected[-1])
    assert np.allclose(s.measured - s.points, np.array(expected), rtol=0, atol=1e-12)
    assert np.linalg.norm(s.measured[-1] - s.points[-1]) < 0.01 * np.linalg.norm(bias)


def test_a_missing_measurement_leaves_the_correction_where_it_was():
    s = session(TrackingSettings(closed_loop=True))
    bias = np.array([0.002, 0.0, 0.0])
    s.observe(model(s.command()) + bias)
    second = s.command()
    s.observe(np.full(3, np.nan))
    third = s.command()
    # the same correction on both (the references differ by the plan only)
    assert np.allclose(third - s.planned_commands[2], second - s.planned_commands[1], atol=1e-12)
    assert np.isnan(s.measured[1]).all()


def radial_line(n=30):
    """Points on one azimuth (the load's displacement turns by zero along it)."""
    direction = np.array([1.0, 0.2, -0.6])
    commands = 8.0 + np.linspace(1.0, 6.0, n)[:, None] * direction
    return np.array([model(c) for c in commands]), commands


def test_replan_detects_a_load_after_the_consecutive_samples_and_lands_the_rest_on_the_plan():
    points, commands = radial_line()
    assert np.ptp(np.arctan2(points[:, 1], points[:, 0])) < 1e-9
    drop = np.array([0.003, 0.003, -0.001])         # what the load does to the tip from point 10 on
    s = session(TrackingSettings(compensate_load=True, load_compensation="replan", load_consecutive=3),
                points, commands)
    outcomes = run(s, lambda k, command: model(command) + (drop if k >= 10 else 0.0))
    assert [i for i, o in enumerate(outcomes) if o.events] == [12]     # samples 10, 11, 12 above 4 mm
    assert kinds(outcomes) == [tracking.LOAD_DETECTED, tracking.LOAD_COMPENSATED]
    assert np.allclose(outcomes[12].events[1].values, drop, atol=1e-12)
    assert np.allclose(s.measured[13:], points[13:], atol=1e-12)       # aimed off by -drop, landed
    assert np.allclose(s.sent[13:], inverse(points[13:] - drop), atol=1e-9)
    assert s.load_carried and not s.contact_seen
    assert np.all((LOW < s.sent) & (s.sent < HIGH))     # no limit bent the closed form


def test_offset_compensation_is_the_papers_and_clears_when_the_load_is_taken_off():
    """dT = T_sent - IK(X_real) = -A^-1 d for a displacement d; later commands carry it, and the tip is
    back on the plan. Taken off at point 25: X_real = X_est(T_sent) again, dT cleared 3 samples later."""
    points, commands = circle_path()
    drop = np.array([0.002, 0.004, -0.001])
    s = session(TrackingSettings(compensate_load=True, load_compensation="offset"), points, commands)
    outcomes = run(s, lambda k, command: model(command) + (drop if 10 <= k < 25 else 0.0))
    assert kinds(outcomes) == [tracking.LOAD_DETECTED, tracking.LOAD_COMPENSATED, tracking.LOAD_REMOVED]
    assert np.allclose(outcomes[12].events[1].values, -np.linalg.solve(A, drop), atol=1e-9)
    assert np.allclose(s.measured[13:25], points[13:25], atol=1e-9)
    assert [i for i, o in enumerate(outcomes) if o.events] == [12, 27]
    assert np.allclose(s.sent[28:], commands[28:], atol=1e-12) and not s.load_carried
    assert np.all((LOW < s.sent) & (s.sent < HIGH))


def test_contact_stops_the_path_and_holds_the_command_from_a_window_before():
    points, commands = circle_path(40, 6.0)
    s = session(TrackingSettings(compensate_load=True, contact_window=5), points, commands)
    wall = {}

    def arm(k, command):                    # a rigid obstacle: the tip stops at point 20
        return wall.setdefault("tip", model(command)) if k >= 20 else model(command)

    outcomes = run(s, arm)
    stop = next(i for i, o in enumerate(outcomes) if o.stop)
    assert kinds(outcomes) == [tracking.CONTACT_DETECTED]
    assert 20 < stop <= 25 and s.done and s.k == stop + 1 and s.contact_seen
    assert np.array_equal(outcomes[stop].hold, s.sent[stop - 5])
    with pytest.raises(IndexError):
        s.command()


def test_an_inverse_model_that_cannot_answer_is_an_event_not_a_crash():
    def refuse(targets, sequence, purpose):
        raise InverseUnavailable(f"{purpose}: outside the workspace")

    points, commands = radial_line()
    s = session(TrackingSettings(compensate_load=True), points, commands, solve=refuse)
    outcomes = run(s, lambda k, command: model(command) + (np.array([0.0, 0.005, -0.001]) if k >= 5 else 0.0))
    assert kinds(outcomes)[:2] == [tracking.LOAD_DETECTED, tracking.COMPENSATION_FAILED]
    assert "load re-plan: outside the workspace" in outcomes[7].events[1].message
    assert np.array_equal(s.sent, commands) and s.load_carried


def test_a_failed_replan_leaves_the_aim_as_it_was():
    """The inverse model refuses the first re-plan: its shift is not kept, so the next detection aims
    off by the load's displacement once (points - drop), not by the refused shift plus it again (a
    kept shift grew by the whole displacement each sample and ran the targets out of the workspace)."""
    points, commands = radial_line()
    drop = np.array([0.0, 0.005, -0.001])
    asked = []

    def refuse_first(targets, sequence, purpose):
        asked.append(np.array(targets))
        if len(asked) == 1:
            raise InverseUnavailable("the refinement stopped short")
        return inverse(targets)

    s = session(TrackingSettings(compensate_load=True), points, commands, solve=refuse_first)
    outcomes = run(s, lambda k, command: model(command) + (drop if k >= 5 else 0.0))
    assert kinds(outcomes)[:3] == [tracking.LOAD_DETECTED, tracking.COMPENSATION_FAILED, tracking.LOAD_DETECTED]
    assert len(asked) >= 2
    second = len(points) - len(asked[1])
    assert np.allclose(asked[1], points[second:] - drop, atol=1e-12)
    assert np.allclose(s.measured[second + 1:], points[second + 1:], atol=1e-12)


def test_bad_use_is_refused():
    points, commands = circle_path()
    with pytest.raises(ValueError, match="jacobians"):
        TrackingSession(points, commands, points, None, LOW, HIGH, TrackingSettings(closed_loop=True), inverse)
    with pytest.raises(ValueError, match="shape"):
        TrackingSession(points[:-1], commands, points, None, LOW, HIGH, TrackingSettings(), inverse)
    with pytest.raises(ValueError, match="load_compensation"):
        TrackingSettings(load_compensation="both")
    s = session(TrackingSettings())
    with pytest.raises(RuntimeError, match="command"):
        s.observe(X0)
    assert TrackingSettings(closed_loop=True, compensate_load=True).mode == "closed loop, load compensation"


def test_an_asynchronous_replan_carries_the_path_on_and_switches_the_tail_in_when_ready():
    """asynchronous=True: the detection returns a ReplanRequest and solves nothing; the next points
    go out with their old references (the arm is never held); the answer switches in from the next
    point not yet sent, and no second detection starts while one is pending."""
    points, commands = radial_line()
    drop = np.array([0.003, 0.003, -0.001])
    calls = []

    def never(targets, sequence, purpose):        # the session itself must not call the model
        calls.append(purpose)
        raise AssertionError("solved inside observe")

    s = TrackingSession(points, commands, points.copy(), np.repeat(A[None], len(points), axis=0), LOW, HIGH,
                        TrackingSettings(compensate_load=True, load_compensation="replan"), never,
                        asynchronous=True)
    arm = lambda k, command: model(command) + (drop if k >= 10 else 0.0)   # noqa: E731
    outcomes = [s.observe(arm(k, s.command())) for k in range(13)]
    request = outcomes[12].replan
    assert request is not None and request.k == 12 and kinds(outcomes) == [tracking.LOAD_DETECTED]
    assert s.pending is request and not calls
    for k in range(13, 17):                        # the inverse model is busy: the old tail goes on
        outcome = s.observe(arm(k, s.command()))
        assert outcome.replan is None and not outcome.events    # no second detection meanwhile
    assert np.array_equal(s.sent[:17], commands[:17])
    events = s.apply_replan(request, inverse(request.targets))
    assert [e.kind for e in events] == [tracking.LOAD_COMPENSATED] and s.pending is None
    while not s.done:
        s.observe(arm(s.k, s.command()))
    assert np.allclose(s.sent[17:], inverse(points[17:] - drop), atol=1e-9)   # switched in from point 17
    assert np.allclose(s.measured[17:], points[17:], atol=1e-12)
    assert s.apply_replan(request, inverse(request.targets)) == []            # stale: ignored
    failing = TrackingSession(points, commands, points.copy(), np.repeat(A[None], len(points), axis=0), LOW,
                              HIGH, TrackingSettings(compensate_load=True), never, asynchronous=True)
    for k in range(13):
        outcome = failing.observe(arm(k, failing.command()))
    assert [e.kind for e in failing.replan_failed(outcome.replan, "outside")] == [tracking.COMPENSATION_FAILED]


def test_a_row_measures_one_sample_of_its_command_even_when_the_next_went_out_late():
    """fill_by_stamp by DESIGN.md's stamp rule: a sample stamped t shows the arm after the command due at t
    acted for a sample, so row k's measurement is the last sample stamped in [stamp_k, stamp_k + dt). A 33 Hz
    arm ticking 5 ms after the commands, the third command sent 20 ms late (a stall): the second row's interval
    holds two ticks, 35 ms (its command for one sample) and 65 ms (held a sample more, the state a row later);
    the row takes 35. An arm sampled at 100 Hz: the latest of the three samples within the sample time."""
    ms = 1_000_000
    stamps = [0, 30 * ms, 80 * ms, 110 * ms]
    ticks = [(t * ms, np.array([t, 0.0, 0.0])) for t in (5, 35, 65, 95, 125)]
    measured = np.full((4, 3), np.nan)
    measured[0] = [5.0, 0.0, 0.0]            # in time; the rest came too late for their deadlines
    ends = stamps[1:] + [140 * ms]
    filled = tracking.fill_by_stamp(measured, ticks, stamps, ends, range(4), period=30 * ms)
    assert filled == [1, 2, 3]
    np.testing.assert_array_equal(measured[:, 0], [5, 35, 95, 125])
    # without the period the stalled row took the tick a row later: what the load watch had taken on the twin
    late = np.full((4, 3), np.nan)
    tracking.fill_by_stamp(late, ticks, stamps, ends, range(4))
    np.testing.assert_array_equal(late[:, 0], [5, 65, 95, 125])
    fast = [(t * ms, np.array([t, 0.0, 0.0])) for t in range(0, 140, 10)]
    every = np.zeros((4, 3))                  # all measured in time, each re-matched (latest)
    assert tracking.fill_by_stamp(every, fast, stamps, ends, range(4), latest=True, period=30 * ms) == []
    np.testing.assert_array_equal(every[:, 0], [20, 50, 100, 130])


def test_a_schedule_moves_on_after_a_stall_by_whole_samples():
    """schedule_origin: on time or less than half a sample late, the origin stays; later, it moves on by the
    whole samples nearest the delay, so the late point goes within half a sample of its new slot, the
    next one 0.5 to 1.5 samples after it (never back to back), and every slot stays on the first schedule's
    grid (t0 + j dt: in phase with the arm's sample instants)."""
    from contarm_planner.tracking import schedule_origin

    dt, t0, k = 0.03, 100.0, 7
    assert schedule_origin(t0, k, dt, t0 + k * dt + 0.014) == (t0, False)
    assert schedule_origin(t0, k, dt, t0 + k * dt - 0.010) == (t0, False)      # early: waits for its slot
    for late in (0.0153, 0.029, 0.044, 0.046, 0.1, 1.0):                       # [s] behind point k's slot
        now = t0 + k * dt + late
        origin, slipped = schedule_origin(t0, k, dt, now)
        assert slipped
        shift = (origin - t0) / dt
        assert shift >= 1 and abs(shift - round(shift)) < 1e-9                 # whole samples
        assert abs(now - (origin + k * dt)) <= 0.5 * dt + 1e-12                # the late point near its slot
        assert 0.5 * dt - 1e-12 <= origin + (k + 1) * dt - now <= 1.5 * dt + 1e-12


def test_the_load_watch_waits_for_a_late_sample_its_patience_and_then_counts_the_row_missing():
    """rows_to_watch: rows 30 ms apart (ends at 30, 60, 90, 120 ms), row 1's sample not there. Called at row
    3 with waiting 1: without patience row 1 (more than a row back) is given up at once and rows up to 2
    are seen; with 150 ms of patience row 1 is waited for until 60 + 150 ms, and row 2 behind it (its sample
    came) waits too; a row with a measurement is never waited for."""
    ms = 1_000_000
    nan = np.full(3, np.nan)
    measured = np.array([[0, 0, 1.0], nan, [0, 0, 1.0], nan])
    ends = {0: 30 * ms, 1: 60 * ms, 2: 90 * ms, 3: 120 * ms}
    assert tracking.rows_to_watch(measured, 0, 3, 1, ends, now_ns=125 * ms) == 3           # row 3 is k's own
    assert tracking.rows_to_watch(measured, 0, 3, 1, ends, 125 * ms, patience_ns=150 * ms) == 1
    assert tracking.rows_to_watch(measured, 1, 3, 1, ends, 209 * ms, patience_ns=150 * ms) == 1
    assert tracking.rows_to_watch(measured, 1, 3, 1, ends, 210 * ms, patience_ns=150 * ms) == 3
    # the row's sample came (filled): seen whatever the patience
    measured[1] = [0, 0, 1.0]
    assert tracking.rows_to_watch(measured, 0, 3, 1, ends, 125 * ms, patience_ns=150 * ms) == 3
    # waiting rows: a row within `waiting` of k is waited for even with no patience
    measured[2] = nan
    assert tracking.rows_to_watch(measured, 0, 3, 1, ends, 10_000 * ms) == 2
    assert tracking.rows_to_watch(measured, 0, 4, 1, {**ends, 4: 150 * ms}, 10_000 * ms) == 3
