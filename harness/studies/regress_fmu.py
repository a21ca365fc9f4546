"""Regression of a single FMU (FMI 2.0 co-simulation, any vendor's) against a reference in the
fmi-cross-check layout: ``DIR/<model>_in.csv`` (the inputs: ``time`` and one column per input
variable), ``DIR/<model>_ref.opt`` (StartTime, StopTime, StepSize, RelTol) and
``DIR/<model>_ref.csv`` (the reference outputs), ``<model>`` the FMU file's stem.

:func:`run_fmu` simulates the FMU in fmpy with those inputs and that time grid (start values:
``DIR/regress.toml`` ``[start_values]``, then ``--set``); :func:`update` writes ``_ref.csv``
(the suite's signals, default every Real output) and ``_ref.opt`` from that run; :func:`check`
compares the run with ``_ref.csv`` in the bands of :mod:`harness.studies.regress`.
"""
from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

from harness.cosim import provenance
from harness.results import read_csv
from harness.scenarios import ScenarioError
from harness.studies import regress

DEFAULT_STEP = 1e-3  #: s, the communication step when DIR has no _ref.opt yet
OPT_KEYS = ("StartTime", "StopTime", "StepSize", "RelTol")


def files(fmu, folder) -> dict:
    """The cross-check files of ``fmu`` in ``folder``: "in", "ref", "opt" -> path."""
    stem = Path(fmu).stem
    return {kind: Path(folder) / f"{stem}_{kind if kind == 'in' else 'ref'}{'.opt' if kind == 'opt' else '.csv'}"
            for kind in ("in", "ref", "opt")}


def read_opt(path) -> dict:
    """A ``_ref.opt`` file: ``Key, value`` lines -> {key: float}; ScenarioError with ``file:line``."""
    path = Path(path)
    out = {}
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        key, _, value = line.partition(",")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise ScenarioError(f"{path}:{n}: expected 'Key, number', got {line.strip()!r}") from None
    for key in ("StopTime", "StepSize"):
        if key not in out:
            raise ScenarioError(f"{path}:1: no {key} (a _ref.opt has {', '.join(OPT_KEYS)})")
    return out


def parse_set(texts) -> dict:
    """``--set NAME=VALUE`` texts -> {name: number or text}; ScenarioError for one without '='."""
    out = {}
    for text in texts or ():
        name, sep, value = text.partition("=")
        if not sep or not name:
            raise ScenarioError(f"--set {text}: expected NAME=VALUE (a parameter of the FMU and its start value)")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            out[name.strip()] = value
    return out


def _model(fmu):
    from fmpy import read_model_description

    fmu = Path(fmu)
    if not fmu.is_file():
        raise ScenarioError(f"{fmu}: no such FMU")
    try:
        md = read_model_description(str(fmu))
    except Exception as exc:  # noqa: BLE001 - any unreadable archive is one line
        raise ScenarioError(f"{fmu}: not an FMU fmpy can read: {exc}") from None
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        raise ScenarioError(f"{fmu}: not an FMI 2.0 co-simulation FMU (FMI {md.fmiVersion}"
                            f"{', model exchange only' if md.coSimulation is None else ''})")
    return md


def run_fmu(fmu, folder, start_values=None, opt=None):
    """The outputs of a fmpy run of ``fmu`` with ``folder``'s inputs and time grid (``opt``:
    StartTime, StopTime, StepSize; default the folder's ``_ref.opt``): a structured array, time
    first, every Real output, sampled every reference interval."""
    from fmpy import simulate_fmu

    md = _model(fmu)
    paths = files(fmu, folder)
    if not paths["in"].is_file():
        raise ScenarioError(f"{paths['in']}: no inputs (time and one column per input of {Path(fmu).name})")
    inputs = read_csv(paths["in"])
    names = {v.name: v for v in md.modelVariables}
    for n in inputs.dtype.names[1:]:
        if n not in names or names[n].causality != "input":
            raise ScenarioError(f"{paths['in']}:1: {n!r} is not an input of {Path(fmu).name}")
    opt = opt or read_opt(paths["opt"])
    values = dict(start_values or {})
    for n in values:
        if n not in names:
            raise ScenarioError(f"start value {n}: {Path(fmu).name} has no variable {n!r}")
    step = opt["StepSize"]
    every = max(1, int(round(regress.REFERENCE_INTERVAL / step)))
    outputs = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    try:  # fmpy prints a warning per input not in _in.csv: those keep their start values (docs)
        with contextlib.redirect_stdout(io.StringIO()):
            return simulate_fmu(str(fmu), fmi_type="CoSimulation", start_time=opt.get("StartTime", 0.0),
                                stop_time=opt["StopTime"], step_size=step, output_interval=every * step,
                                input=inputs if inputs.dtype.names[1:] else None, output=outputs,
                                start_values=values)
    except Exception as exc:  # noqa: BLE001 - the FMU's failure, said in one line
        raise ScenarioError(f"{Path(fmu).name}: the run failed: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None


def _start_values(folder, given) -> dict:
    return {**regress.load_suite(folder).start_values, **(given or {})}


def update(fmu, folder, start_values=None, stop=None, step=None) -> list[Path]:
    """Run ``fmu`` on ``folder``'s ``_in.csv`` and write ``_ref.csv`` (the suite's signals, else
    every Real output), ``_ref.opt`` (kept if there is one; else from 0 to ``stop``, default the
    inputs' last time, in steps of ``step``, default DEFAULT_STEP) and ``record.json``."""
    folder = Path(folder)
    paths = files(fmu, folder)
    suite = regress.load_suite(folder)
    if paths["opt"].is_file() and stop is None and step is None:
        opt = read_opt(paths["opt"])
    else:
        if not paths["in"].is_file():
            raise ScenarioError(f"{paths['in']}: no inputs (time and one column per input of {Path(fmu).name})")
        t_in = read_csv(paths["in"])["time"]
        opt = {"StartTime": 0.0, "StopTime": float(stop if stop is not None else t_in[-1]),
               "StepSize": float(step or DEFAULT_STEP), "RelTol": suite.band.height}
    values = _start_values(folder, start_values)
    res = run_fmu(fmu, folder, values, opt)
    signals = suite.signals or res.dtype.names[1:]
    unknown = [s for s in signals if s not in res.dtype.names]
    if unknown:
        raise ScenarioError(f"{folder / regress.SUITE_FILE}: {Path(fmu).name} has no Real output {unknown[0]!r}")
    regress._write_csv(paths["ref"], {"time": res["time"], **{s: res[s] for s in signals}})
    regress.write_opt(paths["opt"], opt["StopTime"], opt["StepSize"], suite.band.height, opt.get("StartTime", 0.0))
    record = folder / f"{Path(fmu).stem}_{regress.RECORD_FILE}"
    record.write_text(json.dumps({"fmu": Path(fmu).name, "fmu_sha256": provenance.sha256(Path(fmu).read_bytes()),
                                  "guid": _model(fmu).guid, "start_values": values,
                                  "ssmm": provenance.environment()["ssmm"], "signals": list(signals)},
                                 indent=2) + "\n", encoding="utf-8")
    return [paths["ref"], paths["opt"], record]


def check(fmu, folder, start_values=None) -> list:
    """Every signal of ``_ref.csv`` of a fresh run of ``fmu``, checked (regress.SignalCheck)."""
    folder = Path(folder)
    paths = files(fmu, folder)
    for kind in ("ref", "opt"):
        if not paths[kind].is_file():
            raise ScenarioError(f"{paths[kind]}: no reference for {Path(fmu).name} (record it: ssmm regress-fmu "
                                f"{Path(fmu).name} --references {folder} --update)")
    reference = read_csv(paths["ref"])
    res = run_fmu(fmu, folder, _start_values(folder, start_values))
    return regress.compare_checks(res, reference, regress.load_suite(folder), Path(fmu).stem, str(paths["ref"]))

