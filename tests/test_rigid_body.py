"""Free rigid-body motion of a non-spherical grain (CPU)."""
import contextlib
import dataclasses

import numpy as np
import pytest

from helpers import make_sim
from warpdem.shapes import box_shape, sphere_shape
from warpdem.types import MaterialParams, quat_to_matrix


def _rotational_energy(sim):
    w, L = sim.angular_velocities()[0], sim.angular_momenta()[0]
    return 0.5 * w @ L


def test_tumbling_grain_conserves_angular_momentum_and_energy():
    """A 1 x 2 x 3 mm block spun near its unstable intermediate axis tumbles in free flight:
    angular momentum is kept to round-off (1e-12) and kinetic energy within 1e-4 over 30 turns
    at 400 steps a turn."""
    block = box_shape([1.0, 2.0, 3.0])
    omega0 = np.array([2.0, 100.0, 2.0])  # rad/s, mostly about the intermediate axis
    sim = make_sim([(block, 1e-3, (0, 0, 0.5), None, (0.01, 0, 0), omega0)])
    period = 2 * np.pi / np.linalg.norm(omega0)
    sim.set_time_step(0, period / 400)
    L0 = sim.angular_momenta()[0].copy()
    E0 = _rotational_energy(sim)
    flips_seen = set()
    for _ in range(60):
        sim.step(200)
        flips_seen.add(np.sign(sim.angular_velocities()[0] @ quat_to_matrix(sim.orientations())[0][:, 1]))
    assert np.allclose(sim.angular_momenta()[0], L0, rtol=1e-12, atol=1e-12 * np.linalg.norm(L0))
    assert _rotational_energy(sim) == pytest.approx(E0, rel=1e-4)
    assert flips_seen == {-1.0, 1.0}  # it really tumbled: the spin axis turned over
    assert np.linalg.norm(sim.orientations()[0]) == pytest.approx(1.0, abs=1e-12)
    # free flight: the centroid moves at constant velocity
    assert sim.velocities()[0] == pytest.approx([0.01, 0, 0], abs=1e-15)


# A block tumbling in free flight, for the tests of a change of the factor on its moments.
TUMBLING = (box_shape([1.0, 2.0, 3.0]), 1e-3, (0, 0, 0.5), None, (0.01, 0, 0), np.array([2.0, 100.0, 2.0]))


def _tumble(sim, steps, dt_s=1e-5):
    sim.set_time_step(0, dt_s)
    sim.step(steps)
    return sim.angular_velocities()[0], sim.orientations()[0]


def test_a_new_density_scale_or_partial_scaling_keeps_the_angular_velocity():
    """``set_material`` to a density scale of 100 with partial density scaling (moments x 100 x
    the scaling's factor): the block turns on as a block built with that material does, to
    round-off (1e-12), since its angular momentum is scaled with its moments."""
    scaled = MaterialParams(density_scale=100.0, partial_density_scaling_time_step_s=1e-5)
    built = make_sim([TUMBLING], scaled)
    assert built.model.grain_rows.moment_scale[0] > 2.0  # the scaling's factor is at work
    changed = make_sim([TUMBLING])
    _tumble(changed, 50)
    _tumble(built, 50)
    changed.set_material(0, scaled)
    for a, b in zip(_tumble(changed, 200), _tumble(built, 200)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.linalg.norm(b))


def test_a_world_state_set_where_the_moments_differ_keeps_the_angular_velocity():
    """A world's grain state put into a Simulation whose contacts are 4 times stiffer, under
    partial density scaling (so factors on the moments 4 times larger): the block turns on as
    in its own Simulation, to round-off (1e-12)."""
    soft = MaterialParams(partial_density_scaling_time_step_s=1e-5)
    stiff = dataclasses.replace(soft, pp_modulus_Pa=4 * soft.pp_modulus_Pa, pw_modulus_Pa=4 * soft.pw_modulus_Pa)
    source, target = make_sim([TUMBLING], soft), make_sim([(*TUMBLING[:5], (0, 0, 0))], stiff)
    factors = target.model.grain_rows.moment_scale[0] / source.model.grain_rows.moment_scale[0]
    assert factors == pytest.approx(4.0, rel=1e-12)
    _tumble(source, 50)
    target.set_world_grain_state(0, source.world_grain_state(0))
    for a, b in zip(_tumble(target, 200), _tumble(source, 200)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.linalg.norm(b))


def test_sphere_shape_mass_properties():
    """The tessellated sphere has the volume of its equivalent sphere and an isotropic inertia
    within 1 % of the solid sphere's (2/5 m r^2) at the same volume."""
    s = sphere_shape(1)
    assert s.volume == pytest.approx(np.pi / 6.0, rel=1e-12)
    assert len(s.vertices) == 42 and len(s.plane_normals) == 80
    r = 0.5
    solid = 0.4 * s.volume * r**2
    assert s.inertia == pytest.approx([solid] * 3, rel=0.01)
    # every vertex is inside or on every face plane
    assert np.all(s.vertices @ s.plane_normals.T <= s.plane_offsets + 1e-12)


def test_box_shape_planes_are_merged():
    b = box_shape([1.0, 2.0, 3.0])
    assert len(b.plane_normals) == 6
    assert b.volume == pytest.approx(6.0)
    assert sorted(b.inertia) == pytest.approx(sorted([(4 + 9) / 2, (1 + 9) / 2, (1 + 4) / 2]))


def test_appended_grains_grow_storage_and_join_the_run():
    """Grains appended mid-run (as breakage will) grow the buffers geometrically, keep every
    existing grain's state bitwise, and then fall and land like any other grain."""
    from warpdem.shapes import sphere_shape

    cube = box_shape([1, 1, 1])
    sim = make_sim([(cube, 1e-3, (0, 0, 0.5e-3 + 1e-7), None, (0, 0, 0), (0, 0, 0))], gravity=(0, 0, -981.0), dt_safety=0.2)
    sim.step(100)
    before = sim.positions().copy(), sim.velocities().copy()
    (sphere,) = sim.add_shapes([sphere_shape(1)])
    capacities = []
    for k in range(5):
        sim.add_grains(0, sphere, 0.5e-3, [(2e-3 * (k + 1), 0, 0.3e-3)], [(0, 0, 0, 1)])
        capacities.append(sim.model.capacity)
    assert sim.model.n_grains == 6
    assert capacities == sorted(capacities) and len(set(capacities)) < 5  # not a reallocation per append
    np.testing.assert_array_equal(sim.positions()[:1], before[0])
    np.testing.assert_array_equal(sim.velocities()[:1], before[1])
    sim.step(30000)
    z = sim.positions()[1:, 2]
    # resting on the floor: centre at about the bounding-sphere radius above it, at rest
    assert np.all(z > 0.2e-3) and np.all(z < 0.27e-3)
    assert np.abs(sim.velocities()[1:]).max() < 1e-4


def test_added_shapes_extend_the_shape_table_as_a_rebuild_would():
    """add_shapes appends the new shapes' rows to the host mirror and uploads them, growing both
    when full: the same table, bit for bit in the rows in use, as one built from every shape at
    once, and the same time step."""
    from warpdem.scene import shape_rows, shape_table
    from warpdem.shapes import sand_grain_shape, sphere_shape
    from warpdem.simulation import stable_time_step

    sim = make_sim([(box_shape([1, 2, 3]), 1e-3, (0, 0, 2e-3), None, (0, 0, 0), (0, 0, 0))])
    rng = np.random.default_rng(2)
    new = [sand_grain_shape(rng) for _ in range(3)] + [sphere_shape(1)]
    def assert_as_rebuilt():
        rebuilt = shape_table(sim.model.shapes, "cpu")
        for name in ("point_start", "point_count", "points", "plane_start", "plane_count", "plane_normal", "plane_offset",
                     "plane_hint", "near_plane_start", "near_plane_count", "near_plane", "near_plane_bound", "near_plane_floor",
                     "box_low", "box_high"):
            expected = getattr(rebuilt, name).numpy()
            np.testing.assert_array_equal(getattr(sim.model.shape_table, name).numpy()[: len(expected)], expected, err_msg=name)
        rows = sim.model.shape_rows
        np.testing.assert_array_equal(rows.lever_arms[: rows.shapes], shape_rows(sim.model.shapes).lever_arms)

    grew = []
    ids = []
    for part in (new[:2], new[2:3], new[3:]):  # the second fits the room the first left, the third does not
        before = sim.model.shape_table
        ids += sim.add_shapes(part)
        grew.append(sim.model.shape_table is not before)
        assert_as_rebuilt()
    assert ids == [1, 2, 3, 4] and grew == [True, False, True]
    sim.add_grains(0, ids, 0.4e-3, [(2e-3 * k, 0, 2e-3) for k in range(1, 5)], [(0, 0, 0, 1)] * 4)
    np.testing.assert_array_equal(sim.dt, stable_time_step(sim.model, sim.dt_safety))  # the kept steps, updated, and all anew
    sim.replace_grains([0], ids[0], 0.2e-3, [(0, 0, 2e-3)], [(0, 0, 0, 1)], [(0, 0, 0)], [(0, 0, 0)], ([0], [0], [1]))
    np.testing.assert_array_equal(sim.dt, stable_time_step(sim.model, sim.dt_safety))


def test_grain_changes_update_the_device_once_at_the_end():
    """Inside ``grain_changes`` a replacement and an append leave the device grain table as it
    was; at the end of the block it, the time step and the grid are updated once, to what the
    changes made one by one give."""
    from warpdem.shapes import sphere_shape

    def changed(sim, deferred):
        (sphere,) = sim.add_shapes([sphere_shape(1)])
        table = sim.model.grain_table
        before = {name: getattr(table, name).numpy().copy() for name in ("world", "scale", "mass")}

        def unchanged():
            assert sim.model.grain_table is table
            for name, values in before.items():
                np.testing.assert_array_equal(getattr(table, name).numpy(), values)

        with sim.grain_changes() if deferred else contextlib.nullcontext():
            sim.replace_grains([0], sphere, 0.2e-3, [(0, 0, 1e-3)], [(0, 0, 0, 1)], [(0, 0, 0)], [(0, 0, 0)],
                               (np.array([0]), np.array([0]), np.array([1])))
            if deferred:
                unchanged()
            sim.add_grains(0, sphere, 0.2e-3, [(1e-3, 0, 1e-3)], [(0, 0, 0, 1)])
            if deferred:
                unchanged()
        return sim

    make = lambda: make_sim([(box_shape([1, 1, 1]), 1e-3, (0, 0, 2e-3), None, (0, 0, 0), (0, 0, 0))])
    one_by_one, deferred = changed(make(), False), changed(make(), True)
    np.testing.assert_array_equal(deferred.dt, one_by_one.dt)
    for name in ("scale", "mass", "bound_radius", "shape"):
        np.testing.assert_array_equal(getattr(deferred.model.grain_table, name).numpy(), getattr(one_by_one.model.grain_table, name).numpy())
    assert deferred.model.max_bound_radius == one_by_one.model.max_bound_radius


def test_a_replaced_body_starts_without_contact_history():
    """replace_grains drops the contact entries of the replaced row and its partners' entries
    for it from the contact table the next step reads; the other contacts keep theirs. The
    other table is empty between steps: each step clears it for the next to write."""
    shape = sphere_shape(1)
    # three spheres in a row, each pressed into the next
    sim = make_sim([(shape, 1e-3, (0.97e-3 * k, 0.0, 0.01), None, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) for k in range(3)])
    sim.step(2)

    def partners(table):
        return [{int(p) for p in table.partner.numpy()[i, : table.count.numpy()[i]] if p >= 0} for i in range(3)]

    read, written = sim.data.contacts[sim.data.step % 2], sim.data.contacts[1 - sim.data.step % 2]
    assert partners(read) == [{1}, {0, 2}, {1}] and not written.count.numpy().any()
    sim.replace_grains([2], 0, 1e-3, [(2 * 0.97e-3, 0.0, 0.01)], [(0, 0, 0, 1)], [(0, 0, 0)], [(0, 0, 0)],
                       (np.array([2]), np.array([2]), np.array([1])))
    assert partners(read) == [{1}, {0}, set()] and not written.count.numpy().any()


def test_replace_grains_takes_distinct_grain_rows():
    """Rows given twice or past the grains are refused with a clear error before anything is
    written (the device writes the rows in parallel); no rows change nothing."""
    shape = sphere_shape(1)
    sim = make_sim([(shape, 1e-3, (2e-3 * k, 0.0, 0.01), None, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) for k in range(2)])
    before = sim.positions()

    def replace(rows):
        k = len(rows)
        sim.replace_grains(rows, 0, 1e-3, np.zeros((k, 3)), np.tile([0, 0, 0, 1.0], (k, 1)), np.zeros((k, 3)), np.zeros((k, 3)),
                           (np.zeros(k, int), np.zeros(k, int), np.ones(k, int)))

    for rows in ([1, 1], [2], [-1]):
        with pytest.raises(ValueError, match="distinct grain rows, 0 to 1"):
            replace(rows)
    replace([])
    np.testing.assert_array_equal(sim.positions(), before)
    assert sim.model.grain_rows.generation.tolist() == [0, 0]


def test_contact_slots_widen_before_a_row_fills_and_after_it_overflows():
    """A sphere pressed by its 6 lattice neighbours holds 6 candidates: 6 of 8 slots is within
    the fill limit, 6 of 7 is past it and widens the table to 14 with nothing dropped, and 6 of
    4 overflows and widens it to 8."""
    shape = sphere_shape(1)
    offsets = [(0, 0, 0)] + [tuple(s * 0.97e-3 * (k == a) for k in range(3)) for a in range(3) for s in (-1, 1)]

    def after_a_step(slots):
        sim = make_sim([(shape, 1e-3, (x, y, 0.01 + z), None, (0, 0, 0), (0, 0, 0)) for x, y, z in offsets], contact_slots=slots)
        sim.step(1)
        return sim, sim.contact_overflow(), sim.ensure_contact_slots(), sim.data.contacts[0].partner.shape[1]

    assert after_a_step(8)[1:] == (0, False, 8)
    assert after_a_step(7)[1:] == (0, True, 14)
    sim, overflow, grew, slots = after_a_step(4)
    assert overflow > 0 and grew and slots == 8 and sim.contact_overflow() == 0


def test_allocated_bytes_count_the_state_arrays_and_follow_their_growth():
    """``Simulation.allocated_bytes``: per-grain arrays at the storage capacity, both contact
    tables at their slot count (partner int32, shear and rolling float64 vec3, count), and
    doubled slots doubling the slot arrays."""
    shape = sphere_shape(1)
    sim = make_sim([(shape, 1e-3, (0.003 * k, 0.0, 0.01), None, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) for k in range(3)])
    cap, slots = sim.model.capacity, sim.data.contacts[0].partner.shape[1]
    before = sim.allocated_bytes()
    assert before["data.pos"] == cap * 3 * 8
    assert before["data.contacts"] == 2 * (cap * slots * (4 + 24 + 24) + cap * 4)
    assert before["data.contact_force"] == cap * slots * 24
    sim.grow_contact_slots()
    after = sim.allocated_bytes()
    assert after["data.contacts"] == 2 * (cap * 2 * slots * (4 + 24 + 24) + cap * 4)
    # two int32 a listed pair: the neighbour list has room for a pair a slot, the pair list
    # for a pair every two slots (a pair holds one in each of its grains' rows)
    assert after["data.neighbour_pairs"] == 2 * before["data.neighbour_pairs"] == cap * 2 * slots * 8
    assert after["data.pair_list"] == 2 * before["data.pair_list"] == cap * slots * 8
    assert after["data.contact_parts"] == 0  # one thread a pair on the CPU
    assert after["data.pos"] == before["data.pos"]
