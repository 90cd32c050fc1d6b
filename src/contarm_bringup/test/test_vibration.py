"""Input shaping on the dynamic rod (contarm_sim.dynamics) with the mode its own step response shows:
a tension step on one tendon rings at the arm's first mode; the ZVD-shaped step leaves a tenth of
that at most (the rod has friction, drag and more modes than the one shaped for)."""
from __future__ import annotations

import numpy as np
from contarm_common.arm import load_config
from contarm_planner.shaping import Shaper, identify_mode, residual_amplitude
from contarm_sim.datagen import generate_dynamic

DT = 0.03   # [s] the sample time; the rod takes its own sub-steps inside


def tip_response(config, rest: np.ndarray, commands: np.ndarray) -> np.ndarray:
    """(n, 3) the dynamic rod's tip after each command, from rest at `rest` (datagen's dynamic run,
    its first sample the rest input held)."""
    tips, _ = generate_dynamic(config, np.vstack([rest[None], commands]), DT, gravity=True, tip_mass=0.0,
                               with_backbone=False)
    return tips[1:]


def test_a_zvd_shaped_tension_step_leaves_a_tenth_of_the_ringing():
    config = load_config("roboarm")
    rest = np.full(config.n_tendons, 0.3)
    target = rest.copy()
    target[0] = 1.3                      # [N] tendon 1 of section 1: the arm swings in x
    step = np.repeat(target[None], 100, axis=0)
    unshaped = tip_response(config, rest, step)
    mode = identify_mode(unshaped, DT)
    assert 0.8 < mode.frequency < 2.0 and 0.01 < mode.damping < 0.2, mode   # roboarm.yaml: ~1.3 Hz, ~5 %
    shaper = Shaper.for_mode(mode, "zvd")
    shaped = tip_response(config, rest, shaper.shape(step, DT, initial=rest)[:len(step)])
    after = int(round(shaper.duration / DT)) + 2
    left, before = residual_amplitude(shaped, after), residual_amplitude(unshaped, after)
    print(f"mode {mode.frequency:.3f} Hz, zeta {mode.damping:.3f}; residual vibration after "
          f"{after * DT:.2f} s: unshaped {np.round(before * 1000, 2)} mm, shaped {np.round(left * 1000, 2)} mm")
    swinging = int(np.argmax(before))
    assert before[swinging] > 0.02                         # it rings by centimetres unshaped
    assert left[swinging] < 0.1 * before[swinging]
