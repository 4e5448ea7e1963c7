"""From a scenario to a ready Simulation: shapes, grain sizes, initial lattice, worlds."""
from __future__ import annotations

import numpy as np

from .breakage import BreakageParams
from .packing import draw_diameters, lattice_positions, random_orientations
from .scenario import Scenario, ScenarioError, WorldConfig
from .scene import SceneBuilder
from .shapes import Shape, sphere_shape
from .simulation import Simulation
from .types import Container, MaterialParams

MM = 1e-3


def container_of(world: WorldConfig) -> Container:
    c = world.container
    return Container(kind=c.kind, height_m=c.height_mm * MM, diameter_m=c.diameter_mm * MM, size_x_m=c.size_x_mm * MM, size_y_m=c.size_y_mm * MM)


def material_of(world: WorldConfig) -> MaterialParams:
    c = world.contact
    return MaterialParams(
        pp_modulus_Pa=c.particle_modulus_GPa * 1e9,
        pw_modulus_Pa=c.wall_modulus_GPa * 1e9,
        stiffness_ratio=c.stiffness_ratio,
        pp_friction=c.friction,
        pw_friction=c.wall_friction,
        rolling_friction=c.rolling_friction,
        damping_ratio=c.damping_ratio,
        local_damping=c.local_damping,
        density_scale=world.loading.density_scale,
    )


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


def grain_template(world: WorldConfig) -> Shape:
    """Shape of unit equivalent diameter used by every grain of the world."""
    g = world.grains
    return sphere_shape(g.sphere_subdivisions, g.edge_points)


def build_simulation(scenario: Scenario, device: str | None = None) -> Simulation:
    """Every world of the scenario as grains on a loose lattice in its container, at rest."""
    builder = SceneBuilder()
    templates: dict[tuple, int] = {}
    for world in scenario.worlds:
        g = world.grains
        key = (g.shape, g.sphere_subdivisions, g.edge_points)
        if key not in templates:
            templates[key] = builder.add_shape(grain_template(world))
        template = builder.shape(templates[key])
        rng = np.random.default_rng(world.seed)
        container = container_of(world)
        w = builder.add_world(container, material_of(world), g.density_kg_m3, (0.0, 0.0, -world.deposition.gravity_m_s2))
        diameters = draw_diameters(
            g.count, rng, g.diameter_min_mm * MM, g.diameter_max_mm * MM, g.distribution,
            g.diameter_mean_mm * MM or None, g.diameter_std_mm * MM or None,
        )
        spacing = 2.0 * template.bound_radius * g.diameter_max_mm * MM * (1.0 + g.lattice_gap)
        try:
            pos = lattice_positions(container, g.count, spacing, rng)
        except ValueError as exc:
            raise ScenarioError(f"{scenario.path}: world {world.name!r}: {exc}") from None
        builder.add_grains(w, templates[key], diameters, pos, random_orientations(g.count, rng))
    model, data = builder.finalize(device, contact_slots=scenario.run.contact_slots)
    return Simulation(model, data, scenario.run.dt_safety)
