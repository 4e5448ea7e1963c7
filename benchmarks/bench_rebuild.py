"""One rebuild of the neighbour list, from the hash grid and from each world's rows, on a
snapshot's packing copied into 1 or more worlds (``profile_step.replicated_sim``).

The grid's time includes its build, which CUDA runs at every step where it is the search (the
build cannot sit in a conditional graph node); the all-pairs rebuild runs only when flagged,
about every 40 steps in the paper cup. Both list the same pairs (printed, as a check). Best of
``--repeats``, one JSON line per (worlds, search).

    python benchmarks/bench_rebuild.py --snapshot runs/cup_ci/snapshots/step_0000096500.h5 --device cpu --worlds 1 10
"""
from __future__ import annotations

import argparse
import json
import time

import warp as wp
from profile_step import replicated_sim


def rebuild_seconds(sim, search: str, repeats: int) -> tuple[float, int]:
    """Best seconds of one flagged rebuild with ``search`` (the grid's build included), and the pairs it listed."""
    sim.set_neighbour_search(search)
    d = sim.data
    launch = sim._step_launches(d.step % 2)[0]  # the neighbour list's rebuild comes first in a step
    best = float("inf")
    for _ in range(repeats):
        d.neighbour_rebuild.fill_(1)
        d.neighbour_fill.zero_()
        wp.synchronize_device(sim.model.device)
        start = time.perf_counter()
        if search == "grid":
            sim._build_grid()
        launch.launch()
        wp.synchronize_device(sim.model.device)
        best = min(best, time.perf_counter() - start)
    return best, int(d.neighbour_fill.numpy()[0])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--snapshot", required=True)
    p.add_argument("--device", default="cuda")
    p.add_argument("--worlds", type=int, nargs="+", default=[1, 10])
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args()
    wp.init()
    for worlds in args.worlds:
        sim = replicated_sim(args.snapshot, worlds, args.device)
        for search in ("grid", "all_pairs"):
            seconds, pairs = rebuild_seconds(sim, search, args.repeats)
            print(json.dumps({"device": wp.get_device(args.device).name, "worlds": worlds, "grains": sim.model.n_grains,
                              "search": search, "pairs_listed": pairs, "rebuild_s": seconds}), flush=True)


if __name__ == "__main__":
    main()
