"""A scenario run with ``ssmm_core`` alone: the same drivetrain, PID and plant, the same
communication step and Jacobi update order as the FMU master (each controller sees the plant
one communication step late, exactly as there), without the FMI layer.

Used as the speed baseline of the co-simulation (``ssmm bench``) and to record what
the FMUs do not output (per-contact-point normal forces, fig. 4.8). The steps run in one
compiled loop over the components' compiled steps (:mod:`harness.cosim.core_loop`); with
``record_contacts`` (the contact forces read at each record) from Python, the same results to
the bit.
"""
from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from ssmm_core.components import arm_pid, drivetrain, plant
from ssmm_core.parsers import machine as machines
from ssmm_core.engine.simulator import DivergenceError, Simulator

from harness.cosim import core_loop
from harness.cosim.experiment import scenario_terrain, system_for
from harness.cosim.system import System
from harness.scenarios import Scenario


#: the integrators whose advance kernel is loaded before the compiled step that calls it: the
#: plant FMU's ``KERNEL_FIRST`` (fmu_src/ssmm_dynamics.py; ``tests/test_core_loop.py`` keeps the two equal)
KERNEL_FIRST = ("euler",)


@dataclasses.dataclass
class CoreComponents:
    """The components of a scenario's system as ``ssmm_core`` objects: the plant's Simulator
    and output evaluator, the drivetrain and the arm PID with their initial states (``pid``,
    ``pid_state``: arm joint 1's; ``pids``: (ArmPid, state) of every arm joint)."""

    system: System
    sim: Simulator
    outputs: plant.PlantOutputs
    drive: object  # drivetrain.Drivetrain or drivetrain.HydrostaticDrive
    drive_state: object
    pid: arm_pid.ArmPid
    pid_state: object
    start: object = None
    pids: tuple = ()


def core_components(scenario: Scenario, contact_points=None, step=None, machine=None) -> CoreComponents:
    """Build the system of the FMU run of ``machine`` (None: the default;
    :func:`harness.cosim.experiment.system_for`: the same parameter values, read by the same
    ``ssmm_core`` constructors the FMUs use, with the defaults of the machine's interface
    object), so every override of the scenario or the command line reaches both runs."""
    m = machines.load(machine)
    with tempfile.TemporaryDirectory(prefix="ssmm_core_run_") as tmp:
        system = system_for(scenario, tmp, contact_points, step, m)
        values = {c.name: dict(c.parameters) for c in system.components}
        # read in here: a heightfield's grid is a file in tmp
        terrain = plant.terrain_from_values(values["plant"]) or scenario_terrain(scenario)
    params = plant.parameters_from_values(values["plant"], m.model)
    sim, start = plant.build_plant(params, m.plant_machine(values["plant"]), terrain,
                                   plant.parse_start_state(values["plant"].get("start_state", "")))
    start = system.start if start is None else start  # the host's solve, handed on
    drive = m.drivetrain(values["drivetrain"])
    pids = tuple(arm_pid.pid_from_parameters(values[m.pid_name(j)], m.pid_parameters(1)) for j in m.arm_joints)
    return CoreComponents(system, sim, m.plant_outputs_of(sim), drive, drive.initial_state(), *pids[0], start, pids)


def run_core(scenario: Scenario, contact_points=None, step=None, record_contacts=False, machine=None):
    """Run the scenario in the core alone, without FMI: the components of
    :func:`core_components` (the plant, the drivetrain and arm-PID models the FMUs carry),
    stepped as the FMU run steps them.

    Parameters
    ----------
    scenario : Scenario
        The scenario (:func:`harness.scenarios.load_scenario`).
    contact_points : int, optional
        Contact points per wheel rim (None: the scenario's or the machine file's).
    step : float, optional
        The communication step (s; None: the scenario's).
    record_contacts : bool, optional
        Also record every wheel's contact normal forces (``extra["contact_normal"]``).
    machine : str or path-like, optional
        A shipped machine's name or a machine file (None: the default).

    Returns
    -------
    outputs : dict of str to ndarray
        "time" (s), the plant outputs under their column names in the FMU run's results.csv
        ("plant.base.position.x", ...) and "pid.torque" (N m, the torque applied over the step
        that starts at each record time; "pid<j>.torque" for a further arm joint j), each of
        shape (n_records,), at the scenario's record interval.
    extra : dict
        "wall_time" and "cpu_time" (s, of the steps: the process's CPU time) and, with ``record_contacts``, "contact_normal" of shape
        (n_records, n_wheels, N_cp + 1) in N, at the record times.

    Raises
    ------
    harness.cosim.master.Diverged
        A step of the plant diverged (its reason and last good state), as in the FMU run.
    """
    c = core_components(scenario, contact_points, step, machine)
    m = machines.load(machine)
    sim, outputs, drive, drive_state = c.sim, c.outputs, c.drive, c.drive_state
    step = c.system.step
    n_wheels = len(sim.model.wheel_bodies)
    wheel_rates = np.array([sim.layout.joint_rate(b) for b in sim.model.wheel_bodies])
    wheel_sets = [sim.model.contact_sets[f"wheel[{k}]"] for k in m.wheels]
    n_steps = int(round(scenario.duration / step))
    every = max(1, int(round(scenario.record_interval / step)))
    table = scenario.inputs_on(np.arange(n_steps) * step)
    u_rows = np.column_stack([table[n] for n in ("arm.reference", "joystick.accelerator", "joystick.linear",
                                                 "joystick.turn")])
    # each arm joint's PID: its controller, state (in place), input array, the arm state its
    # inputs hold (master: set at t = 0), its torque's index in tau and its recorded torques
    joints = []
    for j, (pid, pid_state) in zip(m.arm_joints, c.pids):
        arm = sim.model.arm_bodies[j - 1]
        q_index, qd_index = sim.layout.joint(arm), sim.layout.joint_rate(arm)
        reference = None if j == 1 else float(c.system.component(m.pid_name(j)).parameters["reference"])
        joints.append([pid, np.array(pid_state, dtype=float), np.zeros(3), q_index, qd_index, arm - 1,
                       reference, (sim.y[q_index], sim.y[qd_index]), []])
    drive_state = np.array(drive_state, dtype=float)
    t0, cpu0 = time.perf_counter(), time.process_time()
    if record_contacts:  # sim.contacts() at each record: the Python loop
        rows, contacts, times = _python_steps(sim, outputs, drive, drive_state, joints, u_rows, step, every,
                                              wheel_rates, n_steps, wheel_sets, n_wheels)
    else:
        rows, times = _compiled_steps(sim, outputs, drive, drive_state, joints, u_rows, step, every, wheel_rates,
                                      n_steps, n_wheels)
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    data = {"time": np.array(times), **dict(zip((f"plant.{n}" for n in outputs.names), np.array(rows).T))}
    # the last record time starts no step: its torque is the controller's output there, on the
    # inputs it was last given (as the master records it)
    for j, (pid, pid_state, _, _, _, _, fixed, seen, recorded) in zip(m.arm_joints, joints):
        recorded.append(pid.torque(pid_state, float(u_rows[-1][0]) if fixed is None else fixed, *seen))
        data[f"{m.pid_name(j)}.torque"] = np.array(recorded[:len(times)])
    extra = {"wall_time": wall, "cpu_time": cpu, "start": c.start}
    if record_contacts:
        extra["contact_normal"] = np.array(contacts)
    return data, extra


def _python_steps(sim, outputs, drive, drive_state, joints, u_rows, step, every, wheel_rates, n_steps, wheel_sets,
                  n_wheels):
    """The communication steps from Python (each component's in-place entry point, what the
    FMUs' compiled steps run), with each wheel's contact normal forces at the record times:
    (rows, contacts, times)."""
    rows, contacts, times = [outputs.values().copy()], [], [0.0]
    tau = np.zeros(sim.model.n_joints)
    u_rows = u_rows.tolist()
    torques, drive_in = drive.torques(drive_state).copy(), np.zeros(3 + n_wheels)
    for k in range(n_steps):
        reference, accelerator, linear, turn = u_rows[k]
        y = sim.y  # the state at t feeds the controllers (Jacobi, as the FMU master)
        tau[:n_wheels] = torques  # computed by the last step: held over this one
        for joint in joints:
            pid, pid_state, pid_in, q_index, qd_index, slot, fixed, seen, recorded = joint
            # the master reads the PID's direct-feedthrough torque before it passes the new arm
            # state on: the torque applied over [t, t + step] sees the arm at t - step (at t = 0
            # it settles)
            pid_in[0], pid_in[1], pid_in[2] = reference if fixed is None else fixed, *seen
            tau[slot] = pid.output(pid_state, pid_in)
            seen = joint[7] = (y[q_index], y[qd_index])
            pid_in[1], pid_in[2] = seen
            _check(pid.advance(pid_state, pid_in, step), arm_pid.status_message, k * step)
            if k % every == 0:
                recorded.append(tau[slot])
        drive_in[0], drive_in[1], drive_in[2] = accelerator, linear, turn
        drive_in[3:] = y[wheel_rates]
        _check(drive.advance(drive_state, drive_in, step, torques),
               lambda status: drivetrain.status_message(status, n_wheels), k * step)
        _advance_plant(sim, step, tau, k * step)
        if (k + 1) % every == 0:
            rows.append(outputs.values().copy())
            times.append((k + 1) * step)
            normal = sim.contacts().normal_force  # at the recorded state
            contacts.append([normal[idx] for idx in wheel_sets])
    return rows, contacts, times


def _compiled_steps(sim, outputs, drive, drive_state, joints, u_rows, step, every, wheel_rates, n_steps, n_wheels):
    """The communication steps as :func:`harness.cosim.core_loop.run_steps` (the components'
    compiled steps, the same kernels on the same buffers as :func:`_python_steps`): (rows,
    times); each joint's recorded torques and last seen arm state are left in ``joints``."""
    from ssmm_core.components import native_step
    slots = core_loop.Slots(sim.model.n_joints, n_wheels, len(joints))
    reals, stale, clock = np.zeros(slots.size), np.zeros(1, dtype=np.int32), np.array([sim.t])
    reals[slots.drive_out:slots.drive_out + n_wheels] = drive.torques(drive_state)
    none = np.zeros(0, dtype=np.int64)
    grid = sim.terrain.grid is not None
    plant_ctx = native_step.plant_context(sim, outputs, none, none, none, reals=reals, stale=stale, tau_slot=slots.tau,
                                          joint_slots=none, joint_y=none, terrain_slot=slots.terrain, plane=None,
                                          clock=clock)
    drive_ctx = native_step.drivetrain_context(drive, drive_state, reals, stale, slots.drive_in, slots.drive_out)
    pids, pid_ctxs = [], []
    for joint, pin in zip(joints, slots.pid_in):
        pid, pid_state, _, q_index, qd_index, slot, fixed, seen, _ = joint
        reals[pin:pin + 3] = 0.0 if fixed is None else fixed, *seen
        pid_ctxs.append(native_step.pid_context(pid, pid_state, reals, stale, pin, slots.tau + slot))
        pids.append([pin, slots.tau + slot, -1 if fixed is not None else 0, q_index, qd_index])
    _load_kernel_first(sim)
    fns = np.array([native_step.simulator_step(sim.integrator, grid).address, native_step.plant_outputs_refresh(grid).address,
                    drive.declaration.step_address, native_step.pid_step().address, native_step.pid_refresh().address],
                   dtype=np.int64)
    ctxs = core_loop.addresses(plant_ctx, drive_ctx, *pid_ctxs)
    n_rows = n_steps // every + 1
    rows, torques, err = np.empty((n_rows, len(outputs.names))), np.empty((n_rows, len(joints))), np.zeros(4, np.int64)
    rows[0] = outputs.values()
    inputs = np.ascontiguousarray(u_rows, dtype=float)
    done = core_loop.run_steps(n_steps, step, every, inputs, sim.y, reals, np.array(
        [slots.tau, slots.drive_in, slots.drive_out, n_wheels], dtype=np.int64), fns, ctxs,
        np.array(pids, dtype=np.int64).reshape(len(joints), 5), wheel_rates.astype(np.int64), outputs._out, rows,
        torques, err)
    sim.t = float(clock[0])
    if done < n_steps:
        _refused(sim, drive, drive_state, joints, reals, slots, err, step, n_wheels)
    for j, (joint, pin) in enumerate(zip(joints, slots.pid_in)):
        joint[7] = (float(reals[pin + 1]), float(reals[pin + 2]))
        joint[8] += torques[:(n_steps - 1) // every + 1, j].tolist()
    return rows, (np.arange(n_rows) * every * step).tolist()


def _load_kernel_first(sim):
    """Load the plant's advance kernel before its compiled step, for the integrators of
    :data:`KERNEL_FIRST`, as the plant FMU does: the step then runs the kernel's own code, not
    the cfunc's copy (docs/benchmarks.md, "The plant FMU's step"). One step on copies of the
    buffers: nothing of the plant changes."""
    if sim.integrator in KERNEL_FIRST:
        fb, ib = sim.native_buffers()
        sim._advance(fb.copy(), ib, sim.terrain.kernel_terrain, sim.y.copy(), sim.h)


def _refused(sim, drive, drive_state, joints, reals, slots, err, step, n_wheels):
    """Raise the error of the step ``err`` (:func:`harness.cosim.core_loop.run_steps`) says a
    component refused, by the Python call of :func:`_python_steps` (it refuses it the same way)."""
    which, index, status, k = (int(v) for v in err)
    if which == core_loop.PLANT:
        _advance_plant(sim, step, reals[slots.tau:slots.tau + sim.model.n_joints].copy(), k * step)
    elif which == core_loop.PID_TORQUE:  # a non-finite input: the PID's step refuses it too
        pid, pid_state, _, q_index, qd_index = joints[index][:5]
        pin = slots.pid_in[index]
        inputs = np.array([reals[pin], sim.y[q_index], sim.y[qd_index]])
        _check(pid.advance(pid_state.copy(), inputs, step), arm_pid.status_message, k * step)
    elif which == core_loop.PID_STEP:
        _check(status, arm_pid.status_message, k * step)
    elif which == core_loop.DRIVE:
        _check(status, lambda s: drivetrain.status_message(s, n_wheels), k * step)
    raise RuntimeError(f"t = {k * step:.4f} s: a compiled step refused the step (component {which}, status {status})")


def _advance_plant(sim, step, tau, t):
    """The plant's step from ``t``; a diverged one raises ``master.Diverged``, as the FMU run does."""
    try:
        sim.advance(step, tau)
    except DivergenceError as exc:
        from harness.cosim.master import diverged_or_failed
        raise diverged_or_failed("plant", str(exc), t, [str(exc)]) from None


def _check(status, message, t):
    """Raise ValueError for a refused controller step (a non-finite input: the scenario's)."""
    if status:
        raise ValueError(f"t = {t:.4f} s: {message(status)}")


def save_contacts(path: Path, data, extra):
    """Write the per-contact-point normal forces of a core run (``contact_points.npz``)."""
    np.savez_compressed(path, time=data["time"][1:], normal_force=extra["contact_normal"])
