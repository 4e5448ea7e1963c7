"""Command line: ``warpdem run SCENARIO --out DIR``, ``warpdem plot DIR`` and
``warpdem compare DIR MEASUREMENTS.csv --out REPORT``."""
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
