"""The compiled arm PID (``_update``, ``_torque``) and its in-place entry points ``advance`` and
``output``: bit-identical to the pure-Python implementation it replaced, and the statuses.

``ref_torque`` and ``ref_step`` below are that Python code (ssmm_core.components.arm_pid before it was
compiled, validation left out), kept as the reference: the comparisons guard against change only
(the control law itself is tested in test_arm_pid.py). Bit-identical means the same bytes.
``python tests/test_arm_pid_kernel.py`` prints µs per call of the reference and the new entry points.
"""
import dataclasses
import math

import numpy as np
import pytest

from ssmm_core import kernels


# ---- the reference: the Python implementation before the kernels ------------------------------
from model_helpers import cat_pid
from ssmm_core.components import arm_pid


def ref_unclipped(pid, integral, q_ref, q, qd):
    e = q_ref - q
    return e, pid.Kp * e - (pid.Kd + pid.c) * qd + pid.Ki * integral


def ref_torque(pid, state, q_ref, q, qd):
    _, u = ref_unclipped(pid, float(state[0]), q_ref, q, qd)
    return min(max(u, -pid.torque_limit), pid.torque_limit)


def ref_step(pid, state, q_ref, q, qd, dt):
    integral = float(state[0])
    e, u = ref_unclipped(pid, integral, q_ref, q, qd)
    lim = pid.torque_limit
    tau = min(max(u, -lim), lim)
    winding = (u > lim and e > 0.0) or (u < -lim and e < 0.0)
    if not winding and pid.Ki > 0.0:
        integral += e * dt
        i_max = lim / pid.Ki
        integral = min(max(integral, -i_max), i_max)
    return tau, np.array([integral])


PIDS = [cat_pid(), cat_pid(load_mass=400.0, torque_limit=20_000.0),
        arm_pid.ArmPid(Kp=1000.0, Kd=50.0, Ki=0.0, c=3.0, torque_limit=math.inf),
        arm_pid.ArmPid(Kp=0.0, Kd=0.0, Ki=10.0, torque_limit=100.0)]


def _same(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("k", range(len(PIDS)))
def test_step_torque_advance_output_bit_identical_to_reference(k):
    """Random references and arm motions, with long stretches of saturation (anti-windup and the
    integral clamp act): every entry point agrees with the reference to the bit at every step."""
    pid, rng = PIDS[k], np.random.default_rng(30 + k)
    ref, new, adv = pid.initial_state(), pid.initial_state(), pid.initial_state()
    frozen = clamped = 0
    for i in range(4000):
        if i % 200 == 0:
            q_ref, scale, step = rng.uniform(-2, 2), float(rng.choice([0.01, 0.3, 3.0])), \
                float(rng.choice([0.0, 1e-3, 1e-3, 1e-2, 1.0]))
        q, qd = q_ref + rng.normal(0.0, scale), rng.normal(0.0, scale)
        inputs = np.array([q_ref, q, qd])
        tau_ref, ref_next = ref_step(pid, ref, q_ref, q, qd, step)
        assert _same(pid.torque(new, q_ref, q, qd), ref_torque(pid, ref, q_ref, q, qd))
        assert _same(pid.output(adv, inputs), tau_ref)
        tau, new = pid.step(new, q_ref, q, qd, step)
        assert pid.advance(adv, inputs, step) == 0
        assert _same(tau, tau_ref) and _same(new, ref_next) and _same(adv, ref_next), i
        frozen += step > 0 and pid.Ki > 0 and ref_next[0] == ref[0]
        clamped += pid.Ki > 0 and abs(pid.Ki * ref_next[0]) == pid.torque_limit
        ref = ref_next
    assert pid.Ki == 0.0 or frozen > 0 or clamped > 0  # the anti-windup branches were taken


def test_advance_and_output_refuse_non_finite_inputs():
    pid = PIDS[0]
    state0, good = pid.initial_state(1000.0), np.array([0.2, 0.1, -0.05])
    for k in range(3):
        for bad in (math.nan, math.inf, -math.inf):
            inputs, state = good.copy(), state0.copy()
            inputs[k] = bad
            if k < 2:
                inputs[k + 1] = math.nan  # the first non-finite one is named
            assert pid.advance(state, inputs, 1e-3) == k + 1 and _same(state, state0)
            assert math.isnan(pid.output(state, inputs))
            assert arm_pid.status_message(k + 1) == f"input {arm_pid.INPUT_NAMES[k]} is not finite"
    for step in (-1e-3, math.nan, math.inf):
        state = state0.copy()
        assert pid.advance(state, good, step) == arm_pid.BAD_DT and _same(state, state0)
    assert pid.advance(np.array([math.inf]), good, 1e-3) == arm_pid.BAD_STATE
    assert math.isnan(pid.output(np.array([math.nan]), good))
    assert pid.advance(np.zeros(2), good, 1e-3) == arm_pid.BAD_SHAPE
    assert pid.advance(state0.copy(), good[:2], 1e-3) == arm_pid.BAD_SHAPE
    assert math.isnan(pid.output(state0, good[:2]))
    assert arm_pid.INPUT_NAMES == ("q_ref", "q", "qd")


def test_step_and_torque_still_name_the_first_bad_argument():
    """step and torque check their arguments before the kernel, in the old order (state first;
    one sum checks the scalars, the named checks run when it is not finite)."""
    pid, s = PIDS[0], np.array([0.1])
    for args, name in (((math.nan, math.nan, 0.0, 1e-3), "q_ref"), ((0.0, "x", math.nan, 1e-3), "q must"),
                       ((0.0, 0.0, math.inf, -1.0), "qd"), ((0.0, 0.0, 0.0, math.nan), "dt")):
        with pytest.raises(ValueError, match=name):
            pid.step(s, *args)
        if name != "dt":
            with pytest.raises(ValueError, match=name):
                pid.torque(s, *args[:3])
    for state in (np.array([math.nan]), [math.inf], np.zeros(2), np.zeros((1, 1)), 0.0):
        with pytest.raises(ValueError, match="state"):
            pid.step(state, math.nan, 0.0, 0.0, 1e-3)
    assert _same(pid.step([0.1], 0.2, 0.1, 0.0, 1e-3)[1], pid.step(s, 0.2, 0.1, 0.0, 1e-3)[1])
    # finite arguments whose sum overflows are accepted, as before (the torque saturates)
    assert _same(pid.step(s, 1e308, -1e308, 0.0, 1e-3)[0], ref_step(pid, s, 1e308, -1e308, 0.0, 1e-3)[0])

def test_dataclass_equality_repr_and_frozen_parameters():
    a, b = arm_pid.ArmPid(1.0, 2.0, 3.0, torque_limit=50000.0), arm_pid.ArmPid(1.0, 2.0, 3.0, torque_limit=50000.0)
    assert a == b and hash(a) == hash(b) and a != arm_pid.ArmPid(1.0, 2.0, 4.0, torque_limit=50000.0)
    assert repr(a) == "ArmPid(Kp=1.0, Kd=2.0, Ki=3.0, c=0.0, torque_limit=50000.0)"
    c = dataclasses.replace(a, Ki=5.0)  # the parameter array follows the fields
    assert c._params.tolist() == [1.0, 2.0, 5.0, 0.0, 50000.0]
    with pytest.raises(ValueError):
        a._params[0] = 9.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.Kp = 9.0
    assert arm_pid.JIT == kernels.JIT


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

    pid = PIDS[0]
    s, inputs = pid.initial_state(1000.0), np.array([0.2, 0.1, -0.05])

    def old_step():
        for _ in range(n):
            ref_step(pid, s, 0.2, 0.1, -0.05, 1e-3)

    def old_torque():
        for _ in range(n):
            ref_torque(pid, s, 0.2, 0.1, -0.05)

    def step():
        for _ in range(n):
            pid.step(s, 0.2, 0.1, -0.05, 1e-3)

    def torque():
        for _ in range(n):
            pid.torque(s, 0.2, 0.1, -0.05)

    def advance():
        x = s.copy()
        for _ in range(n):
            pid.advance(x, inputs, 1e-3)

    def output():
        for _ in range(n):
            pid.output(s, inputs)

    f = {name: best(fn) for name, fn in (("reference step", old_step), ("reference torque", old_torque),
                                          ("step", step), ("torque", torque), ("advance", advance),
                                          ("output", output))}
    print("arm PID      µs/call  " + "   ".join(f"{k} {v:5.2f}" for k, v in f.items()))


if __name__ == "__main__":
    _bench()
