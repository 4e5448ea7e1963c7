"""Breakage by sphere replacement, the method the paper improves on (CPU)."""
import numpy as np
import pytest

from helpers import TINY_CUP, make_sim
from warpdem.api import run_scenario
from warpdem.breakage import INSCRIBED_RATIO, Breaker, BreakageParams
from warpdem.scenario import parse_scenario
from warpdem.shapes import sphere_shape

MM = 1e-3
D = 0.65 * MM


@pytest.mark.parametrize("count", [2, 3, 4])
def test_replaced_grain_becomes_inscribed_spheres_moving_with_it(count):
    """A moving, spinning sphere grain resting on the plate, over its strength: ``count`` spheres
    whose bounding spheres are tangent to each other and inside the parent's insphere (no new
    overlap, to 1e-12 m), each moving with the parent's rigid motion, one generation on, and
    exactly the expected solid volume lost."""
    shape = sphere_shape(1)
    vel, omega = np.array([0.01, -0.02, 0.0]), np.array([50.0, 20.0, -30.0])
    sim = make_sim([(shape, D, (0, 0, 0.5 * D * shape.bound_radius / shape.equivalent_diameter - 1e-7), None, vel, omega)],
                   gravity=(0, 0, -9.81))
    sim.step(1)
    pos, v, w = sim.positions()[0], sim.velocities()[0], sim.angular_velocities()[0]
    parent = sim.model.grain_rows
    parent_uid, volume, inner = int(parent.uid[0]), parent.volume[0], D * shape.plane_offsets.min()
    breaker = Breaker([BreakageParams(enabled=True, sigma_lim0_Pa=1.0, method="replace", replacement_spheres=count)], seed=2)
    events = breaker.check(sim)
    assert len(events) == 1 and len(events[0].new_rows) == count - 1
    rows = sim.model.grain_rows
    assert sim.model.n_grains == count
    centres, child_bound = sim.positions(), rows.bound_radius
    assert np.all(np.linalg.norm(centres - pos, axis=1) + child_bound <= inner + 1e-12)
    np.testing.assert_allclose(child_bound, INSCRIBED_RATIO[count] * inner, rtol=1e-12)
    gaps = np.linalg.norm(centres[:, None] - centres[None], axis=2) - 2 * child_bound[0]
    assert gaps[np.triu_indices(count, 1)].min() >= -1e-12
    np.testing.assert_allclose(sim.velocities(), v + np.cross(w, centres - pos), rtol=1e-12)
    np.testing.assert_allclose(sim.angular_velocities(), np.tile(w, (count, 1)), rtol=1e-12)
    assert np.all(rows.generation == 1) and np.all(rows.original == 0) and np.all(rows.parent == parent_uid)
    child_volume = shape.volume * (INSCRIBED_RATIO[count] * inner / shape.bound_radius) ** 3
    assert rows.volume.sum() == pytest.approx(count * child_volume, rel=1e-12)
    assert rows.volume.sum() < (1.0 - {2: 0.75, 3: 0.70, 4: 0.64}[count]) * volume


@pytest.mark.parametrize("count", [2, 3, 4])
def test_inscribed_spheres_put_one_centre_on_the_axis(count):
    """The first centre lies on ``axis`` (the force direction with ``plane = "force"``), the
    others at the pattern's angles to it: 180 degrees (pair), 120 (triangle), arccos(-1/3)
    (tetrahedron); all tangent and inside the unit sphere. The triangle had its first centre
    at right angles to the axis."""
    from warpdem.breakage import inscribed_offsets

    axis = np.array([0.2, -0.5, 0.84])
    centres = inscribed_offsets(count, axis, np.random.default_rng(0))
    cos = centres @ axis / (np.linalg.norm(centres, axis=1) * np.linalg.norm(axis))
    others = {2: -1.0, 3: -0.5, 4: -1.0 / 3.0}[count]
    np.testing.assert_allclose(cos, [1.0] + [others] * (count - 1), atol=1e-12)
    radius = INSCRIBED_RATIO[count]
    np.testing.assert_allclose(np.linalg.norm(centres, axis=1) + radius, 1.0, rtol=1e-12)
    gaps = np.linalg.norm(centres[:, None] - centres[None], axis=2)[np.triu_indices(count, 1)]
    np.testing.assert_allclose(gaps.min(), 2.0 * radius, rtol=1e-12)


def test_grain_whose_spheres_would_be_too_small_stays_whole():
    shape = sphere_shape(1)
    sim = make_sim([(shape, D, (0, 0, 0.5 * D - 1e-6), None, (0, 0, 0), (0, 0, 0))], gravity=(0, 0, -9.81))
    sim.step(1)
    breaker = Breaker([BreakageParams(enabled=True, sigma_lim0_Pa=1.0, method="replace", min_fragment_diameter_m=0.31 * MM)])
    assert breaker.check(sim) == [] and breaker.refused == 1 and sim.model.n_grains == 1


TWO_METHODS = TINY_CUP + """
[breakage]
enabled = true
sigma_lim0_MPa = 3.0
min_fragment_diameter_mm = 0.2
[[world]]
name = "cut"
seed = 3
[[world]]
name = "replace"
seed = 3
breakage.method = "replace"
"""


def test_cut_and_replacement_side_by_side():
    """One packing, two worlds: cutting keeps the solid volume to 1e-9; replacement loses
    solid volume, and porosity (Eq. 7) is computed with what is left. Both worlds' grains stay
    in the cup and finite."""
    stronger_load = ["loading.target_stress_MPa=3.0", "loading.record_every_MPa=1.0"]
    result = run_scenario(parse_scenario(TWO_METHODS, overrides=stronger_load), device="cpu")
    sim = result.simulation
    rows = sim.model.grain_rows
    initial, final = result.info["solid_volume_m3"], result.info["final_solid_volume_m3"]
    assert final[0] == pytest.approx(initial[0], rel=1e-9)
    replaced = rows.world == 1
    broken_originals = np.unique(rows.original[replaced & (rows.generation > 0)])
    assert len(broken_originals) >= 3
    assert final[1] < initial[1]
    cut, rep = result.world(0), result.world(1)
    assert cut["particle_count"][-1] > 40 and rep["particle_count"][-1] > 40
    area = np.pi * (1.5 * MM) ** 2
    for c, volume in ((cut, final[0]), (rep, final[1])):
        assert c["porosity_percent"][-1] == pytest.approx(100 * (1 - volume / (area * c["platen_height_mm"][-1] * MM)), rel=1e-9)
    pos = sim.positions()
    assert np.all(np.isfinite(pos)) and np.all(np.hypot(pos[:, 0], pos[:, 1]) < 1.5 * MM) and np.all(pos[:, 2] > 0)
