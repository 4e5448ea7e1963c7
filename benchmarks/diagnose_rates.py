"""How often diagnose names an effect, and which: data sets made by the model itself, with an
effect hidden or with nothing hidden, on packing seeds of their own, scored against one design
(the CLI's: ``--replicas``, 5 points an effect, packing scatter).

Each data set is made as ``examples/make_measurements.py`` makes one (porosity, axial strain,
particle count and the stress ratio at every recorded stress but the first, with
``synthetic.DEFAULT_SIGMA``'s noise, the seed also the noise's); the design is run once and
every data set scored on it, so a rate costs one design and the truths' runs. Prints a line
per data set and the rates; ``--jsonl`` keeps every verdict.

    python benchmarks/diagnose_rates.py examples/tiny_cup.toml --prior breakage.sigma_lim0_MPa=2:8 \
        --hide none --hide contact.rolling_friction=0.35 --hide contact.wall_friction=0.5 \
        --seeds 77 78 79 80 81 82 83 84 85 --jsonl rates.jsonl
"""
from __future__ import annotations

import argparse
import json
import time
from collections import Counter

import numpy as np

from warpdem.batch import run_variants
from warpdem.diagnose import diagnose, run_design
from warpdem.effects import EFFECTS, with_priors
from warpdem.scenario import derive_world, load_scenario, parse_override
from warpdem.synthetic import DEFAULT_SIGMA, synthetic_measurements

MEASURED = ("porosity", "axial_strain", "particle_count", "bottom_to_platen_stress_ratio")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario")
    p.add_argument("--hide", action="append", required=True, metavar="none|SECTION.FIELD=VALUE[,...]",
                   help="what the data sets hide (repeatable): none, or overrides of the model's first world")
    p.add_argument("--seeds", type=int, nargs="+", required=True, help="packing (and noise) seeds of the data sets")
    p.add_argument("--prior", action="append", default=[], metavar="FIELD=LOW:HIGH")
    p.add_argument("--replicas", type=int, default=3)
    p.add_argument("--set", action="append", default=[], help="scenario override section.field=value")
    p.add_argument("--device", default="cpu")
    p.add_argument("--jsonl", help="append one JSON line per data set")
    args = p.parse_args()
    scenario = load_scenario(args.scenario, args.set)
    base = scenario.worlds[0]
    priors = {}
    for text in args.prior:
        field, _, span = text.partition("=")
        low, _, high = span.partition(":")
        priors[field] = (float(low), float(high))
    cases = {h: {} if h == "none" else {f"{s}.{f}": v for s, f, v in map(parse_override, h.split(","))} for h in args.hide}

    start = time.perf_counter()
    truths = [derive_world(base, f"{h}@{seed}", seed, hidden) for h, hidden in cases.items() for seed in args.seeds]
    measured = run_variants(scenario, truths, device=args.device)
    made_s = time.perf_counter() - start
    start = time.perf_counter()
    design = run_design(scenario, with_priors(EFFECTS, priors), replicas=args.replicas, device=args.device)
    design_s = time.perf_counter() - start
    print(f"truths {made_s:.0f} s, design {design_s:.0f} s ({len(design.model.world_names)} runs)")

    named = {h: Counter() for h in cases}
    for w, world in enumerate(truths):
        hide, seed = world.name.split("@")
        rows = measured.curves["world"] == w
        stresses = np.unique(measured.curves["stress_MPa"][rows][1:])
        data = synthetic_measurements(measured, w, stresses, {k: DEFAULT_SIGMA[k] for k in MEASURED}, seed=int(seed))
        d = diagnose(scenario, data, design)
        named[hide][d.missing or "none"] += 1
        print(f"{world.name}: chi2/n {d.baseline.chi2_per_point:.3g}, named {d.missing or 'none'}; {d.verdict[:160]}")
        if args.jsonl:
            with open(args.jsonl, "a") as f:
                f.write(json.dumps({"hidden": hide, "seed": int(seed), "named": d.missing, "verdict": d.verdict,
                                    "baseline_chi2_per_point": d.baseline.chi2_per_point,
                                    "null_delta_bic": None if d.null is None else d.null.delta_bic,
                                    "scores": {s.effect: s.delta_bic for s in d.scores if s.status == "scored"}}) + "\n")
    for hide, counts in named.items():
        print(f"hidden {hide}: " + ", ".join(f"{name} {n} of {len(args.seeds)}" for name, n in counts.most_common()))


if __name__ == "__main__":
    main()
