"""The checks that involve several values of a scenario and its machine (:func:`check_scenario`)."""
from __future__ import annotations

import math
import tomllib

import numpy as np

from ssmm_core.parsers import machine as _machines
from ssmm_core.engine.contact_laws import LAWS as CONTACT_LAWS
from ssmm_core.engine.simulator import Simulator
from .schema import (COMPONENTS, INDEXED, MAX_CONTACT_POINTS, MAX_STEPS, MIN_STEP, ScenarioError, _indexed, _num,
                     check_value, component_values, joint_pid, parameter)


def min_contact_points(K: float, weight: float, radius: float, n_wheels: int = 4,
                       law: str = "hunt_crossley") -> tuple[int, float]:
    """Fewest rim points per wheel (and the static sinkage, m) for which the polygonal wheel
    still rolls like a wheel: between two points the hub drops by the polygon's sag
    R (1 - cos(pi/N)); that must not exceed the static sinkage of one rim point carrying a
    wheel's share F = weight / n_wheels under the contact law (the thesis's: d = (F/K)^(2/3),
    eq. 2.9 at rest), or the machine rocks from point to point instead of rolling (N = 3 sits on
    an edge, the base 0.26 m low, and does not move)."""
    sink = CONTACT_LAWS[law].sinkage(weight / n_wheels, K)
    if sink >= radius:
        return 3, sink
    return max(3, math.ceil(math.pi / math.acos(1.0 - sink / radius) - 1e-9)), sink


def _blame(scenario, *names) -> str:
    """Where the first of ``names`` given on the command line, else in the file, was set."""
    given = [scenario.where[n] for n in names if n in scenario.where]
    flags = [w for w in given if w.startswith("--")]
    return (flags or given or [str(scenario.source or "scenario")])[0]


def check_scenario(scenario) -> None:
    """The checks that involve several values of a scenario (with its command-line and sweep
    values set): the step within the duration and the record interval, the number of steps,
    the machine and terrain files, and enough contact points per wheel (:func:`min_contact_points`).

    Parameters
    ----------
    scenario : Scenario
        The scenario, every value set.

    Raises
    ------
    ScenarioError
        The first check that fails, naming where the offending value was given.
    """
    s = scenario

    def require(cond, names, message):
        if not cond:
            raise ScenarioError(f"{_blame(s, *names)}: {message}")

    require(s.step <= s.duration, ("step", "duration"),
            f"step must be in [{_num(MIN_STEP)}, {_num(s.duration)}] s (at most the duration), got {_num(s.step)} s")
    require(s.record_interval <= s.duration, ("record_interval", "duration"),
            f"record_interval must be at most the duration ({_num(s.duration)} s), got {_num(s.record_interval)} s")
    require(s.duration / s.step <= MAX_STEPS, ("step", "duration"),
            f"duration / step = {s.duration / s.step:.3g} communication steps; at most {MAX_STEPS:.0e} per run")
    for component in (*COMPONENTS, *s.joint_pids):  # again: a scenario may have been changed in code since
        for key, value in component_values(s, component).items():
            name = f"{component}.{key}"
            try:
                check_value(name, value, parameter(component, key, s.machine))
            except ValueError as exc:
                require(False, (name,), str(exc))
    machine = _machine(s, require)
    _check_indices(s, machine["machine"], require)
    n = s.plant.get("contact_points_per_wheel", machine["n_cp"])
    n_wheels, ground = machine["machine"].n_wheels, machine["ground"]
    n_min, sink = min_contact_points(ground.K, machine["weight"], machine["radius"], n_wheels, ground.law)
    drop = f", {1e3 * machine['radius'] * (1 - math.cos(math.pi / n)):.0f} mm at N = {n}" if n >= 3 else ""
    require(n_min <= n <= MAX_CONTACT_POINTS, ("plant.contact_points_per_wheel",),
            f"contact points per wheel must be in [{n_min}, {MAX_CONTACT_POINTS}], got {n}: a wheel of N rim "
            f"points is a polygon whose hub drops by R(1 - cos(pi/N)) between points (R = {machine['radius']:g} m"
            f"{drop}); below N = {n_min} that exceeds the static sinkage of the ground under one wheel "
            f"({1e3 * sink:.0f} mm: weight/{n_wheels} = {machine['weight'] / n_wheels:.0f} N on one point, "
            f"K = {ground.K:g} {CONTACT_LAWS[ground.law].constants[0].unit}, {ground.law} law), and the machine "
            "rocks from point to point instead of rolling"
            if n < n_min else f"contact points per wheel must be at most {MAX_CONTACT_POINTS} (the cost of a "
            f"step grows with N; the thesis uses 32-128), got {n}")
    _check_internal_step(s, machine, require)
    _check_arm_loops(s, machine, require)
    from ssmm_core.engine import contact

    for key, parse in (("terrain_file", contact.load_terrain), ("terrain", contact.parse_terrain)):
        if s.plant.get(key):
            try:
                parse(s.plant[key])
            except (OSError, ValueError, tomllib.TOMLDecodeError) as exc:
                require(False, (f"plant.{key}",), f"plant.{key}: {exc}")


def _check_internal_step(s, machine, require) -> None:
    """The plant's internal step within its integrator's limit for the scenario's ground (the
    tangential relaxation rate Kt/Dt, :class:`ssmm_core.engine.simulator.Simulator`): a step above it
    cannot run (the plant refuses it when it starts), so it is refused before anything runs."""
    from ssmm_core.components.plant import PlantParameters
    from ssmm_core.engine.simulator import DEFAULT_INTEGRATOR

    try:
        Simulator(machine["machine"].build(machine["n_cp"], machine["load_mass"], contact=machine["ground"]),
                  h=s.plant.get("internal_step", PlantParameters().step),
                  integrator=s.plant.get("integrator", DEFAULT_INTEGRATOR))
    except ValueError as exc:
        require(False, ("plant.internal_step", "plant.contact.Kt", "plant.contact.Dt"), f"plant.internal_step: {exc}")


#: the longest communication step allowed, as a fraction of the arm PID's sampled rate-loop bound
#: h_max(Kd): above h_max the rate feedback alone is unstable; the proportional and integral
#: terms bring the thesis PID's limit to about 0.87 h_max (docs/coupling.md, section 1)
ARM_STEP_FRACTION = 0.8


def sampled_step_limit(J: float, c: float, gain: float) -> float:
    """h_max (s): the longest step at which a rate feedback ``gain`` (N m s/rad), sampled one
    communication step late and held, keeps a joint of inertia ``J`` (kg m^2) and viscous
    friction ``c`` (N m s/rad) stable: -(J/c) ln(1 - c/gain), J/gain for c = 0 (docs/coupling.md)."""
    if gain <= 0.0:
        return math.inf
    return -J / c * math.log(1.0 - c / gain) if c > 0.0 else J / gain


def _check_arm_loops(s, machine, require) -> None:
    """The communication step within ARM_STEP_FRACTION of each arm PID's sampled bound, the arm's
    inertia about its joint (the links beyond it and the load, at the start's arm angle) with
    the plant's joint friction, and the PID's rate gain Kd + c (its gains as the run computes them)."""
    from ssmm_core.components import arm_pid
    from ssmm_core.engine.reference import mass_matrix

    m, model = machine["machine"], machine["model"]
    M = mass_matrix(model, model.q0)  # the numpy CRBA: a run's checks, before the FMUs build, compile nothing
    for j in m.arm_joints:
        values = {"load_mass": s.load_mass, **(s.pid if j == 1 else s.joint_pids.get(m.pid_name(j), {}))}
        try:
            ctrl, _ = arm_pid.pid_from_parameters(values, m.pid_parameters(j))
        except ValueError:
            continue  # said by the parameter checks
        body = model.arm_bodies[j - 1]
        J, c = float(M[6 + body - 1, 6 + body - 1]), float(model.joint_friction[body - 1])
        h_max = sampled_step_limit(J, c, ctrl.Kd + ctrl.c)
        require(s.step <= ARM_STEP_FRACTION * h_max, ("step",),
                f"step {_num(s.step)} s: arm joint {j}'s PID loop, sampled at the communication step, is unstable "
                f"there: its rate loop (Kd + c = {ctrl.Kd + ctrl.c:.4g} N m s/rad on J = {J:.4g} kg m^2, joint "
                f"friction {c:.4g} N m s/rad) is stable only below h_max = {h_max:.3g} s, and with its P and I "
                f"terms below about {ARM_STEP_FRACTION:g} h_max = {ARM_STEP_FRACTION * h_max:.3g} s "
                "(docs/coupling.md, section 1)")


def _check_indices(s, machine, require) -> None:
    """Every per-joint and per-wheel parameter (:data:`INDEXED`) and every further joint's PID
    table names a joint or wheel of the machine."""
    n_arm = machine.n_arm
    for component, values in s.joint_pids.items():
        for key in values:
            require(joint_pid(component) <= n_arm, (f"{component}.{key}",),
                    f"[{component}] is the PID of arm joint {joint_pid(component)}, but the machine "
                    f"{machine.name} has {n_arm} arm joint{'s' * (n_arm != 1)}")
    for component, (what, count) in INDEXED.items():
        n = getattr(machine, count)
        for key in getattr(s, component):
            index = (_indexed(component, key, s.machine) or (0,))[0]
            require(index <= n, (f"{component}.{key}",),
                    f"{component}.{key}: the machine {machine.name} has {n} {what}{'s' * (n != 1)} (1 to {n}), "
                    f"got {what} {index}")


def _machine(s, require) -> dict:
    """The scenario's machine (:class:`ssmm_core.parsers.machine.Machine`: plant.parameter_file, else the
    one it runs on, ``Scenario.machine``) with its weight (N, plus the load), wheel radius (m),
    ground (the ContactParams of the file and the scenario's contact parameters) and default
    contact points."""
    from ssmm_core.components.plant import contact_from_values

    try:
        m = _machines.load(s.plant.get("parameter_file") or s.machine)
    except (OSError, ValueError, KeyError, TypeError, tomllib.TOMLDecodeError) as exc:
        where = "plant.parameter_file" if s.plant.get("parameter_file") else "machine"
        require(False, ("plant.parameter_file",), f"{where}: not a usable machine file: {exc}")
    load_mass = s.plant.get("load_mass", s.load_mass)
    loaded = ("plant.load_mass", "load_mass")
    try:
        with np.errstate(all="ignore"):  # an absurd load overflows: said below, not as a warning
            model = m.build(m.contact_points, load_mass)
    except ValueError as exc:
        require(False, loaded, f"load mass {_num(load_mass)} kg: the machine cannot be built with it: {exc}")
    if load_mass:  # the unloaded machine was checked when its file was loaded
        problem = _machines.physics_problem(m.params, model)
        require(problem is None, loaded, f"load mass {_num(load_mass)} kg at the arm tip: "
                f"{problem[2] if problem else ''}")
    g = float(np.linalg.norm(m.params.get("gravity", (0.0, 0.0, -9.81))))
    return {"machine": m, "weight": model.total_mass * g, "radius": model.wheel_radius, "model": model,
            "load_mass": load_mass,
            "ground": contact_from_values(m.params["contact"], s.plant), "n_cp": m.contact_points}
