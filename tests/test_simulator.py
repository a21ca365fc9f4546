"""Integration of the Cat 262C on the ground: static rest, skid-steer kinematics, convergence,
bad input and blow-up handling."""
import numpy as np
import pytest

from ssmm_core.engine import model as M
from ssmm_core.engine import simulator
from ssmm_core.engine.contact import Terrain
from ssmm_core.engine.spatial import rq

G = 9.81


def arm_pd(sim, q_ref, kp=5e4, kd=1.5e4):
    """Joint torques: wheels free, the arm held near q_ref by a PD (tests only)."""
    tau = np.zeros(sim.model.n_joints)
    for b in sim.model.arm_bodies:
        j = b - 1
        tau[j] = kp * (q_ref[j] - sim.q[j]) - kd * sim.qd[j]
    return tau


def settle(model, seconds, wheel_torque=(0.0, 0.0, 0.0, 0.0), dt=0.01):
    sim = simulator.Simulator(model)
    for _ in range(int(round(seconds / dt))):
        tau = arm_pd(sim, model.q0)
        tau[:4] = wheel_torque
        sim.advance(dt, tau)
    return sim


@pytest.mark.parametrize("ncp", [32, 128])
def test_static_rest_normal_force_equals_weight(ncp):
    model = M.cat262c(n_contact_points=ncp)
    sim = settle(model, 12.0)
    cs = sim.contacts()
    weight = model.total_mass * G
    assert cs.total_normal_force == pytest.approx(weight, rel=1e-3)
    wheels = [cs.set_normal_force(f"wheel[{k}]") for k in range(1, 5)]
    assert sum(wheels) == pytest.approx(cs.total_normal_force)  # the machine stands on its wheels
    # rear wheels (arm counterweight at the back) carry more than the front ones (§4.2: about twice)
    assert wheels[1] > 1.5 * wheels[0] and wheels[3] > 1.5 * wheels[2]
    # penetration consistent with the force law: N = K (-δ)^1.5 at rest (flat ground z = 0)
    active = cs.in_contact
    depth = -cs.position[active, 2]
    assert np.allclose(cs.normal_force[active], model.contact.K * depth**1.5, rtol=0.02, atol=20.0)


def wheel_centre_velocities(sim):
    """Velocities (F1 coordinates) of the four wheel centres, from their contact points."""
    sim.contacts()
    E = rq(sim.y[:4])
    centres = [sim.model.contact_sets[f"wheel[{k}]"][-1] for k in range(1, 5)]
    return np.array([E @ sim.packed.work.cp_vel_world[c] for c in centres])


def test_skid_steer_kinematic_constraints_in_a_turn():
    model = M.cat262c()
    sim = settle(model, 1.0)
    turning = []
    for k in range(200):  # in-place turn: right wheels back, left wheels forward -> clockwise
        tau = arm_pd(sim, model.q0)
        tau[:4] = [-1800.0, -1800.0, 1800.0, 1800.0]
        sim.advance(0.01, tau)
        if k % 20 == 19:
            v = wheel_centre_velocities(sim)
            wz = sim.y[9]
            turning.append(wz)
            assert np.isclose(v[0, 0], v[1, 0], atol=1e-9) and np.isclose(v[2, 0], v[3, 0], atol=1e-9)  # eq. 2.24
            assert np.isclose(v[0, 1], v[2, 1], atol=1e-9) and np.isclose(v[1, 1], v[3, 1], atol=1e-9)  # eq. 2.25
            # eq. 2.27: the sides differ by the yaw rate times the distance between the wheel
            # frames (1.475 m); the small rest is the roll and pitch rate times the axle height
            assert v[2, 0] - v[0, 0] == pytest.approx(-1.475 * wz, abs=0.02 * abs(wz) + 1e-3)
    assert np.mean(turning[3:]) < -0.1  # it really turns (to the right, clockwise seen from above)


def test_convergence_h_vs_half_h():
    model = M.cat262c()

    def torques(t, sim):
        tau = arm_pd(sim, model.q0)
        tau[:4] = 600.0 if t > 0.5 else 0.0
        return tau

    diff = simulator.convergence(model, 3.0, torques, h=1e-3, dt_out=0.01)
    assert diff["position"] < 1e-3 and diff["joints"] < 1e-2


def test_step_not_a_multiple_of_h():
    model = M.cat262c()
    a, b = simulator.Simulator(model, h=1e-3), simulator.Simulator(model, h=1e-3)
    for _ in range(100):
        a.advance(0.0025, np.zeros(5))  # three internal steps of 0.833 ms
    for _ in range(250):
        b.advance(0.001, np.zeros(5))
    assert a.t == pytest.approx(b.t)
    assert np.abs(a.y[4:7] - b.y[4:7]).max() < 1e-4


def test_state_save_restore_is_bit_identical():
    model = M.cat262c()
    sim = simulator.Simulator(model)
    for _ in range(50):
        sim.advance(0.01, [0, 0, 0, 0, 1e4])
    saved = sim.get_state()
    sim.advance(0.01, [500, 500, 500, 500, 1e4])
    first = sim.y.copy()
    sim.set_state(saved)
    sim.advance(0.01, [500, 500, 500, 500, 1e4])
    assert np.array_equal(sim.y, first)


@pytest.mark.parametrize("call, message", [
    (lambda s: s.advance(0.01, [0, 0, np.nan, 0, 0]), r"tau\[2\] is not finite"),
    (lambda s: s.advance(0.0, np.zeros(5)), "step size must be a positive"),
    (lambda s: s.advance(-1e-3, np.zeros(5)), "step size must be a positive"),
    (lambda s: s.advance(0.01, np.zeros(4)), "tau must have 5 entries"),
    (lambda s: s.advance(0.01, 5.0), "tau must have 5 entries"),
    (lambda s: s.advance(0.01, [np.inf, -np.inf, 0, 0, 0]), r"tau\[0\] is not finite"),
    (lambda s: s.advance(0.01, [1e308, 1e308, 0, 0, np.nan]), r"tau\[4\] is not finite"),
    (lambda s: s.advance(0.01, np.array([0, 0, 0, 0, -np.inf])), r"tau\[4\] is not finite"),
    (lambda s: s.advance(np.inf, np.zeros(5)), "step size must be a positive"),
    (lambda s: s.advance("1e-3", np.zeros(5)), "step size must be a positive"),
])
def test_bad_step_input(call, message):
    sim = simulator.Simulator(M.cat262c())
    sim.advance(1e-3, [1.0, 2.0, 3.0, 4.0, 5.0])
    before, t = sim.y.copy(), sim.t
    with pytest.raises(ValueError, match=message):
        call(sim)
    assert np.array_equal(sim.y, before) and sim.t == t
    assert np.array_equal(sim._tau, [1.0, 2.0, 3.0, 4.0, 5.0])  # the last torques are kept


def test_bad_construction():
    model = M.cat262c()
    with pytest.raises(ValueError, match="internal step"):
        simulator.Simulator(model, h=0.0)
    with pytest.raises(ValueError, match=r"y0\[3\] is not finite"):
        y0 = simulator.initial_state(model)
        y0[3] = np.inf
        simulator.Simulator(model, y0=y0)
    with pytest.raises(ValueError, match=r"x\[0\] is not finite"):
        simulator.initial_state(model, x=np.r_[np.nan, np.zeros(12)])


def test_blow_up_is_reported_and_state_kept():
    model = M.cat262c()
    y0 = simulator.initial_state(model)
    y0[7:10] = 1e200  # absurd spin: the velocity-product terms overflow
    sim = simulator.Simulator(model, y0=y0)
    with pytest.raises(simulator.SimulationError, match="non-finite"):
        sim.advance(0.01, np.zeros(5))
    assert np.array_equal(sim.y, y0) and sim.t == 0.0


def test_machine_rolls_down_a_slope():
    alpha = np.radians(10.0)
    n = np.array([np.sin(alpha), 0.0, np.cos(alpha)])  # the ground falls towards +x
    model = M.cat262c()
    sim = simulator.Simulator(model, Terrain.flat(n, 0.0))
    normal = []
    for k in range(400):
        sim.advance(0.01, arm_pd(sim, model.q0))
        if k >= 200:
            normal.append(sim.contacts().total_normal_force)
    # wheels are free (viscous friction only): it rolls downhill, the slope carrying m g cos α
    assert sim.y[4] > 0.2 and sim.y[10] > 0.1
    assert np.mean(normal) == pytest.approx(model.total_mass * G * np.cos(alpha), rel=0.01)


def test_internal_step_too_large_for_the_ground_is_refused():
    stiff = M.cat262c(contact=M.ContactParams(K=1e7, D=1000.0))  # Kt/Dt = 1e4 1/s
    with pytest.raises(ValueError, match=r"too large .* use h <= 0.00025"):
        simulator.Simulator(stiff, h=1e-3, integrator="rk4")
    simulator.Simulator(stiff, h=2.5e-4, integrator="rk4")
    with pytest.raises(ValueError, match=r"too large .* use h <= 0.00018"):  # Euler's limit: 1.8 Dt/Kt
        simulator.Simulator(stiff, h=2.5e-4, integrator="euler")


def test_semi_implicit_euler_converges_and_agrees_with_rk4():
    model = M.cat262c()

    def torques(t, sim):
        tau = arm_pd(sim, model.q0)
        tau[:4] = [600.0, 600.0, 900.0, 900.0] if t > 0.5 else 0.0
        return tau

    diff = simulator.convergence(model, 3.0, torques, h=1e-3, dt_out=0.01, integrator="euler")
    assert diff["position"] < 2e-3 and diff["joints"] < 2e-2
    _, y_rk4 = simulator.run(model, 3.0, torques, 0.01, 1e-3, integrator="rk4")
    _, y_euler = simulator.run(model, 3.0, torques, 0.01, 1e-3, integrator="euler")
    assert np.abs(y_rk4[:, 4:7] - y_euler[:, 4:7]).max() < 5e-3
    with pytest.raises(ValueError, match="integrator must be one of"):
        simulator.Simulator(model, integrator="rk45")


def test_state_layout_is_the_kernels_layout(cat):
    """Change-detector between the declared layout and the compiled derivative: dq/dt = qd,
    d(position)/dt = E^T v (the F1 velocity turned into F0), and the sizes agree."""
    sim = simulator.Simulator(cat)
    s = sim.layout
    rng = np.random.default_rng(5)
    y = sim.y.copy()
    y[s.qd] = rng.normal(size=cat.n_joints)
    y[s.velocity] = rng.normal(size=3)
    ydot = sim.derivative(np.zeros(cat.n_joints), y)
    assert s.size == len(sim.y) == simulator.state_size(cat) == s.deformation.stop
    np.testing.assert_array_equal(ydot[s.q], y[s.qd])
    np.testing.assert_allclose(ydot[s.position], rq(y[s.quaternion]).T @ y[s.velocity], rtol=1e-12, atol=1e-12)
    arm = cat.arm_bodies[0]
    assert sim.q[arm - 1] == sim.y[s.joint(arm)] and sim.qd[arm - 1] == sim.y[s.joint_rate(arm)]


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_torques_and_step_of_any_accepted_type_give_the_same_step(integrator):
    """Change-detector of the fast path of advance (a list copied with struct, an array
    assigned, anything else through check_vector): every accepted form of the same torques and
    step gives bit for bit the state of the plain form (a float step, a float array)."""
    model = M.cat262c()
    tau = [593.0, 593.0, -200.0, 0.0, 12000.0]
    forms = [(1e-3, np.array(tau)), (1e-3, tau), (1e-3, tuple(tau)), (np.float64(1e-3), tau),
             (1e-3, np.array(tau, dtype=np.float32).astype(float)), (1e-3, np.array(tau).reshape(5, 1))]
    ints = [593, 593, -200, 0, 12000]
    results = []
    for dt, t in forms + [(1e-3, ints), (1e-3, np.array(ints))]:
        sim = simulator.Simulator(model, integrator=integrator)
        for _ in range(3):
            sim.advance(dt, t)
        results.append((sim.y.copy(), sim._tau.copy(), sim.t))
    for y, held, t in results[1:]:
        assert np.array_equal(y, results[0][0]) and np.array_equal(held, tau) and t == results[0][2]
    sim = simulator.Simulator(model, integrator=integrator)
    sim.advance(1, tau)  # an integer step: one second in 1000 internal steps
    assert sim.t == 1.0 and np.isfinite(sim.y).all()


def test_advance_updates_the_state_in_place_and_only_on_success():
    """Change-detector of the documented semantics: ``y`` is the same array after a step (the
    views ``x``, ``q``, ``qd`` follow it); a refused or failed step leaves it untouched."""
    model = M.cat262c()
    sim = simulator.Simulator(model)
    y, q = sim.y, sim.q
    sim.advance(1e-3, np.zeros(5))
    assert sim.y is y and np.shares_memory(q, sim.y)
    before = y.copy()
    with pytest.raises(ValueError):
        sim.advance(1e-3, [0.0, 0.0, 0.0, 0.0, np.nan])
    assert np.array_equal(sim.y, before)


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_decayed_deformations_flush_to_zero_not_to_subnormals(integrator):
    """Analytic: a point off the ground relaxes u by (1 - h Kt/Dt) = 0.6 a step; in floating
    point that decay stops at the smallest subnormal, 5e-324 (0.6 of it rounds back to it), so
    without the flush (kernels.TINY) such entries stay subnormal for ever and every operation
    on them is slow. After the wheels have lifted and rested, no state entry is subnormal."""
    u = np.nextafter(0.0, 1.0)
    assert u + 1e-3 * (-400.0 * u) == u  # the premise, with Kt/Dt = 400 1/s and h = 1 ms
    model = M.cat262c()
    assert model.contact.Kt / model.contact.Dt == 400.0
    sim = simulator.Simulator(model, integrator=integrator)
    for k in range(30):  # 1 s driving (rim points leave the ground deformed), 2 s at rest
        tau = arm_pd(sim, model.q0)
        tau[:4] = 593.0 if k < 10 else 0.0
        sim.advance(0.1, tau)
    tiny = np.finfo(float).tiny
    assert not np.any((sim.y != 0.0) & (np.abs(sim.y) < tiny))


@pytest.mark.parametrize("bad", [None, np.nan, np.inf, -np.inf])
def test_finite_flushed_matches_its_specification(bad):
    """Specification, by numpy: the step's check (branch-free, ``kernels.integrators``) says
    whether every entry is finite, sets the entries below TINY in magnitude (subnormals, -0.0
    too) to +0.0 and leaves every other entry, a non-finite one too, as it was."""
    from ssmm_core.kernels import integrators
    rng = np.random.default_rng(5)
    y = rng.normal(size=407) * 10.0 ** rng.integers(-320, 5, size=407)
    y[:4] = 5e-324, -1e-151, -0.0, 1e-150
    if bad is not None:
        y[rng.integers(0, 407, size=3)] = bad
    want = np.where(np.abs(y) < integrators.TINY, 0.0, y)
    got = y.copy()
    assert integrators._finite_flushed(got) == bool(np.isfinite(y).all())
    assert np.array_equal(got, want, equal_nan=True)
    assert not np.signbit(got[np.abs(y) < integrators.TINY]).any()
