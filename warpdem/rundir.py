"""A run directory read back for reports: its tables, world names, which worlds had breakage on,
and the nominal stress level of every recorded row.

A world records a row when the measured stress first passes each level of ``record_levels``
(0.1 MPa, then every ``record_every_MPa``, then the target); a fast platen can pass two levels
between checks, so two rows may carry the same measured stress. The k-th row of a world is its
k-th level, which is what two runs are compared at (the paper's "at 50 MPa").
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .compaction import levels_of_rows, record_levels
from .results import read_curves, world_index

REQUIRED_CURVE_COLUMNS = ("world", "stress_MPa", "porosity_percent", "void_ratio", "particle_count", "broken_percent",
                          "relative_breakage")
REQUIRED_COLUMNS = {
    "psd.csv": ("world", "stress_MPa", "diameter_mm", "percent_finer"),
    "generations.csv": ("world", "stress_MPa", "generation", "count"),
    "pores.csv": ("world", "stress_MPa", "pore_count", "throat_count", "mean_pore_radius_mm", "mean_throat_radius_mm"),
}


class RunDirError(ValueError):
    """A run directory, or a file in it, is missing or unreadable; the message names it."""


@dataclass
class RunDir:
    path: Path
    label: str  # short name for figure legends ("label/world")
    world_names: list[str]
    curves: dict[str, np.ndarray]
    psd: dict[str, np.ndarray] | None
    generations: dict[str, np.ndarray] | None
    pores: dict[str, np.ndarray] | None
    breakage_enabled: list[bool | None]  # per world, from run.json; None where it does not say
    samples: list[str | None]  # per world: the resolved scenario without name and breakage (JSON), for pairing
    resolved: list[dict | None] = field(default_factory=list)  # per world: its resolved scenario, None where run.json lacks it
    run_settings: dict | None = None  # run.json's resolved [run] section, None where it lacks it

    def world_index(self, world: str | int) -> int:
        """A world by name, or by index (an int or a string of digits)."""
        index = world_index(self.world_names, world)
        if index is not None:
            return index
        raise RunDirError(f"{self.path}: no world {world!r} (worlds: {', '.join(self.world_names)})")

    def world_label(self, w: int) -> str:
        return f"{self.label}/{self.world_names[w]}"

    def world_rows(self, table: dict[str, np.ndarray] | None, w: int) -> dict[str, np.ndarray] | None:
        return world_rows(table, w)

    def world_table(self, w: int) -> dict[str, np.ndarray]:
        """One world's curve columns, a row per recorded level, with ``level_MPa`` (the nominal
        level of the row) and, when the run extracted pore networks, the pores.csv columns."""
        table = self.world_rows(self.curves, w)
        rows = len(table["stress_MPa"])
        pores = self.world_rows(self.pores, w)
        if pores is not None:
            if len(pores["stress_MPa"]) != rows:
                raise RunDirError(f"{self.path / 'pores.csv'}: world {self.world_names[w]!r} has {len(pores['stress_MPa'])} rows,"
                                  f" curves.csv {rows}: the two files are not of one run")
            table.update({k: v for k, v in pores.items() if k not in ("world", "stress_MPa")})
        return table


def world_rows(table: dict[str, np.ndarray] | None, w: int) -> dict[str, np.ndarray] | None:
    """The rows of one world of ``table`` (curves, psd, generations or pores), in recording order."""
    if table is None:
        return None
    keep = table["world"] == w
    return {k: v[keep] for k, v in table.items()}


def load_run_dir(path) -> RunDir:
    """Read a directory written by ``warpdem run``; ``RunDirError`` naming the missing or bad
    file otherwise."""
    path = Path(path)
    if not path.is_dir():
        raise RunDirError(f"{path}: no such run directory")
    curves = read_table(path / "curves.csv", REQUIRED_CURVE_COLUMNS, required=True)
    if not len(curves["world"]):
        raise RunDirError(f"{path / 'curves.csv'}: no recorded level")
    tables = {name: read_table(path / name, columns, required=False) for name, columns in REQUIRED_COLUMNS.items()}
    run = read_run_json(path / "run.json")
    names = world_names(path, curves, run)
    resolved = (run or {}).get("resolved", {}).get("worlds", [])
    resolved = resolved if len(resolved) == len(names) else [None] * len(names)
    if "level_MPa" not in curves:  # a run of before the column: each world's rows follow its levels
        curves["level_MPa"] = levels_of_rows(curves["world"], curves["stress_MPa"], [_levels(r) for r in resolved])
    pores = tables["pores.csv"]
    if pores is not None and "coordination_number" not in pores:  # a pores.csv of before the column: from its counts
        with np.errstate(divide="ignore", invalid="ignore"):
            pores["coordination_number"] = np.where(pores["pore_count"] > 0, 2.0 * pores["throat_count"] / pores["pore_count"], np.nan)
    return RunDir(
        path=path,
        label=path.resolve().name,
        world_names=names,
        curves=curves,
        psd=tables["psd.csv"],
        generations=tables["generations.csv"],
        pores=tables["pores.csv"],
        breakage_enabled=[None if r is None else r.get("breakage", {}).get("enabled") for r in resolved],
        samples=[None if r is None else json.dumps({k: v for k, v in r.items() if k not in ("name", "breakage")}, sort_keys=True)
                 for r in resolved],
        resolved=resolved,
        run_settings=(run or {}).get("resolved", {}).get("run"),
    )


def load_run_dirs(paths) -> list[RunDir]:
    """Several run directories, each once; legend labels are the directory names, or the paths
    as given where two names clash."""
    given, seen = [], set()
    for p in map(Path, paths):
        if p.resolve() not in seen:
            seen.add(p.resolve())
            given.append(p)
    runs = [load_run_dir(p) for p in given]
    labels = [r.label for r in runs]
    for run, path in zip(runs, given):
        if labels.count(run.label) > 1:
            run.label = str(path)
    return runs


def find_world(runs: list[RunDir], ref: tuple) -> tuple[RunDir, int]:
    """The run of ``runs`` at ``ref = (run directory, world name or index)``, and the world's index."""
    path, world = ref
    for run in runs:
        if run.path.resolve() == Path(path).resolve():
            return run, run.world_index(world)
    raise RunDirError(f"{path}: not among the runs read ({', '.join(str(r.path) for r in runs)})")


def parse_world_ref(text: str) -> tuple[str, str]:
    """``"RUN_DIR:WORLD"`` -> (run directory, world name or index)."""
    run, sep, world = text.rpartition(":")
    if not sep or not run or not world:
        raise RunDirError(f"{text!r}: expected RUN_DIR:WORLD, e.g. runs/coarse:with_breakage or runs/coarse:0")
    return run, world


def _levels(resolved_world: dict | None) -> np.ndarray | None:
    """The stresses (MPa) a world records at, from its resolved [loading] section."""
    loading = (resolved_world or {}).get("loading", {})
    if not all(k in loading for k in ("initial_stress_MPa", "record_every_MPa", "target_stress_MPa")):
        return None
    return record_levels(SimpleNamespace(loading=SimpleNamespace(**loading))) / 1e6


def world_names(path: Path, curves: dict[str, np.ndarray], run: dict | None) -> list[str]:
    """The names of the worlds of the run in ``path``: run.json's ``world_names``, or "world N"
    for every world curves.csv has (none for a run that recorded no level)."""
    count = int(curves["world"].max()) + 1 if len(curves["world"]) else 0
    if run is None or "world_names" not in run:
        return [f"world {w}" for w in range(count)]
    names = run["world_names"]
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise RunDirError(f"{path / 'run.json'}: world_names must be a list of names, got {json.dumps(names)[:80]}")
    if count > len(names):
        raise RunDirError(f"{path / 'curves.csv'}: world {count - 1} is not in run.json's world_names")
    return names


def read_table(path: Path, columns, required: bool) -> dict[str, np.ndarray] | None:
    """A CSV table of a run directory as numpy columns, which must include ``columns``; None
    for a missing file unless ``required``. ``RunDirError`` naming the file otherwise."""
    if not path.is_file():
        if required:
            raise RunDirError(f"{path}: missing; {path.parent} is not a run directory (make one with 'warpdem run')")
        return None
    try:
        table = read_curves(path)
    except (OSError, ValueError, KeyError) as exc:
        raise RunDirError(f"{path}: unreadable: {exc}") from None
    missing = [c for c in columns if c not in table]
    if missing:
        raise RunDirError(f"{path}: no column {', '.join(missing)}")
    return table


def read_run_json(path: Path) -> dict | None:
    """A run directory's run.json, None where there is none; ``RunDirError`` naming it if it is
    not a JSON object."""
    if not path.is_file():
        return None
    try:
        run = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise RunDirError(f"{path}: unreadable: {exc}") from None
    if not isinstance(run, dict):
        raise RunDirError(f"{path}: not a JSON object (a run writes one with its world_names and settings)")
    return run
