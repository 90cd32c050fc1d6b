"""Identification side by side, in one run: free-run errors on held-out data and training time.

Two systems, each split as for the arm (contarm_model.data.contiguous_split: train, validation = the
end of the first 90 %, test = the last 10 %; no method sees the test block):
- duffing: the Duffing oscillator of contarm_model.oscillator (8000 samples, 5 mV output noise,
  seed 1): a lightly damped, hardening resonance, a standard nonlinear benchmark;
- twin: the dynamic twin's identification data (`datagen --config roboarm_twin --dynamics`, 6000
  samples, seed 1: inertia, damping, tendon friction, the servos' speed limit and backlash).

Methods, every one judged by its free run (simulation from the inputs alone; the NARX ones start
from the measured outputs before the test block):
- contarm, default training: the recipe below with output feedback, so series-parallel LM and then
  simulation-error LM on the free run (the default for forward models with nb > 0); on the twin the
  recipe's inputs pass a dead band and a play operator (`train --input-dead-band --input-play`,
  contarm_model.narx: the servos' hidden state, a horn that holds within its margin of the goal and a
  spool that follows it through the gear backlash; the widths from the arm file's servo block,
  contarm_common.servo.servo_input_operators), and beside it the same recipe without the operators and
  with the play alone (the nineteenth session's recipe: three quarters of a tick, chosen by validation
  free run among 0.5-2 ticks);
- contarm, series-parallel only (the paper's mode), the same recipe;
- contarm --grid over na = nb, hidden and (the twin) the input operators, ranked by validation free run;
- sysidentpy 0.9: FROLS polynomial NARX (one MISO model per output) and NARXNN (torch, Adam);
- a GRU in torch trained on the simulation error (windows with a burn-in), the recurrent baseline.

On the twin the default recipe and the recipe with the play alone once more from each of SEEDS' initial
weights (`seeds`: their mean and worst test figures), since one seed's figures differ from another's by
more than the recipes' do.

A diagnostic beside them on the twin (not a peer: no planner can use it): contarm's default recipe with
the tensions acting at the spools (the dataset's u_applied, what the load cells measure) as its inputs
instead of the commanded ones. The gap between the two is what the servos add between command and
tendon: their compliance margin's dead band and the gear backlash (about one tick each; the tension then
sits up to ~15 mN off the command, history-dependent, and the tip moves ~0.3 m/N). Two more on the same twin
without its tendon friction (the arm file's sections' friction set to 0, the same excitation), from the
commanded and from the acting tensions: what the friction's hysteresis costs beside what the servos cost.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SEED = 1
DUFFING_SAMPLES, DUFFING_NOISE = 8000, 0.005
TWIN_SAMPLES = 6000
SEEDS = (0, 1, 2, 3)   # the twin's seed study: the networks' initial weights


def servo_operators(config: str = "roboarm_twin") -> tuple[float, float]:
    """The twin recipe's input operators (dead band, play) [N] from the arm file's servo block
    (contarm_common.servo.servo_input_operators; 5.1 and 5.0 mN for roboarm_twin)."""
    from contarm_common.arm import load_config
    from contarm_common.servo import servo_input_operators

    return servo_input_operators(load_config(config))


def play_alone(config: str = "roboarm_twin") -> tuple[float, float]:
    """The nineteenth session's twin recipe's input operators: a play of three quarters of a tick [N] alone."""
    from contarm_common.arm import load_config
    from contarm_common.servo import ServoModel

    return 0.0, 0.75 * ServoModel(load_config(config)).newton_per_tick


# contarm recipes for systems with output feedback (README, "Identification"); input_operators: the
# half-widths (dead band, play) of the inputs' operators [input unit]
RECIPES = {
    "duffing": {"na": 4, "nb": 4, "hidden": (15,), "per_output": False, "weight_decay": 0.0,
                "input_operators": (0.0, 0.0)},
    "twin": {"na": 2, "nb": 2, "hidden": (20,), "per_output": False, "weight_decay": 1e-3,
             "input_operators": servo_operators()},
}
GRIDS = {
    "duffing": {"na=nb": [2, 4, 8], "hidden": [10, 20], "input_operators": [(0.0, 0.0)]},
    "twin": {"na=nb": [1, 2, 3], "hidden": [20], "input_operators": [(0.0, 0.0), servo_operators()]},
}
# sysidentpy structures: lags, FROLS polynomial degree (the Duffing spring is cubic), NARXNN width
PEERS = {"duffing": {"lags": 4, "degree": 3, "hidden": 15}, "twin": {"lags": 2, "degree": 2, "hidden": 40}}
TIME_LIMIT_S = 120.0   # per contarm stage, per sysidentpy model, per GRU


def _exe(package: str, name: str) -> str:
    from contarm_common.executables import find_executable

    return str(find_executable(package, name))


def errors(estimate: np.ndarray, measured: np.ndarray, scale: float) -> dict:
    """Free-run errors per output: RMSE and max in the data's unit, max in % of `scale` (L for an arm)."""
    e = np.asarray(estimate, float) - np.asarray(measured, float)
    finite = bool(np.all(np.isfinite(e)))
    rmse = np.sqrt(np.mean(e ** 2, axis=0)) if finite else np.full(e.shape[1], math.inf)
    peak = np.max(np.abs(e), axis=0) if finite else np.full(e.shape[1], math.inf)
    return {"test_free_run_rmse": [float(v) for v in rmse], "test_free_run_max": [float(v) for v in peak],
            "test_free_run_max_pct_L": [float(v) / scale * 100 for v in peak]}


# -- contarm -------------------------------------------------------------------------------------------------
def contarm_fit(dd, split, na, nb, hidden, per_output, weight_decay, training, input_operators=(0.0, 0.0),
                seed: int = 0):
    from contarm_model.identify import TrainOptions, fit

    options = TrainOptions(training=training, max_fail=10, weight_decay=weight_decay, time_limit=TIME_LIMIT_S,
                           seed=seed)
    dead_band, play = input_operators
    return fit(dd, split, na, nb, tuple(hidden), per_output=per_output, options=options, input_play=play,
               input_dead_band=dead_band)


def contarm_test(result, dd, split, scale) -> dict:
    model = result.model
    lag = model.spec.max_lag
    u, y = dd.inputs[split.test], dd.outputs[split.test]
    predicted = model.free_run(u, y[:lag])
    out = errors(predicted[lag:], y[lag:], scale)
    out.update(seconds=round(result.seconds, 2), parameters=model.n_parameters, spec=model.spec.to_json(),
               free_run_saturated_samples=int(model.saturated_rows),
               training={k: v for k, v in result.record.items() if isinstance(v, (int, float, str, bool))})
    return out


def contarm_grid(dd, split, name, scale) -> dict:
    recipe, grid = RECIPES[name], GRIDS[name]
    rows, best, best_score, started = [], None, math.inf, time.perf_counter()
    for lags in grid["na=nb"]:
        for hidden in grid["hidden"]:
            for operators in grid["input_operators"]:
                result = contarm_fit(dd, split, lags, lags, (hidden,), recipe["per_output"], recipe["weight_decay"],
                                     "auto", operators)
                score = result.record["validation_free_run_rmse"]
                failed = result.record["validation_free_run_failed"]
                rows.append({"na": lags, "nb": lags, "hidden": hidden, "input_dead_band": operators[0],
                             "input_play": operators[1],
                             "validation_free_run_rmse": score, "failed": failed, "seconds": round(result.seconds, 2)})
                if not failed and score < best_score:
                    best, best_score = result, score
    out = contarm_test(best, dd, split, scale)
    out.update(seconds=round(time.perf_counter() - started, 2), grid=rows)
    return out


# -- sysidentpy ---------------------------------------------------------------------------------------------
def frols(x_fit, y_fit, x_test, y_test, lags: int, degree: int) -> tuple[np.ndarray, float]:
    """FROLS polynomial NARX (Billings), one MISO model per output; its free run on the test block
    (started from the block's first `lags` outputs). Returns (estimate of the rows after the lags, seconds)."""
    from sysidentpy.basis_function import Polynomial
    from sysidentpy.model_structure_selection import FROLS
    from sysidentpy.parameter_estimation import LeastSquares

    started, predictions = time.perf_counter(), []
    xlag = list(range(1, lags + 1))
    for k in range(y_fit.shape[1]):
        model = FROLS(order_selection=True, n_info_values=30, ylag=lags,
                      xlag=[xlag] * x_fit.shape[1] if x_fit.shape[1] > 1 else lags, info_criteria="aic",
                      estimator=LeastSquares(), basis_function=Polynomial(degree=degree))
        model.fit(X=x_fit, y=y_fit[:, k:k + 1])
        predictions.append(model.predict(X=x_test, y=y_test[:model.max_lag, k:k + 1]).ravel()[lags:])
    return np.stack(predictions, axis=1), time.perf_counter() - started


def narxnn(x_fit, y_fit, x_test, y_test, lags: int, hidden: int, epochs: int = 200) -> tuple[np.ndarray, float]:
    """sysidentpy's NARXNN (one hidden tanh layer, Adam on the one-step error), one MISO model per
    output, on standardised data; its free run (steps_ahead=None) on the test block."""
    import torch
    from sysidentpy.basis_function import Polynomial
    from sysidentpy.neural_network import NARXNN

    n_inputs = x_fit.shape[1]
    n_features = lags + lags * n_inputs

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.l1 = torch.nn.Linear(n_features, hidden)
            self.l2 = torch.nn.Linear(hidden, 1)

        def forward(self, x):
            return self.l2(torch.tanh(self.l1(x)))

    mean_u, std_u = x_fit.mean(0), x_fit.std(0)
    mean_y, std_y = y_fit.mean(0), y_fit.std(0)
    started, predictions = time.perf_counter(), []
    for k in range(y_fit.shape[1]):
        torch.manual_seed(0)
        model = NARXNN(net=Net(), ylag=lags, xlag=lags, basis_function=Polynomial(degree=1), model_type="NARMAX",
                       loss_func="mse_loss", optimizer="Adam", epochs=epochs, verbose=False,
                       optim_params={"betas": (0.9, 0.999), "eps": 1e-05})
        if n_inputs > 1:
            # sysidentpy 0.9.0: NARXNN's parameter check rejects the nested xlag that its lag
            # builder requires for several inputs; set it after the check (what 0.8 accepted)
            model.xlag = [list(range(1, lags + 1))] * n_inputs
        model.fit(X=(x_fit - mean_u) / std_u, y=(y_fit[:, k:k + 1] - mean_y[k]) / std_y[k])
        yt = (y_test[:, k:k + 1] - mean_y[k]) / std_y[k]
        predicted = model.predict(X=(x_test - mean_u) / std_u, y=yt[:model.max_lag], steps_ahead=None)
        predictions.append(predicted.ravel()[lags:] * std_y[k] + mean_y[k])
    return np.stack(predictions, axis=1), time.perf_counter() - started


# -- the recurrent baseline ------------------------------------------------------------------------------------
def gru(u, y, split, hidden: int = 32, window: int = 200, burn_in: int = 50, batch: int = 32,
        max_fail: int = 15, seed: int = 0) -> tuple[np.ndarray, float, int]:
    """A one-layer GRU (hidden units, a linear read-out) trained with Adam on its simulation error over
    windows of the training block (the first `burn_in` samples of each warm the state up and are not
    scored), validated by its free run over the validation block, best kept. Its estimate of the test
    block comes from one run over the whole record from a zero state (inputs only).
    Returns (estimate of the test rows, seconds, epochs)."""
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    mean_u, std_u = u[split.train].mean(0), u[split.train].std(0)
    mean_y, std_y = y[split.train].mean(0), y[split.train].std(0)
    un = torch.as_tensor((u - mean_u) / std_u, dtype=torch.float32)[None]
    yn = torch.as_tensor((y - mean_y) / std_y, dtype=torch.float32)[None]
    rnn = torch.nn.GRU(u.shape[1], hidden, batch_first=True)
    head = torch.nn.Linear(hidden, y.shape[1])
    parameters = list(rnn.parameters()) + list(head.parameters())
    optimiser = torch.optim.Adam(parameters, lr=3e-3)
    generator = np.random.default_rng(seed)
    train_end, val = split.train.stop, split.validation

    def simulate(inputs):
        return head(rnn(inputs)[0])

    def validation_error() -> float:
        with torch.no_grad():
            out = simulate(un[:, :val.stop])
            return float(torch.mean((out[0, val] - yn[0, val]) ** 2))

    best, best_state, fails, epoch = math.inf, None, 0, 0
    started = time.perf_counter()
    while fails < max_fail and time.perf_counter() - started < TIME_LIMIT_S:
        epoch += 1
        starts = generator.permutation(train_end - window)[: max(1, (train_end - window) // (window // 4))]
        for first in range(0, len(starts), batch):
            idx = starts[first:first + batch]
            xs = torch.stack([un[0, s:s + window] for s in idx])
            ys = torch.stack([yn[0, s:s + window] for s in idx])
            optimiser.zero_grad()
            loss = torch.mean((simulate(xs)[:, burn_in:] - ys[:, burn_in:]) ** 2)
            loss.backward()
            optimiser.step()
        value = validation_error()
        if value < best:
            best, fails = value, 0
            best_state = [p.detach().clone() for p in parameters]
        else:
            fails += 1
    with torch.no_grad():
        for p, saved in zip(parameters, best_state):
            p.copy_(saved)
        out = simulate(un)[0].numpy().astype(float)
    return out[split.test] * std_y + mean_y, time.perf_counter() - started, epoch


# -- the run ---------------------------------------------------------------------------------------------------
def datasets(work: Path) -> dict:
    from contarm_model.data import load_npz
    from contarm_model.oscillator import DuffingOscillator, simulate

    def twin_data(config: str, out: Path, label: str):
        print(f"[identification] {label} data: datagen --dynamics, {TWIN_SAMPLES} samples (minutes)",
              file=sys.stderr, flush=True)
        subprocess.run([_exe("contarm_sim", "datagen"), "--config", config, "--samples", str(TWIN_SAMPLES),
                        "--seed", str(SEED), "--dynamics", "--out", str(out), "--quiet"], check=True)
        with np.load(out) as arrays:
            applied = arrays["u_applied"]    # the tensions acting at the spools (the diagnostics' inputs)
        return load_npz(out), applied

    return {"duffing": (simulate(DuffingOscillator(noise_rms=DUFFING_NOISE), DUFFING_SAMPLES, seed=SEED), None),
            "twin": twin_data("roboarm_twin", work / "twin.npz", "twin"),
            "twin_without_friction": twin_data(str(frictionless_twin(work)), work / "twin_without_friction.npz",
                                               "the twin without tendon friction")}


def frictionless_twin(work: Path) -> Path:
    """The twin's arm file with its sections' tendon friction set to 0 (everything else as shipped)."""
    import yaml
    from contarm_common.arm import resolve_config_path

    arm = yaml.safe_load(Path(resolve_config_path("roboarm_twin")).read_text())
    arm["name"] = "roboarm_twin_without_friction"
    for section in arm["sections"]:
        section["friction"] = 0.0
    path = work / "roboarm_twin_without_friction.yaml"
    path.write_text(yaml.safe_dump(arm, sort_keys=False))
    return path


def diagnostics_without_friction(data, applied_inputs) -> dict:
    """contarm's default twin recipe on the twin without tendon friction, from the commanded and from the
    acting tensions (module doc), judged as the others on that run's own test block."""
    from contarm_model.data import contiguous_split
    from contarm_model.identify import DirectionData, direction_data

    split, recipe, methods = contiguous_split(len(data)), RECIPES["twin"], {}
    for key, dd, operators in (("diagnostic_contarm_default_without_tendon_friction",
                                direction_data(data, "forward"), recipe["input_operators"]),
                               ("diagnostic_contarm_default_on_applied_tensions_without_tendon_friction",
                                DirectionData("forward", applied_inputs, data.y, data.input_names, data.output_names,
                                              1), (0.0, 0.0))):
        print(f"[identification] twin: {key}", file=sys.stderr, flush=True)
        result = contarm_fit(dd, split, recipe["na"], recipe["nb"], recipe["hidden"], recipe["per_output"],
                             recipe["weight_decay"], "auto", operators)
        methods[key] = contarm_test(result, dd, split, data.arm_length)
    return methods


def compare(name: str, data, applied_inputs=None) -> dict:
    from contarm_model.data import contiguous_split
    from contarm_model.identify import direction_data
    from contarm_model.narx import limit_threads

    limit_threads(1)
    split = contiguous_split(len(data))
    dd = direction_data(data, "forward")
    scale = data.arm_length
    recipe, peer = RECIPES[name], PEERS[name]
    say = lambda text: print(f"[identification] {name}: {text}", file=sys.stderr, flush=True)  # noqa: E731
    out = {"samples": len(data), "split": {"train": split.train.stop, "test_start": split.test.start},
           "unit": data.meta.get("units", {}).get("x", "m"), "scale_for_pct": scale,
           "recipe": {k: list(v) if isinstance(v, tuple) else v for k, v in recipe.items()}, "methods": {}}
    methods = out["methods"]
    runs = [("auto", "contarm_default", recipe["input_operators"]),
            ("series-parallel", "contarm_series_parallel", recipe["input_operators"])]
    if any(recipe["input_operators"]):
        runs += [("auto", "contarm_default_without_input_operators", (0.0, 0.0)),
                 ("auto", "contarm_default_with_the_play_alone", play_alone())]
    for training, key, operators in runs:
        say(key)
        result = contarm_fit(dd, split, recipe["na"], recipe["nb"], recipe["hidden"], recipe["per_output"],
                             recipe["weight_decay"], training, operators)
        methods[key] = contarm_test(result, dd, split, scale)
    if applied_inputs is not None:
        say("diagnostic: contarm default on the applied tensions")
        from contarm_model.identify import DirectionData

        applied = DirectionData("forward", applied_inputs, data.y, data.input_names, data.output_names, 1)
        result = contarm_fit(applied, split, recipe["na"], recipe["nb"], recipe["hidden"], recipe["per_output"],
                             recipe["weight_decay"], "auto")
        methods["diagnostic_contarm_default_on_applied_tensions"] = contarm_test(result, applied, split, scale)
    say("contarm_grid")
    methods["contarm_grid"] = contarm_grid(dd, split, name, scale)
    fit_end = split.validation.stop
    x_fit, y_fit, x_test, y_test = data.u[:fit_end], data.y[:fit_end], data.u[split.test], data.y[split.test]
    lags = peer["lags"]
    for key, call in (("sysidentpy_frols", lambda: frols(x_fit, y_fit, x_test, y_test, lags, peer["degree"])),
                      ("sysidentpy_narxnn", lambda: narxnn(x_fit, y_fit, x_test, y_test, lags, peer["hidden"]))):
        say(key)
        try:
            estimate, seconds = call()
            methods[key] = {**errors(estimate, y_test[lags:], scale), "seconds": round(seconds, 2)}
        except Exception as error:  # a peer's failure is a result too, beside the others
            methods[key] = {"error": repr(error)}
    say("gru")
    estimate, seconds, epochs = gru(data.u, data.y, split)
    methods["gru"] = {**errors(estimate, y_test, scale), "seconds": round(seconds, 2), "epochs": epochs}
    return out


def seed_study(data, trained: dict) -> dict:
    """The twin's default recipe and the recipe with the play alone, each trained from SEEDS' initial
    weights: one seed's test figures differ by up to 0.4 % L from another's, more than the recipes do, so
    the two are compared by their mean and worst over the seeds. `trained`: compare's methods, whose
    rows of the two recipes are their seed 0 (contarm_fit's default), not trained again."""
    from contarm_model.data import contiguous_split
    from contarm_model.identify import direction_data

    split, recipe = contiguous_split(len(data)), RECIPES["twin"]
    dd, out = direction_data(data, "forward"), {}
    for key, operators in (("contarm_default", recipe["input_operators"]),
                           ("contarm_default_with_the_play_alone", play_alone())):
        runs = []
        for seed in SEEDS:
            if seed == 0:
                test = trained[key]
            else:
                print(f"[identification] twin: seeds, {key}, seed {seed}", file=sys.stderr, flush=True)
                result = contarm_fit(dd, split, recipe["na"], recipe["nb"], recipe["hidden"],
                                     recipe["per_output"], recipe["weight_decay"], "auto", operators, seed=seed)
                test = contarm_test(result, dd, split, data.arm_length)
            runs.append({"seed": seed, "test_free_run_max_pct_L": test["test_free_run_max_pct_L"],
                         "test_free_run_rmse": test["test_free_run_rmse"],
                         "validation_free_run_rmse": test["training"]["validation_free_run_rmse"]})
        peaks = np.array([r["test_free_run_max_pct_L"] for r in runs])
        rmses = np.array([r["test_free_run_rmse"] for r in runs])
        chosen = min(runs, key=lambda r: r["validation_free_run_rmse"])   # what `train --starts 4` keeps
        out[key] = {"input_operators": list(operators), "runs": runs, "chosen_by_validation": chosen,
                    "mean_max_pct_L": peaks.mean(axis=0).tolist(), "worst_max_pct_L": peaks.max(axis=0).tolist(),
                    "mean_rmse": rmses.mean(axis=0).tolist(),
                    "mean_validation_free_run_rmse": float(np.mean([r["validation_free_run_rmse"] for r in runs]))}
    return out


def seed_table(study: dict) -> str:
    lines = [f"| twin, seeds {', '.join(map(str, SEEDS))} | mean free-run RMSE | mean free-run max "
             "| worst free-run max | mean validation free-run RMSE | the seed of the least validation free run: "
             "its test free-run max |", "|---|---|---|---|---|---|"]
    for key, entry in study.items():
        chosen = entry["chosen_by_validation"]
        lines.append(f"| {key} | {' / '.join(f'{v * 1000:.3g}' for v in entry['mean_rmse'])} mm | "
                     f"{' / '.join(f'{v:.3g}' for v in entry['mean_max_pct_L'])} % L | "
                     f"{' / '.join(f'{v:.3g}' for v in entry['worst_max_pct_L'])} % L | "
                     f"{entry['mean_validation_free_run_rmse'] * 1000:.3g} mm | seed {chosen['seed']}: "
                     f"{' / '.join(f'{v:.3g}' for v in chosen['test_free_run_max_pct_L'])} % L |")
    return "\n".join(lines)


def table(results: dict) -> str:
    """The README's table: free-run RMSE per output in milli-units (mV, mm), max in % L for the twin."""
    lines = ["| system | method | test free-run RMSE | test free-run max | training [s] |", "|---|---|---|---|---|"]
    for name, entry in results.items():
        unit = "mV" if entry["unit"] == "V" else "mm"
        for method, m in entry["methods"].items():
            if "error" in m:
                lines.append(f"| {name} | {method} | failed: {m['error'][:60]} | | |")
                continue
            rmse = " / ".join(f"{v * 1000:.3g}" for v in m["test_free_run_rmse"])
            peak = (" / ".join(f"{v:.3g}" for v in m["test_free_run_max_pct_L"]) + " % L") if name == "twin" else \
                " / ".join(f"{v * 1000:.3g} {unit}" for v in m["test_free_run_max"])
            lines.append(f"| {name} | {method} | {rmse} {unit} | {peak} | {m['seconds']} |")
    return "\n".join(lines)


def run() -> dict:
    from contarm_model.narx import limit_threads

    work = Path(tempfile.mkdtemp(prefix="contarm_identification_bench_"))
    data = datasets(work)
    frictionless = data.pop("twin_without_friction")
    results = {name: compare(name, d, applied) for name, (d, applied) in data.items()}
    limit_threads(1)
    results["twin"]["methods"].update(diagnostics_without_friction(*frictionless))
    results["twin"]["seeds"] = seed_study(data["twin"][0], results["twin"]["methods"])
    duffing, twin = results["duffing"]["methods"], results["twin"]["methods"]

    def rmse(entry):
        return max(entry["test_free_run_rmse"]) if "test_free_run_rmse" in entry else math.inf

    peers = [rmse(duffing[k]) for k in ("sysidentpy_frols", "sysidentpy_narxnn")]
    goals = {
        "duffing_default_below_best_sysidentpy": rmse(duffing["contarm_default"]) < min(peers),
        "duffing_default_below_gru": rmse(duffing["contarm_default"]) < rmse(duffing["gru"]),
        "twin_default_max_pct_L_at_most_0.3": max(twin["contarm_default"]["test_free_run_max_pct_L"]) <= 0.3,
        "twin_grid_max_pct_L_at_most_0.3": max(twin["contarm_grid"]["test_free_run_max_pct_L"]) <= 0.3,
    }
    text = table(results) + "\n\n" + seed_table(results["twin"]["seeds"])
    print(text, file=sys.stderr)
    return {"seed": SEED, "systems": results, "goals": goals, "table_markdown": text,
            "paper_roboarm_fd_max_pct_L": [3.72, 3.55, 3.04], "paper_simulation_fd_max_pct_L": [0.67, 0.30, 0.88]}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
