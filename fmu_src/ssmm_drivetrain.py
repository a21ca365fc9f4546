"""FMU: hydrostatic drivetrain of the SSMM (joystick and wheel speeds -> four wheel torques).

Thin pythonfmu wrapper: all computation is ``ssmm_core.drivetrain``. The String parameter
``model`` selects ``hydrostatic`` (default: speed-controlled motors, ramped speed command,
torque limit; it reads the wheel rates) or ``torque`` (the thesis's joystick torque map and torque
ramp; the wheel rates are not used). Built by ``ssmm build``, which bundles
``ssmm_core`` into the FMU's resources folder; each variable's unit and dependencies are
declared where it is registered (``SsmmSlave.add``). Safe FMI calls, checked steps and the FMU
state come from ``_slave_base.SsmmSlave``: invalid parameters are reported at initialisation
and every step is then refused; a non-finite input or step size discards the step (state kept).
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # this FMU's resources folder
from _fmu_bundle import Bundle  # noqa: E402 - standard library only: runs before any other import

_bundle = Bundle(__file__)  # the Python environment first, then this FMU's own code (_fmu_bundle)
SsmmSlave = _bundle.slave_base().SsmmSlave
import numpy as np  # noqa: E402
from pythonfmu import Fmi2Causality, String  # noqa: E402

drivetrain = _bundle.core("drivetrain")

_WHEEL_NAMES = ("front-right", "rear-right", "front-left", "rear-left")
_JOYSTICK = {
    "joystick.accelerator": "Accelerator (throttle) of the joystick, 0..1, scales the torque or speed",
    "joystick.linear": "Forward/backward joystick deflection, -1..1 (positive forward)",
    "joystick.turn": "Turn joystick deflection, -1..1 (positive: left wheels forward, right backward)",
}
_RATES = {f"wheel[{k}].rate": f"Angular velocity of the {w} wheel joint (the plant's output; hydrostatic model)"
          for k, w in enumerate(_WHEEL_NAMES, 1)}
_INPUTS = {**_JOYSTICK, **_RATES}
_WHEELS = [f"wheel[{k}].torque" for k in range(1, 5)]
_PARAMETERS = drivetrain.FMU_PARAMETERS  # name -> (unit, start, description)


class SsmmDrivetrain(SsmmSlave):
    """Skid-steer hydrostatic drivetrain: joystick (and wheel speeds) to wheel torques.

    Inputs joystick.accelerator (0..1), joystick.linear and joystick.turn (-1..1; finite values
    outside are saturated) and the four wheel rates (rad/s). Outputs the torque of the four
    wheels in the order front-right, rear-right, front-left, rear-left. The outputs are the
    state after the last step (no direct feedthrough): a step samples the inputs at its start.
    """

    description = "SSMM hydrostatic drivetrain: speed-controlled motors or the thesis's torque map (§3.2.1)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, descr in _INPUTS.items():
            self.add(name, Fmi2Causality.input, descr, unit="1" if name in _JOYSTICK else "rad/s")
        for name, wheel in zip(_WHEELS, _WHEEL_NAMES):  # the state after a step; initially 0
            self.add(name, Fmi2Causality.output, f"Drive torque of the {wheel} wheel", unit="N.m",
                     depends_on=[], initial_depends_on=[])
        self.add("model", Fmi2Causality.parameter,
                 "Drivetrain model: " + "; ".join(f"{k}: {v}" for k, v in drivetrain.MODELS.items()),
                 drivetrain.DEFAULT_MODEL, String)
        for name, (unit, start, descr) in _PARAMETERS.items():
            self.add(name, Fmi2Causality.parameter, descr, start, unit=unit)
        self._state = None

    def _drive(self):
        return drivetrain.drivetrain_from_parameters(self.values)

    def initialise(self):
        self._drivetrain = self._drive()  # ValueError names a bad model or parameter
        self._state = self._drivetrain.initial_state()
        self._settled = None  # torque model: joystick inputs whose command the ramp has reached

    def internal_state(self):
        return None if self._state is None else self._state.tolist()

    def restore_internal_state(self, state):
        self._drivetrain = self._drive()  # the restored parameters
        self._state = None if state is None else np.array(state, dtype=float)
        self._settled = None

    def step(self, current_time, step_size):
        v = self.values
        joystick = tuple(v[n] for n in _JOYSTICK)
        if joystick == self._settled:
            return None  # torque model on the command of unchanged inputs: outputs unchanged
        problem = self.finite_inputs(_INPUTS)
        if problem:
            return problem
        before = self._state
        self._state = self._drivetrain.step(before, *joystick, step_size, [v[n] for n in _RATES])
        v.update(zip(_WHEELS, self._drivetrain.torques(self._state).tolist()))
        torque_model = isinstance(self._drivetrain, drivetrain.Drivetrain)
        self._settled = joystick if torque_model and (self._state == before).all() else None
        return None
