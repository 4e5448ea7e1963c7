"""The paper's workflow per world: gravity deposition to rest, then uniaxial loading by the
platen at a set velocity, recording at the initial stress and every ``record_every_MPa`` up to
the target.

Porosity follows the paper's Eq. 7: P = (1 - Vp / (S (H0 - dH))) * 100, with H0 the platen
height at the initial stress (0.1 MPa), Vp the solid volume and S the bottom area. Vp is summed
at each record: constant under cutting, it falls under sphere replacement.

Worlds that would deposit alike can share one deposition (``[deposition] share``, see
``deposition_groups``): the first of them deposits alone, and each loads its own copy of the
deposit.
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np

from .breakage import Breaker
from .measure import breakage_potential, generation_counts, percent_finer, relative_breakage, sieve_sizes
from .pores import pore_network, pore_row
from .sample import breakage_of
from .scenario import Scenario, WorldConfig
from .simulation import IntervalReport, Simulation, WorldGrainState
from .types import GrainRows, quat_to_matrix
from .voxels import simulation_pore_image

PSD_COLUMNS = ("world", "stress_MPa", "diameter_mm", "percent_finer")
GENERATION_COLUMNS = ("world", "stress_MPa", "generation", "count")
PORE_COLUMNS = ("world", "stress_MPa", "pore_count", "throat_count", "mean_pore_radius_mm", "mean_throat_radius_mm",
                "coordination_number", "sample_volume_mm3", "image_porosity_percent", "permeability_m2", "voxel_size_mm")
PSD_SIZES = 16  # sieve sizes per record, log-spaced from the cut-off to the largest grain

CURVE_COLUMNS = (
    "world",
    "level_MPa",  # the recorded level the row stands for; stress_MPa is the stress measured there
    "stress_MPa",
    "axial_strain",
    "porosity_percent",
    "void_ratio",
    "particle_count",
    "broken_percent",
    "relative_breakage",
    "platen_stress_MPa",
    "bottom_stress_MPa",
    "platen_height_mm",
    "platen_displacement_mm",
    "time_s",
    "step",
)

DEPOSIT, LOAD, DONE = "deposit", "load", "done"
# A perturbed replica's grains move by this fraction of their radius: far below any overlap
# (about 1e-3 of the radius under load), yet granular flow amplifies it to a different path.
PERTURBATION = 1e-6


@dataclass
class WorldProgress:
    phase: str = DEPOSIT
    fall_time_s: float = 0.0
    deposition_time_s: float = float("nan")
    deposition_at_rest: bool = False
    initial_height_m: float | None = None  # H0
    next_level: int = 0
    load_start_time_s: float = 0.0
    status: str = "running"
    deposited_as: str | None = None  # the world whose deposit this one loads, if not its own
    deposit: Deposit | None = None  # kept at the end of deposition (deposit_only runs)


@dataclass
class Deposit:
    """A world's grains at the end of its deposition, for other worlds to load."""

    world_name: str
    grains: WorldGrainState  # its clock, grains.time_s, is when deposition ended
    at_rest: bool


@dataclass
class CompactionResult:
    """Curves as numpy columns (one row per world and recorded level) and run facts."""

    curves: dict[str, np.ndarray]
    world_names: list[str]
    info: dict = field(default_factory=dict)
    psd: dict[str, np.ndarray] = field(default_factory=dict)
    generations: dict[str, np.ndarray] = field(default_factory=dict)
    pores: dict[str, np.ndarray] | None = None  # PORE_COLUMNS, when the run extracts pore networks
    deposits: list[Deposit | None] = field(default_factory=list)  # per world, of deposit_only runs
    simulation: Simulation | None = None  # the state as the run left it (None where it ran on a Dask worker)

    def world(self, world: int | str) -> dict[str, np.ndarray]:
        """The curve columns of one world, by index or name; a KeyError names an unknown one."""
        from .results import world_index

        index = world_index(self.world_names, world)
        if index is None:
            raise KeyError(f"no world {world!r} (worlds: {', '.join(self.world_names)})")
        keep = self.curves["world"] == index
        return {k: v[keep] for k, v in self.curves.items()}


class CompactionError(RuntimeError):
    pass


FAILED = "failed: "  # a world's status where it failed (``_fail``), before why
REACHED_TARGET = "reached target"  # a world's status where its stress reached the target


class WorldsFailed(CompactionError):
    """Some worlds failed (their status ``failed: why``), each stopped where it failed while
    the others ran to their end: ``result`` holds every world's rows and facts, and
    ``written`` says whether they were written to a run directory."""

    def __init__(self, message: str, result: CompactionResult, written: bool):
        super().__init__(message)
        self.result, self.written = result, written


def failed_worlds(result: CompactionResult) -> list[str]:
    """Each failed world of a result, as ``world 'name': why``."""
    return [f"world {facts['name']!r}: {facts['status'][len(FAILED):]}" for facts in result.info["worlds"]
            if facts["status"].startswith(FAILED)]


def failure_message(result: CompactionResult, out_dir=None) -> str:
    """Every failed world of a result and why, and that the others ran to their end (their rows
    in ``out_dir``, where given); "" where none failed."""
    failed = failed_worlds(result)
    message = "; ".join(failed)
    if failed and len(failed) < len(result.info["worlds"]):
        message += ". The other worlds ran to their end" + ("" if out_dir is None else f": their rows are in {out_dir}")
    return message


def raise_for_failed(result: CompactionResult, out_dir=None, only_if_all: bool = False) -> None:
    """A WorldsFailed naming every failed world, if any (``only_if_all``: if every world
    failed); ``out_dir``: where the results were written."""
    failed = failed_worlds(result)
    if failed and not (only_if_all and len(failed) < len(result.info["worlds"])):
        raise WorldsFailed(failure_message(result, out_dir), result, written=out_dir is not None)


def _fail(sim: Simulation, w: int, st: WorldProgress, why: str) -> None:
    """End world ``w`` where it failed (status ``failed: why``): it is frozen as it stands, its
    rows so far kept, and the other worlds of the state go on. A world whose state is no longer
    finite keeps it: a frozen row takes part in no contact, and the hash grid maps a position
    that is not a number to a cell."""
    st.status = FAILED + why
    sim.set_platen(w, velocity_m_s=0.0)
    sim.freeze(w)
    st.phase = DONE


def _finite_report(sim, states):
    """The interval's report; a world still going whose state is no longer finite fails there:
    the time step outran its contacts (a scenario's is stable, ``MAX_DT_SAFETY``; one set
    through the API, or fragments stiffer than foreseen, may not)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # said below, with the scenario's terms
        rep = sim.report()
    for w, st in enumerate(states):
        if st.phase != DONE and rep.not_finite[w]:
            _fail(sim, w, st, f"the state is no longer finite at step {int(sim.data.step)} (time step {sim.dt[w]:.3g} s, [run]"
                              f" dt_safety = {sim.dt_safety:g}): the contacts were not resolved; a smaller dt_safety resolves them")
    return rep


LEVEL_DECIMALS = 6  # levels (MPa) within 1e-6 MPa are one level: record_levels rounds to 1e-9, curves.csv keeps 10 digits


def level_key(level_MPa) -> np.ndarray:
    """Nominal levels (MPa) as two tables are matched at: rounded to LEVEL_DECIMALS, so that a
    level read back from curves.csv is the level recorded, and 0.30000000001 is 0.3. Replica
    groups, difference tables and snapshots all match levels through this."""
    return np.round(np.asarray(level_MPa, dtype=float), LEVEL_DECIMALS)


def record_levels(world) -> np.ndarray:
    """Stresses (Pa) to record: the initial stress, multiples of the interval, the target."""
    ld = world.loading
    step = ld.record_every_MPa
    # rounded to 1e-9 MPa, so that 3 x 0.1 is the target 0.3 and not a level of its own beside it
    # multiples of the interval from the first above the initial stress: a fine interval over a
    # short span makes few levels, not the count from zero
    first = int(math.floor(ld.initial_stress_MPa / step + 1e-9)) + 1
    k = np.round(np.arange(first, int(math.floor(ld.target_stress_MPa / step + 1e-9)) + 1) * step, 9)
    levels = np.unique(np.concatenate([[ld.initial_stress_MPa], k[k > ld.initial_stress_MPa], [ld.target_stress_MPa]]))
    return levels * 1e6


def levels_of_rows(world: np.ndarray, stress_MPa: np.ndarray, levels_MPa: list) -> np.ndarray:
    """The nominal level (MPa) of each curves row written before rows named theirs: a world's
    k-th row is its k-th level of ``levels_MPa[world]`` (``record_levels``, in MPa). Where a
    world's levels are unknown (None) or its rows outnumber them, its rows' measured stress
    stands for the level."""
    level = np.asarray(stress_MPa, dtype=float).copy()
    for w, levels in enumerate(levels_MPa):
        rows = np.flatnonzero(world == w)
        if levels is not None and len(rows) <= len(levels):
            level[rows] = levels[: len(rows)]
    return level


def run_compaction(sim: Simulation, scenario: Scenario, progress=None, deposits: dict[int, Deposit] | None = None,
                   deposit_only: bool = False, started_at: float | None = None, on_record=None) -> CompactionResult:
    """Deposit and load every world of ``sim`` (built from ``scenario``) to its target stress.

    ``progress(sim, states)`` is called after every check with the list of WorldProgress.
    ``deposits``: world index -> Deposit made elsewhere, which that world loads instead of
    depositing. ``deposit_only``: stop each world at the end of its deposition and return its
    Deposit in ``result.deposits``. ``started_at`` (``time.perf_counter()``): when the run's wall
    time limit started counting (default: now). ``on_record(compaction)`` is called at the end
    of every check in which a world recorded a level (snapshots are written there).
    """
    result = Compaction(sim, scenario, deposits, deposit_only).run(progress, started_at, on_record)
    raise_for_failed(result)
    return result


def breaker_of(scenario: Scenario) -> Breaker:
    """The scenario's breaker, each world's random draws seeded by the run's seed and the
    world's packing and perturbation seeds: what it draws is the world's own, whatever worlds
    share its state, and worlds alike in those (a design's variants of one packing) draw
    common random numbers."""
    return Breaker([breakage_of(w) for w in scenario.worlds], seed=scenario.run.seed, overlapped=scenario.run.breaker_overlap,
                   world_seeds=[(w.seed, w.loading.perturbation_seed) for w in scenario.worlds])


class Compaction:
    """The protocol's state between checks: the Simulation, each world's progress, the rows
    recorded so far and the breaker. Everything a resumed run needs is here (see
    ``snapshot``); ``run`` steps it to the end."""

    def __init__(self, sim: Simulation, scenario: Scenario, deposits: dict[int, Deposit] | None = None,
                 deposit_only: bool = False):
        model = sim.model
        self.sim, self.scenario, self.deposit_only = sim, scenario, deposit_only
        worlds = scenario.worlds
        n_worlds = model.n_worlds
        rows = model.grain_rows
        # of the grains as built: the solid volume for run.json and snapshots (porosity sums the
        # grains' volumes at each record), the count for broken_percent
        self.solid_volume = np.bincount(rows.world, weights=rows.volume, minlength=n_worlds)
        self.original_counts = np.bincount(rows.world, minlength=n_worlds)
        self.largest_radius = np.zeros(n_worlds)
        np.maximum.at(self.largest_radius, rows.world, rows.bound_radius)
        self.states = [WorldProgress() for _ in worlds]
        self.tables = _Tables(sim, worlds, scenario.run)
        self.breaker = breaker_of(scenario)
        # Where the host's time goes on a GPU: queueing an interval's steps ("launch"; a full
        # launch queue makes it wait too) and waiting for them at the check ("wait"). The breaker's
        # prepare runs between the two, so it overlaps only the steps still queued after "launch".
        self.host_seconds = {"launch": 0.0, "wait": 0.0}
        # worlds loaded on to a raised target from the check at which they had reached their own
        # (snapshot._load_on): their levels that check's stress had passed are recorded there
        self.recheck_levels: list[int] = []

        top = _grain_tops(sim)
        for w, world in enumerate(worlds):
            g_eff = world.deposition.gravity_m_s2 * world.deposition.gravity_scale
            sim.set_gravity(w, (0.0, 0.0, -g_eff))
            sim.set_platen(w, height_m=max(model.containers[w].height_m, top[w]) + 4.0 * self.largest_radius[w], velocity_m_s=0.0)
            self.states[w].fall_time_s = math.sqrt(2.0 * top[w] / g_eff) if g_eff > 0 else 0.0
        for w, deposit in (deposits or {}).items():
            sim.set_world_grain_state(w, deposit.grains)
            self.states[w].deposited_as = deposit.world_name
            _start_loading(sim, w, worlds[w], self.states[w], deposit.grains.time_s, deposit.at_rest, self.largest_radius[w])
        sim.report()

    def run(self, progress=None, started_at: float | None = None, on_record=None) -> CompactionResult:
        """Step every world to the end of its protocol (see ``run_compaction``)."""
        sim, worlds, states, tables = self.sim, self.scenario.worlds, self.states, self.tables
        area = np.array([c.bottom_area_m2 for c in sim.model.containers])
        levels = [record_levels(w) for w in worlds]
        check = self.scenario.run.check_interval
        start = time.perf_counter() if started_at is None else started_at
        wall_limit = self.scenario.run.max_wall_time_s
        stepped = False
        recheck, self.recheck_levels = self.recheck_levels, []
        if recheck:  # at the state of the check they reached their old target, its report the last
            recorded = len(tables.curves)
            for w in recheck:
                _loading_check(sim, w, worlds[w], states[w], sim.last_report, levels[w], area[w], self.original_counts[w], tables)
            if on_record is not None and len(tables.curves) > recorded:
                on_record(self)  # that check's snapshot, with the rows a run straight to the target has there
        while any(s.phase != DONE for s in states):
            if wall_limit > 0 and time.perf_counter() - start > wall_limit:
                if on_record is not None and stepped:
                    on_record(self)  # the state where it stopped, its worlds still going: a resume goes on from here
                _stop_all(sim, states, f"wall time limit of {wall_limit:g} s")
                break
            stepped = True
            queued = time.perf_counter()
            sim.step(check)
            self.host_seconds["launch"] += time.perf_counter() - queued
            self.breaker.prepare(sim)  # overlapped: the last check's cuts, while the device runs the steps just queued
            waiting = time.perf_counter()
            sim.ensure_contact_slots()  # its read waits for the steps
            self.host_seconds["wait"] += time.perf_counter() - waiting
            rep = _finite_report(sim, states)
            if any(s.phase == LOAD for s in states) or self.breaker.pending is not None:  # pending: to place, or drop
                self.breaker.check(sim, worlds=[w for w, s in enumerate(states) if s.phase == LOAD])
            recorded = len(tables.curves)
            for w, (world, st) in enumerate(zip(worlds, states)):
                if st.phase == DEPOSIT:
                    _deposition_check(sim, w, world, st, rep, self.largest_radius[w], self.deposit_only)
                elif st.phase == LOAD:
                    _loading_check(sim, w, world, st, rep, levels[w], area[w], self.original_counts[w], tables)
            if progress is not None:
                progress(sim, states)
            if on_record is not None and len(tables.curves) > recorded:
                on_record(self)
        return self.result()

    def result(self) -> CompactionResult:
        """The curves and facts of the run so far."""
        sim, tables, states, worlds = self.sim, self.tables, self.states, self.scenario.worlds
        breaker = self.breaker
        curves = _columns(tables.curves, CURVE_COLUMNS, ("world", "particle_count", "step"))
        info = {
            "steps": int(sim.data.step),
            "solid_volume_m3": [float(v) for v in self.solid_volume],
            "final_solid_volume_m3": [float(v) for v in np.bincount(sim.model.grain_rows.world, weights=sim.model.grain_rows.volume, minlength=sim.model.n_worlds)],
            "breakage_events": len(breaker.events),
            "breakage_refused": breaker.refused,
            "breaker_wall_time_s": breaker.seconds,
            "breaker_overlapped_s": breaker.prepare_seconds,  # of it, cutting while the device stepped (breaker_overlap)
            "host_launch_s": self.host_seconds["launch"],  # host time queueing the steps (Compaction.host_seconds)
            "host_wait_s": self.host_seconds["wait"],  # host time waiting for them at the checks
            "neighbour_builds": sim.neighbour_builds(),  # of this Simulation (a resumed run counts from its snapshot)
            "narrow_phase_precision": sim.narrow_phase_precision,  # as resolved for the device ([run] narrow_phase_precision)
            "graph_recordings": sim.recordings,  # of this Simulation's run; 0 with [run] graphs off
            "dt_s": [float(x) for x in sim.dt],
            "worlds": [
                {
                    "name": world.name,
                    "status": st.status,
                    "deposition_time_s": st.deposition_time_s,
                    "deposition_at_rest": st.deposition_at_rest,
                    "deposited_as": st.deposited_as,
                    "initial_height_mm": None if st.initial_height_m is None else st.initial_height_m * 1e3,
                    "density_scale": world.loading.density_scale,
                    "partial_density_scaling": _partial_density_scaling(world, sim.model.grain_rows, w),
                    "deposition_gravity_scale": world.deposition.gravity_scale,
                    # the contact law the kernels used last (SI): the scenario's, unless the
                    # state's was changed by hand (Simulation.set_material) on the way
                    "contact_law_at_end": asdict(sim.model.materials[w]),
                }
                for w, (world, st) in enumerate(zip(worlds, states))
            ],
        }
        return CompactionResult(
            curves=curves,
            world_names=[w.name for w in worlds],
            info=info,
            psd=_columns(tables.psd, PSD_COLUMNS, ("world",)),
            generations=_columns(tables.generations, GENERATION_COLUMNS, ("world", "generation", "count")),
            pores=_columns(tables.pores, PORE_COLUMNS, ("world", "pore_count", "throat_count")) if tables.voxel_m > 0 else None,
            deposits=[st.deposit for st in states],
            simulation=sim,
        )


class _Tables:
    """Rows recorded at each level: curves, PSD, generations and (``run.pore_voxel_size_mm``)
    the pore network, per world."""

    def __init__(self, sim: Simulation, worlds, run):
        g = sim.model.grain_rows
        self.curves: list[tuple] = []
        self.psd: list[tuple] = []
        self.generations: list[tuple] = []
        self.pores: list[tuple] = []
        self.voxel_m, self.permeability = run.pore_voxel_size_mm * 1e-3, run.pore_permeability
        # (world, step) and the pore network of the last extraction: the levels one check passes
        # share one state, and an extraction of the paper's cup takes a minute or two
        self._network: tuple[tuple[int, int] | None, object] = (None, None)
        self.cutoff = [w.breakage.min_fragment_diameter_mm * 1e-3 for w in worlds]
        self.sizes, self.initial_potential = [], []
        for w, cutoff in enumerate(self.cutoff):
            d, m = 2.0 * g.equiv_radius[g.world == w], g.mass[g.world == w]
            self.sizes.append(sieve_sizes(d, cutoff, PSD_SIZES))
            self.initial_potential.append(breakage_potential(d, m, cutoff))

    def record(self, sim: Simulation, w: int, values: dict) -> None:
        """One level of world ``w``: ``values`` holds every curve column but relative_breakage."""
        g = sim.model.grain_rows
        in_world = g.world == w
        d, m = 2.0 * g.equiv_radius[in_world], g.mass[in_world]
        values["relative_breakage"] = relative_breakage(self.initial_potential[w], d, m, self.cutoff[w])
        self.curves.append(tuple(values[c] for c in CURVE_COLUMNS))
        stress_MPa = values["stress_MPa"]
        for size, finer in zip(self.sizes[w], percent_finer(d, m, self.sizes[w])):
            self.psd.append((w, stress_MPa, size * 1e3, finer))
        for gen, n in zip(*generation_counts(g.generation[in_world])):
            self.generations.append((w, stress_MPa, int(gen), int(n)))
        if self.voxel_m > 0:
            state = (w, int(sim.data.step))
            if self._network[0] != state:
                try:  # too many voxels for the sample as it stands, or too few for SNOW2 to find its pores
                    self._network = (state, pore_network(simulation_pore_image(sim, w, self.voxel_m), self.permeability))
                except ValueError as exc:
                    raise CompactionError(f"[run] pore_voxel_size_mm: {exc}; or 0 here and 'warpdem pores DIR --voxel-mm V'"
                                          " on the run's snapshots afterwards") from None
            self.pores.append(pore_row(w, stress_MPa, self._network[1]))


def _columns(rows: list[tuple], names, integer) -> dict[str, np.ndarray]:
    """A table's columns from its rows, world by world in scenario order (each world's rows in
    the order recorded), as a sweep's batches joined give them: the worlds record at their own
    steps, interleaved."""
    rows = sorted(rows, key=lambda row: row[names.index("world")])  # stable: each world's order kept
    cols = {name: np.array([r[i] for r in rows]) for i, name in enumerate(names)}
    for name in integer:
        cols[name] = cols[name].astype(int)
    return cols


def _grain_tops(sim: Simulation, world: int | None = None) -> np.ndarray:
    """Height of the highest grain vertex of every world (m), 0 for worlds other than ``world``
    where one is given (another may have failed, its positions no numbers): the platen starts
    just above it (an elongated grain lying flat reaches far less high than its bounding sphere)."""
    rows = sim.model.grain_rows
    taken = np.flatnonzero(rows.world == world) if world is not None else np.arange(len(rows.world))
    pos, rot = sim.positions()[taken], quat_to_matrix(sim.orientations()[taken])
    shape, scale = rows.shape[taken], rows.scale[taken]
    z = np.empty(len(taken))
    for s in np.unique(shape):
        of_shape = shape == s
        vertices = sim.model.shapes[s].vertices
        z[of_shape] = pos[of_shape, 2] + (rot[of_shape, 2, :] @ vertices.T).max(axis=1) * scale[of_shape]
    top = np.zeros(sim.model.n_worlds)
    np.maximum.at(top, rows.world[taken], z)
    return top


def _stop_all(sim: Simulation, states: list[WorldProgress], why: str) -> None:
    """End every unfinished world where it stands; what it recorded so far is kept."""
    stress = sim.last_report.stress_Pa
    for w, st in enumerate(states):
        if st.phase == DONE:
            continue
        where = "while depositing" if st.phase == DEPOSIT else f"at {stress[w] / 1e6:.3g} MPa"
        st.status = f"stopped {where}: {why}"
        sim.set_platen(w, velocity_m_s=0.0)
        sim.freeze(w)
        st.phase = DONE


def _deposition_check(sim, w, world, st: WorldProgress, rep: IntervalReport, largest_radius, deposit_only: bool) -> None:
    dep = world.deposition
    # the grain table of a world still depositing may have grown through another world's breakage
    g = sim.model.grain_rows
    v_rms = math.sqrt(2.0 * rep.kinetic_energy_J[w] / g.mass[g.world == w].sum())
    at_rest = bool(rep.time_s[w] >= st.fall_time_s and v_rms < dep.rest_velocity_m_s)  # a numpy bool is no JSON
    if not (at_rest or rep.time_s[w] >= dep.max_time_s):
        return
    if deposit_only:
        st.deposit = Deposit(world.name, sim.world_grain_state(w), at_rest)
        st.deposition_at_rest, st.deposition_time_s = at_rest, float(rep.time_s[w])
        st.status, st.phase = "deposited", DONE
        sim.freeze(w)
        return
    _start_loading(sim, w, world, st, float(rep.time_s[w]), at_rest, largest_radius)


def _start_loading(sim, w, world, st: WorldProgress, time_s: float, at_rest: bool, largest_radius) -> None:
    """End of deposition: physical gravity, and the platen just above the highest grain moving
    down at the loading velocity; the grains displaced by PERTURBATION of their radius when the
    world asks (``[loading] perturbation_seed``)."""
    if world.loading.perturbation_seed:
        rows = sim.model.grain_rows
        radius = rows.bound_radius[rows.world == w]
        direction = np.random.default_rng(world.loading.perturbation_seed).normal(size=(len(radius), 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        sim.displace(w, PERTURBATION * radius[:, None] * direction)
    st.deposition_at_rest = at_rest
    st.deposition_time_s = time_s
    sim.set_gravity(w, (0.0, 0.0, -world.deposition.gravity_m_s2))
    top = _grain_tops(sim, w)[w]
    sim.set_platen(w, height_m=top + 0.1 * largest_radius, velocity_m_s=-world.loading.platen_velocity_m_s)
    st.load_start_time_s = time_s
    st.phase = LOAD


def deposition_key(world) -> tuple | None:
    """What a world's deposition depends on, or None when it deposits itself (``share = none``).

    ``[deposition] share`` says which worlds may share a deposition:

    - ``none``: every world deposits itself;
    - ``identical``: worlds that would deposit exactly alike (same packing seed, container,
      grains, deposition and contact sections, density scale and partial density scaling;
      breakage acts only in loading): the same result for less work;
    - ``packing``: as ``identical``, but a variant made by ``derive_world`` deposits with the
      contact law of the world it was derived from (``WorldConfig.deposition_contact``), and its
      own contact and breakage properties act from the start of loading. This is PFC's practice
      of preparing one specimen and assigning the test's properties to it; it gives the
      variants of one sample common random numbers (see ``diagnose``).
    """
    mode = world.deposition.share
    if mode == "none":
        return None

    def section(ns):
        return tuple(sorted((k, v) for k, v in vars(ns).items() if k != "share"))

    return (mode, world.seed, section(world.container), section(world.grains), section(world.deposition),
            world.loading.density_scale, world.loading.partial_density_scaling_time_step_s, section(world.deposition_contact))


def _partial_density_scaling(world: WorldConfig, g: GrainRows, w: int) -> dict:
    """What a world's partial density scaling ([loading] partial_density_scaling_time_step_s)
    did to its grains as they are now: how many it scaled (mass, moments or both), the largest
    factors, the inertial mass it added, in % of the world's mass, and the inertial moments it
    added, in % of the sum of the world's principal moments."""
    in_world = g.world == w
    mass_scale, moment_scale, mass = g.mass_scale[in_world], g.moment_scale[in_world], g.mass[in_world]
    moments = g.inertia[in_world].sum(axis=1)

    def added_percent(scale, amount):
        return float(100.0 * np.sum((scale - 1.0) * amount) / max(amount.sum(), 1e-300))

    return {
        "time_step_s": world.loading.partial_density_scaling_time_step_s,
        "grains_scaled": int(np.sum((mass_scale > 1.0) | (moment_scale > 1.0))),
        "largest_mass_scale": float(mass_scale.max(initial=1.0)),
        "largest_moment_scale": float(moment_scale.max(initial=1.0)),
        "inertial_mass_added_percent": added_percent(mass_scale, mass),
        "inertial_moments_added_percent": added_percent(moment_scale, moments),
    }


def deposition_groups(worlds) -> list[list[int]]:
    """Indices of the worlds that share a deposition (equal ``deposition_key``), in groups; the
    first of a group deposits."""
    groups: dict[tuple, list[int]] = {}
    for w, world in enumerate(worlds):
        key = deposition_key(world)
        groups.setdefault(("none", w) if key is None else key, []).append(w)
    return list(groups.values())


@dataclass
class DepositCache:
    """Deposits kept across runs, by device and ``deposition_key``: diagnose and calibrate load
    one packing in many runs, and deposit it once. Plain data, so it travels to Dask workers."""

    made: dict[tuple, Deposit] = field(default_factory=dict)

    def get(self, device: str, world) -> Deposit | None:
        key = deposition_key(world)
        return None if key is None else self.made.get((device, key))

    def put(self, device: str, world, deposit: Deposit) -> None:
        key = deposition_key(world)
        if key is not None:
            self.made[(device, key)] = deposit

    def update(self, other: DepositCache) -> None:
        self.made.update(other.made)


def _overlap_causes(world) -> str:
    """What lets grains pass into each other or through the platen, for a message."""
    return (f"the contacts are too soft or too fast for this stress: a stiffer [contact] particle_modulus_GPa"
            f" (now {world.contact.particle_modulus_GPa:g}), a slower [loading] platen_velocity_m_s (now"
            f" {world.loading.platen_velocity_m_s:g}) or a smaller [run] dt_safety keeps them resolved")


def _loading_check(sim, w, world, st, rep, levels, area, original_count, tables: _Tables) -> None:
    stress = rep.stress_Pa[w]
    height = rep.platen_height_m[w]
    if height <= 0.0:
        hint = f"; {_overlap_causes(world)}"
        if world.loading.partial_density_scaling_time_step_s > 0.0:
            scaling = _partial_density_scaling(world, sim.model.grain_rows, w)
            hint = (f"; the grains let it through with partial density scaling to {scaling['time_step_s']:g} s, which added"
                    f" {scaling['inertial_mass_added_percent']:.1f} % inertial mass and"
                    f" {scaling['inertial_moments_added_percent']:.1f} % inertial moments to {scaling['grains_scaled']} grains:"
                    " a shorter [loading] partial_density_scaling_time_step_s keeps the contacts resolved")
        _fail(sim, w, st, f"the platen reached the bottom plate{hint}")
        return
    while st.next_level < len(levels) and stress >= levels[st.next_level]:
        if st.initial_height_m is None:
            st.initial_height_m = height
        h0 = st.initial_height_m
        g = sim.model.grain_rows
        in_world = g.world == w
        porosity = (1.0 - g.volume[in_world].sum() / (area * height)) * 100.0
        if not porosity > 0.0:
            _fail(sim, w, st, f"porosity {porosity:.1f} % at {stress / 1e6:.3g} MPa: the grains overlap by more than the pore"
                              f" space, which rigid grains cannot; {_overlap_causes(world)}")
            return
        broken_originals = len(np.unique(g.original[in_world & (g.generation > 0)]))
        tables.record(
            sim,
            w,
            {
                "world": w,
                "level_MPa": levels[st.next_level] / 1e6,
                "stress_MPa": stress / 1e6,
                "axial_strain": (h0 - height) / h0,
                "porosity_percent": porosity,
                "void_ratio": porosity / (100.0 - porosity),
                "particle_count": int(in_world.sum()),
                "broken_percent": 100.0 * broken_originals / original_count,
                "platen_stress_MPa": rep.platen_stress_Pa[w] / 1e6,
                "bottom_stress_MPa": rep.bottom_stress_Pa[w] / 1e6,
                "platen_height_mm": height * 1e3,
                "platen_displacement_mm": (h0 - height) * 1e3,
                "time_s": float(rep.time_s[w]),
                "step": int(sim.data.step),
            },
        )
        st.next_level += 1
    if st.next_level >= len(levels):
        st.status = REACHED_TARGET
    elif rep.time_s[w] - st.load_start_time_s > world.loading.max_time_s:
        st.status = f"stopped at {stress / 1e6:.3g} MPa: loading time limit"
    else:
        return
    sim.set_platen(w, velocity_m_s=0.0)
    sim.freeze(w)
    st.phase = DONE
