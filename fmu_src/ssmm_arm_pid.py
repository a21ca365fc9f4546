"""FMU: arm joint PID controller of the SSMM (thesis §3.2.3, eq. 3.2).

Thin pythonfmu wrapper: all computation is ``ssmm_core.arm_pid``. Built by
``python -m harness.build``, which bundles ``ssmm_core`` into the FMU's resources folder and
post-processes modelDescription.xml from the ``FMI_*`` class attributes below.

The torque output has direct feedthrough from reference, angle and rate: it is recomputed
whenever an input is set, from the inputs and the integral state. ``do_step`` advances the
integral over the step with the inputs held (zero-order hold).

Error policy: pythonfmu 0.7 turns any Python exception into fmi2Fatal (and the instance is
destroyed; a later call segfaults), so no method called by the FMI wrapper may raise. Invalid
inputs, step sizes or parameters make ``do_step`` log an error naming the variable and return
False (fmi2Discard); the integral and the torque output keep their last valid values.
"""
import json
import math
import sys
import traceback

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

_STATE_KEY = "__ssmm_internal_state__"


class SsmmArmPid(Fmi2Slave):
    """Arm joint PID: tau = Kp e + Kd de/dt + Ki int(e) - c qd, e = reference - angle, de/dt = -rate.

    With use_thesis_gains (default) Kp = (l/2) m_arm g + l m_load g, Kd = 0.5 Kp T,
    Ki = Kp/(2T) from arm_length, arm_mass, load_mass, dead_time and g, and the parameters Kp,
    Kd, Ki are ignored; otherwise Kp, Kd, Ki are used as given. The output is clipped to
    +-torque_limit, with conditional-integration anti-windup. initial_torque presets the
    integral so that the controller starts holding that torque (bumpless start against gravity).
    The default dead time 1 s keeps the loop on the rigid Cat 262C arm stable (0.1 s is not):
    see ssmm_core.arm_pid.
    """

    description = "SSMM arm joint PID controller (thesis §3.2.3, eq. 3.2)"

    FMI_UNITS = {
        "reference": "rad",
        "angle": "rad",
        "rate": "rad/s",
        "torque": "N.m",
        "arm_length": "m",
        "arm_mass": "kg",
        "load_mass": "kg",
        "dead_time": "s",
        "g": "m/s2",
        "Kp": "N.m/rad",
        "Kd": "N.m.s/rad",
        "Ki": "N.m/(rad.s)",
        "friction": "N.m.s/rad",
        "torque_limit": "N.m",
        "initial_torque": "N.m",
    }
    FMI_OUTPUT_DEPENDENCIES = {"torque": ["reference", "angle", "rate"]}
    FMI_INITIAL_DEPENDENCIES = {"torque": [
        "reference", "angle", "rate", "use_thesis_gains", "arm_length", "arm_mass", "load_mass",
        "dead_time", "g", "Kp", "Kd", "Ki", "friction", "torque_limit", "initial_torque"]}
    FMI_DEFAULT_EXPERIMENT = {"startTime": 0.0, "stopTime": 10.0, "stepSize": 0.001}
    FMI_OPTIONS = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}

    _INPUTS = ("reference", "angle", "rate")
    _REAL_PARAMS = ("arm_length", "arm_mass", "load_mass", "dead_time", "g", "Kp", "Kd", "Ki",
                    "friction", "torque_limit", "initial_torque")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if self.resources and self.resources not in sys.path:
            sys.path.insert(0, self.resources)
        from ssmm_core import arm_pid

        self._core = arm_pid
        kp, kd, ki = arm_pid.pid_gains(arm_pid.ARM_LENGTH, arm_pid.ARM_MASS, 0.0,
                                       arm_pid.DEAD_TIME, arm_pid.G)
        self._values = {
            "reference": 0.0, "angle": 0.0, "rate": 0.0,
            "arm_length": arm_pid.ARM_LENGTH, "arm_mass": arm_pid.ARM_MASS, "load_mass": 0.0,
            "dead_time": arm_pid.DEAD_TIME, "g": arm_pid.G,
            "Kp": kp, "Kd": kd, "Ki": ki, "friction": 0.0,
            "torque_limit": arm_pid.TORQUE_LIMIT, "initial_torque": 0.0,
        }
        self._use_thesis_gains = True
        self._integral = None   # None until initialised from initial_torque (exit init)
        self._torque = 0.0      # output: last valid torque (N m)

        descr = {
            "reference": "Reference angle of the arm joint",
            "angle": "Measured angle of the arm joint",
            "rate": "Measured angular rate of the arm joint",
            "arm_length": "Arm length l (thesis gain rule)",
            "arm_mass": "Arm mass m_arm (thesis gain rule)",
            "load_mass": "Load mass at the arm tip m_load (thesis gain rule; 400 kg in the loaded tests)",
            "dead_time": "Dead time T of the gain rule Kd = 0.5 Kp T, Ki = Kp/(2T); must be positive",
            "g": "Gravitational acceleration (thesis gain rule)",
            "Kp": "Proportional gain, used only when use_thesis_gains is false",
            "Kd": "Derivative gain, used only when use_thesis_gains is false",
            "Ki": "Integral gain, used only when use_thesis_gains is false",
            "friction": "Viscous friction term c of eq. 3.2 (0: the plant models joint friction)",
            "torque_limit": "Symmetric limit of the output torque",
            "initial_torque": "Torque the integral term holds at the start (integral preset)",
        }
        for name in self._INPUTS:
            self.register_variable(Real(
                name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                description=descr[name], getter=self._getter(name), setter=self._input_setter(name)),
                nested=False)
        self.register_variable(Real(
            "torque", causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
            description="Arm joint torque command (saturated PID output)",
            getter=lambda: self._torque), nested=False)
        self.register_variable(Boolean(
            "use_thesis_gains", causality=Fmi2Causality.parameter,
            variability=Fmi2Variability.fixed,
            description="Compute Kp, Kd, Ki from the thesis rule (true) or use the Kp, Kd, Ki parameters",
            getter=lambda: self._use_thesis_gains, setter=self._set_use_thesis), nested=False)
        for name in self._REAL_PARAMS:
            self.register_variable(Real(
                name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                description=descr[name], getter=self._getter(name), setter=self._param_setter(name)),
                nested=False)

    # -- variable access -------------------------------------------------------------------
    def _getter(self, name):
        return lambda: self._values[name]

    def _input_setter(self, name):
        def set_(value):
            self._values[name] = float(value)
            self._refresh()
        return set_

    def _param_setter(self, name):
        def set_(value):
            self._values[name] = float(value)
        return set_

    def _set_use_thesis(self, value):
        self._use_thesis_gains = bool(value)

    def _error(self, msg):
        self.log(f"{self.instance_name}: {msg}", Fmi2Status.error)

    def get_real(self, vrs):
        try:
            return super().get_real(vrs)
        except Exception as exc:  # noqa: BLE001
            self._error(f"get_real{list(vrs)}: {exc}")
            return [math.nan] * len(vrs)

    def set_real(self, vrs, values):
        try:
            super().set_real(vrs, values)
        except Exception as exc:  # noqa: BLE001
            self._error(f"set_real{list(vrs)}: {exc}")

    def get_boolean(self, vrs):
        try:
            return super().get_boolean(vrs)
        except Exception as exc:  # noqa: BLE001
            self._error(f"get_boolean{list(vrs)}: {exc}")
            return [False] * len(vrs)

    def set_boolean(self, vrs, values):
        try:
            super().set_boolean(vrs, values)
        except Exception as exc:  # noqa: BLE001
            self._error(f"set_boolean{list(vrs)}: {exc}")

    # -- computation (all in ssmm_core.arm_pid) -------------------------------------------
    def _controller(self):
        """The ArmPid for the current parameters; ValueError names the offending parameter."""
        v = self._values
        for name in self._REAL_PARAMS:
            if not math.isfinite(v[name]):
                raise ValueError(f"parameter '{name}' must be finite, got {v[name]!r}")
        if v["dead_time"] <= 0.0:
            raise ValueError(f"parameter 'dead_time' must be positive, got {v['dead_time']!r}")
        if self._use_thesis_gains:
            return self._core.ArmPid.from_thesis(
                v["arm_length"], v["arm_mass"], v["load_mass"], v["dead_time"], v["g"],
                c=v["friction"], torque_limit=v["torque_limit"])
        return self._core.ArmPid(v["Kp"], v["Kd"], v["Ki"], v["friction"], v["torque_limit"])

    def _state(self, ctrl):
        if self._integral is None:
            return ctrl.initial_state(self._values["initial_torque"])
        return [self._integral]

    def _bad_input(self):
        for name in self._INPUTS:
            if not math.isfinite(self._values[name]):
                return name
        return None

    def _refresh(self):
        """Recompute the output from the current inputs; keep the last value if impossible."""
        try:
            if self._bad_input() is not None:
                return
            ctrl = self._controller()
            v = self._values
            self._torque = float(ctrl.torque(self._state(ctrl), v["reference"], v["angle"], v["rate"]))
        except Exception:  # noqa: BLE001  (reported by do_step / exit_initialization_mode)
            pass

    def exit_initialization_mode(self):
        try:
            ctrl = self._controller()
            self._integral = float(self._state(ctrl)[0])
            self._refresh()
        except Exception as exc:  # noqa: BLE001
            self._error(f"invalid parameters: {exc}; every do_step will be discarded")

    def do_step(self, current_time, step_size):
        try:
            if not (isinstance(step_size, (int, float)) and math.isfinite(step_size) and step_size > 0):
                self._error(f"do_step(t={current_time!r}): communication step size must be positive "
                            f"and finite, got {step_size!r}; step discarded, state kept")
                return False
            bad = self._bad_input()
            if bad is not None:
                self._error(f"do_step(t={current_time!r}): input '{bad}' must be finite, got "
                            f"{self._values[bad]!r}; step discarded, state kept")
                return False
            try:
                ctrl = self._controller()
                state = self._state(ctrl)
            except ValueError as exc:
                self._error(f"do_step(t={current_time!r}): {exc}; step discarded, state kept")
                return False
            v = self._values
            _, new = ctrl.step(state, v["reference"], v["angle"], v["rate"], step_size)
            self._integral = float(new[0])
            self._refresh()
            return True
        except Exception as exc:  # noqa: BLE001
            self._error(f"do_step(t={current_time!r}) failed: {exc}\n{traceback.format_exc()}")
            return False

    # -- FMU state: registered variables plus the integral ---------------------------------
    def _get_fmu_state(self):
        try:
            state = dict(self._values)
            state["use_thesis_gains"] = self._use_thesis_gains
            state[_STATE_KEY] = {"integral": self._integral, "torque": self._torque}
            return state
        except Exception as exc:  # noqa: BLE001
            self._error(f"get FMU state: {exc}")
            return {}

    def _set_fmu_state(self, state):
        try:
            internal = state[_STATE_KEY]
            integral = internal["integral"]
            integral = None if integral is None else float(integral)
            torque = float(internal["torque"])
            values = {name: float(state[name]) for name in self._values}
            use_thesis = bool(state["use_thesis_gains"])
        except Exception as exc:  # noqa: BLE001
            self._error(f"set FMU state: invalid state ({exc!r}); state unchanged")
            return
        self._values.update(values)
        self._use_thesis_gains = use_thesis
        self._integral = integral
        self._torque = torque

    @staticmethod
    def _fmu_state_to_bytes(state):
        return json.dumps(state).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data):
        try:
            return json.loads(bytes(data).decode("utf-8"))
        except Exception:  # noqa: BLE001
            return {}
