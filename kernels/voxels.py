"""Voxelising a packing: which voxel centres lie inside a grain (a convex polyhedron)."""
import warp as wp

from .precision import quat, scalar, vec3


@wp.kernel
def mark_solid(
    # Shapes (shape units, principal frame):
    plane_start: wp.array(dtype=wp.int32),
    plane_count: wp.array(dtype=wp.int32),
    plane_normal: wp.array(dtype=vec3),
    plane_offset: wp.array(dtype=scalar),
    # Grains:
    grid: wp.uint64,
    grain_shape: wp.array(dtype=wp.int32),
    grain_scale: wp.array(dtype=scalar),
    grain_bound_radius: wp.array(dtype=scalar),
    max_bound_radius: scalar,
    pos: wp.array(dtype=vec3),
    orientation: wp.array(dtype=quat),
    # Voxels: centre of voxel (i, j, k) is origin + voxel_size (i + 1/2, j + 1/2, k + 1/2)
    origin: vec3,
    voxel_size: scalar,
    # Out:
    solid_out: wp.array3d(dtype=wp.uint8),
):
    i, j, k = wp.tid()
    half = scalar(0.5)
    centre = origin + voxel_size * vec3(scalar(i) + half, scalar(j) + half, scalar(k) + half)
    for g in wp.hash_grid_query(grid, centre, max_bound_radius):
        offset = centre - pos[g]
        if wp.length(offset) > grain_bound_radius[g]:
            continue
        local = wp.quat_rotate_inv(orientation[g], offset) / grain_scale[g]
        s = grain_shape[g]
        inside = int(1)
        for p in range(plane_start[s], plane_start[s] + plane_count[s]):
            if wp.dot(plane_normal[p], local) > plane_offset[p]:
                inside = 0
                break
        if inside == 1:
            solid_out[i, j, k] = wp.uint8(1)
            return
