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

from .articulated import aba_blocks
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


@njit(inline="always", **JIT)
def _row6(I, i, r, x0, x1, x2, x3, x4, x5):
    """Row r of I[i] times the 6-vector x."""
    return (I[i, r, 0] * x0 + I[i, r, 1] * x1 + I[i, r, 2] * x2
            + I[i, r, 3] * x3 + I[i, r, 4] * x4 + I[i, r, 5] * x5)


@njit(inline="always", **JIT)
def _x_motion(Eu, ru, i, m, p, out):
    """out[i] = X_i m[p] for X_i = rot(Eu[i]) xlt(ru[i]) (:func:`~.articulated._apply_X_motion`
    on indices: a view made in a loop costs reference counting, ~0.3 µs a direction here)."""
    m0, m1, m2, m3, m4, m5 = m[p, 0], m[p, 1], m[p, 2], m[p, 3], m[p, 4], m[p, 5]
    d0, d1, d2 = _cross(ru[i, 0], ru[i, 1], ru[i, 2], m0, m1, m2)
    l0, l1, l2 = m3 - d0, m4 - d1, m5 - d2
    for k in range(3):
        out[i, k] = Eu[i, k, 0] * m0 + Eu[i, k, 1] * m1 + Eu[i, k, 2] * m2
        out[i, k + 3] = Eu[i, k, 0] * l0 + Eu[i, k, 1] * l1 + Eu[i, k, 2] * l2


@njit(inline="always", **JIT)
def _xt_force(Eu, ru, i, f, p):
    """f[p] += X_i^T f[i] (:func:`~.articulated._apply_XT_force` on indices)."""
    f0, f1, f2, f3, f4, f5 = f[i, 0], f[i, 1], f[i, 2], f[i, 3], f[i, 4], f[i, 5]
    g0 = Eu[i, 0, 0] * f3 + Eu[i, 1, 0] * f4 + Eu[i, 2, 0] * f5
    g1 = Eu[i, 0, 1] * f3 + Eu[i, 1, 1] * f4 + Eu[i, 2, 1] * f5
    g2 = Eu[i, 0, 2] * f3 + Eu[i, 1, 2] * f4 + Eu[i, 2, 2] * f5
    m0, m1, m2 = _cross(ru[i, 0], ru[i, 1], ru[i, 2], g0, g1, g2)
    f[p, 0] += Eu[i, 0, 0] * f0 + Eu[i, 1, 0] * f1 + Eu[i, 2, 0] * f2 + m0
    f[p, 1] += Eu[i, 0, 1] * f0 + Eu[i, 1, 1] * f1 + Eu[i, 2, 1] * f2 + m1
    f[p, 2] += Eu[i, 0, 2] * f0 + Eu[i, 1, 2] * f1 + Eu[i, 2, 2] * f2 + m2
    f[p, 3] += g0
    f[p, 4] += g1
    f[p, 5] += g2


@njit(inline="always", **JIT)  # inlined: a call passes the tree's arrays one by one (~0.3 µs)
def _complex_kinematics(tree, x, q, qd, cos_q, sin_q, poses, Eup, rup, E0, p0, v, c):
    """The kinematics of :func:`~.poses.tree_kinematics` on complex states (the same formulas:
    Eup = E_axis(q) Etree, E0_i = Eup E0_p, p0_i = p0_p + E0_p^T r, v_i = X v_p + S qd,
    c_i = v_i x S qd), arrays in place of the kernel's scalars. ``poses`` False: the poses
    (Eup, rup, E0, p0) are kept (a velocity direction leaves them real). cos_q, sin_q: of the
    real joint positions; cos(q + i h) = cos q - i h sin q exactly in double precision for the
    complex step's h (cosh h = 1, sinh h = h)."""
    if poses:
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
        if poses:
            for a in range(3):
                rup[i, a] = tree.rtree[i, a]
                for b in range(3):
                    Eup[i, a, b] = tree.Etree[i, a, b]
            if kind == 0:  # rows a1, a2 of Etree rotated about axis ax
                a1, a2 = (ax + 1) % 3, (ax + 2) % 3
                cr, sr = cos_q[i - 1], sin_q[i - 1]
                cq, sq = cr - 1j * (sr * qi.imag), sr + 1j * (cr * qi.imag)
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
        _x_motion(Eup, rup, i, v, p, v)
        k = ax + 3 * kind
        v[i, k] += qdi
        for a in range(6):
            c[i, a] = 0.0
        e0, e1, e2 = 1.0 * (ax == 0), 1.0 * (ax == 1), 1.0 * (ax == 2)
        c0, c1, c2 = _cross(v[i, 0], v[i, 1], v[i, 2], e0, e1, e2)
        if kind == 0:  # c = [w x e; vlin x e] qd
            d0, d1, d2 = _cross(v[i, 3], v[i, 4], v[i, 5], e0, e1, e2)
            c[i, 0], c[i, 1], c[i, 2], c[i, 3], c[i, 4], c[i, 5] = c0 * qdi, c1 * qdi, c2 * qdi, d0 * qdi, d1 * qdi, d2 * qdi
        else:  # c = [0; w x e] qd
            c[i, 3], c[i, 4], c[i, 5] = c0 * qdi, c1 * qdi, c2 * qdi


#: the 18 coordinates of a body's motion the contact forces depend on: its rotation E0 (9,
#: row-major), origin p0 (3, F0), angular and linear velocity (3 + 3, body coordinates)
NZ = 18


@njit(inline="always", **JIT)
def _point_sensitivity(E, p, v, r, F, lj, Kb, PU, DV):
    """One point's contact, linearised in its body's motion z (:data:`NZ` coordinates): adds
    d(wrench on the body, body coordinates)/dz to Kb (6, NZ), writes d(u_dot)/dz into PU and
    dV/dz into DV (3, NZ). ``lj``: the point's law Jacobian (:func:`point_jacobian`); E, p, v
    the body's pose and velocity, r the point (body coordinates), F its force (F0)."""
    c0, c1, c2 = _cross(v[0], v[1], v[2], r[0], r[1], r[2])
    vb = (v[3] + c0, v[4] + c1, v[5] + c2)  # point velocity, body coordinates
    rx = ((0.0, -r[2], r[1]), (r[2], 0.0, -r[0]), (-r[1], r[0], 0.0))
    DP = np.zeros((3, NZ))
    for m in range(3):
        for z in range(NZ):
            DV[m, z] = 0.0
        for a in range(3):  # P = p + E^T r, V = E^T vb
            DP[m, 3 * a + m] = r[a]
            DV[m, 3 * a + m] = vb[a]
        DP[m, 9 + m] = 1.0
        for s in range(3):
            DV[m, 12 + s] = -(E[0, m] * rx[0][s] + E[1, m] * rx[1][s] + E[2, m] * rx[2][s])
            DV[m, 15 + s] = E[s, m]
    dF = np.empty((3, NZ))
    for m in range(3):
        for z in range(NZ):
            sf = su = 0.0
            for s in range(3):
                sf += lj[m, s] * DP[s, z] + lj[m, 3 + s] * DV[s, z]
                su += lj[3 + m, s] * DP[s, z] + lj[3 + m, 3 + s] * DV[s, z]
            dF[m, z] = sf
            PU[m, z] = su
    for z in range(NZ):  # fb = E F: dfb = dE F + E dF, the wrench [r x fb; fb]
        f0 = E[0, 0] * dF[0, z] + E[0, 1] * dF[1, z] + E[0, 2] * dF[2, z]
        f1 = E[1, 0] * dF[0, z] + E[1, 1] * dF[1, z] + E[1, 2] * dF[2, z]
        f2 = E[2, 0] * dF[0, z] + E[2, 1] * dF[1, z] + E[2, 2] * dF[2, z]
        if z < 9:
            a, cc = z // 3, z % 3
            if a == 0:
                f0 += F[cc]
            elif a == 1:
                f1 += F[cc]
            else:
                f2 += F[cc]
        m0, m1, m2 = _cross(r[0], r[1], r[2], f0, f1, f2)
        Kb[0, z] += m0
        Kb[1, z] += m1
        Kb[2, z] += m2
        Kb[3, z] += f0
        Kb[4, z] += f1
        Kb[5, z] += f2


@njit(inline="always", **JIT)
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
    inertia, parent, jaxis, jkind = tree.inertia, tree.parent, tree.jaxis, tree.jkind
    for i in range(1, nb):
        _x_motion(Eup, rup, i, a, parent[i], a)
        a[i, jaxis[i] + 3 * jkind[i]] += ydot[13 + nj + i - 1]
        for k in range(6):
            a[i, k] += c[i, k]
    for i in range(nb):  # f_i = I a + v x* (I v) - f_ext
        v0, v1, v2, v3, v4, v5 = v[i, 0], v[i, 1], v[i, 2], v[i, 3], v[i, 4], v[i, 5]
        e0, e1, e2, e3, e4, e5 = a[i, 0], a[i, 1], a[i, 2], a[i, 3], a[i, 4], a[i, 5]
        f[i, 0] = _row6(inertia, i, 0, e0, e1, e2, e3, e4, e5) - fext[i, 0]
        f[i, 1] = _row6(inertia, i, 1, e0, e1, e2, e3, e4, e5) - fext[i, 1]
        f[i, 2] = _row6(inertia, i, 2, e0, e1, e2, e3, e4, e5) - fext[i, 2]
        f[i, 3] = _row6(inertia, i, 3, e0, e1, e2, e3, e4, e5) - fext[i, 3]
        f[i, 4] = _row6(inertia, i, 4, e0, e1, e2, e3, e4, e5) - fext[i, 4]
        f[i, 5] = _row6(inertia, i, 5, e0, e1, e2, e3, e4, e5) - fext[i, 5]
        h0 = _row6(inertia, i, 0, v0, v1, v2, v3, v4, v5)
        h1 = _row6(inertia, i, 1, v0, v1, v2, v3, v4, v5)
        h2 = _row6(inertia, i, 2, v0, v1, v2, v3, v4, v5)
        h3 = _row6(inertia, i, 3, v0, v1, v2, v3, v4, v5)
        h4 = _row6(inertia, i, 4, v0, v1, v2, v3, v4, v5)
        h5 = _row6(inertia, i, 5, v0, v1, v2, v3, v4, v5)
        a0, a1, a2 = _cross(v[i, 0], v[i, 1], v[i, 2], h0, h1, h2)
        b0, b1, b2 = _cross(v[i, 3], v[i, 4], v[i, 5], h3, h4, h5)
        c0, c1, c2 = _cross(v[i, 0], v[i, 1], v[i, 2], h3, h4, h5)
        f[i, 0] += a0 + b0
        f[i, 1] += a1 + b1
        f[i, 2] += a2 + b2
        f[i, 3] += c0
        f[i, 4] += c1
        f[i, 5] += c2
    for i in range(nb - 1, 0, -1):
        res[5 + i] = f[i, jaxis[i] + 3 * jkind[i]] - tau[i - 1]
        if friction:
            res[5 + i] += tree.friction[i - 1] * qd[i - 1]
        _xt_force(Eup, rup, i, f, parent[i])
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
    relax = tree.Kt / tree.Dt
    for r in range(nv):  # row by row: a column of A spans its rows' cache lines
        for b in range(nr, nr + 3 * nc):
            A[_acc_index(r, nj), b] = 0.0
    for j in range(nc):
        row = nr + 3 * j
        for a in range(3):
            for b in range(nr):
                A[row + a, b] = 0.0
        if w.cp_state[j] == 0:  # free, as the derivative found it: u_dot = -(Kt/Dt) u
            for a in range(3):
                for b in range(3):
                    A[row + a, row + b] = -relax if a == b else 0.0
            continue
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
    # the points' contact linearised in their body's motion, summed per body
    cb_of = np.full(nb, -1, np.int64)  # body -> its index among the bodies in contact
    bodies = np.empty(nb, np.int64)
    nbc = 0
    for a_ in range(na):
        b = tree.cp_body[active[a_]]
        if cb_of[b] < 0:
            cb_of[b] = nbc
            bodies[nbc] = b
            nbc += 1
    Kb = np.zeros((max(nbc, 1), 6, NZ))
    PU, DV = np.empty((max(na, 1), 3, NZ)), np.empty((max(na, 1), 3, NZ))
    for a_ in range(na):
        j = active[a_]
        b = tree.cp_body[j]
        _point_sensitivity(w.E0[b], w.p0[b], w.v[b], tree.cp_pos[j], w.cp_force[j], law_jac[a_],
                           Kb[cb_of[b]], PU[a_], DV[a_])
    Z = np.empty((max(nbc, 1), NZ, nr))  # each contact body's motion, per direction
    # one complex-step direction per rigid-body state: the poses' first, then the velocities'
    # (those leave the poses real: computed once, between the two)
    xc, qc, qdc = np.empty(13, np.complex128), np.empty(nj, np.complex128), np.empty(nj, np.complex128)
    cos_q, sin_q = np.empty(nj), np.empty(nj)
    for i in range(nj):
        cos_q[i], sin_q[i] = math.cos(y[13 + i]), math.sin(y[13 + i])
    Eup, E0 = np.empty((nb, 3, 3), np.complex128), np.empty((nb, 3, 3), np.complex128)
    rup, p0 = np.empty((nb, 3), np.complex128), np.empty((nb, 3), np.complex128)
    v, c = np.empty((nb, 6), np.complex128), np.empty((nb, 6), np.complex128)
    fext, acc, frc = (np.empty((nb, 6), np.complex128), np.empty((nb, 6), np.complex128),
                      np.empty((nb, 6), np.complex128))
    res = np.empty(nv, np.complex128)
    dres = np.empty(nv)
    order = np.empty(nr + 1, np.int64)  # -1: the real poses, before the velocity directions
    o = 0
    for k in range(nr):
        if k < 7 or 13 <= k < 13 + nj:
            order[o] = k
            o += 1
    order[o] = -1
    o += 1
    for k in range(nr):
        if 7 <= k < 13 or k >= 13 + nj:
            order[o] = k
            o += 1
    h = H_STEP
    Ar = np.zeros((nr, nr))  # A's rigid-body block, written by columns here (small: in cache)
    for k in order:
        for i in range(13):
            xc[i] = y[i]
        for i in range(nj):
            qc[i] = y[13 + i]
            qdc[i] = y[13 + nj + i]
        if k < 0:
            _complex_kinematics(tree, xc, qc, qdc, cos_q, sin_q, True, Eup, rup, E0, p0, v, c)
            continue
        if k < 13:
            xc[k] += 1j * h
        elif k < 13 + nj:
            qc[k - 13] += 1j * h
        else:
            qdc[k - 13 - nj] += 1j * h
        poses = k < 7 or 13 <= k < 13 + nj
        _complex_kinematics(tree, xc, qc, qdc, cos_q, sin_q, poses, Eup, rup, E0, p0, v, c)
        for i in range(nb):
            for m in range(6):
                fext[i, m] = w.fext[i, m]
        for cb in range(nbc):
            b = bodies[cb]
            for a in range(3):
                for m in range(3):
                    Z[cb, 3 * a + m, k] = E0[b, a, m].imag / h
                Z[cb, 9 + a, k] = p0[b, a].imag / h
            for m in range(6):
                Z[cb, 12 + m, k] = v[b, m].imag / h
            for m in range(6):
                s = 0.0
                for z in range(NZ):
                    s += Kb[cb, m, z] * Z[cb, z, k]
                fext[b, m] += 1j * (h * s)
        _complex_residual(tree, ydot, tau, qdc, full, Eup, rup, E0, v, c, fext, acc, frc, res)
        for r in range(nv):
            dres[r] = -res[r].imag / h
        _solve(L, dres, dres)
        for r in range(nv):
            Ar[_acc_index(r, nj), k] = dres[r]
        # kinematic rows: quaternion rate with its norm stabilisation, E^T v, q rates
        p0_, p1_, p2_, p3_ = xc[0], xc[1], xc[2], xc[3]
        w0, w1, w2 = xc[7], xc[8], xc[9]
        stab = 0.1 * cmath.sqrt(w0 * w0 + w1 * w1 + w2 * w2) * (1.0 - (p0_ * p0_ + p1_ * p1_ + p2_ * p2_ + p3_ * p3_))
        Ar[0, k] = (0.5 * (-p1_ * w0 - p2_ * w1 - p3_ * w2) + stab * p0_).imag / h
        Ar[1, k] = (0.5 * (p0_ * w0 - p3_ * w1 + p2_ * w2) + stab * p1_).imag / h
        Ar[2, k] = (0.5 * (p3_ * w0 + p0_ * w1 - p1_ * w2) + stab * p2_).imag / h
        Ar[3, k] = (0.5 * (-p2_ * w0 + p1_ * w1 + p0_ * w2) + stab * p3_).imag / h
        for m in range(3):
            Ar[4 + m, k] = (E0[0, 0, m] * xc[10] + E0[0, 1, m] * xc[11] + E0[0, 2, m] * xc[12]).imag / h
        for i in range(nj):
            Ar[13 + i, k] = 1.0 if k == 13 + nj + i else 0.0
    for i in range(nr):
        for k in range(nr):
            A[i, k] = Ar[i, k]
    # deformation rows d u_dot/d(rigid-body state), and columns M^-1 J_j^T dF_j/du_j
    Jp = np.empty((3, nv))
    col = np.empty(nv)
    for a_ in range(na):
        j = active[a_]
        cb = cb_of[tree.cp_body[j]]
        row = nr + 3 * j
        for m in range(3):
            for k in range(nr):
                s = 0.0
                for z in range(NZ):
                    s += PU[a_, m, z] * Z[cb, z, k]
                A[row + m, k] = s
            for r in range(nv):  # J_j: dV_j/d nu
                k = _acc_index(r, nj)
                s = 0.0
                for z in range(NZ):
                    s += DV[a_, m, z] * Z[cb, z, k]
                Jp[m, r] = s
        for s_ in range(3):
            for r in range(nv):
                col[r] = Jp[0, r] * law_jac[a_, 0, 6 + s_] + Jp[1, r] * law_jac[a_, 1, 6 + s_] + Jp[2, r] * law_jac[a_, 2, 6 + s_]
            _solve(L, col, col)
            for r in range(nv):
                A[_acc_index(r, nj), row + s_] = col[r]
    # B: M^-1 [0; 1]
    for i in range(nj):
        for r in range(nv):
            col[r] = 1.0 if r == 6 + i else 0.0
        _solve(L, col, col)
        for r in range(nv):
            B[_acc_index(r, nj), i] = col[r]
