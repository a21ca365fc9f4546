"""One machine, compiled once: an instrumented ``ssmm run straight`` (the Cat 262C, and a machine
file written here) parses each machine file at most once per copy of the code in the process (the
host's ``ssmm_core`` and each FMU's private copy, which runs the physics it was built with), builds
one Model per (machine, build options) per copy, and solves the start's equilibrium once per run
(the host solves it and hands it on to the plant FMU as its ``start_state``).

Counted with the audit events the core raises (``sys.addaudithook``: ``ssmm.machine.parse``,
``ssmm.model.build``, ``ssmm.equilibrium.solve``), from every copy of the code in the process.
A behaviour check of the architecture (how often work is done), not of the physics; the physics of
the handed-on start is checked by the references the FMU runs are compared with (``ssmm regress``,
tests/test_core_run.py), which are unchanged by it.
"""
import collections
import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")

from fmu_helpers import fmu_dir, fmus  # noqa: E402,F401 (fixtures)
from ssmm_core.parsers import machine as machines  # noqa: E402

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]

#: runs ``ssmm ARGS`` in this process with an audit hook, then writes the ssmm.* events as JSON
_COUNTED_RUN = r"""
import json, sys
events = []

def hook(event, args):
    if event.startswith("ssmm."):
        events.append([event, *[a if isinstance(a, str) else repr(a) for a in args]])

sys.addaudithook(hook)
from harness import cli
rc = cli.main(sys.argv[2:])
with open(sys.argv[1], "w", encoding="utf-8") as fh:
    json.dump({"rc": rc, "events": events}, fh)
"""


def _counted_run(tmp_path, *args):
    out = tmp_path / "events.json"
    proc = subprocess.run([sys.executable, "-c", _COUNTED_RUN, str(out), *args], capture_output=True, text=True,
                          cwd=tmp_path, timeout=1500)
    assert proc.returncode == 0 and out.is_file(), proc.stderr[-3000:]
    record = json.loads(out.read_text(encoding="utf-8"))
    assert record["rc"] == 0, proc.stderr[-3000:]
    return record["events"]


def _copy(module: str) -> str:
    """The copy of the code an event came from: 'host' (ssmm_core) or the FMU's private package."""
    top = module.split(".")[0]
    return "host" if top == "ssmm_core" else top


def _check(events, user_file=None):
    parses = collections.Counter((_copy(e[1]), Path(e[2]).name) for e in events if e[0] == "ssmm.machine.parse")
    builds = collections.Counter((_copy(e[1]), e[2], e[3]) for e in events if e[0] == "ssmm.model.build")
    solves = [e for e in events if e[0] == "ssmm.equilibrium.solve"]
    copies = {c for c, _ in parses}
    assert "host" in copies and len(copies) >= 4, f"expected the host and the FMUs' copies: {sorted(copies)}"
    twice = {k: n for k, n in parses.items() if n > 1}
    assert not twice, f"machine files parsed more than once in one copy of the code: {twice}"
    rebuilt = {k: n for k, n in builds.items() if n > 1}
    assert not rebuilt, f"the same Model built more than once in one copy of the code: {rebuilt}"
    assert len(solves) == 1, f"the start's equilibrium solved {len(solves)} times in one run: {solves}"
    if user_file is not None:  # nothing falls back to the default machine
        assert ("host", user_file.name) in parses
        cat = {k: n for k, n in parses.items() if k[1].startswith("cat262c") and k[0] != "host"}
        assert not cat, f"an FMU of {user_file.name} parsed the Cat 262C's file: {cat}"
        cat_models = {k: n for k, n in builds.items() if k[1] == "Cat 262C" and k[0] != "host"}
        assert not cat_models, f"an FMU of {user_file.name} built the Cat 262C's Model: {cat_models}"
    return parses, builds


def test_a_cat_run_compiles_the_machine_once(tmp_path, fmu_dir):
    events = _counted_run(tmp_path, "run", "straight", "--no-plots", "--out", str(tmp_path / "straight"),
                          "--fmus", str(fmu_dir))
    parses, builds = _check(events)
    assert parses[("host", "cat262c.toml")] == 1
    run = json.loads((tmp_path / "straight" / "run.json").read_text(encoding="utf-8"))
    assert run["initial_state"]["equilibrium"] is True  # the host's solve, reported once


def test_a_users_machine_run_compiles_its_file_once(tmp_path):
    """A machine file of the user's own (the Cat's with another base mass, its own name): parsed
    once per copy; no FMU reads the Cat 262C's file or builds its Model (the host may load the
    Cat once, to tell whether the run's machine is the thesis's: the report's thesis rows)."""
    text = (machines.DATA / "cat262c.toml").read_text(encoding="utf-8")
    text = text.replace('name = "Cat 262C"', 'name = "My loader"', 1)
    assert 'name = "My loader"' in text
    mine = tmp_path / "my_loader.toml"
    mine.write_text(_scaled_base_mass(text, 1.1), encoding="utf-8")
    # the FMUs first, in their own process: a build imports each FMU's staged copy of the code
    # and drops it when done, so a run that builds its FMUs parses the file once more, there
    build = subprocess.run([sys.executable, "-m", "harness.cli", "build", "--machine", str(mine), "--out",
                            str(tmp_path / "fmus")], capture_output=True, text=True, cwd=tmp_path, timeout=1500)
    assert build.returncode == 0, build.stderr[-3000:]
    events = _counted_run(tmp_path, "run", "straight", "--no-plots", "--machine", str(mine),
                          "--out", str(tmp_path / "mine"), "--fmus", str(tmp_path / "fmus"))
    _check(events, user_file=mine)


def _scaled_base_mass(text: str, factor: float) -> str:
    """The machine file with its [base] mass times ``factor`` (checked: the line exists)."""
    lines = text.splitlines()
    section = None
    for i, line in enumerate(lines):
        stripped = line.strip()
        if stripped.startswith("["):
            section = stripped.split("]")[0].strip("[ ")
        elif section == "base" and stripped.startswith("mass"):
            value = float(stripped.split("=", 1)[1].split("#")[0])
            lines[i] = f"mass = {value * factor!r}"
            return "\n".join(lines) + "\n"
    raise AssertionError("no [base] mass in the machine file")
