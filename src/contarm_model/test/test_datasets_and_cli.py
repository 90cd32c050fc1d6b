"""Datasets from bags, and the train / evaluate executables run as a user runs them."""
from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from contarm_common.executables import find_executable
from contarm_common.recording import BagRecorder
from contarm_model.bagdata import dataset_from_bag
from contarm_model.data import DataError, load_npz, save_npz
from geometry_msgs.msg import PointStamped
from rclpy.serialization import serialize_message

from contarm_interfaces.msg import TendonCommand


def run(package, name, *args, timeout=600):
    return subprocess.run([str(find_executable(package, name)), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def small_data(tmp_path_factory):
    """600 samples of the one-section arm, as a dataset file and as a bag."""
    base = tmp_path_factory.mktemp("data")
    out, bag = base / "data.npz", base / "bag"
    result = run("contarm_sim", "datagen", "--config", "roboarm_1section", "--samples", 600, "--seed", 4,
                 "--out", out, "--bag", bag, "--quiet")
    assert result.returncode == 0, result.stderr
    return out, bag


def test_dataset_from_our_bag_equals_the_dataset_file(small_data):
    npz, bag = small_data
    from_file = load_npz(npz)
    from_bag = dataset_from_bag(bag, arm_length=0.295)
    assert from_bag.dt == pytest.approx(0.03)
    assert from_bag.input_names == ["s1_t1", "s1_t2", "s1_t3"] and from_bag.meta["actuation_mode"] == "tension"
    assert np.allclose(from_bag.u, from_file.u) and np.allclose(from_bag.y, from_file.y)
    # actuator_state instead of tendon_command gives the applied tensions
    applied = dataset_from_bag(bag, input_topic="/actuator_state", arm_length=0.295)
    assert np.allclose(applied.u, np.load(npz)["u_applied"])


def _write_bag(path, commands, positions):
    with BagRecorder(path) as bag:
        bag.add_topic("/tendon_command", "contarm_interfaces/msg/TendonCommand")
        bag.add_topic("/ee_position", "geometry_msgs/msg/PointStamped")
        for ns, values in commands:
            msg = TendonCommand(values=values)
            msg.header.stamp = Time(sec=ns // 10 ** 9, nanosec=ns % 10 ** 9)
            bag.write("/tendon_command", serialize_message(msg), ns)
        for ns, xyz in positions:
            msg = PointStamped()
            msg.header.stamp = Time(sec=ns // 10 ** 9, nanosec=ns % 10 ** 9)
            msg.point.x, msg.point.y, msg.point.z = xyz
            bag.write("/ee_position", serialize_message(msg), ns)


def test_bag_alignment_handles_duplicates_and_gaps(tmp_path):
    dt = 30_000_000
    stamps = [1_000_000_000 + k * dt for k in range(40)]
    commands = [(s - 5_000_000, [float(k), 0.0, 1.0]) for k, s in enumerate(stamps)]
    positions = [(s + 1_000_000, (k * 0.001, 0.0, 0.5)) for k, s in enumerate(stamps) if k not in (10, 11)]
    positions.append((stamps[5] + 1_000_000, (99.0, 0.0, 0.5)))  # duplicate stamp, received later: kept
    _write_bag(tmp_path / "ok", commands, positions)
    data = dataset_from_bag(tmp_path / "ok", arm_length=0.3)
    assert len(data) == 40 and data.meta["interpolated_outputs"] == 2
    assert data.y[10, 0] == pytest.approx(0.010) and data.y[11, 0] == pytest.approx(0.011)  # interpolated
    assert data.y[5, 0] == 99.0
    assert np.array_equal(data.u[:, 0], np.arange(40.0))  # zero-order hold of the command before each sample
    long_gap = [p for p in positions if not stamps[15] <= p[0] <= stamps[30]]
    _write_bag(tmp_path / "gap", commands, long_gap)
    with pytest.raises(DataError, match="missing /ee_position samples"):
        dataset_from_bag(tmp_path / "gap", arm_length=0.3)
    with pytest.raises(DataError, match="no output topic"):
        dataset_from_bag(tmp_path / "ok", output_topic="/nope", arm_length=0.3)
    with pytest.raises(DataError, match="arm length"):
        dataset_from_bag(tmp_path / "ok")


def test_lockstep_bag_pairs_each_answer_with_the_next_command(tmp_path):
    dt = 30_000_000
    stamps = [2_000_000_000 + k * dt + (k % 3) * 700_000 for k in range(30)]   # a jittery sender
    commands = [(s, [float(k), 0.0, 1.0]) for k, s in enumerate(stamps)]
    answers = [(s, (k * 0.001, 0.0, 0.5)) for k, s in enumerate(stamps)]     # the state command k produced
    _write_bag(tmp_path / "lockstep", commands, answers)
    data = dataset_from_bag(tmp_path / "lockstep", arm_length=0.3, lockstep=True)
    assert len(data) == 29 and data.meta["lockstep"]
    assert np.array_equal(data.u[:, 0], np.arange(1.0, 30.0))              # u(k) ...
    assert np.allclose(data.y[:, 0], np.arange(29) * 0.001)                 # ... y(k): the answer to u(k-1)
    assert data.dt == pytest.approx(0.03, abs=1e-3)
    saved = load_npz(save_npz(data, tmp_path / "lockstep.npz"))
    assert np.array_equal(saved.u, data.u) and np.array_equal(saved.y, data.y) and saved.meta["lockstep"]
    # fed faster than real time (excitation_node period < dt): the stamps are the wall clock's, the sample
    # time is the one given
    given = dataset_from_bag(tmp_path / "lockstep", arm_length=0.3, lockstep=True, dt=0.1)
    assert given.dt == 0.1 and np.allclose(given.t, np.arange(29) * 0.1)
    assert np.array_equal(given.u, data.u) and np.array_equal(given.y, data.y)
    with pytest.raises(DataError, match="sample time must be > 0"):
        dataset_from_bag(tmp_path / "lockstep", arm_length=0.3, lockstep=True, dt=-0.03)
    _write_bag(tmp_path / "missing", commands, answers[:10] + answers[11:])
    with pytest.raises(DataError, match="command 10 of 30 has no answer"):
        dataset_from_bag(tmp_path / "missing", arm_length=0.3, lockstep=True)
    _write_bag(tmp_path / "real", commands, [(s + 4_000_000, xyz) for s, xyz in answers])
    with pytest.raises(DataError, match="not a lockstep"):
        dataset_from_bag(tmp_path / "real", arm_length=0.3, lockstep=True)


@pytest.mark.untimed   # trains a model: run beside the clock-paced tests
def test_train_and_evaluate(tmp_path, small_data, capsys):
    """The installed train and evaluate executables, then (in process: the same main(), without a
    second torch start-up each) a bag's data, an input disturbance and an inverse model."""
    from contarm_model import evaluate_cli, train_cli

    def in_process(main, *args) -> str:
        code = main([str(a) for a in args])
        captured = capsys.readouterr()
        assert code == 0, captured.err
        return captured.out

    npz, bag = small_data
    model = tmp_path / "fk"
    result = run("contarm_model", "train", "--data", npz, "--direction", "forward", "--out", model, "--na", 2,
                 "--nb", 1, "--hidden", 8, "--epochs", 30, "--simulation-epochs", 5, "--quiet")
    assert result.returncode == 0, result.stderr
    meta = json.loads((model / "model.json").read_text())
    assert meta["spec"]["na"] == 2 and meta["direction"] == "forward" and meta["arm_length"] == pytest.approx(0.295)
    # output feedback: trained on its free run by default, never worse on validation than its start
    training = meta["training"]
    assert training["training"] == "simulation-error" and 1 <= training["simulation_epochs"] <= 5
    assert training["validation_free_run_rmse"] <= training["series_parallel_validation_free_run_rmse"]
    assert set(meta["metrics"]["test"]) >= {"one_step", "free_run"}
    out = run("contarm_model", "evaluate", "--model", model, "--data", npz, "--json", "--plots", tmp_path / "plots")
    assert out.returncode == 0, out.stderr
    metrics = json.loads(out.stdout)
    for kind in ("one_step", "free_run"):
        assert set(metrics[kind]) == {"x", "y", "z"}
        assert set(metrics[kind]["x"]) >= {"rmse", "mae", "mean", "std", "max", "max_pct_L", "mae_pct_L"}
    assert metrics["free_run"] == meta["metrics"]["test"]["free_run"]  # the same held-out block
    assert len(list((tmp_path / "plots").glob("*.png"))) == 6
    # from the bag, with L from the arm config
    from_bag = in_process(evaluate_cli.main, "--model", model, "--data", bag, "--config", "roboarm_1section",
                          "--json", "--input-disturbance", 0.11)
    assert json.loads(from_bag)["input_disturbance"] == 0.11

    # an inverse model, checked with the forward one
    inverse = tmp_path / "ik"
    in_process(train_cli.main, "--data", npz, "--direction", "inverse", "--out", inverse, "--na", 2, "--nb", 1,
               "--hidden", 8, "--epochs", 30, "--quiet")
    inverse_metrics = json.loads(in_process(evaluate_cli.main, "--model", inverse, "--data", npz, "--forward",
                                            model, "--json"))
    assert set(inverse_metrics["free_run"]) == {"s1_t1", "s1_t2", "s1_t3"}
    assert set(inverse_metrics["forward_check"]) == {"x", "y", "z"}


def test_cli_refusals(tmp_path, small_data, capsys):
    """The refusals through the tools' own main() (their argument checks are all in it; the installed
    executables run in the tests above), each exit 2 with one line saying why."""
    from contarm_model import evaluate_cli, train_cli
    from contarm_sim import datagen

    def refused(main, *args) -> str:
        code = main([str(a) for a in args])
        err = capsys.readouterr().err
        assert code == 2 and "Traceback" not in err, (args, code, err)
        return err

    npz, _ = small_data
    model = tmp_path / "fk"
    assert train_cli.main([str(a) for a in ("--data", npz, "--direction", "forward", "--out", model, "--hidden", 3,
                                            "--epochs", 2, "--quiet")]) == 0
    assert "refusing to overwrite" in refused(train_cli.main, "--data", npz, "--direction", "forward", "--out",
                                              model, "--quiet")
    # data of another arm (6 tendons) for a 3-tendon model
    other = tmp_path / "other.npz"
    assert datagen.main(["--config", "roboarm", "--samples", "100", "--out", str(other), "--quiet"]) == 0
    assert "3 -> 3 channels" in refused(evaluate_cli.main, "--model", model, "--data", other, "--json")
    assert "not a model directory" in refused(evaluate_cli.main, "--model", tmp_path / "none", "--data", npz)
    assert "bad grid item" in refused(train_cli.main, "--data", npz, "--direction", "forward", "--out",
                                      tmp_path / "g", "--grid", "depth=2")
    assert "--simulation-epochs >= 1" in refused(train_cli.main, "--data", npz, "--direction", "forward", "--out",
                                                 tmp_path / "s", "--nb", 1, "--simulation-epochs", 0)
    # 600 samples split 459 / 81 / 60 (train, validation, test): an 81-sample validation block holds no
    # regressor row of a model looking 100 samples back
    short = refused(train_cli.main, "--data", npz, "--direction", "forward", "--out", tmp_path / "t", "--na", 100,
                    "--quiet")
    assert "the validation block has 81 samples" in short and not (tmp_path / "t").exists(), short
