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
mode itself comes from a step response (`identify_mode`: one damped sinusoid on an offset, a drift
and a non-oscillating settle, fitted by least squares to every sample of the ringing, so the final
value need not be known), measured or the forward model's free run.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
# at import, not in the call: the planner identifies a mode in a worker beside its command stream, and
# a first import there held the interpreter for 70-80 ms (a command gap of 2.5 samples)
from scipy.optimize import least_squares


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


RINGING_F = 20.0   # F statistic a mode must reach (white noise around a first-order settle: 2.6-6.0)


def _settle_basis(t: np.ndarray, settle: float) -> np.ndarray:
    """Columns 1, t, exp(-settle t): an offset, a slow drift (creep) and the move's own non-oscillating
    settle [1/s], linear in all but `settle`."""
    return np.stack([np.ones_like(t), t, np.exp(-settle * t)], axis=1)


def _ringing_basis(t: np.ndarray, settle: float, decay: float, damped: float) -> np.ndarray:
    """_settle_basis and one damped mode of any amplitude and phase: exp(-decay t) cos(damped t),
    exp(-decay t) sin(damped t) [1/s]."""
    envelope = np.exp(-decay * t)
    return np.hstack([_settle_basis(t, settle), np.stack([envelope * np.cos(damped * t),
                                                          envelope * np.sin(damped * t)], axis=1)])


def _projection_residual(y: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """What a least-squares fit of every column of y on `basis` leaves (variable projection: the linear
    parameters eliminated, Golub & Pereyra 1973)."""
    q, _ = np.linalg.qr(basis)
    return y - q @ (q.T @ y)


def _ring_start(y: np.ndarray) -> int:
    """The first extremum, on the axis that moves most, after the record's fastest sample: where the move
    has ended and the ringing begins. The move itself is no damped sinusoid (a forward model's step: 45 mm
    in 3 samples, then +-2 mm of ringing at 4.4 Hz; fitted with it, the mode read 5.0 Hz, zeta 0.3); 0
    when the move has not turned within the record's first quarter."""
    quarter = len(y) // 4
    if quarter < 3:
        return 0
    # on a 3-sample average, within the record's first quarter: noise (a camera's) neither makes a
    # fastest sample late in a ring-down nor a turn a sample after it
    smooth = np.convolve(np.diff(y[:, int(np.argmax(np.ptp(y, axis=0)))]), np.ones(3) / 3, mode="valid")
    fastest = int(np.argmax(np.abs(smooth[:quarter])))
    turned = np.flatnonzero(np.sign(smooth[fastest:quarter]) != np.sign(smooth[fastest]))
    return fastest + int(turned[0]) + 1 if len(turned) else 0


def identify_mode(response: np.ndarray, dt: float, start: int = 0, min_swing: float | None = None) -> Mode:
    """The dominant ringing mode of a step response (n,) or (n, m) sampled at dt, from sample `start`
    on, its ringing from the first extremum after the move (_ring_start): one damped sinusoid common
    to all axes on a non-oscillating settle (each axis its own amplitudes, phase, offset and drift)
    fitted by least squares, the rates by variable projection from the periodogram's peak (1.5
    periods in the record up to 0.45 of the sample rate). A fit to every sample, not to the extrema:
    a ring-down seen through cameras (0.1 mm of noise on a 10 mm swing) put spurious extrema between
    the true ones, and their spacing read a 1.35 Hz mode as 1.4-2.2 Hz (4-9 Hz at 0.3 mm).

    Raises ValueError when the response does not ring: the mode's first swing (peak to peak, on the
    axis that swings most) within 4 times the fit's residual RMS or below `min_swing`, fewer than
    three swings (half periods) before it decays to `min_swing` (default 1 % of the first), or a fit
    not significantly better than a non-oscillating one (an F statistic below RINGING_F)."""
    y = np.asarray(response, float)
    y = y[:, None] if y.ndim == 1 else y
    y = y[start:]
    if len(y) < 8 or not np.all(np.isfinite(y)):
        raise ValueError("need a finite step response of at least 8 samples after the move")
    if not dt > 0:
        raise ValueError("dt must be > 0")
    y = y[_ring_start(y):]
    t = dt * np.arange(len(y))
    duration = t[-1]
    total = float(np.sum((y - y.mean(axis=0)) ** 2))
    if math.sqrt(total / y.size) <= 1e-9 * float(np.max(np.abs(y))):
        raise ValueError("the response does not ring: it is constant (to rounding)")

    def cost(basis: np.ndarray) -> float:
        return float(np.sum(_projection_residual(y, basis) ** 2))

    # the non-oscillating fit (offset, drift and the move's settle) to compare with
    settles = np.geomspace(0.05, 50.0, 16) / max(duration, dt)
    settle = float(min(settles, key=lambda rate: cost(_settle_basis(t, rate))))
    settle = float(least_squares(lambda q: _projection_residual(y, _settle_basis(t, q[0])).ravel(), x0=[settle],
                                 bounds=([0.0], [100.0 / dt]), x_scale=[max(settle, 1.0)], max_nfev=30).x[0])
    still = cost(_settle_basis(t, settle))
    lowest, highest = 2 * math.pi * 1.5 / duration, 2 * math.pi * 0.45 / dt
    if lowest >= highest:
        raise ValueError("the response is too short to hold 1.5 periods of any mode below 0.45 of the sample rate")
    # the start: the damped frequency at the peak of the periodogram of what the settle leaves (all axes,
    # padded 8-fold), the decay the best of a few dampings there; then all three rates refined (a few dozen
    # fits in all: this runs beside a command stream that shares the interpreter)
    left = _projection_residual(y, _settle_basis(t, settle))
    padded = 8 * len(y)
    power = np.sum(np.abs(np.fft.rfft(left, n=padded, axis=0)) ** 2, axis=1)
    omegas = 2 * math.pi * np.fft.rfftfreq(padded, dt)
    inside = (omegas >= lowest) & (omegas <= highest)
    if not np.any(inside):
        raise ValueError("the response does not ring: no frequency to fit between 1.5 periods and 0.45 of the "
                         "sample rate")
    peak = float(omegas[inside][np.argmax(power[inside])])
    starts = [z * peak / math.sqrt(1 - z * z) for z in (0.0, 0.03, 0.07, 0.15, 0.3)]
    start_decay = min(starts, key=lambda decay: cost(_ringing_basis(t, settle, decay, peak)))
    fit = least_squares(lambda q: _projection_residual(y, _ringing_basis(t, *q)).ravel(),
                        x0=[settle, start_decay, peak],
                        bounds=([0.0, 0.0, 0.5 * lowest], [100.0 / dt, 10.0 * highest, 1.1 * highest]),
                        x_scale=[max(settle, 1.0), max(peak, 1.0), peak], max_nfev=90)
    settle, decay, damped = (float(v) for v in fit.x)
    basis = _ringing_basis(t, settle, decay, damped)
    residual = cost(basis)
    # the mode's share of the fit by an F statistic: what it explains beyond the non-oscillating fit per
    # parameter it adds (two amplitudes per axis, the decay and the frequency), against the residual's variance
    added, dof = 2 * y.shape[1] + 2, y.size - 5 * y.shape[1] - 3
    explained = (still - residual) / added / max(residual / max(dof, 1), 1e-300)
    if still <= 1e-12 * total or explained < RINGING_F:
        raise ValueError("the response does not ring: a non-oscillating fit leaves nearly as little "
                         f"({still:.3g} against {residual:.3g}, F = {explained:.3g} < {RINGING_F:g})")
    coefficients, *_ = np.linalg.lstsq(basis, y, rcond=None)
    swing = 2.0 * float(np.max(np.hypot(coefficients[3], coefficients[4])))   # [response unit] first peak to peak
    rms = math.sqrt(residual / y.size)
    if swing <= 4.0 * rms:   # the residual is noise or the fit's misfit: a swing within it is no mode
        raise ValueError(f"the response does not ring: its first swing {swing:.3g} is within 4 times the fit's "
                         f"residual RMS {rms:.3g}")
    floor = 0.01 * swing if min_swing is None else min_swing
    if swing <= floor:
        raise ValueError(f"the response does not ring: its first swing {swing:.3g} is below {floor:.3g}")
    # half periods before the swing has decayed to the floor
    swings = math.inf if decay == 0 else damped * math.log(swing / floor) / (math.pi * decay)
    if min(swings, duration * damped / math.pi) < 3:
        raise ValueError(f"the response rings for {min(swings, duration * damped / math.pi):.1f} swings above "
                         f"{floor:.3g}: too few to identify a mode")
    natural = math.hypot(decay, damped)
    return Mode(frequency=natural / (2 * math.pi), damping=decay / natural)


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
