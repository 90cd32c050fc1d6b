"""simulate: the dynamic rod over time, from the command line.

    simulate --config roboarm --duration 2 --tensions 1.0 0.05 0.05 0.05 0.05 0.05 --out step.npz --plot step.png
    simulate --config roboarm --duration 3 --tip-force 0.01 0 0 --release --out ring.npz
    simulate --config roboarm --duration 5 --input tensions.csv --out run.npz

Starts at rest: under --tip-force with --release (the static shape under that force, let go at
t = 0: free vibration), else at pretension (the inputs then act from t = 0: a step response).
Inputs: --tensions (held), or --input CSV (a header row, then t [s] and one tension per tendon
[N] per row, held from each row's t to the next). With an arm file that has servo dynamics
(`actuation.servo`, roboarm_twin) the inputs are the tensions commanded to the servos, and the rod
feels what the servos make of them (`u_applied`); otherwise they act at the tendons as given.
Writes the dataset schema (DESIGN.md, "Dataset files": t, u tensions [N], y tip positions [m],
meta) plus `u_applied` and backbone snapshots (`backbone`: the base, spacer and tip positions at
every sample). Exit status 2 with one line for bad input or a
step that does not converge.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from contarm_common.arm import ConfigError, load_config
from contarm_common.cli import OneLineParser

from contarm_sim.actuation import ServoActuator
from contarm_sim.dynamics import DEFAULT_STEP, DynamicRod, DynamicsSettings
from contarm_sim.solve_cli import _finite_float as _finite
from contarm_sim.solver import ConvergenceError, Loads, StaticSolver


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="simulate", description="The arm's dynamic rod over time (Cosserat dynamics, "
                                                   "BDF-alpha, contarm_sim.dynamics).")
    p.add_argument("--config", required=True, help="arm YAML file, or a shipped name (roboarm)")
    p.add_argument("--duration", type=_finite, required=True, help="simulated time [s]")
    p.add_argument("--dt", type=_finite, default=0.03, help="sample time of the output [s] (default 0.03)")
    inputs = p.add_mutually_exclusive_group()
    inputs.add_argument("--tensions", type=_finite, nargs="+", metavar="T", help="held tensions [N], config order")
    inputs.add_argument("--input", metavar="FILE.csv", help="t [s] and one tension per tendon [N] per row")
    p.add_argument("--tip-force", type=_finite, nargs=3, default=[0.0, 0.0, 0.0], metavar=("FX", "FY", "FZ"),
                   help="dead tip force in contarm_base [N]")
    p.add_argument("--release", action="store_true", help="start under --tip-force and let go at t = 0")
    p.add_argument("--tip-mass", type=_finite, default=0.0, help="carried tip mass [kg]")
    p.add_argument("--no-gravity", action="store_true", help="switch gravity off")
    p.add_argument("--time-step", type=_finite, help="sub-step of the rod [s] (default: the arm file's)")
    p.add_argument("--alpha", type=_finite, help="BDF-alpha in [-0.5, 0] (default: the arm file's)")
    p.add_argument("--step", type=_finite, default=DEFAULT_STEP, help=f"largest spatial step [m] (default {DEFAULT_STEP})")
    p.add_argument("--out", required=True, help="dataset file to write (.npz)")
    p.add_argument("--plot", metavar="FILE.png", help="tip position over time, per axis")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p


def read_input(path: str, n_tendons: int) -> tuple[np.ndarray, np.ndarray]:
    """(times (k,), tensions (k, n)) from a CSV with a header row; ValueError naming the problem."""
    try:
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except OSError as error:
        raise ValueError(f"--input {path}: {error.strerror or error}") from None
    except ValueError as error:
        raise ValueError(f"--input {path}: not a numeric CSV after its header ({error})") from None
    if table.shape[1] != 1 + n_tendons or len(table) == 0:
        raise ValueError(f"--input {path}: needs rows of t and {n_tendons} tensions, got {table.shape[1]} columns")
    if not np.all(np.isfinite(table)) or np.any(np.diff(table[:, 0]) <= 0):
        raise ValueError(f"--input {path}: times must be finite and increasing")
    return table[:, 0], table[:, 1:]


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        config = load_config(args.config)
        n = config.n_tendons
        if not (args.duration > 0 and args.dt > 0):
            raise ValueError("--duration and --dt must be > 0")
        out = Path(args.out)
        if out.suffix != ".npz" or not out.parent.is_dir():
            raise ValueError(f"--out must be a .npz file in an existing directory: {out}")
        pre = np.full(n, config.actuation.pretension)
        if args.input:
            times, table = read_input(args.input, n)
        else:
            held = pre if args.tensions is None else np.asarray(args.tensions, float)
            if len(held) != n:
                raise ValueError(f"--tensions needs {n} values (one per tendon: {config.tendon_names}), "
                                 f"got {len(held)}")
            times, table = np.array([0.0]), held[None]
        for row in table:
            config.check_tensions(row, "tensions")
        if not args.tip_mass >= 0:
            raise ValueError("--tip-mass must be >= 0")
        substeps = max(1, math.ceil(args.dt / (args.time_step or config.dynamics.time_step) - 1e-9))
        overrides = {"time_step": args.dt / substeps}
        if args.alpha is not None:
            overrides["alpha"] = args.alpha
        settings = DynamicsSettings.from_config(config, **overrides)
    except (ValueError, ConfigError) as error:
        print(f"simulate: {error}", file=sys.stderr)
        return 2
    gravity = not args.no_gravity
    tip_force = np.asarray(args.tip_force, float)
    rod = DynamicRod(config, settings, step=args.step)
    samples = int(round(args.duration / args.dt))
    t = np.arange(samples + 1) * args.dt
    u = table[np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1)]
    started = time.perf_counter()
    start_tensions = u[0] if args.release else pre
    # the arm file's servo dynamics, if it has them, between the commanded and the acting tensions
    # (stepped with the rod's sub-steps, as cosserat_node does); else the tensions act as given
    servos = ServoActuator(config, start_tensions) if config.actuation.servo else None
    applied = [np.array(start_tensions, float)]
    try:
        first = rod.rest(Loads(start_tensions, tip_force if args.release else np.zeros(3),
                               np.zeros(3), args.tip_mass, gravity))
        acting_force = np.zeros(3) if args.release else tip_force
        states = [first]
        for k in range(1, samples + 1):
            for _ in range(substeps):
                acting = servos.step(u[k - 1], args.dt / substeps) if servos else u[k - 1]
                state = rod.step(Loads(acting, acting_force, np.zeros(3), args.tip_mass, gravity))
            states.append(state)
            applied.append(np.array(acting, float))
            if not args.quiet and (k % 20 == 0 or k == samples):
                print(f"\rsimulate: {k * args.dt:.2f} / {args.duration:g} s", end="", file=sys.stderr, flush=True)
    except ConvergenceError as error:
        print(f"\nsimulate: {error}", file=sys.stderr)
        return 2
    elapsed = time.perf_counter() - started
    if not args.quiet:
        print(file=sys.stderr)
    y = np.array([s.tip_position for s in states])
    rows = np.concatenate([[0], first.spacer_index, [len(first.s) - 1]])
    backbone = np.array([s.positions[np.unique(rows)] for s in states])
    meta = {"dt": args.dt, "actuation_mode": "tension", "input_names": config.tendon_names,
            "output_names": ["x", "y", "z"], "input_unit": "N", "output_unit": "m", "arm_length": config.length,
            "source": "contarm_sim simulate", "config_name": config.name, "config": config.source,
            "dynamics": {"time_step": settings.time_step, "alpha": settings.alpha,
                         "bending_damping": settings.bending_damping, "shear_damping": settings.shear_damping,
                         "drag": settings.drag, "intervals": rod.intervals},
            "actuator": "servo dynamics (actuation.servo): u commanded, u_applied acting" if servos else
            "none: u acts at the tendons",
            "release": bool(args.release), "tip_force": tip_force.tolist(), "tip_mass": args.tip_mass,
            "gravity": gravity, "wall_seconds": round(elapsed, 3)}
    np.savez(out, t=t, u=u, u_applied=np.array(applied), y=y, backbone=backbone, meta=json.dumps(meta))
    if args.plot:
        try:    # where the arm comes to rest under the last inputs: the static solver's shape
            rest = StaticSolver(config, step=args.step).solve(
                Loads(u[-1], acting_force, np.zeros(3), args.tip_mass, gravity)).tip_position
        except ConvergenceError:
            rest = None
        plot(t, y, rest, args.plot, f"{config.name}: tip ({'released' if args.release else 'step response'}, "
                                    f"dt {settings.time_step * 1000:g} ms, alpha {settings.alpha:g})")
    print(f"simulate: {args.duration:g} s in {elapsed:.1f} s ({args.duration / elapsed:.2f}x real time) -> {out}",
          file=sys.stderr)
    return 0


def plot(t: np.ndarray, y: np.ndarray, rest, path: str, title: str) -> None:
    """Tip x, y, z [mm] over time, with the static shape under the last inputs dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 6))
    for k, (ax, name) in enumerate(zip(axes, "xyz")):
        ax.plot(t, y[:, k] * 1000, lw=1.2, label="dynamic")
        if rest is not None:
            ax.axhline(rest[k] * 1000, color="k", ls="--", lw=0.8, label="static under the last inputs")
        ax.set_ylabel(f"tip {name} [mm]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
