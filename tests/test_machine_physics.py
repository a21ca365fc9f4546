"""Machine files that parse but cannot stand are refused when they are loaded, before anything is
built: gravity that does not point down, wheels above the base, tyres that sink through the
ground, an arm its PID cannot hold, a given start far from the ground, a file that is not text.
Each is one line naming ``file:line`` (the line the test edited, found in its own text), and
``ssmm run --machine FILE`` exits 2 with that line, no traceback and no FMU built.

Behaviour checks of the refusals. The numbers in the messages are checked against formulas
written here (the static sinkage of one rim point, eq. 2.9 at rest: d = (F / K)^(2/3); the arm's
holding torque of a rod on a pin, m g l/2 cos(angle)), not against the code under test; the shipped
machines pass the same checks (every other test loads them).
"""
import math
import re
import subprocess
import sys
import tomllib

import pytest

from ssmm_core.parsers import machine as machines

CAT = (machines.DATA / "cat262c.toml").read_text(encoding="utf-8")
G = 9.81


def _edit(old: str, new: str) -> tuple[str, int]:
    """The Cat 262C's file with its first line starting ``old`` replaced by ``new``; the text and
    the edited line's number."""
    lines = CAT.splitlines()
    for i, line in enumerate(lines):
        if line.startswith(old):
            lines[i] = new
            return "\n".join(lines) + "\n", i + 1
    raise AssertionError(f"no line starting {old!r} in the Cat 262C's file")


CASES = {
    "gravity zero": (("gravity = ", "gravity = [0.0, 0.0, 0.0]"), r"\[?gravity\]?: must point down"),
    "gravity up": (("gravity = ", "gravity = [0.0, 0.0, 9.81]"), r"gravity: must point down"),
    "gravity sideways": (("gravity = ", "gravity = [9.81, 0.0, -1.0]"), r"gravity: must point down"),
    "tyres of K = 1": (("K = ", "K = 1.0"), r"\[contact\] K: one rim point .* sinks"),
    # too heavy for the ground: said at the ground's stiffness, with the machine's mass
    "wheels of density 1e9": (("density = ", "density = 1.0e9"), r"\[contact\] K: one rim point .* of the machine's "
                              r"[0-9.e+]+ kg\) sinks"),
    # said at the PID's torque limit the file sets (the limit the torque is held against)
    "an arm of 1e7 kg": (("masses = [1034.0]", "masses = [1.0e7]"), r"\[arm_pid\] torque_limit: arm joint 1 needs"),
    "a given start 3 m up": (("start = ", 'start = "given"\nbase_position = [0.0, 0.0, 3.0]'), None),
    "wheels above the base": (("    [1.0, -0.7375, -0.5],", "    [1.0, -0.7375, 0.6],"),
                              r"\[wheels\] positions: wheel 1 \(front_right\) is at z = 0\.6 m, not below"),
}


def _case(name):
    (old, new), pattern = CASES[name]
    if name == "a given start 3 m up":  # two lines: the start, and the pose that replaces the file's
        text, _ = _edit(old, 'start = "given"')
        text, line = _edit_text(text, "base_position = ", "base_position = [0.0, 0.0, 3.0]")
        return text, line, r"\[initial\] base_position: the given start puts the lowest wheel's rim at z = 2\.05 m"
    text, line = _edit(old, new)
    blamed = {"wheels of density 1e9": "K = ", "an arm of 1e7 kg": "torque_limit = ",
              "wheels above the base": "positions = "}.get(name)
    if blamed:  # the line the message names is another than the edited one
        line = next(i for i, ln in enumerate(text.splitlines(), 1) if ln.startswith(blamed))
    return text, line, pattern


def _edit_text(text, old, new):
    lines = text.splitlines()
    i = next(i for i, line in enumerate(lines) if line.startswith(old))
    lines[i] = new
    return "\n".join(lines) + "\n", i + 1


@pytest.mark.parametrize("name", CASES)
def test_a_machine_that_cannot_stand_is_refused_naming_its_line(tmp_path, name):
    text, line, pattern = _case(name)
    path = tmp_path / "mine.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(machines.MachineError) as err:
        machines.load(path)
    message = str(err.value)
    assert message.startswith(f"{path}:{line}: "), message
    assert re.search(pattern, message), message
    assert "\n" not in message


def _cat_mass() -> float:
    """The Cat 262C's mass from its file's numbers (base, four solid wheels, the arm), by hand."""
    f = tomllib.loads(CAT)
    w = f["wheels"]
    wheel = math.pi * w["radius"] ** 2 * w["width"] * w["density"]
    return f["base"]["mass"] + len(w["names"]) * wheel + sum(f["arm"]["masses"])


def test_the_sinkage_in_the_message_is_the_laws_at_rest():
    """K = 1: one point carrying a quarter of the weight sinks d = (F/K)^(2/3) (eq. 2.9 at rest)."""
    text, _, _ = _case("tyres of K = 1")
    with pytest.raises(machines.MachineError) as err:
        machines.from_text(text, "mine.toml")
    expected = (_cat_mass() * G / 4 / 1.0) ** (2.0 / 3.0)
    found = float(re.search(r"sinks ([0-9.e+]+) m", str(err.value)).group(1))
    assert found == pytest.approx(expected, rel=2e-3)  # the message gives 3 digits


def test_the_holding_torque_in_the_message_is_the_rods():
    """An arm of 1e7 kg (the rest of the machine does not load its joint) on its pin at its
    initial angle, the base level: m g (l/2) cos(angle + the joint's pitch), a rod's gravity
    torque by hand."""
    text, _, _ = _case("an arm of 1e7 kg")
    with pytest.raises(machines.MachineError) as err:
        machines.from_text(text, "mine.toml")
    f = tomllib.loads(CAT)
    length, pitch, angle = f["arm"]["lengths"][0], f["arm"]["joint_pitch"], f["initial"]["arm_angles"][0]
    expected = 1.0e7 * G * length / 2 * math.cos(math.radians(angle + pitch))
    found = float(re.search(r"needs ([0-9.e+]+) N\.m", str(err.value)).group(1))
    assert found == pytest.approx(expected, rel=2e-3)  # the message gives 4 digits


def test_a_file_that_is_not_text_is_one_line(tmp_path):
    path = tmp_path / "garbage.toml"
    path.write_bytes(b"\xff\xfe\x00binary" * 10)
    with pytest.raises(machines.MachineError) as err:
        machines.load(path)
    assert str(err.value).startswith(f"{path}: not a text file (UTF-8)")


@pytest.mark.parametrize("name", ["gravity zero", "an arm of 1e7 kg", "wheels of density 1e9"])
def test_ssmm_run_refuses_it_before_building_anything(tmp_path, name):
    text, line, _ = _case(name)
    path = tmp_path / "mine.toml"
    path.write_text(text, encoding="utf-8")
    run = subprocess.run([sys.executable, "-m", "harness.cli", "run", "straight", "--machine", str(path),
                          "--out", str(tmp_path / "out"), "--fmus", str(tmp_path / "fmus")],
                         capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert run.returncode == 2, run.stderr[-2000:]
    assert "Traceback" not in run.stderr
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"{path}:{line}:" in lines[0], run.stderr
    assert not (tmp_path / "fmus").exists()  # refused before the FMU build


@pytest.mark.parametrize("mass, expected", [("1e308 kg", "the machine cannot be built with it: inertia must be finite"),
                                            ("20000 kg", "arm joint 1 needs")])
def test_a_load_the_machine_cannot_carry_is_refused_at_its_line(tmp_path, mass, expected):
    """A scenario's load is checked like the machine (with the load at the arm tip): one line at
    the scenario's [load] mass, no array dump, exit 2, nothing built. 20 t on the Cat's 3.3 m arm:
    about m g l cos(15 deg) = 640 kN.m, beyond its PID's 50 kN.m."""
    from harness.scenarios import SCENARIO_DIR

    text = (SCENARIO_DIR / "straight.toml").read_text(encoding="utf-8")
    assert 'mass = "0 kg"' in text
    text = text.replace('mass = "0 kg"', f'mass = "{mass}"')
    line = next(i for i, ln in enumerate(text.splitlines(), 1) if ln.startswith("mass = "))
    path = tmp_path / "loaded.toml"
    path.write_text(text, encoding="utf-8")
    run = subprocess.run([sys.executable, "-m", "harness.cli", "run", str(path), "--out", str(tmp_path / "out"),
                          "--fmus", str(tmp_path / "fmus")], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert run.returncode == 2, run.stderr[-2000:]
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: {path}:{line}: ") and expected in lines[0], run.stderr
    assert not (tmp_path / "fmus").exists()
