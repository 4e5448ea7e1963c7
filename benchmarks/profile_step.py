"""Where a step's time goes: the lattice of ``bench_steps.py`` stepped 10 times under Warp's
CUDA activity timer, kernel by kernel (CUDA only).

    python benchmarks/profile_step.py --grains 100000
"""
from __future__ import annotations

import argparse

import warp as wp
from bench_steps import lattice_sim


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--grains", type=int, default=100000)
    p.add_argument("--steps", type=int, default=10)
    args = p.parse_args()
    wp.init()
    sim = lattice_sim(args.grains, "cuda")
    sim.step(5)  # compile and warm up
    wp.synchronize()
    with wp.ScopedTimer(f"{args.steps} steps", cuda_filter=wp.TIMING_ALL, print=False, synchronize=True) as timer:
        sim.step(args.steps)
    print(f"{args.steps} steps of {sim.model.n_grains} grains: {timer.elapsed:.2f} ms")
    wp.timing_print(timer.timing_results)


if __name__ == "__main__":
    main()
