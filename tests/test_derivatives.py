"""The exact Jacobians (ssmm_core.engine.derivatives, docs/linear-models.md). Each test says
which kind of check it is: physics against an independent computation (central finite
differences of the derivative, the numpy reference's contact law, Pinocchio's analytic ABA
derivatives) or behaviour."""
import dataclasses

import numpy as np
import pytest

from model_helpers import free_model, random_state
from ssmm_core import Data, Simulator, aba_derivatives, derivative_jacobians
from ssmm_core.engine import derivatives, reference
from ssmm_core.engine.contact import Terrain
from ssmm_core.kernels import derivatives as kd
from ssmm_core.parsers import machine as machines

MACHINES = ("cat262c", "husky_a200", "six_wheel_loader")

#: central differences: step = FD_STEP x the state's scale (about eps^(1/3): truncation and
#: round-off errors both ~1e-11 relative); a deformation's scale (m) is at least
#: DEFORMATION_SCALE: its step, 1e-7 m, is ~1e-4 of the deformations (truncation ~1e-8)
FD_STEP, DEFORMATION_SCALE = 1e-6, 0.1
#: the agreement asked of the Jacobians with finite differences (issue 35)
RTOL = 1e-6


def _settled(model, seconds=0.3):
    """A simulator of ``model`` on flat ground after ``seconds`` at rest (points in contact)."""
    sim = Simulator(model)
    tau = np.zeros(model.n_joints)
    sim.advance(seconds, tau)
    return sim


def _fd_steps(model, y):
    scale = np.maximum(np.abs(y), 1.0)
    nr = 13 + 2 * model.n_joints
    scale[nr:] = np.maximum(np.abs(y[nr:]), DEFORMATION_SCALE)
    return FD_STEP * scale


def _smooth_fd(sim, y, tau):
    """(A_fd, B_fd) by central differences, or None if an evaluation changed a point's branch
    (free / sticking / sliding): then y is not in a smooth region at these steps."""
    n, nj = len(y), len(tau)
    pattern = lambda yy, tt: (sim.derivative(tt, yy), sim._work.cp_state.copy())
    f0, s0 = pattern(y, tau)
    A, B = np.zeros((n, n)), np.zeros((n, nj))
    for k, h in enumerate(_fd_steps(sim.model, y)):
        e = np.zeros(n)
        e[k] = h
        (fp, sp), (fm, sm) = pattern(y + e, tau), pattern(y - e, tau)
        if not (np.array_equal(sp, s0) and np.array_equal(sm, s0)):
            return None
        A[:, k] = (fp - fm) / (2 * h)
    for k in range(nj):
        h = FD_STEP * max(1.0, abs(tau[k]))
        e = np.zeros(nj)
        e[k] = h
        (fp, sp), (fm, sm) = pattern(y, tau + e), pattern(y, tau - e)
        if not (np.array_equal(sp, s0) and np.array_equal(sm, s0)):
            return None
        B[:, k] = (fp - fm) / (2 * h)
    return A, B, s0


def _row_blocks(model):
    """A block number per row of A: rows of one unit and scale (quaternion rate, position rate,
    angular and linear base accelerations, joint rates, joint accelerations, each point's
    deformation rate), so that each block is compared on its own scale."""
    nj, nc = model.n_joints, model.n_contact_points
    return np.r_[[0] * 4, [1] * 3, [2] * 3, [3] * 3, [4] * nj, [5] * nj, 6 + np.repeat(np.arange(nc), 3)]


def _assert_close(model, exact, fd, h, ydot, what, blocks=None):
    """|exact - fd| <= RTOL x the largest entry of its row block in that column, plus the
    finite differences' own round-off (100 eps x the block's largest |ydot| / h: an
    independent bound)."""
    blocks = _row_blocks(model) if blocks is None else blocks
    scale, f_scale = np.zeros_like(exact), np.zeros((exact.shape[0], 1))
    for b in np.unique(blocks):
        rows = blocks == b
        scale[rows] = np.abs(exact[rows]).max(axis=0)
        f_scale[rows] = np.abs(ydot[rows]).max()
    atol = 100 * np.finfo(float).eps * f_scale / h
    bad = np.abs(exact - fd) > RTOL * scale + atol
    assert not bad.any(), (f"{what}: {bad.sum()} entries differ, first at {np.argwhere(bad)[0]}: "
                           f"{exact[tuple(np.argwhere(bad)[0])]!r} vs {fd[tuple(np.argwhere(bad)[0])]!r}")


def _random_smooth_state(sim, rng, tries=20, unit=True):
    """A state near the settled one, with random velocities (base sideways, so that some points
    slide) and deformations, in a smooth region; and its FD Jacobians. ``unit`` False: the
    quaternion's norm off 1 by ~1e-3 (as the integrator's steps leave it between
    renormalisations), so that its rate's stabilisation term counts."""
    model = sim.model
    nj, nr = model.n_joints, 13 + 2 * model.n_joints
    for _ in range(tries):
        y = sim.y.copy()
        y[7:13] += rng.normal(scale=[0.05, 0.05, 0.05, 0.3, 0.3, 0.02])
        y[13 + nj:nr] += rng.normal(scale=0.3, size=nj)
        y[nr:] += rng.normal(scale=2e-3, size=len(y) - nr)
        tau = rng.normal(scale=200.0, size=nj)
        if not unit:
            y[0:4] *= 1.0 + 1e-3 * rng.normal()
        fd = _smooth_fd(sim, y, tau)
        if fd is not None:
            return y, tau, fd
    pytest.fail("no smooth state found")


@pytest.mark.parametrize("name", MACHINES)
def test_jacobians_equal_central_differences_on_every_machine(name):
    """Physics, independent: A and B equal central finite differences of Simulator.derivative
    (step per state) to 1e-6 relative, at random states with points free, sticking and
    sliding, every point's branch the same at every evaluation (a smooth region), the
    quaternion of unit norm and not."""
    model = machines.load(name).model
    sim = _settled(model)
    data = Data(model)
    rng = np.random.default_rng(35)
    seen = set()
    for unit in (True, False):
        y, tau, (A_fd, B_fd, states) = _random_smooth_state(sim, rng, unit=unit)
        seen |= set(states.tolist())
        A, B = derivative_jacobians(model, data, y, tau)
        ydot = sim.derivative(tau, y)
        _assert_close(model, A, A_fd, _fd_steps(model, y)[None, :], ydot, f"{name} A")
        _assert_close(model, B, B_fd, FD_STEP * np.maximum(1.0, np.abs(tau))[None, :], ydot, f"{name} B")
    assert {0, 1, 2} <= seen, "the states lacked a free, a sticking or a sliding point"


@pytest.mark.parametrize("name", MACHINES)
def test_contact_force_jacobians_equal_central_differences(name):
    """Physics, independent: every point's d F_j/d y and d N_j/d y
    (engine.derivatives.contact_force_jacobians: the plant outputs' contact rows of C) equal
    central differences of the derivative's contact forces (step per state) to 1e-6 of each
    point's largest entry, at random smooth states with points free, sticking and sliding."""
    model = machines.load(name).model
    sim, data = _settled(model), Data(model)
    rng = np.random.default_rng(35)  # the states of the A, B test above
    seen = set()
    for unit in (True, False):
        y, tau, (_, _, states) = _random_smooth_state(sim, rng, unit=unit)
        seen |= set(states.tolist())
        dF, dN = derivatives.contact_force_jacobians(model, data, y, tau)
        _assert_force_jacobians(sim, y, tau, dF, dN)
    assert {0, 1, 2} <= seen, "the states lacked a free, a sticking or a sliding point"


def _assert_force_jacobians(sim, y, tau, dF, dN):
    """dF, dN against central differences of the derivative's cp_force and cp_normal."""
    steps = _fd_steps(sim.model, y)
    dF_fd, dN_fd = np.zeros_like(dF), np.zeros_like(dN)
    for k, h in enumerate(steps):
        e = np.zeros(len(y))
        e[k] = h
        sim.derivative(tau, y + e)
        Fp, Np = sim._work.cp_force.copy(), sim._work.cp_normal.copy()
        sim.derivative(tau, y - e)
        dF_fd[:, :, k] = (Fp - sim._work.cp_force) / (2 * h)
        dN_fd[:, k] = (Np - sim._work.cp_normal) / (2 * h)
    atol = 100 * np.finfo(float).eps * np.abs(sim._work.cp_force).max() / steps.min()
    for what, exact, fd in (("force", dF.reshape(len(dN), -1), dF_fd.reshape(len(dN), -1)), ("normal", dN, dN_fd)):
        bad = np.abs(exact - fd) > RTOL * np.abs(exact).max(axis=1, keepdims=True) + atol
        assert not bad.any(), (what, np.argwhere(bad)[0], exact[tuple(np.argwhere(bad)[0])])
    assert np.abs(dN).max() > 1e3  # the contact acts


def test_jacobians_with_the_kelvin_voigt_law():
    """Physics, independent: the same agreement with the linear law (its own N and g)."""
    m = machines.load("cat262c").model
    model = m.replace(contact=dataclasses.replace(m.contact, law="kelvin_voigt", K=2e5, D=1e4, Kt=2e5, Dt=1e4))
    sim = _settled(model)
    y, tau, (A_fd, B_fd, states) = _random_smooth_state(sim, np.random.default_rng(7))
    assert (states > 0).any()
    A, B = derivative_jacobians(model, Data(model), y, tau)
    _assert_close(model, A, A_fd, _fd_steps(model, y)[None, :], sim.derivative(tau, y), "kelvin_voigt A")


@pytest.mark.parametrize("law", ["hunt_crossley", "kelvin_voigt"])
def test_point_law_jacobian_equals_differences_of_the_numpy_reference(law):
    """Physics, independent: the closed-form Jacobian of one point's contact law equals central
    differences of ``reference.point_contact`` (numpy, written from the law's equations) in
    each branch: free, sticking, sliding; the branch is the reference's."""
    contact = machines.load("cat262c").model.contact
    contact = dataclasses.replace(contact, law=law)
    plane = np.array([0.1, -0.2, 1.0, 0.05])
    plane[:3] /= np.linalg.norm(plane[:3])
    rng = np.random.default_rng(3)
    number = {"hunt_crossley": 0, "kelvin_voigt": 1}[law]
    cases = {0: (0.02, 0.1, 0.0), 1: (-0.01, 0.01, 1e-4), 2: (-0.01, 1.0, 3e-3)}  # depth, speed, u
    for want, (depth, speed, u_size) in cases.items():
        for _ in range(10):
            P = plane[:3] * (plane[3] + depth) + rng.normal(scale=0.05, size=3) * [1, 1, 0]
            P += plane[:3] * (plane[3] + depth - plane[:3] @ P)  # at the depth asked
            V = rng.normal(scale=speed, size=3) - plane[:3] * 0.001
            u = rng.normal(scale=u_size, size=3)
            if reference.point_contact(contact, plane[:3], plane[3], P, V, u)[3] == want:
                break
        J, fx = np.zeros((6, 9)), np.zeros((4, 9))
        state = kd.point_jacobian(number, contact.K, contact.D, contact.mu, contact.Kt, contact.Dt,
                                  plane, P, V, u, J, fx)
        assert state == want, law
        z = np.r_[P, V, u]
        out = lambda z: np.r_[reference.point_contact(contact, plane[:3], plane[3], z[:3], z[3:6], z[6:])[0],
                              reference.point_contact(contact, plane[:3], plane[3], z[:3], z[3:6], z[6:])[2]]
        J_fd = np.zeros((6, 9))
        for k in range(9):
            h = 1e-7 * max(abs(z[k]), 1e-3 if k < 6 else 1e-3)
            e = np.zeros(9)
            e[k] = h
            J_fd[:, k] = (out(z + e) - out(z - e)) / (2 * h)
        scale = np.abs(J).max()
        assert np.abs(J - J_fd).max() <= 1e-6 * scale, (law, want)


@pytest.mark.parametrize("law", ["hunt_crossley", "kelvin_voigt"])
def test_point_rate_jacobian_equals_differences_of_the_numpy_reference(law):
    """Physics, independent: the implicit step's velocity-level law Jacobian
    (``point_rate_jacobian``: the columns d/dV, d/du alone) equals central differences of
    ``reference.point_contact`` in V and u, in every branch (the reference's), and leaves the
    position columns alone."""
    contact = dataclasses.replace(machines.load("cat262c").model.contact, law=law)
    number = {"hunt_crossley": 0, "kelvin_voigt": 1}[law]
    plane = np.array([0.1, -0.2, 1.0, 0.05])
    plane[:3] /= np.linalg.norm(plane[:3])
    n, rho = plane[:3], plane[3]
    rng = np.random.default_rng(11)
    seen = set()
    for depth, speed, u_size in [(0.02, 0.1, 0.0), (-0.01, 0.01, 1e-4), (-0.01, 1.0, 3e-3)] * 4:
        P = rng.normal(scale=0.05, size=3) * [1, 1, 0]
        P += n * (rho + depth - n @ P)
        V, u = rng.normal(scale=speed, size=3) - n * 0.001, rng.normal(scale=u_size, size=3)
        J, fx = np.full((6, 9), np.nan), np.zeros((4, 9))
        state = kd.point_rate_jacobian(number, contact.K, contact.D, contact.mu, contact.Kt, contact.Dt, *plane,
                                       P, V, u, J, fx)
        assert state == reference.point_contact(contact, n, rho, P, V, u)[3]
        assert np.isnan(J[:, :3]).all()
        z = np.r_[V, u]
        out = lambda z: np.r_[reference.point_contact(contact, n, rho, P, z[:3], z[3:])[0],
                              reference.point_contact(contact, n, rho, P, z[:3], z[3:])[2]]
        J_fd = np.zeros((6, 6))
        for k in range(6):
            e = np.zeros(6)
            e[k] = 1e-7 * max(abs(z[k]), 1e-3)
            J_fd[:, k] = (out(z + e) - out(z - e)) / (2 * e[k])
        assert np.abs(J[:, 3:] - J_fd).max() <= 1e-6 * np.abs(J[:, 3:]).max(), (law, state)
        seen.add(state)
    assert seen == {0, 1, 2}


def _with_prismatic_joints(model):
    """The Cat 262C's tree with its first wheel and its arm joint made prismatic (along y and
    z): the prismatic joints' branch of the derivatives, which no shipped machine has."""
    kinds = list(model.joint_type)
    kinds[1], kinds[-1] = "Py", "Pz"
    return model.replace(joint_type=tuple(kinds))


@pytest.mark.parametrize("name", MACHINES + ("cat262c, prismatic joints",))
def test_aba_derivatives_equal_pinocchio(name):
    """Physics, independent implementation: on the tree without contact (and without friction),
    d qdd/d q, d qdd/d qd and M^-1 equal Pinocchio's computeABADerivatives on the same tree
    (interop.to_pinocchio) to 1e-9, at random states with gravity; Pinocchio's order (linear
    before angular) permuted to ours."""
    pin = pytest.importorskip("pinocchio")
    from ssmm_core.tools.interop import pinocchio_state, to_pinocchio

    model = machines.load(name.split(",")[0]).model
    model = free_model(_with_prismatic_joints(model) if "prismatic" in name else model, gravity=(0.0, 0.0, -9.81))
    data, pm = Data(model), to_pinocchio(model)
    pd = pm.createData()
    nj = model.n_joints
    ours = np.r_[3:6, 0:3, 6:6 + nj]  # our index i is Pinocchio's ours[i]
    rng = np.random.default_rng(11)
    for _ in range(3):
        x, q, qd = random_state(model, rng)
        tau = rng.normal(scale=100.0, size=nj)
        dq, dv, Minv = aba_derivatives(model, data, x, q, qd, tau)
        pin.computeABADerivatives(pm, pd, *pinocchio_state(x, q, qd), np.r_[np.zeros(6), tau])
        Mp = np.triu(pd.Minv) + np.triu(pd.Minv, 1).T
        for got, theirs in ((dq, pd.ddq_dq), (dv, pd.ddq_dv), (Minv, Mp)):
            theirs = np.asarray(theirs)[np.ix_(ours, ours)]
            assert np.abs(got - theirs).max() <= 1e-9 * np.abs(theirs).max()


def test_tangent_form_is_the_chain_rule_of_the_state_form():
    """Physics, independent: the tangent form's non-pose rows equal central differences of the
    derivative along the chart (R = R0 exp(dtheta x), p = p0 + R0 dp); its pose rows are the
    chart's rates (``-omega x / 2`` and ``-v x``), against differences of the chart's exact
    increment rate (the inverse right Jacobian of SO(3), closed form)."""
    model = machines.load("cat262c").model
    sim = _settled(model)
    y, tau, _ = _random_smooth_state(sim, np.random.default_rng(5))
    At, Bt = derivative_jacobians(model, Data(model), y, tau, tangent=True)
    n = len(y)
    R0 = derivatives.rq(y[0:4]).T

    def chart(z):
        yy = np.r_[_quat_mul(y[0:4], _quat_exp(z[0:3])), y[4:7] + R0 @ z[3:6], y[7:] + z[6:]]
        return yy

    def rate(z):  # the tangent state's rate: [Jr^-1(dtheta) omega, exp(dtheta) v, ydot[7:]]
        yy = chart(z)
        ydot = sim.derivative(tau, yy)
        return np.r_[_jr_inv(z[0:3]) @ yy[7:10], _rot(z[0:3]) @ yy[10:13], ydot[7:]]

    At_fd = np.zeros((n - 1, n - 1))
    steps = np.r_[np.full(6, FD_STEP), _fd_steps(model, y)[7:]]
    for k in range(n - 1):
        e = np.zeros(n - 1)
        e[k] = steps[k]
        At_fd[:, k] = (rate(e) - rate(-e)) / (2 * steps[k])
    blocks = np.r_[[0] * 3, [1] * 3, _row_blocks(model)[7:]]
    _assert_close(model, At, At_fd, steps[None, :], rate(np.zeros(n - 1)), "tangent A", blocks)
    assert np.array_equal(Bt[6:], derivative_jacobians(model, Data(model), y, tau)[1][7:])


def _skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _rot(phi):
    """exp(phi x) (Rodrigues)."""
    t = np.linalg.norm(phi)
    K = _skew(phi)
    if t < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(t) / t * K + (1 - np.cos(t)) / t ** 2 * K @ K


def _jr_inv(phi):
    """The inverse right Jacobian of SO(3): dphi/dt = Jr^-1(phi) omega for R = R0 exp(phi x)."""
    t = np.linalg.norm(phi)
    K = _skew(phi)
    if t < 1e-8:
        return np.eye(3) + 0.5 * K
    return np.eye(3) + 0.5 * K + (1 / t ** 2 - (1 + np.cos(t)) / (2 * t * np.sin(t))) * K @ K


def _quat_exp(phi):
    t = np.linalg.norm(phi)
    return np.r_[np.cos(t / 2), (np.sin(t / 2) / t if t > 0 else 0.5) * phi]


def _quat_mul(a, b):
    """Hamilton product, scalar first (the body-frame increment: p0 (x) exp(phi / 2))."""
    return np.r_[a[0] * b[0] - a[1:] @ b[1:], a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:])]


def test_structure_free_points_relax_and_torques_reach_only_accelerations():
    """Behaviour: a point off the ground has the deformation block -(Kt/Dt) 1 and no other
    entry; B is zero outside the generalized accelerations' rows; the buffers are reused."""
    model = machines.load("cat262c").model
    sim = _settled(model)
    data = Data(model)
    tau = np.zeros(model.n_joints)
    A, B = derivative_jacobians(model, data, sim.y, tau, Terrain.flat())
    free = np.flatnonzero(sim._work.cp_state == 0)
    nr = 13 + 2 * model.n_joints
    relax = model.contact.Kt / model.contact.Dt
    for j in free[:5]:
        rows = slice(nr + 3 * j, nr + 3 * j + 3)
        assert np.array_equal(A[rows, rows], -relax * np.eye(3))
        assert np.count_nonzero(A[rows]) == 3 and np.count_nonzero(A[:, rows]) == 3
    nj = model.n_joints
    acc = np.r_[7:13, 13 + nj:nr]
    assert np.count_nonzero(np.delete(B, acc, axis=0)) == 0
    A2, _ = derivative_jacobians(model, data, sim.y, tau)
    assert A2 is A


def test_bad_input_is_refused_in_one_line():
    """Behaviour: a wrong shape names the argument, in one line."""
    model = machines.load("cat262c").model
    with pytest.raises(ValueError, match=r"^y must have shape"):
        derivative_jacobians(model, Data(model), np.zeros(3), np.zeros(model.n_joints))
