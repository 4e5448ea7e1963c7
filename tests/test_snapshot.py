"""HDF5 snapshots: written at every recorded level, read back as numpy arrays, atomic, and a run
resumed from one continues exactly as the uninterrupted run (bitwise, on the CPU)."""
import json

import h5py
import numpy as np
import pytest

import warpdem
from warpdem import snapshot
from warpdem.scenario import load_scenario
from warpdem.snapshot import SnapshotError, list_snapshots, read_snapshot, resume_run

# The tiny cup loaded fast with weak grains: several levels recorded and grains cut between
# them, so the breaker's random state and the grown grain table are part of what is resumed.
BREAKING = ["loading.platen_velocity_m_s=0.25", "loading.target_stress_MPa=1.5", "loading.record_every_MPa=0.5",
            "breakage.enabled=true", "breakage.sigma_lim0_MPa=3", "breakage.min_fragment_diameter_mm=0.3"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    result = warpdem.run_scenario(load_scenario("examples/tiny_cup.toml", BREAKING), device="cpu", out_dir=out)
    return out, result


def test_a_snapshot_at_every_recorded_level(uninterrupted):
    out, result = uninterrupted
    snaps = list_snapshots(out)
    steps = np.unique(result.curves["step"])
    assert [read_snapshot(p).step for p in snaps] == list(steps)
    assert not list((out / "snapshots").glob(".*"))  # no temporary file left behind


def test_a_deposition_cut_short_is_snapshotted_and_warned_of(tmp_path, capsys):
    """Deposition ended by its time limit before the fall was over: the run goes on, its
    snapshots record that the deposit was not at rest (a numpy bool there had crashed the
    snapshot's JSON with a traceback and no output), and the summary warns of it."""
    from warpdem.cli import main

    out = tmp_path / "run"
    assert main(["run", "examples/tiny_cup.toml", "--out", str(out), "--device", "cpu", "--quiet", "--no-plots",
                 "--set", "deposition.max_time_s=0.001", "--set", "loading.target_stress_MPa=0.5"]) == 0
    printed = capsys.readouterr().out
    assert "warning: tiny_cup: deposition ended at its time limit (0.00105 s) before the grains came to rest" in printed
    with h5py.File(list_snapshots(out)[-1]) as f:
        assert json.loads(f["resume"].attrs["progress"])[0]["deposition_at_rest"] is False


def test_each_row_names_its_level_and_levels_passed_in_one_check_are_noted(tmp_path, capsys):
    """The tiny cup's stress rises past two levels within a check twice: curves.csv has a row
    per level, each naming its level (level_MPa) at or below the stress measured, and the
    summary says which levels were recorded at a later state (they had been repeated rows
    with nothing to tell them apart)."""
    from warpdem.cli import main
    from warpdem.compaction import record_levels
    from warpdem.results import read_curves

    out = tmp_path / "run"
    (out / "report").mkdir(parents=True)  # an earlier run's report, which a new run leaves, and names
    assert main(["run", "examples/tiny_cup.toml", "--out", str(out), "--device", "cpu", "--quiet", "--no-plots"]) == 0
    curves = read_curves(out / "curves.csv")
    levels = record_levels(load_scenario("examples/tiny_cup.toml").worlds[0]) / 1e6
    np.testing.assert_allclose(curves["level_MPa"], levels)
    assert np.all(curves["stress_MPa"] >= curves["level_MPa"])
    late = np.flatnonzero(np.diff(curves["step"]) == 0)
    assert len(late) == 2
    printed = capsys.readouterr().out
    assert (f"note: tiny_cup: 2 of {len(levels)} levels recorded at the state of the check after a higher level"
            f" ({curves['level_MPa'][late[0]]:g} MPa at {curves['stress_MPa'][late[0]]:.3g}") in printed
    assert f"note: {out} also holds report/, made before this run and left as they were" in printed
    assert "holds an earlier run" not in printed  # only report/ was there
    assert main(["run", "examples/tiny_cup.toml", "--out", str(out), "--device", "cpu", "--quiet", "--no-plots",
                 "--set", "loading.target_stress_MPa=0.5"]) == 0
    assert f"note: {out} holds an earlier run (curves.csv, psd.csv, generations.csv, ...): this run replaces it" in capsys.readouterr().out
    for path in out.iterdir():  # what an interrupted run leaves: its snapshots alone
        if path.is_file():
            path.unlink()
    assert main(["run", "examples/tiny_cup.toml", "--out", str(out), "--device", "cpu", "--quiet", "--no-plots",
                 "--set", "loading.target_stress_MPa=0.5"]) == 0
    assert f"note: {out} holds an earlier run (snapshots/): this run replaces it" in capsys.readouterr().out


def test_plates_far_apart_are_warned_of(capsys):
    """A weak sample collapsing under a fast platen: the stress, the mean of the two plates, read
    'reached target' with the platen at 0.64 MPa and the bottom at 6.44 (a reviewer's run); the
    summary warns where they are more than a factor 1.5 apart, and only there."""
    from warpdem.cli import _warn_of_disequilibrium

    rows = {"level_MPa": np.array([0.1, 1.0, 2.0]), "platen_stress_MPa": np.array([0.09, 0.9, 0.636]),
            "bottom_stress_MPa": np.array([0.11, 1.1, 6.44])}
    _warn_of_disequilibrium("b", rows, 0.25)
    printed = capsys.readouterr().out
    assert printed.startswith("warning: b: at 1 of 3 levels the platen and the bottom plate disagree by more than a factor 1.5"
                              " (worst at 2 MPa: platen 0.636 MPa, bottom 6.44 MPa)")
    _warn_of_disequilibrium("a", {**rows, "platen_stress_MPa": np.array([0.09, 0.9, 4.4])}, 0.25)  # wall friction's share
    assert capsys.readouterr().out == ""


def test_an_interrupt_says_where_to_continue(tmp_path, monkeypatch, capsys):
    """Interrupted, run names the last snapshot it wrote itself, or, having written none, that
    the earlier run in its directory is left (not an earlier run's snapshot, nor a resume of a
    snapshot that is not there); pores, which writes no snapshots, offers no resume."""
    from warpdem import cli

    out = tmp_path / "run"
    (out / "snapshots").mkdir(parents=True)
    (out / "snapshots" / "step_0000000100.h5").write_bytes(b"an earlier run's")
    (out / "curves.csv").write_text("an earlier run's\n")
    (out / "batch_0" / "snapshots").mkdir(parents=True)  # an earlier sweep's: not this run's batches

    def interrupted(args):
        raise KeyboardInterrupt

    def interrupted_after_a_snapshot(args):
        (out / "snapshots" / "step_0000000200.h5").write_bytes(b"this run's")
        raise KeyboardInterrupt

    for command, argv, expected in [
        (interrupted, ["run", "examples/tiny_cup.toml", "--out", str(out)], f"no snapshot was written: the earlier run in {out} is left as it was"),
        (interrupted, ["run", "examples/tiny_cup.toml", "--out", str(tmp_path / "new")], "no snapshot was written: nothing to resume"),
        (interrupted_after_a_snapshot, ["run", "examples/tiny_cup.toml", "--out", str(out)],
         f"continue with 'warpdem resume {out}/snapshots/step_0000000200.h5 --out {out}'"),
        (interrupted, ["pores", str(out)], None),
    ]:
        monkeypatch.setattr(cli, f"cmd_{argv[0]}", command)
        assert cli.main(argv) == 130
        err = capsys.readouterr().err
        assert err.startswith("warpdem: interrupted; no partial output was written")
        assert (expected in err) if expected else "resume" not in err, err


def test_an_interrupt_while_drawing_says_the_run_is_complete(monkeypatch, capsys):
    """Interrupted while its figures are drawn, a run is complete: said so, with the command
    that draws them (it had offered a resume)."""
    from types import SimpleNamespace

    from warpdem import cli

    def interrupted(run_dir):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_summarise", lambda *args: None)
    monkeypatch.setattr(cli, "_plot", interrupted)
    args = SimpleNamespace(quiet=True, no_plots=False, out="runs/x")
    assert cli._run_and_summarise(None, args, lambda progress: None)[0] == 130
    assert "the run is complete and its tables are written: 'warpdem plot runs/x' draws them" in capsys.readouterr().err


def test_snapshot_reads_back_as_arrays(uninterrupted):
    out, result = uninterrupted
    last = read_snapshot(list_snapshots(out)[-1])
    sim = result.simulation
    g = last.grains
    assert last.world_names == result.world_names
    np.testing.assert_array_equal(g["pos_m"], sim.positions())
    np.testing.assert_array_equal(g["generation"], sim.model.grain_rows.generation)
    assert g["generation"].max() >= 1, "the case should have broken grains"
    # cutting conserves the solid volume: the snapshot's grains hold the volume the run started with
    assert g["volume_m3"].sum() == pytest.approx(result.info["solid_volume_m3"][0], rel=1e-12)
    packing = last.packing(0)
    assert sum(m.volume for m in packing.meshes()) == pytest.approx(g["volume_m3"].sum(), rel=1e-9)
    c = last.contacts
    assert len(c["grain"]) == len(c["partner"]) == len(c["force_N"]) > 0
    # Newton's third law through the stored contact list: forces of each pair sum to zero
    force = {(i, j): f for i, j, f in zip(c["grain"], c["partner"], c["force_N"])}
    pairs = [(i, j) for (i, j) in force if (j, i) in force]
    assert pairs and max(np.abs(force[i, j] + force[j, i]).max() for i, j in pairs) <= 1e-9 * np.abs(c["force_N"]).max()
    np.testing.assert_array_equal(last.curves["porosity_percent"], result.curves["porosity_percent"])
    assert last.scenario.worlds[0].breakage.sigma_lim0_MPa == 3.0 and last.software["warpdem"]


def test_the_default_voxel_is_of_the_original_grains_in_any_snapshot(uninterrupted):
    """``pores``' default voxel comes from the original grains' median diameter, which every
    snapshot gives alike (each original's volume is its pieces'): that of the grains as built,
    where the unbroken grains' (the rule before) differ once some have broken."""
    from warpdem.pores import original_median_diameter_m
    from warpdem.sample import build_simulation

    built = build_simulation(load_scenario("examples/tiny_cup.toml", BREAKING), "cpu").model.grain_rows
    median = np.median(2.0 * built.equiv_radius)
    for path in list_snapshots(uninterrupted[0]):
        assert original_median_diameter_m(read_snapshot(path).grains) == pytest.approx(median, rel=1e-12)
    last = read_snapshot(path).grains
    assert np.median(2.0 * last["equiv_radius_m"][last["generation"] == 0]) != pytest.approx(median, rel=1e-6)


def test_resume_from_any_snapshot_continues_the_same_way(uninterrupted, tmp_path):
    out, result = uninterrupted
    snaps = list_snapshots(out)
    assert len(snaps) >= 2
    resumed = resume_run(snaps[0], tmp_path / "resumed", device="cpu")
    for column, values in result.curves.items():
        np.testing.assert_array_equal(resumed.curves[column], values, err_msg=column)
    np.testing.assert_array_equal(resumed.simulation.positions(), result.simulation.positions())
    np.testing.assert_array_equal(resumed.simulation.model.grain_rows.uid, result.simulation.model.grain_rows.uid)
    assert resumed.info["breakage_events"] == result.info["breakage_events"]
    assert (tmp_path / "resumed" / "curves.csv").read_text() == (out / "curves.csv").read_text()
    # the snapshots up to the one resumed come along: the directory holds the whole run
    assert [p.name for p in list_snapshots(tmp_path / "resumed")] == [p.name for p in snaps]
    assert (tmp_path / "resumed" / "snapshots" / snaps[0].name).read_bytes() == snaps[0].read_bytes()


def test_a_run_stopped_by_its_wall_time_goes_on_from_where_it_stopped(uninterrupted, tmp_path):
    """The wall time limit stops a run between two levels: a snapshot of where it stopped is
    written (its worlds still loading), and the run resumed from it ends as the uninterrupted
    one, bit for bit. Before, the last snapshot was the last level's, and the work since was
    lost to a resume."""
    out, result = uninterrupted
    stopped_dir = tmp_path / "stopped"
    limit = 0.4 * result.info["wall_time_s"]  # some way into the loading, on a fast machine or a slow one
    stopped = warpdem.run_scenario(load_scenario("examples/tiny_cup.toml", [*BREAKING, f"run.max_wall_time_s={limit}"]),
                                   device="cpu", out_dir=stopped_dir)
    assert "wall time limit" in stopped.info["worlds"][0]["status"]
    last = list_snapshots(stopped_dir)[-1]
    assert snapshot.snapshot_step(last) == stopped.info["steps"]  # where it stopped, not the last level
    resumed = resume_run(last, stopped_dir, device="cpu", max_wall_time_s=0)
    for column, values in result.curves.items():
        np.testing.assert_array_equal(resumed.curves[column], values, err_msg=column)
    np.testing.assert_array_equal(resumed.simulation.positions(), result.simulation.positions())


def test_a_finished_run_loads_on_to_a_higher_target_as_one_run_to_it(uninterrupted, tmp_path):
    """A run to 1 MPa resumed from its last snapshot with a target of 1.5 MPa (``resume
    --target-stress-MPa``) records the levels beyond and ends bit for bit as the run straight to
    1.5 MPa, grains broken on the way included; a target not above the run's is refused."""
    out, result = uninterrupted
    short_dir = tmp_path / "short"
    short = [o.replace("loading.target_stress_MPa=1.5", "loading.target_stress_MPa=1.0") for o in BREAKING]
    warpdem.run_scenario(load_scenario("examples/tiny_cup.toml", short), device="cpu", out_dir=short_dir)
    last = list_snapshots(short_dir)[-1]
    with pytest.raises(ValueError, match=r"target stress 1 MPa: must be above every world's target \(tiny_cup 1 MPa\)"):
        resume_run(last, short_dir, device="cpu", target_stress_MPa=1.0)
    longer = resume_run(last, short_dir, device="cpu", target_stress_MPa=1.5)
    for column, values in result.curves.items():
        np.testing.assert_array_equal(longer.curves[column], values, err_msg=column)
    np.testing.assert_array_equal(longer.simulation.positions(), result.simulation.positions())
    assert longer.info["breakage_events"] == result.info["breakage_events"] > 0
    assert longer.info["worlds"][0]["status"] == "reached target"


def test_levels_the_last_check_had_passed_are_recorded_there_when_loading_on(uninterrupted, tmp_path):
    """The run to 1.5 MPa ends at a check whose stress (3.1 MPa) is past the levels 2, 2.5 and
    3 MPa too: loaded on to 3.5 MPa from its last snapshot, those rows are of that check, as in
    the run straight to 3.5 MPa (they had been recorded a check later, at another state, and
    the run went on from there: not the straight run's grains nor curves)."""
    out, result = uninterrupted
    last = list_snapshots(out)[-1]
    assert read_snapshot(last).stress_MPa[0] > 3.0, "the case should end past the next levels"
    straight = warpdem.run_scenario(load_scenario("examples/tiny_cup.toml", [*BREAKING, "loading.target_stress_MPa=3.5"]), device="cpu",
                                    out_dir=tmp_path / "straight")
    longer = resume_run(last, tmp_path / "longer", device="cpu", target_stress_MPa=3.5)
    assert (tmp_path / "longer" / "curves.csv").read_text() == (tmp_path / "straight" / "curves.csv").read_text()
    np.testing.assert_array_equal(longer.simulation.positions(), straight.simulation.positions())
    assert longer.info["breakage_events"] == straight.info["breakage_events"]
    # the snapshot of that check holds the rows recorded there
    again = read_snapshot(tmp_path / "longer" / "snapshots" / last.name)
    np.testing.assert_array_equal(again.curves["level_MPa"], read_snapshot(tmp_path / "straight" / "snapshots" / last.name).curves["level_MPa"])


def test_a_run_stopped_by_its_loading_time_limit_is_not_loaded_on_silently(tmp_path):
    """A run that stopped at its loading time limit, resumed with a higher target: refused by
    name, nothing written (it had ended at once with nothing done, exit 0, its tables written
    again with the new target in run.json)."""
    stopped = tmp_path / "stopped"
    result = warpdem.run_scenario(load_scenario("examples/tiny_cup.toml", [*BREAKING, "loading.max_time_s=0.00034"]), device="cpu",
                                  out_dir=stopped)
    assert result.info["worlds"][0]["status"].endswith("loading time limit") and list_snapshots(stopped)
    with pytest.raises(ValueError, match=r"target stress 5 MPa: tiny_cup \(stopped at .* MPa: loading time limit\) did not reach"
                                         r" its target .*: no world loads on"):
        resume_run(list_snapshots(stopped)[-1], tmp_path / "on", device="cpu", target_stress_MPa=5.0)
    assert not (tmp_path / "on").exists()


def test_a_run_stopped_before_its_first_check_ends_cleanly(tmp_path, capsys):
    """A wall time limit passed before the first check: no snapshot to resume from, and the
    summary says nothing of one (it had indexed an empty list: a traceback, exit 1)."""
    from warpdem.cli import main

    out = tmp_path / "run"
    assert main(["run", "examples/tiny_cup.toml", "--out", str(out), "--device", "cpu", "--quiet", "--no-plots",
                 "--set", "run.max_wall_time_s=1e-6"]) == 0
    printed = capsys.readouterr().out
    assert "stopped while depositing: wall time limit" in printed and "continue with" not in printed
    assert not list_snapshots(out)


def test_a_resume_into_its_own_directory_leaves_nothing_of_the_timeline_it_replaces(uninterrupted, tmp_path):
    """Resumed in place from its first snapshot and stopped at once by the wall time limit, the
    directory holds that snapshot and the short run's files: not the later snapshots, nor a pore
    table or rerun recording an earlier run there had written."""
    import shutil

    out = tmp_path / "run"
    shutil.copytree(uninterrupted[0], out)
    (out / "pores.csv").write_text("world,stress_MPa,pore_count\n0,0.1,17\n")
    (out / "run.rrd").write_bytes(b"an earlier recording")
    first = list_snapshots(out)[0]
    resume_run(first, out, device="cpu", max_wall_time_s=1e-9)
    assert list_snapshots(out) == [first]
    assert not (out / "pores.csv").exists() and not (out / "run.rrd").exists()
    assert (out / "curves.csv").read_text() != (uninterrupted[0] / "curves.csv").read_text()


def test_a_resume_into_another_runs_directory_keeps_none_of_its_snapshots(uninterrupted, tmp_path):
    """Resumed into a directory of another run, none of that run's snapshots stay, even before
    the resumed step: the directory is one run's, the resumed run's snapshots up to its start
    brought along. A directory above the snapshot's own (a sweep's, its batch directories
    holding the snapshot) is refused, and nothing there is removed."""
    import shutil

    other = tmp_path / "other"
    shutil.copytree(uninterrupted[0], other)
    (other / "snapshots" / "step_0000000001.h5").write_bytes(b"another run's")
    first = list_snapshots(uninterrupted[0])[0]
    resume_run(first, other, device="cpu", max_wall_time_s=1e-9)
    assert [p.name for p in list_snapshots(other)] == [first.name]
    assert (other / "snapshots" / first.name).read_bytes() == first.read_bytes()

    sweep = tmp_path / "sweep"
    shutil.copytree(uninterrupted[0], sweep / "batch_0")
    held = list_snapshots(sweep / "batch_0")
    with pytest.raises(ValueError, match="it holds the snapshot resumed"):
        resume_run(held[0], sweep, device="cpu", max_wall_time_s=1e-9)
    assert list_snapshots(sweep / "batch_0") == held and (sweep / "batch_0" / "curves.csv").exists()


def test_a_run_into_a_directory_replaces_the_earlier_run_there_at_its_first_output(uninterrupted, tmp_path, monkeypatch):
    """A new run into a run directory that fails before its first output leaves the earlier run
    there as it was (it had removed it at its start, leaving nothing); one that writes a
    snapshot replaces it whole, snapshots and a killed writer's temporary files included. An
    output path that cannot be a directory fails before the run."""
    import shutil

    from warpdem.compaction import Compaction

    # into a new directory the recording is run.rrd.partial from the start (nothing to keep),
    # so that a run killed before its first output leaves it where view finds it
    real_run = Compaction.run
    seen = []

    def failing_at_once(self, *args, **kwargs):
        seen.append(sorted(p.name for p in fresh.iterdir()))
        raise RuntimeError("the run failed")

    fresh = tmp_path / "fresh"
    monkeypatch.setattr(Compaction, "run", failing_at_once)
    with pytest.raises(RuntimeError):
        warpdem.run_scenario(load_scenario("examples/tiny_cup.toml", [*BREAKING, "run.rerun='file'"]), device="cpu", out_dir=fresh)
    assert seen == [["run.rrd.partial"]] and not fresh.exists()

    out = tmp_path / "run"
    shutil.copytree(uninterrupted[0], out)
    (out / ".psd.png.w35e_kyi.tmp").write_bytes(b"")  # what a killed figure writer leaves
    (out / "run.rrd.partial").write_bytes(b"a killed run's recording")  # a new recording run wrote over it at its start
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def failing(self, *args, **kwargs):
        raise RuntimeError("the run failed")

    monkeypatch.setattr(Compaction, "run", failing)
    for recording in ("off", "file"):
        with pytest.raises(RuntimeError, match="the run failed"):
            warpdem.run_scenario(load_scenario("examples/tiny_cup.toml", [*BREAKING, f"run.rerun={recording!r}"]), device="cpu", out_dir=out)
        assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before

    def failing_after_a_level(self, progress, started_at, on_record):
        if on_record is not None:
            on_record(self)  # the first level's record (and snapshot), then a failure
        raise RuntimeError("the run failed later")

    monkeypatch.setattr(Compaction, "run", failing_after_a_level)
    # without snapshots the first output is the tables at the end: a level recorded is none
    with pytest.raises(RuntimeError, match="failed later"):
        warpdem.run_scenario(load_scenario("examples/tiny_cup.toml", [*BREAKING, "run.snapshots=false"]), device="cpu", out_dir=out)
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    with pytest.raises(RuntimeError, match="failed later"):
        warpdem.run_scenario(load_scenario("examples/tiny_cup.toml", [*BREAKING, "run.rerun='file'"]), device="cpu", out_dir=out)
    # this run's recording, complete up to its failure, in place of the killed run's
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == ["run.rrd", f"snapshots/{list_snapshots(out)[0].name}"]
    from warpdem.results import FILE_MODE

    assert (out / "run.rrd").stat().st_mode & 0o777 == FILE_MODE  # not its temporary name's 0600
    monkeypatch.setattr(Compaction, "run", real_run)
    (tmp_path / "a_file").write_text("")
    with pytest.raises(FileExistsError):
        warpdem.run_scenario(load_scenario("examples/tiny_cup.toml", BREAKING), device="cpu", out_dir=tmp_path / "a_file")


def test_resume_with_cuts_pending_continues_the_same_way(tmp_path):
    """With the overlapped breaker a snapshot can hold grains chosen to break but not yet cut:
    resumed from it, the run cuts them at the next check as the uninterrupted run did."""
    scenario = load_scenario("examples/tiny_cup.toml", [*BREAKING, "run.breaker_overlap=true"])
    result = warpdem.run_scenario(scenario, device="cpu", out_dir=tmp_path / "run")
    def has_pending(path):
        with h5py.File(path, "r") as f:
            return "pending" in f["resume/breaker"]

    pending = [p for p in list_snapshots(tmp_path / "run") if has_pending(p)]
    assert pending, "the case should record a level while cuts are pending"
    resumed = resume_run(pending[0], tmp_path / "resumed", device="cpu")
    assert (tmp_path / "resumed" / "curves.csv").read_text() == (tmp_path / "run" / "curves.csv").read_text()
    np.testing.assert_array_equal(resumed.simulation.positions(), result.simulation.positions())
    assert resumed.info["breakage_events"] == result.info["breakage_events"] > 0


def test_resume_of_irregular_breaking_grains_continues_the_same_way(tmp_path):
    """Irregular grains breaking: resumed from a snapshot (whose Simulation is built on
    placeholder icospheres, then given the file's shapes and grains), the run goes on bitwise
    as the uninterrupted one."""
    scenario = load_scenario("examples/tiny_cup.toml", [*BREAKING, 'grains.shape="irregular"', "loading.target_stress_MPa=1.0"])
    result = warpdem.run_scenario(scenario, device="cpu", out_dir=tmp_path / "run")
    snaps = list_snapshots(tmp_path / "run")
    assert len(snaps) >= 2 and result.info["breakage_events"]
    resumed = resume_run(snaps[0], tmp_path / "resumed", device="cpu")
    assert (tmp_path / "resumed" / "curves.csv").read_text() == (tmp_path / "run" / "curves.csv").read_text()
    np.testing.assert_array_equal(resumed.simulation.positions(), result.simulation.positions())


def test_resume_with_partial_density_scaling_continues_the_same_way(tmp_path):
    """With partial density scaling (to 2.5e-7 s; the unbroken cup's step is 5.8e-7) the
    fragments' mass and moment scales are part of the state: a run resumed from a snapshot
    taken after cuts steps on as the uninterrupted one, and the time step is held where it was
    asked. run.json's account of it is that of the grains as they end."""
    scenario = load_scenario("examples/tiny_cup.toml", [*BREAKING, "loading.partial_density_scaling_time_step_s=2.5e-7"])
    result = warpdem.run_scenario(scenario, device="cpu", out_dir=tmp_path / "run")
    scaling = result.info["worlds"][0]["partial_density_scaling"]
    assert result.info["dt_s"][0] == pytest.approx(2.5e-7, rel=1e-12), scaling
    g = result.simulation.model.grain_rows
    assert scaling["grains_scaled"] == np.sum((g.mass_scale > 1.0) | (g.moment_scale > 1.0)) > 0
    assert scaling["largest_mass_scale"] == g.mass_scale.max() and scaling["largest_moment_scale"] == g.moment_scale.max()
    assert scaling["inertial_mass_added_percent"] == pytest.approx(100 * np.sum((g.mass_scale - 1) * g.mass) / g.mass.sum(), rel=1e-12)
    moments = g.inertia.sum(axis=1)
    moments_added = 100 * np.sum((g.moment_scale - 1) * moments) / moments.sum()
    assert scaling["inertial_moments_added_percent"] == pytest.approx(moments_added, rel=1e-12)
    scaled = [p for p in list_snapshots(tmp_path / "run") if read_snapshot(p).grains["moment_scale"].max() > 1.0]
    assert scaled[:-1], "the case should record a level with scaled fragments before its last"
    resumed = resume_run(scaled[0], tmp_path / "resumed", device="cpu")
    assert (tmp_path / "resumed" / "curves.csv").read_text() == (tmp_path / "run" / "curves.csv").read_text()
    np.testing.assert_array_equal(resumed.simulation.positions(), result.simulation.positions())
    for name in ("mass_scale", "moment_scale"):
        resumed_scales, scales = (getattr(r.simulation.model.grain_rows, name) for r in (resumed, result))
        np.testing.assert_array_equal(resumed_scales, scales)


def test_an_interrupted_write_leaves_the_last_good_snapshot(uninterrupted, tmp_path, monkeypatch):
    out, _ = uninterrupted
    good = list_snapshots(out)[-1]
    target = tmp_path / good.name
    target.write_bytes(good.read_bytes())

    def fail(f, *args):
        f.attrs["format"] = snapshot.FORMAT
        raise KeyboardInterrupt  # the run stopped mid-write

    monkeypatch.setattr(snapshot, "_write", fail)
    with pytest.raises(KeyboardInterrupt):
        snapshot.write_snapshot(target, None, "cpu")
    assert [p.name for p in tmp_path.iterdir()] == [good.name]
    assert read_snapshot(target).step == read_snapshot(good).step


def test_a_disk_that_refuses_a_snapshot_gives_an_error_naming_it(tmp_path):
    """A run whose files may not pass 150 kB (RLIMIT_FSIZE, as a full disk refuses a write):
    'warpdem: error:' naming the snapshot, exit 2, and no partial file left. HDF5 writing the
    file itself crashed the process (a segmentation fault inside h5py, 400 lines of
    tracebacks) and left its temporary file."""
    import resource
    import subprocess
    import sys

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (150_000, 150_000))

    out = tmp_path / "run"
    run = subprocess.run([sys.executable, "-m", "warpdem.cli", "run", "examples/tiny_cup.toml", "--out", str(out), "--device", "cpu",
                          "--quiet", "--set", "run.snapshots=true"], preexec_fn=limit, capture_output=True, text=True, timeout=300)
    assert run.returncode == 2, run.stderr[-2000:]
    assert "warpdem: error: [Errno 27] File too large: " in run.stderr and "step_" in run.stderr and "Traceback" not in run.stderr
    assert not out.exists() or not [p for p in out.rglob("*") if p.is_file()]


def test_bad_snapshot_files_are_named(tmp_path):
    with pytest.raises(SnapshotError, match="no such snapshot"):
        read_snapshot(tmp_path / "missing.h5")
    (tmp_path / "text.h5").write_text("not hdf5")
    with pytest.raises(SnapshotError, match="text.h5: not an HDF5 file"):
        read_snapshot(tmp_path / "text.h5")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = 1
    with pytest.raises(SnapshotError, match="other.h5: not a warpdem snapshot"):
        read_snapshot(tmp_path / "other.h5")


def test_a_snapshot_of_before_rows_named_their_level_reads_but_does_not_resume(uninterrupted, tmp_path):
    """Format 1 (curves without level_MPa): read, its levels rebuilt from its scenario as the
    rows follow them, so pores, export and slice still work on an earlier run; a resume, whose
    tables would be a column short, is refused by name."""
    import shutil

    newest = list_snapshots(uninterrupted[0])[-1]
    older = tmp_path / "older.h5"
    shutil.copy(newest, older)
    with h5py.File(older, "r+") as f:  # as format 1 wrote it: no level_MPa, no checksum of the attributes
        del f["curves/level_MPa"]
        del f[snapshot.ATTRIBUTE_CHECKSUM]
        f.attrs["format"] = 1
    np.testing.assert_array_equal(read_snapshot(older).curves["level_MPa"], read_snapshot(newest).curves["level_MPa"])
    with pytest.raises(SnapshotError, match="older.h5: a snapshot of format 1, from an earlier warpdem, which reads but does not"
                                            " resume"):
        resume_run(older, tmp_path / "resumed", device="cpu")
    with h5py.File(older, "r+") as f:
        f.attrs["format"] = 7
    with pytest.raises(SnapshotError, match="older.h5: not a warpdem snapshot of format 1, 2"):
        read_snapshot(older)


def _damaged(source, target, damage):
    """``source`` copied to ``target`` and damaged there, without its attributes' checksum (as a
    file of before it, or one edited on purpose): what the checks below the checksum name."""
    import shutil

    shutil.copy(source, target)
    with h5py.File(target, "r+") as f:
        damage(f)
        del f[snapshot.ATTRIBUTE_CHECKSUM]
    return target


def _shortened(f, name):
    values = f[name][()]
    del f[name]
    f[name] = values[:-5]


def _short_positions(f):
    pos = f["grains/pos_m"][()]
    del f["grains/pos_m"]
    f["grains/pos_m"] = pos[:-3]


@pytest.mark.parametrize("damage, message", [
    (lambda f: f.__delitem__("resume/breaker"), "not a complete warpdem snapshot (KeyError"),
    (lambda f: f.attrs.__setitem__("scenario", "{not json"), "not a complete warpdem snapshot (JSONDecodeError"),
    (_short_positions, "grains datasets of different lengths"),
    # the resume group's arrays: they had reached the kernels, which read and write past a
    # short array (a heap crash, 'free(): invalid next size'), or failed deep in warp or numpy
    (lambda f: _shortened(f, "resume/contacts_0/partner"), "resume/contacts_0/partner: shape"),
    (lambda f: _shortened(f, "resume/data/pos"), "resume/data/pos: shape"),
    (lambda f: f["resume/contacts_1/partner"].__setitem__((0, 0), 10**6), "resume/contacts_1: a partner or a count out of range"),
    (lambda f: f["resume"].attrs.__setitem__("n_grains", 10**6), "resume: 1000000 grains in"),
    (lambda f: f["resume"].attrs.__setitem__("progress", '[]'), "resume: progress of 0 worlds, not 1"),
])
def test_a_damaged_snapshot_is_named_when_read_or_resumed(uninterrupted, tmp_path, damage, message):
    """A snapshot with a group missing, a bad attribute or rows that do not match: a
    SnapshotError naming the file, from reading and resuming alike, not a KeyError, a JSON
    error without the file, or an export that fails on a short array."""
    bad = _damaged(list_snapshots(uninterrupted[0])[-1], tmp_path / "bad.h5", damage)
    with pytest.raises(SnapshotError, match=r"bad\.h5: .*" + message.replace("(", r"\(")):
        resume_run(bad, device="cpu", max_wall_time_s=1e-9)


@pytest.mark.parametrize("argv, message", [
    (["slice", "SRC", "a.png", "--pixel-mm", "-0.01"], "--pixel-mm: must be a finite number > 0, got -0.01"),
    (["slice", "SRC", "a.png", "--pixel-mm", "nan"], "--pixel-mm: must be a finite number > 0, got nan"),
    (["slice", "SRC", "a.png", "--extent-mm", "1", "0", "0", "1"], "--extent-mm 1 0 0 1: needs UMAX > UMIN"),
    (["pores", "SRC", "--workers", "0"], "--workers: must be >= 1, got 0"),
    (["pores", "SRC", "--device", "gpu"], "device must be 'cpu', 'cuda', 'cuda:N' or 'auto', not 'gpu'"),
    (["resume", "SRC", "--out", "OUT", "--max-wall-time-s", "-5"], "--max-wall-time-s: must be >= 0"),
    (["resume", "SRC", "--out", "OUT", "--target-stress-MPa", "nan"], "--target-stress-MPa: must be a finite stress > 0, got nan"),
])
def test_bad_options_are_named_before_any_file_is_read(argv, message, tmp_path, capsys):
    """The options are checked first, and their errors speak of the option in its own unit (the
    source does not exist: an error about it would mean the option went unchecked)."""
    from warpdem.cli import main

    argv = [str(tmp_path / "missing") if a == "SRC" else str(tmp_path / "out") if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_users_batch_folder_is_not_a_sweeps_batch(tmp_path):
    """A folder named batch_7 holding a user's notes is not a sweep's batch (no run.json or
    snapshots): a run into the directory leaves it, where it had removed it with the batches."""
    from warpdem.api import replace_earlier_run
    from warpdem.results import batch_dirs

    (tmp_path / "batch_7").mkdir()
    (tmp_path / "batch_7" / "notes.txt").write_text("keep")
    (tmp_path / "batch_0" / "snapshots").mkdir(parents=True)  # a sweep's batch killed before its run.json
    assert batch_dirs(tmp_path) == [tmp_path / "batch_0"]
    replace_earlier_run(tmp_path, -1)
    assert (tmp_path / "batch_7" / "notes.txt").read_text() == "keep" and not (tmp_path / "batch_0").exists()


def test_a_wrong_kind_of_path_is_named_as_such(uninterrupted, tmp_path, capsys):
    """pores given a directory that does not exist or a snapshot file, run given an existing
    file as its directory: said as such (they had read 'no snapshots' and '[Errno 17] File
    exists')."""
    from warpdem.cli import main

    snap = list_snapshots(uninterrupted[0])[-1]
    (tmp_path / "a_file").write_text("")
    for argv, message in ((["pores", str(tmp_path / "missing")], "missing: no such run directory"),
                          (["pores", str(snap)], f"{snap}: a file, not a run directory (a snapshot's run directory is the folder"
                                                  " above its snapshots/)"),
                          (["run", "examples/tiny_cup.toml", "--out", str(tmp_path / "a_file")],
                           "a_file: exists and is not a directory"),
                          (["resume", str(uninterrupted[0]), "--out", str(tmp_path / "r")],
                           f"{uninterrupted[0]}: a directory, not a snapshot: give one of its snapshots, e.g. the last, {snap}")):
        assert main(argv) == 2
        assert message in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["pores", "DIR"], ["export", "DIR", "out.ply"], ["slice", "DIR", "out.png"], ["view", "DIR"]])
def test_commands_on_a_sweeps_directory_point_at_its_batches(argv, tmp_path, capsys):
    """A sweep's directory (run --workers) keeps its snapshots and recording in its batches'
    directories: the commands that read them say so, naming batch_0 and batch_10 in order
    (they advised running with snapshots, which the sweep had)."""
    from warpdem.cli import main

    for name in ("batch_10", "batch_0", "batch_notes"):
        (tmp_path / name).mkdir()
    for name in ("batch_10", "batch_0"):  # a batch is a run directory
        (tmp_path / name / "run.json").write_text("{}")
    assert main([str(tmp_path) if a == "DIR" else str(tmp_path / a) if "." in a else a for a in argv]) == 2
    assert "It is a sweep's directory (run --workers): each batch's snapshots and recording are in its own, batch_0, batch_10;" \
        in capsys.readouterr().err


def test_commands_read_a_run_directorys_snapshots(uninterrupted, tmp_path, capsys):
    """export, slice and pores take a run directory (its last snapshot, or all of them)."""
    import trimesh

    from warpdem.cli import main

    out, result = uninterrupted
    assert main(["export", str(out), str(tmp_path / "packing.ply"), "--unit", "m"]) == 0
    assert trimesh.load(tmp_path / "packing.ply").volume == pytest.approx(sum(result.info["solid_volume_m3"]), rel=1e-6)
    assert main(["slice", str(out), str(tmp_path / "section.png"), "--normal", "0", "0", "1"]) == 0
    assert (tmp_path / "section.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["pores", str(out), "--voxel-mm", "0.06", "--no-permeability"]) == 0
    pores = np.genfromtxt(out / "pores.csv", delimiter=",", names=True)
    np.testing.assert_allclose(pores["stress_MPa"], result.curves["stress_MPa"])  # a row per recorded level
    assert (pores["pore_count"] > 0).all()
    assert main(["export", str(tmp_path), str(tmp_path / "none.stl")]) == 2
    assert "no snapshots" in capsys.readouterr().err


def test_pores_update_extracts_only_the_missing_levels(uninterrupted, tmp_path, monkeypatch):
    """``pores --update`` keeps pores.csv's rows and extracts the levels it lacks: the table
    equals a full extraction, with one network computed per missing level; another voxel size
    is refused, naming the file. (One world: its levels are the last rows.)"""
    import shutil

    from warpdem import pores

    out, result = uninterrupted
    run = tmp_path / "run"
    shutil.copytree(out, run)
    full = pores.run_pores(run, 6e-5, permeability=False)
    lines = (run / "pores.csv").read_text().splitlines(keepends=True)
    (run / "pores.csv").write_text("".join(lines[:-2]))  # the last two levels lost
    computed = []
    real = pores.pore_network
    monkeypatch.setattr(pores, "pore_network", lambda *a, **k: computed.append(1) or real(*a, **k))
    updated = pores.run_pores(run, 6e-5, permeability=False, update=True)
    assert len(computed) == len(np.unique(result.curves["step"][-2:]))  # one network per snapshot
    for name in ("world", "stress_MPa", "pore_count", "throat_count", "mean_pore_radius_mm"):
        np.testing.assert_allclose(updated[name], full[name], rtol=1e-9, err_msg=name)
    with pytest.raises(ValueError, match="pores.csv: made at voxel 0.06 mm, not 0.05 mm"):
        pores.run_pores(run, 5e-5, permeability=False, update=True)


def test_pores_update_restores_levels_recorded_at_one_stress(uninterrupted, tmp_path, monkeypatch):
    """Levels passed in one check are recorded at one stress, a row each (here the last
    snapshot's level, read as three): an update that lost two of those rows extracts them
    again from one network and keeps the third, and the table equals a full extraction."""
    import shutil

    from warpdem import pores

    out, _ = uninterrupted
    run = tmp_path / "run"
    shutil.copytree(out, run)
    last, real_read = list_snapshots(run)[-1], snapshot.read_snapshot

    def three_levels_in_the_last(path):
        snap = real_read(path)
        if path == str(last):
            rows = np.concatenate([np.arange(len(snap.curves["step"]))] + 2 * [np.flatnonzero(snap.curves["step"] == snap.step)])
            snap.curves = {name: values[rows] for name, values in snap.curves.items()}
        return snap

    monkeypatch.setattr(snapshot, "read_snapshot", three_levels_in_the_last)
    full = pores.run_pores(run, 6e-5, permeability=False)
    assert np.sum(full["stress_MPa"] == full["stress_MPa"][-1]) == 3
    lines = (run / "pores.csv").read_text().splitlines(keepends=True)
    (run / "pores.csv").write_text("".join(lines[:-2]))
    computed = []
    real = pores.pore_network
    monkeypatch.setattr(pores, "pore_network", lambda *a, **k: computed.append(1) or real(*a, **k))
    updated = pores.run_pores(run, 6e-5, permeability=False, update=True)
    assert len(computed) == 1
    for name in ("world", "stress_MPa", "pore_count", "throat_count", "mean_pore_radius_mm"):
        np.testing.assert_allclose(updated[name], full[name], rtol=1e-9, err_msg=name)


def test_an_output_is_on_disk_before_it_takes_its_name(tmp_path, monkeypatch):
    """atomic_output syncs the whole new file before renaming it into place: a power loss then
    leaves the old file or the whole new one under the name, not the name over blocks the disk
    had not written yet."""
    import os

    from warpdem import results

    events = []
    sync, replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}"), os.fstat(fd).st_size))
        sync(fd)

    def rename(src, dst):
        events.append(("replace", str(src), str(dst)))
        replace(src, dst)

    monkeypatch.setattr(results.os, "fsync", fsync)
    monkeypatch.setattr(results.os, "replace", rename)
    text = "world,stress_MPa\n" + "0,1.0\n" * 1000
    results.atomic_write_text(tmp_path / "curves.csv", text)
    assert [e[0] for e in events] == ["fsync", "replace"]
    assert events[0][1] == events[1][1] and events[0][2] == len(text)  # the temporary file, whole, then renamed
    assert (tmp_path / "curves.csv").read_text() == text


def test_a_world_that_finished_first_is_exported_at_its_last_recorded_stress(tmp_path, capsys):
    """Two worlds of the tiny cup, one to 1 MPa, the other on to 2 MPa: in the last snapshot the
    first is frozen where it finished, and its packing (what export and slice label) stands at
    its last recorded row's stress, not at the check's reading of its frozen walls (a review:
    3.39 against its 3.00 MPa)."""
    from helpers import TINY_CUP

    from warpdem.cli import main
    from warpdem.scenario import parse_scenario

    text = TINY_CUP + '[[world]]\nname = "short"\n[[world]]\nname = "long"\nloading = { target_stress_MPa = 2.0 }\n'
    out = tmp_path / "run"
    result = warpdem.run_scenario(parse_scenario(text, "two.toml"), device="cpu", out_dir=out)
    last = read_snapshot(list_snapshots(out)[-1])
    short = result.curves["world"] == 0
    assert result.curves["stress_MPa"][short].max() < result.curves["stress_MPa"][~short].max()
    assert last.packing("short").stress_MPa == pytest.approx(result.curves["stress_MPa"][short][-1], rel=1e-12)
    assert last.packing("long").stress_MPa == pytest.approx(result.curves["stress_MPa"][~short][-1], rel=0.2)
    capsys.readouterr()
    assert main(["export", str(out), str(tmp_path / "short.ply"), "--world", "short"]) == 0
    out_text = capsys.readouterr().out
    assert f"at {result.curves['stress_MPa'][short][-1]:.3g} MPa" in out_text
    # the state it is in is said as such (it read "at no recorded level (written where the run stopped)")
    last_row = int(result.curves["step"][short][-1])
    assert f"world 'short' frozen since level {result.curves['level_MPa'][short][-1]:g} MPa (step {last_row})" in out_text


def test_a_snapshot_whose_bytes_changed_is_refused_by_its_checksums(uninterrupted, tmp_path):
    """One byte of the grain positions flipped on disk: HDF5's Fletcher-32 checksum of the chunk
    no longer matches, and the snapshot is refused as damaged instead of read with a grain
    moved; the resume group's arrays carry checksums too."""
    import shutil

    out, _ = uninterrupted
    path = tmp_path / "damaged.h5"
    shutil.copy(list_snapshots(out)[-1], path)
    with h5py.File(path, "r") as f:
        for name in ("grains/pos_m", "resume/data/" + next(iter(f["resume/data"]))):
            assert f[name].fletcher32, name
        chunk = f["grains/pos_m"].id.get_chunk_info(0)
    data = bytearray(path.read_bytes())
    data[chunk.byte_offset + chunk.size // 2] ^= 0x10
    path.write_bytes(bytes(data))
    with pytest.raises(SnapshotError, match="damaged.h5: damaged: a dataset fails its checksum"):
        read_snapshot(path)
    # an attribute (one digit of the scenario's particle modulus), which Fletcher-32 does not cover
    edited = tmp_path / "edited.h5"
    shutil.copy(list_snapshots(out)[-1], edited)
    with h5py.File(edited, "r+") as f:
        f.attrs["scenario"] = f.attrs["scenario"].replace('"particle_modulus_GPa": 1.0', '"particle_modulus_GPa": 7.0', 1)
    with pytest.raises(SnapshotError, match="edited.h5: damaged: its attributes .* have changed since it was written"):
        read_snapshot(edited)
