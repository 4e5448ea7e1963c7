"""Measurements made by the model itself, with noise: a data set whose cause is known.

    python examples/make_measurements.py examples/tiny_cup.toml --set contact.wall_friction=0.3 \
        --seed 77 --out examples/hidden_wall_friction.csv

runs the scenario's first world with the overrides and packing seed ``--seed`` and writes the
tidy CSV of porosity, axial strain, particle count and the bottom-plate to platen stress ratio
at every recorded stress but the first,
with the noise of ``warpdem.synthetic.DEFAULT_SIGMA``.
"""
from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from warpdem.api import run_scenario
from warpdem.compare import ModelCurves
from warpdem.results import atomic_write_text
from warpdem.scenario import derive_world, load_scenario, parse_override
from warpdem.synthetic import DEFAULT_SIGMA, measurements_csv, synthetic_measurements


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario")
    p.add_argument("--set", action="append", default=[], help="hidden effect: section.field=value (repeatable)")
    p.add_argument("--seed", type=int, default=77, help="packing seed of the 'sample' (and of the noise)")
    p.add_argument("--out", required=True)
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    try:
        scenario = load_scenario(args.scenario)
        hidden = {f"{s}.{f}": v for s, f, v in map(parse_override, args.set)}
    except ValueError as exc:  # ScenarioError: the file, field or --set named
        p.error(str(exc))
    world = derive_world(scenario.worlds[0], "measured", args.seed, hidden)
    result = run_scenario(dataclasses.replace(scenario, worlds=[world]), device=args.device)
    model = ModelCurves.from_result(result)
    stresses = np.unique(result.world(0)["stress_MPa"][1:])  # two levels passed in one check share a stress: one row
    sigma = {k: DEFAULT_SIGMA[k] for k in ("porosity", "axial_strain", "particle_count", "bottom_to_platen_stress_ratio")}
    data = synthetic_measurements(model, 0, stresses, sigma, seed=args.seed, source=f"model with {', '.join(args.set) or 'nothing'} hidden")
    atomic_write_text(args.out, measurements_csv(data))
    print(f"wrote {args.out}: {len(data)} values")


if __name__ == "__main__":
    main()
