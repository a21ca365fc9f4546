"""The hydrostatic drive's internal step: its loop's stability limit computed from the kernel
(ssmm_core.components.drivetrain.hydrostatic.loop_step_limit), the internal-step count that keeps
LOOP_STEP_MARGIN of it, and what the longer internal steps of long communication steps change.
Kinds: physics (textbook limits of the motor's and the chain's loop, a mode growing just above
the limit), behaviour (the count at the default step unchanged, the margin kept), accuracy
against the 0.25 ms internal step at a 10 ms communication step, and the acceleration
feedforward's independence of the communication step (issue 35: the wheel model carries the
machine's reaction to it) with the stop's robustness to a round-off of the joystick."""

import math

import numpy as np
import pytest

from model_helpers import cat_hydrostatic
from ssmm_core.components.drivetrain import hydrostatic

#: the loop alone: no integral, no chains (each variant switches one part back on)
NO_LOOP = dict(integral_gain=0.0, chain_gain=0.0, chain_stiffness=0.0)


def test_motor_alone_has_the_textbook_limit():
    """Physics: a motor's proportional speed loop on a wheel of inertia J with exact response
    over the internal step h (w' = a w - K b w, a = exp(-c h / J), b = (1 - a) / c) is stable
    while K b < 1 + a: h < 2 J / K without friction, h < J / c ln((K + c) / (K - c)) with it."""
    d = cat_hydrostatic(wheel_friction=0.0, **NO_LOOP)
    assert d.loop_step_limit == pytest.approx(2.0 * d.wheel_inertia / d.speed_gain, rel=1e-5)
    d = cat_hydrostatic(**NO_LOOP)
    J, K, c = d.wheel_inertia, d.speed_gain, d.wheel_friction
    assert d.loop_step_limit == pytest.approx(J / c * math.log((K + c) / (K - c)), rel=1e-5)


def test_chain_alone_has_the_textbook_limit():
    """Physics: the chain's damper couples a side's wheels' relative rate s with gain 2 c_g
    (each wheel gets c_g s): s' = (1 - 2 c_g h / J) s, stable while h < J / c_g (no friction)."""
    d = cat_hydrostatic(wheel_friction=0.0, speed_gain=0.0, integral_gain=0.0, chain_stiffness=0.0)
    assert d.loop_step_limit == pytest.approx(d.wheel_inertia / d.chain_gain, rel=1e-5)


def test_no_gains_no_limit():
    d = cat_hydrostatic(speed_gain=0.0, turn_gain=0.0, **NO_LOOP)
    assert d.loop_step_limit == math.inf


def test_held_wheels_have_no_limit():
    """Behaviour: wheels of huge inertia (tests/test_fidelity.py's held wheels) leave the chain
    springs' modes neutral, eigenvalues 1 to round-off: no step up to 1000 s is unstable."""
    assert cat_hydrostatic(wheel_inertia=1e15, speed_gain=100.0, integral_gain=1000.0).loop_step_limit == math.inf


def _grows(d, h, n=400):
    """Whether a perturbation of the Cat 262C's loop (every integral, spring and model rate)
    grows over ``n`` internal steps of ``h``: the kernel's own step, iterated."""
    p, size = d._params, hydrostatic.hd_state_layout(d.n_wheels)["size"]
    x, w = np.zeros(size), np.full(d.n_wheels, 1e-3) * [1.0, -0.5, 0.3, 0.8]
    x[2:2 + d.n_wheels] = 1e-3
    decay, gain = hydrostatic._wheel_response(p, h)
    start = np.abs(w).max()
    for _ in range(n):
        hydrostatic._loop_substep(p, x, w, 0.0, 0.0, 0.0, decay, gain, h, *(np.zeros(d.n_wheels) for _ in range(4)))
    return np.abs(w).max() > start


def test_the_cat_loop_grows_just_above_its_limit():
    """Physics of the computed limit on the full loop (PI motors and chains with their springs):
    a perturbation decays at 0.97 of it and grows at 1.03; the Cat 262C's lies between the chain
    damper's limit with friction and its 0.25 ms calibrated internal step."""
    d = cat_hydrostatic()
    limit = d.loop_step_limit
    assert 4 * d.internal_step < limit < d.wheel_inertia / d.chain_gain
    assert not _grows(d, 0.97 * limit) and _grows(d, 1.03 * limit)


@pytest.mark.parametrize("dt", [1e-4, 2.5e-4, 5e-4, 7.5e-4, 1e-3])
def test_count_unchanged_up_to_the_default_step(dt):
    """Behaviour: up to STEP_SUBSTEPS internal steps (1 ms, the default communication step) the
    loop runs in ceil(dt / internal_step) steps, as before the limit: identical results there."""
    d = cat_hydrostatic()
    cap = d._params[-1]
    assert hydrostatic.internal_steps(dt, d.internal_step, cap) == max(1, math.ceil(dt / d.internal_step - 1e-9))


@pytest.mark.parametrize("dt", [2e-3, 5e-3, 1e-2, 2e-2, 0.1])
def test_long_steps_keep_the_margin(dt):
    """Behaviour: a long step's internal steps are the fewest, at least STEP_SUBSTEPS, that keep
    LOOP_STEP_MARGIN of the stability limit (one fewer would not)."""
    d = cat_hydrostatic()
    bound = hydrostatic.LOOP_STEP_MARGIN * d.loop_step_limit
    n = hydrostatic.internal_steps(dt, d.internal_step, d._params[-1])
    assert n >= hydrostatic.STEP_SUBSTEPS and dt / n <= bound * (1 + 1e-9)
    assert n == hydrostatic.STEP_SUBSTEPS or dt / (n - 1) > bound


def _end(name, monkeypatch, internal_step=None):
    from harness.cosim import core_run
    from harness.scenarios import load_scenario

    if internal_step is not None:  # a bound of internal_step: the drive's loop at internal_step throughout
        limit = cat_hydrostatic().loop_step_limit
        monkeypatch.setattr(hydrostatic, "LOOP_STEP_MARGIN", internal_step / limit)
    scenario = load_scenario(name)
    scenario.step = scenario.record_interval = 0.01
    out, _ = core_run.run_core(scenario, 32)
    monkeypatch.undo()
    peak = max(out[k].max() for k in out if k.startswith("plant.wheel[") and k.endswith("normal_force"))
    return out["plant.base.position.x"][-1], np.unwrap(out["plant.base.yaw"])[-1], peak


def test_long_internal_steps_change_a_10_ms_run_far_less_than_the_step_does(monkeypatch):
    """Accuracy (FMU-free straight and turn at a 10 ms communication step, 8 internal steps of
    1.25 ms against 40 of 0.25 ms): end distance and heading within 0.1 %, the peak wheel load
    within 0.5 % -- the 10 ms step itself moves them by 0.6-0.9 % and 3 % from the 0.1 ms run
    (docs/benchmarks.md)."""
    straight, straight_fine = _end("straight", monkeypatch), _end("straight", monkeypatch, 2.5e-4)
    turn, turn_fine = _end("turn", monkeypatch), _end("turn", monkeypatch, 2.5e-4)
    assert straight[0] == pytest.approx(straight_fine[0], rel=1e-3)
    assert turn[1] == pytest.approx(turn_fine[1], rel=1e-3)
    for run, fine in ((straight, straight_fine), (turn, turn_fine)):
        assert run[2] == pytest.approx(fine[2], rel=5e-3)
    assert straight[0] != straight_fine[0]  # the internal steps did change


def _straight(step, linear=None):
    """FMU-free ``straight`` at the communication ``step`` (its joystick's linear channel
    replaced by ``linear``, (times, values)): the run's outputs."""
    from harness.cosim import core_run
    from harness.scenarios import load_scenario

    scenario = load_scenario("straight")
    scenario.step = scenario.record_interval = step
    if linear is not None:
        scenario.joystick["linear"] = linear
    return core_run.run_core(scenario, 32)[0]


def test_a_10_ms_step_ends_straight_where_a_1_ms_step_does():
    """Behaviour (issue 35): the speed loop's acceleration feedforward passes the drive's wheel
    model as the machine's known load, not through the load filter whose time constant grows
    with the step (0.1 s at 10 ms), so the 10 ms run ends within 0.2 % of the 1 ms run (1 ms and
    0.5 ms: 0.005 % apart; before, +0.77 % with 8 internal steps, -0.86 % with 40), and overshoots
    the steady speed by at most 2 % (about 6 % before)."""
    fine, coarse = _straight(1e-3), _straight(1e-2)
    assert coarse["plant.base.position.x"][-1] == pytest.approx(fine["plant.base.position.x"][-1], rel=2e-3)
    t, v = coarse["time"], coarse["plant.base.velocity_world.x"]
    assert v.max() < 1.02 * v[(t > 4.5) & (t < 6.0)].mean()


def test_a_stop_does_not_turn_on_a_round_off_of_the_joystick():
    """Behaviour (the cause of Ecos's 18 % at a 10 ms step, tests/test_ssp.py): Ecos's
    accumulated time leaves the joystick at 4.5e-13 instead of 0 where the stop's ramp ends
    (6.3 s); a run whose linear command keeps such a remnant past the ramp's end gives the same
    run to round-off (the feedforward in the stop swung the model wheel across the stopping
    logic's band, and the remnant's extra "stop" held the integral 0.2 s: 0.18 of the torque;
    with that drive this run ends 6 cm apart)."""
    from harness.scenarios import load_scenario

    t, v = load_scenario("straight").joystick["linear"]
    end = int(np.argmax((t > 6.0) & (v == 0.0)))  # the stop ramp's end, at neutral
    times, values = np.insert(t, end + 1, t[end] + 0.02), np.insert(v, end + 1, 0.0)
    values[end] = 4.5e-13  # then 0 two steps later
    remnant = (times, values)
    a, b = _straight(1e-2), _straight(1e-2, remnant)
    for key in ("plant.base.position.x", "plant.base.velocity_world.x", "plant.wheel[1].normal_force"):
        worst = float(np.abs(a[key] - b[key]).max() / np.abs(a[key]).max())
        assert worst <= 1e-9, f"{key}: {worst:.3g} of its magnitude"


@pytest.mark.parametrize("changes", [{}, NO_LOOP, {"wheel_friction": 0.0}])
def test_the_interpreted_substep_map_is_the_compiled_kernels(changes, monkeypatch):
    """Behaviour: the loop's map (and so its stability limit), computed on the kernel run by the
    interpreter (``hydrostatic._LOOP_SUBSTEP``, nothing compiled for a drive's construction),
    is the compiled kernel's bit for bit (the same operations; no ``fastmath``): a check that
    could fail if numba compiled an operation otherwise than the interpreter runs it."""
    d = cat_hydrostatic(**changes)
    p = np.asarray(d._params)
    interpreted = [hydrostatic._substep_map(p, h) for h in (1e-4, 2.5e-4, 1e-3, 1e-2)]
    monkeypatch.setattr(hydrostatic, "_LOOP_SUBSTEP", hydrostatic._loop_substep)
    compiled = [hydrostatic._substep_map(p, h) for h in (1e-4, 2.5e-4, 1e-3, 1e-2)]
    assert all(np.array_equal(a, b) for a, b in zip(interpreted, compiled))
    assert np.count_nonzero(interpreted[0] - np.eye(len(interpreted[0]))) > 0  # a map, not the identity
