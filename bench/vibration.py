"""Vibration suppression on the dynamic arm: input shaping on the mode the forward model identifies.

- data: `datagen --config roboarm --dynamics` (the identification excitation through the dynamic rod,
  3000 samples at 0.03 s); a forward NARX model with output feedback (na = nb = 2, 20 units, contarm's
  default simulation-error training);
- the mode: from the model's free run after a tension step (contarm_planner.shaping.identify_mode),
  beside the rod's own (the same step on the dynamic rod);
- a point-to-point move: tendon 1 from 0.3 N to 1.3 N on the dynamic rod, unshaped and shaped (ZV and
  ZVD on the model's mode, ZVD on the rod's); the residual vibration (half the peak-to-peak swing of the
  tip) after the longest shaper, per axis, and the delay each shaper adds. Plot: bench/results/vibration.png.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from contarm_common.arm import load_config  # noqa: E402
from contarm_common.executables import run_in_process  # noqa: E402
from contarm_planner.shaping import (Shaper, identify_mode, model_step_response,  # noqa: E402
                                     residual_amplitude)
from contarm_sim.datagen import generate_dynamic  # noqa: E402

DT = 0.03
SAMPLES = 3000
SEED = 1
MOVE_SAMPLES = 120          # 3.6 s after the move starts


def tip_response(config, rest: np.ndarray, commands: np.ndarray) -> np.ndarray:
    """(n, 3) the dynamic rod's tip after each command, from rest at `rest` (datagen's dynamic run,
    its first sample the rest input held)."""
    tips, _ = generate_dynamic(config, np.vstack([rest[None], commands]), DT, gravity=True, tip_mass=0.0,
                               with_backbone=False)
    return tips[1:]


def say(text: str) -> None:
    print(f"[vibration] {text}", file=sys.stderr, flush=True)


def run() -> dict:
    from contarm_model.data import contiguous_split, load_npz
    from contarm_model.identify import direction_data, fit
    from contarm_model.narx import limit_threads

    limit_threads(1)
    config = load_config("roboarm")
    with tempfile.TemporaryDirectory() as work:
        data_path = Path(work) / "dynamic.npz"
        say(f"data: datagen --config roboarm --dynamics, {SAMPLES} samples (about a minute)")
        started = time.perf_counter()
        status = run_in_process("contarm_sim", "datagen", ["--config", "roboarm", "--samples", SAMPLES, "--seed", SEED,
                                                           "--dynamics", "--out", data_path, "--quiet"])
        if status != 0:
            raise RuntimeError(f"datagen exited with {status}")
        data = load_npz(data_path)
    data_seconds = time.perf_counter() - started
    say("forward model with output feedback (na = nb = 2, 20 units)")
    started = time.perf_counter()
    model = fit(direction_data(data, "forward"), contiguous_split(len(data)), 2, 2, (20,)).model
    train_seconds = time.perf_counter() - started

    rest = np.full(config.n_tendons, 0.3)
    target = rest.copy()
    target[0] = 1.3                      # [N] tendon 1: the arm swings in x
    step = np.repeat(target[None], MOVE_SAMPLES, axis=0)
    model_mode = identify_mode(model_step_response(model, rest, target, samples=MOVE_SAMPLES), DT)
    unshaped = tip_response(config, rest, step)
    rod_mode = identify_mode(unshaped, DT)
    say(f"modes: the model's {model_mode}, the rod's {rod_mode}")
    shapers = {"zv (model's mode)": Shaper.for_mode(model_mode, "zv"),
               "zvd (model's mode)": Shaper.for_mode(model_mode, "zvd"),
               "zvd (rod's own mode)": Shaper.for_mode(rod_mode, "zvd")}
    after = int(round(max(s.duration for s in shapers.values()) / DT)) + 2
    responses = {"unshaped": unshaped}
    for name, shaper in shapers.items():
        responses[name] = tip_response(config, rest, shaper.shape(step, DT, initial=rest)[:MOVE_SAMPLES])
    results = {}
    for name, response in responses.items():
        amplitude = residual_amplitude(response, after)
        results[name] = {"residual_vibration_mm": np.round(amplitude * 1000, 3).tolist(),
                         "delay_s": round(shapers[name].duration, 3) if name in shapers else 0.0}
    swinging = int(np.argmax(results["unshaped"]["residual_vibration_mm"]))
    for name in shapers:
        results[name]["reduction_on_the_swinging_axis"] = round(
            results["unshaped"]["residual_vibration_mm"][swinging] / results[name]["residual_vibration_mm"][swinging],
            1)
    plot = Path(__file__).parent / "results" / "vibration.png"
    _plot(responses, after, plot)
    return {
        "move": "tendon 1 from 0.3 N to 1.3 N (the others at 0.3 N) on roboarm's dynamic rod, 0.03 s samples",
        "data": {"samples": SAMPLES, "seconds": round(data_seconds, 1)},
        "model": {"na": 2, "nb": 2, "hidden": [20], "train_seconds": round(train_seconds, 1)},
        "model_mode": {"frequency_hz": round(model_mode.frequency, 4), "damping_ratio": round(model_mode.damping, 4)},
        "rod_mode": {"frequency_hz": round(rod_mode.frequency, 4), "damping_ratio": round(rod_mode.damping, 4)},
        "residual_after_s": round(after * DT, 2),
        "swinging_axis": "xyz"[swinging],
        "runs": results,
        "plot": str(plot.relative_to(Path(__file__).parent)),
    }


def _plot(responses: dict, after: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name, response in responses.items():
        t = np.arange(len(response)) * DT
        for axis, k in zip(axes, (0, 2)):
            axis.plot(t, response[:, k] * 1000, label=name)
    for axis, label in zip(axes, ("tip x [mm]", "tip z [mm]")):
        axis.axvline(after * DT, color="k", lw=0.8, ls=":")
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title("Tension step on the dynamic rod, unshaped and shaped (dotted: residual from here)", fontsize=10)
    axes[1].set_xlabel("time since the move began [s]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
