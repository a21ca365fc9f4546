"""A scenario (:class:`Scenario`) and the one way a value is set in it (:func:`set_value`)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ssmm_core.parsers import machine as _machines
from .schema import COMPONENTS, SETTINGS, ScenarioError, check_value, component_values, parameter


def set_value(scenario, name: str, value, where: str):
    """Check one value given for a loaded scenario and set it, in place; the cross checks of
    :func:`check_scenario` are left to the caller (once every value is in).

    Parameters
    ----------
    scenario : Scenario
        The scenario to change.
    name : str
        A :data:`SETTINGS` name (``duration``, ``step``, ``record_interval``, ``load_mass``) or
        ``component.variable`` (``plant.contact.mu``, ``pid.dead_time``).
    value : float or str
        The value, in SI units or as ``"value unit"`` (``"500 ms"``).
    where : str
        Where it was given, for the errors (``"--step"``, ``"--set plant.contact.mu=0.7"``).

    Returns
    -------
    Scenario
        ``scenario`` itself.

    Raises
    ------
    ScenarioError
        ``"where: message"`` for an unknown name or a value out of its range.
    """
    try:
        if name in SETTINGS:
            setattr(scenario, name, check_value(name, value, SETTINGS[name]))
        else:
            component, dot, variable = name.partition(".")
            if not dot:
                raise ValueError(f"unknown setting {name!r}: expected component.variable with component one of "
                                 f"{', '.join(COMPONENTS)} (e.g. plant.contact.mu), or one of {', '.join(SETTINGS)}")
            component_values(scenario, component)[variable] = check_value(
                name, value, parameter(component, variable, scenario.machine))
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    scenario.where[name] = where
    if name == "plant.start":
        apply_settling(scenario)
    return scenario


def default_start(machine=None) -> str:
    """How a run of ``machine`` (a shipped name or a file; None: the default) starts when neither
    the scenario nor a configuration sets plant.start: its file's ``[initial] start``."""
    return _machines.load(machine).params["initial"].get("start", "equilibrium")


def apply_settling(scenario):
    """Shift the manoeuvre by the scenario's ``settling`` (and lengthen the run by it) when the
    machine starts dropped (plant ``start = "given"``: it needs that time to land and settle, as
    the thesis's examples do); undo the shift when it starts at rest again. Idempotent; returns
    the scenario (changed in place)."""
    start = scenario.plant.get("start") or default_start(scenario.plant.get("parameter_file") or scenario.machine)
    dropped = start == "given"
    if dropped != scenario.settled and scenario.settling > 0.0:
        shift = scenario.settling if dropped else -scenario.settling
        scenario.joystick = {ch: (t + shift, v) for ch, (t, v) in scenario.joystick.items()}
        scenario.duration += shift
    scenario.settled = dropped
    return scenario


@dataclasses.dataclass
class Scenario:
    """A loaded scenario. Times in s, angles in rad, masses in kg, lengths in m.

    joystick: channel ("accelerator", "linear", "turn") -> (instants, values) breakpoints of a
    piecewise-linear signal (held constant outside). terrain_planes: None for one plane
    (terrain_normal, terrain_offset), else ``[(normal, offset, region or None), ...]``.
    terrain_heightfield: None, or the [terrain] heightfield keys checked (a file's, or an ISO
    8608 road's: ``harness.scenarios.loader.scenario_heightfield`` makes the grid), over the planes.
    plant, pid, drivetrain: FMU parameter overrides (variable name -> value, checked); pid is
    arm joint 1's PID, joint_pids those of further joints (``"pid2"`` -> values, ``[pid2]``).
    where: value name ("step", "plant.contact.mu") -> where it was given (``"file:line"``,
    ``"--step"``), for the errors of :func:`check_scenario`. text: the scenario file's text.
    start_position (x, y in m) and start_heading (rad): where the machine starts on the terrain
    (``[start]``; the plant solves its height, roll and pitch there, ``ssmm_core.engine.equilibrium``).
    settling (s, ``[start] settling``): the extra time at rest a dropped start (plant ``start =
    "given"``, the thesis-script configuration) needs before the manoeuvre; ``settled`` says
    whether the joystick instants and the duration include it now (:func:`apply_settling`).
    machine: what it runs on, a shipped machine's name or a machine file (None: the default),
    for the checks that depend on it (``harness.cosim.experiment.with_configuration`` sets it).
    """

    name: str
    description: str
    duration: float
    step: float
    record_interval: float
    joystick: dict
    arm_reference: float
    load_mass: float
    terrain_normal: tuple
    terrain_offset: float
    terrain_planes: list | None
    plant: dict
    pid: dict
    drivetrain: dict
    source: Path | None = None
    where: dict = dataclasses.field(default_factory=dict)
    text: str = ""
    start_position: tuple = (0.0, 0.0)
    start_heading: float = 0.0
    settling: float = 0.0
    settled: bool = False
    machine: str | None = None
    joint_pids: dict = dataclasses.field(default_factory=dict)
    terrain_heightfield: dict | None = None

    def inputs_at(self, t: float) -> dict:
        """System input values (the names of ``Machine.system_inputs``) at time t."""
        return {name: float(values[0]) for name, values in self.inputs_on(np.array([t])).items()}

    def inputs_on(self, times) -> dict:
        """System input values at an array of times: name -> array (one interpolation per
        signal for a whole run, instead of one per step)."""
        times = np.asarray(times, dtype=float)
        out = {f"joystick.{ch}": np.interp(times, *self.joystick[ch]) for ch in ("accelerator", "linear", "turn")}
        out["arm.reference"] = np.full(times.shape, self.arm_reference)
        for axis, value in zip("xyz", self.terrain_normal):
            out[f"terrain.normal.{axis}"] = np.full(times.shape, float(value))
        out["terrain.offset"] = np.full(times.shape, self.terrain_offset)
        return out
