"""Recorded steps: replaying a check interval as Warp graphs gives bitwise the same run as
launching every kernel of every step, through breakage (new grains and shapes, written into the
arrays a recording holds, or into new ones when they grow), contact-slot growth and a material
change (new arrays: recorded again)."""
import dataclasses

import numpy as np
import pytest
import warp as wp
from helpers import TINY_CUP

from warpdem.compaction import run_compaction
from warpdem.sample import build_simulation
from warpdem.scenario import parse_scenario
from warpdem.simulation import GRAPH_STEPS

DEVICES = ["cpu"] + (["cuda:0"] if wp.get_cuda_device_count() > 0 else [])

# weak grains, so that several are cut between the recorded levels; rolling resistance on,
# so that its moment history is part of what is replayed
BREAKING = ["breakage.enabled=true", "breakage.sigma_lim0_MPa=3", "breakage.min_fragment_diameter_mm=0.3",
            "contact.rolling_friction=0.2", "run.contact_slots=4"]


def _run(graphs: str):
    scenario = parse_scenario(TINY_CUP, "tiny.toml", BREAKING + [f'run.graphs="{graphs}"'])
    sim = build_simulation(scenario, "cpu")
    assert sim.graphs == (graphs == "cpu")
    result = run_compaction(sim, scenario)
    return sim, result


def test_replayed_steps_equal_launched_steps():
    (launched, a), (replayed, b) = _run("off"), _run("cpu")
    assert a.info["breakage_events"] > 0 and launched.data.contacts[0].partner.shape[1] > 4  # both replacements happened
    for column in a.curves:
        np.testing.assert_array_equal(b.curves[column], a.curves[column], err_msg=column)
    np.testing.assert_array_equal(replayed.positions(), launched.positions())
    np.testing.assert_array_equal(replayed.angular_momenta(), launched.angular_momenta())


def test_a_new_material_is_replayed():
    """Grains falling onto each other, then a new contact law: the replay uses the new one."""
    scenario = parse_scenario(TINY_CUP, "tiny.toml")

    def fall(graphs: bool, change: bool):
        sim = build_simulation(scenario, "cpu")
        sim.graphs = graphs
        sim.set_gravity(0, (0.0, 0.0, -200.0))
        sim.step(1000)
        if change:
            sim.set_material(0, dataclasses.replace(sim.model.materials[0], pp_friction=0.05, damping_ratio=0.05))
        sim.step(1000)
        return sim

    launched, replayed, unchanged = fall(False, True), fall(True, True), fall(True, False)
    assert (launched.data.contacts[0].count.numpy() > 0).any()
    np.testing.assert_array_equal(replayed.positions(), launched.positions())
    assert not np.array_equal(unchanged.positions(), launched.positions())  # the change did act


def test_intervals_that_are_not_whole_recordings_are_replayed():
    """Intervals of 25 and 7 steps are replayed as graphs of GRAPH_STEPS steps and a graph of the
    rest, whose first step may read either contact table: bitwise the launched steps."""
    scenario = parse_scenario(TINY_CUP, "tiny.toml")

    def fall(graphs: bool):
        sim = build_simulation(scenario, "cpu")
        sim.graphs = graphs
        sim.set_gravity(0, (0.0, 0.0, -200.0))
        for steps in (25, 7, 25, 7, 1000):
            sim.step(steps)
        return sim

    launched, replayed = fall(False), fall(True)
    assert {steps for steps, _ in replayed._graphs} == {GRAPH_STEPS, 5, 7}
    assert (launched.data.contacts[0].count.numpy() > 0).any()
    np.testing.assert_array_equal(replayed.positions(), launched.positions())
    np.testing.assert_array_equal(replayed.angular_momenta(), launched.angular_momenta())


@pytest.mark.parametrize("device", DEVICES)
def test_recordings_are_kept_when_grains_are_replaced_and_added_within_capacity(device):
    """A breakage check's changes (a body replaced, one appended) that fit the rows' capacity
    keep the recorded steps: the kernels run over every row and the tables are written in
    place. Replayed, the run is bitwise the launched one, and both are bitwise a run whose
    launches and recordings are all made anew after the change (stale arrays would differ)."""
    from helpers import make_sim

    from warpdem.scene import grain_table, shape_table
    from warpdem.shapes import box_shape, sphere_shape

    cube = box_shape([1, 1, 1])
    lineage = (np.array([0]), np.array([0]), np.array([1]))

    def run(graphs: bool, anew: bool = False):
        # a stack of three cubes on the floor, each pressing on the one below
        sim = make_sim([(cube, 1e-3, (0.1e-3 * k, 0.0, 0.5e-3 + k * (1e-3 - 1e-7)), None, (0, 0, 0), (0, 0, 0)) for k in range(3)],
                       gravity=(0, 0, -981.0), dt_safety=0.2, device=device)
        sim.graphs = graphs
        (sphere,) = sim.add_shapes([sphere_shape(1)])
        sim.step(3 * GRAPH_STEPS)
        sim.add_grains(0, sphere, 0.4e-3, [(0.2, 0.0, 0.5e-3)], [(0, 0, 0, 1)])  # more rows: new arrays
        sim.step(3 * GRAPH_STEPS)
        kept, capacity, recordings = dict(sim._graphs), sim.model.capacity, sim.recordings
        with sim.grain_changes():
            sim.replace_grains([1], sphere, 0.957e-3, [sim.positions()[1]], [(0, 0, 0, 1)], [(0, 0, 0)], [(0, 0, 0)], lineage)
            sim.add_grains(0, sphere, 0.4e-3, [(0.3, 0.0, 0.5e-3)], [(0, 0, 0, 1)])
        assert sim.model.capacity == capacity
        if anew:  # the device tables built again from the host rows, every launch packed and recorded anew
            m = sim.model
            m.grain_table = grain_table(m.grain_rows, m.capacity, m.device)
            m.shape_table = shape_table(m.shape_rows, m.device)
            sim._refresh_views()
        sim.step(10 * GRAPH_STEPS)  # the replaced body still touches the cubes below and above
        return sim, kept, recordings

    (launched, _, _), (replayed, kept, recordings), (anew, _, _) = run(False), run(True), run(True, anew=True)
    assert kept and all(replayed._graphs[key] is graph for key, graph in kept.items())
    assert replayed.recordings == recordings
    assert (launched.data.contacts[launched.data.step % 2].count.numpy() > 0).any()
    for sim in (launched, replayed):
        np.testing.assert_array_equal(sim.positions(), anew.positions())
        np.testing.assert_array_equal(sim.angular_momenta(), anew.angular_momenta())
