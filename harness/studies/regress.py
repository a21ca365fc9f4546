"""Regression of FMU outputs against recorded reference results (fmi-cross-check layout).

A *reference suite* is a folder ``DIR`` with one sub-folder per scenario, ``DIR/<scenario>/``:
``<scenario>_ref.csv`` (time and the suite's signals, quoted names, every
``REFERENCE_INTERVAL``), ``<scenario>_in.csv`` (the system inputs), ``<scenario>_ref.opt``
(start, stop, step, band height), and what was run: ``scenario.toml`` (a copy of the scenario)
and ``record.json`` (the scenario's file, the machine file and its digest, the ssmm version,
the FMUs' digests). ``DIR/regress.toml`` (optional, :func:`load_suite`) chooses the machine, the
signals and the bands; without it the signals are the machine's (:func:`machine_signals`).

``ssmm regress --references DIR --update [SCENARIO ...]`` records the references from fresh
three-FMU runs; ``ssmm regress --references DIR [SCENARIO ...]`` re-runs each scenario and
checks every signal of its ``_ref.csv`` against a band around the reference
(``fmpy.util.validate_signal``: the reference's min/max over ``samples`` samples of a grid
through the reference's samples and their midpoints, widened by ``height`` of the signal's
range), at the reference's sample times; an excess below ``floor`` (SI units) is round-off.
``tests/reference`` is the project's own suite (the default ``DIR``).
"""
from __future__ import annotations

import csv
import dataclasses
import json
import re
import shutil
import tempfile
import tomllib
from pathlib import Path

import numpy as np

from harness.cosim import experiment, provenance
from harness.results import read_csv  # also read as regress.read_csv by the sweep and the tests
from harness.scenarios import SCENARIO_DIR, ScenarioError, find_scenario, load_scenario, unknown_name

REFERENCE_DIR = Path(__file__).resolve().parents[2] / "tests" / "reference"
SCENARIOS = ("straight", "turn", "straight_loaded", "turn_loaded", "circle")
#: the signals of the project's own suite (tests/reference/regress.toml names them too)
KEY_SIGNALS = ("plant.base.position.x", "plant.base.position.y", "plant.base.yaw", "plant.base.velocity_world.x",
               "plant.arm[1].angle", "pid.torque", "plant.contact.total_normal_force",
               "plant.wheel[1].normal_force", "plant.wheel[2].normal_force", "drivetrain.wheel[1].torque")
INPUT_SIGNALS = ("joystick.accelerator", "joystick.linear", "joystick.turn", "arm.reference")
REFERENCE_INTERVAL = 0.02  # s between reference samples
BAND_SAMPLES, BAND_HEIGHT = 20, 0.02
ABS_FLOOR = 1e-9  #: SI units: an excess below it is round-off, not a difference
SUITE_FILE, RECORD_FILE, SCENARIO_COPY = "regress.toml", "record.json", "scenario.toml"


# --------------------------------------------------------------------------- the suite

@dataclasses.dataclass(frozen=True)
class Band:
    """The band around a reference signal: ``height`` (fraction of the reference's range, added
    above and below), ``samples`` (its width, in samples of the band grid), ``floor`` (SI units:
    an excess below it is no difference)."""

    height: float = BAND_HEIGHT
    samples: int = BAND_SAMPLES
    floor: float = ABS_FLOOR


@dataclasses.dataclass(frozen=True)
class Suite:
    """A reference folder and its ``regress.toml``: the machine (None: --machine or the default),
    the signals (None: derived from the machine), the band, per-signal bands, and FMU start values
    (``ssmm regress-fmu``)."""

    folder: Path
    machine: str | None = None
    signals: tuple | None = None
    band: Band = Band()
    bands: dict = dataclasses.field(default_factory=dict)
    start_values: dict = dataclasses.field(default_factory=dict)

    def band_of(self, signal: str) -> Band:
        return self.bands.get(signal, self.band)


_BAND_KEYS = {"band_height": "height", "band_samples": "samples", "abs_floor": "floor"}


def _band(table: dict, base: Band, where: str) -> Band:
    values = {}
    for key, field in _BAND_KEYS.items():
        if key in table:
            value = table[key]
            ok = isinstance(value, int) and value >= 1 if field == "samples" else \
                isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 0
            if not ok:
                raise ScenarioError(f"{where}: {key} must be a {'whole number >= 1' if field == 'samples' else 'number >= 0'}, "
                                    f"got {value!r}")
            values[field] = value
    return dataclasses.replace(base, **values)


def _line(text: str, key: str) -> int:
    """The line of ``key`` in a TOML text (1 if not found): for one-line errors."""
    for n, line in enumerate(text.splitlines(), 1):
        if line.strip().startswith((key, f'"{key}"', f"[{key}", f'[signal."{key}"')):
            return n
    return 1


def load_suite(folder) -> Suite:
    """The suite of ``folder``: its ``regress.toml`` if there is one (top level: ``machine``,
    ``signals``, ``band_height``, ``band_samples``, ``abs_floor``; ``[signal."NAME"]`` tables of
    those band keys for one signal; ``[start_values]`` for ``ssmm regress-fmu``), else the
    defaults. ScenarioError with ``file:line`` for a bad entry."""
    folder = Path(folder)
    path = folder / SUITE_FILE
    if not path.is_file():
        return Suite(folder)
    text = path.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"\(at line (\d+)", str(exc))
        message = re.sub(r"\s*\(at .*\)$", "", str(exc))
        raise ScenarioError(f"{path}:{m.group(1) if m else 1}: not valid TOML: {message}") from None
    known = {"machine", "signals", "signal", "start_values", *_BAND_KEYS}
    for key in data:
        if key not in known:
            raise ScenarioError(f"{path}:{_line(text, key)}: unknown key {key!r}; known: {', '.join(sorted(known))}")
    band = _band(data, Band(), f"{path}:{_line(text, 'band')}")
    bands = {}
    for name, table in data.get("signal", {}).items():
        where = f"{path}:{_line(text, name)}"
        if not isinstance(table, dict) or set(table) - set(_BAND_KEYS):
            raise ScenarioError(f"{where}: [signal.\"{name}\"] takes {', '.join(_BAND_KEYS)}")
        bands[name] = _band(table, band, where)
    signals = data.get("signals")
    if signals is not None and (not isinstance(signals, list) or not all(isinstance(s, str) for s in signals)):
        raise ScenarioError(f"{path}:{_line(text, 'signals')}: signals must be a list of names (\"plant.base.yaw\")")
    machine = data.get("machine")
    if machine is not None:  # a file relative to the suite, or a shipped name
        from ssmm_core.parsers import machine as machines

        if (folder / str(machine)).is_file():
            machine = str(folder / machine)
        elif machine not in machines.shipped():
            raise ScenarioError(f"{path}:{_line(text, 'machine')}: machine {machine!r} is neither a file (relative "
                                f"to {folder}) nor a shipped machine ({', '.join(machines.shipped())})")
    start_values = data.get("start_values", {})
    return Suite(folder, machine, tuple(signals) if signals is not None else None, band, bands, dict(start_values))


def machine_signals(machine=None) -> tuple:
    """The signals a suite records by default for ``machine``: the base's pose (position, roll,
    pitch, yaw) and velocity (linear and angular, world frame), every wheel's normal force, every
    arm joint's angle, every drive torque and every PID torque."""
    from ssmm_core.parsers import machine as machines

    m = machines.load(machine)
    base = [f"plant.base.position.{a}" for a in "xyz"] + [f"plant.base.{a}" for a in ("roll", "pitch", "yaw")]
    base += [f"plant.base.{v}_world.{a}" for v in ("velocity", "omega") for a in "xyz"]
    return (*base, *(f"plant.wheel[{k}].normal_force" for k in m.wheels),
            *(f"plant.arm[{j}].angle" for j in m.arm_joints),
            *(f"drivetrain.wheel[{k}].torque" for k in m.wheels),
            *(f"{m.pid_name(j)}.torque" for j in m.arm_joints))


# --------------------------------------------------------------------------- comparison

@dataclasses.dataclass
class SignalCheck:
    """One signal of one scenario against its band: ``fraction`` of the reference's samples
    outside, the largest ``excess`` beyond the band (the signal's unit) at ``t_worst`` (s), the
    first sample outside at ``t_first`` (s; None when inside); the arrays, for the report."""

    scenario: str
    signal: str
    fraction: float
    excess: float
    t_worst: float | None
    t_first: float | None
    t: np.ndarray = dataclasses.field(repr=False)
    reference: np.ndarray = dataclasses.field(repr=False)
    value: np.ndarray = dataclasses.field(repr=False)
    lower: np.ndarray = dataclasses.field(repr=False)
    upper: np.ndarray = dataclasses.field(repr=False)

    @property
    def passed(self) -> bool:
        return self.fraction == 0

    def message(self) -> str:
        """One line: how much of the run left the band, where first, where and how far the most."""
        if self.passed:
            return f"{self.signal}: within its band"
        return (f"{self.signal}: {100 * self.fraction:.1f} % of samples outside the band, first at t = "
                f"{self.t_first:.3f} s, by up to {self.excess:.4g} at t = {self.t_worst:.3f} s")


def check_signal(t, reference, t_run, run, band: Band = Band(), scenario="", signal="") -> SignalCheck:
    """Check a run's signal (``run`` at ``t_run``) against the band around ``reference`` at the
    reference's sample times ``t`` (s; uniform)."""
    from fmpy.util import validate_signal

    t = np.asarray(t, dtype=float)
    y = np.interp(t, t_run, run)
    # a band grid holding every (uniform) reference sample and one point between two, so that
    # a sharp peak of the reference lies inside its own band
    t_band, lo, hi, outside = validate_signal(t, y, t.copy(), np.asarray(reference, dtype=float),
                                              num=2 * len(t) - 1, dx=band.samples, dy=band.height)
    lo_i, hi_i = np.interp(t, t_band, lo), np.interp(t, t_band, hi)
    excess = np.maximum(lo_i - y, y - hi_i)
    # a signal that is zero up to round-off in both runs (the sideways drift of a symmetric
    # machine, ~1e-17 m) has a band of its own round-off: below the floor is no difference
    outside = outside & (excess > band.floor)
    worst = int(np.argmax(np.where(outside, excess, -np.inf))) if outside.any() else None
    return SignalCheck(scenario, signal, float(outside.mean()), float(excess[worst]) if worst is not None else 0.0,
                       float(t[worst]) if worst is not None else None,
                       float(t[np.argmax(outside)]) if outside.any() else None, t, np.asarray(reference), y, lo_i, hi_i)


def compare_checks(result, reference, suite: Suite | None = None, scenario="", where="") -> list[SignalCheck]:
    """Every signal of ``reference`` (structured array: time first) in ``result``, checked;
    ScenarioError naming ``where`` for a signal the run does not have."""
    suite = suite or Suite(REFERENCE_DIR)
    missing = [n for n in reference.dtype.names[1:] if n not in result.dtype.names]
    if missing:
        raise ScenarioError(f"{where or scenario}: the run has no output {missing[0]!r} that the reference holds "
                            f"({len(missing)} missing; a reference recorded from another machine or FMU?)")
    return [check_signal(reference["time"], reference[n], result["time"], result[n], suite.band_of(n), scenario, n)
            for n in reference.dtype.names[1:]]


def compare(result, reference, suite: Suite | None = None) -> list[tuple]:
    """[(signal, fraction of samples outside the band, largest excess beyond the band)]."""
    return [(c.signal, c.fraction, c.excess) for c in compare_checks(result, reference, suite)]


# --------------------------------------------------------------------------- recording

def _write_csv(path, columns: dict):
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, quoting=csv.QUOTE_NONNUMERIC)
        writer.writerow(list(columns))
        writer.writerows(np.column_stack(list(columns.values())).tolist())


def write_opt(path, stop: float, step: float, height: float, start: float = 0.0):
    """The ``_ref.opt`` of the cross-check layout (RelTol: the band height)."""
    Path(path).write_text(f"StartTime, {start!r}\nStopTime, {stop!r}\nStepSize, {step!r}\nRelTol, {height!r}\n",
                          encoding="utf-8")


def _fresh_run(name, fmu_dir, out_dir, machine=None):
    scenario = load_scenario(name, machine)
    experiment.run_scenario(scenario, out_dir, fmu_dir, progress=False, machine=machine)
    return scenario, read_csv(Path(out_dir) / "results.csv")


def _relative(path: Path, folder: Path) -> str:
    """``path`` relative to ``folder`` (posix), so that a suite moves with its repository."""
    import os

    return Path(os.path.relpath(Path(path).resolve(), Path(folder).resolve())).as_posix()


def _record(folder: Path, source: Path, scenario, machine, fmu_dir, signals) -> dict:
    """What a reference was recorded from (``record.json``)."""
    from harness.cosim.system import FMU_FILES
    from ssmm_core.parsers import machine as machines

    m = machines.load(machine)
    shipped = machines.shipped().get(m.key) == m.path
    fmus = {f: provenance.sha256((Path(fmu_dir) / f).read_bytes()) for f in sorted(set(FMU_FILES.values()))
            if (Path(fmu_dir) / f).is_file()}
    env = provenance.environment()
    return {"scenario": scenario.name,
            "scenario_file": None if source.parent == SCENARIO_DIR else _relative(source, folder),
            "scenario_sha256": provenance.sha256(source.read_bytes()),
            "machine": m.key if shipped else _relative(m.path, folder),
            "machine_sha256": provenance.machine_file({}, m)["sha256"],
            "ssmm": env["ssmm"], "git_commit": env["git_commit"], "fmus": fmus, "signals": list(signals)}


def update_references(fmu_dir, names=SCENARIOS, ref_dir=REFERENCE_DIR, machine=None) -> list[Path]:
    """Run the scenarios (shipped names or scenario files; see :func:`scenario_sources`) on
    ``machine`` and write their references into ``ref_dir``; returns the files written."""
    suite = load_suite(ref_dir)
    machine = machine if machine is not None else suite.machine
    signals = suite.signals or machine_signals(machine)
    written = []
    for name, source in scenario_sources(names, ref_dir, recording=True).items():
        with tempfile.TemporaryDirectory(prefix="ssmm-regress-") as tmp:
            scenario, res = _fresh_run(source, fmu_dir, tmp, machine)
        unknown = [s for s in signals if s not in res.dtype.names]
        if unknown:
            raise ScenarioError(f"{Path(ref_dir) / SUITE_FILE if suite.signals else 'signals'}: the run has no "
                                f"output {unknown[0]!r} (see a run's results.csv header for the names)")
        every = max(1, int(round(REFERENCE_INTERVAL / scenario.record_interval)))
        rows = res[::every]
        folder = Path(ref_dir) / name
        folder.mkdir(parents=True, exist_ok=True)
        ref = folder / f"{name}_ref.csv"
        _write_csv(ref, {"time": rows["time"], **{s: rows[s] for s in signals}})
        _write_csv(folder / f"{name}_in.csv", {"time": rows["time"], **{s: rows[s] for s in INPUT_SIGNALS}})
        write_opt(folder / f"{name}_ref.opt", scenario.duration, scenario.step, suite.band.height)
        source = find_scenario(source)
        if source.resolve() != (folder / SCENARIO_COPY).resolve():  # re-recorded from its own copy
            shutil.copyfile(source, folder / SCENARIO_COPY)
        (folder / RECORD_FILE).write_text(json.dumps(_record(Path(ref_dir), source, scenario, machine, fmu_dir,
                                                             signals), indent=2) + "\n", encoding="utf-8")
        written += [ref, folder / f"{name}_in.csv", folder / f"{name}_ref.opt", folder / SCENARIO_COPY,
                    folder / RECORD_FILE]
    return written


# --------------------------------------------------------------------------- checking

def reference_names(ref_dir=REFERENCE_DIR) -> list[str]:
    """The scenarios that have a regression reference."""
    if not Path(ref_dir).is_dir():
        return []
    return sorted(p.name for p in Path(ref_dir).iterdir() if (p / f"{p.name}_ref.csv").is_file())


def reference_folders(ref_dir=REFERENCE_DIR) -> list[str]:
    """The sub-folders of a suite that hold a reference or what one was recorded from (a folder
    whose ``_ref.csv`` was deleted is one: checking it is an error, not a skip)."""
    if not Path(ref_dir).is_dir():
        return []
    return sorted(p.name for p in Path(ref_dir).iterdir() if p.is_dir() and (
        (p / RECORD_FILE).is_file() or any(p.glob(f"{p.name}_ref.*")) or (p / f"{p.name}_in.csv").is_file()))


def _recorded_source(folder: Path, name: str) -> str:
    """What a reference's scenario is run from: the file it was recorded from (``record.json``:
    relative to the suite, or a shipped scenario) if it is still there, else the copy beside the
    reference, else the shipped scenario of that name."""
    record = folder / name / RECORD_FILE
    if record.is_file():
        given = json.loads(record.read_text(encoding="utf-8")).get("scenario_file")
        if given and (folder / given).is_file():
            return str(folder / given)
        if given is None and (SCENARIO_DIR / f"{name}.toml").is_file():  # recorded from a shipped one
            return name
    copy = folder / name / SCENARIO_COPY
    return str(copy) if copy.is_file() else name


def scenario_sources(names, ref_dir=REFERENCE_DIR, recording=False) -> dict:
    """Reference name -> scenario to run, for ``names`` (scenario files, reference names or
    shipped scenario names; none: every reference of the suite). ScenarioError (one line) for a
    name that is none of those, or a reference that is missing when checking."""
    ref_dir = Path(ref_dir)
    known = reference_folders(ref_dir)
    if not names:
        if not known:
            raise ScenarioError(f"{ref_dir}: no references (record them: ssmm regress --references {ref_dir} "
                                f"--update SCENARIO ...)")
        names = known
    out = {}
    for given in names:
        if given.endswith(".toml") or Path(given).is_file():
            source = find_scenario(given)
            name = source.stem
            out[name] = str(source)
        elif given in known or (ref_dir / given).is_dir():
            name, out[given] = given, _recorded_source(ref_dir, given)
        elif recording:
            name, out[given] = given, str(find_scenario(given))
        else:
            raise ScenarioError(unknown_name("regression reference", given, known))
        ref = ref_dir / name / f"{name}_ref.csv"
        if not recording and not ref.is_file():
            raise ScenarioError(f"{ref}: no reference for scenario {name!r} (record it: ssmm regress "
                                f"--references {ref_dir} --update {given})")
    return out


def machine_note(ref_dir, name, machine) -> str | None:
    """A note when the machine file differs from the one the reference was recorded with."""
    from ssmm_core.parsers import machine as machines

    record = Path(ref_dir) / name / RECORD_FILE
    if not record.is_file():
        return None
    recorded = json.loads(record.read_text(encoding="utf-8")).get("machine_sha256")
    now = provenance.machine_file({}, machines.load(machine))["sha256"]
    return None if recorded in (None, now) else \
        f"note: {name}: the machine file differs from the one the reference was recorded with"


def check(name, fmu_dir, ref_dir=REFERENCE_DIR, machine=None, source=None) -> list[SignalCheck]:
    """Every signal of a fresh run of ``name`` (from ``source``: its scenario, default the
    recorded one) against its reference."""
    suite = load_suite(ref_dir)
    machine = machine if machine is not None else suite.machine
    path = Path(ref_dir) / name / f"{name}_ref.csv"
    reference = read_csv(path)
    with tempfile.TemporaryDirectory(prefix="ssmm-regress-") as tmp:
        _, result = _fresh_run(source or _recorded_source(Path(ref_dir), name), fmu_dir, tmp, machine)
    return compare_checks(result, reference, suite, name, str(path))


def print_checks(name, checks) -> bool:
    """``ok   name`` or ``FAIL name:`` and a line per signal outside its band; True if all passed."""
    bad = [c for c in checks if not c.passed]
    if not bad:
        print(f"ok   {name}")
        return True
    print(f"FAIL {name}:")
    for c in bad:
        print(f"     {c.message()}")
    return False


def check_suite(fmu_dir, names=None, ref_dir=REFERENCE_DIR, machine=None) -> list[SignalCheck]:
    """Check every reference of the suite (or ``names``); print a line per scenario; return all
    the signal checks. Every reference is looked up before anything runs."""
    sources = scenario_sources(names, ref_dir)
    machine = machine if machine is not None else load_suite(ref_dir).machine
    checks = []
    for name, source in sources.items():
        note = machine_note(ref_dir, name, machine)
        if note:
            print(note)
        found = check(name, fmu_dir, ref_dir, machine, source)
        print_checks(name, found)
        checks += found
    return checks


def check_all(fmu_dir, names=None, ref_dir=REFERENCE_DIR, machine=None) -> dict:
    """Check every reference (or ``names``); print a line per scenario; return the failures:
    scenario -> [(signal, fraction outside, largest excess)]."""
    failures = {}
    for c in check_suite(fmu_dir, names, ref_dir, machine):
        if not c.passed:
            failures.setdefault(c.scenario, []).append((c.signal, c.fraction, c.excess))
    return failures
