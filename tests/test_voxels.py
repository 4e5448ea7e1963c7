"""Voxelising a packing against analytic volumes and porosities."""
import numpy as np
import pytest

from helpers import simple_cubic_image
from warpdem.shapes import box_shape, sphere_shape
from warpdem.types import Container, quat_to_matrix
from warpdem.voxels import pore_image


def test_one_grain_has_its_volume_and_its_turned_extent():
    """A 1 x 0.5 x 0.25 mm brick, turned, at 1/50 mm per voxel: solid volume equal to the
    brick's within 1 %, and its height in z that of the turned brick (sum of |R_zi| e_i)
    within two voxels."""
    extents = np.array([1e-3, 0.5e-3, 0.25e-3])
    shape = box_shape(extents * 1e3)
    q = np.array([0.3, -0.2, 0.5, 0.8])
    q /= np.linalg.norm(q)
    voxel = 2e-5
    image = pore_image([shape], [0], [1e-3], [[0.0, 0.0, 1e-3]], [q],
                       Container("box", height_m=2e-3, size_x_m=2e-3, size_y_m=2e-3), 2e-3, voxel)
    solid = image.sample & ~image.pore
    assert abs(solid.sum() * voxel**3 / np.prod(extents) - 1.0) < 0.01
    layers = np.flatnonzero(solid.any(axis=(0, 1)))
    height = (layers[-1] - layers[0] + 1) * voxel
    expected = np.abs(quat_to_matrix(q[None])[0][2]) @ extents
    assert abs(height - expected) < 2 * voxel, (height, expected)


def test_simple_cubic_packing_porosity():
    """27 icospheres on a cubic lattice of their diameter in a box of 3 x 3 x 3 diameters:
    porosity 1 - 27 V / (27 D^3) with V the polyhedron's volume, within 0.005 at D/20."""
    d = 1e-3
    image, volume = simple_cubic_image(d, d / 20)
    exact = 1.0 - volume / d**3
    # the sample: all of the image but its rim in plan, a voxel outside each wall
    assert image.sample[1:-1, 1:-1].all() and not image.sample[[0, -1]].any() and not image.sample[:, [0, -1]].any()
    assert abs(image.porosity - exact) < 0.005, (image.porosity, exact)


def test_a_boxs_walls_bound_the_pore_space():
    """An empty 2 x 2 mm box (platen at 1 mm) of 0.05 mm voxels: the pore space's distance to
    the nearest non-pore voxel (scipy's Euclidean transform, as PoreSpy's) is at most the half
    width, 1 mm, from the walls: they are solid, not open faces of the image, which made pores
    along a box's walls. The sample is the box to a voxel, though its side (2.03 mm) is no
    whole number of voxels."""
    from scipy.ndimage import distance_transform_edt

    voxel = 5e-5
    image = pore_image([sphere_shape(0)], [], [], np.zeros((0, 3)), np.zeros((0, 4)),
                       Container("box", height_m=3e-3, size_x_m=2.03e-3, size_y_m=2.03e-3), 1e-3, voxel)
    assert image.pore.sum() * voxel**2 / image.pore.shape[2] == pytest.approx(2.03e-3**2, rel=2 * voxel / 2.03e-3)
    distance = distance_transform_edt(image.pore) * voxel
    assert distance.max() == pytest.approx(1.015e-3, abs=voxel)


def test_a_boxs_cross_section_is_its_area_without_bias():
    """A 3 mm box at 41 voxel sizes from 0.040 to 0.044 mm: round(3 mm / voxel) voxels across
    it each way have their centres inside, so the sample's cross-section is the box's with no
    bias, its mean over the sizes within 0.1 % (the image had ceil + 2 voxels across, every
    size's area came out at or above the box's, +1.3 % on the mean, and the porosity with it)."""
    side = 3e-3
    errors = []
    for voxel in np.linspace(4.0e-5, 4.4e-5, 41):
        image = pore_image([sphere_shape(0)], [], [], np.zeros((0, 3)), np.zeros((0, 4)),
                           Container("box", height_m=side, size_x_m=side, size_y_m=side), side, voxel)
        across = int(round(side / voxel))
        assert image.sample[:, :, 0].sum() == across**2
        errors.append(across**2 * voxel**2 / side**2 - 1.0)
    assert abs(np.mean(errors)) < 1e-3, np.mean(errors)


def test_cylinder_sample_is_the_disc_below_the_platen():
    """An empty 4 mm cylinder with the platen at 1 mm: the sample voxels' volume is the
    cylinder's within 1 %, and every one of them is pore."""
    image = pore_image([sphere_shape(0)], [], [], np.zeros((0, 3)), np.zeros((0, 4)),
                       Container("cylinder", height_m=5e-3, diameter_m=4e-3), 1e-3, 4e-5)
    volume = image.sample.sum() * image.voxel_size_m**3
    assert abs(volume / (np.pi * 4e-6 * 1e-3) - 1.0) < 0.01
    assert image.porosity == 1.0


def test_an_image_too_large_to_hold_is_refused_before_it_is_made():
    """A 1e-5 mm voxel in a 4 mm cup would be 1.6e20 voxels: a clear error, not a failed allocation."""
    with pytest.raises(ValueError, match=r"a voxel of 1e-05 mm makes .* voxels .* over the 2.5e\+08 an image may hold"):
        pore_image([sphere_shape(0)], [], [], np.zeros((0, 3)), np.zeros((0, 4)),
                   Container("cylinder", height_m=5e-3, diameter_m=4e-3), 1e-3, 1e-8)
