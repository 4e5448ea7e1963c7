"""PSD, Hardin relative breakage and generations against hand-computed values."""
from types import SimpleNamespace

import numpy as np
import pytest

from warpdem.compaction import record_levels
from warpdem.measure import breakage_potential, generation_counts, percent_finer, relative_breakage, sieve_sizes

MM = 1e-3


def test_percent_finer():
    d = np.array([0.2, 0.4, 0.6]) * MM
    m = np.array([1.0, 2.0, 1.0])
    np.testing.assert_allclose(percent_finer(d, m, np.array([0.1, 0.2, 0.5, 0.6, 1.0]) * MM), [0, 25, 75, 100, 100])


@pytest.mark.parametrize("diameters_mm, cutoff_mm", [([0.5] * 3, 0.15), ([0.5] * 3, 0.5), ([0.5] * 3, 1.0), ([0.1, 0.12], 0.15)])
def test_sieves_span_the_grains_and_read_100_percent_at_the_largest(diameters_mm, cutoff_mm):
    """16 sieves from the cut-off (or, none over it, the smallest grain) to the largest grain:
    none outside that range, increasing, and every grain finer than the last; a sample of one
    size reads 100 % finer at every sieve of its size (it read 0 % at all but the ends)."""
    d = np.array(diameters_mm) * MM
    sizes = sieve_sizes(d, cutoff_mm * MM, 16)
    low = cutoff_mm * MM if cutoff_mm * MM < d.max() else d.min()
    assert len(sizes) == 16 and sizes[0] == low and sizes[-1] == d.max() and (np.diff(sizes) >= 0).all()
    finer = percent_finer(d, np.ones(len(d)), sizes)
    assert finer[-1] == 100.0
    if low == d.max():  # one size at or under the cut-off: every sieve at that size
        assert (finer == 100.0).all()


def test_relative_breakage_zero_for_unchanged_psd(rng):
    d = rng.uniform(0.6, 0.71, 500) * MM
    m = 2650 * np.pi / 6 * d**3
    b0 = breakage_potential(d, m, 0.15 * MM)
    assert relative_breakage(b0, d, m, 0.15 * MM) == 0.0
    assert relative_breakage(b0, d[::-1], m[::-1], 0.15 * MM) == pytest.approx(0.0, abs=1e-15)


def test_relative_breakage_hand_computed():
    """One 1 mm grain split into two halves of equal mass whose diameter is 0.5 mm (cut-off
    0.15 mm): Bp0 = log10(1/0.15), Bp = log10(0.5/0.15), Br = 1 - Bp/Bp0 = 0.36536."""
    b0 = breakage_potential(np.array([1.0 * MM]), np.array([1.0]), 0.15 * MM)
    assert b0 == pytest.approx(np.log10(1 / 0.15))
    br = relative_breakage(b0, np.array([0.5, 0.5]) * MM, np.array([0.5, 0.5]), 0.15 * MM)
    assert br == pytest.approx(1 - np.log10(0.5 / 0.15) / np.log10(1 / 0.15), rel=1e-12)
    assert br == pytest.approx(0.36536, abs=1e-5)


def test_relative_breakage_is_zero_where_no_grain_is_over_the_cut_off(rng):
    """A fine sand all under the 0.15 mm cut-off has no breakage potential (and none of its
    grains is ever cut): Br is 0, not a division by zero."""
    d = rng.uniform(0.10, 0.14, 50) * MM
    m = 2650 * np.pi / 6 * d**3
    b0 = breakage_potential(d, m, 0.15 * MM)
    assert b0 == 0.0 and relative_breakage(b0, d, m, 0.15 * MM) == 0.0


@pytest.mark.parametrize("initial, target, every, expected", [
    (0.1, 0.3, 0.1, [0.1, 0.2, 0.3]),  # 3 x 0.1 is 0.30000000000000004 unrounded: a fourth level
    (0.3, 0.7, 0.1, [0.3, 0.4, 0.5, 0.6, 0.7]),
    (0.1, 50.0, 2.5, [0.1, *np.arange(1, 21) * 2.5]),
])
def test_recorded_levels_are_each_stress_once(initial, target, every, expected):
    world = SimpleNamespace(loading=SimpleNamespace(initial_stress_MPa=initial, target_stress_MPa=target, record_every_MPa=every))
    np.testing.assert_allclose(record_levels(world), np.array(expected) * 1e6, rtol=1e-12)


def test_breakage_potential_is_the_area_on_the_log_plot(rng):
    """The closed form equals a direct numerical integration of (100 - % finer) over log10 d."""
    d = np.exp(rng.normal(np.log(0.5e-3), 0.4, 300))
    m = rng.uniform(0.5, 1.5, 300)
    cutoff = 0.15e-3
    logd = np.linspace(np.log10(cutoff), np.log10(d.max()) + 0.01, 200001)
    area = np.trapezoid(1.0 - percent_finer(d, m, 10**logd) / 100.0, logd)
    assert breakage_potential(d, m, cutoff) == pytest.approx(area, rel=1e-4)


def test_generation_counts():
    g, n = generation_counts(np.array([0, 0, 1, 2, 1, 0, 3]))
    assert g.tolist() == [0, 1, 2, 3] and n.tolist() == [3, 2, 1, 1]
