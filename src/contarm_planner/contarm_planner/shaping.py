"""Input shaping against the arm's ringing (Singer & Seering, "Preshaping command inputs to reduce
system vibration", J. Dyn. Sys. Meas. Control 112, 1990; Singhose's ZV / ZVD shapers).

A lightly damped mode (natural frequency f, damping ratio zeta) rings after a fast move. The command
convolved with a few impulses whose vibrations cancel at that mode leaves none there:

    K = exp(-zeta pi / sqrt(1 - zeta^2)),   Td = 1 / (f sqrt(1 - zeta^2))   (the damped period)
    ZV:  amplitudes [1, K] / (1 + K),              at [0, Td/2]
    ZVD: amplitudes [1, 2K, K^2] / (1 + K)^2,      at [0, Td/2, Td]   (zero slope in f too: robust)

The amplitudes are positive and sum to 1, so a shaped command is a weighted mean of commands sent
before: within the limits whenever they are. The cost is the shaper's length (Td/2, Td) of delay.
On a sample clock dt an impulse between two samples is split between them in proportion.

`residual_vibration_ratio` is the closed form of what a shaper leaves of a mode's vibration (the
ratio to an unshaped step's), V = exp(-zeta w t_n) |sum_i A_i exp(zeta w t_i) exp(j w_d t_i)|; the
mode itself comes from a step response (`identify_mode`: the damped period from the spacing of its
extrema, zeta from the log decrement of their peak-to-peak swings, so the final value need not be
known), measured or the forward model's free run.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Mode:
    frequency: float      # [Hz] natural (undamped) frequency
    damping: float        # damping ratio, 0 <= zeta < 1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.frequency) and self.frequency > 0):
            raise ValueError(f"mode frequency must be > 0 Hz, got {self.frequency}")
        if not (math.isfinite(self.damping) and 0 <= self.damping < 1):
            raise ValueError(f"damping ratio must be within [0, 1), got {self.damping}")

    @property
    def damped_period(self) -> float:
        """[s] Td = 1 / (f sqrt(1 - zeta^2))."""
        return 1.0 / (self.frequency * math.sqrt(1.0 - self.damping ** 2))


SHAPERS = ("zv", "zvd")


@dataclass(frozen=True)
class Shaper:
    times: np.ndarray        # [s] impulse instants, the first 0
    amplitudes: np.ndarray   # positive, summing to 1

    @classmethod
    def for_mode(cls, mode: Mode, kind: str = "zvd") -> "Shaper":
        if kind not in SHAPERS:
            raise ValueError(f"shaper must be one of {SHAPERS}, got {kind!r}")
        K = math.exp(-mode.damping * math.pi / math.sqrt(1.0 - mode.damping ** 2))
        half = 0.5 * mode.damped_period
        if kind == "zv":
            return cls(np.array([0.0, half]), np.array([1.0, K]) / (1.0 + K))
        return cls(np.array([0.0, half, 2.0 * half]), np.array([1.0, 2.0 * K, K * K]) / (1.0 + K) ** 2)

    @property
    def duration(self) -> float:
        """[s] the delay the shaper adds to a move."""
        return float(self.times[-1])

    def taps(self, dt: float) -> np.ndarray:
        """The shaper on a sample clock: weights h[j] of the command j samples back (an impulse
        between two samples split between them in proportion; the weights still sum to 1)."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0 s, got {dt}")
        h = np.zeros(int(math.floor(self.duration / dt)) + 2)
        for t, a in zip(self.times, self.amplitudes):
            j = int(math.floor(t / dt + 1e-9))
            frac = t / dt - j
            if frac < 1e-9:
                h[j] += a
            else:
                h[j] += a * (1.0 - frac)
                h[j + 1] += a * frac
        return np.trim_zeros(h, "b")

    def shape(self, commands: np.ndarray, dt: float, initial: np.ndarray | None = None) -> np.ndarray:
        """(n, r) commands on the sample clock -> (n + len(taps) - 1, r) shaped: row k is
        sum_j h[j] command[k - j], the commands before the first being `initial` (default the
        first) and those after the last the last (the move ends held)."""
        commands = np.atleast_2d(np.asarray(commands, float))
        if not np.all(np.isfinite(commands)):
            raise ValueError("commands must be finite")
        h = self.taps(dt)
        first = commands[0] if initial is None else np.asarray(initial, float)
        extra = len(h) - 1
        padded = np.vstack([np.repeat(first[None], extra, axis=0), commands,
                            np.repeat(commands[-1:], extra, axis=0)])
        out = np.zeros((len(commands) + extra, commands.shape[1]))
        for j, weight in enumerate(h):
            out += weight * padded[extra - j: extra - j + len(out)]
        return out


def residual_vibration_ratio(shaper: Shaper, mode: Mode) -> float:
    """What the shaper leaves of an unshaped step's vibration at `mode` (closed form, continuous
    impulses): exp(-zeta w t_n) |sum_i A_i exp(zeta w t_i + j w_d t_i)|."""
    w = 2.0 * math.pi * mode.frequency
    wd = w * math.sqrt(1.0 - mode.damping ** 2)
    terms = shaper.amplitudes * np.exp(mode.damping * w * shaper.times) * np.exp(1j * wd * shaper.times)
    return float(math.exp(-mode.damping * w * shaper.times[-1]) * abs(terms.sum()))


def _extrema(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sub-sample times (in samples) and values of x's alternating local extrema (parabolic fit)."""
    d = np.diff(x)
    turns = np.flatnonzero(np.sign(d[:-1]) * np.sign(d[1:]) < 0) + 1
    times, values = [], []
    for k in turns:
        a, b, c = x[k - 1], x[k], x[k + 1]
        curvature = a - 2 * b + c
        shift = 0.0 if curvature == 0 else 0.5 * (a - c) / curvature
        times.append(k + shift)
        values.append(b - 0.25 * (a - c) * shift)
    return np.array(times), np.array(values)


def on_sample_clock(stamps: np.ndarray, values: np.ndarray, dt: float, max_gap: int = 4) -> np.ndarray:
    """Samples stamped `stamps` [s] (any order; a lost camera frame leaves a hole) on a clock of period
    dt from the first stamp, linearly interpolated across holes of at most `max_gap` samples; the
    series ends before a longer hole. A mode identified from the samples as they came would read a
    lost fifth of them as a period a fifth shorter (the planner's did: 1.6 Hz for the twin's 1.3)."""
    t = np.asarray(stamps, float)
    v = np.asarray(values, float)
    v = v[:, None] if v.ndim == 1 else v
    if t.ndim != 1 or len(t) != len(v):
        raise ValueError("one stamp per sample")
    if not dt > 0:
        raise ValueError("dt must be > 0")
    good = np.isfinite(t) & np.all(np.isfinite(v), axis=1)
    t, v = t[good], v[good]
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    if len(t) == 0:
        return np.zeros((0, v.shape[1]))
    holes = np.flatnonzero(np.diff(t) > (max_gap + 0.5) * dt)
    end = t[holes[0]] if len(holes) else t[-1]
    grid = t[0] + dt * np.arange(int(np.floor((end - t[0]) / dt + 1e-6)) + 1)
    return np.stack([np.interp(grid, t, v[:, axis]) for axis in range(v.shape[1])], axis=1)


def identify_mode(response: np.ndarray, dt: float, start: int = 0, min_swing: float | None = None) -> Mode:
    """The dominant ringing mode of a step response (n,) or (n, m) sampled at dt, from sample `start`
    on (after the move): the axis that swings most; the damped period twice the mean spacing of its
    extrema, zeta from the log decrement of peak-to-peak swings a period apart. Raises ValueError
    when fewer than four extrema swing by more than `min_swing` (default 1 % of the largest)."""
    y = np.asarray(response, float)
    y = y[:, None] if y.ndim == 1 else y
    y = y[start:]
    if len(y) < 8 or not np.all(np.isfinite(y)):
        raise ValueError("need a finite step response of at least 8 samples after the move")
    best = None
    for axis in range(y.shape[1]):
        times, values = _extrema(y[:, axis])
        if len(values) < 2:
            continue
        swings = np.abs(np.diff(values))
        if best is None or swings.max() > best[2].max():
            best = (times, values, swings)
    if best is None:
        raise ValueError("the response does not ring: no extrema")
    times, values, swings = best
    floor = 0.01 * swings.max() if min_swing is None else min_swing
    keep = 0
    while keep < len(swings) and swings[keep] > floor:
        keep += 1
    if keep < 3:
        raise ValueError(f"the response rings for {keep} swings above {floor:.3g}: too few to identify a mode")
    times, swings = times[:keep + 1], swings[:keep]
    damped_period = 2.0 * dt * float(np.mean(np.diff(times)))
    # swing k spans extrema k, k+1; a period later (two extrema on) it is exp(-delta) times smaller
    delta = float(np.mean(np.log(swings[:-2] / swings[2:])))
    zeta = max(0.0, delta) / math.sqrt(4 * math.pi ** 2 + delta ** 2)
    return Mode(frequency=1.0 / (damped_period * math.sqrt(1.0 - zeta ** 2)), damping=zeta)


def model_step_response(model, before: np.ndarray, after: np.ndarray, samples: int = 200,
                        settle: int = 300) -> np.ndarray:
    """(samples, m) a forward NARX model's free run after its input steps from `before` (held for
    `settle` samples first, so its own start washes out) to `after`: the ringing the model
    identified, for `identify_mode`."""
    before, after = np.asarray(before, float), np.asarray(after, float)
    lag = model.spec.max_lag
    u = np.vstack([np.repeat(before[None], lag + settle, axis=0), np.repeat(after[None], samples, axis=0)])
    y0 = np.repeat(np.asarray(model.y_norm.mean, float)[None], lag, axis=0)
    return model.free_run(u, y0)[lag + settle:]


def residual_amplitude(response: np.ndarray, after: int) -> np.ndarray:
    """Half the peak-to-peak swing of each axis from sample `after` on: the vibration left (samples
    with no measurement, NaN, left out; NaN where fewer than two remain)."""
    tail = np.asarray(response, float)[after:]
    tail = tail[:, None] if tail.ndim == 1 else tail
    tail = tail[np.all(np.isfinite(tail), axis=1)]
    if len(tail) < 2:
        return np.full(tail.shape[1], np.nan)
    return 0.5 * (tail.max(axis=0) - tail.min(axis=0))


def identification_step(commands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The step a path's mode is identified on: from its first command to the one farthest from it
    (the largest move the path makes, in the region it moves through). Raises ValueError for a path
    whose commands never change (nothing to shape)."""
    commands = np.atleast_2d(np.asarray(commands, float))
    distances = np.linalg.norm(commands - commands[0], axis=1)
    if distances.max() <= 1e-9:
        raise ValueError("the path's commands never change: no move to shape")
    return commands[0].copy(), commands[int(np.argmax(distances))].copy()


def shape_path(points: np.ndarray, commands: np.ndarray, shaper: Shaper, dt: float, low: np.ndarray,
               high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A path's (n, 3) points and (n, r) commands shaped: the commands convolved with the shaper
    (`Shaper.shape`, the move held at its end), the points extended by the last one over the
    shaper's length. A shaped command is a weighted mean of the path's (positive weights summing to
    1), so within [low, high] when they are; clipped to it against rounding."""
    shaped = np.clip(shaper.shape(commands, dt), low, high)
    points = np.asarray(points, float)
    extended = np.vstack([points, np.repeat(points[-1:], len(shaped) - len(points), axis=0)])
    return extended, shaped
