"""Joystick map and torque ramp (ssmm_core.components.drivetrain) against the reference facts of docs/conventions.md."""
import math

import numpy as np
import pytest

from model_helpers import cat262c, cat_drive_values, cat_ramp, cat_torque_model
from ssmm_core.components import drivetrain as dt

TMAX = 1976.4  # the Cat 262C's t_max (docs/conventions.md): its machine file's, checked below
CAT_T_MAX = cat_drive_values("torque")["t_max"]


def joystick_torques(*args, **kwargs):
    """``dt.joystick_torques`` at the Cat 262C's t_max unless one is given."""
    if len(args) < 4:
        kwargs.setdefault("t_max", CAT_T_MAX)
    return dt.joystick_torques(*args, **kwargs)


def test_the_cat_file_has_the_documented_t_max():
    assert CAT_T_MAX == TMAX


# ---- joystick map: expected values computed by hand from the rule in docs/conventions.md ---------------
def test_straight_accelerator_03_gives_592_92_per_wheel():
    right, left = joystick_torques(0.3, 1.0, 0.0)
    assert right == pytest.approx(592.92, abs=1e-9)
    assert left == pytest.approx(592.92, abs=1e-9)
    np.testing.assert_allclose(dt.wheel_commands(0.3, 1.0, 0.0, CAT_T_MAX, cat262c().sides), [592.92] * 4, atol=1e-9)


def test_reverse_is_negative():
    right, left = joystick_torques(0.4, -1.0, 0.0)
    assert right == pytest.approx(-1976.4 * 0.4) and left == pytest.approx(-1976.4 * 0.4)


def test_in_place_turn_accelerator_03_uncapped():
    t_turn = min(1976.4 * 0.3 * 85 / 30, 1976.4)  # 1679.94 < Tmax: the cap is inactive
    assert t_turn == pytest.approx(1679.94)
    right, left = joystick_torques(0.3, 0.0, 1.0)
    assert right == pytest.approx(-t_turn, abs=1e-9)
    assert left == pytest.approx(+t_turn, abs=1e-9)
    np.testing.assert_allclose(dt.wheel_commands(0.3, 0.0, 1.0, CAT_T_MAX, cat262c().sides), [-t_turn, -t_turn, t_turn, t_turn])


def test_in_place_turn_accelerator_04_capped_at_tmax_turn():
    raw = 1976.4 * 0.4 * 85 / 30  # 2239.92 > Tmax * |turn| = 1976.4: capped
    assert raw > 1976.4
    right, left = joystick_torques(0.4, 0.0, 1.0)
    assert (right, left) == pytest.approx((-1976.4, 1976.4))
    # negative turn keeps its sign; half turn caps at Tmax * 0.5 = 988.2 (raw 1119.96)
    right, left = joystick_torques(0.4, 0.0, -0.5)
    assert (right, left) == pytest.approx((988.2, -988.2))


def test_combined_normalised_and_scaled_to_tmax():
    # linear 0.8, turn 0.6: |l|+|t| = 1.4 > 1 -> l = 0.8/1.4, t = 0.6/1.4
    acc = 1.0
    l, t = 0.8 / 1.4, 0.6 / 1.4
    t_lin = 1976.4 * acc * l                        # 1129.37
    t_turn = min(1976.4 * acc * 85 / 30 * t, 1976.4 * t)  # capped at 847.03
    s = abs(t_lin) + abs(t_turn)                    # = Tmax exactly here -> no scaling
    k = min(1.0, 1976.4 / s)
    right, left = joystick_torques(acc, 0.8, 0.6)
    assert right == pytest.approx(k * (t_lin - t_turn))
    assert left == pytest.approx(k * (t_lin + t_turn))


def test_mixed_commands():
    # accelerator 0.9, linear 0.6, turn 0.4: T_turn capped at Tmax * 0.4
    t_lin = 1976.4 * 0.9 * 0.6                                  # 1067.256
    t_turn = min(1976.4 * 0.9 * 85 / 30 * 0.4, 1976.4 * 0.4)    # min(2015.93, 790.56)
    assert t_lin + t_turn < 1976.4
    assert joystick_torques(0.9, 0.6, 0.4) == pytest.approx((t_lin - t_turn, t_lin + t_turn))
    # accelerator 0.3, linear 0.5, turn 0.5: cap inactive
    t_lin, t_turn = 1976.4 * 0.3 * 0.5, 1976.4 * 0.3 * 85 / 30 * 0.5   # 296.46, 839.97
    assert t_turn < 1976.4 * 0.5
    assert joystick_torques(0.3, 0.5, 0.5) == pytest.approx((t_lin - t_turn, t_lin + t_turn))
    # custom t_max = 100, accelerator 1, linear 0.9, turn 0.1: T_lin 90, T_turn min(28.3, 10)
    assert joystick_torques(1.0, 0.9, 0.1, t_max=100.0) == pytest.approx((80.0, 100.0))


def test_total_never_exceeds_tmax():
    # after normalisation and the cap, |T_lin| + |T_turn| <= Tmax (|l| + |t|) <= Tmax, so the
    # final scaling rule is a guard: check the invariant over random (saturated) inputs
    rng = np.random.default_rng(1)
    for acc, l, t in rng.uniform([0, -1.5, -1.5], [1, 1.5, 1.5], size=(500, 3)):
        r, left = joystick_torques(acc, l, t)
        t_lin, t_turn = (r + left) / 2, (left - r) / 2
        assert abs(t_lin) + abs(t_turn) <= 1976.4 * (1 + 1e-12)
        assert abs(r) <= 1976.4 * (1 + 1e-12) and abs(left) <= 1976.4 * (1 + 1e-12)


def test_saturation_and_validation():
    assert joystick_torques(1.5, 1.0, 0.0) == joystick_torques(1.0, 1.0, 0.0)
    assert joystick_torques(-0.2, 1.0, 0.0) == (0.0, 0.0)
    assert joystick_torques(0.3, 3.0, 0.0) == joystick_torques(0.3, 1.0, 0.0)
    for kwargs, name in (({"accelerator": math.nan}, "accelerator"),
                         ({"linear": math.inf}, "linear"), ({"turn": -math.inf}, "turn")):
        args = {"accelerator": 0.3, "linear": 0.0, "turn": 0.0, **kwargs}
        with pytest.raises(ValueError, match=name):
            joystick_torques(**args)
    with pytest.raises(ValueError, match="t_max"):
        joystick_torques(0.3, 1.0, 0.0, t_max=-1.0)


# ---- ramp ---------------------------------------------------------------------------------
def test_ramp_rates_documented_values():
    r = cat_ramp()
    assert r.rise_rate == pytest.approx(TMAX / 0.2) and r.fall_rate == pytest.approx(TMAX / 0.1)


def test_ramp_zero_to_full_in_0_2_s_and_back_in_0_1_s_exact():
    r = cat_ramp()
    full = np.full(4, TMAX)
    s0 = r.initial_state(4)
    assert s0.tolist() == [0.0] * 4
    assert r.step(s0, full, 0.2).tolist() == full.tolist()              # exactly there at 0.2 s
    np.testing.assert_allclose(r.step(s0, full, 0.1), full / 2, rtol=1e-15)  # half way at 0.1 s
    assert (r.step(s0, full, 0.2 * (1 - 1e-9)) < TMAX).all()             # not before
    np.testing.assert_allclose(r.step(full, np.zeros(4), 0.05), full / 2, rtol=1e-15)
    assert r.step(full, np.zeros(4), 0.1).tolist() == [0.0] * 4
    assert (r.step(full, np.zeros(4), 0.1 * (1 - 1e-9)) > 0).all()


def test_ramp_exact_for_any_step_split():
    r = cat_ramp()
    cmd = np.array([592.92, -1679.94, 1679.94, 0.0])
    start = np.array([0.0, 1000.0, -300.0, -1976.4])  # includes sign reversals and a fall
    for n in (1, 3, 7, 50, 333):
        s = start.copy()
        for _ in range(n):
            s = r.step(s, cmd, 0.25 / n)
        np.testing.assert_allclose(s, r.step(start, cmd, 0.25), rtol=0, atol=1e-9)
    # sign reversal 1000 -> -1679.94: fall 1000 at 19764 N m/s, then rise 1679.94 at 9882 N m/s
    t_rev = 1000 / (TMAX / 0.1) + 1679.94 / (TMAX / 0.2)
    assert r.step(start, cmd, t_rev)[1] == pytest.approx(-1679.94, abs=1e-9)
    assert r.step(start, cmd, 0.9 * t_rev)[1] > -1679.94
    mid = 1000 / (TMAX / 0.1)
    assert r.step(start, cmd, mid)[1] == pytest.approx(0.0, abs=1e-9)


def test_ramp_smaller_step_is_proportionally_shorter():
    r = cat_ramp()
    s = r.step(np.zeros(4), np.full(4, 592.92), 0.03)
    np.testing.assert_allclose(s, 0.03 * TMAX / 0.2)
    assert r.step(np.zeros(4), np.full(4, 592.92), 592.92 / (TMAX / 0.2)).tolist() == [592.92] * 4


def test_ramp_state_is_plain_array_not_mutated():
    r = cat_ramp()
    s = np.array([1.0, 2.0, 3.0, 4.0])
    saved = s.copy()
    out = r.step(s, np.zeros(4), 1e-3)
    assert isinstance(out, np.ndarray) and out.dtype == float and out.shape == (4,)
    assert s.tolist() == saved.tolist()
    # restore-and-repeat gives identical results
    assert r.step(saved, np.zeros(4), 1e-3).tolist() == out.tolist()


def test_ramp_validation():
    r = cat_ramp()
    with pytest.raises(ValueError, match="command"):
        r.step(np.zeros(4), [0, np.nan, 0, 0], 0.1)
    with pytest.raises(ValueError, match="state"):
        r.step([0, 0, np.inf, 0], np.zeros(4), 0.1)
    with pytest.raises(ValueError, match="dt"):
        r.step(np.zeros(4), np.zeros(4), -0.1)
    with pytest.raises(ValueError, match="shape"):
        r.step(np.zeros(4), np.zeros(3), 0.1)
    with pytest.raises(ValueError, match="rise_time"):
        dt.TorqueRamp(TMAX, rise_time=0.0, fall_time=0.1)


def test_drivetrain_combines_map_and_ramp():
    d = cat_torque_model()
    s = d.step(d.initial_state(), 0.3, 1.0, 0.0, 0.03)
    np.testing.assert_allclose(s, [0.03 * TMAX / 0.2] * 4)
    s = d.step(s, 0.3, 1.0, 0.0, 1.0)
    np.testing.assert_allclose(s, [592.92] * 4)


# ---- the hydrostatic drive's speed command and feedforward (issue #35 item 5) ----------------------------
def _hydrostatic(**changes):
    from model_helpers import cat_hydrostatic
    return cat_hydrostatic(**changes)


def _command_after(drive, accelerator, seconds, step=1e-3):
    """The right side's wheel speed command (rad/s) ``seconds`` after a full linear joystick step
    from rest, the wheels held at rest."""
    x = drive.initial_state()
    for _ in range(round(seconds / step)):
        x = drive.step(x, accelerator, 1.0, 0.0, step, [0.0] * drive.n_wheels)
    return drive.speed_commands(x, accelerator)[0]


@pytest.mark.parametrize("accelerator", [0.3, 1.0])
def test_speed_command_rises_at_the_acceleration_limit(accelerator):
    """Behaviour: with acceleration_limit the command rises at that ground acceleration whatever
    the accelerator (the pump's stroke slowed), a trapezoid; 1/rise_time alone would reach the
    top in 0.2 s."""
    a_max, r = 0.7, 0.45
    drive = _hydrostatic(acceleration_limit=a_max, wheel_radius=r)
    top = drive.top_speed / r * accelerator
    assert _command_after(drive, accelerator, 0.5) == pytest.approx(a_max / r * 0.5, rel=1e-9)
    assert _command_after(drive, accelerator, 0.2) < 0.5 * top
    assert _command_after(_hydrostatic(acceleration_limit=0.0), accelerator, 0.2) == pytest.approx(top)


def test_small_speed_change_keeps_the_rise_time():
    """Behaviour: where 1/rise_time is the slower rate (a small accelerator: 0.02 of 3.33 m/s in
    0.2 s is 0.33 m/s^2 < 0.7), the stroke still reaches its target in rise_time = 0.2 s."""
    drive = _hydrostatic(acceleration_limit=0.7)
    top = drive.top_speed / drive.wheel_radius * 0.02
    assert _command_after(drive, 0.02, 0.1) == pytest.approx(0.5 * top, rel=1e-9)
    assert _command_after(drive, 0.02, 0.2) == pytest.approx(top, rel=1e-9)


def test_feedforward_adds_the_torque_the_commands_acceleration_needs():
    """Behaviour: on the first step of a ramp (one internal step, so both drives see the same
    wheel rates) the feedforward adds acceleration_feedforward * dw_cmd/dt to each wheel's
    torque, dw_cmd/dt = acceleration_limit / r here; nothing at a steady command."""
    j_ff, a_max, step = 187.8, 0.7, 1e-3
    with_ff, without = (_hydrostatic(acceleration_limit=a_max, acceleration_feedforward=j, internal_step=step)
                        for j in (j_ff, 0.0))
    rates = [0.0] * 4
    x1 = with_ff.step(with_ff.initial_state(), 0.3, 1.0, 0.0, step, rates)
    x0 = without.step(without.initial_state(), 0.3, 1.0, 0.0, step, rates)
    np.testing.assert_allclose(with_ff.torques(x1) - without.torques(x0), j_ff * a_max / 0.45, rtol=1e-9)
    steady = without.initial_state()
    steady[0] = steady[1] = 1.0  # the stroke at its target: a steady command
    np.testing.assert_array_equal(with_ff.torques(with_ff.step(steady, 0.3, 1.0, 0.0, step, rates)),
                                  without.torques(without.step(steady, 0.3, 1.0, 0.0, step, rates)))


def test_limited_command_approaches_its_target_continuously():
    """Behaviour: with approach_time the limited command's acceleration falls continuously to 0
    (its rate is clip((target - command) / approach_time, +-limit): within acceleration_limit *
    approach_time of the target it is the gap over approach_time), so the feedforward's torque has
    no step where the command arrives; without it the acceleration jumps from the limit to 0."""
    a_max, tau, step, accelerator = 0.7, 0.1, 1e-3, 0.3
    for approach, biggest_jump in ((tau, 0.02 * a_max), (0.0, 0.5 * a_max)):  # a step ends mid-step
        drive = _hydrostatic(acceleration_limit=a_max, approach_time=approach)
        top = drive.top_speed * accelerator  # m/s at the ground
        x, v = drive.initial_state(), [0.0]
        for _ in range(round((top / a_max + 1.0) / step)):
            x = drive.step(x, accelerator, 1.0, 0.0, step, [0.0] * 4)
            v.append(drive.speed_commands(x, accelerator)[0] * drive.wheel_radius)
        acc = np.diff(v) / step
        jumps = np.abs(np.diff(acc))
        if approach:
            assert jumps.max() < biggest_jump
            gap = top - np.asarray(v[1:])
            zone = gap < 0.5 * a_max * tau  # inside the proportional zone: the gap over approach_time
            np.testing.assert_allclose(acc[zone], gap[zone] / tau, rtol=0.02, atol=1e-6)
        else:
            assert jumps.max() > biggest_jump
        assert abs(v[-1] - top) < 1e-3 * top
