"""The SSMM slaves in FMI 3.0: the same slave as FMI 2.0, served to pythonfmu3's wrapper.

Bundled in every FMU's ``resources`` folder; an FMI 3.0 FMU's ``_fmu_bundle.Bundle.slave_base``
returns this module instead of ``_slave_base``. Its :class:`SsmmSlave` is ``_slave_base.SsmmSlave``
(variables from the component's ports, checked calls, the float64 buffer of the native loader's
fast path, the compiled step, the FMU state) with the method names pythonfmu3's C++ wrapper
calls: ``get_float64`` / ``set_float64`` for the Real variables (FMI 3.0 Float64), ``get_int32`` /
``set_int32`` for the Integer ones (Int32); Boolean and String keep their names, and so do the
life cycle and FMU state methods. The value references are the FMI 2.0 ones and the model
description is the FMI 2.0 one rewritten (``_model_description3.from_fmi2``). The native loader is
``binaries/x86_64-linux/<model>.so`` (``native/fmi3_loader.c``), with the same ``ssmm_*`` functions.
"""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

_base = sys.modules.get(__name__.replace("_slave_base3", "_slave_base"))  # the bundled FMI 2.0 base
if _base is None:
    _base = importlib.import_module("_slave_base")

#: the folder of an FMI 3.0 FMU's binary for this platform
BINARIES = "x86_64-linux"
#: FMI 2.0 call names in the slave's messages -> their FMI 3.0 names
_CALLS = {"fmi2SetReal": "fmi3SetFloat64", "fmi2SetInteger": "fmi3SetInt32", "fmi2SetBoolean": "fmi3SetBoolean",
          "fmi2SetString": "fmi3SetString", "fmi2ExitInitializationMode": "fmi3ExitInitializationMode",
          "fmi2Reset": "fmi3Reset", "fmi2DoStep": "fmi3DoStep", "fmi2Terminate": "fmi3Terminate", "FMI 2.0": "FMI 3.0"}


class SsmmSlave(_base.SsmmSlave):
    """``_slave_base.SsmmSlave`` under the names of pythonfmu3's wrapper (module docstring)."""

    def __init__(self, **kwargs):
        kwargs.pop("logger", None)  # pythonfmu3 passes its C++ logger's address: the log queue is used
        super().__init__(**kwargs)
        self._time = 0.0  # the FMU's time where the native loader does not keep it (s)
        if self.resources:  # pythonfmu3 inserts the resources folder at every instantiation
            _drop_repeated_path(self.resources)

    def _loader(self):
        if self.resources is None:
            return None
        path = str(Path(self.resources).parent / "binaries" / BINARIES / f"{type(self).__name__}.so")
        if path not in _base._LOADERS:
            try:
                _base._LOADERS[path] = _base.ctypes.CDLL(path) if Path(path).is_file() else None
            except OSError:
                _base._LOADERS[path] = None
        return _base._LOADERS[path]

    def log(self, msg, status=None, category=None, debug=False):
        """Queue ``msg`` for the host's logger as pythonfmu3's wrapper reads it (a ``debug`` field,
        which pythonfmu's messages lack; the statuses are numbered alike in FMI 2.0 and 3.0)."""
        status = _base.Fmi2Status.ok if status is None else status
        if category is None:
            category = f"logStatus{status.name.capitalize()}"
            category = category if category in self.log_categories else "logAll"
        self.log_queue.append(_Message(int(status), category, msg, bool(debug)))

    def error(self, message):
        for old, new in _CALLS.items():
            message = message.replace(old, new)
        super().error(message)

    def to_xml(self, model_options=None):
        """The FMI 3.0 model description: the FMI 2.0 one rewritten (``_model_description3``)."""
        import _model_description3 as md3  # only when building

        return md3.from_fmi2(super().to_xml(model_options))

    # -- pythonfmu3's names ------------------------------------------------------------------
    def get_float64(self, vrs):
        """The Float64 values of ``vrs``; the independent variable ``time`` (FMI 3.0 requires it;
        its value reference follows the others', ``_model_description3``) is the FMU's current time."""
        time_vr = len(self.vars)
        if time_vr not in vrs:
            return self.get_real(vrs)
        others = self.get_real([vr for vr in vrs if vr != time_vr])
        now = self._loader_time()
        now = self._time if now is None else now
        return [now if vr == time_vr else others.pop(0) for vr in vrs]

    def do_step(self, current_time, step_size):
        ok = super().do_step(current_time, step_size)
        if ok:  # the time without the native loader (which keeps it itself)
            self._time = current_time + step_size
        return ok

    def set_float64(self, vrs, values):
        return self.set_real(vrs, values)

    def get_int32(self, vrs):
        return self.get_integer(vrs)

    def set_int32(self, vrs, values):
        return self.set_integer(vrs, values)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        """FMI 3.0 has none (the start time comes with fmi3EnterInitializationMode)."""

    def set_time(self, time):
        """Model Exchange only (never called: the loader refuses fmi3SetTime)."""


class _Message:
    """One queued log message (pythonfmu3's LogMsg fields)."""

    __slots__ = ("status", "category", "msg", "debug")

    def __init__(self, status, category, msg, debug):
        self.status, self.category, self.msg, self.debug = status, category, msg, debug


def _drop_repeated_path(folder: str):
    first = sys.path.index(folder) if folder in sys.path else -1
    sys.path[:] = [p for i, p in enumerate(sys.path) if p != folder or i == first]
