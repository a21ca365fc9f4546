"""FMU: arm joint PID controller of the SSMM (thesis §3.2.3, eq. 3.2).

Thin pythonfmu wrapper: all computation is ``ssmm_core.arm_pid``. Built by
``ssmm build``, which bundles ``ssmm_core`` into the FMU's resources folder; each variable's
unit and dependencies are declared where it is registered (``SsmmSlave.add``).

The torque output has direct feedthrough from reference, angle and rate: it is computed from
the inputs and the integral state when it is read after an input was set or a step was taken.
``do_step`` advances the integral over the step with the inputs held (zero-order hold). Safe FMI calls, checked steps
and the FMU state come from ``_slave_base.SsmmSlave``: invalid parameters are reported at
initialisation and every step is then refused; a non-finite input or step size discards the
step (integral and torque kept).
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # this FMU's resources folder
from _fmu_bundle import Bundle  # noqa: E402 - standard library only: runs before any other import

_bundle = Bundle(__file__)  # the Python environment first, then this FMU's own code (_fmu_bundle)
SsmmSlave = _bundle.slave_base().SsmmSlave
from pythonfmu import Boolean, Fmi2Causality  # noqa: E402

arm_pid = _bundle.core("arm_pid")

_INPUTS = {  # name -> (unit, description)
    "reference": ("rad", "Reference angle of the arm joint"),
    "angle": ("rad", "Measured angle of the arm joint"),
    "rate": ("rad/s", "Measured angular rate of the arm joint"),
}
_PARAMETERS = arm_pid.FMU_PARAMETERS  # name -> (unit, start, description)


class SsmmArmPid(SsmmSlave):
    """Arm joint PID: tau = Kp e + Kd de/dt + Ki int(e) - c qd, e = reference - angle, de/dt = -rate.

    With use_thesis_gains (default) Kp = (l/2) m_arm g + l m_load g, Kd = 0.5 Kp T,
    Ki = Kp/(2T) from arm_length, arm_mass, load_mass, dead_time and g, and the parameters Kp,
    Kd, Ki are ignored; otherwise Kp, Kd, Ki are used as given. The output is clipped to
    +-torque_limit, with conditional-integration anti-windup. initial_torque presets the
    integral so that the controller starts holding that torque (bumpless start against gravity).
    The default dead time 2 s is calibrated on the arm sag of thesis fig. 4.14 and keeps the loop
    on the rigid Cat 262C arm stable (0.1 s is not): see ssmm_core.arm_pid.
    """

    description = "SSMM arm joint PID controller (thesis §3.2.3, eq. 3.2)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._integral = None  # None until preset from initial_torque at initialisation
        self._ctrl = None  # the ArmPid of the (fixed) parameters, built at initialisation
        self._stale = True  # the torque output is computed when first read after a change
        for name, (unit, descr) in _INPUTS.items():
            self.add(name, Fmi2Causality.input, descr, on_set=self._mark_stale, unit=unit)
        self.add("torque", Fmi2Causality.output, "Arm joint torque command (saturated PID output)",
                 getter=self._torque, unit="N.m", depends_on=_INPUTS,  # direct feedthrough
                 initial_depends_on=[*_INPUTS, "use_thesis_gains", *_PARAMETERS])
        self.add("use_thesis_gains", Fmi2Causality.parameter,
                 "Compute Kp, Kd, Ki from the thesis rule (true) or use the Kp, Kd, Ki parameters",
                 True, Boolean)
        for name, (unit, start, descr) in _PARAMETERS.items():
            self.add(name, Fmi2Causality.parameter, descr, start, unit=unit)

    def _controller(self):
        """The ArmPid for the current parameters; ValueError names the offending parameter."""
        return arm_pid.pid_from_parameters(self.values)[0]

    def _state(self, ctrl):
        if self._integral is None:
            return ctrl.initial_state(self.values["initial_torque"])
        return [self._integral]

    def _mark_stale(self):
        self._stale = True

    def _torque(self):
        self.refresh()
        return self.values["torque"]

    def refresh(self):
        """Recompute the output from the current inputs and integral if they changed since it
        was last computed; keep the last value if impossible (non-finite inputs are reported
        by the step, not by a read)."""
        if not self._stale:
            return
        try:
            ctrl = self._ctrl or self._controller()
            v = self.values
            v["torque"] = float(ctrl.torque(self._state(ctrl), v["reference"], v["angle"], v["rate"]))
            self._stale = False
        except Exception:  # noqa: BLE001
            pass

    def initialise(self):
        self._ctrl = self._controller()
        self._integral = float(self._state(self._ctrl)[0])
        self._stale = True

    def step(self, current_time, step_size):
        problem = self.finite_inputs(_INPUTS)
        if problem:
            return problem
        ctrl = self._ctrl
        v = self.values
        _, new = ctrl.step(self._state(ctrl), v["reference"], v["angle"], v["rate"], step_size)
        self._integral = float(new[0])
        self._stale = True
        return None

    def internal_state(self):
        return self._integral

    def restore_internal_state(self, state):
        self._integral = state
        self._ctrl = self._controller()  # the restored parameters
        self._stale = False  # the restored torque was refreshed when the state was saved
