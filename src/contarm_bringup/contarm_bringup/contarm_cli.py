"""`contarm <verb> ...`: the one command-line entry to contarm's tools.

    contarm solve --tensions 1 0.05 0.05 0.05 0.05 0.05
    contarm datagen --samples 6000 --out runs/data.npz
    contarm train --data runs/data.npz --direction forward --out runs/forward
    contarm render boards --out runs/boards ; contarm calibrate stereo --images runs/boards --out s.yaml
    contarm emulate ; contarm demo ; contarm report --steps tracking

Each verb is the tool of its package (`contarm <verb> --help` shows its options); the nodes
stay ROS executables (`ros2 run contarm_sim cosserat_node`). The tools are also installed
where `ros2 run <package> <tool>` finds them.
"""
from __future__ import annotations

import importlib
import sys

# verb -> (package module, function, what it does)
VERBS = {
    "solve": ("contarm_sim.solve_cli", "main", "the arm's static shape for tensions (or servo positions)"),
    "datagen": ("contarm_sim.datagen", "main", "identification data from the simulator (the paper's protocol)"),
    "simulate": ("contarm_sim.simulate_cli", "main", "the dynamic rod over time: step responses, free vibration"),
    "oscillator": ("contarm_model.oscillator", "main", "Duffing oscillator data: a nonlinear identification "
                   "benchmark"),
    "train": ("contarm_model.train_cli", "main", "train a forward or inverse NARX model"),
    "evaluate": ("contarm_model.evaluate_cli", "main", "a model's one-step and free-run errors on data"),
    "plan": ("contarm_planner.plan_cli", "main", "a path around obstacles, with its plot"),
    "render": ("contarm_vision.vision_cli", "render_main", "synthetic stereo frames of LEDs or checkerboards"),
    "calibrate": ("contarm_vision.vision_cli", "calibrate_main", "capture boards, calibrate the stereo pair, "
                  "register it to contarm_base"),
    "emulate": ("contarm_hw.emulate_cli", "main", "the RoboArm servo bus (AX-12s, load cells) on a pty"),
    "demo": ("contarm_bringup.demo", "main", "the main job through the graph: circle, obstacle, load"),
    "report": ("contarm_bringup.report", "main", "the paper's results through the graph, beside its numbers"),
}


def usage() -> str:
    width = max(map(len, VERBS))
    lines = ["usage: contarm <verb> [options]   (contarm <verb> --help for a verb's options)", "", "verbs:"]
    lines += [f"  {verb:<{width}}  {text}" for verb, (_, _, text) in VERBS.items()]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else 2
    verb, rest = argv[0], argv[1:]
    if verb not in VERBS:
        print(f"contarm: unknown verb {verb!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module, function, _ = VERBS[verb]
    return int(getattr(importlib.import_module(module), function)(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
