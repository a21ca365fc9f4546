"""Exact Jacobians of the dynamics, Pinocchio-shaped (``from ssmm_core import
derivative_jacobians, aba_derivatives``; method and conventions: docs/linear-models.md):

* :func:`derivative_jacobians` — A = d ydot/d y and B = d ydot/d tau of the simulator's state
  derivative (floating base, joints, joint friction, compliant contact with friction) at any
  state and torques: in the state's own coordinates (the quaternion's 4 entries) or, with
  ``tangent=True``, in the minimal tangent-space form (:func:`tangent_form`);
* :func:`aba_derivatives` — d qdd/d q, d qdd/d qd and M^-1 of the bare ABA (no contact, no
  friction), as Pinocchio's ``computeABADerivatives`` returns them;
* :func:`plane_jacobians` — the derivatives of the state derivative and of every contact
  point's force by the default ground plane's inputs (normal and offset), from the same
  per-point law Jacobians and the rotation invariance of the contact law;
* :func:`contact_force_jacobians` — the derivatives of every contact point's force by the
  state (the plant outputs' C rows of the contact forces).

Computed by :func:`ssmm_core.kernels.derivatives.jacobians_data` (closed-form contact-law
derivatives per point, forward-mode derivatives of the kinematics and the RNEA), exact to
round-off; not finite differences. The results are views of buffers kept in the ``Data``
(``data.A``, ``data.B``, ``data.At``, ``data.Bt``, ``data.ddq_dq``, ``data.ddq_dv``,
``data.Minv``), overwritten by the next call with it.
"""
from __future__ import annotations

import numpy as np

from ..kernels import derivatives as kd
from ..kernels.contact import select_plane
from . import contact_laws
from .contact import Terrain
from .dynamics import Data, _as_input, _check_data, rnea, tree_arrays
from .model import Model
from .simulator import StateLayout
from .spatial import rq


#: the default ground's planes (flat, z = 0), made once
_FLAT = Terrain.flat().planes


def _buffers(data: Data, full: bool):
    """The Jacobian buffers of ``data`` (made on first use; zero where structurally zero)."""
    key = "_jacobians_full" if full else "_jacobians_aba"
    bufs = getattr(data, key, None)
    if bufs is None:
        model = data.model
        nj, nv = model.n_joints, 6 + model.n_joints
        n = StateLayout(model).size if full else 13 + 2 * nj
        bufs = (np.zeros(n), np.zeros((n, n)), np.zeros((n, nj)), np.zeros((nv, nv)), np.zeros((nv, nv)))
        setattr(data, key, bufs)
    return bufs


def _planes_of(terrain: Terrain | None):
    """The planes whose default plane :func:`plane_jacobians` moves; ValueError (one line) on a
    heightfield, which does not follow the plane (the terrain inputs)."""
    if terrain is None:
        return _FLAT
    if terrain.grid is not None:
        raise ValueError("plane_jacobians: this terrain has a heightfield, which the plane (the "
                         "terrain inputs) does not move")
    return terrain.planes


def _evaluate(model, data, y, tau, planes, full):
    ydot, A, B, M, Minv = _buffers(data, full)
    kd.jacobians_data(data.fb, data.ib, planes, y, tau, full, ydot, A, B, M, Minv)
    return ydot, A, B, Minv


def derivative_jacobians(model: Model, data: Data, y, tau, terrain: Terrain | None = None,
                         tangent: bool = False, check_finite: bool = False):
    """A = d ydot/d y and B = d ydot/d tau of ``Simulator.derivative`` at state ``y`` and joint
    torques ``tau``, exact (docs/linear-models.md).

    Parameters
    ----------
    model, data, check_finite
        As for :func:`ssmm_core.engine.dynamics.aba`.
    y : array_like, shape (n,)
        Full state (layout: ``StateLayout``; n = 13 + 2 nj + 3 n_contact_points); the
        quaternion is used as given, as the derivative uses it.
    tau : array_like, shape (nj,)
        Applied joint torques (N m, or N); the joint friction ``-c qd`` is added, as in the
        simulator.
    terrain : Terrain, optional
        The ground (default: flat, z = 0).
    tangent : bool, optional
        False (default): A (n, n) in the state's own coordinates (the quaternion's 4 entries,
        the norm stabilisation of its rate included). True: the minimal form (n - 1 square;
        :func:`tangent_form`).

    Returns
    -------
    A : ndarray
        d ydot/d y (units: those of ydot's entry over those of y's).
    B : ndarray, shape (n, nj) or (n - 1, nj)
        d ydot/d tau (only the generalized accelerations' rows are non-zero).

    Both are views of ``data`` (``data.A``, ``data.B``; the tangent form ``data.At``,
    ``data.Bt``), overwritten by the next call.
    """
    _check_data(model, data)
    n = StateLayout(model).size
    y = _as_input("y", y, (n,), check_finite)
    tau = _as_input("tau", tau, (model.n_joints,), check_finite)
    _, A, B, _ = _evaluate(model, data, y, tau, _FLAT if terrain is None else terrain.kernel_terrain, True)
    data.A, data.B = A, B
    if not tangent:
        return A, B
    if getattr(data, "At", None) is None:  # kept: a new 1 MB array a call costs its page faults
        data.At, data.Bt = np.zeros((n - 1, n - 1)), np.zeros((n - 1, model.n_joints))
    return tangent_form(model, y, A, B, (data.At, data.Bt))


def _pose_map(y):
    """(Q, R0): d quaternion/d dtheta (4, 3; G(p)/2, the quaternion rate's matrix) and
    d position/d dp (3, 3; R0 = rq(p0)^T) of the chart of :func:`tangent_map`."""
    p0, p1, p2, p3 = y[0:4]
    Q = 0.5 * np.array([[-p1, -p2, -p3], [p0, -p3, p2], [p3, p0, -p1], [-p2, p1, p0]])
    return Q, rq(y[0:4]).T


def tangent_map(y) -> np.ndarray:
    """T (n, n - 1) = dy/dz: the state's change for a change z of the tangent-space state
    ``[dtheta, dp, omega, v, q, qd, u]``, where the base pose is ``R = R0 exp(dtheta x)``,
    ``p = p0 + R0 dp`` (R0 = rq(p0)^T the base-to-world rotation; dtheta and dp in F1):
    the quaternion moves by ``G(p) dtheta / 2`` (its rate's matrix), the position by R0 dp."""
    y = np.asarray(y, float)
    n = len(y)
    T = np.zeros((n, n - 1))
    T[0:4, 0:3], T[4:7, 3:6] = _pose_map(y)
    T[7:, 6:] = np.eye(n - 7)
    return T


def tangent_form(model: Model, y, A, B, out=None):
    """(A_t, B_t) (n - 1 rows and columns): A and B of :func:`derivative_jacobians` in the
    tangent-space state of :func:`tangent_map`. Its pose rows are the chart's:
    ``dtheta_dot = omega - omega x dtheta / 2``, ``dp_dot = v - v x dtheta`` at dtheta = 0
    (the increment's rate for a fixed R0), the other rows those of A with the columns mapped
    by T (exact: the chain rule). ``out``: (A_t, B_t) arrays to write (else new ones)."""
    y = np.asarray(y, float)
    n = len(y)
    Q, R0 = _pose_map(y)
    At, Bt = (np.empty((n - 1, n - 1)), np.zeros((n - 1, B.shape[1]))) if out is None else out
    At[6:, 0:3] = A[7:, 0:4] @ Q
    At[6:, 3:6] = A[7:, 4:7] @ R0
    At[6:, 6:] = A[7:, 7:]
    At[0:6] = 0.0
    w, v = y[7:10], y[10:13]
    At[0:3, 0:3] = -0.5 * _skew(w)
    At[0:3, 6:9] = np.eye(3)
    At[3:6, 0:3] = -_skew(v)
    At[3:6, 9:12] = np.eye(3)
    Bt[:6] = 0.0
    Bt[6:] = B[7:]
    return At, Bt


def _skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def aba_derivatives(model: Model, data: Data, x, q, qd, tau, check_finite: bool = False):
    """The derivatives of the bare ABA (:func:`ssmm_core.engine.dynamics.aba`: no contact, no
    friction), Pinocchio's ``computeABADerivatives(model, data, q, v, tau)`` in our conventions.

    Parameters
    ----------
    model, data, x, q, qd, tau, check_finite
        As for :func:`ssmm_core.engine.dynamics.aba` (the quaternion normalised here).

    Returns
    -------
    ddq_dq : ndarray, shape (nv, nv)
        d[a_base; qdd]/d[dtheta; dp; q], nv = 6 + nj: the base pose in the tangent space of
        :func:`tangent_map` (F1 increments; Pinocchio's free-flyer increment to first order).
    ddq_dv : ndarray, shape (nv, nv)
        d[a_base; qdd]/d[omega; v; qd].
    Minv : ndarray, shape (nv, nv)
        The inverse joint-space inertia (CRBA's M).

    Rows and columns in our order (angular before linear; ``ssmm_core.tools.interop`` maps
    Pinocchio's); views of ``data`` (``data.ddq_dq``, ``data.ddq_dv``, ``data.Minv``).
    """
    _check_data(model, data)
    nj = model.n_joints
    x, q, qd, tau = (_as_input(n, a, shape, check_finite)
                     for n, a, shape in zip(("x", "q", "qd", "tau"), (x, q, qd, tau), data.shapes))
    nrm = np.linalg.norm(x[:4])
    if nrm < 1e-9:
        raise ValueError("x[0:4] (base quaternion) is zero")
    y = np.concatenate([x[:4] / nrm, x[4:], q, qd])
    _, A, _, Minv = _evaluate(model, data, y, tau, _FLAT, False)
    rows = np.r_[7:13, 13 + nj:13 + 2 * nj]
    Q, R0 = _pose_map(y)
    if getattr(data, "ddq_dq", None) is None:
        data.ddq_dq, data.ddq_dv = np.zeros((6 + nj, 6 + nj)), np.zeros((6 + nj, 6 + nj))
    data.ddq_dq[:, 0:3] = A[rows, 0:4] @ Q
    data.ddq_dq[:, 3:6] = A[rows, 4:7] @ R0
    data.ddq_dq[:, 6:] = A[rows, 13:13 + nj]
    data.ddq_dv[:] = A[rows][:, rows]
    data.Minv = Minv
    return data.ddq_dq, data.ddq_dv, data.Minv


#: the plane inputs :func:`plane_jacobians` differentiates by: the default plane's normal
#: (x, y, z; normalised, with its offset, as ``Terrain.flat(normalise=True)``) and offset
PLANE_INPUTS = ("normal.x", "normal.y", "normal.z", "offset")


def plane_jacobians(model: Model, data: Data, y, tau, terrain: Terrain | None = None, scale: float = 1.0):
    """Exact derivatives by the inputs of the terrain's default plane (row 0, ``n.P = rho``):
    columns :data:`PLANE_INPUTS`, the normal given as a vector of length ``scale`` (so that
    ``n = v / scale``, ``rho = offset / scale``; 1 for a unit normal). docs/linear-models.md.

    Per contact point in contact on row 0, the law's Jacobian J = d(F, u_dot)/d(P, V, u)
    (:func:`ssmm_core.kernels.derivatives.point_jacobian`, the one of :func:`derivative_jacobians`)
    gives the plane's derivatives without another differentiation: the offset moves the
    depth as the point's position along -n does (``dF/drho = -J_P n``); the law is invariant
    under a rotation R of everything (``F(Rn, rho, RP, RV, Ru) = R F``), so a turn phi of the
    normal (``dn = phi x n``) is ``dF = phi x F - J (phi x P, phi x V, phi x u)``, and likewise
    for u_dot. The state derivative follows through the equations of motion:
    ``d nu_dot = M^-1 sum_j J_j^T dF_j`` (the generalized force of the points' forces, from the
    RNEA with those forces as external ones), the deformation rows from the points' u_dot.
    A point on another plane, or free, does not depend on row 0.

    Returns
    -------
    ydot_plane : ndarray, shape (n, 4)
        d ydot/d (normal.x, normal.y, normal.z, offset) (quaternion rate and position rate
        rows zero: kinematic).
    force_plane : ndarray, shape (n_contact_points, 3, 4)
        d F_j/d (the same), F_j the point's contact force (N, F0).
    normal_plane : ndarray, shape (n_contact_points, 4)
        d N_j/d (the same), N_j = n.F_j the point's normal force (N).
    """
    A, B = derivative_jacobians(model, data, y, tau, terrain)  # fills data.work at (y, tau)
    ydot, Minv = _buffers(data, True)[0], _buffers(data, True)[4]
    planes = _planes_of(terrain)
    nj, nc = model.n_joints, model.n_contact_points
    nr = 13 + 2 * nj
    w, tree = data.work, tree_arrays(model)
    n, rho = planes[0, :3], planes[0, 3]
    dn, drho, phi = _plane_directions(n, rho, scale)
    force, normal = np.zeros((nc, 3, 4)), np.zeros((nc, 4))
    ydot_plane = np.zeros((len(y), 4))
    wrench = np.zeros((4, model.n_bodies, 6))  # d(contact wrench on each body, body coordinates)
    law = contact_laws.law(model.contact.law).number
    c = model.contact
    lj, fx = np.empty((6, 9)), np.empty((4, 9))
    for j in range(nc):
        P, V = w.cp_pos_world[j], w.cp_vel_world[j]
        if w.cp_state[j] == 0 or select_plane(planes, P[0], P[1]) != 0:
            continue
        u = y[nr + 3 * j:nr + 3 * j + 3]
        kd.point_jacobian(law, c.K, c.D, c.mu, c.Kt, c.Dt, planes[0], P, V, u, lj, fx)
        F, u_dot = w.cp_force[j], ydot[nr + 3 * j:nr + 3 * j + 3]
        for k in range(4):
            turn = [np.cross(phi[k], a) for a in (P, V, u)]
            moved = np.concatenate(turn) + np.r_[drho[k] * n, np.zeros(6)]  # the machine moved instead
            dF = np.cross(phi[k], F) - lj[:3] @ moved
            ydot_plane[nr + 3 * j:nr + 3 * j + 3, k] = np.cross(phi[k], u_dot) - lj[3:] @ moved
            force[j, :, k] = dF
            normal[j, k] = dn[k] @ F + n @ dF
            b = tree.cp_body[j]
            fb = w.E0[b] @ dF
            wrench[k, b, :3] += np.cross(tree.cp_pos[j], fb)
            wrench[k, b, 3:] += fb
    ydot_plane[_acceleration_rows(nj)] = Minv @ _generalized_forces(model, y, wrench)
    return ydot_plane, force, normal


def contact_force_jacobians(model: Model, data: Data, y, tau, terrain: Terrain | None = None):
    """Exact derivatives of every contact point's force by the state: the state columns of
    the plant's contact outputs (docs/linear-models.md, "C and D").

    Per point in contact, the law's Jacobian d F_j/d(P, V, u_j)
    (:func:`ssmm_core.kernels.derivatives.point_jacobian`) times the point's motion by the
    rigid-body state (the forward-mode kinematic tangents of :func:`derivative_jacobians`);
    the point's own deformation u_j enters through the law alone. The conventions at the
    non-smooth points are :func:`derivative_jacobians`' (a free point's rows are zero).

    Parameters
    ----------
    model, data, y, tau, terrain
        As for :func:`derivative_jacobians`.

    Returns
    -------
    force_state : ndarray, shape (n_contact_points, 3, n)
        d F_j/d y, F_j the point's contact force (N, F0).
    normal_state : ndarray, shape (n_contact_points, n)
        d N_j/d y, N_j the point's normal force (N).
    """
    _check_data(model, data)
    n = StateLayout(model).size
    y = _as_input("y", y, (n,), False)
    tau = _as_input("tau", tau, (model.n_joints,), False)
    planes = _FLAT if terrain is None else terrain.planes
    nc = model.n_contact_points
    force, normal = np.zeros((nc, 3, n)), np.zeros((nc, n))
    kd.contact_force_jacobians(data.fb, data.ib, planes, y, tau, np.empty(n), force, normal)
    return force, normal


def _plane_directions(n, rho, scale):
    """(dn, drho, phi) per plane input (:data:`PLANE_INPUTS`): the change of the unit normal and
    of rho, and the turn phi (``dn = phi x n``) of a unit change of the input."""
    dn, drho, phi = np.zeros((4, 3)), np.zeros(4), np.zeros((4, 3))
    for k in range(3):  # v = scale n: dn = (I - n n^T) e_k / scale, rho = offset / scale
        e = np.eye(3)[k]
        dn[k] = (e - n * n[k]) / scale
        drho[k] = -rho * n[k] / scale
        phi[k] = np.cross(n, e) / scale
    drho[3] = 1.0 / scale
    return dn, drho, phi


def _acceleration_rows(nj):
    """The rows of y's derivative that are the generalized accelerations [a_base; qdd]."""
    return np.r_[7:13, 13 + nj:13 + 2 * nj]


def _generalized_forces(model, y, wrench):
    """J^T f (6 + nj, one column per entry of ``wrench``): the generalized forces of the body
    wrenches ``wrench[k]`` (n_bodies, 6; body coordinates), the difference of the RNEA with
    and without them (it is affine in them: exact to round-off)."""
    nj = model.n_joints
    work = Data(model)
    x, q, qd = y[:13], y[13:13 + nj], y[13 + nj:13 + 2 * nj]
    zero6, zero = np.zeros(6), np.zeros(nj)
    f0, t0 = (a.copy() for a in rnea(model, work, x, q, qd, zero6, zero))
    out = np.zeros((6 + nj, len(wrench)))
    for k, f_ext in enumerate(wrench):
        f, t = rnea(model, work, x, q, qd, zero6, zero, f_ext)
        out[:6, k], out[6:, k] = f0 - f, t0 - t
    return out
