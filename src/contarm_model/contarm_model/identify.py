"""Identification workflow: direction-specific data, training, selection, evaluation."""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from contarm_model.data import Dataset, Split
from contarm_model.metrics import axis_metrics
from contarm_model.narx import NarxModel, NarxSpec, limit_threads
from contarm_model.training import train_adam, train_lm, train_simulation_error


@dataclass(frozen=True)
class DirectionData:
    """Model inputs/outputs for one direction. Inverse: the tension u(k-1) that moved the
    arm to y(k) is predicted from y(k), y(k-1), ... and u(k-2), ... (input delay 0)."""

    direction: str
    inputs: np.ndarray
    outputs: np.ndarray
    input_names: list
    output_names: list
    input_delay: int


def direction_data(data: Dataset, direction: str) -> DirectionData:
    if direction == "forward":
        return DirectionData("forward", data.u, data.y, data.input_names, data.output_names, 1)
    if direction == "inverse":
        return DirectionData("inverse", data.y[1:], data.u[:-1], data.output_names, data.input_names, 0)
    raise ValueError(f"direction must be forward or inverse, got {direction!r}")


@dataclass
class TrainOptions:
    optimiser: str = "lm"            # lm | adam
    epochs: int = 500
    max_fail: int = 6
    mu: float = 1e-3
    weight_decay: float = 0.0        # LM ridge term lambda |w|^2
    restarts: int = 1                # per-output LM: initialisations per head, best validation kept
    # series-parallel | simulation-error | auto: simulation error for forward models with output
    # feedback (nb > 0: a free run feeds back its own outputs, and is what they are used for), series
    # parallel otherwise (nb = 0: the two are the same; inverse models are judged one step ahead)
    training: str = "auto"
    simulation_horizon: int = 100    # samples per window of simulation-error training
    simulation_epochs: int = 100
    seed: int = 0
    # whole trainings from the initial weights of seed, seed + 1, ..., the one of the least validation
    # error kept (fit): one seed's free run can differ from another's by more than recipes do
    starts: int = 1
    time_limit: float | None = None
    threads: int = 1


@dataclass
class FitResult:
    model: NarxModel
    spec: NarxSpec
    seconds: float
    record: dict = field(default_factory=dict)


def _blocks(dd: DirectionData, split: Split):
    def block(s: slice):
        return dd.inputs[s], dd.outputs[s]

    return block(split.train), block(split.validation), block(split.test)


TRAININGS = ("auto", "series-parallel", "simulation-error")
SATURATION_PENALTY = 1e6   # validation error per saturated row of a free run (simulation-error training)
# LM ridge of a series-parallel start fitted again because its free run ran away (see fit)
RUNAWAY_RIDGE = 1e-3


def uses_simulation_error(training: str, direction: str, nb: int) -> bool:
    """Whether a model is trained on its free-run error after the series-parallel start (TrainOptions)."""
    if training not in TRAININGS:
        raise ValueError(f"training must be one of {TRAININGS}, got {training!r}")
    if nb == 0:
        return False   # no feedback: the free run is the one-step prediction
    return training == "simulation-error" or (training == "auto" and direction == "forward")


def free_run_rmse(model: NarxModel, inputs: np.ndarray, outputs: np.ndarray) -> float:
    lag = model.spec.max_lag
    predicted = model.free_run(inputs, outputs[:lag])
    return float(np.sqrt(np.mean((predicted[lag:] - outputs[lag:]) ** 2)))


def one_step_rmse(model: NarxModel, inputs: np.ndarray, outputs: np.ndarray) -> float:
    lag = model.spec.max_lag
    predicted = model.one_step(inputs, outputs)
    return float(np.sqrt(np.mean((predicted[lag:] - outputs[lag:]) ** 2)))


def fit(dd: DirectionData, split: Split, na: int, nb: int, hidden: tuple[int, ...], form: str = "lagged",
        activation: str = "tanh", options: TrainOptions | None = None, progress=None,
        per_output: bool = False, output_map=None, input_play: float = 0.0,
        input_dead_band: float = 0.0) -> FitResult:
    """Train one model on the split's training block (validation block for early stopping). With an
    `output_map` the network predicts the mapped outputs (contarm_model.outputmap); `input_dead_band`
    and `input_play` the half-widths of the inputs' dead band and play operators (contarm_model.narx,
    [input unit]). With `options.starts` N > 1 the whole training runs from N initialisations (seeds
    options.seed .. + N - 1) and the model of the least validation error is kept: by its free run when
    it was trained on it (a failed, saturated free run last), else one step ahead; the record lists
    every start."""
    options = options or TrainOptions()
    if options.starts < 1:
        raise ValueError(f"starts must be >= 1, got {options.starts}")
    if options.starts == 1:
        return _fit_once(dd, split, na, nb, hidden, form, activation, options, progress, per_output, output_map,
                         input_play, input_dead_band)
    started, best, best_score, starts = time.perf_counter(), None, math.inf, []
    for attempt in range(options.starts):
        result = _fit_once(dd, split, na, nb, hidden, form, activation,
                           replace(options, seed=options.seed + attempt, starts=1), progress, per_output,
                           output_map, input_play, input_dead_band)
        record = result.record
        if record["training"] == "simulation-error":
            score = math.inf if record["validation_free_run_failed"] else record["validation_free_run_rmse"]
        else:
            score = record["validation_one_step_rmse"]
        starts.append({"seed": record["seed"], "score": score, "seconds": record["seconds"],
                       "validation_one_step_rmse": record["validation_one_step_rmse"],
                       "validation_free_run_rmse": record["validation_free_run_rmse"]})
        if best is None or score < best_score:
            best, best_score = result, score
    seconds = time.perf_counter() - started
    best.record.update(starts=starts, start_seconds=best.record["seconds"], seconds=round(seconds, 3))
    return FitResult(best.model, best.spec, seconds, best.record)


def _fit_once(dd: DirectionData, split: Split, na: int, nb: int, hidden: tuple[int, ...], form: str,
              activation: str, options: TrainOptions, progress, per_output: bool, output_map, input_play: float,
              input_dead_band: float) -> FitResult:
    """One training from options.seed's initial weights (fit)."""
    limit_threads(options.threads)
    (tu, ty), (vu, vy), _ = _blocks(dd, split)
    if output_map is not None:
        output_map.check_data(dd.outputs)
    n_modelled = output_map.n_encoded if output_map is not None else dd.outputs.shape[1]
    spec = NarxSpec(dd.inputs.shape[1], n_modelled, na=na, nb=nb, input_delay=dd.input_delay,
                    form=form, hidden=tuple(hidden), activation=activation, per_output=per_output,
                    input_play=float(input_play), input_dead_band=float(input_dead_band))
    model = NarxModel.for_data(spec, tu, ty, seed=options.seed, output_map=output_map)
    features, targets = model.training_arrays(tu, ty)
    val_features, val_targets = model.training_arrays(vu, vy)

    def validation_one_step() -> float:
        with torch.no_grad():
            return float(torch.mean((model.net(val_features) - val_targets) ** 2))

    def head_validation(k: int) -> float:
        with torch.no_grad():
            return float(torch.mean((model.net.heads[k](val_features) - val_targets[:, k:k + 1]) ** 2))

    started = time.perf_counter()
    if options.optimiser == "lm":
        result = train_lm(model, features, targets, validation_one_step, epochs=options.epochs, mu=options.mu,
                          max_fail=options.max_fail, weight_decay=options.weight_decay,
                          time_limit=options.time_limit, progress=progress,
                          head_validation=head_validation if per_output else None,
                          restarts=options.restarts, seed=options.seed)
    elif options.optimiser == "adam":
        result = train_adam(model, features, targets, validation_one_step, epochs=options.epochs,
                            max_fail=max(options.max_fail, 30), seed=options.seed, time_limit=options.time_limit,
                            progress=progress)
    else:
        raise ValueError(f"optimiser must be lm or adam, got {options.optimiser!r}")
    record = {"optimiser": options.optimiser, "epochs": result.epochs, "stop": result.stop_reason,
              "series_parallel_seconds": round(result.seconds, 3), "training": "series-parallel"}
    simulation = uses_simulation_error(options.training, dd.direction, nb)
    if simulation and options.optimiser == "lm" and options.weight_decay < RUNAWAY_RIDGE:
        free_run_rmse(model, vu, vy)
        if model.saturated_rows:
            # the one-step fit left the weights the data do not pin (nearly collinear lags: an oversampled
            # signal) where its free run finds them and runs away; simulation error cannot pull back a run
            # that saturates (no sensitivity through the clamp): fit the start again with a ridge that
            # keeps those weights small. A start that does not run away keeps its fit (a ridge there
            # costs accuracy: a lightly damped mode's weights shrink, its frequency moves)
            record["runaway_start"] = {"validation_saturated_rows": int(model.saturated_rows), "ridge": RUNAWAY_RIDGE}
            torch.manual_seed(options.seed)
            model.net = type(model.net)(spec)
            rerun = train_lm(model, features, targets, validation_one_step, epochs=options.epochs, mu=options.mu,
                             max_fail=options.max_fail, weight_decay=RUNAWAY_RIDGE, time_limit=options.time_limit,
                             progress=progress, head_validation=head_validation if per_output else None,
                             restarts=options.restarts, seed=options.seed)
            record.update(epochs=result.epochs + rerun.epochs, series_parallel_seconds=round(
                result.seconds + rerun.seconds, 3))
    if simulation:
        def validation_free_run() -> float:
            # a free run that saturated left the training range: a failure whatever its error, so
            # fewer saturated rows rank first (an offset no squared error in m or N reaches), then the error
            value = free_run_rmse(model, vu, vy) ** 2
            return SATURATION_PENALTY * model.saturated_rows + value

        series_parallel_free_run = free_run_rmse(model, vu, vy)
        se = train_simulation_error(model, tu, ty, validation_free_run, horizon=options.simulation_horizon,
                                    epochs=options.simulation_epochs, mu=options.mu, max_fail=options.max_fail,
                                    weight_decay=options.weight_decay, time_limit=options.time_limit,
                                    progress=progress)
        record.update(training="simulation-error", simulation_epochs=se.epochs, simulation_stop=se.stop_reason,
                      simulation_horizon=options.simulation_horizon, simulation_seconds=round(se.seconds, 3),
                      series_parallel_validation_free_run_rmse=series_parallel_free_run)
    seconds = time.perf_counter() - started
    record.update(seconds=round(seconds, 3), seed=options.seed,
                  validation_one_step_rmse=one_step_rmse(model, vu, vy),
                  validation_free_run_rmse=free_run_rmse(model, vu, vy))
    record.update(validation_free_run_saturated=int(model.saturated_rows),
                  validation_free_run_failed=bool(model.saturated_rows > 0))
    return FitResult(model, spec, seconds, record)


def evaluate(model: NarxModel, inputs: np.ndarray, outputs: np.ndarray, arm_length: float, names) -> dict:
    """Metrics of one-step and free-run prediction (rows after the first max_lag)."""
    lag = model.spec.max_lag
    one = model.one_step(inputs, outputs)
    free = model.free_run(inputs, outputs[:lag])
    saturated = model.saturated_rows
    return {
        "one_step": axis_metrics(one[lag:], outputs[lag:], arm_length, names),
        "free_run": axis_metrics(free[lag:], outputs[lag:], arm_length, names),
        "samples": int(len(outputs) - lag),
        # a free run that left the training range was clamped to it: its errors look plausible
        # but the model failed there (the bounds are a safety for the nodes, not a model)
        "free_run_saturated_samples": int(saturated),
        "free_run_failed": bool(saturated > 0),
    }


GRID_KEYS = ("hidden", "na", "nb", "form", "activation", "input_play", "input_dead_band")
HALF_WIDTH_KEYS = ("input_play", "input_dead_band")   # [input unit], 0 by default


def parse_grid(items: list[str]) -> dict[str, list]:
    """['hidden=10,20', 'na=1,2'] -> {'hidden': [10, 20], 'na': [1, 2]}."""
    grid: dict[str, list] = {}
    for item in items:
        key, _, values = item.partition("=")
        if key not in GRID_KEYS or not values:
            raise ValueError(f"bad grid item {item!r}: use " + ", ".join(f"{k}=.." for k in GRID_KEYS))
        parsed = [v.strip() for v in values.split(",") if v.strip()]
        if key in ("hidden", "na", "nb"):
            try:
                parsed = [int(v) for v in parsed]
            except ValueError:
                raise ValueError(f"grid {key} needs integers: {values}") from None
        if key in HALF_WIDTH_KEYS:
            try:
                parsed = [float(v) for v in parsed]
            except ValueError:
                raise ValueError(f"grid {key} needs numbers: {values}") from None
            if not all(math.isfinite(v) and v >= 0 for v in parsed):
                raise ValueError(f"grid {key} needs half-widths >= 0: {values}")
        grid[key] = parsed
    return grid


def grid_search(dd: DirectionData, split: Split, grid: dict[str, list], base: dict, options: TrainOptions,
                test_metrics_of=None, log=None) -> tuple[FitResult, list[dict]]:
    """Train every combination and choose by validation error: a forward model by its free run (a
    free run that saturated ranks last), an inverse model by its one-step prediction (its free run
    says nothing: positions do not tell redundant tensions apart). Returns (best, table)."""
    keys = list(GRID_KEYS)
    values = [grid.get(k, [base.get(k, 0.0) if k in HALF_WIDTH_KEYS else base[k]]) for k in keys]
    rows, best, best_score = [], None, math.inf
    _, _, (eu, ey) = _blocks(dd, split)
    for combo in itertools.product(*values):
        cfg = dict(zip(keys, combo))
        hidden = (cfg["hidden"],) if isinstance(cfg["hidden"], int) else tuple(cfg["hidden"])
        result = fit(dd, split, cfg["na"], cfg["nb"], hidden, cfg["form"], cfg["activation"], options,
                     per_output=bool(base.get("per_output", False)), output_map=base.get("output_map"),
                     input_play=cfg["input_play"], input_dead_band=cfg["input_dead_band"])
        test_rmse = free_run_rmse(result.model, eu, ey)
        row = {"hidden": list(hidden), "na": cfg["na"], "nb": cfg["nb"], "form": cfg["form"],
               "activation": cfg["activation"], "input_play": cfg["input_play"],
               "input_dead_band": cfg["input_dead_band"], "parameters": result.model.n_parameters,
               "validation_one_step_rmse": result.record["validation_one_step_rmse"],
               "validation_free_run_rmse": result.record["validation_free_run_rmse"],
               "validation_free_run_failed": result.record["validation_free_run_failed"],
               "test_free_run_rmse": test_rmse, "seconds": round(result.seconds, 2),
               "epochs": result.record["epochs"]}
        rows.append(row)
        if log:
            log(row)
        if dd.direction == "inverse":
            score = row["validation_one_step_rmse"]
        else:
            score = math.inf if row["validation_free_run_failed"] else row["validation_free_run_rmse"]
        row["score"] = score
        if math.isfinite(score) and score < best_score:
            best, best_score = result, score
    if best is None:
        raise RuntimeError("no model of the grid trained to a finite validation error")
    for row in rows:
        row["chosen"] = (row["hidden"] == list(best.spec.hidden) and row["na"] == best.spec.na
                         and row["nb"] == best.spec.nb and row["form"] == best.spec.form
                         and row["activation"] == best.spec.activation
                         and row["input_play"] == best.spec.input_play
                         and row["input_dead_band"] == best.spec.input_dead_band)
    return best, rows


def table_markdown(rows: list[dict], unit_scale: float = 1000.0, unit: str = "mm") -> str:
    head = (f"| hidden | na | nb | form | activation | input dead band | input play | parameters | "
            f"val one-step RMSE [{unit}] | val free-run RMSE [{unit}] | test free-run RMSE [{unit}] | training [s] | "
            "chosen |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = [f"| {r['hidden']} | {r['na']} | {r['nb']} | {r['form']} | {r['activation']} | "
             f"{r.get('input_dead_band', 0.0):g} | {r.get('input_play', 0.0):g} | {r['parameters']} | "
             f"{r['validation_one_step_rmse'] * unit_scale:.4f} | {r['validation_free_run_rmse'] * unit_scale:.4f}"
             f"{' (saturated: failed)' if r.get('validation_free_run_failed') else ''} | "
             f"{r['test_free_run_rmse'] * unit_scale:.4f} | {r['seconds']} | {'yes' if r['chosen'] else ''} |"
             for r in rows]
    return head + "\n".join(lines) + "\n"

