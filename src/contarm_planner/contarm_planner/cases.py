"""The paper's tracking cases placed on the arm's reachable workspace (no ROS).

A two-section arm's tip, at the loads of the identification data, sweeps a thin
shell around its axis (roboarm.yaml: about 5 mm thick at r = 0.1 m), so a
path's height must follow that shell: `shell_height` takes it from the forward
model's workspace points (the training positions it stores)."""
from __future__ import annotations

import numpy as np

MM = 1e-3
# paper-notes.md, "Results to compare against"
PAPER = {
    "circle_max_pct_L": [1.10, 0.50, 0.90],
    "circle_mae_pct_L": [0.66, 0.53, 0.50],
    "load_max_pct_L": [3.21, 1.86, 4.07],
    "obstacle_start_mm": [12.0, 17.0, 500.0],
    "obstacle_target_mm": [82.0, 85.0, 500.0],
    "obstacle_center_mm": [45.0, 50.0, 500.0],
    "obstacle_diameter_mm": 10.0,
    "obstacle_safety_width_mm": 12.0,
    "obstacle_control_point_mm": [42.0, 72.0, 500.0],
    "points": 100,
}


def shell_height(workspace: np.ndarray, xy, reach: float = 0.01) -> float:
    """Median height of the trained positions within `reach` (in x-y) of `xy`.

    The axis is z (DESIGN.md); the arm's straight configuration runs along it."""
    workspace = np.asarray(workspace, float)
    d = np.linalg.norm(workspace[:, :2] - np.asarray(xy, float)[None, :2], axis=1)
    near = workspace[d < reach]
    if len(near) < 3:
        raise ValueError(f"fewer than 3 trained positions within {reach * 1000:.0f} mm of x-y "
                         f"{np.round(np.asarray(xy) * 1000, 1).tolist()} mm")
    return float(np.median(near[:, 2]))


def ring_height(workspace: np.ndarray, radius: float, width: float = 0.005) -> float:
    """Median height of the trained positions at distance radius +- width from the axis."""
    workspace = np.asarray(workspace, float)
    r = np.linalg.norm(workspace[:, :2], axis=1)
    near = workspace[np.abs(r - radius) < width]
    if len(near) < 10:
        raise ValueError(f"the trained workspace has {len(near)} positions at r = {radius * 1000:.0f} mm; "
                         "pick a smaller circle or train on a wider excitation")
    return float(np.median(near[:, 2]))


def circle_case(workspace: np.ndarray, radius: float = 0.1) -> dict:
    """A horizontal circle about the axis at the shell's height for its radius."""
    return {"center": [0.0, 0.0, ring_height(workspace, radius)], "radius": radius, "normal": [0.0, 0.0, 1.0],
            "num_points": PAPER["points"]}


def obstacle_case(workspace: np.ndarray) -> dict:
    """The paper's obstacle case in x-y, each point lifted onto the shell (the paper's plane z = 500 mm
    is not reachable by this arm model at these x-y)."""
    def lift(mm):
        xy = np.array(mm[:2]) * MM
        return [float(xy[0]), float(xy[1]), shell_height(workspace, xy)]

    return {"start": lift(PAPER["obstacle_start_mm"]), "target": lift(PAPER["obstacle_target_mm"]),
            "center": lift(PAPER["obstacle_center_mm"]), "diameter": PAPER["obstacle_diameter_mm"] * MM,
            "safety_width": PAPER["obstacle_safety_width_mm"] * MM, "num_points": PAPER["points"]}
