"""Polyhedron-steps per second against grain count.

A cubic lattice of 42-vertex icosphere grains (D = 0.65 mm, spacing 0.97 D so every grain
touches its 6 neighbours), one world, no gravity, small random velocities; the platen and walls
close the box. Times ``steps`` steps after a warm-up and prints one JSON line per size:
grains, mean contacts per grain, seconds per step and polyhedron-steps per second (kernels
launched one by one, and replayed from a recorded graph as a run's steps are), the bytes of
the state's arrays per grain (``Simulation.allocated_bytes``), and on CUDA the peak device
memory per grain and the step's ratio to the memory-bandwidth floor.

The floor is the time to move the bytes a step must move at the copy bandwidth measured on
the same card (a device-to-device copy of 1 GiB): every grain's dynamic state read and written
once (position, orientation, velocity, angular velocity and momentum: 16 float64, 2 x 128 B),
its static row read once (64 B), and each contact's history in both grains' rows read and
written once (partner id, shear force, rolling moment: 2 x 52 B per row entry).

    python benchmarks/bench_steps.py --device cpu --sizes 1000 8000
    python benchmarks/bench_steps.py --device cuda --sizes 1000 10000 100000 1000000
    python benchmarks/bench_steps.py --device cuda --sizes 1000 10000 --pair-parts 1 2 4 8  (threads per pair)
    python benchmarks/bench_steps.py --device cuda --sizes 100000 --narrow-phase-precision float64 float32
    python benchmarks/bench_steps.py --device cpu --sizes 97336 --order lattice shuffled  (rows far from their neighbours)
    python benchmarks/bench_steps.py --device cuda --sizes 10648 --grid-build every_step flagged
"""
from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import warp as wp

import warpdem  # noqa: F401
from warpdem.packing import random_orientations
from warpdem.scene import SceneBuilder
from warpdem.shapes import sphere_shape
from warpdem import simulation
from warpdem.simulation import Simulation
from warpdem.types import Container, MaterialParams


def lattice_sim(n_target: int, device: str, diameter=0.65e-3, seed=0, pair_parts: int | None = None,
                point_ranges: int | None = None, narrow_phase_precision: str | None = None, shuffled: bool = False) -> Simulation:
    """The lattice, its rows in lattice order (neighbours have near indices) or, ``shuffled``,
    in a random order, as in a packing whose fragments were appended wherever their parents were."""
    side = int(round(n_target ** (1.0 / 3.0)))
    spacing = 0.97 * diameter
    idx = np.stack(np.meshgrid(*(np.arange(side),) * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    pos = (idx - 0.5 * (side - 1)) * spacing
    pos[:, 2] += 0.5 * side * spacing + 0.5 * diameter
    rng = np.random.default_rng(seed)
    orientation, velocity = random_orientations(len(pos), rng), rng.normal(scale=1e-3, size=pos.shape)
    if shuffled:  # the same grains, numbered otherwise
        order = np.random.default_rng(seed + 1).permutation(len(pos))
        pos, orientation, velocity = pos[order], orientation[order], velocity[order]
    b = SceneBuilder()
    shape = b.add_shape(sphere_shape(1))
    box = side * spacing + 0.05 * diameter
    w = b.add_world(Container("box", height_m=box + diameter, size_x_m=box, size_y_m=box), MaterialParams(), gravity_m_s2=(0, 0, 0))
    b.add_grains(w, shape, diameter, pos, orientation, velocity)
    model, data = b.finalize(device)
    # passed only when asked for: gpu_groups.sh bench runs this script on older checkouts too
    asked = {k: v for k, v in (("pair_parts", pair_parts), ("point_ranges", point_ranges),
                               ("narrow_phase_precision", narrow_phase_precision)) if v is not None}
    return Simulation(model, data, **asked)


def contacts_per_grain(sim) -> float:
    """Mean touching partners a grain in the contact table the last step wrote: the slots below
    each row's count (the slots past it keep stale ids) whose partner is not -1."""
    n = sim.model.n_grains
    table = sim.data.contacts[sim.data.step % 2]
    partner, count = table.partner.numpy()[:n], table.count.numpy()[:n]
    listed = np.arange(partner.shape[1])[None, :] < count[:, None]
    return float((listed & (partner >= 0)).sum(axis=1).mean())


FLOOR_BYTES_PER_GRAIN = 2 * 128 + 64
FLOOR_BYTES_PER_CONTACT_ROW = 2 * 52


def copy_bandwidth(device: str, nbytes: int = 1 << 30, repeats: int = 10) -> float:
    """Device-to-device copy bandwidth in bytes/s (read plus write counted)."""
    src = wp.zeros(nbytes // 8, dtype=wp.float64, device=device)
    dst = wp.empty_like(src)
    wp.copy(dst, src)
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    for _ in range(repeats):
        wp.copy(dst, src)
    wp.synchronize_device(device)
    return 2.0 * nbytes * repeats / (time.perf_counter() - t0)


def measure(n: int, device: str, steps: int, bandwidth: float | None, pair_parts: int | None = None,
            precision: str | None = None, shuffled: bool = False, grid_when_flagged: bool | None = None) -> dict:
    cuda = wp.get_device(device).is_cuda
    if cuda:
        base = wp.get_mempool_used_mem_current(device)
    # a thread count asked for: a pair's points in CUDA's ranges, on the CPU too
    sim = lattice_sim(n, device, pair_parts=pair_parts, point_ranges=simulation.CUDA_POINT_RANGES if pair_parts else None,
                      narrow_phase_precision=precision, shuffled=shuffled)
    if grid_when_flagged is not None:
        # the hash grid built only in steps that rebuild the neighbour list (wp.capture_if in the
        # recorded graph), as on the CPU, or every step, CUDA's default (an H100 refused the
        # conditional graph once, eighth session: does a reserved grid pass now?)
        sim._grid_when_flagged = grid_when_flagged
    sim.step(5)  # compile and warm up
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    sim.step(steps)
    wp.synchronize_device(device)
    seconds = (time.perf_counter() - t0) / steps
    # as a run steps between its checks: the steps recorded once as a graph, then replayed
    sim.graphs = True
    sim.step(steps)
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    sim.step(steps)
    wp.synchronize_device(device)
    replayed = (time.perf_counter() - t0) / steps
    n_real = sim.model.n_grains
    contacts = contacts_per_grain(sim)
    result = {
        "grains": n_real,
        # None for code older than Simulation.allocated_bytes (bench of an earlier checkout)
        "array_bytes_per_grain": round(sum(sim.allocated_bytes().values()) / n_real) if hasattr(sim, "allocated_bytes") else None,
        "contacts_per_grain": round(float(contacts), 2),
        "pair_parts": getattr(sim, "pair_parts", 1),
        "narrow_phase_precision": getattr(sim, "narrow_phase_precision", "float64"),
        "rows": "shuffled" if shuffled else "lattice order",
        "grid_build": "when flagged" if getattr(sim, "_grid_when_flagged", True) else "every step",
        "seconds_per_step": seconds,
        "polyhedron_steps_per_s": n_real / seconds,
        "replayed_seconds_per_step": replayed,
        "replayed_polyhedron_steps_per_s": n_real / replayed,
    }
    if cuda:
        result["peak_device_bytes_per_grain"] = round((wp.get_mempool_used_mem_high(device) - base) / n_real)
    if bandwidth:
        floor = n_real * (FLOOR_BYTES_PER_GRAIN + contacts * FLOOR_BYTES_PER_CONTACT_ROW) / bandwidth
        result["bandwidth_floor_s"] = floor
        result["step_over_floor"] = round(seconds / floor, 1)
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--device", default="cpu")
    p.add_argument("--sizes", type=int, nargs="+", default=[1000, 8000])
    p.add_argument("--steps", type=int, default=0, help="steps to time (default: about 2e6 grain-steps, 20..500)")
    p.add_argument("--pair-parts", type=int, nargs="+", default=[None], help="threads per pair to time (default: automatic)")
    p.add_argument("--narrow-phase-precision", nargs="+", default=["float64"], choices=["float64", "float32"],
                   help="precisions of the narrow phase to time (default float64, the precision of the figures before CUDA's default"
                        " became float32)")
    p.add_argument("--order", nargs="+", default=["lattice"], choices=["lattice", "shuffled"],
                   help="row orders to time: lattice order, or shuffled (neighbours far apart in memory)")
    p.add_argument("--grid-build", nargs="+", default=[None], choices=["every_step", "flagged"],
                   help="hash grid built every step or only for a neighbour-list rebuild (default: the device's)")
    args = p.parse_args()
    wp.init()
    dev = wp.get_device(args.device)
    bandwidth = copy_bandwidth(args.device) if dev.is_cuda else None
    print(json.dumps({"device": str(dev), "name": dev.name, "host": platform.node(), "warp": wp.config.version, "copy_bandwidth_B_s": bandwidth}))
    for n in args.sizes:
        steps = args.steps or int(np.clip(2e6 / n, 20, 500))
        for parts in args.pair_parts:
            for precision in args.narrow_phase_precision:
                for order in args.order:
                    for grid in args.grid_build:
                        result = measure(n, args.device, steps, bandwidth, parts, precision, shuffled=order == "shuffled",
                                         grid_when_flagged=None if grid is None else grid == "flagged")
                        print(json.dumps({"device": str(dev), **result, "steps": steps}), flush=True)


if __name__ == "__main__":
    main()
