"""Where a step's time goes, kernel by kernel, under Warp's CUDA activity timer.

On the lattice of ``bench_steps.py`` (``--grains``), or on a run's packing as a snapshot holds
it (``--snapshot``, e.g. the coarse sand at 40 MPa with its fragments). For a snapshot it also
prints one JSON line: grains, candidate pairs, touching pairs, and the seconds per step launched
kernel by kernel and replayed from a recorded graph (as a run steps between its checks).
On the CPU, where kernels run in the calling thread, each of a step's launches is timed with
the wall clock instead (the hash grid, where one is used, built every step, as on CUDA).

    python benchmarks/profile_step.py --grains 100000
    python benchmarks/profile_step.py --snapshot runs/coarse_sand_gpu/snapshots/step_0000259700.h5 --pair-parts 1 2 4 8
    python benchmarks/profile_step.py --snapshot runs/cup_ci/snapshots/step_0000096500.h5 --device cpu --steps 200
    python benchmarks/profile_step.py --snapshot runs/cup/snapshots/step_0000137000.h5 --worlds 10   # groups A and B's size
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections import defaultdict

import numpy as np
import warp as wp
from bench_steps import lattice_sim


def seconds_per_step(sim, steps: int, graphs: bool) -> tuple[float, float]:
    """Seconds per step, and of them the host's until ``sim.step`` returned (launching, and
    waiting where the launch queue is full): what a run's breaker can overlap is the rest."""
    sim.graphs = graphs
    sim.step(steps)  # records the graph, when replaying
    wp.synchronize()
    start = time.perf_counter()
    sim.step(steps)
    queued = time.perf_counter()
    wp.synchronize()
    return (time.perf_counter() - start) / steps, (queued - start) / steps


def cpu_kernel_times(sim, steps: int) -> dict[str, float]:
    """Seconds per step of each kernel on the CPU (and of the hash grid's build, unless the
    neighbours come from every pair of rows), by launching a step's packed launches one by one
    (Simulation's own, as its steps launch them)."""
    times = defaultdict(float)
    d = sim.data
    grid = getattr(sim, "neighbour_search", "grid") == "grid"
    for _ in range(steps):
        timed = [(launch.kernel.key, launch.launch) for launch in sim._step_launches(d.step % 2)]
        if grid:  # built before the neighbour list (after begin_step, in code from before it was folded into integrate)
            first = 1 if timed[0][0] == "begin_step" else 0
            timed.insert(first, ("hash grid", sim._build_grid))
        for name, call in timed:
            start = time.perf_counter()
            call()
            times[name] += time.perf_counter() - start
        d.step += 1
    return {name: total / steps for name, total in sorted(times.items(), key=lambda item: -item[1])}


def packing_facts(sim) -> dict:
    """Candidate pairs (bounding spheres overlap) and touching pairs (a contact force) of the
    last step."""
    m, d = sim.model, sim.data
    force = d.contact_force.numpy()[: m.n_grains]
    count = d.contacts[d.step % 2].count.numpy()[: m.n_grains]  # the table the last step wrote
    in_row = np.arange(force.shape[1])[None, :] < count[:, None]  # slots past a row's count are stale
    return {
        "grains": m.n_grains,
        "contact_slots": int(force.shape[1]),
        "candidate_pairs": int(d.pair_count.numpy()[0]),
        "touching_pairs": int(((np.abs(force).sum(axis=2) > 0) & in_row).sum() // 2),
    }


def replicated_sim(path, worlds: int, device: str):
    """The snapshot's first world copied into ``worlds`` worlds of one state, as groups A and B
    run ten cups at once: every world holds its grains (shapes, sizes, state, contacts), its
    walls and platen, material and gravity. For the profile of a many-world step from a
    one-world packing: each copy steps bitwise as the snapshot's world alone (checked on the
    CPU for the CI and paper cups, 100 steps), so this is the step's cost, not a study."""
    from warpdem.sample import build_simulation
    from warpdem.snapshot import load_compaction, read_snapshot

    one = load_compaction(path, device).sim
    scenario = read_snapshot(path).scenario
    first = scenario.worlds[0]
    sim = build_simulation(dataclasses.replace(scenario, worlds=[dataclasses.replace(first, name=f"{first.name}-{k}")
                                                                 for k in range(worlds)]), device)
    templates = len(sim.model.shapes)
    if any(not np.array_equal(a.points, b.points) for a, b in zip(sim.model.shapes, one.model.shapes[:templates])):
        raise ValueError(f"{path}: its grain templates differ from those its scenario builds")
    sim.add_shapes(one.model.shapes[templates:])
    g, state = one.model.grain_rows, one.world_grain_state(0)
    grains = np.flatnonzero(g.world == 0)
    lineage = (g.original[grains], g.parent[grains], g.generation[grains])
    body = tuple(state.arrays[name] for name in ("pos", "quat", "vel", "omega"))
    with sim.grain_changes():
        for w in range(worlds):
            rows = np.flatnonzero(sim.model.grain_rows.world == w)
            k = min(len(rows), len(grains))
            sim.replace_grains(rows[:k], g.shape[grains[:k]], g.scale[grains[:k]], *(a[:k] for a in body),
                               tuple(x[:k] for x in lineage))
            sim.add_grains(w, g.shape[grains[k:]], g.scale[grains[k:]], *(a[k:] for a in body), tuple(x[k:] for x in lineage))
    for w in range(worlds):
        sim.set_material(w, one.model.materials[0])
        sim.set_gravity(w, one._gravity[0])
        sim.set_world_grain_state(w, state)
        sim.freeze(w, bool(one._frozen[0]))  # a world that had finished loading stays still, as the snapshot's
    for table, source in ((sim.model.wall_table, one.model.wall_table), (sim.model.platen_table, one.model.platen_table)):
        for name in type(source).cls.__annotations__:
            values = getattr(source, name).numpy()
            getattr(table, name).assign(np.repeat(values[:1], worlds, axis=0))
    return sim


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--grains", type=int, default=100000)
    p.add_argument("--snapshot", help="profile this snapshot's packing instead of the lattice")
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--pair-parts", type=int, nargs="+", default=[None], help="threads per pair, each profiled (default: automatic)")
    p.add_argument("--device", default="cuda")
    p.add_argument("--neighbour-search", nargs="+", default=[None], help="grid, all_pairs: each profiled (default: automatic)")
    p.add_argument("--point-ranges", type=int, help="ranges of a pair's points (default: the device's; sets the arithmetic)")
    p.add_argument("--worlds", type=int, default=1, help="the snapshot's first world copied into this many worlds of one state")
    p.add_argument("--narrow-phase-precision", default="float64", choices=["float64", "float32", "automatic"],
                   help="precision of the narrow phase (default float64, as code from before the automatic choice runs)")
    args = p.parse_args()
    wp.init()
    for parts, search in [(parts, search) for parts in args.pair_parts for search in args.neighbour_search]:
        if args.snapshot:
            from warpdem.snapshot import load_compaction

            sim = load_compaction(args.snapshot, args.device).sim if args.worlds == 1 else replicated_sim(args.snapshot, args.worlds, args.device)
            if np.all(getattr(sim, "_frozen", False)):  # code from before frozen worlds steps every world
                raise SystemExit(f"{args.snapshot}: every world of it had finished loading and stands still, so its steps"
                                 " do no work: profile an earlier snapshot of the run")
        else:
            sim = lattice_sim(args.grains, args.device)
        if args.point_ranges is not None:
            sim.point_ranges = args.point_ranges
            sim.set_pair_parts(parts)  # sizes the parts' array for the ranges
        elif parts is not None:
            sim.set_pair_parts(parts)
        if search is not None:
            sim.set_neighbour_search(search)
        if hasattr(sim, "set_narrow_phase_precision"):  # code from before it runs float64 unless its scenario says otherwise
            sim.set_narrow_phase_precision(None if args.narrow_phase_precision == "automatic" else args.narrow_phase_precision)
        sim.graphs = False
        sim.step(5)  # compile and warm up
        wp.synchronize()
        if wp.get_device(args.device).is_cpu:
            print(f"{args.steps} steps of {sim.model.n_grains} grains on the CPU, ms per step:")
            for name, seconds in cpu_kernel_times(sim, args.steps).items():
                print(f"  {name:24s} {seconds * 1e3:8.3f}")
        else:
            with wp.ScopedTimer(f"{args.steps} steps", cuda_filter=wp.TIMING_ALL, print=False, synchronize=True) as timer:
                sim.step(args.steps)
            print(f"{args.steps} steps of {sim.model.n_grains} grains, {getattr(sim, 'pair_parts', 1)} threads a pair, "
                  f"neighbours from {getattr(sim, 'neighbour_search', 'grid')}: {timer.elapsed:.2f} ms")
            wp.timing_print(timer.timing_results)
        if args.snapshot:
            facts = packing_facts(sim)
            facts["worlds"] = sim.model.n_worlds
            facts["pair_parts"] = getattr(sim, "pair_parts", 1)  # code from before the split has one
            facts["point_ranges"] = getattr(sim, "point_ranges", 1)
            facts["neighbour_search"] = getattr(sim, "neighbour_search", "grid")  # code from before all_pairs has the grid
            facts["narrow_phase_precision"] = getattr(sim, "narrow_phase_precision", "float64")
            facts["launched_s_per_step"], facts["launched_host_s_per_step"] = seconds_per_step(sim, 100, graphs=False)
            facts["replayed_s_per_step"], facts["replayed_host_s_per_step"] = seconds_per_step(sim, 100, graphs=True)
            if hasattr(sim, "neighbour_builds"):  # code from before the neighbour list has none
                facts["neighbour_builds"] = sim.neighbour_builds()
            facts["device"] = wp.get_device(args.device).name
            print(json.dumps(facts))


if __name__ == "__main__":
    main()
