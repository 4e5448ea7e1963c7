"""New bodies put into grain rows between steps (breakage puts a fragment in its parent's row).

The host uploads only the new bodies' rows and state; these kernels scatter them into the state
arrays and drop the contact histories that involve them. Why not a host copy of each array: on
a GPU every copy to the host and back waits for the device, and a check's replacements made 28
of them (4.4 ms a check with cuts in the paper's cup on an H100, ninth session).
"""
import warp as wp

from .precision import quat, scalar, vec3


@wp.kernel
def put_bodies(
    # Data in:
    rows_in: wp.array(dtype=wp.int32),  # [body] row that takes it
    pos_in: wp.array(dtype=vec3),  # [body]
    quat_in: wp.array(dtype=quat),
    vel_in: wp.array(dtype=vec3),
    omega_in: wp.array(dtype=vec3),
    angular_momentum_in: wp.array(dtype=vec3),
    # Data out:
    pos_out: wp.array(dtype=vec3),  # [row]
    quat_out: wp.array(dtype=quat),
    vel_out: wp.array(dtype=vec3),
    omega_out: wp.array(dtype=vec3),
    angular_momentum_out: wp.array(dtype=vec3),
    wall_shear_out: wp.array2d(dtype=vec3),  # [row, wall]: a new body starts without wall history
    wall_roll_out: wp.array2d(dtype=vec3),
):
    t = wp.tid()
    i = rows_in[t]
    pos_out[i] = pos_in[t]
    quat_out[i] = quat_in[t]
    vel_out[i] = vel_in[t]
    omega_out[i] = omega_in[t]
    angular_momentum_out[i] = angular_momentum_in[t]
    zero = vec3(scalar(0.0), scalar(0.0), scalar(0.0))
    for w in range(wall_shear_out.shape[1]):
        wall_shear_out[i, w] = zero
        wall_roll_out[i, w] = zero


@wp.kernel
def mark_rows(
    # Data in:
    rows_in: wp.array(dtype=wp.int32),
    # Data out:
    marked_out: wp.array(dtype=wp.int32),  # [row] 1 where a row of rows_in
):
    marked_out[rows_in[wp.tid()]] = 1


@wp.kernel
def forget_contacts(
    # Data in:
    replaced_in: wp.array(dtype=wp.int32),  # [row] 1 where a new body was put (mark_rows)
    # Data in and out:
    partner: wp.array2d(dtype=wp.int32),  # a contact table's [row, slot]
    partner_count: wp.array(dtype=wp.int32),
):
    """One thread per (row, slot): a replaced row's list is emptied, and the other rows' entries
    for a replaced row become -1 (not touching: the pair's next contact starts from zero shear,
    as in PFC when a ball is replaced). Only the slots below a row's count are ever read."""
    i, k = wp.tid()
    if replaced_in[i] != 0:
        if k == 0:
            partner_count[i] = 0
        return
    if k < partner_count[i]:
        j = partner[i, k]
        if j >= 0 and replaced_in[j] != 0:
            partner[i, k] = -1
