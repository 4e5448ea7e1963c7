"""Measurements made by the model itself, with Gaussian noise: for testing the diagnosis
workflow on data whose cause is known (hidden-effect tests), and for planning experiments
(which observables, at which stresses, with what precision, would tell two effects apart).
"""
from __future__ import annotations

import csv
import io

import numpy as np

from .compare import ModelCurves
from .measurements import FRACTIONS, Measurements

# 1-sigma noise per observable, in its unit: typical of oedometer tests and sieving
DEFAULT_SIGMA = {
    "porosity": 0.3,
    "axial_strain": 0.002,
    "particle_count": 2.0,
    "broken_fraction": 0.02,
    "relative_breakage": 0.005,
    "psd_percent_finer": 1.0,
    "bottom_to_platen_stress_ratio": 0.02,
}


def synthetic_measurements(model: ModelCurves, world: int, stresses_MPa, sigma: dict | None = None,
                           psd_sizes_mm=(), psd_stress_MPa: float | None = None, seed: int = 0,
                           source: str = "synthetic") -> Measurements:
    """Values of ``model``'s ``world`` at ``stresses_MPa`` for every observable in ``sigma``
    (default ``DEFAULT_SIGMA``), plus the PSD at ``psd_sizes_mm`` (mm) and ``psd_stress_MPa`` (MPa, one
    stress or several; default: the last stress), each with noise of that sigma added. Noisy percentages are clipped to
    0-100, fractions to 0-1, and a noisy PSD is made non-decreasing, as a real one is (and as
    the measurement reader demands). That biases a point next to a bound, its sigma unchanged:
    broken_fraction at 0 reads mean z -0.40 and chi2/n 0.5 against the true model, a PSD's
    empty sieves down to z -1.0, all towards breakage's signature; a real laboratory's value at
    a bound carries the same bias. diagnose's null check does not clip."""
    sigma = dict(DEFAULT_SIGMA if sigma is None else sigma)
    rng = np.random.default_rng(seed)
    stresses = np.asarray(stresses_MPa, dtype=float)
    names, stress, diameter, value, err = [], [], [], [], []
    for name, s in sigma.items():
        if name == "psd_percent_finer":
            continue
        v = model.values(name, stresses, np.full(len(stresses), np.nan), [world])[0]
        if not np.isfinite(v).all():  # outside the stresses the world recorded: no value to measure
            outside = ", ".join(f"{x:g}" for x in stresses[~np.isfinite(v)])
            raise ValueError(f"synthetic measurements: {name} of world {model.world_names[world]!r} has no value at {outside} MPa"
                             " (outside the stresses it recorded)")
        v = v + rng.normal(0.0, s, len(v))
        if name in FRACTIONS:
            v = np.clip(v, 0.0, 1.0)
        names += [name] * len(v)
        stress += list(stresses)
        diameter += [np.nan] * len(v)
        value += list(v)
        err += [s] * len(v)
    if len(psd_sizes_mm) and "psd_percent_finer" in sigma:
        d = np.sort(np.asarray(psd_sizes_mm, dtype=float))
        for at in np.atleast_1d(stresses[-1] if psd_stress_MPa is None else psd_stress_MPa).astype(float):
            v = model.values("psd_percent_finer", np.full(len(d), at), d, [world])[0]
            if not np.isfinite(v).all():
                raise ValueError(f"synthetic measurements: psd_percent_finer of world {model.world_names[world]!r} has no value at"
                                 f" {at:g} MPa (outside the stresses it recorded)")
            v = np.maximum.accumulate(np.clip(v + rng.normal(0.0, sigma["psd_percent_finer"], len(d)), 0.0, 100.0))
            names += ["psd_percent_finer"] * len(d)
            stress += [at] * len(d)
            diameter += list(d)
            value += list(v)
            err += [sigma["psd_percent_finer"]] * len(d)
    n = len(value)
    return Measurements(
        "<synthetic>", np.array(names), np.array(stress), np.array(diameter), np.array(value), np.array(err),
        np.array([source] * n), np.arange(2, n + 2),
    )


def measurements_csv(m: Measurements) -> str:
    """The tidy CSV of ``m`` (for writing a synthetic data set to a file); a source with a comma
    is quoted (csv's rules, as load_measurements reads them)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["observable", "stress_MPa", "diameter_mm", "value", "sigma", "source"])
    for o, s, d, v, e, src in zip(m.observable, m.stress_MPa, m.diameter_mm, m.value, m.sigma, m.source):
        writer.writerow([o, f"{s:g}", "" if np.isnan(d) else f"{d:g}", f"{v:.8g}", f"{e:g}", src])
    return out.getvalue()
