"""Compile the simulator's numba kernels into their on-disk cache (`make setup` runs this once
after each build): the statics' and the dynamics' kernels for every argument type they are called
with, so that the first node or tool to simulate does not spend its first seconds compiling."""
from __future__ import annotations

import sys
import time

import numpy as np
from contarm_common.arm import load_config

from contarm_sim.dynamics import DynamicRod, DynamicsSettings
from contarm_sim.solver import Loads, StaticSolver


def main() -> int:
    started = time.monotonic()
    config = load_config("roboarm_twin")          # friction on: the kernels' capstan branch too
    tensions = np.full(len(config.tendons), 0.5)
    StaticSolver(config).solve(Loads(tensions))
    StaticSolver(config, inextensible=True).solve(Loads(tensions))
    rod = DynamicRod(config, DynamicsSettings.from_config(config))
    rod.rest(Loads(tensions))
    rod.step(Loads(tensions * 1.1))
    print(f"contarm setup: the simulator's kernels compiled in {time.monotonic() - started:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
