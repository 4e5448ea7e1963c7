"""Narrow phase: contact of convex polyhedra by their plane-max signed distance functions.

The SDF of a convex polyhedron in its body frame is phi(p) = max_k (n_k . p - d_k). A contact
tests the sample points of A against B's SDF and B's against A's. One contact per pair:
overlap = deepest penetration, normal = that plane's normal in the world frame oriented from A
to B, point = depth-weighted mean of every penetrating point. Known limit: an edge-edge crossing
with no sample point inside is missed until a point enters (add edge points to the shape).
"""
import warp as wp

from .precision import mat33, quat, scalar, vec3
from .tables import DIRECTION_BINS, DIRECTION_GRID, WALL_CYLINDER, ShapeTable


@wp.func
def direction_bin(p: vec3) -> int:
    """Cube-map bin of the direction of ``p`` (any length; 0 for the origin): the face of the
    largest |component| (+x, -x, +y, -y, +z, -z), then the other two components over it, in
    increasing axis order, each cut into DIRECTION_GRID bins. ``warpdem.shapes`` gives each
    bin's central direction in the same order."""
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
        if p[0] < scalar(0.0):
            face = 1
    elif ay >= az:
        major = ay
        u = p[0]
        v = p[2]
        face = 2
        if p[1] < scalar(0.0):
            face = 3
    else:
        face = 4
        if p[2] < scalar(0.0):
            face = 5
    if major <= scalar(0.0):
        return 0
    half = scalar(0.5 * float(DIRECTION_GRID))
    iu = wp.clamp(int(wp.floor((u / major + scalar(1.0)) * half)), 0, DIRECTION_GRID - 1)
    iv = wp.clamp(int(wp.floor((v / major + scalar(1.0)) * half)), 0, DIRECTION_GRID - 1)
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
def points_against_planes(
    shapes: ShapeTable,
    shape_a: int,
    scale_a: scalar,
    rot_ab: mat33,
    t_ab: vec3,
    center_b_in_a: vec3,
    reach_b: scalar,
    shape_b: int,
    scale_b: scalar,
):
    """Sample points of A inside polyhedron B.

    ``rot_ab``, ``t_ab`` take a point of A's body frame (m) to B's body frame (m); points farther
    than ``reach_b`` (B's bounding radius) from B's centroid are skipped before any plane test.
    Returns (deepest depth m, B-frame normal of the deepest point's plane, sum of depths,
    depth-weighted sum of B-frame points). A point is inside when every plane has it strictly
    below; the first plane tested is ``plane_hint``'s for its direction.
    """
    max_depth = scalar(0.0)
    best_normal = vec3(scalar(0.0), scalar(0.0), scalar(0.0))
    weight = scalar(0.0)
    weighted_point = vec3(scalar(0.0), scalar(0.0), scalar(0.0))
    reach2 = reach_b * reach_b
    p0 = shapes.point_start[shape_a]
    n_points = shapes.point_count[shape_a]
    q0 = shapes.plane_start[shape_b]
    n_planes = shapes.plane_count[shape_b]
    inv_scale_b = scalar(1.0) / scale_b
    hints = shape_b * DIRECTION_BINS
    for k in range(n_points):
        v = shapes.points[p0 + k] * scale_a
        if wp.length_sq(v - center_b_in_a) > reach2:
            continue
        p = rot_ab * v + t_ab
        p_units = p * inv_scale_b
        # Most points tested lie outside B, and one plane proves it: the one B's surface is
        # crossed through in the point's direction (looked up, not searched). The result is
        # that of the full loop below, which an inside point still needs for its depth.
        hint = q0 + shapes.plane_hint[hints + direction_bin(p_units)]
        if wp.dot(shapes.plane_normal[hint], p_units) - shapes.plane_offset[hint] >= scalar(0.0):
            continue
        phi = scalar(-1.0e30)
        normal = vec3(scalar(0.0), scalar(0.0), scalar(0.0))
        inside = bool(True)
        for l in range(n_planes):
            d = wp.dot(shapes.plane_normal[q0 + l], p_units) - shapes.plane_offset[q0 + l]
            if d >= scalar(0.0):
                inside = False
                break
            if d > phi:
                phi = d
                normal = shapes.plane_normal[q0 + l]
        if inside:
            depth = -phi * scale_b
            weight += depth
            weighted_point += depth * p
            if depth > max_depth:
                max_depth = depth
                best_normal = normal
    return max_depth, best_normal, weight, weighted_point


@wp.func
def polyhedron_contact(
    shapes: ShapeTable,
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
):
    """Contact of polyhedra A and B: (depth m, unit normal from A to B, point), depth 0 if apart.

    Callers must pass the pair in a canonical order (A = lower index) so that both grains of a
    pair compute bitwise the same contact.
    """
    rot_a = wp.quat_to_matrix(q_a)
    rot_b = wp.quat_to_matrix(q_b)
    rot_b_t = wp.transpose(rot_b)
    rot_ab = rot_b_t * rot_a
    t_ab = rot_b_t * (x_a - x_b)
    rot_ba = wp.transpose(rot_ab)
    t_ba = wp.transpose(rot_a) * (x_b - x_a)
    depth_a, normal_a, weight_a, point_a = points_against_planes(
        shapes, shape_a, scale_a, rot_ab, t_ab, t_ba, reach_b, shape_b, scale_b
    )
    depth_b, normal_b, weight_b, point_b = points_against_planes(
        shapes, shape_b, scale_b, rot_ba, t_ba, t_ab, reach_a, shape_a, scale_a
    )
    depth = scalar(0.0)
    normal = vec3(scalar(0.0), scalar(0.0), scalar(1.0))
    point = vec3(scalar(0.0), scalar(0.0), scalar(0.0))
    weight = weight_a + weight_b
    if weight > scalar(0.0):
        # A's points lie in B: B's outward normal points towards A, so A->B is its negative.
        if depth_a >= depth_b:
            depth = depth_a
            normal = -(rot_b * normal_a)
        else:
            depth = depth_b
            normal = rot_a * normal_b
        point = (rot_b * point_a + x_b * weight_a + rot_a * point_b + x_a * weight_b) / weight
    return depth, normal, point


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
