import sys, time, importlib.util, numpy as np
from manifold3d import Manifold
import warpdem.shapes as new
spec = importlib.util.spec_from_file_location("old_shapes", "/tmp/wt_before/warpdem/shapes.py"); old = importlib.util.module_from_spec(spec); sys.modules["old_shapes"] = old; spec.loader.exec_module(old)
s = new.sphere_shape(1); rng = np.random.default_rng(1)
meshes = []
for k in range(40):
    n = rng.normal(size=3); n /= np.linalg.norm(n)
    for piece in Manifold.hull_points(s.vertices).split_by_plane(n.tolist(), float(rng.uniform(-0.2, 0.2))):
        m = piece.to_mesh64(); meshes.append((np.asarray(m.vert_properties)[:, :3].copy(), np.asarray(m.tri_verts).copy()))
for v, f in meshes:  # bitwise the same
    a, b = old.principal_shape(v, faces=f), new.principal_shape(v, faces=f)
    assert all(np.array_equal(x, y) for x, y in zip((a[0].vertices, a[0].plane_normals, a[0].inertia, a[1], a[2]), (b[0].vertices, b[0].plane_normals, b[0].inertia, b[1], b[2]))) and a[0].volume == b[0].volume
T = {"old": [], "new": []}
for rep in range(10):
    for name, mod in (("old", old), ("new", new)):
        t = time.perf_counter()
        for v, f in meshes: mod.principal_shape(v, faces=f)
        T[name].append((time.perf_counter() - t) / len(meshes) * 1e3)
print({k: f"median {np.median(v):.3f} ms (min {min(v):.3f})" for k, v in T.items()}, "per fragment, bitwise equal over", len(meshes))
