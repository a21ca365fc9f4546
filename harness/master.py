"""Co-simulation master over ``fmpy.fmi2.FMU2Slave`` instances (fmpy has no general one).

Fixed communication step, Jacobi update order (the scheme of ``fmpy.ssp.simulate_ssp``, so the
exported SSP reproduces a run): at each communication point t

1. the scenario's system inputs at t are set on the components they feed;
2. every connection copies its source output (value at t) to its target input;
3. every component steps from t to t + step, in the system's component order.

At t = 0 step 2 is repeated until the connection values settle, so that outputs with direct
feedthrough (the PID torque) start from the other components' initial outputs.

Results stream to ``results.csv`` (fmi-cross-check style: ``"time"`` first, quoted names
``component.variable``) as the run goes, flushed every recorded second of simulated time, so a
run that fails at t = 9 s keeps everything up to 9 s.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .scenario import Scenario
from .system import System


def exit_without_teardown(code=0):
    """Leave the process now, flushed, skipping the interpreter's teardown: after the plant FMU
    ran in a process, pythonfmu 0.7 can crash that teardown (README "Known issues"). Call it once
    every result file is closed."""
    import logging
    import os

    try:
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code)


class RunError(RuntimeError):
    """A co-simulation stopped early; the results up to ``t_failed`` are on disk."""

    def __init__(self, message, t_failed=None):
        super().__init__(message)
        self.t_failed = t_failed


@dataclasses.dataclass
class RunResult:
    """Where a run wrote its results and how long it took (wall s, real-time factor)."""

    out_dir: Path
    csv: Path
    wall_time: float
    real_time_factor: float
    steps: int


class Progress:
    """One-line progress on stderr: simulated time and real-time factor."""

    def __init__(self, total, label, enabled=True, stream=sys.stderr):
        self.total, self.label, self.enabled, self.stream = total, label, enabled, stream
        self.t0 = time.perf_counter()
        self.last = -1.0
        self.tty = getattr(stream, "isatty", lambda: False)()

    def update(self, t, final=False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not final and now - self.last < (0.25 if self.tty else 5.0):
            return
        self.last = now
        wall = max(now - self.t0, 1e-9)
        frac = min(t / self.total, 1.0)
        bar = "#" * int(30 * frac) + "." * (30 - int(30 * frac))
        line = f"{self.label} [{bar}] t = {t:6.2f} / {self.total:.2f} s, {t / wall:5.1f}x real time"
        self.stream.write(("\r" + line) if self.tty else line + "\n")
        if final and self.tty:
            self.stream.write("\n")
        self.stream.flush()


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


class _Instance:
    """One component: an instantiated FMU2Slave with its variables and captured log."""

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
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=component.name)
        self.fmu.instantiate(loggingOn=True, callbacks=self._callbacks())
        self.fmu.setupExperiment(startTime=start, stopTime=stop)
        self.fmu.enterInitializationMode()
        for name, value in component.parameters.items():
            self.set_value(name, value)
        self.fmu.exitInitializationMode()

    def _callbacks(self):
        self._cb = capturing_callbacks(self.messages)  # kept alive as long as the FMU
        return self._cb

    def vr(self, name):
        if name not in self.vars:
            raise RunError(f"component {self.name!r} has no variable {name!r}")
        return self.vars[name].valueReference

    def set_value(self, name, value):
        kind = self.vars[name].type if name in self.vars else None
        setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                  "Boolean": self.fmu.setBoolean, "String": self.fmu.setString}.get(kind)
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


def _set_changed(fmu, vrs, values, sent):
    """fmu.setReal(vrs, values) unless exactly these values were the last ones set (FMU inputs
    keep their values: re-sending them only costs time)."""
    key = (id(fmu), tuple(vrs))
    if sent.get(key) != values:
        fmu.setReal(vrs, values)
        sent[key] = values


def _group(pairs, instances):
    """{component: (value references, slots)} for a list of (component, variable) -> slot."""
    groups = {}
    for slot, (comp, var) in enumerate(pairs):
        vrs, slots = groups.setdefault(comp, ([], []))
        vrs.append(instances[comp].vr(var))
        slots.append(slot)
    return groups


def run_system(system: System, scenario: Scenario, fmu_dir, out_dir, record=None, progress=True) -> RunResult:
    """Co-simulate ``system`` under ``scenario``; write ``out_dir/results.csv`` and ``run.json``.

    record: (component, variable) pairs to record (default: every Real output, plus the
    system inputs). Raises RunError (results so far kept) if a component fails.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    unzip_root = Path(tempfile.mkdtemp(prefix="ssmm_run_"))
    instances = {}
    t = 0.0
    try:
        for comp in system.components:
            instances[comp.name] = _Instance(comp, fmu_dir, unzip_root, 0.0, scenario.duration)
        for inst in instances.values():
            if inst.errors():
                raise RunError(f"{inst.name}: " + "; ".join(inst.errors()))
        input_targets = [(target, name) for name, (_, targets) in system.inputs.items() for target in targets]
        inputs = _group([tgt for tgt, _ in input_targets], instances)
        sources = _group([c.source for c in system.connections], instances)
        targets = _group([c.target for c in system.connections], instances)
        if record is None:
            record = [(c.name, v.name) for c in system.components for v in instances[c.name].md.modelVariables
                      if v.causality == "output" and v.type == "Real"]
        recorded = _group(record, instances)
        header = ["time"] + list(system.inputs) + [f"{c}.{v}" for c, v in record]

        n_steps = int(round(scenario.duration / system.step))
        every = max(1, int(round(scenario.record_interval / system.step)))
        bar = Progress(scenario.duration, scenario.name, progress)
        conn_values = np.zeros(len(system.connections))
        sent = {}  # last values set per (component, value references): unchanged inputs are not re-sent
        rec_values = np.zeros(len(record))
        order = [instances[c.name] for c in system.components]
        csv_path = out_dir / "results.csv"
        t0 = time.perf_counter()
        with open(csv_path, "w", newline="") as fh:
            writer = csv.writer(fh, quoting=csv.QUOTE_NONNUMERIC)
            writer.writerow(header)

            times = np.arange(n_steps + 1) * system.step
            table = scenario.inputs_on(times)
            input_rows = np.column_stack([table[name] for name in system.inputs]).tolist()
            in_columns = {name: k for k, name in enumerate(system.inputs)}
            feed = [in_columns[name] for _, name in input_targets]

            def write_row(k):
                for comp, (vrs, slots) in recorded.items():
                    rec_values[slots] = instances[comp].fmu.getReal(vrs)
                writer.writerow([times[k]] + input_rows[k] + rec_values.tolist())

            def exchange():
                for comp, (vrs, slots) in sources.items():
                    conn_values[slots] = instances[comp].fmu.getReal(vrs)
                for comp, (vrs, slots) in targets.items():
                    _set_changed(instances[comp].fmu, vrs, conn_values[slots].tolist(), sent)

            for k in range(n_steps):
                t = times[k]
                row = input_rows[k]
                in_values = [row[c] for c in feed]
                for comp, (vrs, slots) in inputs.items():
                    _set_changed(instances[comp].fmu, vrs, [in_values[s] for s in slots], sent)
                exchange()
                if k == 0:
                    # consistent initial values: an output with direct feedthrough (the PID torque)
                    # must see the other components' initial outputs, not the inputs' start values
                    for _ in system.components:
                        before = conn_values.copy()
                        exchange()
                        if np.array_equal(before, conn_values):
                            break
                    write_row(0)
                for inst in order:
                    try:
                        inst.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=system.step)
                    except Exception as exc:  # fmpy raises on a non-OK status
                        detail = "; ".join(inst.errors()[-3:]) or str(exc)
                        raise RunError(f"{inst.name} failed at t = {t:.4f} s: {detail}", t) from None
                if (k + 1) % every == 0:
                    write_row(k + 1)
                    if (k + 1) % (every * max(1, int(round(1.0 / scenario.record_interval)))) == 0:
                        fh.flush()
                bar.update((k + 1) * system.step)
        wall = time.perf_counter() - t0
        bar.update(scenario.duration, final=True)
        result = RunResult(out_dir, csv_path, wall, scenario.duration / wall, n_steps)
        _write_metadata(out_dir, system, scenario, result)
        return result
    finally:
        for inst in instances.values():
            try:
                inst.close()
            except Exception:  # noqa: BLE001 - closing what is left of a failed run
                pass
        shutil.rmtree(unzip_root, ignore_errors=True)


def _write_metadata(out_dir, system, scenario, result):
    meta = {
        "scenario": scenario.name, "description": scenario.description,
        "source": str(scenario.source) if scenario.source else None,
        "duration": scenario.duration, "communication_step": system.step,
        "record_interval": scenario.record_interval, "load_mass": scenario.load_mass,
        "components": {c.name: {"fmu": c.fmu, "parameters": c.parameters} for c in system.components},
        "wall_time": result.wall_time, "real_time_factor": result.real_time_factor,
    }
    (Path(out_dir) / "run.json").write_text(json.dumps(meta, indent=2, default=str))
