"""A run seen in the rerun viewer: live while it runs, or from ``DIR/run.rrd`` afterwards.

``RerunLog`` is fed by the loading loop:

- ``record(sim, world, values)`` at every recorded stress level of a world (``on_record`` calls
  it from the ``on_record(compaction)`` hook of ``run_compaction``): the grains as one
  mesh (``world/<name>/grains``, coloured by breakage generation), the container walls
  (``world/<name>/container``, line strips) and the platen (``world/<name>/platen``, its
  outline moved to its height), and the recorded curve values as scalars
  (``series/<quantity>/<name>``);
- ``check(sim, states)`` after every check, the ``progress`` signature of ``run_compaction``:
  stress, kinetic energy, and while loading porosity and particle count, plus the platen; no
  meshes, which would be too heavy at that rate.

The scene is in metres (z up; world k is drawn shifted along x so that worlds sit side by side),
stresses in MPa. Timelines: ``record`` (index of the world's recorded level), ``stress_kPa``
(the recorded stress, so a plot on it is a compression curve), ``sim_time`` (the world's
simulated time) and ``step``; per-check rows carry only the last two. Series are grouped by
quantity so that one plot compares the worlds.

The file is written to ``run.rrd.partial`` and renamed to ``run.rrd`` by ``close()``, which
also writes rerun's footer: ``run.rrd`` is always complete. A process killed before ``close``
leaves the ``.partial`` file, which the viewer still opens (without random access). A run into
a directory that holds an earlier run records under a hidden temporary name until it replaces
that run (``take_name()``), so that one which fails before leaves the earlier ``.partial``
file too; killed before, it leaves its recording under that name (``view`` finds it).
"""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
import uuid
import warnings
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .compaction import CURVE_COLUMNS, DEPOSIT, LOAD
from .export import GENERATION_PALETTE
from .geometry import Packing, grain_mesh, packing_of
from .results import FILE_MODE, PARTIAL_SUFFIX, RRD_NAME, TEMPORARY_SUFFIX, sweep_note, temporary_files
from .types import Container

RERUN_MODES = ("off", "file", "live")

# Breakage generation -> RGB, the palette of the exported meshes and slices, so that pictures
# compare; the last class holds every generation from 3 on.
# the export's and the slices' colours, so that the pictures of one packing agree generation by generation
GENERATION_COLOURS = GENERATION_PALETTE
GENERATION_LABELS = ("unbroken", "1 cut") + tuple(f"{k} cuts" for k in range(2, len(GENERATION_PALETTE) - 1)) + (
    f"{len(GENERATION_PALETTE) - 1}+ cuts",)
CONTAINER_COLOUR = (150, 150, 160)
PLATEN_COLOUR = (40, 120, 220)
OUTLINE_SEGMENTS = 64  # of a cylinder's circles
CYLINDER_RULINGS = 8  # vertical lines drawn on a cylinder's side wall
WORLD_SPACING = 1.5  # distance between drawn worlds, in container widths

# Curve columns drawn at each recorded level, and what the checks add in between.
RECORD_SERIES = ("stress_MPa", "porosity_percent", "void_ratio", "axial_strain", "particle_count",
                 "broken_percent", "relative_breakage")
SERIES = RECORD_SERIES + ("kinetic_energy_J",)
PLATEN_HEIGHT = "platen_height"  # per-check rows that move the platen rather than plot a series
CHECK_SEND_INTERVAL_S = 1.0  # wall time between sends of the per-check rows


def generation_class(generation: np.ndarray) -> np.ndarray:
    """Index into GENERATION_COLOURS / GENERATION_LABELS (the palette's last generation and more share its colour)."""
    return np.minimum(generation, len(GENERATION_COLOURS) - 1).astype(np.uint16)


def plan_outline(container: Container, height_m: float) -> np.ndarray:
    """(K, 3) closed outline of the container's plan at ``height_m`` (m): its circle or rectangle."""
    if container.kind == "cylinder":
        angle = np.linspace(0.0, 2.0 * np.pi, OUTLINE_SEGMENTS + 1)
        r = 0.5 * container.diameter_m
        return np.stack([r * np.cos(angle), r * np.sin(angle), np.full_like(angle, height_m)], axis=1)
    hx, hy = 0.5 * container.size_x_m, 0.5 * container.size_y_m
    return np.array([[-hx, -hy, height_m], [hx, -hy, height_m], [hx, hy, height_m], [-hx, hy, height_m], [-hx, -hy, height_m]])


def container_strips(container: Container) -> list[np.ndarray]:
    """Line strips (m) of the walls from the bottom plate (z = 0) to the container's height:
    bottom and top outlines and vertical lines on the side walls (the box's corners)."""
    bottom, top = plan_outline(container, 0.0), plan_outline(container, container.height_m)
    corners = bottom[:-1] if container.kind == "box" else bottom[:-1 : OUTLINE_SEGMENTS // CYLINDER_RULINGS]
    rulings = [np.array([p, p + (0.0, 0.0, container.height_m)]) for p in corners]
    return [bottom, top, *rulings]


def container_width_m(container: Container) -> float:
    return container.diameter_m if container.kind == "cylinder" else max(container.size_x_m, container.size_y_m)


class RerunLog:
    """A rerun recording of one run (its own RecordingStream, so runs and tests don't share
    state): to ``rrd_path`` (complete once ``close()`` returns), to a spawned live viewer, or both.

    ``world_names``: the scenario's worlds, in simulation order; ``temporary_name``: write
    under a temporary name (``results.temporary_files`` of ``run.rrd.partial``) until
    ``take_name()``. Use as a context manager or call ``close()`` in a ``finally``.
    """

    def __init__(self, world_names: list[str], rrd_path=None, spawn: bool = False, run_name: str = "warpdem",
                 temporary_name: bool = False):
        if rrd_path is None and not spawn:
            raise ValueError("RerunLog needs an .rrd path, spawn=True, or both")
        self.world_names = list(world_names)
        self._world_paths = [rr.escape_entity_path_part(name) for name in self.world_names]
        self.rrd_path = None if rrd_path is None else Path(rrd_path)
        self._partial = None if rrd_path is None else self.rrd_path.with_name(self.rrd_path.name + PARTIAL_SUFFIX)
        self._records = [0] * len(self.world_names)
        self.rows_logged = 0  # of compaction.tables.curves, by on_record
        self._placed = [False] * len(self.world_names)
        self._mesh_layout: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(self.world_names)
        # per-check rows wait here and go out as columns: one rr.log per value would cost
        # about 0.1 ms each, a large share of a short check on a GPU
        self._check_rows: dict[tuple[int, str], tuple[list, list, list]] = {}
        self._last_send = time.monotonic()
        # chunks of a second rather than rerun's 0.2 s: a run logs a few rows per check for hours,
        # and the file's footer holds an entry per chunk
        self.rec = rr.RecordingStream("warpdem", recording_id=uuid.uuid4(), batcher_config=rr.ChunkBatcherConfig(flush_tick=1.0))
        sinks = []
        if spawn:
            check_display()
            port = _free_port()
            rr.spawn(port=port, connect=False, recording=self.rec)  # without recording=, no global stream: ignored
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
        self._writing = self._partial  # the file the sink writes: moved, never reopened
        if self._partial is not None:
            self._partial.parent.mkdir(parents=True, exist_ok=True)
            if temporary_name:
                fd, name = tempfile.mkstemp(prefix=f".{self._partial.name}.", suffix=TEMPORARY_SUFFIX, dir=self._partial.parent)
                os.close(fd)
                os.chmod(name, FILE_MODE)  # mkstemp makes it private to its owner
                self._writing = Path(name)
            sinks.append(rr.FileSink(str(self._writing)))
        self.rec.set_sinks(*sinks, default_blueprint=self._blueprint())
        self.rec.send_recording_name(run_name)
        self._log_static()
        self.closed = False

    # ---- feeding ----------------------------------------------------------------------------
    def record(self, sim, world: int, values: dict) -> None:
        """One recorded stress level of ``world``: ``values`` holds the curve columns
        (``compaction.CURVE_COLUMNS``; at least stress_MPa, time_s and step)."""
        self._set_record_time(world, values)
        packing = packing_of(sim, world, values["stress_MPa"])
        self._place_world(world, packing.container, sim.model.containers)
        self._log_grains(world, packing)
        self.rec.log(self._platen_path(world), rr.Transform3D(translation=(0.0, 0.0, packing.platen_height_m)))
        for quantity in RECORD_SERIES:
            if quantity in values:
                self.rec.log(self._series_path(quantity, world), rr.Scalars(float(values[quantity])))

    def start_after(self, rows: list[tuple], snapshot_dir=None) -> None:
        """A resumed run's log: the ``compaction.tables.curves`` rows it starts with are logged
        again (the series and the platen from the rows; the grains where ``snapshot_dir``, the
        resumed snapshot's folder, holds that level's snapshot), so that the new run.rrd holds
        the whole run, and its levels go on each world's ``record`` timeline after them."""
        from .snapshot import read_snapshot, snapshot_step

        snapshots = {snapshot_step(f): f for f in Path(snapshot_dir).glob("step_*.h5")} if snapshot_dir else {}
        read: dict[int, object] = {}  # step -> its snapshot, read once for every world of that check

        def snapshot_at(step: int):
            if step not in read:
                snap = read_snapshot(snapshots[step]) if step in snapshots else None
                # a folder of another run's snapshots (a copy resumed elsewhere) shows no grains here
                read[step] = snap if snap is not None and list(snap.world_names) == self.world_names else None
            return read[step]

        for row in rows:
            values = dict(zip(CURVE_COLUMNS, row))
            world = int(values["world"])
            self._set_record_time(world, values)
            snap = snapshot_at(int(values["step"]))
            c = None if snap is None else snap.curves
            # this run's row is in it: the snapshot is of this run, not one of another with that step
            if c is not None and np.any((c["world"] == world) & (c["step"] == values["step"]) & (c["stress_MPa"] == values["stress_MPa"])):
                packing = snap.packing(world)
                self._place_world(world, packing.container, [snap.scenario_container(w) for w in range(len(self.world_names))])
                self._log_grains(world, packing)
            self.rec.log(self._platen_path(world), rr.Transform3D(translation=(0.0, 0.0, float(values["platen_height_mm"]) * 1e-3)))
            for quantity in RECORD_SERIES:
                if quantity in values:
                    self.rec.log(self._series_path(quantity, world), rr.Scalars(float(values[quantity])))
        self.rows_logged = len(rows)

    def _set_record_time(self, world: int, values: dict) -> None:
        self.rec.reset_time()
        self.rec.set_time("record", sequence=self._records[world])
        self.rec.set_time("stress_kPa", sequence=int(round(values["stress_MPa"] * 1e3)))
        self.rec.set_time("sim_time", duration=float(values["time_s"]))
        self.rec.set_time("step", sequence=int(values["step"]))
        self._records[world] += 1

    def on_record(self, compaction) -> None:
        """The ``on_record(compaction)`` hook of ``run_compaction``: ``record`` every level
        recorded since the last call (``compaction.tables.curves`` rows past ``rows_logged``;
        a resumed run's start: ``start_after``)."""
        rows = compaction.tables.curves
        for row in rows[self.rows_logged :]:
            values = dict(zip(CURVE_COLUMNS, row))
            self.record(compaction.sim, int(values["world"]), values)
        self.rows_logged = len(rows)

    def check(self, sim, states) -> None:
        """After a check (``progress(sim, states)`` of ``run_compaction``): the platen and the
        series of every world depositing or loading, on the sim_time and step timelines; sent
        at most once a second of wall time, and by ``close()``."""
        rep = sim.last_report
        g = sim.model.grain_rows
        n_worlds = len(self.world_names)
        solid_volume = np.bincount(g.world, weights=g.volume, minlength=n_worlds)
        counts = np.bincount(g.world, minlength=n_worlds)
        step = int(sim.data.step)
        for w, st in enumerate(states):
            if st.phase not in (DEPOSIT, LOAD):
                continue
            container = sim.model.containers[w]
            self._place_world(w, container, sim.model.containers)
            values = {PLATEN_HEIGHT: rep.platen_height_m[w], "stress_MPa": rep.stress_Pa[w] / 1e6,
                      "kinetic_energy_J": rep.kinetic_energy_J[w]}
            if st.phase == LOAD:  # while depositing the platen is far above the grains
                values["porosity_percent"] = (1.0 - solid_volume[w] / (container.bottom_area_m2 * rep.platen_height_m[w])) * 100.0
                values["particle_count"] = counts[w]
            for quantity, value in values.items():
                times, steps, column = self._check_rows.setdefault((w, quantity), ([], [], []))
                times.append(float(rep.time_s[w]))
                steps.append(step)
                column.append(float(value))
        if time.monotonic() - self._last_send >= CHECK_SEND_INTERVAL_S:
            self._send_checks()

    def take_name(self) -> None:
        """Move the recording from its temporary name to ``run.rrd.partial`` (replacing an
        earlier run's); the sink goes on writing the same file."""
        if self._writing is not None and self._writing != self._partial:
            os.replace(self._writing, self._partial)
            self._writing = self._partial

    def close(self, discard: bool = False) -> None:
        """Send what is pending, end the stream (writes the footer) and move the file to
        ``rrd_path``; ``discard``: remove it instead."""
        if self.closed:
            return
        self.closed = True
        self._send_checks()
        try:
            self.rec.flush()
        except RuntimeError as exc:
            # a live viewer that was closed (or never came up) fails the flush of its sink;
            # disconnect() below still completes the file
            warnings.warn(f"rerun: {exc}", RuntimeWarning, stacklevel=2)
        self.rec.disconnect()
        if self._writing is not None:
            if discard:
                self._writing.unlink(missing_ok=True)
            else:
                os.replace(self._writing, self.rrd_path)

    def __enter__(self) -> RerunLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- what is drawn ----------------------------------------------------------------------
    def _series_path(self, quantity: str, world: int) -> str:
        return f"series/{quantity}/{self._world_paths[world]}"

    def _platen_path(self, world: int) -> str:
        return f"world/{self._world_paths[world]}/platen"

    def _blueprint(self) -> rrb.Blueprint:
        plots = [rrb.TimeSeriesView(origin=f"series/{q}", name=q) for q in SERIES]
        return rrb.Blueprint(rrb.Horizontal(rrb.Spatial3DView(origin="world", name="grains (m)"), rrb.Grid(*plots),
                                            column_shares=[3, 2]))

    def _log_static(self) -> None:
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log("world", rr.AnnotationContext([
            rr.AnnotationInfo(id=k, label=label, color=tuple(int(c) for c in GENERATION_COLOURS[k]))
            for k, label in enumerate(GENERATION_LABELS)]), static=True)
        for w, name in enumerate(self.world_names):
            for quantity in SERIES:
                self.rec.log(self._series_path(quantity, w), rr.SeriesLines(names=name), static=True)

    def _place_world(self, world: int, container: Container, containers=None) -> None:
        """Once per world (static): its place in the scene, the walls, and the platen's outline,
        which its transform then moves to the platen's height."""
        if self._placed[world]:
            return
        self._placed[world] = True
        path = f"world/{self._world_paths[world]}"
        # one pitch for all worlds (the widest container's): a wider world must not overlap its neighbours
        pitch = WORLD_SPACING * max(container_width_m(c) for c in (containers or [container]))
        self.rec.log(path, rr.Transform3D(translation=(world * pitch, 0.0, 0.0)),
                     static=True)
        self.rec.log(f"{path}/container", rr.LineStrips3D(container_strips(container), colors=CONTAINER_COLOUR), static=True)
        self.rec.log(self._platen_path(world), rr.LineStrips3D([plan_outline(container, 0.0)], colors=PLATEN_COLOUR), static=True)

    def _send_checks(self) -> None:
        for (w, quantity), (times, steps, values) in self._check_rows.items():
            indexes = [rr.TimeColumn("sim_time", duration=times), rr.TimeColumn("step", sequence=steps)]
            if quantity == PLATEN_HEIGHT:
                lift = np.zeros((len(values), 3))
                lift[:, 2] = values
                self.rec.send_columns(self._platen_path(w), indexes=indexes, columns=rr.Transform3D.columns(translation=lift))
            else:
                self.rec.send_columns(self._series_path(quantity, w), indexes=indexes, columns=rr.Scalars.columns(scalars=values))
        self._check_rows.clear()
        self._last_send = time.monotonic()

    def _log_grains(self, world: int, packing: Packing) -> None:
        """The grains' mesh; triangles, colours and classes only when the grain set changed since
        the last record (breakage), since the viewer keeps the latest of each."""
        mesh = grain_mesh(packing)
        path = f"world/{self._world_paths[world]}/grains"
        layout = self._mesh_layout[world]
        normals = _vertex_normals(mesh)  # Mesh3D without normals is drawn unlit: touching grains merge
        if layout is not None and np.array_equal(layout[0], packing.shape_index) and np.array_equal(layout[1], packing.generation):
            self.rec.log(path, rr.Mesh3D.from_fields(vertex_positions=mesh.vertices_m.astype(np.float32), vertex_normals=normals))
            return
        self._mesh_layout[world] = (packing.shape_index.copy(), packing.generation.copy())
        vertex_class = generation_class(packing.generation)[mesh.vertex_grain]
        self.rec.log(path, rr.Mesh3D(vertex_positions=mesh.vertices_m.astype(np.float32),
                                     triangle_indices=mesh.triangles.astype(np.uint32), vertex_normals=normals,
                                     vertex_colors=GENERATION_COLOURS[vertex_class], class_ids=vertex_class))


def _vertex_normals(mesh) -> np.ndarray:
    """(V, 3) float32 unit normals, area-weighted over each vertex's faces (grains share no vertices)."""
    v, t = mesh.vertices_m, mesh.triangles
    face = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, t[:, k], face)
    return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)).astype(np.float32)


def open_run_log(mode: str, run_dir, world_names: list[str], run_name: str = "warpdem",
                 temporary_name: bool = False) -> RerunLog | None:
    """The log a run's ``[run] rerun`` asks for: 'file' writes DIR/run.rrd, 'live' spawns a
    viewer as well. Like snapshots, only runs with an output directory log: None for 'off' or
    without ``run_dir`` (batch and study runs), so their workers never spawn viewers."""
    if mode not in RERUN_MODES:
        raise ValueError(f"rerun must be one of {', '.join(RERUN_MODES)}, not {mode!r}")
    if mode == "off" or run_dir is None:
        return None
    return RerunLog(world_names, Path(run_dir) / RRD_NAME, spawn=mode == "live", run_name=run_name,
                     temporary_name=temporary_name)


def view_run(run_dir, web: bool = False) -> int:
    """Open DIR/run.rrd in the rerun viewer (``web``: serve the web viewer, for a machine with
    no display); returns the viewer's exit status."""
    run_dir = Path(run_dir)
    path = run_dir / RRD_NAME
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such run directory")
    if not path.is_file():
        partial = path.with_name(path.name + PARTIAL_SUFFIX)
        left = [partial] if partial.is_file() else temporary_files(partial)[-1:]  # killed before its first output
        found = (f" There is {left[0].name}, left by an interrupted run: open it with 'rerun {left[0]}'." if left else "")
        raise FileNotFoundError(
            f"{path}: no rerun recording in {run_dir}.{found} Record one by running the scenario with"
            f" [run] rerun = \"file\" (or \"live\"), e.g. warpdem run SCENARIO --out {run_dir} --set 'run.rerun=\"file\"'."
            f"{sweep_note(run_dir)}")
    if not web and not _has_display():
        raise LiveViewError(f"the viewer needs a display (DISPLAY / WAYLAND_DISPLAY is not set): 'warpdem view {run_dir} --web'"
                            " serves it to a browser instead")
    command = [sys.executable, "-m", "rerun", str(path)] + (["--web-viewer"] if web else [])
    return subprocess.run(command).returncode


class LiveViewError(ValueError):
    """The live viewer cannot run here; the message says why and what to do instead."""


def _has_display() -> bool:
    """False on a Linux machine without X or Wayland, where a native viewer exits at once."""
    return not sys.platform.startswith("linux") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_display() -> None:
    """A live viewer needs a display; say so (LiveViewError) before spawning one that would
    exit at once, and before a run into a directory removes the earlier run there."""
    if not _has_display():
        raise LiveViewError("rerun = 'live' needs a display (DISPLAY / WAYLAND_DISPLAY is not set): record with"
                           " rerun = 'file' and open DIR/run.rrd with 'warpdem view DIR' where there is one")


def _free_port() -> int:
    """A TCP port free now, for this run's viewer (the default 9876 may be another run's)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
