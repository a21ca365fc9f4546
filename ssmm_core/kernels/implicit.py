"""Linearly implicit Euler on the velocity level, the contact and the joint friction implicit
(compiled; the integrator ``"implicit_euler"`` of ``ssmm_core.engine.simulator``).

One step of h seconds from the state (pose, generalized velocity nu, ground deformation u):

* the derivative's kinematics and contact (its parts, :func:`~.integrators.derivative`'s) give
  each point's force ``F_j`` and deformation rate ``g_j``, and the RNEA at zero accelerations
  on them the explicit momentum rate ``M nu' = tau - c qd + sum_j J_j^T F_j - C`` (the step
  needs ``M nu'``, not ``nu'``: no ABA, and no product with M; :func:`_momentum_rate`);
* each point in contact is linearised in its own branch
  (:func:`~.derivatives.point_rate_jacobian`: dF_j, dg_j over the point's world velocity V
  and deformation u, on the ground's plane under the point, a heightfield's tangent plane; the
  position terms stay explicit, below), the deformation implicit, ``(1 - h dg/du) du = h (g + dg/dV dV)``, which
  gives the point's force change ``dF = Kv J dnu + f0`` (``Kv = dF/dV + h dF/du W dg/dV``,
  ``W = (1 - h dg/du)^-1``: the normal and tangential damping and, through u' = v_t of a
  sticking point, the tangential spring); J the point's world velocity Jacobian in nu;
* the velocity change solves ``(M + h C_f - h sum_j J_j^T Kv_j J_j) dnu = h M nu' + h sum_j
  J_j^T f0_j`` (M from the CRBA on the derivative's transforms, C_f the joint friction, LU with
  partial pivoting: friction makes it unsymmetric);
* the pose moves with the new velocity (the quaternion on the tangent space: ``p+ = p (x)
  exp(h omega+ / 2)``, exact for a constant body rate, so its norm is kept), the joint angles
  by ``h qd+``, the deformation by its implicit change; a point out of contact relaxes as
  ``u+ = u / (1 + h Kt/Dt)`` (backward Euler, exact for that linear mode).

The position terms (the normal stiffness dF/dP) are left explicit on purpose: on a rolling
wheel they cancel against the geometric stiffness of the lever turning with the wheel (for a
round wheel exactly), which this step does not linearise; taken alone they would brake the
wheel. The normal stiffness is soft next to the damping and the tangential spring (the bounce
mode's limit is ~0.1 s: ``simulator.step_limit``). On a linear spring-damper in the
tangential direction (u' = v) the step is backward Euler exactly; on the normal one it is
symplectic Euler with implicit damping (``tests/test_implicit.py``). First order.

Non-smooth points: each point's branch (free, sticking, sliding) is the one the derivative at
the step's start takes (:func:`~.derivatives.point_jacobian`'s convention at the branch
edges); a point that enters or leaves contact during a step does so at the next step's start,
so the contact events, not stability, bound the useful step
(``simulator.contact_event_step``). The guard is the explicit integrators': a non-finite state
(or a singular system) stops the advance, the end state is checked (:func:`~.guard.check`).

The scratch lives after the guard block of the simulator's float buffer
(:func:`make_implicit_sim_buffers`), so ``Simulator.advance`` and the FMU's compiled step call
:func:`implicit_euler_advance_sim` on the same two buffers as the explicit integrators.

The contact at the step's start, reused: the plant's outputs after a step evaluate the
derivative at the end state (the held torques), and the next step's first evaluation is at that
same state with the new torques. The kinematics and the contact forces and deformation rates
depend on the state and the terrain alone, not on the torques, so the outputs record what they
computed (:func:`remember_contact`: a copy of the state and of the terrain's planes as the key;
their derivative is in the advance's own ``ydot`` row, an implicit Simulator's ``packed.ydot``)
and the next advance, if its state and planes are the key's, goes straight to the momentum rate
(which depends on the torques) on the work the outputs left: the same numbers as from its own
kinematics and contact, to the bit.
Any advance forgets the record (its steps overwrite the work), as does any other evaluation on
the simulator's work from Python (``Simulator.derivative``: :func:`forget_contact`); a terrain
with a heightfield, or more than :data:`KEY_PLANES` planes, is not recorded.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.extending import overload

from .articulated import _apply_X_motion, _apply_XT_force, _body_force, _crba_from_transforms
from .buffers import JIT, _view, tree_views, work_views
from .contact import _ground, contact_bounded_contracted
from .derivatives import point_rate_jacobian
from .entry import SIM_BAD_TORQUE, SIM_DIVERGED, SIM_HEADER, SIM_NOT_FINITE, SIM_OK, guard_offset, make_sim_buffers, sim_offsets
from .guard import GUARD_OK, GUARD_SIZE, check as _guard_check
from .integrators import _clear_forces, _finite_flushed
from .poses import kinematics_contracted

#: plane rows of a terrain the contact record keys on (the default terrain has one; more: not recorded)
KEY_PLANES = 4


@njit(**JIT)
def _step_scratch_size(nb, nc):
    """Floats of one step's scratch (:func:`implicit_euler_advance`), where the contact record
    starts: the system matrix and its right side (nv = 5 + nb generalized velocities), the
    CRBA's composite inertias and forces, each point's law Jacobian (6 x 9), a point's velocity
    Jacobian."""
    nv = 5 + nb
    return nv * nv + 2 * nv + nb * (36 + 12) + max(nc, 1) * 54 + 36 + 7 * nv + 21


def _record_size(nb: int, nc: int) -> int:
    """Floats of the contact record (:func:`remember_contact`): its flag and plane count, the
    state (13 + 2 (nb - 1) + 3 nc) and planes (KEY_PLANES x 8) it is of."""
    return 2 + 13 + 2 * (nb - 1) + 3 * nc + 8 * KEY_PLANES


def implicit_scratch_size(nb: int, nc: int) -> int:
    """Floats of the implicit integrator's scratch for nb bodies and nc contact points: a step's
    (:func:`_step_scratch_size`), then the contact record (:func:`_record_size`)."""
    return int(_step_scratch_size(nb, nc)) + _record_size(nb, nc)


def make_implicit_sim_buffers(tf, ti, nb: int, nc: int, n: int, h: float):
    """:func:`~.entry.make_sim_buffers` with the implicit step's scratch appended to ``fb``
    (after the guard block)."""
    fb, ib = make_sim_buffers(tf, ti, nb, nc, n, h)
    return np.concatenate([fb, np.zeros(implicit_scratch_size(nb, nc))]), ib


@njit(inline="always", **JIT)
def _point_velocity_jacobian(parent, jaxis, jkind, E0, p0, b, P0, P1, P2, Jv, cols):
    """Jv[:, k] (3, ncols): dV/dnu_cols[k] of a point at world position P on body b, in F0
    coordinates (V = v_O + omega x (P - p_O) of the base, plus each ancestor joint's axis
    (x (P - p_i)) times its rate); ``cols`` (floats) gets the columns that can be non-zero (the
    base's 6, then the joints from b up). Returns ncols. Indexes the arrays (no views: a view
    made per point costs its reference counting)."""
    d0, d1, d2 = P0 - p0[0, 0], P1 - p0[0, 1], P2 - p0[0, 2]
    for k in range(3):  # base rate k: omega_world = row k of E0 (F1 to F0: E0^T e_k)
        a0, a1, a2 = E0[0, k, 0], E0[0, k, 1], E0[0, k, 2]
        Jv[0, k] = a1 * d2 - a2 * d1
        Jv[1, k] = a2 * d0 - a0 * d2
        Jv[2, k] = a0 * d1 - a1 * d0
        Jv[0, 3 + k], Jv[1, 3 + k], Jv[2, 3 + k] = a0, a1, a2
        cols[k], cols[3 + k] = k, 3 + k
    n = 6
    i = b
    while i > 0:
        ax = jaxis[i]
        a0, a1, a2 = E0[i, ax, 0], E0[i, ax, 1], E0[i, ax, 2]  # the joint axis in F0
        if jkind[i] == 0:
            e0, e1, e2 = P0 - p0[i, 0], P1 - p0[i, 1], P2 - p0[i, 2]
            Jv[0, n], Jv[1, n], Jv[2, n] = a1 * e2 - a2 * e1, a2 * e0 - a0 * e2, a0 * e1 - a1 * e0
        else:
            Jv[0, n], Jv[1, n], Jv[2, n] = a0, a1, a2
        cols[n] = 5 + i
        n += 1
        i = parent[i]
    return n


@njit(inline="always", **JIT)
def _inverse3(A, h, out):
    """out = (I - h A)^-1 for the 3x3 A (cofactors; I - h A is near I for the contact's
    deformation rates, whose eigenvalues are <= 0)."""
    m00, m01, m02 = 1.0 - h * A[0, 0], -h * A[0, 1], -h * A[0, 2]
    m10, m11, m12 = -h * A[1, 0], 1.0 - h * A[1, 1], -h * A[1, 2]
    m20, m21, m22 = -h * A[2, 0], -h * A[2, 1], 1.0 - h * A[2, 2]
    c00, c01, c02 = m11 * m22 - m12 * m21, m12 * m20 - m10 * m22, m10 * m21 - m11 * m20
    det = m00 * c00 + m01 * c01 + m02 * c02
    out[0, 0], out[1, 0], out[2, 0] = c00 / det, c01 / det, c02 / det
    out[0, 1] = (m02 * m21 - m01 * m22) / det
    out[1, 1] = (m00 * m22 - m02 * m20) / det
    out[2, 1] = (m01 * m20 - m00 * m21) / det
    out[0, 2] = (m01 * m12 - m02 * m11) / det
    out[1, 2] = (m02 * m10 - m00 * m12) / det
    out[2, 2] = (m00 * m11 - m01 * m10) / det


@njit(inline="always", **JIT)
def _point_terms(lj, h, g, K, f, W):
    """The point's linearised force change over the step, dF = K J dnu + f, at the velocity
    level: K = Fv + h Fu W Gv (N s/m) and f = h Fu W g (N), with W = (I - h Gu)^-1 (the
    blocks of ``lj`` = d(F, g)/d(P, V, u)); the 3x3 ``W`` is written into lj[3:6, 6:9] and
    ``h Fu W`` into lj[0:3, 6:9] (for the deformation's change afterwards); W: 3x3 scratch.
    The position terms (Fp, Gp) stay explicit: without the geometric stiffness of the lever
    turning with its wheel, which cancels them on a round wheel, they would brake a rolling wheel."""
    _inverse3(lj[3:6, 6:9], h, W)
    for a in range(3):  # lj[0:3, 6:9] = h Fu W
        f0, f1, f2 = lj[a, 6], lj[a, 7], lj[a, 8]
        for c in range(3):
            lj[a, 6 + c] = h * (f0 * W[0, c] + f1 * W[1, c] + f2 * W[2, c])
    for a in range(3):
        for c in range(3):
            lj[3 + a, 6 + c] = W[a, c]
    for a in range(3):
        hw0, hw1, hw2 = lj[a, 6], lj[a, 7], lj[a, 8]
        f[a] = hw0 * g[0] + hw1 * g[1] + hw2 * g[2]
        for c in range(3):
            K[a, c] = lj[a, 3 + c] + hw0 * lj[3, 3 + c] + hw1 * lj[4, 3 + c] + hw2 * lj[5, 3 + c]


@njit(inline="always", **JIT)
def _lu_solve(S, b, n):
    """b = S^-1 b (the leading n x n of S), Gaussian elimination with partial pivoting, S
    overwritten; False if S is singular (or not finite)."""
    for k in range(n):
        p, big = k, abs(S[k, k])
        for r in range(k + 1, n):
            if abs(S[r, k]) > big:
                p, big = r, abs(S[r, k])
        if not big > 0.0:
            return False
        if p != k:
            for c in range(n):
                S[k, c], S[p, c] = S[p, c], S[k, c]
            b[k], b[p] = b[p], b[k]
        inv = 1.0 / S[k, k]
        for r in range(k + 1, n):
            m = S[r, k] * inv
            if m != 0.0:
                for c in range(k + 1, n):
                    S[r, c] -= m * S[k, c]
                b[r] -= m * b[k]
    for k in range(n - 1, -1, -1):
        s = b[k]
        for c in range(k + 1, n):
            s -= S[k, c] * b[c]
        b[k] = s / S[k, k]
    return True


@njit(**JIT)
def implicit_euler_advance(tree, terrain, y, tau, h, n_steps, w, ydot, scratch, reuse=False):
    """Advance ``y`` in place by ``n_steps`` linearly implicit Euler steps of ``h`` s (module
    docstring) with the torques ``tau`` held; ``scratch``: :func:`implicit_scratch_size`
    floats. ``reuse``: ``w`` holds the kinematics and contact at ``y`` and ``ydot`` its
    deformation rates (the contact record's), so the first step evaluates only the torques'
    part. Returns the steps done (fewer if the state became non-finite or the system
    singular; ``y`` then holds the last finite state)."""
    nb = tree.parent.shape[0]
    nj, nv, nc = nb - 1, nb + 5, tree.cp_body.shape[0]
    o = 0
    S = _view(scratch, o, (nv, nv))
    o += nv * nv
    rhs, dnu = scratch[o:o + nv], scratch[o + nv:o + 2 * nv]
    o += 2 * nv
    Ic = _view(scratch, o, (nb, 6, 6))
    F = _view(scratch, o + 36 * nb, (nb, 6))
    G = _view(scratch, o + 42 * nb, (nb, 6))
    o += 48 * nb
    LJ = _view(scratch, o, (max(nc, 1), 6, 9))
    o += 54 * max(nc, 1)
    fx = _view(scratch, o, (4, 9))
    o += 36
    Jv, KJ = _view(scratch, o, (3, nv)), _view(scratch, o + 3 * nv, (3, nv))
    colv = scratch[o + 6 * nv:o + 7 * nv]  # the columns of Jv, as floats
    o += 7 * nv
    Kp, W = _view(scratch, o, (3, 3)), _view(scratch, o + 9, (3, 3))
    fp = scratch[o + 18:o + 21]
    free = h / (1.0 + h * tree.Kt / tree.Dt)  # a free point: u+ = u + free u' (backward Euler)
    nr = 13 + 2 * nj
    # the arrays taken out of the namedtuples once (a fetch inside the loops costs reference counting)
    parent, jaxis, jkind, cp_body, friction = tree.parent, tree.jaxis, tree.jkind, tree.cp_body, tree.friction
    E0, p0, cp_state, cp_pos_world, cp_vel_world = w.E0, w.p0, w.cp_state, w.cp_pos_world, w.cp_vel_world
    for step in range(n_steps):
        if not (step == 0 and reuse):  # the derivative's kinematics and contact, its parts
            kinematics_contracted(tree, y[0:13], y[13:13 + nj], y[13 + nj:13 + 2 * nj], w)
            _clear_forces(w.fext)
            contact_bounded_contracted(tree, terrain, y[13 + 2 * nj:], w, ydot[13 + 2 * nj:])
        for r in range(nv):  # the CRBA writes only the entries of a body and its ancestors
            for c in range(nv):
                S[r, c] = 0.0
        _crba_from_transforms(tree, w, S, Ic, F, G)
        _momentum_rate(tree, w, y, tau, h, rhs)
        for j in range(nj):  # the joint friction -c qd implicit
            S[6 + j, 6 + j] += h * friction[j]
        for j in range(nc):
            if cp_state[j] == 0:
                continue
            P = cp_pos_world[j]
            row = nr + 3 * j
            n0, n1, n2, rho = _ground(terrain, P[0], P[1])  # a heightfield's tangent plane
            point_rate_jacobian(tree.law, tree.K, tree.D, tree.mu, tree.Kt, tree.Dt, n0, n1, n2, rho, P,
                                cp_vel_world[j], y[row:row + 3], LJ[j], fx)
            _point_terms(LJ[j], h, ydot[row:row + 3], Kp, fp, W)
            m = _point_velocity_jacobian(parent, jaxis, jkind, E0, p0, cp_body[j], P[0], P[1], P[2], Jv, colv)
            for a in range(3):  # KJ = K Jv over the point's columns
                for k in range(m):
                    KJ[a, k] = Kp[a, 0] * Jv[0, k] + Kp[a, 1] * Jv[1, k] + Kp[a, 2] * Jv[2, k]
            for k in range(m):  # S -= h Jv^T K Jv, rhs += h Jv^T f
                rk = int(colv[k])
                j0, j1, j2 = Jv[0, k], Jv[1, k], Jv[2, k]
                rhs[rk] += h * (j0 * fp[0] + j1 * fp[1] + j2 * fp[2])
                for l in range(m):
                    S[rk, int(colv[l])] -= h * (j0 * KJ[0, l] + j1 * KJ[1, l] + j2 * KJ[2, l])
        if not _lu_solve(S, rhs, nv):
            return step
        for r in range(nv):
            dnu[r] = rhs[r]
        # the deformation: implicit, each point on its own
        for j in range(nc):
            row = nr + 3 * j
            if cp_state[j] == 0:
                for a in range(3):
                    y[row + a] += free * ydot[row + a]
                continue
            lj = LJ[j]
            m = _point_velocity_jacobian(parent, jaxis, jkind, E0, p0, cp_body[j], cp_pos_world[j, 0],
                                         cp_pos_world[j, 1], cp_pos_world[j, 2], Jv, colv)
            dV0 = dV1 = dV2 = 0.0
            for k in range(m):
                dk = dnu[int(colv[k])]
                dV0 += Jv[0, k] * dk
                dV1 += Jv[1, k] * dk
                dV2 += Jv[2, k] * dk
            for a in range(3):  # e = g + Gv dV, then du = h W e
                fp[a] = ydot[row + a] + lj[3 + a, 3] * dV0 + lj[3 + a, 4] * dV1 + lj[3 + a, 5] * dV2
            for a in range(3):
                y[row + a] += h * (lj[3 + a, 6] * fp[0] + lj[3 + a, 7] * fp[1] + lj[3 + a, 8] * fp[2])
        # velocities, then the pose with the new velocities
        for k in range(6):
            y[7 + k] += dnu[k]
        for j in range(nj):
            y[13 + nj + j] += dnu[6 + j]
            y[13 + j] += h * y[13 + nj + j]
        for k in range(3):
            y[4 + k] += h * (E0[0, 0, k] * y[10] + E0[0, 1, k] * y[11] + E0[0, 2, k] * y[12])
        _rotate_quaternion(y, h)
        if not _finite_flushed(y):
            return step
    return n_steps


@njit(inline="always", **JIT)
def _momentum_rate(tree, w, y, tau, h, rhs):
    """rhs = h M nu' = h (tau - c qd - ID(q, qd, 0)) (base rows first, its force 0): the RNEA at
    zero accelerations (gravity, the velocity products, the contact forces ``w.fext``) on the
    kinematics in ``w``, in place of the ABA's nu' times M: the step needs M nu', not nu'.
    Scratch: ``w.a``, ``w.pA`` (the ABA's)."""
    nb = tree.parent.shape[0]
    nj = nb - 1
    a, f, E, g = w.a, w.pA, w.E0[0], tree.gravity
    for k in range(3):  # a_0 = 0 - a_gravity, a_gravity = [0; E g]
        a[0, k] = 0.0
        a[0, 3 + k] = -(E[k, 0] * g[0] + E[k, 1] * g[1] + E[k, 2] * g[2])
    for i in range(1, nb):
        _apply_X_motion(w.Eup[i], w.rup[i], a[tree.parent[i]], a[i])
        for k in range(6):
            a[i, k] += w.c[i, k]
    for i in range(nb):
        _body_force(tree.inertia[i], w.v[i], a[i], w.fext[i], f[i])
    for i in range(nb - 1, 0, -1):
        j = i - 1
        rhs[6 + j] = h * (tau[j] - tree.friction[j] * y[13 + nj + j] - f[i, tree.jaxis[i] + 3 * tree.jkind[i]])
        _apply_XT_force(w.Eup[i], w.rup[i], f[i], f[tree.parent[i]])
    for k in range(6):
        rhs[k] = -h * f[0, k]


@njit(inline="always", **JIT)
def _rotate_quaternion(y, h):
    """y[0:4] = p (x) exp(h omega / 2), omega = y[7:10] the body rate (F1): the exact rotation
    of a constant body rate over h (the quaternion rate is p (x) (0, omega) / 2), normalised."""
    w0, w1, w2 = y[7], y[8], y[9]
    wn = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    half = 0.5 * h * wn
    c = math.cos(half)
    s = math.sin(half) / wn if wn > 0.0 else 0.5 * h
    e0, e1, e2 = s * w0, s * w1, s * w2
    p0, p1, p2, p3 = y[0], y[1], y[2], y[3]
    q0 = p0 * c - p1 * e0 - p2 * e1 - p3 * e2
    q1 = p0 * e0 + p1 * c + p2 * e2 - p3 * e1
    q2 = p0 * e1 + p2 * c + p3 * e0 - p1 * e2
    q3 = p0 * e2 + p3 * c + p1 * e1 - p2 * e0
    nrm = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    y[0], y[1], y[2], y[3] = q0 / nrm, q1 / nrm, q2 / nrm, q3 / nrm


@njit(**JIT)
def implicit_euler_advance_sim(fb, ib, terrain, y, dt):
    """Simulator.advance with the linearly implicit Euler on the buffers of
    :func:`make_implicit_sim_buffers`: the explicit integrators' advance
    (``entry._advance_sim``: torques checked and held, ceil(dt/h) equal steps on a copy of
    ``y``, written back only if finite and within the guard's bounds). Returns a status code."""
    ntf, nti, n, nj = ib[0], ib[1], ib[3], ib[4]
    o_work, o_scratch, o_tau_in, o_tau, o_tail = sim_offsets(ib)
    for j in range(nj):
        if not math.isfinite(fb[o_tau_in + j]):
            return SIM_BAD_TORQUE
    tau = fb[o_tau:o_tau + nj]
    for j in range(nj):
        tau[j] = fb[o_tau_in + j]
    steps = max(1, math.ceil(dt / fb[o_tail] - 1e-9))
    h = dt / steps
    ti = ib[SIM_HEADER:SIM_HEADER + nti]
    tree = tree_views(fb[:ntf], ti)
    w = work_views(fb[o_work:o_scratch], ib[SIM_HEADER + nti:], ti[0], ti[1])
    s = _view(fb, o_scratch, (6, n))
    yw = s[5]
    for i in range(n):
        yw[i] = y[i]
    o_implicit = guard_offset(ib) + GUARD_SIZE
    reuse = _recalled(fb[o_implicit + _step_scratch_size(ti[0], ti[1]):], terrain, y)
    done = implicit_euler_advance(tree, terrain, yw, tau, h, steps, w, s[0], fb[o_implicit:], reuse)
    if done < steps:
        fb[o_tail + 1], fb[o_tail + 2] = done, steps
        return SIM_NOT_FINITE
    if _guard_check(tree, terrain, y, yw, tau, w, fb[o_tail + 3:o_tail + 3 + GUARD_SIZE]) != GUARD_OK:
        return SIM_DIVERGED
    for i in range(n):
        y[i] = yw[i]
    return SIM_OK


# -- the contact record (module docstring, "The contact at the step's start, reused") ------------

def _key_planes(terrain):
    """(the planes a contact record keys on, whether the terrain can be recorded): compiled only."""
    raise NotImplementedError("compiled only")


@overload(_key_planes, inline="always")
def _key_planes_of_type(terrain):
    if isinstance(terrain, types.Array):
        return lambda terrain: (terrain, terrain.shape[0] <= KEY_PLANES)
    if isinstance(terrain, types.BaseTuple):  # a heightfield: its grid is not keyed
        return lambda terrain: (terrain[0], False)
    return None


@njit(inline="always", **JIT)
def _record(fb, ib):
    """The contact record of a simulator's buffers, and whether they have one (an implicit
    simulator's: :func:`make_implicit_sim_buffers`)."""
    ti = ib[SIM_HEADER:]
    start = guard_offset(ib) + GUARD_SIZE + _step_scratch_size(ti[0], ti[1])
    size = 2 + ib[3] + 8 * KEY_PLANES
    return fb[start:start + size], fb.shape[0] == start + size


@njit(inline="always", **JIT)
def _step_ydot(fb, ib):
    """The row of the advance's scratch its derivative evaluations write (``ydot``)."""
    o = sim_offsets(ib)[1]
    return fb[o:o + ib[3]]


@njit(**JIT)
def remember_contact(fb, ib, terrain, y, ydot):
    """Record that the simulator's work (in ``fb``) holds the kinematics and contact at ``y``
    on ``terrain`` and ``ydot`` the derivative there, its deformation rates: called after a
    derivative evaluation at ``y`` on that work (the plant outputs'). ``ydot`` must be the
    advance's own row (an implicit Simulator's ``packed.ydot``). Nothing for a simulator that is
    not implicit; the record forgotten for another ``ydot``, a ``y`` not of the simulator's
    length, a heightfield or more than KEY_PLANES planes."""
    rec, ok = _record(fb, ib)
    if not ok:
        return
    planes, keyed = _key_planes(terrain)
    n = y.shape[0]
    if not keyed or ydot.ctypes.data != _step_ydot(fb, ib).ctypes.data or n != ib[3]:
        rec[0] = 0.0
        return
    for i in range(n):  # element loops: a slice assignment compiles numba's string formatting for its error
        rec[2 + i] = y[i]
    for r in range(planes.shape[0]):
        for k in range(8):
            rec[2 + n + 8 * r + k] = planes[r, k]
    rec[1] = planes.shape[0]
    rec[0] = 1.0


@njit(**JIT)
def forget_contact(fb, ib):
    """Forget the contact record (the work evaluated elsewhere); nothing without one."""
    rec, ok = _record(fb, ib)
    if ok:
        rec[0] = 0.0


@njit(inline="always", **JIT)
def _recalled(rec, terrain, y):
    """Whether the record ``rec`` is of ``y`` and ``terrain``'s planes (the work and the step's
    ``ydot`` then hold their contact); the record forgotten either way (the advance overwrites
    the work)."""
    if rec[0] != 1.0:
        return False
    rec[0] = 0.0
    planes, keyed = _key_planes(terrain)
    n = y.shape[0]
    if not keyed or rec[1] != planes.shape[0]:
        return False
    for i in range(n):
        if rec[2 + i] != y[i]:
            return False
    for r in range(planes.shape[0]):
        for k in range(8):
            if rec[2 + n + 8 * r + k] != planes[r, k]:
                return False
    return True
