"""Pore network (PoreSpy SNOW2) and Stokes permeability (OpenPNM) on images of known pores."""
import numpy as np
import pytest

from helpers import simple_cubic_image
from warpdem.pores import pore_network
from warpdem.voxels import PoreImage

VOXEL_M = 1e-5


def _image(pore):
    return PoreImage(pore, np.ones(pore.shape, dtype=bool), VOXEL_M, np.zeros(3))


def test_two_cavities_and_a_channel():
    """Two spherical cavities of radius 12 voxels joined by a channel of radius 4: 2 pores of
    equal-volume radius 12 voxels (within 5 %: each has half the channel too), 1 throat of
    inscribed radius 4 voxels (within half a voxel)."""
    i, j, k = np.indices((80, 40, 40))
    pore = (((i - 20) ** 2 + (j - 20) ** 2 + (k - 20) ** 2 <= 144) | ((i - 60) ** 2 + (j - 20) ** 2 + (k - 20) ** 2 <= 144)
            | (((j - 20) ** 2 + (k - 20) ** 2 <= 16) & (i > 20) & (i < 60)))
    net = pore_network(_image(pore), permeability=False)
    assert (net.pore_count, net.throat_count) == (2, 1)
    assert abs(net.mean_pore_radius_m / (12 * VOXEL_M) - 1.0) < 0.05
    assert abs(net.mean_throat_radius_m - 4 * VOXEL_M) < 0.5 * VOXEL_M


def test_tube_permeability_follows_poiseuille():
    """A straight tube of radius R along z through solid: K = pi R^4 / (8 A) (Poiseuille over
    the image's cross-section A). The network model (pyramids and cuboids conduits) is within a
    factor of 2.5 of it (it overestimates a uniform tube: one pore and its two half-conduits),
    and its R^4 scaling holds within 15 % between R = 4 and 6 voxels. The image has an odd
    number of voxels along every axis: PoreSpy's parallel watershed cropped such an image to
    even sizes, losing the top layer and with it the flow (K came out 0)."""
    shape = (31, 31, 61)
    i, j, _ = np.indices(shape)
    k = {}
    for radius in (4, 6):
        net = pore_network(_image((i - 15) ** 2 + (j - 15) ** 2 <= radius**2))
        poiseuille = np.pi * (radius * VOXEL_M) ** 4 / 8 / (shape[0] * shape[1] * VOXEL_M**2)
        assert 1 / 2.5 < net.permeability_m2 / poiseuille < 2.5, (radius, net.permeability_m2, poiseuille)
        k[radius] = net.permeability_m2
    assert abs(k[6] / k[4] / 1.5**4 - 1.0) < 0.15, k


def test_a_closed_cavity_does_not_conduct():
    """Pores that reach neither face: counted, with zero permeability."""
    i, j, k = np.indices((30, 30, 30))
    net = pore_network(_image((i - 15) ** 2 + (j - 15) ** 2 + (k - 15) ** 2 <= 64))
    assert net.pore_count == 1 and net.permeability_m2 == 0.0


def test_packing_image_to_network():
    """A voxelised simple cubic packing of 27 icospheres in a box of 3 diameters: its pores are
    the lattice's 4^3 = 64 cavities (8 inside, the others along the walls, plate and platen)
    and its throats the 3 x 4 x 4 x 3 = 144 windows between them, so the coordination number is
    2 x 144 / 64 = 4.5; the sample is the box, (3 d)^3, and its image porosity that of the
    polyhedra within 0.005. The pore space spans the sample, so K > 0, and below the
    Kozeny-Carman bound for its porosity and grain size (K_KC = d^2 n^3 / (180 (1-n)^2)) times
    ten."""
    d = 1e-3
    image, volume = simple_cubic_image(d, d / 20)
    net = pore_network(image)
    n = image.porosity
    assert (net.pore_count, net.throat_count, net.coordination_number) == (64, 144, 4.5)
    assert net.sample_volume_m3 == pytest.approx((3 * d) ** 3, rel=1e-9)
    assert abs(net.image_porosity - (1.0 - volume / d**3)) < 0.005
    assert 0.0 < net.permeability_m2 < 10 * d**2 * n**3 / (180 * (1 - n) ** 2), net.permeability_m2


def test_a_run_writes_pores_csv_that_compare_reads(tmp_path):
    """``run.pore_voxel_size_mm`` extracts the network at every recorded level: pores.csv has
    the documented columns and a row per level, its permeability falls as the sample is
    loaded (the pore space shrinks), and compare reads its observables.

    Loaded to 3 MPa, where the porosity has fallen from 61 to 51 % and the permeability by a
    third: at 1 MPa the porosity had fallen one point, and the permeability of the same packing
    rose 4 % with the libraries a clean install got on 2026-12-16 (porespy 3.2.0, openpnm
    3.6.4, scikit-image 0.26.0, scipy 1.17.1; it fell with earlier ones): the extraction's
    scatter at 40 grains."""
    from helpers import TINY_CUP
    from warpdem.api import run_scenario
    from warpdem.compare import ModelCurves
    from warpdem.results import read_curves
    from warpdem.scenario import parse_scenario

    scenario = parse_scenario(TINY_CUP.replace("check_interval = 100", "check_interval = 100\npore_voxel_size_mm = 0.06")
                              .replace("target_stress_MPa = 1.0", "target_stress_MPa = 3.0").replace("record_every_MPa = 0.5", "record_every_MPa = 1.5"))
    result = run_scenario(scenario, device="cpu", out_dir=tmp_path)
    pores = read_curves(tmp_path / "pores.csv")
    header = (tmp_path / "pores.csv").read_text().splitlines()[0]
    assert header == ("world,stress_MPa,pore_count,throat_count,mean_pore_radius_mm,mean_throat_radius_mm,coordination_number,"
                      "sample_volume_mm3,image_porosity_percent,permeability_m2,voxel_size_mm")
    np.testing.assert_allclose(pores["stress_MPa"], result.curves["stress_MPa"])
    assert np.all(pores["pore_count"] > 0) and np.all(pores["voxel_size_mm"] == 0.06)
    assert pores["permeability_m2"][-1] < pores["permeability_m2"][0]
    model = ModelCurves.from_run_dir(tmp_path)
    values = model.values("pore_count", pores["stress_MPa"], np.full(len(pores["stress_MPa"]), np.nan), [0])[0]
    np.testing.assert_allclose(values, pores["pore_count"])


def test_a_voxel_too_coarse_for_the_pores_is_refused_naming_it(tmp_path):
    """Coarser than D/10 SNOW2 finds few pores or none, silently, or PoreSpy fails inside it: a
    scenario's voxel is refused before the run, naming the field, and ``pores --voxel-mm``
    after it, naming the option and D/voxel; an image where SNOW2 finds no pore regions is a
    ValueError that says so (here a one-voxel cavity)."""
    from helpers import TINY_CUP
    from warpdem.api import run_scenario
    from warpdem.pores import run_pores
    from warpdem.scenario import ScenarioError, parse_scenario

    with pytest.raises(ScenarioError, match=r"\[run\] pore_voxel_size_mm: world 'tiny': a voxel of 0.1 mm is the central grain diameter"
                                            r" \(0.655 mm\) / 6.55, too coarse .* at most D/10 \(0.0655 mm\)"):
        parse_scenario(TINY_CUP.replace("check_interval = 100", "check_interval = 100\npore_voxel_size_mm = 0.1"), "tiny.toml")
    # a gaussian's mean, not the middle of its range, is the grains' central size
    with pytest.raises(ScenarioError, match=r"a voxel of 0.06 mm is the central grain diameter \(0.35 mm\) / 5.83"):
        parse_scenario(TINY_CUP, "tiny.toml", ["run.pore_voxel_size_mm=0.06", 'grains.distribution="gaussian"', "grains.diameter_min_mm=0.3",
                                               "grains.diameter_max_mm=1.0", "grains.diameter_mean_mm=0.35"])
    run_scenario(parse_scenario(TINY_CUP, "tiny.toml", ["loading.target_stress_MPa=0.5"]), device="cpu", out_dir=tmp_path)
    with pytest.raises(ValueError, match=r"voxel size \(--voxel-mm\): a voxel of 0.2 mm is the median grain diameter \(0.6\d* mm\) / 3"):
        run_pores(tmp_path, 0.2e-3, permeability=False)
    assert not (tmp_path / "pores.csv").exists()
    with pytest.raises(ValueError, match=r"SNOW2 found no pores in the image \(3.7 % pore at 0.01 mm voxels\): the voxels are too coarse"):
        pore_network(_image(np.pad(np.ones((1, 1, 1), dtype=bool), 1)), permeability=False)


def test_levels_recorded_from_one_state_share_one_extraction(monkeypatch):
    """Levels that one check passes are recorded from one state: its network is extracted
    once for them (a minute or two each for the paper's cup), and again after a step."""
    from types import SimpleNamespace

    from helpers import make_sim
    from warpdem import compaction
    from warpdem.compaction import CURVE_COLUMNS
    from warpdem.shapes import sphere_shape
    from warpdem.types import Container

    extracted = []
    monkeypatch.setattr(compaction, "pore_network", lambda image, *a: extracted.append(image) or pore_network(image, *a))
    box = Container("box", height_m=2e-3, size_x_m=2e-3, size_y_m=2e-3)
    sim = make_sim([(sphere_shape(1), 1e-3, (0, 0, 0.5e-3), None, (0, 0, 0), (0, 0, 0))], container=box)
    world = SimpleNamespace(breakage=SimpleNamespace(min_fragment_diameter_mm=0.15))
    tables = compaction._Tables(sim, [world], SimpleNamespace(pore_voxel_size_mm=0.1, pore_permeability=False))
    values = {c: 0.0 for c in CURVE_COLUMNS if c != "relative_breakage"}
    for stress in (1.0, 2.0):
        tables.record(sim, 0, {**values, "stress_MPa": stress})
    sim.step(1)
    tables.record(sim, 0, {**values, "stress_MPa": 3.0})
    assert len(extracted) == 2 and [row[1] for row in tables.pores] == [1.0, 2.0, 3.0]
    assert tables.pores[0][2:] == tables.pores[1][2:]


def test_update_names_a_damaged_pores_csv(tmp_path, monkeypatch):
    """``pores --update`` reads the kept pores.csv as report does: a truncated row, a value
    that is not a number, a missing column or a file of before the network's coordination
    number and sample volume is an error naming the file, before any extraction (the snapshots
    are not even opened)."""
    import re

    import warpdem.snapshot
    from warpdem.pores import run_pores
    from warpdem.rundir import RunDirError

    monkeypatch.setattr(warpdem.snapshot, "list_snapshots", lambda run_dir: [tmp_path / "snapshots" / "step_0000000100.h5"])
    header = "world,stress_MPa,pore_count,throat_count,mean_pore_radius_mm,mean_throat_radius_mm,permeability_m2,voxel_size_mm"
    row = "0,0.1557598873,72,229,0.2441772131,0.09133513959,nan,0.1"
    for text, words in ((f"{header}\n{row}\n{row[:20]}\n", r"unreadable: line 3: not the 8 fields of the header"),
                        (f"{header}\n{row.replace('72', 'many')}\n", r"unreadable: line 2: pore_count 'many' is not a number"),
                        (f"{header.rsplit(',', 1)[0]}\n{row.rsplit(',', 1)[0]}\n", r"no column voxel_size_mm"),
                        (f"{header}\n{row}\n", r"no column coordination_number, sample_volume_mm3, image_porosity_percent \(written by an"
                                               r" earlier warpdem\): extract every level anew \(without --update\)")):
        (tmp_path / "pores.csv").write_text(text)
        with pytest.raises(RunDirError, match=re.escape(f"{tmp_path / 'pores.csv'}: ") + words):
            run_pores(tmp_path, 1e-4, permeability=False, update=True)
