"""Narrow phase: contact of convex polyhedra by their plane-max signed distance functions.

The SDF of a convex polyhedron in its body frame is phi(p) = max_k (n_k . p - d_k). A contact
tests the sample points of A against B's SDF and B's against A's. One contact per pair:
overlap = deepest penetration, normal = that plane's normal in the world frame oriented from A
to B, point = depth-weighted mean of every penetrating point. Known limit: an edge-edge crossing
with no sample point inside is missed until a point enters (add edge points to the shape).

Each grain's points can be taken in ``point_ranges`` contiguous ranges (``contact_range``), each
range's contact summed from zero, and the ranges added in order (``add_parts``): the same
deepest point as one loop (the first of equal depths), and the same bits whether one thread
takes every range (``polyhedron_contact``) or several threads share them (a GPU's split pairs).
One range is one loop over the points. Callers pass a pair in a canonical order (A = lower
index), so that both grains of a pair get bitwise the same contact.

A point within B's bounding sphere is tested against few of B's planes: first the one its
direction from B's centroid crosses (``ShapeTable.plane_hint``), which proves most outside
points outside, then its direction bin's near planes (``Shape.near_planes``) by decreasing
bound, up to the first bound below the nearest distance found; only a point deeper than the
lists reach (a fifth of B's bounding radius) tests every plane. The result is bitwise that of
testing every plane in order.

The points are tested against the planes in the precision of the point and plane arrays passed
(``ShapeTable.points`` and its planes, float64, or their float32 copies): in a pair's body
frames and in shape units, so that float32 resolves about 1e-7 of a grain's size. The pair's
frames are computed in float64 and rounded to that precision; the contact is returned in
float64 (``ContactPart``).
"""
from typing import Any

import warp as wp

from .precision import mat33, quat, scalar, vec3
from .tables import DIRECTION_BINS, DIRECTION_GRID, WALL_CYLINDER, ShapeTable

# How far rounding can move a point taken from one grain's frame into the other's, relative
# to the pair's size: 16 float32 epsilons (in float64 too, where it costs a few plane tests).
FRAME_ROUNDING = wp.constant(16.0 * 1.1920929e-7)


@wp.func
def direction_bin(p: Any) -> int:
    """Cube-map bin of the direction of ``p`` (any length; 0 for the origin): the face of the
    largest |component| (+x, -x, +y, -y, +z, -z), then the other two components over it, in
    increasing axis order, each cut into DIRECTION_GRID bins. ``warpdem.shapes`` gives each
    bin's central direction in the same order."""
    zero = type(p[0])(0.0)  # in p's precision
    ax = wp.abs(p[0])
    ay = wp.abs(p[1])
    az = wp.abs(p[2])
    face = int(0)
    major = az
    u = p[0]
    v = p[1]
    if ax >= ay and ax >= az:
        major = ax
        u = p[1]
        v = p[2]
        if p[0] < zero:
            face = 1
    elif ay >= az:
        major = ay
        u = p[0]
        v = p[2]
        face = 2
        if p[1] < zero:
            face = 3
    else:
        face = 4
        if p[2] < zero:
            face = 5
    if major <= zero:
        return 0
    half = type(p[0])(0.5 * float(DIRECTION_GRID))
    iu = wp.clamp(int(wp.floor((u / major + type(p[0])(1.0)) * half)), 0, DIRECTION_GRID - 1)
    iv = wp.clamp(int(wp.floor((v / major + type(p[0])(1.0)) * half)), 0, DIRECTION_GRID - 1)
    return (face * DIRECTION_GRID + iu) * DIRECTION_GRID + iv


@wp.func
def sphere_meets_box(shapes: ShapeTable, shape: int, scale: scalar, x: vec3, rot: mat33, centre: vec3, radius: scalar) -> bool:
    """Whether a sphere (``centre`` m, ``radius`` m) reaches the body-frame box about a grain
    (``shape``, ``scale`` m per unit, at ``x`` with rotation ``rot``). A grain is inside its box
    and another grain inside its bounding sphere, so False proves the two apart."""
    local = wp.transpose(rot) * (centre - x)
    low = shapes.box_low[shape] * scale
    high = shapes.box_high[shape] * scale
    nearest = vec3(wp.clamp(local[0], low[0], high[0]), wp.clamp(local[1], low[1], high[1]), wp.clamp(local[2], low[2], high[2]))
    return wp.length_sq(local - nearest) <= radius * radius


@wp.func
def plane_distance(plane_normal: wp.array(dtype=Any), plane_offset: wp.array(dtype=Any), plane: int, p: Any):
    """Signed distance of ``p`` (shape units) from ``plane``, positive outside. One expression
    for every test of a plane, so that two planes tie exactly wherever they are tested."""
    return wp.dot(plane_normal[plane], p) - plane_offset[plane]


@wp.func
def nearer_plane(d: Any, plane: int, phi: Any, nearest: int):
    """(phi, nearest) after testing ``plane`` at signed distance ``d`` against the nearest so
    far: the nearer one, the lower index where they tie (testing every plane in order)."""
    if d > phi or (d == phi and plane < nearest):
        return d, plane
    return phi, nearest


@wp.func
def points_against_planes(
    shapes: ShapeTable,
    points: wp.array(dtype=Any),  # shapes.points or shapes.points_f32: the test's precision
    plane_normal: wp.array(dtype=Any),  # likewise shapes.plane_normal or its float32 copy
    plane_offset: wp.array(dtype=Any),
    shape_a: int,
    scale_a: Any,
    rot_ab: Any,
    t_ab: Any,
    center_b_in_a: Any,
    reach_b: Any,
    shape_b: int,
    scale_b: Any,
    point_range: int,
    point_ranges: int,
):
    """Sample points of A inside polyhedron B, of A's points those in range ``point_range`` of
    ``point_ranges`` contiguous ranges, in the precision of ``plane_offset``.

    ``rot_ab``, ``t_ab`` take a point of A's body frame (m) to B's body frame (m); points farther
    than ``reach_b`` (B's bounding radius) from B's centroid are skipped before any plane test.
    Returns (deepest depth m, B-frame normal of the deepest point's plane, sum of depths,
    depth-weighted sum of B-frame points). A point is inside when every plane has it strictly
    below; its depth is its nearest plane's distance, the lowest such plane's normal where
    planes tie: the result of testing every plane in order. The first plane tested is
    ``plane_hint``'s for the point's direction, then the direction bin's near planes.
    """
    zero = plane_offset.dtype(0.0)
    max_depth = zero
    best_normal = wp.vector(zero, zero, zero)
    weight = zero
    weighted_point = wp.vector(zero, zero, zero)
    reach2 = reach_b * reach_b
    p0 = shapes.point_start[shape_a]
    n_points = shapes.point_count[shape_a]
    q0 = shapes.plane_start[shape_b]
    n_planes = shapes.plane_count[shape_b]
    inv_scale_b = plane_offset.dtype(1.0) / scale_b
    # A near plane's bound holds for |p| up to B's bounding radius; rounding in taking a point
    # of A (within reach_b of B's centroid, |v| <= |c| + reach_b) into B's frame can put it
    # beyond that by a few epsilons of the pair's size, which may be A's. The bounds and the
    # floor are compared with that slack added (shape units of B).
    slack = plane_offset.dtype(FRAME_ROUNDING) * (plane_offset.dtype(2.0) * wp.length(center_b_in_a) + reach_b) * inv_scale_b
    floor = plane_offset.dtype(shapes.near_plane_floor[shape_b]) + slack
    bins = shape_b * DIRECTION_BINS
    for k in range(n_points * point_range // point_ranges, n_points * (point_range + 1) // point_ranges):
        v = points[p0 + k] * scale_a
        if wp.length_sq(v - center_b_in_a) > reach2:
            continue
        p = rot_ab * v + t_ab
        p_units = p * inv_scale_b
        # Most points tested lie outside B, and one plane proves it: the one B's surface is
        # crossed through in the point's direction (looked up, not searched).
        b = bins + direction_bin(p_units)
        nearest = q0 + shapes.plane_hint[b]
        phi = plane_distance(plane_normal, plane_offset, nearest, p_units)
        if phi >= zero:
            continue
        # The signed distance phi of the nearest plane so far only grows, and the bin's near
        # planes come by decreasing bound on theirs, so the first bound below phi ends the
        # search: no later plane can reach phi, and a plane with the point outside has a bound
        # of at least 0 > phi. A few of some 80 planes are tested where every one was.
        inside = bool(True)
        e0 = shapes.near_plane_start[b]
        for e in range(e0, e0 + shapes.near_plane_count[b]):
            if plane_offset.dtype(shapes.near_plane_bound[e]) + slack < phi:
                break
            l = q0 + shapes.near_plane[e]
            d = plane_distance(plane_normal, plane_offset, l, p_units)
            if d >= zero:
                inside = False
                break
            phi, nearest = nearer_plane(d, l, phi, nearest)
        if not inside:
            continue
        if phi < floor:  # deeper than the lists reach (rare): the nearest plane may be unlisted
            for l in range(q0, q0 + n_planes):
                d = plane_distance(plane_normal, plane_offset, l, p_units)
                if d >= zero:  # not reached while the bounds hold; if one did not, the loop decides
                    inside = False
                    break
                phi, nearest = nearer_plane(d, l, phi, nearest)
            if not inside:
                continue
        depth = -phi * scale_b
        weight += depth
        weighted_point += depth * p
        if depth > max_depth:
            max_depth = depth
            best_normal = plane_normal[nearest]
    return max_depth, best_normal, weight, weighted_point


@wp.struct
class ContactPart:
    """A pair's narrow phase over some of its point ranges: A's points in B and B's in A.
    World frame."""

    depth_a: scalar  # deepest of A's points inside B, m (0: none)
    normal_a: vec3  # unit normal from A to B of that point's plane of B
    depth_b: scalar  # deepest of B's points inside A, m
    normal_b: vec3  # unit normal from A to B of that point's plane of A
    weight: scalar  # sum of the depths of every point inside, m
    weighted_point: vec3  # depth-weighted sum of those points, m^2


@wp.struct
class PairFrames:
    """Rotations between a pair's body frames and the world: computed once for all ranges."""

    rot_a: mat33  # A's body frame to the world
    rot_b: mat33
    rot_ab: mat33  # A's body frame to B's
    t_ab: vec3  # A's centroid in B's frame, m
    rot_ba: mat33
    t_ba: vec3


@wp.func
def pair_frames(x_a: vec3, q_a: quat, x_b: vec3, q_b: quat) -> PairFrames:
    f = PairFrames()
    f.rot_a = wp.quat_to_matrix(q_a)
    f.rot_b = wp.quat_to_matrix(q_b)
    rot_b_t = wp.transpose(f.rot_b)
    f.rot_ab = rot_b_t * f.rot_a
    f.t_ab = rot_b_t * (x_a - x_b)
    f.rot_ba = wp.transpose(f.rot_ab)
    f.t_ba = wp.transpose(f.rot_a) * (x_b - x_a)
    return f


@wp.func
def rounded_vec(like: wp.array(dtype=Any), v: vec3):
    """``v`` in the precision of ``like``'s elements."""
    return wp.vector(like.dtype(v[0]), like.dtype(v[1]), like.dtype(v[2]))


@wp.func
def rounded_mat(like: wp.array(dtype=Any), m: mat33):
    """``m`` in the precision of ``like``'s elements."""
    return wp.matrix_from_rows(rounded_vec(like, m[0]), rounded_vec(like, m[1]), rounded_vec(like, m[2]))


@wp.func
def rounded_frames(like: wp.array(dtype=Any), f: PairFrames):
    """(rot_a, rot_b, rot_ab, t_ab, rot_ba, t_ba) of ``f`` in the precision of ``like``'s
    elements: once a pair, so that its float64 frames are not kept through the point loops."""
    return (rounded_mat(like, f.rot_a), rounded_mat(like, f.rot_b), rounded_mat(like, f.rot_ab), rounded_vec(like, f.t_ab),
            rounded_mat(like, f.rot_ba), rounded_vec(like, f.t_ba))


@wp.func
def contact_range(
    shapes: ShapeTable,
    points: wp.array(dtype=Any),  # shapes.points or its float32 copy, and likewise the planes
    plane_normal: wp.array(dtype=Any),
    plane_offset: wp.array(dtype=Any),
    rot_a: Any,  # the pair's frames (PairFrames) in the precision of plane_offset: rounded_frames
    rot_b: Any,
    rot_ab: Any,
    t_ab: Any,
    rot_ba: Any,
    t_ba: Any,
    shape_a: int,
    scale_a: scalar,
    reach_a: scalar,
    x_a: vec3,
    shape_b: int,
    scale_b: scalar,
    reach_b: scalar,
    x_b: vec3,
    point_range: int,
    point_ranges: int,
) -> ContactPart:
    """The contact of polyhedra A and B over range ``point_range`` of ``point_ranges`` of each
    one's points, tested in the precision of ``plane_offset`` (float64 rounds nothing); the
    pieces are turned into the world frame in that precision too, and then added in float64."""
    scale_a_p = plane_offset.dtype(scale_a)
    scale_b_p = plane_offset.dtype(scale_b)
    depth_a, normal_a, weight_a, point_a = points_against_planes(
        shapes, points, plane_normal, plane_offset, shape_a, scale_a_p, rot_ab, t_ab, t_ba,
        plane_offset.dtype(reach_b), shape_b, scale_b_p, point_range, point_ranges,
    )
    depth_b, normal_b, weight_b, point_b = points_against_planes(
        shapes, points, plane_normal, plane_offset, shape_b, scale_b_p, rot_ba, t_ba, t_ab,
        plane_offset.dtype(reach_a), shape_a, scale_a_p, point_range, point_ranges,
    )
    out = ContactPart()
    out.depth_a = scalar(depth_a)
    # A's points lie in B: B's outward normal points towards A, so A->B is its negative.
    out.normal_a = -vec3(rot_b * normal_a)
    out.depth_b = scalar(depth_b)
    out.normal_b = vec3(rot_a * normal_b)
    out.weight = scalar(weight_a) + scalar(weight_b)
    out.weighted_point = vec3(rot_b * point_a) + x_b * scalar(weight_a) + vec3(rot_a * point_b) + x_a * scalar(weight_b)
    return out


@wp.func
def add_parts(total: ContactPart, part: ContactPart) -> ContactPart:
    """``total`` of the earlier parts with ``part`` added: an equal depth keeps the earlier
    point, as one thread's loop does."""
    out = total
    if part.depth_a > total.depth_a:
        out.depth_a = part.depth_a
        out.normal_a = part.normal_a
    if part.depth_b > total.depth_b:
        out.depth_b = part.depth_b
        out.normal_b = part.normal_b
    out.weight = total.weight + part.weight
    out.weighted_point = total.weighted_point + part.weighted_point
    return out


@wp.func
def contact_of_parts(c: ContactPart):
    """(depth m, unit normal from A to B, point) of a pair's parts added up; depth 0 if apart."""
    depth = scalar(0.0)
    normal = vec3(scalar(0.0), scalar(0.0), scalar(1.0))
    point = vec3(scalar(0.0), scalar(0.0), scalar(0.0))
    if c.weight > scalar(0.0):
        if c.depth_a >= c.depth_b:
            depth = c.depth_a
            normal = c.normal_a
        else:
            depth = c.depth_b
            normal = c.normal_b
        point = c.weighted_point / c.weight
    return depth, normal, point


@wp.func
def polyhedron_contact(
    shapes: ShapeTable,
    points: wp.array(dtype=Any),  # shapes.points or its float32 copy, and likewise the planes
    plane_normal: wp.array(dtype=Any),
    plane_offset: wp.array(dtype=Any),
    shape_a: int,
    scale_a: scalar,
    reach_a: scalar,
    x_a: vec3,
    q_a: quat,
    shape_b: int,
    scale_b: scalar,
    reach_b: scalar,
    x_b: vec3,
    q_b: quat,
    point_ranges: int,
) -> ContactPart:
    """The contact of polyhedra A and B, its ``point_ranges`` ranges in one thread
    (``contact_of_parts`` gives its depth, normal and point)."""
    rot_a, rot_b, rot_ab, t_ab, rot_ba, t_ba = rounded_frames(plane_offset, pair_frames(x_a, q_a, x_b, q_b))
    total = contact_range(shapes, points, plane_normal, plane_offset, rot_a, rot_b, rot_ab, t_ab, rot_ba, t_ba,
                          shape_a, scale_a, reach_a, x_a, shape_b, scale_b, reach_b, x_b, 0, point_ranges)
    for point_range in range(1, point_ranges):
        total = add_parts(total, contact_range(
            shapes, points, plane_normal, plane_offset, rot_a, rot_b, rot_ab, t_ab, rot_ba, t_ba,
            shape_a, scale_a, reach_a, x_a, shape_b, scale_b, reach_b, x_b, point_range, point_ranges,
        ))
    return total


@wp.func
def wall_contact(
    shapes: ShapeTable,
    shape: int,
    scale: scalar,
    reach: scalar,
    x: vec3,
    q: quat,
    kind: int,
    wall_point: vec3,
    wall_normal: vec3,
    wall_radius: scalar,
):
    """Contact of a polyhedral grain with an analytic wall: (depth m, normal grain->wall, point)."""
    depth = scalar(0.0)
    normal = vec3(scalar(0.0), scalar(0.0), scalar(1.0))
    weight = scalar(0.0)
    weighted_point = vec3(scalar(0.0), scalar(0.0), scalar(0.0))
    p0 = shapes.point_start[shape]
    n_points = shapes.point_count[shape]
    rot = wp.quat_to_matrix(q)
    if kind == WALL_CYLINDER:
        rel = x - wall_point
        radial = wp.sqrt(rel[0] * rel[0] + rel[1] * rel[1])
        if radial + reach > wall_radius:
            for k in range(n_points):
                p = x + rot * (shapes.points[p0 + k] * scale)
                r = p - wall_point
                r_xy = wp.sqrt(r[0] * r[0] + r[1] * r[1])
                d = r_xy - wall_radius
                if d > scalar(0.0):
                    weight += d
                    weighted_point += d * p
                    if d > depth:
                        depth = d
                        normal = vec3(r[0] / r_xy, r[1] / r_xy, scalar(0.0))
    else:
        center_distance = wp.dot(wall_normal, x - wall_point)
        if center_distance < reach:
            normal_body = wp.transpose(rot) * wall_normal
            for k in range(n_points):
                v = shapes.points[p0 + k] * scale
                d = -(center_distance + wp.dot(normal_body, v))
                if d > scalar(0.0):
                    weight += d
                    weighted_point += d * (x + rot * v)
                    if d > depth:
                        depth = d
            normal = -wall_normal
    point = x
    if weight > scalar(0.0):
        point = weighted_point / weight
    return depth, normal, point
