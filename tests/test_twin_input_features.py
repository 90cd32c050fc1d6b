"""scripts/twin_input_features.py: the features it adds, against their closed forms (no training here)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

from twin_input_features import features, proportional_play  # noqa: E402


def test_a_proportional_play_trails_a_rising_input_by_its_fraction_and_holds_on_the_way_back():
    rising = np.linspace(1.0, 2.0, 11)[:, None]
    out = proportional_play(rising, 0.1)
    # rising from rest at 1 N: held at 1 until p (1 - rho) passes it, then p (1 - rho)
    expected = np.maximum(1.0, rising[:, 0] * 0.9)
    np.testing.assert_allclose(out[:, 0], expected, atol=1e-12)
    back = np.concatenate([rising, rising[::-1][1:3]])
    held = proportional_play(back, 0.1)
    # turning back by less than the play's width (0.1 * 1.9 N): held where it was
    np.testing.assert_allclose(held[-2:, 0], held[10, 0], atol=1e-12)


def test_the_features_are_the_played_tensions_then_the_added_columns():
    played = np.array([[1.0, 2.0], [1.5, 2.0], [1.2, 2.5]])
    measured = np.array([[0.0, 0.0, 0.0], [0.001, 0.0, -0.001], [0.0, 0.002, 0.0]])
    out = features("base+sign0.1+psign0.1+ysign0.001", played, measured)
    rate = np.array([[0.0, 0.0], [0.5, 0.0], [-0.3, 0.5]])
    np.testing.assert_allclose(out[:, :2], played)
    np.testing.assert_allclose(out[:, 2:4], np.tanh(rate / 0.1))
    np.testing.assert_allclose(out[:, 4:6], played * np.tanh(rate / 0.1))
    np.testing.assert_allclose(out[:, 6:9], np.tanh(np.vstack([np.zeros(3), np.diff(measured, axis=0)]) / 0.001))
    assert features("prop0.0", played, measured).shape == played.shape
    np.testing.assert_allclose(features("prop0.0", played, measured), played)
    with pytest.raises(SystemExit, match="unknown feature"):
        features("base+nonsense", played, measured)
