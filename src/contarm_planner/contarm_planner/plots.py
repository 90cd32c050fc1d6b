"""PNG plots of tracking runs: 3D planned vs measured (with obstacles), error over time, backbones."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _equal_axes(ax, points: np.ndarray) -> None:
    """One scale on x, y and z (spheres look like spheres, distances read true)."""
    low, high = points.min(axis=0), points.max(axis=0)
    center, half = (low + high) / 2, max(float(np.max(high - low)) / 2, 1e-6)
    ax.set_xlim(center[0] - half, center[0] + half)
    ax.set_ylim(center[1] - half, center[1] + half)
    ax.set_zlim(center[2] - half, center[2] + half)
    ax.set_box_aspect((1, 1, 1))


def path_3d(planned: np.ndarray, measured: np.ndarray, out: Path, title: str, obstacles=()) -> Path:
    """obstacles: (center [m], zone radius [m], body radius [m]) tuples."""
    plt = _pyplot()
    fig = plt.figure(figsize=(6.4, 5.6))
    ax = fig.add_subplot(projection="3d")
    mm = 1000.0
    ax.plot(*(planned * mm).T, "-", color="tab:blue", label="planned")
    seen = np.all(np.isfinite(measured), axis=1)
    ax.plot(*(measured[seen] * mm).T, ".", color="tab:red", markersize=3, label="measured")
    u, v = np.mgrid[0:2 * np.pi:24j, 0:np.pi:12j]
    for center, zone, body in obstacles:
        for radius, alpha, color in ((body, 0.8, "tab:gray"), (zone, 0.15, "tab:orange")):
            ax.plot_surface(mm * (center[0] + radius * np.cos(u) * np.sin(v)),
                            mm * (center[1] + radius * np.sin(u) * np.sin(v)),
                            mm * (center[2] + radius * np.cos(v)), color=color, alpha=alpha, linewidth=0)
    _equal_axes(ax, np.vstack([planned, measured[seen]] + [c[None] + z * np.eye(3) for c, z, _ in obstacles]
                              + [c[None] - z * np.eye(3) for c, z, _ in obstacles]) * mm)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.set_title(title)
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def error_over_time(planned: np.ndarray, measured: np.ndarray, out: Path, title: str, marks=()) -> Path:
    """marks: (point index, label) vertical lines, e.g. where a load was put on."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7.0, 5.6))
    error = (measured - planned) * 1000.0
    for k, (ax, name) in enumerate(zip(axes, "xyz")):
        ax.plot(error[:, k], color="tab:red")
        ax.axhline(0.0, color="black", linewidth=0.6)
        for index, label in marks:
            ax.axvline(index, color="tab:gray", linestyle="--", linewidth=0.8)
            if k == 0:
                ax.annotate(label, (index, 0), xytext=(3, 3), textcoords="offset points", fontsize=8)
        ax.set_ylabel(f"e_{name} [mm]")
    axes[-1].set_xlabel("path point")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def backbones(snapshots: list[dict], out: Path, title: str) -> Path:
    plt = _pyplot()
    fig = plt.figure(figsize=(6.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    every = []
    for shot in snapshots:
        b = np.asarray(shot["backbone"]) * 1000.0
        every.append(b)
        ax.plot(*b.T, "-o", markersize=2, label=f"point {shot['index']}")
    _equal_axes(ax, np.vstack(every))
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm] (down the hanging arm)")
    ax.invert_zaxis()
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def demo_plots(metrics: dict, out: Path) -> list[Path]:
    written = []
    obstacle = metrics["cases"]["obstacle"]
    zone = obstacle["diameter"] / 2 + obstacle["safety_width"]
    for name, run in metrics["runs"].items():
        planned, measured = np.array(run["planned"]), np.array(run["measured"])
        obstacles = [(np.array(obstacle["center"]), zone, obstacle["diameter"] / 2)] if name == "obstacle" else []
        title = f"{name}: max {' / '.join(f'{v:.2f}' for v in run['max_pct_L'])} % L"
        written.append(path_3d(planned, measured, out / f"{name}_path.png", title, obstacles))
        marks = [(run["load_on_at_point"], "10 g on")] if "load_on_at_point" in run else []
        if run.get("detected_at_point") is not None:
            marks.append((run["detected_at_point"], "detected"))
        written.append(error_over_time(planned, measured, out / f"{name}_error.png", name, marks))
    for name, shots in metrics.get("snapshots", {}).items():
        if shots:
            written.append(backbones(shots, out / f"{name}_backbones.png", f"{name}: backbone snapshots"))
    return written
