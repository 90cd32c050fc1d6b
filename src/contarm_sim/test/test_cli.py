"""The solve and datagen executables, run as a user runs them (installed console scripts)."""
from __future__ import annotations

import io
import json
import subprocess

import numpy as np
import pytest
from contarm_common.arm import load_config
from contarm_common.executables import find_executable, run_in_process
from contarm_sim.reference import ReferenceSolver
from contarm_sim.solver import Loads, StaticSolver
from rosbags.highlevel import AnyReader

pytestmark = pytest.mark.untimed   # whole datasets through the tools: at nice 19 beside the clock-paced tests


def executable(name: str) -> str:
    return str(find_executable("contarm_sim", name))


def run(name, *args):
    return subprocess.run([executable(name), *map(str, args)], capture_output=True, text=True, timeout=300)


def test_solve_json(tmp_path):
    result = run("solve", "--config", "roboarm", "--tensions", 1.0, 0.05, 0.05, 0.05, 0.05, 0.5, "--json",
                 "--plot", tmp_path / "shape.png")
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    expected = StaticSolver(load_config("roboarm")).solve(Loads(np.array([1.0, 0.05, 0.05, 0.05, 0.05, 0.5])))
    assert np.allclose(data["tip_position"], expected.tip_position, atol=1e-9)
    assert np.array(data["tip_rotation"]).shape == (3, 3)
    assert data["residual"] < 1e-7 and data["iterations"] >= 1
    assert np.array(data["backbone"]).shape[1] == 3
    assert (tmp_path / "shape.png").stat().st_size > 10_000


@pytest.mark.parametrize("args, complaint", [
    (["--tensions", 1, 1], "expected 6 values"),
    (["--tensions", 1, 1, 1, 1, 1, "nan"], "not a finite number"),
    (["--tensions", 1, 1, 1, 1, 1, 9], "outside the limits"),
    (["--tensions", 1, 1, 1, 1, 1, 1, "--tip-force", 1, 2], "expected 3 argument"),
])
def test_solve_errors_are_one_line(args, complaint):
    result = run("solve", "--config", "roboarm", *args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and complaint in lines[0], result.stderr


def test_solve_reports_non_convergence():
    # a large sideways load with a budget of one Newton iteration per load step
    result = run("solve", "--config", "roboarm", "--tensions", *[0.05] * 6, "--tip-force", 0.1, 0, 0,
                 "--max-iterations", 1)
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "did not converge" in result.stderr


def test_datagen_writes_the_dataset_and_bag(tmp_path):
    out, bag = tmp_path / "data.npz", tmp_path / "bag"
    result = run("datagen", "--config", "roboarm", "--samples", 250, "--dt", 0.03, "--seed", 3,
                 "--out", out, "--bag", bag, "--quiet")
    assert result.returncode == 0, result.stderr
    data = np.load(out)
    assert data["t"].shape == (250,) and data["u"].shape == (250, 6) and data["y"].shape == (250, 3)
    meta = json.loads(str(data["meta"]))
    assert meta["dt"] == 0.03 and meta["actuation_mode"] == "tension"
    assert meta["input_names"][0] == "s1_t1" and meta["output_names"] == ["x", "y", "z"]
    assert meta["arm_length"] == pytest.approx(0.59) and "sections:" in meta["config"]
    # the outputs are the static shapes of the lagged tensions
    solver = StaticSolver(load_config("roboarm"))
    for k in (0, 100, 249):
        assert np.allclose(solver.solve(Loads(data["u_applied"][k])).tip_position, data["y"][k], atol=1e-7)
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {"/tendon_command": 250, "/actuator_state": 250, "/ee_position": 250, "/backbone": 250}
        positions = [reader.deserialize(raw, c.msgtype).point for c, _, raw in reader.messages()
                     if c.topic == "/ee_position"]
    assert np.allclose([[p.x, p.y, p.z] for p in positions], data["y"])


def test_datagen_is_deterministic_for_a_seed(tmp_path):
    """Twice alike, the second time in process (run_in_process: what demo and report do) and again on
    two workers."""
    outs = []
    for name, workers in (("a", 1), ("b", 1), ("c", 2)):
        out = tmp_path / f"{name}.npz"
        args = ["--config", "roboarm_1section", "--samples", 300, "--seed", 9, "--out", out, "--workers", workers,
                "--quiet"]
        if name == "b":
            assert run_in_process("contarm_sim", "datagen", args) == 0
        else:
            result = run("datagen", *args)
            assert result.returncode == 0, result.stderr
        outs.append(np.load(out))
    assert np.array_equal(outs[0]["y"], outs[1]["y"]) and np.array_equal(outs[0]["u"], outs[1]["u"])
    assert np.allclose(outs[0]["y"], outs[2]["y"], rtol=0, atol=2e-6)  # other workers: same within the solver tolerance


@pytest.mark.parametrize("args, complaint", [
    (["--samples", 0], "--samples must be >= 1"),
    (["--samples", 10, "--dt", -1], "--dt must be > 0"),
    (["--samples", 10, "--amplitude", 2], "amplitude"),
])
def test_datagen_errors(tmp_path, args, complaint):
    result = run("datagen", "--config", "roboarm", "--out", tmp_path / "x.npz", *args)
    assert result.returncode == 2 and complaint in result.stderr
    # in process: the same status, the complaint on the stderr given (argparse's exit included)
    stderr = io.StringIO()
    assert run_in_process("contarm_sim", "datagen", ["--config", "roboarm", "--out", tmp_path / "x.npz", *args],
                          stderr=stderr) == 2 and complaint in stderr.getvalue()
    assert run_in_process("contarm_sim", "datagen", ["--no-such-option"], stderr=stderr) == 2
    with pytest.raises(FileNotFoundError, match="no console script"):
        run_in_process("contarm_sim", "no_such_tool", [])


def test_compiled_solver_agrees_with_the_plain_scipy_version():
    config = load_config("roboarm_1section")
    loads = Loads(np.array([1.0, 0.05, 0.3]))
    reference_tip, _ = ReferenceSolver(config).solve(loads)
    assert np.linalg.norm(StaticSolver(config).solve(loads).tip_position - reference_tip) < 1e-6


def test_simulate_writes_the_dataset_schema_and_releases_a_tip_force(tmp_path):
    """--release: the static shape under the force at t = 0, then free vibration about the unloaded
    shape; an input CSV held row by row; bad input refused with one line."""
    config = load_config("roboarm_1section")
    out = tmp_path / "ring.npz"
    result = run("simulate", "--config", "roboarm_1section", "--duration", 0.6, "--tip-force", 0.01, 0, 0,
                 "--release", "--out", out, "--plot", tmp_path / "ring.png", "--quiet")
    assert result.returncode == 0, result.stderr
    data = np.load(out)
    meta = json.loads(str(data["meta"]))
    assert meta["dt"] == 0.03 and meta["input_names"] == config.tendon_names and meta["release"]
    assert data["t"].shape == (21,) and data["u"].shape == (21, 3) and data["y"].shape == (21, 3)
    loaded = StaticSolver(config).solve(Loads(np.full(3, config.actuation.pretension), np.array([0.01, 0, 0])))
    free = StaticSolver(config).solve(Loads(np.full(3, config.actuation.pretension)))
    assert np.linalg.norm(data["y"][0] - loaded.tip_position) < 1e-6
    swing = data["y"][:, 0] - free.tip_position[0]
    assert swing[0] > 0.005 and swing.min() < -0.5 * swing[0]      # it swings through the rest shape
    assert data["backbone"].shape[0] == 21 and (tmp_path / "ring.png").stat().st_size > 10000
    csv = tmp_path / "tensions.csv"
    csv.write_text("t,s1_t1,s1_t2,s1_t3\n0.0,0.05,0.05,0.05\n0.3,1.0,0.05,0.05\n")
    stepped = run("simulate", "--config", "roboarm_1section", "--duration", 0.6, "--input", csv,
                  "--out", tmp_path / "step.npz", "--quiet")
    assert stepped.returncode == 0, stepped.stderr
    u = np.load(tmp_path / "step.npz")["u"]
    assert np.allclose(u[:10, 0], 0.05) and np.allclose(u[10:, 0], 1.0)
    for bad, complaint in ((["--tensions", 1.0], "needs 3 values"), (["--tensions", 99, 0.05, 0.05], "outside"),
                           (["--input", tmp_path / "missing.csv"], "--input")):
        refused = run("simulate", "--config", "roboarm_1section", "--duration", 0.1, *bad, "--out", tmp_path / "x.npz")
        assert refused.returncode == 2 and complaint in refused.stderr and "Traceback" not in refused.stderr


def test_simulate_drives_the_twin_through_its_servos(tmp_path, capsys):
    """roboarm_twin: a commanded tension step reaches the tendon no faster than the spring at the
    servo's speed limit, k r (59 rpm) per second; roboarm (no servo block) takes it at once."""
    from contarm_sim import simulate_cli

    for name in ("roboarm_twin", "roboarm"):
        code = simulate_cli.main(["--config", name, "--duration", "0.3", "--tensions", "2.0", "0.05", "0.05",
                                  "0.05", "0.05", "0.05", "--out", str(tmp_path / f"{name}.npz"), "--quiet"])
        assert code == 0, capsys.readouterr().err
    twin, arm = np.load(tmp_path / "roboarm_twin.npz"), np.load(tmp_path / "roboarm.npz")
    config = load_config("roboarm_twin")
    act = config.actuation
    rate = act.tendon_stiffness * act.spool_radius * 59.0 * 2 * np.pi / 60      # [N/s]
    rise = np.diff(twin["u_applied"][:, 0]) / 0.03
    assert np.all(rise <= rate * 1.0001) and rise[:4].min() > 0.9 * rate      # the speed limit, reached
    assert abs(twin["u_applied"][-1, 0] - 2.0) < 0.011                        # there, within a tick's spring
    assert np.allclose(arm["u_applied"][1:, 0], 2.0) and np.all(twin["u"][:, 0] == 2.0)
    assert "servo dynamics" in json.loads(str(twin["meta"]))["actuator"]


def test_datagen_dynamics_is_the_dynamic_rods_answer_to_each_sample(tmp_path):
    """--dynamics: sample k is the dynamic rod after command k - 1 acted for 0.03 s through the arm's servos,
    sub-step by sub-step (what cosserat_node -p dynamics:=true -p lockstep:=true answers): the same samples
    as `simulate` driven by the same commands (a second tool, stepping the servos with the rod as the node
    does), within 10 um (the two solve to their tolerances: 1.4 um apart after 25 samples of this large
    excitation); the quasi-static data differ. With the servos' end state held over each sample instead (the
    earlier datagen) the same samples came 13-16 mm apart: a servo at its speed limit acts half a sample early."""
    out, static_out = tmp_path / "dyn.npz", tmp_path / "static.npz"
    for path, extra in ((out, ["--dynamics"]), (static_out, [])):
        result = run("datagen", "--config", "roboarm_twin", "--samples", 25, "--seed", 2, "--out", path,
                     "--quiet", "--amplitude", 0.9, *extra)
        assert result.returncode == 0, result.stderr
    data, static = np.load(out), np.load(static_out)
    assert json.loads(str(data["meta"]))["model"] == "dynamic"
    assert np.array_equal(data["u"], static["u"])
    table = tmp_path / "commands.csv"
    np.savetxt(table, np.column_stack([data["t"], data["u"]]), delimiter=",", fmt="%.17g",
               header="t," + ",".join(f"T{i}" for i in range(data["u"].shape[1])), comments="")
    result = run("simulate", "--config", "roboarm_twin", "--duration", 24 * 0.03, "--input", table,
                 "--out", tmp_path / "sim.npz", "--quiet")
    assert result.returncode == 0, result.stderr
    simulated = np.load(tmp_path / "sim.npz")
    assert simulated["y"].shape == data["y"].shape
    assert np.abs(simulated["y"] - data["y"]).max() < 1e-5
    np.testing.assert_allclose(simulated["u_applied"], data["u_applied"], rtol=0, atol=1e-12)
    # the servos ran at their speed limit in some sample (else the test could not tell the stepping apart)
    rate = load_config("roboarm_twin").actuation.tension_rate * 0.03
    assert np.abs(np.diff(data["u_applied"], axis=0)).max() > 0.99 * rate
    assert np.abs(data["y"] - static["y"]).max() > 1e-4        # the rod lags and rings [m]

