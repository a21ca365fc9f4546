"""Arm PID of thesis §3.2.3 (ssmm_core.components.arm_pid): gains, control law, holding the arm, anti-windup."""
import math

import numpy as np
import pytest

from model_helpers import cat_pid, cat_pid_values
from ssmm_core.components import arm_pid

G = 9.81
L, M = 3.3, 1034.0
J_ARM = M * L * L / 3.0  # slender rod about its end (kg m^2)


def test_thesis_gains_formula():
    kp, kd, ki = arm_pid.pid_gains(3.3, 1034.0, 400.0, 0.25, g=9.81)
    kp_hand = 3.3 / 2 * 1034.0 * 9.81 + 3.3 * 400.0 * 9.81  # 16736.841 + 12949.2
    assert kp == pytest.approx(29686.041, abs=1e-6) and kp == pytest.approx(kp_hand, rel=1e-15)
    assert kd == pytest.approx(0.5 * kp_hand * 0.25, rel=1e-15)
    assert ki == pytest.approx(kp_hand / (2 * 0.25), rel=1e-15)
    kp0, kd0, ki0 = arm_pid.pid_gains(3.3, 1034.0, 0.0, 1.0, 9.81)
    assert (kp0, kd0, ki0) == pytest.approx((16736.841, 8368.4205, 8368.4205))


@pytest.mark.parametrize("load_mass", [0.0, 400.0])
def test_default_dead_time_is_stable_on_the_rigid_arm(load_mass):
    # Routh for J s^3 + (Kd + c) s^2 + Kp s + Ki with c = 0: stable iff Kp T^2 > J; J of the arm
    # (and load) about its joint from the Cat 262C model, not from the PID module
    from ssmm_core.engine.model import cat262c
    from ssmm_core.engine.reference import mass_matrix
    model = cat262c(load_mass=load_mass)
    arm = model.arm_bodies[0] - 1
    J = mass_matrix(model, model.q0)[6 + arm, 6 + arm]
    v = cat_pid_values(load_mass=load_mass)
    kp, kd, ki = arm_pid.pid_gains(v["arm_length"], v["arm_mass"], load_mass, v["dead_time"], v["g"])
    assert kd * kp > J * ki
    assert kp * v["dead_time"] ** 2 > 2 * J  # with margin
    assert np.all(np.roots([J, kd, kp, ki]).real < 0)


@pytest.mark.parametrize("kwargs, name", [
    ({"dead_time": -0.1}, "dead_time"), ({"dead_time": 0.0}, "dead_time"),
    ({"arm_length": 0.0}, "arm_length"), ({"arm_mass": -1.0}, "arm_mass"),
    ({"load_mass": math.nan}, "load_mass"), ({"g": -9.81}, "g"),
    ({"arm_mass": 0.0, "load_mass": 0.0}, "arm_mass"),
])
def test_gain_validation(kwargs, name):
    args = {"arm_length": 3.3, "arm_mass": 1034.0, "load_mass": 0.0, "dead_time": 1.0, "g": 9.81, **kwargs}
    with pytest.raises(ValueError, match=name):
        arm_pid.pid_gains(**args)


def test_control_law_terms():
    pid = arm_pid.ArmPid(Kp=100.0, Kd=10.0, Ki=5.0, c=2.0, torque_limit=1e9)
    s = np.array([0.3])
    # e = 0.5, de/dt = -qd = -0.2: tau = 100*0.5 + 10*(-0.2) + 5*0.3 - 2*0.2
    assert pid.torque(s, 0.7, 0.2, 0.2) == pytest.approx(50 - 2 + 1.5 - 0.4)
    tau, s2 = pid.step(s, 0.7, 0.2, 0.2, 0.01)
    assert tau == pytest.approx(49.1)
    assert s2.tolist() == pytest.approx([0.3 + 0.5 * 0.01])
    assert s.tolist() == [0.3]                                  # input state not mutated
    assert pid.step(s, 0.7, 0.2, 0.2, 0.01)[1].tolist() == s2.tolist()  # deterministic
    # default c = 0 (the plant models joint friction)
    assert cat_pid().c == 0.0


def test_saturation_and_input_validation():
    pid = arm_pid.ArmPid(Kp=1000.0, Kd=0.0, Ki=0.0, torque_limit=300.0)
    assert pid.torque([0.0], 1.0, 0.0, 0.0) == 300.0
    assert pid.torque([0.0], -1.0, 0.0, 0.0) == -300.0
    with pytest.raises(ValueError, match="q_ref"):
        pid.step([0.0], math.nan, 0.0, 0.0, 0.01)
    with pytest.raises(ValueError, match="qd"):
        pid.torque([0.0], 0.0, 0.0, math.inf)
    with pytest.raises(ValueError, match="dt"):
        pid.step([0.0], 0.0, 0.0, 0.0, -1.0)
    with pytest.raises(ValueError, match="torque_limit"):
        arm_pid.ArmPid(1.0, 1.0, 1.0, torque_limit=0.0)
    with pytest.raises(ValueError, match="Kp"):
        arm_pid.ArmPid(-1.0, 1.0, 1.0, torque_limit=1.0)


def test_initial_state_presets_integral_torque():
    pid = cat_pid()
    s = pid.initial_state(16000.0)
    assert pid.torque(s, 0.2, 0.2, 0.0) == pytest.approx(16000.0)
    with pytest.raises(ValueError, match="torque_limit"):
        pid.initial_state(1e6)


def _hold(pid, q_ref, q0, t_end, dt=1e-3, load=0.0):
    """Arm = rigid rod (+ tip load) on a pin, gravity: J qdd = tau - g (m l/2 + m_load l) cos q."""
    J = J_ARM + load * L * L
    grav = G * (M * L / 2 + load * L)
    q, qd, s = q0, 0.0, pid.initial_state()
    qs = []
    for _ in range(int(round(t_end / dt))):
        tau, s = pid.step(s, q_ref, q, qd, dt)
        qd += dt * (tau - grav * math.cos(q)) / J   # semi-implicit Euler, tau held over the step
        q += dt * qd
        qs.append(q)
    return q, qd, tau, s, np.array(qs)


@pytest.mark.parametrize("load", [0.0, 400.0])
def test_pid_holds_arm_at_reference(load):
    pid = cat_pid(load_mass=load)
    q_ref = math.radians(-14.5)
    # no integral preset: the integral builds the whole gravity torque (the error decays at ≈ 0.25 1/s
    # without joint friction at the default dead time), so give it 60 s
    q, qd, tau, _, qs = _hold(pid, q_ref, math.radians(-30.0), 60.0, load=load)
    assert abs(q - q_ref) < 1e-4 and abs(qd) < 1e-3
    # steady torque = gravity torque; unloaded: (l/2) cos(14.5 deg) m g = 16.2 kN m (thesis)
    expected = G * (M * L / 2 + load * L) * math.cos(q_ref)
    assert tau == pytest.approx(expected, rel=1e-3)
    if load == 0.0:
        assert expected == pytest.approx(16.2e3, rel=2e-3)
    assert np.all(np.isfinite(qs))


def test_thesis_gains_with_short_dead_time_are_unstable_on_rigid_arm():
    # documents the choice of DEAD_TIME: T = 0.1 s violates Kp T^2 > J (Routh), oscillation grows
    pid = cat_pid(dead_time=0.1, torque_limit=math.inf)
    q_ref = math.radians(-14.5)
    *_, qs = _hold(pid, q_ref, q_ref + 0.01, 8.0)
    err = np.abs(qs - q_ref)
    assert err[-2000:].max() > 10 * err[:2000].max()


def test_anti_windup_conditional_integration():
    lim = 20_000.0
    pid = cat_pid(torque_limit=lim)  # Kp = 16737 < lim
    s = pid.initial_state()
    # arm blocked at 0, reference 1 rad, for 10 s: saturates once Ki*I > lim - Kp
    for _ in range(10_000):
        tau, s = pid.step(s, 1.0, 0.0, 0.0, 1e-3)
    assert tau == lim
    assert pid.Ki * s[0] <= lim - pid.Kp + pid.Ki * 1.0 * 1e-3 + 1e-9  # frozen one step past the limit
    # without anti-windup the integral would be 10 rad s (Ki * I = 83.7 kN m): the output
    # now leaves saturation as soon as the error reverses
    tau, s = pid.step(s, 0.0, 0.0, 0.0, 1e-3)
    assert abs(tau) < lim
    tau2, _ = pid.step(s, -0.2, 0.0, 0.0, 1e-3)
    assert tau2 < tau


def test_integral_clamp():
    pid = arm_pid.ArmPid(Kp=0.0, Kd=0.0, Ki=10.0, torque_limit=100.0)
    s = pid.initial_state()
    for _ in range(100):
        _, s = pid.step(s, 5.0, 0.0, 0.0, 1.0)
    assert abs(pid.Ki * s[0]) <= 100.0 + 1e-12
