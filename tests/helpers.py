"""Small scenes for physics tests (CPU device)."""
import numpy as np

from warpdem.scene import SceneBuilder
from warpdem.simulation import Simulation
from warpdem.types import Container, MaterialParams

OPEN_BOX = Container("box", height_m=1.0, size_x_m=1.0, size_y_m=1.0)


def make_sim(grains, material=None, gravity=(0.0, 0.0, 0.0), container=OPEN_BOX, dt_safety=0.02, density=2650.0):
    """``grains``: list of (shape, scale_m, pos, quat, vel, omega) in one world."""
    b = SceneBuilder()
    w = b.add_world(container, material or MaterialParams(), density, gravity)
    for shape, scale, pos, quat, vel, omega in grains:
        idx = b.add_shape(shape)
        b.add_grains(w, idx, scale, [pos], None if quat is None else [quat], [vel], [omega])
    model, data = b.finalize("cpu")
    return Simulation(model, data, dt_safety)
