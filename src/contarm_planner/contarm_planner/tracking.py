"""Tracking without ROS: closed-loop correction, error statistics and the per-point state
machine (TrackingSession) that planner_node drives."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from contarm_model.metrics import axis_metrics
from contarm_planner.detection import ContactDetector, LoadCompensator, LoadDetector, TargetShift

AXES = ("x", "y", "z")


def finite_jacobians(positions: np.ndarray, perturbed: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """(n, 3, r) forward-model Jacobians dX/dT from one-sided differences.

    positions (n, 3) at the commands; perturbed (n, r, 3) with input i moved by steps (n, r)."""
    return np.transpose((perturbed - positions[:, None, :]) / steps[:, :, None], (0, 2, 1))


def perturbation_steps(commands: np.ndarray, low: np.ndarray, high: np.ndarray, size: float) -> np.ndarray:
    """+size, or -size where +size would leave the limits."""
    up = commands + size <= high
    return np.where(up, size, -size) * np.ones_like(commands)


class ClosedLoopCorrector:
    """Integral correction in task space, mapped to inputs through the model's Jacobian.

    After each measured point the task-space offset c grows by -gain (X_real - X_planned);
    the next command is T_ref + J^+ c (damped least squares), within the limits. It removes
    the slowly varying part of the model error along the path (the paper's future work)."""

    def __init__(self, low: np.ndarray, high: np.ndarray, gain: float = 0.3, damping: float = 1e-2,
                 max_offset: float = 0.02) -> None:
        if not 0 < gain <= 1.5:
            raise ValueError(f"gain must be in (0, 1.5], got {gain}")
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.gain, self.damping, self.max_offset = gain, damping, max_offset
        self.offset = np.zeros(3)

    def observe(self, measured: np.ndarray, planned: np.ndarray) -> None:
        error = np.asarray(measured, float) - np.asarray(planned, float)
        if np.all(np.isfinite(error)):
            self.offset -= self.gain * error
            norm = np.linalg.norm(self.offset)
            if norm > self.max_offset:  # never chase a wild measurement far
                self.offset *= self.max_offset / norm

    def command(self, reference: np.ndarray, jacobian: np.ndarray) -> np.ndarray:
        J = np.asarray(jacobian, float)
        # damped least squares: du = J^T (J J^T + lambda I)^-1 c, lambda relative to |J|^2, so that
        # a direction the arm hardly moves in (z on its shell) is not chased with large inputs
        lam = self.damping * float(np.trace(J @ J.T)) + 1e-18
        du = J.T @ np.linalg.solve(J @ J.T + lam * np.eye(J.shape[0]), self.offset)
        return np.clip(np.asarray(reference, float) + du, self.low, self.high)


def tracking_errors(planned: np.ndarray, measured: np.ndarray, arm_length: float) -> dict:
    """Per-axis metrics of measured - planned over the points that have a measurement."""
    planned, measured = np.atleast_2d(planned), np.atleast_2d(measured)
    seen = np.all(np.isfinite(measured), axis=1)
    if not np.any(seen):
        raise ValueError("no point has a measurement")
    out = axis_metrics(measured[seen], planned[seen], arm_length, list(AXES))
    out["points"] = int(np.sum(seen))
    return out


# -- the tracking state machine ------------------------------------------------------------------
LOAD_COMPENSATIONS = ("replan", "offset")
LOAD_REPLAN = "load re-plan"   # the purpose a load re-plan asks solve_inverse for (it may fall short)


@dataclass(frozen=True)
class TrackingSettings:
    """How one path is tracked (planner_node's parameters of the same names).

    closed_loop: integral task-space correction through the model's Jacobians (ClosedLoopCorrector).
    compensate_load: detect a carried load and compensate it; `load_compensation` says how:
    'replan' (TargetShift: the rest of the path aimed off by the measured displacement and
    re-planned) or 'offset' (the paper's dT = T_sent - IK(X_real), LoadCompensator).
    Lengths in metres; `load_consecutive` and `contact_window` in samples."""
    closed_loop: bool = False
    compensate_load: bool = False
    load_compensation: str = "replan"
    closed_loop_gain: float = 0.3
    load_allowed_error: float = 0.004
    load_consecutive: int = 3
    contact_window: int = 5
    contact_min_motion: float = 0.003
    contact_moved_fraction: float = 0.2
    ik_sequence: bool = False

    def __post_init__(self) -> None:
        if self.load_compensation not in LOAD_COMPENSATIONS:
            raise ValueError(f"load_compensation must be one of {LOAD_COMPENSATIONS}, "
                             f"got {self.load_compensation!r}")

    @property
    def mode(self) -> str:
        """'open loop', 'closed loop', '..., load compensation': the words of events and results."""
        return ("closed" if self.closed_loop else "open") + " loop" + (
            ", load compensation" if self.compensate_load else "")


# the kinds of TrackingEvent (planner_node maps each to an ArmEvent kind and severity)
LOAD_DETECTED, LOAD_COMPENSATED, LOAD_REMOVED = "load_detected", "load_compensated", "load_removed"
CONTACT_DETECTED, COMPENSATION_FAILED = "contact_detected", "compensation_failed"


@dataclass
class TrackingEvent:
    kind: str                   # one of the kinds above
    message: str
    values: tuple = ()          # [m] for displacements and positions, input units for offsets


class InverseUnavailable(RuntimeError):
    """Raised by a TrackingSession's `solve_inverse` when no inputs reach the targets."""


SolveInverse = Callable[[np.ndarray, bool, str], np.ndarray]


@dataclass
class ReplanRequest:
    """A load re-plan asked of the caller (asynchronous sessions): inputs for `targets`, the points
    k.. aimed off by the load's displacement (row 0: point k). The caller computes them beside the
    control loop and gives them to `apply_replan` (or the failure to `replan_failed`)."""
    k: int
    targets: np.ndarray          # (n - k, 3) [m]
    sequence: bool               # the inverse model's sequence form
    shift: np.ndarray | None = None   # (n - k, 3) [m] the load's displacement the targets are aimed off by


@dataclass
class StepOutcome:
    """What the caller does after a point: publish `events`; on `stop` (contact) send `hold`
    and end the path there; start `replan` beside the loop when there is one."""
    events: list = field(default_factory=list)
    stop: bool = False
    hold: np.ndarray | None = None
    replan: ReplanRequest | None = None


class TrackingSession:
    """Tracks one planned path one point at a time, with no ROS and no clock.

    The caller asks `command()` for point k's inputs, sends them, and gives the point's
    measured tip position (NaN when none came) to `observe`, which runs the closed-loop
    correction, the load and the contact detection (paper Sec. 3.3; contarm_planner.detection)
    and returns the events and whether to stop. Timing (clock or measurement pace), sending
    and the approach ramp are the caller's.

    Parameters
    ----------
    points : (n, 3) array
        Planned tip positions [m], base frame.
    commands : (n, r) array
        The planned inputs for them (tendon tensions [N]).
    predicted : (n, 3) array
        The forward model's tip positions for `commands` [m].
    jacobians : (n, 3, r) array or None
        dX/dT of the forward model at `commands` [m/N]; needed for closed loop and load compensation.
    low, high : (r,) arrays
        Input limits [N]; every command returned lies within them.
    settings : TrackingSettings
    solve_inverse : callable (targets (m, 3) [m], sequence: bool, purpose: str) -> (m, r) inputs
        The inverse model, called on a load detection; raises InverseUnavailable when it cannot.
    axis_xy : (2,) array
        The arm's axis in the base frame [m] (a load's displacement turns about it).
    asynchronous : bool
        A load re-plan is not solved in `observe` but returned as `StepOutcome.replan` for the
        caller to compute beside the loop (the arm is never held for it); the path carries on with
        its current references until `apply_replan` switches the re-planned tail in, from the
        next point not yet sent. No new detection starts while one is pending.

    Raises
    ------
    ValueError
        When the shapes disagree, or jacobians are missing where the settings need them.
    """

    def __init__(self, points, commands, predicted, jacobians, low, high, settings: TrackingSettings,
                 solve_inverse: SolveInverse, axis_xy=(0.0, 0.0), asynchronous: bool = False) -> None:
        self.points = np.asarray(points, float)
        self.planned_commands = np.asarray(commands, float)
        self.predicted = np.asarray(predicted, float)
        n, r = self.planned_commands.shape
        if self.points.shape != (n, 3) or self.predicted.shape != (n, 3):
            raise ValueError(f"points and predicted need shape ({n}, 3) for {n} commands, got "
                             f"{self.points.shape} and {self.predicted.shape}")
        needs_jacobians = settings.closed_loop or settings.compensate_load
        if needs_jacobians and (jacobians is None or np.shape(jacobians) != (n, 3, r)):
            raise ValueError(f"closed loop and load compensation need jacobians of shape ({n}, 3, {r}), got "
                             f"{None if jacobians is None else np.shape(jacobians)}")
        self.jacobians = None if jacobians is None else np.asarray(jacobians, float)
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.settings, self.solve_inverse = settings, solve_inverse
        s = settings
        self.corrector = ClosedLoopCorrector(self.low, self.high, gain=s.closed_loop_gain)
        self.compensator = LoadCompensator(r, s.load_allowed_error, s.load_consecutive)
        self.detector = LoadDetector(s.load_allowed_error, s.load_consecutive)
        self.shifter = TargetShift(self.points, axis_xy)
        self.contact = ContactDetector(s.contact_window, s.contact_min_motion, s.contact_moved_fraction)
        self.references = self.planned_commands.copy()   # re-planned in place after a load detection
        self.expected = self.predicted.copy()             # where each point's reference should take the tip
        self.sent = np.full((n, r), np.nan)
        self.measured = np.full((n, 3), np.nan)
        self.k = 0                                        # the point whose command is next
        self.asynchronous, self.pending = bool(asynchronous), None   # pending: the ReplanRequest under way
        self.load_carried = self.contact_seen = False
        self.stopped = False

    def __len__(self) -> int:
        return len(self.points)

    @property
    def done(self) -> bool:
        return self.stopped or self.k >= len(self)

    def command(self) -> np.ndarray:
        """(r,) inputs for point k, within [low, high]; the same until `observe` is called."""
        if self.done:
            raise IndexError(f"the path is done after {self.k} of {len(self)} points")
        s, k = self.settings, self.k
        reference = self.references[k]
        if s.compensate_load and s.load_compensation == "offset":
            reference = self.compensator.command(reference, self.low, self.high)
        command = self.corrector.command(reference, self.jacobians[k]) if s.closed_loop else reference
        self.sent[k] = np.clip(command, self.low, self.high)
        return self.sent[k].copy()

    def observe(self, measured) -> StepOutcome:
        """Point k's measured tip position (3,) [m], NaN when none came; then point k+1 is next."""
        k, s = self.k, self.settings
        if self.done or not np.all(np.isfinite(self.sent[k])):
            raise RuntimeError("observe() needs the point's command() first")
        measured = np.asarray(measured, float).reshape(3)
        self.measured[k] = measured
        outcome = StepOutcome()
        self.k += 1
        if s.closed_loop:
            self.corrector.observe(measured, self.points[k])
        if not s.compensate_load:
            return outcome
        if self.contact.update(measured, self.expected[k]):
            self.contact_seen = self.stopped = True
            outcome.stop, outcome.hold = True, self.sent[max(0, k - s.contact_window)].copy()
            outcome.events.append(TrackingEvent(
                CONTACT_DETECTED, f"contact at point {k}: the inputs change but the end effector does not move; "
                f"holding the command from {s.contact_window} points before", tuple(measured)))
            return outcome
        if self.contact.stalled:       # contact, not a load: no compensation
            return outcome
        if s.load_compensation == "replan":
            target = self.points[k] if s.closed_loop else self.expected[k]
            if self.pending is None and self.detector.update(measured, target) and k + 1 < len(self):
                outcome.replan = self._replan(k, measured, target, outcome.events)
        else:
            target = self.points[k] if s.closed_loop else self.predicted[k]
            expected_sent = self.predicted[k] + self.jacobians[k] @ (self.sent[k] - self.planned_commands[k])
            verdict = self.compensator.observe(measured, target, expected_sent)
            if verdict == "detected":
                self._offset(measured, target, self.sent[k], outcome.events)
            elif verdict == "removed":
                self.load_carried = False
                outcome.events.append(TrackingEvent(
                    LOAD_REMOVED, f"load removed at point {k}: the tip is back where the model puts the command; "
                    "tendon offset cleared"))
        return outcome

    def _detected(self, error: np.ndarray, where: str) -> TrackingEvent:
        return TrackingEvent(LOAD_DETECTED, f"end effector {np.linalg.norm(error) * 1000:.1f} mm from the model's "
                             f"position for {self.settings.load_consecutive} samples{where}", tuple(error))

    def _replan(self, k: int, measured: np.ndarray, target: np.ndarray, events: list) -> ReplanRequest | None:
        """Points k+1.. re-planned aimed off by the load's displacement: now, or asked of the caller."""
        events.append(self._detected(measured - target, f" at point {k}"))
        self.load_carried = True
        shift, targets = self.shifter.propose(k, measured)
        request = ReplanRequest(k, targets, self.settings.ik_sequence, shift)
        if self.asynchronous:
            self.pending = request
            return request
        try:
            replanned = np.asarray(self.solve_inverse(request.targets, request.sequence, LOAD_REPLAN), float)
        except InverseUnavailable as failure:
            events.append(TrackingEvent(COMPENSATION_FAILED, f"no load compensation: {failure}"))
            return None
        self._switch_in(request, replanned, events)
        return None

    def apply_replan(self, request: ReplanRequest, replanned) -> list:
        """The inputs for `request.targets` (rows for points request.k..): switched in from the next
        point not yet sent. Returns the events; a request that is no longer pending changes nothing."""
        if request is not self.pending:
            return []
        self.pending, events = None, []
        self._switch_in(request, np.asarray(replanned, float), events)
        return events

    def replan_failed(self, request: ReplanRequest, reason: str) -> list:
        if request is not self.pending:
            return []
        self.pending = None
        return [TrackingEvent(COMPENSATION_FAILED, f"no load compensation: {reason}")]

    def _switch_in(self, request: ReplanRequest, replanned: np.ndarray, events: list) -> None:
        k = request.k
        if request.shift is not None:
            self.shifter.accept(k, request.shift)
        first = max(self.k, k + 1)            # points already sent keep what they were sent with
        if first < len(self):
            self.references[first:] = replanned[first - k:]
            self.expected[first:] = self.points[first:]   # the shifted commands aim at the planned points
        displacement = self.shifter.shift[k]
        size = np.linalg.norm(displacement) * 1000
        if size < self.settings.load_allowed_error * 1000:
            self.load_carried = False
            events.append(TrackingEvent(LOAD_REMOVED, f"load removed at point {k}: the displacement is back to "
                                        f"{size:.1f} mm; path re-planned", tuple(displacement)))
        else:
            events.append(TrackingEvent(LOAD_COMPENSATED, f"re-planned the last {len(self) - first} points aimed "
                                        f"off by the load's displacement ({size:.1f} mm at point {k})",
                                        tuple(displacement)))

    def _offset(self, measured: np.ndarray, target: np.ndarray, sent: np.ndarray, events: list) -> None:
        """The paper's dT = T_sent - IK(X_real), added to every later reference."""
        events.append(self._detected(measured - target, ""))
        self.load_carried = True
        try:
            equivalent = np.asarray(self.solve_inverse(measured[None], False, "load compensation"), float)
        except InverseUnavailable as failure:
            events.append(TrackingEvent(COMPENSATION_FAILED, f"no load compensation: {failure}"))
            return
        offset = self.compensator.compensate(sent, equivalent[0])
        events.append(TrackingEvent(LOAD_COMPENSATED, "tendon offset dT = T_sent - IK(X_real) added to every "
                                    "later command", tuple(offset)))


def fill_by_stamp(measured: np.ndarray, log: list, starts, ends, rows, latest: bool = False,
                  period: int | None = None) -> list[int]:
    """Rows of `measured` (n, 3) without a measurement get the latest logged sample (stamp [ns], xyz)
    stamped in [starts[k], ends[k]): the state the row's command produced (DESIGN.md's stamp rule);
    with `latest` every row does (a row measured in time may have taken an earlier sample of its
    interval: an arm sampled faster than the commands, e.g. roboarm_node's 100 Hz). `period` [ns]: a
    row's interval ends at most that long after its start (the command sample time): after a stall
    the next command went out late and its row's interval is longer, but what a row measures is the
    state one sample after its command acted (the next sample, the same command held, is the state
    a row later: taken for the row, the load watch saw the tip 6-8 mm off on the twin and rang up).
    Returns the rows that had none."""
    log = sorted(log, key=lambda item: item[0])
    times = np.array([stamp for stamp, _ in log])
    filled = []
    for k in rows:
        missing = not np.all(np.isfinite(measured[k]))
        if not (missing or latest) or not len(times):
            continue
        end = ends[k] if period is None else min(ends[k], starts[k] + period)
        last = int(np.searchsorted(times, end, side="left")) - 1
        if last >= 0 and times[last] >= starts[k]:
            measured[k] = log[last][1]
            if missing:
                filled.append(k)
    return filled


def rows_to_watch(measured: np.ndarray, observed: int, k: int, waiting: int, row_ends_ns, now_ns: int,
                  patience_ns: int = 0) -> int:
    """How far the load watch, which sees rows in order, may go now: the first row from `observed` up to k
    it must still wait for (k + 1 if none). A row with a measurement is seen; one without is waited for
    while it is within `waiting` rows of k, or while now [ns] is less than `patience_ns` past its
    interval's end (`row_ends_ns[row]`, the next command's stamp); after that it is seen as missing (its
    sample, if it comes, fills the statistics only). With patience 0, waiting alone decides."""
    row = observed
    while row <= k:
        if not np.all(np.isfinite(measured[row])) and (
                row >= k - waiting or now_ns < row_ends_ns[row] + patience_ns):
            break
        row += 1
    return row


def schedule_origin(t0: float, k: int, dt: float, now: float) -> tuple[float, bool]:
    """(origin, slipped): the origin of a clock-paced schedule that sends point k at origin + k dt [s],
    given the time `now` the loop is ready to send it. More than half a sample behind, the origin moves on
    by the whole number of samples nearest the delay: the late point goes now, within half a sample of
    its new slot (stamped for that slot), the next one 0.5 to 1.5 samples after it, and every command keeps
    its phase to the arm's sample instants (a schedule moved on to `now` leaves its commands stamped at
    an arbitrary offset from them: just after one, each acts at the next, a sample after its stamp)."""
    late = now - (t0 + k * dt)
    if late > 0.5 * dt:
        return t0 + round(late / dt) * dt, True
    return t0, False
