"""The stepping loop: one small host function per kernel, and the per-world controls.

A step is: neighbour-list check (a new list, from a hash grid or from every pair of rows, when
a grain has moved past half the skin) -> contact forces (candidates, narrow phase, contact law,
walls, gravity) -> integration -> end of step (wall reactions, platen, clocks). Each world has its own time step
(its own grains set it), so batching worlds does not change any world's trajectory.
"""
from __future__ import annotations

import dataclasses
import warnings
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import warp as wp

from warpdem.kernels import bodies, forces, integrate, neighbours, platen
from warpdem.kernels.narrow_phase import ContactPart
from warpdem.kernels.tables import GrainTable, Material, PlatenTable, ShapeTable, WallTable, WorldTable

from .scenario import MAX_DT_SAFETY, SCHEMA
from .scene import BOTTOM_WALL, FLOAT32_COPIES, PLATEN_WALL
from .scene import grain_rows, grain_table, shape_rows, shape_table, update_shape_table
from .types import (GRAIN_ROW_FIELDS, Data, GrainRows, MaterialParams, Model, ShapeRows, check_inside, checked_quats, checked_rows, grown, inertial_moments,
                    moment_factors, widened, world_angular_momentum)


@dataclass
class WorldGrainState:
    """Everything that carries one world's grains from step to step, detached from its
    Simulation: per-grain arrays in the world's grain order, contact partners as indices within
    the world (-1: none), and the world's clock. ``Simulation.set_world_grain_state`` puts it
    into a world of another Simulation with the same grains, which then steps on bitwise as
    this one would have where their factors on the moments agree (``moment_factor``)."""

    shape: np.ndarray
    scale_m: np.ndarray
    arrays: dict[str, np.ndarray]  # pos, quat, vel, omega, angular_momentum, wall_shear, wall_roll
    partner: np.ndarray  # [grain, slot] partner index within the world
    shear: np.ndarray
    roll: np.ndarray
    count: np.ndarray
    time_s: float
    # each grain's factor on its moments (types.moment_factors) that its angular momentum goes
    # with: a world whose factors differ (another contact law under partial density scaling)
    # scales it, so that the grains keep their angular velocities
    moment_factor: np.ndarray


GRAIN_STATE_ARRAYS = ("pos", "quat", "vel", "omega", "angular_momentum", "wall_shear", "wall_roll")


@dataclass
class IntervalReport:
    """Per-world means over the steps since the last report (SI), and the state at its end."""

    platen_stress_Pa: np.ndarray
    bottom_stress_Pa: np.ndarray
    kinetic_energy_J: np.ndarray  # at the last step
    platen_height_m: np.ndarray
    time_s: np.ndarray
    steps: int

    @property
    def stress_Pa(self) -> np.ndarray:
        """Vertical stress: mean of the platen and bottom-plate reactions over the bottom area."""
        return 0.5 * (self.platen_stress_Pa + self.bottom_stress_Pa)

    @property
    def not_finite(self) -> np.ndarray:
        """Per world: its state is no longer finite (a time step too large for its contacts)."""
        return ~np.isfinite(self.kinetic_energy_J) | ~np.isfinite(self.platen_height_m)


def stable_time_step(model: Model, safety: float, grain_steps: np.ndarray | None = None) -> np.ndarray:
    """Per-world time step (s): safety * min over its grains of their ``grain_time_steps``
    (given, or computed for every grain); 0 for a world without grains, whose clock and platen
    then stand until it has some (an infinite step would make its platen NaN for good)."""
    g = model.grain_rows
    per_grain = safety * (grain_time_steps(model) if grain_steps is None else grain_steps)
    dt = np.full(model.n_worlds, np.inf)
    np.minimum.at(dt, g.world, per_grain)
    dt[np.isinf(dt)] = 0.0
    return dt


def translation_and_rotation_steps(model: Model, rows=slice(None)) -> tuple[np.ndarray, np.ndarray]:
    """Each grain's (of ``rows``) stable steps before the safety factor and before its partial
    density scaling (s): sqrt(m / k) for its translation and, the least about its principal
    axes, sqrt(I / (k r^2)) for its rotation, with r the largest lever arm about that axis; k is
    the stiffest contact the grain can have (a wall, or an equal grain); density-scaled masses."""
    g = model.grain_rows
    world = g.world[rows]
    modulus_pp = np.array([m.pp_modulus_Pa for m in model.materials])[world]
    modulus_pw = np.array([m.pw_modulus_Pa for m in model.materials])[world]
    scale = np.array([m.density_scale for m in model.materials])[world]
    k = np.pi * g.equiv_radius[rows] * np.maximum(modulus_pw, 0.5 * modulus_pp)
    t_trans = np.sqrt(g.mass[rows] * scale / k)
    arms = model.shape_rows.lever_arms[g.shape[rows]] * g.scale[rows, None]
    t_rot = np.sqrt((g.inertia[rows] * scale[:, None] / (k[:, None] * arms**2)).min(axis=1))
    return t_trans, t_rot


def grain_time_steps(model: Model, rows=slice(None)) -> np.ndarray:
    """Each grain's (of ``rows``) stable time step before the safety factor (s): the smaller of
    its translation's and its rotation's (``translation_and_rotation_steps``), each with its
    partial density scaling (a step goes as the square root of its factor)."""
    t_trans, t_rot = translation_and_rotation_steps(model, rows)
    g = model.grain_rows
    return np.minimum(t_trans * np.sqrt(g.mass_scale[rows]), t_rot * np.sqrt(g.moment_scale[rows]))


def partial_density_scales(model: Model, safety: float, rows=slice(None)) -> tuple[np.ndarray, np.ndarray]:
    """The factors (>= 1) on the inertial mass and on the inertial moments of each grain of
    ``rows`` under its world's partial density scaling: each the least for which ``safety``
    times that motion's stable step (``translation_and_rotation_steps``) reaches the world's
    ``partial_density_scaling_time_step_s``; 1 where that is 0 (off) or the motion is slow
    enough already. As 3DEC's partial density scaling ("block mechanical mass-scale"), with the
    two factors apart: in a compaction the time step is otherwise held by its few smallest,
    most slender fragments turning about their short axes (the CI cup: 0.65 us before the first
    cut, 0.094 us at 20 MPa), while their translation's step, 1.7 to 3.2 times longer (the
    paper's cup at 40 MPa), mostly needs no factor."""
    g = model.grain_rows
    target = np.array([m.partial_density_scaling_time_step_s for m in model.materials])[g.world[rows]]
    t_trans, t_rot = translation_and_rotation_steps(model, rows)

    def factor(step):
        return np.where(target > 0.0, np.maximum(1.0, (target / (safety * step)) ** 2), 1.0)

    return factor(t_trans), factor(t_rot)


# The classes of the Warp structs of arrays in a Model (``wp.struct`` keeps the class as ``.cls``).
DEVICE_TABLES = tuple(t.cls for t in (ShapeTable, GrainTable, WorldTable, WallTable, PlatenTable))


# The neighbour list's skin, as a fraction of the largest bounding radius (the scenario's
# [run] neighbour_skin). A wider skin lists more pairs; a thinner one rebuilds more often. In a
# quasi-static compaction a grain moves nanometres a step, so the list outlives thousands of
# steps; breakage rebuilds it anyway.
NEIGHBOUR_SKIN = SCHEMA["run"]["neighbour_skin"].default

# A check widens the contact table when a row is fuller than this, before it overflows. In the
# tiny cup with fragments, runs that differed only in their candidate counts stayed bit-identical
# until one of them overflowed, which dropped candidates for up to a check interval.
SLOT_FILL_LIMIT = 0.75

# A pair's points are taken in this many ranges on CUDA, so that 1, 2, 4 or 8 threads can share
# the pair with the same bits (forces.pair_contact_parts): a world's run must not depend on the
# other worlds' grains, which set the thread count. The CPU takes them in one range, one loop over
# the points, and runs as before the split.
CUDA_POINT_RANGES = 8

# On a GPU, the threads per listed pair: as many (a divisor of the point ranges) as keep about
# PAIR_THREADS threads busy, counting CANDIDATES_PER_GRAIN candidate pairs a grain (the coarse sand
# at 40 MPa has 8). One thread a pair is latency-bound below about 1e5 grains: its loops over
# points and planes are serial.
PAIR_THREADS = 2**18
CANDIDATES_PER_GRAIN = 8


def default_point_ranges(device: str) -> int:
    return 1 if wp.get_device(device).is_cpu else CUDA_POINT_RANGES


def automatic_pair_parts(device: str, n_grains: int, point_ranges: int) -> int:
    """Threads per pair for ``n_grains`` grains on ``device``: 1 on the CPU (one thread runs them all)."""
    if wp.get_device(device).is_cpu:
        return 1
    wanted = PAIR_THREADS / max(CANDIDATES_PER_GRAIN * n_grains, 1)
    return max(parts for parts in range(1, point_ranges + 1) if point_ranges % parts == 0 and parts <= max(wanted, 1.0))


def _checked_pair_parts(parts: int | None, point_ranges: int) -> int | None:
    if parts is not None and (parts < 1 or point_ranges % parts):
        raise ValueError(f"pair_parts must divide the {point_ranges} point ranges, or be None (automatic); got {parts}")
    return parts


# On CUDA, while no world has more than this many rows, the neighbour list is rebuilt by testing
# each row against every row of its world (neighbours.build_neighbours_all_pairs), with no hash
# grid: the grid would be built at every step, since its build cannot sit in a conditional graph
# node, for a rebuild every few tens of steps. Past it, and on the CPU (where the grid is built
# only for a rebuild), the grid.
ALL_PAIRS_ROWS = 8192
ALL_PAIRS_TILE = 128  # rows each thread of the all-pairs search tests
NEIGHBOUR_SEARCHES = ("grid", "all_pairs")


def automatic_neighbour_search(device: str, largest_world_rows: int) -> str:
    return "all_pairs" if wp.get_device(device).is_cuda and largest_world_rows <= ALL_PAIRS_ROWS else "grid"


def world_row_order(world: np.ndarray, n_worlds: int) -> tuple[np.ndarray, np.ndarray]:
    """The rows of ``world`` (each row's world index) world by world, each world's ascending,
    and each world's (first, end) in that order: what the all-pairs search walks."""
    rows = np.argsort(world, kind="stable").astype(np.int32)
    ends = np.cumsum(np.bincount(world, minlength=n_worlds))
    return rows, np.stack([np.concatenate([[0], ends[:-1]]), ends], axis=1).astype(np.int32)


# On CUDA the points are tested against the planes in float32 unless told otherwise: on an H200
# the paper's cup ran to 40 MPa in 84.4 s against 100.3 s in float64, and 12 realisations a side
# of the CI cup gave curves within 0.25 points of porosity (benchmarks/RESULTS.md, "The narrow
# phase in float32"). The CPU keeps float64, where both cost the same.
def automatic_narrow_phase_precision(device: str) -> str:
    return "float32" if wp.get_device(device).is_cuda else "float64"


def _checked_precision(precision: str | None) -> str | None:
    if precision is not None and precision not in forces.NARROW_PHASE_ARRAYS:
        raise ValueError(f"narrow_phase_precision must be one of {', '.join(forces.NARROW_PHASE_ARRAYS)} or None (automatic), not {precision!r}")
    return precision


def _checked_neighbour_search(search: str | None) -> str | None:
    if search is not None and search not in NEIGHBOUR_SEARCHES:
        raise ValueError(f"neighbour_search must be one of {', '.join(NEIGHBOUR_SEARCHES)} or None (automatic), not {search!r}")
    return search


# Steps recorded in one graph. A check interval (100 steps) replays it several times: recording
# costs about 10 us a launch on the host, with the GPU idle after a check that changed arrays
# (the paper's cup under cProfile: 16 ms a recording of 100 steps, after 1,036 of its 2,480
# checks), and a graph launch a few microseconds. Even, so that a graph starts on either
# contact table.
GRAPH_STEPS = 10


class Simulation:
    """Steps a Model/Data pair; per-world controls for gravity, platen and freezing."""

    def __init__(self, model: Model, data: Data, dt_safety: float = 0.2, graphs: bool = False,
                 neighbour_skin: float = NEIGHBOUR_SKIN, pair_parts: int | None = None, point_ranges: int | None = None,
                 narrow_phase_precision: str | None = None, neighbour_search: str | None = None):
        if not (np.isfinite(dt_safety) and dt_safety > 0.0):
            raise ValueError(f"Simulation: dt_safety must be finite and > 0, got {dt_safety!r}")
        if dt_safety > MAX_DT_SAFETY:  # a warning: a snapshot of before the bound still resumes
            warnings.warn(f"Simulation: dt_safety {dt_safety:g} is above {MAX_DT_SAFETY:g}, where a dense packing's contacts"
                          " stop being resolved (scenario.MAX_DT_SAFETY)", RuntimeWarning, stacklevel=2)
        self.model = model
        self.data = data
        self.dt_safety = dt_safety
        self.graphs = graphs
        self.neighbour_skin = neighbour_skin  # fraction of the largest bounding radius; 0 rebuilds at every move
        self.point_ranges = point_ranges or default_point_ranges(model.device)  # of a pair's points; sets the arithmetic
        self.fixed_pair_parts = _checked_pair_parts(pair_parts, self.point_ranges)  # threads per pair; None: automatic
        # The precision of the points' tests against the planes (float32: rounded to about 1e-7 of
        # a grain's size, for half the registers on a GPU); the state and contact law stay float64.
        self.narrow_phase_precision = _checked_precision(narrow_phase_precision) or automatic_narrow_phase_precision(model.device)
        # The hash grid is built only for a rebuild of the neighbour list on the CPU, where a
        # build costs a fifth of a small system's step (tiny cup with breakage: 42.8 -> 33.9 s).
        # On CUDA, where the rows are too many for the all-pairs search, it is built every step:
        # a recorded graph with the build in a conditional node (wp.capture_if) failed to
        # instantiate on an H100 and an H200 ("invalid argument").
        self._grid_when_flagged = wp.get_device(model.device).is_cpu
        self.fixed_neighbour_search = _checked_neighbour_search(neighbour_search)  # None: automatic, set with the views
        self.all_pairs_tile = ALL_PAIRS_TILE
        # the all-pairs search's rows world by world (world_row_order) and the rows of one world
        # its windows cover, set with the views
        self._world_rows = self._world_row_span = None
        self._all_pairs_reach = 0
        self._graphs: dict[tuple[int, int], object] = {}  # (steps, parity of the first) -> recording
        self.recordings = 0  # graphs recorded so far (a diagnostic: each costs a step's launches on the host)
        self._launches: dict[int, list] = {}  # parity of the step -> its recorded kernel launches
        self._deferred_changes: int | None = None  # inside grain_changes(): grain-table changes not yet applied
        self._pending_puts: list[tuple] = []  # (rows, state, replaced) of bodies not yet written to the device (_put)
        # each grain's stable step, kept for the rows of GrainRows _grain_steps_of (held, so that a
        # new table is never taken for it) and updated for the rows put since; at 27,000 grains
        # computing them all took 2.4 ms of each check with cuts on the CPU
        self._set_mass_scales(np.arange(model.n_grains))
        self._grain_steps_of = model.grain_rows
        self._grain_steps = grain_time_steps(model)
        self.dt = stable_time_step(model, dt_safety, self._grain_steps)
        self._frozen = np.zeros(model.n_worlds, dtype=bool)
        self._upload_dt()
        self._gravity = model.world_table.gravity.numpy()
        self._report = wp.zeros((model.n_worlds, platen.REPORT_COLUMNS), dtype=wp.float64, device=model.device)  # take_report's
        self._refresh_views()
        self.last_report: IntervalReport | None = None

    # ---- stepping -------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """``n`` steps. With ``graphs`` on, runs of GRAPH_STEPS steps (and the rest of ``n``) are
        recorded once as graphs (Warp's ScopedCapture, on the CPU as on CUDA) and replayed: one
        launch instead of a dozen per step. A recording holds the arrays as they are, so every
        replacement of an array (more rows or contact slots, a larger shape table, a new
        material) drops the recordings. Breakage within the rows' capacity keeps them: the kernels
        run over every row, and the grain and shape tables are updated in place."""
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 0:
            raise ValueError(f"Simulation.step: n must be a whole number of steps >= 0, got {n!r}")
        m, d = self.model, self.data
        with wp.ScopedDevice(m.device):
            if self.graphs and n > 1:
                chunks = [GRAPH_STEPS] * (n // GRAPH_STEPS) + ([n % GRAPH_STEPS] if n % GRAPH_STEPS else [])
                for steps in chunks:
                    wp.capture_launch(self._recording(steps))
                    d.step += steps
            else:
                self._launch_steps(d.step, n)
                d.step += n

    def _recording(self, steps: int):
        """The graph of ``steps`` steps from the current step's parity, recorded if not kept."""
        m, d = self.model, self.data
        key = (steps, d.step % 2)
        if key not in self._graphs:
            if self.neighbour_search == "grid":
                d.grid.reserve(m.capacity, with_groups=True)  # no allocation while recording
            with wp.ScopedCapture() as capture:
                self._launch_steps(d.step, steps)
            self._graphs[key] = capture.graph
            self.recordings += 1
        return self._graphs[key]

    def _launch_steps(self, first_step: int, n: int) -> None:
        d = self.data
        for k in range(first_step, first_step + n):
            # the step before flagged a rebuild where a grain moved past half the skin
            if self.neighbour_search == "grid":
                if self._grid_when_flagged:
                    wp.capture_if(d.neighbour_rebuild, self._build_grid)
                else:
                    self._build_grid()
            for launch in self._step_launches(k % 2):
                launch.launch()

    def _build_grid(self) -> None:
        self.data.grid.build(self._grid_points, self._cell, groups=self._grid_groups)

    def _step_launches(self, parity: int) -> list:
        """The kernel launches of a step that reads contact table ``parity``, packed once
        (``wp.launch(record_cmd=True)``) and kept until an array changes. Packing the tables'
        struct arguments costs about 0.15 ms a launch in Python (H200 host, profiled): a check
        that recorded its graph again after each cut spent a fifth of a run doing it."""
        launches = self._launches.get(parity)
        if launches is None:
            m, d = self.model, self.data
            read, write = d.contacts[parity], d.contacts[1 - parity]
            tiles = -(-self._all_pairs_reach // self.all_pairs_tile)
            world_rows = (self._world_rows, self._world_row_span)
            neighbour_list = _neighbour_launches(m, d, self.neighbour_skin_m, self.neighbour_search, world_rows, tiles, self.all_pairs_tile)
            launches = [*neighbour_list,
                        *_contact_force_launches(m, d, read, write, self.point_ranges, self.pair_parts, self.narrow_phase_precision),
                        _integrate_launch(m, d, read, write, self.neighbour_skin_m), _end_step_launch(m, d)]
            self._launches[parity] = launches
        return launches

    def report(self) -> IntervalReport:
        """Means since the last report; resets the sums."""
        d, m = self.data, self.model
        wp.launch(platen.take_report, dim=m.n_worlds, inputs=[m.platen_table, m.wall_table, d.kinetic_last, d.time],
                  outputs=[d.platen_force_sum, d.bottom_force_sum, d.sample_count, self._report], device=m.device)
        platen_sum, bottom_sum, summed, kinetic, height, time_s = self._report.numpy().T
        samples = np.maximum(summed, 1.0)
        area = np.array([c.bottom_area_m2 for c in m.containers])
        rep = IntervalReport(
            platen_stress_Pa=platen_sum / samples / area,
            bottom_stress_Pa=bottom_sum / samples / area,
            kinetic_energy_J=kinetic.copy(),
            platen_height_m=height.copy(),
            time_s=time_s.copy(),
            steps=int(summed.max()),
        )
        self.last_report = rep
        broken = rep.not_finite
        if broken.any():
            warnings.warn(f"Simulation.report: world(s) {', '.join(map(str, np.flatnonzero(broken)))} no longer finite at step"
                          f" {int(d.step)}: the time step was too large for the contacts (time steps"
                          f" {', '.join(f'{dt:.3g}' for dt in self.dt[broken])} s)",
                          RuntimeWarning, stacklevel=2)
        return rep

    # ---- controls -------------------------------------------------------------------------
    def _world(self, world, label: str) -> int:
        """``world`` as an index of this state's worlds, or a ValueError naming ``label``."""
        if not isinstance(world, (int, np.integer)) or isinstance(world, bool) or not 0 <= world < self.model.n_worlds:
            raise ValueError(f"Simulation.{label}: no world {world!r} (worlds 0 to {self.model.n_worlds - 1})")
        return int(world)

    def set_gravity(self, world: int, gravity_m_s2) -> None:
        """A world's gravity (m/s^2, a vector: (0, 0, -9.81) points down)."""
        world = self._world(world, "set_gravity")
        gravity = np.asarray(gravity_m_s2, dtype=np.float64)
        if gravity.shape != (3,) or not np.all(np.isfinite(gravity)):
            raise ValueError(f"Simulation.set_gravity: gravity_m_s2 must be 3 finite values, got {gravity_m_s2!r}")
        self._gravity[world] = gravity
        self.model.world_table.gravity.assign(self._gravity)

    def platen_height(self) -> np.ndarray:
        return self.model.wall_table.point.numpy()[:, PLATEN_WALL, 2].copy()

    def set_platen(self, world: int, height_m: float | None = None, velocity_m_s: float | None = None) -> None:
        """Place the platen (height above the bottom plate, m) and/or set its vertical velocity
        (m/s, negative: down, compressing)."""
        world = self._world(world, "set_platen")
        for name, value in (("height_m", height_m), ("velocity_m_s", velocity_m_s)):
            if value is not None and not np.isfinite(value):
                raise ValueError(f"Simulation.set_platen: {name} must be finite, got {value!r}")
        if height_m is not None and not height_m > 0.0:
            raise ValueError(f"Simulation.set_platen: height_m must be > 0 (above the bottom plate), got {height_m!r}")
        walls = self.model.wall_table
        if height_m is not None:
            point = walls.point.numpy()
            point[world, PLATEN_WALL, 2] = height_m
            walls.point.assign(point)
        if velocity_m_s is not None:
            vel = walls.velocity.numpy()
            vel[world, PLATEN_WALL] = (0.0, 0.0, velocity_m_s)
            walls.velocity.assign(vel)

    def set_servo(self, world: int, target_stress_Pa: float | None, max_speed_m_s: float = 0.05) -> None:
        """Hold the platen stress at a target (None switches the servo off and stops the platen).

        The gain moves the platen by half the speed that would remove the stress error in one
        step. A platen speed v changes the force of each grain under it by (kn dt + cn) v within
        the step, spring and dashpot: estimated from the median grain's wall stiffness and
        inertial mass. (The spring alone gives the dashpot's share, beta / dt_safety, 2.5 at
        the defaults, as loop gain: the platen's speed then flips sign every step.)
        """
        world = self._world(world, "set_servo")
        if target_stress_Pa is not None and not (np.isfinite(target_stress_Pa) and target_stress_Pa > 0 and max_speed_m_s > 0):
            raise ValueError(f"Simulation.set_servo: target_stress_Pa and max_speed_m_s must be finite and > 0, got"
                             f" {target_stress_Pa!r} and {max_speed_m_s!r}")
        p = self.model.platen_table
        on, target, gain, vmax = (a.numpy() for a in (p.servo_on, p.servo_target, p.servo_gain, p.servo_max_speed))
        if target_stress_Pa is None:
            on[world] = 0
            self.set_platen(world, velocity_m_s=0.0)
        else:
            g = self.model.grain_rows
            in_world = g.world == world
            if not in_world.any():
                raise ValueError(f"world {world} has no grains: its platen has nothing to hold a stress on")
            top = self.data.pos.numpy()[: self.model.n_grains, 2][in_world] + g.bound_radius[in_world]
            touching = max(int(np.sum(top >= self.platen_height()[world] - g.bound_radius[in_world].max())), 1)
            material = self.model.materials[world]
            kn = np.pi * np.median(g.equiv_radius[in_world]) * material.pw_modulus_Pa
            inertial_mass = np.median(g.mass[in_world] * g.mass_scale[in_world]) * material.density_scale
            cn = 2.0 * material.damping_ratio * np.sqrt(inertial_mass * kn)  # as forces.shear_stiffness_and_dashpots
            on[world], target[world], vmax[world] = 1, target_stress_Pa, max_speed_m_s
            gain[world] = 0.5 * self.model.containers[world].bottom_area_m2 / (touching * (kn * self.dt[world] + cn))
        for arr, values in zip((p.servo_on, p.servo_target, p.servo_gain, p.servo_max_speed), (on, target, gain, vmax)):
            arr.assign(values)

    def set_material(self, world: int, material: MaterialParams) -> None:
        """Change a world's contact law between steps (the time step is recomputed). The grains
        keep their velocities and angular velocities, whatever the density scales."""
        from .scene import material_struct

        world = self._world(world, "set_material")
        density_ratio = material.density_scale / self.model.materials[world].density_scale
        self.model.materials[world] = material
        self.model.world_table.material = wp.array(
            [material_struct(m) for m in self.model.materials], dtype=Material, device=self.model.device
        )
        self._set_mass_scales(np.flatnonzero(self.model.grain_rows.world == world), density_ratio)
        self._grain_steps = grain_time_steps(self.model)
        self.dt = stable_time_step(self.model, self.dt_safety, self._grain_steps)
        self._upload_dt()
        self._refresh_views()

    def _set_mass_scales(self, rows: np.ndarray, density_ratio: float = 1.0) -> None:
        """The partial density scales of grains already on the device (``rows``), from their
        worlds' materials as they are now; ``density_ratio``: their world's density scale over
        the one their state was made with. Where a grain's factor on its moments changes, its
        angular momentum is scaled with them, so that it keeps its angular velocity."""
        m, d = self.model, self.data
        g = m.grain_rows
        mass_scales, moment_scales = partial_density_scales(m, self.dt_safety, rows)
        turn = density_ratio * (moment_scales / g.moment_scale[rows])  # exactly 1 where nothing changes
        if np.any(turn != 1.0):
            momentum = d.angular_momentum.numpy()
            momentum[rows] *= turn[:, None]
            d.angular_momentum.assign(momentum)
        changed = (mass_scales != g.mass_scale[rows]) | (moment_scales != g.moment_scale[rows])
        if not changed.any():
            return
        rows, mass_scales, moment_scales = rows[changed], mass_scales[changed], moment_scales[changed]
        for name, scales in (("mass_scale", mass_scales), ("moment_scale", moment_scales)):
            getattr(g, name)[rows] = scales
            column = getattr(m.grain_table, name).numpy()
            column[rows] = scales
            getattr(m.grain_table, name).assign(column)

    def set_time_step(self, world: int, dt_s: float) -> None:
        """Impose a world's time step (s), e.g. for a free-flight test; breakage and material
        changes recompute it from the stability criterion (``freeze`` stops a world's clock).
        Contacts are stable up to about ``stable_time_step(model, 0.4)``; beyond it a packing
        gains energy unseen until its state is no longer finite (``report`` warns then)."""
        world = self._world(world, "set_time_step")
        if not (np.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"Simulation.set_time_step: dt_s must be finite and > 0, got {dt_s!r}")
        self.dt[world] = dt_s
        self._upload_dt()

    def freeze(self, world: int, frozen: bool = True) -> None:
        """Stop a world's clock (time step 0): its grains and platen stay exactly where they are,
        and its contacts and sums are kept, not computed again (``kernels/forces.py``), so that a
        finished world costs the steps of the others little. ``frozen=False`` starts it again,
        bitwise as if it had not waited."""
        self._frozen[self._world(world, "freeze")] = frozen
        self._upload_dt()

    def _upload_dt(self) -> None:
        """The worlds' time steps to the device, 0 where frozen. A frozen world's rows keep their
        contacts in both contact tables (``neighbours.prepare_next_step``): where one starts
        again, the table the next step writes has its rows cleared, for the candidates to claim."""
        m = self.model
        dt = np.where(self._frozen, 0.0, self.dt)
        starting = np.flatnonzero((m.world_table.dt.numpy() == 0.0) & (dt != 0.0))
        if len(starting):
            _assign_rows(self.data.contacts[1 - self.data.step % 2].count, np.flatnonzero(np.isin(m.grain_rows.world, starting)), 0)
        m.world_table.dt.assign(dt)

    # ---- adding grains (breakage appends fragments) ----------------------------------------
    def add_shapes(self, shapes, rows_of_shapes: ShapeRows | None = None, new_table: bool = True) -> list[int] | None:
        """Register new shapes on the device; returns their indices. ``rows_of_shapes``: their
        ``shape_rows``, if made already (the breaker makes them while the device steps).
        ``new_table`` False: only if the device table has room for them (None if not, and
        nothing is registered), so that no array the queued steps hold is replaced: the
        breaker registers fragments while the device steps, and no grain uses them until the
        next check."""
        m = self.model
        new_rows = shape_rows(shapes) if rows_of_shapes is None else rows_of_shapes
        if not new_table and not m.shape_rows.fits(new_rows):
            return None
        first = len(m.shapes)
        m.shapes.extend(shapes)
        rows = m.shape_rows
        starts = rows.used()
        if rows.append(new_rows):
            # the host rows grew: a new device table of their size
            m.shape_table = shape_table(rows, m.device)
            self._refresh_views()
        else:  # only the new rows travel, into the arrays the recordings hold
            update_shape_table(m.shape_table, rows, *starts)
        return list(range(first, len(m.shapes)))

    def add_grains(self, world, shape, scale_m, pos, quat, vel=None, omega=None, lineage=None) -> np.ndarray:
        """Append grains to a world (or each to its own: ``world`` one index or one per grain)
        between steps; returns their row indices, in the order given.

        ``shape`` is one shape index or one per grain; ``scale_m``, ``pos`` (N, 3), ``quat``
        (N, 4) as (x, y, z, w), ``vel`` and ``omega`` (N, 3) world frame; ``lineage``
        (original ids, parent ids, generations) for fragments. Storage grows by half again when
        full, so repeated appends do not reallocate every time.
        """
        m, label = self.model, "Simulation.add_grains"
        k = len(np.atleast_2d(np.asarray(pos, dtype=np.float64))) if np.size(pos) else 0
        if k == 0:
            return np.zeros(0, dtype=np.int64)
        pos = checked_rows(label, k, pos, 3, "pos")
        quat = checked_quats(label, k, quat)
        vel = np.zeros((k, 3)) if vel is None else checked_rows(label, k, vel, 3, "vel")
        omega = np.zeros((k, 3)) if omega is None else checked_rows(label, k, omega, 3, "omega")
        scale = checked_rows(label, k, scale_m, 0, "scale_m")
        shape = np.broadcast_to(np.asarray(shape, dtype=np.int32), (k,))
        world = np.broadcast_to(np.asarray(world, dtype=np.int32), (k,))
        if np.any(world < 0) or np.any(world >= m.n_worlds):
            raise ValueError(f"{label}: unknown world {world[(world < 0) | (world >= m.n_worlds)][0]}")
        if np.any(shape < 0) or np.any(shape >= len(m.shapes)) or np.any(scale <= 0.0):
            raise ValueError(f"{label}: unknown shape index or non-positive scale")
        new_rows = grain_rows(
            m.shapes, world.copy(), shape, scale, np.array(m.densities)[world],
            first_uid=int(m.grain_rows.uid.max()) + 1, lineage=lineage,
        )
        # wholly outside its container (a centre beyond a wall by more than the grain's bounding
        # radius): a fragment's centroid lies inside its parent, which its walls hold
        heights = self.platen_height()
        for w in np.unique(world):
            mine = world == w
            check_inside(label, m.containers[w], pos[mine], -new_rows.bound_radius[mine], heights[w])
        start, end = m.n_grains, m.n_grains + k
        if end > m.capacity:
            self._grow(max(end, m.capacity + m.capacity // 2 + 1))
        kept = self._grain_steps_of is m.grain_rows
        m.grain_rows = GrainRows(**{f: np.concatenate([getattr(m.grain_rows, f), getattr(new_rows, f)]) for f in vars(new_rows)})
        m.n_grains = end
        if kept:  # the new rows' steps are set with the bodies' (_grains_changed)
            self._grain_steps = np.concatenate([self._grain_steps, np.full(k, np.nan)])
            self._grain_steps_of = m.grain_rows
        rows = np.arange(start, end)
        m.grain_rows.mass_scale[rows], m.grain_rows.moment_scale[rows] = partial_density_scales(m, self.dt_safety, rows)
        self._put(rows, pos, quat, vel, omega, inertial_moments(m, rows), replaced=False)
        return rows

    def replace_grains(self, rows, shape, scale_m, pos, quat, vel, omega, lineage) -> None:
        """Put new bodies (e.g. a fragment in its parent's place) into existing rows.

        The tangential history of every contact that involves these rows is dropped: a contact
        with a new body starts from zero shear, as in PFC when a ball is replaced.
        """
        m = self.model
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        k = len(rows)
        if k == 0:
            return
        # each row once and a grain's: the device writes the rows in parallel, with no bounds check
        if rows.min() < 0 or rows.max() >= m.n_grains or len(np.unique(rows)) < k:
            raise ValueError(f"replace_grains: rows must be distinct grain rows, 0 to {m.n_grains - 1}")
        g = m.grain_rows
        world = g.world[rows]
        density = np.array(m.densities)[world]
        new = grain_rows(m.shapes, world, np.broadcast_to(np.asarray(shape, dtype=np.int32), (k,)),
                         np.broadcast_to(np.asarray(scale_m, dtype=np.float64), (k,)), density,
                         first_uid=int(g.uid.max()) + 1, lineage=lineage)
        for f in vars(new):
            getattr(g, f)[rows] = getattr(new, f)
        g.mass_scale[rows], g.moment_scale[rows] = partial_density_scales(m, self.dt_safety, rows)
        self._put(rows, pos, quat, vel, omega, inertial_moments(m, rows), replaced=True)

    def _put(self, rows, pos, quat, vel, omega, inertia, replaced: bool) -> None:
        """New bodies in ``rows`` (whose host grain rows are set): their state is written to
        the device with the grain table, once for a ``grain_changes`` block."""
        k = len(rows)
        quat = np.asarray(quat, dtype=np.float64).reshape(k, 4)
        quat = quat / np.linalg.norm(quat, axis=1, keepdims=True)
        omega = np.asarray(omega, dtype=np.float64).reshape(k, 3)
        state = [np.asarray(pos, dtype=np.float64).reshape(k, 3), quat, np.asarray(vel, dtype=np.float64).reshape(k, 3), omega,
                 world_angular_momentum(quat, omega, inertia)]
        self._pending_puts.append((np.asarray(rows, dtype=np.int64), np.concatenate(state, axis=1), replaced))
        self._grains_changed()

    @contextmanager
    def grain_changes(self):
        """Grains replaced and added inside the block go to the device once, at its end, with
        the grain table, the grid and the time step (a check's cuts replace and append
        fragments): the device state read inside the block is the state before it."""
        outer = self._deferred_changes is None
        if outer:
            self._deferred_changes = 0
        try:
            yield
        finally:
            if outer:
                pending, self._deferred_changes = self._deferred_changes, None
                if pending:
                    self._grains_changed()

    def _grains_changed(self) -> None:
        """After the host grain table changed: upload it, and update the time step and the grid.

        Within the rows' capacity the table is written in place and the recorded steps are kept.
        ``max_bound_radius``, which sizes the grid's cells and the neighbour skin, follows a
        larger grain at once but is lowered, when the largest one breaks, only where the steps
        are recorded again for another reason (more rows, another automatic thread count a
        pair): an upper bound keeps every neighbour listed, and a cut need not record again."""
        if self._deferred_changes is not None:
            self._deferred_changes += 1
            return
        m = self.model
        largest = float(m.grain_rows.bound_radius.max())
        same_rows = m.grain_table.world.shape[0] == m.capacity
        pair_parts = self.fixed_pair_parts or automatic_pair_parts(m.device, m.n_grains, self.point_ranges)
        if same_rows and pair_parts == self.pair_parts and largest <= m.max_bound_radius and self._same_neighbour_search():
            self._positions_changed()  # put_grains writes the new rows of the table
            self._write_world_rows()
        else:  # more rows (the state arrays grew too), another thread count a pair, a larger grain or another search
            m.max_bound_radius = largest  # recorded again anyway: the grid and skin fit the grains as they are
            m.grain_table = grain_table(m.grain_rows, m.capacity, m.device)
            self._refresh_views()
        self._update_grain_steps(self._write_puts())
        self.dt = stable_time_step(m, self.dt_safety, self._grain_steps)
        self._upload_dt()

    def _update_grain_steps(self, rows: np.ndarray) -> None:
        """The grains' stable steps for ``rows`` (those just put), or for every row where the
        host grain table is not the one they were kept for (a snapshot restored)."""
        m = self.model
        if self._grain_steps_of is not m.grain_rows or len(self._grain_steps) != m.n_grains:
            self._grain_steps_of, self._grain_steps = m.grain_rows, grain_time_steps(m)
        elif len(rows):
            self._grain_steps[rows] = grain_time_steps(m, rows)

    def _write_puts(self) -> np.ndarray:
        """The bodies put since the last write (``_put``), in two uploads: their rows and
        grain-table integers, and their state and grain-table reals (``bodies.put_grains``);
        then the contacts of every replaced body are forgotten. A row put twice keeps its last
        body. Returns the rows written."""
        puts, self._pending_puts = self._pending_puts, []
        if not puts:
            return np.zeros(0, dtype=np.int64)
        m, d = self.model, self.data
        rows = np.concatenate([p[0] for p in puts])
        last = len(rows) - 1 - np.unique(rows[::-1], return_index=True)[1]
        replaced = np.isin(rows[last], np.concatenate([p[0] for p in puts if p[2]] or [np.zeros(0, dtype=np.int64)]))
        rows, state = rows[last], np.concatenate([p[1] for p in puts])[last]
        g = m.grain_rows
        ids = np.stack([rows, g.world[rows], g.shape[rows], replaced], axis=1).astype(np.int32)
        values = np.concatenate([state, g.scale[rows, None], g.mass[rows, None], g.inertia[rows], g.bound_radius[rows, None],
                                 g.equiv_radius[rows, None], g.mass_scale[rows, None], g.moment_scale[rows, None]], axis=1)
        replaced_rows = wp.zeros(m.capacity, dtype=wp.int32, device=m.device)
        wp.launch(
            bodies.put_grains,
            dim=len(rows),
            inputs=[wp.array(ids, dtype=wp.int32, device=m.device), wp.array(values, dtype=wp.float64, device=m.device)],
            outputs=[m.grain_table, d.pos, d.quat, d.vel, d.omega, d.angular_momentum, d.wall_shear, d.wall_roll,
                     d.contacts[0].count, d.contacts[1].count, replaced_rows],
            device=m.device,
        )
        if replaced.any():  # in the table the next step reads: the other's counts are cleared for it to write
            table = d.contacts[d.step % 2]
            wp.launch(bodies.forget_contacts, dim=table.partner.shape, inputs=[replaced_rows], outputs=[table.partner, table.count],
                      device=m.device)
        return rows

    def _grow(self, capacity: int) -> None:
        m, d = self.model, self.data
        for name in GRAIN_ROW_FIELDS:
            setattr(d, name, grown(getattr(d, name), capacity))
        for table in d.contacts:
            table.partner = grown(table.partner, capacity, fill=-1)
            table.shear = grown(table.shear, capacity)
            table.roll = grown(table.roll, capacity)
            table.count = grown(table.count, capacity)
        m.capacity = capacity

    def _refresh_views(self) -> None:
        """After arrays were replaced: the grid's views of them, the arrays rebuilt every step
        (partner order, pair and neighbour lists, split pairs' parts) sized to the contact table,
        and no recording of the old ones."""
        self._graphs.clear()
        self._launches.clear()
        d = self.data
        slots_total = d.contacts[0].partner.size
        if d.partner_order.shape != d.contacts[0].partner.shape:
            d.partner_order = wp.zeros(d.contacts[0].partner.shape, dtype=wp.int32, device=self.model.device)
        if d.neighbour_pairs.size != slots_total:
            d.neighbour_pairs = wp.zeros(slots_total, dtype=wp.vec2i, device=self.model.device)
        # a listed pair holds a slot in each of its grains' rows
        if d.pair_list.size != slots_total // 2:
            d.pair_list = wp.zeros(slots_total // 2, dtype=wp.vec2i, device=self.model.device)
        self.pair_parts = self.fixed_pair_parts or automatic_pair_parts(self.model.device, self.model.n_grains, self.point_ranges)
        largest_world = self._largest_world_rows()
        self.neighbour_search = self.fixed_neighbour_search or automatic_neighbour_search(self.model.device, largest_world)
        if self.neighbour_search == "all_pairs":
            # room for a quarter more rows in the largest world before the launches are packed again
            self._all_pairs_reach = min(self.model.capacity, largest_world + largest_world // 4 + 1)
            self._world_rows = wp.full(self.model.capacity, -1, dtype=wp.int32, device=self.model.device)
            self._world_row_span = wp.zeros(self.model.n_worlds, dtype=wp.vec2i, device=self.model.device)
            self._write_world_rows()
        parts_size = d.pair_list.size * self.point_ranges if self.pair_parts > 1 else 0
        if d.contact_parts.size != parts_size:
            d.contact_parts = wp.zeros(parts_size, dtype=ContactPart, device=self.model.device)
        if d.rebuild_pos.shape[0] != self.model.capacity:  # more rows (or a snapshot's); rebuilt before the next step
            d.rebuild_pos = wp.zeros(self.model.capacity, dtype=d.rebuild_pos.dtype, device=self.model.device)
        if d.touching_count.shape[0] != self.model.capacity:  # counted anew every step
            d.touching_count = wp.zeros(self.model.capacity, dtype=wp.int32, device=self.model.device)
        # every row, the empty ones in a group of their own (EMPTY_ROW) that no grain queries
        self._grid_points = self.data.pos
        self._grid_groups = self.model.grain_table.world
        self._cell = 2.0 * self.model.max_bound_radius
        self.neighbour_skin_m = self.neighbour_skin * self.model.max_bound_radius
        self._positions_changed()

    def _largest_world_rows(self) -> int:
        return int(np.bincount(self.model.grain_rows.world, minlength=self.model.n_worlds).max(initial=0))

    def _same_neighbour_search(self) -> bool:
        """Whether the packed launches still fit the rows after grains were added: the same
        automatic search, and the all-pairs windows reach every row of the largest world."""
        largest_world = self._largest_world_rows()
        search = self.fixed_neighbour_search or automatic_neighbour_search(self.model.device, largest_world)
        return search == self.neighbour_search and (search != "all_pairs" or largest_world <= self._all_pairs_reach)

    def _write_world_rows(self) -> None:
        """The all-pairs search's row order (``world_row_order``), in place: recorded steps keep it."""
        if self.neighbour_search != "all_pairs":
            return
        rows, spans = world_row_order(self.model.grain_rows.world, self.model.n_worlds)
        self._world_rows[: len(rows)].assign(rows)
        self._world_row_span.assign(spans)

    def set_neighbour_search(self, search: str | None) -> None:
        """``NEIGHBOUR_SEARCHES`` entry from now on (None: ``automatic_neighbour_search``); for benchmarks."""
        self.fixed_neighbour_search = _checked_neighbour_search(search)
        self._refresh_views()

    def set_pair_parts(self, parts: int | None) -> None:
        """Threads per listed pair from now on (None: ``automatic_pair_parts``); for benchmarks."""
        self.fixed_pair_parts = _checked_pair_parts(parts, self.point_ranges)
        self._refresh_views()

    def set_narrow_phase_precision(self, precision: str | None) -> None:
        """``forces.NARROW_PHASE_ARRAYS`` entry from now on (None: ``automatic_narrow_phase_precision``); for benchmarks."""
        self.narrow_phase_precision = _checked_precision(precision) or automatic_narrow_phase_precision(self.model.device)
        self._refresh_views()

    def _positions_changed(self) -> None:
        """Grains were moved, added or replaced from the host: the next step lists neighbours
        anew. Its counts are cleared here too, as a step clears them for the next (a snapshot's
        contact tables hold the counts of the step that wrote each)."""
        d = self.data
        d.neighbour_rebuild.fill_(1)
        d.contacts[1 - d.step % 2].count.zero_()  # the table the next step writes
        d.touching_count.zero_()

    def allocated_bytes(self) -> dict[str, int]:
        """Bytes of the device arrays, by Model and Data field (capacity rows and contact slots
        included, the hash grid's own buffers not)."""
        out: dict[str, int] = {}

        def add(name, value):
            if isinstance(value, wp.array):
                out[name] = out.get(name, 0) + value.capacity
            elif isinstance(value, (list, tuple)):
                for v in value:
                    add(name, v)
            elif dataclasses.is_dataclass(value):
                for f in dataclasses.fields(value):
                    add(name, getattr(value, f.name))
            elif isinstance(value, DEVICE_TABLES):  # a Warp struct of arrays
                for key, v in vars(value).items():
                    if not key.startswith("_"):
                        add(name, v)

        for part, obj in (("model", self.model), ("data", self.data)):
            for f in dataclasses.fields(obj):
                if f.name not in ("shapes", "shape_rows"):  # host mirrors of shape_table
                    add(f"{part}.{f.name}", getattr(obj, f.name))
        return out

    # ---- state as numpy -------------------------------------------------------------------
    def positions(self) -> np.ndarray:
        return self.data.pos.numpy()[: self.model.n_grains].copy()

    def displace(self, world: int, displacement_m: np.ndarray) -> None:
        """Move the grains of ``world`` by ``displacement_m`` (one row per grain of the world, in
        grain-table order); velocities and contact histories are kept."""
        rows = np.flatnonzero(self.model.grain_rows.world == self._world(world, "displace"))
        _assign_rows(self.data.pos, rows, self.positions()[rows] + displacement_m)
        self._positions_changed()

    def orientations(self) -> np.ndarray:
        return self.data.quat.numpy()[: self.model.n_grains].copy()

    def velocities(self) -> np.ndarray:
        return self.data.vel.numpy()[: self.model.n_grains].copy()

    def angular_velocities(self) -> np.ndarray:
        return self.data.omega.numpy()[: self.model.n_grains].copy()

    def angular_momenta(self) -> np.ndarray:
        return self.data.angular_momentum.numpy()[: self.model.n_grains].copy()

    def grain_stresses(self) -> np.ndarray:
        """Average stress tensor of every grain (Pa, compression positive), (n, 3, 3), of the
        last step: -(1/V) sym(sum over its contacts of (point - centroid) (x) force)."""
        return self.data.grain_stress.numpy()[: self.model.n_grains].copy()

    def wall_forces(self) -> np.ndarray:
        """Force of the grains on each wall (N), [world, wall, xyz], of the last step (walls:
        bottom plate, platen, then the side walls). One step's force swings as faceted grains
        rock; ``report()`` gives the interval's means, the stresses a run records."""
        return self.data.wall_force_last.numpy()

    def contacts(self) -> dict[str, np.ndarray]:
        """The grain-grain contacts of the last step, one row per (grain, partner), each pair
        from both sides: ``grain``, ``partner`` (grain rows), ``force_N`` (N, 3) on the grain,
        ``point_m`` (N, 3) where it acts. Read from the contact table the last step wrote: a
        grain's slots past its count hold an earlier step's partners."""
        n, d = self.model.n_grains, self.data
        current = d.contacts[d.step % 2]
        partner = current.partner.numpy()[:n]
        listed = np.arange(partner.shape[1])[None, :] < current.count.numpy()[:n, None]
        grain, slot = np.nonzero(listed & (partner >= 0))
        return {"grain": grain, "partner": partner[grain, slot], "force_N": d.contact_force.numpy()[grain, slot],
                "point_m": d.contact_point.numpy()[grain, slot]}

    def world_grain_state(self, world: int) -> WorldGrainState:
        """A copy of world ``world``'s grain state (see WorldGrainState)."""
        m, d = self.model, self.data
        rows = np.flatnonzero(m.grain_rows.world == world)
        local = np.full(m.capacity, -1, dtype=np.int64)
        local[rows] = np.arange(len(rows))
        current = d.contacts[d.step % 2]  # the table the last step wrote and the next one reads
        partner = current.partner.numpy()[rows]
        return WorldGrainState(  # indexing by rows copies
            shape=m.grain_rows.shape[rows], scale_m=m.grain_rows.scale[rows],
            arrays={name: getattr(d, name).numpy()[rows] for name in GRAIN_STATE_ARRAYS},
            partner=np.where(partner >= 0, local[np.maximum(partner, 0)], -1),
            shear=current.shear.numpy()[rows], roll=current.roll.numpy()[rows], count=current.count.numpy()[rows],
            time_s=float(d.time.numpy()[world]), moment_factor=moment_factors(m, rows),
        )

    def set_world_grain_state(self, world: int, state: WorldGrainState) -> None:
        """Make world ``world`` continue from ``state``, taken from a world with the same grains
        (shapes and sizes, in the same order) in this or another Simulation. The grains keep
        their velocities and angular velocities; with this world's factors on the moments the
        same as the state's, it steps on bitwise as the state's world would have."""
        m, d = self.model, self.data
        rows = np.flatnonzero(m.grain_rows.world == world)
        g = m.grain_rows
        if len(rows) != len(state.shape) or np.any(g.shape[rows] != state.shape) or not np.allclose(g.scale[rows], state.scale_m, rtol=1e-12, atol=0.0):
            raise ValueError(f"world {world}: its grains differ from those of the state to set (count, shapes or sizes)")
        while d.contacts[0].partner.shape[1] < state.partner.shape[1]:
            self.grow_contact_slots()
        turn = moment_factors(m, rows) / state.moment_factor  # exactly 1 where they agree
        for name, values in state.arrays.items():
            _assign_rows(getattr(d, name), rows, values * turn[:, None] if name == "angular_momentum" else values)
        current = d.contacts[d.step % 2]
        slots = current.partner.shape[1]
        pad = ((0, 0), (0, slots - state.partner.shape[1]))  # this table may have more slots
        _assign_rows(current.partner, rows, np.pad(np.where(state.partner >= 0, rows[np.maximum(state.partner, 0)], -1), pad, constant_values=-1))
        _assign_rows(current.shear, rows, np.pad(state.shear, pad + ((0, 0),)))
        _assign_rows(current.roll, rows, np.pad(state.roll, pad + ((0, 0),)))
        _assign_rows(current.count, rows, state.count)
        _assign_rows(d.time, [world], state.time_s)
        self._positions_changed()

    def contact_overflow(self) -> int:
        """Contacts found since the last growth that did not fit a grain's contact list."""
        return int(self.data.overflow.numpy()[0])

    def neighbour_builds(self) -> int:
        """Builds of the neighbour list so far (one a step with ``neighbour_skin`` 0)."""
        return int(self.data.neighbour_builds.numpy()[0])

    def ensure_contact_slots(self) -> bool:
        """Double the contact slots if a row overflowed since the last growth, or if the fullest
        row holds more than SLOT_FILL_LIMIT of them; True if they grew. Called at every check:
        a row past its end drops candidates, possibly contacts, until the table is widened."""
        d = self.data
        slots = d.contacts[0].partner.shape[1]
        fullest = max(int(t.count.numpy()[: self.model.n_grains].max(initial=0)) for t in d.contacts)
        if self.contact_overflow() or fullest > SLOT_FILL_LIMIT * slots:
            self.grow_contact_slots()
            return True
        return False

    def grow_contact_slots(self) -> None:
        """Double the contacts kept per grain, keeping every stored history."""
        d = self.data
        slots = 2 * d.contacts[0].partner.shape[1]
        for table in d.contacts:
            table.partner = widened(table.partner, slots, fill=-1)
            table.shear = widened(table.shear, slots)
            table.roll = widened(table.roll, slots)
        for name in ("contact_force", "contact_torque", "contact_point"):  # a frozen world's are not computed again
            setattr(d, name, widened(getattr(d, name), slots))
        d.overflow.zero_()
        self._refresh_views()


def _assign_rows(array: wp.array, rows, values) -> None:
    """``array[rows] = values`` for a Warp array, through a host copy."""
    host = array.numpy()
    host[rows] = values
    array.assign(host)


def _neighbour_launches(m: Model, d: Data, skin_m: float, search: str, world_rows: tuple, tiles: int, tile_rows: int) -> list:
    """The neighbour list's rebuild, from the hash grid or from every pair of rows of a world
    (``NEIGHBOUR_SEARCHES``; ``world_rows``: ``world_row_order``'s two arrays on the device,
    ``tiles`` windows of ``tile_rows`` rows a row), a no-op unless a rebuild is flagged; the end
    of the step hands it over (``neighbours.hand_over_rebuild``)."""
    outputs = [d.neighbour_pairs, d.neighbour_fill, d.rebuild_pos, d.overflow, d.pair_count]
    if search == "grid":
        return [wp.launch(neighbours.build_neighbours, dim=m.capacity, inputs=[m.grain_table, d.grid.id, m.max_bound_radius, skin_m,
                          d.pos, d.neighbour_rebuild], outputs=outputs, record_cmd=True)]
    return [wp.launch(neighbours.build_neighbours_all_pairs, dim=(m.capacity, tiles), inputs=[m.grain_table, *world_rows, skin_m, tile_rows,
                      d.pos, d.neighbour_rebuild], outputs=outputs, record_cmd=True)]


def narrow_phase_arrays(shapes: ShapeTable, precision: str) -> list:
    """The shape table's points and planes in the narrow phase's precision (float32: their
    copies, ``scene.FLOAT32_COPIES``)."""
    names = ("points", "plane_normal", "plane_offset")
    return [getattr(shapes, FLOAT32_COPIES[name] if precision == "float32" else name) for name in names]


def _contact_force_launches(m: Model, d: Data, read, write, point_ranges: int, pair_parts: int, precision: str) -> list:
    n, slots = m.capacity, write.partner.shape[1]  # every row: the empty ones return at once
    narrow = narrow_phase_arrays(m.shape_table, precision)
    pair_capacity = n * slots // 2  # threads past the list's length return at once
    candidates = wp.launch(
        forces.find_candidates,
        dim=d.neighbour_pairs.shape[0],  # the list's capacity, likewise
        inputs=[m.shape_table, m.grain_table, m.world_table, d.pos, d.quat, d.neighbour_pairs, d.neighbour_rebuild, d.neighbour_fill,
                d.neighbour_count],
        outputs=[write.partner, write.count, d.pair_list, d.pair_count, d.overflow],
        record_cmd=True,
    )
    history = [read.partner, read.shear, read.roll, read.count, d.pair_list, d.pair_count]
    pair_outputs = [write.partner, write.shear, write.roll, d.contact_force, d.contact_torque, d.contact_point]
    if pair_parts == 1:  # the narrow phase inside the law's kernel
        pairs = [wp.launch(
            forces.pair_contacts,
            dim=pair_capacity,
            inputs=[m.shape_table, *narrow, m.grain_table, m.world_table, d.pos, d.quat, d.vel, d.omega, *history, point_ranges],
            outputs=pair_outputs,
            record_cmd=True,
        )]
    else:
        pairs = [
            wp.launch(
                forces.pair_contact_parts,
                dim=pair_capacity * pair_parts,
                inputs=[m.shape_table, *narrow, m.grain_table, d.pos, d.quat, d.pair_list, d.pair_count, slots, point_ranges, pair_parts],
                outputs=[d.contact_parts],
                record_cmd=True,
            ),
            wp.launch(
                forces.pair_contact_law,
                dim=pair_capacity,
                inputs=[m.grain_table, m.world_table, d.pos, d.vel, d.omega, *history, d.contact_parts, point_ranges],
                outputs=pair_outputs,
                record_cmd=True,
            ),
        ]
    order = wp.launch(
        forces.order_partners,
        dim=(n, slots),
        inputs=[write.partner, write.count],
        outputs=[d.partner_order, d.touching_count],
        record_cmd=True,
    )
    sums = wp.launch(
        forces.sum_forces,
        dim=n,
        inputs=[
            m.shape_table, m.grain_table, m.world_table, m.wall_table, d.pos, d.quat, d.vel, d.omega,
            d.touching_count, d.contact_force, d.contact_torque, d.contact_point, d.partner_order,
            d.wall_shear, d.wall_roll,
        ],
        outputs=[d.force, d.torque, d.max_force, d.max_force_point, d.max_force_direction, d.grain_stress, d.wall_force],
        record_cmd=True,
    )
    return [candidates, *pairs, order, sums]


def _integrate_launch(m: Model, d: Data, read, write, skin_m: float):
    """The grains' motion, and their part of the next step: the next step writes the contact
    table this one read (``read``), whose counts are cleared (a frozen world's rows of it keep
    their contacts, and are carried over into ``write``), and rebuilds the neighbour list where
    a grain has moved more than half the skin."""
    return wp.launch(
        integrate.integrate,
        dim=m.capacity,
        inputs=[m.grain_table, m.world_table, 0.5 * skin_m, d.force, d.torque, d.rebuild_pos, read.partner, read.shear, read.roll,
                d.pos, d.vel, d.quat, d.angular_momentum, d.omega, read.count],
        outputs=[d.world_kinetic, write.partner, write.shear, write.roll, write.count, d.touching_count, d.neighbour_rebuild_next],
        record_cmd=True,
    )


def _end_step_launch(m: Model, d: Data):
    return wp.launch(
        platen.end_step,
        dim=m.n_worlds,
        inputs=[m.world_table, m.platen_table, m.wall_table, d.wall_force, d.world_kinetic, d.wall_force_last],
        outputs=[d.platen_force_sum, d.bottom_force_sum, d.sample_count, d.kinetic_last, d.time,
                 d.neighbour_rebuild, d.neighbour_rebuild_next, d.neighbour_fill, d.neighbour_builds, d.neighbour_count],
        record_cmd=True,
    )


__all__ = ["Simulation", "IntervalReport", "WorldGrainState", "stable_time_step", "grain_time_steps", "partial_density_scales",
           "translation_and_rotation_steps", "automatic_narrow_phase_precision",
           "BOTTOM_WALL", "PLATEN_WALL"]
