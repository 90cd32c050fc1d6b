"""A Duffing oscillator driven by a random-phase multisine: a standard nonlinear identification benchmark.

    x'' + 2 zeta w0 x' + w0^2 (x + k3 x^3) = w0^2 g u(t)

the electronic Duffing oscillator of the "Silverbox" benchmark (Wigren & Schoukens, 2013) in
normalised form: u in V, x in V, a hardening cubic spring k3 [1/V^2] and a light damping (zeta = 0.05,
so a model's free run has a lightly damped resonance to get right). The input is a random-phase
multisine (Pintelon & Schoukens, "System Identification: A Frequency Domain Approach", 2012, Sec. 2.5):
equal amplitudes on the lines f_min..f_max of a period of `period_s`, phases uniform in [0, 2 pi) from
the seed, scaled to `input_rms`. The ODE is solved by scipy (DOP853, rtol 1e-10) on the continuous
input, sampled every `dt` after a settling time, and Gaussian noise of `noise_rms` is added to the
sampled output only (output error: the case where series-parallel training is biased).

The result is a dataset in the project's schema (contarm_model.data.Dataset: t, u, y, meta), so
`train`, `evaluate` and the benchmarks read it as they read the arm's; `meta.arm_length` is 1.0 (there
is no arm: "% L" figures are % of 1 V) and `meta.units` says so.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.integrate import solve_ivp

from contarm_model.data import Dataset


@dataclass(frozen=True)
class DuffingOscillator:
    """The oscillator and its excitation; every value finite and positive where it must be."""

    natural_frequency_hz: float = 5.0   # w0 / (2 pi)
    damping_ratio: float = 0.05         # zeta
    cubic_stiffness: float = 4.0        # k3 [1/V^2]: at x = 0.5 V the cubic spring adds k3 x^2 = 100 %
    input_gain: float = 1.0             # g [V/V]
    dt: float = 0.01                    # sample time [s]: 20 samples per natural period
    input_rms: float = 0.1              # [V]
    f_min_hz: float = 0.1
    f_max_hz: float = 10.0
    period_s: float = 0.0               # the multisine's period (lines every 1 / period_s Hz); 0: the
                                        # record's length, so no stretch of input repeats within it
    noise_rms: float = 0.002            # output noise [V]
    settle_s: float = 5.0               # simulated before the first sample (the transient dropped)

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        for name in ("natural_frequency_hz", "damping_ratio", "dt", "input_rms", "f_min_hz", "f_max_hz"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("cubic_stiffness", "noise_rms", "settle_s", "period_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.f_min_hz < self.f_max_hz < 0.5 / self.dt:
            raise ValueError(f"need f_min < f_max < the Nyquist frequency {0.5 / self.dt:g} Hz")


def multisine(config: DuffingOscillator, seed: int, period_s: float):
    """The input u(t) [V] as a function of time (vectorised): lines every 1 / period_s Hz in the band,
    random phases from the seed."""
    rng = np.random.default_rng(seed)
    df = 1.0 / period_s
    lines = np.arange(math.ceil(config.f_min_hz / df), math.floor(config.f_max_hz / df) + 1) * df
    if len(lines) == 0:
        raise ValueError("the band holds no line of the multisine: widen it or lengthen period_s")
    phases = rng.uniform(0.0, 2.0 * math.pi, len(lines))
    amplitude = config.input_rms * math.sqrt(2.0 / len(lines))   # each line's rms is amplitude / sqrt(2)
    omega = 2.0 * math.pi * lines

    def u(t):
        t = np.asarray(t, float)
        return amplitude * np.sum(np.cos(np.multiply.outer(t, omega) + phases), axis=-1)

    return u


def simulate(config: DuffingOscillator, samples: int, seed: int = 0) -> Dataset:
    """`samples` samples of (u, x + noise); deterministic for a seed (phases and noise from it)."""
    if int(samples) != samples or samples < 2:
        raise ValueError(f"samples must be an integer >= 2, got {samples!r}")
    u = multisine(config, seed, config.period_s or samples * config.dt)
    w0 = 2.0 * math.pi * config.natural_frequency_hz
    c, k3, g = 2.0 * config.damping_ratio * w0, config.cubic_stiffness, config.input_gain

    def rhs(t, state):
        x, v = state
        return [v, -c * v - w0 * w0 * (x + k3 * x ** 3) + w0 * w0 * g * float(u(t))]

    t = np.arange(int(samples)) * config.dt
    t0 = -config.settle_s
    solution = solve_ivp(rhs, (t0, t[-1]), [0.0, 0.0], method="DOP853", t_eval=np.concatenate([[t0], t]),
                         rtol=1e-10, atol=1e-12)
    if not solution.success:
        raise RuntimeError(f"the oscillator's ODE failed: {solution.message}")
    x = solution.y[0, 1:]
    noise = np.random.default_rng([seed, 1]).normal(0.0, config.noise_rms, len(t)) if config.noise_rms else 0.0
    meta = {"dt": config.dt, "actuation_mode": "voltage", "input_names": ["u"], "output_names": ["x"],
            "arm_length": 1.0, "units": {"u": "V", "x": "V", "arm_length": "none: % L figures are % of 1 V"},
            "source": "duffing oscillator (contarm_model.oscillator)", "seed": int(seed),
            "oscillator": asdict(config)}
    return Dataset(t, u(t)[:, None], (x + noise)[:, None], meta)


def main(argv=None) -> int:
    """`oscillator --samples N --seed S --out FILE.npz`: the benchmark's data in the dataset schema."""
    import sys
    from dataclasses import fields

    from contarm_common.cli import OneLineParser

    from contarm_model.data import save_npz

    p = OneLineParser(prog="oscillator", description="Duffing oscillator data (a nonlinear identification "
                                                     "benchmark) in the dataset schema.")
    p.add_argument("--samples", type=int, default=8000)
    p.add_argument("--seed", type=int, default=0, help="the multisine's phases and the noise")
    p.add_argument("--out", required=True, help="dataset file to write (.npz)")
    defaults = DuffingOscillator()
    for f in fields(DuffingOscillator):
        p.add_argument("--" + f.name.replace("_", "-"), type=float, default=getattr(defaults, f.name),
                       help=f"(default {getattr(defaults, f.name)})")
    args = p.parse_args(argv)
    try:
        config = DuffingOscillator(**{f.name: getattr(args, f.name) for f in fields(DuffingOscillator)})
        data = simulate(config, args.samples, args.seed)
    except (ValueError, RuntimeError) as error:
        print(f"oscillator: {error}", file=sys.stderr)
        return 2
    save_npz(data, args.out)
    print(f"oscillator: {len(data)} samples at {config.dt} s, x rms {data.y.std():.4f} V, wrote {args.out}",
          file=sys.stderr)
    return 0
