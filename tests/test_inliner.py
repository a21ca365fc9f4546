"""numba's inliner with the scope copied once (:mod:`ssmm_core.kernels.inliner`).

Kinds of check: the first is behaviour (the fix is active under the pinned numba, or the plant's
first compile silently takes longer again); the second compares with an independent reference,
numba's own inliner: the same kernels compiled both ways must be the same machine code.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from ssmm_core.kernels import inliner

# compiles the Model/Data ABA (the kinematics and the block ABA inlined, with their helpers)
# into an empty cache and prints each compiled function's assembly digest
_COMPILE = r"""
import gc, hashlib, json
import numpy as np
import numba
import ssmm_core
from ssmm_core.kernels import inliner
model = ssmm_core.load_machine()
data = ssmm_core.Data(model)
x = np.r_[1.0, 0, 0, 0, 0, 0, 1.0, np.zeros(6)]
nj = model.n_joints
ssmm_core.aba(model, data, x, np.zeros(nj), np.zeros(nj), np.ones(nj))
asm = {}
for d in gc.get_objects():
    if isinstance(d, numba.core.registry.CPUDispatcher) and d.signatures:
        for sig, text in d.inspect_asm().items():
            asm[d.py_func.__qualname__ + str(sig)] = hashlib.sha1(text.encode()).hexdigest()
print(json.dumps({"installed": inliner.installed(), "asm": asm}))
"""


def _compile(tmp_path, name, inliner_env):
    """The compile's process (started), in an empty cache of its own."""
    cache = tmp_path / name
    cache.mkdir()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "SSMM_NUMBA_INLINER": inliner_env}
    return subprocess.Popen([sys.executable, "-c", _COMPILE], stdout=subprocess.PIPE, text=True, env=env)


def _result(process):
    out, _ = process.communicate()
    assert process.returncode == 0
    return json.loads(out.splitlines()[-1])


def test_the_fix_is_installed_under_the_pinned_numba():
    assert inliner.installed()


@pytest.mark.slow
def test_the_same_machine_code_as_numba_s_own_inliner(tmp_path):
    both = _compile(tmp_path, "ours", ""), _compile(tmp_path, "numba", "numba")  # side by side
    ours, numbas = map(_result, both)
    assert ours["installed"] and not numbas["installed"]
    assert any(name.startswith("aba_blocks") for name in ours["asm"]), sorted(ours["asm"])
    assert ours["asm"] == numbas["asm"]
