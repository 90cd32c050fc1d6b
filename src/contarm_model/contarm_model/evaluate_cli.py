"""evaluate: metrics of a model on data, one-step and free-run, as JSON and plots.

    evaluate --model runs/fk --data runs/data.npz --json
    evaluate --model runs/fk --data runs/data.npz --input-disturbance 0.11 --plots runs/fk_plots
    evaluate --model runs/ik --data runs/data.npz --forward runs/fk --json

By default the test block of the model's split (the data's last 10 %) is
evaluated; --block all uses every sample. Prints, for each of `one_step` and
`free_run`, per axis rmse, mae, mean, std, max [m] (or [N]) and max_pct_L,
mae_pct_L, rmse_pct_L. For an inverse model with --forward, `forward_check`
gives the forward model's position error for the inverse model's tensions.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from contarm_common.cli import OneLineParser

from contarm_model.data import DataError, contiguous_split, with_input_disturbance
from contarm_model.datasets import load_dataset
from contarm_model.identify import direction_data, evaluate
from contarm_model.metrics import axis_metrics
from contarm_model.modelio import ModelError, check_compatible, load_model


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="evaluate", description="Evaluate a NARX model.")
    p.add_argument("--model", required=True, help="model directory")
    p.add_argument("--data", required=True, help="dataset file (.npz) or rosbag2 bag directory")
    p.add_argument("--block", choices=["test", "all"], default="test")
    p.add_argument("--input-disturbance", type=float, default=0.0,
                   help="uniform random input disturbance, fraction of each input's amplitude (paper: 0.11)")
    p.add_argument("--disturbance-seed", type=int, default=0)
    p.add_argument("--forward", help="forward model directory, to check an inverse model's tensions")
    p.add_argument("--plots", help="directory for PNG plots")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.add_argument("--config", help="arm config (gives L for a bag)")
    p.add_argument("--arm-length", type=float, help="arm length L [m] for a bag")
    p.add_argument("--lockstep", action="store_true",
                   help="the bag is a lockstep simulator's: pair each answer with its command by stamp")
    p.add_argument("--dt", type=float, help="a bag's sample time [s] (default: its stamps' median spacing; give "
                   "it for a lockstep bag recorded faster than real time, excitation_node period < dt)")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        model, meta = load_model(args.model)
        length = args.arm_length
        if length is None and args.config:
            from contarm_common.arm import load_config

            length = load_config(args.config).length
        data = load_dataset(args.data, arm_length=length or meta["arm_length"],
                            lockstep=args.lockstep, dt=args.dt) if Path(args.data).is_dir() \
            else load_dataset(args.data)
        check_compatible(meta, n_inputs=data.n_inputs if meta["direction"] == "forward" else data.n_outputs,
                         n_outputs=data.n_outputs if meta["direction"] == "forward" else data.n_inputs,
                         actuation_mode=data.meta["actuation_mode"], dt=data.dt)
        if not np.isclose(data.arm_length, meta["arm_length"]):
            raise ModelError(f"the model is for an arm of L = {meta['arm_length']} m, the data's is {data.arm_length} m")
        if args.input_disturbance:
            if meta["direction"] != "forward":
                raise ValueError("--input-disturbance applies to forward models (tension inputs)")
            data = with_input_disturbance(data, args.input_disturbance, args.disturbance_seed)
        forward = load_model(args.forward, direction="forward") if args.forward else None
    except (ModelError, DataError, ValueError) as error:
        print(f"evaluate: {error}", file=sys.stderr)
        return 2
    dd = direction_data(data, meta["direction"])
    if args.block == "all":
        block = slice(0, len(dd.inputs))
    elif meta.get("split") and meta.get("data_hash") == data.digest() and not args.input_disturbance:
        block = slice(*meta["split"]["test"])  # the very block held out in training
    else:
        block = contiguous_split(len(data)).test
    inputs, outputs = dd.inputs[block], dd.outputs[block]
    result = evaluate(model, inputs, outputs, data.arm_length, dd.output_names)
    result.update(model=str(args.model), direction=meta["direction"], block=args.block,
                  input_disturbance=args.input_disturbance, arm_length=data.arm_length,
                  unit="m" if meta["direction"] == "forward" else meta["units"]["outputs"])
    lag = model.spec.max_lag
    if forward is not None and meta["direction"] == "inverse":
        fmodel, _ = forward
        # inverse row k: input y(k+1), output u(k). The forward model, fed the inverse model's
        # tensions u_est(k), predicts y(k+1): compare with the targets.
        u_est = model.free_run(inputs, outputs[:lag])
        fl = fmodel.spec.max_lag
        predicted = fmodel.free_run(u_est[1:], inputs[:fl])   # row i predicts y(i+1) = inputs[i]
        first = max(fl, lag)
        result["forward_check"] = axis_metrics(predicted[first:], inputs[first:len(inputs) - 1],
                                               data.arm_length, data.output_names)
    if args.plots:
        plots_dir = Path(args.plots)
        from contarm_model.plots import prediction_figures

        t = data.t[block] if meta["direction"] == "forward" else data.t[1:][block]
        scale, unit = (1000.0, "mm") if meta["direction"] == "forward" else (1.0, result["unit"])
        free = model.free_run(inputs, outputs[:lag])
        one = model.one_step(inputs, outputs)
        prediction_figures(t[lag:], outputs[lag:], free[lag:], dd.output_names,
                           f"{meta['direction']} model, free run", plots_dir, "free_run", scale, unit)
        prediction_figures(t[lag:], outputs[lag:], one[lag:], dd.output_names,
                           f"{meta['direction']} model, one step ahead", plots_dir, "one_step", scale, unit)
        result["plots"] = sorted(str(p) for p in plots_dir.glob("*.png"))
    if args.json:
        print(json.dumps(result))
    else:
        scale, unit = (1000.0, "mm") if meta["direction"] == "forward" else (1.0, result["unit"])
        for kind in ("one_step", "free_run"):
            print(kind + ": " + "; ".join(
                f"{axis} rmse {m['rmse'] * scale:.4f} {unit}, max {m['max'] * scale:.4f} {unit} "
                f"({m['max_pct_L']:.3f} % L)" for axis, m in result[kind].items()))
        if result["free_run_failed"]:
            print(f"free run FAILED: {result['free_run_saturated_samples']} of {result['samples']} samples left "
                  "the training range (clamped to it: the free-run figures above are not the model's)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
