"""Many worlds at once: worlds of one state on a device, and batches of them spread over Dask
workers (processes of a LocalCluster, one per GPU or CPU core, or an existing cluster's
machines), gathered as if they had run as one state.

``run_spread`` runs a scenario's worlds so and returns one ``CompactionResult`` (``warpdem run
--workers``); ``run_variants`` does it for model variants (``WorldConfig``s) and returns their
curves as one ``ModelCurves`` (diagnose and calibrate).
"""
from __future__ import annotations

import dataclasses
import platform
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .compaction import CompactionError, CompactionResult, DepositCache, WorldsFailed, failed_worlds
from .compare import ModelCurves
from .scenario import Scenario


def run_state(scenario: Scenario, worlds, device: str = "cpu", deposits: DepositCache | None = None) -> ModelCurves:
    """Run ``worlds`` (WorldConfigs) as the worlds of one state; their curves. ``deposits``:
    see ``api.run_scenario``."""
    from .api import run_scenario

    try:
        result = run_scenario(dataclasses.replace(scenario, worlds=list(worlds)), device=device, deposits=deposits)
    except WorldsFailed as exc:
        _raise_for_failed_variants(exc.result)
        raise
    return ModelCurves.from_result(result)


def _raise_for_failed_variants(result: CompactionResult) -> None:
    """A WorldsFailed naming each failed variant, where one failed: the study (diagnose,
    calibrate) keeps none of the variants' curves then, so the error does not say, as a run's
    does, that the others ran to their end."""
    failed = failed_worlds(result)
    if failed:
        raise WorldsFailed("; ".join(failed), result, written=False) from None


def pinned_device(device: str) -> str:
    """On a Dask worker, ``'cuda'`` is this worker's own GPU: cuda:K for the worker named K (a
    LocalCluster names its workers 0, 1, ...), modulo the GPUs it sees (one under dask-cuda's
    LocalCUDACluster, which sets CUDA_VISIBLE_DEVICES per worker). Other devices as given."""
    name = _worker_name()
    if device != "cuda" or name is None or not str(name).isdigit():
        return device
    import warp as wp

    return f"cuda:{int(name) % max(wp.get_cuda_device_count(), 1)}"


def _worker_name():
    """The name of the Dask worker this runs on, None elsewhere."""
    from distributed import get_worker

    try:
        return get_worker().name
    except ValueError:
        return None


def run_batch(scenario: Scenario, worlds, device: str, deposits: DepositCache | None, out_dir=None):
    """One batch of worlds as one state, on a Dask worker: (result without its Simulation,
    the worker's copy of the deposit cache, facts of the batch: worker, device, wall time)."""
    from .api import run_scenario

    started = time.perf_counter()
    device = pinned_device(device)
    batch = dataclasses.replace(scenario, worlds=list(worlds))
    try:
        result = run_scenario(batch, device=device, out_dir=out_dir, deposits=deposits)
    except WorldsFailed as exc:  # said once for the sweep (api.run_on_workers), its rows gathered with the others'
        result = exc.result
        if out_dir is not None and not exc.written:
            # every world of the batch failed, where a run writes nothing; the sweep's tables hold
            # its rows and statuses all the same, and a resume of another batch gathers them again
            # from each batch's own (regather_sweep, which found none here and left DIR as it was)
            import warp as wp

            from .results import write_run

            write_run(out_dir, result, batch, str(wp.get_device(device)), time.perf_counter() - started)
    result.simulation = None  # device arrays stay on the worker
    facts = {"worlds": [w.name for w in worlds], "worker": _worker_name(), "device": device, "host": platform.node(),
             "wall_time_s": time.perf_counter() - started, "steps": result.info["steps"],
             "narrow_phase_precision": result.info["narrow_phase_precision"], "out_dir": None if out_dir is None else str(out_dir)}
    return result, deposits, facts


def run_spread(scenario: Scenario, client, worlds=None, device: str = "cpu", batches: int | None = None,
               deposits: DepositCache | None = None, out_dir=None) -> CompactionResult:
    """``worlds`` (default: the scenario's) dealt into ``batches`` states (default: one per
    worker), each run on a Dask worker; one CompactionResult in the worlds' order, as if they
    had run as one state (``info["batches"]`` tells which ran where). ``out_dir``: each batch
    writes its own run directory ``out_dir/batch_K`` (snapshots included), on the worker's file
    system. A batch whose worker dies is run again on another worker by Dask's scheduler, and
    its result is gathered once, from the run that finished."""
    from .api import shares_deposits

    worlds = list(scenario.worlds if worlds is None else worlds)
    if batches is None:
        batches = max(len(client.scheduler_info()["workers"]), 1)
    batches = max(1, min(batches, len(worlds)))
    # Dealt round-robin: neighbouring variants (one effect's design) cost alike, and a state
    # runs until its slowest world is done, so spreading each family evens out the states.
    groups = [list(range(len(worlds)))[k::batches] for k in range(batches)]
    dirs = [None if out_dir is None else Path(out_dir) / f"batch_{k}" for k in range(batches)]
    if scenario.run.rerun == "live":  # a viewer per worker, on the workers' hosts: each batch records to its file
        scenario = dataclasses.replace(scenario, run=SimpleNamespace(**{**vars(scenario.run), "rerun": "file"}))
    # Where the whole deposits apart (``api.shares_deposits``), so does every batch, also one whose
    # worlds share no deposition among themselves (a cache, empty, says so): its worlds' rows
    # then count their steps as the whole's do, from the start of loading, not of deposition
    caches = [deposits] * batches
    if deposits is None and shares_deposits(worlds):
        caches = [DepositCache() for _ in range(batches)]
    futures = client.map(run_batch, [scenario] * batches, [[worlds[i] for i in g] for g in groups],
                         [device] * batches, caches, dirs, pure=False)
    parts = _gather_all(futures, [[worlds[i].name for i in g] for g in groups], dirs)
    if deposits is not None:
        for _, made, _ in parts:
            deposits.update(made)
    merged = merge_results([result for result, _, _ in parts], groups)
    merged.info["batches"] = [facts for _, _, facts in parts]
    return merged


def _gather_all(futures, names: list[list[str]], dirs: list) -> list:
    """The batches' results once every batch has ended: a batch that failed does not cancel the
    others (``client.gather`` would, on the first error, and their runs would be lost); a
    CompactionError then names each failed batch's worlds and error, and where the batches
    that finished wrote their results."""
    from distributed import wait

    wait(futures)  # a batch whose worker died is still run again elsewhere (the scheduler's)
    failed = [k for k, f in enumerate(futures) if f.status != "finished"]
    if not failed:
        return [f.result() for f in futures]

    def batch(k):
        return f"batch {k} ({', '.join(names[k])})"

    def error(k):
        try:
            exc = futures[k].exception()
        except Exception as why:  # cancelled: no exception to read
            exc = why
        return f"{type(exc).__name__}: {exc}" if not isinstance(exc, CompactionError) else str(exc)

    finished = [k for k in range(len(futures)) if k not in failed]
    message = "; ".join(f"{batch(k)} failed: {error(k)}" for k in failed)
    if finished:
        where = [f"{batch(k)}" + ("" if dirs[k] is None else f" in {dirs[k]}") for k in finished]
        message += f". The other batches ran to their end: {', '.join(where)}"
    else:
        message += ". No batch ran to its end"
    first = futures[failed[0]].exception() if futures[failed[0]].status == "error" else None
    raise CompactionError(message) from first


def run_variants(scenario: Scenario, worlds, device: str = "cpu", client=None, worlds_per_state: int | None = None,
                 deposits: DepositCache | None = None) -> ModelCurves:
    """Every variant's curves. Without ``client`` all run as one state here; with a Dask
    ``distributed.Client`` the states (``worlds_per_state`` worlds each, default: one state
    per worker) run on its workers. ``deposits``: a cache of deposits, used and added to (see
    ``api.run_scenario``)."""
    worlds = list(worlds)
    if client is None:
        return run_state(scenario, worlds, device, deposits)
    batches = None if worlds_per_state is None else -(-len(worlds) // worlds_per_state)
    result = run_spread(scenario, client, worlds, device, batches, deposits)
    # a batch keeps its failed worlds' status (run_batch) for a sweep to write its tables first;
    # here, as in one state (run_state), a failed variant is an error, not curves cut short
    _raise_for_failed_variants(result)
    return ModelCurves.from_result(result)


def _joined(tables: list[dict], world_index: list[np.ndarray]) -> dict[str, np.ndarray]:
    """Tables of states run apart as one: each part's ``world`` column mapped through its
    ``world_index`` (the part's world k is world ``world_index[k]`` of the whole)."""
    parts = [(t, index) for t, index in zip(tables, world_index) if t]  # a part may have no rows
    if not parts:
        return {}
    return {k: np.concatenate([t[k] if k != "world" else index[np.asarray(t[k], dtype=np.int64)] for t, index in parts])
            for k in parts[0][0]}


def merge(parts: list[ModelCurves]) -> ModelCurves:
    """One ModelCurves from states run apart: world indices renumbered in order."""
    starts = np.cumsum([0] + [len(p.world_names) for p in parts])
    index = [np.arange(a, b) for a, b in zip(starts[:-1], starts[1:])]
    return ModelCurves(_joined([p.curves for p in parts], index), _joined([p.psd for p in parts], index),
                       [n for p in parts for n in p.world_names])


def merge_results(parts: list[CompactionResult], groups: list[list[int]]) -> CompactionResult:
    """One CompactionResult from states run apart, part k holding worlds ``groups[k]`` of the
    whole: tables renumbered and sorted by world (each world's rows keep their order), per-world
    facts in world order, breakage counts and breaker time summed, steps the largest."""
    n = sum(len(g) for g in groups)
    order = np.array([w for g in groups for w in g])
    index = [np.asarray(g) for g in groups]

    def by_world(table):
        if not table:
            return table
        rows = np.argsort(table["world"], kind="stable")
        return {k: v[rows] for k, v in table.items()}

    def per_world(key):
        values = [None] * n
        for part, g in zip(parts, groups):
            for w, v in zip(g, part.info[key]):
                values[w] = v
        return values

    names = [None] * n
    for w, name in zip(order, [name for p in parts for name in p.world_names]):
        names[w] = name
    pores = [p.pores for p in parts]
    info = {
        "steps": max(p.info["steps"] for p in parts),
        **{key: per_world(key) for key in ("solid_volume_m3", "final_solid_volume_m3", "dt_s", "worlds")},
        "breakage_events": sum(p.info["breakage_events"] for p in parts),
        "breakage_refused": sum(p.info["breakage_refused"] for p in parts),
        "breaker_wall_time_s": sum(p.info["breaker_wall_time_s"] for p in parts),
        # of all the parts together (diagnostics; absent from results of older versions)
        **{key: sum(p.info.get(key, 0) for p in parts) for key in ("breaker_overlapped_s", "host_launch_s", "host_wait_s", "neighbour_builds",
                                                                  "graph_recordings")},
    }
    return CompactionResult(
        curves=by_world(_joined([p.curves for p in parts], index)),
        world_names=names,
        info=info,
        psd=by_world(_joined([p.psd for p in parts], index)),
        generations=by_world(_joined([p.generations for p in parts], index)),
        pores=None if any(p is None for p in pores) else by_world(_joined(pores, index)),
    )


def local_client(workers: int):
    """A Dask LocalCluster of ``workers`` single-threaded processes (Warp's CPU kernels use one
    thread each) and its client."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster)


def close_client(client) -> None:
    """Close ``client`` and, if it started one, its LocalCluster (an existing cluster stays up)."""
    cluster = getattr(client, "cluster", None)
    client.close()
    if cluster is not None:
        cluster.close()


def regather_sweep(batch_dir) -> Path | None:
    """After a batch of a sweep (``run --workers``: ``DIR/batch_K``) was resumed into its own
    directory: the sweep's tables and run.json in DIR gathered again from every batch's, as
    ``run_spread`` gathered them, so that DIR holds the batches as they now stand and not the
    run they were resumed from. DIR, or None where ``batch_dir`` is no batch of a sweep."""
    from .results import atomic_write_text, json_text, read_curves, write_tables
    from .rundir import read_run_json

    batch_dir = Path(batch_dir).resolve()
    sweep = batch_dir.parent
    run = read_run_json(sweep / "run.json")
    facts = run.get("batches") if run else None
    if not facts or batch_dir.name not in [Path(str(b.get("out_dir"))).name for b in facts]:
        return None
    names = run["world_names"]
    parts, groups = [], []
    for b in facts:
        own = sweep / Path(str(b["out_dir"])).name
        part = read_run_json(own / "run.json")
        if part is None:  # a batch without its tables: nothing to gather it from
            return None
        if part["world_names"] != b["worlds"]:  # another batch's snapshot resumed into this one's directory
            raise ValueError(f"{own}: holds worlds {', '.join(part['world_names'])}, where the sweep's batch has"
                             f" {', '.join(b['worlds'])}; resume each batch's snapshot into its own directory")
        tables = {t: read_curves(own / f"{t}.csv") if (own / f"{t}.csv").is_file() else None
                  for t in ("curves", "psd", "generations", "pores")}
        parts.append(CompactionResult(curves=tables["curves"] or {}, world_names=part["world_names"], info=part,
                                      psd=tables["psd"] or {}, generations=tables["generations"] or {}, pores=tables["pores"]))
        groups.append([names.index(n) for n in part["world_names"]])
        b.update(steps=part["steps"], resumed_from=part.get("resumed_from"))
    merged = merge_results(parts, groups)
    write_tables(sweep, merged)
    atomic_write_text(sweep / "run.json", json_text({**run, **merged.info, "batches": facts}))
    return sweep
