"""What the drivetrain models share: the joystick map (thesis §3.2.1), the torque ramp, input
checks, the state helpers and the FMU step's context layout (:mod:`ssmm_core.components.drivetrain`)."""
from __future__ import annotations

import math

import numpy as np
from numba import carray, njit

from ..cabi import f64_pointer
from ...engine.checks import finite as _finite, positive as _positive


def _wheel_model(wheels) -> dict:
    """The plant's wheel as the hydrostatic drive models it: radius (m), inertia about its axle
    (kg m^2: the file's ``[wheels] inertia`` iyy or ``mass``, else a solid cylinder of its radius,
    width and density) and joint friction."""
    if "inertia" in wheels or "mass" in wheels:
        from ...engine.inertia import wheel_spin_inertia

        return {"wheel_radius": float(wheels["radius"]), "wheel_inertia": wheel_spin_inertia(wheels),
                "wheel_friction": float(wheels["viscous_friction"])}
    r, width, density = (float(wheels[k]) for k in ("radius", "width", "density"))
    mass = math.pi * r * r * width * density
    return {"wheel_radius": r, "wheel_inertia": 0.5 * mass * r * r,
            "wheel_friction": float(wheels["viscous_friction"])}


#: turn gain of the joystick torque map (85/30), authors' follow-up model files
TURN_GAIN = 85.0 / 30.0
#: the model of a machine file whose ``[drivetrain]`` names none
DEFAULT_MODEL = "hydrostatic"
#: the drivetrain's joystick inputs (unit 1): name -> description
JOYSTICK = {
    "joystick.accelerator": "Accelerator (throttle) of the joystick, 0..1, scales the torque or speed",
    "joystick.linear": "Forward/backward joystick deflection, -1..1 (positive forward)",
    "joystick.turn": "Turn joystick deflection, -1..1 (positive: left wheels forward, right backward: clockwise seen from above)",
}
#: the joystick's ranges (the ports' ``lo``/``hi``): what a drive refuses outside them (the
#: drives' kernels clip to them too)
JOYSTICK_RANGES = {"joystick.accelerator": dict(lo=0.0, hi=1.0), "joystick.linear": dict(lo=-1.0, hi=1.0),
                   "joystick.turn": dict(lo=-1.0, hi=1.0)}


def side_order(sides, axles=None) -> tuple[tuple, tuple]:
    """``(right, left)``: the wheel indices of each side, front to rear (by axle, then by index);
    ValueError for a side other than "right"/"left" or a side without wheels."""
    sides = tuple(sides)
    axles = tuple(range(1, len(sides) + 1)) if axles is None else tuple(axles)
    if len(axles) != len(sides):
        raise ValueError(f"axles has {len(axles)} entries for {len(sides)} wheels")
    for k, side in enumerate(sides):
        if side not in ("right", "left"):
            raise ValueError(f"sides[{k}] = {side!r}: expected 'right' or 'left'")
    order = []
    for name in ("right", "left"):
        wheels = sorted((k for k, side in enumerate(sides) if side == name), key=lambda k: (axles[k], k))
        if not wheels:
            raise ValueError(f"no wheel on the {name} side: each side's motor needs at least one")
        order.append(tuple(wheels))
    return order[0], order[1]


def input_names(n_wheels: int) -> tuple:
    """The entries of ``advance``'s ``inputs`` array for ``n_wheels`` wheels, in order."""
    return ("accelerator", "linear", "turn") + tuple(f"wheel_rates[{k}]" for k in range(n_wheels))


#: numba options of every kernel here: those of ``kernels.JIT`` (a test checks they agree), not
#: imported from there because the drivetrain FMU does not need the dynamics kernels' import
JIT = dict(cache=True, error_model="numpy")
#: ``advance`` statuses other than 0 (done) and k + 1 (``inputs[k]`` is not finite)
BAD_DT, BAD_STATE, BAD_SHAPE = -1, -2, -3


def status_message(status: int, n_wheels: int) -> str:
    """What a nonzero status of ``advance`` for ``n_wheels`` wheels means, naming the input
    (:func:`input_names`: status k + 1 names entry k)."""
    names = input_names(n_wheels)
    if 1 <= status <= len(names):
        return f"input {names[status - 1]} is not finite"
    return {BAD_DT: "dt must be finite and non-negative", BAD_STATE: "the state is not finite",
            BAD_SHAPE: f"state, inputs ({len(names)},) or torques ({n_wheels},) has the wrong shape",
            0: "done"}.get(status, f"unknown status {status}")


@njit(**JIT)
def _clip(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


@njit(**JIT)
def _joystick(acc, lin, trn, t_max):
    """(T_right, T_left) of :func:`joystick_torques` for finite inputs and t_max > 0."""
    acc = _clip(acc, 0.0, 1.0)
    lin = _clip(lin, -1.0, 1.0)
    trn = _clip(trn, -1.0, 1.0)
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


def joystick_torques(accelerator, linear, turn, t_max) -> tuple[float, float]:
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
    acc, lin = _finite("accelerator", accelerator), _finite("linear", linear)
    trn, t_max = _finite("turn", turn), _positive("t_max", t_max)
    return _joystick(acc, lin, trn, t_max)


def wheel_commands(accelerator, linear, turn, t_max, sides) -> np.ndarray:
    """The wheel torque commands (N m) in wheel order: T_right on the wheels whose side is
    "right", T_left on the others (``sides``: each wheel's, a machine's ``[wheels] sides``)."""
    t_right, t_left = joystick_torques(accelerator, linear, turn, t_max)
    return np.array([t_right if side == "right" else t_left for side in sides], dtype=float)


@njit(**JIT)
def _ramp(y, u, dt, rise_rate, fall_rate):
    """:func:`ramp_scalar`, compiled."""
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


def ramp_scalar(y: float, u: float, dt: float, rise_rate: float, fall_rate: float) -> float:
    """Exact rate-limited move of one torque ``y`` toward the command ``u`` over ``dt`` seconds.

    The path is piecewise linear: while ``|y|`` decreases (moving toward zero, including the part
    of a sign reversal before zero) the slope is ``fall_rate``; while ``|y|`` increases (away from
    zero) it is ``rise_rate`` (both N m/s, positive). ``u`` is held constant during ``dt``.
    """
    return _ramp(float(y), float(u), float(dt), float(rise_rate), float(fall_rate))


@njit(**JIT)
def _ramp_in_place(y, u, dt, rise_rate, fall_rate):
    """Every entry of ``y`` ramped toward the same entry of ``u`` (:meth:`TorqueRamp.step`)."""
    for k in range(y.shape[0]):
        y[k] = _ramp(y[k], u[k], dt, rise_rate, fall_rate)


class TorqueRamp:
    """Rate limiter of the wheel torque commands (thesis §3.2.1), exact for any step ``dt``.

    Definition (chosen, fixed): the ramped torque ``y`` of each wheel follows its command ``u``
    with a constant slope,

    * ``rise_rate = full_scale / rise_time`` (the Cat 262C's 1976.4 N m / 0.2 s = 9882 N m/s) while
      the torque magnitude ``|y|`` grows (y moves away from zero),
    * ``fall_rate = full_scale / fall_time`` (the Cat 262C's 1976.4 N m / 0.1 s = 19764 N m/s) while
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

    def __init__(self, full_scale, rise_time, fall_time):
        self.full_scale = _positive("full_scale", full_scale)
        self.rise_time = _positive("rise_time", rise_time)
        self.fall_time = _positive("fall_time", fall_time)
        self.rise_rate = self.full_scale / self.rise_time
        self.fall_rate = self.full_scale / self.fall_time

    def initial_state(self, n: int, value=0.0) -> np.ndarray:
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
        out = np.array(y, dtype=float)
        _ramp_in_place(out, np.array(u, dtype=float), dt, self.rise_rate, self.fall_rate)
        return out


def _finite_list(name, values) -> list:
    """``values`` (1-D) as a list of floats; ValueError naming the first non-finite entry.
    Python floats, not numpy: the ramp runs every communication step on four scalars (one sum
    checks them all; the entries are looked at one by one only when it is not finite)."""
    try:
        out = values.tolist() if values.__class__ is np.ndarray else [float(v) for v in values]
        total = sum(out)
    except TypeError:
        raise ValueError(f"{name} must be a one-dimensional sequence of numbers, "
                         f"got shape {np.shape(values)}") from None
    if not math.isfinite(total):  # a non-finite entry, or finite ones whose sum overflows
        for i, v in enumerate(out):
            if not math.isfinite(v):
                raise ValueError(f"{name}[{i}] must be finite, got {v!r}")
    return out


def _copy(state, entries) -> np.ndarray:
    """A new float64 array of a checked state (``entries``: its values as a list)."""
    return state.copy() if state.__class__ is np.ndarray and state.dtype is _FLOAT64 else np.array(entries)


_FLOAT64 = np.dtype(float)


@njit(**JIT)
def _refusal(state, n_state, inputs, dt, torques, n_wheels):
    """The status ``advance`` refuses a step with (0: none): shapes, inputs, dt, then state."""
    if state.shape[0] != n_state or inputs.shape[0] != 3 + n_wheels or torques.shape[0] != n_wheels:
        return BAD_SHAPE
    for k in range(3 + n_wheels):
        if not math.isfinite(inputs[k]):
            return k + 1
    if not (math.isfinite(dt) and dt >= 0.0):
        return BAD_DT
    for k in range(n_state):
        if not math.isfinite(state[k]):
            return BAD_STATE
    return 0


#: ctx entries of a model's FMU step (``native_step.drivetrain_context``): the reals and stale
#: arrays, the first of the 3 + n input slots (accelerator, linear, turn, n wheel rates), the
#: first of the n torque slots, the model's state and parameter arrays (with their lengths) and n,
#: the wheels: arrays only, so that one ctx layout serves every model
(DT_REALS, DT_N_REALS, DT_STALE, DT_IN_SLOT, DT_OUT_SLOT, DT_STATE, DT_N_STATE, DT_PARAMS, DT_N_PARAMS,
 DT_N_WHEELS, DT_CTX_SIZE) = range(11)


@njit(inline="always", **JIT)
def fmu_step(ctx_ptr, h, advance):
    """A model's FMU step (``DriveModel.entry``): its kernel ``advance`` over ``h`` s on the
    buffers the ctx points at, state and torques in place; refused (-1) unless 0 < h < inf,
    else the kernel's status (nonzero: refused, nothing changed)."""
    ctx = carray(ctx_ptr, (DT_CTX_SIZE,))
    if not (h > 0.0 and h < math.inf):
        return -1
    reals = carray(f64_pointer(ctx[DT_REALS]), (ctx[DT_N_REALS],))
    p = carray(f64_pointer(ctx[DT_PARAMS]), (ctx[DT_N_PARAMS],))
    state = carray(f64_pointer(ctx[DT_STATE]), (ctx[DT_N_STATE],))
    inputs = reals[ctx[DT_IN_SLOT]:ctx[DT_IN_SLOT] + 3 + ctx[DT_N_WHEELS]]
    torques = reals[ctx[DT_OUT_SLOT]:ctx[DT_OUT_SLOT] + ctx[DT_N_WHEELS]]
    return advance(p, state, inputs, h, torques)


def _side_codes(sides) -> list:
    return [0.0 if side == "right" else 1.0 for side in sides]


def _frozen(values) -> np.ndarray:
    """A model's parameters as the read-only float64 array its kernels take."""
    p = np.array(values, dtype=float)
    p.setflags(write=False)
    return p


def _nonnegative(name, value) -> float:
    value = _finite(name, value)
    if value < 0.0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return value
