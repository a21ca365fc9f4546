"""Compiled hot path: kinematics, floating-base ABA, contact law, derivative and RK4 loop.

Everything here is numba ``njit`` and allocation-free: the model arrives as a
:class:`TreeArrays` namedtuple, scratch space as a :class:`Work` namedtuple, both built once by
``ssmm_core.dynamics``. Transforms are kept as (E, r) pairs, ``X = rot(E) xlt(r)``, as in
:mod:`ssmm_core.spatial`, whose numpy functions are the readable reference for each formula.

Full state layout ``y`` (docs/conventions.md, "State layout"; ``simulator.StateLayout`` names the
slices for Python code, the kernels index them directly):
    y[0:4]   base quaternion p (scalar first, E = rq(p) maps F0 to F1 coordinates)
    y[4:7]   position of the F1 origin in F0 (m)
    y[7:10]  base angular velocity in F1 (rad/s)
    y[10:13] linear velocity of the F1 origin in F1 (m/s)
    y[13:13+nj]        joint positions q (wheels, then arm; rad or m)
    y[13+nj:13+2nj]    joint velocities qd
    y[13+2nj:]         tangential ground deformation u, 3 per contact point, F0 coordinates (m)
"""
from __future__ import annotations

import collections
import math

import numpy as np
from numba import njit

JIT = dict(cache=True, error_model="numpy")  # no nogil: releasing the GIL costs inside FMU hosts

TreeArrays = collections.namedtuple(
    "TreeArrays",
    "parent jkind jaxis Etree rtree inertia gravity friction cp_body cp_pos K D mu Kt Dt",
)
TreeArrays.__doc__ = """Model data in numba-friendly form (see ssmm_core.dynamics.tree_arrays).
jkind: -1 floating base, 0 revolute, 1 prismatic; jaxis: 0/1/2 for x/y/z."""

Work = collections.namedtuple(
    "Work",
    "Eup rup E0 p0 v c IA pA a U d u fext X T L "
    "cp_pos_world cp_vel_world cp_force cp_normal cp_state",
)
Work.__doc__ = """Per-evaluation scratch and results of the last derivative evaluation:
cp_pos_world/cp_vel_world/cp_force (NC,3) in F0, cp_normal (NC,) N, cp_state (NC,) int:
0 free, 1 sticking, 2 slipping."""


# Packing. numba's dispatch cost grows with the number of arrays a call unboxes (~0.2 µs each:
# ~7 µs for a TreeArrays plus a Work). Entry points called once per step from Python therefore
# take the model as one float and one int array (tf, ti) and the workspace likewise (wf, wi),
# and rebuild the namedtuples of views inside compiled code. The view functions below are the
# single definition of both layouts; Python fills and reads the buffers through the same views.

def tree_sizes(nb: int, nc: int):
    """(float, int) buffer lengths of a packed tree with nb bodies and nc contact points."""
    return 8 + nb * 48 + (nb - 1) + nc * 3, 2 + 3 * nb + nc


def work_sizes(nb: int, nc: int):
    """(float, int) buffer lengths of a packed workspace."""
    return nb * 98 + 3 * 36 + nc * 10, nc


@njit(**JIT)
def tree_views(tf, ti):
    """TreeArrays of views into the packed buffers (layout: ti = [nb, nc, parent, jkind,
    jaxis, cp_body]; tf = [K, D, mu, Kt, Dt, gravity(3), Etree, rtree, inertia, friction, cp_pos])."""
    nb, nc = ti[0], ti[1]
    o = 8
    Etree = tf[o:o + 9 * nb].reshape((nb, 3, 3))
    o += 9 * nb
    rtree = tf[o:o + 3 * nb].reshape((nb, 3))
    o += 3 * nb
    inertia = tf[o:o + 36 * nb].reshape((nb, 6, 6))
    o += 36 * nb
    friction = tf[o:o + nb - 1]
    o += nb - 1
    cp_pos = tf[o:o + 3 * nc].reshape((nc, 3))
    return TreeArrays(ti[2:2 + nb], ti[2 + nb:2 + 2 * nb], ti[2 + 2 * nb:2 + 3 * nb], Etree, rtree,
                      inertia, tf[5:8], friction, ti[2 + 3 * nb:2 + 3 * nb + nc], cp_pos,
                      tf[0], tf[1], tf[2], tf[3], tf[4])


@njit(**JIT)
def work_views(wf, wi, nb, nc):
    """Work of views into the packed workspace buffers."""
    o = 0
    Eup = wf[o:o + 9 * nb].reshape((nb, 3, 3))
    o += 9 * nb
    rup = wf[o:o + 3 * nb].reshape((nb, 3))
    o += 3 * nb
    E0 = wf[o:o + 9 * nb].reshape((nb, 3, 3))
    o += 9 * nb
    p0 = wf[o:o + 3 * nb].reshape((nb, 3))
    o += 3 * nb
    v = wf[o:o + 6 * nb].reshape((nb, 6))
    o += 6 * nb
    c = wf[o:o + 6 * nb].reshape((nb, 6))
    o += 6 * nb
    IA = wf[o:o + 36 * nb].reshape((nb, 6, 6))
    o += 36 * nb
    pA = wf[o:o + 6 * nb].reshape((nb, 6))
    o += 6 * nb
    a = wf[o:o + 6 * nb].reshape((nb, 6))
    o += 6 * nb
    U = wf[o:o + 6 * nb].reshape((nb, 6))
    o += 6 * nb
    d = wf[o:o + nb]
    o += nb
    u = wf[o:o + nb]
    o += nb
    fext = wf[o:o + 6 * nb].reshape((nb, 6))
    o += 6 * nb
    X = wf[o:o + 36].reshape((6, 6))
    T = wf[o + 36:o + 72].reshape((6, 6))
    L = wf[o + 72:o + 108].reshape((6, 6))
    o += 108
    cp_pos_world = wf[o:o + 3 * nc].reshape((nc, 3))
    cp_vel_world = wf[o + 3 * nc:o + 6 * nc].reshape((nc, 3))
    cp_force = wf[o + 6 * nc:o + 9 * nc].reshape((nc, 3))
    cp_normal = wf[o + 9 * nc:o + 10 * nc]
    return Work(Eup, rup, E0, p0, v, c, IA, pA, a, U, d, u, fext, X, T, L,
                cp_pos_world, cp_vel_world, cp_force, cp_normal, wi[:nc])


def _numpy_views(views, buffers):
    """The same views as plain numpy views of ``buffers``.

    Arrays returned by compiled code are owned by numba's runtime; such arrays held by an
    object that lives until interpreter shutdown (an FMU instance in a reference cycle) were
    seen to corrupt the heap at exit. So Python keeps plain numpy views, located by address."""
    out = []
    for view in views:
        if not isinstance(view, np.ndarray):
            out.append(view)
            continue
        for buf in buffers:
            start = view.ctypes.data - buf.ctypes.data
            if view.dtype == buf.dtype and 0 <= start <= buf.nbytes - view.nbytes:
                n = start // buf.itemsize
                out.append(buf[n:n + view.size].reshape(view.shape))
                break
        else:
            raise AssertionError("a view outside its buffers")
    return type(views)(*out)


def make_packed_work(nb: int, nc: int):
    """(wf, wi, work): zeroed workspace buffers and the Work of views into them."""
    nf, ni = work_sizes(nb, nc)
    wf, wi = np.zeros(nf), np.zeros(ni, dtype=np.int64)
    return wf, wi, _numpy_views(work_views(wf, wi, nb, nc), (wf, wi))


def make_work(nb: int, nc: int) -> Work:
    """Scratch space for a tree of ``nb`` bodies and ``nc`` contact points."""
    return make_packed_work(nb, nc)[2]


def pack_tree(tree: TreeArrays):
    """(tf, ti): the packed form of a TreeArrays (see :func:`tree_views`)."""
    nb, nc = tree.parent.shape[0], tree.cp_body.shape[0]
    nf, ni = tree_sizes(nb, nc)
    tf, ti = np.zeros(nf), np.zeros(ni, dtype=np.int64)
    ti[0], ti[1] = nb, nc
    tf[0:5] = tree.K, tree.D, tree.mu, tree.Kt, tree.Dt
    for name, view in zip(TreeArrays._fields, packed_tree_views(tf, ti)):
        if isinstance(view, np.ndarray):
            view[...] = getattr(tree, name)
    return tf, ti


def packed_tree_views(tf, ti) -> TreeArrays:
    """TreeArrays of plain numpy views into packed tree buffers (see :func:`_numpy_views`)."""
    return _numpy_views(tree_views(tf, ti), (tf, ti))


# ----------------------------------------------------------------------------- 3D helpers

@njit(inline="always", **JIT)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(**JIT)
def rq_into(p, E):
    """E = rq(p) (thesis eq. 2.4) written into ``E``."""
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


@njit(**JIT)
def _joint_rotation_times(axis, q, Et, out):
    """out = E_axis(q) @ Et for a coordinate rotation about x, y or z (table 2.5)."""
    c, s = math.cos(q), math.sin(q)
    i, j = (1, 2) if axis == 0 else ((2, 0) if axis == 1 else (0, 1))
    k = 3 - i - j
    for col in range(3):
        ti, tj = Et[i, col], Et[j, col]
        out[i, col] = c * ti + s * tj
        out[j, col] = -s * ti + c * tj
        out[k, col] = Et[k, col]


@njit(**JIT)
def _fill_X(E, r, X):
    """The 6x6 Plücker matrix rot(E) xlt(r) = [[E, 0], [-E r×, E]]."""
    for i in range(3):
        for j in range(3):
            X[i, j] = E[i, j]
            X[i + 3, j + 3] = E[i, j]
            X[i, j + 3] = 0.0
        # row i of E r× is a^T [r]× = (a × r)^T with a = E[i, :]
        c0, c1, c2 = _cross(E[i, 0], E[i, 1], E[i, 2], r[0], r[1], r[2])
        X[i + 3, 0] = -c0
        X[i + 3, 1] = -c1
        X[i + 3, 2] = -c2


# ----------------------------------------------------------------------------- kinematics

@njit(**JIT)
def kinematics(tree, x, q, qd, w):
    """Forward kinematics and velocities: Xup (Eup, rup), world poses (E0, p0), body spatial
    velocities v and velocity-product accelerations c = v × S qd, all in body coordinates."""
    rq_into(x[0:4], w.E0[0])
    for k in range(3):
        w.p0[0, k] = x[4 + k]
        w.rup[0, k] = x[4 + k]
        for j in range(3):
            w.Eup[0, k, j] = w.E0[0, k, j]
    for k in range(6):
        w.v[0, k] = x[7 + k]
        w.c[0, k] = 0.0
    for i in range(1, tree.parent.shape[0]):
        p = tree.parent[i]
        qi, qdi, ax = q[i - 1], qd[i - 1], tree.jaxis[i]
        Et, rt = tree.Etree[i], tree.rtree[i]
        Eu, ru = w.Eup[i], w.rup[i]
        if tree.jkind[i] == 0:
            _joint_rotation_times(ax, qi, Et, Eu)
            for k in range(3):
                ru[k] = rt[k]
        else:
            for k in range(3):
                ru[k] = rt[k] + Et[ax, k] * qi  # rt + Et^T (q e_ax)
                for j in range(3):
                    Eu[k, j] = Et[k, j]
        # world pose
        for k in range(3):
            acc = 0.0
            for j in range(3):
                acc += w.E0[p, j, k] * ru[j]
            w.p0[i, k] = w.p0[p, k] + acc
            for j in range(3):
                s = 0.0
                for m in range(3):
                    s += Eu[k, m] * w.E0[p, m, j]
                w.E0[i, k, j] = s
        # velocity: v_i = Xup v_p + S qd
        vp = w.v[p]
        d0, d1, d2 = _cross(ru[0], ru[1], ru[2], vp[0], vp[1], vp[2])
        l0, l1, l2 = vp[3] - d0, vp[4] - d1, vp[5] - d2
        vi = w.v[i]
        for k in range(3):
            vi[k] = Eu[k, 0] * vp[0] + Eu[k, 1] * vp[1] + Eu[k, 2] * vp[2]
            vi[k + 3] = Eu[k, 0] * l0 + Eu[k, 1] * l1 + Eu[k, 2] * l2
        ci = w.c[i]
        for k in range(6):
            ci[k] = 0.0
        if tree.jkind[i] == 0:
            vi[ax] += qdi
            # c = [w × e; vlin × e] qd
            a0, a1, a2 = _unit_cross(vi[0], vi[1], vi[2], ax)
            b0, b1, b2 = _unit_cross(vi[3], vi[4], vi[5], ax)
            ci[0], ci[1], ci[2] = a0 * qdi, a1 * qdi, a2 * qdi
            ci[3], ci[4], ci[5] = b0 * qdi, b1 * qdi, b2 * qdi
        else:
            vi[3 + ax] += qdi
            a0, a1, a2 = _unit_cross(vi[0], vi[1], vi[2], ax)
            ci[3], ci[4], ci[5] = a0 * qdi, a1 * qdi, a2 * qdi


@njit(inline="always", **JIT)
def _unit_cross(a0, a1, a2, ax):
    """a × e_ax."""
    if ax == 0:
        return 0.0, a2, -a1
    if ax == 1:
        return -a2, 0.0, a0
    return a1, -a0, 0.0


# ----------------------------------------------------------------------------- ABA

@njit(**JIT)
def _apply_XT_force(E, r, f, out):
    """out += X^T f for X = rot(E) xlt(r): a child-frame force expressed in the parent frame."""
    g0 = E[0, 0] * f[3] + E[1, 0] * f[4] + E[2, 0] * f[5]
    g1 = E[0, 1] * f[3] + E[1, 1] * f[4] + E[2, 1] * f[5]
    g2 = E[0, 2] * f[3] + E[1, 2] * f[4] + E[2, 2] * f[5]
    m0, m1, m2 = _cross(r[0], r[1], r[2], g0, g1, g2)
    out[0] += E[0, 0] * f[0] + E[1, 0] * f[1] + E[2, 0] * f[2] + m0
    out[1] += E[0, 1] * f[0] + E[1, 1] * f[1] + E[2, 1] * f[2] + m1
    out[2] += E[0, 2] * f[0] + E[1, 2] * f[1] + E[2, 2] * f[2] + m2
    out[3] += g0
    out[4] += g1
    out[5] += g2


@njit(**JIT)
def _apply_X_motion(E, r, m, out):
    """out = X m for X = rot(E) xlt(r)."""
    d0, d1, d2 = _cross(r[0], r[1], r[2], m[0], m[1], m[2])
    l0, l1, l2 = m[3] - d0, m[4] - d1, m[5] - d2
    for k in range(3):
        out[k] = E[k, 0] * m[0] + E[k, 1] * m[1] + E[k, 2] * m[2]
        out[k + 3] = E[k, 0] * l0 + E[k, 1] * l1 + E[k, 2] * l2


@njit(**JIT)
def _bias_force(I, v, fext, out):
    """out = v ×* (I v) - fext (velocity-product force minus external force)."""
    h0 = h1 = h2 = h3 = h4 = h5 = 0.0
    for j in range(6):
        vj = v[j]
        h0 += I[0, j] * vj
        h1 += I[1, j] * vj
        h2 += I[2, j] * vj
        h3 += I[3, j] * vj
        h4 += I[4, j] * vj
        h5 += I[5, j] * vj
    # crf(v) [n; f] = [w × n + vl × f; w × f]
    a0, a1, a2 = _cross(v[0], v[1], v[2], h0, h1, h2)
    b0, b1, b2 = _cross(v[3], v[4], v[5], h3, h4, h5)
    c0, c1, c2 = _cross(v[0], v[1], v[2], h3, h4, h5)
    out[0] = a0 + b0 - fext[0]
    out[1] = a1 + b1 - fext[1]
    out[2] = a2 + b2 - fext[2]
    out[3] = c0 - fext[3]
    out[4] = c1 - fext[4]
    out[5] = c2 - fext[5]


@njit(**JIT)
def _solve_spd6(A, b, L, out):
    """out = A^-1 b for a 6x6 symmetric positive-definite A (Cholesky, L scratch)."""
    for j in range(6):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, 6):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    for i in range(6):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(5, -1, -1):
        s = out[i]
        for k in range(i + 1, 6):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@njit(**JIT)
def aba(tree, tau, w, qdd, a_base):
    """Floating-base Articulated Body Algorithm (Featherstone ch. 9, thesis §2.5).

    Needs ``kinematics`` first and the external spatial forces in ``w.fext`` (body coordinates).
    Writes the joint accelerations ``qdd`` and the base spatial acceleration ``a_base`` (F1
    coordinates, gravity included). Gravity enters as a fictitious acceleration of the world,
    so the recursion itself runs without it (spatial_v2's FDfb does the same)."""
    nb = tree.parent.shape[0]
    for i in range(nb):
        for r_ in range(6):
            for c_ in range(6):
                w.IA[i, r_, c_] = tree.inertia[i, r_, c_]
        _bias_force(tree.inertia[i], w.v[i], w.fext[i], w.pA[i])
    X, T = w.X, w.T
    for i in range(nb - 1, 0, -1):
        p = tree.parent[i]
        k = tree.jaxis[i] + 3 * tree.jkind[i]
        IA, pA, U = w.IA[i], w.pA[i], w.U[i]
        for r_ in range(6):
            U[r_] = IA[r_, k]
        d = U[k]
        u = tau[i - 1] - pA[k]
        w.d[i] = d
        w.u[i] = u
        # articulated inertia and bias force passed to the parent: Ia = IA - U U^T / d,
        # pa = pA + Ia c + U u / d
        for r_ in range(6):
            for c_ in range(6):
                IA[r_, c_] -= U[r_] * U[c_] / d
        ci = w.c[i]
        for r_ in range(6):
            s = 0.0
            for c_ in range(6):
                s += IA[r_, c_] * ci[c_]
            pA[r_] += s + U[r_] * u / d
        _fill_X(w.Eup[i], w.rup[i], X)
        for r_ in range(6):
            for c_ in range(6):
                s = 0.0
                for m in range(6):
                    s += IA[r_, m] * X[m, c_]
                T[r_, c_] = s
        IP = w.IA[p]
        for r_ in range(6):
            for c_ in range(r_, 6):
                s = 0.0
                for m in range(6):
                    s += X[m, r_] * T[m, c_]
                IP[r_, c_] += s
                if c_ != r_:
                    IP[c_, r_] += s
        _apply_XT_force(w.Eup[i], w.rup[i], pA, w.pA[p])
    # base: IA a = -pA
    for r_ in range(6):
        w.T[0, r_] = -w.pA[0, r_]
    _solve_spd6(w.IA[0], w.T[0], w.L, w.a[0])
    for i in range(1, nb):
        p = tree.parent[i]
        k = tree.jaxis[i] + 3 * tree.jkind[i]
        ai = w.a[i]
        _apply_X_motion(w.Eup[i], w.rup[i], w.a[p], ai)
        s = 0.0
        for r_ in range(6):
            ai[r_] += w.c[i, r_]
            s += w.U[i, r_] * ai[r_]
        qddi = (w.u[i] - s) / w.d[i]
        qdd[i - 1] = qddi
        ai[k] += qddi
    E = w.E0[0]
    g = tree.gravity
    for r_ in range(3):
        a_base[r_] = w.a[0, r_]
        a_base[r_ + 3] = w.a[0, r_ + 3] + E[r_, 0] * g[0] + E[r_, 1] * g[1] + E[r_, 2] * g[2]


# ----------------------------------------------------------------------------- contact

@njit(**JIT)
def select_plane(terrain, px, py):
    """Index of the terrain plane under (px, py): the last region that contains the point,
    row 0 (the default plane, unbounded) if none. terrain rows: nx ny nz rho xmin xmax ymin ymax."""
    for j in range(terrain.shape[0] - 1, 0, -1):
        if terrain[j, 4] <= px < terrain[j, 5] and terrain[j, 6] <= py < terrain[j, 7]:
            return j
    return 0


@njit(**JIT)
def contact_forces(tree, terrain, u_def, w, u_dot):
    """Compliant terrain contact (thesis §2.3.1, spatial_v2 semantics) at every contact point.

    Needs ``kinematics`` first. Adds each point's force to ``w.fext`` of its body (body
    coordinates), fills the per-point outputs of ``w`` and writes the deformation rates."""
    K, D, mu, Kt, Dt = tree.K, tree.D, tree.mu, tree.Kt, tree.Dt
    relax = Kt / Dt
    for j in range(tree.cp_body.shape[0]):
        b = tree.cp_body[j]
        E, vb = w.E0[b], w.v[b]
        r0, r1, r2 = tree.cp_pos[j, 0], tree.cp_pos[j, 1], tree.cp_pos[j, 2]
        # point velocity in body coordinates: v_O + w × r
        c0, c1, c2 = _cross(vb[0], vb[1], vb[2], r0, r1, r2)
        b0, b1, b2 = vb[3] + c0, vb[4] + c1, vb[5] + c2
        P = w.cp_pos_world[j]
        V = w.cp_vel_world[j]
        for k in range(3):
            P[k] = w.p0[b, k] + E[0, k] * r0 + E[1, k] * r1 + E[2, k] * r2
            V[k] = E[0, k] * b0 + E[1, k] * b1 + E[2, k] * b2
        pl = select_plane(terrain, P[0], P[1])
        n0, n1, n2, rho = terrain[pl, 0], terrain[pl, 1], terrain[pl, 2], terrain[pl, 3]
        ui = u_def[3 * j:3 * j + 3]
        un = n0 * ui[0] + n1 * ui[1] + n2 * ui[2]
        t0, t1, t2 = ui[0] - un * n0, ui[1] - un * n1, ui[2] - un * n2  # tangential part
        delta = n0 * P[0] + n1 * P[1] + n2 * P[2] - rho
        N = sq = ddelta = 0.0
        if delta < 0.0:
            sq = math.sqrt(-delta)
            ddelta = n0 * V[0] + n1 * V[1] + n2 * V[2]
            N = sq * (-K * delta - D * ddelta)
        F = w.cp_force[j]
        if N > 0.0:
            vt0, vt1, vt2 = V[0] - ddelta * n0, V[1] - ddelta * n1, V[2] - ddelta * n2
            f0 = -sq * (Kt * t0 + Dt * vt0)
            f1 = -sq * (Kt * t1 + Dt * vt1)
            f2 = -sq * (Kt * t2 + Dt * vt2)
            fs = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
            limit = mu * N
            if fs > limit:
                s = limit / fs
                f0, f1, f2 = f0 * s, f1 * s, f2 * s
                # rate that makes the spring-damper reproduce exactly the cone force
                u_dot[3 * j] = -(f0 / sq + Kt * t0) / Dt
                u_dot[3 * j + 1] = -(f1 / sq + Kt * t1) / Dt
                u_dot[3 * j + 2] = -(f2 / sq + Kt * t2) / Dt
                w.cp_state[j] = 2
            else:
                u_dot[3 * j], u_dot[3 * j + 1], u_dot[3 * j + 2] = vt0, vt1, vt2
                w.cp_state[j] = 1
            F[0], F[1], F[2] = N * n0 + f0, N * n1 + f1, N * n2 + f2
        else:
            N = 0.0
            u_dot[3 * j] = -relax * t0
            u_dot[3 * j + 1] = -relax * t1
            u_dot[3 * j + 2] = -relax * t2
            F[0] = F[1] = F[2] = 0.0
            w.cp_state[j] = 0
        # a normal component of u (left by a change of plane) relaxes too
        u_dot[3 * j] -= relax * un * n0
        u_dot[3 * j + 1] -= relax * un * n1
        u_dot[3 * j + 2] -= relax * un * n2
        w.cp_normal[j] = N
        if N > 0.0:
            fb0 = E[0, 0] * F[0] + E[0, 1] * F[1] + E[0, 2] * F[2]
            fb1 = E[1, 0] * F[0] + E[1, 1] * F[1] + E[1, 2] * F[2]
            fb2 = E[2, 0] * F[0] + E[2, 1] * F[1] + E[2, 2] * F[2]
            m0, m1, m2 = _cross(r0, r1, r2, fb0, fb1, fb2)
            fe = w.fext[b]
            fe[0] += m0
            fe[1] += m1
            fe[2] += m2
            fe[3] += fb0
            fe[4] += fb1
            fe[5] += fb2


# ----------------------------------------------------------------------------- derivative

@njit(**JIT)
def derivative(tree, terrain, y, tau, w, ydot):
    """ydot = f(y): rigid-body dynamics with joint viscous friction (eq. 3.1) and terrain contact.

    ``tau`` holds the applied joint torques (one per joint); friction ``-c qd`` is added here."""
    nb = tree.parent.shape[0]
    nj = nb - 1
    x = y[0:13]
    q = y[13:13 + nj]
    qd = y[13 + nj:13 + 2 * nj]
    kinematics(tree, x, q, qd, w)
    for i in range(nb):
        for k in range(6):
            w.fext[i, k] = 0.0
    contact_forces(tree, terrain, y[13 + 2 * nj:], w, ydot[13 + 2 * nj:])
    taueff = ydot[13:13 + nj]  # the q-rate slot holds the net joint torque until ABA is done
    for j in range(nj):
        taueff[j] = tau[j] - tree.friction[j] * qd[j]
    aba(tree, taueff, w, ydot[13 + nj:13 + 2 * nj], ydot[7:13])
    for j in range(nj):
        ydot[13 + j] = qd[j]
    # quaternion rate with norm stabilisation (spatial.quat_rate)
    p0, p1, p2, p3 = y[0], y[1], y[2], y[3]
    w0, w1, w2 = y[7], y[8], y[9]
    stab = 0.1 * math.sqrt(w0 * w0 + w1 * w1 + w2 * w2) * (1.0 - (p0 * p0 + p1 * p1 + p2 * p2 + p3 * p3))
    ydot[0] = 0.5 * (-p1 * w0 - p2 * w1 - p3 * w2) + stab * p0
    ydot[1] = 0.5 * (p0 * w0 - p3 * w1 + p2 * w2) + stab * p1
    ydot[2] = 0.5 * (p3 * w0 + p0 * w1 - p1 * w2) + stab * p2
    ydot[3] = 0.5 * (-p2 * w0 + p1 * w1 + p0 * w2) + stab * p3
    # position rate: E^T v (v = linear velocity of the F1 origin, F1 coordinates)
    E = w.E0[0]
    for k in range(3):
        ydot[4 + k] = E[0, k] * y[10] + E[1, k] * y[11] + E[2, k] * y[12]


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
        finite = True
        for i in range(n):
            ytmp[i] = y[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            if not math.isfinite(ytmp[i]):
                finite = False
        if not finite:
            return step
        nrm = math.sqrt(ytmp[0] ** 2 + ytmp[1] ** 2 + ytmp[2] ** 2 + ytmp[3] ** 2)
        for i in range(n):
            y[i] = ytmp[i]
        for i in range(4):
            y[i] /= nrm
    return n_steps


# ----------------------------------------------------------------------------- packed entry points

@njit(**JIT)
def derivative_packed(tf, ti, terrain, y, tau, wf, wi, ydot):
    """:func:`derivative` on packed buffers (one cheap dispatch from Python)."""
    tree = tree_views(tf, ti)
    derivative(tree, terrain, y, tau, work_views(wf, wi, ti[0], ti[1]), ydot)


@njit(**JIT)
def rk4_advance_packed(tf, ti, terrain, y, tau, h, n_steps, wf, wi, scratch):
    """:func:`rk4_advance` on packed buffers; ``scratch`` is (5, len(y))."""
    tree = tree_views(tf, ti)
    w = work_views(wf, wi, ti[0], ti[1])
    return rk4_advance(tree, terrain, y, tau, h, n_steps, w, scratch[0], scratch[1], scratch[2],
                       scratch[3], scratch[4])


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
        finite = True
        for i in range(n):
            if not math.isfinite(y[i]):
                finite = False
        if not finite:
            return step
        nrm = math.sqrt(y[0] ** 2 + y[1] ** 2 + y[2] ** 2 + y[3] ** 2)
        for i in range(4):
            y[i] /= nrm
    return n_steps


@njit(**JIT)
def euler_advance_packed(tf, ti, terrain, y, tau, h, n_steps, wf, wi, scratch):
    """:func:`euler_advance` on packed buffers."""
    tree = tree_views(tf, ti)
    w = work_views(wf, wi, ti[0], ti[1])
    return euler_advance(tree, terrain, y, tau, h, n_steps, w, scratch[0])


# ----------------------------------------------------------------------------- Model/Data entry

@njit(**JIT)
def aba_data(fb, ib, x, q, qd, tau, f_ext, out):
    """Kinematics + ABA on the buffers of one ``dynamics.Data`` (a single dispatch from Python).

    fb = [tree floats (ib[0]), workspace floats, 13 for the normalised base state];
    ib = [len(tree floats), len(tree ints), tree ints, workspace ints]. ``f_ext``: (nb, 6) body
    forces or None. Writes out = [a_base (6), qdd (nj)]; returns False (nothing written) for a
    zero quaternion."""
    n = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2] + x[3] * x[3])
    if n == 0.0:
        return False
    ntf, nti = ib[0], ib[1]
    ti = ib[2:2 + nti]
    nb, nc = ti[0], ti[1]
    tree = tree_views(fb[:ntf], ti)
    xs = fb[fb.shape[0] - 13:]
    w = work_views(fb[ntf:fb.shape[0] - 13], ib[2 + nti:], nb, nc)
    for k in range(13):
        xs[k] = x[k] / n if k < 4 else x[k]
    kinematics(tree, xs, q, qd, w)
    for i in range(nb):
        for k in range(6):
            w.fext[i, k] = 0.0 if f_ext is None else f_ext[i, k]
    aba(tree, tau, w, out[6:], out[:6])
    return True
