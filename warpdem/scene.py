"""Scene building: worlds (container, material), shapes and grains; validated, then finalised.

    builder = SceneBuilder()
    sphere = builder.add_shape(sphere_shape())
    w = builder.add_world(Container("cylinder", height_m=7e-3, diameter_m=10e-3), MaterialParams())
    builder.add_grains(w, sphere, scale_m=diameters, pos=..., quat=...)
    model, data = builder.finalize(device="cpu")

Every world sits at its own origin with the bottom plate at z = 0; worlds never interact.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpdem.kernels.precision import scalar, vec3
from warpdem.kernels.tables import EMPTY_ROW, WALL_CYLINDER, WALL_PLANE, GrainTable, Material, PlatenTable, ShapeTable, WallTable, WorldTable

from .shapes import Shape
from .types import Container, GrainRows, MaterialParams, Model, ShapeRows, allocate_data, check_inside, checked_quats, checked_rows

# Wall rows of every world: the bottom plate and the platen first, then the side walls.
BOTTOM_WALL = 0
PLATEN_WALL = 1
MAX_WALLS = 6


@dataclass
class _WorldSpec:
    container: Container
    material: MaterialParams
    density_kg_m3: float
    gravity: np.ndarray
    grains: list = field(default_factory=list)  # chunks of (shape, scale, pos, quat, vel, omega)


class SceneBuilder:
    def __init__(self):
        self._shapes: list[Shape] = []
        self._worlds: list[_WorldSpec] = []

    def add_shape(self, shape: Shape) -> int:
        """Register a shape; returns its index."""
        self._shapes.append(shape)
        return len(self._shapes) - 1

    def shape(self, index: int) -> Shape:
        return self._shapes[index]

    def add_world(
        self,
        container: Container,
        material: MaterialParams,
        density_kg_m3: float = 2650.0,
        gravity_m_s2=(0.0, 0.0, -9.81),
    ) -> int:
        if container.kind not in ("cylinder", "box"):
            raise ValueError(f"container kind must be 'cylinder' or 'box', not {container.kind!r}")
        if container.bottom_area_m2 <= 0.0 or container.height_m <= 0.0:
            raise ValueError("container: diameter (or sizes) and height must be positive")
        if density_kg_m3 <= 0.0:
            raise ValueError("density must be positive")
        self._worlds.append(_WorldSpec(container, material, density_kg_m3, np.asarray(gravity_m_s2, dtype=np.float64)))
        return len(self._worlds) - 1

    def add_grains(self, world: int, shape: int, scale_m, pos, quat=None, vel=None, omega=None) -> None:
        """Add grains of one shape to a world; ``scale_m`` (N,) metres per shape unit, ``pos`` (N, 3)
        m, ``quat`` (N, 4) as (x, y, z, w), ``vel`` (m/s) and ``omega`` (rad/s) (N, 3). A ValueError
        names a bad argument, a grain outside the container's side walls or below its bottom
        plate, or a zero quaternion. Grains above the container's ``height_m`` lie above the
        platen's start: a Compaction raises it above them; for a scene stepped by hand, call
        ``Simulation.set_platen`` first."""
        label = "SceneBuilder.add_grains"
        if not 0 <= world < len(self._worlds):
            raise ValueError(f"{label}: unknown world {world} (the scene has {len(self._worlds)}: add_world first)")
        if not 0 <= shape < len(self._shapes):
            raise ValueError(f"{label}: unknown shape index {shape} (the scene has {len(self._shapes)}: add_shape first)")
        pos = np.asarray(pos, dtype=np.float64)
        n = len(np.atleast_2d(pos)) if pos.size else 0
        if n == 0:
            return  # none (e.g. a mask that chose no grain of this shape)
        pos = checked_rows(label, n, pos, 3, "pos")
        scale = checked_rows(label, n, scale_m, 0, "scale_m").copy()
        if np.any(scale <= 0.0):
            raise ValueError(f"{label}: scale_m must be > 0 (metres per shape unit)")
        q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)) if quat is None else checked_quats(label, n, quat)
        v = np.zeros((n, 3)) if vel is None else checked_rows(label, n, vel, 3, "vel")
        w = np.zeros((n, 3)) if omega is None else checked_rows(label, n, omega, 3, "omega")
        # the centre inside the side walls and above the bottom plate (positions in mm for m lie
        # far outside); not below height_m: a tall lattice reaches above it, and a Compaction
        # starts the platen above the highest grain (a scene stepped by hand: sim.set_platen)
        container = self._worlds[world].container
        check_inside(label, container, pos, np.zeros(n), np.inf)
        # a grain ten times wider than its container: a scale in mm for m, 1000 times too large
        # (the positions may be right); a rod or a cube whose bounding sphere alone is wider fits
        width_m = container.narrowest_width_m
        bounding_m = 2.0 * self._shapes[shape].bound_radius * scale
        if np.any(bounding_m > 10.0 * width_m):
            k = int(np.argmax(bounding_m > 10.0 * width_m))
            raise ValueError(f"{label}: grain {k} of scale_m {scale[k]:.4g} is {bounding_m[k]:.4g} m across, over ten times its"
                             f" {container.kind}'s width ({width_m:.4g} m; scale_m is in metres per shape unit)")
        self._worlds[world].grains.append((np.full(n, shape), scale, pos, q / np.linalg.norm(q, axis=1, keepdims=True), v, w))

    def finalize(self, device: str | None = None, capacity: int | None = None, contact_slots: int = 32):
        """Upload everything to ``device``; returns (Model, Data)."""
        if not self._worlds:
            raise ValueError("a scene needs at least one world")
        device = str(wp.get_device(device))
        columns = [[] for _ in range(6)]
        world_of = []
        for w, spec in enumerate(self._worlds):
            for chunk in spec.grains:
                for c, values in zip(columns, chunk):
                    c.append(values)
                world_of.append(np.full(len(chunk[0]), w, dtype=np.int32))
        if not world_of:
            raise ValueError("a scene needs at least one grain")
        shape_idx, scale, pos, orientation, vel, omega = (np.concatenate(c) for c in columns)
        world = np.concatenate(world_of)
        n = len(world)
        capacity = max(capacity or n, n)
        density = np.array([w.density_kg_m3 for w in self._worlds])[world]
        rows = grain_rows(self._shapes, world, shape_idx.astype(np.int32), scale, density)
        _check_apart(pos, world, rows.bound_radius)
        shapes_rows = shape_rows(self._shapes)
        model = Model(
            device=device,
            shapes=list(self._shapes),
            shape_rows=shapes_rows,
            shape_table=shape_table(shapes_rows, device),
            grain_rows=rows,
            grain_table=grain_table(rows, capacity, device),
            world_table=_world_table(self._worlds, device),
            wall_table=_wall_table(self._worlds, device),
            platen_table=_platen_table(self._worlds, device),
            containers=[s.container for s in self._worlds],
            materials=[s.material for s in self._worlds],
            densities=[s.density_kg_m3 for s in self._worlds],
            max_bound_radius=float(rows.bound_radius.max()),
            n_grains=n,
            capacity=capacity,
        )
        data = allocate_data(model, pos, orientation, vel, omega, contact_slots, MAX_WALLS)
        return model, data


def _check_apart(pos: np.ndarray, world: np.ndarray, bound_radius: np.ndarray) -> None:
    """A ValueError naming two grains of a world whose centres are closer than a tenth of the
    smaller one's bounding radius: one almost inside the other, which no contact separates
    (grains added twice, or at positions given in the wrong unit). Lesser overlaps are a
    packing's to relax."""
    from scipy.spatial import cKDTree

    for w in np.unique(world):
        rows = np.flatnonzero(world == w)
        pairs = cKDTree(pos[rows]).query_pairs(0.1 * bound_radius[rows].min(), output_type="ndarray")
        if len(pairs):
            i, j = rows[pairs[0]]
            raise ValueError(f"SceneBuilder.finalize: grains {i} and {j} of world {w} are {np.linalg.norm(pos[i] - pos[j]):.3g} m"
                             " apart, one almost inside the other (added twice?)")


def grain_rows(shapes, world, shape_idx, scale, density, first_uid: int = 0, lineage=None) -> GrainRows:
    """Host grain table rows from shapes, scales (m per unit) and densities (kg/m^3).

    New rows get unique ids from ``first_uid``; ``lineage`` (original, parent, generation)
    defaults to original grains (each its own original, no parent, generation 0)."""
    used = [shapes[k] for k in shape_idx]  # not every shape: fragments add thousands
    vol = np.array([s.volume for s in used]).reshape(-1) * scale**3
    inertia = np.array([s.inertia for s in used]).reshape(-1, 3) * (density * scale**5)[:, None]
    bound = np.array([s.bound_radius for s in used]).reshape(-1) * scale
    uid = first_uid + np.arange(len(shape_idx), dtype=np.int64)
    return GrainRows(
        world=world,
        shape=shape_idx,
        scale=scale,
        mass=vol * density,
        inertia=inertia,
        bound_radius=bound,
        equiv_radius=(3.0 * vol / (4.0 * np.pi)) ** (1.0 / 3.0),
        volume=vol,
        mass_scale=np.ones(len(shape_idx)),
        moment_scale=np.ones(len(shape_idx)),
        uid=uid,
        original=uid.copy() if lineage is None else np.asarray(lineage[0], dtype=np.int64),
        parent=np.full(len(uid), -1, dtype=np.int64) if lineage is None else np.asarray(lineage[1], dtype=np.int64),
        generation=np.zeros(len(uid), dtype=np.int64) if lineage is None else np.asarray(lineage[2], dtype=np.int64),
    )


def _padded(values: np.ndarray, capacity: int, fill=0) -> np.ndarray:
    out = np.full((capacity,) + values.shape[1:], fill, dtype=values.dtype)
    out[: len(values)] = values
    return out


def _grain_table_columns(rows: GrainRows, capacity: int) -> dict[str, np.ndarray]:
    """The device grain table's columns, ``capacity`` rows; the rows past the grains are empty
    (world ``EMPTY_ROW``), so that the per-grain kernels, launched over every row, skip them."""
    reals = ("scale", "mass", "mass_scale", "moment_scale", "inertia", "bound_radius", "equiv_radius")
    columns = {name: _padded(getattr(rows, name), capacity) for name in reals}
    columns["world"] = _padded(rows.world.astype(np.int32), capacity, fill=EMPTY_ROW)
    columns["shape"] = _padded(rows.shape.astype(np.int32), capacity)
    return columns


def grain_table(rows: GrainRows, capacity: int, device: str) -> GrainTable:
    t = GrainTable()
    for name, values in _grain_table_columns(rows, capacity).items():
        setattr(t, name, wp.array(values, dtype=GrainTable.cls.__annotations__[name].dtype, device=device))
    return t


def _csr(parts):
    counts = np.array([len(p) for p in parts], dtype=np.int32)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
    return starts, counts, np.concatenate(parts)


def shape_rows(shapes: list[Shape]) -> ShapeRows:
    """The shape table's host rows of ``shapes``."""
    p_start, p_count, points = _csr([s.points for s in shapes])
    q_start, q_count, normals = _csr([s.plane_normals for s in shapes])
    near = [s.near_planes for s in shapes]
    near_count = np.concatenate([n.count for n in near])
    return ShapeRows(
        point_start=p_start, point_count=p_count, points=points, plane_start=q_start, plane_count=q_count,
        plane_normal=normals, plane_offset=np.concatenate([s.plane_offsets for s in shapes]),
        plane_hint=np.concatenate([s.exit_planes for s in shapes]),
        near_plane_start=(np.cumsum(near_count) - near_count).astype(np.int32), near_plane_count=near_count,
        near_plane=np.concatenate([n.plane for n in near]), near_plane_bound=np.concatenate([n.bound for n in near]),
        near_plane_floor=np.array([n.floor for n in near], dtype=np.float32),
        box_low=np.array([s.box[0] for s in shapes]).reshape(-1, 3), box_high=np.array([s.box[1] for s in shapes]).reshape(-1, 3),
        lever_arms=np.array([s.lever_arms for s in shapes]).reshape(-1, 3),
    )


# ShapeTable's float32 copies of the host rows, by the rows' field (their dtypes: ShapeTable's)
FLOAT32_COPIES = {"points": "points_f32", "plane_normal": "plane_normal_f32", "plane_offset": "plane_offset_f32"}


def shape_table(shapes: list[Shape] | ShapeRows, device: str) -> ShapeTable:
    """Device shape table of ``shapes`` (or of their rows, ``shape_rows``): every field of
    ``ShapeTable`` from the rows' field of its name, or, for a float32 copy, of its source."""
    rows = shapes if isinstance(shapes, ShapeRows) else shape_rows(shapes)
    source = {copy: name for name, copy in FLOAT32_COPIES.items()}
    t = ShapeTable()
    for name, annotation in ShapeTable.cls.__annotations__.items():
        values = getattr(rows, source.get(name, name))
        setattr(t, name, wp.array(values.astype(np.float32) if name in source else values, dtype=annotation.dtype, device=device))
    return t


def update_shape_table(table: ShapeTable, rows: ShapeRows, first_shape: int, first_point: int, first_plane: int,
                       first_near_plane: int) -> None:
    """Upload the rows of the shapes from ``first_shape`` on (their points from ``first_point``,
    planes from ``first_plane``, near-plane entries from ``first_near_plane``) into ``table``,
    built from ``rows`` before they were appended to without growing (``ShapeRows.append``
    returned False)."""
    device_fields = set(ShapeTable.cls.__annotations__)  # the host-only lever arms stay behind
    for (names, start), (_, end) in zip(ShapeRows.row_counts(first_shape, first_point, first_plane, first_near_plane), rows.in_use()):
        for name in names:
            if name in device_fields and end > start:
                getattr(table, name)[start:end].assign(getattr(rows, name)[start:end])
                if name in FLOAT32_COPIES:
                    getattr(table, FLOAT32_COPIES[name])[start:end].assign(getattr(rows, name)[start:end].astype(np.float32))


def material_struct(p: MaterialParams) -> Material:
    m = Material()
    m.pp_modulus = p.pp_modulus_Pa
    m.pw_modulus = p.pw_modulus_Pa
    m.stiffness_ratio = p.stiffness_ratio
    m.pp_friction = p.pp_friction
    m.pw_friction = p.pw_friction
    m.rolling_friction = p.rolling_friction
    m.damping_ratio = p.damping_ratio
    m.local_damping = p.local_damping
    m.density_scale = p.density_scale
    return m


def _world_table(worlds: list[_WorldSpec], device: str) -> WorldTable:
    t = WorldTable()
    t.material = wp.array([material_struct(w.material) for w in worlds], dtype=Material, device=device)
    t.dt = wp.zeros(len(worlds), dtype=scalar, device=device)
    t.gravity = wp.array(np.array([w.gravity for w in worlds]), dtype=vec3, device=device)
    t.wall_count = wp.array([len(_walls_of(w.container)) for w in worlds], dtype=wp.int32, device=device)
    return t


def _walls_of(c: Container) -> list[tuple[int, tuple, tuple, float]]:
    """(kind, point, inward normal, radius) of a container's walls, bottom and platen first."""
    walls = [
        (WALL_PLANE, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.0),
        (WALL_PLANE, (0.0, 0.0, c.height_m), (0.0, 0.0, -1.0), 0.0),
    ]
    if c.kind == "cylinder":
        walls.append((WALL_CYLINDER, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.5 * c.diameter_m))
    else:
        hx, hy = 0.5 * c.size_x_m, 0.5 * c.size_y_m
        walls += [
            (WALL_PLANE, (-hx, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0),
            (WALL_PLANE, (hx, 0.0, 0.0), (-1.0, 0.0, 0.0), 0.0),
            (WALL_PLANE, (0.0, -hy, 0.0), (0.0, 1.0, 0.0), 0.0),
            (WALL_PLANE, (0.0, hy, 0.0), (0.0, -1.0, 0.0), 0.0),
        ]
    return walls


def _wall_table(worlds: list[_WorldSpec], device: str) -> WallTable:
    nw = len(worlds)
    kind = np.zeros((nw, MAX_WALLS), dtype=np.int32)
    point = np.zeros((nw, MAX_WALLS, 3))
    normal = np.zeros((nw, MAX_WALLS, 3))
    radius = np.zeros((nw, MAX_WALLS))
    for w, spec in enumerate(worlds):
        for k, (kd, p, nrm, r) in enumerate(_walls_of(spec.container)):
            kind[w, k], point[w, k], normal[w, k], radius[w, k] = kd, p, nrm, r
    t = WallTable()
    t.kind = wp.array(kind, dtype=wp.int32, device=device)
    t.point = wp.array(point, dtype=vec3, device=device)
    t.normal = wp.array(normal, dtype=vec3, device=device)
    t.radius = wp.array(radius, dtype=scalar, device=device)
    t.velocity = wp.zeros((nw, MAX_WALLS), dtype=vec3, device=device)
    return t


def _platen_table(worlds: list[_WorldSpec], device: str) -> PlatenTable:
    nw = len(worlds)
    t = PlatenTable()
    t.wall = wp.full(nw, PLATEN_WALL, dtype=wp.int32, device=device)
    t.bottom_wall = wp.full(nw, BOTTOM_WALL, dtype=wp.int32, device=device)
    t.area = wp.array([w.container.bottom_area_m2 for w in worlds], dtype=scalar, device=device)
    t.servo_on = wp.zeros(nw, dtype=wp.int32, device=device)
    t.servo_target = wp.zeros(nw, dtype=scalar, device=device)
    t.servo_gain = wp.zeros(nw, dtype=scalar, device=device)
    t.servo_max_speed = wp.zeros(nw, dtype=scalar, device=device)
    return t
