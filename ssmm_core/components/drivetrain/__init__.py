"""Hydrostatic drivetrain of the Cat 262C (thesis §3.2.1, fig. 3.2): two models.

No FMI. Each model's step is one compiled kernel (numba, no fastmath: IEEE results, the same
operations in the same order as the readable Python they replaced), reached either through
``step`` (checks every argument, returns a new state) or through ``advance`` (in place,
for the FMU's steps). The models (``[drivetrain] model`` in ``data/cat262c.toml``):

* ``"hydrostatic"`` (default), :class:`HydrostaticDrive`: the joystick sets each side's wheel
  speed (:func:`side_fractions`, scaled by the accelerator and the top speed), ramped at the
  measured 0.2 s up / 0.1 s down of §3.2.1; each wheel's hydraulic motor tracks it with a
  speed loop (proportional + integral, torque limited to Tmax). It reaches its speed in about
  0.2 s, stops in 0.1-0.2 s and holds the machine on a slope at neutral, as the real drive does.
  A step runs that loop internally on a model of the wheels corrected by the measured rates, so
  that it couples stably to the plant at any communication step (docs/coupling.md).
* ``"torque"``, :class:`Drivetrain`: the thesis's torque model. :func:`joystick_torques` maps the
  joystick to the torque of the right and left wheel pairs, exactly as the authors' follow-up
  model files do (``docs/conventions.md``, "Reference facts"), and :class:`TorqueRamp`
  rate-limits each wheel's torque; the viscous c of eq. 3.1 is the plant's wheel friction.
  At neutral the torque is zero: the machine coasts, and rolls down a slope.

Each model is declared once (:class:`DriveModel`, :func:`register`), in a module of its own
(``hydrostatic.py``, ``torque.py``; what they share is in ``common.py``, the declarations' type and
what is derived from them in ``registry.py``): its parameters (ports, ``ssmm_core.components.ports``) with their units, defaults and
ranges, its kernel and its FMU step; the drivetrain FMU's variables (:func:`ports`),
:func:`drivetrain_from_parameters` and the scenarios' ranges read :data:`MODELS`. No machine
file is read here: the defaults are functions of the machine the caller passes (a
``ssmm_core.parsers.machine.Machine``, or its parameter dictionary), and the classes take
every value explicitly.

Both have the same interface: ``initial_state()``, ``step(state, accelerator, linear, turn,
dt, wheel_rates)`` (a new state; the wheel rates at the start of the step, rad/s, are used by
the hydrostatic drive only) and ``torques(state)`` (one torque per wheel, N m). The state is a plain
numpy array that callers own, save and restore. ``advance(state, inputs, dt, torques)`` is the
same step in place: ``inputs`` is a float64 array ordered as :func:`input_names`, ``torques`` a
float64 array (n_wheels,) it writes; it returns a status (0: done; see :func:`status_message`). The
models are immutable after construction: their parameters are packed once into a float64 array
for the kernels.

Wheel order: the machine file's (the Cat 262C's front-right, rear-right, front-left,
rear-left). The wheels on the right side get ``T_right``, those on the left ``T_left``.

Input policy (chosen and fixed): a non-finite input raises :class:`ValueError` naming the
variable (``advance`` refuses the step instead, with a status naming it); finite inputs outside
their range are *saturated* like a physical joystick: ``accelerator`` is clipped to [0, 1],
``linear`` and ``turn`` to [-1, 1]. Clipping (rather than raising) keeps interpolated or slightly
noisy co-simulation inputs (1.0000000001) usable.
"""
from __future__ import annotations

import importlib
import pkgutil

from .common import (BAD_DT, BAD_SHAPE, BAD_STATE, DEFAULT_MODEL, DT_CTX_SIZE, DT_IN_SLOT, DT_N_PARAMS, DT_N_REALS,
                     DT_N_STATE, DT_N_WHEELS, DT_OUT_SLOT, DT_PARAMS, DT_REALS, DT_STALE, DT_STATE, JIT, JOYSTICK,
                     TURN_GAIN, TorqueRamp, _clip, _refusal, fmu_step, input_names, joystick_torques, ramp_scalar,
                     side_order, status_message, wheel_commands)
from .registry import (COMMON, MODELS, DriveModel, KernelDrive, Parameter, declarations, drivetrain_from_parameters,
                       file_keys, file_parameters, fmu_parameters, per_wheel_parameters, ports, register,
                       wheel_parameter_names)
# the models register themselves in this order (the FMU's ``model`` parameter lists them so)
from .hydrostatic import (INTEGRAL_BAND, HydrostaticDrive, _side_fractions, hd_state_layout, internal_steps,
                          load_filter_steps, side_fractions)
from .torque import Drivetrain

# every other module of this folder is a model that registers itself: a new drivetrain is one file
for _module in pkgutil.iter_modules(__path__):
    if _module.name not in ("common", "registry"):
        importlib.import_module(f"{__name__}.{_module.name}")

__all__ = [
    "BAD_DT", "BAD_SHAPE", "BAD_STATE", "COMMON", "DEFAULT_MODEL", "DriveModel", "Drivetrain", "HydrostaticDrive",
    "INTEGRAL_BAND", "JIT", "JOYSTICK", "KernelDrive", "MODELS", "Parameter", "TURN_GAIN", "TorqueRamp",
    "declarations", "drivetrain_from_parameters", "file_keys", "file_parameters", "fmu_parameters", "fmu_step",
    "hd_state_layout", "input_names", "internal_steps", "joystick_torques", "load_filter_steps",
    "per_wheel_parameters", "ports", "ramp_scalar", "register", "side_fractions", "side_order", "status_message",
    "wheel_commands", "wheel_parameter_names",
] + [n for n in dir() if n.startswith("DT_")]
