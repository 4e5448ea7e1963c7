"""A pair's narrow phase split over several threads (forces.pair_contact_parts, then
pair_contacts), as a GPU does for a small system, gives bitwise the steps of one thread a pair."""
import numpy as np
import pytest
import warp as wp
from helpers import make_sim

from warpdem.kernels import forces
from warpdem.packing import random_orientations
from warpdem.shapes import sand_grain_shape
from warpdem.simulation import Simulation, automatic_narrow_phase_precision, automatic_pair_parts, default_point_ranges

DEVICES = ["cpu"] + (["cuda:0"] if wp.get_cuda_device_count() > 0 else [])


def _pressed_cluster(pair_parts: int, device: str, point_ranges: int | None = 8, precision: str = "float64") -> Simulation:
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
    return Simulation(sim.model, sim.data, sim.dt_safety, pair_parts=pair_parts, point_ranges=point_ranges,
                      narrow_phase_precision=precision)


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("device", DEVICES)
def test_pairs_split_in_parts_step_as_one_thread_a_pair(device, precision):
    """The points in 8 ranges (as on CUDA), 2, 4 and 8 threads a pair against one, 200 steps of
    the cluster: the same contacts, and the same forces and positions in every bit, so that a
    world's run does not depend on how many grains share its state; with the narrow phase in
    float64 and in float32."""
    one = _pressed_cluster(1, device, precision=precision)
    splits = [_pressed_cluster(parts, device, precision=precision) for parts in (2, 4, 8)]
    assert forces.pair_contact_parts.key not in {launch.kernel.key for launch in one._step_launches(0)}
    assert all({forces.pair_contact_parts.key, forces.pair_contact_law.key} <= {launch.kernel.key for launch in s._step_launches(0)}
               for s in splits)
    for _ in range(4):
        for sim in (one, *splits):
            sim.step(50)
        assert one.data.pair_count.numpy()[0] > 40
        for split in splits:
            np.testing.assert_array_equal(split.data.force.numpy()[:27], one.data.force.numpy()[:27])
            np.testing.assert_array_equal(split.positions(), one.positions())
    assert np.abs(one.velocities()).max() > 1e-3  # the grains did push apart


def test_pair_parts_must_divide_the_point_ranges():
    with pytest.raises(ValueError, match="pair_parts must divide the 8 point ranges"):
        _pressed_cluster(3, "cpu")


def test_the_narrow_phase_precision_is_float64_or_float32():
    with pytest.raises(ValueError, match="narrow_phase_precision must be one of float64, float32 or None \\(automatic\\), not 'float16'"):
        _pressed_cluster(1, "cpu", precision="float16")
    assert automatic_narrow_phase_precision("cpu") == "float64"
    if "cuda:0" in DEVICES:
        assert automatic_narrow_phase_precision("cuda:0") == "float32"
    assert _pressed_cluster(1, "cpu", precision=None).narrow_phase_precision == "float64"


def test_the_cpu_takes_a_pair_in_one_thread_and_one_loop():
    sim = _pressed_cluster(None, "cpu", point_ranges=None)
    assert sim.point_ranges == 1 and sim.pair_parts == 1 and sim.data.contact_parts.size == 0
    assert automatic_pair_parts("cpu", 100, 8) == 1


@pytest.mark.skipif(wp.get_cuda_device_count() == 0, reason="needs CUDA")
def test_automatic_parts_fill_a_gpu_only_for_small_systems():
    assert default_point_ranges("cuda:0") == 8
    assert automatic_pair_parts("cuda:0", 1_000, 8) == 8
    assert automatic_pair_parts("cuda:0", 6_000, 8) == 4
    assert automatic_pair_parts("cuda:0", 1_000_000, 8) == 1
