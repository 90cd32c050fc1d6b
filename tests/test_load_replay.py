"""scripts/load_replay.py: a learned run with a load, recorded by planner_node on the demo's twin graph, replayed
on the twin's rod with the planner's load watch (no ROS, no clock).

tests/data/twin_learning_record.npz: `contarm demo --clock only --clock-graphs twin` with the planner's
`learning_record` set (2026-12-24): the 100 mm circle's 8th learned run (its 30-row run-up and 100 points),
the forward model's Jacobians, the commands sent and the tip measured, the 10 g put on at point 50 (row 80).
tests/data/twin_learning_record_offset_free_rang_up.npz: the same graph with the watch's offset-free plan, a run
that rang up (the last test).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from contarm_common.arm import load_config, resolve_config_path
from contarm_planner.learning import load_learning_record

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import load_replay  # noqa: E402

RECORD = Path(__file__).resolve().parent / "data" / "twin_learning_record.npz"


@pytest.fixture(scope="module")
def case():
    record = load_learning_record(RECORD)
    return load_config(resolve_config_path(record["config"])), record


def test_the_replay_follows_the_recorded_run_and_the_watch_holds_the_load_on_the_moving_path(case):
    """Without the load the replayed rod comes within 3 mm of the tip the graph measured (the graph's runs
    repeat to about 1 mm; the replay starts at rest at the run's first command): the replay is the graph's
    run. With the 10 g hung on where the graph put it, the planner's watch detects it within 3 samples and
    holds every axis under 2 % L from 5 samples after (1.60 / 0.90 / 0.31, the servos stepped with the rod's
    sub-steps as cosserat_node steps them; the graph itself 1.42 / 0.96 / 0.29), where the watch before
    (displacement, mode and gain fitted apart, a compensation over the servos' speed scaled back along its
    direction) leaves over 2.5 in x (2.81 / 0.77 / 0.46; the demo's table had 3.06 / 0.69 / 0.48)."""
    config, record = case
    now = load_replay.replay(config, record, 0.01, 80)
    before = load_replay.replay(config, record, 0.01, 80, free_fit=True, scaled_rate=True)
    assert now["replay_off_the_record_before_the_load_mm"] < 3.0
    assert max(now["without_load_max_pct_L_same_rows"]) < 0.2          # the learned run itself
    for out in (now, before):
        assert out["detected_after_samples"] is not None and out["detected_after_samples"] <= 3
    assert max(now["max_pct_L_from_5_after_detection"]) < 2.0, now
    assert before["max_pct_L_from_5_after_detection"][0] > 2.5, before
    assert now["static_only_from"] is None                               # the plan never rang up
    assert now["fitted_gain"] == pytest.approx(0.56, abs=0.05)


def test_a_replay_through_the_rods_own_jacobians_and_a_bad_row_are_told_apart(case):
    """--rod-jacobians: the compensation through the rod's static Jacobians at the run's commands (the
    learned commands unchanged): no worse than through the forward model's by more than the model's error
    allows (within 0.5 % L per axis here). A put row that leaves no judged rows is refused."""
    config, record = case
    rod = load_replay.replay(config, record, 0.01, 80, rod_jacobians=True)
    model = load_replay.replay(config, record, 0.01, 80)
    assert np.all(np.array(rod["max_pct_L_from_5_after_detection"])
                  < np.array(model["max_pct_L_from_5_after_detection"]) + 0.5), (rod, model)
    with pytest.raises(ValueError, match="put"):
        load_replay.replay(config, record, 0.01, len(record["points"]) - 3)


def test_the_rod_check_finds_the_sample_a_row_late_that_rang_the_offset_free_plan_up(case):
    """tests/data/twin_learning_record_offset_free_rang_up.npz: the demo's twin graph with the watch's
    offset-free plan (2026-12-25 00:04, `offset_free` and the planner's `learning_record` set by hand), the 10 g
    from row 80, detected at 82, rung up (17.3 / 28.3 / 11.5 % L). The graph's own commands re-run on the rod
    follow its measured tip within 2.2 mm before the load in both records; in that one, row 84's sample is the
    rod's state a row later (1.3 mm from it, 7.5 from its own row's), where the run that held (the committed
    record) has no such row."""
    config, record = case
    held = load_replay.rod_check(config, record, 0.01, 80)
    assert held["before_the_load_max_mm"] < 3.0 and held["first_late_row"] is None, held["first_late_row"]
    rang_up = load_learning_record(RECORD.parent / "twin_learning_record_offset_free_rang_up.npz")
    out = load_replay.rod_check(config, rang_up, 0.01, 80)
    assert out["before_the_load_max_mm"] < 3.0
    assert out["first_late_row"] == 84
    assert out["next_row_vs_measured_mm"][84] < 2.0 < 6.0 < out["rod_vs_measured_mm"][84]
    with pytest.raises(ValueError, match="put"):
        load_replay.rod_check(config, rang_up, 0.01, 0)


def test_a_mass_put_on_later_within_its_row_has_moved_the_tip_less_by_the_rows_end(case):
    """on_the_rod's put_substep: the graph's mass goes on at any instant within a row. Hung on at the last
    of the row's sub-steps, the tip at the row's end has moved less from where it is without the mass than
    hung on at the row's start, and from the next row on both have moved it; before the row, neither. A
    sub-step outside the row is refused."""
    config, record = case
    commands = record["commands"]
    dt = float(record["dt"])
    substeps = load_replay.substeps_of(config, dt)
    twin = load_replay.Twin(config, commands[0], dt, substeps)

    def tips(mass, put_substep=0):
        return load_replay.on_the_rod(twin, commands[0], lambda k: commands[k], 83, mass, 80,
                                      put_substep=put_substep)

    free, early, late = tips(0.0), tips(0.01), tips(0.01, substeps - 1)
    moved_early, moved_late = (np.linalg.norm(t - free, axis=1) for t in (early, late))
    assert moved_early[:80].max() == moved_late[:80].max() == 0.0
    assert 0.0 < moved_late[80] < 0.5 * moved_early[80], (moved_late[80], moved_early[80])
    assert moved_late[82] > 0.2 * moved_early[82] > 0.0
    with pytest.raises(ValueError, match="put_substep"):
        load_replay.replay(config, record, 0.01, 80, put_substep=substeps)
