"""From a scenario to a configured system and a run (the ``ssmm run`` command)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ssmm_core import dynamics
from ssmm_core.model import cat262c

from .master import RunResult, run_system
from .scenario import Scenario
from .system import System, ssmm_system

DEFAULT_FMU_DIR = Path(__file__).resolve().parents[1] / "build"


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


def write_terrain_file(planes, path: Path) -> Path:
    """Write scenario terrain planes in the format of ``ssmm_core.contact.load_terrain``."""
    lines = []
    for normal, offset, region in planes:
        lines += ["[[plane]]", f"normal = [{', '.join(repr(float(v)) for v in normal)}]", f"offset = {offset!r}"]
        if region is not None:
            lines.append(f"region = [{', '.join(repr(float(v)) for v in region)}]")
        lines.append("")
    path.write_text("\n".join(lines))
    return path


def system_for(scenario: Scenario, out_dir, contact_points=None, step=None) -> System:
    """The SSMM system configured for a scenario (load, terrain, arm start, overrides)."""
    plant = {"load_mass": scenario.load_mass, "initial.arm[1].angle": scenario.arm_reference}
    if contact_points is not None:
        plant["contact_points_per_wheel"] = int(contact_points)
    if scenario.terrain_planes:
        plant["terrain_file"] = str(write_terrain_file(scenario.terrain_planes, Path(out_dir) / "terrain.toml"))
    plant.update(scenario.plant)
    pid = {"load_mass": scenario.load_mass,
           "initial_torque": arm_holding_torque(scenario.load_mass, scenario.arm_reference)}
    pid.update(scenario.pid)
    return ssmm_system(plant, dict(scenario.drivetrain), pid, step or scenario.step)


def run_scenario(scenario: Scenario, out_dir, fmu_dir=DEFAULT_FMU_DIR, contact_points=None,
                 step=None, progress=True) -> RunResult:
    """Run one scenario through the three-FMU co-simulation into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    system = system_for(scenario, out_dir, contact_points, step)
    if scenario.source:
        (out_dir / "scenario.toml").write_text(Path(scenario.source).read_text())
    return run_system(system, scenario, fmu_dir, out_dir, progress=progress)
