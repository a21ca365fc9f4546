"""Regression suites of a user's own (``ssmm regress --references DIR``), of a single FMU
(``ssmm regress-fmu``), and what CI reads from them (exit codes, JUnit XML, the HTML report).

* behaviour of the band (synthetic signals, no FMU): a run equal to its reference is inside, one
  shifted by 3 % of the signal's range leaves the 2 % band by 1 % of the range at the peak, a
  round-off difference below the floor is no difference;
* the suite file (DIR/regress.toml): per-signal bands, one-line errors with file:line; the project's
  own suite file reproduces today's signals and band (a guard: the committed _ref.csv headers and
  _ref.opt are the independent record of them);
* the signals derived from a machine follow its file (six wheels, two arm joints);
* a user suite in a temporary folder (a machine file written here, two scenario files): --update
  records it, a re-run passes, a lower accelerator (0.30 -> 0.20, physics: the drive's command
  rises at its acceleration limit to the lower target and holds there, so the machine ends
  slower) fails on the speed with the JUnit failure and the report's overlay naming it, a deleted
  reference is exit 2 with one line;
* our plant FMU alone (regress-fmu) against a reference recorded from it passes, and a heavier
  load (a start value) fails on the wheels' normal forces (physics: more weight on them);
* the CI recipe of docs/regression.md, run from the built wheel in a fresh virtual environment.
"""
import json
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from fmu_helpers import REPO, fmu_dir, fmus  # noqa: F401 - session fixtures
from harness.cli import main
from harness.cosim.experiment import arm_holding_torques
from harness.cosim.provenance import sha256
from harness.results import read_csv, regress_report
from harness.scenarios import ScenarioError
from harness.studies import regress, regress_fmu
from ssmm_core.parsers import machine as machines

SCENARIO = """description = "{description}"
duration = "1.5 s"

[joystick]
instants = [0, 0.2, 0.6]
values = [0, 0, 1]
accelerator = 0.30
linear = {linear}
turn = {turn}

[arm]
reference = "-30 deg"
"""


def write_user_repository(root: Path) -> Path:
    """A user's repository: machine.toml (the Cat 262C's file with a heavier base and larger
    wheels), scenarios/forward.toml and scenarios/spin.toml (1.5 s each), and
    references/regress.toml naming the machine."""
    text = machines.resolve("cat262c").read_text(encoding="utf-8")
    text = re.sub(r"(?m)^mass = 2389\.0 ", "mass = 2500.0 ", text, count=1)
    text = re.sub(r"(?m)^radius = 0\.45 ", "radius = 0.46 ", text, count=1)
    assert "mass = 2500.0" in text and "radius = 0.46" in text
    (root / "scenarios").mkdir(parents=True)
    (root / "references").mkdir()
    (root / "machine.toml").write_text(text, encoding="utf-8")
    (root / "scenarios" / "forward.toml").write_text(
        SCENARIO.format(description="Forward at 0.3", linear=1.0, turn=0.0), encoding="utf-8")
    (root / "scenarios" / "spin.toml").write_text(
        SCENARIO.format(description="Turn in place", linear=0.0, turn=1.0), encoding="utf-8")
    (root / "references" / "regress.toml").write_text('machine = "../machine.toml"\n', encoding="utf-8")
    return root


def _sine(n=101, shift=0.0):
    t = np.linspace(0.0, 2.0, n)
    return t, np.sin(np.pi * t), np.sin(np.pi * t) + shift


# --------------------------------------------------------------------------- the band (fast)

def test_band_passes_an_equal_run_and_fails_a_shifted_one_by_the_excess():
    """Behaviour: the band is the reference +- 2 % of its range (2): a shift of 3 % of the range
    leaves it by 1 % of the range, most at the peaks (t = 0.5 s, 1.5 s)."""
    t, ref, same = _sine()
    assert regress.check_signal(t, ref, t, same).passed
    _, _, shifted = _sine(shift=0.03 * 2.0)
    c = regress.check_signal(t, ref, t, shifted, scenario="s", signal="y")
    assert not c.passed and 0 < c.fraction < 1
    assert c.excess == pytest.approx(0.01 * 2.0, rel=0.05)
    assert min(abs(c.t_worst - 0.5), abs(c.t_worst - 1.5)) < 0.05
    assert "y:" in c.message() and f"{c.t_worst:.3f}" in c.message()


def test_the_floor_hides_round_off_and_a_wider_band_passes():
    """Behaviour: a zero signal that differs by 1e-12 has a band of its own round-off; the floor
    (abs_floor) says that is no difference. A band of 5 % holds a 3 % shift."""
    t = np.linspace(0.0, 1.0, 51)
    zero = np.zeros_like(t)
    # a zero reference: fmpy's band is 0.5 wide; a tiny reference has a tiny band
    tiny = 1e-15 * np.sin(t)
    assert not regress.check_signal(t, tiny, t, tiny + 1e-12, regress.Band(floor=0.0)).passed
    assert regress.check_signal(t, tiny, t, tiny + 1e-12).passed
    assert regress.check_signal(t, zero, t, zero).passed
    _, ref, shifted = _sine(shift=0.03 * 2.0)
    assert regress.check_signal(_sine()[0], ref, _sine()[0], shifted, regress.Band(height=0.05)).passed


def test_suite_file_bands_and_errors(tmp_path):
    """Behaviour: regress.toml's top-level band, a per-signal band over it, the signals; a bad key
    or value is one ScenarioError naming the file and line."""
    (tmp_path / "regress.toml").write_text(
        'signals = ["a", "b"]\nband_height = 0.05\n\n[signal."b"]\nabs_floor = 0.1\n', encoding="utf-8")
    suite = regress.load_suite(tmp_path)
    assert suite.signals == ("a", "b")
    assert suite.band_of("a") == regress.Band(height=0.05)
    assert suite.band_of("b") == regress.Band(height=0.05, floor=0.1)
    (tmp_path / "regress.toml").write_text('signals = ["a"]\nband_hieght = 0.05\n', encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"regress\.toml:2: unknown key 'band_hieght'"):
        regress.load_suite(tmp_path)
    (tmp_path / "regress.toml").write_text('\nmachine = "../nowhere.toml"\n', encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"regress\.toml:2: machine '../nowhere.toml' is neither a file"):
        regress.load_suite(tmp_path)
    (tmp_path / "regress.toml").write_text('band_height = -1\n', encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"regress\.toml:1: band_height must be a number >= 0"):
        regress.load_suite(tmp_path)


def test_the_projects_suite_file_reproduces_todays_signals_and_band():
    """Guard against change: tests/reference/regress.toml names exactly the signals of every
    committed _ref.csv, in their order, and the band written in every _ref.opt (RelTol) with
    today's width and floor."""
    suite = regress.load_suite(regress.REFERENCE_DIR)
    assert suite.band == regress.Band(regress.BAND_HEIGHT, regress.BAND_SAMPLES, regress.ABS_FLOOR)
    assert suite.signals == regress.KEY_SIGNALS and not suite.bands
    for name in regress.SCENARIOS:
        ref = read_csv(regress.REFERENCE_DIR / name / f"{name}_ref.csv")
        assert ref.dtype.names[1:] == suite.signals
        opt = regress_fmu.read_opt(regress.REFERENCE_DIR / name / f"{name}_ref.opt")
        assert opt["RelTol"] == suite.band.height


def test_machine_signals_follow_the_machine_file():
    """Behaviour: the default signals of the six-wheel loader (two arm joints): its six wheels'
    normal forces and drive torques, both arm angles and PID torques, every one a results.csv
    column of that machine."""
    m = machines.load("six_wheel_loader")
    signals = regress.machine_signals(m)
    assert sum(s.endswith("normal_force") for s in signals) == 6
    assert sum(s.startswith("drivetrain.wheel[") for s in signals) == 6
    assert {"plant.arm[1].angle", "plant.arm[2].angle", "pid.torque", "pid2.torque"} <= set(signals)
    assert set(signals) <= set(m.csv_columns())


def test_junit_and_report_say_which_signal_left_its_band(tmp_path):
    """Behaviour: JUnit has one test case per scenario and signal, a failure only for the one
    outside, naming it; the page has the overlay of that one only and a row for each."""
    t, ref, same = _sine()
    _, _, shifted = _sine(shift=0.1)
    checks = [regress.check_signal(t, ref, t, same, scenario="a", signal="x"),
              regress.check_signal(t, ref, t, shifted, scenario="a", signal="y"),
              regress.check_signal(t, ref, t, same, scenario="b", signal="x")]
    root = ET.parse(regress_report.write_junit(checks, tmp_path / "j.xml")).getroot()
    cases = root.findall(".//testcase")
    assert [(c.get("classname").split(".")[-1], c.get("name")) for c in cases] == [("a", "x"), ("a", "y"), ("b", "x")]
    failures = root.findall(".//failure")
    assert len(failures) == 1 and failures[0].get("message").startswith("y:")
    page = regress_report.write_html(checks, tmp_path / "rep").read_text(encoding="utf-8")
    assert page.count("<img") == 1 and "a: y" in page and page.count("<tr>") == 1 + len(checks)
    # a run equal to its reference uses none of its band; one shifted by 0.1 (the band is 0.04
    # above a sine of range 2) uses 250 % of it at the peaks
    assert regress_report.band_used(checks[0]) == 0.0
    assert regress_report.band_used(checks[1]) == pytest.approx(250.0, rel=0.05)


def test_bad_input_is_exit_2_with_one_line(tmp_path, capsys):
    """Behaviour: an empty suite, an unknown reference, a missing FMU and an FMU without its
    reference are exit 2 and one line on stderr, before anything runs."""
    for argv in (["regress", "--references", str(tmp_path)],
                 ["regress", "straigt"],
                 ["regress-fmu", str(tmp_path / "none.fmu"), "--references", str(tmp_path)],
                 ["regress-fmu", str(tmp_path / "m.fmu"), "--references", str(tmp_path)]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1, err


# --------------------------------------------------------------------------- with FMUs (slow)

@pytest.fixture(scope="module")
def user_fmus(tmp_path_factory):
    """The FMUs of the user's machine, built once for the module."""
    from harness.fmu import build

    root = write_user_repository(tmp_path_factory.mktemp("machine"))
    out = tmp_path_factory.mktemp("user_fmus")
    build.build_all(out, machine=machines.load(root / "machine.toml"))
    return out


@pytest.mark.slow
def test_a_user_suite_records_passes_fails_and_says_why(tmp_path, user_fmus, capsys):
    """Behaviour and physics: a user suite (machine file, two scenarios) recorded with --update
    passes a re-run (exit 0, every JUnit case passed); the forward scenario's accelerator 0.30 ->
    0.20 makes the machine slower once its acceleration-limited command reaches the lower target
    (0.33 would still be on the same 0.7 m/s^2 ramp at 1.5 s): exit 1, the speed named in the JUnit failure and overlaid in
    the report, the unchanged spin scenario still passing; a deleted reference: exit 2, one line."""
    repo = write_user_repository(tmp_path / "repo")
    refs, fmus_arg = repo / "references", ["--fmus", str(user_fmus)]
    assert main(["regress", "--references", str(refs), "--update", str(repo / "scenarios" / "forward.toml"),
                 str(repo / "scenarios" / "spin.toml"), *fmus_arg]) == 0
    record = json.loads((refs / "forward" / "record.json").read_text(encoding="utf-8"))
    assert record["machine_sha256"] == sha256((repo / "machine.toml").read_bytes())
    assert record["scenario_file"] == "../scenarios/forward.toml" and set(record["fmus"]) >= {"SsmmDynamics.fmu"}
    signals = regress.machine_signals(repo / "machine.toml")
    assert read_csv(refs / "forward" / "forward_ref.csv").dtype.names[1:] == signals

    junit = tmp_path / "j.xml"
    assert main(["regress", "--references", str(refs), "--junit", str(junit), *fmus_arg]) == 0
    root = ET.parse(junit).getroot()
    assert len(root.findall(".//testcase")) == 2 * len(signals) and not root.findall(".//failure")

    forward = repo / "scenarios" / "forward.toml"
    forward.write_text(forward.read_text(encoding="utf-8").replace("accelerator = 0.30", "accelerator = 0.20"),
                       encoding="utf-8")
    capsys.readouterr()
    assert main(["regress", "--references", str(refs), "--junit", str(junit), "--report", str(tmp_path / "rep"),
                 *fmus_arg]) == 1
    assert "FAIL forward" in capsys.readouterr().out
    failed = {(f"{c.get('classname')}", c.get("name")) for c in ET.parse(junit).getroot().iter("testcase")
              if c.find("failure") is not None}
    assert ("regress.forward", "plant.base.velocity_world.x") in failed
    assert not [f for f in failed if f[0] == "regress.spin"]
    page = (tmp_path / "rep" / "index.html").read_text(encoding="utf-8")
    assert "<h3 id='forward-plant.base.velocity_world.x'>" in page

    (refs / "spin" / "spin_ref.csv").unlink()
    assert main(["regress", "--references", str(refs), *fmus_arg]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "spin_ref.csv" in err


def _plant_inputs(path: Path, duration=1.5, wheel_torque=1500.0):
    """The plant's _in.csv: every wheel's torque ramped to ``wheel_torque`` (N m) in 0.5 s, the
    arm held by its static holding torque (N m)."""
    t = np.arange(0.0, duration + 1e-9, 0.02)
    wheel = wheel_torque * np.minimum(t / 0.5, 1.0)
    columns = {"time": t, **{f"wheel[{k}].torque": wheel for k in range(1, 5)},
               "arm[1].torque": np.full_like(t, arm_holding_torques()[0])}
    regress._write_csv(path, columns)


def test_regress_fmu_on_the_plant_alone(fmu_dir, tmp_path, capsys):  # noqa: F811
    """Behaviour and physics: the plant FMU alone (fmpy, _in.csv of wheel and arm torques) against
    a reference recorded from it passes; a 300 kg load (a start value of load_mass) fails, the
    wheels' normal forces among the signals that left their band (the load's weight is on them)."""
    shutil.copy(fmu_dir / "SsmmDynamics.fmu", tmp_path / "SsmmDynamics.fmu")
    fmu, refs = str(tmp_path / "SsmmDynamics.fmu"), tmp_path / "refs"
    refs.mkdir()
    _plant_inputs(refs / "SsmmDynamics_in.csv")
    (refs / "regress.toml").write_text('signals = ["base.position.x", "base.pitch", "wheel[1].normal_force", '
                                       '"wheel[2].normal_force", "contact.total_normal_force"]\n', encoding="utf-8")
    assert main(["regress-fmu", fmu, "--references", str(refs), "--update"]) == 0
    assert regress_fmu.read_opt(refs / "SsmmDynamics_ref.opt")["StopTime"] == pytest.approx(1.5)
    assert main(["regress-fmu", fmu, "--references", str(refs), "--junit", str(tmp_path / "j.xml")]) == 0
    assert len(ET.parse(tmp_path / "j.xml").getroot().findall(".//testcase")) == 5
    capsys.readouterr()
    assert main(["regress-fmu", fmu, "--references", str(refs), "--set", "load_mass=300",
                 "--junit", str(tmp_path / "j.xml"), "--report", str(tmp_path / "rep")]) == 1
    failed = {c.get("name") for c in ET.parse(tmp_path / "j.xml").getroot().iter("testcase")
              if c.find("failure") is not None}
    assert "contact.total_normal_force" in failed and "wheel[1].normal_force" in failed
    assert "FAIL SsmmDynamics" in capsys.readouterr().out


# --------------------------------------------------------------------------- the CI recipe (slow)

def _recipe_commands(text: str, block: str) -> list[str]:
    """The commands of the docs' CI job of kind ``block`` ("github": the ``run:`` steps, "gitlab":
    the ``script:`` lines), in order."""
    body = re.search(rf"```yaml\n# {block}\b[^\n]*\n(.*?)```", text, re.S)
    assert body, f"docs/regression.md has no ```yaml block starting '# {block}'"
    lines = body.group(1).splitlines()
    if block == "github":
        return [line.split("run:", 1)[1].strip() for line in lines if line.strip().startswith("- run:")]
    start = next(i for i, line in enumerate(lines) if line.strip() == "script:")
    out = []
    for line in lines[start + 1:]:
        if not line.strip().startswith("- "):
            break
        out.append(line.strip()[2:])
    return out


@pytest.mark.slow
def test_the_ci_recipe_runs_from_the_wheel(tmp_path):
    """Behaviour: the CI job of docs/regression.md (the same commands for GitHub Actions and
    GitLab CI) records a user suite and checks it with ssmm installed from its wheel in a fresh
    virtual environment (its dependencies from this Python's site-packages: no network); the
    check passes, and its JUnit file holds every scenario."""
    from test_package import _seeded_cache

    text = (REPO / "docs" / "regression.md").read_text(encoding="utf-8")
    github, gitlab = _recipe_commands(text, "github"), _recipe_commands(text, "gitlab")
    assert github == gitlab and any(c.startswith("ssmm regress") for c in github)
    record = re.search(r"```console\n# record\n\$ (.*?)\n", text).group(1)
    repo = write_user_repository(tmp_path / "repo")
    source = tmp_path / "source"
    shutil.copytree(REPO, source, ignore=lambda folder, names: [
        n for n in names if n == "__pycache__" or n.endswith(".egg-info")
        or (Path(folder) == REPO and n in {".git", "build", "results"})])
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(repo / "wheels"),
                    str(source)], check=True, capture_output=True, text=True, timeout=600)
    venv = tmp_path / "venv"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NUMBA_CACHE_DIR")}
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True, env=env)
    env.update(PATH=f"{venv / 'bin'}{os.pathsep}{env['PATH']}", PIP_NO_DEPS="1", PIP_NO_INDEX="1",
               PIP_QUIET="1", SSMM_CACHE_DIR=str(_seeded_cache(tmp_path / "cache")))
    for command in [*github[:-1], record, github[-1]]:  # install, record, check
        run = subprocess.run(["bash", "-c", command], cwd=repo, env=env, capture_output=True, text=True,
                             timeout=1800)
        assert run.returncode == 0, f"{command}\n{run.stdout[-2000:]}{run.stderr[-3000:]}"
    junit = re.search(r"--junit (\S+)", github[-1]).group(1)
    names = {c.get("classname") for c in ET.parse(repo / junit).getroot().iter("testcase")}
    assert names == {"regress.forward", "regress.spin"}
    where = subprocess.run(["python", "-c", "import harness; print(harness.__file__)"], cwd=repo, env=env,
                           capture_output=True, text=True, check=True).stdout
    assert str(venv) in where  # the wheel's code ran, not this checkout's
