"""PFC linear contact law against analytic results (CPU)."""
import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from helpers import make_sim
from warpdem.scene import BOTTOM_WALL, PLATEN_WALL
from warpdem.shapes import box_shape
from warpdem.simulation import translation_and_rotation_steps
from warpdem.types import Container, MaterialParams, inertial_moments, world_angular_momentum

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


# A 1 mm cube moving at IMPACT_SPEED towards a 2 mm cube face on, IMPACT_GAP apart.
IMPACT_SPEED, IMPACT_GAP = 0.2, 1e-7
IMPACT_SAFETY = 0.01  # dt = T/300 or so: the explicit step resolves the contact to about 0.3 %
IMPACT_MATERIAL = MaterialParams(pp_friction=0.0, damping_ratio=0.5)


def _impact_sim(material=IMPACT_MATERIAL, offset_m=0.0):
    """The impact; ``offset_m``: the small cube's path that far off the big one's centre (along y)."""
    small, big = box_shape([1, 1, 1]), box_shape([1, 1, 1])
    return make_sim(
        [
            (small, 1 * MM, (-0.5 * MM - IMPACT_GAP, offset_m, 0.5), None, (IMPACT_SPEED, 0, 0), (0, 0, 0)),
            (big, 2 * MM, (1.0 * MM, 0, 0.5), None, (0, 0, 0), (0, 0, 0)),
        ],
        material,
        dt_safety=IMPACT_SAFETY,
    )


def _check_impact(sim, m1, m2):
    """Run the impact: its duration and restitution within 1 % of the analytic spring-dashpot's
    for masses ``m1`` and ``m2``, and their momentum kept (1e-9)."""
    R1, R2 = sim.model.grain_rows.equiv_radius
    k = np.pi * min(R1, R2) ** 2 * 1.0e9 / (R1 + R2)
    t_expected, e_expected = spring_dashpot_impact(m1 * m2 / (m1 + m2), k, 0.5, IMPACT_SPEED)
    in_contact = 0
    dt = sim.dt[0]
    for _ in range(int(3 * t_expected / dt) + int(IMPACT_GAP / IMPACT_SPEED / dt) + 10):
        sim.step(1)
        if sim.data.max_force.numpy()[0] > 0.0:
            in_contact += 1
    vel = sim.velocities()
    assert in_contact * dt == pytest.approx(t_expected, rel=0.01)
    assert (vel[1, 0] - vel[0, 0]) / IMPACT_SPEED == pytest.approx(e_expected, rel=0.01)
    # momentum is exchanged, not made
    assert m1 * vel[0, 0] + m2 * vel[1, 0] == pytest.approx(m1 * IMPACT_SPEED, rel=1e-9)


def test_normal_impact_duration_and_restitution():
    """A 1 mm cube hits a 2 mm cube face on: duration and restitution of the linear model."""
    sim = _impact_sim()
    _check_impact(sim, *sim.model.grain_rows.mass)


def _scaled_impact_material():
    """Partial density scaling to 1.8 times the small cube's translational step: its inertial
    mass x 1.8^2, and since a cube's rotation is sqrt(3) times faster than its translation
    (sqrt(I / (k r^2)), r its half diagonal), its moments x 3 1.8^2; the big cube, twice the
    size, keeps its mass and has its moments x 3 0.9^2."""
    t_trans, _ = translation_and_rotation_steps(_impact_sim().model)
    assert t_trans[1] == pytest.approx(2.0 * t_trans[0], rel=1e-12)  # twice the size: twice the step
    return dataclasses.replace(IMPACT_MATERIAL, partial_density_scaling_time_step_s=1.8 * IMPACT_SAFETY * t_trans[0])


def test_partial_density_scaling_slows_a_light_grain_as_its_inertial_mass_says():
    """The impact above with the small cube's inertial mass raised by partial density scaling:
    each factor is the one that brings that motion's stable step to the time step asked for,
    the run takes that step, and the contact lasts as long as the analytic one with the raised
    mass. The dashpot is of the inertial masses, so the restitution stays that of the damping
    ratio, and the momentum the kernels exchange is of the inertial masses. Tolerances as above."""
    material = _scaled_impact_material()
    sim = _impact_sim(material)
    rows = sim.model.grain_rows
    np.testing.assert_allclose(rows.mass_scale, [1.8**2, 1.0], rtol=1e-12)
    np.testing.assert_allclose(rows.moment_scale, [3 * 1.8**2, 3 * 0.9**2], rtol=1e-12)
    assert sim.dt[0] == pytest.approx(material.partial_density_scaling_time_step_s, rel=1e-12)
    _check_impact(sim, *(rows.mass * rows.mass_scale))


@pytest.mark.parametrize("scaled", [False, True])
def test_an_off_centre_impact_keeps_the_angular_momentum_of_the_inertial_masses_and_moments(scaled):
    """The small cube hits the big one 0.25 mm off its centre (frictionless; its face well
    inside the big one's, so that they touch across that face), which sets the big one
    spinning. The angular momentum about the origin, sum of x m v (inertial masses) and of
    R f I R^T omega (f: the partial density scaling's factor on the moments, 3 0.9^2 for the
    big cube where scaled), is what the small cube brought: 1e-9, round-off over the steps.
    The spin is measured from the angular velocities, so that moments other than f I in the
    kernels would break it."""
    sim = _impact_sim(_scaled_impact_material() if scaled else IMPACT_MATERIAL, offset_m=0.25 * MM)
    rows = sim.model.grain_rows
    assert rows.moment_scale[1] == pytest.approx(3 * 0.9**2 if scaled else 1.0, rel=1e-12)

    def angular_momentum():
        momentum = (rows.mass * rows.mass_scale)[:, None] * sim.velocities()
        spin = world_angular_momentum(sim.orientations(), sim.angular_velocities(), inertial_moments(sim.model))
        return (np.cross(sim.positions(), momentum) + spin).sum(axis=0)

    brought = angular_momentum()
    sim.step(int(3 * IMPACT_GAP / IMPACT_SPEED / sim.dt[0]) + 2000)
    assert sim.data.max_force.numpy()[1] == 0.0, "the cubes should have parted"
    spin = sim.angular_velocities()[1, 2]
    assert spin < -1.0, "the big cube should spin about -z"
    np.testing.assert_allclose(angular_momentum(), brought, rtol=0, atol=1e-9 * np.linalg.norm(brought))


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


def _resting_cube(gravity, pw_friction=0.0, partial_scaling_s=0.0):
    """A flat block (1 x 1 x 0.2 mm) on the bottom plate: flat, so that the friction torque about
    its centroid stays well inside what its one-point contact can balance."""
    block = box_shape([1, 1, 0.2])
    material = MaterialParams(pw_friction=pw_friction, partial_density_scaling_time_step_s=partial_scaling_s, **SOFT)
    sim = make_sim([(block, MM, (0, 0, 0.1 * MM + 1e-8), None, (0, 0, 0), (0, 0, 0))], material, gravity=gravity, dt_safety=0.1)
    return _settled(sim, material, 5000)


@pytest.mark.parametrize("partial_scaling_s", [0.0, 1.0])
def test_grain_at_rest_carries_its_weight(partial_scaling_s):
    """The bottom plate's reaction equals m g within 1e-6 once the cube is at rest, also with
    its inertial mass scaled (partial density scaling of 1 s: by about 1e8 here), which
    leaves its weight as it is."""
    sim = _resting_cube((0.0, 0.0, -9.81), partial_scaling_s=partial_scaling_s)
    assert (sim.model.grain_rows.mass_scale[0] > 1e6) == (partial_scaling_s > 0)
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


@pytest.mark.parametrize("damping_ratio", [0.0, 0.5])
def test_servo_platen_holds_its_stress_on_a_damped_grain(damping_ratio):
    """A cube between the bottom plate and the servo platen, no gravity: the platen comes to
    rest at the target stress whatever the dashpot (its force counts in the gain: without it,
    at beta 0.5 the platen speed flipped sign every step and the mean stress was 7 % short)."""
    from warpdem.types import Container

    target_Pa = 2e5
    container = Container("box", height_m=MM + 1e-6, size_x_m=2 * MM, size_y_m=2 * MM)
    material = MaterialParams(pw_friction=0.0, damping_ratio=damping_ratio)
    sim = make_sim([(box_shape([1, 1, 1]), MM, (0, 0, 0.5 * MM), None, (0, 0, 0), (0, 0, 0))], material, container=container,
                   dt_safety=0.2)
    sim.set_servo(0, target_Pa)
    sim.step(20000)
    sim.report()
    sim.step(2000)
    held = sim.report().platen_stress_Pa[0]
    speeds = []
    for _ in range(4):
        sim.step(1)
        speeds.append(sim.model.wall_table.velocity.numpy()[0, PLATEN_WALL, 2])
    assert held == pytest.approx(target_Pa, rel=1e-3)
    assert np.abs(speeds).max() < 1e-3 * 0.05  # at rest, not bouncing between +-max_speed


@pytest.mark.parametrize("face_points", [False, True])
def test_equal_boxes_face_to_face_collide_with_face_points(face_points):
    """Two equal 1 mm cubes face on, exactly aligned, at 0.1 m/s each, frictionless and
    undamped: every vertex of each lies on the other's surface, so with vertices alone no
    point enters and they pass through each other; with a point at each face's centre they
    bounce back elastically (speeds reversed to 1 %)."""
    cube = box_shape([1, 1, 1], face_points=face_points)  # box_shape's default: with them
    assert len(cube.points) == 8 + 6 * face_points
    sim = make_sim([(cube, MM, (-0.5 * MM - 1e-8, 0, 0.5), None, (0.1, 0, 0), (0, 0, 0)),
                    (cube, MM, (0.5 * MM + 1e-8, 0, 0.5), None, (-0.1, 0, 0), (0, 0, 0))],
                   MaterialParams(pp_friction=0.0, damping_ratio=0.0), dt_safety=0.05)
    sim.step(4000)
    vx = sim.velocities()[:, 0]
    if face_points:
        np.testing.assert_allclose(vx, [-0.1, 0.1], rtol=0.01)
    else:
        np.testing.assert_array_equal(vx, [0.1, -0.1])  # the known limit: through each other


@pytest.mark.parametrize("turn_deg, face_points", [(0, True), (45, True), (0, False)])
def test_a_stack_of_blocks_rests_on_its_faces(turn_deg, face_points):
    """Three 1 x 1 x 0.5 mm blocks stacked face on face under gravity (the middle one turned
    about z), settled with local damping: with box_shape's face points each rests on the one
    below, at heights 0.25, 0.75 and 1.25 mm to 1e-4 of a block, and the bottom plate carries the
    stack's weight to 1e-6. With the corners alone (the known limit, a review's first test of
    the API) the blocks sink into each other and the plate carries a third of it."""
    h, gap = 0.5 * MM, 1e-7
    half_turn = np.radians(turn_deg) / 2
    grains = [(box_shape([1, 1, 0.5], face_points=face_points), MM, (0, 0, h / 2 + k * (h + gap)),
               (0, 0, np.sin(half_turn), np.cos(half_turn)) if k == 1 else None, (0, 0, 0), (0, 0, 0)) for k in range(3)]
    sim = make_sim(grains, MaterialParams(local_damping=0.7), gravity=(0, 0, -9.81),
                   container=Container("box", height_m=0.01, size_x_m=0.01, size_y_m=0.01), dt_safety=0.2)
    sim.step(20000)
    carried = -sim.wall_forces()[0, BOTTOM_WALL, 2] / (sim.model.grain_rows.mass.sum() * 9.81)
    if face_points:
        np.testing.assert_allclose(sim.positions()[:, 2], [0.25 * MM, 0.75 * MM, 1.25 * MM], atol=1e-4 * h)
        assert carried == pytest.approx(1.0, abs=1e-6)
    else:
        assert carried < 0.5 and sim.positions()[1, 2] < 0.75 * MM - 1e-2 * h


def test_a_time_step_beyond_the_contacts_is_reported_not_left_to_turn_nan():
    """Two cubes stacked on the floor: at 40 times the default step (the undamped limit of one
    contact is 2 sqrt(m/k), 10 times it) the state is not finite within a few hundred steps,
    and ``report`` says so; a compaction stops with an error naming the world and dt_safety;
    a dt_safety above the stable bound is refused, in a scenario and in the API."""
    import warnings

    from helpers import TINY_CUP

    from warpdem.compaction import CompactionError, run_compaction
    from warpdem.sample import build_simulation
    from warpdem.scenario import MAX_DT_SAFETY, ScenarioError, parse_scenario
    from warpdem.simulation import Simulation

    cube = box_shape([1, 1, 1])
    sim = make_sim([(cube, MM, (0, 0, 0.5 * MM - 1e-7), None, (0, 0, 0), (0, 0, 0)),
                    (cube, MM, (0, 0, 1.5 * MM - 2e-7), None, (0, 0, 0), (0, 0, 0))], gravity=(0.0, 0.0, -9.81), dt_safety=0.2)
    sim.set_time_step(0, 40 * sim.dt[0])
    with pytest.warns(RuntimeWarning, match=r"world\(s\) 0 no longer finite at step \d+: the time step was too large"):
        for _ in range(20):
            sim.step(100)
            sim.report()

    scenario = parse_scenario(TINY_CUP, "tiny.toml")
    sim = build_simulation(scenario, "cpu")

    def too_large_a_step(sim, states):
        sim.set_time_step(0, 40 * sim.dt[0])

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the compaction's error says it, not a warning as well
        with pytest.raises(CompactionError, match=r"world 'tiny': the state is no longer finite at step \d+ .*\[run\] dt_safety = 0.2\)"):
            run_compaction(sim, scenario, progress=too_large_a_step)
    with pytest.raises(ScenarioError, match=rf"\[run\] dt_safety: must be <= {MAX_DT_SAFETY}"):
        parse_scenario(TINY_CUP, "tiny.toml", ["run.dt_safety=0.5"])
    with pytest.warns(RuntimeWarning, match=r"Simulation: dt_safety 0.5 is above 0.4"):  # a snapshot of before still resumes
        Simulation(sim.model, sim.data, 0.5)
    with pytest.raises(ValueError, match=r"Simulation: dt_safety must be finite and > 0"):
        Simulation(sim.model, sim.data, 0.0)


def _wall_restitution(beta, dt_safety, phase):
    """A 1 mm cube dropped face down on the bottom plate at 0.1 m/s, no gravity, from a gap of
    0.1 um plus ``phase`` (0-1) of the distance of one step: its restitution over the analytic
    spring-dashpot's (particle-wall law, kn = pi R E*_pw)."""
    speed = 0.1
    material = MaterialParams(pw_friction=0.0, damping_ratio=beta)

    def drop(gap):
        return make_sim([(box_shape([1, 1, 1]), MM, (0, 0, 0.5 * MM + gap), None, (0, 0, -speed), (0, 0, 0))], material,
                        dt_safety=dt_safety)

    gap = 1e-7 + phase * drop(0.0).dt[0] * speed
    sim = drop(gap)
    g = sim.model.grain_rows
    duration, expected = spring_dashpot_impact(g.mass[0], np.pi * g.equiv_radius[0] * material.pw_modulus_Pa, beta, speed)
    sim.step(int((gap / speed + 3 * duration) / sim.dt[0]) + 10)
    return sim.velocities()[0, 2] / speed / expected


def test_restitution_at_the_default_step_and_as_the_step_shrinks():
    """At the default step (dt_safety 0.2, about 20 steps a contact here) a dashpot impact at
    beta 0.5 gives the analytic restitution (0.298) within -8 to +3 %, by where in a step the
    contact begins and ends, -2.4 % on the mean of 8 such phases (the dashpot sees the velocity
    of half a step before, as in PFC's centred differences); at a quarter of the step, within
    2 % each and 1 % on the mean. Undamped, within 0.1 % at the default step."""
    phases = np.linspace(0.0, 1.0, 8, endpoint=False)
    default = np.array([_wall_restitution(0.5, 0.2, f) for f in phases]) - 1.0
    quarter = np.array([_wall_restitution(0.5, 0.05, f) for f in phases]) - 1.0
    assert -0.08 < default.min() and default.max() < 0.03 and -0.035 < default.mean() < -0.015, default
    assert np.abs(quarter).max() < 0.02 and abs(quarter.mean()) < 0.01, quarter
    assert abs(_wall_restitution(0.0, 0.2, 0.5) - 1.0) < 1e-3
