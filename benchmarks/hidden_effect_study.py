"""A hidden-effect study on the DEM, timed: measurements made by the model with effects hidden
(one truth world per ``--hide``) and one without, each handed to diagnose and then to calibrate
(of the effect the diagnosis names), as ``tests/test_hidden_effects_dem.py`` does at CI size.

Every run shares one deposit (``[deposition] share = "packing"``) and the model's scatter is
that of perturbed replicas of it, so the truths, the design and the fits differ by the effect
alone. Writes ``OUT/study.json`` (reports, values, wall times) and each case's reports.

    python benchmarks/hidden_effect_study.py examples/tiny_cup.toml --out OUT --device cuda \
      --set loading.platen_velocity_m_s=0.05 --set loading.target_stress_MPa=5 \
      --hide wall_friction:contact.wall_friction=0.4 --hide rolling_resistance:contact.rolling_friction=0.35 \
      --observable porosity=0.3 --observable bottom_to_platen_stress_ratio=0.02 --stresses 0.5:5:0.5 \
      --effects wall_friction,rolling_resistance
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from warpdem.batch import run_variants
from warpdem.diagnose import calibrate, calibration_report, diagnose, diagnosis_report, run_design
from warpdem.effects import EFFECTS, with_priors
from warpdem.scenario import derive_world, load_scenario
from warpdem.synthetic import synthetic_measurements


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario")
    p.add_argument("--out", required=True)
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", action="append", default=[], help="scenario override section.field=value")
    p.add_argument("--hide", action="append", default=[], metavar="EFFECT:FIELD=VALUE[,FIELD=VALUE]",
                   help="a truth world: an effect of the catalogue switched on with these parameter values (repeatable)")
    p.add_argument("--observable", action="append", required=True, metavar="NAME=SIGMA", help="measured, with its noise")
    p.add_argument("--stresses", required=True, metavar="FIRST:LAST:STEP", help="measured stresses (MPa)")
    p.add_argument("--effects", required=True, help="candidate effects, comma-separated")
    p.add_argument("--prior", action="append", default=[], metavar="FIELD=LOW:HIGH")
    p.add_argument("--replicas", type=int, default=4)
    p.add_argument("--points", type=int, default=5)
    args = p.parse_args()

    scenario = load_scenario(args.scenario, [*args.set, "deposition.share='packing'"])
    base = scenario.worlds[0]
    priors = {field: tuple(float(x) for x in span.split(":")) for field, _, span in (q.partition("=") for q in args.prior)}
    effects = with_priors({n: EFFECTS[n] for n in args.effects.split(",")}, priors)
    cases = {}
    for hide in args.hide:
        case, _, fields = hide.partition(":")
        cases[case] = {k: float(v) for k, v in (f.split("=") for f in fields.split(","))}
        if sorted(cases[case]) != sorted(q.field for q in EFFECTS[case].parameters):
            p.error(f"--hide {hide}: give every parameter of {case}: {', '.join(q.field for q in EFFECTS[case].parameters)}")
    first, last, step = (float(x) for x in args.stresses.split(":"))
    stresses = np.arange(first, last + 1e-9, step)
    sigma = {name: float(s) for name, s in (o.split("=") for o in args.observable)}
    truths = [derive_world(base, f"truth-{case}", base.seed, EFFECTS[case].overrides([values[q.field] for q in EFFECTS[case].parameters]))
              for case, values in cases.items()]

    def runner(scenario, worlds, device="cpu", client=None, deposits=None):
        return run_variants(scenario, list(worlds) + truths, device=device, deposits=deposits)  # truths after the design

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    design = run_design(scenario, effects, replicas=args.replicas, points=args.points, device=args.device,
                        runner=runner, scatter="perturbed")
    study = {"device": args.device, "design_wall_s": time.perf_counter() - start, "design_worlds": len(design.model.world_names),
             "command_args": vars(args), "cases": {}}
    print(f"design: {study['design_worlds']} worlds, {study['design_wall_s']:.1f} s", flush=True)
    at = len(design.model.world_names) - len(truths)
    data = {case: synthetic_measurements(design.model, at + k, stresses, sigma, seed=11 + k) for k, case in enumerate(cases)}
    data["none"] = synthetic_measurements(design.model, design.replicas[0], stresses, sigma, seed=10)
    for case, measured in data.items():
        start = time.perf_counter()
        d = diagnose(scenario, measured, design)
        text = diagnosis_report(d)
        result = {"hidden": cases.get(case, {}), "missing": d.missing, "diagnose_wall_s": time.perf_counter() - start,
                  "ranking": [{"effect": s.effect, "best": s.best, "chi2_per_point": s.chi2_per_point,
                               "delta_bic": s.delta_bic, "signature_cosine": s.signature_cosine} for s in d.scores],
                  "baseline_chi2_per_point": d.baseline.chi2_per_point}
        if d.missing is not None:
            start = time.perf_counter()
            c = calibrate(scenario, measured, d.missing, design, replicas=args.replicas, device=args.device)
            result.update(calibrate_wall_s=time.perf_counter() - start, values=c.values, sigma=c.sigma, sigma_measured=c.sigma_measured,
                          chi2_per_point={"before": c.before.chi2_per_point, "at_prior": c.at_prior.chi2_per_point,
                                          "after": c.after.chi2_per_point})
            text += "\n" + calibration_report(c)
        (out / f"{case}.md").write_text(text)
        study["cases"][case] = result
        print(text, json.dumps({k: v for k, v in result.items() if k != "ranking"}, default=str), flush=True)
    (out / "study.json").write_text(json.dumps(study, indent=2, default=str) + "\n")


if __name__ == "__main__":
    main()
