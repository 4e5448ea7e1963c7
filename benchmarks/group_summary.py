"""Per world of calibration-group runs: breakage onset, particle count at each recorded
stress, and the breaker's cost (paper Fig. 4-7 as a table).

    python benchmarks/group_summary.py RUN_DIR [RUN_DIR ...]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from warpdem.results import read_curves


def summary(run_dir: Path) -> str:
    run = json.loads((run_dir / "run.json").read_text())
    c = read_curves(run_dir / "curves.csv")
    levels = np.unique(np.round(c["stress_MPa"] / 5.0) * 5.0)
    lines = [f"## {run_dir.name}: {run['device']}, {run['steps']} steps, {run['wall_time_s']:.0f} s wall, "
             f"{run['breakage_events']} cuts, breaker {run['breaker_wall_time_s']:.1f} s "
             f"({100 * run['breaker_wall_time_s'] / run['wall_time_s']:.1f} % of wall, "
             f"{1e3 * run['breaker_wall_time_s'] / max(run['breakage_events'], 1):.1f} ms per cut)", "",
             "| world | status | onset (MPa) | " + " | ".join(f"N at {lv:g}" for lv in levels) + " | Br last |",
             "|---|---|---|" + "---|" * len(levels) + "---|"]
    for w, name in enumerate(run["world_names"]):
        sel = c["world"] == w
        stress, count = c["stress_MPa"][sel], c["particle_count"][sel]
        broke = np.flatnonzero(count > count[0])
        onset = f"{stress[broke[0] - 1]:.1f}-{stress[broke[0]]:.1f}" if len(broke) else "none"
        at = {round(s / 5.0) * 5.0: n for s, n in zip(stress, count)}
        cells = " | ".join(str(at.get(lv, "")) for lv in levels)
        lines.append(f"| {name} | {run['worlds'][w]['status']} | {onset} | {cells} | {c['relative_breakage'][sel][-1]:.3f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print("\n\n".join(summary(Path(d)) for d in sys.argv[1:]))
