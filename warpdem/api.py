"""Thin public entry points: pick a device, run a scenario, write a run directory."""
from __future__ import annotations

import dataclasses
import shutil
import tempfile
import time
from pathlib import Path

import warp as wp

from .compaction import Compaction, CompactionResult, Deposit, DepositCache, deposition_groups, raise_for_failed, run_compaction
from .results import PARTIAL_SUFFIX, RRD_NAME, RUN_FILES, TEMPORARY_SUFFIX, batch_dirs, temporary_files, write_run
from .sample import build_simulation
from .scenario import Scenario, load_scenario
from .snapshot import SNAPSHOT_DIR, SnapshotWriter, list_snapshots, remove_snapshots_after, run_dir_of, snapshot_step


def default_device() -> str:
    """'cuda' when a CUDA device is present, else 'cpu'."""
    return "cuda" if wp.get_cuda_device_count() > 0 else "cpu"


def resolve_device(device: str | None) -> str:
    if device in (None, "auto"):
        return default_device()
    if device.startswith("cuda") and wp.get_cuda_device_count() == 0:
        raise ValueError(f"device {device!r} asked for, but no CUDA device is present (use 'cpu')")
    if device != "cpu" and not device.startswith("cuda"):
        raise ValueError(f"device must be 'cpu', 'cuda', 'cuda:N' or 'auto', not {device!r}")
    return device


def run_scenario(scenario: Scenario | str, device: str | None = None, out_dir=None, progress=None,
                 deposits: DepositCache | None = None) -> CompactionResult:
    """Build, deposit and load every world of a scenario; optionally write ``out_dir``.

    ``progress(sim, states)`` is called after every check (see ``compaction.run_compaction``).
    ``deposits``: a cache of deposits from earlier runs; worlds that may share a deposition
    load a cached one, and the deposits this run makes are added to it.
    The result's ``curves`` are numpy columns; ``result.simulation`` is the final Simulation.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    device = resolve_device(device)
    start = time.perf_counter()
    deposits = _shared_deposits(scenario, device, progress, start, deposits)
    sim = build_simulation(scenario, device)
    result = run_with_outputs(Compaction(sim, scenario, deposits), out_dir, device, progress, start)
    wall = time.perf_counter() - start
    result.info["wall_time_s"] = wall
    if out_dir is not None:
        write_run(out_dir, result, scenario, str(wp.get_device(device)), wall)
    raise_for_failed(result, out_dir)
    return result


def run_on_workers(scenario: Scenario | str, client, device: str = "cpu", out_dir=None, batches: int | None = None) -> CompactionResult:
    """A scenario's worlds in ``batches`` states (default: one per worker of the Dask
    ``client``), each on a worker ('cuda': the worker's own GPU, see ``batch.pinned_device``),
    gathered into one result and one run directory as if they had run as one state; each
    batch's own run directory, snapshots included, is ``out_dir/batch_K``."""
    from .batch import run_spread

    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if device != "cpu" and not device.startswith("cuda"):
        raise ValueError(f"device must be 'cpu' or 'cuda' on workers, not {device!r}")
    start = time.perf_counter()
    if out_dir is not None:  # the batches write into it from their start
        prepare_run_dir(out_dir)
        replace_earlier_run(out_dir, -1)
    result = run_spread(scenario, client, device=device, batches=batches, out_dir=out_dir)
    wall = time.perf_counter() - start
    result.info["wall_time_s"] = wall
    if out_dir is not None:
        devices = sorted({b["device"] for b in result.info["batches"]})
        write_run(out_dir, result, scenario, ", ".join(devices), wall)
    raise_for_failed(result, out_dir)
    return result


def run_with_outputs(compaction: Compaction, out_dir, device: str, progress, started_at: float,
                     resumed_from=None) -> CompactionResult:
    """Run a compaction with what its run directory asks for: snapshots at every recorded level
    and the rerun recording (``[run] snapshots``, ``[run] rerun``); neither without ``out_dir``.
    ``out_dir`` is made (or found writable) first; what an earlier run left there goes when
    this run writes its first snapshot, or its tables (``_EarlierRun``), so a run that fails
    before leaves it; a directory this run made is removed again if it fails with nothing in it.
    ``resumed_from``: the snapshot a resumed compaction was read from (``kept_snapshots_step``)."""
    run = compaction.scenario.run
    made = out_dir is not None and not Path(out_dir).exists()
    earlier = None
    if out_dir is not None:
        if run.rerun == "live":
            from .live_view import check_display

            check_display()
        prepare_run_dir(out_dir)
        kept_step = kept_snapshots_step(out_dir, resumed_from, compaction.sim.data.step)
    snapshots = SnapshotWriter(out_dir, str(wp.get_device(device))) if out_dir is not None and run.snapshots else None
    rerun_log = None
    if run.rerun != "off" and out_dir is not None:
        from .live_view import open_run_log  # rerun is imported only when a run records

        # under a temporary name only where an earlier run's recording could be written over
        rerun_log = open_run_log(run.rerun, out_dir, [w.name for w in compaction.scenario.worlds], run.name,
                                 temporary_name=bool(earlier_run_files(out_dir)))
    if out_dir is not None:
        earlier = _EarlierRun(out_dir, kept_step, resumed_from, rerun_log)
    if rerun_log is not None:
        rerun_log.start_after(compaction.tables.curves, resumed_from and Path(resumed_from).parent)  # the levels before the resume too
    try:
        # the earlier run goes just before this one's first snapshot (without snapshots, just
        # before its tables): the record hook is that moment only where a snapshot follows
        result = compaction.run(_chain(progress, rerun_log and rerun_log.check), started_at,
                                _chain(snapshots and earlier, snapshots, rerun_log and rerun_log.on_record))
        if earlier is None or not earlier.replaced:
            # every world failed before this run's first output: an earlier run stays, as for any
            # failure; once a snapshot has replaced it, the rows are written (its tables are gone)
            raise_for_failed(result, only_if_all=True)
        if earlier is not None:
            earlier()  # its tables are written next
        return result
    except BaseException:
        if rerun_log is not None and not earlier.replaced:
            rerun_log.close(discard=True)  # the directory stays as the earlier run left it
        if made and not any(p.is_file() for p in Path(out_dir).rglob("*")):
            shutil.rmtree(out_dir)
        raise
    finally:
        if rerun_log is not None:
            rerun_log.close()


def kept_snapshots_step(out_dir, snapshot, step: int) -> int:
    """The last step of ``out_dir``'s snapshots that a run into it starting at ``step`` keeps:
    ``step`` for a resume into the directory its snapshot ``snapshot`` is of (the timeline up to
    it is this run's), -1 (none) for a new run (``snapshot`` None) or a resume into any other
    directory, whose snapshots are of another run. A resume into a directory above the
    snapshot's (a sweep's, whose batch directories hold it) is refused: it would remove them."""
    if snapshot is None:
        return -1
    out_dir, snapshot, own = Path(out_dir).resolve(), Path(snapshot).resolve(), run_dir_of(snapshot)
    if own == out_dir:
        return step
    if out_dir in snapshot.parents:
        raise ValueError(f"--out {out_dir}: it holds the snapshot resumed ({snapshot}), which a run there would remove; "
                         f"resume into {own or 'another directory'}")
    return -1


def bring_earlier_snapshots(snapshot, out_dir) -> None:
    """A resume into another directory than its snapshot's: the snapshots of that run up to
    the one resumed are copied along, so that the directory holds the whole run (``pores``
    then has a snapshot for every level of its curves.csv, and ``report`` pairs them)."""
    own = run_dir_of(snapshot)
    if own is None or own == Path(out_dir).resolve():
        return
    target = Path(out_dir) / SNAPSHOT_DIR
    target.mkdir(exist_ok=True)
    for path in list_snapshots(own):
        if snapshot_step(path) <= snapshot_step(snapshot):
            shutil.copy2(path, target / path.name)


def earlier_run_files(out_dir) -> list[str]:
    """What of an earlier run ``out_dir`` holds: its RUN_FILES, and ``snapshots/`` if any."""
    out_dir = Path(out_dir)
    return [name for name in RUN_FILES if (out_dir / name).is_file()] + ([f"{SNAPSHOT_DIR}/"] if list_snapshots(out_dir) else [])


def prepare_run_dir(out_dir) -> None:
    """Make ``out_dir`` for a run, or find it a writable directory, before any stepping: an
    OSError naming it otherwise."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise FileExistsError(f"{out_dir}: exists and is not a directory (a run directory is written there)")
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        with tempfile.TemporaryFile(dir=out_dir):
            pass
    except OSError as exc:
        raise OSError(exc.errno, f"{exc.strerror}: a run cannot write into this directory", str(out_dir)) from None


def replace_earlier_run(out_dir, step: int, keep=()) -> None:
    """Remove what an earlier run left in ``out_dir``: its tables, run.json, figures and rerun
    recording (but the files named in ``keep``), the batch directories of a sweep
    (``run_on_workers``), a killed run's temporary files, and its snapshots after ``step``
    (``kept_snapshots_step``: all of them for a new run; for a resume from one of them, the
    timeline it replaces). So the directory never mixes two runs."""
    out_dir = Path(out_dir)
    for name in RUN_FILES:
        if name not in keep:
            (out_dir / name).unlink(missing_ok=True)
        for partial in temporary_files(out_dir / name):  # a killed writer's
            partial.unlink()
    for batch in batch_dirs(out_dir):
        shutil.rmtree(batch)
    remove_snapshots_after(out_dir, step)
    for partial in (out_dir / SNAPSHOT_DIR).glob(f".step_*{TEMPORARY_SUFFIX}"):  # a killed run's half-written one
        partial.unlink()


class _EarlierRun:
    """Called when a run into ``out_dir`` is about to write its first output (a snapshot, or
    its tables at the end), once: the earlier run there goes then (``replace_earlier_run``),
    this run's rerun recording takes its name (``RerunLog.take_name``), and a resume into another
    directory brings its snapshots along. A run that fails before leaves the earlier one as it
    was."""

    def __init__(self, out_dir, step: int, resumed_from, rerun_log):
        self.out_dir, self.step, self.resumed_from, self.rerun_log = out_dir, step, resumed_from, rerun_log
        self.replaced = False

    def __call__(self, *_) -> None:
        if self.replaced:
            return
        keep = ()
        if self.rerun_log is not None:  # this run's recording takes the earlier one's place
            self.rerun_log.take_name()
            keep = (RRD_NAME + PARTIAL_SUFFIX,)
        replace_earlier_run(self.out_dir, self.step, keep)
        if self.resumed_from is not None:
            bring_earlier_snapshots(self.resumed_from, self.out_dir)
        self.replaced = True


def _chain(*hooks):
    """One callback calling each of ``hooks`` (None left out) in turn; None if there are none."""
    hooks = [h for h in hooks if h]
    if not hooks:
        return None

    def call(*args):
        for hook in hooks:
            hook(*args)

    return call


def shares_deposits(worlds) -> bool:
    """Whether a state of ``worlds`` (without a deposit cache) deposits in a state of its own
    first (``_shared_deposits``): where some share a deposition, or one deposits under another
    contact law than it loads with (share = "packing", a derived world). Otherwise each world
    deposits itself in the state that loads it, whose steps then count its deposition's."""
    return len(deposition_groups(worlds)) < len(worlds) or any(w.deposition_contact is not w.contact for w in worlds)


def _shared_deposits(scenario: Scenario, device: str, progress, started_at: float,
                     cache: DepositCache | None) -> dict[int, Deposit]:
    """When some worlds share a deposition, or a cache is given: deposit the first world of
    every group that the cache does not hold (a state of those alone, so that loading then
    starts everywhere at once); world index -> its Deposit."""
    groups = deposition_groups(scenario.worlds)
    if cache is None and not shares_deposits(scenario.worlds):
        return {}
    cache = DepositCache() if cache is None else cache
    found = {k: cache.get(device, scenario.worlds[g[0]]) for k, g in enumerate(groups)}
    todo = [k for k, d in found.items() if d is None]
    if todo:
        first = dataclasses.replace(scenario, worlds=[
            dataclasses.replace(scenario.worlds[groups[k][0]], contact=scenario.worlds[groups[k][0]].deposition_contact) for k in todo])
        made = run_compaction(build_simulation(first, device), first, progress, deposit_only=True, started_at=started_at).deposits
        for k, deposit in zip(todo, made):
            # a deposit the wall time limit cut short is neither shared nor kept: its worlds
            # stop in the next stage
            if deposit is not None:
                found[k] = deposit
                cache.put(device, scenario.worlds[groups[k][0]], deposit)
    return {w: found[k] for k, g in enumerate(groups) if found[k] is not None for w in g}
