"""Which physical effect is missing, and what value it takes: diagnose and calibrate.

The model is the scenario's first world. Its own scatter comes from ``replicas`` runs that
differ by packing seed (``scatter="packing"``, for measurements on another sample) or only by a
perturbation of one packing (``"perturbed"``, for data the model made on its own packing: the
chaos of granular flow); residuals are whitened by sqrt(sigma^2 + s^2 (1 + 1/R)), s the R
replicas' standard deviation (``compare.residual_sigma``). Baseline misfit chi2_0 over n points.

diagnose: for every catalogued effect that is off (and whose prerequisites are on), the model
runs across the effect's prior at a small design (``points`` values for one parameter, a Latin
hypercube for two), all as worlds of one state, spread over Dask workers when a client is
given. Design runs share the packing seed of the first baseline replica and, with
``[deposition] share = "packing"`` (which the study's worlds get unless the scenario says
"none", see ``_derive``), its deposit (common random numbers): their differences from it are
the effect's and not the packing's, and are added to the replicas' mean. An emulator (thin-plate radial basis functions through the design, per
measured point, smoothed as far as leave-one-out prediction says the runs' own noise needs) is
fitted to the data with a bounded least-squares solver; the effect is scored by

- the misfit it removes, 100 (chi2_0 - chi2_e) / chi2_0;
- delta-BIC = chi2_e - chi2_0 + p ln n, charging for its p parameters;
- how well its signature (whitened change of every observable from the baseline) lines up with
  the residual (data - model): the cosine between the two vectors.

Effects are ranked by delta-BIC. "No effect needed" when chi2_0 / n is inside the chi-square
95 % band of pure noise. The best effect is named only when it improves BIC by at least
``CLEAR_MARGIN``, by more than the model's own replicas do against each other (``NullCheck``:
where the model's scatter dominates the noise, chi2 is no chi-square, and delta-BICs of
hundreds arise with nothing missing), removes at least ``MOSTLY`` % of the misfit (else it
"helps partly"), beats the next effect by ``TELL_APART`` (else the data do not tell the two
apart, and the verdict says where they act), and rests on ``MIN_POINTS_PER_PARAMETER`` points
per parameter; the verdict says which test failed, with its numbers. The emulator is bounded
at each point by its design runs' values: it is credited with no change a run did not show.

calibrate: the same emulator fit for one effect, refined by running the model at the fit and
adding that run to the design (``refine`` rounds); then the model is run at the fitted values
and at the prior's centre (with replicas) to report the real misfit before, at the prior and
after, all three over the same points: those the baseline replicas reach. Every run after the design loads the design's deposits (``Design.deposits``) instead of
depositing again.

The fitted values' 1-sigma uncertainty propagates the data's covariance through the fit's
Jacobian J (whitened residuals), as a sandwich: cov(u) = G C G^T, G = (J^T J)^-1 J^T / scale.
C holds three parts: the measurements' sigma^2 on the diagonal; the covariance S of the
replicas run at the fit, times (1 + 1/R) (the data are one realisation, and the model the mean
of R, as in ``compare.residual_sigma``); and the covariance of the emulator's
leave-one-out errors at the design runs inside the prior (the emulator rests on one run at each
design point). Why not (J^T J)^-1 alone: that takes the model's scatter as independent from
point to point, and a granular sample's is not: one realisation is denser, or carries more load
on the wall, than another at every stress. Counted over 8 packings of the 40-grain cup of
tests/test_hidden_effects_dem.py and its two effects: with (J^T J)^-1 the truth was within 3
stated sigmas in 9 of 16 fits (median 2.7 sigmas off), with the sandwich in 15 of 16 (median
0.57; 0.67 for an exact Gaussian sigma).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats
from scipy.interpolate import RBFInterpolator

from .batch import merge, run_variants
from .compaction import PORE_COLUMNS, DepositCache, record_levels
from .compare import (Comparison, CompareError, ModelCurves, compare, dominant_text, psd_range_text, residual_sigma, stress_ranges,
                      stress_span)
from .effects import EFFECTS, Effect
from .measurements import Measurements
from .scenario import Scenario, derive_world

CLEAR_MARGIN = 10.0  # delta-BIC below -10: "very strong" evidence (Kass & Raftery)
# Kass & Raftery's scale reads delta-BIC as evidence only where chi2 is a log-likelihood of
# independent points of known variance. The model's scatter is neither (few replicas; one
# packing denser than another at every stress), so the margin alone is no guard: on the tiny
# cup with nothing hidden it was passed on 7 of 9 data sets. The null check (NullCheck) asks the
# model's own replicas what evidence they produce, and an effect is named only beyond it.
NULL_LEVEL = 0.05  # the rank test's level, reached from 19 draws (replicas) on; below, it is 1 / (R + 1)
NULL_SEED = 20261218  # the noise added to a left-out replica: fixed, so a diagnosis is reproducible
# A replica left out is scored against the others' mean and scatter: against one other, s is 0
# and every draw's delta-BIC runs to thousands (a test no data could pass), so 2 others at least
NULL_REPLICAS = 3
# An effect that removes less than half of the misfit leaves most of it unexplained: it is not
# "the missing effect", whatever its delta-BIC (a large chi2 makes a small share a large delta).
MOSTLY = 50.0
# The first effect is named only if it also beats the second by the clear margin: the evidence
# asked of an effect against nothing is asked of it against the next effect. On the tiny cup's
# data sets with wall friction hidden, rolling resistance was named at delta-BIC -51.1 against
# wall friction's -42.5 (and wall friction rightly at -65.3 against -56.1): a gap under 10 does
# not tell the two apart.
TELL_APART = CLEAR_MARGIN
# An effect of p parameters is named only from this many points per parameter: with one point
# the signature's cosine is +-1 whatever the effect, and delta-BIC's penalty p ln n is 0
MIN_POINTS_PER_PARAMETER = 5
# How the model's replicas differ, i.e. which of its own scatter the misfit allows for:
SCATTER = {
    "packing": "packing seeds: the scatter between samples, for measurements on another sample",
    "perturbed": "one packing, grains displaced by 1e-6 of their radius when loading starts: the chaos of "
                 "granular flow alone, for measurements made by the model on its own packing",
}
SMOOTHING = (0.0, 1e-4, 1e-3, 1e-2, 1e-1, 1.0)  # emulator smoothing tried by leave-one-out
BOUND_TOLERANCE = 1e-3  # a fitted unit parameter this near 0 or 1 ended on the prior's bound


@dataclass
class Design:
    """Baseline replicas and each effect's design runs, with their curves."""

    model: ModelCurves
    replicas: list[int]  # world indices of the baseline replicas
    points: dict[str, tuple[np.ndarray, list[int]]]  # effect -> (unit design (P, p), world indices)
    effects: dict[str, Effect]
    scatter: str = "packing"  # how the replicas differ: see SCATTER
    deposits: DepositCache = field(default_factory=DepositCache)  # for later runs on the same packings


@dataclass
class EffectScore:
    effect: str
    status: str  # "scored" or why it was not
    best: dict = field(default_factory=dict)  # field -> value at the emulator's best fit
    chi2: float = math.nan
    chi2_per_point: float = math.nan
    removed_percent: float = math.nan
    delta_bic: float = math.nan
    signature_cosine: float = math.nan
    where: str = ""
    acts_on: str = ""
    signature: np.ndarray | None = None  # whitened change of every compared point at the best fit


@dataclass
class NullCheck:
    """What evidence the model's own scatter produces: each baseline replica left out in turn,
    taken as the data (its values at the compared points plus noise of the measurements' sigma,
    drawn from NULL_SEED) and scored like the data against the mean of the other replicas.

    Why this and not the noise band or Kass & Raftery's margin: both take chi2 as chi-square
    over independent points of known variance. The model's scatter s comes from R replicas (R -
    1 degrees of freedom) and is correlated across stresses (a packing denser than another is
    denser at every stress, which is wall friction's signature), so a model that lacks nothing
    scores far outside them. The replicas are such data sets, made by the model that lacks
    nothing; the check needs no model of the correlation and scores the same design runs, so
    their own scatter and the emulator's errors are in it too.

    It is conservative, and says so: a left-out replica is scored against R - 1 replicas (a
    noisier mean and s), so it tends to produce more evidence than a data set scored against
    all R. Replica 0's packing is the one the design runs load, yet its draw is scored as the
    others are (the model is the other replicas' mean plus the design's change from replica 0
    either way), and on the analytic stand-in it was no weaker (median delta-BIC -10.8, -6.7,
    -12.7 with replica 0, 1, 2 left out). An effect is named where the data's evidence is
    stronger than every draw's (or, with many draws, see ``threshold``): a rank test, which
    where the data are one more realisation of the model passes by chance once in R + 1. The
    check can clear an effect only as far as R allows, which is why the verdict names
    --replicas.

    Why not a Mahalanobis chi2 with the replicas' covariance instead: R replicas give a
    covariance of rank R - 1 (2 at the default 3) over n of about 20 points; its inverse exists
    only through shrinkage, and how far to shrink is exactly what 3 replicas cannot estimate
    (Hotelling's T^2 needs R > n). The misfit would rest on a tuning constant, and an effect's
    signature lying outside the span of 2 random replica differences would be credited in
    full. The null check uses the correlation as the replicas have it, without inverting it.
    """

    delta_bic: list[float]  # per left-out replica: the best effect's delta-BIC
    effect: list[str]  # ... that effect
    chi2_per_point: list[float]  # ... and the baseline's chi2/n against the other replicas
    replicas: list[str]  # the left-out replicas' world names
    not_scored: list[str] = field(default_factory=list)  # replicas left out but not scored: the others reach none of their points

    @property
    def odds(self) -> int:
        """The rank test's odds against chance, 1 in ``odds``: one more than the draws scored,
        up to 1 / NULL_LEVEL (the level reached from 19 draws on). A replica that could not be
        scored is no draw."""
        return min(len(self.delta_bic) + 1, round(1 / NULL_LEVEL))

    @property
    def most(self) -> float:
        """The strongest evidence (most negative delta-BIC) the replicas gave."""
        return min(self.delta_bic) if self.delta_bic else math.nan

    def threshold(self) -> float:
        """The delta-BIC the data must beat: of n draws, the k-th strongest with k =
        floor(NULL_LEVEL (n + 1)), at least the strongest: a rank test at NULL_LEVEL from 19
        draws on, the second strongest from 39."""
        ranked = sorted(self.delta_bic)
        return ranked[max(int(NULL_LEVEL * (len(ranked) + 1)) - 1, 0)] if ranked else math.nan

    def beyond(self, delta_bic: float) -> bool:
        """Whether ``delta_bic`` is stronger evidence than the model's own replicas give."""
        return bool(self.delta_bic) and delta_bic < self.threshold()

    def text(self) -> str:
        cases = ", ".join(f"{b:+.1f} ({e}; chi2/n {c:.3g})" for b, e, c in zip(self.delta_bic, self.effect, self.chi2_per_point))
        skipped = (f" ({', '.join(self.not_scored)} could not be scored: the other replicas reach none of"
                   f" {'its' if len(self.not_scored) == 1 else 'their'} points)") if self.not_scored else ""
        return (f"each of the {len(self.delta_bic)} baseline replicas, left out in turn and scored as if it were the data"
                f" against the others' mean, gives a best delta-BIC of {cases}{skipped}")


@dataclass
class Diagnosis:
    baseline: Comparison
    scores: list[EffectScore]  # ranked, scored first
    verdict: str
    missing: str | None  # the effect named by the verdict, or None
    design: Design
    null: NullCheck | None = None  # None: no draws (fewer than NULL_REPLICAS replicas, or none scorable; see unchecked_why)


@dataclass
class Calibration:
    effect: str
    values: dict  # field -> fitted value
    sigma: dict  # field -> 1-sigma uncertainty
    before: Comparison
    at_prior: Comparison
    after: Comparison
    prior_values: dict
    history: list[float]  # emulated chi2 / n at each evaluation of the fit
    sigma_measured: dict = field(default_factory=dict)  # field -> the 1-sigma the measurements' noise alone gives
    emulated_chi2_per_point: float = float("nan")  # what the emulator predicted at the fit (``after`` is the model's)
    not_scored: int = 0  # measured points outside the baseline's reach (or a run's): in none of before, at_prior, after
    unconstrained: list = field(default_factory=list)  # fields whose finite sigma is at or above the prior's width
    prior_range: dict = field(default_factory=dict)  # field -> (low, high)
    emulated_points: int = 0  # the points of emulated_chi2_per_point and history (the baseline's)
    replicas: int = 0  # the model's replicas at the fit, whose scatter is in sigma
    at_bound: dict = field(default_factory=dict)  # field -> "lower" or "upper": the fit ended on the prior's bound

    def degrees_of_freedom(self, name: str) -> float:
        """Welch-Satterthwaite degrees of freedom of ``sigma[name]``: its model part (sigma^2 -
        sigma_measured^2, the replicas' scatter and the emulator's, the latter taken as resting
        on the replicas too) rests on R - 1, the measurements' part is known; inf where the
        model part is nil, nan with one replica (no degrees of freedom to rest on)."""
        if self.replicas < 2:
            return math.nan
        total, measured = self.sigma[name] ** 2, self.sigma_measured.get(name, 0.0) ** 2
        model = max(total - measured, 0.0)
        if model == 0.0 or not np.isfinite(total):
            return math.inf
        return total**2 / (model**2 / (self.replicas - 1))

    def interval(self, name: str, level: float) -> float:
        """Half-width of the ``level`` (0.68, 0.95) interval of ``values[name]``: sigma times
        Student's t quantile at ``degrees_of_freedom``. With 3 replicas sigma alone covered the
        truth in 57 % of fits, not 68 % (wall friction hidden, 100 truths on the analytic
        stand-in: a t of 2 degrees of freedom's 58 %)."""
        nu = self.degrees_of_freedom(name)
        factor = stats.norm.ppf(0.5 + level / 2) if math.isinf(nu) else stats.t.ppf(0.5 + level / 2, nu)
        return float(self.sigma[name] * factor)

    def fit_failed(self) -> bool:
        """Whether the model run at the fit misfits the data, above the noise level, more than
        with the effect off or at the prior's centre by more than noise moves a chi2/n (half the
        width of its 95 % band): the emulator led the fit astray, and the values are not to be
        used. A fit at the noise level has not failed, whatever the runs beside it read."""
        lo, hi = self.after.noise_band()
        best_other = min(self.before.chi2_per_point, self.at_prior.chi2_per_point)
        return bool(not self.after.at_noise_level() and self.after.chi2_per_point - best_other > 0.5 * (hi - lo))


def run_design(scenario: Scenario, effects: dict[str, Effect] | None = None, names=None, replicas: int = 3,
               points: int = 5, device: str = "cpu", client=None, seed: int = 0, runner=run_variants,
               scatter: str = "packing") -> Design:
    """Baseline replicas (differing as ``scatter`` says, see SCATTER) plus design runs of the
    named (default: every applicable) effects.

    ``runner(scenario, worlds, device=, client=, deposits=)`` runs WorldConfigs and returns
    their curves (default ``batch.run_variants``; tests pass an analytic stand-in); the design
    keeps its deposit cache for calibrate's runs."""
    effects = EFFECTS if effects is None else effects
    base = scenario.worlds[0]
    names = applicable(base, effects) if names is None else list(names)
    if scatter not in SCATTER:
        raise ValueError(f"scatter must be one of {', '.join(SCATTER)}, not {scatter!r}")
    worlds = _replicas(base, "baseline", {}, replicas, scatter)
    layout = {}
    for name in names:
        effect = effects[name]
        unit = _unit_design(len(effect.parameters), points, seed)
        first = len(worlds)
        for i, u in enumerate(unit):
            values = [p.from_unit(x) for p, x in zip(effect.parameters, u)]
            worlds.append(_derive(base, f"{name}-{i}", base.seed, effect.overrides(values)))
        layout[name] = (unit, list(range(first, len(worlds))))
    deposits = DepositCache()
    model = runner(scenario, worlds, device=device, client=client, deposits=deposits)
    return Design(model, list(range(replicas)), layout, effects, scatter, deposits)


def applicable(base, effects: dict[str, Effect]) -> list[str]:
    """Effects that are off in ``base`` and whose prerequisites are on. A prerequisite need not
    be among ``effects`` (a chosen few): whether it is on is looked up in the catalogue."""
    return [n for n, e in effects.items() if not e.is_on(base) and all(EFFECTS[r].is_on(base) for r in e.requires)]


def check_prerequisites(scenario: Scenario, effect: str) -> None:
    """``CompareError`` when an effect to calibrate needs another that is off in the scenario
    (static fatigue without breakage): it would change nothing, and its fit would mean nothing."""
    missing = [r for r in EFFECTS[effect].requires if not EFFECTS[r].is_on(scenario.worlds[0])] if effect in EFFECTS else []
    if missing:
        raise CompareError(f"{effect} needs {', '.join(missing)} on in {scenario.path}: with it off the effect changes nothing to fit")


def check_inputs(scenario: Scenario, data: Measurements) -> None:
    """``CompareError`` when the model's runs cannot give what the measurements need, found
    before the design runs, not after: no measured point lies within the stresses the model (the
    first world) will record, from its initial to its target stress; or a pore observable is
    measured while the runs extract no pore network."""
    levels = record_levels(scenario.worlds[0]) / 1e6
    pores = [k for k, name in enumerate(data.observable) if name in PORE_COLUMNS]
    if pores and not scenario.run.pore_voxel_size_mm > 0:
        k = pores[0]
        raise CompareError(f"{data.path}:{data.line[k]}: observable {data.observable[k]} needs the pore network of every run:"
                           f" set [run] pore_voxel_size_mm in {scenario.path} (e.g. --set run.pore_voxel_size_mm=0.03)")
    if not np.any((data.stress_MPa >= levels[0]) & (data.stress_MPa <= levels[-1])):
        raise CompareError(f"{data.path}: no measured point lies within the stresses the model records, {stress_span(levels)}"
                           f" ([loading] initial_stress_MPa to target_stress_MPa of {scenario.path});"
                           f" the measurements are at {stress_span(data.stress_MPa)}")


def diagnose(scenario: Scenario, data: Measurements, design: Design | None = None, **design_args) -> Diagnosis:
    """Rank the effects that are off by how much of the misfit each removes (see module doc)."""
    check_inputs(scenario, data)
    design = design or run_design(scenario, **design_args)
    base = scenario.worlds[0]
    baseline = compare(design.model, data, design.replicas)
    fit = _Fit(design, data, baseline)
    scores = []
    for name, effect in design.effects.items():
        if name not in design.points:
            why = "on already" if effect.is_on(base) else f"needs {', '.join(effect.requires)} on"
            scores.append(EffectScore(name, f"not tried: {why}", acts_on=effect.acts_on))
            continue
        scores.append(fit.score(name))
    scored = sorted((s for s in scores if s.status == "scored"), key=lambda s: s.delta_bic)
    scores = scored + [s for s in scores if s.status != "scored"]
    null = null_check(design, baseline) if scored else None
    verdict, missing = _verdict(baseline, scored, null, len(design.replicas))
    return Diagnosis(baseline, scores, verdict, missing, design, null)


def null_check(design: Design, baseline: Comparison) -> NullCheck | None:
    """The evidence the model's own replicas give (see NullCheck), at ``baseline``'s points;
    None with fewer than NULL_REPLICAS replicas. The runs are the design's: nothing more is run."""
    if len(design.replicas) < NULL_REPLICAS:
        return None
    p = baseline.points
    fit = _Fit(design, None, baseline)
    out = NullCheck([], [], [], [])
    for k, left_out in enumerate(design.replicas):
        others = [r for r in design.replicas if r != left_out]
        truth = fit.values(design.model, [left_out])[0]
        # noise of the measurements' sigma, as a measured data set has; a point the replica did
        # not reach is not measured. Fractions are not clipped to 0-1 as synthetic data are:
        # the check is of the misfit's statistics, and clipping would only shrink the noise.
        noise = np.random.default_rng([NULL_SEED, k]).normal(0.0, p["sigma"])
        keep = np.isfinite(truth)
        if not keep.any():
            out.not_scored.append(design.model.world_names[left_out])
            continue
        pseudo = Measurements(f"<replica {design.model.world_names[left_out]}>", p["observable"][keep], p["stress_MPa"][keep],
                              p["diameter_mm"][keep], (truth + noise)[keep], p["sigma"][keep], p["source"][keep], p["line"][keep])
        try:
            b = compare(design.model, pseudo, others, baseline.ranges_MPa)
        except CompareError:  # the other replicas reach none of its points
            out.not_scored.append(design.model.world_names[left_out])
            continue
        f = _Fit(design, pseudo, b)
        scores = [f.score(name) for name in design.points]
        best = min(scores, key=lambda sc: sc.delta_bic)
        out.delta_bic.append(best.delta_bic)
        out.effect.append(best.effect)
        out.chi2_per_point.append(b.chi2_per_point)
        out.replicas.append(design.model.world_names[left_out])
    return out if out.delta_bic else None


def calibrate(scenario: Scenario, data: Measurements, effect: str, design: Design | None = None, replicas: int = 3,
              device: str = "cpu", client=None, runner=run_variants, refine: int = 2, **design_args) -> Calibration:
    """Fit ``effect``'s parameters to ``data``; run the model at the fit and at the prior centre.

    ``refine`` rounds of sequential design: the model is run at the fitted values (on the
    design's packing), the run joins the design, and the emulator is fitted again, so the fit
    does not rest on interpolation between design points far from it."""
    check_inputs(scenario, data)
    check_prerequisites(scenario, effect)
    if design is None or effect not in design.points:
        design = run_design(scenario, names=[effect], replicas=replicas, device=device, client=client, runner=runner, **design_args)
    e = design.effects[effect]
    base = scenario.worlds[0]
    baseline = compare(design.model, data, design.replicas)
    fit = _Fit(design, data, baseline)
    best = fit.least_squares(effect)
    history = list(best.history)
    for k in range(refine):
        if np.min(np.linalg.norm(design.points[effect][0] - best.u, axis=1)) < 1e-3:
            break  # the fit sits on a design run already: nothing to learn, and the RBF needs distinct points
        values = [p.from_unit(u) for p, u in zip(e.parameters, best.u)]
        run = runner(scenario, [_derive(base, f"{effect}-refine-{k}", base.seed, e.overrides(values))],
                     device=device, client=client, deposits=design.deposits)
        design = _with_design_point(design, effect, best.u, run)
        fit = _Fit(design, data, baseline)
        best = fit.least_squares(effect)
        history += best.history
    values = {p.field: float(p.from_unit(u)) for p, u in zip(e.parameters, best.u)}
    prior = {p.field: p.centre for p in e.parameters}
    worlds = [w for tag, v in (("prior", prior), ("fit", values))
              for w in _replicas(base, tag, e.overrides(list(v.values())), replicas, design.scatter)]
    runs = runner(scenario, worlds, device=device, client=client, deposits=design.deposits)
    # before, at the prior and after over the same points, the baseline's (the fit's own): a
    # run that compacts further reaches points the baseline does not, and a misfit over more
    # points is not comparable (the tiny cup: before over 20, after over 24); a point a run at
    # the prior or the fit stops short of is left out of all three
    lines = baseline.points["line"]
    for _ in range(2):
        on = data.select(np.isin(data.line, lines))
        try:
            before, at_prior, after = (compare(design.model, on, design.replicas), compare(runs, on, range(replicas)),
                                       compare(runs, on, range(replicas, 2 * replicas)))
        except CompareError:  # a set of runs reaches none of the points the others share
            reached = {tag: float(np.max(runs.curves["stress_MPa"][np.isin(runs.curves["world"], list(worlds))]))
                       for tag, worlds in (("the prior's centre", range(replicas)), ("the fit", range(replicas, 2 * replicas)))}
            raise CompareError(f"{data.path}: calibrate {effect}: the model's runs at " + " and at ".join(
                f"{tag} reached {stress:g} MPa" for tag, stress in reached.items()) + f"; no measured point the baseline"
                f" reaches ({stress_span(data.stress_MPa[np.isin(data.line, baseline.points['line'])])}) is reached by all"
                " three, so before, at the prior and after cannot be compared (the runs stopped early: see their"
                " [loading] max_time_s and target)") from None
        lines = np.intersect1d(np.intersect1d(before.points["line"], at_prior.points["line"]), after.points["line"])
    at_fit = fit.values(runs, range(replicas, 2 * replicas))
    # the data are one realisation (S) and the emulator rests on the mean of R replicas (S / R)
    model_covariance = _covariance(at_fit) * (1.0 + 1.0 / replicas)
    # the model's PSD between its sieves (compare.residual_sigma's r) is uncertain as a measurement is
    resolution = baseline.points.get("model_resolution", np.zeros(fit.n))
    u_sigma = fit.sigma(best, np.diag(baseline.points["sigma"] ** 2 + resolution**2) + model_covariance + best.emulator_error)
    u_sigma_measured = fit.sigma(best, np.diag(baseline.points["sigma"] ** 2))
    sigma = {p.field: _value_sigma(p, u, s) for p, u, s in zip(e.parameters, best.u, u_sigma)}
    sigma_measured = {p.field: _value_sigma(p, u, s) for p, u, s in zip(e.parameters, best.u, u_sigma_measured)}
    # a 1-sigma as wide as the whole prior (in the unit the fit works in: the prior is 0-1) says
    # the data do not pin the value inside it: the fitted value is the emulator's choice
    unconstrained = [p.field for p, s in zip(e.parameters, u_sigma) if np.isfinite(s) and s >= 1.0]
    prior_range = {p.field: (p.low, p.high) for p in e.parameters}
    # a fit stopped by the prior's bound: the sigma of an unconstrained minimum says nothing of
    # how far beyond it the data would go (truth 0.9 in a 0-0.6 prior: "0.6 +- 0.066")
    at_bound = {p.field: "lower" if u <= BOUND_TOLERANCE else "upper" for p, u in zip(e.parameters, best.u)
                if u <= BOUND_TOLERANCE or u >= 1.0 - BOUND_TOLERANCE}
    after.fitted = len(e.parameters)
    return Calibration(effect, values, sigma, before, at_prior, after, prior, history, sigma_measured, best.chi2 / fit.n,
                       len(data) - before.n, unconstrained, prior_range, fit.n, replicas, at_bound)


@dataclass
class _LeastSquares:
    """An emulator fit: the unit parameters ``u``, the whitened residuals' Jacobian there
    (n, p), the emulated chi2, the emulated chi2/n of every evaluation, the emulator and how far
    off it is where a design run is left out."""
    u: np.ndarray
    jacobian: np.ndarray
    chi2: float
    history: list[float]
    emulator: object  # unit parameters (m, p) -> values (m, n): the RBF (in diagnose, bounded by the design runs' values)
    emulator_error: np.ndarray  # (n, n): covariance of the emulator's leave-one-out errors at the design runs


def _covariance(values: np.ndarray) -> np.ndarray:
    """Covariance (n, n) of replicas' values (R, n) across points, the points where a replica
    has no value left out of it; zero for a single replica."""
    if len(values) < 2:
        return np.zeros((values.shape[1], values.shape[1]))
    finite = np.isfinite(values)
    mean = np.where(finite, values, 0.0).sum(axis=0) / np.maximum(finite.sum(axis=0), 1)  # a point no replica has: 0
    deviation = np.where(finite, values - mean, 0.0)
    return deviation.T @ deviation / (len(values) - 1)


class _Fit:
    """Emulator fits of each effect's design against the data, on the baseline's points."""

    def __init__(self, design: Design, data: Measurements, baseline: Comparison):
        self.design, self.baseline = design, baseline
        p = baseline.points
        self.measured = p["measured"]
        # compare's z scale, sqrt(sigma^2 + s^2 (1 + 1/R) + r^2) (compare.residual_sigma), so that the
        # scores' chi2 is the baseline's. The design runs' own scatter (each is one realisation)
        # is not in it: the emulator's smoothing takes some out, and the null check
        # (NullCheck), which scores the same design runs, counts whatever is left.
        self.scale = p["scale"]
        self.model0 = p["model"]
        self.n = len(self.measured)
        self._where = (p["observable"], p["stress_MPa"], p["diameter_mm"])

    def values(self, model: ModelCurves, worlds) -> np.ndarray:
        """``model``'s worlds at the compared points, (len(worlds), n); nan where a world has no value."""
        obs, stress, diameter = self._where
        values = np.zeros((len(worlds), self.n))
        for o in np.unique(obs):
            sel = obs == o
            values[:, sel] = model.values(o, stress[sel], diameter[sel], list(worlds))
        return values

    def _design_values(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(unit parameters, values at the compared points) of every design run of ``name``."""
        unit, worlds = self.design.points[name]
        # baseline replica 0 has the design runs' packing seed; where they also deposit alike
        # ([deposition] share = "packing", which run_design sets unless the scenario says
        # "none") they load one packing (common random numbers): the difference is the effect's
        # alone, and added to the replicas' mean it is the model with the effect, free of that
        # one packing's scatter. The null check leaves each replica out of the mean in turn, but
        # the difference is always taken from replica 0, whose packing the design runs load.
        values = self.values(self.design.model, [self.design.replicas[0], *worlds])
        change = values[1:] - values[0]
        # a design run that stopped short has no value at a point: no change there
        return unit, self.model0 + np.where(np.isfinite(change), change, 0.0)

    def _emulator(self, name: str, bounded: bool):
        """The effect's emulator; ``bounded``: at each point within what its design runs gave
        there. diagnose scores bounded: a thin-plate spline runs on past its runs, and credited
        an effect with a change no run showed (breakage, which only lowers porosity in the
        stand-in, "raised" it to fit data above the model: delta-BIC -16 where a run at the fit
        changed nothing). calibrate fits unbounded, since it runs the model at each fit and
        adds the run to the design: the emulator's reach is checked by a run there."""
        unit, values = self._design_values(name)
        emulator, left_out_errors = _smooth_emulator(unit, values, self.scale)
        if bounded:
            low, high = np.min(values, axis=0), np.max(values, axis=0)
            return (lambda u: np.clip(emulator(u), low, high)), unit, values, left_out_errors
        return emulator, unit, values, left_out_errors

    def least_squares(self, name: str, bounded: bool = False) -> _LeastSquares:
        """The emulator's best fit to the data (see _LeastSquares; ``bounded``: see _emulator)."""
        emulator, unit, values, left_out_errors = self._emulator(name, bounded)
        # how far off the emulator is between design runs; a run on the prior's bound, left
        # out, would be extrapolated to instead
        inside = np.all((unit > 0.0) & (unit < 1.0), axis=1)
        left_out_errors = left_out_errors[inside]
        emulator_error = left_out_errors.T @ left_out_errors / max(len(left_out_errors), 1)
        history = []

        def residual(u):
            z = (emulator(np.atleast_2d(u))[0] - self.measured) / self.scale
            history.append(float(z @ z) / self.n)
            return z

        design_chi2 = [float(np.sum(((v - self.measured) / self.scale) ** 2)) for v in values]
        start = np.clip(unit[int(np.argmin(design_chi2))], 1e-6, 1 - 1e-6)
        sol = optimize.least_squares(residual, start, bounds=(0.0, 1.0), x_scale=0.1)
        return _LeastSquares(sol.x, sol.jac, 2 * sol.cost, history, emulator, emulator_error)

    def sigma(self, best: _LeastSquares, covariance: np.ndarray) -> np.ndarray:
        """1-sigma of ``best.u`` (unit parameters) for data of ``covariance`` (n, n) at the
        compared points: the sandwich G C G^T through the whitened Jacobian, widened by the
        square root of the emulated chi2 per degree of freedom where that is above 1 (a misfit
        the noise does not explain)."""
        jacobian = best.jacobian
        fisher = jacobian.T @ jacobian
        if np.linalg.matrix_rank(fisher, tol=1e-12 * max(np.trace(fisher), 1e-300)) < len(best.u):
            return np.full(len(best.u), np.inf)  # the data do not constrain the parameter(s): no finite sigma
        gain = np.linalg.solve(fisher, jacobian.T) / self.scale  # data shift -> parameter shift
        misfit = max(best.chi2 / max(self.n - len(best.u), 1), 1.0)
        return np.sqrt(np.maximum(np.diag(gain @ covariance @ gain.T), 0.0) * misfit)

    def score(self, name: str) -> EffectScore:
        effect = self.design.effects[name]
        best = self.least_squares(name, bounded=True)
        u, emulator = best.u, best.emulator
        model = emulator(np.atleast_2d(u))[0]
        # The emulator smooths between design runs, and may miss a run far more than the noise:
        # a design run that fits better than the emulator's best is the evidence (the effect is
        # credited with at least what it did, never less than the baseline it contains).
        unit, values = self._design_values(name)
        run_chi2 = np.sum(((values - self.measured) / self.scale) ** 2, axis=1)
        k = int(np.argmin(run_chi2))
        if run_chi2[k] < float(np.sum(((model - self.measured) / self.scale) ** 2)):
            u, model = unit[k], values[k]
        z = (model - self.measured) / self.scale
        chi2, chi2_0 = float(z @ z), self.baseline.chi2
        signature = (model - self.model0) / self.scale
        need = (self.measured - self.model0) / self.scale
        norm = np.linalg.norm(signature) * np.linalg.norm(need)
        return EffectScore(
            name, "scored",
            best={p.field: float(p.from_unit(x)) for p, x in zip(effect.parameters, u)},
            chi2=chi2, chi2_per_point=chi2 / self.n,
            removed_percent=100.0 * (chi2_0 - chi2) / chi2_0 if chi2_0 > 0 else 0.0,
            delta_bic=chi2 - chi2_0 + len(effect.parameters) * math.log(self.n),
            signature_cosine=float(signature @ need / norm) if norm > 0 else 0.0,
            where=self._strongest(signature),
            acts_on=effect.acts_on,
            signature=signature,
        )

    def _strongest(self, signature: np.ndarray) -> str:
        """The observable and stress range where the signature is largest."""
        obs, stress, _ = self._where
        index, labels = stress_ranges(stress, self.baseline.ranges_MPa)
        best, where = 0.0, ""
        for o in np.unique(obs):
            for i, label in enumerate(labels):
                sel = (obs == o) & (index == i)
                weight = float(np.sum(signature[sel] ** 2))
                if weight > best:
                    best, where = weight, f"{o}, {label}"
        return where


def _with_design_point(design: Design, effect: str, unit_point: np.ndarray, run: ModelCurves) -> Design:
    """``design`` with the one-world ``run`` at ``unit_point`` added to ``effect``'s points."""
    unit, worlds = design.points[effect]
    index = len(design.model.world_names)
    points = {**design.points, effect: (np.vstack([unit, np.atleast_2d(unit_point)]), [*worlds, index])}
    return Design(merge([design.model, run]), design.replicas, points, design.effects, design.scatter, design.deposits)


def _replicas(base, tag: str, overrides: dict, count: int, scatter: str) -> list:
    """``count`` replicas of ``base`` with ``overrides``; replica 0 is ``base``'s own packing."""
    if scatter == "packing":
        return [_derive(base, f"{tag}-{k}", base.seed + k, overrides) for k in range(count)]
    return [_derive(base, f"{tag}-{k}", base.seed, {**overrides, "loading.perturbation_seed": k}) for k in range(count)]


def _derive(base, name: str, seed: int, overrides: dict) -> object:
    """A world of the study: ``derive_world`` with ``[deposition] share = "packing"`` where the
    scenario has the default "identical" (a scenario's "none" or "packing" is kept).

    Why: under "identical" a variant whose contact law differs (wall friction, rolling
    resistance) deposits with it, from its own seed's lattice but, granular flow being chaotic,
    into another packing; its difference from replica 0 is then the effect plus one packing's
    scatter, the design's common random numbers are lost, and the emulator fits packing noise.
    Measured on the tiny cup (3 replicas, 9 data sets the model made with nothing hidden, the
    reviewer's designs of 2026-12-18): with "identical" diagnose named an effect for 3 of them
    (null check included), with "packing" for none; the design runs' initial porosity was 60.0-70.7 %
    under "identical", 61.45-61.70 % under "packing". Under "packing" the effect acts from the
    start of loading on one specimen (PFC's practice); its part in the deposition is not
    modelled, which the baseline replicas' packing scatter has to cover. Baseline replicas get
    it too, so that replica 0 and the design runs share one deposition."""
    if base.deposition.share == "identical":
        overrides = {"deposition.share": "packing", **overrides}
    return derive_world(base, name, seed, overrides)


def _smooth_emulator(unit: np.ndarray, values: np.ndarray, scale: np.ndarray) -> tuple[RBFInterpolator, np.ndarray]:
    """Thin-plate spline through the design (unit points (P, p) -> values (P, n)), smoothed by
    the SMOOTHING value of least leave-one-out error (whitened by ``scale``), and that
    smoothing's leave-one-out errors (P, n; zero where too few points leave none out). A DEM
    curve is noisy in its parameters too (granular flow is chaotic): an interpolant would follow
    that noise, put kinks at the design points and make the fit's Jacobian meaningless there."""
    def rbf(keep, smoothing):
        return RBFInterpolator(unit[keep], values[keep], kernel="thin_plate_spline", degree=1, smoothing=smoothing)

    everything = np.ones(len(unit), dtype=bool)
    if len(unit) <= unit.shape[1] + 2:  # leave-one-out needs points to spare beyond the linear part
        return rbf(everything, 0.0), np.zeros_like(values)
    errors = []
    for smoothing in SMOOTHING:
        error = np.zeros_like(values)
        for i in range(len(unit)):
            keep = everything.copy()
            keep[i] = False
            error[i] = rbf(keep, smoothing)(unit[i:i + 1])[0] - values[i]
        errors.append(error)
    best = int(np.argmin([np.sum((e / scale) ** 2) for e in errors]))
    return rbf(everything, SMOOTHING[best]), errors[best]


def _unit_design(dims: int, points: int, seed: int) -> np.ndarray:
    """Design in the unit cube: a grid with both ends in 1-D, a Latin hypercube in more."""
    if dims == 1:
        return np.linspace(0.0, 1.0, points)[:, None]
    return stats.qmc.LatinHypercube(d=dims, seed=seed).random(points)


def _value_sigma(p, u: float, u_sigma: float) -> float:
    if p.log:
        return float(p.from_unit(u) * math.log(p.high / p.low) * u_sigma)
    return float((p.high - p.low) * u_sigma)


def _verdict(baseline: Comparison, scored: list[EffectScore], null: NullCheck | None = None,
             replicas: int = 0) -> tuple[str, str | None]:
    """The verdict and the effect it names (or None). An effect is named only where (1) the
    baseline misfits beyond the noise band, (2) there are MIN_POINTS_PER_PARAMETER points per
    parameter of the first effect, (3) it improves BIC by CLEAR_MARGIN, (4) that is stronger
    evidence than the model's own replicas give against each other (NullCheck), (5) it removes
    at least MOSTLY % of the misfit, and (6) it beats the second effect by TELL_APART; otherwise
    the verdict says which of these failed, with the numbers. (1) is chi-square's band, the
    measurements' noise alone: beyond it, what the model's own scatter explains is (4)'s to
    say, not a band's."""
    lo, hi = baseline.chi_square_band()
    decide = ("more replicas (--replicas; with R of them this check can clear an effect only at odds of"
              " 1 in R + 1), larger samples (less scatter from packing to packing), or observables the packing"
              " moves less than the effect (e.g. the bottom-to-platen stress ratio for wall friction) would decide")
    if baseline.chi2_per_point <= hi:
        best = (f" The best candidate, {scored[0].effect}, would take it to {scored[0].chi2_per_point:.2f}"
                f" (delta-BIC {scored[0].delta_bic:+.1f}), but the data do not demand it: more precise or more"
                f" measurements, or less model scatter (larger samples, more replicas), would decide.") if scored else ""
        return (f"No effect needed: chi2/n = {baseline.chi2_per_point:.2f} is within the noise band "
                f"({lo:.2f}-{hi:.2f}) of the {baseline.n} points.{best}"), None
    if not scored:
        return "No effect could be tried.", None
    top = scored[0]
    parameters = len(top.best)
    if baseline.n < MIN_POINTS_PER_PARAMETER * parameters:
        return (f"Too few measured points to name an effect: {baseline.n} compared, and {top.effect} ({parameters}"
                f" parameter{'s' if parameters > 1 else ''}) needs {MIN_POINTS_PER_PARAMETER * parameters}; with so few, any"
                f" effect's signature matches the residual (the best, {top.effect}, gives delta-BIC {top.delta_bic:+.1f})."
                " Measure more stresses or more observables."), None
    if top.delta_bic > -CLEAR_MARGIN:
        return (f"No effect in the catalogue improves the fit by a clear margin: the best, {top.effect} at"
                f" {_values_text(top.best)}, gives delta-BIC {top.delta_bic:+.1f} (a clear margin is below {-CLEAR_MARGIN:+.0f})"
                f" and removes {top.removed_percent:.0f} % of the misfit (chi2/n {baseline.chi2_per_point:.2f} ->"
                f" {top.chi2_per_point:.2f}; noise band {lo:.2f}-{hi:.2f}). Over their priors and at this design, none of"
                f" the {len(scored)} effects tried accounts for the misfit: it lies outside their priors, in an effect"
                " not catalogued, or in the model's own scatter."), None
    if null is None:
        # unchecked, a delta-BIC says nothing of the model's scatter: on the stand-in with common
        # scatter, 1 replica named an effect for 23 of 30 data sets with nothing hidden
        return (f"The best effect, {top.effect} at {_values_text(top.best)}, gives delta-BIC {top.delta_bic:+.1f} (chi2/n"
                f" {baseline.chi2_per_point:.2f} -> {top.chi2_per_point:.2f}), but no effect is named: {unchecked_why(replicas)},"
                " so whether the model's own scatter gives as much is unknown (run --replicas 3 or more)."), None
    if not null.beyond(top.delta_bic):
        return (f"The model's own scatter can produce this evidence: the best effect, {top.effect} at {_values_text(top.best)},"
                f" gives delta-BIC {top.delta_bic:+.1f} (chi2/n {baseline.chi2_per_point:.2f} -> {top.chi2_per_point:.2f}),"
                f" and {null.text()}. The data's evidence is not beyond what the model with nothing missing gives,"
                f" so no effect is named; {decide}."), None
    unchecked = (f" Beyond the model's own scatter: {null.text()};"
                 f" with {len(null.delta_bic)} replicas scored that rules out chance at odds of 1 in {null.odds}, not more.")
    found = (f"(chi2/n {baseline.chi2_per_point:.2f} -> {top.chi2_per_point:.2f}, delta-BIC {top.delta_bic:+.1f},"
             f" signature cosine {top.signature_cosine:.2f}, strongest in {top.where})")
    if top.removed_percent < MOSTLY:
        return (f"{top.effect} at {_values_text(top.best)} helps partly: it removes {top.removed_percent:.0f} % of the"
                f" misfit {found}; most of the misfit is unexplained, so it is not named as the missing effect.{unchecked}"), None
    runner_up = next((sc for sc in scored[1:] if sc.delta_bic - top.delta_bic < TELL_APART), None)
    if runner_up is not None:
        return (f"{top.effect} at {_values_text(top.best)} and {runner_up.effect} at {_values_text(runner_up.best)} explain the"
                f" misfit about equally: delta-BIC {top.delta_bic:+.1f} and {runner_up.delta_bic:+.1f}, closer than {TELL_APART:g},"
                f" so the data do not tell them apart (chi2/n {baseline.chi2_per_point:.2f} -> {top.chi2_per_point:.2f} and"
                f" {runner_up.chi2_per_point:.2f}). No effect is named. Measure where they differ ({top.effect} acts on"
                f" {top.acts_on}; {runner_up.effect} on {runner_up.acts_on}), or calibrate each (--effect {top.effect}, --effect"
                f" {runner_up.effect}) and compare their misfits after the fit.{unchecked}"), None
    rest = (f" The rest is above the noise band ({lo:.2f}-{hi:.2f})." if top.chi2_per_point > hi else
            f" That is within the noise band ({lo:.2f}-{hi:.2f}).")
    return (f"Missing effect: {top.effect} at {_values_text(top.best)}. It removes {top.removed_percent:.0f} % of the"
            f" misfit {found}.{rest}{unchecked}"), top.effect


def unchecked_why(replicas: int) -> str:
    """Why the null check has no draws (``null_check`` gave None)."""
    if replicas < NULL_REPLICAS:
        return (f"with {replicas} replica{'s' if replicas != 1 else ''} the model's own scatter cannot be checked (each replica"
                f" left out needs {NULL_REPLICAS - 1} others to be scored against)")
    return "no replica left out could be scored against the others (they reach none of its points)"


def _values_text(values: dict) -> str:
    return ", ".join(f"{k} = {v:.3g}" for k, v in values.items())


def _next_step(d: Diagnosis) -> list[str]:
    """What to do with the verdict, and the measured points it does not rest on."""
    lines = []
    if d.baseline.outside:
        lines += [f"{len(d.baseline.outside)} measured point(s) lie outside the model's recorded stresses and are not scored"
                  f" (CSV lines {', '.join(map(str, d.baseline.outside))}).", ""]
    for line in psd_range_text(d.baseline):  # PSD points beyond the model's sieve sizes: not scored either
        lines += [line, ""] if line else []
    if d.missing is not None:
        fields = ", ".join(p.field for p in d.design.effects[d.missing].parameters)
        lines += [f"Next: `warpdem calibrate SCENARIO MEASUREMENTS --out DIR --effect {d.missing}`, with this diagnosis's"
                  f" --set, --prior and --replicas, fits {fields} with its uncertainty (the value above is the best of the"
                  " design's points); then `--set FIELD=VALUE` runs the model with it.", ""]
    return lines


def diagnosis_report(d: Diagnosis) -> str:
    """The ranking as Markdown: verdict, then one row per effect."""
    b = d.baseline
    lo, hi = b.chi_square_band()
    lines = [
        "# Diagnosis: which effect is missing", "",
        f"Baseline (effects as in the scenario, {len(d.design.replicas)} replicas): chi2/n = {b.chi2_per_point:.3g} "
        f"over {b.n} points (noise alone: {lo:.2f}-{hi:.2f}, taking the points as independent).", "",
        *([dominant, ""] if (dominant := dominant_text(b)) else []),
        ("The model's own scatter (null check): " + d.null.text() + "; the data must give stronger evidence than"
         " all of them for an effect to be named." if d.null is not None else
         f"The model's own scatter is not checked: {unchecked_why(len(d.design.replicas))}." if any(
             sc.status == "scored" for sc in d.scores) else "The model's own scatter is not checked: no effect was scored."), "",
        f"**{d.verdict}**", "",
        *_next_step(d),
        "| rank | effect | best values | chi2/n | misfit removed | delta-BIC | signature match | strongest in | acts on |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for rank, sc in enumerate(d.scores, start=1):
        if sc.status != "scored":
            lines.append(f"| - | {sc.effect} | {sc.status} | | | | | | {sc.acts_on} |")
            continue
        best = _values_text(sc.best)
        lines.append(
            f"| {rank} | {sc.effect} | {best} | {sc.chi2_per_point:.3g} | {sc.removed_percent:.0f} % | "
            f"{sc.delta_bic:+.1f} | {sc.signature_cosine:+.2f} | {sc.where} | {sc.acts_on} |"
        )
    return "\n".join(lines) + "\n"


# calibration_report's words for the fit's Comparison.noise_place
FIT_NOISE_VERDICTS = {
    "above": "still above the noise level.",
    "below": ("below the noise level: closer to the data than the stated noise allows, so the sigmas (the measurements',"
              " the model's scatter or its PSD resolution) are overstated, and so are the fit's intervals."),
    "within": "at the noise level.",
}


def calibration_report(c: Calibration) -> str:
    fitted = ", ".join(f"{k} = {v:.4g} +- {c.sigma[k]:.2g}" for k, v in c.values.items())
    prior = ", ".join(f"{k} = {v:.4g}" for k, v in c.prior_values.items())
    lo, hi = c.after.noise_band()
    rows = [("before (effect off)", c.before), (f"effect at the prior centre ({prior})", c.at_prior), (f"after the fit ({fitted})", c.after)]
    alone = ", ".join(f"{k} +- {s:.2g}" for k, s in c.sigma_measured.items())
    scatter = ("the model's own scatter at the fit included" if c.replicas > 1 else
               "**the model's own scatter not included: one replica has none to measure** (run --replicas 3 or more)")
    lines = [f"# Calibration of {c.effect}", "",
             f"Fitted: {fitted} (1 sigma, {scatter}; the measurements' noise alone would give {alone}).", ""]
    # with one replica the model's part of sigma is the emulator's alone, on no degrees of freedom
    # a t could take: no interval is made up for it
    intervals = [f"{k}: 68 % {v:.4g} +- {c.interval(k, 0.68):.2g}, 95 % +- {c.interval(k, 0.95):.2g}"
                 + (f" (Student's t, {c.degrees_of_freedom(k):.1f} degrees of freedom)" if np.isfinite(c.degrees_of_freedom(k)) else "")
                 for k, v in c.values.items() if np.isfinite(c.sigma[k])] if c.replicas > 1 else []
    if intervals:
        lines += [f"Intervals: {'; '.join(intervals)}. The model's part of sigma rests on {c.replicas} replicas ({c.replicas - 1}"
                  " degrees of freedom): where it dominates, sigma alone covers the truth less often than 68 % (in 57 % of"
                  " fits at 3 replicas on the analytic stand-in).", ""]
    for k, side in c.at_bound.items():
        low, high = c.prior_range[k]
        lines += [f"**{k} ended on the {side} bound of its prior ({low:g}-{high:g})**: the data may want a value beyond it,"
                  " and its sigma says nothing of how far. Widen --prior and calibrate again before using it.", ""]
    unseen = [k for k, s in c.sigma.items() if not np.isfinite(s)]
    if unseen:
        lines += [f"The measurements do not constrain {', '.join(unseen)}: over its prior the effect changes nothing they"
                  " measure (its sigma is infinite). Measure where it acts, or leave it out.", ""]
    for k in c.unconstrained:
        low, high = c.prior_range[k]
        lines += [f"**{k} is unconstrained by these data**: its 1-sigma ({c.sigma[k]:.2g}) is at or above the width of its"
                  f" prior ({low:g}-{high:g}), so {c.values[k]:.4g} is where the emulator's fit ended, not a value the data"
                  " pin down; the model's own scatter swamps what the effect does here. More replicas (--replicas), a"
                  " larger sample or observables the effect moves more would be needed.", ""]
    if c.fit_failed():
        worse = "the prior's centre" if c.at_prior.chi2_per_point <= c.before.chi2_per_point else "the effect off"
        lines += [f"**The fit failed: the model run at the fitted values misfits the data more than at {worse}** (chi2/n"
                  f" {c.after.chi2_per_point:.3g} against {min(c.at_prior.chi2_per_point, c.before.chi2_per_point):.3g}),"
                  f" where the emulator predicted {c.emulated_chi2_per_point:.3g}. The model's response to {c.effect} is"
                  " rougher between the design runs than they resolve (granular flow is chaotic, the more so in a small"
                  " sample). Do not use the fitted values: run more design points (--points) or replicas (--replicas), a"
                  " narrower prior (--prior), or a larger sample.", ""]
    beyond = (f"; {c.not_scored} measured point(s) beyond them are not scored" if c.not_scored else "")
    lines += [f"Misfits of the model runs over the same {c.after.n} points, those the baseline replicas (and the runs"
              f" at the prior's centre and the fit) reach{beyond}:", ""]
    lines += ["| model | chi2/n | points |", "|---|---|---|"]
    lines += [f"| {label} | {cmp.chi2_per_point:.3g} | {cmp.n} |" for label, cmp in rows]
    lines += [f"| the emulator's prediction at the fit (over the baseline's points) | {c.emulated_chi2_per_point:.3g} | {c.emulated_points or c.after.n} |"]
    if c.after.chi2_per_point >= c.before.chi2_per_point:
        lines += ["", f"The fit did not lower the misfit: chi2/n {c.after.chi2_per_point:.3g} at the fit against"
                  f" {c.before.chi2_per_point:.3g} with the effect off."]
    if c.emulated_chi2_per_point >= c.before.chi2_per_point:
        lines += ["", f"The emulator's own best ({c.emulated_chi2_per_point:.3g}) is no better than the model with the effect"
                  f" off ({c.before.chi2_per_point:.3g}): it does not follow the runs closely enough to trust its fit."]
    noise = "The measurements' noise and the model's scatter at the fit give" if c.after.simulated else "The measurements' noise gives"
    lines += ["", f"{noise} chi2/n in {lo:.2f}-{hi:.2f} (95 %, the points"
              " taken as independent, the fitted parameters' degrees of freedom taken off): the fitted model is "
              + FIT_NOISE_VERDICTS[c.after.noise_place()]]
    if not c.fit_failed() and not c.at_bound:
        settings = " ".join(f"--set {k}={v:.4g}" for k, v in c.values.items())
        lines += ["", f"To run the model with it: `{settings}`. The value is this model's: its runs load one specimen"
                  " deposited with the scenario's contact law ([deposition] share = \"packing\"), so a sample prepared"
                  " otherwise (deposited with the effect acting, say) can call for another."]
    return "\n".join(lines) + "\n"
