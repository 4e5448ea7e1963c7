"""warpdem against Yade's Polyhedra on the same CPU, for the same small cup packing.

1. Runs scenarios/cup_ci.toml with warpdem (CPU) to 10 MPa and keeps the loaded packing.
2. Times warpdem's step on that packing (platen held).
3. Times Yade (Debian package ``yade``, one thread and two) on the same grains, positions and
   orientations in the same cylinder (benchmarks/yade_cup_state.py).
Prints JSON lines and the ratio of time per step. Both codes start from the identical packing;
the contact laws differ (PFC linear vs Yade's volumetric polyhedra law), as do their time steps,
so the comparison is time per step and per grain-step.

    python benchmarks/peer_yade.py [--steps 500] [--yade-steps 30]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import warp as wp
from bench_steps import contacts_per_grain

from warpdem.api import run_scenario
from warpdem.types import quat_to_matrix

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--steps", type=int, default=500, help="warpdem steps to time")
    p.add_argument("--yade-steps", type=int, default=30, help="Yade steps to time (about 1.5 s each)")
    p.add_argument("--state", help="also keep the packing handed to Yade in this JSON file")
    args = p.parse_args()
    result = run_scenario(ROOT / "scenarios" / "cup_ci.toml", device="cpu")
    sim = result.simulation
    sim.freeze(0, frozen=False)
    sim.set_platen(0, velocity_m_s=0.0)
    sim.step(10)
    t0 = time.perf_counter()
    sim.step(args.steps)
    wp.synchronize()
    ours = (time.perf_counter() - t0) / args.steps
    n = sim.model.n_grains
    mine = {"code": "warpdem", "device": "cpu", "grains": n, "steps": args.steps, "seconds_per_step": ours,
            "contacts_per_grain": contacts_per_grain(sim), "dt_s": float(sim.dt[0])}
    print(json.dumps(mine), flush=True)

    rows, shapes = sim.model.grain_rows, sim.model.shapes
    # Yade runs without density scaling: the same criterion at the physical density
    dt_physical = float(sim.dt[0] / np.sqrt(sim.model.materials[0].density_scale))
    pos = sim.positions()
    rot = quat_to_matrix(sim.orientations())
    state = {
        "cylinder_radius_m": 0.5 * sim.model.containers[0].diameter_m,
        "platen_height_m": float(sim.platen_height()[0]),
        # Yade takes vertices in the world frame and finds centroid and principal axes itself.
        "vertices_m": [(pos[i] + (shapes[rows.shape[i]].vertices * rows.scale[i]) @ rot[i].T).tolist() for i in range(n)],
    }
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.state) if args.state else Path(tmp) / "state.json"
        path.write_text(json.dumps(state))
        for threads in (1, 2):
            out = subprocess.run(
                ["yade", f"-j{threads}", "-n", "-x", str(ROOT / "benchmarks" / "yade_cup_state.py"), str(path), str(args.yade_steps), str(dt_physical)],
                capture_output=True, text=True, timeout=3600,
            )
            line = [l for l in out.stdout.splitlines() if l.startswith("{")]
            if not line:
                raise SystemExit(f"yade failed:\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")
            peer = json.loads(line[-1])
            peer["ratio_yade_over_warpdem_per_step"] = peer["seconds_per_step"] / ours
            print(json.dumps(peer), flush=True)


if __name__ == "__main__":
    main()
