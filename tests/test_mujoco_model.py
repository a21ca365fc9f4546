"""The MuJoCo model of the machine (ssmm_core.tools.mujoco_model) is the same machine.

MuJoCo is an independent implementation (its own dynamics and its own soft contact), so the
static wheel loads at rest are an independent check of ours: on the left/right-symmetric
machine they follow from the masses and the geometry alone (vertical force and pitch moment
balance), whatever the contact law."""
import numpy as np
import pytest

from ssmm_core.engine import reference
from ssmm_core.engine import model as M
from ssmm_core.tools.mujoco_model import mjcf
from ssmm_core.engine.simulator import Simulator

mujoco = pytest.importorskip("mujoco")


def _locked_arm_machine():
    """The Cat 262C with the arm held by its static torque and a stiff damper (the arm's rest
    is unstable), and more ground damping so that it settles quickly (the loads at rest do
    not depend on damping)."""
    c = M.cat262c().contact
    model = M.cat262c(arm_friction=1e6, contact=M.ContactParams(c.K, 20 * c.D, c.mu, c.Kt, c.Dt))
    _, hold = reference.inverse_dynamics(model, model.x0, model.q0, np.zeros(5), np.zeros(6), np.zeros(5))
    return model, np.r_[np.zeros(4), hold[4]]


def _mujoco(model):
    m = mujoco.MjModel.from_xml_string(mjcf(model=model))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    return m, d


def test_mjcf_loads_with_our_masses_and_wheel_radius():
    """Change-detector of the translation: total mass, per-body masses and wheel radius."""
    model = M.cat262c()
    m, _ = _mujoco(model)
    assert m.nbody == model.n_bodies + 1  # + MuJoCo's world body
    assert m.body_mass.sum() == pytest.approx(model.total_mass, rel=1e-12)
    for i, name in enumerate(model.body_names):
        assert m.body(name).mass[0] == pytest.approx(model.inertia[i][3, 3], rel=1e-12)
    for i in model.wheel_bodies:
        assert m.geom(model.body_names[i]).size[0] == pytest.approx(model.wheel_radius)
    assert m.nu == model.n_joints


def test_static_wheel_loads_equal_mujocos():
    """Independent implementation: per-wheel normal force at rest within 4 % of MuJoCo's
    (ours: a 33-point polygon per wheel, MuJoCo: a cylinder, so the contact patches differ a
    little) and both carry the whole weight."""
    model, tau = _locked_arm_machine()
    m, d = _mujoco(model)
    d.ctrl[:] = tau
    for _ in range(3000):
        mujoco.mj_step(m, d)
    theirs = np.zeros(4)
    force = np.zeros(6)
    for k in range(d.ncon):
        contact = d.contact[k]
        mujoco.mj_contactForce(m, d, k, force)
        bodies = {m.geom_bodyid[contact.geom1], m.geom_bodyid[contact.geom2]}
        for w, i in enumerate(model.wheel_bodies):
            if m.body(model.body_names[i]).id in bodies:
                theirs[w] += force[0]
    sim = Simulator(model, integrator="euler")
    ours = np.zeros(4)
    for step in range(600):
        sim.advance(0.01, tau)
        if step >= 500:
            cs = sim.contacts()
            ours += [cs.set_normal_force(f"wheel[{k}]") for k in range(1, 5)]
    ours /= 100
    weight = -model.total_mass * model.gravity[2]
    assert theirs.sum() == pytest.approx(weight, rel=1e-3)
    assert ours.sum() == pytest.approx(weight, rel=1e-3)
    np.testing.assert_allclose(ours, theirs, rtol=0.04)
    assert theirs[1] > 1.5 * theirs[0]  # the rear wheels carry the arm's counterweight
