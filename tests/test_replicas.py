"""warpdem report --replicas band: replica worlds grouped by their resolved scenario, their mean
and sample standard deviation at each nominal level checked against numpy by hand, on synthetic
run directories; and what the figures draw of them."""
import csv
import json

import numpy as np
import pytest

from warpdem.compaction import CURVE_COLUMNS, GENERATION_COLUMNS, PSD_COLUMNS
from warpdem.replicas import group_replicas, replica_key
from warpdem.report import ReportError, report
from warpdem.results import atomic_write_text, table_csv
from warpdem.rundir import load_run_dir

LEVELS = np.array([0.1, 1.0, 2.0])
SCENARIO = {"container": {"kind": "cylinder", "diameter_mm": 3.0}, "loading": {"target_stress_MPa": 2.0, "record_every_MPa": 1.0,
            "initial_stress_MPa": 0.1, "perturbation_seed": 0}, "breakage": {"enabled": True}}


def world_scenario(name, seed, **changes):
    resolved = json.loads(json.dumps(SCENARIO))
    resolved.update(name=name, seed=seed)
    for dotted, value in changes.items():
        section, key = dotted.split("__")
        resolved[section][key] = value
    return resolved


def write_run(path, worlds, levels_per_world=None, resolved=True):
    """A run directory of ``worlds`` = [(scenario, porosity per level, largest sieve size mm,
    percent finer per level at the sizes)], each recorded at LEVELS (or ``levels_per_world``)."""
    path.mkdir(parents=True)
    curves, psd, generations = {c: [] for c in CURVE_COLUMNS}, {c: [] for c in PSD_COLUMNS}, {c: [] for c in GENERATION_COLUMNS}
    for w, (_, porosity, largest_mm, finer) in enumerate(worlds):
        levels = LEVELS if levels_per_world is None else levels_per_world[w]
        stress = levels * (1.02 + 0.01 * w)  # each world measures a little above the level, differently
        for k, (level, s) in enumerate(zip(levels, stress)):
            row = {c: float(k + w) for c in CURVE_COLUMNS}
            row.update(world=w, level_MPa=level, stress_MPa=s, porosity_percent=porosity[k], particle_count=40 + 10 * k + w,
                       step=100 * k)
            for c in CURVE_COLUMNS:
                curves[c].append(row[c])
            sizes = np.geomspace(0.15, largest_mm, len(finer[k]))
            for d, f in zip(sizes, finer[k]):
                for c, v in zip(PSD_COLUMNS, (w, s, d, f)):
                    psd[c].append(v)
            for g, count in enumerate((40 - 5 * k - w, 10 * k + 2 * w)):
                for c, v in zip(GENERATION_COLUMNS, (w, s, g, count)):
                    generations[c].append(v)
    for name, table, columns in (("curves.csv", curves, CURVE_COLUMNS), ("psd.csv", psd, PSD_COLUMNS),
                                 ("generations.csv", generations, GENERATION_COLUMNS)):
        atomic_write_text(path / name, table_csv({c: np.array(v) for c, v in table.items()}, columns))
    run = {"world_names": [s["name"] for s, *_ in worlds]}
    if resolved:
        run["resolved"] = {"worlds": [s for s, *_ in worlds]}
    atomic_write_text(path / "run.json", json.dumps(run))
    return path


FINER = [[0.0, 10.0, 100.0]] * 3


def read_replica_curves(path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    labels = ("group", "pairs_compared")  # the text columns
    return {k: np.array([r[k] for r in rows]) if k in labels else np.array([float(r[k]) for r in rows]) for k in rows[0]}


@pytest.fixture
def replicas_and_other(tmp_path):
    """Three replicas (seeds 1-3, one a perturbed loading) and a world without breakage."""
    worlds = [(world_scenario("a", 1), [50.0, 45.0, 40.0], 0.7, FINER),
              (world_scenario("b", 2, loading__perturbation_seed=7), [52.0, 44.0, 41.0], 0.7, FINER),
              (world_scenario("c", 3), [54.0, 46.0, 45.0], 0.7, FINER),
              (world_scenario("off", 1, breakage__enabled=False), [50.0, 48.0, 47.0], 0.7, FINER)]
    return write_run(tmp_path / "reps", worlds)


def test_replicas_are_worlds_that_differ_only_in_name_seed_and_perturbation():
    assert replica_key(world_scenario("a", 1)) == replica_key(world_scenario("b", 9, loading__perturbation_seed=3))
    assert replica_key(world_scenario("a", 1)) != replica_key(world_scenario("a", 1, breakage__enabled=False))
    assert replica_key(world_scenario("a", 1)) != replica_key(world_scenario("a", 1, loading__target_stress_MPa=3.0))
    assert replica_key(None) is None


def test_band_mean_and_sd_are_numpys_at_each_level(replicas_and_other, tmp_path):
    """replica_curves.csv: the three replicas' mean and sample s.d. (n - 1) of every column at
    each level, by hand; the world without breakage a group of its own, its s.d. nan."""
    notes = []
    paths = report([replicas_and_other], tmp_path / "report", notes=notes, replicas="band")
    assert tmp_path / "report" / "replica_curves.csv" in paths
    table = read_replica_curves(tmp_path / "report" / "replica_curves.csv")
    groups = list(dict.fromkeys(table["group"]))
    assert groups == ["reps: a, b, c (n = 3)", "reps/off"], groups
    run = load_run_dir(replicas_and_other)
    members = np.array([run.world_table(w)["porosity_percent"] for w in range(3)])
    stresses = np.array([run.world_table(w)["stress_MPa"] for w in range(3)])
    ours = table["group"] == groups[0]
    np.testing.assert_array_equal(table["level_MPa"][ours], LEVELS)
    np.testing.assert_array_equal(table["replicas"][ours], 3)
    np.testing.assert_allclose(table["porosity_percent"][ours], [52.0, 45.0, 42.0], rtol=1e-9)
    np.testing.assert_allclose(table["porosity_percent_sd"][ours], [2.0, 1.0, np.std([40.0, 41.0, 45.0], ddof=1)], rtol=1e-9)
    np.testing.assert_allclose(table["porosity_percent_sd"][ours], members.std(axis=0, ddof=1), rtol=1e-9)
    np.testing.assert_allclose(table["stress_MPa"][ours], stresses.mean(axis=0), rtol=1e-9)
    alone = table["group"] == groups[1]
    np.testing.assert_allclose(table["porosity_percent"][alone], [50.0, 48.0, 47.0], rtol=1e-9)
    assert np.isnan(table["porosity_percent_sd"][alone]).all()


def test_a_level_not_every_replica_reached_is_left_off_and_named(tmp_path):
    """A replica that stopped at 1 MPa shortens its group to the levels all recorded, rather than
    leaving the survivors alone at 2 MPa, and the note says so."""
    worlds = [(world_scenario(n, s), [50.0, 45.0, 40.0], 0.7, FINER) for n, s in (("a", 1), ("b", 2))]
    path = write_run(tmp_path / "short", worlds, levels_per_world=[LEVELS, LEVELS[:2]])
    notes = []
    groups = group_replicas([load_run_dir(path)], notes)
    assert len(groups) == 1
    np.testing.assert_array_equal(groups[0].table["level_MPa"], LEVELS[:2])
    assert any("levels 2 MPa" in n and "left off" in n for n in notes), notes


def test_levels_equal_to_within_a_millionth_of_a_mpa_are_one_level(tmp_path):
    """A level written by another rounding (1.00000001) is the level 1:
    the group keeps all three levels, as the difference tables and snapshots match it
    (compaction.level_key), where exact matching had left 1 MPa off."""
    worlds = [(world_scenario(n, s), [50.0, 45.0, 40.0], 0.7, FINER) for n, s in (("a", 1), ("b", 2))]
    path = write_run(tmp_path / "rounded", worlds, levels_per_world=[LEVELS, LEVELS + np.array([0.0, 1e-8, 0.0])])
    notes = []
    groups = group_replicas([load_run_dir(path)], notes)
    assert len(groups) == 1 and not notes, notes
    np.testing.assert_array_equal(groups[0].table["level_MPa"], LEVELS)


def test_replicas_of_two_runs_are_one_group_and_worlds_of_unknown_scenario_stand_alone(tmp_path):
    one = write_run(tmp_path / "one", [(world_scenario("a", 1), [50.0, 45.0, 40.0], 0.7, FINER)])
    two = write_run(tmp_path / "two", [(world_scenario("a", 2), [52.0, 47.0, 42.0], 0.7, FINER)])
    bare = write_run(tmp_path / "bare", [(world_scenario("a", 3), [51.0, 46.0, 41.0], 0.7, FINER)], resolved=False)
    notes = []
    groups = group_replicas([load_run_dir(p) for p in (one, two, bare)], notes)
    assert [g.label for g in groups] == ["one/a, two/a (n = 2)", "bare/a"]
    np.testing.assert_allclose(groups[0].table["porosity_percent"], [51.0, 46.0, 41.0])
    assert groups[1].sd is None
    assert any("bare/a" in n and "nobody's replica" in n for n in notes), notes


def test_band_psd_averages_at_common_sieve_sizes(tmp_path):
    """Worlds sieved to different largest grains: each member's % finer interpolated in log
    diameter at the group's sizes (100 above its largest), then averaged."""
    finer = [[0.0, 20.0, 100.0]] * 3
    worlds = [(world_scenario("a", 1), [50.0, 45.0, 40.0], 0.6, finer), (world_scenario("b", 2), [50.0, 45.0, 40.0], 0.8, finer)]
    run = load_run_dir(write_run(tmp_path / "sieves", worlds))
    (group,) = group_replicas([run], [])
    sizes = np.unique(group.psd["diameter_mm"])
    np.testing.assert_allclose(sizes[[0, -1]], [0.15, 0.8])
    assert len(sizes) == 3
    first = group.psd["stress_MPa"] == group.table["stress_MPa"][0]
    by_hand = []
    for largest in (0.6, 0.8):
        own = np.geomspace(0.15, largest, 3)
        by_hand.append(np.interp(np.log(sizes), np.log(own), [0.0, 20.0, 100.0], left=0.0, right=100.0))
    np.testing.assert_allclose(group.psd["percent_finer"][first], np.mean(by_hand, axis=0), rtol=1e-9)
    np.testing.assert_allclose(group.psd["percent_finer_sd"][first], np.std(by_hand, axis=0, ddof=1), rtol=1e-9)
    generations = group.generations
    at = generations["stress_MPa"] == group.table["stress_MPa"][2]
    np.testing.assert_allclose(generations["count"][at], [(30 + 29) / 2, (20 + 22) / 2])


def test_band_figures_shade_mean_plus_minus_sd(replicas_and_other, tmp_path, monkeypatch):
    """porosity.png draws the group's mean and a band from mean - s.d. to mean + s.d. at each
    mean stress, its legend titled with what the band is; the PSD's bands too."""
    import matplotlib.collections

    import warpdem.report

    drawn = {}  # figure -> (the Porosity panel's (label, y) lines, its bands' vertices, its legend title, the suptitle)
    save = warpdem.report.save_figure_formats

    def keep(fig, path, dpi, formats):
        fig.canvas.draw()
        ax = next((a for a in fig.axes if a.get_title() == "Porosity"), None)
        if ax is not None:
            drawn["porosity"] = ([(line.get_label(), line.get_ydata()) for line in ax.get_lines()],
                                 [c.get_paths()[0].vertices for c in ax.collections
                                  if isinstance(c, matplotlib.collections.PolyCollection)],
                                 ax.get_legend().get_title().get_text())
        drawn[path.stem + " suptitle"] = fig._suptitle.get_text() if fig._suptitle else ""
        return save(fig, path, dpi, formats)

    monkeypatch.setattr(warpdem.report, "save_figure_formats", keep)
    report([replicas_and_other], tmp_path / "report", replicas="band")
    table = read_replica_curves(tmp_path / "report" / "replica_curves.csv")
    ours = table["replicas"] == 3
    lines, bands, legend_title = drawn["porosity"]
    (mean_drawn,) = [y for label, y in lines if label.startswith("reps: a, b, c")]
    np.testing.assert_allclose(mean_drawn, table["porosity_percent"][ours], rtol=1e-9)
    (vertices,) = bands  # the world without breakage, alone, has no band
    mean, sd, stress = table["porosity_percent"][ours], table["porosity_percent_sd"][ours], table["stress_MPa"][ours]
    for x, y in ((stress, mean - sd), (stress, mean + sd)):
        assert all(np.any(np.isclose(vertices[:, 0], xi) & np.isclose(vertices[:, 1], yi)) for xi, yi in zip(x, y))
    assert legend_title == "bands: mean ± 1 s.d. of the replicas"
    assert "bands: mean ± 1 s.d." in drawn["psd suptitle"]


def test_band_mode_of_worlds_that_are_no_ones_replicas_draws_them_as_lines(replicas_and_other, tmp_path):
    one = write_run(tmp_path / "single", [(world_scenario("a", 1), [50.0, 45.0, 40.0], 0.7, FINER)])
    notes = []
    report([one], tmp_path / "report", notes=notes, replicas="band")
    table = read_replica_curves(tmp_path / "report" / "replica_curves.csv")
    assert set(table["group"]) == {"single/a"} and np.isnan(table["porosity_percent_sd"]).all()
    with pytest.raises(ReportError, match="replicas: 'bands' is not one of lines, band"):
        report([one], tmp_path / "report", replicas="bands")


def test_band_mode_averages_the_difference_rates_of_replica_pairs(tmp_path):
    """Three packings each run with breakage and without: the report pairs each with its own
    (same seed) and, in band mode, gives the pairs' mean and s.d. of every difference rate at
    each level, by hand; the table opens difference_rates.md."""
    on = [[50.0, 45.0, 40.0], [52.0, 44.0, 41.0], [54.0, 46.0, 45.0]]
    off = [[50.0, 46.0, 42.0], [52.0, 45.0, 42.0], [54.0, 47.0, 46.0]]
    worlds = [(world_scenario(f"on{s}", s), p, 0.7, FINER) for s, p in zip((1, 2, 3), on)]
    worlds += [(world_scenario(f"off{s}", s, breakage__enabled=False), p, 0.7, FINER) for s, p in zip((1, 2, 3), off)]
    run = write_run(tmp_path / "pairs", worlds)
    paths = report([run], tmp_path / "report", replicas="band")
    assert tmp_path / "report" / "difference_rates_replicas.csv" in paths
    table = read_replica_curves(tmp_path / "report" / "difference_rates_replicas.csv")
    rates = 100.0 * (np.array(on) - np.array(off)) / np.array(on)  # a row per pair
    np.testing.assert_array_equal(table["pairs"], 3)
    np.testing.assert_allclose(table["stress_MPa"], LEVELS)
    np.testing.assert_allclose(table["porosity_difference_rate_percent"], rates.mean(axis=0), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(table["porosity_difference_rate_percent_sd"], rates.std(axis=0, ddof=1), rtol=1e-9, atol=1e-12)
    text = (tmp_path / "report" / "difference_rates.md").read_text()
    assert text.startswith("### Difference rate over 3 pairs of replicas (mean ± 1 s.d.): pairs/on1 / pairs/off1")
    # beside each level, the mean stress the pairs measured there with breakage and without (each
    # world of write_run measures a little above the level: 1.02, 1.03, ... times it)
    np.testing.assert_allclose(table["with_stress_MPa"], LEVELS * 1.03, rtol=1e-9)
    np.testing.assert_allclose(table["without_stress_MPa"], LEVELS * 1.06, rtol=1e-9)
    assert f"| 2 | 2.06 / 2.12 | {rates.mean(axis=0)[2]:+.2f} ± {rates.std(axis=0, ddof=1)[2]:.2f} % |" in text
    # what breakage_comparison.png draws of them: the pairs' mean with and without, and their s.d.
    from warpdem.difference import replica_rates, run_pair

    runs = [load_run_dir(run)]
    (group,) = replica_rates([run_pair(runs, (run, f"on{s}"), (run, f"off{s}")) for s in (1, 2, 3)])
    np.testing.assert_allclose(group.values["with_porosity_percent"][0], np.mean(on, axis=0), rtol=1e-12)
    np.testing.assert_allclose(group.values["without_porosity_percent"][1], np.std(off, axis=0, ddof=1), rtol=1e-12)
    report([run], tmp_path / "lines")  # world by world: no replica table
    assert not (tmp_path / "lines" / "difference_rates_replicas.csv").exists()


def test_band_mode_draws_a_panel_of_mean_rates_with_bands_for_pairs_of_replicas(tmp_path, monkeypatch):
    """difference_rates.png in band mode: the three pairs of replicas are one panel (they had
    been three), its porosity line the pairs' mean rate at each level and its band mean +- s.d.;
    a pair of no group keeps its own panel. World by world, a panel per pair."""
    import matplotlib.collections

    import warpdem.plots

    on = [[50.0, 45.0, 40.0], [52.0, 44.0, 41.0], [54.0, 46.0, 45.0]]
    off = [[50.0, 46.0, 42.0], [52.0, 45.0, 42.0], [54.0, 47.0, 46.0]]
    worlds = [(world_scenario(f"on{s}", s), p, 0.7, FINER) for s, p in zip((1, 2, 3), on)]
    worlds += [(world_scenario(f"off{s}", s, breakage__enabled=False), p, 0.7, FINER) for s, p in zip((1, 2, 3), off)]
    run = write_run(tmp_path / "pairs", worlds)
    drawn = {}
    save = warpdem.plots.save_figure_formats

    def keep(fig, path, dpi, formats):
        if path.stem == "difference_rates":
            panels = [a for a in fig.axes if a.get_visible() and a.get_title()]
            drawn[path.parent.name] = [(a.get_title(), {line.get_label(): line.get_ydata() for line in a.get_lines()},
                                        [c.get_paths()[0].vertices[:, 1] for c in a.collections
                                         if isinstance(c, matplotlib.collections.PolyCollection)]) for a in panels]
        return save(fig, path, dpi, formats)

    monkeypatch.setattr(warpdem.plots, "save_figure_formats", keep)
    report([run], tmp_path / "band", replicas="band")
    report([run], tmp_path / "lines")
    (title, lines, bands), = drawn["band"]
    assert title.startswith("3 pairs of replicas (mean ± 1 s.d.)"), title
    rates = 100.0 * (np.array(on) - np.array(off)) / np.array(on)
    np.testing.assert_allclose(lines["porosity"], rates.mean(axis=0), rtol=1e-9)
    spread = rates.std(axis=0, ddof=1)
    assert len(bands) == 1  # porosity alone: write_run's tables have no pore columns
    np.testing.assert_allclose([bands[0].min(), bands[0].max()], [(rates.mean(0) - spread).min(), (rates.mean(0) + spread).max()])
    assert len(drawn["lines"]) == 3 and not any(b for _, _, b in drawn["lines"])


def test_worlds_of_runs_with_other_model_settings_are_not_replicas(tmp_path):
    """Two runs of one scenario but for [run] check_interval (when the breaker cuts) or the pore
    voxel size were averaged as replicas; a run's name, snapshots or rerun setting do not matter."""
    def run_with(name, **settings):
        path = write_run(tmp_path / name, [(world_scenario("a", len(name)), [50.0, 45.0, 40.0], 0.7, FINER)])
        info = json.loads((path / "run.json").read_text())
        info["resolved"]["run"] = {"name": name, "check_interval": 100, "pore_voxel_size_mm": 0.0, "snapshots": True, **settings}
        atomic_write_text(path / "run.json", json.dumps(info))
        return load_run_dir(path)

    runs = [run_with("one"), run_with("two", snapshots=False), run_with("three", check_interval=50),
            run_with("four", pore_voxel_size_mm=0.05)]
    labels = [g.label for g in group_replicas(runs, [])]
    assert labels == ["one/a, two/a (n = 2)", "three/a", "four/a"], labels
