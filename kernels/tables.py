"""Device-side tables shared by the kernels (Warp structs of struct-of-arrays buffers).

Static data (changed only by the host between kernel launches: setup and breakage):
``ShapeTable``, ``GrainTable``, ``WorldTable``, ``WallTable``. Dynamic data lives in
``warpdem.types.Data`` as plain arrays. Per-world and per-wall items are indexed
``[world]`` and ``[world, wall]`` so that many independent samples share one launch.
"""
import warp as wp

from .precision import scalar, vec3

# Wall kinds (WallTable.kind)
WALL_PLANE = wp.constant(0)  # half-space n.(x - p) >= 0 is inside the container
WALL_CYLINDER = wp.constant(1)  # inner surface of a cylinder with axis z through p, radius r

# Cube-map resolution of ShapeTable.plane_hint and of its near-plane lists: directions from a
# shape's centroid fall in 6 x DIRECTION_GRID x DIRECTION_GRID bins (narrow_phase.direction_bin).
DIRECTION_GRID = wp.constant(8)
DIRECTION_BINS = wp.constant(6 * 8 * 8)

# GrainTable.world of an empty row: the table has room for more grains than it holds (breakage
# appends fragments), the per-grain kernels run over every row and return at once for these.
EMPTY_ROW = wp.constant(-1)


@wp.struct
class Material:
    """Contact law of one world (PFC linear model, deformability form)."""

    pp_modulus: scalar  # effective modulus E* particle-particle, Pa
    pw_modulus: scalar  # effective modulus E* particle-wall, Pa
    stiffness_ratio: scalar  # kn / ks
    pp_friction: scalar  # Coulomb coefficient particle-particle
    pw_friction: scalar  # Coulomb coefficient particle-wall
    rolling_friction: scalar  # rolling resistance coefficient mu_r (PFC rrlinear; 0 = off)
    damping_ratio: scalar  # critical damping ratio beta of the normal and shear dashpots
    local_damping: scalar  # PFC local damping coefficient alpha (0 = off)
    density_scale: scalar  # density factor (1 = physical): mass in inertia and weight alike


@wp.struct
class ShapeTable:
    """Convex polyhedra in their principal body frame, flat CSR ranges, in shape units.

    A grain's geometry is its shape scaled by ``GrainTable.scale`` (metres per shape unit), so
    that many grains can share one template.
    """

    point_start: wp.array(dtype=wp.int32)
    point_count: wp.array(dtype=wp.int32)
    points: wp.array(dtype=vec3)  # contact sample points (vertices, optionally edge points)
    plane_start: wp.array(dtype=wp.int32)
    plane_count: wp.array(dtype=wp.int32)
    plane_normal: wp.array(dtype=vec3)  # outward unit normals
    plane_offset: wp.array(dtype=scalar)  # inside: dot(normal, p) <= offset
    box_low: wp.array(dtype=vec3)  # [shape] lower corner of the body-frame box about the polyhedron
    box_high: wp.array(dtype=vec3)  # [shape] upper corner
    # [shape * DIRECTION_BINS + bin]: index within the shape of the plane through which the ray
    # from the centroid along the bin's central direction leaves the polyhedron
    plane_hint: wp.array(dtype=wp.int32)
    # [shape * DIRECTION_BINS + bin]: that bin's list of the planes that can be nearest to a
    # point inside (Shape.near_planes), entries near_plane_start .. + near_plane_count
    near_plane_start: wp.array(dtype=wp.int32)
    near_plane_count: wp.array(dtype=wp.int32)
    near_plane: wp.array(dtype=wp.int32)  # [entry] the plane, index within the shape
    near_plane_bound: wp.array(dtype=wp.float32)  # [entry] upper bound of its n.p - o (shape units), decreasing in a list
    near_plane_floor: wp.array(dtype=wp.float32)  # [shape] shape units, < 0: a point deeper than this tests every plane
    # points and planes rounded to float32, for the narrow phase in float32 (Simulation's
    # narrow_phase_precision); in shape units, so a grain's size does not cost it precision
    points_f32: wp.array(dtype=wp.vec3f)
    plane_normal_f32: wp.array(dtype=wp.vec3f)
    plane_offset_f32: wp.array(dtype=wp.float32)


@wp.struct
class GrainTable:
    """Per-grain body properties (SI), one row per grain and empty rows after them."""

    world: wp.array(dtype=wp.int32)  # EMPTY_ROW past the last grain
    shape: wp.array(dtype=wp.int32)
    scale: wp.array(dtype=scalar)  # m per shape unit
    mass: wp.array(dtype=scalar)  # kg (physical; density scaling is applied in the kernels)
    mass_scale: wp.array(dtype=scalar)  # partial density scaling's factor on the inertial mass (GrainRows)
    moment_scale: wp.array(dtype=scalar)  # and on the inertial moments
    inertia: wp.array(dtype=vec3)  # principal moments, kg m^2
    bound_radius: wp.array(dtype=scalar)  # m, sphere about the centroid holding every point
    equiv_radius: wp.array(dtype=scalar)  # m, radius of the sphere of equal volume


@wp.struct
class WorldTable:
    material: wp.array(dtype=Material)
    dt: wp.array(dtype=scalar)  # s; 0 freezes a world that has finished
    gravity: wp.array(dtype=vec3)  # m/s^2
    wall_count: wp.array(dtype=wp.int32)


@wp.struct
class WallTable:
    """Analytic walls, [world, wall]. ``point`` and ``velocity`` of the platen row are moved by
    the platen kernel; everything else is fixed."""

    kind: wp.array2d(dtype=wp.int32)
    point: wp.array2d(dtype=vec3)  # m
    normal: wp.array2d(dtype=vec3)  # unit, pointing into the container (planes)
    radius: wp.array2d(dtype=scalar)  # m (cylinders)
    velocity: wp.array2d(dtype=vec3)  # m/s


@wp.struct
class PlatenTable:
    """Per-world loading platen and its control."""

    wall: wp.array(dtype=wp.int32)  # wall row of the platen
    bottom_wall: wp.array(dtype=wp.int32)  # wall row of the bottom plate
    area: wp.array(dtype=scalar)  # m^2, bottom area S of the container
    servo_on: wp.array(dtype=wp.int32)  # 1: velocity from the stress error, 0: velocity as set
    servo_target: wp.array(dtype=scalar)  # Pa
    servo_gain: wp.array(dtype=scalar)  # m/s per Pa
    servo_max_speed: wp.array(dtype=scalar)  # m/s
