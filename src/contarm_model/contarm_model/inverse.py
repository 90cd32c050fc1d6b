"""Inverse kinematics from the identified models.

1. The learned inverse NARX runs over the target sequence (its own tension
   estimates fed back) and gives a first answer.
2. Refinement: for each target, the forward model's steady state g(T) (the
   input held until the NARX settles) is matched to the target, within the
   tension limits, with the least total tension: minimise
   sum(T)/(n T_max) + w |g(T) - target|^2 / tol^2 over T in [T_min, T_max]
   (L-BFGS-B, gradients by torch autograd), warm-started from step 1 or the
   previous target. Every answer carries its predicted position error.
A target far from every position seen in training is refused: the models
know nothing there.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import minimize

from contarm_model.narx import DTYPE, NarxModel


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
    predicted: np.ndarray     # (n, 3) forward-model steady state of each command
    errors: np.ndarray        # (n,) |predicted - target| [m]
    refined: bool


class InverseKinematics:
    def __init__(self, forward: NarxModel, low: np.ndarray, high: np.ndarray, workspace: np.ndarray,
                 inverse: NarxModel | None = None, settle_steps: int = 30, workspace_tolerance: float = 0.02,
                 workspace_tensions: np.ndarray | None = None, prior_weight: float = 0.0) -> None:
        """workspace_tensions: the inputs of the workspace points; with them a target starts from
        the inputs of its nearest trained position, and prior_weight > 0 keeps the answer near them
        (where the forward model is accurate) at the price of a little more total tension."""
        self.forward, self.inverse = forward, inverse
        self.workspace_tensions = None if workspace_tensions is None else np.asarray(workspace_tensions, float)
        self.prior_weight = float(prior_weight)
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.workspace = np.asarray(workspace, float)
        self.settle_steps = settle_steps
        self.workspace_tolerance = workspace_tolerance
        if forward.spec.nb == 0:
            self.settle_steps = forward.spec.max_lag + 1  # no feedback: settles once the window is full

    # -- forward model pieces ----------------------------------------------------
    def steady_state_torch(self, tensions: torch.Tensor) -> torch.Tensor:
        """(B, r) held inputs -> (B, m) settled forward-model outputs (differentiable)."""
        model = self.forward
        lag = model.spec.max_lag
        un = (tensions - torch.as_tensor(model.u_norm.mean, dtype=DTYPE)) / torch.as_tensor(model.u_norm.std,
                                                                                               dtype=DTYPE)
        steps = lag + self.settle_steps
        U = un[:, None, :].expand(-1, steps, -1)
        # start the output history at the training mean (normalised 0); it washes out while settling
        Y0 = torch.zeros(tensions.shape[0], lag, model.spec.n_outputs, dtype=DTYPE)
        return model.free_run_torch(U, Y0)[:, -1]

    def steady_state(self, tensions: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.steady_state_torch(torch.as_tensor(np.atleast_2d(tensions), dtype=DTYPE)).numpy()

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
        if self.workspace_tensions is None:
            return None
        return self.workspace_tensions[int(np.argmin(np.linalg.norm(self.workspace - target, axis=1)))]

    def refine(self, target: np.ndarray, guess: np.ndarray, tolerance: float, prior=None) -> np.ndarray:
        scale = float(np.max(self.high))
        target_t = torch.as_tensor(target, dtype=DTYPE)
        weight = 10.0
        prior_t = None if prior is None or self.prior_weight == 0 else torch.as_tensor(prior, dtype=DTYPE)

        def objective(x: np.ndarray):
            t = torch.as_tensor(x, dtype=DTYPE).requires_grad_(True)
            position = self.steady_state_torch(t[None])[0]
            miss = torch.sum((position - target_t) ** 2) / tolerance ** 2
            value = torch.sum(t) / (len(x) * scale) + weight * miss
            if prior_t is not None:
                value = value + self.prior_weight * torch.sum(((t - prior_t) / scale) ** 2)
            value.backward()
            return float(value.detach()), t.grad.numpy().astype(float)

        result = minimize(objective, np.clip(guess, self.low, self.high), jac=True, method="L-BFGS-B",
                          bounds=list(zip(self.low, self.high)), options={"maxiter": 300, "ftol": 1e-12})
        return np.clip(result.x, self.low, self.high)

    def solve(self, targets: np.ndarray, rest: np.ndarray, refine: bool = True, tolerance: float = 0.001) -> IkAnswer:
        targets = np.atleast_2d(np.asarray(targets, float))
        self.check_workspace(targets)
        commands = self.learned(targets, rest)
        if refine:
            previous = None
            for k, target in enumerate(targets):
                nearest = self.nearest_trained_inputs(target)
                if self.inverse is not None:
                    guess = commands[k]          # the learned inverse's answer
                elif nearest is not None:
                    guess = nearest              # the inputs of the nearest trained position
                else:
                    guess = commands[k] if previous is None else previous
                commands[k] = previous = self.refine(target, guess, tolerance, prior=nearest)
        predicted = self.steady_state(commands)
        return IkAnswer(commands, predicted, np.linalg.norm(predicted - targets, axis=1), refine)
