"""Figures of a run directory, from its CSV files (so any run, CPU or GPU, can be plotted later).

``plot_run(DIR)`` writes into DIR:

- ``compaction.png``: porosity, void ratio (against log stress, the compression-curve view),
  particle count and relative breakage against vertical stress, one line per world (paper
  Fig. 4-7 for the calibration groups);
- ``psd.png``: mass % finer against equivalent diameter at every recorded stress, a panel per
  world (paper Fig. 15);
- ``generations.png``: grains by breakage generation at the last recorded stress (paper Fig. 14).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .measurements import OBSERVABLES
from .results import atomic_output
from .rundir import REQUIRED_COLUMNS, REQUIRED_CURVE_COLUMNS, read_run_json, read_table, world_names, world_rows

MAX_PSD_PANELS = 10
# figures of ``warpdem report``, meant for a paper: drawn at the size they print, at most a
# journal's full page width (180 mm; a single column is 85-90 mm), so that their type stays at
# 7-9 pt as printed (they were 10-15 in wide with 10 pt type: 4.7 pt once shrunk to the page,
# the legends 3.8 pt). TrueType fonts in PDF (journals' checkers refuse matplotlib's default
# Type 3) and text kept as text in SVG.
REPORT_WIDTH_IN = 7.1  # 180 mm
REPORT_COLUMN_IN = 3.5  # 89 mm
MIN_REPORT_FONT_PT = 7.0
REPORT_STYLE = {"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "xtick.labelsize": 7, "ytick.labelsize": 7,
                "legend.fontsize": 7, "legend.title_fontsize": 7, "figure.titlesize": 9, "axes.grid": True, "grid.alpha": 0.3,
                "axes.axisbelow": True, "lines.linewidth": 1.2, "lines.markersize": 3.5, "pdf.fonttype": 42, "ps.fonttype": 42,
                "svg.fonttype": "none"}
REPORT_DPI = 300  # journals' minimum for line art and combination figures
# the formats ``warpdem report --format`` writes: raster for slides, vector for a paper
REPORT_FORMATS = ("png", "pdf", "svg")
# a colour per recorded stress, dark to light, ending before viridis' pale yellow (the highest
# stress, the curve that matters most, was the least visible line on white paper)
STRESS_COLOUR_RANGE = 0.85


def plot_run(run_dir) -> list[Path]:
    """Write the run's figures next to its CSV files; returns their paths. Every table is read
    and checked first (``rundir.RunDirError`` naming a missing or bad file), so a bad one
    leaves no figure behind; a run that recorded no level gets empty axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    curves = read_table(run_dir / "curves.csv", REQUIRED_CURVE_COLUMNS, required=True)
    names = world_names(run_dir, curves, read_run_json(run_dir / "run.json"))
    psd, generations = (read_table(run_dir / name, REQUIRED_COLUMNS[name], required=False) for name in ("psd.csv", "generations.csv"))
    written = []
    with plt.rc_context({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3}):
        written.append(save_figure(_compaction_figure(plt, curves, names), run_dir / "compaction.png"))
        if psd is not None:
            written.append(save_figure(_psd_figure(plt, psd, names, curves), run_dir / "psd.png"))
        if generations is not None:
            written.append(save_figure(_generation_figure(plt, generations, names, curves), run_dir / "generations.png"))
    return written


def _compaction_figure(plt, curves, names):
    fig, axes = plt.subplots(2, 2, figsize=(9, 7), constrained_layout=True)
    panels = [
        (axes[0, 0], "porosity_percent", "porosity (%)", "linear"),
        (axes[0, 1], "void_ratio", "void ratio e", "log"),
        (axes[1, 0], "particle_count", "particle count", "linear"),
        (axes[1, 1], "relative_breakage", "relative breakage Br (Hardin)", "linear"),
    ]
    for ax, column, label, xscale in panels:
        for w, name in enumerate(names):
            sel = curves["world"] == w
            if sel.any():
                ax.plot(curves["stress_MPa"][sel], curves[column][sel], marker="o", markersize=3, label=name)
        if xscale == "log":
            plain_log_axis(ax)
        if column == "relative_breakage":
            # Br is never negative: autoscale put the unbroken zero line mid-axis; a floor just
            # below 0, so that the markers of the unbroken levels are not cut in half
            ax.set_ylim(bottom=-0.04 * max(ax.get_ylim()[1], 1e-3))
        ax.set_xlabel("vertical stress (MPa)" + (", log scale" if xscale == "log" else ""))
        ax.set_ylabel(label)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Compaction: porosity, void ratio, particle count and breakage against stress")
    return fig


def recorded_levels(stresses, curve_rows) -> list[np.ndarray]:
    """The nominal levels (MPa) each of ``stresses`` (MPa, measured) was recorded for, read from
    one world's curves.csv rows, where a row's stress_MPa is the psd.csv or generations.csv
    row's: one level, or several passed in one check; none in a run of before level_MPa."""
    if curve_rows is None or "level_MPa" not in curve_rows:
        return [np.array([]) for _ in stresses]
    return [np.unique(curve_rows["level_MPa"][np.isclose(curve_rows["stress_MPa"], stress, rtol=1e-9, atol=0.0)])
            for stress in stresses]


def level_names(stresses, curve_rows) -> list[str]:
    """Each of ``stresses`` named as the paper labels its curves, by its ``recorded_levels`` ("5",
    not the 5.19 MPa measured there; two levels passed in one check, "2.5, 5"); the measured
    stress to 3 digits where it has none."""
    return [", ".join(f"{level:g}" for level in at) if len(at) else f"{stress:.3g}"
            for stress, at in zip(stresses, recorded_levels(stresses, curve_rows))]


def _highest_level(stress: float, at: np.ndarray) -> float:
    """The highest level a state stands for (MPa): of ``recorded_levels``, or its stress to the
    3 digits ``level_names`` gives it."""
    return float(at.max()) if len(at) else float(f"{stress:.3g}")


def _psd_figure(plt, psd, names, curves):
    worlds = [w for w in range(len(names)) if np.any(psd["world"] == w)][:MAX_PSD_PANELS]
    return psd_figure(plt, [(names[w], world_rows(psd, w), world_rows(curves, w)) for w in worlds])


def psd_figure(plt, panels, width_in: float | None = None):
    """Mass % finer against equivalent diameter (log axis) at every recorded stress: a panel per
    ``(title, psd.csv rows of one world, its curves.csv rows)``, each curve named by its nominal
    level (``level_names``) and coloured by the highest level it stands for, one colour per
    level across all panels, so that one legend reads for every panel (a state where two
    levels were passed in one check, "0.5, 1", takes the colour of 1); rows with a
    ``percent_finer_sd`` (a group of replicas) get a band of +-1 s.d. ``width_in``: the
    figure's width (a paper's page: three panels a row), else 3.2 in a panel, five a row."""
    cols = (min(len(panels), 5) if width_in is None else min(len(panels), 3)) or 1
    rows = (len(panels) + cols - 1) // cols or 1
    # one panel gets the width its title needs
    size = (max(3.2 * cols, 5.6), 2.8 * rows + 0.4) if width_in is None else (width_in, (width_in / max(cols, 2)) * 0.9 * rows + 0.3)
    fig, axes = plt.subplots(rows, cols, figsize=size, squeeze=False, constrained_layout=True, sharey=True)
    curves = []  # (panel, stress, name, highest level)
    for k, (_, psd, curve_rows) in enumerate(panels):
        stresses = np.unique(psd["stress_MPa"])
        curves += [(k, stress, name, _highest_level(stress, at))
                   for stress, name, at in zip(stresses, level_names(stresses, curve_rows), recorded_levels(stresses, curve_rows))]
    reached = sorted({level for *_, level in curves})
    cmap = plt.get_cmap("viridis")
    colour = {level: cmap(STRESS_COLOUR_RANGE * i / max(len(reached) - 1, 1)) for i, level in enumerate(reached)}
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    for k, stress, name, level in curves:
        psd = panels[k][1]
        at = psd["stress_MPa"] == stress
        # two levels passed in one check share a stress and a PSD: draw it once
        diameter, first = np.unique(psd["diameter_mm"][at], return_index=True)
        finer = psd["percent_finer"][at][first]
        axes.flat[k].plot(diameter, finer, color=colour[level], label=f"{name} MPa")
        if "percent_finer_sd" in psd:  # replicas' mean (replicas.ReplicaGroup.psd): their +-1 s.d.
            sd = psd["percent_finer_sd"][at][first]
            axes.flat[k].fill_between(diameter, finer - sd, finer + sd, color=colour[level], alpha=0.2, lw=0)
    for ax, (title, *_) in zip(axes.flat, panels):
        plain_log_axis(ax)
        ax.set_title(title, fontsize=9 if width_in is None else None)
        ax.set_xlabel("equivalent diameter (mm)")
        ax.set_ylabel("mass % finer")
    fontsize = 6 if width_in is None else None
    if len(panels) == 1:
        axes.flat[0].legend(fontsize=fontsize)
    else:  # one legend of every level, its colour the same in each panel
        from matplotlib.lines import Line2D

        fig.legend([Line2D([], [], color=colour[level]) for level in reached], [f"{level:g} MPa" for level in reached],
                   loc="outside right center", fontsize=fontsize)
    fig.suptitle("Particle size distribution at each recorded stress"
                 + ("; bands: mean ± 1 s.d. of the replicas" if any("percent_finer_sd" in psd for _, psd, _ in panels) else ""))
    return fig


def _generation_figure(plt, generations, names, curves):
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    worlds = [w for w in range(len(names)) if np.any(generations["world"] == w)]
    top = int(generations["generation"].max()) if len(generations["generation"]) else 0
    width = 0.8 / max(len(worlds), 1)
    for i, w in enumerate(worlds):
        sel = generations["world"] == w
        stress = generations["stress_MPa"][sel].max()
        last = sel & (generations["stress_MPa"] == stress)
        counts = np.zeros(top + 1)
        counts[generations["generation"][last].astype(int)] = generations["count"][last]
        level = f"{_highest_level(stress, recorded_levels([stress], world_rows(curves, w))[0]):g}"  # that check's highest
        bars = ax.bar(np.arange(top + 1) + (i - (len(worlds) - 1) / 2) * width, counts, width, label=f"{names[w]} ({level} MPa)")
        ax.bar_label(bars, labels=[f"{c:.0f}" if c else "" for c in counts], fontsize=7)
    ax.set_yscale("log")
    # from below one grain (autoscale put the floor at the smallest bar, which then read as
    # empty) to room above the tallest bar's count
    ax.set_ylim(0.7, 2.0 * max(generations["count"].max() if len(generations["count"]) else 1, 1))
    ax.set_xticks(np.arange(top + 1))
    ax.set_xlabel("breakage generation (cuts since the original grain; 0 = unbroken)")
    ax.set_ylabel("particle count")
    ax.legend(fontsize=7)
    ax.set_title("Particles by breakage generation at the last recorded stress")
    return fig


def save_figure(fig, path: Path, dpi: int = 150) -> Path:
    """Write a figure atomically (a failure leaves no half-written image behind) and close it;
    its format is ``path``'s suffix."""
    return save_figure_formats(fig, Path(path), dpi, (Path(path).suffix.lstrip(".") or "png",))[0]


def save_figure_formats(fig, path: Path, dpi: int, formats) -> list[Path]:
    """``save_figure`` once in each of ``formats`` (e.g. ``("png", "pdf")``), ``path`` with each
    suffix; their paths."""
    paths = [Path(path).with_suffix(f".{f}") for f in formats]
    try:
        for p in paths:
            with atomic_output(p) as tmp:
                fig.savefig(tmp, dpi=dpi, format=p.suffix.lstrip("."))
    finally:
        fig.clf()
        import matplotlib.pyplot as plt

        plt.close(fig)
    return paths


def parse_formats(text: str) -> tuple[str, ...]:
    """``"png,pdf"`` -> ``("png", "pdf")``; a ValueError naming a format not in REPORT_FORMATS."""
    formats = tuple(dict.fromkeys(f.strip().lower().lstrip(".") for f in text.split(",") if f.strip()))
    bad = [f for f in formats if f not in REPORT_FORMATS]
    if bad or not formats:
        raise ValueError(f"--format: {', '.join(bad) or 'none given'}: use one or more of {', '.join(REPORT_FORMATS)}, comma-separated")
    return formats


# mantissas of the labelled ticks of a log axis, coarse to fine: a sieve-size axis of less than
# a decade (0.15-0.71 mm) gets 0.15, 0.2, 0.3, 0.4, 0.5, 0.7; two decades of stress get 0.1, 0.2, 0.5, 1 ...
LOG_TICK_MANTISSAS = ((1.0, 2.0, 5.0), (1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 7.0), (1.0, 1.2, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0))
MIN_LOG_TICKS = 4


def log_tick_values(vmin: float, vmax: float) -> list[float]:
    """Plain-number ticks of a log axis from ``vmin`` to ``vmax``: the coarsest set of
    LOG_TICK_MANTISSAS that puts at least MIN_LOG_TICKS (or, failing that, the most) ticks in
    the range, so that a narrow range still has labelled ticks and a wide one is not crowded
    (matplotlib's LogLocator fell back to linear ticks, 0.3, 0.35 ... 0.7, crowded at the
    right on a log axis, where one decade holds less than two of its ticks)."""
    vmin, vmax = sorted((vmin, vmax))
    if not (vmin > 0 and np.isfinite(vmax)):
        return []
    best = []
    for mantissas in LOG_TICK_MANTISSAS:
        ticks = [float(f"{m * 10.0 ** k:.6g}") for k in range(int(np.floor(np.log10(vmin))) - 1, int(np.ceil(np.log10(vmax))) + 1)
                 for m in mantissas]
        inside = [t for t in ticks if vmin * (1 - 1e-9) <= t <= vmax * (1 + 1e-9)]
        if len(inside) > len(best):
            best = inside
        if len(inside) >= MIN_LOG_TICKS:
            break
    return best


def plain_log_axis(ax, which: str = "x") -> None:
    """A log scale on ``ax``'s ``which`` axis ("x" or "y") labelled 0.1, 0.2, 0.5, 1, 2, 5 ...
    in plain numbers (finer, 0.15, 0.2, 0.3 ..., over less than a decade): stresses and grain
    sizes span one or two decades, where powers of ten crowd the ticks."""
    from matplotlib.ticker import FuncFormatter, Locator, NullFormatter

    class _PlainLogLocator(Locator):
        def __call__(self):
            return self.tick_values(*self.axis.get_view_interval())

        def tick_values(self, vmin, vmax):
            return log_tick_values(vmin, vmax)

    getattr(ax, f"set_{which}scale")("log")
    axis = getattr(ax, f"{which}axis")
    axis.set_major_locator(_PlainLogLocator())
    axis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
    axis.set_minor_formatter(NullFormatter())


def world_colours(plt, count: int) -> list:
    """``count`` distinct colours, one per world, in a fixed order (so a world keeps its colour
    in every figure of a report)."""
    if count <= 10:
        return [plt.get_cmap("tab10")(i) for i in range(count)]
    if count <= 20:
        return [plt.get_cmap("tab20")(i) for i in range(count)]
    return [plt.get_cmap("viridis")(i / (count - 1)) for i in range(count)]


# observables whose name, read aloud, is not what an axis should say: the PSD's, and those whose
# name ends in their unit (mean_pore_radius_mm read "mean pore radius mm (mm)")
OBSERVABLE_TITLES = {"psd_percent_finer": "percent finer by mass", "mean_pore_radius_mm": "mean pore radius",
                     "mean_throat_radius_mm": "mean throat radius", "permeability_m2": "permeability",
                     "bottom_to_platen_stress_ratio": "bottom-plate to platen stress ratio"}
UNIT_TEXT = {"m^2": "m²", "% by mass": "%"}


def observable_title(name: str) -> str:
    """An observable as words: ``mean_pore_radius_mm`` -> "mean pore radius"."""
    return OBSERVABLE_TITLES.get(str(name), str(name).replace("_", " "))


def observable_label(name: str) -> str:
    """An axis label of an observable with its unit once: "mean pore radius (mm)",
    "permeability (m²)", "porosity (%)", "particle count" (a count or ratio has none)."""
    unit = OBSERVABLES[str(name)]
    return observable_title(name) + ("" if unit == "-" else f" ({UNIT_TEXT.get(unit, unit)})")


def _observable_panels(points: dict) -> list[tuple]:
    """(observable, None) for each observable against stress, then ("psd_percent_finer",
    stress) for each stress where a PSD is measured."""
    panels = [(name, None) for name in np.unique(points["observable"]) if name != "psd_percent_finer"]
    psd = points["observable"] == "psd_percent_finer"
    return panels + [("psd_percent_finer", s) for s in np.unique(points["stress_MPa"][psd])]


def _panel_grid(plt, count: int, size_in: tuple[float, float]):
    """(fig, axes) of ``count`` panels, three a row, each ``size_in`` inches; the spare ones hidden."""
    cols = min(count, 3) or 1
    rows = (count + cols - 1) // cols or 1
    fig, axes = plt.subplots(rows, cols, figsize=(size_in[0] * cols, size_in[1] * rows), squeeze=False, constrained_layout=True)
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    return fig, axes


def plot_comparison(model, comparison, path) -> Path:
    """Model (mean of its worlds, with their spread) against the measurements with error bars:
    a panel per observable against stress; the PSD a panel per measured stress."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = comparison.points
    worlds = [model.world_names.index(n) for n in comparison.worlds]
    panels = _observable_panels(pts)
    with plt.rc_context({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3}):
        fig, axes = _panel_grid(plt, len(panels), (3.6, 3.0))
        for ax, (name, stress) in zip(axes.flat, panels):
            sel = pts["observable"] == name
            if stress is None:
                lo, hi = pts["stress_MPa"][sel].min(), pts["stress_MPa"][sel].max()
                x = np.linspace(lo, hi, 100)
                curve = model.values(name, x, np.full_like(x, np.nan), worlds)
                xdata, xlabel = pts["stress_MPa"][sel], "vertical stress (MPa)"
            else:
                sel &= pts["stress_MPa"] == stress
                d = pts["diameter_mm"][sel]
                x = np.geomspace(d.min(), d.max(), 100)
                curve = model.values(name, np.full_like(x, stress), x, worlds)
                xdata, xlabel = d, "equivalent diameter (mm)"
                plain_log_axis(ax)
            mean = curve.mean(axis=0)
            one_point = x[0] == x[-1]  # one stress (or size) measured: the model is a point there
            spread = curve.std(axis=0, ddof=1) if len(worlds) > 1 else None
            if one_point:  # a band of no width drew nothing: the model's scatter as an error bar
                ax.errorbar(x[:1], mean[:1], yerr=None if spread is None else spread[:1], fmt="s", ms=5, color="C0", capsize=3,
                            label="model" if spread is None else "model (bar: scatter of its worlds)")
            else:
                ax.plot(x, mean, color="C0", label="model")
                if spread is not None:
                    ax.fill_between(x, mean - spread, mean + spread, color="C0", alpha=0.2, label="model scatter")
            failing = np.abs(pts["z"][sel]) > 2.0
            ax.errorbar(xdata[~failing], pts["measured"][sel][~failing], yerr=pts["sigma"][sel][~failing], fmt="o", ms=3, color="k", label="measured")
            if failing.any():  # no legend entry for points that are not there
                ax.errorbar(xdata[failing], pts["measured"][sel][failing], yerr=pts["sigma"][sel][failing], fmt="o", ms=3, color="C3",
                            label="measured, |z| > 2")
            if stress is not None and x[0] == x[-1]:  # one size measured: a log axis of no width drew nothing
                ax.set_xlim(x[0] / 1.5, x[0] * 1.5)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(observable_label(name))
            ax.set_title(observable_title(name) if stress is None else f"PSD at {stress:.4g} MPa", fontsize=9)
        _legend_of_all_panels(axes, len(panels))
        fig.suptitle(f"Model ({', '.join(comparison.worlds)}) against measurements: chi2/n = {comparison.chi2_per_point:.3g}"
                     f" over {comparison.n} points")
        return save_figure(fig, Path(path))


def _legend_of_all_panels(axes, count: int) -> None:
    """One legend of every entry of the panels (a red "|z| > 2" may be in one panel only): in the
    first spare panel where the grid has one, else below the grid (inside the first panel it
    covered that panel's points and bands)."""
    entries = panel_legend_entries(axes, count)
    if not legend_in_spare_panel(axes, count, entries.values(), entries.keys(), loc="upper left", fontsize=7):
        axes.flat[0].figure.legend(entries.values(), entries.keys(), fontsize=7, loc="outside lower center", ncol=min(len(entries), 4))


def panel_legend_entries(axes, count: int) -> dict:
    """label -> handle of every legend entry of the first ``count`` panels, each label once."""
    entries = {}
    for ax in axes.flat[:count]:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            entries.setdefault(label, handle)
    return entries


def legend_in_spare_panel(axes, count: int, handles, labels, **kwargs) -> bool:
    """The legend in the grid's first panel after the ``count`` drawn ones, shown without its
    axes, where there is one (inside a drawn panel it covers data); whether it was placed."""
    spare = axes.flat[count:]
    if not len(spare):
        return False
    spare[0].set_visible(True)
    spare[0].axis("off")
    spare[0].legend(handles, labels, **kwargs)
    return True


def plot_diagnosis(diagnosis, path) -> Path:
    """The residual the model needs, (data - model) / sigma at each compared point, against the
    whitened signature of each scored effect at its best fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    b = diagnosis.baseline.points
    need = (b["measured"] - b["model"]) / b["scale"]  # compare's z scale, as the scores' (residual_sigma)
    order = np.lexsort((b["diameter_mm"], b["stress_MPa"], b["observable"]))
    scored = [s for s in diagnosis.scores if s.status == "scored"]
    groups = diagnosis_groups(b, order)
    x, slots = diagnosis_positions(groups, len(order))
    labels, upright = diagnosis_tick_labels(groups, slots)
    with plt.rc_context({"font.size": 8}):
        # room under the panels for upright group labels
        fig, axes = plt.subplots(max(len(scored), 1), 1, figsize=(9, 1.9 * max(len(scored), 1) + (2.0 if upright else 0.9)),
                                 squeeze=False, sharex=True, constrained_layout=True)
        for ax, score in zip(axes[:, 0], scored):
            ax.bar(x, need[order], color="0.7", label="needed: (data - model) / sigma")
            ax.plot(x, score.signature[order], "o-", ms=2, color="C3", label=f"{score.effect} at best fit")
            ax.set_title(f"{score.effect}: cosine {score.signature_cosine:+.2f}, delta-BIC {score.delta_bic:+.1f}", fontsize=8,
                         loc="left")  # the legend is above the panel's right half
            ax.axhline(0.0, color="k", lw=0.5)
            ax.set_ylabel("shift / sigma")
            # above the panel, not over its bars (upper right covered the largest of them)
            ax.legend(fontsize=7, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=2, frameon=False, borderaxespad=0.1)
        ax = axes[-1, 0]
        for axis in axes[:, 0]:  # where one group ends and the next begins: a PSD's stresses apart too
            for low, _ in slots[1:]:
                axis.axvline(low, color="0.4", lw=0.5, ls=":")
        ax.set_xticks([0.5 * (low + high) for low, high in slots], labels, rotation=90 if upright else 0)
        ax.set_xlim(slots[0][0], slots[-1][1])
        ax.set_xlabel("compared points, by observable, then stress and size")
        fig.suptitle(verdict_headline(diagnosis.verdict), fontsize=8)
        return save_figure(fig, Path(path))


def diagnosis_groups(points: dict, order: np.ndarray) -> list[tuple[int, str]]:
    """(first position in ``order``, label) of each run of one observable, a PSD's split by
    stress ("PSD at 3 MPa"): labelled at its first point only, the labels of observables of
    two points each overlapped, and a dense PSD's stresses could not be told apart."""
    names, stress = points["observable"][order], points["stress_MPa"][order]
    keys = [(n, s if n == "psd_percent_finer" else None) for n, s in zip(names, stress)]
    return [(i, observable_title(k[0]) if k[1] is None else f"PSD at {k[1]:.4g} MPa")
            for i, k in enumerate(keys) if i == 0 or k != keys[i - 1]]


def diagnosis_positions(groups: list[tuple[int, str]], count: int) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """x of each of ``count`` points and the (low, high) slot of each group: a slot as wide as
    its points, but no narrower than a share of the axis a label can sit under (beside a PSD
    of 300 points, four observables of two points each had their labels on top of each other)."""
    ends = [start for start, _ in groups[1:]] + [count]
    least = count / (2.0 * len(groups))
    x, slots, low = np.empty(count), [], -0.5
    for (start, _), end in zip(groups, ends):
        width = max(end - start, least)
        x[start:end] = low + 0.5 * (width - (end - start)) + 0.5 + np.arange(end - start)
        slots.append((low, low + width))
        low += width
    return x, slots


TICK_CHARACTERS_ACROSS = 120  # characters of 8 pt a 9-inch diagnosis.png holds across its axis
TICK_LINES = 3  # a group's label wrapped to at most this many lines under its slot


def diagnosis_tick_labels(groups: list[tuple[int, str]], slots: list[tuple[float, float]]) -> tuple[list[str], bool]:
    """The group labels, each wrapped to its slot's width, and False; or, where one does not
    fit in TICK_LINES lines, the labels whole and True (drawn upright: a slanted label reaches
    under its neighbours). Upright labels had taken half the figure beside four wide slots."""
    import textwrap

    span = slots[-1][1] - slots[0][0]
    wrapped = []
    for (low, high), (_, label) in zip(slots, groups):
        width = int(TICK_CHARACTERS_ACROSS * (high - low) / span)
        lines = textwrap.wrap(label, max(width, 1), break_long_words=False)
        if width < 1 or len(lines) > TICK_LINES or max(map(len, lines)) > width:
            return [label for _, label in groups], True
        wrapped.append("\n".join(lines))
    return wrapped, False


def verdict_headline(verdict: str, sentences: int = 2, width: int = 130) -> str:
    """The verdict's first sentences, whole and wrapped (cut at 110 characters it ended
    "(chi2/n 4.38 -> ...", the number it is about lost); the rest is in diagnosis.md."""
    import re
    import textwrap

    parts = re.split(r"(?<=[.!?])\s+(?=[A-Z])", verdict.strip())
    head = " ".join(parts[:sentences])
    return "\n".join(textwrap.wrap(head, width)) + (" (more in diagnosis.md)" if len(parts) > sentences else "")


def plot_calibration_fit(calibration, path) -> Path:
    """What the fit did to the model, as a geologist reads it: the measurements with their
    error bars against the model runs before (effect off) and after the fit (with the spread
    of their replicas), at the measured points, a panel per observable against stress and the
    PSD a panel per measured stress."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = calibration
    runs = (("before (effect off)", c.before, "C3", "--"), (f"after the fit ({_fitted_text(c)})", c.after, "C2", "-"))
    pts = c.after.points
    panels = _observable_panels(pts)
    with plt.rc_context({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3}):
        fig, axes = _panel_grid(plt, len(panels), (3.8, 3.1))
        for ax, (name, stress) in zip(axes.flat, panels):
            for label, comparison, colour, style in runs:
                p = comparison.points
                sel = (p["observable"] == name) & (True if stress is None else p["stress_MPa"] == stress)
                x = p["stress_MPa"][sel] if stress is None else p["diameter_mm"][sel]
                order = np.argsort(x)
                model, spread = p["model"][sel][order], p["model_sigma"][sel][order]
                ax.plot(x[order], model, style, marker="s", ms=3, color=colour, label=label)
                ax.fill_between(x[order], model - spread, model + spread, color=colour, alpha=0.15)
            sel = (pts["observable"] == name) & (True if stress is None else pts["stress_MPa"] == stress)
            x = pts["stress_MPa"][sel] if stress is None else pts["diameter_mm"][sel]
            ax.errorbar(x, pts["measured"][sel], yerr=pts["sigma"][sel], fmt="o", ms=3.5, color="k", label="measured", zorder=3)
            if stress is not None:
                plain_log_axis(ax)
            ax.set_xlabel("vertical stress (MPa)" if stress is None else "equivalent diameter (mm)")
            ax.set_ylabel(observable_label(name))
            ax.set_title(observable_title(name) if stress is None else f"PSD at {stress:.4g} MPa", fontsize=9)
        _legend_of_all_panels(axes, len(panels))
        fig.suptitle(f"Calibration of {c.effect}: chi2/n {c.before.chi2_per_point:.3g} before, {c.after.chi2_per_point:.3g}"
                     f" after, over {c.after.n} points (bands: the replicas' spread)")
        return save_figure(fig, Path(path))


def _fitted_text(c) -> str:
    return ", ".join(f"{k.split('.')[-1]} = {v:.3g}" for k, v in c.values.items())


def plot_calibration(calibration, path) -> Path:
    """The emulated chi2/n at each evaluation of the fit (over the baseline's points), with the
    model runs before, at the prior centre and after the fit (over their common points). The
    title says what the model runs show, the misfit fallen or not, since the emulator's trace
    can fall while the model at the fit does not (or climb, when the emulator misses)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = calibration
    before, after = c.before.chi2_per_point, c.after.chi2_per_point
    with plt.rc_context({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3}):
        fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
        ax.plot(np.arange(1, len(c.history) + 1), c.history, "o-", ms=3, label="fit (emulator's chi2/n)")
        for value, label, colour in ((before, "before (effect off)", "C3"),
                                     (c.at_prior.chi2_per_point, "at the prior centre", "C1"),
                                     (after, "after the fit (model run)", "C2")):
            ax.axhline(value, color=colour, ls="--", label=f"{label}: {value:.3g}")
        lo, hi = c.after.noise_band()
        ax.axhspan(lo, hi, color="0.85", label=("noise and the replicas' scatter" if c.after.simulated else "noise alone")
                   + " (95 %, points independent)")
        plain_log_axis(ax, "y")  # 0.5, 1, 2, 5: chi2/n spans a decade or two
        ax.set_xlabel("evaluation of the fit")
        ax.set_ylabel("chi2 per point")
        outcome = (f"misfit {before:.3g} -> {after:.3g}" if after < before else
                   f"the fit did not lower the misfit ({before:.3g} -> {after:.3g})")
        ax.set_title(f"Calibration of {c.effect}: {outcome} over {c.after.n} points", fontsize=9)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside: the lines span the width, inside it hid one
        return save_figure(fig, Path(path))
