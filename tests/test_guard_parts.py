"""The divergence guard's check whole (``kernels.guard.check``) and in the parts the advance
entries inline one by one (``guard.ready``, the kinematics at the end state, ``guard.verdict``;
docs/benchmarks.md, "The first run's compile"): the same verdicts, and the physics of one."""
import numpy as np
import pytest

from ssmm_core import kernels
from ssmm_core.engine import simulator
from ssmm_core.parsers import machine as machines

G = kernels.guard


def test_whole_check_gives_the_entrys_verdict_on_energy_from_nowhere():
    """Behaviour and physics: a base given 50 m/s from nothing (no work put in) breaks the energy
    bound by the kinetic energy of the whole machine at 50 m/s, 1/2 M v^2 (the wheels' spin
    unchanged, so every body moves with the base); the whole check says so, with that excess,
    and so does the advance entry on the same state; a step that changes nothing passes."""
    model = machines.load("cat262c").build(32, 0.0)
    sim = simulator.Simulator(model, h=1e-3)
    sim.advance(1e-3, np.zeros(model.n_joints))  # the guard's references: this state
    y0 = sim.y.copy()
    gb = sim._guard[:G.GUARD_SIZE].copy()
    tau = np.zeros(model.n_joints)
    terrain = sim.terrain.planes
    assert G.check(sim._tree, terrain, y0, y0.copy(), tau, sim._work, gb.copy()) == G.GUARD_OK
    y1 = y0.copy()
    y1[10] = 50.0
    whole = gb.copy()
    assert G.check(sim._tree, terrain, y0, y1, tau, sim._work, whole) == G.GUARD_ENERGY
    mass = sum(body[3, 3] for body in sim._tree.inertia)
    assert whole[G.G_VALUE] == pytest.approx(0.5 * mass * 50.0 ** 2, rel=0.02)
    sim.y[:] = y1  # in place, as a faulty integrator would (set_state would reset the guard)
    with pytest.raises(simulator.DivergenceError, match="energy"):
        sim.advance(1e-3, tau)
    assert sim._guard[G.G_CODE] == G.GUARD_ENERGY
