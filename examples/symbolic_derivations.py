"""
The thesis's chapter-2 equations, derived symbolically
======================================================

A worked example of :mod:`ssmm_core.tools.symbolic` (docs/symbolic.md), not run when the docs
are built (it takes about half a minute and needs SymPy): run
``python examples/symbolic_derivations.py`` (after ``pip install -e ".[symbolic]"``). It follows
the five sections of the thesis's Maple example (ch. 5): model variables and parameters, body
velocities, external forces, inertial and force reactions, body accelerations; prints each
derived equation, and checks it against the thesis's printed form (or the corrected form, where
the print is wrong; see docs/symbolic.md) and against the numeric ABA. Every check prints "ok"
or raises.
"""
import time

import numpy as np
import sympy as sp

from ssmm_core import Data, aba
from ssmm_core.tools import symbolic as S


def show(title, expr):
    print(f"\n{title}:")
    sp.pprint(expr, wrap_line=False, num_columns=160)


def check(label, difference, angles=()):
    """Print ok if every entry of ``difference`` simplifies to zero, else raise."""
    entries = difference if isinstance(difference, sp.MatrixBase) else [difference]
    if any(S.trig_cancel(e, angles) != 0 for e in entries):
        raise AssertionError(f"{label}: derived and thesis forms differ")
    print(f"  ok  {label}")


def floating_base():
    print("=" * 80 + "\n1. Floating base alone (thesis §2.5.1)")
    general = S.floating_base(general=True)
    show("f1c = v1 x* I1 v1 (eq. 2.31)", general["f1c"])
    show("Delta_I (eq. 2.35)", general["Delta_I"])
    check("a1 = a1c + a1ext (eqs. 2.34, 2.36)", general["a1"] - general["a1c"] - general["a1ext"])
    check("ABA base acceleration == aircraft body-axis equations (general inertia)",
          general["a1"] - general["a1_aircraft"])
    diagonal = S.floating_base(general=False)
    show("a1 with a diagonal inertia (eq. 2.38)", diagonal["a1"])
    check("eq. 2.38 as printed", diagonal["a1"] - S.thesis_eq_2_38())
    check("eq. 2.38 == aircraft equations (Cook 2007: p' = ((Iyy - Izz) q r + L)/Ixx, "
          "U' = r V - q W + X/m, ...)", diagonal["a1"] - diagonal["a1_aircraft"])


def arm():
    print("=" * 80 + "\n2. Base + 1-DOF arm (thesis §2.5.2)")
    sym = S.thesis_symbols()
    q6 = sym["q_6"]
    t0 = time.perf_counter()
    out = S.arm_1dof(progress=lambda text: print("   ", text))
    print(f"  derived and simplified in {time.perf_counter() - t0:.1f} s")
    show("arm spatial inertia I6 (eq. 2.42)", out["I6"])
    show("6X1 (eq. 2.44)", out["X61"])
    show("v6 (eq. 2.45, corrected)", out["v6"])
    check("v6 == corrected eq. 2.45", out["v6"] - S.thesis_v6(sym), [q6])
    printed = S.thesis_v6(sym, printed=True).xreplace({sp.Symbol("q_1", real=True): q6})
    rows = [k + 1 for k in range(6) if S.trig_cancel(printed[k] - out["v6"][k], [q6]) != 0]
    print(f"  printed eq. 2.45 (with q1 read as q6) differs in rows {rows}")
    show("f1c (eq. 2.46)", out["f1c"])
    show("c6 = v6 x S q6' (eq. 2.53)", out["c6"])
    show("arm articulated inertia seen by the base, in F1 (cf. eq. 2.51)", out["I16"])
    for name in ("qdd6c", "qdd6ext", "qdd6_1ext"):
        show(name, out[name])
    qc, qe, q1e = S.thesis_qdd6(sym)
    check("q6'' velocity-product part == corrected printed qdd6c", out["qdd6c"] - qc, [q6])
    check("q6'' arm external-force part == printed qdd6ext", out["qdd6ext"] - qe, [q6])
    check("q6'' base external-force part == printed qdd6/1ext", out["qdd6_1ext"] - q1e, [q6])
    check("q6'' == sum of its parts", out["qdd6"] - qc - qe - q1e, [q6])
    return out


def numeric_check():
    print("=" * 80 + "\n3. Closed form with the Cat 262C's numbers, compiled, vs the numeric ABA")
    model, values = S.arm_1dof_model()
    out = S.arm_1dof(thesis=False, values=values)
    st = S.arm_1dof_state(S.thesis_symbols())
    f = S.lambdify_aba(out["a1"], sp.Matrix([out["qdd6"]]), st)
    show("q6'' for the Cat 262C base and arm (joint at the base origin)", out["qdd6"])
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(100):
        x = np.r_[1.0, np.zeros(6), rng.normal(size=6)]
        q, qd, tau = rng.uniform(-np.pi, np.pi, 1), rng.normal(size=1), 500 * rng.normal(size=1)
        fext = 1e3 * rng.normal(size=(2, 6))
        want = np.concatenate(aba(model, Data(model), x, q, qd, tau, fext))
        got = np.concatenate(f(x, q, qd, tau, fext))
        worst = max(worst, np.abs(got - want).max() / max(1.0, np.abs(want).max()))
    if worst > 1e-10:
        raise AssertionError(f"closed form and numeric ABA differ by {worst:.1e}")
    print(f"  ok  100 random states: largest relative difference {worst:.1e}")


if __name__ == "__main__":
    floating_base()
    arm()
    numeric_check()
