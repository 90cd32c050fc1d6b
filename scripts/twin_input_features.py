"""Does an extra input feature make the twin's forward free run better? A diagnostic for issue 16's 0.3 % L.

The twin's tendon friction (contarm_sim.dynamics: the capstan law while a tendon slides, none while it sticks)
is where its forward model loses most (`make bench`, identification: 0.74 / 0.55 / 0.11 % L from the commanded
tensions, 0.39 / 0.36 / 0.09 on the twin without friction). This trains the twin's default recipe (na 2, nb 2,
20 tanh units, weight decay 1e-3, simulation-error training, the servos' dead band and play) on the commanded
tensions through those operators, with features added to (or put in place of) them, and prints the test
block's free-run max error per axis [% L] for each seed of the initial weights, and the validation free-run
RMSE the recipe is chosen by:

    base          the played tensions p (the default recipe)
    signD         + tanh(dp / D) per tendon: the direction it is driven (D [N per sample])
    psignD        + p tanh(dp / D): the capstan law's direction-signed tension
    piR           + a play of half-width R [N] on p (a Prandtl-Ishlinskii bank's hysteron)
    propRHO       p through a play whose half-width is RHO p (capstan hysteresis scales with the tension)
    ysignD        + tanh(dy / D) of the MEASURED tip's rate (a diagnostic only: a free run has no measured y)

    scripts/with_env.sh contarm datagen --config roboarm_twin --samples 6000 --seed 1 --dynamics --out runs/twin.npz
    scripts/with_env.sh python scripts/twin_input_features.py runs/twin.npz base+sign0.005 --seeds 0 1 2

Joined by +. A minute or two a seed on one core.
"""
from __future__ import annotations

import argparse

import numpy as np

from contarm_common.arm import load_config
from contarm_common.servo import servo_input_operators
from contarm_model.data import contiguous_split, load_npz
from contarm_model.identify import DirectionData, TrainOptions, direction_data, fit
from contarm_model.narx import NarxSpec, input_operators, play_operator


def proportional_play(p: np.ndarray, rho: float) -> np.ndarray:
    """A play operator whose half-width is rho times the input, per channel (capstan-like hysteresis)."""
    out = p.copy()
    for k in range(1, len(p)):
        r = rho * p[k]
        out[k] = np.minimum(np.maximum(out[k - 1], p[k] - r), p[k] + r)
    return out


def features(variant: str, played: np.ndarray, measured: np.ndarray) -> np.ndarray:
    rate = np.vstack([np.zeros((1, played.shape[1])), np.diff(played, axis=0)])
    columns, base = [], played
    for part in variant.split("+"):
        if part == "base":
            continue
        if part.startswith("psign"):
            columns.append(played * np.tanh(rate / float(part[5:])))
        elif part.startswith("ysign"):
            tip_rate = np.vstack([np.zeros((1, measured.shape[1])), np.diff(measured, axis=0)])
            columns.append(np.tanh(tip_rate / float(part[5:])))
        elif part.startswith("sign"):
            columns.append(np.tanh(rate / float(part[4:])))
        elif part.startswith("pi"):
            columns.append(play_operator(played, float(part[2:])))
        elif part.startswith("prop"):
            base = proportional_play(played, float(part[4:]))
        else:
            raise SystemExit(f"unknown feature {part!r} (module doc)")
    return np.hstack([base, *columns])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", help="the twin's identification data (datagen --dynamics, .npz)")
    parser.add_argument("variant", help="features joined by + (module doc), e.g. base+sign0.005")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    args = parser.parse_args()
    data = load_npz(args.data)
    forward = direction_data(data, "forward")
    dead_band, play = servo_input_operators(load_config("roboarm_twin"))   # the recipe's, from the arm file
    spec = NarxSpec(n_inputs=forward.inputs.shape[1], n_outputs=forward.outputs.shape[1], na=2, nb=2,
                    input_delay=1, hidden=(20,), input_play=play, input_dead_band=dead_band)
    played, _ = input_operators(spec, forward.inputs)
    inputs = features(args.variant, played, forward.outputs)
    augmented = DirectionData("forward", inputs, forward.outputs, [f"u{i}" for i in range(inputs.shape[1])],
                              forward.output_names, 1)
    split = contiguous_split(len(data))
    for seed in args.seeds:
        options = TrainOptions(training="auto", max_fail=10, weight_decay=1e-3, time_limit=120.0, seed=seed)
        result = fit(augmented, split, 2, 2, (20,), options=options)
        model, lag = result.model, result.model.spec.max_lag
        u, y = augmented.inputs[split.test], augmented.outputs[split.test]
        error = np.abs(model.free_run(u, y[:lag])[lag:] - y[lag:]).max(axis=0) / data.arm_length * 100
        print(f"{args.variant} seed {seed}: test free-run max {' / '.join(f'{v:.2f}' for v in error)} % L, "
              f"validation free-run RMSE {result.record['validation_free_run_rmse'] * 1000:.3f} mm, "
              f"{result.seconds:.0f} s", flush=True)


if __name__ == "__main__":
    main()
