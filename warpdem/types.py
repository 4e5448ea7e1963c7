"""What the kernels read (Model: static between breakage checks) and write (Data: dynamic).

Both hold Warp arrays on one device. Per-grain rows ``[grain]`` run over ``n_grains`` active
rows of arrays allocated with spare ``capacity`` (breakage appends fragments without
reallocating each time); per-world rows are ``[world]`` and walls ``[world, wall]``.
The host keeps numpy mirrors of the static grain table for measurements and for the breaker.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from warpdem.kernels.narrow_phase import ContactPart
from warpdem.kernels.precision import mat33, quat, scalar, vec3
from warpdem.kernels.tables import DIRECTION_BINS, GrainTable, PlatenTable, ShapeTable, WallTable, WorldTable

from .scenario import SCHEMA
from .shapes import Shape


@dataclass
class MaterialParams:
    """Contact law of a world (PFC linear model), SI units; defaults are the paper's Table 1."""

    pp_modulus_Pa: float = 1.0e9
    pw_modulus_Pa: float = 1.1e9
    stiffness_ratio: float = 2.0
    pp_friction: float = 0.5
    pw_friction: float = 0.0
    rolling_friction: float = 0.0  # mu_r of the rolling resistance (PFC rrlinear), both contact kinds
    damping_ratio: float = 0.5
    local_damping: float = 0.0
    density_scale: float = 1.0
    # Partial density scaling (s; 0 = off): a grain whose stable step would hold the time step
    # below this has its inertial mass, or its moments, or both raised until neither does
    # (GrainRows.mass_scale and moment_scale)
    partial_density_scaling_time_step_s: float = 0.0

    def __post_init__(self):
        # the ranges of the scenario fields each comes from (MATERIAL_FIELDS), in SI, for a law
        # built in Python
        for name, (section, field_name, to_si) in MATERIAL_FIELDS.items():
            f, value = SCHEMA[section][field_name], getattr(self, name)
            bounds = [("> 0", value > 0.0)] if f.positive else []
            bounds += [(f">= {f.low:g}", value >= f.low * to_si)] if f.low is not None else []
            bounds += [(f"<= {f.high * to_si:g}", value <= f.high * to_si)] if f.high is not None else []
            if not (np.isfinite(value) and all(ok for _, ok in bounds)):
                raise ValueError(f"MaterialParams {name}: must be finite and {' and '.join(b for b, _ in bounds)}, got {value!r}")


# Where each MaterialParams field comes from in a scenario: (section, field, factor to SI)
MATERIAL_FIELDS = {
    "pp_modulus_Pa": ("contact", "particle_modulus_GPa", 1e9),
    "pw_modulus_Pa": ("contact", "wall_modulus_GPa", 1e9),
    "stiffness_ratio": ("contact", "stiffness_ratio", 1.0),
    "pp_friction": ("contact", "friction", 1.0),
    "pw_friction": ("contact", "wall_friction", 1.0),
    "rolling_friction": ("contact", "rolling_friction", 1.0),
    "damping_ratio": ("contact", "damping_ratio", 1.0),
    "local_damping": ("contact", "local_damping", 1.0),
    "density_scale": ("loading", "density_scale", 1.0),
    "partial_density_scaling_time_step_s": ("loading", "partial_density_scaling_time_step_s", 1.0),
}


def checked_rows(label: str, n: int, value, width: int, name: str) -> np.ndarray:
    """``value`` as a finite float64 array (n, width) (or (n,) for width 0, one value broadcast
    to all), or a ValueError naming ``label``'s argument ``name`` and what it was."""
    array = np.asarray(value, dtype=np.float64)
    shape = (n,) if width == 0 else (n, width)
    try:
        array = np.broadcast_to(array, shape) if width == 0 else array.reshape(shape)
    except ValueError:
        raise ValueError(f"{label}: {name} must be {' x '.join(map(str, shape))} values for {n} grains,"
                         f" got shape {np.shape(value)}") from None
    bad = ~np.isfinite(array).reshape(n, -1).all(axis=1)
    if bad.any():
        raise ValueError(f"{label}: {name} of grain {int(np.flatnonzero(bad)[0])} is not finite")
    return array


def checked_quats(label: str, n: int, value) -> np.ndarray:
    """``value`` as (n, 4) quaternions (x, y, z, w) as ``checked_rows`` takes them, none of them
    zero (a rotation is a unit quaternion), or a ValueError naming ``label``."""
    quat = checked_rows(label, n, value, 4, "quat")
    zero = np.flatnonzero(np.linalg.norm(quat, axis=1) == 0.0)
    if len(zero):
        raise ValueError(f"{label}: quat of grain {int(zero[0])} is zero (a rotation is a unit quaternion, x y z w)")
    return quat


def check_inside(label: str, container: Container, pos: np.ndarray, margin: np.ndarray, top_m: float) -> None:
    """A ValueError naming the first grain whose centre ``pos`` (N, 3) is not inside
    ``container`` by ``margin`` (N,; negative: outside by at most that) below ``top_m`` (the
    platen): a position in mm for m, or of another world's container."""
    inside = container.contains_xy(pos[:, :2], margin) & (pos[:, 2] >= margin) & (pos[:, 2] <= top_m - margin)
    if not inside.all():
        k = int(np.flatnonzero(~inside)[0])
        platen = f", platen at {top_m:.4g} m" if np.isfinite(top_m) else ""
        raise ValueError(f"{label}: grain {k} at ({', '.join(f'{x:.4g}' for x in pos[k])}) m is outside its {container.kind}"
                         f" (bottom plate at z = 0{platen}; positions are in metres)")


@dataclass
class Container:
    """A container of one world: ``kind`` 'cylinder' (diameter_m) or 'box' (size_x_m, size_y_m).

    ``height_m`` is where the platen rests before loading starts; the side walls are unbounded
    in z, since the platen closes the sample from above.
    """

    kind: str
    height_m: float
    diameter_m: float = 0.0
    size_x_m: float = 0.0
    size_y_m: float = 0.0

    @property
    def bottom_area_m2(self) -> float:
        if self.kind == "cylinder":
            return float(np.pi * 0.25 * self.diameter_m**2)
        return float(self.size_x_m * self.size_y_m)

    @property
    def half_widths_m(self) -> tuple[float, float]:
        """Half the plan's extent along x and y (m), about the axis: a cylinder's radius twice."""
        if self.kind == "cylinder":
            return 0.5 * self.diameter_m, 0.5 * self.diameter_m
        return 0.5 * self.size_x_m, 0.5 * self.size_y_m

    @property
    def narrowest_width_m(self) -> float:
        """The plan's width across its narrowest way (m): a cylinder's diameter, a box's smaller side."""
        return 2.0 * min(self.half_widths_m)

    def contains_xy(self, xy: np.ndarray, margin: np.ndarray) -> np.ndarray:
        """Whether points (N, 2) lie inside the side walls by at least ``margin`` (N,)."""
        if self.kind == "cylinder":
            return np.hypot(xy[:, 0], xy[:, 1]) + margin <= 0.5 * self.diameter_m
        return np.all(np.abs(xy) + margin[:, None] <= np.array(self.half_widths_m), axis=1)


@dataclass
class GrainRows:
    """Host mirror of the static grain table (numpy, SI)."""

    world: np.ndarray
    shape: np.ndarray
    scale: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    bound_radius: np.ndarray
    equiv_radius: np.ndarray
    volume: np.ndarray
    # partial density scaling: the factors on the grain's inertial mass and on its inertial
    # moments beyond its world's density_scale, each 1 unless the stable step of that motion
    # (translation, rotation) times the time step's safety factor is below the world's
    # partial_density_scaling_time_step_s (Simulation sets them; its weight is not scaled)
    mass_scale: np.ndarray
    moment_scale: np.ndarray
    # lineage: unique id, id of the original grain, id of the parent (-1), cuts since the original
    uid: np.ndarray
    original: np.ndarray
    parent: np.ndarray
    generation: np.ndarray


@dataclass
class ShapeRows:
    """Host mirror of the shape table (numpy, shape units): every shape's sample points and
    planes in flat ranges, as ``ShapeTable`` holds them, and the per-shape lever arms the time
    step reads. Breakage adds fragment shapes thousands of times in a run, so the arrays keep
    spare rows past those in use (``used()``: shapes, points, planes, near-plane entries) and ``append``
    copies only the new shapes' rows: gathering every shape again cost 12 ms a check at 10,000
    shapes on the CPU, and its upload 8 ms more."""

    point_start: np.ndarray  # (S,) int32
    point_count: np.ndarray
    points: np.ndarray  # (sum of point counts, 3)
    plane_start: np.ndarray
    plane_count: np.ndarray
    plane_normal: np.ndarray
    plane_offset: np.ndarray
    plane_hint: np.ndarray  # (S * DIRECTION_BINS,) int32, Shape.exit_planes
    near_plane_start: np.ndarray  # (S * DIRECTION_BINS,) int32, each bin's first entry in near_plane
    near_plane_count: np.ndarray  # (S * DIRECTION_BINS,) int32, Shape.near_planes.count
    near_plane: np.ndarray  # (sum of counts,) int32, Shape.near_planes.plane
    near_plane_bound: np.ndarray  # (sum of counts,) float32
    near_plane_floor: np.ndarray  # (S,) float32
    box_low: np.ndarray  # (S, 3) Shape.box
    box_high: np.ndarray
    lever_arms: np.ndarray  # (S, 3) Shape.lever_arms
    shapes: int = -1  # rows in use; -1: every row (set on construction)
    points_used: int = -1
    planes_used: int = -1
    near_planes_used: int = -1

    def __post_init__(self):
        if self.shapes < 0:
            self.shapes, self.points_used, self.planes_used, self.near_planes_used = (
                len(self.point_start), len(self.points), len(self.plane_offset), len(self.near_plane))

    def used(self) -> tuple[int, int, int, int]:
        """(shapes, points, planes, near-plane entries) in use: ``row_counts``'s arguments."""
        return self.shapes, self.points_used, self.planes_used, self.near_planes_used

    @staticmethod
    def row_counts(shapes: int, points: int, planes: int, near_planes: int) -> list[tuple[tuple[str, ...], int]]:
        """(fields, rows) of each kind of flat range, for ``shapes`` shapes of ``points`` sample
        points, ``planes`` planes and ``near_planes`` near-plane entries in all."""
        per_shape = ("point_start", "point_count", "plane_start", "plane_count", "near_plane_floor", "box_low", "box_high",
                     "lever_arms")
        return [(per_shape, shapes), (("points",), points), (("plane_normal", "plane_offset"), planes),
                (("plane_hint", "near_plane_start", "near_plane_count"), shapes * int(DIRECTION_BINS)),
                (("near_plane", "near_plane_bound"), near_planes)]

    def in_use(self) -> list[tuple[tuple[str, ...], int]]:
        """``row_counts`` of the rows in use."""
        return self.row_counts(*self.used())

    def fits(self, new: ShapeRows) -> bool:
        """Whether ``append(new)`` would find room in the arrays as they are (no new array)."""
        return all(len(getattr(self, name)) >= used + added
                   for (names, used), (_, added) in zip(self.in_use(), new.in_use()) for name in names)

    def append(self, new: ShapeRows) -> bool:
        """Put ``new``'s rows (of shapes added after these) after the rows in use, in place;
        True if an array had to grow (a new array: the device table must be built again).
        When one array grows, every array that has less than half again its rows in use
        spare grows to that: the kinds of range fill at different rates, and growing them
        one at a time built the device table (and recorded the steps) again several times as
        often."""
        shift = {"point_start": self.points_used, "plane_start": self.planes_used, "near_plane_start": self.near_planes_used}
        kinds = [(names, used, added) for (names, used), (_, added) in zip(self.in_use(), new.in_use())]
        grow = not self.fits(new)
        for names, used, added in kinds:
            for name in names:
                rows = getattr(self, name)
                spare = (used + added) * 3 // 2
                if grow and len(rows) < spare:
                    wider = np.zeros((spare,) + rows.shape[1:], dtype=rows.dtype)
                    wider[:used] = rows[:used]
                    setattr(self, name, rows := wider)
                rows[used : used + added] = getattr(new, name)[:added] + shift.get(name, 0)
        self.shapes += new.shapes
        self.points_used += new.points_used
        self.planes_used += new.planes_used
        self.near_planes_used += new.near_planes_used
        return grow


@dataclass
class Model:
    device: str
    shapes: list[Shape]
    shape_rows: ShapeRows
    shape_table: ShapeTable
    grain_rows: GrainRows
    grain_table: GrainTable
    world_table: WorldTable
    wall_table: WallTable
    platen_table: PlatenTable
    containers: list[Container]
    materials: list[MaterialParams]
    densities: list[float]  # kg/m^3 per world
    max_bound_radius: float  # m, at least the largest grain's bounding radius (kept when that grain breaks: Simulation._grains_changed)
    n_grains: int
    capacity: int

    @property
    def n_worlds(self) -> int:
        return len(self.containers)


@dataclass
class ContactTable:
    """Per-grain contact list with its history: partner ids, elastic shear forces and rolling moments."""

    partner: wp.array
    shear: wp.array
    roll: wp.array  # elastic rolling-resistance moment on the grain, N m
    count: wp.array


@dataclass
class Data:
    pos: wp.array
    quat: wp.array
    vel: wp.array
    omega: wp.array
    angular_momentum: wp.array
    force: wp.array
    torque: wp.array
    contacts: list[ContactTable]  # [read, write], swapped every step
    neighbour_pairs: wp.array  # (lower, higher) grain index of the pairs within the skin at the last rebuild
    neighbour_count: wp.array  # [1] their number
    neighbour_fill: wp.array  # [1] pairs listed so far by the rebuild in progress; 0 between rebuilds
    rebuild_pos: wp.array  # [grain] position at the last rebuild of the neighbour list, m
    neighbour_rebuild: wp.array  # [1] 1: rebuild the neighbour list before the next step's candidates
    neighbour_rebuild_next: wp.array  # [1] 1: a grain has moved past half the skin this step (the next step's flag)
    neighbour_builds: wp.array  # [1] rebuilds so far (a diagnostic)
    pair_list: wp.array  # this step's candidate pairs, grain * slots + slot of each grain, the lower index first
    pair_count: wp.array  # [1] their number
    contact_parts: wp.array  # [pair * parts + part] narrow-phase parts of split pairs (empty with one thread a pair)
    wall_shear: wp.array
    wall_roll: wp.array  # [grain, wall] elastic rolling moment on the grain, N m
    contact_force: wp.array  # [grain, slot] force on the grain from that partner, N
    contact_torque: wp.array  # [grain, slot] its torque about the grain's centroid, N m
    contact_point: wp.array  # [grain, slot] contact point, m
    partner_order: wp.array  # [grain, rank] slot of the touching partner of that rank by partner index (rebuilt every step)
    touching_count: wp.array  # [grain] its touching partners this step (order_partners counts them)
    max_force: wp.array
    max_force_point: wp.array
    max_force_direction: wp.array  # unit direction of the largest contact force on the grain
    grain_stress: wp.array  # average stress tensor of the grain (Love-Weber), compression positive, Pa
    wall_force: wp.array  # summed during a step, cleared at its end
    wall_force_last: wp.array  # the last completed step's
    world_kinetic: wp.array
    kinetic_last: wp.array
    platen_force_sum: wp.array
    bottom_force_sum: wp.array
    sample_count: wp.array
    time: wp.array
    overflow: wp.array
    grid: wp.HashGrid
    step: int = 0


# Data fields with one row per grain (grown together with the grain table).
GRAIN_ROW_FIELDS = (
    "pos", "quat", "vel", "omega", "angular_momentum", "force", "torque", "wall_shear", "wall_roll",
    "contact_force", "contact_torque", "contact_point", "max_force", "max_force_point", "max_force_direction",
    "grain_stress",
)


def grown(array: wp.array, capacity: int, fill=0) -> wp.array:
    """A copy of ``array`` with ``capacity`` rows; new rows hold ``fill``."""
    old = array.numpy()
    new = np.full((capacity,) + old.shape[1:], fill, dtype=old.dtype)
    new[: len(old)] = old
    return wp.array(new, dtype=array.dtype, device=array.device)


def widened(array: wp.array, columns: int, fill=0) -> wp.array:
    """A copy of the 2-D ``array`` with ``columns`` columns; new columns hold ``fill``."""
    old = array.numpy()
    new = np.full((old.shape[0], columns) + old.shape[2:], fill, dtype=old.dtype)
    new[:, : old.shape[1]] = old
    return wp.array(new, dtype=array.dtype, device=array.device)


def contact_table(capacity: int, slots: int, device: str) -> ContactTable:
    return ContactTable(
        partner=wp.full((capacity, slots), -1, dtype=wp.int32, device=device),
        shear=wp.zeros((capacity, slots), dtype=vec3, device=device),
        roll=wp.zeros((capacity, slots), dtype=vec3, device=device),
        count=wp.zeros(capacity, dtype=wp.int32, device=device),
    )


def allocate_data(model: Model, pos, orientation, vel, omega, slots: int, max_walls: int) -> Data:
    """Device state for ``model`` from initial numpy arrays of its ``n_grains`` grains."""
    device, cap, nw = model.device, model.capacity, model.n_worlds

    def grain_array(values, dtype, width):
        full = np.zeros((cap, width) if width > 1 else cap, dtype=np.float64)
        full[: len(values)] = values
        return wp.array(full, dtype=dtype, device=device)

    angular_momentum = world_angular_momentum(orientation, omega, inertial_moments(model))
    n = model.n_grains
    # The hash table is sized to the number of grains; cells wrap modulo its size.
    dim = int(np.clip(np.ceil((2.0 * n) ** (1.0 / 3.0)), 8, 128))
    return Data(
        pos=grain_array(pos, vec3, 3),
        quat=grain_array(orientation if len(orientation) else np.zeros((0, 4)), quat, 4),
        vel=grain_array(vel, vec3, 3),
        omega=grain_array(omega, vec3, 3),
        angular_momentum=grain_array(angular_momentum, vec3, 3),
        force=wp.zeros(cap, dtype=vec3, device=device),
        torque=wp.zeros(cap, dtype=vec3, device=device),
        contacts=[contact_table(cap, slots, device), contact_table(cap, slots, device)],
        neighbour_pairs=wp.zeros(cap * slots, dtype=wp.vec2i, device=device),
        neighbour_count=wp.zeros(1, dtype=wp.int32, device=device),
        neighbour_fill=wp.zeros(1, dtype=wp.int32, device=device),
        rebuild_pos=wp.zeros(cap, dtype=vec3, device=device),
        neighbour_rebuild=wp.ones(1, dtype=wp.int32, device=device),
        neighbour_rebuild_next=wp.zeros(1, dtype=wp.int32, device=device),
        neighbour_builds=wp.zeros(1, dtype=wp.int32, device=device),
        pair_list=wp.zeros(cap * slots // 2, dtype=wp.vec2i, device=device),
        pair_count=wp.zeros(1, dtype=wp.int32, device=device),
        contact_parts=wp.zeros(0, dtype=ContactPart, device=device),  # sized by Simulation
        wall_shear=wp.zeros((cap, max_walls), dtype=vec3, device=device),
        wall_roll=wp.zeros((cap, max_walls), dtype=vec3, device=device),
        contact_force=wp.zeros((cap, slots), dtype=vec3, device=device),
        contact_torque=wp.zeros((cap, slots), dtype=vec3, device=device),
        contact_point=wp.zeros((cap, slots), dtype=vec3, device=device),
        partner_order=wp.zeros((cap, slots), dtype=wp.int32, device=device),
        touching_count=wp.zeros(cap, dtype=wp.int32, device=device),
        max_force=wp.zeros(cap, dtype=scalar, device=device),
        max_force_point=wp.zeros(cap, dtype=vec3, device=device),
        max_force_direction=wp.zeros(cap, dtype=vec3, device=device),
        grain_stress=wp.zeros(cap, dtype=mat33, device=device),
        wall_force=wp.zeros((nw, max_walls), dtype=vec3, device=device),
        wall_force_last=wp.zeros((nw, max_walls), dtype=vec3, device=device),
        world_kinetic=wp.zeros(nw, dtype=scalar, device=device),
        kinetic_last=wp.zeros(nw, dtype=scalar, device=device),
        platen_force_sum=wp.zeros(nw, dtype=scalar, device=device),
        bottom_force_sum=wp.zeros(nw, dtype=scalar, device=device),
        sample_count=wp.zeros(nw, dtype=wp.int32, device=device),
        time=wp.zeros(nw, dtype=scalar, device=device),
        overflow=wp.zeros(1, dtype=wp.int32, device=device),
        grid=wp.HashGrid(dim, dim, dim, device=device, dtype=scalar),
    )


def moment_factors(model: Model, rows=slice(None)) -> np.ndarray:
    """The factor on the moments of each grain of ``rows`` (dimensionless): its world's density
    scale times its partial density scale on the moments. The state keeps angular momentum, so
    a change of this factor leaves the angular velocity as it was only where the angular
    momentum is scaled with it."""
    g = model.grain_rows
    return np.array([m.density_scale for m in model.materials])[g.world[rows]] * g.moment_scale[rows]


def inertial_moments(model: Model, rows=slice(None)) -> np.ndarray:
    """The principal moments the grains of ``rows`` turn with (kg m^2): their own, times
    ``moment_factors``."""
    return model.grain_rows.inertia[rows] * moment_factors(model, rows)[:, None]


def world_angular_momentum(orientation: np.ndarray, omega: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """L = R I R^T omega for quaternions (x, y, z, w) and principal moments (N, 3)."""
    if len(orientation) == 0:
        return np.zeros((0, 3))
    rot = quat_to_matrix(orientation)
    w_body = np.einsum("nji,nj->ni", rot, omega)
    return np.einsum("nij,nj->ni", rot, w_body * inertia)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of unit quaternions (N, 4) stored (x, y, z, w) as Warp does."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )
