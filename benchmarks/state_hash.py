"""Run a scenario on the CPU and print a hash of its final state, to check that a change keeps a
run bitwise (same steps, grains and sha) and what it costs in wall time.

    python benchmarks/state_hash.py examples/tiny_cup.toml --set 'grains.shape="irregular"' \
        --set breakage.enabled=true --set breakage.sigma_lim0_MPa=5

Prints steps, grains, the first 16 hex digits of the sha256 of the final positions,
orientations and velocities, and the run's wall time (s). No output directory is written.
"""
from __future__ import annotations

import argparse
import hashlib
import time

import numpy as np

from warpdem.api import run_scenario
from warpdem.scenario import load_scenario


def state_hash(sim) -> str:
    h = hashlib.sha256()
    for values in (sim.positions(), sim.orientations(), sim.velocities()):
        h.update(np.ascontiguousarray(values).tobytes())
    return h.hexdigest()[:16]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario")
    p.add_argument("--set", action="append", default=[], help="scenario override section.field=value (repeatable)")
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    start = time.perf_counter()
    sim = run_scenario(load_scenario(args.scenario, args.set), device=args.device).simulation
    print(f"steps {int(sim.data.step)} grains {sim.model.n_grains} sha {state_hash(sim)} s {time.perf_counter() - start:.1f}")


if __name__ == "__main__":
    main()
