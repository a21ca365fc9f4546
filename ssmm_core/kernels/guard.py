"""The divergence guard (compiled): after a step, the state checked against physical bounds
(the bounds and their derivation: :mod:`ssmm_core.engine.guard`).

The guard lives in a block of ``GUARD_SIZE`` floats of the simulator's float buffer (after its
tail, :func:`~.entry.guard_offset`): the bounds (written by Python), its running sums (the
energy reference, the work of the joint torques, the highest base height) and its verdict. A
step whose end state breaks a bound is refused like a non-finite one: the state and the sums
stay those of the last good state, and the verdict says which bound, by how much, where.

:func:`check`'s parts are inlined into the advance of :mod:`.entry`, whose numba cache keys on
``entry.py`` alone: after editing this file, delete the compile caches
(``find ssmm_core -name '*.nb[ic]' -delete``) or the old check keeps running.
"""
from __future__ import annotations

import math

from numba import njit

from .buffers import JIT
from .contact import _ground
from .poses import kinematics_contracted

#: the guard block: bounds (enabled, depth m, drive speed m/s, energy margin J, work fraction,
#: wheel radius m, |g| m/s^2, unit up vector (3)), sums (set, energy reference J, work J, gross
#: work J, top height m), verdict (code, value, bound, where) and the energy's relative tolerance
(G_ENABLED, G_DEPTH, G_SPEED, G_MARGIN, G_WORK_FRACTION, G_RADIUS, G_GRAVITY, G_UP,
 G_SET, G_ENERGY, G_WORK, G_GROSS, G_TOP, G_CODE, G_VALUE, G_BOUND, G_WHERE, G_RELATIVE) = (
    0, 1, 2, 3, 4, 5, 6, 7, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19)
GUARD_SIZE = 20

#: verdicts (``G_CODE``): within bounds, a contact point deeper than the bound (where: the
#: point), the base faster than the bound, a body spinning faster (where: the body, 0 the
#: base), the mechanical energy above its start plus the work put in
GUARD_OK, GUARD_DEPTH, GUARD_SPEED, GUARD_SPIN, GUARD_ENERGY = 0, 1, 2, 3, 4


@njit(inline="always", **JIT)
def _energy(tree, w, g):
    """Kinetic plus gravitational energy (J) of the poses and velocities in ``w``:
    sum of v_i^T I_i v_i / 2 - m_i g . c_i (c_i the centre of mass in F0)."""
    e = 0.0
    for i in range(tree.parent.shape[0]):
        I, v = tree.inertia[i], w.v[i]
        for a in range(6):
            s = 0.0
            for b in range(6):
                s += I[a, b] * v[b]
            e += 0.5 * v[a] * s
        m = I[3, 3]
        mc0, mc1, mc2 = I[2, 4], I[0, 5], I[1, 3]  # the upper-right block is m skew(c)
        E, p = w.E0[i], w.p0[i]
        for k in range(3):
            e -= g[k] * (m * p[k] + E[0, k] * mc0 + E[1, k] * mc1 + E[2, k] * mc2)
    return e


@njit(**JIT)
def energy(tree, w, g):
    """:func:`_energy` called, for the guard's start (once per reset: not worth an inlined copy)."""
    return _energy(tree, w, g)


@njit(inline="always", **JIT)
def _height(gb, y):
    """The base origin's height (m) along the unit up vector."""
    return gb[G_UP] * y[4] + gb[G_UP + 1] * y[5] + gb[G_UP + 2] * y[6]


@njit(inline="always", **JIT)
def _verdict(gb, code, value, bound, where):
    gb[G_CODE], gb[G_VALUE], gb[G_BOUND], gb[G_WHERE] = code, value, bound, where
    return code


@njit(inline="always", **JIT)
def _start(tree, terrain, y, w, gb):
    """Take the guard's references at state ``y`` (the first step after the guard was (re)set).
    The kinematics and the energy called, not inlined by numba: this runs once per reset, and a
    copy of the kinematics inlined by numba costs seconds of the advance's first compile."""
    nj = tree.parent.shape[0] - 1
    g = tree.gravity
    kinematics_contracted(tree, y[0:13], y[13:13 + nj], y[13 + nj:13 + 2 * nj], w)
    gb[G_ENERGY] = energy(tree, w, g)
    gb[G_WORK] = gb[G_GROSS] = 0.0
    gb[G_TOP] = _height(gb, y)
    gb[G_SET] = 1.0


@njit(inline="always", **JIT)
def check(tree, terrain, y0, y, tau, w, gb):
    """The verdict on the step from ``y0`` to ``y`` (torques ``tau`` held): GUARD_OK and the
    sums advanced, or a code with the verdict written and the sums unchanged. Leaves ``w``'s
    kinematics at ``y`` (the next derivative recomputes them), those of the derivative
    (:func:`~.poses.kinematics_contracted`: compiled once for both). The advance entries inline
    its three parts themselves (:func:`ready`, the kinematics at ``y``, :func:`verdict`)."""
    if not ready(tree, terrain, y0, w, gb):
        return GUARD_OK
    nj = tree.parent.shape[0] - 1
    kinematics_contracted(tree, y[0:13], y[13:13 + nj], y[13 + nj:13 + 2 * nj], w)
    return verdict(tree, terrain, y0, y, tau, w, gb)


@njit(inline="always", **JIT)
def ready(tree, terrain, y0, w, gb):
    """False if the guard is off; else True, its references taken at ``y0`` first if it was (re)set."""
    if gb[G_ENABLED] == 0.0:
        return False
    if gb[G_SET] == 0.0:
        _start(tree, terrain, y0, w, gb)
    return True


@njit(inline="always", **JIT)
def verdict(tree, terrain, y0, y, tau, w, gb):
    """:func:`check`'s verdict, ``w``'s kinematics at ``y``."""
    nj = tree.parent.shape[0] - 1
    work, gross = gb[G_WORK], gb[G_GROSS]
    for j in range(nj):  # the torque is held over the step: its work is tau (q1 - q0)
        dw = tau[j] * (y[13 + j] - y0[13 + j])
        work += dw
        gross += abs(dw)
    top = max(gb[G_TOP], _height(gb, y))
    # depth of the points the last evaluation had in contact, at the end state's poses
    nc = tree.cp_body.shape[0]
    for j in range(nc):
        if w.cp_normal[j] > 0.0:
            b, r = tree.cp_body[j], tree.cp_pos[j]
            E, p = w.E0[b], w.p0[b]
            P0 = p[0] + E[0, 0] * r[0] + E[1, 0] * r[1] + E[2, 0] * r[2]
            P1 = p[1] + E[0, 1] * r[0] + E[1, 1] * r[1] + E[2, 1] * r[2]
            P2 = p[2] + E[0, 2] * r[0] + E[1, 2] * r[1] + E[2, 2] * r[2]
            n0, n1, n2, rho = _ground(terrain, P0, P1)
            depth = rho - (n0 * P0 + n1 * P1 + n2 * P2)
            if depth > gb[G_DEPTH]:
                return _verdict(gb, GUARD_DEPTH, depth, gb[G_DEPTH], j)
    # speed and spin: the drive's bound plus what falling from the highest point gives
    if gb[G_SPEED] < math.inf:
        allowed = gb[G_SPEED] + math.sqrt(2.0 * gb[G_GRAVITY] * max(0.0, top - _height(gb, y)))
        speed = math.sqrt(y[10] * y[10] + y[11] * y[11] + y[12] * y[12])
        if speed > allowed:
            return _verdict(gb, GUARD_SPEED, speed, allowed, 0)
        spin_bound = allowed / gb[G_RADIUS]
        spin = math.sqrt(y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
        if spin > spin_bound:
            return _verdict(gb, GUARD_SPIN, spin, spin_bound, 0)
        for j in range(nj):
            rate = abs(y[13 + nj + j])
            bound = spin_bound if tree.jkind[j + 1] == 0 else allowed
            if rate > bound:
                return _verdict(gb, GUARD_SPIN, rate, bound, j + 1)
    energy = _energy(tree, w, tree.gravity)
    allowed_energy = (gb[G_ENERGY] + work + gb[G_MARGIN] + gb[G_WORK_FRACTION] * gross
                      + gb[G_RELATIVE] * (abs(gb[G_ENERGY]) + abs(energy)))
    if energy > allowed_energy:
        return _verdict(gb, GUARD_ENERGY, energy - gb[G_ENERGY] - work, allowed_energy - gb[G_ENERGY] - work, 0)
    gb[G_WORK], gb[G_GROSS], gb[G_TOP] = work, gross, top
    return GUARD_OK
