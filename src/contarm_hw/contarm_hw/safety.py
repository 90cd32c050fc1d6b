"""The safety layer's decisions, as plain functions and small state machines (no I/O).

Everything the driver sends passes `SafetyLimits.apply`: per-servo position limits,
a largest step per cycle from the present goal, and the load-cell tensions (a
tendon at its maximum is not tightened further). Increasing ticks winds the spool
and tightens the tendon (ServoModel). Whether an out-of-limit command is clipped
or refused is a parameter; either way it is reported.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Decision:
    goals: np.ndarray                  # what may be sent [ticks]
    clipped: list[int] = field(default_factory=list)     # servo indices changed by a limit
    refused: bool = False
    tension_limited: list[int] = field(default_factory=list)
    slack: list[int] = field(default_factory=list)
    reasons: list[str] = field(default_factory=list)


@dataclass
class SafetyLimits:
    position_min: np.ndarray           # [ticks] per servo
    position_max: np.ndarray
    max_step: float                    # [ticks] per cycle
    tension_max: float                 # [N]
    tension_slack: float               # [N] below this a tendon is slack
    mode: str = "clip"                 # clip | refuse

    def __post_init__(self) -> None:
        self.position_min = np.asarray(self.position_min, float)
        self.position_max = np.asarray(self.position_max, float)
        if self.position_min.shape != self.position_max.shape or np.any(self.position_min < 0) \
                or np.any(self.position_max > 1023) or np.any(self.position_min >= self.position_max):
            raise ValueError("position limits need 0 <= min < max <= 1023 per servo")
        if not self.max_step > 0:
            raise ValueError("max_step must be > 0")
        if self.mode not in ("clip", "refuse"):
            raise ValueError("mode must be 'clip' or 'refuse'")

    def apply(self, requested: np.ndarray, current_goals: np.ndarray, tensions: np.ndarray | None) -> Decision:
        requested = np.asarray(requested, float)
        current = np.asarray(current_goals, float)
        if requested.shape != current.shape or not np.all(np.isfinite(requested)):
            return Decision(current.copy(), refused=True, reasons=["not one finite value per servo"])
        out_of_range = (requested < self.position_min) | (requested > self.position_max)
        if np.any(out_of_range) and self.mode == "refuse":
            idx = np.flatnonzero(out_of_range).tolist()
            return Decision(current.copy(), refused=True, clipped=idx,
                            reasons=[f"servos {idx} outside their position limits"])
        goals = np.clip(requested, self.position_min, self.position_max)
        decision = Decision(goals, clipped=np.flatnonzero(out_of_range).tolist())
        if decision.clipped:
            decision.reasons.append(f"servos {decision.clipped} clipped to their position limits")
        step = np.clip(goals - current, -self.max_step, self.max_step)
        stepped = np.flatnonzero(np.abs(step - (goals - current)) > 1e-9).tolist()
        goals = current + step
        if stepped:
            decision.clipped = sorted(set(decision.clipped) | set(stepped))
            decision.reasons.append(f"servos {stepped} limited to {self.max_step:g} ticks per cycle")
        if tensions is not None:
            tensions = np.asarray(tensions, float)
            tight = np.flatnonzero((tensions >= self.tension_max) & (goals > current)).tolist()
            if tight:
                goals[tight] = current[tight]  # hold: no further winding
                decision.tension_limited = tight
                decision.reasons.append(f"servos {tight} at the tension limit {self.tension_max:g} N: not tightened")
            decision.slack = np.flatnonzero(tensions < self.tension_slack).tolist()
        # every goal lies between the present goal and the clipped request: inside the limits, or,
        # for a servo that started outside them, on its way in at no more than max_step per cycle
        decision.goals = goals
        return decision


class Watchdog:
    """No command for `hold_after` s: hold; for `home_after` s: relax to home."""

    def __init__(self, hold_after: float, home_after: float) -> None:
        if not 0 < hold_after <= home_after:
            raise ValueError("need 0 < hold_after <= home_after")
        self.hold_after, self.home_after = hold_after, home_after
        self.last_command: float | None = None
        self.state = "waiting"   # no command yet: the arm holds where it started

    def command(self, now: float) -> None:
        self.last_command = now
        self.state = "ok"

    def update(self, now: float) -> str | None:
        """The new state when it changes ('hold' or 'home'), else None."""
        if self.last_command is None:
            return None
        idle = now - self.last_command
        new = "home" if idle >= self.home_after else "hold" if idle >= self.hold_after else "ok"
        if new != self.state:
            self.state = new
            return new if new != "ok" else None
        return None


class TensionLoop:
    """Tension mode: a PI loop per tendon from load-cell tension error to a servo goal."""

    def __init__(self, n: int, kp: float, ki: float, dt: float, integral_limit: float = 200.0) -> None:
        self.kp, self.ki, self.dt, self.limit = kp, ki, dt, integral_limit
        self.integral = np.zeros(n)

    def reset(self) -> None:
        self.integral[:] = 0.0

    def goals(self, base: np.ndarray, target: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """Servo goals [ticks]: base (the feed-forward of the spring model) + PI(target - measured)."""
        error = np.asarray(target, float) - np.asarray(measured, float)
        self.integral = np.clip(self.integral + self.ki * error * self.dt, -self.limit, self.limit)
        return np.asarray(base, float) + self.kp * error + self.integral
