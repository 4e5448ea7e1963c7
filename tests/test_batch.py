"""Variants spread over Dask workers give the same curves, in the same order, as one state."""
import numpy as np

from helpers import TINY_CUP
from warpdem.batch import close_client, local_client, run_variants
from warpdem.scenario import derive_world, parse_scenario


def test_dask_workers_match_one_state():
    """Five variants (seeds and wall friction) on a LocalCluster of 2 processes, dealt
    round-robin into two states: every variant's curves equal those of the single-state run to
    1e-12 (worlds do not interact), under the variant's own name and index."""
    scenario = parse_scenario(TINY_CUP)
    base = scenario.worlds[0]
    worlds = [derive_world(base, f"v{k}", 3 + k % 2, {"contact.wall_friction": 0.1 * k}) for k in range(5)]
    alone = run_variants(scenario, worlds)
    client = local_client(2)
    try:
        spread = run_variants(scenario, worlds, client=client)
    finally:
        close_client(client)
    assert spread.world_names == alone.world_names == [w.name for w in worlds]
    for k in range(5):
        a, b = alone.curves["world"] == k, spread.curves["world"] == k
        assert a.sum() >= 2
        for column in ("stress_MPa", "porosity_percent", "platen_height_mm"):
            np.testing.assert_allclose(spread.curves[column][b], alone.curves[column][a], rtol=1e-12, err_msg=f"{column} of v{k}")
