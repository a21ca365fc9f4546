"""Exact Jacobians of the dynamics, Pinocchio-shaped (``from ssmm_core import
derivative_jacobians, aba_derivatives``; method and conventions: docs/linear-models.md):

* :func:`derivative_jacobians` — A = d ydot/d y and B = d ydot/d tau of the simulator's state
  derivative (floating base, joints, joint friction, compliant contact with friction) at any
  state and torques: in the state's own coordinates (the quaternion's 4 entries) or, with
  ``tangent=True``, in the minimal tangent-space form (:func:`tangent_form`);
* :func:`aba_derivatives` — d qdd/d q, d qdd/d qd and M^-1 of the bare ABA (no contact, no
  friction), as Pinocchio's ``computeABADerivatives`` returns them.

Computed by :func:`ssmm_core.kernels.derivatives.jacobians_data` (closed-form contact-law
derivatives per point, forward-mode derivatives of the kinematics and the RNEA), exact to
round-off; not finite differences. The results are views of buffers kept in the ``Data``
(``data.A``, ``data.B``, ``data.At``, ``data.Bt``, ``data.ddq_dq``, ``data.ddq_dv``,
``data.Minv``), overwritten by the next call with it.
"""
from __future__ import annotations

import numpy as np

from ..kernels import derivatives as kd
from .contact import Terrain
from .dynamics import Data, _as_input, _check_data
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
    planes = _FLAT if terrain is None else terrain.planes
    _, A, B, _ = _evaluate(model, data, y, tau, planes, True)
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
