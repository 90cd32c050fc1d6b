"""Load and contact detection from measured vs expected end-effector positions
(paper Sec. 3.3), as plain state machines fed one sample at a time.

Load: |X_real - X_est| > allowed_error for `consecutive` samples in a row, X_est
the forward model's position for the reference input. The compensation is the
paper's: T_new = IK(X_real), dT = T_sent - T_new computed once and added to every
later reference (LoadCompensator); recomputing it along the path made it worse
in simulation (the load's effect turns with the pose, a tendon offset does not).

Contact with an unknown rigid obstacle: over the last `window` samples the model
expects the tip to move by more than `min_expected_motion`, yet it moved by less
than `moved_fraction` of that: the inputs change, the end effector does not. While
the last sample alone looks so (`stalled`), a growing error is not taken for a load.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass
class LoadDetector:
    allowed_error: float = 0.004   # [m]
    consecutive: int = 3

    def __post_init__(self) -> None:
        if not (np.isfinite(self.allowed_error) and self.allowed_error > 0):
            raise ValueError(f"allowed_error must be > 0, got {self.allowed_error}")
        if self.consecutive < 1:
            raise ValueError(f"consecutive must be >= 1, got {self.consecutive}")
        self.count = 0

    def update(self, measured: np.ndarray, expected: np.ndarray) -> bool:
        """True on the sample that completes `consecutive` exceedances. A missing sample (NaN) neither
        counts nor resets the run: a dropped measurement is no evidence that the load is gone."""
        error = float(np.linalg.norm(np.asarray(measured, float) - np.asarray(expected, float)))
        if not np.isfinite(error):
            return False
        if error <= self.allowed_error:
            self.count = 0
            return False
        self.count += 1
        if self.count >= self.consecutive:
            self.count = 0
            return True
        return False


class LoadCompensator:
    """The paper's compensation as a small state machine.

    free: a LoadDetector on |X_real - X_est(T_ref)| fires -> the caller computes
    T_new = IK(X_real) and calls compensate(T_sent, T_new): dT = T_sent - T_new, computed
    once and added to every later reference (loaded).
    loaded: the load is taken off when X_real comes back to the model's position for what
    is sent, X_est(T_sent): closer than `removed_fraction` of the error that triggered the
    detection for `consecutive` samples -> dT cleared (free)."""

    def __init__(self, n_inputs: int, allowed_error: float = 0.004, consecutive: int = 3,
                 removed_fraction: float = 0.5) -> None:
        self.detector = LoadDetector(allowed_error, consecutive)
        self.offset = np.zeros(n_inputs)
        self.removed_fraction = removed_fraction
        self.loaded = False
        self.trigger_error = 0.0
        self._back = 0

    def observe(self, measured: np.ndarray, expected_reference: np.ndarray, expected_sent: np.ndarray) -> str | None:
        """'detected' (compensate next), 'removed' (dT cleared) or None."""
        measured = np.asarray(measured, float)
        if not self.loaded:
            if self.detector.update(measured, expected_reference):
                self.trigger_error = float(np.linalg.norm(measured - np.asarray(expected_reference, float)))
                return "detected"
            return None
        gap = float(np.linalg.norm(measured - np.asarray(expected_sent, float)))
        self._back = self._back + 1 if np.isfinite(gap) and gap < self.removed_fraction * self.trigger_error else 0
        if self._back >= self.detector.consecutive:
            self.offset[:] = 0.0
            self.loaded, self._back = False, 0
            return "removed"
        return None

    def compensate(self, sent: np.ndarray, equivalent: np.ndarray) -> np.ndarray:
        """sent: the command that gave X_real; equivalent: IK(X_real)."""
        self.offset = np.asarray(sent, float) - np.asarray(equivalent, float)
        self.loaded, self._back = True, 0
        return self.offset

    def command(self, reference: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(reference, float) + self.offset, low, high)


@dataclass
class ContactDetector:
    window: int = 5
    min_expected_motion: float = 0.003   # [m]
    moved_fraction: float = 0.2

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ValueError(f"window must be >= 1, got {self.window}")
        if not 0 < self.moved_fraction < 1:
            raise ValueError(f"moved_fraction must be in (0, 1), got {self.moved_fraction}")
        self._measured: deque = deque(maxlen=self.window + 1)
        self._expected: deque = deque(maxlen=self.window + 1)

    def update(self, measured: np.ndarray, expected: np.ndarray) -> bool:
        measured, expected = np.asarray(measured, float), np.asarray(expected, float)
        if not (np.all(np.isfinite(measured)) and np.all(np.isfinite(expected))):
            return False
        self._measured.append(measured)
        self._expected.append(expected)
        if len(self._measured) <= self.window:
            return False
        wanted = float(np.linalg.norm(self._expected[-1] - self._expected[0]))
        moved = float(np.linalg.norm(self._measured[-1] - self._measured[0]))
        return wanted > self.min_expected_motion and moved < self.moved_fraction * wanted

    @property
    def stalled(self) -> bool:
        """The last sample alone already looks like contact (the tip stood while the model moved it by
        more than min_expected_motion / window): a growing error now is no load, and must not be
        compensated as one before the window can tell."""
        if len(self._measured) < 2:
            return False
        wanted = float(np.linalg.norm(self._expected[-1] - self._expected[-2]))
        moved = float(np.linalg.norm(self._measured[-1] - self._measured[-2]))
        return wanted > self.min_expected_motion / self.window and moved < self.moved_fraction * wanted


def rotate_about_z(vector: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    v = np.asarray(vector, float)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


class TargetShift:
    """Load compensation by re-planning (beyond the paper): the rest of the path is aimed off
    its points by the displacement the load causes, so that the loaded tip lands on them.

    A carried tip mass displaces the tip of an axisymmetric arm the same way relative to its
    bending direction (toward the axis and along it), so the displacement measured at one point
    is turned about the arm's z axis to every later point's azimuth. Each detection adds the
    error still left at that point; a displacement back to (about) zero is a removed load."""

    def __init__(self, planned: np.ndarray, axis_xy=(0.0, 0.0)) -> None:
        self.planned = np.asarray(planned, float)
        self.axis = np.asarray(axis_xy, float)
        self.shift = np.zeros_like(self.planned)

    def _azimuth(self, k: int) -> float:
        d = self.planned[k, :2] - self.axis
        return float(np.arctan2(d[1], d[0]))

    def propose(self, k: int, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The error left at point k -> (the shift for points k.., their shifted targets), row 0 point k.
        Nothing changes until `accept`: a re-plan that fails leaves the shift as it was (a shift kept
        without its commands would be added to at the next detection and run away)."""
        total = self.shift[k] + (np.asarray(measured, float) - self.planned[k])
        shift = np.array([rotate_about_z(total, self._azimuth(j) - self._azimuth(k))
                          for j in range(k, len(self.planned))])
        return shift, self.planned[k:] - shift

    def accept(self, k: int, shift: np.ndarray) -> None:
        """The shift of a re-plan whose commands were switched in (rows for points k..)."""
        self.shift[k:] = shift

    def update(self, k: int, measured: np.ndarray) -> np.ndarray:
        """`propose` and `accept` at once; returns the shifted targets for points k.."""
        shift, targets = self.propose(k, measured)
        self.accept(k, shift)
        return targets
