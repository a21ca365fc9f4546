"""The compiles of ``ssmm build``: the FMUs' first instantiations in worker processes.

An FMU's compiled code is numba's cache of its first instantiation (:func:`harness.fmu.build.
ship_compiled_code`). Each first instantiation is a *job* (:func:`jobs`): the instantiation and
a few steps, as a host makes them; for the plant (an FMI 2.0 FMU whose manifest names the start
values of its split, ``SPLIT``) started with those values (a start given: no solve). The start
solve compiles nothing (``ssmm_core.engine.equilibrium`` runs a process's first kernel calls
interpreted), so no job compiles it: a host that lets the plant solve, and ``ssmm run``, which
solves it in the plant's own copy of the core (:mod:`harness.fmu.bundled`), run it as it is.
The plant has a second job: the kernel parts its slave class compiles ahead (``COMPILED_AHEAD``,
:mod:`ssmm_core.kernels.ahead`), which another worker compiles into the same cache while the
first instantiation compiles the rest; it then loads them (the same machine code).

A :class:`Compiles` runs the jobs in *workers*: fresh processes that run the jobs they are sent
one after the other (``_WORKER``). The first job sent, the longest (the build sends the FMU
whose compile is the longest first), gets a worker of its own, started with the build (its
imports, numpy, scipy, numba and fmpy, while the first FMU is built); every other job goes to
a shared worker (one per further core): the longest compile runs from its start to its end
beside the others (on two cores: the plant's steps beside the three other FMUs and then the
host's code, ``harness.cosim.warm``, a :func:`call_job`), and few processes import those
packages. A job starts as soon as its FMU is built: the longest compile starts while the other
FMUs are still being built.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import Future
from pathlib import Path

#: the manifest's key of the start values of the first instantiation's steps (the slave class's
#: ``SPLIT_FIRST_INSTANTIATION``; the plant's: its start given, no solve)
SPLIT = "split_first_instantiation"
#: the manifest's key of the kernel parts compiled ahead in another worker, beside the first
#: instantiation (the slave class's ``COMPILED_AHEAD``: ``ssmm_core.kernels.ahead``)
AHEAD = "compiled_ahead"
#: numba settings that would put the cache elsewhere or compile for another CPU
NUMBA_TARGET_VARIABLES = ("NUMBA_CACHE_DIR", "NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "NUMBA_DISABLE_JIT")
#: the prefix of a worker's lines on stdout (an FMU may print there too)
_MARK = "ssmm-compile "
#: a worker: runs the jobs it reads from stdin (JSON lines: id, kind, the extracted FMU, its
#: digest, start values) one after the other; says on stdout when each starts and ends, with the
#: folder of the FMU's copy of the core that numba cached its code in, or the error
_WORKER = r"""
import json, sys, time, traceback

import fmpy.fmi2, numba, numpy, scipy  # noqa: E401 - what every job needs, while it waits for its first


def instantiate(job):  # a host's first instantiation and steps
    from fmpy import simulate_fmu
    simulate_fmu(job["fmu"], stop_time=0.004, step_size=0.001, output_interval=0.001, start_values=job["values"])


def ahead(job):  # kernel parts compiled into the FMU's core copy, beside its first instantiation
    import importlib, importlib.util, os
    resources = os.path.join(job["fmu"], "resources")
    spec = importlib.util.spec_from_file_location("_fmu_bundle_ahead", os.path.join(resources, "_fmu_bundle.py"))
    bundle = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bundle)
    core = bundle._private_package(bundle.Path(resources, "ssmm_core"), "ssmm_core_" + job["digest"], job["digest"], [])
    importlib.import_module(core + ".kernels.ahead").compile_ahead(job["parts"])


def call(job):  # a function of the host's, e.g. its own code's compile (harness.cosim.warm)
    import importlib
    module, function, args = job["call"]
    getattr(importlib.import_module(module), function)(*args)


def say(**what):
    print("_MARK" + json.dumps(what), flush=True)


for line in sys.stdin:
    job = json.loads(line)
    say(id=job["id"], started=True)
    started = time.perf_counter()
    try:
        {"instantiate": instantiate, "ahead": ahead, "call": call}[job["kind"]](job)
        core = sys.modules.get("ssmm_core_" + job.get("digest", ""))
        say(id=job["id"], core=core.__path__[0] if core else None, seconds=time.perf_counter() - started)
    except Exception:
        say(id=job["id"], error=traceback.format_exc()[-2000:])
""".replace("_MARK", _MARK)


class CompileError(RuntimeError):
    """A job failed: the message has the tail of its traceback or of the worker's stderr."""


def jobs(unzip: Path, manifest: dict) -> list[dict]:
    """The jobs of the first instantiation of the FMU extracted in ``unzip`` (its ``manifest``):
    one instantiation, for an FMI 2.0 FMU with :data:`SPLIT` start values started with those;
    then, if the manifest names kernel parts to compile ahead (:data:`AHEAD`), a job that
    compiles those (:class:`Compiles` runs it in another worker, at the same time)."""
    split = manifest.get(SPLIT) if int(manifest.get("fmi", 2)) == 2 else None
    found = [{"fmu": str(unzip), "digest": manifest["digest"], "kind": "instantiate", "values": split or {}}]
    if manifest.get(AHEAD):
        found.append({"fmu": str(unzip), "digest": manifest["digest"], "kind": "ahead", "parts": list(manifest[AHEAD])})
    return found


def call_job(module: str, function: str, args=()) -> dict:
    """A job that calls ``module.function(*args)`` in a worker (JSON arguments), e.g. the host's
    own compile (:func:`harness.cosim.warm.host_code_call`); its result's folder is None."""
    return {"kind": "call", "call": [module, function, list(args)]}


class Worker:
    """A worker process (``_WORKER``) and the :class:`concurrent.futures.Future` of each job
    sent to it: its result is ``(seconds, folder of the core copy)``, or a :class:`CompileError`."""

    def __init__(self, env: dict, on_start=None):
        self.on_start = on_start or (lambda job: None)
        self.stderr = tempfile.TemporaryFile(mode="w+", encoding="utf-8")
        self.proc = subprocess.Popen([sys.executable, "-c", _WORKER], env=env, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self.stderr, text=True, encoding="utf-8")
        self.pending: dict = {}  # job id -> (job, Future)
        self.sent: list = []  # the ids of the jobs sent, in order
        self.ended = None  # once the worker has exited: why its jobs failed
        self.lock = threading.Lock()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def submit(self, job: dict) -> Future:
        future = Future()
        with self.lock:
            self.sent.append(job["id"])
            if self.ended is not None:
                future.set_exception(CompileError(self.ended))
                return future
            self.pending[job["id"]] = (job, future)
        try:
            self.proc.stdin.write(json.dumps(job) + "\n")
            self.proc.stdin.flush()
        except OSError:  # the worker died: _read fails the job with its stderr
            pass
        return future

    def close(self):
        """No more jobs: the worker ends once those sent are done."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass

    def stop(self):
        """End the worker now (a failed or interrupted build)."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self.reader.join()
        self.stderr.close()

    def _read(self):
        for line in self.proc.stdout:
            if not line.startswith(_MARK):
                continue
            said = json.loads(line[len(_MARK):])
            with self.lock:
                job, future = self.pending[said["id"]] if "started" in said else self.pending.pop(said["id"])
            if "started" in said:
                self.on_start(job)
            elif "error" in said:
                future.set_exception(CompileError(said["error"].strip()))
            else:
                future.set_result((said["seconds"], Path(said["core"]) if said["core"] else None))
        self.proc.wait()
        self.stderr.seek(0)
        tail = self.stderr.read().strip()[-2000:] or f"the compile worker ended with status {self.proc.returncode}"
        with self.lock:
            left, self.pending, self.ended = list(self.pending.values()), {}, tail
        for _, future in left:
            future.set_exception(CompileError(tail))


class Compiles:
    """The compile jobs of a build for this CPU (``cpu_name`` "host") or another (numba's
    NUMBA_CPU_NAME, e.g. "generic"): the first job sent in a worker of its own, the others in
    ``shared`` workers (None: one per further core; each job to the one with the fewest jobs
    pending). With ``eager`` the first worker and the first shared one start at once (their
    imports then overlap the first FMU's build: the plant's parts compiled ahead start with
    its first instantiation), the others with their first job.
    ``on_start(job)`` is called when a job starts (from a reader thread)."""

    def __init__(self, cpu_name: str = "host", shared: int | None = None, on_start=None, eager: bool = False):
        self.env = {k: v for k, v in os.environ.items() if k not in NUMBA_TARGET_VARIABLES}
        if cpu_name != "host":
            self.env["NUMBA_CPU_NAME"] = cpu_name
        self.n_shared = max(1, (os.cpu_count() or 1) - 1) if shared is None else shared
        self.on_start, self.shared, self.count, self.first = on_start, [], 0, True
        self.own = Worker(self.env, on_start) if eager else None
        if eager:
            self.shared.append(Worker(self.env, on_start))

    def submit(self, job: dict) -> Future:
        """Start ``job`` (a dict of :func:`jobs`) as soon as a worker is free; its Future."""
        self.count += 1
        job = {**job, "id": self.count}
        if self.first:
            self.first = False
            self.own = self.own or Worker(self.env, self.on_start)
            return self.own.submit(job)
        if len(self.shared) < self.n_shared:
            self.shared.append(Worker(self.env, self.on_start))
        return min(self.shared, key=lambda w: len(w.pending)).submit(job)

    def close(self):
        """No more jobs: the workers end once theirs are done."""
        for worker in self._workers():
            worker.close()

    def stop(self):
        """End every worker now (after :meth:`close` and the jobs' results: waits for their exit)."""
        for worker in self._workers():
            worker.stop()

    def _workers(self):
        return [w for w in (self.own, *self.shared) if w is not None]


def run(job_list, cpu_name: str = "host") -> tuple[float, Path]:
    """Run ``job_list`` (one FMU's, :func:`jobs`) as :class:`Compiles` does, and wait: (wall
    seconds, folder of the core copy); CompileError if one failed."""
    compiles = Compiles(cpu_name)
    started = time.perf_counter()
    try:
        futures = [compiles.submit(job) for job in job_list]
        compiles.close()
        results = [f.result() for f in futures]
    finally:
        compiles.stop()
    return time.perf_counter() - started, results[0][1]
