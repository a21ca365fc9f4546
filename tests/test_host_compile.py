"""Where a first run's compile goes: the host's compiled code compiled in a build's worker
while the plant's compile runs (``harness.cosim.warm``, ``harness.fmu.compiles.call_job``), and the build's compiles started longest first
(``harness.fmu.build``). Behaviour checks of the mechanism (which process compiles what, what a
later process finds in numba's cache), not of the physics, which the compiled code is the same for.
The plant's first instantiation is compiled with its start given (the start solve compiles
nothing: tests/test_start_interpreted.py); tests/test_fmu_anywhere.py checks that an FMU
instantiation with the default start after the build compiles nothing.
"""
import json
import os
import subprocess
import sys

import pytest

from fmu_helpers import fmu_dir, fmus  # noqa: F401 (fixtures)
from harness.cosim import experiment, warm
from harness.fmu import build, compiles


def test_a_call_job_runs_in_a_compile_worker(tmp_path):
    """A :func:`compiles.call_job` runs its function in the worker (no FMU: no core folder); a
    failure comes back as a CompileError with the function's error."""
    source, copy = tmp_path / "source.txt", tmp_path / "copy.txt"
    source.write_text("compiled", encoding="utf-8")
    seconds, core = compiles.run([compiles.call_job("shutil", "copyfile", [str(source), str(copy)])])
    assert core is None and seconds >= 0.0 and copy.read_text(encoding="utf-8") == "compiled"
    with pytest.raises(compiles.CompileError, match="math domain error"):
        compiles.run([compiles.call_job("math", "sqrt", [-1.0])])


def test_a_run_s_build_compiles_the_host_code_in_its_workers(monkeypatch, tmp_path):
    """``ssmm run`` (:func:`experiment.ensure_fmus`) hands the host's compile to the build, after
    the FMUs' jobs, for the run's machine."""
    seen = {}
    monkeypatch.setattr(build, "build_all", lambda out, **kw: seen.update(kw))
    experiment.ensure_fmus(tmp_path / "fmus", rebuild=True, machine="cat262c")
    assert seen["also"] == [warm.host_code_call("cat262c")]
    assert seen["also"][0]["call"][:2] == ["harness.cosim.warm", "compile_host_code"]


@pytest.mark.slow
def test_the_build_waits_for_its_calls(tmp_path):
    """``build_all(also=...)`` returns once its call jobs have run (the run's process then loads
    what they compiled)."""
    source, copy = tmp_path / "source.txt", tmp_path / "copy.txt"
    source.write_text("compiled", encoding="utf-8")
    build.build_all(tmp_path / "fmus", names=["signals"], validate=False, progress=False,
                    also=[compiles.call_job("shutil", "copyfile", [str(source), str(copy)])])
    assert copy.read_text(encoding="utf-8") == "compiled"


#: compiles what the code after it names, with an empty numba cache (``NUMBA_CACHE_DIR``), and
#: prints how often numba compiled each function (``numba:compile`` events, by qualified name)
_COUNTED_COMPILE = r"""
import collections, json, sys
from numba.core import event
seen = collections.Counter()

class Counter(event.Listener):
    def on_start(self, e):
        seen[e.data["dispatcher"].py_func.__qualname__] += 1

    def on_end(self, e):
        pass

event.register("numba:compile", Counter())
exec(sys.argv[1])
print(json.dumps(seen))
"""


def _compiled(tmp_path, code) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    proc = subprocess.run([sys.executable, "-c", _COUNTED_COMPILE, code], env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.splitlines()[-1])


@pytest.mark.slow
def test_the_host_code_and_the_contact_record_compile_no_more_than_they_run(tmp_path):
    """What numba compiles with empty caches (counted, not timed): the master's row recorder
    once (a literal 0 as its point had compiled it a second time), and the implicit plant's
    contact record without numba's string formatting (a slice assignment's error message
    compiled ~2 CPU s of it)."""
    host = _compiled(tmp_path, "from harness.cosim import warm; warm.compile_host_code()")
    assert host["record_row"] == 1 and host["run_steps"] == 1
    record = _compiled(tmp_path, "from ssmm_core import Simulator, kernels, load_machine\n"
                       "sim = Simulator(load_machine(), integrator='implicit_euler')\n"
                       "kernels.remember_contact(*sim.native_buffers(), sim.terrain.kernel_terrain, sim.y, sim.packed.ydot)")
    assert record["remember_contact"] == 1
    assert not [name for name in record if "str" in name or "repr" in name or "unicode" in name], record


def _fake_script(path, split):
    path.write_text("class Slave:\n    SPLIT_FIRST_INSTANTIATION = " + ('{"start": "given"}' if split else "None") + "\n",
                    encoding="utf-8")
    return path


def test_builds_start_with_the_longest_compile(tmp_path):
    """By the last build's recorded compile times; without a record, the script whose first
    instantiation is split (the plant's, the longest) first, the others in their order: its
    compile then runs while the others are built."""
    a, b, c = (_fake_script(tmp_path / f"{n}.py", n == "b") for n in "abc")
    assert build._build_order([a, b, c], {}) == [b, a, c]
    times = {"a": {"compile": 3.0}, "b": {"compile": 1.0}, "c": {"compile": 9.0}}
    assert build._build_order([a, b, c], times) == [c, a, b]
    assert build._splits(build.FMU_SRC / "ssmm_dynamics.py") and not build._splits(build.FMU_SRC / "ssmm_signals.py")


#: ``ssmm ARGS`` in this process, writing the functions numba compiled (module.qualname) as JSON
_COUNTED_RUN = r"""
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
from harness import cli
rc = cli.main(sys.argv[2:])
with open(sys.argv[1], "w", encoding="utf-8") as fh:
    json.dump({"rc": rc, "compiled": compiled}, fh)
"""


@pytest.mark.slow
def test_a_run_after_the_host_code_was_compiled_aside_compiles_none_of_it(tmp_path, fmu_dir):  # noqa: F811
    """With an empty numba cache, :func:`warm.compile_host_code` in a process of its own (as the
    build's worker runs it) compiles the host's code; a ``ssmm run straight`` in another process
    afterwards finds all of it in the cache: numba compiles nothing of the host's
    (``ssmm_core``, ``harness``; the FMUs' private copies load their shipped code)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    from ssmm_core.parsers import machine as machines

    compile_host_code = "import sys; from harness.cosim import warm; warm.compile_host_code(sys.argv[1])"
    subprocess.run([sys.executable, "-c", compile_host_code, str(machines.load(None).path)], env=env, check=True,
                   timeout=1500)
    out = tmp_path / "compiled.json"
    run = subprocess.run([sys.executable, "-c", _COUNTED_RUN, str(out), "run", "straight", "--no-plots", "--out",
                          str(tmp_path / "straight"), "--fmus", str(fmu_dir)],
                         env=env, capture_output=True, text=True, cwd=tmp_path, timeout=1500)
    assert run.returncode == 0 and out.is_file(), run.stderr[-3000:]
    record = json.loads(out.read_text(encoding="utf-8"))
    assert record["rc"] == 0, run.stderr[-3000:]
    host = [name for name in record["compiled"] if name.startswith(("ssmm_core.", "harness."))]
    assert host == [], f"the run compiled host code the process beside the build had compiled: {host}"
