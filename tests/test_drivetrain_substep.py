"""The hydrostatic drive's internal step: its loop's stability limit computed from the kernel
(ssmm_core.components.drivetrain.hydrostatic.loop_step_limit), the internal-step count that keeps
LOOP_STEP_MARGIN of it, and what the longer internal steps of long communication steps change.
Kinds: physics (textbook limits of the motor's and the chain's loop, a mode growing just above
the limit), behaviour (the count at the default step unchanged, the margin kept), and accuracy
against the 0.25 ms internal step at a 10 ms communication step."""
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
