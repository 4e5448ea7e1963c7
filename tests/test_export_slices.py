"""STL/PLY export and plane slices of small hand-made packings (no simulation)."""
import os

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

import warpdem.results
from warpdem.export import export_container, export_packing, generation_colours
from warpdem.geometry import Packing
from warpdem.shapes import box_shape, sphere_shape
from warpdem.slices import OUTSIDE, PORE, save_slice_png, slice_image
from warpdem.types import Container

MM = 1e-3
CUP = Container("cylinder", height_m=4 * MM, diameter_m=4 * MM)


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _about_z(angle_rad):
    """Quaternion (x, y, z, w) of a turn about z."""
    return np.array([0.0, 0.0, np.sin(angle_rad / 2), np.cos(angle_rad / 2)])


def _packing(shapes, shape_index, scale_m, pos_m, orientation, generation, container=CUP, platen_m=2 * MM):
    n = len(shape_index)
    return Packing(shapes=shapes, shape_index=np.asarray(shape_index), scale_m=np.asarray(scale_m, dtype=float),
                   pos_m=np.asarray(pos_m, dtype=float), orientation=np.asarray(orientation, dtype=float),
                   generation=np.asarray(generation), uid=np.arange(n), original=np.arange(n),
                   container=container, platen_height_m=platen_m)


@pytest.fixture
def three_grains():
    """A cube, a turned brick and a turned icosphere, of generations 0, 1 and 3."""
    q = _unit([0.3, -0.2, 0.5, 0.8])
    return _packing([box_shape([1.0, 1.0, 1.0]), box_shape([1.0, 0.5, 0.25]), sphere_shape(1)], [0, 1, 2],
                    [0.8 * MM, 1 * MM, 0.7 * MM], [[-1 * MM, 0, 0.5 * MM], [0.8 * MM, 0.6 * MM, 0.5 * MM], [0.5 * MM, -0.8 * MM, 1 * MM]],
                    [[0, 0, 0, 1.0], q, _unit([0.1, 0.7, -0.3, 0.6])], [0, 1, 3])


def _grain_volumes(packing):
    return np.array([packing.shapes[s].volume for s in packing.shape_index]) * packing.scale_m**3


def test_stl_and_ply_read_back_with_the_grains_volume_faces_and_labels(three_grains, tmp_path):
    """Both formats read back by trimesh: total volume the sum of the grains' (in the file's
    unit, mm^3 by default, m^3 with unit='m') within 1e-6, one triangle per grain face; the
    PLY's vertex colours are the grains' generation colours and its face properties the
    grain index and generation of every face."""
    volume_mm3 = _grain_volumes(three_grains).sum() / MM**3
    faces = sum(len(three_grains.shapes[s].faces) for s in three_grains.shape_index)
    for suffix in (".stl", ".ply"):
        mesh = trimesh.load(export_packing(three_grains, tmp_path / f"grains{suffix}"), process=False)
        assert len(mesh.faces) == faces
        assert abs(mesh.volume / volume_mm3 - 1.0) < 1e-6, (suffix, mesh.volume, volume_mm3)
    in_m = trimesh.load(export_packing(three_grains, tmp_path / "grains_m.stl", unit="m"), process=False)
    assert abs(in_m.volume / (volume_mm3 * MM**3) - 1.0) < 1e-6
    assert (tmp_path / "grains.stl").read_bytes().startswith(b"warpdem packing")

    ply = trimesh.load(tmp_path / "grains.ply", process=False)
    vertex_grain = np.repeat([0, 1, 2], [len(three_grains.shapes[s].vertices) for s in three_grains.shape_index])
    np.testing.assert_array_equal(ply.visual.vertex_colors[:, :3], generation_colours(three_grains.generation[vertex_grain]))
    face_data = ply.metadata["_ply_raw"]["face"]["data"]
    np.testing.assert_array_equal(face_data["grain"], three_grains.face_grain())
    np.testing.assert_array_equal(face_data["generation"], three_grains.generation[three_grains.face_grain()])


def test_container_file_is_the_closed_sample_boundary(three_grains, tmp_path):
    """The sample boundary: a closed cylinder (a 128-sided prism) from z = 0 to the platen,
    volume pi R^2 H within the prism's 0.05 % shortfall; a box one is exact."""
    mesh = trimesh.load(export_container(three_grains, tmp_path / "cup.stl"))  # merges STL's separate corners
    assert mesh.is_watertight
    assert abs(mesh.volume / (np.pi * 2.0**2 * 2.0) - 1.0) < 5e-4
    np.testing.assert_allclose(mesh.bounds[:, 2], [0.0, 2.0], atol=1e-6)
    three_grains.container = Container("box", height_m=4 * MM, size_x_m=3 * MM, size_y_m=2 * MM)
    box = trimesh.load(export_container(three_grains, tmp_path / "box.ply"), process=False)
    assert abs(box.volume / (3.0 * 2.0 * 2.0) - 1.0) < 1e-6


def test_unknown_suffix_is_refused_by_name_and_writes_nothing(three_grains, tmp_path):
    with pytest.raises(ValueError, match=r"grains\.obj.*\.stl, \.ply"):
        export_packing(three_grains, tmp_path / "grains.obj")
    with pytest.raises(ValueError, match="unit"):
        export_packing(three_grains, tmp_path / "grains.stl", unit="inch")
    assert list(tmp_path.iterdir()) == []


def test_export_checks_both_files_before_writing_either(three_grains, tmp_path, monkeypatch, capsys):
    """``warpdem export SNAP grains.stl --container ...`` with a container path of the wrong
    suffix, under a file, or that is a directory: an error naming it, and grains.stl is not
    written either."""
    import warpdem.cli

    monkeypatch.setattr(warpdem.cli, "_packing", lambda source, world: three_grains)
    (tmp_path / "afile").write_text("")
    (tmp_path / "folder.stl").mkdir()
    for container, words in (("c.xyz", "c.xyz: unknown mesh format '.xyz'"), ("afile/c.stl", f"{tmp_path / 'afile'} is not a directory"),
                             ("folder.stl", "folder.stl: is a directory")):
        assert warpdem.cli.main(["export", "snap.h5", str(tmp_path / "grains.stl"), "--container", str(tmp_path / container)]) == 2
        assert words in capsys.readouterr().err
        assert not (tmp_path / "grains.stl").exists()
    assert warpdem.cli.main(["export", "snap.h5", str(tmp_path / "new" / "grains.stl"), "--container", str(tmp_path / "c.ply")]) == 0
    assert (tmp_path / "new" / "grains.stl").is_file() and (tmp_path / "c.ply").is_file()


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(three_grains, tmp_path, monkeypatch):
    path = export_packing(three_grains, tmp_path / "grains.ply")
    before = path.read_bytes()

    def fail(*args):
        raise OSError("disk full")

    monkeypatch.setattr(warpdem.results.os, "replace", fail)
    three_grains.generation = np.array([2, 2, 2])
    with pytest.raises(OSError, match="disk full"):
        export_packing(three_grains, path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["grains.ply"]


def test_a_directory_that_cannot_be_written_is_named_not_the_temporary_file(three_grains, tmp_path, monkeypatch):
    """Where the temporary file cannot be made (a read-only directory), the error names the
    file asked for, and a run directory's check names the directory (both had named a random
    temporary name)."""
    from warpdem.api import prepare_run_dir

    def refused(*args, dir=None, **kwargs):
        raise PermissionError(13, "Permission denied", os.path.join(dir, ".grains.ply.2f6c77jv.tmp"))

    monkeypatch.setattr(warpdem.results.tempfile, "mkstemp", refused)
    with pytest.raises(PermissionError, match=f"Permission denied: '{tmp_path / 'grains.ply'}'"):
        export_packing(three_grains, tmp_path / "grains.ply")
    monkeypatch.setattr(warpdem.api.tempfile, "TemporaryFile", refused)
    with pytest.raises(PermissionError, match=f"a run cannot write into this directory: '{tmp_path / 'run'}'"):
        prepare_run_dir(tmp_path / "run")


def test_horizontal_slice_through_a_turned_cube_has_its_cross_section():
    """A 1 mm cube turned 30 degrees about z, cut through its centre by a horizontal plane at
    10 um pixels: grain area 1 mm^2 within perimeter x pixel; its pixels' centroid at the
    cube's centre within a pixel; the rest of the disc is pore."""
    pixel = 10e-6
    centre = np.array([0.3 * MM, -0.2 * MM, 1 * MM])
    packing = _packing([box_shape([1.0, 1.0, 1.0])], [0], [1 * MM], [centre], [_about_z(np.radians(30))], [0])
    image = slice_image(packing, centre, (0, 0, 1), pixel)
    grain = image.grain == 0
    assert abs(grain.sum() * pixel**2 - MM**2) <= 4 * MM * pixel, grain.sum() * pixel**2
    np.testing.assert_allclose(image.centres_m()[grain].mean(axis=0), centre, atol=pixel)
    # default extent: the container's square about the axis, from the origin's plane coordinates
    np.testing.assert_allclose(image.extent_m[1] - image.extent_m[0], 4 * MM, atol=pixel)
    disc = np.hypot(*np.moveaxis(image.centres_m()[..., :2], -1, 0)) <= 2 * MM
    assert np.array_equal(image.grain != OUTSIDE, disc)
    assert abs(image.porosity - (1.0 - MM**2 / (np.pi * 4 * MM**2))) < 0.01


def test_oblique_slice_through_an_icosphere_is_its_plane_section():
    """A 1280-face icosphere of 1 mm equivalent diameter, turned, cut by a plane of normal
    (1, 2, 2)/3 at 0.25 mm from its centre, 10 um pixels: grain area equal to the exact
    polygon of the section (the convex hull of trimesh's plane-mesh intersection) within
    perimeter x pixel, and to the circle pi (R^2 - h^2) within that plus the polyhedron's
    spread between its in- and circumradius."""
    pixel, h, radius = 10e-6, 0.25 * MM, 0.5 * MM
    ball = sphere_shape(3)
    centre = np.array([0.2 * MM, -0.1 * MM, 1 * MM])
    packing = _packing([ball], [0], [1 * MM], [centre], [_unit([0.1, 0.7, -0.3, 0.6])], [1])
    normal = _unit([1.0, 2.0, 2.0])
    image = slice_image(packing, centre + h * normal, normal, pixel)
    area = np.count_nonzero(image.grain == 0) * pixel**2
    points = trimesh.intersections.mesh_plane(packing.meshes()[0], normal, centre + h * normal).reshape(-1, 3) - image.origin_m
    polygon = ConvexHull(np.column_stack([points @ image.u_axis, points @ image.v_axis])).volume
    perimeter = 2 * np.pi * np.sqrt(radius**2 - h**2)
    assert abs(area - polygon) <= perimeter * pixel, (area, polygon)
    r_out, r_in = ball.bound_radius * MM, ball.plane_offsets.min() * MM
    circle = np.pi * (radius**2 - h**2)
    assert abs(area - circle) <= perimeter * pixel + np.pi * (r_out**2 - r_in**2), (area, circle)
    assert np.all(image.generation(packing)[image.grain == 0] == 1)


def test_vertical_slice_marks_outside_above_the_platen_below_the_plate_and_past_the_wall():
    """Normal (1, 0, 0) through the axis, the image wider and taller than the sample: every
    pixel centre above the platen (z > 2 mm), below the bottom plate or past the wall
    (|y| > 2 mm) is outside, every other one is pore or grain; the one grain the plane cuts
    shows, the one beside it does not; the image's axes are u = y and v = z."""
    shapes = [sphere_shape(1)]
    packing = _packing(shapes, [0, 0], [0.8 * MM, 0.8 * MM], [[0, 0.5 * MM, 1.9 * MM], [1.2 * MM, 0, 0.5 * MM]],
                       [[0, 0, 0, 1.0]] * 2, [0, 0])
    image = slice_image(packing, (0, 0, 0), (1, 0, 0), 20e-6, extent_m=(-3 * MM, 3 * MM, -1 * MM, 3 * MM))
    np.testing.assert_allclose(image.u_axis, [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(image.v_axis, [0, 0, 1], atol=1e-12)
    centres = image.centres_m()
    y, z = centres[..., 1], centres[..., 2]
    outside = (z > 2 * MM) | (z < 0) | (np.abs(y) > 2 * MM)
    assert np.array_equal(image.outside, outside)
    assert set(np.unique(image.grain[~outside])) == {PORE, 0}
    # the cut grain's top (z up to 2.3 mm) is above the platen: that part is outside, not grain
    assert np.any(image.outside & (np.hypot(y - 0.5 * MM, z - 1.9 * MM) < 0.3 * MM))


def test_a_slice_too_large_to_hold_is_refused_before_it_is_made(three_grains):
    with pytest.raises(ValueError, match=r"a pixel of 1e-06 mm makes \d+ x \d+ pixels, over the 1e\+08"):
        slice_image(three_grains, (0, 0, 0), (0, 1, 0), 1e-9)


def test_slice_png_is_written_and_a_wrong_suffix_is_refused(three_grains, tmp_path):
    """``save_slice_png`` (mm arguments) writes a PNG and nothing else; an oblique slice works
    the same; a .jpg path is refused before anything is computed."""
    image = save_slice_png(three_grains, tmp_path / "vertical.png", (0, 0, 0), (0, 1, 0), 0.02)
    save_slice_png(three_grains, tmp_path / "oblique.png", (0, 0, 1.0), (1, 1, 0.5), 0.02)
    assert sorted(os.listdir(tmp_path)) == ["oblique.png", "vertical.png"]
    for name in ("vertical.png", "oblique.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert image.pixel_size_m == pytest.approx(20e-6)
    assert np.any(image.solid) and np.any(image.pore)
    with pytest.raises(ValueError, match=r"slice\.jpg"):
        save_slice_png(three_grains, tmp_path / "slice.jpg", (0, 0, 0), (0, 1, 0), 0.02)


def test_a_vertical_slice_is_drawn_against_the_height_above_the_plate(three_grains, tmp_path, monkeypatch):
    """A vertical section's axis is z from the bottom plate (it had been v about the plane's
    origin, -1.5 to 1.5 mm for a sample from 0 to 3 mm); an oblique one keeps its own axes."""
    import matplotlib.pyplot as plt

    drawn = []
    monkeypatch.setattr(plt, "close", lambda fig: drawn.append(fig))
    image = save_slice_png(three_grains, tmp_path / "vertical.png", (0, 0, 1.0), (0, 1, 0), 0.02)
    ax = drawn[-1].axes[0]
    assert ax.get_ylabel() == "height z (mm)"
    bottom, top = image.extent_m[2] / 1e-3 + 1.0, image.extent_m[3] / 1e-3 + 1.0
    assert ax.get_ylim() == pytest.approx((bottom, top)) and bottom <= 0.0 < top
    save_slice_png(three_grains, tmp_path / "oblique.png", (0, 0, 1.0), (1, 1, 0.5), 0.02)
    assert drawn[-1].axes[0].get_ylabel().startswith("v = ")
    # a plane that misses the sample is told in plain numbers, not np.float64(...)
    with pytest.raises(ValueError, match=r"plane through \(10, 10, 10\) mm with normal \(0, 0, 1\) misses the sample$"):
        slice_image(three_grains, (0.01, 0.01, 0.01), np.array([0.0, 0.0, 2.0]), 2e-5)


def test_a_slice_that_shows_none_of_the_sample_or_has_no_finite_origin_is_refused(three_grains, tmp_path):
    """A window beside the sample wrote an all-white PNG ("slice porosity nan %"); an origin of
    inf printed numpy's matmul warning and then "misses the sample"; a file where the PNG's
    folder would be was found only after the slice was made."""
    with pytest.raises(ValueError, match="shows none of the sample"):
        save_slice_png(three_grains, tmp_path / "beside.png", (0.0, 0.0, 1.0), (0.0, 0.0, 1.0), 0.05, (100.0, 101.0, 100.0, 101.0))
    with pytest.raises(ValueError, match="slice origin must be 3 finite numbers"):
        save_slice_png(three_grains, tmp_path / "inf.png", (0.0, 0.0, np.inf), (0.0, 0.0, 1.0), 0.05)
    (tmp_path / "afile").write_text("")
    with pytest.raises(ValueError, match="afile is not a directory"):
        save_slice_png(three_grains, tmp_path / "afile" / "s.png", (0.0, 0.0, 1.0), (0.0, 0.0, 1.0), 0.05)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]
