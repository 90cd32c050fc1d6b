"""NARX models: regressors, the network, one-step and free-run prediction.

y(k) = f( u(k-d), ..., u(k-d-na+1), y(k-1), ..., y(k-nb) )          (paper Eq. 12, form "lagged")

with d the input delay (1: strictly causal, the forward model; 0: the current
input acts, as the inverse model needs). Form "difference" (Eq. 15-17) feeds
the same windows through difference operators, d = 1 - q^-1:
[x(k-1), dx(k-1), d^2 x(k-1), ...], which separates level from rate and
usually conditions training better. Data are standardised with statistics of
the training block (saved with the model); regressors are standardised again
after the transform. f is an MLP (one hidden layer by default) in float64.

With `input_dead_band` m > 0 and `input_play` r > 0 the inputs pass two hysteresis operators before
the regressors, per channel, in this order:

    h(k) = u(k) if |u(k) - h(k-1)| > m else h(k-1)          (dead band: stop within m, else go to the goal)
    p(k) = min(max(p(k-1), h(k) - r), h(k) + r)             (play: Krasnosel'skii & Pokrovskii's hysteron)

h(-1) = p(-1) = u(0) unless given. They are what an AX-12 does between a commanded and an acting
tension (e-Manual, Goal Position and Compliance Margin): the horn holds while the goal is within its
margin (at least half a tick: positions are whole ticks) and otherwise runs to it, and the spool follows
the horn through the gear backlash (a play of half the backlash). Lags of u alone cannot tell the
hidden state (the twin's servos hold a tension up to about a tick, ~10 mN, off the command depending
on the way it came, and its tip moves ~0.3 m/N). The operators' state is carried through every free
run (`input_operators`); a held input gives p = h = u, so steady states are unchanged.
"""
from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass

import numpy as np
import torch
from threadpoolctl import threadpool_limits
from torch import nn

from contarm_model.data import Normaliser

ACTIVATIONS = {"tanh": nn.Tanh, "sigmoid": nn.Sigmoid, "relu": nn.ReLU, "softplus": nn.Softplus, "elu": nn.ELU}
FORMS = ("lagged", "difference")
DTYPE = torch.float64


def limit_threads(n: int) -> None:
    """Compute on n threads: torch's intra-op pool and the BLAS libraries numpy and scipy have
    loaded (OpenBLAS otherwise starts one thread per core; LM's J^T J is a scipy BLAS call)."""
    n = max(1, int(n))
    torch.set_num_threads(n)
    threadpool_limits(limits=n, user_api="blas")


class SpecError(ValueError):
    """A NARX structure that cannot be built (delays, form, layers, activation)."""


# One delay convention for both directions (model.json says it too)
DELAY_CONVENTION = ("na: lags of the model's input u (forward: tensions or ticks, inverse: positions); "
                    "nb: lags of its output y fed back (forward: positions, inverse: tensions or ticks). "
                    "The paper's letters for the forward model; for the inverse the paper swaps them, and "
                    "Ljung's and MATLAB's arx use the reverse (na: output lags, nb: input lags)")


@dataclass(frozen=True)
class NarxSpec:
    """A NARX structure y(k) = f(u(k-d..k-d-na+1), y(k-1..k-nb)), d = `input_delay`.

    `na` counts lags of the model's input u and `nb` lags of its output y, whichever the
    direction (DELAY_CONVENTION): the forward model X(k) = f(T(k-1..k-na), X(k-1..k-nb)) is
    the paper's; its inverse model T(k) = f'(X(k-1..k-nb), T(k-1..k-na)) is here an inverse
    NarxSpec with na = the paper's nb and nb = the paper's na."""
    n_inputs: int
    n_outputs: int
    na: int = 2                 # lags of the input u
    nb: int = 2                 # lags of the output y fed back (0: NFIR, no feedback)
    input_delay: int = 1        # smallest input lag d
    form: str = "lagged"
    hidden: tuple[int, ...] = (10,)
    activation: str = "tanh"
    per_output: bool = False    # one sub-network per output (MISO per axis) instead of one shared
    input_play: float = 0.0     # half-width r of the inputs' play operator [input unit] (module doc); 0: none
    input_dead_band: float = 0.0  # half-width m of the inputs' dead band, before the play [input unit]; 0: none

    def __post_init__(self) -> None:
        if self.n_inputs < 1 or self.n_outputs < 1:
            raise SpecError("need at least one input and one output")
        if self.na < 1 or self.nb < 0:
            raise SpecError(f"need na >= 1 and nb >= 0, got na={self.na}, nb={self.nb}")
        if self.input_delay not in (0, 1):
            raise SpecError("input_delay must be 0 or 1")
        if self.form not in FORMS:
            raise SpecError(f"form must be one of {FORMS}, got {self.form!r}")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise SpecError(f"hidden sizes must be >= 1, got {self.hidden}")
        if self.activation not in ACTIVATIONS:
            raise SpecError(f"activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        if not (math.isfinite(self.input_play) and self.input_play >= 0):
            raise SpecError(f"input_play must be a finite half-width >= 0, got {self.input_play}")
        if not (math.isfinite(self.input_dead_band) and self.input_dead_band >= 0):
            raise SpecError(f"input_dead_band must be a finite half-width >= 0, got {self.input_dead_band}")

    @property
    def n_features(self) -> int:
        return self.n_inputs * self.na + self.n_outputs * self.nb

    @property
    def max_lag(self) -> int:
        """Samples of history a prediction needs."""
        return max(self.input_delay + self.na - 1, self.nb, 1)

    def to_json(self) -> dict:
        data = asdict(self)
        data["hidden"] = list(self.hidden)
        return data

    @classmethod
    def from_json(cls, data: dict) -> "NarxSpec":
        data = dict(data)
        data["hidden"] = tuple(data["hidden"])
        data["per_output"] = bool(data.get("per_output", False))
        data["input_play"] = float(data.get("input_play", 0.0))   # models saved before it had none
        data["input_dead_band"] = float(data.get("input_dead_band", 0.0))
        return cls(**data)


def _scan(u: np.ndarray, initial, step) -> np.ndarray:
    """Each row's output of a hysteresis operator along axis 0 of u (N, channels): state = step(state,
    u[k]), starting from `initial` (None: u[0], the input at rest there)."""
    u = np.asarray(u, float)
    out = np.empty_like(u)
    if not len(u):
        return out
    state = u[0] if initial is None else np.asarray(initial, float)
    for k in range(len(u)):
        state = step(state, u[k])
        out[k] = state
    return out


def _scan_torch(u: torch.Tensor, step) -> torch.Tensor:
    """_scan on a tensor (N, r) or (B, N, r), starting at rest at the first row (differentiable)."""
    batched = u.dim() == 3
    x = u if batched else u[None]
    rows, state = [], x[:, 0]
    for k in range(x.shape[1]):
        state = step(state, x[:, k])
        rows.append(state)
    out = torch.stack(rows, dim=1)
    return out if batched else out[0]


def play_operator(u: np.ndarray, half_width: float, initial=None) -> np.ndarray:
    """The play (backlash) operator along axis 0 of u (N, channels), module doc: each row moves the
    output only as far as keeps it within `half_width` of the input. `initial` (channels,): the output
    before row 0 (None: u[0], the input at rest there)."""
    return _scan(u, initial, lambda p, x: np.minimum(np.maximum(p, x - half_width), x + half_width))


def play_operator_torch(u: torch.Tensor, half_width: float) -> torch.Tensor:
    """play_operator (initial u[0]) on a tensor (N, r) or (B, N, r), differentiable: d p(k) / d u(k) is 1
    while the input pushes the output and 0 inside the play."""
    return _scan_torch(u, lambda p, x: torch.minimum(torch.maximum(p, x - half_width), x + half_width))


def dead_band_operator(u: np.ndarray, half_width: float, initial=None) -> np.ndarray:
    """The dead band (stop-and-go) operator along axis 0 of u (N, channels), module doc: each output
    holds until its input is more than `half_width` from it, then takes the input. `initial`
    (channels,): the output before row 0 (None: u[0])."""
    return _scan(u, initial, lambda h, x: np.where(np.abs(x - h) > half_width, x, h))


def dead_band_operator_torch(u: torch.Tensor, half_width: float) -> torch.Tensor:
    """dead_band_operator (initial u[0]) on a tensor (N, r) or (B, N, r), differentiable: d h(k) / d u(k)
    is 1 on a row where the output takes the input and 0 where it holds."""
    return _scan_torch(u, lambda h, x: torch.where(torch.abs(x - h) > half_width, x, h))


def input_operators(spec: "NarxSpec", u: np.ndarray, state=None) -> tuple[np.ndarray, np.ndarray]:
    """The spec's input hysteresis (dead band, then play; module doc) over u (N, r). `state`: the
    operators' outputs before row 0, (2, r) as [dead band, play], or (r,) for both at that input
    (None: at rest at u[0]). Returns (the played inputs, the state after the last row)."""
    u = np.asarray(u, float)
    if state is None:
        state = np.vstack([u[0], u[0]]) if len(u) else np.zeros((2, u.shape[1]))
    state = np.asarray(state, float)
    if state.shape == (u.shape[1],):
        state = np.vstack([state, state])
    if state.shape != (2, u.shape[1]):
        raise ValueError(f"the input operators' state needs shape (2, {u.shape[1]}), got {state.shape}")
    held = dead_band_operator(u, spec.input_dead_band, state[0]) if spec.input_dead_band > 0 else u
    played = play_operator(held, spec.input_play, state[1]) if spec.input_play > 0 else held
    if not len(u):
        return played, state
    return played, np.vstack([held[-1], played[-1]])


def difference_matrix(n: int) -> np.ndarray:
    """Rows: d^j applied to a window [x(k-1), ..., x(k-n)], j = 0..n-1 (binomial weights)."""
    D = np.zeros((n, n))
    for j in range(n):
        for i in range(j + 1):
            D[j, i] = (-1) ** i * math.comb(j, i)
    return D


@functools.lru_cache(maxsize=None)
def _difference_tensor(n: int) -> torch.Tensor:
    return torch.as_tensor(difference_matrix(n), dtype=DTYPE)


def lag_windows(x: np.ndarray, first_lag: int, n_lags: int, ks: np.ndarray) -> np.ndarray:
    """(len(ks), n_lags, channels): x(k - first_lag - j) for j = 0..n_lags-1."""
    index = ks[:, None] - first_lag - np.arange(n_lags)[None, :]
    return x[index]


def raw_regressors(spec: NarxSpec, u: np.ndarray, y: np.ndarray, ks: np.ndarray) -> np.ndarray:
    """Regressors (before feature standardisation) at sample indices ks >= max_lag."""
    U = lag_windows(u, spec.input_delay, spec.na, ks)          # (n, na, r)
    parts = []
    if spec.form == "difference":
        U = np.einsum("ij,njc->nic", difference_matrix(spec.na), U)
    parts.append(U.reshape(len(ks), -1))
    if spec.nb:
        Y = lag_windows(y, 1, spec.nb, ks)
        if spec.form == "difference":
            Y = np.einsum("ij,njc->nic", difference_matrix(spec.nb), Y)
        parts.append(Y.reshape(len(ks), -1))
    return np.concatenate(parts, axis=1)


def _mlp(spec: NarxSpec, n_out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = spec.n_features
    for size in spec.hidden:
        layers += [nn.Linear(width, size, dtype=DTYPE), ACTIVATIONS[spec.activation]()]
        width = size
    layers.append(nn.Linear(width, n_out, dtype=DTYPE))
    return nn.Sequential(*layers)


class NarxNet(nn.Module):
    """The MLP f: one shared network (`body`), or with per_output one network per output (`heads`)."""

    def __init__(self, spec: NarxSpec) -> None:
        super().__init__()
        if spec.per_output:
            self.heads = nn.ModuleList([_mlp(spec, 1) for _ in range(spec.n_outputs)])
        else:
            self.body = _mlp(spec, spec.n_outputs)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        if hasattr(self, "heads"):
            return torch.cat([head(features) for head in self.heads], dim=1)
        return self.body(features)


class NarxModel:
    """A NARX network with its normalisation: predicts in physical units.

    With an `output_map` (contarm_model.outputmap) the network models the mapped outputs
    (spec.n_outputs of them: an inverse model's section moments), fed back as such; every method
    here still takes and returns physical outputs (tensions), mapped on the way in and out."""

    # a fed-back output saturates this fraction of its training range beyond it (see output_bounds)
    BOUND_MARGIN = 0.1

    def __init__(self, spec: NarxSpec, u_norm: Normaliser, y_norm: Normaliser, f_norm: Normaliser,
                 net: NarxNet | None = None, seed: int = 0, output_bounds=None, output_map=None) -> None:
        self.spec = spec
        self.output_map = output_map
        if output_map is not None and output_map.n_encoded != spec.n_outputs:
            raise SpecError(f"the output map gives {output_map.n_encoded} outputs, the spec has {spec.n_outputs}")
        self.u_norm, self.y_norm, self.f_norm = u_norm, y_norm, f_norm
        self.output_bounds = None
        self._yn_bounds = None
        self.saturated_rows = 0   # of the last free run: rows whose output the bounds clamped
        if output_bounds is not None:
            self.set_output_bounds(*output_bounds)
        if net is None:
            torch.manual_seed(seed)
            net = NarxNet(spec)
        self.net = net
        self._f_mean = torch.as_tensor(f_norm.mean, dtype=DTYPE)
        self._f_std = torch.as_tensor(f_norm.std, dtype=DTYPE)

    @classmethod
    def for_data(cls, spec: NarxSpec, u_train: np.ndarray, y_train: np.ndarray, seed: int = 0,
                 output_map=None) -> "NarxModel":
        """Normalisers fitted on the training block only (y_train physical)."""
        if output_map is not None:
            y_train = output_map.encode(y_train)
        u_train, _ = input_operators(spec, u_train)
        u_norm, y_norm = Normaliser.fit(u_train), Normaliser.fit(y_train)
        ks = np.arange(spec.max_lag, len(u_train))
        f_norm = Normaliser.fit(raw_regressors(spec, u_norm.apply(u_train), y_norm.apply(y_train), ks))
        low, high = np.min(y_train, axis=0), np.max(y_train, axis=0)
        margin = cls.BOUND_MARGIN * (high - low)
        return cls(spec, u_norm, y_norm, f_norm, seed=seed, output_bounds=(low - margin, high + margin),
                   output_map=output_map)

    def set_output_bounds(self, low, high) -> None:
        """Free-run outputs saturate at [low, high] (physical units, mapped ones with an output map;
        the training range plus a margin):
        a model with output feedback never feeds itself values it was not trained on, which is how a
        NARX free run diverges (an inverse model's ReLU network ran off to 1e14 N without it)."""
        low, high = np.asarray(low, float), np.asarray(high, float)
        if low.shape != (self.spec.n_outputs,) or high.shape != low.shape or not np.all(high > low):
            raise ValueError(f"output bounds need {self.spec.n_outputs} values each with high > low")
        self.output_bounds = (low, high)
        self._yn_bounds = (torch.as_tensor(self.y_norm.apply(low), dtype=DTYPE),
                           torch.as_tensor(self.y_norm.apply(high), dtype=DTYPE))

    @property
    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.net.parameters())

    def normalised_outputs(self, y: np.ndarray) -> np.ndarray:
        """Physical outputs as the network sees them: mapped (if so) and normalised."""
        y = np.asarray(y, float)
        return self.y_norm.apply(self.output_map.encode(y) if self.output_map is not None else y)

    def physical_outputs(self, yn: np.ndarray) -> np.ndarray:
        y = self.y_norm.invert(yn)
        return self.output_map.decode(y) if self.output_map is not None else y

    def normalised_inputs(self, u: np.ndarray, input_initial=None) -> np.ndarray:
        """A physical input sequence (N, r) as the network sees it: through the input operators (when
        the spec has them; `input_initial` their state before row 0, input_operators, default at rest
        at u[0]) and normalised."""
        u, _ = input_operators(self.spec, u, input_initial)
        return self.u_norm.apply(u)

    def normalised_inputs_torch(self, u: torch.Tensor) -> torch.Tensor:
        """normalised_inputs on a tensor (N, r) or (B, N, r) of physical inputs, differentiable (the
        operators starting at rest at the first row)."""
        if self.spec.input_dead_band > 0:
            u = dead_band_operator_torch(u, self.spec.input_dead_band)
        if self.spec.input_play > 0:
            u = play_operator_torch(u, self.spec.input_play)
        return (u - torch.as_tensor(self.u_norm.mean, dtype=DTYPE)) / torch.as_tensor(self.u_norm.std, dtype=DTYPE)

    def features(self, u: np.ndarray, y: np.ndarray, ks: np.ndarray) -> torch.Tensor:
        raw = raw_regressors(self.spec, self.normalised_inputs(u), self.normalised_outputs(y), ks)
        return torch.as_tensor(self.f_norm.apply(raw), dtype=DTYPE)

    def training_arrays(self, u: np.ndarray, y: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """(features, normalised targets) for series-parallel training on a block."""
        ks = np.arange(self.spec.max_lag, len(u))
        target = torch.as_tensor(self.normalised_outputs(y)[ks], dtype=DTYPE)
        return self.features(u, y, ks), target

    # -- prediction ----------------------------------------------------------
    def one_step(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Series-parallel: each y(k) from measured past outputs. Rows < max_lag are copied."""
        ks = np.arange(self.spec.max_lag, len(u))
        out = np.array(y, float, copy=True)
        with torch.no_grad():
            z = self.net(self.features(u, y, ks)).numpy()
        out[ks] = self.physical_outputs(z)
        return out

    def free_run(self, u: np.ndarray, y_initial: np.ndarray, input_initial=None) -> np.ndarray:
        """Parallel: the model's own past outputs fed back; y_initial gives the first max_lag outputs;
        input_initial the input operators' state before row 0 (normalised_inputs)."""
        with torch.no_grad():
            yn = self.free_run_torch(torch.as_tensor(self.normalised_inputs(u, input_initial), dtype=DTYPE),
                                     torch.as_tensor(self.normalised_outputs(y_initial), dtype=DTYPE),
                                     physical=False).numpy()
        return self.physical_outputs(yn)

    def free_run_torch(self, un: torch.Tensor, yn_initial: torch.Tensor, physical: bool = True) -> torch.Tensor:
        """Differentiable free run on normalised data. un: (N, r) or (B, N, r); yn_initial:
        (>= max_lag, m) or (B, >= max_lag, m). Returns outputs for all N rows."""
        batched = un.dim() == 3
        if not batched:
            un, yn_initial = un[None], yn_initial[None]
        spec = self.spec
        B, N, _ = un.shape
        lag = spec.max_lag
        self.saturated_rows = 0   # rows (of all B runs) whose output hit the bounds and was clamped
        outputs = [yn_initial[:, k] for k in range(lag)]
        if spec.nb == 0 and N > lag:
            # no output feedback: every row's regressor is known up front, one batched pass
            ks = torch.arange(lag, N)
            window_u = torch.stack([un[:, ks - spec.input_delay - j] for j in range(spec.na)], dim=2)  # (B,K,na,r)
            if spec.form == "difference":
                window_u = torch.einsum("ij,bkjc->bkic", torch.as_tensor(difference_matrix(spec.na), dtype=DTYPE),
                                        window_u)
            feats = (window_u.reshape(B * len(ks), -1) - self._f_mean) / self._f_std
            rows = self.net(feats).reshape(B, len(ks), -1)
            yn = torch.cat([torch.stack(outputs, dim=1), rows], dim=1) if lag else rows
            return self._physical(yn, physical, batched)
        for k in range(lag, N):
            out = self.net(self.regressors_at(un, outputs, k))
            if self._yn_bounds is not None:
                clamped = torch.clamp(out, self._yn_bounds[0], self._yn_bounds[1])
                self.saturated_rows += int(torch.any(clamped != out, dim=1).sum())
                out = clamped
            outputs.append(out)
        return self._physical(torch.stack(outputs, dim=1), physical, batched)

    def regressors_at(self, un: torch.Tensor, outputs: list, k: int) -> torch.Tensor:
        """The standardised regressor rows (B, n_features) of sample k of a free run: inputs from un
        (B, N, r), fed-back outputs from `outputs` (one (B, m) tensor per sample before k, normalised)."""
        spec = self.spec
        B = un.shape[0]
        window_u = torch.stack([un[:, k - spec.input_delay - j] for j in range(spec.na)], dim=1)  # (B, na, r)
        if spec.form == "difference":
            window_u = torch.einsum("ij,bjc->bic", _difference_tensor(spec.na), window_u)
        parts = [window_u.reshape(B, -1)]
        if spec.nb:
            window_y = torch.stack([outputs[k - 1 - j] for j in range(spec.nb)], dim=1)      # (B, nb, m)
            if spec.form == "difference":
                window_y = torch.einsum("ij,bjc->bic", _difference_tensor(spec.nb), window_y)
            parts.append(window_y.reshape(B, -1))
        return (torch.cat(parts, dim=1) - self._f_mean) / self._f_std

    def feedback_derivative(self) -> torch.Tensor:
        """d regressors / d fed-back outputs: (n_outputs * nb, nb, n_outputs), entry [i m + c, j, c] =
        D[i, j] / std, the derivative of the standardised feedback regressor (i, c) to y(k-1-j) channel c
        (D the identity for the lagged form, the difference matrix otherwise; zero across channels)."""
        spec = self.spec
        m, nb = spec.n_outputs, spec.nb
        D = difference_matrix(nb) if spec.form == "difference" else np.eye(nb)
        std = self._f_std[spec.n_inputs * spec.na:].reshape(nb, m)
        G = torch.zeros(nb * m, nb, m, dtype=DTYPE)
        for i in range(nb):
            for c in range(m):
                G[i * m + c, :, c] = torch.as_tensor(D[i], dtype=DTYPE) / std[i, c]
        return G

    def _physical(self, yn: torch.Tensor, physical: bool, batched: bool) -> torch.Tensor:
        if physical and self.output_map is not None:
            raise SpecError("free_run_torch gives mapped outputs only (physical=False); free_run maps them back")
        if physical:
            yn = yn * torch.as_tensor(self.y_norm.std, dtype=DTYPE) + torch.as_tensor(self.y_norm.mean, dtype=DTYPE)
        return yn if batched else yn[0]
