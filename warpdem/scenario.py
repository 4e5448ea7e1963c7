"""Scenario files (TOML): schema, defaults (the paper's Table 1), validation with line numbers.

A scenario has the sections below; every field with a unit carries it in its name. Optional
``[[world]]`` tables make several samples of one state: each may set ``name``, ``seed`` and
override any field of the sample sections, e.g.::

    [[world]]
    name = "mu03"
    seed = 2
    contact.friction = 0.3

Errors name the file, the line and the field: ``cup.toml:12: [grains] count: must be >= 1``.

Overrides (``warpdem run ... --set loading.density_scale=100``) replace a field of a base
section before validation; the worlds' own overrides still apply on top.
"""
from __future__ import annotations

import copy
import glob
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names file, line and field."""


@dataclass(frozen=True)
class Field:
    kind: type  # tuple: a TOML list of strings
    default: object = None  # None: required
    low: float | None = None  # inclusive lower bound
    high: float | None = None  # inclusive upper bound
    positive: bool = False  # strictly greater than 0
    choices: tuple = ()
    doc: str = ""


MAX_SEED = 2**31 - 1  # Warp's seeds are 32-bit signed; a world's is the run's plus its index
# A grain in a dense packing has several contacts, each as stiff as the one the criterion
# takes: the tiny cup held 5.8 ms after loading to 3 MPa relaxed to 1.37 and 1.44 MPa at 0.2
# and 0.4, to 0.39 at 0.5 and 0.002 at 0.6, with no NaN to show it (benchmarks/RESULTS.md)
MAX_DT_SAFETY = 0.4
# Sizes beyond which a state is impossible rather than large (found by a review: above them a
# run ended in a MemoryError or Warp's "Failed to allocate" traceback, or hung building the
# lattice): at 6.9 kB of device memory a grain (README), 1e8 grains need 690 GB, beyond any one
# device, and a state runs on one
MAX_GRAINS = 10**8
# the contact table doubles itself at a check when a row fills, so a start beyond this only
# takes memory (1e9 slots asked 160 GB for 40 grains)
MAX_CONTACT_SLOTS = 1024
# a run looks at its state only at checks (the deposit's rest, the levels, breakage, the wall
# time limit): a million steps is 0.65 s of sample time at the CI cup's 0.65 us, longer than a
# deposition's whole time limit (0.5 s)
MAX_CHECK_INTERVAL = 10**6
# 10 TPa, above any grain's or wall's (diamond's is 1.2 TPa): above, a modulus typed in Pa (1e300
# GPa had passed here and stopped the run as "MaterialParams pp_modulus_Pa: ... got inf")
MAX_MODULUS_GPA = 1e4

SCHEMA: dict[str, dict[str, Field]] = {
    "run": {
        "name": Field(str, "sample", doc="run name"),
        "seed": Field(int, 1, low=0, high=MAX_SEED, doc="random seed of the packing (world k's: this + k)"),
        "check_interval": Field(int, 100, low=1, high=MAX_CHECK_INTERVAL, doc="steps between host checks (records, breakage)"),
        "dt_safety": Field(float, 0.2, positive=True, high=MAX_DT_SAFETY,
                           doc="time step as a fraction of the least over the grains of sqrt(m/k) and sqrt(I/(k r^2)), k the stiffest contact a grain can have"),
        "contact_slots": Field(int, 32, low=4, high=MAX_CONTACT_SLOTS, doc="candidate neighbours kept per grain (doubled at a check when a row is over 3/4 full)"),
        "max_wall_time_s": Field(float, 0.0, low=0.0, doc="stop every world after this wall time, keeping its records (0 = no limit)"),
        "pore_voxel_size_mm": Field(float, 0.0, low=0.0, doc="pore network (pores.csv) at every recorded level, voxelised at this size (0 = none)"),
        "pore_permeability": Field(bool, True, doc="with the pore network, its Stokes permeability along z (the slow part)"),
        "rerun": Field(str, "off", choices=("off", "file", "live"),
                       doc="rerun recording of grains, walls and series: DIR/run.rrd ('file'), and a live viewer ('live'); runs with an output directory"),
        "graphs": Field(str, "all", choices=("off", "cpu", "all"),
                        doc="replay each check interval's steps as one recorded Warp graph (bit-identical to launching kernel by kernel:"
                            " tested on the CPU, checked on the CI cup on an H200): on every device, on the CPU only, or never"),
        "snapshots": Field(bool, True, doc="an HDF5 snapshot at every recorded level in DIR/snapshots (runs with an output directory)"),
        "neighbour_skin": Field(float, 0.05, low=0.0, doc="skin of the neighbour list, a fraction of the largest grain's bounding radius: "
                                "the list is rebuilt when a grain has moved half of it (0 = at every move; bit-identical either way)"),
        "breaker_overlap": Field(bool, False, doc="cut the grains chosen at a check while the device runs the next interval, and put their"
                                 " fragments in place at the next check, one interval later: on CUDA the cut geometry then costs no wall time;"
                                 " it changes when a grain breaks, not how (benchmarks/RESULTS.md gives the curves' spread)"),
        "narrow_phase_precision": Field(str, "automatic", choices=("automatic", "float64", "float32"),
                                        doc="precision of the sample points' tests against the other grain's planes, in the pair's body frames"
                                            " (float32: depths to about 1e-7 of a grain's size, half the registers on a GPU); the state and"
                                            " the contact law stay float64. automatic: float32 on CUDA (the paper's cup 16 % shorter on an"
                                            " H200, curves within 0.25 points of porosity), float64 on the CPU"),
    },
    "container": {
        "kind": Field(str, "cylinder", choices=("cylinder", "box")),
        "diameter_mm": Field(float, 10.0, positive=True, doc="cylinder inner diameter"),
        "size_x_mm": Field(float, 10.0, positive=True, doc="box inner size along x"),
        "size_y_mm": Field(float, 10.0, positive=True, doc="box inner size along y"),
        "height_mm": Field(float, 7.0, positive=True, doc="container height (platen start if no grain is higher)"),
    },
    "grains": {
        "count": Field(int, None, low=1, high=MAX_GRAINS),
        "diameter_min_mm": Field(float, 0.6, positive=True),
        "diameter_max_mm": Field(float, 0.71, positive=True),
        "distribution": Field(str, "uniform", choices=("uniform", "gaussian")),
        "diameter_mean_mm": Field(float, 0.0, low=0.0, doc="gaussian mean (0: centre of the range)"),
        "diameter_std_mm": Field(float, 0.0, low=0.0, doc="gaussian std (0: a sixth of the range)"),
        "shape": Field(
            str, "sphere", choices=("sphere", "irregular", "mesh"),
            doc="grain templates of unit equivalent diameter, scaled to the drawn diameters: icosphere; irregular convex "
                "sand grains (elongation, flatness, angularity); or the convex hulls of mesh_files",
        ),
        "sphere_subdivisions": Field(int, 1, low=0, high=3, doc="icosphere level: 1 -> 42 vertices"),
        "elongation": Field(float, 0.75, positive=True, high=1.0, doc="irregular: I/L, intermediate over long principal length (sand 0.7-0.8)"),
        "flatness": Field(float, 0.7, positive=True, high=1.0, doc="irregular: S/I, short over intermediate principal length (sand 0.6-0.8)"),
        "angularity": Field(float, 0.5, low=0.0, high=1.0, doc="irregular: 0 = rounded 60-vertex hull of ellipsoid points, 1 = about 20 vertices, sharp facets"),
        "shape_variants": Field(int, 20, low=1, high=1000, doc="irregular: distinct templates; each grain takes one at random"),
        "shape_seed": Field(int, 1, low=0, doc="irregular: seed of the templates (worlds with equal shape fields share them)"),
        "mesh_files": Field(
            tuple, (),
            doc="mesh: grain surface files (STL, OBJ), paths or globs relative to the scenario file; each grain takes one at "
                "random; closed meshes only, used as their convex hulls",
        ),
        "edge_points": Field(int, 0, low=0, high=4, doc="extra contact points per edge"),
        "face_points": Field(bool, False, doc="a contact point at the centre of every face: equal flat faces flush with "
                                               "each other (boxes side by side) otherwise pass through each other"),
        "density_kg_m3": Field(float, 2650.0, positive=True),
        "lattice_gap": Field(float, 0.15, low=0.0, high=2.0, doc="initial gap between grains, fraction of their size"),
    },
    "contact": {
        "particle_modulus_GPa": Field(float, 1.0, positive=True, high=MAX_MODULUS_GPA),
        "wall_modulus_GPa": Field(float, 1.1, positive=True, high=MAX_MODULUS_GPA),
        "stiffness_ratio": Field(float, 2.0, positive=True, doc="kn / ks"),
        "friction": Field(float, 0.5, low=0.0),
        "wall_friction": Field(float, 0.0, low=0.0),
        "rolling_friction": Field(float, 0.0, low=0.0, doc="rolling resistance mu_r (PFC rrlinear; a proxy for grain angularity), 0 = off"),
        "damping_ratio": Field(float, 0.5, low=0.0, high=1.0, doc="critical damping ratio of the dashpots"),
        "local_damping": Field(float, 0.0, low=0.0, high=1.0, doc="PFC local damping (0 = off)"),
    },
    "deposition": {
        "gravity_m_s2": Field(float, 9.81, low=0.0),
        "gravity_scale": Field(float, 1.0, positive=True, doc="gravity factor while depositing (1 = physical)"),
        "rest_velocity_m_s": Field(float, 0.005, positive=True, doc="rms grain speed below which the deposit is at rest"),
        "max_time_s": Field(float, 0.5, positive=True),
        "share": Field(
            str, "identical", choices=("none", "identical", "packing"),
            doc="worlds that deposit once and each load a copy: none; identical (would deposit alike); packing (as identical, deposited with the contact law of the world a variant was derived from)",
        ),
    },
    "loading": {
        "platen_velocity_m_s": Field(float, 0.05, positive=True),
        "initial_stress_MPa": Field(float, 0.1, positive=True, doc="stress of the initial state (H0)"),
        "target_stress_MPa": Field(float, 40.0, positive=True, high=1000.0),  # 1 GPa: above, a stress typed in Pa
        "record_every_MPa": Field(float, 5.0, positive=True),
        "density_scale": Field(float, 1.0, positive=True,
                               doc="density factor (1 = physical): the grains' mass in inertia and in weight, so the weight's share of"
                                   " the stress grows with it (x100 in the CI cup: 4.9 kPa on the bottom plate); partial density scaling raises inertia alone"),
        "partial_density_scaling_time_step_s": Field(
            float, 0.0, low=0.0,
            doc="partial density scaling (0 = off): a grain whose translation's or rotation's stable step, times dt_safety, is "
                "below this gets its inertial mass or its inertial moments (not its weight) raised to reach it, so that the "
                "smallest fragments do not hold every grain's time step down; run.json reports the grains scaled and the "
                "inertial mass and moments added",
        ),
        "max_time_s": Field(float, 1.0, positive=True, doc="give up loading after this time"),
        "perturbation_seed": Field(int, 0, low=0, doc="seed of a displacement of every grain by a millionth of its "
                                   "radius when loading starts (0: none): replicas of one packing that differ by the chaos of granular flow alone"),
    },
    "breakage": {
        "enabled": Field(bool, False, doc="cut grains whose contact-force stress exceeds their strength"),
        "sigma_lim0_MPa": Field(float, 55.0, positive=True, doc="strength of a grain of the reference size"),
        "weibull_modulus": Field(float, 3.0, positive=True, doc="m of the size effect (D/D0)^(-3/m)"),
        "reference_diameter_mm": Field(float, 0.6, positive=True, doc="D0"),
        "min_fragment_diameter_mm": Field(float, 0.15, positive=True, doc="no fragment smaller; grains under twice it do not break"),
        "plane": Field(str, "random", choices=("random", "force"), doc="cut plane orientation: random, or containing the force"),
        "max_tries": Field(int, 20, low=1, doc="planes drawn before a grain is left whole at this check"),
        "strength": Field(str, "deterministic", choices=("deterministic", "weibull"), doc="Eq. 5 threshold, or Weibull-random per grain"),
        "method": Field(str, "cut", choices=("cut", "replace"), doc="cut by a plane (paper), or replace by inscribed spheres (volume lost)"),
        "replacement_spheres": Field(int, 2, low=2, high=4, doc="spheres a grain is replaced by (method = replace)"),
        "fatigue_time_s": Field(float, 0.0, low=0.0, doc="static fatigue t_ref: damage rate (sigma/sigma_lim)^n / t_ref (0 = off)"),
        "fatigue_exponent": Field(float, 20.0, positive=True, doc="n of the static-fatigue law (Charles)"),
        "criterion": Field(
            str, "contact_force", choices=("contact_force", "max_principal", "mean_principal", "octahedral_shear"),
            doc="grain stress: F_max / D^2 (Eq. 4, paper), or from the principal stresses of its average stress tensor (Eq. 1-3)",
        ),
    },
}
WORLD_SECTIONS = ("container", "grains", "contact", "deposition", "loading", "breakage")
MAX_RECORDED_LEVELS = 10_000  # a run records a row, a PSD and a snapshot at each
MIN_FLOOR_COVER = 1e-3  # of the floor the grains could cover, lying side by side: below, a unit slip (_check_grain_scale)


@dataclass
class WorldConfig:
    """One sample: the scenario's sections with this world's overrides applied."""

    name: str
    seed: int
    container: SimpleNamespace
    grains: SimpleNamespace
    contact: SimpleNamespace
    deposition: SimpleNamespace
    loading: SimpleNamespace
    breakage: SimpleNamespace
    # the contact law of the world this one was derived from (derive_world): with
    # [deposition] share = "packing" the world is deposited with it, as that world was
    prepared_contact: SimpleNamespace | None = None

    @property
    def deposition_contact(self) -> SimpleNamespace:
        """The contact law the world deposits with (see ``[deposition] share``)."""
        if self.deposition.share == "packing" and self.prepared_contact is not None:
            return self.prepared_contact
        return self.contact


@dataclass
class Scenario:
    path: str
    raw: dict  # the file as parsed, for run.json
    run: SimpleNamespace
    worlds: list[WorldConfig]
    overrides: tuple[str, ...] = ()  # the --set strings applied to the file
    locator: object = field(default=None, repr=False, compare=False)  # _Locator of the text parsed, for later errors

    def where(self, key: str, section: str, world: int | None = None) -> str:
        """"file:line" of a field's value (or the --set that gave it), for an error found after
        parsing (e.g. building the sample); the path alone where the text is not at hand."""
        return self.locator(key, section, world) if self.locator is not None else self.path


def load_scenario(path, overrides: list[str] = ()) -> Scenario:
    """Read and validate a scenario file (UTF-8, with or without the byte-order mark some
    Windows editors put first); ``overrides`` are ``section.field=value`` strings."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario: {exc.strerror}") from None
    if data.startswith(b"\x89HDF"):
        raise ScenarioError(f"{path}: an HDF5 file (a snapshot?), not a scenario: continue a snapshot with 'warpdem resume {path}'")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ScenarioError(f"{path}:{line}: not UTF-8 text (byte {data[exc.start]:#04x}): save the file as UTF-8") from None
    return parse_scenario(text, str(path), overrides)


def parse_override(text: str) -> tuple[str, str, object]:
    """``"loading.density_scale=100"`` -> ("loading", "density_scale", 100.0), validated.

    The value is read as TOML (``true``, ``"force"``, ``2.5``)."""
    label = f"--set {text}"
    key, sep, value_text = text.partition("=")
    section, dot, name = key.strip().partition(".")
    if not sep or not dot:
        raise ScenarioError(f"{label}: expected section.field=value, e.g. loading.density_scale=100")
    if section not in SCHEMA:
        raise ScenarioError(f"{label}: unknown section {section!r} (known: {', '.join(SCHEMA)})")
    if name not in SCHEMA[section]:
        raise ScenarioError(f"{label}: [{section}] {name}: unknown field (known: {', '.join(SCHEMA[section])})")
    try:
        value = tomllib.loads(f"v = {value_text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        hint = ("a number takes no unit: the field's name gives it" if SCHEMA[section][name].kind in (int, float)
                else "quote strings")
        raise ScenarioError(f"{label}: value {value_text.strip()!r} is not a TOML value ({hint})") from None
    return section, name, _value(value, SCHEMA[section][name], f"{label}: [{section}] {name}")


def _toml_error(message: str, text: str, path: str) -> ScenarioError:
    """tomllib's message as the scenario's other errors read, "file:line:" first (tomllib puts
    "(at line N, column M)" at its end), and for a key or a table given twice (TOML's "Cannot
    overwrite a value", "Cannot declare ... twice") the field or section and the line that gave
    it first: a value set twice is the slip of an edit, and the message alone named neither."""
    lines = text.splitlines()
    at = re.search(r" \(at line (\d+), column (\d+)\)$", message)
    if at is None:  # "(at end of document)": an unclosed bracket, brace or quote
        end = re.sub(r" \(at end of document\)$", "", message)
        return ScenarioError(f"{path}:{max(len(lines), 1)}: not valid TOML: {end} at the end of the file (a bracket, brace or"
                             " quote left open?)")
    number, column, what = int(at.group(1)), int(at.group(2)), message[: at.start()]
    source = lines[number - 1] if number <= len(lines) else ""
    def header(line: str) -> str | None:  # "[name]" or "[[name]]" as the scenario's errors write them
        m = re.match(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]", line)
        return None if m is None else f"{m.group(1)}{m.group(2)}{']' * len(m.group(1))}"

    headers = [(k, h) for k, h in ((k, header(l)) for k, l in enumerate(lines[: number - 1], start=1)) if h]
    if what.startswith("Cannot declare") and header(source):
        first = [k for k, h in headers if h.strip("[]") == header(source).strip("[]")]  # [[world]] then [world] too
        return ScenarioError(f"{path}:{number}: {header(source)}: declared twice" + (f" (first on line {first[0]})" if first else "")
                             + ": give each section once, its fields together (not valid TOML)")
    key = re.match(r"^\s*([^=\s\[][^=]*?)\s*=", source)
    if what.startswith("Cannot overwrite a value") and key:
        name = key.group(1)
        start, section = headers[-1] if headers else (0, None)  # the table the key is in
        first = [k for k, l in enumerate(lines[start: number - 1], start=start + 1)
                 if re.match(rf"^\s*{re.escape(name)}\s*=", l)]
        field = f"{section} {name}" if section else name
        return ScenarioError(f"{path}:{number}: {field}: given twice" + (f" (first on line {first[0]})" if first else "")
                             + ": keep one (not valid TOML)")
    return ScenarioError(f"{path}:{number}: not valid TOML: {what} (column {column})")


def parse_scenario(text: str, path: str = "<scenario>", overrides: list[str] = ()) -> Scenario:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _toml_error(str(exc), text, path) from None
    set_by = {}
    for text_of_set, (section, name, value) in zip(overrides, map(parse_override, overrides)):
        table = raw.setdefault(section, {})
        if not isinstance(table, dict):
            raise ScenarioError(f"{path}: [{section}] must be a table to take --set {section}.{name}")
        table[name] = value
        set_by[section, name] = f"--set {text_of_set}"
    where = _Locator(text, path, set_by, raw.get("world"))
    for section, value in raw.items():
        if section not in SCHEMA and section != "world" and not isinstance(value, dict):
            owner = [s for s, fields in SCHEMA.items() if section in fields]
            raise ScenarioError(f"{where(section)}: {section}: a field outside any section"
                                + (f": put it under [{owner[0]}]" if owner else f" (sections: {', '.join(SCHEMA)}, world)"))
        if section != "world" and section not in SCHEMA:
            raise ScenarioError(f"{where(section)}: unknown section [{section}] (known: {', '.join(SCHEMA)}, world)")
    base = {s: _section(raw.get(s, {}), s, fields, where, require=True) for s, fields in SCHEMA.items()}
    world_tables = raw.get("world", [{}])
    if not isinstance(world_tables, list) or not world_tables or not all(isinstance(t, dict) for t in world_tables):
        raise ScenarioError(f"{where('world')}: [[world]] must be an array of tables")
    worlds = []
    run_name = base["run"]["name"]
    for index, table in enumerate(world_tables):
        default_name = run_name if len(world_tables) == 1 else f"{run_name}-{index + 1}"
        worlds.append(_world(table, index, base, where, default_name))
    names = [w.name for w in worlds]
    for index, name in enumerate(names):
        if name in names[:index]:
            raise ScenarioError(f"{where('name', world=index)}: [[world]] name: {name!r} is taken by world {names.index(name) + 1};"
                                " world names must be unique")
    _check_grain_scale(worlds, where)
    _check_pore_image(base["run"], worlds, where)
    return Scenario(path=path, raw=raw, run=SimpleNamespace(**base["run"]), worlds=worlds, overrides=tuple(overrides),
                    locator=where)


def _check_grain_scale(worlds: list[WorldConfig], where) -> None:
    """A container no wider than its grains, or grains so few and small that they would cover
    under MIN_FLOOR_COVER of its floor: sizes typed in metres (grains of 0.0006 for 0.6 mm
    deposited a film the platen then pressed to the plate after minutes). Fine grains in
    numbers enough for a layer are taken."""
    from .sample import MM, container_of

    for index, world in enumerate(worlds):
        container = container_of(world)
        width_m = container.narrowest_width_m
        ratio = width_m / (world.grains.diameter_max_mm * MM)
        field = "diameter_mm" if container.kind == "cylinder" else min(("size_x_mm", "size_y_mm"), key=lambda k: getattr(world.container, k))
        if ratio <= 1.0:  # a container in m, or a grain in um: neither fits (packing.py would say so after the shapes)
            raise ScenarioError(f"{where(field, 'container', index)}: [container] {field}: {width_m / MM:g} mm is no wider than"
                                f" the grains ([grains] diameter_max_mm {world.grains.diameter_max_mm:g}): sizes are in mm")
        g = world.grains
        cover = g.count * math.pi / 4 * (g.diameter_max_mm * MM) ** 2 / container.bottom_area_m2
        if cover < MIN_FLOOR_COVER:
            raise ScenarioError(f"{where('diameter_max_mm', 'grains', index)}: [grains] diameter_max_mm: {g.count} grains of at"
                                f" most {g.diameter_max_mm:g} mm would cover {100 * cover:.2g} % of the container's floor"
                                f" ({width_m / MM:g} mm wide: [container] {field} {where.source(field, 'container', index)}), far from"
                                " one layer: the sizes are in mm (or more grains)")


def _check_pore_image(run: dict, worlds: list[WorldConfig], where) -> None:
    """A ``[run] pore_voxel_size_mm`` so fine that the first pore image would be too large, or
    too coarse for the grains (``pores.voxel_too_coarse``, with the gaussian's mean or the
    middle of the diameter range for the median), found before the deposition rather than
    after it: the sample is at least as tall as its grains' solid volume spread over the
    container's floor."""
    voxel_mm = run["pore_voxel_size_mm"]
    if not voxel_mm > 0:
        return
    from .pores import voxel_too_coarse
    from .sample import MM, container_of
    from .voxels import MAX_VOXELS, image_shape

    for world in worlds:
        container, g = container_of(world), world.grains
        central_mm = g.diameter_mean_mm if g.distribution == "gaussian" and g.diameter_mean_mm else 0.5 * (g.diameter_min_mm + g.diameter_max_mm)
        why = voxel_too_coarse(voxel_mm * MM, central_mm * MM, "central grain diameter")
        if why is not None:
            raise ScenarioError(f"{where('pore_voxel_size_mm', 'run')}: [run] pore_voxel_size_mm: world {world.name!r}: {why}")
        least_height_m = g.count * math.pi / 6 * (g.diameter_min_mm * MM) ** 3 / container.bottom_area_m2
        voxels = image_shape(container, least_height_m, voxel_mm * MM).prod()
        if voxels > MAX_VOXELS:
            raise ScenarioError(f"{where('pore_voxel_size_mm', 'run')}: [run] pore_voxel_size_mm: {voxel_mm:g} mm images world"
                                f" {world.name!r} in at least {voxels:.3g} voxels, over the {MAX_VOXELS:.2g} an image may hold:"
                                " take a larger voxel (the median grain diameter / 25 converges porosity)")


def _world(table: dict, index: int, base: dict, where, default_name: str) -> WorldConfig:
    merged = copy.deepcopy({s: base[s] for s in WORLD_SECTIONS})
    for key, value in table.items():
        if key in ("name", "seed"):
            continue
        if key not in WORLD_SECTIONS:
            raise ScenarioError(f"{where(key, world=index)}: [[world]] {key}: unknown (may set name, seed, {', '.join(WORLD_SECTIONS)})")
        if not isinstance(value, dict):
            raise ScenarioError(f"{where(key, world=index)}: [[world]] {key}: must be a table of fields")
        merged[key].update(_section(value, key, SCHEMA[key], where, require=False, world=index))
    for section in WORLD_SECTIONS:
        _check_section(merged[section], section, where, world=index if table else None)
    name = table.get("name", default_name)
    seed = table.get("seed", base["run"]["seed"] + index)
    if "seed" not in table and seed > MAX_SEED:
        raise ScenarioError(f"{where('seed', 'run')}: [run] seed: world {index + 1}'s seed, {base['run']['seed']} + {index},"
                            f" would pass {MAX_SEED}: take a smaller one, or give each [[world]] its own seed")
    if not isinstance(name, str):
        raise ScenarioError(f"{where('name', world=index)}: [[world]] name: must be a string")
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed <= MAX_SEED:
        raise ScenarioError(f"{where('seed', world=index)}: [[world]] seed: must be an integer from 0 to {MAX_SEED}")
    return WorldConfig(name=name, seed=seed, **{s: SimpleNamespace(**merged[s]) for s in WORLD_SECTIONS})


def _section(table, section: str, fields: dict[str, Field], where, require: bool, world: int | None = None) -> dict:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where(section)}: [{section}] must be a table")
    out = {}
    for key, value in table.items():
        if key not in fields:
            raise ScenarioError(
                f"{where(key, section, world)}: [{section}] {key}: unknown field (known: {', '.join(fields)})"
            )
        out[key] = _value(value, fields[key], f"{where(key, section, world)}: [{section}] {key}")
    if require:
        for key, f in fields.items():
            if key not in out:
                if f.default is None and section != "grains":
                    raise ScenarioError(f"{where(section)}: [{section}] {key}: required")
                out[key] = f.default
    return out


def check_value(section: str, name: str, value, label: str):
    """``value`` for field ``[section] name`` as a scenario would take it, or a ScenarioError
    starting with ``label``."""
    return _value(value, SCHEMA[section][name], f"{label}: [{section}] {name}")


def _value(value, f: Field, label: str):
    if f.kind is tuple:  # a list of strings in TOML, kept as a tuple so that sections stay hashable
        # (a --set value comes here twice: as TOML's list, then as the tuple made of it)
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ScenarioError(f"{label}: must be a list of strings, got {value!r}")
        return tuple(value)
    if f.kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, f.kind) or (isinstance(value, bool) and f.kind is not bool):
        raise ScenarioError(f"{label}: must be {f.kind.__name__}, got {value!r}")
    if f.choices and value not in f.choices:
        raise ScenarioError(f"{label}: must be one of {', '.join(map(str, f.choices))}, got {value!r}")
    if f.kind in (int, float) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise ScenarioError(f"{label}: must be a finite number, got {value!r}")
        if f.positive and not value > 0:
            raise ScenarioError(f"{label}: must be > 0, got {value!r}")
        if f.low is not None and value < f.low:
            raise ScenarioError(f"{label}: must be >= {f.low}, got {value!r}")
        if f.high is not None and value > f.high:
            raise ScenarioError(f"{label}: must be <= {f.high}, got {value!r}")
    return value


def _check_section(values: dict, section: str, where, world: int | None) -> None:
    """Checks across fields of one sample."""
    if section == "grains":
        if values["count"] is None:
            # given nowhere, so no line of its own: the [grains] header's, where it goes
            raise ScenarioError(f"{where('grains')}: [grains] count: required")
        if values["diameter_max_mm"] < values["diameter_min_mm"]:
            raise ScenarioError(
                f"{where('diameter_max_mm', 'grains', world)}: [grains] diameter_max_mm: must be >= diameter_min_mm"
                f" ({values['diameter_max_mm']:g} against {values['diameter_min_mm']:g}, {where.source('diameter_min_mm', 'grains', world)})"
            )
        if values["distribution"] == "gaussian":
            low, high, mean = values["diameter_min_mm"], values["diameter_max_mm"], values["diameter_mean_mm"]
            if not high > low:
                raise ScenarioError(f"{where('diameter_max_mm', 'grains', world)}: [grains] diameter_max_mm: must exceed"
                                    f" diameter_min_mm for distribution = \"gaussian\" ({high:g} against {low:g}; a single"
                                    " size is distribution = \"uniform\" with equal ends)")
            if mean != 0.0 and not low <= mean <= high:
                raise ScenarioError(f"{where('diameter_mean_mm', 'grains', world)}: [grains] diameter_mean_mm: must lie within"
                                    f" diameter_min_mm-diameter_max_mm ({mean:g} against {low:g}-{high:g} mm; 0: the centre)")
        values["mesh_files"] = _mesh_files(values, where, world)
    if section == "loading" and (values["target_stress_MPa"] - values["initial_stress_MPa"]) / values["record_every_MPa"] > MAX_RECORDED_LEVELS:
        raise ScenarioError(
            f"{where('record_every_MPa', 'loading', world)}: [loading] record_every_MPa: {values['record_every_MPa']:g} MPa"
            f" makes over {MAX_RECORDED_LEVELS:,} levels to {values['target_stress_MPa']:g} MPa (each a row, a PSD and a snapshot)")
    if section == "loading" and values["initial_stress_MPa"] >= values["target_stress_MPa"]:
        raise ScenarioError(
            f"{where('target_stress_MPa', 'loading', world)}: [loading] target_stress_MPa: must exceed initial_stress_MPa"
            f" ({values['target_stress_MPa']:g} against {values['initial_stress_MPa']:g},"
            f" {where.source('initial_stress_MPa', 'loading', world)})"
        )


def _mesh_files(values: dict, where, world: int | None) -> tuple[str, ...]:
    """``[grains] mesh_files`` as absolute paths: each entry is relative to the scenario file's
    folder and must name a file or be a glob matching some (expanded, sorted)."""
    label = f"{where('mesh_files', 'grains', world)}: [grains] mesh_files"
    patterns = values["mesh_files"]
    if values["shape"] != "mesh":
        if patterns:
            raise ScenarioError(f"{label}: given, but shape is {values['shape']!r} (set shape = \"mesh\" to use them)")
        return ()
    if not patterns:
        raise ScenarioError(f"{label}: required with shape = \"mesh\" (a list of STL/OBJ paths or globs)")
    folder = Path(where.path).parent
    files = []
    for pattern in patterns:
        found = sorted(glob.glob(str(folder / pattern)))
        if not found:
            what = "matches no file" if glob.has_magic(pattern) else "no such file"
            raise ScenarioError(f"{label}: {pattern!r}: {what} (relative to {folder})")
        files += [os.path.abspath(f) for f in found]
    return tuple(files)


class _Locator:
    """Where a key's value came from, for error messages: its line in the TOML text (a world's
    own table first), or the ``--set`` that gave it (``set_by``: (section, key) -> its text)."""

    def __init__(self, text: str, path: str, set_by: dict | None = None, world_tables=None):
        self.lines = text.splitlines()
        self.path = path
        self.set_by = set_by or {}
        self.world_tables = world_tables if isinstance(world_tables, list) else []

    def __call__(self, key: str, section: str | None = None, world: int | None = None) -> str:
        line = self._find(key, section, world)
        if section is not None and (world is None or not self._world_sets(world, section, key)):  # the base section's value
            if (section, key) in self.set_by:  # which a --set replaced
                return self.set_by[section, key]
            line = line or self._find(key, section, None)
        return f"{self.path}:{line}" if line else self.path

    def source(self, key: str, section: str, world: int | None = None) -> str:
        """"from" where a value came from, or "its default" where neither the file nor a --set gave it."""
        given = ((section, key) in self.set_by or self._find(key, section, None) is not None
                 or (world is not None and self._world_sets(world, section, key)))
        return f"from {self(key, section, world)}" if given else "its default"

    def _world_sets(self, world: int, section: str, key: str) -> bool:
        """Whether [[world]] number ``world`` gives ``[section] key`` itself (dotted, in a
        sub-table or an inline table alike)."""
        table = self.world_tables[world] if 0 <= world < len(self.world_tables) else {}
        own = table.get(section) if isinstance(table, dict) else None
        return isinstance(own, dict) and key in own

    def _find(self, key, section, world):
        current, world_seen = None, -1
        # key = ..., section.key = ..., or section = { ..., key = ... } (an inline table); a key
        # of no section also as the head of a dotted one (run.seed = 3 in a [[world]])
        key_re = re.compile(rf"^\s*(?:{re.escape(section)}\.)?{re.escape(key)}\s*=|^\s*{re.escape(section)}\s*=\s*\{{(?:.*,)?\s*{re.escape(key)}\s*="
                            if section else rf"^\s*{re.escape(key)}\s*[=.]")
        for number, line in enumerate(self.lines, start=1):
            stripped = line.strip()
            header = re.match(r"^\[\[?\s*([A-Za-z0-9_.]+)\s*\]\]?", stripped)
            if header:
                current = header.group(1)
                if stripped.startswith("[[") and current == "world":
                    world_seen += 1
                if section is None and (current == key if world is None else world_seen == world and current == f"world.{key}"):
                    return number
                if section is not None and current in (f"{section}.{key}", f"world.{section}.{key}"):  # a sub-table given as a field
                    return number
                continue
            in_scope = (
                (world is None and current == section)
                or (world is not None and world_seen == world and current in ("world", f"world.{section}"))
                or (section is None and world is not None and world_seen == world)
            )
            if in_scope and key_re.match(line):
                return number
        return None


def derive_world(world: WorldConfig, name: str, seed: int, overrides: dict | None = None) -> WorldConfig:
    """A copy of ``world`` named ``name`` with packing ``seed`` and ``{"section.field": value}``
    overrides, checked like a scenario file's fields. It remembers ``world``'s contact law as
    the one it is prepared with under ``[deposition] share = "packing"``."""
    sections = {s: dict(vars(getattr(world, s))) for s in WORLD_SECTIONS}
    for dotted, value in (overrides or {}).items():
        section, _, field = dotted.partition(".")
        if section not in WORLD_SECTIONS or field not in SCHEMA[section]:
            raise ScenarioError(f"{dotted}: not a sample field (sections: {', '.join(WORLD_SECTIONS)})")
        sections[section][field] = _value(value, SCHEMA[section][field], f"{name}: [{section}] {field}")
    where = _Locator("", f"world {name!r}")
    for section in WORLD_SECTIONS:
        _check_section(sections[section], section, where, None)
    prepared = world.prepared_contact if world.prepared_contact is not None else SimpleNamespace(**vars(world.contact))
    return WorldConfig(name=name, seed=seed, **{s: SimpleNamespace(**sections[s]) for s in WORLD_SECTIONS}, prepared_contact=prepared)
