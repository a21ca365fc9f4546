"""FMU: hydrostatic drivetrain of the SSMM (joystick and wheel speeds -> the wheel torques).

Thin pythonfmu wrapper: all computation is ``ssmm_core.components.drivetrain``. The String parameter
``model`` selects ``hydrostatic`` (default: speed-controlled motors, ramped speed command,
torque limit; it reads the wheel rates) or ``torque`` (the thesis's joystick torque map and torque
ramp; the wheel rates are not used). Built by ``ssmm build``, which bundles
``ssmm_core`` into the FMU's resources folder; each variable's unit and dependencies are
declared where it is registered (``SsmmSlave.add``). Safe FMI calls, checked steps and the FMU
state come from ``_slave_base.SsmmSlave``: invalid parameters are reported at initialisation
and every step is then refused; a non-finite input or step size discards the step (state kept).
Every variable is a port of the machine's interface object
(``ssmm_core.parsers.machine.Machine.drivetrain_ports``) of the machine file the FMU was built for
(``resources/ssmm_machine.toml``): one wheel rate in and one torque out per wheel, each side's
motor driving the wheels its ``[wheels] sides`` assigns it.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # this FMU's resources folder
from _fmu_bundle import Bundle  # noqa: E402 - standard library only: runs before any other import

_bundle = Bundle(__file__)  # the Python environment first, then this FMU's own code (_fmu_bundle)
SsmmSlave = _bundle.slave_base().SsmmSlave
import numpy as np  # noqa: E402

drivetrain = _bundle.core("components.drivetrain")
native_step = _bundle.core("components.native_step")
machine_interface = _bundle.core("parsers.machine")


class SsmmDrivetrain(SsmmSlave):
    """Skid-steer hydrostatic drivetrain: joystick (and wheel speeds) to wheel torques.

    Inputs joystick.accelerator (0..1), joystick.linear and joystick.turn (-1..1; finite values
    outside are saturated) and the wheel rates (rad/s). Outputs the torque of each wheel, in the
    machine file's order (the Cat 262C's front-right, rear-right, front-left, rear-left). The outputs are the
    state after the last step (no direct feedthrough): a step takes the inputs at its start and
    (hydrostatic model) runs the motors' loop internally on a model of the wheels, corrected by
    the measured rates, over the next step, whose torques it outputs (docs/coupling.md): the
    coupling with the plant is stable at any communication step.
    """

    description = "SSMM hydrostatic drivetrain: speed-controlled motors or the thesis's torque map (§3.2.1)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.machine = machine_interface.in_resources(self.resources)
        ports = self.add_ports(self.machine.drivetrain_ports())
        self._input_names = [p.name for p in ports if p.causality == "input"]
        self._torque_names = [p.name for p in ports if p.causality == "output"]
        self._state = None

    def port_options(self, port):
        # the outputs are the state after a step; initially 0
        return {"initial_depends_on": []} if port.causality == "output" else {}

    def _drive(self):
        return self.machine.drivetrain(self.values)

    def initialise(self):
        self._drivetrain = self._drive()  # ValueError names a bad model or parameter
        self._state = self._drivetrain.initial_state()
        self._bind()
        self._torques[:] = self._drivetrain.torques(self._state)  # the start's (initial_torque[k])

    def _bind(self):
        """The step's views of the Real buffer: inputs [accelerator, linear, turn, n wheel rates]
        and the n torques (the kernel reads and writes them in place); the context of the
        compiled step (native_step), updated in place."""
        self._inputs, self._torques = self.values.view(self._input_names), self.values.view(self._torque_names)
        slot = self.values.slot
        ctx = native_step.drivetrain_context(self._drivetrain, self._state, self.values.freeze(), self._stale,
                                             slot[self._input_names[0]], slot[self._torque_names[0]])
        if getattr(self, "_ctx", None) is None:
            self._ctx = ctx
        else:
            self._ctx[:] = ctx  # in place: the native loader holds its address

    def max_step(self):
        internal_step = self.values.get("internal_step")  # the hydrostatic model's (torque: none, one ramp)
        return None if internal_step is None else self.internal_step_bound(internal_step)

    def native_model(self):
        return self._drivetrain.declaration.step_address, 0, self._ctx

    def internal_state(self):
        return None if self._state is None else self._state.tolist()

    def restore_internal_state(self, state):
        self._drivetrain = self._drive()  # the restored parameters
        self._state = self._drivetrain.initial_state() if state is None else np.array(state, dtype=float)
        self._bind()

    def step(self, current_time, step_size):
        status = self._drivetrain.advance(self._state, self._inputs, step_size, self._torques)
        if status:  # the first non-finite input: state and torques unchanged
            return self.finite_inputs(self._input_names) or drivetrain.status_message(status, self.machine.n_wheels)
        return None
