"""How honest is calibrate's sigma on the DEM? Runs the study of
tests/test_hidden_effects_dem.py (the 40-grain cup, wall friction and rolling resistance
hidden in turn) for other packing seeds, in worker processes on the CPU, and prints one JSON
line a fit (diagnosed effect, fitted value, sigma, the measurements' sigma alone, the pull
(fit - truth) / sigma, misfits before and after) and then how often the truth lies within 2
and 3 stated sigmas, with the median |pull| (0.67 for an exact Gaussian sigma).

    python benchmarks/calibration_coverage.py --seeds 1 2 3 4 5 6 7 8 --workers 2

About a minute a seed on one core of the dev VM.
"""
from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

TESTS = Path(__file__).resolve().parent.parent / "tests"


def study(seed: int) -> list[dict]:
    sys.path.insert(0, str(TESTS))
    import test_hidden_effects_dem as t
    from warpdem.batch import run_variants
    from warpdem.diagnose import calibrate, diagnose, run_design
    from warpdem.scenario import derive_world, parse_scenario
    from warpdem.synthetic import synthetic_measurements

    scenario = parse_scenario(t.CUP.replace("[run]\n", f"[run]\nseed = {seed}\n", 1))
    base = scenario.worlds[0]
    truths = [derive_world(base, f"truth-{name}", base.seed, values) for name, values in t.HIDDEN.items()]

    def runner(scenario, worlds, device="cpu", client=None, deposits=None):
        return run_variants(scenario, list(worlds) + truths, device=device, deposits=deposits)  # as the test's

    design = run_design(scenario, t.EFFECTS_TRIED, replicas=t.REPLICAS, points=5, runner=runner, scatter="perturbed")
    first_truth = len(design.model.world_names) - len(truths)
    rows = []
    for k, (effect, hidden) in enumerate(t.HIDDEN.items()):
        data = synthetic_measurements(design.model, first_truth + k, t.STRESSES_MPA, t.SIGMA, seed=11 + k)
        d = diagnose(scenario, data, design)
        fit = calibrate(scenario, data, effect, design, replicas=t.REPLICAS)
        (field, true), = hidden.items()
        rows.append({
            "seed": seed, "effect": effect, "diagnosed": d.missing, "truth": true, "fit": fit.values[field],
            "sigma": fit.sigma[field], "sigma_measured": fit.sigma_measured[field],
            "pull": (fit.values[field] - true) / fit.sigma[field],
            "chi2_per_point_before": fit.before.chi2_per_point, "chi2_per_point_after": fit.after.chi2_per_point,
            "after_at_noise_level": bool(fit.after.at_noise_level()),
        })
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", required=True)
    p.add_argument("--workers", type=int, default=1)
    args = p.parse_args()
    rows = []
    with ProcessPoolExecutor(args.workers) as pool:
        for seed_rows in pool.map(study, args.seeds):
            for row in seed_rows:
                print(json.dumps(row), flush=True)
            rows += seed_rows
    pulls = np.abs([r["pull"] for r in rows])
    print(f"{len(rows)} fits: truth within 2 sigma {np.mean(pulls < 2):.0%}, within 3 sigma {np.mean(pulls < 3):.0%}, "
          f"median |pull| {np.median(pulls):.2f}; effect diagnosed {sum(r['diagnosed'] == r['effect'] for r in rows)}, "
          f"after at the noise level {sum(r['after_at_noise_level'] for r in rows)}")


if __name__ == "__main__":
    main()
