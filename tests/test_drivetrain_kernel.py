"""The compiled drivetrain step (``_torque_step``, ``_hydro_step``) and its in-place entry point
``advance``: bit-identical to the pure-Python implementation it replaced, and the statuses.

The ``ref_*`` functions below are that Python code (ssmm_core.components.drivetrain before it was compiled,
validation left out), kept as the reference: the comparisons guard against change only (the
physics itself is tested in test_drivetrain.py and test_fidelity.py). Bit-identical means the
same bytes (``tobytes``), so a signed zero or a reordered sum would fail. ``python
tests/test_drivetrain_kernel.py`` prints µs per call of the reference, ``step`` and ``advance``.
"""
import math

import numpy as np
import pytest

from model_helpers import cat262c, cat_hydrostatic, cat_ramp, cat_torque_model
from ssmm_core.components import drivetrain as dt
from ssmm_core.components.drivetrain import hydrostatic
from ssmm_core import kernels

#: the Cat 262C's wheels of each side, front to rear
RIGHT, LEFT = dt.side_order(cat262c().sides, cat262c().axles)


# ---- the reference: the Python implementation before the kernels ------------------------------
def ref_clip(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


def ref_joystick_torques(accelerator, linear, turn, t_max):
    acc = ref_clip(float(accelerator), 0.0, 1.0)
    lin = ref_clip(float(linear), -1.0, 1.0)
    trn = ref_clip(float(turn), -1.0, 1.0)
    s = abs(lin) + abs(trn)
    if s > 1.0:
        lin /= s
        trn /= s
    t_lin = t_max * acc * lin
    t_turn = t_max * acc * dt.TURN_GAIN * trn
    cap = t_max * abs(trn)
    if abs(t_turn) > cap:
        t_turn = math.copysign(cap, t_turn)
    total = abs(t_lin) + abs(t_turn)
    if total > t_max:
        k = t_max / total
        t_lin *= k
        t_turn *= k
    return t_lin - t_turn, t_lin + t_turn


def ref_ramp_scalar(y, u, dt_, rise_rate, fall_rate):
    if y == u or dt_ <= 0.0:
        return u if y == u else y
    if y * u < 0.0 or abs(u) < abs(y):
        target = u if y * u >= 0.0 else 0.0
        t_fall = abs(y - target) / fall_rate
        if dt_ < t_fall:
            return y - math.copysign(fall_rate * dt_, y)
        dt_ -= t_fall
        y = target
        if y == u:
            return u
    t_rise = abs(u - y) / rise_rate
    if dt_ < t_rise:
        return y + math.copysign(rise_rate * dt_, u - y)
    return u


def ref_stroke(y, u, dt_, rise, fall, tau):
    """The stroke's move: ref_ramp_scalar, its rise at clip((u - y) / tau, -rise, rise) when tau > 0
    (linear until within rise * tau of u, then exponential)."""
    if tau <= 0.0 or y == u or dt_ <= 0.0 or (y * u >= 0.0 and abs(u) < abs(y)):
        return ref_ramp_scalar(y, u, dt_, rise, fall)
    if y * u < 0.0:  # a sign reversal: the fall to zero, then the rise
        if dt_ < abs(y) / fall:
            return ref_ramp_scalar(y, u, dt_, rise, fall)
        dt_ -= abs(y) / fall
        y = 0.0
    zone = rise * tau
    if abs(u - y) > zone:
        t_lin = (abs(u - y) - zone) / rise
        if dt_ <= t_lin:
            return y + math.copysign(rise * dt_, u - y)
        dt_ -= t_lin
        y = u - math.copysign(zone, u - y)
    return u - (u - y) * math.exp(-dt_ / tau)


def ref_ramp_step(ramp, state, command, dt_):
    return np.array([ref_ramp_scalar(a, b, dt_, ramp.rise_rate, ramp.fall_rate)
                     for a, b in zip(list(map(float, state)), list(map(float, command)))])


def ref_torque_step(model, state, accelerator, linear, turn, dt_):
    t_right, t_left = ref_joystick_torques(accelerator, linear, turn, model.t_max)
    return ref_ramp_step(model.ramp, state, (t_right, t_right, t_left, t_left), dt_)


def ref_side_fractions(linear, turn, turn_gain):
    lin = ref_clip(float(linear), -1.0, 1.0)
    trn = ref_clip(float(turn), -1.0, 1.0)
    s = abs(lin) + abs(trn)
    if s > 1.0:
        lin, trn = lin / s, trn / s
    right, left = lin - turn_gain * trn, lin + turn_gain * trn
    m = max(abs(right), abs(left))
    return (right / m, left / m) if m > 1.0 else (right, left)


def ref_motor(d, integral, stopping, e, w, dt_, command_rate):
    limit = 2.0 * d.t_max
    feedforward = d.acceleration_feedforward * command_rate  # the torque the command's acceleration needs
    if stopping != 0.0 and e * w < 0.0 and abs(e) > d.integral_band:  # a stop, wheels ahead: held
        i_new = integral
        if integral * e < 0.0:  # unless it drives them on: then it discharges, to 0 at most
            i_new = integral + d.integral_gain * e * dt_
            if i_new * integral < 0.0:
                i_new = 0.0
    else:
        stopping = 0.0
        i_new = ref_clip(integral + d.integral_gain * e * dt_, -d.t_max, d.t_max)
    u = 2.0 * (d.speed_gain * e + i_new + feedforward)
    if abs(u) > limit and (u > 0) == (e > 0):
        i_new = integral
        u = 2.0 * (d.speed_gain * e + i_new + feedforward)
    torque = ref_clip(u, -limit, limit)  # and the feedforward's part of it: less the torque without it
    return i_new, stopping, torque, torque - ref_clip(2.0 * (d.speed_gain * e + i_new), -limit, limit)


def ref_reaction(d, feedforward):
    """The machine's load on a wheel its feedforward torque accelerates: the share of
    acceleration_feedforward beyond the wheel model's inertia."""
    if d.acceleration_feedforward <= d.wheel_inertia:
        return 0.0
    return (1.0 - d.wheel_inertia / d.acceleration_feedforward) * feedforward


def ref_wheel_response(d, dt_):
    j, c = d.wheel_inertia, d.wheel_friction
    if c == 0.0:
        return 1.0, dt_ / j
    return math.exp(-c * dt_ / j), -math.expm1(-c * dt_ / j) / c


def ref_hydro_step(d, state, accelerator, linear, turn, dt_, wheel_rates):
    """HydrostaticDrive's step as written in its docstring: load estimates corrected, rates
    predicted to the step's end, the loop run on the wheel model over the next step."""
    x, w = [float(v) for v in state], [float(v) for v in wheel_rates]
    if dt_ == 0.0:
        return np.array(x)
    torque, torque_prev, rate_prev, load, h_prev, stopping = x[6:10], x[10:14], x[14:18], x[18:22], x[24], x[22:24]
    reaction, reaction_prev = x[25:29], x[29:33]
    if h_prev > 0.0:
        decay, gain = ref_wheel_response(d, h_prev)
        steps = d.load_filter_steps * min(1.0, dt_ / d.load_filter_from) if d.load_filter_from > 0.0 \
            else d.load_filter_steps
        blend = -math.expm1(-1.0 / steps) if steps > 0.0 else 1.0
        innovation = [torque_prev[k] - reaction_prev[k] - (w[k] - decay * rate_prev[k]) / gain - load[k]
                      for k in range(4)]
        # each side's mean innovation at blend, the wheels' differences from it faster
        blend_difference = -math.expm1(-1.0 / (hydrostatic.LOAD_DIFFERENCE_FILTER * steps)) if steps > 0.0 else 1.0
        for side in (RIGHT, LEFT):
            mean = 0.0
            for k in side:
                mean += innovation[k]
            mean *= 1.0 / len(side)
            for k in side:
                load[k] += blend * mean + blend_difference * (innovation[k] - mean)
    decay, gain = ref_wheel_response(d, dt_)
    rate_prev = list(w)
    w = [decay * w[k] + gain * (torque[k] - reaction[k] - load[k]) for k in range(4)]
    # internal steps of internal_step, of dt / STEP_SUBSTEPS where longer, at most the stable step
    longest = min(hydrostatic.LOOP_STEP_MARGIN * d.loop_step_limit, max(d.internal_step, dt_ / hydrostatic.STEP_SUBSTEPS))
    n = max(1, int(math.ceil(dt_ / longest * (1.0 - 1e-9))))
    sub = dt_ / n
    fractions, integral, spring, total, reaction_total = x[:2], x[2:4], x[4:6], [0.0] * 4, [0.0] * 4
    target = ref_side_fractions(linear, turn, d.turn_gain)
    scale = d.top_speed / d.wheel_radius * ref_clip(float(accelerator), 0.0, 1.0)
    decay, gain = ref_wheel_response(d, sub)
    rise = d.rise_rate  # the stroke's rate, slower where the command's acceleration would exceed the limit
    if d.acceleration_limit > 0.0 and scale > 0.0:
        rise = min(rise, d.acceleration_limit / (scale * d.wheel_radius))
    tau = d.approach_time if rise < d.rise_rate else 0.0  # the proportional zone of a limited rise only
    for _ in range(n):
        for side in range(2):  # the ramp slows the side: a stop starts
            if fractions[side] != 0.0 and (target[side] * fractions[side] < 0.0
                                           or abs(target[side]) < abs(fractions[side])):
                stopping[side] = 1.0
        before = fractions
        fractions = [ref_stroke(f, u, sub, rise, d.fall_rate, tau) for f, u in zip(fractions, target)]
        t, r = [0.0] * 4, [0.0] * 4
        for side, (front, rear) in enumerate((RIGHT, LEFT)):
            command = fractions[side] * scale
            w_mean = 0.5 * (w[front] + w[rear])
            command_rate = (fractions[side] - before[side]) * scale / sub  # the feedforward's: rises only
            if abs(fractions[side]) <= abs(before[side]):
                command_rate = 0.0
            integral[side], stopping[side], t_side, ff_side = ref_motor(d, integral[side], stopping[side],
                                                                        command - w_mean, w_mean, sub, command_rate)
            r[front] = r[rear] = ref_reaction(d, 0.5 * ff_side)
            slip = w[rear] - w[front]
            spring[side] = ref_clip(spring[side] + d.chain_stiffness * slip * sub, -2 * d.t_max, 2 * d.t_max)
            chain = d.chain_gain * slip + spring[side]
            t[front], t[rear] = 0.5 * t_side + chain, 0.5 * t_side - chain
        for k in range(4):
            w[k] = decay * w[k] + gain * (t[k] - r[k] - load[k])
            total[k] += t[k]
            reaction_total[k] += r[k]
    mean = [v / n for v in total]
    return np.array(fractions + integral + spring + mean + torque + rate_prev + load + stopping + [dt_]
                    + [v / n for v in reaction_total] + reaction)


# ---- random cases -------------------------------------------------------------------------------
def _joystick(rng):
    """accelerator, linear, turn: often saturated or on the edges that branch the map."""
    special = [0.0, -0.0, 1.0, -1.0, 0.5, 1.5, -1.5]
    return [float(rng.choice(special)) if rng.random() < 0.25 else float(v)
            for v in rng.uniform([-0.2, -1.3, -1.3], [1.2, 1.3, 1.3])]


def _dt(rng, longest=2.0):
    return float(rng.choice([v for v in (0.0, 1e-4, 1e-3, 1e-3, 1e-2, 0.05, 0.3, 2.0) if v <= longest]))


HYDRO_MODELS = [cat_hydrostatic(),
                cat_hydrostatic(t_max=800.0, rise_time=0.3, fall_time=0.05, top_speed=2.0,
                                    wheel_radius=0.4, turn_gain=1.7, speed_gain=900.0,
                                    integral_gain=5e4, chain_gain=2e3, chain_stiffness=3e5,
                                    wheel_inertia=2.0, wheel_friction=0.0, internal_step=1e-3,
                                    load_filter_steps=0.0, integral_band=0.5,
                                    initial_torque=[300.0, -200.0, 790.0, 50.0]),
                cat_hydrostatic(turn_gain=0.0, speed_gain=0.0, integral_gain=0.0, chain_gain=0.0,
                                    chain_stiffness=0.0, load_filter_steps=3.0, load_filter_from=0.0,
                                    integral_band=0.0),
                cat_hydrostatic(acceleration_limit=0.0, acceleration_feedforward=0.0),  # the drive before issue #35
                cat_hydrostatic(approach_time=0.0),  # the limit and feedforward without the proportional zone
                cat_hydrostatic(acceleration_limit=3.0, acceleration_feedforward=50.0, t_max=800.0, approach_time=0.02),
                cat_hydrostatic(acceleration_limit=6.0, approach_time=0.5)]  # the limit caps only high accelerators
TORQUE_MODELS = [cat_torque_model(), cat_torque_model(t_max=1500.0, rise_time=0.5, fall_time=0.05),
                 cat_torque_model(full_scale=700.0)]


def _same(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("k", range(len(HYDRO_MODELS)))
def test_hydrostatic_step_and_advance_bit_identical_to_reference(k):
    """3000 steps on random inputs (wheel rates up to the motors' saturation and beyond, held
    for 40 steps with noise): step, advance and the reference agree to the bit at every step."""
    d, rng = HYDRO_MODELS[k], np.random.default_rng(10 + k)
    ref, new, adv, torques = d.initial_state(), d.initial_state(), d.initial_state(), np.zeros(4)
    for i in range(3000):
        if i % 40 == 0:
            joystick, step = _joystick(rng), _dt(rng, 0.05)  # the reference runs its internal steps in Python
            base = rng.normal(0.0, [1.0, 5.0, 40.0][i // 40 % 3], 4)
            if np.abs(ref).max() > 1e100:  # rates that never answer the torques: the load estimates
                ref, new, adv = d.initial_state(), d.initial_state(), d.initial_state()  # grow; restart
        rates = base + rng.normal(0.0, 0.1, 4)  # piecewise steady
        ref = ref_hydro_step(d, ref, *joystick, step, rates)
        new = d.step(new, *joystick, step, rates)
        status = d.advance(adv, np.array([*joystick, *rates]), step, torques)
        assert status == 0 and _same(new, ref) and _same(adv, ref), (i, new - ref)
        assert _same(torques, d.torques(ref))
    assert np.abs(ref[6:]).max() > 0.5 * d.t_max or d.speed_gain == 0.0  # the loop saturated


@pytest.mark.parametrize("k", range(len(TORQUE_MODELS)))
def test_torque_model_step_and_advance_bit_identical_to_reference(k):
    d, rng = TORQUE_MODELS[k], np.random.default_rng(20 + k)
    ref, new, adv, torques = d.initial_state(), d.initial_state(), d.initial_state(), np.zeros(4)
    for i in range(3000):
        joystick, step = _joystick(rng), _dt(rng) if i % 2 else 1e-3
        rates = rng.normal(0.0, 3.0, 4)
        ref = ref_torque_step(d, ref, *joystick, step)
        new = d.step(new, *joystick, step)
        assert d.advance(adv, np.array([*joystick, *rates]), step, torques) == 0
        assert _same(new, ref) and _same(adv, ref) and _same(torques, ref), i


def test_public_functions_bit_identical_to_reference():
    rng = np.random.default_rng(3)
    ramp = cat_ramp()
    for _ in range(3000):
        acc, lin, trn = _joystick(rng)
        t_max = float(rng.choice([ramp.full_scale, 100.0, 5000.0]))
        assert _same(dt.joystick_torques(acc, lin, trn, t_max), ref_joystick_torques(acc, lin, trn, t_max))
        gain = float(rng.choice([0.0, 0.6, 1.0, 2.5]))
        assert _same(dt.side_fractions(lin, trn, gain), ref_side_fractions(lin, trn, gain))
        y, u = rng.choice([0.0, -0.0, 300.0, -1976.4, 1976.4], 2) + rng.normal(0, 500.0, 2) * (rng.random() < 0.7)
        step = _dt(rng)
        assert _same(dt.ramp_scalar(y, u, step, 9882.0, 19764.0), ref_ramp_scalar(y, u, step, 9882.0, 19764.0))
        state, command = rng.normal(0, 800.0, 4), rng.normal(0, 800.0, 4)
        assert _same(ramp.step(state, command, step), ref_ramp_step(ramp, state, command, step))


@pytest.mark.parametrize("d", [HYDRO_MODELS[0], TORQUE_MODELS[0]], ids=["hydrostatic", "torque"])
def test_advance_refuses_a_non_finite_input_naming_it(d):
    state0 = d.step(d.initial_state(), 0.8, 0.6, 0.3, 0.05, [1.0, 2.0, 3.0, 4.0])
    good = np.array([0.8, 0.6, 0.3, 1.0, 2.0, 3.0, 4.0])
    for k in range(7):
        for bad in (math.nan, math.inf, -math.inf):
            inputs, state, torques = good.copy(), state0.copy(), np.full(4, 7.0)
            inputs[k] = bad
            if k < 6:
                inputs[k + 1] = math.nan  # the first non-finite one is named
            assert d.advance(state, inputs, 1e-3, torques) == k + 1
            assert _same(state, state0) and torques.tolist() == [7.0] * 4
            assert dt.status_message(k + 1, 4) == f"input {dt.input_names(4)[k]} is not finite"
    assert dt.input_names(4)[:3] == ("accelerator", "linear", "turn")
    assert dt.input_names(4)[3:] == tuple(f"wheel_rates[{i}]" for i in range(4))


@pytest.mark.parametrize("d", [HYDRO_MODELS[0], TORQUE_MODELS[0]], ids=["hydrostatic", "torque"])
def test_advance_refuses_bad_dt_state_and_shapes(d):
    good, state0 = np.array([0.8, 0.6, 0.3, 1.0, 2.0, 3.0, 4.0]), d.initial_state() + 0.25
    for step, status in ((-1e-3, dt.BAD_DT), (math.nan, dt.BAD_DT), (math.inf, dt.BAD_DT)):
        state, torques = state0.copy(), np.zeros(4)
        assert d.advance(state, good, step, torques) == status
        assert _same(state, state0) and torques.tolist() == [0.0] * 4
    state = state0.copy()
    state[-1] = math.inf
    assert d.advance(state, good, 1e-3, np.zeros(4)) == dt.BAD_STATE
    n = len(state0)
    for state, inputs, torques in ((np.zeros(n + 1), good, np.zeros(4)), (state0.copy(), good[:6], np.zeros(4)),
                                   (state0.copy(), good, np.zeros(3))):
        assert d.advance(state, inputs, 1e-3, torques) == dt.BAD_SHAPE
    # dt = 0 is accepted, as by step (the loop is sampled, the ramps and integrals do not move)
    state, torques = state0.copy(), np.zeros(4)
    assert d.advance(state, good, 0.0, torques) == 0
    assert _same(state, d.step(state0, *good[:3], 0.0, good[3:]))
    for status in (dt.BAD_DT, dt.BAD_STATE, dt.BAD_SHAPE):
        assert "finite" in dt.status_message(status, 4) or "shape" in dt.status_message(status, 4)


def test_step_still_names_the_first_bad_argument_in_the_old_order():
    """step checks its arguments before the kernel, in the order of the Python it replaced
    (one sum checks the scalars; the named checks run when it is not finite)."""
    h, d, rates = HYDRO_MODELS[0], TORQUE_MODELS[0], [0.0] * 4
    for args, name in (((math.nan, math.nan, 0.0, 1e-3), "linear"), ((math.nan, 0.0, "x", 1e-3), "turn"),
                       ((math.inf, 0.0, 0.0, 1e-3), "accelerator"), ((0.0, math.nan, 0.0, -1.0), "dt")):
        with pytest.raises(ValueError, match=name):
            h.step(h.initial_state(), *args, rates)
    for args, name in (((math.nan, math.nan, 0.0, -1.0), "accelerator"), ((0.0, 0.0, math.inf, 1e-3), "turn")):
        with pytest.raises(ValueError, match=name):
            d.step(d.initial_state(), *args)
    with pytest.raises(ValueError, match=r"wheel_rates\[2\]"):
        h.step(h.initial_state(), 0.0, 0.0, 0.0, -1.0, [0.0, 0.0, math.nan, 0.0])
    with pytest.raises(ValueError, match="needs the wheel rates"):
        h.step(h.initial_state(), 0.0, 0.0, 0.0, 1e-3)
    with pytest.raises(ValueError, match="shape"):
        d.step(np.zeros(5), 0.0, 0.0, 0.0, 1e-3)
    # finite arguments whose sum overflows are accepted (and saturated), as before
    big = (1e308, 1e308, -1e308)
    assert _same(h.step(h.initial_state(), *big, 1e-3, rates), ref_hydro_step(h, h.initial_state(), *big, 1e-3, rates))
    assert _same(d.step(d.initial_state(), *big, 1e-3), ref_torque_step(d, d.initial_state(), *big, 1e-3))
    # a list state gives the same new array as the array state
    n = dt.hd_state_layout(4)["size"]
    assert _same(h.step([0.0] * n, 0.5, 0.5, 0.5, 1e-3, rates), h.step(np.zeros(n), 0.5, 0.5, 0.5, 1e-3, rates))

def test_models_parameters_frozen_and_jit_options_shared():
    for d in HYDRO_MODELS + TORQUE_MODELS:
        with pytest.raises(ValueError):
            d._params[0] = 1.0
    assert dt.JIT == kernels.JIT


# ---- µs per call, side by side (not a test) ------------------------------------------------------
def _bench(n=20000, repeats=5):
    import time

    def best(fn):
        out = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            out = min(out, time.perf_counter() - t0)
        return out / n * 1e6

    rates, inputs, torques = [0.3, 0.31, 0.29, 0.3], np.array([0.6, 0.8, 0.2, 0.3, 0.31, 0.29, 0.3]), np.zeros(4)
    hydro = lambda d, s: ref_hydro_step(d, s, 0.6, 0.8, 0.2, 1e-3, rates)  # noqa: E731
    torque = lambda d, s: ref_torque_step(d, s, 0.6, 0.8, 0.2, 1e-3)  # noqa: E731
    for name, d, ref in (("hydrostatic", HYDRO_MODELS[0], hydro), ("torque", TORQUE_MODELS[0], torque)):
        s = d.step(d.initial_state(), 0.6, 0.8, 0.2, 1e-3, rates)

        def old():
            for _ in range(n):
                ref(d, s)

        def step():
            for _ in range(n):
                d.step(s, 0.6, 0.8, 0.2, 1e-3, rates)

        def advance():
            x = s.copy()
            for _ in range(n):
                d.advance(x, inputs, 1e-3, torques)

        figures = [best(f) for f in (old, step, advance)]
        print(f"{name:<12} µs/call  reference step {figures[0]:6.2f}   step {figures[1]:6.2f}   "
              f"advance {figures[2]:6.2f}   (reference/advance {figures[0] / figures[2]:.0f}x)")


if __name__ == "__main__":
    _bench()


def test_initial_torque_is_held_at_rest():
    """The drive started with holding torques outputs them at rest and keeps them (wheels at
    rest under the loads they hold): integrals, chain springs and load estimates set so."""
    tau = [276.0, 1088.0, 276.0, 1088.0]
    d = cat262c().drivetrain({f"initial_torque[{k}]": t for k, t in enumerate(tau, 1)})
    x = d.initial_state()
    assert list(d.torques(x)) == tau
    for _ in range(200):
        x = d.step(x, 0.3, 0.0, 0.0, 1e-3, [0.0] * 4)
    assert np.allclose(d.torques(x), tau, rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="initial_torque"):
        cat_hydrostatic(initial_torque=[0.0, 0.0, 0.0, 3000.0])


def test_integral_held_while_braking_wheels_that_run_ahead():
    """Anti-windup during a stop: command 0, wheels still turning faster than the band: the
    integral does not move; below the band (a creep) it integrates. Gains of their own (the logic
    under test, not the file's tuning): on these imposed rates the file's softer loop ends its
    cruise with the integral negative, the load estimate having taken the torque over; without the
    command's acceleration limit and feedforward, which change what the integral holds at the cruise."""
    d = cat_hydrostatic(speed_gain=2000.0, integral_gain=2.0e4, acceleration_limit=0.0, acceleration_feedforward=0.0)
    x = d.initial_state()
    for _ in range(600):  # cruise: the integral charges against the wheels' load
        x = d.step(x, 0.3, 1.0, 0.0, 1e-3, [2.0] * 4)
    assert x[2] > 100.0 and x[22] == 0.0
    for _ in range(200):  # neutral, the wheels still turning: the integral discharged to 0, not below
        x = d.step(x, 0.3, 0.0, 0.0, 1e-3, [1.0] * 4)
    assert x[22] == 1.0 and x[23] == 1.0 and x[2] == 0.0 and x[3] == 0.0
    for _ in range(50):  # stopped, creeping back slower than the band: the integral holds
        x = d.step(x, 0.3, 0.0, 0.0, 1e-3, [-0.5 * d.integral_band] * 4)
    assert x[22] == 0.0 and x[2] > 0.0 and x[3] > 0.0
