"""Speed of the dynamic rod (contarm_sim.dynamics) beside the quasi-static solver, one core.

- roboarm.yaml with its dynamics block (5 ms steps, alpha -0.2, its damping), the rod's default
  spatial step (30 mm): time per step while the arm follows the identification excitation, the
  real-time factor (simulated time over the whole run's wall time, every step counted), and the
  tip's largest difference from the same run at 7.5 mm steps (what the default step costs);
- the same at 15 mm steps;
- the quasi-static warm solve of the same samples, in the same run;
- a released straight cantilever (roboarm_1section's rod, no spacers, no gravity, no damping,
  alpha -0.5, 1 ms): its first frequency against Euler-Bernoulli's, and wall time per simulated second;
- the same released cantilever in PyElastica 1.0 (explicit Cosserat rod dynamics, position Verlet, 40
  elements), started with the first Euler-Bernoulli mode's velocity shape: its first frequency and its
  wall time per simulated second at the largest time step that stays stable for this steel rod;
- where the time goes: residual passes per step, time per pass (one pass integrates the whole rod).
"""
from __future__ import annotations

import contextlib
import dataclasses
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from contarm_common.arm import load_config  # noqa: E402
from contarm_sim.actuation import Excitation  # noqa: E402
from contarm_sim.datagen import excitation_tensions  # noqa: E402
from contarm_sim.dynamics import DEFAULT_STEP, DynamicRod, DynamicsSettings  # noqa: E402
from contarm_sim.solver import Loads, StaticSolver  # noqa: E402
from sim_speed import _stats_ms  # noqa: E402 (bench/ is on the path under bench/run.py)

SAMPLE = 0.03


def crossing_frequency(x: np.ndarray, dt: float) -> float:
    """Frequency [Hz] from the mean-crossings of a sampled oscillation (first and last crossing)."""
    crossings = np.flatnonzero(np.diff(np.sign(x - x.mean())) != 0)
    t_cross = (crossings + 0.5) * dt
    return (len(t_cross) - 1) / (2 * (t_cross[-1] - t_cross[0]))


def first_mode_shape(s: np.ndarray, L: float) -> np.ndarray:
    """Euler-Bernoulli clamped-free first mode, 1 at the tip."""
    b = 1.8751040687 / L
    sigma = (np.cosh(b * L) + np.cos(b * L)) / (np.sinh(b * L) + np.sin(b * L))
    phi = np.cosh(b * s) - np.cos(b * s) - sigma * (np.sinh(b * s) - np.sin(b * s))
    return phi / phi[-1]


def pyelastica_cantilever(config, dt: float = 1e-7, duration: float = 0.25, elements: int = 40) -> dict:
    """PyElastica's released cantilever (no gravity, no damping): first frequency and wall time.
    dt: 1e-7 s is the largest step tried that stays stable for this rod (2.5e-7 and 1e-6 diverge:
    the explicit step is bound by the axial and shear waves, c = sqrt(E / rho) = 5 km/s, over 7 mm)."""
    import elastica as ea

    bb, L = config.backbone, config.length

    class Cantilever(ea.BaseSystemCollection, ea.Constraints):
        """PyElastica's system collection with boundary conditions (its mixin idiom)."""

    system = Cantilever()
    radius = float(np.sqrt(bb.area / np.pi))   # the solid round rod of the config
    rod = ea.CosseratRod.straight_rod(elements, np.zeros(3), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]),
                                      L, radius, bb.density, youngs_modulus=bb.youngs_modulus,
                                      shear_modulus=bb.shear_modulus)
    system.append(rod)
    system.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
    rod.velocity_collection[0, :] = 0.01 * first_mode_shape(np.linspace(0.0, L, elements + 1), L)  # m/s at the tip
    system.finalize()
    stepper = ea.PositionVerlet()
    steps = int(round(duration / dt))
    tip = np.empty(steps)
    t = 0.0
    start = time.perf_counter()
    for i in range(steps):
        t = stepper.step(system, t, dt)
        tip[i] = rod.position_collection[0, -1]
    wall = time.perf_counter() - start
    return {"measured_f1_hz": crossing_frequency(tip, dt), "time_step_s": dt, "elements": elements,
            "simulated_s": duration, "wall_s_per_simulated_s": round(wall / duration, 2),
            "finite": bool(np.all(np.isfinite(tip)))}


def run() -> dict:
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    config = load_config("roboarm")
    settings = DynamicsSettings.from_config(config)
    substeps = round(SAMPLE / settings.time_step)
    samples = 100
    commands = excitation_tensions(config, np.arange(samples) * SAMPLE, seed=1, excitation=Excitation())

    def timed_run(step):
        """Wall time of every step of the excitation's run at this spatial step, its tips and residual passes."""
        rod = DynamicRod(config, settings, step=step)
        rod.rest(Loads(commands[0]))
        rod.step(Loads(commands[0]))                      # compiled
        rod.rest(Loads(commands[0]))
        start_integrations = rod.integrations
        walls, tips = [], []
        for tensions in commands:
            for _ in range(substeps):
                start = time.perf_counter()
                rod.step(Loads(tensions))
                walls.append(time.perf_counter() - start)
            tips.append(rod.state.tip_position.copy())
        passes = (rod.integrations - start_integrations) / rod.intervals / len(walls)
        return rod, walls, np.array(tips), passes

    rod, steps, tips, passes_per_step = timed_run(DEFAULT_STEP)
    hist = rod._history()
    z = rod._unknowns[-1]
    start = time.perf_counter()
    for _ in range(200):
        rod._residual(z, Loads(commands[-1]), settings.coefficients[0], hist)
    per_pass = (time.perf_counter() - start) / 200
    _, fine_steps, fine_tips, fine_passes = timed_run(0.015)
    _, _, reference_tips, _ = timed_run(0.0075)

    static = StaticSolver(config, step=0.015)
    static.solve(Loads(commands[0]))
    warm = []
    for tensions in commands[1:]:
        start = time.perf_counter()
        static.solve(Loads(tensions))
        warm.append(time.perf_counter() - start)

    # released cantilever: frequency and cost per simulated second
    rod_only = dataclasses.replace(load_config("roboarm_1section"), spacer_spacing=0.0, spacer_mass=0.0)
    bb, L = rod_only.backbone, rod_only.length
    f1 = 1.8751040687 ** 2 / (2 * np.pi * L ** 2) * np.sqrt(bb.bending_stiffness[0] / bb.mass_per_length)
    dt = 0.001
    cantilever = DynamicRod(rod_only, DynamicsSettings(time_step=dt, alpha=-0.5), step=L / 40)
    n = rod_only.n_tendons
    cantilever.rest(Loads(np.zeros(n), np.array([0.002, 0.0, 0.0]), gravity=False))
    free = Loads(np.zeros(n), gravity=False)
    start = time.perf_counter()
    x = np.array([cantilever.step(free).tip_position[0] for _ in range(600)])
    wall = time.perf_counter() - start
    measured_f1 = crossing_frequency(x, dt)
    try:
        peer = pyelastica_cantilever(rod_only)
        peer.update(relative_error=round(peer["measured_f1_hz"] / f1 - 1, 5),
                    measured_f1_hz=round(peer["measured_f1_hz"], 4))
    except Exception as error:  # the peer's failure is a result beside ours
        peer = {"error": repr(error)}

    step_stats = _stats_ms(steps)
    simulated = len(steps) * settings.time_step
    return {
        "roboarm_dynamic_step": {**step_stats, "time_step_s": settings.time_step, "alpha": settings.alpha,
                                 "spatial_step_m": DEFAULT_STEP, "intervals": rod.intervals,
                                 "nodes": rod._n_steps + 1, "tolerance": rod.tolerance,
                                 "jacobian_refresh_steps": rod.jacobian_refresh,
                                 "real_time_factor": round(simulated / sum(steps), 2),
                                 "real_time_factor_of_the_median_step": round(
                                     settings.time_step / (step_stats["median_ms"] / 1e3), 2),
                                 "residual_passes_per_step": round(passes_per_step, 2),
                                 "ms_per_residual_pass": round(per_pass * 1e3, 4),
                                 "tip_max_difference_to_7p5mm_steps_mm": round(
                                     float(np.abs(tips - reference_tips).max()) * 1e3, 4),
                                 "goal": "median <= 2 ms, real time x5 (x20 aimed)"},
        "roboarm_dynamic_step_15mm": {**_stats_ms(fine_steps),
                                      "real_time_factor": round(simulated / sum(fine_steps), 2),
                                      "residual_passes_per_step": round(fine_passes, 2),
                                      "tip_max_difference_to_7p5mm_steps_mm": round(
                                          float(np.abs(fine_tips - reference_tips).max()) * 1e3, 4)},
        "roboarm_static_warm_solve": _stats_ms(warm),
        "released_cantilever": {"closed_form_f1_hz": round(f1, 4), "measured_f1_hz": round(measured_f1, 4),
                                "relative_error": round(measured_f1 / f1 - 1, 5),
                                "time_step_s": dt, "nodes": 41,
                                "wall_s_per_simulated_s": round(wall / (600 * dt), 3)},
        "pyelastica_released_cantilever": {**peer, "closed_form_f1_hz": round(f1, 4)},
        "dominates": "the compiled residual passes: each step needs about "
                     f"{passes_per_step:.1f} (Broyden from a Jacobian estimated afresh every "
                     f"{rod.jacobian_refresh} steps, that estimate included), each one RK4 pass over the rod "
                     "with a tendon strain solve at every evaluation point",
    }
