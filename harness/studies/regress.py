"""Regression of FMU outputs against committed reference results (fmi-cross-check layout).

``tests/reference/<scenario>/`` holds ``<scenario>_ref.csv`` (time and at most 10 key signals,
quoted names), ``<scenario>_in.csv`` (the system inputs) and ``<scenario>_ref.opt`` (start,
stop, step). ``ssmm regress --update`` regenerates them from fresh three-FMU runs;
``ssmm regress`` re-runs each scenario and checks every key signal against a band around the
reference (``fmpy.util.validate_signal``: the reference's min/max over ``BAND_SAMPLES`` samples of
a grid through the reference's samples and their midpoints, widened by ``BAND_HEIGHT`` of the signal's range), at the
reference's sample times, printing which signals left the band and by how much.
"""
from __future__ import annotations

import csv
import tempfile
from pathlib import Path

import numpy as np

from harness.cosim import experiment
from harness.results import read_csv  # also read as regress.read_csv by the sweep and the tests
from harness.scenarios import load_scenario

REFERENCE_DIR = Path(__file__).resolve().parents[2] / "tests" / "reference"
SCENARIOS = ("straight", "turn", "straight_loaded", "turn_loaded", "circle")
KEY_SIGNALS = ("plant.base.position.x", "plant.base.position.y", "plant.base.yaw", "plant.base.velocity_world.x",
               "plant.arm[1].angle", "pid.torque", "plant.contact.total_normal_force",
               "plant.wheel[1].normal_force", "plant.wheel[2].normal_force", "drivetrain.wheel[1].torque")
INPUT_SIGNALS = ("joystick.accelerator", "joystick.linear", "joystick.turn", "arm.reference")
REFERENCE_INTERVAL = 0.02  # s between reference samples
BAND_SAMPLES, BAND_HEIGHT = 20, 0.02
ABS_FLOOR = 1e-9  #: SI units: an excess below it is round-off, not a difference


def _write_csv(path, columns: dict):
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, quoting=csv.QUOTE_NONNUMERIC)
        writer.writerow(list(columns))
        writer.writerows(np.column_stack(list(columns.values())).tolist())


def _fresh_run(name, fmu_dir, out_dir):
    scenario = load_scenario(name)
    experiment.run_scenario(scenario, out_dir, fmu_dir, progress=False)
    return scenario, read_csv(Path(out_dir) / "results.csv")


def update_references(fmu_dir, names=SCENARIOS, ref_dir=REFERENCE_DIR) -> list[Path]:
    """Re-run the scenarios and write their reference files; returns the files written."""
    written = []
    for name in names:
        with tempfile.TemporaryDirectory() as tmp:
            scenario, res = _fresh_run(name, fmu_dir, tmp)
        every = max(1, int(round(REFERENCE_INTERVAL / scenario.record_interval)))
        rows = res[::every]
        folder = Path(ref_dir) / name
        folder.mkdir(parents=True, exist_ok=True)
        ref = folder / f"{name}_ref.csv"
        _write_csv(ref, {"time": rows["time"], **{s: rows[s] for s in KEY_SIGNALS}})
        _write_csv(folder / f"{name}_in.csv", {"time": rows["time"], **{s: rows[s] for s in INPUT_SIGNALS}})
        (folder / f"{name}_ref.opt").write_text(
            f"StartTime, 0.0\nStopTime, {scenario.duration!r}\nStepSize, {scenario.step!r}\n"
            f"RelTol, {BAND_HEIGHT!r}\n", encoding="utf-8")
        written += [ref, folder / f"{name}_in.csv", folder / f"{name}_ref.opt"]
    return written


def compare(result, reference) -> list[tuple]:
    """[(signal, fraction of samples outside the band, largest excess beyond the band)]."""
    from fmpy.util import validate_signal

    out = []
    t = reference["time"]  # compare at the reference's samples: both runs share the time grid
    for name in reference.dtype.names[1:]:
        y = np.interp(t, result["time"], result[name])
        # a band grid holding every (uniform) reference sample and one point between two, so that
        # a sharp peak of the reference lies inside its own band
        t_band, lo, hi, outside = validate_signal(t, y, t.copy(), reference[name], num=2 * len(t) - 1,
                                                  dx=BAND_SAMPLES, dy=BAND_HEIGHT)
        lo_i, hi_i = np.interp(t, t_band, lo), np.interp(t, t_band, hi)
        excess = np.maximum(lo_i - y, y - hi_i)
        # a signal that is zero up to round-off in both runs (the sideways drift of a symmetric
        # machine, ~1e-17 m) has a band of its own round-off: below ABS_FLOOR is no difference
        outside = outside & (excess > ABS_FLOOR)
        out.append((name, float(outside.mean()), float(max(excess[outside].max(), 0.0)) if outside.any() else 0.0))
    return out


def check(name, fmu_dir, ref_dir=REFERENCE_DIR):
    """Compare a fresh run of ``name`` with its reference: the signals that left the band."""
    reference = read_csv(Path(ref_dir) / name / f"{name}_ref.csv")
    with tempfile.TemporaryDirectory() as tmp:
        _, result = _fresh_run(name, fmu_dir, tmp)
    return [row for row in compare(result, reference) if row[1] > 0]


def reference_names(ref_dir=REFERENCE_DIR) -> list[str]:
    """The scenarios that have a regression reference."""
    return sorted(p.name for p in Path(ref_dir).iterdir() if (p / f"{p.name}_ref.csv").is_file())


def check_all(fmu_dir, names=None, ref_dir=REFERENCE_DIR) -> dict:
    """Check every reference (or ``names``); print a line per scenario; return the failures."""
    names = names or reference_names(ref_dir)
    failures = {}
    for name in names:
        bad = check(name, fmu_dir, ref_dir)
        if bad:
            failures[name] = bad
            print(f"FAIL {name}:")
            for signal, frac, excess in bad:
                print(f"     {signal}: {100 * frac:.1f} % of samples outside the band, by up to {excess:.4g}")
        else:
            print(f"ok   {name}")
    return failures
