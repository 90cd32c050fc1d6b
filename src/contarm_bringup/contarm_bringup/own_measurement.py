"""Tracking errors measured by a client's own subscriptions, not by the planner's report.

A client records `tendon_command` and `ee_position` as they arrive (stamp, arrival time, values).
DESIGN.md's stamp rule says which command a measurement reflects: a sample stamped s shows the
latest command stamped at or before s. So point k (its command stamped t_k) is judged by the latest
sample stamped in [t_k, t_k+1) (the last point: [t_k, t_k + dt)): the state its command produced by
the time the next one acts, what the planner's result claims to report, found here without it:

    e_k = p(s_k) - planned[k],  s_k = max {s : t_k <= s < t_k+1}

A point whose interval holds no sample is unmeasured (NaN); the statistics say how many. Command
gaps are judged by arrival at the client (what an arm on the network sees), not by stamp: the instant
the client's DDS reader received each command (`received_at`, the middleware's reception timestamp),
not the later one its Python callback ran at, which adds the client's own executor and scheduling
(in one CI run a 48 ms gap where the sends were on time).
Plain numpy, no rclpy: tested alone.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PointErrors:
    """Each point of a run judged by the sample its command produced."""
    times: np.ndarray       # [s] of each point's command from the run's first, (n,)
    error: np.ndarray       # [m] measured - planned, (n, 3), NaN where unmeasured
    sample_stamps: np.ndarray   # [s] the sample judged per point, (n,), NaN where unmeasured

    @property
    def points_unmeasured(self) -> int:
        return int(np.sum(~np.all(np.isfinite(self.error), axis=1)))

    def max_abs(self, from_point: int = 0) -> np.ndarray:
        """[m] per axis over the measured points >= from_point (NaN when there are none)."""
        rows = self.error[from_point:]
        rows = rows[np.all(np.isfinite(rows), axis=1)]
        return np.max(np.abs(rows), axis=0) if len(rows) else np.full(3, np.nan)

    def percentile_abs(self, q: float, from_point: int = 0) -> np.ndarray:
        """[m] per axis, the q-th percentile (0..100) of |error| over the measured points >= from_point
        (NaN when there are none)."""
        if not 0 <= q <= 100:
            raise ValueError(f"q must be in [0, 100], got {q}")
        rows = self.error[from_point:]
        rows = rows[np.all(np.isfinite(rows), axis=1)]
        return np.percentile(np.abs(rows), q, axis=0) if len(rows) else np.full(3, np.nan)

    def rms(self) -> np.ndarray:
        rows = self.error[np.all(np.isfinite(self.error), axis=1)]
        return np.sqrt(np.mean(rows ** 2, axis=0)) if len(rows) else np.full(3, np.nan)


def run_commands(stamps: np.ndarray, first_stamp: float, num_points: int) -> np.ndarray:
    """The `num_points` command stamps [s] of a run whose first command is stamped `first_stamp`
    (a learning goal's last run: what its first feedback named), from a recorded stream."""
    stamps = np.asarray(stamps, float)
    if stamps.ndim != 1 or num_points < 1:
        raise ValueError("stamps must be a 1-D array and num_points at least 1")
    start = int(np.searchsorted(stamps, first_stamp - 1e-9))
    if start >= len(stamps) or abs(stamps[start] - first_stamp) > 1e-6:
        raise ValueError(f"no recorded command is stamped {first_stamp:.6f} s (the run's first)")
    run = stamps[start:start + num_points]
    if len(run) < num_points:
        raise ValueError(f"{len(run)} of the run's {num_points} commands were recorded")
    return run


def point_errors(command_stamps: np.ndarray, planned: np.ndarray, sample_stamps: np.ndarray,
                 sample_positions: np.ndarray, dt: float) -> PointErrors:
    """Point k against the latest sample stamped in [t_k, t_k+1) (the last point's interval is dt
    long). Stamps [s], positions [m]; samples in any order, non-finite ones ignored."""
    t = np.asarray(command_stamps, float)
    planned = np.asarray(planned, float)
    s = np.asarray(sample_stamps, float)
    p = np.asarray(sample_positions, float).reshape(-1, 3)
    if t.ndim != 1 or planned.shape != (len(t), 3):
        raise ValueError("one command stamp per planned point (n,) and planned points (n, 3)")
    if len(s) != len(p):
        raise ValueError("one stamp per sample")
    if np.any(np.diff(t) <= 0):
        raise ValueError("command stamps must increase")
    if not dt > 0:
        raise ValueError("dt must be > 0")
    good = np.isfinite(s) & np.all(np.isfinite(p), axis=1)
    s, p = s[good], p[good]
    ends = np.append(t[1:], t[-1] + dt)
    error = np.full((len(t), 3), np.nan)
    judged = np.full(len(t), np.nan)
    for k in range(len(t)):
        inside = np.flatnonzero((s >= t[k]) & (s < ends[k]))
        if len(inside):
            latest = inside[np.argmax(s[inside])]
            error[k], judged[k] = p[latest] - planned[k], s[latest]
    return PointErrors(times=t - t[0], error=error, sample_stamps=judged)


def received_at(message_info: dict) -> float:
    """[s, system clock] the instant the subscriber's DDS reader received a message: rclpy's message
    info (a subscription callback taking `(msg, info)`), its `received_timestamp` [ns]; where the
    middleware leaves it 0 (no reception timestamp), its `source_timestamp` [ns], the publisher's write
    instant. Raises ValueError where both are missing."""
    for key in ("received_timestamp", "source_timestamp"):
        ns = int(message_info.get(key) or 0)
        if ns > 0:
            return ns * 1e-9
    raise ValueError(f"the message info carries no reception or source timestamp: {message_info!r}")


def largest_gap(arrivals: np.ndarray) -> float:
    """[s] the largest interval between consecutive arrivals (0 with fewer than two)."""
    a = np.sort(np.asarray(arrivals, float))
    return float(np.max(np.diff(a))) if len(a) > 1 else 0.0
