"""A grain's average stress tensor (Love-Weber) and the Eq. 1-3 criteria built on it (CPU)."""
import dataclasses

import numpy as np
import pytest

from helpers import make_sim
from warpdem.breakage import Breaker, BreakageParams, breakage_threshold_Pa, principal_stress_Pa
from warpdem.scene import BOTTOM_WALL, PLATEN_WALL
from warpdem.shapes import box_shape
from warpdem.types import MaterialParams

MM = 1e-3
A, B = 1.0 * MM, 0.6 * MM  # sides of the lower and upper cube


def _column():
    """Cube B (0.6 mm) on cube A (1 mm) on the bottom plate, squeezed by the fixed platen, no
    gravity, settled to rest: the same force F runs through the bottom, the pair contact and
    the platen, along z."""
    material = MaterialParams(pp_modulus_Pa=1e6, pw_modulus_Pa=1e6, pp_friction=0.0, pw_friction=0.0)
    overlap = 2e-6
    z_a = A / 2 - overlap
    z_b = A - 2 * overlap + B / 2
    sim = make_sim(
        [
            # the corners alone: the contact points are the cubes' vertices, h exactly known
            (box_shape([1, 1, 1], face_points=False), A, (0, 0, z_a), None, (0, 0, 0), (0, 0, 0)),
            (box_shape([1, 1, 1], face_points=False), B, (0, 0, z_b), None, (0, 0, 0), (0, 0, 0)),
        ],
        material,
        dt_safety=0.1,
    )
    sim.set_platen(0, height_m=z_b + B / 2 - overlap, velocity_m_s=0.0)
    sim.set_material(0, dataclasses.replace(material, local_damping=0.7))
    sim.step(6000)
    sim.set_material(0, material)
    sim.step(1)
    return sim


@pytest.fixture(scope="module")
def column():
    return _column()


def test_stress_tensor_of_grains_in_a_loaded_column(column):
    """sigma_zz = F h / V, h the height between a grain's two contact points (the cube's
    vertices on the plate and under the upper cube), every other component 0: for the upper cube
    h = its side, so sigma_zz = F / B^2 exactly the pressure on its faces (to 1e-6 of it)."""
    walls = column.wall_forces()[0]
    force = -walls[BOTTOM_WALL, 2]
    assert walls[PLATEN_WALL, 2] == pytest.approx(force, rel=1e-6)
    pos = column.positions()
    heights = np.array([pos[1, 2] - B / 2 - (pos[0, 2] - A / 2), B])
    expected = force * heights / np.array([A, B]) ** 3
    stress = column.grain_stresses()
    for grain in (0, 1):
        want = np.diag([0.0, 0.0, expected[grain]])
        np.testing.assert_allclose(stress[grain], want, atol=1e-6 * expected[grain], err_msg=f"grain {grain}")
    assert stress[1, 2, 2] == pytest.approx(force / B**2, rel=1e-6)


def test_principal_stress_criteria_eq_1_to_3(column):
    """Uniaxial stress s: Eq. 1 gives s, Eq. 2 s / 3, Eq. 3 sqrt(2) s / 3; and a rotated
    general tensor gives the same values as its diagonal form."""
    stress = column.grain_stresses()[1:2]
    s = stress[0, 2, 2]
    assert principal_stress_Pa(stress, "max_principal")[0] == pytest.approx(s, rel=1e-9)
    assert principal_stress_Pa(stress, "mean_principal")[0] == pytest.approx(s / 3, rel=1e-6)
    assert principal_stress_Pa(stress, "octahedral_shear")[0] == pytest.approx(np.sqrt(2) * s / 3, rel=1e-6)
    principal = np.diag([30e6, 10e6, -4e6])
    rot = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    general = (rot @ principal @ rot.T)[None]
    assert principal_stress_Pa(general, "max_principal")[0] == pytest.approx(30e6)
    assert principal_stress_Pa(general, "mean_principal")[0] == pytest.approx(12e6)
    assert principal_stress_Pa(general, "octahedral_shear")[0] == pytest.approx(np.sqrt(20**2 + 14**2 + 34**2) * 1e6 / 3)
    with pytest.raises(ValueError, match="criterion must be one of"):
        principal_stress_Pa(general, "von_mises")


@pytest.mark.parametrize("criterion", ["max_principal", "mean_principal", "octahedral_shear"])
def test_tensor_criteria_break_just_over_the_threshold(criterion):
    """The upper cube, set to a strength 1e-6 above its Eq. 1-3 stress, stays whole; 1e-6 below,
    it (and only it) breaks in one check."""
    sim = _column()
    diameter = 2.0 * sim.model.grain_rows.equiv_radius[1]
    sigma = principal_stress_Pa(sim.grain_stresses()[1:2], criterion)[0]
    scale = breakage_threshold_Pa(diameter, 1.0, 3.0)  # threshold per Pa of sigma_lim0
    for factor, breaks in ((1 + 1e-6, False), (1 - 1e-6, True)):
        params = BreakageParams(enabled=True, sigma_lim0_Pa=sigma * factor / scale, criterion=criterion, min_fragment_diameter_m=0.05 * MM)
        breaker = Breaker([params], seed=3)
        if not breaks:
            assert breaker.check(sim) == []
            continue
        before = sim.model.grain_rows.volume.sum()
        events = breaker.check(sim)
        assert [e.row for e in events] == [1]
        assert sim.model.n_grains == 3
        assert sim.model.grain_rows.volume.sum() == pytest.approx(before, rel=1e-12)
        return


def test_static_fatigue_breaks_a_held_grain_after_charles_time():
    """The upper cube held at 80 % of its strength (n = 5, t_ref = 1 ms) breaks after
    t_ref (1 - r) / r^n = 0.61 ms of sample time, to one check interval; without fatigue it
    never does."""
    ratio, n, t_ref = 0.8, 5.0, 1e-3
    for fatigue in (True, False):
        sim = _column()
        diameter = 2.0 * sim.model.grain_rows.equiv_radius[1]
        sigma = sim.data.max_force.numpy()[1] / diameter**2
        sigma_lim0 = sigma / ratio / breakage_threshold_Pa(diameter, 1.0, 3.0)
        params = BreakageParams(enabled=True, sigma_lim0_Pa=sigma_lim0, min_fragment_diameter_m=0.05 * MM,
                                fatigue_time_s=t_ref if fatigue else 0.0, fatigue_exponent=n)
        breaker = Breaker([params], seed=1)
        start = sim.data.time.numpy()[0]
        breaker.check(sim)
        expected = t_ref * (1 - ratio) / ratio**n
        while not breaker.events and sim.data.time.numpy()[0] - start < 2 * expected:
            sim.step(100)
            breaker.check(sim)
        if fatigue:
            interval = 100 * sim.dt[0]
            assert [e.row for e in breaker.events] == [1]
            assert expected <= sim.data.time.numpy()[0] - start < expected + interval + 1e-12
        else:
            assert breaker.events == []
