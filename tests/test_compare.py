"""Measurement files and the model-against-data comparison (no simulation: a synthetic run)."""
import json
import re

import numpy as np
import pytest

from warpdem.cli import main
from warpdem.compare import CompareError, ModelCurves, compare
from warpdem.measurements import MeasurementError, load_measurements, parse_measurements
from warpdem.results import atomic_write_text, table_csv

HEADER = "observable,stress_MPa,diameter_mm,value,sigma,source\n"
LEVELS = np.array([0.1, 5.0, 10.0, 15.0, 20.0])
SIZES = np.geomspace(0.15, 0.7, 6)


def _porosity(stress, shift=0.0):
    return 40.0 - 0.4 * stress + shift


def _psd(stress, d):
    return np.clip(100.0 * (d / 0.7) ** (8.0 - 0.2 * stress), 0.0, 100.0)


def synthetic_model(shifts=(0.0,)) -> ModelCurves:
    """Worlds recorded at LEVELS: porosity linear in stress (offset per world), a PSD getting finer."""
    curves = {k: [] for k in ("world", "stress_MPa", "porosity_percent", "void_ratio", "axial_strain", "particle_count",
                              "broken_percent", "relative_breakage", "bottom_stress_MPa", "platen_stress_MPa")}
    psd = {k: [] for k in ("world", "stress_MPa", "diameter_mm", "percent_finer")}
    for w, shift in enumerate(shifts):
        for s in LEVELS:
            p = _porosity(s, shift)
            for k, v in zip(curves, (w, s, p, p / (100 - p), 0.01 * s, 200 + 2 * s, 0.5 * s, 0.01 * s, 0.9 * s, 1.1 * s)):
                curves[k].append(v)
            for d in SIZES:
                for k, v in zip(psd, (w, s, d, _psd(s, d))):
                    psd[k].append(v)
    as_arrays = lambda t: {k: np.array(v) for k, v in t.items()}  # noqa: E731
    return ModelCurves(as_arrays(curves), as_arrays(psd), [f"w{w}" for w in range(len(shifts))])


def _rows(stresses, values, sigma, observable="porosity"):
    return "".join(f"{observable},{s},,{v},{sigma},lab\n" for s, v in zip(stresses, values))


def test_model_against_its_own_curves_has_no_misfit():
    stress = np.array([2.5, 7.0, 12.0, 18.0])
    psd = "".join(f"psd_percent_finer,12.5,{d},{_psd(12.5, d)},1.0,lab\n" for d in SIZES[1:-1])
    data = parse_measurements(HEADER + _rows(stress, _porosity(stress), 0.3) + psd)
    c = compare(synthetic_model(), data)
    assert c.n == len(data)
    # linear in stress: interpolation is exact; the PSD is interpolated between levels 10 and 15
    assert np.abs(c.points["z"][c.points["observable"] == "porosity"]).max() < 1e-9
    assert np.abs(c.points["z"]).max() < 3.0
    assert not c.failures[:1] or c.failures[0]["observable"] == "psd_percent_finer"


def test_a_psd_measured_at_one_size_is_drawn(tmp_path, monkeypatch):
    """compare.png's PSD panel of a single measured size spans that size (a log axis of no width
    had drawn neither the point nor the model)."""
    import warpdem.plots

    figures = []
    monkeypatch.setattr(warpdem.plots, "save_figure", lambda fig, path: figures.append(fig) or path)
    size = SIZES[3]
    data = parse_measurements(HEADER + _rows([5.0], _porosity(np.array([5.0])), 0.3)
                              + f"psd_percent_finer,12.5,{size},{_psd(12.5, size)},1.0,lab\n")
    warpdem.plots.plot_comparison(synthetic_model(), compare(synthetic_model(), data), tmp_path / "compare.png")
    psd_panel = [ax for ax in figures[0].axes if ax.get_title() == "PSD at 12.5 MPa"][0]
    low, high = psd_panel.get_xlim()
    assert low < size < high and high / low > 2.0


def test_offset_above_8_MPa_is_found_with_its_sign_and_range():
    """Data 1.5 % below the model from 10 MPa on (sigma 0.3): z = +5 there, the failure is
    reported as 'model too high' over 10-20 MPa, and the 8-30 MPa range carries the misfit."""
    stress = np.array([1.0, 3.0, 5.0, 10.0, 12.0, 16.0, 20.0])
    measured = _porosity(stress) - np.where(stress >= 10, 1.5, 0.0)
    c = compare(synthetic_model(), parse_measurements(HEADER + _rows(stress, measured, 0.3)))
    assert c.failures == [{"observable": "porosity", "stress_from_MPa": 10.0, "stress_to_MPa": 20.0, "points": 4,
                           "mean_z": pytest.approx(5.0), "model": "too high"}]
    by_range = {r["stress_range"]: r for r in c.summary}
    assert by_range["0-8 MPa"]["chi2"] == pytest.approx(0.0, abs=1e-12)
    assert by_range["8-30 MPa"]["chi2_per_point"] == pytest.approx(25.0)
    assert by_range["all"]["n"] == 7 and c.chi2 == pytest.approx(100.0)
    assert not c.at_noise_level()


def test_replica_scatter_widens_the_error():
    """Three replica worlds 0.4 % apart: model = their mean, model_sigma = their std s (0.4);
    the sample is one more realisation (s^2) and the mean of three is uncertain by s^2 / 3, so a
    0.5 % residual with sigma 0.3 gives z = 0.5 / sqrt(0.3^2 + 0.4^2 (1 + 1/3)) = 0.908 (it
    was 1, leaving out the mean's own uncertainty: a third of the scatter, found by a review).
    One world: no scatter counted, and the report says so."""
    data = parse_measurements(HEADER + _rows([5.0], [_porosity(5.0) - 0.5], 0.3))
    c = compare(synthetic_model((-0.4, 0.0, 0.4)), data)
    assert c.points["model_sigma"][0] == pytest.approx(0.4)
    assert c.points["z"][0] == pytest.approx(0.5 / np.sqrt(0.09 + 0.16 * 4 / 3)) and c.points["z"][0] < 0.91
    from warpdem.compare import report_text
    assert "counted as s^2 (1 + 1/3)" in report_text(c)
    one = compare(synthetic_model((-0.4, 0.0, 0.4)), data, [1])
    assert one.points["z"][0] == pytest.approx(0.5 / 0.3)
    assert "one world: the model's own scatter is not counted" in report_text(one)


def test_points_outside_the_recorded_stresses_are_listed_not_compared():
    data = parse_measurements(HEADER + _rows([5.0, 35.0], [_porosity(5.0), 20.0], 0.3))
    c = compare(synthetic_model(), data)
    assert c.n == 1 and c.outside == [3]


def test_psd_points_beyond_the_models_sieve_sizes_are_listed_not_compared():
    """A sieve finer than the model's finest fragment (its 0 % there is its resolution: a sand's
    silt read "model too low" at z -5, breakage's mark) and ones coarser than its largest grain
    (100 % whatever the model): not scored, named in the report with why; a coarse sieve the
    sample does not pass whole says the grading differs."""
    from warpdem.compare import report_text

    rows = [(0.075, 0.5, 0.1), (0.3, 0.6, 1.0), (2.0, 95.0, 1.0), (4.0, 100.0, 1.0)]
    data = parse_measurements(HEADER + _rows([10.0], [_porosity(10.0)], 0.3)
                              + "".join(f"psd_percent_finer,10,{d},{v},{e},lab\n" for d, v, e in rows))
    c = compare(synthetic_model(), data)
    assert c.n == 2 and c.finer == [3] and c.coarser == [5, 6] and c.coarser_below_100 == [5] and not c.failures
    assert c.psd_sizes_mm == pytest.approx((0.15, 0.7))
    text = report_text(c)
    assert "Finer than the model's finest fragment, 0.15 mm" in text and "CSV lines 3." in text
    assert "Coarser than the model's largest grain, 0.7 mm" in text and "1 of them read below 100 %" in text


def test_an_observable_carrying_most_of_chi2_is_named():
    """A PSD of 16 points, each 1.5 sigma off, beside porosity at two stresses, 3 sigma off:
    porosity's chi2/n is the larger (9 against 2.25), yet the PSD carries two thirds of chi2;
    the report says so, and summary.csv holds the shares."""
    from warpdem.compare import report_text

    porosity = _rows((5.0, 15.0), [_porosity(s) + 0.9 for s in (5.0, 15.0)], 0.3)
    psd = "".join(f"psd_percent_finer,{s},{float(d)!r},{float(_psd(s, d)) + 1.5!r},1.0,lab\n" for s in LEVELS[1:] for d in SIZES[1:-1])
    c = compare(synthetic_model(), parse_measurements(HEADER + porosity + psd))
    share = {r["observable"]: r["chi2_share_percent"] for r in c.summary if r["stress_range"] == "all"}
    assert share["psd_percent_finer"] == pytest.approx(200.0 / 3.0, abs=0.1) and sum(share.values()) == pytest.approx(100.0)
    assert "**psd_percent_finer carries 67 % of chi2** with 16 of the 18 points" in report_text(c)
    one = compare(synthetic_model(), parse_measurements(HEADER + porosity))
    assert "carries" not in report_text(one)  # one observable: nothing to outweigh


def test_the_psd_between_the_models_sieves_is_uncertain_by_the_step_they_bracket(tmp_path):
    """Grains of 0.69-0.70 mm, sieves at 0.3, 0.6 and 0.7 mm (0, 0, 100 % finer): at 0.65 mm the
    interpolation reads 52 % where the truth is 0, z 52 at a sieving's 1 %; with the step's
    uncertainty, 100 / sqrt(12) % (uniform in the step), z is 1.8. On a sieve nothing is added,
    and comparison.csv carries it (model_resolution)."""
    from warpdem.compare import POINT_COLUMNS

    curves = {"world": np.zeros(2), "stress_MPa": np.array([1.0, 10.0]), "porosity_percent": np.array([40.0, 38.0])}
    sieves = np.array([0.3, 0.6, 0.7])
    psd = {"world": np.zeros(6), "stress_MPa": np.repeat([1.0, 10.0], 3), "diameter_mm": np.tile(sieves, 2),
           "percent_finer": np.tile([0.0, 0.0, 100.0], 2)}
    model = ModelCurves(curves, psd, ["w0"])
    data = parse_measurements(HEADER + "psd_percent_finer,5,0.6,0,1,lab\npsd_percent_finer,5,0.65,0,1,lab\n")
    c = compare(model, data)
    assert c.points["model"][1] == pytest.approx(100.0 * np.log(0.65 / 0.6) / np.log(0.7 / 0.6))
    assert c.points["model_resolution"].tolist() == pytest.approx([0.0, 100.0 / np.sqrt(12.0)])
    assert c.points["z"][1] == pytest.approx(c.points["model"][1] / np.sqrt(1.0 + 100.0**2 / 12.0)) and not c.failures
    assert "model_resolution" in POINT_COLUMNS


def test_a_tight_rocks_porosity_under_one_percent_is_taken():
    """A tight rock compacted from 8 % to 0.9 % porosity: percent throughout, not fractions."""
    data = parse_measurements(HEADER + "porosity,0.1,,8.0,0.2,lab\nporosity,20,,0.9,0.1,lab\n")
    assert data.value.tolist() == [8.0, 0.9]


def test_a_fines_only_psd_under_one_percent_is_taken():
    """Percent finer at the fine sieves only, a fraction of a percent each: percent, not fractions."""
    data = parse_measurements(HEADER + "psd_percent_finer,20,0.063,0.1,0.05,lab\npsd_percent_finer,20,0.125,0.4,0.05,lab\n")
    assert data.value.tolist() == [0.1, 0.4]
    # up to 0.8 % finer at the fine sieves is percent too: fractions climb to about 1
    data = parse_measurements(HEADER + "psd_percent_finer,20,0.063,0.2,0.05,lab\npsd_percent_finer,20,0.125,0.8,0.05,lab\n")
    assert data.value.tolist() == [0.2, 0.8]


@pytest.mark.parametrize(
    "body, words",
    [
        ("porosty,5,,30,0.5,lab\n", "2: observable: unknown 'porosty'"),
        ("porosity,5,,nan,0.5,lab\n", "2: value: must be finite"),
        ("porosity,5,,30,-0.5,lab\n", "2: sigma: must be > 0, got -0.5"),
        ("porosity,5,,30,0.5,lab\nporosity,abc,,30,0.5,lab\n", "3: stress_MPa: must be a number, got 'abc'"),
        ("porosity,5,0.3,30,0.5,lab\n", "2: diameter_mm: only psd_percent_finer rows take a diameter"),
        ("psd_percent_finer,5,,30,0.5,lab\n", "2: diameter_mm: a psd_percent_finer row needs the sieve size (mm)"),
        ("porosity,5,,130,0.5,lab\n", "2: value: porosity is a percentage"),
        ("porosity,5,,0.41,0.005,lab\nporosity,10,,0.38,0.005,lab\n", "2: value: porosity is in %, got 0.41: a fraction?"),
        ("porosity,5,,47,0.5,lab\nporosity,20,,0.42,0.5,lab\n", "3: value: porosity is in %, got 0.42 among rows up to 47"),
        ("permeability_m2,5,,500,50,lab\n", "2: value: permeability_m2 is in m^2, got 500 (5.07e+17 mD): millidarcies?"),
        ("psd_percent_finer,5,0.2,30,1,lab\npsd_percent_finer,5,0.4,20,1,lab\n", "3: value: psd_percent_finer must not fall with diameter"),
        # a PSD given as fractions: read as %, every point had failed with z in the thousands
        ("psd_percent_finer,5,0.2,0.05,0.01,lab\npsd_percent_finer,5,0.6,0.98,0.01,lab\n",
         "3: value: psd_percent_finer is in % by mass, got 0.98 and no row above 1: fractions?"),
        # a decimal comma: a field too many, read before as value 35 with sigma 2
        ("porosity,1,,35,2,0.3,lab\n", "2: 7 fields, the header has 6"),
        ("particle_count,5,,-3,1,lab\n", "2: value: particle_count cannot be negative, got -3"),
        # a blank line counts: the bad row is the file's fourth line
        ("porosity,5,,30,0.5,lab\n\nporosity,6,,30,-1,lab\n", "4: sigma: must be > 0"),
    ],
)
def test_bad_measurement_files_name_the_line(tmp_path, body, words):
    path = tmp_path / "lab.csv"
    path.write_text(HEADER + body)
    with pytest.raises(MeasurementError) as err:
        load_measurements(path)
    assert f"lab.csv:{words}" in str(err.value)


def test_bad_header_and_empty_file():
    with pytest.raises(MeasurementError, match="1: missing column"):
        parse_measurements("observable,stress_MPa,value\nporosity,1,30\n", "x.csv")
    with pytest.raises(MeasurementError, match="no measurement rows"):
        parse_measurements(HEADER, "x.csv")
    # a spreadsheet's export where the decimal mark is a comma, and a trailing comma (a review:
    # they had read "missing column(s)" of columns that are there, and an unknown column "")
    for separator, name in ((";", "semicolons"), ("\t", "tabs")):
        with pytest.raises(MeasurementError, match=f"x.csv:1: columns separated by {name}: save it as CSV with commas"):
            parse_measurements(HEADER.replace(",", separator) + "porosity;1,0;;60,0;0,3;lab\n", "x.csv")
    with pytest.raises(MeasurementError, match="x.csv:1: an empty column name \\(column 7: a comma at the end of the line\\?\\)"):
        parse_measurements(HEADER.rstrip("\n") + ",\n", "x.csv")
    # a unit or a case of its own in the header: the column that stands for the missing one is
    # named, with what to write (it said only "missing column(s) stress_MPa")
    for header, words in (("stress_kPa", "stress_kPa stands for stress_MPa? give it in MPa under the name stress_MPa"),
                          ("Stress_MPa", "Stress_MPa is stress_MPa in other letters: column names are case-sensitive")):
        with pytest.raises(MeasurementError, match=re.escape(f"x.csv:1: missing column(s) stress_MPa; unknown column(s) {header}; {words}")):
            parse_measurements(HEADER.replace("stress_MPa", header) + "porosity,1,,30,0.3,lab\n", "x.csv")


def test_a_point_given_twice_by_one_source_is_refused():
    """A row pasted twice (or one sieve twice, 50 and 40 %) would weigh double in chi2 and read
    as a PSD that falls with diameter; the same point from two sources is two measurements."""
    with pytest.raises(MeasurementError, match="x.csv:2: diameter_mm: a psd_percent_finer row needs the sieve size"):
        parse_measurements(HEADER + "psd_percent_finer,5,,50,1,lab\n", "x.csv")
    with pytest.raises(MeasurementError, match="x.csv:3: repeats line 2: porosity at 5 MPa from source 'lab' \\(the same value\\)"):
        parse_measurements(HEADER + "porosity,5,,40,0.3,lab\nporosity,5,,40,0.3,lab\n", "x.csv")
    with pytest.raises(MeasurementError, match="x.csv:3: repeats line 2: psd_percent_finer at 5 MPa at 1 mm .* \\(50, here 40\\)"):
        parse_measurements(HEADER + "psd_percent_finer,5,1,50,1,lab\npsd_percent_finer,5,1,40,1,lab\n", "x.csv")
    assert len(parse_measurements(HEADER + "porosity,5,,40,0.3,lab-1\nporosity,5,,41,0.3,lab-2\n", "x.csv")) == 2


def _run_dir(tmp_path, model: ModelCurves):
    run = tmp_path / "run"
    run.mkdir()
    atomic_write_text(run / "curves.csv", table_csv(model.curves, list(model.curves)))
    atomic_write_text(run / "psd.csv", table_csv(model.psd, list(model.psd)))
    atomic_write_text(run / "run.json", json.dumps({"world_names": model.world_names}))
    return run


def test_cli_writes_the_report(tmp_path, capsys):
    model = synthetic_model((0.0, 0.2))
    stress = np.array([1.0, 6.0, 11.0, 16.0])
    (tmp_path / "lab.csv").write_text(HEADER + _rows(stress, _porosity(stress) + [0, 0, 3, 3], 0.3))
    out = tmp_path / "report"
    assert main(["compare", str(_run_dir(tmp_path, model)), str(tmp_path / "lab.csv"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "porosity: 11-16 MPa: model too low" in text
    for name in ("comparison.csv", "summary.csv", "report.md", "compare.png"):
        assert (out / name).stat().st_size > 0
    assert main(["compare", str(tmp_path / "run"), str(tmp_path / "lab.csv"), "--out", str(out), "--world", "w7"]) == 2
    assert "--world w7: not in this run" in capsys.readouterr().err
    # a world by its index, as every other command takes it: the same report as by its name
    for world, report_dir in (("w1", "by_name"), ("1", "by_index")):
        assert main(["compare", str(tmp_path / "run"), str(tmp_path / "lab.csv"), "--out", str(tmp_path / report_dir), "--world", world]) == 0
    assert (tmp_path / "by_index" / "comparison.csv").read_text() == (tmp_path / "by_name" / "comparison.csv").read_text()
    assert (tmp_path / "by_name" / "comparison.csv").read_text() != (out / "comparison.csv").read_text()  # one world, not both
    assert main(["compare", str(tmp_path / "run"), str(tmp_path / "lab.csv"), "--out", str(out), "--world", "2"]) == 2
    assert "--world 2: not in this run (worlds: w0, w1)" in capsys.readouterr().err


def test_a_failure_at_one_stress_is_named_by_that_stress(tmp_path):
    """One failing point reads "2.5 MPa", not "2.5-2.5 MPa"."""
    from warpdem.compare import report_text

    data = parse_measurements(HEADER + _rows([2.5], [_porosity(2.5) + 3.0], 0.3), "lab.csv")
    assert "- porosity: 2.5 MPa: model too low (1 point," in report_text(compare(synthetic_model(), data))


def test_derived_observables_broken_fraction_and_stress_ratio():
    """broken_fraction is broken_percent / 100; the bottom-to-platen stress ratio is the ratio
    of the two reactions (0.9 / 1.1 in the synthetic run)."""
    body = "broken_fraction,10,,0.05,0.01,lab\nbottom_to_platen_stress_ratio,10,,0.8181818182,0.01,lab\n"
    c = compare(synthetic_model(), parse_measurements(HEADER + body))
    np.testing.assert_allclose(c.points["model"], [0.05, 0.9 / 1.1], rtol=1e-9)


def test_no_measured_point_inside_the_model_stresses_is_an_error(tmp_path, capsys):
    """Every point above the model's last level: not 'Points compared: 0 ... nan' and exit 0,
    but an error naming the CSV and both stress ranges, and no report written."""
    data = parse_measurements(HEADER + _rows([35.0, 50.0], [20.0, 19.0], 0.3), "lab.csv")
    with pytest.raises(CompareError, match=r"lab\.csv: no measured point .* \(0\.1-20 MPa, in this run\).* 35-50 MPa"):
        compare(synthetic_model(), data)
    (tmp_path / "lab.csv").write_text(HEADER + _rows([50.0], [19.0], 0.3))
    out = tmp_path / "report"
    assert main(["compare", str(_run_dir(tmp_path, synthetic_model())), str(tmp_path / "lab.csv"), "--out", str(out)]) == 2
    assert "lab.csv: no measured point" in capsys.readouterr().err and not out.exists()


def test_bad_run_directories_are_named_by_file(tmp_path, capsys):
    """compare reads a run directory as report does: a bad file is named, never a KeyError;
    a run without run.json (an older one) has worlds 'world N'."""
    (tmp_path / "lab.csv").write_text(HEADER + _rows([5.0], [_porosity(5.0)], 0.3))
    run = _run_dir(tmp_path, synthetic_model())

    def error(*extra):
        assert main(["compare", str(run), str(tmp_path / "lab.csv"), "--out", str(tmp_path / "out"), *extra]) == 2
        return capsys.readouterr().err

    (run / "run.json").write_text("{\n")
    assert "run.json: unreadable: Expecting property name" in error()
    (run / "run.json").write_text("[]")
    assert "run.json: not a JSON object" in error()
    (run / "run.json").unlink()
    assert main(["compare", str(run), str(tmp_path / "lab.csv"), "--out", str(tmp_path / "out"), "--world", "world 0"]) == 0
    curves = (run / "curves.csv").read_text()
    (run / "curves.csv").write_text(curves.replace("porosity_percent", "porosity"))
    assert "curves.csv: no column porosity_percent" in error()
    (run / "curves.csv").write_text("")
    assert "curves.csv: no column world" in error()
    assert "Traceback" not in capsys.readouterr().err


def test_an_observable_the_run_lacks_is_named_plainly(tmp_path):
    """A pore, PSD or derived observable whose table or column the run does not have: the
    message names the observable as written (not np.str_('pore_count')) and the run."""
    model = synthetic_model()
    del model.curves["bottom_stress_MPa"]
    model.psd = None
    for row, words in (("pore_count,5,,60,5,lab\n", "observable pore_count needs the pore analysis (pores.csv), which this run"),
                       ("psd_percent_finer,5,0.3,50,1,lab\n", "observable psd_percent_finer needs the size distribution (psd.csv)"),
                       ("bottom_to_platen_stress_ratio,5,,0.8,0.1,lab\n", "needs curves.csv column(s) bottom_stress_MPa,")):
        with pytest.raises(CompareError) as err:
            compare(model, parse_measurements(HEADER + row))
        assert words in str(err.value)
    # a pores.csv without the permeability (pores --no-permeability): the column is named, not the file
    model.pores = {"world": np.zeros(2), "stress_MPa": np.array([1.0, 10.0]), "pore_count": np.array([90.0, 60.0])}
    with pytest.raises(CompareError, match=r"permeability_m2: the pores.csv of this run has no such column \(extracted with --no-permeability\?\)"):
        compare(model, parse_measurements(HEADER + "permeability_m2,5,,1e-10,1e-11,lab\n"))


def test_excel_byte_order_mark_latin_1_and_a_repeated_column(tmp_path):
    """Excel's "CSV UTF-8" starts with a byte-order mark: read as any UTF-8 file. A Latin-1
    file is named with the line of its first non-UTF-8 byte; a column given twice is refused
    (the reader would keep the last copy's values without a word)."""
    path = tmp_path / "lab.csv"
    path.write_bytes("\ufeff".encode() + (HEADER + _rows([5.0], [30.0], 0.5)).encode())
    assert list(load_measurements(path).observable) == ["porosity"]
    path.write_bytes((HEADER + "porosity,5,,30,0.5,lab\nporosity,6,,30,0.5,Universität\n").encode("latin-1"))
    with pytest.raises(MeasurementError, match=r"lab\.csv:3: not UTF-8 text \(byte 0xe4\)"):
        load_measurements(path)
    path.write_text(HEADER.strip() + ",value\nporosity,5,,30,0.5,lab,31\n")
    with pytest.raises(MeasurementError, match=r"lab\.csv:1: column\(s\) value appear more than once"):
        load_measurements(path)


def test_cli_names_the_option_and_the_path_it_cannot_write(tmp_path, capsys):
    """--ranges that are not numbers name --ranges; an --out under a file is an error naming
    the path (an OSError other than FileNotFoundError), not a traceback."""
    (tmp_path / "lab.csv").write_text(HEADER + _rows([5.0], [_porosity(5.0)], 0.3))
    run = str(_run_dir(tmp_path, synthetic_model()))
    assert main(["compare", run, str(tmp_path / "lab.csv"), "--out", str(tmp_path / "out"), "--ranges", "a,b"]) == 2
    assert "--ranges a,b: expected stress edges in MPa" in capsys.readouterr().err
    (tmp_path / "afile").write_text("")
    assert main(["compare", run, str(tmp_path / "lab.csv"), "--out", str(tmp_path / "afile" / "out")]) == 2
    assert f"{tmp_path / 'afile' / 'out'}: {tmp_path / 'afile'} is a file, not a directory" in capsys.readouterr().err
    # found by a review: an --out that is a file read "[Errno 17] File exists: 'afile'"
    assert main(["compare", run, str(tmp_path / "lab.csv"), "--out", str(tmp_path / "afile")]) == 2
    assert f"{tmp_path / 'afile'}: a file, not a directory (the comparison is written there)" in capsys.readouterr().err
    assert (tmp_path / "afile").read_text() == ""


def test_a_written_data_set_reads_back_with_a_comma_in_its_source():
    """``synthetic.measurements_csv`` quotes a source holding commas (make_measurements.py
    names its --set overrides so): read back, every row and its source are what was written
    (the unquoted source was cut at its first comma, now a field too many)."""
    from warpdem.measurements import Measurements
    from warpdem.synthetic import measurements_csv

    source = "model with contact.wall_friction=0.4, breakage.enabled=true"
    m = Measurements("<written>", np.array(["porosity", "psd_percent_finer"]), np.array([5.0, 10.0]), np.array([np.nan, 0.3]),
                     np.array([40.0, 55.5]), np.array([0.3, 1.0]), np.array([source] * 2), np.array([2, 3]))
    back = parse_measurements(measurements_csv(m), "written.csv")
    assert list(back.source) == [source] * 2 and list(back.observable) == list(m.observable)
    np.testing.assert_array_equal(back.value, m.value)
    np.testing.assert_array_equal(back.diameter_mm, m.diameter_mm)


def test_stresses_below_the_first_range_edge_get_a_range_of_their_own():
    """``--ranges 5,8,30``: 0.1 and 2.5 MPa fall in 0-5 MPa, 7.5 in 5-8 (all three were
    labelled 5-8 MPa); 40 MPa in the last, open range."""
    from warpdem.compare import stress_ranges

    index, labels = stress_ranges(np.array([0.1, 2.5, 7.5, 40.0]), [5.0, 8.0, 30.0])
    assert [labels[i] for i in index] == ["0-5 MPa", "0-5 MPa", "5-8 MPa", ">= 30 MPa"]


def test_synthetic_measurements_outside_the_recorded_stresses_are_refused():
    """Synthetic data asked for at a stress the world did not reach: an error naming the
    observable, the world and the stresses (it wrote nan values, which its own CSV then
    failed to load)."""
    from warpdem.synthetic import synthetic_measurements

    model = synthetic_model()
    top = float(model.curves["stress_MPa"].max())
    with pytest.raises(ValueError, match=rf"porosity of world .* has no value at {top + 5:g} MPa"):
        synthetic_measurements(model, 0, [1.0, top + 5.0], {"porosity": 0.3})


def test_worlds_that_are_not_replicas_are_said_to_be(tmp_path, capsys):
    """Two worlds of a run, with and without breakage (coarse_sand_ci's pair), compared as
    replicas: the report warns that they differ in breakage.enabled and not only in their
    seeds, and says how to pick the replicas; worlds differing only in their seeds get no
    warning."""
    model = synthetic_model((0.0, 0.2))
    run = _run_dir(tmp_path, model)
    stress = np.array([1.0, 6.0, 11.0])
    (tmp_path / "lab.csv").write_text(HEADER + _rows(stress, _porosity(stress), 0.3))

    def world(name, seed, breakage, perturbation=0):
        return {"name": name, "seed": seed, "loading": {"perturbation_seed": perturbation, "target_stress_MPa": 20.0},
                "breakage": {"enabled": breakage, "sigma_lim0_MPa": 55.0}}

    for worlds, warned in (([world("w0", 3, True), world("w1", 3, False)], True),
                           ([world("w0", 3, True), world("w1", 4, True, perturbation=2)], False)):
        atomic_write_text(run / "run.json", json.dumps({"world_names": model.world_names, "resolved": {"worlds": worlds}}))
        assert main(["compare", str(run), str(tmp_path / "lab.csv"), "--out", str(tmp_path / "report")]) == 0
        text = capsys.readouterr().out
        assert ("not replicas**: they differ in breakage.enabled: true / false." in text) == warned
        assert ("not replicas" in (tmp_path / "report" / "report.md").read_text()) == warned
        assert "sigma_lim0" not in text  # equal in both worlds


def test_a_world_without_rows_is_named_not_a_range_that_holds_the_points():
    """A run whose world 'w1' failed before its first level (no rows; the others ran on): the
    comparison of every world names it and the --world remedy (it had said that no measured
    point lies within the stresses recorded, 0.1-20 MPa, of points at 1-11 MPa)."""
    model = synthetic_model((0.0, 0.2, 0.4))
    keep = model.curves["world"] != 1
    model.curves = {k: v[keep] for k, v in model.curves.items()}
    model.psd = {k: v[model.psd["world"] != 1] for k, v in model.psd.items()}
    stress = np.array([1.0, 6.0, 11.0])
    data = parse_measurements(HEADER + _rows(stress, _porosity(stress), 0.3))
    with pytest.raises(CompareError, match=r"world 'w1' recorded no level .*; compare the others with --world w0 --world w2"):
        compare(model, data)
    assert compare(model, data, [0, 2]).n == 3


def test_noise_band_with_replicas_holds_its_false_alarm_rate():
    """A model that lacks nothing, its scatter s = 2 sigma independent from level to level and
    estimated from 3 replicas, against 300 data sets (one more realisation plus the
    measurement noise) of 20 points: the chi-square band called 48 % of them beyond the noise
    (z is Student-like, s resting on 2 degrees of freedom); the simulated band calls about
    4 % (stated 2.5 %; its own s is the replicas'), here at most 8 %. With one world there is
    no s and the band is chi-square's."""
    from scipy import stats

    from warpdem.measurements import Measurements

    rng = np.random.default_rng(5)
    stress = np.linspace(0.5, 10.0, 20)
    sigma, scatter = 0.3, 0.6
    beyond = 0
    for _ in range(300):
        curves = {"world": np.repeat(np.arange(3), len(stress)), "stress_MPa": np.tile(stress, 3),
                  "porosity_percent": np.tile(_porosity(stress), 3) + rng.normal(0.0, scatter, 3 * len(stress))}
        measured = _porosity(stress) + rng.normal(0.0, scatter, len(stress)) + rng.normal(0.0, sigma, len(stress))
        data = Measurements("<mc>", np.array(["porosity"] * 20), stress, np.full(20, np.nan), measured, np.full(20, sigma),
                            np.array(["mc"] * 20), np.arange(2, 22))
        c = compare(ModelCurves(curves, None, ["r0", "r1", "r2"]), data)
        beyond += not c.at_noise_level()
    assert beyond / 300 < 0.08, beyond
    one = compare(synthetic_model(), parse_measurements(HEADER + _rows(LEVELS[1:], _porosity(LEVELS[1:]) + 0.1, 0.3)))
    assert one.noise_band() == pytest.approx(tuple(stats.chi2.ppf([0.025, 0.975], 4) / 4))
    one.fitted = 1  # after a one-parameter fit: n - 1 degrees of freedom
    assert one.noise_band() == pytest.approx(tuple(stats.chi2.ppf([0.025, 0.975], 3) / 4))


def test_simulated_band_draws_the_replicas_mean_and_sd_as_r_draws_give_them():
    """noise_chi2 draws the R replicas' mean and s.d. directly (normal and chi, Cochran) rather
    than R draws each: its chi2's 2.5, 50 and 97.5 % quantiles are those of R = 4 explicit draws
    at the same points (20 points, s from 0.5 to 3 sigma), to within 4 % (the quantiles' Monte
    Carlo error at NOISE_DRAWS is about 1 %), and a two-sample KS test does not tell them apart."""
    from scipy import stats

    from warpdem.compare import NOISE_DRAWS, residual_sigma
    from warpdem.measurements import Measurements

    stress = np.linspace(0.5, 10.0, 20)
    sigma, r = 0.3, 4
    scatter = np.linspace(0.15, 0.9, 20)
    rng = np.random.default_rng(11)
    curves = {"world": np.repeat(np.arange(r), len(stress)), "stress_MPa": np.tile(stress, r),
              "porosity_percent": np.tile(_porosity(stress), r) + rng.normal(0.0, 1.0, (r, 20)).ravel() * np.tile(scatter, r)}
    data = Measurements("<mc>", np.array(["porosity"] * 20), stress, np.full(20, np.nan), _porosity(stress), np.full(20, sigma),
                        np.array(["mc"] * 20), np.arange(2, 22))
    c = compare(ModelCurves(curves, None, [f"r{k}" for k in range(r)]), data)
    assert c.simulated
    s, noise = c.points["model_sigma"], c.points["sigma"]
    measured = rng.normal(0.0, np.sqrt(noise**2 + s**2), (NOISE_DRAWS, 20))
    model = rng.normal(0.0, 1.0, (r, NOISE_DRAWS, 20)) * s
    explicit = np.sum(((model.mean(axis=0) - measured) / residual_sigma(noise, model.std(axis=0, ddof=1), r)) ** 2, axis=1)
    q = [0.025, 0.5, 0.975]
    np.testing.assert_allclose(np.quantile(c.noise_chi2, q), np.quantile(explicit, q), rtol=0.04)
    assert stats.ks_2samp(c.noise_chi2, explicit).pvalue > 0.01


def test_synthetic_measurements_take_a_psd_at_several_stresses():
    """A PSD at each of several stresses (a data set like a laboratory's, sieved after each
    load step): every stress its sizes, each curve non-decreasing, at the model's values; a
    stress the world did not record is refused with its number."""
    from warpdem.synthetic import synthetic_measurements

    sizes = SIZES[1:-1]
    m = synthetic_measurements(synthetic_model(), 0, [5.0], {"psd_percent_finer": 1e-9}, sizes, [5.0, 10.0, 15.0])
    assert m.stress_MPa.tolist() == [s for s in (5.0, 10.0, 15.0) for _ in sizes]
    assert m.value == pytest.approx(np.concatenate([_psd(s, sizes) for s in (5.0, 10.0, 15.0)]), abs=1e-6)
    with pytest.raises(ValueError, match="psd_percent_finer of world 'w0' has no value at 25 MPa"):
        synthetic_measurements(synthetic_model(), 0, [5.0], {"psd_percent_finer": 1.0}, sizes, [10.0, 25.0])


def test_relative_breakage_names_the_models_cut_off_and_hardins():
    """The model's Br counts its potential from its finest fragment (0.15 mm here), Hardin's from
    0.074 mm: for grains of 0.6 mm the same breakage reads a third lower at 0.074 mm (Bp 0.602 ->
    0.909 decades). The report says which cut-off and by what factor (the exact one for a single
    size, 0.662, to 1 % from psd.csv's sieves); without relative_breakage points, nothing."""
    from warpdem.compare import report_text

    curves = {"world": np.zeros(2), "stress_MPa": np.array([1.0, 10.0]), "relative_breakage": np.array([0.0, 0.1])}
    sieves = np.array([0.15, 0.3, 0.59, 0.6])
    psd = {"world": np.zeros(8), "stress_MPa": np.repeat([1.0, 10.0], 4), "diameter_mm": np.tile(sieves, 2),
           "percent_finer": np.tile([0.0, 0.0, 0.0, 100.0], 2)}
    model = ModelCurves(curves, psd, ["w0"])
    c = compare(model, parse_measurements(HEADER + "relative_breakage,5,,0.05,0.005,lab\n"))
    exact = np.log10(0.6 / 0.15) / np.log10(0.6 / 0.074)
    assert c.br_cutoff_mm == 0.15 and c.br_to_hardin == pytest.approx(exact, rel=0.01)
    text = report_text(c)
    assert "counted from its finest fragment, 0.15 mm" in text and "Hardin's Br is 0.661 times the model's" in text
    other = compare(model, parse_measurements(HEADER + "psd_percent_finer,5,0.3,0,1,lab\n"))
    assert other.br_cutoff_mm is None and "Hardin" not in report_text(other)


def test_a_comparison_whose_figure_fails_leaves_the_earlier_report_whole(tmp_path, monkeypatch):
    """compare wrote its tables, then its figure: a figure that failed left new tables beside
    the earlier report's figure. Now all four are new or none, and no temporary file stays."""
    import warpdem.plots

    model = synthetic_model((0.0, 0.2))
    run = _run_dir(tmp_path, model)
    stress = np.array([1.0, 6.0, 11.0])
    (tmp_path / "lab.csv").write_text(HEADER + _rows(stress, _porosity(stress), 0.3))
    out = tmp_path / "report"
    assert main(["compare", str(run), str(tmp_path / "lab.csv"), "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert set(before) == {"comparison.csv", "summary.csv", "report.md", "compare.png"}
    (tmp_path / "lab.csv").write_text(HEADER + _rows(stress, _porosity(stress) + 1.0, 0.3))

    def fails(*args, **kwargs):
        raise OSError(28, "No space left on device", str(out / "compare.png"))

    monkeypatch.setattr(warpdem.plots, "plot_comparison", fails)
    assert main(["compare", str(run), str(tmp_path / "lab.csv"), "--out", str(out)]) == 2
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_misfit_below_the_noise_band_is_said_to_overstate_the_sigmas():
    """chi2/n below the band's lower end had read "consistent with the noise" (a reviewer's
    calibrate fit at 0.286 against 0.83-7.07 read "at the noise level"): it says the sigmas are
    overstated; one sigma off per point reads consistent (calibrate's fit: test_diagnose)."""
    from warpdem.compare import report_text

    model = synthetic_model()
    stress = LEVELS[1:]
    close = compare(model, parse_measurements(HEADER + _rows(stress, _porosity(stress), 0.3)))
    fair = compare(model, parse_measurements(HEADER + _rows(stress, _porosity(stress) + 0.3, 0.3)))
    assert close.below_noise_level() and close.at_noise_level() and not fair.below_noise_level()
    assert "below the band: closer than the stated noise allows" in report_text(close)
    assert "consistent with the noise." in report_text(fair) and "below the band" not in report_text(fair)
