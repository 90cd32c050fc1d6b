"""Input shaping against independent references: a second-order mode simulated exactly under a
zero-order hold (scipy's matrix exponential), and the shapers' closed-form residual vibration."""
from __future__ import annotations

import math

import numpy as np
import pytest
from contarm_planner.shaping import (Mode, Shaper, identification_step, identify_mode, on_sample_clock,
                                     residual_amplitude, residual_vibration_ratio, shape_path)
from scipy.signal import cont2discrete

DT = 0.03          # [s] the arm's sample time
MODE = Mode(frequency=1.3, damping=0.05)   # RoboArm's first mode, as roboarm.yaml assumes it


def second_order(u: np.ndarray, mode: Mode, dt: float = DT) -> np.ndarray:
    """x'' + 2 zeta w x' + w^2 x = w^2 u, u held over each sample, from rest: x at each sample."""
    w = 2 * math.pi * mode.frequency
    a = np.array([[0.0, 1.0], [-w * w, -2 * mode.damping * w]])
    b = np.array([[0.0], [w * w]])
    ad, bd, *_ = cont2discrete((a, b, np.eye(2), np.zeros((2, 1))), dt, method="zoh")
    x, out = np.zeros(2), []
    for value in u:
        out.append(x[0])
        x = ad @ x + bd[:, 0] * value
    return np.array(out)


def test_the_mode_of_a_step_response_is_identified():
    for mode in (MODE, Mode(0.7, 0.01), Mode(3.0, 0.15)):
        found = identify_mode(second_order(np.ones(400), mode), DT)
        assert found.frequency == pytest.approx(mode.frequency, rel=0.01), (mode, found)
        assert found.damping == pytest.approx(mode.damping, abs=0.005), (mode, found)
    with pytest.raises(ValueError, match="does not ring|too few"):
        identify_mode(1.0 - np.exp(-np.arange(200) * DT), DT)      # a first-order lag: no mode


def test_a_ring_down_with_lost_samples_is_identified_on_its_stamps():
    """A fifth of the samples lost at random (camera frames): as they came, the ring-down reads a
    period a fifth shorter; put back on the sample clock by stamp it gives the mode to 2 %."""
    response = second_order(np.ones(300), MODE)
    stamps = 100.0 + DT * np.arange(len(response))
    kept = np.random.default_rng(4).random(len(response)) > 0.2
    kept[:2] = kept[-1] = True
    as_they_came = identify_mode(response[kept], DT)
    assert as_they_came.frequency > 1.15 * MODE.frequency        # the defect this guards against
    resampled = on_sample_clock(stamps[kept][::-1], response[kept][::-1], DT)   # any order
    assert resampled.shape == (len(response), 1)
    assert np.allclose(resampled[kept, 0], response[kept])
    found = identify_mode(resampled, DT)
    assert found.frequency == pytest.approx(MODE.frequency, rel=0.02), found
    # a hole longer than max_gap ends the series before it; NaN samples are holes
    values = response.copy()
    values[100] = np.nan
    cut = on_sample_clock(np.delete(stamps, range(150, 160)), np.delete(values, range(150, 160)), DT)
    assert len(cut) == 150 and np.isfinite(cut).all()
    with pytest.raises(ValueError, match="one stamp"):
        on_sample_clock(stamps[:3], response[:4], DT)


@pytest.mark.parametrize("kind", ["zv", "zvd"])
@pytest.mark.parametrize("frequency_error", [0.0, 0.1, -0.1])
def test_a_shaped_step_leaves_the_closed_forms_residual_vibration(kind, frequency_error):
    """The shaper designed for a mode off by frequency_error: the vibration left after it (against an
    unshaped step's at the same time) is the closed form's V, within the sampling's split impulses."""
    n = 400
    shaper = Shaper.for_mode(Mode(MODE.frequency * (1 + frequency_error), MODE.damping), kind)
    step = np.ones((n, 1))
    shaped = shaper.shape(step, DT, initial=np.zeros(1))[:n]
    after = int(round(shaper.duration / DT)) + 2
    ratio = residual_amplitude(second_order(shaped[:, 0], MODE), after)[0] / \
        residual_amplitude(second_order(step[:, 0], MODE), after)[0]
    expected = residual_vibration_ratio(shaper, MODE)
    assert abs(ratio - expected) <= 0.3 * expected + 0.005, (ratio, expected)
    if frequency_error == 0:
        assert ratio < 0.005
    # ZVD's zero derivative: 10 % off in frequency still leaves under 4 % (ZV: about 15 %)
    assert ratio < (0.04 if kind == "zvd" else 0.25)


def test_shaped_commands_are_weighted_means_of_the_commands():
    rng = np.random.default_rng(0)
    low, high = np.zeros(3), np.array([1.0, 2.0, 4.0])
    commands = rng.uniform(low, high, size=(50, 3))
    shaper = Shaper.for_mode(MODE, "zvd")
    assert shaper.amplitudes.sum() == pytest.approx(1.0) and np.all(shaper.amplitudes > 0)
    taps = shaper.taps(DT)
    assert taps.sum() == pytest.approx(1.0) and np.all(taps >= 0)
    shaped = shaper.shape(commands, DT, initial=low)
    assert len(shaped) == len(commands) + len(taps) - 1
    assert np.all(shaped >= low - 1e-12) and np.all(shaped <= high + 1e-12)      # never outside the limits
    assert np.allclose(shaped[-1], commands[-1])                                  # ends where the move ends
    assert np.allclose(shaped[0], taps[0] * commands[0] + (1 - taps[0]) * low)    # starts from the held input
    # one impulse between samples is split in proportion: its centre of mass is where it belongs
    assert float(np.arange(len(taps)) @ taps) * DT == pytest.approx(float(shaper.times @ shaper.amplitudes))


def test_bad_modes_and_shapers_are_refused():
    for frequency, damping in ((0.0, 0.05), (1.0, 1.0), (1.0, -0.1), (float("nan"), 0.0)):
        with pytest.raises(ValueError):
            Mode(frequency, damping)
    with pytest.raises(ValueError, match="shaper must be one of"):
        Shaper.for_mode(MODE, "zvdd")
    with pytest.raises(ValueError, match="dt must be"):
        Shaper.for_mode(MODE).taps(0.0)
    with pytest.raises(ValueError, match="finite"):
        Shaper.for_mode(MODE).shape(np.array([[np.nan]]), DT)


def test_a_paths_step_and_its_shaped_commands():
    """identification_step: the first command and the farthest one; shape_path: the commands shaped
    (row k the shaper's weighted mean of the commands k - j, held at the end), the points extended
    by the last over the shaper's length, nothing outside the limits."""
    commands = np.array([[0.1, 0.1], [0.5, 0.1], [0.9, 0.3], [0.4, 0.2]])
    before, after = identification_step(commands)
    np.testing.assert_array_equal(before, commands[0])
    np.testing.assert_array_equal(after, commands[2])
    with pytest.raises(ValueError, match="never change"):
        identification_step(np.ones((5, 2)))
    # a ZV shaper whose half period is exactly 2 samples: weights 1/(1+K) now and K/(1+K) two samples back
    mode = Mode(frequency=1 / (4 * 0.03) / math.sqrt(1 - 0.1 ** 2), damping=0.1)
    shaper = Shaper.for_mode(mode, "zv")
    K = math.exp(-0.1 * math.pi / math.sqrt(1 - 0.01))
    points = np.arange(12.0).reshape(4, 3)
    extended, shaped = shape_path(points, commands, shaper, 0.03, np.zeros(2), np.ones(2))
    padded = np.vstack([commands[:1], commands[:1], commands, commands[-1:], commands[-1:]])
    expected = (padded[2:] + K * padded[:-2]) / (1 + K)
    np.testing.assert_allclose(shaped, expected, atol=1e-12)
    assert extended.shape == (6, 3) and np.all(extended[4:] == points[-1])
    _, clipped = shape_path(points, commands * 2, shaper, 0.03, np.zeros(2), np.ones(2))
    assert clipped.max() <= 1.0


def test_residual_amplitude_leaves_out_missing_samples():
    samples = np.array([[0.0, 1.0], [np.nan, np.nan], [2.0, -1.0], [1.0, 0.0]])
    np.testing.assert_allclose(residual_amplitude(samples, 0), [1.0, 1.0])
    assert np.all(np.isnan(residual_amplitude(samples[:2], 0)))


def test_a_noisy_ring_down_is_identified_and_noise_around_a_decay_is_no_mode():
    """A 10 mm step's ring-down of the arm's mode as cameras see it: 0.3 mm of white noise (seeded) on
    each axis, the second axis a third of the first. Read from the extrema's spacing (this function
    before), noise extrema between the true ones gave 4-9 Hz for the 1.3 Hz mode; fitted to every
    sample, the mode to 1 % and its damping to 0.01. A first-order settle plus the same noise has no
    mode."""
    rng = np.random.default_rng(11)
    for mode in (MODE, Mode(0.9, 0.1)):
        step = 0.01 * second_order(np.ones(200), mode)   # [m]
        response = np.stack([step, step / 3, np.zeros_like(step)], axis=1) + 3e-4 * rng.standard_normal((200, 3))
        found = identify_mode(response, DT)
        assert found.frequency == pytest.approx(mode.frequency, rel=0.01), (mode, found)
        assert found.damping == pytest.approx(mode.damping, abs=0.01), (mode, found)
    t = DT * np.arange(150)
    for seed in range(10):
        settle = 0.01 * (1.0 - np.exp(-t / 0.4))[:, None] + 3e-4 * np.random.default_rng(seed).standard_normal((150, 3))
        with pytest.raises(ValueError, match="does not ring|too few"):
            identify_mode(settle, DT)
