"""HDF5 snapshots of a run, their reader, and resuming a run from one.

A run with an output directory writes ``DIR/snapshots/step_NNNNNNNNNN.h5`` at the end of
every check in which a world recorded a stress level (``[run] snapshots``), and where its wall
time limit stops it. Each file is
written under a temporary name and renamed into place, so an interrupted run leaves every
earlier snapshot whole and readable.

Layout (SI units throughout; datasets are numpy arrays, each with HDF5's Fletcher-32 checksum
where it has data: any HDF5 reader refuses a damaged one; ``attribute_sha256`` holds the
SHA-256 of every attribute, which the reader checks):

- attributes: ``format``, ``software`` (JSON of versions), ``created_utc``, ``device``,
  ``step``, ``scenario`` (JSON: every field of every world, as the run used them),
  ``scenario_path``, ``overrides``;
- ``worlds/``: ``names`` (attribute), ``time_s``, ``platen_height_m``, ``stress_MPa`` (the
  mean vertical stress over the last check; a world frozen where it reached its target, its
  last recorded row's);
- ``shapes/``: the shape templates, ragged: ``vertices`` (sum V, 3) with ``vertex_start``,
  ``faces`` with ``face_start`` (indices within the shape), ``plane_normals``,
  ``plane_offsets`` with ``plane_start``, ``points`` with ``point_start``, ``volume``,
  ``inertia`` (shape units);
- ``grains/``: one row per grain: ``world``, ``shape``, ``scale_m``, ``mass_kg``,
  ``inertia_kg_m2``, ``bound_radius_m``, ``equiv_radius_m``, ``volume_m3``, ``mass_scale``
  and ``moment_scale`` (partial density scaling's factors on the inertial mass and on the
  inertial moments, 1 where none), lineage (``uid``,
  ``original``, ``parent``, ``generation``) and state (``pos_m``, ``orientation`` (x, y, z, w),
  ``vel_m_s``, ``omega_rad_s``, ``max_force_N``);
- ``contacts/``: grain-grain contacts of the last step, one row per (grain, partner):
  ``grain``, ``partner``, ``force_N`` (on the grain), ``point_m``;
- ``curves/``, ``psd/``, ``generations/``, ``pores/``: what the run recorded so far;
- ``resume/``: the rest of the state that makes a resumed run step on exactly as the
  uninterrupted one (device arrays, wall and platen tables, time steps, the breaker's random
  state and damage, each world's progress).

``read_snapshot(path)`` returns a ``Snapshot``; ``load_compaction(path)`` rebuilds the run as it
stood; ``resume_run(path, out_dir)`` continues the run (bit for bit on the device that wrote it).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import warp as wp

from warpdem.kernels.tables import Material

from .breakage import BreakageEvent, CutChoice
from .compaction import (CURVE_COLUMNS, FAILED, GENERATION_COLUMNS, PORE_COLUMNS, PSD_COLUMNS, REACHED_TARGET, Compaction,
                         CompactionResult, WorldProgress, breaker_of, level_key, levels_of_rows, raise_for_failed, record_levels)
from .geometry import Packing
from .results import atomic_write_bytes, resolved_scenario, software_versions, world_index
from .scenario import SCHEMA, WORLD_SECTIONS, Scenario, WorldConfig
from .scene import grain_table, material_struct, shape_rows, shape_table
from .shapes import Shape
from .simulation import IntervalReport, Simulation
from .types import GRAIN_ROW_FIELDS, GrainRows, MaterialParams

PENDING_FIELDS = tuple(f.name for f in dataclasses.fields(CutChoice))  # the breaker's pending cuts, saved field by field

FORMAT = 2  # 2: curves have a level_MPa column
READABLE_FORMATS = (1, 2)  # a format-1 snapshot reads (its levels rebuilt from its scenario) but does not resume
SNAPSHOT_DIR = "snapshots"
ATTRIBUTE_CHECKSUM = "attribute_sha256"  # dataset of the attributes' digest (_attribute_digest)
# Data arrays that carry state from one step to the next, besides the contact tables: the
# force and report sums are rebuilt every step, but the report means are taken over a check.
_DATA_ARRAYS = GRAIN_ROW_FIELDS + ("wall_force", "wall_force_last", "world_kinetic", "kinetic_last", "platen_force_sum",
                                   "bottom_force_sum", "sample_count", "time", "overflow")
_CONTACT_ARRAYS = ("partner", "shear", "roll", "count")
_TABLE_COLUMNS = {"curves": CURVE_COLUMNS, "psd": PSD_COLUMNS, "generations": GENERATION_COLUMNS, "pores": PORE_COLUMNS}


class SnapshotError(ValueError):
    pass


class SnapshotWriter:
    """``on_record`` hook of ``run_compaction``: a snapshot into ``out_dir/snapshots`` each time."""

    def __init__(self, out_dir, device: str):
        self.out_dir = Path(out_dir)
        self.device = device
        self.written: list[Path] = []

    def __call__(self, compaction: Compaction) -> None:
        path = snapshot_path(self.out_dir, compaction.sim.data.step)
        write_snapshot(path, compaction, self.device)
        self.written.append(path)


def list_snapshots(run_dir) -> list[Path]:
    """The snapshots of a run directory, oldest first."""
    return sorted((Path(run_dir) / SNAPSHOT_DIR).glob("step_*.h5"))


def snapshot_step(path) -> int:
    """The step of a snapshot, from its file name (``SnapshotWriter``'s step_N.h5)."""
    return int(Path(path).stem.removeprefix("step_"))


def run_dir_of(snapshot) -> Path | None:
    """The run directory a snapshot file is in (DIR of DIR/snapshots/step_N.h5), resolved;
    None for a snapshot outside one."""
    snapshot = Path(snapshot).resolve()
    return snapshot.parent.parent if snapshot.parent.name == SNAPSHOT_DIR else None


def remove_snapshots_after(run_dir, step: int) -> None:
    """Remove a run directory's snapshots of steps after ``step``, the step a run into it starts
    from: they are of an earlier run there (all of them for a new run, which starts at step 0)
    or of the timeline a resume from an earlier snapshot replaces."""
    for path in list_snapshots(run_dir):
        if snapshot_step(path) > step:
            path.unlink()


# ---- writing -------------------------------------------------------------------------------
def write_snapshot(path, compaction: Compaction, device: str) -> Path:
    """Write the state of a run between checks to ``path`` (HDF5), atomically. The file is made
    in memory (HDF5's core driver) and written out by Python: where the disk refuses a write
    (full, or over a size limit), HDF5 writing to it itself crashed the process inside h5py,
    with no error to report; now it is an OSError naming the file, the last snapshot kept."""
    path = Path(path)
    with h5py.File(path.name, "w", driver="core", backing_store=False) as f:
        _write(f, compaction, device)
        f.flush()
        image = f.id.get_file_image()
    atomic_write_bytes(path, image)
    return path


def _world_stresses_MPa(c: Compaction) -> np.ndarray:
    """The stress each world's grains stand at: the last check's mean, or, for a world frozen
    where it reached its target, the stress of its last recorded row (the state of that row:
    the check's reading of the frozen walls is not its, 3.39 against its 3.00 MPa). A world
    stopped or failed between levels was frozen at a check after its last row: its own."""
    stress = c.sim.last_report.stress_Pa / 1e6
    column = CURVE_COLUMNS.index("world"), CURVE_COLUMNS.index("stress_MPa")
    last = {int(row[column[0]]): float(row[column[1]]) for row in c.tables.curves}  # rows in order: the last one stays
    finished = [st.status == REACHED_TARGET for st in c.states]
    return np.array([last.get(w, s) if done else s for w, (s, done) in enumerate(zip(stress, finished))])


def _write(f: h5py.File, c: Compaction, device: str) -> None:
    sim, scenario = c.sim, c.scenario
    m, d = sim.model, sim.data
    n = m.n_grains
    g = m.grain_rows
    f.attrs["format"] = FORMAT
    f.attrs["software"] = json.dumps(software_versions())
    f.attrs["created_utc"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    f.attrs["device"] = device
    f.attrs["step"] = d.step
    f.attrs["scenario"] = json.dumps(_scenario_json(scenario))
    f.attrs["scenario_path"] = str(scenario.path)
    f.attrs["overrides"] = json.dumps(list(scenario.overrides))

    worlds = f.create_group("worlds")
    worlds.attrs["names"] = json.dumps([w.name for w in scenario.worlds])
    _put(worlds, "time_s", d.time.numpy())
    _put(worlds, "platen_height_m", sim.platen_height())
    _put(worlds, "stress_MPa", _world_stresses_MPa(c))

    shapes = f.create_group("shapes")
    for name, start in (("vertices", "vertex_start"), ("faces", "face_start"), ("plane_normals", "plane_start"),
                        ("points", "point_start")):
        parts = [getattr(s, name) for s in m.shapes]
        _put(shapes, name, np.concatenate(parts))
        _put(shapes, start, np.cumsum([0] + [len(p) for p in parts]))
    _put(shapes, "plane_offsets", np.concatenate([s.plane_offsets for s in m.shapes]))
    _put(shapes, "volume", np.array([s.volume for s in m.shapes]))
    _put(shapes, "inertia", np.array([s.inertia for s in m.shapes]))

    grains = f.create_group("grains")
    for key, values in (("world", g.world), ("shape", g.shape), ("scale_m", g.scale), ("mass_kg", g.mass),
                        ("inertia_kg_m2", g.inertia), ("bound_radius_m", g.bound_radius), ("equiv_radius_m", g.equiv_radius),
                        ("volume_m3", g.volume), ("mass_scale", g.mass_scale), ("moment_scale", g.moment_scale),
                        ("uid", g.uid), ("original", g.original), ("parent", g.parent),
                        ("generation", g.generation), ("pos_m", sim.positions()), ("orientation", sim.orientations()),
                        ("vel_m_s", sim.velocities()), ("omega_rad_s", sim.angular_velocities()),
                        ("max_force_N", d.max_force.numpy()[:n])):
        _put(grains, key, values)

    contacts = f.create_group("contacts")
    for key, values in sim.contacts().items():
        _put(contacts, key, values)

    result = c.result()
    for table, columns in _TABLE_COLUMNS.items():
        values = getattr(result, table)
        if values is None:
            continue
        group = f.create_group(table)
        for col in columns:
            _put(group, col, values[col])

    _write_resume(f.create_group("resume"), c)
    # last: over every attribute written above, which Fletcher-32 (datasets only) does not cover
    _put(f, ATTRIBUTE_CHECKSUM, np.frombuffer(_attribute_digest(f), dtype=np.uint8))


def _write_resume(r: h5py.Group, c: Compaction) -> None:
    sim = c.sim
    m, d = sim.model, sim.data
    r.attrs["n_grains"] = m.n_grains
    r.attrs["capacity"] = m.capacity
    r.attrs["max_bound_radius_m"] = m.max_bound_radius  # kept above the largest grain's after cuts
    r.attrs["materials"] = json.dumps([dataclasses.asdict(x) for x in m.materials])
    r.attrs["dt_safety"] = sim.dt_safety
    data = r.create_group("data")
    for name in _DATA_ARRAYS:
        _put(data, name, getattr(d, name).numpy())
    for k, table in enumerate(d.contacts):
        group = r.create_group(f"contacts_{k}")
        for name in _CONTACT_ARRAYS:
            _put(group, name, getattr(table, name).numpy())
    for label, table in (("world_table", m.world_table), ("wall_table", m.wall_table), ("platen_table", m.platen_table)):
        group = r.create_group(label)
        for name in table._cls.vars:
            if name != "material":  # a struct array, rebuilt from the materials
                _put(group, name, getattr(table, name).numpy())
    _put(r, "dt", sim.dt)
    _put(r, "frozen", sim._frozen)
    report = r.create_group("last_report")
    for field in dataclasses.fields(IntervalReport):
        _put(report, field.name, getattr(sim.last_report, field.name))

    r.attrs["progress"] = json.dumps([dataclasses.asdict(dataclasses.replace(s, deposit=None)) for s in c.states])
    r.attrs["host_seconds"] = json.dumps(c.host_seconds)
    _put(r, "solid_volume", c.solid_volume)
    _put(r, "original_counts", c.original_counts)
    _put(r, "largest_radius", c.largest_radius)
    tables = r.create_group("tables")
    for w, (sizes, potential) in enumerate(zip(c.tables.sizes, c.tables.initial_potential)):
        _put(tables, f"sizes_{w}", sizes)
        tables.attrs[f"initial_potential_{w}"] = potential
    for name in _TABLE_COLUMNS:
        rows = getattr(c.tables, name)
        _put(tables, name, np.array(rows, dtype=np.float64).reshape(len(rows), len(_TABLE_COLUMNS[name])))

    b = c.breaker
    if b.prepared is not None:  # its cuts drew from the generator: the saved state would be past them
        raise RuntimeError("a snapshot is written at the end of a check, not between the breaker's prepare and check")
    breaker = r.create_group("breaker")
    breaker.attrs["rng"] = json.dumps([rng.bit_generator.state for rng in b.rngs])  # one a world
    breaker.attrs["refused"] = b.refused
    breaker.attrs["seconds"] = b.seconds
    breaker.attrs["prepare_seconds"] = b.prepare_seconds
    if b.pending is not None:  # overlapped: chosen at this check, cut and placed at the next
        pending = breaker.create_group("pending")
        for name in PENDING_FIELDS:
            _put(pending, name, getattr(b.pending, name))
    _put(breaker, "uniform", b.uniform)
    _put(breaker, "damage", b.damage)
    if b.last_time is not None:
        _put(breaker, "last_time", b.last_time)
    _put(breaker, "event_row", np.array([e.row for e in b.events], dtype=np.int64))
    _put(breaker, "event_world", np.array([e.world for e in b.events], dtype=np.int64))
    _put(breaker, "event_stress_Pa", np.array([e.stress_Pa for e in b.events], dtype=np.float64))
    _put(breaker, "event_threshold_Pa", np.array([e.threshold_Pa for e in b.events], dtype=np.float64))
    _put(breaker, "event_new_rows", np.array([r for e in b.events for r in e.new_rows], dtype=np.int64))
    _put(breaker, "event_new_start", np.cumsum([0] + [len(e.new_rows) for e in b.events]))


def _attribute_digest(f: h5py.File) -> bytes:
    """SHA-256 of every attribute of the file (the scenario, the materials, the random states,
    the step), in a fixed order: HDF5 checks the datasets' bytes, not the attributes'."""
    digest = hashlib.sha256()
    objects = [("/", f)]
    f.visititems(lambda name, item: objects.append((name, item)))
    for name, item in sorted(objects, key=lambda pair: pair[0]):
        for key in sorted(item.attrs):
            value = np.asarray(item.attrs[key])
            digest.update(f"{name}\0{key}\0{value.dtype.str}\0".encode())
            digest.update(value.tobytes() if value.dtype.kind != "O" else repr(value.tolist()).encode())
    return digest.digest()


def _put(group: h5py.Group, name: str, values) -> None:
    """A dataset with HDF5's Fletcher-32 checksum, so that any HDF5 reader (h5py, h5dump)
    refuses a damaged chunk instead of reading wrong numbers; gzip-compressed when large (the
    per-slot contact arrays are mostly empty slots and spare rows, and shrink about tenfold).
    A scalar or an empty array has no chunk to check, and is stored as it is."""
    values = np.asarray(values)
    if values.ndim == 0 or values.size == 0:
        group[name] = values
    elif values.size > 4096:
        group.create_dataset(name, data=values, compression="gzip", compression_opts=1, shuffle=True, fletcher32=True)
    else:
        group.create_dataset(name, data=values, fletcher32=True)


def _scenario_json(scenario: Scenario) -> dict:
    out = resolved_scenario(scenario)
    for world, entry in zip(scenario.worlds, out["worlds"]):
        entry["prepared_contact"] = None if world.prepared_contact is None else vars(world.prepared_contact)
    out["raw"] = scenario.raw
    return out


# ---- reading -------------------------------------------------------------------------------
@dataclass
class Snapshot:
    """A snapshot read back: numpy arrays (SI), as described in the module docstring."""

    path: Path
    step: int
    device: str
    software: dict
    created_utc: str
    scenario: Scenario
    world_names: list[str]
    time_s: np.ndarray  # per world
    platen_height_m: np.ndarray  # per world
    stress_MPa: np.ndarray  # per world, mean over the last check
    shapes: list[Shape]
    grains: dict[str, np.ndarray]
    contacts: dict[str, np.ndarray]
    curves: dict[str, np.ndarray]
    psd: dict[str, np.ndarray]
    generations: dict[str, np.ndarray]
    pores: dict[str, np.ndarray] | None
    frozen: np.ndarray | None = None  # per world: frozen where it finished or failed (None: a file without the resume group)
    statuses: list[str] | None = None  # per world: its status at this snapshot ("reached target", "running", ...)

    def world_index(self, world: int | str) -> int:
        """A world by name, or by index (an int or a string of digits)."""
        index = world_index(self.world_names, world)
        if index is None:
            raise SnapshotError(f"{self.path}: no world {world!r} (worlds: {', '.join(self.world_names)})")
        return index

    def packing(self, world: int | str = 0) -> Packing:
        """One world's grains as a Packing (for export, slices, voxels)."""
        w = self.world_index(world)
        g = self.grains
        rows = g["world"] == w
        return Packing(
            shapes=self.shapes, shape_index=g["shape"][rows], scale_m=g["scale_m"][rows], pos_m=g["pos_m"][rows],
            orientation=g["orientation"][rows], generation=g["generation"][rows], uid=g["uid"][rows],
            original=g["original"][rows], container=self.scenario_container(w),
            platen_height_m=float(self.platen_height_m[w]), stress_MPa=float(self.stress_MPa[w]),
        )

    def levels_recorded(self, world: int) -> np.ndarray:
        """The levels (MPa) ``world`` recorded at the check this snapshot was written at (none
        for a snapshot where the run stopped between levels; two where one check passed two)."""
        return self.curves["level_MPa"][(self.curves["world"] == world) & (self.curves["step"] == self.step)]

    def state_text(self, world: int) -> str:
        """Which recorded state ``world``'s grains are in, for a message: "at level 3 MPa"; "frozen
        since level 3 MPa (step 39200)" for a world that finished before this check; or "between
        levels (written where the run stopped)"."""
        levels = self.levels_recorded(world)
        if len(levels):
            return f"at {levels_text(levels)}"
        rows = (self.curves["world"] == world) & (self.curves["step"] < self.step)
        status = None if self.statuses is None else self.statuses[world]
        if status == REACHED_TARGET and rows.any():
            last = int(self.curves["step"][rows].max())
            return (f"frozen since {levels_text(self.curves['level_MPa'][rows & (self.curves['step'] == last)])} (step {last}),"
                    " where it reached its target")
        if self.frozen is not None and self.frozen[world]:
            return f"frozen between levels ({status})"
        return "between levels (written where the run stopped)"

    def scenario_container(self, world: int):
        from .sample import container_of

        return container_of(self.scenario.worlds[world])


@contextmanager
def _complete(path: Path):
    """What a damaged file raises while it is read (a dataset or attribute missing, bad JSON,
    a failed filter, rows that do not match) as a SnapshotError naming it."""
    try:
        yield
    except SnapshotError:
        raise
    except (KeyError, OSError, ValueError, TypeError, IndexError) as exc:
        if "filter returned failure" in str(exc) or "checksum" in str(exc).lower():  # _put's Fletcher-32 (or gzip) failed
            raise SnapshotError(f"{path}: damaged: a dataset fails its checksum, the file has changed since it was written"
                                f" ({exc})") from None
        raise SnapshotError(f"{path}: not a complete warpdem snapshot ({type(exc).__name__}: {exc})") from None


def _check_rows(path: Path, group: str, arrays: dict) -> None:
    """Every dataset of a per-grain or per-contact group has one row an item."""
    lengths = {name: len(a) for name, a in arrays.items()}
    if len(set(lengths.values())) > 1:
        raise SnapshotError(f"{path}: {group} datasets of different lengths ({', '.join(f'{k} {n}' for k, n in lengths.items())})")


def read_snapshot(path) -> Snapshot:
    """Read a snapshot file; a clear SnapshotError names the file when it is not one."""
    path = Path(path)
    with _open(path) as f, _complete(path):
        if ATTRIBUTE_CHECKSUM in f and bytes(f[ATTRIBUTE_CHECKSUM][()]) != _attribute_digest(f):  # a file of before it has none
            raise SnapshotError(f"{path}: damaged: its attributes (the scenario, the step, the random states) have changed since"
                                " it was written (their checksum does not match)")
        shapes = _read_shapes(f["shapes"])
        tables = {}
        for table, columns in _TABLE_COLUMNS.items():
            # only format 1 lacks a column (level_MPa); any other missing is a damaged file (_complete)
            tables[table] = {c: f[table][c][()] for c in columns if c in f[table] or c != "level_MPa"} if table in f else None
        scenario = _scenario_from_file(f)
        if "level_MPa" not in tables["curves"]:  # format 1: each world's rows follow its levels
            curves = tables["curves"]
            curves["level_MPa"] = levels_of_rows(curves["world"], curves["stress_MPa"], [record_levels(w) / 1e6 for w in scenario.worlds])
        grains, contacts = ({k: v[()] for k, v in f[group].items()} for group in ("grains", "contacts"))
        _check_rows(path, "grains", grains)
        _check_rows(path, "contacts", contacts)
        return Snapshot(
            path=path, step=int(f.attrs["step"]), device=str(f.attrs["device"]),
            software=json.loads(f.attrs["software"]), created_utc=str(f.attrs["created_utc"]),
            scenario=scenario, world_names=json.loads(f["worlds"].attrs["names"]),
            time_s=f["worlds/time_s"][()], platen_height_m=f["worlds/platen_height_m"][()],
            stress_MPa=f["worlds/stress_MPa"][()], shapes=shapes, grains=grains, contacts=contacts,
            curves=tables["curves"], psd=tables["psd"], generations=tables["generations"], pores=tables["pores"],
            frozen=f["resume/frozen"][()] if "resume/frozen" in f else None,
            statuses=[s["status"] for s in json.loads(f["resume"].attrs["progress"])] if "resume" in f else None,
        )


def last_snapshot(run_dir) -> Path:
    """The newest snapshot of a run directory; a SnapshotError saying where they are if none."""
    from .results import sweep_note

    snapshots = list_snapshots(run_dir)
    if not snapshots:
        raise SnapshotError(f"{run_dir}: no snapshots in this directory (a run writes them with [run] snapshots = true)."
                            f"{sweep_note(run_dir)}")
    return snapshots[-1]


def _numbers(values) -> str:
    return ", ".join(f"{float(x):g}" for x in values)


def levels_text(levels_MPa) -> str:
    """"level 1 MPa" or "levels 1.5, 2 MPa", for a message."""
    return f"level{'s' if len(levels_MPa) > 1 else ''} {_numbers(levels_MPa)} MPa"


def snapshot_path(run_dir, step: int) -> Path:
    """Where a run directory's snapshot of ``step`` is (``SnapshotWriter`` writes it there)."""
    return Path(run_dir) / SNAPSHOT_DIR / f"step_{step:010d}.h5"


def _level_row(rows: dict, level_MPa: float) -> int | None:
    """The index of the row of one world's curves at nominal level ``level_MPa``, or None."""
    found = np.flatnonzero(level_key(rows["level_MPa"]) == level_key(level_MPa))
    return int(found[0]) if len(found) else None


def snapshot_at_level(path, world: int | str, level_MPa: float, option: str = "level_MPa") -> Snapshot:
    """The Snapshot of the check at which ``world`` recorded nominal level ``level_MPa``: in a
    run directory, the one whose step is the step of that world's curves row at the level
    (curves.csv, or the last snapshot's rows while a run has written no curves.csv yet); a
    snapshot file must be that one. A ValueError naming ``option`` (the CLI's "--level 10")
    and what there is otherwise."""
    from .results import sweep_note
    from .rundir import load_run_dir, world_rows

    path = Path(path)
    if not path.is_dir():
        snap = read_snapshot(path)
        w = snap.world_index(world)
        rows = world_rows(snap.curves, w)
        row = _level_row(rows, level_MPa)
        if row is not None and int(rows["step"][row]) == snap.step:
            return snap
        here = snap.levels_recorded(w)
        holds = f"it is of {levels_text(here)}" if len(here) else "it is of no recorded level"
        run_dir = run_dir_of(path)
        if row is None:
            where = f"world {snap.world_names[w]!r} had not recorded it by then ({levels_text(rows['level_MPa'])})"
            where += "" if run_dir is None else f"; give the run directory, {run_dir}, to find a later level's snapshot"
        else:
            step = int(rows["step"][row])
            where = f"it was recorded at step {step}" + ("" if run_dir is None else f", {snapshot_path(run_dir, step)}")
        raise ValueError(f"{option}: {path} (step {snap.step}) is not the snapshot of that level: {holds}; {where}")

    snapshots = {snapshot_step(p): p for p in list_snapshots(path)}
    if (path / "curves.csv").is_file():
        run = load_run_dir(path)
        w, names, table, read_from = run.world_index(world), run.world_names, run.curves, path / "curves.csv"
    else:  # a run still going, or interrupted, has its rows so far in its last snapshot
        last = read_snapshot(last_snapshot(path))
        w, names, table, read_from = last.world_index(world), last.world_names, last.curves, last.path
    rows = world_rows(table, w)
    row = _level_row(rows, level_MPa)
    if row is None:
        raise ValueError(f"{option}: world {names[w]!r} never recorded it ({read_from}: {levels_text(rows['level_MPa'])})")
    step = int(rows["step"][row])
    if step not in snapshots:
        kept = [level for level, s in zip(rows["level_MPa"], rows["step"]) if int(s) in snapshots]
        there = (f"snapshots of world {names[w]!r} at {levels_text(kept)}" if kept
                 else "no snapshots (a run writes them with [run] snapshots = true)")
        raise ValueError(f"{option}: world {names[w]!r} recorded it at step {step}, but"
                         f" {snapshot_path(path, step)} is missing; {path} has {there}.{sweep_note(path)}")
    snap = read_snapshot(snapshots[step])
    own = world_rows(snap.curves, snap.world_index(world))
    own_row = _level_row(own, level_MPa)
    if own_row is None or int(own["step"][own_row]) != step:  # curves.csv of another run than the snapshots
        raise ValueError(f"{option}: {read_from} has it at step {step}, but {snap.path} holds no row of it there:"
                         " the two are not of one run")
    return snap


def _open(path: Path, formats=READABLE_FORMATS) -> h5py.File:
    if not path.exists():
        raise SnapshotError(f"{path}: no such snapshot")
    if path.is_dir():
        found = list_snapshots(path)
        raise SnapshotError(f"{path}: a directory, not a snapshot: give one of its snapshots"
                            + (f", e.g. the last, {found[-1]}" if found else f" ({path}/{SNAPSHOT_DIR}/step_N.h5)"))
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise SnapshotError(f"{path}: not an HDF5 file ({exc})") from None
    found = f.attrs.get("format")
    if found not in formats:
        f.close()
        if found in READABLE_FORMATS:
            raise SnapshotError(f"{path}: a snapshot of format {int(found)}, from an earlier warpdem, which reads but does not"
                                f" resume (this one resumes format {FORMAT}): run the scenario again, or resume it with the"
                                " warpdem that wrote it")
        raise SnapshotError(f"{path}: not a warpdem snapshot of format {', '.join(map(str, formats))}")
    return f


def _read_shapes(group: h5py.Group) -> list[Shape]:
    arrays = {k: v[()] for k, v in group.items()}

    def parts(name, start):
        s = arrays[start]
        return [arrays[name][s[i]: s[i + 1]] for i in range(len(s) - 1)]

    vertices, faces = parts("vertices", "vertex_start"), parts("faces", "face_start")
    normals, points = parts("plane_normals", "plane_start"), parts("points", "point_start")
    offsets = [arrays["plane_offsets"][a:b] for a, b in zip(arrays["plane_start"][:-1], arrays["plane_start"][1:])]
    return [Shape(vertices=v, faces=fc, plane_normals=pn, plane_offsets=po, points=pt, volume=float(vol), inertia=inert)
            for v, fc, pn, po, pt, vol, inert in zip(vertices, faces, normals, offsets, points, arrays["volume"], arrays["inertia"])]


def _scenario_from_file(f: h5py.File) -> Scenario:
    saved = json.loads(f.attrs["scenario"])

    def section(name, values):
        # fields added since the snapshot was written take their defaults; JSON's lists go back
        # to the tuples the scenario keeps, so that sections stay hashable (sample.template_key)
        fields = SCHEMA[name]
        values = {k: tuple(v) if k in fields and fields[k].kind is tuple else v for k, v in values.items()}
        return SimpleNamespace(**{**{k: field.default for k, field in fields.items()}, **values})

    worlds = []
    for entry in saved["worlds"]:
        prepared = entry.get("prepared_contact")
        worlds.append(WorldConfig(name=entry["name"], seed=entry["seed"], **{s: section(s, entry[s]) for s in WORLD_SECTIONS},
                                  prepared_contact=None if prepared is None else section("contact", prepared)))
    return Scenario(path=str(f.attrs["scenario_path"]), raw=saved["raw"], run=section("run", saved["run"]), worlds=worlds,
                    overrides=tuple(json.loads(f.attrs["overrides"])))


# ---- resuming ------------------------------------------------------------------------------
def resume_run(path, out_dir=None, device: str | None = None, progress=None,
               max_wall_time_s: float | None = None, target_stress_MPa: float | None = None,
               snapshot: Snapshot | None = None) -> CompactionResult:
    """Continue the run a snapshot was taken from, to its end; write ``out_dir`` as a run
    would (with snapshots when the scenario asks for them). On the device that wrote the
    snapshot, the continued run is bit for bit the uninterrupted one; the wall time limit
    (``[run] max_wall_time_s``, or ``max_wall_time_s`` when given; 0 = none) counts from the
    resume. ``target_stress_MPa``, above every world's target, loads on to it: the worlds that
    had reached theirs start again where they stopped, recording the levels beyond (every
    ``record_every_MPa`` and the new target), bit for bit as a run to that target would have.
    ``snapshot`` is the file's ``read_snapshot``, where the caller has it already."""
    from .api import run_with_outputs
    from .results import write_run

    path = Path(path)
    snap = read_snapshot(path) if snapshot is None else snapshot
    if max_wall_time_s is not None:
        if max_wall_time_s < 0:
            raise ValueError(f"max_wall_time_s must be >= 0 (0 = no limit), not {max_wall_time_s:g}")
        run = SimpleNamespace(**{**vars(snap.scenario.run), "max_wall_time_s": float(max_wall_time_s)})
        snap = dataclasses.replace(snap, scenario=dataclasses.replace(snap.scenario, run=run))
    if target_stress_MPa is not None:
        snap = with_target(snap, target_stress_MPa)
    device = _device_for(snap, device)
    start = time.perf_counter()
    compaction = load_compaction(path, device, snap)
    if target_stress_MPa is not None:
        _load_on(compaction)
    result = run_with_outputs(compaction, out_dir, device, progress, start, resumed_from=path)
    wall = time.perf_counter() - start
    result.info["wall_time_s"] = wall
    result.info["resumed_from"] = {"snapshot": str(path), "step": snap.step}
    if out_dir is not None:
        write_run(out_dir, result, snap.scenario, str(wp.get_device(device)), wall)
        from .batch import regather_sweep

        # a sweep's batch resumed into its own directory: the sweep's tables follow it
        try:
            sweep = regather_sweep(out_dir)
        except (OSError, ValueError, KeyError, TypeError) as exc:  # the batch's own results are written
            warnings.warn(f"{out_dir}: its sweep's tables were not gathered again: {exc}", RuntimeWarning, stacklevel=2)
            sweep = None
        result.info["sweep_regathered"] = None if sweep is None else str(sweep)
    raise_for_failed(result, out_dir)
    return result


def with_target(snap: Snapshot, target_stress_MPa: float) -> Snapshot:
    """``snap`` with every world's target raised to ``target_stress_MPa``, which must be above
    each world's own (a lower one would leave recorded levels beyond the target)."""
    below = [w.name for w in snap.scenario.worlds if not target_stress_MPa > w.loading.target_stress_MPa]
    if below or not math.isfinite(target_stress_MPa):
        targets = ", ".join(f"{w.name} {w.loading.target_stress_MPa:g} MPa" for w in snap.scenario.worlds)
        raise ValueError(f"target stress {target_stress_MPa:g} MPa: must be above every world's target ({targets})")
    worlds = [dataclasses.replace(w, loading=SimpleNamespace(**{**vars(w.loading), "target_stress_MPa": float(target_stress_MPa)}))
              for w in snap.scenario.worlds]
    return dataclasses.replace(snap, scenario=dataclasses.replace(snap.scenario, worlds=worlds))


def _load_on(c: Compaction) -> None:
    """The worlds that had reached their target load on to the scenario's (raised) one: their
    clock and platen start again as they stood, and their next level is the first one above
    the last they recorded."""
    from .compaction import DONE, LOAD

    curves = c.tables.curves
    level, world_of, step_of = (CURVE_COLUMNS.index(name) for name in ("level_MPa", "world", "step"))
    c.recheck_levels = []
    for w, (world, st) in enumerate(zip(c.scenario.worlds, c.states)):
        if st.phase != DONE or st.status != REACHED_TARGET:
            continue
        rows = [row for row in curves if row[world_of] == w]
        st.next_level = int(np.searchsorted(record_levels(world) / 1e6, max(row[level] for row in rows), side="right"))
        st.phase, st.status = LOAD, "running"
        c.sim.set_platen(w, velocity_m_s=-world.loading.platen_velocity_m_s)
        c.sim.freeze(w, False)
        # reached at the snapshot's own check, whose report the snapshot holds: the levels beyond
        # that its stress had passed are recorded at that state first (Compaction.run), as a run
        # straight to the target records them. A world that had finished at an earlier check
        # waited frozen, its report of then not kept: it records them at the next check.
        if int(rows[-1][step_of]) == int(c.sim.data.step):
            c.recheck_levels.append(w)
    # a world stopped by its loading time limit stays where it stopped: said, not a run that
    # ends at once having done nothing with the target asked for (it had written its tables
    # again, exit 0, with the new target in run.json)
    left = [f"{world.name} ({st.status})" for world, st in zip(c.scenario.worlds, c.states) if st.phase == DONE]
    if left:
        target = max(world.loading.target_stress_MPa for world in c.scenario.worlds)
        remedy = ("a loading time limit stands: run the scenario again with a larger [loading] max_time_s"
                  if all(not st.status.startswith(FAILED) for st in c.states if st.phase == DONE) else "run the scenario again")
        why = f"target stress {target:g} MPa: {', '.join(left)} did not reach its target and does not load on ({remedy})"
        if all(st.phase == DONE for st in c.states):
            raise ValueError(f"{why}: no world loads on")
        warnings.warn(why, stacklevel=3)


def load_compaction(path, device: str | None = None, snapshot: Snapshot | None = None) -> Compaction:
    """The run a snapshot was taken from, rebuilt as it stood on ``device`` (default: the kind
    of device that wrote it), ready to ``run()``; ``.sim`` is its Simulation, to step by hand
    too: a world that had finished is frozen there (``sim.freeze(w, False)`` starts it again),
    and ``sim.report()`` reads zero until a step has run. ``snapshot`` is the file's
    ``read_snapshot``, where the caller has it already."""
    from .sample import build_simulation

    path = Path(path)
    snap = read_snapshot(path) if snapshot is None else snapshot
    sim = build_simulation(snap.scenario, _device_for(snap, device), placeholder_shapes=True)  # the file's shapes replace them
    with _open(path, formats=(FORMAT,)) as f, _complete(path):
        return _restore(f, sim, snap)


def _device_for(snap: Snapshot, device: str | None) -> str:
    """``device``, or by default the kind of device that wrote the snapshot."""
    from .api import resolve_device

    return resolve_device(device or ("cuda" if snap.device.startswith("cuda") else "cpu"))


def _restore(f: h5py.File, sim: Simulation, snap: Snapshot) -> Compaction:
    r = f["resume"]
    _restore_simulation(r, sim, snap)
    c = Compaction.__new__(Compaction)  # the state comes from the file, not from a new start
    c.sim, c.scenario, c.deposit_only = sim, snap.scenario, False
    c.solid_volume = r["solid_volume"][()]
    c.original_counts = r["original_counts"][()]
    c.largest_radius = r["largest_radius"][()]
    c.states = [WorldProgress(**s) for s in json.loads(r.attrs["progress"])]
    c.host_seconds = json.loads(r.attrs.get("host_seconds", '{"launch": 0.0, "wait": 0.0}'))  # absent before they were kept
    c.recheck_levels = []
    c.tables = _restore_tables(r["tables"], sim, snap.scenario)
    c.breaker = _restore_breaker(r["breaker"], snap.scenario)
    return c


# data arrays with a column per contact slot (widened with the contact tables)
_SLOT_ARRAYS = ("contact_force", "contact_torque", "contact_point")


def _stored_shape(array: wp.array) -> tuple:
    """The shape of a device array as its ``.numpy()``, and so as written: its vector or matrix
    components last."""
    return (*array.shape, *getattr(array.dtype, "_shape_", ()))


def _check_resume(r: h5py.Group, sim: Simulation, snap: Snapshot) -> None:
    """The resume group fits the grains and worlds of the snapshot: one row per grain slot in
    every per-grain array, the contact tables' and their slots alike, one entry per world, and
    indices within their tables. A damaged file otherwise reached the kernels, which read and
    write out of bounds without a check (a heap crash), or failed deep in numpy. A ValueError
    saying which (the caller names the file)."""
    m, d = sim.model, sim.data
    n, capacity, n_worlds = int(r.attrs["n_grains"]), int(r.attrs["capacity"]), m.n_worlds
    if n != len(snap.grains["world"]) or not 0 < n <= capacity:
        raise ValueError(f"resume: {n} grains in {capacity} rows, for {len(snap.grains['world'])} grains")
    g = snap.grains
    if g["world"].min() < 0 or g["world"].max() >= n_worlds or g["shape"].min() < 0 or g["shape"].max() >= len(snap.shapes):
        raise ValueError("grains: a world or shape index out of range")
    slots = r["contacts_0"]["partner"].shape[1:]
    if len(slots) != 1:
        raise ValueError(f"resume/contacts_0/partner: shape {r['contacts_0']['partner'].shape}, not (rows, slots)")
    for name in _DATA_ARRAYS:
        fresh = _stored_shape(getattr(d, name))
        if name in _SLOT_ARRAYS:
            want = (capacity, *slots, *fresh[2:])
        elif name in GRAIN_ROW_FIELDS:
            want = (capacity, *fresh[1:])
        else:
            want = fresh
        if r["data"][name].shape != want:
            raise ValueError(f"resume/data/{name}: shape {r['data'][name].shape}, not {want}")
    for k, table in enumerate(d.contacts):
        for name in _CONTACT_ARRAYS:
            fresh = _stored_shape(getattr(table, name))
            want = (capacity,) if name == "count" else (capacity, *slots, *fresh[2:])
            if r[f"contacts_{k}"][name].shape != want:
                raise ValueError(f"resume/contacts_{k}/{name}: shape {r[f'contacts_{k}'][name].shape}, not {want}")
        partner, count = r[f"contacts_{k}"]["partner"][()], r[f"contacts_{k}"]["count"][()]
        if partner.min(initial=-1) < -1 or partner.max(initial=-1) >= capacity or count.min(initial=0) < 0 or count.max(initial=0) > slots[0]:
            raise ValueError(f"resume/contacts_{k}: a partner or a count out of range")
    for label, table in (("world_table", m.world_table), ("wall_table", m.wall_table), ("platen_table", m.platen_table)):
        for name in r[label]:
            if r[label][name].shape != _stored_shape(getattr(table, name)):
                raise ValueError(f"resume/{label}/{name}: shape {r[label][name].shape}, not {_stored_shape(getattr(table, name))}")
    for name in ("dt", "frozen", "solid_volume", "original_counts", "largest_radius"):
        if r[name].shape != (n_worlds,):
            raise ValueError(f"resume/{name}: shape {r[name].shape}, not one per world ({n_worlds})")
    if len(json.loads(r.attrs["progress"])) != n_worlds:
        raise ValueError(f"resume: progress of {len(json.loads(r.attrs['progress']))} worlds, not {n_worlds}")
    for name in ("uniform", "damage"):
        if len(r["breaker"][name]) > n:
            raise ValueError(f"resume/breaker/{name}: {len(r['breaker'][name])} rows, for {n} grains")


def _restore_simulation(r: h5py.Group, sim: Simulation, snap: Snapshot) -> None:
    m, d = sim.model, sim.data
    _check_resume(r, sim, snap)
    g = snap.grains
    m.shapes = snap.shapes
    m.shape_rows = shape_rows(m.shapes)
    m.shape_table = shape_table(m.shape_rows, m.device)
    m.grain_rows = GrainRows(world=g["world"], shape=g["shape"], scale=g["scale_m"], mass=g["mass_kg"], inertia=g["inertia_kg_m2"],
                             bound_radius=g["bound_radius_m"], equiv_radius=g["equiv_radius_m"], volume=g["volume_m3"],
                             mass_scale=g.get("mass_scale", np.ones(len(g["world"]))),  # absent before partial density scaling
                             # absent while one factor scaled the mass and the moments alike
                             moment_scale=g.get("moment_scale", g.get("mass_scale", np.ones(len(g["world"])))),
                             uid=g["uid"], original=g["original"], parent=g["parent"], generation=g["generation"])
    m.n_grains = int(r.attrs["n_grains"])
    m.capacity = int(r.attrs["capacity"])
    # older snapshots: the largest grain's (Simulation._grains_changed keeps a larger bound)
    m.max_bound_radius = float(r.attrs.get("max_bound_radius_m", m.grain_rows.bound_radius.max()))
    m.grain_table = grain_table(m.grain_rows, m.capacity, m.device)
    m.materials = [MaterialParams(**x) for x in json.loads(r.attrs["materials"])]
    m.world_table.material = wp.array([material_struct(x) for x in m.materials], dtype=Material, device=m.device)
    for name, values in r["data"].items():
        setattr(d, name, wp.array(values[()], dtype=getattr(d, name).dtype, device=m.device))
    for k, table in enumerate(d.contacts):
        for name in _CONTACT_ARRAYS:
            setattr(table, name, wp.array(r[f"contacts_{k}"][name][()], dtype=getattr(table, name).dtype, device=m.device))
    d.step = int(snap.step)
    for label, table in (("world_table", m.world_table), ("wall_table", m.wall_table), ("platen_table", m.platen_table)):
        for name, values in r[label].items():
            getattr(table, name).assign(values[()])
    sim.dt_safety = float(r.attrs["dt_safety"])
    sim.dt = r["dt"][()]
    sim._frozen = r["frozen"][()]
    sim._gravity = m.world_table.gravity.numpy()
    sim._refresh_views()
    sim.last_report = IntervalReport(**{k: (v[()] if v.shape else v[()].item()) for k, v in r["last_report"].items()})


def _restore_tables(group: h5py.Group, sim: Simulation, scenario: Scenario):
    from .compaction import _Tables

    tables = _Tables(sim, scenario.worlds, scenario.run)
    # the sieve sizes and the initial potential are of the grains as built, not as they are now
    tables.sizes = [group[f"sizes_{w}"][()] for w in range(len(scenario.worlds))]
    tables.initial_potential = [float(group.attrs[f"initial_potential_{w}"]) for w in range(len(scenario.worlds))]
    for name, columns in _TABLE_COLUMNS.items():
        rows = group[name][()]
        setattr(tables, name, [tuple(row) for row in rows.reshape(-1, len(columns))] if rows.size else [])
    return tables


def _restore_breaker(group: h5py.Group, scenario: Scenario):
    b = breaker_of(scenario)
    states = json.loads(group.attrs["rng"])
    if isinstance(states, list):  # a snapshot of before one generator a world resumes with fresh ones
        for rng, state in zip(b.rngs, states):
            rng.bit_generator.state = state
    b.refused = int(group.attrs["refused"])
    b.seconds = float(group.attrs["seconds"])
    b.prepare_seconds = float(group.attrs.get("prepare_seconds", 0.0))  # absent before breaker_overlap
    if "pending" in group:
        b.pending = CutChoice(**{name: group["pending"][name][()] for name in PENDING_FIELDS})
    b.uniform = group["uniform"][()]
    b.damage = group["damage"][()]
    b.last_time = group["last_time"][()] if "last_time" in group else None
    starts = group["event_new_start"][()]
    new_rows = group["event_new_rows"][()]
    b.events = [BreakageEvent(row=int(row), new_rows=tuple(int(x) for x in new_rows[starts[i]: starts[i + 1]]), world=int(world),
                              stress_Pa=float(stress), threshold_Pa=float(threshold))
                for i, (row, world, stress, threshold) in enumerate(zip(group["event_row"][()], group["event_world"][()],
                                                                         group["event_stress_Pa"][()], group["event_threshold_Pa"][()]))]
    return b
