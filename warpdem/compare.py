"""Model against measurements: residuals, z-scores, misfit per observable and stress range, and
where the model fails.

At every measured point the model is interpolated linearly in stress between its recorded
levels (and, for the PSD, linearly in log diameter between its sieve sizes). Several worlds of
one run can be replicas (same parameters, different packing seeds): their mean is the model
and their standard deviation s its own scatter, combined with the measurement's sigma,

    z = (model - measured) / sqrt(sigma^2 + s^2 (1 + 1/R)),   chi2 = sum z^2,

for R replicas: the measured sample is one more realisation (s^2) and the model is the mean of
only R of them (s^2 / R more). This is the variance of a new draw about a sample mean (the
prediction interval of a normal sample); at R = 3 the mean's own part is a third of the
scatter, which the misfit had left out. With one world there is no s: the model's own scatter
is not counted at all, and the report says so.

chi2 counts every point as independent, and measured points are not: a cumulative PSD carries
one sieve's mass error into every larger size, and one sample's porosity is high or low at
every stress together. So n overstates the independent points, and chi2/n of a good model
strays beyond a band more often than its level says; the noise band (``Comparison.noise_band``,
simulated where s rests on few replicas) takes the points as independent too, and says so.

"Where it fails" lists the runs of consecutive points (in stress, and in size for the PSD)
with |z| > 2, with the sign: the model too high or too low.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from scipy import stats

from .measurements import Measurements
from .replicas import REPLICA_FIELDS, flat_fields

DEFAULT_RANGES_MPA = (0.0, 8.0, 30.0)  # the paper's stages: rearrangement, weak, strong breakage
FAIL_Z = 2.0
# Hardin's (1985) breakage potential counts from the No. 200 sieve, 0.074 mm; the model's from
# its finest fragment ([breakage] min_fragment_diameter_mm), so their Br differ for one PSD
HARDIN_CUTOFF_MM = 0.074
SIZE_RTOL = 1e-6  # a sieve this near the model's smallest or largest is inside its range (psd.csv's digits)
# data sets simulated for the noise band with replicas: its 97.5 % quantile to 2 % from seed to
# seed at 3 replicas (3.6 % at 4,000: z's tails are Student's at 2 degrees of freedom), 1 % at 10
NOISE_DRAWS = 16000
NOISE_CHUNK = 500  # data sets drawn at a time: noise_chi2's memory is a few arrays of NOISE_CHUNK x n
NOISE_SEED = 20261219
NOISE_AND_SCATTER = "the measurement noise and the replicas' scatter"

# observable -> its values from the curves.csv columns (which an older run may lack: CURVE_NEEDS)
CURVE_OBSERVABLES = {
    "porosity": lambda t: t["porosity_percent"],
    "void_ratio": lambda t: t["void_ratio"],
    "axial_strain": lambda t: t["axial_strain"],
    "particle_count": lambda t: t["particle_count"],
    "broken_fraction": lambda t: 0.01 * t["broken_percent"],
    "relative_breakage": lambda t: t["relative_breakage"],
    "bottom_to_platen_stress_ratio": lambda t: t["bottom_stress_MPa"] / t["platen_stress_MPa"],
}
CURVE_NEEDS = {"porosity": ("porosity_percent",), "broken_fraction": ("broken_percent",),
               "bottom_to_platen_stress_ratio": ("bottom_stress_MPa", "platen_stress_MPa")}


class CompareError(ValueError):
    pass


@dataclass
class ModelCurves:
    """What a run recorded, per world: curves, PSD and (when present) pore tables."""

    curves: dict[str, np.ndarray]
    psd: dict[str, np.ndarray] | None  # None: the run has no psd.csv
    world_names: list[str]
    pores: dict[str, np.ndarray] | None = None
    source: str = "this run"  # what errors name: the run directory, where it was read from one
    resolved: list[dict | None] | None = None  # per world: its resolved scenario (run.json), where read from a run

    @classmethod
    def from_run_dir(cls, run_dir) -> ModelCurves:
        """A run directory's tables, checked as ``warpdem report`` reads them (``RunDirError``
        naming the missing or bad file)."""
        from .rundir import load_run_dir

        run = load_run_dir(run_dir)
        return cls(run.curves, run.psd, run.world_names, run.pores, str(run.path), run.resolved)

    @classmethod
    def from_result(cls, result) -> ModelCurves:
        return cls(result.curves, result.psd, list(result.world_names), getattr(result, "pores", None))

    def values(self, observable: str, stress_MPa: np.ndarray, diameter_mm: np.ndarray, worlds) -> np.ndarray:
        """Model values (len(worlds), n points); nan outside a world's recorded stresses."""
        out = np.full((len(worlds), len(stress_MPa)), np.nan)
        observable = str(observable)  # a numpy string would print as np.str_('...') in the errors
        if observable in CURVE_OBSERVABLES:
            missing = [c for c in CURVE_NEEDS.get(observable, (observable,)) if c not in self.curves]
            if missing:
                raise CompareError(f"observable {observable} needs curves.csv column(s) {', '.join(missing)},"
                                   f" which {self.source} does not have")
            table = {"world": self.curves["world"], "stress_MPa": self.curves["stress_MPa"],
                     observable: CURVE_OBSERVABLES[observable](self.curves)}
        for i, w in enumerate(worlds):
            if observable in CURVE_OBSERVABLES:
                out[i] = _interp_stress(table, w, observable, stress_MPa)
            elif observable == "psd_percent_finer":
                if self.psd is None:
                    raise CompareError(f"observable {observable} needs the size distribution (psd.csv), which {self.source} does not have")
                out[i] = self._psd(w, stress_MPa, diameter_mm)
            elif self.pores is not None and observable in self.pores:
                out[i] = _interp_stress(self.pores, w, observable, stress_MPa)
            elif self.pores is not None:
                raise CompareError(f"observable {observable}: the pores.csv of {self.source} has no such column"
                                   + (" (extracted with --no-permeability?)" if observable == "permeability_m2" else ""))
            else:
                how = f": `warpdem pores {self.source}` extracts it from the run's snapshots" if self.source != "this run" else ""
                raise CompareError(f"observable {observable} needs the pore analysis (pores.csv), which {self.source} does not have{how}")
        return out

    def psd_sizes_mm(self, worlds) -> tuple[float, float] | None:
        """The sieve sizes (mm) every one of ``worlds`` recorded its PSD between: from the
        cut-off, [breakage] min_fragment_diameter_mm (no fragment is finer), to its largest grain
        (``measure.sieve_sizes``); None where the run has no PSD. Outside, the model's 0 % and
        100 % are so by construction, whatever its parameters."""
        if self.psd is None or not len(self.psd.get("diameter_mm", ())):
            return None
        sel = np.isin(self.psd["world"], list(worlds))
        if not sel.any():
            return None
        d, w = self.psd["diameter_mm"][sel], self.psd["world"][sel]
        lows, highs = zip(*((d[w == k].min(), d[w == k].max()) for k in np.unique(w)))
        return float(max(lows)), float(min(highs))

    def breakage_cutoff(self, worlds) -> tuple[float, float] | tuple[None, None]:
        """(cut-off, ratio): the lower size (mm) the model's relative_breakage counts from,
        [breakage] min_fragment_diameter_mm (run.json, else psd.csv's finest sieve), and the
        factor that makes its Br Hardin's, counted from HARDIN_CUTOFF_MM, for the first world's
        initial grading: Bp(c) / (Bp(c) + log10(c / 0.074)). Exact where no mass is finer than c,
        as no fragment is: the lost area Bt is the same from either cut-off, and the potential
        gains the decades from 0.074 mm to c whole. Bp(c) is integrated over psd.csv's sieves at
        the first level. (None, None) without a PSD."""
        sizes = self.psd_sizes_mm(worlds)
        if sizes is None:
            return None, None
        resolved = None if self.resolved is None else self.resolved[list(worlds)[0]]
        cutoff = float(resolved["breakage"]["min_fragment_diameter_mm"]) if resolved and "breakage" in resolved else sizes[0]
        w = list(worlds)[0]
        sel = self.psd["world"] == w
        first = sel & (self.psd["stress_MPa"] == self.psd["stress_MPa"][sel].min())
        sieves, index = np.unique(self.psd["diameter_mm"][first], return_index=True)
        coarser = 1.0 - 0.01 * self.psd["percent_finer"][first][index]
        keep = sieves >= cutoff * (1.0 - SIZE_RTOL)
        potential = 0.0
        if keep.sum() > 1:  # the area above the curve, trapezoids in log10 d, from the cut-off to the first sieve kept
            sieves, coarser = sieves[keep], coarser[keep]
            potential = float(np.sum(0.5 * (coarser[1:] + coarser[:-1]) * np.diff(np.log10(sieves)))
                              + coarser[0] * np.log10(sieves[0] / cutoff))
        extra = np.log10(cutoff / HARDIN_CUTOFF_MM)
        return cutoff, (potential / (potential + extra) if potential + extra > 0 else None)

    def _psd_levels(self, world: int) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
        """``world``'s recorded stresses (MPa) and at each its (sieves mm, % finer), the sieves
        ascending: levels passed in one check share a stress and write its sieves twice, read once."""
        sel = self.psd["world"] == world
        levels = np.unique(self.psd["stress_MPa"][sel])
        curves = []
        for s in levels:
            at = sel & (self.psd["stress_MPa"] == s)
            sieves, first = np.unique(self.psd["diameter_mm"][at], return_index=True)
            curves.append((sieves, self.psd["percent_finer"][at][first]))
        return levels, curves

    @staticmethod
    def _across_stress(levels: np.ndarray, at_size: np.ndarray, stress_MPa) -> np.ndarray:
        """``at_size`` (a row per recorded level, a column per point) at each point's stress,
        linear between levels; nan outside them."""
        if len(levels) == 0:
            return np.full(len(stress_MPa), np.nan)
        out = np.array([np.interp(s, levels, at_size[:, j]) for j, s in enumerate(stress_MPa)])
        out[(stress_MPa < levels[0]) | (stress_MPa > levels[-1])] = np.nan
        return out

    def _psd(self, world: int, stress_MPa, diameter_mm) -> np.ndarray:
        """% finer of ``world`` at the measured sizes and stresses: linear in log size between
        its sieves, then linear in stress."""
        levels, curves = self._psd_levels(world)
        log_d = np.log(diameter_mm)
        at_size = np.array([np.interp(log_d, np.log(sieves), finer, left=0.0, right=100.0) for sieves, finer in curves])
        return self._across_stress(levels, at_size, stress_MPa)

    def _psd_step(self, world: int, stress_MPa, diameter_mm) -> np.ndarray:
        """The width (% by mass) of the step between ``world``'s two recorded sieves around each
        measured size, which its true % finer lies within (0 on a sieve), linear in stress."""
        levels, curves = self._psd_levels(world)
        at_size = []
        for sieves, finer in curves:
            above = np.clip(np.searchsorted(sieves, diameter_mm, side="left"), 0, len(sieves) - 1)
            below = np.clip(np.searchsorted(sieves, diameter_mm, side="right") - 1, 0, len(sieves) - 1)
            on_sieve = np.isclose(diameter_mm, sieves[below], rtol=SIZE_RTOL, atol=0.0) | np.isclose(
                diameter_mm, sieves[above], rtol=SIZE_RTOL, atol=0.0)
            at_size.append(np.where(on_sieve, 0.0, finer[above] - finer[below]))
        return self._across_stress(levels, np.array(at_size), stress_MPa)

    def psd_resolution(self, stress_MPa, diameter_mm, worlds) -> np.ndarray:
        """The 1-sigma (% by mass) of the model's % finer at sizes between its recorded sieves,
        (len(worlds), n): psd.csv holds PSD_SIZES sieves a level, and between two of them the
        true % finer is anywhere in the step they bracket; taken as uniform there, its sd is the
        step / sqrt(12) (0 on a sieve). Without it, a 40-grain cup of 0.60-0.71 mm grains read
        11.9 % finer at 0.6 mm where no grain is (its sieves 0.575 and 0.638 mm read 0 and 34 %):
        12 sigmas of a sieving's 1 %, all of it the interpolation's."""
        return np.array([self._psd_step(w, stress_MPa, diameter_mm) for w in worlds]) / np.sqrt(12.0)


def _interp_stress(table, world: int, column: str, stress_MPa) -> np.ndarray:
    sel = table["world"] == world
    x, y = table["stress_MPa"][sel], table[column][sel].astype(float)
    if len(x) == 0:
        return np.full(len(stress_MPa), np.nan)
    order = np.argsort(x)
    x, y = x[order], y[order]
    out = np.interp(stress_MPa, x, y)
    out[(stress_MPa < x[0]) | (stress_MPa > x[-1])] = np.nan
    return out


@dataclass
class Comparison:
    """Every measured point with the model beside it, and the misfit summaries."""

    points: dict[str, np.ndarray]  # POINT_COLUMNS and scale (z's denominator)
    summary: list[dict]  # per observable and stress range
    failures: list[dict]  # runs of |z| > 2
    outside: list[int] = field(default_factory=list)  # CSV lines outside the model's stress range
    # CSV lines of PSD points at sieve sizes beyond the model's (ModelCurves.psd_sizes_mm), not
    # compared: finer than its finest fragment, coarser than its largest grain
    finer: list[int] = field(default_factory=list)
    coarser: list[int] = field(default_factory=list)
    coarser_below_100: list[int] = field(default_factory=list)  # ... of those, measured below 100 % by over FAIL_Z sigma
    psd_sizes_mm: tuple | None = None  # the model's sieve range (mm), where a PSD is compared
    # where relative_breakage is compared: the model's Br cut-off (mm) and, for its initial
    # grading, its Br times this is Hardin's at HARDIN_CUTOFF_MM (see breakage_cutoff_text)
    br_cutoff_mm: float | None = None
    br_to_hardin: float | None = None
    ranges_MPa: tuple = DEFAULT_RANGES_MPA
    worlds: list[str] = field(default_factory=list)
    # fields in which the worlds compared as replicas differ beyond their seeds ("field: a / b")
    not_replicas: list[str] = field(default_factory=list)
    replicas: int = 1  # the model worlds whose mean and scatter the points hold
    fitted: int = 0  # parameters fitted to these points (calibrate's after): the band's degrees of freedom are n - fitted

    @property
    def chi2(self) -> float:
        return float(np.sum(self.points["z"] ** 2))

    @property
    def n(self) -> int:
        return len(self.points["z"])

    @property
    def chi2_per_point(self) -> float:
        return self.chi2 / self.n if self.n else float("nan")

    def noise_band(self, level: float = 0.95) -> tuple[float, float]:
        """Range of chi2/n a model that lacks nothing gives at ``level`` (two-sided), the points
        taken as independent.

        With one world (or no scatter) that is chi-square with n - ``fitted`` degrees of
        freedom. With R replicas, s at each point is estimated from them (R - 1 degrees of
        freedom), so z is no normal deviate: where s dominates sigma it is Student's t with R -
        1, whose square has no finite mean at R = 3, and chi-square's band would call a correct
        model wrong half of the time or more (20 points, s = 2 sigma, R = 3: 48 %; s = 10
        sigma: 82 %). The band is then simulated (``noise_chi2``). What it still leaves out is
        the correlation of the model's scatter across stresses (a packing denser than another
        is denser at every stress): diagnose asks its replicas for that (NullCheck)."""
        if not self.simulated:
            return self.chi_square_band(level)
        # times (n - fitted) / n for parameters fitted to these points (set after the draws)
        lo, hi = np.quantile(self.noise_chi2, [(1 - level) / 2, (1 + level) / 2]) * (max(self.n - self.fitted, 1) / self.n)
        return lo / self.n, hi / self.n

    def chi_square_band(self, level: float = 0.95) -> tuple[float, float]:
        """Range of chi2/n that the measurements' noise alone gives at ``level`` (chi-square with
        n - ``fitted`` degrees of freedom): the band of a model without scatter of its own.
        diagnose's first test (a misfit within it needs no effect); beyond it, the null check
        decides what the model's scatter explains."""
        lo, hi = stats.chi2.ppf([(1 - level) / 2, (1 + level) / 2], max(self.n - self.fitted, 1))
        return lo / self.n, hi / self.n

    def noise_place(self, level: float = 0.95) -> str:
        """Where chi2/n lies against the band: "above" its upper end, "below" its lower end
        (``below_noise_level``), or "within"."""
        return "above" if not self.at_noise_level(level) else "below" if self.below_noise_level(level) else "within"

    def below_noise_level(self, level: float = 0.95) -> bool:
        """Whether chi2/n is below the band's lower end: closer than the noise the sigmas state
        lets a model be, so they (or the model's scatter, or its PSD resolution) are overstated,
        or the points are fewer independent ones than they look."""
        return self.chi2_per_point < self.noise_band(level)[0]

    def at_noise_level(self, level: float = 0.95) -> bool:
        """Whether chi2/n is at or below the band's upper end: the (1 + level) / 2 quantile, so a
        model that lacks nothing is called beyond the noise at (1 - level) / 2 (2.5 %)."""
        return self.chi2_per_point <= self.noise_band(level)[1]

    @property
    def simulated(self) -> bool:
        """Whether the band is simulated: replicas with a scatter."""
        return self.replicas > 1 and bool(np.any(self.points["model_sigma"] > 0))

    @cached_property
    def noise_chi2(self) -> np.ndarray:
        """chi2 of NOISE_DRAWS data sets a model that lacks nothing gives here (a parametric
        bootstrap): at each point the measurement one draw of N(0, sigma^2 + s^2) and the model
        the mean of R draws of N(0, s^2), s this comparison's replica scatter, scored as
        ``compare`` scores (s estimated from the R draws, ``residual_sigma``). Drawn from
        NOISE_SEED: a comparison's band is reproducible.

        The R draws' mean and s.d. are drawn as what they are, independent N(0, s^2 / R) and s
        sqrt(chi2(R - 1) / (R - 1)) (Cochran), and NOISE_CHUNK data sets at a time: the memory is
        a few arrays of NOISE_CHUNK x n, not R x NOISE_DRAWS x n (several hundred MB for a dense
        PSD at 10 replicas)."""
        rng = np.random.default_rng(NOISE_SEED)
        sigma, scatter, r = self.points["sigma"], self.points["model_sigma"], self.replicas
        # the PSD's interpolation error, drawn as part of the measurement's: a fixed error of sd r
        sigma = np.sqrt(sigma**2 + self.points.get("model_resolution", np.zeros_like(sigma)) ** 2)
        chi2 = np.empty(NOISE_DRAWS)
        for start in range(0, NOISE_DRAWS, NOISE_CHUNK):
            draws = (min(NOISE_CHUNK, NOISE_DRAWS - start), len(sigma))
            measured = rng.normal(0.0, np.sqrt(sigma**2 + scatter**2), draws)
            model_mean = rng.normal(0.0, 1.0, draws) * scatter / np.sqrt(r)
            model_sd = scatter * np.sqrt(rng.chisquare(r - 1, draws) / (r - 1))
            z = (model_mean - measured) / residual_sigma(sigma, model_sd, r)
            chi2[start:start + draws[0]] = np.sum(z**2, axis=1)
        return chi2


def compare(model: ModelCurves, data: Measurements, worlds=None, ranges_MPa=DEFAULT_RANGES_MPA) -> Comparison:
    """Residuals and misfit of ``model`` (its ``worlds``, indices; default all, as replicas)."""
    worlds = list(range(len(model.world_names))) if worlds is None else list(worlds)
    if not worlds:
        raise CompareError("no model world to compare")
    # a world without a row (one that failed before its first level: its status in run.json)
    # makes every point's mean nan, said below as "no point within the stresses recorded"
    recorded = np.asarray(model.curves.get("world", []))
    empty = [model.world_names[w] for w in worlds if not np.any(recorded == w)]
    if empty:
        others = [model.world_names[w] for w in worlds if model.world_names[w] not in empty]
        raise CompareError(f"{model.source}: world {', '.join(map(repr, empty))} recorded no level (a failed world: its status"
                           " in run.json says why)" + (f"; compare the others with --world {' --world '.join(others)}" if others else ""))
    mean = np.full(len(data), np.nan)
    spread = np.zeros(len(data))
    resolution = np.zeros(len(data))  # the model's PSD between its sieves (ModelCurves.psd_resolution)
    for name in np.unique(data.observable):
        rows = np.flatnonzero(data.observable == name)
        values = model.values(name, data.stress_MPa[rows], data.diameter_mm[rows], worlds)
        mean[rows] = values.mean(axis=0)
        spread[rows] = values.std(axis=0, ddof=1) if len(worlds) > 1 else 0.0
        if name == "psd_percent_finer":
            resolution[rows] = np.nan_to_num(model.psd_resolution(data.stress_MPa[rows], data.diameter_mm[rows], worlds).mean(axis=0))
    # PSD points beyond the model's sieve range: below its cut-off no fragment can be (its 0 %
    # there is its resolution: a sand's silt would be scored as breakage missing, whatever the
    # model does), above its largest grain every world reads 100 % (a point no parameter moves,
    # which only dilutes chi2/n). Neither is scored; the report lists them.
    psd = data.observable == "psd_percent_finer"
    sizes = model.psd_sizes_mm(worlds) if psd.any() else None
    finer = coarser = np.zeros(len(data), dtype=bool)
    if sizes is not None:
        finer = psd & (data.diameter_mm < sizes[0] * (1.0 - SIZE_RTOL))
        coarser = psd & (data.diameter_mm > sizes[1] * (1.0 + SIZE_RTOL))
    beyond_stress = ~np.isfinite(mean)
    inside = ~beyond_stress & ~finer & ~coarser
    if not inside.any() and (finer | coarser).any():
        raise CompareError(f"{data.path}: every measured point within the model's stresses is a PSD point beyond its sieve sizes"
                           f" ({sizes[0]:.3g}-{sizes[1]:.3g} mm, in {model.source}): nothing to compare")
    if not inside.any():
        recorded = np.isin(model.curves["world"], worlds)
        held = stress_span(model.curves["stress_MPa"][recorded]) if recorded.any() else "no level"
        raise CompareError(f"{data.path}: no measured point lies within the stresses the model recorded ({held}, in {model.source});"
                           f" the measurements are at {stress_span(data.stress_MPa)}")
    kept = data.select(inside)
    mean, spread, resolution = mean[inside], spread[inside], resolution[inside]
    residual = mean - kept.value
    scale = residual_sigma(kept.sigma, spread, len(worlds), resolution)
    z = residual / scale
    points = {
        "observable": kept.observable, "stress_MPa": kept.stress_MPa, "diameter_mm": kept.diameter_mm,
        "measured": kept.value, "sigma": kept.sigma, "model": mean, "model_sigma": spread,
        "model_resolution": resolution, "residual": residual, "z": z, "line": kept.line, "source": kept.source,
        # z's denominator (residual_sigma); not a comparison.csv column (sigma, model_sigma and model_resolution are)
        "scale": scale,
    }
    return Comparison(
        points=points,
        summary=_summary(points, ranges_MPa),
        failures=_failures(points),
        outside=[int(x) for x in data.line[beyond_stress]],
        finer=[int(x) for x in data.line[finer & ~beyond_stress]],
        coarser=[int(x) for x in data.line[coarser & ~beyond_stress]],
        coarser_below_100=[int(x) for x in data.line[coarser & ~beyond_stress & (data.value < 100.0 - FAIL_Z * data.sigma)]],
        psd_sizes_mm=sizes,
        **(dict(zip(("br_cutoff_mm", "br_to_hardin"), model.breakage_cutoff(worlds))) if np.any(kept.observable == "relative_breakage")
           else {}),
        ranges_MPa=tuple(ranges_MPa),
        worlds=[model.world_names[w] for w in worlds],
        replicas=len(worlds),
        not_replicas=replica_differences(model, worlds),
    )


def replica_differences(model: ModelCurves, worlds) -> list[str]:
    """Fields, beyond REPLICA_FIELDS, in which ``worlds`` of a run differ ("breakage.enabled:
    true / false"), where their resolved scenarios are known: compared as replicas, their
    spread would count as the model's own scatter (with and without breakage averaged, the
    band is the breakage's effect)."""
    configs = [None if model.resolved is None else model.resolved[w] for w in worlds]
    if len(worlds) < 2 or any(c is None for c in configs):
        return []
    flat = [flat_fields(c) for c in configs]
    keys = sorted(set().union(*flat) - set(REPLICA_FIELDS))
    differ = [k for k in keys if len({json.dumps(f.get(k), sort_keys=True) for f in flat}) > 1]
    return [f"{k}: {' / '.join(dict.fromkeys(json.dumps(f.get(k)) for f in flat))}" for k in differ]


def residual_sigma(sigma, model_sigma, replicas: int, resolution=0.0) -> np.ndarray:
    """The 1-sigma of (mean of ``replicas`` model worlds - measured): sqrt(sigma^2 + s^2 (1 +
    1/R) + r^2), s the replicas' standard deviation (see the module doc), r the model's own PSD
    resolution between its sieves (``ModelCurves.psd_resolution``; 0 elsewhere). Used by compare
    and by every misfit diagnose and calibrate compute, so that theirs and compare's agree."""
    sigma, model_sigma = np.asarray(sigma, dtype=float), np.asarray(model_sigma, dtype=float)
    resolution = np.asarray(resolution, dtype=float)
    return np.sqrt(sigma**2 + model_sigma**2 * (1.0 + 1.0 / max(int(replicas), 1)) + resolution**2)


def stress_span(stress_MPa: np.ndarray) -> str:
    """The range of some stresses (MPa) for a message: "0.5-0.9 MPa", or "50 MPa" for one."""
    return value_range(float(stress_MPa.min()), float(stress_MPa.max()), "MPa")


def value_range(lo: float, hi: float, unit: str, spec: str = "g") -> str:
    """"lo-hi unit", or "lo unit" where they are one value (not "5-5 MPa")."""
    return f"{lo:{spec}} {unit}" if f"{lo:{spec}}" == f"{hi:{spec}}" else f"{lo:{spec}}-{hi:{spec}} {unit}"


def stress_ranges(stress_MPa: np.ndarray, ranges_MPa) -> tuple[np.ndarray, list[str]]:
    """Index of each stress's range (edges ``ranges_MPa``, the last open) and the range labels."""
    edges = np.asarray(ranges_MPa, dtype=float)
    if edges[0] > 0.0:  # stresses below the first edge get a range of their own, not the first one's label
        edges = np.r_[0.0, edges]
    labels = [f"{edges[i]:g}-{edges[i + 1]:g} MPa" for i in range(len(edges) - 1)] + [f">= {edges[-1]:g} MPa"]
    return np.clip(np.searchsorted(edges, stress_MPa, side="right") - 1, 0, len(edges) - 1), labels


def _summary(points, ranges_MPa) -> list[dict]:
    index, labels = stress_ranges(points["stress_MPa"], ranges_MPa)
    total = float(np.sum(points["z"] ** 2))
    rows = []
    for name in np.unique(points["observable"]):
        of_name = points["observable"] == name
        for label, sel in [("all", of_name)] + [(labels[i], of_name & (index == i)) for i in range(len(labels))]:
            if not sel.any():
                continue
            z = points["z"][sel]
            rows.append({
                "observable": str(name), "stress_range": label, "n": int(sel.sum()),
                "chi2": float(np.sum(z**2)), "chi2_per_point": float(np.mean(z**2)),
                "chi2_share_percent": float(100.0 * np.sum(z**2) / total) if total > 0 else 0.0,
                "mean_z": float(np.mean(z)), "max_abs_z": float(np.max(np.abs(z))),
            })
    return rows


def _failures(points) -> list[dict]:
    """Consecutive points (by stress, then size) of one observable with |z| > 2 and one sign."""
    out = []
    for name in np.unique(points["observable"]):
        rows = np.flatnonzero(points["observable"] == name)
        rows = rows[np.lexsort((points["diameter_mm"][rows], points["stress_MPa"][rows]))]
        run: list[int] = []
        for r in list(rows) + [-1]:
            z = points["z"][r] if r >= 0 else 0.0
            failing = abs(z) > FAIL_Z
            if run and (not failing or np.sign(z) != np.sign(points["z"][run[0]])):
                out.append(_failure(points, name, run))
                run = []
            if failing:
                run.append(r)
    return out


def _failure(points, name, run) -> dict:
    stress, d, z = points["stress_MPa"][run], points["diameter_mm"][run], points["z"][run]
    item = {
        "observable": str(name), "stress_from_MPa": float(stress.min()), "stress_to_MPa": float(stress.max()),
        "points": len(run), "mean_z": float(z.mean()), "model": "too high" if z.mean() > 0 else "too low",
    }
    if np.isfinite(d).any():
        item["diameter_from_mm"], item["diameter_to_mm"] = float(np.nanmin(d)), float(np.nanmax(d))
    return item


POINT_COLUMNS = ("observable", "stress_MPa", "diameter_mm", "measured", "sigma", "model", "model_sigma", "model_resolution",
                 "residual", "z", "line", "source")
SUMMARY_COLUMNS = ("observable", "stress_range", "n", "chi2", "chi2_per_point", "chi2_share_percent", "mean_z", "max_abs_z")
# an observable carrying more of chi2 than this (%) is named in the reports: the verdict rests on it
DOMINANT_SHARE = 50.0


def report_text(c: Comparison, title: str = "Model against measurements") -> str:
    """The comparison as Markdown: totals, the table per observable and stress range, failures."""
    lo, hi = c.noise_band()
    lines = [
        f"# {title}", "",
        f"Model worlds: {', '.join(c.worlds)}" + (
            f" (replicas: their spread s is the model's scatter, counted as s^2 (1 + 1/{len(c.worlds)}): the sample's own"
            " and the uncertainty of the replicas' mean)" if len(c.worlds) > 1 else
            " (one world: the model's own scatter is not counted, so the misfit below is the measurement noise's"
            " alone and overstates how far the model is off; run replicas, worlds of other packing seeds, and compare"
            " them all)"),
        *([f"**Warning: these worlds are not replicas**: they differ in {'; '.join(c.not_replicas)}. Compared as"
           " replicas, their spread is counted as the model's own scatter and their mean is compared; give the replicas"
           " alone with --world."] if c.not_replicas else []),
        f"Points compared: {c.n}; chi2 = {c.chi2:.4g}; chi2 per point = {c.chi2_per_point:.3g} "
        f"({NOISE_AND_SCATTER if c.simulated else 'noise alone'}: {lo:.2f}-{hi:.2f} at 95 %,"
        " the points taken as independent) -> "
        + NOISE_VERDICTS[c.noise_place()],
        "",
        *([dominant, ""] if (dominant := dominant_text(c)) else []),
        "| observable | stress range | n | chi2/n | share of chi2 | mean z | max abs z |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['observable']} | {r['stress_range']} | {r['n']} | {r['chi2_per_point']:.3g} | {r['chi2_share_percent']:.0f} % |"
        f" {r['mean_z']:+.2f} | {r['max_abs_z']:.2f} |"
        for r in c.summary
    ]
    lines += ["", "## Where the model fails (|z| > 2)", ""]
    if not c.failures:
        lines.append("Nowhere: every point is within 2 sigma.")
    for f in c.failures:
        sizes = f", sizes {value_range(f['diameter_from_mm'], f['diameter_to_mm'], 'mm', '.3g')}" if "diameter_from_mm" in f else ""
        lines.append(
            f"- {f['observable']}: {value_range(f['stress_from_MPa'], f['stress_to_MPa'], 'MPa', '.3g')}{sizes}: model {f['model']} "
            f"({f['points']} point{'s' if f['points'] != 1 else ''}, mean z {f['mean_z']:+.2f})"
        )
    if c.outside:
        lines += ["", f"Outside the model's recorded stresses (not compared): CSV lines {', '.join(map(str, c.outside))}."]
    lines += psd_range_text(c)
    lines += breakage_cutoff_text(c)
    resolution = c.points.get("model_resolution", np.zeros(c.n))
    if np.any(resolution > 0):
        worst = int(np.argmax(resolution))
        lines += ["", f"Between the sieves of its psd.csv the model's % finer is known only to the step they bracket: counted in"
                  f" z as a 1-sigma of step / sqrt(12) (comparison.csv's model_resolution), up to {resolution[worst]:.3g} % at"
                  f" {c.points['diameter_mm'][worst]:.3g} mm and {c.points['stress_MPa'][worst]:g} MPa; at {np.sum(resolution > c.points['sigma'])}"
                  f" of the {np.sum(c.points['observable'] == 'psd_percent_finer')} PSD points it exceeds the measurement's sigma."]
    return "\n".join(lines) + "\n"


# report_text's words for Comparison.noise_place
NOISE_VERDICTS = {
    "above": "the model misses the data beyond its noise.",
    "below": ("below the band: closer than the stated noise allows, so the sigmas (the measurements', or the replicas'"
              " scatter) are overstated or the points are not independent."),
    "within": "consistent with the noise.",
}


def dominant_text(c: Comparison) -> str:
    """A sentence naming the observable that carries over DOMINANT_SHARE % of chi2 (with its
    share of the points), where there are others: chi2/n per observable does not show it (a
    dense PSD of 300 points at chi2/n 104 outweighs porosity's 2 at 231), and a cumulative PSD's
    points are not independent (see the module doc), so the total weighs it beyond what it
    tells."""
    whole = [r for r in c.summary if r["stress_range"] == "all"]
    if len(whole) < 2:
        return ""
    top = max(whole, key=lambda r: r["chi2_share_percent"])
    if top["chi2_share_percent"] <= DOMINANT_SHARE:
        return ""
    why = (" A cumulative PSD's points are not independent (one sieve's mass error is in every coarser size, and one sample's"
           " grading at every stress), so chi2 counts it as more evidence than it is." if top["observable"] == "psd_percent_finer" else "")
    return (f"**{top['observable']} carries {top['chi2_share_percent']:.0f} % of chi2** with {top['n']} of the {c.n} points: the"
            f" total, and a verdict on it, rests mostly on that observable; read the others' rows below.{why}")


def breakage_cutoff_text(c: Comparison) -> list[str]:
    """Where relative_breakage is compared and the model's cut-off is not Hardin's 0.074 mm:
    which it is, and what that does to a laboratory's Br (Hardin's own reads lower)."""
    if c.br_cutoff_mm is None or abs(c.br_cutoff_mm - HARDIN_CUTOFF_MM) <= SIZE_RTOL * HARDIN_CUTOFF_MM:
        return []
    factor = (f" For this model's initial grading Hardin's Br is {c.br_to_hardin:.3g} times the model's (the potential"
              f" gains log10({c.br_cutoff_mm:g} / {HARDIN_CUTOFF_MM:g}) decades, the loss is the same), so a Br at 0.074 mm"
              f" reads {100 * (1 - c.br_to_hardin):.0f} % below the model's for the same breakage.") if c.br_to_hardin else ""
    return ["", f"relative_breakage is the model's Hardin Br counted from its finest fragment, {c.br_cutoff_mm:g} mm ([breakage]"
            f" min_fragment_diameter_mm), not from Hardin's {HARDIN_CUTOFF_MM:g} mm: give a Br computed from the PSD with"
            f" {c.br_cutoff_mm:g} mm as its lower limit.{factor}"]


def psd_range_text(c: Comparison) -> list[str]:
    """Lines for the PSD points beyond the model's sieve range (not compared), with why."""
    out = []
    if c.finer:
        out += ["", f"Finer than the model's finest fragment, {c.psd_sizes_mm[0]:.3g} mm ([breakage] min_fragment_diameter_mm:"
                f" its 0 % finer there is its resolution, not a prediction), not compared: {len(c.finer)} PSD point(s), CSV lines"
                f" {', '.join(map(str, c.finer))}."]
    if c.coarser:
        below = (f" {len(c.coarser_below_100)} of them read below 100 % by more than {FAIL_Z:g} sigma (CSV lines"
                 f" {', '.join(map(str, c.coarser_below_100))}): the sample has grains coarser than the model's, its grading"
                 " is not the model's.") if c.coarser_below_100 else ""
        out += ["", f"Coarser than the model's largest grain, {c.psd_sizes_mm[1]:.3g} mm (100 % finer there whatever its"
                f" parameters), not compared: {len(c.coarser)} PSD point(s), CSV lines {', '.join(map(str, c.coarser))}.{below}"]
    return out


def write_report(out_dir, c: Comparison, model: ModelCurves) -> list[Path]:
    """``comparison.csv`` (every point), ``summary.csv``, ``report.md`` and ``compare.png``, all
    new or none: the tables wait under temporary names until the figure is written, so a figure
    that fails leaves an earlier report whole (its tables had been replaced beside its old figure)."""
    from contextlib import ExitStack

    from .plots import plot_comparison
    from .results import atomic_output, make_output_dir, table_csv

    out_dir = make_output_dir(out_dir, "the comparison")
    summary = {k: np.array([r[k] for r in c.summary]) for k in SUMMARY_COLUMNS}
    texts = {out_dir / "comparison.csv": table_csv(c.points, POINT_COLUMNS), out_dir / "summary.csv": table_csv(summary, SUMMARY_COLUMNS),
             out_dir / "report.md": report_text(c)}
    with ExitStack() as stack:  # renamed into place as it closes, after the figure
        for path, text in texts.items():
            stack.enter_context(atomic_output(path)).write_text(text, encoding="utf-8")
        figure = plot_comparison(model, c, out_dir / "compare.png")
    return [*texts, figure]
