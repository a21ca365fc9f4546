"""The plant outputs' contact reused by the next implicit step (``ssmm_core.kernels.implicit``,
"The contact at the step's start, reused").

Behaviour: a run that reads the outputs after every step (each next step then starts from the
outputs' kinematics and contact forces, evaluating only the momentum rate, which the torques
change) ends in the same
states and outputs, to the bit, as the same run with the record forgotten before each step (the
whole derivative evaluated); a record is not used for another state, after an evaluation at
another state, or on another terrain.
"""
import dataclasses

import numpy as np
import pytest

from harness.cosim import core_run
from harness.scenarios import load_scenario
from ssmm_core import kernels
from ssmm_core.engine.contact import Terrain
from ssmm_core.kernels import implicit

# slow: with empty caches the implicit plant's outputs and steps compile for ~3 min (the fast
# suite's empty-cache run in CI); tests/test_core_loop.py checks the reuse in the fast suite too
pytestmark = pytest.mark.slow

STEP = 0.01


@pytest.fixture(scope="module")
def plants():
    """Two identical implicit plants of ``straight`` (32 points a wheel) at rest on the ground."""
    scenario = dataclasses.replace(load_scenario("straight"), duration=1.0)
    scenario.plant["integrator"], scenario.plant["internal_step"] = "implicit_euler", STEP
    return [core_run.core_components(scenario, 32, STEP) for _ in range(2)]


def _recorded(sim) -> bool:
    """Whether the simulator's contact record is set (white box: its flag)."""
    fb, ib = sim.native_buffers()
    nb, nc = ib[kernels.SIM_HEADER], ib[kernels.SIM_HEADER + 1]
    return fb[kernels.guard_offset(ib) + kernels.guard.GUARD_SIZE + implicit._step_scratch_size(nb, nc)] == 1.0


def _torques(sim, k):
    """Wheel torques that drive the machine off and vary each step (so the step's momentum
    rate differs from the outputs' evaluation at the torques before), the arm held by its first torque."""
    tau = np.zeros(sim.model.n_joints)
    tau[:len(sim.model.wheel_bodies)] = 900.0 * (1.0 + 0.3 * np.sin(0.7 * k))
    return tau


def _start(pair):
    for c in pair:
        c.sim.set_state((0.0, pair[0].sim.y.copy(), pair[0].sim.terrain))


def test_the_next_step_from_the_outputs_contact_is_the_whole_derivatives_step(plants):
    """Behaviour: 60 steps of 10 ms with the outputs read after each; the run that reuses their
    contact (the record set: checked) and the one that forgets it give the same states and
    outputs to the bit, and the machine moved (points in contact, the torques varying)."""
    _start(plants)
    (a, b), x0 = plants, plants[0].sim.y[4]
    for k in range(60):
        a.sim.advance(STEP, _torques(a.sim, k))
        b.sim.advance(STEP, _torques(b.sim, k))
        out_a, out_b = a.outputs.values().copy(), b.outputs.values().copy()
        assert _recorded(a.sim)
        kernels.forget_contact(*b.sim.native_buffers())
        np.testing.assert_array_equal(a.sim.y, b.sim.y)
        np.testing.assert_array_equal(out_a, out_b)
    assert a.sim.y[4] - x0 > 0.01 and np.count_nonzero(a.sim.packed.work.cp_state) > 4


@pytest.mark.parametrize("between", ["another state's derivative", "the state changed", "another terrain"])
def test_a_record_of_another_state_or_terrain_is_not_used(plants, between):
    """Behaviour: the outputs read at y, then (a) ``Simulator.derivative`` at another state on
    the same work, (b) the state changed, or (c) the terrain tilted: the next step is the one of
    a plant that never read the outputs (to the bit), not one from the stale record."""
    _start(plants)
    (a, b) = plants
    for k in range(5):  # rolling, in contact
        for c in plants:
            c.sim.advance(STEP, _torques(c.sim, k))
    a.outputs.values()
    assert _recorded(a.sim)
    if between == "another state's derivative":
        other = a.sim.y.copy()
        other[10] += 0.5
        a.sim.derivative(y=other)
    elif between == "the state changed":
        for c in plants:
            c.sim.y[10] += 0.5
    else:
        tilted = Terrain.flat((0.05, 0.0, 1.0), 0.0, normalise=True)
        for c in plants:
            c.sim.set_terrain(tilted)
    a.sim.advance(STEP, _torques(a.sim, 5))
    b.sim.advance(STEP, _torques(b.sim, 5))
    np.testing.assert_array_equal(a.sim.y, b.sim.y)
    assert not _recorded(a.sim)  # an advance forgets it


def test_explicit_plants_have_no_record(plants):
    """Behaviour: remember_contact on an explicit simulator's buffers changes nothing (they have
    no record: the outputs' path calls it only for implicit ones, the compiled refresh for all)."""
    from ssmm_core.engine.simulator import Simulator
    sim = plants[0].sim
    explicit = Simulator(sim.model, h=1e-3, y0=sim.y, integrator="euler")
    fb, ib = explicit.native_buffers()
    before = fb.copy()
    kernels.remember_contact(fb, ib, explicit.terrain.kernel_terrain, explicit.y, np.zeros_like(explicit.y))
    np.testing.assert_array_equal(fb, before)


def test_a_heightfield_is_not_recorded_and_its_steps_are_unchanged():
    """Behaviour: on a heightfield (its grid is not keyed) the outputs leave no record, and a
    run that reads them after each step equals one that does not, to the bit."""
    from ssmm_core.components.plant import PlantOutputs
    from ssmm_core.engine import heightfield as hf
    from ssmm_core.engine import model as M
    from ssmm_core.engine import stability
    from ssmm_core.engine.simulator import Simulator

    model = M.cat262c(n_contact_points=8)
    grid = Terrain.flat(offset=-50.0).with_heightfield(
        hf.Heightfield.from_plane((0.0, 0.0, 1.0), 0.0, 0.1, (-6.0, 6.0, -4.0, 4.0)))
    start = stability.start(model, grid)
    sims = [Simulator(model, grid, STEP, start.y, "implicit_euler") for _ in range(2)]
    outputs = PlantOutputs(sims[0])
    tau = np.r_[start.wheel_torques + 200.0, start.arm_torques]
    for _ in range(20):
        for sim in sims:
            sim.advance(STEP, tau)
        outputs.values()
        assert not _recorded(sims[0])
        np.testing.assert_array_equal(sims[0].y, sims[1].y)


def test_a_state_of_another_length_is_not_recorded(plants):
    """Behaviour: ``remember_contact`` with a state longer than the simulator's forgets the
    record and writes nothing past it (its copy is an element loop: no slice assignment's
    shape check, so it checks the length itself)."""
    sim = plants[0].sim
    plants[0].outputs.values()
    assert _recorded(sim)
    fb, ib = sim.native_buffers()
    before = fb.copy()
    kernels.remember_contact(fb, ib, sim.terrain.kernel_terrain, np.ones(len(sim.y) + 40), sim.packed.ydot)
    assert not _recorded(sim)
    changed = np.flatnonzero(fb != before)
    flag = kernels.guard_offset(ib) + kernels.guard.GUARD_SIZE + implicit._step_scratch_size(
        ib[kernels.SIM_HEADER], ib[kernels.SIM_HEADER + 1])
    assert changed.tolist() == [flag]
