"""Pore structure of a voxelised sample: the pore network (PoreSpy's SNOW2 watershed) and the
absolute permeability along the loading axis (OpenPNM Stokes flow on that network).

Radii, as the paper reports them: a pore's radius is that of the sphere of its region's
volume (``pore.equivalent_diameter`` / 2), a throat's that of the largest sphere in its
constriction (``throat.inscribed_diameter`` / 2). Permeability: boundary pores are added on
the two z faces only (the platen and the bottom plate), the pressure drop is imposed between
them, and K = Q mu L / (A dP) with L the image's height plus the two boundary layers and A
the sample's cross-section (its voxels' mean area per layer).
"""
from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix, csgraph

from .voxels import PoreImage

# The default voxel: the median grain diameter over 25. In the voxel-size study (200-grain cup,
# D/5 to D/50, benchmarks/RESULTS.md) porosity and permeability are converged there (within
# 0.002 and 5 % of D/50); pore and throat counts and mean radii are not converged at any size
# (SNOW2 splits pores further as voxels shrink), so they are compared at one D/voxel only.
VOXELS_PER_DIAMETER = 25
# Coarser than a tenth of the median diameter SNOW2 finds few pores or none: the CI cup at
# 20 MPa has 480 at D/25, 48 at D/6.6, 7 at D/4.4, and from D/3.3 none (PoreSpy then fails
# inside), each silently; a run or ``pores`` refuses such a voxel
MIN_VOXELS_PER_DIAMETER = 10
BOUNDARY_VOXELS = 3  # PoreSpy's default boundary layer on each flow face
WATER_VISCOSITY_PA_S = 1.0e-3  # K depends on neither: they are needed to run the flow
PRESSURE_DROP_PA = 1.0


@dataclass
class PoreNetwork:
    """The network of one image, in SI units."""

    pore_count: int  # pores of the sample (boundary pores not counted)
    throat_count: int  # throats between those pores
    mean_pore_radius_m: float
    mean_throat_radius_m: float
    permeability_m2: float  # along z; 0 when no pore path joins the two faces
    voxel_size_m: float
    network: dict  # the OpenPNM-format dict from SNOW2, boundary pores included
    sample_volume_m3: float = float("nan")  # of the image's sample voxels: pore counts are extensive, divide by it
    image_porosity: float = float("nan")  # pore voxels over sample voxels (fraction)

    @property
    def coordination_number(self) -> float:
        """The mean number of throats a pore of the sample has to others of it (2 x throats /
        pores; its throats to the boundary pores of the plate and platen not counted)."""
        return 2.0 * self.throat_count / self.pore_count if self.pore_count else float("nan")


def coarsest_voxel_m(median_diameter_m: float) -> float:
    """The largest voxel (m) a pore network is extracted at, for grains of this median
    equivalent diameter (m): MIN_VOXELS_PER_DIAMETER voxels across it."""
    return median_diameter_m / MIN_VOXELS_PER_DIAMETER


def voxel_too_coarse(voxel_size_m: float, median_diameter_m: float, what: str = "median grain diameter") -> str | None:
    """Why ``voxel_size_m`` is too coarse for grains of ``median_diameter_m`` (both m; ``what``
    it is, in the message), or None."""
    if voxel_size_m <= coarsest_voxel_m(median_diameter_m) * (1 + 1e-9):
        return None
    return (f"a voxel of {voxel_size_m * 1e3:g} mm is the {what} ({median_diameter_m * 1e3:.4g} mm) /"
            f" {median_diameter_m / voxel_size_m:.3g}, too coarse for SNOW2 to find the pores: at most D/{MIN_VOXELS_PER_DIAMETER}"
            f" ({coarsest_voxel_m(median_diameter_m) * 1e3:.4g} mm); D/{VOXELS_PER_DIAMETER}"
            f" ({median_diameter_m / VOXELS_PER_DIAMETER * 1e3:.4g} mm) converges porosity and permeability")


def pore_network(image: PoreImage, permeability: bool = True) -> PoreNetwork:
    """Extract the pore network of ``image`` and (``permeability``) its Stokes permeability."""
    import porespy as ps

    pore = image.pore
    if not pore.any():
        raise ValueError(f"pore_network: the image ({' x '.join(map(str, pore.shape))} voxels of {image.voxel_size_m * 1e3:g} mm)"
                         " has no pore voxels")
    # serial watershed: PoreSpy's parallel one (its default, settings.divs = 2) crops every axis
    # to a multiple of the divisions, which drops the top layer of an odd-height image, and with
    # it every top boundary pore, so the permeability came out 0
    # its "Disabling paralelization" warning fires on every call, even asked for the serial one
    snow_log = logging.getLogger("porespy.networks._snow2")
    level = snow_log.level
    snow_log.setLevel(logging.ERROR)
    try:
        snow = ps.networks.snow2(pore, voxel_size=image.voxel_size_m, boundary_width=[0, 0, BOUNDARY_VOXELS], parallel_kw=None)
    except IndexError:  # PoreSpy's label_boundaries, where the watershed found no pore regions
        snow = None
    finally:
        snow_log.setLevel(level)
    if snow is None or not len(snow.network["pore.coords"]):
        raise ValueError(f"pore_network: SNOW2 found no pores in the image ({image.porosity * 100:.1f} % pore at"
                         f" {image.voxel_size_m * 1e3:g} mm voxels): the voxels are too coarse for its pore space")
    net = snow.network
    low, high = _faces(net["pore.coords"], image)
    inner = ~(low | high)
    conns = net["throat.conns"]
    between_inner = inner[conns[:, 0]] & inner[conns[:, 1]] if len(conns) else np.zeros(0, dtype=bool)
    return PoreNetwork(
        pore_count=int(inner.sum()),
        throat_count=int(between_inner.sum()),
        mean_pore_radius_m=float(np.mean(net["pore.equivalent_diameter"][inner]) / 2) if inner.any() else 0.0,
        mean_throat_radius_m=float(np.mean(net["throat.inscribed_diameter"][between_inner]) / 2) if between_inner.any() else 0.0,
        permeability_m2=_permeability(net, image, low, high) if permeability else float("nan"),
        voxel_size_m=image.voxel_size_m,
        network=net,
        sample_volume_m3=float(image.sample.sum()) * image.voxel_size_m**3,
        image_porosity=image.porosity,
    )


def _faces(coords: np.ndarray, image: PoreImage) -> tuple[np.ndarray, np.ndarray]:
    """Which pores are boundary pores at the bottom and at the top: their centres lie in the
    added layers. (SNOW2's own zmin/zmax labels mark every pore when no pore reaches a face.)"""
    z = coords[:, 2] / image.voxel_size_m
    return z < BOUNDARY_VOXELS, z > BOUNDARY_VOXELS + image.pore.shape[2]


def _permeability(net: dict, image: PoreImage, bottom: np.ndarray, top: np.ndarray) -> float:
    """Stokes-flow permeability along z of the SNOW2 network ``net`` (m^2), whose boundary
    pores at the two faces are ``bottom`` and ``top`` (bool per pore)."""
    import openpnm as op

    # only the clusters of pores joined to both faces carry flow; the rest would make the
    # system singular
    conns = net["throat.conns"]
    count = len(net["pore.coords"])
    graph = coo_matrix((np.ones(len(conns)), (conns[:, 0], conns[:, 1])), shape=(count, count))
    _, cluster = csgraph.connected_components(graph, directed=False)
    spanning = np.intersect1d(cluster[bottom], cluster[top])
    if not spanning.size:
        return 0.0
    pn = op.io.network_from_porespy(net)
    op.topotools.trim(network=pn, pores=np.flatnonzero(~np.isin(cluster, spanning)))
    pn["pore.diameter"] = pn["pore.equivalent_diameter"]
    pn["throat.diameter"] = pn["throat.inscribed_diameter"]
    pn["throat.spacing"] = pn["throat.total_length"]
    pn.add_model(propname="throat.hydraulic_size_factors", model=op.models.geometry.hydraulic_size_factors.pyramids_and_cuboids)
    pn.regenerate_models()
    bottom, top = _faces(pn["pore.coords"], image)
    inlet, outlet = np.flatnonzero(top), np.flatnonzero(bottom)
    water = op.phase.Phase(network=pn)
    water["pore.viscosity"] = WATER_VISCOSITY_PA_S
    water.add_model(propname="throat.hydraulic_conductance", model=op.models.physics.hydraulic_conductance.generic_hydraulic)
    water.regenerate_models()
    flow = op.algorithms.StokesFlow(network=pn, phase=water)
    flow.set_value_BC(pores=inlet, values=PRESSURE_DROP_PA)
    flow.set_value_BC(pores=outlet, values=0.0)
    flow.run()
    rate = float(abs(flow.rate(pores=inlet)[0]))
    length = (image.pore.shape[2] + 2 * BOUNDARY_VOXELS) * image.voxel_size_m
    area = image.sample.sum() / image.sample.shape[2] * image.voxel_size_m**2
    return rate * WATER_VISCOSITY_PA_S * length / (area * PRESSURE_DROP_PA)


def original_median_diameter_m(grains: dict) -> float:
    """The median equivalent diameter (m) of the grains a run started with, from any of its
    snapshots' ``grains``: each original's volume is its pieces' (cutting keeps it). So the
    default voxel is one size whichever snapshots a directory holds (a resumed run's start
    later; there the unbroken grains alone were fewer and smaller, or none)."""
    _, original = np.unique(np.stack([grains["world"], grains["original"]], axis=1), axis=0, return_inverse=True)
    volume = np.bincount(original.ravel(), weights=grains["volume_m3"])
    return float(np.median(np.cbrt(6.0 * volume / np.pi)))


def run_pores(run_dir, voxel_size_m: float | None = None, permeability: bool = True, device: str = "cpu",
              workers: int = 1, update: bool = False) -> dict[str, np.ndarray]:
    """The pore network of every world at every level recorded in a run's snapshots, after the
    run (for runs made without ``[run] pore_voxel_size_mm``, or to try another voxel size);
    written to ``run_dir/pores.csv``. ``voxel_size_m`` defaults to the median diameter of the
    original grains over VOXELS_PER_DIAMETER. ``workers`` > 1 extracts that many snapshots at
    once in separate processes. ``update``: keep the rows of an existing pores.csv (same voxel
    size) and extract only the levels it lacks, e.g. those a resumed run added. Returns the
    columns (``compaction.PORE_COLUMNS``)."""
    # imported here: compaction, which snapshot needs, itself uses this module
    from .compaction import PORE_COLUMNS
    from .results import atomic_write_text, sweep_note, table_csv
    from .snapshot import SnapshotError, list_snapshots

    if not Path(run_dir).is_dir():
        what = "a file, not a run directory" + (" (a snapshot's run directory is the folder above its snapshots/)"
                                               if Path(run_dir).is_file() else "")
        raise SnapshotError(f"{run_dir}: {what if Path(run_dir).exists() else 'no such run directory'}")
    snapshots = list_snapshots(run_dir)
    if not snapshots:
        raise SnapshotError(f"{run_dir}: no snapshots (run with [run] snapshots = true and an output directory).{sweep_note(run_dir)}")
    from .snapshot import read_snapshot

    given = voxel_size_m is not None
    if not given:
        voxel_size_m = original_median_diameter_m(read_snapshot(snapshots[0]).grains) / VOXELS_PER_DIAMETER
    out = Path(run_dir) / "pores.csv"
    kept = _kept_rows(out, voxel_size_m) if update and out.is_file() else []  # a damaged file named before any snapshot is read
    if given and (why := voxel_too_coarse(voxel_size_m, original_median_diameter_m(read_snapshot(snapshots[0]).grains))):
        raise ValueError(f"{run_dir}: voxel size (--voxel-mm): {why}")
    # counted, not a set: levels passed in one check are recorded at one stress, a row each
    done = Counter((int(r[0]), _level_key(r[1])) for r in kept)
    jobs = [(str(path), voxel_size_m, permeability, device, done) for path in snapshots]
    if workers > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # spawned, not forked: a forked Warp runtime is not safe to use
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            parts = list(pool.map(_snapshot_pores, *zip(*jobs)))
    else:
        parts = [_snapshot_pores(*job) for job in jobs]
    rows = sorted(kept + [row for part in parts for row in part], key=lambda row: (row[0], row[1]))  # by world and stress
    columns = {name: np.array([r[i] for r in rows]) for i, name in enumerate(PORE_COLUMNS)}
    atomic_write_text(out, table_csv(columns, PORE_COLUMNS))
    return columns


def _level_key(stress_MPa: float) -> float:
    """A recorded stress to 6 significant digits (pores.csv keeps 10), for matching levels."""
    return float(f"{stress_MPa:.6g}")


def _kept_rows(path: Path, voxel_size_m: float) -> list[tuple]:
    """The rows of an existing pores.csv, which must have been made at ``voxel_size_m``."""
    from .compaction import PORE_COLUMNS
    from .rundir import REQUIRED_COLUMNS, RunDirError, read_table

    # a damaged file is named, with its line or column
    table = read_table(path, (*REQUIRED_COLUMNS["pores.csv"], "voxel_size_mm"), required=True)
    missing = [c for c in PORE_COLUMNS if c not in table]
    if missing:
        raise RunDirError(f"{path}: no column {', '.join(missing)} (written by an earlier warpdem): extract every level anew"
                         " (without --update)")
    if len(table["world"]) == 0:
        return []
    made_at = np.unique(table["voxel_size_mm"])
    if len(made_at) != 1 or not np.isclose(made_at[0], voxel_size_m * 1e3, rtol=1e-6):
        raise ValueError(f"{path}: made at voxel {', '.join(f'{v:g}' for v in made_at)} mm, not {voxel_size_m * 1e3:g} mm; "
                         "update it at that size (--voxel-mm) or extract every level anew (without --update)")
    counts = ("world", "pore_count", "throat_count")
    return [tuple(int(table[c][i]) if c in counts else float(table[c][i]) for c in PORE_COLUMNS) for i in range(len(table["world"]))]


def _snapshot_pores(path: str, voxel_size_m: float, permeability: bool, device: str, done: Counter | None = None) -> list[tuple]:
    """pores.csv rows of the levels one snapshot was written for, every world, except as many
    of each (world, stress) level as ``done`` counts."""
    from .snapshot import read_snapshot
    from .voxels import packing_pore_image

    snap = read_snapshot(path)
    recorded = snap.curves["step"] == snap.step
    rows = []
    for w in np.unique(snap.curves["world"][recorded]):
        stresses, skipped = [], Counter()
        for stress in snap.curves["stress_MPa"][recorded & (snap.curves["world"] == w)]:
            key = (int(w), _level_key(float(stress)))
            if skipped[key] < (done or {}).get(key, 0):
                skipped[key] += 1
            else:
                stresses.append(float(stress))
        if not stresses:
            continue
        net = pore_network(packing_pore_image(snap.packing(int(w)), voxel_size_m, device), permeability)
        rows += [pore_row(int(w), stress, net) for stress in stresses]
    return rows


def pore_row(world: int, stress_MPa: float, net: PoreNetwork) -> tuple:
    """One pores.csv row (``compaction.PORE_COLUMNS``) of a network."""
    return (world, stress_MPa, net.pore_count, net.throat_count, net.mean_pore_radius_m * 1e3, net.mean_throat_radius_m * 1e3,
            net.coordination_number, net.sample_volume_m3 * 1e9, net.image_porosity * 100.0, net.permeability_m2, net.voxel_size_m * 1e3)
