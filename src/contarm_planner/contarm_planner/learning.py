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

import numpy as np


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


def lifted_response(n: int, dt: float, frequency: float, damping: float, delay: int = 0) -> np.ndarray:
    """(n, n) H: response row i to a unit input change at row j <= i (lower-triangular Toeplitz)."""
    h = mode_impulse_response(n, dt, frequency, damping, delay)
    index = np.arange(n)[:, None] - np.arange(n)[None, :]
    return np.where(index >= 0, h[np.clip(index, 0, n - 1)], 0.0)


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
        """du per point (from the references within the limits) for task-space corrections (n, 3): damped
        least squares over the inputs that are free; an input the correction would push past a limit is held there (its column dropped) and
        the rest solved again (an active set, at most r passes). The least-tension references sit at
        the lower limit on each section's slackest tendon: a correction spread onto it would be
        clipped away, and the arm would get less of it than the learning assumed."""
        out = np.zeros_like(self.references)
        base = np.clip(self.references, self.low, self.high)
        for k, (J, c, ref) in enumerate(zip(self.jacobians, offsets, base)):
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
            out[k] = np.clip(ref + du, self.low, self.high) - ref
        return out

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
