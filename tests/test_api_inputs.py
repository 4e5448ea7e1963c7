"""The lower-level API refuses what cannot be meant, naming the argument, and records what it
did (a review by a user scripting their own protocols: each of these had been accepted, had
failed deep inside, or had gone unrecorded)."""
import numpy as np
import pytest
from helpers import OPEN_BOX, make_sim

import warpdem
from warpdem.scene import SceneBuilder
from warpdem.shapes import sphere_shape
from warpdem.types import Container, MaterialParams

CUP = Container("cylinder", height_m=7e-3, diameter_m=10e-3)


def _builder():
    b = SceneBuilder()
    return b, b.add_world(CUP, MaterialParams()), b.add_shape(sphere_shape(1))


@pytest.mark.parametrize("arguments, words", [
    ({"pos": [[0.0, 0.0, -1e-3]]}, "grain 0 at (0, 0, -0.001) m is outside its cylinder"),
    ({"pos": [[20e-3, 0.0, 1e-3]]}, "grain 0 at (0.02, 0, 0.001) m is outside its cylinder"),
    ({"pos": [[2.0, 3.0, 1.0]]}, "positions are in metres"),  # mm given for m
    ({"pos": [[0.0, 0.0, np.nan]]}, "pos of grain 0 is not finite"),
    ({"pos": [[0.0, 1e-3], [0.0, 2e-3]]}, "pos must be 2 x 3 values for 2 grains, got shape (2, 2)"),
    ({"pos": [[0.0, 0.0, 1e-3], [0.0, 2e-3, 1e-3]], "scale_m": [1e-3, 1e-3, 1e-3]}, "scale_m must be 2 values for 2 grains"),
    ({"quat": [[0.0, 0.0, 0.0, 0.0]]}, "quat of grain 0 is zero"),
    ({"world": 3}, "unknown world 3 (the scene has 1: add_world first)"),
    ({"scale_m": 0.6}, "grain 0 of scale_m 0.6 is 0.6277 m across, over ten times its cylinder's width (0.01 m; scale_m is in"),  # mm for m
])
def test_scene_builder_names_a_bad_grain(arguments, words):
    b, w, shape = _builder()
    given = {"world": w, "shape": shape, "scale_m": 1e-3, "pos": [[0.0, 0.0, 1e-3]], **arguments}
    with pytest.raises(ValueError) as err:
        b.add_grains(given.pop("world"), given.pop("shape"), given.pop("scale_m"), given.pop("pos"), **given)
    assert words in str(err.value)


def test_a_grain_that_fits_its_container_by_its_width_is_taken():
    """A 1 mm cube in a 1.2 mm box, and a 3 x 1 x 1 mm rod in a 5 x 2 mm box: their bounding
    spheres are wider than the box, the grains are not (a check on the bounding sphere alone
    had refused both, and the benchmarks' one-grain lattices)."""
    from warpdem.shapes import box_shape

    for size, box in (([1, 1, 1], (1.2e-3, 1.2e-3)), ([3, 1, 1], (5e-3, 2e-3))):
        b = SceneBuilder()
        w = b.add_world(Container("box", height_m=5e-3, size_x_m=box[0], size_y_m=box[1]), MaterialParams())
        b.add_grains(w, b.add_shape(box_shape(size)), 1e-3, [[0.0, 0.0, 0.6e-3]])
        assert b.finalize("cpu")[0].n_grains == 1


def test_no_grains_of_a_shape_is_no_error():
    """A mask that chose no grain of a shape adds none (the checks had failed on reshaping)."""
    b, w, shape = _builder()
    b.add_grains(w, shape, np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)))
    b.add_grains(w, shape, 1e-3, [[0.0, 0.0, 1e-3]])
    assert b.finalize("cpu")[0].n_grains == 1


def test_two_grains_in_one_place_are_refused():
    b, w, shape = _builder()
    b.add_grains(w, shape, 1e-3, [[0.0, 0.0, 1e-3], [0.0, 0.0, 1e-3]])
    with pytest.raises(ValueError, match="grains 0 and 1 of world 0 are 0 m apart, one almost inside the other"):
        b.finalize("cpu")


@pytest.mark.parametrize("params, words", [
    ({"pp_friction": -0.5}, "MaterialParams pp_friction: must be finite and >= 0, got -0.5"),
    ({"damping_ratio": 5.0}, "MaterialParams damping_ratio: must be finite and >= 0 and <= 1, got 5.0"),
    ({"pp_modulus_Pa": 0.0}, "MaterialParams pp_modulus_Pa: must be finite and > 0"),
])
def test_a_contact_law_out_of_range_is_refused(params, words):
    with pytest.raises(ValueError) as err:
        MaterialParams(**params)
    assert words in str(err.value)


def test_simulation_controls_name_a_bad_world_or_value():
    sim = make_sim([(sphere_shape(1), 1e-3, (0.0, 0.0, 0.01), None, (0, 0, 0), (0, 0, 0))], container=OPEN_BOX)
    for call, words in [
        (lambda: sim.step(-5), "Simulation.step: n must be a whole number of steps >= 0, got -5"),
        (lambda: sim.set_time_step(0, -1e-7), "Simulation.set_time_step: dt_s must be finite and > 0"),
        (lambda: sim.set_platen(5, height_m=1e-3), "Simulation.set_platen: no world 5 (worlds 0 to 0)"),
        (lambda: sim.set_gravity(-1, (0, 0, -9.81)), "Simulation.set_gravity: no world -1"),
        (lambda: sim.freeze(2), "Simulation.freeze: no world 2"),
        (lambda: sim.set_servo(5, 1e6), "Simulation.set_servo: no world 5"),
        (lambda: sim.set_platen(0, height_m=0.0), "height_m must be > 0"),
        (lambda: sim.add_grains(0, 0, 1e-3, [[1.0, 1.0, 3.0]], [[0, 0, 0, 1]]), "grain 0 at (1, 1, 3) m is outside its box"),
    ]:
        with pytest.raises(ValueError) as err:
            call()
        assert words in str(err.value)
    assert sim.data.step == 0


def test_contacts_are_the_last_steps_from_both_sides():
    """Simulation.contacts(): two spheres pressed together give one contact from each side,
    the forces opposite (a read of every slot with a partner had picked up stale rows)."""
    shape = sphere_shape(1)
    r = 0.5e-3 * shape.bound_radius * 2 - 5e-6
    sim = make_sim([(shape, 1e-3, (-r / 2 - 1e-6, 0, 0.01), None, (0, 0, 0), (0, 0, 0)),
                    (shape, 1e-3, (r / 2 + 1e-6, 0, 0.01), None, (0, 0, 0), (0, 0, 0))], container=OPEN_BOX)
    sim.step(3)
    c = sim.contacts()
    assert sorted(zip(c["grain"], c["partner"])) == [(0, 1), (1, 0)]
    np.testing.assert_allclose(c["force_N"][0], -c["force_N"][1], rtol=1e-12)
    assert np.linalg.norm(c["force_N"][0]) > 0


def test_a_result_names_an_unknown_world():
    result = warpdem.compaction.CompactionResult({"world": np.array([0, 0]), "stress_MPa": np.array([0.1, 1.0])}, ["cup"])
    np.testing.assert_array_equal(result.world("cup")["stress_MPa"], [0.1, 1.0])
    with pytest.raises(KeyError, match="no world 5 \\(worlds: cup\\)"):
        result.world(5)


def test_the_readmes_lower_level_snippet_runs():
    """The README's own-protocol example, as written (it had used names it never defined), does
    what its comments say: the sphere on the block carries its weight within 1e-6 after the 2000
    steps, as one contact seen from both sides (it had shown no contact at all)."""
    import re
    from pathlib import Path

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    section = readme[readme.index("## Python API"): readme.index("## Scenarios")]
    snippet = re.findall(r"```python\n(.*?)```", section, re.S)[1]
    scope = {}
    exec(compile(snippet, "README.md", "exec"), scope)
    sim = scope["sim"]
    assert sim.data.step == 2000 and len(sim.positions()) == 3
    contacts = sim.contacts()
    assert sorted(contacts["grain"].tolist()) == [0, 1]  # block and sphere, each way
    weight = sim.model.grain_rows.mass[1] * 9.81
    np.testing.assert_allclose(np.abs(contacts["force_N"][:, 2]), weight, rtol=1e-6)


def test_run_json_records_the_contact_law_a_user_changed_by_hand():
    """A contact law changed through the API (Simulation.set_material) between checks is the
    one a run's facts report at the end, not the scenario's (run.json had kept the scenario's)."""
    import dataclasses

    from warpdem.compaction import Compaction
    from warpdem.sample import build_simulation
    from warpdem.scenario import load_scenario

    scenario = load_scenario("examples/tiny_cup.toml")
    sim = build_simulation(scenario, "cpu")
    compaction = Compaction(sim, scenario)
    assert compaction.result().info["worlds"][0]["contact_law_at_end"]["pp_friction"] == 0.5
    sim.set_material(0, dataclasses.replace(sim.model.materials[0], pp_friction=0.1))
    assert compaction.result().info["worlds"][0]["contact_law_at_end"]["pp_friction"] == 0.1


def test_the_cli_says_a_warning_as_its_other_messages(monkeypatch, capsys):
    """A warning raised under a command reads 'warning: ...' on stderr, as the CLI's own notes
    do, not Python's 'path/to/warpdem/x.py:81: UserWarning:' and the source line that raised it
    (resume --target-stress-MPa's about a world that does not load on read so)."""
    import warnings

    from warpdem import cli

    def warns(args):
        warnings.warn("target stress 2 MPa: bad (failed: ...) did not reach its target", stacklevel=2)
        return 0

    monkeypatch.setattr(cli, "cmd_plot", warns)
    assert cli.main(["plot", "somewhere"]) == 0
    err = capsys.readouterr().err
    assert err == "warning: target stress 2 MPa: bad (failed: ...) did not reach its target\n"
