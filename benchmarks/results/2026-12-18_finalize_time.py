"""SceneBuilder.add_grains + finalize of an n^3 sphere lattice on the CPU, timed (s)."""
import sys, time
import numpy as np
from warpdem.scene import SceneBuilder
from warpdem.shapes import sphere_shape
from warpdem.types import Container, MaterialParams
n = int(sys.argv[1]); d = 1e-3
g = (np.arange(n) - (n - 1) / 2) * 1.05 * d
x, y, z = np.meshgrid(g, g, (np.arange(n) + 0.5) * 1.05 * d, indexing="ij")
pos = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
b = SceneBuilder(); s = b.add_shape(sphere_shape(1))
w = b.add_world(Container("box", height_m=2 * n * d, size_x_m=1.2 * n * d, size_y_m=1.2 * n * d), MaterialParams())
t = time.perf_counter(); b.add_grains(w, s, d, pos); b.finalize("cpu"); print(f"{n**3} grains: add_grains + finalize {time.perf_counter() - t:.2f} s")
