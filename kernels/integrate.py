"""Time integration of rigid grains.

Translation: symplectic Euler (leapfrog). Rotation: the world-frame angular momentum L is the
state (so torque-free motion conserves it to round-off); the angular velocity is
omega = R I^-1 R^T L, and the orientation is advanced by the exact rotation of the midpoint
angular velocity (second order, keeps the quaternion unit).
"""
import warp as wp

from .neighbours import prepare_next_step
from .precision import quat, scalar, vec3
from .tables import EMPTY_ROW, GrainTable, WorldTable


@wp.func
def angular_velocity(q: quat, angular_momentum: vec3, inertia: vec3):
    """World-frame omega of a body with principal moments ``inertia`` at orientation q."""
    l_body = wp.quat_rotate_inv(q, angular_momentum)
    w_body = vec3(l_body[0] / inertia[0], l_body[1] / inertia[1], l_body[2] / inertia[2])
    return wp.quat_rotate(q, w_body)


@wp.func
def rotate_by(q: quat, omega: vec3, h: scalar):
    """Orientation after turning at world-frame ``omega`` for time ``h``: ``q`` itself for
    h = 0 (a frozen world), where a turn of angle 0 would still round its last bits."""
    speed = wp.length(omega)
    result = q
    if speed > scalar(0.0) and h != scalar(0.0):
        turn = wp.quat_from_axis_angle(omega / speed, speed * h)
        result = wp.normalize(turn * q)
    return result


@wp.func
def local_damping(f: vec3, v: vec3, alpha: scalar):
    """PFC local damping: each component reduced by alpha |f| against the velocity's sign."""
    out = f
    for c in range(3):
        out[c] = f[c] - alpha * wp.abs(f[c]) * wp.sign(v[c])
    return out


@wp.kernel
def integrate(
    # Model:
    grains: GrainTable,
    worlds: WorldTable,
    half_skin: scalar,
    # Data in:
    force_in: wp.array(dtype=vec3),
    torque_in: wp.array(dtype=vec3),
    rebuild_pos_in: wp.array(dtype=vec3),
    read_partner_in: wp.array2d(dtype=wp.int32),  # the contact table this step read, which the next one writes
    read_shear_in: wp.array2d(dtype=vec3),
    read_roll_in: wp.array2d(dtype=vec3),
    # Data in and out:
    pos: wp.array(dtype=vec3),
    vel: wp.array(dtype=vec3),
    orientation: wp.array(dtype=quat),
    angular_momentum: wp.array(dtype=vec3),
    omega: wp.array(dtype=vec3),  # the last step's, for the local damping of the torque
    read_count: wp.array(dtype=wp.int32),  # cleared for the next step's candidates (kept in a frozen world)
    # Data out:
    world_kinetic_out: wp.array(dtype=scalar),
    written_partner_out: wp.array2d(dtype=wp.int32),  # the table this step wrote: a frozen world's rows carried over
    written_shear_out: wp.array2d(dtype=vec3),
    written_roll_out: wp.array2d(dtype=vec3),
    written_count_out: wp.array(dtype=wp.int32),
    touching_count_out: wp.array(dtype=wp.int32),
    rebuild_next_out: wp.array(dtype=wp.int32),
):
    """A step of every grain's motion, then its part of the next step (a launch fewer than
    a kernel of its own: ``neighbours.prepare_next_step``)."""
    i = wp.tid()
    world = grains.world[i]
    if world == EMPTY_ROW:
        prepare_next_step(i, half_skin, False, pos, rebuild_pos_in, read_partner_in, read_shear_in, read_roll_in, read_count,
                          written_partner_out, written_shear_out, written_roll_out, written_count_out, touching_count_out, rebuild_next_out)
        return
    mat = worlds.material[world]
    dt = worlds.dt[world]
    mass = grains.mass[i] * (mat.density_scale * grains.mass_scale[i])
    moment_factor = mat.density_scale * grains.moment_scale[i]  # types.moment_factors
    inertia = grains.inertia[i] * moment_factor
    f = force_in[i]
    t = torque_in[i]
    if mat.local_damping > scalar(0.0):
        f = local_damping(f, vel[i], mat.local_damping)
        t = local_damping(t, omega[i], mat.local_damping)
    v = vel[i] + f * (dt / mass)
    vel[i] = v
    pos[i] = pos[i] + v * dt
    ang = angular_momentum[i] + t * dt
    angular_momentum[i] = ang
    q = orientation[i]
    w_start = angular_velocity(q, ang, inertia)
    w_mid = angular_velocity(rotate_by(q, w_start, scalar(0.5) * dt), ang, inertia)
    q_new = rotate_by(q, w_mid, dt)
    orientation[i] = q_new
    w_new = angular_velocity(q_new, ang, inertia)
    if dt == scalar(0.0):
        # a frozen world keeps its angular velocity bitwise: a body put with omega (a cut, a
        # restored state) has L = R I R^T omega from the host, which R I^-1 R^T L only rounds back
        w_new = omega[i]
    omega[i] = w_new
    kinetic = scalar(0.5) * (grains.mass[i] * wp.dot(v, v) + wp.dot(w_new, ang) / moment_factor)
    wp.atomic_add(world_kinetic_out, world, kinetic)
    prepare_next_step(i, half_skin, dt == scalar(0.0), pos, rebuild_pos_in, read_partner_in, read_shear_in, read_roll_in, read_count,
                      written_partner_out, written_shear_out, written_roll_out, written_count_out, touching_count_out, rebuild_next_out)
