"""`report --fast`: every step runs through the real graph and every table and figure comes out, finite."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from ros_harness import run_tool

# its nodes' numbers are not judged, only that every step ends and writes its outputs: it runs beside
# the unit tests (scripts/run_tests.sh), not in the one-at-a-time phase of the clock-paced tests
pytestmark = [pytest.mark.topic, pytest.mark.beside_units]

TABLES = ("data", "fk", "ik", "disturbance", "scalability", "circle", "obstacle", "load", "contact", "vision",
          "hardware", "twin", "clock", "goals")


def numbers(cell):
    if isinstance(cell, (list, tuple)):
        return [v for c in cell for v in numbers(c)]
    return [cell] if isinstance(cell, (int, float)) and not isinstance(cell, bool) else []


@pytest.mark.timeout(1500)  # about 4 min on 2 cores: every step of the graph, small
def test_fast_report_writes_every_table_and_figure(tmp_path):
    out = tmp_path / "report"
    run_tool("contarm_bringup", "report", "--fast", "--quiet", "--out", str(out),
             "--models", str(tmp_path / "models"), timeout=1200)  # inside the test's: stopped cleanly
    metrics = json.loads((out / "metrics.json").read_text())
    print("report --fast, each step's wall time [s]:", {name: entry.get("wall_s")
                                                        for name, entry in metrics["steps"].items()})
    assert {name: entry["status"] for name, entry in metrics["steps"].items()} == {
        name: "ok" for name in ("data", "models", "disturbance", "scalability", "tracking", "load", "vision",
                                "hardware", "twin", "clock")}
    assert set(TABLES) <= set(metrics["tables"])
    for key in TABLES:
        table = metrics["tables"][key]
        assert table["rows"], key
        for row in table["rows"]:
            assert len(row) == len(table["columns"]), (key, row)
            ours = numbers(row[1]) if key != "goals" else [1.0]
            assert ours and all(math.isfinite(v) for v in ours), (key, row)
    # the data went through the graph and are the simulator's: the same as datagen's for the same seed
    # (a command sent while DDS discovery is still settling may find no subscriber: at most a few at the start)
    assert 295 <= metrics["data"]["samples"] <= 300
    assert metrics["data"]["max_difference_to_datagen_m"] < 1e-5
    # contact: the tip was held by the obstacle and the planner saw it
    contact = metrics["load"]["contact"]
    assert contact["onset_point"] is not None and contact["detected_point"] is not None
    figures = metrics["figures"]
    assert len(figures) >= 20
    for figure in figures:
        assert (out / figure["path"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", figure
    text = (out / "report.md").read_text()
    html = (out / "report.html").read_text()
    for key in TABLES:
        assert metrics["tables"][key]["title"] in text
    assert html.count("<table>") >= len(TABLES) and html.count("<img") == len(figures)
    assert np.isfinite(metrics["wall_s"])
