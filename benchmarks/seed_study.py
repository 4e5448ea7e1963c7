"""Does a variant of a run change its curves beyond the scatter of realisations? Runs a scenario
for several seeds (``run.seed``: packing and breaker) as it is and under each variant's
overrides, in worker processes on the CPU, and prints, per recorded stress, the mean porosity of
each variant, its difference from the first, and the standard error of that difference; and
the grains at the end likewise.

    python benchmarks/seed_study.py scenarios/cup_ci.toml --seeds 7 10 11 12 13 14 \
        --variant inline= --variant overlapped=run.breaker_overlap=true --workers 2

A variant is NAME=OVERRIDE[,OVERRIDE...] (``section.field=value`` as ``--set`` takes; none for
the scenario as it is). One JSON line per run goes to ``--jsonl`` as it ends.
"""
from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from warpdem.compaction import record_levels
from warpdem.scenario import load_scenario


def run_one(scenario_path: str, overrides: list[str], seed: int) -> dict:
    from warpdem.api import run_scenario

    start = time.perf_counter()
    result = run_scenario(load_scenario(scenario_path, [*overrides, f"run.seed={seed}"]), device="cpu")
    curves = result.world(0)
    return {
        "seed": seed,
        "overrides": overrides,
        "stress_MPa": [float(x) for x in curves["stress_MPa"]],
        "porosity_percent": [float(x) for x in curves["porosity_percent"]],
        "grains": int(curves["particle_count"][-1]),
        "cuts": result.info["breakage_events"],
        "steps": result.info["steps"],
        "wall_s": time.perf_counter() - start,
    }


def parse_variant(text: str) -> tuple[str, list[str]]:
    name, _, overrides = text.partition("=")
    if not name:
        raise SystemExit(f"--variant {text!r}: expected NAME=OVERRIDE[,OVERRIDE...]")
    return name, [o for o in overrides.split(",") if o]


def table(runs: dict[str, list[dict]], levels_MPa) -> str:
    """Markdown: mean porosity per recorded level (``levels_MPa``, nominal) and variant, the
    differences from the first variant with their standard errors, and the grains at the end
    likewise. The runs are paired by seed: a variant shares its seed's packing and deposition
    (and its whole path until the variant acts), so the differences are taken seed by seed."""
    names = list(runs)
    for name in names:
        for r in runs[name]:
            if len(r["stress_MPa"]) != len(levels_MPa):
                raise SystemExit(f"variant {name}, seed {r['seed']}: {len(r['stress_MPa'])} records, not one a level of {list(levels_MPa)}")
    columns = [f"{s:g} MPa" for s in levels_MPa] + ["grains"]

    def values(name):
        by_seed = sorted(runs[name], key=lambda r: r["seed"])
        return np.array([r["porosity_percent"] + [r["grains"]] for r in by_seed])

    seeds = [sorted(r["seed"] for r in runs[name]) for name in names]
    if any(s != seeds[0] for s in seeds) or len(seeds[0]) < 2:
        raise SystemExit(f"every variant needs the same two or more seeds; got {dict(zip(names, seeds))}")

    lines = ["| | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    base = values(names[0])
    for name in names:
        v = values(name)
        lines.append(f"| mean {name} ({len(v)} runs) | " + " | ".join(f"{x:.2f}" for x in v.mean(axis=0)) + " |")
    for name in names[1:]:
        paired = values(name) - base
        diff, se = paired.mean(axis=0), paired.std(axis=0, ddof=1) / np.sqrt(len(paired))
        lines.append(f"| {name} - {names[0]} | " + " | ".join(f"{d:+.2f}" for d in diff) + " |")
        lines.append("| standard error of the difference | " + " | ".join(f"{s:.2f}" for s in se) + " |")
    lines.append("| scatter of one run (sd), " + " / ".join(names) + " | "
                 + " | ".join(" / ".join(f"{values(n)[:, j].std(ddof=1):.2f}" for n in names) for j in range(len(columns))) + " |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario")
    p.add_argument("--seeds", type=int, nargs="+", required=True)
    p.add_argument("--variant", action="append", required=True, help="NAME=OVERRIDE[,OVERRIDE...] (repeatable; the first is the reference)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--jsonl", help="append each run's JSON line to this file")
    p.add_argument("--table-only", action="store_true", help="no runs: the table of the runs in --jsonl")
    args = p.parse_args()
    variants = dict(parse_variant(v) for v in args.variant)
    runs: dict[str, list[dict]] = {name: [] for name in variants}
    levels_MPa = record_levels(load_scenario(args.scenario).worlds[0]) / 1e6
    if args.table_only:
        with open(args.jsonl) as f:
            for line in f:
                record = json.loads(line)
                if record["variant"] in runs and record["seed"] in args.seeds:
                    runs[record["variant"]].append(record)
        print(table(runs, levels_MPa))
        return
    with ProcessPoolExecutor(args.workers) as pool:
        futures = {pool.submit(run_one, args.scenario, overrides, seed): name
                   for seed in args.seeds for name, overrides in variants.items()}
        for future, name in futures.items():
            record = {"variant": name, **future.result()}
            runs[name].append(record)
            print(json.dumps(record), flush=True)
            if args.jsonl:
                with open(args.jsonl, "a") as f:
                    f.write(json.dumps(record) + "\n")
    print(table(runs, levels_MPa))


if __name__ == "__main__":
    main()
