"""Tracking arithmetic without ROS: closed-loop correction and error statistics."""
from __future__ import annotations

import numpy as np

from contarm_model.metrics import axis_metrics

AXES = ("x", "y", "z")


def finite_jacobians(positions: np.ndarray, perturbed: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """(n, 3, r) forward-model Jacobians dX/dT from one-sided differences.

    positions (n, 3) at the commands; perturbed (n, r, 3) with input i moved by steps (n, r)."""
    return np.transpose((perturbed - positions[:, None, :]) / steps[:, :, None], (0, 2, 1))


def perturbation_steps(commands: np.ndarray, low: np.ndarray, high: np.ndarray, size: float) -> np.ndarray:
    """+size, or -size where +size would leave the limits."""
    up = commands + size <= high
    return np.where(up, size, -size) * np.ones_like(commands)


class ClosedLoopCorrector:
    """Integral correction in task space, mapped to inputs through the model's Jacobian.

    After each measured point the task-space offset c grows by -gain (X_real - X_planned);
    the next command is T_ref + J^+ c (damped least squares), within the limits. It removes
    the slowly varying part of the model error along the path (the paper's future work)."""

    def __init__(self, low: np.ndarray, high: np.ndarray, gain: float = 0.3, damping: float = 1e-2,
                 max_offset: float = 0.02) -> None:
        if not 0 < gain <= 1.5:
            raise ValueError(f"gain must be in (0, 1.5], got {gain}")
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.gain, self.damping, self.max_offset = gain, damping, max_offset
        self.offset = np.zeros(3)

    def observe(self, measured: np.ndarray, planned: np.ndarray) -> None:
        error = np.asarray(measured, float) - np.asarray(planned, float)
        if np.all(np.isfinite(error)):
            self.offset -= self.gain * error
            norm = np.linalg.norm(self.offset)
            if norm > self.max_offset:  # never chase a wild measurement far
                self.offset *= self.max_offset / norm

    def command(self, reference: np.ndarray, jacobian: np.ndarray) -> np.ndarray:
        J = np.asarray(jacobian, float)
        # damped least squares: du = J^T (J J^T + lambda I)^-1 c, lambda relative to |J|^2, so that
        # a direction the arm hardly moves in (z on its shell) is not chased with large inputs
        lam = self.damping * float(np.trace(J @ J.T)) + 1e-18
        du = J.T @ np.linalg.solve(J @ J.T + lam * np.eye(J.shape[0]), self.offset)
        return np.clip(np.asarray(reference, float) + du, self.low, self.high)


def tracking_errors(planned: np.ndarray, measured: np.ndarray, arm_length: float) -> dict:
    """Per-axis metrics of measured - planned over the points that have a measurement."""
    planned, measured = np.atleast_2d(planned), np.atleast_2d(measured)
    seen = np.all(np.isfinite(measured), axis=1)
    if not np.any(seen):
        raise ValueError("no point has a measurement")
    out = axis_metrics(measured[seen], planned[seen], arm_length, list(AXES))
    out["points"] = int(np.sum(seen))
    return out
