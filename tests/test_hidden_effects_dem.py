"""Hidden effects on the DEM itself: measurements made by the model with wall friction or
rolling resistance on (plus noise) are handed to diagnose and calibrate with both off.

The cup is CI-sized (40 grains, loaded to 5 MPa), so every variant loads one shared deposit
(``[deposition] share = "packing"``): the variants and the measured "truth" differ only by the
effect, and each costs only its loading (about 4 s). The model's own scatter is that of
perturbed replicas of the one packing (``scatter="perturbed"``): a 40-grain cup answers a change
of 1e-4 in wall friction by up to several measurement sigmas at low stress, and the misfit must
allow for that chaos. Breakage and static fatigue are left to the analytic stand-in
(test_diagnose): in a 40-grain cup one break collapses the sample, and the response to the
strength is not smooth enough for a 5-point design.
"""
import numpy as np
import pytest

from helpers import TINY_CUP
from warpdem.batch import run_variants
from warpdem.diagnose import calibrate, calibration_report, diagnose, diagnosis_report, run_design
from warpdem.effects import EFFECTS
from warpdem.scenario import derive_world, parse_scenario
from warpdem.synthetic import synthetic_measurements

CUP = (TINY_CUP.replace("platen_velocity_m_s = 0.25", "platen_velocity_m_s = 0.05")
       .replace("target_stress_MPa = 1.0", "target_stress_MPa = 5.0")
       .replace("[deposition]\n", '[deposition]\nshare = "packing"\n'))
EFFECTS_TRIED = {name: EFFECTS[name] for name in ("wall_friction", "rolling_resistance")}
SIGMA = {"porosity": 0.3, "bottom_to_platen_stress_ratio": 0.02}
STRESSES_MPA = np.arange(0.5, 5.01, 0.5)
REPLICAS = 4
HIDDEN = {"wall_friction": {"contact.wall_friction": 0.4}, "rolling_resistance": {"contact.rolling_friction": 0.35}}


@pytest.fixture(scope="module")
def study():
    """The design (4 perturbed baseline replicas and 5 values of each effect) and the truths,
    as one state."""
    scenario = parse_scenario(CUP)
    base = scenario.worlds[0]
    truths = [derive_world(base, f"truth-{name}", base.seed, values) for name, values in HIDDEN.items()]

    def runner(scenario, worlds, device="cpu", client=None, deposits=None):
        return run_variants(scenario, list(worlds) + truths, device=device, deposits=deposits)  # truths after the design

    design = run_design(scenario, EFFECTS_TRIED, replicas=REPLICAS, points=5, runner=runner, scatter="perturbed")
    first_truth = len(design.model.world_names) - len(truths)
    data = {name: synthetic_measurements(design.model, first_truth + k, STRESSES_MPA, SIGMA, seed=11 + k)
            for k, name in enumerate(HIDDEN)}
    data["none"] = synthetic_measurements(design.model, design.replicas[0], STRESSES_MPA, SIGMA, seed=10)
    return scenario, design, data


@pytest.mark.parametrize("effect", list(HIDDEN))
def test_dem_hidden_effect_is_found_recovered_and_fitted(study, effect):
    """Ranked first with delta-BIC < -10 and a matching signature; calibrate's fitted value
    within 3 of its stated 1-sigma uncertainties of the truth, that uncertainty under the
    prior's width (a fit that learnt nothing does not pass); the model re-run at the fit is at
    the noise level (chi2/n below the chi-square 95 % band's top) and has under a third of the
    misfit it had with the effect off.

    How precise a fit must be is for the analytic stand-in (test_diagnose): this cup's own
    scatter is large. Over 8 packings (seeds 1-8), calibrate's sigma, which counts the model's
    scatter at the fit and the emulator's error, was 0.03-1.1 for wall friction (a prior of
    0-0.6) and 0.02-0.21 for rolling resistance (0-0.5), with the truth within 3 sigmas in 15
    fits of 16. The fit's Jacobian alone had claimed 0.01-0.08, with the truth within 3 of
    them in 9 of 16. Other packings fail here where the fitted model, with the truth's value or
    near it, sits above the noise band (5 fits of 16): at 0.5 MPa the cup is in its first jam,
    whose state the truth's friction value can change and the perturbed replicas never do, and
    the band takes the points as independent (benchmarks/RESULTS.md, "Calibrate's sigma counts
    the model's own scatter")."""
    scenario, design, data = study
    d = diagnose(scenario, data[effect], design)
    report = diagnosis_report(d)
    assert d.missing == effect and d.scores[0].delta_bic < -10 and d.scores[0].signature_cosine > 0.6, report
    fit = calibrate(scenario, data[effect], effect, design, replicas=REPLICAS)
    text = report + calibration_report(fit)
    (field, true), = HIDDEN[effect].items()
    prior, = EFFECTS[effect].parameters
    assert abs(fit.values[field] - true) < 3 * fit.sigma[field] and fit.sigma[field] < prior.high - prior.low, text
    # a third, not the fifth asserted before 2026-12-18: the misfit with the effect off was
    # inflated by leaving out the replicas' mean's own s^2 / R (compare.residual_sigma), 5.95
    # for rolling resistance then, 4.87 now; the refit moved with the scale, to 0.327, whose
    # run gives 1.35 (at the noise level; 0.360 had given 0.93)
    assert fit.after.at_noise_level() and fit.after.chi2_per_point < fit.before.chi2_per_point / 3, text


def test_dem_without_hidden_effect_needs_none(study):
    scenario, design, data = study
    d = diagnose(scenario, data["none"], design)
    assert d.missing is None and d.verdict.startswith("No effect needed"), diagnosis_report(d)
