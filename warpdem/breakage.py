"""Grain breakage by cutting (the paper's section 2.1-2.2): criterion, plane cut, fragments.

Criterion (Eq. 4-5): a grain of equivalent diameter D breaks when its largest contact force
F_max gives sigma = F_max / D^2 above sigma_lim = sigma_lim0 (D / D0)^(-3/m). Options (Eq. 1-3)
take sigma from the principal stresses of the grain's average stress tensor instead: the
largest, the mean, or the octahedral shear stress.
Cut: a plane through the point of that contact, of random orientation (or containing the force
direction), splits the convex polyhedron exactly (manifold3d); each fragment gets its exact
volume, centroid and inertia, its principal frame, and the parent's rigid-body velocity at its
centroid, so mass, momentum and angular momentum are those of the parent. (Under partial density
scaling a fragment gets factors of its own on its inertial mass and moments, so the inertial
momenta the integrator keeps change at a cut; the physical ones do not.)

Static fatigue (optional): a grain under stress accumulates damage at the rate
d(omega)/dt = (sigma / sigma_lim)^n / t_ref (Charles' law of subcritical crack growth) and breaks
once sigma > sigma_lim (1 - omega): under a constant stress ratio r = sigma / sigma_lim < 1 it
fails after t = t_ref (1 - r) / r^n. Damage is integrated at every check over the sample time
since the previous one; a fragment starts undamaged.

Timing: a grain chosen at a check is cut at once (default), or, with ``overlapped``, cut on the
host while the device runs the next check interval and replaced by its fragments at the next
check, one interval later (``[run] breaker_overlap``). Its fragments then start from its pose and
motion at that check, so mass and momentum are conserved alike; on CUDA, where the steps run
while the host works, the cut geometry costs no wall time.

Replacement (the method the paper improves on, e.g. Ciantia et al. 2015): the parent is
replaced by 2, 3 or 4 equal copies of its shape (spheres for sphere grains) whose bounding
spheres are mutually tangent and inscribed in the parent's insphere, so that no new overlap is
created; the solid volume they leave out (at least 75, 70 and 64 %) is lost, as in the
replacement schemes that avoid overlaps. It exists to compare the two methods in one
engine (paper Fig. 10), not as the recommended model.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
from manifold3d import MIN_RELATIVE_PRECISION, Manifold

from .scene import shape_rows
from .shapes import Shape, principal_shape
from .types import ShapeRows, quat_to_matrix

REFERENCE_DIAMETER_M = 0.6e-3  # D0 of the paper


def breakage_threshold_Pa(diameter_m, sigma_lim0_Pa: float, weibull_modulus: float, reference_diameter_m: float = REFERENCE_DIAMETER_M):
    """sigma_lim = sigma_lim0 (D / D0)^(-3/m) (Eq. 5), Pa."""
    return sigma_lim0_Pa * (np.asarray(diameter_m) / reference_diameter_m) ** (-3.0 / weibull_modulus)


def weibull_threshold_Pa(diameter_m, sigma_lim0_Pa: float, weibull_modulus: float, uniform, reference_diameter_m: float = REFERENCE_DIAMETER_M):
    """Strength of grains drawn from the Weibull law: the survival probability of a grain of size
    D under stress sigma is exp(-(D/D0)^3 (sigma/sigma_lim0)^m); ``uniform`` (0, 1] are the draws.
    Its (D/D0)^(-3/m) scaling is Eq. 5's; sigma_lim0 is the strength at survival 1/e."""
    return breakage_threshold_Pa(diameter_m, sigma_lim0_Pa, weibull_modulus, reference_diameter_m) * weibull_factor(uniform, weibull_modulus)


def weibull_factor(uniform, weibull_modulus):
    """A Weibull strength over the deterministic one (Eq. 5's) for draws ``uniform`` in (0, 1]."""
    return (-np.log(uniform)) ** (1.0 / weibull_modulus)


def contact_force_stress_Pa(max_force_N, diameter_m):
    """sigma = F_max / D^2 (Eq. 4), Pa."""
    return np.asarray(max_force_N) / np.asarray(diameter_m) ** 2


# criterion name -> the paper's equation
CRITERIA = {"contact_force": 4, "max_principal": 1, "mean_principal": 2, "octahedral_shear": 3}


def principal_stress_Pa(stress_tensor_Pa, criterion: str):
    """sigma of Eq. 1-3 from average stress tensors (N, 3, 3), compression positive, Pa:
    max_principal sigma_1, mean_principal (s1 + s2 + s3) / 3, octahedral_shear
    sqrt((s1 - s2)^2 + (s2 - s3)^2 + (s1 - s3)^2) / 3."""
    s3, s2, s1 = np.moveaxis(np.linalg.eigvalsh(np.asarray(stress_tensor_Pa)), -1, 0)
    if criterion == "max_principal":
        return s1
    if criterion == "mean_principal":
        return (s1 + s2 + s3) / 3.0
    if criterion == "octahedral_shear":
        return np.sqrt((s1 - s2) ** 2 + (s2 - s3) ** 2 + (s1 - s3) ** 2) / 3.0
    raise ValueError(f"criterion must be one of {', '.join(CRITERIA)}, not {criterion!r}")


def particle_stress_Pa(criteria, world, max_force_N, diameter_m, stress_tensor_Pa=None):
    """Each grain's sigma under its world's criterion (``criteria``: one name a world; ``world``:
    each grain's), Pa. ``stress_tensor_Pa`` is needed only where a criterion other than
    contact_force is used. Per world, not per grain: comparing a name for each of 25,000 grains
    took most of a check's 8 ms on the CPU."""
    sigma = contact_force_stress_Pa(max_force_N, diameter_m)
    for name in set(criteria) - {"contact_force"}:
        sel = np.isin(world, [w for w, c in enumerate(criteria) if c == name])
        sigma[sel] = principal_stress_Pa(stress_tensor_Pa[sel], name)
    return sigma


@dataclass(frozen=True)
class Fragment:
    """One piece of a cut grain, relative to the parent's body frame (metres).

    A point p of the fragment's principal frame is at ``centroid + axes @ p`` in the parent's
    body frame; ``shape`` is in metres (scale 1).
    """

    shape: Shape
    centroid: np.ndarray  # (3,) in the parent's body frame, m
    axes: np.ndarray  # (3, 3) columns: fragment axes in the parent's body frame


def _manifold(shape: Shape, scale: float) -> Manifold:
    # The grain is convex: manifold3d's own hull of its vertices is the grain, and is a valid
    # manifold even where qhull's triangulation has near-degenerate faces. A hull's precision is
    # float32's epsilon of its size, within which manifold3d merges what it takes as coplanar or
    # degenerate: a plane passing a vertex that near, or cutting nearly coplanar faces, lost a
    # sliver of the grain (up to 3e-7 of its volume, and the mass and momentum with it; 5 cuts
    # of 318 in the tiny cup lost 1e-9 to 3e-8). At the finest precision the cut is exact.
    solid = Manifold.hull_points(np.ascontiguousarray(shape.vertices * scale, dtype=np.float64))
    solid = solid.with_precision(MIN_RELATIVE_PRECISION)
    if solid.is_empty():
        raise ValueError(f"grain shape spans no volume ({solid.status()})")
    return solid


def cut(shape: Shape, scale: float, point: np.ndarray, normal: np.ndarray, min_diameter_m: float) -> tuple[Fragment, Fragment] | None:
    """Split a grain (``shape`` at ``scale`` m per unit) by the plane through ``point`` with
    ``normal`` (both in its body frame, m). None if the plane misses the grain or a piece would
    be smaller than ``min_diameter_m`` (equivalent diameter): slivers are never made. The
    pieces' volumes add up to the grain's to VOLUME_CONSERVED."""
    normal = np.asarray(normal, dtype=np.float64)
    normal = normal / np.linalg.norm(normal)
    offset = float(normal @ np.asarray(point, dtype=np.float64))
    solid = _manifold(shape, scale)
    pieces = solid.split_by_plane(normal.tolist(), offset)
    if not _split_exactly(solid, pieces):
        return None  # not met since the finest precision (_manifold): another plane is tried
    if any(piece.is_empty() or (6.0 * piece.volume() / np.pi) ** (1.0 / 3.0) < min_diameter_m for piece in pieces):
        return None
    fragments = []
    for piece in pieces:
        mesh = piece.to_mesh64()
        vertices = np.asarray(mesh.vert_properties)[:, :3].copy()
        frag_shape, centroid, axes = principal_shape(vertices, faces=np.asarray(mesh.tri_verts).copy())
        points = fragment_points(shape, scale, vertices, normal, offset)
        frag_shape = dataclasses.replace(frag_shape, points=np.vstack([frag_shape.points, (points - centroid) @ axes]))
        fragments.append(Fragment(frag_shape, centroid, axes))
    return fragments[0], fragments[1]


# How exactly the pieces' volumes must add up to the grain's (rounding gives some 1e-16).
VOLUME_CONSERVED = 1e-12


def _split_exactly(solid: Manifold, pieces) -> bool:
    return abs(pieces[0].volume() + pieces[1].volume() - solid.volume()) <= VOLUME_CONSERVED * solid.volume()


# A vertex of a piece within this share of the grain's scale of the cut plane is on the cut face
# (manifold3d puts them there to rounding).
CUT_FACE_TOLERANCE = 1e-9


def fragment_points(shape: Shape, scale: float, vertices: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """The contact sample points, besides its vertices, of the piece with ``vertices`` (parent
    body frame, m) of a grain (``shape`` at ``scale``) cut by the plane ``normal . p = offset``:
    points inside the cut face, its vertices' centroid and the points halfway from it to each,
    and the parent's own such points (an earlier cut's face, edge points) on the piece's side.

    Why: the two pieces meet face to face, and every vertex of the cut face lies on the other
    piece's rim, never inside it, while each piece narrows away from the face: with vertices
    alone no point of one ever entered the other, and pressed together they passed through
    each other (siblings overlapped by 1 % of the solid volume of the CI cup at 20 MPa)."""
    tolerance = CUT_FACE_TOLERANCE * scale
    height = vertices @ normal - offset
    rim = vertices[np.abs(height) <= tolerance]
    centre = rim.mean(axis=0)
    side = 1.0 if height.sum() > 0.0 else -1.0
    inherited = shape.points[len(shape.vertices):] * scale
    inherited = inherited[side * (inherited @ normal - offset) >= -tolerance]
    return np.vstack([inherited, centre, 0.5 * (centre + rim)])


def random_unit_vectors(count: int, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=(count, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def plane_normal_containing(direction: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random unit normal perpendicular to ``direction``: the plane contains the direction."""
    d = direction / np.linalg.norm(direction)
    v = random_unit_vectors(1, rng)[0]
    n = v - (v @ d) * d
    return n / np.linalg.norm(n)


def fragment_states(pos, quat, vel, omega, pairs: list[tuple[Fragment, Fragment]]):
    """World-frame states of the fragment pairs of parents at ``pos`` (P, 3), ``quat`` (P, 4) as
    (x, y, z, w), moving at ``vel`` and ``omega`` (P, 3): for the first fragments and for the
    second, (positions, quaternions, velocities, omegas), each (P, 3) or (P, 4).

    Every fragment moves with its parent's rigid motion: v = v_parent + omega x (c - x_parent),
    same omega; with exact centroids and inertias this conserves linear and angular momentum.
    """
    parent = np.repeat(np.arange(len(pairs)), 2)
    pos, vel, omega = (np.asarray(a, dtype=np.float64).reshape(-1, 3)[parent] for a in (pos, vel, omega))
    rot = quat_to_matrix(np.asarray(quat, dtype=np.float64).reshape(-1, 4))[parent]
    centroid = np.array([f.centroid for pair in pairs for f in pair]).reshape(-1, 3, 1)
    axes = np.array([f.axes for pair in pairs for f in pair]).reshape(-1, 3, 3)
    out_pos = pos + np.matmul(rot, centroid)[:, :, 0]
    out_quat = matrix_to_quat(np.matmul(rot, axes))  # one scipy call for every fragment of the check: each costs about 0.15 ms
    out_vel = vel + np.cross(omega, out_pos - pos)
    return tuple(tuple(a[j::2] for a in (out_pos, out_quat, out_vel, omega)) for j in (0, 1))


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of rotation matrices ((3, 3) -> (4,), (N, 3, 3) -> (N, 4))."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(r).as_quat()


# child radius / parent radius for n mutually tangent spheres inscribed in a sphere
INSCRIBED_RATIO = {2: 0.5, 3: 1.0 / (1.0 + 2.0 / np.sqrt(3.0)), 4: 1.0 / (1.0 + np.sqrt(1.5))}


def inscribed_offsets(count: int, axis: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Centres (count, 3) of ``count`` equal tangent spheres inscribed in a unit sphere (radius
    ``INSCRIBED_RATIO[count]``): a pair along
    ``axis``, a triangle or a tetrahedron with one centre on ``axis``; turned about it at random."""
    ratio = INSCRIBED_RATIO[count]
    if count == 2:
        local = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    elif count == 3:
        angles = 2.0 * np.pi * np.arange(3) / 3.0
        local = np.stack([np.cos(angles), np.sin(angles), np.zeros(3)], axis=1)
        local = local[:, [1, 2, 0]]  # the triangle's first centre on the axis
    else:
        local = np.array([[0.0, 0.0, 3.0], [np.sqrt(8.0), 0.0, -1.0], [-np.sqrt(2.0), np.sqrt(6.0), -1.0], [-np.sqrt(2.0), -np.sqrt(6.0), -1.0]]) / 3.0
    e3 = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(e3[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(e3, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(e3, e1)
    turn = rng.uniform(0.0, 2.0 * np.pi)
    e1, e2 = np.cos(turn) * e1 + np.sin(turn) * e2, -np.sin(turn) * e1 + np.cos(turn) * e2
    return (1.0 - ratio) * local @ np.stack([e1, e2, e3])


@dataclass
class BreakageParams:
    """Breakage law of one world (SI)."""

    enabled: bool = False
    sigma_lim0_Pa: float = 55e6
    weibull_modulus: float = 3.0
    reference_diameter_m: float = REFERENCE_DIAMETER_M
    min_fragment_diameter_m: float = 0.15e-3
    plane: str = "random"  # "random" (paper) or "force": the plane contains the force direction
    max_tries: int = 20
    strength: str = "deterministic"  # or "weibull": a random strength per grain (and per fragment)
    criterion: str = "contact_force"  # Eq. 4 (paper); or max_principal, mean_principal, octahedral_shear (Eq. 1-3)
    method: str = "cut"  # "cut" (paper) or "replace": inscribed spheres, solid volume lost
    fatigue_time_s: float = 0.0  # t_ref of static fatigue (0 = off)
    fatigue_exponent: float = 20.0  # n of Charles' law
    replacement_spheres: int = 2


@dataclass
class BreakageEvent:
    """One grain broken: its row (now holding a piece) and the rows appended for the others."""

    row: int
    new_rows: tuple[int, ...]
    world: int
    stress_Pa: float
    threshold_Pa: float


@dataclass
class CutChoice:
    """Grains chosen to be cut: their rows, and each one's cut point and largest force's direction
    in its body frame (m; the cut follows the grain if it moves before it is made)."""

    rows: np.ndarray  # (n,) int64
    point_body: np.ndarray  # (n, 3)
    direction_body: np.ndarray  # (n, 3), zero where the grain had no contact
    stress_Pa: np.ndarray  # (n,) sigma at the choice
    threshold_Pa: np.ndarray  # (n,) sigma_lim at the choice

    def __len__(self) -> int:
        return len(self.rows)

    def subset(self, keep: np.ndarray) -> CutChoice:
        return CutChoice(*(getattr(self, f.name)[keep] for f in dataclasses.fields(self)))


@dataclass
class PreparedCuts:
    """The chosen grains' fragments, ready to be placed: a pair or None (every plane tried made
    a sliver) per grain, the shape-table rows of their shapes, and the shapes' indices once
    registered with the Simulation (``Breaker.prepare`` does it where the device table has room)."""

    fragments: list
    shape_rows: ShapeRows | None  # of the pairs' shapes, pair by pair; None where there is none
    shape_ids: np.ndarray | None = None  # (pairs, 2) once registered

    @staticmethod
    def of(fragments: list) -> PreparedCuts:
        shapes = [f.shape for pair in fragments if pair is not None for f in pair]
        return PreparedCuts(fragments, shape_rows(shapes) if shapes else None)

    def pairs(self) -> list:
        return [pair for pair in self.fragments if pair is not None]

    def register(self, sim, new_table: bool) -> None:
        """Register the fragments' shapes with ``sim`` (see ``Simulation.add_shapes``), if not yet."""
        if self.shape_ids is not None or self.shape_rows is None:
            return
        ids = sim.add_shapes([f.shape for pair in self.pairs() for f in pair], self.shape_rows, new_table=new_table)
        if ids is not None:
            self.shape_ids = np.array(ids).reshape(-1, 2)

    def subset(self, keep: np.ndarray) -> PreparedCuts:
        """The cuts of the grains where ``keep`` (one flag a chosen grain)."""
        fragments = [pair for pair, k in zip(self.fragments, keep) if k]
        if self.shape_ids is None:
            return PreparedCuts.of(fragments)
        made = np.array([pair is not None for pair in self.fragments], dtype=bool)
        return PreparedCuts(fragments, None, self.shape_ids[keep[made]])


class Breaker:
    """Host-side breaker: run between kernel launches every check interval.

    Reads each grain's largest contact force and its point from the device, cuts every grain
    over its threshold (several per check; a fragment can break again at a later check), puts
    one fragment in its parent's row and appends the other. ``overlapped``: the grains chosen
    at a check are cut by ``prepare`` (called once the next interval's steps are queued) and
    placed at the next check (see the module docstring).
    """

    def __init__(self, params: list[BreakageParams], seed: int = 0, overlapped: bool = False, world_seeds=None):
        self.params = params
        self.overlapped = overlapped
        # One generator a world, from ``seed`` and the world's own ints (``world_seeds[w]``,
        # default its index): each world draws its cut planes and strengths in its own rows'
        # order, so it breaks alike whatever worlds share its state (batch.run_spread).
        world_seeds = [(w,) for w in range(len(params))] if world_seeds is None else world_seeds
        self.rngs = [np.random.default_rng([seed, *np.atleast_1d(key).tolist()]) for key in world_seeds]
        self.events: list[BreakageEvent] = []
        self.refused = 0  # candidates left whole: every plane tried made a sliver, or (replace) the spheres would be too small
        self.seconds = 0.0  # wall time spent in checks and in prepare, downloads and uploads included
        self.prepare_seconds = 0.0  # of which in prepare: while the device runs steps (overlapped)
        self.uniform = np.zeros(0)  # per-row Weibull draws; a fragment gets a new one
        self.damage = np.zeros(0)  # per-row static-fatigue damage omega in [0, 1)
        self.last_time = None  # sample time of each world at the previous check, s
        self.pending: CutChoice | None = None  # overlapped: chosen at the last check, not yet placed
        self.prepared: PreparedCuts | None = None  # the pending grains' fragments, once cut

    def check(self, sim, worlds=None) -> list[BreakageEvent]:
        """Break every grain over its threshold in ``worlds`` (default: all); overlapped, place
        the fragments of the grains chosen at the last check (those of worlds no longer in
        ``worlds`` are dropped) and choose the next ones."""
        start = time.perf_counter()
        try:
            return self._check(sim, worlds)
        finally:
            self.seconds += time.perf_counter() - start

    def prepare(self, sim) -> None:
        """Overlapped: cut the grains chosen at the last check, and register the fragments'
        shapes where the device shape table has room. Called after the next steps are queued
        and before the host waits for them, so that on CUDA it runs alongside them."""
        if self.pending is None or self.prepared is not None:
            return
        start = time.perf_counter()
        self.prepared = self._cut_geometry(sim.model, self.pending)
        self.prepared.register(sim, new_table=False)
        elapsed = time.perf_counter() - start
        self.prepare_seconds += elapsed
        self.seconds += elapsed

    def _check(self, sim, worlds) -> list[BreakageEvent]:
        placed = self._place_pending(sim, worlds) if self.pending is not None else []
        m, d = sim.model, sim.data
        n = m.n_grains
        g = m.grain_rows
        active = np.array([p.enabled and (worlds is None or w in worlds) for w, p in enumerate(self.params)])
        enabled = active[g.world]
        if not enabled.any():
            return placed
        diameter = 2.0 * g.equiv_radius
        force = d.max_force.numpy()[:n]
        sigma0 = np.array([p.sigma_lim0_Pa for p in self.params])[g.world]
        weibull = np.array([p.weibull_modulus for p in self.params])[g.world]
        d0 = np.array([p.reference_diameter_m for p in self.params])[g.world]
        d_min = np.array([p.min_fragment_diameter_m for p in self.params])[g.world]
        # the worlds not checked now are given the contact-force criterion: their sigma is not used
        criteria = [p.criterion if on else "contact_force" for p, on in zip(self.params, active)]
        tensor = d.grain_stress.numpy()[:n] if any(c != "contact_force" for c in criteria) else None
        stress = particle_stress_Pa(criteria, g.world, force, diameter, tensor)
        threshold = breakage_threshold_Pa(diameter, sigma0, weibull, d0)
        if len(self.uniform) < n:
            self.uniform = np.concatenate([self.uniform, self._survival_draws(g.world[len(self.uniform):n])])
        random = np.array([p.strength == "weibull" for p in self.params])[g.world]
        if random.any():  # weibull_threshold_Pa, from the threshold just computed
            threshold = np.where(random, threshold * weibull_factor(self.uniform[:n], weibull), threshold)
        threshold = threshold * (1.0 - self._fatigue(sim, enabled, stress / threshold))
        # grains under twice the minimum fragment diameter are not candidates; the cut itself
        # refuses a plane that leaves a piece under the minimum
        over = enabled & (stress > threshold) & (diameter >= 2.0 * d_min)
        # grains just placed carry their parent's forces until the next steps
        over[[r for e in placed for r in (e.row, *e.new_rows)]] = False
        rows = np.flatnonzero(over)
        if len(rows) == 0:
            return placed
        replace = np.array([p.method == "replace" for p in self.params])[g.world[rows]]
        events = self._replace(sim, rows[replace], stress, threshold) if replace.any() else []
        if not replace.all():
            choice = self._choose(sim, rows[~replace], stress, threshold)
            if self.overlapped:
                self.pending = choice
            else:
                events += self._place(sim, choice, self._cut_geometry(m, choice))
        self.events += events
        return placed + events

    def _fatigue(self, sim, enabled, ratio) -> np.ndarray:
        """Advance every grain's damage over the sample time since the last check; returns it."""
        g = sim.model.grain_rows
        n = sim.model.n_grains
        now = sim.data.time.numpy().copy()
        elapsed = np.zeros_like(now) if self.last_time is None else now - self.last_time
        self.last_time = now
        self.damage = np.concatenate([self.damage, np.zeros(max(0, n - len(self.damage)))])
        t_ref = np.array([p.fatigue_time_s for p in self.params])[g.world]
        on = enabled & (t_ref > 0)
        if on.any():
            exponent = np.array([p.fatigue_exponent for p in self.params])[g.world[on]]
            rate = np.clip(ratio[on], 0.0, 1.0) ** exponent / t_ref[on]
            self.damage[on] = np.minimum(self.damage[on] + rate * elapsed[g.world[on]], 1.0)
        return self.damage[:n]

    def _choose(self, sim, rows, stress, threshold) -> CutChoice:
        """The cut points and force directions of ``rows``, taken into their body frames."""
        d = sim.data
        rot = quat_to_matrix(d.quat.numpy()[rows])
        point, direction = d.max_force_point.numpy()[rows], d.max_force_direction.numpy()[rows]
        point_body = np.einsum("nji,nj->ni", rot, point - d.pos.numpy()[rows])
        direction_body = np.einsum("nji,nj->ni", rot, direction)
        return CutChoice(rows.astype(np.int64), point_body, direction_body, stress[rows], threshold[rows])

    def _cut_geometry(self, m, choice: CutChoice) -> PreparedCuts:
        """Each chosen grain's two fragments, or None where every plane tried made a sliver;
        the fragments' shape rows are built here too, so that placing them only uploads."""
        g = m.grain_rows
        return PreparedCuts.of([
            self._cut_one(m.shapes[g.shape[row]], g.scale[row], choice.point_body[k], choice.direction_body[k], self.params[g.world[row]],
                          self.rngs[g.world[row]])
            for k, row in enumerate(choice.rows)
        ])

    def _place_pending(self, sim, worlds) -> list[BreakageEvent]:
        """Overlapped: the fragments of the grains chosen at the last check, in the worlds still
        breaking."""
        choice = self.pending
        # cut now if the caller did not call prepare before the steps (then check's own clock
        # counts it, not prepare_seconds: it ran between the steps, not alongside them)
        prepared = self.prepared if self.prepared is not None else self._cut_geometry(sim.model, choice)
        self.pending = self.prepared = None
        if worlds is not None:
            keep = np.isin(sim.model.grain_rows.world[choice.rows], worlds)
            if not keep.all():
                choice, prepared = choice.subset(keep), prepared.subset(keep)
        events = self._place(sim, choice, prepared)
        self.events += events
        return events

    def _place(self, sim, choice: CutChoice, prepared: PreparedCuts) -> list[BreakageEvent]:
        """Each cut grain's fragments at its current pose and motion: one in its row, the other
        appended to its world."""
        m, d = sim.model, sim.data
        g = m.grain_rows
        made = np.array([pair is not None for pair in prepared.fragments], dtype=bool)
        self.refused += int((~made).sum())
        if not made.any():
            return []
        parents = choice.rows[made]
        pairs = prepared.pairs()
        prepared.register(sim, new_table=True)
        shape_ids = prepared.shape_ids
        pos, quat = d.pos.numpy()[parents], d.quat.numpy()[parents]
        vel, omega = d.vel.numpy()[parents], d.omega.numpy()[parents]
        first, second = fragment_states(pos, quat, vel, omega, pairs)
        parent_worlds = g.world[parents].copy()
        lineage = (g.original[parents].copy(), g.uid[parents].copy(), g.generation[parents] + 1)
        # one fragment takes its parent's row, the other is appended to the parent's world,
        # world after world (rows in the order the worlds' appends always took)
        new_rows = np.empty(len(parents), dtype=np.int64)
        order = np.argsort(parent_worlds, kind="stable")
        with sim.grain_changes():
            sim.replace_grains(parents, shape_ids[:, 0], 1.0, *first, lineage)
            new_rows[order] = sim.add_grains(
                parent_worlds[order], shape_ids[order, 1], 1.0, *(a[order] for a in second), tuple(x[order] for x in lineage)
            )
        self._new_strengths(sim, np.concatenate([parents, new_rows]))
        return [
            BreakageEvent(int(r), (int(nr),), int(w), float(s), float(t))
            for r, nr, w, s, t in zip(parents, new_rows, parent_worlds, choice.stress_Pa[made], choice.threshold_Pa[made])
        ]

    def _replace(self, sim, rows, stress, threshold) -> list[BreakageEvent]:
        """Each parent becomes ``replacement_spheres`` inscribed spheres of its shape family
        (same template shape, smaller scale) moving with its rigid motion."""
        m, d = sim.model, sim.data
        g = m.grain_rows
        counts = np.array([self.params[w].replacement_spheres for w in g.world[rows]])
        ratio = np.array([INSCRIBED_RATIO[c] for c in counts])
        d_min = np.array([self.params[w].min_fragment_diameter_m for w in g.world[rows]])
        shapes = [m.shapes[i] for i in g.shape[rows]]
        inner = g.scale[rows] * np.array([s.plane_offsets.min() for s in shapes])  # insphere radius, m
        child_scale = ratio * inner / np.array([s.bound_radius for s in shapes])
        keep = child_scale * np.array([s.equivalent_diameter for s in shapes]) >= d_min
        self.refused += int((~keep).sum())
        rows, counts, inner, child_scale = rows[keep], counts[keep], inner[keep], child_scale[keep]
        if len(rows) == 0:
            return []
        pos, vel, omega = d.pos.numpy()[rows], d.vel.numpy()[rows], d.omega.numpy()[rows]
        direction = d.max_force_direction.numpy()[rows]
        children = []  # (parent k, child index, centre)
        for k, row in enumerate(rows):
            p, rng = self.params[g.world[row]], self.rngs[g.world[row]]
            if p.plane == "force" and np.linalg.norm(direction[k]) > 0:
                axis = plane_normal_containing(direction[k], rng)  # the pieces separate across the force
            else:
                axis = random_unit_vectors(1, rng)[0]
            centres = pos[k] + inner[k] * inscribed_offsets(counts[k], axis, rng)
            children += [(k, j, c) for j, c in enumerate(centres)]
        k_of = np.array([k for k, _, _ in children])
        centre = np.array([c for _, _, c in children])
        child_vel = vel[k_of] + np.cross(omega[k_of], centre - pos[k_of])
        orientation = d.quat.numpy()[rows][k_of]
        scale = child_scale[k_of]
        shape = g.shape[rows][k_of]
        lineage = (g.original[rows][k_of], g.uid[rows][k_of], g.generation[rows][k_of] + 1)
        first = np.array([j == 0 for _, j, _ in children])
        parent_worlds = g.world[rows].copy()
        child_worlds = parent_worlds[k_of]
        appended = np.full(len(children), -1)
        others = np.flatnonzero(~first)
        others = others[np.argsort(child_worlds[others], kind="stable")]  # world after world, as in _place
        with sim.grain_changes():
            sim.replace_grains(rows, shape[first], scale[first], centre[first], orientation[first], child_vel[first],
                               omega[k_of][first], tuple(x[first] for x in lineage))
            appended[others] = sim.add_grains(child_worlds[others], shape[others], scale[others], centre[others], orientation[others],
                                              child_vel[others], omega[k_of][others], tuple(x[others] for x in lineage))
        self._new_strengths(sim, np.concatenate([rows, appended[~first]]))
        return [
            BreakageEvent(int(r), tuple(int(x) for x in appended[(k_of == k) & ~first]), int(w), float(stress[r]), float(threshold[r]))
            for k, (r, w) in enumerate(zip(rows, parent_worlds))
        ]

    def _new_strengths(self, sim, changed_rows) -> None:
        """New bodies draw new Weibull strengths (used where strength = "weibull") and start
        undamaged."""
        extra = max(0, sim.model.n_grains - len(self.uniform))
        self.uniform = np.concatenate([self.uniform, np.ones(extra)])
        self.damage = np.concatenate([self.damage, np.zeros(max(0, sim.model.n_grains - len(self.damage)))])
        self.uniform[changed_rows] = self._survival_draws(sim.model.grain_rows.world[changed_rows])
        self.damage[changed_rows] = 0.0

    def _survival_draws(self, worlds: np.ndarray) -> np.ndarray:
        """A draw of 1 - U(0, 1) for each row of ``worlds`` (their worlds, in the rows' order),
        from its world's generator: the survival probabilities of their Weibull strengths."""
        draws = np.empty(len(worlds))
        for w in np.unique(worlds):
            at = np.flatnonzero(worlds == w)
            draws[at] = 1.0 - self.rngs[w].uniform(size=len(at))
        return draws

    def _cut_one(self, shape, scale, point_body, direction_body, p: BreakageParams, rng: np.random.Generator):
        for _ in range(p.max_tries):
            if p.plane == "force" and np.linalg.norm(direction_body) > 0:
                normal = plane_normal_containing(direction_body, rng)
            else:
                normal = random_unit_vectors(1, rng)[0]
            fragments = cut(shape, scale, point_body, normal, p.min_fragment_diameter_m)
            if fragments is not None:
                return fragments
        return None
