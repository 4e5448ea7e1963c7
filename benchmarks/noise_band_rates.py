"""How often compare calls a model that lacks nothing "beyond the noise", with chi-square's band
and with the simulated one (``Comparison.noise_band``), when the model's scatter s is estimated
from R replicas: data sets of 20 porosity points, each one more realisation of the model (its
scatter independent from level to level) plus the measurement noise sigma, no simulation.

    python benchmarks/noise_band_rates.py --scatter-over-sigma 2 10 --replicas 2 3 4 10 --data-sets 400
"""
from __future__ import annotations

import argparse

import numpy as np
from scipy import stats

from warpdem.compare import ModelCurves, compare
from warpdem.measurements import Measurements

STRESS_MPA = np.linspace(0.5, 10.0, 20)
SIGMA = 0.3  # % porosity


def porosity(stress_MPa: np.ndarray) -> np.ndarray:
    return 40.0 - 3.0 * np.log1p(stress_MPa)


def rates(scatter: float, replicas: int, data_sets: int, rng) -> tuple[float, float]:
    """(share beyond chi-square's band, share beyond the simulated band) of ``data_sets``."""
    n = len(STRESS_MPA)
    chi_square_hi = stats.chi2.ppf(0.975, n) / n
    beyond_chi_square = beyond_simulated = 0
    for _ in range(data_sets):
        curves = {"world": np.repeat(np.arange(replicas), n), "stress_MPa": np.tile(STRESS_MPA, replicas),
                  "porosity_percent": np.tile(porosity(STRESS_MPA), replicas) + rng.normal(0.0, scatter, replicas * n)}
        measured = porosity(STRESS_MPA) + rng.normal(0.0, scatter, n) + rng.normal(0.0, SIGMA, n)
        data = Measurements("<mc>", np.array(["porosity"] * n), STRESS_MPA, np.full(n, np.nan), measured, np.full(n, SIGMA),
                            np.array(["mc"] * n), np.arange(2, n + 2))
        c = compare(ModelCurves(curves, None, [f"r{k}" for k in range(replicas)]), data)
        beyond_chi_square += c.chi2_per_point > chi_square_hi
        beyond_simulated += not c.at_noise_level()
    return beyond_chi_square / data_sets, beyond_simulated / data_sets


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scatter-over-sigma", type=float, nargs="+", default=[2.0, 10.0])
    p.add_argument("--replicas", type=int, nargs="+", default=[2, 3, 4, 10])
    p.add_argument("--data-sets", type=int, default=400)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    rng = np.random.default_rng(args.seed)
    print("| s / sigma | replicas | beyond chi-square's band | beyond the simulated band | stated |")
    print("|---|---|---|---|---|")
    for ratio in args.scatter_over_sigma:
        for r in args.replicas:
            chi_square, simulated = rates(ratio * SIGMA, r, args.data_sets, rng)
            print(f"| {ratio:g} | {r} | {100 * chi_square:.1f} % | {100 * simulated:.1f} % | 2.5 % |")


if __name__ == "__main__":
    main()
