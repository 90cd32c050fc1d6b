"""Contact of the tip with a rigid obstacle: a sphere the tip cannot enter.

The contact sticks (no slip, the limit of large Coulomb friction): when the tip
enters the sphere between two samples, the loads are bisected between them to the
state where the free tip touches the surface, the tip is pinned there (a point the
arm reaches without stretching its nearly inextensible rod) and the obstacle
supplies whatever tip force f keeps it there,

    p_tip(T, f) = p_pin,    f . n >= 0    (n: the outward normal at the pin)

solved by Newton's method on f with the tip compliance C = d p_tip / d f from
finite differences, corrected by Broyden updates and kept between samples. While the
free tip would lie inside the sphere the pin holds; once it would lie outside, the
pin holds only while the obstacle still pushes (f . n >= 0), else it is released
and the tip moves freely again. This is what the paper's contact detection looks
for: the inputs change, the end effector stays.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from contarm_sim.solver import ConvergenceError, Loads, Solution, StaticSolver


@dataclass(frozen=True)
class SphereObstacle:
    center: tuple[float, float, float]   # [m] contarm_base
    radius: float                        # [m]

    def __post_init__(self) -> None:
        if len(self.center) != 3 or not all(math.isfinite(c) for c in self.center):
            raise ValueError("obstacle centre needs 3 finite numbers [m]")
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError("obstacle radius must be > 0 [m]")

    def inside(self, point: np.ndarray) -> bool:
        return float(np.linalg.norm(np.asarray(point) - np.asarray(self.center))) < self.radius

    def depth(self, point: np.ndarray) -> float:
        """How far `point` lies inside the surface [m] (negative: outside)."""
        return self.radius - float(np.linalg.norm(np.asarray(point) - np.asarray(self.center)))

    def normal(self, point: np.ndarray) -> np.ndarray:
        offset = np.asarray(point, float) - np.asarray(self.center, float)
        return offset / max(np.linalg.norm(offset), 1e-12)


class StickingContact:
    """Solves the arm against one rigid sphere, sample after sample (the state is the pin)."""

    def __init__(self, solver: StaticSolver, obstacle: SphereObstacle, tolerance: float = 5e-6,
                 probe_force: float = 2e-4, max_iterations: int = 12) -> None:
        self.solver, self.obstacle = solver, obstacle
        self.tolerance, self.probe_force, self.max_iterations = tolerance, probe_force, max_iterations
        self.pin: np.ndarray | None = None
        self.force = np.zeros(3)             # [N] the obstacle's force on the tip
        self._compliance: np.ndarray | None = None
        self._last_free: Loads | None = None   # the last loads solved with the tip outside
        self.bisections = 12                    # touch point within 1/4096 of a sample's change of loads

    @property
    def in_contact(self) -> bool:
        return self.pin is not None

    def _with_force(self, loads: Loads, force: np.ndarray) -> Loads:
        return Loads(loads.tensions, np.asarray(loads.tip_force, float) + force, loads.tip_moment, loads.tip_mass,
                     loads.gravity)

    def _tip(self, loads: Loads, force: np.ndarray) -> tuple[Solution, np.ndarray]:
        solution = self.solver.solve(self._with_force(loads, force))
        return solution, solution.tip_position.copy()

    def _build_compliance(self, loads: Loads, force: np.ndarray, tip: np.ndarray) -> np.ndarray:
        C = np.empty((3, 3))
        for j in range(3):
            df = np.zeros(3)
            df[j] = self.probe_force
            C[:, j] = (self._tip(loads, force + df)[1] - tip) / self.probe_force
        return C

    def _pinned(self, loads: Loads) -> Solution:
        """Newton on the contact force f: p_tip(f) = pin, halving steps that do not bring the tip nearer.

        The compliance is strongly anisotropic (about 4 m/N sideways, 0.02 m/N along the rod for
        roboarm), so it is probed with a small force, corrected after every step (Broyden) and probed again
        when no step brings the tip nearer."""
        force = self.force.copy()
        solution, tip = self._tip(loads, force)
        miss = tip - self.pin
        for _ in range(self.max_iterations):
            if np.linalg.norm(miss) < self.tolerance:
                break
            if self._compliance is None:
                self._compliance = self._build_compliance(loads, force, tip)
            step = np.linalg.solve(self._compliance, miss)
            for fraction in (1.0, 0.5, 0.25, 0.125):
                trial_solution, trial_tip = self._tip(loads, force - fraction * step)
                if np.linalg.norm(trial_tip - self.pin) < np.linalg.norm(miss):
                    break
            else:
                self._compliance = None  # a stale compliance: probe again at this force
                continue
            # Broyden's update keeps the compliance true along the step taken (superlinear convergence)
            df, dp = -fraction * step, trial_tip - tip
            self._compliance = self._compliance + np.outer(dp - self._compliance @ df, df) / (df @ df)
            force, solution, tip = force + df, trial_solution, trial_tip
            miss = tip - self.pin
        else:
            if np.linalg.norm(miss) >= self.tolerance:
                raise ConvergenceError(f"contact: tip {np.round(tip * 1000, 3).tolist()} mm not held at the pin "
                                       f"{np.round(self.pin * 1000, 3).tolist()} mm")
        self.force = force
        return solution

    def solve(self, loads: Loads) -> Solution:
        free = self.solver.solve(loads)
        clear = not self.obstacle.inside(free.tip_position)
        if self.pin is not None and clear:
            # the free arm would be clear of the obstacle: still held only while the obstacle pushes
            try:
                held = self._pinned(loads)
            except ConvergenceError:
                held = None  # the pin cannot be held any more: released
            if held is not None and self.force @ self.obstacle.normal(self.pin) >= 0:
                return held
            free = self.solver.solve(loads)  # released: the free shape (solved again, warm from here)
        if clear:
            self.pin, self.force, self._last_free = None, np.zeros(3), loads
            return free
        if self.pin is None:
            self.pin = self._touch_point(loads, free)
            self.force = np.zeros(3)
            self._compliance = None
        return self._pinned(loads)

    def _touch_point(self, loads: Loads, inside: Solution) -> np.ndarray:
        """The free tip where it meets the surface on the way from the last free loads to `loads`."""
        if self._last_free is None:  # the tip starts within (an obstacle placed on it): held where it is
            return inside.tip_position.copy()
        low, high, tip = 0.0, 1.0, inside.tip_position.copy()
        for _ in range(self.bisections):
            middle = 0.5 * (low + high)
            tip_middle = self.solver.solve(loads.scaled(middle, self._last_free)).tip_position.copy()
            if self.obstacle.inside(tip_middle):
                high, tip = middle, tip_middle
            else:
                low = middle
        return tip
