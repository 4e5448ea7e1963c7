"""warpdem: polyhedral discrete element compaction of sand on NVIDIA Warp.

Public API::

    import warpdem
    config = warpdem.load_scenario("scenarios/cup_ci.toml")
    result = warpdem.run_scenario(config, device="cpu")
    result.curves["porosity_percent"]

Lower level: ``SceneBuilder`` -> (``Model``, ``Data``) -> ``Simulation``.
"""
import warp as wp

wp.config.log_level = wp.LOG_WARNING

__version__ = "0.1.0"
