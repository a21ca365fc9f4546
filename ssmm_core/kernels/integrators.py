"""The state derivative ``ydot = f(y)`` and the fixed-step integrators (RK4, semi-implicit
Euler) on the namedtuples of :mod:`.buffers` (compiled)."""
from __future__ import annotations

import math

from numba import njit

from .articulated import _aba, aba_blocked_contracted, aba_blocks
from .buffers import JIT
from .contact import _contact_law, contact_bounded_contracted, contact_law
from .poses import _kinematics, kinematics_contracted, tree_kinematics

@njit(fastmath={"contract"}, **JIT)
def derivative(tree, terrain, y, tau, w, ydot):
    """ydot = f(y): rigid-body dynamics with joint viscous friction (eq. 3.1) and terrain contact.

    ``tau`` holds the applied joint torques (one per joint); friction ``-c qd`` is added here.
    Contact through :func:`contact_law_bounded`: the points proved clear of the ground cost
    almost nothing and keep their last ``w.cp_pos_world`` and ``w.cp_vel_world``. Compiled with
    contracted multiply-adds (fused, one rounding instead of two; a quarter of the time): the
    results differ from :func:`derivative_full`'s by round-off (~1e-14 relative).

    Its parts are called, not inlined by numba: each is compiled once (also for the other
    callers of the part) and LLVM inlines it here (``forceinline``), as fast as one body."""
    nj = tree.parent.shape[0] - 1
    kinematics_contracted(tree, y[0:13], y[13:13 + nj], y[13 + nj:13 + 2 * nj], w)
    _clear_forces(w.fext)
    contact_bounded_contracted(tree, terrain, y[13 + 2 * nj:], w, ydot[13 + 2 * nj:])
    _net_torques(tree, y, tau, ydot)
    aba_blocked_contracted(tree, ydot[13:13 + nj], w, ydot[13 + nj:13 + 2 * nj], ydot[7:13])
    _pose_rates(tree, y, w, ydot)


@njit(**JIT)
def derivative_full(tree, terrain, y, tau, w, ydot):
    """:func:`derivative` evaluating the contact law at every point (:func:`contact_law`):
    the same ydot to round-off, and the world position and velocity of every point in ``w``."""
    nj = tree.parent.shape[0] - 1
    tree_kinematics(tree, y[0:13], y[13:13 + nj], y[13 + nj:13 + 2 * nj], w)
    _clear_forces(w.fext)
    contact_law(tree, terrain, y[13 + 2 * nj:], w, ydot[13 + 2 * nj:])
    _net_torques(tree, y, tau, ydot)
    aba_blocks(tree, ydot[13:13 + nj], w, ydot[13 + nj:13 + 2 * nj], ydot[7:13])
    _pose_rates(tree, y, w, ydot)


@njit(inline="always", **JIT)
def _derivative(tree, terrain, y, tau, w, ydot, bounded, blocked):
    """The derivative; ``bounded``: contact_law_bounded (else every point), ``blocked``:
    the block-form ABA (else aba_dense). Both False: the plain path, for the benchmark.
    :func:`derivative` and :func:`derivative_full` are its two other forms, written out."""
    nj = tree.parent.shape[0] - 1
    # the parts inlined, not called: a call passes the ~40 arrays of the two namedtuples one
    # by one, with reference counting (~0.3 µs a call; a fifth of the derivative)
    _kinematics(tree, y[0:13], y[13:13 + nj], y[13 + nj:13 + 2 * nj], w)
    _clear_forces(w.fext)
    _contact_law(tree, terrain, y[13 + 2 * nj:], w, ydot[13 + 2 * nj:], bounded)
    _net_torques(tree, y, tau, ydot)
    _aba(tree, ydot[13:13 + nj], w, ydot[13 + nj:13 + 2 * nj], ydot[7:13], blocked)
    _pose_rates(tree, y, w, ydot)


@njit(inline="always", **JIT)
def _clear_forces(fext):
    """fext = 0 (the contact law adds the points' forces)."""
    for i in range(fext.shape[0]):
        for k in range(6):
            fext[i, k] = 0.0


@njit(inline="always", **JIT)
def _net_torques(tree, y, tau, ydot):
    """The net joint torques tau - c qd (N m or N), held in the q-rate slot of ``ydot`` until
    the ABA is done (:func:`_pose_rates` then writes the q rates there)."""
    nj = tree.parent.shape[0] - 1
    for j in range(nj):
        ydot[13 + j] = tau[j] - tree.friction[j] * y[13 + nj + j]


@njit(inline="always", **JIT)
def _pose_rates(tree, y, w, ydot):
    """The pose's rates: q rates = qd, the quaternion rate with norm stabilisation
    (spatial.quat_rate) and the position rate E^T v (v: linear velocity of the F1 origin, F1
    coordinates)."""
    nj = tree.parent.shape[0] - 1
    for j in range(nj):
        ydot[13 + j] = y[13 + nj + j]
    p0, p1, p2, p3 = y[0], y[1], y[2], y[3]
    w0, w1, w2 = y[7], y[8], y[9]
    stab = 0.1 * math.sqrt(w0 * w0 + w1 * w1 + w2 * w2) * (1.0 - (p0 * p0 + p1 * p1 + p2 * p2 + p3 * p3))
    ydot[0] = 0.5 * (-p1 * w0 - p2 * w1 - p3 * w2) + stab * p0
    ydot[1] = 0.5 * (p0 * w0 - p3 * w1 + p2 * w2) + stab * p1
    ydot[2] = 0.5 * (p3 * w0 + p0 * w1 - p1 * w2) + stab * p2
    ydot[3] = 0.5 * (-p2 * w0 + p1 * w1 + p0 * w2) + stab * p3
    E = w.E0[0]
    for k in range(3):
        ydot[4 + k] = E[0, k] * y[10] + E[1, k] * y[11] + E[2, k] * y[12]


#: state entries smaller than this are set to zero after each step (see :func:`_finite_flushed`)
TINY = 1e-150


@njit(inline="always", **JIT)
def _finite_flushed(y):
    """True if every entry of ``y`` is finite; entries below TINY in magnitude set to zero.

    They carry no physics, but left alone they end as subnormal numbers, on which the
    processor spends ~100 times longer per operation: the deformation of a point off the
    ground decays by (1 - h Kt/Dt) a step and, rounded, stops at the smallest subnormal
    (5e-324 m) for good; tens of such points made a step several times slower. Above
    sqrt(smallest normal), so that a product of two entries is not subnormal either.

    Branch-free, so LLVM vectorises it (4x faster than a test per entry): ``v - v`` is 0 for a
    finite v and NaN for an infinite or NaN one; a non-finite entry is left as it is."""
    bad = 0
    for i in range(y.shape[0]):
        v = y[i]
        bad |= (v - v) != 0.0
        y[i] = 0.0 if abs(v) < TINY else v
    return bad == 0


@njit(**JIT)
def rk4_advance(tree, terrain, y, tau, h, n_steps, w, k1, k2, k3, k4, ytmp):
    """Advance ``y`` in place by ``n_steps`` fixed RK4 steps of ``h`` seconds with constant
    torques; renormalise the quaternion after each step. Returns the number of steps done: less
    than ``n_steps`` if the state became non-finite (``y`` then holds the last finite state)."""
    n = y.shape[0]
    for step in range(n_steps):
        derivative(tree, terrain, y, tau, w, k1)
        for i in range(n):
            ytmp[i] = y[i] + 0.5 * h * k1[i]
        derivative(tree, terrain, ytmp, tau, w, k2)
        for i in range(n):
            ytmp[i] = y[i] + 0.5 * h * k2[i]
        derivative(tree, terrain, ytmp, tau, w, k3)
        for i in range(n):
            ytmp[i] = y[i] + h * k3[i]
        derivative(tree, terrain, ytmp, tau, w, k4)
        for i in range(n):
            ytmp[i] = y[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if not _finite_flushed(ytmp):
            return step
        nrm = math.sqrt(ytmp[0] ** 2 + ytmp[1] ** 2 + ytmp[2] ** 2 + ytmp[3] ** 2)
        for i in range(n):
            y[i] = ytmp[i]
        for i in range(4):
            y[i] /= nrm
    return n_steps


@njit(**JIT)
def euler_advance(tree, terrain, y, tau, h, n_steps, w, ydot):
    """Advance ``y`` by ``n_steps`` semi-implicit (symplectic) Euler steps: one derivative
    evaluation per step; velocities first, then positions with the new velocities (base pose,
    joint angles), ground deformation explicitly. First order, but energy-stable for the stiff
    contact springs. Returns the number of steps done (see :func:`rk4_advance`)."""
    nj = tree.parent.shape[0] - 1
    n = y.shape[0]
    for step in range(n_steps):
        derivative(tree, terrain, y, tau, w, ydot)
        for i in range(7, 13):
            y[i] += h * ydot[i]
        for j in range(nj):
            y[13 + nj + j] += h * ydot[13 + nj + j]
            y[13 + j] += h * y[13 + nj + j]
        for i in range(13 + 2 * nj, n):
            y[i] += h * ydot[i]
        # pose from the new velocities: quaternion rate and E^T v re-evaluated at them
        p0, p1, p2, p3 = y[0], y[1], y[2], y[3]
        w0, w1, w2 = y[7], y[8], y[9]
        E = w.E0[0]
        for k in range(3):
            y[4 + k] += h * (E[0, k] * y[10] + E[1, k] * y[11] + E[2, k] * y[12])
        y[0] += h * 0.5 * (-p1 * w0 - p2 * w1 - p3 * w2)
        y[1] += h * 0.5 * (p0 * w0 - p3 * w1 + p2 * w2)
        y[2] += h * 0.5 * (p3 * w0 + p0 * w1 - p1 * w2)
        y[3] += h * 0.5 * (-p2 * w0 + p1 * w1 + p0 * w2)
        if not _finite_flushed(y):
            return step
        nrm = math.sqrt(y[0] ** 2 + y[1] ** 2 + y[2] ** 2 + y[3] ** 2)
        for i in range(4):
            y[i] /= nrm
    return n_steps
