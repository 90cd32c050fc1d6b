"""The inputs' dead band before the play: a position servo's horn that holds within its margin of the
goal and runs to it otherwise, and a spool that follows the horn through the gear backlash.

References independent of the code under test: the operators' values worked by hand, and the AX-12
motion model of contarm_common.servo (the e-Manual's goal, margin and backlash, stepped as the
simulator steps it), whose spool the two operators must give exactly.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from contarm_common.servo import ServoMotion
from contarm_model.data import Dataset, contiguous_split
from contarm_model.identify import TrainOptions, direction_data, fit, parse_grid
from contarm_model.modelio import load_model, save_model
from contarm_model.narx import (NarxModel, NarxSpec, SpecError, dead_band_operator, dead_band_operator_torch,
                                input_operators)
from contarm_model.train_cli import main as train_main

META = {"dt": 0.03, "actuation_mode": "tension", "input_names": ["u1"], "output_names": ["y1"], "arm_length": 0.5}


def small_dataset(n: int = 400) -> Dataset:
    """y(k) = 0.7 y(k-1) + 0.3 tanh(u(k-1)), u a sum of sines: enough to train and save a model."""
    t = np.arange(n) * 0.03
    u = 0.5 * np.sin(2 * np.pi * 0.23 * t) + 0.3 * np.sin(2 * np.pi * 0.67 * t + 1.0)
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.7 * y[k - 1] + 0.3 * np.tanh(u[k - 1])
    return Dataset(t, u, y, dict(META))


def test_the_dead_band_by_hand():
    u = np.array([[0.0], [0.3], [0.6], [0.5], [0.1], [0.05]])
    # m = 0.4: holds at 0 through 0.3, takes 0.6, holds through 0.5, takes 0.1, holds at 0.05
    expected = [0.0, 0.0, 0.6, 0.6, 0.1, 0.1]
    assert dead_band_operator(u, 0.4)[:, 0].tolist() == pytest.approx(expected)
    assert dead_band_operator_torch(torch.as_tensor(u), 0.4)[:, 0].tolist() == pytest.approx(expected)
    assert dead_band_operator(u[:3], 0.4, initial=[0.3])[:, 0].tolist() == pytest.approx([0.3, 0.3, 0.3])
    assert np.allclose(dead_band_operator(np.full((4, 3), 2.5), 0.1), 2.5)   # a held input is given back


def test_the_dead_band_passes_the_input_s_derivative_only_where_it_takes_it():
    u = torch.tensor([[0.0], [1.0], [1.2], [0.1]], requires_grad=True)
    out = dead_band_operator_torch(u, 0.5)   # 0, 1.0 (taken), 1.0 (held), 0.1 (taken)
    grads = [torch.autograd.grad(out[k, 0], u, retain_graph=True)[0][:, 0].tolist() for k in range(4)]
    assert grads[1] == [0.0, 1.0, 0.0, 0.0] and grads[2] == [0.0, 1.0, 0.0, 0.0] and grads[3] == [0.0, 0.0, 0.0, 1.0]


def test_dead_band_and_play_give_the_ax12_s_spool_exactly():
    """The servo model (contarm_common.servo, the e-Manual's position loop: compliance margin 0, i.e. half
    a tick, and a backlash of 0.9 ticks) stepped once per sample toward goals that move less than it can
    run in a sample: its spool is the play of half the backlash after the dead band of the margin."""
    rng = np.random.default_rng(7)
    goals = 500.0 + np.cumsum(rng.normal(0.0, 0.8, (400, 3)), axis=0)    # [ticks]
    servo = ServoMotion(3, compliance_margin=0.0, backlash=0.9, start=500.0)
    spool = np.array([servo.step(goal, 0.03) for goal in goals])          # 36 ticks a sample at 59 rpm
    spec = NarxSpec(3, 1, input_dead_band=0.5, input_play=0.45)
    played, _ = input_operators(spec, goals, state=np.full(3, 500.0))
    assert np.abs(played - spool).max() < 1e-12
    # the play alone (the recipe before) misses it by up to a dead band
    alone, _ = input_operators(NarxSpec(3, 1, input_play=0.95), goals, state=np.full(3, 500.0))
    assert np.abs(alone - spool).max() > 0.3


def test_a_free_run_carries_both_operators_states_through_a_stream():
    """A free run in pieces (narx_node's running estimate) with each piece's operator state from the one
    before continues the whole run exactly; started at rest it need not."""
    spec = NarxSpec(2, 1, na=2, nb=2, hidden=(4,), input_dead_band=0.25, input_play=0.2)
    rng = np.random.default_rng(2)
    u, y = np.cumsum(rng.normal(0, 0.3, (200, 2)), axis=0), rng.normal(0, 1, (200, 1))
    model = NarxModel.for_data(spec, u, y, seed=3)
    lag, j = spec.max_lag, 120
    full = model.free_run(u, y[:lag])
    _, state = input_operators(spec, u[:j - lag])
    part = model.free_run(u[j - lag:], full[j - lag:j], input_initial=state)
    assert np.allclose(part[lag:], full[j:], atol=1e-12)
    assert not np.allclose(model.free_run(u[j - lag:], full[j - lag:j])[lag:], full[j:], atol=1e-6)
    # the torch path (simulation-error training, the IK) sees the same played inputs
    assert np.allclose(model.normalised_inputs_torch(torch.as_tensor(u)).numpy(), model.normalised_inputs(u))
    with pytest.raises(ValueError, match="state"):
        input_operators(spec, u, state=np.zeros((3, 2)))


def test_the_dead_band_is_saved_with_the_model_and_bad_ones_are_refused(tmp_path, capsys):
    data = small_dataset()
    split = contiguous_split(len(data))
    result = fit(direction_data(data, "forward"), split, 2, 1, (3,),
                 options=TrainOptions(simulation_epochs=3, epochs=3), input_play=0.05, input_dead_band=0.02)
    assert result.model.spec.input_dead_band == 0.02
    directory = save_model(result.model, tmp_path / "m", direction="forward", actuation_mode="tension",
                           arm_length=0.5, input_names=["u1"], output_names=["y1"], dt=0.03, data_hash="x")
    loaded, meta = load_model(directory)
    assert meta["spec"]["input_dead_band"] == 0.02 and loaded.spec.input_dead_band == 0.02
    u, y = data.u[split.test], data.y[split.test]
    assert np.allclose(loaded.free_run(u, y[:2]), result.model.free_run(u, y[:2]))
    assert NarxSpec.from_json({k: v for k, v in meta["spec"].items() if k != "input_dead_band"}).input_dead_band == 0.0
    bad = json.loads((directory / "model.json").read_text())
    bad["spec"]["input_dead_band"] = float("inf")
    (directory / "model.json").write_text(json.dumps(bad))
    with pytest.raises(Exception, match="input_dead_band"):
        load_model(directory)
    with pytest.raises(SpecError, match="input_dead_band"):
        NarxSpec(1, 1, input_dead_band=-0.1)
    assert parse_grid(["input_dead_band=0,0.005"]) == {"input_dead_band": [0.0, 0.005]}
    with pytest.raises(ValueError, match="input_dead_band"):
        parse_grid(["input_dead_band=-1"])
    assert train_main(["--data", str(tmp_path / "none.npz"), "--direction", "forward", "--out",
                       str(tmp_path / "m2"), "--input-dead-band", "nan"]) == 2
    assert "--input-dead-band" in capsys.readouterr().err
