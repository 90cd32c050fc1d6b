"""The AX-12 servo as the arm sees it: ticks, angles, and the spool-and-spring map to tension (no ROS).

AX-12 e-Manual, Goal Position: 0..1023 ticks over 300 degrees; contarm's home
(the straight arm at pretension) is 500 ticks. One definition for every package:
the simulator's servo mode, the hardware driver's limits and angles, the model's
servo-mode data.
"""
from __future__ import annotations

import math

import numpy as np

AX12_TICKS = 1023.0                   # AX-12 position range 0..1023 ...
AX12_RANGE_RAD = math.radians(300.0)  # ... over 300 degrees (AX-12 e-Manual, Goal Position)
SERVO_HOME_TICKS = 500.0              # the straight arm at pretension
RAD_PER_TICK = AX12_RANGE_RAD / AX12_TICKS


class ServoModel:
    """AX-12 spool with a spring in series: servo position <-> tendon tension.

    tension = pretension + k * r_spool * (theta - theta_home), theta = ticks * 300deg/1023,
    with the tendon going slack (0 N) below zero. The tendon path-length change
    caused by bending is neglected: this is the ideal spool-and-spring map, not
    the arm's coupled equilibrium.
    """

    def __init__(self, config) -> None:
        """`config`: a contarm_common.arm.ArmConfig (its actuation block and tendon count)."""
        act = config.actuation
        self.pretension = act.pretension
        self.newton_per_rad = act.tendon_stiffness * act.spool_radius  # N per rad of spool
        self.newton_per_tick = self.newton_per_rad * RAD_PER_TICK       # N per servo tick (its quantum)
        self.n = config.n_tendons

    @staticmethod
    def ticks_to_rad(ticks) -> np.ndarray:
        """Servo angle from home [rad]."""
        return (np.asarray(ticks, float) - SERVO_HOME_TICKS) * RAD_PER_TICK

    @staticmethod
    def rad_to_ticks(angle) -> np.ndarray:
        return np.asarray(angle, float) / RAD_PER_TICK + SERVO_HOME_TICKS

    def tensions(self, ticks) -> np.ndarray:
        """Tendon tensions [N] at these servo goals [ticks], one per tendon."""
        ticks = np.asarray(ticks, float)
        if ticks.shape != (self.n,):
            raise ValueError(f"expected {self.n} servo goals, got {ticks.size}")
        if not np.all(np.isfinite(ticks)) or np.any(ticks < 0) or np.any(ticks > AX12_TICKS):
            raise ValueError(f"servo goals must be within [0, {AX12_TICKS:g}] ticks: {ticks.tolist()}")
        return np.maximum(0.0, self.pretension + self.newton_per_rad * self.ticks_to_rad(ticks))

    def ticks(self, tensions) -> np.ndarray:
        """Servo goals [ticks] that give these tensions [N] (inverse of `tensions`)."""
        tensions = np.asarray(tensions, float)
        return self.rad_to_ticks((tensions - self.pretension) / self.newton_per_rad)


def servo_input_operators(config) -> tuple[float, float]:
    """The half-widths [N] (dead band, play) of the input operators (contarm_model.narx, `train
    --input-dead-band --input-play`) of a forward model of the tensions of an arm (ArmConfig) with
    these servos, from its servo block: the horn holds while the goal is within its compliance margin,
    at least half a tick (goals and positions are whole ticks; e-Manual, Compliance Margin), and
    the spool follows the horn through the gear backlash, half of it each way; through the spool and
    spring (ServoModel.newton_per_tick)."""
    servo = config.actuation.servo
    if servo is None:
        raise ValueError(f"arm {config.name!r} has no servo block (actuation.servo)")
    newton_per_tick = ServoModel(config).newton_per_tick
    return (max(float(servo.compliance_margin), 0.5) * newton_per_tick,
            0.5 * servo.backlash_ticks * newton_per_tick)


AX12_NO_LOAD_RPM = 59.0               # AX-12A no-load speed at 12 V (e-Manual, Specifications)


def ticks_per_second(rpm: float) -> float:
    """Goal-position ticks per second of a horn turning at `rpm` (1023 ticks per 300 degrees)."""
    return rpm / 60.0 * 360.0 / math.degrees(RAD_PER_TICK)


class ServoMotion:
    """AX-12 position control, as the e-Manual describes it: the horn moves toward the goal at no
    more than the moving speed and stops once within the compliance margin of it (the margin's
    dead band; the compliance slope's torque taper near the goal is not modelled: the horn runs at
    full speed up to the margin). With backlash b [ticks] the spool follows the horn through a
    dead band of width b: it moves only when the horn pushes it from one side.

    One model for the simulator's servo dynamics and the emulator's servos (contarm_hw)."""

    def __init__(self, n: int, max_speed_rpm: float = AX12_NO_LOAD_RPM, compliance_margin: float = 1.0,
                 backlash: float = 0.0, start: float = SERVO_HOME_TICKS) -> None:
        if not (math.isfinite(max_speed_rpm) and max_speed_rpm > 0):
            raise ValueError(f"max_speed_rpm must be > 0, got {max_speed_rpm}")
        if not (compliance_margin >= 0 and backlash >= 0):
            raise ValueError("compliance_margin and backlash must be >= 0 [ticks]")
        self.max_speed = ticks_per_second(max_speed_rpm)       # [ticks/s]
        self.compliance_margin, self.backlash = float(compliance_margin), float(backlash)
        self.horn = np.full(n, float(start))                    # [ticks]
        self.spool = self.horn.copy()                           # [ticks], after the backlash

    @staticmethod
    def move(position: np.ndarray, goal: np.ndarray, dt: float, speed, margin) -> np.ndarray:
        """One control step of the horn: toward `goal` at `speed` [ticks/s] unless within `margin`."""
        error = np.asarray(goal, float) - position
        driving = np.abs(error) > np.maximum(margin, 0.5)
        step = np.clip(error, -np.asarray(speed) * dt, np.asarray(speed) * dt)
        return position + np.where(driving, step, 0.0)

    def step(self, goal, dt: float, speed=None) -> np.ndarray:
        """Advance dt [s] toward `goal` [ticks]; `speed` [ticks/s] at most the maximum. Returns the spool."""
        speed = self.max_speed if speed is None else np.minimum(speed, self.max_speed)
        self.horn = self.move(self.horn, np.clip(goal, 0.0, AX12_TICKS), dt, speed, self.compliance_margin)
        half = 0.5 * self.backlash
        self.spool = np.clip(self.spool, self.horn - half, self.horn + half)
        return self.spool.copy()
