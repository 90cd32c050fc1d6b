"""Plots in the paper's style: real vs estimated, error over time, error distribution (PNG)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def prediction_figures(t: np.ndarray, measured: np.ndarray, estimated: np.ndarray, names, title: str,
                       directory: Path, stem: str, scale: float = 1000.0, unit: str = "mm") -> list[Path]:
    """Three PNGs: <stem>_signals.png, <stem>_error.png, <stem>_histogram.png."""
    plt = _pyplot()
    directory.mkdir(parents=True, exist_ok=True)
    error = (estimated - measured) * scale
    n = measured.shape[1]
    paths = []

    fig, axes = plt.subplots(n, 1, figsize=(9, 2.2 * n), sharex=True, squeeze=False)
    for k in range(n):
        ax = axes[k, 0]
        ax.plot(t, measured[:, k] * scale, lw=1.4, color="tab:blue", label="real")
        ax.plot(t, estimated[:, k] * scale, lw=1.0, ls="--", color="tab:red", label="estimated")
        ax.set_ylabel(f"{names[k]} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    paths.append(directory / f"{stem}_signals.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(n, 1, figsize=(9, 2.0 * n), sharex=True, squeeze=False)
    for k in range(n):
        axes[k, 0].plot(t, error[:, k], lw=0.9, color="tab:purple")
        axes[k, 0].axhline(0, color="0.5", lw=0.6)
        axes[k, 0].set_ylabel(f"e_{names[k]} [{unit}]")
        axes[k, 0].grid(alpha=0.3)
    axes[0, 0].set_title(title + ": error (estimated - real)")
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    paths.append(directory / f"{stem}_error.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 2.8), squeeze=False)
    for k in range(n):
        spread = np.ptp(error[:, k]) if len(error) else 0.0
        # an error constant to rounding (a block where nothing moves) gets one bin: 40 would be narrower
        # than the floats can tell apart
        bins = 40 if spread > 1e-9 * max(1.0, float(np.max(np.abs(error[:, k])))) else 1
        axes[0, k].hist(error[:, k], bins=bins, color="tab:green", alpha=0.8)
        axes[0, k].set_xlabel(f"e_{names[k]} [{unit}]")
        axes[0, k].set_title(f"mean {error[:, k].mean():.3f}, std {error[:, k].std():.3f}", fontsize=8)
    axes[0, 0].set_ylabel("samples")
    fig.suptitle(title + ": error distribution", fontsize=10)
    fig.tight_layout()
    paths.append(directory / f"{stem}_histogram.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def training_curve(history: list, directory: Path, stem: str) -> Path:
    plt = _pyplot()
    directory.mkdir(parents=True, exist_ok=True)
    h = np.array([(e, tr, va) for e, tr, va, _ in history], float)
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.semilogy(h[:, 0], h[:, 1], label="training MSE (normalised)")
    ax.semilogy(h[:, 0], h[:, 2], label="validation")
    ax.set_xlabel("epoch")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = directory / f"{stem}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
