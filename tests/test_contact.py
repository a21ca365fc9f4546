"""The compliant contact law (thesis §2.3.1, eqs. 2.8-2.12, spatial_v2 semantics)."""
import numpy as np
import pytest

from model_helpers import block_model, free_model
from ssmm_core import Data, contact_forces
from ssmm_core.engine import equilibrium, reference, simulator
from ssmm_core.engine.contact import Terrain, check_plane
from ssmm_core.engine import contact_laws
from ssmm_core.kernels import laws
from ssmm_core.engine.model import ContactParams, cat262c
from ssmm_core.engine.spatial import quat_from_axis_angle, rq

K, D, MU = 1e6, 1000.0, 0.8


def evaluate_contacts(model, x, q, qd, u, terrain):
    """(ContactState, f_ext, u_dot) of the public contact_forces on a Data of its own."""
    return contact_forces(model, Data(model), x, q, qd, u, terrain)


def _block_state(block, z, v=(0.0, 0.0, 0.0), u=None):
    x = np.r_[1.0, 0, 0, 0, 0, 0, z, 0, 0, 0, v]
    u = np.zeros(3 * block.n_contact_points) if u is None else u
    return x, u


def test_normal_force_law_eq_2_9():
    block = block_model()
    depth, rate = 0.004, -0.05  # penetrating 4 mm, moving down at 5 cm/s
    x, u = _block_state(block, 0.2 - depth, v=(0, 0, rate))
    cs, fext, _ = evaluate_contacts(block, x, [], [], u, Terrain.flat())
    expected = np.sqrt(depth) * (K * depth - D * rate)
    assert np.allclose(cs.normal_force, expected) and cs.in_contact.all()
    assert np.allclose(cs.force[:, 2], expected) and not cs.slipping.any()
    # the spatial force on the block is the sum of the point forces about its origin
    assert np.isclose(fext[0, 5], 4 * expected) and np.allclose(fext[0, :3], 0, atol=1e-9)


def test_no_force_when_the_damper_would_pull():
    block = block_model()
    x, u = _block_state(block, 0.2 - 1e-4, v=(0, 0, 1.0))  # leaving fast: N formula negative
    cs, fext, _ = evaluate_contacts(block, x, [], [], u, Terrain.flat())
    assert (cs.normal_force == 0).all() and not cs.in_contact.any() and np.allclose(fext, 0)


def test_slipping_point_is_on_the_friction_cone():
    block = block_model()
    depth = 0.01
    x, u = _block_state(block, 0.2 - depth, v=(20.0, 5.0, 0.0))
    cs, _, u_dot = evaluate_contacts(block, x, [], [], u, Terrain.flat())
    ft = cs.force[:, :2]
    assert cs.slipping.all()
    assert np.allclose(np.linalg.norm(ft, axis=1), MU * cs.normal_force)
    assert np.allclose(ft / np.linalg.norm(ft, axis=1)[:, None], -np.array([20.0, 5.0]) / np.hypot(20, 5))
    # u_dot makes the spring-damper reproduce exactly the cone force
    ud = u_dot.reshape(-1, 3)
    assert np.allclose(-np.sqrt(depth) * (K * u.reshape(-1, 3) + D * ud)[:, :2], ft)


def test_sticking_point_follows_the_ground_velocity():
    block = block_model()
    x, u = _block_state(block, 0.2 - 0.01, v=(0.1, 0.0, 0.0))
    u = np.tile([1e-4, 0.0, 0.0], 4)
    cs, _, u_dot = evaluate_contacts(block, x, [], [], u, Terrain.flat())
    assert cs.in_contact.all() and not cs.slipping.any()
    assert np.allclose(u_dot.reshape(-1, 3), [0.1, 0, 0])
    assert np.allclose(cs.force[:, 0], -0.1 * (K * 1e-4 + D * 0.1))


def test_out_of_contact_deformation_decays_with_rate_K_over_D():
    block = free_model(block_model()).replace(contact_body=np.zeros(4, np.int64),
                                              contact_points=block_model().contact_points,
                                              contact_sets={"base": np.arange(4)},
                                              contact=ContactParams(K=2e6, D=1000.0))
    x, _ = _block_state(block, 1.0)
    u0 = np.tile([3e-3, -1e-3, 0.0], 4)
    y0 = np.concatenate([x, u0])
    cs, _, u_dot = evaluate_contacts(block, x, [], [], u0, Terrain.flat())
    assert not cs.in_contact.any() and np.allclose(u_dot, -2000.0 * u0)
    sim = simulator.Simulator(block, h=1e-5, y0=y0, integrator="rk4")  # RK4: the exact decay to 1e-6
    sim.advance(1e-3, [])
    assert np.allclose(sim.y[13:], u0 * np.exp(-2.0), rtol=1e-6)


def _slide_on_incline(angle_deg, t_end=2.0):
    alpha = np.radians(angle_deg)
    block = block_model()
    n = np.array([np.sin(alpha), 0.0, np.cos(alpha)])
    x = np.r_[quat_from_axis_angle([0, 1, 0], alpha), n * 0.2, np.zeros(6)]
    sim = simulator.Simulator(block, Terrain.flat(n, 0.0), h=5e-4, y0=np.r_[x, np.zeros(12)])
    downhill = np.array([np.cos(alpha), 0.0, -np.sin(alpha)])
    speeds = []
    for _ in range(int(t_end / 0.01)):
        sim.advance(0.01, [])
        speeds.append(downhill @ (rq(sim.y[:4]).T @ sim.y[10:13]))
    return sim, downhill, np.array(speeds)


def test_block_sticks_below_the_friction_angle():
    sim, downhill, speeds = _slide_on_incline(30.0, t_end=5.0)  # tan 30° = 0.58 < μ
    settled = downhill @ sim.y[4:7]
    assert abs(settled) < 1e-2  # a few mm while landing, then a decaying elastic oscillation
    for _ in range(100):
        sim.advance(0.01, [])
    assert abs(downhill @ sim.y[4:7] - settled) < 1e-5 and abs(speeds[-1]) < 1e-3
    cs = sim.contacts()
    assert cs.in_contact.all() and not cs.slipping.any()


def test_block_slides_above_the_friction_angle():
    alpha = np.radians(45.0)
    sim, downhill, speeds = _slide_on_incline(45.0, t_end=3.0)  # tan 45° = 1 > μ
    t = 0.01 * np.arange(1, len(speeds) + 1)
    accel = np.polyfit(t[50:], speeds[50:], 1)[0]  # a fit averages the light normal bouncing
    assert accel == pytest.approx(9.81 * (np.sin(alpha) - MU * np.cos(alpha)), rel=0.01)
    assert sim.contacts().slipping.all()


def test_piecewise_terrain_uses_the_plane_under_each_point():
    step = Terrain.piecewise(((0, 0, 1), 0.0), [((5.0, np.inf, -np.inf, np.inf), (0, 0, 1), 0.2)])
    assert step.height(4.9, 0.0) == 0.0 and step.height(5.0, 0.0) == pytest.approx(0.2)
    block = block_model(size=(1.0, 0.6, 0.4))
    for x_pos, in_contact in ((6.0, True), (4.0, False)):
        x = np.r_[1.0, 0, 0, 0, x_pos, 0, 0.39, np.zeros(6)]
        cs, _, _ = evaluate_contacts(block, x, [], [], np.zeros(12), step)
        assert cs.in_contact.all() == in_contact and cs.in_contact.any() == in_contact


@pytest.mark.parametrize("normal, offset, message", [
    ((0, 0, 0), 0.0, "is zero"), ((0, 0, 2), 0.0, "not a unit vector"), ((0, np.nan, 1), 0.0, "finite"),
    ((0, 0, 1), np.inf, "offset must be finite"),
])
def test_bad_terrain_is_rejected(normal, offset, message):
    with pytest.raises(ValueError, match=message):
        Terrain.flat(normal, offset)


def test_non_unit_normal_can_be_normalised():
    n, rho = check_plane((0, 0, 2), 1.0, normalise=True)
    assert np.allclose(n, [0, 0, 1]) and rho == 0.5


#: each law with constants of its own units: a few mm of sinkage under the block, well damped
LAW_CONTACTS = {"hunt_crossley": ContactParams(K=1e6, D=1e4, mu=0.8, Kt=2e6, Dt=5e3),
                "kelvin_voigt": ContactParams(K=2e5, D=2000.0, mu=0.8, Kt=4e5, Dt=1e3, law="kelvin_voigt")}


def test_each_law_has_its_branch_in_the_kernel():
    """The dispatch by number (the packed law) reaches each law's own kernel."""
    for spec in contact_laws.LAWS.values():
        for delta, rate in ((-0.01, 0.3), (-2e-3, -0.1)):
            assert laws._normal_force(spec.number, delta, rate, 3e5, 700.0) == spec.kernel(delta, rate, 3e5, 700.0)
    assert list(contact_laws.LAWS)[0] == contact_laws.DEFAULT_LAW


@pytest.mark.parametrize("law", list(LAW_CONTACTS))
def test_kernel_matches_the_numpy_reference_law(law):
    """The compiled contact against ssmm_core.engine.reference.point_contact (written from the laws'
    equations) on a block tilted over a slope: free, sticking and slipping points."""
    contact = LAW_CONTACTS[law]
    block = block_model(contact=contact)
    n, _ = check_plane((0.2, -0.1, 1.0), 0.0, normalise=True)
    terrain = Terrain.flat(n, 0.0)
    rng = np.random.default_rng(26)
    states = set()
    for _ in range(40):
        q = quat_from_axis_angle(rng.normal(size=3), rng.uniform(0.0, 0.3))
        p, w, v = n * rng.uniform(0.17, 0.21), rng.normal(scale=0.5, size=3), rng.normal(scale=2.0, size=3)
        u = rng.normal(scale=2e-4, size=12)
        cs, _, u_dot = evaluate_contacts(block, np.r_[q, p, w, v], [], [], u, terrain)
        E = rq(q)
        for j, r in enumerate(block.contact_points):
            P, V = p + E.T @ r, E.T @ (v + np.cross(w, r))
            f, N, ud, state = reference.point_contact(contact, n, 0.0, P, V, u[3 * j:3 * j + 3])
            np.testing.assert_allclose(cs.force[j], f, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(u_dot[3 * j:3 * j + 3], ud, rtol=1e-9, atol=1e-9)
            assert cs.normal_force[j] == pytest.approx(N, rel=1e-9, abs=1e-9)
            assert (cs.in_contact[j], cs.slipping[j]) == (state > 0, state == 2)
            states.add(state)
    assert states == {0, 1, 2}


#: the static sinkage of one point carrying F under each law: N(d) = F at rest (d' = 0)
SINKAGE = {"hunt_crossley": lambda F, K: (F / K) ** (2.0 / 3.0),  # F = K d^1.5
           "kelvin_voigt": lambda F, K: F / K}  # F = K d


@pytest.mark.parametrize("law", list(LAW_CONTACTS))
def test_block_settles_at_the_static_sinkage_of_its_law(law):
    """Physics, independent of the kernel: a level block settles on its 4 corners, each
    carrying a quarter of the weight, at the depth the law's equation gives at rest."""
    contact = LAW_CONTACTS[law]
    block = block_model(contact=contact)
    weight = 100.0 * 9.81
    x = np.r_[1.0, 0, 0, 0, 0, 0, 0.2, np.zeros(6)]
    sim = simulator.Simulator(block, h=2e-4, y0=np.r_[x, np.zeros(12)])
    sim.advance(6.0, [])
    depth = 0.2 - sim.y[6]
    assert depth == pytest.approx(SINKAGE[law](weight / 4, contact.K), rel=1e-4)
    cs = sim.contacts()
    assert cs.normal_force == pytest.approx(np.full(4, weight / 4), rel=1e-4)


@pytest.mark.parametrize("law", list(contact_laws.LAWS))
def test_machine_at_rest_under_each_law_carries_its_weight(law):
    """The Cat 262C's static equilibrium under each law (its default constants): the wheel
    loads sum to the weight, the state is at rest (tangential deformations included) and each
    rim point's load is what its law gives at its depth."""
    spec = contact_laws.law(law)
    k = {c.key: c.default for c in spec.constants}
    model = cat262c(contact=ContactParams(k["K"], k["D"], 0.55, k["Kt"] or None, k["Dt"] or None, law))
    start = equilibrium.solve(model)
    assert start.found, start.message
    sim = simulator.Simulator(model, h=1e-3, y0=start.y)
    ydot = sim.derivative(np.r_[start.wheel_torques, start.arm_torques])
    assert np.abs(ydot).max() < 1e-6
    cs = sim.contacts(refresh=False)
    weight = model.total_mass * 9.81
    loads = [cs.set_normal_force(f"wheel[{w}]") for w in range(1, 5)]
    assert sum(loads) == pytest.approx(weight, rel=1e-6) and min(loads) > 0
    on = cs.in_contact
    depth = -cs.position[on, 2]
    np.testing.assert_allclose(depth, SINKAGE[law](cs.normal_force[on], model.contact.K), rtol=1e-6)
