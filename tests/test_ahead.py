"""Kernel parts compiled ahead in another process (issue 37: the first result sooner).

``ssmm build`` compiles the plant's ABA, the guard's energy, the contact record and the outputs'
readings in its shared worker while the plant's own worker compiles the rest (``ssmm_core.kernels.ahead``, ``harness.fmu.compiles``).
Behaviour checks: a part compiled ahead has the argument types its callers compile it with
(the later process loads it: numba's compile events name it nowhere), and the callers
compiled on a part loaded from the cache give the results of callers compiled in one
process, bit for bit (a check that could fail if the cached part were linked otherwise, e.g.
as object code without its bitcode for inlining).
"""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from harness.fmu import compiles
from ssmm_core.kernels import ahead

_AHEAD = "from ssmm_core.kernels import ahead; ahead.compile_ahead(list(ahead.PARTS))"

#: a Simulator's steps, the plant outputs and their contact record, with numba's compiles named
_STEPS = r"""
import json, sys
import numpy as np
from numba.core import event
compiled = []

class Listener(event.Listener):
    def on_start(self, ev):
        compiled.append(ev.data["dispatcher"].py_func.__name__)

    def on_end(self, ev):
        pass

event.register("numba:compile", Listener())
from ssmm_core import Simulator, kernels
from ssmm_core.components.plant import PlantOutputs
from ssmm_core.engine.model import cat262c

sim = Simulator(cat262c(), h=1e-3)
for k in range(50):
    sim.advance(0.01, np.array([900.0, 900.0, 700.0, 700.0, 20.0]))
kernels.remember_contact(*sim.native_buffers(), sim.terrain.kernel_terrain, sim.y, sim.packed.ydot)
outputs = PlantOutputs(sim, imu_position=(0.3, -0.2, 0.5)).values()
json.dump({"compiled": compiled, "y": sim.y.tolist(), "outputs": outputs.tolist()}, sys.stdout)
"""


def _run(code, cache):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, encoding="utf-8",
                         timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    return run.stdout


@pytest.mark.slow
def test_parts_compiled_ahead_are_loaded_and_give_the_same_steps(tmp_path):
    """Behaviour: after the parts are compiled ahead into an empty cache, a process stepping a
    Simulator, recording its contact and reading the plant outputs compiles none of them, and
    ends in the state and outputs of a process that compiled everything itself, bit for bit."""
    _run(_AHEAD, tmp_path / "ahead")
    after = json.loads(_run(_STEPS, tmp_path / "ahead"))
    alone = json.loads(_run(_STEPS, tmp_path / "alone"))
    assert set(ahead.PARTS) <= set(alone["compiled"])  # the check sees these compiles where they happen
    assert not set(ahead.PARTS) & set(after["compiled"]), after["compiled"]
    assert np.array_equal(after["y"], alone["y"])
    assert np.array_equal(after["outputs"], alone["outputs"])


def test_an_unknown_part_is_refused_with_the_known_ones():
    with pytest.raises(KeyError, match="aba_blocked_contracted"):
        ahead.compile_ahead(["aba"])


def test_a_manifest_naming_parts_gets_a_second_job(tmp_path):
    """The plant's manifest names its parts: its first instantiation, then the parts' job (the
    second job, which :class:`compiles.Compiles` sends to another worker)."""
    manifest = {"digest": "d", compiles.AHEAD: ["remember_contact"]}
    first, parts = compiles.jobs(tmp_path, manifest)
    assert first["kind"] == "instantiate" and parts == {"fmu": str(tmp_path), "digest": "d", "kind": "ahead",
                                                        "parts": ["remember_contact"]}
    assert [j["kind"] for j in compiles.jobs(tmp_path, {"digest": "d"})] == ["instantiate"]
