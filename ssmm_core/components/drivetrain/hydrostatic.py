"""The ``"hydrostatic"`` drivetrain model (:class:`HydrostaticDrive`): speed-controlled hydraulic
motors, its kernels and its declaration (:mod:`ssmm_core.components.drivetrain`)."""
from __future__ import annotations

import math
from typing import Callable

import numpy as np
from numba import njit

from ..ports import tables
from ...engine.checks import finite as _finite, finite_all, positive as _positive
from .common import (JIT, _clip, _copy, _finite_list, _frozen, _nonnegative, _ramp, _refusal, _wheel_model, fmu_step,
                     side_order)
from .registry import COMMON, WITHIN_T_MAX, DriveModel, KernelDrive, Parameter, _NONNEG, _POSITIVE, register


@njit(**JIT)
def _side_fractions(lin, trn, turn_gain):
    """:func:`side_fractions` of finite inputs."""
    lin = _clip(lin, -1.0, 1.0)
    trn = _clip(trn, -1.0, 1.0)
    s = abs(lin) + abs(trn)
    if s > 1.0:
        lin, trn = lin / s, trn / s
    right, left = lin - turn_gain * trn, lin + turn_gain * trn
    m = max(abs(right), abs(left))
    return (right / m, left / m) if m > 1.0 else (right, left)


def side_fractions(linear, turn, turn_gain) -> tuple[float, float]:
    """Joystick to the speed fractions ``(right, left)`` of the hydrostatic drive, in [-1, 1].

    linear, turn saturated to [-1, 1] and divided by ``|linear| + |turn|`` if that exceeds 1 (as
    :func:`joystick_torques`); right = linear - turn_gain * turn, left = linear + turn_gain * turn,
    both divided by the larger magnitude if it exceeds 1 (the pump's full stroke). Positive turn
    drives the left side faster: a right turn, as in the torque map.
    """
    lin, trn = _finite("linear", linear), _finite("turn", turn)
    return _side_fractions(lin, trn, float(turn_gain))


@njit(**JIT)
def _speed_scale(top_speed, wheel_radius, acc):
    """Wheel speed command (rad/s) per unit speed fraction at accelerator ``acc``."""
    return top_speed / wheel_radius * _clip(acc, 0.0, 1.0)


# the hydrostatic drive's parameter array
(_HD_T_MAX, _HD_RISE, _HD_FALL, _HD_TOP_SPEED, _HD_RADIUS, _HD_TURN_GAIN, _HD_SPEED_GAIN,
 _HD_INTEGRAL_GAIN, _HD_CHAIN_GAIN, _HD_CHAIN_STIFFNESS, _HD_WHEEL_INERTIA, _HD_WHEEL_FRICTION,
 _HD_INTERNAL_STEP, _HD_LOAD_FILTER_STEPS, _HD_LOAD_FILTER_FROM, _HD_INTEGRAL_BAND) = range(16)
# then the wheel layout: n_wheels, the right side's wheels front to rear, the left side's, and
# the number of right wheels (HydrostaticDrive._params)
_HD_N = 16


def hd_state_layout(n_wheels: int) -> dict:
    """The hydrostatic drive's state layout for ``n_wheels`` wheels: where each part starts and
    the length ("size"): fractions (2), integrals (2), chain springs (one per pair of neighbouring
    wheels of a side: n - 2), torques, torques of the step before, measured rates of the step
    before, load estimates (n each), stopping flags (2), the step before (1)."""
    n = int(n_wheels)
    return {"torque": n + 2, "torque_prev": 2 * n + 2, "rate_prev": 3 * n + 2, "load": 4 * n + 2,
            "stopping": 5 * n + 2, "step_prev": 5 * n + 4, "size": 5 * n + 5}




@njit(**JIT)
def _hd_n(p):
    return int(p[_HD_N])


@njit(inline="always", **JIT)
def _motor(p, integral, stopping, e, w, dt):
    """One side's motor: (new integral, stopping, side torque) for the speed error ``e``
    (rad/s) of its wheels' mean rate ``w``. ``stopping`` (1.0: set while the ramp slows the
    side, toward neutral or a lower speed) lasts until the wheels have slowed to within ``integral_band`` of
    their command; meanwhile the integral (the oil's hold) does not integrate the lag of the
    torque-limited wheels behind the stop ramp: it is held, and one that drives the wheels on
    (a cruise's, against rolling resistance) discharges to 0 at most. So the drive holds the
    wheels where they stop, not where the ramp went."""
    t_max = p[_HD_T_MAX]
    limit = 2.0 * t_max
    if stopping != 0.0 and e * w < 0.0 and abs(e) > p[_HD_INTEGRAL_BAND]:
        i_new = integral
        if integral * e < 0.0:
            i_new = integral + p[_HD_INTEGRAL_GAIN] * e * dt
            if i_new * integral < 0.0:
                i_new = 0.0
    else:
        stopping = 0.0
        i_new = _clip(integral + p[_HD_INTEGRAL_GAIN] * e * dt, -t_max, t_max)
    u = 2.0 * (p[_HD_SPEED_GAIN] * e + i_new)
    if abs(u) > limit and (u > 0) == (e > 0):  # saturated: do not wind up further
        i_new = integral
        u = 2.0 * (p[_HD_SPEED_GAIN] * e + i_new)
    return i_new, stopping, _clip(u, -limit, limit)


@njit(inline="always", **JIT)
def _side(p, x, i_integral, i_stopping, i_spring, command, w, first, m, dt, t_out):
    """One side's motor and chains: its wheels ``p[first:first + m]`` (front to rear); the
    integral ``x[i_integral]``, the stopping flag ``x[i_stopping]`` and the springs
    ``x[i_spring:i_spring + m - 1]`` (one per pair of
    neighbouring wheels) in place, the wheels' torques into ``t_out``. The motor drives the mean
    rate of the side's wheels; its torque (m times a wheel's share, :func:`_motor` gives it for
    two) is shared equally, and each chain moves torque from the faster wheel of its pair to the
    slower (for two wheels: front T_side / 2 + chain, rear T_side / 2 - chain)."""
    mean = w[int(p[first])]
    for k in range(1, m):
        mean += w[int(p[first + k])]
    w_mean = (1.0 / m) * mean
    integral, stopping, t_side = _motor(p, x[i_integral], x[i_stopping], command - w_mean, w_mean, dt)
    x[i_integral], x[i_stopping] = integral, stopping
    if m != 2:
        t_side *= 0.5 * m  # _motor's torque and limit are for a side of two wheels
    share = (1.0 / m) * t_side
    for k in range(m):
        t_out[int(p[first + k])] = share
    t_max = p[_HD_T_MAX]
    for k in range(m - 1):
        front, rear = int(p[first + k]), int(p[first + k + 1])
        slip = w[rear] - w[front]
        spring = _clip(x[i_spring + k] + p[_HD_CHAIN_STIFFNESS] * slip * dt, -2 * t_max, 2 * t_max)
        x[i_spring + k] = spring
        chain = p[_HD_CHAIN_GAIN] * slip + spring
        t_out[front] += chain
        t_out[rear] -= chain


#: relative slack when a step is cut into internal steps: 1 ms / 0.25 ms is 4 steps, not 5
_STEP_SLACK = 1e-9


@njit(**JIT)
def internal_steps(dt, internal_step):
    """How many equal internal steps of at most ``internal_step`` make up a step ``dt`` > 0."""
    return max(1, int(math.ceil(dt / internal_step * (1.0 - _STEP_SLACK))))


@njit(**JIT)
def load_filter_steps(steps, from_step, dt):
    """The load filter's time constant in steps at the step ``dt``: ``steps`` from ``from_step``
    on, proportionally fewer below (the filter is needed at long steps only, docs/coupling.md)."""
    return steps * min(1.0, dt / from_step) if from_step > 0.0 else steps


@njit(**JIT)
def _wheel_response(p, dt):
    """(decay, gain) of the wheel model ``J dw/dt = T - c w - L`` over ``dt`` with T and L held:
    ``w(dt) = decay * w(0) + gain * (T - L)`` (exact; gain -> dt / J as c -> 0)."""
    j, c = p[_HD_WHEEL_INERTIA], p[_HD_WHEEL_FRICTION]
    if c == 0.0:
        return 1.0, dt / j
    return math.exp(-c * dt / j), -math.expm1(-c * dt / j) / c


@njit(**JIT)
def _observe_loads(p, x, w, dt):
    """Correct each wheel's load estimate (``x[load:]``, N m) with the measured rates ``w``:
    the load that makes the wheel model go from the last measured rate to ``w`` under the torque
    applied over the last step, low-pass filtered over ``load_filter_steps`` steps; then predict the
    rates at the end of this step (the plant applies ``x[torque:]`` over it) into ``w``."""
    n = _hd_n(p)
    torque, torque_prev, rate_prev, load, step_prev = n + 2, 2 * n + 2, 3 * n + 2, 4 * n + 2, 5 * n + 4
    h_prev = x[step_prev]
    if h_prev > 0.0:
        decay, gain = _wheel_response(p, h_prev)
        steps = load_filter_steps(p[_HD_LOAD_FILTER_STEPS], p[_HD_LOAD_FILTER_FROM], dt)
        blend = -math.expm1(-1.0 / steps) if steps > 0.0 else 1.0
        for k in range(n):
            raw = x[torque_prev + k] - (w[k] - decay * x[rate_prev + k]) / gain
            x[load + k] += blend * (raw - x[load + k])
    decay, gain = _wheel_response(p, dt)
    for k in range(n):
        x[rate_prev + k] = w[k]
        w[k] = decay * w[k] + gain * (x[torque + k] - x[load + k])
    x[step_prev] = dt


@njit(inline="always", **JIT)
def _loop_substep(p, x, w, right, left, scale, decay, gain, dt, total, t):
    """One internal step of the motors' loop on the wheel model: ramp, motors and chains on the
    model rates ``w`` (torques held over ``dt``, into the scratch ``t``), the model rates
    advanced, the torques added to ``total``. What the joystick and ``dt`` fix for the whole
    communication step is given: the side fractions ``right``, ``left`` (:func:`_side_fractions`),
    the speed ``scale`` (:func:`_speed_scale`) and the wheel model's ``decay``, ``gain`` over
    ``dt`` (:func:`_wheel_response`)."""
    n = _hd_n(p)
    n_right = int(p[_HD_N + 1 + n])
    stopping = 5 * n + 2
    for side, target in ((0, right), (1, left)):  # a stop: the ramp slows the side (the motor ends it)
        if x[side] != 0.0 and (target * x[side] < 0.0 or abs(target) < abs(x[side])):
            x[stopping + side] = 1.0
    x[0] = _ramp(x[0], right, dt, p[_HD_RISE], p[_HD_FALL])
    x[1] = _ramp(x[1], left, dt, p[_HD_RISE], p[_HD_FALL])
    _side(p, x, 2, stopping, 4, x[0] * scale, w, _HD_N + 1, n_right, dt, t)
    _side(p, x, 3, stopping + 1, 4 + n_right - 1, x[1] * scale, w, _HD_N + 1 + n_right, n - n_right, dt, t)
    load = 4 * n + 2
    for k in range(n):
        w[k] = decay * w[k] + gain * (t[k] - x[load + k])
        total[k] += t[k]


@njit(**JIT)
def _hydro_step(p, x, acc, lin, trn, rates, dt):
    """The hydrostatic drive's step, state ``x`` (:func:`hd_state_layout` size,) in place, the
    measured ``rates`` (n_wheels,) at its start (HydrostaticDrive)."""
    if dt == 0.0:
        return
    n_w = _hd_n(p)
    w = np.empty(n_w)
    for k in range(n_w):
        w[k] = rates[k]
    _observe_loads(p, x, w, dt)
    n = internal_steps(dt, p[_HD_INTERNAL_STEP])
    total = np.zeros(n_w)
    t = np.zeros(n_w)
    h = dt / n
    right, left = _side_fractions(lin, trn, p[_HD_TURN_GAIN])  # fixed over the step: computed once
    scale = _speed_scale(p[_HD_TOP_SPEED], p[_HD_RADIUS], acc)
    decay, gain = _wheel_response(p, h)
    for _ in range(n):
        _loop_substep(p, x, w, right, left, scale, decay, gain, h, total, t)
    torque, torque_prev = n_w + 2, 2 * n_w + 2
    for k in range(n_w):  # the mean torque of the internal steps: what the plant holds next step
        x[torque_prev + k] = x[torque + k]
        x[torque + k] = total[k] / n


@njit(**JIT)
def _hydro_advance(p, x, inputs, dt, torques):
    """:meth:`HydrostaticDrive.advance`: status, ``x`` (state size,) and ``torques`` (n_wheels,) in place."""
    n = _hd_n(p)
    status = _refusal(x, 5 * n + 5, inputs, dt, torques, n)
    if status == 0:
        _hydro_step(p, x, inputs[0], inputs[1], inputs[2], inputs[3:], dt)
        for k in range(n):
            torques[k] = x[n + 2 + k]
    return status


class HydrostaticDrive(KernelDrive):
    """Speed-controlled hydraulic motors (thesis fig. 3.2: engine, pump, servovalves, motors),
    one per side, each driving its side's two wheels through chains (as on the Cat 262C).

    Any number of wheels: ``sides`` gives each wheel's side ("right"/"left") and ``axles`` its
    axle (1 = front-most; default: 1, 2, ... in wheel order), a machine's ``[wheels]``. A side of m wheels: its motor
    tracks their mean rate with m times a wheel's torque and limit (the formulas below are for
    m = 2), shared equally, and a chain couples each pair of neighbouring wheels (front to rear)
    as below; for m = 2 it is exactly the two-wheel drive described here.

    Per side, the joystick sets a speed fraction (:func:`side_fractions`) that the pump's stroke
    follows at a limited rate: 0 to full in ``rise_time``, full to 0 in ``fall_time`` (the
    velocity ramping of §3.2.1). The wheel speed command is ``w_cmd = top_speed / wheel_radius *
    accelerator * fraction`` (rad/s). The side's motor tracks it on the mean rate of its wheels,

        T_side = clip(2 (speed_gain * e + integral), -2 t_max, 2 t_max),  e = w_cmd - mean(w),
        d(integral)/dt = integral_gain * e  (held while T_side saturates in e's direction, and
        in a stop: from the ramp slowing the side until its wheels, running ahead of the command,
        have slowed to within integral_band of it, held, and discharged to 0 at most if it drives them on;
        so the drive holds the wheels where they stop, as a hydrostatic motor at neutral holds
        its wheel on the oil's stiffness, not where the stop ramp went),

    and the chain shares it between the wheels as a stiff, damped coupling of their rates,
    ``chain = chain_gain * (w_rear - w_front) + chain_spring``, ``d(chain_spring)/dt =
    chain_stiffness * (w_rear - w_front)``: front ``T_side / 2 + chain``, rear ``T_side / 2 - chain``.
    In a co-simulation the plant holds each step's torques constant and the drive sees the
    wheel rates only at the communication points, one step late: sampled that way the loop is
    stable only for ``speed_gain * step / J < 1`` (J the wheel inertia; 2.4 ms here) and the
    chain's ``2 chain_gain * step / J < 1``. So a step does not sample the loop: it runs it
    (docs/coupling.md). Each wheel is modelled as ``J dw/dt = T - c w - L`` (``wheel_inertia``,
    ``wheel_friction``: the plant's wheel joint; L its load torque from the ground, held over a
    step). A step from t to t + h, given the measured rates w(t):

    1. the load estimate of each wheel is corrected: the load that takes the model from the
       last measured rate to w(t) under the torque applied meanwhile, low-pass filtered with a
       time constant of ``load_filter_steps`` steps at steps from ``load_filter_from`` on,
       proportionally fewer below (:func:`load_filter_steps`);
    2. the rates at t + h are predicted from w(t) under the torques the plant holds over this
       step (the drive's current outputs);
    3. ramp, motors and chains run in internal steps of at most ``internal_step`` on the model
       rates from t + h to t + 2 h, and the new outputs are their mean torques, which the plant
       holds over the next step.

    With an exact model the plant's wheels then follow the internally integrated loop, whatever
    the step; docs/coupling.md derives the bounds and checks the mismatched cases (wheels on
    the ground) numerically.

    State (plain array, ``hd_state_layout(n)["size"]`` entries): [fraction right, fraction left, integral
    right, integral left (N m), chain spring right, chain spring left (N m), torque x 4 (N m,
    the outputs), torque of the step before x 4 (N m), measured rate of the step before x 4
    (rad/s), load estimate x 4 (N m), stopping right, stopping left (1.0 from the ramp slowing
    the side until its wheels have slowed to within integral_band of the command; else 0.0),
    the step before (s; 0 before the first)], wheels in the
    order front-right, rear-right, front-left, rear-left; for n wheels :func:`hd_state_layout`
    (n - 2 chain springs, the right side's first, and n entries of each per-wheel part).
    """

    model = "hydrostatic"

    def __init__(self, t_max, rise_time, fall_time, top_speed, wheel_radius, turn_gain, speed_gain,
                 integral_gain, chain_gain, chain_stiffness, wheel_inertia, wheel_friction, internal_step,
                 load_filter_steps, load_filter_from, integral_band, initial_torque=None, *, sides, axles=None):
        self.sides = tuple(sides)
        self.axles = tuple(range(1, len(self.sides) + 1)) if axles is None else tuple(int(a) for a in axles)
        right, left = side_order(self.sides, self.axles)  # ValueError for a bad side
        self.n_wheels = len(self.sides)
        self.layout = hd_state_layout(self.n_wheels)
        self.t_max = _positive("t_max", t_max)
        self.rise_rate = 1.0 / _positive("rise_time", rise_time)
        self.fall_rate = 1.0 / _positive("fall_time", fall_time)
        self.top_speed = _positive("top_speed", top_speed)
        self.wheel_radius = _positive("wheel_radius", wheel_radius)
        self.turn_gain = _nonnegative("turn_gain", turn_gain)
        self.speed_gain = _nonnegative("speed_gain", speed_gain)
        self.integral_gain = _nonnegative("integral_gain", integral_gain)
        self.chain_gain = _nonnegative("chain_gain", chain_gain)
        self.chain_stiffness = _nonnegative("chain_stiffness", chain_stiffness)
        self.wheel_inertia = _positive("wheel_inertia", wheel_inertia)
        self.wheel_friction = _nonnegative("wheel_friction", wheel_friction)
        self.internal_step = _positive("internal_step", internal_step)
        self.load_filter_steps = _nonnegative("load_filter_steps", load_filter_steps)
        self.load_filter_from = _nonnegative("load_filter_from", load_filter_from)
        self.integral_band = _nonnegative("integral_band", integral_band)
        n = self.n_wheels
        tau = [0.0] * n if initial_torque is None else _finite_list("initial_torque", initial_torque)
        if len(tau) != n or max(abs(v) for v in tau) > self.t_max:
            raise ValueError(f"initial_torque must be {n} torques within +-t_max, got {tau!r}")
        self.initial_torque = tuple(tau)
        self._sides_order = (right, left)
        self._params = _frozen([self.t_max, self.rise_rate, self.fall_rate, self.top_speed,
                                self.wheel_radius, self.turn_gain, self.speed_gain,
                                self.integral_gain, self.chain_gain, self.chain_stiffness,
                                self.wheel_inertia, self.wheel_friction, self.internal_step,
                                self.load_filter_steps, self.load_filter_from, self.integral_band,
                                self.n_wheels, *right, *left, len(right)])

    def initial_state(self) -> np.ndarray:
        """At rest, holding ``initial_torque`` (the equilibrium's wheel holding torques; zeros by
        default): each side's integral the mean of its wheels' torques, its chain springs what
        moves each wheel's share to its torque (for two wheels: half their difference), so that
        the outputs are those torques at zero speed error; the torques of the step before and
        the load estimates equal to them (a wheel at rest under its load)."""
        lay = self.layout
        x = np.zeros(lay["size"])
        t = self.initial_torque
        spring = 4
        for side, wheels in enumerate(self._sides_order):
            if len(wheels) == 2:
                front, rear = wheels
                x[2 + side], x[spring] = 0.5 * (t[front] + t[rear]), 0.5 * (t[front] - t[rear])
            else:
                x[2 + side] = share = sum(t[k] for k in wheels) / len(wheels)
                moved = 0.0
                for i, k in enumerate(wheels[:-1]):  # chain i moves torque from wheel i + 1 to wheel i
                    moved += t[k] - share
                    x[spring + i] = moved
            spring += len(wheels) - 1
        for k in range(self.n_wheels):
            x[lay["torque"] + k] = x[lay["torque_prev"] + k] = x[lay["load"] + k] = t[k]
        return x

    def torques(self, state) -> np.ndarray:
        start = self.layout["torque"]
        return np.asarray(state, dtype=float)[start:start + self.n_wheels]

    def speed_commands(self, state, accelerator) -> list:
        """Wheel speed commands (rad/s) of a state's ramped fractions at ``accelerator``."""
        scale = _speed_scale(self.top_speed, self.wheel_radius, _finite("accelerator", accelerator))
        f_right, f_left = float(state[0]) * scale, float(state[1]) * scale
        return [f_right if side == "right" else f_left for side in self.sides]

    def step(self, state, accelerator, linear, turn, dt, wheel_rates=None) -> np.ndarray:
        """The state after ``dt`` seconds, given the measured ``wheel_rates`` (rad/s, 4) at its
        start: the loop run internally over the next step (class docstring)."""
        x = _finite_list("state", state)
        if len(x) != self.layout["size"]:
            raise ValueError(f"state must have {self.layout['size']} entries, got {len(x)}")
        if wheel_rates is None:
            raise ValueError("the hydrostatic drive needs the wheel rates (rad/s)")
        w = _finite_list("wheel_rates", wheel_rates)
        if len(w) != self.n_wheels:
            raise ValueError(f"wheel_rates must have {self.n_wheels} entries, got {len(w)}")
        dt = _finite("dt", dt)
        if dt < 0.0:
            raise ValueError(f"dt must be non-negative, got {dt!r}")
        lin, trn, acc = finite_all(("linear", "turn", "accelerator"), linear, turn, accelerator)
        out = _copy(state, x)
        _hydro_step(self._params, out, acc, lin, trn, np.array(w, dtype=float), dt)
        return out
#: the default of ``integral_band`` when the machine file has none (rad/s; the value the shipped
#: machines calibrate, data/cat262c.toml)
INTEGRAL_BAND = 0.1


def _wheel(name) -> Callable:
    """The default of a quantity of the plant's wheel: :func:`_wheel_model` of the machine's ``[wheels]``."""
    return lambda machine: _wheel_model(tables(machine)["wheels"])[name]


def _hydro_entry(ctx_ptr, t, h):  # the FMU step (DriveModel.entry)
    return fmu_step(ctx_ptr, h, _hydro_advance)


register(DriveModel(
    "hydrostatic", "speed-controlled hydraulic motors (joystick -> ramped wheel speed, PI, torque limit)",
    parameters={
        **COMMON,
        "top_speed": Parameter("m/s", "Hydrostatic: ground speed at accelerator 1, straight", key="top_speed",
                               **_POSITIVE),
        "wheel_radius": Parameter("m", "Hydrostatic: wheel radius converting top_speed to a wheel speed",
                                  fallback=_wheel("wheel_radius"), **_POSITIVE),
        "turn_gain": Parameter("1", "Hydrostatic: side speed fraction per unit turn deflection", key="turn_gain",
                               **_NONNEG),
        "speed_gain": Parameter("N.m.s/rad", "Hydrostatic: proportional gain of each motor's speed loop, per wheel",
                                key="speed_gain", **_NONNEG),
        "integral_gain": Parameter("N.m/rad", "Hydrostatic: integral gain of each motor's speed loop",
                                   key="integral_gain", **_NONNEG),
        "chain_gain": Parameter("N.m.s/rad", "Hydrostatic: damping of the chain coupling a side's wheels",
                                key="chain_gain", **_NONNEG),
        "chain_stiffness": Parameter("N.m/rad", "Hydrostatic: stiffness of the chain coupling a side's wheels",
                                     key="chain_stiffness", **_NONNEG),
        "wheel_inertia": Parameter("kg.m2", "Hydrostatic: inertia of a wheel about its axle in the drive's wheel model",
                                   fallback=_wheel("wheel_inertia"), **_POSITIVE),
        "wheel_friction": Parameter("N.m.s/rad", "Hydrostatic: viscous friction of a wheel joint in the drive's "
                                    "wheel model (the plant's)", fallback=_wheel("wheel_friction"), **_NONNEG),
        # 1e-5 s: the scenarios' shortest step (harness.scenarios.MIN_STEP); below, only slower
        "internal_step": Parameter("s", "Hydrostatic: longest internal step of the motors' loop within a "
                                   "communication step", key="internal_step", lo=1e-5),
        "load_filter_steps": Parameter("1", "Hydrostatic: time constant of the low-pass filter of the wheel load "
                                       "estimates, in communication steps (0: none), at steps from load_filter_from on",
                                       key="load_filter_steps", **_NONNEG),
        "load_filter_from": Parameter("s", "Hydrostatic: step from which the load filter spans load_filter_steps "
                                      "steps; below, proportionally fewer (0: always)", key="load_filter_from",
                                      **_NONNEG),
        "integral_band": Parameter("rad/s", "Hydrostatic: the speed loop's integral is held while the motor brakes "
                                   "wheels running ahead of their command by more than this (a stop), so the drive "
                                   "holds them where they stop", key="integral_band",
                                   fallback=INTEGRAL_BAND, **_NONNEG),
    },
    per_wheel={"initial_torque": Parameter("N.m", "Hydrostatic: torque the drive holds the {wheel} wheel with at "
                                           "the start (the equilibrium's holding torque; 0: none)", fallback=0.0,
                                           **WITHIN_T_MAX)},
    build=lambda v, sides, axles: HydrostaticDrive(**v, sides=sides, axles=axles),
    advance=_hydro_advance, entry=_hydro_entry))
