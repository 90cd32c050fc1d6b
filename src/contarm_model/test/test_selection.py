"""A free run that leaves the training range is reported as a failure; grid selection ranks
forward models by free run and inverse models by one-step prediction."""
import pytest
from contarm_common.arm import load_config
from contarm_sim.actuation import Excitation
from contarm_sim.datagen import generate

from contarm_model.data import Dataset, contiguous_split
from contarm_model.identify import TrainOptions, direction_data, evaluate, fit, grid_search


@pytest.fixture(scope="module")
def arm_data():
    config = load_config("roboarm_1section")
    t, commands, applied, tips, _ = generate(config, 500, 0.03, 5, Excitation(), 0.02)
    data = Dataset(t, commands, tips, {"dt": 0.03, "input_names": config.tendon_names, "output_names": ["x", "y", "z"],
                                       "arm_length": config.length, "actuation_mode": "tension"})
    return data, contiguous_split(len(data))


@pytest.mark.untimed   # trains a model: run beside the clock-paced tests
def test_a_free_run_clamped_by_the_bounds_is_a_failure_not_a_figure(arm_data):
    data, split = arm_data
    dd = direction_data(data, "forward")
    result = fit(dd, split, 2, 1, (6,), options=TrainOptions(epochs=300, max_fail=20))
    model = result.model
    test = slice(split.test.start, split.test.stop)
    healthy = evaluate(model, dd.inputs[test], dd.outputs[test], data.arm_length, dd.output_names)
    assert healthy["free_run_saturated_samples"] == 0 and not healthy["free_run_failed"]
    record = result.record   # the training record says the same of the validation block's free run
    assert record["validation_free_run_failed"] is (record["validation_free_run_saturated"] > 0)
    # bounds inside the data's range: the free run is held at them where the arm goes beyond
    y = dd.outputs[split.train]
    middle, half = (y.max(0) + y.min(0)) / 2, (y.max(0) - y.min(0)) / 2
    model.set_output_bounds(middle - 0.3 * half, middle + 0.3 * half)
    clamped = evaluate(model, dd.inputs[test], dd.outputs[test], data.arm_length, dd.output_names)
    assert clamped["free_run_failed"] and 0 < clamped["free_run_saturated_samples"] <= clamped["samples"]


@pytest.mark.parametrize("direction, criterion", [("forward", "validation_free_run_rmse"),
                                                  ("inverse", "validation_one_step_rmse")])
def test_the_grid_ranks_each_direction_by_its_own_criterion(arm_data, direction, criterion):
    data, split = arm_data
    dd = direction_data(data, direction)
    base = {"hidden": 4, "na": 2, "nb": 1, "form": "lagged", "activation": "tanh"}
    best, rows = grid_search(dd, split, {"hidden": [2, 6], "nb": [0, 1]}, base, TrainOptions(simulation_epochs=5, epochs=30))
    chosen = [row for row in rows if row["chosen"]]
    assert len(chosen) == 1 and len(rows) == 4
    assert chosen[0][criterion] == min(row[criterion] for row in rows)
    assert all(row["score"] == row[criterion] for row in rows if not row["validation_free_run_failed"]
               or direction == "inverse")


@pytest.mark.parametrize("direction, nb, criterion", [("forward", 1, "validation_free_run_rmse"),
                                                      ("forward", 0, "validation_one_step_rmse")])
def test_starts_keep_the_seed_of_the_least_validation_error(arm_data, direction, nb, criterion):
    """--starts N: the whole training from N seeds' initial weights, the model kept the one the same
    training from that seed alone gives, chosen by the validation free run when it was trained on it
    (nb > 0) and one step ahead otherwise."""
    import numpy as np

    data, split = arm_data
    dd = direction_data(data, direction)
    options = TrainOptions(epochs=30, max_fail=4, simulation_epochs=4, seed=5)
    alone = [fit(dd, split, 2, nb, (4,), options=TrainOptions(**{**options.__dict__, "seed": s})) for s in (5, 6, 7)]
    scores = [r.record[criterion] for r in alone]
    chosen = fit(dd, split, 2, nb, (4,), options=TrainOptions(**{**options.__dict__, "starts": 3}))
    k = int(np.argmin(scores))
    assert chosen.record["seed"] == 5 + k
    assert [s["seed"] for s in chosen.record["starts"]] == [5, 6, 7]
    assert [s["score"] for s in chosen.record["starts"]] == pytest.approx(scores, rel=1e-9)
    test = slice(split.test.start, split.test.stop)
    u = dd.inputs[test]
    assert np.allclose(chosen.model.free_run(u, dd.outputs[test][:2]), alone[k].model.free_run(u, dd.outputs[test][:2]))
    with pytest.raises(ValueError, match="starts"):
        fit(dd, split, 2, nb, (4,), options=TrainOptions(starts=0))


def test_train_refuses_starts_below_one(tmp_path, capsys):
    from contarm_model.train_cli import main as train_main

    assert train_main(["--data", str(tmp_path / "none.npz"), "--direction", "forward", "--out", str(tmp_path / "m"),
                       "--starts", "0"]) == 2
    assert "--starts >= 1" in capsys.readouterr().err
