"""STL/PLY export and plane slices of small hand-made packings, and the snapshot of a recorded
level (--level) on one tiny-cup run."""
import os

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

import warpdem.results
from warpdem.export import export_container, export_packing, generation_colours
from warpdem.geometry import Packing
from warpdem.shapes import box_shape, sphere_shape
from warpdem.slices import LABEL_OUTSIDE, LABEL_PORE, LABEL_SOLID, OUTSIDE, PORE, save_slice_png, slice_image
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

    monkeypatch.setattr(warpdem.cli, "_packing", lambda source, world, level_MPa=None: (three_grains, {}))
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


def test_a_slice_figure_shows_what_is_there_and_keeps_its_labels_in_the_png(three_grains):
    """The legend lists only what the slice shows: a window inside the sample has no "outside
    the sample" entry (it had one always); the scale bar is framed (it lay bare over grains);
    and the PNG holds every label: it is cropped to what is drawn (a horizontal section's axis
    label had run off the figure's left edge, the layout's room given to the legend)."""
    import io

    import matplotlib.image
    import matplotlib.pyplot as plt
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    from warpdem.slices import slice_figure, slice_png_bytes

    def entries(fig):
        return [t.get_text() for t in fig.legends[0].get_texts()]

    whole = slice_image(three_grains, (0, 0, 0.5 * MM), (0, 0, 1), 20e-6)
    inside = slice_image(three_grains, (0, 0, 0.5 * MM), (0, 0, 1), 20e-6, (-1.2 * MM, 1.2 * MM, -1.2 * MM, 1.2 * MM))
    assert whole.outside.any() and not inside.outside.any()
    fig = slice_figure(whole, three_grains)
    assert entries(fig)[-2:] == ["pore", "outside the sample"]
    (bar,) = [a for a in fig.axes[0].artists if isinstance(a, AnchoredSizeBar)]
    assert bar.patch.get_visible() and bar.patch.get_facecolor()[:3] == (1.0, 1.0, 1.0)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    drawn = fig.get_tightbbox(renderer).padded(0.05)  # inches, as savefig crops
    label = fig.axes[0].yaxis.label.get_window_extent(renderer).transformed(fig.dpi_scale_trans.inverted())
    assert drawn.x0 <= label.x0 and label.x1 <= drawn.x1
    png = matplotlib.image.imread(io.BytesIO(slice_png_bytes(whole, three_grains, dpi=100)))
    assert png.shape[1] == pytest.approx(100 * drawn.width, abs=2) and png.shape[0] == pytest.approx(100 * drawn.height, abs=2)
    plt.close(fig)
    fig = slice_figure(inside, three_grains)
    assert "outside the sample" not in entries(fig) and "pore" in entries(fig)
    plt.close(fig)


def test_a_slice_that_shows_none_of_the_sample_or_has_no_finite_origin_is_refused(three_grains, tmp_path):
    """A window beside the sample wrote an all-white PNG ("slice porosity nan %"); an origin of
    inf printed numpy's matmul warning and then "misses the sample"; a file where the PNG's
    folder would be was found only after the slice was made."""
    with pytest.raises(ValueError, match="shows none of the sample"):
        save_slice_png(three_grains, tmp_path / "beside.png", (0.0, 0.0, 1.0), (0.0, 0.0, 1.0), 0.05, (100.0, 101.0, 100.0, 101.0))
    with pytest.raises(ValueError, match="slice origin must be 3 finite numbers"):
        save_slice_png(three_grains, tmp_path / "inf.png", (0.0, 0.0, np.inf), (0.0, 0.0, 1.0), 0.05)
    # found by a review: a normal of inf printed numpy's divide warning, then "with normal (nan, 0, 0) misses the sample"
    for normal in ((np.inf, 0.0, 0.0), (0.0, 0.0, 0.0)):
        with pytest.raises(ValueError, match=r"slice normal must be 3 finite numbers, not all zero, got \((inf|0), 0, 0\)$"):
            save_slice_png(three_grains, tmp_path / "inf.png", (0.0, 0.0, 1.0), normal, 0.05)
    (tmp_path / "afile").write_text("")
    with pytest.raises(ValueError, match="afile is not a directory"):
        save_slice_png(three_grains, tmp_path / "afile" / "s.png", (0.0, 0.0, 1.0), (0.0, 0.0, 1.0), 0.05)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def _read_labels(path):
    """The phase codes, grain ids and metadata of a labelled slice (.tif or .npy), and the
    TIFF's pixel size from its resolution tags (m; None for .npy)."""
    import json

    import tifffile

    grains_path = path.with_name(f"{path.stem}_grains{path.suffix}")
    if path.suffix == ".npy":
        return np.load(path), np.load(grains_path), json.loads(path.with_suffix(".json").read_text()), None
    with tifffile.TiffFile(path) as tif:
        page = tif.pages[0]
        numerator, denominator = page.tags["XResolution"].value
        assert page.tags["ResolutionUnit"].value == tifffile.RESUNIT.CENTIMETER
        codes, metadata = page.asarray(), json.loads(page.description)
    return codes, tifffile.imread(grains_path), metadata, 1e-2 * denominator / numerator


@pytest.mark.parametrize("suffix", [".tif", ".npy"])
def test_labels_hold_the_slices_pixels_by_code_with_the_pixel_size_and_plane(three_grains, tmp_path, suffix):
    """An oblique slice at 0.02 mm pixels through the three grains, pore and the outside: the labels are
    SliceImage's labels mapped to 0 pore, 1 solid, 255 outside (uint8), the grain ids grain + 1
    where solid and 0 elsewhere (uint32), both of the slice's pixel grid; the metadata's pixel
    size is the --pixel-mm in metres (a TIFF's resolution tags too), its plane the slice's, and
    its first pixel centre the one SliceImage.centres_m gives."""
    path = tmp_path / f"labels{suffix}"
    image = save_slice_png(three_grains, tmp_path / "slice.png", (0, 0, 0.7), (0, 0.3, 1), 0.02, labels_path=path,
                           source={"snapshot": "snap.h5", "step": 7})
    codes, grain_ids, metadata, tiff_pixel_m = _read_labels(path)
    expected = np.select([image.grain == PORE, image.grain == OUTSIDE], [LABEL_PORE, LABEL_OUTSIDE], LABEL_SOLID)
    assert codes.dtype == np.uint8 and grain_ids.dtype == np.uint32
    assert codes.shape == grain_ids.shape == image.grain.shape
    np.testing.assert_array_equal(codes, expected)
    assert set(np.unique(codes)) == {LABEL_PORE, LABEL_SOLID, LABEL_OUTSIDE}
    np.testing.assert_array_equal(grain_ids, np.where(image.grain >= 0, image.grain + 1, 0))
    assert set(np.unique(grain_ids)) == {0, 1, 2, 3}
    assert metadata["pixel_size_m"] == pytest.approx(0.02e-3, rel=1e-12)
    if tiff_pixel_m is not None:
        assert tiff_pixel_m == pytest.approx(0.02e-3, rel=1e-6)
    assert (metadata["rows"], metadata["cols"]) == image.grain.shape
    for key in ("origin_m", "normal", "u_axis", "v_axis"):
        np.testing.assert_allclose(metadata[key], getattr(image, key), rtol=0, atol=1e-15)
    np.testing.assert_allclose(metadata["extent_m"], image.extent_m, rtol=0, atol=1e-15)
    np.testing.assert_allclose(metadata["first_pixel_centre_m"], image.centres_m()[0, 0], rtol=0, atol=1e-15)
    assert metadata["codes"] == {"0": "pore", "1": "solid (a grain)",
                                 "255": "outside the sample (past the wall, below the bottom plate or above the platen)"}
    assert metadata["source"] == {"snapshot": "snap.h5", "step": 7}
    written = ["labels.json", "labels.npy", "labels_grains.npy"] if suffix == ".npy" else ["labels.tif", "labels_grains.tif"]
    assert sorted(os.listdir(tmp_path)) == sorted(written + ["slice.png"])


def test_slice_labels_from_the_command_line(three_grains, tmp_path, monkeypatch, capsys):
    """``warpdem slice SNAP s.png --labels FILE.tiff --pixel-mm 0.05``: the labels of the grid
    of 0.05 mm pixels, the snapshot that was read in their metadata; the command names them."""
    import warpdem.cli

    monkeypatch.setattr(warpdem.cli, "_packing", lambda source, world, level_MPa=None: (three_grains, {"snapshot": source}))
    path = tmp_path / "out" / "section.tiff"
    assert warpdem.cli.main(["slice", "snap.h5", str(tmp_path / "s.png"), "--normal", "0", "0", "1", "--pixel-mm", "0.05",
                             "--labels", str(path)]) == 0
    codes, _, metadata, tiff_pixel_m = _read_labels(path)
    image = slice_image(three_grains, (0, 0, 1 * MM), (0, 0, 1), 0.05 * MM)
    assert codes.shape == image.grain.shape == (80, 80)
    assert metadata["pixel_size_m"] == pytest.approx(0.05e-3, rel=1e-12) and tiff_pixel_m == pytest.approx(0.05e-3, rel=1e-6)
    assert metadata["source"] == {"snapshot": "snap.h5"}
    assert f"{path}, {tmp_path / 'out' / 'section_grains.tiff'}: slice porosity" in capsys.readouterr().out


def test_a_failed_labels_write_leaves_no_file(three_grains, tmp_path, monkeypatch, capsys):
    """A labels path of another suffix, or under a file: refused before
    the snapshot is read and the slice computed; a slice that fails (a window beside the
    sample) or a rename that fails (the disk) leaves none of the PNG, the labels and the grain
    ids, and no temporary file."""
    import warpdem.cli
    import warpdem.slices

    read = []
    monkeypatch.setattr(warpdem.cli, "_packing", lambda source, world, level_MPa=None: read.append(source) or (three_grains, {}))
    (tmp_path / "afile").write_text("")
    png = str(tmp_path / "s.png")
    for labels, words in (("l.png", "l.png: a labelled slice is written as .tif, .tiff, .npy"),
                          ("afile/l.tif", f"{tmp_path / 'afile'} is not a directory")):
        assert warpdem.cli.main(["slice", "snap.h5", png, "--labels", str(tmp_path / labels)]) == 2
        assert words in capsys.readouterr().err
    assert read == []

    with pytest.raises(ValueError, match="shows none of the sample"):
        save_slice_png(three_grains, png, (0, 0, 1.0), (0, 0, 1), 0.05, (100.0, 101.0, 100.0, 101.0), labels_path=tmp_path / "l.npy")

    def disk_full(*args):
        raise OSError("disk full")

    monkeypatch.setattr(warpdem.results.os, "replace", disk_full)
    for suffix in (".tif", ".npy"):
        with pytest.raises(OSError, match="disk full"):
            save_slice_png(three_grains, png, (0, 0, 1.0), (0, 0, 1), 0.05, labels_path=tmp_path / f"l{suffix}")
    assert sorted(os.listdir(tmp_path)) == ["afile"]

# ---- --level: the snapshot of a recorded level, on a real run ----------------------------------
@pytest.fixture(scope="module")
def tiny_cup_run(tmp_path_factory):
    """The tiny cup run once with snapshots: 7 levels from 0.1 to 3 MPa, of which 1.5 and 2 MPa
    (and 2.5 and 3) are recorded at one check each, so two levels share a snapshot."""
    import warpdem
    from warpdem.scenario import load_scenario

    out = tmp_path_factory.mktemp("tiny_cup")
    result = warpdem.run_scenario(load_scenario("examples/tiny_cup.toml"), device="cpu", out_dir=out)
    return out, result


def test_level_picks_the_snapshot_written_where_the_world_recorded_it(tiny_cup_run, capsys):
    """For every row of curves: the packing ``--level`` picks is of the snapshot whose step is
    the row's step (its grains that snapshot's), at the row's measured stress; export says
    which snapshot it read."""
    from warpdem.cli import _packing, main
    from warpdem.snapshot import list_snapshots, read_snapshot, snapshot_step

    out, result = tiny_cup_run
    curves = result.curves
    assert len(np.unique(curves["step"])) < len(curves["step"])  # a snapshot of two levels is among them
    by_step = {snapshot_step(p): p for p in list_snapshots(out)}
    for level, step, stress in zip(curves["level_MPa"], curves["step"], curves["stress_MPa"]):
        packing, provenance = _packing(str(out), "0", float(level))
        assert provenance["step"] == step and provenance["snapshot"] == str(by_step[step])
        assert level in provenance["levels_MPa"]
        assert packing.stress_MPa == pytest.approx(stress, rel=1e-12)
        np.testing.assert_array_equal(packing.pos_m, read_snapshot(by_step[step]).packing(0).pos_m)
    # by the world's name too, and through the command
    _packing(str(out), "tiny_cup", 1.0)
    capsys.readouterr()
    level_2 = curves["level_MPa"] == 2.0
    assert main(["export", str(out), str(out / "at_2.ply"), "--level", "2"]) == 0
    printed = capsys.readouterr().out
    step = int(curves["step"][level_2][0])
    assert f"snapshot {by_step[step]} (step {step}): world 'tiny_cup' at levels 1.5, 2 MPa" in printed
    assert f"at {curves['stress_MPa'][level_2][0]:.3g} MPa" in printed
    # a snapshot file of that level is taken as it is
    packing, provenance = _packing(str(by_step[step]), "0", 1.5)
    assert provenance["step"] == step


def test_level_errors_name_the_option_and_what_there_is(tiny_cup_run, tmp_path, capsys):
    """A level never recorded lists the levels the world has; a level whose snapshot was deleted
    names it and lists the levels that have one (none where the run wrote no snapshots, as with
    [run] snapshots = false); a snapshot file of another level says which it is of and where the
    level is. Each one line, exit 2, nothing written."""
    import shutil

    from warpdem.cli import main
    from warpdem.snapshot import list_snapshots, snapshot_step

    out, result = tiny_cup_run
    curves = result.curves
    run = tmp_path / "run"
    shutil.copytree(out, run)
    step_1 = int(curves["step"][curves["level_MPa"] == 1.0][0])
    first = list_snapshots(run)[0]
    (run / "snapshots" / f"step_{step_1:010d}.h5").unlink()

    def error(argv):
        assert main(argv) == 2
        text = capsys.readouterr().err
        assert text.count("\n") == 1, text
        return text

    png = str(tmp_path / "s.png")
    assert ("--level 7: world 'tiny_cup' never recorded it"
            f" ({run / 'curves.csv'}: levels 0.1, 0.5, 1, 1.5, 2, 2.5, 3 MPa)") in error(["slice", str(run), png, "--level", "7"])
    assert (f"--level 1: world 'tiny_cup' recorded it at step {step_1}, but {run}/snapshots/step_{step_1:010d}.h5 is missing;"
            f" {run} has snapshots of world 'tiny_cup' at levels 0.1, 0.5, 1.5, 2, 2.5, 3 MPa") \
        in error(["export", str(run), str(tmp_path / "p.ply"), "--level", "1"])
    text = error(["export", str(first), str(tmp_path / "p.ply"), "--level", "3"])
    assert f"--level 3: {first} (step {snapshot_step(first)}) is not the snapshot of that level: it is of level 0.1 MPa;" in text
    step_3 = int(curves["step"][curves["level_MPa"] == 3.0][0])
    last = run / "snapshots" / f"step_{step_3:010d}.h5"
    assert f"it is of levels 2.5, 3 MPa; it was recorded at step {step_1}" in error(["slice", str(last), png, "--level", "1"])
    shutil.rmtree(run / "snapshots")
    assert f"{run} has no snapshots (a run writes them with [run] snapshots = true)" \
        in error(["export", str(run), str(tmp_path / "p.ply"), "--level", "0.5"])
    assert "--level: must be a finite stress >= 0 in MPa, got nan" in error(["export", str(out), str(tmp_path / "p.ply"), "--level", "nan"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_level_without_curves_csv_reads_the_last_snapshots_rows(tiny_cup_run, tmp_path):
    """A run still going (or interrupted) has no curves.csv yet: the levels are its last
    snapshot's rows, and the level's snapshot is found the same."""
    import shutil

    from warpdem.cli import _packing

    out, result = tiny_cup_run
    run = tmp_path / "run"
    shutil.copytree(out / "snapshots", run / "snapshots")
    row = int(np.flatnonzero(result.curves["level_MPa"] == 0.5)[0])
    packing, provenance = _packing(str(run), "0", 0.5)
    assert provenance["step"] == result.curves["step"][row]
    assert packing.stress_MPa == pytest.approx(result.curves["stress_MPa"][row], rel=1e-12)
    with pytest.raises(ValueError, match=r"--level 4: world 'tiny_cup' never recorded it \(.*step_\d+\.h5: levels 0\.1, .*, 3 MPa\)"):
        _packing(str(run), "0", 4.0)


def test_the_python_api_writes_the_same_labels_as_the_command(three_grains, tmp_path):
    """README's ``write_slice_labels(image, packing, path)`` on a slice_image in metres writes
    the files the command writes for the same plane."""
    from warpdem.slices import write_slice_labels

    save_slice_png(three_grains, tmp_path / "cli.png", (0, 0, 0.7), (0, 0.3, 1), 0.02, labels_path=tmp_path / "cli.npy")
    image = slice_image(three_grains, np.array([0, 0, 0.7]) * MM, (0, 0.3, 1), 0.02 * MM)
    written = write_slice_labels(image, three_grains, tmp_path / "api.npy")
    assert sorted(p.name for p in written) == ["api.json", "api.npy", "api_grains.npy"]
    for ours, theirs in zip(_read_labels(tmp_path / "api.npy")[:2], _read_labels(tmp_path / "cli.npy")[:2]):
        np.testing.assert_array_equal(ours, theirs)
