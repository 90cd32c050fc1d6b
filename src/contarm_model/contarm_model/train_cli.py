"""train: identify a NARX forward (T -> X) or inverse (X -> T) model.

    train --data runs/data.npz --direction forward --out runs/fk --na 2 --nb 0 --hidden 40
    train --data runs/bag --config roboarm --direction inverse --out runs/ik --grid hidden=10,20 na=1,2,3
    ros2 run contarm_model train ...

Splits the data in contiguous blocks (train, validation = the end of the first
90 %, test = the last 10 %), fits the normalisation on the training block,
trains in series-parallel with Levenberg-Marquardt (or Adam) and then, for a
forward model with output feedback (--nb > 0), on its free-run error
(simulation error, LM over windows, free-run validation: --training), and with
--grid trains every combination and keeps the best by validation error (free
run for forward models, one step for inverse ones). Writes MODEL_DIR (weights,
model.json with metrics on the test block) and, with --grid, grid.json and
grid.md (the selection table).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from contarm_common.cli import OneLineParser

from contarm_model.data import DataError, contiguous_split, with_input_disturbance
from contarm_model.datasets import load_dataset
from contarm_model.identify import (
    TRAININGS,
    TrainOptions,
    direction_data,
    evaluate,
    fit,
    grid_search,
    parse_grid,
    table_markdown,
)
from contarm_model.inverse import workspace_inputs, workspace_points
from contarm_model.modelio import save_model
from contarm_model.narx import ACTIVATIONS, FORMS, SpecError, limit_threads
from contarm_model.outputmap import LeastTensionMoments


def check_blocks_fit_lags(split, max_lag: int) -> None:
    """DataError when a block of the split is too short to hold one regressor row (the model
    looks max_lag samples back, the input one more with its delay)."""
    for name, block in (("training", split.train), ("validation", split.validation), ("test", split.test)):
        length = block.stop - block.start
        if length <= max_lag + 1:
            raise DataError(f"the {name} block has {length} samples; a model with lags up to {max_lag} needs more "
                            f"than {max_lag + 1}: use more samples or a larger fraction for it")


def data_units(data, dd) -> dict | None:
    """The model's units from the dataset's meta.units for data that are not an arm's (the
    oscillator's volts); None for an arm's (save_model knows those)."""
    if data.meta.get("actuation_mode") in ("tension", "servo_position") or not isinstance(data.meta.get("units"), dict):
        return None
    given = data.meta["units"]
    return {"inputs": [str(given.get(n, "unknown")) for n in dd.input_names],
            "outputs": [str(given.get(n, "unknown")) for n in dd.output_names]}


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="train", description="Identify a NARX model (Levenberg-Marquardt).")
    p.add_argument("--data", required=True, help="dataset file (.npz) or rosbag2 bag directory")
    p.add_argument("--direction", choices=["forward", "inverse"], required=True)
    p.add_argument("--out", required=True, help="model directory to write")
    p.add_argument("--na", type=int, default=2,
                   help="lags of the model's input (forward: tensions, inverse: positions); the paper's na "
                        "for forward models, its nb for inverse ones, Ljung's nb")
    p.add_argument("--nb", type=int, default=0,
                   help="lags of the model's output fed back (0: no feedback; forward: positions, inverse: "
                        "tensions)")
    p.add_argument("--hidden", type=int, nargs="+", default=[40], help="hidden layer sizes")
    p.add_argument("--input-play", type=float, default=0.0, metavar="HALF_WIDTH",
                   help="half-width of a play (backlash) operator on each input before the regressors, in the "
                        "input's unit (N or ticks): the hidden state of servo backlash and dead band (0: none; "
                        "grid key input_play=)")
    p.add_argument("--input-dead-band", type=float, default=0.0, metavar="HALF_WIDTH",
                   help="half-width of a dead band on each input before the play, in the input's unit: the "
                        "acting input holds until the command is more than this from it, as a position "
                        "servo stops within its margin (0: none; grid key input_dead_band=)")
    p.add_argument("--form", choices=FORMS, default="lagged", help="regressor form (paper Eq. 12 or 15-17)")
    p.add_argument("--activation", choices=sorted(ACTIVATIONS), default="tanh")
    p.add_argument("--per-output", action="store_true",
                   help="one network per output (MISO per axis) instead of one shared network")
    p.add_argument("--restarts", type=int, default=1,
                   help="with --per-output: initialisations per output network, the best validation kept")
    p.add_argument("--starts", type=int, default=1,
                   help="whole trainings from the initial weights of --seed, --seed + 1, ...; the model of the "
                        "least validation error kept (free run for a model trained on it, else one step)")
    p.add_argument("--grid", nargs="+", metavar="KEY=V1,V2", help="model selection grid, e.g. hidden=10,20 na=1,2")
    p.add_argument("--optimiser", choices=["lm", "adam"], default="lm")
    p.add_argument("--epochs", type=int, default=500)
    p.add_argument("--max-fail", type=int, default=6, help="validation checks without improvement before stopping")
    p.add_argument("--weight-decay", type=float, default=TrainOptions.weight_decay,
                   help="LM ridge term lambda |w|^2 (regularisation; default %(default)s)")
    p.add_argument("--training", choices=TRAININGS, default="auto",
                   help="what the weights minimise: the one-step error (series-parallel, the paper's), or after "
                        "that start the free-run error over windows (simulation-error, with free-run "
                        "validation); auto: simulation-error for forward models with --nb > 0, "
                        "series-parallel otherwise")
    p.add_argument("--simulation-horizon", type=int, default=100, metavar="SAMPLES",
                   help="samples per window of simulation-error training (each starts from measured outputs)")
    p.add_argument("--simulation-epochs", type=int, default=100, help="LM epochs of simulation-error training")
    p.add_argument("--input-disturbance", type=float, default=0.0,
                   help="train on inputs with uniform random disturbance of this fraction of each input's "
                        "amplitude (the paper's disturbance experiment: 0.11)")
    p.add_argument("--disturbance-seed", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time-limit", type=float, help="seconds of training per model")
    p.add_argument("--test-fraction", type=float, default=0.1)
    p.add_argument("--validation-fraction", type=float, default=0.15)
    p.add_argument("--output-space", choices=("tensions", "moments"), default="tensions",
                   help="inverse models: the network predicts the tensions themselves, or each section's "
                        "bending moment, distributed with least total tension (smooth where a tension has a "
                        "kink; needs least-tension data and the arm's config: --config or the dataset's own)")
    p.add_argument("--config", help="arm config (gives L for a bag, the tendons for --output-space moments)")
    p.add_argument("--arm-length", type=float, help="arm length L [m] for a bag")
    p.add_argument("--lockstep", action="store_true",
                   help="the bag is a lockstep simulator's: pair each answer with its command by stamp")
    p.add_argument("--dt", type=float, help="a bag's sample time [s] (default: its stamps' median spacing; give "
                   "it for a lockstep bag recorded faster than real time, excitation_node period < dt)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default: one core)")
    p.add_argument("--quiet", action="store_true")
    return p


def arm_length_option(args) -> float | None:
    if args.arm_length:
        return args.arm_length
    if args.config:
        from contarm_common.arm import load_config

        return load_config(args.config).length
    return None


def output_map_option(args, data):
    """The inverse model's output map, from --config or the config a datagen file carries."""
    if args.output_space == "tensions":
        return None
    if args.direction != "inverse":
        raise ValueError("--output-space moments applies to inverse models (tension outputs)")
    if data.meta.get("actuation_mode") != "tension":
        raise ValueError(f"--output-space moments needs tension data, these are {data.meta.get('actuation_mode')}")
    from contarm_common.arm import config_from_text, load_config

    if args.config:
        config = load_config(args.config)
    elif isinstance(data.meta.get("config"), str):
        config = config_from_text(data.meta["config"], "the dataset's config")
    else:
        raise ValueError("--output-space moments needs the arm's config: --config NAME_OR_PATH")
    output_map = LeastTensionMoments.from_config(config)
    if output_map.tendon_names != data.input_names:
        raise ValueError(f"the config's tendons {output_map.tendon_names} are not the data's {data.input_names}")
    return output_map


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.na < 1 or args.nb < 0 or args.epochs < 1 or args.simulation_epochs < 1 \
                or args.simulation_horizon < 1 or args.starts < 1:
            raise ValueError("need --na >= 1, --nb >= 0, --epochs >= 1, --simulation-epochs >= 1, "
                             "--simulation-horizon >= 1, --starts >= 1")
        for flag, value in (("--input-play", args.input_play), ("--input-dead-band", args.input_dead_band)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{flag} must be a half-width >= 0, got {value}")
        out = Path(args.out)
        if out.exists() and any(out.iterdir()):
            raise ValueError(f"--out {out} exists and is not empty; refusing to overwrite a model")
        data = load_dataset(args.data, arm_length=arm_length_option(args),
                            lockstep=args.lockstep, dt=args.dt) if Path(args.data).is_dir() \
            else load_dataset(args.data)
        if args.input_disturbance:
            data = with_input_disturbance(data, args.input_disturbance, args.disturbance_seed)
        split = contiguous_split(len(data), args.test_fraction, args.validation_fraction)
        grid = parse_grid(args.grid) if args.grid else None
        check_blocks_fit_lags(split, max([args.na, args.nb, *(grid or {}).get("na", []), *(grid or {}).get("nb", [])]))
        output_map = output_map_option(args, data)
    except (DataError, ValueError, SpecError) as error:
        print(f"train: {error}", file=sys.stderr)
        return 2
    limit_threads(args.threads)
    dd = direction_data(data, args.direction)
    options = TrainOptions(optimiser=args.optimiser, epochs=args.epochs, max_fail=args.max_fail,
                           weight_decay=args.weight_decay, restarts=args.restarts,
                           training=args.training, simulation_horizon=args.simulation_horizon,
                           simulation_epochs=args.simulation_epochs, seed=args.seed, starts=args.starts,
                           time_limit=args.time_limit,
                           threads=args.threads)
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
    say(f"train: {len(data)} samples of {data.meta.get('source', args.data)}: train {split.train.stop}, "
        f"validation {split.validation.stop - split.validation.start}, test {split.test.stop - split.test.start}")
    started = time.perf_counter()

    def progress(epoch, train_mse, val, mu):
        if epoch % 10 == 0 or epoch == 1:
            say(f"  epoch {epoch:4d}  train mse {train_mse:.3e}  validation {val:.3e}  mu {mu:.1e}")

    rows = None
    try:
        if grid:
            base = {"hidden": tuple(args.hidden), "na": args.na, "nb": args.nb, "form": args.form,
                    "activation": args.activation, "input_play": args.input_play,
                    "input_dead_band": args.input_dead_band, "per_output": args.per_output, "output_map": output_map}
            if "hidden" not in grid:
                grid["hidden"] = [tuple(args.hidden)]
            best, rows = grid_search(dd, split, grid, base, options, log=lambda row: say(
                f"  grid {row['hidden']} na={row['na']} nb={row['nb']} {row['form']} "
                f"dead band {row['input_dead_band']:g} play {row['input_play']:g}: "
                f"val free-run "
                f"{row['validation_free_run_rmse'] * 1000:.4f} ({row['parameters']} parameters, {row['seconds']} s)"))
        else:
            best = fit(dd, split, args.na, args.nb, tuple(args.hidden), args.form, args.activation, options,
                       progress=None if args.quiet else progress, per_output=args.per_output,
                       output_map=output_map, input_play=args.input_play,
                       input_dead_band=args.input_dead_band)
    except (SpecError, ValueError, RuntimeError) as error:
        print(f"train: {error}", file=sys.stderr)
        return 2
    test_in, test_out = dd.inputs[split.test], dd.outputs[split.test]
    metrics = {"test": evaluate(best.model, test_in, test_out, data.arm_length, dd.output_names)}
    train_out = dd.outputs[split.train]
    extra = {"split": {"train": [split.train.start, split.train.stop],
                       "validation": [split.validation.start, split.validation.stop],
                       "test": [split.test.start, split.test.stop]},
             "data_source": str(data.meta.get("source", args.data)),
             "output_range": {"min": train_out.min(axis=0).tolist(), "max": train_out.max(axis=0).tolist()}}
    if args.direction == "forward":
        extra["workspace_points"] = workspace_points(train_out).tolist()
        extra["workspace_inputs"] = workspace_inputs(dd.inputs[split.train], train_out).tolist()
    else:
        extra["input_range"] = {"min": dd.inputs[split.train].min(axis=0).tolist(),
                                "max": dd.inputs[split.train].max(axis=0).tolist()}
    save_model(best.model, out, direction=args.direction, actuation_mode=data.meta["actuation_mode"],
               arm_length=data.arm_length, input_names=dd.input_names, output_names=dd.output_names,
               dt=data.dt, data_hash=data.digest(), metrics=metrics, training=best.record, extra=extra,
               units=data_units(data, dd))
    if rows is not None:
        (out / "grid.json").write_text(json.dumps(rows, indent=2) + "\n")
        scale, unit = (1000.0, "mm") if args.direction == "forward" else (1.0, "N")
        (out / "grid.md").write_text(table_markdown(rows, scale, unit))
    free = metrics["test"]["free_run"]
    scale, unit = (1000.0, "mm") if args.direction == "forward" else (1.0, "N")
    say(f"train: {best.spec.to_json()} in {best.seconds:.1f} s ({time.perf_counter() - started:.1f} s in all)")
    if "starts" in best.record:
        say(f"train: kept the start of seed {best.record['seed']} of {len(best.record['starts'])} by validation ("
            + ", ".join(f"seed {r['seed']} {r['score'] * scale:.4f}" for r in best.record["starts"]) + f" {unit})")
    say("train: test free-run RMSE " + ", ".join(f"{k} {v['rmse'] * scale:.4f} {unit}" for k, v in free.items()))
    say(f"train: wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
