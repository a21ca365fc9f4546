"""The co-simulated system as data: components, connections, system inputs, communication step.

One :class:`System` drives the fmpy master (:mod:`harness.cosim.master`) and is exported as an SSP
archive (:mod:`harness.cosim.ssp`). :func:`ssmm_system` builds the thesis's system (fig. 3.3)
for a machine (its interface object, ``ssmm_core.parsers.machine.Machine``: components, connections
and system inputs; the Cat 262C by default):

    joystick ──> drivetrain ──(n wheel torques)──> plant ──(n wheel rates)──> drivetrain
    arm reference ──> pid ──(arm torque)──> plant ──(arm angle, rate)──> pid   (one PID per arm joint)
    terrain plane ──> plant
"""
from __future__ import annotations

import dataclasses

from ssmm_core.parsers import machine as machines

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
    machine: str = machines.DEFAULT  # the machine (Machine.ref: a shipped name or a file)
    #: the plant's start as the host solved it (:class:`ssmm_core.engine.equilibrium.Equilibrium`;
    #: None: not solved here, or start = "given"); its state is the plant's ``start_state``
    start: object = dataclasses.field(default=None, compare=False, repr=False)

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


def ssmm_system(plant=None, drivetrain=None, pid=None, step=1e-3, machine=None) -> System:
    """The thesis's system for ``machine`` (a name, a file or a Machine; None: the default);
    ``plant``, ``drivetrain``, ``pid`` are parameter dicts of the FMUs (``pid``: of every arm
    joint's PID; a dict of component name -> dict for per-joint values). Update order:
    drivetrain, the PIDs, plant (see :mod:`harness.cosim.master`)."""
    m = machines.load(machine)
    given = {"plant": dict(plant or {}), "drivetrain": dict(drivetrain or {})}
    per_joint = pid if pid and all(isinstance(v, dict) for v in pid.values()) and pid else None
    for j in m.arm_joints:
        name = m.pid_name(j)
        given[name] = dict(per_joint.get(name, {}) if per_joint is not None else (pid or {}))
    components = tuple(Component(name, FMU_FILES[kind], given[name]) for name, kind in m.components().items())
    connections = tuple(Connection(source, target) for source, target in m.connections())
    return System(components, connections, m.system_inputs(), step, m.ref)
