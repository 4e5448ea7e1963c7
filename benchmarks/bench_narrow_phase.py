"""The narrow phase alone on a snapshot's packing: every pair whose bounding spheres overlap,
and every grain against the cylinder and the bottom plate, in kernels that do nothing else.

For comparing two versions of ``kernels/narrow_phase.py`` on the same pairs (stage each as
``gpu_groups.sh`` stages a checkout and put it first on PYTHONPATH), without the rest of a
step. Prints one JSON line: pairs, milliseconds a launch (best of ``--rounds`` rounds of
``--launches`` launches) for the pairs in float64 and float32 and for the walls.

    python benchmarks/bench_narrow_phase.py --snapshot .frozen_snap/cup_paper_25MPa.h5
"""
from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np
import warp as wp
from scipy.spatial import cKDTree

from warpdem.kernels.narrow_phase import contact_of_parts, polyhedron_contact, wall_contact
from warpdem.kernels.precision import quat, scalar, vec3
from warpdem.kernels.tables import WALL_CYLINDER, WALL_PLANE, ShapeTable
from warpdem.scene import shape_table
from warpdem.simulation import narrow_phase_arrays
from warpdem.snapshot import read_snapshot


@wp.kernel
def pair_contacts_only(
    shapes: ShapeTable,
    points: wp.array(dtype=Any),
    plane_normal: wp.array(dtype=Any),
    plane_offset: wp.array(dtype=Any),
    pairs: wp.array(dtype=wp.vec2i),
    shape: wp.array(dtype=wp.int32),
    scale: wp.array(dtype=scalar),
    reach: wp.array(dtype=scalar),
    pos: wp.array(dtype=vec3),
    orientation: wp.array(dtype=quat),
    depth_out: wp.array(dtype=scalar),
):
    p = wp.tid()
    a = pairs[p][0]
    b = pairs[p][1]
    depth, _normal, _point = contact_of_parts(polyhedron_contact(
        shapes, points, plane_normal, plane_offset, shape[a], scale[a], reach[a], pos[a], orientation[a],
        shape[b], scale[b], reach[b], pos[b], orientation[b], 1))
    depth_out[p] = depth


@wp.kernel
def wall_contacts_only(
    shapes: ShapeTable,
    shape: wp.array(dtype=wp.int32),
    scale: wp.array(dtype=scalar),
    reach: wp.array(dtype=scalar),
    pos: wp.array(dtype=vec3),
    orientation: wp.array(dtype=quat),
    radius: scalar,
    depth_out: wp.array(dtype=scalar),
):
    i = wp.tid()
    origin = vec3(scalar(0.0), scalar(0.0), scalar(0.0))
    up = vec3(scalar(0.0), scalar(0.0), scalar(1.0))
    side, _n, _p = wall_contact(shapes, shape[i], scale[i], reach[i], pos[i], orientation[i], WALL_CYLINDER, origin, up, radius)
    bottom, _n2, _p2 = wall_contact(shapes, shape[i], scale[i], reach[i], pos[i], orientation[i], WALL_PLANE, origin, up, radius)
    depth_out[i] = side + bottom


def best_ms(launch, launches: int, rounds: int) -> float:
    launch()  # compiles
    best = np.inf
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(launches):
            launch()
        wp.synchronize()
        best = min(best, (time.perf_counter() - start) / launches * 1e3)
    return float(best)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--snapshot", required=True, help="a snapshot of a cylinder cup (its first world's container)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--launches", type=int, default=20)
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args()
    wp.init()
    snap = read_snapshot(args.snapshot)
    g, shapes, device = snap.grains, snap.shapes, args.device
    shape = g["shape"].astype(np.int32)
    reach = g["bound_radius_m"]
    overlapping = cKDTree(g["pos_m"]).query_pairs(2.0 * reach.max(), output_type="ndarray")
    close = np.linalg.norm(g["pos_m"][overlapping[:, 0]] - g["pos_m"][overlapping[:, 1]], axis=1)
    pairs = np.sort(overlapping[close < reach[overlapping[:, 0]] + reach[overlapping[:, 1]]], axis=1)  # the lower index first
    table = shape_table(shapes, device)
    grains = [wp.array(v, dtype=t, device=device) for v, t in
              ((shape, wp.int32), (g["scale_m"], scalar), (reach, scalar), (g["pos_m"], vec3), (g["orientation"], quat))]
    pair_array = wp.array(pairs.astype(np.int32), dtype=wp.vec2i, device=device)
    out = wp.zeros(max(len(pairs), len(shape)), dtype=scalar, device=device)
    facts = {"snapshot": args.snapshot, "grains": len(shape), "pairs": len(pairs), "device": wp.get_device(device).name}
    for precision in ("float64", "float32"):
        inputs = [table, *narrow_phase_arrays(table, precision), pair_array, *grains, out]
        facts[f"pairs_ms_{precision}"] = best_ms(
            lambda: wp.launch(pair_contacts_only, dim=len(pairs), inputs=inputs, device=device), args.launches, args.rounds)
    facts["touching_pairs"] = int((out.numpy()[: len(pairs)] > 0.0).sum())
    radius = 0.5e-3 * snap.scenario.worlds[0].container.diameter_mm
    facts["walls_ms"] = best_ms(lambda: wp.launch(wall_contacts_only, dim=len(shape), inputs=[table, *grains, radius, out], device=device),
                                10 * args.launches, args.rounds)
    print(json.dumps(facts))


if __name__ == "__main__":
    main()
