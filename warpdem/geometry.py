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
        meshes = self.meshes()
        if not meshes:
            return trimesh.Trimesh()
        return trimesh.util.concatenate(meshes)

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
