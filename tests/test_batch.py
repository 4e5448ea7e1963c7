"""Variants and a scenario's worlds spread over Dask workers give the same curves, in the same
order, as one state, also when a worker dies."""
import json
import os
import signal
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from helpers import TINY_CUP
from warpdem.api import run_on_workers, run_scenario
from warpdem.batch import close_client, local_client, run_spread, run_variants
from warpdem.results import read_curves
from warpdem.scenario import derive_world, load_scenario, parse_scenario


def test_dask_workers_match_one_state():
    """Five variants (seeds and wall friction) on a LocalCluster of 2 processes, dealt
    round-robin into two states: every variant's curves equal those of the single-state run to
    1e-12 (worlds do not interact), under the variant's own name and index."""
    scenario = parse_scenario(TINY_CUP)
    base = scenario.worlds[0]
    worlds = [derive_world(base, f"v{k}", 3 + k % 2, {"contact.wall_friction": 0.1 * k}) for k in range(5)]
    alone = run_variants(scenario, worlds)
    client = local_client(2)
    try:
        spread = run_variants(scenario, worlds, client=client)
    finally:
        close_client(client)
    assert spread.world_names == alone.world_names == [w.name for w in worlds]
    for k in range(5):
        a, b = alone.curves["world"] == k, spread.curves["world"] == k
        assert a.sum() >= 2
        for column in ("stress_MPa", "porosity_percent", "platen_height_mm"):
            np.testing.assert_allclose(spread.curves[column][b], alone.curves[column][a], rtol=1e-12, err_msg=f"{column} of v{k}")


# weak grains: every world of the tiny cup breaks, so that each world's random draws (planes,
# strengths) are its own whatever worlds share its state
BREAKING = "[breakage]\nenabled = true\nsigma_lim0_MPa = 3\nmin_fragment_diameter_mm = 0.3\n"


@pytest.fixture(scope="module")
def three_worlds(tmp_path_factory):
    """The tiny cup with breakage as three worlds of different seed and wall friction (a
    scenario file), and their result run as one state."""
    path = tmp_path_factory.mktemp("sweep") / "three.toml"
    path.write_text(TINY_CUP + BREAKING + "".join(
        f'\n[[world]]\nname = "w{k}"\nseed = {3 + k}\ncontact.wall_friction = {0.1 * k}\n' for k in range(3)))
    scenario = load_scenario(path)
    return scenario, run_scenario(scenario, device="cpu")


def _same_worlds(spread, alone):
    assert spread.world_names == alone.world_names
    for k in range(len(alone.world_names)):
        a, b = alone.curves["world"] == k, spread.curves["world"] == k
        assert a.sum() >= 2 and a.sum() == b.sum()  # every level once, none lost or doubled
        assert alone.curves["particle_count"][a][-1] > alone.curves["particle_count"][a][0], f"w{k} should break"
        for column in ("stress_MPa", "porosity_percent", "particle_count"):
            np.testing.assert_allclose(spread.curves[column][b], alone.curves[column][a], rtol=1e-12, err_msg=f"{column} of w{k}")


def test_run_on_workers_writes_one_run_directory_as_one_state(three_worlds, tmp_path):
    """Three worlds in two batches on two worker processes: curves.csv and run.json of the run
    directory hold every world once, equal (1e-12) to the worlds run as one state; each batch's
    own directory has its snapshots."""
    scenario, alone = three_worlds
    client = local_client(2)
    try:
        spread = run_on_workers(scenario, client, "cpu", tmp_path / "run")
    finally:
        close_client(client)
    _same_worlds(spread, alone)
    # row for row, as the README says: world by world in scenario order in both (the one state
    # had listed its rows in the order the worlds recorded them)
    for table in ("curves", "psd", "generations"):
        a, b = getattr(alone, table), getattr(spread, table)
        np.testing.assert_array_equal(a["world"], np.sort(a["world"], kind="stable"), err_msg=table)
        np.testing.assert_array_equal(b["world"], a["world"], err_msg=table)
        np.testing.assert_allclose(b["stress_MPa"], a["stress_MPa"], rtol=1e-12, err_msg=table)
    written = read_curves(tmp_path / "run" / "curves.csv")
    np.testing.assert_allclose(written["porosity_percent"], spread.curves["porosity_percent"], rtol=1e-9)
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["world_names"] == ["w0", "w1", "w2"]
    assert sorted(name for b in run["batches"] for name in b["worlds"]) == ["w0", "w1", "w2"]
    for k in range(2):
        assert list((tmp_path / "run" / f"batch_{k}" / "snapshots").glob("step_*.h5"))


def test_a_batch_whose_worker_dies_is_run_again_elsewhere(three_worlds):
    """The worker process running a batch is killed (SIGKILL) mid-run: the scheduler runs that
    batch again, and the gathered result holds each world once, equal to the one-state run."""
    scenario, alone = three_worlds
    client = local_client(2)
    try:
        pids = client.run(os.getpid)  # worker address -> process id
        with ThreadPoolExecutor(1) as pool:
            running = pool.submit(run_spread, scenario, client, None, "cpu", 2)
            deadline = time.monotonic() + 60.0
            busy = []
            while not busy and time.monotonic() < deadline:
                busy = [address for address, tasks in client.processing().items() if tasks]
                time.sleep(0.2)
            assert busy, "no batch started within 60 s"
            time.sleep(2.0)  # inside the run (a batch takes about 10 s)
            os.kill(pids[busy[0]], signal.SIGKILL)
            spread = running.result(timeout=300)
    finally:
        close_client(client)
    _same_worlds(spread, alone)
    assert sorted(name for b in spread.info["batches"] for name in b["worlds"]) == ["w0", "w1", "w2"]


def test_run_refuses_bad_worker_counts(capsys):
    from warpdem.cli import main

    assert main(["run", "examples/tiny_cup.toml", "--out", "unused", "--workers", "0"]) == 2
    assert "--workers: must be >= 1, got 0" in capsys.readouterr().err
    assert main(["run", "examples/tiny_cup.toml", "--out", "unused", "--batches", "-1"]) == 2
    assert "--batches: must be >= 1" in capsys.readouterr().err
    # without workers there are no batches: the option is refused, not ignored by a one-state run
    assert main(["run", "examples/tiny_cup.toml", "--out", "unused", "--workers", "1", "--batches", "3"]) == 2
    assert "--batches 3: batches run on Dask workers" in capsys.readouterr().err


def test_merge_renumbers_each_part_through_its_own_worlds():
    """A part without a table (an empty dict) leaves the other parts' worlds as they are."""
    from warpdem.batch import _joined

    first = {}
    second = {"world": np.array([0, 1, 0]), "value": np.array([1.0, 2.0, 3.0])}
    joined = _joined([first, second], [np.array([0, 2]), np.array([1, 3])])
    np.testing.assert_array_equal(joined["world"], [1, 3, 1])
    np.testing.assert_array_equal(joined["value"], [1.0, 2.0, 3.0])


def test_a_failing_batch_names_its_worlds_and_lets_the_others_finish():
    """A batch that fails otherwise than by its worlds (its process raising) does not cancel
    the others (``client.gather`` would, discarding their runs): the error names the failed
    batch's worlds and where the finished batch's results are."""
    from warpdem.batch import _gather_all
    from warpdem.compaction import CompactionError

    client = local_client(2)
    try:
        futures = [client.submit(time.sleep, 2.0, pure=False), client.submit(os.listdir, "/no/such/directory", pure=False)]
        with pytest.raises(CompactionError) as raised:
            _gather_all(futures, [["good0", "good2"], ["bad"]], ["run/batch_0", "run/batch_1"])
        assert futures[0].status == "finished"  # it ran to its end, after the other had failed
    finally:
        close_client(client)
    message = str(raised.value)
    assert "batch 1 (bad) failed: FileNotFoundError:" in message
    assert message.endswith("The other batches ran to their end: batch 0 (good0, good2) in run/batch_0")


def test_a_batch_of_worlds_sharing_no_deposit_among_themselves_counts_steps_as_the_whole():
    """Three worlds of one packing (one deposition shared in the whole) in two batches: the
    batch holding one of them alone loads the deposit made in a state of its own, as the whole
    does, so that every column, step included, equals the one-state run's (a world depositing
    in the state that loads it counted its deposition's 38,000 steps in 'step')."""
    scenario = parse_scenario(TINY_CUP + "".join(
        f'\n[[world]]\nname = "v{k}"\nseed = 3\nloading.platen_velocity_m_s = {0.25 - 0.05 * k}\n' for k in range(3)))
    alone = run_scenario(scenario, device="cpu")
    client = local_client(2)
    try:
        spread = run_spread(scenario, client, batches=2)
    finally:
        close_client(client)
    assert [b["worlds"] for b in spread.info["batches"]] == [["v0", "v2"], ["v1"]]
    for k in range(3):
        a, b = alone.world(k), spread.world(k)
        assert len(a["step"]) >= 2
        for column in a:
            np.testing.assert_array_equal(b[column], a[column], err_msg=f"{column} of v{k}")


def test_a_batch_resumed_into_its_directory_is_gathered_into_the_sweep(tmp_path):
    """A sweep of three worlds to 0.5 MPa in two batches; batch 1 (world w1) is loaded on to
    1 MPa from its last snapshot into its own directory: the sweep's curves.csv and run.json
    then hold w1's new level under w1's index in the sweep (1), the other worlds' rows as they
    were, instead of the run the batch was resumed from."""
    from warpdem.snapshot import list_snapshots, resume_run

    scenario = parse_scenario(TINY_CUP.replace("target_stress_MPa = 1.0", "target_stress_MPa = 0.5") + "".join(
        f'\n[[world]]\nname = "w{k}"\nseed = {3 + k}\n' for k in range(3)))
    out = tmp_path / "sweep"
    client = local_client(2)
    try:
        run_on_workers(scenario, client, "cpu", out)
    finally:
        close_client(client)
    before = read_curves(out / "curves.csv")
    assert before["level_MPa"].max() == 0.5
    resume_run(list_snapshots(out / "batch_1")[-1], out / "batch_1", "cpu", target_stress_MPa=1.0)
    after, table_text = read_curves(out / "curves.csv"), (out / "curves.csv").read_text()
    w1 = after["world"] == 1
    np.testing.assert_array_equal(after["level_MPa"][w1], [0.1, 0.5, 1.0])
    np.testing.assert_array_equal(after["stress_MPa"][w1], read_curves(out / "batch_1" / "curves.csv")["stress_MPa"])
    for k in (0, 2):
        np.testing.assert_array_equal(after["stress_MPa"][after["world"] == k], before["stress_MPa"][before["world"] == k])
    run = json.loads((out / "run.json").read_text())
    assert run["world_names"] == ["w0", "w1", "w2"] and [w["name"] for w in run["worlds"]] == ["w0", "w1", "w2"]
    assert run["batches"][1]["resumed_from"]["snapshot"].endswith(".h5")
    # batch 0's snapshot resumed into batch 1's directory: the sweep is not gathered from it
    # (it would have held w0 and w2 twice, w1 not at all), and the warning says why
    with pytest.warns(RuntimeWarning, match=r"its sweep's tables were not gathered again: .*batch_1: holds worlds w0, w2, where"
                                            r" the sweep's batch has w1"):
        resume_run(list_snapshots(out / "batch_0")[-1], out / "batch_1", "cpu", target_stress_MPa=1.0)
    assert (out / "curves.csv").read_text() == table_text


def test_a_failed_variant_on_workers_is_an_error_as_in_one_state():
    """run_variants (diagnose, calibrate) on Dask workers: a variant whose platen reaches the
    bottom plate is an error naming it, as in one state (run_state), not a ModelCurves whose
    failed variant has no rows (or rows cut short) to be compared as if it had run."""
    from warpdem.compaction import WorldsFailed

    scenario = parse_scenario(TINY_CUP)
    base = scenario.worlds[0]
    soft = {"contact.particle_modulus_GPa": 0.0005, "contact.wall_modulus_GPa": 0.0005}
    worlds = [derive_world(base, "v0", 3, {}), derive_world(base, "soft", 4, soft), derive_world(base, "v2", 5, {})]
    client = local_client(2)
    try:
        with pytest.raises(WorldsFailed, match="world 'soft': the platen reached the bottom plate") as spread:
            run_variants(scenario, worlds, client=client)
    finally:
        close_client(client)
    with pytest.raises(WorldsFailed) as alone:
        run_variants(scenario, worlds)
    # the study keeps no variant's curves: not "The other worlds ran to their end", as a run says
    assert str(spread.value) == str(alone.value) and "ran to their end" not in str(alone.value)


def test_a_world_failing_in_a_sweep_is_gathered_with_the_others_and_again_on_resume(tmp_path):
    """Three worlds to 0.5 MPa in two batches, the second holding only 'bad' (too soft: the
    platen reaches the bottom plate before its first level). The other batch is not cancelled:
    the sweep's tables hold both good worlds to their target, run.json says which failed and
    why, and the error names it and where the rows are. Resuming batch 0 to 1 MPa gathers the
    sweep again: DIR/curves.csv holds w0's and w2's new level (batch_1 had no tables, as a run
    whose every world failed, and the sweep had silently kept its old ones)."""
    from warpdem.compaction import WorldsFailed
    from warpdem.snapshot import list_snapshots, resume_run

    soft = "contact.particle_modulus_GPa = 0.0005\ncontact.wall_modulus_GPa = 0.0005\n"
    scenario = parse_scenario(TINY_CUP.replace("target_stress_MPa = 1.0", "target_stress_MPa = 0.5")
                              + '\n[[world]]\nname = "w0"\nseed = 3\n' + f'\n[[world]]\nname = "bad"\nseed = 4\n{soft}'
                              + '\n[[world]]\nname = "w2"\nseed = 5\n')
    out = tmp_path / "sweep"
    client = local_client(2)
    try:
        with pytest.raises(WorldsFailed) as raised:
            run_on_workers(scenario, client, "cpu", out)
    finally:
        close_client(client)
    assert str(raised.value).startswith("world 'bad': the platen reached the bottom plate")
    assert str(raised.value).endswith(f"The other worlds ran to their end: their rows are in {out}")
    before = read_curves(out / "curves.csv")
    assert sorted(set(before["world"].tolist())) == [0, 2] and before["level_MPa"].max() == 0.5  # bad: no level
    assert [w["status"][:7] for w in json.loads((out / "run.json").read_text())["worlds"]] == ["reached", "failed:", "reached"]
    assert json.loads((out / "batch_1" / "run.json").read_text())["worlds"][0]["status"].startswith("failed: the platen reached")
    resumed = resume_run(list_snapshots(out / "batch_0")[-1], out / "batch_0", "cpu", target_stress_MPa=1.0)
    assert resumed.info["sweep_regathered"] == str(out.resolve())
    after = read_curves(out / "curves.csv")
    for k in (0, 2):
        assert after["level_MPa"][after["world"] == k].max() == 1.0
    assert [w["status"][:7] for w in json.loads((out / "run.json").read_text())["worlds"]] == ["reached", "failed:", "reached"]
