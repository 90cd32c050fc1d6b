"""The Commander API against a running graph (cosserat_node in lockstep, narx_node, planner_node):
plan, track, forward, inverse, set_tip_mass, as plain objects; refusals as PlanError."""
from __future__ import annotations

import numpy as np
import pytest

from contarm_bringup.commander import Commander, PlanError, circle, line
from contarm_common.arm import load_config
from contarm_planner.cases import ring_height
from contarm_sim.solver import Loads, StaticSolver

pytestmark = [pytest.mark.topic, pytest.mark.untimed]
ARM = "roboarm_1section"


@pytest.fixture
def commander(processes, rclpy_context, small_forward_model):
    forward, workspace = small_forward_model
    processes.start_node("contarm_sim", "cosserat_node", label="sim",
                         params={"config": ARM, "lockstep": True, "dynamics": False}).wait_for_log("simulating")
    processes.start_node("contarm_model", "narx_node", label="narx",
                         params={"forward_model": str(forward), "config": ARM}).wait_for_log("serving")
    processes.start_node("contarm_planner", "planner_node", label="planner",
                         params={"config": ARM, "pace": "measurement", "approach_time": 0.1, "settle_time": 0.1}
                         ).wait_for_log("planning for")
    handle = Commander()
    handle.wait_until_ready(60.0)
    yield handle, workspace
    handle.close()


def test_plan_track_forward_inverse_and_a_tip_mass(commander):
    handle, workspace = commander
    spec = circle((0.0, 0.0, ring_height(workspace, 0.02)), 0.02, num_points=30)
    plan = handle.plan(spec)
    assert plan.points.shape == (30, 3) and plan.commands.shape == (30, 3)
    assert np.allclose(np.linalg.norm(plan.points[:, :2], axis=1), 0.02, atol=1e-9)
    run = handle.track(spec)
    assert run.success and run.points_sent == 30 and run.measured.shape == (30, 3)
    assert np.all(run.max_abs_error_percent < 1.0), run.max_abs_error_percent
    # the model's forward answer against the simulator's own statics (independent of the model)
    tensions = plan.commands[5]
    truth = StaticSolver(load_config(ARM)).solve(Loads(tensions)).tip_position
    tip = handle.forward([tensions])
    assert tip.shape == (1, 3) and np.linalg.norm(tip[0] - truth) < 0.003
    answer = handle.inverse([plan.points[5]], tolerance=0.001)
    assert answer.values.shape == (1, 3) and answer.success == (answer.errors[0] <= 0.001)
    handle.set_tip_mass(0.005)   # the arm sags under it: the same open-loop circle misses by more
    loaded = handle.track(spec)
    handle.set_tip_mass(0.0)
    assert loaded.success and loaded.max_abs_error.max() > run.max_abs_error.max() + 0.001, \
        (loaded.max_abs_error, run.max_abs_error)
    with pytest.raises(PlanError, match="unreachable: the target"):
        handle.plan(line(plan.points[0], (0.0, 2.0, 0.3)))
