"""Per-world end of step: wall reactions into stress sums, platen motion and servo, clocks (and,
once, the neighbour list's hand-over and the next step's rebuild flag)."""
import warp as wp

from .neighbours import hand_over_rebuild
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
    wall_force_last: wp.array2d(dtype=vec3),
    # Data out:
    platen_force_sum_out: wp.array(dtype=scalar),
    bottom_force_sum_out: wp.array(dtype=scalar),
    sample_count_out: wp.array(dtype=wp.int32),
    kinetic_last_out: wp.array(dtype=scalar),
    time_out: wp.array(dtype=scalar),
    # Data in and out (the neighbour list's, once a step; see neighbours.hand_over_rebuild):
    rebuild: wp.array(dtype=wp.int32),
    rebuild_next: wp.array(dtype=wp.int32),
    neighbour_fill: wp.array(dtype=wp.int32),
    neighbour_builds: wp.array(dtype=wp.int32),
    neighbour_count: wp.array(dtype=wp.int32),
):
    w = wp.tid()
    if w == 0:
        hand_over_rebuild(rebuild, rebuild_next, neighbour_fill, neighbour_builds, neighbour_count)
    dt = worlds.dt[w]
    if dt == scalar(0.0):  # frozen: its grains' sums are not computed again; its walls bear what they bore
        for k in range(worlds.wall_count[w]):
            wall_force[w, k] = wall_force_last[w, k]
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
        wall_force_last[w, k] = wall_force[w, k]
        wall_force[w, k] = vec3(scalar(0.0), scalar(0.0), scalar(0.0))
    kinetic_last_out[w] = world_kinetic[w]
    world_kinetic[w] = scalar(0.0)
    time_out[w] += dt


# Columns of take_report's output, one row a world.
REPORT_COLUMNS = 6  # platen force sum N, bottom force sum N, steps summed, kinetic energy J, platen height m, time s


@wp.kernel
def take_report(
    # Model:
    platens: PlatenTable,
    walls: WallTable,
    # Data in:
    kinetic_last_in: wp.array(dtype=scalar),
    time_in: wp.array(dtype=scalar),
    # Data in and out:
    platen_force_sum: wp.array(dtype=scalar),
    bottom_force_sum: wp.array(dtype=scalar),
    sample_count: wp.array(dtype=wp.int32),
    # Data out:
    report_out: wp.array2d(dtype=scalar),  # [world, REPORT_COLUMNS]
):
    """An interval's sums and the state at its end in one array (one copy to the host, not
    seven), the sums reset for the next interval."""
    w = wp.tid()
    report_out[w, 0] = platen_force_sum[w]
    report_out[w, 1] = bottom_force_sum[w]
    report_out[w, 2] = scalar(sample_count[w])
    report_out[w, 3] = kinetic_last_in[w]
    report_out[w, 4] = walls.point[w, platens.wall[w]][2]
    report_out[w, 5] = time_in[w]
    platen_force_sum[w] = scalar(0.0)
    bottom_force_sum[w] = scalar(0.0)
    sample_count[w] = 0
