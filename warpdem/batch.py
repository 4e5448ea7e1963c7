"""Many model variants at once: worlds of one state on a device, and states spread over Dask
workers (processes of a LocalCluster, or an existing cluster's machines).

A variant is a ``WorldConfig``; ``run_variants`` groups them into states of at most
``worlds_per_state`` worlds, runs each state to the end of its compaction protocol and returns
the recorded curves of every variant, in order, as one ``ModelCurves``.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .compaction import DepositCache
from .compare import ModelCurves
from .scenario import Scenario


def run_state(scenario: Scenario, worlds, device: str = "cpu", deposits: DepositCache | None = None) -> ModelCurves:
    """Run ``worlds`` (WorldConfigs) as the worlds of one state; their curves. ``deposits``:
    see ``api.run_scenario``."""
    from .api import run_scenario

    result = run_scenario(dataclasses.replace(scenario, worlds=list(worlds)), device=device, deposits=deposits)
    return ModelCurves.from_result(result)


def _run_state_remote(scenario: Scenario, worlds, device: str, deposits: DepositCache | None):
    """``run_state`` on a Dask worker: the worker's copy of the cache comes back with the curves."""
    return run_state(scenario, worlds, device, deposits), deposits


def run_variants(scenario: Scenario, worlds, device: str = "cpu", client=None, worlds_per_state: int | None = None,
                 deposits: DepositCache | None = None) -> ModelCurves:
    """Every variant's curves. Without ``client`` all run as one state here; with a Dask
    ``distributed.Client`` the states (``worlds_per_state`` worlds each, default: one state
    per worker) run on its workers. ``deposits``: a cache of deposits, used and added to (see
    ``api.run_scenario``)."""
    worlds = list(worlds)
    if client is None:
        return run_state(scenario, worlds, device, deposits)
    if worlds_per_state is None:
        workers = max(len(client.scheduler_info()["workers"]), 1)
        worlds_per_state = -(-len(worlds) // workers)
    states = -(-len(worlds) // worlds_per_state)
    # Dealt round-robin: neighbouring variants (one effect's design) cost alike, and a state
    # runs until its slowest world is done, so spreading each family evens out the states.
    groups = [list(range(len(worlds)))[k::states] for k in range(states)]
    futures = client.map(_run_state_remote, [scenario] * states, [[worlds[i] for i in g] for g in groups],
                         [device] * states, [deposits] * states, pure=False)
    parts = client.gather(futures)
    if deposits is not None:
        for _, made in parts:
            deposits.update(made)
    merged = merge([curves for curves, _ in parts])
    return reorder(merged, [i for g in groups for i in g])


def merge(parts: list[ModelCurves]) -> ModelCurves:
    """One ModelCurves from states run apart: world indices renumbered in order."""
    offset = 0
    curves, psd, names = [], [], []
    for part in parts:
        curves.append({**part.curves, "world": part.curves["world"] + offset})
        psd.append({**part.psd, "world": part.psd["world"] + offset})
        names += part.world_names
        offset += len(part.world_names)
    join = lambda tables: {k: np.concatenate([t[k] for t in tables]) for k in tables[0]}  # noqa: E731
    return ModelCurves(join(curves), join(psd), names)


def reorder(model: ModelCurves, order: list[int]) -> ModelCurves:
    """``model``'s world k is variant ``order[k]``: renumber the worlds back to variant order."""
    position = np.argsort(order)  # the world holding each variant
    curves = {**model.curves, "world": np.asarray(order)[model.curves["world"]]}
    psd = {**model.psd, "world": np.asarray(order)[model.psd["world"]]}
    return ModelCurves(curves, psd, [model.world_names[k] for k in position])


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
