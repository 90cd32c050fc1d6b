"""Iterative learning control over repeated runs of one path (no ROS, no clock).

The arm repeats paths, and the forward model's error along a path is mostly the same from run to run
(its bias on the path, the arm's lag and ringing, the servos' dead band), so it can be learned: after
run j, each point's task-space correction c moves against the error measured `lead` samples later

    c_{j+1}(k) = Q[ c_j(k) - gain * (X_meas_j(k + lead) - X_planned(k + lead)) ]

(Arimoto's P-type update with a lead; Bristow, Tharayil & Alleyne, IEEE CSM 2006), and run j + 1
sends T(k) = T_ref(k) + J_k^+ c_{j+1}(k) (damped least squares through the forward model's Jacobian
at the reference, over the inputs a correction does not push past a limit). The lead is the arm's lag behind its commands, in samples:
a correction has to be sent that much before the error it removes. Q is a zero-phase moving average
along the path: it keeps the learning to the frequencies the arm follows (a high-frequency error
learned with the wrong phase grows from run to run, the classic ILC divergence) and makes the update
robust to measurement noise. For a linear plant P and a model M the error contracts by
|1 - gain P M^-1 z^lead| per run where Q passes, so 0 < gain <= 1 with the lead about right converges;
a lead off by a sample or two slows the learning of the fast part, which Q then leaves alone.

A lightly damped arm (the twin: 1.3 Hz, zeta 0.05) rings through every run at its mode, where P is
ten times the quasi-static model and a quarter period late: learned as it is, that error grows from
run to run, and filtered out (Q below the mode) it stays. With the mode known (measured on the arm:
the ring-down after a run, contarm_planner.shaping.identify_mode), the update is the lifted,
norm-optimal one (Amann, Owens & Rogers 1996): H, the lower-triangular Toeplitz matrix of the mode's
sampled impulse response (unit gain, after `delay` samples more), stands for the arm's dynamics along
the run, and each run moves the corrections by

    dc = -(H^T W H + mu I)^-1 H^T W e_j,      c_{j+1} = Q[c_j + gain dc]

(W: the measured points of the path; the run-up's rows are free, so the learning starts the motion
there, as early and as smoothly as the mode needs; mu a fraction of the largest diagonal of
H^T W H, `regularisation`). The delay is the one that best explains the first
run (the planned points through H against what was measured).

Unlike a correction within the run (contarm_planner.tracking.ClosedLoopCorrector), which only sees
an error one sample after it happened and chases it with the arm's lag, the update uses the whole
previous run, non-causally: latency in the measurements (a camera's frames) shifts nothing it needs.
"""
from __future__ import annotations

import time

import numpy as np
from scipy.optimize import lsq_linear

from contarm_planner.tracking import LOAD_COMPENSATED, LOAD_DETECTED, LOAD_REMOVED


def estimate_lead(points: np.ndarray, measured: np.ndarray, max_lead: int = 10) -> int:
    """The arm's lag behind the planned points in samples: the shift s (0..max_lead) that best
    correlates the measured motion, X_meas(k + s + 1) - X_meas(k + s), with the planned one,
    X(k + 1) - X(k) (steps, not positions: a model's offset or gain error does not shift it)."""
    points, measured = np.asarray(points, float), np.asarray(measured, float)
    planned_steps, measured_steps = np.diff(points, axis=0), np.diff(measured, axis=0)
    best, best_score = 0, -np.inf
    for shift in range(0, min(int(max_lead), len(planned_steps) - 2) + 1):
        ahead = measured_steps[shift:]
        behind = planned_steps[:len(planned_steps) - shift]
        seen = np.all(np.isfinite(ahead), axis=1)
        if np.sum(seen) < 2:
            continue
        score = float(np.sum(ahead[seen] * behind[seen])) / np.sum(seen)
        if score > best_score:
            best, best_score = shift, score
    return best


def mode_impulse_response(n: int, dt: float, frequency: float, damping: float, delay: int = 0) -> np.ndarray:
    """(n,) h(m): the position m + 1 samples after a unit step's first sample, less the one before, of
    a unit-gain second-order mode held between samples (ZOH), `delay` samples later. sum(h) -> 1."""
    w = 2 * np.pi * float(frequency)
    z = float(damping)
    wd = w * np.sqrt(1 - z ** 2)
    t = (np.arange(n) + 1) * dt
    step = 1 - np.exp(-z * w * t) * (np.cos(wd * t) + z * w / wd * np.sin(wd * t))
    h = np.diff(np.concatenate([[0.0], step]))
    return np.concatenate([np.zeros(delay), h])[:n]


def lower_toeplitz(h: np.ndarray) -> np.ndarray:
    """(n, n) the response of row i to a unit input change at row j <= i, h(i - j), for the impulse
    response h (n,) (lower-triangular Toeplitz)."""
    h = np.asarray(h, float)
    n = len(h)
    # row i of the windows of [0 (n - 1), h] reversed: padded[n - 1 + i - j] = h(i - j), 0 for j > i (a view
    # copied: a tenth of the time of indexing, which the load watch's fit paid for each of its 47 modes)
    padded = np.concatenate([np.zeros(max(n - 1, 0)), h])
    return np.ascontiguousarray(np.lib.stride_tricks.sliding_window_view(padded, n)[:, ::-1])


def lifted_response(n: int, dt: float, frequency: float, damping: float, delay: int = 0) -> np.ndarray:
    """(n, n) H: response row i to a unit input change at row j <= i (lower-triangular Toeplitz)."""
    return lower_toeplitz(mode_impulse_response(n, dt, frequency, damping, delay))


def estimate_delay(points: np.ndarray, measured: np.ndarray, dt: float, frequency: float, damping: float,
                   judged: np.ndarray, max_delay: int = 6) -> int:
    """The samples d (0..max_delay) by which the mode's response to the planned points, started at rest
    at the first, best matches what a run measured (offsets removed) on the judged rows."""
    points, measured = np.asarray(points, float), np.asarray(measured, float)
    use = judged & np.all(np.isfinite(measured), axis=1)
    best, best_error = 0, np.inf
    for d in range(max_delay + 1):
        H = lifted_response(len(points), dt, frequency, damping, d)
        response = points[0] + H @ (points - points[0])
        residual = (measured - response)[use]
        error = float(np.sum((residual - residual.mean(axis=0)) ** 2))
        if error < best_error:
            best, best_error = d, error
    return best


def smoothing_half_width(bandwidth: float, dt: float) -> int:
    """Half width of the zero-phase moving average whose -3 dB frequency is `bandwidth` [Hz] at sample
    time dt [s]: a window of W samples passes |sin(pi f W dt) / (W sin(pi f dt))|, 0.707 at
    f ~ 0.443 / (W dt). 0 for bandwidth 0 (no filter) or above what the window's 1 sample resolves."""
    if bandwidth <= 0:
        return 0
    width = 0.443 / (float(bandwidth) * float(dt))
    return max(0, int(round((width - 1) / 2)))


def zero_phase_average(values: np.ndarray, half_width: int) -> np.ndarray:
    """Centred moving average of (n, d) rows over 2 half_width + 1 points (no phase shift), the ends
    averaged over the points there are."""
    values = np.asarray(values, float)
    if half_width <= 0 or len(values) < 2:
        return values.copy()
    n = len(values)
    sums = np.vstack([np.zeros((1, values.shape[1])), np.cumsum(values, axis=0)])
    low = np.clip(np.arange(n) - half_width, 0, n)
    high = np.clip(np.arange(n) + half_width + 1, 0, n)
    return (sums[high] - sums[low]) / (high - low)[:, None]


class IterativeLearning:
    """Task-space corrections of one path learned over repeated runs (module doc).

    Parameters
    ----------
    points : (n, 3) array
        The planned tip positions [m].
    references : (n, r) array
        The planned inputs (tendon tensions [N]) of run 0.
    jacobians : (n, 3, r) array
        dX/dT of the forward model at the references [m/N].
    low, high : (r,) arrays
        Input limits [N]; every command lies within them.
    gain : float
        Learning gain in (0, 1.5]: the fraction of an error corrected per run.
    lead : int or None
        The arm's lag in samples (>= 0); None: estimated from the first run (estimate_lead).
    smoothing : int
        Half width of the Q filter [points] (0: none).
    damping : float
        Damped least squares' lambda relative to |J|^2 (as ClosedLoopCorrector).
    max_offset : float
        Largest correction per point [m]: a wild measurement is never chased far.
    mode : (frequency [Hz], damping ratio) or None
        The arm's first mode: errors are learned through its inverse (module doc); needs `dt`.
    dt : float
        Sample time [s] (with `mode`).
    regularisation : float
        mu of the lifted update relative to the largest diagonal of H^T W H: the mode's response is
        small above it (|H| ~ (f0 / f)^2), so its inverse would chase fast errors with corrections the
        arm (its servos' dead band, friction) does not follow as H says; measured on the twin, 1e-3
        let such corrections grow from run to run, 0.05-0.5 held.
    lead_in : int
        The first `lead_in` rows are the run-up before the path (the planned first point and its
        command, repeated): their commands are learned, their errors are not learned from. A path
        that starts moving cannot be met from rest at its first point: the arm lags; with a run-up
        the learning starts the motion early enough (the caller judges the path's rows only).
    """

    def __init__(self, points, references, jacobians, low, high, gain: float = 0.8, lead: int | None = None,
                 smoothing: int = 2, damping: float = 1e-2, max_offset: float = 0.03, lead_in: int = 0,
                 mode: tuple[float, float] | None = None, dt: float | None = None,
                 regularisation: float = 0.2) -> None:
        self.points = np.asarray(points, float)
        self.references = np.asarray(references, float)
        self.jacobians = np.asarray(jacobians, float)
        n, r = self.references.shape
        if self.points.shape != (n, 3) or self.jacobians.shape != (n, 3, r):
            raise ValueError(f"points (n, 3) and jacobians (n, 3, r) for {n} references of {r} inputs, got "
                             f"{self.points.shape} and {self.jacobians.shape}")
        if not 0 < gain <= 1.5:
            raise ValueError(f"gain must be in (0, 1.5], got {gain}")
        if lead is not None and not 0 <= int(lead) < n:
            raise ValueError(f"lead must be within [0, {n - 1}] samples, got {lead}")
        if smoothing < 0 or not (np.isfinite(max_offset) and max_offset > 0):
            raise ValueError("smoothing must be >= 0 points and max_offset > 0 m")
        if not 0 <= int(lead_in) < n - 1:
            raise ValueError(f"lead_in must be within [0, {n - 2}] rows, got {lead_in}")
        self.lead_in = int(lead_in)
        if not (np.isfinite(regularisation) and regularisation > 0):
            raise ValueError(f"regularisation must be > 0, got {regularisation}")
        self.regularisation = float(regularisation)
        self.mode, self.dt = None, dt
        self.delay: int | None = None       # with a mode: the samples more H is delayed by (estimated)
        if mode is not None:
            self.set_mode(*mode)
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.gain, self.lead, self.smoothing = float(gain), None if lead is None else int(lead), int(smoothing)
        self.damping, self.max_offset = float(damping), float(max_offset)
        self.offsets = np.zeros((n, 3))     # task-space correction per point [m]
        self.runs = 0                       # runs learned from
        self._measured_last: np.ndarray | None = None    # the last run learned from, and its corrections
        self._offsets_sent = np.zeros((n, 3))

    def set_mode(self, frequency: float, damping: float) -> None:
        """Learn through the inverse of this mode from the next update on (module doc)."""
        if self.dt is None or not self.dt > 0:
            raise ValueError("a mode needs the sample time dt > 0")
        if not (np.isfinite(frequency) and frequency > 0 and np.isfinite(damping) and 0 <= damping < 1):
            raise ValueError(f"mode needs frequency > 0 Hz and damping in [0, 1), got {frequency}, {damping}")
        self.mode = (float(frequency), float(damping))

    def commands(self) -> np.ndarray:
        """(n, r) inputs of the next run: T_ref + du per point, du the damped least-squares input for the
        correction c (J du = c) among the inputs not held at a limit (module doc), within the limits."""
        base = np.clip(self.references, self.low, self.high)
        return np.clip(base + self._inputs_for(self.offsets), self.low, self.high)

    def _inputs_for(self, offsets: np.ndarray) -> np.ndarray:
        """du per point (from the references within the limits) for task-space corrections (n, 3)
        (`_row_inputs` row by row)."""
        return np.array([self._row_inputs(k, c) for k, c in enumerate(offsets)]).reshape(self.references.shape)

    def _row_inputs(self, k: int, correction: np.ndarray) -> np.ndarray:
        """du of row k for the task-space correction (3,): damped least squares over the inputs that are
        free; an input the correction would push past a limit is held there (its column dropped) and
        the rest solved again (an active set, at most r passes). The least-tension references sit at
        the lower limit on each section's slackest tendon: a correction spread onto it would be
        clipped away, and the arm would get less of it than the learning assumed."""
        J, c = self.jacobians[k], np.asarray(correction, float)
        ref = np.clip(self.references[k], self.low, self.high)
        free = np.ones(len(ref), bool)
        du = np.zeros(len(ref))
        for _ in range(len(ref)):
            Jf = J[:, free]
            lam = self.damping * float(np.trace(Jf @ Jf.T)) + 1e-18
            du = np.zeros(len(ref))
            du[free] = Jf.T @ np.linalg.solve(Jf @ Jf.T + lam * np.eye(3), c)
            past = free & ((ref + du < self.low - 1e-12) | (ref + du > self.high + 1e-12))
            if not np.any(past):
                break
            free &= ~past
            if not np.any(free):
                du = np.zeros(len(ref))
                break
        return np.clip(ref + du, self.low, self.high) - ref

    def command_at(self, k: int, extra: np.ndarray) -> np.ndarray:
        """(r,) row k's inputs for its learned correction plus `extra` (3,) [m] (a load's compensation
        within the run), within the limits."""
        ref = np.clip(self.references[k], self.low, self.high)
        return np.clip(ref + self._row_inputs(k, self.offsets[k] + np.asarray(extra, float)), self.low, self.high)

    def command_within_rate(self, k: int, extra: np.ndarray, extra_before: np.ndarray, previous: np.ndarray,
                            rate: float, iterations: int = 20, allocate: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(command (r,), extra delivered (3,) [m]): row k's inputs for `extra` as command_at, with `extra`
        taken only as far from `extra_before` (the one delivered with the row before) as keeps every input
        within `rate` [input unit a sample] of `previous` (the inputs sent with the row before): the
        largest fraction s in [0, 1] of the way, by bisection (command_at is continuous in the extra). An
        arm whose actuators slew at a limited speed (the AX-12: Actuation.tension_rate) delivers only
        that much of a larger step within the sample; a model of the arm that assumes the whole step
        would take the shortfall for a change of the load. Where the path's own change already exceeds
        the rate, s = 0 (the extra before)."""
        extra, before = np.asarray(extra, float), np.asarray(extra_before, float)
        previous = np.asarray(previous, float)
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be > 0, got {rate}")

        def within(s: float) -> tuple[bool, np.ndarray]:
            command = self.command_at(k, before + s * (extra - before))
            return bool(np.max(np.abs(command - previous)) <= rate * (1 + 1e-9)), command

        ok, command = within(1.0)
        if ok:
            return command, extra.copy()
        if allocate:
            return self._allocated_within_rate(k, command, extra, previous, rate)
        low, high = 0.0, 1.0
        for _ in range(iterations):
            middle = 0.5 * (low + high)
            if within(middle)[0]:
                low = middle
            else:
                high = middle
        delivered = before + low * (extra - before)
        return self.command_at(k, delivered), delivered

    def _allocated_within_rate(self, k: int, wanted: np.ndarray, extra: np.ndarray, previous: np.ndarray,
                               rate: float) -> tuple[np.ndarray, np.ndarray]:
        """The inputs within `rate` of `previous` and within the limits whose move through row k's Jacobian
        comes nearest the wanted command's, |J (u - wanted)|^2 + lam |u - wanted|^2 (lam the damped least
        squares' own): every input at its own rate where that helps, where scaling the whole step along one
        direction stops at the first input to reach its rate. Returns (u, extra delivered = extra + J (u -
        wanted))."""
        J = self.jacobians[k]
        lam = self.damping * float(np.trace(J @ J.T)) / J.shape[1] + 1e-18
        lower = np.maximum(self.low, previous - rate)
        upper = np.minimum(self.high, previous + rate)
        lower, upper = np.minimum(lower, upper), np.maximum(lower, upper)
        A = np.vstack([J, np.sqrt(lam) * np.eye(J.shape[1])])
        b = np.concatenate([J @ wanted, np.sqrt(lam) * wanted])
        u = lsq_linear(A, b, bounds=(lower, upper), method="bvls").x
        u = np.clip(u, lower, upper)
        return u, extra + J @ (u - wanted)

    def step_response(self) -> np.ndarray:
        """(n,) s(m): the tip's move m samples after a unit task-space correction is sent from a row on
        (the measurement of that row is m = 0): the mode's sampled step response after its delay, or a
        unit step after the lead without a mode (the learning's own model of the arm)."""
        n = len(self.points)
        if self.mode is not None:
            return np.cumsum(mode_impulse_response(n, self.dt, *self.mode, self.delay or 0))
        return (np.arange(n) >= (self.lead or 0)).astype(float)

    def expected_change(self) -> np.ndarray:
        """(n, 3) how far the next run should move the tip from where the last run learned from took it
        [m]: the response (step_response) to the change of the corrections since (zero before any update)."""
        return lower_toeplitz(np.diff(np.concatenate([[0.0], self.step_response()]))) @ (
            self.offsets - self._offsets_sent)

    def expected_positions(self) -> np.ndarray:
        """(n, 3) where the next run should take the tip: the last run's measured positions moved by
        expected_change(). NaN where that run had no measurement; before any update, all NaN."""
        if self._measured_last is None:
            return np.full(self.points.shape, np.nan)
        return self._measured_last + self.expected_change()

    def update(self, measured) -> None:
        """Learn from one run's measured tip positions (n, 3) [m], NaN where a point had none (no
        learning from it: its neighbours' errors, through Q, stand in)."""
        measured = np.asarray(measured, float)
        if measured.shape != self.points.shape:
            raise ValueError(f"measured needs shape {self.points.shape}, got {measured.shape}")
        if self.lead is None:
            self.lead = estimate_lead(self.points[self.lead_in:], measured[self.lead_in:])
        judged = np.arange(len(measured)) >= self.lead_in
        if self.mode is not None and self.delay is None:
            self.delay = estimate_delay(self.points, measured, self.dt, *self.mode, judged)
        error = measured - self.points
        seen = np.all(np.isfinite(error), axis=1)
        seen[:self.lead_in] = False          # the run-up's errors are not what counts
        if not np.any(seen):
            raise ValueError("no point of the run was measured")
        self._measured_last, self._offsets_sent = measured.copy(), self.offsets.copy()
        # the error lead samples after each point (the last points: the run's last error); without a
        # run-up the first point's own: a run starts settled at its first command
        ahead = np.minimum(np.arange(len(error)) + self.lead, len(error) - 1)
        if self.lead_in == 0:
            ahead[0] = 0
        shifted, weight = np.where(seen[:, None], error, 0.0)[ahead], seen[ahead].astype(float)[:, None]
        if self.mode is not None:
            self._update_lifted(error, seen)
            return
        # Q on the measured errors only: a gap is filled by the average of the errors around it
        smooth = zero_phase_average(shifted, self.smoothing)
        cover = zero_phase_average(weight, self.smoothing)
        learned = np.divide(smooth, cover, out=np.zeros_like(smooth), where=cover > 0)
        offsets = zero_phase_average(self.offsets, self.smoothing) - self.gain * learned
        self._keep(offsets)

    def _update_lifted(self, error: np.ndarray, seen: np.ndarray) -> None:
        """The norm-optimal update through the mode's lifted response (module doc)."""
        n = len(error)
        H = lifted_response(n, self.dt, *self.mode, self.delay)
        W = seen.astype(float)
        HtW = H.T * W[None, :]
        A = HtW @ H
        mu = self.regularisation * float(np.max(np.diag(A))) + 1e-12
        step = -np.linalg.solve(A + mu * np.eye(n), HtW @ np.where(seen[:, None], error, 0.0))
        self._keep(zero_phase_average(self.offsets + self.gain * step, self.smoothing))

    def _keep(self, offsets: np.ndarray) -> None:
        """The new corrections, each at most max_offset long."""
        norms = np.linalg.norm(offsets, axis=1, keepdims=True)
        offsets = np.where(norms > self.max_offset, offsets * self.max_offset / np.maximum(norms, 1e-300), offsets)
        self.offsets = offsets
        self.runs += 1


def load_residual_bound(frequency: float, damping: float, delay: int, dt: float, detected_after: int,
                        regularisation: float, judged_from: int = 5, rows: int = 120) -> tuple[float, float]:
    """What the best compensation of a step load can leave, on an arm that is one mode (the lifted model of
    LoadOnRepeatedRun, known exactly: the load's size and the loaded mode): a unit step from row 0 through the
    mode at once (row 0 shows its first sample of motion), detected on row `detected_after`, corrections
    from row `detected_after` + 1 on through it `delay` samples late, chosen with
    the whole future known to minimise |a + H c|^2 + mu' |c - c_static|^2 (mu' = `regularisation` times
    max diag H^T H, as LoadOnRepeatedRun). Returns (the largest |error| from `judged_from` rows after the
    detection on, the largest |correction|), both in units of the load's static displacement. With
    regularisation -> inf (the static step alone) on an undamped mode the error rings at 2 sin(pi f n dt),
    n = detected_after + 1 + delay: what a correction sent that late leaves of the load's own swing."""
    if not (frequency > 0 and 0 <= damping < 1 and delay >= 0 and dt > 0 and detected_after >= 0
            and regularisation >= 0 and rows > detected_after + judged_from + 1):
        raise ValueError("load_residual_bound: frequency > 0, 0 <= damping < 1, delay and detected_after >= 0, "
                         "dt > 0, regularisation >= 0 and enough rows")
    load = np.cumsum(mode_impulse_response(rows, dt, frequency, damping, 0))
    H = lifted_response(rows, dt, frequency, damping, int(delay))
    free = np.arange(detected_after + 1, rows)
    Hf = H[np.ix_(free, free)]
    A = Hf.T @ Hf
    mu = regularisation * float(np.max(np.diag(A)))
    if np.isinf(mu):
        c = -np.ones(len(free))
    else:
        c = np.linalg.solve(A + mu * np.eye(len(free)) + 1e-12 * np.eye(len(free)),
                            -Hf.T @ load[free] - mu * np.ones(len(free)))
    corrections = np.zeros(rows)
    corrections[free] = c
    error = load + H @ corrections
    return float(np.max(np.abs(error[detected_after + judged_from:]))), float(np.max(np.abs(c)))


CARRIED = -1    # the onset of a load carried over from the run before (LoadOnRepeatedRun)
# the loaded mode's frequency as a fraction of the free arm's, fitted among these (LoadOnRepeatedRun):
# a carried mass lowers it (the same stiffness, more mass: f sqrt(m / (m + m_load))); on the twin 10 g
# takes the 1.31 Hz mode to 0.94 Hz (0.72)
LOADED_FREQUENCY_FRACTIONS = tuple(np.round(np.arange(0.5, 1.0001, 0.05), 2))
LOADED_MODE_MIN_ROWS = 4    # rows since a load's onset before its mode is told from the free arm's
PENDULUM_MIN_RADIUS = 0.02  # [m] the least distance of the tip from the arm's axis that tells the loaded gain
# a tip mass m on a hanging cantilever of length L: its weight's tension m g0 adds the geometric stiffness
# m g0 integral(w'^2) / w(L)^2 = 6 m g0 / (5 L) toward the axis over the static deflection shape
# w = x^2 (3L - x) / (2 L^3): a pendulum of 5/6 the arm's length (LoadOnRepeatedRun's pendulum_length)
PENDULUM_LENGTH = 5.0 / 6.0
TIED_GAINS = 36           # the correction gains the tied fit tries, from the lowest to 1 (0.02 apart)
TIED_COARSE = 4           # ... every 4th first, then the ones about the best of those
PLAN_DIVERGED = 4.0         # a load's planned correction over this many times its static one: rung up


def hanging(gravity, base_rotation, within_deg: float = 18.0) -> bool:
    """Whether an arm hangs: its axis from the clamp (`base_rotation` @ e_z) within `within_deg` of gravity
    (m/s^2, contarm_base). A mass at its tip then draws the tip toward the axis and stiffens it
    (LoadOnRepeatedRun's `pendulum`; an upright arm's load would soften it, not modelled). False without
    gravity."""
    gravity = np.asarray(gravity, float).reshape(3)
    size = float(np.linalg.norm(gravity))
    if size == 0:
        return False
    axis = np.asarray(base_rotation, float).reshape(3, 3) @ np.array([0.0, 0.0, 1.0])
    return float(axis @ gravity) / (size * float(np.linalg.norm(axis))) >= np.cos(np.radians(within_deg))


def _least_squares_2_batch(M: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(b, 2) the least-squares solutions of M_i x_i = y_i for M (b, m, 2), y (b, m): the normal equations
    solved in closed form (Cramer) where they are well conditioned (condition number of M^T M under 1e12,
    from its two eigenvalues), else lstsq. The tied fit solves one per onset candidate for each of its
    grid gains at a row (np.linalg.cond and solve took most of its 12 ms at a detection; one at a time,
    the loop over the candidates most of the 2-6 ms left)."""
    a, b, c = (np.einsum("bm,bm->b", M[:, :, i], M[:, :, j]) for i, j in ((0, 0), (0, 1), (1, 1)))
    p, q = np.einsum("bmi,bm->ib", M, y)
    det = a * c - b * b
    half_trace = 0.5 * (a + c)
    spread = np.sqrt(np.maximum(half_trace * half_trace - det, 0.0))
    smallest, largest = half_trace - spread, half_trace + spread
    good = (smallest > 0) & (largest < 1e12 * smallest) & (det > 0)
    out = np.empty((len(M), 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        out[:, 0], out[:, 1] = (c * p - b * q) / det, (a * q - b * p) / det
    for i in np.flatnonzero(~good):
        out[i] = np.linalg.lstsq(M[i], y[i], rcond=None)[0]
    return out


class LoadOnRepeatedRun:
    """A carried load detected and compensated within a run of a learned path (no ROS, no clock).

    On a repeated path the arm's own error is known from the run before (IterativeLearning's
    expected_positions: that run's measured positions moved by the response to what the learning
    changed since), so a load shows as the deviation from it, not from the forward model (on the
    dynamic twin the model is 3-4 % L off; a detector against it fires with no load at all).

    The deviation d(k) = X_meas(k) - X_expected(k) - (H c)(k) (less the response to the compensation c
    sent so far, H the learning's model of the arm: its mode, or its lag) is fitted as load steps
    D_i from rows k_i on, each displacing the tip the same way relative to the azimuth of the point
    the arm is at (a tip mass on an axisymmetric arm, as TargetShift), through the arm's response:

        d(k) = sum_i M_i(k) D_i,    M_i(k) = sum_{j = k_i..k} h(k - j) R(az_j)

    h the impulse response behind IterativeLearning.step_response (a load on the tip rings through
    the same first mode as a correction), R(az) the rotation about the arm's axis. A change is
    detected, from `first_row` on, when the fit's residual exceeds a threshold (_threshold: `allowed_error`,
    the runs' `repeatability`, `uncertainty` times the learning's `expected_change` since the run before
    and half the response to the corrections sent, which its unit-gain model of the arm gets only
    roughly) for `consecutive` samples (a missing sample
    neither counts nor resets; after a first change, the residual's mean over `change_window` samples:
    a mode the fit has slightly wrong leaves a residual that rings about zero, a change of the load
    one that does not); its onset is the one before the first exceedance (within `search` samples, a
    window for a later change) that fits best, chosen again over the next 2 `search` samples. The D_i
    are fitted again at every sample. The correction sent with each next row k: with `cancel_ringing`
    mu = 0 the static one, c(k) = -R(az_k) sum_i D_i; with mu > 0 the first of the corrections over the
    rest of the run that minimise the fitted load's predicted deviation through the arm's response,

        |a + H c|^2 + mu' |c - c_static|^2     (mu' = mu max diag H^T H)

    a the fitted steps' and the sent corrections' response: the arm's ringing is cancelled as well
    as its offset, with corrections up to about twice the offset (mu = 1; 0.1 cancels faster with
    three times as much). A removed load (the sum back under `allowed_error`) takes the correction
    back to zero the same way. With `offset_free` (off by default) a plan starts from the misfit at the
    latest measured row (_latest_misfit).

    The first samples of a change say little of its size: the displacement is held to `reach` times the
    largest deviation seen since (a glitch taken for a load is not answered with many times its size).

    A load the run before ended with (`carried`, its displacement) is on the arm from this run's start:
    fitted as a step settled before it (R(az_k) D), compensated from the first row; a removal shows as
    a change.

    A carried mass lowers the mode (the same stiffness, more mass): h of the free arm fits the loaded
    arm's swing at the wrong frequency, and corrections planned through it leave the ringing at full size
    (on the twin, 10 g: the 1.31 Hz mode to 0.94 Hz; compensated through 1.31 Hz the tip still rang
    +-50 mm a second after the detection). With `mode` (frequency [Hz], damping ratio, delay [samples],
    dt [s]: the step response's own), once the load has `LOADED_MODE_MIN_ROWS` rows, the loaded mode's
    frequency is fitted too, among `loaded_frequencies` times the free arm's (the one whose steps leave
    the least residual), and the steps' response and the corrections' (the arm they act on carries the
    load) are through it; a removed load takes the free arm's back.

    A mass at the tip of a hanging arm (`pendulum`: the planner's `hanging` test) also
    stiffens it: its weight's moment pulls the tip toward the axis by a fraction of its distance from it
    and every tendon's move by the same fraction (the twin, 10 g: the tip 98 -> 53 mm from the axis,
    dX/dT 0.53-0.55 of the free arm's at every pose tried). Its correction gain g = 1 + D_r / r (D_r the
    radial displacement fitted, r the row's expected distance from the axis) scales the response to what
    was sent; without it the corrections' shortfall read as more load (the twin: 74-87 mm fitted for a
    45 mm sag). The deviations the free fit reads are taken at the gain that fit gives (_fit_at_own_gain;
    at the row before's, the pair alternated from row to row and the plan rang up). `deliver` records a
    compensation that went out smaller than asked (the actuators' speed, IterativeLearning.command_within_rate).

    With `pendulum_length` L_e (and `mode`), one load on a hanging arm is fitted as the pendulum it is,
    from its LOADED_MODE_MIN_ROWS-th row to half a period of the free mode (_fit_tied: its gain, its mode
    and its inertia along the path follow from one size; the free fit before and after), and the
    compensation is planned at the correction gain (`plan_at_gain`; at unit gain otherwise).

    What it cannot do: the load is seen only after it has moved the tip (consecutive samples over
    `allowed_error`), and its size only as the fit of the first rows of its swing (d = D s(k), s small and
    the onset uncertain by a row); a correction acts through the arm's mode and no faster than the servos
    turn: a step load rings at the mode whatever follows (on the twin: 10 g moves the tip 45-55 mm and
    rings to 83 mm at 0.94 Hz; a step of the right size sent n samples late leaves about 2 sin(pi f n dt)
    of it ringing). Known exactly, the best plan through the model leaves what load_residual_bound works
    out (on the twin, the mode's delay 0, detected 2 rows after the load's first row: 2.55 % L at mu 1,
    1.14 at 0.1, 0.49 at 0.03, with corrections up to 3.2 times the sag), and the best compensation on the
    twin's own rod within the servos' speed (scripts/load_oracle.py: the load known at the detection, the
    arm at rest at the demo's half-way pose) 0.32 % L, and 0.46 where the compensation cannot tell 7.5, 10
    and 15 g apart for 3 rows (the first rows of a swing say little of the size; it costs little): the 1 %
    L is the twin's to reach (the oracle holds each row's acting tension over the row: a servo at its
    speed limit winds it over the row). In closed loop on the twin's rod through its servos (stepped with
    the rod's sub-steps, as cosserat_node steps them), detected after 3 samples, mu 0.03, from 5 samples
    after the detection (2026-12-25): held at that pose (scripts/load_loop.py) this watch as the planner
    builds it (learned_run_watch) leaves 1.63 % L (1.42 with the load handed to it at the detection; 1.60
    and 0.82 with the servos stepped once a row, which acted half a row early), and on the demo's moving
    circle replayed from a planner record (scripts/load_replay.py) 1.60 / 0.90 / 0.31 (1.60 / 0.98 / 0.31
    before the gain was fitted at its own deviations; 1.27 / 0.76 through the rod's own Jacobians), where
    fitting displacement, mode and gain apart left 3.04 and 2.81 / 0.77. What is left is the first swing,
    before the fit can tell the size, and the forward model's Jacobian errors; a row of measurement latency
    costs 1.3 % L (2.91 at `--latency 1`).
    """

    def __init__(self, expected, points, step_response, allowed_error: float = 0.004, consecutive: int = 3,
                 axis_xy=(0.0, 0.0), search: int = 4, change_window: int | None = None,
                 cancel_ringing: float = 1.0, expected_change=None, uncertainty: float = 1.0,
                 repeatability: float = 0.0, first_row: int = 0, reach: float = 2.0, carried=None,
                 mode: tuple[float, float, int, float] | None = None,
                 loaded_frequencies=LOADED_FREQUENCY_FRACTIONS, correction_gains=(0.3, 1.0),
                 pendulum: bool = False, pendulum_length: float | None = None, gravity: float = 9.81,
                 offset_free: bool = False) -> None:
        self.expected = np.asarray(expected, float)
        self.points = np.asarray(points, float)
        n = len(self.points)
        s = np.asarray(step_response, float)
        if self.expected.shape != (n, 3) or s.shape != (n,):
            raise ValueError(f"expected (n, 3) and step_response (n,) for {n} points, got {self.expected.shape} "
                             f"and {s.shape}")
        if not (np.isfinite(allowed_error) and allowed_error > 0) or consecutive < 1 or search < 0:
            raise ValueError("allowed_error must be > 0 m, consecutive >= 1 and search >= 0 samples")
        self.allowed_error, self.consecutive, self.search = float(allowed_error), int(consecutive), int(search)
        self.change_window = max(1, int(change_window if change_window is not None else consecutive))
        change = np.zeros((n, 3)) if expected_change is None else np.asarray(expected_change, float)
        if change.shape != (n, 3) or not np.all(np.isfinite(change)):
            raise ValueError(f"expected_change needs shape ({n}, 3), finite, got {change.shape}")
        if not (np.isfinite(uncertainty) and uncertainty >= 0):
            raise ValueError(f"uncertainty must be >= 0, got {uncertainty}")
        self.uncertainty = float(uncertainty)
        if not (np.isfinite(repeatability) and repeatability >= 0 and np.isfinite(reach) and reach > 0):
            raise ValueError(f"repeatability must be >= 0 m and reach > 0, got {repeatability}, {reach}")
        self.repeatability, self.reach = float(repeatability), float(reach)
        self._change = np.linalg.norm(change, axis=1)
        self.first_row = int(first_row)
        self._free_h = np.diff(np.concatenate([[0.0], s]))
        self._impulses = {1.0: self._free_h}       # h per fraction of the free arm's frequency
        if mode is not None:
            frequency, damping, delay, dt = mode
            fractions = np.asarray(loaded_frequencies, float)
            if not (np.isfinite(frequency) and frequency > 0 and 0 <= damping < 1 and int(delay) >= 0
                    and np.isfinite(dt) and dt > 0) or fractions.ndim != 1 or \
                    not np.all((fractions > 0) & (fractions <= 1)):
                raise ValueError(f"mode needs (frequency > 0 Hz, 0 <= damping < 1, delay >= 0, dt > 0 s) and "
                                 f"loaded_frequencies fractions in (0, 1], got {mode}, {loaded_frequencies}")
            for fraction in fractions:
                if fraction != 1.0:
                    self._impulses[float(fraction)] = mode_impulse_response(n, dt, frequency * fraction,
                                                                            damping, int(delay))
        # the hanging tip mass as a pendulum on the arm's spring (_refit): its loaded mode and correction gain
        # follow from its radial displacement, so the load is one size to fit, not three
        self.pendulum_length = None if pendulum_length is None else float(pendulum_length)
        self.plan_at_gain = self.pendulum_length is not None
        self._tied_fit = False                   # the steps are the tied fit's (radial part per row)
        self._tied: dict[float, float] = {}      # fraction of the free arm's frequency -> correction gain
        self._inertia: dict[float, float] = {}   # fraction -> the mass's m / (K + a) [s^2] (_fit_tied)
        if self.pendulum_length is not None:
            if mode is None or not (np.isfinite(self.pendulum_length) and self.pendulum_length > 0
                                    and np.isfinite(gravity) and gravity > 0):
                raise ValueError(f"pendulum_length needs a mode, a length > 0 m and gravity > 0 m/s^2, got "
                                 f"{pendulum_length}, {gravity}")
            frequency, damping, delay, dt = mode
            beta = self.pendulum_length * (2 * np.pi * frequency) ** 2 / float(gravity)
            for gain in np.linspace(correction_gains[0], 1.0, TIED_GAINS):
                fraction = float(1.0 / np.sqrt(gain + (1.0 - gain) * beta))
                self._tied[fraction] = float(gain)
                # the mass's inertia: m / (K + a) = (m / (M + m)) / w_l^2, m / M = (1 / g - 1) beta [s^2]
                ratio = (1.0 / gain - 1.0) * beta
                self._inertia[fraction] = ratio / (1.0 + ratio) / (2 * np.pi * frequency * fraction) ** 2
                if fraction not in self._impulses:
                    self._impulses[fraction] = mode_impulse_response(n, dt, frequency * fraction, damping, int(delay))
        self.frequency_fraction = 1.0             # the mode the steps and corrections act through
        self.h, self._H, self._H_fraction = self._free_h, lower_toeplitz(self._free_h), 1.0
        # the arm's response to the compensation relative to the learning's model of it (unit gain through
        # its Jacobians of the free arm): a mass hanging at the tip stiffens the arm (on the twin 10 g about
        # halves dX/dT: 277 -> 149 mm/N), so the corrections move it less than planned (_update_correction_gain)
        self.correction_gain = 1.0
        self.pendulum, self._axis_xy = bool(pendulum), np.asarray(axis_xy, float)
        self.static_only = False                  # the plan rang up: the static correction until the load is removed
        self._held = (np.zeros(3), 1.0)           # (D, g) of that static correction
        self.static_from: int | None = None       # the row it took over
        self._pending: list[tuple[str, str, tuple]] = []   # events raised between rows (compensation)
        # the loaded mode's search (47 fits a row, ~95 % of a row's work: 7-10 ms on the 2-core development
        # machine) left by observe for search_mode, which a clock-paced caller runs after the next command
        # is out: that command goes through the mode chosen at the row before, the one after through this
        # row's (planner_node in clock pace; in one call, as before, without it)
        self.mode_search_beside = False
        self._mode_search_row: tuple | None = None   # (row, its fit's onsets and gain before it)
        self._observed_upto = -1                 # the latest row observed
        self.correction_gains = (float(correction_gains[0]), float(correction_gains[1]))
        if not (0 < self.correction_gains[0] <= 1.0 and self.correction_gains[0] <= self.correction_gains[1]):
            raise ValueError(f"correction_gains must be (low, high) with 0 < low <= 1 and low <= high, got "
                             f"{correction_gains}")
        self._load_gone = False                   # removed: the free arm's mode again
        self.measured_offset = np.full((n, 3), np.nan)   # X_meas - X_expected per row [m]
        d = self.points[:, :2] - np.asarray(axis_xy, float)
        self.azimuth = np.arctan2(d[:, 1], d[:, 0])
        # the path's acceleration per row [m/s^2] (second differences of the planned points; the tied fit's
        # inertia of the mass the arm carries along it)
        self._acceleration = np.zeros((n, 3))
        if n >= 3 and mode is not None:
            self._acceleration[1:-1] = np.diff(self.points, 2, axis=0) / float(mode[3]) ** 2
        # the unloaded tip's distance from the axis per row [m] (where the run is expected; the path where not)
        reach_xy = np.where(np.isfinite(self.expected[:, :2]), self.expected[:, :2], self.points[:, :2])
        self._radius = np.linalg.norm(reach_xy - np.asarray(axis_xy, float), axis=1)
        c, si = np.cos(self.azimuth), np.sin(self.azimuth)
        self._R = np.zeros((n, 3, 3))
        self._R[:, 0, 0], self._R[:, 0, 1], self._R[:, 1, 0], self._R[:, 1, 1], self._R[:, 2, 2] = c, -si, si, c, 1.0
        self.sent = np.zeros((n, 3))             # the compensation sent per row [m]
        self.deviation = np.full((n, 3), np.nan)
        self.onsets: list[int] = []
        self.steps = np.zeros((0, 3))            # D_i, in the frame of the azimuth [m]
        self._candidates: list[int] = []         # the latest change's possible onsets
        self._count, self._first = 0, None
        self._regressors: dict[int, np.ndarray] = {}
        self._choose_until = -1
        self._reported = False                   # a load reported on (detected or carried) and not removed
        if carried is not None and np.linalg.norm(carried) >= self.allowed_error:
            # a load the run before ended with: on the arm at rest before this run, its displacement there
            # from the start (onset CARRIED: no transient), compensated from the first row, refitted as any
            self.onsets, self.steps = [CARRIED], np.asarray(carried, float).reshape(1, 3).copy()
            self._reported = True
        self.cancel_ringing = float(cancel_ringing)
        self.offset_free = bool(offset_free)
        if not (np.isfinite(self.cancel_ringing) and self.cancel_ringing >= 0):
            raise ValueError(f"cancel_ringing must be >= 0, got {cancel_ringing}")

    @property
    def displacement(self) -> np.ndarray:
        """(3,) the load's displacement now, in the frame of the azimuth (sum of the fitted steps) [m]."""
        return self.steps.sum(axis=0) if len(self.steps) else np.zeros(3)

    @property
    def loaded(self) -> bool:
        return bool(np.linalg.norm(self.displacement) >= self.allowed_error)

    def compensation(self, k: int) -> np.ndarray:
        """(3,) the task-space correction to send with row k [m] (recorded as sent). A plan that asks more
        than PLAN_DIVERGED times the static correction a period (`change_window`) after the load's onset,
        while a load is on, has rung up (the twin's 10 g at mu 0.01: swinging to 86 times it; the stable
        plans of four runs asked at most 2.6 times it; within the first period, while the fit is young, a
        plan may ask more): from then on, until the load is removed, the static correction alone, -R D / g
        (g the correction gain), D and g held as they were then, with an event (returned by that row's
        observe)."""
        if self.static_only:     # held as it was when the plan rang up: the fit may be what rang
            displacement, gain = self._held
        else:
            displacement, gain = self._displacement_at(np.array([k]))[0], self.correction_gain
        static = -self._R[k] @ displacement / gain
        if self.onsets and self.cancel_ringing > 0 and not self.static_only:
            planned = self._planned(k)
            settled = k - max(self.onsets[0], 0) >= self.change_window    # past the first swing's plans
            if settled and self.loaded and np.linalg.norm(planned) > PLAN_DIVERGED * np.linalg.norm(static):
                self.static_only, self._held = True, (self.displacement.copy(), self.correction_gain)
                self.static_from = k
                self._pending.append((LOAD_COMPENSATED, f"load compensation at point {k}: the plan asked "
                                      f"{np.linalg.norm(planned) * 1000:.0f} mm, over {PLAN_DIVERGED:g} times the "
                                      f"static correction ({np.linalg.norm(static) * 1000:.0f} mm): the static "
                                      f"correction alone from here", tuple(static)))
            else:
                self.sent[k] = planned
                return planned.copy()
        self.sent[k] = static
        return static.copy()

    def deliver(self, k: int, delivered) -> None:
        """What row k's command carried of its compensation (3,) [m], where less than `compensation`
        asked (IterativeLearning.command_within_rate: the actuators' speed): the deviations and the plans
        count the response to that."""
        delivered = np.asarray(delivered, float).reshape(3)
        if not np.all(np.isfinite(delivered)):
            raise ValueError(f"deliver: row {k}'s compensation must be finite, got {delivered}")
        self.sent[k] = delivered

    def _planned(self, k: int) -> np.ndarray:
        """Row k's correction from the corrections c(k..) that minimise the fitted load's predicted
        deviation over the rest of the run through the arm's response, |a + H c|^2 + mu |c - c_static|^2."""
        n = len(self.sent)
        rows = np.arange(k, n)
        static = -np.einsum("kij,kj->ki", self._R[rows], self._displacement_at(rows))
        sent = self.sent.copy()
        sent[k:] = 0.0
        # what was sent and what is planned act at the correction gain
        gain = self.correction_gain if self.plan_at_gain else 1.0
        static = static / gain
        a = self._model(rows) + self.correction_gain * (self._H[rows] @ sent)
        if self.offset_free and len(self._impulses) > 1 and len(self.onsets) == 1 and self.loaded:
            a = a + self._latest_misfit(k)
        H = gain * self._H[np.ix_(rows, rows)]
        A = H.T @ H
        mu = self.cancel_ringing * float(np.max(np.diag(A))) + 1e-12
        c = np.linalg.solve(A + mu * np.eye(len(rows)), -H.T @ a + mu * static)
        return c[0]

    def _latest_misfit(self, k: int) -> np.ndarray:
        """(3,) the deviation the fit leaves at the latest row before k that has a measurement, since the
        latest change [m] (zero without one): the plan's offset-free prediction carries it over the rest
        of the run as a constant disturbance, as dynamic matrix control does (Cutler & Ramaker 1980; every
        offset-free MPC's output-disturbance estimate), so that a plan starts from where the tip is, not
        from where the fit of the swing so far puts it. Only while one load is on (a later change, a removal
        among them, has a transient of its own) and its mode is fitted (`mode`): through a mode the watch
        does not fit the misfit rings at the difference, and a plan fed it grows (the unit tests' arm,
        carrying a mass that lowers its mode to 0.94 Hz, planned through the free arm's 1.3 Hz: 20 -> 58 mm
        of ringing a second on). On the twin's 10 g (scripts/load_loop.py, held at
        the demo's half-way pose) 1.63 / 0.31 / 0.34 -> 1.36 / 0.37 / 0.35 % L, with the samples 2 rows late
        (--latency 2) 20.6 / 2.8 / 7.5 -> 4.1 / 0.62 / 1.06; on the demo's circle replayed
        (scripts/load_replay.py tests/data/twin_learning_record.npz) 1.60 / 0.98 / 0.31 -> 1.50 / 0.72 / 0.29
        (2026-12-25, the servos stepped with the rod's sub-steps).
        Off by default (`offset_free`), not a planner_node setting: in the demo's twin graph (2026-12-24
        23:32) it rang up once, the plan asking 3198 mm at point 105 (static 294) and the static fallback
        left 15 / 30 / 11 % L, where the harnesses and the replay, whose samples come exactly a row after
        their command, did not: the anchor feeds the latest sample back through a plan regularised for
        the fit (mu 0.03), a high gain through the arm's mode, and in the graph a sample can come a row
        late. Without the single-load and fitted-mode conditions the same graph gave 1.42 / 0.70 / 0.30
        (one run)."""
        first = max(self.onsets[-1], 0) if self.onsets else k
        for j in range(k - 1, first - 1, -1):
            if np.all(np.isfinite(self.deviation[j])):
                return self.deviation[j] - self._model(np.array([j]))[0]
        return np.zeros(3)

    def _regressor(self, onset: int, rows: np.ndarray) -> np.ndarray:
        """(len(rows), 3, 3) M(k) of a unit load step from `onset` on at these rows (0 before it); a
        carried load (onset CARRIED) settled before the run: R(az_k)."""
        if onset == CARRIED:
            return self._R[rows]
        return self._step_regressor(self.frequency_fraction, onset)[rows]

    def _step_regressor(self, fraction: float, onset: int) -> np.ndarray:
        """(n, 3, 3) _regressor's M at every row through the mode at `fraction` (cached)."""
        key = (fraction, onset)
        if key not in self._regressors:
            n = len(self.h)
            M = np.zeros((n, 9))
            M[onset:] = self._toeplitz(fraction)[:n - onset, :n - onset] @ self._R[onset:].reshape(-1, 9)
            self._regressors[key] = M.reshape(n, 3, 3)
        return self._regressors[key]

    def _fit(self, onsets: list[int], upto: int, start: int | None = None):
        """The steps D (m, 3) for these onsets over rows onsets[0]..upto (from `start` where given: the
        rows before an onset count with the step's response 0), and the residual's sum of squares."""
        rows = np.arange(max(onsets[0] if start is None else min(start, onsets[0]), 0), upto + 1)
        rows = rows[np.all(np.isfinite(self.deviation[rows]), axis=1)]
        if len(rows) == 0:
            return np.zeros((len(onsets), 3)), 0.0
        A = np.concatenate([self._regressor(o, rows) for o in onsets], axis=2).reshape(3 * len(rows), -1)
        y = self.deviation[rows].reshape(-1)
        if not np.any(A):
            return np.zeros((len(onsets), 3)), 0.0
        steps, *_ = np.linalg.lstsq(A, y, rcond=None)
        return steps.reshape(len(onsets), 3), float(np.sum((y - A @ steps) ** 2))

    def _use_mode(self, fraction: float, matrix: bool = True) -> None:
        """The steps' and the corrections' response through the mode at `fraction` of the free arm's
        frequency, the deviations recomputed through it (`matrix`: its lifted H too, for the plan)."""
        self.frequency_fraction, self.h = fraction, self._impulses[fraction]
        if matrix and self._H_fraction != fraction:
            self._H, self._H_fraction = self._toeplitz(), fraction
        self.deviation = self.measured_offset - self.correction_gain * (self._toeplitz() @ self.sent)

    def _refit(self, k: int) -> None:
        if not self.onsets:
            return
        # the tied fit for the swing's first half period (of the free arm's mode), where a free fit cannot tell
        # the load's size; the free fit after, which takes up what the pendulum leaves out
        if self._tied and len(self.onsets) == 1 and self.onsets[0] != CARRIED and not self._load_gone \
                and LOADED_MODE_MIN_ROWS <= k - max(self.onsets[0], 0) + 1 <= self.change_window // 2:
            self._fit_tied(k)
            return
        self._tied_fit = False
        if self._mode_search_due(k):
            if self.mode_search_beside:        # search_mode's, after the next command, from where this fit starts
                self._mode_search_row = (k, list(self.onsets), self.correction_gain)
            else:
                self._choose_mode(k)
        self._fit_steps(k)

    def _mode_search_due(self, k: int) -> bool:
        """Whether row k's fit chooses the loaded mode: a load come in this run and on, with the modes to
        choose from and LOADED_MODE_MIN_ROWS rows of it."""
        return (len(self._impulses) > 1 and bool(self.onsets) and self.onsets[0] != CARRIED
                and not self._load_gone and k - max(self.onsets[0], 0) + 1 >= LOADED_MODE_MIN_ROWS)

    def _choose_mode(self, k: int) -> None:
        """The loaded mode: the frequency whose fitted steps leave the least residual over rows ..k."""
        residuals = {}
        for fraction in self._impulses:      # each at the correction gain its own fit gives
            self._use_mode(fraction, matrix=False)
            residuals[fraction] = self._fit_at_own_gain(self.onsets, k)[1]
        self._use_mode(min(residuals, key=residuals.get))

    def search_mode(self) -> bool:
        """The loaded mode's search that observe left (`mode_search_beside`) for its latest row, and that
        row's steps fitted again through the mode it chooses, so that the next compensation goes through
        it: the state is then what observe alone would have left. True when there was one to run (none
        where the row's fit no longer chooses a mode: the tied fit's rows, a load removed since)."""
        pending, self._mode_search_row = self._mode_search_row, None
        if pending is None or self._tied_fit or not self._mode_search_due(pending[0]):
            return False
        k, onsets, gain = pending
        if len(onsets) != len(self.onsets):   # a change detected since: its own row's search is the one due
            return False
        self.onsets[:], self.correction_gain = onsets, gain
        self._choose_mode(k)
        self._fit_steps(k)
        return True

    def _fit_tied(self, k: int) -> None:
        """One load on a hanging arm (`pendulum_length` L_e), fitted as the pendulum it is: a tip mass m adds
        the stiffness a = m g0 / L_e toward the axis to the arm's own K (g0 gravity) and its mass to the
        arm's M, so its correction gain g = K / (K + a), its mode (f_l / f)^2 = ((K + a) / K) (M / (M + m))
        = 1 / (g + (1 - g) beta), beta = L_e (2 pi f)^2 / g0 (f the free arm's mode; m / M = (1 / g - 1)
        beta), its pull (g - 1) r toward the axis per row (r the row's expected distance from it) and its
        inertia along the path (_pendulum_response): one size, the gain, sets them all. For each gain on
        a grid (TIED_GAINS, from the lowest correction gain to 1) the deviations and the pull follow, the
        tangential and axial steps are fitted by least squares, and the gain whose fit leaves the least
        residual is kept, the onset chosen among the candidates as _fit_steps does. The first rows of a
        swing show its acceleration, (g - 1) r (2 pi f_l)^2 = -(g0 r / L_e) m / (M + m): nearly the same
        for every mass much heavier than M, so it tells the size no sooner than a free fit, but it reads
        the swing through the mode that size gives (a free fit, through the free arm's mode, read the
        twin's 10 g as 23 mm where it is 45), and a sample a tick late in the first rows can read as a
        heavy load: it starts on the load's LOADED_MODE_MIN_ROWS-th row (_refit)."""
        onsets = self._candidates if (self._candidates and k <= self._choose_until) else [self.onsets[-1]]
        start = onsets[0]
        best = None
        rows = np.arange(max(start, 0), k + 1)
        grid = list(self._tied.items())

        def fit(index: int):     # the best onset's (residual, fraction, gain, onset, steps) at a grid gain
            fraction, gain = grid[index]
            # the deviations through this gain's mode (as _use_mode makes them) at the fit's rows only
            deviation = self.measured_offset[rows] - gain * (self._toeplitz(fraction)[rows] @ self.sent)
            finite = np.all(np.isfinite(deviation), axis=1)
            seen, deviation = rows[finite], deviation[finite]
            if not len(seen) or not onsets:
                return None
            # every onset candidate at once: the tangential and axial steps' regressors (m, 3 s, 2) and the
            # deviations less the pendulum's response (m, 3 s), as _regressor and _pendulum_response give them
            M = np.stack([self._step_regressor(fraction, o)[seen][:, :, 1:] for o in onsets]).reshape(
                len(onsets), -1, 2)
            P = np.stack([self._pendulum_regressor(fraction, o)[seen] for o in onsets])
            pendulum = P[:, :, 0] * (gain - 1.0) - self._inertia.get(fraction, 0.0) * P[:, :, 1]
            y = (deviation[None] - pendulum).reshape(len(onsets), -1)
            rests = _least_squares_2_batch(M, y)
            sse = np.sum((y - np.einsum("bmi,bi->bm", M, rests)) ** 2, axis=1)
            i = int(np.argmin(sse))          # the first of equal ones, as the candidates' order has it
            return float(sse[i]), fraction, gain, onsets[i], rests[i]

        # coarse to fine: every TIED_COARSE-th gain, then the gains between the best one's neighbours
        fits = {i: fit(i) for i in range(0, len(grid), TIED_COARSE)}
        fits = {i: f for i, f in fits.items() if f is not None}
        if fits:
            centre = min(fits, key=lambda i: fits[i][0])
            for i in range(max(0, centre - TIED_COARSE + 1), min(len(grid), centre + TIED_COARSE)):
                if i not in fits:
                    f = fit(i)
                    if f is not None:
                        fits[i] = f
            best = min(fits.values(), key=lambda f: f[0])
        self._tied_fit = best is not None
        if best is None:
            self.correction_gain = 1.0
            self._use_mode(1.0)
            return
        _, fraction, gain, onset, rest = best
        self.correction_gain = gain
        self._use_mode(fraction)
        # the steps as the displacement at this row (its radial part (g - 1) r here; _displacement_at per row)
        self.onsets[-1] = onset
        self.steps = np.array([[(gain - 1.0) * self._radius[k], *rest]])

    def _fit_steps(self, k: int) -> None:
        if self._candidates and k <= self._choose_until:   # the latest change's onset chosen again
            # every candidate judged over the same rows, from the earliest on: a later onset fitted over
            # fewer rows would leave a smaller residual for that alone (and, on one row, any size)
            start = self._candidates[0] if len(self.onsets) == 1 else None
            fits = [(self._fit_at_own_gain(self.onsets[:-1] + [c], k, start), c) for c in self._candidates]
            (steps, _, gain), onset = min(fits, key=lambda item: item[0][1])
            self.onsets[-1], self.steps = onset, steps
        else:
            self.steps, _, gain = self._fit_at_own_gain(self.onsets, k)
        if gain != self.correction_gain:       # the deviations at the gain the fit was made at
            self.correction_gain = gain
            self._use_mode(self.frequency_fraction, matrix=False)
        # the first samples of a step say little of its size (D = d / s, s small): the displacement is
        # held to `reach` times the largest deviation seen since the first change, so that a glitch taken
        # for a load is not answered with a correction many times its size
        seen = self.deviation[max(self.onsets[0], 0):k + 1]
        seen = seen[np.all(np.isfinite(seen), axis=1)]
        bound = self.reach * (float(np.max(np.linalg.norm(seen, axis=1))) if len(seen) else 0.0)
        size = float(np.linalg.norm(self.displacement))
        if size > bound:
            self.steps = self.steps * (bound / size)
            self._update_correction_gain(k)     # the gain of the displacement held (the deviations: next row)

    def _gain_radius(self, k: int) -> float | None:
        """[m] row k's expected distance from the axis where the fitted radial displacement sets the correction
        gain (_update_correction_gain: `pendulum`, a load come in this run and on, at least PENDULUM_MIN_RADIUS
        from the axis); None where the gain is not the fit's."""
        if not self.pendulum or self.onsets[0] == CARRIED or self._load_gone:
            return None
        radius = float(np.linalg.norm(self.expected[k, :2] - self._axis_xy))
        return radius if np.isfinite(radius) and radius >= PENDULUM_MIN_RADIUS else None

    def _fit_at_own_gain(self, onsets: list[int], upto: int, start: int | None = None):
        """The steps D (m, 3), the residual's sum of squares and the correction gain g, for these onsets over
        rows onsets[0]..upto (as _fit), the deviations d = X_meas - X_expected - g (H c) taken at the gain the
        fit itself gives, g = 1 + D_r / r (_update_correction_gain; r row `upto`'s distance from the axis).
        The fit is linear in d, so D(g) = D0 - g D1 (D0 the fit of the offsets, D1 of the corrections'
        response) and the fixed point is g = (1 + D0_r / r) / (1 + D1_r / r), within `correction_gains`.
        Fitted at the gain of the row before, as until 2026-12-25, the gain and the fit were one step of
        the iteration g <- 1 + D_r(g) / r, whose slope is -D1_r / r: once the corrections' response is as
        large as the tip's distance from the axis it no longer converges but alternates from row to row
        (the twin graph's 10 g: 0.39 and 0.54, the static correction 160 and 88 mm on alternate rows), and
        the plan fed with it rang up (asking 1400 mm). Where the gain is not the fit's (_gain_radius), the
        deviations at the gain as it is."""
        radius = self._gain_radius(upto)
        if radius is None:
            steps, sse = self._fit(onsets, upto, start)
            return steps, sse, self.correction_gain
        rows = np.arange(max(onsets[0] if start is None else min(start, onsets[0]), 0), upto + 1)
        rows = rows[np.all(np.isfinite(self.measured_offset[rows]), axis=1)]
        if len(rows) == 0:
            return np.zeros((len(onsets), 3)), 0.0, self.correction_gain
        A = np.concatenate([self._regressor(o, rows) for o in onsets], axis=2).reshape(3 * len(rows), -1)
        if not np.any(A):
            return np.zeros((len(onsets), 3)), 0.0, self.correction_gain
        offsets = self.measured_offset[rows].reshape(-1)
        response = (self._toeplitz()[rows] @ self.sent).reshape(-1)
        both, *_ = np.linalg.lstsq(A, np.stack([offsets, response], axis=1), rcond=None)
        denominator = 1.0 + float(np.sum(both[0::3, 1])) / radius
        gain = self.correction_gain if denominator <= 1e-6 else \
            float(np.clip((1.0 + float(np.sum(both[0::3, 0])) / radius) / denominator, *self.correction_gains))
        steps = both[:, 0] - gain * both[:, 1]
        sse = float(np.sum((offsets - gain * response - A @ steps) ** 2))
        return steps.reshape(len(onsets), 3), sse, gain

    def _update_correction_gain(self, k: int) -> None:
        """A mass at the tip of a hanging arm pulls the tip toward the axis by a fraction of
        its distance from it (the pendulum's restoring moment m g x, as a stiffer arm) and the tendons'
        moves by the same fraction: x_loaded = g x_free about the axis, so the fitted radial displacement
        D_r (the azimuth frame's x) at the row's expected radius r gives g = 1 + D_r / r, within
        `correction_gains` (on the twin 10 g: r 91-180 mm -> 0.53-0.56, dX/dT of the loaded arm 0.53-0.55 of
        the free arm's at the same poses; a stiffer arm, so at most 1).
        Only with `pendulum` and where r is at least PENDULUM_MIN_RADIUS (nearer the axis the ratio says
        little); the deviations follow at the next row."""
        radius = self._gain_radius(k)
        if radius is None:
            return
        self.correction_gain = float(np.clip(1.0 + self.displacement[0] / radius, *self.correction_gains))

    def _displacement_at(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), 3) the load's settled displacement at these rows, in the frame of the azimuth [m]: the
        fitted steps' sum; with the tied fit its radial part (g - 1) r per row (r the row's distance from
        the axis: a pendulum's pull grows with it)."""
        out = np.repeat(self.displacement[None], len(rows), axis=0)
        if self._tied_fit:
            out[:, 0] = (self.correction_gain - 1.0) * self._radius[rows]
        return out

    def _pendulum_response(self, onset: int, rows: np.ndarray, gain: float) -> np.ndarray:
        """(len(rows), 3) the tied fit's response at these rows to the mass hung on from `onset` on, through
        the mode at the current fraction: the arm, K, carries the mass's pull toward the axis, a = m g0 / L_e,
        and its inertia along the path, (K + a) d = -a x - m x'' about the axis (d the deviation from the
        unloaded arm, x its path), as a displacement input through the loaded mode:
        d = h * ((g - 1) r R e_r - m / (K + a) x''), g = K / (K + a). On a circle about the axis at Omega
        the inertia takes Omega^2 L_e / g0 off the pull (the twin's 100 mm circle in 3 s: 22 %): left out,
        the fit read the twin's 10 g as a lighter load (g 0.66 where it is 0.54-0.58) for its first rows."""
        M = self._pendulum_regressor(self.frequency_fraction, onset)[rows]
        return M[:, 0] * (gain - 1.0) - self._inertia.get(self.frequency_fraction, 0.0) * M[:, 1]

    def _pendulum_regressor(self, fraction: float, onset: int) -> np.ndarray:
        """(n, 2, 3) the pull's and the inertia's responses at every row through the mode at `fraction`
        (_pendulum_response's, cached)."""
        key = (fraction, onset, "pendulum")
        if key not in self._regressors:
            n = len(self.h)
            M = np.zeros((n, 2, 3))
            pull = self._R[onset:, :, 0] * self._radius[onset:, None]
            T = self._toeplitz(fraction)[:n - onset, :n - onset]
            M[onset:, 0], M[onset:, 1] = T @ pull, T @ self._acceleration[onset:]
            self._regressors[key] = M
        return self._regressors[key]

    def _toeplitz(self, fraction: float | None = None) -> np.ndarray:
        """(n, n) lower_toeplitz(h) of the mode at `fraction` (default: the one in use; cached per
        fraction): a convolution with h as one matrix product (the regressors' 9 convolutions per onset
        and mode were most of a row's fit)."""
        fraction = self.frequency_fraction if fraction is None else fraction
        key = (fraction, "toeplitz")
        if key not in self._regressors:
            self._regressors[key] = lower_toeplitz(self._impulses[fraction])
        return self._regressors[key]

    def prepare(self, until: float, clock=time.monotonic) -> int:
        """Build the responses the coming rows' fits will read (cached: the same numbers, sooner), the
        ones needed first first, until clock() passes `until` [s]: after a detection the tied fit's,
        per mode of its gain grid (the coarse ones first) and onset candidate, then the loaded modes'
        for the free fit's search. Built the first time a fit reads them, they were most of the first
        tied fit's work (the twin's committed record replayed: 5.2 ms, 2.2 with them built before; on the
        twin's graph a stall of 15 ms there, between the sample and the next command, re-timed the stream
        by a sample). planner_node calls it after each command in clock pace, with half a sample to spend.
        Returns how many it built."""
        if not self.onsets or self.onsets[-1] == CARRIED or self._load_gone:
            return 0
        candidates = self._candidates if self._candidates and self._observed_upto < self._choose_until \
            else [self.onsets[-1]]
        wanted = []
        loaded_rows = self._observed_upto - max(self.onsets[0], 0) + 1
        if self._tied and len(self.onsets) == 1 and loaded_rows < self.change_window // 2:
            grid = list(self._tied)
            order = list(range(0, len(grid), TIED_COARSE)) + [i for i in range(len(grid)) if i % TIED_COARSE]
            wanted += [(self._pendulum_regressor, grid[i], onset) for i in order for onset in candidates]
            wanted += [(self._step_regressor, grid[i], onset) for i in order for onset in candidates]
        if len(self._impulses) > 1:
            wanted += [(self._step_regressor, fraction, onset) for fraction in self._impulses
                       for onset in self.onsets[:-1] + candidates]
        built = 0
        for build, fraction, onset in wanted:
            if clock() > until:
                break
            key = (fraction, onset, "pendulum") if build == self._pendulum_regressor else (fraction, onset)
            if key not in self._regressors:
                build(fraction, onset)
                built += 1
        return built

    def _model(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), 3) the fitted steps' response at these rows [m]."""
        if self._tied_fit:
            onset, step = self.onsets[0], self.steps[0]
            return (self._pendulum_response(onset, rows, self.correction_gain)
                    + self._regressor(onset, rows)[:, :, 1:] @ step[1:])
        out = np.zeros((len(rows), 3))
        for onset, step in zip(self.onsets, self.steps):
            out += self._regressor(onset, rows) @ step
        return out

    def _misfit(self, k: int) -> float:
        """How far row k's deviation is from the fit [m] (class doc): before any load the deviation
        itself; after, the mean residual over the last `change_window` rows since the latest change
        (0 until there are that many)."""
        if not self.onsets:
            return float(np.linalg.norm(self.deviation[k]))
        if k - max(self.onsets[-1], 0) + 1 < self.change_window:
            return 0.0
        rows = np.arange(k - self.change_window + 1, k + 1)
        rows = rows[np.all(np.isfinite(self.deviation[rows]), axis=1)]
        if len(rows) == 0:
            return 0.0
        return float(np.linalg.norm(np.mean(self.deviation[rows] - self._model(rows), axis=0)))

    def _threshold(self, k: int) -> float:
        """[m] allowed_error plus `repeatability` (how far the arm's runs differ with the same commands,
        measured), plus the uncertainty of the moves row k's expectation rests on (through the learning's
        unit-gain model of the arm): `uncertainty` times the learning's change since the run before, half
        the response to the corrections sent in this run."""
        # the corrections' own response counts at half: a removed load shows as the whole of it, and must
        # still be seen (at half, one of more than twice the allowed error is)
        return self.allowed_error + self.repeatability + self.uncertainty * self._change[k] + \
            0.5 * self.correction_gain * float(np.linalg.norm(self._H[k] @ self.sent))

    def observe(self, k: int, measured) -> list[tuple[str, str, tuple]]:
        """Row k's measured tip position (3,) [m] (NaN: none came, no evidence); returns the events
        (kind, message, values) as contarm_planner.tracking's load kinds."""
        measured = np.asarray(measured, float).reshape(3)
        self._observed_upto = max(self._observed_upto, k)
        self.measured_offset[k] = measured - self.expected[k]
        self.deviation[k] = self.measured_offset[k] - self.correction_gain * (self._H[k] @ self.sent)
        events, self._pending = self._pending, []
        self._refit(k)
        if self._reported and not self.loaded and k > self._choose_until:
            events.append(self._removed(k))
        if not np.all(np.isfinite(self.deviation[k])) or k < self.first_row:
            return events
        if self._misfit(k) <= self._threshold(k):
            self._count, self._first = 0, None
            return events
        self._first = k if self._count == 0 else self._first
        self._count += 1
        if self._count < self.consecutive:
            return events
        first, self._count = self._first, 0
        # the onset among the samples before the first exceedance: `search` of them for the first change;
        # after, the window's mean rises over up to a window after the change
        back = self.search if not self.onsets else self.change_window
        earliest = max(self.onsets[-1] + 1 if self.onsets else 0, first - back)
        self._candidates, self._choose_until = list(range(earliest, first + 1)), k + self.search
        self.onsets.append(first)
        self.steps = np.vstack([self.steps, np.zeros((1, 3))])
        if not self._reported:
            self._load_gone = False
        self._refit(k)
        if not self._reported:
            events.append((LOAD_DETECTED, f"load detected at point {k}: the tip "
                           f"{np.linalg.norm(self.deviation[k]) * 1000:.1f} mm off the learned run for "
                           f"{self.consecutive} samples", tuple(self.deviation[k])))
        if self._reported and not self.loaded:
            events.append(self._removed(k))
            return events
        mode = "" if self.frequency_fraction == 1.0 else \
            f", its mode at {self.frequency_fraction:g} of the free arm's frequency"
        events.append((LOAD_COMPENSATED, f"compensating a load's displacement of "
                       f"{np.linalg.norm(self.displacement) * 1000:.1f} mm (a change fitted from point "
                       f"{self.onsets[-1]} on through the arm's response{mode}; refined every sample)",
                       tuple(self.displacement)))
        self._reported = True
        return events

    def _removed(self, k: int) -> tuple[str, str, tuple]:
        """The load-removed event at row k (the load no longer reported on; the free arm's mode again)."""
        self._reported, self._load_gone = False, True
        self.correction_gain, self.static_only, self._tied_fit = 1.0, False, False
        self._use_mode(1.0)
        return (LOAD_REMOVED, f"load removed at point {k}: the displacement is back to "
                f"{np.linalg.norm(self.displacement) * 1000:.1f} mm; the commands back to the learned ones",
                tuple(self.displacement))


def learned_run_watch(learner: IterativeLearning, expected, change, allowed_error: float, consecutive: int,
                      cancel_ringing: float, repeatability: float, config, carried=None,
                      free_fit: bool = False, offset_free: bool = False) -> LoadOnRepeatedRun:
    """The load watch of a learned run as planner_node builds it (LoadOnRepeatedRun): the tip expected
    where the last run put it (`expected`), moved by what the learning changed (`change`: its
    expected_change), within the `repeatability` the runs showed; a change judged over a period of the
    learned mode (without one: the consecutive samples), the loaded mode fitted; on an arm that hangs
    (`config`'s gravity and base rotation: `hanging`) with a learned mode, the mass fitted as a pendulum
    of PENDULUM_LENGTH times the arm's length for its first half period (`free_fit`: not, the watch
    before 2026-12-24's eighteenth session) and its compensation planned at the correction gain
    (`offset_free`: LoadOnRepeatedRun's, not planner_node's)."""
    mode, dt = learner.mode, learner.dt
    window = int(round(1.0 / (mode[0] * dt))) if mode is not None else None
    hangs = hanging(config.gravity, config.base_rotation)
    return LoadOnRepeatedRun(expected, learner.points, learner.step_response(), allowed_error, consecutive,
                             config.base_position[:2], change_window=window, cancel_ringing=cancel_ringing,
                             expected_change=change, repeatability=repeatability, carried=carried,
                             first_row=learner.lead_in, pendulum=hangs,
                             pendulum_length=PENDULUM_LENGTH * config.length
                             if mode is not None and hangs and not free_fit else None,
                             gravity=float(np.linalg.norm(config.gravity)) or 9.81,
                             mode=(*mode, learner.delay or 0, dt) if mode is not None else None,
                             offset_free=offset_free)


# -- a learned run with a load, recorded for replay (scripts/load_replay.py) ------------------------------
RECORD_VERSION = 1
RECORD_ARRAYS = {"points": 2, "references": 2, "jacobians": 3, "offsets": 2, "low": 1, "high": 1,
                 "expected": 2, "measured": 2, "commands": 2, "sent": 2}
RECORD_SCALARS = ("dt", "gain", "regularisation", "damping", "lead_in", "delay", "mode_frequency", "mode_damping",
                  "allowed_error", "consecutive", "cancel_ringing", "repeatability", "correction_gain",
                  "frequency_fraction")


RECORD_TIMING = ("watched", "command_stamps", "send_lateness", "in_time", "sample_stamps", "sample_positions")


def _checked_timing(timing: dict, n: int, where: str) -> dict:
    """A record's optional timing: `watched` (n, 3) [m] each row as the load watch saw it (NaN: none in
    time), `command_stamps` (n,) [ns] each row's command stamp, `sample_stamps` (m,) [ns] and
    `sample_positions` (m, 3) [m] every ee_position sample of the run as it came, `send_lateness` (n,) [s]
    how long after its schedule each row's command went out, `in_time` (n,) whether its sample had come by
    its deadline (clock pace)."""
    missing = [key for key in RECORD_TIMING if key not in timing]
    if missing:
        raise ValueError(f"{where}: timing without {', '.join(missing)}")
    out = {"watched": np.asarray(timing["watched"], float),
           "command_stamps": np.asarray(timing["command_stamps"], np.int64),
           "send_lateness": np.asarray(timing["send_lateness"], float),
           "in_time": np.asarray(timing["in_time"], bool),
           "sample_stamps": np.asarray(timing["sample_stamps"], np.int64),
           "sample_positions": np.asarray(timing["sample_positions"], float)}
    m = len(out["sample_stamps"])
    shapes = {"watched": (n, 3), "command_stamps": (n,), "send_lateness": (n,), "in_time": (n,),
              "sample_stamps": (m,), "sample_positions": (m, 3)}
    for key, shape in shapes.items():
        if out[key].shape != shape:
            raise ValueError(f"{where}: timing's {key} has shape {out[key].shape}, not {shape}")
    if np.any(np.diff(out["command_stamps"]) <= 0):
        raise ValueError(f"{where}: timing's command_stamps do not increase")
    if not np.all(np.isfinite(out["sample_positions"])):
        raise ValueError(f"{where}: timing's sample_positions are not finite")
    return out


def save_learning_record(path, learner: IterativeLearning, watch: LoadOnRepeatedRun, commands, measured,
                         config_name: str, timing: dict | None = None) -> None:
    """Write what a learned run with a load watch had (the learner's path, references, Jacobians and
    corrections, the run's commands and measured tip, the watch's settings and what it fitted and sent) to
    an .npz file, so that its compensation can be replayed on a simulated arm (scripts/load_replay.py).
    `timing` (optional; _checked_timing): what the watch saw and the stamped samples it was paired from."""
    if learner.mode is None or learner.dt is None:
        raise ValueError("a learning record needs the learner's mode and sample time")
    commands, measured = np.asarray(commands, float), np.asarray(measured, float)
    n = len(learner.points)
    if commands.shape != learner.references.shape or measured.shape != (n, 3):
        raise ValueError(f"commands {learner.references.shape} and measured ({n}, 3) expected, got "
                         f"{commands.shape} and {measured.shape}")
    timing = {} if timing is None else _checked_timing(timing, n, str(path))
    np.savez(path, version=RECORD_VERSION, config=str(config_name), **timing, points=learner.points,
             references=learner.references, jacobians=learner.jacobians, offsets=learner.offsets,
             low=learner.low, high=learner.high, expected=watch.expected, measured=measured, commands=commands,
             sent=watch.sent, onsets=np.asarray(watch.onsets, int), steps=watch.steps, dt=float(learner.dt),
             gain=learner.gain, regularisation=learner.regularisation, damping=learner.damping,
             lead_in=learner.lead_in,
             delay=int(learner.delay or 0), mode_frequency=learner.mode[0], mode_damping=learner.mode[1],
             allowed_error=watch.allowed_error, consecutive=watch.consecutive,
             cancel_ringing=watch.cancel_ringing, repeatability=watch.repeatability,
             correction_gain=watch.correction_gain, frequency_fraction=watch.frequency_fraction)


def load_learning_record(path) -> dict:
    """A record written by save_learning_record, checked: arrays of consistent shapes, finite where they
    must be, the scalars present. Raises ValueError naming what is wrong."""
    try:
        with np.load(path, allow_pickle=False) as data:
            record = {key: data[key] for key in data.files}
    except (OSError, ValueError) as error:
        raise ValueError(f"{path}: not a learning record ({error})") from None
    if int(record.get("version", -1)) != RECORD_VERSION:
        raise ValueError(f"{path}: learning record version {record.get('version')} (this code reads "
                         f"{RECORD_VERSION})")
    missing = [key for key in (*RECORD_ARRAYS, *RECORD_SCALARS, "config", "onsets", "steps") if key not in record]
    if missing:
        raise ValueError(f"{path}: learning record without {', '.join(missing)}")
    for key, ndim in RECORD_ARRAYS.items():
        if record[key].ndim != ndim:
            raise ValueError(f"{path}: {key} has {record[key].ndim} dimensions, not {ndim}")
    n, r = record["references"].shape
    shapes = {"points": (n, 3), "jacobians": (n, 3, r), "offsets": (n, 3), "low": (r,), "high": (r,),
              "expected": (n, 3), "measured": (n, 3), "commands": (n, r), "sent": (n, 3)}
    for key, shape in shapes.items():
        if record[key].shape != shape:
            raise ValueError(f"{path}: {key} has shape {record[key].shape}, not {shape}")
    for key in ("points", "references", "jacobians", "offsets", "low", "high", "commands", "sent"):
        if not np.all(np.isfinite(record[key])):
            raise ValueError(f"{path}: {key} is not finite")
    out = {key: record[key] for key in (*RECORD_ARRAYS, "onsets", "steps")}
    out.update({key: float(record[key]) for key in RECORD_SCALARS})
    out["lead_in"], out["delay"], out["consecutive"] = int(out["lead_in"]), int(out["delay"]), int(out["consecutive"])
    out["config"] = str(record["config"])
    if any(key in record for key in RECORD_TIMING):   # records from before the timing have none
        out.update(_checked_timing(record, n, str(path)))
    return out
