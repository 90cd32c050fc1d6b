"""From a path specification and obstacles to the discretised path (no ROS)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from contarm_planner import geometry
from contarm_planner.avoidance import AvoidancePlan, Obstacle, check_clear, clearance, plan_around
from contarm_planner.geometry import PathError, arc_lengths, resample

LINE, POLYLINE, CIRCLE, RECTANGLE, POINTS = range(5)  # PathSpec.TYPE_*
TYPE_NAMES = {LINE: "line", POLYLINE: "polyline", CIRCLE: "circle", RECTANGLE: "rectangle", POINTS: "points"}


@dataclass
class PathSpec:
    type: int
    start: np.ndarray = field(default_factory=lambda: np.zeros(3))
    target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    waypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    normal: np.ndarray = field(default_factory=lambda: np.zeros(3))
    side_direction: np.ndarray = field(default_factory=lambda: np.zeros(3))
    radius: float = 0.0
    width: float = 0.0
    height: float = 0.0
    num_points: int = 0


@dataclass
class PlannedGeometry:
    points: np.ndarray
    control_points: np.ndarray
    clearance: float
    length: float
    avoidance: list[AvoidancePlan] = field(default_factory=list)


def discretise(spec: PathSpec, obstacles: list[Obstacle] = (), energy: Callable | None = None,
               margin: float = 0.1, weights=(1.0, 1.0, 1.0), detour: str = "horizontal") -> PlannedGeometry:
    """The path's points, around the obstacles for lines and polylines; raises PathError."""
    obstacles = list(obstacles)
    ids = [o.id for o in obstacles]
    if len(set(ids)) != len(ids):
        raise PathError(f"obstacle ids must be unique, got {ids}")
    n = geometry.DEFAULT_NUM_POINTS if spec.num_points == 0 else int(spec.num_points)
    plans: list[AvoidancePlan] = []
    if spec.type in (LINE, POLYLINE):
        corners = [spec.start] + (list(spec.waypoints) if spec.type == POLYLINE else []) + [spec.target]
        corners = [geometry.as_point(c, name) for c, name in
                   zip(corners, ["start"] + [f"waypoint {k}" for k in range(len(corners) - 2)] + ["target"])]
        if n < 2:
            raise PathError(f"num_points must be at least 2, got {spec.num_points}")
        pieces = []
        for a, b in zip(corners[:-1], corners[1:]):
            if np.allclose(a, b, rtol=0, atol=1e-9):
                raise PathError("two consecutive path points coincide")
            plan = plan_around(a, b, obstacles, num_points=max(200, n), energy=energy, margin=margin,
                               weights=weights, detour=detour)
            plans.append(plan)
            pieces.append(plan.points if not pieces else plan.points[1:])
        points = resample(np.vstack(pieces), n)
        control = np.vstack([p.control_points for p in plans]) if plans else np.zeros((0, 3))
    elif spec.type == CIRCLE:
        points = geometry.circle(spec.center, spec.radius, spec.normal, spec.num_points)
        control = np.zeros((0, 3))
    elif spec.type == RECTANGLE:
        points = geometry.rectangle(spec.waypoints if len(spec.waypoints) else None, spec.center, spec.width,
                                    spec.height, spec.normal, spec.side_direction, spec.num_points)
        control = np.zeros((0, 3))
    elif spec.type == POINTS:
        points = geometry.explicit(spec.waypoints)
        control = np.zeros((0, 3))
    else:
        raise PathError(f"unknown path type {spec.type}")
    if spec.type not in (LINE, POLYLINE) and obstacles:
        try:
            check_clear(points, obstacles, f"the {TYPE_NAMES[spec.type]}")
        except PathError as error:
            raise PathError(f"{error} (obstacle avoidance plans lines and polylines only)") from None
    check_clear(points, obstacles)
    length = float(arc_lengths(points)[-1])
    return PlannedGeometry(points, control, clearance(points, obstacles), length, plans)
