"""FMU: hydrostatic drivetrain of the SSMM (joystick -> four ramped wheel torques).

Thin pythonfmu wrapper: all computation is ``ssmm_core.drivetrain`` (joystick map of the authors'
follow-up model files, torque ramp of thesis §3.2.1). Built by ``python -m harness.build``, which
bundles ``ssmm_core`` into the FMU's resources folder and post-processes modelDescription.xml from
the ``FMI_*`` class attributes below.

Error policy: pythonfmu 0.7 turns any Python exception into fmi2Fatal (and the instance is
destroyed; a later call segfaults), so no method called by the FMI wrapper may raise. Invalid
inputs, step sizes or parameters make ``do_step`` log an error naming the variable and return
False (fmi2Discard); the ramp state and the outputs keep their last valid values.
"""
import json
import math
import sys
import traceback

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

_STATE_KEY = "__ssmm_internal_state__"


class SsmmDrivetrain(Fmi2Slave):
    """Skid-steer hydrostatic drivetrain: joystick map and torque ramp.

    Inputs joystick.accelerator (0..1), joystick.linear and joystick.turn (-1..1; finite values
    outside are saturated). Outputs the ramped torque of the four wheels in the order
    front-right, rear-right, front-left, rear-left (right pair T_lin - T_turn, left pair
    T_lin + T_turn). The outputs are the ramp state: they do not depend directly on the inputs
    (no direct feedthrough); a command held over a step moves them with slope t_max/rise_time
    while their magnitude grows and t_max/fall_time while it shrinks, exactly for any step size.
    """

    description = "SSMM hydrostatic drivetrain: joystick map and torque ramp (thesis §3.2.1)"

    #: unit of every Real variable (harness.fmi_description)
    FMI_UNITS = {
        "joystick.accelerator": "1",
        "joystick.linear": "1",
        "joystick.turn": "1",
        "wheel[1].torque": "N.m",
        "wheel[2].torque": "N.m",
        "wheel[3].torque": "N.m",
        "wheel[4].torque": "N.m",
        "t_max": "N.m",
        "rise_time": "s",
        "fall_time": "s",
    }
    #: output -> inputs it depends on directly (the ramp has no direct feedthrough)
    FMI_OUTPUT_DEPENDENCIES = {f"wheel[{k}].torque": [] for k in range(1, 5)}
    #: initial unknown -> knowns it depends on (initial ramp state is 0: none)
    FMI_INITIAL_DEPENDENCIES = {f"wheel[{k}].torque": [] for k in range(1, 5)}
    FMI_DEFAULT_EXPERIMENT = {"startTime": 0.0, "stopTime": 10.0, "stepSize": 0.001}
    FMI_OPTIONS = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}

    _INPUTS = ("joystick.accelerator", "joystick.linear", "joystick.turn")
    _PARAMS = ("t_max", "rise_time", "fall_time")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # ssmm_core travels in the FMU's resources folder: import it from there
        if self.resources and self.resources not in sys.path:
            sys.path.insert(0, self.resources)
        from ssmm_core import drivetrain

        self._core = drivetrain
        self._values = {
            "joystick.accelerator": 0.0,
            "joystick.linear": 0.0,
            "joystick.turn": 0.0,
            "t_max": drivetrain.T_MAX,
            "rise_time": drivetrain.RISE_TIME,
            "fall_time": drivetrain.FALL_TIME,
        }
        self._ramp = [0.0, 0.0, 0.0, 0.0]  # ramped wheel torques (N m): the internal state

        descr = {
            "joystick.accelerator": "Accelerator (throttle) of the joystick, 0..1, scales the torque",
            "joystick.linear": "Forward/backward joystick deflection, -1..1 (positive forward)",
            "joystick.turn": "Turn joystick deflection, -1..1 (positive: left wheels forward, right backward)",
            "t_max": "Maximum torque per wheel Tmax; also the ramp full scale",
            "rise_time": "Ramp time from 0 to t_max while the torque magnitude grows (thesis 0.2 s)",
            "fall_time": "Ramp time from t_max to 0 while the torque magnitude shrinks (thesis 0.1 s)",
        }
        for name in self._INPUTS:
            self.register_variable(Real(
                name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                description=descr[name], getter=self._getter(name), setter=self._setter(name)),
                nested=False)
        wheels = ("front-right", "rear-right", "front-left", "rear-left")
        for k, wheel in enumerate(wheels):
            self.register_variable(Real(
                f"wheel[{k + 1}].torque", causality=Fmi2Causality.output,
                variability=Fmi2Variability.continuous,
                description=f"Ramped drive torque command of the {wheel} wheel",
                getter=self._wheel_getter(k)), nested=False)
        for name in self._PARAMS:
            self.register_variable(Real(
                name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                description=descr[name], getter=self._getter(name), setter=self._setter(name)),
                nested=False)

    # -- variable access -------------------------------------------------------------------
    def _getter(self, name):
        return lambda: self._values[name]

    def _setter(self, name):
        def set_(value):
            self._values[name] = float(value)
        return set_

    def _wheel_getter(self, k):
        return lambda: self._ramp[k]

    def _error(self, msg):
        self.log(f"{self.instance_name}: {msg}", Fmi2Status.error)

    # never let an exception reach pythonfmu's C++ wrapper (it becomes fmi2Fatal, then a crash)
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

    # -- simulation ------------------------------------------------------------------------
    def _check(self, step_size):
        """None if a step is possible, else the message naming the offending variable."""
        if not (isinstance(step_size, (int, float)) and math.isfinite(step_size) and step_size > 0):
            return f"communication step size must be positive and finite, got {step_size!r}"
        for name in self._INPUTS + self._PARAMS:
            value = self._values[name]
            if not math.isfinite(value):
                return f"variable '{name}' must be finite, got {value!r}"
        for name in self._PARAMS:
            if self._values[name] <= 0.0:
                return f"parameter '{name}' must be positive, got {self._values[name]!r}"
        return None

    def exit_initialization_mode(self):
        try:
            for name in self._PARAMS:
                v = self._values[name]
                if not (math.isfinite(v) and v > 0.0):
                    self._error(f"parameter '{name}' must be positive and finite, got {v!r}; "
                                "every do_step will be discarded")
        except Exception as exc:  # noqa: BLE001
            self._error(f"exit_initialization_mode: {exc}")

    def do_step(self, current_time, step_size):
        try:
            problem = self._check(step_size)
            if problem is not None:
                self._error(f"do_step(t={current_time!r}): {problem}; step discarded, state kept")
                return False
            v = self._values
            drive = self._core.Drivetrain(v["t_max"], v["rise_time"], v["fall_time"])
            new = drive.step(self._ramp, v["joystick.accelerator"], v["joystick.linear"],
                             v["joystick.turn"], step_size)
            self._ramp = [float(x) for x in new]
            return True
        except Exception as exc:  # noqa: BLE001
            self._error(f"do_step(t={current_time!r}) failed: {exc}\n{traceback.format_exc()}")
            return False

    # -- FMU state: registered variables plus the ramp state -------------------------------
    def _get_fmu_state(self):
        try:
            state = {name: value for name, value in self._values.items()}
            state[_STATE_KEY] = {"ramp": list(self._ramp)}
            return state
        except Exception as exc:  # noqa: BLE001
            self._error(f"get FMU state: {exc}")
            return {}

    def _set_fmu_state(self, state):
        try:
            internal = state[_STATE_KEY]
            ramp = [float(x) for x in internal["ramp"]]
            values = {name: float(state[name]) for name in self._values}
            if len(ramp) != 4:
                raise ValueError(f"ramp state has {len(ramp)} entries, expected 4")
        except Exception as exc:  # noqa: BLE001
            self._error(f"set FMU state: invalid state ({exc!r}); state unchanged")
            return
        self._values.update(values)
        self._ramp = ramp

    @staticmethod
    def _fmu_state_to_bytes(state):
        return json.dumps(state).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data):
        try:
            return json.loads(bytes(data).decode("utf-8"))
        except Exception:  # noqa: BLE001  (an invalid state is reported by _set_fmu_state)
            return {}
