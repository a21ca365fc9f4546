"""What produced a run: the ``"provenance"`` entry of ``run.json``, and its comparison.

Everything needed to reproduce a run and to tell why another run differs: the ssmm version (and
the source's git commit when run from a checkout), Python, the dependencies' versions and the
platform; the machine (parameter) file and its digest; the configuration and the command-line
overrides; every component's parameters with their values, defaults included (the FMU's start
value where the system sets none); the plant's integrator, internal step and contact points;
the communication step and record interval; each FMU's GUID and digests; the digest of the
scenario's text. :func:`differences` lists the entries in which two records differ.
"""
from __future__ import annotations

import hashlib
import json
import platform
import subprocess
import sys
import zipfile
from importlib import metadata
from pathlib import Path

#: the distributions whose versions a run records (absent ones are recorded as None)
DEPENDENCIES = ("numpy", "scipy", "numba", "llvmlite", "fmpy", "pythonfmu", "matplotlib", "dask")
REPO = Path(__file__).resolve().parents[2]


def _version(name: str):
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _git_commit():
    """The checkout's commit (with "+dirty" if it has uncommitted changes), or None."""
    if not (REPO / ".git").exists():
        return None
    try:
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "")


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def environment() -> dict:
    """ssmm, Python, dependency versions, platform, and the source's commit."""
    return {"ssmm": _version("ssmm"), "git_commit": _git_commit(),
            "python": platform.python_version(), "implementation": platform.python_implementation(),
            "platform": platform.platform(), "machine": platform.machine(),
            "dependencies": {name: _version(name) for name in DEPENDENCIES}}


def fmu_record(path: Path, given: dict) -> dict:
    """An FMU's GUID and digests, and its parameters: the start values of its model description
    overlaid with the values the system gives (``given``)."""
    from fmpy import read_model_description

    md = read_model_description(str(path))
    with zipfile.ZipFile(path) as zf:
        manifest = json.loads(zf.read("resources/ssmm_fmu.json")) if "resources/ssmm_fmu.json" in zf.namelist() else {}
    parameters = {v.name: _start(v) for v in md.modelVariables if v.causality == "parameter"}
    parameters.update(given)
    return {"fmu": path.name, "guid": md.guid, "bundle_digest": manifest.get("digest"),
            "sources_digest": manifest.get("sources"), "fmu_sha256": sha256(path.read_bytes()),
            "parameters": dict(sorted(parameters.items()))}


def _start(variable):
    if variable.start is None:
        return None
    return {"Real": float, "Integer": int, "Boolean": lambda s: s in ("true", "1", True)}.get(
        variable.type, str)(variable.start)


def machine_file(plant_parameters: dict, machine=None) -> dict:
    """The machine file the run used and its digest: the plant's ``parameter_file`` when the run
    sets one (the plant FMU reads that file), else the file of the run's machine (``machine``:
    a shipped name, a file's path or a :class:`ssmm_core.parsers.machine.Machine`; None: the default).
    ``path``: the resolved path of a user's file, ``ssmm_core/data/<name>.toml (built in)`` for a
    shipped one; ``machine``: its shipped name, or None for a user's file; ``sha256``: of the
    file's bytes (None when the file cannot be read)."""
    from ssmm_core.parsers import machine as machines

    given = plant_parameters.get("parameter_file") or ""
    if given:
        path = Path(given)
        return {"path": str(path), "machine": None,
                "sha256": sha256(path.read_bytes()) if path.is_file() else None}
    m = machines.load(machine)
    shipped = machines.shipped().get(m.key) == m.path
    data = m.path.read_bytes() if m.path.is_file() else m.text.encode("utf-8")
    return {"path": f"ssmm_core/data/{m.path.name} (built in)" if shipped else str(m.path),
            "machine": m.key if shipped else None, "sha256": sha256(data)}


def record(system, scenario, fmu_dir, invocation: dict | None = None) -> dict:
    """The provenance of a run of ``system`` under ``scenario`` with the FMUs in ``fmu_dir``;
    ``invocation``: what the command line set (configuration, step, contact points)."""
    components = {c.name: fmu_record(Path(fmu_dir) / c.fmu, dict(c.parameters)) for c in system.components}
    plant = components.get("plant", {}).get("parameters", {})
    source = Path(scenario.source) if scenario.source else None  # a .toml, or an SSP archive (bytes)
    text = scenario.text.encode("utf-8") if scenario.text else (
        source.read_bytes() if source is not None and source.is_file() else b"")
    return {
        **environment(),
        "invocation": dict(invocation or {}),
        "scenario_sha256": sha256(text),
        "machine_file": machine_file(plant, system.machine),
        "integrator": plant.get("integrator"), "internal_step": plant.get("internal_step"),
        "contact_points_per_wheel": plant.get("contact_points_per_wheel"),
        "communication_step": system.step, "record_interval": scenario.record_interval,
        "components": components,
    }


def _flat(value, prefix=""):
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _flat(item, f"{prefix}.{key}" if prefix else str(key))
    else:
        yield prefix, value


def differences(recorded: dict, now: dict) -> list[tuple[str, object, object]]:
    """(entry, recorded value, value now) of every entry in which two provenance records differ."""
    a, b = dict(_flat(recorded)), dict(_flat(now))
    return [(key, a.get(key), b.get(key)) for key in sorted(set(a) | set(b)) if a.get(key) != b.get(key)]
