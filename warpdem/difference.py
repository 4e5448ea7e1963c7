"""The paper's comparison of a sample compacted with and without particle breakage (Jia et al.
2023, section 5.1, Figs. 19-20).

The difference rate of a quantity at a stress level is

    rate = (with - without) / with x 100 %,

"the ratio of the difference between the two results and the simulation results with particle
breakage". The paper prints it as a magnitude (porosity 4.63 %, pore number 4.95 %, throat
number 8.74 %, mean pore radius 2.78 %, mean throat radius 6.8 % at 50 MPa); its text gives the
direction: with breakage the porosity and the mean radii are lower and the pore and throat
numbers higher. Here the rate keeps its sign, and the paper's values are shown with the sign of
its text.

Two runs are compared at the stress levels both recorded (the nominal levels of
``rundir.RunDir.world_table``: a world records when its measured stress first passes a level, so
the measured stresses of two runs differ a little at one level; both are kept in the table).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .compaction import level_key
from .compare import stress_span
from .replicas import replica_key
from .results import atomic_write_text, make_output_dir, table_csv
from .rundir import RunDir, find_world

# (name, column of a world table, what it is, axis label with unit)
QUANTITIES = (
    ("porosity", "porosity_percent", "porosity", "porosity (%)"),
    ("pore_count", "pore_count", "pore number", "pore number"),
    ("throat_count", "throat_count", "throat number", "throat number"),
    ("mean_pore_radius", "mean_pore_radius_mm", "mean pore radius", "mean pore radius (mm)"),
    ("mean_throat_radius", "mean_throat_radius_mm", "mean throat radius", "mean throat radius (mm)"),
    ("permeability", "permeability_m2", "permeability", "permeability (m²)"),
)
COLUMNS = {name: column for name, column, _, _ in QUANTITIES}
TITLES = {name: title for name, _, title, _ in QUANTITIES}
LABELS = {name: label for name, _, _, label in QUANTITIES}
PAPER_STRESS_MPA = 50.0
# |difference rate| (%) at 50 MPa as the paper prints them (section 5.1 and the abstract)
PAPER_DIFFERENCE_RATES_PERCENT = {"porosity": 4.63, "pore_count": 4.95, "throat_count": 8.74, "mean_pore_radius": 2.78,
                                  "mean_throat_radius": 6.8}
# the sign of (with - without) the paper's text gives (5.1, 5.2): fragments fill pores (porosity
# and radii down), small pores and microfractures add pores and throats
PAPER_SIGNS = {"porosity": -1, "pore_count": +1, "throat_count": +1, "mean_pore_radius": -1, "mean_throat_radius": -1}
STRESS_MISMATCH = 0.05  # warn when two runs record one level further apart than this fraction of it
MIN_STRESS_FOR_PAPER_POINTS_MPA = 25.0  # the paper's 50 MPa points are drawn only next to a run that gets near them


class DifferenceError(ValueError):
    pass


@dataclass
class DifferencePair:
    """The difference rates of one world with breakage against one without."""

    with_label: str  # "run/world"
    without_label: str
    rates: dict[str, np.ndarray]  # difference_rates()
    samples: tuple[str | None, str | None] = (None, None)  # replicas.replica_key of each world: pairs of one pair of samples


@dataclass
class ReplicaRates:
    """The difference rates of several pairs of replicas (each a world with breakage and its
    replica without), at the levels every pair holds: their mean and sample s.d. (n - 1)."""

    pairs: list[DifferencePair]
    stress_MPa: np.ndarray  # the common levels (MPa)
    mean: dict[str, np.ndarray]  # quantity name -> mean difference rate (%) at each level
    sd: dict[str, np.ndarray]
    with_stress_MPa: np.ndarray  # the mean of the stresses the pairs' worlds with breakage measured at each level
    without_stress_MPa: np.ndarray
    values: dict[str, tuple[np.ndarray, np.ndarray]]  # "with_porosity_percent", ... -> (mean, s.d.) over the pairs at each level

    @property
    def label(self) -> str:
        shown = [f"{p.with_label} / {p.without_label}" for p in self.pairs]
        return ", ".join(shown) if len(shown) <= 3 else f"{shown[0]} ... {shown[-1]}"


def difference_rates(with_breakage: dict[str, np.ndarray], without_breakage: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Difference rates (with - without) / with x 100 at every stress level in both tables.

    The tables are numpy columns of one world each (``RunDir.world_table``, or any dict with
    ``stress_MPa`` and some of the QUANTITIES columns: ``porosity_percent``, ``pore_count``,
    ``throat_count``, ``mean_pore_radius_mm``, ``mean_throat_radius_mm``, ``permeability_m2``).
    Rows are matched on ``level_MPa`` when both tables have it, on ``stress_MPa`` otherwise.

    Returns columns: ``stress_MPa`` (the common levels, MPa), ``with_stress_MPa`` and
    ``without_stress_MPa`` (the measured stresses of the matched rows), and for each quantity
    both tables hold ``with_COLUMN``, ``without_COLUMN`` and ``NAME_difference_rate_percent``
    (signed, %; nan where the with-breakage value is 0 or either value is nan).
    """
    key = "level_MPa" if "level_MPa" in with_breakage and "level_MPa" in without_breakage else "stress_MPa"
    for side, table in (("with breakage", with_breakage), ("without breakage", without_breakage)):
        if key not in table:
            raise DifferenceError(f"the {side} table has no stress_MPa column")
    with_levels, with_rows = np.unique(level_key(with_breakage[key]), return_index=True)
    without_levels, without_rows = np.unique(level_key(without_breakage[key]), return_index=True)
    levels, in_with, in_without = np.intersect1d(with_levels, without_levels, assume_unique=True, return_indices=True)
    if not len(levels):
        raise DifferenceError(
            f"no stress level common to both runs (with breakage: {_span(with_levels)}; without: {_span(without_levels)})")
    quantities = [(name, column) for name, column, _, _ in QUANTITIES if column in with_breakage and column in without_breakage]
    if not quantities:
        raise DifferenceError(f"no quantity in both tables (looked for {', '.join(q[1] for q in QUANTITIES)})")
    i, j = with_rows[in_with], without_rows[in_without]
    out = {"stress_MPa": levels,
           "with_stress_MPa": np.asarray(with_breakage["stress_MPa"], float)[i],
           "without_stress_MPa": np.asarray(without_breakage["stress_MPa"], float)[j]}
    if "voxel_size_mm" in with_breakage and "voxel_size_mm" in without_breakage:
        out["voxel_size_mm"] = _common_voxel_mm(np.asarray(with_breakage["voxel_size_mm"], float)[i],
                                                np.asarray(without_breakage["voxel_size_mm"], float)[j])
    for name, column in quantities:
        w = np.asarray(with_breakage[column], float)[i]
        wo = np.asarray(without_breakage[column], float)[j]
        with np.errstate(divide="ignore", invalid="ignore"):
            rate = np.where(w != 0.0, 100.0 * (w - wo) / w, np.nan)
        out[f"with_{column}"], out[f"without_{column}"], out[f"{name}_difference_rate_percent"] = w, wo, rate
    return out


def _common_voxel_mm(with_mm: np.ndarray, without_mm: np.ndarray) -> np.ndarray:
    """The voxel size (mm) both networks of each level were extracted at, or a DifferenceError:
    pore and throat numbers and radii change with it (SNOW2 splits pores further as voxels
    shrink), by more than breakage changes them (the CI cup's pore number +43 % from 0.05 to
    0.026 mm), so networks of two voxel sizes are not compared."""
    both = np.isfinite(with_mm) & np.isfinite(without_mm)
    if np.any(both & ~np.isclose(with_mm, without_mm, rtol=1e-6, atol=0.0)):
        sizes = [", ".join(f"{v:.4g}" for v in np.unique(side[both])) for side in (with_mm, without_mm)]
        raise DifferenceError(f"the pore networks were extracted at {sizes[0]} mm voxels with breakage and {sizes[1]} mm without:"
                              " their pore and throat numbers and radii depend on the voxel size more than on breakage;"
                              " extract both at one size ('warpdem pores DIR --voxel-mm X')")
    return np.where(both, with_mm, np.nan)


def _span(levels: np.ndarray) -> str:
    return stress_span(levels) if len(levels) else "no level recorded"


def rate_names(rates: dict[str, np.ndarray]) -> list[str]:
    """The quantities a difference_rates() table holds a value of, in QUANTITIES order (a
    permeability skipped, all nan, is none)."""
    return [name for name, *_ in QUANTITIES if np.isfinite(rates.get(f"{name}_difference_rate_percent", [np.nan])).any()]


def run_pair(runs: list[RunDir], with_ref: tuple[str, str], without_ref: tuple[str, str]) -> DifferencePair:
    """The difference rates of ``(run directory, world)`` with breakage against one without;
    the run directories are looked up among ``runs`` (by resolved path)."""
    (with_run, w), (without_run, wo) = (find_world(runs, ref) for ref in (with_ref, without_ref))
    labels = with_run.world_label(w), without_run.world_label(wo)
    samples = tuple(replica_key(run.resolved[k] if run.resolved else None, run.run_settings)
                    for run, k in ((with_run, w), (without_run, wo)))
    try:
        return DifferencePair(*labels, difference_rates(with_run.world_table(w), without_run.world_table(wo)), samples)
    except DifferenceError as exc:
        raise DifferenceError(f"{labels[0]} against {labels[1]}: {exc}") from None


def difference_table(pair: DifferencePair) -> str:
    """Markdown: the rates at every common level, then this run against the paper at 50 MPa (at
    the common level nearest 50 MPa when the runs did not record it)."""
    r = pair.rates
    names = rate_names(r)
    lines = [f"### Difference rate with breakage ({pair.with_label}) against without ({pair.without_label})", "",
             "(with - without) / with x 100 at each stress level both recorded", "",
             "| stress (MPa) | " + " | ".join(TITLES[n] for n in names) + " |",
             "|---:|" + "---:|" * len(names)]
    apart_at = np.abs(r["with_stress_MPa"] - r["without_stress_MPa"]) / np.maximum(r["stress_MPa"], 1e-300)
    for k, stress in enumerate(r["stress_MPa"]):
        mark = " *" if apart_at[k] > STRESS_MISMATCH else ""
        lines.append(f"| {stress:g}{mark} | " + " | ".join(_percent(r[f'{n}_difference_rate_percent'][k]) for n in names) + " |")
    if np.any(apart_at > STRESS_MISMATCH):
        lines += ["", f"\\* the two runs recorded this level more than {100 * STRESS_MISMATCH:.0f} % of its stress apart (with"
                  f" breakage at {', '.join(f'{a:.3g}' for a in r['with_stress_MPa'][apart_at > STRESS_MISMATCH])} MPa, without at"
                  f" {', '.join(f'{b:.3g}' for b in r['without_stress_MPa'][apart_at > STRESS_MISMATCH])}): part of the rate is"
                  " that stress's, not breakage's"]
    at = int(np.argmin(np.abs(r["stress_MPa"] - PAPER_STRESS_MPA)))
    stress = r["stress_MPa"][at]
    where = f"{stress:g} MPa" if stress == PAPER_STRESS_MPA else f"{stress:g} MPa (the paper: {PAPER_STRESS_MPA:g} MPa)"
    lines += ["", f"This run against the paper (Jia et al. 2023, 5.1) at {where}:", "",
              "| quantity | with breakage | without | difference rate | paper |", "|---|---:|---:|---:|---:|",
              f"| measured vertical stress (MPa) | {r['with_stress_MPa'][at]:.4g} | {r['without_stress_MPa'][at]:.4g} | | |"]
    for name, column, _, label in QUANTITIES:
        if name not in names:
            continue
        paper = PAPER_DIFFERENCE_RATES_PERCENT.get(name)
        lines.append(f"| {label} | {r[f'with_{column}'][at]:.4g} | {r[f'without_{column}'][at]:.4g} | "
                     f"{_percent(r[f'{name}_difference_rate_percent'][at])} | "
                     f"{'-' if paper is None else _percent(PAPER_SIGNS[name] * paper)} |")
    lines += ["", "The paper prints magnitudes; the signs are those of its text (porosity and radii lower with "
              "breakage, pore and throat numbers higher)."]
    voxels = np.unique(r.get("voxel_size_mm", np.array([np.nan]))[np.isfinite(r.get("voxel_size_mm", np.array([np.nan])))])
    if len(voxels):
        lines.append(f"Both runs' pore networks were extracted at {', '.join(f'{v:.4g}' for v in voxels)} mm voxels; pore and"
                     " throat numbers and radii depend on the voxel size, so compare other runs with these at that size.")
    apart = abs(r["with_stress_MPa"][at] - r["without_stress_MPa"][at]) / stress
    if apart > STRESS_MISMATCH:
        lines.append(f"The two runs recorded this level {100 * apart:.0f} % of its stress apart (a check passed it late): "
                     "part of each rate is the effect of that stress, not of breakage; record more often "
                     "([run] check_interval) or load slower.")
    lines.append("")
    return "\n".join(lines)


def replica_rates(pairs: list[DifferencePair]) -> list[ReplicaRates]:
    """The pairs grouped by the samples they compare (``DifferencePair.samples``, both known),
    each group of two pairs or more summarised at the levels all its pairs hold."""
    groups: dict[tuple, list[DifferencePair]] = {}
    for pair in pairs:
        if None not in pair.samples:
            groups.setdefault(pair.samples, []).append(pair)
    out = []
    for group in groups.values():
        levels = sorted(set.intersection(*(set(level_key(p.rates["stress_MPa"])) for p in group)))
        if len(group) < 2 or not levels:
            continue
        names = [n for n in rate_names(group[0].rates) if all(f"{n}_difference_rate_percent" in p.rates for p in group)]
        rows = [np.searchsorted(level_key(p.rates["stress_MPa"]), levels) for p in group]
        at = lambda column: np.array([p.rates[column][k] for p, k in zip(group, rows)])  # noqa: E731
        stacked = {n: at(f"{n}_difference_rate_percent") for n in names}
        sides = [f"{side}_{COLUMNS[n]}" for n in names for side in ("with", "without")]
        out.append(ReplicaRates(group, np.array(levels), {n: v.mean(axis=0) for n, v in stacked.items()},
                                {n: v.std(axis=0, ddof=1) for n, v in stacked.items()},
                                at("with_stress_MPa").mean(axis=0), at("without_stress_MPa").mean(axis=0),
                                {c: (at(c).mean(axis=0), at(c).std(axis=0, ddof=1)) for c in sides}))
    return out


def replica_rates_table(groups: list[ReplicaRates]) -> tuple[dict[str, np.ndarray], list[str]]:
    """``difference_rates_replicas.csv``: a row per group and level, ``pairs`` the group's size,
    each quantity's mean rate and ``_sd``."""
    names = [n for n, *_ in QUANTITIES if any(n in g.mean for g in groups)]
    rates = [c for n in names for c in (f"{n}_difference_rate_percent", f"{n}_difference_rate_percent_sd")]
    columns = ["pairs_compared", "pairs", "stress_MPa", "with_stress_MPa", "without_stress_MPa"] + rates
    table = {c: [] for c in columns}
    for g in groups:
        k = len(g.stress_MPa)
        table["pairs_compared"] += [g.label] * k
        table["pairs"] += [len(g.pairs)] * k
        table["stress_MPa"] += list(g.stress_MPa)
        table["with_stress_MPa"] += list(g.with_stress_MPa)
        table["without_stress_MPa"] += list(g.without_stress_MPa)
        for n in names:
            table[f"{n}_difference_rate_percent"] += list(g.mean.get(n, np.full(k, np.nan)))
            table[f"{n}_difference_rate_percent_sd"] += list(g.sd.get(n, np.full(k, np.nan)))
    return {c: np.array(v) for c, v in table.items()}, columns


def replica_rates_text(g: ReplicaRates) -> str:
    """Markdown: mean +- s.d. over the pairs at every common level, then against the paper."""
    names = [n for n, *_ in QUANTITIES if n in g.mean]
    lines = [f"### Difference rate over {len(g.pairs)} pairs of replicas (mean ± 1 s.d.): {g.label}", "",
             "| level (MPa) | measured, with / without (MPa) | " + " | ".join(TITLES[n] for n in names) + " |",
             "|---:|---:|" + "---:|" * len(names)]
    cell = lambda n, k: "n/a" if not np.isfinite(g.mean[n][k]) else f"{g.mean[n][k]:+.2f} ± {g.sd[n][k]:.2f} %"  # noqa: E731
    lines += [f"| {stress:g} | {g.with_stress_MPa[k]:.3g} / {g.without_stress_MPa[k]:.3g} | " + " | ".join(cell(n, k) for n in names)
              + " |" for k, stress in enumerate(g.stress_MPa)]
    at = int(np.argmin(np.abs(g.stress_MPa - PAPER_STRESS_MPA)))
    where = "" if g.stress_MPa[at] == PAPER_STRESS_MPA else f" (the paper: {PAPER_STRESS_MPA:g} MPa)"
    lines += ["", f"Against the paper, one sample, at {g.stress_MPa[at]:g} MPa{where}:", "",
              "| quantity | mean ± 1 s.d. | paper |", "|---|---:|---:|"]
    lines += [f"| {LABELS[n]} | {cell(n, at)} | {_percent(PAPER_SIGNS[n] * PAPER_DIFFERENCE_RATES_PERCENT[n])} |"
              for n in names if n in PAPER_DIFFERENCE_RATES_PERCENT]
    return "\n".join(lines + [""])


def _percent(value: float) -> str:
    return "n/a" if not np.isfinite(value) else f"{value:+.2f} %"


def write_difference_rates(out_dir, pairs: list[DifferencePair], formats=("png",), replicas: list[ReplicaRates] = ()) -> list[Path]:
    """``difference_rates.csv`` (a row per pair and common level; ``with_world`` and
    ``without_world`` name the pair), ``difference_rates.md`` (difference_table of each pair)
    and ``difference_rates.png`` (rate against stress, a panel per pair, the paper's values at
    50 MPa as open markers; also ``.pdf``/``.svg`` with ``formats``), all written atomically into
    ``out_dir``. ``replicas`` (``replica_rates`` of the pairs): also
    ``difference_rates_replicas.csv``, their mean and s.d., whose tables open the .md, and in
    the figure a panel per group in place of its pairs'."""
    out_dir = make_output_dir(out_dir, "the difference rates")
    columns = list(dict.fromkeys(c for p in pairs for c in p.rates))
    table = {"with_world": np.concatenate([np.full(len(p.rates["stress_MPa"]), p.with_label, dtype=object) for p in pairs]),
             "without_world": np.concatenate([np.full(len(p.rates["stress_MPa"]), p.without_label, dtype=object) for p in pairs])}
    for c in columns:
        table[c] = np.concatenate([p.rates.get(c, np.full(len(p.rates["stress_MPa"]), np.nan)) for p in pairs])
    csv_path, md_path = out_dir / "difference_rates.csv", out_dir / "difference_rates.md"
    atomic_write_text(csv_path, table_csv(table, ["with_world", "without_world"] + columns))
    groups = list(replicas)
    atomic_write_text(md_path, "\n".join([replica_rates_text(g) for g in groups] + [difference_table(p) for p in pairs]))
    written = [csv_path, md_path]
    if groups:
        table, order = replica_rates_table(groups)
        atomic_write_text(out_dir / "difference_rates_replicas.csv", table_csv(table, order))
        written.append(out_dir / "difference_rates_replicas.csv")
    return written + plot_difference_rates(pairs, out_dir / "difference_rates.png", formats=formats, groups=groups)


def plot_difference_rates(pairs: list[DifferencePair], path, formats=("png",), groups: list[ReplicaRates] = ()) -> list[Path]:
    """Difference rate (%) against stress, a line per quantity and a panel per pair; ``groups``
    (``replica_rates``): a panel per group of pairs of replicas in place of its pairs, each
    rate's mean with a band of +-1 s.d. over the pairs. The paths written (``path`` in each of
    ``formats``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plots import REPORT_DPI, REPORT_STYLE, REPORT_WIDTH_IN, panel_legend_entries, save_figure_formats

    # not tab10's C0, C1 ...: those are the worlds' colours in the report's other figures (the
    # world with breakage blue, the one without orange), so porosity would read as "with breakage"
    colours = {name: plt.get_cmap("Dark2")(i) for i, (name, *_) in enumerate(QUANTITIES)}
    grouped = {id(p) for g in groups for p in g.pairs}
    # a panel's (title, levels MPa, {name: rate %}, {name: s.d. %} or None): groups first, as in the .md
    panels = [(f"{len(g.pairs)} pairs of replicas (mean ± 1 s.d.)\n{g.pairs[0].with_label} / {g.pairs[0].without_label} ...",
               g.stress_MPa, g.mean, g.sd) for g in groups]
    panels += [(f"{p.with_label} (with)\nvs {p.without_label} (without)", p.rates["stress_MPa"],
                {n: p.rates[f"{n}_difference_rate_percent"] for n in rate_names(p.rates)}, None) for p in pairs if id(p) not in grouped]
    cols = min(len(panels), 2)
    rows = (len(panels) + cols - 1) // cols
    with plt.rc_context(REPORT_STYLE):
        fig, axes = plt.subplots(rows, cols, figsize=(min(3.0 * cols + 1.6, REPORT_WIDTH_IN), 2.9 * rows + 0.3), squeeze=False,
                                 layout="constrained")
        for ax in axes.flat[len(panels):]:
            ax.set_visible(False)
        for ax, (title, stress, rates, sd) in zip(axes.flat, panels):
            for name, rate in rates.items():
                ax.plot(stress, rate, "o-", ms=4, color=colours[name], label=TITLES[name])
                if sd is not None:
                    ax.fill_between(stress, rate - sd[name], rate + sd[name], color=colours[name], alpha=0.2, lw=0)
            if stress.max() >= MIN_STRESS_FOR_PAPER_POINTS_MPA:
                for name in rates:
                    if name in PAPER_DIFFERENCE_RATES_PERCENT:
                        ax.plot(PAPER_STRESS_MPA, PAPER_SIGNS[name] * PAPER_DIFFERENCE_RATES_PERCENT[name], "D", ms=7, mfc="none",
                                color=colours[name])
                ax.plot([], [], "D", ms=7, mfc="none", color="0.3", label=f"paper at {PAPER_STRESS_MPA:g} MPa")
            ax.axhline(0.0, color="k", lw=0.8)
            ax.set_xlabel("vertical stress (MPa)")
            ax.set_ylabel("difference rate (%)\n(with - without) / with")
            ax.set_title(title)
        entries = panel_legend_entries(axes, len(panels))
        fig.legend(entries.values(), entries.keys(), loc="outside right center")  # beside: inside, it covered the rates
        fig.suptitle("Difference rate caused by particle breakage")
        return save_figure_formats(fig, Path(path), REPORT_DPI, formats)


def plot_with_without(pairs: list[DifferencePair], path, colours: dict | None = None, formats=("png",),
                      groups: list[ReplicaRates] = ()) -> list[Path]:
    """The paper's Figs. 19-20: each quantity against stress, with breakage (solid) and without
    (dashed), a panel per quantity; ``colours``: "run/world" label -> colour. ``groups``: pairs
    of replicas drawn as their mean with a band of +-1 s.d. (a colour a group), in place of
    their pairs. Returns the paths written (``path`` in each of ``formats``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plots import REPORT_DPI, REPORT_STYLE, REPORT_WIDTH_IN, legend_in_spare_panel, save_figure_formats, world_colours

    names = list(dict.fromkeys(n for p in pairs for n in rate_names(p.rates)))
    grouped = {id(p) for g in groups for p in g.pairs}
    pairs = [p for p in pairs if id(p) not in grouped]
    if colours is None:
        labels = list(dict.fromkeys(label for p in pairs for label in (p.with_label, p.without_label)))
        labels += [g.label for g in groups]
        colours = dict(zip(labels, world_colours(plt, len(labels))))
    cols = min(len(names), 3)
    rows = (len(names) + cols - 1) // cols
    with plt.rc_context(REPORT_STYLE):
        fig, axes = plt.subplots(rows, cols, figsize=(REPORT_WIDTH_IN, 2.3 * rows + 0.7), squeeze=False, layout="constrained")
        for ax in axes.flat[len(names):]:
            ax.set_visible(False)
        for ax, name in zip(axes.flat, names):
            column = COLUMNS[name]
            for pair in pairs:
                r = pair.rates
                if f"with_{column}" not in r:
                    continue
                ax.plot(r["with_stress_MPa"], r[f"with_{column}"], "o-", ms=4, color=colours[pair.with_label],
                        label=f"{pair.with_label} (with breakage)")
                ax.plot(r["without_stress_MPa"], r[f"without_{column}"], "s--", ms=4, mfc="none", color=colours[pair.without_label],
                        label=f"{pair.without_label} (without)")
            for g in groups:
                for side, stress, style in (("with", g.with_stress_MPa, "o-"), ("without", g.without_stress_MPa, "s--")):
                    if f"{side}_{column}" not in g.values:
                        continue
                    mean, sd = g.values[f"{side}_{column}"]
                    ax.plot(stress, mean, style, ms=4, color=colours[g.label], mfc=None if side == "with" else "none",
                            label=f"{g.label}: {'with breakage' if side == 'with' else 'without'} (mean ± 1 s.d.)")
                    ax.fill_between(stress, mean - sd, mean + sd, color=colours[g.label], alpha=0.2 if side == "with" else 0.1, lw=0)
            if name == "permeability":
                ax.set_yscale("log")
            ax.set_xlabel("vertical stress (MPa)")
            ax.set_ylabel(LABELS[name])
        handles, labels = axes.flat[0].get_legend_handles_labels()
        # the grid's empty panel holds the legend, which inside the first covered its lines
        if not legend_in_spare_panel(axes, len(names), handles, labels, loc="center"):
            fig.legend(handles, labels, loc="outside lower center", ncol=2)
        fig.suptitle("With and without particle breakage (paper Figs. 19-20)")
        return save_figure_formats(fig, Path(path), REPORT_DPI, formats)
