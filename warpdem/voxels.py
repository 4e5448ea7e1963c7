"""The pore space of a packing as a voxel image: the input of the pore-network extraction.

A voxel is solid when its centre lies inside a grain (every grain is a convex polyhedron, so
"inside" is "behind all of its face planes"); it belongs to the sample when its centre lies
inside the container and between the bottom plate (z = 0) and the platen. The image spans the
sample's bounding box and a voxel more on each side in plan; its voxels outside the sample
(that rim, the corners around a cylinder) are neither pore nor sample: solid to PoreSpy. The
test runs on the device, one thread per voxel, over a hash grid of the grains.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from warpdem.kernels import voxels as kernels
from warpdem.kernels.precision import quat, scalar, vec3

from .scene import shape_table
from .shapes import Shape
from .types import Container


@dataclass
class PoreImage:
    """A voxelised sample. Index ``[i, j, k]`` is the voxel of centre
    ``origin_m + voxel_size_m * (i + 1/2, j + 1/2, k + 1/2)``; z is the loading axis."""

    pore: np.ndarray  # bool: pore space of the sample
    sample: np.ndarray  # bool: inside the container, below the platen (pore or solid)
    voxel_size_m: float
    origin_m: np.ndarray

    @property
    def porosity(self) -> float:
        """Pore voxels over sample voxels (fraction)."""
        return float(self.pore.sum() / self.sample.sum())


def solid_voxels(shapes: list[Shape], shape_index, scale_m, pos_m, orientation, origin_m, shape_voxels, voxel_size_m: float,
                 device: str = "cpu") -> np.ndarray:
    """Bool image (``shape_voxels``) of the voxel centres inside any grain.

    ``shapes``: the templates; per grain ``shape_index``, ``scale_m`` (m per shape unit),
    ``pos_m`` (N, 3) and ``orientation`` (N, 4) quaternions (x, y, z, w); ``origin_m``: the
    image's lower corner."""
    shape_index = np.asarray(shape_index, dtype=np.int32)
    scale_m = np.asarray(scale_m, dtype=np.float64)
    table = shape_table(shapes, device)
    bound = np.array([s.bound_radius for s in shapes])[shape_index] * scale_m
    solid = wp.zeros(tuple(int(n) for n in shape_voxels), dtype=wp.uint8, device=device)
    if len(shape_index) == 0:
        return solid.numpy().astype(bool)
    points = wp.array(np.asarray(pos_m, dtype=np.float64), dtype=vec3, device=device)
    # cells of the largest grain's diameter: a query of that radius visits only the 27 cells about the voxel
    dim = int(np.clip(np.ceil((2.0 * len(bound)) ** (1.0 / 3.0)), 8, 128))
    grid = wp.HashGrid(dim, dim, dim, device=device, dtype=scalar)
    grid.build(points, float(2.0 * bound.max()))
    wp.launch(
        kernels.mark_solid,
        dim=solid.shape,
        inputs=[table.plane_start, table.plane_count, table.plane_normal, table.plane_offset,
                grid.id, wp.array(shape_index, dtype=wp.int32, device=device), wp.array(scale_m, dtype=scalar, device=device),
                wp.array(bound, dtype=scalar, device=device), float(bound.max()), points,
                wp.array(np.asarray(orientation, dtype=np.float64), dtype=quat, device=device),
                vec3(*(float(x) for x in origin_m)), float(voxel_size_m)],
        outputs=[solid],
        device=device,
    )
    return solid.numpy().astype(bool)


# The largest pore image made (voxels): extracting its network took about 130 bytes a voxel
# of the process's memory (SNOW2, 3.8e6 voxels of the CI cup), so 32 GB at this size; the
# paper's cup at the default voxel (D/25) is 2.9e7.
MAX_VOXELS = 2.5e8


def image_shape(container: Container, height_m: float, voxel_size_m: float) -> np.ndarray:
    """(3,) voxels along x, y and z of the image of a sample in ``container``, ``height_m``
    tall: the container's plan and one voxel more each side, the height (see ``pore_image``).
    Across the plan, round(width / voxel) + 2 voxels, centred: exactly the rounded count of
    them has its centre inside a box (ceil + 2 had ceil(width / voxel) in, whatever the
    rounding: a box's cross-section, and so its porosity, came out biased high, up to +2.5 % in a
    3 mm box at D/25), and the outer two lie outside."""
    plan = np.round(2.0 * np.array(container.half_widths_m) / voxel_size_m) + 2
    return np.maximum(np.append(plan, np.round(height_m / voxel_size_m)), 1)


def pore_image(shapes: list[Shape], shape_index, scale_m, pos_m, orientation, container: Container, platen_height_m: float,
               voxel_size_m: float, device: str = "cpu") -> PoreImage:
    """The sample below the platen in ``container`` (centred on the z axis, bottom plate at
    z = 0) voxelised at ``voxel_size_m``; grains as in ``solid_voxels``."""
    if not (np.isfinite(voxel_size_m) and voxel_size_m > 0):
        raise ValueError(f"voxel_size_m must be finite and > 0, got {voxel_size_m}")
    if not (np.isfinite(platen_height_m) and platen_height_m > 0):
        raise ValueError(f"platen_height_m must be finite and > 0 (the sample lies between the bottom plate at z = 0 and the"
                         f" platen), got {platen_height_m}")
    # In plan the whole container and a voxel outside it each side: PoreSpy takes an image's
    # faces for open pore space, and a box's walls, imaged to its faces, made pores there (18 %
    # more in a 3 mm box of the CI cup). The layers end at the platen: its face and the plate's
    # are the network's boundary pores.
    counts = image_shape(container, platen_height_m, voxel_size_m)
    if counts.prod() > MAX_VOXELS:
        raise ValueError(f"a voxel of {voxel_size_m * 1e3:g} mm makes {counts.prod():.3g} voxels"
                         f" ({' x '.join(f'{c:.0f}' for c in counts)}), over the {MAX_VOXELS:.2g} an image may hold:"
                         " take a larger voxel (the median grain diameter / 25 converges porosity)")
    counts = counts.astype(int)
    origin = np.array([-0.5 * counts[0] * voxel_size_m, -0.5 * counts[1] * voxel_size_m, 0.0])
    centres = [origin[a] + voxel_size_m * (np.arange(counts[a]) + 0.5) for a in range(3)]
    x, y = np.meshgrid(centres[0], centres[1], indexing="ij")
    in_plan = container.contains_xy(np.column_stack([x.ravel(), y.ravel()]), np.zeros(x.size)).reshape(x.shape)
    sample = np.repeat(in_plan[:, :, None], counts[2], axis=2)  # the layers end at the platen
    solid = solid_voxels(shapes, shape_index, scale_m, pos_m, orientation, origin, counts, voxel_size_m, device)
    return PoreImage(pore=sample & ~solid, sample=sample, voxel_size_m=float(voxel_size_m), origin_m=origin)


def packing_pore_image(packing, voxel_size_m: float, device: str = "cpu") -> PoreImage:
    """``pore_image`` of a ``geometry.Packing`` (from a Simulation or a snapshot)."""
    return pore_image(packing.shapes, packing.shape_index, packing.scale_m, packing.pos_m, packing.orientation,
                      packing.container, packing.platen_height_m, voxel_size_m, device)


def simulation_pore_image(sim, world: int, voxel_size_m: float) -> PoreImage:
    """``pore_image`` of one world of a Simulation, as it stands."""
    from .geometry import packing_of

    return packing_pore_image(packing_of(sim, world), voxel_size_m, sim.model.device)
