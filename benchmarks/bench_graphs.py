"""Seconds per step launched kernel by kernel against replayed as a recorded Warp graph
(``[run] graphs``), from each scenario's initial lattice: 100 steps to warm up (and record),
then 20 x 100 steps timed, both ways in one process; one JSON line per scenario.

    python benchmarks/bench_graphs.py --device cpu examples/tiny_cup.toml scenarios/cup_ci.toml
"""
from __future__ import annotations

import argparse
import json
import time

import warp as wp

from warpdem.sample import build_simulation
from warpdem.scenario import load_scenario


def seconds_per_step(path: str, device: str, graphs: bool, checks: int = 20, check: int = 100) -> tuple[float, int]:
    sim = build_simulation(load_scenario(path), device)
    sim.graphs = graphs
    sim.step(check)
    wp.synchronize_device(device)
    start = time.perf_counter()
    for _ in range(checks):
        sim.step(check)
    wp.synchronize_device(device)
    return (time.perf_counter() - start) / (checks * check), sim.model.n_grains


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("scenarios", nargs="+")
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    for path in args.scenarios:
        launched, grains = seconds_per_step(path, args.device, False)
        replayed, _ = seconds_per_step(path, args.device, True)
        print(json.dumps({"scenario": path, "device": args.device, "grains": grains, "launched_s_per_step": launched,
                          "replayed_s_per_step": replayed, "speedup": launched / replayed}), flush=True)


if __name__ == "__main__":
    main()
