"""``ssmm rerun RUN_DIR [--out DIR]``: run a run folder again from its ``run.json`` and
``scenario.toml`` alone, and say whether it reproduced.

The scenario text, the machine, the configuration and the command-line overrides come from
the folder (the provenance ``run.json`` records, :mod:`harness.cosim.provenance`); the FMUs are
those of this installation, for that machine (built or rebuilt as for ``ssmm run``). Reproduced means ``results.csv`` is
byte-for-byte the same. Either way, every provenance entry that differs between the recorded
run and the new one is listed (a dependency's version, the machine file's digest, a parameter):
where the results differ, that list is where to look.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from harness.cosim import experiment, provenance
from harness.fmu import build
from harness.scenarios import ScenarioError, load_scenario, set_value
from ssmm_core.parsers import machine as machines


def recorded_run(run_dir: Path):
    """(run.json, the provenance it records) of a run folder; ScenarioError if it cannot be re-run."""
    meta_path, scenario_path = run_dir / "run.json", run_dir / "scenario.toml"
    for path in (meta_path, scenario_path):
        if not path.is_file():
            raise ScenarioError(f"{run_dir}: no {path.name} (give a folder written by 'ssmm run')")
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    if "provenance" not in meta:
        raise ScenarioError(f"{meta_path}: records no provenance (written by an earlier ssmm): cannot re-run it")
    return meta, meta["provenance"]


def rerun(run_dir, out_dir=None, fmu_dir=None) -> tuple[bool, list, Path]:
    """Re-run ``run_dir`` into ``out_dir`` (default ``<run_dir>-rerun``) on the machine it
    records, with the FMUs in ``fmu_dir`` (default: that machine's folder); return (reproduced
    bit-identically, the provenance differences, the new folder)."""
    run_dir = Path(run_dir)
    meta, recorded = recorded_run(run_dir)
    invocation = recorded.get("invocation", {})
    machine = invocation.get("machine") or meta.get("machine")  # a shipped name or a file's path
    try:
        machines.load(machine)
    except (ValueError, OSError) as exc:
        raise ScenarioError(f"{run_dir / 'run.json'}: the run's machine {machine!r}: {exc}") from None
    fmu_dir = build.default_fmu_dir(machine) if fmu_dir is None else fmu_dir
    scenario = load_scenario(run_dir / "scenario.toml", machine)
    scenario = dataclasses.replace(scenario, name=meta.get("scenario", scenario.name))
    scenario = experiment.with_configuration(scenario, invocation.get("configuration") or "default", machine)
    if invocation.get("step") is not None:
        set_value(scenario, "step", invocation["step"], "run.json invocation.step")
    if invocation.get("contact_points") is not None:
        set_value(scenario, "plant.contact_points_per_wheel", invocation["contact_points"],
                  "run.json invocation.contact_points")
    out_dir = Path(out_dir) if out_dir else run_dir.with_name(f"{run_dir.name}-rerun")
    if out_dir.resolve() == run_dir.resolve():
        raise ScenarioError(f"--out {out_dir}: the run folder itself (give another folder)")
    experiment.ensure_fmus(fmu_dir, machine=machine)
    experiment.run_scenario(scenario, out_dir, fmu_dir, invocation=invocation, machine=machine)
    now = json.loads((out_dir / "run.json").read_text(encoding="utf-8"))["provenance"]
    same = (run_dir / "results.csv").read_bytes() == (out_dir / "results.csv").read_bytes()
    return same, provenance.differences(recorded, now), out_dir


def summary(same: bool, differences: list, out_dir: Path) -> str:
    head = (f"reproduced bit-identically: {out_dir / 'results.csv'} equals the recorded results.csv" if same
            else f"NOT reproduced: {out_dir / 'results.csv'} differs from the recorded results.csv")
    if not differences:
        return head + "; the provenance is the same" + ("" if same else " (so is everything it records)")
    lines = [f"  {key}: recorded {old!r}, now {new!r}" for key, old, new in differences]
    return head + "; provenance entries that differ:\n" + "\n".join(lines)
