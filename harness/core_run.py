"""A scenario run with ``ssmm_core`` alone: the same drivetrain, PID and plant, the same
communication step and Jacobi update order as the FMU master, without the FMI layer.

Used as the speed baseline of the co-simulation (``python -m harness.bench``) and to record what
the FMUs do not output (per-contact-point normal forces, fig. 4.8).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ssmm_core import arm_pid, drivetrain, plant
from ssmm_core.contact import Terrain

from .experiment import arm_holding_torque
from .scenario import Scenario


def _terrain(scenario: Scenario) -> Terrain:
    if scenario.terrain_planes:
        default, *regions = scenario.terrain_planes
        return Terrain.piecewise(default[:2], [(r, n, o) for n, o, r in regions])
    return Terrain.flat(scenario.terrain_normal, scenario.terrain_offset, normalise=True)


def run_core(scenario: Scenario, contact_points=32, step=None, record_contacts=False):
    """Run the scenario; returns ``(outputs, extra)``: ``outputs`` maps "time", the plant
    output names and "pid.torque" (N m, the torque applied over the step that starts at each
    record time) to arrays at the record interval; ``extra`` holds "wall_time" (s) and, with
    ``record_contacts``, "contact_normal" (n_records, 4 wheels, N_cp + 1) in N."""
    step = step or scenario.step
    params = plant.PlantParameters(n_contact_points=contact_points, load_mass=scenario.load_mass,
                                   initial_arm_angles=(scenario.arm_reference,))
    for name, value in scenario.plant.items():  # FMU parameter names -> PlantParameters fields
        field = {"contact.K": "K", "contact.D": "D", "contact.mu": "mu", "contact.Kt": "Kt", "contact.Dt": "Dt",
                 "wheel.friction": "wheel_friction", "arm.friction": "arm_friction",
                 "internal_step": "step", "integrator": "integrator"}.get(name)
        if field is None:
            raise ValueError(f"core run: plant parameter {name!r} is not supported")
        setattr(params, field, value)
    sim = plant.build_simulator(params, _terrain(scenario))
    outputs = plant.PlantOutputs(sim)
    drive = drivetrain.Drivetrain()
    pid = arm_pid.ArmPid.from_thesis(load_mass=scenario.load_mass, **{
        k: v for k, v in scenario.pid.items() if k in ("dead_time", "arm_length", "arm_mass")})
    ramp = drive.initial_state()
    pid_state = pid.initial_state(arm_holding_torque(scenario.load_mass, scenario.arm_reference))
    wheel_sets = [sim.model.contact_sets[f"wheel[{k}]"] for k in range(1, 5)]
    n_steps = int(round(scenario.duration / step))
    every = max(1, int(round(scenario.record_interval / step)))
    rows, contacts, times = [outputs.values().copy()], [], [0.0]
    pid_torque = []
    tau = np.zeros(sim.model.n_joints)
    table = scenario.inputs_on(np.arange(n_steps) * step)
    u_rows = np.column_stack([table[n] for n in ("arm.reference", "joystick.accelerator", "joystick.linear",
                                                 "joystick.turn")]).tolist()
    arm = sim.model.arm_bodies[0] - 1
    q_index, qd_index = 13 + arm, 13 + sim.model.n_joints + arm
    t0 = time.perf_counter()
    for k in range(n_steps):
        reference, accelerator, linear, turn = u_rows[k]
        y = sim.y  # the state at t feeds the controllers (Jacobi, as the FMU master)
        tau[:4] = ramp
        tau[4], pid_state = pid.step(pid_state, reference, y[q_index], y[qd_index], step)
        if k % every == 0:
            pid_torque.append(tau[4])
        ramp = drive.step(ramp, accelerator, linear, turn, step)
        sim.advance(step, tau)
        if (k + 1) % every == 0:
            rows.append(outputs.values().copy())
            times.append((k + 1) * step)
            if record_contacts:
                contacts.append([sim._work.cp_normal[idx] for idx in wheel_sets])
    wall = time.perf_counter() - t0
    data = {"time": np.array(times), **dict(zip(outputs.names, np.array(rows).T))}
    # the last record time starts no step: its torque is the controller's output there
    pid_torque.append(pid.torque(pid_state, u_rows[-1][0], sim.y[q_index], sim.y[qd_index]))
    data["pid.torque"] = np.array(pid_torque[:len(times)])
    extra = {"wall_time": wall}
    if record_contacts:
        extra["contact_normal"] = np.array(contacts)
    return data, extra


def save_contacts(path: Path, data, extra):
    """Write the per-contact-point normal forces of a core run (``contact_points.npz``)."""
    np.savez_compressed(path, time=data["time"][1:], normal_force=extra["contact_normal"])
