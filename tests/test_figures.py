"""What the figures say, checked on the drawn artists: tick labels that do not collide, axis
labels with their unit once, legends without entries for nothing. Synthetic tables only (no
simulation): a few seconds."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from warpdem.measurements import OBSERVABLES  # noqa: E402
from warpdem.plots import log_tick_values, observable_label, plain_log_axis  # noqa: E402


def _visible_tick_labels(ax, which="x"):
    ax.figure.canvas.draw()
    lo, hi = sorted(getattr(ax, f"get_{which}lim")())
    return [t for t in getattr(ax, f"get_{which}ticklabels")() if t.get_text() and lo <= t.get_position()[0 if which == "x" else 1] <= hi]


@pytest.mark.parametrize("span", [(0.3, 0.7), (0.15, 0.71), (0.5, 1.0), (0.1, 20.0), (0.15, 1.0)])
def test_log_axis_ticks_are_plain_numbers_that_do_not_overlap(span):
    """A sieve-size axis of less than a decade (a PSD measured at 0.3-0.7 mm) had matplotlib's
    linear fallback ticks 0.3, 0.35 ... 0.7 on a log axis, their labels run together at the
    right ("0.550.60.650.7"); the CI cup's PSD axis, 0.15-0.71 mm, had two labels (0.2, 0.5)."""
    fig, ax = plt.subplots(figsize=(3.0, 2.2))
    ax.plot(span, [0.0, 1.0])
    plain_log_axis(ax)
    labels = _visible_tick_labels(ax)
    values = [float(t.get_text()) for t in labels]
    assert len(values) >= 3, values
    # every label a mantissa of 1, 1.2, 1.5, 2, 2.5, 3 ... 8 (x 10^k): no 0.35, 0.45, 0.55 ...
    plain = [1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 7, 8]
    assert all(np.isclose(v / 10.0 ** np.floor(np.log10(v)), plain).any() for v in values), values
    boxes = [t.get_window_extent() for t in labels]
    for a, b in zip(boxes, boxes[1:]):
        assert a.x1 <= b.x0, f"tick labels {values} overlap"
    plt.close(fig)


def test_log_tick_values_of_a_narrow_and_a_wide_range():
    assert log_tick_values(0.15, 0.71) == [0.15, 0.2, 0.3, 0.4, 0.5, 0.7]
    assert log_tick_values(0.1, 20.0) == [0.1, 0.2, 0.5, 1, 2, 5, 10, 20]
    assert log_tick_values(0.0, 1.0) == []  # no log range


@pytest.mark.parametrize("name", sorted(OBSERVABLES))
def test_observable_labels_carry_their_unit_once(name):
    """compare.png and calibration_fit.png labelled the axis 'mean pore radius mm (mm)' and
    'permeability m2 (m^2)' (the observable's name, which ends in its unit, then the unit)."""
    label = observable_label(name)
    unit = {"m^2": "m²", "% by mass": "%"}.get(OBSERVABLES[name], OBSERVABLES[name])
    if OBSERVABLES[name] != "-":
        assert label.endswith(f"({unit})"), label
        assert label.count(unit) == 1, label
    assert "_" not in label and not label.split(" (")[0].endswith((" mm", " m2", " MPa")), label


def test_observable_labels_read_as_words():
    assert observable_label("mean_pore_radius_mm") == "mean pore radius (mm)"
    assert observable_label("permeability_m2") == "permeability (m²)"
    assert observable_label("porosity") == "porosity (%)"
    assert observable_label("psd_percent_finer") == "percent finer by mass (%)"


def _comparison(tmp_path, data_text):
    from warpdem.compaction import CURVE_COLUMNS
    from warpdem.compare import ModelCurves, compare
    from warpdem.measurements import parse_measurements
    from warpdem.results import atomic_write_text, table_csv

    stresses = np.array([0.1, 5.0, 10.0, 0.1, 5.0, 10.0])
    curves = {c: np.linspace(1.0, 2.0, 6) for c in CURVE_COLUMNS}
    curves.update(world=np.array([0, 0, 0, 1, 1, 1]), level_MPa=stresses, stress_MPa=stresses,
                  porosity_percent=np.array([45.0, 43.0, 41.0, 46.0, 44.0, 42.0]), step=np.arange(6))
    atomic_write_text(tmp_path / "curves.csv", table_csv(curves, CURVE_COLUMNS))
    model = ModelCurves.from_run_dir(tmp_path)
    return model, compare(model, parse_measurements(data_text))


def test_compare_png_draws_no_legend_entry_for_points_that_are_not_there(tmp_path, monkeypatch):
    """compare.png's legend listed a red '|z| > 2' marker where no point was beyond 2 sigma;
    a panel of one measured stress drew the model as a bare square, its worlds' scatter (a
    band of no width) lost."""
    from matplotlib.container import ErrorbarContainer

    import warpdem.plots as plots

    captured = {}

    def keep(fig, path, dpi=150):
        captured["fig"] = fig
        return path

    monkeypatch.setattr(plots, "save_figure", keep)
    data = "observable,stress_MPa,diameter_mm,value,sigma,source\nporosity,5,,43.5,0.5,lab\nporosity,10,,41.5,0.5,lab\n"
    model, comparison = _comparison(tmp_path, data)
    plots.plot_comparison(model, comparison, tmp_path / "compare.png")
    legends = [ax.get_legend() for ax in captured["fig"].axes if ax.get_legend()] + captured["fig"].legends
    labels = [t.get_text() for legend in legends for t in legend.get_texts()]
    assert "measured" in labels and not any("|z|" in label for label in labels), labels
    assert "porosity (%)" in [ax.get_ylabel() for ax in captured["fig"].axes]

    one = "observable,stress_MPa,diameter_mm,value,sigma,source\nporosity,5,,43.5,0.5,lab\n"
    model, comparison = _comparison(tmp_path, one)
    plots.plot_comparison(model, comparison, tmp_path / "compare.png")
    ax = captured["fig"].axes[0]
    bars = [c for c in ax.containers if isinstance(c, ErrorbarContainer) and c.get_label().startswith("model")]
    assert bars and bars[0].has_yerr, "the model at one measured stress has its worlds' scatter as an error bar"
    segment = bars[0].lines[2][0].get_segments()[0]
    # worlds 43 and 44 at 5 MPa: mean 43.5, sample standard deviation 0.707
    assert segment[:, 1].tolist() == pytest.approx([43.5 - np.sqrt(0.5), 43.5 + np.sqrt(0.5)])
    plt.close("all")


def _stub_diagnosis(verdict):
    from types import SimpleNamespace

    n = 20
    obs = np.repeat(np.array(["axial_strain", "particle_count", "porosity", "bottom_to_platen_stress_ratio"]), 5)
    need = np.r_[np.linspace(0, -2, 5), np.zeros(5), np.linspace(0.5, 5.0, 5), np.linspace(-1, -4, 5)]
    points = {"measured": need.copy(), "model": np.zeros(n), "scale": np.ones(n), "observable": obs,
              "stress_MPa": np.tile(np.linspace(1, 5, 5), 4), "diameter_mm": np.full(n, np.nan)}
    scores = [SimpleNamespace(status="scored", effect=name, signature=0.8 * need, signature_cosine=0.9, delta_bic=-60.0)
              for name in ("wall_friction", "rolling_resistance")]
    return SimpleNamespace(baseline=SimpleNamespace(points=points), scores=scores, verdict=verdict)


def test_diagnosis_png_keeps_the_verdicts_numbers_and_its_legends_off_the_bars(tmp_path, monkeypatch):
    """diagnosis.png cut the verdict at 110 characters, mid-number ('chi2/n 4.38 -> ...'), and
    each panel's legend (upper right) covered its largest bars, the porosity points."""
    import warpdem.plots as plots

    captured = {}
    monkeypatch.setattr(plots, "save_figure", lambda fig, path, dpi=150: captured.setdefault("fig", fig) and path)
    verdict = ("Missing effect: wall_friction at contact.wall_friction = 0.307. It removes 78 % of the misfit (chi2/n 4.38 -> 0.96,"
               " delta-BIC -65.3, signature cosine 0.89). That is within the noise band (0.48-1.71). Beyond the model's own scatter.")
    plots.plot_diagnosis(_stub_diagnosis(verdict), tmp_path / "diagnosis.png")
    fig = captured["fig"]
    fig.canvas.draw()
    assert "4.38 -> 0.96" in fig._suptitle.get_text().replace("\n", " ")
    for ax in fig.axes:
        box = ax.get_legend().get_window_extent()
        assert not [p for p in ax.patches if p.get_height() != 0 and box.overlaps(p.get_window_extent())], ax.get_title()
        title = ax.get_title(loc="left") or ax.get_title()
        assert not box.overlaps(ax.title.get_window_extent()) and not box.overlaps(ax._left_title.get_window_extent()), title
    plt.close("all")


def _diagnosis_axes(monkeypatch, tmp_path, obs, stress, diameter):
    """The bottom panel of diagnosis.png for points of these observables, stresses and sizes, drawn."""
    from types import SimpleNamespace

    import warpdem.plots as plots

    captured = {}
    monkeypatch.setattr(plots, "save_figure", lambda fig, path, dpi=150: captured.setdefault("fig", fig) and path)
    n = len(obs)
    need = np.linspace(-3.0, 3.0, n)
    points = {"measured": need, "model": np.zeros(n), "scale": np.ones(n), "observable": obs, "stress_MPa": stress,
              "diameter_mm": diameter}
    scores = [SimpleNamespace(status="scored", effect="breakage", signature=need, signature_cosine=1.0, delta_bic=-60.0)]
    plots.plot_diagnosis(SimpleNamespace(baseline=SimpleNamespace(points=points), scores=scores, verdict="Missing effect: breakage."),
                         tmp_path / "diagnosis.png")
    captured["fig"].canvas.draw()
    return captured["fig"].axes[-1]


def test_diagnosis_png_labels_each_observable_and_each_psd_stress_apart(tmp_path, monkeypatch):
    """Two points each of porosity and relative breakage, then a PSD of 8 sizes at 3 stresses:
    the ticks had named each observable at its first point (two-point groups' labels overlapped)
    and the PSD as one group; now a label a group, at its middle, each PSD stress its own. Beside
    a PSD of 30 sizes at 10 stresses (the tiny cup's dense data set), four observables of two
    points each get slots their labels fit under."""
    obs = np.array(["porosity"] * 2 + ["relative_breakage"] * 2 + ["psd_percent_finer"] * 24)
    stress = np.r_[1.0, 2.0, 1.0, 2.0, np.repeat([0.868, 1.838, 3.0], 8)]
    diameter = np.r_[np.full(4, np.nan), np.tile(np.geomspace(0.2, 0.7, 8), 3)]
    ax = _diagnosis_axes(monkeypatch, tmp_path, obs, stress, diameter)
    labels = [t.get_text().replace("\n", " ") for t in ax.get_xticklabels()]  # wrapped to their slots
    assert labels == ["porosity", "PSD at 0.868 MPa", "PSD at 1.838 MPa", "PSD at 3 MPa", "relative breakage"], labels
    assert ax.get_xticks().tolist() == pytest.approx([0.9, 6.3, 14.3, 22.3, 27.7])  # two-point groups in slots of 28 / 10
    plt.close("all")
    small = ["axial_strain", "bottom_to_platen_stress_ratio", "particle_count", "porosity"]
    obs = np.array([o for o in small for _ in range(2)] + ["psd_percent_finer"] * 300)
    stress = np.r_[np.tile([0.87, 1.84], 4), np.repeat(np.linspace(0.5, 3.0, 10), 30)]
    diameter = np.r_[np.full(8, np.nan), np.tile(np.geomspace(0.16, 0.7, 30), 10)]
    ax = _diagnosis_axes(monkeypatch, tmp_path, obs, stress, diameter)
    boxes = [t.get_window_extent() for t in ax.get_xticklabels()]
    assert len(boxes) == 14 and not any(a.overlaps(b) for a, b in zip(boxes, boxes[1:]))
    assert ax.get_xticklabels()[0].get_rotation() == 90  # too narrow to wrap: upright
    plt.close("all")
    # four observables of five points: their labels wrapped under their slots, not upright (which
    # had taken half the figure's height)
    obs = np.repeat(small, 5)
    ax = _diagnosis_axes(monkeypatch, tmp_path, obs, np.tile(np.linspace(1.0, 5.0, 5), 4), np.full(20, np.nan))
    ticks = ax.get_xticklabels()
    assert [t.get_rotation() for t in ticks] == [0] * 4 and ticks[1].get_text() == "bottom-plate to platen stress\nratio"
    boxes = [t.get_window_extent() for t in ticks]
    assert not any(a.overlaps(b) for a, b in zip(boxes, boxes[1:]))
    plt.close("all")


def test_psd_and_generation_figures_name_each_curve_by_its_level(tmp_path):
    """The PSD legend and the generation bars are named by the level each row was recorded for
    (0.1, 2.5, 5 MPa, as the paper labels its curves), not the stress measured there (0.112,
    2.56, 5.19), both from the run's own tables; two levels passed in one check share a name."""
    from warpdem.compaction import CURVE_COLUMNS
    from warpdem.plots import level_names, plot_run
    from warpdem.results import atomic_write_text, table_csv

    levels, measured = np.array([0.1, 2.5, 5.0, 7.5]), np.array([0.112, 2.56, 7.69, 7.69])  # 5 and 7.5 in one check
    curves = {c: np.ones(4) for c in CURVE_COLUMNS}
    curves.update(world=np.zeros(4, int), level_MPa=levels, stress_MPa=measured, step=np.array([1, 2, 3, 3]))
    sizes = np.array([0.2, 0.4, 0.7])
    psd = {"world": np.zeros(12, int), "stress_MPa": np.repeat(measured, 3), "diameter_mm": np.tile(sizes, 4),
           "percent_finer": np.tile([10.0, 50.0, 100.0], 4)}
    generations = {"world": np.zeros(8, int), "stress_MPa": np.repeat(measured, 2), "generation": np.tile([0, 1], 4),
                   "count": np.tile([40, 3], 4)}
    atomic_write_text(tmp_path / "curves.csv", table_csv(curves, CURVE_COLUMNS))
    atomic_write_text(tmp_path / "psd.csv", table_csv(psd, list(psd)))
    atomic_write_text(tmp_path / "generations.csv", table_csv(generations, list(generations)))
    assert level_names(np.unique(measured), curves) == ["0.1", "2.5", "5, 7.5"]
    assert level_names([3.3], None) == ["3.3"]  # no curves: the measured stress

    from warpdem.plots import _psd_figure
    from warpdem.rundir import read_table

    read = read_table(tmp_path / "curves.csv", list(curves), required=True)
    fig = _psd_figure(plt, read_table(tmp_path / "psd.csv", list(psd), required=True), ["w"], read)
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == ["0.1 MPa", "2.5 MPa", "5, 7.5 MPa"]
    plt.close(fig)
    assert {p.name for p in plot_run(tmp_path)} >= {"psd.png", "generations.png"}


def test_the_quick_look_breakage_panel_shows_its_unbroken_levels_whole():
    """compaction.png's Br panel starts just below 0: at 0 exactly, the markers of the levels
    before the first cut were cut in half by the axis; Br itself is never negative."""
    from warpdem.compaction import CURVE_COLUMNS
    from warpdem.plots import _compaction_figure

    curves = {c: np.linspace(1.0, 2.0, 4) for c in CURVE_COLUMNS}
    curves.update(world=np.zeros(4, int), relative_breakage=np.array([0.0, 0.0, 0.002, 0.015]))
    fig = _compaction_figure(plt, curves, ["w"])
    low, high = fig.axes[3].get_ylim()
    assert -0.1 * high < low < 0.0 and high >= 0.015
    plt.close(fig)


def test_psd_panels_share_one_colour_per_level():
    """Two worlds whose checks passed different levels (one recorded 0.5 and 1 MPa at one state):
    each level has one colour in every panel, and the one legend lists every level once (each
    panel had coloured its curves by their order in it, the legend the first panel's alone)."""
    from warpdem.plots import psd_figure

    sizes = np.array([0.2, 0.4, 0.7])

    def world(levels, measured):
        psd = {"stress_MPa": np.repeat(measured, 3), "diameter_mm": np.tile(sizes, len(measured)),
               "percent_finer": np.tile([10.0, 50.0, 100.0], len(measured))}
        return psd, {"level_MPa": np.array(levels), "stress_MPa": np.array(measured)}

    a, b = world([0.1, 0.5, 1.0], [0.11, 0.52, 1.04]), world([0.1, 0.5, 1.0], [0.12, 1.07, 1.07])
    fig = psd_figure(plt, [("a", *a), ("b", *b)], width_in=7.1)
    colours = [{line.get_label(): line.get_color() for line in ax.get_lines()} for ax in fig.axes[:2]]
    assert list(colours[1]) == ["0.1 MPa", "0.5, 1 MPa"]
    assert colours[0]["1 MPa"] == colours[1]["0.5, 1 MPa"] and colours[0]["0.1 MPa"] == colours[1]["0.1 MPa"]
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["0.1 MPa", "0.5 MPa", "1 MPa"]
    plt.close(fig)


@pytest.mark.parametrize("panels", [3, 4])
def test_the_legend_of_a_panel_grid_covers_no_panel(panels):
    """compare.png and calibration_fit.png: the one legend sits in the grid's spare panel (4
    panels of a 3-column grid) or, with none spare (3), below the grid. calibration_fit.png
    had put it inside the first panel, over the before-fit band; compare.png did so with no
    spare panel."""
    from warpdem.plots import _legend_of_all_panels, _panel_grid

    fig, axes = _panel_grid(plt, panels, (3.0, 2.5))
    for ax in axes.flat[:panels]:
        ax.fill_between([0.0, 1.0], [0.0, 0.0], [1.0, 1.0], label="band")
        ax.plot([0.0, 1.0], [0.0, 1.0], label="model")
    _legend_of_all_panels(axes, panels)
    fig.canvas.draw()
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend()] + fig.legends
    assert len(legends) == 1
    box = legends[0].get_window_extent()
    drawn = [ax.get_window_extent() for ax in axes.flat[:panels]]
    assert not any(box.overlaps(panel) for panel in drawn), (box, drawn)
    assert [t.get_text() for t in legends[0].get_texts()] == ["band", "model"]
    plt.close(fig)
