"""Command line: ``warpdem run SCENARIO --out DIR``, ``warpdem plot DIR``,
``warpdem compare DIR DATA.csv --out REPORT``, ``warpdem diagnose SCENARIO DATA.csv --out REPORT``
and ``warpdem calibrate SCENARIO DATA.csv --effect NAME --out REPORT``."""
from __future__ import annotations

import argparse
import sys


def _progress_bar(scenario):
    """A tqdm bar over the slowest world's loading progress (stress / target)."""
    from tqdm import tqdm

    targets = [w.loading.target_stress_MPa for w in scenario.worlds]
    bar = tqdm(total=100, unit="%", desc="depositing", mininterval=1.0, bar_format="{desc} |{bar}| {n:.0f}% [{elapsed}<{remaining}]")

    def update(sim, states):
        if any(s.phase == "deposit" for s in states):
            bar.set_description(f"depositing (t = {sim.data.time.numpy().max() * 1e3:.1f} ms)", refresh=False)
            bar.update(0)
            return
        stress = sim.last_report.stress_Pa / 1e6
        fractions = [1.0 if s.phase == "done" else min(stress[w] / targets[w], 1.0) for w, s in enumerate(states)]
        bar.set_description(f"loading, stress {', '.join(f'{x:.1f}' for x in stress)} MPa", refresh=False)
        bar.update(max(100.0 * min(fractions) - bar.n, 0.0))

    return bar, update


def cmd_run(args) -> int:
    from .api import run_scenario
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario, args.set)
    bar, update = (None, None) if args.quiet else _progress_bar(scenario)
    try:
        result = run_scenario(scenario, device=args.device, out_dir=args.out, progress=update)
    finally:
        if bar is not None:
            bar.close()
    for world in scenario.worlds:
        if world.loading.density_scale != 1.0 or world.deposition.gravity_scale != 1.0:
            print(
                f"note: {world.name}: density scaling x{world.loading.density_scale:g},"
                f" deposition gravity x{world.deposition.gravity_scale:g} (recorded in run.json)"
            )
    for w, name in enumerate(result.world_names):
        c = result.world(w)
        status = result.info["worlds"][w]["status"]
        if len(c["stress_MPa"]):
            print(
                f"{name}: {status}; porosity {c['porosity_percent'][0]:.2f} % at {c['stress_MPa'][0]:.2f} MPa"
                f" -> {c['porosity_percent'][-1]:.2f} % at {c['stress_MPa'][-1]:.2f} MPa"
            )
        else:
            print(f"{name}: {status}; no level recorded")
    print(f"wrote {args.out}/curves.csv, psd.csv, generations.csv and run.json ({result.info['wall_time_s']:.1f} s)")
    if not args.no_plots:
        _plot(args.out)
    return 0


def _plot(run_dir) -> None:
    from .plots import plot_run

    paths = plot_run(run_dir)
    print(f"wrote {', '.join(str(p) for p in paths)}")


def cmd_plot(args) -> int:
    from pathlib import Path

    run_dir = Path(args.run_dir)
    if not (run_dir / "curves.csv").is_file():
        raise ValueError(f"{run_dir}: not a run directory (no curves.csv); make one with 'warpdem run'")
    _plot(run_dir)
    return 0


def cmd_compare(args) -> int:
    from .compare import ModelCurves, compare, report_text, write_report
    from .measurements import load_measurements

    model = ModelCurves.from_run_dir(args.run_dir)
    data = load_measurements(args.measurements)
    worlds = None
    if args.world:
        unknown = [n for n in args.world if n not in model.world_names]
        if unknown:
            raise ValueError(f"--world {', '.join(unknown)}: not in this run (worlds: {', '.join(model.world_names)})")
        worlds = [model.world_names.index(n) for n in args.world]
    ranges = [float(x) for x in args.ranges.split(",")]
    if any(b <= a for a, b in zip(ranges, ranges[1:])):
        raise ValueError(f"--ranges {args.ranges}: stress edges must increase")
    comparison = compare(model, data, worlds, ranges)
    paths = write_report(args.out, comparison, model)
    print(report_text(comparison), end="")
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0


def _priors(items) -> dict:
    out = {}
    for item in items or ():
        name, sep, rng = item.partition("=")
        low, colon, high = rng.partition(":")
        try:
            if not sep or not colon:
                raise ValueError
            out[name.strip()] = (float(low), float(high))
        except ValueError:
            raise ValueError(f"--prior {item}: expected FIELD=LOW:HIGH, e.g. contact.wall_friction=0:0.3") from None
    return out


class _Workers:
    """The Dask client of --scheduler, or of a LocalCluster of --workers processes (none for 1)."""

    def __init__(self, args):
        import os

        self.client = None
        if args.scheduler:
            from distributed import Client

            self.client = Client(args.scheduler)
            return
        workers = args.workers or (os.cpu_count() if args.device == "cpu" else 1)
        if workers > 1:
            from .batch import local_client

            self.client = local_client(workers)

    def __enter__(self):
        return self.client

    def __exit__(self, *exc):
        if self.client is not None:
            from .batch import close_client

            close_client(self.client)


def _study_inputs(args):
    import json
    from pathlib import Path

    from .effects import EFFECTS, with_priors
    from .measurements import load_measurements
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario, args.set)
    data = load_measurements(args.measurements)
    effects = with_priors(EFFECTS, _priors(args.prior))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    return scenario, data, effects, out, json


def _check_effects(names, effects, label: str) -> None:
    unknown = [n for n in names if n not in effects]
    if unknown:
        raise ValueError(f"{label}: unknown {', '.join(unknown)} (catalogue: {', '.join(effects)})")


def cmd_diagnose(args) -> int:
    from .diagnose import diagnose, diagnosis_report, run_design
    from .plots import plot_diagnosis
    from .results import atomic_write_text

    scenario, data, effects, out, json = _study_inputs(args)
    if args.effects:
        names = [n.strip() for n in args.effects.split(",") if n.strip()]
        _check_effects(names, effects, f"--effects {args.effects}")
        effects = {n: effects[n] for n in names}
    with _Workers(args) as client:
        design = run_design(scenario, effects, replicas=args.replicas, points=args.points, device=args.device, client=client,
                            scatter=args.scatter)
    d = diagnose(scenario, data, design)
    text = diagnosis_report(d)
    rows = [{k: v for k, v in vars(s).items() if k != "signature"} for s in d.scores]
    atomic_write_text(out / "diagnosis.md", text)
    atomic_write_text(out / "diagnosis.json", json.dumps({"verdict": d.verdict, "missing": d.missing, "scores": rows,
                                                          "baseline_chi2_per_point": d.baseline.chi2_per_point}, indent=2) + "\n")
    plot_diagnosis(d, out / "diagnosis.png")
    print(text, end="")
    print(f"wrote {out}/diagnosis.md, diagnosis.json, diagnosis.png")
    return 0


def cmd_calibrate(args) -> int:
    from .diagnose import calibrate, calibration_report, run_design
    from .plots import plot_calibration
    from .results import atomic_write_text

    scenario, data, effects, out, json = _study_inputs(args)
    _check_effects([args.effect], effects, f"--effect {args.effect}")
    with _Workers(args) as client:
        design = run_design(scenario, effects, names=[args.effect], replicas=args.replicas, points=args.points,
                            device=args.device, client=client, scatter=args.scatter)
        c = calibrate(scenario, data, args.effect, design, replicas=args.replicas, device=args.device, client=client)
    text = calibration_report(c)
    atomic_write_text(out / "calibration.md", text)
    atomic_write_text(out / "calibration.json", json.dumps({
        "effect": c.effect, "values": c.values, "sigma": c.sigma, "prior_values": c.prior_values,
        "chi2_per_point": {"before": c.before.chi2_per_point, "at_prior": c.at_prior.chi2_per_point, "after": c.after.chi2_per_point},
        "history": c.history}, indent=2) + "\n")
    plot_calibration(c, out / "calibration.png")
    print(text, end="")
    print(f"wrote {out}/calibration.md, calibration.json, calibration.png")
    return 0


def _study_arguments(p) -> None:
    p.add_argument("scenario", help="scenario TOML file: its first world is the model")
    p.add_argument("measurements", help="tidy CSV: observable,stress_MPa,diameter_mm,value,sigma,source")
    p.add_argument("--out", required=True, help="report directory")
    p.add_argument("--replicas", type=int, default=3, help="runs of the model for its own scatter (default 3)")
    p.add_argument("--scatter", choices=("packing", "perturbed"), default="packing",
                   help="how replicas differ: packing seeds (scatter between samples: measurements on a real sample), or "
                        "one packing perturbed by 1e-6 of a grain radius (chaos alone: data made by the model on its packing); "
                        "default packing")
    p.add_argument("--points", type=int, default=5, help="design points per effect (default 5)")
    p.add_argument("--prior", action="append", metavar="FIELD=LOW:HIGH", help="replace an effect's prior range (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE", help="override a scenario field")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--workers", type=int, default=0, help="Dask LocalCluster processes (default: CPU cores on cpu, 1 on cuda)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler to run on instead")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="warpdem", description="Polyhedral DEM compaction of sand on NVIDIA Warp")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="deposit and load the samples of a scenario file")
    run.add_argument("scenario", help="scenario TOML file (see scenarios/)")
    run.add_argument("--out", required=True, help="run directory to write (curves.csv, run.json)")
    run.add_argument("--device", default="auto", help="cpu, cuda, cuda:N or auto (default: cuda if present)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override a scenario field, e.g. --set loading.density_scale=100 (repeatable; recorded in run.json)",
    )
    run.add_argument("--no-plots", action="store_true", help="write the tables only (plot later with 'warpdem plot DIR')")
    run.set_defaults(func=cmd_run)
    plot = sub.add_parser("plot", help="draw the figures of a run directory (compaction, PSD, generations)")
    plot.add_argument("run_dir", help="directory written by 'warpdem run'")
    plot.set_defaults(func=cmd_plot)
    cmp = sub.add_parser("compare", help="compare a run with measurements: residuals, z-scores, misfit, where it fails")
    cmp.add_argument("run_dir", help="directory written by 'warpdem run'")
    cmp.add_argument("measurements", help="tidy CSV: observable,stress_MPa,diameter_mm,value,sigma,source")
    cmp.add_argument("--out", required=True, help="report directory (comparison.csv, summary.csv, report.md, compare.png)")
    cmp.add_argument("--world", action="append", help="world(s) to use (default: all, as replicas); repeatable")
    cmp.add_argument("--ranges", default="0,8,30", help="stress range edges in MPa for the summary (default: the paper's stages 0,8,30)")
    cmp.set_defaults(func=cmd_compare)
    diag = sub.add_parser("diagnose", help="rank the effects that are off by how much of the misfit each removes")
    _study_arguments(diag)
    diag.add_argument("--effects", help="comma-separated effects to consider (default: the whole catalogue)")
    diag.set_defaults(func=cmd_diagnose)
    cal = sub.add_parser("calibrate", help="fit one effect's parameters to measurements")
    _study_arguments(cal)
    cal.add_argument("--effect", required=True, help="effect to fit (see warpdem/effects.py)")
    cal.set_defaults(func=cmd_calibrate)
    args = parser.parse_args(argv)

    from .compaction import CompactionError
    from .compare import CompareError
    from .measurements import MeasurementError
    from .scenario import ScenarioError

    try:
        return args.func(args)
    except (ScenarioError, CompactionError, MeasurementError, CompareError, ValueError) as exc:
        print(f"warpdem: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("warpdem: interrupted; no partial output was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
