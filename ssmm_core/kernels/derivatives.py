"""Exact Jacobians of the state derivative (compiled; docs/linear-models.md): A = d ydot/d y
and B = d ydot/d tau of :func:`~.integrators.derivative_full`, in the state's own coordinates.

The state derivative has the structure ``nu_dot = M^-1 (tau_eff + sum_j J_j^T F_j - C)``,
``u_j_dot = g_j(P_j, V_j, u_j)``, the point's world position P_j and velocity V_j functions of
the rigid-body state alone. So:

* per contact point, the law's Jacobians dF_j/d(P, V, u_j) and dg_j/d(P, V, u_j) are closed
  form (:func:`point_jacobian`: normal law, tangential spring-damper, friction-cone scaling);
* the points' blocks are summed per body into the derivative of the body's contact wrench with
  respect to the body's motion (:func:`_point_sensitivity`: rotation, origin, velocity);
* the rigid-body part (M, C, the point kinematics, J_j^T) is differentiated in forward mode,
  one direction per rigid-body state (13 + 2 nj), all at once (:func:`_rigid_tangents`: the
  tangents of the kinematics and of the RNEA, each step of the recursions differentiated by
  hand, on the real values of one pass, the direction the innermost index; the analytic RNEA
  derivatives of Carpentier & Mansard 2018, in forward form).
  nu_dot's column is ``-M^-1 d(ID(q, nu, nu_dot) - sum J^T F - tau_eff)/dx_k`` at the fixed
  nu_dot (M from the CRBA, factored once);
* a deformation column is one point's: ``M^-1 J_j^T dF_j/du_j`` (J_j from the velocity
  directions) and the point's 3x3 block dg_j/du_j.

At the non-smooth points the branch the contact kernel takes is differentiated: a point at the
surface (delta = 0) or where the law pulls (N <= 0) is free; at the cone's edge (``|f_t| = mu N``
exactly) the kernel sticks. The plane under a point is held (its choice is piecewise constant).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.extending import overload

from .articulated import aba_blocks
from .buffers import JIT
from .contact import _ground_slope, _select_plane
from .data_entry import _views, crba_data
from .integrators import derivative_full
from .poses import _cross, _unit_cross, tree_kinematics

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


@njit(inline="always", **JIT)
def _tangential_force(g, Kt, Dt, n0, n1, n2, ddelta, V, u):
    """The tangential force before the cone, f = -g (Kt t + Dt vt) (N): t and vt the tangential
    parts of u (m) and V (m/s), ``ddelta`` = n·V."""
    un = n0 * u[0] + n1 * u[1] + n2 * u[2]
    return (-g * (Kt * (u[0] - un * n0) + Dt * (V[0] - ddelta * n0)),
            -g * (Kt * (u[1] - un * n1) + Dt * (V[1] - ddelta * n1)),
            -g * (Kt * (u[2] - un * n2) + Dt * (V[2] - ddelta * n2)))


@njit(inline="always", **JIT)
def point_rate_jacobian(law, K, D, mu, Kt, Dt, n0, n1, n2, rho, P, V, u, J, fx):
    """:func:`point_jacobian`'s velocity and deformation columns alone, J[:, 3:9] = d(F,
    u_dot)/d(V, u) (columns 0:3 not written), under the plane n·P = rho: the same expressions
    in the same order, so the same numbers to the bit, without the position columns or a heap
    array (the implicit step's, which keeps the position terms explicit; the ground's normal
    moving with P enters only the position columns, so a heightfield's tangent plane gives its
    columns too). ``fx``: (4, 9) scratch. Returns the branch (0 free, 1 sticking, 2 sliding)."""
    relax = Kt / Dt
    for a in range(6):
        for b in range(3, 9):
            J[a, b] = 0.0
    delta = n0 * P[0] + n1 * P[1] + n2 * P[2] - rho
    N = g = ddelta = N_r = 0.0
    if delta < 0.0:
        ddelta = n0 * V[0] + n1 * V[1] + n2 * V[2]
        N, g, _, N_r, _ = _law_rates(law, delta, ddelta, K, D)
    if not N > 0.0:  # free: u_dot = -(Kt/Dt) u
        for a in range(3):
            J[3 + a, 6 + a] = -relax
        return 0
    n = (n0, n1, n2)
    f0, f1, f2 = _tangential_force(g, Kt, Dt, n0, n1, n2, ddelta, V, u)
    f = (f0, f1, f2)
    for a in range(3):
        for b in range(3):
            pi = (1.0 if a == b else 0.0) - n[a] * n[b]
            fx[a, 3 + b] = -g * Dt * pi
            fx[a, 6 + b] = -g * Kt * pi
    for b in range(3):
        fx[3, 3 + b], fx[3, 6 + b] = N_r * n[b], 0.0
    fs = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
    limit = mu * N
    state = 1
    if fs > limit:  # sliding: f' = mu N f/|f|, u_dot = -(f'/g + Kt t)/Dt
        state = 2
        s = limit / fs
        for b in range(3, 9):
            proj = (f0 * fx[0, b] + f1 * fx[1, b] + f2 * fx[2, b]) / fs
            for a in range(3):  # df' = mu f^ dN + s (1 - f^ f^T) df
                J[a, b] = mu * f[a] / fs * fx[3, b] + s * (fx[a, b] - f[a] / fs * proj)
        for a in range(3):
            fa = s * f[a]
            for b in range(3, 9):
                tb = Kt * ((1.0 if a == b - 6 else 0.0) - n[a] * n[b - 6]) if b >= 6 else 0.0
                J[3 + a, b] = -(J[a, b] / g - fa * 0.0 / (g * g) + tb) / Dt
    else:  # sticking: f' = f, u_dot = vt
        for a in range(3):
            for b in range(3, 9):
                J[a, b] = fx[a, b]
            for b in range(3):
                J[3 + a, 3 + b] = (1.0 if a == b else 0.0) - n[a] * n[b]
    for a in range(3):  # F = N n + f'; the normal part of u relaxes
        for b in range(3, 9):
            J[a, b] += n[a] * fx[3, b]
        for b in range(3):
            J[3 + a, 6 + b] -= relax * n[a] * n[b]
    return state


@njit(inline="always", **JIT)  # inlined into the Jacobian loop: a call passes 6 array views
def point_jacobian(law, K, D, mu, Kt, Dt, plane, P, V, u, J, fx):
    """The contact law at one point, differentiated: J (6, 9) = d(F, u_dot)/d(P, V, u) for the
    point at P (m) moving at V (m/s), both F0, deformation u (m), under ``plane`` (a terrain
    row: n, rho); rows F (N), u_dot (m/s); columns P, V, u. ``fx``: (4, 9) scratch. Returns the
    branch the contact kernel takes: 0 free, 1 sticking, 2 sliding. The V and u columns are
    :func:`point_rate_jacobian`'s; the P columns (through the depth) are added here."""
    n0, n1, n2, rho = plane[0], plane[1], plane[2], plane[3]
    state = point_rate_jacobian(law, K, D, mu, Kt, Dt, n0, n1, n2, rho, P, V, u, J, fx)
    for a in range(6):
        for b in range(3):
            J[a, b] = 0.0
    if state == 0:
        return 0
    n = (n0, n1, n2)
    delta = n0 * P[0] + n1 * P[1] + n2 * P[2] - rho
    ddelta = n0 * V[0] + n1 * V[1] + n2 * V[2]
    N, g, N_d, _, g_d = _law_rates(law, delta, ddelta, K, D)
    f0, f1, f2 = _tangential_force(g, Kt, Dt, n0, n1, n2, ddelta, V, u)
    f = (f0, f1, f2)
    # fx rows 0-2: df/dP; row 3: dN/dP (g depends on P through delta only)
    for a in range(3):
        for b in range(3):
            fx[a, b] = f[a] / g * g_d * n[b]
    for b in range(3):
        fx[3, b] = N_d * n[b]
    if state == 2:  # sliding: f' = mu N f/|f|, u_dot = -(f'/g + Kt t)/Dt
        fs = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        s = mu * N / fs
        for b in range(3):
            proj = (f0 * fx[0, b] + f1 * fx[1, b] + f2 * fx[2, b]) / fs
            for a in range(3):  # df' = mu f^ dN + s (1 - f^ f^T) df
                J[a, b] = mu * f[a] / fs * fx[3, b] + s * (fx[a, b] - f[a] / fs * proj)
        for a in range(3):
            fa = s * f[a]
            for b in range(3):
                J[3 + a, b] = -(J[a, b] / g - fa * (g_d * n[b]) / (g * g) + 0.0) / Dt
    else:  # sticking: f' = f, u_dot = vt
        for a in range(3):
            for b in range(3):
                J[a, b] = fx[a, b]
    for a in range(3):  # F = N n + f'
        for b in range(3):
            J[a, b] += n[a] * fx[3, b]
    return state


@njit(inline="always", **JIT)  # inlined into the Jacobian loop: a call passes 6 array views
def _point_jacobian(law, K, D, mu, Kt, Dt, plane, dn, P, V, u, J, fx):
    """:func:`point_jacobian` under a ground whose normal moves with the point: ``dn[2 a + b]``
    = d n_a / d P_b (1/m, b = x, y; a heightfield's patch, :func:`~.contact._ground_slope`),
    the plane the tangent plane at P (so d delta/d P = n + (delta / n2) d n2/d P). The
    heightfield's only (the planes keep :func:`point_jacobian`, without the normal's motion)."""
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
    # the moving normal: dN[a][b] = d n_a/d P_b, and d delta, d ddelta, d un along P_b
    dN = np.zeros((3, 3))
    for a in range(3):
        dN[a, 0], dN[a, 1] = dn[2 * a], dn[2 * a + 1]
    dd, dr, du = np.empty(3), np.empty(3), np.empty(3)
    for b in range(3):
        dd[b] = n[b] + delta / n2 * dN[2, b]
        dr[b] = V[0] * dN[0, b] + V[1] * dN[1, b] + V[2] * dN[2, b]
        du[b] = u[0] * dN[0, b] + u[1] * dN[1, b] + u[2] * dN[2, b]
    f = np.empty(3)
    for a in range(3):  # f = -g (Kt t + Dt vt), t and vt the tangential parts of u and V
        f[a] = -g * (Kt * (u[a] - un * n[a]) + Dt * (V[a] - ddelta * n[a]))
    # fx rows 0-2: df/d(P, V, u); row 3: dN/d(P, V, u) (g depends on P through delta only)
    for a in range(3):
        for b in range(3):
            pi = (1.0 if a == b else 0.0) - n[a] * n[b]
            fx[a, b] = (f[a] / g * g_d * dd[b]
                        + g * (Kt * (du[b] * n[a] + un * dN[a, b]) + Dt * (dr[b] * n[a] + ddelta * dN[a, b])))
            fx[a, 3 + b] = -g * Dt * pi
            fx[a, 6 + b] = -g * Kt * pi
    for b in range(3):
        fx[3, b], fx[3, 3 + b], fx[3, 6 + b] = N_d * dd[b] + N_r * dr[b], N_r * n[b], 0.0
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
                gb = g_d * dd[b] if b < 3 else 0.0
                tb = Kt * ((1.0 if a == b - 6 else 0.0) - n[a] * n[b - 6]) if b >= 6 else 0.0
                if b < 3:  # t = u - un n along the moving normal
                    tb = -Kt * (du[b] * n[a] + un * dN[a, b])
                J[3 + a, b] = -(J[a, b] / g - fa * gb / (g * g) + tb) / Dt
    else:  # sticking: f' = f, u_dot = vt
        for a in range(3):
            for b in range(9):
                J[a, b] = fx[a, b]
            for b in range(3):
                J[3 + a, 3 + b] = (1.0 if a == b else 0.0) - n[a] * n[b]
                J[3 + a, b] = -(dr[b] * n[a] + ddelta * dN[a, b])
    for a in range(3):  # F = N n + f'; the normal part of u relaxes
        for b in range(9):
            J[a, b] += n[a] * fx[3, b]
        for b in range(3):
            J[a, b] += N * dN[a, b]
            J[3 + a, 6 + b] -= relax * n[a] * n[b]
            J[3 + a, b] -= relax * (du[b] * n[a] + un * dN[a, b])
    return state


def _law_jacobian(terrain, law, K, D, mu, Kt, Dt, P, V, u, J, fx, surf):
    """The contact law at the point P differentiated (J, as :func:`point_jacobian`) on the
    ground under it, chosen by the terrain's type when a kernel compiles: planes: the plane
    held fixed (:func:`point_jacobian`, main's code); ``(planes, grid)``: the patch's moving
    normal too (:func:`_point_jacobian`; ``surf``: 10 floats of scratch). Returns the branch.
    Compiled only."""
    raise NotImplementedError("compiled only")


@overload(_law_jacobian, inline="always")
def _law_jacobian_of_type(terrain, law, K, D, mu, Kt, Dt, P, V, u, J, fx, surf):
    if isinstance(terrain, types.Array):
        def planes_jacobian(terrain, law, K, D, mu, Kt, Dt, P, V, u, J, fx, surf):
            pl = _select_plane(terrain, P[0], P[1])
            return point_jacobian(law, K, D, mu, Kt, Dt, terrain[pl], P, V, u, J, fx)
        return planes_jacobian
    if isinstance(terrain, types.BaseTuple):
        def grid_jacobian(terrain, law, K, D, mu, Kt, Dt, P, V, u, J, fx, surf):
            _ground_slope(terrain, P[0], P[1], surf)
            return _point_jacobian(law, K, D, mu, Kt, Dt, surf[0:4], surf[4:10], P, V, u, J, fx)
        return grid_jacobian
    return None


@njit(inline="always", **JIT)
def _acc_index(r, nj):
    """Index in y of generalized velocity r (0-5 the base's, then the joints'): its rate's row
    in A is the same."""
    return 7 + r if r < 6 else 13 + nj + r - 6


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


@njit(inline="always", **JIT)
def _add_crf(v, i, hh, out):
    """out[i] += v[i] x* hh[i], crf(v) [n; f] = [w x n + vl x f; w x f] (hh a momentum)."""
    a0, a1, a2 = _cross(v[i, 0], v[i, 1], v[i, 2], hh[i, 0], hh[i, 1], hh[i, 2])
    b0, b1, b2 = _cross(v[i, 3], v[i, 4], v[i, 5], hh[i, 3], hh[i, 4], hh[i, 5])
    c0, c1, c2 = _cross(v[i, 0], v[i, 1], v[i, 2], hh[i, 3], hh[i, 4], hh[i, 5])
    out[i, 0] += a0 + b0
    out[i, 1] += a1 + b1
    out[i, 2] += a2 + b2
    out[i, 3] += c0
    out[i, 4] += c1
    out[i, 5] += c2


@njit(inline="always", **JIT)
def _rnea_forces(tree, w, ydot, a, h, f):
    """The RNEA's real pass at the derivative's accelerations (the kinematics and the contact
    forces ``w.fext`` of the last derivative): body accelerations a, momenta h = I v and the
    body forces f after the backward pass (each the force its joint transmits)."""
    nb = tree.parent.shape[0]
    nj = nb - 1
    E0, g, inertia, v = w.E0, tree.gravity, tree.inertia, w.v
    for k in range(3):
        a[0, k] = ydot[7 + k]
        a[0, 3 + k] = ydot[10 + k] - (E0[0, k, 0] * g[0] + E0[0, k, 1] * g[1] + E0[0, k, 2] * g[2])
    for i in range(1, nb):
        _x_motion(w.Eup, w.rup, i, a, tree.parent[i], a)
        a[i, tree.jaxis[i] + 3 * tree.jkind[i]] += ydot[13 + nj + i - 1]
        for k in range(6):
            a[i, k] += w.c[i, k]
    for i in range(nb):
        for r in range(6):
            h[i, r] = _row6(inertia, i, r, v[i, 0], v[i, 1], v[i, 2], v[i, 3], v[i, 4], v[i, 5])
            f[i, r] = _row6(inertia, i, r, a[i, 0], a[i, 1], a[i, 2], a[i, 3], a[i, 4], a[i, 5]) - w.fext[i, r]
        _add_crf(v, i, h, f)
    for i in range(nb - 1, 0, -1):
        _xt_force(w.Eup, w.rup, i, f, tree.parent[i])


@njit(inline="always", **JIT)
def _joint_motion(kind, ax, x0, x1, x2, x3, x4, x5):
    """-crm(S) x for the joint's motion subspace S (unit axis ax; kind 0 revolute, 1
    prismatic): d(X_i m)/dq_i = -crm(S) X_i m (Featherstone's dX/dq)."""
    a0, a1, a2 = _unit_cross(x0, x1, x2, ax)
    if kind == 0:
        b0, b1, b2 = _unit_cross(x3, x4, x5, ax)
        return a0, a1, a2, b0, b1, b2
    return 0.0, 0.0, 0.0, a0, a1, a2


@njit(inline="always", **JIT)
def _joint_force(kind, ax, f0, f1, f2, f3, f4, f5):
    """crf(S) f: d(X_i^T f)/dq_i = X_i^T crf(S) f."""
    a0, a1, a2 = _unit_cross(f0, f1, f2, ax)
    b0, b1, b2 = _unit_cross(f3, f4, f5, ax)
    if kind == 0:  # [e x n; e x f]
        return -a0, -a1, -a2, -b0, -b1, -b2
    return -b0, -b1, -b2, 0.0, 0.0, 0.0  # [e x f; 0]


@njit(inline="always", **JIT)
def _rigid_tangents(tree, w, y, ar, hr, fr, Kb, bodies, nbc, Z, dE0, dp0, dv, dc, da, dh, df, dfext, dres):
    """Forward-mode derivatives of the kinematics and the RNEA in every rigid-body direction at
    once (vector mode: the direction the innermost index, k = 0 .. nd-1 = y's rigid-body
    entries): the tangents dE0, dp0, dv of every body, the contact bodies' motion Z and wrench
    derivative dfext (Kb Z), and dres (nv, nd) = d[f_0; f_i[axis]]/dy_k at the fixed
    accelerations (the joint friction's term not included). ar, hr, fr: the real pass
    (:func:`_rnea_forces`). Each step of the recursions differentiated by hand; the joint's own
    direction adds Featherstone's dX/dq = -crm(S) X."""
    nb = tree.parent.shape[0]
    nj = nb - 1
    nd = 13 + 2 * nj
    Eup, rup, E0, V, C = w.Eup, w.rup, w.E0, w.v, w.c
    inertia, g = tree.inertia, tree.gravity
    for i in range(nb):  # seeds: only the base's own states move the base
        for a in range(3):
            for k in range(nd):
                dp0[i, a, k] = 0.0
            for b in range(3):
                for k in range(nd):
                    dE0[i, a, b, k] = 0.0
        for m in range(6):
            for k in range(nd):
                dv[i, m, k] = 0.0
                dc[i, m, k] = 0.0
    for k in range(4):
        D = _drq_tuple(y, k)
        for a in range(3):
            for b in range(3):
                dE0[0, a, b, k] = D[3 * a + b]
    for a in range(3):
        dp0[0, a, 4 + a] = 1.0
    for m in range(6):
        dv[0, m, 7 + m] = 1.0
    for i in range(1, nb):
        p, ax, kind = tree.parent[i], tree.jaxis[i], tree.jkind[i]
        kq, kqd = 13 + i - 1, 13 + nj + i - 1
        r0, r1, r2 = rup[i, 0], rup[i, 1], rup[i, 2]
        for a in range(3):  # dE0 = Eup dE0_p, dp0 = dp0_p + dE0_p^T r
            e0, e1, e2 = Eup[i, a, 0], Eup[i, a, 1], Eup[i, a, 2]
            for b in range(3):
                for k in range(nd):
                    dE0[i, a, b, k] = e0 * dE0[p, 0, b, k] + e1 * dE0[p, 1, b, k] + e2 * dE0[p, 2, b, k]
            for k in range(nd):
                dp0[i, a, k] = dp0[p, a, k] + r0 * dE0[p, 0, a, k] + r1 * dE0[p, 1, a, k] + r2 * dE0[p, 2, a, k]
        if kind == 0:  # the joint's own direction: dEup E0_p (rows a1, a2 of E0_i turned)
            a1, a2 = (ax + 1) % 3, (ax + 2) % 3
            for b in range(3):
                dE0[i, a1, b, kq] += E0[i, a2, b]
                dE0[i, a2, b, kq] -= E0[i, a1, b]
        else:  # E0_p^T dr = row ax of E0_i
            for a in range(3):
                dp0[i, a, kq] += E0[i, ax, a]
        e00, e01, e02 = Eup[i, 0, 0], Eup[i, 0, 1], Eup[i, 0, 2]
        e10, e11, e12 = Eup[i, 1, 0], Eup[i, 1, 1], Eup[i, 1, 2]
        e20, e21, e22 = Eup[i, 2, 0], Eup[i, 2, 1], Eup[i, 2, 2]
        for k in range(nd):  # dv = X dv_p
            w0, w1, w2 = dv[p, 0, k], dv[p, 1, k], dv[p, 2, k]
            c0, c1, c2 = _cross(r0, r1, r2, w0, w1, w2)
            t0, t1, t2 = dv[p, 3, k] - c0, dv[p, 4, k] - c1, dv[p, 5, k] - c2
            dv[i, 0, k] = e00 * w0 + e01 * w1 + e02 * w2
            dv[i, 1, k] = e10 * w0 + e11 * w1 + e12 * w2
            dv[i, 2, k] = e20 * w0 + e21 * w1 + e22 * w2
            dv[i, 3, k] = e00 * t0 + e01 * t1 + e02 * t2
            dv[i, 4, k] = e10 * t0 + e11 * t1 + e12 * t2
            dv[i, 5, k] = e20 * t0 + e21 * t1 + e22 * t2
        jv = _joint_motion(kind, ax, V[i, 0], V[i, 1], V[i, 2], V[i, 3], V[i, 4], V[i, 5])
        for m in range(6):
            dv[i, m, kq] += jv[m]
        dv[i, ax + 3 * kind, kqd] += 1.0
        qdi = y[13 + nj + i - 1]
        for k in range(nd):  # c = -crm(S) v qd: dc = -crm(S) dv qd (+ -crm(S) v at qd's own)
            jc = _joint_motion(kind, ax, dv[i, 0, k], dv[i, 1, k], dv[i, 2, k], dv[i, 3, k], dv[i, 4, k], dv[i, 5, k])
            for m in range(6):
                dc[i, m, k] = jc[m] * qdi
        for m in range(6):
            dc[i, m, kqd] += jv[m]
    # the contact bodies' motion and their wrenches' derivative
    for cb in range(nbc):
        b = bodies[cb]
        for k in range(nd):
            for a in range(3):
                for m in range(3):
                    Z[cb, 3 * a + m, k] = dE0[b, a, m, k]
                Z[cb, 9 + a, k] = dp0[b, a, k]
            for m in range(6):
                Z[cb, 12 + m, k] = dv[b, m, k]
        for m in range(6):
            for k in range(nd):
                dfext[b, m, k] = 0.0
            for z in range(NZ):
                kz = Kb[cb, m, z]
                for k in range(nd):
                    dfext[b, m, k] += kz * Z[cb, z, k]
    # the RNEA's tangent at the fixed accelerations
    for k in range(nd):
        for m in range(3):
            da[0, m, k] = 0.0
            da[0, 3 + m, k] = -(dE0[0, m, 0, k] * g[0] + dE0[0, m, 1, k] * g[1] + dE0[0, m, 2, k] * g[2])
    for i in range(1, nb):
        p, ax, kind = tree.parent[i], tree.jaxis[i], tree.jkind[i]
        r0, r1, r2 = rup[i, 0], rup[i, 1], rup[i, 2]
        e00, e01, e02 = Eup[i, 0, 0], Eup[i, 0, 1], Eup[i, 0, 2]
        e10, e11, e12 = Eup[i, 1, 0], Eup[i, 1, 1], Eup[i, 1, 2]
        e20, e21, e22 = Eup[i, 2, 0], Eup[i, 2, 1], Eup[i, 2, 2]
        for k in range(nd):  # da = X da_p + dc
            w0, w1, w2 = da[p, 0, k], da[p, 1, k], da[p, 2, k]
            c0, c1, c2 = _cross(r0, r1, r2, w0, w1, w2)
            t0, t1, t2 = da[p, 3, k] - c0, da[p, 4, k] - c1, da[p, 5, k] - c2
            da[i, 0, k] = e00 * w0 + e01 * w1 + e02 * w2 + dc[i, 0, k]
            da[i, 1, k] = e10 * w0 + e11 * w1 + e12 * w2 + dc[i, 1, k]
            da[i, 2, k] = e20 * w0 + e21 * w1 + e22 * w2 + dc[i, 2, k]
            da[i, 3, k] = e00 * t0 + e01 * t1 + e02 * t2 + dc[i, 3, k]
            da[i, 4, k] = e10 * t0 + e11 * t1 + e12 * t2 + dc[i, 4, k]
            da[i, 5, k] = e20 * t0 + e21 * t1 + e22 * t2 + dc[i, 5, k]
        ja = _joint_motion(kind, ax, ar[i, 0] - C[i, 0], ar[i, 1] - C[i, 1], ar[i, 2] - C[i, 2],
                           ar[i, 3] - C[i, 3], ar[i, 4] - C[i, 4], ar[i, 5] - C[i, 5])
        for m in range(6):  # X a_p = a_i - S qdd - c_i, and crm(S) S = 0
            da[i, m, 13 + i - 1] += ja[m]
    for i in range(nb):  # df = I da - dfext + dv x* (I v) + v x* (I dv)
        for r in range(6):
            i0, i1, i2, i3, i4, i5 = (inertia[i, r, 0], inertia[i, r, 1], inertia[i, r, 2],
                                      inertia[i, r, 3], inertia[i, r, 4], inertia[i, r, 5])
            for k in range(nd):
                dh[i, r, k] = (i0 * dv[i, 0, k] + i1 * dv[i, 1, k] + i2 * dv[i, 2, k]
                               + i3 * dv[i, 3, k] + i4 * dv[i, 4, k] + i5 * dv[i, 5, k])
                df[i, r, k] = (i0 * da[i, 0, k] + i1 * da[i, 1, k] + i2 * da[i, 2, k]
                               + i3 * da[i, 3, k] + i4 * da[i, 4, k] + i5 * da[i, 5, k]) - dfext[i, r, k]
        v0, v1, v2, v3, v4, v5 = V[i, 0], V[i, 1], V[i, 2], V[i, 3], V[i, 4], V[i, 5]
        h0, h1, h2, h3, h4, h5 = hr[i, 0], hr[i, 1], hr[i, 2], hr[i, 3], hr[i, 4], hr[i, 5]
        for k in range(nd):
            x0, x1, x2, x3, x4, x5 = dv[i, 0, k], dv[i, 1, k], dv[i, 2, k], dv[i, 3, k], dv[i, 4, k], dv[i, 5, k]
            y0, y1, y2, y3, y4, y5 = dh[i, 0, k], dh[i, 1, k], dh[i, 2, k], dh[i, 3, k], dh[i, 4, k], dh[i, 5, k]
            a0, a1, a2 = _cross(x0, x1, x2, h0, h1, h2)
            b0, b1, b2 = _cross(x3, x4, x5, h3, h4, h5)
            c0, c1, c2 = _cross(x0, x1, x2, h3, h4, h5)
            a3, a4, a5 = _cross(v0, v1, v2, y0, y1, y2)
            b3, b4, b5 = _cross(v3, v4, v5, y3, y4, y5)
            c3, c4, c5 = _cross(v0, v1, v2, y3, y4, y5)
            df[i, 0, k] += a0 + b0 + a3 + b3
            df[i, 1, k] += a1 + b1 + a4 + b4
            df[i, 2, k] += a2 + b2 + a5 + b5
            df[i, 3, k] += c0 + c3
            df[i, 4, k] += c1 + c4
            df[i, 5, k] += c2 + c5
    for i in range(nb - 1, 0, -1):  # df_p += X^T df_i (+ X^T crf(S) f_i at the joint's own)
        p, ax, kind = tree.parent[i], tree.jaxis[i], tree.jkind[i]
        axis = ax + 3 * kind
        for k in range(nd):
            dres[5 + i, k] = df[i, axis, k]
        jf = _joint_force(kind, ax, fr[i, 0], fr[i, 1], fr[i, 2], fr[i, 3], fr[i, 4], fr[i, 5])
        kq = 13 + i - 1
        for m in range(6):
            df[i, m, kq] += jf[m]  # after dres: the joint's torque is S^T f, S^T crf(S) f = 0
        r0, r1, r2 = rup[i, 0], rup[i, 1], rup[i, 2]
        e00, e01, e02 = Eup[i, 0, 0], Eup[i, 0, 1], Eup[i, 0, 2]
        e10, e11, e12 = Eup[i, 1, 0], Eup[i, 1, 1], Eup[i, 1, 2]
        e20, e21, e22 = Eup[i, 2, 0], Eup[i, 2, 1], Eup[i, 2, 2]
        for k in range(nd):
            f0, f1, f2, f3, f4, f5 = df[i, 0, k], df[i, 1, k], df[i, 2, k], df[i, 3, k], df[i, 4, k], df[i, 5, k]
            g0 = e00 * f3 + e10 * f4 + e20 * f5
            g1 = e01 * f3 + e11 * f4 + e21 * f5
            g2 = e02 * f3 + e12 * f4 + e22 * f5
            m0, m1, m2 = _cross(r0, r1, r2, g0, g1, g2)
            df[p, 0, k] += e00 * f0 + e10 * f1 + e20 * f2 + m0
            df[p, 1, k] += e01 * f0 + e11 * f1 + e21 * f2 + m1
            df[p, 2, k] += e02 * f0 + e12 * f1 + e22 * f2 + m2
            df[p, 3, k] += g0
            df[p, 4, k] += g1
            df[p, 5, k] += g2
    for m in range(6):
        for k in range(nd):
            dres[m, k] = df[0, m, k]


@njit(inline="always", **JIT)
def _drq_tuple(p, k):
    """d rq(p)/d p_k as 9 entries, row-major (the derivative of :func:`~.poses.rq_into`)."""
    p0, p1, p2, p3 = p[0], p[1], p[2], p[3]
    if k == 0:
        return (4 * p0, 2 * p3, -2 * p2, -2 * p3, 4 * p0, 2 * p1, 2 * p2, -2 * p1, 4 * p0)
    if k == 1:
        return (4 * p1, 2 * p2, 2 * p3, 2 * p2, 0.0, 2 * p0, 2 * p3, -2 * p0, 0.0)
    if k == 2:
        return (0.0, 2 * p1, -2 * p0, 2 * p1, 4 * p2, 2 * p3, 2 * p0, 2 * p3, 0.0)
    return (0.0, 2 * p0, 2 * p1, -2 * p0, 0.0, 2 * p2, 2 * p1, 2 * p2, 4 * p3)


#: the 18 coordinates of a body's motion the contact forces depend on: its rotation E0 (9,
#: row-major), origin p0 (3, F0), angular and linear velocity (3 + 3, body coordinates)
NZ = 18


@njit(inline="always", **JIT)
def _point_sensitivity(E, p, v, r, F, lj, Kb, PU, DV, DP, dF):
    """One point's contact, linearised in its body's motion z (:data:`NZ` coordinates): adds
    d(wrench on the body, body coordinates)/dz to Kb (6, NZ), writes d(u_dot)/dz into PU and
    dV/dz into DV (3, NZ). ``lj``: the point's law Jacobian (:func:`point_jacobian`); E, p, v
    the body's pose and velocity, r the point (body coordinates), F its force (F0); DP, dF:
    (3, NZ) scratch."""
    c0, c1, c2 = _cross(v[0], v[1], v[2], r[0], r[1], r[2])
    vb = (v[3] + c0, v[4] + c1, v[5] + c2)  # point velocity, body coordinates
    rx = ((0.0, -r[2], r[1]), (r[2], 0.0, -r[0]), (-r[1], r[0], 0.0))
    for m in range(3):
        for z in range(NZ):
            DV[m, z] = 0.0
            DP[m, z] = 0.0
        for a in range(3):  # P = p + E^T r, V = E^T vb
            DP[m, 3 * a + m] = r[a]
            DV[m, 3 * a + m] = vb[a]
        DP[m, 9 + m] = 1.0
        for s in range(3):
            DV[m, 12 + s] = -(E[0, m] * rx[0][s] + E[1, m] * rx[1][s] + E[2, m] * rx[2][s])
            DV[m, 15 + s] = E[s, m]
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
def _contact_bodies(cp_body, active, na, nb):
    """(cb_of, bodies, nbc): the bodies of the ``na`` active points ``active``, in order of
    first appearance (``bodies[:nbc]``), and each body's index among them (``cb_of``, -1 for a
    body without one)."""
    cb_of = np.full(nb, -1, np.int64)
    bodies = np.empty(nb, np.int64)
    nbc = 0
    for a_ in range(na):
        b = cp_body[active[a_]]
        if cb_of[b] < 0:
            cb_of[b] = nbc
            bodies[nbc] = b
            nbc += 1
    return cb_of, bodies, nbc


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
def jacobians_data(fb, ib, terrain, y, tau, full, ydot, A, B, M, Minv):
    """A = d ydot/d y and B = d ydot/d tau on the buffers of one ``dynamics.Data``.

    ``full``: the simulator's derivative (:func:`~.integrators.derivative_full`: contact,
    joint friction; y the full state); else the bare ABA (no contact, no friction; y = [x, q,
    qd]). A (len(y) square) and B (len(y), nj) must hold zeros where they are structurally zero
    (they are allocated so once): every other entry is written. Also writes ydot and M (the
    joint-space inertia). Kinematic rows (quaternion rate, E^T v,
    q rates) included; y's quaternion as given (not normalised, as the derivative takes it).
    Also writes Minv, the inverse of M (applied to every column below, once computed)."""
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
    L = np.empty((nv, nv))
    _cholesky(M, L)
    col = np.empty(nv)
    for c in range(nv):  # M^-1 by columns: each later column of A is one product with it
        for r in range(nv):
            col[r] = 1.0 if r == c else 0.0
        _solve(L, col, col)
        for r in range(nv):
            Minv[r, c] = col[r]
    # the contact law's Jacobians of the points in contact
    law_jac = np.empty((max(nc, 1), 6, 9))
    fx = np.empty((4, 9))
    active = np.empty(max(nc, 1), np.int64)
    na = 0
    relax = tree.Kt / tree.Dt
    surf = np.empty(10)  # a heightfield's ground under a point and its normal's slope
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
        state = _law_jacobian(terrain, tree.law, tree.K, tree.D, tree.mu, tree.Kt, tree.Dt, P, V,
                              y[row:row + 3], law_jac[na], fx, surf)
        for a in range(3):
            for b in range(3):
                A[row + a, row + b] = law_jac[na, 3 + a, 6 + b]
        if state != 0:
            active[na] = j
            na += 1
    # the points' contact linearised in their body's motion, summed per body
    cb_of, bodies, nbc = _contact_bodies(tree.cp_body, active, na, nb)
    Kb = np.zeros((max(nbc, 1), 6, NZ))
    PU, DV = np.empty((max(na, 1), 3, NZ)), np.empty((max(na, 1), 3, NZ))
    DP, dF = np.empty((3, NZ)), np.empty((3, NZ))
    for a_ in range(na):
        j = active[a_]
        b = tree.cp_body[j]
        _point_sensitivity(w.E0[b], w.p0[b], w.v[b], tree.cp_pos[j], w.cp_force[j], law_jac[a_],
                           Kb[cb_of[b]], PU[a_], DV[a_], DP, dF)
    Z = np.empty((max(nbc, 1), NZ, nr))  # each contact body's motion, per direction
    # every rigid-body direction at once (vector mode), on the real values of one RNEA pass
    ar, hr, fr = np.empty((nb, 6)), np.empty((nb, 6)), np.empty((nb, 6))
    _rnea_forces(tree, w, ydot, ar, hr, fr)
    dE0, dp0 = np.empty((nb, 3, 3, nr)), np.empty((nb, 3, nr))
    dv, dc, da, dh, df, dfext = (np.empty((nb, 6, nr)), np.empty((nb, 6, nr)), np.empty((nb, 6, nr)),
                                 np.empty((nb, 6, nr)), np.empty((nb, 6, nr)), np.zeros((nb, 6, nr)))
    dres = np.empty((nv, nr))
    _rigid_tangents(tree, w, y, ar, hr, fr, Kb, bodies, nbc, Z, dE0, dp0, dv, dc, da, dh, df, dfext, dres)
    if full:  # the joint friction's term of the residual, -(tau - c qd)
        for j in range(nj):
            dres[6 + j, 13 + nj + j] += tree.friction[j]
    Ar = np.zeros((nr, nr))  # A's rigid-body block (small: in cache)
    for r in range(nv):  # the accelerations' rows: -M^-1 dres
        row = _acc_index(r, nj)
        for c in range(nv):
            mrc = -Minv[r, c]
            for k in range(nr):
                Ar[row, k] += mrc * dres[c, k]
    # kinematic rows: the quaternion rate 1/2 G(p) w + stab p, E^T v, q rates
    p_0, p_1, p_2, p_3 = y[0], y[1], y[2], y[3]
    w_0, w_1, w_2 = y[7], y[8], y[9]
    wn = math.sqrt(w_0 * w_0 + w_1 * w_1 + w_2 * w_2)
    pn = 1.0 - (p_0 * p_0 + p_1 * p_1 + p_2 * p_2 + p_3 * p_3)
    stab = 0.1 * wn * pn  # the quaternion rate's norm stabilisation, as the derivative's
    for k in range(4):  # d/dp_k: 1/2 Q(w) e_k + stab e_k - 0.2 |w| p_k p
        Qk = ((0.0, w_0, w_1, w_2), (-w_0, 0.0, -w_2, w_1), (-w_1, w_2, 0.0, -w_0), (-w_2, -w_1, w_0, 0.0))[k]
        for m in range(4):
            Ar[m, k] = 0.5 * Qk[m] + (stab if m == k else 0.0) - 0.2 * wn * y[k] * y[m]
    for k in range(7, 10):  # d/dw: 1/2 G(p) e + p 0.1 (1 - |p|^2) w/|w|
        Gk = ((-p_1, p_0, p_3, -p_2), (-p_2, -p_3, p_0, p_1), (-p_3, p_2, -p_1, p_0))[k - 7]
        dn = 0.1 * pn * y[k] / wn if wn > 0.0 else 0.0
        for m in range(4):
            Ar[m, k] = 0.5 * Gk[m] + dn * y[m]
    for k in range(nr):
        for m in range(3):
            Ar[4 + m, k] = (dE0[0, 0, m, k] * y[10] + dE0[0, 1, m, k] * y[11] + dE0[0, 2, m, k] * y[12]
                            + w.E0[0, 0, m] * dv[0, 3, k] + w.E0[0, 1, m] * dv[0, 4, k] + w.E0[0, 2, m] * dv[0, 5, k])
    for i in range(nj):
        Ar[13 + i, 13 + nj + i] = 1.0
    for i in range(nr):
        for k in range(nr):
            A[i, k] = Ar[i, k]
    # deformation rows d u_dot/d(rigid-body state), and columns M^-1 J_j^T dF_j/du_j
    Jp = np.empty((3, nv))
    for a_ in range(na):
        j = active[a_]
        cb = cb_of[tree.cp_body[j]]
        row = nr + 3 * j
        for m in range(3):
            for k in range(nr):
                A[row + m, k] = 0.0
            for z in range(NZ):  # the direction innermost (contiguous in A's row and in Z)
                pz = PU[a_, m, z]
                for k in range(nr):
                    A[row + m, k] += pz * Z[cb, z, k]
            for r in range(nv):  # J_j: dV_j/d nu
                k = _acc_index(r, nj)
                s = 0.0
                for z in range(12, NZ):  # a velocity moves only the velocities
                    s += DV[a_, m, z] * Z[cb, z, k]
                Jp[m, r] = s
        for s_ in range(3):
            for r in range(nv):
                col[r] = Jp[0, r] * law_jac[a_, 0, 6 + s_] + Jp[1, r] * law_jac[a_, 1, 6 + s_] + Jp[2, r] * law_jac[a_, 2, 6 + s_]
            for r in range(nv):
                s = 0.0
                for c in range(nv):
                    s += Minv[r, c] * col[c]
                A[_acc_index(r, nj), row + s_] = s
    # B: M^-1 [0; 1]
    for i in range(nj):
        for r in range(nv):
            B[_acc_index(r, nj), i] = Minv[r, 6 + i]


@njit(**JIT)
def contact_force_jacobians(fb, ib, terrain, y, tau, ydot, dF, dN):
    """dF (nc, 3, len(y)) = dF_j/dy of every contact point's force F_j (N, F0) and dN (nc,
    len(y)) = dN_j/dy of its normal force N_j (N), at state y and torques tau: the state
    columns (C) of the plant's contact outputs (docs/linear-models.md, "C and D").

    The same pieces as :func:`jacobians_data`: the law's Jacobian per point
    (:func:`point_jacobian`), the point's motion in its body's (:func:`_point_sensitivity`)
    and the body's motion by the rigid-body state (:func:`_rigid_tangents`' Z); a point's own
    deformation u_j enters through the law alone. dF and dN must be zero on entry; a free
    point's rows stay zero. Also writes ydot (the derivative at y)."""
    tree, w, _ = _views(fb, ib)
    nb = tree.parent.shape[0]
    nj = nb - 1
    nr = 13 + 2 * nj
    nc = tree.cp_body.shape[0]
    derivative_full(tree, terrain, y, tau, w, ydot)
    law_jac = np.empty((max(nc, 1), 6, 9))
    normal_jac = np.empty((max(nc, 1), 9))  # dN/d(P, V, u): fx's row 3
    fx = np.empty((4, 9))
    active = np.empty(max(nc, 1), np.int64)
    na = 0
    for j in range(nc):
        if w.cp_state[j] == 0:
            continue
        P, V = w.cp_pos_world[j], w.cp_vel_world[j]
        pl = _select_plane(terrain, P[0], P[1])
        if point_jacobian(tree.law, tree.K, tree.D, tree.mu, tree.Kt, tree.Dt, terrain[pl], P, V,
                          y[nr + 3 * j:nr + 3 * j + 3], law_jac[na], fx) != 0:
            normal_jac[na] = fx[3]
            active[na] = j
            na += 1
    cb_of, bodies, nbc = _contact_bodies(tree.cp_body, active, na, nb)
    if na == 0:
        return
    # Z, each contact body's motion by the rigid-body state (its wrench derivative Kb unused)
    Kb = np.zeros((nbc, 6, NZ))
    Z = np.empty((nbc, NZ, nr))
    ar, hr, fr = np.empty((nb, 6)), np.empty((nb, 6)), np.empty((nb, 6))
    _rnea_forces(tree, w, ydot, ar, hr, fr)
    dE0, dp0 = np.empty((nb, 3, 3, nr)), np.empty((nb, 3, nr))
    dv, dc, da, dh, df, dfext = (np.empty((nb, 6, nr)), np.empty((nb, 6, nr)), np.empty((nb, 6, nr)),
                                 np.empty((nb, 6, nr)), np.empty((nb, 6, nr)), np.zeros((nb, 6, nr)))
    dres = np.empty((6 + nj, nr))
    _rigid_tangents(tree, w, y, ar, hr, fr, Kb, bodies, nbc, Z, dE0, dp0, dv, dc, da, dh, df, dfext, dres)
    PU, DV, DP, dFz = np.empty((3, NZ)), np.empty((3, NZ)), np.empty((3, NZ)), np.empty((3, NZ))
    Kscratch = np.zeros((6, NZ))
    for a_ in range(na):
        j = active[a_]
        b = tree.cp_body[j]
        cb = cb_of[b]
        _point_sensitivity(w.E0[b], w.p0[b], w.v[b], tree.cp_pos[j], w.cp_force[j], law_jac[a_],
                           Kscratch, PU, DV, DP, dFz)
        nz = np.zeros(NZ)  # dN/dz = dN/dP DP + dN/dV DV
        for z in range(NZ):
            s = 0.0
            for s_ in range(3):
                s += normal_jac[a_, s_] * DP[s_, z] + normal_jac[a_, 3 + s_] * DV[s_, z]
            nz[z] = s
        for z in range(NZ):
            for k in range(nr):
                zk = Z[cb, z, k]
                dN[j, k] += nz[z] * zk
                for m in range(3):
                    dF[j, m, k] += dFz[m, z] * zk
        row = nr + 3 * j
        for s_ in range(3):
            dN[j, row + s_] = normal_jac[a_, 6 + s_]
            for m in range(3):
                dF[j, m, row + s_] = law_jac[a_, m, 6 + s_]
