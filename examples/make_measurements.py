"""Measurements made by the model itself, with noise: a data set whose cause is known.

    python examples/make_measurements.py examples/tiny_cup.toml --set contact.wall_friction=0.3 \
        --seed 77 --out examples/hidden_wall_friction.csv

runs the scenario's first world with the overrides and packing seed ``--seed`` and writes the
tidy CSV of porosity, axial strain, particle count and the bottom-plate to platen stress ratio
at every recorded stress but the first,
with the noise of ``warpdem.synthetic.DEFAULT_SIGMA``. ``--observables`` picks others (pore
observables need ``--set run.pore_voxel_size_mm=...`` and a ``--sigma`` each, having no
default), ``--psd-sizes`` adds % finer at those sieve sizes (mm) and ``--psd-stresses`` (MPa;
default the last recorded stress), ``--sigma NAME=VALUE`` sets a noise:

    python examples/make_measurements.py examples/tiny_cup.toml --set breakage.enabled=true \
        --set breakage.sigma_lim0_MPa=5 --observables porosity,relative_breakage \
        --psd-sizes 0.2,0.3,0.45,0.6,0.65,0.7 --psd-stresses 1,2,3 --out hidden_breakage.csv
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

MEASURED = ("porosity", "axial_strain", "particle_count", "bottom_to_platen_stress_ratio")  # the default data set


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario")
    p.add_argument("--set", action="append", default=[], help="hidden effect: section.field=value (repeatable)")
    p.add_argument("--seed", type=int, default=77, help="packing seed of the 'sample' (and of the noise)")
    p.add_argument("--out", required=True)
    p.add_argument("--device", default="cpu")
    p.add_argument("--observables", default=",".join(MEASURED), help=f"comma-separated (default {','.join(MEASURED)})")
    p.add_argument("--psd-sizes", default="", help="sieve sizes (mm), comma-separated: psd_percent_finer rows at each")
    p.add_argument("--psd-stresses", default="", help="stresses (MPa) of the PSD rows, comma-separated (default: the last recorded)")
    p.add_argument("--sigma", action="append", default=[], help="noise of an observable: NAME=VALUE, in its unit (repeatable)")
    args = p.parse_args()
    try:
        overrides = {text: parse_override(text) for text in args.set}
        # [run] settings (run.pore_voxel_size_mm) are the scenario's, not the sample's: not hidden
        runs = [text for text, (section, _, _) in overrides.items() if section == "run"]
        scenario = load_scenario(args.scenario, runs)
        hidden = {f"{s}.{f}": v for s, f, v in overrides.values() if s != "run"}
        given_sigma = dict(_pair(text) for text in args.sigma)
        sizes = _numbers(args.psd_sizes, "--psd-sizes")
        psd_stresses = _numbers(args.psd_stresses, "--psd-stresses") or None
    except ValueError as exc:  # ScenarioError: the file, field or --set named; a --sigma that is no NAME=NUMBER
        p.error(str(exc))
    sigma = {**DEFAULT_SIGMA, **given_sigma}
    names = [n for n in args.observables.split(",") if n]
    if sizes:
        names.append("psd_percent_finer")
    unknown = [n for n in names if n not in sigma]
    if unknown:  # before the run, which takes minutes
        p.error(f"no noise for {', '.join(unknown)}: give --sigma {unknown[0]}=VALUE")
    world = derive_world(scenario.worlds[0], "measured", args.seed, hidden)
    result = run_scenario(dataclasses.replace(scenario, worlds=[world]), device=args.device)
    model = ModelCurves.from_result(result)
    stresses = np.unique(result.world(0)["stress_MPa"][1:])  # two levels passed in one check share a stress: one row
    try:  # a PSD stress or an observable the run did not record: said, not a traceback
        data = synthetic_measurements(model, 0, stresses, {k: sigma[k] for k in names}, sizes, psd_stresses, seed=args.seed,
                                      source=f"model with {', '.join(t for t in args.set if t not in runs) or 'nothing'} hidden")
    except ValueError as exc:  # CompareError too (pores.csv missing, say)
        p.error(str(exc))
    atomic_write_text(args.out, measurements_csv(data))
    print(f"wrote {args.out}: {len(data)} values")


def _numbers(text: str, option: str) -> list[float]:
    """A comma-separated list of numbers; a ValueError naming ``option`` otherwise."""
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{option} {text}: expected numbers separated by commas") from None


def _pair(text: str) -> tuple[str, float]:
    """``--sigma NAME=VALUE`` as (name, value); a ValueError naming the option otherwise."""
    name, _, value = text.partition("=")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise ValueError(f"--sigma {text}: expected NAME=VALUE, VALUE a number in the observable's unit") from None


if __name__ == "__main__":
    main()
