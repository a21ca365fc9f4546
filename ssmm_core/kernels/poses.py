"""Forward kinematics of the tree (compiled): body transforms, world poses, spatial
velocities and velocity-product accelerations, and the 3D helpers the other kernels share."""
from __future__ import annotations

import math

from numba import njit

from .buffers import CONTRACTED, JIT, PART

# ----------------------------------------------------------------------------- 3D helpers

@njit(inline="always", **JIT)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(inline="always", **JIT)
def rq_into(p, E):
    """E = rq(p) (thesis eq. 2.4) written into ``E``. Inlined, so that it is compiled with the
    flags of each caller: a called function inherits the fastmath flags of whichever caller
    compiled it first (:func:`derivative` contracts, :func:`derivative_full` must not)."""
    p0, p1, p2, p3 = p[0], p[1], p[2], p[3]
    E[0, 0] = 2 * (p0 * p0 + p1 * p1) - 1
    E[0, 1] = 2 * (p1 * p2 + p0 * p3)
    E[0, 2] = 2 * (p1 * p3 - p0 * p2)
    E[1, 0] = 2 * (p1 * p2 - p0 * p3)
    E[1, 1] = 2 * (p0 * p0 + p2 * p2) - 1
    E[1, 2] = 2 * (p2 * p3 + p0 * p1)
    E[2, 0] = 2 * (p1 * p3 + p0 * p2)
    E[2, 1] = 2 * (p2 * p3 - p0 * p1)
    E[2, 2] = 2 * (p0 * p0 + p3 * p3) - 1


# ----------------------------------------------------------------------------- kinematics

@njit(**PART)
def tree_kinematics(tree, x, q, qd, w):
    """Forward kinematics and velocities: Xup (Eup, rup), world poses (E0, p0), body spatial
    velocities v and velocity-product accelerations c = v × S qd, all in body coordinates."""
    _kinematics(tree, x, q, qd, w)


@njit(**CONTRACTED)
def kinematics_contracted(tree, x, q, qd, w):
    """:func:`tree_kinematics` with contracted multiply-adds: the derivative's, and the
    divergence guard's (its bounds need no last bit; one compile of the kinematics less)."""
    _kinematics(tree, x, q, qd, w)


@njit(inline="always", **JIT)
def _kinematics(tree, x, q, qd, w):
    """The body of :func:`tree_kinematics` and :func:`kinematics_contracted` (parts, which LLVM
    inlines into their callers: a real call passes the ~40 arrays of the two namedtuples one by
    one, with reference counting, ~0.3 µs).

    Written on scalars (each body's rotations and velocities loaded once, the joint rotation
    inlined): every array access costs index arithmetic and, the arrays possibly aliased, a
    reload after each store; this form took a third of the time of the loops over 3x3
    products, with the same operations in the same order (bit-identical results)."""
    parent, jkind, jaxis, Etree, rtree = tree.parent, tree.jkind, tree.jaxis, tree.Etree, tree.rtree
    Eup, rup, E0, p0, V, C = w.Eup, w.rup, w.E0, w.p0, w.v, w.c
    rq_into(x[0:4], E0[0])
    for k in range(3):
        p0[0, k] = x[4 + k]
        rup[0, k] = x[4 + k]
        for j in range(3):
            Eup[0, k, j] = E0[0, k, j]
    for k in range(6):
        V[0, k] = x[7 + k]
        C[0, k] = 0.0
    for i in range(1, parent.shape[0]):
        p = parent[i]
        qi, qdi, ax, kind = q[i - 1], qd[i - 1], jaxis[i], jkind[i]
        e00, e01, e02 = Etree[i, 0, 0], Etree[i, 0, 1], Etree[i, 0, 2]
        e10, e11, e12 = Etree[i, 1, 0], Etree[i, 1, 1], Etree[i, 1, 2]
        e20, e21, e22 = Etree[i, 2, 0], Etree[i, 2, 1], Etree[i, 2, 2]
        r0, r1, r2 = rtree[i, 0], rtree[i, 1], rtree[i, 2]
        if kind == 0:  # Eup = E_axis(q) Etree (table 2.5)
            c, s = math.cos(qi), math.sin(qi)
            if ax == 0:
                e10, e11, e12, e20, e21, e22 = (c * e10 + s * e20, c * e11 + s * e21, c * e12 + s * e22,
                                                -s * e10 + c * e20, -s * e11 + c * e21, -s * e12 + c * e22)
            elif ax == 1:
                e20, e21, e22, e00, e01, e02 = (c * e20 + s * e00, c * e21 + s * e01, c * e22 + s * e02,
                                                -s * e20 + c * e00, -s * e21 + c * e01, -s * e22 + c * e02)
            else:
                e00, e01, e02, e10, e11, e12 = (c * e00 + s * e10, c * e01 + s * e11, c * e02 + s * e12,
                                                -s * e00 + c * e10, -s * e01 + c * e11, -s * e02 + c * e12)
        else:  # rt + Et^T (q e_ax)
            if ax == 0:
                r0, r1, r2 = r0 + e00 * qi, r1 + e01 * qi, r2 + e02 * qi
            elif ax == 1:
                r0, r1, r2 = r0 + e10 * qi, r1 + e11 * qi, r2 + e12 * qi
            else:
                r0, r1, r2 = r0 + e20 * qi, r1 + e21 * qi, r2 + e22 * qi
        Eup[i, 0, 0], Eup[i, 0, 1], Eup[i, 0, 2] = e00, e01, e02
        Eup[i, 1, 0], Eup[i, 1, 1], Eup[i, 1, 2] = e10, e11, e12
        Eup[i, 2, 0], Eup[i, 2, 1], Eup[i, 2, 2] = e20, e21, e22
        rup[i, 0], rup[i, 1], rup[i, 2] = r0, r1, r2
        a00, a01, a02 = E0[p, 0, 0], E0[p, 0, 1], E0[p, 0, 2]
        a10, a11, a12 = E0[p, 1, 0], E0[p, 1, 1], E0[p, 1, 2]
        a20, a21, a22 = E0[p, 2, 0], E0[p, 2, 1], E0[p, 2, 2]
        # world pose: p0_i = p0_p + E0_p^T r, E0_i = Eup E0_p
        p0[i, 0] = p0[p, 0] + (a00 * r0 + a10 * r1 + a20 * r2)
        p0[i, 1] = p0[p, 1] + (a01 * r0 + a11 * r1 + a21 * r2)
        p0[i, 2] = p0[p, 2] + (a02 * r0 + a12 * r1 + a22 * r2)
        E0[i, 0, 0] = e00 * a00 + e01 * a10 + e02 * a20
        E0[i, 0, 1] = e00 * a01 + e01 * a11 + e02 * a21
        E0[i, 0, 2] = e00 * a02 + e01 * a12 + e02 * a22
        E0[i, 1, 0] = e10 * a00 + e11 * a10 + e12 * a20
        E0[i, 1, 1] = e10 * a01 + e11 * a11 + e12 * a21
        E0[i, 1, 2] = e10 * a02 + e11 * a12 + e12 * a22
        E0[i, 2, 0] = e20 * a00 + e21 * a10 + e22 * a20
        E0[i, 2, 1] = e20 * a01 + e21 * a11 + e22 * a21
        E0[i, 2, 2] = e20 * a02 + e21 * a12 + e22 * a22
        # velocity: v_i = Xup v_p + S qd
        w0, w1, w2 = V[p, 0], V[p, 1], V[p, 2]
        d0, d1, d2 = _cross(r0, r1, r2, w0, w1, w2)
        l0, l1, l2 = V[p, 3] - d0, V[p, 4] - d1, V[p, 5] - d2
        v0 = e00 * w0 + e01 * w1 + e02 * w2
        v1 = e10 * w0 + e11 * w1 + e12 * w2
        v2 = e20 * w0 + e21 * w1 + e22 * w2
        v3 = e00 * l0 + e01 * l1 + e02 * l2
        v4 = e10 * l0 + e11 * l1 + e12 * l2
        v5 = e20 * l0 + e21 * l1 + e22 * l2
        if kind == 0:  # c = [w × e; vlin × e] qd
            if ax == 0:
                v0 += qdi
            elif ax == 1:
                v1 += qdi
            else:
                v2 += qdi
            a0, a1, a2 = _unit_cross(v0, v1, v2, ax)
            b0, b1, b2 = _unit_cross(v3, v4, v5, ax)
            C[i, 0], C[i, 1], C[i, 2] = a0 * qdi, a1 * qdi, a2 * qdi
            C[i, 3], C[i, 4], C[i, 5] = b0 * qdi, b1 * qdi, b2 * qdi
        else:  # c = [0; w × e] qd
            if ax == 0:
                v3 += qdi
            elif ax == 1:
                v4 += qdi
            else:
                v5 += qdi
            a0, a1, a2 = _unit_cross(v0, v1, v2, ax)
            C[i, 0] = C[i, 1] = C[i, 2] = 0.0
            C[i, 3], C[i, 4], C[i, 5] = a0 * qdi, a1 * qdi, a2 * qdi
        V[i, 0], V[i, 1], V[i, 2], V[i, 3], V[i, 4], V[i, 5] = v0, v1, v2, v3, v4, v5


@njit(inline="always", **JIT)
def _unit_cross(a0, a1, a2, ax):
    """a × e_ax."""
    if ax == 0:
        return 0.0, a2, -a1
    if ax == 1:
        return -a2, 0.0, a0
    return a1, -a0, 0.0
