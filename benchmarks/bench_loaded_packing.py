"""A large packing loaded to a target stress: does it fit the card, and how many bytes a grain.

``--grains`` 42-vertex icosphere grains (D = 0.65 mm) on a cubic or face-centred cubic lattice
(``--lattice``) of nearest-neighbour spacing ``--spacing`` D, each moved by up to a tenth of the
gap and turned at random, in a box closed by the platen just above them; no gravity, density scaling x100 (as the paper-sized runs). The
platen moves down at ``--platen-speed`` m/s, as in the compaction's loading, until the vertical
stress (the mean of the platen's and the bottom plate's, averaged over a check interval of 100
steps) reaches ``--target-MPa``, or for ``--max-steps`` or ``--max-wall-s``. (A servo holding
the target made the platen chatter at its speed limit with the mean stress short of it, on
1,000 grains.)

Prints one JSON line a report interval (steps, platen and bottom stress, wall) and a final one:
grains, steps, wall time, whether the target was reached, the arrays' bytes per grain
(``Simulation.allocated_bytes``), the peak device memory per grain on CUDA, the neighbour-list
rebuilds and contacts per grain.

    python benchmarks/bench_loaded_packing.py --device cpu --grains 1000
    python benchmarks/bench_loaded_packing.py --device cuda --grains 1000000 --lattice fcc --spacing 1.005 --platen-speed 1
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import warp as wp
from bench_steps import contacts_per_grain

import warpdem  # noqa: F401
from warpdem.packing import random_orientations
from warpdem.scene import PLATEN_WALL, SceneBuilder
from warpdem.shapes import sphere_shape
from warpdem.simulation import Simulation
from warpdem.types import Container, MaterialParams

CHECK_INTERVAL = 100


# Lattice sites in units of the pitch (nearest-neighbour distance): a simple cubic lattice, and
# face-centred cubic (a cell of side sqrt(2) holds 4 grains). Under the platen a jittered cubic
# lattice first collapses towards a random packing (1e6 grains on the H100: solid fraction 0.52 ->
# 0.59 and 5 MPa after 11,300 steps); a face-centred one is already the densest packing.
FCC_BASIS = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.5, 0.0, 0.5], [0.0, 0.5, 0.5]])


def lattice_sites(n_target: int, lattice: str) -> np.ndarray:
    if lattice == "cubic":
        side = int(round(n_target ** (1.0 / 3.0)))
        return np.stack(np.meshgrid(*(np.arange(side),) * 3, indexing="ij"), axis=-1).reshape(-1, 3).astype(float)
    side = int(round((n_target / 4) ** (1.0 / 3.0)))
    cells = np.stack(np.meshgrid(*(np.arange(side),) * 3, indexing="ij"), axis=-1).reshape(-1, 1, 3)
    return (np.sqrt(2.0) * (cells + FCC_BASIS[None])).reshape(-1, 3)


def loose_lattice(n_target: int, device: str, spacing: float, diameter_m: float = 0.65e-3, seed: int = 0,
                  lattice: str = "cubic", narrow_phase_precision: str | None = "float64") -> Simulation:
    pitch = spacing * diameter_m
    rng = np.random.default_rng(seed)
    sites = lattice_sites(n_target, lattice)
    jitter = rng.uniform(-0.1, 0.1, size=sites.shape) * (pitch - diameter_m)
    pos = sites * pitch + jitter
    pos[:, :2] -= 0.5 * (sites[:, :2].max(axis=0) * pitch)
    pos[:, 2] += 0.5 * pitch
    # half a pitch from the outermost sites to each wall, as between neighbours
    box = sites[:, 0].max() * pitch + pitch
    height = sites[:, 2].max() * pitch + pitch
    b = SceneBuilder()
    shape = b.add_shape(sphere_shape(1))
    w = b.add_world(Container("box", height_m=height, size_x_m=box, size_y_m=box), MaterialParams(density_scale=100.0),
                    gravity_m_s2=(0.0, 0.0, 0.0))
    b.add_grains(w, shape, diameter_m, pos, random_orientations(len(pos), rng), np.zeros_like(pos))
    model, data = b.finalize(device)
    sim = Simulation(model, data, graphs=True, narrow_phase_precision=narrow_phase_precision)
    sim.set_platen(0, height_m=height)
    return sim


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--grains", type=int, default=1000)
    p.add_argument("--spacing", type=float, default=1.02, help="lattice pitch (nearest neighbours) over the grain diameter")
    p.add_argument("--lattice", choices=("cubic", "fcc"), default="cubic")
    p.add_argument("--target-MPa", type=float, default=10.0)
    p.add_argument("--platen-speed", type=float, default=0.25, help="m/s (the tiny cup's; the paper's is 0.05)")
    p.add_argument("--max-steps", type=int, default=100000)
    p.add_argument("--max-wall-s", type=float, default=0.0, help="stop (and report) after this wall time, 0 = no limit")
    p.add_argument("--every", type=int, default=1000, help="steps between progress lines")
    p.add_argument("--narrow-phase-precision", choices=("float64", "float32", "automatic"), default="float64",
                   help="automatic: the Simulation's choice for the device (float32 on CUDA)")
    args = p.parse_args()
    wp.init()
    cuda = wp.get_device(args.device).is_cuda
    base = wp.get_mempool_used_mem_current(args.device) if cuda else 0
    start = time.perf_counter()
    sim = loose_lattice(args.grains, args.device, args.spacing, lattice=args.lattice,
                        narrow_phase_precision=None if args.narrow_phase_precision == "automatic" else args.narrow_phase_precision)
    target = args.target_MPa * 1e6
    sim.set_platen(0, velocity_m_s=-args.platen_speed)
    reached = False

    def out_of_time() -> bool:
        return args.max_wall_s > 0 and time.perf_counter() - start > args.max_wall_s

    while sim.data.step < args.max_steps and not reached and not out_of_time():
        sim.step(CHECK_INTERVAL)
        sim.ensure_contact_slots()
        rep = sim.report()
        platen, bottom = float(rep.platen_stress_Pa[0]), float(rep.bottom_stress_Pa[0])
        reached = float(rep.stress_Pa[0]) >= target
        if sim.data.step % args.every == 0 or reached:
            print(json.dumps({"step": sim.data.step, "platen_MPa": platen / 1e6, "bottom_MPa": bottom / 1e6,
                              "wall_s": round(time.perf_counter() - start, 1)}), flush=True)
    wp.synchronize_device(args.device)
    n = sim.model.n_grains
    height = float(sim.model.wall_table.point.numpy()[0, PLATEN_WALL, 2])
    result = {
        "device": wp.get_device(args.device).name,
        "grains": n,
        "narrow_phase_precision": sim.narrow_phase_precision,
        "steps": sim.data.step,
        "wall_s": time.perf_counter() - start,
        "target_reached": reached,
        "platen_height_m": height,
        "solid_fraction": float(sim.model.grain_rows.volume.sum() / (height * sim.model.containers[0].bottom_area_m2)),
        "contacts_per_grain": round(contacts_per_grain(sim), 2),
        "neighbour_builds": sim.neighbour_builds(),
        "array_bytes_per_grain": round(sum(sim.allocated_bytes().values()) / n),
    }
    if cuda:
        result["peak_device_bytes_per_grain"] = round((wp.get_mempool_used_mem_high(args.device) - base) / n)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
