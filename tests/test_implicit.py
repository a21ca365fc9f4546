"""The linearly implicit Euler integrator (ssmm_core.kernels.implicit, integrator "implicit_euler"):
its discrete response on a linear contact, its step limit from the machine, the tangent-space
quaternion, the guard, and its convergence on the thesis scenarios."""
import re
import warnings

import numpy as np
import pytest

from ssmm_core.engine import model as M
from ssmm_core.engine import simulator as S
from ssmm_core.engine.spatial import mcI

IMPLICIT = "implicit_euler"


def _sliding_block(mass=200.0, K=2.0e5, D=500.0, Kt=2.0e8, Dt=2.0e5, half=(0.5, 0.3)):
    """A free box on 4 contact points at the height of its centre of mass (so the tangential
    forces make no moment), on the linear Kelvin-Voigt law, friction high enough to stick."""
    a, b = half
    corners = np.array([[sx * a, sy * b, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
    contact = M.ContactParams(K=K, D=D, Kt=Kt, Dt=Dt, mu=50.0, law="kelvin_voigt")
    sinkage = mass * 9.81 / (4 * K)  # each point carries a quarter of the weight at rest
    return M.Model(
        name="block", body_names=("block",), parent=np.array([-1]), joint_type=("floating",),
        Xtree=np.eye(6)[None], inertia=mcI(mass, np.zeros(3), mass * np.diag([1.0, 1.0, 1.0]))[None],
        gravity=np.array([0.0, 0.0, -9.81]), joint_friction=np.zeros(0),
        contact_body=np.zeros(4, np.int64), contact_points=corners, contact_sets={"base": np.arange(4)},
        contact=contact, x0=np.r_[1.0, 0, 0, 0, 0, 0, -sinkage, np.zeros(6)], q0=np.zeros(0))


def test_sticking_block_is_backward_euler_on_its_tangential_spring_damper():
    """Physics: a block sticking on 4 points of the linear law, pushed off at v0: its horizontal
    motion is m v' = -4 (Kt u + Dt v), u' = v (u the points' deformation). The implicit step
    treats that spring-damper implicitly, so the simulated (u, v) after n steps is backward
    Euler's known discrete response (I - h A)^-n (u0, v0), to round-off -- at a step 4 times
    beyond explicit Euler's stability limit on that mode, and the vertical stays at rest."""
    model, h, n, v0 = _sliding_block(), 2e-3, 200, 0.1
    mass, c = model.inertia[0][3, 3], model.contact
    A = np.array([[0.0, 1.0], [-4 * c.Kt / mass, -4 * c.Dt / mass]])
    assert h > 4 * S._mode_limit("euler", A)  # explicit (semi-implicit) Euler would blow up here
    y0 = S.initial_state(model)
    y0[10] = v0
    sim = S.Simulator(model, h=h, y0=y0, integrator=IMPLICIT)
    step = np.linalg.inv(np.eye(2) - h * A)
    x = np.array([0.0, v0])
    lay = S.StateLayout(model)
    for k in range(n):
        sim.advance(h, [])
        x = step @ x
        u = sim.y[lay.deformation].reshape(4, 3)
        np.testing.assert_allclose(u[:, 0], x[0], rtol=1e-9, atol=1e-15)
        assert sim.y[10] == pytest.approx(x[1], rel=1e-9, abs=1e-14)
    assert abs(sim.y[12]) < 1e-9 and abs(sim.y[6] - y0[6]) < 1e-12  # the vertical stays at rest


def test_vertical_bounce_is_symplectic_euler_with_implicit_damping():
    """Physics: the block dropped by 1 mm onto the linear law: m z'' = -4 K (z - z0) - 4 D z'
    about its rest height z0. The step takes the damping implicitly and the stiffness
    explicitly, the height with the new velocity (its stability limit on the bounce, 0.1 s on
    the Cat 262C, comes from this map): the simulated (z, z') follow that recurrence."""
    model, h = _sliding_block(), 2e-3
    mass, c = model.inertia[0][3, 3], model.contact
    y0 = S.initial_state(model)
    z0 = y0[6]
    y0[6] += 1e-3
    sim = S.Simulator(model, h=h, y0=y0, integrator=IMPLICIT)
    z, v = 1e-3, 0.0
    for _ in range(150):
        sim.advance(h, [])
        v = (v - h * 4 * c.K / mass * z) / (1.0 + h * 4 * c.D / mass)
        z += h * v
        assert sim.y[6] - z0 == pytest.approx(z, rel=1e-7, abs=1e-12)
        assert sim.y[12] == pytest.approx(v, rel=1e-7, abs=1e-10)


def test_implicit_limit_is_set_by_the_bounce_not_the_relaxation():
    """Physics: the step map of the implicit step never grows on the ground's relaxation
    u' = -(Kt/Dt) u (backward Euler), and on an undamped oscillator it is bounded up to
    h w = 2 (explicit stiffness, as symplectic Euler); so the Cat 262C's limit is its bounce's,
    over 10 times Euler's (which the relaxation sets)."""
    assert S._mode_limit(IMPLICIT, np.array([[-400.0]])) == np.inf
    w = 50.0
    assert S._mode_limit(IMPLICIT, np.array([[0.0, 1.0], [-w * w, 0.0]])) == pytest.approx(2.0 / w, rel=1e-6)
    cat = M.cat262c()
    limit, mode = S.step_limit(cat, IMPLICIT)
    assert "bounce" in mode and limit > 10 * S.step_limit(cat, "euler")[0]


def test_a_step_beyond_the_implicit_limit_is_refused_with_the_limit():
    """Behaviour: 10 ms, refused for Euler, is accepted; just above the implicit integrator's
    computed limit the Simulator is refused with a one-line message naming it and the limit."""
    cat = M.cat262c()
    with pytest.raises(ValueError):
        S.Simulator(cat, h=0.01, integrator="euler")
    S.Simulator(cat, h=0.01, integrator=IMPLICIT)
    limit, _ = S.step_limit(cat, IMPLICIT)
    with pytest.raises(ValueError) as info:
        S.Simulator(cat, h=1.05 * limit, integrator=IMPLICIT)
    message = str(info.value)
    assert "\n" not in message and IMPLICIT in message
    assert float(re.search(r"use h <= ([0-9.e-]+) s", message).group(1)) == pytest.approx(limit, rel=1e-2)


def test_quaternion_turns_on_the_tangent_space():
    """Physics: a free body spinning about a principal axis keeps its rate; the step rotates the
    quaternion by the exponential map, so after n steps the yaw is exactly w t and the norm 1."""
    from tests.model_helpers import block_model, free_model

    model = free_model(block_model())
    w, h, n = 3.0, 0.01, 100
    y0 = S.initial_state(model)
    y0[9] = w
    sim = S.Simulator(model, h=h, y0=y0, integrator=IMPLICIT)
    sim.advance(n * h, [])
    p = sim.y[0:4]
    assert np.linalg.norm(p) == pytest.approx(1.0, abs=1e-14)
    assert 2 * np.arctan2(p[3], p[0]) == pytest.approx(w * n * h, abs=1e-12)


def test_non_finite_state_is_a_simulation_error_and_the_state_is_kept():
    """Behaviour: the guard as for the explicit integrators: a state that overflows raises
    SimulationError (one line) and leaves the state as it was; a NaN torque is a ValueError."""
    cat = M.cat262c()
    sim = S.Simulator(cat, h=0.01, integrator=IMPLICIT)
    sim.y[10] = 1e307
    before = sim.y.copy()
    with pytest.raises(S.SimulationError) as info:
        sim.advance(0.01, np.zeros(cat.n_joints))
    assert "\n" not in str(info.value)
    np.testing.assert_array_equal(sim.y, before)
    with pytest.raises(ValueError):
        sim.advance(0.01, [np.nan] * cat.n_joints)


def test_contact_event_step_and_the_warning():
    """Behaviour: the bumping is resolved while two steps fit in a rim point's passage,
    h <= pi R / (N v): 44 ms for the Cat 262C's 32 points at 1 m/s; the plant warns (one line)
    when its internal step is beyond that at the drive's top speed."""
    from ssmm_core.components import plant
    from ssmm_core.parsers import machine

    cat = M.cat262c()
    assert S.contact_event_step(cat, 1.0) == pytest.approx(np.pi * 0.45 / 32)
    assert S.contact_event_step(cat, None) == np.inf
    m = machine.load("cat262c")
    with pytest.warns(UserWarning, match="does not resolve the contact bumping"):
        plant.build_plant(plant.PlantParameters(n_contact_points=128, step=0.01, integrator=IMPLICIT), m)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plant.build_plant(plant.PlantParameters(step=0.01, integrator=IMPLICIT), m)


@pytest.mark.parametrize("name, signal, steps", [("straight", "plant.base.position.x", (0.0025, 0.00125)),
                                                 ("turn", "plant.base.yaw", (0.01, 0.005))])
def test_converges_on_the_thesis_scenarios(name, signal, steps):
    """Physics: FMU-free runs (harness.cosim.core_run) at a 10 ms communication step against
    semi-implicit Euler at 0.1 ms on the same step: the end distance / heading's error falls
    at least as the step (first order) between the two internal ``steps`` and stays within
    0.1 % of the value at 10 ms. Straight from 2.5 ms: its errors at 10, 5, 2.5, 1.25 ms fall
    1.57, 1.79, 1.92 times (the drive's stop; with one filter for all of a side's wheel loads,
    before issue 38's split, 1.7, 1.94, 1.91: from 10 ms it is not yet first order)."""
    from harness.cosim import core_run
    from harness.scenarios import load_scenario

    def end(integrator, h):
        scenario = load_scenario(name)
        scenario.plant["integrator"], scenario.plant["internal_step"] = integrator, h
        out, _ = core_run.run_core(scenario, 32, step=0.01)
        return float(np.unwrap(out[signal])[-1])

    ref = end("euler", 1e-4)
    errors = [abs(end(IMPLICIT, h) - ref) for h in steps]
    assert errors[0] > 1.9 * errors[1]
    assert max(errors + [abs(end(IMPLICIT, 0.01) - ref)]) < 1e-3 * abs(ref)
