"""A packing as a surface mesh file for Avizo, ParaView or MeshLab: STL (binary) or PLY (binary).

Every grain is a closed convex triangle mesh with its own vertices (no vertex is shared between
grains), outward-wound, so each grain's volume and surface can be measured from the file. The
coordinates are in ``unit`` (mm by default: the grains are about 0.6 mm, and metres would
give coordinates of 1e-4 that some tools round or display badly); the world frame is the
simulation's, with the bottom plate at z = 0, the container's axis on the z axis and z up.

PLY carries more than the geometry: an RGBA colour per vertex by the grain's breakage
generation (the palette of ``generation_colours``, the one the slice images use), and two
integer face properties, ``grain`` (the grain's index in the Packing) and ``generation``
(cuts since the original grain). Viewers that ignore extra properties still read the file.

Files are written atomically (a temporary file beside the target, then renamed): a failure
leaves the old file, or none, never a half-written one.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from .geometry import Packing, grain_mesh
from .results import atomic_write_bytes

UNITS = {"m": 1.0, "mm": 1e3, "um": 1e6}  # file units per metre
FORMATS = (".stl", ".ply")

# RGB by breakage generation: unbroken grains sand-coloured, then one hue per generation; the
# last stands for it and every later generation. Pore blue is kept out of the grain colours so
# that slices read like a blue-epoxy thin section.
GENERATION_PALETTE = np.array(
    [
        (222, 196, 150),  # 0: unbroken
        (235, 125, 45),
        (200, 45, 60),
        (125, 60, 165),
        (60, 150, 75),
        (220, 110, 175),
        (140, 95, 55),
        (230, 195, 40),
    ],
    dtype=np.uint8,
)


def generation_colours(generation) -> np.ndarray:
    """(N, 3) uint8 RGB of breakage generations (N,); generations past the palette share its
    last colour."""
    return GENERATION_PALETTE[np.clip(np.asarray(generation, dtype=np.int64), 0, len(GENERATION_PALETTE) - 1)]


def export_packing(packing: Packing, path, unit: str = "mm") -> Path:
    """Write every grain of ``packing`` to ``path`` (.stl or .ply, by its suffix) in ``unit``
    ('m', 'mm' or 'um'); returns the path."""
    path = Path(path)
    suffix = check_output(path)
    scale = _unit_scale(unit)
    if len(packing) == 0:
        raise ValueError(f"{path}: the packing has no grains to export")
    combined = grain_mesh(packing)
    mesh = trimesh.Trimesh(combined.vertices_m * scale, combined.triangles, process=False)
    description = f"warpdem packing, {len(packing)} grains, unit {unit}"
    if suffix == ".stl":
        data = _stl_with_header(mesh, description)
    else:
        face_grain = packing.face_grain()
        alpha = np.full((len(combined.vertex_grain), 1), 255, dtype=np.uint8)
        mesh.visual.vertex_colors = np.hstack([generation_colours(packing.generation[combined.vertex_grain]), alpha])
        mesh.face_attributes["grain"] = face_grain.astype(np.int32)
        mesh.face_attributes["generation"] = np.asarray(packing.generation, dtype=np.int32)[face_grain]
        comments = [description, "vertex colour: breakage generation", "face properties: grain (index in the packing), generation",
                    f"platen height {packing.platen_height_m * scale:.6g} {unit}"]
        data = _ply_with_comments(mesh, comments)
    atomic_write_bytes(path, data)
    return path


def export_container(packing: Packing, path, unit: str = "mm", segments: int = 128) -> Path:
    """Write the boundary of the sample (the container's inner wall from the bottom plate at
    z = 0 up to the platen, closed by the plate and the platen) to ``path`` (.stl or .ply) as
    one closed mesh in ``unit``: the region of interest that bounds the pore space. A cylinder
    is a prism of ``segments`` sides inscribed in it. Returns the path."""
    path = Path(path)
    suffix = check_output(path)
    scale = _unit_scale(unit)
    container, height = packing.container, packing.platen_height_m
    if container.kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=0.5 * container.diameter_m, height=height, sections=segments)
    else:
        mesh = trimesh.creation.box(extents=(container.size_x_m, container.size_y_m, height))
    mesh.apply_translation((0.0, 0.0, 0.5 * height))
    mesh.vertices = mesh.vertices * scale
    description = f"warpdem sample boundary ({container.kind}), unit {unit}"
    data = _stl_with_header(mesh, description) if suffix == ".stl" else _ply_with_comments(mesh, [description])
    atomic_write_bytes(path, data)
    return path


def check_output(path) -> str:
    """The format (".stl" or ".ply") of a mesh file to write at ``path``; ``ValueError`` if it
    has another suffix, is a directory, or its directory cannot be made (a file stands where it
    would be). Missing directories are made when the file is written."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"{path}: unknown mesh format {path.suffix!r}; use one of {', '.join(FORMATS)}")
    check_file_place(path)
    return suffix


def check_file_place(path: Path) -> None:
    """``ValueError`` if a file cannot be written at ``path``: it is a directory, or a file
    stands where one of its directories would be made. Checked before the work that fills it."""
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise ValueError(f"{path}: {folder} is not a directory")
    if path.is_dir():
        raise ValueError(f"{path}: is a directory")


def _unit_scale(unit: str) -> float:
    if unit not in UNITS:
        raise ValueError(f"unit must be one of {', '.join(UNITS)}, not {unit!r}")
    return UNITS[unit]


def _stl_with_header(mesh: trimesh.Trimesh, description: str) -> bytes:
    """Binary STL with ``description`` in its 80-byte header (trimesh leaves it blank). It must
    not begin with 'solid', or readers take the file for ASCII STL."""
    data = trimesh.exchange.stl.export_stl(mesh)
    return description.encode("ascii")[:80].ljust(80, b"\0") + data[80:]


def _ply_with_comments(mesh: trimesh.Trimesh, comments: list[str]) -> bytes:
    """Binary PLY with ``comments`` in its header, after the 'ply' and 'format' lines."""
    data = trimesh.exchange.ply.export_ply(mesh, encoding="binary")
    second_line_end = data.index(b"\n", data.index(b"\n") + 1) + 1
    text = "".join(f"comment {c}\n" for c in comments).encode("ascii")
    return data[:second_line_end] + text + data[second_line_end:]
