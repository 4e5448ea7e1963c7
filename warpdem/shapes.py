"""Convex polyhedral grain shapes in their principal body frame.

A ``Shape`` is stored in shape units; a grain made from it is scaled by metres per unit. The
centroid is the origin and the body axes are the principal axes of inertia, so the inertia
tensor is diagonal. Contact uses the face planes (merged where coplanar) and a set of sample
points: the vertices, and optionally points along the edges (see ``narrow_phase``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class Shape:
    vertices: np.ndarray  # (V, 3) shape units, principal frame
    faces: np.ndarray  # (F, 3) outward-wound triangles
    plane_normals: np.ndarray  # (P, 3) unit outward normals
    plane_offsets: np.ndarray  # (P,) inside: normals @ p <= offsets
    points: np.ndarray  # (S, 3) contact sample points
    volume: float  # shape units^3
    inertia: np.ndarray  # (3,) principal moments per unit density, shape units^5

    @property
    def bound_radius(self) -> float:
        """Radius of the sphere about the centroid holding every sample point (shape units)."""
        return float(np.sqrt((self.points**2).sum(axis=1).max()))

    @property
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


def convex_shape(points: np.ndarray, edge_points: int = 0) -> Shape:
    """Shape of the convex hull of ``points`` (N, 3), moved to its principal frame.

    ``edge_points`` adds that many evenly spaced points inside every hull edge to the contact
    sample points, so that edge-edge contacts are caught sooner.
    """
    return principal_shape(points, edge_points)[0]


def principal_shape(points: np.ndarray, edge_points: int = 0, faces: np.ndarray | None = None) -> tuple[Shape, np.ndarray, np.ndarray]:
    """(shape, centroid, axes) of the convex hull of ``points``: a point p of the input frame is
    ``(p - centroid) @ axes`` in the shape's principal frame (``axes`` columns are its axes).

    ``faces`` (outward triangles of a closed convex mesh on ``points``, e.g. manifold3d's output)
    are used as they are: no new hull, so volume and inertia are exactly those of that mesh."""
    points = np.asarray(points, dtype=np.float64)
    if faces is None:
        hull = trimesh.Trimesh(points).convex_hull
    else:
        hull = trimesh.Trimesh(points, np.asarray(faces, dtype=np.int64), process=False)
    if hull.volume <= 0.0:
        raise ValueError("grain shape: the points span no volume (fewer than 4 or coplanar)")
    center = hull.center_mass
    tensor = hull.moment_inertia
    if np.abs(tensor - np.diag(np.diag(tensor))).max() <= 1e-12 * np.trace(tensor):
        # Already principal (e.g. an axis-aligned box): keep the axes as given, since eigh would
        # pick an arbitrary basis for equal moments.
        moments, axes = np.diag(tensor).copy(), np.eye(3)
    else:
        moments, axes = np.linalg.eigh(tensor)
        if np.linalg.det(axes) < 0.0:
            axes[:, 2] = -axes[:, 2]
    vertices = (hull.vertices - center) @ axes
    mesh = trimesh.Trimesh(vertices, hull.faces, process=False)
    normals, offsets = _face_planes(mesh)
    samples = [vertices]
    if edge_points > 0:
        edges = mesh.edges_unique
        t = np.arange(1, edge_points + 1) / (edge_points + 1)
        a, b = vertices[edges[:, 0]], vertices[edges[:, 1]]
        samples.append((a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]).reshape(-1, 3))
    shape = Shape(
        vertices=vertices,
        faces=np.asarray(mesh.faces, dtype=np.int64),
        plane_normals=normals,
        plane_offsets=offsets,
        points=np.concatenate(samples),
        volume=float(mesh.volume),
        inertia=np.asarray(moments, dtype=np.float64),
    )
    return shape, np.asarray(center, dtype=np.float64), axes


def _face_planes(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """One plane per face, coplanar neighbours merged (a cube has 6 planes, not 12)."""
    normals = np.asarray(mesh.face_normals, dtype=np.float64)
    offsets = np.einsum("ij,ij->i", normals, mesh.vertices[mesh.faces[:, 0]])
    keep = np.ones(len(normals), dtype=bool)
    for facet in mesh.facets:
        keep[facet[1:]] = False
    return normals[keep].copy(), offsets[keep].copy()


def sphere_shape(subdivisions: int = 1, edge_points: int = 0) -> Shape:
    """Tessellated sphere (icosphere) with the volume of a sphere of diameter 1 unit.

    ``subdivisions`` 1 gives 42 vertices and 80 faces, 2 gives 162 and 320.
    """
    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    return convex_shape(ico.vertices, edge_points).scaled_to_diameter(1.0)


def box_shape(extents) -> Shape:
    """Rectangular block with edge lengths ``extents`` (3,) in shape units."""
    half = 0.5 * np.asarray(extents, dtype=np.float64)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    return convex_shape(corners * half)
