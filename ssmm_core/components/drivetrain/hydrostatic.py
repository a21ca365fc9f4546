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
 _HD_INTERNAL_STEP, _HD_LOAD_FILTER_STEPS, _HD_LOAD_FILTER_FROM, _HD_INTEGRAL_BAND, _HD_ACC_LIMIT,
 _HD_ACC_FEEDFORWARD, _HD_APPROACH) = range(19)
# then the wheel layout: n_wheels, the right side's wheels front to rear, the left side's, and
# the number of right wheels (HydrostaticDrive._params)
_HD_N = 19


def hd_state_layout(n_wheels: int) -> dict:
    """The hydrostatic drive's state layout for ``n_wheels`` wheels: where each part starts and
    the length ("size"): fractions (2), integrals (2), chain springs (one per pair of neighbouring
    wheels of a side: n - 2), torques, torques of the step before, measured rates of the step
    before, load estimates (n each), stopping flags (2), the step before (1), the machine's
    reactions to the feedforward with the torques and with the torques of the step before (n
    each, :func:`_observe_loads`)."""
    n = int(n_wheels)
    return {"torque": n + 2, "torque_prev": 2 * n + 2, "rate_prev": 3 * n + 2, "load": 4 * n + 2,
            "stopping": 5 * n + 2, "step_prev": 5 * n + 4, "reaction": 5 * n + 5, "reaction_prev": 6 * n + 5,
            "size": 7 * n + 5}




@njit(**JIT)
def _hd_n(p):
    return int(p[_HD_N])


@njit(inline="always", **JIT)
def _motor(p, integral, stopping, e, w, dt, command_rate):
    """One side's motor: (new integral, stopping, side torque) for the speed error ``e``
    (rad/s) of its wheels' mean rate ``w`` and the command's rate ``command_rate`` (rad/s^2),
    which the acceleration feedforward turns into the torque that acceleration needs, so that
    the integral is not charged by the wheels' lag behind a ramp (and pays it back as overshoot). ``stopping`` (1.0: set while the ramp slows the
    side, toward neutral or a lower speed) lasts until the wheels have slowed to within ``integral_band`` of
    their command; meanwhile the integral (the oil's hold) does not integrate the lag of the
    torque-limited wheels behind the stop ramp: it is held, and one that drives the wheels on
    (a cruise's, against rolling resistance) discharges to 0 at most. So the drive holds the
    wheels where they stop, not where the ramp went. Last, the part of the side torque the
    feedforward makes (N m, for two wheels: the clipped torque less the clipped torque without
    it), which accelerates the machine along the command (:func:`_machine_reaction`)."""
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
    feedforward = p[_HD_ACC_FEEDFORWARD] * command_rate
    u = 2.0 * (p[_HD_SPEED_GAIN] * e + i_new + feedforward)
    if abs(u) > limit and (u > 0) == (e > 0):  # saturated: do not wind up further
        i_new = integral
        u = 2.0 * (p[_HD_SPEED_GAIN] * e + i_new + feedforward)
    u_loop = 2.0 * (p[_HD_SPEED_GAIN] * e + i_new)
    torque = _clip(u, -limit, limit)
    return i_new, stopping, torque, torque - _clip(u_loop, -limit, limit)


@njit(inline="always", **JIT)
def _machine_reaction(p, feedforward):
    """The load torque (N m) the machine puts on a wheel while the ``feedforward`` torque (N m,
    its part of the wheel's torque) accelerates it along the command: the share of
    ``acceleration_feedforward`` (the machine's inertia referred to the wheel plus the wheel's
    own) beyond the wheel model's ``wheel_inertia``. The wheel model is loaded by it, so that the
    feedforward accelerates the model wheel as it does the machine's, instead of spinning a
    lone wheel up until the filtered load estimate has learnt the machine (a lag of the
    filter's time constant, which grows with the communication step)."""
    j_ff = p[_HD_ACC_FEEDFORWARD]
    if j_ff <= p[_HD_WHEEL_INERTIA]:
        return 0.0
    return (1.0 - p[_HD_WHEEL_INERTIA] / j_ff) * feedforward


@njit(inline="always", **JIT)
def _side(p, x, i_integral, i_stopping, i_spring, command, w, first, m, dt, t_out, command_rate, r_out):
    """One side's motor and chains: its wheels ``p[first:first + m]`` (front to rear); the
    integral ``x[i_integral]``, the stopping flag ``x[i_stopping]`` and the springs
    ``x[i_spring:i_spring + m - 1]`` (one per pair of
    neighbouring wheels) in place, the wheels' torques into ``t_out`` and the machine's
    reactions to their feedforward into ``r_out`` (:func:`_machine_reaction`). The motor drives the mean
    rate of the side's wheels; its torque (m times a wheel's share, :func:`_motor` gives it for
    two) is shared equally, and each chain moves torque from the faster wheel of its pair to the
    slower (for two wheels: front T_side / 2 + chain, rear T_side / 2 - chain)."""
    mean = w[int(p[first])]
    for k in range(1, m):
        mean += w[int(p[first + k])]
    w_mean = (1.0 / m) * mean
    integral, stopping, t_side, ff_side = _motor(p, x[i_integral], x[i_stopping], command - w_mean, w_mean, dt,
                                                 command_rate)
    x[i_integral], x[i_stopping] = integral, stopping
    if m != 2:
        t_side *= 0.5 * m  # _motor's torque and limit are for a side of two wheels
        ff_side *= 0.5 * m
    share = (1.0 / m) * t_side
    reaction = _machine_reaction(p, (1.0 / m) * ff_side)
    for k in range(m):
        t_out[int(p[first + k])] = share
        r_out[int(p[first + k])] = reaction
    t_max = p[_HD_T_MAX]
    for k in range(m - 1):
        front, rear = int(p[first + k]), int(p[first + k + 1])
        slip = w[rear] - w[front]
        spring = _clip(x[i_spring + k] + p[_HD_CHAIN_STIFFNESS] * slip * dt, -2 * t_max, 2 * t_max)
        x[i_spring + k] = spring
        chain = p[_HD_CHAIN_GAIN] * slip + spring
        t_out[front] += chain
        t_out[rear] -= chain


@njit(inline="always", **JIT)
def _rise_rate(p, scale):
    """The stroke's rise rate (speed fraction per s) at the speed ``scale`` (rad/s per unit
    fraction): ``1 / rise_time``, or slower where ``acceleration_limit`` (m/s^2 at the ground,
    0: none) caps the command's acceleration ``scale * rate * wheel_radius``."""
    rise, a_max = p[_HD_RISE], p[_HD_ACC_LIMIT]
    if a_max > 0.0 and scale > 0.0:
        rise = min(rise, a_max / (scale * p[_HD_RADIUS]))
    return rise


@njit(inline="always", **JIT)
def _approach(y, u, dt, rise, tau):
    """Exact move of the stroke ``y`` toward ``u`` over ``dt`` (s) at the rate
    ``clip((u - y) / tau, -rise, rise)``: at ``rise`` until within ``rise * tau`` of ``u``, then
    exponentially with the time constant ``tau`` (s), so the rate, and with it the acceleration
    feedforward's torque, falls continuously to 0."""
    zone = rise * tau
    gap = abs(u - y)
    if gap > zone:
        t_lin = (gap - zone) / rise
        if dt <= t_lin:
            return y + math.copysign(rise * dt, u - y)
        dt -= t_lin
        y = u - math.copysign(zone, u - y)
    return u - (u - y) * math.exp(-dt / tau)


@njit(inline="always", **JIT)
def _stroke(y, u, dt, rise, fall, tau):
    """The pump's stroke ``y`` moved toward the side fraction ``u`` over ``dt`` (s): as
    :func:`_ramp` (``fall`` while its magnitude falls, ``rise`` while it rises), the rise ending
    in :func:`_approach`'s proportional zone of time constant ``tau`` (s; 0: none)."""
    if tau <= 0.0 or y == u or dt <= 0.0:
        return _ramp(y, u, dt, rise, fall)
    if y * u < 0.0 or abs(u) < abs(y):  # the magnitude falls first: to u, or to 0 and then rises
        if y * u >= 0.0:
            return _ramp(y, u, dt, rise, fall)
        t_fall = abs(y) / fall
        if dt < t_fall:
            return _ramp(y, u, dt, rise, fall)
        dt -= t_fall
        y = 0.0
    return _approach(y, u, dt, rise, tau)


#: relative slack when a step is cut into internal steps: 1 ms / 0.25 ms is 4 steps, not 5
_STEP_SLACK = 1e-9
#: the loop's internal step is at most this fraction of its stability limit (:func:`loop_step_limit`):
#: headroom for what the linearisation at neutral leaves out (the torque limits, a stop's held
#: integral, the wheels' ground contact the load estimate stands for)
LOOP_STEP_MARGIN = 0.5
#: internal steps a communication step is resolved in at least, once it is longer than that many
#: ``internal_step``: the plant holds the mean torque over the whole step, whose own coupling
#: error then dominates the loop's (docs/benchmarks.md, "The drive's internal step")
STEP_SUBSTEPS = 4


@njit(**JIT)
def internal_steps(dt, internal_step, stable_step=math.inf):
    """How many equal internal steps make up a step ``dt`` > 0: steps of ``internal_step``, or of
    ``dt / STEP_SUBSTEPS`` where that is longer, but never longer than ``stable_step``
    (:data:`LOOP_STEP_MARGIN` of the loop's stability limit). Up to ``STEP_SUBSTEPS`` internal
    steps (1 ms at the Cat 262C's 0.25 ms) the count is ``ceil(dt / internal_step)``."""
    longest = min(stable_step, max(internal_step, dt / STEP_SUBSTEPS))
    return max(1, int(math.ceil(dt / longest * (1.0 - _STEP_SLACK))))


def _substep_map(p, dt) -> np.ndarray:
    """The linear map of one internal step ``dt`` of the loop (:func:`_loop_substep`, the kernel
    itself) on its dynamic states, the side integrals, chain springs and model wheel rates,
    at neutral (no command, no load, no stop): finite differences small enough that no limit
    clips (the map is then exactly linear, so they are exact to round-off). The kernel runs
    interpreted (:func:`ssmm_core.kernels.interpreted`: the same operations, no ``fastmath``,
    so the same numbers): a drive's ~400 calls take ~10 ms, its compile for Python callers ~2 s
    in every process that builds a drive."""
    n = _hd_n(p)
    dynamic = np.arange(2, n + 2)  # the integrals and springs (hd_state_layout), then the n rates
    decay, gain = _wheel_response(p, dt)
    gains = 1.0 + p[_HD_SPEED_GAIN] + p[_HD_CHAIN_GAIN] + (p[_HD_CHAIN_STIFFNESS] + p[_HD_INTEGRAL_GAIN]) * dt
    eps = 1e-6 * p[_HD_T_MAX] / gains  # every torque it makes stays far below t_max
    global _LOOP_SUBSTEP
    if _LOOP_SUBSTEP is None:  # imported here: importing the drive's module imports no kernels
        from ...kernels import interpreted
        _LOOP_SUBSTEP = interpreted(_loop_substep)
    columns = []
    for k in range(2 * n):
        x, w = np.zeros(hd_state_layout(n)["size"]), np.zeros(n)
        if k < n:
            x[dynamic[k]] = eps
        else:
            w[k - n] = eps
        _LOOP_SUBSTEP(p, x, w, 0.0, 0.0, 0.0, decay, gain, dt, np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n))
        columns.append(np.concatenate([x[dynamic], w]) / eps)
    return np.column_stack(columns)


#: s: a loop stable at every internal step up to this has no stability limit (:func:`loop_step_limit`)
_LONGEST_STEP = 1e3


def loop_step_limit(p) -> float:
    """The longest internal step (s) at which the motors' loop on the wheel model is stable
    (the spectral radius of :func:`_substep_map` at most 1, to 1e-6), for the parameter array ``p`` of a
    :class:`HydrostaticDrive`; inf when no step up to 1000 s is unstable (no gains, no
    friction). Computed from the kernel's own step, so it follows its control law: for a
    motor alone (no integral, no chains) it is ``2 J / speed_gain`` at c = 0 (each wheel's
    rate w' = (1 - speed_gain dt / J) w), for a chain alone ``J / chain_gain``."""
    def stable(dt):  # 1e-6: above the round-off of a neutral mode's eigenvalues (a held wheel's chain spring)
        return np.abs(np.linalg.eigvals(_substep_map(p, dt))).max() <= 1.0 + 1e-6

    lo, hi = 0.0, 1e-6
    while stable(hi):  # the first unstable step, doubling
        lo, hi = hi, 2.0 * hi
        if hi > _LONGEST_STEP:
            return math.inf
    while hi - lo > 1e-9 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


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


#: the time constant of the load filter for the differences of a side's wheel loads from their
#: mean, as a fraction of the mean's (:func:`_observe_loads`): the chain's damping holds that
#: mode, so its estimate can follow faster, as the ground's scrub moves to the rear wheels
#: when an in-place turn starts (docs/coupling.md, "Where the 10 ms error comes from")
LOAD_DIFFERENCE_FILTER = 0.5


@njit(inline="always", **JIT)
def _load_innovation(p, x, w, k, decay, gain):
    """Wheel ``k``'s raw load estimate (N m: the load that takes the wheel model from the last
    measured rate to ``w[k]`` under the torque applied meanwhile, less its reaction) less its
    estimate; ``decay``, ``gain``: the model's response over the last step."""
    n = _hd_n(p)
    return x[2 * n + 2 + k] - x[6 * n + 5 + k] - (w[k] - decay * x[3 * n + 2 + k]) / gain - x[4 * n + 2 + k]


@njit(inline="always", **JIT)
def _filter_side_loads(p, x, w, first, m, decay, gain, blend, blend_difference):
    """One side's load estimates (wheels ``p[first:first + m]``) moved by their innovations
    (:func:`_load_innovation`): its mean across the side by ``blend``, each wheel's difference
    from it by ``blend_difference`` (:data:`LOAD_DIFFERENCE_FILTER`)."""
    mean = 0.0
    for j in range(m):
        mean += _load_innovation(p, x, w, int(p[first + j]), decay, gain)
    mean *= 1.0 / m
    load = 4 * _hd_n(p) + 2
    for j in range(m):
        k = int(p[first + j])
        x[load + k] += blend * mean + blend_difference * (_load_innovation(p, x, w, k, decay, gain) - mean)


@njit(**JIT)
def _observe_loads(p, x, w, dt):
    """Correct each wheel's load estimate (``x[load:]``, N m) with the measured rates ``w``:
    the load that makes the wheel model go from the last measured rate to ``w`` under the torque
    applied over the last step, low-pass filtered over ``load_filter_steps`` steps (each side's
    mean; the wheels' differences from it over :data:`LOAD_DIFFERENCE_FILTER` of that,
    :func:`_filter_side_loads`); then predict the
    rates at the end of this step (the plant applies ``x[torque:]`` over it) into ``w``. The
    load is the estimate plus the machine's reaction to the feedforward (``x[reaction:]``, the
    mean of the internal steps that made the torques; :func:`_machine_reaction`), which the
    estimate therefore leaves out: only what the feedforward does not foresee passes the filter."""
    n = _hd_n(p)
    torque, torque_prev, rate_prev, load, step_prev = n + 2, 2 * n + 2, 3 * n + 2, 4 * n + 2, 5 * n + 4
    reaction, reaction_prev = 5 * n + 5, 6 * n + 5
    h_prev = x[step_prev]
    if h_prev > 0.0:
        decay, gain = _wheel_response(p, h_prev)
        steps = load_filter_steps(p[_HD_LOAD_FILTER_STEPS], p[_HD_LOAD_FILTER_FROM], dt)
        blend = -math.expm1(-1.0 / steps) if steps > 0.0 else 1.0
        blend_difference = -math.expm1(-1.0 / (LOAD_DIFFERENCE_FILTER * steps)) if steps > 0.0 else 1.0
        n_right = int(p[_HD_N + 1 + n])
        _filter_side_loads(p, x, w, _HD_N + 1, n_right, decay, gain, blend, blend_difference)
        _filter_side_loads(p, x, w, _HD_N + 1 + n_right, n - n_right, decay, gain, blend, blend_difference)
    decay, gain = _wheel_response(p, dt)
    for k in range(n):
        x[rate_prev + k] = w[k]
        w[k] = decay * w[k] + gain * (x[torque + k] - x[reaction + k] - x[load + k])
    x[step_prev] = dt


@njit(inline="always", **JIT)
def _rising_rate(before, after, scale, dt):
    """The speed command's rate (rad/s^2) the feedforward answers, of the stroke moved from
    ``before`` to ``after`` over ``dt`` at the speed ``scale``: while its magnitude rises only.
    A falling one is a stop or a slow-down, which the motor's stopping logic ends and holds
    (:func:`_motor`); its ramp asks more deceleration than the torque limit gives, and a
    feedforward there only stepped the torque by its ramp's rate where the ramp ended."""
    if abs(after) <= abs(before):
        return 0.0
    return (after - before) * scale / dt


@njit(inline="always", **JIT)
def _loop_substep(p, x, w, right, left, scale, decay, gain, dt, total, t, reaction_total, reaction):
    """One internal step of the motors' loop on the wheel model: ramp, motors and chains on the
    model rates ``w`` (torques held over ``dt``, into the scratch ``t``; the machine's reactions
    to their feedforward, :func:`_machine_reaction`, into the scratch ``reaction``), the model
    rates advanced under the torques less the reactions and the load estimates, the torques
    added to ``total`` and the reactions to ``reaction_total``. What the joystick and ``dt`` fix for the whole
    communication step is given: the side fractions ``right``, ``left`` (:func:`_side_fractions`),
    the speed ``scale`` (:func:`_speed_scale`) and the wheel model's ``decay``, ``gain`` over
    ``dt`` (:func:`_wheel_response`)."""
    n = _hd_n(p)
    n_right = int(p[_HD_N + 1 + n])
    stopping = 5 * n + 2
    for side, target in ((0, right), (1, left)):  # a stop: the ramp slows the side (the motor ends it)
        if x[side] != 0.0 and (target * x[side] < 0.0 or abs(target) < abs(x[side])):
            x[stopping + side] = 1.0
    rise = _rise_rate(p, scale)
    before = (x[0], x[1])
    tau = p[_HD_APPROACH] if rise < p[_HD_RISE] else 0.0  # where the limit caps the rise (small changes: rise_time)
    x[0] = _stroke(x[0], right, dt, rise, p[_HD_FALL], tau)
    x[1] = _stroke(x[1], left, dt, rise, p[_HD_FALL], tau)
    rate_right, rate_left = _rising_rate(before[0], x[0], scale, dt), _rising_rate(before[1], x[1], scale, dt)
    _side(p, x, 2, stopping, 4, x[0] * scale, w, _HD_N + 1, n_right, dt, t, rate_right, reaction)
    _side(p, x, 3, stopping + 1, 4 + n_right - 1, x[1] * scale, w, _HD_N + 1 + n_right, n - n_right, dt, t,
          rate_left, reaction)
    load = 4 * n + 2
    for k in range(n):
        w[k] = decay * w[k] + gain * (t[k] - reaction[k] - x[load + k])
        total[k] += t[k]
        reaction_total[k] += reaction[k]


#: :func:`_loop_substep` run by the interpreter, for :func:`_substep_map` (made at its first call)
_LOOP_SUBSTEP = None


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
    n = internal_steps(dt, p[_HD_INTERNAL_STEP], p[_HD_N + 2 + n_w])  # the stable step: HydrostaticDrive
    total, t, reaction_total, reaction = np.zeros(n_w), np.zeros(n_w), np.zeros(n_w), np.zeros(n_w)
    h = dt / n
    right, left = _side_fractions(lin, trn, p[_HD_TURN_GAIN])  # fixed over the step: computed once
    scale = _speed_scale(p[_HD_TOP_SPEED], p[_HD_RADIUS], acc)
    decay, gain = _wheel_response(p, h)
    for _ in range(n):
        _loop_substep(p, x, w, right, left, scale, decay, gain, h, total, t, reaction_total, reaction)
    torque, torque_prev, now, before = n_w + 2, 2 * n_w + 2, 5 * n_w + 5, 6 * n_w + 5
    for k in range(n_w):  # the mean torque of the internal steps: what the plant holds next step
        x[torque_prev + k] = x[torque + k]
        x[torque + k] = total[k] / n
        x[before + k] = x[now + k]  # and the machine's mean reaction to its feedforward
        x[now + k] = reaction_total[k] / n


@njit(**JIT)
def _hydro_advance(p, x, inputs, dt, torques):
    """:meth:`HydrostaticDrive.advance`: status, ``x`` (state size,) and ``torques`` (n_wheels,) in place."""
    n = _hd_n(p)
    status = _refusal(x, 7 * n + 5, inputs, dt, torques, n)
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
    velocity ramping of §3.2.1), and while it rises no faster than makes the command accelerate
    at ``acceleration_limit`` (m/s^2 at the ground; 0: no limit): the trapezoidal velocity
    profile of §4.4 at a slope the machine follows with its front wheels on the ground. Such a
    limited rise ends in a proportional zone: the stroke's rate is ``clip((fraction_target -
    fraction) / approach_time, -rise, rise)`` (s; 0: none), so the command's acceleration, and with
    it the feedforward's torque, falls continuously to 0 where it reaches its target (a rise at
    1 / rise_time keeps its rise_time). The wheel
    speed command is ``w_cmd = top_speed / wheel_radius * accelerator * fraction`` (rad/s). The
    side's motor tracks it on the mean rate of its wheels::

        T_side = clip(2 (speed_gain * e + integral + acceleration_feedforward * dw_cmd/dt),
                      -2 t_max, 2 t_max),  e = w_cmd - mean(w)  (dw_cmd/dt: while |w_cmd| rises),
        d(integral)/dt = integral_gain * e  (held while T_side saturates in e's direction, and
        in a stop: from the ramp slowing the side until its wheels, running ahead of the command,
        have slowed to within integral_band of it, held, and discharged to 0 at most if it drives them on;
        so the drive holds the wheels where they stop, as a hydrostatic motor at neutral holds
        its wheel on the oil's stiffness, not where the stop ramp went),

    the feedforward giving the torque the command's acceleration needs (``acceleration_feedforward``
    the machine's inertia referred to a wheel, kg m^2; 0: none), so that the integral is not
    charged by the wheels' lag behind a ramp and pays nothing back as overshoot; neither part
    changes the loop's poles nor its hold (docs/linear-models.md, the worked example). It acts
    while the command's magnitude rises: a stop's ramp asks more deceleration than t_max gives,
    and the stopping logic above ends it;
    and the chain shares it between the wheels as a stiff, damped coupling of their rates,
    ``chain = chain_gain * (w_rear - w_front) + chain_spring``, ``d(chain_spring)/dt =
    chain_stiffness * (w_rear - w_front)``: front ``T_side / 2 + chain``, rear ``T_side / 2 - chain``.
    In a co-simulation the plant holds each step's torques constant and the drive sees the
    wheel rates only at the communication points, one step late: sampled that way the loop is
    stable only for ``speed_gain * step / J < 1`` (J the wheel inertia; 2.4 ms here) and the
    chain's ``2 chain_gain * step / J < 1``. So a step does not sample the loop: it runs it
    (docs/coupling.md). Each wheel is modelled as ``J dw/dt = T - c w - L - R`` (``wheel_inertia``,
    ``wheel_friction``: the plant's wheel joint; L its load torque from the ground, held over a
    step; R the machine's reaction to the feedforward, ``(1 - J / acceleration_feedforward)``
    times the feedforward's part of T, :func:`_machine_reaction`: the load of the machine the
    feedforward accelerates along the command, known in advance, so that the feedforward does
    not spin a lone model wheel up until the filtered L has learnt the machine, a lag that grew
    with the communication step). A step from t to t + h, given the measured rates w(t):

    1. the load estimate of each wheel is corrected: the load that takes the model from the
       last measured rate to w(t) under the torque applied meanwhile (less its R), low-pass filtered with a
       time constant of ``load_filter_steps`` steps at steps from ``load_filter_from`` on,
       proportionally fewer below (:func:`load_filter_steps`): each side's mean load so, each
       wheel's difference from it at :data:`LOAD_DIFFERENCE_FILTER` of that time constant;
    2. the rates at t + h are predicted from w(t) under the torques the plant holds over this
       step (the drive's current outputs, with their R);
    3. ramp, motors and chains run in internal steps on the model rates from t + h to t + 2 h
       (:func:`internal_steps`: of ``internal_step`` up to ``STEP_SUBSTEPS`` of them, then
       ``STEP_SUBSTEPS`` or more, each within ``LOOP_STEP_MARGIN`` of the loop's stability
       limit, :func:`loop_step_limit`), and the new outputs are their mean torques, which the
       plant holds over the next step.

    With an exact model the plant's wheels then follow the internally integrated loop, whatever
    the step; docs/coupling.md derives the bounds and checks the mismatched cases (wheels on
    the ground) numerically.

    State (plain array, ``hd_state_layout(n)["size"]`` entries): [fraction right, fraction left, integral
    right, integral left (N m), chain spring right, chain spring left (N m), torque x 4 (N m,
    the outputs), torque of the step before x 4 (N m), measured rate of the step before x 4
    (rad/s), load estimate x 4 (N m), stopping right, stopping left (1.0 from the ramp slowing
    the side until its wheels have slowed to within integral_band of the command; else 0.0),
    the step before (s; 0 before the first), R x 4 (N m, the mean of the internal steps that
    made the outputs), R of the step before x 4 (N m)], wheels in the
    order front-right, rear-right, front-left, rear-left; for n wheels :func:`hd_state_layout`
    (n - 2 chain springs, the right side's first, and n entries of each per-wheel part).
    """

    model = "hydrostatic"

    def __init__(self, t_max, rise_time, fall_time, top_speed, wheel_radius, turn_gain, speed_gain,
                 integral_gain, chain_gain, chain_stiffness, wheel_inertia, wheel_friction, internal_step,
                 load_filter_steps, load_filter_from, integral_band, initial_torque=None, *, sides, axles=None,
                 acceleration_limit=0.0, acceleration_feedforward=0.0, approach_time=0.0):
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
        self.acceleration_limit = _nonnegative("acceleration_limit", acceleration_limit)
        self.acceleration_feedforward = _nonnegative("acceleration_feedforward", acceleration_feedforward)
        self.approach_time = _nonnegative("approach_time", approach_time)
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
                                self.acceleration_limit, self.acceleration_feedforward, self.approach_time,
                                self.n_wheels, *right, *left, len(right)])
        # the loop's stability limit (s) and, last in the parameters, the longest internal step it allows
        self.loop_step_limit = loop_step_limit(self._params)
        self._params = _frozen([*self._params, LOOP_STEP_MARGIN * self.loop_step_limit])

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
        "internal_step": Parameter("s", "Hydrostatic: internal step of the motors' loop within a communication "
                                   "step of up to 4 of them (longer steps: 4 or more internal steps, within half "
                                   "the loop's stability limit)", key="internal_step", lo=1e-5),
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
        "acceleration_limit": Parameter("m/s2", "Hydrostatic: largest ground acceleration the wheel speed command "
                                        "rises at (the pump's stroke rate slowed where 1/rise_time would exceed "
                                        "it); 0: none", key="acceleration_limit", fallback=0.0, **_NONNEG),
        "acceleration_feedforward": Parameter("kg.m2", "Hydrostatic: inertia per wheel the speed loop's acceleration "
                                              "feedforward multiplies the command's rate by (the machine's mass "
                                              "referred to a wheel); 0: none", key="acceleration_feedforward",
                                              fallback=0.0, **_NONNEG),
        "approach_time": Parameter("s", "Hydrostatic: time constant of the speed command's approach to its target "
                                   "where acceleration_limit caps its rise: the stroke rises at clip((target - "
                                   "stroke) / approach_time, rise rate), so the command's acceleration and the "
                                   "feedforward fall continuously to 0; 0: none",
                                   key="approach_time", fallback=0.0, **_NONNEG),
    },
    per_wheel={"initial_torque": Parameter("N.m", "Hydrostatic: torque the drive holds the {wheel} wheel with at "
                                           "the start (the equilibrium's holding torque; 0: none)", fallback=0.0,
                                           **WITHIN_T_MAX)},
    build=lambda v, sides, axles: HydrostaticDrive(**v, sides=sides, axles=axles),
    advance=_hydro_advance, entry=_hydro_entry))
