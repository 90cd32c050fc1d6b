"""The tracking graph as demo, report and clock_goals start it: cosserat_node, narx_node and
planner_node of the 'sim' graph (contarm_bringup.graphs), each a process, and optionally the
'record' graph's recorder_node."""
from __future__ import annotations

from pathlib import Path

from contarm_bringup.graph import ProcessGroup
from contarm_bringup.graphs import node_commands

# a noise-free simulator: a tighter load detector than planner_node's defaults (4 mm, 3 samples, for cameras)
PLANNER_PARAMS = {"pace": "measurement", "ik_sequence": True, "ik_tolerance": 0.0002, "load_allowed_error": 0.003,
                  "load_consecutive": 2}


def start_graph(group: ProcessGroup, config_path: Path, models: Path, out: Path, *, cosserat: dict | None = None,
                cosserat_remaps: dict | None = None, planner: dict | None = None, record: bool = True):
    """The 'sim' graph of contarm_bringup.graphs with cosserat_node in lockstep and quasi-static (the
    paper's comparison; `cosserat={"dynamics": True}` for the twin) and the planner paced by the
    measurements, and (with `record`) the 'record' graph's recorder_node, each node a process;
    returns the recorder's process."""
    values = {"config": str(config_path), "forward_model": str(models / "forward"),
              "inverse_model": str(models / "inverse"), "lockstep": "true", "pace": "measurement",
              "dynamics": "false"}
    # the rod steps at the identification data's 0.03 s (sim.yaml's 33.3 Hz is the arm's rate rounded)
    sim = {"rate": 1.0 / 0.03, **(cosserat or {})}
    for name, argv in node_commands("sim", values, {"cosserat": sim, "planner": planner or PLANNER_PARAMS},
                                    {"cosserat": cosserat_remaps or {}}):
        group.start(argv, name)
    if record:
        (name, argv), = node_commands("record", {"output": str(out / "bag")})
        return group.start(argv, name)
    return None
