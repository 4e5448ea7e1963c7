"""Irregular sand-like grains and user grain meshes: shape controls, mesh files, scenarios, cuts."""
import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull, HalfspaceIntersection
from manifold3d import Manifold

from warpdem.breakage import cut, random_unit_vectors
from warpdem.compaction import Compaction
from warpdem.sample import build_simulation
from warpdem.scenario import ScenarioError, load_scenario, parse_scenario
from warpdem.snapshot import load_compaction, write_snapshot
from warpdem.shapes import axis_ratios, load_grain_mesh, principal_shape, read_grain_mesh, sand_grain_shape, sand_grain_shapes

UNIT_VOLUME = np.pi / 6.0  # a shape of unit equivalent diameter


def _principal_lengths(shape) -> np.ndarray:
    """L >= I >= S: extents along the principal axes of inertia, found here by trimesh (not by
    the generator's own frame)."""
    mesh = trimesh.Trimesh(shape.vertices, shape.faces, process=False)
    local = (mesh.vertices - mesh.center_mass) @ mesh.principal_inertia_vectors.T
    return np.sort(np.ptp(local, axis=0))[::-1]


@pytest.mark.parametrize("elongation, flatness", [(0.75, 0.7), (0.6, 0.85)])
@pytest.mark.parametrize("angularity", [0.0, 0.5, 1.0])
def test_generated_grains_have_the_requested_axis_ratios_and_unit_diameter(elongation, flatness, angularity):
    """I/L and S/I of every grain are the requested ones to 1e-6 (the stretch along the
    principal axes sets them exactly); the volume is that of a unit sphere's to 1e-12."""
    for shape in sand_grain_shapes(8, np.random.default_rng(3), elongation, flatness, angularity):
        long, intermediate, short = _principal_lengths(shape)
        assert intermediate / long == pytest.approx(elongation, abs=1e-6)
        assert short / intermediate == pytest.approx(flatness, abs=1e-6)
        assert axis_ratios(shape) == pytest.approx((elongation, flatness), abs=1e-6)
        assert shape.volume == pytest.approx(UNIT_VOLUME, rel=1e-12)
        assert shape.equivalent_diameter == pytest.approx(1.0, rel=1e-12)


def test_grains_are_convex_in_their_principal_frame():
    """Every vertex is a hull vertex and lies behind every face plane; closed, convex mesh with
    the centroid at the origin and a diagonal inertia tensor."""
    for angularity in (0.0, 0.5, 1.0):
        for shape in sand_grain_shapes(5, np.random.default_rng(4), 0.7, 0.65, angularity):
            assert len(trimesh.Trimesh(shape.vertices).convex_hull.vertices) == len(shape.vertices)
            assert np.all(shape.vertices @ shape.plane_normals.T <= shape.plane_offsets + 1e-12)
            mesh = trimesh.Trimesh(shape.vertices, shape.faces, process=False)
            assert mesh.is_watertight and mesh.is_convex
            assert np.allclose(mesh.center_mass, 0.0, atol=1e-12)
            tensor = mesh.moment_inertia
            assert np.abs(tensor - np.diag(np.diag(tensor))).max() < 1e-9 * np.trace(tensor)


def test_face_planes_are_the_hull_faces_planes_and_a_zero_area_face_gives_none(rng):
    """Each face of a grain or fragment lies on one of its planes (so the planes bound the hull
    itself, not more), each plane is a unit normal; a mesh with a face of zero area (manifold3d
    makes some) gets no plane from it: a zero normal made the grain's SDF never negative, so
    that no other grain's point could ever enter it (2 of the CI cup's 69 shapes were so)."""
    grains = [sand_grain_shape(rng, angularity=a) for a in (0.0, 0.5, 1.0)]
    shapes = grains + [f.shape for g in grains for f in cut(g, 1.0, 0.1 * rng.normal(size=3), rng.normal(size=3), 1e-3)]
    for shape in shapes:
        np.testing.assert_allclose(np.linalg.norm(shape.plane_normals, axis=1), 1.0, rtol=1e-12)
        centres = shape.vertices[shape.faces].mean(axis=1)
        gap = np.abs(centres @ shape.plane_normals.T - shape.plane_offsets).min(axis=1)
        assert gap.max() < 1e-9 * np.abs(shape.vertices).max()
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    cube = trimesh.Trimesh(corners).convex_hull
    with_sliver = np.vstack([cube.faces, [[0, 0, 1]]])  # two corners the same: no area
    shape, _, _ = principal_shape(cube.vertices, faces=with_sliver)
    assert len(shape.plane_offsets) == 6
    np.testing.assert_allclose(np.linalg.norm(shape.plane_normals, axis=1), 1.0)
    assert (shape.plane_normals @ np.zeros(3) - shape.plane_offsets).max() == pytest.approx(-0.5)  # centre inside


def test_the_planes_enclose_the_hull_and_no_more_after_repeated_cuts():
    """Sand grains cut, and their fragments cut again, three generations, each cut through a
    point just inside a vertex (as a cut through a vertex's contact point): the intersection of
    each shape's half-spaces is its hull to 1e-8 of its size (found: at most 1.3e-9).

    Such cuts leave sliver faces that trimesh gives no normal, with areas down to 1e-13 of the
    size squared. Without their planes the same shapes enclose up to 3e-5 of their size more
    (manifold3d 4.0; 1.5e-5 with 3.5), and 28 of the 648 shapes of the tiny cup with breakage
    enclosed up to 1.2e-4 of their radius more. How many slivers a seed gives depends on
    manifold3d's version (13 over these four seeds with 4.0, 70 with 3.5), hence four."""
    shapes, slivers = [], 0
    for seed in (21, 1, 4, 5):
        rng = np.random.default_rng(seed)
        generation = [sand_grain_shape(rng, angularity=a) for a in (0.2, 0.5, 0.8)]
        shapes += generation
        for _ in range(3):
            pieces = [cut(s, 1.0, (1.0 - 1e-6) * s.vertices[rng.integers(len(s.vertices))], rng.normal(size=3), 1e-3)
                      for s in generation]
            generation = [f.shape for p in pieces if p is not None for f in p]
            shapes += generation
    slivers = sum(int((~trimesh.triangles.normals(s.vertices[s.faces])[1]).sum()) for s in shapes)
    assert len(shapes) > 100 and slivers >= 10
    for shape in shapes:
        size = np.abs(shape.vertices).max()
        box = np.vstack([np.hstack([np.eye(3), -10 * size * np.ones((3, 1))]), np.hstack([-np.eye(3), -10 * size * np.ones((3, 1))])])
        region = HalfspaceIntersection(np.vstack([np.column_stack([shape.plane_normals, -shape.plane_offsets]), box]), np.zeros(3))
        hull = ConvexHull(shape.vertices)
        outside = region.intersections @ hull.equations[:, :3].T + hull.equations[:, 3]
        assert outside.max() < 1e-8 * size


def test_angularity_gives_fewer_vertices_and_sharper_edges():
    """Angularity 0: all 60 ellipsoid points are hull vertices (a strictly convex surface has no
    hidden point); 1: between 14 and 24 of the 24 points remain, and the mean angle between
    neighbouring faces is over 1.5 times that of the rounded grains (about 0.6 vs 0.3 rad)."""
    def mean_edge_angle(shapes):
        return np.mean([trimesh.Trimesh(s.vertices, s.faces, process=False).face_adjacency_angles.mean() for s in shapes])

    rounded = sand_grain_shapes(10, np.random.default_rng(5), 0.75, 0.7, 0.0)
    sharp = sand_grain_shapes(10, np.random.default_rng(5), 0.75, 0.7, 1.0)
    assert all(len(s.vertices) == 60 for s in rounded)
    assert all(14 <= len(s.vertices) <= 24 for s in sharp)
    assert mean_edge_angle(sharp) > 1.5 * mean_edge_angle(rounded)


def test_grains_are_deterministic_from_the_generator():
    a = sand_grain_shape(np.random.default_rng(11))
    b = sand_grain_shape(np.random.default_rng(11))
    c = sand_grain_shape(np.random.default_rng(12))
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.plane_offsets, b.plane_offsets)
    assert a.vertices.shape != c.vertices.shape or not np.allclose(a.vertices, c.vertices)
    with pytest.raises(ValueError, match="elongation and flatness"):
        sand_grain_shape(np.random.default_rng(1), elongation=1.2)


@pytest.mark.parametrize("suffix", ["stl", "obj"])
def test_mesh_files_load_to_their_hull_at_unit_diameter(tmp_path, suffix):
    """A 1 x 2 x 3 box reads back with volume 6 and becomes a unit-diameter block of ratios
    I/L = 2/3, S/I = 1/2; an icosphere keeps its 42 vertices."""
    box, ico = trimesh.creation.box((1.0, 2.0, 3.0)), trimesh.creation.icosphere(1, radius=2.0)
    box.export(tmp_path / f"box.{suffix}")
    ico.export(tmp_path / f"ico.{suffix}")
    assert read_grain_mesh(tmp_path / f"box.{suffix}").volume == pytest.approx(6.0, rel=1e-9)
    block = load_grain_mesh(tmp_path / f"box.{suffix}")
    assert block.volume == pytest.approx(UNIT_VOLUME, rel=1e-9)
    assert axis_ratios(block) == pytest.approx((2.0 / 3.0, 0.5), rel=1e-9)
    assert len(block.plane_normals) == 6
    ball = load_grain_mesh(tmp_path / f"ico.{suffix}")
    assert len(ball.vertices) == 42 and ball.volume == pytest.approx(UNIT_VOLUME, rel=1e-9)


def test_concave_mesh_becomes_its_hull(tmp_path):
    """An L of three unit cubes (volume 3): its hull holds 3.5, a ratio of 7/6."""
    solid = Manifold.cube([2.0, 1.0, 1.0]) + Manifold.cube([1.0, 2.0, 1.0])
    out = solid.to_mesh64()
    trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts)).export(tmp_path / "ell.stl")
    mesh = read_grain_mesh(tmp_path / "ell.stl")
    assert mesh.volume == pytest.approx(3.0, rel=1e-9)
    assert mesh.convex_hull.volume / mesh.volume == pytest.approx(7.0 / 6.0, rel=1e-9)
    assert load_grain_mesh(tmp_path / "ell.stl").volume == pytest.approx(UNIT_VOLUME, rel=1e-9)


def test_bad_mesh_files_are_refused_naming_the_file(tmp_path):
    ico = trimesh.creation.icosphere(1)
    trimesh.Trimesh(ico.vertices, ico.faces[1:]).export(tmp_path / "holed.stl")  # one face deleted
    with pytest.raises(ValueError, match=r"holed\.stl: the grain mesh is not closed \(3 open edges"):
        load_grain_mesh(tmp_path / "holed.stl")
    with pytest.raises(ValueError, match=r"missing\.stl: no such grain mesh file"):
        load_grain_mesh(tmp_path / "missing.stl")
    (tmp_path / "junk.stl").write_bytes(b"not a mesh at all")
    with pytest.raises(ValueError, match=r"junk\.stl: no triangles read"):
        load_grain_mesh(tmp_path / "junk.stl")
    # two triangles back to back: closed, but no volume
    trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 1]], process=False).export(tmp_path / "flat.stl")
    with pytest.raises(ValueError, match=r"flat\.stl: the grain mesh encloses no volume"):
        load_grain_mesh(tmp_path / "flat.stl")


IRREGULAR = """[run]
name = "sand"
seed = 3
[container]
kind = "box"
size_x_mm = 6.0
size_y_mm = 6.0
[grains]
count = 60
diameter_min_mm = 0.5
diameter_max_mm = 1.0
distribution = "gaussian"
shape = "irregular"
elongation = 0.7
flatness = 0.75
shape_variants = 6
"""


def test_irregular_scenario_builds_grains_of_several_templates():
    """60 grains over 6 templates, all used; equivalent diameters within 0.5-1 mm; templates of
    the requested ratios; no two bounding spheres overlap on the initial lattice (its spacing
    is set by the bulkiest template)."""
    sim = build_simulation(parse_scenario(IRREGULAR), "cpu")
    m, g = sim.model, sim.model.grain_rows
    assert len(m.shapes) == 6 and len(np.unique(g.shape)) == 6
    diameter_mm = 2e3 * g.equiv_radius
    assert diameter_mm.min() >= 0.5 - 1e-9 and diameter_mm.max() <= 1.0 + 1e-9
    for shape in m.shapes:
        assert axis_ratios(shape) == pytest.approx((0.7, 0.75), abs=1e-6)
    pos = sim.positions()
    gap = np.linalg.norm(pos[:, None] - pos[None], axis=2) - (g.bound_radius[:, None] + g.bound_radius[None])
    assert gap[~np.eye(len(pos), dtype=bool)].min() > 0.0


def test_mesh_scenario_takes_files_relative_to_it(tmp_path):
    (tmp_path / "grains").mkdir()
    trimesh.creation.box((1.0, 2.0, 3.0)).export(tmp_path / "grains" / "a.stl")
    trimesh.creation.icosphere(1).export(tmp_path / "grains" / "b.obj")
    text = IRREGULAR.replace('shape = "irregular"', 'shape = "mesh"\nmesh_files = ["grains/*.stl", "grains/b.obj"]')
    (tmp_path / "sand.toml").write_text(text)
    scenario = load_scenario(tmp_path / "sand.toml")
    assert [p.rsplit("/", 1)[-1] for p in scenario.worlds[0].grains.mesh_files] == ["a.stl", "b.obj"]
    sim = build_simulation(scenario, "cpu")
    assert sorted(len(s.vertices) for s in sim.model.shapes) == [8, 42]
    assert len(np.unique(sim.model.grain_rows.shape)) == 2
    # a snapshot of it builds the same grains again (resume, load_compaction)
    path = write_snapshot(tmp_path / "start.h5", Compaction(sim, scenario), "cpu")
    # ... also where its mesh files are not (a run directory copied to another machine)
    (tmp_path / "grains").rename(tmp_path / "elsewhere")
    loaded = load_compaction(path, device="cpu").sim
    (tmp_path / "elsewhere").rename(tmp_path / "grains")
    np.testing.assert_array_equal(loaded.positions(), sim.positions())
    np.testing.assert_array_equal(loaded.model.grain_rows.shape, sim.model.grain_rows.shape)
    assert [len(s.vertices) for s in loaded.model.shapes] == [len(s.vertices) for s in sim.model.shapes]
    # a holed mesh: the scenario error names the scenario, the field and the mesh file
    ico = trimesh.creation.icosphere(1)
    trimesh.Trimesh(ico.vertices, ico.faces[1:]).export(tmp_path / "grains" / "c.stl")
    with pytest.raises(ScenarioError, match=r"sand\.toml: world 'sand': \[grains\] mesh_files: .*c\.stl: the grain mesh is not closed"):
        build_simulation(load_scenario(tmp_path / "sand.toml"), "cpu")


@pytest.mark.parametrize(
    "replace, words",
    [
        ('mesh_files = ["grains/*.stl", "grains/b.obj"]', "sand.toml:14: [grains] mesh_files: 'grains/*.stl': matches no file"),
        ('mesh_files = ["none.stl"]', "sand.toml:14: [grains] mesh_files: 'none.stl': no such file"),
        ("mesh_files = []", 'sand.toml:14: [grains] mesh_files: required with shape = "mesh"'),
        ('mesh_files = "a.stl"', "sand.toml:14: [grains] mesh_files: must be a list of strings"),
    ],
)
def test_mesh_scenario_errors_name_line_and_field(tmp_path, replace, words):
    (tmp_path / "sand.toml").write_text(IRREGULAR.replace('shape = "irregular"', f'shape = "mesh"\n{replace}'))
    with pytest.raises(ScenarioError) as err:
        load_scenario(tmp_path / "sand.toml")
    assert words in str(err.value)


def test_irregular_fields_are_checked():
    with pytest.raises(ScenarioError, match=r"\[grains\] elongation: must be <= 1.0"):
        parse_scenario(IRREGULAR.replace("elongation = 0.7", "elongation = 1.5"))
    with pytest.raises(ScenarioError, match=r"\[grains\] mesh_files: given, but shape is 'irregular'"):
        parse_scenario(IRREGULAR + 'mesh_files = ["a.stl"]\n')


def test_cuts_of_irregular_grains_conserve_volume(rng):
    """Ten successive cuts of each of three irregular grains (angularity 0, 0.5, 1; D = 0.8 mm)
    through random interior points: the pieces' volumes add up to the grain's to 1e-9 relative,
    and every piece is a closed convex mesh."""
    for angularity in (0.0, 0.5, 1.0):
        grain = sand_grain_shape(np.random.default_rng(8), 0.75, 0.7, angularity).scaled_to_diameter(0.8e-3)
        pieces = [grain]
        for _ in range(10):
            pieces.sort(key=lambda s: s.volume)
            shape = pieces.pop()
            for _attempt in range(50):
                point = 0.3 * rng.uniform(-1, 1, 3) * np.ptp(shape.vertices, axis=0)  # about its centroid, the origin
                result = cut(shape, 1.0, point, random_unit_vectors(1, rng)[0], min_diameter_m=0.05e-3)
                if result is not None:
                    break
            assert result is not None
            pieces += [f.shape for f in result]
        assert abs(sum(p.volume for p in pieces) - grain.volume) / grain.volume < 1e-9
        for p in pieces:
            mesh = trimesh.Trimesh(p.vertices, p.faces, process=False)
            assert mesh.is_watertight and mesh.is_convex and mesh.volume > 0


def test_face_points_put_a_point_at_every_face_centre():
    """``[grains] face_points``: each template gets a point at the centre of each face plane,
    on that plane and inside every other (an icosphere's 80 triangles, a box's 6 faces)."""
    from warpdem.sample import grain_templates
    from warpdem.shapes import box_shape, with_face_points

    scenario = load_scenario("examples/tiny_cup.toml", ["grains.face_points=true", "grains.sphere_subdivisions=1"])
    (shape,) = grain_templates(scenario.worlds[0])
    assert len(shape.points) == 42 + 80
    extra = shape.points[42:]
    distance = extra @ shape.plane_normals.T - shape.plane_offsets
    assert np.abs(distance.max(axis=1)).max() <= 1e-12 and (np.abs(distance) <= 1e-12).sum(axis=1).tolist() == [1] * 80
    box = with_face_points(box_shape([1, 2, 3], face_points=False))
    np.testing.assert_array_equal(box_shape([1, 2, 3]).points, box.points)  # box_shape's default
    np.testing.assert_allclose(np.sort(np.abs(box.points[8:]).sum(axis=1)), [0.5, 0.5, 1.0, 1.0, 1.5, 1.5], atol=1e-12)
