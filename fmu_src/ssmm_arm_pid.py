"""FMU: arm joint PID controller of the SSMM (thesis §3.2.3, eq. 3.2).

Thin pythonfmu wrapper: all computation is ``ssmm_core.components.arm_pid``. Built by
``ssmm build``, which bundles ``ssmm_core`` into the FMU's resources folder; each variable's
unit and dependencies are declared where it is registered (``SsmmSlave.add``).

The torque output has direct feedthrough from reference, angle and rate: it is computed from
the inputs and the integral state when it is read after an input was set or a step was taken.
``do_step`` advances the integral over the step with the inputs held (zero-order hold). Safe FMI calls, checked steps
and the FMU state come from ``_slave_base.SsmmSlave``: invalid parameters are reported at
initialisation and every step is then refused; a non-finite input or step size discards the
step (integral and torque kept).
"""
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # this FMU's resources folder
from _fmu_bundle import Bundle  # noqa: E402 - standard library only: runs before any other import

_bundle = Bundle(__file__)  # the Python environment first, then this FMU's own code (_fmu_bundle)
SsmmSlave = _bundle.slave_base().SsmmSlave
import numpy as np  # noqa: E402

arm_pid = _bundle.core("components.arm_pid")
native_step = _bundle.core("components.native_step")
machine_interface = _bundle.core("parsers.machine")

_INPUTS = [p.name for p in arm_pid.INPUTS]  # reference, angle, rate: read as one array


class SsmmArmPid(SsmmSlave):
    """Arm joint PID: tau = Kp e + Kd de/dt + Ki int(e) - c qd, e = reference - angle, de/dt = -rate.

    With use_thesis_gains (default) Kp = (l/2) m_arm g + l m_load g, Kd = 0.5 Kp T,
    Ki = Kp/(2T) from arm_length, arm_mass, load_mass, dead_time and g, and the parameters Kp,
    Kd, Ki are ignored; otherwise Kp, Kd, Ki are used as given. The output is clipped to
    +-torque_limit, with conditional-integration anti-windup. initial_torque presets the
    integral so that the controller starts holding that torque (bumpless start against gravity).
    The default dead time 2 s is calibrated on the arm sag of thesis fig. 4.14 and keeps the loop
    on the rigid Cat 262C arm stable (0.1 s is not): see ssmm_core.components.arm_pid. The parameters'
    defaults are those of arm joint 1 of the machine the FMU was built for (its file's [arm] and
    [arm_pid], ``ssmm_core.parsers.machine.Machine.pid_ports``); the system sets each joint's.
    """

    description = "SSMM arm joint PID controller (thesis §3.2.3, eq. 3.2)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._integral = None  # [integral], None until preset from initial_torque at initialisation
        self._ctrl = None  # the ArmPid of the (fixed) parameters, built at initialisation
        self.machine = machine_interface.in_resources(self.resources)
        ports = self.machine.pid_ports(1)
        self._parameters = [p.name for p in ports if p.causality == "parameter"]
        self._defaults = self.machine.pid_parameters(1)
        self.add_ports(ports)

    def port_options(self, port):
        if port.causality == "input":  # setting one puts the torque out of date
            return {"marks_stale": True}
        if port.causality == "output":  # direct feedthrough: computed when read
            return {"lazy": True, "initial_depends_on": [*port.depends_on, *self._parameters]}
        return {}

    def _controller(self):
        """The ArmPid for the current parameters; ValueError names the offending parameter."""
        return arm_pid.pid_from_parameters(self.values, self._defaults)[0]

    def _state(self, ctrl):
        if self._integral is None:
            return ctrl.initial_state(self.values["initial_torque"])
        return self._integral

    def update_outputs(self):
        """The torque from the current inputs and integral; the last value is kept if that is
        impossible (bad parameters before initialisation, non-finite inputs: the step reports
        those, not a read)."""
        try:
            ctrl = self._ctrl or self._controller()
            torque = ctrl.output(self._state(ctrl), self.values.view(_INPUTS))
        except Exception:  # noqa: BLE001
            return
        if math.isfinite(torque):
            self.values["torque"] = torque

    def initialise(self):
        self._ctrl = self._controller()
        self._integral = self._state(self._ctrl)
        self._bind()
        self.mark_stale()

    def _bind(self):
        """The inputs [reference, angle, rate] as a view of the Real buffer (read in place) and
        the context of the compiled step and torque update (native_step), updated in place."""
        self._inputs = self.values.view(_INPUTS)
        ctx = native_step.pid_context(self._ctrl, self._integral, self.values.freeze(), self._stale,
                                      self.values.slot[next(iter(_INPUTS))], self.values.slot["torque"])
        if getattr(self, "_ctx", None) is None:
            self._ctx = ctx
        else:
            self._ctx[:] = ctx  # the native loader holds its address

    def native_model(self):
        return native_step.pid_step().address, native_step.pid_refresh().address, self._ctx

    def step(self, current_time, step_size):
        status = self._ctrl.advance(self._integral, self._inputs, step_size)
        if status:  # integral unchanged
            return self.finite_inputs(_INPUTS) or arm_pid.status_message(status)
        self.mark_stale()
        return None

    def internal_state(self):
        return None if self._integral is None else float(self._integral[0])

    def restore_internal_state(self, state):
        self._ctrl = self._controller()  # the restored parameters
        self._integral = self._state(self._ctrl) if state is None else np.array([float(state)])
        self._bind()
