"""Worlds that share one deposition (``[deposition] share``) and each load a copy of it."""
import dataclasses

import numpy as np

from helpers import TINY_CUP
from warpdem.api import run_scenario
from warpdem.compaction import DepositCache, deposition_groups
from warpdem.scenario import derive_world, parse_scenario

SMALL_CUP = TINY_CUP.replace("count = 40", "count = 20")


def test_groups_follow_the_share_mode():
    """identical: same seed and every deposition-relevant section; packing: contact may differ;
    none: each alone. Breakage settings never split a group (breakage acts only in loading)."""
    base = parse_scenario(TINY_CUP).worlds[0]

    def worlds(mode):
        share = {"deposition.share": mode}
        return [derive_world(base, "a", 1, share), derive_world(base, "b", 1, {**share, "breakage.enabled": True}),
                derive_world(base, "c", 2, share), derive_world(base, "d", 1, {**share, "contact.wall_friction": 0.3}),
                derive_world(base, "e", 1, {**share, "grains.count": 30})]

    assert deposition_groups(worlds("identical")) == [[0, 1], [2], [3], [4]]
    assert deposition_groups(worlds("packing")) == [[0, 1, 3], [2], [4]]
    assert deposition_groups(worlds("none")) == [[0], [1], [2], [3], [4]]


def _sorted_curves(result):
    c = result.curves
    order = np.lexsort((c["stress_MPa"], c["world"]))
    return {k: v[order] for k, v in c.items() if k != "step"}  # steps count from each stage's start


def test_a_shared_deposit_loads_exactly_as_its_own():
    """Worlds a and b (same seed and contact law, b with breakage) share a's deposit, d (wall
    friction 0.3) loads it too in packing mode, c (another seed) deposits alone: a, b and c give
    curves equal to the last bit to those of the run where every world deposits itself, and d
    starts loading from a's deposit at a's time. e is a perturbed replica of a (its grains
    displaced by 1e-6 of their radius when loading starts): it loads a's deposit too, and
    follows another path, close to a's."""
    scenario = parse_scenario(SMALL_CUP)
    base = scenario.worlds[0]

    def run(mode):
        share = {"deposition.share": mode}
        worlds = [derive_world(base, "a", 1, share), derive_world(base, "b", 1, {**share, "breakage.enabled": True}),
                  derive_world(base, "c", 2, share), derive_world(base, "d", 1, {**share, "contact.wall_friction": 0.3}),
                  derive_world(base, "e", 1, {**share, "loading.perturbation_seed": 1})]
        return run_scenario(dataclasses.replace(scenario, worlds=worlds), device="cpu")

    alone, shared = run("none"), run("packing")
    info = shared.info["worlds"]
    assert [w["deposited_as"] for w in info] == ["a", "a", "c", "a", "a"]
    assert [w["deposited_as"] for w in alone.info["worlds"]] == [None] * 5
    assert info[3]["deposition_time_s"] == info[0]["deposition_time_s"]
    own, copied = _sorted_curves(alone), _sorted_curves(shared)
    keep = own["world"] < 3
    for column in own:
        np.testing.assert_array_equal(copied[column][copied["world"] < 3], own[column][keep], err_msg=column)
    d_alone = alone.world(3)["porosity_percent"]
    d_shared = shared.world(3)["porosity_percent"]
    assert not np.array_equal(d_alone[: len(d_shared)], d_shared[: len(d_alone)])  # its own deposit differs
    a, e = shared.world(0)["porosity_percent"], shared.world(4)["porosity_percent"]
    assert not np.array_equal(a, e) and abs(a[0] - e[0]) < 0.5, (a, e)


def test_a_cached_deposit_serves_a_later_run():
    """A DepositCache keeps every deposit a run makes (a world sharing with none included); a
    later run of a world with the same deposition key loads it without depositing and gives
    the same curves to the last bit; a world of another seed still deposits itself."""
    scenario = parse_scenario(SMALL_CUP)
    base = scenario.worlds[0]
    cache = DepositCache()
    packing = {"deposition.share": "packing"}
    first = run_scenario(dataclasses.replace(scenario, worlds=[derive_world(base, "a", 1, packing)]), device="cpu", deposits=cache)
    assert len(cache.made) == 1
    again = [derive_world(base, "a-again", 1, packing), derive_world(base, "c", 2, packing)]
    second = run_scenario(dataclasses.replace(scenario, worlds=again), device="cpu", deposits=cache)
    assert [w["deposited_as"] for w in second.info["worlds"]] == ["a", "c"]
    assert len(cache.made) == 2
    own, cached = _sorted_curves(first), _sorted_curves(second)
    for column in own:
        np.testing.assert_array_equal(cached[column][cached["world"] == 0], own[column], err_msg=column)


def test_a_derived_world_alone_deposits_with_the_contact_law_it_shares():
    """A world derived with wall friction 0.4 under share = "packing", run alone and without a
    cache, deposits with its parent's contact law as it does beside others or from a cache:
    the same curves to the last bit (alone, it deposited with its own friction: another
    packing; on examples/tiny_cup.toml 0.8 points of porosity apart at the first level).
    make_measurements.py's truth is such a world."""
    scenario = parse_scenario(SMALL_CUP)
    base = derive_world(scenario.worlds[0], "base", 1, {"deposition.share": "packing"})
    truth = derive_world(base, "truth", 1, {"contact.wall_friction": 0.4})
    assert truth.deposition_contact.wall_friction != truth.contact.wall_friction
    alone = run_scenario(dataclasses.replace(scenario, worlds=[truth]), device="cpu")
    cached = run_scenario(dataclasses.replace(scenario, worlds=[truth]), device="cpu", deposits=DepositCache())
    assert alone.info["worlds"][0]["deposited_as"] == cached.info["worlds"][0]["deposited_as"]
    for column, values in _sorted_curves(cached).items():
        np.testing.assert_array_equal(_sorted_curves(alone)[column], values, err_msg=column)
