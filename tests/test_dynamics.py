"""Rigid-body dynamics: ABA against RNEA, CRBA, Pinocchio, the thesis's closed form and the
conservation laws."""
import numpy as np
import pytest

from model_helpers import free_model, random_state
import ssmm_core
from ssmm_core.engine import dynamics as dyn
from ssmm_core.engine import reference
from ssmm_core.engine import spatial as sp
from ssmm_core.engine import simulator

MACHINES = ["cat", "three_link"]


@pytest.fixture(params=MACHINES)
def machine(request):
    return request.getfixturevalue(request.param)


def _with_pinocchio(machine):
    """(pinocchio, interop, its model and data, our Data) for one machine; skips without it."""
    pin = pytest.importorskip("pinocchio")
    from ssmm_core.tools import interop

    pm = interop.to_pinocchio(machine)
    return pin, interop, pm, pm.createData(), dyn.Data(machine)


def _aba(machine, data, x, q, qd, tau, fext):
    """The public aba's results as copies (data's arrays are overwritten by the next call)."""
    return tuple(v.copy() for v in ssmm_core.aba(machine, data, x, q, qd, tau, fext))


@pytest.mark.parametrize("with_forces", [False, True])
def test_aba_and_reference_rnea_round_trip(machine, with_forces):
    """Cross-check between two algorithms and two implementations: the compiled ABA's
    accelerations, fed to the numpy reference RNEA (ssmm_core.engine.reference.inverse_dynamics),
    give back the torques and no base force."""
    data = ssmm_core.Data(machine)
    rng = np.random.default_rng(11)
    for _ in range(20):
        x, q, qd = random_state(machine, rng)
        tau = 500 * rng.normal(size=machine.n_joints)
        fext = 1e3 * rng.normal(size=(machine.n_bodies, 6)) if with_forces else None
        a_base, qdd = _aba(machine, data, x, q, qd, tau, fext)
        f_base, tau_back = reference.inverse_dynamics(machine, x, q, qd, a_base, qdd, fext)
        scale = np.abs(tau).max() + (np.abs(fext).max() if with_forces else 0) + machine.total_mass * 9.81
        assert np.abs(tau_back - tau).max() < 1e-9 * scale
        assert np.abs(f_base).max() < 1e-9 * scale


@pytest.mark.parametrize("with_forces", [False, True])
def test_aba_matches_the_numpy_reference(machine, with_forces):
    """Independent reference: the public aba against ssmm_core.engine.reference.forward_dynamics, the
    dense solve H [a_base; qdd] = [0; tau] - C of the numpy CRBA and RNEA (another algorithm,
    another implementation); H symmetric positive definite."""
    data = ssmm_core.Data(machine)
    rng = np.random.default_rng(12)
    for _ in range(20):
        x, q, qd = random_state(machine, rng)
        x[:4] *= 3.0  # a quaternion that is not unit: both normalise it
        tau = 500 * rng.normal(size=machine.n_joints)
        fext = 1e3 * rng.normal(size=(machine.n_bodies, 6)) if with_forces else None
        H = reference.mass_matrix(machine, q)
        assert np.allclose(H, H.T) and np.linalg.eigvalsh(H).min() > 0
        expected = np.concatenate(reference.forward_dynamics(machine, x, q, qd, tau, fext))
        got = np.concatenate(_aba(machine, data, x, q, qd, tau, fext))
        assert np.abs(got - expected).max() < 1e-9 * max(1.0, np.abs(expected).max())


@pytest.mark.parametrize("with_forces", [False, True])
def test_model_data_aba_matches_pinocchio(machine, with_forces):
    """Independent reference: aba(model, data, ...) against Pinocchio's aba, one Data reused."""
    pin, interop, pm, pd, data = _with_pinocchio(machine)
    rng = np.random.default_rng(14)
    for _ in range(20):
        x, q, qd = random_state(machine, rng)
        tau = 500 * rng.normal(size=machine.n_joints)
        fext = 1e3 * rng.normal(size=(machine.n_bodies, 6)) if with_forces else None
        a_base, qdd = dyn.aba(machine, data, x, q, qd, tau, fext)
        q_pin, v_pin = interop.pinocchio_state(x, q, qd)
        forces = interop.pinocchio_forces(fext if with_forces else np.zeros((machine.n_bodies, 6)))
        ddq = pin.aba(pm, pd, q_pin, v_pin, np.concatenate([np.zeros(6), tau]), forces)
        a_pin, qdd_pin = interop.from_pinocchio_acceleration(ddq)
        scale = max(1.0, np.abs(ddq).max())
        assert np.abs(a_base - a_pin).max() < 1e-9 * scale
        assert np.abs(qdd - qdd_pin).max() < 1e-9 * scale


def test_model_data_aba_refuses_bad_input(cat, three_link):
    data = dyn.Data(cat)
    x, q = cat.x0, cat.q0
    z = np.zeros(cat.n_joints)
    a, qdd = dyn.aba(cat, data, list(x), list(q), [0.0] * 5, [0.0] * 5)  # sequences are converted
    assert a.shape == (6,) and qdd.shape == (5,)
    with pytest.raises(ValueError, match=r"q must have shape \(5,\)"):
        dyn.aba(cat, data, x, q[:4], z, z)
    with pytest.raises(ValueError, match=r"f_ext must have shape"):
        dyn.aba(cat, data, x, q, z, z, np.zeros((2, 6)))
    with pytest.raises(ValueError, match="another model"):
        dyn.aba(three_link, data, x, q, z, z)
    with pytest.raises(ValueError, match="quaternion"):
        dyn.aba(cat, data, np.r_[np.zeros(4), x[4:]], q, z, z)
    bad = z.copy()
    bad[2] = np.nan
    with pytest.raises(ValueError, match=r"tau\[2\] is not finite"):
        dyn.aba(cat, data, x, q, z, bad, check_finite=True)


def test_base_alone_matches_eq_2_38():
    """A lone floating base with diagonal inertia: eq. 2.38 plus gravity (eq. 2.39)."""
    from model_helpers import block_model

    m = free_model(block_model(mass=2389.0, size=(3.0, 1.6, 1.2)), gravity=(0, 0, -9.81))
    rng = np.random.default_rng(3)
    Ixx, Iyy, Izz = np.diag(m.inertia[0][:3, :3])
    m1 = m.inertia[0][3, 3]
    for _ in range(10):
        x, _, _ = random_state(m, rng)
        wx, wy, wz, vx, vy, vz = x[7:13]
        fext = 1e3 * rng.normal(size=6)
        f_grav = np.concatenate([np.zeros(3), sp.rq(x[:4]) @ (m1 * m.gravity)])
        n = fext + f_grav
        expected = np.array([
            (wz * Iyy * wy - wy * Izz * wz) / Ixx + n[0] / Ixx,
            (wx * Izz * wz - wz * Ixx * wx) / Iyy + n[1] / Iyy,
            (wy * Ixx * wx - wx * Iyy * wy) / Izz + n[2] / Izz,
            wz * vy - wy * vz + n[3] / m1,
            wx * vz - wz * vx + n[4] / m1,
            wy * vx - wx * vy + n[5] / m1,
        ])
        a_base, qdd = ssmm_core.aba(m, ssmm_core.Data(m), x, np.zeros(0), np.zeros(0), np.zeros(0), fext[None])
        assert qdd.shape == (0,)
        assert np.allclose(a_base, expected, rtol=1e-12, atol=1e-12)


def _world_momentum(model, sim):
    """Total spatial momentum in F0: sum of 0X_i* I_i v_i."""
    sim.derivative()
    w = sim.packed.work
    h = np.zeros(6)
    for i in range(model.n_bodies):
        X_i0 = sp.plux(w.E0[i], w.p0[i])
        h += X_i0.T @ (model.inertia[i] @ w.v[i])
    return h


def _energy(model, sim):
    sim.derivative()
    w = sim.packed.work
    kinetic = sum(0.5 * w.v[i] @ model.inertia[i] @ w.v[i] for i in range(model.n_bodies))
    potential = 0.0
    for i in range(model.n_bodies):
        I = model.inertia[i]
        com = np.array([I[2, 4], I[0, 5], I[1, 3]]) / I[3, 3]
        potential -= I[3, 3] * model.gravity @ (w.p0[i] + w.E0[i].T @ com)
    return kinetic + potential


def _tumbling_state(model, rng):
    x, q, qd = random_state(model, rng, scale=2.0)
    return simulator.initial_state(model, x, q, qd)


def test_free_floating_conserves_momentum(machine):
    m = free_model(machine)
    sim = simulator.Simulator(m, h=1e-3, y0=_tumbling_state(m, np.random.default_rng(5)), integrator="rk4")
    h0 = _world_momentum(m, sim)
    for _ in range(200):
        sim.advance(0.01, np.zeros(m.n_joints))
    assert np.abs(_world_momentum(m, sim) - h0).max() < 1e-6 * np.abs(h0).max()


def test_energy_conserved_with_gravity_and_drift_shrinks_with_h(machine):
    m = free_model(machine, gravity=(0, 0, -9.81))
    y0 = _tumbling_state(m, np.random.default_rng(6))
    drifts = []
    for h in (4e-3, 2e-3):
        sim = simulator.Simulator(m, h=h, y0=y0, integrator="rk4")
        e0 = _energy(m, sim)
        for _ in range(100):
            sim.advance(0.02, np.zeros(m.n_joints))
        drifts.append(abs(_energy(m, sim) - e0) / abs(e0))
    assert drifts[0] < 1e-4
    assert drifts[1] < drifts[0] / 8  # RK4: error ~ h^4 (16x); allow margin


@pytest.mark.parametrize("name, value", [("x", np.r_[np.nan, np.zeros(12)]), ("q", [0, 0, np.inf, 0, 0]),
                                         ("tau", [0, 0, 0, 0, np.nan])])
def test_non_finite_input_is_rejected(cat, name, value):
    args = dict(x=cat.x0, q=cat.q0, qd=np.zeros(5), tau=np.zeros(5))
    args[name] = value
    with pytest.raises(ValueError, match=rf"{name}\[\d\] is not finite"):
        ssmm_core.aba(cat, ssmm_core.Data(cat), **args, check_finite=True)
    with pytest.raises(ValueError, match=rf"{name}\[\d\] is not finite"):
        reference.forward_dynamics(cat, **args)


def test_wrong_sizes_are_rejected(cat):
    data = ssmm_core.Data(cat)
    with pytest.raises(ValueError, match=r"tau must have shape \(5,\)"):
        ssmm_core.aba(cat, data, cat.x0, cat.q0, np.zeros(5), np.zeros(4))
    with pytest.raises(ValueError, match="f_ext must have shape"):
        ssmm_core.aba(cat, data, cat.x0, cat.q0, np.zeros(5), np.zeros(5), np.zeros((5, 6)))
    with pytest.raises(ValueError, match="quaternion"):
        ssmm_core.aba(cat, data, np.zeros(13), cat.q0, np.zeros(5), np.zeros(5))
    with pytest.raises(ValueError, match="tau must have 5 entries"):
        reference.forward_dynamics(cat, cat.x0, cat.q0, np.zeros(5), np.zeros(4))
    with pytest.raises(ValueError, match="f_ext must have shape"):
        reference.forward_dynamics(cat, cat.x0, cat.q0, np.zeros(5), np.zeros(5), np.zeros((5, 6)))
    with pytest.raises(ValueError, match="quaternion"):
        reference.forward_dynamics(cat, np.zeros(13), cat.q0, np.zeros(5), np.zeros(5))


@pytest.mark.parametrize("nb, nc", [(1, 0), (6, 141), (8, 525)])
def test_packed_buffers_are_exactly_covered_by_their_views(nb, nc):
    """The compiled code does not bounds-check: the views must tile the buffers exactly."""
    from ssmm_core import kernels

    wf, wi, work = kernels.make_packed_work(nb, nc)
    assert sum(v.size for v in work) == wf.size + wi.size
    for view in work:
        assert view.base is wf or view.base is wi  # plain numpy views, not numba-owned arrays
    nf, ni = kernels.tree_sizes(nb, nc)
    tree = kernels.tree_views(np.zeros(nf), np.r_[nb, nc, np.zeros(ni - 2, np.int64)])
    assert sum(np.size(v) for v in tree) == nf + ni - 2  # ti[0:2] hold nb, nc


def test_packed_tree_round_trip(cat):
    tf, ti, tree = dyn.packed_tree(cat)
    ref = dyn.tree_arrays(cat)
    for name in ref._fields:
        assert np.array_equal(getattr(tree, name), getattr(ref, name)), name


def _to_pinocchio_acceleration(a_base, qdd):
    """Pinocchio's ddq (base linear, angular, joints) of our (a_base, qdd)."""
    return np.concatenate([a_base[3:6], a_base[0:3], qdd])


@pytest.mark.parametrize("with_forces", [False, True])
def test_model_data_rnea_inverts_aba_and_matches_pinocchio(machine, with_forces):
    """rnea(model, data, ...) of aba's accelerations gives back the torques and no base force
    (round trip between two algorithms), and equals pinocchio.rnea (independent) and the numpy
    reference inverse_dynamics."""
    pin, interop, pm, pd, data = _with_pinocchio(machine)
    rng = np.random.default_rng(15)
    for _ in range(20):
        x, q, qd = random_state(machine, rng)
        tau = 500 * rng.normal(size=machine.n_joints)
        fext = 1e3 * rng.normal(size=(machine.n_bodies, 6)) if with_forces else None
        a_base, qdd = (v.copy() for v in dyn.aba(machine, data, x, q, qd, tau, fext))
        f_base, tau_back = dyn.rnea(machine, data, x, q, qd, a_base, qdd, fext)
        scale = np.abs(tau).max() + (np.abs(fext).max() if with_forces else 0) + machine.total_mass * 9.81
        assert np.abs(tau_back - tau).max() < 1e-9 * scale
        assert np.abs(f_base).max() < 1e-9 * scale
        # an acceleration the free base cannot have: a base force appears, as in Pinocchio
        a_other = a_base + rng.normal(size=6)
        f_base, tau_other = (v.copy() for v in dyn.rnea(machine, data, x, q, qd, a_other, qdd, fext))
        ref_f, ref_tau = reference.inverse_dynamics(machine, x, q, qd, a_other, qdd, fext)
        np.testing.assert_allclose(np.r_[f_base, tau_other], np.r_[ref_f, ref_tau], rtol=1e-10, atol=1e-9 * scale)
        q_pin, v_pin = interop.pinocchio_state(x, q, qd)
        forces = interop.pinocchio_forces(fext if with_forces else np.zeros((machine.n_bodies, 6)))
        t_pin = pin.rnea(pm, pd, q_pin, v_pin, _to_pinocchio_acceleration(a_other, qdd), forces)
        assert np.abs(np.r_[t_pin[3:6], t_pin[0:3]] - f_base).max() < 1e-9 * scale
        assert np.abs(t_pin[6:] - tau_other).max() < 1e-9 * scale


def test_model_data_crba_matches_pinocchio_and_the_reference(machine):
    """crba(model, data, q) against pinocchio.crba (independent; upper triangle, base linear
    part first) and the numpy reference mass_matrix; symmetric positive definite."""
    pin, interop, pm, pd, data = _with_pinocchio(machine)
    order = [3, 4, 5, 0, 1, 2, *range(6, 6 + machine.n_joints)]  # ours: angular part first
    rng = np.random.default_rng(16)
    for _ in range(20):
        x, q, qd = random_state(machine, rng)
        M = dyn.crba(machine, data, q).copy()
        np.testing.assert_allclose(M, reference.mass_matrix(machine, q), rtol=1e-12, atol=1e-9)
        assert np.allclose(M, M.T) and np.linalg.eigvalsh(M).min() > 0
        upper = np.triu(pin.crba(pm, pd, interop.pinocchio_state(x, q, qd)[0]))
        M_pin = upper + upper.T - np.diag(np.diag(upper))
        assert np.abs(M_pin[np.ix_(order, order)] - M).max() < 1e-9 * np.abs(M).max()


def test_model_data_rnea_crba_refuse_bad_input(cat, three_link):
    data = dyn.Data(cat)
    x, q, z = cat.x0, cat.q0, np.zeros(cat.n_joints)
    with pytest.raises(ValueError, match=r"a_base must have shape \(6,\)"):
        dyn.rnea(cat, data, x, q, z, np.zeros(5), z)
    with pytest.raises(ValueError, match="another model"):
        dyn.crba(three_link, data, q)
    with pytest.raises(ValueError, match="quaternion"):
        dyn.rnea(cat, data, np.r_[np.zeros(4), x[4:]], q, z, np.zeros(6), z)
    with pytest.raises(ValueError, match=r"q\[1\] is not finite"):
        dyn.crba(cat, data, np.r_[0.0, np.inf, 0.0, 0.0, 0.0], check_finite=True)


def test_model_data_kinematics_matches_pinocchio(machine):
    """kinematics(model, data, ...): body rotations, origins and spatial velocities against
    pinocchio.forwardKinematics (independent: oMi, v of joint i + 1 = our body i)."""
    pin, interop, pm, pd, data = _with_pinocchio(machine)
    rng = np.random.default_rng(17)
    for _ in range(20):
        x, q, qd = random_state(machine, rng)
        E0, p0, v = dyn.kinematics(machine, data, x, q, qd)
        pin.forwardKinematics(pm, pd, *interop.pinocchio_state(x, q, qd))
        for i in range(machine.n_bodies):
            placement, velocity = pd.oMi[i + 1], pd.v[i + 1]
            assert np.abs(E0[i] - placement.rotation.T).max() < 1e-12
            assert np.abs(p0[i] - placement.translation).max() < 1e-9
            assert np.abs(v[i] - np.r_[velocity.angular, velocity.linear]).max() < 1e-9 * max(1, np.abs(v).max())


def test_model_data_contact_forces_reuse_data(cat):
    """contact_forces(model, data, ...) with one Data reused gives each state's own forces (a
    fresh Data's), and aba driven by its f_ext gives the accelerations of the simulator's
    compiled derivative (another code path: the integrators' kernel) on a machine in contact."""
    from ssmm_core.engine.contact import Terrain, contact_forces

    data = dyn.Data(cat)
    sim = simulator.Simulator(cat, Terrain.flat(), h=1e-3)
    hold = dyn.rnea(cat, data, cat.x0, cat.q0, np.zeros(5), np.zeros(6), np.zeros(5))[1][4]
    tau = np.r_[300.0, 300.0, -200.0, -200.0, hold]
    for _ in range(1500):  # on the ground, turning
        sim.advance(1e-3, tau)
    s = sim.layout
    state = tuple(sim.y[k].copy() for k in (s.base, s.q, s.qd, s.deformation))
    contacts, f_ext, u_dot = contact_forces(cat, data, *state, Terrain.flat())
    assert contacts.n_active > 4
    first = (contacts.normal_force.copy(), f_ext.copy(), u_dot.copy())
    contact_forces(cat, data, cat.x0, cat.q0, np.zeros(5), np.zeros(3 * cat.n_contact_points), Terrain.flat())
    again = contact_forces(cat, data, *state, Terrain.flat())
    fresh = contact_forces(cat, dyn.Data(cat), *state, Terrain.flat())
    for a, b, c in zip(first, (again[0].normal_force, again[1], again[2]), (fresh[0].normal_force, fresh[1], fresh[2])):
        assert np.array_equal(a, b) and np.array_equal(a, c)
    ydot = sim.derivative(tau)
    a_base, qdd = dyn.aba(cat, data, state[0], state[1], state[2], tau - cat.joint_friction * state[2], first[1])
    scale = np.abs(ydot[7:13]).max() + np.abs(qdd).max()
    assert np.abs(a_base - ydot[7:13]).max() < 1e-9 * scale
    assert np.abs(qdd - ydot[s.qd]).max() < 1e-9 * scale
    assert np.abs(first[2] - ydot[s.deformation]).max() < 1e-12
