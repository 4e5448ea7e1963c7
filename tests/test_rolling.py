"""Rolling resistance (PFC rrlinear): analytic deceleration and angular momentum balance (CPU)."""
import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers import make_sim
from warpdem.shapes import sphere_shape
from warpdem.types import MaterialParams

MM = 1e-3
D = 0.65 * MM
SOFT = dict(pp_modulus_Pa=1e7, pw_modulus_Pa=1e7, pp_friction=0.0, pw_friction=0.0)


def _vertex_down(shape):
    """Quaternion (x, y, z, w) turning the shape so that one vertex points straight down."""
    v = shape.vertices[0] / np.linalg.norm(shape.vertices[0])
    rot, _ = Rotation.align_vectors([[0.0, 0.0, -1.0]], [v])
    return rot.as_quat()


def test_spinning_grain_on_a_plate_is_braked_by_mu_r_R_Fn():
    """A grain standing on one vertex of a frictionless plate, spinning about a horizontal
    axis: the plate's normal force goes through its centroid, so the only torque is rolling
    resistance; once it slips, dL/dt = -mu_r R Fn with Fn = m g, to 1 %. Without it, L changes
    by less than 1 % of that rate (the contact vertex moves off the axis as the grain turns)."""
    shape = sphere_shape(1)
    quat = _vertex_down(shape)
    bottom = shape.bound_radius * D / shape.equivalent_diameter
    rates = {}
    for mu_r in (0.0, 0.2):
        material = MaterialParams(rolling_friction=mu_r, **SOFT)
        sim = make_sim([(shape, D, (0, 0, bottom - 1e-9), quat, (0, 0, 0), (0, 0, 0))], material, gravity=(0, 0, -9.81), dt_safety=0.05)
        sim.set_material(0, dataclasses.replace(material, local_damping=0.7, rolling_friction=0.0))
        sim.step(3000)  # come to rest on the vertex
        sim.set_material(0, material)
        sim.data.omega.assign(np.array([[5.0, 0.0, 0.0]]))
        sim.data.angular_momentum.assign(_angular_momentum(sim, np.array([5.0, 0.0, 0.0])))
        sim.step(200)  # past the elastic part of the rolling spring
        t0, l0 = sim.data.time.numpy()[0], sim.angular_momenta()[0, 0]
        sim.step(400)
        t1, l1 = sim.data.time.numpy()[0], sim.angular_momenta()[0, 0]
        assert sim.angular_velocities()[0, 0] > 0  # still turning
        rates[mu_r] = (l1 - l0) / (t1 - t0)
        rows = sim.model.grain_rows
        weight = rows.mass[0] * 9.81
    # without rolling resistance only the contact vertex moving off the axis turns it (< 1 %)
    assert abs(rates[0.0]) < 0.01 * abs(rates[0.2])
    assert rates[0.2] == pytest.approx(-0.2 * rows.equiv_radius[0] * weight, rel=0.01)


def _angular_momentum(sim, omega):
    from warpdem.types import world_angular_momentum

    return world_angular_momentum(sim.orientations(), omega[None], sim.model.grain_rows.inertia)


def test_pair_rolling_moments_are_equal_and_opposite():
    """Two grains pressed together in free space with opposite spins: with rolling resistance
    their relative spin falls, and the total angular momentum about the origin stays to 1e-12."""
    shape = sphere_shape(1)
    r = 0.5 * D - 5e-6  # faces overlap by about 10 um
    spins = {}
    for mu_r in (0.0, 0.3):
        material = MaterialParams(rolling_friction=mu_r, **SOFT)
        grains = [
            (shape, D, (-r, 0, 0), None, (0.002, 0, 0), (0, 0, 40.0)),
            (shape, D, (r, 0, 0), None, (-0.002, 0, 0), (0, 0, -40.0)),
        ]
        sim = make_sim(grains, material, dt_safety=0.05)
        total = lambda: (sim.angular_momenta() + sim.model.grain_rows.mass[:, None] * np.cross(sim.positions(), sim.velocities())).sum(axis=0)  # noqa: E731
        before = total()
        sim.step(400)
        np.testing.assert_allclose(total(), before, rtol=0, atol=1e-12 * np.abs(sim.angular_momenta()).max())
        spins[mu_r] = sim.angular_velocities()[0, 2] - sim.angular_velocities()[1, 2]
    assert spins[0.3] < 0.99 * spins[0.0]
