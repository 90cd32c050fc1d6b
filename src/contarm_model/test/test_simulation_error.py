"""Simulation-error training (the default for forward models with output feedback) and the oscillator.

References independent of the code under test: finite differences of the free run for the trajectory
Jacobian; the closed-form steady-state response of a linear oscillator to a multisine for the generator.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from contarm_model.data import contiguous_split
from contarm_model.identify import TrainOptions, direction_data, fit, free_run_rmse, uses_simulation_error
from contarm_model.narx import NarxModel, NarxSpec
from contarm_model.oscillator import DuffingOscillator, multisine, simulate
from contarm_model.training import _flat, _unflat, simulate_with_sensitivities, simulation_windows

pytestmark = pytest.mark.untimed   # trains models: at nice 19 beside the clock-paced tests


@pytest.fixture(scope="module")
def noisy_duffing():
    """The Duffing oscillator with 20 mV of output noise (SNR about 24 dB), 3000 samples."""
    return simulate(DuffingOscillator(noise_rms=0.02), 3000, seed=3)


@pytest.mark.parametrize("spec", [
    NarxSpec(1, 1, na=2, nb=3, hidden=(4,), form="difference"),
    NarxSpec(2, 2, na=2, nb=2, hidden=(3,), per_output=True),
])
def test_the_trajectory_jacobian_is_the_free_runs_derivative(spec):
    """Forward sensitivities against central differences of the batched free run, every weight."""
    rng = np.random.default_rng(0)
    u = rng.normal(size=(120, spec.n_inputs))
    y = np.cumsum(rng.normal(size=(120, spec.n_outputs)), axis=0) * 0.1
    model = NarxModel.for_data(spec, u, y, seed=1)
    U, Y = simulation_windows(model, u, y, horizon=25)
    lag = spec.max_lag
    predicted, S = simulate_with_sensitivities(model, U, Y)
    params = {n: p.detach().clone() for n, p in model.net.named_parameters()}
    w = _flat(params)

    def free_run(flat_w):
        with torch.no_grad():
            for name, value in _unflat(flat_w, params).items():
                model.net.get_parameter(name).copy_(value)
            return model.free_run_torch(U, Y[:, :lag], physical=False)[:, lag:]

    assert torch.equal(free_run(w), predicted)   # the sensitivity pass simulates what free_run does
    h = 1e-6
    for i in range(w.numel()):
        step = torch.zeros_like(w)
        step[i] = h
        column = (free_run(w + step) - free_run(w - step)) / (2 * h)
        assert torch.allclose(S[..., i], column, rtol=1e-5, atol=1e-8), i


def test_output_feedback_models_are_trained_for_their_free_run_by_default(noisy_duffing):
    """Noisy outputs bias a series-parallel fit (equation error: its free run is over-damped and tracks
    the oscillator poorly); the default recipe trains the free run and is three times better. Fails
    if the default goes back to series-parallel only."""
    split = contiguous_split(len(noisy_duffing))
    dd = direction_data(noisy_duffing, "forward")
    test_u, test_y = dd.inputs[split.test], dd.outputs[split.test]
    scale = float(np.std(test_y))
    series_parallel = fit(dd, split, 2, 2, (10,), options=TrainOptions(training="series-parallel"))
    default = fit(dd, split, 2, 2, (10,))
    sp_error = free_run_rmse(series_parallel.model, test_u, test_y)
    default_error = free_run_rmse(default.model, test_u, test_y)
    assert default.record["training"] == "simulation-error" and default.record["simulation_epochs"] >= 1
    assert "runaway_start" not in default.record      # a start that does not run away keeps its fit
    assert sp_error > 0.35 * scale                      # no better than a third of the signal
    assert default_error < 0.25 * scale and default_error < sp_error / 3, (default_error, sp_error)
    assert default.record["validation_free_run_rmse"] <= default.record["series_parallel_validation_free_run_rmse"]
    assert default.model.saturated_rows == 0 and not default.record["validation_free_run_failed"]


def test_a_free_run_that_runs_away_when_trained_series_parallel_is_stable_with_the_default():
    """The oscillator sampled fast (100 samples per period, no noise) with 8 lags of each signal: the
    lags are nearly collinear, the one-step fit pins the network only along the data, and the
    series-parallel model's free run leaves the training range (saturates, counted) although its
    one-step error is tiny. The default recipe (that start fitted again with a ridge, then simulation
    error, on growing windows too) stays inside it and follows the oscillator. Fails if the default
    goes back to series-parallel."""
    data = simulate(DuffingOscillator(dt=0.002, noise_rms=0.0), 2000, seed=0)
    split = contiguous_split(len(data))
    dd = direction_data(data, "forward")
    test_u, test_y = dd.inputs[split.test], dd.outputs[split.test]
    scale = float(np.std(test_y))
    series_parallel = fit(dd, split, 8, 8, (15,), options=TrainOptions(training="series-parallel", max_fail=10))
    sp_error = free_run_rmse(series_parallel.model, test_u, test_y)
    sp_saturated = series_parallel.model.saturated_rows
    assert series_parallel.record["validation_one_step_rmse"] < 1e-3 * scale   # one step it is excellent
    assert sp_saturated > 20 and sp_error > 0.5 * scale, (sp_saturated, sp_error)
    default = fit(dd, split, 8, 8, (15,), options=TrainOptions(max_fail=10))
    default_error = free_run_rmse(default.model, test_u, test_y)
    assert default.model.saturated_rows == 0 and not default.record["validation_free_run_failed"]
    assert default.record["runaway_start"]["validation_saturated_rows"] > 0
    assert default_error < 0.01 * scale, (default_error, scale)


def test_the_simulation_windows_grow_in_stages():
    from contarm_model.training import horizon_schedule

    assert horizon_schedule(100, 2) == [10, 30, 100] and horizon_schedule(300, 2) == [10, 30, 90, 300]
    assert horizon_schedule(100, 12) == [13, 39, 100]
    assert horizon_schedule(10, 2) == [10] and horizon_schedule(5, 2) == [5]


def test_which_models_the_default_trains_on_simulation_error():
    assert uses_simulation_error("auto", "forward", nb=2)
    assert not uses_simulation_error("auto", "forward", nb=0)       # no feedback: free run = one step
    assert not uses_simulation_error("auto", "inverse", nb=2)       # judged one step ahead (redundant)
    assert uses_simulation_error("simulation-error", "inverse", nb=1)
    assert not uses_simulation_error("series-parallel", "forward", nb=3)
    with pytest.raises(ValueError, match="training must be one of"):
        uses_simulation_error("parallel", "forward", nb=1)


def test_the_oscillator_is_deterministic_for_a_seed():
    config = DuffingOscillator()
    a, b, c = simulate(config, 400, seed=5), simulate(config, 400, seed=5), simulate(config, 400, seed=6)
    assert np.array_equal(a.u, b.u) and np.array_equal(a.y, b.y) and not np.allclose(a.y, c.y)
    assert a.meta["seed"] == 5 and a.meta["oscillator"]["cubic_stiffness"] == config.cubic_stiffness
    assert np.std(a.u) == pytest.approx(config.input_rms, rel=0.02)  # the multisine's rms as asked


def test_the_linear_oscillator_matches_its_closed_form_steady_state():
    """With k3 = 0 and no noise, after the transient: x(t) = sum_l A |H(j w_l)| cos(w_l t + phi_l + arg H),
    H(j w) = w0^2 g / (w0^2 - w^2 + 2 j zeta w0 w), the multisine's lines and phases from its seed."""
    config = DuffingOscillator(cubic_stiffness=0.0, noise_rms=0.0, settle_s=30.0, period_s=10.0, input_gain=0.7)
    data = simulate(config, 500, seed=2)
    rng = np.random.default_rng(2)                    # the phases as multisine() draws them
    lines = np.arange(math.ceil(config.f_min_hz * 10.0), math.floor(config.f_max_hz * 10.0) + 1) / 10.0
    phases = rng.uniform(0.0, 2 * math.pi, len(lines))
    amplitude = config.input_rms * math.sqrt(2.0 / len(lines))
    w0, zeta, w = 2 * math.pi * config.natural_frequency_hz, config.damping_ratio, 2 * math.pi * lines
    H = w0 ** 2 * config.input_gain / (w0 ** 2 - w ** 2 + 2j * zeta * w0 * w)
    expected = amplitude * np.sum(np.abs(H) * np.cos(np.outer(data.t, w) + phases + np.angle(H)), axis=1)
    assert np.allclose(data.u[:, 0], multisine(config, 2, 10.0)(data.t))
    assert np.max(np.abs(data.y[:, 0] - expected)) < 1e-6 * np.max(np.abs(expected))


def test_bad_oscillator_settings_are_refused():
    with pytest.raises(ValueError, match="Nyquist"):
        DuffingOscillator(f_max_hz=80.0)
    with pytest.raises(ValueError, match="damping_ratio must be > 0"):
        DuffingOscillator(damping_ratio=0.0)
    with pytest.raises(ValueError, match="finite"):
        DuffingOscillator(noise_rms=float("nan"))
    with pytest.raises(ValueError, match="samples"):
        simulate(DuffingOscillator(), 1)
