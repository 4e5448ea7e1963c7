"""The neighbour list with a skin (kernels/neighbours.py): kept between rebuilds, it gives bitwise
the run that a list rebuilt at every step gives, through deposition, loading and breakage; and a
full contact row drops a pair from both grains' rows."""
import numpy as np
import pytest
import warp as wp
from helpers import TINY_CUP, make_sim

from warpdem.compaction import run_compaction
from warpdem.sample import build_simulation
from warpdem.scenario import parse_scenario
from warpdem.shapes import sphere_shape
from warpdem.simulation import NEIGHBOUR_SKIN, Simulation

# irregular grains that break, with rolling resistance, recorded graphs on the CPU
BREAKING = ['grains.shape="irregular"', "breakage.enabled=true", "breakage.sigma_lim0_MPa=3",
            "breakage.min_fragment_diameter_mm=0.3", "contact.rolling_friction=0.2"]


DEVICES = ["cpu"] + (["cuda:0"] if wp.get_cuda_device_count() > 0 else [])


def _run(neighbour_skin: float, device: str):
    scenario = parse_scenario(TINY_CUP, "tiny.toml", BREAKING + [f"run.neighbour_skin={neighbour_skin}"])
    sim = build_simulation(scenario, device)
    assert sim.neighbour_skin == neighbour_skin
    return sim, run_compaction(sim, scenario)


@pytest.mark.parametrize("device", DEVICES)
def test_a_list_kept_within_its_skin_misses_no_contact(device):
    """Skin 0 lists the pairs anew after every move; the default skin keeps the list while every
    grain is within half of it. Grains fall through many skins in the deposition (the list is
    rebuilt hundreds of times) and are cut in the loading: the runs must not differ in any bit.
    On CUDA the steps between checks replay a graph whose rebuild kernels test the flag
    themselves, and the rows' order varies from run to run: the physics must not depend on it."""
    (every_step, a), (skinned, b) = _run(0.0, device), _run(NEIGHBOUR_SKIN, device)
    assert a.info["breakage_events"] > 0 and b.info["steps"] == a.info["steps"]
    assert every_step.neighbour_builds() > 0.9 * a.info["steps"]
    assert 0 < skinned.neighbour_builds() < 0.2 * every_step.neighbour_builds()
    for column in a.curves:
        np.testing.assert_array_equal(b.curves[column], a.curves[column], err_msg=column)
    np.testing.assert_array_equal(skinned.positions(), every_step.positions())
    np.testing.assert_array_equal(skinned.angular_momenta(), every_step.angular_momenta())


FLIGHT_STEPS = 1200  # 1.2 mm of flight; contact after 6 skins, 0.3 mm


def _sphere_flying_at_another(device="cpu", neighbour_skin=NEIGHBOUR_SKIN, grid_when_flagged=True, graphs=False) -> Simulation:
    """A sphere at 1 m/s towards a resting one from 6 default skins apart (no gravity), 1 us
    steps, ready to step; ``grid_when_flagged`` False builds the hash grid at every step (CUDA's
    default), True only for a rebuild of the neighbour list (the CPU's)."""
    shape = sphere_shape(1)
    radius = 1e-3 * shape.bound_radius
    x = 2.0 * radius + 6.0 * NEIGHBOUR_SKIN * radius
    sim = make_sim([(shape, 1e-3, (x, 0.0, 0.01), None, (-1.0, 0, 0), (0, 0, 0)),
                    (shape, 1e-3, (0.0, 0.0, 0.01), None, (0, 0, 0), (0, 0, 0))], device=device)
    sim = Simulation(sim.model, sim.data, sim.dt_safety, graphs=graphs, neighbour_skin=neighbour_skin)
    sim._grid_when_flagged = grid_when_flagged
    sim.set_time_step(0, 1e-6)
    return sim


def test_a_grain_closing_in_from_past_the_skin_is_listed_in_time():
    """A sphere flies at 1 m/s at a resting one from 6 skins apart: the list, rebuilt each time
    it has moved half a skin, holds the pair before they touch, and the collision is bitwise
    the one with a list rebuilt at every step, whether the hash grid is built only for a
    rebuild (CPU) or at every step (CUDA)."""

    def collide(neighbour_skin, grid_every_step=False):
        sim = _sphere_flying_at_another(neighbour_skin=neighbour_skin, grid_when_flagged=not grid_every_step)
        sim.step(FLIGHT_STEPS)
        return sim

    every_step, skinned, grid_every_step = collide(0.0), collide(NEIGHBOUR_SKIN), collide(NEIGHBOUR_SKIN, True)
    assert skinned.velocities()[1, 0] < -0.1  # the resting sphere was hit
    for sim in (skinned, grid_every_step):
        np.testing.assert_array_equal(sim.positions(), every_step.positions())
        np.testing.assert_array_equal(sim.velocities(), every_step.velocities())
    assert every_step.neighbour_builds() == FLIGHT_STEPS
    assert 12 <= skinned.neighbour_builds() < FLIGHT_STEPS / 10  # at least one a half skin closed before contact


@pytest.mark.parametrize("device", DEVICES)
def test_a_grid_built_only_for_rebuilds_replays_the_same_steps(device):
    """The hash grid built only in a step that rebuilds the neighbour list (``wp.capture_if`` in
    the recorded graph: the CPU's way) or at every step (CUDA's default, since an H100 refused
    the conditional graph in the eighth session): the same collision, bitwise, replayed from
    graphs. On CUDA this says whether the conditional graph of a reserved grid instantiates."""

    def collide(grid_when_flagged):
        sim = _sphere_flying_at_another(device, grid_when_flagged=grid_when_flagged, graphs=True)
        for _ in range(FLIGHT_STEPS // 100):
            sim.step(100)
        return sim

    flagged, every_step = collide(True), collide(False)
    assert flagged.velocities()[1, 0] < -0.1  # the resting sphere was hit
    assert 0 < flagged.neighbour_builds() < FLIGHT_STEPS
    np.testing.assert_array_equal(flagged.positions(), every_step.positions())
    np.testing.assert_array_equal(flagged.velocities(), every_step.velocities())


def test_a_full_row_drops_the_pair_from_both_rows():
    """A sphere pressed by its 6 lattice neighbours with 4 contact slots: 2 pairs do not fit the
    centre's row, and neither grain of such a pair lists the other, so that no grain feels a
    force its partner does not."""
    shape = sphere_shape(1)
    offsets = [(0, 0, 0)] + [tuple(s * 0.97e-3 * (k == a) for k in range(3)) for a in range(3) for s in (-1, 1)]
    sim = make_sim([(shape, 1e-3, (x, y, 0.01 + z), None, (0, 0, 0), (0, 0, 0)) for x, y, z in offsets], contact_slots=4)
    sim.step(1)
    table = sim.data.contacts[1]  # the table the first step wrote
    partner, count = table.partner.numpy(), table.count.numpy()
    rows = [{int(p) for p in partner[i, : count[i]] if p >= 0} for i in range(7)]
    assert len(rows[0]) == 4 and sim.contact_overflow() == 2
    assert all((i in rows[j]) == (j in rows[i]) for i in range(7) for j in range(7))
    assert sum(len(r) for r in rows[1:]) == 4
    forces = sim.data.force.numpy()[:7]
    np.testing.assert_allclose(forces.sum(axis=0), 0.0, atol=1e-12 * np.abs(forces).max())


# two worlds that break, so that their appended fragments' rows interleave
TWO_WORLDS = '\n[[world]]\nname = "a"\nseed = 3\n\n[[world]]\nname = "b"\nseed = 4\n'


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("worlds", ["", TWO_WORLDS], ids=["one world", "two worlds"])
def test_every_pair_of_rows_lists_what_the_grid_lists(device, worlds):
    """The neighbour list rebuilt from every pair of rows of a world (CUDA's way while no world
    has more than ALL_PAIRS_ROWS rows) or from the hash grid: the same pairs, so the same run
    bitwise, through deposition, loading and breakage (fragments appended, in two worlds
    interleaved; 8 rows a thread, so several windows of rows whatever the realisation: the cup
    starts with 40 grains a world)."""

    def run(search):
        scenario = parse_scenario(TINY_CUP + worlds, "tiny.toml", BREAKING)
        sim = build_simulation(scenario, device)
        sim = Simulation(sim.model, sim.data, sim.dt_safety, graphs=True, neighbour_search=search)
        sim.all_pairs_tile = 8
        return sim, run_compaction(sim, scenario)

    (grid, a), (all_pairs, b) = run("grid"), run("all_pairs")
    assert grid.neighbour_search == "grid" and all_pairs.neighbour_search == "all_pairs"
    world = all_pairs.model.grain_rows.world
    assert a.info["breakage_events"] > 0 and np.bincount(world).min() > 4 * all_pairs.all_pairs_tile
    if worlds:  # rows of the two worlds interleave past the first deposit's
        assert np.any(np.diff(world) < 0)
    assert b.info["steps"] == a.info["steps"] and all_pairs.neighbour_builds() == grid.neighbour_builds()
    np.testing.assert_array_equal(all_pairs.positions(), grid.positions())
    np.testing.assert_array_equal(all_pairs.angular_momenta(), grid.angular_momenta())
