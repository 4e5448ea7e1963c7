"""Narrow phase against a plain numpy evaluation of its definition, and the cube-map lookup of
the plane tested first."""
import dataclasses
from typing import Any

import numpy as np
import pytest
import warp as wp

from warpdem.kernels.narrow_phase import contact_of_parts, direction_bin, points_against_planes, polyhedron_contact, sphere_meets_box
from warpdem.kernels.precision import quat, scalar, vec3
from warpdem.kernels.tables import DIRECTION_BINS, ShapeTable
from warpdem.packing import random_orientations
from warpdem.scene import shape_table
from warpdem.simulation import narrow_phase_arrays
from warpdem.shapes import box_shape, direction_bin_centres, sand_grain_shape, sphere_shape
from warpdem.types import quat_to_matrix

# The GPU is tested where there is one (the device machine); CI has none.
DEVICES = ["cpu"] + (["cuda:0"] if wp.get_cuda_device_count() > 0 else [])


@wp.kernel
def _bins(directions: wp.array(dtype=vec3), bins_out: wp.array(dtype=wp.int32)):
    i = wp.tid()
    bins_out[i] = direction_bin(directions[i])


@wp.kernel
def _contacts(
    shapes: ShapeTable,
    points: wp.array(dtype=Any),  # the narrow phase's precision: shapes.points or its float32 copy
    plane_normal: wp.array(dtype=Any),
    plane_offset: wp.array(dtype=Any),
    shape: wp.array(dtype=wp.int32),
    scale: wp.array(dtype=scalar),
    reach: wp.array(dtype=scalar),
    pos: wp.array(dtype=vec3),
    orientation: wp.array(dtype=quat),
    point_ranges: int,
    depth_out: wp.array(dtype=scalar),
    normal_out: wp.array(dtype=vec3),
    point_out: wp.array(dtype=vec3),
    kept_out: wp.array(dtype=wp.int32),
):
    """Contact of each pair (grains 2i, 2i+1), its points in ``point_ranges`` ranges, and
    find_candidates' box test both ways."""
    i = wp.tid()
    a = 2 * i
    b = 2 * i + 1
    depth, normal, point = contact_of_parts(polyhedron_contact(
        shapes, points, plane_normal, plane_offset, shape[a], scale[a], reach[a], pos[a], orientation[a], shape[b], scale[b], reach[b], pos[b], orientation[b],
        point_ranges,
    ))
    depth_out[i] = depth
    normal_out[i] = normal
    point_out[i] = point
    box_a = sphere_meets_box(shapes, shape[a], scale[a], pos[a], wp.quat_to_matrix(orientation[a]), pos[b], reach[b])
    box_b = sphere_meets_box(shapes, shape[b], scale[b], pos[b], wp.quat_to_matrix(orientation[b]), pos[a], reach[a])
    kept_out[i] = wp.where(box_a and box_b, 1, 0)


def _evaluate(shapes, shape, scale, reach, pos, orientation, device, point_ranges=1, precision="float64"):
    """The kernels' (depth, normal, point, kept by the box test) of each pair (grains 2i, 2i+1)."""
    pairs = len(shape) // 2
    outputs = [wp.zeros(pairs, dtype=dtype, device=device) for dtype in (scalar, vec3, vec3, wp.int32)]
    arrays = [wp.array(values, dtype=dtype, device=device) for values, dtype in
              ((shape, wp.int32), (scale, scalar), (reach, scalar), (pos, vec3), (orientation, quat))]
    table = shape_table(shapes, device)
    wp.launch(_contacts, dim=pairs, inputs=[table, *narrow_phase_arrays(table, precision), *arrays, point_ranges],
              outputs=outputs, device=device)
    return [a.numpy() for a in outputs]


def test_each_bin_centre_falls_in_its_own_bin():
    centres = direction_bin_centres()
    assert centres.shape == (DIRECTION_BINS, 3)
    rng = np.random.default_rng(0)
    # a bin's centre, scaled and nudged by far less than half a bin, stays in that bin
    directions = np.concatenate([centres * 3.7, centres + rng.normal(scale=1e-3, size=centres.shape)])
    bins = wp.zeros(len(directions), dtype=wp.int32, device="cpu")
    wp.launch(_bins, dim=len(directions), inputs=[wp.array(directions, dtype=vec3, device="cpu")], outputs=[bins], device="cpu")
    expected = np.tile(np.arange(DIRECTION_BINS), 2)
    np.testing.assert_array_equal(bins.numpy(), expected)


def test_exit_plane_is_crossed_by_the_ray_along_the_bin_centre():
    shape = sand_grain_shape(np.random.default_rng(3), elongation=0.7, flatness=0.6, angularity=0.5)
    centres = direction_bin_centres()
    plane = shape.exit_planes
    cos = np.einsum("ij,ij->i", shape.plane_normals[plane], centres)
    assert np.all(cos > 0.0)
    exit_point = centres * (shape.plane_offsets[plane] / cos)[:, None]
    # the exit point lies on the surface: no plane has it outside, its own plane has it on
    distance = exit_point @ shape.plane_normals.T - shape.plane_offsets
    assert np.all(distance.max(axis=1) <= 1e-12)
    assert np.all(np.abs(distance[np.arange(len(plane)), plane]) <= 1e-12)


def test_near_planes_bound_every_plane_that_a_point_of_their_bin_can_have_nearest():
    """``Shape.near_planes`` for an irregular grain, an icosphere and a box, at 40,000 random
    points within each one's bounding sphere (half of them on it, where the bounds are
    tightest), binned by the kernels' ``direction_bin``: every listed plane's signed distance
    n.p - o is within its bound, the bounds decrease within a bin, and every unlisted plane has
    the point below the floor; so the nearest plane of a point no deeper than the floor is
    listed. The lists are short (the reason for them): under half the planes."""
    rng = np.random.default_rng(5)
    for shape in (sand_grain_shape(rng, elongation=0.7, flatness=0.6, angularity=0.8), sphere_shape(1), box_shape([1, 2, 3])):
        near = shape.near_planes
        direction = rng.normal(size=(40000, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        radius = shape.bound_radius * np.where(np.arange(40000) % 2 == 0, 1.0, rng.uniform(size=40000))
        points = direction * radius[:, None]
        bins = wp.zeros(len(points), dtype=wp.int32, device="cpu")
        wp.launch(_bins, dim=len(points), inputs=[wp.array(points, dtype=vec3, device="cpu")], outputs=[bins], device="cpu")
        entry_bin = np.repeat(np.arange(DIRECTION_BINS), near.count)
        bound = np.full((DIRECTION_BINS, len(shape.plane_offsets)), -np.inf)
        bound[entry_bin, near.plane] = near.bound
        listed = np.isfinite(bound)[bins.numpy()]
        distance = points @ shape.plane_normals.T - shape.plane_offsets
        assert np.all(distance[listed] <= bound[bins.numpy()][listed])
        assert np.all(distance[~listed] < near.floor)
        assert np.all((np.diff(near.bound) <= 0.0) | (np.diff(entry_bin) > 0))
        assert near.count.min() >= 1 and near.count.mean() < 0.5 * len(shape.plane_offsets)


@wp.kernel
def _each_point_against_planes(
    shapes: ShapeTable,
    cloud: int,
    shape: int,
    reach: scalar,
    depth_out: wp.array(dtype=scalar),
    normal_out: wp.array(dtype=vec3),
    every_depth_out: wp.array(dtype=scalar),
    every_normal_out: wp.array(dtype=vec3),
    ties_out: wp.array(dtype=wp.int32),
):
    """Point k of shape ``cloud`` against the planes of ``shape``, both in one frame at scale 1:
    by points_against_planes (its point range k of one point each), and by testing every plane
    in index order from -1e30 with a strict > (what the kernel did before its near planes):
    the depth, the normal, and how many planes tie at the nearest distance."""
    k = wp.tid()
    n = shapes.point_count[cloud]
    one = scalar(1.0)
    zero = vec3(scalar(0.0), scalar(0.0), scalar(0.0))
    identity = wp.identity(n=3, dtype=scalar)
    depth, normal, _weight, _weighted = points_against_planes(
        shapes, shapes.points, shapes.plane_normal, shapes.plane_offset, cloud, one, identity, zero, zero, reach, shape, one, k, n)
    depth_out[k] = depth
    normal_out[k] = normal
    p = shapes.points[shapes.point_start[cloud] + k]
    if wp.length_sq(p) > reach * reach:
        return
    q0 = shapes.plane_start[shape]
    phi = scalar(-1.0e30)
    best = zero
    ties = int(0)
    inside = bool(True)
    for l in range(shapes.plane_count[shape]):
        d = wp.dot(shapes.plane_normal[q0 + l], p) - shapes.plane_offset[q0 + l]
        if d >= scalar(0.0):
            inside = False
        if d > phi:
            phi = d
            best = shapes.plane_normal[q0 + l]
            ties = 1
        elif d == phi:
            ties += 1
    if inside:
        every_depth_out[k] = -phi
        every_normal_out[k] = best
        ties_out[k] = ties


@pytest.mark.parametrize("device", DEVICES)
def test_near_planes_give_bitwise_the_nearest_of_every_plane_where_planes_tie(device):
    """A lattice of points in and about a cube, a box and an icosphere, many of them
    equidistant from two or three planes to the last bit: ``points_against_planes`` (hint,
    near planes, fallback below the floor) gives bitwise the depth and normal of testing every
    plane in index order, the first of equal distances; the ties are broken by plane index, not
    by the order of a bin's list. (On a GPU this also checks that the three places computing a
    plane's distance round it alike.)"""
    for shape, ties_at_least in ((box_shape([1.0, 1.0, 1.0]), 500), (box_shape([1.0, 2.0, 3.0]), 200), (sphere_shape(1), 200)):
        radius = shape.bound_radius
        # one lattice symmetric about the centroid, one of exact multiples of 1/8 (shape units);
        # under 46,340 points, as a range's first point, count * range // ranges, is an int32
        lattices = [np.linspace(-radius, radius, 25), np.arange(-np.ceil(8 * radius), np.ceil(8 * radius) + 1) / 8]
        lattice = np.concatenate([np.stack(np.meshgrid(a, a, a, indexing="ij"), axis=-1).reshape(-1, 3) for a in lattices])
        cloud = dataclasses.replace(shape, points=np.concatenate([lattice, 0.5 * shape.vertices, 0.999 * shape.vertices]))
        n = len(cloud.points)
        assert n < 46340
        table = shape_table([shape, cloud], device)
        outputs = [wp.zeros(n, dtype=dtype, device=device) for dtype in (scalar, vec3, scalar, vec3, wp.int32)]
        wp.launch(_each_point_against_planes, dim=n, inputs=[table, 1, 0, radius], outputs=outputs, device=device)
        depth, normal, every_depth, every_normal, ties = (a.numpy() for a in outputs)
        assert (ties > 1).sum() >= ties_at_least  # the lattice puts points where planes tie
        inside, deep = depth > 0.0, depth > -shape.near_planes.floor  # deep: below the floor, every plane tested
        assert inside.sum() > 500 and 0 < deep.sum() < inside.sum()
        np.testing.assert_array_equal(depth, every_depth)
        np.testing.assert_array_equal(normal, every_normal)


def _points_inside(points_a, rot_a, x_a, s_a, shape_b, rot_b, x_b, s_b):
    """(depths m, B-frame normals, world points) of A's sample points strictly inside B."""
    world = x_a + (points_a * s_a) @ rot_a.T
    in_b = ((world - x_b) @ rot_b) / s_b
    distance = in_b @ shape_b.plane_normals.T - shape_b.plane_offsets
    inside = np.all(distance < 0.0, axis=1)
    deepest_plane = np.argmax(distance, axis=1)
    depth = -distance.max(axis=1) * s_b
    return depth[inside], shape_b.plane_normals[deepest_plane[inside]], world[inside]


def _reference_contact(shape_a, s_a, x_a, q_a, shape_b, s_b, x_b, q_b):
    rot_a, rot_b = quat_to_matrix(q_a[None])[0], quat_to_matrix(q_b[None])[0]
    d_a, n_a, p_a = _points_inside(shape_a.points, rot_a, x_a, s_a, shape_b, rot_b, x_b, s_b)
    d_b, n_b, p_b = _points_inside(shape_b.points, rot_b, x_b, s_b, shape_a, rot_a, x_a, s_a)
    weight = d_a.sum() + d_b.sum()
    if weight == 0.0:
        return 0.0, None, None
    if len(d_b) == 0 or (len(d_a) and d_a.max() >= d_b.max()):
        depth, normal = d_a.max(), -(rot_b @ n_a[np.argmax(d_a)])
    else:
        depth, normal = d_b.max(), rot_a @ n_b[np.argmax(d_b)]
    point = ((d_a[:, None] * p_a).sum(axis=0) + (d_b[:, None] * p_b).sum(axis=0)) / weight
    return depth, normal, point


def _random_pairs(pairs: int, rng):
    """Pairs (grains 2i, 2i+1) of irregular grains and icospheres of 0.5-1 mm in random poses,
    from apart to overlapping by a quarter of a diameter: (shapes, shape index, scale m/unit,
    bounding radius m, position m, orientation)."""
    shapes = [sand_grain_shape(rng, elongation=0.7, flatness=0.6, angularity=a) for a in (0.2, 0.5, 0.8)] + [sphere_shape(1)]
    shape = rng.integers(0, len(shapes), size=2 * pairs).astype(np.int32)
    diameter = rng.uniform(0.5e-3, 1.0e-3, size=2 * pairs)
    scale = diameter / np.array([shapes[k].equivalent_diameter for k in shape])
    reach = scale * np.array([shapes[k].bound_radius for k in shape])
    direction = rng.normal(size=(pairs, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    gap = (0.5 * (diameter[0::2] + diameter[1::2])) * rng.uniform(0.75, 1.05, size=pairs)
    pos = np.zeros((2 * pairs, 3))
    pos[1::2] = direction * gap[:, None]
    pos += rng.uniform(-5e-3, 5e-3, size=(pairs, 1, 3)).repeat(2, axis=1).reshape(-1, 3)
    orientation = random_orientations(2 * pairs, rng)
    return shapes, shape, scale, reach, pos, orientation


@pytest.mark.parametrize("point_ranges", [1, 8])
@pytest.mark.parametrize("device", DEVICES)
def test_polyhedron_contact_equals_the_definition_for_random_irregular_pairs(device, point_ranges):
    """Deepest penetrating sample point, its plane's normal and the depth-weighted contact
    point, as the module docstring defines them, for 400 pairs of irregular grains in random
    poses (``_random_pairs``), the points in one loop or in 8 ranges; equal to 1e-12 relative."""
    pairs = 400
    shapes, shape, scale, reach, pos, orientation = _random_pairs(pairs, np.random.default_rng(11))

    depth, normal, point, _ = _evaluate(shapes, shape, scale, reach, pos, orientation, device, point_ranges)
    touching = 0
    for i in range(pairs):
        a, b = 2 * i, 2 * i + 1
        ref_depth, ref_normal, ref_point = _reference_contact(
            shapes[shape[a]], scale[a], pos[a], orientation[a], shapes[shape[b]], scale[b], pos[b], orientation[b]
        )
        if ref_depth == 0.0:
            assert depth[i] == 0.0
            continue
        touching += 1
        np.testing.assert_allclose(depth[i], ref_depth, rtol=1e-12)
        np.testing.assert_allclose(normal[i], ref_normal, atol=1e-12)
        np.testing.assert_allclose(point[i], ref_point, rtol=0, atol=1e-12 * np.abs(ref_point).max())
    assert 100 < touching < pairs  # both touching and separate pairs were tested


@pytest.mark.parametrize("device", DEVICES)
def test_the_float32_narrow_phase_is_the_definition_to_its_rounding(device):
    """The points tested against the planes in float32 (``Simulation(narrow_phase_precision=
    "float32")``), 2,000 pairs of ``_random_pairs``: the same pairs touch, and depth, normal
    and contact point are those of the definition to float32's rounding of body-frame
    coordinates in shape units. Found: depth within 1.4e-7 of the pair's size (6e-5 of the
    shallowest depth, which is 3.6e-4 of the size), normals within 1.3e-7 (turned into the
    world frame in float32), points within 1.1e-6 of the size; the bounds are twice that. A point within rounding of two planes could
    take the other one's normal; none of these 1,568 contacts does."""
    pairs = 2000
    shapes, shape, scale, reach, pos, orientation = _random_pairs(pairs, np.random.default_rng(11))
    exact = _evaluate(shapes, shape, scale, reach, pos, orientation, device)
    rounded = _evaluate(shapes, shape, scale, reach, pos, orientation, device, precision="float32")
    size = 2.0 * reach[0::2]
    touching = exact[0] > 0.0
    assert 1000 < touching.sum() < pairs
    np.testing.assert_array_equal(rounded[0] > 0.0, touching)
    assert np.any(rounded[0] != exact[0])  # the points were tested in float32, not float64
    assert np.all(np.abs(rounded[0] - exact[0])[touching] < 3e-7 * size[touching])
    assert np.all(np.linalg.norm(rounded[1] - exact[1], axis=1)[touching] < 2.6e-7)
    assert np.all(np.linalg.norm(rounded[2] - exact[2], axis=1)[touching] < 2.2e-6 * size[touching])


def test_box_against_sphere_never_rejects_a_touching_pair():
    """find_candidates' test (each grain's body-frame box against the other's bounding sphere)
    keeps every pair that touches by the definition, in 2,000 random pairs, and rejects some
    that do not (else it would filter nothing)."""
    pairs = 2000
    shapes, shape, scale, reach, pos, orientation = _random_pairs(pairs, np.random.default_rng(12))
    kept = _evaluate(shapes, shape, scale, reach, pos, orientation, "cpu")[3].astype(bool)
    touching = np.array([
        _reference_contact(shapes[shape[2 * i]], scale[2 * i], pos[2 * i], orientation[2 * i],
                           shapes[shape[2 * i + 1]], scale[2 * i + 1], pos[2 * i + 1], orientation[2 * i + 1])[0] > 0.0
        for i in range(pairs)
    ])
    spheres_overlap = np.linalg.norm(pos[0::2] - pos[1::2], axis=1) < reach[0::2] + reach[1::2]
    assert touching.sum() > 200
    assert np.all(kept[touching])
    assert (~kept & spheres_overlap & ~touching).sum() > 50
