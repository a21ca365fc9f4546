"""The base's bounce on a heaving heightfield against the linear model (issue #36): the machine
stands on a sinusoidal ground wave under both tracks, the whole grid heaves by a small
sinusoid, and the base's vertical amplitude near the bounce frequency equals the linear model
of the exact Jacobians on that heightfield (docs/linear-models.md) within 10 %."""
import numpy as np
import pytest

from ssmm_core import Data, Simulator, derivative_jacobians
from ssmm_core.engine import heightfield as hf
from ssmm_core.engine import model as M
from ssmm_core.engine import stability
from ssmm_core.engine.contact import Terrain

pytestmark = pytest.mark.slow

#: the ground wave (m: amplitude, wavelength along x) under both tracks, and the heave's
#: amplitude (m): small, so the response (a few tenths of a mm) stays in the linear range
WAVE, WAVELENGTH, HEAVE = 0.02, 1.5, 2e-4
CELL, STEP, SECONDS, FIT = 0.05, 1e-3, 3.0, 2.0  # m; s: the step, the run, its last part fitted


def _wavy():
    """The ground z = WAVE sin(2 pi x / WAVELENGTH), the same at every y, over a plane far below."""
    xs, ys = np.arange(-3.0, 3.0 + CELL / 2, CELL), np.arange(-2.5, 2.5 + CELL / 2, CELL)
    grid = hf.Heightfield(np.tile(WAVE * np.sin(2 * np.pi * xs / WAVELENGTH), (len(ys), 1)), CELL, (xs[0], ys[0]))
    return Terrain.flat(offset=-1.0).with_heightfield(grid), grid


def _heaved(terrain, grid, dz):
    """``terrain`` with every grid height (and block maximum) raised by dz (m)."""
    rows = terrain.grid.copy()
    data = rows[1:].reshape(-1)
    data[:grid.heights.size + grid.block_maxima().size] += dz
    return Terrain(terrain.planes, rows)


def test_bounce_on_a_heaving_heightfield_agrees_with_the_linear_model():
    """Physics, independent (the nonlinear time-domain run against the frequency response of
    the linearisation): at rest on the wave, the linear model ydot = A y - A e_z z_g (a heave of
    the ground is the machine's move down: the terrain is the same under a shift in z) gives
    the base height's response |H(f)|; it peaks at the bounce (between 3 and 8 Hz, amplified:
    the test could fail); the simulated steady amplitude at 0.85, 1 and 1.15 times that
    frequency equals |H| within 10 %."""
    model = M.cat262c(n_contact_points=32)
    terrain, grid = _wavy()
    start = stability.start(model, terrain)
    tau = np.r_[start.wheel_torques, start.arm_torques]
    sim = Simulator(model, terrain, STEP, start.y)
    sim.advance(2.0, tau)  # settled
    y0 = sim.y.copy()
    A = derivative_jacobians(model, Data(model), y0, tau, terrain)[0].copy()
    n = len(y0)
    gain = lambda f: abs(np.linalg.solve(2j * np.pi * f * np.eye(n) - A, -A[:, 6])[6])
    freqs = np.arange(2.0, 10.0, 0.05)
    bounce = freqs[int(np.argmax([gain(f) for f in freqs]))]
    assert 3.0 < bounce < 8.0 and gain(bounce) > 2.0
    steps = int(round(SECONDS / STEP))
    t = np.arange(1, steps + 1) * STEP
    late = t > SECONDS - FIT
    for f in (0.85 * bounce, bounce, 1.15 * bounce):
        run = Simulator(model, terrain, STEP, y0)
        z = np.empty(steps)
        for k in range(steps):
            run.set_terrain(_heaved(terrain, grid, HEAVE * np.sin(2 * np.pi * f * k * STEP)))
            run.advance(STEP, tau)
            z[k] = run.y[6] - y0[6]
        fit = np.c_[np.sin(2 * np.pi * f * t[late]), np.cos(2 * np.pi * f * t[late]), np.ones(late.sum())]
        c = np.linalg.lstsq(fit, z[late], rcond=None)[0]
        amplitude = np.hypot(c[0], c[1]) / HEAVE
        assert amplitude == pytest.approx(gain(f), rel=0.10), f
