"""Recipes as data: the identification data and the training settings `demo` and `report` use.

A recipe is a frozen dataclass; a variant is `dataclasses.replace(recipe, hidden=(6,))`, never an
argv list patched in place. `args()` gives the `contarm datagen` / `contarm train` options, the one
place the command-line spelling lives; `to_json()` what the model cache key and the report record.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields


def _number(value) -> str:
    return repr(value) if isinstance(value, float) else str(value)


@dataclass(frozen=True)
class DataRecipe:
    """`contarm datagen`: the paper's protocol (sum of sines every 0.03 s) of `samples` samples.

    amplitude: fraction of the reachable moment the excitation spans (datagen's default 0.3);
    dynamics: the dynamic rod (`datagen --dynamics`: the twin) instead of the quasi-static one."""
    samples: int = 6000
    seed: int = 1
    amplitude: float | None = None
    dynamics: bool = False

    def args(self) -> list[str]:
        out = ["--samples", str(self.samples), "--seed", str(self.seed)]
        if self.amplitude is not None:
            out += ["--amplitude", _number(self.amplitude)]
        if self.dynamics:
            out.append("--dynamics")
        return out

    def to_json(self) -> dict:
        out = asdict(self)
        if not self.dynamics:   # the quasi-static data as before the field: its model caches stay valid
            out.pop("dynamics")
        return out


@dataclass(frozen=True)
class TrainingRecipe:
    """`contarm train`: one NARX model's structure and training settings; None = train's default.

    na, nb: lags of the model's input and of its output fed back (narx.DELAY_CONVENTION, the same
    for both directions). hidden: layer sizes. per_output: one network per output. restarts:
    initialisations per output network. starts: whole trainings from as many seeds, the best by
    validation kept. max_fail: validation checks without improvement before
    stopping. weight_decay: LM ridge term. output_space: 'moments' for an inverse model predicting
    each section's moment. input_disturbance: +-fraction of input noise trained on. input_dead_band,
    input_play: the half-widths of the inputs' dead band and play operators [input unit] (`train
    --input-dead-band --input-play`: a servo's margin and backlash)."""
    na: int = 2
    nb: int = 0
    hidden: tuple[int, ...] | None = None
    activation: str | None = None
    per_output: bool = False
    restarts: int | None = None
    starts: int | None = None
    max_fail: int | None = None
    epochs: int | None = None
    weight_decay: float | None = None
    output_space: str | None = None
    input_disturbance: float | None = None
    disturbance_seed: int | None = None
    input_play: float | None = None
    input_dead_band: float | None = None

    def __post_init__(self) -> None:
        if self.na < 1 or self.nb < 0:
            raise ValueError(f"need na >= 1 and nb >= 0, got na={self.na}, nb={self.nb}")
        if self.hidden is not None and (not self.hidden or min(self.hidden) < 1):
            raise ValueError(f"hidden sizes must be >= 1, got {self.hidden}")

    def args(self) -> list[str]:
        out = []
        for f in fields(self):
            value = getattr(self, f.name)
            option = "--" + f.name.replace("_", "-")
            if value is None or value is False:
                continue
            if value is True:
                out.append(option)
            elif isinstance(value, tuple):
                out += [option, *map(str, value)]
            else:
                out += [option, _number(value)]
        return out

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items() if v is not None}

    def __str__(self) -> str:
        return " ".join(self.args())
