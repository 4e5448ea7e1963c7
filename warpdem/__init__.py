"""warpdem: polyhedral discrete element compaction of sand on NVIDIA Warp.

Public API::

    import warpdem
    scenario = warpdem.load_scenario("scenarios/cup_ci.toml")
    result = warpdem.run_scenario(scenario, device="cpu")
    result.world(0)["porosity_percent"]

Lower level: ``warpdem.scene.SceneBuilder`` -> (``Model``, ``Data``) ->
``warpdem.simulation.Simulation``.
"""
import warp as wp

wp.config.log_level = wp.LOG_WARNING

__version__ = "0.1.0"

from .api import default_device, run_scenario  # noqa: E402
from .scenario import ScenarioError, load_scenario, parse_scenario  # noqa: E402

__all__ = ["default_device", "run_scenario", "load_scenario", "parse_scenario", "ScenarioError", "__version__"]
