"""Breakage by cutting: exact geometry, conservation, criterion (CPU, host geometry in float64)."""
import numpy as np
import pytest
import trimesh

from warpdem.breakage import (
    breakage_threshold_Pa,
    contact_force_stress_Pa,
    cut,
    fragment_states,
    plane_normal_containing,
    random_unit_vectors,
)
from warpdem.shapes import sphere_shape
from warpdem.types import quat_to_matrix

D = 0.65e-3
RHO = 2650.0


def _random_cuts(rng, cuts):
    """Cut the largest piece again and again through random interior points."""
    pieces = [sphere_shape(1).scaled_to_diameter(D)]
    for _ in range(cuts):
        pieces.sort(key=lambda s: s.volume)
        shape = pieces.pop()
        for _attempt in range(50):
            point = shape.vertices.mean(axis=0) + 0.3 * rng.uniform(-1, 1, 3) * np.ptp(shape.vertices, axis=0)
            result = cut(shape, 1.0, point, random_unit_vectors(1, rng)[0], min_diameter_m=0.05e-3)
            if result is not None:
                break
        assert result is not None
        pieces += [f.shape for f in result]
    return pieces


def test_volume_and_mass_conserved_through_many_cuts(rng):
    """40 successive cuts: total volume equals the grain's to 1e-9 relative; every piece is a
    closed convex mesh with positive volume."""
    original = sphere_shape(1).scaled_to_diameter(D).volume
    pieces = _random_cuts(rng, 40)
    assert len(pieces) == 41
    total = sum(p.volume for p in pieces)
    assert abs(total - original) / original < 1e-9
    assert abs(RHO * total - RHO * original) / (RHO * original) < 1e-9
    for p in pieces:
        mesh = trimesh.Trimesh(p.vertices, p.faces, process=False)
        assert mesh.is_watertight and mesh.is_convex and mesh.volume > 0
        # contact sample points: the vertices first, every other (cut faces') inside the piece
        assert len(p.points) > len(p.vertices) and np.array_equal(p.points[: len(p.vertices)], p.vertices)
        assert (p.points @ p.plane_normals.T - p.plane_offsets).max() <= 1e-9 * D
        # principal frame: centroid at the origin, diagonal inertia
        assert np.allclose(mesh.center_mass, 0.0, atol=1e-12)
        tensor = mesh.moment_inertia
        assert np.abs(tensor - np.diag(np.diag(tensor))).max() < 1e-9 * np.trace(tensor)


@pytest.mark.parametrize("diameter_m", [0.6e-3, 0.15e-3])
def test_a_plane_grazing_a_vertex_still_splits_the_volume_exactly(diameter_m):
    """A cut plane through the grain's middle that passes 1e-13 to 1e-6 of its diameter beside a
    vertex: the pieces' volumes add up to the grain's to 1e-12 (VOLUME_CONSERVED; rounding gives
    3e-16). At manifold3d's default precision for a hull (float32's epsilon) it merged the vertex
    into the cut face and lost the sliver between (1.3e-9 of the volume at 1e-8 D, 9.4e-9 at
    5e-8 D; 3e-7 in a run's cut)."""
    from warpdem.breakage import VOLUME_CONSERVED

    shape = sphere_shape(1).scaled_to_diameter(diameter_m)
    top = shape.vertices[np.argmax(shape.vertices[:, 2])]
    along = top / np.linalg.norm(top)
    tilt = np.array([0.3, 0.2, 0.93])
    normal = np.cross(along, np.cross(tilt, along))  # a plane containing the centre-to-vertex line
    normal /= np.linalg.norm(normal)
    for relative in (1e-13, 1e-11, 1e-9, 1e-8, 5e-8, 1e-7, 2e-7, 1e-6):
        point = top - relative * diameter_m * normal
        pieces = cut(shape, 1.0, point, normal, min_diameter_m=1e-6)
        assert pieces is not None
        total = sum(f.shape.volume for f in pieces)
        assert abs(total - shape.volume) <= VOLUME_CONSERVED * shape.volume, relative
        # the plane where it was asked: each piece is half the grain
        assert abs(pieces[0].shape.volume - pieces[1].shape.volume) <= 1e-5 * shape.volume


def test_cut_of_moving_spinning_grain_conserves_momentum(rng):
    """Linear and angular momentum (about the origin) of the fragments equal the parent's to
    1e-12 relative, for each of two parents placed in one call."""
    shape = sphere_shape(1).scaled_to_diameter(D)
    pos = np.array([[1e-3, -2e-3, 3e-3], [-4e-3, 1e-3, 2e-3]])
    vel = np.array([[0.02, -0.01, 0.05], [-0.03, 0.04, 0.01]])
    omega = np.array([[300.0, -120.0, 80.0], [-50.0, 200.0, 10.0]])
    quat = np.array([[0.3, -0.2, 0.5, 0.7], [-0.6, 0.1, 0.2, 0.4]])
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    pairs = [cut(shape, 1.0, np.array([0.05e-3, 0.02e-3, -0.03e-3]), np.array([0.2, 0.9, 0.3]), 0.1e-3),
             cut(shape, 1.0, np.array([-0.04e-3, 0.01e-3, 0.06e-3]), np.array([0.7, -0.1, 0.5]), 0.1e-3)]
    first, second = fragment_states(pos, quat, vel, omega, pairs)
    m = RHO * shape.volume
    for k, pair in enumerate(pairs):
        rot = quat_to_matrix(quat[k][None])[0]
        L_parent = rot @ np.diag(RHO * shape.inertia) @ rot.T @ omega[k] + m * np.cross(pos[k], vel[k])
        masses = np.array([RHO * f.shape.volume for f in pair])
        p_pos, p_quat, p_vel, p_omega = (np.array([first[i][k], second[i][k]]) for i in range(4))
        assert masses.sum() == pytest.approx(m, rel=1e-12)
        np.testing.assert_allclose((masses[:, None] * p_vel).sum(axis=0), m * vel[k], rtol=1e-12)
        L = np.zeros(3)
        for c, q, v, w, f in zip(p_pos, p_quat, p_vel, p_omega, pair):
            r = quat_to_matrix(q[None])[0]
            L += r @ np.diag(RHO * f.shape.inertia) @ r.T @ w + RHO * f.shape.volume * np.cross(c, v)
        np.testing.assert_allclose(L, L_parent, rtol=1e-12, atol=1e-12 * np.linalg.norm(L_parent))
        # the fragments fill the parent: their centroids are the parent's, mass-weighted
        np.testing.assert_allclose((masses[:, None] * p_pos).sum(axis=0) / m, pos[k], rtol=0, atol=1e-15)


def test_the_two_pieces_of_a_cut_pressed_together_bounce_apart():
    """The halves of a cut icosphere driven into each other along the cut normal (0.1 m/s
    relative, frictionless, damping ratio 0.5) bounce apart: momentum kept to 1e-12, and the
    restitution within 10 % of the spring-dashpot's (spin takes a little: the contact point is
    off the line of centres). With vertices alone as contact points, no point of one ever
    entered the other: they went on through each other at their speed."""
    from helpers import make_sim
    from test_contact_law import spring_dashpot_impact
    from warpdem.types import MaterialParams

    shape = sphere_shape(1)
    scale = D / shape.equivalent_diameter
    normal = np.array([0.0, 0.0, 1.0])
    a, b = cut(shape, scale, np.zeros(3), normal, 0.15e-3)
    (pa, qa, _, _), (pb, qb, _, _) = fragment_states(np.array([0, 0, 1e-3]), np.array([0, 0, 0, 1.0]), np.zeros(3), np.zeros(3), [(a, b)])
    up = 1.0 if pa[0, 2] > pb[0, 2] else -1.0  # +1 where a is above b
    speed = 0.05
    material = MaterialParams(pp_friction=0.0, damping_ratio=0.5)
    sim = make_sim([(a.shape, 1.0, pa[0], qa[0], (0, 0, -up * speed), (0, 0, 0)),
                    (b.shape, 1.0, pb[0], qb[0], (0, 0, up * speed), (0, 0, 0))], material, dt_safety=0.2)
    sim.step(400)
    v = sim.velocities()[:, 2] * up  # along the normal from b to a
    mass = sim.model.grain_rows.mass
    assert abs(mass @ v) <= 1e-12 * mass.sum() * speed
    _, restitution = spring_dashpot_impact(1.0, 1.0, 0.5, 1.0)
    assert (v[0] - v[1]) / (2 * speed) == pytest.approx(restitution, rel=0.1)


def test_slivers_and_missed_planes_are_refused():
    shape = sphere_shape(1).scaled_to_diameter(D)
    tip = shape.vertices[np.argmax(shape.vertices[:, 2])]
    assert cut(shape, 1.0, tip - [0, 0, 1e-6], [0, 0, 1], min_diameter_m=0.15e-3) is None  # sliver
    assert cut(shape, 1.0, [0, 0, 2 * D], [0, 0, 1], min_diameter_m=0.15e-3) is None  # misses


def test_plane_can_contain_the_force_direction(rng):
    d = np.array([0.3, -0.4, 0.86])
    n = plane_normal_containing(d, rng)
    assert abs(n @ d) < 1e-12 and np.linalg.norm(n) == pytest.approx(1.0)


def test_criterion_threshold_and_size_effect():
    """sigma_lim = 55 MPa at D0 = 0.6 mm; (D/D0)^(-3/m): m = 3 halves it at twice the size."""
    assert breakage_threshold_Pa(0.6e-3, 55e6, 3.0) == pytest.approx(55e6)
    assert breakage_threshold_Pa(1.2e-3, 55e6, 3.0) == pytest.approx(27.5e6)
    d = np.array([0.3e-3, 0.6e-3, 0.9e-3])
    for m in (1.0, 2.0, 5.0):
        np.testing.assert_allclose(breakage_threshold_Pa(d, 55e6, m), 55e6 * (d / 0.6e-3) ** (-3.0 / m))
    limit = breakage_threshold_Pa(0.65e-3, 55e6, 3.0)
    force_at_limit = limit * 0.65e-3**2
    assert contact_force_stress_Pa(force_at_limit * (1 - 1e-9), 0.65e-3) < limit
    assert contact_force_stress_Pa(force_at_limit * (1 + 1e-9), 0.65e-3) > limit


def test_weibull_strengths_follow_the_survival_law(rng):
    """Random strengths: the share of 20,000 equal grains surviving a stress sigma matches
    exp(-(D/D0)^3 (sigma/sigma0)^m) within 3 standard errors, at three stresses."""
    from warpdem.breakage import weibull_threshold_Pa

    n, d, sigma0, m = 20000, 0.65e-3, 55e6, 3.0
    strengths = weibull_threshold_Pa(np.full(n, d), sigma0, m, 1.0 - rng.uniform(size=n))
    for sigma in (30e6, 50e6, 70e6):
        expected = np.exp(-((d / 0.6e-3) ** 3) * (sigma / sigma0) ** m)
        observed = np.mean(strengths > sigma)
        assert abs(observed - expected) < 3 * np.sqrt(expected * (1 - expected) / n)


def _spinning_grain_on_the_plate():
    """A sphere grain pressed onto the bottom plate while moving and spinning, stepped once so
    that its plate contact is its largest force."""
    from helpers import make_sim

    shape = sphere_shape(1)
    sim = make_sim([(shape, D, (0, 0, 0.5 * D * shape.bound_radius / shape.equivalent_diameter - 1e-7), None,
                     (0.01, -0.02, 0.0), (50.0, 20.0, -30.0))], gravity=(0, 0, -9.81))
    sim.step(1)
    return sim


def test_overlapped_breaker_places_the_same_cut_one_check_later_at_the_grains_pose_then():
    """Overlapped, a grain chosen at a check stays whole through it; the next check puts in its
    place the fragments the inline breaker makes at once (same seed: same plane in the body
    frame, the same volumes bitwise), at its pose and motion then: mass and linear momentum of
    the parent to 1e-12, the fragments' centroid at its centre. The fragments, which carry
    their parent's forces until the next steps, are not chosen at the check that placed them.
    The fragments' shapes are registered while the steps run, where the shape table has room."""
    from warpdem.breakage import Breaker, BreakageParams

    params = [BreakageParams(enabled=True, sigma_lim0_Pa=1.0)]
    inline_sim = _spinning_grain_on_the_plate()
    chosen_at = inline_sim.positions()[0]
    assert len(Breaker(params, seed=4).check(inline_sim)) == 1
    sim = _spinning_grain_on_the_plate()
    sim.add_shapes([sphere_shape(2)] * 3)  # the table grows, and has room for two more shapes after it
    breaker = Breaker(params, seed=4, overlapped=True)
    assert breaker.check(sim) == [] and sim.model.n_grains == 1 and len(breaker.pending) == 1
    sim.step(20)
    breaker.prepare(sim)
    assert breaker.prepared.shape_ids.tolist() == [[4, 5]] and len(sim.model.shapes) == 6
    pos, vel = sim.positions()[0], sim.velocities()[0]
    mass = sim.model.grain_rows.mass[0]
    events = breaker.check(sim)
    assert len(events) == 1 and sim.model.n_grains == 2 and breaker.pending is None
    rows = sim.model.grain_rows
    np.testing.assert_array_equal(np.sort(rows.volume), np.sort(inline_sim.model.grain_rows.volume))
    assert rows.mass.sum() == pytest.approx(mass, rel=1e-12)
    np.testing.assert_allclose((rows.mass[:, None] * sim.velocities()).sum(axis=0), mass * vel, rtol=1e-12)
    np.testing.assert_allclose((rows.mass[:, None] * sim.positions()).sum(axis=0) / mass, pos, rtol=0, atol=1e-12 * D)
    assert np.linalg.norm(pos - chosen_at) > 1e-6 * D, "the grain should have moved since it was chosen"
    sim.step(1)
    breaker.check(sim)
    assert breaker.pending is not None and set(breaker.pending.rows) <= {0, 1}


def test_overlapped_cuts_of_a_world_that_stopped_breaking_are_dropped():
    from warpdem.breakage import Breaker, BreakageParams

    sim = _spinning_grain_on_the_plate()
    breaker = Breaker([BreakageParams(enabled=True, sigma_lim0_Pa=1.0)], overlapped=True)
    breaker.check(sim)
    breaker.prepare(sim)  # no room in the shape table: registered only if placed
    assert breaker.prepared.shape_ids is None
    assert breaker.check(sim, worlds=[]) == [] and breaker.pending is None and sim.model.n_grains == 1
    assert len(sim.model.shapes) == 1


def test_a_subset_of_prepared_cuts_keeps_their_registered_shapes():
    from warpdem.breakage import PreparedCuts

    pair_a, pair_b = cut(sphere_shape(1), 1.0, np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.1), cut(
        sphere_shape(1), 1.0, np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.1)
    registered = PreparedCuts([pair_a, None, pair_b], None, np.array([[5, 6], [7, 8]]))
    kept = registered.subset(np.array([False, True, True]))
    assert kept.fragments == [None, pair_b] and kept.shape_ids.tolist() == [[7, 8]]
    fresh = PreparedCuts.of([pair_a, None, pair_b]).subset(np.array([True, True, False]))
    assert fresh.shape_ids is None and fresh.shape_rows.shapes == 2
