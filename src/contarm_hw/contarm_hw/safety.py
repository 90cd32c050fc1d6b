"""The safety layer's decisions, as plain functions and small state machines (no I/O).

Everything the driver sends passes `SafetyLimits.apply`: per-servo position limits,
a largest goal change per cycle period (a rate, whatever the command rate: a write
that comes a fraction of a cycle after the last one may move the goal only that
fraction of `max_step`, `StepBudget`), and the measured load-cell tensions as the
hard stop (a tendon whose last reading is at or above its maximum is never
tightened; one above it is stepped back, loosened, by `tension_backoff` ticks per
cycle). Increasing ticks winds the spool and tightens the tendon (ServoModel).
Whether an out-of-limit command is clipped or refused is a parameter; either way
it is reported.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from contarm_common.servo import AX12_TICKS


@dataclass
class Decision:
    goals: np.ndarray                  # what may be sent [ticks]
    clipped: list[int] = field(default_factory=list)     # servo indices changed by a limit
    refused: bool = False
    tension_limited: list[int] = field(default_factory=list)   # at or above the maximum: not tightened
    backed_off: list[int] = field(default_factory=list)        # above the maximum: loosened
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
    tension_backoff: float = 2.0       # [ticks] per cycle a tendon above tension_max is loosened

    def __post_init__(self) -> None:
        self.position_min = np.asarray(self.position_min, float)
        self.position_max = np.asarray(self.position_max, float)
        if self.position_min.shape != self.position_max.shape or np.any(self.position_min < 0) \
                or np.any(self.position_max > AX12_TICKS) or np.any(self.position_min >= self.position_max):
            raise ValueError(f"position limits need 0 <= min < max <= {AX12_TICKS:g} per servo")
        if not self.max_step > 0:
            raise ValueError("max_step must be > 0")
        if self.mode not in ("clip", "refuse"):
            raise ValueError("mode must be 'clip' or 'refuse'")
        if not 0 <= self.tension_backoff <= self.max_step:
            raise ValueError("tension_backoff must be within [0, max_step]")

    def apply(self, requested: np.ndarray, current_goals: np.ndarray, tensions: np.ndarray | None,
              max_change: float | None = None) -> Decision:
        """The goals that may be written now. `max_change` [ticks]: the largest change this write may
        make (StepBudget.allowance; default `max_step`, one whole cycle); `tensions` [N]: the last
        load-cell reading (None: none yet)."""
        step_limit = self.max_step if max_change is None else float(np.clip(max_change, 0.0, self.max_step))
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
        step = np.clip(goals - current, -step_limit, step_limit)
        stepped = np.flatnonzero(np.abs(step - (goals - current)) > 1e-9).tolist()
        goals = current + step
        if stepped:
            decision.clipped = sorted(set(decision.clipped) | set(stepped))
            decision.reasons.append(f"servos {stepped} limited to {self.max_step:g} ticks per cycle")
        if tensions is not None:
            tensions = np.asarray(tensions, float)
            # the measured tension is the hard stop, whatever the spring model says the ticks mean
            at_max = tensions >= self.tension_max
            tight = np.flatnonzero(at_max & (goals > current)).tolist()
            if tight:
                goals[tight] = current[tight]  # hold: no further winding
                decision.tension_limited = tight
                decision.reasons.append(f"servos {tight} at the tension limit {self.tension_max:g} N: not tightened")
            over = np.flatnonzero(tensions > self.tension_max).tolist()
            if over and self.tension_backoff > 0:
                # exceeded: loosen by the backoff (within the step budget, never below the lower limit);
                # a request that loosens further is kept
                back = current[over] - min(self.tension_backoff, step_limit)
                back = np.maximum(back, np.minimum(current[over], self.position_min[over]))
                decision.backed_off = [k for k, b in zip(over, back) if goals[k] > b]   # what the safety changed
                goals[over] = np.minimum(goals[over], back)
                if decision.backed_off:
                    decision.reasons.append(f"servos {decision.backed_off} above the tension limit "
                                            f"{self.tension_max:g} N: loosened")
            decision.slack = np.flatnonzero(tensions < self.tension_slack).tolist()
        # every goal lies between the present goal and the clipped request: inside the limits, or,
        # for a servo that started outside them, on its way in at no more than max_step per cycle
        decision.goals = goals
        return decision


class StepBudget:
    """How far a goal may move on this write: `max_step` per `period` of time, as a rate.

    A write on every cycle gets the whole `max_step`; writes in between (a command
    written on arrival) get the fraction of a cycle since the last write, so the
    goal's change over any span of time is at most max_step * span / period, and at
    most max_step per write, whatever the command rate.
    """

    def __init__(self, max_step: float, period: float) -> None:
        if not (max_step > 0 and period > 0):
            raise ValueError("max_step and period must be > 0")
        self.max_step, self.period = float(max_step), float(period)
        self.last_write: float | None = None   # [s] monotonic time of the last goal write

    def allowance(self, now: float) -> float:
        """[ticks] the goals may move at `now` (a whole step before the first write)."""
        if self.last_write is None:
            return self.max_step
        return self.max_step * min(1.0, max(0.0, now - self.last_write) / self.period)

    def wrote(self, now: float) -> None:
        self.last_write = now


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
    """Tension mode: a PI loop per tendon from load-cell tension error to a servo goal.

    The servo sits on whole ticks, so the tension it can hold is quantised (one tick of spool turns
    the series spring by k r 300deg/1023: about 10 mN on the RoboArm). An integrator that sees the
    leftover error of that quantum never settles: it walks the goal a tick up and down (a limit
    cycle, a different tick each run), and so does a proportional term that tips a goal sitting near
    a tick's rounding edge. At the best tick the error is up to a quantum: half of it from the
    rounding, half from where in its encoder tick the horn stopped. `deadband` [N]: an error within
    it counts as none, for both terms (a quantum stops the walk; 0: no deadband)."""

    def __init__(self, n: int, kp: float, ki: float, dt: float, integral_limit: float = 200.0,
                 deadband: float = 0.0) -> None:
        if not deadband >= 0:
            raise ValueError(f"deadband must be >= 0 [N], got {deadband}")
        self.kp, self.ki, self.dt, self.limit, self.deadband = kp, ki, dt, integral_limit, float(deadband)
        self.integral = np.zeros(n)

    def reset(self) -> None:
        self.integral[:] = 0.0

    def goals(self, base: np.ndarray, target: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """Servo goals [ticks]: base (the feed-forward of the spring model) + PI(target - measured)."""
        error = np.asarray(target, float) - np.asarray(measured, float)
        error = np.where(np.abs(error) > self.deadband, error, 0.0)
        self.integral = np.clip(self.integral + self.ki * error * self.dt, -self.limit, self.limit)
        return np.asarray(base, float) + self.kp * error + self.integral
