"""ssmm_core.tools.symbolic: SymPy spatial algebra and ABA against the numeric code and Pinocchio, the
thesis's printed equations against their derivation, generated code against the numeric ABA."""
import numpy as np
import pytest

sp = pytest.importorskip("sympy")

from model_helpers import random_state  # noqa: E402
from ssmm_core import Data, aba  # noqa: E402
from ssmm_core.engine import model as M  # noqa: E402
from ssmm_core.engine import spatial as nsp  # noqa: E402
from ssmm_core.tools import symbolic as S  # noqa: E402


def _syms(name, n):
    return sp.Matrix(sp.symbols(f"{name}0:{n}", real=True))


def _evaluate(expr, subs):
    return np.array(sp.Matrix(expr).xreplace({k: sp.Float(v, 30) for k, v in subs.items()}).evalf(), dtype=float)


def _unit(rng, n=4):
    p = rng.normal(size=n)
    return p / np.linalg.norm(p)


# ------------------------------------------------------------------------ spatial algebra

def test_same_public_functions_as_numeric_module():
    """Change-detector: every public function of ssmm_core.engine.spatial has a symbolic twin."""
    names = [n for n in dir(nsp) if not n.startswith("_") and callable(getattr(nsp, n)) and n != "annotations"]
    assert [n for n in names if not hasattr(S, n)] == []


def _cases(rng):
    """(function name, symbolic args, numeric args, substitutions) for every function."""
    v6, v3, r3, th = _syms("v", 6), _syms("a", 3), _syms("r", 3), sp.Symbol("theta", real=True)
    p4, m = _syms("p", 4), sp.Symbol("m", positive=True)
    Ic = sp.Matrix(3, 3, lambda i, j: sp.Symbol(f"I{min(i, j)}{max(i, j)}", real=True))
    nv6, nv3, nr3, nth = rng.normal(size=6), rng.normal(size=3), rng.normal(size=3), rng.uniform(-3, 3)
    npq, nm = _unit(rng), rng.uniform(1, 5)
    A = rng.normal(size=(3, 3))
    nIc = A @ A.T
    Xs, Xn = S.plux(S.rq(p4), r3), nsp.plux(nsp.rq(npq), nr3)
    base = {**dict(zip(v6, nv6)), **dict(zip(v3, nv3)), **dict(zip(r3, nr3)), th: nth,
            **dict(zip(p4, npq)), m: nm, **{Ic[i, j]: nIc[i, j] for i in range(3) for j in range(3)}}
    return [
        ("skew", (v3,), (nv3,)), ("crm", (v6,), (nv6,)), ("crf", (v6,), (nv6,)),
        ("rotx", (th,), (nth,)), ("roty", (th,), (nth,)), ("rotz", (th,), (nth,)),
        ("xlt", (r3,), (nr3,)), ("plux", (S.rq(p4), r3), (nsp.rq(npq), nr3)),
        ("plux_parts", (Xs,), (Xn,)), ("inv_motion", (Xs,), (Xn,)),
        ("force_transform", (Xs,), (Xn,)), ("inv_force", (Xs,), (Xn,)),
        ("mcI", (m, v3, Ic), (nm, nv3, nIc)), ("rq", (p4,), (npq,)),
        ("quat_from_axis_angle", (v3, th), (nv3, nth)),
        ("quat_rate", (p4 * 1.01, v3), (npq * 1.01, nv3)), ("rpy_from_E", (S.rq(p4),), (nsp.rq(npq),)),
    ], base


def test_spatial_functions_match_numeric_at_random_numbers():
    """Independent reference: each symbolic function, evaluated at random numbers, equals its
    numeric twin in ssmm_core.engine.spatial (same argument order and convention) to 1e-12."""
    rng = np.random.default_rng(21)
    for _ in range(3):
        cases, subs = _cases(rng)
        for name, sym_args, num_args in cases:
            got = getattr(S, name)(*sym_args)
            want = getattr(nsp, name)(*num_args)
            if name == "plux_parts":
                got, want = sp.Matrix([*got[0], *got[1]]), np.concatenate([np.ravel(want[0]), want[1]])
            got = _evaluate(got, subs).reshape(np.shape(want))
            assert np.abs(got - want).max() < 1e-12 * max(1.0, np.abs(want).max()), name


def test_bad_input_is_rejected():
    """Change-detector: user mistakes give a ValueError that says what is wrong."""
    with pytest.raises(ValueError, match="6 entries"):
        S.crm([1, 2, 3])
    with pytest.raises(ValueError, match="cannot make"):
        S.from_model(M.cat262c(), symbolic=("colour",))
    with pytest.raises(ValueError, match="the base first"):
        S.sub_model(M.cat262c(), [5])
    with pytest.raises(ValueError, match="parents must come before"):
        S.SymbolicTree((-1, 1), ("floating", "Ry"), (sp.eye(6),) * 2, (sp.eye(6),) * 2, [0, 0, 0])


# ------------------------------------------------------------------------ symbolic ABA

def _random_parameters(model, rng):
    """The model with random masses, centres of mass, inertias, joint positions and gravity."""
    inertia, Xtree = [], []
    for i in range(model.n_bodies):
        A = rng.normal(size=(3, 3))
        inertia.append(nsp.mcI(rng.uniform(10, 2000), rng.normal(size=3), A @ A.T + np.eye(3)))
        E, _ = nsp.plux_parts(model.Xtree[i])
        Xtree.append(nsp.plux(E, rng.normal(size=3) if i else np.zeros(3)))
    return model.replace(inertia=np.array(inertia), Xtree=np.array(Xtree), gravity=rng.normal(size=3) * 5)


def _pinocchio_aba(model, x, q, qd, tau, fext):
    pin = pytest.importorskip("pinocchio")
    from ssmm_core.tools import interop

    pm = interop.to_pinocchio(model)
    q_pin, v_pin = interop.pinocchio_state(x, q, qd)
    ddq = pin.aba(pm, pm.createData(), q_pin, v_pin, np.concatenate([np.zeros(6), tau]),
                  interop.pinocchio_forces(fext))
    return interop.from_pinocchio_acceleration(ddq)


def _check_against_numeric(models, f, values_of, rng, n_states=4):
    for model in models:
        params = values_of(model)
        for _ in range(n_states):
            x, q, qd = random_state(model, rng)
            tau = 500 * rng.normal(size=model.n_joints)
            fext = 1e3 * rng.normal(size=(model.n_bodies, 6))
            got = np.concatenate(f(x, q, qd, tau, fext, params))
            for ref in (aba(model, Data(model), x, q, qd, tau, fext), _pinocchio_aba(model, x, q, qd, tau, fext)):
                want = np.concatenate(ref)
                assert np.abs(got - want).max() < 1e-10 * max(1.0, np.abs(want).max())


@pytest.mark.parametrize("bodies", [[0], pytest.param([0, 5], marks=pytest.mark.slow)], ids=["base", "base+arm"])
def test_symbolic_aba_with_symbolic_parameters_matches_numeric_and_pinocchio(cat, bodies):
    """Independent references: the ABA built with every parameter (masses, centres of mass,
    inertias, joint positions, gravity) and the whole state symbolic, evaluated at random
    parameters and states, equals the numeric ABA and Pinocchio to 1e-10."""
    rng = np.random.default_rng(22)
    model = S.sub_model(cat, bodies)
    tree, values = S.from_model(model, S.SYMBOLIC_DATA)
    st, program = S.state_symbols(model.n_bodies), S.Program()
    a, qdd = S.aba(tree, st.x, st.q, st.qd, st.tau, st.f_ext, program=program)
    names = list(values)
    f = S.lambdify_aba(a, qdd, st, program=program, params=names)
    models = [_random_parameters(model, rng) for _ in range(3)]
    _check_against_numeric(models, f, lambda m: [S.from_model(m, S.SYMBOLIC_DATA)[1][s] for s in names], rng)


@pytest.mark.slow
def test_explicit_base_equations_match_numeric(cat):
    """Independent reference: the explicit (not program-form) base equations, all symbolic,
    and the program form expanded back to explicit expressions, equal the numeric ABA."""
    rng = np.random.default_rng(23)
    model = S.sub_model(cat, [0])
    tree, values = S.from_model(model, S.SYMBOLIC_DATA)
    st = S.state_symbols(1)
    a, qdd = S.aba(tree, st.x, st.q, st.qd, st.tau, st.f_ext)
    program = S.Program()
    a_p, _ = S.aba(tree, st.x, st.q, st.qd, st.tau, st.f_ext, program=program)
    for a_explicit in (a, program.explicit(a_p)):
        f = S.lambdify_aba(a_explicit, qdd, st, values)
        _check_against_numeric([model], lambda *args: f(*args[:5]), lambda m: (), rng)


def test_symbolic_aba_of_full_cat262c_matches_numeric_and_pinocchio(cat):
    """Independent references: the full tree (base, 4 wheels, arm) with the Cat 262C's numbers
    and a symbolic state, compiled from its program form, equals the numeric ABA and Pinocchio."""
    tree, values = S.from_model(cat)
    assert values == {}
    st, program = S.state_symbols(cat.n_bodies), S.Program()
    a, qdd = S.aba(tree, st.x, st.q, st.qd, st.tau, st.f_ext, program=program)
    f = S.lambdify_aba(a, qdd, st, program=program)
    model = S.sub_model(cat, range(cat.n_bodies))
    _check_against_numeric([model], lambda *args: f(*args[:5]), lambda m: (), np.random.default_rng(24))


def test_budget_stops_between_steps(cat):
    """The time budget stops a derivation with BudgetExceeded (not a hang)."""
    tree, _ = S.from_model(cat)
    st = S.state_symbols(cat.n_bodies)
    with pytest.raises(S.BudgetExceeded, match="time budget"):
        S.aba(tree, st.x, st.q, st.qd, st.tau, budget=0.0)


# ------------------------------------------------------------------- the thesis's equations

def _zero(expr, angles=()):
    entries = expr if isinstance(expr, sp.MatrixBase) else [expr]
    return all(S.trig_cancel(e, angles) == 0 for e in entries)


@pytest.mark.slow
def test_floating_base_equations_2_31_to_2_38_and_aircraft():
    """Analytic: the derived floating-base terms equal eqs. 2.31, 2.34, 2.35 and 2.38 as
    printed, and the base acceleration equals the aircraft body-axis equations (Cook 2007)."""
    s = S.thesis_symbols()
    wx, wy, wz, vx, vy, vz = s["v_1"]
    Ixx, Ixy, Ixz, Iyy, Iyz, Izz = (s[n] for n in "I_xx1 I_xy1 I_xz1 I_yy1 I_yz1 I_zz1".split())
    m1 = s["m_1"]
    general = S.floating_base(general=True)
    eq_2_31 = sp.Matrix([
        (-wz * Ixy + wy * Ixz) * wx + (-wz * Iyy + wy * Iyz) * wy + (-wz * Iyz + wy * Izz) * wz,
        (wz * Ixx - wx * Ixz) * wx + (wz * Ixy - wx * Iyz) * wy + (wz * Ixz - wx * Izz) * wz,
        (-wy * Ixx + wx * Ixy) * wx + (-wy * Ixy + wx * Iyy) * wy + (-wy * Ixz + wx * Iyz) * wz,
        -wz * m1 * vy + wy * m1 * vz, wz * m1 * vx - wx * m1 * vz, -wy * m1 * vx + wx * m1 * vy])
    assert _zero(general["f1c"] - eq_2_31)
    delta = Izz * Ixx * Iyy - Izz * Ixy**2 - Ixz**2 * Iyy - Iyz**2 * Ixx + 2 * Iyz * Ixy * Ixz
    assert _zero(general["Delta_I"] - delta)
    n1x, n1y, n1z = eq_2_31[:3]
    eq_2_34 = sp.Matrix([
        ((Iyz**2 - Izz * Iyy) * n1x + (Ixy * Izz - Iyz * Ixz) * n1y + (Ixz * Iyy - Ixy * Iyz) * n1z) / delta,
        ((Ixy * Izz - Iyz * Ixz) * n1x - (Izz * Ixx - Ixz**2) * n1y + (Iyz * Ixx - Ixy * Ixz) * n1z) / delta,
        ((Ixz * Iyy - Ixy * Iyz) * n1x + (Iyz * Ixx - Ixy * Ixz) * n1y - (Iyy * Ixx - Ixy**2) * n1z) / delta,
        wz * vy - wy * vz, wx * vz - wz * vx, wy * vx - wx * vy])
    assert _zero(general["a1c"] - eq_2_34)
    assert _zero(general["a1"] - general["a1c"] - general["a1ext"])
    assert _zero(general["a1"] - general["a1_aircraft"])
    diagonal = S.floating_base(general=False)
    assert _zero(diagonal["a1"] - S.thesis_eq_2_38())
    assert _zero(diagonal["a1"] - diagonal["a1_aircraft"])


def test_arm_inertia_transform_and_velocity_2_42_to_2_46():
    """Analytic: eq. 2.42 and 2.44 as printed; eq. 2.45 only as corrected (the printed one is
    shown to differ); eq. 2.46 as printed."""
    s = S.thesis_symbols()
    m6, l6, Iyy6, q6 = s["m_6"], s["l_6"], s["I_yy6"], s["q_6"]
    h = m6 * l6 / 2
    eq_2_42 = sp.Matrix([[0, 0, 0, 0, 0, 0], [0, Iyy6 + m6 * l6**2 / 4, 0, 0, 0, -h],
                         [0, 0, m6 * l6**2 / 4, 0, h, 0], [0, 0, 0, m6, 0, 0],
                         [0, 0, h, 0, m6, 0], [0, -h, 0, 0, 0, m6]])
    assert S.arm_inertia(s) == eq_2_42
    tree, st = S.arm_1dof_tree(s), S.arm_1dof_state(s)
    steps = S.aba_steps(tree, st.x, st.q, st.qd, st.tau)
    c, sn = sp.cos(q6), sp.sin(q6)
    E = sp.Matrix([[c, 0, -sn], [0, 1, 0], [sn, 0, c]])
    assert steps["Xup"][1] == sp.diag(E, E)
    assert _zero(steps["v"][1] - S.thesis_v6(s), [q6])
    printed = S.thesis_v6(s, printed=True).xreplace({sp.Symbol("q_1", real=True): q6})
    assert [k for k in range(6) if S.trig_cancel(printed[k] - steps["v"][1][k], [q6]) != 0] == [1, 5]
    wx, wy, wz, vx, vy, vz = s["v_1"]
    Ixx1, Iyy1, Izz1, m1 = s["I_xx1"], s["I_yy1"], s["I_zz1"], s["m_1"]
    eq_2_46 = sp.Matrix([wy * Izz1 * wz - wz * Iyy1 * wy, wz * Ixx1 * wx - wx * Izz1 * wz,
                         wx * Iyy1 * wy - wy * Ixx1 * wx, wy * m1 * vz - wz * m1 * vy,
                         wz * m1 * vx - wx * m1 * vz, wx * m1 * vy - wy * m1 * vx])
    f1c = S.crf(s["v_1"]) * tree.inertia[0] * s["v_1"]  # the base's velocity-product force
    assert _zero(f1c - eq_2_46)


@pytest.mark.slow
def test_closed_form_qdd6_matches_corrected_thesis_form():
    """Analytic: the derived closed-form q̈6 and its three parts minus the thesis's forms
    (q̈6c corrected, q̈6ext and q̈6/1ext as printed) simplify to zero; the printed q̈6c does not."""
    s = S.thesis_symbols()
    out = S.arm_1dof(base_acceleration=False)
    q6 = s["q_6"]
    qc, qe, q1e = S.thesis_qdd6(s)
    assert _zero(out["qdd6c"] - qc, [q6])
    assert _zero(out["qdd6ext"] - qe, [q6])
    assert _zero(out["qdd6_1ext"] - q1e, [q6])
    assert _zero(out["qdd6"] - qc - qe - q1e, [q6])
    printed_c = S.thesis_qdd6(s, printed=True)[0].xreplace(
        {sp.Symbol("q_1", real=True): q6, sp.Symbol("l_1", positive=True): s["l_6"]})
    assert not _zero(out["qdd6c"] - printed_c, [q6])


# -------------------------------------------------------------------------- code generation

@pytest.mark.slow
@pytest.mark.parametrize("numba", [False, True], ids=["python", "numba"])
def test_generated_closed_form_matches_numeric_aba(numba, _closed_form_cat):
    """Independent reference: the simplified closed-form base + 1-DOF arm model (Cat 262C
    numbers), compiled by lambdify-style code generation with CSE, equals the numeric ABA and
    Pinocchio at random states."""
    model, a1, qdd, st = _closed_form_cat
    f = S.lambdify_aba(a1, qdd, st, numba=numba)
    rng = np.random.default_rng(25)

    def closed_form(x, q, qd, tau, fext, params):
        # the thesis's state is v1 in F1 with F1 = F0 at the instant; orientation enters
        # only through gravity, which is zero in this model
        return f(np.r_[1.0, np.zeros(6), x[7:13]], q, qd, tau, fext)

    _check_against_numeric([model], closed_form, lambda m: (), rng, n_states=6)


@pytest.fixture(scope="module")
def _closed_form_cat():
    model, values = S.arm_1dof_model()
    out = S.arm_1dof(thesis=False, values=values)
    sym = S.thesis_symbols()
    return model, out["a1"], sp.Matrix([out["qdd6"]]), S.arm_1dof_state(sym)
