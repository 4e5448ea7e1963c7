"""Plane sections of a packing as images: which grain, pore or nothing each pixel shows.

A slice is the plane through ``origin`` with unit normal ``normal``, sampled on a square grid
of pixels. In the plane, ``u`` runs along the image's columns (left to right) and ``v`` along
its rows (bottom to top; row 0 is the top row, as images are stored): ``v`` is the world's z
projected into the plane, so vertical slices stand upright, and for a horizontal plane it is
the world's y. (u, v, normal) is right-handed: the image is the plane seen from the side the
normal points to.

A pixel is classified by its centre, exactly against the polyhedra: inside a grain when behind
all of that grain's face planes (the test of the voxel image, ``voxels.pore_image``), outside
the sample when outside the container's side wall, below the bottom plate (z < 0) or above the
platen, and pore otherwise. Where two grains overlap at a contact the pixel shows one of them.

How: a grain's section is a convex polygon, so on each image row its pixels are one run of
columns, bounded by its face planes. For every grain whose bounding sphere cuts the plane and
every row that its bounding circle covers, the run's ends follow from the planes at once, so
the cost grows with the grains' rows times their planes, not with the pixels times the grains.

Labelled images (``write_slice_labels``, ``warpdem slice --labels``), one file pixel per slice
pixel, for a pore-network or image tool (PoreSpy, Avizo, Fiji): ``FILE`` holds the phase of
each pixel as uint8, ``LABEL_PORE`` 0, ``LABEL_SOLID`` 1, ``LABEL_OUTSIDE`` 255 (past the wall,
below the bottom plate, above the platen), so that each phase is one threshold (PoreSpy's pore
space is ``labels == 0``); ``FILE_grains`` (same suffix) holds uint32 grain ids, 0 where no
grain and k + 1 in grain k's pixels (k: the grain's index in the Packing, the PLY export's
``grain`` property). Row 0 is the top row, as in the PNG. The metadata (``labels_metadata``:
the codes, ``pixel_size_m``, the plane's ``origin_m``, ``normal``, ``u_axis``, ``v_axis``, the
window ``extent_m`` and the centre of pixel (0, 0), all in metres) is JSON: in a TIFF's
ImageDescription, whose resolution tags also give the pixel size (pixels per centimetre, the
finest unit TIFF has), and for ``NAME.npy`` in the sidecar ``NAME.json``.
"""
from __future__ import annotations

import io
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .export import GENERATION_PALETTE, check_file_place, generation_colours
from .geometry import Packing
from .results import atomic_output, json_text
from .types import quat_to_matrix

MAX_PIXELS = 1e8  # the largest slice made: about 30 B a pixel (labels, the pixels' centres)
PORE = -1  # labels of pixels that show no grain
OUTSIDE = -2
PORE_RGB = (60, 110, 200)  # blue epoxy, as in a thin section
OUTSIDE_RGB = (255, 255, 255)
OUTLINE_SHADE = 0.55  # grain pixels next to another label are darkened, so touching grains stay apart
MM = 1e-3
# codes of the labelled image (module docstring): a pore-network tool thresholds each phase at once
LABEL_PORE = 0
LABEL_SOLID = 1
LABEL_OUTSIDE = 255
LABEL_FORMATS = (".tif", ".tiff", ".npy")
GRAIN_IDS_SUFFIX = "_grains"  # FILE_grains.tif (or .npy) beside FILE: the grain ids


@dataclass
class SliceImage:
    """One plane section. ``grain[row, col]`` is the grain index (into the Packing), ``PORE``
    or ``OUTSIDE``; the pixel's centre is
    ``origin_m + (u_min + (col + 1/2) p) u_axis + (v_max - (row + 1/2) p) v_axis``, with
    ``(u_min, u_max, v_min, v_max) = extent_m`` the image's edges in plane coordinates (m)
    and p = ``pixel_size_m``."""

    grain: np.ndarray  # (rows, cols) int
    origin_m: np.ndarray  # (3,) where plane coordinates are (0, 0)
    normal: np.ndarray  # (3,) unit
    u_axis: np.ndarray  # (3,) unit, along the columns
    v_axis: np.ndarray  # (3,) unit, along the rows, upwards
    pixel_size_m: float
    extent_m: tuple[float, float, float, float]

    @property
    def pore(self) -> np.ndarray:
        return self.grain == PORE

    @property
    def outside(self) -> np.ndarray:
        return self.grain == OUTSIDE

    @property
    def solid(self) -> np.ndarray:
        return self.grain >= 0

    @property
    def porosity(self) -> float:
        """Areal porosity of the slice: pore pixels over sample pixels (fraction; nan when the
        slice shows no sample)."""
        sample = np.count_nonzero(self.grain != OUTSIDE)
        return float(np.count_nonzero(self.pore) / sample) if sample else float("nan")

    def generation(self, packing: Packing) -> np.ndarray:
        """(rows, cols) breakage generation of the grain in each pixel; -1 where none."""
        return np.where(self.solid, np.asarray(packing.generation)[np.maximum(self.grain, 0)], -1)

    def centres_m(self) -> np.ndarray:
        """(rows, cols, 3) world coordinates of the pixel centres (m)."""
        a, b = self._plane_coordinates()
        return self.origin_m + a[None, :, None] * self.u_axis + b[:, None, None] * self.v_axis

    def _plane_coordinates(self) -> tuple[np.ndarray, np.ndarray]:
        """Plane coordinates (m) of the column centres (left to right) and row centres (top down)."""
        rows, cols = self.grain.shape
        u_min, _, _, v_max = self.extent_m
        return u_min + (np.arange(cols) + 0.5) * self.pixel_size_m, v_max - (np.arange(rows) + 0.5) * self.pixel_size_m


def plane_axes(normal) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, n): the unit normal and the in-plane axes of the images (module docstring)."""
    n = np.asarray(normal, dtype=np.float64)
    length = np.linalg.norm(n)
    # finite first: an inf component divided to nan, and the plane was said to miss the sample
    if n.shape != (3,) or not np.isfinite(n).all() or not length > 0:
        raise ValueError(f"slice normal must be 3 finite numbers, not all zero, got {_plain(np.ravel(n))}")
    n = n / length
    up = np.array([0.0, 0.0, 1.0])
    if abs(n[2]) > 1.0 - 1e-9:  # a horizontal plane: z has no direction in it
        up = np.array([0.0, 1.0, 0.0])
    v = up - (up @ n) * n
    v /= np.linalg.norm(v)
    return np.cross(v, n), v, n


def _plain(values) -> str:
    """Numbers as "(0.1, 0, 1)" for a message (a tuple of numpy floats prints as np.float64(...))."""
    return f"({', '.join(f'{float(x):g}' for x in values)})"


def slice_image(packing: Packing, origin_m, normal, pixel_size_m: float, extent_m=None) -> SliceImage:
    """The section of ``packing`` by the plane through ``origin_m`` (3,) with normal ``normal``
    (3,, any length), in square pixels of ``pixel_size_m``.

    ``extent_m``: (u_min, u_max, v_min, v_max), the image's edges in plane coordinates about
    ``origin_m`` (m); the image grows to a whole number of pixels from (u_min, v_max). Default:
    the plane's section of the sample's bounding box (the container's plan from the bottom
    plate to the platen)."""
    if not pixel_size_m > 0:
        raise ValueError(f"pixel_size_m must be > 0, got {pixel_size_m}")
    origin = np.asarray(origin_m, dtype=np.float64)
    if origin.shape != (3,) or not np.isfinite(origin).all():
        raise ValueError(f"slice origin must be 3 finite numbers, got {_plain(np.ravel(origin) * 1e3)} mm")
    u, v, n = plane_axes(normal)
    if extent_m is None:
        extent_m = _sample_box_section(packing, origin, u, v, n)
    u_min, u_max, v_min, v_max = (float(e) for e in extent_m)
    if not (u_max > u_min and v_max > v_min):
        raise ValueError(f"slice extent must have u_max > u_min and v_max > v_min, got {_plain(extent_m)}")
    # the small allowance keeps an extent that is a whole number of pixels from gaining one
    cols = max(np.ceil((u_max - u_min) / pixel_size_m - 1e-9), 1.0)
    rows = max(np.ceil((v_max - v_min) / pixel_size_m - 1e-9), 1.0)
    if rows * cols > MAX_PIXELS:
        raise ValueError(f"a pixel of {pixel_size_m * 1e3:g} mm makes {rows:.0f} x {cols:.0f} pixels, over the"
                         f" {MAX_PIXELS:.0g} an image may hold: take a larger pixel")
    rows, cols = int(rows), int(cols)
    extent = (u_min, u_min + cols * pixel_size_m, v_max - rows * pixel_size_m, v_max)
    image = SliceImage(np.full((rows, cols), PORE, dtype=np.int32), origin, n, u, v, float(pixel_size_m), extent)
    _draw_grains(image, packing)
    centres = image.centres_m().reshape(-1, 3)
    in_sample = ((centres[:, 2] >= 0.0) & (centres[:, 2] <= packing.platen_height_m)
                 & packing.container.contains_xy(centres[:, :2], np.zeros(len(centres))))
    image.grain[~in_sample.reshape(rows, cols)] = OUTSIDE
    if image.outside.all():
        raise ValueError(f"the slice window {_plain(np.array(extent) * 1e3)} mm about {_plain(origin * 1e3)} mm shows none of the sample")
    return image


def _sample_box_section(packing: Packing, origin, u, v, n) -> tuple[float, float, float, float]:
    """Bounding rectangle, in plane coordinates, of the plane's section of the sample's box."""
    half = packing.container.half_widths_m
    lows, highs = np.array([-half[0], -half[1], 0.0]), np.array([half[0], half[1], packing.platen_height_m])
    corner_bits = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)])
    corners = np.where(corner_bits, highs, lows)
    edges = [(i, j) for i in range(8) for j in range(8) if i < j and np.count_nonzero(corner_bits[i] != corner_bits[j]) == 1]
    start, end = corners[[i for i, _ in edges]], corners[[j for _, j in edges]]
    d0, d1 = (start - origin) @ n, (end - origin) @ n
    crosses = d0 * d1 <= 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(d0 == d1, 0.0, d0 / (d0 - d1))
    points = start[crosses] + t[crosses, None] * (end - start)[crosses]
    if not len(points):
        raise ValueError(f"the slice plane through {_plain(origin * 1e3)} mm with normal {_plain(n)} misses the sample")
    a, b = (points - origin) @ u, (points - origin) @ v
    return float(a.min()), float(a.max()), float(b.min()), float(b.max())


def _draw_grains(image: SliceImage, packing: Packing) -> None:
    """Write the index of every grain into the pixels whose centres lie inside it."""
    if len(packing) == 0:
        return
    p = image.pixel_size_m
    rows, cols = image.grain.shape
    u_min, _, _, v_max = image.extent_m
    shapes = packing.shapes
    shape_index = np.asarray(packing.shape_index, dtype=np.int64)
    scale = np.asarray(packing.scale_m, dtype=np.float64)
    offset = np.asarray(packing.pos_m, dtype=np.float64) - image.origin_m  # grain centroids from the plane's origin
    bound = np.array([s.bound_radius for s in shapes])[shape_index] * scale
    height = offset @ image.normal
    cut = np.flatnonzero(np.abs(height) < bound)
    if not len(cut):
        return
    # rows whose centres the grain's bounding circle in the plane covers
    circle = np.sqrt(bound[cut] ** 2 - height[cut] ** 2)
    centre_v = offset[cut] @ image.v_axis
    first_row = np.clip(np.ceil((v_max - centre_v - circle) / p - 0.5), 0, rows)
    last_row = np.clip(np.floor((v_max - centre_v + circle) / p - 0.5), -1, rows - 1)
    row_count = np.maximum(last_row - first_row + 1, 0).astype(np.int64)
    keep = row_count > 0
    cut, first_row, row_count = cut[keep], first_row[keep].astype(np.int64), row_count[keep]
    if not len(cut):
        return

    # face planes of the cut grains in the world frame: inside is N . (x - centroid) <= scale d
    plane_start = np.cumsum([0] + [len(s.plane_offsets) for s in shapes])
    all_normals = np.concatenate([s.plane_normals for s in shapes])
    all_offsets = np.concatenate([s.plane_offsets for s in shapes])
    plane_count = (plane_start[1:] - plane_start[:-1])[shape_index[cut]]
    plane_owner = np.repeat(np.arange(len(cut)), plane_count)  # into cut
    plane_rows = _ranges(plane_start[shape_index[cut]], plane_count)
    rotation = quat_to_matrix(np.asarray(packing.orientation, dtype=np.float64)[cut])
    world_normal = np.einsum("pij,pj->pi", rotation[plane_owner], all_normals[plane_rows])
    # on the plane x = origin + a u + b v the face plane reads  along_u a + along_v b <= room
    along_u, along_v = world_normal @ image.u_axis, world_normal @ image.v_axis
    room = scale[cut][plane_owner] * all_offsets[plane_rows] + np.einsum("pi,pi->p", world_normal, offset[cut][plane_owner])

    # one entry per (grain, row, plane): the bound that plane puts on the row's a
    run_grain = np.repeat(np.arange(len(cut)), row_count)  # into cut
    run_row = _ranges(first_row, row_count)
    run_b = v_max - (run_row + 0.5) * p
    first_plane = np.cumsum(plane_count) - plane_count  # of each cut grain, into the plane arrays above
    entry_plane = _ranges(first_plane[run_grain], plane_count[run_grain])
    entry_run = np.repeat(np.arange(len(run_grain)), plane_count[run_grain])
    free = room[entry_plane] - along_v[entry_plane] * run_b[entry_run]
    slope = along_u[entry_plane]
    with np.errstate(divide="ignore", invalid="ignore"):
        bound_a = free / slope
    # a plane parallel to u bounds no a: it keeps the whole row (free >= 0) or none of it
    parallel_blocks = np.where(free >= 0.0, np.inf, -np.inf)
    upper = np.where(slope > 0.0, bound_a, np.where(slope == 0.0, parallel_blocks, np.inf))
    lower = np.where(slope < 0.0, bound_a, -np.inf)
    run_starts = np.cumsum(plane_count[run_grain]) - plane_count[run_grain]  # each run's first entry
    a_high = np.minimum.reduceat(upper, run_starts)
    a_low = np.maximum.reduceat(lower, run_starts)

    first_col = np.clip(np.ceil((a_low - u_min) / p - 0.5), 0, cols)
    last_col = np.clip(np.floor((a_high - u_min) / p - 0.5), -1, cols - 1)
    col_count = np.maximum(last_col - first_col + 1, 0).astype(np.int64)
    pixel_rows = np.repeat(run_row, col_count)
    pixel_cols = _ranges(first_col.astype(np.int64), col_count)
    image.grain[pixel_rows, pixel_cols] = np.repeat(cut[run_grain], col_count)


def _ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenation of arange(start, start + count) for each pair."""
    starts, counts = np.asarray(starts, dtype=np.int64), np.asarray(counts, dtype=np.int64)
    total = int(counts.sum())
    segment_begin = np.cumsum(counts) - counts
    return np.repeat(starts - segment_begin, counts) + np.arange(total)


def slice_rgb(image: SliceImage, packing: Packing) -> np.ndarray:
    """(rows, cols, 3) uint8 colours: grains by breakage generation (``export.generation_colours``)
    with darkened outlines, pore blue, outside the sample white."""
    label = image.grain
    rgb = np.empty(label.shape + (3,), dtype=np.uint8)
    rgb[label == PORE] = PORE_RGB
    rgb[label == OUTSIDE] = OUTSIDE_RGB
    solid = label >= 0
    rgb[solid] = generation_colours(np.asarray(packing.generation)[label[solid]])
    differs = np.zeros(label.shape, dtype=bool)
    differs[1:, :] |= label[1:, :] != label[:-1, :]
    differs[:-1, :] |= label[:-1, :] != label[1:, :]
    differs[:, 1:] |= label[:, 1:] != label[:, :-1]
    differs[:, :-1] |= label[:, :-1] != label[:, 1:]
    outline = solid & differs
    rgb[outline] = (rgb[outline] * OUTLINE_SHADE).astype(np.uint8)
    return rgb


def write_slice_png(image: SliceImage, packing: Packing, path, dpi: int = 150) -> Path:
    """Write ``image`` as a PNG (atomically): coloured by ``slice_rgb``, with a scale bar in mm,
    a legend and the plane in the title. Returns the path."""
    path = _png_path(path)
    _write_files({path: slice_png_bytes(image, packing, dpi)})
    return path


def slice_png_bytes(image: SliceImage, packing: Packing, dpi: int = 150) -> bytes:
    """The PNG figure of ``write_slice_png``, as the file's bytes: cropped to what is drawn
    (``bbox_inches="tight"``), since an equal-aspect image beside a figure legend left the
    layout's room for the axis label to the legend, and a horizontal section's label ran off
    the left edge."""
    import matplotlib.pyplot as plt

    fig = slice_figure(image, packing)
    try:
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight", pad_inches=0.05)
    finally:
        plt.close(fig)
    return buffer.getvalue()


def slice_figure(image: SliceImage, packing: Packing):
    """The matplotlib figure of a slice: coloured by ``slice_rgb`` against plane coordinates in
    mm (a vertical section against the height above the bottom plate), a framed scale bar, a
    legend of what the slice shows, the plane and the slice porosity in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    u_min, u_max, v_min, v_max = (e / MM for e in image.extent_m)
    # a vertical section (v straight up) is drawn against the height above the bottom plate,
    # as a geologist reads a core; other planes in their own coordinates about the origin
    upright = bool(np.allclose(image.v_axis, (0.0, 0.0, 1.0)))
    if upright:
        v_min, v_max = v_min + image.origin_m[2] / MM, v_max + image.origin_m[2] / MM
    width_mm, height_mm = u_max - u_min, v_max - v_min
    fig_width = 7.0
    fig, ax = plt.subplots(figsize=(fig_width, min(max(fig_width * 0.8 * height_mm / width_mm, 2.5), 12.0)),
                           constrained_layout=True)
    ax.imshow(slice_rgb(image, packing), extent=(u_min, u_max, v_min, v_max), interpolation="nearest")
    ax.set_xlabel(f"u = {_vector(image.u_axis)} (mm)")
    ax.set_ylabel("height z (mm)" if upright else f"v = {_vector(image.v_axis)} (mm)")
    bar = _scale_bar_length_mm(width_mm)
    # on a white frame: the bare bar and label lay over grains, black on dark generations
    scale = AnchoredSizeBar(ax.transData, bar, f"{bar:g} mm", "lower left", pad=0.3, borderpad=0.6, sep=3,
                            size_vertical=0.012 * height_mm, frameon=True)
    scale.patch.set(facecolor="white", edgecolor="none", alpha=0.85)
    ax.add_artist(scale)
    # generations past the palette share its last colour: one entry for them ("generation 7+"),
    # not one entry per generation in one colour
    last = len(GENERATION_PALETTE) - 1
    shown = np.unique(np.minimum(np.asarray(packing.generation)[image.grain[image.solid]], last))
    handles = [Patch(color=np.asarray(c) / 255.0, label=f"generation {g}{'+' if g == last else ''}")
               for g, c in zip(shown, generation_colours(shown))]
    # only what the slice shows: a window inside the sample has no pixel outside it
    if image.pore.any():
        handles.append(Patch(color=np.asarray(PORE_RGB) / 255.0, label="pore"))
    if image.outside.any():
        handles.append(Patch(facecolor="white", edgecolor="black", label="outside the sample"))
    # a figure legend beside the axes, which the layout makes room for: the axes' own, anchored
    # outside, ran off the bottom of a short figure
    fig.legend(handles=handles, loc="outside right upper", fontsize=8, frameon=False)
    origin_mm = image.origin_m / MM
    stress = f", {packing.stress_MPa:.3g} MPa" if np.isfinite(packing.stress_MPa) else ""
    ax.set_title(f"plane through {_vector(origin_mm, 3)} mm, normal {_vector(image.normal)}\n"
                 f"slice porosity {100 * image.porosity:.1f} %, pixel {image.pixel_size_m / MM:.3g} mm{stress}",
                 fontsize=9)
    return fig


def save_slice_png(packing: Packing, path, origin_mm, normal, pixel_mm: float, extent_mm=None, labels_path=None,
                   source: dict | None = None) -> SliceImage:
    """The CLI's entry: ``slice_image`` in mm (``origin_mm`` (3,), ``pixel_mm``, ``extent_mm``
    (u_min, u_max, v_min, v_max) or None for the whole sample) written by ``write_slice_png``
    to ``path`` and, with ``labels_path``, as the labelled images of ``write_slice_labels``
    (``source``: what the packing was read from, kept in their metadata). Every file is checked
    before the slice is computed, and all are renamed into place together once all are made;
    returns the slice."""
    path = _png_path(path)
    if labels_path is not None:
        label_paths(labels_path)
    extent_m = None if extent_mm is None else tuple(float(e) * MM for e in extent_mm)
    image = slice_image(packing, np.asarray(origin_mm, dtype=np.float64) * MM, normal, float(pixel_mm) * MM, extent_m)
    files = {path: slice_png_bytes(image, packing)}
    if labels_path is not None:
        files.update(slice_label_files(image, packing, labels_path, source))
    _write_files(files)
    return image


def label_codes(image: SliceImage) -> np.ndarray:
    """(rows, cols) uint8 phase of each pixel: ``LABEL_PORE``, ``LABEL_SOLID`` or ``LABEL_OUTSIDE``."""
    codes = np.full(image.grain.shape, LABEL_PORE, dtype=np.uint8)
    codes[image.solid] = LABEL_SOLID
    codes[image.outside] = LABEL_OUTSIDE
    return codes


def grain_ids(image: SliceImage) -> np.ndarray:
    """(rows, cols) uint32 grain id of each pixel: the grain's index in the Packing + 1, 0 where
    no grain shows (image tools take 0 for the background of a label image)."""
    return np.where(image.solid, image.grain + 1, 0).astype(np.uint32)


def label_paths(path) -> dict[str, Path]:
    """The files ``write_slice_labels`` writes for ``path``: ``labels``, ``grain_ids`` and, for
    .npy, ``metadata`` (the JSON sidecar). ``ValueError`` for another suffix or a place where
    a file cannot be written (``check_file_place``)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in LABEL_FORMATS:
        raise ValueError(f"{path}: a labelled slice is written as {', '.join(LABEL_FORMATS)}; give the path one of those suffixes")
    paths = {"labels": path, "grain_ids": path.with_name(f"{path.stem}{GRAIN_IDS_SUFFIX}{path.suffix}")}
    if suffix == ".npy":
        paths["metadata"] = path.with_suffix(".json")
    for place in paths.values():
        check_file_place(place)
    return paths


def labels_metadata(image: SliceImage, packing: Packing, files: dict[str, Path], source: dict | None = None) -> dict:
    """What a labelled image's pixels mean and where they are (metres; module docstring), as a
    JSON-able dict. ``source``: what the packing was read from (snapshot, step, world, levels)."""
    u_min, _, _, v_max = image.extent_m
    half = 0.5 * image.pixel_size_m
    first_centre_m = image.origin_m + (u_min + half) * image.u_axis + (v_max - half) * image.v_axis
    return {
        "warpdem": "slice labels",
        "codes": {str(LABEL_PORE): "pore", str(LABEL_SOLID): "solid (a grain)",
                  str(LABEL_OUTSIDE): "outside the sample (past the wall, below the bottom plate or above the platen)"},
        "grain_ids": {"file": files["grain_ids"].name,
                      "codes": "0: no grain (pore or outside); k + 1: grain k of the packing (the PLY export's grain property)"},
        "rows": image.grain.shape[0],
        "cols": image.grain.shape[1],
        "pixel_size_m": image.pixel_size_m,
        "origin_m": image.origin_m,
        "normal": image.normal,
        "u_axis": image.u_axis,
        "v_axis": image.v_axis,
        "extent_m": list(image.extent_m),
        "first_pixel_centre_m": first_centre_m,
        "pixel_centre_m": "origin_m + (extent_m[0] + (col + 1/2) pixel_size_m) u_axis + (extent_m[3] - (row + 1/2) pixel_size_m)"
                          " v_axis; row 0 is the top row, u along the columns, v up the rows",
        "slice_porosity": image.porosity,
        "stress_MPa": packing.stress_MPa,
        "source": source,
    }


def write_slice_labels(image: SliceImage, packing: Packing, path, source: dict | None = None) -> list[Path]:
    """Write ``image`` as labelled images (module docstring) at ``path`` (.tif, .tiff or .npy),
    one file pixel per slice pixel, atomically and all together; returns the files written."""
    files = slice_label_files(image, packing, path, source)
    _write_files(files)
    return list(files)


def slice_label_files(image: SliceImage, packing: Packing, path, source: dict | None = None) -> dict[Path, bytes]:
    """The files of ``write_slice_labels``, path -> bytes, made in memory."""
    paths = label_paths(path)
    metadata = labels_metadata(image, packing, paths, source)
    arrays = {paths["labels"]: label_codes(image), paths["grain_ids"]: grain_ids(image)}
    if "metadata" in paths:  # .npy: the arrays as they are, the metadata beside them
        files = {place: _npy_bytes(array) for place, array in arrays.items()}
        files[paths["metadata"]] = json_text(metadata).encode("utf-8")
        return files
    description = json_text(metadata)
    return {place: _tiff_bytes(array, image.pixel_size_m, description) for place, array in arrays.items()}


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def _tiff_bytes(array: np.ndarray, pixel_size_m: float, description: str) -> bytes:
    """A greyscale TIFF of ``array``, uncompressed (every reader takes it), with the pixel size in
    its resolution tags (pixels per cm) and ``description`` as its ImageDescription."""
    import tifffile

    pixels_per_cm = 1e-2 / pixel_size_m
    buffer = io.BytesIO()
    # metadata=None: tifffile's own JSON would take the description's place
    tifffile.imwrite(buffer, array, photometric="minisblack", resolution=(pixels_per_cm, pixels_per_cm),
                     resolutionunit="CENTIMETER", description=description, metadata=None, software="warpdem")
    return buffer.getvalue()


def _write_files(files: dict[Path, bytes]) -> None:
    """Write every file under a temporary name beside it, then rename them all into place: a
    failure while any is written leaves none of them new (old ones as they were)."""
    with ExitStack() as stack:
        for path, data in files.items():
            stack.enter_context(atomic_output(path)).write_bytes(data)


def _png_path(path) -> Path:
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"{path}: a slice image is written as PNG; give the path a .png suffix")
    check_file_place(path)  # before the slice is computed
    return path


def _vector(values, digits: int = 2) -> str:
    return "(" + ", ".join(f"{x + 0.0:.{digits}g}" for x in np.round(values, 6)) + ")"


def _scale_bar_length_mm(width_mm: float) -> float:
    """A round length (1, 2 or 5 times a power of ten) of about a fifth of the image's width."""
    target = 0.2 * width_mm
    power = 10.0 ** np.floor(np.log10(target))
    return float(max(m for m in (1.0, 2.0, 5.0) if m * power <= target) * power)
