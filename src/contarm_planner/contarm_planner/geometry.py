"""Path shapes for the end effector, discretised by arc length (plain numpy).

Every function returns an (N, 3) array of points in contarm_base [m] and raises
PathError with a one-line reason for a bad specification.
"""
from __future__ import annotations

import numpy as np

DEFAULT_NUM_POINTS = 100


class PathError(ValueError):
    """A path specification that cannot be discretised."""


def as_point(value, name: str) -> np.ndarray:
    point = np.asarray(value, float).reshape(-1)
    if point.shape != (3,):
        raise PathError(f"{name} needs 3 coordinates, got {point.size}")
    if not np.all(np.isfinite(point)):
        raise PathError(f"{name} is not finite: {point.tolist()}")
    return point


def _check_count(num_points: int, least: int = 2) -> int:
    n = DEFAULT_NUM_POINTS if num_points == 0 else int(num_points)
    if n < least:
        raise PathError(f"num_points must be at least {least}, got {num_points}")
    return n


def unit(vector, name: str, default=(0.0, 0.0, 1.0)) -> np.ndarray:
    """The unit vector along `vector`; the zero vector means `default`."""
    v = as_point(vector, name)
    norm = float(np.linalg.norm(v))
    if norm == 0.0:
        return np.asarray(default, float)
    return v / norm


def plane_axes(normal: np.ndarray, side=None) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal in-plane axes (e1, e2) with e1 x e2 = normal.

    e1 is `side` projected into the plane, or else +x projected (+y when the
    normal is along x)."""
    n = normal / np.linalg.norm(normal)
    candidates = [] if side is None else [np.asarray(side, float)]
    candidates += [np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])]
    for c in candidates:
        e1 = c - np.dot(c, n) * n
        if np.linalg.norm(e1) > 1e-9 * max(1.0, np.linalg.norm(c)):
            e1 /= np.linalg.norm(e1)
            return e1, np.cross(n, e1)
    raise PathError("cannot find in-plane axes")  # unreachable: x and y cannot both be parallel to n


def arc_lengths(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each point, starting at 0."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def resample(points: np.ndarray, num_points: int, closed: bool = False) -> np.ndarray:
    """num_points equally spaced by arc length along the polyline `points`.

    Open: the first and the last point are kept. Closed: the polyline is
    closed back to its first point and the points are distinct (the last one
    is one spacing before the start)."""
    pts = np.asarray(points, float)
    if closed:
        pts = np.vstack([pts, pts[:1]])
    s = arc_lengths(pts)
    total = s[-1]
    if total <= 0:
        raise PathError("the path has zero length")
    if closed:
        wanted = np.arange(num_points) * total / num_points
    else:
        wanted = np.linspace(0.0, total, num_points)
    keep = np.concatenate([[True], np.diff(s) > 0])  # drop repeated points
    s, pts = s[keep], pts[keep]
    return np.stack([np.interp(wanted, s, pts[:, k]) for k in range(3)], axis=1)


def line(start, target, num_points: int = 0) -> np.ndarray:
    a, b = as_point(start, "start"), as_point(target, "target")
    if np.allclose(a, b, rtol=0, atol=1e-9):
        raise PathError("start and target coincide")
    return resample(np.stack([a, b]), _check_count(num_points))


def polyline(start, waypoints, target, num_points: int = 0) -> np.ndarray:
    pts = [as_point(start, "start")] + [as_point(w, f"waypoint {k}") for k, w in enumerate(waypoints)]
    pts.append(as_point(target, "target"))
    pts = np.stack(pts)
    if arc_lengths(pts)[-1] <= 1e-9:
        raise PathError("the polyline has zero length")
    return resample(pts, _check_count(num_points))


def circle(center, radius: float, normal=(0.0, 0.0, 0.0), num_points: int = 0) -> np.ndarray:
    """Starts at center + radius * e1 and runs counter-clockwise about the normal."""
    c = as_point(center, "center")
    if not (np.isfinite(radius) and radius > 0):
        raise PathError(f"radius must be > 0, got {radius}")
    n = _check_count(num_points, least=3)
    e1, e2 = plane_axes(unit(normal, "normal"))
    angle = 2.0 * np.pi * np.arange(n) / n
    return c + radius * (np.cos(angle)[:, None] * e1 + np.sin(angle)[:, None] * e2)


def rectangle(corners=None, center=None, width: float = 0.0, height: float = 0.0, normal=(0.0, 0.0, 0.0),
              side_direction=(0.0, 0.0, 0.0), num_points: int = 0) -> np.ndarray:
    """A closed rectangle from its 4 corners in order, or from its centre, sides and plane."""
    n = _check_count(num_points, least=4)
    if corners is not None and len(corners) > 0:
        if len(corners) != 4:
            raise PathError(f"a rectangle needs 4 corners, got {len(corners)}")
        pts = np.stack([as_point(p, f"corner {k}") for k, p in enumerate(corners)])
        sides = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
        if np.any(sides <= 1e-9):
            raise PathError("two consecutive corners coincide")
    else:
        c = as_point(center, "center")
        if not (np.isfinite(width) and width > 0 and np.isfinite(height) and height > 0):
            raise PathError(f"width and height must be > 0, got {width} and {height}")
        side = unit(side_direction, "side_direction", default=(0.0, 0.0, 0.0))
        e1, e2 = plane_axes(unit(normal, "normal"), side if np.any(side) else None)
        half = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
        pts = np.stack([c + sx * width / 2 * e1 + sy * height / 2 * e2 for sx, sy in half])
    return resample(pts, n, closed=True)


def explicit(points) -> np.ndarray:
    pts = np.stack([as_point(p, f"point {k}") for k, p in enumerate(points)]) if len(points) else np.zeros((0, 3))
    if len(pts) < 1:
        raise PathError("no points given")
    return pts
