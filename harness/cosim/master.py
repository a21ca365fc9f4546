"""Co-simulation master over ``fmpy.fmi2.FMU2Slave`` instances (fmpy has no general one).

Fixed communication step, Jacobi update order (the scheme of ``fmpy.ssp.simulate_ssp``, so the
exported SSP reproduces a run): at each communication point t

1. the scenario's system inputs at t are set on the components they feed;
2. every connection copies its source output (value at t) to its target input;
3. every component steps from t to t + step, in the system's component order.

At t = 0 step 2 is repeated until the connection values settle, so that outputs with direct
feedthrough (the PID torque) start from the other components' initial outputs.

Results stream to ``results.csv`` (fmi-cross-check style: ``"time"`` first, quoted names
``component.variable``, numbers with 12 significant digits) as the run goes, flushed every
recorded second of simulated time, so a run that fails at t = 9 s keeps everything up to 9 s.

The FMUs are fmpy ``FMU2Slave`` instances, set up here in Python. The communication steps run
compiled (:mod:`harness.cosim.loop`: the per-step fmi2GetReal, fmi2SetReal and fmi2DoStep are
called through their addresses, a chunk of ``CHUNK_STEPS`` steps per call, shorter toward the
run's end (:func:`chunk_end`), without Python in between); the rows are formatted in a thread
of their own meanwhile (:class:`_RowWriter`).
``ssmm bench --breakdown`` prices the same calls made from Python, one ctypes call each.
"""
from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import os
import queue
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ssmm_core.engine import guard

from harness.scenarios import Scenario
from harness.cosim import loop, provenance
from harness.cosim import rows as rows_text
from harness.cosim.folder import now_text
from harness.cosim.system import System
from harness.fmu.progress import terminal_size

#: communication steps per compiled call (rounded to whole record intervals): Ctrl-C and the
#: progress line act between calls
CHUNK_STEPS = 100
#: steps of the shortest compiled call at a run's end (:func:`chunk_end`)
TAIL_STEPS = 4
#: s: a run's set-up that takes longer than this says it is compiling
SETUP_NOTICE_AFTER = 5.0


class RunError(RuntimeError):
    """A co-simulation stopped early; the results up to ``t_failed`` are on disk."""

    status = "failed"  # run.json's

    def __init__(self, message, t_failed=None):
        super().__init__(message)
        self.t_failed = t_failed

    def details(self) -> dict:
        """What run.json says about the failure beyond the message."""
        return {"t_failed": self.t_failed}


class Diverged(RunError):
    """A component's step diverged (the plant's guard, :mod:`ssmm_core.engine.guard`): refused,
    its state kept at the last good one. run.json: ``"status": "diverged"``, the ``reason``, the
    time the bound was broken (``t_diverged``) and the ``last_good_state`` (t, x, y, z, speed,
    spin); results.csv ends at or before that state."""

    status = "diverged"

    def __init__(self, message, t_failed, reason, t_diverged, last_good):
        super().__init__(message, t_failed)
        self.reason, self.t_diverged, self.last_good = reason, t_diverged, last_good

    def details(self) -> dict:
        return {"t_failed": self.t_failed, "reason": self.reason, "t_diverged": self.t_diverged,
                "last_good_state": self.last_good}


def diverged_or_failed(name, message, t_failed, log) -> RunError:
    """:class:`Diverged` if one of component ``name``'s ``log`` messages is a guard's verdict
    (its step from ``t_failed`` refused), else RunError(``message``)."""
    for text in log:
        verdict = guard.parse_message(text)
        if verdict is not None:
            reason, t_diverged, last_good, summary = verdict
            return Diverged(f"{name} diverged at t = {t_diverged:.6g} s: {reason}; last good state {summary}",
                            t_failed, reason, t_diverged, last_good)
    return RunError(message, t_failed)


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM, ``signum``) stopped a run at ``t_stopped`` (s; None: before its first
    row); results.csv holds every row up to it and run.json says ``"status": "interrupted"``."""

    def __init__(self, message, t_stopped, csv_path, signum=signal.SIGINT):
        super().__init__(message)
        self.t_stopped, self.csv, self.signum = t_stopped, csv_path, signum


#: the signal (SIGINT, SIGTERM) that the command's own handler saw (``harness.cli.main``), or None
_SIGNAL_SEEN = [None]


@contextlib.contextmanager
def interrupts_deferred():
    """Inside: Ctrl-C or SIGTERM is noted and raised on leaving (as :class:`Interrupted`, no
    results), for work that loads numba's compiled code (a machine's Model, the start's
    equilibrium), where a KeyboardInterrupt raised at once is lost or crashes the process; a
    second one raises at once."""
    stop = _StopOnInterrupt().install()
    try:
        yield stop
    finally:
        stop.restore()
    if stop.requested:
        raise Interrupted("", None, None, stop.signum)


#: whether a run is ending on an interruption (its run.json written or being written): a further
#: signal then leaves the command's own handler nothing to cut short (``harness.cli``)
_ENDING = [False]


def interruption_ending() -> bool:
    """Whether a run is ending on an interruption (set by :func:`run_system`, cleared by
    :func:`note_signal` at a command's start)."""
    return _ENDING[0]


def note_signal(signum):
    """Note a signal seen outside a run (None: forget it). Its KeyboardInterrupt may have been
    lost (raised inside a ctypes callback, as numba's compiler makes, it is only printed): a run
    set up after it stops at once."""
    _SIGNAL_SEEN[0] = signum
    if signum is None:
        _ENDING[0] = False


def signal_seen():
    """The signal :func:`note_signal` noted, or None."""
    return _SIGNAL_SEEN[0]


class _StopOnInterrupt:
    """While installed, Ctrl-C (SIGINT) or SIGTERM asks the run to stop at the next communication
    point instead of raising KeyboardInterrupt wherever Python is, which may be inside an FMU
    (pythonfmu turns it into fmi2Fatal and the run fails) or inside numba's loading of compiled
    code (ctypes callbacks of llvmlite, where a KeyboardInterrupt is lost or crashes the process).
    During the set-up the run checks for it after each step of it (:meth:`checkpoint`). A second
    one interrupts at once (KeyboardInterrupt); signals after that are ignored while the run
    writes its run.json. ``signum``: the first signal's number. Signal handlers live in the main
    thread: elsewhere (a Dask worker thread) it does nothing."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.requested = False
        self.aborted = False
        self.signum = None
        self._old = {}

    def install(self):
        if threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:  # e.g. started in the background
            for signum in self.SIGNALS:
                self._old[signum] = signal.signal(signum, self._handle) or signal.SIG_DFL
        return self

    def _handle(self, signum, frame):
        if self.aborted:
            return
        if not self.requested:
            self.requested, self.signum = True, signum
            return
        self.aborted = True
        raise KeyboardInterrupt

    def checkpoint(self):
        """Raise KeyboardInterrupt if a signal asked to stop (a safe point of the set-up)."""
        if self.requested:
            raise KeyboardInterrupt

    def restore(self):
        for signum, old in self._old.items():
            signal.signal(signum, old)
        self._old = {}


@dataclasses.dataclass
class RunResult:
    """Where a run wrote its results and how long it took: ``wall_time`` (s) of the steps and
    the rows' writing (the set-up, the results file's creation included, is not in it), the
    real-time factor over it."""

    out_dir: Path
    csv: Path
    wall_time: float
    real_time_factor: float
    steps: int


class Progress:
    """A tqdm bar on stderr: simulated time, real-time factor and ETA (``label``, ``total`` in
    simulated s). Only on a terminal (tqdm's ``disable=None``): a redirected stderr, a pipe or
    pytest's capture shows nothing."""

    def __init__(self, total, label, enabled=True, stream=None):
        from tqdm import tqdm

        self.total, self.label, self.enabled = total, label, enabled
        self.t0 = time.perf_counter()
        stream = sys.stderr if stream is None else stream  # at run time: a redirected stderr too
        self.bar = tqdm(total=total, desc=label, file=stream, disable=None if enabled else True, leave=None,
                        mininterval=0.25, **terminal_size(stream),
                        bar_format="{desc} {bar} t = {n:.2f} / {total:.2f} s{postfix} [ETA {remaining}]")

    def update(self, t, final=False):
        """Show simulated time ``t`` (s); ``final``: the last call, the bar ends its line."""
        if self.bar.disable:
            return
        wall = max(time.perf_counter() - self.t0, 1e-9)
        self.bar.set_postfix_str(f"{t / wall:5.1f}x real time", refresh=False)
        self.bar.update(min(t, self.total) - self.bar.n)
        if final:
            self.bar.close()


def capturing_callbacks(messages: list):
    """fmi2 callbacks whose logger appends ``(status, message)`` to ``messages`` (keep the
    returned object alive as long as the FMU instance)."""
    import fmpy
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

    def log(env, instance, status, category, message):
        messages.append((status, message.decode("utf-8", "replace")))

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(log)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
    return cb


#: FMI 3.0 variable types -> the FMI 2.0 ones of the same values (the SSMM FMUs use these)
_FMI2_TYPES = {"Float64": "Real", "Int32": "Integer"}


def _fmi3_instance(md, unzip, name, messages, start, stop):
    """An fmpy FMU3Slave of ``md`` in initialization mode, its log appended to ``messages`` as
    ``(status, message)`` (FMI 3.0 numbers the statuses as FMI 2.0)."""
    from fmpy.fmi3 import FMU3Slave

    def log(env, status, category, message):
        messages.append((status, message.decode("utf-8", "replace")))

    fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate(loggingOn=True, logMessage=log)
    fmu.enterInitializationMode(startTime=start, stopTime=stop)
    return fmu


class Instance:
    """One component: an instantiated FMU2Slave (an FMU3Slave for an FMI 3.0 FMU) with its
    variables and captured log."""

    def __init__(self, component, fmu_dir: Path, unzip_root: Path, start, stop):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        path = Path(fmu_dir) / component.fmu
        if not path.exists():
            raise RunError(f"{path} does not exist: build the FMUs first (ssmm build)")
        self.name = component.name
        self.md = read_model_description(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        unzip = extract(str(path), unzipdir=str(unzip_root / component.name))
        self.messages = []
        self.fmi = 3 if self.md.fmiVersion.startswith("3") else 2
        if self.fmi == 3:
            self.fmu = _fmi3_instance(self.md, unzip, component.name, self.messages, start, stop)
        else:
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=unzip,
                                 modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=component.name)
            self.fmu.instantiate(loggingOn=True, callbacks=self._callbacks())
            self.fmu.setupExperiment(startTime=start, stopTime=stop)
            self.fmu.enterInitializationMode()
        for name, value in component.parameters.items():
            self.set_value(name, value)
        self.fmu.exitInitializationMode()
        # what the compiled steps call: the fmi2 functions' addresses and the instance's handle
        # (FMI 3.0: the loader's FMI 2.0-shaped entry points, harness.cosim.loop.function_addresses)
        try:
            self.addresses = loop.function_addresses(self.fmu.dll, self.fmu.component, self.fmi)
        except ValueError as exc:  # an FMI 3.0 FMU that is not one of ours
            self.close()
            raise RunError(f"{path}: {exc}") from None

    def _callbacks(self):
        self._cb = capturing_callbacks(self.messages)  # kept alive as long as the FMU
        return self._cb

    def vr(self, name):
        if name not in self.vars:
            raise RunError(f"component {self.name!r} has no variable {name!r}")
        return self.vars[name].valueReference

    def set_value(self, name, value):
        kind = self.vars[name].type if name in self.vars else None
        kind = _FMI2_TYPES.get(kind, kind)
        setter = ({"Real": self.fmu.setFloat64, "Integer": self.fmu.setInt32} if self.fmi == 3 else
                  {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger}).get(kind) or \
            {"Boolean": self.fmu.setBoolean, "String": self.fmu.setString}.get(kind)
        if setter is None:
            raise RunError(f"component {self.name!r} has no variable {name!r}")
        convert = {"Real": float, "Integer": int, "Boolean": bool, "String": str}[kind]
        setter([self.vr(name)], [convert(value)])

    def errors(self):
        return [m for status, m in self.messages if status >= 2]

    def close(self):
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()


#: the %-format of one results.csv row of n numbers (what :mod:`harness.cosim.rows` writes)
row_format = rows_text.row_format


class _RowWriter:
    """Writes result rows (numbers with 12 significant digits) in a thread of its own: the
    compiled steps release the GIL, and so does the rows' compiled formatting
    (:class:`harness.cosim.rows.RowFormatter`, the bytes of ``"%.12g"``, about 2 µs a row of 71
    numbers), which overlaps the next chunk of steps instead of following it.
    Rows are written in the order given; :meth:`close` returns once all are on disk. What writing
    raises (a full disk) is raised once, by the next :meth:`put` or by :meth:`close`, and the rows
    after it are dropped."""

    def __init__(self, fh, n_columns):
        self.fh, self.formatter = fh, rows_text.RowFormatter(n_columns)
        self.queue = queue.Queue(maxsize=16)  # bounded: a slow disk slows the run, not the memory
        self.error, self.failed = None, False
        self.thread = threading.Thread(target=self._write, name="ssmm-results-writer", daemon=True)
        self.thread.start()

    def put(self, rows, flush=False):
        """Queue a copy of ``rows`` (2-D); ``flush``: flush the file after them."""
        self._raise()
        self.queue.put((np.array(rows, dtype=float), flush))

    def _raise(self):
        error, self.error = self.error, None
        if error is not None:
            self.failed = True
            raise error

    def _write(self):
        while (item := self.queue.get()) is not None:
            rows, flush = item
            if self.error is not None or self.failed:
                continue
            try:
                self.fh.write(self.formatter.text(rows))
                if flush:
                    self.fh.flush()
            except Exception as exc:  # noqa: BLE001 - re-raised in the run's thread
                self.error = exc

    def close(self):
        self.queue.put(None)
        self.thread.join()
        self._raise()


def chunk_end(k: int, n_steps: int, every: int, chunk: int) -> int:
    """The end of the compiled call that starts at step ``k`` of ``n_steps``: ``chunk`` steps,
    but at most half of the steps left (at least :data:`TAIL_STEPS`), in whole record intervals
    of ``every`` steps. The calls shorten toward the run's end, so the writer formats each
    call's rows while the next, shorter one steps, and the end of the run waits for the rows of
    a few steps, not of a whole chunk (~0.5 ms at 100 rows)."""
    size = min(chunk, max(TAIL_STEPS, (n_steps - k + 1) // 2))
    return min(n_steps, k + every * max(1, -(-size // every)))


def csv_columns(system: System, descriptions: dict, record=None):
    """``(record, header)``: the (component, variable) pairs a run records (default: every Real
    output of each component, in its model description's order) and the results.csv header:
    "time", the system inputs, then "component.variable" of each recorded output.
    descriptions: component name -> its fmpy ModelDescription."""
    if record is None:
        record = [(c.name, v.name) for c in system.components for v in descriptions[c.name].modelVariables
                  if v.causality == "output" and v.type in ("Real", "Float64")]
    return record, ["time"] + list(system.inputs) + [f"{c}.{v}" for c, v in record]


def column_table(system: System, descriptions: dict, record) -> list:
    """run.json's "columns": one entry per results.csv column, in its order, with the name, unit
    ("" where the model description gives none), description and causality of the variable
    (the recorded outputs from their FMUs' model descriptions, the system inputs from the
    machine's system inputs). results.csv itself keeps its one header row, which fmpy and pandas read.
    descriptions: component name -> its fmpy ModelDescription; record: the recorded pairs."""
    def entry(name, unit, description, causality):
        return {"name": name, "unit": unit or "", "description": description or "", "causality": causality}

    columns = [entry("time", "s", "simulated time", "independent")]
    for name, (unit, targets) in system.inputs.items():
        comp, var = targets[0]
        v = next((v for v in descriptions[comp].modelVariables if v.name == var), None)
        columns.append(entry(name, unit, v.description if v else "", "input"))
    for comp, var in record:
        v = next(v for v in descriptions[comp].modelVariables if v.name == var)
        columns.append(entry(f"{comp}.{var}", v.unit or (v.declaredType.unit if v.declaredType else ""),
                             v.description, v.causality))
    return columns


def run_system(system: System, scenario: Scenario, fmu_dir, out_dir, record=None, progress=True,
               label=None, invocation=None) -> RunResult:
    """Co-simulate ``system`` under ``scenario``; write ``out_dir/results.csv`` and ``run.json``.

    record: (component, variable) pairs to record (default: every Real output, plus the
    system inputs). label: of the progress line (default: the scenario's name). Raises RunError
    (results so far kept, run.json "status": "failed") if a component fails, :class:`Diverged`
    ("status": "diverged") if its step diverged, and Interrupted
    after Ctrl-C (the run stops at the next communication point, see :class:`_StopOnInterrupt`).
    invocation: what the command line set (configuration, step, contact points), for run.json's
    provenance (:mod:`harness.cosim.provenance`).
    """
    started = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    # setup_time: instantiation, initialisation, the loop's first call (compiles once); started:
    # the wall-clock time; the provenance, recorded once (every later run.json reuses it)
    timing = {"started": now_text()}
    unzip_root = Path(tempfile.mkdtemp(prefix="ssmm_run_"))
    instances = {}
    csv_path = out_dir / "results.csv"
    stopped_at = None  # the step index the run stopped at after Ctrl-C
    # a set-up that lasts (numba compiles the models and this loop once per installation) says why
    slow_setup = threading.Timer(SETUP_NOTICE_AFTER, print, (
        f"{label or scenario.name}: setting up the FMUs; the first run on a machine compiles the models "
        "and the master's steps (minutes; later runs load them from the cache) ...",), {"file": sys.stderr})
    slow_setup.daemon = True
    if progress:
        slow_setup.start()
    stop = _StopOnInterrupt().install()
    try:
        if signal_seen() is not None:  # a Ctrl-C before this run whose KeyboardInterrupt was lost
            stop.requested, stop.signum = True, signal_seen()
        stop.checkpoint()
        timing["provenance_record"] = _provenance_or_none(system, scenario, fmu_dir, invocation)
        _write_metadata(out_dir, system, scenario, None, fmu_dir, invocation, status="running", **timing)
        for comp in system.components:
            instances[comp.name] = Instance(comp, fmu_dir, unzip_root, 0.0, scenario.duration)
            stop.checkpoint()
        order = [instances[c.name] for c in system.components]
        for inst in instances.values():
            if inst.errors():
                raise RunError(f"{inst.name}: " + "; ".join(inst.errors()))
        plan, record, header = _plan(system, instances, record)
        timing["columns"] = column_table(system, {n: inst.md for n, inst in instances.items()}, record)
        n_steps = int(round(scenario.duration / system.step))
        every, _, _ = record_plan(system.step, scenario.record_interval)
        flush_every = every * max(1, int(round(1.0 / scenario.record_interval)))
        chunk = every * max(1, CHUNK_STEPS // every)  # steps per compiled call: Ctrl-C and progress between
        times = np.arange(n_steps + 1) * system.step
        table = scenario.inputs_on(times)
        inputs = (np.column_stack([table[name] for name in system.inputs]) if system.inputs
                  else np.zeros((n_steps + 1, 0)))  # a self-contained system (an SSP archive)
        inputs = np.ascontiguousarray(inputs, dtype=float)
        changed = np.ones(n_steps + 1, dtype=np.uint8)
        changed[1:] = np.any(inputs[1:] != inputs[:-1], axis=1)  # NaN != NaN: always set
        rows = np.zeros((chunk // every + 1, len(header)))
        step_args = (system.step, every, len(system.components), times, inputs, changed, *plan.port_arrays())
        loop.run_steps(0, 0, *step_args, rows, plan.err)  # no step: compiles (first run) or loads the loop
        stop.checkpoint()
        slow_setup.cancel()
        with open(csv_path, "w", newline="", encoding="utf-8") as fh:
            csv.writer(fh, quoting=csv.QUOTE_NONNUMERIC).writerow(header)
            # set-up too, outside the steps' wall time: the file, the rows' formatter (compiled or
            # loaded) and the writer's thread (~0.4 ms)
            writer = _RowWriter(fh, len(header))
            try:
                # after the set-up: the progress line's real-time factor is the run's
                bar = Progress(scenario.duration, label or scenario.name, progress)
                t0 = time.perf_counter()
                timing["setup_time"] = t0 - started
                k = 0
                while k < n_steps:
                    k_end = chunk_end(k, n_steps, every, chunk)
                    n = loop.run_steps(k, k_end, *step_args, rows, plan.err)
                    writer.put(rows[:n], flush=k_end // flush_every > k // flush_every)  # every recorded second
                    if plan.err[0]:
                        raise _call_error(plan, order, times)
                    k = k_end
                    bar.update(times[k])
                    if stop.requested:  # Ctrl-C: end on this communication point, its row written
                        if k % every:
                            if not plan.record(times, inputs, k, rows[0]):
                                raise _call_error(plan, order, times)
                            writer.put(rows[:1])
                        stopped_at = k
                        break
            finally:
                writer.close()  # every row handed over is on disk, also after a failure
        wall = time.perf_counter() - t0
        if stopped_at is not None:
            t_stop = float(times[stopped_at])
            bar.update(t_stop, final=True)
            result = RunResult(out_dir, csv_path, wall, t_stop / max(wall, 1e-9), stopped_at)
            _write_metadata(out_dir, system, scenario, result, fmu_dir, invocation, status="interrupted",
                            t_end=t_stop, **timing)
            raise Interrupted(f"{scenario.name} stopped at t = {t_stop:.3f} s; {csv_path} is complete up to "
                              "then, run.json marked interrupted", t_stop, csv_path, stop.signum)
        bar.update(scenario.duration, final=True)
        result = RunResult(out_dir, csv_path, wall, scenario.duration / wall, n_steps)
        _write_metadata(out_dir, system, scenario, result, fmu_dir, invocation, **timing)
        return result
    except Interrupted:
        raise
    except (KeyboardInterrupt, Exception) as exc:  # noqa: BLE001 - run.json says how the run ended
        stop.aborted = True  # from here on a signal does not cut the bookkeeping short
        if stop.requested or isinstance(exc, KeyboardInterrupt):  # an FMU may turn Ctrl-C into an error
            raise _interrupted(out_dir, system, scenario, fmu_dir, invocation, timing, stop.signum) from None
        details = exc.details() if isinstance(exc, RunError) else {"t_failed": getattr(exc, "t_failed", None)}
        _write_metadata(out_dir, system, scenario, None, fmu_dir, invocation, status=getattr(exc, "status", "failed"),
                        error=str(exc), **details, **timing)
        raise
    finally:
        if stop.requested:  # ending on a signal: a further one must not cut the clean-up (or its message) short
            stop.aborted = _ENDING[0] = True
        slow_setup.cancel()
        for inst in instances.values():
            try:
                inst.close()
            except Exception:  # noqa: BLE001 - closing what is left of a failed run
                pass
        shutil.rmtree(unzip_root, ignore_errors=True)
        stop.restore()


#: relative tolerance within which a record interval counts as a whole number of steps
MULTIPLE_TOLERANCE = 1e-9


def record_plan(step: float, record_interval: float):
    """``(every, interval, note)``: a row every ``every``-th communication point, i.e. at the
    exact multiples k * interval (s) of the interval used, and what was done, for run.json.
    The rows lie on communication points: a record interval that is a whole number of steps is
    kept; a step longer than the interval records at every step; any other interval becomes the
    next whole number of steps above it (never more rows than asked for)."""
    ratio = record_interval / step
    if ratio <= 1.0 + MULTIPLE_TOLERANCE:
        every = 1
        note = "every step" if ratio > 1.0 - MULTIPLE_TOLERANCE else \
            f"every step: the step ({step:g} s) is longer than the record interval ({record_interval:g} s)"
    elif abs(ratio - round(ratio)) <= MULTIPLE_TOLERANCE * ratio:
        every = int(round(ratio))
        note = f"every {every} steps"
    else:
        every = int(ratio) + 1
        note = (f"every {every} steps ({every * step:g} s): the record interval ({record_interval:g} s) "
                f"is not a whole number of steps ({step:g} s)")
    return every, every * step, note


def _plan(system: System, instances: dict, record=None):
    """``(plan, record, header)``: the :class:`loop.Plan` of a run (its system inputs, connections
    and recorded outputs as ports, one per component and kind), the recorded pairs and the
    results.csv header (:func:`csv_columns`)."""
    def groups(pairs):
        """[(component, [value references])] and, for each pair, its slot in their concatenation."""
        by_comp = {}
        for slot, (comp, var) in enumerate(pairs):
            by_comp.setdefault(comp, []).append((instances[comp].vr(var), slot))
        ports = [(comp, [vr for vr, _ in refs]) for comp, refs in by_comp.items()]
        return ports, [slot for refs in by_comp.values() for _, slot in refs]

    input_targets = [(target, name) for name, (_, targets) in system.inputs.items() for target in targets]
    feeds, feed_slots = groups([tgt for tgt, _ in input_targets])
    in_columns = {name: k for k, name in enumerate(system.inputs)}
    sources, source_order = groups([c.source for c in system.connections])
    targets, target_slots = groups([c.target for c in system.connections])
    record, header = csv_columns(system, {n: inst.md for n, inst in instances.items()}, record)
    recorded, record_slots = groups(record)
    plan = loop.Plan(
        [c.name for c in system.components], [instances[c.name].addresses for c in system.components],
        {"feeds": feeds, "sources": sources, "targets": targets, "recorded": recorded},
        feed_col=[in_columns[input_targets[s][1]] for s in feed_slots],
        target_pick=[source_order.index(s) for s in target_slots],  # connection s's value
        record_order=np.argsort(record_slots))
    return plan, record, header


def _call_error(plan, order, times) -> RunError:
    """The RunError of the call a chunk of steps stopped at (``plan.err``), with the FMU's messages."""
    kind, component, status, k = (int(v) for v in plan.err)
    inst = order[component]
    detail = "; ".join(inst.errors()[-3:]) or f"{loop.CALL_NAMES[kind]} returned status {status}"
    if kind == 3:  # fmi2DoStep
        t = float(times[k])
        return diverged_or_failed(inst.name, f"{inst.name} failed at t = {t:.4f} s: {detail}", t, inst.errors())
    return RunError(f"{inst.name}: {loop.CALL_NAMES[kind]} failed: {detail}")


def _provenance_or_none(system, scenario, fmu_dir, invocation):
    """The run's provenance, or None when it cannot be recorded yet (a missing FMU: the run
    then fails with its own message, and run.json records the provenance again)."""
    try:
        return provenance.record(system, scenario, fmu_dir, invocation)
    except Exception:  # noqa: BLE001 - the run's set-up names what is wrong
        return None


def complete_until(csv_path, n_tail=1 << 20):
    """The time (s) of the last complete row of results.csv, after cutting off a row left half
    written by an abrupt stop; None: no row (or no file). Reads the last ``n_tail`` bytes."""
    path = Path(csv_path)
    if not path.is_file():
        return None
    with open(path, "rb+") as fh:
        size = fh.seek(0, 2)
        fh.seek(max(0, size - n_tail))
        tail = fh.read()
        end = tail.rfind(b"\n") + 1
        if end < len(tail):  # a row cut short: the file ends at the last whole row
            fh.truncate(size - len(tail) + end)
        lines = tail[:end].splitlines()
    last = lines[-1].split(b",", 1)[0] if lines else b""
    try:
        return float(last)
    except ValueError:  # the header: no row yet
        return None


def _interrupted(out_dir, system, scenario, fmu_dir, invocation, timing, signum) -> Interrupted:
    """run.json marked interrupted, up to the last whole row of results.csv, and the exception
    that says so: a run stopped at once (a second Ctrl-C) or during its set-up."""
    csv_path = Path(out_dir) / "results.csv"
    t_end = complete_until(csv_path)
    _write_metadata(out_dir, system, scenario, None, fmu_dir, invocation, status="interrupted", t_end=t_end,
                    **timing)
    where = "during its set-up" if t_end is None else f"at t = {t_end:.3f} s; {csv_path} is complete up to then"
    return Interrupted(f"{scenario.name} stopped {where}, run.json marked interrupted", t_end, csv_path,
                       signum or signal.SIGINT)


def write_json(path, data):
    """Write ``data`` as JSON to ``path`` atomically: a temporary file beside it, then a rename,
    so that a reader, or a run killed while writing, finds the old file or the new one, never
    half of one."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str), encoding="utf-8")
    os.replace(tmp, path)


def mark_interrupted(out_dir, during: str, signum=signal.SIGINT):
    """Mark a run's run.json interrupted after its co-simulation ended (``during``: what was cut
    short, e.g. "figures"), so that run.json and the exit status (130) agree; results.csv is
    complete up to ``t_end``. Returns whether it did (False: no run.json saying "complete")."""
    path = Path(out_dir) / "run.json"
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    if meta.get("status") != "complete":
        return False
    meta.update(status="interrupted", interrupted_during=during, t_end=meta.get("duration"))
    write_json(path, meta)
    return True


def _write_metadata(out_dir, system, scenario, result, fmu_dir, invocation, status="complete",
                    provenance_record=None, **extra):
    """run.json: the run's settings, its status ("running", "complete", "interrupted", "failed",
    "diverged"), timing (result None: no steps were timed; ``setup_time`` before the first step, ``wall_time``
    of the steps) and provenance (:mod:`harness.cosim.provenance`; ``provenance_record``: the
    one recorded at the start). Written atomically (:func:`write_json`)."""
    every, interval, note = record_plan(system.step, scenario.record_interval)
    meta = {
        "status": status, **extra,
        "scenario": scenario.name, "description": scenario.description, "machine": system.machine,
        "source": str(scenario.source) if scenario.source else None,
        "duration": scenario.duration, "communication_step": system.step,
        "record_interval": interval, "requested_record_interval": scenario.record_interval,
        "recording": f"rows at t = k * {interval:g} s, {note}", "load_mass": scenario.load_mass,
        "components": {c.name: {"fmu": c.fmu, "parameters": c.parameters} for c in system.components},
        "wall_time": result.wall_time if result else None,
        "real_time_factor": result.real_time_factor if result else None,
        "provenance": provenance_record or _provenance_or_none(system, scenario, fmu_dir, invocation),
    }
    write_json(Path(out_dir) / "run.json", meta)
