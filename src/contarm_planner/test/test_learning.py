"""Iterative learning control (contarm_planner.learning) on a plant simulated here, not the model's.

The plant: a first-order lag toward a linear map that is not the model's (20 % gain error, mixed
axes, an offset), measured one sample after each command (and with one sample more of latency).
"""
from __future__ import annotations

import numpy as np
import pytest
from contarm_planner.detection import rotate_about_z
from contarm_planner.learning import (IterativeLearning, LoadOnRepeatedRun, _least_squares_2_batch, estimate_lead,
                                      hanging, load_residual_bound, zero_phase_average)
from contarm_planner.tracking import LOAD_COMPENSATED, LOAD_DETECTED, LOAD_REMOVED

N = 100
T = np.arange(N) / N
POINTS = np.c_[0.05 * np.cos(2 * np.pi * T), 0.05 * np.sin(2 * np.pi * T), 0.01 * np.sin(4 * np.pi * T)] + [0, 0, -0.5]
MODEL = np.array([[0.10, -0.05, 0.0], [0.0, 0.09, 0.04], [0.01, 0.0, 0.05]])    # dX/dT [m/N]
TRUE = MODEL @ (np.eye(3) + 0.2 * np.random.default_rng(0).normal(size=(3, 3)))
OFFSET = np.array([0.004, -0.003, 0.002])
ORIGIN = np.array([0.0, 0.0, -0.5])
REFERENCES = np.linalg.solve(MODEL, (POINTS - ORIGIN).T).T + 1.0       # the model's inputs for the points
LOW, HIGH = np.full(3, -5.0), np.full(3, 7.0)


def run_plant(commands: np.ndarray, latency: int = 0, pole: float = 0.6, noise: float = 0.0, seed: int = 0):
    """Settled at the first command, then x(k+1) = pole x(k) + (1 - pole) X_true(T(k)); point k's
    measurement is x(k + 1), `latency` samples older when there is latency."""
    def steady(u):
        return ORIGIN + TRUE @ (u - 1.0) + OFFSET

    states = [steady(commands[0])]
    for u in commands:
        states.append(pole * states[-1] + (1 - pole) * steady(u))
    index = np.maximum(0, np.arange(len(commands)) + 1 - latency)
    return np.array(states)[index] + noise * np.random.default_rng(seed).normal(size=(len(commands), 3))


RUN_UP = 10


def learn(runs: int, **plant) -> tuple[list[float], IterativeLearning]:
    """The path with a run-up of RUN_UP samples at its first point; the path's rows are judged."""
    points = np.vstack([np.repeat(POINTS[:1], RUN_UP, axis=0), POINTS])
    references = np.vstack([np.repeat(REFERENCES[:1], RUN_UP, axis=0), REFERENCES])
    learning = IterativeLearning(points, references, np.repeat(MODEL[None], len(points), axis=0), LOW, HIGH,
                                 lead_in=RUN_UP)
    maxima = []
    for run in range(runs):
        measured = run_plant(learning.commands(), seed=run, **plant)
        maxima.append(float(np.max(np.abs(measured[RUN_UP:] - POINTS))))
        learning.update(measured)
    return maxima, learning


def test_the_error_of_a_repeated_path_falls_fourfold_within_six_runs():
    maxima, learning = learn(7)
    assert maxima[0] > 0.01                     # the model's error and the lag: about 14 mm at first
    assert maxima[6] < maxima[0] / 4, maxima
    assert learning.lead in (1, 2, 3)           # the lag's impulse response peaks a sample on, its mean 1.5 later


@pytest.mark.parametrize("latency", [1, 2])
def test_more_latency_slows_the_learning_but_does_not_make_it_diverge(latency):
    maxima, learning = learn(12, latency=latency, noise=0.0005)
    assert maxima[-1] < maxima[0] / 4, maxima
    assert max(maxima[6:]) < maxima[0] / 4, maxima       # no growth once learned
    assert learning.lead >= 1 + latency


def test_commands_stay_within_the_limits_and_a_missing_point_is_not_learned_from():
    learning = IterativeLearning(POINTS, REFERENCES, np.repeat(MODEL[None], N, axis=0), np.full(3, 0.9),
                                 np.full(3, 1.1), lead=1, max_offset=0.01)
    with pytest.raises(ValueError, match="lead_in"):
        IterativeLearning(POINTS, REFERENCES, np.repeat(MODEL[None], N, axis=0), LOW, HIGH, lead_in=N)
    measured = POINTS + 0.5                      # wild: chased no further than max_offset
    measured[10:20] = np.nan
    learning.update(measured)
    assert np.all(np.linalg.norm(learning.offsets, axis=1) <= 0.01 + 1e-12)
    commands = learning.commands()
    assert np.all(commands >= 0.9) and np.all(commands <= 1.1)
    with pytest.raises(ValueError, match="no point"):
        learning.update(np.full((N, 3), np.nan))
    with pytest.raises(ValueError, match="gain"):
        IterativeLearning(POINTS, REFERENCES, np.repeat(MODEL[None], N, axis=0), LOW, HIGH, gain=2.0)
    with pytest.raises(ValueError, match="shape"):
        learning.update(POINTS[:5])


def test_the_lead_of_a_shifted_path_and_the_zero_phase_average():
    shifted = np.vstack([np.repeat(POINTS[:1], 4, axis=0), POINTS[:-4]]) * 0.7 + 0.01   # 4 late, scaled, offset
    assert estimate_lead(POINTS, shifted) == 4
    values = np.arange(10.0)[:, None]
    smooth = zero_phase_average(values, 2)
    assert smooth[5, 0] == pytest.approx(5.0)                # centred: a ramp passes unchanged inside
    assert smooth[0, 0] == pytest.approx(1.0)                # the end: the mean of 0, 1, 2
    assert np.array_equal(zero_phase_average(values, 0), values)



def test_the_filter_width_for_a_bandwidth_passes_half_the_power_there():
    from contarm_planner.learning import smoothing_half_width

    dt = 0.03
    for bandwidth in (0.5, 1.0, 2.0):
        h = smoothing_half_width(bandwidth, dt)
        t = np.arange(2000) * dt
        wave = np.sin(2 * np.pi * bandwidth * t)[:, None]
        passed = zero_phase_average(wave, h)[200:-200]
        amplitude = np.max(np.abs(passed))
        assert 0.6 < amplitude < 0.8, (bandwidth, h, amplitude)      # -3 dB, within a window's rounding
    assert smoothing_half_width(0.0, dt) == 0 and smoothing_half_width(50.0, dt) == 0


class ResonantArm:
    """A lightly damped mode behind a first-order actuator lag, integrated finely here (not the
    learning's ZOH response): x'' + 2 zeta w x' + w^2 (x - X_true(T_lagged) - load) = 0, measured after
    each sample, from rest at the first command; `load` a displacement of the equilibrium (a carried mass);
    `slew` [input unit/s]: the actuators turn no faster (a servo at its top speed toward its goal)."""

    def __init__(self, first_command, frequency=1.3, damping=0.05, dt=0.03, lag=0.02, substeps=20,
                 loaded_frequency=None, slew=np.inf):
        self.w, self.damping, self.h, self.lag, self.substeps = 2 * np.pi * frequency, damping, dt / substeps, lag, substeps
        self.slew = float(slew)
        self.x, self.v, self.tau = self.steady(np.asarray(first_command, float)), np.zeros(3), np.array(first_command, float)
        # a carried mass: the same spring and damper, more mass (m w^2 = k, c = 2 zeta w m of the free arm)
        self.w_loaded = self.w if loaded_frequency is None else 2 * np.pi * loaded_frequency

    @staticmethod
    def steady(u):
        return ORIGIN + TRUE @ (u - 1.0) + OFFSET

    def step(self, u, load=np.zeros(3), scale=None) -> np.ndarray:
        """`scale`: a mass hanging at the tip of the arm along gravity (the pendulum's restoring moment):
        the equilibrium's distance from the arm's axis scaled by it, the inputs' moves with it."""
        w = self.w_loaded if np.any(load) or scale is not None else self.w
        mass_ratio = (w / self.w) ** 2     # m_free / m_loaded
        for _ in range(self.substeps):
            slewed = np.clip((u - self.tau) * self.h / self.lag, -self.slew * self.h, self.slew * self.h)
            self.tau = self.tau + slewed
            target = self.steady(self.tau) + load
            if scale is not None:
                target[:2] = ORIGIN[:2] + scale * (target[:2] - ORIGIN[:2])
            a = -2 * self.damping * self.w * mass_ratio * self.v - w ** 2 * (self.x - target)
            self.v = self.v + a * self.h
            self.x = self.x + self.v * self.h
        return self.x.copy()


def run_resonant(commands, dt=0.03, **arm):
    arm = ResonantArm(commands[0], dt=dt, **arm)
    return np.array([arm.step(u) for u in commands])


def test_a_ringing_arm_learns_through_its_measured_mode_and_the_start_moves_early():
    """The lifted update through the arm's mode (here given as the ring-down would measure it, 5 %
    off in frequency): a 3 s circle on a 1.3 Hz, zeta 0.05 arm rings through the run open loop; the
    learning brings the largest error of the path down more than tenfold in eight runs, the run-up
    (whose errors are free) starting the motion before the first point."""
    dt, run_up = 0.03, 30
    points = np.vstack([np.repeat(POINTS[:1], run_up, axis=0), POINTS])
    references = np.vstack([np.repeat(REFERENCES[:1], run_up, axis=0), REFERENCES])
    learning = IterativeLearning(points, references, np.repeat(MODEL[None], len(points), axis=0), LOW, HIGH,
                                 smoothing=0, lead_in=run_up, mode=(1.3 * 1.05, 0.06), dt=dt)
    maxima = []
    for _ in range(8):
        commands = learning.commands()
        measured = run_resonant(commands, dt=dt)
        maxima.append(float(np.max(np.abs(measured[run_up:] - POINTS))))
        learning.update(measured)
    assert maxima[0] > 0.01
    assert maxima[-1] < maxima[0] / 10, maxima
    assert all(b < a * 1.05 for a, b in zip(maxima, maxima[1:])), maxima      # monotone, near enough
    run_up_commands = learning.commands()[:run_up]
    assert np.ptp(run_up_commands, axis=0).max() > 0.01      # the motion starts within the run-up (N)
    assert learning.delay is not None and 0 <= learning.delay <= 2


# -- a load within a learned run (LoadOnRepeatedRun) -------------------------------------------------------
DT, RUN_UP_MODE, MODE = 0.03, 30, (1.3 * 1.05, 0.06)      # the mode as a ring-down would measure it, 5 % off
LOAD = np.array([-0.006, 0.016, -0.003])                   # [m] in the frame of the azimuth (x radial)
LOAD_ON = RUN_UP_MODE + 25                                  # the row the mass is put on


def learned(runs: int = 4) -> IterativeLearning:
    points = np.vstack([np.repeat(POINTS[:1], RUN_UP_MODE, axis=0), POINTS])
    references = np.vstack([np.repeat(REFERENCES[:1], RUN_UP_MODE, axis=0), REFERENCES])
    learning = IterativeLearning(points, references, np.repeat(MODEL[None], len(points), axis=0), LOW, HIGH,
                                 smoothing=0, lead_in=RUN_UP_MODE, mode=MODE, dt=DT)
    for _ in range(runs):
        learning.update(run_resonant(learning.commands(), dt=DT))
    return learning


def loaded_run(learning: IterativeLearning, compensate: bool, off: int | None = None, cancel_ringing: float = 1.0,
               drop_every: int = 0, on: int = LOAD_ON, carried=None, loaded_frequency=None, fit_mode=False,
               slew=np.inf, rate=None, hanging_scale=None, pendulum=False, offset_free=False):
    """One run with the load put on at row `on` (-1: on the arm at rest before the run, the watch told of
    it as `carried`), taken off at `off`: (measured, events, watch, commands). `loaded_frequency` [Hz]:
    the arm's mode while it carries the load; `fit_mode`: the watch told the learning's mode, to fit the
    loaded one; `slew` the arm's actuators' speed [input unit/s]; `rate` [input unit a sample]: the
    compensation sent within it (command_within_rate, the watch told what went out); `hanging_scale`: the load
    a mass that scales the tip's distance from the axis by this (ResonantArm's scale) instead of LOAD;
    `pendulum`, `offset_free`: the watch's."""
    points = learning.points
    azimuth = np.arctan2(points[:, 1] - ORIGIN[1], points[:, 0] - ORIGIN[0])
    watch = LoadOnRepeatedRun(learning.expected_positions(), points, learning.step_response(), 0.004, 3,
                              axis_xy=ORIGIN[:2], change_window=int(round(1 / (MODE[0] * DT))),
                              cancel_ringing=cancel_ringing, expected_change=learning.expected_change(),
                              first_row=RUN_UP_MODE, carried=carried,
                              mode=(*learning.mode, learning.delay or 0, DT) if fit_mode else None,
                              pendulum=pendulum, offset_free=offset_free)
    planned = learning.commands()
    arm = ResonantArm(planned[0], dt=DT, loaded_frequency=loaded_frequency, slew=slew)
    if on < 0:
        arm.x = arm.x + rotate_about_z(LOAD, azimuth[0])      # settled under the load before the run
    measured, events, sent = np.zeros((len(points), 3)), [], np.zeros_like(planned)
    rng = np.random.default_rng(1)
    start = on
    for k in range(len(points)):
        on = start <= k < (off if off is not None else len(points))
        if compensate and watch.onsets and rate is not None:
            sent[k], delivered = learning.command_within_rate(k, watch.compensation(k), watch.sent[k - 1],
                                                              sent[k - 1], rate)
            watch.deliver(k, delivered)
        else:
            sent[k] = learning.command_at(k, watch.compensation(k)) if compensate and watch.onsets else planned[k]
        if hanging_scale is not None:
            measured[k] = arm.step(sent[k], scale=hanging_scale if on else None)
        else:
            measured[k] = arm.step(sent[k], rotate_about_z(LOAD, azimuth[k]) if on else np.zeros(3))
        seen = measured[k] + rng.normal(0, 2e-4, 3)
        if drop_every and k % drop_every == 0:
            seen[:] = np.nan                           # a dropped camera frame
        events += [(k, kind) for kind, _, _ in watch.observe(k, seen)]
    return measured, events, watch, sent


def test_the_expected_positions_of_a_run_follow_the_change_the_learning_made():
    learning = learned(2)
    before = run_resonant(learning.commands(), dt=DT)      # what run 3 measures: where expected_positions() says
    expected = learning.expected_positions()
    learning.update(before)
    after = run_resonant(learning.commands(), dt=DT)
    change = np.max(np.abs(after - before))
    assert change > 0.002
    # (not exact: the model's 20 % gain error and mixed axes, the lag; the last run's positions alone: 1.0)
    assert np.max(np.abs(learning.expected_positions() - after)) < 0.6 * change
    assert np.max(np.abs(expected - before)) < 0.5 * np.max(np.abs(before - run_resonant(learned(1).commands(), dt=DT)))


def test_a_load_in_a_learned_run_is_detected_within_a_few_samples_and_its_offset_and_ringing_cancelled():
    learning = learned()
    clean, quiet, _, _ = loaded_run(learning, compensate=True, off=0)      # no load at all: nothing seen
    assert quiet == []
    measured, events, watch, sent = loaded_run(learning, compensate=True)
    uncompensated, _, _, _ = loaded_run(learning, compensate=False)
    assert [kind for _, kind in events] == [LOAD_DETECTED, LOAD_COMPENSATED], events
    detected = events[0][0]
    # the load moves the tip through the mode (a few mm a sample at first): seen `consecutive` (3) samples
    # after the uncompensated tip is twice the allowed error (4 mm) off
    rises = np.flatnonzero(np.linalg.norm(uncompensated - clean, axis=1) > 0.008)[0]
    assert LOAD_ON < detected <= rises + 2, (detected, rises)
    static = np.linalg.norm(LOAD)
    # the fitted displacement, in the azimuth's frame, is the load's (the model's gain error left in)
    assert np.linalg.norm(watch.displacement - LOAD) < 0.2 * static, watch.displacement
    error = np.linalg.norm(measured - clean, axis=1)[detected + 5:]
    error_open = np.linalg.norm(uncompensated - clean, axis=1)[detected + 5:]
    assert error.max() < 0.6 * error_open.max()            # the first swing, smaller (15.6 against 31.7 mm)
    # a period on, the ringing cancelled and the offset taken off up to the model's gain error (7.7 against 28 mm)
    assert error[30:].max() < 0.35 * error_open[30:].max()
    assert np.all(sent >= LOW) and np.all(sent <= HIGH)


def test_cancelling_the_ringing_beats_the_static_offset_alone_and_a_dropped_frame_neither_counts_nor_resets():
    learning = learned()
    clean, _, _, _ = loaded_run(learning, compensate=True, off=0)
    ringing, events, _, _ = loaded_run(learning, compensate=True, cancel_ringing=0.0)
    cancelled, dropped_events, _, _ = loaded_run(learning, compensate=True, drop_every=3)
    detected = events[0][0]
    assert dropped_events[0][1] == LOAD_DETECTED and dropped_events[0][0] <= detected + 2
    late_static = np.linalg.norm(ringing - clean, axis=1)[detected + 20:].max()
    late_cancelled = np.linalg.norm(cancelled - clean, axis=1)[detected + 20:].max()
    assert late_cancelled < 0.5 * late_static


def test_a_load_that_lowers_the_mode_is_compensated_through_the_loaded_mode():
    """The mass lowers the arm's mode (1.3 Hz -> 0.94, as 10 g on the twin): compensated through the free
    arm's mode the tip still rings a second after the detection; with the loaded mode fitted (its
    frequency found within 5 % of the true one by a plan from the fit alone) the ringing left is at most
    half of that, the first swing smaller, and a load that leaves the mode as it was keeps the free arm's.
    The offset-free plan feeds the fit's misfit back, and the fit, reading a loop that takes up what it
    misses, settles lower (0.60 for 0.69 here): the ringing left is smaller still."""
    learning = learned()
    clean, _, _, _ = loaded_run(learning, compensate=True, off=0)
    free, events, _, _ = loaded_run(learning, compensate=True, loaded_frequency=0.94)
    fitted, fitted_events, watch, sent = loaded_run(learning, compensate=True, loaded_frequency=0.94, fit_mode=True)
    detected = events[0][0]
    assert [kind for _, kind in fitted_events] == [LOAD_DETECTED, LOAD_COMPENSATED], fitted_events
    assert fitted_events[0][0] == detected
    true_fraction = 0.94 / MODE[0]      # the learning's mode (the ring-down's, 5 % off the arm's 1.3 Hz)
    assert abs(watch.frequency_fraction - true_fraction) < 0.05 + 1e-9, watch.frequency_fraction

    def ringing(measured):   # [m] a second on: the largest swing about the mean (what is left of the offset
        late = (measured - clean)[detected + 30:]      # is the model's gain error, the same either way)
        return np.linalg.norm(late - late.mean(axis=0), axis=1).max()

    assert ringing(fitted) < 0.5 * ringing(free), (ringing(fitted), ringing(free))      # 7.0 against 20.4 mm
    anchored, anchored_events, _, anchored_sent = loaded_run(learning, compensate=True, loaded_frequency=0.94,
                                                             fit_mode=True, offset_free=True)
    assert anchored_events == fitted_events
    assert ringing(anchored) < ringing(fitted), (ringing(anchored), ringing(fitted))     # 6.1 against 7.0 mm
    assert np.all(anchored_sent >= LOW) and np.all(anchored_sent <= HIGH)
    first_free = np.linalg.norm(free - clean, axis=1)[detected + 5:].max()
    assert np.linalg.norm(fitted - clean, axis=1)[detected + 5:].max() < first_free    # 14.0 against 23.9 mm
    assert np.all(sent >= LOW) and np.all(sent <= HIGH)
    _, _, same, _ = loaded_run(learning, compensate=True, fit_mode=True)     # the mode unchanged by the load
    assert same.frequency_fraction >= 0.9, same.frequency_fraction


def test_the_loaded_modes_search_left_for_after_the_next_command_leaves_what_observe_alone_would():
    """In clock pace the loaded mode's search (a fit per mode: most of a row's work) runs after the next
    command is out (`mode_search_beside`, search_mode), so the command goes through the mode the row
    before chose. The reference: the same watch doing all of a row in observe, fed the same samples: with
    search_mode run before the next compensation the two hold the same onsets, steps, gain and mode and send
    the same compensation at every row; observe alone leaves the mode where it was."""
    learning = learned()
    points = learning.points

    def watch_of(beside: bool) -> LoadOnRepeatedRun:
        watch = LoadOnRepeatedRun(learning.expected_positions(), points, learning.step_response(), 0.004, 3,
                                  axis_xy=ORIGIN[:2], change_window=int(round(1 / (MODE[0] * DT))),
                                  expected_change=learning.expected_change(), first_row=RUN_UP_MODE,
                                  mode=(*learning.mode, learning.delay or 0, DT), pendulum=True)
        watch.mode_search_beside = beside
        return watch

    whole, beside, unsearched = watch_of(False), watch_of(True), watch_of(True)
    planned = learning.commands()
    arm = ResonantArm(planned[0], dt=DT, loaded_frequency=0.94)
    rng = np.random.default_rng(1)
    searched_rows, fractions, gains = 0, set(), set()
    for k in range(len(points)):
        wanted = [watch.compensation(k) if watch.onsets else np.zeros(3) for watch in (whole, beside, unsearched)]
        np.testing.assert_allclose(wanted[1], wanted[0], atol=1e-12, err_msg=f"row {k}")
        seen = arm.step(learning.command_at(k, wanted[0]) if whole.onsets else planned[k],
                        scale=0.55 if k >= LOAD_ON else None) + rng.normal(0, 2e-4, 3)    # a hanging mass
        for watch in (whole, beside, unsearched):
            watch.observe(k, seen)
        searched_rows += beside.search_mode()
        assert beside.onsets == whole.onsets, k
        np.testing.assert_allclose(beside.steps, whole.steps, atol=1e-12, err_msg=f"row {k}")
        assert beside.correction_gain == whole.correction_gain and beside.frequency_fraction == whole.frequency_fraction
        fractions.add(whole.frequency_fraction)
        gains.add(whole.correction_gain)
    # the search ran, chose, and the gain it starts from moved with the fit
    assert searched_rows > 10 and len(fractions) > 1 and len(gains) > 10, (searched_rows, fractions, len(gains))
    assert unsearched.frequency_fraction == 1.0 and whole.frequency_fraction < 0.9, whole.frequency_fraction


def test_the_responses_prepared_after_a_command_are_the_ones_the_next_rows_fits_read():
    """LoadOnRepeatedRun.prepare builds, after a command, the responses the next rows' fits will read (the
    tied fit's per gain and onset candidate, the loaded modes'), within a time budget. The reference: the
    same watch without it, fed the same samples: the same fit at every row (a cache, the same numbers);
    the first tied fit after a prepare with time enough builds nothing of its own; no time, nothing built;
    a budget of a few clock readings, at most that many."""
    learning = learned()
    points = learning.points

    def watch_of() -> LoadOnRepeatedRun:
        return LoadOnRepeatedRun(learning.expected_positions(), points, learning.step_response(), 0.004, 3,
                                 axis_xy=ORIGIN[:2], change_window=int(round(1 / (MODE[0] * DT))),
                                 expected_change=learning.expected_change(), first_row=RUN_UP_MODE,
                                 mode=(*learning.mode, learning.delay or 0, DT), pendulum=True,
                                 pendulum_length=0.5)

    plain, prepared = watch_of(), watch_of()
    planned = learning.commands()
    arm = ResonantArm(planned[0], dt=DT, loaded_frequency=0.94)
    rng = np.random.default_rng(2)
    built, own_builds_after_prepare, tied_rows = [], [], 0
    for k in range(len(points)):
        wanted = [watch.compensation(k) if watch.onsets else np.zeros(3) for watch in (plain, prepared)]
        np.testing.assert_array_equal(wanted[1], wanted[0], err_msg=f"row {k}")
        if prepared.onsets:
            assert prepared.prepare(until=-np.inf) == 0          # no time: nothing built
            built.append(prepared.prepare(until=np.inf))
        seen = arm.step(learning.command_at(k, wanted[0]) if plain.onsets else planned[k],
                        scale=0.55 if k >= LOAD_ON else None) + rng.normal(0, 2e-4, 3)
        cached = len(prepared._regressors)
        plain.observe(k, seen)
        prepared.observe(k, seen)
        if built and built[-1] > 0:
            own_builds_after_prepare.append(len(prepared._regressors) - cached)
        tied_rows += plain._tied_fit
        assert prepared.onsets == plain.onsets and prepared._tied_fit == plain._tied_fit, k
        np.testing.assert_array_equal(prepared.steps, plain.steps, err_msg=f"row {k}")
        assert prepared.correction_gain == plain.correction_gain
        assert prepared.frequency_fraction == plain.frequency_fraction
    assert tied_rows >= 3 and sum(built) > 50, (tied_rows, built)
    assert own_builds_after_prepare and own_builds_after_prepare[0] == 0, own_builds_after_prepare
    fresh = watch_of()
    fresh.onsets, fresh._candidates, fresh._choose_until = [LOAD_ON], [LOAD_ON - 1, LOAD_ON], LOAD_ON + 4
    readings = iter(range(100))
    assert fresh.prepare(until=3, clock=lambda: next(readings)) == 4     # readings 0..3 within, 4 past it


def test_the_offset_free_plan_starts_from_where_the_tip_is_and_only_through_a_fitted_mode():
    """A mass hanging at the tip, its pendulum and loaded mode fitted (mu 0.03): the plan anchored at the
    latest row's misfit leaves less than half the swing a second on that the plan from the fit alone does
    (5.7 against 27.0 mm) and a smaller first swing (9.9 against 27.0); without a mode to fit the watch
    plans through the learning's step response, and the anchor would feed a misfit ringing at the mode's
    error back: the plan is the fit's alone, the same either way."""
    learning = learned()
    clean, _, _, _ = loaded_run(learning, compensate=True, off=0)
    runs = {flag: loaded_run(learning, compensate=True, hanging_scale=0.55, pendulum=True, fit_mode=True,
                             cancel_ringing=0.03, offset_free=flag) for flag in (True, False)}
    detected = runs[True][1][0][0]
    assert runs[False][1][0][0] == detected

    def error(flag, start):
        return np.linalg.norm(runs[flag][0] - clean, axis=1)[detected + start:].max()

    assert error(True, 30) < 0.5 * error(False, 30), (error(True, 30), error(False, 30))
    assert error(True, 5) < error(False, 5), (error(True, 5), error(False, 5))
    assert not runs[True][2].static_only and np.all(runs[True][3] >= LOW) and np.all(runs[True][3] <= HIGH)
    through_lag = [loaded_run(learning, compensate=True, loaded_frequency=0.94, offset_free=flag)[3]
                   for flag in (True, False)]
    assert np.array_equal(through_lag[0], through_lag[1])


def test_a_compensation_sent_no_faster_than_the_actuators_turn_is_modelled_as_the_arm_gets_it():
    """Actuators that slew at a limited speed (the AX-12 at its top speed: 0.37 N a sample on the twin)
    deliver only part of a large step within a sample. Asked for the whole step, the arm lags the watch's
    model of it and the shortfall reads as more load; sent within the rate and the watch told what went
    out (command_within_rate, deliver), the fit stays on the load. Every compensated command within the
    rate of the one before (the path's own steps are within it here)."""
    learning = learned()
    slew = 2.0        # [input unit/s]: 0.06 a sample (the path's own steps up to 0.053; the load's inputs ~0.25)
    _, events, asked_watch, _ = loaded_run(learning, compensate=True, slew=slew, cancel_ringing=0.1)
    _, within_events, watch, sent = loaded_run(learning, compensate=True, slew=slew, cancel_ringing=0.1,
                                               rate=slew * DT)
    detected = within_events[0][0]
    assert within_events[0][1] == LOAD_DETECTED and detected == events[0][0]
    steps = np.abs(np.diff(sent[detected:], axis=0))
    assert steps.max() <= slew * DT * (1 + 1e-6), steps.max()
    # the fitted load: within 25 % of the true one sent within the rate; asked beyond it, further off
    off_within = np.linalg.norm(watch.displacement - LOAD)
    off_asked = np.linalg.norm(asked_watch.displacement - LOAD)
    assert off_within < 0.25 * np.linalg.norm(LOAD) and off_within < 0.5 * off_asked, (off_within, off_asked)
    with pytest.raises(ValueError, match="rate"):
        learning.command_within_rate(detected, np.zeros(3), np.zeros(3), sent[detected], 0.0)
    with pytest.raises(ValueError, match="finite"):
        watch.deliver(detected, [np.nan, 0.0, 0.0])


def test_a_mass_hanging_at_the_tip_is_fitted_as_the_stiffer_arm_it_makes():
    """A mass at the tip of an arm hanging along gravity pulls the tip toward the axis by a fraction of its
    distance from it and makes every input's move that much smaller (the pendulum's restoring moment;
    ResonantArm's scale 0.55, the twin's 10 g: 0.53-0.56). With `pendulum` the watch takes the gain from
    the fitted radial displacement and the circle's 50 mm radius: the gain within 0.05, the displacement
    within 10 % of the -22.5 mm the scale makes; taken as a displacement alone (unit gain) the fit reads the
    shortfall of its corrections as more load (over 1.5 times it) and the tip stays no nearer (a second
    on; the first swing is what the detection leaves, about the same either way)."""
    learning = learned()
    clean, _, _, _ = loaded_run(learning, compensate=True, off=0)
    plain, events, plain_watch, _ = loaded_run(learning, compensate=True, hanging_scale=0.55, cancel_ringing=0.1)
    fitted, fitted_events, watch, sent = loaded_run(learning, compensate=True, hanging_scale=0.55, cancel_ringing=0.1,
                                                    pendulum=True)
    assert [kind for _, kind in fitted_events] == [LOAD_DETECTED, LOAD_COMPENSATED], fitted_events
    detected = fitted_events[0][0]
    assert detected == events[0][0]
    true = -(1 - 0.55) * 0.05                     # [m] radial: the circle's radius about the axis, scaled
    assert abs(watch.correction_gain - 0.55) < 0.05, watch.correction_gain
    assert abs(watch.displacement[0] - true) < 0.1 * abs(true), watch.displacement
    assert plain_watch.correction_gain == 1.0 and plain_watch.displacement[0] < 1.5 * true, plain_watch.displacement
    error = np.linalg.norm(fitted - clean, axis=1)[detected + 5:]
    error_plain = np.linalg.norm(plain - clean, axis=1)[detected + 5:]
    assert error.max() <= error_plain.max(), (error.max(), error_plain.max())      # 17.7 against 18.8 mm
    # a second on: 12.4 against 12.7 mm (15.9 before the onsets were compared over the same rows)
    assert error[25:].max() <= error_plain[25:].max()
    assert np.all(sent >= LOW) and np.all(sent <= HIGH)


def test_the_hanging_mass_is_fitted_at_the_gain_its_own_fit_gives_not_the_row_befores():
    """The deviations a fit reads depend on the correction gain (d = X_meas - X_expected - g H c) and the
    gain on the fit (g = 1 + D_r / r). Fitted at the row before's gain, the two were one step of an
    iteration whose slope is -(1 - g) / g under the static correction: below g = 0.5 a gain off the data's
    (as the tied fit's hand-over left it on the twin's graph, 0.38 for 0.54) alternated from row to row
    (the twin graph's ring-ups, 2026-12-25; here, the rows before keeping the deviations of their own gain,
    it crept back, 0.34, 0.35, 0.37 ...). Data made here with a known gain and displacement, through
    the watch's own response model (noise-free), the gain set off it at one row: the next row's fit gives
    both back exactly, and the static correction -R D / g goes out from then on."""
    n, radius, true_gain, put = 70, 0.06, 0.4, 12
    azimuth = np.pi * np.arange(n) / n                     # half a circle about the axis
    points = np.c_[radius * np.cos(azimuth), radius * np.sin(azimuth), np.full(n, -0.5)]
    step = 1.0 - 0.6 ** np.arange(n)                       # the arm's step response (first order, s(0) = 0)
    load = np.array([(true_gain - 1.0) * radius, 0.003, 0.002])   # [m] azimuth frame: radial, tangential, axial
    watch = LoadOnRepeatedRun(points, points, step, allowed_error=0.002, consecutive=2, cancel_ringing=0.0,
                              pendulum=True, correction_gains=(0.3, 1.0))
    h = np.diff(np.concatenate([[0.0], step]))
    load_response = np.zeros((n, 3))                       # the load's step from `put` on, through h
    for k in range(put, n):
        load_response[k] = sum(h[k - j] * rotate_about_z(load, azimuth[j]) for j in range(put, k + 1))
    gains = []
    for k in range(n):
        if watch.onsets:
            watch.compensation(k)
        sent_response = sum(h[k - j] * watch.sent[j] for j in range(k + 1))
        watch.observe(k, points[k] + load_response[k] + true_gain * sent_response)
        if k == put + 8:
            watch.correction_gain = 0.7
        gains.append(watch.correction_gain)
    assert watch.onsets == [put] and not watch.static_only, (watch.onsets, watch.static_only)
    assert np.allclose(gains[put + 9:], true_gain, atol=1e-9), np.round(gains[put:], 3)
    assert np.allclose(watch.displacement, load, atol=1e-9), watch.displacement
    static = [-rotate_about_z(load, azimuth[k]) / true_gain for k in range(put + 10, n)]   # -R D / g
    assert np.allclose(watch.sent[put + 10:], static, atol=1e-9)


def test_a_compensation_plan_that_rings_up_falls_back_to_the_held_static_correction():
    """With almost no regularisation (mu 1e-6; 1e-4 rang up too until the hanging mass's gain was fitted at
    the deviations it gives, 2026-12-25) the plan's corrections grow from sample to sample; once it
    asks more than PLAN_DIVERGED times the static correction a period after the onset, the static one alone,
    its displacement and gain held, is sent for the rest of the load (an event says so), not a plan that
    keeps growing."""
    learning = learned()
    _, events, watch, _ = loaded_run(learning, compensate=True, hanging_scale=0.55, cancel_ringing=1e-6, pendulum=True)
    tripped = watch.static_from
    assert watch.static_only and (tripped, LOAD_COMPENSATED) in events, (tripped, events)
    assert tripped - events[0][0] >= watch.change_window
    held, gain = watch._held
    in_frame = np.einsum("kji,kj->ki", watch._R[tripped:], watch.sent[tripped:])   # R^T sent: the azimuth frame
    assert np.allclose(in_frame, -held / gain, atol=1e-12), in_frame[:3]
    _, _, stable, _ = loaded_run(learning, compensate=True, hanging_scale=0.55, cancel_ringing=0.03, pendulum=True)
    assert not stable.static_only


def test_an_arm_hangs_with_its_axis_within_18_degrees_of_gravity():
    def turned(deg):    # the clamp turned about x
        a = np.radians(deg)
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    down = [0.0, 0.0, 9.81]                     # the twin's: z runs down the hanging arm
    assert hanging(down, np.eye(3)) and not hanging([0, 0, -9.81], np.eye(3))      # upright: not hanging
    assert hanging(down, turned(17.0)) and not hanging(down, turned(19.0))
    assert not hanging(down, turned(90.0)) and not hanging([0, 0, 0], np.eye(3))
    assert hanging([0, 0, -9.81], turned(180.0))            # a clamp turned over, gravity along -z


def test_the_load_residual_bound_meets_the_closed_form_of_a_late_static_step():
    """On an undamped mode a step load answered by the static step n samples late leaves the load's swing
    ringing at 2 sin(pi f n dt) of its size (the two steps' responses, phasors n dt apart); a plan that
    cancels the ringing (mu 1) leaves less, with corrections beyond the static size, and less still the
    freer it is (mu 0.1)."""
    for frequency, detected, delay in ((0.94, 3, 2), (1.3, 2, 0), (0.5, 5, 1)):
        error, correction = load_residual_bound(frequency, 0.0, delay, 0.03, detected, np.inf, rows=600)
        n = detected + 1 + delay
        amplitude = 2 * np.sin(np.pi * frequency * n * 0.03)
        # the largest of the samples of a ring of that amplitude: within (pi f dt)^2 / 2 of its peak
        assert amplitude * (1 - (np.pi * frequency * 0.03) ** 2 / 2) <= error <= amplitude + 1e-9
        assert correction == pytest.approx(1.0)
    static = load_residual_bound(0.92, 0.09, 2, 0.03, 2, np.inf)[0]
    cancelled, size = load_residual_bound(0.92, 0.09, 2, 0.03, 2, 1.0)
    freer, larger = load_residual_bound(0.92, 0.09, 2, 0.03, 2, 0.1)
    assert freer < cancelled < static and 1.0 < size < larger
    with pytest.raises(ValueError):
        load_residual_bound(0.0, 0.1, 2, 0.03, 2, 1.0)


def test_a_removed_load_takes_the_compensation_back_to_the_learned_commands():
    learning = learned()
    off = LOAD_ON + 40
    measured, events, watch, sent = loaded_run(learning, compensate=True, off=off)
    kinds = [kind for _, kind in events]
    assert kinds[:2] == [LOAD_DETECTED, LOAD_COMPENSATED] and kinds[-1] == LOAD_REMOVED, events
    assert off <= events[-1][0] <= off + 25     # seen over a mode's period: 20 samples late
    # back toward the learned commands (what is left: the cancellation of the removal's own ringing)
    assert not watch.loaded and np.linalg.norm(watch.sent[-1]) < 0.35 * np.linalg.norm(LOAD)
    assert np.max(np.abs(sent[-1] - learning.commands()[-1])) < 0.1      # [N]


def test_a_load_watch_refuses_shapes_and_settings_it_cannot_use():
    with pytest.raises(ValueError, match="expected"):
        LoadOnRepeatedRun(np.zeros((5, 3)), np.zeros((6, 3)), np.ones(6))
    with pytest.raises(ValueError, match="allowed_error"):
        LoadOnRepeatedRun(np.zeros((6, 3)), np.zeros((6, 3)), np.ones(6), allowed_error=0.0)
    with pytest.raises(ValueError, match="cancel_ringing"):
        LoadOnRepeatedRun(np.zeros((6, 3)), np.zeros((6, 3)), np.ones(6), cancel_ringing=-1.0)
    with pytest.raises(ValueError, match="expected_change"):
        LoadOnRepeatedRun(np.zeros((6, 3)), np.zeros((6, 3)), np.ones(6), expected_change=np.zeros((5, 3)))
    with pytest.raises(ValueError, match="mode needs"):
        LoadOnRepeatedRun(np.zeros((6, 3)), np.zeros((6, 3)), np.ones(6), mode=(0.0, 0.1, 0, 0.03))
    with pytest.raises(ValueError, match="mode needs"):
        LoadOnRepeatedRun(np.zeros((6, 3)), np.zeros((6, 3)), np.ones(6), mode=(1.3, 0.1, 0, 0.03),
                          loaded_frequencies=(0.5, 1.2))
    with pytest.raises(ValueError, match="correction_gains"):
        LoadOnRepeatedRun(np.zeros((6, 3)), np.zeros((6, 3)), np.ones(6), correction_gains=(1.2, 1.5))
    with pytest.raises(ValueError, match="correction_gains"):
        LoadOnRepeatedRun(np.zeros((6, 3)), np.zeros((6, 3)), np.ones(6), correction_gains=(0.5, 0.4))


def test_a_load_the_run_before_ended_with_is_compensated_from_the_first_row_of_the_next():
    learning = learned()
    clean, _, _, _ = loaded_run(learning, compensate=True, off=0)
    _, _, watch, _ = loaded_run(learning, compensate=True)                 # the run the load came in
    carried, events, next_watch, sent = loaded_run(learning, compensate=True, on=-1, carried=watch.displacement)
    uncompensated, _, _, _ = loaded_run(learning, compensate=False, on=-1)
    assert [kind for _, kind in events] == [], events                      # known: no detection, no change
    assert next_watch.loaded and np.linalg.norm(next_watch.displacement - LOAD) < 0.2 * np.linalg.norm(LOAD)
    error = np.linalg.norm(carried - clean, axis=1)[RUN_UP_MODE:]
    error_open = np.linalg.norm(uncompensated - clean, axis=1)[RUN_UP_MODE:]
    assert error.max() < 0.5 * error_open.min() < error_open.max()         # along the whole path
    assert np.all(sent >= LOW) and np.all(sent <= HIGH)
    # taken off in that run: seen as a change, the compensation back
    _, events, gone, _ = loaded_run(learning, compensate=True, on=-1, off=RUN_UP_MODE + 20, carried=watch.displacement)
    assert [kind for _, kind in events][-1] == LOAD_REMOVED and not gone.loaded, events


def test_a_change_is_dated_by_comparing_every_onset_over_the_same_rows():
    """At the detection the watch chooses the load's onset among the rows before the first exceedance. Each
    candidate must be judged over the same rows (a later onset's rows before it count with the step's
    response 0): judged from itself on, the latest onset fitted its one row exactly, whatever the size (on
    the twin's rod a 45 mm sag read as 185 mm at the detection). The onset chosen at the detection row is
    within a row of where the mass went on, and the displacement then within 30 % of the load."""
    learning = learned()
    points = learning.points
    azimuth = np.arctan2(points[:, 1] - ORIGIN[1], points[:, 0] - ORIGIN[0])
    watch = LoadOnRepeatedRun(learning.expected_positions(), points, learning.step_response(), 0.004, 1,
                              axis_xy=ORIGIN[:2], change_window=int(round(1 / (MODE[0] * DT))), cancel_ringing=1.0,
                              expected_change=learning.expected_change(), first_row=RUN_UP_MODE)
    planned = learning.commands()
    arm = ResonantArm(planned[0], dt=DT)
    at_detection = None
    for k in range(len(points)):
        command = learning.command_at(k, watch.compensation(k)) if watch.onsets else planned[k]
        load = rotate_about_z(LOAD, azimuth[k]) if k >= LOAD_ON else np.zeros(3)
        events = watch.observe(k, arm.step(command, load))
        if any(kind == LOAD_DETECTED for kind, _, _ in events):
            at_detection = (k, list(watch.onsets), watch.displacement.copy())
            break
    assert at_detection is not None
    k, onsets, displacement = at_detection
    assert k > LOAD_ON + 1                                  # a few rows of the swing before it is seen
    assert abs(onsets[0] - LOAD_ON) <= 1, (onsets, LOAD_ON)
    assert np.linalg.norm(displacement - LOAD) < 0.3 * np.linalg.norm(LOAD), displacement


def test_a_compensation_beyond_the_actuators_rate_is_allocated_input_by_input():
    """command_within_rate(allocate=True): every input within the rate of the command before and within the
    limits, and the tip's move through the Jacobian nearer the one asked than scaling the whole step back
    along its direction (which stops where the first input reaches its rate); a step within the rate is
    command_at's own."""
    learning = IterativeLearning(POINTS, REFERENCES, np.repeat(MODEL[None], N, axis=0), LOW, HIGH)
    k, previous = 10, learning.command_at(10, np.zeros(3))
    rate = 0.05
    asked = np.array([0.02, -0.03, 0.01])        # [m]: inputs of up to about 0.5 N, ten times the rate
    scaled, scaled_delivered = learning.command_within_rate(k, asked, np.zeros(3), previous, rate)
    allocated, delivered = learning.command_within_rate(k, asked, np.zeros(3), previous, rate, allocate=True)
    for command in (scaled, allocated):
        assert np.all(np.abs(command - previous) <= rate * (1 + 1e-9)) and np.all(command >= LOW) and np.all(command <= HIGH)
    wanted = learning.command_at(k, asked)       # the command without the rate, and its move through the map
    shortfall = MODEL @ (allocated - wanted)
    # what it says went out: the asked less the allocated command's shortfall from the wanted one's move
    np.testing.assert_allclose(delivered, asked + shortfall, atol=1e-12)
    assert np.linalg.norm(shortfall) < np.linalg.norm(MODEL @ (scaled - wanted)) - 1e-4
    small = np.array([1e-4, 0.0, 0.0])
    within, said = learning.command_within_rate(k, small, np.zeros(3), previous, rate, allocate=True)
    assert np.all(np.abs(within - previous) <= rate)
    np.testing.assert_allclose(within, learning.command_at(k, small))
    np.testing.assert_allclose(said, small)


def test_a_learning_record_round_trips_and_a_damaged_one_is_refused(tmp_path):
    """save_learning_record / load_learning_record: what the planner writes of a learned run with a load
    (the learner's path, Jacobians and corrections, the commands sent, the measured tip, the watch's settings
    and fit) comes back as written; a record with a missing key, a wrong shape, a non-finite command or
    another version is refused with the reason."""
    from contarm_planner.learning import load_learning_record, save_learning_record

    learning = learned()
    measured, events, watch, sent = loaded_run(learning, compensate=True, fit_mode=True)
    path = tmp_path / "record.npz"
    save_learning_record(path, learning, watch, sent, measured, "test_arm")
    record = load_learning_record(path)
    np.testing.assert_array_equal(record["commands"], sent)
    np.testing.assert_array_equal(record["jacobians"], learning.jacobians)
    np.testing.assert_array_equal(record["offsets"], learning.offsets)
    np.testing.assert_array_equal(record["onsets"], watch.onsets)
    assert record["config"] == "test_arm" and record["lead_in"] == learning.lead_in
    assert record["mode_frequency"] == learning.mode[0] and record["allowed_error"] == watch.allowed_error
    with pytest.raises(ValueError, match="commands"):
        save_learning_record(tmp_path / "short.npz", learning, watch, sent[:-1], measured, "test_arm")
    assert "command_stamps" not in record     # the timing is optional (records written before it had none)
    # with its timing: the stamps and samples come back as written; a damaged one is refused
    n = len(measured)
    timing = {"watched": measured, "command_stamps": np.arange(n, dtype=np.int64) * 30_000_000,
              "send_lateness": np.full(n, 0.001), "in_time": np.arange(n) % 7 != 3,
              "sample_stamps": np.arange(n, dtype=np.int64) * 30_000_000 + 5_000_000, "sample_positions": measured}
    save_learning_record(tmp_path / "timed.npz", learning, watch, sent, measured, "test_arm", timing=timing)
    timed = load_learning_record(tmp_path / "timed.npz")
    for key, value in timing.items():
        np.testing.assert_array_equal(timed[key], value)
    with pytest.raises(ValueError, match="command_stamps do not increase"):
        save_learning_record(tmp_path / "t2.npz", learning, watch, sent, measured, "test_arm",
                             timing={**timing, "command_stamps": timing["command_stamps"][::-1].copy()})
    with pytest.raises(ValueError, match="sample_positions has shape"):
        save_learning_record(tmp_path / "t3.npz", learning, watch, sent, measured, "test_arm",
                             timing={**timing, "sample_positions": measured[:-1]})

    def damaged(name, **changes):
        with np.load(path) as data:
            values = {key: data[key] for key in data.files}
        values.update(changes)
        for key in [k for k, v in changes.items() if v is None]:
            del values[key]
        out = tmp_path / name
        np.savez(out, **values)
        return out

    with pytest.raises(ValueError, match="without jacobians"):
        load_learning_record(damaged("a.npz", jacobians=None))
    with pytest.raises(ValueError, match="points has shape"):
        load_learning_record(damaged("b.npz", points=record["points"][:-1]))
    bad = sent.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="commands is not finite"):
        load_learning_record(damaged("c.npz", commands=bad))
    with pytest.raises(ValueError, match="version"):
        load_learning_record(damaged("d.npz", version=99))
    (tmp_path / "e.npz").write_bytes(b"not a record")
    with pytest.raises(ValueError, match="not a learning record"):
        load_learning_record(tmp_path / "e.npz")


def test_the_batched_two_parameter_least_squares_is_numpys_for_each_system():
    """The tied fit's batched 2-parameter least squares (Cramer on the normal equations where they are
    well conditioned, lstsq where not) against np.linalg.lstsq one system at a time: random systems,
    one with two parallel columns (rank 1: the minimum-norm solution) and one of zeros."""
    rng = np.random.default_rng(3)
    M = rng.normal(size=(6, 12, 2))
    y = rng.normal(size=(6, 12))
    M[4, :, 1] = 2.0 * M[4, :, 0]          # rank deficient
    M[5] = 0.0                             # nothing to fit
    got = _least_squares_2_batch(M, y)
    for i in range(len(M)):
        assert np.allclose(got[i], np.linalg.lstsq(M[i], y[i], rcond=None)[0], rtol=1e-10, atol=1e-12), i
    assert np.all(np.isfinite(got))
