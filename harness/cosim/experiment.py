"""From a scenario to a configured system and a run (the ``ssmm run`` command)."""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from ssmm_core import dynamics
from ssmm_core.contact import terrain_text
from ssmm_core.model import cat262c, load_parameters

from harness.fmu import build
from harness.cosim.master import RunResult, run_system
from harness.cosim.system import FMU_FILES, System, ssmm_system
from harness.scenarios import Scenario, ScenarioError, check_scenario, set_value

DEFAULT_FMU_DIR = build.default_fmu_dir()
DEFAULT_CONTACT_POINTS = 32  # per wheel, the plant FMU's default (ssmm_core.plant.PlantParameters)


def arm_holding_torque(load_mass=0.0, arm_angle=None) -> float:
    """Static torque (N m) that holds the arm of a Cat 262C at rest on level ground (RNEA):
    the PID's bumpless start, so the arm does not drop while the integral builds up."""
    model = cat262c(load_mass=load_mass)
    q = model.q0.copy()
    if arm_angle is not None:
        q[-1] = arm_angle
    _, tau = dynamics.inverse_dynamics(model, model.x0, q, np.zeros(model.n_joints), np.zeros(6),
                                       np.zeros(model.n_joints))
    return float(tau[-1])


#: named configurations of the machine (``[configurations.*]`` of the parameter file):
#: name -> {component: {FMU parameter: value}}; "default" is the parameter file itself
CONFIGURATIONS = {"default": {}, **load_parameters().get("configurations", {})}


def with_configuration(scenario: Scenario, name: str) -> Scenario:
    """A copy of the scenario under a named configuration: its overrides fill the component
    tables where the scenario sets nothing (the scenario's own values win); ScenarioError
    listing the names for an unknown one."""
    if name not in CONFIGURATIONS:
        raise ScenarioError(f"--configuration: unknown configuration {name!r}; one of {', '.join(CONFIGURATIONS)}")
    out = dataclasses.replace(scenario, plant=dict(scenario.plant), pid=dict(scenario.pid),
                              drivetrain=dict(scenario.drivetrain), where=dict(scenario.where))
    for component, values in CONFIGURATIONS[name].items():
        for variable, value in values.items():
            if variable not in getattr(out, component):
                set_value(out, f"{component}.{variable}", value, f"configuration {name}")
    return out


def ensure_fmus(fmu_dir=DEFAULT_FMU_DIR, rebuild=False):
    """Build the FMUs into ``fmu_dir`` if one is missing or out of date (built from other sources
    than these: an edit, a pull), saying which and why; all of them with ``rebuild``."""
    fmu_dir = Path(fmu_dir)
    reasons = {"all": "--rebuild"} if rebuild else build.outdated(fmu_dir, FMU_FILES.values())
    if reasons:
        why = "; ".join(f"{name}: {reason}" for name, reason in reasons.items())
        print(f"building the FMUs into {fmu_dir} ({why}) ...", file=sys.stderr)
        build.build_all(fmu_dir)


def system_for(scenario: Scenario, out_dir, contact_points=None, step=None) -> System:
    """The SSMM system configured for a scenario (load, terrain, arm start, overrides);
    ``contact_points`` and ``step`` (a command line's) win over the scenario's."""
    plant = {"load_mass": scenario.load_mass, "initial.arm[1].angle": scenario.arm_reference}
    if scenario.terrain_planes:  # as text: the system (and an SSP of it) needs no file
        plant["terrain"] = terrain_text(scenario.terrain_planes)
    plant.update(scenario.plant)
    if contact_points is not None:
        plant["contact_points_per_wheel"] = int(contact_points)
    pid = {"load_mass": scenario.load_mass,
           "initial_torque": arm_holding_torque(scenario.load_mass, scenario.arm_reference)}
    pid.update(scenario.pid)
    return ssmm_system(plant, dict(scenario.drivetrain), pid, step or scenario.step)


#: files of a run folder that a new run replaces: a failed or interrupted run must not leave
#: an earlier run's run.json or report claiming success next to its results.csv
STALE = ("run.json", "report.html", "results.csv", "terrain.toml")  # terrain.toml: earlier versions


def run_scenario(scenario: Scenario, out_dir, fmu_dir=DEFAULT_FMU_DIR, contact_points=None,
                 step=None, progress=True, invocation=None) -> RunResult:
    """Run one scenario through the three-FMU co-simulation into ``out_dir``. The values are
    checked first (:func:`harness.scenarios.check_scenario`, ScenarioError before anything runs);
    the progress label names the contact points per wheel. KeyboardInterrupt (Ctrl-C) stops the
    run at the next communication point (:class:`harness.cosim.master.Interrupted`)."""
    checked = dataclasses.replace(scenario, plant=dict(scenario.plant), where=dict(scenario.where))
    if contact_points is not None:
        set_value(checked, "plant.contact_points_per_wheel", contact_points, "contact_points")
    if step is not None:
        set_value(checked, "step", step, "step")
    check_scenario(checked)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in STALE:
        (out_dir / name).unlink(missing_ok=True)
    system = system_for(scenario, out_dir, contact_points, step)
    if scenario.text or scenario.source:
        (out_dir / "scenario.toml").write_text(scenario.text or Path(scenario.source).read_text(encoding="utf-8"), encoding="utf-8")
    n_cp = system.component("plant").parameters.get("contact_points_per_wheel", DEFAULT_CONTACT_POINTS)
    invocation = {"contact_points": contact_points, "step": step, **(invocation or {})}
    return run_system(system, scenario, fmu_dir, out_dir, progress=progress,
                      label=f"{scenario.name} ({n_cp} contact points/wheel)", invocation=invocation)
