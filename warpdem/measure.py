"""Measurements of a packing at a recorded stress: PSD, Hardin's relative breakage, generations.

Plain functions on arrays: equivalent diameters (m), masses (kg), generations.
"""
from __future__ import annotations

import numpy as np


def percent_finer(diameters_m: np.ndarray, masses_kg: np.ndarray, sizes_m: np.ndarray) -> np.ndarray:
    """Cumulative PSD: mass % of grains with equivalent diameter <= each size."""
    order = np.argsort(diameters_m)
    d, cum = diameters_m[order], np.cumsum(masses_kg[order])
    idx = np.searchsorted(d, sizes_m, side="right")
    finer = np.where(idx > 0, cum[np.maximum(idx - 1, 0)], 0.0)
    return 100.0 * finer / cum[-1]


def sieve_sizes(diameters_m: np.ndarray, cutoff_m: float, count: int) -> np.ndarray:
    """``count`` sieve sizes (m), log-spaced from the cut-off (no fragment is smaller) to the
    largest grain; from the smallest grain where none is over the cut-off (then none ever
    breaks). Clipped to that range: geomspace over one size gives sizes a rounding below it,
    finer than every grain, so that a sample of one size read 0 % finer at its own size."""
    low = cutoff_m if cutoff_m < diameters_m.max() else diameters_m.min()
    return np.clip(np.geomspace(low, diameters_m.max(), count), low, diameters_m.max())


def breakage_potential(diameters_m: np.ndarray, masses_kg: np.ndarray, cutoff_m: float) -> float:
    """Hardin's breakage potential: the area between the PSD curve and 100 % finer, on the
    (log10 d, fraction finer) plane, from the cut-off size up. For a PSD made of grains this
    integral is exact: sum of mass fraction x log10(D / cutoff) over grains above the cut-off."""
    fraction = masses_kg / masses_kg.sum()
    return float(np.sum(fraction * np.maximum(np.log10(diameters_m / cutoff_m), 0.0)))


def relative_breakage(initial_potential: float, diameters_m: np.ndarray, masses_kg: np.ndarray, cutoff_m: float) -> float:
    """Hardin's Br = Bt / Bp: the area lost between the initial and current PSD over the initial
    breakage potential (0: unchanged, 1: everything below the cut-off). 0 where no grain was
    above the cut-off to start with: with no potential there is nothing to lose (a grain under
    twice the cut-off is never cut)."""
    if initial_potential <= 0.0:
        return 0.0
    return 1.0 - breakage_potential(diameters_m, masses_kg, cutoff_m) / initial_potential


def generation_counts(generations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(generation, number of grains) for every generation present, 0 = never cut."""
    values, counts = np.unique(generations, return_counts=True)
    return values, counts
