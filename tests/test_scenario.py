"""Scenario validation: clear errors naming file, line and field; nothing written on failure."""
import numpy as np
import pytest

from warpdem.cli import main
from warpdem.scenario import ScenarioError, load_scenario, parse_scenario

GOOD = """[run]
name = "t"

[grains]
count = 10
"""


def test_defaults_are_the_papers_table_1():
    s = parse_scenario(GOOD)
    w = s.worlds[0]
    assert (w.contact.particle_modulus_GPa, w.contact.wall_modulus_GPa) == (1.0, 1.1)
    assert (w.contact.stiffness_ratio, w.contact.friction, w.contact.wall_friction, w.contact.damping_ratio) == (2.0, 0.5, 0.0, 0.5)
    assert w.grains.density_kg_m3 == 2650.0
    assert w.loading.platen_velocity_m_s == 0.05 and w.loading.initial_stress_MPa == 0.1


@pytest.mark.parametrize(
    "text, line, words",
    [
        (GOOD + "frction = 0.3\n", 6, "[grains] frction: unknown field"),
        (GOOD.replace("count = 10", "count = -3"), 5, "[grains] count: must be >= 1"),
        (GOOD.replace("count = 10", 'count = "many"'), 5, "[grains] count: must be int"),
        (GOOD + "\n[contact]\nfriction = nan\n", 8, "[contact] friction: must be a finite number, got nan"),
        (GOOD + "\n[container]\ndiameter_mm = inf\n", 8, "[container] diameter_mm: must be a finite number, got inf"),
        (GOOD + "\n[[world]]\nname = 'a'\n\n[[world]]\nname = 'a'\n", 11, "[[world]] name: 'a' is taken by world 1"),
        (GOOD + "\n[grains.sub]\nx = 1\n", 7, "[grains] sub: unknown field"),
        (GOOD + "\n[[world]]\ncontact.friction = -1\n", 8, "[contact] friction: must be >= 0"),
        (GOOD + "\n[loading]\ntarget_stress_MPa = 0.05\n", 8, "must exceed initial_stress_MPa"),
        # found by a review: no line, a misleading message, or a traceback from deep inside
        ("target_stress_MPa = 2.0\n" + GOOD, 1, "target_stress_MPa: a field outside any section: put it under [loading]"),
        (GOOD + "\n[[world]]\nname = 'a'\ncontact = {damping_ratio = 0.1, friction = -0.3}\n", 9, "[contact] friction: must be >= 0"),
        (GOOD + "\n[[world]]\nname = 'a'\nrun.seed = 3\n", 9, "[[world]] run: unknown"),
        (GOOD + 'distribution = "gaussian"\ndiameter_min_mm = 0.65\ndiameter_max_mm = 0.65\n', 8, "must exceed diameter_min_mm for"),
        (GOOD + 'distribution = "gaussian"\ndiameter_mean_mm = 6.5\n', 7, "diameter_mean_mm: must lie within diameter_min_mm-diameter_max_mm"),
        (GOOD + "\n[loading]\nrecord_every_MPa = 1e-12\n", 8, "record_every_MPa: 1e-12 MPa makes over 10,000 levels"),
        (GOOD.replace('name = "t"', 'name = "t"\npore_voxel_size_mm = 0.0001').replace("count = 10", "count = 1000"), 3,
         "[run] pore_voxel_size_mm: 0.0001 mm images world 't' in at least"),
        (GOOD.replace('name = "t"', 'name = "t"\nseed = 9223372036854775807'), 3, "[run] seed: must be <= 2147483647"),
        # a count given nowhere: the [grains] header's line (it had named the file alone)
        (GOOD.replace("count = 10\n", "diameter_min_mm = 0.6\n"), 4, "[grains] count: required"),
        # a new user's unit slips: diameters in metres, a stress in Pa
        (GOOD + "diameter_min_mm = 0.0006\ndiameter_max_mm = 0.00071\n", 7,
         "[grains] diameter_max_mm: 10 grains of at most 0.00071 mm would cover 5e-06 % of the container's floor (10 mm wide:"
         " [container] diameter_mm its default), far from one layer: the sizes are in mm"),
        (GOOD + "\n[[world]]\nname = 'a'\ngrains.diameter_max_mm = 0.001\ngrains.diameter_min_mm = 0.0006\n", 9,
         "10 grains of at most 0.001 mm would cover"),
        (GOOD + "\n[loading]\ntarget_stress_MPa = 20e6\n", 8, "[loading] target_stress_MPa: must be <= 1000.0, got 20000000.0"),
        (GOOD + "\n[container]\ndiameter_mm = 0.0045\n", 8,
         "[container] diameter_mm: 0.0045 mm is no wider than the grains ([grains] diameter_max_mm 0.71): sizes are in mm"),
        (GOOD + '\n[container]\nkind = "box"\nsize_x_mm = 5\nsize_y_mm = 0.005\n', 10, "[container] size_y_mm: 0.005 mm is no wider"),
        (GOOD.replace('name = "t"', 'name = "t"\nseed = 2147483647') + "\n[[world]]\nname = 'a'\n[[world]]\nname = 'b'\n", 3,
         "[run] seed: world 2's seed, 2147483647 + 1, would pass 2147483647"),
        # found by a review: sizes no device can hold ended in a MemoryError or Warp's "Failed to
        # allocate" traceback, or hung building the lattice
        (GOOD.replace("count = 10", "count = 100000000000000000000"), 5, "[grains] count: must be <= 100000000"),
        (GOOD.replace('name = "t"', 'name = "t"\ncontact_slots = 1000000000'), 3, "[run] contact_slots: must be <= 1024"),
        (GOOD.replace('name = "t"', 'name = "t"\ncheck_interval = 1000000000000'), 3, "[run] check_interval: must be <= 1000000"),
        # and a modulus typed in Pa, or so large that it overflowed in SI, named MaterialParams' pp_modulus_Pa
        (GOOD + "\n[contact]\nparticle_modulus_GPa = 1e300\n", 8, "[contact] particle_modulus_GPa: must be <= 10000.0"),
        (GOOD + "\n[contact]\nwall_modulus_GPa = 70e9\n", 8, "[contact] wall_modulus_GPa: must be <= 10000.0"),
    ],
)
def test_errors_name_the_line_and_field(tmp_path, text, line, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert f"bad.toml:{line}:" in str(err.value)
    assert words in str(err.value)


@pytest.mark.parametrize(
    "text, words",
    [
        # found by a review: TOML's own errors put the line at the end, "(at line 8, column 12)",
        # and a value or a section given twice named neither the field nor its first line
        (GOOD + "\n[loading]\ntarget_stress_MPa = 2.0\ntarget_stress_MPa = 3.0\n", "bad.toml:9: [loading] target_stress_MPa: given twice (first on line 8)"),
        (GOOD + "\n[grains]\nfriction = 0.3\n", "bad.toml:7: [grains]: declared twice (first on line 4)"),
        (GOOD + "\n[[world]]\ncontact.friction = 0.2\ncontact.friction = 0.3\n", "bad.toml:9: [[world]] contact.friction: given twice (first on line 8)"),
        (GOOD + "\n[loading\n", "bad.toml:7: not valid TOML: Expected ']' at the end of a table declaration (column 9)"),
        (GOOD + "\n[loading]\ntarget_stress_MPa = [2.0,\n", "bad.toml:8: not valid TOML: Invalid value at the end of the file"),
    ],
)
def test_toml_syntax_errors_name_the_line_first_and_a_field_given_twice(tmp_path, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert words in str(err.value)


def test_fine_grains_enough_for_a_layer_are_taken():
    """Silt-sized grains (4-8 um) in a 0.2 mm cup, and a single 1 mm grain in a 3 mm box (a
    crushing test): the unit-slip check refuses only grains too few and small to cover a
    thousandth of the floor."""
    silt = parse_scenario(GOOD + "diameter_min_mm = 0.004\ndiameter_max_mm = 0.008\n\n[container]\ndiameter_mm = 0.2\n")
    assert silt.worlds[0].grains.diameter_max_mm == 0.008
    one = parse_scenario(GOOD.replace("count = 10", "count = 1") + "diameter_min_mm = 1\ndiameter_max_mm = 1\n\n[container]\n"
                         'kind = "box"\nsize_x_mm = 3\nsize_y_mm = 3\n')
    assert one.worlds[0].grains.count == 1


def test_a_fine_interval_over_a_short_span_is_taken():
    """The limit on levels counts from the initial stress (39-40 MPa every 0.0005 MPa is 2,001
    levels, which it had refused as over 10,000 counted from 0)."""
    from warpdem.compaction import record_levels

    s = parse_scenario(GOOD + "\n[loading]\ninitial_stress_MPa = 39\ntarget_stress_MPa = 40\nrecord_every_MPa = 0.0005\n")
    levels = record_levels(s.worlds[0]) / 1e6
    assert len(levels) == 2001 and levels[0] == 39 and levels[-1] == 40


def test_a_file_that_is_not_utf8_text_is_named_and_a_bom_is_read(tmp_path):
    """A scenario saved with a byte-order mark (Windows editors) reads; one in another encoding
    names its line; a snapshot given by mistake is named as one (they had read 'not valid TOML'
    at line 1, and a codec's message without a file)."""
    (tmp_path / "bom.toml").write_bytes(b"\xef\xbb\xbf" + GOOD.encode())
    assert load_scenario(tmp_path / "bom.toml").run.name == "t"
    (tmp_path / "latin1.toml").write_bytes(GOOD.encode() + "# dépôt\n".encode("latin-1"))
    with pytest.raises(ScenarioError, match=r"latin1\.toml:6: not UTF-8 text \(byte 0xe9\): save the file as UTF-8"):
        load_scenario(tmp_path / "latin1.toml")
    (tmp_path / "step_0000000100.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(64))
    with pytest.raises(ScenarioError, match="an HDF5 file \\(a snapshot\\?\\), not a scenario: continue a snapshot with 'warpdem resume"):
        load_scenario(tmp_path / "step_0000000100.h5")


def test_a_value_a_set_gave_is_named_by_its_set_not_the_files_line(tmp_path):
    """A cross-field check names where each value came from: the --set that replaced the file's
    value (the error had named the file's line of the value the --set replaced), the file's line
    where the --set gave the other field, a world's own line before either."""
    path = tmp_path / "sand.toml"
    path.write_text(GOOD + "\n[loading]\ntarget_stress_MPa = 3.0\n")
    with pytest.raises(ScenarioError) as err:
        load_scenario(path, ["loading.target_stress_MPa=0.05"])
    assert str(err.value) == ("--set loading.target_stress_MPa=0.05: [loading] target_stress_MPa: must exceed initial_stress_MPa"
                              " (0.05 against 0.1, its default)")
    with pytest.raises(ScenarioError) as err:
        load_scenario(path, ["loading.initial_stress_MPa=5"])
    assert str(err.value).startswith(f"{path}:8: [loading] target_stress_MPa: must exceed initial_stress_MPa (3 against 5,"
                                     " from --set loading.initial_stress_MPa=5)")
    # a container set a million times too wide: the error on the grains names the --set (found by a review)
    with pytest.raises(ScenarioError, match=r"\(1e\+09 mm wide: \[container\] diameter_mm from --set container\.diameter_mm=1e9\)"):
        load_scenario(path, ["container.diameter_mm=1e9"])
    path.write_text(GOOD + "\n[[world]]\nloading.target_stress_MPa = 0.05\n")
    with pytest.raises(ScenarioError, match=r"sand\.toml:8: \[loading\] target_stress_MPa: must exceed"):
        load_scenario(path, ["loading.target_stress_MPa=3"])
    # a world's own value in an inline table: the file's, at its line
    path.write_text(GOOD + "\n[[world]]\nloading = { target_stress_MPa = 0.05 }\n")
    with pytest.raises(ScenarioError, match=r"sand\.toml:8: \[loading\] target_stress_MPa: must exceed"):
        load_scenario(path, ["loading.target_stress_MPa=3"])


def test_a_prior_outside_its_fields_values_is_refused_before_any_run():
    from warpdem.effects import EFFECTS, with_priors

    with pytest.raises(ScenarioError, match=r"prior for contact.wall_friction \(-1:0.5\), its low end: \[contact\] wall_friction:"
                                            r" must be >= 0.0, got -1.0"):
        with_priors(EFFECTS, {"contact.wall_friction": (-1.0, 0.5)})


def test_version_and_a_packing_print_briefly(capsys):
    from warpdem.cli import main
    from warpdem.geometry import Packing
    from warpdem.shapes import sphere_shape
    from warpdem.types import Container

    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.startswith("warpdem ")
    packing = Packing([sphere_shape(1)], np.zeros(3, int), np.full(3, 1e-3), np.zeros((3, 3)), np.tile([0.0, 0, 0, 1], (3, 1)),
                      np.zeros(3, int), np.arange(3), np.arange(3), Container(kind="cylinder", diameter_m=3e-3, height_m=5e-3), 4e-3)
    assert repr(packing) == "Packing(3 grains of 1 shapes, cylinder container, platen at 4 mm, nan MPa)"


def test_mesh_files_can_be_set_from_the_command_line(tmp_path):
    import trimesh

    for name in ("a.stl", "b.obj"):
        trimesh.creation.icosphere(1).export(tmp_path / name)
    (tmp_path / "sand.toml").write_text(GOOD)
    s = load_scenario(tmp_path / "sand.toml", ['grains.shape="mesh"', 'grains.mesh_files=["a.stl", "b.obj"]'])
    assert [p.rsplit("/", 1)[-1] for p in s.worlds[0].grains.mesh_files] == ["a.stl", "b.obj"]


def test_unknown_section_and_bad_toml(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(GOOD + "[contacts]\nfriction = 0.3\n")
    with pytest.raises(ScenarioError, match=r"bad.toml:6: unknown section \[contacts\]"):
        load_scenario(path)
    path.write_text("[run\nname = 1\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(path)


def test_cli_reports_error_without_traceback_and_writes_nothing(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace("count = 10", "count = 0"))
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--device", "cpu", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "bad.toml:5: [grains] count: must be >= 1" in err
    assert "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("error", [RuntimeError("Failed to allocate 160000000000 bytes on device 'cpu'"), MemoryError()])
def test_a_state_too_large_for_memory_is_said_so_without_traceback(tmp_path, capsys, monkeypatch, error):
    """Found by a review: a state within the fields' ranges but too large for the device ended
    in Warp's "Failed to allocate" (or numpy's MemoryError) traceback."""
    import warpdem.api

    def out_of_memory(*args, **kwargs):
        raise error

    monkeypatch.setattr(warpdem.api, "run_scenario", out_of_memory)
    path = tmp_path / "cup.toml"
    path.write_text(GOOD)
    assert main(["run", str(path), "--out", str(tmp_path / "run"), "--device", "cpu", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "warpdem: error: out of memory" in err and "does not fit the device's memory (cpu)" in err and "[grains] count" in err
    assert "Traceback" not in err


def test_every_shipped_scenario_parses():
    from pathlib import Path

    files = sorted((Path(__file__).resolve().parents[1] / "scenarios").glob("*.toml"))
    assert len(files) >= 4
    for path in files:
        scenario = load_scenario(path)
        assert scenario.worlds
    groups = {p.stem: load_scenario(p) for p in files if p.stem.startswith("group_")}
    assert [w.breakage.sigma_lim0_MPa for w in groups["group_A"].worlds] == [50.0, 52.5, 55.0, 57.5, 60.0]
    assert [w.breakage.weibull_modulus for w in groups["group_B"].worlds] == [1.0, 2.0, 3.0, 4.0, 5.0]


def test_overrides_replace_base_fields_and_worlds_still_override():
    text = GOOD + "\n[[world]]\nname = 'a'\n\n[[world]]\nname = 'b'\nloading.density_scale = 5.0\n"
    s = parse_scenario(text, overrides=["loading.density_scale=100", 'breakage.plane="force"', "run.seed=9"])
    assert [w.loading.density_scale for w in s.worlds] == [100.0, 5.0]
    assert s.worlds[0].breakage.plane == "force" and s.run.seed == 9
    assert s.overrides == ("loading.density_scale=100", 'breakage.plane="force"', "run.seed=9")


@pytest.mark.parametrize(
    "override, words",
    [
        ("loading.density_scale", "expected section.field=value"),
        ("load.density_scale=2", "unknown section 'load'"),
        ("loading.densty_scale=2", "[loading] densty_scale: unknown field"),
        ("loading.density_scale=-2", "[loading] density_scale: must be > 0"),
        ("breakage.plane=force", "is not a TOML value (quote strings)"),
        ("loading.target_stress_MPa=20MPa", "is not a TOML value (a number takes no unit: the field's name gives it)"),
        ("grains.diameter_max_mm=inf", "[grains] diameter_max_mm: must be a finite number"),
    ],
)
def test_bad_overrides_name_the_override(override, words):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(GOOD, overrides=[override])
    assert f"--set {override}" in str(err.value) and words in str(err.value)


def test_a_run_the_scaling_breaks_names_the_field_to_change_and_writes_nothing(tmp_path, capsys):
    """Partial density scaling to 1 ms (1,700 times the tiny cup's stable step, 0.58 us) makes every grain
    so heavy that the platen, at 0.25 m/s, runs through the sample: the error says what the
    scaling added and which field to lower, and no run directory is left behind."""
    out = tmp_path / "run"
    argv = ["run", "examples/tiny_cup.toml", "--out", str(out), "--device", "cpu", "--quiet",
            "--set", "loading.partial_density_scaling_time_step_s=1e-3"]
    assert main(argv) != 0
    err = capsys.readouterr().err
    assert "the platen reached the bottom plate" in err
    assert "inertial mass and" in err and "inertial moments to 40 grains" in err
    assert "[loading] partial_density_scaling_time_step_s" in err
    assert "Traceback" not in err
    assert not out.exists()


def test_a_run_that_cannot_hold_its_grains_names_the_fields(tmp_path, capsys):
    """Found by a review: grains too large for the container named no field; grains so soft
    that they overlapped by more than the pore space ran to the target and reported a porosity
    of -29 % as a success. Both now name the fields to change, and leave no run directory."""
    out = tmp_path / "run"
    base = ["run", "examples/tiny_cup.toml", "--out", str(out), "--device", "cpu", "--quiet", "--no-plots", "--set"]
    assert main([*base, "grains.diameter_min_mm=2.5", "--set", "grains.diameter_max_mm=2.8"]) == 2
    assert ("warpdem: error: --set grains.diameter_max_mm=2.8: world 'tiny_cup': container too small for grains of bounding"
            " diameter 3.48 mm: [grains] diameter_max_mm 2.8 (with lattice_gap 0.05) does not fit [container] diameter_mm 3"
            ) in capsys.readouterr().err  # named where the value came from: here the --set, else its line
    from pathlib import Path

    text = Path("examples/tiny_cup.toml").read_text().replace("[grains]\n", "[grains]\ndiameter_min_mm = 2.5\ndiameter_max_mm = 2.8\n", 1)
    (tmp_path / "big.toml").write_text(text)
    line = text.splitlines().index("diameter_max_mm = 2.8") + 1
    assert main(["run", str(tmp_path / "big.toml"), "--out", str(out), "--device", "cpu", "--quiet", "--no-plots"]) == 2
    assert f"big.toml:{line}: world 'tiny_cup': container too small" in capsys.readouterr().err
    assert main([*base, "contact.particle_modulus_GPa=1e-9"]) == 2
    err = capsys.readouterr().err
    assert "the grains overlap by more than the pore space" in err and "[contact] particle_modulus_GPa (now 1e-09)" in err, err
    assert "[loading] platen_velocity_m_s (now 0.25)" in err and "Traceback" not in err
    assert not out.exists()
    # a voxel fine enough for the grains' solid volume, too fine for the sample they make
    assert main([*base, "run.pore_voxel_size_mm=0.0032"]) == 2
    assert "[run] pore_voxel_size_mm: a voxel of 0.0032 mm makes 6e+08 voxels" in capsys.readouterr().err


def test_a_reference_state_well_above_its_level_is_noted(capsys):
    """The tiny cup's third packing recorded its 0.1 MPa reference at 0.24 MPa (a check passed it
    late), which sets H0 of the porosity and the zero of the strain, without a word."""
    import numpy as np

    from warpdem.cli import _note_a_late_reference

    _note_a_late_reference("s3", {"level_MPa": np.array([0.1, 0.5]), "stress_MPa": np.array([0.2395, 0.51])}, 100)
    out = capsys.readouterr().out
    assert "note: s3: the reference state, the first row (0.1 MPa), is at 0.239 MPa" in out and "check_interval = 100" in out
    _note_a_late_reference("s1", {"level_MPa": np.array([0.1]), "stress_MPa": np.array([0.113])}, 100)
    assert capsys.readouterr().out == ""
