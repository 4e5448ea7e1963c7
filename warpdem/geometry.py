"""One world's grains at one instant as plain arrays: what export, slices, the live view and the
snapshot reader share.

A ``Packing`` holds the shape templates and, per grain, the template index, the scale (m per
shape unit), the centroid and orientation, and the lineage; the container and the platen
height complete the sample. It is made from a running Simulation (``packing_of``) or read
back from an HDF5 snapshot, and gives the grains as meshes in the world frame (m).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from .shapes import Shape
from .types import Container, quat_to_matrix


@dataclass
class Packing:
    """One world's grains (SI units; quaternions stored (x, y, z, w) as Warp does)."""

    shapes: list[Shape]  # templates, shape units, principal frame
    shape_index: np.ndarray  # (N,) int, into shapes
    scale_m: np.ndarray  # (N,) m per shape unit
    pos_m: np.ndarray  # (N, 3) centroids
    orientation: np.ndarray  # (N, 4) body-to-world rotations
    generation: np.ndarray  # (N,) cuts since the original grain (0 = unbroken)
    uid: np.ndarray  # (N,) unique id of the grain
    original: np.ndarray  # (N,) uid of the original grain it comes from
    container: Container
    platen_height_m: float
    stress_MPa: float = float("nan")

    def __len__(self) -> int:
        return len(self.shape_index)

    def __repr__(self) -> str:  # the dataclass's would print every array and shape
        return (f"Packing({len(self)} grains of {len(self.shapes)} shapes, {self.container.kind} container,"
                f" platen at {self.platen_height_m * 1e3:.4g} mm, {self.stress_MPa:.3g} MPa)")

    def vertices(self, grain: int) -> np.ndarray:
        """(V, 3) vertices of one grain in the world frame (m)."""
        shape = self.shapes[int(self.shape_index[grain])]
        rot = quat_to_matrix(self.orientation[grain : grain + 1])[0]
        return (shape.vertices * self.scale_m[grain]) @ rot.T + self.pos_m[grain]

    def meshes(self) -> list[trimesh.Trimesh]:
        """Every grain as a closed convex mesh in the world frame (m), in grain order."""
        return [trimesh.Trimesh(self.vertices(i), self.shapes[int(s)].faces, process=False) for i, s in enumerate(self.shape_index)]

    def mesh(self) -> trimesh.Trimesh:
        """All grains in one mesh (m); ``face_grain`` below tells which grain each face is of."""
        if not len(self):
            return trimesh.Trimesh()
        combined = grain_mesh(self)
        return trimesh.Trimesh(combined.vertices_m, combined.triangles, process=False)

    def face_grain(self) -> np.ndarray:
        """(F,) grain index of every face of ``mesh()``."""
        counts = np.array([len(self.shapes[int(s)].faces) for s in self.shape_index], dtype=np.int64)
        return np.repeat(np.arange(len(counts)), counts)


def packing_of(sim, world: int, stress_MPa: float = float("nan")) -> Packing:
    """World ``world`` of a Simulation as it stands."""
    m = sim.model
    g = m.grain_rows
    rows = g.world == world
    return Packing(
        shapes=m.shapes,
        shape_index=g.shape[rows].copy(),
        scale_m=g.scale[rows].copy(),
        pos_m=sim.positions()[rows],
        orientation=sim.orientations()[rows],
        generation=g.generation[rows].copy(),
        uid=g.uid[rows].copy(),
        original=g.original[rows].copy(),
        container=m.containers[world],
        platen_height_m=float(sim.platen_height()[world]),
        stress_MPa=stress_MPa,
    )


@dataclass
class GrainMesh:
    """All grains of a packing in one triangle mesh, world frame (m)."""

    vertices_m: np.ndarray  # (V, 3)
    triangles: np.ndarray  # (T, 3) indices into vertices_m
    vertex_grain: np.ndarray  # (V,) grain of each vertex


def grain_mesh(packing: Packing) -> GrainMesh:
    """The grains of ``packing`` as one mesh, built by numpy gathers from the templates in use
    instead of a trimesh object per grain (5x faster for 1e4 fragments of distinct shapes)."""
    if len(packing) == 0:  # a world without grains: an empty mesh (there is nothing to concatenate)
        return GrainMesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64))
    used, template = np.unique(packing.shape_index, return_inverse=True)
    shapes = [packing.shapes[int(s)] for s in used]
    template_vertex_counts = np.array([len(s.vertices) for s in shapes], dtype=np.int64)
    template_face_counts = np.array([len(s.faces) for s in shapes], dtype=np.int64)
    n_vertices, n_faces = template_vertex_counts[template], template_face_counts[template]

    vertex_grain = np.repeat(np.arange(len(packing)), n_vertices)
    body_rows = _ranges(n_vertices) + np.repeat(_starts(template_vertex_counts)[template], n_vertices)
    body = np.concatenate([s.vertices for s in shapes])[body_rows]
    # scaled rotation of each grain, applied column by column to keep the gathers (V, 3)
    rot = quat_to_matrix(packing.orientation) * packing.scale_m[:, None, None]
    vertices = packing.pos_m[vertex_grain].copy()
    for j in range(3):
        vertices += rot[vertex_grain, :, j] * body[:, j : j + 1]
    face_rows = _ranges(n_faces) + np.repeat(_starts(template_face_counts)[template], n_faces)
    faces = np.concatenate([s.faces for s in shapes])[face_rows]
    triangles = faces + np.repeat(_starts(n_vertices), n_faces)[:, None]
    return GrainMesh(vertices, triangles, vertex_grain)


def _starts(counts: np.ndarray) -> np.ndarray:
    """Offset of each block in a concatenation of blocks of ``counts`` rows."""
    return np.cumsum(counts) - counts


def _ranges(counts: np.ndarray) -> np.ndarray:
    """0..c-1 for every c in ``counts``, concatenated."""
    total = int(counts.sum())
    return np.arange(total, dtype=np.int64) - np.repeat(_starts(counts), counts)
