"""clock_goals without ROS: a run judged from a recorded stream, the goals' verdicts and the table."""
import json
from types import SimpleNamespace

import numpy as np
import pytest

from contarm_bringup import clock_goals
from contarm_bringup.commander import StreamLog

L = 0.59


def recorded_run(planned, offsets, t0=50.0, dt=0.03, before=3):
    """A StreamLog of `before` hold commands, then one command per planned point (arriving 2 ms after
    its stamp, one 27 ms), and one sample per point stamped 20 ms into its interval, offset by
    `offsets` [m]."""
    log = StreamLog()
    stamps = t0 + dt * np.arange(-before, len(planned))
    for k, stamp in enumerate(stamps):
        log.commands.append((1000.0 + stamp + (0.027 if k == before + 4 else 0.002), stamp))
    for k, point in enumerate(planned):
        log.positions.append((t0 + dt * k + 0.02, *(point + offsets[k])))
    return log


def result_for(planned):
    return SimpleNamespace(planned=planned, max_abs_error_percent=[0.1, 0.2, 0.3], max_command_gap=0.031,
                           message="tracked", run_max_abs_error_percent=np.zeros((0, 3)))


def test_a_run_is_judged_from_its_first_feedback_on_by_the_recorded_streams():
    planned = np.stack([np.linspace(0.0, 0.05, 20), np.zeros(20), np.full(20, 0.5)], axis=1)
    offsets = np.zeros((20, 3))
    offsets[7] = [0.003, -0.001, 0.0]
    offsets[15] = [0.0, 0.0, -0.002]
    log = recorded_run(planned, offsets)
    # the first feedback heard was point 2's: its command stamped 50.06 s
    judged = clock_goals.judge(log, "run", result_for(planned), (2, 50.06), L,
                               marks={"on_at_point": 8, "detected_at_point": 10, "events": []})
    assert np.allclose(judged.max_pct_L, np.array([0.003, 0.001, 0.002]) / L * 100)
    assert judged.points == 20 and judged.points_unmeasured == 0
    assert judged.max_gap_s == pytest.approx(0.03 + 0.025)       # the late command's arrival, not its stamp
    assert judged.load["detected_after_samples"] == 3
    assert np.allclose(judged.load["max_pct_L_from_5_after_detection"], [0.0, 0.0, 0.002 / L * 100])
    with pytest.raises(RuntimeError, match="was not heard"):
        clock_goals.judge(log, "run", result_for(planned), (0, 49.0001), L)


def judged(name, max_pct, load_after=None, gap=0.033):
    out = clock_goals.Judged(name=name, max_pct_L=list(max_pct), rmse_mm=[0.0] * 3, points=100, points_unmeasured=0,
                             max_gap_s=gap, planner_max_pct_L=list(max_pct), planner_max_gap_s=gap, message="",
                             times=[0.0, 0.03], errors=[[0.001, 0.0, 0.0], [0.0, 0.001, 0.0]])
    if load_after is not None:
        out.load = {"mass_kg": 0.01, "on_at_point": 50, "detected_at_point": 53, "detected_after_samples": 4,
                    "max_pct_L_from_5_after_detection": list(load_after), "events": []}
    return out


def test_the_goals_are_the_issue_s_floors_and_the_table_says_which_are_met(tmp_path):
    runs = {"twin": {"circle_open_loop": judged("circle_open_loop", [3.9, 4.3, 0.94]),
                     "circle_learned": judged("circle_learned", [0.4, 0.45, 0.3]),
                     "load_compensated": judged("load_compensated", [0.5, 0.5, 0.5], load_after=[0.9, 0.4, 0.2])},
            "hardware": {"circle_open_loop": judged("circle_open_loop", [0.6, 0.7, 0.1]),
                         "circle_learned": judged("circle_learned", [0.4, 0.45, 0.1], gap=0.05)}}
    twin = clock_goals.verdicts("twin", runs["twin"])
    # z: open loop 0.94 > 0.1, so at most a quarter of it (0.235): 0.3 is not met
    assert twin["closed_loop"]["bound"] == pytest.approx([0.5, 0.5, 0.235]) and not twin["closed_loop"]["met"]
    assert twin["load"]["met"] and twin["gaps"]["met"]
    hardware = clock_goals.verdicts("hardware", runs["hardware"])
    assert hardware["closed_loop"]["met"] and not hardware["gaps"]["met"] and "load" not in hardware
    table = clock_goals.goals_table(runs, 8)
    assert table.splitlines()[0].count("|") == 4                      # two graphs, two columns
    assert "0.40 / 0.45 / 0.30 (<= 0.50 / 0.50 / 0.23: NOT met)" in table
    assert "1.67 (<= 1.5: NOT met)" in table
    contact = {"onset_point": 51, "detected_point": 57, "samples_to_detection": 7, "motion_after_detection_mm": 1.0,
               "message": "contact detected at point 57; stopped pushing"}
    with_contact = clock_goals.goals_table(runs, 8, {"twin": contact, "hardware": None})
    assert with_contact.splitlines()[-1].startswith("| contact with a rigid sphere")
    assert "detected 7 samples later" in with_contact and with_contact.splitlines()[-1].endswith("| - |")
    missed = clock_goals.goals_table(runs, 8, {"twin": dict(contact, detected_point=None, message="tracked")})
    assert "NOT detected (tracked)" in missed
    # a detection before the tip was on the sphere is no contact found, however it is counted
    early = clock_goals.goals_table(runs, 8, {"twin": dict(contact, onset_point=72, detected_point=56,
                                                           samples_to_detection=-15, motion_after_detection_mm=26.5)})
    assert "FALSE detection at point 56, the tip not on the sphere (from point 72)" in early
    assert "samples later" not in early
    never = clock_goals.goals_table(runs, 8, {"twin": dict(contact, onset_point=None, samples_to_detection=None)})
    assert "FALSE detection at point 57, the tip not on the sphere (never)" in never
    summary = clock_goals.write(runs, tmp_path, 8, L, {"twin": contact})
    assert [p.split("/")[-1] for p in summary["plots"]] == ["clock_twin.png", "clock_hardware.png"]
    assert all((tmp_path / name).stat().st_size > 10_000 for name in ("clock_twin.png", "clock_hardware.png"))
    saved = json.loads((tmp_path / "clock.json").read_text())
    assert saved["verdicts"]["twin"]["load"]["met"] is True and "times" not in saved["runs"]["twin"]["circle_learned"]


def test_the_contact_sphere_sits_on_the_path_past_its_point_even_where_one_sample_lags():
    """On a circle of radius R the sphere's centre is 1.2 radii along the tangent at point k (a chord
    from k-2 to k+2 of a circle is parallel to the tangent at k); a measured path whose sample k+1
    lags (0.7 mm behind point k where the path steps 3 mm: seen in a clock-pace run) leaves it there,
    where a one-step tangent turned it back along the path, next to the path's start."""
    R, n, k = 0.02, 40, 13
    angles = 2 * np.pi * np.arange(n) / n
    points = np.column_stack([R * np.cos(angles), R * np.sin(angles), np.full(n, 0.294)])
    centre, radius = clock_goals.sphere_on_path(points, k)
    step = 2 * R * np.sin(np.pi / n)                      # chord of one step
    assert radius == pytest.approx(max(0.02, 2.5 * step))
    tangent = np.array([-np.sin(angles[k]), np.cos(angles[k]), 0.0])
    np.testing.assert_allclose(centre, points[k] + 1.2 * radius * tangent, atol=1e-12)
    lagging = points.copy()
    lagging[k + 1] = points[k] - 0.0007 * tangent
    moved, _ = clock_goals.sphere_on_path(lagging, k)
    np.testing.assert_allclose(moved, centre, atol=1e-12)
    assert np.linalg.norm(points[0] - moved) > radius + 0.005   # the path's start stays clear of it
    with pytest.raises(ValueError):
        clock_goals.sphere_on_path(points, n - 1)
