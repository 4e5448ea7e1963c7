"""Host-side breaker cost per cut against the number of grains and of fragment shapes.

The lattice of ``bench_steps.py`` (42-vertex icospheres, every grain touching its neighbours),
stepped once so that every grain has its largest contact force and point; ``--fragments`` cuts
first (each adds two fragment shapes, as in a long run with breakage), then ``--cuts`` grains
are cut in checks of ``--per-check`` and timed: the cut itself (manifold3d, hull, planes, the
fragments' shape rows) and placing the fragments (shape and grain tables uploaded, time step),
apart and together. Prints one JSON line per size.

    python benchmarks/bench_breaker.py --device cpu --sizes 2000 8000 --fragments 1500
"""
from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import warp as wp
from bench_steps import lattice_sim

from warpdem.breakage import Breaker, BreakageParams


def cut_rows(breaker: Breaker, sim, rows: np.ndarray, seconds: dict | None = None) -> int:
    """Cut ``rows`` in one check (as ``Breaker.check`` does for grains over their threshold);
    ``seconds`` adds the time of the cut geometry and of registering the fragments' shapes
    where the shape table has room ("cut": what ``[run] breaker_overlap`` runs alongside the
    steps) and of placing the fragments ("place": uploads, grain table, a larger shape table)."""
    n = sim.model.n_grains
    start = time.perf_counter()
    choice = breaker._choose(sim, rows, np.ones(n), np.ones(n))
    prepared = breaker._cut_geometry(sim.model, choice)
    prepared.register(sim, new_table=False)
    cut_done = time.perf_counter()
    events = breaker._place(sim, choice, prepared)
    wp.synchronize_device(sim.model.device)
    if seconds is not None:
        seconds["cut"] += cut_done - start
        seconds["place"] += time.perf_counter() - cut_done
    breaker.events += events
    return len(events)


def measure(n: int, device: str, fragments: int, cuts: int, per_check: int, seed: int = 0) -> dict:
    sim = lattice_sim(n, device)
    if fragments + cuts > sim.model.n_grains:
        raise SystemExit(f"--fragments {fragments} + --cuts {cuts} cut more grains than the {sim.model.n_grains} of the lattice")
    sim.step(1)
    breaker = Breaker([BreakageParams(enabled=True, min_fragment_diameter_m=0.05e-3)], seed=seed)
    rng = np.random.default_rng(seed)
    original = sim.model.n_grains

    def next_rows(count):
        # unbroken grains, so that each cut has the same work (a whole icosphere)
        whole = np.flatnonzero(sim.model.grain_rows.generation[:original] == 0)
        return rng.choice(whole, size=min(count, len(whole)), replace=False)

    done = 0
    while done < fragments:
        done += cut_rows(breaker, sim, next_rows(min(per_check, fragments - done)))
    timed = 0
    parts = {"cut": 0.0, "place": 0.0}
    start = time.perf_counter()
    while timed < cuts:
        timed += cut_rows(breaker, sim, next_rows(min(per_check, cuts - timed)), parts)
    wp.synchronize_device(device)
    seconds = time.perf_counter() - start
    return {"grains": original, "shapes": len(sim.model.shapes), "grains_after": sim.model.n_grains, "cuts": timed,
            "per_check": per_check, "ms_per_cut": 1e3 * seconds / timed,
            **{f"{name}_ms_per_cut": 1e3 * value / timed for name, value in parts.items()}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--device", default="cpu")
    p.add_argument("--sizes", type=int, nargs="+", default=[2000, 8000])
    p.add_argument("--fragments", type=int, default=1500, help="cuts made before timing (default 1500)")
    p.add_argument("--cuts", type=int, default=40, help="cuts timed (default 40)")
    p.add_argument("--per-check", type=int, default=10, help="cuts per check (default 10)")
    args = p.parse_args()
    wp.init()
    dev = wp.get_device(args.device)
    print(json.dumps({"device": str(dev), "name": dev.name, "host": platform.node(), "warp": wp.config.version}))
    for n in args.sizes:
        print(json.dumps({"device": str(dev), **measure(n, args.device, args.fragments, args.cuts, args.per_check)}), flush=True)


if __name__ == "__main__":
    main()
