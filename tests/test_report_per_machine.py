"""Reports per machine (issue #32, part 4, and the provenance of item 1): a run of a user's own
machine file is reported from that file, not from the Cat 262C's numbers.

The machine is written by the test: a copy of ``ssmm_core/data/cat262c.toml`` with another wheel
radius (0.35 m), base mass, arm joint pitch (12°) and a two-link arm. Expected values are hand
formulas of the file's numbers, read with tomllib here (not through the code under test):

* the contact bumping frequency v·N/(2πr) with the file's radius and the run's mean speed;
* the holding torque of each arm joint: the static gravity torque of the links it carries,
  g · sum m_i · (horizontal lever of link i's centre from the joint), the links' elevations
  the file's pitch + the base pitch + the joint angles (planar arm of revolute-y links);
* run.json's provenance: the file's path and its SHA-256 by hashlib.

The fast tests run the scenario FMU-free (``harness.cosim.core_run``, the same system, written
here in results.csv's layout with the run.json fields the report reads); the slow one runs the
real three-FMU co-simulation with ``ssmm run straight --machine FILE``. The Cat 262C (and a copy
of its file that changes only its name) keeps the thesis rows.
"""
import csv
import hashlib
import html.parser
import json
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from harness.cosim import core_run, provenance
from harness.results import plots, report
from harness.scenarios import load_scenario
from ssmm_core.parsers import machine as machines

CAT = machines.DATA / "cat262c.toml"
RADIUS, PITCH, BASE_MASS = 0.35, 12.0, 2200.0
LENGTHS, MASSES, ANGLES = [1.8, 1.4], [620.0, 380.0], [-30.0, 20.0]


def _sub(pattern, replacement, text):
    text, n = re.subn(pattern, replacement, text, count=1, flags=re.M)
    assert n == 1, pattern
    return text


def write_user_machine(path: Path) -> Path:
    """The Cat's file with another radius, base mass, joint pitch and a two-link arm."""
    text = CAT.read_text(encoding="utf-8")
    text = _sub(r"^name = .*$", 'name = "my robot"', text)
    text = _sub(r"^radius = 0\.45\b", f"radius = {RADIUS}", text)
    text = _sub(r"^mass = 2389\.0\b", f"mass = {BASE_MASS}", text)
    text = _sub(r"^joint_pitch = 15\.0\b", f"joint_pitch = {PITCH}", text)
    text = _sub(r"^lengths = \[3\.3\]", f"lengths = {LENGTHS}", text)
    text = _sub(r"^masses = \[1034\.0\]", f"masses = {MASSES}", text)
    text = _sub(r'^axes = \["y"\]', 'axes = ["y", "y"]', text)
    text = _sub(r"^arm_angles = \[-30\.0\]", f"arm_angles = {ANGLES}", text)
    path.write_text(text, encoding="utf-8")
    return path


def core_run_folder(machine_file, out: Path, scenario="straight") -> Path:
    """A run folder of the FMU-free run: results.csv with the FMU run's header (the drivetrain's
    torque outputs, which the core run does not record, are zero) and run.json's fields the
    report reads (scenario, machine, load, the components' parameters)."""
    m = machines.load(machine_file)
    sc = load_scenario(scenario, m)
    data, extra = core_run.run_core(sc, machine=m)
    system = core_run.core_components(sc, machine=m).system
    t = data["time"]
    values = {**sc.inputs_on(t), **data}
    columns = m.csv_columns()
    out.mkdir(parents=True)
    with open(out / "results.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, quoting=csv.QUOTE_NONNUMERIC)
        w.writerow(columns)
        w.writerows(np.column_stack([values.get(c, np.zeros(len(t))) for c in columns]).tolist())
    meta = {"status": "complete", "scenario": sc.name, "description": sc.description, "machine": system.machine,
            "duration": sc.duration, "communication_step": system.step, "record_interval": sc.record_interval,
            "load_mass": sc.load_mass, "wall_time": extra["wall_time"], "real_time_factor": 1.0,
            "components": {c.name: {"fmu": c.fmu, "parameters": dict(c.parameters)} for c in system.components}}
    (out / "run.json").write_text(json.dumps(meta, default=str), encoding="utf-8")
    return out


class _Tables(html.parser.HTMLParser):
    """Every table of a page as a list of rows (lists of cell texts), and the h2 headings."""

    def __init__(self):
        super().__init__()
        self.tables, self.headings, self._cell, self._h2 = [], [], None, None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = ""
        elif tag == "h2":
            self._h2 = ""

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self.tables[-1][-1].append(self._cell)
            self._cell = None
        elif tag == "h2":
            self.headings.append(self._h2)
            self._h2 = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data
        if self._h2 is not None:
            self._h2 += data


def facts_of(page: str) -> dict:
    """{what: (machine value, simulated, unit)} of the "Machine facts" table of a report page."""
    parser = _Tables()
    parser.feed(page)
    out = {}
    for table in parser.tables:
        if table and table[0][:3] == ["what", "from the machine file", "simulated"]:
            for what, expected, simulated, unit, *_ in table[1:]:
                out[what] = (None if expected == "—" else float(expected),
                             None if simulated == "—" else float(simulated), unit)
    return out


def _columns(run_dir):
    with open(run_dir / "results.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    return {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}


def hand_holding_torques(params, angles, base_pitch, load=0.0):
    """Static torque (N m) about each revolute-y joint of a planar arm: link i at elevation
    a_i = pitch + base pitch + q_1 + ... + q_i below the horizon, its mass at its middle, the
    load at the tip; lever arms are horizontal distances l cos a."""
    g = math.sqrt(sum(v * v for v in params["gravity"]))
    arm = params["arm"]
    lengths, masses = arm["lengths"], arm["masses"]
    elevation = np.radians(arm["joint_pitch"]) + base_pitch + np.cumsum(angles)
    out = []
    for j in range(len(lengths)):
        lever, torque = 0.0, 0.0
        for i in range(j, len(lengths)):
            torque += masses[i] * (lever + 0.5 * lengths[i] * math.cos(elevation[i]))
            lever += lengths[i] * math.cos(elevation[i])
        out.append(g * (torque + load * lever))
    return out


def _steady_and_rest(scenario, cols):
    """The held linear command minus 1 s of settling, and the 2 s before the joystick moves (at
    most the later half of that time), from the scenario's joystick profile."""
    instants, values = scenario.joystick["linear"]
    held = [(a, b) for a, b, u, w in zip(instants, instants[1:], values, values[1:]) if u == w != 0]
    (t0, t1), = held
    t_on = float(instants[np.flatnonzero(np.asarray(values) != 0)[0] - 1])
    t = cols["time"]
    return (t >= t0 + 1.0) & (t <= t1), (t >= max(t_on - 2.0, 0.5 * t_on)) & (t <= t_on)


@pytest.fixture(scope="module")
def user_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("user_machine")
    file = write_user_machine(root / "my_robot.toml")
    run_dir = core_run_folder(file, root / "run")
    report.report_single_run(run_dir)
    return file, run_dir


def test_provenance_names_the_machine_file_the_run_used(tmp_path):
    file = write_user_machine(tmp_path / "robot.toml")
    digest = hashlib.sha256(file.read_bytes()).hexdigest()
    assert provenance.machine_file({}, str(file)) == {"path": str(file.resolve()), "machine": None, "sha256": digest}
    husky = machines.DATA / "husky_a200.toml"
    assert provenance.machine_file({}, "husky_a200") == {
        "path": "ssmm_core/data/husky_a200.toml (built in)", "machine": "husky_a200",
        "sha256": hashlib.sha256(husky.read_bytes()).hexdigest()}
    assert provenance.machine_file({}, None)["sha256"] == hashlib.sha256(CAT.read_bytes()).hexdigest()
    # the plant's parameter_file, when a run sets one, is the file the plant read
    assert provenance.machine_file({"parameter_file": str(file)}, "husky_a200")["sha256"] == digest


def test_a_copy_of_the_cat_with_other_masses_is_not_the_cat(tmp_path):
    same = tmp_path / "cat_renamed.toml"
    same.write_text(_sub(r"^name = .*$", 'name = "my Cat"', CAT.read_text(encoding="utf-8")) + "\n# a comment\n",
                    encoding="utf-8")
    heavier = tmp_path / "cat262c.toml"  # the Cat's file name, another arm mass
    heavier.write_text(_sub(r"^masses = \[1034\.0\]", "masses = [1100.0]", CAT.read_text(encoding="utf-8")),
                       encoding="utf-8")
    assert plots.is_thesis_machine("cat262c") and plots.is_thesis_machine(str(same))
    assert not plots.is_thesis_machine(str(heavier))
    assert not plots.is_thesis_machine(str(write_user_machine(tmp_path / "robot.toml")))
    assert not plots.is_thesis_machine("husky_a200") and not plots.is_thesis_machine("six_wheel_loader")


def test_report_of_another_machine_has_no_thesis_rows(user_run):
    file, run_dir = user_run
    page = (run_dir / "report.html").read_text(encoding="utf-8")
    assert "✓" not in page and "✗" not in page
    assert "Thesis values" not in page and "judged rows" not in page and "§4." not in page
    assert "Machine facts: my robot" in page and str(file.resolve()) in page
    facts = facts_of(page)
    assert any(w.startswith("static limit: tipping backward") for w in facts)
    assert facts["weight m·g vs total normal force at rest"][1] == pytest.approx(
        facts["weight m·g vs total normal force at rest"][0], rel=1e-3)


def test_bumping_frequency_uses_the_machines_radius(user_run):
    file, run_dir = user_run
    params = tomllib.loads(file.read_text(encoding="utf-8"))
    cols = _columns(run_dir)
    steady, _ = _steady_and_rest(load_scenario("straight"), cols)
    v = float(np.mean(np.hypot(cols["plant.base.velocity_world.x"], cols["plant.base.velocity_world.y"])[steady]))
    n = params["contact"]["contact_points_per_wheel"]
    expected = v * n / (2 * math.pi * params["wheels"]["radius"])
    (what, (machine_value, fft, unit)), = [(w, f) for w, f in facts_of(
        (run_dir / "report.html").read_text(encoding="utf-8")).items() if w.startswith("contact bumping")]
    assert unit == "Hz" and f"{n} CPs" in what
    # 1e-3: the report's window (from the recorded joystick) may start one output sample later
    # than this one (from the scenario's profile), where the base is still reaching its speed
    assert machine_value == pytest.approx(expected, rel=1e-3)
    assert abs(machine_value - v * n / (2 * math.pi * 0.45)) > 2.0  # not the Cat's radius
    assert fft == pytest.approx(expected, rel=0.10)  # the FFT finds the bumping where r says


def test_holding_torques_cover_every_link(user_run):
    file, run_dir = user_run
    params = tomllib.loads(file.read_text(encoding="utf-8"))
    cols = _columns(run_dir)
    _, rest = _steady_and_rest(load_scenario("straight"), cols)
    angles = [float(np.mean(cols[f"plant.arm[{j}].angle"][rest])) for j in (1, 2)]
    hand = hand_holding_torques(params, angles, float(np.mean(cols["plant.base.pitch"][rest])))
    facts = facts_of((run_dir / "report.html").read_text(encoding="utf-8"))
    rows = {w: f for w, f in facts.items() if w.startswith("arm joint")}
    assert len(rows) == len(params["arm"]["lengths"]) == 2
    for j, (what, (static, simulated, unit)) in enumerate(sorted(rows.items()), 1):
        assert what.startswith(f"arm joint {j} ") and ("pid.torque" if j == 1 else f"pid{j}.torque") in what
        scale = {"kN·m": 1e3, "N·m": 1.0}[unit]
        assert static * scale == pytest.approx(hand[j - 1], rel=1e-4), what
        assert simulated * scale == pytest.approx(hand[j - 1], rel=0.01), what  # the PID holds the arm
    # both links count at joint 1: more than the first link's own weight alone
    assert hand[0] > 1.5 * 9.81 * MASSES[0] * 0.5 * LENGTHS[0] * math.cos(math.radians(PITCH - 30))


def test_fig_4_14_draws_every_arm_joint(user_run):
    _, run_dir = user_run
    assert (run_dir / "fig4_14_arm.png").exists()
    fig = plots.arm_figure(plots.load_run(run_dir))
    try:
        _, angles, rates, torques = fig.axes[:4]
        labels = [line.get_label() for line in angles.get_lines()]
        assert [lab for lab in labels if re.match(r"joint \d angle", lab)] == ["joint 1 angle q1", "joint 2 angle q2"]
        elevation, = [lab for lab in labels if "elevation" in lab]
        assert f"+ {PITCH:g}° + base pitch" in elevation and "15°" not in elevation
        assert [line.get_label() for line in rates.get_lines()] == ["joint 1", "joint 2"]
        assert [line.get_label() for line in torques.get_lines()] == ["joint 1 (pid.torque)", "joint 2 (pid2.torque)"]
    finally:
        import matplotlib.pyplot as plt
        plt.close(fig)


def test_the_cat_keeps_its_thesis_rows(tmp_path):
    """A copy of the Cat's file that changes only its name is the Cat: thesis rows, judged."""
    copy = tmp_path / "my_cat.toml"
    copy.write_text(_sub(r"^name = .*$", 'name = "my Cat"', CAT.read_text(encoding="utf-8")), encoding="utf-8")
    run_dir = core_run_folder(copy, tmp_path / "run")
    page = report.report_single_run(run_dir).read_text(encoding="utf-8")
    assert "Thesis values and simulation" in page and "judged rows" in page and "✓" in page
    assert "Machine facts" not in page
    rows = report.rows_for({"straight": plots.load_run(run_dir)})
    bump, = [r for r in rows if r.what.startswith("contact bumping frequency, 32 CPs")]
    assert bump.kind == "thesis" and "r = 0.45 m" in bump.note and bump.ok


@pytest.mark.slow
def test_ssmm_run_on_a_user_machine_file(tmp_path, capsys):
    """End to end: ``ssmm run straight --machine FILE`` (the FMUs built for the file) records
    the file in run.json, prints the machine's facts and writes a report without thesis rows."""
    from harness import cli

    file = write_user_machine(tmp_path / "my_robot.toml")
    out = tmp_path / "run"
    assert cli.main(["run", "straight", "--machine", str(file), "--out", str(out),
                     "--fmus", str(tmp_path / "fmus")]) == 0
    printed = capsys.readouterr().out
    meta = json.loads((out / "run.json").read_text(encoding="utf-8"))
    record = meta["provenance"]["machine_file"]
    assert record["path"] == str(file.resolve()) and record["machine"] is None
    assert record["sha256"] == hashlib.sha256(file.read_bytes()).hexdigest()
    assert meta["machine"] == str(file.resolve()) and meta["provenance"]["invocation"]["machine"] == str(file.resolve())
    assert "not the thesis's Cat 262C" in printed and "contact bumping frequency" in printed
    page = (out / "report.html").read_text(encoding="utf-8")
    assert "✓" not in page and "✗" not in page and "Thesis values" not in page
    params = tomllib.loads(file.read_text(encoding="utf-8"))
    cols = _columns(out)
    steady, rest = _steady_and_rest(load_scenario("straight"), cols)
    v = float(np.mean(np.hypot(cols["plant.base.velocity_world.x"], cols["plant.base.velocity_world.y"])[steady]))
    expected = v * 32 / (2 * math.pi * params["wheels"]["radius"])
    facts = facts_of(page)
    (bump,) = [f for w, f in facts.items() if w.startswith("contact bumping")]
    assert bump[0] == pytest.approx(expected, rel=1e-4) and bump[1] == pytest.approx(expected, rel=0.10)
    angles = [float(np.mean(cols[f"plant.arm[{j}].angle"][rest])) for j in (1, 2)]
    hand = hand_holding_torques(params, angles, float(np.mean(cols["plant.base.pitch"][rest])))
    torques = [f for w, f in sorted(facts.items()) if w.startswith("arm joint")]
    assert len(torques) == 2
    for (static, simulated, unit), h in zip(torques, hand):
        scale = {"kN·m": 1e3, "N·m": 1.0}[unit]
        assert static * scale == pytest.approx(h, rel=1e-4) and simulated * scale == pytest.approx(h, rel=0.01)
    fig = plots.arm_figure(plots.load_run(out))
    assert len(fig.axes[2].get_lines()) == 2 and len(fig.axes[3].get_lines()) == 2
