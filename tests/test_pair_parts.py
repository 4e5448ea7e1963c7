"""A pair's narrow phase split over several threads (forces.pair_contact_parts, then
pair_contacts), as a GPU does for a small system, gives the steps of one thread a pair: the same
contacts and, to rounding, the same forces and motion."""
import numpy as np
import pytest
import warp as wp
from helpers import make_sim

from warpdem.kernels import forces
from warpdem.packing import random_orientations
from warpdem.shapes import sand_grain_shape
from warpdem.simulation import Simulation, automatic_pair_parts

DEVICES = ["cpu"] + (["cuda:0"] if wp.get_cuda_device_count() > 0 else [])


def _pressed_cluster(pair_parts: int, device: str) -> Simulation:
    """27 irregular grains of 1 mm on a jittered lattice 0.85 mm apart, at rest, no gravity:
    they overlap and push one another apart."""
    rng = np.random.default_rng(5)
    shapes = [sand_grain_shape(rng, elongation=0.75, flatness=0.65, angularity=a) for a in (0.3, 0.7)]
    lattice = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    pos = 0.85e-3 * lattice + rng.uniform(-0.05e-3, 0.05e-3, size=lattice.shape) + 0.01
    orientation = random_orientations(len(pos), rng)
    grains = [(shapes[k % 2], 1e-3 / shapes[k % 2].equivalent_diameter, tuple(pos[k]), tuple(orientation[k]), (0, 0, 0), (0, 0, 0))
              for k in range(len(pos))]
    sim = make_sim(grains, device=device)
    return Simulation(sim.model, sim.data, sim.dt_safety, pair_parts=pair_parts)


@pytest.mark.parametrize("device", DEVICES)
def test_pairs_split_in_parts_step_as_one_thread_a_pair(device):
    """Three parts a pair against one, 200 steps of the cluster: same contact count at every
    step checked, forces equal to 1e-12 of the largest, positions to 1e-15 m."""
    one, split = _pressed_cluster(1, device), _pressed_cluster(3, device)
    assert forces.pair_contact_parts.key in {launch.kernel.key for launch in split._step_launches(0)}
    assert forces.pair_contact_parts.key not in {launch.kernel.key for launch in one._step_launches(0)}
    for _ in range(4):
        one.step(50)
        split.step(50)
        assert one.data.pair_count.numpy()[0] == split.data.pair_count.numpy()[0] > 40
        force_one, force_split = one.data.force.numpy()[:27], split.data.force.numpy()[:27]
        np.testing.assert_allclose(force_split, force_one, rtol=0, atol=1e-12 * np.abs(force_one).max())
        np.testing.assert_allclose(split.positions(), one.positions(), rtol=0, atol=1e-15)
    assert np.abs(one.velocities()).max() > 1e-3  # the grains did push apart


def test_automatic_parts_fill_a_gpu_only_for_small_systems():
    assert automatic_pair_parts("cpu", 100) == 1
    if wp.get_cuda_device_count() > 0:
        assert automatic_pair_parts("cuda:0", 1_000) == 8
        assert automatic_pair_parts("cuda:0", 1_000_000) == 1
