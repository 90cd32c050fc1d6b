"""Iterative learning control (contarm_planner.learning) on a plant simulated here, not the model's.

The plant: a first-order lag toward a linear map that is not the model's (20 % gain error, mixed
axes, an offset), measured one sample after each command (and with one sample more of latency).
"""
from __future__ import annotations

import numpy as np
import pytest
from contarm_planner.learning import IterativeLearning, estimate_lead, zero_phase_average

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


def run_resonant(commands, frequency=1.3, damping=0.05, dt=0.03, lag=0.02, substeps=20):
    """A lightly damped mode behind a first-order actuator lag, integrated finely here (not the
    learning's ZOH response): x'' + 2 zeta w x' + w^2 (x - X_true(T_lagged)) = 0, measured after each
    sample, from rest at the first command."""
    w, h = 2 * np.pi * frequency, dt / substeps
    steady = lambda u: ORIGIN + TRUE @ (u - 1.0) + OFFSET          # noqa: E731
    x, v, tau = steady(commands[0]), np.zeros(3), commands[0].copy()
    out = []
    for u in commands:
        for _ in range(substeps):
            tau = tau + (u - tau) * h / lag
            a = -2 * damping * w * v - w ** 2 * (x - steady(tau))
            v = v + a * h
            x = x + v * h
        out.append(x.copy())
    return np.array(out)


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
