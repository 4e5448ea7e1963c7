"""Voxel-size convergence of the pore-structure measurements on one loaded packing.

Deposits and loads ``scenarios/cup_ci.toml`` (200 icospheres, D about 0.65 mm, 4.5 mm cup) to
``--stress-MPa`` on the CPU, then voxelises that one packing at D/N for each N of
``--divisions`` (coarse to fine) and measures the image porosity, the SNOW2 pore and throat
counts, their mean radii and the Stokes permeability along z (``warpdem.pores``). The image
porosity is set beside the analytic one, 1 - V_solid / (S H) (solid volume of the grains over
the container's area times the platen height). Stops after the first size whose extraction
took longer than ``--max-extraction-s``.

Prints a table and writes ``benchmarks/results/<date>_voxel_convergence.{json,md}``:

    python benchmarks/voxel_convergence.py
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from datetime import date
from pathlib import Path

import numpy as np

from warpdem.compaction import run_compaction
from warpdem.geometry import Packing, packing_of
from warpdem.pores import pore_network
from warpdem.results import atomic_write_text, software_versions
from warpdem.sample import build_simulation
from warpdem.scenario import load_scenario
from warpdem.voxels import packing_pore_image

ROOT = Path(__file__).resolve().parent.parent
TOLERANCE = 0.05  # a quantity is converged at a size when it and every finer size are this close to the finest
QUANTITIES = ("porosity_image", "pore_count", "throat_count", "mean_pore_radius_um", "mean_throat_radius_um", "permeability_m2")


def loaded_packing(scenario_path: Path, stress_MPa: float) -> tuple[Packing, dict]:
    """World 0 of the scenario deposited and loaded to ``stress_MPa`` on the CPU."""
    scenario = load_scenario(scenario_path, [f"loading.target_stress_MPa={stress_MPa}", f"loading.record_every_MPa={stress_MPa}"])
    start = time.perf_counter()
    sim = build_simulation(scenario, "cpu")
    result = run_compaction(sim, scenario)
    packing = packing_of(sim, 0, stress_MPa)
    return packing, {"scenario": str(scenario_path.relative_to(ROOT)), "stress_MPa": stress_MPa, "dem_wall_s": time.perf_counter() - start,
                     "steps": int(result.info["steps"]), "grains": len(packing)}


def analytic_porosity(packing: Packing) -> float:
    """1 - (solid volume of the grains) / (container area x platen height)."""
    volumes = np.array([s.volume for s in packing.shapes])[packing.shape_index] * packing.scale_m**3
    return float(1.0 - volumes.sum() / (packing.container.bottom_area_m2 * packing.platen_height_m))


def measure(packing: Packing, voxel_m: float) -> dict:
    start = time.perf_counter()
    image = packing_pore_image(packing, voxel_m)
    voxelised = time.perf_counter()
    net = pore_network(image)
    done = time.perf_counter()
    return {
        "voxel_um": voxel_m * 1e6,
        "voxels": int(image.pore.size),
        "porosity_image": image.porosity,
        "porosity_analytic": analytic_porosity(packing),
        "image_height_um": image.pore.shape[2] * voxel_m * 1e6,
        "pore_count": net.pore_count,
        "throat_count": net.throat_count,
        "mean_pore_radius_um": net.mean_pore_radius_m * 1e6,
        "mean_throat_radius_um": net.mean_throat_radius_m * 1e6,
        "permeability_m2": net.permeability_m2,
        "voxelise_s": voxelised - start,
        "extraction_s": done - voxelised,
    }


def converged_from(rows: list[dict], quantity: str) -> float | None:
    """Coarsest voxel size (um) from which ``quantity`` stays within TOLERANCE of the finest
    size's value; None when only the finest is."""
    finest = rows[-1][quantity]
    close = [abs(r[quantity] / finest - 1.0) <= TOLERANCE if finest else r[quantity] == 0 for r in rows]
    first = len(rows) - 1
    while first > 0 and close[first - 1]:
        first -= 1
    return rows[first]["voxel_um"] if first < len(rows) - 1 else None


def markdown(meta: dict, rows: list[dict], converged: dict, command: str) -> str:
    d_um = meta["diameter_um"]
    lines = [
        f"# Voxel-size convergence of the pore structure, {meta['date']}",
        "",
        f"`{command}` on {meta['machine']}: `{meta['scenario']}` ({meta['grains']} grains, mean equivalent diameter "
        f"D = {d_um:.0f} um, {meta['container']}) deposited and loaded to {meta['stress_MPa']:g} MPa on the CPU "
        f"({meta['steps']} steps, {meta['dem_wall_s']:.0f} s), platen at {meta['platen_height_um']:.0f} um. "
        f"Analytic porosity 1 - V_solid / (S H) = {meta['porosity_analytic']:.4f}.",
        "",
        "| voxel (um) | D / voxel | voxels | image height - H (um) | porosity (image) | image - analytic | pores | throats | "
        "mean pore r (um) | mean throat r (um) | K (m^2) | voxelise (s) | SNOW2 + flow (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['voxel_um']:.1f} | {d_um / r['voxel_um']:.1f} | {r['voxels']:,} | "
            f"{r['image_height_um'] - meta['platen_height_um']:+.1f} | {r['porosity_image']:.4f} | "
            f"{r['porosity_image'] - r['porosity_analytic']:+.4f} | {r['pore_count']} | {r['throat_count']} | "
            f"{r['mean_pore_radius_um']:.1f} | {r['mean_throat_radius_um']:.1f} | {r['permeability_m2']:.3e} | "
            f"{r['voxelise_s']:.1f} | {r['extraction_s']:.1f} |"
        )
    lines += ["", f"Coarsest voxel size from which each quantity stays within {TOLERANCE:.0%} of the finest size's value:", ""]
    for q, size in converged.items():
        lines.append(f"- {q}: " + (f"{size:.1f} um (D/{d_um / size:.1f})" if size is not None else "not converged (only the finest size)"))
    lines.append("")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" / "cup_ci.toml"))
    parser.add_argument("--stress-MPa", type=float, default=5.0, help="load the packing to this vertical stress")
    parser.add_argument("--divisions", type=float, nargs="+", default=[5, 7.5, 10, 12.5, 15, 20, 25, 30, 40, 50],
                        help="voxel sizes as D / N, coarse to fine")
    parser.add_argument("--max-extraction-s", type=float, default=120.0)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = parser.parse_args()

    packing, meta = loaded_packing(Path(args.scenario).resolve(), args.stress_MPa)
    diameters = np.array([s.equivalent_diameter for s in packing.shapes])[packing.shape_index] * packing.scale_m
    c = packing.container
    meta.update({
        "date": date.today().isoformat(),
        "machine": f"{platform.node()}, {platform.processor() or platform.machine()}",
        "diameter_um": float(diameters.mean() * 1e6),
        "container": f"{c.kind} {c.diameter_m * 1e3:g} mm" if c.kind == "cylinder" else f"box {c.size_x_m * 1e3:g} x {c.size_y_m * 1e3:g} mm",
        "platen_height_um": packing.platen_height_m * 1e6,
        "porosity_analytic": analytic_porosity(packing),
        "generations": np.bincount(packing.generation).tolist(),
        "software": software_versions(),
    })
    print(f"packing: {meta['grains']} grains, D = {meta['diameter_um']:.0f} um, platen {meta['platen_height_um']:.0f} um, "
          f"DEM {meta['dem_wall_s']:.0f} s", flush=True)
    # SNOW2's numba functions compile on first use (about 15 s): an extraction at the coarsest
    # size first, not kept, so that the timings are the extractions' own
    measure(packing, diameters.mean() / args.divisions[0])
    rows = []
    for n in args.divisions:
        rows.append(measure(packing, diameters.mean() / n))
        r = rows[-1]
        print(f"D/{n:g} = {r['voxel_um']:.1f} um: porosity {r['porosity_image']:.4f} (analytic {r['porosity_analytic']:.4f}), "
              f"{r['pore_count']} pores, {r['throat_count']} throats, r_p {r['mean_pore_radius_um']:.1f} um, "
              f"r_t {r['mean_throat_radius_um']:.1f} um, K {r['permeability_m2']:.3e} m^2; "
              f"{r['voxelise_s']:.1f} s + {r['extraction_s']:.1f} s", flush=True)
        if r["extraction_s"] > args.max_extraction_s:
            break
    converged = {q: converged_from(rows, q) for q in QUANTITIES}
    command = "python benchmarks/voxel_convergence.py" + (f" --stress-MPa {args.stress_MPa:g}" if args.stress_MPa != 5.0 else "")
    out = Path(args.out)
    stem = f"{meta['date']}_voxel_convergence"
    atomic_write_text(out / f"{stem}.json", json.dumps({"meta": meta, "rows": rows, "converged_from_um": converged,
                                                        "tolerance": TOLERANCE, "command": command}, indent=2) + "\n")
    text = markdown(meta, rows, converged, command)
    atomic_write_text(out / f"{stem}.md", text)
    print(text)


if __name__ == "__main__":
    main()
