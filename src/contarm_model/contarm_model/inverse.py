"""Inverse kinematics from the identified models.

1. The learned inverse NARX runs over the target sequence (its own tension
   estimates fed back) and gives a first answer.
2. Refinement: for each target, the forward model's steady state g(T) (the
   input held until the NARX settles: with output feedback its fixed point,
   y = f(T, .., T, y, .., y), by Newton from `settle_steps` samples of the held
   input; a learned slow pole leaves a short run far from it, on the twin's
   model with nb 2 by up to 100 mm after 30 samples) is matched to the target, within the
   tension limits, with the least total tension: minimise
   sum(T)/(n T_max) + w |g(T) - target|^2 / tol^2 over T in [T_min, T_max]
   (L-BFGS-B, gradients by torch autograd), warm-started from step 1 or the
   previous target. Every answer carries its predicted position error.
   Targets in time order are a path: with `continuity` c > 0 consecutive
   answers are coupled, + c sum_k |(T_k - T_k-1) / T_max|^2. A redundant arm
   (six tendons for three coordinates) has several least-tension branches,
   and each target solved alone picked one or another: on the twin's 100 mm
   circle one tendon jumped 0.36 N between two samples, twice, which the
   servos cannot follow (at most ~0.37 N a sample) and the rod answered with
   sharp tip features no learning removed. Coupled (c = 3e4, narx_node's
   default; the planner's 0.5 mm tolerance), the largest change is 0.045 N a
   sample, the mean total tension lower (2.02 against 2.12 N: alone the
   solves ended in worse local minima), the largest predicted error 0.11 mm.
3. Sequence form (several targets, `dynamic=True`): the arm does not settle
   between path points (actuator lag, one sample per point), so the commands
   after the first are refined together so that the forward model's free run,
   started settled at the first command, reaches target k one sample after
   command k is sent: minimise sum_k |y_k(T) - target_k|^2 / tol^2 + the same
   least-tension term and the same coupling along the path, from the
   steady-state answers (on the twin's circle at 0.2 mm, as the demo's graphs
   ask: the largest change a sample 0.333 N alone, 0.104 coupled in step 2 only,
   0.060 in both).
A target far from every position seen in training is refused: the models
know nothing there.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import minimize

from contarm_model.narx import DTYPE, NarxModel


# the fixed point of a forward model with output feedback (InverseKinematics._fixed_point): Newton's
# iterations and the largest residual left [normalised output units]
FIXED_POINT_ITERATIONS = 8
FIXED_POINT_TOLERANCE = 1e-10


class WorkspaceError(ValueError):
    """A target outside the positions the models were trained on."""


def workspace_points(outputs: np.ndarray, limit: int = 3000) -> np.ndarray:
    """A subsample of training positions, stored with a forward model."""
    step = max(1, len(outputs) // limit)
    return np.asarray(outputs[::step], float)


def workspace_inputs(inputs: np.ndarray, outputs: np.ndarray, limit: int = 3000) -> np.ndarray:
    """The inputs that led to workspace_points (u(k-1) for y(k); y(0) keeps u(0))."""
    step = max(1, len(outputs) // limit)
    rows = np.maximum(np.arange(0, len(outputs), step) - 1, 0)
    return np.asarray(inputs[rows], float)


@dataclass
class IkAnswer:
    commands: np.ndarray      # (n, r) within limits
    predicted: np.ndarray     # (n, 3) forward-model steady state of each command (dynamic: one sample after it)
    errors: np.ndarray        # (n,) |predicted - target| [m]
    refined: bool


class InverseKinematics:
    """Inputs that take the forward model's tip to target positions (paper Sec. 3.2).

    A guess from the inverse NARX model (or the nearest trained input), refined by minimising
    |X_model(T) - X_target|^2 over the held inputs within their limits (`refine`), or over the whole
    sequence through the model's dynamics (`solve(..., sequence=True)`).

    Parameters
    ----------
    forward : NarxModel
        The forward model, inputs (tensions [N] or servo goals [ticks]) -> tip position [m].
    low, high : (r,) arrays
        Input limits, in the forward model's input unit; every answer lies within them.
    workspace : (w, 3) array
        Tip positions seen in training [m], base frame; targets farther than
        `workspace_tolerance` [m] from all of them raise WorkspaceError.
    inverse : NarxModel, optional
        The inverse model, positions -> inputs: the first guess.
    settle_steps : int
        Samples a held input is run through a forward model with feedback before the Newton
        iterations for its fixed point start (steady_state_torch).
    workspace_inputs : (w, r) array, optional
        The inputs of the workspace points: a target then starts from the inputs of its nearest
        trained position, and `prior_weight` > 0 keeps the answer near them (where the forward
        model is accurate) at the price of a little more total tension.
    continuity : float
        Weight of the squared change of each input (over its upper limit) between consecutive
        targets of a path, beside the least-tension term (module doc, step 2; 0: each target alone).

    Raises
    ------
    WorkspaceError
        (from `check_workspace`, `solve`) for a target outside the trained workspace.
    """

    def __init__(self, forward: NarxModel, low: np.ndarray, high: np.ndarray, workspace: np.ndarray,
                 inverse: NarxModel | None = None, settle_steps: int = 30, workspace_tolerance: float = 0.02,
                 workspace_inputs: np.ndarray | None = None, prior_weight: float = 0.0,
                 continuity: float = 0.0) -> None:
        self.forward, self.inverse = forward, inverse
        self.workspace_inputs = None if workspace_inputs is None else np.asarray(workspace_inputs, float)
        self.prior_weight = float(prior_weight)
        if not (np.isfinite(continuity) and continuity >= 0):
            raise ValueError(f"continuity must be >= 0, got {continuity}")
        self.continuity = float(continuity)
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.workspace = np.asarray(workspace, float)
        self.settle_steps = settle_steps
        self.workspace_tolerance = workspace_tolerance
        if forward.spec.nb == 0:
            self.settle_steps = 1  # no feedback: the first output after a full window is the steady state

    # -- forward model pieces ----------------------------------------------------
    def steady_state_torch(self, inputs: torch.Tensor) -> torch.Tensor:
        """(B, r) held inputs -> (B, m) settled forward-model outputs (differentiable). A held input is
        unchanged by the input operators (dead band, play), so it is normalised directly. With output
        feedback: the fixed point y = f(u, .., u, y, .., y) (_fixed_point), started from `settle_steps`
        samples of the held input."""
        model = self.forward
        lag = model.spec.max_lag
        un = (inputs - torch.as_tensor(model.u_norm.mean, dtype=DTYPE)) / torch.as_tensor(model.u_norm.std,
                                                                                               dtype=DTYPE)
        steps = lag + self.settle_steps
        U = un[:, None, :].expand(-1, steps, -1)
        # start the output history at the training mean (normalised 0); it washes out while settling
        Y0 = torch.zeros(inputs.shape[0], lag, model.spec.n_outputs, dtype=DTYPE)
        settled = model.free_run_torch(U, Y0, physical=False)[:, -1]
        if model.spec.nb:
            settled = self._fixed_point(un, settled)
        return settled * torch.as_tensor(model.y_norm.std, dtype=DTYPE) + torch.as_tensor(model.y_norm.mean,
                                                                                          dtype=DTYPE)

    def _fixed_point(self, un: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
        """The forward model's fixed point for each held input (B, r), normalised, from `start` (B, m):
        Newton on g(y) = f(u, y) - y (f the network with every input lag u and every fed-back output y;
        its Jacobian by autograd, per row), then one step through the implicit function theorem so that
        the gradient to u is (I - df/dy)^-1 df/du, the fixed point's own. A row where Newton does not
        converge (FIXED_POINT_TOLERANCE in 2 x FIXED_POINT_ITERATIONS) keeps `start`; a fixed point
        outside the output bounds is clamped to them, as the free run is."""
        from torch.func import jacrev, vmap

        model = self.forward
        lag = model.spec.max_lag

        def f_one(y: torch.Tensor, u: torch.Tensor) -> torch.Tensor:    # (m,), (r,) -> (m,)
            held = u[None, None, :].expand(1, lag + 1, -1)
            return model.net(model.regressors_at(held, [y[None]] * lag, lag))[0]

        jacobian = vmap(jacrev(f_one), in_dims=(0, 0))
        eye = torch.eye(start.shape[1], dtype=DTYPE)
        with torch.no_grad():
            u, y = un.detach(), start.detach().clone()
            for _ in range(2 * FIXED_POINT_ITERATIONS):
                residual = vmap(f_one)(y, u) - y
                if float(residual.abs().max()) < FIXED_POINT_TOLERANCE:
                    break
                y = y - torch.linalg.solve(jacobian(y, u) - eye, residual[..., None])[..., 0]
            residual = vmap(f_one)(y, u) - y
            good = torch.all(torch.isfinite(y), dim=1) & (residual.abs().max(dim=1).values < FIXED_POINT_TOLERANCE)
            y = torch.where(good[:, None], y, start.detach())
            J = jacobian(y, u)
        # the implicit function theorem's step: the value y*, the gradient (I - J)^-1 df/du
        step = torch.linalg.solve(eye - J, (vmap(f_one, in_dims=(0, 0))(y, un) - y)[..., None])[..., 0]
        fixed = y + torch.where(good[:, None], step, start - start.detach())
        if model._yn_bounds is not None:
            fixed = torch.clamp(fixed, model._yn_bounds[0], model._yn_bounds[1])
        return fixed

    def steady_state(self, inputs: np.ndarray) -> np.ndarray:
        """(B, r) or (r,) held inputs -> (B, 3) settled tip positions [m] of the forward model."""
        with torch.no_grad():
            return self.steady_state_torch(torch.as_tensor(np.atleast_2d(inputs), dtype=DTYPE)).numpy()

    def sequence(self, commands: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """Forward free run over a command sequence, starting from rest (held `rest` input)."""
        model = self.forward
        lag = model.spec.max_lag
        start = self.steady_state(rest)[0]
        u = np.vstack([np.repeat(rest[None], lag, axis=0), commands])
        y0 = np.repeat(start[None], lag, axis=0)
        return model.free_run(u, y0)[lag:]

    # -- inverse -------------------------------------------------------------------
    def check_workspace(self, targets: np.ndarray) -> None:
        for k, target in enumerate(targets):
            distance = float(np.min(np.linalg.norm(self.workspace - target, axis=1)))
            if distance > self.workspace_tolerance:
                raise WorkspaceError(f"target {k} {np.round(target, 4).tolist()} m is {distance * 1000:.1f} mm from "
                                     f"the trained workspace (tolerance {self.workspace_tolerance * 1000:.0f} mm)")

    def learned(self, targets: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """The inverse NARX over the targets (or the rest input repeated when there is none)."""
        if self.inverse is None:
            return np.repeat(rest[None], len(targets), axis=0)
        model = self.inverse
        lag = model.spec.max_lag
        hold = np.repeat(targets[:1], lag, axis=0)
        inputs = np.vstack([hold, targets])
        initial = np.repeat(rest[None], lag, axis=0)
        out = model.free_run(inputs, initial)[lag:]
        return np.clip(out, self.low, self.high)

    def nearest_trained_inputs(self, target: np.ndarray) -> np.ndarray | None:
        if self.workspace_inputs is None:
            return None
        return self.workspace_inputs[int(np.argmin(np.linalg.norm(self.workspace - target, axis=1)))]

    def refine(self, targets: np.ndarray, guesses: np.ndarray, tolerance: float, priors=None,
               max_iterations: int = 300, rounds: int = 4, near=None) -> np.ndarray:
        """Each target's least-tension input whose steady state matches it.

        The targets are solved together as one L-BFGS-B problem (the objective is a sum over
        targets, evaluated in one batched pass); a target still missed by more than the
        tolerance is solved again, warm, with the others fixed, for up to `rounds` rounds."""
        targets = np.atleast_2d(np.asarray(targets, float))
        out = np.clip(np.atleast_2d(np.asarray(guesses, float)), self.low, self.high).copy()
        priors = None if priors is None else np.atleast_2d(np.asarray(priors, float))
        todo = np.arange(len(targets))
        for _ in range(rounds):
            out[todo] = self._refine_batch(targets[todo], out[todo], tolerance,
                                           None if priors is None else priors[todo], max_iterations,
                                           None if near is None else np.atleast_2d(near)[todo],
                                           path=(out, todo))
            errors = np.linalg.norm(self.steady_state(out[todo]) - targets[todo], axis=1)
            todo = todo[errors > tolerance]
            if len(todo) == 0:
                break
        return out

    def _path_coupling(self, inputs: torch.Tensor, scale: float) -> torch.Tensor:
        """continuity * sum_k |(T_k - T_k-1) / T_max|^2 over a path's inputs in time order."""
        return self.continuity * torch.sum((torch.diff(inputs, dim=0) / scale) ** 2)

    def _refine_batch(self, targets, guesses, tolerance, priors, max_iterations, near=None,
                      path=None) -> np.ndarray:
        """path: (all the path's inputs, the rows solved here): with `continuity` > 0 the solved rows are
        coupled to their neighbours along the path (the others held at their values)."""
        scale = float(np.max(self.high))
        coupled = None     # (the path's inputs, the rows solved here) as tensors
        if self.continuity > 0 and near is None and path is not None and len(path[0]) > 1:
            coupled = (torch.as_tensor(path[0], dtype=DTYPE), torch.as_tensor(path[1]))
        target_t = torch.as_tensor(targets, dtype=DTYPE)
        weight = 10.0
        prior_t = None if priors is None or self.prior_weight == 0 or near is not None else \
            torch.as_tensor(priors, dtype=DTYPE)
        near_t = None if near is None else torch.as_tensor(near, dtype=DTYPE)
        shape = guesses.shape

        def objective(t: torch.Tensor) -> torch.Tensor:
            position = self.steady_state_torch(t)
            miss = torch.sum((position - target_t) ** 2) / tolerance ** 2
            cost = torch.sum(t) / (shape[1] * scale) if near_t is None else torch.sum(((t - near_t) / scale) ** 2)
            value = cost + weight * miss
            if prior_t is not None:
                value = value + self.prior_weight * torch.sum(((t - prior_t) / scale) ** 2)
            if coupled is not None:
                inputs = coupled[0].index_put((coupled[1],), t)
                value = value + self._path_coupling(inputs, scale)
            return value

        return self._minimise(objective, guesses, max_iterations)

    def sequence_after(self, commands: np.ndarray) -> np.ndarray:
        """Forward free run settled at commands[0]: row k is the position one sample after
        command k was sent."""
        with torch.no_grad():
            return self._sequence_after_torch(torch.as_tensor(commands, dtype=DTYPE)).numpy()

    def _sequence_after_torch(self, commands: torch.Tensor) -> torch.Tensor:
        model = self.forward
        lag = model.spec.max_lag
        un = model.normalised_inputs_torch(commands)   # through the input operators, at rest at commands[0]
        start = self.steady_state_torch(commands[:1])  # (1, m) physical
        y0 = (start - torch.as_tensor(model.y_norm.mean, dtype=DTYPE)) / torch.as_tensor(model.y_norm.std,
                                                                                         dtype=DTYPE)
        U = torch.cat([un[:1].expand(lag, -1), un, un[-1:]], dim=0)
        Y0 = y0.expand(lag, -1)
        return model.free_run_torch(U, Y0)[lag + 1:]

    def refine_sequence(self, targets: np.ndarray, commands: np.ndarray, tolerance: float,
                        max_iterations: int = 200) -> np.ndarray:
        """Commands 1.. refined together for the free run (see the module doc); command 0 kept."""
        if len(targets) < 2:
            return commands
        scale = float(np.max(self.high))
        first = torch.as_tensor(commands[:1], dtype=DTYPE)
        target_t = torch.as_tensor(targets, dtype=DTYPE)
        weight = 10.0
        shape = commands[1:].shape

        def objective(rest: torch.Tensor) -> torch.Tensor:
            inputs = torch.cat([first, rest], dim=0)
            positions = self._sequence_after_torch(inputs)
            miss = torch.sum((positions[1:] - target_t[1:]) ** 2) / tolerance ** 2
            value = torch.sum(rest) / (shape[1] * scale) + weight * miss
            if self.continuity > 0:    # the same coupling along the path as `refine`'s
                value = value + self._path_coupling(inputs, scale)
            return value

        out = commands.copy()
        out[1:] = self._minimise(objective, commands[1:], max_iterations)
        return out

    def _minimise(self, objective, start: np.ndarray, max_iterations: int) -> np.ndarray:
        """L-BFGS-B over inputs of start's shape within the tension limits; objective maps a
        tensor of that shape to a scalar tensor, its gradient comes from autograd."""
        shape = start.shape

        def value_and_gradient(x: np.ndarray):
            t = torch.as_tensor(x.reshape(shape), dtype=DTYPE).requires_grad_(True)
            value = objective(t)
            value.backward()
            return float(value.detach()), t.grad.numpy().reshape(-1).astype(float)

        bounds = list(zip(np.tile(self.low, shape[0]), np.tile(self.high, shape[0])))
        result = minimize(value_and_gradient, np.clip(start, self.low, self.high).reshape(-1), jac=True,
                          method="L-BFGS-B", bounds=bounds, options={"maxiter": max_iterations, "ftol": 1e-12})
        return np.clip(result.x.reshape(shape), self.low, self.high)

    def solve(self, targets: np.ndarray, rest: np.ndarray, refine: bool = True, tolerance: float = 0.001,
              dynamic: bool = False, near: np.ndarray | None = None) -> IkAnswer:
        """near: one input per target; the refinement then finds the input nearest to it (e.g. the
        command that was sent, for an equivalent-input load estimate) instead of the least total
        tension, starting from it."""
        targets = np.atleast_2d(np.asarray(targets, float))
        self.check_workspace(targets)
        commands = self.learned(targets, rest)
        if refine:
            nearest = [self.nearest_trained_inputs(target) for target in targets]
            priors = None if nearest[0] is None else np.array(nearest)
            if near is not None:
                guesses = np.atleast_2d(np.asarray(near, float))
            elif self.inverse is not None:
                guesses = commands               # the learned inverse's answers
            elif priors is not None:
                guesses = priors                 # the inputs of the nearest trained positions
            else:
                guesses = commands
            commands = self.refine(targets, guesses, tolerance, priors=priors, near=near)
        if dynamic and len(targets) > 1:
            if refine:
                commands = self.refine_sequence(targets, commands, tolerance)
            predicted = self.sequence_after(commands)
            return IkAnswer(commands, predicted, np.linalg.norm(predicted - targets, axis=1), refine)
        predicted = self.steady_state(commands)
        return IkAnswer(commands, predicted, np.linalg.norm(predicted - targets, axis=1), refine)
