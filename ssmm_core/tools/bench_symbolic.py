"""Benchmarks of ``ssmm_core.tools.symbolic``: ``python -m ssmm_core.tools.bench_symbolic [--sizes]
[--budget S]``.

Default (code generation): derives the closed-form base + 1-DOF arm with the Cat 262C's numbers
(and, within the budget, with symbolic parameters), compiles it (plain Python with CSE, and
numba) and prints µs per call next to the numeric ABA on the same states: from Python, and in a
compiled loop for the numba versions. Also the program form of the full Cat 262C tree compiled
with numba.

``--sizes``: derivation and simplification time and expression size for the base alone, base +
1-DOF arm and base + 4 wheels + arm (Cat 262C tree, masses and inertias symbolic, state
symbolic). Each case runs in a child process stopped at the time budget, so a simplification
SymPy cannot finish in time is reported as such instead of hanging. Figures are from one run on
one machine: compare ratios.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np
from numba import njit

from .. import kernels
from ..engine import dynamics, reference
from ..engine.model import cat262c

#: SymPy and ssmm_core.tools.symbolic, imported by :func:`_load_symbolic` once the arguments are
#: parsed, so that ``--help`` works without SymPy (the ``symbolic`` extra)
sp = S = None


def _load_symbolic():
    global sp, S
    import sympy as sp
    from . import symbolic as S


def _timed(fn, n):
    """µs per call of fn(), best of 3 runs of n calls."""
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / n


@njit(**kernels.JIT)
def _loop_numeric(n, tree, x, q, qd, tau, work, qdd, a_base):
    for _ in range(n):
        kernels.tree_kinematics(tree, x, q, qd, work)
        kernels.aba_blocks(tree, tau, work, qdd, a_base)


def _loop_generated(kernel):
    @njit
    def loop(n, a, out):
        for _ in range(n):
            kernel(a, out)
    return loop


def _compare(label, model, f_python, f_numba, rng, n=2000):
    """Print µs per call of the numeric ABA and the generated functions on one random state."""
    x, q, qd = np.r_[1.0, np.zeros(12)], rng.uniform(-1, 1, model.n_joints), rng.normal(size=model.n_joints)
    x[7:13] = rng.normal(size=6)
    tau, fext = 500 * rng.normal(size=model.n_joints), 1e3 * rng.normal(size=(model.n_bodies, 6))
    data = dynamics.Data(model)
    ref = np.concatenate(dynamics.aba(model, data, x, q, qd, tau, fext))
    for f in (f_python, f_numba):
        got = np.concatenate(f(x, q, qd, tau, fext))
        assert np.abs(got - ref).max() < 1e-9 * max(1.0, np.abs(ref).max()), "generated code disagrees"
    tree = dynamics.tree_arrays(model)
    work = kernels.make_work(model.n_bodies, 0)
    work.fext[:] = fext
    qdd, a_base = np.zeros(model.n_joints), np.zeros(6)
    a = np.concatenate([x, q, qd, tau, fext.ravel()])
    out = np.empty(6 + model.n_joints)
    loop = _loop_generated(f_numba.kernel)
    loop(1, a, out)
    _loop_numeric(1, tree, x, q, qd, tau, work, qdd, a_base)
    rows = [
        ("numpy reference, reference.forward_dynamics (Python)",
         _timed(lambda: reference.forward_dynamics(model, x, q, qd, tau, fext), n)),
        ("numeric ABA, dynamics.aba with a Data (Python)",
         _timed(lambda: dynamics.aba(model, data, x, q, qd, tau, fext), n)),
        ("generated, Python + math, CSE (Python)", _timed(lambda: f_python.kernel(a.tolist(), out), n)),
        ("generated, numba (Python)", _timed(lambda: f_numba.kernel(a, out), n)),
        ("numeric ABA, kernels.tree_kinematics + aba_blocks (compiled loop)",
         _timed(lambda: _loop_numeric(n, tree, x, q, qd, tau, work, qdd, a_base), 1) / n),
        ("generated, numba (compiled loop)", _timed(lambda: loop(n, a, out), 1) / n),
    ]
    print(f"\n{label}: µs per call")
    for name, us in rows:
        print(f"  {name:<52s} {us:9.2f}")


def codegen(budget):
    _load_symbolic()
    rng = np.random.default_rng(1)
    model, values = S.arm_1dof_model()
    t0 = time.perf_counter()
    out = S.arm_1dof(thesis=False, values=values)
    a1, qdd = out["a1"], sp.Matrix([out["qdd6"]])
    st = S.arm_1dof_state(S.thesis_symbols())
    print(f"closed-form base + 1-DOF arm, Cat 262C numbers: derived and simplified in "
          f"{time.perf_counter() - t0:.1f} s, {S.count_ops([*a1, *qdd])} operations")
    t0 = time.perf_counter()
    fp, fn = (S.lambdify_aba(a1, qdd, st, numba=nb) for nb in (False, True))
    fn(np.r_[1.0, np.zeros(12)], [0.0], [0.0], [0.0])
    print(f"  code generation + numba compile {time.perf_counter() - t0:.1f} s")
    _compare("base + 1-DOF arm (closed form)", model, fp, fn, rng)

    t0 = time.perf_counter()
    cat = cat262c()
    tree, _ = S.from_model(cat)
    st, program = S.state_symbols(cat.n_bodies), S.Program()
    a, qdd = S.aba(tree, st.x, st.q, st.qd, st.tau, st.f_ext, program=program)
    fp, fn = (S.lambdify_aba(a, qdd, st, program=program, numba=nb) for nb in (False, True))
    fn(cat.x0, cat.q0, np.zeros(5), np.zeros(5))
    print(f"\nfull Cat 262C tree, program form: {len(program.assignments)} assignments, built and "
          f"compiled in {time.perf_counter() - t0:.1f} s")
    _compare("full Cat 262C tree (program form, numeric parameters)", cat, fp, fn, rng)

    print(f"\nclosed-form base + 1-DOF arm with symbolic parameters (budget {budget:.0f} s) ...")
    _run_with_budget(_symbolic_closed_form, (), budget)


def _symbolic_closed_form():
    _load_symbolic()  # also in a child process
    t0 = time.perf_counter()
    a1, qdd, _, _ = S.closed_form_1dof()
    return f"derived and simplified in {time.perf_counter() - t0:.1f} s, {S.count_ops([*a1, *qdd])} operations"


# --------------------------------------------------------------------------------- sizes

#: the --sizes cases: label -> body indices of the Cat 262C tree (None: the thesis's 1-DOF model)
SIZE_CASES = {"base alone": [0], "base + 1-DOF arm": [0, 5], "base + 4 wheels + arm": [0, 1, 2, 3, 4, 5],
              "base + 1-DOF arm, thesis's model (symbolic.arm_1dof)": None}

#: the Cat 262C data made symbolic in the --sizes cases (the rest: exact rationals)
SIZE_SYMBOLS = ("mass", "inertia")


def _size_case(bodies, queue):
    """Child process: program form, then explicit simplified form, reporting as it goes."""
    _load_symbolic()
    report = lambda text: queue.put("progress " + text)  # noqa: E731
    if bodies is None:
        t0 = time.perf_counter()
        out = S.arm_1dof(progress=report)
        ops = S.count_ops([*out["a1"], out["qdd6"]])
        queue.put(f"explicit, simplified: {time.perf_counter() - t0:.1f} s, {ops} operations")
        return
    tree = S.from_model(S.sub_model(cat262c(), bodies), SIZE_SYMBOLS, exact=True)[0]
    st = S.state_symbols(tree.n_bodies)
    t0 = time.perf_counter()
    program = S.Program()
    S.aba(tree, st.x, st.q, st.qd, st.tau, st.f_ext, program=program)
    ops = sum(sp.count_ops(e) for _, e in program.assignments)
    queue.put(f"program form: {time.perf_counter() - t0:.1f} s, {len(program.assignments)} assignments, {ops} operations")
    t0 = time.perf_counter()
    a, qdd = S.aba(tree, st.x, st.q, st.qd, st.tau, st.f_ext, simplify=sp.cancel, progress=report)
    res = [S.trig_cancel(e, list(st.q)) for e in [*a, *qdd]]
    queue.put(f"explicit, simplified: {time.perf_counter() - t0:.1f} s, {S.count_ops(res)} operations")


def _run_with_budget(target, args, budget, show=print):
    """Run target(*args, queue) in a child process; the reports it puts on the queue, or that
    it was stopped at the budget (s)."""
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    if target is _symbolic_closed_form:
        proc = ctx.Process(target=lambda q: q.put(target()), args=(queue,))
    else:
        proc = ctx.Process(target=target, args=(*args, queue))
    proc.start()
    reports, deadline = [], time.perf_counter() + budget
    while proc.is_alive() or not queue.empty():
        try:
            msg = queue.get(timeout=0.5)
        except Exception:  # queue.Empty
            if time.perf_counter() > deadline:
                proc.terminate()
                proc.join()
                reports.append(f"stopped at the {budget:.0f} s budget (SymPy did not finish)")
                show("  " + reports[-1])
                break
            continue
        if msg.startswith("progress "):
            show("    " + msg[9:])
        else:
            reports.append(msg)
            show("  " + msg)
    proc.join()
    return "; ".join(reports)


def sizes(budget):
    print(f"Cat 262C trees, {' and '.join(SIZE_SYMBOLS)} symbolic, state and external forces symbolic; "
          f"budget {budget:.0f} s per case")
    table = []
    for label, bodies in SIZE_CASES.items():
        print(f"\n{label}")
        table.append((label, _run_with_budget(_size_case, (bodies,), budget)))
    print("\nsummary")
    width = max(len(label) for label, _ in table)
    for label, result in table:
        print(f"  {label:<{width}s}  {result}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("``", ""))
    parser.add_argument("--sizes", action="store_true", help="simplification time and expression size table")
    parser.add_argument("--budget", type=float, default=120.0, help="seconds per symbolic case (default 120)")
    args = parser.parse_args(argv)
    if args.budget <= 0:
        parser.error("--budget must be positive")
    _load_symbolic()
    (sizes if args.sizes else codegen)(args.budget)


if __name__ == "__main__":
    main()
