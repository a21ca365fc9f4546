"""Entry points on the buffers of one ``dynamics.Data``, one dispatch from Python each: ABA,
RNEA, CRBA, kinematics and contact forces (:func:`ssmm_core.engine.dynamics.aba`,
:func:`~ssmm_core.engine.dynamics.rnea`, :func:`~ssmm_core.engine.dynamics.crba`,
:func:`~ssmm_core.engine.dynamics.kinematics`, :func:`ssmm_core.engine.contact.contact_forces`).

RNEA and CRBA are the algorithms of the numpy references ``reference.inverse_dynamics`` and
``reference.mass_matrix`` (Featherstone, RBDA §5.3 and §6.2), on the kinematics, transform and
inertia helpers of :mod:`.poses` and :mod:`.articulated` (transforms as (E, r) pairs, body
coordinates).
"""
from __future__ import annotations

import math
import types

from numba import njit

from .articulated import _apply_X_motion, _apply_XT_force, _body_force, _crba_from_transforms, aba_blocks
from .buffers import JIT, interpreted, tree_views, work_views
from .contact import (_ground, _ground_of_type, _near_group, _near_group_of_type, contact_law, select_plane,
                      surface_plane)
from .poses import tree_kinematics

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
    tree_kinematics(tree, xs, q, qd, w)
    for i in range(nb):
        for k in range(6):
            w.fext[i, k] = 0.0 if f_ext is None else f_ext[i, k]
    aba_blocks(tree, tau, w, out[6:], out[:6])
    return True


@njit(**JIT)
def _views(fb, ib):
    """(tree, work, xs): the tree and workspace of a Data's buffers and its 13 spare floats."""
    ntf, nti = ib[0], ib[1]
    ti = ib[2:2 + nti]
    tree = tree_views(fb[:ntf], ti)
    w = work_views(fb[ntf:fb.shape[0] - 13], ib[2 + nti:], ti[0], ti[1])
    return tree, w, fb[fb.shape[0] - 13:]


@njit(**JIT)
def _normalised_kinematics(fb, ib, x, q, qd):
    """(tree, work) after the kinematics at ``x`` (quaternion normalised), or None for a zero
    quaternion."""
    tree, w, xs = _views(fb, ib)
    n = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2] + x[3] * x[3])
    if n == 0.0:
        return False, tree, w
    for k in range(13):
        xs[k] = x[k] / n if k < 4 else x[k]
    tree_kinematics(tree, xs, q, qd, w)
    return True, tree, w


@njit(**JIT)
def kinematics_data(fb, ib, x, q, qd):
    """Body poses and velocities into the workspace (E0, p0, v); False for a zero quaternion."""
    return _normalised_kinematics(fb, ib, x, q, qd)[0]


@njit(**JIT)
def contact_data(fb, ib, terrain, x, q, qd, u, u_dot):
    """Kinematics, then every contact point's force: the workspace's per-point outputs and
    ``fext`` (the contact forces per body), and ``u_dot``; False for a zero quaternion."""
    ok, tree, w = _normalised_kinematics(fb, ib, x, q, qd)
    if not ok:
        return False
    for i in range(w.fext.shape[0]):
        for k in range(6):
            w.fext[i, k] = 0.0
    contact_law(tree, terrain, u, w, u_dot)
    return True


@njit(inline="always", **JIT)
def _axis(tree, i):
    """Index in a spatial vector of body i's joint axis (S_i is that unit vector)."""
    return tree.jaxis[i] + 3 * tree.jkind[i]


@njit(**JIT)
def rnea_data(fb, ib, x, q, qd, a_base, qdd, f_ext, out):
    """RNEA: out = [f_base (6), tau (nj)] for the base acceleration ``a_base`` (F1, gravity
    included) and joint accelerations ``qdd``; False (nothing written) for a zero quaternion."""
    ok, tree, w = _normalised_kinematics(fb, ib, x, q, qd)
    if not ok:
        return False
    a, f, E0, g = w.a, w.pA, w.E0[0], tree.gravity
    for k in range(3):  # a_0 = a_base - a_gravity, a_gravity = [0; E g]
        a[0, k] = a_base[k]
        a[0, 3 + k] = a_base[3 + k] - (E0[k, 0] * g[0] + E0[k, 1] * g[1] + E0[k, 2] * g[2])
    nb = tree.parent.shape[0]
    for i in range(1, nb):
        _apply_X_motion(w.Eup[i], w.rup[i], a[tree.parent[i]], a[i])
        a[i, _axis(tree, i)] += qdd[i - 1]
        for k in range(6):
            a[i, k] += w.c[i, k]
    for i in range(nb):  # f_i = I a + v x* I v - f_ext
        for k in range(6):
            w.fext[i, k] = 0.0 if f_ext is None else f_ext[i, k]
        _body_force(tree.inertia[i], w.v[i], a[i], w.fext[i], f[i])
    for i in range(nb - 1, 0, -1):
        out[5 + i] = f[i, _axis(tree, i)]
        _apply_XT_force(w.Eup[i], w.rup[i], f[i], f[tree.parent[i]])
    for k in range(6):
        out[k] = f[0, k]
    return True


@njit(**JIT)
def crba_data(fb, ib, q, M):
    """CRBA: M = H(q), the (6 + nj) square joint-space inertia matrix for the generalized
    accelerations [a_base (F1); qdd] (independent of the base pose)."""
    tree, w, xs = _views(fb, ib)
    nb = tree.parent.shape[0]
    for k in range(13):
        xs[k] = 1.0 if k == 0 else 0.0
    zero = w.d  # nb zeros: the joint rates (the transforms need only q)
    for i in range(nb):
        zero[i] = 0.0
    qw = w.u[:nb - 1]  # q copied to the workspace: a read-only q (as callers often pass) would
    for j in range(nb - 1):  # compile a second specialisation of the kinematics (~2-3 s)
        qw[j] = q[j]
    tree_kinematics(tree, xs, qw, zero[:nb - 1], w)
    _crba_from_transforms(tree, w, M, w.IA, w.U, w.pA)


#: the compiled-only stubs the entries' call trees reach, and the overloads that implement them
_OVERLOADS = {_ground: _ground_of_type, _near_group: _near_group_of_type}

#: the entries above and the terrain queries (:func:`~.contact.select_plane`,
#: :func:`~.contact.surface_plane`), interpreted (:func:`.buffers.interpreted`: the same
#: operations, nothing compiled), for callers that make a few hundred calls in a process (a
#: run's start solve: ~170 calls of ~2 ms, against ~10-15 CPU s of numba's compile for them)
INTERPRETED = types.SimpleNamespace(**{f.__name__: interpreted(f, _OVERLOADS) for f in (
    aba_data, rnea_data, crba_data, kinematics_data, contact_data, select_plane, surface_plane)})
