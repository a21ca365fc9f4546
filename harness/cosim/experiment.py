"""From a scenario to a configured system and a run (the ``ssmm run`` command)."""
from __future__ import annotations

import dataclasses
import importlib
import json
import sys
from pathlib import Path

import numpy as np

from ssmm_core.parsers import machine as machines
from ssmm_core.components import plant as plant_core
from ssmm_core.engine import reference
from ssmm_core.engine.contact import Terrain, check_plane, terrain_text

from harness.fmu import build, bundled
from harness.cosim import folder, warm
from harness.cosim.master import RunResult, interrupts_deferred, run_system, write_json
from harness.cosim.system import FMU_FILES, System, ssmm_system
from harness.scenarios import Scenario, ScenarioError, apply_settling, check_scenario, scenario_heightfield, set_value

DEFAULT_FMU_DIR = build.default_fmu_dir()


def arm_holding_torques(load_mass=0.0, arm_angle=None, machine=None) -> list:
    """Static torques (N m, one per arm joint) that hold the arm of ``machine`` (None: the
    default) at rest on level ground (RNEA), its first joint at ``arm_angle``: the PIDs'
    bumpless start, so the arm does not drop while the integral builds up."""
    model = machines.load(machine).build(load_mass=load_mass)
    q = model.q0.copy()
    if arm_angle is not None:
        q[model.arm_bodies[0] - 1] = arm_angle
    _, tau = reference.inverse_dynamics(model, model.x0, q, np.zeros(model.n_joints), np.zeros(6),
                                       np.zeros(model.n_joints))
    return [float(tau[b - 1]) for b in model.arm_bodies]


def arm_holding_torque(load_mass=0.0, arm_angle=None, machine=None) -> float:
    """The static torque that holds the last arm joint at rest on level ground (RNEA; the
    Cat 262C's one joint): the last of :func:`arm_holding_torques`.

    Parameters
    ----------
    load_mass : float, optional
        The bucket load at the arm tip (kg).
    arm_angle : float, optional
        The first arm joint's angle (rad; None: the machine's initial angle).
    machine : str or path-like, optional
        A shipped machine's name or a machine file (None: the default).

    Returns
    -------
    float
        The torque (N m).
    """
    return arm_holding_torques(load_mass, arm_angle, machine)[-1]


def configurations(machine=None) -> dict:
    """Named configurations of a machine (``[configurations.*]`` of its file): name ->
    {component: {FMU parameter: value}}; "default" is the machine file itself."""
    return {"default": {}, **machines.load(machine).params.get("configurations", {})}


def with_configuration(scenario: Scenario, name: str, machine=None) -> Scenario:
    """A copy of the scenario under a named configuration of ``machine``: its overrides fill
    the component tables where the scenario sets nothing (the scenario's own values win);
    ScenarioError listing the names for an unknown one."""
    table = configurations(machine)
    if name not in table:
        raise ScenarioError(f"--configuration: unknown configuration {name!r}; one of {', '.join(table)}")
    out = dataclasses.replace(scenario, plant=dict(scenario.plant), pid=dict(scenario.pid),
                              drivetrain=dict(scenario.drivetrain), where=dict(scenario.where), machine=machine,
                              joint_pids={name: dict(values) for name, values in scenario.joint_pids.items()})
    for component, values in table[name].items():
        for variable, value in values.items():
            if variable not in getattr(out, component):
                set_value(out, f"{component}.{variable}", value, f"configuration {name}")
    return apply_settling(out)


def ensure_fmus(fmu_dir=None, rebuild=False, machine=None, fmi=2):
    """Build the FMI ``fmi`` FMUs of a machine if one is missing or out of date (built from other
    sources than these: an edit, a pull, another machine file), saying which and why on stderr.

    Parameters
    ----------
    fmu_dir : str or path-like, optional
        Their folder (None: the machine's, :func:`harness.fmu.build.default_fmu_dir`: the
        checkout's ``build/``, or the per-user cache for an installed package; its ``fmi3/``
        subfolder for FMI 3.0).
    rebuild : bool, optional
        Build all of them, whatever their state.
    machine : str or path-like, optional
        A shipped machine's name or a machine file (None: the default).
    fmi : int, optional
        The FMI version, 2 or 3.

    Returns
    -------
    Path
        The folder of the FMUs, up to date.
    """
    fmu_dir = Path(build.fmi_dir(build.default_fmu_dir(machine), fmi) if fmu_dir is None else fmu_dir)
    reasons = {"all": "--rebuild"} if rebuild else build.outdated(fmu_dir, FMU_FILES.values(), machine, fmi)
    if reasons:
        why = "; ".join(f"{name}: {reason}" for name, reason in reasons.items())
        print(f"building the FMUs into {fmu_dir} ({why}) ...", file=sys.stderr)
        build.build_all(fmu_dir, machine=machine, fmi=fmi, also=[warm.host_code_call(machine)])
    return fmu_dir


def scenario_terrain(scenario: Scenario) -> Terrain:
    """The scenario's terrain: its [[terrain.plane]] tables, else its one plane (normalised),
    with its heightfield over them if it has one."""
    if scenario.terrain_planes:
        terrain = Terrain.piecewise((scenario.terrain_planes[0][0], scenario.terrain_planes[0][1]),
                                    [(r, n, o) for n, o, r in scenario.terrain_planes[1:]])
    else:
        terrain = Terrain.flat(scenario.terrain_normal, scenario.terrain_offset, normalise=True)
    if scenario.terrain_heightfield:
        terrain = terrain.with_heightfield(scenario_heightfield(scenario.terrain_heightfield))
    return terrain


#: the file of a scenario's heightfield in the run folder (the grid the run drove on)
HEIGHTFIELD_FILE = "heightfield.npy"


def heightfield_terrain_text(scenario: Scenario, out_dir) -> str:
    """The plant's ``terrain`` text of a scenario with a heightfield: its planes (or one plane)
    and a [heightfield] table naming the grid, saved as ``out_dir/HEIGHTFIELD_FILE``."""
    grid = scenario_heightfield(scenario.terrain_heightfield)
    path = Path(out_dir) / HEIGHTFIELD_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    grid.save(path)
    planes = scenario.terrain_planes or [(*check_plane(scenario.terrain_normal, scenario.terrain_offset, normalise=True), None)]
    return terrain_text(planes, (path.resolve(), grid.cell, grid.origin))


def plant_start(plant_values: dict, terrain: Terrain, machine=None, core=None):
    """The :class:`ssmm_core.engine.equilibrium.Equilibrium` the plant FMU of ``machine`` with these
    parameter values starts from on ``terrain`` (the same solve its initialisation runs), or
    None for start = "given". ``core``: the ``ssmm_core`` package that solves it (None: this
    one); the plant FMU's own copy (:func:`harness.fmu.bundled.core`) solves it on the terrain
    the plant itself takes at its initialisation: its ``terrain`` parameter, else its terrain
    inputs' level ground z = 0 (:func:`system_for` sets the parameter for any other)."""
    m = machines.load(machine)
    plant = plant_core if core is None else importlib.import_module(f"{core.__name__}.components.plant")
    if core is not None:  # the same machine file's text, in that copy (parsed once there)
        m = importlib.import_module(f"{core.__name__}.parsers.machine").from_text(m.text, m.path)
        terrain = plant.terrain_from_inputs((0.0, 0.0, 1.0), 0.0)
    p = plant.parameters_from_values(plant_values, m.model)
    runs = m.plant_machine(plant_values)
    if plant.start_mode(p, runs) == "given":
        return None
    model = plant.build_model(p, runs)
    return plant.initial_conditions(p, model, runs, plant.terrain_from_values(plant_values) or terrain)[1]


def system_for(scenario: Scenario, out_dir, contact_points=None, step=None, machine=None, core=None) -> System:
    """The SSMM system of ``machine`` (None: the default) configured for a scenario (load,
    terrain, start, arm start, overrides); ``contact_points`` and ``step`` (a command line's)
    win over the scenario's. The scenario's arm reference is arm joint 1's; the PIDs of further
    joints hold them at their initial angles (their ``reference`` input's start value).

    The plant is given the terrain as its ``terrain`` parameter unless it is the default flat
    ground z = 0 (then the terrain inputs, equal to it, define it), so that the plant FMU solves
    its start on that terrain at initialisation, before the inputs of the first step arrive. The
    arm PID's bumpless start is the arm's holding torque in that start (level ground for the
    "given" start) for joint 1, and for a further joint its holding torque there; the
    drivetrain's, the wheels' holding torques of the equilibrium. ``core``: the ``ssmm_core``
    that solves the start (:func:`plant_start`; None: this one)."""
    m = machines.load(machine)
    first = f"initial.arm[{m.arm_joints[0]}].angle"
    plant = {"load_mass": scenario.load_mass, first: scenario.arm_reference,
             "initial.position.x": scenario.start_position[0], "initial.position.y": scenario.start_position[1],
             "initial.yaw": scenario.start_heading}
    if scenario.terrain_heightfield:  # the grid saved in the run folder, named by the text
        plant["terrain"] = heightfield_terrain_text(scenario, out_dir)
    elif scenario.terrain_planes:  # as text: the system (and an SSP of it) needs no file
        plant["terrain"] = terrain_text(scenario.terrain_planes)
    elif (tuple(scenario.terrain_normal), scenario.terrain_offset) != ((0.0, 0.0, 1.0), 0.0):
        normal, offset = check_plane(scenario.terrain_normal, scenario.terrain_offset, normalise=True)
        plant["terrain"] = terrain_text([(normal, offset, None)])
    plant.update(scenario.plant)
    if contact_points is not None:
        plant["contact_points_per_wheel"] = int(contact_points)
    start = plant_start(plant, scenario_terrain(scenario), m, core)
    holding = ([float(t) for t in start.arm_torques] if start is not None and start.found
               else arm_holding_torques(scenario.load_mass, scenario.arm_reference, m))
    initial = m.plant_parameters()
    pids = {}
    for j in m.arm_joints:
        pid = {"load_mass": scenario.load_mass, "initial_torque": holding[j - 1]}
        if j > 1:  # the FMU's defaults are joint 1's: this joint's gain rule and its reference
            pid.update({name: spec[1] for name, spec in m.pid_parameters(j).items()
                        if name not in ("load_mass", "initial_torque")})
            pid["reference"] = float(plant.get(f"initial.arm[{j}].angle", initial[f"initial.arm[{j}].angle"][1]))
        pid.update(scenario.pid if j == 1 else scenario.joint_pids.get(m.pid_name(j), {}))
        pids[m.pid_name(j)] = pid
    # the drive's bumpless start: it holds the wheels with the start's torques (the equilibrium's, or the
    # quasi-static state's beyond the limits)
    drive = {} if start is None else \
        {f"initial_torque[{k}]": _within_t_max(float(t), m) for k, t in enumerate(start.wheel_torques, 1)}
    drive.update(scenario.drivetrain)
    if start is not None:  # solved once, here: the plant FMU starts from it (and does not solve it again)
        plant.setdefault("start_state", plant_core.format_start_state(start.y))
    return dataclasses.replace(ssmm_system(plant, drive, pids, step or scenario.step, m), start=start)


def _within_t_max(torque, machine) -> float:
    """A wheel's holding torque (N m) clipped to the drive's +-t_max (a steep three-wheel stance
    asks one wheel for more than its motor gives; the drive then holds what it can)."""
    spec = machine.drivetrain_parameters().get("t_max")
    t_max = None if spec is None else spec[1]
    return torque if t_max is None else max(-float(t_max), min(float(t_max), torque))


def _plant_core(fmu_dir):
    """The plant FMU's own copy of the core (:mod:`harness.fmu.bundled`), which solves the start
    of a run of these FMUs (interpreted: nothing to compile); None without the FMU."""
    return bundled.core(Path(fmu_dir) / FMU_FILES["plant"])


def note_start(out_dir, system: System, scenario: Scenario):
    """Add the run's start (``initial_state``: the equilibrium solved, or why there is none) to
    ``out_dir/run.json`` and say on stderr when no equilibrium exists."""
    start = system.start if system.start is not None else \
        plant_start(dict(system.component("plant").parameters), scenario_terrain(scenario), system.machine)
    info = {"start": "given", "message": "the pose given, tyres undeflected (dropped onto the terrain)"} \
        if start is None else {"start": "equilibrium", **start.summary()}
    if start is not None and not start.found:
        print(f"{scenario.name}: warning: {start.message}", file=sys.stderr)
    path = Path(out_dir) / "run.json"
    if path.exists():
        meta = json.loads(path.read_text(encoding="utf-8"))
        meta["initial_state"] = info
        write_json(path, meta)
    return info


def run_scenario(scenario: Scenario, out_dir, fmu_dir=DEFAULT_FMU_DIR, contact_points=None,
                 step=None, progress=True, invocation=None, machine=None, force=True) -> RunResult:
    """Run one scenario through the three-FMU co-simulation (fmpy) into ``out_dir``: its
    ``results.csv``, ``run.json`` and ``scenario.toml``. The values are checked first
    (:func:`harness.scenarios.check_scenario`, ScenarioError before anything runs).
    KeyboardInterrupt (Ctrl-C) stops the run at the next communication point
    (:class:`harness.cosim.master.Interrupted`).

    Parameters
    ----------
    scenario : Scenario
        The scenario (:func:`harness.scenarios.load_scenario`); not changed.
    out_dir : str or path-like
        The run's folder. The run holds it (:func:`harness.cosim.folder.claim`): another run
        into it meanwhile is refused (FolderBusy).
    fmu_dir : str or path-like, optional
        The folder of the FMUs, built for the machine (:func:`ensure_fmus`; default: the
        default machine's).
    contact_points : int, optional
        Contact points per wheel rim (None: the scenario's or the machine file's).
    step : float or str, optional
        The communication step (s, or ``"value unit"``; None: the scenario's).
    progress : bool, optional
        A progress bar with its ETA on stderr (on a terminal only).
    invocation : dict, optional
        What the command line set (configuration, ...), recorded in run.json's provenance.
    machine : str or path-like, optional
        A shipped machine's name or a machine file (None: the scenario's, else the default).
    force : bool, optional
        Remove an earlier run's files in ``out_dir`` (the default of this function: the
        commands pass their ``--force``); False: refuse them (EarlierRun).

    Returns
    -------
    RunResult
        ``out_dir``, the ``csv`` path, ``wall_time`` (s), ``real_time_factor`` and ``steps``.
    """
    machine = scenario.machine if machine is None else machine
    checked = dataclasses.replace(scenario, plant=dict(scenario.plant), where=dict(scenario.where), machine=machine)
    if contact_points is not None:
        set_value(checked, "plant.contact_points_per_wheel", contact_points, "contact_points")
    if step is not None:
        set_value(checked, "step", step, "step")
    with interrupts_deferred():
        check_scenario(checked)
    out_dir = Path(out_dir)
    with folder.claim(out_dir, force):
        return _run_checked(scenario, out_dir, fmu_dir, contact_points, step, progress, invocation, machine)


def _run_checked(scenario, out_dir, fmu_dir, contact_points, step, progress, invocation, machine) -> RunResult:
    """:func:`run_scenario` of a checked scenario into a folder held for it."""
    with interrupts_deferred():  # numba's compiled code loads here
        system = system_for(scenario, out_dir, contact_points, step, machine, _plant_core(fmu_dir))
    if scenario.text or scenario.source:
        (out_dir / "scenario.toml").write_text(scenario.text or Path(scenario.source).read_text(encoding="utf-8"), encoding="utf-8")
    n_cp = system.component("plant").parameters.get("contact_points_per_wheel", machines.load(system.machine).contact_points)
    invocation = {"contact_points": contact_points, "step": step, "machine": system.machine, **(invocation or {})}
    try:
        return run_system(system, scenario, fmu_dir, out_dir, progress=progress,
                          label=f"{scenario.name} ({n_cp} contact points/wheel)", invocation=invocation)
    finally:  # also for a failed or interrupted run: run.json says how it started
        note_start(out_dir, system, scenario)
