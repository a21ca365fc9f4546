"""Numpy reference implementations of the rigid-body algorithms, for tests and cross-checks:
plain, readable, slow (hundreds of µs a call), written from Featherstone's RBDA and the thesis
without the compiled code's layout or shortcuts. The simulator never calls them.

* :func:`forward_dynamics` — ``(a_base, qdd)`` by solving ``H [a_base; qdd] = [0; tau] - C``
  (CRBA and RNEA below; not the ABA, so an independent check of :func:`ssmm_core.aba`);
* :func:`inverse_dynamics` — the Recursive Newton-Euler Algorithm;
* :func:`mass_matrix` and :func:`bias_forces` — CRBA mass matrix H and bias C, so that
  ``H @ [a_base; qdd] = [0; tau] - C``;
* :func:`link_transforms`, :func:`joint_transform`, :func:`motion_subspace` — the tree's
  transforms (eq. 2.1, 2.3);
* :func:`point_contact` — one contact point's force under each contact law (thesis §2.3.1;
  :data:`NORMAL_LAWS`).

Arguments as those of :mod:`ssmm_core.engine.dynamics` (base state ``x`` (13), joint positions,
velocities, torques, optional external forces ``f_ext`` ((n_bodies, 6), body coordinates)),
without a Data; the results are new arrays.
"""
from __future__ import annotations

import numpy as np

from . import spatial
from .dynamics import check_base_state, check_vector
from .model import JOINT_TYPES, Model


def _external_forces(model, f_ext):
    nb = model.n_bodies
    if f_ext is None:
        return np.zeros((nb, 6))
    f = np.asarray(f_ext, dtype=float)
    if f.shape != (nb, 6):
        raise ValueError(f"f_ext must have shape ({nb}, 6), got {f.shape}")
    if not np.all(np.isfinite(f)):
        i, k = np.argwhere(~np.isfinite(f))[0]
        raise ValueError(f"f_ext[{i}, {k}] is not finite")
    return np.ascontiguousarray(f)


def forward_dynamics(model: Model, x, q, qd, tau, f_ext=None):
    """Floating-base forward dynamics ``(a_base, qdd)`` for the applied joint torques ``tau``
    and external forces ``f_ext`` exactly as given (no friction, no contact), by a dense solve
    of ``H [a_base; qdd] = [0; tau] - C`` (:func:`mass_matrix`, :func:`bias_forces`).

    a_base: base spatial acceleration in F1 (rad/s^2, m/s^2), gravity included; qdd (rad/s^2).
    """
    nj = model.n_joints
    x = check_base_state(x)
    q, qd, tau = (check_vector(n, v, nj) for n, v in (("q", q), ("qd", qd), ("tau", tau)))
    H = mass_matrix(model, q)
    C = bias_forces(model, x, q, qd, f_ext)
    acc = np.linalg.solve(H, np.concatenate([np.zeros(6), tau]) - C)
    return acc[:6], acc[6:]


def motion_subspace(model: Model, i: int) -> np.ndarray:
    """Joint motion subspace S_i (6,) of non-base body i (a unit axis)."""
    kind, axis = JOINT_TYPES[model.joint_type[i]]
    S = np.zeros(6)
    S[axis + 3 * kind] = 1.0
    return S


def joint_transform(model: Model, i: int, qi: float) -> np.ndarray:
    """X_J(i): rot about the joint axis by qi (revolute) or xlt along it (prismatic)."""
    kind, axis = JOINT_TYPES[model.joint_type[i]]
    if kind == 0:
        return (spatial.rotx, spatial.roty, spatial.rotz)[axis](qi)
    return spatial.xlt(np.eye(3)[axis] * qi)


def link_transforms(model: Model, x, q):
    """Xup[i] = iX_λ(i) = X_J(i) X_T(i) (eq. 2.1); Xup[0] = 1X_0 from the base pose (eq. 2.3)."""
    Xup = [spatial.plux(spatial.rq(x[:4]), x[4:7])]
    for i in range(1, model.n_bodies):
        Xup.append(joint_transform(model, i, q[i - 1]) @ model.Xtree[i])
    return Xup


def _gravity_acceleration(model, x):
    """Spatial acceleration of free fall in F1 coordinates."""
    return np.concatenate([np.zeros(3), spatial.rq(x[:4]) @ model.gravity])


def inverse_dynamics(model: Model, x, q, qd, a_base, qdd, f_ext=None):
    """RNEA: ``(f_base, tau)`` needed for the base acceleration ``a_base`` (F1, gravity
    included) and joint accelerations ``qdd``. ``f_base`` is the spatial force (F1) that would
    have to act on the base besides ``f_ext``: zero for a consistent free floating base."""
    x = check_base_state(x)
    fext = _external_forces(model, f_ext)
    Xup = link_transforms(model, x, q)
    nb = model.n_bodies
    v, a, f = np.zeros((nb, 6)), np.zeros((nb, 6)), np.zeros((nb, 6))
    v[0] = x[7:13]
    a[0] = np.asarray(a_base, float) - _gravity_acceleration(model, x)
    for i in range(1, nb):
        p, S = model.parent[i], motion_subspace(model, i)
        v[i] = Xup[i] @ v[p] + S * qd[i - 1]
        a[i] = Xup[i] @ a[p] + S * qdd[i - 1] + spatial.crm(v[i]) @ S * qd[i - 1]
    for i in range(nb):
        I = model.inertia[i]
        f[i] = I @ a[i] + spatial.crf(v[i]) @ I @ v[i] - fext[i]
    tau = np.zeros(nb - 1)
    for i in range(nb - 1, 0, -1):
        tau[i - 1] = motion_subspace(model, i) @ f[i]
        f[model.parent[i]] += Xup[i].T @ f[i]
    return f[0], tau


def mass_matrix(model: Model, q):
    """CRBA: the (6 + nj) square joint-space inertia matrix H for generalized accelerations
    ``[a_base (F1); qdd]``."""
    nb, nj = model.n_bodies, model.n_joints
    Xup = link_transforms(model, np.r_[1.0, np.zeros(12)], q)
    Ic = [I.copy() for I in model.inertia]
    for i in range(nb - 1, 0, -1):
        Ic[model.parent[i]] += Xup[i].T @ Ic[i] @ Xup[i]
    H = np.zeros((6 + nj, 6 + nj))
    H[:6, :6] = Ic[0]
    for i in range(1, nb):
        S = motion_subspace(model, i)
        F = Ic[i] @ S
        H[5 + i, 5 + i] = S @ F
        j = i
        while model.parent[j] > 0:
            F = Xup[j].T @ F
            j = model.parent[j]
            H[5 + i, 5 + j] = H[5 + j, 5 + i] = motion_subspace(model, j) @ F
        F = Xup[j].T @ F
        H[:6, 5 + i] = H[5 + i, :6] = F
    return H


def bias_forces(model: Model, x, q, qd, f_ext=None):
    """C (6 + nj): the generalized force at zero acceleration (velocity products, gravity,
    external forces), so that ``H @ [a_base; qdd] + C = [0; tau]``."""
    f0, tau = inverse_dynamics(model, x, q, qd, np.zeros(6), np.zeros(model.n_joints), f_ext)
    return np.concatenate([f0, tau])


#: the normal force N and tangential depth factor g of each contact law at depth delta < 0 (m)
#: and depth rate (m/s), written from the laws' equations (ssmm_core.kernels.laws)
NORMAL_LAWS = {
    "hunt_crossley": lambda delta, rate, K, D: (np.sqrt(-delta) * (-K * delta - D * rate), np.sqrt(-delta)),
    "kelvin_voigt": lambda delta, rate, K, D: (-K * delta - D * rate, 1.0),
}


def point_contact(contact, n, rho, P, V, u):
    """One point's contact under the plane ``n·P = rho``: ``(force (3,), N, u_dot (3,),
    state)`` for the point at P (m) moving at V (m/s), both F0, with tangential deformation u
    (m): the law's normal force (none while the point is above the plane or the law pulls), the
    tangential spring-damper ``-g (Kt u + Dt u_dot)`` with u_dot the tangential velocity, clipped
    to the cone mu N with u_dot that reproduces the clipped force (state 2; 1 sticking, 0
    free), and the normal part of u relaxing at Kt/Dt. ``contact``: a ContactParams."""
    n, P, V, u = (np.asarray(a, float) for a in (n, P, V, u))
    un = u @ n
    t = u - un * n
    relax = contact.Kt / contact.Dt
    delta, rate = n @ P - rho, n @ V
    N, g = NORMAL_LAWS[contact.law](delta, rate, contact.K, contact.D) if delta < 0 else (0.0, 0.0)
    if N <= 0.0:
        return np.zeros(3), 0.0, -relax * u, 0
    vt = V - rate * n
    f = -g * (contact.Kt * t + contact.Dt * vt)
    state, u_dot = 1, vt
    if np.linalg.norm(f) > contact.mu * N:
        f *= contact.mu * N / np.linalg.norm(f)
        state, u_dot = 2, -(f / g + contact.Kt * t) / contact.Dt
    return N * n + f, N, u_dot - relax * un * n, state
