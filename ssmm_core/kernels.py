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
from numba.core import cgutils, types
from numba.core.imputils import impl_ret_borrowed
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array

JIT = dict(cache=True, error_model="numpy")  # no nogil: releasing the GIL costs inside FMU hosts

_TreeFields = collections.namedtuple(
    "TreeArrays",
    "parent jkind jaxis Etree rtree inertia gravity friction cp_body cp_pos K D mu Kt Dt "
    "cp_sphere cp_group_end",
)


class TreeArrays(_TreeFields):
    """Model data in numba-friendly form (see ssmm_core.dynamics.tree_arrays).
    jkind: -1 floating base, 0 revolute, 1 prismatic; jaxis: 0/1/2 for x/y/z.
    cp_sphere (NC, 4), cp_group_end (NC,): the contact points in groups of consecutive points
    on one body; for point j, the sphere (centre in body coordinates, radius; m) that holds its
    group and the index after the group's last point (the bound of
    :func:`contact_forces_bounded`). Derived from cp_body and cp_pos when not given."""

    __slots__ = ()

    def __new__(cls, parent, jkind, jaxis, Etree, rtree, inertia, gravity, friction, cp_body, cp_pos,
                K, D, mu, Kt, Dt, cp_sphere=None, cp_group_end=None):
        if cp_sphere is None or cp_group_end is None:
            cp_sphere, cp_group_end = contact_groups(cp_body, cp_pos)
        return super().__new__(cls, parent, jkind, jaxis, Etree, rtree, inertia, gravity, friction,
                               cp_body, cp_pos, K, D, mu, Kt, Dt, cp_sphere, cp_group_end)


def contact_groups(cp_body, cp_pos):
    """(cp_sphere, cp_group_end) of :class:`TreeArrays`. Each run of consecutive points on one
    body (n points) is cut into groups of about sqrt(n) (at least 4), so that the bound costs
    O(sqrt(n)) per body and only the groups near the ground are tested point by point; the
    sphere is centred on the bounding box of the group's points (consecutive rim points are
    neighbours on the rim, so the groups of a wheel are arcs)."""
    cp_body = np.asarray(cp_body)
    cp_pos = np.asarray(cp_pos, dtype=float).reshape(-1, 3)
    nc = len(cp_body)
    sphere, end = np.zeros((nc, 4)), np.zeros(nc, dtype=np.int64)
    cuts = [0] + [j for j in range(1, nc) if cp_body[j] != cp_body[j - 1]] + [nc]
    for start, stop in zip(cuts[:-1], cuts[1:]):
        size = max(4, int(round(np.sqrt(stop - start))))
        for g in range(start, stop, size):
            pts = cp_pos[g:min(g + size, stop)]
            centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
            sphere[g:g + len(pts), :3] = centre
            sphere[g:g + len(pts), 3] = np.sqrt(((pts - centre) ** 2).sum(axis=1)).max()
            end[g:g + len(pts)] = g + len(pts)
    return sphere, end


Work = collections.namedtuple(
    "Work",
    "Eup rup E0 p0 v c IA pA a U d u fext X T L "
    "cp_pos_world cp_vel_world cp_force cp_normal cp_state planes",
)
Work.__doc__ = """Per-evaluation scratch and results of the last derivative evaluation:
cp_pos_world/cp_vel_world/cp_force (NC,3) in F0, cp_normal (NC,) N, cp_state (NC,) int:
0 free, 1 sticking, 2 slipping. cp_force, cp_normal and cp_state are complete after every
evaluation; cp_pos_world and cp_vel_world only after :func:`contact_forces` (and
:func:`derivative_full`): :func:`derivative` leaves them unchanged for points it proved clear
of the ground. planes: (MAX_PLANES, 4) scratch of :func:`contact_forces_bounded`."""

#: most terrain planes near one body that the contact bound handles (more: every point evaluated)
MAX_PLANES = 8


# Packing. numba's dispatch cost grows with the number of arrays a call unboxes (~0.2 µs each:
# ~7 µs for a TreeArrays plus a Work). Entry points called once per step from Python therefore
# take the model as one float and one int array (tf, ti) and the workspace likewise (wf, wi),
# and rebuild the namedtuples of views inside compiled code (inlined, with :func:`_view`: free).
# The view functions below are the single definition of both layouts; Python fills and reads
# the buffers through the same views, made plain numpy views by :func:`_numpy_views`.

@intrinsic
def _as_shape(typingctx, buf, shape):
    """``buf`` (1-d, C-contiguous) as an array of ``shape`` (a tuple of ints whose product is
    ``len(buf)``; :func:`_view` checks it), without ``reshape``'s run-time call (~60 ns a view,
    2 µs for the views of one packed call) and without a reference to ``buf``'s memory: the
    views and the views taken of them then cost no reference counting (an atomic operation
    each, hundreds per derivative). Such a view is valid while ``buf`` lives: for the duration
    of the compiled call that received ``buf``. Returned to Python, it owns nothing: Python
    code takes its views of the buffers with :func:`_numpy_views`."""
    if not (isinstance(buf, types.Array) and buf.ndim == 1 and buf.layout == "C"
            and isinstance(shape, types.BaseTuple) and len(shape) > 0
            and all(isinstance(t, types.Integer) for t in shape)):
        return None
    result = buf.copy(ndim=len(shape), layout="C")

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, args[0])
        dims = [context.cast(builder, d, t, types.intp)
                for d, t in zip(cgutils.unpack_tuple(builder, args[1]), sig.args[1])]
        strides = [src.itemsize]
        for d in dims[:0:-1]:
            strides.insert(0, builder.mul(strides[0], d))
        out = make_array(result)(context, builder)
        populate_array(out, data=src.data, shape=dims, strides=strides, itemsize=src.itemsize,
                       meminfo=None, parent=src.parent)
        return impl_ret_borrowed(context, builder, result, out._getvalue())

    return result(buf, shape), codegen


@njit(inline="always", **JIT)
def _view(buf, o, shape):
    """buf[o:o + prod(shape)] as an array of ``shape`` (C order)."""
    n = 1
    for s in shape:
        n *= s
    if o < 0 or o + n > buf.shape[0]:
        raise IndexError("packed view outside its buffer")
    return _as_shape(buf[o:o + n], shape)


def tree_sizes(nb: int, nc: int):
    """(float, int) buffer lengths of a packed tree with nb bodies and nc contact points."""
    return 8 + nb * 48 + (nb - 1) + nc * 7, 2 + 3 * nb + 2 * nc


def work_sizes(nb: int, nc: int):
    """(float, int) buffer lengths of a packed workspace."""
    return nb * 98 + 3 * 36 + nc * 10 + 4 * MAX_PLANES, nc


@njit(inline="always", **JIT)  # inlined: the views then cost no reference counting
def tree_views(tf, ti):
    """TreeArrays of views into the packed buffers (layout: ti = [nb, nc, parent, jkind,
    jaxis, cp_body, cp_group_end]; tf = [K, D, mu, Kt, Dt, gravity(3), Etree, rtree, inertia,
    friction, cp_pos, cp_sphere])."""
    nb, nc = ti[0], ti[1]
    o = 8
    Etree = _view(tf, o, (nb, 3, 3))
    o += 9 * nb
    rtree = _view(tf, o, (nb, 3))
    o += 3 * nb
    inertia = _view(tf, o, (nb, 6, 6))
    o += 36 * nb
    friction = tf[o:o + nb - 1]
    o += nb - 1
    cp_pos = _view(tf, o, (nc, 3))
    o += 3 * nc
    cp_sphere = _view(tf, o, (nc, 4))
    oi = 2 + 3 * nb
    return TreeArrays(ti[2:2 + nb], ti[2 + nb:2 + 2 * nb], ti[2 + 2 * nb:oi], Etree, rtree,
                      inertia, tf[5:8], friction, ti[oi:oi + nc], cp_pos,
                      tf[0], tf[1], tf[2], tf[3], tf[4], cp_sphere, ti[oi + nc:oi + 2 * nc])


@njit(inline="always", **JIT)
def work_views(wf, wi, nb, nc):
    """Work of views into the packed workspace buffers."""
    o = 0
    Eup = _view(wf, o, (nb, 3, 3))
    o += 9 * nb
    rup = _view(wf, o, (nb, 3))
    o += 3 * nb
    E0 = _view(wf, o, (nb, 3, 3))
    o += 9 * nb
    p0 = _view(wf, o, (nb, 3))
    o += 3 * nb
    v = _view(wf, o, (nb, 6))
    o += 6 * nb
    c = _view(wf, o, (nb, 6))
    o += 6 * nb
    IA = _view(wf, o, (nb, 6, 6))
    o += 36 * nb
    pA = _view(wf, o, (nb, 6))
    o += 6 * nb
    a = _view(wf, o, (nb, 6))
    o += 6 * nb
    U = _view(wf, o, (nb, 6))
    o += 6 * nb
    d = wf[o:o + nb]
    o += nb
    u = wf[o:o + nb]
    o += nb
    fext = _view(wf, o, (nb, 6))
    o += 6 * nb
    X = _view(wf, o, (6, 6))
    T = _view(wf, o + 36, (6, 6))
    L = _view(wf, o + 72, (6, 6))
    o += 108
    cp_pos_world = _view(wf, o, (nc, 3))
    cp_vel_world = _view(wf, o + 3 * nc, (nc, 3))
    cp_force = _view(wf, o + 6 * nc, (nc, 3))
    cp_normal = wf[o + 9 * nc:o + 10 * nc]
    o += 10 * nc
    planes = _view(wf, o, (MAX_PLANES, 4))
    return Work(Eup, rup, E0, p0, v, c, IA, pA, a, U, d, u, fext, X, T, L,
                cp_pos_world, cp_vel_world, cp_force, cp_normal, wi[:nc], planes)


def _numpy_views(views, buffers):
    """The same views as plain numpy views of ``buffers``.

    Arrays returned by compiled code are owned by numba's runtime (or, made by :func:`_view`,
    by nothing); such arrays held by an object that lives until interpreter shutdown (an FMU
    instance in a reference cycle) were seen to corrupt the heap at exit. So Python keeps plain
    numpy views, located by address."""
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


@njit(inline="always", **JIT)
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
    _kinematics(tree, x, q, qd, w)


@njit(inline="always", **JIT)
def _kinematics(tree, x, q, qd, w):
    """:func:`kinematics`, inlined into the derivative (a call passes the ~40 arrays of the
    two namedtuples one by one, with reference counting: ~0.3 µs).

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
        if kind == 0:  # Eup = E_axis(q) Etree (table 2.5), as _joint_rotation_times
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


# ----------------------------------------------------------------------------- ABA

@njit(inline="always", **JIT)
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


@njit(inline="always", **JIT)
def _apply_X_motion(E, r, m, out):
    """out = X m for X = rot(E) xlt(r)."""
    d0, d1, d2 = _cross(r[0], r[1], r[2], m[0], m[1], m[2])
    l0, l1, l2 = m[3] - d0, m[4] - d1, m[5] - d2
    for k in range(3):
        out[k] = E[k, 0] * m[0] + E[k, 1] * m[1] + E[k, 2] * m[2]
        out[k + 3] = E[k, 0] * l0 + E[k, 1] * l1 + E[k, 2] * l2


@njit(inline="always", **JIT)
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


@njit(inline="always", **JIT)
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


@njit(inline="always", **JIT)
def _add_congruence_dense(E, r, I, X, T, IP):
    """IP += X^T I X for X = rot(E) xlt(r), with the dense 6x6 X (X, T: scratch)."""
    _fill_X(E, r, X)
    for r_ in range(6):
        for c_ in range(6):
            s = 0.0
            for m in range(6):
                s += I[r_, m] * X[m, c_]
            T[r_, c_] = s
    for r_ in range(6):
        for c_ in range(r_, 6):
            s = 0.0
            for m in range(6):
                s += X[m, r_] * T[m, c_]
            IP[r_, c_] += s
            if c_ != r_:
                IP[c_, r_] += s


@njit(inline="always", **JIT)
def _add_congruence(E, r, I, T, S, IP):
    """IP += X^T I X for X = rot(E) xlt(r) and a symmetric I, by 3x3 blocks (the plux form of
    Featherstone's RBDA §2.8 / table 2.5; T, S: 6x6 scratch).

    With rot(E)^T I rot(E) = [[A, B], [B^T, M]] (A = E^T I_11 E, B = E^T I_12 E, M = E^T I_22 E)
    and xlt(r) = [[1, 0], [-r×, 1]]: X^T I X = [[A + r× Y^T + (r× B^T)^T, Y], [Y^T, M]] with
    Y = B + r× M: about 220 multiplications instead of the dense form's 340."""
    for ro, co, dr, dc in ((0, 0, 0, 0), (0, 3, 0, 3), (3, 3, 3, 3)):
        for a in range(3):  # S = I_block E
            for b in range(3):
                S[a, b] = I[ro + a, co] * E[0, b] + I[ro + a, co + 1] * E[1, b] + I[ro + a, co + 2] * E[2, b]
        for a in range(3):  # T_block = E^T S
            for b in range(3):
                T[dr + a, dc + b] = E[0, a] * S[0, b] + E[1, a] * S[1, b] + E[2, a] * S[2, b]
    r0, r1, r2 = r[0], r[1], r[2]
    for c in range(3):  # Y[:, c] = B[:, c] + r × M[:, c], added to the off-diagonal blocks
        x0, x1, x2 = _cross(r0, r1, r2, T[3, 3 + c], T[4, 3 + c], T[5, 3 + c])
        S[0, c], S[1, c], S[2, c] = T[0, 3 + c] + x0, T[1, 3 + c] + x1, T[2, 3 + c] + x2
        for a in range(3):
            IP[a, 3 + c] += S[a, c]
            IP[3 + c, a] += S[a, c]
            IP[3 + a, 3 + c] += T[3 + a, 3 + c]
    for c in range(3):  # P[:, c] = r × Y[c, :], column c of r× Y^T
        S[3, c], S[4, c], S[5, c] = _cross(r0, r1, r2, S[c, 0], S[c, 1], S[c, 2])
    for a in range(3):
        q0, q1, q2 = _cross(r0, r1, r2, T[a, 3], T[a, 4], T[a, 5])  # row a of (r× B^T)^T
        IP[a, 0] += T[a, 0] + S[3 + a, 0] + q0
        IP[a, 1] += T[a, 1] + S[3 + a, 1] + q1
        IP[a, 2] += T[a, 2] + S[3 + a, 2] + q2


@njit(inline="always", **JIT)
def _rot_congruence(e00, e01, e02, e10, e11, e12, e20, e21, e22, m00, m01, m02, m10, m11, m12, m20, m21, m22):
    """E^T M E for 3x3 E and M given by their entries (row-major), as a 9-tuple: S = M E,
    then E^T S, summed in the order of :func:`_add_congruence` (bit-identical)."""
    s00 = m00 * e00 + m01 * e10 + m02 * e20
    s01 = m00 * e01 + m01 * e11 + m02 * e21
    s02 = m00 * e02 + m01 * e12 + m02 * e22
    s10 = m10 * e00 + m11 * e10 + m12 * e20
    s11 = m10 * e01 + m11 * e11 + m12 * e21
    s12 = m10 * e02 + m11 * e12 + m12 * e22
    s20 = m20 * e00 + m21 * e10 + m22 * e20
    s21 = m20 * e01 + m21 * e11 + m22 * e21
    s22 = m20 * e02 + m21 * e12 + m22 * e22
    return (e00 * s00 + e10 * s10 + e20 * s20, e00 * s01 + e10 * s11 + e20 * s21, e00 * s02 + e10 * s12 + e20 * s22,
            e01 * s00 + e11 * s10 + e21 * s20, e01 * s01 + e11 * s11 + e21 * s21, e01 * s02 + e11 * s12 + e21 * s22,
            e02 * s00 + e12 * s10 + e22 * s20, e02 * s01 + e12 * s11 + e22 * s21, e02 * s02 + e12 * s12 + e22 * s22)


@njit(inline="always", **JIT)
def _add_congruence_upper(Eu, ru, i, ia, IP):
    """IP += X^T Ia X for X = rot(Eu[i]) xlt(ru[i]) and the symmetric Ia given by its upper
    triangle ``ia`` (21-tuple, row by row): :func:`_add_congruence` on scalars (the same
    operations in the same order: bit-identical), Ia held in registers rather than in the
    work buffer, whose every store would force the following loads to be redone."""
    (i00, i01, i02, i03, i04, i05, i11, i12, i13, i14, i15, i22, i23, i24, i25,
     i33, i34, i35, i44, i45, i55) = ia
    e00, e01, e02 = Eu[i, 0, 0], Eu[i, 0, 1], Eu[i, 0, 2]
    e10, e11, e12 = Eu[i, 1, 0], Eu[i, 1, 1], Eu[i, 1, 2]
    e20, e21, e22 = Eu[i, 2, 0], Eu[i, 2, 1], Eu[i, 2, 2]
    r0, r1, r2 = ru[i, 0], ru[i, 1], ru[i, 2]
    A00, A01, A02, A10, A11, A12, A20, A21, A22 = _rot_congruence(
        e00, e01, e02, e10, e11, e12, e20, e21, e22, i00, i01, i02, i01, i11, i12, i02, i12, i22)
    B00, B01, B02, B10, B11, B12, B20, B21, B22 = _rot_congruence(
        e00, e01, e02, e10, e11, e12, e20, e21, e22, i03, i04, i05, i13, i14, i15, i23, i24, i25)
    M00, M01, M02, M10, M11, M12, M20, M21, M22 = _rot_congruence(
        e00, e01, e02, e10, e11, e12, e20, e21, e22, i33, i34, i35, i34, i44, i45, i35, i45, i55)
    # Y = B + r× M, by columns
    x0, x1, x2 = _cross(r0, r1, r2, M00, M10, M20)
    Y00, Y10, Y20 = B00 + x0, B10 + x1, B20 + x2
    x0, x1, x2 = _cross(r0, r1, r2, M01, M11, M21)
    Y01, Y11, Y21 = B01 + x0, B11 + x1, B21 + x2
    x0, x1, x2 = _cross(r0, r1, r2, M02, M12, M22)
    Y02, Y12, Y22 = B02 + x0, B12 + x1, B22 + x2
    IP[0, 3] += Y00
    IP[1, 3] += Y10
    IP[2, 3] += Y20
    IP[0, 4] += Y01
    IP[1, 4] += Y11
    IP[2, 4] += Y21
    IP[0, 5] += Y02
    IP[1, 5] += Y12
    IP[2, 5] += Y22
    IP[3, 0] += Y00
    IP[3, 1] += Y10
    IP[3, 2] += Y20
    IP[4, 0] += Y01
    IP[4, 1] += Y11
    IP[4, 2] += Y21
    IP[5, 0] += Y02
    IP[5, 1] += Y12
    IP[5, 2] += Y22
    IP[3, 3] += M00
    IP[3, 4] += M01
    IP[3, 5] += M02
    IP[4, 3] += M10
    IP[4, 4] += M11
    IP[4, 5] += M12
    IP[5, 3] += M20
    IP[5, 4] += M21
    IP[5, 5] += M22
    # P = r× Y^T (column c: r × row c of Y), q = rows of (r× B^T)^T
    P00, P10, P20 = _cross(r0, r1, r2, Y00, Y01, Y02)
    P01, P11, P21 = _cross(r0, r1, r2, Y10, Y11, Y12)
    P02, P12, P22 = _cross(r0, r1, r2, Y20, Y21, Y22)
    q0, q1, q2 = _cross(r0, r1, r2, B00, B01, B02)
    IP[0, 0] += A00 + P00 + q0
    IP[0, 1] += A01 + P01 + q1
    IP[0, 2] += A02 + P02 + q2
    q0, q1, q2 = _cross(r0, r1, r2, B10, B11, B12)
    IP[1, 0] += A10 + P10 + q0
    IP[1, 1] += A11 + P11 + q1
    IP[1, 2] += A12 + P12 + q2
    q0, q1, q2 = _cross(r0, r1, r2, B20, B21, B22)
    IP[2, 0] += A20 + P20 + q0
    IP[2, 1] += A21 + P21 + q1
    IP[2, 2] += A22 + P22 + q2


@njit(inline="always", **JIT)
def _aba_backward_body(tree, tau, w, i):
    """One body of the block-form ABA's backward pass on scalars: U, d, u of body i, its
    articulated inertia Ia = IA - U U^T / d and bias pa = pA + Ia c + U u / d (written back to
    w.IA[i], w.pA[i]), both passed to the parent. The operations of the array form of
    :func:`_aba` in the same order (bit-identical)."""
    IAw, pAw, Uw = w.IA, w.pA, w.U
    p = tree.parent[i]
    k = tree.jaxis[i] + 3 * tree.jkind[i]
    U0, U1, U2, U3, U4, U5 = IAw[i, 0, k], IAw[i, 1, k], IAw[i, 2, k], IAw[i, 3, k], IAw[i, 4, k], IAw[i, 5, k]
    d = IAw[i, k, k]
    u = tau[i - 1] - pAw[i, k]
    Uw[i, 0], Uw[i, 1], Uw[i, 2], Uw[i, 3], Uw[i, 4], Uw[i, 5] = U0, U1, U2, U3, U4, U5
    w.d[i] = d
    w.u[i] = u
    dinv = 1.0 / d
    V0, V1, V2, V3, V4 = U0 * dinv, U1 * dinv, U2 * dinv, U3 * dinv, U4 * dinv
    V5 = U5 * dinv
    i00, i01, i02 = IAw[i, 0, 0] - V0 * U0, IAw[i, 0, 1] - V0 * U1, IAw[i, 0, 2] - V0 * U2
    i03, i04, i05 = IAw[i, 0, 3] - V0 * U3, IAw[i, 0, 4] - V0 * U4, IAw[i, 0, 5] - V0 * U5
    i11, i12, i13 = IAw[i, 1, 1] - V1 * U1, IAw[i, 1, 2] - V1 * U2, IAw[i, 1, 3] - V1 * U3
    i14, i15 = IAw[i, 1, 4] - V1 * U4, IAw[i, 1, 5] - V1 * U5
    i22, i23, i24, i25 = IAw[i, 2, 2] - V2 * U2, IAw[i, 2, 3] - V2 * U3, IAw[i, 2, 4] - V2 * U4, IAw[i, 2, 5] - V2 * U5
    i33, i34, i35 = IAw[i, 3, 3] - V3 * U3, IAw[i, 3, 4] - V3 * U4, IAw[i, 3, 5] - V3 * U5
    i44, i45, i55 = IAw[i, 4, 4] - V4 * U4, IAw[i, 4, 5] - V4 * U5, IAw[i, 5, 5] - V5 * U5
    ia = (i00, i01, i02, i03, i04, i05, i11, i12, i13, i14, i15, i22, i23, i24, i25,
          i33, i34, i35, i44, i45, i55)
    _store_symmetric(ia, IAw, i)
    c0, c1, c2, c3, c4, c5 = w.c[i, 0], w.c[i, 1], w.c[i, 2], w.c[i, 3], w.c[i, 4], w.c[i, 5]
    s0 = i00 * c0 + i01 * c1 + i02 * c2 + i03 * c3 + i04 * c4 + i05 * c5
    s1 = i01 * c0 + i11 * c1 + i12 * c2 + i13 * c3 + i14 * c4 + i15 * c5
    s2 = i02 * c0 + i12 * c1 + i22 * c2 + i23 * c3 + i24 * c4 + i25 * c5
    s3 = i03 * c0 + i13 * c1 + i23 * c2 + i33 * c3 + i34 * c4 + i35 * c5
    s4 = i04 * c0 + i14 * c1 + i24 * c2 + i34 * c3 + i44 * c4 + i45 * c5
    s5 = i05 * c0 + i15 * c1 + i25 * c2 + i35 * c3 + i45 * c4 + i55 * c5
    pAw[i, 0] += s0 + U0 * u / d
    pAw[i, 1] += s1 + U1 * u / d
    pAw[i, 2] += s2 + U2 * u / d
    pAw[i, 3] += s3 + U3 * u / d
    pAw[i, 4] += s4 + U4 * u / d
    pAw[i, 5] += s5 + U5 * u / d
    _add_congruence_upper(w.Eup, w.rup, i, ia, IAw[p])
    _apply_XT_force(w.Eup[i], w.rup[i], pAw[i], pAw[p])


@njit(inline="always", **JIT)
def _aba_forward_body(tree, w, qdd, i):
    """One body of the ABA's forward pass on scalars: a_i = Xup a_p + c_i, then
    qdd = (u - U·a_i) / d and a_i += S qdd (the array form's operations in the same order)."""
    Eu, ru, A = w.Eup, w.rup, w.a
    p = tree.parent[i]
    k = tree.jaxis[i] + 3 * tree.jkind[i]
    m0, m1, m2, m3, m4, m5 = A[p, 0], A[p, 1], A[p, 2], A[p, 3], A[p, 4], A[p, 5]
    e00, e01, e02 = Eu[i, 0, 0], Eu[i, 0, 1], Eu[i, 0, 2]
    e10, e11, e12 = Eu[i, 1, 0], Eu[i, 1, 1], Eu[i, 1, 2]
    e20, e21, e22 = Eu[i, 2, 0], Eu[i, 2, 1], Eu[i, 2, 2]
    d0, d1, d2 = _cross(ru[i, 0], ru[i, 1], ru[i, 2], m0, m1, m2)
    l0, l1, l2 = m3 - d0, m4 - d1, m5 - d2
    C = w.c
    a0 = (e00 * m0 + e01 * m1 + e02 * m2) + C[i, 0]
    a1 = (e10 * m0 + e11 * m1 + e12 * m2) + C[i, 1]
    a2 = (e20 * m0 + e21 * m1 + e22 * m2) + C[i, 2]
    a3 = (e00 * l0 + e01 * l1 + e02 * l2) + C[i, 3]
    a4 = (e10 * l0 + e11 * l1 + e12 * l2) + C[i, 4]
    a5 = (e20 * l0 + e21 * l1 + e22 * l2) + C[i, 5]
    U = w.U
    s = U[i, 0] * a0 + U[i, 1] * a1 + U[i, 2] * a2 + U[i, 3] * a3 + U[i, 4] * a4 + U[i, 5] * a5
    qddi = (w.u[i] - s) / w.d[i]
    qdd[i - 1] = qddi
    A[i, 0], A[i, 1], A[i, 2], A[i, 3], A[i, 4], A[i, 5] = a0, a1, a2, a3, a4, a5
    A[i, k] += qddi


@njit(inline="always", **JIT)
def _store_symmetric(ia, IA, i):
    """IA[i] = the symmetric 6x6 matrix of upper triangle ``ia`` (21-tuple, row by row)."""
    (i00, i01, i02, i03, i04, i05, i11, i12, i13, i14, i15, i22, i23, i24, i25,
     i33, i34, i35, i44, i45, i55) = ia
    IA[i, 0, 0], IA[i, 0, 1], IA[i, 0, 2], IA[i, 0, 3], IA[i, 0, 4], IA[i, 0, 5] = i00, i01, i02, i03, i04, i05
    IA[i, 1, 0], IA[i, 1, 1], IA[i, 1, 2], IA[i, 1, 3], IA[i, 1, 4], IA[i, 1, 5] = i01, i11, i12, i13, i14, i15
    IA[i, 2, 0], IA[i, 2, 1], IA[i, 2, 2], IA[i, 2, 3], IA[i, 2, 4], IA[i, 2, 5] = i02, i12, i22, i23, i24, i25
    IA[i, 3, 0], IA[i, 3, 1], IA[i, 3, 2], IA[i, 3, 3], IA[i, 3, 4], IA[i, 3, 5] = i03, i13, i23, i33, i34, i35
    IA[i, 4, 0], IA[i, 4, 1], IA[i, 4, 2], IA[i, 4, 3], IA[i, 4, 4], IA[i, 4, 5] = i04, i14, i24, i34, i44, i45
    IA[i, 5, 0], IA[i, 5, 1], IA[i, 5, 2], IA[i, 5, 3], IA[i, 5, 4], IA[i, 5, 5] = i05, i15, i25, i35, i45, i55


@njit(**JIT)
def aba(tree, tau, w, qdd, a_base):
    """Floating-base Articulated Body Algorithm (Featherstone ch. 9, thesis §2.5).

    Needs ``kinematics`` first and the external spatial forces in ``w.fext`` (body coordinates).
    Writes the joint accelerations ``qdd`` and the base spatial acceleration ``a_base`` (F1
    coordinates, gravity included). Gravity enters as a fictitious acceleration of the world,
    so the recursion itself runs without it (spatial_v2's FDfb does the same). The articulated
    inertias pass to the parents by 3x3 blocks (:func:`_add_congruence`)."""
    _aba(tree, tau, w, qdd, a_base, True)


@njit(**JIT)
def aba_dense(tree, tau, w, qdd, a_base):
    """:func:`aba` with dense 6x6 transform products: the reference of the block form."""
    _aba(tree, tau, w, qdd, a_base, False)


@njit(inline="always", **JIT)
def _aba(tree, tau, w, qdd, a_base, blocked):
    nb = tree.parent.shape[0]
    for i in range(nb):
        for r_ in range(6):
            for c_ in range(6):
                w.IA[i, r_, c_] = tree.inertia[i, r_, c_]
        _bias_force(tree.inertia[i], w.v[i], w.fext[i], w.pA[i])
    X, T = w.X, w.T
    for i in range(nb - 1, 0, -1):
        if blocked:
            _aba_backward_body(tree, tau, w, i)
            continue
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
        if blocked:  # one division, and the upper triangle of the symmetric Ia mirrored
            dinv = 1.0 / d
            for r_ in range(6):
                Ur = U[r_] * dinv
                for c_ in range(r_, 6):
                    IA[r_, c_] -= Ur * U[c_]
                    IA[c_, r_] = IA[r_, c_]
        else:
            for r_ in range(6):
                for c_ in range(6):
                    IA[r_, c_] -= U[r_] * U[c_] / d
        ci = w.c[i]
        for r_ in range(6):
            s = 0.0
            for c_ in range(6):
                s += IA[r_, c_] * ci[c_]
            pA[r_] += s + U[r_] * u / d
        if blocked:
            _add_congruence(w.Eup[i], w.rup[i], IA, T, w.L, w.IA[p])
        else:
            _add_congruence_dense(w.Eup[i], w.rup[i], IA, X, T, w.IA[p])
        _apply_XT_force(w.Eup[i], w.rup[i], pA, w.pA[p])
    # base: IA a = -pA
    for r_ in range(6):
        w.T[0, r_] = -w.pA[0, r_]
    _solve_spd6(w.IA[0], w.T[0], w.L, w.a[0])
    for i in range(1, nb):
        if blocked:
            _aba_forward_body(tree, w, qdd, i)
            continue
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
    _contact_forces(tree, terrain, u_def, w, u_dot, False)


@njit(**JIT)
def contact_forces_bounded(tree, terrain, u_def, w, u_dot):
    """:func:`contact_forces` with a cost that grows with the points near the ground.

    For each group of points (``tree.cp_sphere``), the terrain planes that may reach its
    bounding sphere are found first; a point above every one of them by more than a round-off
    margin is free (its force is exactly zero): only its outputs and deformation rate are
    written, not its position and velocity. The results equal those of :func:`contact_forces`
    to round-off (the free rate ``-(Kt/Dt) u`` is summed in one term instead of two)."""
    _contact_forces(tree, terrain, u_def, w, u_dot, True)


@njit(inline="always", **JIT)
def _contact_forces(tree, terrain, u_def, w, u_dot, bounded):
    K, D, mu, Kt, Dt = tree.K, tree.D, tree.mu, tree.Kt, tree.Dt
    relax = Kt / Dt
    # the arrays taken out of the namedtuples once, and scalars and 2-d indexing below (no
    # views): an array fetched or a view made inside the loop costs reference counting on
    # every iteration, evaluated point or not
    E, vb, p0, planes, fe = w.E0, w.v, w.p0, w.planes, w.fext
    cp_body, cp_pos, sphere, group_end = tree.cp_body, tree.cp_pos, tree.cp_sphere, tree.cp_group_end
    cp_pos_world, cp_vel_world, cp_force, cp_normal, cp_state = (
        w.cp_pos_world, w.cp_vel_world, w.cp_force, w.cp_normal, w.cp_state)
    nc = cp_body.shape[0]
    # every point's deformation relaxes as if free, in one loop over the contiguous rates
    # (per point inside the free runs, these stores were a third of the bounded contact's
    # time); the points evaluated below overwrite theirs
    for k in range(3 * nc):
        u_dot[k] = -relax * u_def[k]
    start = 0
    free_from = 0  # the points free_from..start-1 are free, their outputs not yet written
    bcur = -1  # the body whose pose and velocity are loaded below
    e00 = e01 = e02 = e10 = e11 = e12 = e20 = e21 = e22 = 0.0
    o0 = o1 = o2 = w0 = w1 = w2 = l0 = l1 = l2 = 0.0
    while start < nc:  # over the groups of points (bounded), or all points as one group
        end, n_planes = nc, -1
        if bounded:
            end = group_end[start]
            n_planes = _planes_near_group(E, p0, sphere, terrain, planes, cp_body[start], start)
        if n_planes == 0:  # the whole group is clear of the ground: written with the next run
            start = end
            continue
        for j in range(start, end):
            b = cp_body[j]
            if n_planes > 0 and _clear_of_planes(planes, n_planes, cp_pos, j):
                continue
            # the free points before this one, in one loop (one per group cost ~50 ns each)
            _free_points(cp_force, cp_normal, cp_state, free_from, j)
            free_from = j + 1
            if b != bcur:  # each body's pose and velocity loaded once, not once a point
                bcur = b
                e00, e01, e02 = E[b, 0, 0], E[b, 0, 1], E[b, 0, 2]
                e10, e11, e12 = E[b, 1, 0], E[b, 1, 1], E[b, 1, 2]
                e20, e21, e22 = E[b, 2, 0], E[b, 2, 1], E[b, 2, 2]
                o0, o1, o2 = p0[b, 0], p0[b, 1], p0[b, 2]
                w0, w1, w2, l0, l1, l2 = vb[b, 0], vb[b, 1], vb[b, 2], vb[b, 3], vb[b, 4], vb[b, 5]
            r0, r1, r2 = cp_pos[j, 0], cp_pos[j, 1], cp_pos[j, 2]
            # point velocity in body coordinates: v_O + w × r
            c0, c1, c2 = _cross(w0, w1, w2, r0, r1, r2)
            b0, b1, b2 = l0 + c0, l1 + c1, l2 + c2
            P0 = o0 + e00 * r0 + e10 * r1 + e20 * r2
            P1 = o1 + e01 * r0 + e11 * r1 + e21 * r2
            P2 = o2 + e02 * r0 + e12 * r1 + e22 * r2
            V0 = e00 * b0 + e10 * b1 + e20 * b2
            V1 = e01 * b0 + e11 * b1 + e21 * b2
            V2 = e02 * b0 + e12 * b1 + e22 * b2
            cp_pos_world[j, 0], cp_pos_world[j, 1], cp_pos_world[j, 2] = P0, P1, P2
            cp_vel_world[j, 0], cp_vel_world[j, 1], cp_vel_world[j, 2] = V0, V1, V2
            pl = _select_plane(terrain, P0, P1)
            n0, n1, n2, rho = terrain[pl, 0], terrain[pl, 1], terrain[pl, 2], terrain[pl, 3]
            u0, u1, u2 = u_def[3 * j], u_def[3 * j + 1], u_def[3 * j + 2]
            un = n0 * u0 + n1 * u1 + n2 * u2
            t0, t1, t2 = u0 - un * n0, u1 - un * n1, u2 - un * n2  # tangential part
            delta = n0 * P0 + n1 * P1 + n2 * P2 - rho
            N = sq = ddelta = 0.0
            if delta < 0.0:
                sq = math.sqrt(-delta)
                ddelta = n0 * V0 + n1 * V1 + n2 * V2
                N = sq * (-K * delta - D * ddelta)
            F0 = F1 = F2 = 0.0
            if N > 0.0:
                vt0, vt1, vt2 = V0 - ddelta * n0, V1 - ddelta * n1, V2 - ddelta * n2
                f0 = -sq * (Kt * t0 + Dt * vt0)
                f1 = -sq * (Kt * t1 + Dt * vt1)
                f2 = -sq * (Kt * t2 + Dt * vt2)
                fs = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
                limit = mu * N
                if fs > limit:
                    s = limit / fs
                    f0, f1, f2 = f0 * s, f1 * s, f2 * s
                    # rate that makes the spring-damper reproduce exactly the cone force
                    d0 = -(f0 / sq + Kt * t0) / Dt
                    d1 = -(f1 / sq + Kt * t1) / Dt
                    d2 = -(f2 / sq + Kt * t2) / Dt
                    cp_state[j] = 2
                else:
                    d0, d1, d2 = vt0, vt1, vt2
                    cp_state[j] = 1
                F0, F1, F2 = N * n0 + f0, N * n1 + f1, N * n2 + f2
            else:
                N = 0.0
                d0, d1, d2 = -relax * t0, -relax * t1, -relax * t2
                cp_state[j] = 0
            cp_force[j, 0], cp_force[j, 1], cp_force[j, 2] = F0, F1, F2
            # a normal component of u (left by a change of plane) relaxes too
            u_dot[3 * j] = d0 - relax * un * n0
            u_dot[3 * j + 1] = d1 - relax * un * n1
            u_dot[3 * j + 2] = d2 - relax * un * n2
            cp_normal[j] = N
            if N > 0.0:
                fb0 = e00 * F0 + e01 * F1 + e02 * F2
                fb1 = e10 * F0 + e11 * F1 + e12 * F2
                fb2 = e20 * F0 + e21 * F1 + e22 * F2
                m0, m1, m2 = _cross(r0, r1, r2, fb0, fb1, fb2)
                fe[b, 0] += m0
                fe[b, 1] += m1
                fe[b, 2] += m2
                fe[b, 3] += fb0
                fe[b, 4] += fb1
                fe[b, 5] += fb2
        start = end
    _free_points(cp_force, cp_normal, cp_state, free_from, nc)


@njit(inline="always", **JIT)
def _select_plane(terrain, px, py):
    """:func:`select_plane` inlined into the contact loop."""
    for j in range(terrain.shape[0] - 1, 0, -1):
        if terrain[j, 4] <= px < terrain[j, 5] and terrain[j, 6] <= py < terrain[j, 7]:
            return j
    return 0


@njit(inline="always", **JIT)  # inlined: passing the namedtuples costs more than the body
def _planes_near_group(E0, p0, cp_sphere, terrain, planes, b, j):
    """Write into ``planes`` the terrain planes that may touch a point of the group of point
    ``j`` (on body ``b``), as rows (m, s) in body coordinates: a point r is clear of the plane
    if m·r + s > 0 (s includes the round-off margin). Returns their number, or -1 if there are
    more than MAX_PLANES (then every point is evaluated).

    A point's plane is row 0 or a region holding the point (:func:`select_plane`), so only
    row 0 and the regions that overlap the x-y box of the group's sphere are candidates; of
    those, the planes the sphere is clear of are dropped."""
    E, p = E0[b], p0[b]  # (E0, p0 of the Work, cp_sphere of the TreeArrays)
    c0, c1, c2, R = cp_sphere[j, 0], cp_sphere[j, 1], cp_sphere[j, 2], cp_sphere[j, 3]
    C0 = p[0] + E[0, 0] * c0 + E[1, 0] * c1 + E[2, 0] * c2
    C1 = p[1] + E[0, 1] * c0 + E[1, 1] * c1 + E[2, 1] * c2
    C2 = p[2] + E[0, 2] * c0 + E[1, 2] * c1 + E[2, 2] * c2
    # round-off of a point's distance, computed as in _contact_forces, is far below this (m)
    scale = 1.0 + abs(p[0]) + abs(p[1]) + abs(p[2]) + R
    reach = R + 1e-9 * scale
    n = 0
    for pl in range(terrain.shape[0]):
        if pl > 0 and not (C0 + reach >= terrain[pl, 4] and C0 - reach < terrain[pl, 5]
                           and C1 + reach >= terrain[pl, 6] and C1 - reach < terrain[pl, 7]):
            continue
        n0, n1, n2, rho = terrain[pl, 0], terrain[pl, 1], terrain[pl, 2], terrain[pl, 3]
        norm = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        margin = 1e-9 * (scale + abs(rho)) * (1.0 + norm)
        s = n0 * p[0] + n1 * p[1] + n2 * p[2] - rho - margin
        m0 = E[0, 0] * n0 + E[0, 1] * n1 + E[0, 2] * n2  # E n: the normal in body coordinates
        m1 = E[1, 0] * n0 + E[1, 1] * n1 + E[1, 2] * n2
        m2 = E[2, 0] * n0 + E[2, 1] * n1 + E[2, 2] * n2
        if m0 * c0 + m1 * c1 + m2 * c2 + s - norm * R > 0.0:
            continue  # the whole sphere is above this plane (false for NaN: kept)
        if n == MAX_PLANES:
            return -1
        planes[n, 0], planes[n, 1], planes[n, 2], planes[n, 3] = m0, m1, m2, s
        n += 1
    return n


@njit(inline="always", **JIT)
def _free_points(cp_force, cp_normal, cp_state, start, end):
    """Outputs of points start..end-1, clear of the ground: no force, state 0 (their rates are
    already written). Only the points that were in contact are written: state 0 is only ever
    stored together with a zero force and normal force, so the others hold them already."""
    for j in range(start, end):
        if cp_state[j] != 0:
            cp_force[j, 0] = 0.0
            cp_force[j, 1] = 0.0
            cp_force[j, 2] = 0.0
            cp_normal[j] = 0.0
            cp_state[j] = 0


@njit(inline="always", **JIT)
def _clear_of_planes(planes, n, r, j):
    """True if the body point r[j] is above each of the first n rows of ``planes``."""
    for k in range(n):
        if not planes[k, 0] * r[j, 0] + planes[k, 1] * r[j, 1] + planes[k, 2] * r[j, 2] + planes[k, 3] > 0.0:
            return False
    return True


# ----------------------------------------------------------------------------- derivative

@njit(fastmath={"contract"}, **JIT)
def derivative(tree, terrain, y, tau, w, ydot):
    """ydot = f(y): rigid-body dynamics with joint viscous friction (eq. 3.1) and terrain contact.

    ``tau`` holds the applied joint torques (one per joint); friction ``-c qd`` is added here.
    Contact through :func:`contact_forces_bounded`: the points proved clear of the ground cost
    almost nothing and keep their last ``w.cp_pos_world`` and ``w.cp_vel_world``. Compiled with
    contracted multiply-adds (fused, one rounding instead of two; a quarter of the time): the
    results differ from :func:`derivative_full`'s by round-off (~1e-14 relative)."""
    _derivative(tree, terrain, y, tau, w, ydot, True, True)


@njit(**JIT)
def derivative_full(tree, terrain, y, tau, w, ydot):
    """:func:`derivative` evaluating the contact law at every point (:func:`contact_forces`):
    the same ydot to round-off, and the world position and velocity of every point in ``w``."""
    _derivative(tree, terrain, y, tau, w, ydot, False, True)


@njit(inline="always", **JIT)
def _derivative(tree, terrain, y, tau, w, ydot, bounded, blocked):
    """The derivative; ``bounded``: contact_forces_bounded (else every point), ``blocked``:
    the block-form ABA (else aba_dense). Both False: the plain path, for the benchmark."""
    nb = tree.parent.shape[0]
    nj = nb - 1
    x = y[0:13]
    q = y[13:13 + nj]
    qd = y[13 + nj:13 + 2 * nj]
    # the parts inlined, not called: a call passes the ~40 arrays of the two namedtuples one
    # by one, with reference counting (~0.3 µs a call; a fifth of the derivative)
    _kinematics(tree, x, q, qd, w)
    fext = w.fext
    for i in range(nb):
        for k in range(6):
            fext[i, k] = 0.0
    _contact_forces(tree, terrain, y[13 + 2 * nj:], w, ydot[13 + 2 * nj:], bounded)
    taueff = ydot[13:13 + nj]  # the q-rate slot holds the net joint torque until ABA is done
    for j in range(nj):
        taueff[j] = tau[j] - tree.friction[j] * qd[j]
    _aba(tree, taueff, w, ydot[13 + nj:13 + 2 * nj], ydot[7:13], blocked)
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


#: state entries smaller than this are set to zero after each step (see :func:`_finite_flushed`)
TINY = 1e-150


@njit(inline="always", **JIT)
def _finite_flushed(y):
    """True if every entry of ``y`` is finite; entries below TINY in magnitude set to zero.

    They carry no physics, but left alone they end as subnormal numbers, on which the
    processor spends ~100 times longer per operation: the deformation of a point off the
    ground decays by (1 - h Kt/Dt) a step and, rounded, stops at the smallest subnormal
    (5e-324 m) for good; tens of such points made a step several times slower. Above
    sqrt(smallest normal), so that a product of two entries is not subnormal either."""
    finite = True
    for i in range(y.shape[0]):
        v = y[i]
        if not math.isfinite(v):
            finite = False
        elif abs(v) < TINY:
            y[i] = 0.0
    return finite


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


# ----------------------------------------------------------------------------- packed entry points

@njit(**JIT)
def derivative_packed(tf, ti, terrain, y, tau, wf, wi, ydot):
    """:func:`derivative_full` on packed buffers (one cheap dispatch from Python): a call from
    Python refreshes every per-point output, positions and velocities included."""
    tree = tree_views(tf, ti)
    derivative_full(tree, terrain, y, tau, work_views(wf, wi, ti[0], ti[1]), ydot)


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
        if not _finite_flushed(y):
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


# ----------------------------------------------------------------------------- Simulator entry

# One Simulator.advance call from Python is one dispatch of four arrays and a float: the
# packed tree, the workspace, the integrator's scratch, the torques and the step length all
# live in one float buffer ``fb`` and one int buffer ``ib`` (layout: :func:`sim_offsets`), so
# the dispatch unboxes two arrays for them, not ten.

#: ib = [len(tree floats), len(tree ints), len(work floats), len(y), n_joints, tree ints, work ints]
SIM_HEADER = 5
#: status codes of :func:`rk4_advance_sim` / :func:`euler_advance_sim`
SIM_OK, SIM_BAD_TORQUE, SIM_NOT_FINITE = 0, 1, 2


@njit(**JIT)
def sim_offsets(ib):
    """Offsets in ``fb`` of (work floats, scratch (6, len(y)), torques given, torques held,
    [h, steps done, steps asked]); the tree floats start at 0."""
    ntf, nwf, n, nj = ib[0], ib[2], ib[3], ib[4]
    work = ntf
    scratch = work + nwf
    tau_in = scratch + 6 * n
    tau = tau_in + nj
    return work, scratch, tau_in, tau, tau + nj


def make_sim_buffers(tf, ti, nb: int, nc: int, n: int, h: float):
    """(fb, ib) of a Simulator: the packed tree (tf, ti) copied in, zeroed work and scratch, the
    internal step ``h`` (s) stored; ``n`` is the state size."""
    nwf, nwi = work_sizes(nb, nc)
    ib = np.zeros(SIM_HEADER + len(ti) + nwi, dtype=np.int64)
    ib[:SIM_HEADER] = len(tf), len(ti), nwf, n, nb - 1
    ib[SIM_HEADER:SIM_HEADER + len(ti)] = ti
    fb = np.zeros(sim_offsets(ib)[-1] + 3)
    fb[:len(tf)] = tf
    fb[-3] = h
    return fb, ib


@njit(inline="always", **JIT)
def _advance_sim(fb, ib, terrain, y, dt, rk4):
    """Hold the torques given (fb) if all finite, advance a copy of ``y`` by ``dt`` s in
    ceil(dt/h) equal steps and write it back only if it stayed finite. Returns a status code."""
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
    if rk4:
        done = rk4_advance(tree, terrain, yw, tau, h, steps, w, s[0], s[1], s[2], s[3], s[4])
    else:
        done = euler_advance(tree, terrain, yw, tau, h, steps, w, s[0])
    if done < steps:
        fb[o_tail + 1], fb[o_tail + 2] = done, steps
        return SIM_NOT_FINITE
    for i in range(n):
        y[i] = yw[i]
    return SIM_OK


@njit(**JIT)
def rk4_advance_sim(fb, ib, terrain, y, dt):
    """Simulator.advance with RK4 on the buffers of :func:`make_sim_buffers`."""
    return _advance_sim(fb, ib, terrain, y, dt, True)


@njit(**JIT)
def euler_advance_sim(fb, ib, terrain, y, dt):
    """Simulator.advance with semi-implicit Euler on the buffers of :func:`make_sim_buffers`."""
    return _advance_sim(fb, ib, terrain, y, dt, False)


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
