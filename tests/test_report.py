"""warpdem report (figures of a set of runs) and the paper's with/without-breakage difference
rates (section 5.1): one real run of two worlds of one packing, breakage on and off, with pore
extraction (about 30 s on one core); everything else on synthetic tables."""
import csv
import re
import struct

import numpy as np
import pytest
from helpers import TINY_CUP

from warpdem.api import run_scenario
from warpdem.compaction import CURVE_COLUMNS, GENERATION_COLUMNS, PSD_COLUMNS
from warpdem.difference import (PAPER_DIFFERENCE_RATES_PERCENT, DifferenceError, DifferencePair, difference_rates,
                                difference_table)
from warpdem.plots import plot_run
from warpdem.report import ReportError, main_report, report
from warpdem.results import atomic_write_text, table_csv
from warpdem.rundir import RunDirError, load_run_dir
from warpdem.scenario import parse_scenario

# the tiny cup of tests/helpers.py, twice on one deposit (same seed), to 2 MPa: breakage on at a
# low strength (so grains break at 1-2 MPa) and off; pore networks at a coarse 0.06 mm voxel (D/11)
PAIR = TINY_CUP + """
[[world]]
name = "with"
seed = 1
breakage = { enabled = true, sigma_lim0_MPa = 5.0 }
[[world]]
name = "without"
seed = 1
"""
PAIR_SETTINGS = ["run.name=\"pair\"", "run.pore_voxel_size_mm=0.06", "loading.target_stress_MPa=2.0", "loading.record_every_MPa=1.0"]
ALL_FIGURES = {"porosity.png", "particle_count.png", "generations.png", "psd.png", "relative_breakage.png", "pores.png",
               "permeability.png", "breakage_comparison.png", "difference_rates.png"}


@pytest.fixture(scope="module")
def pair_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "pair"
    run_scenario(parse_scenario(PAIR, "pair.toml", PAIR_SETTINGS), device="cpu", out_dir=out)
    return out


def synthetic_run(path, stresses=(0.1, 5.0, 10.0)):
    """A run directory of one world with every curve, PSD and generation column and no
    run.json or pores.csv: what an older or hand-made run holds."""
    n = len(stresses)
    curves = {c: np.linspace(1.0, 2.0, n) for c in CURVE_COLUMNS}
    curves.update(world=np.zeros(n, dtype=int), stress_MPa=np.array(stresses), particle_count=np.array([40, 44, 50]),
                  step=np.arange(n))
    sizes = np.geomspace(0.15, 0.7, 4)
    psd = {"world": np.zeros(4 * n, dtype=int), "stress_MPa": np.repeat(stresses, 4), "diameter_mm": np.tile(sizes, n),
           "percent_finer": np.tile([0.0, 10.0, 40.0, 100.0], n)}
    generations = {"world": np.zeros(5, dtype=int), "stress_MPa": np.array([0.1, 5.0, 5.0, 10.0, 10.0]),
                   "generation": np.array([0, 0, 1, 0, 2]), "count": np.array([40, 36, 8, 30, 20])}
    atomic_write_text(path / "curves.csv", table_csv(curves, CURVE_COLUMNS))
    atomic_write_text(path / "psd.csv", table_csv(psd, PSD_COLUMNS))
    atomic_write_text(path / "generations.csv", table_csv(generations, GENERATION_COLUMNS))
    return path


def png_size(path) -> tuple[int, int]:
    """(width, height) in pixels from a PNG's IHDR chunk; fails on anything that is not a PNG."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR", f"{path.name} is not a PNG"
    return struct.unpack(">II", head[16:24])


def test_difference_rate_by_hand():
    # porosity 40 % with breakage, 38 % without: (40 - 38) / 40 = 5 %; pores 100 vs 95: 5 %;
    # throats 200 vs 220: -10 %; a with-breakage value of 0 has no rate
    with_breakage = {"stress_MPa": np.array([0.1, 50.0]), "porosity_percent": np.array([45.0, 40.0]),
                     "pore_count": np.array([0, 100]), "throat_count": np.array([150, 200])}
    without = {"stress_MPa": np.array([0.1, 50.0]), "porosity_percent": np.array([45.0, 38.0]),
               "pore_count": np.array([10, 95]), "throat_count": np.array([150, 220])}
    r = difference_rates(with_breakage, without)
    assert r["stress_MPa"].tolist() == [0.1, 50.0]
    assert r["porosity_difference_rate_percent"][1] == pytest.approx(5.0, rel=1e-12, abs=0)
    assert r["pore_count_difference_rate_percent"][1] == pytest.approx(5.0, rel=1e-12, abs=0)
    assert r["throat_count_difference_rate_percent"][1] == pytest.approx(-10.0, rel=1e-12, abs=0)
    assert np.isnan(r["pore_count_difference_rate_percent"][0])
    assert "mean_pore_radius_difference_rate_percent" not in r  # neither table has it
    text = difference_table(DifferencePair("a/with", "b/without", r))
    assert "at 50 MPa:" in text and "+5.00 %" in text and "-10.00 %" in text
    assert "-4.63 %" in text and "+4.95 %" in text and "+8.74 %" in text  # the paper, signed as its text says
    assert PAPER_DIFFERENCE_RATES_PERCENT == {"porosity": 4.63, "pore_count": 4.95, "throat_count": 8.74,
                                              "mean_pore_radius": 2.78, "mean_throat_radius": 6.8}


def test_difference_rates_need_both_networks_at_one_voxel_size():
    """The pore and throat numbers of one packing extracted at 0.05 and at 0.026 mm differ by
    more than breakage makes them (+43 % in the CI cup): a pair of networks of two voxel
    sizes is refused, naming both; of one size, the table says which."""
    with_breakage = {"stress_MPa": np.array([0.1, 50.0]), "porosity_percent": np.array([45.0, 40.0]),
                     "pore_count": np.array([90, 100]), "voxel_size_mm": np.array([0.026, 0.026])}
    without = {**with_breakage, "pore_count": np.array([90, 95]), "voxel_size_mm": np.array([0.05, 0.05])}
    with pytest.raises(DifferenceError, match=r"extracted at 0.026 mm voxels with breakage and 0.05 mm without: .* \('warpdem pores DIR --voxel-mm X'\)"):
        difference_rates(with_breakage, without)
    r = difference_rates(with_breakage, {**without, "voxel_size_mm": np.array([0.026, 0.026])})
    assert r["voxel_size_mm"].tolist() == [0.026, 0.026]
    assert "pore networks were extracted at 0.026 mm voxels" in difference_table(DifferencePair("a/with", "b/without", r))


def test_difference_rates_match_levels_not_measured_stress():
    # rows are matched on the nominal level: the measured stresses differ, the levels agree on 0.1 and 1
    with_breakage = {"level_MPa": np.array([0.1, 0.5, 1.0]), "stress_MPa": np.array([0.17, 0.61, 1.13]),
                     "porosity_percent": np.array([50.0, 48.0, 46.0])}
    without = {"level_MPa": np.array([0.1, 1.0, 1.5]), "stress_MPa": np.array([0.16, 1.02, 1.6]),
               "porosity_percent": np.array([50.0, 46.92, 45.0])}
    r = difference_rates(with_breakage, without)
    assert r["stress_MPa"].tolist() == [0.1, 1.0]
    assert r["with_stress_MPa"].tolist() == [0.17, 1.13] and r["without_stress_MPa"].tolist() == [0.16, 1.02]
    assert r["porosity_difference_rate_percent"][1] == pytest.approx(100.0 * (46.0 - 46.92) / 46.0, rel=1e-12)
    with pytest.raises(DifferenceError, match="no stress level common"):
        difference_rates({**with_breakage, "level_MPa": np.array([2.0, 3.0, 4.0])}, without)
    # a run of one level is named by that level, not as a range from it to itself
    with pytest.raises(DifferenceError, match=r"with breakage: 5 MPa; without: 0.1-1.5 MPa\)"):
        difference_rates({"level_MPa": np.array([5.0]), "stress_MPa": np.array([5.1]), "porosity_percent": np.array([40.0])}, without)


def test_a_quantity_without_any_value_is_not_drawn():
    """Permeability skipped ([run] pore_permeability = false) is nan throughout: no panel of
    breakage_comparison.png and no legend entry of difference_rates.png for it (both had one,
    empty)."""
    from warpdem.difference import rate_names

    levels = np.array([0.1, 1.0])
    run = {"level_MPa": levels, "stress_MPa": levels, "porosity_percent": np.array([50.0, 46.0]),
           "pore_count": np.array([30, 40]), "permeability_m2": np.array([np.nan, np.nan])}
    rates = difference_rates(run, {**run, "porosity_percent": np.array([50.0, 47.0])})
    assert "permeability_difference_rate_percent" in rates  # in the table, as nan
    assert "permeability" not in rate_names(rates) and {"porosity", "pore_count"} <= set(rate_names(rates))


def test_report_of_a_real_pair(pair_run, tmp_path, capsys):
    out = tmp_path / "report"
    notes = []
    paths = report([pair_run], out, notes=notes)
    names = {p.name for p in paths}
    assert names == ALL_FIGURES | {"difference_rates.csv", "difference_rates.md"}, notes
    for name in ALL_FIGURES:
        width, height = png_size(out / name)
        assert width >= 600 and height >= 400 and (out / name).stat().st_size > 20_000, name
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary file left
    assert notes == []

    # the pair is found from run.json (breakage on/off, same sample); its rates at the last level
    # are those of the two worlds' last rows of curves.csv
    run = load_run_dir(pair_run)
    assert run.breakage_enabled == [True, False]
    with open(out / "difference_rates.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["stress_MPa"] for r in rows] == ["0.1", "1", "2"]
    assert {(r["with_world"], r["without_world"]) for r in rows} == {("pair/with", "pair/without")}
    w, wo = (run.world_table(run.world_index(name))["porosity_percent"][-1] for name in ("with", "without"))
    assert float(rows[-1]["porosity_difference_rate_percent"]) == pytest.approx(100.0 * (w - wo) / w, rel=1e-9)

    # the CLI entry: default output RUN/report, the table and the files printed
    assert main_report([str(pair_run)], None) == 0
    printed = capsys.readouterr().out
    assert "This run against the paper" in printed and f"wrote {pair_run / 'report' / 'porosity.png'}" in printed

    # plot_run (warpdem run, warpdem plot) still draws its three figures, each one a later run
    # into this directory removes (results.RUN_FILES)
    from warpdem.results import RUN_FILES

    drawn = {p.name for p in plot_run(pair_run)}
    assert drawn == {"compaction.png", "psd.png", "generations.png"} and drawn <= set(RUN_FILES)


def test_runs_of_two_voxel_sizes_are_told_apart_in_pores_png(pair_run, tmp_path):
    """Pore networks of two voxel sizes in one report: each line's label carries its size and a
    note says the counts compare at one size only; an explicit pair across the sizes is
    refused, naming both."""
    import shutil

    from warpdem.difference import DifferenceError

    coarser = tmp_path / "coarser"
    shutil.copytree(pair_run, coarser)
    text = (coarser / "pores.csv").read_text().splitlines()
    (coarser / "pores.csv").write_text("\n".join([text[0]] + [row.rsplit(",", 1)[0] + ",0.05" for row in text[1:]]) + "\n")
    notes = []
    report([pair_run, coarser], tmp_path / "out", notes=notes)
    assert any(n.startswith("pores.png: the networks were extracted at voxel sizes 0.05 mm, 0.06 mm") for n in notes), notes
    with pytest.raises(DifferenceError, match=r"at 0.06 mm voxels with breakage and 0.05 mm without"):
        report([pair_run, coarser], tmp_path / "across", pairs=[((pair_run, "with"), (coarser, "without"))])


def test_explicit_pair_and_skipped_figures(pair_run, tmp_path):
    # a hand-made run (no run.json, no pores.csv) next to the real pair, the pair given explicitly
    old = synthetic_run(tmp_path / "old")
    notes = []
    paths = report([old, pair_run], tmp_path / "out", pairs=[((pair_run, "with"), (pair_run, "1"))], notes=notes)
    assert {p.name for p in paths} >= ALL_FIGURES
    assert any("old: no pores.csv" in n for n in notes)

    alone = []
    paths = report([old], tmp_path / "alone", notes=alone)
    assert {p.name for p in paths} == {"porosity.png", "particle_count.png", "generations.png", "psd.png",
                                       "relative_breakage.png"}
    assert any("no run has pores.csv" in n for n in alone)

    # worlds of one kind only: the report says why there is no comparison (it had said nothing)
    import shutil

    one_kind = tmp_path / "one_kind"
    shutil.copytree(pair_run, one_kind)
    for name in ("curves.csv", "pores.csv", "psd.csv", "generations.csv"):
        rows = (one_kind / name).read_text().splitlines()
        (one_kind / name).write_text("\n".join([rows[0]] + [r for r in rows[1:] if r.startswith("0,")]) + "\n")
    notes = []
    report([one_kind], tmp_path / "one_kind_report", notes=notes)
    assert any(n.startswith("no with/without comparison: every world here is with breakage") for n in notes), notes


def test_rows_of_a_run_before_the_level_column_get_their_levels(pair_run, tmp_path):
    """A curves.csv written before rows named their level: each world's k-th row is its k-th
    level of run.json's scenario, as the rows of today's run say; without run.json (or with more
    rows than levels) the measured stress stands for the level."""
    import shutil

    newest = load_run_dir(pair_run).curves
    older = tmp_path / "older"
    shutil.copytree(pair_run, older)
    columns = [c for c in CURVE_COLUMNS if c != "level_MPa"]
    atomic_write_text(older / "curves.csv", table_csv({c: newest[c] for c in columns}, columns))
    assert "level_MPa" not in (older / "curves.csv").read_text()
    np.testing.assert_array_equal(load_run_dir(older).curves["level_MPa"], newest["level_MPa"])
    assert not np.array_equal(newest["level_MPa"], newest["stress_MPa"])  # else the test could not tell the two apart
    (older / "run.json").unlink()
    np.testing.assert_array_equal(load_run_dir(older).curves["level_MPa"], newest["stress_MPa"])


def test_bad_input_names_the_file(tmp_path, monkeypatch):
    with pytest.raises(RunDirError, match=f"{tmp_path / 'nowhere'}: no such run directory"):
        report([tmp_path / "nowhere"], tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RunDirError, match=r"empty/curves\.csv: missing"):
        main_report([str(tmp_path / "empty")], None)
    run = synthetic_run(tmp_path / "run")
    (tmp_path / "afile").write_text("")  # found by a review: it read "[Errno 17] File exists: 'afile'"
    with pytest.raises(FileExistsError, match="afile: a file, not a directory \\(the report is written there\\)"):
        report([run], tmp_path / "afile")
    with pytest.raises(ReportError, match="--out DIR is needed"):
        main_report([str(run), str(synthetic_run(tmp_path / "run2"))], None)
    with pytest.raises(ReportError, match="go in pairs"):
        main_report([str(run)], None, with_breakage=[f"{run}:0"])
    with pytest.raises(RunDirError, match="no world 'sand'"):
        main_report([str(run)], None, with_breakage=[f"{run}:sand"], without_breakage=[f"{run}:0"])
    # a row short of a field, or with one too many, is named by its line
    curves = (run / "curves.csv").read_text().splitlines()
    for line in (curves[1].rsplit(",", 1)[0], curves[1] + ",7", curves[1].replace(",", ",abc,", 1).rsplit(",", 1)[0]):
        broken = synthetic_run(tmp_path / f"broken{len(line)}")
        (broken / "curves.csv").write_text("\n".join([curves[0], curves[1], line, *curves[2:]]) + "\n")
        with pytest.raises(RunDirError, match=r"curves\.csv: unreadable: line 3: (not the \d+ fields of the header|level_MPa 'abc' is not a number)"):
            load_run_dir(broken)

    # found by a review: a world of -1 or 1.5 was cast to an int and read as no world (a report
    # drew empty axes, compare said the world had recorded no level) or as another world
    header = curves[0].split(",")
    for bad in ("-1", "1.5", "nan"):
        fields = curves[1].split(",")
        fields[header.index("world")] = bad
        broken = synthetic_run(tmp_path / f"world{bad}")
        (broken / "curves.csv").write_text("\n".join([curves[0], ",".join(fields), *curves[2:]]) + "\n")
        with pytest.raises(RunDirError, match=rf"curves\.csv: unreadable: line 2: world '{re.escape(bad)}' is not a world's index"):
            load_run_dir(broken)
    # ... and a nan stress or level, read as a row of no level and drawn as nothing
    for column in ("stress_MPa", "level_MPa"):
        fields = curves[1].split(",")
        fields[header.index(column)] = "nan"
        broken = synthetic_run(tmp_path / f"nan_{column}")
        (broken / "curves.csv").write_text("\n".join([curves[0], ",".join(fields), *curves[2:]]) + "\n")
        with pytest.raises(RunDirError, match=rf"curves\.csv: unreadable: line 2: {column} 'nan' is not a finite stress"):
            load_run_dir(broken)

    # a figure failing while it is written leaves no file, finished or not, behind
    import matplotlib.figure

    def broken_savefig(self, path, **kwargs):
        with open(path, "wb") as f:
            f.write(b"\x89PNG half")
        raise OSError("disk full")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", broken_savefig)
    with pytest.raises(OSError, match="disk full"):
        report([run], tmp_path / "failed")
    assert list((tmp_path / "failed").iterdir()) == []


@pytest.mark.filterwarnings("ignore:No artists with labels found")  # the run with no level has empty axes
def test_plot_names_a_bad_file_and_draws_nothing(tmp_path, capsys):
    """``warpdem plot`` reads the run directory as report does: a curves.csv without a
    column, a run.json that is not JSON or not an object, is an error naming the file, not a
    KeyError, and no figure is drawn; a run.json without world_names, or a run that recorded no
    level, still plots."""
    from warpdem.cli import main

    run = synthetic_run(tmp_path / "run")
    curves = (run / "curves.csv").read_text()
    for name, text, words in (("curves.csv", curves.replace("porosity_percent", "porosity"), "curves.csv: no column porosity_percent"),
                              ("run.json", "{\n", "run.json: unreadable"), ("run.json", "[]", "run.json: not a JSON object")):
        (run / name).write_text(text)
        assert main(["plot", str(run)]) == 2
        assert words in capsys.readouterr().err and not list(run.glob("*.png"))
        synthetic_run(run)
        (run / "run.json").unlink(missing_ok=True)
    (run / "run.json").write_text("{}")
    assert {p.name for p in plot_run(run)} == {"compaction.png", "psd.png", "generations.png"}
    (run / "curves.csv").write_text(curves.splitlines()[0] + "\n")
    assert {p.name for p in plot_run(run)} == {"compaction.png", "psd.png", "generations.png"}


def test_a_pores_csv_of_before_the_coordination_number_gets_it_from_its_counts(pair_run, tmp_path):
    """An older run's pores.csv (8 columns): its coordination number is 2 x throats / pores, so
    pores.png's panel (c) and compare's coordination_number read it as a new run's."""
    import shutil

    older = tmp_path / "older"
    shutil.copytree(pair_run, older)
    newest = load_run_dir(pair_run).pores
    old_columns = ["world", "stress_MPa", "pore_count", "throat_count", "mean_pore_radius_mm", "mean_throat_radius_mm",
                   "permeability_m2", "voxel_size_mm"]
    atomic_write_text(older / "pores.csv", table_csv({c: newest[c] for c in old_columns}, old_columns))
    np.testing.assert_allclose(load_run_dir(older).pores["coordination_number"], newest["coordination_number"], rtol=1e-9)


def _drawn_report(pair_run, tmp_path, monkeypatch):
    """report() of the real pair, keeping every figure (name -> Figure) before it is saved."""
    import matplotlib.text

    import warpdem.plots
    import warpdem.report

    figures = {}
    save = warpdem.plots.save_figure_formats

    def keep(fig, path, dpi, formats):
        fig.canvas.draw()
        figures[path.stem] = {"size_in": tuple(fig.get_size_inches()), "texts": [
            (t.get_text(), t.get_fontsize()) for t in fig.findobj(matplotlib.text.Text) if t.get_text() and t.get_visible()],
            "legends": _legend_overlaps(fig), "axes": _axes_data(fig)}
        return save(fig, path, dpi, formats)

    monkeypatch.setattr(warpdem.report, "save_figure_formats", keep)
    monkeypatch.setattr(warpdem.plots, "save_figure_formats", keep)  # difference.py's figures import it when they draw
    paths = report([pair_run], tmp_path / "report")
    return figures, paths


def _axes_data(fig):
    """Per axes (by title, else index): its lines' (label, x, y) and its bars' heights."""
    out = {}
    for i, ax in enumerate(fig.axes):
        lines = [(line.get_label(), np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)) for line in ax.get_lines()]
        bars = [p.get_height() for p in ax.patches]
        out[ax.get_title() or str(i)] = {"lines": lines, "bars": bars, "ylabel": ax.get_ylabel(), "xlabel": ax.get_xlabel()}
    return out


def _legend_overlaps(fig):
    """(legend, what it covers) for every legend: a data point or bar inside an axes' own
    legend, or an axes' plotting area under a figure legend."""
    found = []
    for ax in fig.axes:
        legend = ax.get_legend()
        if legend is None or not ax.has_data():
            continue
        box = legend.get_window_extent()
        for line in ax.get_lines():
            xy = line.get_transform().transform(line.get_xydata()) if len(line.get_xdata()) else np.zeros((0, 2))
            if len(xy) and np.any((xy[:, 0] > box.x0) & (xy[:, 0] < box.x1) & (xy[:, 1] > box.y0) & (xy[:, 1] < box.y1)):
                found.append((ax.get_title(), f"point of {line.get_label()}"))
        for patch in ax.patches:
            if patch.get_height() > 0 and box.overlaps(patch.get_window_extent()):
                found.append((ax.get_title(), "a bar"))
    for legend in fig.legends:
        box = legend.get_window_extent()
        for ax in fig.axes:
            if ax.get_visible() and ax.axison and box.overlaps(ax.get_window_extent()):
                found.append(("figure legend", f"axes {ax.get_title()!r}"))
    return found


def test_report_figures_print_at_a_journal_page_width_with_readable_type(pair_run, tmp_path, monkeypatch):
    """Every report figure is drawn at most 180 mm wide (a journal page; pores.png was 15 in,
    its 10 pt type 4.7 pt once shrunk to the page, its legend 3.8 pt), all its type at least
    7 pt, and saved at 300 dpi; no legend covers a data point, a bar or a panel (the
    generations legend covered the bars of the low stresses)."""
    from warpdem.plots import MIN_REPORT_FONT_PT, REPORT_DPI, REPORT_WIDTH_IN

    figures, paths = _drawn_report(pair_run, tmp_path, monkeypatch)
    assert set(figures) == {p.stem for p in paths if p.suffix == ".png"} == {name[:-4] for name in ALL_FIGURES}
    for name, fig in figures.items():
        assert fig["size_in"][0] <= REPORT_WIDTH_IN + 1e-9, (name, fig["size_in"])
        small = [(text, size) for text, size in fig["texts"] if size < MIN_REPORT_FONT_PT]
        assert not small, (name, small)
        assert not fig["legends"], (name, fig["legends"])
    for path in paths:
        if path.suffix == ".png":
            width, _ = png_size(path)
            assert width <= REPORT_WIDTH_IN * REPORT_DPI + 1 and width >= 0.45 * REPORT_WIDTH_IN * REPORT_DPI, (path.name, width)


def test_report_figures_draw_the_csv_values(pair_run, tmp_path, monkeypatch):
    """What porosity.png, generations.png, pores.png and breakage_comparison.png draw is what
    curves.csv, generations.csv and pores.csv hold, world by world."""
    figures, _ = _drawn_report(pair_run, tmp_path, monkeypatch)
    run = load_run_dir(pair_run)
    for w, name in enumerate(run.world_names):
        table = run.world_table(w)
        label = f"pair/{name}"
        porosity = {lab: (x, y) for lab, x, y in figures["porosity"]["axes"]["Porosity"]["lines"]}
        np.testing.assert_array_equal(porosity[label][0], table["stress_MPa"])
        np.testing.assert_array_equal(porosity[label][1], table["porosity_percent"])
        pores = {lab: y for lab, _, y in figures["pores"]["axes"]["(a) Pore and throat numbers"]["lines"]}
        np.testing.assert_array_equal(pores[f"{label}, pores"], table["pore_count"])
        np.testing.assert_array_equal(pores[f"{label}, throats"], table["throat_count"])
        radii = {lab: y for lab, _, y in figures["pores"]["axes"]["(b) Mean pore and throat radii"]["lines"]}
        np.testing.assert_array_equal(radii[f"{label}, throats"], table["mean_throat_radius_mm"])
    # the stacked bars of the world with breakage: per stress, the bars add up to the particle count
    # of curves.csv, and each generation's bar is its count in generations.csv
    g = run.world_rows(run.generations, 0)
    stresses = np.unique(g["stress_MPa"])
    bars = np.array(figures["generations"]["axes"]["pair/with"]["bars"]).reshape(-1, len(stresses))  # a row per generation
    for k, stress in enumerate(stresses):
        at = g["stress_MPa"] == stress
        expected = np.zeros(bars.shape[0])
        expected[g["generation"][at].astype(int)] = g["count"][at]
        np.testing.assert_array_equal(bars[:, k], expected)
    table = run.world_table(0)
    np.testing.assert_array_equal(bars.sum(axis=0), table["particle_count"][np.searchsorted(table["stress_MPa"], stresses)])
    comparison = figures["breakage_comparison"]["axes"]
    drawn = {lab: y for lab, _, y in next(a for a in comparison.values() if a["ylabel"] == "pore number")["lines"]}
    np.testing.assert_array_equal(drawn["pair/with (with breakage)"], run.world_table(0)["pore_count"])
    np.testing.assert_array_equal(drawn["pair/without (without)"], run.world_table(1)["pore_count"])


def test_report_writes_vector_figures_for_a_paper(pair_run, tmp_path, capsys):
    """--format pdf,svg: each figure in each format and no PNG, the PDF's fonts embedded
    TrueType (a journal's checker refuses matplotlib's default Type 3), the SVG's text kept as
    text; a format it cannot write is refused by name."""
    from warpdem.cli import main

    out = tmp_path / "cli"
    assert main(["report", str(pair_run), "--out", str(out), "--format", "pdf,svg"]) == 0
    stems = {name[:-4] for name in ALL_FIGURES}
    for suffix in (".pdf", ".svg"):
        assert {p.stem for p in out.glob(f"*{suffix}")} == stems, suffix
    assert not list(out.glob("*.png"))
    pdf = (out / "pores.pdf").read_bytes()
    assert pdf.startswith(b"%PDF") and b"/FontFile2" in pdf and b"/Type3" not in pdf
    assert "<text" in (out / "pores.svg").read_text()
    assert main(["report", str(pair_run), "--out", str(tmp_path / "bad"), "--format", "jpg"]) == 2
    assert "--format: jpg: use one or more of png, pdf, svg" in capsys.readouterr().err


def test_band_mode_of_a_run_without_replicas_draws_its_worlds(pair_run, tmp_path):
    """--replicas band on the real pair: with and without breakage are no one's replicas, so each
    is a group of one whose row in replica_curves.csv is its curves.csv row, s.d. nan."""
    main_report([str(pair_run)], str(tmp_path / "band"), replicas="band")
    with open(tmp_path / "band" / "replica_curves.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    run = load_run_dir(pair_run)
    for w, name in enumerate(run.world_names):
        mine = [r for r in rows if r["group"] == f"pair/{name}"]
        table = run.world_table(w)
        np.testing.assert_allclose([float(r["porosity_percent"]) for r in mine], table["porosity_percent"], rtol=1e-9)
        assert all(r["replicas"] == "1" and r["porosity_percent_sd"] == "nan" for r in mine)


def test_every_level_recorded_apart_is_marked_in_the_difference_table():
    """A pair that measured its 2 MPa level at 2.18 and 2.84 MPa (28 % apart) had its rate at 2
    MPa printed bare: only the level nearest the paper's 50 MPa got the caveat."""
    with_breakage = {"level_MPa": np.array([1.0, 2.0, 3.0]), "stress_MPa": np.array([1.01, 2.18, 3.02]),
                     "porosity_percent": np.array([45.0, 44.0, 43.0])}
    without = {"level_MPa": np.array([1.0, 2.0, 3.0]), "stress_MPa": np.array([1.02, 2.84, 3.03]),
               "porosity_percent": np.array([45.0, 45.0, 44.5])}
    text = difference_table(DifferencePair("a/with", "a/without", difference_rates(with_breakage, without)))
    assert "| 2 * | -2.27 % |" in text and "| 1 | +0.00 % |" in text and "| 3 | -3.49 % |" in text
    assert "more than 5 % of its stress apart (with breakage at 2.18 MPa, without at 2.84)" in text
