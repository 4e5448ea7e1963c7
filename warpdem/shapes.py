"""Convex polyhedral grain shapes in their principal body frame.

A ``Shape`` is stored in shape units; a grain made from it is scaled by metres per unit. The
centroid is the origin and the body axes are the principal axes of inertia, so the inertia
tensor is diagonal. Contact uses the face planes (merged where coplanar) and a set of sample
points: the vertices, and optionally points along the edges (see ``narrow_phase``).

Templates: icospheres, boxes, hulls of points, sand-like irregular grains of set elongation,
flatness and angularity (``sand_grain_shape``), and hulls of grain mesh files such as CT
grains (``load_grain_mesh``).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cache, cached_property
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import QhullError

from warpdem.kernels.tables import DIRECTION_GRID

# The narrow phase's near-plane lists (Shape.near_planes) hold, for each direction bin, every
# plane that can be the nearest one to a point inside the shape up to this fraction of its
# bounding radius deep; a deeper point tests every plane.
NEAR_PLANE_DEPTH = 0.2
# Their bounds are widened by this fraction of the bounding radius, far more than the rounding
# of a float32 plane test, so that a plane's signed distance never exceeds its bound (the
# kernel adds the rounding of the point's frame, which scales with the pair's size).
NEAR_PLANE_MARGIN = 1e-5


@dataclass(frozen=True)
class Shape:
    vertices: np.ndarray  # (V, 3) shape units, principal frame
    faces: np.ndarray  # (F, 3) outward-wound triangles
    plane_normals: np.ndarray  # (P, 3) unit outward normals
    plane_offsets: np.ndarray  # (P,) inside: normals @ p <= offsets
    points: np.ndarray  # (S, 3) contact sample points: the vertices first, then any others (edges, cut faces)
    volume: float  # shape units^3
    inertia: np.ndarray  # (3,) principal moments per unit density, shape units^5

    @cached_property
    def exit_planes(self) -> np.ndarray:
        """(DIRECTION_BINS,) int32: for each cube-map bin of directions from the centroid
        (``direction_bin_centres``), the plane through which the ray along the bin's centre
        leaves the shape. A point beyond the surface in about that direction lies outside that
        plane, so the narrow phase tests it first. Independent of scale."""
        cos = self.plane_normals @ direction_bin_centres().T  # (P, bins)
        with np.errstate(divide="ignore"):
            ray_length = np.where(cos > 0.0, self.plane_offsets[:, None] / np.where(cos > 0.0, cos, 1.0), np.inf)
        return np.argmin(ray_length, axis=0).astype(np.int32)

    @cached_property
    def near_planes(self) -> NearPlanes:
        """For each direction bin, the planes that can be the nearest to a point inside the
        shape whose direction from the centroid falls in the bin, by decreasing bound.

        A point p (|p| <= bound_radius R) in bin b, a direction within the bin's cone
        (``direction_bin_cones``), has n_k . p - o_k <= max(0, R cos(max(0, angle(n_k, axis) -
        half angle))) - o_k for plane k: that bound (plus the margin, rounded up to float32) is
        the plane's. Listed are the planes whose bound reaches ``floor`` (-NEAR_PLANE_DEPTH R):
        the narrow phase tests a point's bin's planes in order and stops at the first bound below
        the nearest distance found, and tests every plane only where that distance is below the
        floor (a point deeper than the lists reach). Independent of scale, but in shape units."""
        radius = self.bound_radius
        axes, half_angles = direction_bin_cones()
        cos = np.clip(axes @ self.plane_normals.T, -1.0, 1.0)  # (bins, P): cos of a normal's angle to a bin's axis
        sin = np.sqrt(1.0 - cos * cos)
        # cos(angle - half angle), or 1 where the cone holds the normal's direction
        largest_cos = np.where(cos >= np.cos(half_angles)[:, None], 1.0,
                               cos * np.cos(half_angles)[:, None] + sin * np.sin(half_angles)[:, None])
        bound = np.maximum(0.0, radius * largest_cos) - self.plane_offsets[None, :] + NEAR_PLANE_MARGIN * radius
        floor = np.float32(-NEAR_PLANE_DEPTH * radius)
        bins, planes = np.nonzero(bound >= floor)  # bin by bin, planes in increasing order
        exact = bound[bins, planes]
        bound32 = exact.astype(np.float32)
        bound32 = np.where(bound32 < exact, np.nextafter(bound32, np.float32(np.inf)), bound32)
        listed = bound32 >= floor
        bins, planes, bound32 = bins[listed], planes[listed], bound32[listed]
        # decreasing bounds (equal ones in any order: the kernel breaks ties by plane index),
        # then bin after bin keeping that order (a radix sort of the small bin numbers)
        order = np.argsort(-bound32)
        order = order[np.argsort(bins[order].astype(np.int16), kind="stable")]
        return NearPlanes(count=np.bincount(bins, minlength=len(axes)).astype(np.int32), plane=planes[order].astype(np.int32),
                          bound=bound32[order], floor=floor)

    @cached_property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) corners (3,) of the box about the shape in its body frame, widened by 1e-9
        of its size so that rounding never puts a point of the shape outside (shape units)."""
        margin = 1e-9 * np.abs(self.vertices).max()
        return self.vertices.min(axis=0) - margin, self.vertices.max(axis=0) + margin

    # bound_radius and lever_arms are cached: the breaker and the time step read them for every
    # grain's shape after each cut, thousands of fragment shapes in a long run.
    @cached_property
    def bound_radius(self) -> float:
        """Radius of the sphere about the centroid holding every sample point (shape units)."""
        return float(np.sqrt((self.points**2).sum(axis=1).max()))

    @cached_property
    def lever_arms(self) -> np.ndarray:
        """(3,) largest distance of a sample point from each principal axis (shape units): the
        lever arm of a contact force about that axis."""
        p = self.points
        return np.sqrt(np.array([(p[:, 1] ** 2 + p[:, 2] ** 2).max(), (p[:, 0] ** 2 + p[:, 2] ** 2).max(), (p[:, 0] ** 2 + p[:, 1] ** 2).max()]))

    @property
    def equivalent_diameter(self) -> float:
        """Diameter of the sphere of equal volume (shape units)."""
        return float((6.0 * self.volume / np.pi) ** (1.0 / 3.0))

    def scaled_to_diameter(self, diameter: float) -> Shape:
        """The same shape with an equivalent diameter of ``diameter`` units."""
        s = diameter / self.equivalent_diameter
        return Shape(
            vertices=self.vertices * s,
            faces=self.faces,
            plane_normals=self.plane_normals,
            plane_offsets=self.plane_offsets * s,
            points=self.points * s,
            volume=self.volume * s**3,
            inertia=self.inertia * s**5,
        )


@dataclass(frozen=True)
class NearPlanes:
    """``Shape.near_planes``: each direction bin's planes, bins in ``direction_bin`` order."""

    count: np.ndarray  # (DIRECTION_BINS,) int32 planes listed for each bin
    plane: np.ndarray  # (sum of counts,) int32 the planes (index within the shape), bin after bin
    bound: np.ndarray  # (sum of counts,) float32 each one's bound on n . p - o (shape units), decreasing within a bin
    floor: np.float32  # shape units: every plane whose bound reaches it is listed


def _cube_directions(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(6 len(u), 3) unit directions through cube-face coordinates (u, v) in [-1, 1]^2 of each
    face, in ``direction_bin``'s order: faces +x, -x, +y, -y, +z, -z, the other two axes in
    increasing order."""
    one = np.ones_like(u)
    faces = [(one, u, v), (-one, u, v), (u, one, v), (u, -one, v), (u, v, one), (u, v, -one)]
    d = np.concatenate([np.stack(f, axis=1) for f in faces])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@cache
def direction_bin_centres() -> np.ndarray:
    """(DIRECTION_BINS, 3) unit central directions of the narrow phase's cube-map bins, in the
    order of ``kernels.narrow_phase.direction_bin``: faces +x, -x, +y, -y, +z, -z; on each,
    the other two axes in increasing order, each cut into DIRECTION_GRID equal bins."""
    return direction_bin_cones()[0]


@cache
def direction_bin_cones() -> tuple[np.ndarray, np.ndarray]:
    """(axes (DIRECTION_BINS, 3), half angles (DIRECTION_BINS,) rad) of cones about the bins'
    central directions holding every direction of the bin: the angle to its farthest corner
    (a bin is the projection of a square of the cube's face, its edges great-circle arcs)."""
    g = int(DIRECTION_GRID)
    c = -1.0 + (np.arange(g) + 0.5) * 2.0 / g
    u, v = (a.ravel() for a in np.meshgrid(c, c, indexing="ij"))
    axes = _cube_directions(u, v)
    half = 1.0 / g
    corners = [_cube_directions(u + du, v + dv) for du in (-half, half) for dv in (-half, half)]
    cos = np.min([np.einsum("ij,ij->i", axes, corner) for corner in corners], axis=0)
    return axes, np.arccos(np.clip(cos, -1.0, 1.0))


def convex_shape(points: np.ndarray, edge_points: int = 0) -> Shape:
    """Shape of the convex hull of ``points`` (N, 3), moved to its principal frame.

    ``edge_points`` adds that many evenly spaced points inside every hull edge to the contact
    sample points, so that edge-edge contacts are caught sooner.
    """
    return principal_shape(points, edge_points)[0]


def with_face_points(shape: Shape) -> Shape:
    """``shape`` with a contact sample point at the centre (the vertices' mean) of each of its
    face planes. Two equal faces flush with each other (equal boxes side by side at one height)
    have every vertex on the other's surface, never inside it: with vertices alone they pass
    through each other; a face's centre enters the other grain as soon as they overlap."""
    size = np.abs(shape.vertices).max()
    on_plane = np.abs(shape.vertices @ shape.plane_normals.T - shape.plane_offsets) <= COPLANAR_OFFSET * size  # (V, P)
    centres = (on_plane.T @ shape.vertices) / np.maximum(on_plane.sum(axis=0), 1)[:, None]
    return dataclasses.replace(shape, points=np.vstack([shape.points, centres[on_plane.any(axis=0)]]))


def principal_shape(points: np.ndarray, edge_points: int = 0, faces: np.ndarray | None = None) -> tuple[Shape, np.ndarray, np.ndarray]:
    """(shape, centroid, axes) of the convex hull of ``points``: a point p of the input frame is
    ``(p - centroid) @ axes`` in the shape's principal frame (``axes`` columns are its axes).

    ``faces`` (outward triangles of a closed convex mesh on ``points``, e.g. manifold3d's output)
    are used as they are: no new hull, so volume and inertia are exactly those of that mesh."""
    points = np.asarray(points, dtype=np.float64)
    if faces is None:
        hull = trimesh.Trimesh(points).convex_hull
        points, faces = np.asarray(hull.vertices), hull.faces
    faces = np.asarray(faces, dtype=np.int64)
    # trimesh's mass properties of the triangles, as a Trimesh would give them, without making
    # one: its cache's bookkeeping took half of a cut fragment's shape (a breaker cost)
    triangles = points[faces]
    mass = trimesh.triangles.mass_properties(triangles, crosses=trimesh.triangles.cross(triangles))
    if mass.volume <= 0.0:
        raise ValueError("grain shape: the points span no volume (fewer than 4 or coplanar)")
    center = mass.center_mass
    tensor = mass.inertia
    if np.abs(tensor - np.diag(np.diag(tensor))).max() <= 1e-12 * np.trace(tensor):
        # Already principal (e.g. an axis-aligned box): keep the axes as given, since eigh would
        # pick an arbitrary basis for equal moments.
        moments, axes = np.diag(tensor).copy(), np.eye(3)
    else:
        moments, axes = np.linalg.eigh(tensor)
        if np.linalg.det(axes) < 0.0:
            axes[:, 2] = -axes[:, 2]
    vertices = (points - center) @ axes
    normals, offsets = _face_planes(vertices, faces)
    samples = [vertices]
    if edge_points > 0:
        edges = np.unique(np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
        t = np.arange(1, edge_points + 1) / (edge_points + 1)
        a, b = vertices[edges[:, 0]], vertices[edges[:, 1]]
        samples.append((a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]).reshape(-1, 3))
    shape = Shape(
        vertices=vertices,
        faces=faces,
        plane_normals=normals,
        plane_offsets=offsets,
        points=np.concatenate(samples),
        volume=float(mass.volume),  # a rotation about the centroid keeps it
        inertia=np.asarray(moments, dtype=np.float64),
    )
    return shape, np.asarray(center, dtype=np.float64), axes


# Faces whose unit normals are less than about 1e-6 rad apart (cosine within 1e-12 of 1), and
# whose offsets agree to 1e-9 of the shape's size, lie in one plane.
COPLANAR_COSINE = 1.0 - 1e-12
COPLANAR_OFFSET = 1e-9
# A face's normal from its edges' cross product c is good to about 2 eps size e / |c| rad, with
# e its longest edge (the vertices are rounded to eps times the shape's size): a face whose
# normal is good to this gets a plane; the others have no area but rounding's.
SLIVER_NORMAL_TOLERANCE_RAD = 1e-3


def _face_planes(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One plane per face of an outward-wound convex mesh, coplanar faces merged (a cube has 6
    planes, not 12) and faces of zero area skipped: (normals (P, 3), offsets (P,)), the first
    face of each plane kept, slivers' planes after the others.

    Pairwise in numpy: trimesh's facets (a face-adjacency graph) cost two thirds of a cut, and
    also merged adjacent faces that are nearly but not exactly coplanar (one or two of a sand
    grain's 116), so that the kept planes enclosed a little more than the hull."""
    triangles = vertices[faces]
    normals, valid = trimesh.triangles.normals(triangles)  # the normals of faces over trimesh's area tolerance
    offsets = np.einsum("ij,ij->i", normals, vertices[faces[valid, 0]])
    size = np.abs(vertices).max()
    # A cut leaves sliver faces under trimesh's tolerance (areas of 1e-13 to 1e-8 of the size
    # squared) that are faces of the hull all the same: without their planes, 28 of the 648
    # shapes of the tiny cup with breakage enclosed up to 1.2e-4 of their radius beyond their
    # vertices. A sliver's normal from its cross product is good to rounding over its area; its
    # offset is the hull's support along it, so that a tilted plane never cuts the hull.
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    length = np.linalg.norm(cross, axis=1)
    longest = np.linalg.norm(triangles - np.roll(triangles, 1, axis=1), axis=2).max(axis=1)
    sliver = ~valid & (SLIVER_NORMAL_TOLERANCE_RAD * length > 2.0 * np.finfo(np.float64).eps * size * longest)
    if sliver.any():
        sliver_normals = cross[sliver] / length[sliver, None]
        normals = np.vstack([normals, sliver_normals])
        offsets = np.concatenate([offsets, (vertices @ sliver_normals.T).max(axis=0)])
    same = (normals @ normals.T >= COPLANAR_COSINE) & (np.abs(offsets[:, None] - offsets[None, :]) <= COPLANAR_OFFSET * size)
    repeated = np.tril(same, k=-1).any(axis=1)  # a plane an earlier face already gave
    return normals[~repeated], offsets[~repeated]


def sphere_shape(subdivisions: int = 1, edge_points: int = 0) -> Shape:
    """Tessellated sphere (icosphere) with the volume of a sphere of diameter 1 unit.

    ``subdivisions`` 1 gives 42 vertices and 80 faces, 2 gives 162 and 320.
    """
    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    return convex_shape(ico.vertices, edge_points).scaled_to_diameter(1.0)


def box_shape(extents, face_points: bool = True, edge_points: int = 0) -> Shape:
    """Rectangular block with edge lengths ``extents`` (3,) in shape units, with a contact
    point at each face's centre (``face_points``) and ``edge_points`` along each edge.

    Why face points by default: a block's corners alone never enter a block it rests on face
    to face (each lies on the other's surface), so stacked blocks passed through each other; a
    face's centre enters at once. A block turned on another (a square on a square at 45
    degrees) touches edge on edge: ``edge_points`` (3, say) catch that before the faces cross."""
    half = 0.5 * np.asarray(extents, dtype=np.float64)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    shape = convex_shape(corners * half, edge_points)
    return with_face_points(shape) if face_points else shape


# Hull points of an irregular grain at angularity 0 and 1 (see sand_grain_shape), and how far
# inside the ellipsoid a point may lie at angularity 1 (fraction of its radius): points drawn
# inside are hidden by the hull, so a sharp grain has fewer vertices than points.
SMOOTH_GRAIN_POINTS = 60
SHARP_GRAIN_POINTS = 24
SHARP_GRAIN_DEPARTURE = 0.3


def sand_grain_shape(rng: np.random.Generator, elongation: float = 0.75, flatness: float = 0.7, angularity: float = 0.5, edge_points: int = 0) -> Shape:
    """A convex sand-like grain of unit equivalent diameter: the hull of random points on an
    ellipsoid, stretched so that its lengths along its principal axes of inertia are exactly
    L : I : S = 1 : elongation : elongation * flatness.

    - ``elongation`` I/L, intermediate over long length, in (0, 1]; ``flatness`` S/I, short
      over intermediate, in (0, 1]. These are Zingg's (1935) ratios, whose classes split both
      at 2/3 (Blott & Pye 2008 review them); natural sand grains mostly have I/L about 0.7-0.8
      and S/I about 0.6-0.8. 1 and 1 give an irregular grain of equal principal lengths.
    - ``angularity`` in [0, 1]: 0 puts 60 points on the ellipsoid (a rounded polyhedron of 60
      vertices, about 114 face planes, faces meeting at shallow angles); 1 puts 24 points at
      up to 30 % inside it, so that about 20 remain on the hull (about 36 planes), larger
      facets meeting at sharper edges; 0.5 gives about 37 vertices. A geometric control, not
      calibrated against a roundness chart.

    The lengths are the extents of the hull along its principal axes: stretching a solid along
    its principal axes keeps them principal, so the stretch sets the ratios exactly. Contact
    cost grows with vertices times planes, hence the moderate point counts.
    ``edge_points`` as in ``convex_shape``. The same ``rng`` state gives the same grain.
    """
    if not (0.0 < elongation <= 1.0 and 0.0 < flatness <= 1.0):
        raise ValueError(f"elongation and flatness must be in (0, 1], got {elongation} and {flatness}")
    if not 0.0 <= angularity <= 1.0:
        raise ValueError(f"angularity must be in [0, 1], got {angularity}")
    count = int(round(SMOOTH_GRAIN_POINTS - angularity * (SMOOTH_GRAIN_POINTS - SHARP_GRAIN_POINTS)))
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = 1.0 - SHARP_GRAIN_DEPARTURE * angularity * rng.uniform(size=count)
    lengths = np.array([1.0, elongation, elongation * flatness])
    raw = convex_shape(directions * radii[:, None] * lengths)
    extents = np.ptp(raw.vertices, axis=0)
    target = np.empty(3)
    target[np.argsort(extents)[::-1]] = lengths  # the longest principal extent becomes L, and so on
    return convex_shape(raw.vertices * (target / extents), edge_points).scaled_to_diameter(1.0)


def sand_grain_shapes(count: int, rng: np.random.Generator, elongation: float = 0.75, flatness: float = 0.7, angularity: float = 0.5, edge_points: int = 0) -> list[Shape]:
    """``count`` distinct grains from ``sand_grain_shape``, drawn in turn from ``rng``."""
    return [sand_grain_shape(rng, elongation, flatness, angularity, edge_points) for _ in range(count)]


def axis_ratios(shape: Shape) -> tuple[float, float]:
    """(elongation I/L, flatness S/I) of a shape: ratios of its extents along its principal axes
    of inertia (its body axes), sorted long L, intermediate I, short S."""
    long, intermediate, short = np.sort(np.ptp(shape.vertices, axis=0))[::-1]
    return float(intermediate / long), float(short / intermediate)


def read_grain_mesh(path) -> trimesh.Trimesh:
    """A grain's closed surface mesh from a file trimesh reads (STL, OBJ, PLY, OFF), in the
    file's units. ValueError naming the file if it is missing, holds no triangles, is not
    closed, or encloses no volume.

    A mesh that is not closed (open edges, or edges shared by more than two faces) is refused
    rather than hulled: holes usually mean a broken segmentation of the CT scan, whose hull
    could be a different grain. Repair it first (e.g. ``trimesh.repair.fill_holes``, MeshLab).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such grain mesh file")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many kinds for unreadable or unsupported files
        raise ValueError(f"{path}: cannot read a grain mesh: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: no triangles read (not an STL/OBJ/PLY/OFF mesh, or unreadable)")
    # OBJ files may split vertices at texture or normal seams: only the geometry matters here
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    edge_uses = np.unique(mesh.edges_sorted, axis=0, return_counts=True)[1]  # faces per edge
    open_edges, shared_edges = int((edge_uses == 1).sum()), int((edge_uses > 2).sum())
    if open_edges or shared_edges:
        raise ValueError(
            f"{path}: the grain mesh is not closed ({open_edges} open edges, {shared_edges} edges of more than two faces); "
            "a hole usually means a broken segmentation, so it is refused rather than replaced by its convex hull: repair it first"
        )
    size = float(np.ptp(mesh.vertices, axis=0).max())
    try:
        hull_volume = mesh.convex_hull.volume
    except QhullError:  # fewer than 4 points, or all in one plane
        hull_volume = 0.0
    if hull_volume <= 1e-9 * size**3:
        raise ValueError(f"{path}: the grain mesh encloses no volume (flat or degenerate)")
    return mesh


def load_grain_mesh(path, edge_points: int = 0) -> Shape:
    """The convex hull of a grain's closed mesh file (see ``read_grain_mesh``) as a Shape of unit
    equivalent diameter: the file's size and units do not matter, grains get their sizes from
    the size distribution (equivalent diameter of the hull).

    Grains are convex in this engine: a concave grain (a CT grain with dents) becomes its hull.
    How much solid that adds is ``m.convex_hull.volume / abs(m.volume)`` for
    ``m = read_grain_mesh(path)`` (1 for a convex grain). Contact cost grows with the hull's
    vertices times planes: a fine CT mesh may have hundreds; decimate it first for big runs.
    """
    mesh = read_grain_mesh(path)
    return convex_shape(mesh.convex_hull.vertices, edge_points).scaled_to_diameter(1.0)
