"""Symbolic spatial vector algebra and ABA in SymPy (thesis ch. 5, table 5.1, appendix A.2).

The thesis derives the explicit equations of chapter 2 with a Maple package; this module is the
same in Python (``pip install "ssmm[symbolic]"``, i.e. SymPy). Guide and results:
``docs/symbolic.md``; worked example: ``examples/symbolic_derivations.py``.

Convention: exactly that of :mod:`ssmm_core.engine.spatial` (the tests evaluate every function here
against its numeric twin). Motion vectors are ``[angular; linear]``, forces ``[moment; force]``,
``X = rot(E) xlt(r)`` maps motion coordinates from frame A to frame B (E rotates A coordinates
into B coordinates, r is B's origin in A coordinates). Vectors are 6x1 / 3x1 SymPy matrices;
arguments may be lists, numpy arrays or matrices of numbers, symbols or expressions.

The symbolic ABA (:func:`aba`) runs over a :class:`SymbolicTree` — the numeric model's data
(parent, joint_type, Xtree, inertia, gravity) as SymPy matrices — with the numeric ABA's
arguments and results (:func:`ssmm_core.engine.reference.forward_dynamics`): base state ``x`` (13:
quaternion, assumed unit; position; F1 velocity), ``q``, ``qd``, ``tau``, ``f_ext`` rows per
body; results ``a_base`` (F1, gravity included) and ``qdd``. Which quantities are symbols and
which numbers is the caller's choice: :func:`from_model` turns chosen model data into symbols
and returns their numeric values, :func:`state_symbols` makes symbolic states.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import sympy as sp

from ..engine import spatial as numeric
from ..engine.model import JOINT_TYPES, Model

# ----------------------------------------------------------------- spatial algebra (table 5.1)


def _vec(v, n):
    """``v`` as an n x 1 SymPy matrix; ValueError if it has another length."""
    m = sp.Matrix(v) if not isinstance(v, sp.MatrixBase) else v
    if len(m) == 0 and n == 0:
        return sp.zeros(0, 1)
    if m.shape == (1, n):
        m = m.T
    if m.shape != (n, 1):
        raise ValueError(f"expected a vector of {n} entries, got shape {m.shape}")
    return m


def _mat(M, n):
    M = sp.Matrix(M)
    if M.shape != (n, n):
        raise ValueError(f"expected a {n}x{n} matrix, got shape {M.shape}")
    return M


def skew(v):
    """3x3 matrix ``v×`` with ``skew(v) * u == v.cross(u)``."""
    x, y, z = _vec(v, 3)
    return sp.Matrix([[0, -z, y], [z, 0, -x], [-y, x, 0]])


def crm(v):
    """Spatial cross-product operator for motion vectors, ``v×`` (6x6)."""
    v = _vec(v, 6)
    w, lin = skew(v[:3, 0]), skew(v[3:, 0])
    return sp.BlockMatrix([[w, sp.zeros(3)], [lin, w]]).as_explicit()


def crf(v):
    """Spatial cross-product operator for force vectors, ``v×* = -crm(v).T`` (6x6)."""
    return -crm(v).T


def _ex(t):
    c, s = sp.cos(t), sp.sin(t)
    return sp.Matrix([[1, 0, 0], [0, c, s], [0, -s, c]])


def _ey(t):
    c, s = sp.cos(t), sp.sin(t)
    return sp.Matrix([[c, 0, -s], [0, 1, 0], [s, 0, c]])


def _ez(t):
    c, s = sp.cos(t), sp.sin(t)
    return sp.Matrix([[c, s, 0], [-s, c, 0], [0, 0, 1]])


#: 3x3 coordinate rotations about x, y, z, indexed by axis number.
AXIS_ROTATIONS = (_ex, _ey, _ez)


def rotx(theta):
    """Coordinate rotation about x by ``theta`` (rad) as a Plücker transform (thesis E_x)."""
    return plux(_ex(theta), [0, 0, 0])


def roty(theta):
    """Coordinate rotation about y by ``theta`` (rad) as a Plücker transform (thesis E_y)."""
    return plux(_ey(theta), [0, 0, 0])


def rotz(theta):
    """Coordinate rotation about z by ``theta`` (rad) as a Plücker transform (thesis E_z)."""
    return plux(_ez(theta), [0, 0, 0])


def xlt(r):
    """Plücker translation: frame B is frame A shifted by ``r`` (m, A coordinates)."""
    return plux(sp.eye(3), r)


def plux(E, r):
    """Plücker transform ``rot(E) xlt(r) = [[E, 0], [-E r×, E]]``."""
    E = _mat(E, 3)
    return sp.BlockMatrix([[E, sp.zeros(3)], [-E * skew(r), E]]).as_explicit()


def plux_parts(X):
    """Inverse of :func:`plux`: the (E, r) with ``plux(E, r) == X``."""
    X = _mat(X, 6)
    E = X[:3, :3]
    rx = -E.T * X[3:, :3]
    return E, sp.Matrix([rx[2, 1], rx[0, 2], rx[1, 0]])


def inv_motion(X):
    """Motion transform from B to A, ``AX_B = BX_A^-1`` (table 2.4)."""
    E, r = plux_parts(X)
    return plux(E.T, -E * r)


def force_transform(X):
    """Force transform from A to B, ``BX_A* = BX_A^-T`` (table 2.4)."""
    return inv_motion(X).T


def inv_force(X):
    """Force transform from B to A, ``AX_B* = BX_A^T`` (table 2.4)."""
    return _mat(X, 6).T


def mcI(m, c, Icom):
    """Spatial inertia of a body of mass ``m`` (kg), centre of mass ``c`` (m) and rotational
    inertia ``Icom`` about the centre of mass (kg m^2), in the body frame (parallel-axis form)."""
    C = skew(c)
    Icom = _mat(Icom, 3)
    return sp.BlockMatrix([[Icom + m * C * C.T, m * C], [m * C.T, m * sp.eye(3)]]).as_explicit()


def rq(p):
    """Rotation matrix E of the unit quaternion ``p = [p0 p1 p2 p3]`` (scalar first) that maps
    world (F0) coordinates to body (F1) coordinates, thesis eq. 2.4 (p assumed unit)."""
    p0, p1, p2, p3 = _vec(p, 4)
    half = sp.Rational(1, 2)
    return 2 * sp.Matrix([
        [p0 * p0 + p1 * p1 - half, p1 * p2 + p0 * p3, p1 * p3 - p0 * p2],
        [p1 * p2 - p0 * p3, p0 * p0 + p2 * p2 - half, p2 * p3 + p0 * p1],
        [p1 * p3 + p0 * p2, p2 * p3 - p0 * p1, p0 * p0 + p3 * p3 - half],
    ])


def quat_from_axis_angle(axis, angle):
    """Unit quaternion (scalar first) of a rotation by ``angle`` (rad) about ``axis``."""
    axis = _vec(axis, 3)
    axis = axis / sp.sqrt((axis.T * axis)[0])
    return sp.Matrix([sp.cos(angle / 2), *(sp.sin(angle / 2) * axis)])


def quat_rate(p, w, gain=None):
    """Time derivative of the quaternion ``p`` for body angular velocity ``w`` (rad/s), with the
    numeric code's norm stabilisation ``gain |w| (1 - |p|^2) p`` (gain default
    :data:`ssmm_core.engine.spatial.QUAT_STABILISATION`)."""
    p, w = _vec(p, 4), _vec(w, 3)
    gain = sp.nsimplify(numeric.QUAT_STABILISATION) if gain is None else gain
    p0, p1, p2, p3 = p
    G = sp.Matrix([[-p1, -p2, -p3], [p0, -p3, p2], [p3, p0, -p1], [-p2, p1, p0]])
    stab = gain * sp.sqrt((w.T * w)[0]) * (1 - (p.T * p)[0])
    return G * w / 2 + stab * p


def rpy_from_E(E):
    """Roll, pitch, yaw (rad; z-y-x angles of the body in the world) of world-to-body ``E``."""
    R = _mat(E, 3).T
    return sp.Matrix([sp.atan2(R[2, 1], R[2, 2]), -sp.asin(R[2, 0]), sp.atan2(R[1, 0], R[0, 0])])


# ------------------------------------------------------------------------ the kinematic tree


@dataclasses.dataclass(frozen=True)
class SymbolicTree:
    """A kinematic tree with a floating base, as in :class:`ssmm_core.engine.model.Model`.

    parent: 0-based parents, -1 for body 0 (the floating base); joint_type: "floating" then
    names of ``JOINT_TYPES``; Xtree, inertia: one 6x6 SymPy matrix per body (symbols allowed);
    gravity: 3x1 in F0 (m/s^2).
    """

    parent: tuple
    joint_type: tuple
    Xtree: tuple
    inertia: tuple
    gravity: sp.Matrix

    def __post_init__(self):
        nb = len(self.parent)
        if nb < 1 or self.parent[0] != -1 or self.joint_type[0] != "floating":
            raise ValueError("body 0 must be the floating base with parent -1")
        if not len(self.joint_type) == len(self.Xtree) == len(self.inertia) == nb:
            raise ValueError("parent, joint_type, Xtree and inertia need one entry per body")
        for i in range(1, nb):
            if not 0 <= self.parent[i] < i:
                raise ValueError(f"parent[{i}] = {self.parent[i]}: parents must come before children")
            if self.joint_type[i] not in JOINT_TYPES:
                raise ValueError(f"joint_type[{i}] = {self.joint_type[i]!r}: expected one of {sorted(JOINT_TYPES)}")
        object.__setattr__(self, "Xtree", tuple(_mat(X, 6) for X in self.Xtree))
        object.__setattr__(self, "inertia", tuple(_mat(I, 6) for I in self.inertia))
        object.__setattr__(self, "gravity", _vec(self.gravity, 3))

    @property
    def n_bodies(self) -> int:
        return len(self.parent)

    @property
    def n_joints(self) -> int:
        return len(self.parent) - 1


#: what :func:`from_model` can turn into symbols
SYMBOLIC_DATA = ("mass", "com", "inertia", "joint_position", "gravity")


def _sym(name, **assumptions):
    return sp.Symbol(name, real=True, **assumptions)


def _floats(a):
    """Numbers as SymPy Floats (fast to evaluate; ``from_model(..., exact=True)`` gives
    rationals instead, for exact simplification)."""
    return sp.Matrix(np.asarray(a, dtype=float).tolist()) if np.ndim(a) else sp.Float(float(a))


def from_model(model: Model, symbolic=(), bodies=None, exact=False):
    """``(tree, values)``: the model's data as a :class:`SymbolicTree` with the quantities named
    in ``symbolic`` (a subset of :data:`SYMBOLIC_DATA`) replaced by symbols, and ``values``
    mapping each of those symbols to the model's number (substitute it to get the model back).

    bodies: indices of the bodies whose data become symbols (default all). Symbols, per body i:
    ``m_i`` (kg), ``cx_i cy_i cz_i`` (m), ``Ixx_i Ixy_i ... Izz_i`` (kg m^2, about the centre of
    mass), ``rx_i ry_i rz_i`` (joint position: the ``r`` of ``Xtree[i] = plux(E, r)``, m; E stays
    numeric); ``gx gy gz`` (m/s^2). exact: numbers as rationals instead of Floats.
    """
    unknown = set(symbolic) - set(SYMBOLIC_DATA)
    if unknown:
        raise ValueError(f"cannot make {sorted(unknown)} symbolic; choose from {SYMBOLIC_DATA}")
    num = (lambda a: sp.nsimplify(_floats(a), rational=True)) if exact else _floats
    bodies = range(model.n_bodies) if bodies is None else bodies
    values, Xtree, inertia = {}, [], []

    def pick(names, numbers, make):
        out = []
        for name, number in zip(names, numbers):
            if make:
                s = _sym(name)
                values[s] = float(number)
                out.append(s)
            else:
                out.append(num(number))
        return out

    for i in range(model.n_bodies):
        I = np.asarray(model.inertia[i])
        m = I[3, 3]
        c = np.array([I[2, 4], I[0, 5], I[1, 3]]) / m
        C = numeric.skew(c)
        Icom = I[:3, :3] - m * C @ C.T
        E, r = numeric.plux_parts(np.asarray(model.Xtree[i]))
        here = i in bodies
        ms, = pick([f"m_{i}"], [m], here and "mass" in symbolic)
        cs = pick([f"c{a}_{i}" for a in "xyz"], c, here and "com" in symbolic)
        names = [f"I{a}{b}_{i}" for a, b in ("xx", "xy", "xz", "yy", "yz", "zz")]
        Iv = pick(names, Icom[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]], here and "inertia" in symbolic)
        Is = sp.Matrix([[Iv[0], Iv[1], Iv[2]], [Iv[1], Iv[3], Iv[4]], [Iv[2], Iv[4], Iv[5]]])
        inertia.append(mcI(ms, cs, Is))
        rs = pick([f"r{a}_{i}" for a in "xyz"], r, here and i > 0 and "joint_position" in symbolic)
        Xtree.append(plux(num(E), rs))
    g = pick(["gx", "gy", "gz"], model.gravity, "gravity" in symbolic)
    tree = SymbolicTree(tuple(int(p) for p in model.parent), tuple(model.joint_type),
                        tuple(Xtree), tuple(inertia), sp.Matrix(g))
    return tree, values


@dataclasses.dataclass(frozen=True)
class State:
    """Symbolic arguments of :func:`aba`: x (13x1), q, qd, tau (n_joints x 1), f_ext
    (n_bodies x 6); ``symbols`` lists them all in that order (for lambdify)."""

    x: sp.Matrix
    q: sp.Matrix
    qd: sp.Matrix
    tau: sp.Matrix
    f_ext: sp.Matrix

    @property
    def symbols(self):
        return [*self.x, *self.q, *self.qd, *self.tau, *self.f_ext]


def state_symbols(n_bodies: int) -> State:
    """Symbols for every argument of :func:`aba` of an n_bodies tree: ``p0..p3, px py pz,
    wx wy wz, vx vy vz`` (base state), ``q_j qd_j tau_j`` (j = 1 .. n_joints, the joint of body j)
    and ``n{x,y,z}_i f{x,y,z}_i`` (external force on body i)."""
    x = sp.Matrix([_sym(n) for n in "p0 p1 p2 p3 px py pz wx wy wz vx vy vz".split()])
    j = range(1, n_bodies)
    q, qd, tau = (sp.Matrix([_sym(f"{n}_{k}") for k in j]) for n in ("q", "qd", "tau"))
    f = sp.Matrix([[_sym(f"{n}_{i}") for n in ("nx", "ny", "nz", "fx", "fy", "fz")] for i in range(n_bodies)])
    return State(x, q.reshape(len(j), 1), qd.reshape(len(j), 1), tau.reshape(len(j), 1), f)


def motion_subspace(joint_type: str):
    """Joint motion subspace S (6x1 unit axis) of a joint type of ``JOINT_TYPES``."""
    kind, axis = JOINT_TYPES[joint_type]
    S = sp.zeros(6, 1)
    S[axis + 3 * kind] = 1
    return S


def joint_transform(joint_type: str, qi):
    """X_J: rotation about the joint axis by qi (revolute) or translation along it (prismatic)."""
    kind, axis = JOINT_TYPES[joint_type]
    if kind == 0:
        return (rotx, roty, rotz)[axis](qi)
    return xlt(sp.eye(3)[:, axis] * qi)


class BudgetExceeded(RuntimeError):
    """A symbolic computation ran past its time budget (raised between steps)."""


def aba_steps(tree: SymbolicTree, x, q, qd, tau, f_ext=None, simplify=None, program=None,
              budget=None, progress=None):
    """The symbolic floating-base ABA with every intermediate quantity (Featherstone table 7.1,
    as the compiled ``ssmm_core.kernels.aba_blocks``): a dict with lists per body ``Xup v c IA pA U d u
    a`` and the results ``a_base`` (6x1, F1, gravity included) and ``qdd`` (n_joints x 1).

    simplify: a function applied to every entry the recursion produces (e.g. ``sp.cancel``);
    default none: the explicit expressions then grow exponentially with the tree's depth.
    program: a :class:`Program` that names every non-trivial entry by a new symbol instead, so
    the results stay small and ``program`` holds the straight-line code that computes them (the
    way to go for large trees and for code generation). budget (s): raise :class:`BudgetExceeded` between steps when exceeded.
    progress: called with a short text after each step.
    """
    nb, nj = tree.n_bodies, tree.n_joints
    x, q, qd, tau = _vec(x, 13), _vec(q, nj), _vec(qd, nj), _vec(tau, nj)
    f_ext = sp.zeros(nb, 6) if f_ext is None else sp.Matrix(f_ext)
    if f_ext.shape != (nb, 6):
        raise ValueError(f"f_ext must have shape ({nb}, 6), got {f_ext.shape}")

    def simp(M):
        M = M.applyfunc(simplify) if simplify else M
        return program.name(M) if program is not None else M

    start = time.perf_counter()

    def step(text):
        if progress:
            progress(f"{time.perf_counter() - start:7.2f} s  {text}")
        if budget is not None and time.perf_counter() - start > budget:
            raise BudgetExceeded(f"time budget of {budget} s exceeded after: {text}")

    E0 = rq(x[0:4, 0])
    Xup, S = [plux(E0, x[4:7, 0])], [None]
    v, c = [x[7:13, 0]], [sp.zeros(6, 1)]
    for i in range(1, nb):
        p, jt = tree.parent[i], tree.joint_type[i]
        S.append(motion_subspace(jt))
        Xup.append(joint_transform(jt, q[i - 1]) * tree.Xtree[i])
        v.append(simp(Xup[i] * v[p] + S[i] * qd[i - 1]))
        c.append(simp(crm(v[i]) * S[i] * qd[i - 1]))
        step(f"velocity of body {i}")
    IA = [tree.inertia[i] for i in range(nb)]
    pA = [simp(crf(v[i]) * IA[i] * v[i] - f_ext[i, :].T) for i in range(nb)]
    step("velocity-product forces")
    U, d, u = [None] * nb, [None] * nb, [None] * nb
    for i in range(nb - 1, 0, -1):
        p = tree.parent[i]
        U[i] = IA[i] * S[i]
        d[i] = (S[i].T * U[i])[0]
        u[i] = tau[i - 1] - (S[i].T * pA[i])[0]
        Ia = simp(IA[i] - U[i] * U[i].T / d[i])
        pa = simp(pA[i] + Ia * c[i] + U[i] * u[i] / d[i])
        IA[p] = simp(IA[p] + Xup[i].T * Ia * Xup[i])
        pA[p] = simp(pA[p] + Xup[i].T * pa)
        step(f"articulated inertia of body {i} passed to body {p}")
    a = [_solve_spd(IA[0], -pA[0], simp)] + [None] * (nb - 1)
    step("base acceleration (6x6 solve)")
    qdd = sp.zeros(nj, 1)
    for i in range(1, nb):
        a[i] = Xup[i] * a[tree.parent[i]] + c[i]
        qdd[i - 1] = simp(sp.Matrix([(u[i] - (U[i].T * a[i])[0]) / d[i]]))[0]
        a[i] = a[i] + S[i] * qdd[i - 1]
        step(f"acceleration of joint {i}")
    a_base = a[0] + sp.Matrix([0, 0, 0, *(E0 * tree.gravity)])
    return dict(Xup=Xup, S=S, v=v, c=c, IA=IA, pA=pA, U=U, d=d, u=u, a=a,
                a_base=simp(a_base), qdd=qdd)


def _solve_spd(A, b, simp):
    """A^-1 b for symmetric positive-definite A: Gaussian elimination without pivoting (the
    pivots of an SPD matrix are positive), ``simp`` applied after each step, zeros skipped."""
    A, b, n = sp.Matrix(A), sp.Matrix(b), A.shape[0]
    for k in range(n):
        for i in range(k + 1, n):
            if A[i, k] != 0:
                factor = A[i, k] / A[k, k]
                A[i, k:] = A[i, k:] - factor * A[k, k:]
                b[i] = b[i] - factor * b[k]
        A[k + 1:, k + 1:] = simp(A[k + 1:, k + 1:])
        b[k + 1:, 0] = simp(b[k + 1:, 0])
    x = sp.zeros(n, 1)
    for k in range(n - 1, -1, -1):
        x[k] = simp(sp.Matrix([(b[k] - (A[k, k + 1:] * x[k + 1:, 0])[0]) / A[k, k]]))[0]
    return x


class Program:
    """A straight-line program: assignments ``symbol = expression`` in order, built by
    :func:`aba_steps` (``program=``); compiled to Python or numba by :meth:`compile`."""

    def __init__(self, prefix="t"):
        self.prefix = prefix
        self.assignments = []

    def name(self, M):
        """M with every entry that is not a number, a symbol or a number times a symbol
        replaced by a new symbol (recorded as an assignment)."""
        return sp.Matrix(M).applyfunc(self._name_entry)

    def _name_entry(self, e):
        if e.is_Atom or (e.is_Mul and len(e.args) == 2 and e.args[0].is_Number and e.args[1].is_Atom):
            return e
        s = sp.Symbol(f"{self.prefix}{len(self.assignments)}", real=True)
        self.assignments.append((s, e))
        return s

    def explicit(self, exprs):
        """The expressions with every program symbol replaced by its definition (this is
        the explicit closed form: large for anything but small trees)."""
        subs = {}
        for s, e in self.assignments:
            subs[s] = e.xreplace(subs)
        return sp.Matrix(exprs).xreplace(subs)



def aba(tree: SymbolicTree, x, q, qd, tau, f_ext=None, simplify=None, program=None, budget=None,
        progress=None):
    """Symbolic floating-base ABA: ``(a_base, qdd)`` as SymPy matrices (see :func:`aba_steps`)."""
    out = aba_steps(tree, x, q, qd, tau, f_ext, simplify, program, budget, progress)
    return out["a_base"], out["qdd"]


# ---------------------------------------------------------------------------- evaluation


def count_ops(exprs) -> int:
    """Size of expressions: SymPy's operation count of all entries (shared parts counted
    each time they appear)."""
    return int(sum(sp.count_ops(e) for e in sp.Matrix(exprs)))


def generate_source(inputs, outputs, assignments=(), name="generated", cse=True):
    """Python source of ``def name(a, out)`` that reads the values of ``inputs`` (symbols) from
    the sequence ``a`` and writes the ``outputs`` (expressions) into ``out``, after the
    straight-line ``assignments`` (symbol, expression) and, with ``cse``, SymPy's
    common-subexpression elimination. Plain ``math`` calls: runs as is or under numba."""
    from sympy.printing.pycode import PythonCodePrinter

    outputs = [_float_constants(e) for e in sp.Matrix(outputs)]
    assignments = [(s, _float_constants(e)) for s, e in assignments]
    if cse:
        extra, outputs = sp.cse(outputs, symbols=sp.numbered_symbols("_c", real=True), order="none")
        assignments = [*assignments, *extra]
    used = set().union(*(e.free_symbols for _, e in assignments), *(e.free_symbols for e in outputs))
    printer = PythonCodePrinter({"fully_qualified_modules": True})
    lines = [f"def {name}(a, out):"]
    rename = {}
    for k, s in enumerate(inputs):
        if s in used:
            rename[s] = sp.Symbol(f"_a{k}", real=True)
            lines.append(f"    _a{k} = a[{k}]")
    for s, e in assignments:
        lines.append(f"    {printer.doprint(s)} = {printer.doprint(e.xreplace(rename))}")
    for k, e in enumerate(outputs):
        lines.append(f"    out[{k}] = {printer.doprint(sp.sympify(e).xreplace(rename))}")
    return "\n".join(lines) + "\n"


def _float_constants(expr):
    """Fractions and big integers as floats (numba has no big integers; exact rationals are
    no use in float code)."""
    big = {a: sp.Float(a, 17) for a in expr.atoms(sp.Rational) if a.q != 1 or abs(a.p) > 2**31}
    return expr.xreplace(big) if big else expr


def compile_function(inputs, outputs, assignments=(), cse=True, numba=False):
    """The function of :func:`generate_source`, compiled (``numba=True``: ``numba.njit``)."""
    import math

    namespace = {"math": math}
    exec(generate_source(inputs, outputs, assignments, cse=cse), namespace)
    fn = namespace["generated"]
    if numba:
        from numba import njit

        fn = njit(error_model="numpy")(fn)
    return fn


def lambdify_aba(a_base, qdd, state: State, values=None, program=None, params=(), cse=True,
                 numba=False):
    """A numeric function ``f(x, q, qd, tau, f_ext=None, params=()) -> (a_base, qdd)``
    (arrays; gravity included as in the symbolic results) of symbolic ABA results.

    values: symbols -> numbers substituted first (e.g. the ``values`` of :func:`from_model`);
    program: the :class:`Program` the results refer to, if any; params: symbols left as
    trailing inputs, given in that order; cse: common-subexpression elimination; numba:
    compile with numba (else plain Python ``math``).
    """
    nb, nj = state.f_ext.shape[0], len(state.q)
    repl = {k: sp.Float(v) for k, v in (values or {}).items()}
    outputs = sp.Matrix([*a_base, *qdd]).xreplace(repl)
    steps = [(s, e.xreplace(repl)) for s, e in (program.assignments if program else ())]
    fn = compile_function(state.symbols + list(params), outputs, steps, cse=cse, numba=numba)

    def f(x, q, qd, tau, f_ext=None, params=()):
        f_ext = np.zeros((nb, 6)) if f_ext is None else np.asarray(f_ext, float)
        a = np.concatenate([np.asarray(x, float), np.ravel(q), np.ravel(qd), np.ravel(tau),
                            f_ext.ravel(), np.asarray(params, float)])
        out = np.empty(6 + nj)
        fn(a if numba else a.tolist(), out)
        return out[:6], out[6:]

    f.kernel = fn
    return f


# ------------------------------------------------------ the thesis's derivations (§2.5, ch. 5)


def trig_cancel(expr, angles=()):
    """Rational simplification of an expression polynomial in sin and cos of ``angles``:
    sin/cos become symbols, numerator and denominator are reduced modulo sin^2 + cos^2 = 1 and
    the fraction is cancelled and factored. Much faster than ``sp.simplify`` on ABA output."""
    expr = sp.sympify(expr)
    subs, back, rules, gens = {}, {}, [], []
    for q in angles:
        s, c = sp.Dummy(f"s_{q}", real=True), sp.Dummy(f"c_{q}", real=True)
        subs.update({sp.sin(q): s, sp.cos(q): c})
        back.update({s: sp.sin(q), c: sp.cos(q)})
        rules.append(s**2 + c**2 - 1)
        gens += [s, c]
    num, den = sp.fraction(sp.cancel(expr.xreplace(subs)))
    if rules:
        num, den = (sp.reduced(sp.expand(p), rules, *gens)[1] if p.has(*gens) else p for p in (num, den))
    return sp.factor(sp.cancel(num / den)).xreplace(back)


def _symbols(names, **assumptions):
    return [sp.Symbol(n, real=True, **assumptions) for n in names.split()]


def thesis_symbols():
    """The symbols of the thesis's §2.5 (SymPy names in brackets): base velocity ω1x ω1y ω1z
    v1x v1y v1z [omega_1x ... v_1z] (rad/s, m/s, F1); base mass and inertia m1, I_xx1 ... I_zz1
    (kg, kg m^2); arm mass, length and inertia m6, l6, I_xx6 I_yy6 I_zz6; joint q6, q̇6, τ6
    [q_6, qd_6, tau_6]; external forces f1ext, f6ext (6x1: n_1extx ... f_1extz, n_6extx ...)
    in F1 and F6 coordinates (N m, N)."""
    ns = {}
    for n in "omega_1x omega_1y omega_1z v_1x v_1y v_1z q_6 qd_6 tau_6 I_xy1 I_xz1 I_yz1".split():
        ns[n] = sp.Symbol(n, real=True)
    for n in "m_1 I_xx1 I_yy1 I_zz1 m_6 l_6 I_xx6 I_yy6 I_zz6".split():
        ns[n] = sp.Symbol(n, positive=True)
    for b in "16":
        ns[f"f_{b}ext"] = sp.Matrix(_symbols(" ".join(f"{k}_{b}ext{a}" for k in "nf" for a in "xyz")))
    ns["v_1"] = sp.Matrix([ns[n] for n in "omega_1x omega_1y omega_1z v_1x v_1y v_1z".split()])
    return ns


def _base_state(v1):
    """Base state x with F1 = F0 (identity quaternion) and body velocity v1: the thesis
    declares v1 directly (eq. 2.29) and keeps gravity inside f_ext (eq. 2.32)."""
    return sp.Matrix([1, 0, 0, 0, 0, 0, 0, *v1])


def base_inertia(sym, general=True):
    """Spatial inertia of the base about its centre of mass, eq. 2.30 (general=False: eq. 2.41)."""
    I = sp.Matrix([[sym["I_xx1"], sym["I_xy1"], sym["I_xz1"]],
                   [sym["I_xy1"], sym["I_yy1"], sym["I_yz1"]],
                   [sym["I_xz1"], sym["I_yz1"], sym["I_zz1"]]])
    if not general:
        I = sp.diag(*I.diagonal())
    return mcI(sym["m_1"], [0, 0, 0], I)


def floating_base(general=True):
    """The floating base of §2.5.1, derived: dict of SymPy matrices

    f1c (eq. 2.31), Delta_I (2.35), a1c (2.34), a1ext (2.36), f1 (2.33/2.37), a1 (the
    symbolic ABA's base acceleration for a lone body with external force f1ext; eq. 2.38 when
    ``general=False``) and a1_aircraft: the body-axis rigid-body equations of an aircraft
    (Cook 2007: I ω̇ + ω × I ω = [L M N], m (U̇ + q W - r V) = X, ...), solved for the
    accelerations, in the thesis's symbols [p q r U V W] = v1.
    """
    sym = thesis_symbols()
    v1, f1ext, I1 = sym["v_1"], sym["f_1ext"], base_inertia(sym, general)
    Irot, m1 = I1[:3, :3], sym["m_1"]
    f1c = crf(v1) * I1 * v1
    a1c = -sp.diag(Irot.inv(), sp.eye(3) / m1) * f1c
    a1ext = sp.diag(Irot.inv(), sp.eye(3) / m1) * f1ext
    tree = SymbolicTree((-1,), ("floating",), (sp.eye(6),), (I1,), [0, 0, 0])
    a1, _ = aba(tree, _base_state(v1), [], [], [], f1ext.T)
    w, v = v1[:3, 0], v1[3:, 0]
    aircraft = sp.Matrix([Irot.LUsolve(f1ext[:3, 0] - w.cross(Irot * w)),
                          f1ext[3:, 0] / m1 - w.cross(v)])
    return dict(f1c=f1c, Delta_I=Irot.det(), a1c=a1c, a1ext=a1ext, f1=f1c - f1ext,
                a1=a1.applyfunc(sp.cancel), a1_aircraft=aircraft)


def thesis_eq_2_38():
    """Eq. 2.38 as printed: base acceleration with a diagonal inertia (no misprint found)."""
    s = thesis_symbols()
    wx, wy, wz, vx, vy, vz = s["v_1"]
    Ixx, Iyy, Izz, m1, f = s["I_xx1"], s["I_yy1"], s["I_zz1"], s["m_1"], s["f_1ext"]
    return sp.Matrix([
        (wz * Iyy * wy - wy * Izz * wz) / Ixx + f[0] / Ixx,
        (wx * Izz * wz - wz * Ixx * wx) / Iyy + f[1] / Iyy,
        (wy * Ixx * wx - wx * Iyy * wy) / Izz + f[2] / Izz,
        wz * vy - wy * vz + f[3] / m1,
        wx * vz - wz * vx + f[4] / m1,
        wy * vx - wx * vy + f[5] / m1,
    ])


def arm_inertia(sym, thesis=True):
    """Spatial inertia of the 1-DOF arm, eq. 2.42: mass m6, centre of mass at l6/2 along the
    link's x axis, rotational inertia only about the joint axis y (thesis=False: diagonal
    I_xx6, I_yy6, I_zz6, e.g. a cylinder)."""
    Ixx, Izz = (0, 0) if thesis else (sym["I_xx6"], sym["I_zz6"])
    return mcI(sym["m_6"], [sym["l_6"] / 2, 0, 0], sp.diag(Ixx, sym["I_yy6"], Izz))


def arm_1dof_tree(sym, thesis=True, values=None):
    """Base + 1-DOF arm of §2.5.2: diagonal base inertia (2.41), arm inertia (2.42), revolute
    joint about y located at the base origin (X_T = 1, so ⁶X₁ = roty(q6), eq. 2.44), no gravity
    (it is part of the external forces, eq. 2.32). values: symbols -> numbers substituted
    (as exact rationals)."""
    inertia = [base_inertia(sym, general=False), arm_inertia(sym, thesis)]
    if values:
        exact = {k: sp.nsimplify(v, rational=True) for k, v in values.items()}
        inertia = [I.xreplace(exact) for I in inertia]
    return SymbolicTree((-1, 0), ("floating", "Ry"), (sp.eye(6), sp.eye(6)), tuple(inertia), [0, 0, 0])


def arm_1dof_state(sym):
    """The :class:`State` of the thesis's base + 1-DOF arm symbols (quaternion and position
    fixed: F1 = F0 at the instant considered)."""
    return State(_base_state(sym["v_1"]), sp.Matrix([sym["q_6"]]), sp.Matrix([sym["qd_6"]]),
                 sp.Matrix([sym["tau_6"]]), sp.Matrix([sym["f_1ext"].T, sym["f_6ext"].T]))


def arm_1dof(thesis=True, simplify=True, base_acceleration=True, values=None, progress=None,
             budget=None):
    """The base + 1-DOF arm of §2.5.2, derived with the symbolic ABA: dict of

    I6 (eq. 2.42), X61 (2.44), v6 (2.45), f1c (2.46), f6c (2.47), c6 (2.53), I16 (the arm's
    articulated inertia seen by the base, in F1: ¹X₆* I^a_6 ⁶X₁, cf. 2.50-2.51), a1 (base
    acceleration, F1), qdd6 and its parts qdd6c (no external force), qdd6ext (the part linear in
    f6ext), qdd6_1ext (linear in f1ext), with ``qdd6 = qdd6c + qdd6ext + qdd6_1ext``.
    thesis=False: arm inertia with I_xx6, I_zz6 too. simplify: :func:`trig_cancel` the results
    (else only cancelled). base_acceleration=False: leave out a1 and I16 (saves most of the time).
    values: parameter symbols -> numbers put into the tree first (exact rationals), e.g. the
    ``values`` of :func:`arm_1dof_model`: the closed form for one machine, much faster.
    progress, budget (s): as for :func:`aba_steps`.
    """
    sym = thesis_symbols()
    tree, st = arm_1dof_tree(sym, thesis, values), arm_1dof_state(sym)
    q6 = sym["q_6"]
    simp = (lambda e: trig_cancel(e, [q6])) if simplify else sp.cancel
    start = time.perf_counter()
    steps = aba_steps(tree, st.x, st.q, st.qd, st.tau, st.f_ext, simplify=sp.cancel,
                      progress=progress, budget=budget)
    X61 = steps["Xup"][1]
    I6, d, U = tree.inertia[1], steps["d"][1], steps["U"][1]
    Ia = I6 - U * U.T / d
    out = dict(I6=I6, X61=X61, v6=steps["v"][1], c6=steps["c"][1])
    out["f1c"] = crf(st.x[7:13, 0]) * tree.inertia[0] * st.x[7:13, 0]
    out["f6c"] = crf(out["v6"]) * I6 * out["v6"]
    if base_acceleration:
        out["I16"] = (X61.T * Ia * X61).applyfunc(simp)
        out["a1"] = steps["a_base"].applyfunc(simp)
        if progress:
            progress(f"{time.perf_counter() - start:7.2f} s  base acceleration simplified")
    qdd6 = steps["qdd"][0]
    zero_f1 = {s: 0 for s in sym["f_1ext"]}
    zero_f6 = {s: 0 for s in sym["f_6ext"]}
    out["qdd6c"] = simp(qdd6.xreplace({**zero_f1, **zero_f6}))
    out["qdd6ext"] = simp(qdd6.xreplace(zero_f1) - qdd6.xreplace({**zero_f1, **zero_f6}))
    out["qdd6_1ext"] = simp(qdd6.xreplace(zero_f6) - qdd6.xreplace({**zero_f1, **zero_f6}))
    out["qdd6"] = simp(qdd6)
    if progress:
        progress(f"{time.perf_counter() - start:7.2f} s  joint acceleration simplified")
    return out


def thesis_v6(sym, printed=False):
    """Eq. 2.45, the arm's spatial velocity. printed=True: as printed (q1 for q6, ω1x + q̇6 in
    row 2 and row 4 repeated in row 6); else corrected (= ⁶X₁ v1 + S q̇6)."""
    wx, wy, wz, vx, vy, vz = sym["v_1"]
    qd = sym["qd_6"]
    if printed:
        q1 = sp.Symbol("q_1", real=True)
        c, s = sp.cos(q1), sp.sin(q1)
        return sp.Matrix([c * wx - s * wz, wx + qd, s * wx + c * wz, c * vx - s * vz, vy, c * vx - s * vz])
    c, s = sp.cos(sym["q_6"]), sp.sin(sym["q_6"])
    return sp.Matrix([c * wx - s * wz, wy + qd, s * wx + c * wz, c * vx - s * vz, vy, s * vx + c * vz])


def thesis_qdd6(sym, printed=False):
    """The three parts of q̈6 printed after eq. 2.54: (qdd6c, qdd6ext, qdd6_1ext).

    printed=True: as printed (q1 for q6, l1 for l6 in qdd6c's denominator). Else corrected:
    only qdd6c changes: q1 -> q6, l1 -> l6, six numerator coefficients (8 I_yy6 τ6 m1 -> 4,
    2 m1 τ6 m6 l6² -> 1, -8 I_yy6 ωx I_zz1 ωz m6 -> -4, 16 I_yy6 m6 τ6 -> 4,
    8 I_yy6 ωz I_xx1 ωx m6 -> 4, 8 τ6 I_yy1 m6 -> 4) and the denominator term 8 I_yy6 m6 -> 4.
    """
    wx, wy, wz = sym["v_1"][:3]
    m1, m6, Ixx1, Iyy1, Izz1, Iyy6 = (sym[n] for n in "m_1 m_6 I_xx1 I_yy1 I_zz1 I_yy6".split())
    tau, l6, n1, n6 = sym["tau_6"], sym["l_6"], sym["f_1ext"], sym["f_6ext"]
    if printed:
        q, l1, k = sp.Symbol("q_1", real=True), sp.Symbol("l_1", positive=True), (8, 2, 8, 16, 8, 8, 8)
    else:
        q, l1, k = sym["q_6"], l6, (4, 1, 4, 4, 4, 4, 4)
    c, s = sp.cos(q), sp.sin(q)
    qdd6c = (4 * Iyy6 * m1 * wz * Ixx1 * wx - 4 * Iyy6 * m1 * wx * Izz1 * wz - m1 * wx * Izz1 * wz * m6 * l6**2
             - m1 * m6 * l6**2 * Iyy1 * wz * wx + 2 * m1 * m6 * l6**2 * Iyy1 * c**2 * wx * wz
             - m1 * m6 * l6**2 * Iyy1 * s * wz**2 * c + m1 * wz * Ixx1 * wx * m6 * l6**2
             + m1 * m6 * l6**2 * Iyy1 * c * wx**2 * s + 4 * m1 * tau * Iyy1 + k[0] * Iyy6 * tau * m1
             + k[1] * m1 * tau * m6 * l6**2 - k[2] * Iyy6 * wx * Izz1 * wz * m6 + k[3] * Iyy6 * m6 * tau
             + k[4] * Iyy6 * wz * Ixx1 * wx * m6 + k[5] * tau * Iyy1 * m6) / (
        (4 * m1 * Iyy6 + m1 * m6 * l1**2 + k[6] * Iyy6 * m6) * Iyy1)
    den = 4 * Iyy6 * m1 + m6 * l6**2 * m1 + 4 * m6 * Iyy6
    qdd6ext = (4 * n6[1] * m1 + 4 * n6[1] * m6 + 2 * m6 * l6 * n6[5]) / den
    c6, s6 = sp.cos(sym["q_6"]), sp.sin(sym["q_6"])
    qdd6_1ext = (-4 * m1 * Iyy6 * n1[1] - 4 * Iyy6 * n1[1] * m6 - n1[1] * m6 * l6**2 * m1
                 + 2 * m6 * l6 * Iyy1 * c6 * n1[5] + 2 * m6 * l6 * Iyy1 * s6 * n1[3]) / (den * Iyy1)
    return qdd6c, qdd6ext, qdd6_1ext


#: parameter symbols of the closed-form 1-DOF model, in the order :func:`closed_form_1dof` takes them
ARM_1DOF_PARAMETERS = "m_1 I_xx1 I_yy1 I_zz1 m_6 l_6 I_xx6 I_yy6 I_zz6".split()


def closed_form_1dof(progress=None):
    """``(a_base, qdd, state, params)``: the simplified closed-form base + 1-DOF arm model
    (:func:`arm_1dof` with a diagonal arm inertia, so that it is a valid numeric model too),
    its :class:`State` and parameter symbols (:data:`ARM_1DOF_PARAMETERS`)."""
    sym = thesis_symbols()
    out = arm_1dof(thesis=False, progress=progress)
    return out["a1"], sp.Matrix([out["qdd6"]]), arm_1dof_state(sym), [sym[n] for n in ARM_1DOF_PARAMETERS]


def arm_1dof_model(model=None):
    """``(numeric_model, values)``: the base + 1-DOF arm of :func:`arm_1dof_tree` (thesis=False)
    with a machine's base and first arm link (default the Cat 262C): its wheels left out and
    the arm joint moved to the base origin (eq. 2.44), gravity zero (eq. 2.32); ``values`` maps
    the thesis's parameter symbols to that machine's numbers."""
    from ..engine.model import cat262c

    model = cat262c() if model is None else model
    if not model.arm_bodies:
        raise ValueError(f"{model.name} has no arm")
    I0, I6 = np.asarray(model.inertia[0]), np.asarray(model.inertia[model.arm_bodies[0]])
    m6 = I6[3, 3]
    c6 = np.array([I6[2, 4], I6[0, 5], I6[1, 3]]) / m6
    C = numeric.skew(c6)
    Icom6 = I6[:3, :3] - m6 * C @ C.T
    offdiag = np.abs(I0 - np.diag(np.diag(I0))).max() + np.abs(Icom6 - np.diag(np.diag(Icom6))).max()
    if offdiag > 1e-9 * m6 or abs(c6[1]) + abs(c6[2]) > 1e-12:
        raise ValueError("the closed form needs a diagonal base inertia about the base origin and "
                         "an arm with diagonal inertia and its centre of mass on its x axis")
    numbers = [I0[3, 3], I0[0, 0], I0[1, 1], I0[2, 2], m6, 2 * c6[0], *np.diag(Icom6)]
    sym = thesis_symbols()
    values = {sym[n]: float(v) for n, v in zip(ARM_1DOF_PARAMETERS, numbers)}
    two = sub_model(model, [0, model.arm_bodies[0]], Xtree=np.array([np.eye(6), np.eye(6)]),
                    gravity=np.zeros(3), arm_bodies=(1,))
    return two, values


def sub_model(model: Model, bodies, **changes) -> Model:
    """The numeric tree of some of a model's bodies (base first, each body's parent included
    before it), without contact points or joint friction; ``changes`` as for ``Model.replace``."""
    idx = list(bodies)
    if not idx or idx[0] != 0 or any(model.parent[i] not in idx[:k] for k, i in enumerate(idx) if k):
        raise ValueError(f"bodies {idx}: the base first, then bodies whose parents come before them")
    parent = [-1] + [idx.index(model.parent[i]) for i in idx[1:]]
    fields = dict(
        body_names=tuple(model.body_names[i] for i in idx), parent=np.array(parent),
        joint_type=tuple(model.joint_type[i] for i in idx), Xtree=model.Xtree[idx],
        inertia=model.inertia[idx], joint_friction=np.zeros(len(idx) - 1),
        contact_body=np.zeros(0, np.int64), contact_points=np.zeros((0, 3)), contact_sets={},
        wheel_bodies=(), arm_bodies=(), x0=None, q0=None)
    return model.replace(**{**fields, **changes})
