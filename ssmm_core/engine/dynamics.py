"""Rigid-body dynamics of the kinematic tree on a Model and its Data, Pinocchio-shaped
(``from ssmm_core import aba, rnea, crba, kinematics, Data``):

* :func:`aba` — the floating-base Articulated Body Algorithm (thesis §2.5);
* :func:`rnea` — the Recursive Newton-Euler Algorithm (inverse dynamics);
* :func:`crba` — the Composite Rigid Body Algorithm (joint-space inertia matrix);
* :func:`kinematics` — body poses and velocities;

each compiled (:mod:`ssmm_core.kernels`), one dispatch a call, into a :class:`Data` made once
per model. They take the base state ``x`` (13, layout in :mod:`ssmm_core.kernels`), joint
positions, velocities, torques (one per non-base joint: wheels, then arm) and optional external
spatial forces ``f_ext`` ((n_bodies, 6), ``[moment; force]`` per body in that body's
coordinates, row 0 the base). The base acceleration is the spatial acceleration of the base in
F1 coordinates with gravity included (the time derivative of ``x[7:13]``). The numpy versions
of the same algorithms, for tests, are in :mod:`ssmm_core.engine.reference`.
"""
from __future__ import annotations

import weakref

import numpy as np

from .. import kernels
from . import contact_laws, spatial
from .model import JOINT_TYPES, Model

_ARRAYS: "weakref.WeakKeyDictionary[Model, kernels.TreeArrays]" = weakref.WeakKeyDictionary()
_PACKED: "weakref.WeakKeyDictionary[Model, tuple]" = weakref.WeakKeyDictionary()


def tree_arrays(model: Model) -> kernels.TreeArrays:
    """The model's data as the arrays the compiled kernels take (built once per model)."""
    arrays = _ARRAYS.get(model)
    if arrays is None:
        kinds = [(-1, 0)] + [JOINT_TYPES[t] for t in model.joint_type[1:]]
        E, r = zip(*(spatial.plux_parts(X) for X in model.Xtree))
        c = model.contact
        arrays = kernels.TreeArrays(
            parent=np.ascontiguousarray(model.parent, dtype=np.int64),
            jkind=np.array([k for k, _ in kinds], dtype=np.int64),
            jaxis=np.array([a for _, a in kinds], dtype=np.int64),
            Etree=np.ascontiguousarray(E), rtree=np.ascontiguousarray(r),
            inertia=np.ascontiguousarray(model.inertia), gravity=np.array(model.gravity),
            friction=np.array(model.joint_friction),
            cp_body=np.ascontiguousarray(model.contact_body, dtype=np.int64),
            cp_pos=np.ascontiguousarray(model.contact_points, dtype=float),
            K=float(c.K), D=float(c.D), mu=float(c.mu), Kt=float(c.Kt), Dt=float(c.Dt),
            law=contact_laws.law(c.law).number,
        )
        _ARRAYS[model] = arrays
    return arrays


def packed_tree(model: Model):
    """(tf, ti, tree): the model packed for the compiled entry points, and the TreeArrays of
    views into those buffers (built once per model)."""
    packed = _PACKED.get(model)
    if packed is None:
        tf, ti = kernels.pack_tree(tree_arrays(model))
        packed = _PACKED[model] = (tf, ti, kernels.packed_tree_views(tf, ti))
    return packed


def check_vector(name, value, size):
    """``value`` as a float array of length ``size``; ValueError naming it if wrong or non-finite."""
    arr = np.asarray(value, dtype=float).reshape(-1) if np.ndim(value) else np.array([value], float)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have {size} entries, got {np.shape(value)}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(f"{name}[{bad[0]}] is not finite ({arr[bad[0]]!r})")
    return arr


def check_base_state(x):
    """Validate the 13-entry base state; the quaternion must be non-zero (it is normalised)."""
    x = check_vector("x", x, 13).copy()
    nrm = np.linalg.norm(x[:4])
    if nrm < 1e-9:
        raise ValueError("x[0:4] (base quaternion) is zero")
    x[:4] /= nrm
    return x


class Data:
    """The workspace of one model, as Pinocchio's ``Data``: ``data = Data(model)`` once, then
    :func:`aba`, :func:`rnea`, :func:`crba` (model, data, ...) as often as needed, without
    allocation.

    Parameters
    ----------
    model : Model
        The model it serves (a Data is refused with another model).

    Attributes
    ----------
    a_base : ndarray, shape (6,)
        The last :func:`aba`'s base spatial acceleration (F1, gravity included; rad/s^2, m/s^2).
    qdd : ndarray, shape (nj,)
        The last :func:`aba`'s joint accelerations (rad/s^2 or m/s^2).
    f_base : ndarray, shape (6,)
        The last :func:`rnea`'s base force (F1; N m, N).
    tau : ndarray, shape (nj,)
        The last :func:`rnea`'s joint torques (N m or N).
    M : ndarray, shape (6 + nj, 6 + nj)
        The last :func:`crba`'s joint-space inertia matrix.
    work : kernels.Work
        The compiled kernels' workspace, as views: body poses ``E0``, ``p0`` and velocities
        ``v`` after :func:`kinematics`; per-point contact outputs and ``fext`` after
        :func:`ssmm_core.engine.contact.contact_forces`, with ``u_dot``.
    """

    def __init__(self, model: Model):
        tf, ti, _ = packed_tree(model)
        nf, ni = kernels.work_sizes(model.n_bodies, model.n_contact_points)
        self.model = model
        self.fb = np.concatenate([tf, np.zeros(nf + 13)])  # tree, workspace, normalised x
        self.ib = np.concatenate([np.array([tf.size, ti.size], np.int64), ti, np.zeros(ni, np.int64)])
        self.out = np.zeros(6 + model.n_joints)
        self.a_base, self.qdd = self.out[:6], self.out[6:]
        self.id_out = np.zeros(6 + model.n_joints)  # rnea: [f_base; tau]
        self.f_base, self.tau = self.id_out[:6], self.id_out[6:]
        self.M = np.zeros((6 + model.n_joints, 6 + model.n_joints))  # crba
        # the workspace as numpy views (kinematics, contact_forces read their results there)
        ntf, nti = tf.size, ti.size
        self.work = kernels.packed_work_views(self.fb[ntf:ntf + nf], self.ib[2 + nti:], model.n_bodies,
                                              model.n_contact_points)
        self.u_dot = np.zeros(3 * model.n_contact_points)  # contact_forces
        self.shapes = ((13,), (model.n_joints,), (model.n_joints,), (model.n_joints,))


def _as_input(name, value, shape, check_finite):
    """``value`` as a float64 C-contiguous array of ``shape`` (ValueError naming it if not)."""
    arr = np.ascontiguousarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if check_finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}[{np.flatnonzero(~np.isfinite(arr.ravel()))[0]}] is not finite")
    return arr


def aba(model: Model, data: Data, x, q, qd, tau, f_ext=None, check_finite=False):
    """Floating-base ABA into ``data``, Pinocchio's ``aba(model, data, q, v, tau)`` shape.

    No friction and no contact (the simulator adds those). Shapes are always checked (a wrong
    one would make the compiled code read past an array); finiteness on request.

    Parameters
    ----------
    model : Model
        The machine's kinematic tree.
    data : Data
        Work space made once with ``Data(model)`` and reused.
    x : array_like, shape (13,)
        Base state: quaternion (scalar first; normalised here), F1 origin in F0 (m), angular
        velocity in F1 (rad/s), linear velocity of the F1 origin in F1 (m/s).
    q : array_like, shape (nj,)
        Joint positions (rad or m), wheels then arm (docs/conventions.md, joint order).
    qd : array_like, shape (nj,)
        Joint velocities (rad/s or m/s).
    tau : array_like, shape (nj,)
        Applied joint torques (N m, or N for a prismatic joint).
    f_ext : array_like, shape (nb, 6), optional
        External spatial force on each of the nb bodies, body coordinates, ``[torque (N m); force (N)]``.
    check_finite : bool, optional
        Also refuse non-finite inputs (ValueError).

    Returns
    -------
    a_base : ndarray, shape (6,)
        Base spatial acceleration in F1, ``[angular (rad/s^2); linear (m/s^2)]``, gravity
        included (``data.a_base``).
    qdd : ndarray, shape (nj,)
        Joint accelerations (rad/s^2 or m/s^2; ``data.qdd``).

    Both are views of ``data``, overwritten by the next call with it.
    """
    _check_data(model, data)
    s, nj = data.shapes[0], data.shapes[1]
    # the fast path: arrays of the right shapes (numba itself checks type and dtype)
    if check_finite or not (x.__class__ is np.ndarray and q.__class__ is np.ndarray and qd.__class__ is np.ndarray
                            and tau.__class__ is np.ndarray and x.shape == s and q.shape == nj
                            and qd.shape == nj and tau.shape == nj):
        x, q, qd, tau = (_as_input(n, a, shape, check_finite)
                         for n, a, shape in zip(("x", "q", "qd", "tau"), (x, q, qd, tau), data.shapes))
    if f_ext is not None:
        f_ext = _as_input("f_ext", f_ext, (model.n_bodies, 6), check_finite)
    if not kernels.aba_data(data.fb, data.ib, x, q, qd, tau, f_ext, data.out):
        raise ValueError("x[0:4] (base quaternion) is zero")
    return data.a_base, data.qdd


def _check_data(model, data):
    if data.model is not model:
        raise ValueError("data was made for another model: use Data(model)")


def rnea(model: Model, data: Data, x, q, qd, a_base, qdd, f_ext=None, check_finite=False):
    """Floating-base RNEA into ``data`` (Pinocchio's ``rnea(model, data, q, v, a)``).

    Parameters
    ----------
    model, data, x, q, qd, f_ext, check_finite
        As for :func:`aba`.
    a_base : array_like, shape (6,)
        Base spatial acceleration in F1, gravity included, as :func:`aba` returns it.
    qdd : array_like, shape (nj,)
        Joint accelerations (rad/s^2 or m/s^2).

    Returns
    -------
    f_base : ndarray, shape (6,)
        Spatial force the base needs, F1, ``[N m; N]`` (zero for an acceleration the free base
        can have; ``data.f_base``).
    tau : ndarray, shape (nj,)
        Joint torques that give these accelerations (N m or N; ``data.tau``).

    Both are views of ``data``, overwritten by the next call with it.
    """
    _check_data(model, data)
    nj = model.n_joints
    x, q, qd, a_base, qdd = (_as_input(n, a, shape, check_finite) for n, a, shape in zip(
        ("x", "q", "qd", "a_base", "qdd"), (x, q, qd, a_base, qdd), ((13,), (nj,), (nj,), (6,), (nj,))))
    if f_ext is not None:
        f_ext = _as_input("f_ext", f_ext, (model.n_bodies, 6), check_finite)
    if not kernels.rnea_data(data.fb, data.ib, x, q, qd, a_base, qdd, f_ext, data.id_out):
        raise ValueError("x[0:4] (base quaternion) is zero")
    return data.f_base, data.tau


def crba(model: Model, data: Data, q, check_finite=False):
    """CRBA into ``data`` (Pinocchio's ``crba(model, data, q)``).

    Parameters
    ----------
    model, data, check_finite
        As for :func:`aba`.
    q : array_like, shape (nj,)
        Joint positions (rad or m).

    Returns
    -------
    M : ndarray, shape (6 + nj, 6 + nj)
        Joint-space inertia matrix for the generalized accelerations ``[a_base (F1); qdd]``
        (kg, kg m, kg m^2), so that ``M @ [a_base; qdd] + C = [0; tau]``
        (:func:`ssmm_core.engine.reference.bias_forces`); ``data.M``, overwritten by the next
        call.
    """
    _check_data(model, data)
    q = _as_input("q", q, (model.n_joints,), check_finite)
    kernels.crba_data(data.fb, data.ib, q, data.M)
    return data.M


def kinematics(model: Model, data: Data, x, q, qd, check_finite=False):
    """Forward kinematics into ``data`` (Pinocchio's ``forwardKinematics(model, data, q, v)``).

    Parameters
    ----------
    model, data, x, q, qd, check_finite
        As for :func:`aba`.

    Returns
    -------
    E0 : ndarray, shape (nb, 3, 3)
        Each body's rotation, mapping F0 to body coordinates.
    p0 : ndarray, shape (nb, 3)
        Each body's origin in F0 (m).
    v : ndarray, shape (nb, 6)
        Each body's spatial velocity in body coordinates, ``[rad/s; m/s]``.

    All three are views of ``data.work``, overwritten by the next call with ``data``.
    """
    _check_data(model, data)
    nj = model.n_joints
    x, q, qd = (_as_input(n, a, shape, check_finite)
                for n, a, shape in zip(("x", "q", "qd"), (x, q, qd), ((13,), (nj,), (nj,))))
    if not kernels.kinematics_data(data.fb, data.ib, x, q, qd):
        raise ValueError("x[0:4] (base quaternion) is zero")
    w = data.work
    return w.E0, w.p0, w.v
