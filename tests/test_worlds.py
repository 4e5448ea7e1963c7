"""Several samples in one state, and reproducibility (CPU)."""
import numpy as np
import pytest

from helpers import TINY_CUP as BASE
from warpdem.api import run_scenario
from warpdem.scenario import parse_scenario
from warpdem.simulation import Simulation
from warpdem.types import MaterialParams

WORLD_A = """
[[world]]
name = "a"
seed = 3
"""
WORLD_B = """
[[world]]
name = "b"
seed = 4
container.kind = "box"
container.size_x_mm = 3.0
container.size_y_mm = 2.6
contact.friction = 0.3
grains.diameter_max_mm = 0.65
"""


def _run(text):
    result = run_scenario(parse_scenario(text), device="cpu")
    return result, result.simulation


@pytest.fixture(scope="module")
def combined():
    return _run(BASE + WORLD_A + WORLD_B)


def test_two_worlds_in_one_state_match_each_run_alone(combined):
    """Different seeds, containers (cylinder, box), grain sizes and friction in one state give, per world, the
    same curves and final grain positions as each world run alone (to 1e-12 relative: the
    pair sums run in the same order, the time steps are per world)."""
    both, sim_both = combined
    rows = sim_both.model.grain_rows
    for w, text in enumerate((WORLD_A, WORLD_B)):
        alone, sim_alone = _run(BASE + text)
        in_both = both.world(w)
        single = alone.world(0)
        assert len(single["stress_MPa"]) >= 3
        for column in ("stress_MPa", "porosity_percent", "axial_strain", "platen_height_mm"):
            np.testing.assert_allclose(in_both[column], single[column], rtol=1e-12, err_msg=column)
        np.testing.assert_allclose(sim_both.positions()[rows.world == w], sim_alone.positions(), rtol=1e-12, atol=1e-15)
    # and the worlds really differ
    assert not np.allclose(both.world(0)["porosity_percent"][:3], both.world(1)["porosity_percent"][:3])


def test_same_seed_same_result():
    first, sim1 = _run(BASE + WORLD_A)
    second, sim2 = _run(BASE + WORLD_A)
    for column, values in first.curves.items():
        np.testing.assert_array_equal(values, second.curves[column], err_msg=column)
    np.testing.assert_array_equal(sim1.positions(), sim2.positions())


def test_grains_stay_in_their_containers(combined):
    _, sim = combined
    pos, rows = sim.positions(), sim.model.grain_rows
    a, b = pos[rows.world == 0], pos[rows.world == 1]
    assert np.all(np.hypot(a[:, 0], a[:, 1]) < 1.5e-3)
    assert np.all(np.abs(b[:, 0]) < 1.5e-3) and np.all(np.abs(b[:, 1]) < 1.3e-3)
    assert np.all(pos[:, 2] > 0) and np.all(pos[:, 2] < sim.platen_height()[rows.world])


def test_breakage_in_one_world_while_another_deposits():
    """Two worlds with weak grains (2 MPa at D0) and different deposition times: the one that
    loads first breaks grains while the other is still depositing; each world keeps its own
    solid volume to 1e-9 and its fragments (the second with Weibull-random strengths)."""
    weak = "\n[breakage]\nenabled = true\nsigma_lim0_MPa = 2.0\nmin_fragment_diameter_mm = 0.2\n"
    slow = WORLD_B + 'deposition.rest_velocity_m_s = 0.005\nbreakage.strength = "weibull"\n'
    result, sim = _run(BASE + weak + WORLD_A + slow)
    rows = sim.model.grain_rows
    info = result.info["worlds"]
    assert info[0]["deposition_time_s"] != info[1]["deposition_time_s"]
    for w in (0, 1):
        c = result.world(w)
        assert c["particle_count"][-1] > 40
        assert abs(rows.volume[rows.world == w].sum() - result.info["solid_volume_m3"][w]) < 1e-9 * result.info["solid_volume_m3"][w]
        assert np.all(rows.original[rows.world == w] >= 0)


def test_wall_time_limit_stops_every_world_and_keeps_the_run(tmp_path):
    """A run that hits ``[run] max_wall_time_s`` ends each world where it stands, says so in the
    status, and still writes a complete run directory."""
    scenario = parse_scenario(BASE + WORLD_A + WORLD_B, overrides=["run.max_wall_time_s=1e-6"])
    result = run_scenario(scenario, device="cpu", out_dir=tmp_path / "run")
    assert [w["status"] for w in result.info["worlds"]] == ["stopped while depositing: wall time limit of 1e-06 s"] * 2
    assert (tmp_path / "run" / "run.json").exists() and (tmp_path / "run" / "curves.csv").exists()


@pytest.mark.parametrize("frozen_steps", [400, 401])
def test_a_frozen_world_is_skipped_and_resumes_as_if_it_had_not_waited(frozen_steps):
    """A world that has reached its target is frozen (time step 0). Its pairs are then no
    candidates (the step's pair list stays empty), 400 or 401 steps past it leave its state,
    contacts and forces bitwise as they were (an odd count reads the other contact table, which
    the frozen steps carried over), and started again after them it moves bitwise as a copy
    started at once (kernels/forces.py's docstring). In one state, a world that finished first
    does not change the others either (test_two_worlds_in_one_state_match_each_run_alone)."""
    (_, waited), (_, at_once) = _run(BASE + WORLD_A), _run(BASE + WORLD_A)

    def state(sim):
        d = sim.data
        read = d.contacts[d.step % 2]  # the table the next step reads
        count = read.count.numpy()
        listed = np.arange(read.partner.shape[1])[None, :] < count[:, None]  # the slots ever read

        def slots(a):
            return np.where(listed.reshape(listed.shape + (1,) * (a.ndim - 2)), a, 0)

        return [sim.positions(), sim.orientations(), sim.velocities(), d.angular_momentum.numpy(), sim.angular_velocities(),
                slots(read.partner.numpy()),
                slots(read.shear.numpy()), slots(read.roll.numpy()), count, slots(d.contact_force.numpy()), d.force.numpy(),
                d.wall_shear.numpy(), d.max_force.numpy(), d.wall_force_last.numpy()]

    before = state(waited)
    assert before[8].sum() > 0  # contacts to keep
    waited.report()
    waited.step(frozen_steps)
    held = waited.report()  # the platen bears what it bore when the world froze
    assert int(waited.data.pair_count.numpy()[0]) == 0
    for now, then in zip(state(waited), before):
        np.testing.assert_array_equal(now, then)
    top = waited.model.platen_table.wall.numpy()[0]
    area = waited.model.containers[0].bottom_area_m2
    assert held.platen_stress_Pa[0] == pytest.approx(before[-1][0, top, 2] / area, rel=1e-12) and held.platen_stress_Pa[0] > 1e5
    for sim in (waited, at_once):
        sim.freeze(0, frozen=False)
        sim.step(300)
    assert int(waited.data.pair_count.numpy()[0]) > 0
    for a, b in zip(state(waited), state(at_once)):
        np.testing.assert_array_equal(a, b)


def test_a_world_without_grains_stands_until_it_has_some():
    """A world built empty gets time step 0 (an infinite one made its platen NaN for good): its
    clock and platen stand, a stress servo on it is refused by name, and once grains are added
    it steps like any world."""
    from helpers import one_grain_and_an_empty_world

    sim, full, empty = one_grain_and_an_empty_world()
    assert sim.dt[full] > 0.0 and sim.dt[empty] == 0.0
    with pytest.raises(ValueError, match="world 1 has no grains"):
        sim.set_servo(empty, 1e5)
    sim.step(10)
    assert np.all(np.isfinite(sim.platen_height())) and sim.data.time.numpy()[empty] == 0.0
    sim.add_grains(empty, 0, 5e-4, [[0.0, 0.0, 1e-3]], [[0.0, 0.0, 0.0, 1.0]])  # the one template
    sim.step(10)
    assert sim.dt[empty] == sim.dt[full] and sim.data.time.numpy()[empty] == pytest.approx(10 * sim.dt[empty], rel=1e-12)
    assert np.all(np.isfinite(sim.platen_height())) and np.all(np.isfinite(sim.positions()))


def test_a_grain_put_into_a_world_that_then_freezes_keeps_its_spin_bitwise():
    """A cut and the freeze at one check (the world's last level reached as its grain broke):
    the fragment is put with the parent's omega and L = R I R^T omega from the host, and a frozen
    step had worked omega out again from L, which R I^-1 R^T only rounds back (2.7e-15 here,
    4.5e-12 rad/s in a cup), so a world loaded on later went on from another spin. Now a frozen
    world's omega stays as put, for an anisotropic grain too."""
    from warpdem.scene import SceneBuilder
    from warpdem.shapes import sand_grain_shape
    from warpdem.types import Container

    rng = np.random.default_rng(0)
    box = Container("box", height_m=1e-2, size_x_m=1e-2, size_y_m=1e-2)
    b = SceneBuilder()
    shape = b.add_shape(sand_grain_shape(rng))  # principal moments all different
    world = b.add_world(box, MaterialParams(), 2650.0, (0.0, 0.0, 0.0))
    q = rng.normal(size=4)
    b.add_grains(world, shape, 5e-4, [[-3e-3, 0, 3e-3]], [q / np.linalg.norm(q)], [[0, 0, 0]], [[3.0, -2.0, 1.0]])
    sim = Simulation(*b.finalize("cpu"), 0.2)
    sim.step(5)
    rows = sim.add_grains(0, shape, 3e-4, [[2e-3, -2e-3, 3e-3]], [q / np.linalg.norm(q)], [[0, 0, 0]], [[3.0, -2.0, 1.0]])
    sim.freeze(0)
    put = sim.angular_velocities()[rows], sim.angular_momenta()[rows]
    sim.step(3)
    np.testing.assert_array_equal(sim.angular_velocities()[rows], put[0])
    np.testing.assert_array_equal(sim.angular_momenta()[rows], put[1])


def test_a_failed_world_stops_there_and_the_others_run_on_as_alone(tmp_path, capsys):
    """Of three worlds, one's state is made non-finite at its first loading check (a time step
    40 times its stable one), so it fails at the next, before its first level: it is frozen where it failed, its status says
    why, and the two others run to their target bit for bit as they do alone (a frozen world's
    rows take part in no contact, though its positions are no numbers). The run's tables are
    written, and the error, raised after them, names the world."""
    import json

    from warpdem.compaction import LOAD, WorldsFailed
    from warpdem.results import read_curves

    three = parse_scenario(BASE + WORLD_A + '\n[[world]]\nname = "broken"\nseed = 5\n' + WORLD_B)
    two = parse_scenario(BASE + WORLD_A + WORLD_B)

    def break_world_1(sim, states):
        if states[1].phase == LOAD and np.isfinite(sim.positions()[sim.model.grain_rows.world == 1]).all():
            sim.set_time_step(1, 40 * sim.dt[1])

    with pytest.raises(WorldsFailed) as raised:
        run_scenario(three, device="cpu", out_dir=tmp_path / "run", progress=break_world_1)
    assert str(raised.value).startswith("world 'broken': the state is no longer finite at step")
    assert str(raised.value).endswith(f"The other worlds ran to their end: their rows are in {tmp_path / 'run'}")
    written = read_curves(tmp_path / "run" / "curves.csv")
    status = [w["status"] for w in json.loads((tmp_path / "run" / "run.json").read_text())["worlds"]]
    assert status[0] == status[2] == "reached target" and status[1].startswith("failed: the state is no longer finite")
    assert sorted(set(written["world"].tolist())) == [0, 2]  # broken failed before its first level
    assert len(written["world"]) == len(raised.value.result.curves["world"])
    alone, beside = run_scenario(two, device="cpu").curves, raised.value.result.curves
    for w_three, w_two in ((0, 0), (2, 1)):
        for name in ("stress_MPa", "porosity_percent", "particle_count", "platen_height_mm", "time_s"):
            np.testing.assert_array_equal(beside[name][beside["world"] == w_three], alone[name][alone["world"] == w_two])


def test_a_run_whose_only_world_fails_writes_nothing_and_says_why(tmp_path, capsys):
    """The CLI, one world whose contacts are too soft (the platen reaches the bottom plate):
    exit 2, the world named, and no run directory left behind (nothing of the run to keep)."""
    from warpdem.cli import main

    out = tmp_path / "run"
    argv = ["run", "examples/tiny_cup.toml", "--out", str(out), "--device", "cpu", "--quiet", "--no-plots",
            "--set", "contact.particle_modulus_GPa=0.0005", "--set", "contact.wall_modulus_GPa=0.0005"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("warpdem: error: world 'tiny_cup': the platen reached the bottom plate") and "Traceback" not in err
    assert not out.exists()


def test_a_world_failing_after_its_first_snapshot_keeps_its_rows(tmp_path):
    """One world, run into a directory holding an earlier run, fails after its first level: its
    first snapshot had replaced the earlier run, so its rows are written (they had been lost with
    the earlier run, the directory left holding one snapshot), and WorldsFailed says so."""
    from warpdem.compaction import WorldsFailed
    from warpdem.results import read_curves

    out = tmp_path / "run"
    out.mkdir()
    (out / "curves.csv").write_text("world,stress_MPa\n0,9.0\n")  # the earlier run's

    def fail_after_first_level(sim, states):
        if states[0].next_level >= 1:
            sim.set_time_step(0, 40 * sim.dt[0])

    with pytest.raises(WorldsFailed) as raised:
        run_scenario(parse_scenario(BASE), device="cpu", out_dir=out, progress=fail_after_first_level)
    assert raised.value.written and str(raised.value).startswith("world 'tiny': the state is no longer finite")
    curves = read_curves(out / "curves.csv")
    assert curves["level_MPa"].tolist() == [0.1] and list((out / "snapshots").glob("*.h5"))
