"""Benchmark of the physics core: ``python -m ssmm_core.bench [--quick]``.

Prints, from one run on this machine (compare ratios, not absolute figures, across runs):

* µs per derivative evaluation (kinematics + ABA + every contact point) for N_cp = 32, 64,
  128, called in a compiled loop (as the integrator does) and once per Python call;
* ``dynamics.aba(model, data, ...)`` and Pinocchio's ``aba`` on the same tree from Python,
  side by side with their ratio (the baseline; skipped if Pinocchio is not installed), and the
  numpy reference (CRBA + RNEA + solve);
* numba's first-call cost with an empty compile cache and with a warm one (fresh processes);
* the real-time factor of a 10 s straight-line run with plain torques, stepping 1 ms and 10 ms.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np
from numba import njit

from . import dynamics, kernels
from .model import cat262c
from .simulator import Simulator



def _straight_torques():
    """593 N m per wheel (accelerator 0.3, straight) and the static arm-holding torque (RNEA)."""
    model = cat262c()
    _, hold = dynamics.inverse_dynamics(model, model.x0, model.q0, np.zeros(5), np.zeros(6), np.zeros(5))
    return np.array([593.0, 593.0, 593.0, 593.0, hold[4]])


STRAIGHT_TORQUES = _straight_torques()


@njit(**kernels.JIT)
def _repeat_derivative(n, tree, terrain, y, tau, work, ydot):
    for _ in range(n):
        kernels.derivative(tree, terrain, y, tau, work, ydot)


def _best_of(fn, repeats=5):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _settled_simulator(n_cp):
    sim = Simulator(cat262c(n_contact_points=n_cp))
    for _ in range(100):
        sim.advance(0.01, STRAIGHT_TORQUES)
    return sim


def derivative_cost(n_cp, n=20000):
    """(µs per compiled-loop call, µs per Python call) of the full derivative."""
    sim = _settled_simulator(n_cp)
    args = (sim._tree, sim.terrain.planes, sim.y.copy(), STRAIGHT_TORQUES, sim._work, np.zeros_like(sim.y))
    # the tree and work namedtuples are views of the simulator's packed buffers
    _repeat_derivative(1, *args)
    compiled = _best_of(lambda: _repeat_derivative(n, *args)) / n * 1e6
    python = _best_of(lambda: [sim.derivative() for _ in range(n // 10)]) / (n // 10) * 1e6
    return compiled, python, int(sim.contacts().n_active), sim.model.n_contact_points


def pinocchio_cost(n=20000):
    """µs per ``pinocchio.aba`` call from Python on the Cat 262C tree, or None."""
    try:
        import pinocchio as pin
    except ImportError:
        return None
    from .interop import pinocchio_state, to_pinocchio

    model = cat262c()
    pm = to_pinocchio(model)
    pd = pm.createData()
    q, v = pinocchio_state(model.x0, model.q0, np.zeros(5))
    tau = np.zeros(pm.nv)
    return _best_of(lambda: [pin.aba(pm, pd, q, v, tau) for _ in range(n)]) / n * 1e6


def model_data_aba_cost(n=20000):
    """µs per ``dynamics.aba(model, data, x, q, qd, tau)`` call from Python (Cat 262C, the
    state of :func:`pinocchio_cost`): the Pinocchio-shaped API, one compiled dispatch a call."""
    model = cat262c()
    data = dynamics.Data(model)
    x, q, qd, tau = model.x0.copy(), model.q0.copy(), np.zeros(5), np.zeros(5)
    dynamics.aba(model, data, x, q, qd, tau)  # compile outside the timing
    return _best_of(lambda: [dynamics.aba(model, data, x, q, qd, tau) for _ in range(n)]) / n * 1e6


def numpy_reference_cost(n=200):
    """µs per forward-dynamics solve with the numpy CRBA + RNEA references (no contact)."""
    model = cat262c()
    x, q, qd = model.x0, model.q0, np.zeros(5)

    def solve():
        H = dynamics.mass_matrix(model, q)
        C = dynamics.bias_forces(model, x, q, qd)
        np.linalg.solve(H, -C)

    return _best_of(lambda: [solve() for _ in range(n)], 3) / n * 1e6


def compile_cost():
    """Seconds for import + first simulator step in a fresh process: (cold cache, warm cache)."""
    code = textwrap.dedent("""
        import time; t0 = time.perf_counter()
        from ssmm_core.model import cat262c
        from ssmm_core.simulator import Simulator
        Simulator(cat262c()).advance(0.001, [0, 0, 0, 0, 0])
        print(time.perf_counter() - t0)
    """)
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        run = lambda: float(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                           capture_output=True, text=True).stdout.split()[-1])
        return run(), run()


def real_time_factor(step, t_end=10.0, integrator="rk4"):
    """Simulated seconds per wall second of a straight-line run, advancing ``step`` s a call
    (constant torques; the arm locked by a large joint friction so that it holds still)."""
    sim = Simulator(cat262c(arm_friction=1e6), integrator=integrator)
    sim.advance(step, STRAIGHT_TORQUES)  # compile outside the timing
    n = int(round(t_end / step))
    t0 = time.perf_counter()
    for _ in range(n):
        sim.advance(step, STRAIGHT_TORQUES)
    wall = time.perf_counter() - t0
    return t_end / wall, float(np.hypot(*sim.y[4:6]))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions, no compile-cost runs")
    args = parser.parse_args(argv)
    n = 2000 if args.quick else 20000
    print("SSMM core benchmark (one core; best of 5)")
    print(f"{'N_cp':>6} {'points':>7} {'active':>7} {'compiled loop':>15} {'python call':>13}")
    for n_cp in (32, 64, 128):
        compiled, python, active, total = derivative_cost(n_cp, n)
        print(f"{n_cp:>6} {total:>7} {active:>7} {compiled:>12.2f} µs {python:>10.2f} µs")
    ours = model_data_aba_cost(n)
    pin = pinocchio_cost(n)
    print(f"ssmm_core aba(model, data, ...) (bare ABA, no contact), python call: {ours:.2f} µs")
    print(f"Pinocchio aba (bare ABA, no contact), python call:                 "
          + (f"{pin:.2f} µs (ours / Pinocchio: {ours / pin:.2f})" if pin is not None else "not installed"))
    print(f"numpy reference CRBA+RNEA solve (no contact):      {numpy_reference_cost():.1f} µs")
    if not args.quick:
        cold, warm = compile_cost()
        print(f"import + first step, fresh process: cold cache {cold:.1f} s, warm cache {warm:.2f} s")
    for integrator in ("rk4", "euler"):
        for step in (1e-3, 1e-2):
            rtf, dist = real_time_factor(step, 2.0 if args.quick else 10.0, integrator)
            print(f"straight run, {integrator} h = 1 ms, advance({step * 1e3:g} ms) per call: "
                  f"real-time factor {rtf:.1f} (distance {dist:.2f} m)")


if __name__ == "__main__":
    main()
