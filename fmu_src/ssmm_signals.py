"""FMU: the scenario's signals (joystick, arm reference, terrain plane) for a self-contained system.

Thin pythonfmu wrapper around ``ssmm_core.components.signals``: the String parameter ``signals`` holds every
signal as breakpoints (JSON ``{"joystick.linear": [[t, value], ...], ...}``, linear in between,
constant outside); the outputs play them. An exported SSP (``ssmm export-ssp``) wires these
outputs to the drivetrain, the PID and the plant, so the archive has no inputs left at the
system boundary and runs unchanged in any SSP tool. An output the parameter does not name keeps
its start value (joystick and arm reference 0, terrain: the plane z = 0).
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # this FMU's resources folder
from _fmu_bundle import Bundle  # noqa: E402 - standard library only: runs before any other import

_bundle = Bundle(__file__)  # the Python environment first, then this FMU's own code (_fmu_bundle)
SsmmSlave = _bundle.slave_base().SsmmSlave
import numpy as np  # noqa: E402

signals = _bundle.core("components.signals")
native_step = _bundle.core("components.native_step")

_OUTPUTS = [p.name for p in signals.OUTPUTS]


class SsmmSignals(SsmmSlave):
    """Scenario signals: breakpoints in, their values at the communication points out.

    At initialisation the outputs are the signals at the start time; after a step from t to
    t + h they are the signals at t + h (no inputs, no internal state besides the time)."""

    description = "SSMM scenario signals: joystick, arm reference and terrain plane from breakpoints"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.add_ports(signals.ports())  # no inputs
        self._signals = None
        self._start = 0.0

    def port_options(self, port):
        # initially: the signals at the start time
        return {"initial_depends_on": ["signals"]} if port.causality == "output" else {}

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._start = float(start_time or 0.0)

    def initialise(self):
        self._signals = signals.Signals.from_json(self.values["signals"])
        unknown = sorted(set(self._signals.names) - set(_OUTPUTS))
        if unknown:
            raise ValueError(f"parameter 'signals' names {unknown}, which are not outputs of this FMU "
                             f"(outputs: {', '.join(_OUTPUTS)})")
        self._signals.check(signals.OUTPUTS)
        self.values.update(self._signals.at(self._start))
        self._bind()

    def _bind(self):
        """The context of the compiled step (native_step.signals_step), updated in place."""
        self._packed = self._signals.packed()
        self._slots = np.array([self.values.slot[n] for n in self._signals.names], dtype=np.int64)
        ctx = native_step.signals_context(self._packed, self._slots, self.values.freeze(), self._stale)
        if getattr(self, "_ctx", None) is None:
            self._ctx = ctx
        else:
            self._ctx[:] = ctx  # the native loader holds its address

    def native_model(self):
        return native_step.signals_step().address, 0, self._ctx

    def restore_internal_state(self, state):
        self._signals = signals.Signals.from_json(self.values["signals"])
        self._bind()

    def step(self, current_time, step_size):
        self.values.update(self._signals.at(current_time + step_size))
        return None
