"""The plant's internal-step limit, computed for each integrator from the machine's contact
modes (ssmm_core.engine.simulator.step_limit) and refused beyond it with the limit in the message."""
import re

import numpy as np
import pytest

from ssmm_core.engine import model as M
from ssmm_core.engine import simulator as S

#: the real stability interval of classical RK4, |1 + z + z^2/2 + z^3/6 + z^4/24| <= 1 for
#: z in [-2.78529..., 0] (Hairer & Wanner, Solving ODEs II, section IV.2)
RK4_REAL_BOUND = 2.785293563405282


@pytest.mark.parametrize("integrator, bound", [("euler", 2.0), ("rk4", RK4_REAL_BOUND)])
def test_relaxation_limit_is_the_integrators_stability_interval(integrator, bound):
    """Physics: on a decaying mode u' = -r u the computed limit is the textbook boundary of each
    integrator's real stability interval (explicit Euler 2 / r, RK4 2.785 / r)."""
    rate = 400.0
    assert S._mode_limit(integrator, np.array([[-rate]])) == pytest.approx(bound / rate, rel=1e-9)


def test_semi_implicit_euler_limit_on_an_undamped_oscillator():
    """Physics: semi-implicit (symplectic) Euler keeps x'' = -w^2 x bounded exactly for h w <= 2."""
    w = 50.0
    assert S._mode_limit("euler", np.array([[0.0, 1.0], [-w * w, 0.0]])) == pytest.approx(2.0 / w, rel=1e-6)


def test_a_step_just_above_the_computed_limit_grows_the_linear_mode():
    """Physics: the limit is where the integrator's step map starts to amplify the mode: just
    below it a perturbation decays or stays bounded over many steps, just above it grows."""
    A = np.array([[0.0, 1.0], [-1.0e4, -20.0]])
    for integrator in ("euler", "rk4"):
        h = S._mode_limit(integrator, A)
        for factor, grows in ((0.99, False), (1.01, True)):
            x = np.array([1.0, 0.0])
            step = S._one_step(integrator, A, factor * h)
            for _ in range(300):
                x = step @ x
            assert (np.linalg.norm(x) > 10.0) == grows, (integrator, factor)


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_simulator_refuses_a_step_beyond_the_limit_with_the_limit(integrator):
    """Behaviour: a Simulator is built at the computed limit and refused just above it, with a
    one-line message naming the integrator and giving the limit."""
    model = M.cat262c()
    limit, mode = S.step_limit(model, integrator)
    assert limit == pytest.approx(S.STABILITY_MARGIN * S._mode_limit(integrator, np.array([[-400.0]])))
    S.Simulator(model, h=limit, integrator=integrator)
    with pytest.raises(ValueError) as info:
        S.Simulator(model, h=1.05 * limit, integrator=integrator)
    message = str(info.value)
    assert "\n" not in message and integrator in message and "Kt/Dt" in message
    shown = float(re.search(r"use h <= ([0-9.e-]+) s", message).group(1))
    assert shown == pytest.approx(limit, rel=1e-2)


def test_limit_follows_the_machine():
    """Behaviour: the limit is the machine's: a ground relaxing 10 times faster (Dt / 10) has a
    10 times shorter limit; RK4's is longer than Euler's (a wider real stability interval); a
    stiffer ground makes the wheel's bounce faster."""
    soft, fast = M.cat262c(), M.cat262c(contact=M.ContactParams(K=1e6, D=5000.0, Kt=2e6, Dt=500.0))
    assert S.step_limit(fast, "euler")[0] == pytest.approx(S.step_limit(soft, "euler")[0] / 10, rel=1e-6)
    assert S.step_limit(soft, "rk4")[0] > S.step_limit(soft, "euler")[0]
    bounce = {K: S._mode_limit("euler", S.contact_modes(M.cat262c(contact=M.ContactParams(K=K, D=1000.0)))[1][1])
              for K in (1e6, 1e8)}
    assert bounce[1e8] < bounce[1e6]
