"""New bodies put into grain rows between steps (breakage puts a fragment in its parent's row
and appends the other).

The host uploads the new bodies' rows, state and grain-table columns in two arrays; these
kernels scatter them into the state arrays and the grain table and drop the contact histories
that involve them. Why so few uploads: on a GPU each costs tens of microseconds of host time,
and a check's cuts made about 40 of them (the grain table's columns, each body array, the
appended rows; 4.3 of the paper's cup's 29.8 profiled breaker seconds on an H200, twelfth
session).
"""
import warp as wp

from .precision import quat, scalar, vec3
from .tables import GrainTable


# Columns of put_grains' inputs (Simulation._write_puts builds them). ids_in, 4: the row, world,
# shape, and 1 if the body replaces one (the others' contacts with it are dropped). values_in,
# 25: pos 3, quat 4 (x, y, z, w), vel 3, omega 3, angular momentum 3, then scale, mass, inertia 3,
# bound radius, equivalent radius (GrainTable's SI units), mass scale, moment scale.


@wp.kernel
def put_grains(
    # Data in:
    ids_in: wp.array2d(dtype=wp.int32),  # [body, 4]
    values_in: wp.array2d(dtype=scalar),  # [body, 25]
    # Model out:
    grains: GrainTable,  # [row] its columns
    # Data out:
    pos_out: wp.array(dtype=vec3),  # [row]
    quat_out: wp.array(dtype=quat),
    vel_out: wp.array(dtype=vec3),
    omega_out: wp.array(dtype=vec3),
    angular_momentum_out: wp.array(dtype=vec3),
    wall_shear_out: wp.array2d(dtype=vec3),  # [row, wall]: a new body starts without wall history
    wall_roll_out: wp.array2d(dtype=vec3),
    count_a_out: wp.array(dtype=wp.int32),  # [row] both contact tables: a new body starts without contacts
    count_b_out: wp.array(dtype=wp.int32),
    replaced_out: wp.array(dtype=wp.int32),  # [row] 1 where a body replaced one (forget_contacts reads it)
):
    t = wp.tid()
    i = ids_in[t, 0]
    v = values_in
    pos_out[i] = vec3(v[t, 0], v[t, 1], v[t, 2])
    quat_out[i] = quat(v[t, 3], v[t, 4], v[t, 5], v[t, 6])
    vel_out[i] = vec3(v[t, 7], v[t, 8], v[t, 9])
    omega_out[i] = vec3(v[t, 10], v[t, 11], v[t, 12])
    angular_momentum_out[i] = vec3(v[t, 13], v[t, 14], v[t, 15])
    grains.world[i] = ids_in[t, 1]
    grains.shape[i] = ids_in[t, 2]
    grains.scale[i] = v[t, 16]
    grains.mass[i] = v[t, 17]
    grains.inertia[i] = vec3(v[t, 18], v[t, 19], v[t, 20])
    grains.bound_radius[i] = v[t, 21]
    grains.equiv_radius[i] = v[t, 22]
    grains.mass_scale[i] = v[t, 23]
    grains.moment_scale[i] = v[t, 24]
    zero = vec3(scalar(0.0), scalar(0.0), scalar(0.0))
    for w in range(wall_shear_out.shape[1]):
        wall_shear_out[i, w] = zero
        wall_roll_out[i, w] = zero
    count_a_out[i] = 0
    count_b_out[i] = 0
    if ids_in[t, 3] != 0:
        replaced_out[i] = 1


@wp.kernel
def forget_contacts(
    # Data in:
    replaced_in: wp.array(dtype=wp.int32),  # [row] 1 where a new body replaced one (put_grains)
    # Data in and out:
    partner: wp.array2d(dtype=wp.int32),  # a contact table's [row, slot]
    partner_count: wp.array(dtype=wp.int32),
):
    """One thread per (row, slot): the other rows' entries for a replaced row become -1 (not
    touching: the pair's next contact starts from zero shear, as in PFC when a ball is
    replaced); the replaced row's own list ``put_grains`` emptied. Only the slots below a row's
    count are ever read."""
    i, k = wp.tid()
    if replaced_in[i] != 0:
        return
    if k < partner_count[i]:
        j = partner[i, k]
        if j >= 0 and replaced_in[j] != 0:
            partner[i, k] = -1
