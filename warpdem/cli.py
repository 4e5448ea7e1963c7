"""Command line: ``warpdem run SCENARIO --out DIR``, ``warpdem resume SNAPSHOT --out DIR``, ``warpdem plot DIR``,
``warpdem compare DIR DATA.csv --out REPORT``, ``warpdem diagnose SCENARIO DATA.csv --out REPORT``
and ``warpdem calibrate SCENARIO DATA.csv --effect NAME --out REPORT``."""
from __future__ import annotations

import argparse
import math
import sys
import warnings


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
    from .api import earlier_run_files, run_scenario
    from .scenario import load_scenario

    if args.workers < 1:
        raise ValueError(f"--workers: must be >= 1, got {args.workers}")
    if args.batches < 0:
        raise ValueError(f"--batches: must be >= 1 (0: one per worker), got {args.batches}")
    sweep = args.workers > 1 or args.scheduler
    if args.batches and not sweep:  # one state here has no batches: said, not ignored
        raise ValueError(f"--batches {args.batches}: batches run on Dask workers; give --workers N (N > 1) or --scheduler")
    scenario = load_scenario(args.scenario, args.set)
    earlier = earlier_run_files(args.out)  # an interrupted run's snapshots count: it leaves them
    if earlier:
        # a sweep's batches write into the directory from their start; a run's first output is a snapshot or its tables
        when = "" if sweep else " once it writes its first snapshot or its tables (stopped or failed before, it leaves it as it is)"
        print(f"note: {args.out} holds an earlier run ({', '.join(earlier[:3])}{', ...' if len(earlier) > 3 else ''}): this run"
              f" replaces it, snapshots included{when}")
    if sweep:
        return _run_on_workers(scenario, args)
    code, result = _run_and_summarise(scenario, args, lambda progress: run_scenario(scenario, device=args.device, out_dir=args.out,
                                                                                   progress=progress))
    return _said_failed(code, result, args.out)


def _run_on_workers(scenario, args) -> int:
    """``warpdem run --workers N`` / ``--scheduler``: the worlds in batches on Dask workers."""
    from .api import resolve_device, run_on_workers

    device = resolve_device(args.device)
    with _Workers(args) as client:
        print(f"{len(scenario.worlds)} worlds on {len(client.scheduler_info()['workers'])} Dask workers ({device})", flush=True)
        result = _written_if_failed(lambda: run_on_workers(scenario, client, device, args.out, args.batches or None))
    print(f"{len(result.info['batches'])} batches:")
    for b in result.info["batches"]:
        print(f"  {', '.join(b['worlds'])}: {b['device']} on {b['host']}, {b['wall_time_s']:.1f} s")
    _summarise(scenario, result, args.out)
    return _said_failed(_draw(args), result, args.out)


def cmd_resume(args) -> int:
    from .snapshot import read_snapshot, resume_run, with_target

    if args.max_wall_time_s is not None and not args.max_wall_time_s >= 0:
        raise ValueError(f"--max-wall-time-s: must be >= 0 (0: no limit), got {args.max_wall_time_s}")
    if args.target_stress_mpa is not None and not (math.isfinite(args.target_stress_mpa) and args.target_stress_mpa > 0):
        raise ValueError(f"--target-stress-MPa: must be a finite stress > 0, got {args.target_stress_mpa}")
    snap = read_snapshot(args.snapshot)
    # the progress bar runs to the target the resume loads to
    scenario = (snap if args.target_stress_mpa is None else with_target(snap, args.target_stress_mpa)).scenario
    code, result = _run_and_summarise(scenario, args, lambda progress: resume_run(
        args.snapshot, args.out, args.device, progress, args.max_wall_time_s, args.target_stress_mpa, snap))
    sweep = result.info.get("sweep_regathered")
    if sweep is not None:  # a sweep's batch: the sweep's tables were gathered again
        print(f"gathered {sweep}/curves.csv, psd.csv, generations.csv and run.json again from its batches")
        if not args.no_plots and code == 0:
            _plot(sweep)
    return _said_failed(code, result, args.out)


def _run_and_summarise(scenario, args, run):
    """``run(progress)`` under a progress bar (unless --quiet), then the summary and figures:
    (exit code, result)."""
    bar, update = (None, None) if args.quiet else _progress_bar(scenario)
    try:
        result = _written_if_failed(lambda: run(update))
    finally:
        if bar is not None:
            bar.close()
    _summarise(scenario, result, args.out)
    return _draw(args), result


def _written_if_failed(run):
    """``run()``'s result, also where some of its worlds failed and the others' results were
    written (``compaction.WorldsFailed``): those are summarised and drawn like any run's, and
    ``_said_failed`` then names the failed worlds. Where nothing was written, the error stands."""
    from .compaction import WorldsFailed

    try:
        return run()
    except WorldsFailed as exc:
        if not exc.written:
            raise
        return exc.result


def _said_failed(code: int, result, out) -> int:
    """The exit code: the figures' ``code``, or 2 with the failed worlds named where some failed."""
    from .compaction import failure_message

    message = failure_message(result, out)
    if message:
        print(f"warpdem: error: {message}", file=sys.stderr)
        return 2
    return code


def _draw(args) -> int:
    """A finished run's figures (unless --no-plots); interrupted, says the run is complete."""
    if not args.no_plots:
        try:
            _plot(args.out)
        except KeyboardInterrupt:
            print(f"warpdem: interrupted while drawing the figures; the run is complete and its tables are written:"
                  f" 'warpdem plot {args.out}' draws them", file=sys.stderr)
            return 130
    return 0


def _summarise(scenario, result, out) -> None:
    import numpy as np

    for world in scenario.worlds:
        if world.loading.density_scale != 1.0 or world.deposition.gravity_scale != 1.0:
            print(
                f"note: {world.name}: density scaling x{world.loading.density_scale:g},"
                f" deposition gravity x{world.deposition.gravity_scale:g} (recorded in run.json)"
            )
    for world, facts in zip(scenario.worlds, result.info["worlds"]):
        if not facts["deposition_at_rest"] and math.isfinite(facts["deposition_time_s"]):
            print(f"warning: {world.name}: deposition ended at its time limit ({facts['deposition_time_s']:.3g} s) before the grains"
                  f" came to rest (rms speed under {world.deposition.rest_velocity_m_s:g} m/s after the fall): the loading"
                  " started from a packing still moving; a longer [deposition] max_time_s lets it settle")
        scaling = facts["partial_density_scaling"]
        if scaling["time_step_s"] > 0.0:
            added = {"mass": scaling["inertial_mass_added_percent"], "moments": scaling["inertial_moments_added_percent"]}
            over = " and ".join(name for name, percent in added.items() if percent > 10.0)
            print(
                f"note: {world.name}: partial density scaling to {scaling['time_step_s']:g} s: {scaling['grains_scaled']} grains,"
                f" inertial mass +{added['mass']:.3g} % (up to x{scaling['largest_mass_scale']:.3g}),"
                f" inertial moments +{added['moments']:.3g} % (up to x{scaling['largest_moment_scale']:.3g}) (run.json)"
                + (f"; the {over} over a tenth of the sample's: a shorter time step would keep its dynamics closer" if over else "")
            )
    for w, name in enumerate(result.world_names):
        c = result.world(w)
        late = np.flatnonzero(np.diff(c["step"]) == 0)  # rows of the same check as the row after
        if len(late):
            examples = ", ".join(f"{c['level_MPa'][k]:g} MPa at {c['stress_MPa'][k]:.3g}" for k in late[:3])
            print(f"note: {name}: {len(late)} of {len(c['step'])} levels recorded at the state of the check after a"
                  f" higher level ({examples}{', ...' if len(late) > 3 else ''}): the stress rose past several levels"
                  f" within one check ([run] check_interval = {scenario.run.check_interval} steps); a shorter check interval"
                  " or a slower platen records each apart (level_MPa says which level a row stands for)")
        _note_a_late_reference(name, c, scenario.run.check_interval)
        _warn_of_disequilibrium(name, c, scenario.worlds[w].loading.platen_velocity_m_s)
        status = result.info["worlds"][w]["status"]
        if len(c["stress_MPa"]):
            print(
                f"{name}: {status}; porosity {c['porosity_percent'][0]:.2f} % at {c['stress_MPa'][0]:.2f} MPa"
                f" -> {c['porosity_percent'][-1]:.2f} % at {c['stress_MPa'][-1]:.2f} MPa"
            )
        else:
            print(f"{name}: {status}; no level recorded")
    pores = ", pores.csv" if getattr(result, "pores", None) is not None else ""
    print(f"wrote {out}/curves.csv, psd.csv, generations.csv{pores} and run.json ({result.info['wall_time_s']:.1f} s)")
    from .results import not_of_a_run

    others = not_of_a_run(out)
    if others:
        print(f"note: {out} also holds {', '.join(others)}, made before this run and left as they were: they may be of the"
              " run it replaced")
    if any("wall time limit" in facts["status"] for facts in result.info["worlds"]) and scenario.run.snapshots:
        from .results import batch_dirs
        from .snapshot import list_snapshots

        for run_dir in batch_dirs(out) or [out]:  # a sweep's batches keep their own snapshots
            snapshots = list_snapshots(run_dir)
            if snapshots:  # none where it stopped before its first check
                print(f"continue with: warpdem resume {snapshots[-1]} --out {run_dir}")


# Platen and bottom-plate stresses further apart than this ratio at a recorded level: the
# sample is far from quasi-static equilibrium (wall friction alone takes some 10-30 % off the
# bottom's; a platen that has lost its grains reads far less than the bottom).
EQUILIBRIUM_RATIO = 2.0 / 3.0


LATE_REFERENCE = 1.5  # a first row above 1.5 times its level gets a note


def _note_a_late_reference(name: str, curves: dict, check_interval: int) -> None:
    """A note where a world's first row, the reference state (H0 of the porosity, the zero of
    the axial strain), stands well above its level: the first check past it came late (the
    tiny cup's third packing at 0.24 MPa for its 0.1)."""
    if not len(curves["stress_MPa"]):
        return
    level, stress = float(curves["level_MPa"][0]), float(curves["stress_MPa"][0])
    if stress > LATE_REFERENCE * level:
        print(f"note: {name}: the reference state, the first row ({level:g} MPa), is at {stress:.3g} MPa: the stress passed"
              f" {level:g} MPa within one check ([run] check_interval = {check_interval} steps), so H0 of the porosity and the"
              " zero of the axial strain are there; a shorter check interval or a slower platen takes them nearer the level")


def _warn_of_disequilibrium(name: str, c: dict, platen_velocity_m_s: float) -> None:
    import numpy as np

    platen, bottom = c["platen_stress_MPa"], c["bottom_stress_MPa"]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.minimum(platen, bottom) / np.maximum(platen, bottom)
    apart = np.flatnonzero(ratio < EQUILIBRIUM_RATIO)
    if len(apart):
        k = apart[np.argmin(ratio[apart])]
        print(f"warning: {name}: at {len(apart)} of {len(ratio)} levels the platen and the bottom plate disagree by more than"
              f" a factor {1 / EQUILIBRIUM_RATIO:g} (worst at {c['level_MPa'][k]:g} MPa: platen {platen[k]:.3g} MPa, bottom"
              f" {bottom[k]:.3g} MPa): the sample is far from quasi-static equilibrium there, its stress the mean of the two;"
              f" a slower platen (loading.platen_velocity_m_s, now {platen_velocity_m_s:g} m/s) lets it follow")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("warpdem")
    except PackageNotFoundError:  # run from a checkout that was not installed
        return "(not installed)"


def _plot(run_dir) -> None:
    from .plots import plot_run

    paths = plot_run(run_dir)
    print(f"wrote {', '.join(str(p) for p in paths)}")
    drawn = {p.name for p in paths}  # plot_run skips the figure of a table the run did not write
    missing = [table for table in ("psd.csv", "generations.csv") if table.replace(".csv", ".png") not in drawn]
    if missing:
        print(f"note: no {' or '.join(missing)} in {run_dir}: " + " and ".join(t.replace(".csv", ".png") for t in missing) + " not drawn")


def cmd_plot(args) -> int:
    _plot(args.run_dir)  # plot_run names a missing or bad file of the directory
    return 0


def cmd_report(args) -> int:
    from .report import main_report

    return main_report(args.run_dirs, args.out, args.with_breakage, args.without_breakage, args.format, args.replicas)


def cmd_view(args) -> int:
    from .live_view import view_run

    return view_run(args.run_dir, web=args.web)


def cmd_pores(args) -> int:
    from .pores import run_pores

    if args.voxel_mm is not None and not args.voxel_mm > 0:
        raise ValueError(f"--voxel-mm: must be > 0, got {args.voxel_mm}")
    if args.workers < 1:
        raise ValueError(f"--workers: must be >= 1, got {args.workers}")
    voxel_m = None if args.voxel_mm is None else args.voxel_mm * 1e-3
    table = run_pores(args.run_dir, voxel_m, not args.no_permeability, args.device, args.workers, args.update)
    size = table["voxel_size_mm"][0] if len(table["voxel_size_mm"]) else float("nan")
    print(f"wrote {args.run_dir}/pores.csv: {len(table['world'])} rows at {size:.4g} mm voxels")
    return 0


LEVEL_HELP = ("the snapshot of the check at which the world recorded this nominal stress level (curves.csv's level_MPa);"
              " a snapshot file given must be that one")


def _packing(source: str, world: str, level_MPa: float | None = None):
    """The packing of one world, and where it came from (a dict: ``snapshot`` path, ``step``,
    ``world`` name, ``levels_MPa`` the world recorded at that snapshot's check): of a snapshot
    file, of a run directory's last snapshot, or, with ``level_MPa``, of the snapshot written
    at the check where the world recorded that nominal level (MPa). Prints which snapshot."""
    from pathlib import Path

    from .snapshot import last_snapshot, read_snapshot, snapshot_at_level

    path = Path(source)
    if level_MPa is not None:
        if not 0.0 <= level_MPa < math.inf:
            raise ValueError(f"--level: must be a finite stress >= 0 in MPa, got {level_MPa:g}")
        snap = snapshot_at_level(path, world, level_MPa, option=f"--level {level_MPa:g}")
    else:
        snap = read_snapshot(last_snapshot(path) if path.is_dir() else path)
    w = snap.world_index(world)
    levels = snap.levels_recorded(w)
    at = snap.state_text(w)
    print(f"snapshot {snap.path} (step {snap.step}): world {snap.world_names[w]!r} {at}")
    provenance = {"snapshot": str(snap.path), "step": snap.step, "world": snap.world_names[w], "levels_MPa": levels.tolist()}
    return snap.packing(w), provenance


def cmd_export(args) -> int:
    from .export import check_output, export_container, export_packing

    # both files checked before either is written: a bad --container must not leave the packing's alone
    for path in (args.path, args.container) if args.container else (args.path,):
        check_output(path)
    packing, _ = _packing(args.source, args.world, args.level)
    written = [export_packing(packing, args.path, args.unit)]
    if args.container:
        written.append(export_container(packing, args.container, args.unit))
    print(f"wrote {', '.join(map(str, written))} ({len(packing)} grains at {packing.stress_MPa:.3g} MPa, {args.unit})")
    return 0


def cmd_slice(args) -> int:
    from .slices import label_paths, save_slice_png

    # checked here so that the errors speak of the options, in mm, not of slice_image's metres
    if not 0 < args.pixel_mm < math.inf:
        raise ValueError(f"--pixel-mm: must be a finite number > 0, got {args.pixel_mm}")
    if args.extent_mm is not None:
        u_min, u_max, v_min, v_max = args.extent_mm
        if not (u_max > u_min and v_max > v_min):
            raise ValueError(f"--extent-mm {' '.join(f'{x:g}' for x in args.extent_mm)}: needs UMAX > UMIN and VMAX > VMIN")
    # before the snapshot is read: a wrong suffix or place is said at once
    labels = [] if args.labels is None else list(label_paths(args.labels).values())
    packing, source = _packing(args.source, args.world, args.level)
    origin = args.origin_mm if args.origin_mm is not None else (0.0, 0.0, 0.5 * packing.platen_height_m * 1e3)
    image = save_slice_png(packing, args.path, origin, args.normal, args.pixel_mm, args.extent_mm, args.labels, source)
    rows, cols = image.grain.shape
    print(f"wrote {', '.join(map(str, [args.path, *labels]))}: slice porosity {100.0 * image.porosity:.1f} % at"
          f" {packing.stress_MPa:.3g} MPa" + (f"; labels {rows} x {cols} pixels of {args.pixel_mm:g} mm" if labels else ""))
    return 0


def cmd_compare(args) -> int:
    from .compare import ModelCurves, compare, report_text, write_report
    from .measurements import load_measurements
    from .results import world_index

    model = ModelCurves.from_run_dir(args.run_dir)
    data = load_measurements(args.measurements)
    worlds = None
    if args.world:
        worlds = [world_index(model.world_names, n) for n in args.world]
        unknown = [n for n, w in zip(args.world, worlds) if w is None]
        if unknown:
            raise ValueError(f"--world {', '.join(unknown)}: not in this run (worlds: {', '.join(model.world_names)})")
    try:
        ranges = [float(x) for x in args.ranges.split(",")]
    except ValueError:
        raise ValueError(f"--ranges {args.ranges}: expected stress edges in MPa separated by commas, e.g. 0,8,30") from None
    if not all(math.isfinite(x) for x in ranges) or any(b <= a for a, b in zip(ranges, ranges[1:])):
        raise ValueError(f"--ranges {args.ranges}: stress edges must be finite and increase")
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


def _study_inputs(args, names, label: str, calibrating: bool = False):
    """The scenario, measurements and effect catalogue (with --prior) of diagnose and calibrate,
    and the report directory; ``names`` (None: every applicable effect) are the effects the
    design will run, named by ``label`` in errors (``calibrating``: each must be able to act;
    diagnose reports one that cannot as not tried). Every input is checked before the directory
    is made, and the design runs for minutes to hours after: bad input fails at once and
    leaves nothing behind."""
    from .diagnose import applicable, check_inputs, check_prerequisites
    from .effects import EFFECTS, with_priors
    from .measurements import load_measurements
    from .results import make_output_dir
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario, args.set)
    data = load_measurements(args.measurements)
    check_inputs(scenario, data)
    effects = with_priors(EFFECTS, _priors(args.prior))
    if names is not None:
        _check_effects(names, effects, label)
    for name in names if calibrating else ():
        check_prerequisites(scenario, name)
    if args.replicas < 1:
        raise ValueError(f"--replicas: must be >= 1, got {args.replicas}")
    if args.workers < 0:
        raise ValueError(f"--workers: must be >= 1 (0: one per CPU core), got {args.workers}")
    designed = applicable(scenario.worlds[0], effects) if names is None else names
    need = max((len(effects[n].parameters) for n in designed), default=0) + 1
    if args.points < need:
        raise ValueError(f"--points: must be >= {need} for an effect of {need - 1} parameter(s) (the emulator's linear part"
                         f" needs a run more), got {args.points}")
    out = make_output_dir(args.out, "the report")
    return scenario, data, effects, out


def _check_effects(names, effects, label: str) -> None:
    unknown = [n for n in names if n not in effects]
    if unknown:
        raise ValueError(f"{label}: unknown {', '.join(unknown)} (catalogue: {', '.join(effects)})")


def cmd_diagnose(args) -> int:
    from .diagnose import diagnose, diagnosis_report, run_design
    from .plots import plot_diagnosis
    from .results import atomic_write_text, json_text

    names = [n.strip() for n in args.effects.split(",") if n.strip()] if args.effects is not None else None
    if names == []:  # "" or ",": had run the baseline alone (",") or every effect ("") and reported that
        from .effects import EFFECTS

        raise ValueError(f"--effects {args.effects!r}: names no effect; give one or more of {', '.join(EFFECTS)}, comma-separated"
                         " (or leave --effects out for every effect that applies)")
    scenario, data, effects, out = _study_inputs(args, names, f"--effects {args.effects}")
    if names is not None:
        effects = {n: effects[n] for n in names}
    with _Workers(args) as client:
        design = run_design(scenario, effects, replicas=args.replicas, points=args.points, device=args.device, client=client,
                            scatter=args.scatter)
    d = diagnose(scenario, data, design)
    text = diagnosis_report(d)
    rows = [{k: v for k, v in vars(s).items() if k != "signature"} for s in d.scores]
    atomic_write_text(out / "diagnosis.md", text)
    # the null check: the evidence each baseline replica, left out as if it were the data, gave
    null = None if d.null is None else {**vars(d.null), "threshold_delta_bic": d.null.threshold()}
    atomic_write_text(out / "diagnosis.json", json_text({"verdict": d.verdict, "missing": d.missing, "scores": rows,
                                                         "baseline_chi2_per_point": d.baseline.chi2_per_point, "null_check": null}))
    plot_diagnosis(d, out / "diagnosis.png")
    print(text, end="")
    print(f"wrote {out}/diagnosis.md, diagnosis.json, diagnosis.png")
    return 0


def cmd_calibrate(args) -> int:
    from .diagnose import calibrate, calibration_report, run_design
    from .plots import plot_calibration, plot_calibration_fit
    from .results import atomic_write_text, json_text

    scenario, data, effects, out = _study_inputs(args, [args.effect], f"--effect {args.effect}", calibrating=True)
    with _Workers(args) as client:
        design = run_design(scenario, effects, names=[args.effect], replicas=args.replicas, points=args.points,
                            device=args.device, client=client, scatter=args.scatter)
        c = calibrate(scenario, data, args.effect, design, replicas=args.replicas, device=args.device, client=client)
    text = calibration_report(c)
    atomic_write_text(out / "calibration.md", text)
    atomic_write_text(out / "calibration.json", json_text({
        "effect": c.effect, "values": c.values,
        "sigma": c.sigma, "sigma_measured": c.sigma_measured,  # an unconstrained parameter's (infinite) as null
        "degrees_of_freedom": {k: c.degrees_of_freedom(k) for k in c.values},  # of sigma (Welch-Satterthwaite); inf as null
        "interval_68": {k: c.interval(k, 0.68) for k in c.values}, "interval_95": {k: c.interval(k, 0.95) for k in c.values},
        "at_prior_bound": c.at_bound, "replicas": c.replicas,
        "prior_values": c.prior_values,
        "chi2_per_point": {"before": c.before.chi2_per_point, "at_prior": c.at_prior.chi2_per_point, "after": c.after.chi2_per_point,
                           "emulated_at_fit": c.emulated_chi2_per_point},
        "fit_failed": c.fit_failed(),
        "history": c.history}))
    plot_calibration(c, out / "calibration.png")
    plot_calibration_fit(c, out / "calibration_fit.png")
    print(text, end="")
    print(f"wrote {out}/calibration.md, calibration.json, calibration.png, calibration_fit.png")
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
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE", help="override a scenario field (repeatable)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--workers", type=int, default=0, help="Dask LocalCluster processes (default: CPU cores on cpu, 1 on cuda)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler to run on instead")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="warpdem", description="Polyhedral DEM compaction of sand on NVIDIA Warp")
    parser.add_argument("--version", action="version", version=f"warpdem {_version()}")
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
    run.add_argument("--workers", type=int, default=1,
                     help="run the worlds in batches on a Dask LocalCluster of this many processes, one GPU each on cuda "
                          "(default 1: one state here)")
    run.add_argument("--scheduler", help="address of an existing Dask scheduler whose workers run the batches")
    run.add_argument("--batches", type=int, default=0, help="batches of worlds (default: one per worker)")
    run.set_defaults(func=cmd_run)
    res = sub.add_parser("resume", help="continue a run from one of its snapshots (DIR/snapshots/step_*.h5)")
    res.add_argument("snapshot", help="HDF5 snapshot written by 'warpdem run'")
    res.add_argument("--out", required=True, help="run directory to write (may be the snapshot's own)")
    res.add_argument("--device", help="cpu or cuda (default: the device that wrote the snapshot)")
    res.add_argument("--max-wall-time-s", type=float, metavar="S",
                     help="stop after S seconds of wall time (0: no limit; default: the run's [run] max_wall_time_s)")
    res.add_argument("--target-stress-MPa", dest="target_stress_mpa", type=float, metavar="MPA",
                     help="load on to this stress, above every world's target: a finished run goes on from its snapshot")
    res.add_argument("--quiet", action="store_true", help="no progress bar")
    res.add_argument("--no-plots", action="store_true", help="write the tables only")
    res.set_defaults(func=cmd_resume)
    plot = sub.add_parser("plot", help="draw the figures of a run directory (compaction, PSD, generations)")
    plot.add_argument("run_dir", help="directory written by 'warpdem run'")
    plot.set_defaults(func=cmd_plot)
    rep = sub.add_parser("report", help="paper figures of one run or a set of runs, and the with/without-breakage comparison")
    rep.add_argument("run_dirs", nargs="+", metavar="RUN", help="directories written by 'warpdem run'")
    rep.add_argument("--out", help="report directory (default RUN/report for one run; needed for several)")
    rep.add_argument("--with", dest="with_breakage", action="append", default=[], metavar="RUN:WORLD",
                     help="a world with breakage, compared with the --without at the same position (repeatable; WORLD = name or index;"
                          " default: every pair of worlds that differ only in [breakage])")
    rep.add_argument("--without", dest="without_breakage", action="append", default=[], metavar="RUN:WORLD")
    rep.add_argument("--format", default="png", metavar="png,pdf,svg",
                     help="figure formats, comma-separated (default png, 300 dpi; pdf or svg, vector, for a paper)")
    rep.add_argument("--replicas", choices=("lines", "band"), default="lines",
                     help="lines: a line per world (default); band: a line per group of replicas (worlds that differ only in name,"
                          " seed and loading.perturbation_seed) at their mean with a band of +-1 s.d., numbers in replica_curves.csv")
    rep.set_defaults(func=cmd_report)
    view = sub.add_parser("view", help="open a run's rerun recording (DIR/run.rrd) in the rerun viewer")
    view.add_argument("run_dir", help="directory written by 'warpdem run' with [run] rerun = \"file\" or \"live\"")
    view.add_argument("--web", action="store_true", help="serve the web viewer (for a machine with no display)")
    view.set_defaults(func=cmd_view)
    pores = sub.add_parser("pores", help="pore networks of a run's snapshots after the run: DIR/pores.csv")
    pores.add_argument("run_dir", help="directory written by 'warpdem run' (with snapshots)")
    pores.add_argument("--voxel-mm", type=float, help="voxel edge in mm (default: the median grain diameter / 25, converged for"
                       " porosity and permeability)")
    pores.add_argument("--no-permeability", action="store_true", help="skip the Stokes flow (the slow part)")
    pores.add_argument("--device", default="cpu", help="device of the voxelisation (default cpu)")
    pores.add_argument("--workers", type=int, default=1, help="snapshots extracted at once, in separate processes (default 1)")
    pores.add_argument("--update", action="store_true",
                       help="keep DIR/pores.csv's rows and extract only the levels it lacks (e.g. after a resume)")
    pores.set_defaults(func=cmd_pores)
    exp = sub.add_parser("export", help="STL or PLY of a packing (grains coloured by breakage generation)")
    exp.add_argument("source", help="a snapshot (.h5) or a run directory (its last snapshot, or with --level that level's)")
    exp.add_argument("path", help="output file, .stl or .ply")
    exp.add_argument("--world", default="0", help="world name or index (default 0)")
    exp.add_argument("--level", type=float, metavar="MPA", help=LEVEL_HELP)
    exp.add_argument("--unit", default="mm", choices=("mm", "m", "um"), help="length unit of the file (default mm)")
    exp.add_argument("--container", help="also write the sample boundary (wall, plate, platen) to this .stl/.ply")
    exp.set_defaults(func=cmd_export)
    slc = sub.add_parser("slice", help="2-D slice of a packing at any position and angle, as a PNG (and a labelled image)")
    slc.add_argument("source", help="a snapshot (.h5) or a run directory (its last snapshot, or with --level that level's)")
    slc.add_argument("path", help="output .png")
    slc.add_argument("--origin-mm", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                     help="a point of the plane (default: the sample's centre)")
    slc.add_argument("--normal", type=float, nargs=3, default=(1.0, 0.0, 0.0), metavar=("NX", "NY", "NZ"),
                     help="plane normal (default 1 0 0: a vertical section through the axis)")
    slc.add_argument("--pixel-mm", type=float, default=0.01, help="pixel size in mm (default 0.01)")
    slc.add_argument("--extent-mm", type=float, nargs=4, metavar=("UMIN", "UMAX", "VMIN", "VMAX"),
                     help="in-plane window about the origin, mm (default: the plane's section of the sample); a vertical"
                          " section's figure shows V plus the origin's height as z")
    slc.add_argument("--world", default="0", help="world name or index (default 0)")
    slc.add_argument("--level", type=float, metavar="MPA", help=LEVEL_HELP)
    slc.add_argument("--labels", metavar="FILE",
                     help="also write the slice's pixels, one file pixel per slice pixel, to FILE (.tif, .tiff or .npy): uint8"
                          " 0 pore, 1 solid, 255 outside the sample; grain ids (0 none, grain index + 1) in FILE_grains; the"
                          " pixel size and the plane in the metadata (a TIFF's description and resolution, NAME.json beside NAME.npy)")
    slc.set_defaults(func=cmd_slice)
    cmp = sub.add_parser("compare", help="compare a run with measurements: residuals, z-scores, misfit, where it fails")
    cmp.add_argument("run_dir", help="directory written by 'warpdem run'")
    cmp.add_argument("measurements", help="tidy CSV: observable,stress_MPa,diameter_mm,value,sigma,source")
    cmp.add_argument("--out", required=True, help="report directory (comparison.csv, summary.csv, report.md, compare.png)")
    cmp.add_argument("--world", action="append", help="world(s) to use, by name or index (default: all, as replicas); repeatable")
    cmp.add_argument("--ranges", default="0,8,30", help="stress range edges in MPa for the summary (default: the paper's stages 0,8,30)")
    cmp.set_defaults(func=cmd_compare)
    from .effects import EFFECTS

    diag = sub.add_parser("diagnose", help="rank the effects that are off by how much of the misfit each removes")
    _study_arguments(diag)
    diag.add_argument("--effects", help=f"comma-separated effects to consider, of {', '.join(EFFECTS)} (default: all that apply)")
    diag.set_defaults(func=cmd_diagnose)
    cal = sub.add_parser("calibrate", help="fit one effect's parameters to measurements")
    _study_arguments(cal)
    cal.add_argument("--effect", required=True, help=f"effect to fit: one of {', '.join(EFFECTS)}")
    cal.set_defaults(func=cmd_calibrate)
    args = parser.parse_args(argv)

    from .compaction import CompactionError
    from .compare import CompareError
    from .measurements import MeasurementError
    from .scenario import ScenarioError

    found_before = _snapshot_files(args) if args.command in ("run", "resume") else {}
    try:
        if getattr(args, "device", None) is not None:  # a CUDA device asked for where there is none: said so, not Warp's traceback
            from .api import resolve_device

            args.device = resolve_device(args.device)
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return args.func(args)
    # OSError: an unreadable input or an output that cannot be written (its message names the path)
    except (ScenarioError, CompactionError, MeasurementError, CompareError, ValueError, OSError) as exc:
        print(f"warpdem: error: {exc}", file=sys.stderr)
        return 2
    except (MemoryError, RuntimeError) as exc:
        # the host's (numpy's) or the device's memory (Warp's "Failed to allocate N bytes on
        # device 'cuda:0'", a RuntimeError), for a state in range but too large for the device:
        # said as such, not as a traceback from deep inside; any other RuntimeError is a bug and
        # stands as one
        if isinstance(exc, RuntimeError) and "Failed to allocate" not in str(exc):
            raise
        print(f"warpdem: error: out of memory{f' ({exc})' if str(exc) else ''}: the state does not fit"
              + (f" the device's memory ({args.device})" if getattr(args, "device", None) else " in memory")
              + ": fewer grains ([grains] count) or worlds, or a device with more memory; what was written before is whole",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("warpdem: interrupted; no partial output was written" + (
            f"; {_where_to_continue(args, found_before)}" if args.command in ("run", "resume") else ""), file=sys.stderr)
        return 130


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as the CLI says its others, ``warning: ...``, not Python's "file:line:
    UserWarning:" and the source line of warpdem that raised it."""
    print(f"warning: {message}", file=sys.stderr if file is None else file)


def _snapshot_files(args) -> dict:
    """The snapshots in the command's --out as they are now: path -> (inode, mtime), which a
    snapshot written later (under a temporary name, then renamed into place) does not keep."""
    from .snapshot import list_snapshots

    return {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in list_snapshots(args.out)}


def _where_to_continue(args, found_before: dict) -> str:
    """For an interrupted run or resume: the snapshot it wrote last (one not among
    ``found_before``, ``_snapshot_files`` at the command's start), or what is left where it
    wrote none."""
    from pathlib import Path

    from .results import RUN_FILES, batch_dirs
    from .snapshot import list_snapshots

    out = Path(args.out)
    if args.command == "run" and (args.workers > 1 or args.scheduler):
        return f"each batch's snapshots are in its own directory, {out}/batch_K/snapshots: resume them one by one"
    snapshots = list_snapshots(out)
    written = [p for p in snapshots if found_before.get(p) != (p.stat().st_ino, p.stat().st_mtime_ns)]
    if written:
        return f"the snapshots written so far are whole: continue with 'warpdem resume {written[-1]} --out {out}'"
    if args.command == "resume":
        return f"no snapshot was written since the resume began: resume {args.snapshot} again"
    if snapshots or batch_dirs(out) or any((out / name).is_file() for name in RUN_FILES):
        return f"no snapshot was written: the earlier run in {out} is left as it was"
    return "no snapshot was written: nothing to resume"

if __name__ == "__main__":
    sys.exit(main())
