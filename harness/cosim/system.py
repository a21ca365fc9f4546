"""The co-simulated system as data: components, connections, system inputs, communication step.

One :class:`System` drives the fmpy master (:mod:`harness.cosim.master`) and is exported as an SSP
archive (:mod:`harness.cosim.ssp`). :func:`ssmm_system` builds the thesis's system (fig. 3.3):

    joystick ──> drivetrain ──(4 wheel torques)──> plant ──(4 wheel rates)──> drivetrain
    arm reference ──> pid ──(arm torque)──> plant ──(arm angle, rate)──> pid
    terrain plane ──> plant
"""
from __future__ import annotations

import dataclasses

#: FMU file of each component kind (as written by ``ssmm build``)
FMU_FILES = {"plant": "SsmmDynamics.fmu", "drivetrain": "SsmmDrivetrain.fmu", "pid": "SsmmArmPid.fmu",
             "signals": "SsmmSignals.fmu"}  # signals: the scenario's inputs in an exported SSP


@dataclasses.dataclass(frozen=True)
class Component:
    """One FMU instance: ``name`` (instance name), ``fmu`` (file name in the FMU folder) and
    ``parameters`` (variable name -> start value, Real/Integer/Boolean/String)."""

    name: str
    fmu: str
    parameters: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Connection:
    """Output ``source = (component, variable)`` feeds input ``target = (component, variable)``."""

    source: tuple
    target: tuple


@dataclasses.dataclass(frozen=True)
class System:
    """Components in update order, connections, system inputs (name -> list of (component,
    input variable) it feeds, with its unit) and the communication step (s)."""

    components: tuple
    connections: tuple
    inputs: dict
    step: float = 1e-3

    def component(self, name) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(f"no component {name!r} in the system")

    def with_parameters(self, name, **parameters) -> "System":
        """A copy with some parameters of one component changed."""
        comps = tuple(dataclasses.replace(c, parameters={**c.parameters, **parameters}) if c.name == name else c
                      for c in self.components)
        return dataclasses.replace(self, components=comps)


#: system inputs of the SSMM system: name -> (unit, [(component, variable), ...])
SSMM_INPUTS = {
    "joystick.accelerator": ("1", [("drivetrain", "joystick.accelerator")]),
    "joystick.linear": ("1", [("drivetrain", "joystick.linear")]),
    "joystick.turn": ("1", [("drivetrain", "joystick.turn")]),
    "arm.reference": ("rad", [("pid", "reference")]),
    "terrain.normal.x": ("1", [("plant", "terrain.normal.x")]),
    "terrain.normal.y": ("1", [("plant", "terrain.normal.y")]),
    "terrain.normal.z": ("1", [("plant", "terrain.normal.z")]),
    "terrain.offset": ("m", [("plant", "terrain.offset")]),
}


def ssmm_system(plant=None, drivetrain=None, pid=None, step=1e-3) -> System:
    """The thesis's system; ``plant``, ``drivetrain``, ``pid`` are parameter dicts of the FMUs.
    Update order: drivetrain, pid, plant (see :mod:`harness.cosim.master`)."""
    components = (
        Component("drivetrain", FMU_FILES["drivetrain"], dict(drivetrain or {})),
        Component("pid", FMU_FILES["pid"], dict(pid or {})),
        Component("plant", FMU_FILES["plant"], dict(plant or {})),
    )
    connections = tuple(Connection(("drivetrain", f"wheel[{k}].torque"), ("plant", f"wheel[{k}].torque"))
                        for k in range(1, 5))
    connections += tuple(Connection(("plant", f"wheel[{k}].rate"), ("drivetrain", f"wheel[{k}].rate"))
                         for k in range(1, 5))  # the hydrostatic drive's speed loop
    connections += (
        Connection(("pid", "torque"), ("plant", "arm[1].torque")),
        Connection(("plant", "arm[1].angle"), ("pid", "angle")),
        Connection(("plant", "arm[1].rate"), ("pid", "rate")),
    )
    return System(components, connections, dict(SSMM_INPUTS), step)
