"""The exact Jacobians on a heightfield (issue #36, ssmm_core.kernels.derivatives): the contact
law differentiated along the bilinear patch's moving normal. Each test says its kind."""
import math

import numpy as np
import pytest

from ssmm_core import Data, Simulator, derivative_jacobians
from ssmm_core.engine import heightfield as hf
from ssmm_core.engine import model as M
from ssmm_core.engine import reference, stability
from ssmm_core.engine.contact import Terrain
from ssmm_core.kernels import derivatives as kd
from ssmm_core.kernels.contact import surface_slope
from test_derivatives import FD_STEP, _assert_close, _fd_steps, _random_smooth_state


def _rough():
    """A class E road with independent tracks (its cells twisted: the normal moves along x and
    y) under the whole machine."""
    return Terrain.flat().with_heightfield(hf.iso8608_heightfield("E", 8.0, 5.0, 0.1, seed=4, tracks="independent"))


def _tangent_plane(grid, x, y):
    """(n, rho) of the numpy bilinear patch's tangent plane at (x, y), from its central
    differences (an independent reference)."""
    e = 1e-6
    gx = (grid.height(x + e, y) - grid.height(x - e, y)) / (2 * e)
    gy = (grid.height(x, y + e) - grid.height(x, y - e)) / (2 * e)
    n = np.array([-gx, -gy, 1.0]) / math.sqrt(1.0 + gx * gx + gy * gy)
    return n, float(n @ [x, y, grid.height(x, y)])


@pytest.mark.parametrize("want", [1, 2])
def test_point_jacobian_on_a_patch_equals_differences_of_the_numpy_reference(want):
    """Physics, independent: one point's closed-form Jacobian under a twisted bilinear patch
    equals central differences of ``reference.point_contact`` under the numpy patch's tangent
    plane at the moved point (so the normal moves with P), sticking and sliding."""
    contact = M.cat262c().contact
    grid = hf.Heightfield(np.array([[0.0, 0.05], [0.08, -0.04]]), 0.5, (0.0, 0.0))
    terrain = Terrain.flat().with_heightfield(grid)
    rng = np.random.default_rng(5)
    speed, u_size = {1: (0.01, 1e-4), 2: (1.0, 3e-3)}[want]
    for _ in range(20):
        x, y = rng.uniform(0.1, 0.4, 2)
        n, rho = _tangent_plane(grid, x, y)
        P = np.array([x, y, grid.height(x, y) - 0.01 / n[2]])
        V, u = rng.normal(scale=speed, size=3) - 0.001 * n, rng.normal(scale=u_size, size=3)
        if reference.point_contact(contact, n, rho, P, V, u)[3] == want:
            break
    surf = np.empty(10)
    surface_slope(terrain.kernel_terrain, P[0], P[1], surf)
    J, fx = np.zeros((6, 9)), np.zeros((4, 9))
    state = kd._point_jacobian(0, contact.K, contact.D, contact.mu, contact.Kt, contact.Dt,
                               surf[:4], surf[4:], P, V, u, J, fx)
    assert state == want

    def out(z):
        n, rho = _tangent_plane(grid, z[0], z[1])
        F, _, u_dot, _ = reference.point_contact(contact, n, rho, z[:3], z[3:6], z[6:])
        return np.r_[F, u_dot]

    z = np.r_[P, V, u]
    J_fd = np.zeros((6, 9))
    for k in range(9):
        h = 1e-5 if k < 3 else 1e-7 * max(abs(z[k]), 1e-3)
        e = np.zeros(9)
        e[k] = h
        J_fd[:, k] = (out(z + e) - out(z - e)) / (2 * h)
    assert np.abs(J - J_fd).max() <= 1e-5 * np.abs(J).max()
    assert np.abs(J[:, :3] - kd_plane_jacobian(contact, surf[:4], P, V, u)[:, :3]).max() > 1e-3 * np.abs(J).max()


def kd_plane_jacobian(contact, plane, P, V, u):
    """The Jacobian with the plane held (the planes' path), to show the normal's motion counts."""
    J, fx = np.zeros((6, 9)), np.zeros((4, 9))
    kd.point_jacobian(0, contact.K, contact.D, contact.mu, contact.Kt, contact.Dt, np.array(plane), P, V, u, J, fx)
    return J


def test_jacobians_on_a_rough_heightfield_equal_central_differences():
    """Physics, independent: A and B on an ISO 8608 class E heightfield equal central finite
    differences of Simulator.derivative (every point's branch unchanged) to 1e-6 relative, as
    on the planes (tests/test_derivatives.py), at a state near the start on the road."""
    model = M.cat262c(n_contact_points=16)
    terrain = _rough()
    start = stability.start(model, terrain)
    sim = Simulator(model, terrain, 1e-3, start.y)
    sim.advance(0.2, np.r_[start.wheel_torques, start.arm_torques])
    y, tau, (A_fd, B_fd, states) = _random_smooth_state(sim, np.random.default_rng(36))
    assert (states > 0).sum() > 4
    A, B = derivative_jacobians(model, Data(model), y, tau, terrain)
    ydot = sim.derivative(tau, y)
    _assert_close(model, A, A_fd, _fd_steps(model, y)[None, :], ydot, "heightfield A")
    _assert_close(model, B, B_fd, FD_STEP * np.maximum(1.0, np.abs(tau))[None, :], ydot, "heightfield B")
