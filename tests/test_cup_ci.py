"""The CI-sized cup test end to end through the CLI (CPU, about a minute)."""
import json
from pathlib import Path

import numpy as np
import pytest

from warpdem.api import run_scenario
from warpdem.compaction import CURVE_COLUMNS
from warpdem.results import read_curves, write_run
from warpdem.scenario import load_scenario
from warpdem.scene import PLATEN_WALL

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "cup_ci.toml"


@pytest.fixture(scope="module")
def cup_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cup_ci")
    scenario = load_scenario(SCENARIO)
    result = run_scenario(scenario, device="cpu")
    write_run(out, result, scenario, "cpu", result.info["wall_time_s"])
    return out, result, scenario


def test_run_directory(cup_run):
    out, result, _ = cup_run
    curves = read_curves(out / "curves.csv")
    assert list(curves)[: len(CURVE_COLUMNS)] == list(CURVE_COLUMNS)
    assert curves["stress_MPa"][0] >= 0.1 and curves["stress_MPa"][-1] >= 20.0
    assert curves["particle_count"][0] == 200
    psd = read_curves(out / "psd.csv")
    assert list(psd) == ["world", "stress_MPa", "diameter_mm", "percent_finer"]
    for stress in np.unique(psd["stress_MPa"]):
        finer = psd["percent_finer"][psd["stress_MPa"] == stress]
        assert np.all(np.diff(finer) >= 0) and finer[-1] == 100.0
    generations = read_curves(out / "generations.csv")
    assert list(generations) == ["world", "stress_MPa", "generation", "count"]
    last = generations["stress_MPa"] == generations["stress_MPa"].max()
    assert generations["count"][last].sum() == curves["particle_count"][-1]
    run = json.loads((out / "run.json").read_text())
    for key in ("scenario", "software", "device", "steps", "dt_s", "wall_time_s"):
        assert key in run
    assert run["worlds"][0]["status"] == "reached target"
    assert not list(out.glob(".*"))  # no temporary files left


def test_figures_of_the_run(cup_run, capsys):
    """``warpdem plot DIR`` draws the compaction, PSD and generation figures as PNG files; a
    directory that is not a run gets a one-line error."""
    from warpdem.cli import main

    out, _, _ = cup_run
    assert main(["plot", str(out)]) == 0
    for name in ("compaction.png", "psd.png", "generations.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*"))
    assert main(["plot", str(out / "nothing")]) == 2
    assert "not a run directory" in capsys.readouterr().err


def test_no_grain_leaves_the_cup(cup_run):
    _, result, scenario = cup_run
    sim = result.simulation
    pos = sim.positions()
    radius = 0.5 * scenario.worlds[0].container.diameter_mm * 1e-3
    assert np.all(np.isfinite(pos))
    assert np.all(np.hypot(pos[:, 0], pos[:, 1]) < radius)
    assert np.all(pos[:, 2] > 0.0)
    assert np.all(pos[:, 2] < sim.platen_height()[0])


def test_porosity_falls_with_stress(cup_run):
    _, result, _ = cup_run
    c = result.world(0)
    assert np.all(np.diff(c["stress_MPa"]) > 0)
    assert np.all(np.diff(c["porosity_percent"]) < 0)
    assert 30.0 < c["porosity_percent"][0] < 60.0
    # Eq. 7 and e = P / (100 - P) are consistent
    np.testing.assert_allclose(c["void_ratio"], c["porosity_percent"] / (100.0 - c["porosity_percent"]), rtol=1e-12)


def test_breakage_in_the_cup(cup_run):
    """Breakage as the paper calibrates it (55 MPa, m = 3): grains break once the stress passes
    about 10 MPa, the particle count rises, solid volume stays the same to 1e-9, no NaN."""
    _, result, _ = cup_run
    c = result.world(0)
    sim = result.simulation
    rows = sim.model.grain_rows
    assert np.all(np.diff(c["particle_count"]) >= 0) and c["particle_count"][-1] > 200
    assert c["particle_count"][-1] == sim.model.n_grains == 200 + result.info["breakage_events"]
    first_break = c["stress_MPa"][np.argmax(c["particle_count"] > 200)]
    assert 7.5 < first_break <= 20.0
    assert 0 < c["broken_percent"][-1] < 100
    assert c["relative_breakage"][0] == 0.0 and 0 < c["relative_breakage"][-1] < 0.5
    assert np.all(np.diff(c["relative_breakage"]) >= -1e-12)
    assert rows.generation.max() >= 1
    assert abs(rows.volume.sum() - result.info["solid_volume_m3"][0]) / result.info["solid_volume_m3"][0] < 1e-9
    for name in ("positions", "velocities", "angular_velocities", "orientations"):
        assert np.all(np.isfinite(getattr(sim, name)()))


def test_platen_and_bottom_stress_agree_at_equilibrium(cup_run):
    """With the platen held, the sample relaxes: platen and bottom-plate stresses then agree
    within 1 % (no wall friction; the grains' weight is 5e-4 of the stress)."""
    _, result, _ = cup_run
    sim = result.simulation
    sim.freeze(0, frozen=False)
    sim.set_platen(0, velocity_m_s=0.0)
    sim.step(3000)
    sim.report()
    sim.step(1000)
    rep = sim.report()
    assert rep.platen_stress_Pa[0] > 5e6
    assert rep.bottom_stress_Pa[0] == pytest.approx(rep.platen_stress_Pa[0], rel=0.01)


def test_servo_holds_a_stress(cup_run):
    """The servo platen unloads the sample from 20 MPa to 15 MPa and holds it within 5 %,
    coming to rest: its speed at the end a tenth of its limit, not bouncing between the limits.
    (The dashpots of the grains under it bound the gain: the approach takes a few 1e4 steps.)"""
    _, result, _ = cup_run
    sim = result.simulation
    sim.freeze(0, frozen=False)
    sim.set_servo(0, 15e6, max_speed_m_s=0.2)
    sim.step(12000)
    sim.report()
    sim.step(2000)
    rep = sim.report()
    speed = sim.model.wall_table.velocity.numpy()[0, PLATEN_WALL, 2]
    sim.set_servo(0, None)
    assert rep.platen_stress_Pa[0] == pytest.approx(15e6, rel=0.05)
    assert abs(speed) < 0.02
