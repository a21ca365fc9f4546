"""Co-simulation benchmark: ``ssmm bench [--scenario straight] [--no-startup]``.

Prints, measured side by side in one run (interleaved, best of ``--repeat``): wall time and
real-time factor of a scenario at 32
contact points through the three-FMU co-simulation (fmpy master, 1 ms communication step or
``--step``; the plant sub-steps at 1 ms, ``implicit_euler`` at the communication step up to
10 ms: :data:`BENCH_INTERNAL_STEP`) for each plant integrator, and
with ``ssmm_core`` alone (same drivetrain, PID, plant, step and update order), their ratio; the
scenario as an SSP archive in the C++ masters Ecos and OSP libcosim (if installed); and
the dynamics FMU's start-up (instantiate + initialise, fresh process) with a cold and a warm
compile cache.

``ssmm bench --integrators [NAME ...]`` prints instead an accuracy study
of the plant integrators, FMU-free (``harness.cosim.core_run.run_core``): for each thesis scenario the
largest difference of base x, y (m) and yaw (rad) from a converged reference (RK4 at a 0.125 ms
internal step) for each candidate (integrator, internal step), against its cost (derivative
evaluations per simulated second and wall time).

``ssmm bench --steps [NAME ...]`` prints the convergence of the three-FMU co-simulation in its
communication step (docs/coupling.md): for each scenario (default straight and turn) and each
step of :data:`CONVERGENCE_STEPS`, the end position, heading (unwrapped yaw) and peak wheel load
and their errors from the 0.1 ms run, the bumping frequency, against the wall time; with
``--plant-integrator NAME``, that integrator at internal (= communication) steps of
:data:`INTEGRATOR_STEPS` against the default integrator's 0.1 ms run.
"""
from __future__ import annotations

import argparse
import functools
import math
import os
import re
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

from ssmm_core.engine.simulator import DEFAULT_INTEGRATOR, Simulator
from ssmm_core.parsers import machine as machines
from harness.cosim import core_run, experiment, loop, rows, ssp
from harness.scenarios import load_scenario

STARTUP = textwrap.dedent("""
    import time
    t0 = time.perf_counter()
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    path = {path!r}
    md = read_model_description(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="plant")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    t1 = time.perf_counter()
    fmu.doStep(0.0, 1e-3)
    print(t1 - t0, time.perf_counter() - t1, flush=True)
""")


def startup(fmu_path: Path):
    """[(instantiate+initialise s, first step s)] for a cold then a warm cache, fresh processes."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, SSMM_CACHE_DIR=cache)
        runs = []
        for _ in range(2):
            out = subprocess.run([sys.executable, "-c", STARTUP.format(path=str(fmu_path))], env=env,
                                 capture_output=True, text=True, check=True)
            runs.append(tuple(float(v) for v in out.stdout.split()[-2:]))
        return runs


#: thesis scenarios of the integrator study; (integrator, internal step s) candidates and reference
THESIS_SCENARIOS = ("straight", "straight_loaded", "turn", "turn_loaded", "circle")
CANDIDATES = (("rk4", 1e-3), ("rk4", 5e-4), ("euler", 1e-3), ("euler", 5e-4), ("euler", 2.5e-4))
REFERENCE = ("rk4", 1.25e-4)
STUDY_SIGNALS = ("plant.base.position.x", "plant.base.position.y", "plant.base.yaw")


def _core_run(name, integrator, internal_step):
    """(outputs, wall s) of an FMU-free run of scenario ``name`` at a 1 ms communication step."""
    scenario = load_scenario(name)
    scenario.plant["integrator"], scenario.plant["internal_step"] = integrator, internal_step
    outputs, extra = core_run.run_core(scenario, 32, step=1e-3)
    return outputs, extra["wall_time"]


def integrator_study(names=THESIS_SCENARIOS, candidates=CANDIDATES):
    """Print, per scenario and candidate, max |Δ| of x, y, yaw from the reference and the cost."""
    evaluations = {name: spec[1] for name, spec in Simulator.INTEGRATORS.items()}
    print(f"Integrator accuracy: max |difference| from {REFERENCE[0]} at h = {REFERENCE[1] * 1e3:g} ms "
          "(FMU-free runs, 1 ms communication step, 32 contact points per wheel)")
    print(f"{'scenario':<16} {'integrator':<10} {'h (ms)':>7} {'x (m)':>10} {'y (m)':>10} {'yaw (rad)':>10} "
          f"{'deriv./s':>9} {'wall (s)':>9}")
    for name in names:
        reference, _ = _core_run(name, *REFERENCE)
        for integrator, h in candidates:
            outputs, wall = _core_run(name, integrator, h)
            errors = [np.abs(outputs[s] - reference[s]).max() for s in STUDY_SIGNALS]
            print(f"{name:<16} {integrator:<10} {h * 1e3:>7g} {errors[0]:>10.2e} {errors[1]:>10.2e} "
                  f"{errors[2]:>10.2e} {evaluations[integrator] / h:>9.0f} {wall:>9.2f}", flush=True)


#: the plant's internal step (s) per integrator in ``ssmm bench`` (at most the communication
#: step; 1 ms for the others): the implicit one's proposed step
BENCH_INTERNAL_STEP = {"implicit_euler": 1e-2}


def set_bench_integrator(scenario, integrator, step):
    """The scenario's plant on ``integrator`` at the bench's internal step for a communication
    step of ``step`` s (:data:`BENCH_INTERNAL_STEP`, at most ``step``)."""
    scenario.plant["integrator"] = integrator
    scenario.plant["internal_step"] = min(step, BENCH_INTERNAL_STEP.get(integrator, 1e-3))


#: communication steps (s) of the convergence study; the first is its reference
CONVERGENCE_STEPS = (1e-4, 2.5e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2)
CONVERGENCE_SCENARIOS = ("straight", "turn")
#: below this magnitude (m or rad) an end value is too small for a relative error
RELATIVE_FLOOR = 0.1


def end_values(data) -> dict:
    """End x, y (m), heading (rad, the yaw unwrapped over the run), the peak normal force of
    any wheel (N) and the contact bumping frequency (Hz, :func:`bump_peak`) of a run's results
    (``regress.read_csv``)."""
    wheels = [name for name in data.dtype.names if re.fullmatch(r"plant\.wheel\[\d+\]\.normal_force", name)]
    peak = max(float(np.max(data[name])) for name in wheels)
    return {"x": float(data["plant.base.position.x"][-1]), "y": float(data["plant.base.position.y"][-1]),
            "heading": float(np.unwrap(data["plant.base.yaw"])[-1]), "peak_load": peak, "bump": bump_peak(data)}


#: the band (Hz) of the contact bumping's FFT peak, as ``ssmm validate``'s rows
BUMP_BAND = (5.0, 60.0)


def bump_peak(data) -> float:
    """FFT peak (Hz) of the total normal force while the linear command is held (the steady
    window of ``ssmm validate``'s bumping rows), in :data:`BUMP_BAND` below the Nyquist
    frequency of the records; nan without a held linear command."""
    from harness.results import plots

    run = {name: data[name] for name in data.dtype.names}
    win = plots.steady_window(run, ("joystick.linear",))
    if win is None:
        return math.nan
    sel = plots.in_window(run, win)
    t = run["time"][sel]
    freq, amp = plots.spectrum(t, run["plant.contact.total_normal_force"][sel])
    top = min(BUMP_BAND[1], 0.5 / float(np.median(np.diff(t))))
    found = plots.peak_frequency(freq, amp, (BUMP_BAND[0], top))
    return math.nan if found is None else found


def relative_error(value, reference) -> float:
    """|value - reference| / |reference| (nan where |reference| < RELATIVE_FLOOR)."""
    return abs(value - reference) / abs(reference) if abs(reference) >= RELATIVE_FLOOR else math.nan


def _stepped_run(name, step, fmu_dir, tmp, integrator=None):
    """(end values, wall s) of scenario ``name`` through the FMUs at communication step ``step``,
    recorded at every step; with ``integrator``, the plant's, at an internal step of ``step``."""
    from harness.studies import regress

    scenario = load_scenario(name)
    scenario.record_interval = step
    if integrator is not None:
        scenario.plant["integrator"], scenario.plant["internal_step"] = integrator, step
    result = experiment.run_scenario(scenario, Path(tmp) / f"{name}_{step:g}", fmu_dir, step=step, progress=False)
    return end_values(regress.read_csv(result.csv)), result.wall_time


#: internal steps (s) of the convergence study of a plant integrator (``--steps --plant-integrator``):
#: each run at a communication step equal to its internal step, against the first of
#: :data:`CONVERGENCE_STEPS` with the default integrator
INTEGRATOR_STEPS = (1e-3, 2e-3, 5e-3, 1e-2)


def step_study(names=CONVERGENCE_SCENARIOS, steps=CONVERGENCE_STEPS, fmu_dir=experiment.DEFAULT_FMU_DIR,
               integrator=None):
    """Print, per scenario and step, the end values, their errors (%) from the first step's
    run and the wall time; returns {name: [(step, values, wall)]}. With ``integrator``: the
    reference is the default integrator at ``steps[0]``, then ``integrator`` at each of
    :data:`INTEGRATOR_STEPS` as internal and communication step."""
    experiment.ensure_fmus(fmu_dir)
    runs = [(steps[0], None)] + [(h, integrator) for h in INTEGRATOR_STEPS] if integrator else [(h, None) for h in steps]
    internal = f"{integrator} at the step" if integrator else "1 ms"
    print(f"Communication-step convergence: errors from the {steps[0] * 1e3:g} ms run (three-FMU co-simulation, "
          f"32 contact points per wheel, plant internal step {internal}; the bumping frequency: FFT peak of the "
          f"total normal force while the linear command is held, {BUMP_BAND[0]:g}-{BUMP_BAND[1]:g} Hz)")
    print(f"{'scenario':<10} {'h (ms)':>7} {'end x (m)':>10} {'x err %':>8} {'heading':>9} {'head. %':>8} "
          f"{'peak Fz (N)':>11} {'Fz err %':>8} {'bump (Hz)':>9} {'wall (s)':>9}")
    table = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            rows = table.setdefault(name, [])
            for step, plant_integrator in runs:
                values, wall = _stepped_run(name, step, fmu_dir, tmp, plant_integrator)
                rows.append((step, values, wall))
                ref = rows[0][1]
                err = {k: 100 * relative_error(values[k], ref[k]) for k in ("x", "heading", "peak_load")}
                pct = {k: "-" if math.isnan(v) else f"{v:.2f}" for k, v in err.items()}
                bump = "-" if math.isnan(values["bump"]) else f"{values['bump']:.2f}"
                print(f"{name:<10} {step * 1e3:>7g} {values['x']:>10.4f} {pct['x']:>8} {values['heading']:>9.4f} "
                      f"{pct['heading']:>8} {values['peak_load']:>11.0f} {pct['peak_load']:>8} {bump:>9} {wall:>9.2f}",
                      flush=True)
    return table


class _RawCalls:
    """Own ctypes bindings of the three calls a master makes every step, for one
    :class:`~harness.cosim.master.Instance` (fmpy's wrappers allocate and check on each call);
    pointers are passed as integer addresses (``c_void_p``): ctypes converts those fastest."""

    def __init__(self, inst):
        from ctypes import c_double, c_int, c_size_t, c_void_p

        def bind(name, *argtypes):
            fn = inst.fmu.dll[name]  # a new function object: fmpy's own binding is untouched
            fn.argtypes, fn.restype = argtypes, c_int
            return fn

        self.inst, self.component = inst, inst.fmu.component  # an int address (fmpy's handle)
        self.get_real = bind("fmi2GetReal", c_void_p, c_void_p, c_size_t, c_void_p)
        self.set_real = bind("fmi2SetReal", c_void_p, c_void_p, c_size_t, c_void_p)
        self._do_step = bind("fmi2DoStep", c_void_p, c_double, c_double, c_int)

    def do_step(self, t, step):
        """fmi2DoStep from ``t`` over ``step`` s; RunError with the FMU's messages if it fails."""
        status = self._do_step(self.component, t, step, 1)
        if status > 1:  # fmi2Warning
            self.fail("fmi2DoStep", status)

    def fail(self, call, status):
        from harness.cosim.master import RunError

        detail = "; ".join(self.inst.errors()[-3:]) or f"status {status}"
        raise RunError(f"{self.inst.name}: {call} failed: {detail}")


class _RealPort:
    """A fixed list of Real variables of one component, read with one fmi2GetReal or written
    with one fmi2SetReal from Python, on buffers allocated once: the cheapest a Python master
    makes these calls (fmpy's ``getReal``/``setReal`` build ctypes arrays on every call), as the
    master did before its steps were compiled (:mod:`harness.cosim.loop`). ``set`` skips a call
    whose values are exactly the last ones set."""

    def __init__(self, inst, vrs):
        from ctypes import addressof

        from fmpy.fmi2 import fmi2Real, fmi2ValueReference

        self.inst, self.calls, self.n = inst, _RawCalls(inst), len(vrs)
        self._vr = (fmi2ValueReference * self.n)(*vrs)
        self._val = (fmi2Real * self.n)()
        self._args = (self.calls.component, addressof(self._vr), self.n, addressof(self._val))
        self._last = None

    def get(self) -> list:
        status = self.calls.get_real(*self._args)
        if status > 1:  # fmi2Warning
            self.calls.fail("fmi2GetReal", status)
        return self._val[:]

    def set(self, values: list):
        if values == self._last:
            return
        self._val[:] = values
        status = self.calls.set_real(*self._args)
        if status > 1:
            self.calls.fail("fmi2SetReal", status)
        self._last = values


def _ports(pairs, instances):
    """[(port, slots)] for a list of (component, variable) -> slot, one port per component."""
    groups = {}
    for slot, (comp, var) in enumerate(pairs):
        vrs, slots = groups.setdefault(comp, ([], []))
        vrs.append(instances[comp].vr(var))
        slots.append(slot)
    return [(_RealPort(instances[comp], vrs), slots) for comp, (vrs, slots) in groups.items()]


#: the clock of ``--breakdown``: the calling thread's CPU time, which the other work of a shared
#: machine does not inflate as it does the wall time (every timed call runs in this thread)
BREAKDOWN_CLOCK = time.thread_time


def _us_per_call(call, n) -> float:
    t0 = BREAKDOWN_CLOCK()
    for _ in range(n):
        call()
    return (BREAKDOWN_CLOCK() - t0) / n * 1e6


def _ctypes_call():
    """A ctypes call of a C function copying one double, bound as the master binds fmi2GetReal:
    the cost of crossing from Python into C, without pythonfmu's way back into Python."""
    import ctypes

    memmove = ctypes.CDLL(None).memmove
    memmove.argtypes, memmove.restype = (ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t), ctypes.c_void_p
    src, dst = (ctypes.c_double * 1)(1.0), (ctypes.c_double * 1)()
    return lambda: (memmove(dst, src, 8), dst[:])


def _timed(parts: dict, key, call, *args):
    """call(*args), adding its wall time (s) to parts[key]."""
    t0 = BREAKDOWN_CLOCK()
    out = call(*args)
    parts[key] = parts.get(key, 0.0) + BREAKDOWN_CLOCK() - t0
    return out


def breakdown(scenario, fmu_dir, contact_points=32, n=2000, settle=300):
    """Where the µs of one communication step go, FMUs against ``ssmm_core`` alone, cruising
    at the scenario's joystick values at its mid-time. Every part is timed inside complete
    steps (an FMU computes some outputs only when they are read, so parts timed alone would
    miss that work): ``(fmu, core)``, dicts of part -> µs per step over ``n`` steps, and the
    floor: one fmi2GetReal of a single output through the native loader's fast path (no Python
    inside the FMU), one fmi2GetInteger through pythonfmu (its C++ -> Python dispatch, which
    every call the fast path does not serve pays; fmpy's checked wrapper) and a bare ctypes call."""
    from harness.cosim.master import Instance

    c = core_run.core_components(scenario, contact_points)
    system, step = c.system, c.system.step
    inputs = scenario.inputs_on(np.array([scenario.duration / 2]))
    fmu, floor = {}, {}
    with tempfile.TemporaryDirectory(prefix="ssmm_bench_") as unzip:
        inst = {comp.name: Instance(comp, fmu_dir, Path(unzip), 0.0, 1e9) for comp in system.components}
        try:
            for name, (_, targets) in system.inputs.items():
                for comp, var in targets:
                    inst[comp].set_value(var, float(inputs[name][0]))
            sources = _ports([cn.source for cn in system.connections], inst)
            targets = _ports([cn.target for cn in system.connections], inst)
            order = [slot for _, slots in sources for slot in slots]
            picks = [(port, [order.index(s) for s in slots]) for port, slots in targets]
            steps = [(comp.name, _RawCalls(inst[comp.name]).do_step) for comp in system.components]

            def full_step(t, parts):
                values = []
                for port, _ in sources:
                    values += _timed(parts, f"{port.inst.name}: fmi2GetReal (outputs)", port.get)
                for port, pick in picks:
                    _timed(parts, f"{port.inst.name}: fmi2SetReal (inputs)", port.set, [values[i] for i in pick])
                for name, do_step in steps:
                    _timed(parts, f"{name}: fmi2DoStep", do_step, t, step)

            for k in range(settle):
                full_step(k * step, {})
            t0 = BREAKDOWN_CLOCK()
            for k in range(settle, settle + n):
                full_step(k * step, fmu)
            fmu = {"whole step": BREAKDOWN_CLOCK() - t0, **fmu}
            record = _record_parts(system, inst, n, (settle + n) * step)
            plant = inst["plant"]
            probe = _ports([("plant", "wheel[1].rate")], inst)[0][0]
            floor["fmi2GetReal of 1 output (loader's fast path)"] = _us_per_call(probe.get, n)
            integer = plant.fmu.getInteger, [plant.vr("contact_points_per_wheel")]
            floor["fmi2GetInteger of 1 (pythonfmu, into Python)"] = _us_per_call(lambda: integer[0](integer[1]), n)
            floor["a bare ctypes call into C"] = _us_per_call(_ctypes_call(), n)
        finally:
            for i in inst.values():
                i.close()
    return ({k: v / n * 1e6 for k, v in fmu.items()}, _core_parts(c, inputs, n, settle), floor, record)


def _record_parts(system, inst, n, t) -> dict:
    """µs per results row the master records (:func:`harness.cosim.loop.record_row`, written by
    ``master._RowWriter``), after a step: one fmi2GetReal of every Real output of each component
    (the plant computes its outputs there, once per step: the loader's lazy outputs), each of
    ``n`` rows after a step of its own, the first from ``t`` (s); then the rows' formatting as
    the writer makes it, one chunk a call (:class:`harness.cosim.rows.RowFormatter`), and, in
    parentheses, by Python's ``%`` (what it cost before)."""
    ports = [(name, _RealPort(i, [v.valueReference for v in i.md.modelVariables
                                   if v.causality == "output" and v.type == "Real"]))
             for name, i in inst.items()]
    steps = [_RawCalls(inst[comp.name]).do_step for comp in system.components]
    n_columns = 1 + len(system.inputs) + sum(port.n for _, port in ports)
    parts, table = {}, []
    for _ in range(n):
        for do_step in steps:
            do_step(t, system.step)
        t += system.step
        row = [t, *([0.0] * len(system.inputs))]
        for name, port in ports:
            row += _timed(parts, f"{name}: fmi2GetReal (every output, {port.n})", port.get)
        table.append(row)
    table = np.array(table)
    formatter = rows.RowFormatter(n_columns)  # as master._RowWriter: a chunk of rows a call
    _timed(parts, f"rows formatted ({n_columns} numbers, compiled)", formatter.text, table)
    python = {}
    _timed(python, "%", lambda: "".join([formatter.row_format % tuple(r) for r in table.tolist()]))
    out = {k: v / n * 1e6 for k, v in parts.items()}
    out["(the same rows formatted by Python's %)"] = python["%"] / n * 1e6  # before harness.cosim.rows
    return out


def _core_parts(c, inputs, n, settle) -> dict:
    """µs per step of the same work in ssmm_core, timed inside complete steps as the FMUs': the
    in-place entry points a Python user would call (``ArmPid.output`` / ``advance``,
    ``advance`` of the drivetrain, ``Simulator.advance``) and the plant's outputs the master
    reads every step (the wheel rates, the arm angles and rates). The loop is held as the
    co-simulation (and :func:`harness.cosim.core_run.run_core`) holds it: every component sees
    the plant at the step's start, and the plant holds over a step the drivetrain's torques of
    the step before (the drive predicts the wheels under them), each PID's output on the arm
    state it was last given."""
    sim, drive, step = c.sim, c.drive, c.system.step
    n_wheels = len(sim.model.wheel_bodies)
    tau = np.zeros(sim.model.n_joints)
    drive_in = np.zeros(3 + n_wheels)
    drive_in[:3] = [float(inputs[k][0]) for k in ("joystick.accelerator", "joystick.linear", "joystick.turn")]
    m = machines.load(None)  # core_components' default machine
    references = [float(inputs["arm.reference"][0]) if j == 1 else
                  float(c.system.component(m.pid_name(j)).parameters["reference"]) for j in m.arm_joints]
    wheel_rates = [sim.layout.joint_rate(b) for b in sim.model.wheel_bodies]
    arms = [sim.model.arm_bodies[j - 1] for j in m.arm_joints]
    read = np.array(wheel_rates + [i for b in arms for i in (sim.layout.joint(b), sim.layout.joint_rate(b))])
    drive_state, torques = np.array(c.drive_state, dtype=float), np.zeros(n_wheels)
    torques[:] = drive.torques(drive_state)
    # per PID: controller, state, inputs (reference, the arm state last given), torque's slot
    pids = [(pid, np.array(state, dtype=float), np.array([ref, *sim.y[read[n_wheels + 2 * j:][:2]]]), b - 1)
            for j, ((pid, state), ref, b) in enumerate(zip(c.pids, references, arms))]
    seen = np.zeros(len(read))

    def plant_outputs():
        seen[:] = sim.y[read]

    def pid_step():
        for j, (pid, state, pid_in, slot) in enumerate(pids):
            tau[slot] = pid.output(state, pid_in)  # on the arm state of the step before
            pid_in[1:] = seen[n_wheels + 2 * j:][:2]
            pid.advance(state, pid_in, step)

    def drive_step():
        tau[:n_wheels] = torques  # the last step's outputs: held over this one
        drive_in[3:] = seen[:n_wheels]
        drive.advance(drive_state, drive_in, step, torques)

    def full_step(parts):
        _timed(parts, "plant: outputs read (state)", plant_outputs)
        _timed(parts, "pid: output + advance", pid_step)
        _timed(parts, "drivetrain: advance", drive_step)
        _timed(parts, "plant: advance", sim.advance, step, tau)

    for _ in range(settle):
        full_step({})
    parts = {}
    t0 = BREAKDOWN_CLOCK()
    for _ in range(n):
        full_step(parts)
    return {k: v / n * 1e6 for k, v in {"whole step": BREAKDOWN_CLOCK() - t0, **parts}.items()}


@functools.lru_cache(maxsize=None)
def _compiled_timers():
    """do_steps: a numba loop of n fmi2DoStep calls through an FMU's function address (status
    OR-ed)."""
    from numba import njit

    @njit
    def do_steps(fn, component, t0, h, n):
        status = 0
        for k in range(n):
            status |= loop._fmi2_do_step(fn, component, t0 + k * h, h)  # from the FMU's current time
        return status
    return do_steps


@functools.lru_cache(maxsize=None)
def advance_timer(integrator: str):
    """A numba loop of n calls of ``integrator``'s advance kernel (what ``Simulator.advance``
    calls, ``Simulator.INTEGRATORS``) on a Simulator's buffers, the status OR-ed:
    ``advance_steps(fb, ib, planes, y, h, n)``."""
    from numba import njit

    kernel = Simulator.INTEGRATORS[integrator][0]

    @njit
    def advance_steps(fb, ib, planes, y, h, n):
        status = 0
        for _ in range(n):
            status |= kernel(fb, ib, planes, y, h)
        return status
    return advance_steps


def compiled_plant_step(scenario, fmu_dir, contact_points=32, n=2000, repeat=3):
    """µs per plant step from compiled code, best of ``repeat`` (interleaved): the plant FMU's
    fmi2DoStep through its address (what the master's loop calls: the native loader, its fast
    path and the compiled step) and the plant integrator's advance kernel on a Simulator of the
    same system (``Simulator.advance`` without Python, :func:`advance_timer`), both ``n``
    steps of the scenario's step from the initial state with the inputs at their start values
    (no torque: the machine settles), and whether both ended in the same state (base position,
    arm angle)."""
    from harness.cosim.master import Instance

    do_steps = _compiled_timers()
    fmu_us, core_us, same = [], [], True
    for _ in range(repeat):
        c = core_run.core_components(scenario, contact_points)
        comp, step = c.system.component("plant"), c.system.step
        with tempfile.TemporaryDirectory(prefix="ssmm_bench_") as unzip:
            plant = Instance(comp, fmu_dir, Path(unzip), 0.0, 1e9)
            try:
                component, fn = plant.addresses[:2]
                do_steps(fn, component, 0.0, step, 1)  # compiles, and the first step
                t0 = BREAKDOWN_CLOCK()
                status = do_steps(fn, component, step, step, n - 1)
                fmu_us.append((BREAKDOWN_CLOCK() - t0) / (n - 1) * 1e6)
                names = ["base.position.x", "base.position.z", "arm[1].angle"]
                ends = plant.fmu.getReal([plant.vr(v) for v in names])
            finally:
                plant.close()
        sim = c.sim
        fb, ib = sim.native_buffers()
        advance_steps = advance_timer(sim.integrator)
        advance_steps(fb, ib, sim.terrain.kernel_terrain, sim.y, step, 1)
        t0 = BREAKDOWN_CLOCK()
        status |= advance_steps(fb, ib, sim.terrain.kernel_terrain, sim.y, step, n - 1)
        core_us.append((BREAKDOWN_CLOCK() - t0) / (n - 1) * 1e6)
        outputs = dict(zip(c.outputs.names, c.outputs.values()))
        same &= status == 0 and ends == [outputs[v] for v in names]
    return min(fmu_us), min(core_us), same


def drive_internal_steps(drive, step) -> int:
    """Internal steps of a hydrostatic drive's loop in a communication step of ``step`` s."""
    from ssmm_core.components.drivetrain import hydrostatic

    return hydrostatic.internal_steps(step, drive.internal_step, hydrostatic.LOOP_STEP_MARGIN * drive.loop_step_limit)


def compiled_controller_steps(scenario, fmu_dir, contact_points=32, n=2000, repeat=3) -> dict:
    """µs per fmi2DoStep of the drivetrain and the PID FMUs through their addresses (as the
    master's loop calls them), best of ``repeat`` runs of ``n`` steps, the joystick at the
    scenario's mid-time values (the drive's loop runs its internal steps whatever its inputs)."""
    from harness.cosim.master import Instance

    do_steps = _compiled_timers()
    c = core_run.core_components(scenario, contact_points)
    step, mid = c.system.step, scenario.inputs_on(np.array([scenario.duration / 2]))
    out = {}
    with tempfile.TemporaryDirectory(prefix="ssmm_bench_") as unzip:
        for comp in c.system.components:
            if comp.name == "plant":
                continue
            inst = Instance(comp, fmu_dir, Path(unzip), 0.0, 1e9)
            try:
                for name, (_, targets) in c.system.inputs.items():
                    for target, var in targets:
                        if target == comp.name:
                            inst.set_value(var, float(mid[name][0]))
                component, fn = inst.addresses[:2]
                do_steps(fn, component, 0.0, step, 1)
                times = []
                for k in range(repeat):
                    t0 = BREAKDOWN_CLOCK()
                    do_steps(fn, component, step * (1 + k * n), step, n)
                    times.append((BREAKDOWN_CLOCK() - t0) / n * 1e6)
                out[comp.name] = min(times)
            finally:
                inst.close()
    return out


@functools.lru_cache(maxsize=None)
def _loop_timer():
    """A copy of :func:`harness.cosim.loop.run_steps` (the same calls in the same order, the
    settling at t = 0 left to the master's own) that writes the cycle counter's ticks of each
    part of step k into ``ticks[k]`` (:data:`LOOP_PARTS`; the record's gets per component
    from column 5 on)."""
    from llvmlite import ir
    from numba import njit, types
    from numba.extending import intrinsic

    @intrinsic
    def cycles(typingctx):
        def codegen(context, builder, sig, args):
            fn = builder.module.declare_intrinsic("llvm.readcyclecounter", fnty=ir.FunctionType(ir.IntType(64), []))
            return builder.call(fn, [])
        return types.int64(), codegen

    @njit
    def now():
        return cycles()

    @njit
    def timed_steps(k0, k1, step, every, times, inputs, changed, fns, ports, addr, val, last, has_last, feeds,
                    feed_col, sources, conn_src, targets, target_pick, recorded, record_src, conn, row, err, ticks):
        for k in range(k0, k1):
            t0 = cycles()
            if changed[k]:
                for p in feeds:
                    s, n = ports[p, 1], ports[p, 2]
                    for j in range(s, s + n):
                        val[j] = inputs[k, feed_col[j]]
                    loop._set_port(fns, ports, addr, val, last, has_last, p)
            loop._exchange(fns, ports, addr, val, last, has_last, sources, conn_src, targets, target_pick, conn,
                           err, k)
            t1 = cycles()
            ticks[k, 1] = t1 - t0
            for c in range(fns.shape[0]):
                loop._fmi2_do_step(fns[c, 1], fns[c, 0], times[k], step)
                t2 = cycles()
                ticks[k, 5 + 2 * c] = t2 - t1
                t1 = t2
            if (k + 1) % every == 0:
                for p in recorded:  # record_row's gets, each timed
                    loop._port_call(fns, ports, addr, p, 2)
                    t2 = cycles()
                    ticks[k, 6 + 2 * ports[p, 0]] += t2 - t1
                    t1 = t2
                loop.record_row(fns, ports, addr, val, recorded[:0], record_src, times, inputs, k + 1, row, err)
            t2 = cycles()
            ticks[k, 2] = t2 - t1
            ticks[k, 0] = t2 - t0
        return now()
    return now, timed_steps


#: the parts of :func:`loop_parts`, in the columns of its ticks (then, per component c, its
#: fmi2DoStep in column 5 + 2c and its outputs' fmi2GetReal for the row in 6 + 2c)
LOOP_PARTS = ("whole step", "exchange (inputs' and connections' get/set)", "the row's copy, the loop's own work")


def _run_arrays(system, scenario):
    """(steps, record every, times, inputs, changed) of a run, as ``master.run_system`` makes them."""
    from harness.cosim import master

    n_steps = int(round(scenario.duration / system.step))
    every = master.record_plan(system.step, scenario.record_interval)[0]
    times = np.arange(n_steps + 1) * system.step
    table = scenario.inputs_on(times)
    inputs = np.ascontiguousarray(np.column_stack([table[name] for name in system.inputs]), dtype=float)
    changed = np.ones(n_steps + 1, dtype=np.uint8)
    changed[1:] = np.any(inputs[1:] != inputs[:-1], axis=1)  # NaN != NaN: always set
    return n_steps, every, times, inputs, changed


def loop_parts(scenario, fmu_dir, contact_points=32) -> dict:
    """Median µs per communication step of each part of the master's compiled loop over a whole
    run of ``scenario`` (the FMUs of ``fmu_dir``, the ports and rows of ``ssmm run``): the
    exchange, each component's fmi2DoStep, each one's fmi2GetReal of its recorded outputs (the
    plant computes its outputs there), the rest. Wall time by the cycle counter (scaled by
    ``time.perf_counter`` over the run); the median keeps a busy machine's preemptions out."""
    from harness.cosim import master

    now, timed_steps = _loop_timer()
    with tempfile.TemporaryDirectory(prefix="ssmm_bench_") as unzip:
        system = experiment.system_for(scenario, Path(unzip) / "run", contact_points, None, None)
        inst = {c.name: master.Instance(c, fmu_dir, Path(unzip), 0.0, scenario.duration) for c in system.components}
        try:
            plan, _, header = master._plan(system, inst)
            n_steps, every, times, inputs, changed = _run_arrays(system, scenario)
            rows = np.zeros((2, len(header)))
            arrays = plan.port_arrays()
            loop.run_steps(0, 1, system.step, every, len(system.components), times, inputs, changed, *arrays, rows,
                           plan.err)  # the settling and the first step, as the master makes them
            ticks = np.zeros((n_steps, 5 + 2 * len(system.components)), dtype=np.int64)
            timed_steps(1, 1, system.step, every, times, inputs, changed, *arrays[:-1], rows[1], plan.err, ticks)
            t0, c0 = time.perf_counter(), now()
            c1 = timed_steps(1, n_steps, system.step, every, times, inputs, changed, *arrays[:-1], rows[1], plan.err,
                             ticks)
            us_per_tick = (time.perf_counter() - t0) / (c1 - c0) * 1e6
            if plan.err[0]:
                raise RuntimeError(f"the timed loop stopped at step {plan.err[3]} ({loop.CALL_NAMES[plan.err[0]]})")
        finally:
            for i in inst.values():
                i.close()
    median = np.median(ticks[1:], axis=0) * us_per_tick
    parts = {LOOP_PARTS[0]: median[0], LOOP_PARTS[1]: median[1]}
    for c, comp in enumerate(system.components):
        parts[f"{comp.name}: fmi2DoStep"] = median[5 + 2 * c]
    for c, comp in enumerate(system.components):
        parts[f"{comp.name}: fmi2GetReal of the row's outputs"] = median[6 + 2 * c]
    parts[LOOP_PARTS[2]] = median[2]
    return parts


#: communication steps (s) of ``ssmm bench --breakdown`` without ``--step``
BREAKDOWN_STEPS = (1e-3, 1e-2)


def print_breakdown(scenario, fmu_dir, contact_points=32, n=2000):
    """Print :func:`breakdown`, :func:`compiled_plant_step`, :func:`compiled_controller_steps`
    and :func:`loop_parts` at the scenario's step (and plant integrator), ``n`` steps timed of
    each."""
    fmu, core, floor, record = breakdown(scenario, fmu_dir, contact_points, n=n)
    sim = core_run.core_components(scenario, contact_points).sim
    print(f"where a {1e3 * scenario.step:g} ms communication step goes ({scenario.name}, {contact_points} contact "
          f"points per wheel, the plant on {sim.integrator} at {1e3 * sim.h:g} ms, cruising), µs per step, each "
          "part timed inside complete steps:")
    for title, parts in (("three-FMU co-simulation stepped from Python (one ctypes call per fmi2 call)", fmu),
                         ("ssmm_core alone stepped from Python, the same work", core)):
        print(f"  {title}:")
        for what, us in parts.items():
            print(f"    {what:<44} {us:8.1f}")
        print(f"    {'(timers and loop: whole step - parts)':<44} {parts['whole step'] - sum(list(parts.values())[1:]):8.1f}")
    print(f"  FMI layer from Python: {fmu['whole step'] - core['whole step']:+.1f} µs a step "
          f"({100 * (fmu['whole step'] / core['whole step'] - 1):+.0f} %)")
    from harness.cosim.master import record_plan

    every = record_plan(scenario.step, scenario.record_interval)[0]
    print(f"  a results row (recorded every {f'{every} steps' if every > 1 else 'step'} at the scenario's "
          f"{scenario.record_interval * 1e3:g} ms record interval), µs per row:")
    for what, us in record.items():
        print(f"    {what:<44} {us:8.1f}")
    print(f"    {'per step, at that interval':<44} {sum(v for k, v in record.items() if k[0] != '(') / every:8.1f}")
    print("  the cost of one fmi2 call, by the path it takes:")
    for what, us in floor.items():
        print(f"    {what:<44} {us:8.1f}")
    fmu_us, core_us, same = compiled_plant_step(scenario, fmu_dir, contact_points, n=n)
    print("  from compiled code (the master's steps, harness.cosim.loop), settling from the initial state, "
          "best of 3:")
    print(f"    {'plant fmi2DoStep through its address':<44} {fmu_us:8.2f}")
    print(f"    {'the same step in ssmm_core (advance kernel)':<44} {core_us:8.2f}")
    print(f"    FMI layer of the plant step: {fmu_us - core_us:+.2f} µs ({100 * (fmu_us / core_us - 1):+.0f} %); "
          f"same end state: {'yes' if same else 'NO'}")
    controllers = compiled_controller_steps(scenario, fmu_dir, contact_points, n=n)
    drive = core_run.core_components(scenario, contact_points).drive
    loop_steps = (f", {drive_internal_steps(drive, scenario.step)} internal steps of its loop"
                  if hasattr(drive, "loop_step_limit") else "")
    for name, us in controllers.items():
        print(f"    {name + ' fmi2DoStep through its address':<44} {us:8.2f}{loop_steps if name == 'drivetrain' else ''}")
    parts = loop_parts(scenario, fmu_dir, contact_points)
    print(f"  the master's compiled loop over the whole run (what 'ssmm run' runs; wall time, median of the steps, "
          f"a row every {f'{every} steps' if every > 1 else 'step'}), µs per step:")
    for what, us in parts.items():
        print(f"    {what:<44} {us:8.2f}")
    formatted = next(v for k, v in record.items() if k.startswith("rows formatted"))
    rest = sum(controllers.values()) + formatted / every
    print(f"    besides the plant's step and outputs (the controllers' steps, the rows' formatting at the record "
          f"interval): {rest:.2f} µs, {rest / scenario.step * 1e-3:.2f} ms per simulated second")


#: s of steps a row of ``ssmm bench`` is run for at least (``--min-time``), in at most
#: :data:`MAX_REPEAT` runs: a best of three 10 ms runs swung by 1.6x on a shared machine
MIN_TIME, MAX_REPEAT = 0.25, 30


def more_runs(fmi_walls, core_walls, repeat, min_time) -> bool:
    """Whether a row of ``ssmm bench`` wants another pair of runs: fewer than ``repeat`` (at
    least 1), or, below :data:`MAX_REPEAT`, less than ``min_time`` s of steps in either's runs."""
    n = len(fmi_walls)
    if n < max(1, repeat):
        return True
    return n < MAX_REPEAT and min(sum(fmi_walls), sum(core_walls)) < min_time


def native_hosts(scenario, fmu_dir: Path, repeat=3, fmi=2):
    """[(host, wall s)]: the scenario exported as an SSP (``ssmm export-ssp``: the three FMUs and
    the signal FMU, default integrator) run by C++ masters, Ecos (``ecospy``) and OSP libcosim
    (``libcosimpy``), those installed; best of ``repeat`` after a warm-up run, set-up excluded."""
    hosts = []
    with tempfile.TemporaryDirectory(prefix="ssmm_bench_ssp_") as tmp:
        path = ssp.export_scenario_ssp(scenario, fmu_dir, Path(tmp) / f"{scenario.name}.ssp", 32)
        for name, run in (("Ecos (C++ master, SSP)", _ecos_run), ("OSP libcosim (C++ master, SSP)", _libcosim_run)):
            if fmi == 3 and run is _libcosim_run:
                continue  # libcosimpy 0.0.6 crashes (SIGSEGV) loading an FMI 3.0 FMU (docs/fmu-guide.md)
            try:
                walls = [run(path, scenario.duration, scenario.step) for _ in range(max(1, repeat) + 1)]
            except ImportError:
                continue
            hosts.append((name, min(walls[1:])))
    return hosts


def _ecos_run(path, duration, step):
    from ecospy import EcosSimulation

    sim = EcosSimulation(step_size=step, ssp_path=str(path))
    try:
        sim.init(parameter_set=ssp.PARAMETER_SET)
        t0 = time.perf_counter()
        sim.step_until(duration)
        return time.perf_counter() - t0
    finally:
        sim.terminate()
        sim.free()


def _libcosim_run(path, duration, step):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.ERROR)  # its debug log goes to the terminal
    execution = CosimExecution.from_ssp_file(str(path))  # the step from the archive's annotation
    t0 = time.perf_counter()
    execution.simulate_until(int(round(duration * 1e9)))
    return time.perf_counter() - t0


def fmu_folder(fmus, fmi=None):
    """(folder, FMI version) of the FMUs to bench: ``--fmus`` (None: the default folder, its
    ``fmi3/`` for ``--fmi 3``) and ``--fmi``, else the version of the plant FMU found there
    (its build manifest), else 2 -- so a folder of FMI 3.0 FMUs is benched, not rebuilt as 2.0."""
    import json
    import zipfile

    from harness.cosim.system import FMU_FILES
    from harness.fmu import build

    folder = Path(build.fmi_dir(experiment.DEFAULT_FMU_DIR, fmi or 2) if fmus is None else fmus)
    if fmi is None:
        try:
            with zipfile.ZipFile(folder / FMU_FILES["plant"]) as zf:
                fmi = int(json.loads(zf.read(f"resources/{build.MANIFEST}")).get("fmi", 2))
        except (OSError, KeyError, ValueError, zipfile.BadZipFile):
            fmi = 2  # missing or unreadable: built as FMI 2.0
    return folder, fmi


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("--scenario", default="straight", help="scenario to time (default: %(default)s)")
    p.add_argument("--fmus", help="folder of the FMUs, built there if missing or out of date "
                   f"(default: {experiment.DEFAULT_FMU_DIR}, its fmi3/ for --fmi 3)")
    p.add_argument("--fmi", type=int, choices=(2, 3),
                   help="FMI version of the FMUs (default: that of the FMUs in --fmus, else 2)")
    p.add_argument("--step", type=float, help="communication step in s (default 1 ms; with --breakdown: "
                                               f"{' and '.join(f'{h * 1e3:g}' for h in BREAKDOWN_STEPS)} ms)")
    p.add_argument("--repeat", type=int, default=3,
                   help="runs of each at least, interleaved; the best wall time of each is reported (default 3)")
    p.add_argument("--min-time", type=float, default=MIN_TIME,
                   help="s: more runs (up to %d) while a row's runs total less than this of steps (default "
                        "%%(default)g; a 10 ms step's run lasts ~10 ms, and one run of a busy machine's is "
                        "off by 2x)" % MAX_REPEAT)
    p.add_argument("--no-startup", action="store_true", help="skip the start-up measurement")
    p.add_argument("--integrators", nargs="*", metavar="SCENARIO",
                   help="only the integrator accuracy study (FMU-free), on these scenarios "
                        f"(default: {' '.join(THESIS_SCENARIOS)})")
    p.add_argument("--steps", nargs="*", metavar="SCENARIO",
                   help="only the communication-step convergence study, on these scenarios "
                        f"(default: {' '.join(CONVERGENCE_SCENARIOS)})")
    p.add_argument("--plant-integrator", choices=tuple(Simulator.INTEGRATORS), metavar="NAME",
                   help="with --steps: this plant integrator at internal (and communication) steps of "
                        f"{', '.join(f'{h * 1e3:g}' for h in INTEGRATOR_STEPS)} ms against the default one's "
                        f"{CONVERGENCE_STEPS[0] * 1e3:g} ms run; with --breakdown: the plant on it (at the "
                        "internal step of the bench's rows)")
    p.add_argument("--breakdown", action="store_true",
                   help="only where the µs of one communication step go, each FMU against ssmm_core alone")
    args = p.parse_args(argv)
    fmu_dir, fmi = fmu_folder(args.fmus, args.fmi)
    args.fmus = str(fmu_dir)
    if args.integrators is not None:
        integrator_study(args.integrators or THESIS_SCENARIOS)
        return
    if args.steps is not None:
        step_study(args.steps or CONVERGENCE_SCENARIOS, fmu_dir=Path(args.fmus), integrator=args.plant_integrator)
        return
    scenario = load_scenario(args.scenario)
    experiment.ensure_fmus(args.fmus, fmi=fmi)  # as 'ssmm run': build the FMUs that are missing
    if args.breakdown:
        for step in BREAKDOWN_STEPS if args.step is None else (args.step,):
            scenario.step = step
            if args.plant_integrator:
                set_bench_integrator(scenario, args.plant_integrator, step)
            print_breakdown(scenario, Path(args.fmus))
        return
    args.step = 1e-3 if args.step is None else args.step
    scenario.step = args.step
    print(f"{scenario.name}: FMI {fmi}.0 FMUs, {scenario.duration:g} s simulated, 32 contact points per wheel, "
          f"{args.step * 1e3:g} ms communication step, internal step 1 ms (implicit_euler: the communication step "
          f"up to {BENCH_INTERNAL_STEP['implicit_euler'] * 1e3:g} ms), best of {args.repeat} runs or more (up to "
          f"{MAX_REPEAT}, until a row's runs total {args.min_time:g} s of steps)")
    plant = dict(scenario.plant)
    for integrator in Simulator.INTEGRATORS:
        set_bench_integrator(scenario, integrator, args.step)
        fmi_walls, core_walls, core_cpus = [], [], []
        with tempfile.TemporaryDirectory() as tmp:
            experiment.run_scenario(scenario, tmp, args.fmus, 32, progress=False)  # warm-up (compile)
            while more_runs(fmi_walls, core_walls, args.repeat, args.min_time):  # interleaved: both see the same load
                fmi_walls.append(experiment.run_scenario(scenario, tmp, args.fmus, 32, progress=False).wall_time)
                extra = core_run.run_core(scenario, 32, step=args.step)[1]
                core_walls.append(extra["wall_time"])
                core_cpus.append(extra["cpu_time"])
        fmi_wall, core_wall = min(fmi_walls), min(core_walls)
        print(f"  {integrator:5s} three-FMU co-simulation: {fmi_wall:6.2f} s wall, "
              f"{scenario.duration / fmi_wall:5.1f}x real time (best of {len(fmi_walls)})")
        print(f"  {integrator:5s} ssmm_core alone:         {core_wall:6.2f} s wall, "
              f"{scenario.duration / core_wall:5.1f}x real time ({min(core_cpus):.3f} s CPU); FMI layer {100 * (fmi_wall / core_wall - 1):+.0f} % "
              "(co-simulation wall time over the core's, less one; both stepped from compiled loops)")
    scenario.plant.clear()
    scenario.plant.update(plant)
    for host, wall in native_hosts(scenario, Path(args.fmus), args.repeat, fmi):
        print(f"  {DEFAULT_INTEGRATOR:5s} {host}: {wall:6.2f} s wall, {scenario.duration / wall:5.1f}x real time")
    if not args.no_startup and fmi == 3:
        print("  start-up of the FMI 3.0 FMUs: see 'ssmm bench-start'")
    elif not args.no_startup:
        (cold, cold_step), (warm, warm_step) = startup(Path(args.fmus) / "SsmmDynamics.fmu")
        print(f"  dynamics FMU start-up, fresh process: cold cache {cold:.2f} s (+ first step {cold_step:.2f} s), "
              f"warm cache {warm:.2f} s (+ first step {warm_step:.3f} s)")


if __name__ == "__main__":
    main()
