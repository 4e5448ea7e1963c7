"""Per-world end of step: wall reactions into stress sums, platen motion and servo, clocks."""
import warp as wp

from .precision import scalar, vec3
from .tables import PlatenTable, WallTable, WorldTable


@wp.kernel
def end_step(
    # Model:
    worlds: WorldTable,
    platens: PlatenTable,
    # Data in and out:
    walls: WallTable,
    wall_force: wp.array2d(dtype=vec3),
    world_kinetic: wp.array(dtype=scalar),
    # Data out:
    platen_force_sum_out: wp.array(dtype=scalar),
    bottom_force_sum_out: wp.array(dtype=scalar),
    sample_count_out: wp.array(dtype=wp.int32),
    kinetic_last_out: wp.array(dtype=scalar),
    wall_force_last_out: wp.array2d(dtype=vec3),
    time_out: wp.array(dtype=scalar),
):
    w = wp.tid()
    dt = worlds.dt[w]
    top = platens.wall[w]
    bottom = platens.bottom_wall[w]
    # Grains push the platen up (+z) and the bottom plate down.
    platen_force = wall_force[w, top][2]
    bottom_force = -wall_force[w, bottom][2]
    platen_force_sum_out[w] += platen_force
    bottom_force_sum_out[w] += bottom_force
    sample_count_out[w] += 1
    if platens.servo_on[w] == 1:
        error = platen_force / platens.area[w] - platens.servo_target[w]
        speed = wp.clamp(platens.servo_gain[w] * error, -platens.servo_max_speed[w], platens.servo_max_speed[w])
        walls.velocity[w, top] = vec3(scalar(0.0), scalar(0.0), speed)
    walls.point[w, top] = walls.point[w, top] + walls.velocity[w, top] * dt
    for k in range(worlds.wall_count[w]):
        wall_force_last_out[w, k] = wall_force[w, k]
        wall_force[w, k] = vec3(scalar(0.0), scalar(0.0), scalar(0.0))
    kinetic_last_out[w] = world_kinetic[w]
    world_kinetic[w] = scalar(0.0)
    time_out[w] += dt
