"""Exact Jacobians of the state derivative (compiled; docs/linear-models.md): A = d ydot/d y
and B = d ydot/d tau of :func:`~.integrators.derivative_full`, in the state's own coordinates.

The state derivative has the structure ``nu_dot = M^-1 (tau_eff + sum_j J_j^T F_j - C)``,
``u_j_dot = g_j(P_j, V_j, u_j)``, the point's world position P_j and velocity V_j functions of
the rigid-body state alone. So:

* per contact point, the law's Jacobians dF_j/d(P, V, u_j) and dg_j/d(P, V, u_j) are closed
  form (:func:`point_jacobian`: normal law, tangential spring-damper, friction-cone scaling);
* the rigid-body part (M, C, the point kinematics, J_j^T) is complex-step differentiated, one
  direction per rigid-body state (13 + 2 nj), through a complex copy of the kinematics and the
  RNEA written here (the hot kernels stay real): with ``x + i h e_k`` and h = :data:`H_STEP`,
  Im f / h is df/dx_k to round-off (no subtraction, so no cancellation); the points' forces
  follow their images through the law's Jacobians, and nu_dot's column is
  ``-M^-1 d(ID(q, nu, nu_dot) - sum J^T F - tau_eff)/dx_k`` at the fixed nu_dot;
* a deformation column is one point's: ``M^-1 J_j^T dF_j/du_j`` (J_j from the velocity
  directions, whose images of V_j are its columns) and the point's 3x3 block dg_j/du_j.

At the non-smooth points the branch the contact kernel takes is differentiated: a point at the
surface (delta = 0) or where the law pulls (N <= 0) is free; at the cone's edge (|f_t| = mu N
exactly) the kernel sticks. The plane under a point is held (its choice is piecewise constant).
"""
from __future__ import annotations

import cmath
import math

import numpy as np
from numba import njit

from .articulated import _apply_X_motion, _apply_XT_force, _bias_force, aba_blocks
from .buffers import JIT
from .contact import _select_plane
from .data_entry import _views, crba_data
from .integrators import derivative_full
from .poses import _cross, tree_kinematics

#: the complex step (dimensionless multiple of each state's unit): small enough that the
#: second-order terms (h^2 ~ 1e-40) vanish against the first in double precision, large enough
#: that no product of two images (h^2 times the state's scales) is subnormal
H_STEP = 1e-20


@njit(inline="always", **JIT)
def _law_rates(law, delta, ddelta, K, D):
    """(N, g, dN/ddelta, dN/dddelta, dg/ddelta) of law number ``law`` at depth delta < 0 (the
    formulas of :mod:`.laws`: Hunt-Crossley N = sqrt(-delta) (-K delta - D ddelta), g =
    sqrt(-delta); Kelvin-Voigt N = -K delta - D ddelta, g = 1)."""
    s = -K * delta - D * ddelta
    if law == 1:
        return s, 1.0, -K, -D, 0.0
    g = math.sqrt(-delta)
    return g * s, g, -s / (2.0 * g) - K * g, -D * g, -1.0 / (2.0 * g)


@njit(**JIT)
def point_jacobian(law, K, D, mu, Kt, Dt, plane, P, V, u, J, fx):
    """The contact law at one point, differentiated: J (6, 9) = d(F, u_dot)/d(P, V, u) for the
    point at P (m) moving at V (m/s), both F0, deformation u (m), under ``plane`` (a terrain
    row: n, rho); rows F (N), u_dot (m/s); columns P, V, u. ``fx``: (4, 9) scratch. Returns the
    branch the contact kernel takes: 0 free, 1 sticking, 2 sliding."""
    n0, n1, n2, rho = plane[0], plane[1], plane[2], plane[3]
    n = (n0, n1, n2)
    relax = Kt / Dt
    for a in range(6):
        for b in range(9):
            J[a, b] = 0.0
    delta = n0 * P[0] + n1 * P[1] + n2 * P[2] - rho
    N = g = ddelta = N_d = N_r = g_d = 0.0
    if delta < 0.0:
        ddelta = n0 * V[0] + n1 * V[1] + n2 * V[2]
        N, g, N_d, N_r, g_d = _law_rates(law, delta, ddelta, K, D)
    if not N > 0.0:  # free: u_dot = -(Kt/Dt) u
        for a in range(3):
            J[3 + a, 6 + a] = -relax
        return 0
    un = n0 * u[0] + n1 * u[1] + n2 * u[2]
    f = np.empty(3)
    for a in range(3):  # f = -g (Kt t + Dt vt), t and vt the tangential parts of u and V
        f[a] = -g * (Kt * (u[a] - un * n[a]) + Dt * (V[a] - ddelta * n[a]))
    # fx rows 0-2: df/d(P, V, u); row 3: dN/d(P, V, u) (g depends on P through delta only)
    for a in range(3):
        for b in range(3):
            pi = (1.0 if a == b else 0.0) - n[a] * n[b]
            fx[a, b] = f[a] / g * g_d * n[b]
            fx[a, 3 + b] = -g * Dt * pi
            fx[a, 6 + b] = -g * Kt * pi
    for b in range(3):
        fx[3, b], fx[3, 3 + b], fx[3, 6 + b] = N_d * n[b], N_r * n[b], 0.0
    fs = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    limit = mu * N
    state = 1
    if fs > limit:  # sliding: f' = mu N f/|f|, u_dot = -(f'/g + Kt t)/Dt
        state = 2
        s = limit / fs
        for b in range(9):
            proj = (f[0] * fx[0, b] + f[1] * fx[1, b] + f[2] * fx[2, b]) / fs
            for a in range(3):  # df' = mu f^ dN + s (1 - f^ f^T) df
                J[a, b] = mu * f[a] / fs * fx[3, b] + s * (fx[a, b] - f[a] / fs * proj)
        for a in range(3):
            fa = s * f[a]
            for b in range(9):
                gb = g_d * n[b] if b < 3 else 0.0
                tb = Kt * ((1.0 if a == b - 6 else 0.0) - n[a] * n[b - 6]) if b >= 6 else 0.0
                J[3 + a, b] = -(J[a, b] / g - fa * gb / (g * g) + tb) / Dt
    else:  # sticking: f' = f, u_dot = vt
        for a in range(3):
            for b in range(9):
                J[a, b] = fx[a, b]
            for b in range(3):
                J[3 + a, 3 + b] = (1.0 if a == b else 0.0) - n[a] * n[b]
    for a in range(3):  # F = N n + f'; the normal part of u relaxes
        for b in range(9):
            J[a, b] += n[a] * fx[3, b]
        for b in range(3):
            J[3 + a, 6 + b] -= relax * n[a] * n[b]
    return state


@njit(inline="always", **JIT)
def _acc_index(r, nj):
    """Index in y of generalized velocity r (0-5 the base's, then the joints'): its rate's row
    in A is the same."""
    return 7 + r if r < 6 else 13 + nj + r - 6


@njit(inline="always", **JIT)
def _rq_complex(p0, p1, p2, p3, E):
    """E = rq(p) (as :func:`~.poses.rq_into`) of a complex quaternion."""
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
def _complex_kinematics(tree, x, q, qd, Eup, rup, E0, p0, v, c):
    """The kinematics of :func:`~.poses.tree_kinematics` on complex states (the same formulas:
    Eup = E_axis(q) Etree, E0_i = Eup E0_p, p0_i = p0_p + E0_p^T r, v_i = X v_p + S qd,
    c_i = v_i x S qd), arrays in place of the kernel's scalars."""
    _rq_complex(x[0], x[1], x[2], x[3], E0[0])
    for k in range(3):
        p0[0, k] = x[4 + k]
        rup[0, k] = x[4 + k]
        for m in range(3):
            Eup[0, k, m] = E0[0, k, m]
    for k in range(6):
        v[0, k] = x[7 + k]
        c[0, k] = 0.0
    for i in range(1, tree.parent.shape[0]):
        p, ax, kind, qi, qdi = tree.parent[i], tree.jaxis[i], tree.jkind[i], q[i - 1], qd[i - 1]
        for a in range(3):
            rup[i, a] = tree.rtree[i, a]
            for b in range(3):
                Eup[i, a, b] = tree.Etree[i, a, b]
        if kind == 0:  # rows a1, a2 of Etree rotated about axis ax
            a1, a2 = (ax + 1) % 3, (ax + 2) % 3
            cq, sq = cmath.cos(qi), cmath.sin(qi)
            for b in range(3):
                e1, e2 = Eup[i, a1, b], Eup[i, a2, b]
                Eup[i, a1, b] = cq * e1 + sq * e2
                Eup[i, a2, b] = -sq * e1 + cq * e2
        else:
            for a in range(3):
                rup[i, a] += tree.Etree[i, ax, a] * qi
        for a in range(3):
            p0[i, a] = p0[p, a] + E0[p, 0, a] * rup[i, 0] + E0[p, 1, a] * rup[i, 1] + E0[p, 2, a] * rup[i, 2]
            for b in range(3):
                E0[i, a, b] = Eup[i, a, 0] * E0[p, 0, b] + Eup[i, a, 1] * E0[p, 1, b] + Eup[i, a, 2] * E0[p, 2, b]
        _apply_X_motion(Eup[i], rup[i], v[p], v[i])
        k = ax + 3 * kind
        v[i, k] += qdi
        for a in range(6):
            c[i, a] = 0.0
        if kind == 0:  # c = [w x e; vlin x e] qd
            c0, c1, c2 = _cross(v[i, 0], v[i, 1], v[i, 2], 1.0 * (ax == 0), 1.0 * (ax == 1), 1.0 * (ax == 2))
            d0, d1, d2 = _cross(v[i, 3], v[i, 4], v[i, 5], 1.0 * (ax == 0), 1.0 * (ax == 1), 1.0 * (ax == 2))
            c[i, 0], c[i, 1], c[i, 2], c[i, 3], c[i, 4], c[i, 5] = c0 * qdi, c1 * qdi, c2 * qdi, d0 * qdi, d1 * qdi, d2 * qdi
        else:  # c = [0; w x e] qd
            c0, c1, c2 = _cross(v[i, 0], v[i, 1], v[i, 2], 1.0 * (ax == 0), 1.0 * (ax == 1), 1.0 * (ax == 2))
            c[i, 3], c[i, 4], c[i, 5] = c0 * qdi, c1 * qdi, c2 * qdi


@njit(**JIT)
def _complex_residual(tree, ydot, tau, qd, friction, Eup, rup, E0, v, c, fext, a, f, res):
    """res = ID(q, nu, nu_dot) - [0; tau - c qd] on the complex kinematics (the RNEA of
    :func:`~.data_entry.rnea_data`; nu_dot real, from ``ydot``; ``fext`` the complex contact
    forces per body). Zero in its real part at a consistent nu_dot."""
    nb = tree.parent.shape[0]
    nj = nb - 1
    g = tree.gravity
    for k in range(3):  # a_0 = a_base - [0; E g]
        a[0, k] = ydot[7 + k]
        a[0, 3 + k] = ydot[10 + k] - (E0[0, k, 0] * g[0] + E0[0, k, 1] * g[1] + E0[0, k, 2] * g[2])
    for i in range(1, nb):
        _apply_X_motion(Eup[i], rup[i], a[tree.parent[i]], a[i])
        a[i, tree.jaxis[i] + 3 * tree.jkind[i]] += ydot[13 + nj + i - 1]
        for k in range(6):
            a[i, k] += c[i, k]
    for i in range(nb):  # f_i = I a + v x* I v - f_ext
        _bias_force(tree.inertia[i], v[i], fext[i], f[i])
        for r in range(6):
            s = 0.0j
            for m in range(6):
                s += tree.inertia[i, r, m] * a[i, m]
            f[i, r] += s
    for i in range(nb - 1, 0, -1):
        res[5 + i] = f[i, tree.jaxis[i] + 3 * tree.jkind[i]] - tau[i - 1]
        if friction:
            res[5 + i] += tree.friction[i - 1] * qd[i - 1]
        _apply_XT_force(Eup[i], rup[i], f[i], f[tree.parent[i]])
    for k in range(6):
        res[k] = f[0, k]


@njit(**JIT)
def _cholesky(M, L):
    """L L^T = M (lower L) of a symmetric positive-definite M."""
    n = M.shape[0]
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]


@njit(inline="always", **JIT)
def _solve(L, b, out):
    """out = M^-1 b with L L^T = M (b and out may be the same array)."""
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@njit(**JIT)
def jacobians_data(fb, ib, terrain, y, tau, full, ydot, A, B, M, L):
    """A = d ydot/d y and B = d ydot/d tau on the buffers of one ``dynamics.Data``.

    ``full``: the simulator's derivative (:func:`~.integrators.derivative_full`: contact,
    joint friction; y the full state); else the bare ABA (no contact, no friction; y = [x, q,
    qd]). A (len(y) square) and B (len(y), nj) must hold zeros where they are structurally zero
    (they are allocated so once): every other entry is written. Also writes ydot, M (the
    joint-space inertia) and L (its Cholesky factor). Kinematic rows (quaternion rate, E^T v,
    q rates) included; y's quaternion as given (not normalised, as the derivative takes it)."""
    tree, w, _ = _views(fb, ib)
    nb = tree.parent.shape[0]
    nj = nb - 1
    nv = 6 + nj
    nr = 13 + 2 * nj  # the rigid-body part of y
    nc = tree.cp_body.shape[0] if full else 0
    crba_data(fb, ib, y[13:13 + nj], M)
    if full:
        derivative_full(tree, terrain, y, tau, w, ydot)
    else:
        tree_kinematics(tree, y[0:13], y[13:13 + nj], y[13 + nj:nr], w)
        for i in range(nb):
            for k in range(6):
                w.fext[i, k] = 0.0
        aba_blocks(tree, tau, w, ydot[13 + nj:nr], ydot[7:13])
    _cholesky(M, L)
    # the contact law's Jacobians of the points in contact
    law_jac = np.empty((max(nc, 1), 6, 9))
    fx = np.empty((4, 9))
    active = np.empty(max(nc, 1), np.int64)
    na = 0
    for j in range(nc):
        row = nr + 3 * j
        for a in range(3):
            for b in range(nr):
                A[row + a, b] = 0.0
            for r in range(nv):
                A[_acc_index(r, nj), row + a] = 0.0
        P, V = w.cp_pos_world[j], w.cp_vel_world[j]
        pl = _select_plane(terrain, P[0], P[1])
        state = point_jacobian(tree.law, tree.K, tree.D, tree.mu, tree.Kt, tree.Dt, terrain[pl], P, V,
                               y[row:row + 3], law_jac[na], fx)
        for a in range(3):
            for b in range(3):
                A[row + a, row + b] = law_jac[na, 3 + a, 6 + b]
        if state != 0:
            active[na] = j
            na += 1
    Jp = np.zeros((max(na, 1), 3, nv))  # d V_j / d nu of the points in contact
    # one complex-step direction per rigid-body state
    xc, qc, qdc = np.empty(13, np.complex128), np.empty(nj, np.complex128), np.empty(nj, np.complex128)
    Eup, E0 = np.empty((nb, 3, 3), np.complex128), np.empty((nb, 3, 3), np.complex128)
    rup, p0 = np.empty((nb, 3), np.complex128), np.empty((nb, 3), np.complex128)
    v, c = np.empty((nb, 6), np.complex128), np.empty((nb, 6), np.complex128)
    fext, acc, frc = (np.empty((nb, 6), np.complex128), np.empty((nb, 6), np.complex128),
                      np.empty((nb, 6), np.complex128))
    res = np.empty(nv, np.complex128)
    dres = np.empty(nv)
    dP, dV, Fc = np.empty(3), np.empty(3), np.empty(3, np.complex128)  # one point's images
    h = H_STEP
    for k in range(nr):
        for i in range(13):
            xc[i] = y[i]
        for i in range(nj):
            qc[i] = y[13 + i]
            qdc[i] = y[13 + nj + i]
        if k < 13:
            xc[k] += 1j * h
        elif k < 13 + nj:
            qc[k - 13] += 1j * h
        else:
            qdc[k - 13 - nj] += 1j * h
        vel = k - 7 if 7 <= k < 13 else (k - 13 - nj + 6 if k >= 13 + nj else -1)  # nu direction
        _complex_kinematics(tree, xc, qc, qdc, Eup, rup, E0, p0, v, c)
        for i in range(nb):
            for m in range(6):
                fext[i, m] = 0.0
        for a_ in range(na):
            j = active[a_]
            b = tree.cp_body[j]
            r0, r1, r2 = tree.cp_pos[j, 0], tree.cp_pos[j, 1], tree.cp_pos[j, 2]
            c0, c1, c2 = _cross(v[b, 0], v[b, 1], v[b, 2], r0, r1, r2)
            vb = (v[b, 3] + c0, v[b, 4] + c1, v[b, 5] + c2)
            for m in range(3):
                dP[m] = (p0[b, m] + E0[b, 0, m] * r0 + E0[b, 1, m] * r1 + E0[b, 2, m] * r2).imag
                dV[m] = (E0[b, 0, m] * vb[0] + E0[b, 1, m] * vb[1] + E0[b, 2, m] * vb[2]).imag
                if vel >= 0:
                    Jp[a_, m, vel] = dV[m] / h
            lj = law_jac[a_]
            row = nr + 3 * j
            for m in range(3):
                dF = du = 0.0
                for s in range(3):
                    dF += lj[m, s] * dP[s] + lj[m, 3 + s] * dV[s]
                    du += lj[3 + m, s] * dP[s] + lj[3 + m, 3 + s] * dV[s]
                A[row + m, k] = du / h
                Fc[m] = w.cp_force[j, m] + 1j * dF
            f0 = E0[b, 0, 0] * Fc[0] + E0[b, 0, 1] * Fc[1] + E0[b, 0, 2] * Fc[2]
            f1 = E0[b, 1, 0] * Fc[0] + E0[b, 1, 1] * Fc[1] + E0[b, 1, 2] * Fc[2]
            f2 = E0[b, 2, 0] * Fc[0] + E0[b, 2, 1] * Fc[1] + E0[b, 2, 2] * Fc[2]
            m0, m1, m2 = _cross(r0, r1, r2, f0, f1, f2)
            fext[b, 0] += m0
            fext[b, 1] += m1
            fext[b, 2] += m2
            fext[b, 3] += f0
            fext[b, 4] += f1
            fext[b, 5] += f2
        _complex_residual(tree, ydot, tau, qdc, full, Eup, rup, E0, v, c, fext, acc, frc, res)
        for r in range(nv):
            dres[r] = -res[r].imag / h
        _solve(L, dres, dres)
        for r in range(nv):
            A[_acc_index(r, nj), k] = dres[r]
        # kinematic rows: quaternion rate with its norm stabilisation, E^T v, q rates
        p0_, p1_, p2_, p3_ = xc[0], xc[1], xc[2], xc[3]
        w0, w1, w2 = xc[7], xc[8], xc[9]
        stab = 0.1 * cmath.sqrt(w0 * w0 + w1 * w1 + w2 * w2) * (1.0 - (p0_ * p0_ + p1_ * p1_ + p2_ * p2_ + p3_ * p3_))
        A[0, k] = (0.5 * (-p1_ * w0 - p2_ * w1 - p3_ * w2) + stab * p0_).imag / h
        A[1, k] = (0.5 * (p0_ * w0 - p3_ * w1 + p2_ * w2) + stab * p1_).imag / h
        A[2, k] = (0.5 * (p3_ * w0 + p0_ * w1 - p1_ * w2) + stab * p2_).imag / h
        A[3, k] = (0.5 * (-p2_ * w0 + p1_ * w1 + p0_ * w2) + stab * p3_).imag / h
        for m in range(3):
            A[4 + m, k] = (E0[0, 0, m] * xc[10] + E0[0, 1, m] * xc[11] + E0[0, 2, m] * xc[12]).imag / h
        for i in range(nj):
            A[13 + i, k] = 1.0 if k == 13 + nj + i else 0.0
    # deformation columns: M^-1 J_j^T dF_j/du_j
    col = np.empty(nv)
    for a_ in range(na):
        j = active[a_]
        row = nr + 3 * j
        for s in range(3):
            for r in range(nv):
                col[r] = (Jp[a_, 0, r] * law_jac[a_, 0, 6 + s] + Jp[a_, 1, r] * law_jac[a_, 1, 6 + s]
                          + Jp[a_, 2, r] * law_jac[a_, 2, 6 + s])
            _solve(L, col, col)
            for r in range(nv):
                A[_acc_index(r, nj), row + s] = col[r]
    # B: M^-1 [0; 1]
    for i in range(nj):
        for r in range(nv):
            col[r] = 1.0 if r == 6 + i else 0.0
        _solve(L, col, col)
        for r in range(nv):
            B[_acc_index(r, nj), i] = col[r]
