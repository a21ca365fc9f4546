"""The kinematic tree and the Cat 262C (table 3.1, appendix A.3, docs/conventions.md reference facts)."""
import numpy as np
import pytest

from ssmm_core.engine import model as M


def test_cat262c_masses(cat):
    wheel = np.pi * 0.45**2 * 0.25 * 300
    assert cat.inertia[1][3, 3] == pytest.approx(wheel) and wheel == pytest.approx(47.7, abs=0.05)
    assert cat.total_mass == pytest.approx(3613.8, abs=0.1)
    assert cat.total_mass * 9.81 == pytest.approx(35451.4, abs=1.0)


def test_cat262c_tree(cat):
    assert cat.parent.tolist() == [-1, 0, 0, 0, 0, 0]
    assert cat.joint_type == ("floating", "Ry", "Ry", "Ry", "Ry", "Ry")
    # wheel joint locations (A.3:189-192)
    r = [M.spatial.plux_parts(X)[1] for X in cat.Xtree[1:5]]
    assert np.allclose(r, [[1, -0.7375, -0.5], [-0.2, -0.7375, -0.5], [1, 0.7375, -0.5], [-0.2, 0.7375, -0.5]])
    # arm joint: roty(15°) xlt([-1.2, 0, 0.6])
    E, r6 = M.spatial.plux_parts(cat.Xtree[5])
    assert np.allclose(r6, [-1.2, 0, 0.6]) and np.allclose(E, M.spatial.roty(np.radians(15))[:3, :3])
    # arm inertia about its joint: m l^2 / 3 + m σ^2 / 4 about y (cylinder, COM at l/2)
    assert cat.inertia[5][1, 1] == pytest.approx(1034 * 3.3**2 / 3 + 1034 * 0.15**2 / 4)
    assert cat.x0.tolist() == [1, 0, 0, 0, 0, 0, 0.95, 0, 0, 0, 0, 0, 0]
    assert cat.q0[4] == pytest.approx(np.radians(-30))


@pytest.mark.parametrize("ncp", [3, 32, 64, 128])
def test_contact_points(ncp):
    m = M.cat262c(n_contact_points=ncp)
    assert m.n_contact_points == 8 + 4 * (ncp + 1) + 1
    rim = m.contact_points[m.contact_sets["wheel[1]"]]
    assert np.allclose(np.linalg.norm(rim[:-1, [0, 2]], axis=1), 0.45) and np.allclose(rim[-1], 0)
    assert np.allclose(rim[:-1, 1], 0.0)  # mid-plane (default); thesis-script: +w/2 (test_fidelity)
    tip = m.contact_sets["arm_tip"]
    assert m.contact_body[tip].tolist() == [5] and np.allclose(m.contact_points[tip], [[3.3, 0, 0]])
    base = m.contact_points[m.contact_sets["base"]]
    assert sorted(set(base[:, 0])) == [-1.2, 1.8] and sorted(set(base[:, 2])) == [-0.6, 0.6]


def test_load_is_a_point_mass_at_the_tip(cat):
    loaded = M.cat262c(load_mass=400.0)
    dI = loaded.inertia[5] - cat.inertia[5]
    assert np.allclose(dI, M.spatial.mcI(400.0, [3.3, 0, 0], np.zeros((3, 3))))
    assert loaded.total_mass == pytest.approx(cat.total_mass + 400)


def test_three_link_machine_is_a_chain(three_link):
    assert three_link.parent.tolist() == [-1, 0, 0, 0, 0, 0, 5, 6]
    assert three_link.n_joints == 7 and three_link.arm_bodies == (5, 6, 7)
    assert three_link.total_mass == pytest.approx(3613.8 + 400, abs=0.1)


def test_model_is_immutable(cat):
    with pytest.raises(ValueError):
        cat.inertia[0, 0, 0] = 1.0
    with pytest.raises(AttributeError):
        cat.name = "x"


@pytest.mark.parametrize("kwargs, message", [
    (dict(n_contact_points=2), "n_contact_points"),
    (dict(n_contact_points=10.5), "n_contact_points"),
    (dict(load_mass=-1.0), "load_mass"),
    (dict(load_mass=float("nan")), "load_mass"),
    (dict(wheel_friction=-3.0), "joint_friction"),
])
def test_bad_machine_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        M.cat262c(**kwargs)


@pytest.mark.parametrize("kwargs, message", [
    (dict(K=-1.0), "K"), (dict(D=0.0), "D"), (dict(mu=-0.1), "mu"), (dict(Kt=float("inf")), "Kt"),
])
def test_bad_contact_parameters(kwargs, message):
    with pytest.raises(ValueError, match=message):
        M.ContactParams(**kwargs)


def test_validation_of_the_tree(cat):
    with pytest.raises(ValueError, match="parents must be numbered before"):
        cat.replace(parent=np.array([-1, 0, 0, 0, 0, 5]))
    bad = cat.inertia.copy()
    bad[2, 3:, 3:] *= -1
    with pytest.raises(ValueError, match="mass of body 2"):
        cat.replace(inertia=bad)
    bad = cat.inertia.copy()
    bad[3, :3, :3] = np.diag([1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="not positive definite"):
        cat.replace(inertia=bad)
    with pytest.raises(ValueError, match="joint_type"):
        cat.replace(joint_type=("floating", "Ry", "Ry", "Ry", "Ry", "Rq"))


def test_bad_parameter_file_value():
    params = M.load_parameters()
    params["base"]["mass"] = -5.0
    with pytest.raises(ValueError, match="base.mass"):
        M.from_parameters(params)
