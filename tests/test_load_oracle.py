"""scripts/load_oracle.py: the best compensation of a tip load on the twin's own rod, one load or a tree of
loads the compensation cannot yet tell apart."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from contarm_common.arm import load_config, resolve_config_path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

from load_oracle import HALF_WAY, JUDGED_FROM, Twin, best_compensation  # noqa: E402

DT, SUBSTEPS, HORIZON = 0.03, 6, JUDGED_FROM + 3


@pytest.fixture(scope="module")
def twin():
    config = load_config(resolve_config_path("roboarm_twin"))
    return Twin(config, HALF_WAY, DT, SUBSTEPS)


def _within_the_servos(config, corrections: np.ndarray) -> None:
    """The acting tensions within [pretension, tension_max] and changing at most the AX-12's speed a sample
    (the arm file's own limits, not the script's)."""
    acting = np.asarray(HALF_WAY) + corrections
    assert np.all(acting >= config.actuation.pretension - 1e-9)
    assert np.all(acting <= config.actuation.tension_max + 1e-9)
    changes = np.diff(np.vstack([np.zeros(config.n_tendons), corrections]), axis=0)
    assert np.abs(changes).max() <= config.actuation.tension_rate * DT + 1e-9


def test_a_tree_of_loads_shares_its_first_rows_and_keeps_within_the_servos(twin):
    """Three loads answered alike for two rows: the same corrections there; the largest error over them below
    the uncompensated one (the SLP keeps only improvements of it) and each figure the rod's own under the
    corrections returned."""
    masses, common = [0.0075, 0.01, 0.015], 2
    out = best_compensation(twin, HALF_WAY, masses, detected=1, latency=0, horizon=HORIZON, iterations=2,
                            common=common)
    corrections = [np.asarray(c) for c in out["corrections_N"]]
    assert len(corrections) == 3 and all(c.shape == (HORIZON, twin.config.n_tendons) for c in corrections)
    for c in corrections:
        np.testing.assert_allclose(c[:common], corrections[0][:common], atol=1e-12)
        _within_the_servos(twin.config, c)
    assert max(map(max, out["compensated_m"])) < max(map(max, out["uncompensated_m"]))
    # the figure re-simulated here from the returned corrections: the load on from row 0, the first
    # correction acting from the row after the detection (row 2), judged from JUDGED_FROM rows after it
    first = 2
    judged = np.arange(1 + JUDGED_FROM - first, HORIZON)
    held = np.repeat(np.asarray(HALF_WAY)[None], first, axis=0)
    for load, c, figure in zip(masses, corrections, out["compensated_m"]):
        tips = twin.run(twin.rod, np.vstack([held, np.asarray(HALF_WAY) + c]), load)[first:]
        np.testing.assert_allclose(np.abs(tips[judged] - twin.rest).max(axis=0), figure, atol=1e-9)


def test_one_load_keeps_the_single_answer(twin):
    """A float mass: one scenario's dict (no lists), the rows shared with nothing."""
    out = best_compensation(twin, HALF_WAY, 0.01, detected=1, latency=0, horizon=HORIZON, iterations=1)
    assert np.asarray(out["corrections_N"]).shape == (HORIZON, twin.config.n_tendons)
    assert len(out["compensated_m"]) == 3
    _within_the_servos(twin.config, np.asarray(out["corrections_N"]))
