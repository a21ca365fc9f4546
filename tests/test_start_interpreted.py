"""The start solve without numba's compile (issue 37: a first run's CPU).

``ssmm_core.engine.equilibrium`` runs a process's first kernel calls through the kernels'
Python functions (``kernels.INTERPRETED``, :func:`ssmm_core.kernels.buffers.interpreted`), the
later ones compiled. Behaviour checks: the start of a run compiles nothing (numba's compile
events, in a process with an empty cache), and the interpreted and the compiled kernels give
the same start bit for bit on every kind of ground (the same operations in the same order:
a check that could fail if numba compiled an operation otherwise than the interpreter runs it,
e.g. a contracted multiply-add or another libm).
"""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from ssmm_core import kernels
from ssmm_core.engine import equilibrium, stability
from ssmm_core.engine.contact import Terrain
from ssmm_core.engine.heightfield import iso8608_heightfield
from ssmm_core.engine.model import cat262c

MODEL = cat262c()


def _tilted(theta_deg, across=False) -> Terrain:
    t = math.radians(theta_deg)
    return Terrain.flat([0.0, -math.sin(t), math.cos(t)] if across else [-math.sin(t), 0.0, math.cos(t)])


#: grounds of every kind the start meets: planes, regions, a heightfield, beyond the limits
GROUNDS = {
    "flat": lambda: Terrain.flat(),
    "10 deg": lambda: _tilted(10.0),
    "20 deg across": lambda: _tilted(20.0, across=True),
    "rear step": lambda: Terrain.piecewise(((0, 0, 1), 0.0), [((-5.0, 0.4, -5.0, 5.0), (0, 0, 1), 0.05)]),
    "ISO 8608 road": lambda: Terrain.flat().with_heightfield(iso8608_heightfield("C", 8.0, 4.0, 0.05, seed=3)),
    "beyond friction (40 deg)": lambda: _tilted(40.0),
}


def _start(terrain, interpreted_calls, monkeypatch):
    monkeypatch.setattr(equilibrium, "INTERPRETED_CALLS", interpreted_calls)
    monkeypatch.setattr(equilibrium, "_calls", 0)
    return stability.start(MODEL, terrain, (0.3, -0.2), 0.4)


@pytest.mark.parametrize("ground", [pytest.param(g, marks=pytest.mark.slow) if g.startswith("beyond") else g
                                    for g in GROUNDS])  # beyond the limits: ~50 s, all its solves interpreted
def test_the_interpreted_start_is_the_compiled_one_bit_for_bit(ground, monkeypatch):
    """Behaviour: the start (state, holding torques, loads, message) through the interpreted
    kernels equals the one through the compiled kernels exactly."""
    terrain = GROUNDS[ground]()
    a = _start(terrain, 10**9, monkeypatch)
    assert equilibrium._calls > 0
    b = _start(terrain, 0, monkeypatch)
    assert np.array_equal(a.y, b.y), np.abs(a.y - b.y).max()
    assert np.array_equal(a.wheel_torques, b.wheel_torques) and np.array_equal(a.arm_torques, b.arm_torques)
    assert np.array_equal(a.wheel_loads, b.wheel_loads) and a.message == b.message


@pytest.mark.slow  # ~25 s with empty caches: every data entry compiled for the comparison
def test_the_data_entries_interpreted_are_the_compiled_ones():
    """Behaviour: every interpreted data entry writes what the compiled one writes (the ABA and
    CRBA too, which the start does not call), at a random state in contact with the ground,
    on planes, then a heightfield, then planes again (each terrain type its implementation)."""
    from ssmm_core.engine.dynamics import Data

    rng = np.random.default_rng(5)
    nj, nc = MODEL.n_joints, MODEL.n_contact_points
    x = np.r_[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.88, rng.normal(0.0, 0.3, 6)]
    q, qd, tau = MODEL.q0 + rng.normal(0.0, 0.2, nj), rng.normal(0.0, 1.0, nj), rng.normal(0.0, 100.0, nj)
    u = rng.normal(0.0, 1e-3, 3 * nc)
    road = Terrain.flat().with_heightfield(iso8608_heightfield("C", 8.0, 4.0, 0.05, seed=3))
    for terrain in (Terrain.flat().kernel_terrain, road.kernel_terrain, Terrain.flat(offset=0.01).kernel_terrain):
        out = []
        for entries in (kernels.INTERPRETED, kernels):
            d = Data(MODEL)
            assert entries.contact_data(d.fb, d.ib, terrain, x, q, qd, u, d.u_dot)
            fext = d.work.fext.copy()
            assert entries.aba_data(d.fb, d.ib, x, q, qd, tau, fext, d.out)
            assert entries.rnea_data(d.fb, d.ib, x, q, qd, d.out[:6].copy(), d.out[6:].copy(), fext, d.id_out)
            entries.crba_data(d.fb, d.ib, q, d.M)
            out.append([fext, d.u_dot.copy(), d.work.cp_force.copy(), d.out.copy(), d.id_out.copy(), d.M.copy()])
        assert np.count_nonzero(out[0][2]) > 0  # some points carry a force
        for a, b in zip(*out):
            assert np.array_equal(a, b)


_COUNTED_START = r"""
import json, sys
from numba.core import event
compiled = []

class Listener(event.Listener):
    def on_start(self, ev):
        f = ev.data["dispatcher"].py_func
        compiled.append(f"{f.__module__}.{f.__qualname__}")

    def on_end(self, ev):
        pass

event.register("numba:compile", Listener())
from ssmm_core.components import plant
from ssmm_core.parsers import machine as machines

m = machines.load(None)
p = plant.parameters_from_values({}, m.model)
runs = m.plant_machine({})
level = plant.terrain_from_inputs((0.0, 0.0, 1.0), 0.0)
y, start = plant.initial_conditions(p, plant.build_model(p, runs), runs, level)
json.dump({"compiled": compiled, "found": start.found}, sys.stdout)
"""


def test_a_runs_start_compiles_nothing(tmp_path):
    """Behaviour: the plant's start solve (its initialisation's, with the machine file's
    defaults) in a process with an empty numba cache compiles no function (numba's compile
    events): every kernel it calls runs interpreted."""
    import os

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    run = subprocess.run([sys.executable, "-c", _COUNTED_START], env=env, capture_output=True, text=True,
                         encoding="utf-8", timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    result = json.loads(run.stdout)
    assert result["found"] and result["compiled"] == [], result["compiled"]
