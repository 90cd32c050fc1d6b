"""contarm_model core: metrics, regressors, LM, free run vs one step, save/load, datasets."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from torch.func import functional_call, jacrev, vmap

from contarm_model.data import DataError, Dataset, Normaliser, contiguous_split, load_npz, with_input_disturbance
from contarm_model.identify import TrainOptions, direction_data, evaluate, fit, grid_search, parse_grid
from contarm_model.metrics import axis_metrics
from contarm_model.modelio import ModelError, load_model, save_model
from contarm_model.narx import NarxModel, NarxSpec, SpecError, difference_matrix, raw_regressors
from contarm_model.training import _flat, _unflat, mlp_jacobian, train_lm

META = {"dt": 0.03, "actuation_mode": "tension", "input_names": ["u1"], "output_names": ["y1"], "arm_length": 0.5}


def toy_dataset(n=1500, seed=0, pole=0.6) -> Dataset:
    """y(k) = pole y(k-1) + tanh(u(k-1)) + 0.1 u(k-2): a stable nonlinear ARX system."""
    rng = np.random.default_rng(seed)
    u = np.convolve(rng.normal(0, 1, n + 20), np.ones(5) / 5, mode="same")[:n]
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = pole * y[k - 1] + np.tanh(u[k - 1]) + 0.1 * u[k - 2]
    return Dataset(np.arange(n) * 0.03, u, y, dict(META))


def test_axis_metrics_by_hand():
    measured = np.array([[0.0, 1.0], [0.0, 1.0], [0.0, 1.0], [0.0, 1.0]])
    estimate = measured + np.array([[0.01, 0.0], [-0.01, 0.0], [0.02, 0.0], [0.0, -0.04]])
    m = axis_metrics(estimate, measured, arm_length=0.5, names=["x", "y"])
    assert m["x"]["mae"] == pytest.approx(0.01)
    assert m["x"]["rmse"] == pytest.approx(math.sqrt((1e-4 + 1e-4 + 4e-4) / 4))
    assert m["x"]["mean"] == pytest.approx(0.005)
    assert m["x"]["std"] == pytest.approx(np.std([0.01, -0.01, 0.02, 0.0]))
    assert m["x"]["max"] == pytest.approx(0.02) and m["x"]["max_pct_L"] == pytest.approx(4.0)
    assert m["y"]["max"] == pytest.approx(0.04) and m["y"]["mean"] == pytest.approx(-0.01)
    assert m["y"]["mae_pct_L"] == pytest.approx(2.0)
    with pytest.raises(ValueError):
        axis_metrics(estimate, measured[:2], 0.5)


def test_difference_operator_rows():
    assert np.allclose(difference_matrix(3), [[1, 0, 0], [1, -1, 0], [1, -2, 1]])
    spec = NarxSpec(1, 1, na=3, nb=2, form="difference")
    u = np.arange(10.0)[:, None] ** 2
    y = np.arange(10.0)[:, None]
    (row,) = raw_regressors(spec, u, y, np.array([5]))
    # u(4)=16, du = 16-9 = 7, d2u = 16 - 2*9 + 4 = 2; y(4)=4, dy=1
    assert row.tolist() == [16, 7, 2, 4, 1]


def test_spec_validation():
    with pytest.raises(SpecError):
        NarxSpec(1, 1, na=0)
    with pytest.raises(SpecError):
        NarxSpec(1, 1, form="polynomial")
    with pytest.raises(SpecError):
        NarxSpec(1, 1, hidden=(0,))


@pytest.mark.parametrize("activation", ["tanh", "sigmoid", "relu", "softplus", "elu"])
def test_analytic_jacobian_matches_autograd(activation):
    spec = NarxSpec(3, 2, na=2, nb=1, hidden=(7, 5), activation=activation)
    model = NarxModel(spec, Normaliser(np.zeros(3), np.ones(3)), Normaliser(np.zeros(2), np.ones(2)),
                      Normaliser(np.zeros(spec.n_features), np.ones(spec.n_features)), seed=3)
    x = torch.randn(50, spec.n_features, dtype=torch.float64)
    params = {n: p.detach() for n, p in model.net.named_parameters()}
    w = _flat(params)
    auto = vmap(jacrev(lambda fw, xi: functional_call(model.net, _unflat(fw, params), (xi[None],))[0]),
                in_dims=(None, 0))(w, x)
    assert torch.allclose(mlp_jacobian(model.net, x), auto, atol=1e-12)


def test_lm_recovers_a_known_network():
    """Data from a network with known weights: LM finds weights with the same outputs."""
    spec = NarxSpec(2, 1, na=1, nb=0, hidden=(3,))
    norm = Normaliser(np.zeros(2), np.ones(2))
    truth = NarxModel(spec, norm, Normaliser(np.zeros(1), np.ones(1)), norm, seed=1)
    x = torch.as_tensor(np.random.default_rng(0).uniform(-2, 2, (400, 2)))
    with torch.no_grad():
        y = truth.net(x)
    student = NarxModel(spec, norm, Normaliser(np.zeros(1), np.ones(1)), norm, seed=7)
    result = train_lm(student, x, y, validation=lambda: 1.0, epochs=300, max_fail=10 ** 6)
    with torch.no_grad():
        assert float(torch.max(torch.abs(student.net(x) - y))) < 1e-6
    assert result.train_mse < 1e-12


def test_free_run_differs_from_one_step_and_is_what_a_simulation_gives():
    data = toy_dataset(pole=0.95)
    split = contiguous_split(len(data))
    dd = direction_data(data, "forward")
    # a deliberately small model of a slow system: its one-step errors are small, but fed back
    # through the pole (gain 1 / (1 - 0.95)) they pile up in free run
    result = fit(dd, split, na=1, nb=1, hidden=(1,), options=TrainOptions(simulation_epochs=5, epochs=15, seed=0))
    test_u, test_y = dd.inputs[split.test], dd.outputs[split.test]
    metrics = evaluate(result.model, test_u, test_y, 0.5, ["y1"])
    assert metrics["free_run"]["y1"]["rmse"] > 3 * metrics["one_step"]["y1"]["rmse"]
    # free run is the model's own recursion
    model, lag = result.model, result.model.spec.max_lag
    free = model.free_run(test_u, test_y[:lag])
    manual = list(test_y[:lag, 0])
    for k in range(lag, len(test_u)):
        feats = model.features(test_u[: k + 1], np.array(manual + [0.0])[:, None], np.array([k]))
        with torch.no_grad():
            manual.append(float(model.y_norm.invert(model.net(feats).numpy())[0, 0]))
    assert np.allclose(free[:, 0], manual, atol=1e-10)


def test_training_is_reproducible_for_a_seed():
    data = toy_dataset(800)
    split = contiguous_split(len(data))
    dd = direction_data(data, "forward")
    a = fit(dd, split, 2, 1, (4,), options=TrainOptions(simulation_epochs=5, epochs=20, seed=5))
    b = fit(dd, split, 2, 1, (4,), options=TrainOptions(simulation_epochs=5, epochs=20, seed=5))
    for (_, pa), (_, pb) in zip(a.model.net.named_parameters(), b.model.net.named_parameters()):
        assert torch.equal(pa, pb)


def test_grid_chooses_by_validation_only():
    data = toy_dataset(900)
    split = contiguous_split(len(data))
    best, rows = grid_search(direction_data(data, "forward"), split, parse_grid(["hidden=2,6", "nb=0,1"]),
                             {"hidden": (4,), "na": 2, "nb": 1, "form": "lagged", "activation": "tanh"},
                             TrainOptions(simulation_epochs=5, epochs=30))
    assert len(rows) == 4 and sum(r["chosen"] for r in rows) == 1
    chosen = next(r for r in rows if r["chosen"])
    assert chosen["validation_free_run_rmse"] == min(r["validation_free_run_rmse"] for r in rows)
    assert {"parameters", "seconds", "test_free_run_rmse", "validation_one_step_rmse"} <= set(chosen)
    with pytest.raises(ValueError, match="bad grid item"):
        parse_grid(["depth=3"])


def test_split_is_contiguous_and_holds_out_the_end():
    split = contiguous_split(6000)
    assert (split.train.start, split.train.stop) == (0, 4590)
    assert (split.validation.start, split.validation.stop) == (4590, 5400)
    assert (split.test.start, split.test.stop) == (5400, 6000)


def test_normaliser_is_fitted_on_training_data_only():
    data = toy_dataset(1000)
    split = contiguous_split(len(data))
    dd = direction_data(data, "forward")
    result = fit(dd, split, 1, 1, (2,), options=TrainOptions(simulation_epochs=5, epochs=2))
    train_y = dd.outputs[split.train]
    assert np.allclose(result.model.y_norm.mean, train_y.mean(axis=0))
    assert not np.allclose(result.model.y_norm.mean, dd.outputs.mean(axis=0))


def test_inverse_direction_pairs_each_tension_with_the_position_it_caused():
    data = toy_dataset(100)
    inverse = direction_data(data, "inverse")
    assert np.array_equal(inverse.inputs, data.y[1:]) and np.array_equal(inverse.outputs, data.u[:-1])
    assert inverse.input_delay == 0


def test_save_load_round_trip_and_refusal_of_tampering(tmp_path):
    data = toy_dataset(600)
    split = contiguous_split(len(data))
    result = fit(direction_data(data, "forward"), split, 2, 1, (3,), options=TrainOptions(simulation_epochs=5, epochs=5))
    directory = save_model(result.model, tmp_path / "m", direction="forward", actuation_mode="tension",
                           arm_length=0.5, input_names=["u1"], output_names=["y1"], dt=0.03,
                           data_hash=data.digest(), metrics={"a": 1})
    loaded, meta = load_model(directory, direction="forward")
    assert meta["spec"]["nb"] == 1 and meta["metrics"] == {"a": 1}
    u, y = data.u[split.test], data.y[split.test]
    assert np.allclose(loaded.free_run(u, y[:3]), result.model.free_run(u, y[:3]))
    with pytest.raises(ModelError, match="inverse model is needed|forward model, a inverse"):
        load_model(directory, direction="inverse")
    # tampered weights
    weights = directory / "weights.safetensors"
    blob = bytearray(weights.read_bytes())
    blob[-3] ^= 0xFF
    weights.write_bytes(bytes(blob))
    with pytest.raises(ModelError, match="checksum"):
        load_model(directory)
    # tampered metadata
    save_model(result.model, tmp_path / "n", direction="forward", actuation_mode="tension", arm_length=0.5,
               input_names=["u1"], output_names=["y1"], dt=0.03, data_hash="x")
    meta_path = tmp_path / "n" / "model.json"
    meta = json.loads(meta_path.read_text())
    meta["spec"]["hidden"] = [4]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ModelError, match="do not match"):
        load_model(tmp_path / "n")
    with pytest.raises(ModelError, match="not a model directory"):
        load_model(tmp_path / "missing")


def test_dataset_files_are_validated(tmp_path):
    data = toy_dataset(50)
    good = tmp_path / "good.npz"
    np.savez(good, t=data.t, u=data.u, y=data.y, meta=json.dumps(META))
    assert len(load_npz(good)) == 50
    bad = tmp_path / "bad.npz"
    np.savez(bad, t=data.t, u=data.u, meta=json.dumps(META))
    with pytest.raises(DataError, match="missing arrays"):
        load_npz(bad)
    y = data.y.copy()
    y[3] = np.nan
    np.savez(bad, t=data.t, u=data.u, y=y, meta=json.dumps(META))
    with pytest.raises(DataError, match="NaN"):
        load_npz(bad)
    np.savez(bad, t=data.t, u=data.u, y=data.y, meta=json.dumps({"dt": 0.03}))
    with pytest.raises(DataError, match="meta lacks"):
        load_npz(bad)


def test_input_disturbance_is_bounded_and_seeded():
    data = toy_dataset(500)
    noisy = with_input_disturbance(data, 0.11, seed=1)
    amplitude = 0.5 * (data.u.max() - data.u.min())
    assert np.max(np.abs(noisy.u - data.u)) <= 0.11 * amplitude + 1e-12
    assert np.array_equal(noisy.u, with_input_disturbance(data, 0.11, seed=1).u)
    assert np.array_equal(noisy.y, data.y)


def test_per_output_networks_train_each_output_and_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    n = 900
    u = np.convolve(rng.normal(0, 1, n + 10), np.ones(4) / 4, mode="same")[:n, None].repeat(2, axis=1)
    u[:, 1] = np.roll(u[:, 1], 7)
    y = np.zeros((n, 2))
    y[1:, 0] = np.tanh(u[:-1, 0])
    y[1:, 1] = u[:-1, 1] ** 2
    meta = dict(META, input_names=["u1", "u2"], output_names=["y1", "y2"])
    data = Dataset(np.arange(n) * 0.03, u, y, meta)
    split = contiguous_split(n)
    result = fit(direction_data(data, "forward"), split, 1, 0, (6,), per_output=True,
                 options=TrainOptions(simulation_epochs=5, epochs=80, restarts=2, seed=1))
    net = result.model.net
    assert len(net.heads) == 2 and result.model.n_parameters == 2 * (2 * 6 + 6 + 6 + 1)
    assert result.record["stop"].count(",") == 1  # one stop reason per head
    metrics = evaluate(result.model, data.u[split.test], data.y[split.test], 0.5, ["y1", "y2"])
    assert metrics["free_run"]["y1"]["rmse"] < 0.05 and metrics["free_run"]["y2"]["rmse"] < 0.05
    # the closed-form Jacobian of one head equals autograd's
    x = torch.randn(20, result.model.spec.n_features, dtype=torch.float64)
    head = net.heads[1]
    params = {k: p.detach() for k, p in head.named_parameters()}
    w = _flat(params)
    auto = vmap(jacrev(lambda fw, xi: functional_call(head, _unflat(fw, params), (xi[None],))[0]),
                in_dims=(None, 0))(w, x)
    assert torch.allclose(mlp_jacobian(head, x), auto, atol=1e-12)
    directory = save_model(result.model, tmp_path / "po", direction="forward", actuation_mode="tension",
                           arm_length=0.5, input_names=["u1", "u2"], output_names=["y1", "y2"], dt=0.03,
                           data_hash=data.digest())
    loaded, meta_out = load_model(directory)
    assert meta_out["spec"]["per_output"] is True
    assert np.allclose(loaded.free_run(data.u[:50], data.y[:1]), result.model.free_run(data.u[:50], data.y[:1]))


# -- feed-forward free run and inverse kinematics on an untrained (but smooth) model ----------------
def _smooth_model(form="lagged", seed=0):
    rng = np.random.default_rng(seed)
    u = rng.uniform(0.05, 2.0, (400, 3))
    y = np.column_stack([np.sin(u[:, 0]) + u[:, 1], u[:, 1] * u[:, 2], np.cos(u[:, 2]) - u[:, 0]])
    spec = NarxSpec(3, 3, na=2, nb=0, hidden=(8,), form=form)
    return NarxModel.for_data(spec, u, y, seed=seed), u


@pytest.mark.parametrize("form", ["lagged", "difference"])
def test_free_run_without_feedback_equals_one_step(form):
    model, u = _smooth_model(form)
    y_any = np.zeros((len(u), 3))
    assert np.allclose(model.free_run(u, y_any[:2])[2:], model.one_step(u, y_any)[2:], atol=1e-12)


def test_inverse_kinematics_batch_near_and_sequence_forms():
    from contarm_model.inverse import InverseKinematics

    model, u = _smooth_model()
    low, high = np.full(3, 0.05), np.full(3, 2.0)
    ik = InverseKinematics(model, low, high, workspace=np.zeros((1, 3)), workspace_tolerance=10.0)
    truth = np.array([[0.5, 1.0, 1.5], [0.6, 1.1, 1.4], [0.7, 1.2, 1.3]])
    targets = ik.steady_state(truth)
    answer = ik.solve(targets, np.full(3, 0.05), tolerance=1e-4)
    assert np.all(answer.errors < 1e-4)
    assert np.all(answer.commands >= low) and np.all(answer.commands <= high)
    # the input nearest to a given one: here the truth itself
    near = ik.solve(targets[:1], np.full(3, 0.05), tolerance=1e-5, near=truth[:1] + 0.01)
    assert np.allclose(near.commands, truth[:1], atol=0.02) and near.errors[0] < 1e-5
    # sequence form: the free run, settled at the first command, reaches each target one sample later
    path = np.linspace(truth[0], truth[-1], 12)
    sequence_targets = ik.steady_state(path)
    dynamic = ik.solve(sequence_targets, np.full(3, 0.05), tolerance=1e-4, dynamic=True)
    assert np.allclose(dynamic.predicted, ik.sequence_after(dynamic.commands))
    settled = ik.solve(sequence_targets, np.full(3, 0.05), tolerance=1e-4)  # each target on its own
    lagging = np.linalg.norm(ik.sequence_after(settled.commands) - sequence_targets, axis=1)
    assert np.sum(dynamic.errors) < 0.5 * np.sum(lagging)  # the free run follows the path much closer
    assert dynamic.errors[-1] < 1e-4


@pytest.mark.parametrize("sequence", [False, True])
def test_a_path_s_answers_on_a_redundant_model_stay_on_one_branch_with_continuity(sequence):
    """Six inputs for three outputs (a smooth untrained network, as an arm's redundant tendons): the
    targets of a path the inputs reach smoothly (at most 0.1 a step), each solved alone for least
    total tension, jump between solution branches (over 0.6 a step); coupled along the path the
    answers change at most a third of that a step, still within the tolerance, for at most 2 % more
    total tension; the same in the sequence form (its targets: the free run of the smooth inputs)."""
    from contarm_model.inverse import InverseKinematics

    rng = np.random.default_rng(3)
    u = rng.uniform(0.05, 2.0, (400, 6))
    y = np.column_stack([np.sin(u[:, 0]) + u[:, 1], u[:, 1] * u[:, 2], np.cos(u[:, 2]) - u[:, 0]])
    model = NarxModel.for_data(NarxSpec(6, 3, na=2, nb=0, hidden=(8,)), u, y, seed=3)
    low, high = np.full(6, 0.05), np.full(6, 2.0)
    t = np.linspace(0.0, 1.0, 40)[:, None]
    truth = 1.0 + 0.6 * np.sin(2 * np.pi * t + 0.9 * np.arange(6)[None])
    assert np.abs(np.diff(truth, axis=0)).max() < 0.1
    answers = {}
    for continuity in (0.0, 3000.0):
        ik = InverseKinematics(model, low, high, workspace=np.zeros((1, 3)), workspace_tolerance=100.0,
                               continuity=continuity)
        targets = ik.sequence_after(truth) if sequence else ik.steady_state(truth)
        answers[continuity] = ik.solve(targets, np.full(6, 0.05), tolerance=1e-4, dynamic=sequence)
        assert np.all(answers[continuity].errors < 1e-4), answers[continuity].errors.max()
    alone, coupled = (np.abs(np.diff(answers[c].commands, axis=0)).max() for c in (0.0, 3000.0))
    assert alone > 0.6 and coupled < alone / 3, (alone, coupled)
    assert answers[3000.0].commands.sum() < 1.02 * answers[0.0].commands.sum()
    with pytest.raises(ValueError, match="continuity"):
        InverseKinematics(model, low, high, workspace=np.zeros((1, 3)), continuity=-1.0)


@pytest.mark.untimed   # trains a model: run beside the clock-paced tests
def test_the_sequence_form_runs_through_the_dynamics_of_a_model_with_output_feedback():
    """A first-order lag per channel, y(k+1) = a y(k) + (1 - a) g(u(k)), identified with output feedback
    (na = nb = 1, the default training). Its exact inverse is closed form:
    u(k) = g^-1((y(k+1) - a y(k)) / (1 - a)). The sequence IK's commands follow it (they lead the
    targets, as the lag needs), the forward model's own free run (settled at the first command) meets
    every target within the tolerance, and the settled answers of each target alone lag behind."""
    from contarm_model.inverse import InverseKinematics

    a, n = 0.7, 2000
    gain = lambda u: 0.5 * u + 0.1 * u ** 2        # noqa: E731 (monotone on the input range)
    rng = np.random.default_rng(4)
    u = np.repeat(rng.uniform(0.05, 2.0, (n // 10 + 1, 3)), 10, axis=0)[:n]
    u = (u + rng.uniform(-0.05, 0.05, u.shape)).clip(0.05, 2.0)     # some motion within each hold
    y = np.zeros((n, 3))
    y[0] = gain(u[0])
    for k in range(1, n):
        y[k] = a * y[k - 1] + (1 - a) * gain(u[k - 1])
    meta = dict(META, input_names=["u1", "u2", "u3"], output_names=["x", "y", "z"])
    data = Dataset(np.arange(n) * 0.03, u, y, meta)
    split = contiguous_split(n)
    result = fit(direction_data(data, "forward"), split, 1, 1, (10,))
    assert result.record["training"] == "simulation-error"
    model = result.model
    low, high = np.full(3, 0.05), np.full(3, 2.0)
    ik = InverseKinematics(model, low, high, workspace=y, workspace_tolerance=1.0)  # not judged here
    # a path the true system can follow: commands moving smoothly, the positions one sample after each
    t = np.linspace(0.0, 1.0, 25)[:, None]
    truth = 1.0 + 0.5 * np.sin(2 * np.pi * t + np.array([0.0, 1.0, 2.0]))
    targets = np.empty_like(truth)
    position = gain(truth[0])                     # settled at the first command
    for k in range(len(truth)):
        position = a * position + (1 - a) * gain(truth[k])
        targets[k] = position
    tolerance = 1e-3
    answer = ik.solve(targets, rest=truth[0], tolerance=tolerance, dynamic=True)
    # the forward model's free run, settled at the first command (its held steady state), one sample on
    lag = model.spec.max_lag
    settled = ik.steady_state(answer.commands[:1])[0]
    run = model.free_run(np.vstack([np.repeat(answer.commands[:1], lag, axis=0), answer.commands, answer.commands[-1:]]),
                         np.repeat(settled[None], lag, axis=0))[lag + 1:]
    assert np.allclose(answer.predicted, run, atol=1e-9)
    assert np.all(answer.errors[1:] < tolerance), answer.errors
    # the closed-form inverse of the true system (the model is close to it, not exact)
    inverse = np.empty_like(truth)
    previous = gain(truth[0])
    for k in range(len(truth)):
        wanted = (targets[k] - a * previous) / (1 - a)
        inverse[k] = (-0.5 + np.sqrt(0.25 + 0.4 * wanted)) / 0.2
        previous = targets[k]
    assert np.max(np.abs(answer.commands[1:] - inverse[1:])) < 0.02, np.abs(answer.commands - inverse).max()
    # each target's settled answer on its own lags behind the path through the model's dynamics
    alone = ik.solve(targets, rest=truth[0], tolerance=tolerance)
    run_alone = model.free_run(np.vstack([np.repeat(alone.commands[:1], lag, axis=0), alone.commands,
                                          alone.commands[-1:]]),
                               np.repeat(ik.steady_state(alone.commands[:1]), lag, axis=0))[lag + 1:]
    assert np.max(np.linalg.norm(run_alone - targets, axis=1)) > 50 * tolerance


def test_free_run_saturates_at_the_training_range_and_the_bounds_round_trip(tmp_path):
    """A model with feedback that would run away (output = 3 x its last output) stays within its
    training range plus the margin; one-step predictions are not bounded."""
    data = toy_dataset(600)
    spec = NarxSpec(n_inputs=1, n_outputs=1, na=1, nb=1, hidden=(1,), activation="relu")
    model = NarxModel.for_data(spec, data.u, data.y)
    low, high = model.output_bounds
    span = data.y.max() - data.y.min()
    assert low[0] == pytest.approx(data.y.min() - 0.1 * span) and high[0] == pytest.approx(data.y.max() + 0.1 * span)
    with torch.no_grad():
        layers = [m for m in model.net.body if isinstance(m, torch.nn.Linear)]
        for layer in layers:
            layer.weight.zero_()
            layer.bias.zero_()
        # hidden = relu(w * y_feature), output = 3 * hidden: the normalised output triples each step
        first, last = layers
        first.weight[0, 1] = float(model.f_norm.std[1])   # undo the feature scaling of y(k-1)
        first.bias[0] = float(model.f_norm.mean[1])
        last.weight[0, 0] = 3.0
    start = np.array([[high[0] - 0.2 * span]])
    free = model.free_run(data.u[:50], start)
    assert np.all(free <= high[0] + 1e-9) and free[-1] == pytest.approx(high[0])
    model.output_bounds, model._yn_bounds = None, None
    assert model.free_run(data.u[:50], start)[-1] > 10 * high[0]   # unbounded, it runs off
    model.set_output_bounds(low, high)
    directory = save_model(model, tmp_path / "bounded", direction="forward", actuation_mode="tension",
                           arm_length=0.5, input_names=["u1"], output_names=["y1"], dt=0.03, data_hash="x")
    loaded, meta = load_model(directory)
    assert meta["output_bounds"] == {"low": low.tolist(), "high": high.tolist()}
    assert np.allclose(loaded.free_run(data.u[:50], start), free)
    with pytest.raises(ValueError):
        model.set_output_bounds(high, low)


def test_the_steady_state_of_a_model_with_a_slow_pole_is_its_fixed_point():
    """y(k+1) = a y(k) + (1 - a) g(u(k)) with a = 0.97 (a time constant of 33 samples), identified with
    output feedback: 30 samples of a held input settle it to 1 - 0.97^30 = 60 % of the way only. The
    IK's steady state is the model's fixed point: what the model's own free run reaches when the input
    is held for 3000 samples (a second method), to 1e-9 of the output range, and the system's closed
    form g(u) within the model's accuracy; its gradient is the fixed point's (finite differences)."""
    from contarm_model.inverse import InverseKinematics

    a, n = 0.97, 3000
    gain = lambda u: 0.5 * u + 0.1 * u ** 2        # noqa: E731
    rng = np.random.default_rng(5)
    u = np.repeat(rng.uniform(0.05, 2.0, (n // 60 + 1, 2)), 60, axis=0)[:n]
    y = np.zeros((n, 2))
    y[0] = gain(u[0])
    for k in range(n - 1):
        y[k + 1] = a * y[k] + (1 - a) * gain(u[k])
    data = Dataset(np.arange(n) * 0.03, u, y, {**META, "input_names": ["u1", "u2"], "output_names": ["y1", "y2"]})
    split = contiguous_split(n)
    model = fit(direction_data(data, "forward"), split, 1, 1, (6,), options=TrainOptions(max_fail=10, seed=2)).model
    ik = InverseKinematics(model, np.full(2, 0.05), np.full(2, 2.0), y)
    held = np.array([[0.4, 1.5], [1.8, 0.3], [1.0, 1.0]])
    steady = ik.steady_state(held)
    lag = model.spec.max_lag
    for inputs, answer in zip(held, steady):
        long_run = model.free_run(np.repeat(inputs[None], 3000, axis=0), np.zeros((lag, 2)))[-1]
        short_run = model.free_run(np.repeat(inputs[None], lag + 30, axis=0), np.zeros((lag, 2)))[-1]
        assert np.abs(answer - long_run).max() < 1e-9 * np.ptp(y), (answer, long_run)
        assert np.abs(short_run - long_run).max() > 0.05, (short_run, long_run)   # what 30 samples leave
        assert np.abs(answer - gain(inputs)).max() < 0.05 * np.ptp(y), (answer, gain(inputs))   # the fit's own error
    # the gradient through the fixed point (the IK's L-BFGS-B) against central differences of it
    x = torch.tensor(held[:1], dtype=torch.float64, requires_grad=True)
    ik.steady_state_torch(x)[0, 0].backward()
    h = 1e-5
    numeric = [(ik.steady_state(held[:1] + h * e)[0, 0] - ik.steady_state(held[:1] - h * e)[0, 0]) / (2 * h)
               for e in np.eye(2)]
    assert np.allclose(x.grad[0].numpy(), numeric, rtol=1e-5, atol=1e-8), (x.grad, numeric)
