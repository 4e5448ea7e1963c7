"""Thin public entry points: pick a device, run a scenario, write a run directory."""
from __future__ import annotations

import time

import warp as wp

from .compaction import CompactionResult, run_compaction
from .results import write_run
from .sample import build_simulation
from .scenario import Scenario, load_scenario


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


def run_scenario(scenario: Scenario | str, device: str | None = None, out_dir=None, progress=None) -> CompactionResult:
    """Build, deposit and load every world of a scenario; optionally write ``out_dir``.

    ``progress(sim, states)`` is called after every check (see ``compaction.run_compaction``).
    The result's ``curves`` are numpy columns; ``result.simulation`` is the final Simulation.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    device = resolve_device(device)
    start = time.perf_counter()
    sim = build_simulation(scenario, device)
    result = run_compaction(sim, scenario, progress)
    wall = time.perf_counter() - start
    result.info["wall_time_s"] = wall
    result.simulation = sim
    if out_dir is not None:
        write_run(out_dir, result, scenario, str(wp.get_device(device)), wall)
    return result
