"""Benchmark of the physics core: ``python -m ssmm_core.tools.bench [--quick] [--peers] [--scaling] [--overhead] [--jacobians] [--machine NAME|FILE]``.

Prints, from one run on this machine (compare ratios, not absolute figures, across runs):

* µs per derivative evaluation for N_cp = 32, 64, 128 in a compiled loop (as the integrator
  calls it) and, at 32, on a heightfield beside the plane (the flat ground as a grid, an ISO
  8608 class C road), side by side: the plain path (every contact point evaluated, dense 6x6 ABA: bit
  for bit the results of the code before the speed-ups) and the default one (contact bounded
  per group of points, block ABA), with kinematics, contact and ABA timed alone; and once per
  Python call;
* ``dynamics.aba(model, data, ...)`` and Pinocchio's ``aba`` on the same tree from Python,
  side by side with their ratio (the baseline; skipped if Pinocchio is not installed), and the
  numpy reference (CRBA + RNEA + solve);
* numba's first-call cost with an empty compile cache and with a warm one (fresh processes);
* the real-time factor of a 10 s straight-line run with plain torques, stepping 1 ms and 10 ms;
* the exact Jacobians A and B (:func:`print_jacobians`).

``--peers`` runs instead the comparison with the peers, in one process: the straight job (2 s
rest, 5 s at 0.3 t_max per wheel, 593 N m on the Cat 262C, 1 s rest; 1 ms steps from a Python loop) with MuJoCo's
``mj_step`` on the machine written from the same parameter file (:mod:`ssmm_core.tools.mujoco_model`)
and with ``Simulator.advance(0.001)``, and Pinocchio's ``aba`` beside ``dynamics.aba``; each
figure and the ratios (``pip install -e ".[bench]"`` for mujoco and pin). ``--scaling`` prints
the cost per derivative against contact points per wheel (16 to 256) for the Cat 262C and the
3-link-arm machine. ``--overhead`` prints where the µs of one ``Simulator.advance(0.001, tau)``
call go: the compiled entry point (its dispatch, timed as an empty compiled function of the
same arguments; the derivative evaluations; the rest of the step) and the Python side.
``--jacobians`` prints only the cost of the exact Jacobians A and B
(:mod:`ssmm_core.engine.derivatives`) at 32 points per wheel, beside one derivative, central
finite differences of it (compiled) and Pinocchio's ``computeABADerivatives`` on the tree
without contact (also part of the default run).
"""
from __future__ import annotations

import argparse
import inspect
import os
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np
from numba import njit

from .. import kernels
from ..engine import derivatives, dynamics, reference
from ..parsers import machine as machines
from ..engine.model import three_link_arm_machine
from ..engine.simulator import Simulator



#: the wheel torque of the straight runs, as a fraction of the machine's t_max (the torque
#: model at accelerator 0.3, straight: 593 N m on the Cat 262C)
WHEEL_TORQUE_FRACTION = 0.3


def reference_machine(machine=None):
    """The machine timed (:func:`ssmm_core.parsers.machine.load`: a shipped name or a file; None: the
    default, the Cat 262C)."""
    return machines.load(machine)


def wheel_torque(machine=None) -> float:
    """N m per wheel of the straight runs: :data:`WHEEL_TORQUE_FRACTION` of the machine's t_max,
    to three significant figures (593 N m on the Cat 262C)."""
    return float(f"{WHEEL_TORQUE_FRACTION * float(reference_machine(machine).params['drivetrain']['t_max']):.3g}")


#: c h / I of the stiff damper that holds the arm in the straight runs (c its joints' friction,
#: I the lightest arm joint's inertia at the start, h = 1 ms): 1e6 N m s/rad on the Cat 262C,
#: and still well inside the explicit integrators' stability limit (2 for Euler, 2.8 for RK4)
ARM_LOCK = 0.266


def locked_arm_model(machine=None):
    """The machine's model with its arm held by a stiff joint damper (:data:`ARM_LOCK`, to two
    significant figures), as the straight runs drive it."""
    m = reference_machine(machine)
    H = reference.mass_matrix(m.model, m.model.q0)
    inertia = min((H[5 + b, 5 + b] for b in m.model.arm_bodies), default=0.0)
    return m.model_with(arm_friction=float(f"{ARM_LOCK * inertia / 1e-3:.2g}")) if inertia else m.model


def straight_torques(model, per_wheel=None):
    """``per_wheel`` N m on each wheel (default :func:`wheel_torque` of the default machine) and
    the static arm-holding torques (RNEA)."""
    nj = model.n_joints
    _, hold = reference.inverse_dynamics(model, model.x0, model.q0, np.zeros(nj), np.zeros(6), np.zeros(nj))
    per_wheel = wheel_torque() if per_wheel is None else per_wheel
    return np.r_[[per_wheel] * len(model.wheel_bodies), hold[len(model.wheel_bodies):]]


#: the parts of the derivative :func:`_repeat` times, by number
PARTS = ("kinematics", "contact, every point", "contact, bounded", "ABA, dense", "ABA, blocks",
         "derivative, plain", "derivative, default")


@njit(**kernels.JIT)
def _repeat(n, part, tf, ti, wf, wi, terrain, y, tau, ydot):
    """Run ``PARTS[part]`` n times (the contact and ABA parts after one kinematics call), on
    views of the packed buffers as the Simulator's entry points make them."""
    tree = kernels.tree_views(tf, ti)
    w = kernels.work_views(wf, wi, ti[0], ti[1])
    nj = tree.parent.shape[0] - 1
    x, q, qd = y[0:13], y[13:13 + nj], y[13 + nj:13 + 2 * nj]
    kernels.tree_kinematics(tree, x, q, qd, w)
    for _ in range(n):
        if part == 0:
            kernels.tree_kinematics(tree, x, q, qd, w)
        elif part == 1:
            kernels.contact_law(tree, terrain, y[13 + 2 * nj:], w, ydot[13 + 2 * nj:])
        elif part == 2:
            kernels.contact_law_bounded(tree, terrain, y[13 + 2 * nj:], w, ydot[13 + 2 * nj:])
        elif part == 3:
            kernels.aba_dense(tree, tau, w, ydot[13 + nj:13 + 2 * nj], ydot[7:13])
        elif part == 4:
            kernels.aba_blocks(tree, tau, w, ydot[13 + nj:13 + 2 * nj], ydot[7:13])
        else:
            kernels._derivative(tree, terrain, y, tau, w, ydot, part == 6, part == 6)


def _best_of(fn, repeats=5, clock=time.perf_counter):
    best = np.inf
    for _ in range(repeats):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return best


def _settled_simulator(n_cp, machine=None, terrain=None):
    """``(simulator, torques)``: a simulator of ``machine`` (a name, file or Machine; or a
    builder ``f(n_contact_points=)`` of the default machine's drive) on ``terrain`` (None:
    flat) after 1 s of the straight torques, and those torques."""
    model = machine(n_contact_points=n_cp) if callable(machine) else reference_machine(machine).model_with(n_cp)
    sim = Simulator(model, terrain)
    tau = straight_torques(sim.model, None if callable(machine) else wheel_torque(machine))
    for _ in range(100):
        sim.advance(0.01, tau)
    return sim, tau


def part_costs(sim, tau, parts=range(len(PARTS)), n=20000, repeats=5):
    """µs per call of each part (index into PARTS) at the simulator's state, compiled loop;
    the parts are timed in turn within each repeat, the best of the repeats kept."""
    b = sim.packed
    args = (b.tree_f, b.tree_i, b.work_f, b.work_i, sim.terrain.kernel_terrain, sim.y.copy(), np.asarray(tau, dtype=float),
            np.zeros_like(sim.y))
    best = dict.fromkeys(parts, np.inf)
    for part in parts:
        _repeat(1, part, *args)
    for _ in range(repeats):
        for part in parts:
            t0 = time.perf_counter()
            _repeat(n, part, *args)
            best[part] = min(best[part], (time.perf_counter() - t0) / n * 1e6)
    return best


def derivative_cost(n_cp, n=20000, machine=None):
    """(µs per part, µs per Python call of Simulator.derivative, active points, points)."""
    sim, tau = _settled_simulator(n_cp, machine)
    parts = part_costs(sim, tau, n=n)
    python = _best_of(lambda: [sim.derivative() for _ in range(n // 10)]) / (n // 10) * 1e6
    return parts, python, int(sim.contacts().n_active), sim.model.n_contact_points


def heightfield_terrains():
    """(label, Terrain) of the heightfield rows: the flat ground sampled as a grid and an ISO
    8608 class C road (40 m x 6 m, 5 cm cells, seed 0), over the plane z = 0."""
    from ..engine.contact import Terrain
    from ..engine import heightfield as hf

    flat = hf.Heightfield(np.zeros((121, 801)), 0.05, (-20.0, -3.0))
    road = hf.iso8608_heightfield("C", 40.0, 6.0, 0.05, seed=0)
    return (("flat, as a 5 cm grid", Terrain.flat().with_heightfield(flat)),
            ("ISO 8608 C, 5 cm grid", Terrain.flat().with_heightfield(road)))


def heightfield_costs(n_cp=32, n=20000, machine=None):
    """Rows (terrain, active points, µs plain, µs default) of the derivative at ``n_cp`` points
    per wheel on the plane and on :func:`heightfield_terrains`."""
    rows = []
    for label, terrain in (("plane", None), *heightfield_terrains()):
        sim, tau = _settled_simulator(n_cp, machine, terrain)
        cost = part_costs(sim, tau, (5, 6), n=n)
        rows.append((label, int(sim.contacts().n_active), cost[5], cost[6]))
    return rows


def print_heightfield_costs(n, machine=None, n_cp=32):
    print(f"derivative on a heightfield, {n_cp} contact points per wheel, compiled loop, µs (ratio to the plane's)")
    rows = heightfield_costs(n_cp, n, machine)
    base = rows[0]
    for label, active, plain, default in rows:
        print(f"  {label:<24} active {active:>4}  plain {plain:>7.2f} ({plain / base[2]:.2f})  "
              f"default {default:>7.2f} ({default / base[3]:.2f})")


def scaling_table(n=5000, counts=(16, 32, 64, 128, 256)):
    """Rows (machine, N_cp per wheel, points, points in contact, µs plain, µs default)."""
    rows = []
    for machine in (None, three_link_arm_machine):
        for n_cp in counts:
            sim, tau = _settled_simulator(n_cp, machine)
            cost = part_costs(sim, tau, (5, 6), n=n)
            rows.append((sim.model.name, n_cp, sim.model.n_contact_points, int(sim.contacts().n_active),
                         cost[5], cost[6]))
    return rows


def pinocchio_cost(n=20000, machine=None):
    """µs per ``pinocchio.aba`` call from Python on the machine's tree, or None."""
    try:
        import pinocchio as pin
    except ImportError:
        return None
    from .interop import pinocchio_state, to_pinocchio

    model = reference_machine(machine).model
    pm = to_pinocchio(model)
    pd = pm.createData()
    q, v = pinocchio_state(model.x0, model.q0, np.zeros(model.n_joints))
    tau = np.zeros(pm.nv)
    return _best_of(lambda: [pin.aba(pm, pd, q, v, tau) for _ in range(n)]) / n * 1e6


def model_data_aba_cost(n=20000, machine=None):
    """µs per ``dynamics.aba(model, data, x, q, qd, tau)`` call from Python (the machine, the
    state of :func:`pinocchio_cost`): the Pinocchio-shaped API, one compiled dispatch a call."""
    model = reference_machine(machine).model
    data = dynamics.Data(model)
    nj = model.n_joints
    x, q, qd, tau = model.x0.copy(), model.q0.copy(), np.zeros(nj), np.zeros(nj)
    dynamics.aba(model, data, x, q, qd, tau)  # compile outside the timing
    return _best_of(lambda: [dynamics.aba(model, data, x, q, qd, tau) for _ in range(n)]) / n * 1e6


def numpy_reference_cost(n=200, machine=None):
    """µs per forward-dynamics solve with the numpy CRBA + RNEA references (no contact)."""
    model = reference_machine(machine).model
    x, q, qd = model.x0, model.q0, np.zeros(model.n_joints)

    def solve():
        H = reference.mass_matrix(model, q)
        C = reference.bias_forces(model, x, q, qd)
        np.linalg.solve(H, -C)

    return _best_of(lambda: [solve() for _ in range(n)], 3) / n * 1e6


def compile_cost():
    """Seconds for import + first simulator step in a fresh process: (cold cache, warm cache)."""
    code = textwrap.dedent("""
        import time; t0 = time.perf_counter()
        from ssmm_core import Simulator, load_machine
        model = load_machine().model
        Simulator(model).advance(0.001, [0.0] * model.n_joints)
        print(time.perf_counter() - t0)
    """)
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        run = lambda: float(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                           capture_output=True, text=True).stdout.split()[-1])
        return run(), run()


def real_time_factor(step, t_end=10.0, integrator="rk4", machine=None):
    """Simulated seconds per wall second of a straight-line run, advancing ``step`` s a call
    (constant torques; the arm locked by a large joint friction so that it holds still)."""
    sim = Simulator(locked_arm_model(machine), integrator=integrator)
    tau = straight_torques(sim.model, wheel_torque(machine))
    sim.advance(step, tau)  # compile outside the timing
    n = int(round(t_end / step))
    t0 = time.perf_counter()
    for _ in range(n):
        sim.advance(step, tau)
    wall = time.perf_counter() - t0
    return t_end / wall, float(np.hypot(*sim.y[4:6]))


#: the straight job of the peer comparison: (duration s, wheel torques on?)
STRAIGHT_JOB = ((2.0, False), (5.0, True), (1.0, False))


def _job_torques(model, step, per_wheel=None):
    """The torques of each 1 ms step of STRAIGHT_JOB (rows), wheels then arm."""
    drive, rest = straight_torques(model, per_wheel), straight_torques(model, per_wheel)
    rest[:len(model.wheel_bodies)] = 0.0
    return np.vstack([np.tile(drive if on else rest, (int(round(t / step)), 1)) for t, on in STRAIGHT_JOB])


def ours_straight_job(model, integrator=None, step=1e-3, per_wheel=None):
    """(real-time factor, distance m) of the straight job with Simulator.advance(step)."""
    sim = Simulator(model) if integrator is None else Simulator(model, integrator=integrator)
    torques = [list(row) for row in _job_torques(model, step, per_wheel)]
    Simulator(model, integrator=sim.integrator).advance(step, torques[0])  # compile outside the timing
    t0 = time.perf_counter()
    for tau in torques:
        sim.advance(step, tau)
    return sim.t / (time.perf_counter() - t0), float(np.hypot(*sim.y[4:6]))


def mujoco_straight_job(model, step=1e-3, per_wheel=None, params=None):
    """(real-time factor, distance m) of the straight job with mujoco.mj_step, or None
    (``params``: the parameter dictionary the model was built from; None: the default machine's)."""
    try:
        import mujoco
    except ImportError:
        return None
    from .mujoco_model import mjcf

    m = mujoco.MjModel.from_xml_string(mjcf(params, model=model, timestep=step))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    torques = _job_torques(model, step, per_wheel)
    t0 = time.perf_counter()
    for tau in torques:
        d.ctrl[:] = tau
        mujoco.mj_step(m, d)
    return d.time / (time.perf_counter() - t0), float(np.hypot(*d.qpos[:2]))


def peers(n=20000, rounds=3, machine=None):
    """Print the comparison with MuJoCo and Pinocchio on ``machine`` (None: the default; see the
    module docstring). The runners take turns over ``rounds`` rounds and each keeps its best
    run, so that a change of the machine's load in the middle favours none of them."""
    m = reference_machine(machine)
    model = locked_arm_model(m)  # the arm held by its static torque and a stiff damper
    per_wheel = wheel_torque(machine)
    default = inspect.signature(Simulator).parameters["integrator"].default
    ours = [None] + sorted(set(Simulator.INTEGRATORS) - {default})
    best = {}
    for _ in range(rounds):
        for runner in ["mujoco"] + ours:
            result = mujoco_straight_job(model, per_wheel=per_wheel, params=m.params) if runner == "mujoco" \
                else ours_straight_job(model, runner, per_wheel=per_wheel)
            if result is not None and result[0] > best.get(runner, (0.0,))[0]:
                best[runner] = result
    print(f"{m.name}: straight job (2 s rest, 5 s at {per_wheel:g} N m per wheel, 1 s rest), 1 ms steps "
          f"from a Python loop (best of {rounds} alternating runs)")
    theirs = best.get("mujoco")
    if theirs is None:
        print("  MuJoCo: not installed (pip install mujoco)")
    else:
        import mujoco

        print(f"  MuJoCo {mujoco.__version__} mj_step:{'':26} real-time factor {theirs[0]:7.1f} "
              f"(distance {theirs[1]:.2f} m)")
    for integrator in ours:
        label = f"default ({default})" if integrator is None else integrator
        rtf, dist = best[integrator]
        ratio = f", ours / MuJoCo {rtf / theirs[0]:.2f}" if theirs else ""
        print(f"  ssmm_core Simulator.advance(0.001), {label:<15}: real-time factor {rtf:7.1f} "
              f"(distance {dist:.2f} m){ratio}")
    aba, pin = model_data_aba_cost(n, machine), pinocchio_cost(n, machine)
    print(f"Bare ABA from Python ({m.name}, no contact): ssmm_core dynamics.aba {aba:.2f} µs, Pinocchio aba "
          + (f"{pin:.2f} µs, ours / Pinocchio {aba / pin:.2f}" if pin is not None else "not installed (pip install pin)"))


@njit(**kernels.JIT)
def _empty_entry(fb, ib, terrain, y, dt):
    """Does nothing, with the signature of the Simulator's compiled entry: its dispatch cost."""
    return 0


def advance_overhead(integrator, n=1000, repeats=25, machine=None):
    """Where the µs of one ``Simulator.advance(0.001, tau)`` call go (tau a list, as the plant
    FMU gives it), at a settled state of the machine, each call from that same state: dict of
    µs per call. The timers take turns within each repeat; the best of the repeats is kept."""
    sim, tau = _settled_simulator(32, machine)
    sim = Simulator(sim.model, y0=sim.y, integrator=integrator)
    tau, dt = list(tau), 1e-3
    sim.advance(dt, tau)
    y0, y = sim.y.copy(), sim.y
    args = (sim._fb, sim._ib, sim.terrain.planes, y, dt)
    _empty_entry(*args)
    timers = {"whole call": lambda: sim.advance(dt, tau), "compiled entry": lambda: sim._advance(*args),
              "dispatch": lambda: _empty_entry(*args), "torque copy": lambda: sim._pack_tau(sim._tau_in, 0, *tau),
              "state reset": lambda: None}
    best = dict.fromkeys(timers, np.inf)
    for _ in range(repeats):
        for key, fn in timers.items():
            t0 = time.perf_counter()
            for _ in range(n):
                y[:] = y0  # every call from the same state (the reset timed alone, and subtracted)
                fn()
            best[key] = min(best[key], (time.perf_counter() - t0) / n * 1e6)
    cost = {key: best[key] - best["state reset"] for key in timers}
    cost["derivatives"] = Simulator.INTEGRATORS[integrator][1] * part_costs(sim, tau, (6,), n=5 * n)[6]
    cost["integrator rest"] = cost["compiled entry"] - cost["dispatch"] - cost["derivatives"]
    cost["python side"] = cost["whole call"] - cost["compiled entry"]
    return cost


def print_overhead(n, machine=None):
    print(f"One Simulator.advance(0.001, tau) call from Python ({reference_machine(machine).name}, "
          "32 points per wheel, tau a list), µs")
    rows = (("whole call", "whole call"),
            ("compiled entry", "  compiled entry point (its dispatch and the integration)"),
            ("dispatch", "    dispatch: an empty compiled function of the same arguments"),
            ("derivatives", "    derivative evaluations (their cost in a compiled loop)"),
            ("integrator rest", "    the rest: views, state copies, integrator updates"),
            ("python side", "  Python side: step and torque checks, torque copy, t"),
            ("torque copy", "    of which the torque copy into the buffer"))
    costs = {integrator: advance_overhead(integrator, max(100, n // 5), machine=machine)
             for integrator in ("euler", "rk4")}
    print(f"{'':64} {'euler':>7} {'rk4':>7}")
    for key, label in rows:
        print(f"{label:<64} {costs['euler'][key]:>7.2f} {costs['rk4'][key]:>7.2f}")


def print_scaling(n):
    print("Cost per derivative (compiled loop) against contact points per wheel")
    print(f"{'machine':<26} {'N_cp':>5} {'points':>7} {'active':>7} {'plain':>10} {'default':>10} {'ratio':>6}")
    for name, n_cp, total, active, plain, default in scaling_table(n):
        print(f"{name:<26} {n_cp:>5} {total:>7} {active:>7} {plain:>7.2f} µs {default:>7.2f} µs "
              f"{plain / default:>6.1f}")


def print_derivative_costs(n, machine=None):
    print(f"{reference_machine(machine).name}: derivative, compiled loop, µs: plain = every contact point + dense ABA (bit for bit the "
          "results before the speed-ups), default = bounded contact + block ABA")
    print(f"{'N_cp':>6} {'points':>7} {'active':>7} {'kinem.':>7} {'contact all/bounded':>20} "
          f"{'ABA dense/blocks':>17} {'plain':>7} {'default':>8} {'ratio':>6} {'python call':>12}")
    for n_cp in (32, 64, 128):
        c, python, active, total = derivative_cost(n_cp, n, machine)
        print(f"{n_cp:>6} {total:>7} {active:>7} {c[0]:>7.2f} {c[1]:>10.2f} / {c[2]:<7.2f} "
              f"{c[3]:>8.2f} / {c[4]:<6.2f} {c[5]:>7.2f} {c[6]:>8.2f} {c[5] / c[6]:>6.1f} {python:>9.2f} µs")


def _cpu(fn, repeats=5):
    """Best of ``repeats`` runs of fn, in this thread's CPU seconds."""
    return _best_of(fn, repeats, time.thread_time)


@njit(**kernels.JIT)
def _central_differences(n, tf, ti, wf, wi, terrain, y, tau, steps, A, fp, fm):
    """n times: A by central differences of the derivative, one step per state (compiled: the
    cost a user's own finite differences would have at best)."""
    tree = kernels.tree_views(tf, ti)
    w = kernels.work_views(wf, wi, ti[0], ti[1])
    for _ in range(n):
        for k in range(y.shape[0]):
            yk = y[k]
            y[k] = yk + steps[k]
            kernels.derivative(tree, terrain, y, tau, w, fp)
            y[k] = yk - steps[k]
            kernels.derivative(tree, terrain, y, tau, w, fm)
            y[k] = yk
            for i in range(y.shape[0]):
                A[i, k] = (fp[i] - fm[i]) / (2.0 * steps[k])


def jacobian_costs(n=2000, machine=None):
    """µs of the exact A and B at a settled state of the machine with 32 points per wheel, in
    this thread's CPU time (other processes' load left out), beside the other figures of
    :func:`print_jacobians`: dict of figures, and (states, points in contact)."""
    sim, tau = _settled_simulator(32, machine)
    model, y = sim.model, sim.y.copy()
    data = dynamics.Data(model)
    derivatives.derivative_jacobians(model, data, y, tau)  # compile outside the timing
    ydot, A, B, M, Minv = derivatives._buffers(data, True)
    planes = sim.terrain.planes
    kernel = lambda: derivatives.kd.jacobians_data(data.fb, data.ib, planes, y, tau, True, ydot, A, B, M, Minv)
    m = max(20, n // 20)
    b = sim.packed
    args = (b.tree_f, b.tree_i, b.work_f, b.work_i, planes, y.copy(), np.asarray(tau, dtype=float), np.zeros_like(y))
    _repeat(1, 6, *args)
    cost = {"one derivative (compiled loop)": _cpu(lambda: _repeat(50 * m, 6, *args)) / (50 * m) * 1e6,
            "A, B (compiled)": _cpu(lambda: [kernel() for _ in range(m)]) / m * 1e6,
            "A, B (Python call)": _cpu(lambda: [derivatives.derivative_jacobians(model, data, y, tau)
                                                    for _ in range(m)]) / m * 1e6,
            "A, B tangent form (Python call)": _cpu(lambda: [derivatives.derivative_jacobians(
                model, data, y, tau, tangent=True) for _ in range(m // 4)]) / (m // 4) * 1e6}
    steps = 1e-6 * np.maximum(np.abs(y), 1.0)
    fd = (b.tree_f, b.tree_i, b.work_f, b.work_i, planes, y.copy(), np.asarray(tau, float), steps,
          np.zeros((len(y), len(y))), np.zeros(len(y)), np.zeros(len(y)))
    _central_differences(1, *fd)
    cost["central differences (compiled)"] = _cpu(lambda: _central_differences(5, *fd), 3) / 5 * 1e6
    free = dynamics.Data(model)
    x, q, qd = y[0:13], y[13:13 + model.n_joints], y[13 + model.n_joints:13 + 2 * model.n_joints]
    derivatives.aba_derivatives(model, free, x, q, qd, tau)
    cost["aba_derivatives (no contact, Python call)"] = _cpu(
        lambda: [derivatives.aba_derivatives(model, free, x, q, qd, tau) for _ in range(m)]) / m * 1e6
    try:
        import pinocchio as pin
        from .interop import pinocchio_state, to_pinocchio

        pm = to_pinocchio(model)
        pd = pm.createData()
        qp, vp = pinocchio_state(x, q, qd)
        tp = np.r_[np.zeros(6), tau]
        cost["Pinocchio computeABADerivatives (no contact, Python call)"] = _cpu(
            lambda: [pin.computeABADerivatives(pm, pd, qp, vp, tp) for _ in range(m)]) / m * 1e6
    except ImportError:
        pass
    return cost, (len(y), int(sim.contacts().n_active))


def print_jacobians(n, machine=None):
    """Print the figures of :func:`jacobian_costs`, one a line."""
    cost, (states, active) = jacobian_costs(n, machine)
    print(f"Exact Jacobians A = d ydot/d y, B = d ydot/d tau ({reference_machine(machine).name}, 32 points per "
          f"wheel: {states} states, {active} points in contact), µs of this thread's CPU time")
    for key, value in cost.items():
        print(f"  {key:<58} {value:>9.2f}")
    if "Pinocchio computeABADerivatives (no contact, Python call)" not in cost:
        print("  Pinocchio computeABADerivatives: not installed (pip install pin)")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0].replace("``", ""))
    parser.add_argument("--quick", action="store_true", help="fewer repetitions, no compile-cost runs")
    parser.add_argument("--peers", action="store_true", help="only the comparison with MuJoCo and Pinocchio")
    parser.add_argument("--scaling", action="store_true", help="only the table against contact points per wheel")
    parser.add_argument("--overhead", action="store_true",
                        help="only where the µs of one Simulator.advance(0.001) call go")
    parser.add_argument("--jacobians", action="store_true",
                        help="only the cost of the exact Jacobians A and B beside finite differences and Pinocchio")
    parser.add_argument("--machine", metavar="NAME|FILE", default=None,
                        help="the machine timed: a shipped name (ssmm machines) or a machine file "
                             "(default: the Cat 262C; --scaling is always the Cat and its 3-link-arm variant)")
    args = parser.parse_args(argv)
    n = 2000 if args.quick else 20000
    try:
        machine = reference_machine(args.machine)
    except machines.MachineError as exc:
        parser.error(f"--machine: {exc}")
    print("SSMM core benchmark (one core; best of 5)")
    if args.peers or args.scaling or args.overhead or args.jacobians:
        if args.jacobians:
            print_jacobians(n, machine)
        if args.peers:
            peers(n, machine=machine)
        if args.overhead:
            print_overhead(n // 4, machine)
        if args.scaling:
            print_scaling(n // 4)
        return
    print_derivative_costs(n, machine)
    print_heightfield_costs(n, machine)
    ours = model_data_aba_cost(n, machine)
    pin = pinocchio_cost(n, machine)
    print(f"ssmm_core aba(model, data, ...) (bare ABA, no contact), python call: {ours:.2f} µs")
    print(f"Pinocchio aba (bare ABA, no contact), python call:                 "
          + (f"{pin:.2f} µs (ours / Pinocchio: {ours / pin:.2f})" if pin is not None else "not installed"))
    print(f"numpy reference CRBA+RNEA solve (no contact):      {numpy_reference_cost(machine=machine):.1f} µs")
    print_jacobians(n, machine)
    if not args.quick:
        cold, warm = compile_cost()
        print(f"import + first step, fresh process: cold cache {cold:.1f} s, warm cache {warm:.2f} s")
    for integrator in ("rk4", "euler"):
        for step in (1e-3, 1e-2):
            rtf, dist = real_time_factor(step, 2.0 if args.quick else 10.0, integrator, machine)
            print(f"straight run, {integrator} h = 1 ms, advance({step * 1e3:g} ms) per call: "
                  f"real-time factor {rtf:.1f} (distance {dist:.2f} m)")


if __name__ == "__main__":
    main()
