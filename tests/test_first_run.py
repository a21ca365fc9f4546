"""A fresh clone's first ``ssmm run``: what it compiles, once, and in which order (issue 37).

Behaviour checks of the orchestration: each FMU's compile starts as soon as it is built, the
longest first, in worker processes (:mod:`harness.fmu.compiles`); ``ssmm run`` solves the start
in the plant FMU's own copy of the core (:mod:`harness.fmu.bundled`), which compiles nothing for
it (the solve's first kernel calls run interpreted); the report's arm statics take
their poses from the numpy reference (a physics check: the same poses as the compiled
kinematics), so the report compiles nothing.
"""
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmu_helpers import fmus  # noqa: F401 (fixture)
from harness.fmu import build, compiles
from harness.results import plots
from ssmm_core.parsers import machine as machines


@pytest.mark.parametrize("key", machines.shipped())
def test_the_reports_poses_are_the_compiled_kinematics(key):
    """Physics: each body's rotation and origin from the numpy reference's link transforms
    equal the compiled forward kinematics' (the report's static arm torques use them), at random
    base attitudes and joint angles."""
    from ssmm_core.engine.dynamics import Data, kinematics

    model = machines.load(key).model_with(load_mass=0.0)
    rng = np.random.default_rng(7)
    for _ in range(3):
        q = model.q0 + rng.normal(0.0, 0.5, model.n_joints)
        p = rng.normal(size=4)
        x = np.r_[p / np.linalg.norm(p), rng.normal(size=3), np.zeros(6)]
        E0, p0, _ = kinematics(model, Data(model), x, q, np.zeros(model.n_joints))
        E1, p1 = plots._world_poses(model, x, q)
        assert np.allclose(E1, E0, rtol=0, atol=1e-12) and np.allclose(p1, p0, rtol=0, atol=1e-12)


def test_the_first_job_has_a_worker_of_its_own_and_failures_name_their_cause(tmp_path):
    """Behaviour: the first job sent (the build sends the longest first) runs in a worker of its
    own, the others share one; each job is said to start; one that fails gives a CompileError
    with the end of its traceback."""
    jobs = [{"fmu": str(tmp_path / f"missing{k}.fmu"), "digest": "0", "kind": "instantiate", "values": {}}
            for k in range(3)]
    started = []
    pool = compiles.Compiles(shared=1, on_start=started.append)
    try:
        futures = [pool.submit(job) for job in jobs]
        pool.close()
        for k, future in enumerate(futures):
            with pytest.raises(compiles.CompileError, match=f"missing{k}"):
                future.result(timeout=300)
    finally:
        pool.stop()
    assert pool.own.sent == [1] and [w.sent for w in pool.shared] == [[2, 3]]
    assert sorted(j["id"] for j in started) == [1, 2, 3]


def test_a_dead_workers_jobs_fail_with_its_stderr(tmp_path):
    """Behaviour: jobs sent to a worker that has exited fail (with what it wrote on stderr, or
    its exit status), rather than wait for ever."""
    worker = compiles.Worker({"PATH": "/usr/bin:/bin"})
    worker.proc.kill()
    futures = [worker.submit({"id": k, "fmu": str(tmp_path), "digest": "0", "kind": "instantiate", "values": {}})
               for k in (1, 2)]
    for future in futures:
        with pytest.raises(compiles.CompileError, match="status"):
            future.result(timeout=60)
    worker.stop()


def _fake_fmu(path: Path, split) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr(f"resources/{build.MANIFEST}", json.dumps({"digest": path.stem, build.SPLIT: split}))
    return path


class _FakeCompiles:
    """Records when jobs are sent; each job's result: no compiled code (a folder without a cache)."""

    def __init__(self, log, core, on_start=None):
        self.log, self.core, self.on_start = log, core, on_start

    def submit(self, job):
        from concurrent.futures import Future

        self.log.append(("compile", Path(job["fmu"]).name, job["kind"]))
        self.on_start(job)
        future = Future()
        future.set_result((0.1, self.core))
        return future

    def close(self):
        self.log.append(("close",))

    def stop(self):
        pass


def test_each_fmu_compiles_once_built_the_plant_first_and_validation_follows(tmp_path, monkeypatch):
    """Behaviour: the plant (the split first instantiation) is built first and its job (its
    steps; the start solve compiles nothing) is sent before the next FMU is built; every FMU is
    validated after all compiles were sent; all are published."""
    log = []
    monkeypatch.setenv("SSMM_CACHE_DIR", str(tmp_path / "cache"))  # the build times' record
    monkeypatch.setattr(build, "recorded_build_times", lambda: {})
    monkeypatch.setattr(build.compiles, "Compiles", lambda on_start=None, eager=False: _FakeCompiles(log, tmp_path, on_start))

    def fake_build(script, stage, validate, machine, fmi, loaders):
        log.append(("build", script.stem))
        return _fake_fmu(Path(stage) / f"{script.stem}.fmu", {"start": "given"} if build._splits(script) else None)

    monkeypatch.setattr(build, "_build_validated", fake_build)
    monkeypatch.setattr(build, "_validate_built", lambda script, fmu, stage, fmi: log.append(("validate", script.stem)))
    built = build.build_all(tmp_path / "out", progress=False)
    assert [p.name for p in built] == [f"{s.stem}.fmu" for s in build.find_scripts()]
    assert log[:3] == [("build", "ssmm_dynamics"), ("compile", "ssmm_dynamics", "instantiate"), ("build", log[2][1])]
    close = log.index(("close",))
    assert all(e[0] in ("build", "compile") for e in log[:close]) and len(log[:close]) == 2 * 4
    assert [e[0] for e in log[close + 1:]] == ["validate"] * 4


@pytest.mark.slow
def test_the_host_solves_the_start_with_the_plants_compiled_copy(fmus, tmp_path):  # noqa: F811
    """Behaviour: with an empty per-user cache, ``plant_start`` with the plant FMU's own copy of
    the core (:func:`harness.fmu.bundled.core`) compiles nothing (its kernels run interpreted
    for a process's first calls), and the plant FMU's instance in the same process runs that
    same copy (one module); physics: the start equals the host's own copy's solve."""
    out = tmp_path / "result.json"
    code = f"""
import json, sys
from numba.core import event
compiled = []

class Listener(event.Listener):
    def on_start(self, ev):
        f = ev.data["dispatcher"].py_func
        compiled.append(f"{{f.__module__}}.{{f.__qualname__}}")

    def on_end(self, ev):
        pass

event.register("numba:compile", Listener())
from harness.cosim import experiment
from harness.fmu import bundled
from harness.scenarios import load_scenario
fmu = sys.argv[1]
core = bundled.core(fmu)
values = {{"load_mass": 0.0}}
start = experiment.plant_start(values, None, None, core)  # the plant's own terrain: its inputs' level ground
before = list(compiled)
from fmpy import simulate_fmu
simulate_fmu(fmu, stop_time=0.004, step_size=0.001, output_interval=0.001)
copies = sorted(n for n in sys.modules if n.startswith("ssmm_core_") and "." not in n)
host = experiment.plant_start(values, experiment.scenario_terrain(load_scenario("straight")), None, None)
json.dump({{"compiled": before, "copies": copies, "core": core.__name__, "y": list(start.y), "host_y": list(host.y)}},
          open({str(out)!r}, "w", encoding="utf-8"))
"""
    env = {k: v for k, v in __import__("os").environ.items() if k != "NUMBA_CACHE_DIR"}
    env["SSMM_CACHE_DIR"] = str(tmp_path / "cache")
    run = subprocess.run([sys.executable, "-c", code, str(fmus["dynamics"]["path"])], env=env, capture_output=True,
                         text=True, timeout=1500)
    assert run.returncode == 0, run.stderr[-3000:]
    result = json.loads(out.read_text(encoding="utf-8"))
    assert result["compiled"] == [], f"the start solve compiled in the plant's copy: {result['compiled']}"
    assert result["copies"] == [result["core"]]
    assert np.allclose(result["y"], result["host_y"], rtol=0, atol=1e-12)
