"""``ssmm rerun RUN_DIR [--out DIR]``: run a run folder again from its ``run.json`` and
``scenario.toml`` alone, and say whether it reproduced.

The scenario text, the machine, the configuration and the command-line overrides come from
the folder (the provenance ``run.json`` records, :mod:`harness.cosim.provenance`); the FMUs are
those of this installation, for that machine (built or rebuilt as for ``ssmm run``). Before
anything runs, the folder's files are checked (each missing or unreadable one, and each entry
in which run.json's top level disagrees with its provenance, is one line). Reproduced means ``results.csv`` is
byte-for-byte the same. Either way, every provenance entry that differs between the recorded
run and the new one is listed (a dependency's version, the machine file's digest, a parameter):
where the results differ, that list is where to look.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from harness.cosim import experiment, folder, provenance
from harness.fmu import build
from harness.scenarios import ScenarioError, load_scenario, set_value
from ssmm_core.parsers import machine as machines


def _read_json(path: Path, problems: list):
    """The object in ``path``, or None with the reason in ``problems`` (one line naming the file)."""
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        problems.append(f"{path}: missing (give a folder written by 'ssmm run')")
    except json.JSONDecodeError as exc:
        problems.append(f"{path}:{exc.lineno}: not valid JSON ({exc.msg}; cut short?)")
    except (OSError, UnicodeDecodeError) as exc:
        problems.append(f"{path}: unreadable ({exc.__class__.__name__}: {exc})")
    else:
        if isinstance(meta, dict) and isinstance(meta.get("provenance"), dict):
            return meta
        problems.append(f"{path}: records no provenance (written by an earlier ssmm): cannot re-run it")
    return None


def _check_results(path: Path, problems: list):
    """A line in ``problems`` if the recorded results.csv is missing or unreadable."""
    try:
        with open(path, encoding="utf-8") as fh:
            fh.readline()
    except FileNotFoundError:
        problems.append(f"{path}: missing (the recorded results the new run is compared with)")
    except (OSError, UnicodeDecodeError) as exc:
        problems.append(f"{path}: unreadable ({exc.__class__.__name__}: {exc})")


def disagreements(meta: dict, scenario_text: bytes | None = None) -> list[str]:
    """Where run.json's top level disagrees with the provenance it records (an edited run.json:
    which of the two was run is then unknown): one line per entry. The top level's components
    (FMU, every parameter given), machine, communication step and record interval, and the
    digest of ``scenario_text`` (the folder's scenario.toml), against the provenance's."""
    recorded = meta["provenance"]
    lines = []

    def differ(entry, top, prov):
        if top != prov:
            lines.append(f"{entry}: top level {top!r}, provenance {prov!r}")

    machine = recorded.get("invocation", {}).get("machine")
    if machine is not None:
        differ("machine", meta.get("machine"), machine)
    differ("communication_step", meta.get("communication_step"), recorded.get("communication_step"))
    differ("requested_record_interval", meta.get("requested_record_interval"), recorded.get("record_interval"))
    top, prov = meta.get("components") or {}, recorded.get("components") or {}
    differ("components (names)", sorted(top), sorted(prov))
    for name in sorted(set(top) & set(prov)):
        differ(f"components.{name}.fmu", top[name].get("fmu"), prov[name].get("fmu"))
        given, full = top[name].get("parameters") or {}, prov[name].get("parameters") or {}
        for key in sorted(given):
            differ(f"components.{name}.parameters.{key}", given[key], full.get(key))
    if scenario_text is not None:
        differ("scenario.toml (SHA-256)", provenance.sha256(scenario_text), recorded.get("scenario_sha256"))
    return lines


def recorded_run(run_dir: Path):
    """(run.json, the provenance it records, the run's machine) of a run folder, checked before
    anything runs: ScenarioError with one line per problem (a missing or unreadable run.json,
    scenario.toml or results.csv; a machine that cannot be loaded; a top level that disagrees
    with the provenance, :func:`disagreements`), each naming its file."""
    meta_path, scenario_path = run_dir / "run.json", run_dir / "scenario.toml"
    problems = []
    if not run_dir.is_dir():
        raise ScenarioError(f"{run_dir}: no such folder (give a folder written by 'ssmm run')")
    meta = _read_json(meta_path, problems)
    try:
        text = scenario_path.read_bytes()
    except FileNotFoundError:
        text = None
        problems.append(f"{scenario_path}: missing (give a folder written by 'ssmm run')")
    except OSError as exc:
        text = None
        problems.append(f"{scenario_path}: unreadable ({exc.__class__.__name__}: {exc})")
    _check_results(run_dir / "results.csv", problems)
    machine = None
    if meta is not None:
        problems += [f"{meta_path}: {line}" for line in disagreements(meta, text)]
        machine = meta["provenance"].get("invocation", {}).get("machine") or meta.get("machine")
        try:  # a shipped name or a file's path
            machines.load(machine)
        except (ValueError, OSError) as exc:
            problems.append(f"{meta_path}: the run's machine {machine!r}: {exc}")
    if text is not None and not problems:
        try:
            load_scenario(scenario_path, machine)
        except ScenarioError as exc:
            problems.append(str(exc))
    if problems:
        raise ScenarioError("\n".join(problems))
    return meta, meta["provenance"], machine


def rerun(run_dir, out_dir=None, fmu_dir=None, force=False) -> tuple[bool, list, Path]:
    """Run a recorded run again, on the machine and scenario it records (``ssmm rerun``).
    Everything is checked (:func:`recorded_run`) before anything runs.

    Parameters
    ----------
    run_dir : str or path-like
        The recorded run's folder (run.json, scenario.toml, results.csv).
    out_dir : str or path-like, optional
        Where the new run goes (default ``<run_dir>-rerun``).
    fmu_dir : str or path-like, optional
        The FMUs to run (default: the recorded machine's folder).
    force : bool, optional
        Replace an earlier run in ``out_dir`` (else refused).

    Returns
    -------
    reproduced : bool
        Whether the new results.csv is bit-identical to the recorded one.
    differences : list of tuple
        ``(entry, recorded value, value now)`` of every provenance entry that differs.
    out_dir : Path
        The new run's folder.
    """
    run_dir = Path(run_dir)
    meta, recorded, machine = recorded_run(run_dir)
    invocation = recorded.get("invocation", {})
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
    with folder.claim(out_dir, force):  # refused before the FMUs are built
        experiment.ensure_fmus(fmu_dir, machine=machine)
        experiment.run_scenario(scenario, out_dir, fmu_dir, invocation=invocation, machine=machine, force=force)
    now = json.loads((out_dir / "run.json").read_text(encoding="utf-8"))["provenance"]
    same = (run_dir / "results.csv").read_bytes() == (out_dir / "results.csv").read_bytes()
    return same, provenance.differences(recorded, now), out_dir


#: the provenance entries of a component's FMU that say which sources it was built from
FMU_IDENTITY = ("fmu", "guid", "bundle_digest", "sources_digest")


def fmu_sameness(differences: list) -> tuple[str, list]:
    """(a sentence saying whether the FMUs are the same, ``differences`` without the archive
    digests when they are). The same FMUs: every component's name, GUID, bundle and sources
    digests agree. Their ``fmu_sha256`` may still differ: it also covers the compiled code packed
    at build time (its compile time, numba's index), which changes with every build."""
    def part(key):
        parts = key.split(".")
        return parts[2] if len(parts) == 3 and parts[0] == "components" else None

    changed = sorted({key.split(".")[1] for key, _, _ in differences if part(key) in FMU_IDENTITY})
    if changed:
        return f"different FMUs: {', '.join(changed)} (built from other sources)", differences
    kept = [d for d in differences if part(d[0]) != "fmu_sha256"]
    return "same FMUs (built from the same sources: GUIDs and sources digests equal)", kept


def summary(same: bool, differences: list, out_dir: Path) -> str:
    head = (f"reproduced bit-identically: {out_dir / 'results.csv'} equals the recorded results.csv" if same
            else f"NOT reproduced: {out_dir / 'results.csv'} differs from the recorded results.csv")
    fmus, differences = fmu_sameness(differences)
    head = f"{head}; {fmus}"
    if not differences:
        return head + "; the provenance is the same" + ("" if same else " (so is everything it records)")
    lines = [f"  {key}: recorded {old!r}, now {new!r}" for key, old, new in differences]
    return head + "; provenance entries that differ:\n" + "\n".join(lines)
