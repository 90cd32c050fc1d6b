"""Training NARX networks: Levenberg-Marquardt (series-parallel and simulation error), Adam.

Levenberg-Marquardt as MATLAB's trainlm does it: minimise the sum of squared
one-step errors e(w); each epoch forms the Jacobian J = de/dw, then tries steps
(J^T J + mu I) dw = -J^T e, multiplying mu by mu_inc until the error falls and
by mu_dec after a success; it stops at `epochs`, mu > mu_max, a vanishing
gradient, or after `max_fail` epochs without a better validation error, and
keeps the weights of the best validation error. The validation error is a
callback, so it can be the free-run error. Simulation-error training
(train_simulation_error) runs the same loop on the free-run errors of windows
of the data, with the trajectories' Jacobian by forward sensitivities.

Why our own LM: scipy's MINPACK `lm` re-forms the Jacobian by finite
differences and took 0.31 s per evaluation on this problem size, and no
maintained torch LM package offers validation stopping with an autograd
Jacobian; the loop is short and each step is a Cholesky solve of a P x P system.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.linalg.blas import dsyrk
from torch.func import functional_call, jacrev, vmap

from contarm_model.narx import ACTIVATIONS, DTYPE, NarxModel


@dataclass
class TrainResult:
    epochs: int
    train_mse: float
    validation_error: float
    stop_reason: str
    seconds: float
    history: list = field(default_factory=list)   # (epoch, train mse, validation error, mu)
    best_weights: object = None                   # flat weights of the best validation error (LM loops)


class _EarlyStopping:
    """Best validation error so far, a snapshot of the weights that gave it, and the count
    of validation checks without improvement; `check` says whether to stop."""

    def __init__(self, value: float, snapshot, max_fail: int, ties_improve: bool = False) -> None:
        self.value, self.snapshot, self.max_fail, self.ties_improve = value, snapshot, max_fail, ties_improve
        self.fails = 0

    def check(self, value: float, take_snapshot: Callable[[], object]) -> bool:
        if value < self.value or (self.ties_improve and value == self.value):
            self.value, self.snapshot, self.fails = value, take_snapshot(), 0
            return False
        self.fails += 1
        return self.fails >= self.max_fail


def _state(net: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in net.state_dict().items()}


def _flat(params: dict[str, torch.Tensor]) -> torch.Tensor:
    return torch.cat([p.reshape(-1) for p in params.values()])


def _unflat(vector: torch.Tensor, like: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    out, start = {}, 0
    for name, p in like.items():
        out[name] = vector[start:start + p.numel()].reshape(p.shape)
        start += p.numel()
    return out


def _activation_derivative(layer: torch.nn.Module, pre: torch.Tensor, post: torch.Tensor) -> torch.Tensor:
    if isinstance(layer, torch.nn.Tanh):
        return 1.0 - post * post
    if isinstance(layer, torch.nn.Sigmoid):
        return post * (1.0 - post)
    if isinstance(layer, torch.nn.ReLU):
        return (pre > 0).to(pre.dtype)
    if isinstance(layer, torch.nn.Softplus):
        return torch.sigmoid(pre)
    if isinstance(layer, torch.nn.ELU):
        return torch.where(pre > 0, torch.ones_like(pre), post + 1.0)
    raise TypeError(f"no derivative for {type(layer).__name__}")


def _mlp_layers(net: torch.nn.Module) -> list | None:
    """The layers of a Sequential MLP of Linear and elementwise activation layers (a NarxNet's body
    counts), or None for any other architecture."""
    layers = list(net) if isinstance(net, torch.nn.Sequential) else (list(net.body) if hasattr(net, "body") else None)
    if not layers or not all(isinstance(l, torch.nn.Linear) or type(l) in ACTIVATIONS.values() for l in layers):
        return None
    return layers


def mlp_jacobians(layers: list, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(outputs (N, m), Jacobian to the parameters (N, m, P) in named_parameters order, Jacobian to
    the inputs (N, m, n)) of an MLP's layers (_mlp_layers), by back-propagating each output's unit
    vector through the batch (reverse mode, by hand: one backward pass per output, not per row)."""
    with torch.no_grad():
        linear_inputs, activations = {}, {}
        h = x
        for index, layer in enumerate(layers):
            if isinstance(layer, torch.nn.Linear):
                linear_inputs[index] = h
                h = layer(h)
            else:
                pre = h
                h = layer(h)
                activations[index] = (pre, h)
        n, m = x.shape[0], h.shape[1]
        delta = torch.eye(m, dtype=x.dtype).expand(n, m, m).clone()  # d output_i / d (layer output)
        grads = {}
        for index in range(len(layers) - 1, -1, -1):
            layer = layers[index]
            if isinstance(layer, torch.nn.Linear):
                a = linear_inputs[index]
                grads[index] = ((delta[:, :, :, None] * a[:, None, None, :]).reshape(n, m, -1), delta)
                delta = delta @ layer.weight
            else:
                pre, post = activations[index]
                delta = delta * _activation_derivative(layer, pre, post)[:, None, :]
        parts = []
        for index in sorted(grads):
            parts += list(grads[index])
        return h, torch.cat(parts, dim=2), delta


def mlp_jacobian(net: torch.nn.Module, x: torch.Tensor) -> torch.Tensor | None:
    """Per-sample Jacobian (N, m, P) of an MLP (mlp_jacobians), None for any other architecture
    (then torch.func is used)."""
    layers = _mlp_layers(net)
    return None if layers is None else mlp_jacobians(layers, x)[1]


def narx_jacobians(net: torch.nn.Module, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """mlp_jacobians of a NarxNet, shared (`body`) or one network per output (`heads`: each output
    depends on its own head's parameters only, so its rows of the parameter Jacobian are zero
    outside that head's columns)."""
    if not hasattr(net, "heads"):
        layers = _mlp_layers(net)
        if layers is None:
            raise TypeError("simulation-error training needs an MLP of Linear and activation layers")
        return mlp_jacobians(layers, x)
    outs, blocks, inputs = [], [], []
    for head in net.heads:
        out, jw, jx = mlp_jacobians(list(head), x)
        outs.append(out)
        blocks.append(jw)
        inputs.append(jx)
    n, m = x.shape[0], len(blocks)
    widths = [b.shape[2] for b in blocks]
    jw = torch.zeros(n, m, sum(widths), dtype=x.dtype)
    start = 0
    for k, block in enumerate(blocks):
        jw[:, k:k + 1, start:start + widths[k]] = block
        start += widths[k]
    return torch.cat(outs, dim=1), jw, torch.cat(inputs, dim=1)


def gram(J: torch.Tensor) -> torch.Tensor:
    """J^T J by BLAS dsyrk, the symmetric rank-k update: half the multiply-adds of a general
    product (5400 x 561 on one core: 36 ms against 81 ms for torch's J.T @ J), then mirrored."""
    lower = torch.from_numpy(dsyrk(1.0, J.detach().numpy().T, trans=0, lower=1))
    return torch.tril(lower) + torch.tril(lower, -1).T


def train_lm(model: NarxModel, features: torch.Tensor, targets: torch.Tensor,
             validation: Callable[[], float], epochs: int = 1000, mu: float = 1e-3, mu_dec: float = 0.1,
             mu_inc: float = 10.0, mu_max: float = 1e10, max_fail: int = 6, min_grad: float = 1e-10,
             weight_decay: float = 0.0, time_limit: float | None = None,
             progress: Callable[[int, float, float, float], None] | None = None,
             head_validation: Callable[[int], float] | None = None, restarts: int = 1,
             seed: int = 0) -> TrainResult:
    """Levenberg-Marquardt on the model's network (module doc: algorithm and stop criteria).

    A per-output network (spec.per_output) trains each head on its own output column, with
    its own damping and its own validation stop (`head_validation(k)`): the heads share no
    weights, so each is an independent MISO problem, with a P x P system a third the size of
    the shared one's. With restarts > 1 each head is trained from that many initialisations
    (seeded) and the one with the best validation error is kept.

    Parameters
    ----------
    model : NarxModel
        Trained in place; its best-validation weights are kept.
    features, targets : torch.Tensor
        (N, n_features) normalised regressors and (N, n_outputs) normalised targets.
    validation : callable () -> float
        The validation error of the current weights (early stopping).
    epochs, max_fail, min_grad, time_limit
        Stops: epochs run, validation checks without improvement, gradient norm, seconds.
    mu, mu_dec, mu_inc, mu_max
        LM damping: start, factors after a good and a bad step, the largest before stopping.
    weight_decay : float
        Ridge term lambda |w|^2 added to the squared error.
    progress : callable (epoch, train mse, validation error, mu), optional
    head_validation : callable (k) -> float, optional
        Validation error of head k alone (per-output networks).
    restarts, seed : int
        Initialisations per head and the seed of the first.

    Returns
    -------
    TrainResult
        Epochs, final training MSE, best validation error, why it stopped, seconds, history.
    """
    net = model.net
    if not hasattr(net, "heads"):
        return _train_lm_module(net, features, targets, validation, epochs, mu, mu_dec, mu_inc, mu_max, max_fail,
                                min_grad, weight_decay, time_limit, progress)
    started = time.perf_counter()
    results = []
    for k, head in enumerate(net.heads):
        check = (lambda k=k: head_validation(k)) if head_validation else validation
        best = None
        for attempt in range(max(1, restarts)):
            if attempt:
                torch.manual_seed(seed + 1000 * attempt + k)
                for layer in head:
                    if isinstance(layer, torch.nn.Linear):
                        layer.reset_parameters()
            result = _train_lm_module(head, features, targets[:, k:k + 1], check, epochs, mu, mu_dec, mu_inc,
                                      mu_max, max_fail, min_grad, weight_decay, time_limit, progress)
            if best is None or result.validation_error < best[0].validation_error:
                best = (result, _state(head))
        head.load_state_dict(best[1])
        results.append(best[0])
    history = [row for r in results for row in r.history]
    return TrainResult(max(r.epochs for r in results), float(np.mean([r.train_mse for r in results])), validation(),
                       ",".join(r.stop_reason for r in results), time.perf_counter() - started, history)


def _train_lm_module(net: torch.nn.Module, features: torch.Tensor, targets: torch.Tensor,
             validation: Callable[[], float], epochs: int = 1000, mu: float = 1e-3, mu_dec: float = 0.1,
             mu_inc: float = 10.0, mu_max: float = 1e10, max_fail: int = 6, min_grad: float = 1e-10,
             weight_decay: float = 0.0, time_limit: float | None = None,
             progress: Callable[[int, float, float, float], None] | None = None) -> TrainResult:
    """weight_decay: lambda of the objective sum(e^2) + lambda |w|^2 (a ridge term, as in
    MATLAB's regularised performance), solved with (J^T J + (lambda + mu) I) dw = -(J^T e + lambda w)."""
    params = {n: p.detach().clone() for n, p in net.named_parameters()}
    n_rows = features.shape[0] * targets.shape[1]

    def predict_one(flat_w: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        return functional_call(net, _unflat(flat_w, params), (x[None],))[0]

    per_sample_jacobian = vmap(jacrev(predict_one), in_dims=(None, 0))

    def errors(flat_w: torch.Tensor) -> torch.Tensor:
        return (functional_call(net, _unflat(flat_w, params), (features,)) - targets).reshape(-1)

    def load(flat_w: torch.Tensor) -> None:
        with torch.no_grad():
            for name, value in _unflat(flat_w, params).items():
                net.get_parameter(name).copy_(value)

    def jacobian(flat_w: torch.Tensor) -> tuple[torch.Tensor, None]:
        fast = mlp_jacobian(net, features)  # the net holds flat_w already (see load)
        return (fast if fast is not None else per_sample_jacobian(flat_w, features)).reshape(n_rows, -1), None

    return _levenberg_marquardt(_flat(params), errors, jacobian, load, validation, epochs, mu, mu_dec, mu_inc,
                                mu_max, max_fail, min_grad, weight_decay, time_limit, progress)


def _levenberg_marquardt(w: torch.Tensor, errors: Callable[[torch.Tensor], torch.Tensor],
                         jacobian: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor | None]],
                         load: Callable[[torch.Tensor], None], validation: Callable[[], float], epochs: int,
                         mu: float, mu_dec: float, mu_inc: float, mu_max: float, max_fail: int, min_grad: float,
                         weight_decay: float, time_limit: float | None, progress,
                         keep_best: bool = True) -> TrainResult:
    """The LM loop (module doc) on flat weights w: `errors(w)` the residual vector, `jacobian(w)` its
    Jacobian and the residuals at w if it computed them on the way (None: the loop's are current);
    the model holds w when it is called (see `load`). It ends holding the best validation weights
    (`keep_best`) or the last ones; either way the result carries the best (`best_weights`)."""
    started = time.perf_counter()
    decay = float(weight_decay)

    def objective(err: torch.Tensor, flat_w: torch.Tensor) -> float:
        return float(err @ err) + decay * float(flat_w @ flat_w)

    with torch.no_grad():
        e = errors(w)
    n_rows = e.numel()
    sse = objective(e, w)
    load(w)
    best = _EarlyStopping(validation(), w.clone(), max_fail, ties_improve=True)  # ties: lower training error
    history = [(0, sse / n_rows, best.value, mu)]
    reason = "epochs"
    epoch = 0
    eye = torch.eye(w.numel(), dtype=DTYPE)
    for epoch in range(1, epochs + 1):
        J, at_w = jacobian(w)
        if at_w is not None:
            e = at_w
        JtJ = gram(J)
        g = J.T @ e + decay * w
        if float(g.abs().max()) < min_grad:
            reason = "gradient"
            break
        improved = False
        while mu <= mu_max:
            try:
                L = torch.linalg.cholesky(JtJ + (mu + decay) * eye)
                step = -torch.cholesky_solve(g[:, None], L)[:, 0]
            except RuntimeError:  # not positive definite at this mu
                mu *= mu_inc
                continue
            w_new = w + step
            with torch.no_grad():
                e_new = errors(w_new)
            sse_new = objective(e_new, w_new)
            if sse_new < sse and math.isfinite(sse_new):
                w, e, sse = w_new, e_new, sse_new
                mu *= mu_dec
                improved = True
                break
            mu *= mu_inc
        if not improved:
            reason = "mu_max"
            break
        load(w)
        val = validation()
        history.append((epoch, sse / n_rows, val, mu))
        if progress:
            progress(epoch, sse / n_rows, val, mu)
        if best.check(val, w.clone):
            reason = "validation"
            break
        if time_limit is not None and time.perf_counter() - started > time_limit:
            reason = "time"
            break
    load(best.snapshot if keep_best else w)
    return TrainResult(epoch, history[-1][1], best.value, reason, time.perf_counter() - started, history,
                       best_weights=best.snapshot)


def train_adam(model: NarxModel, features: torch.Tensor, targets: torch.Tensor, validation: Callable[[], float],
               epochs: int = 2000, lr: float = 3e-3, batch: int = 512, max_fail: int = 50, seed: int = 0,
               time_limit: float | None = None, progress=None) -> TrainResult:
    """Mini-batch Adam on the one-step error, validation every epoch, best weights kept."""
    net = model.net
    optimiser = torch.optim.Adam(net.parameters(), lr=lr)
    generator = torch.Generator().manual_seed(seed)
    started = time.perf_counter()
    best = _EarlyStopping(validation(), _state(net), max_fail)
    history, reason, epoch, mse = [], "epochs", 0, math.nan
    for epoch in range(1, epochs + 1):
        order = torch.randperm(features.shape[0], generator=generator)
        total = 0.0
        for start in range(0, len(order), batch):
            idx = order[start:start + batch]
            optimiser.zero_grad()
            loss = torch.mean((net(features[idx]) - targets[idx]) ** 2)
            loss.backward()
            optimiser.step()
            total += float(loss) * len(idx)
        mse = total / len(order)
        val = validation()
        history.append((epoch, mse, val, lr))
        if progress:
            progress(epoch, mse, val, lr)
        if best.check(val, lambda: _state(net)):
            reason = "validation"
            break
        if time_limit is not None and time.perf_counter() - started > time_limit:
            reason = "time"
            break
    net.load_state_dict(best.snapshot)
    return TrainResult(epoch, mse, best.value, reason, time.perf_counter() - started, history)


def simulation_windows(model: NarxModel, u: np.ndarray, y: np.ndarray, horizon: int) -> tuple[torch.Tensor, ...]:
    """Consecutive windows of a block for simulation-error training: (U (B, lag + H, r), Y (B, lag + H, m)),
    normalised, each window's first `lag` outputs the measured ones it starts from (its initial state) and
    its next H the outputs to simulate; H = min(horizon, what the block holds)."""
    lag = model.spec.max_lag
    un = torch.as_tensor(model.normalised_inputs(u), dtype=DTYPE)   # the input operators' state carried through
    yn = torch.as_tensor(model.normalised_outputs(y), dtype=DTYPE)
    H = min(int(horizon), len(u) - lag)
    if H < 1:
        raise ValueError(f"the training block ({len(u)} samples) is shorter than the model's lags ({lag})")
    starts = range(0, len(u) - lag - H + 1, H)
    return (torch.stack([un[s:s + lag + H] for s in starts]), torch.stack([yn[s:s + lag + H] for s in starts]))


def simulate_with_sensitivities(model: NarxModel, U: torch.Tensor, Y: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """The free run of every window and its Jacobian to the weights by forward sensitivities:

        S(k) = d yhat(k) / d w = df/dw + sum_j df/dy(k-1-j) S(k-1-j)

    (S zero on the measured initial rows, and on an output the bounds clamped). Returns (predicted
    (B, H, m), S (B, H, m, P)), normalised, P in named_parameters order."""
    lag = model.spec.max_lag
    B, total, m = Y.shape
    nu = model.spec.n_inputs * model.spec.na
    G = model.feedback_derivative() if model.spec.nb else None
    outputs = [Y[:, k] for k in range(lag)]
    n_params = model.n_parameters
    sensitivities = [torch.zeros(B, m, n_params, dtype=DTYPE) for _ in range(lag)]
    bounds = model._yn_bounds
    with torch.no_grad():
        for k in range(lag, total):
            out, S, d_inputs = narx_jacobians(model.net, model.regressors_at(U, outputs, k))
            if G is not None:
                # d out / d y(k-1-j): (B, nb, m, m) through the feedback regressors
                A = torch.einsum("bmf,fjc->bjmc", d_inputs[:, :, nu:], G)
                for j in range(model.spec.nb):
                    S = S + A[:, j] @ sensitivities[k - 1 - j]
            if bounds is not None:
                clamped = torch.clamp(out, bounds[0], bounds[1])
                S = torch.where((clamped != out)[:, :, None], torch.zeros((), dtype=DTYPE), S)
                out = clamped
            outputs.append(out)
            sensitivities.append(S)
    return torch.stack(outputs[lag:], dim=1), torch.stack(sensitivities[lag:], dim=1)


def horizon_schedule(horizon: int, lag: int, first: int = 10) -> list[int]:
    """The growing window lengths of simulation-error training: `first` samples (at least the lags),
    then three times longer each stage while under half of `horizon`, then `horizon` (e.g. 10, 30, 100)."""
    horizon = int(horizon)
    stages, h = [], max(int(first), lag + 1)
    while h < horizon / 2:
        stages.append(h)
        h *= 3
    return stages + [horizon]


def train_simulation_error(model: NarxModel, u: np.ndarray, y: np.ndarray, validation: Callable[[], float],
                           horizon: int = 100, epochs: int = 100, mu: float = 1e-3, max_fail: int = 6,
                           weight_decay: float = 0.0, time_limit: float | None = None,
                           progress=None) -> TrainResult:
    """Simulation-error (parallel, output-error) training by Levenberg-Marquardt: minimise the free-run
    error of consecutive windows, each started from the measured outputs before it (truncated
    simulation; simulation_windows), with the Jacobian of the simulated trajectories by forward
    sensitivities (simulate_with_sensitivities). Starts from the model's weights (the series-parallel
    fit), stops as train_lm does, with `validation` (the free-run error) as the stop criterion, and
    keeps the weights of the best validation error, the start's included.

    Two routes from that start, the better validation kept: the full windows at once, and windows
    that grow in stages (horizon_schedule: 10, 30, 100 samples for horizon 100, each stage started from
    the last one's weights, most of the epochs in the last). A series-parallel start whose free run
    runs away (an oversampled system: its regressors nearly collinear) saturates within a long window,
    where the sensitivities vanish (clamped outputs); short windows still see the error grow and pull
    the feedback back to stable first (multiple shooting's usual remedy). On noisy data the direct
    route is often a little better (the short windows fit the noise), hence both. `epochs` in all,
    half each (all to the direct route when they are too few to share)."""
    net = model.net
    lag = model.spec.max_lag
    params = {n: p.detach().clone() for n, p in net.named_parameters()}

    def load(flat_w: torch.Tensor) -> None:
        with torch.no_grad():
            for name, value in _unflat(flat_w, params).items():
                net.get_parameter(name).copy_(value)

    started = time.perf_counter()
    start = _flat(params)
    full = min(int(horizon), len(u) - lag)
    schedule = horizon_schedule(full, lag)
    routes = [[full]] + ([schedule] if len(schedule) > 1 and epochs >= 2 * len(schedule) else [])
    history, total_epochs, result = [], 0, None
    best_value, best_weights = math.inf, start.clone()
    for index, route in enumerate(routes):
        w, route_epochs = start.clone(), 0
        allowance = epochs - epochs // 2 if len(routes) > 1 and index == 0 else epochs - total_epochs
        for stage, h in enumerate(route):
            U, Y = simulation_windows(model, u, y, h)

            def errors(flat_w: torch.Tensor, U=U, Y=Y) -> torch.Tensor:
                load(flat_w)
                with torch.no_grad():
                    return (model.free_run_torch(U, Y[:, :lag], physical=False)[:, lag:] - Y[:, lag:]).reshape(-1)

            def jacobian(flat_w: torch.Tensor, U=U, Y=Y) -> tuple[torch.Tensor, torch.Tensor]:
                load(flat_w)
                predicted, S = simulate_with_sensitivities(model, U, Y)
                return S.reshape(-1, S.shape[-1]), (predicted - Y[:, lag:]).reshape(-1)

            budget = allowance - route_epochs if stage == len(route) - 1 else max(1, allowance // 5)
            left = None if time_limit is None else max(0.0, time_limit - (time.perf_counter() - started))
            # a stage hands its last weights on (a step toward the long windows' problem, which may not yet
            # show on the free-run validation); the best validation of every stage is kept
            result = _levenberg_marquardt(w, errors, jacobian, load, validation, max(1, budget), mu, 0.1, 10.0,
                                          1e10, max_fail, 1e-10, weight_decay, left, progress, keep_best=False)
            if result.validation_error < best_value:
                best_value, best_weights = result.validation_error, result.best_weights
            w = _flat({n: p.detach().clone() for n, p in net.named_parameters()})
            history += [(total_epochs + e, mse, val, m) for e, mse, val, m in result.history]
            total_epochs += result.epochs
            route_epochs += result.epochs
            if result.stop_reason == "time" or route_epochs >= allowance:
                break
        if result.stop_reason == "time":
            break
    load(best_weights)
    result.epochs, result.history = total_epochs, history
    result.seconds = time.perf_counter() - started
    result.validation_error, result.best_weights = best_value, best_weights
    return result
