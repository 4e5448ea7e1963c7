"""PFC linear contact law against analytic results (CPU)."""
import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from helpers import make_sim
from warpdem.scene import BOTTOM_WALL
from warpdem.shapes import box_shape
from warpdem.types import MaterialParams

MM = 1e-3


def spring_dashpot_impact(m_c, k, beta, v0):
    """Contact of a linear spring-dashpot that cannot pull: (duration s, restitution).

    Overlap d solves m_c d'' = -(k d + c d'), d(0) = 0, d'(0) = v0; the contact ends when the
    force k d + c d' returns to zero (the dashpot would pull after that)."""
    c = 2.0 * beta * np.sqrt(m_c * k)

    def rhs(t, y):
        return [y[1], -(k * y[0] + c * y[1]) / m_c]

    def force_zero(t, y):
        return k * y[0] + c * y[1]

    force_zero.terminal, force_zero.direction = True, -1
    period = np.pi / np.sqrt(k / m_c)
    sol = solve_ivp(rhs, (period * 1e-6, 4 * period), [v0 * period * 1e-6, v0], events=force_zero, rtol=1e-12, atol=1e-20)
    t_end = sol.t_events[0][0]
    return t_end, -sol.y_events[0][0][1] / v0


def test_normal_impact_duration_and_restitution():
    """A 1 mm cube hits a 2 mm cube face on: duration and restitution of the linear model.

    Tolerance 1 %: the explicit step (dt = T/300 or so) resolves the contact to about 0.3 %."""
    small, big = box_shape([1, 1, 1]), box_shape([1, 1, 1])
    v = 0.2
    gap = 1e-7
    sim = make_sim(
        [
            (small, 1 * MM, (-0.5 * MM - gap, 0, 0.5), None, (v, 0, 0), (0, 0, 0)),
            (big, 2 * MM, (1.0 * MM, 0, 0.5), None, (0, 0, 0), (0, 0, 0)),
        ],
        MaterialParams(pp_friction=0.0, damping_ratio=0.5),
        dt_safety=0.01,
    )
    rows = sim.model.grain_rows
    m1, m2 = rows.mass
    R1, R2 = rows.equiv_radius
    k = np.pi * min(R1, R2) ** 2 * 1.0e9 / (R1 + R2)
    t_expected, e_expected = spring_dashpot_impact(m1 * m2 / (m1 + m2), k, 0.5, v)

    in_contact = 0
    dt = sim.dt[0]
    for _ in range(int(3 * t_expected / dt) + int(gap / v / dt) + 10):
        sim.step(1)
        if sim.data.max_force.numpy()[0] > 0.0:
            in_contact += 1
    vel = sim.velocities()
    restitution = (vel[1, 0] - vel[0, 0]) / v
    assert in_contact * dt == pytest.approx(t_expected, rel=0.01)
    assert restitution == pytest.approx(e_expected, rel=0.01)
    # momentum is exchanged, not made
    assert m1 * vel[0, 0] + m2 * vel[1, 0] == pytest.approx(m1 * v, rel=1e-9)


def _settled(sim, material, steps):
    """Settle with PFC local damping (a flat face on one contact point rocks for long without
    it), then switch back to the undamped-but-dashpot ``material``."""
    sim.set_material(0, dataclasses.replace(material, local_damping=0.7))
    sim.step(steps)
    sim.set_material(0, material)
    return sim


# Soft contacts for the resting and sliding tests: under its own weight a stiff (1 GPa) cube
# overlaps the floor by 1e-11 m, so nanoradian rocking lifts whole edges and the one-point contact
# chatters. Coulomb friction does not depend on the stiffness.
SOFT = dict(pp_modulus_Pa=1e5, pw_modulus_Pa=1e5)


def _resting_cube(gravity, pw_friction=0.0):
    """A flat block (1 x 1 x 0.2 mm) on the bottom plate: flat, so that the friction torque about
    its centroid stays well inside what its one-point contact can balance."""
    block = box_shape([1, 1, 0.2])
    material = MaterialParams(pw_friction=pw_friction, **SOFT)
    sim = make_sim([(block, MM, (0, 0, 0.1 * MM + 1e-8), None, (0, 0, 0), (0, 0, 0))], material, gravity=gravity, dt_safety=0.1)
    return _settled(sim, material, 5000)


def test_grain_at_rest_carries_its_weight():
    """The bottom plate's reaction equals m g within 1e-6 once the cube is at rest."""
    sim = _resting_cube((0.0, 0.0, -9.81))
    sim.step(5000)
    weight = sim.model.grain_rows.mass[0] * 9.81
    reaction = -sim.wall_forces()[0, BOTTOM_WALL, 2]
    assert reaction == pytest.approx(weight, rel=1e-6)
    assert abs(sim.velocities()[0, 2]) < 1e-6


@pytest.mark.parametrize("tan_angle", [0.45, 0.55])
def test_sliding_starts_at_friction_times_normal_force(tan_angle):
    """A cube on a plate tilted by gravity: it sticks below tan(angle) = mu = 0.5 and slides above,
    accelerating at g (sin - mu cos) within 1 %."""
    g, mu = 9.81, 0.5
    angle = np.arctan(tan_angle)
    sim = _resting_cube((0.0, 0.0, -g), pw_friction=mu)
    sim.set_gravity(0, (g * np.sin(angle), 0.0, -g * np.cos(angle)))
    sim.step(2000)
    x0, v0, t0 = sim.positions()[0, 0], sim.velocities()[0, 0], sim.data.time.numpy()[0]
    sim.step(20000)
    x1, v1, t1 = sim.positions()[0, 0], sim.velocities()[0, 0], sim.data.time.numpy()[0]
    if tan_angle < mu:
        assert abs(x1 - x0) < 1e-9  # elastic shear creep only, no sliding
    else:
        accel = (v1 - v0) / (t1 - t0)
        assert accel == pytest.approx(g * (np.sin(angle) - mu * np.cos(angle)), rel=0.01)


def test_grain_on_grain_sliding_uses_particle_friction():
    """A small flat block on a large one, both on a plate with wall friction 1: tilted past
    tan = mu_pp = 0.5 the top block slides over the resting bottom one at g (sin - mu cos)."""
    g, mu = 9.81, 0.5
    angle = np.arctan(0.6)
    base, top = box_shape([1, 1, 0.2]), box_shape([1, 1, 0.2])
    material = MaterialParams(pp_friction=mu, pw_friction=1.0, **SOFT)
    sim = make_sim(
        [
            (base, 4 * MM, (0, 0, 0.4 * MM + 1e-7), None, (0, 0, 0), (0, 0, 0)),
            (top, 1 * MM, (0, 0, 0.9 * MM + 2e-7), None, (0, 0, 0), (0, 0, 0)),
        ],
        material,
        gravity=(0.0, 0.0, -g),
        dt_safety=0.1,
    )
    _settled(sim, material, 8000)
    sim.set_gravity(0, (g * np.sin(angle), 0.0, -g * np.cos(angle)))
    sim.step(6000)
    v0, t0 = sim.velocities(), sim.data.time.numpy()[0]
    sim.step(8000)  # before the top block reaches the base's edge
    v1, t1 = sim.velocities(), sim.data.time.numpy()[0]
    accel = (v1[:, 0] - v0[:, 0]) / (t1 - t0)
    assert abs(accel[0]) < 1e-3 * g  # the base sticks
    assert accel[1] == pytest.approx(g * (np.sin(angle) - mu * np.cos(angle)), rel=0.01)
