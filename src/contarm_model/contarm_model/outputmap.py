"""Output spaces for inverse models: what the network predicts, and how it becomes tensions.

An inverse model of a tendon arm predicts tendon tensions from tip positions. When
the tensions follow the least-total-tension distribution (each section's slackest
tendon at pretension, the rest carrying the bending moment b = A tau; what
`datagen`, `excitation_node` and the planner send), a tension is a piecewise
linear function of its section's moment, with a kink wherever the slackest
tendon changes. A network fitted to tensions has to place those kinks from
data and misses them by a sample (0.04 N one-step on `datagen --seed 3`).
`LeastTensionMoments` lets the network predict the 2 moment components per
section instead, smooth in the pose, and distributes them exactly
(contarm_sim.actuation.MomentDistributor): 0.0004 N on the same data.
"""
from __future__ import annotations

import numpy as np
from contarm_sim.actuation import MomentDistributor

STRUCTURE_TOLERANCE_N = 1e-6


class OutputMapError(ValueError):
    """An output map that cannot be built, read, or used on these data."""


class LeastTensionMoments:
    """Tensions (N, n_tendons) <-> section moments (N, 2 n_sections) under least-total-tension actuation."""

    kind = "least_tension_moments"

    def __init__(self, distributor: MomentDistributor, tendon_names: list[str]) -> None:
        if len(tendon_names) != distributor.n_tendons:
            raise OutputMapError(f"{len(tendon_names)} tendon names for {distributor.n_tendons} tendons")
        self.distributor = distributor
        self.tendon_names = list(tendon_names)

    @classmethod
    def from_config(cls, config) -> "LeastTensionMoments":
        return cls(MomentDistributor(config), config.tendon_names)

    @property
    def n_physical(self) -> int:
        return self.distributor.n_tendons

    @property
    def n_encoded(self) -> int:
        return 2 * len(self.distributor.sections)

    @property
    def encoded_names(self) -> list[str]:
        return [f"s{j + 1}_b{axis}" for j in range(len(self.distributor.sections)) for axis in "xy"]

    def encode(self, tensions: np.ndarray) -> np.ndarray:
        tensions = np.asarray(tensions, float)
        if tensions.ndim != 2 or tensions.shape[1] != self.n_physical:
            raise OutputMapError(f"expected tensions of shape (N, {self.n_physical}), got {tensions.shape}")
        return self.distributor.moments(tensions).reshape(len(tensions), -1)

    def decode(self, moments: np.ndarray) -> np.ndarray:
        """Least-total-tension tensions for predicted moments, saturated at the tension limits."""
        moments = np.asarray(moments, float)
        return self.distributor.distribute(moments.reshape(len(moments), -1, 2))

    def check_data(self, tensions: np.ndarray) -> None:
        """Refuse tensions that do not follow the least-tension distribution (this map would not
        give them back): other actuation, servo positions, measured tensions."""
        error = float(np.max(np.abs(self.decode(self.encode(tensions)) - tensions)))
        if not error <= STRUCTURE_TOLERANCE_N:
            raise OutputMapError(
                f"the data's tensions are not least-total-tension distributions (round trip through the "
                f"section moments is off by up to {error:.3g} N > {STRUCTURE_TOLERANCE_N} N); "
                "train in tension space (--output-space tensions)")

    def to_json(self) -> dict:
        d = self.distributor
        return {"kind": self.kind, "tendon_names": self.tendon_names, "n_tendons": d.n_tendons,
                "pretension": d.low, "tension_max": d.high,
                "sections": [{"tendons": list(map(int, idx)), "moment_arms": np.asarray(A).tolist()}
                             for idx, A in d.arms]}

    @classmethod
    def from_json(cls, data: dict) -> "LeastTensionMoments":
        try:
            arms = [(section["tendons"], np.asarray(section["moment_arms"], float)) for section in data["sections"]]
            distributor = MomentDistributor.from_moment_arms(arms, data["pretension"], data["tension_max"],
                                                             data["n_tendons"])
            return cls(distributor, list(data["tendon_names"]))
        except (KeyError, TypeError, ValueError) as error:
            raise OutputMapError(f"bad {cls.kind} output map: {error}") from None


OUTPUT_MAPS = {LeastTensionMoments.kind: LeastTensionMoments}


def output_map_from_json(data: dict | None):
    """None (the network predicts the outputs themselves) or the saved map."""
    if data is None:
        return None
    if not isinstance(data, dict) or data.get("kind") not in OUTPUT_MAPS:
        raise OutputMapError(f"unknown output map {data!r:.80}; known: {sorted(OUTPUT_MAPS)}")
    return OUTPUT_MAPS[data["kind"]].from_json(data)
