"""Run directories: curves.csv, psd.csv, generations.csv and run.json, written atomically.

Each file is written to a temporary name in the target directory and renamed into place, so an
interrupted run never leaves a half-written file: the reader sees the old file or the new one.
"""
from __future__ import annotations

import csv
import io
import json
import os
import platform
import tempfile
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .compaction import CURVE_COLUMNS, GENERATION_COLUMNS, PORE_COLUMNS, PSD_COLUMNS, CompactionResult
from .scenario import WORLD_SECTIONS

RRD_NAME = "run.rrd"  # a run directory's rerun recording (live_view)
PARTIAL_SUFFIX = ".partial"  # of the recording while it is written: run.rrd.partial
# what a run writes into its directory beside the snapshots: write_run's tables and run.json,
# plots.plot_run's figures, the rerun recording (or what an interrupted one left)
RUN_FILES = ("curves.csv", "psd.csv", "generations.csv", "pores.csv", "run.json", "compaction.png", "psd.png", "generations.png",
             RRD_NAME, RRD_NAME + PARTIAL_SUFFIX)


def batch_dirs(run_dir) -> list[Path]:
    """The batch directories of a sweep's run directory (``run --workers``: ``DIR/batch_K``, each
    a batch's own run directory, snapshots and recording included), in order."""
    # a batch is a run directory (run.json, or the snapshots of one killed early): a user's own
    # batch_7 folder is none, and is never removed with a sweep's batches
    found = [p for p in Path(run_dir).glob("batch_*") if p.is_dir() and p.name.removeprefix("batch_").isdigit()
             and ((p / "run.json").is_file() or (p / "snapshots").is_dir())]
    return sorted(found, key=lambda p: int(p.name.removeprefix("batch_")))


def not_of_a_run(run_dir) -> list[str]:
    """What a run directory holds besides a run's outputs (RUN_FILES, snapshots, a sweep's
    batches): a report or comparison made into it, a user's own files. A new run leaves them be,
    and says so, since they may be of the run it replaced."""
    run_dir = Path(run_dir)
    ours = set(RUN_FILES) | {"snapshots"} | {p.name for p in batch_dirs(run_dir)}
    return sorted(p.name + ("/" if p.is_dir() else "") for p in run_dir.iterdir() if p.name not in ours) if run_dir.is_dir() else []


def sweep_note(run_dir) -> str:
    """For a message about what a directory lacks: where a sweep keeps it, if it is one."""
    batches = batch_dirs(run_dir)
    if not batches:
        return ""
    return (f" It is a sweep's directory (run --workers): each batch's snapshots and recording are in its own,"
            f" {', '.join(p.name for p in batches)}; give the command one of those.")


def world_index(world_names: list[str], world: str | int) -> int | None:
    """Index of a world by its name, or by its index (an int or a string of digits); None where
    the run has no such world. A name wins over an index where a world is named by digits."""
    if isinstance(world, str) and world in world_names:
        return world_names.index(world)
    try:
        index = int(world)
    except ValueError:
        return None
    return index if 0 <= index < len(world_names) else None


def make_output_dir(path, what: str) -> Path:
    """``path`` made a directory (its parents too) for ``what`` ("a report"): a file in the way
    is named as such, not by mkdir's "[Errno 17] File exists: 'out'"."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        blocking = next((p for p in (path, *path.parents) if p.exists() and not p.is_dir()), path)
        raise FileExistsError(f"{path}: {'a file' if blocking == path else f'{blocking} is a file'}, not a directory ({what} is"
                              " written there)") from None
    return path


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path`` and rename it into place."""
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)


TEMPORARY_SUFFIX = ".tmp"


@contextmanager
def atomic_output(path):
    """``with atomic_output(path) as tmp:`` write the file at ``tmp`` (beside ``path``); when the
    block ends it is renamed to ``path`` with the usual permissions, and on any failure it is
    removed, so a reader only ever finds the old file or the whole new one. Its data reach the
    disk before the rename (an fsync): after a power loss too, the name holds the old file or the
    whole new one, never a new name over blocks not yet written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)  # a failure names the directory
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMPORARY_SUFFIX, dir=path.parent)
    except OSError as exc:  # named by the file asked for, not the temporary one's random name
        raise OSError(exc.errno, exc.strerror, str(path)) from None
    try:
        os.close(fd)
        yield Path(tmp)
        os.chmod(tmp, FILE_MODE)  # mkstemp makes it private to its owner
        synced = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(synced)
        finally:
            os.close(synced)
        os.replace(tmp, path)
    except OSError as exc:
        # a failed write or the temporary file: named by the file asked for
        if exc.errno is not None and exc.filename in (None, tmp):
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def temporary_files(path) -> list[Path]:
    """What a killed writer of ``path`` (``atomic_output``) left beside it."""
    path = Path(path)
    return sorted(path.parent.glob(f".{path.name}.*{TEMPORARY_SUFFIX}"))


def _file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


FILE_MODE = _file_mode()  # of a new file under the process's umask, as open() gives it


def table_csv(table: dict[str, np.ndarray], order) -> str:
    """Tidy CSV of numpy columns: ``order`` first, any other columns after."""
    columns = list(order) + [k for k in table if k not in order]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for i in range(len(table[columns[0]])):
        writer.writerow([_fmt(table[c][i]) for c in columns])
    return buf.getvalue()


def _fmt(value) -> str:
    if isinstance(value, (str, np.str_)):
        return str(value)
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return f"{float(value):.10g}"


def read_curves(path) -> dict[str, np.ndarray]:
    """A run's CSV (curves, psd, generations) back as numpy columns; counts as integers."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        header = reader.fieldnames  # read in the block: an empty file's is read from the file
    if not rows:
        return {c: np.array([]) for c in header or ()}
    values = np.empty((len(rows), len(header)))
    for line, row in enumerate(rows, start=2):  # DictReader: None for a missing field, a None key for extra ones
        if None in row or None in row.values():
            raise ValueError(f"line {line}: not the {len(header)} fields of the header")
        for i, k in enumerate(header):
            try:
                values[line - 2, i] = float(row[k])
            except ValueError:
                raise ValueError(f"line {line}: {k} {row[k]!r} is not a number") from None
    out = {k: values[:, i].copy() for i, k in enumerate(header)}
    if "world" in out:
        # a world of -1 or 1.5 had been cast to an int and read as no world or another one (a
        # report drew nothing, compare said the world had recorded no level)
        bad = np.flatnonzero(~(np.isfinite(out["world"]) & (out["world"] >= 0) & (out["world"] == np.round(out["world"]))))
        if len(bad):
            raise ValueError(f"line {bad[0] + 2}: world {rows[bad[0]]['world']!r} is not a world's index (a whole number >= 0)")
    for k in ("stress_MPa", "level_MPa"):
        # a row is recorded where the stress passed its level, so both are finite: a nan had been
        # read as a row of no level (dropped from every match) and drawn as nothing
        bad = np.flatnonzero(~np.isfinite(out[k])) if k in out else []
        if len(bad):
            raise ValueError(f"line {bad[0] + 2}: {k} {rows[bad[0]][k]!r} is not a finite stress (a row is recorded at one)")
    for k in ("world", "particle_count", "step", "generation", "count"):
        if k in out:
            out[k] = out[k].astype(int)
    return out


def software_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("warpdem", "warp-lang", "numpy", "trimesh", "manifold3d"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    out["python"] = platform.python_version()
    return out


def resolved_scenario(scenario) -> dict:
    """Every field of every world, defaults filled in, as the run used them."""
    return {
        "run": vars(scenario.run),
        "worlds": [
            {"name": w.name, "seed": w.seed, **{s: vars(getattr(w, s)) for s in WORLD_SECTIONS}}
            for w in scenario.worlds
        ],
    }


def write_run(out_dir, result: CompactionResult, scenario, device: str, wall_time_s: float) -> None:
    """Write ``curves.csv``, ``psd.csv``, ``generations.csv``, ``pores.csv`` (when the run
    extracted pore networks) and ``run.json`` into ``out_dir``."""
    out_dir = Path(out_dir)
    run = {
        "scenario_path": str(scenario.path),
        "scenario": scenario.raw,
        "overrides": list(scenario.overrides),
        "resolved": resolved_scenario(scenario),
        "software": software_versions(),
        "device": device,
        "host": platform.node(),
        "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "wall_time_s": wall_time_s,
        "world_names": result.world_names,
        **result.info,
    }
    write_tables(out_dir, result)
    atomic_write_text(out_dir / "run.json", json_text(run))


def write_tables(out_dir, result: CompactionResult) -> None:
    """A result's ``curves.csv``, ``psd.csv``, ``generations.csv`` and, where it extracted pore
    networks, ``pores.csv`` into ``out_dir``."""
    out_dir = Path(out_dir)
    atomic_write_text(out_dir / "curves.csv", table_csv(result.curves, CURVE_COLUMNS))
    atomic_write_text(out_dir / "psd.csv", table_csv(result.psd, PSD_COLUMNS))
    atomic_write_text(out_dir / "generations.csv", table_csv(result.generations, GENERATION_COLUMNS))
    if result.pores is not None:
        atomic_write_text(out_dir / "pores.csv", table_csv(result.pores, PORE_COLUMNS))


def json_text(value) -> str:
    """Strict JSON (RFC 8259, which jq and JavaScript read) of ``value``: numpy scalars and
    arrays as plain values, and a number that is not finite (nan, inf), which JSON lacks, as
    null."""
    return json.dumps(_plain(value), indent=2, allow_nan=False) + "\n"


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value
