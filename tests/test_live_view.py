"""The rerun log of a run: what is written to run.rrd reads back as logged; view_run's errors."""
import re
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
from rerun.chunk import RrdReader

from warpdem.compaction import CURVE_COLUMNS
from warpdem.geometry import packing_of
from warpdem.live_view import (GENERATION_COLOURS, PARTIAL_SUFFIX, RRD_NAME, LiveViewError, RerunLog, grain_mesh, open_run_log,
                               view_run)
from warpdem.sample import build_simulation
from warpdem.scenario import load_scenario

WORLD = "tiny cup/A"  # a space and a slash: entity path parts must be escaped
ENTITY = "tiny\\ cup\\/A"
POROSITY = [45.0, 44.2, 43.1]
STRESS = [0.1, 0.52, 1.04]


@pytest.fixture(scope="module")
def sim():
    sim = build_simulation(load_scenario("examples/tiny_cup.toml"), "cpu")
    sim.step(20)
    sim.report()
    return sim


def rows_by_entity(path) -> dict[str, list[dict]]:
    """Every temporal row of the recording, per entity path, as {column: value}."""
    rows: dict[str, list[dict]] = {}
    for chunk in RrdReader(path).store().stream():
        if not chunk.is_static:
            rows.setdefault(chunk.entity_path, []).extend(chunk.to_record_batch().to_pylist())
    return rows


def static_entities(path) -> set[str]:
    return {chunk.entity_path for chunk in RrdReader(path).store().stream() if chunk.is_static}


def level_values(level: int, sim) -> dict:
    return {"stress_MPa": STRESS[level], "porosity_percent": POROSITY[level], "particle_count": 40,
            "relative_breakage": 0.01 * level, "time_s": float(sim.data.time.numpy()[0]), "step": int(sim.data.step)}


def test_recorded_levels_read_back(sim, tmp_path):
    """Three levels (a grain 'breaks' before the last) and one check: the series hold the
    logged values on the record and stress timelines, the mesh has every grain's vertices and
    triangles and is re-sent whole only when the grains changed."""
    generation = sim.model.grain_rows.generation
    with RerunLog([WORLD], tmp_path / RRD_NAME) as log:
        for level in range(3):
            if level:
                sim.step(10)
                sim.report()
            if level == 2:
                generation[3] = 2  # the host mirror packing_of reads; restored below
            log.record(sim, 0, level_values(level, sim))
        log.check(sim, [SimpleNamespace(phase="load")])
    try:
        packing = packing_of(sim, 0)
        expected = grain_mesh(packing)
        reference = trimesh.util.concatenate(packing.meshes())  # one trimesh per grain: built independently
    finally:
        generation[3] = 0
    assert not (tmp_path / (RRD_NAME + PARTIAL_SUFFIX)).exists()
    # rerun's own loader (the viewer's) accepts the file
    subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(tmp_path / RRD_NAME)], check=True, capture_output=True)
    rows = rows_by_entity(tmp_path / RRD_NAME)

    porosity = [r for r in rows[f"/series/porosity_percent/{ENTITY}"] if r.get("record") is not None]
    assert [r["record"] for r in porosity] == [0, 1, 2]
    assert [r["stress_kPa"] for r in porosity] == [100, 520, 1040]
    np.testing.assert_allclose([r["Scalars:scalars"][0] for r in porosity], POROSITY, rtol=1e-12)
    breakage = rows[f"/series/relative_breakage/{ENTITY}"]
    np.testing.assert_allclose([r["Scalars:scalars"][0] for r in breakage], [0.0, 0.01, 0.02], rtol=1e-12)
    # the check adds a stress row on sim_time / step only, at the report's stress
    check = [r for r in rows[f"/series/stress_MPa/{ENTITY}"] if r.get("record") is None]
    assert len(check) == 1 and check[0]["step"] == sim.data.step
    assert check[0]["Scalars:scalars"][0] == pytest.approx(sim.last_report.stress_Pa[0] / 1e6)

    grains = sorted(rows[f"/world/{ENTITY}/grains"], key=lambda r: r["record"])
    n_vertices = sum(len(packing.shapes[s].vertices) for s in packing.shape_index)
    n_faces = sum(len(packing.shapes[s].faces) for s in packing.shape_index)
    assert [len(r["Mesh3D:vertex_positions"]) for r in grains] == [n_vertices] * 3
    # triangles and colours at the first record and after the breakage, not in between
    assert [r.get("Mesh3D:triangle_indices") is not None for r in grains] == [True, False, True]
    # the last record against the trimesh-built mesh of the same state (positions are float32)
    last = grains[-1]
    assert len(last["Mesh3D:triangle_indices"]) == n_faces
    np.testing.assert_array_equal(last["Mesh3D:triangle_indices"], reference.faces)
    np.testing.assert_allclose(last["Mesh3D:vertex_positions"], reference.vertices, rtol=0, atol=1e-9)
    colours = np.array(last["Mesh3D:vertex_colors"], dtype=np.uint32)
    broken = expected.vertex_grain == 3
    rgba = GENERATION_COLOURS.astype(np.uint32) @ np.array([1 << 24, 1 << 16, 1 << 8]) + 255
    assert np.all(colours[broken] == rgba[2]) and np.all(colours[~broken] == rgba[0])
    assert np.array_equal(np.array(last["Mesh3D:class_ids"])[broken], np.full(broken.sum(), 2))
    # lit: unit vertex normals pointing out of each grain (a mesh without them is drawn unlit,
    # and touching grains of one colour merge into a blob), on every record
    assert all(len(r["Mesh3D:vertex_normals"]) == n_vertices for r in grains)
    normals = np.array(last["Mesh3D:vertex_normals"])
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, rtol=1e-6)
    outward = np.einsum("ij,ij->i", normals, reference.vertices - packing.pos_m[expected.vertex_grain])
    assert np.all(outward > 0)

    assert {f"/world/{ENTITY}/container", f"/world/{ENTITY}/platen"} <= static_entities(tmp_path / RRD_NAME)
    # the platen's outline is static at z = 0; its transform (float32) lifts it to the platen,
    # which stands still here, at each record and at the check
    lifts = [r["Transform3D:translation"][0] for r in rows[f"/world/{ENTITY}/platen"]]
    np.testing.assert_allclose(lifts, [(0.0, 0.0, sim.platen_height()[0])] * 4, rtol=1e-7)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_interrupted_log_leaves_only_the_partial_file(sim, tmp_path):
    """Until close() the data sits in run.rrd.partial (readable without a footer); close()
    moves it to run.rrd."""
    log = RerunLog([WORLD], tmp_path / RRD_NAME)
    log.record(sim, 0, level_values(0, sim))
    log.rec.flush()
    partial = tmp_path / (RRD_NAME + PARTIAL_SUFFIX)
    assert partial.is_file() and not (tmp_path / RRD_NAME).exists()
    assert any(c.entity_path == f"/world/{ENTITY}/grains" for c in RrdReader(partial).stream())
    log.close()
    assert (tmp_path / RRD_NAME).is_file() and not partial.exists()


def test_run_log_modes(tmp_path):
    """'off' and runs without a directory don't log; 'file' writes DIR/run.rrd."""
    assert open_run_log("off", tmp_path, [WORLD]) is None
    assert open_run_log("file", None, [WORLD]) is None
    open_run_log("file", tmp_path, [WORLD]).close()
    assert (tmp_path / RRD_NAME).is_file()
    with pytest.raises(ValueError, match="one of off, file, live"):
        open_run_log("on", tmp_path, [WORLD])


def test_view_run_without_recording(tmp_path):
    """No recording: how to make one; a killed run's: where it is, under run.rrd.partial, or
    under its temporary name where the run was killed before replacing an earlier one."""
    with pytest.raises(FileNotFoundError, match='rerun = "file"'):
        view_run(tmp_path)
    hidden = tmp_path / f".{RRD_NAME}{PARTIAL_SUFFIX}.x1y2z3.tmp"
    hidden.write_bytes(b"")
    with pytest.raises(FileNotFoundError, match=rf"There is {re.escape(hidden.name)}, left by an interrupted run: open it with"):
        view_run(tmp_path)
    (tmp_path / (RRD_NAME + PARTIAL_SUFFIX)).write_bytes(b"")
    with pytest.raises(FileNotFoundError, match=rf"There is {RRD_NAME}{PARTIAL_SUFFIX}, left by an interrupted run"):
        view_run(tmp_path)


def test_view_run_opens_the_recording(tmp_path, monkeypatch):
    """The viewer is this Python's rerun, on DIR/run.rrd (--web-viewer for a machine with no
    display); its exit status is returned."""
    (tmp_path / RRD_NAME).write_bytes(b"")
    launched = []
    monkeypatch.setattr("warpdem.live_view.subprocess.run", lambda command: launched.append(command) or SimpleNamespace(returncode=3))
    assert view_run(tmp_path, web=True) == 3
    assert launched[0][1:] == ["-m", "rerun", str(tmp_path / RRD_NAME), "--web-viewer"]
    # without a display the native viewer would fail with rerun's own error: --web is offered
    monkeypatch.setattr("sys.platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(LiveViewError, match="serves it to a browser instead") as err:
        view_run(tmp_path)
    assert f"'warpdem view {tmp_path} --web'" in str(err.value) and len(launched) == 1


def test_on_record_logs_each_new_level_once(sim, tmp_path):
    """As run_compaction's on_record hook: two levels recorded in one check, then a third; the
    rows already logged are not logged again."""
    rows = [tuple({**dict.fromkeys(CURVE_COLUMNS, 0.0), "world": 0, **level_values(k, sim)}[c] for c in CURVE_COLUMNS)
            for k in range(3)]
    compaction = SimpleNamespace(sim=sim, tables=SimpleNamespace(curves=rows[:2]))
    with RerunLog([WORLD], tmp_path / RRD_NAME) as log:
        log.on_record(compaction)
        compaction.tables.curves = rows
        log.on_record(compaction)
    porosity = sorted(rows_by_entity(tmp_path / RRD_NAME)[f"/series/porosity_percent/{ENTITY}"], key=lambda r: r["record"])
    assert [r["record"] for r in porosity] == [0, 1, 2]
    np.testing.assert_allclose([r["Scalars:scalars"][0] for r in porosity], POROSITY, rtol=1e-12)


def test_live_without_a_display_is_refused_before_the_earlier_run_goes(tmp_path, monkeypatch, capsys):
    """``rerun = "live"`` where there is no display: 'warpdem: error:' saying so, exit 2,
    before the run replaces what an earlier one left in its directory (it was a RuntimeError
    traceback, after the earlier run's files had gone)."""
    from warpdem.cli import main

    monkeypatch.setattr("sys.platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    (tmp_path / "curves.csv").write_text("an earlier run's\n")
    assert main(["run", "examples/tiny_cup.toml", "--out", str(tmp_path), "--device", "cpu", "--quiet",
                 "--set", 'run.rerun="live"']) == 2
    assert "warpdem: error: rerun = 'live' needs a display" in capsys.readouterr().err
    assert (tmp_path / "curves.csv").read_text() == "an earlier run's\n"


def test_a_new_run_removes_what_an_interrupted_one_left(tmp_path):
    """A killed run's half-written recording and snapshot are removed by the next run into its
    directory (``warpdem view`` offered the recording as this directory's)."""
    from warpdem.api import replace_earlier_run

    (tmp_path / "snapshots").mkdir()
    left = [tmp_path / (RRD_NAME + PARTIAL_SUFFIX), tmp_path / "snapshots" / ".step_0000030700.h5.x1y2z3.tmp"]
    for path in left:
        path.write_bytes(b"half")
    replace_earlier_run(tmp_path, -1)
    assert not any(path.exists() for path in left)


def test_a_world_without_grains_is_logged_with_an_empty_mesh(tmp_path):
    """A state whose second world has no grains (the API allows it): its level is logged, its
    grains an empty mesh (grain_mesh failed on concatenating nothing)."""
    from helpers import one_grain_and_an_empty_world

    two, full, empty = one_grain_and_an_empty_world()
    two.step(10)
    two.report()
    mesh = grain_mesh(packing_of(two, empty))
    assert mesh.vertices_m.shape == (0, 3) and mesh.triangles.shape == (0, 3)
    with RerunLog(["full", "empty"], tmp_path / RRD_NAME) as log:
        for world in (full, empty):
            log.record(two, world, {**level_values(0, two), "particle_count": 1 - world})
    rows = rows_by_entity(tmp_path / RRD_NAME)
    assert rows["/series/particle_count/empty"][0]["Scalars:scalars"] == [0.0] and "/world/empty/grains" in rows


def test_a_resumed_runs_log_holds_the_whole_run(tmp_path):
    """Resumed from a snapshot into the run's own directory, run.rrd holds every level at the
    record number it has in the uninterrupted run's log: the levels before the resume logged
    again from curves.csv's rows, their grains from the snapshots there (a review: the new
    run.rrd started at the resumed level, the earlier levels gone though their snapshots were
    not), and the new levels after them."""
    import shutil

    import warpdem
    from warpdem.snapshot import list_snapshots, resume_run

    full = tmp_path / "full"
    warpdem.run_scenario(load_scenario("examples/tiny_cup.toml", ['run.rerun="file"']), device="cpu", out_dir=full)
    resumed = tmp_path / "resumed"
    shutil.copytree(full, resumed)
    resume_run(list_snapshots(resumed)[1], resumed, device="cpu")

    def records(run, entity):
        rows = next(rows for path, rows in rows_by_entity(run / RRD_NAME).items() if path.startswith(entity))
        return rows, sorted(row["record"] for row in rows if row.get("record") is not None)

    def porosity(run):
        rows, _ = records(run, "/series/porosity_percent/")
        return {round(row["Scalars:scalars"][0], 9): row["record"] for row in rows if row.get("record") is not None}

    before, after = porosity(full), porosity(resumed)
    assert len(before) >= 4 and after == before
    grains = [path for path in rows_by_entity(full / RRD_NAME) if path.endswith("/grains")]
    assert grains and records(resumed, grains[0])[1] == records(full, grains[0])[1]


def test_live_spawns_the_viewer_of_its_own_recording(tmp_path, monkeypatch):
    """rr.spawn without recording= looks for a global recording, finds none and spawns nothing
    ("Rerun is disabled - spawn() call ignored"): a live run showed no viewer."""
    import rerun as rr

    import warpdem.live_view

    spawned = []
    monkeypatch.setattr(warpdem.live_view, "check_display", lambda: None)
    monkeypatch.setattr(rr, "spawn", lambda **kwargs: spawned.append(kwargs))
    monkeypatch.setattr(rr, "GrpcSink", lambda url: rr.FileSink(str(tmp_path / "viewer.rrd")))  # no viewer to stream to
    with RerunLog([WORLD], spawn=True) as log:
        assert len(spawned) == 1 and spawned[0]["recording"] is log.rec and spawned[0]["connect"] is False


def test_worlds_of_different_widths_do_not_overlap_in_the_scene(tmp_path):
    """Worlds side by side at one pitch, 1.5 times the widest container: a 3 mm box after a 5 mm
    cup had sat at 1.5 times its own width, inside the cup."""
    from warpdem.types import Container

    containers = [Container("cylinder", 7e-3, diameter_m=3e-3), Container("cylinder", 7e-3, diameter_m=5e-3),
                  Container("box", 7e-3, size_x_m=3e-3, size_y_m=3e-3)]
    names = ["narrow", "wide", "box"]
    with RerunLog(names, tmp_path / RRD_NAME) as log:
        for w, container in enumerate(containers):
            log._place_world(w, container, containers)
    place = {}
    for chunk in RrdReader(tmp_path / RRD_NAME).store().stream():
        if chunk.is_static and chunk.entity_path.count("/") == 2 and chunk.entity_path.startswith("/world/"):
            rows = chunk.to_record_batch().to_pylist()
            if rows and rows[0].get("Transform3D:translation"):
                place[chunk.entity_path.split("/")[2]] = rows[0]["Transform3D:translation"][0][0]
    centres = [place[name] for name in names]
    half_widths = [1.5e-3, 2.5e-3, 1.5e-3]
    np.testing.assert_allclose(centres, [0.0, 7.5e-3, 15e-3], rtol=1e-6)
    assert all(centres[k + 1] - half_widths[k + 1] > centres[k] + half_widths[k] for k in range(2))


def test_view_names_a_directory_that_is_not_there(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope: no such run directory"):
        view_run(tmp_path / "nope")


def test_the_live_view_colours_generations_as_the_export_and_the_slices_do():
    """Generations 3 and more had shared one colour in rerun while the PLY and the slices gave
    each its own, so the pictures of one packing disagreed past 3 cuts."""
    from warpdem.export import generation_colours
    from warpdem.live_view import generation_class

    generations = np.arange(12)
    np.testing.assert_array_equal(GENERATION_COLOURS[generation_class(generations)], generation_colours(generations))
