"""FMU: hydrostatic drivetrain of the SSMM (joystick -> four ramped wheel torques).

Thin pythonfmu wrapper: all computation is ``ssmm_core.drivetrain`` (joystick map of the authors'
follow-up model files, torque ramp of thesis §3.2.1). Built by ``python -m harness.build``, which
bundles ``ssmm_core`` into the FMU's resources folder and post-processes modelDescription.xml from
the ``FMI_*`` class attributes below. Safe FMI calls, checked steps and the FMU state come from
``_slave_base.SsmmSlave``: invalid parameters are reported at initialisation and every step is
then refused; a non-finite input or step size discards the step (ramp state kept).
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # this FMU's resources folder
from _fmu_bundle import Bundle  # noqa: E402 - standard library only: runs before any other import

_bundle = Bundle(__file__)  # the Python environment first, then this FMU's own code (_fmu_bundle)
SsmmSlave = _bundle.slave_base().SsmmSlave
from pythonfmu import Fmi2Causality  # noqa: E402

drivetrain = _bundle.core("drivetrain")

_INPUTS = {
    "joystick.accelerator": "Accelerator (throttle) of the joystick, 0..1, scales the torque",
    "joystick.linear": "Forward/backward joystick deflection, -1..1 (positive forward)",
    "joystick.turn": "Turn joystick deflection, -1..1 (positive: left wheels forward, right backward)",
}
_WHEELS = [f"wheel[{k}].torque" for k in range(1, 5)]
_PARAMETERS = drivetrain.FMU_PARAMETERS  # name -> (unit, start, description)


class SsmmDrivetrain(SsmmSlave):
    """Skid-steer hydrostatic drivetrain: joystick map and torque ramp.

    Inputs joystick.accelerator (0..1), joystick.linear and joystick.turn (-1..1; finite values
    outside are saturated). Outputs the ramped torque of the four wheels in the order
    front-right, rear-right, front-left, rear-left (right pair T_lin - T_turn, left pair
    T_lin + T_turn). The outputs are the ramp state: they do not depend directly on the inputs
    (no direct feedthrough); a command held over a step moves them with slope t_max/rise_time
    while their magnitude grows and t_max/fall_time while it shrinks, exactly for any step size.
    """

    description = "SSMM hydrostatic drivetrain: joystick map and torque ramp (thesis §3.2.1)"

    FMI_UNITS = {**{n: "1" for n in _INPUTS}, **{n: "N.m" for n in _WHEELS},
                 **{n: v[0] for n, v in _PARAMETERS.items()}}
    #: the ramp has no direct feedthrough; its initial state is 0 (depends on nothing)
    FMI_OUTPUT_DEPENDENCIES = {n: [] for n in _WHEELS}
    FMI_INITIAL_DEPENDENCIES = {n: [] for n in _WHEELS}
    FMI_DEFAULT_EXPERIMENT = {"startTime": 0.0, "stopTime": 10.0, "stepSize": 0.001}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, descr in _INPUTS.items():
            self.add(name, Fmi2Causality.input, descr)
        for name, wheel in zip(_WHEELS, ("front-right", "rear-right", "front-left", "rear-left")):
            self.add(name, Fmi2Causality.output, f"Ramped drive torque command of the {wheel} wheel")
        for name, (_, start, descr) in _PARAMETERS.items():
            self.add(name, Fmi2Causality.parameter, descr, start)

    def _drive(self):
        return drivetrain.drivetrain_from_parameters(self.values)

    def initialise(self):
        self._drivetrain = self._drive()  # ValueError names a non-finite or non-positive parameter
        self._settled = None  # joystick inputs whose command the ramp has reached

    def restore_internal_state(self, state):
        self._drivetrain = self._drive()  # the restored parameters
        self._settled = None

    def step(self, current_time, step_size):
        v = self.values
        joystick = tuple(v[n] for n in _INPUTS)
        if joystick == self._settled:
            return None  # the ramp sits on the command of unchanged inputs: outputs unchanged
        problem = self.finite_inputs(_INPUTS)
        if problem:
            return problem
        # the outputs are the ramp state: no internal state beyond the variables
        torques = [v[n] for n in _WHEELS]
        ramp = self._drivetrain.step(torques, *joystick, step_size).tolist()
        v.update(zip(_WHEELS, ramp))
        self._settled = joystick if ramp == torques else None
        return None
