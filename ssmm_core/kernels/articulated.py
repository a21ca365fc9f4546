"""The floating-base Articulated Body Algorithm (compiled; Featherstone ch. 9, thesis §2.5):
the block form :func:`aba_blocks` (the simulator's) and the dense reference :func:`aba_dense`,
with the spatial transform and inertia helpers they share with the RNEA and CRBA kernels."""
from __future__ import annotations

import math

from numba import njit

from .buffers import CONTRACTED, JIT, PART
from .poses import _cross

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
def _body_force(I, v, a, fext, out):
    """out = I a + v ×* (I v) - fext: a body's force in the RNEA (its inertia I, velocity v,
    acceleration a, external force fext; body coordinates)."""
    _bias_force(I, v, fext, out)
    for r in range(6):
        s = 0.0
        for m in range(6):
            s += I[r, m] * a[m]
        out[r] += s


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


@njit(**PART)
def aba_blocks(tree, tau, w, qdd, a_base):
    """Floating-base Articulated Body Algorithm (Featherstone ch. 9, thesis §2.5).

    Needs :func:`~.poses.tree_kinematics` first and the external spatial forces in
    ``w.fext`` (body coordinates). Writes the joint accelerations ``qdd`` and the base spatial acceleration ``a_base`` (F1
    coordinates, gravity included). Gravity enters as a fictitious acceleration of the world,
    so the recursion itself runs without it (spatial_v2's FDfb does the same). The articulated
    inertias pass to the parents by 3x3 blocks (:func:`_add_congruence_upper`)."""
    _aba_blocked(tree, tau, w, qdd, a_base)


@njit(**CONTRACTED)
def aba_blocked_contracted(tree, tau, w, qdd, a_base):
    """:func:`aba_blocks` with contracted multiply-adds (the derivative's)."""
    _aba_blocked(tree, tau, w, qdd, a_base)


@njit(**PART)
def aba_dense(tree, tau, w, qdd, a_base):
    """:func:`aba_blocks` with dense 6x6 transform products: the reference of the block form."""
    _aba_dense(tree, tau, w, qdd, a_base)


@njit(inline="always", **JIT)
def _aba(tree, tau, w, qdd, a_base, blocked):
    """The ABA of :func:`aba_blocks` (``blocked``) or of :func:`aba_dense`, for the plain path
    of the benchmark; the derivatives inline :func:`_aba_blocked` or :func:`_aba_dense` alone
    (an inlined callee costs numba's compile in proportion to its size: not both forms)."""
    if blocked:
        _aba_blocked(tree, tau, w, qdd, a_base)
    else:
        _aba_dense(tree, tau, w, qdd, a_base)


@njit(inline="always", **JIT)
def _bias_forces(tree, w):
    """The ABA's start: IA = I and pA = v ×* (I v) - fext of every body."""
    for i in range(tree.parent.shape[0]):
        for r_ in range(6):
            for c_ in range(6):
                w.IA[i, r_, c_] = tree.inertia[i, r_, c_]
        _bias_force(tree.inertia[i], w.v[i], w.fext[i], w.pA[i])


@njit(inline="always", **JIT)
def _aba_blocked(tree, tau, w, qdd, a_base):
    """The ABA of :func:`aba_blocks`: each body's passes on scalars (:func:`_aba_backward_body`
    and :func:`_aba_forward_body`), inlined into the derivative."""
    nb = tree.parent.shape[0]
    _bias_forces(tree, w)
    for i in range(nb - 1, 0, -1):
        _aba_backward_body(tree, tau, w, i)
    _base_acceleration_solve(w)
    for i in range(1, nb):
        _aba_forward_body(tree, w, qdd, i)
    _base_acceleration_out(tree, w, a_base)


@njit(inline="always", **JIT)
def _aba_dense(tree, tau, w, qdd, a_base):
    """The ABA of :func:`aba_dense`: arrays and dense 6x6 products."""
    nb = tree.parent.shape[0]
    _bias_forces(tree, w)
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
        _add_congruence_dense(w.Eup[i], w.rup[i], IA, X, T, w.IA[p])
        _apply_XT_force(w.Eup[i], w.rup[i], pA, w.pA[p])
    _base_acceleration_solve(w)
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
    _base_acceleration_out(tree, w, a_base)


@njit(inline="always", **JIT)
def _base_acceleration_solve(w):
    """The base's spatial acceleration without gravity: IA a = -pA."""
    for r_ in range(6):
        w.T[0, r_] = -w.pA[0, r_]
    _solve_spd6(w.IA[0], w.T[0], w.L, w.a[0])


@njit(inline="always", **JIT)
def _base_acceleration_out(tree, w, a_base):
    """a_base = the base's acceleration plus the fictitious acceleration of gravity (F1 coordinates)."""
    E = w.E0[0]
    g = tree.gravity
    for r_ in range(3):
        a_base[r_] = w.a[0, r_]
        a_base[r_ + 3] = w.a[0, r_ + 3] + E[r_, 0] * g[0] + E[r_, 1] * g[1] + E[r_, 2] * g[2]


@njit(inline="always", **JIT)
def _crba_from_transforms(tree, w, M, Ic, F, G):
    """CRBA: M = H(q) (nv = 5 + nb square, generalized accelerations [a_base (F1); qdd]) from
    the transforms Eup, rup in ``w`` (they depend on q alone: the caller's kinematics, or the
    last derivative's); Ic (nb, 6, 6), F, G (nb, 6): scratch (the composite inertias, the
    forces Ic_i S_i carried to the root)."""
    nb = tree.parent.shape[0]
    for i in range(nb):
        for r in range(6):
            for c in range(6):
                Ic[i, r, c] = tree.inertia[i, r, c]
    for i in range(nb - 1, 0, -1):
        _add_congruence(w.Eup[i], w.rup[i], Ic[i], w.T, w.L, Ic[tree.parent[i]])
    for r in range(6):
        for c in range(6):
            M[r, c] = Ic[0, r, c]
    for i in range(1, nb):
        si = tree.jaxis[i] + 3 * tree.jkind[i]
        for k in range(6):
            F[i, k] = Ic[i, k, si]
        M[5 + i, 5 + i] = F[i, si]
        j = i
        while True:
            for k in range(6):
                G[i, k] = 0.0
            _apply_XT_force(w.Eup[j], w.rup[j], F[i], G[i])
            for k in range(6):
                F[i, k] = G[i, k]
            j = tree.parent[j]
            if j == 0:
                break
            sj = tree.jaxis[j] + 3 * tree.jkind[j]
            M[5 + i, 5 + j] = M[5 + j, 5 + i] = F[i, sj]
        for k in range(6):
            M[k, 5 + i] = M[5 + i, k] = F[i, k]
