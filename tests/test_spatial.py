"""Spatial algebra identities (thesis table 2.1, 2.4) and quaternion conventions (eq. 2.4)."""
import numpy as np
import pytest

from ssmm_core.engine import spatial as sp


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def random_X(rng):
    E = sp.rq(sp.quat_from_axis_angle(rng.normal(size=3), rng.uniform(0, np.pi)))
    return sp.plux(E, rng.normal(size=3))


def test_skew_is_cross_product(rng):
    a, b = rng.normal(size=(2, 3))
    assert np.allclose(sp.skew(a) @ b, np.cross(a, b))


def test_cross_product_table_2_1(rng):
    u, v, f = rng.normal(size=(3, 6))
    X = random_X(rng)
    assert np.allclose(sp.crf(v), -sp.crm(v).T)
    assert np.allclose(sp.crm(u) @ v, -sp.crm(v) @ u)
    assert np.allclose(sp.crm(X @ v), X @ sp.crm(v) @ np.linalg.inv(X))
    Xf = sp.force_transform(X)
    assert np.allclose(sp.crf(X @ v), Xf @ sp.crf(v) @ np.linalg.inv(Xf))
    # (u × v) · f = -v · (u ×* f)
    assert np.isclose((sp.crm(u) @ v) @ f, -(v @ (sp.crf(u) @ f)))


def test_transform_table_2_4(rng):
    X = random_X(rng)
    assert np.allclose(sp.inv_motion(X) @ X, np.eye(6))
    assert np.allclose(sp.force_transform(X), np.linalg.inv(X).T)
    assert np.allclose(sp.inv_force(X), X.T)
    E, r = sp.plux_parts(X)
    assert np.allclose(sp.plux(E, r), X)
    # power is invariant: (X v) · (X* f) = v · f
    v, f = rng.normal(size=(2, 6))
    assert np.isclose((X @ v) @ (sp.force_transform(X) @ f), v @ f)


def test_rotations_match_thesis_matrices():
    t = 0.3
    c, s = np.cos(t), np.sin(t)
    assert np.allclose(sp.roty(t)[:3, :3], [[c, 0, -s], [0, 1, 0], [s, 0, c]])
    assert np.allclose(sp.rotz(t)[:3, :3], [[c, s, 0], [-s, c, 0], [0, 0, 1]])
    assert np.allclose(sp.rotx(t)[:3, :3], [[1, 0, 0], [0, c, s], [0, -s, c]])
    for axis, rot in zip(np.eye(3), (sp.rotx, sp.roty, sp.rotz)):
        assert np.allclose(sp.rq(sp.quat_from_axis_angle(axis, t)), rot(t)[:3, :3])


def test_xlt_matches_thesis_eq_2_7():
    r = np.array([1.0, -0.7375, -0.5])
    q = 0.4
    # the matrix printed as eq. 2.7 is X_J X_T = roty(q) xlt(r) (eq. 2.1; the text of eq. 2.6
    # writes the factors the other way round)
    X = sp.roty(q) @ sp.xlt(r)
    c, s = np.cos(q), np.sin(q)
    assert np.allclose(X[3, :3], [-s * r[1], c * r[2] + s * r[0], -c * r[1]])
    assert np.allclose(X[4, :3], [-r[2], 0.0, r[0]])
    assert np.allclose(X[5, :3], [c * r[1], s * r[2] - c * r[0], -s * r[1]])


def test_rq_orthonormal_and_quat_rate(rng):
    p = rng.normal(size=4)
    p /= np.linalg.norm(p)
    E = sp.rq(p)
    assert np.allclose(E @ E.T, np.eye(3)) and np.isclose(np.linalg.det(E), 1.0)
    # dE/dt = -ω× E for body-frame ω (E maps world to body)
    w, dt = rng.normal(size=3), 1e-7
    Edot = (sp.rq(p + dt * sp.quat_rate(p, w)) - sp.rq(p - dt * sp.quat_rate(p, w))) / (2 * dt)
    assert np.allclose(Edot, -sp.skew(w) @ E, atol=1e-6)


def test_quat_rate_stabilises_norm(rng):
    p = 1.01 * np.array([1.0, 0, 0, 0])
    pd = sp.quat_rate(p, np.array([0.0, 0.0, 2.0]))
    assert pd @ p < 0  # pulls |p| back towards 1


def test_mcI_is_momentum_of_a_point_mass(rng):
    m, c = 3.0, rng.normal(size=3)
    v = rng.normal(size=6)
    h = sp.mcI(m, c, np.zeros((3, 3))) @ v
    vel_c = v[3:] + np.cross(v[:3], c)
    assert np.allclose(h[3:], m * vel_c)
    assert np.allclose(h[:3], np.cross(c, m * vel_c))


def test_rpy_round_trip():
    from ssmm_core.engine.model import _quat_from_rpy
    rpy = np.array([0.1, -0.2, 0.3])
    assert np.allclose(sp.rpy_from_E(sp.rq(_quat_from_rpy(rpy))), rpy)
