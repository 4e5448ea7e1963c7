"""Figures of one run or a set of runs, for a paper: ``warpdem report RUN... --out DIR``.

Every world of every run is one line, labelled "run/world" and drawn in the same colour in every
figure; with ``replicas="band"`` (``--replicas band``) every group of replicas is one line, at
their mean, with a band of +-1 s.d. (``replicas.py``), and ``replica_curves.csv`` is written.
The figures are drawn at the size they print (at most 180 mm wide, a journal's page; the
single panels 89 mm, a column), with 7-9 pt type. Written into DIR (PNG at 300 dpi, and PDF or SVG
with ``formats``/``--format png,pdf,svg``; atomically):

- ``porosity.png``: porosity against vertical stress (the paper's Fig. 17) and void ratio
  against log stress (the compression curve);
- ``particle_count.png``: particle number and broken grains (% of the original grains) against
  stress (Figs. 13-14);
- ``generations.png``: particles by breakage generation (0 = never cut) at each recorded stress,
  a panel per world in which a grain broke (Fig. 14);
- ``psd.png``: mass % finer against equivalent diameter (log axis) at each recorded stress, a
  panel per world (Fig. 15);
- ``relative_breakage.png``: Hardin's relative breakage Br against stress (Fig. 16B);
- ``pores.png``: pore and throat numbers and mean pore and throat radii against stress
  (Fig. 18), from pores.csv (runs with ``[run] pore_voxel_size_mm`` > 0);
- ``permeability.png``: absolute permeability against stress, from pores.csv;
- for each world with breakage paired with one without (section 5.1):
  ``breakage_comparison.png`` (Figs. 19-20) and ``difference_rates.csv``, ``.md``, ``.png``
  (see ``difference.py``).

A figure whose data a run lacks is skipped, with a note saying why.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .difference import DifferenceError, DifferencePair, plot_with_without, replica_rates, run_pair, write_difference_rates
from .measurements import MILLIDARCY_M2
from .plots import (MAX_PSD_PANELS, REPORT_COLUMN_IN, REPORT_DPI, REPORT_FORMATS, REPORT_STYLE, REPORT_WIDTH_IN,
                    STRESS_COLOUR_RANGE, level_names, parse_formats, plain_log_axis, psd_figure, save_figure_formats, world_colours)
from .replicas import ReplicaGroup, group_replicas, replica_table
from .results import atomic_write_text, make_output_dir, table_csv
from .rundir import RunDir, find_world, load_run_dirs, parse_world_ref

STRESS_LABEL = "vertical stress (MPa)"
MAX_GENERATION_PANELS = 10
# every file a report may write, to tell the user about ones an earlier report left in DIR
FIGURES = ("porosity", "particle_count", "generations", "psd", "relative_breakage", "pores", "permeability",
           "breakage_comparison", "difference_rates")
REPORT_FILES = tuple(f"{name}.{fmt}" for name in FIGURES for fmt in REPORT_FORMATS) + ("difference_rates.csv", "difference_rates.md",
                                                                                        "replica_curves.csv", "difference_rates_replicas.csv")
REPLICA_MODES = ("lines", "band")
BAND_ALPHA = 0.25
LOG_AXIS_SPAN = 3.0  # permeabilities spanning less than this factor are drawn on a linear axis
BAND_TEXT = "bands: mean ± 1 s.d. of the replicas"
MAX_LEGEND_INSIDE = 4  # more entries than this go beside the panels, where they cover no data


class ReportError(ValueError):
    pass


@dataclass
class _Line:
    """One world of one run, or (``replicas="band"``) one group of replicas: a line in every figure."""

    label: str  # "run/world", or the group's (replicas.ReplicaGroup.label)
    colour: tuple
    table: dict[str, np.ndarray]  # RunDir.world_table, or the group's means at each level
    psd: dict[str, np.ndarray] | None  # its psd.csv rows
    generations: dict[str, np.ndarray] | None  # its generations.csv rows
    run_paths: tuple[Path, ...]  # the runs it is drawn from, for notes
    sd: dict[str, np.ndarray] | None = None  # a group's: the replicas' standard deviation of each column, drawn as a band


def report(run_dirs, out_dir, pairs=None, notes: list[str] | None = None, formats=("png",), replicas: str = "lines") -> list[Path]:
    """Write the figures of the runs in ``run_dirs`` into ``out_dir``; returns the paths written.

    ``pairs``: ``[((run_dir, world), (run_dir, world)), ...]``, each a world with breakage and
    one without to compare (a world by name or index; run directories not in ``run_dirs`` are
    read too). None: every world with breakage on is paired with every world with it off that
    is the same sample (run.json's resolved scenario equal but for name and ``[breakage]``).
    ``notes``: a list the reasons for skipped figures are appended to. ``formats``: each figure
    in each of these (REPORT_FORMATS: "png", "pdf", "svg"; vector for a paper). ``replicas``:
    "lines", a line per world; "band", a line per group of replicas (``replicas.group_replicas``)
    at the mean of its worlds with a band of +-1 standard deviation, and their numbers in
    ``replica_curves.csv``; the with/without-breakage pairs of replicas as their mean too, in
    ``breakage_comparison.png`` and ``difference_rates_replicas.csv`` (``difference.replica_rates``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    notes = [] if notes is None else notes
    formats = parse_formats(formats) if isinstance(formats, str) else parse_formats(",".join(formats))
    runs = load_run_dirs(list(run_dirs) + [ref[0] for pair in pairs or () for ref in pair])
    if replicas not in REPLICA_MODES:
        raise ReportError(f"replicas: {replicas!r} is not one of {', '.join(REPLICA_MODES)}")
    groups = group_replicas(runs, notes) if replicas == "band" else None
    lines = _lines(plt, runs, notes) if groups is None else _group_lines(plt, groups)
    out_dir = make_output_dir(out_dir, "the report")
    compared = _pairs(runs, pairs, notes)
    written = []
    with plt.rc_context(REPORT_STYLE):
        figures = (("porosity", _porosity_figure), ("particle_count", _particle_figure),
                   ("generations", _generation_figure), ("psd", _psd_figure),
                   ("relative_breakage", _breakage_figure), ("pores", _pore_figure),
                   ("permeability", _permeability_figure))
        for name, draw in figures:
            fig = draw(plt, lines, notes)
            if fig is not None:
                written += save_figure_formats(fig, out_dir / f"{name}.png", REPORT_DPI, formats)
    if groups is not None:
        table, columns = replica_table(groups)
        atomic_write_text(out_dir / "replica_curves.csv", table_csv(table, columns))
        written.append(out_dir / "replica_curves.csv")
    if compared:
        colours = {line.label: line.colour for line in lines} if groups is None else None  # else the worlds' own
        pairs_of_replicas = replica_rates(compared) if groups is not None else []
        written += plot_with_without(compared, out_dir / "breakage_comparison.png", colours, formats=formats, groups=pairs_of_replicas)
        written += write_difference_rates(out_dir, compared, formats=formats, replicas=pairs_of_replicas)
    stale = [name for name in REPORT_FILES if (out_dir / name).exists() and out_dir / name not in written]
    if stale:
        notes.append(f"{out_dir} also holds {', '.join(stale)} from an earlier report, not of these runs")
    return written


def main_report(run_dirs: list[str], out: str | None, with_breakage: list[str] = (), without_breakage: list[str] = (),
                formats: str = "png", replicas: str = "lines") -> int:
    """``warpdem report RUN... [--out DIR] [--with RUN:WORLD --without RUN:WORLD]... [--replicas
    band]``: the report of the runs into DIR (default RUN/report for one run), with the n-th
    --with world compared with the n-th --without world; prints the notes, the difference table
    and the files written."""
    if len(with_breakage) != len(without_breakage):
        raise ReportError(f"--with and --without go in pairs: got {len(with_breakage)} --with and {len(without_breakage)} --without")
    pairs = [(parse_world_ref(a), parse_world_ref(b)) for a, b in zip(with_breakage, without_breakage)] or None
    if out is None:
        if len(run_dirs) != 1:
            raise ReportError("--out DIR is needed for a report of several runs")
        out = Path(run_dirs[0]) / "report"
    notes: list[str] = []
    paths = report(run_dirs, out, pairs, notes, formats=parse_formats(formats), replicas=replicas)
    for note in notes:
        print(f"note: {note}")
    table = Path(out) / "difference_rates.md"
    if table in paths:
        print(table.read_text(), end="")
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0


def _lines(plt, runs: list[RunDir], notes: list[str]) -> list[_Line]:
    worlds = []
    for run in runs:
        recorded = np.isin(np.arange(len(run.world_names)), run.curves["world"])
        worlds += [(run, int(w)) for w in np.flatnonzero(recorded)]
        notes += [f"{run.world_label(w)} recorded no level (see its status in run.json): not drawn" for w in np.flatnonzero(~recorded)]
    return [_Line(run.world_label(w), colour, run.world_table(w), run.world_rows(run.psd, w), run.world_rows(run.generations, w),
                  (run.path,)) for (run, w), colour in zip(worlds, world_colours(plt, len(worlds)))]


def _group_lines(plt, groups: list[ReplicaGroup]) -> list[_Line]:
    return [_Line(g.label, colour, g.table, g.psd, g.generations, tuple(dict.fromkeys(run.path for run, _ in g.members)), g.sd)
            for g, colour in zip(groups, world_colours(plt, len(groups)))]


def _pairs(runs: list[RunDir], pairs, notes: list[str]) -> list[DifferencePair]:
    if pairs is not None:
        out = [run_pair(runs, with_ref, without_ref) for with_ref, without_ref in pairs]
        for (with_ref, without_ref), pair in zip(pairs, out):
            for ref, label, expected in ((with_ref, pair.with_label, True), (without_ref, pair.without_label, False)):
                run, w = find_world(runs, ref)
                flag = run.breakage_enabled[w]
                if flag is not None and flag != expected:
                    notes.append(f"{label} is given as {'with' if expected else 'without'} breakage, but its run.json has breakage "
                                 f"{'on' if flag else 'off'}")
        return out
    recorded = [(run, w) for run in runs for w in range(len(run.world_names)) if np.any(run.curves["world"] == w)]
    on = [(run, w) for run, w in recorded if run.breakage_enabled[w] is True]
    off = [(run, w) for run, w in recorded if run.breakage_enabled[w] is False]
    same = [((a.path, w), (b.path, v)) for a, w in on for b, v in off if a.samples[w] == b.samples[v]]
    if same:
        out = []
        for with_ref, without_ref in same:
            try:
                out.append(run_pair(runs, with_ref, without_ref))
            except DifferenceError as exc:  # found, not asked for: say why and go on
                notes.append(f"no with/without comparison: {exc}")
        return out
    unknown = [run.world_label(w) for run in runs for w, flag in enumerate(run.breakage_enabled) if flag is None]
    if on and off:
        notes.append("the worlds with breakage and those without differ in more than [breakage]: no with/without comparison; "
                     "pair them with --with RUN:WORLD --without RUN:WORLD")
    elif unknown and len(unknown) + len(on) + len(off) > 1:
        notes.append(f"run.json does not say whether {', '.join(unknown)} had breakage on: pair worlds for the with/without "
                     "comparison with --with RUN:WORLD --without RUN:WORLD")
    elif on or off:
        notes.append(f"no with/without comparison: every world here is {'with' if on else 'without'} breakage; it needs a world of"
                     " each from one sample (as scenarios/coarse_sand_ci.toml's two), or --with RUN:WORLD --without RUN:WORLD")
    return []


def _against_stress(ax, lines: list[_Line], column: str, ylabel: str, xscale: str = "linear") -> None:
    for line in lines:
        ax.plot(line.table["stress_MPa"], line.table[column], "o-", ms=3.5, color=line.colour, label=line.label)
        _band(ax, line, column)
    if xscale == "log":
        plain_log_axis(ax)
    ax.set_xlabel(STRESS_LABEL + (", log scale" if xscale == "log" else ""))
    ax.set_ylabel(ylabel)


def _band(ax, line: _Line, column: str) -> None:
    """A group's +-1 s.d. of ``column`` about its mean, shaded in its colour (nothing for a world)."""
    if line.sd is not None:
        mean, sd = line.table[column], line.sd[column]
        ax.fill_between(line.table["stress_MPa"], mean - sd, mean + sd, color=line.colour, alpha=BAND_ALPHA, lw=0)


def _band_note(lines: list[_Line]) -> str:
    """What a figure's bands are, for its title; empty where no line is a group."""
    return f"; {BAND_TEXT}" if any(line.sd is not None for line in lines) else ""


def _legend(ax, lines: list[_Line]) -> None:
    """A few entries inside the panel, where they cover least; more beside the figure's panels
    (two columns of 6 pt inside a panel covered its lines). Titled with what the bands are,
    where a line is a group of replicas."""
    title = BAND_TEXT if any(line.sd is not None for line in lines) else None
    if len(lines) <= MAX_LEGEND_INSIDE:
        ax.legend(title=title)
    else:
        handles, labels = ax.get_legend_handles_labels()
        ax.figure.legend(handles, labels, loc="outside right center", ncol=1 if len(lines) <= 12 else 2, title=title)


def _porosity_figure(plt, lines: list[_Line], notes):
    fig, (left, right) = plt.subplots(1, 2, figsize=(REPORT_WIDTH_IN, 2.9), layout="constrained")
    _against_stress(left, lines, "porosity_percent", "porosity (%)")
    _against_stress(right, lines, "void_ratio", "void ratio e", xscale="log")
    left.set_title("Porosity")
    right.set_title("Compression curve")
    _legend(left, lines)
    return fig


def _particle_figure(plt, lines: list[_Line], notes):
    fig, (left, right) = plt.subplots(1, 2, figsize=(REPORT_WIDTH_IN, 2.9), layout="constrained")
    _against_stress(left, lines, "particle_count", "particle number")
    _against_stress(right, lines, "broken_percent", "broken grains (% of the original grains)")
    left.set_title("Particle number")
    right.set_title("Grains cut at least once")
    _legend(left, lines)
    return fig


def _breakage_figure(plt, lines: list[_Line], notes):
    fig, ax = plt.subplots(figsize=(REPORT_COLUMN_IN if len(lines) <= MAX_LEGEND_INSIDE else REPORT_WIDTH_IN * 0.7, 2.8),
                           layout="constrained")
    _against_stress(ax, lines, "relative_breakage", "relative breakage Br (Hardin)")
    ax.set_title("Relative breakage")
    _legend(ax, lines)
    return fig


def _psd_figure(plt, lines: list[_Line], notes):
    panels = [(line.label, line.psd, line.table) for line in lines if line.psd is not None and len(line.psd["stress_MPa"])]
    if not panels:
        notes.append("no run has psd.csv: psd.png skipped")
        return None
    if len(panels) > MAX_PSD_PANELS:
        notes.append(f"psd.png shows the first {MAX_PSD_PANELS} of {len(panels)} worlds")
    return psd_figure(plt, panels[:MAX_PSD_PANELS], width_in=REPORT_WIDTH_IN)


def _generation_figure(plt, lines: list[_Line], notes):
    """Stacked bars at each recorded stress: the particles of each generation (0 = never cut,
    grey), so a bar's height is the particle number."""
    from matplotlib.patches import Patch

    tables = [(line.label, line.generations, line.table, line.sd) for line in lines
              if line.generations is not None and len(line.generations["generation"])]
    broke = [table for table in tables if table[1]["generation"].max() > 0]
    if not broke:
        notes.append("no grain broke in any run (or no generations.csv): generations.png skipped")
        return None
    if len(broke) > MAX_GENERATION_PANELS:
        notes.append(f"generations.png shows the first {MAX_GENERATION_PANELS} of {len(broke)} worlds with breakage")
        broke = broke[:MAX_GENERATION_PANELS]
    top = max(int(rows["generation"].max()) for _, rows, *_ in broke)
    colours = ["0.75"] + [plt.get_cmap("viridis")(STRESS_COLOUR_RANGE * (g - 1) / max(top - 1, 1)) for g in range(1, top + 1)]
    cols = min(len(broke), 2)
    rows_n = (len(broke) + cols - 1) // cols
    fig, axes = plt.subplots(rows_n, cols, figsize=(min(3.0 * cols + 1.4, REPORT_WIDTH_IN), 2.6 * rows_n + 0.3), squeeze=False,
                             layout="constrained")
    for ax in axes.flat[len(broke):]:
        ax.set_visible(False)
    for ax, (label, rows, curve_rows, sd) in zip(axes.flat, broke):
        stresses = np.unique(rows["stress_MPa"])
        counts = np.zeros((len(stresses), top + 1))
        # two levels passed in one check repeat the same rows: assignment keeps them once
        counts[np.searchsorted(stresses, rows["stress_MPa"]), rows["generation"]] = rows["count"]
        x = np.arange(len(stresses))
        bottom = np.cumsum(counts, axis=1) - counts
        for g in range(top + 1):
            ax.bar(x, counts[:, g], bottom=bottom[:, g], width=0.7, color=colours[g])
        if sd is not None:  # a group's bars are its mean counts: the s.d. of its particle number on top
            at = [int(np.flatnonzero(curve_rows["stress_MPa"] == stress)[0]) for stress in stresses]
            ax.errorbar(x, counts.sum(axis=1), yerr=sd["particle_count"][at], fmt="none", ecolor="k", elinewidth=0.8, capsize=2)
        ax.set_xticks(x, level_names(stresses, curve_rows), rotation=45 if len(stresses) > 8 // cols else 0)
        ax.set_xlabel("recorded level, vertical stress (MPa)")
        ax.set_ylabel("particle number")
        ax.set_title(label)
    handles = [Patch(color=c, label="unbroken" if g == 0 else f"generation {g}") for g, c in enumerate(colours)]
    # beside the panels (centred: at the top it covered the suptitle): inside the first one it covered its bars of the low stresses
    fig.legend(handles=handles[::-1], loc="outside right center", title="cuts since\nthe original grain")
    fig.suptitle("Particles by breakage generation at each recorded stress"
                 + ("\n(replicas: mean counts, ± 1 s.d. of the particle number)" if any(t[3] is not None for t in broke) else ""))
    return fig


def _pore_lines(lines: list[_Line], notes, figure: str) -> list[_Line]:
    with_pores = [line for line in lines if "pore_count" in line.table]
    if not with_pores:
        notes.append(f"no run has pores.csv (run with [run] pore_voxel_size_mm > 0, or `warpdem pores RUN` after it): {figure} skipped")
    return with_pores


def _pore_figure(plt, lines: list[_Line], notes):
    with_pores = _pore_lines(lines, notes, "pores.png and permeability.png")
    if not with_pores:
        return None
    for run in dict.fromkeys(path for line in lines if line not in with_pores for path in line.run_paths):
        notes.append(f"{run}: no pores.csv: its worlds are not in pores.png and permeability.png")
    coordination = [line for line in with_pores if "coordination_number" in line.table]  # pores.csv of before it: none
    fig, axes = plt.subplots(1, 3 if coordination else 2, figsize=(REPORT_WIDTH_IN, 2.8), layout="constrained")
    left, right = axes[0], axes[1]
    several_sizes = len(_voxel_size_values(with_pores)) > 1
    if several_sizes:
        notes.append(f"pores.png: the networks were extracted at voxel sizes {_voxel_sizes(with_pores)}; pore and throat numbers"
                     " and radii depend on it, so compare lines of one size only (each line's size is in its label)")
    for line in with_pores:
        t = line.table
        label = f"{line.label} ({_voxel_sizes([line])})" if several_sizes else line.label
        left.plot(t["stress_MPa"], t["pore_count"], "o-", ms=3.5, color=line.colour, label=f"{label}, pores")
        left.plot(t["stress_MPa"], t["throat_count"], "s--", ms=3.5, mfc="none", color=line.colour, label=f"{label}, throats")
        right.plot(t["stress_MPa"], t["mean_pore_radius_mm"], "o-", ms=3.5, color=line.colour, label=f"{label}, pores")
        right.plot(t["stress_MPa"], t["mean_throat_radius_mm"], "s--", ms=3.5, mfc="none", color=line.colour,
                   label=f"{label}, throats")
        for ax, column in ((left, "pore_count"), (left, "throat_count"), (right, "mean_pore_radius_mm"),
                           (right, "mean_throat_radius_mm")):
            _band(ax, line, column)
        if line in coordination:
            axes[2].plot(t["stress_MPa"], t["coordination_number"], "o-", ms=3.5, color=line.colour, label=label)
            _band(axes[2], line, "coordination_number")
    left.set_ylabel("number of pores and throats")
    right.set_ylabel("mean radius (mm)")
    left.set_title("(a) Pore and throat numbers")
    right.set_title("(b) Mean pore and throat radii")
    if coordination:
        axes[2].set_ylabel("coordination number (throats per pore)")
        axes[2].set_title("(c) Mean coordination number")
    for ax in axes:
        ax.set_xlabel(STRESS_LABEL)
    # below the panels: four entries inside panel (a), a third of the page wide, covered its lines
    handles, labels = left.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=2 if len(with_pores) <= 2 else 4)
    fig.suptitle(f"Pore network (voxel size {_voxel_sizes(with_pores)}{_band_note(with_pores)})")
    return fig


def _voxel_size_values(lines: list[_Line]) -> np.ndarray:
    """The voxel sizes (mm) the lines' networks were extracted at, each once."""
    sizes = np.unique(np.concatenate([line.table.get("voxel_size_mm", np.array([np.nan])) for line in lines]))
    return sizes[np.isfinite(sizes)]


def _voxel_sizes(lines: list[_Line]) -> str:
    return ", ".join(f"{s:.4g} mm" for s in _voxel_size_values(lines)) or "not recorded"


def _permeability_figure(plt, lines: list[_Line], notes):
    with_pores = [line for line in lines if "pore_count" in line.table]  # _pore_figure noted the runs without
    if not with_pores:
        return None
    drawn = [line for line in with_pores if np.any(line.table.get("permeability_m2", np.array([np.nan])) > 0)]
    if not drawn:
        notes.append("no permeability in pores.csv (nan with [run] pore_permeability = false, 0 with no connected pore path):"
                     " permeability.png skipped")
        return None
    fig, ax = plt.subplots(figsize=(REPORT_COLUMN_IN + 0.4 if len(drawn) <= MAX_LEGEND_INSIDE else REPORT_WIDTH_IN * 0.7, 2.8),
                           layout="constrained")
    for line in drawn:
        k = line.table["permeability_m2"]
        closed = k == 0.0
        if closed.any():
            notes.append(f"{line.label}: no connected pore path (K = 0) at {closed.sum()} levels, not drawn")
        ax.plot(line.table["stress_MPa"][k > 0], k[k > 0], "o-", ms=3.5, color=line.colour, label=line.label)
        _band(ax, line, "permeability_m2")
    drawn_k = np.concatenate([line.table["permeability_m2"][line.table["permeability_m2"] > 0] for line in drawn])
    # a log axis over a few per cent reads 2.08e-9, 2.06e-9, ...: linear unless K spans a factor
    logarithmic = drawn_k.max() / drawn_k.min() >= LOG_AXIS_SPAN
    if logarithmic:
        ax.set_yscale("log")
    ax.set_xlabel(STRESS_LABEL)
    ax.set_ylabel("permeability along the loading axis (m²)" + ("" if logarithmic else ", linear"))
    ax.secondary_yaxis("right", functions=(lambda m2: m2 / MILLIDARCY_M2, lambda md: md * MILLIDARCY_M2)).set_ylabel(
        "permeability (mD)")
    ax.set_title(f"Absolute permeability (Stokes flow, voxel size {_voxel_sizes(drawn)})")
    _legend(ax, drawn)
    return fig
