"""Hydrostatic drivetrain of the Cat 262C: joystick map and torque ramp (thesis §3.2.1).

Pure Python, no FMI, no numba. Two pieces:

* :func:`joystick_torques` maps the operator joystick (accelerator, linear, turn) to the torque
  command of the right and left wheel pairs, exactly as the authors' follow-up model files do
  (``docs/conventions.md``, "Reference facts").
* :class:`TorqueRamp` rate-limits each wheel's torque command, reproducing the measured
  0.2 s acceleration / 0.1 s deceleration periods of §3.2.1. Its state is a plain numpy array
  (the current ramped torque of every wheel) that callers own, save and restore.

Wheel order (fixed convention): front-right, rear-right, front-left, rear-left. The right pair
gets ``T_right``, the left pair ``T_left``.

Input policy (chosen and fixed): a non-finite input raises :class:`ValueError` naming the
variable; finite inputs outside their range are *saturated* like a physical joystick:
``accelerator`` is clipped to [0, 1], ``linear`` and ``turn`` to [-1, 1]. Clipping (rather than
raising) keeps interpolated or slightly noisy co-simulation inputs (1.0000000001) usable.
"""
from __future__ import annotations

import math

import numpy as np

from .checks import finite as _finite, positive as _positive

#: maximum torque per wheel (N m), authors' follow-up model files
T_MAX = 1976.4
#: turn gain of the joystick map (85/30), authors' follow-up model files
TURN_GAIN = 85.0 / 30.0
#: time to ramp from 0 to full scale when the torque magnitude rises (s), thesis §3.2.1
RISE_TIME = 0.2
#: time to ramp from full scale to 0 when the torque magnitude falls (s), thesis §3.2.1
FALL_TIME = 0.1
#: number of wheels and their order
WHEELS = ("front_right", "rear_right", "front_left", "rear_left")
#: index of the wheels driven by T_right and by T_left
RIGHT = (0, 1)
LEFT = (2, 3)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def joystick_torques(accelerator, linear, turn, t_max=T_MAX) -> tuple[float, float]:
    """Joystick to wheel-pair torque command ``(T_right, T_left)`` in N m.

    The rule (authors' follow-up model files, docs/conventions.md):

    1. saturate: accelerator to [0, 1]; linear, turn to [-1, 1] (module docstring);
    2. if ``|linear| + |turn| > 1`` both are divided by that sum;
    3. ``T_lin = t_max * accelerator * linear``;
       ``T_turn = t_max * accelerator * (85/30) * turn``, its magnitude capped at
       ``t_max * |turn|`` (sign kept);
    4. if ``|T_lin| + |T_turn| > t_max`` both are scaled so the sum is ``t_max``;
    5. right wheels ``T_lin - T_turn``, left wheels ``T_lin + T_turn``.

    Positive ``turn`` drives the left pair harder than the right pair: with wheel axes along +y
    and positive torque driving forward, the machine turns right (clockwise seen from above).
    Raises ValueError for a non-finite input or a non-positive ``t_max``.
    """
    acc = _clip(_finite("accelerator", accelerator), 0.0, 1.0)
    lin = _clip(_finite("linear", linear), -1.0, 1.0)
    trn = _clip(_finite("turn", turn), -1.0, 1.0)
    t_max = _positive("t_max", t_max)

    s = abs(lin) + abs(trn)
    if s > 1.0:
        lin /= s
        trn /= s
    t_lin = t_max * acc * lin
    t_turn = t_max * acc * TURN_GAIN * trn
    cap = t_max * abs(trn)
    if abs(t_turn) > cap:
        t_turn = math.copysign(cap, t_turn)
    total = abs(t_lin) + abs(t_turn)
    if total > t_max:
        k = t_max / total
        t_lin *= k
        t_turn *= k
    return t_lin - t_turn, t_lin + t_turn


def wheel_commands(accelerator, linear, turn, t_max=T_MAX) -> np.ndarray:
    """The four wheel torque commands (N m), order front-right, rear-right, front-left, rear-left."""
    t_right, t_left = joystick_torques(accelerator, linear, turn, t_max)
    return np.array([t_right, t_right, t_left, t_left], dtype=float)


def ramp_scalar(y: float, u: float, dt: float, rise_rate: float, fall_rate: float) -> float:
    """Exact rate-limited move of one torque ``y`` toward the command ``u`` over ``dt`` seconds.

    The path is piecewise linear: while ``|y|`` decreases (moving toward zero, including the part
    of a sign reversal before zero) the slope is ``fall_rate``; while ``|y|`` increases (away from
    zero) it is ``rise_rate`` (both N m/s, positive). ``u`` is held constant during ``dt``.
    """
    if y == u or dt <= 0.0:
        return u if y == u else y
    if y * u < 0.0 or abs(u) < abs(y):
        # magnitude falls: toward u (same sign) or toward zero first (sign reversal)
        target = u if y * u >= 0.0 else 0.0
        t_fall = abs(y - target) / fall_rate
        if dt < t_fall:
            return y - math.copysign(fall_rate * dt, y)
        dt -= t_fall
        y = target
        if y == u:
            return u
    # magnitude rises: from y (zero or same sign as u, |y| < |u|) toward u
    t_rise = abs(u - y) / rise_rate
    if dt < t_rise:
        return y + math.copysign(rise_rate * dt, u - y)
    return u


class TorqueRamp:
    """Rate limiter of the wheel torque commands (thesis §3.2.1), exact for any step ``dt``.

    Definition (chosen, fixed): the ramped torque ``y`` of each wheel follows its command ``u``
    with a constant slope,

    * ``rise_rate = full_scale / rise_time`` (default 1976.4 N m / 0.2 s = 9882 N m/s) while the
      torque magnitude ``|y|`` grows (y moves away from zero),
    * ``fall_rate = full_scale / fall_time`` (default 1976.4 N m / 0.1 s = 19764 N m/s) while
      ``|y|`` shrinks (y moves toward zero; a sign reversal first falls to zero, then rises).

    So a step from 0 to the full-scale torque ``Tmax`` takes exactly 0.2 s, from ``Tmax`` back to
    0 exactly 0.1 s, and a smaller step proportionally less (a slope limit, not a fixed ramp
    time). The thesis measured its 0.2 s / 0.1 s periods on the machine's speed; the follow-up
    model files apply the ramp before the drivetrain, so the slope is referred to the full joystick
    scale. Callers who prefer "every step takes 0.2 s" at a given accelerator can pass
    ``full_scale = Tmax * accelerator``.

    The command is held constant over each step (zero-order hold) and the ramp is piecewise
    linear, so ``step(s, u, a + b) == step(step(s, u, a), u, b)`` up to rounding: no
    integration error, any ``dt``.

    State: a plain float array of the current ramped torques, one entry per wheel
    (:meth:`initial_state`); :meth:`step` returns a new array and never mutates its input.
    """

    def __init__(self, full_scale=T_MAX, rise_time=RISE_TIME, fall_time=FALL_TIME):
        self.full_scale = _positive("full_scale", full_scale)
        self.rise_time = _positive("rise_time", rise_time)
        self.fall_time = _positive("fall_time", fall_time)
        self.rise_rate = self.full_scale / self.rise_time
        self.fall_rate = self.full_scale / self.fall_time

    def initial_state(self, n: int = len(WHEELS), value=0.0) -> np.ndarray:
        """State of ``n`` wheels all at torque ``value`` (default 0: machine at rest)."""
        return np.full(int(n), _finite("value", value), dtype=float)

    def step(self, state, command, dt) -> np.ndarray:
        """Ramped torques after ``dt`` seconds of constant ``command`` (same shape as state).

        Raises ValueError for non-finite state/command entries, a shape mismatch or ``dt < 0``
        (``dt == 0`` returns a copy of the state).
        """
        y, u = _finite_list("state", state), _finite_list("command", command)
        if len(u) != len(y):
            raise ValueError(f"command shape ({len(u)},) does not match state shape ({len(y)},)")
        dt = _finite("dt", dt)
        if dt < 0.0:
            raise ValueError(f"dt must be non-negative, got {dt!r}")
        rise, fall = self.rise_rate, self.fall_rate
        return np.array([ramp_scalar(a, b, dt, rise, fall) for a, b in zip(y, u)])


def _finite_list(name, values) -> list:
    """``values`` (1-D) as a list of floats; ValueError naming the first non-finite entry.
    Python floats, not numpy: the ramp runs every communication step on four scalars."""
    try:
        out = [float(v) for v in (values.tolist() if isinstance(values, np.ndarray) else values)]
    except TypeError:
        raise ValueError(f"{name} must be a one-dimensional sequence of numbers, "
                         f"got shape {np.shape(values)}") from None
    if not all(map(math.isfinite, out)):
        i = next(i for i, v in enumerate(out) if not math.isfinite(v))
        raise ValueError(f"{name}[{i}] must be finite, got {out[i]!r}")
    return out


class Drivetrain:
    """Joystick map followed by the torque ramp: the whole hydrostatic drivetrain.

    ``step(state, accelerator, linear, turn, dt)`` returns the new ramped wheel torques
    (state = the ramp state, a plain array of 4 torques in wheel order).
    """

    def __init__(self, t_max=T_MAX, rise_time=RISE_TIME, fall_time=FALL_TIME, full_scale=None):
        self.t_max = _positive("t_max", t_max)
        self.ramp = TorqueRamp(self.t_max if full_scale is None else full_scale, rise_time, fall_time)

    def initial_state(self) -> np.ndarray:
        return self.ramp.initial_state(len(WHEELS))

    def command(self, accelerator, linear, turn) -> np.ndarray:
        return wheel_commands(accelerator, linear, turn, self.t_max)

    def step(self, state, accelerator, linear, turn, dt) -> np.ndarray:
        t_right, t_left = joystick_torques(accelerator, linear, turn, self.t_max)
        return self.ramp.step(state, (t_right, t_right, t_left, t_left), dt)


#: the drivetrain FMU's parameters, declared once: name -> (unit, default, description)
FMU_PARAMETERS = {
    "t_max": ("N.m", T_MAX, "Maximum torque per wheel Tmax; also the ramp full scale"),
    "rise_time": ("s", RISE_TIME, "Ramp time from 0 to t_max while the torque magnitude grows (thesis 0.2 s)"),
    "fall_time": ("s", FALL_TIME, "Ramp time from t_max to 0 while the torque magnitude shrinks (thesis 0.1 s)"),
}


def drivetrain_from_parameters(values: dict) -> Drivetrain:
    """The Drivetrain of FMU parameter values (names of :data:`FMU_PARAMETERS`; missing ones take
    their default); ValueError naming a non-finite or non-positive one."""
    v = {name: values.get(name, default) for name, (_, default, _) in FMU_PARAMETERS.items()}
    return Drivetrain(v["t_max"], v["rise_time"], v["fall_time"])
