"""Small scenes for physics tests (CPU device)."""
import numpy as np

from warpdem.scene import SceneBuilder
from warpdem.simulation import Simulation
from warpdem.types import Container, MaterialParams

OPEN_BOX = Container("box", height_m=1.0, size_x_m=1.0, size_y_m=1.0)


def make_sim(grains, material=None, gravity=(0.0, 0.0, 0.0), container=OPEN_BOX, dt_safety=0.02, density=2650.0, contact_slots=32,
             device="cpu"):
    """``grains``: list of (shape, scale_m, pos, quat, vel, omega) in one world."""
    b = SceneBuilder()
    w = b.add_world(container, material or MaterialParams(), density, gravity)
    for shape, scale, pos, quat, vel, omega in grains:
        idx = b.add_shape(shape)
        b.add_grains(w, idx, scale, [pos], None if quat is None else [quat], [vel], [omega])
    model, data = b.finalize(device, contact_slots=contact_slots)
    return Simulation(model, data, dt_safety)


def one_grain_and_an_empty_world():
    """(sim, full, empty): a world with one icosphere 1 mm up in a 1 cm box under gravity, and
    a world like it built without grains (the API allows it); the icosphere is template 0."""
    from warpdem.shapes import sphere_shape

    b = SceneBuilder()
    shape = b.add_shape(sphere_shape(1))
    box = Container("box", height_m=1e-2, size_x_m=1e-2, size_y_m=1e-2)
    full, empty = (b.add_world(box, MaterialParams(), 2650.0, (0.0, 0.0, -9.81)) for _ in range(2))
    b.add_grains(full, shape, 5e-4, [[0.0, 0.0, 1e-3]])
    return Simulation(*b.finalize("cpu"), 0.2), full, empty


# 40 coarse icospheres in a 3 mm cup, deposited under 20 g and loaded fast to 1 MPa: about 20 s on one core.
TINY_CUP = """
[run]
name = "tiny"
check_interval = 100
[container]
kind = "cylinder"
diameter_mm = 3.0
[grains]
count = 40
sphere_subdivisions = 0
lattice_gap = 0.05
[deposition]
gravity_scale = 20.0
rest_velocity_m_s = 0.02
[loading]
platen_velocity_m_s = 0.25
target_stress_MPa = 1.0
record_every_MPa = 0.5
density_scale = 100.0
"""


def simple_cubic_image(diameter_m: float, voxel_m: float):
    """27 icospheres (42 vertices) on a cubic lattice of spacing ``diameter_m``, vertices touching
    the neighbours', in a box of 3 x 3 x 3 spacings with the platen on top, voxelised; and the
    polyhedron's volume (m^3)."""
    from warpdem.shapes import sphere_shape
    from warpdem.voxels import pore_image

    shape = sphere_shape(1)
    scale = diameter_m / (2.0 * shape.bound_radius)
    centres = (np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.5) * diameter_m
    centres[:, :2] -= 1.5 * diameter_m
    side = 3 * diameter_m
    image = pore_image([shape], np.zeros(27, dtype=int), np.full(27, scale), centres, np.tile((0.0, 0.0, 0.0, 1.0), (27, 1)),
                       Container("box", height_m=side, size_x_m=side, size_y_m=side), side, voxel_m)
    return image, shape.volume * scale**3
