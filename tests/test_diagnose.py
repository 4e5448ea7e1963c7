"""Diagnosis and calibration against hidden effects, on an analytic stand-in for the DEM.

The stand-in gives each effect of the catalogue its expected signature (wall friction: porosity
up at every stress; rolling resistance: porosity up at low stress; breakage: particle count and
broken fraction up, porosity down, past a strength; static fatigue: breakage earlier) plus a
packing-seed scatter, so the statistics of diagnose/calibrate are tested with a known truth in
seconds. The same workflow drives the DEM through ``batch.run_variants``.
"""
import functools

import numpy as np
import pytest

from warpdem.compare import CompareError, ModelCurves
from warpdem.diagnose import CLEAR_MARGIN, calibrate, calibration_report, diagnose, diagnosis_report, null_check, run_design
from warpdem.effects import EFFECTS, with_priors
from warpdem.measurements import parse_measurements
from warpdem.scenario import derive_world, parse_scenario
from warpdem.synthetic import synthetic_measurements

LEVELS = np.concatenate([[0.1], np.arange(0.5, 10.01, 0.5)])
PRIORS = with_priors(EFFECTS, {"breakage.sigma_lim0_MPa": (2.0, 8.0)})
SIGMA = {"porosity": 0.3, "particle_count": 2.0, "broken_fraction": 0.02}
STRONG = "[grains]\ncount = 100\n[breakage]\nenabled = true\nsigma_lim0_MPa = 5.0\n"
NO_BREAKAGE = "[grains]\ncount = 100\n"


def analytic_model(scenario, worlds, device="cpu", client=None, deposits=None, common_sigma=0.0) -> ModelCurves:
    """The stand-in's curves. Each packing seed scatters the porosity by 0.2 points at each level
    apart and, where ``common_sigma`` is given, by that much more at every level alike (a sample
    denser than another throughout)."""
    curves = {k: [] for k in ("world", "stress_MPa", "porosity_percent", "particle_count", "broken_percent")}
    for w, world in enumerate(worlds):
        rng = np.random.default_rng(1000 + world.seed)
        scatter = rng.normal(0.0, 0.2, len(LEVELS))
        if common_sigma > 0:
            scatter += rng.normal(0.0, common_sigma)
        porosity = 42.0 - 3.0 * np.log1p(LEVELS) + scatter
        porosity += 5.0 * world.contact.wall_friction + 8.0 * world.contact.rolling_friction * np.exp(-LEVELS / 2.0)
        count, broken = np.full(len(LEVELS), 100.0), np.zeros(len(LEVELS))
        b = world.breakage
        if b.enabled:
            strength = b.sigma_lim0_MPa * (b.weibull_modulus / 3.0) ** 0.3
            if b.fatigue_time_s > 0:
                strength *= 1.0 - 0.1 * np.log10(0.1 / b.fatigue_time_s)
            excess = np.maximum(LEVELS - strength, 0.0)
            count += 20.0 * excess
            broken = np.minimum(8.0 * excess, 100.0)
            porosity -= 0.8 * excess
        for k, v in zip(curves, (np.full(len(LEVELS), w), LEVELS, porosity, count, broken)):
            curves[k].append(v)
    table = {k: np.concatenate(v) for k, v in curves.items()}
    psd = {k: np.array([]) for k in ("world", "stress_MPa", "diameter_mm", "percent_finer")}
    return ModelCurves(table, psd, [w.name for w in worlds])


def _measure(base_text, hidden: dict, seed=77):
    """Measurements of the stand-in with ``hidden`` overrides, a packing seed of its own, noise."""
    scenario = parse_scenario(base_text)
    world = derive_world(scenario.worlds[0], "truth", seed, hidden)
    model = analytic_model(scenario, [world])
    return scenario, synthetic_measurements(model, 0, LEVELS[1:], SIGMA, seed=seed)


CASES = [
    ("wall_friction", STRONG, {"contact.wall_friction": 0.35}),
    ("rolling_resistance", STRONG, {"contact.rolling_friction": 0.3}),
    ("static_fatigue", STRONG, {"breakage.fatigue_time_s": 3e-3}),
    ("breakage", NO_BREAKAGE, {"breakage.enabled": True, "breakage.sigma_lim0_MPa": 4.0, "breakage.weibull_modulus": 3.0}),
]


def _effective_strength(values):
    """What the stand-in (like a cup of near-monosize grains) can see of sigma_lim0 and m."""
    return values["breakage.sigma_lim0_MPa"] * (values["breakage.weibull_modulus"] / 3.0) ** 0.3


@pytest.mark.parametrize("effect, base, hidden", CASES, ids=[c[0] for c in CASES])
def test_hidden_effect_is_ranked_first_recovered_and_fitted_to_noise(effect, base, hidden, tmp_path):
    """Measured with one effect on, handed over with it off: the effect is ranked first with a
    clear delta-BIC and a matching signature; its fitted value is within 3 sigma of the truth
    with sigma under 20 % of it (breakage: the effective strength within 5 %, as sigma_lim0 and m
    trade off); the fitted model's misfit is inside the noise band and the fit history falls."""
    scenario, data = _measure(base, hidden)
    design = run_design(scenario, PRIORS, replicas=4, points=7, runner=analytic_model)
    d = diagnose(scenario, data, design)
    report = diagnosis_report(d)
    assert d.missing == effect, report
    assert d.scores[0].delta_bic < -10 and d.scores[0].signature_cosine > 0.6, report
    assert f"Next: `warpdem calibrate SCENARIO MEASUREMENTS --out DIR --effect {effect}`" in report  # what to do with it
    fit = calibrate(scenario, data, effect, design, replicas=4, runner=analytic_model)
    if effect == "breakage":
        assert _effective_strength(fit.values) == pytest.approx(_effective_strength(hidden), rel=0.05), fit.values
    else:
        (field, true), = [(f, v) for f, v in hidden.items()]
        assert abs(fit.values[field] - true) < 3 * fit.sigma[field] and fit.sigma[field] < 0.2 * true, (fit.values, fit.sigma)
    assert fit.before.chi2_per_point > 1.5 and fit.after.at_noise_level(), (fit.before.chi2_per_point, fit.after.chi2_per_point)
    assert fit.history[-1] < fit.history[0]
    assert not fit.fit_failed() and "The fit failed" not in calibration_report(fit)
    assert "To run the model with it: `" + " ".join(f"--set {k}={v:.4g}" for k, v in fit.values.items()) in calibration_report(fit)
    if effect == "wall_friction":  # the fit drawn as model against data, before and after
        from warpdem.plots import plot_calibration_fit

        path = plot_calibration_fit(fit, tmp_path / "calibration_fit.png")
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 20_000


def test_a_fit_the_model_does_not_bear_out_is_reported_as_failed():
    """The model run at the fit misfits the data more than at the prior's centre (here a
    stand-in that shifts the porosity of the runs at the fitted values alone, as the tiny cup's
    chaotic response to wall friction did to a README example: chi2/n 4.47 at the fit, 0.87 at
    the prior's centre, 1.83 predicted): the report says the fit failed and not to use it."""
    def astray(shift):
        def runner(scenario, worlds, **kwargs):
            model = analytic_model(scenario, worlds, **kwargs)
            for w, world in enumerate(worlds):
                if world.name.startswith("fit-"):
                    model.curves["porosity_percent"][model.curves["world"] == w] += shift
            return model
        return runner

    scenario, data = _measure(NO_BREAKAGE, {"contact.wall_friction": 0.35})
    fit = calibrate(scenario, data, "wall_friction", replicas=3, runner=astray(3.0), points=5)
    assert fit.after.chi2_per_point > fit.at_prior.chi2_per_point and fit.fit_failed() is True  # a bool calibration.json can hold
    assert fit.emulated_chi2_per_point < 2.0  # the emulator saw nothing wrong
    text = calibration_report(fit)
    assert "**The fit failed: the model run at the fitted values misfits the data more than at" in text
    assert "Do not use the fitted values" in text and "the emulator's prediction at the fit" in text
    assert "To run the model with it" not in text
    # a fit at the noise level a little above the prior's centre (the scatter of the runs, a
    # reviewer's case: 0.550 against 0.532) has not failed
    fit = calibrate(scenario, data, "wall_friction", replicas=3, runner=astray(0.25), points=5)
    assert fit.after.chi2_per_point > fit.at_prior.chi2_per_point and fit.after.at_noise_level(), fit.after.chi2_per_point
    assert not fit.fit_failed() and "The fit failed" not in calibration_report(fit)


def _zigzag(scenario, worlds, **kwargs):
    """The stand-in with a wall friction that acts unevenly (its packings differ from one value
    to the next, as the DEM's do when each variant deposits its own): +4, +8, +1 and +3 points
    of porosity at 0.15, 0.3, 0.45 and 0.6, where the smoothing emulator cannot follow it."""
    model = analytic_model(scenario, worlds, **kwargs)
    for w, world in enumerate(worlds):
        friction = world.contact.wall_friction
        model.curves["porosity_percent"][model.curves["world"] == w] += (
            -5.0 * friction + np.interp(friction, [0.0, 0.15, 0.3, 0.45, 0.6], [0.0, 4.0, 8.0, 1.0, 3.0]))
    return model


def test_a_design_run_that_fits_better_than_the_emulator_is_the_evidence():
    """Hidden wall friction 0.45, which a design run hits, while the emulator smooths the
    uneven response: diagnose names wall friction at 0.45 (the emulator alone named rolling
    resistance, and credited wall friction with -167 % of the misfit removed)."""
    scenario = parse_scenario(NO_BREAKAGE)
    truth = derive_world(scenario.worlds[0], "truth", 77, {"contact.wall_friction": 0.45})
    data = synthetic_measurements(_zigzag(scenario, [truth]), 0, LEVELS[1:], {"porosity": 0.3}, seed=77)
    chosen = {k: PRIORS[k] for k in ("wall_friction", "rolling_resistance")}
    d = diagnose(scenario, data, run_design(scenario, chosen, replicas=4, points=5, runner=_zigzag))
    assert d.missing == "wall_friction", diagnosis_report(d)
    assert d.scores[0].best["contact.wall_friction"] == pytest.approx(0.45) and d.scores[0].removed_percent > 80
    assert all(s.removed_percent >= 0.0 for s in d.scores)  # each contains its own baseline


def test_no_hidden_effect_needs_no_effect():
    scenario, data = _measure(STRONG, {})
    d = diagnose(scenario, data, run_design(scenario, PRIORS, replicas=4, points=7, runner=analytic_model))
    assert d.missing is None and d.verdict.startswith("No effect needed"), diagnosis_report(d)


def test_fatigue_is_not_tried_without_breakage():
    scenario, data = _measure(NO_BREAKAGE, {"contact.wall_friction": 0.3})
    d = diagnose(scenario, data, run_design(scenario, PRIORS, replicas=3, points=5, runner=analytic_model))
    skipped = {s.effect: s.status for s in d.scores if s.status != "scored"}
    assert skipped == {"static_fatigue": "not tried: needs breakage on"}


def test_a_chosen_effect_may_need_one_left_out():
    """diagnose over static fatigue alone (``--effects static_fatigue``): its prerequisite,
    breakage, is on in the scenario though not among the chosen effects, so it is tried."""
    scenario, data = _measure(STRONG, {"breakage.fatigue_time_s": 3e-3})
    chosen = {"static_fatigue": PRIORS["static_fatigue"]}
    d = diagnose(scenario, data, run_design(scenario, chosen, replicas=3, points=5, runner=analytic_model))
    assert [s.effect for s in d.scores] == ["static_fatigue"] and d.missing == "static_fatigue", diagnosis_report(d)


def test_the_stated_sigma_covers_the_truth_when_the_scatter_is_common_to_every_stress():
    """A sample denser than another at every stress looks like wall friction (porosity up at
    every stress), so the data cannot tell 0.3 points of such scatter from 0.06 of wall
    friction, however many levels are measured; calibrate's sigma must say so. Over 60 truths,
    each with packings of its own: the truth within 3 stated sigmas at least 85 % of the time,
    and the median |fit - truth| / sigma between 0.4 and 1.1 (0.67 for an exact Gaussian sigma).
    A sigma taken from 4 replicas is itself uncertain, like Student's t with 3 degrees of
    freedom (94 % within 3, median 0.76); measured: 92 %, 0.87. The fit's Jacobian alone, which
    takes the scatter as independent from level to level, gave 62 % and 2.3."""
    runner = functools.partial(analytic_model, common_sigma=0.3)
    field, true = "contact.wall_friction", 0.35
    pulls = []
    for k in range(60):
        scenario = parse_scenario(f"[run]\nseed = {1000 + 10 * k}\n" + NO_BREAKAGE)
        truth = derive_world(scenario.worlds[0], "truth", 1007 + 10 * k, {field: true})
        data = synthetic_measurements(runner(scenario, [truth]), 0, LEVELS[1:], {"porosity": 0.3}, seed=k)
        fit = calibrate(scenario, data, "wall_friction", replicas=4, runner=runner, points=7)
        pulls.append((fit.values[field] - true) / fit.sigma[field])
    pulls = np.abs(pulls)
    assert np.mean(pulls < 3) >= 0.85 and 0.4 < np.median(pulls) < 1.1, (np.mean(pulls < 3), np.median(pulls))


def test_a_parameter_the_data_cannot_see_gets_no_finite_sigma():
    """Static fatigue with breakage on but a strength no stress reaches (60 MPa against 10):
    the effect changes nothing the data measure, so calibrate's sigma is infinite, not the
    "+- 0" a pseudo-inverse of a zero Fisher matrix gave; with breakage off calibrate refuses."""
    scenario, data = _measure(STRONG.replace("sigma_lim0_MPa = 5.0", "sigma_lim0_MPa = 60.0"), {})
    fit = calibrate(scenario, data, "static_fatigue", replicas=3, runner=analytic_model, points=5)
    assert fit.sigma["breakage.fatigue_time_s"] == np.inf
    assert "The measurements do not constrain breakage.fatigue_time_s" in calibration_report(fit)
    scenario, data = _measure(NO_BREAKAGE, {})
    with pytest.raises(CompareError, match="static_fatigue needs breakage on in"):
        calibrate(scenario, data, "static_fatigue", replicas=3, runner=analytic_model, points=5)


def test_measurements_outside_the_loading_fail_before_the_design_runs():
    """Every measured stress above the target: a CompareError naming the CSV and the stresses
    the model records, before one design run (not a ZeroDivisionError after all of them)."""
    scenario = parse_scenario(NO_BREAKAGE + "[loading]\ntarget_stress_MPa = 10.0\n", "cup.toml")
    data = parse_measurements("observable,stress_MPa,diameter_mm,value,sigma,source\nporosity,50,,40,0.3,lab\n", "lab.csv")

    def no_run(*args, **kwargs):
        raise AssertionError("the design ran")

    with pytest.raises(CompareError, match=r"lab\.csv: no measured point .* 0\.1-10 MPa .* of cup\.toml\); the measurements are at 50 MPa"):
        diagnose(scenario, data, runner=no_run)
    with pytest.raises(CompareError, match=r"lab\.csv: no measured point"):
        calibrate(scenario, data, "wall_friction", runner=no_run)
    # a pore observable while the runs extract no pore network: named by its line, before any run
    # (it was found after the whole design, as "which this run does not have")
    data = parse_measurements("observable,stress_MPa,diameter_mm,value,sigma,source\nporosity,5,,40,0.3,lab\n"
                              "pore_count,5,,300,20,lab\n", "lab.csv")
    for study in (lambda: diagnose(scenario, data, runner=no_run), lambda: calibrate(scenario, data, "wall_friction", runner=no_run)):
        with pytest.raises(CompareError, match=r"lab\.csv:3: observable pore_count needs the pore network of every run: set \[run\] pore_voxel_size_mm"):
            study()


@pytest.mark.parametrize("stress, argv, words", [
    (5, ["--replicas", "0"], "--replicas: must be >= 1, got 0"),
    (5, ["--workers", "-1"], "--workers: must be >= 1 (0: one per CPU core), got -1"),
    (5, ["--points", "0"], "--points: must be >= 3 for an effect of 2 parameter(s)"),
    (5, ["--effects", "wall_friction", "--points", "1"], "--points: must be >= 2 for an effect of 1 parameter(s)"),
    (5, ["--effects", "wall_friction,friction"], "--effects wall_friction,friction: unknown friction"),
    # found by a review: "," ran the baseline alone and reported an empty ranking, "" every effect
    (5, ["--effects", ","], "--effects ',': names no effect"),
    (5, ["--effects", ""], "--effects '': names no effect"),
    (50, [], "no measured point lies within the stresses the model records, 0.1-40 MPa"),
])
def test_diagnose_checks_its_options_before_making_the_report_directory(tmp_path, capsys, monkeypatch, stress, argv, words):
    import warpdem.diagnose
    from warpdem.cli import main

    def no_design(*args, **kwargs):  # the options are checked before any run: a design here is the bug
        raise ValueError("the design ran")

    monkeypatch.setattr(warpdem.diagnose, "run_design", no_design)
    (tmp_path / "cup.toml").write_text(NO_BREAKAGE)
    (tmp_path / "lab.csv").write_text(f"observable,stress_MPa,diameter_mm,value,sigma,source\nporosity,{stress},,40,0.3,lab\n")
    out = tmp_path / "report"
    assert main(["diagnose", str(tmp_path / "cup.toml"), str(tmp_path / "lab.csv"), "--out", str(out), *argv]) == 2
    assert words in capsys.readouterr().err
    assert not out.exists()


def test_calibrate_checks_its_options_before_making_the_report_directory(tmp_path, capsys):
    from warpdem.cli import main

    (tmp_path / "cup.toml").write_text(NO_BREAKAGE)
    (tmp_path / "lab.csv").write_text("observable,stress_MPa,diameter_mm,value,sigma,source\nporosity,5,,40,0.3,lab\n")
    out = tmp_path / "report"
    for options, words in ((["--effect", "breakage", "--points", "2"], "--points: must be >= 3"),
                           (["--effect", "friction"], "--effect friction: unknown friction"),
                           (["--effect", "wall_friction", "--replicas", "0"], "--replicas: must be >= 1"),
                           (["--effect", "static_fatigue"], "static_fatigue needs breakage on in")):
        assert main(["calibrate", str(tmp_path / "cup.toml"), str(tmp_path / "lab.csv"), "--out", str(out), *options]) == 2
        assert words in capsys.readouterr().err
        assert not out.exists()


def test_study_json_is_strict_json():
    """diagnosis.json and calibration.json hold an effect not tried (nan scores), an
    unconstrained sigma (inf) and numpy values: strict JSON has null for the first two (the
    files had held NaN, which jq and JavaScript refuse), and calibrate had crashed on a numpy bool."""
    import json

    from warpdem.results import json_text

    text = json_text({"nan": float("nan"), "inf": np.float64(np.inf), "failed": np.bool_(True), "values": np.array([1.5, np.nan]),
                      "scalar": np.array(2.5),
                      "rows": [{"chi2": np.float32(2.0), "count": np.int64(3)}]})
    assert json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in strict JSON")) == {
        "nan": None, "inf": None, "failed": True, "values": [1.5, None], "scalar": 2.5, "rows": [{"chi2": 2.0, "count": 3}]}


COMMON = functools.partial(analytic_model, common_sigma=3.0)  # packing scatter common to every stress, 10x the noise


def _common_scatter_diagnosis(k: int, hidden: dict, sigma: dict, replicas: int = 4):
    scenario = parse_scenario(f"[run]\nseed = {2000 + 10 * k}\n" + NO_BREAKAGE)
    truth = derive_world(scenario.worlds[0], "truth", 2007 + 10 * k, hidden)
    data = synthetic_measurements(COMMON(scenario, [truth]), 0, LEVELS[1:], sigma, seed=k)
    return diagnose(scenario, data, run_design(scenario, PRIORS, replicas=replicas, points=5, runner=COMMON))


def test_the_models_own_scatter_is_not_named_a_missing_effect():
    """Packing scatter common to every stress and 10x the noise (a sample denser than another
    throughout, which looks like wall friction), nothing hidden, porosity measured, 4
    replicas: over 60 data sets diagnose names no effect in at least 90 %. Measured: 56 of 60
    (93 %); before the null check and the replicas' mean's own s^2/R, 49 of 60 (82 %: wall
    friction 6, breakage 5). With R replicas the null check is a rank test that a model lacking
    nothing passes about once in R at most (NullCheck); it is conservative (a left-out replica
    is scored against R - 1), hence the measured rate. Where an effect is refused, the verdict
    says the model's own scatter can produce the evidence, with the replicas' numbers."""
    named, refused = [], []
    for k in range(60):
        d = _common_scatter_diagnosis(k, {}, {"porosity": 0.3})
        named.append(d.missing)
        if d.verdict.startswith("The model's own scatter can produce this evidence"):
            refused.append(d)
    assert np.mean([m is None for m in named]) >= 0.9, named
    assert refused, "no data set needed the null check"
    d = refused[0]
    assert d.missing is None and d.null is not None and len(d.null.delta_bic) == 4
    assert d.scores[0].delta_bic < -CLEAR_MARGIN and d.scores[0].delta_bic >= d.null.threshold()
    assert f"{d.scores[0].delta_bic:+.1f}" in d.verdict and f"{d.null.most:+.1f}" in d.verdict and "--replicas" in d.verdict
    assert "null check" in diagnosis_report(d)


def test_a_clearly_hidden_effect_is_still_found_beyond_the_models_scatter():
    """The same scatter, breakage hidden (strength 4 MPa, seen in the particle count, which the
    packing does not scatter): named in all of 20 data sets, beyond every null draw."""
    hidden = {"breakage.enabled": True, "breakage.sigma_lim0_MPa": 4.0, "breakage.weibull_modulus": 3.0}
    for k in range(20):
        d = _common_scatter_diagnosis(k, hidden, {"porosity": 0.3, "particle_count": 2.0})
        assert d.missing == "breakage" and d.null.beyond(d.scores[0].delta_bic), diagnosis_report(d)
        assert d.verdict.startswith("Missing effect: breakage") and "Beyond the model's own scatter" in d.verdict


def test_the_null_check_scores_each_replica_left_out_against_the_others():
    """Replica j left out, with noise of the measurements' sigma, is compared against the mean
    of the others: its baseline chi2/n is what compare gives for those, reproducibly."""
    scenario, data = _measure(NO_BREAKAGE, {"contact.wall_friction": 0.35})
    design = run_design(scenario, PRIORS, replicas=3, points=5, runner=analytic_model)
    d = diagnose(scenario, data, design)
    again = null_check(design, d.baseline)
    assert again.delta_bic == d.null.delta_bic and again.replicas == ["baseline-0", "baseline-1", "baseline-2"]
    # replica 1 left out: no noise would leave only the others' scatter (the first replica's packing is the design's)
    p = d.baseline.points
    truth = ModelCurves.values(design.model, "porosity", p["stress_MPa"], p["diameter_mm"], [1])[0]
    assert np.isfinite(truth).all() and len(again.chi2_per_point) == 3 and min(again.chi2_per_point) > 0


def test_an_effect_that_removes_little_of_the_misfit_is_not_named():
    """A verdict names an effect only if it removes most of the misfit: one that removes 20 %
    with a delta-BIC of -30 "helps partly; most of the misfit is unexplained"; one that cannot
    clear the margin is reported with what was found (its value, delta-BIC and share), not as
    "another cause"."""
    from warpdem.diagnose import EffectScore, NullCheck, _verdict

    scenario, data = _measure(NO_BREAKAGE, {"contact.wall_friction": 0.35})
    baseline = diagnose(scenario, data, run_design(scenario, PRIORS, replicas=3, points=5, runner=analytic_model)).baseline
    chi2 = baseline.chi2
    partly = EffectScore("rolling_resistance", "scored", best={"contact.rolling_friction": 0.2}, chi2=0.8 * chi2,
                         chi2_per_point=0.8 * baseline.chi2_per_point, removed_percent=20.0, delta_bic=-30.0,
                         signature_cosine=0.4, where="porosity, 0-8 MPa")
    null = NullCheck([-1.0, +2.0, +3.0], ["wall_friction"] * 3, [1.0, 1.1, 0.9], ["a", "b", "c"])
    verdict, missing = _verdict(baseline, [partly], null, 3)
    assert missing is None and "helps partly" in verdict and "most of the misfit is unexplained" in verdict, verdict
    weak = EffectScore("rolling_resistance", "scored", best={"contact.rolling_friction": 0.2}, chi2=0.98 * chi2,
                       chi2_per_point=0.98 * baseline.chi2_per_point, removed_percent=2.0, delta_bic=+0.5, signature_cosine=0.1)
    verdict, missing = _verdict(baseline, [weak], null, 3)
    assert missing is None and "another cause" not in verdict and "+0.5" in verdict and "removes 2 %" in verdict, verdict


def test_the_null_checks_odds_count_the_replicas_scored_not_those_run():
    """Of 3 replicas, one the others could not score (they reach none of its points): the
    check rests on 2 draws, so the verdict's odds are 1 in 3, not 1 in 4, and the text names
    the replica left unscored."""
    from warpdem.diagnose import EffectScore, NullCheck, _verdict

    scenario, data = _measure(NO_BREAKAGE, {"contact.wall_friction": 0.35})
    baseline = diagnose(scenario, data, run_design(scenario, PRIORS, replicas=3, points=5, runner=analytic_model)).baseline
    strong = EffectScore("wall_friction", "scored", best={"contact.wall_friction": 0.35}, chi2=0.05 * baseline.chi2,
                         chi2_per_point=0.05 * baseline.chi2_per_point, removed_percent=95.0, delta_bic=-80.0,
                         signature_cosine=0.95, where="porosity, 0-8 MPa")
    null = NullCheck([-1.0, +2.0], ["wall_friction"] * 2, [1.0, 1.1], ["a", "b"], not_scored=["c"])
    assert null.odds == 3 and NullCheck([-1.0] * 30, [""] * 30, [1.0] * 30, [""] * 30).odds == 20
    verdict, missing = _verdict(baseline, [strong], null, 3)
    assert missing == "wall_friction", verdict
    assert "with 2 replicas scored that rules out chance at odds of 1 in 3, not more" in verdict, verdict
    assert "(c could not be scored: the other replicas reach none of its points)" in verdict, verdict


def test_calibrate_scores_before_and_after_on_the_same_points_and_flags_an_unconstrained_value():
    """The runs at the prior and the fit reach further than the baseline (a stand-in whose
    runs with the effect on record to 12 MPa): before, at the prior and after are all over the
    baseline's points, and the report says how many; a sigma as wide as the prior is flagged
    "unconstrained by these data"; the figure's title says whether the misfit fell."""
    def further(scenario, worlds, **kwargs):
        model = analytic_model(scenario, worlds, **kwargs)
        short = [w for w, world in enumerate(worlds) if not world.name.startswith(("prior-", "fit-"))]
        keep = ~np.isin(model.curves["world"], short) | (model.curves["stress_MPa"] <= 8.0)
        model.curves = {k: v[keep] for k, v in model.curves.items()}
        return model

    scenario, data = _measure(NO_BREAKAGE, {"contact.wall_friction": 0.35})
    fit = calibrate(scenario, data, "wall_friction", replicas=3, runner=further, points=5)
    assert fit.before.n == fit.at_prior.n == fit.after.n == np.sum(data.stress_MPa <= 8.0) < len(data)
    assert fit.not_scored == len(data) - fit.before.n
    text = calibration_report(fit)
    assert f"over the same {fit.after.n} points" in text and f"{fit.not_scored} measured point(s) beyond them" in text
    # a sigma at or above the prior's width
    import dataclasses
    wide = dataclasses.replace(fit, sigma={"contact.wall_friction": 1.2 * 0.6}, unconstrained=["contact.wall_friction"])
    assert "**contact.wall_friction is unconstrained by these data**" in calibration_report(wide)
    scenario, data = _measure(NO_BREAKAGE, {})
    flat = calibrate(scenario, data, "wall_friction", replicas=3, runner=COMMON, points=5)
    assert (flat.sigma["contact.wall_friction"] >= 0.6) == (flat.unconstrained == ["contact.wall_friction"])
    from warpdem.plots import plot_calibration
    worse = dataclasses.replace(fit, after=fit.before, before=fit.after)
    import matplotlib.pyplot as plt
    figures = []
    real_save = __import__("warpdem.plots", fromlist=["save_figure"]).save_figure
    import warpdem.plots as plots
    plots.save_figure = lambda fig, path, dpi=150: figures.append(fig.axes[0].get_title()) or path
    try:
        plot_calibration(worse, "unused.png")
    finally:
        plots.save_figure = real_save
        plt.close("all")
    assert "the fit did not lower the misfit" in figures[0]


def test_the_cli_writes_the_null_check_into_diagnosis_json(tmp_path, monkeypatch):
    """warpdem diagnose's JSON holds the verdict, every score (an effect not tried as nulls) and
    the null check's evidence per left-out replica with the threshold the data had to beat."""
    import json

    import warpdem.diagnose
    from warpdem.cli import main
    from warpdem.synthetic import measurements_csv

    scenario, data = _measure(STRONG, {"contact.wall_friction": 0.35})
    (tmp_path / "cup.toml").write_text(STRONG)
    (tmp_path / "lab.csv").write_text(measurements_csv(data))
    real = warpdem.diagnose.run_design
    monkeypatch.setattr(warpdem.diagnose, "run_design", lambda *args, **kwargs: real(*args, **{**kwargs, "runner": analytic_model}))
    out = tmp_path / "report"
    assert main(["diagnose", str(tmp_path / "cup.toml"), str(tmp_path / "lab.csv"), "--out", str(out), "--workers", "1",
                 "--replicas", "4", "--points", "7", "--prior", "breakage.sigma_lim0_MPa=2:8"]) == 0
    saved = json.loads((out / "diagnosis.json").read_text(), parse_constant=lambda name: pytest.fail(f"{name} in strict JSON"))
    null = saved["null_check"]
    assert len(null["delta_bic"]) == len(null["replicas"]) == 4 and null["threshold_delta_bic"] == min(null["delta_bic"])
    assert saved["missing"] == "wall_friction" and saved["scores"][0]["delta_bic"] < null["threshold_delta_bic"]


def test_calibrate_names_runs_that_stopped_before_every_point():
    """The runs at the fit stop at 0.2 MPa, below every measured point: calibrate says which
    runs reached what (it had blamed the measurements, after all its runs), and where they stop
    at 3 MPa it scores the three misfits on the points all reach."""
    def short(limit):
        def runner(scenario, worlds, **kwargs):
            model = analytic_model(scenario, worlds, **kwargs)
            stopped = [w for w, world in enumerate(worlds) if world.name.startswith("fit-")]
            keep = ~np.isin(model.curves["world"], stopped) | (model.curves["stress_MPa"] <= limit)
            model.curves = {k: v[keep] for k, v in model.curves.items()}
            return model
        return runner

    scenario, data = _measure(NO_BREAKAGE, {"contact.wall_friction": 0.35})
    fit = calibrate(scenario, data, "wall_friction", replicas=3, runner=short(3.0), points=5)
    assert fit.before.n == fit.at_prior.n == fit.after.n < len(data) and fit.not_scored == len(data) - fit.before.n
    with pytest.raises(CompareError, match="the model's runs at the prior's centre reached 10 MPa and at the fit reached 0.1 MPa"):
        calibrate(scenario, data, "wall_friction", replicas=3, runner=short(0.2), points=5)


def test_without_replicas_enough_for_the_null_check_no_effect_is_named():
    """With 1 or 2 replicas the null check has no draws (against one other replica s is 0):
    the verdict names no effect and says why (1 replica had named one for 23 of 30 data sets
    with nothing hidden, where scatter is common to every stress)."""
    scenario, data = _measure(STRONG, {"contact.wall_friction": 0.35})
    for replicas in (1, 2):
        design = run_design(scenario, PRIORS, replicas=replicas, points=7, runner=analytic_model)
        d = diagnose(scenario, data, design)
        assert d.missing is None and d.null is None, d.verdict
        assert f"with {replicas} replica" in d.verdict and "run --replicas 3 or more" in d.verdict
        assert f"not checked: with {replicas} replica" in diagnosis_report(d)


def test_a_fit_on_the_priors_bound_is_flagged_and_intervals_use_students_t():
    """Wall friction 0.9 hidden, prior 0-0.6: the fit ends on the upper bound, the report says
    so and does not hand out --set (it said "0.6 +- 0.066" and recommended it, the truth 4.6
    sigma away). Inside the prior (0.35), the model's part of sigma rests on R - 1 = 2 degrees
    of freedom: the intervals are Student's t's at the Welch-Satterthwaite degrees of freedom,
    wider than 1 and 1.96 sigma."""
    from scipy import stats

    scenario = parse_scenario(NO_BREAKAGE)
    truth = derive_world(scenario.worlds[0], "truth", 77, {"contact.wall_friction": 0.9})
    data = synthetic_measurements(analytic_model(scenario, [truth]), 0, LEVELS[1:], {"porosity": 0.3}, seed=3)
    fit = calibrate(scenario, data, "wall_friction", replicas=3, runner=analytic_model, points=5)
    text = calibration_report(fit)
    assert fit.at_bound == {"contact.wall_friction": "upper"}, fit.values
    assert "**contact.wall_friction ended on the upper bound of its prior (0-0.6)**" in text and "To run the model with it" not in text
    scenario, data = _measure(NO_BREAKAGE, {"contact.wall_friction": 0.35})
    fit = calibrate(scenario, data, "wall_friction", replicas=3, runner=analytic_model, points=5)
    name = "contact.wall_friction"
    assert not fit.at_bound and fit.replicas == 3
    total, measured = fit.sigma[name] ** 2, fit.sigma_measured[name] ** 2
    nu = total**2 / ((total - measured) ** 2 / 2)
    assert fit.degrees_of_freedom(name) == pytest.approx(nu) and 2.0 <= nu < 1e6
    assert fit.interval(name, 0.68) == pytest.approx(fit.sigma[name] * stats.t.ppf(0.84, nu))
    assert fit.interval(name, 0.95) > 1.96 * fit.sigma[name]
    assert f"68 % {fit.values[name]:.4g} +- {fit.interval(name, 0.68):.2g}" in calibration_report(fit)


def test_one_point_or_two_effects_the_data_cannot_tell_apart_name_no_effect():
    """One porosity point 5 sigma high named wall friction ("cosine 1.00": with one point every
    signature matches); wall friction hidden but measured only at 0.5-2.5 MPa, where rolling
    resistance raises the porosity alike, named it at delta-BIC -76.0 against -70.6. Now the
    first is too few points, the second names both and where they differ."""
    from warpdem.diagnose import MIN_POINTS_PER_PARAMETER, TELL_APART

    scenario = parse_scenario(STRONG)
    design = run_design(scenario, PRIORS, replicas=4, points=7, runner=analytic_model)
    base = analytic_model(scenario, [scenario.worlds[0]]).curves
    one = f"porosity,5.0,,{np.interp(5.0, base['stress_MPa'], base['porosity_percent']) + 1.5:.3f},0.3,lab\n"
    d = diagnose(scenario, parse_measurements("observable,stress_MPa,diameter_mm,value,sigma,source\n" + one, "lab.csv"), design)
    assert d.missing is None and d.verdict.startswith("Too few measured points to name an effect: 1 compared"), d.verdict
    assert f"needs {MIN_POINTS_PER_PARAMETER}" in d.verdict
    truth = derive_world(scenario.worlds[0], "truth", 77, {"contact.wall_friction": 0.3})
    data = synthetic_measurements(analytic_model(scenario, [truth]), 0, np.array([0.5, 1.0, 1.5, 2.0, 2.5]), {"porosity": 0.3}, seed=77)
    d = diagnose(scenario, data, design)
    first, second = d.scores[:2]
    assert {first.effect, second.effect} == {"wall_friction", "rolling_resistance"}
    assert second.delta_bic - first.delta_bic < TELL_APART and d.missing is None, d.verdict
    assert "explain the misfit about equally" in d.verdict and "Measure where they differ" in d.verdict


def test_an_effect_is_credited_with_no_change_its_design_runs_did_not_show():
    """Porosity 1.5 above the stand-in at 3, 5 and 9 MPa: breakage can only lower porosity
    there, yet its thin-plate emulator, run on past the design, "raised" it and scored delta-BIC
    -22.4. Bounded by its runs' values, it removes nothing."""
    scenario = parse_scenario(NO_BREAKAGE)
    design = run_design(scenario, PRIORS, replicas=4, points=5, runner=analytic_model)
    base = analytic_model(scenario, [scenario.worlds[0]]).curves
    rows = "".join(f"porosity,{s},,{np.interp(s, base['stress_MPa'], base['porosity_percent']) + 1.5:.3f},0.3,lab\n"
                   for s in (3.0, 5.0, 9.0))
    d = diagnose(scenario, parse_measurements("observable,stress_MPa,diameter_mm,value,sigma,source\n" + rows, "lab.csv"), design)
    breakage = next(sc for sc in d.scores if sc.effect == "breakage")
    assert breakage.removed_percent <= 1e-9 and breakage.delta_bic > 0, (breakage.removed_percent, breakage.delta_bic)


def test_calibrate_with_one_replica_makes_up_no_interval_nor_scatter():
    """With one replica the model's part of sigma is the emulator's alone: no Student-t interval
    is made up for it (it had given 2.4 degrees of freedom, as two replicas do), and the band
    after the fit is the measurements' noise alone, said as such."""
    import math

    scenario, data = _measure(NO_BREAKAGE, {"contact.wall_friction": 0.35})
    fit = calibrate(scenario, data, "wall_friction", replicas=1, runner=analytic_model, points=5)
    text = calibration_report(fit)
    assert math.isnan(fit.degrees_of_freedom("contact.wall_friction")) and "Intervals:" not in text
    assert "the model's own scatter not included" in text and "The measurements' noise gives chi2/n in" in text


def test_diagnosis_names_the_observable_its_misfit_rests_on():
    """Breakage hidden, measured as porosity, particle count and broken fraction: the baseline's
    chi2 rests mostly on one of them, and diagnosis.md says which, with its share, before the
    verdict (chi2/n per observable does not show it where their numbers of points differ)."""
    scenario, data = _measure(NO_BREAKAGE, dict(CASES[3][2]))
    d = diagnose(scenario, data, run_design(scenario, PRIORS, replicas=3, points=5, runner=analytic_model))
    whole = {r["observable"]: r["chi2_share_percent"] for r in d.baseline.summary if r["stress_range"] == "all"}
    top = max(whole, key=whole.get)
    text = diagnosis_report(d)
    assert whole[top] > 50.0 and f"**{top} carries {whole[top]:.0f} % of chi2**" in text
    assert text.index("carries") < text.index(d.verdict)


def test_a_fit_below_the_noise_band_is_said_to_overstate_the_sigmas():
    """A fit whose chi2/n is below its band's lower end had read "at the noise level" (a
    reviewer's breakage fit: 0.286 against 0.83-7.07): it says the sigmas, and so the fit's
    intervals, are overstated."""
    import dataclasses

    scenario, data = _measure(NO_BREAKAGE, {"contact.wall_friction": 0.35})
    fit = calibrate(scenario, data, "wall_friction", replicas=3, runner=analytic_model, points=5)
    lo, hi = fit.after.noise_band()
    close = dataclasses.replace(fit.after, points={**fit.after.points, "z": 0.01 * fit.after.points["z"]})
    assert close.below_noise_level() and not fit.after.below_noise_level(), (fit.after.chi2_per_point, lo, hi)
    assert "below the noise level: closer to the data than the stated noise allows" in calibration_report(
        dataclasses.replace(fit, after=close))
    assert "below the noise level" not in calibration_report(fit)
