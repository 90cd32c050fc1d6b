"""The inputs' play (backlash) operator: a servo's hidden state between command and tendon.

References independent of the code under test: the play operator's values worked by hand; a follower
in a slot of width 2r pushed by a driver moved in fine steps (the mechanism the operator abstracts);
a toy system with a gear backlash in front of it, identified with and without the operator.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from contarm_model.data import Dataset, contiguous_split
from contarm_model.identify import TrainOptions, direction_data, fit, free_run_rmse, parse_grid
from contarm_model.modelio import load_model, save_model
from contarm_model.narx import NarxModel, NarxSpec, SpecError, play_operator, play_operator_torch
from contarm_model.train_cli import main as train_main

META = {"dt": 0.03, "actuation_mode": "tension", "input_names": ["u1"], "output_names": ["y1"], "arm_length": 0.5}


def follower_in_a_slot(driver: np.ndarray, half_width: float, substeps: int = 200) -> np.ndarray:
    """The follower's position at each sample while the driver moves linearly between samples in fine
    steps and pushes the follower only at the slot's ends (|driver - follower| <= half_width)."""
    follower, out = float(driver[0]), []
    for k, target in enumerate(driver):
        start = driver[k - 1] if k else target
        for s in np.linspace(start, target, substeps):
            if s - follower > half_width:
                follower = s - half_width
            elif follower - s > half_width:
                follower = s + half_width
        out.append(follower)
    return np.array(out)


def test_the_play_operator_by_hand_and_as_the_follower_in_a_slot():
    u = np.array([[0.0], [1.0], [0.5], [2.0], [1.9], [1.0]])
    # by hand, r = 0.2: at rest at 0, pushed up to 0.8, back to 0.7, up to 1.8, held, down to 1.2
    expected = [0.0, 0.8, 0.7, 1.8, 1.8, 1.2]
    assert play_operator(u, 0.2)[:, 0].tolist() == pytest.approx(expected)
    assert play_operator_torch(torch.as_tensor(u), 0.2)[:, 0].tolist() == pytest.approx(expected)
    # started from a given state (the output before row 0)
    assert play_operator(u[:2], 0.2, initial=[0.5])[:, 0].tolist() == pytest.approx([0.2, 0.8])
    rng = np.random.default_rng(4)
    driver = np.cumsum(rng.normal(0, 0.3, 300))
    assert np.allclose(play_operator(driver[:, None], 0.25)[:, 0], follower_in_a_slot(driver, 0.25), atol=1e-9)
    # a held input gives the input back: steady states do not change
    assert np.allclose(play_operator(np.full((5, 2), 1.3), 0.1), 1.3)


def test_the_play_passes_the_input_s_derivative_only_while_it_pushes():
    u = torch.tensor([[0.0], [1.0], [0.9], [0.5]], requires_grad=True)
    out = play_operator_torch(u, 0.2)   # 0, 0.8 (pushed), 0.8 (inside), 0.7 (pushed from above)
    grads = [torch.autograd.grad(out[k, 0], u, retain_graph=True)[0][:, 0].tolist() for k in range(4)]
    assert grads[1] == [0.0, 1.0, 0.0, 0.0]
    assert grads[2] == [0.0, 1.0, 0.0, 0.0]    # held where row 1 left it
    assert grads[3] == [0.0, 0.0, 0.0, 1.0]


def backlash_dataset(n: int = 2000, half_width: float = 0.15, seed: int = 0) -> Dataset:
    """y(k) = 0.7 y(k-1) + 0.3 tanh(b(k-1)), b the input through a gear backlash of `half_width`
    (the follower in a slot): the output depends on which way the input came."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.03
    u = sum(rng.uniform(0.3, 0.6) * np.sin(2 * np.pi * f * t + rng.uniform(0, 6.3)) for f in (0.11, 0.23, 0.41, 0.67))
    b = follower_in_a_slot(u, half_width, substeps=20)
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.7 * y[k - 1] + 0.3 * np.tanh(b[k - 1])
    return Dataset(t, u, y, dict(META))


@pytest.mark.untimed   # trains models
def test_a_backlash_in_front_of_a_system_is_learnt_with_the_input_play_and_missed_without():
    """The same recipe with and without the play operator on a system behind a backlash: lags of the
    input cannot tell the way it came, the operator's state can (the twin's servos' case)."""
    data = backlash_dataset()
    split = contiguous_split(len(data))
    dd = direction_data(data, "forward")
    u, y = dd.inputs[split.test], dd.outputs[split.test]
    options = TrainOptions(max_fail=10, seed=1)
    plain = free_run_rmse(fit(dd, split, 3, 2, (8,), options=options).model, u, y)
    played = fit(dd, split, 3, 2, (8,), options=options, input_play=0.15)
    assert played.model.spec.input_play == 0.15
    with_play = free_run_rmse(played.model, u, y)
    scale = float(np.std(y))
    # seeds 1 and 2: 0.0008 and 0.0012 against 0.0070 and 0.0049 (std 0.48)
    assert with_play < plain / 3 and with_play < 0.005 * scale, (with_play, plain, scale)


def test_a_free_run_carries_the_play_state_it_is_given():
    """A free run started part way (narx_node's running estimate) with the play's output before its
    first row continues the whole run exactly; started at rest it need not."""
    spec = NarxSpec(2, 1, na=2, nb=2, hidden=(4,), input_play=0.3)
    rng = np.random.default_rng(2)
    u, y = np.cumsum(rng.normal(0, 0.4, (200, 2)), axis=0), rng.normal(0, 1, (200, 1))
    model = NarxModel.for_data(spec, u, y, seed=3)
    lag = spec.max_lag
    full = model.free_run(u, y[:lag])
    j = 120
    played = play_operator(u, 0.3)
    part = model.free_run(u[j - lag:], full[j - lag:j], input_initial=played[j - lag - 1])
    assert np.allclose(part[lag:], full[j:], atol=1e-12)
    assert not np.allclose(model.free_run(u[j - lag:], full[j - lag:j])[lag:], full[j:], atol=1e-6)


def test_the_play_is_saved_with_the_model_and_older_models_load_without_it(tmp_path):
    data = backlash_dataset(400)
    split = contiguous_split(len(data))
    result = fit(direction_data(data, "forward"), split, 2, 1, (3,),
                 options=TrainOptions(simulation_epochs=3, epochs=3), input_play=0.05)
    directory = save_model(result.model, tmp_path / "m", direction="forward", actuation_mode="tension",
                           arm_length=0.5, input_names=["u1"], output_names=["y1"], dt=0.03, data_hash="x")
    loaded, meta = load_model(directory)
    assert meta["spec"]["input_play"] == 0.05 and loaded.spec.input_play == 0.05
    u, y = data.u[split.test], data.y[split.test]
    assert np.allclose(loaded.free_run(u, y[:2]), result.model.free_run(u, y[:2]))
    assert NarxSpec.from_json({k: v for k, v in meta["spec"].items() if k != "input_play"}).input_play == 0.0
    meta_path = directory / "model.json"
    bad = json.loads(meta_path.read_text())
    bad["spec"]["input_play"] = -0.1
    meta_path.write_text(json.dumps(bad))
    with pytest.raises(Exception, match="input_play"):
        load_model(directory)


def test_bad_input_plays_are_refused(tmp_path, capsys):
    with pytest.raises(SpecError, match="input_play"):
        NarxSpec(1, 1, input_play=float("nan"))
    assert parse_grid(["input_play=0,0.005,0.01"]) == {"input_play": [0.0, 0.005, 0.01]}
    with pytest.raises(ValueError, match="input_play"):
        parse_grid(["input_play=-1"])
    with pytest.raises(ValueError, match="input_play"):
        parse_grid(["input_play=a"])
    assert train_main(["--data", str(tmp_path / "none.npz"), "--direction", "forward", "--out",
                       str(tmp_path / "m"), "--input-play", "-0.01"]) == 2
    assert "--input-play" in capsys.readouterr().err


def test_the_grid_over_the_play_marks_one_choice_the_best_by_validation():
    from contarm_model.identify import grid_search

    data = backlash_dataset(900)
    split = contiguous_split(len(data))
    best, rows = grid_search(direction_data(data, "forward"), split, parse_grid(["input_play=0,0.15"]),
                             {"hidden": (4,), "na": 2, "nb": 1, "form": "lagged", "activation": "tanh"},
                             TrainOptions(simulation_epochs=5, epochs=30))
    assert [r["input_play"] for r in rows] == [0.0, 0.15] and sum(r["chosen"] for r in rows) == 1
    chosen = next(r for r in rows if r["chosen"])
    assert chosen["validation_free_run_rmse"] == min(r["validation_free_run_rmse"] for r in rows)
    assert chosen["input_play"] == best.model.spec.input_play
