"""From a scenario to a ready Simulation: shapes, grain sizes, initial lattice, worlds."""
from __future__ import annotations

import numpy as np

from .breakage import BreakageParams
from .packing import draw_diameters, lattice_positions, random_orientations
from .scenario import Scenario, ScenarioError, WorldConfig
from .scene import SceneBuilder
from .shapes import Shape, load_grain_mesh, sand_grain_shapes, sphere_shape, with_face_points
from .simulation import Simulation
from .types import MATERIAL_FIELDS, Container, MaterialParams

MM = 1e-3


def container_of(world: WorldConfig) -> Container:
    c = world.container
    return Container(kind=c.kind, height_m=c.height_mm * MM, diameter_m=c.diameter_mm * MM, size_x_m=c.size_x_mm * MM, size_y_m=c.size_y_mm * MM)


def material_of(world: WorldConfig) -> MaterialParams:
    return MaterialParams(**{name: getattr(getattr(world, section), field) * to_si
                             for name, (section, field, to_si) in MATERIAL_FIELDS.items()})


def breakage_of(world: WorldConfig) -> BreakageParams:
    b = world.breakage
    return BreakageParams(
        enabled=b.enabled,
        sigma_lim0_Pa=b.sigma_lim0_MPa * 1e6,
        weibull_modulus=b.weibull_modulus,
        reference_diameter_m=b.reference_diameter_mm * MM,
        min_fragment_diameter_m=b.min_fragment_diameter_mm * MM,
        plane=b.plane,
        max_tries=b.max_tries,
        strength=b.strength,
        criterion=b.criterion,
        method=b.method,
        replacement_spheres=b.replacement_spheres,
        fatigue_time_s=b.fatigue_time_s,
        fatigue_exponent=b.fatigue_exponent,
    )


def grain_templates(world: WorldConfig) -> list[Shape]:
    """Shapes of unit equivalent diameter the world's grains take (each grain one, at random)."""
    g = world.grains
    if g.shape == "irregular":
        shapes = sand_grain_shapes(g.shape_variants, np.random.default_rng(g.shape_seed), g.elongation, g.flatness, g.angularity,
                                   g.edge_points)
    elif g.shape == "mesh":
        shapes = [load_grain_mesh(path, g.edge_points) for path in g.mesh_files]
    else:
        shapes = [sphere_shape(g.sphere_subdivisions, g.edge_points)]
    return [with_face_points(s) for s in shapes] if g.face_points else shapes


def template_key(world: WorldConfig) -> tuple:
    """The [grains] fields its templates depend on: worlds with equal keys share templates."""
    g = world.grains
    fields = {
        "sphere": ("sphere_subdivisions",),
        "irregular": ("elongation", "flatness", "angularity", "shape_variants", "shape_seed"),
        "mesh": ("mesh_files",),
    }[g.shape]
    return (g.shape, g.edge_points, g.face_points) + tuple(getattr(g, f) for f in fields)


def build_simulation(scenario: Scenario, device: str | None = None, placeholder_shapes: bool = False) -> Simulation:
    """Every world of the scenario as grains on a loose lattice in its container, at rest.
    ``placeholder_shapes``: icospheres for every template, for a Simulation whose shapes and
    grains a snapshot then replaces (no template built, no grain mesh file read: a copied run
    directory resumes where the mesh files are not)."""
    builder = SceneBuilder()
    templates: dict[tuple, list[int]] = {}
    for index, world in enumerate(scenario.worlds):
        g = world.grains
        key = ("placeholder",) if placeholder_shapes else template_key(world)
        if key not in templates:
            try:
                shapes = [sphere_shape(0)] if placeholder_shapes else grain_templates(world)
            except ValueError as exc:  # e.g. a grain mesh file that cannot be used; the message names it
                field = "mesh_files" if g.shape == "mesh" else "shape"
                raise ScenarioError(f"{scenario.path}: world {world.name!r}: [grains] {field}: {exc}") from None
            templates[key] = [builder.add_shape(s) for s in shapes]
        shape_ids = templates[key]
        bound_radius = max(builder.shape(i).bound_radius for i in shape_ids)
        rng = np.random.default_rng(world.seed)
        container = container_of(world)
        w = builder.add_world(container, material_of(world), g.density_kg_m3, (0.0, 0.0, -world.deposition.gravity_m_s2))
        diameters = draw_diameters(
            g.count, rng, g.diameter_min_mm * MM, g.diameter_max_mm * MM, g.distribution,
            g.diameter_mean_mm * MM or None, g.diameter_std_mm * MM or None,
        )
        # room for the largest grain of the bulkiest template in any orientation
        spacing = 2.0 * bound_radius * g.diameter_max_mm * MM * (1.0 + g.lattice_gap)
        try:
            pos = lattice_positions(container, g.count, spacing, rng)
        except ValueError as exc:
            c = world.container
            width = f"diameter_mm {c.diameter_mm:g}" if c.kind == "cylinder" else f"size_x_mm {c.size_x_mm:g}, size_y_mm {c.size_y_mm:g}"
            raise ScenarioError(f"{scenario.where('diameter_max_mm', 'grains', index)}: world {world.name!r}: {exc}: [grains]"
                                f" diameter_max_mm {g.diameter_max_mm:g} (with lattice_gap {g.lattice_gap:g}) does not fit"
                                f" [container] {width}") from None
        orientations = random_orientations(g.count, rng)
        # drawn last: a seed gives the same sizes, places and orientations whatever the templates
        template_of = rng.integers(len(shape_ids), size=g.count)
        for k, shape_id in enumerate(shape_ids):
            chosen = template_of == k
            if chosen.any():
                builder.add_grains(w, shape_id, diameters[chosen], pos[chosen], orientations[chosen])
    model, data = builder.finalize(device, contact_slots=scenario.run.contact_slots)
    graphs = scenario.run.graphs == "all" or (scenario.run.graphs == "cpu" and model.device == "cpu")
    return Simulation(model, data, scenario.run.dt_safety, graphs=graphs, neighbour_skin=scenario.run.neighbour_skin,
                      narrow_phase_precision=None if scenario.run.narrow_phase_precision == "automatic"
                      else scenario.run.narrow_phase_precision)
