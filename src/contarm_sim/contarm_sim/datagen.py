"""datagen: identification data from the simulator (the paper's excitation protocol).

    datagen --config roboarm --samples 6000 --dt 0.03 --seed 1 --out runs/data.npz
    datagen ... --bag runs/data_bag --workers 2

Per section, a sum-of-sines bending moment, distributed over the section's
tendons with the least total tension (the slackest at pre-tension), so that an
inverse model has one answer; the commanded tensions pass a first-order
actuator lag (the config's time constant) and the arm's static shape is solved
for the applied tensions at every sample: y[k] is the tip at t_k, when commands
up to u[k-1] have acted (the command u[k] sent at t_k shows from y[k+1] on).
Writes the dataset file of DESIGN.md (t, u = commanded tensions [N],
y = tip position [m], meta JSON) plus u_applied (the tensions acting at t_k).
With --dynamics the dynamic rod, the actuator stepped with its sub-steps as cosserat_node does.
Deterministic for a seed (and a worker count).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from contarm_common.arm import ArmConfig, ConfigError, load_config
from contarm_common.cli import OneLineParser

from contarm_sim.actuation import ActuatorLag, Excitation, MomentDistributor, ServoActuator
from contarm_sim.solver import ConvergenceError, Loads, StaticSolver

CHUNK = 100  # samples per work item (progress granularity)
# what the data of a seed are: raised whenever the same arguments give other samples (a cache of models
# trained on them is then stale). 2: the dynamic rod's actuator sub-stepped with the rod (generate_actuated)
DATA_VERSION = 2


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="datagen", description="Identification data from the Cosserat-rod simulator.")
    p.add_argument("--config", required=True, help="arm YAML file, or a shipped name (roboarm)")
    p.add_argument("--samples", type=int, required=True, help="number of samples N")
    p.add_argument("--dt", type=float, default=0.03, help="sample time [s] (paper: 0.03)")
    p.add_argument("--seed", type=int, default=0, help="seed of the excitation")
    p.add_argument("--out", required=True, help="dataset file to write (.npz)")
    p.add_argument("--bag", help="also write the run as a rosbag2 bag (MCAP) into this new directory")
    p.add_argument("--workers", type=int, default=1, help="processes solving in parallel")
    p.add_argument("--sines", type=int, default=Excitation.n_sines, help="sines per moment component")
    p.add_argument("--f-min", type=float, default=Excitation.f_min, help="lowest excitation frequency [Hz]")
    p.add_argument("--f-max", type=float, default=0.5, help="highest excitation frequency [Hz]")
    p.add_argument("--amplitude", type=float, default=Excitation.amplitude,
                   help="peak moment as a fraction of the largest reachable in every direction")
    p.add_argument("--time-constant", type=float, help="actuator lag [s] (default: the config's)")
    p.add_argument("--no-gravity", action="store_true", help="switch gravity off")
    p.add_argument("--tip-mass", type=float, default=0.0, help="carried tip mass [kg]")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--dynamics", action="store_true",
                   help="the dynamic rod (inertia, damping, friction: the arm file's dynamics block) instead of "
                        "the quasi-static shape; one process")
    return p


def excitation_tensions(config: ArmConfig, t: np.ndarray, seed: int, excitation: Excitation) -> np.ndarray:
    return excitation.tensions(MomentDistributor(config), t, seed)


def applied_tensions(commands: np.ndarray, dt: float, time_constant: float, pretension: float,
                     actuator=None) -> np.ndarray:
    """Tensions acting at each sample time t_k, from rest (pre-tension): command k is
    sent at t_k and acts over [t_k, t_k+1] through the first-order lag (or `actuator`, e.g. the
    config's servo dynamics: contarm_sim.actuation.ServoActuator), so the shape
    measured at t_k depends on commands 0..k-1 only (a causal, one-sample-delay plant)."""
    lag = actuator if actuator is not None else ActuatorLag(time_constant, np.full(commands.shape[1], pretension))
    applied = np.empty_like(commands)
    applied[0] = lag.state
    for k in range(1, len(commands)):
        applied[k] = lag.step(commands[k - 1], dt)
    return applied


_worker_solver: StaticSolver | None = None


def _init_worker(config_path: str) -> None:
    global _worker_solver
    _worker_solver = StaticSolver(load_config(config_path))


def _solve_chunk(args) -> tuple[int, np.ndarray, list]:
    """Solve a contiguous chunk of samples, warm-started along the chunk."""
    start, tensions, gravity, tip_mass, with_backbone = args
    solver = _worker_solver
    tips = np.empty((len(tensions), 3))
    backbones = []
    for k, tau in enumerate(tensions):
        solution = solver.solve(Loads(tau, tip_mass=tip_mass, gravity=gravity))
        tips[k] = solution.tip_position
        if with_backbone:
            backbones.append(solution.positions[np.concatenate([[0], solution.spacer_index])].copy())
    return start, tips, backbones


class _Held:
    """An actuator that delivers each command as given, held over the sample (generate_dynamic)."""

    def __init__(self, initial) -> None:
        self.state = np.asarray(initial, float).copy()

    def step(self, command, dt: float) -> np.ndarray:
        self.state = np.asarray(command, float).copy()
        return self.state


def generate_dynamic(config: ArmConfig, applied: np.ndarray, dt: float, gravity: bool, tip_mass: float,
                     with_backbone: bool, progress=None) -> tuple[np.ndarray, list]:
    """Tips (and backbones) of the dynamic rod (contarm_sim.dynamics, the arm file's dynamics and
    damping) from rest at the first tensions, driven by acting tensions given per sample: sample k is the
    state after applied[k] acted for one sample (held over its sub-steps). The arm's own actuator between
    commands and tendons: generate_actuated (whose sample k answers command k - 1)."""
    applied = np.asarray(applied, float)
    following = np.vstack([applied[1:], applied[-1:]])
    tips, backbones, _ = generate_actuated(config, following, _Held(applied[0]), dt, gravity, tip_mass,
                                           with_backbone, progress)
    return tips, backbones


def generate_actuated(config: ArmConfig, commands: np.ndarray, actuator, dt: float, gravity: bool,
                      tip_mass: float, with_backbone: bool, progress=None) -> tuple[np.ndarray, list, np.ndarray]:
    """Tips (and backbones) of the dynamic rod from rest at the actuator's tensions driven by commands
    through the actuator (ServoActuator or ActuatorLag), and the tensions acting at each sample's end:
    over sample k the actuator runs toward command k - 1 and the rod follows it, sub-step by sub-step (as
    cosserat_node and simulate step them: a servo at its speed limit winds the tension up over the whole
    sample; its end state held over the sample instead acts half a sample early, and the rod of a load
    compensation drifted 1-7 mm from cosserat_node's); sample 0 is the rod at rest held a sample. Sample
    k answers command k - 1 as cosserat_node -p dynamics:=true -p lockstep:=true answers it."""
    from contarm_sim.dynamics import DynamicRod, DynamicsSettings

    substeps = max(1, math.ceil(dt / config.dynamics.time_step - 1e-9))
    rod = DynamicRod(config, DynamicsSettings.from_config(config, time_step=dt / substeps))
    applied = np.empty_like(commands)
    applied[0] = actuator.state
    rod.rest(Loads(applied[0], tip_mass=tip_mass, gravity=gravity))
    tips, backbones = np.empty((len(commands), 3)), []
    for k in range(len(commands)):
        for _ in range(substeps):
            acting = actuator.step(commands[k - 1], dt / substeps) if k > 0 else applied[0]
            state = rod.step(Loads(acting, tip_mass=tip_mass, gravity=gravity))
        applied[k] = acting
        tips[k] = state.tip_position
        if with_backbone:
            backbones.append(state.positions[np.concatenate([[0], state.spacer_index])].copy())
        if progress and (k % 50 == 0 or k == len(commands) - 1):
            progress(k + 1, len(commands))
    return tips, backbones, applied


def generate(config: ArmConfig, samples: int, dt: float, seed: int, excitation: Excitation,
             time_constant: float, gravity: bool = True, tip_mass: float = 0.0, workers: int = 1,
             with_backbone: bool = False, progress=None, dynamics: bool = False):
    """Returns (t, commands, applied, tips, backbones); with `dynamics` the dynamic rod (one process)."""
    t = np.arange(samples) * dt
    commands = excitation_tensions(config, t, seed, excitation)
    # the arm file's servo dynamics if it has them (as cosserat_node), else the first-order lag
    pre = config.actuation.pretension
    actuator = ServoActuator(config, np.full(config.n_tendons, pre)) if config.actuation.servo \
        else ActuatorLag(time_constant, np.full(config.n_tendons, pre))
    if dynamics:
        tips, backbones, applied = generate_actuated(config, commands, actuator, dt, gravity, tip_mass, with_backbone,
                                                     progress)
        return t, commands, applied, tips, backbones
    applied = applied_tensions(commands, dt, time_constant, pre, actuator)
    items = [(s, applied[s:s + CHUNK], gravity, tip_mass, with_backbone) for s in range(0, samples, CHUNK)]
    tips = np.empty((samples, 3))
    backbones: list = [None] * samples
    done = 0

    def collect(result):
        nonlocal done
        start, chunk_tips, chunk_backbones = result
        tips[start:start + len(chunk_tips)] = chunk_tips
        for k, b in enumerate(chunk_backbones):
            backbones[start + k] = b
        done += len(chunk_tips)
        if progress:
            progress(done, samples)

    if workers <= 1:
        _init_worker(config.path)
        for item in items:
            collect(_solve_chunk(item))
    else:
        # each chunk starts cold in its worker: results do not depend on scheduling
        with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(config.path,)) as pool:
            for result in pool.map(_solve_chunk, items):
                collect(result)
    return t, commands, applied, tips, backbones


def _progress_bar(quiet: bool):
    if quiet:
        return None
    from tqdm import tqdm

    bar = tqdm(total=None, unit="sample", desc="datagen", file=sys.stderr, smoothing=0.1)

    def update(done, total):
        if bar.total is None:
            bar.total = total
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    return update


def write_bag(path: Path, config: ArmConfig, t, commands, applied, tips, backbones) -> None:
    """The run as the graph would have recorded it: tendon_command, actuator_state, ee_position, backbone.
    Messages are serialised with rosbags (exact CDR, as rosbag2 stores them)."""
    from contarm_common.recording import BagRecorder
    from contarm_common.servo import ServoModel

    servo = ServoModel(config)
    names = config.tendon_names
    topics = {"/tendon_command": "contarm_interfaces/msg/TendonCommand",
              "/actuator_state": "sensor_msgs/msg/JointState",
              "/ee_position": "geometry_msgs/msg/PointStamped",
              "/backbone": "nav_msgs/msg/Path"}
    with BagRecorder(path) as bag:
        d = bag.definitions
        Time, Header = d.message_class("builtin_interfaces/msg/Time"), d.message_class("std_msgs/msg/Header")
        Point, Pose = d.message_class("geometry_msgs/msg/Point"), d.message_class("geometry_msgs/msg/Pose")
        Quaternion = d.message_class("geometry_msgs/msg/Quaternion")
        PoseStamped = d.message_class("geometry_msgs/msg/PoseStamped")
        classes = {topic: d.message_class(msgtype) for topic, msgtype in topics.items()}
        for topic, msgtype in topics.items():
            bag.add_topic(topic, msgtype)
        for k, tk in enumerate(t):
            ns = int(round(tk * 1e9))
            header = Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id="contarm_base")
            messages = {
                "/tendon_command": classes["/tendon_command"](header=header, mode=0, names=names,
                                                              values=np.asarray(commands[k], float)),
                "/actuator_state": classes["/actuator_state"](
                    header=header, name=names, position=servo.ticks_to_rad(servo.ticks(applied[k])),
                    velocity=np.zeros(0), effort=np.asarray(applied[k], float)),
                "/ee_position": classes["/ee_position"](header=header, point=Point(*map(float, tips[k]))),
            }
            if backbones[k] is not None:
                poses = [PoseStamped(header=header, pose=Pose(position=Point(*map(float, p)),
                                                              orientation=Quaternion(0.0, 0.0, 0.0, 1.0)))
                         for p in backbones[k]]
                messages["/backbone"] = classes["/backbone"](header=header, poses=poses)
            for topic, message in messages.items():
                bag.write(topic, d.serialize(message, topics[topic]), ns)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.samples < 1:
            raise ValueError("--samples must be >= 1")
        if not (math.isfinite(args.dt) and args.dt > 0):
            raise ValueError("--dt must be > 0")
        if args.workers < 1:
            raise ValueError("--workers must be >= 1")
        if not (math.isfinite(args.tip_mass) and args.tip_mass >= 0):
            raise ValueError("--tip-mass must be >= 0")
        config = load_config(args.config)
        excitation = Excitation(args.sines, args.f_min, args.f_max, args.amplitude)
        time_constant = config.actuation.time_constant if args.time_constant is None else args.time_constant
        if not (math.isfinite(time_constant) and time_constant >= 0):
            raise ValueError("--time-constant must be >= 0")
        out = Path(args.out)
        if out.suffix != ".npz":
            raise ValueError(f"--out must end in .npz: {out}")
        if not out.parent.is_dir():
            raise ValueError(f"the directory of --out does not exist: {out.parent}")
        bag = Path(args.bag) if args.bag else None
        if bag is not None and bag.exists():
            raise ValueError(f"--bag {bag} exists; refusing to overwrite it")
    except (ValueError, ConfigError) as error:
        print(f"datagen: {error}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    try:
        t, commands, applied, tips, backbones = generate(
            config, args.samples, args.dt, args.seed, excitation, time_constant,
            gravity=not args.no_gravity, tip_mass=args.tip_mass, workers=args.workers,
            with_backbone=bag is not None, progress=_progress_bar(args.quiet), dynamics=args.dynamics)
    except (ConvergenceError, ValueError) as error:
        print(f"datagen: {error}", file=sys.stderr)
        return 2
    elapsed = time.perf_counter() - started
    meta = {
        "dt": args.dt,
        "actuation_mode": "tension",
        "input_names": config.tendon_names,
        "output_names": ["x", "y", "z"],
        "input_unit": "N",
        "output_unit": "m",
        "arm_length": config.length,
        "source": "contarm_sim datagen",
        "data_version": DATA_VERSION,
        "config_name": config.name,
        "config_path": config.path,
        "config": config.source,
        "seed": args.seed,
        "samples": args.samples,
        "excitation": {"kind": "sum_of_sines_moment_least_tension", "sines": args.sines, "f_min": args.f_min,
                       "f_max": args.f_max, "amplitude": args.amplitude},
        "time_constant": time_constant,
        "actuator": "servo dynamics (actuation.servo)" if config.actuation.servo else "first-order lag",
        "gravity": not args.no_gravity,
        "tip_mass": args.tip_mass,
        "model": "dynamic" if args.dynamics else "quasi-static",
        "solve_seconds": round(elapsed, 3),
    }
    np.savez(out, t=t, u=commands, y=tips, u_applied=applied, meta=json.dumps(meta))
    if bag is not None:
        write_bag(bag, config, t, commands, applied, tips, backbones)
    rate = args.samples / elapsed
    print(f"datagen: {args.samples} samples in {elapsed:.1f} s ({rate:.0f}/s) -> {out}"
          + (f" and {bag}" if bag else ""), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
