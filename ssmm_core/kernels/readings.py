"""The plant outputs read from a derivative's evaluation (compiled): pose, rates, the joints,
the contact forces per contact set and the IMU (``ssmm_core.components.plant``'s outputs kernel
evaluates the derivative, then calls :func:`plant_readings`).

A part (``PART``: compiled once, spliced into its callers at link time, no call at run time),
so that ``ssmm build`` compiles it in its shared worker while the plant's worker compiles the
steps (:mod:`.ahead`). Its callers' numba caches key on their own files: after editing this
file, delete the compile caches (``find ssmm_core -name '*.nb[ic]' -delete``).
"""
from __future__ import annotations

import math

from numba import njit

from .buffers import JIT, PART

#: the output groups :func:`plant_readings` writes, in the order of its ``starts`` argument
#: (each group's first slot; the groups' rows: ``plant.OUTPUT_GROUPS``)
READING_GROUPS = ("quaternion", "position", "rpy", "omega", "velocity", "omega_world", "velocity_world",
                  "wheel_joint", "arm_joint", "wheel_force", "contact", "base_force", "tip_force",
                  "imu_force", "imu")


@njit(inline="always", **JIT)
def _rotate(E, v0, v1, v2, transpose, k):
    """Component k of E^T v (``transpose``) or of E v. Spliced into its caller: a called
    function was compiled once per kind of vector and literal ``transpose`` and ``k`` (~0.3 s
    each)."""
    if transpose:
        return E[0, k] * v0 + E[1, k] * v1 + E[2, k] * v2
    return E[k, 0] * v0 + E[k, 1] * v1 + E[k, 2] * v2


@njit(**PART)
def plant_readings(tree, work, y, ydot, q_index, qd_index, n_wheels, ranges, imu_site, starts, out):
    """The plant outputs at the state ``y`` into ``out`` (slots: ``plant.output_table``), read
    from a derivative's evaluation there: ``work`` its kinematics and contact forces, ``ydot``
    its rates (the accelerometer's base acceleration). ``q_index``, ``qd_index`` (int64): the
    state indices of the wheel joints' and then the arm joints' angles and rates, ``n_wheels``
    of them wheels; ``ranges`` (k, 2) int64: the contact points [first, end) of each wheel's
    contact set, then the base's, then the arm tip's; ``imu_site`` (3,): the IMU's position in
    F1 (m); ``starts``: the first slot of each group of :data:`READING_GROUPS`, in that order.
    Angles in rad, forces in N, rates in rad/s and m/s, the accelerometer in m/s^2 (F1)."""
    (quaternion, position, rpy, omega_b, velocity_b, omega_w, velocity_w, wheel_joint, arm_joint,
     wheel_force, contact, base_force, tip_force, imu_force, imu) = starts
    gravity = tree.gravity
    E = work.E0[0]
    omega, vel = y[7:10], y[10:13]
    for k in range(4):
        out[quaternion + k] = y[k]
    # roll-pitch-yaw of the body-to-world rotation R = E^T (spatial.rpy_from_E)
    roll = math.atan2(E[1, 2], E[2, 2])
    pitch = -math.asin(min(1.0, max(-1.0, E[0, 2])))
    out[rpy], out[rpy + 1], out[rpy + 2] = roll, pitch, math.atan2(E[0, 1], E[0, 0])
    for k in range(3):
        out[position + k] = y[4 + k]
        out[omega_b + k] = omega[k]
        out[velocity_b + k] = vel[k]
        out[omega_w + k] = _rotate(E, omega[0], omega[1], omega[2], True, k)
        out[velocity_w + k] = _rotate(E, vel[0], vel[1], vel[2], True, k)
    for n in range(q_index.shape[0]):  # wheel joints, then arm joints: (angle, rate) each
        i = wheel_joint + 2 * n if n < n_wheels else arm_joint + 2 * (n - n_wheels)
        out[i] = y[q_index[n]]
        out[i + 1] = y[qd_index[n]]
    total, active = 0.0, 0
    for c in range(work.cp_normal.shape[0]):
        total += work.cp_normal[c]
        active += work.cp_state[c] > 0
    out[contact], out[contact + 1] = total, active
    for s in range(ranges.shape[0]):  # the wheels' contact sets, then the base's, the arm tip's
        f0 = f1 = f2 = normal = 0.0  # scalars: an array here was an allocation per call
        for c in range(ranges[s, 0], ranges[s, 1]):
            normal += work.cp_normal[c]
            f0 += work.cp_force[c, 0]
            f1 += work.cp_force[c, 1]
            f2 += work.cp_force[c, 2]
        if s < n_wheels:
            i = wheel_force + 3 * s
            out[i] = normal
            out[i + 1] = E[0, 0] * f0 + E[0, 1] * f1 + E[0, 2] * f2  # _rotate(E, f0, f1, f2, False, k)
            out[i + 2] = E[1, 0] * f0 + E[1, 1] * f1 + E[1, 2] * f2
        else:
            i = base_force if s == n_wheels else tip_force
            out[i], out[i + 1], out[i + 2] = f0, f1, f2
    # accelerometer: classical acceleration of the IMU site minus gravity, in F1 (the F1 origin's,
    # plus alpha x r + omega x (omega x r) at a site r off it)
    c0 = omega[1] * vel[2] - omega[2] * vel[1]
    c1 = omega[2] * vel[0] - omega[0] * vel[2]
    c2 = omega[0] * vel[1] - omega[1] * vel[0]
    r = imu_site
    if r[0] != 0.0 or r[1] != 0.0 or r[2] != 0.0:
        w0, w1, w2 = omega[1] * r[2] - omega[2] * r[1], omega[2] * r[0] - omega[0] * r[2], \
            omega[0] * r[1] - omega[1] * r[0]  # omega x r
        c0 += ydot[8] * r[2] - ydot[9] * r[1] + omega[1] * w2 - omega[2] * w1
        c1 += ydot[9] * r[0] - ydot[7] * r[2] + omega[2] * w0 - omega[0] * w2
        c2 += ydot[7] * r[1] - ydot[8] * r[0] + omega[0] * w1 - omega[1] * w0
    g0, g1, g2 = gravity[0], gravity[1], gravity[2]
    out[imu_force] = ydot[10] + c0 - _rotate(E, g0, g1, g2, False, 0)
    out[imu_force + 1] = ydot[11] + c1 - _rotate(E, g0, g1, g2, False, 1)
    out[imu_force + 2] = ydot[12] + c2 - _rotate(E, g0, g1, g2, False, 2)
    out[imu], out[imu + 1], out[imu + 2] = omega[2], roll, pitch
