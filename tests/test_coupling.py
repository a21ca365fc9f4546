"""The drive-plant coupling of docs/coupling.md: the real drivetrain kernel
(``ssmm_core.components.drivetrain.HydrostaticDrive``) coupled, as the co-simulation master couples it, to an
independent linear model of the wheels (each wheel ``J dw/dt = T - c w - k theta - g w``,
integrated exactly over each communication step with the torques held).

Kinds of checks: the derived stability bound of the sampled loop (analytic, checked against the
kernel), and stability of the coupling the drive runs at every step of 0.1-20 ms (numerical, on
the cases docs/coupling.md analyses). Run as a script, it prints the growth table of the doc.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from model_helpers import cat262c, cat_hydrostatic
from ssmm_core.components import drivetrain

STEPS_MS = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0)
#: wheels as the coupling sees them: (ground stiffness k, N m/rad; ground damping g, N m s/rad)
#: per wheel; the plant's joint friction c is the parameter file's
GROUNDS = {"free wheels": ((0.0, 0.0),) * 4,
           "on the ground (Cat 262C, about 1e5)": ((1e5, 400.0),) * 4,
           "front wheels lifted": ((0.0, 0.0), (1e5, 400.0), (0.0, 0.0), (1e5, 400.0)),
           "stiff ground (3e5)": ((3e5, 400.0),) * 4}
SIMULATED = 3.0  # s of each coupled run


def wheel_map(h, J, c, k, g):
    """(Ad, Bd) of one wheel [theta, w] over h with its torque held (exact)."""
    a = np.array([[0.0, 1.0, 0.0], [-k / J, -(c + g) / J, 1.0 / J], [0.0, 0.0, 0.0]])
    m = expm(a * h)
    return m[:2, :2], m[:2, 2]


def growth(drive, h, ground, J, c, simulated=SIMULATED, w0=(0.1, -0.05, 0.03, 0.08), sampled=False) -> float:
    """max |w| over the last fifth of a coupled run from wheel rates ``w0`` at rest (joystick
    neutral), over max |w0|: below 1 the perturbation dies out, far above 1 it grows. The
    master's Jacobi scheme: the drive steps on the rates at t, the plant holds the torques the
    drive gave at t (computed in the step before) over [t, t + h]. ``sampled``: the drive
    forgets its step before at every step (no load estimate: see :func:`sampled_drive`)."""
    maps = [wheel_map(h, J, c, k, g) for k, g in ground]
    x = np.zeros((4, 2))
    x[:, 1] = w0
    state, torques, held = drive.initial_state(), np.zeros(4), np.zeros(4)
    inputs = np.zeros(7)
    n = int(round(simulated / h))
    tail = []
    for i in range(n):
        inputs[3:] = x[:, 1]
        held[:] = torques  # the drive's outputs at t: what the plant holds over this step
        if sampled:
            state[drive.layout["step_prev"]] = 0.0  # the step before forgotten: no load estimated
        assert drive.advance(state, inputs, h, torques) == 0
        for j, (ad, bd) in enumerate(maps):
            x[j] = ad @ x[j] + bd * held[j]
        if i >= 0.8 * n:
            tail.append(np.abs(x[:, 1]).max())
        if not np.all(np.isfinite(x)) or np.abs(x[:, 1]).max() > 1e6:
            return math.inf
    return max(tail) / max(abs(v) for v in w0)


def sampled_bound(J, c, gain) -> float:
    """The longest step (s) at which a rate feedback ``gain`` (N m s/rad), sampled one step late
    and held, keeps a wheel of inertia J and friction c stable: s_{k+1} = a s_k - gain b s_{k-1}
    with a = exp(-c h / J), b = (1 - a) / c has |roots| < 1 iff gain b < 1 (docs/coupling.md)."""
    return -J / c * math.log(1.0 - c / gain) if c > 0.0 else J / gain


def sampled_drive(**kw):
    """The drive reduced to the sampled law of the master's plain Jacobi exchange (with
    ``growth(..., sampled=True)``): a wheel model that never moves, so no prediction, and one
    internal step a communication step."""
    return cat_hydrostatic(wheel_inertia=1e15, internal_step=1.0, **kw)


J_WHEEL, C_WHEEL = (cat262c().drivetrain_parameters()[k][1] for k in ("wheel_inertia", "wheel_friction"))


def test_sampled_loop_is_unstable_above_the_derived_bound():
    """Analytic bound (the chain's relative mode, gain 2 chain_gain, is the first to go),
    checked on the kernel: the plainly sampled drive is stable at 0.9 of it and not at 1.1."""
    d = sampled_drive(integral_gain=0.0, chain_stiffness=0.0)
    bound = sampled_bound(J_WHEEL, C_WHEEL, 2.0 * d.chain_gain)
    assert bound < sampled_bound(J_WHEEL, C_WHEEL, d.speed_gain)  # the motor's own loop goes later
    assert 1.6e-3 < bound < 1.8e-3  # why the default loop failed at 2 ms (issue #25)
    ground = GROUNDS["free wheels"]
    assert growth(d, 0.9 * bound, ground, J_WHEEL, C_WHEEL, sampled=True) < 1.0
    assert growth(d, 1.1 * bound, ground, J_WHEEL, C_WHEEL, sampled=True) > 10.0


@pytest.mark.parametrize("case", list(GROUNDS))
def test_coupling_stable_at_every_step_in_range(case):
    """Numerical: the default drive's perturbations die out at every step of 0.1-20 ms, free
    wheels (the drive's model exact) and wheels held by the ground (its model wrong)."""
    drive = cat_hydrostatic()
    for h_ms in STEPS_MS:
        assert growth(drive, h_ms * 1e-3, GROUNDS[case], J_WHEEL, C_WHEEL) < 0.5, h_ms


def test_without_the_load_filter_stiff_ground_is_unstable_at_long_steps():
    """Numerical (why load_filter_steps exists): with the raw load estimate the drive that is
    stable at 1 ms on stiff ground is not at 20 ms."""
    drive = cat_hydrostatic(load_filter_steps=0.0)
    ground = GROUNDS["stiff ground (3e5)"]
    assert growth(drive, 1e-3, ground, J_WHEEL, C_WHEEL) < 0.5
    assert growth(drive, 20e-3, ground, J_WHEEL, C_WHEEL) > 1.0


if __name__ == "__main__":  # the table of docs/coupling.md
    print("growth of a wheel-rate perturbation over 3 s (last 0.6 s), per step (ms):")
    print(f"{'':40s}" + "".join(f"{h:>8g}" for h in STEPS_MS))
    for label, drive, sampled in (("default drive", cat_hydrostatic(), False),
                                  ("no load filter", cat_hydrostatic(load_filter_steps=0.0), False),
                                  ("sampled (plain Jacobi)", sampled_drive(), True)):
        for case, ground in GROUNDS.items():
            cells = [growth(drive, h * 1e-3, ground, J_WHEEL, C_WHEEL, sampled=sampled) for h in STEPS_MS]
            print(f"{label + ', ' + case:40.40s}" + "".join(f"{v:8.1e}" if v < 1e3 else f"{'grows':>8s}" for v in cells))


# ---- the arm PID: its sampled loop, as the master runs it ----------------------------------------
ARM_INERTIA, ARM_FRICTION = 3760.0, 500.0  # kg m^2 about the joint (unloaded), N m s/rad: docs/coupling.md


def arm_growth(pid, h, J=ARM_INERTIA, c=ARM_FRICTION, simulated=60.0, x0=(0.01, 0.01)) -> float:
    """max |q| + |qd| (rad, rad/s) over the last fifth of a run of the real ArmPid on a rigid arm
    J qdd = tau - c qd (gravity left out: the integral holds it), exchanged as the master does
    (the torque over [t, t + h] is read before the arm at t is passed on: it sees the arm at
    t - h), over its start value. Without Kp the angle keeps its offset: pass x0 = (0, rate)."""
    ad, bd = wheel_map(h, J, c, 0.0, 0.0)
    x, state, inputs = np.array(x0, dtype=float), pid.initial_state(), np.zeros(3)
    inputs[1], inputs[2] = x
    n, tail = int(round(simulated / h)), []
    for i in range(n):
        tau = pid.output(state, inputs)
        inputs[1], inputs[2] = x
        assert pid.advance(state, inputs, h) == 0
        x = ad @ x + bd * tau
        if i >= 0.8 * n:
            tail.append(abs(x).sum())
        if not np.all(np.isfinite(x)) or abs(x).sum() > 1e6:
            return math.inf
    return max(tail) / abs(np.asarray(x0)).sum()


def test_arm_pid_sampled_loop_bound():
    """Analytic: the rate feedback Kd alone has the sampled bound h_max(Kd) (0.23 s unloaded),
    checked on the ArmPid kernel at 0.9 and 1.1 of it; numerical: the thesis PID (T = 2 s) is
    stable at every step of 0.1-20 ms with a wide margin and not at 0.3 s."""
    from ssmm_core.components.arm_pid import ArmPid

    from model_helpers import cat_pid

    thesis = cat_pid(torque_limit=math.inf)
    rate_only = ArmPid(0.0, thesis.Kd, 0.0, torque_limit=math.inf)
    bound = sampled_bound(ARM_INERTIA, ARM_FRICTION, thesis.Kd)
    assert 0.2 < bound < 0.25
    assert arm_growth(rate_only, 0.9 * bound, x0=(0.0, 0.01)) < 1.0 < arm_growth(rate_only, 1.1 * bound, x0=(0.0, 0.01))
    for h_ms in STEPS_MS:
        assert arm_growth(thesis, h_ms * 1e-3, simulated=10.0) < 0.5, h_ms
    assert arm_growth(thesis, 0.3) > 10.0


def _end_values(name, step, integrator):
    """End x (m) of ``straight`` or heading (rad, yaw unwrapped) of ``turn``: FMU-free run
    (harness.cosim.core_run), 32 points a wheel, the plant at ``integrator`` with its internal
    step the communication step (at most 1 ms for Euler)."""
    from harness.cosim import core_run
    from harness.scenarios import load_scenario

    scenario = load_scenario(name)
    scenario.plant["integrator"] = integrator
    scenario.plant["internal_step"] = step if integrator == "implicit_euler" else min(step, 1e-3)
    out, _ = core_run.run_core(scenario, 32, step=step)
    return float(np.unwrap(out["plant.base.yaw"])[-1] if name == "turn" else out["plant.base.position.x"][-1])


@pytest.mark.parametrize("name", ["turn", "straight"])
def test_ten_ms_coupling_within_one_percent(name):
    """Physics/behaviour: at a 10 ms communication step (implicit_euler at 10 ms, the issue-38
    goal's configuration) the turn's heading and the straight's end x are within 1 % of the
    fine run's (Euler at 1 ms and a 1 ms step, within 0.01 % of the 0.1 ms run:
    docs/benchmarks.md). With one filter for every wheel's load estimate the turn missed by
    1.36 % (the estimate of the rear wheels' share of the scrub trailed as the turn starts:
    docs/coupling.md, "Where the 10 ms error comes from")."""
    fine = _end_values(name, 1e-3, "euler")
    coarse = _end_values(name, 1e-2, "implicit_euler")
    assert abs(coarse - fine) < 0.01 * abs(fine)
