"""The ``"torque"`` drivetrain model (:class:`Drivetrain`): the thesis's torque map, ramped; its
kernels and its declaration (:mod:`ssmm_core.components.drivetrain`)."""
from __future__ import annotations

import numpy as np
from numba import njit

from ...engine.checks import finite as _finite, finite_all, positive as _positive
from .common import (JIT, TorqueRamp, _copy, _finite_list, _frozen, _joystick, _ramp, _refusal, _side_codes, fmu_step,
                     side_order, wheel_commands)
from .registry import COMMON, DriveModel, KernelDrive, register


# the torque model's parameter array: then n_wheels and each wheel's side (0 right, 1 left)
_TM_T_MAX, _TM_RISE, _TM_FALL, _TM_N = 0, 1, 2, 3


@njit(**JIT)
def _torque_step(p, x, acc, lin, trn, dt):
    """The torque model's step, state ``x`` (n_wheels,) in place: joystick map, then the ramp
    (T_right on the right side's wheels, T_left on the left side's)."""
    t_right, t_left = _joystick(acc, lin, trn, p[_TM_T_MAX])
    rise, fall = p[_TM_RISE], p[_TM_FALL]
    for k in range(int(p[_TM_N])):
        x[k] = _ramp(x[k], t_right if p[_TM_N + 1 + k] == 0.0 else t_left, dt, rise, fall)


@njit(**JIT)
def _torque_advance(p, x, inputs, dt, torques):
    """:meth:`Drivetrain.advance`: status, ``x`` (n_wheels,) and ``torques`` (n_wheels,) in place."""
    n = int(p[_TM_N])
    status = _refusal(x, n, inputs, dt, torques, n)
    if status == 0:
        _torque_step(p, x, inputs[0], inputs[1], inputs[2], dt)
        for k in range(n):
            torques[k] = x[k]
    return status


class Drivetrain(KernelDrive):
    """The thesis's torque model: joystick map followed by the torque ramp.

    ``step(state, accelerator, linear, turn, dt)`` returns the new ramped wheel torques
    (state = the ramp state, a plain array of one torque per wheel in wheel order).
    ``sides``: the side ("right"/"left") of each wheel (a machine's ``[wheels] sides``).
    ``advance`` ignores the wheel rates, but they must be finite, as every input of the FMU.
    """

    model = "torque"

    def __init__(self, t_max, rise_time, fall_time, full_scale=None, *, sides):
        self.t_max = _positive("t_max", t_max)
        self.ramp = TorqueRamp(self.t_max if full_scale is None else full_scale, rise_time, fall_time)
        self.sides = tuple(sides)
        side_order(self.sides)  # ValueError for a bad side or a side without wheels
        self.n_wheels = len(self.sides)
        self._params = _frozen([self.t_max, self.ramp.rise_rate, self.ramp.fall_rate, self.n_wheels,
                                *_side_codes(self.sides)])

    def initial_state(self) -> np.ndarray:
        return self.ramp.initial_state(self.n_wheels)

    def command(self, accelerator, linear, turn) -> np.ndarray:
        return wheel_commands(accelerator, linear, turn, self.t_max, self.sides)

    def step(self, state, accelerator, linear, turn, dt, wheel_rates=None) -> np.ndarray:
        """The ramped torques after ``dt`` (``wheel_rates`` unused: a torque source).
        ValueError naming a non-finite input or state entry, a state not of one entry per wheel, dt < 0."""
        acc, lin, trn = finite_all(("accelerator", "linear", "turn"), accelerator, linear, turn)
        x = _finite_list("state", state)
        if len(x) != self.n_wheels:
            raise ValueError(f"command shape ({self.n_wheels},) does not match state shape ({len(x)},)")
        dt = _finite("dt", dt)
        if dt < 0.0:
            raise ValueError(f"dt must be non-negative, got {dt!r}")
        out = _copy(state, x)
        _torque_step(self._params, out, acc, lin, trn, dt)
        return out

    def torques(self, state) -> np.ndarray:
        """The wheel torques (N m) of a state: the ramp state itself."""
        return np.asarray(state, dtype=float)


def _torque_entry(ctx_ptr, t, h):  # the FMU step (DriveModel.entry)
    return fmu_step(ctx_ptr, h, _torque_advance)


register(DriveModel(
    "torque", "the thesis's torque model (joystick -> ramped torque; viscous c in the wheel joints)",
    parameters=COMMON, build=lambda v, sides, axles: Drivetrain(**v, sides=sides),
    advance=_torque_advance, entry=_torque_entry))
