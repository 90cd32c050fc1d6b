"""Error metrics per output axis, in metres and as % of the arm length L."""
from __future__ import annotations

import numpy as np


def axis_metrics(estimate: np.ndarray, measured: np.ndarray, arm_length: float, names=None) -> dict:
    """{axis: {rmse, mae, mean, std, max, rmse_pct_L, mae_pct_L, max_pct_L}}; error = estimate - measured."""
    estimate, measured = np.atleast_2d(np.asarray(estimate, float)), np.atleast_2d(np.asarray(measured, float))
    if estimate.shape != measured.shape:
        raise ValueError(f"shapes differ: {estimate.shape} vs {measured.shape}")
    if not arm_length > 0:
        raise ValueError("arm_length must be > 0")
    error = estimate - measured
    names = names or [f"y{k + 1}" for k in range(error.shape[1])]
    out = {}
    for k, name in enumerate(names):
        e = error[:, k]
        rmse = float(np.sqrt(np.mean(e ** 2)))
        mae = float(np.mean(np.abs(e)))
        worst = float(np.max(np.abs(e)))
        out[name] = {
            "rmse": rmse, "mae": mae, "mean": float(np.mean(e)), "std": float(np.std(e)), "max": worst,
            "rmse_pct_L": 100 * rmse / arm_length, "mae_pct_L": 100 * mae / arm_length,
            "max_pct_L": 100 * worst / arm_length,
        }
    return out
