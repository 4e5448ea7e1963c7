"""Replica worlds and their scatter: the worlds of a set of runs grouped by sample, with the mean
and sample standard deviation of every recorded quantity at each nominal stress level, for
``warpdem report --replicas band`` and its ``replica_curves.csv``.

Replicas are worlds whose resolved scenarios (run.json) agree but for ``REPLICA_FIELDS``: their
name, packing seed and loading perturbation. What differs between them is the packing alone,
so their spread is the model's own scatter, which a PFC or Yade study reports as mean +- 1 s.d.
of repeated samples. Worlds of different runs are replicas too when their scenarios agree and
their runs' ``[run]`` settings do but for what is written (``RUN_FIELDS_NOT_OF_THE_MODEL``): a
check interval changes when the breaker cuts, a voxel size the pore numbers.

A group is summarised at the levels every member recorded (a level is the k-th row of each
world, see ``rundir``), so a member that failed or stopped early shortens its group rather
than biasing the last levels towards the survivors; the levels left off are returned for a
note. Stresses are averaged as well: a group's point sits at the mean of the stresses its
members measured at that level. Size distributions are averaged at common sieve sizes (each
world sieves from the cut-off to its own largest grain): each member's % finer interpolated in
log diameter, 0 below its smallest size and 100 above its largest, as ``compare`` does.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from .compaction import level_key
from .rundir import RunDir

# what replicas may differ in: their packing and the perturbation of their loading
REPLICA_FIELDS = ("name", "seed", "loading.perturbation_seed")
# [run] settings that do not change a world's model (what is written, and when a run gives up);
# every other one does (check_interval: when the breaker cuts; pore_voxel_size_mm: the pores)
RUN_FIELDS_NOT_OF_THE_MODEL = ("name", "seed", "rerun", "snapshots", "graphs", "max_wall_time_s")
# columns that are not a quantity to average
NOT_AVERAGED = ("world", "level_MPa")
MAX_NAMES_IN_LABEL = 3


@dataclass
class ReplicaGroup:
    """Replica worlds summarised at each level they all recorded.

    ``table``: ``level_MPa`` and the mean of every other curves.csv (and pores.csv) column, a
    row per level; ``sd``: the sample standard deviation (n - 1) of each, None for a group of
    one world. ``psd``: psd.csv-like rows at the group's mean stress of each level
    (``percent_finer`` the mean, ``percent_finer_sd``); ``generations``: generations.csv-like
    rows (``count`` the mean, ``count_sd``). None where a member lacks the table."""

    label: str
    members: list[tuple[RunDir, int]]
    table: dict[str, np.ndarray]
    sd: dict[str, np.ndarray] | None
    psd: dict[str, np.ndarray] | None
    generations: dict[str, np.ndarray] | None
    levels_left_off_MPa: list[float]

    @property
    def count(self) -> int:
        return len(self.members)


def flat_fields(config: dict, prefix: str = "") -> dict:
    """{"loading": {"target_stress_MPa": 3}} -> {"loading.target_stress_MPa": 3}."""
    out = {}
    for key, value in config.items():
        if isinstance(value, dict):
            out.update(flat_fields(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def replica_key(resolved: dict | None, run_settings: dict | None = None) -> str | None:
    """What a world's replicas share: its resolved scenario without ``REPLICA_FIELDS``, and its
    run's ``[run]`` settings that change the model (all but ``RUN_FIELDS_NOT_OF_THE_MODEL``), as
    JSON; None where run.json lacks the scenario (the world is then a replica of none)."""
    if resolved is None:
        return None
    run = {f"run.{k}": v for k, v in (run_settings or {}).items() if k not in RUN_FIELDS_NOT_OF_THE_MODEL}
    world = {k: v for k, v in flat_fields(resolved).items() if k not in REPLICA_FIELDS}
    return json.dumps({**world, **run}, sort_keys=True)


def group_replicas(runs: list[RunDir], notes: list[str]) -> list[ReplicaGroup]:
    """The recorded worlds of ``runs`` grouped into replicas, in the order their first member
    comes; ``notes`` gets why a world stands alone or a level is left off."""
    keyed: dict[object, list[tuple[RunDir, int]]] = {}
    for run in runs:
        for w in map(int, np.unique(run.curves["world"])):
            key = replica_key(run.resolved[w] if run.resolved else None, run.run_settings)
            if key is None:
                notes.append(f"{run.world_label(w)}: run.json does not give its scenario, so it is nobody's replica: drawn alone")
                key = (str(run.path), w)
            keyed.setdefault(key, []).append((run, w))
    groups = [_summarise(members) for members in keyed.values()]
    for group in groups:
        if group.levels_left_off_MPa:
            notes.append(f"{group.label}: the levels {', '.join(f'{v:g}' for v in group.levels_left_off_MPa)} MPa, which not every"
                         " replica recorded, are left off")
    return groups


def _summarise(members: list[tuple[RunDir, int]]) -> ReplicaGroup:
    if len(members) == 1:  # a world alone: its own rows
        run, w = members[0]
        return ReplicaGroup(run.world_label(w), members, run.world_table(w), None, run.world_rows(run.psd, w),
                            run.world_rows(run.generations, w), [])
    tables = [run.world_table(w) for run, w in members]
    levels = [level_key(t["level_MPa"]) for t in tables]
    common = sorted(set.intersection(*(set(map(float, v)) for v in levels)))
    left_off = sorted(set().union(*(set(map(float, v)) for v in levels)) - set(common))
    rows = [np.array([int(np.flatnonzero(v == level)[0]) for level in common], dtype=int) for v in levels]
    columns = [c for c in tables[0] if c not in NOT_AVERAGED and all(c in t for t in tables)]
    stacked = {c: np.array([t[c][r].astype(float) for t, r in zip(tables, rows)]) for c in columns}
    table = {"level_MPa": np.array(common, dtype=float), **{c: v.mean(axis=0) for c, v in stacked.items()}}  # "world" left out
    sd = {c: v.std(axis=0, ddof=1) for c, v in stacked.items()}
    member_stress = stacked["stress_MPa"]  # (members, levels): where each member's PSD and generations rows are
    return ReplicaGroup(
        label=_label(members),
        members=members,
        table=table,
        sd=sd,
        psd=_mean_psd(members, member_stress, table["stress_MPa"]),
        generations=_mean_generations(members, member_stress, table["stress_MPa"]),
        levels_left_off_MPa=left_off,
    )


def _label(members: list[tuple[RunDir, int]]) -> str:
    """"run/world" for one world; "run: a, b, c (n = 3)" for replicas of one run, the first and
    last names for more; "a/w, b/w (n = 2)" across runs."""
    if len(members) == 1:
        run, w = members[0]
        return run.world_label(w)
    runs = {run.label for run, _ in members}
    names = [run.world_names[w] for run, w in members] if len(runs) == 1 else [run.world_label(w) for run, w in members]
    shown = ", ".join(names) if len(names) <= MAX_NAMES_IN_LABEL else f"{names[0]} ... {names[-1]}"
    return f"{next(iter(runs))}: {shown} (n = {len(names)})" if len(runs) == 1 else f"{shown} (n = {len(names)})"


def _mean_psd(members, member_stress: np.ndarray, group_stress: np.ndarray) -> dict[str, np.ndarray] | None:
    """% finer averaged over the members at each level, at sieve sizes log-spaced from the
    smallest to the largest any member used, as many as the most any member used."""
    psds = [run.world_rows(run.psd, w) for run, w in members]
    if any(p is None or not len(p["stress_MPa"]) for p in psds):
        return None
    sizes = np.geomspace(min(p["diameter_mm"].min() for p in psds), max(p["diameter_mm"].max() for p in psds),
                         max(len(np.unique(p["diameter_mm"])) for p in psds))
    finer = np.full((len(members), len(group_stress), len(sizes)), np.nan)
    for m, psd in enumerate(psds):
        for k, stress in enumerate(member_stress[m]):
            at = psd["stress_MPa"] == stress
            if at.any():  # two levels passed in one check: the same state's rows, read for each
                diameter, first = np.unique(psd["diameter_mm"][at], return_index=True)
                finer[m, k] = np.interp(np.log(sizes), np.log(diameter), psd["percent_finer"][at][first], left=0.0, right=100.0)
    return {
        "stress_MPa": np.repeat(group_stress, len(sizes)),
        "diameter_mm": np.tile(sizes, len(group_stress)),
        "percent_finer": finer.mean(axis=0).ravel(),
        "percent_finer_sd": finer.std(axis=0, ddof=1).ravel(),
    }


def _mean_generations(members, member_stress: np.ndarray, group_stress: np.ndarray) -> dict[str, np.ndarray] | None:
    """Particles of each breakage generation averaged over the members at each level (a
    generation a member lacks at a level counts 0)."""
    tables = [run.world_rows(run.generations, w) for run, w in members]
    if any(t is None or not len(t["generation"]) for t in tables):
        return None
    top = max(int(t["generation"].max()) for t in tables)
    counts = np.zeros((len(members), len(group_stress), top + 1))
    for m, t in enumerate(tables):
        for k, stress in enumerate(member_stress[m]):
            at = t["stress_MPa"] == stress
            # two levels passed in one check repeat the same rows: assignment keeps them once
            counts[m, k, t["generation"][at].astype(int)] = t["count"][at]
    return {
        "stress_MPa": np.repeat(group_stress, top + 1),
        "generation": np.tile(np.arange(top + 1), len(group_stress)),
        "count": counts.mean(axis=0).ravel(),
        "count_sd": counts.std(axis=0, ddof=1).ravel(),
    }


def replica_table(groups: list[ReplicaGroup]) -> tuple[dict[str, np.ndarray], list[str]]:
    """``replica_curves.csv``: a row per group and level (``group`` its label, ``replicas`` its
    size), each quantity's mean and, beside it, ``<quantity>_sd`` (nan for one world)."""
    quantities = [c for c in groups[0].table if c not in NOT_AVERAGED and all(c in g.table for g in groups)]
    columns = ["group", "replicas", "level_MPa"] + [name for c in quantities for name in (c, f"{c}_sd")]
    out: dict[str, list] = {c: [] for c in columns}
    for g in groups:
        n = len(g.table["level_MPa"])
        out["group"] += [g.label] * n
        out["replicas"] += [g.count] * n
        out["level_MPa"] += list(g.table["level_MPa"])
        for c in quantities:
            out[c] += list(g.table[c])
            out[f"{c}_sd"] += list(g.sd[c]) if g.sd is not None else [np.nan] * n
    return {c: np.array(v) for c, v in out.items()}, columns
