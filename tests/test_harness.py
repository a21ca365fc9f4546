"""Harness: scenario files, the fmpy master, step convergence, regression against references, CLI."""
import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("fmpy")

from harness.cosim import experiment
from harness.studies import regress  # noqa: E402
from harness.cosim.master import RunError  # noqa: E402
from harness.scenarios import ScenarioError, list_scenarios, load_scenario, set_value  # noqa: E402
from harness.cosim.experiment import with_configuration  # noqa: E402
from fmu_helpers import fmu_dir, fmus  # noqa: F401 - session fixtures (FMUs built once)
from ssmm_core.engine.contact import parse_terrain  # noqa: E402


def test_shipped_scenarios_load():
    names = list_scenarios()
    for expected in ("straight", "turn", "straight_loaded", "turn_loaded", "circle", "slope", "step", "custom_joystick"):
        assert expected in names
    s = load_scenario("straight")
    assert s.duration == 8.0 and s.load_mass == 0.0 and s.arm_reference == pytest.approx(np.radians(-30))
    # thesis example 1: Instants [-7 0.5 0.9 5.1 5.3 6.5] + 1 (at rest from t = 0: the equilibrium
    # start), Values [0 0 1 1 0 0], Linear 1, Accelerator 0.3
    assert s.inputs_at(1.4)["joystick.linear"] == 0.0 and s.inputs_at(2.0)["joystick.linear"] == 1.0
    assert s.inputs_at(1.7)["joystick.linear"] == pytest.approx(0.5)
    assert s.inputs_at(3.0)["joystick.accelerator"] == 0.3
    # the dropped start of the thesis-script configuration settles 6 s more: the thesis's + 7 s
    thesis = with_configuration(s, "thesis-script")
    assert thesis.duration == 14.0 and thesis.inputs_at(7.7)["joystick.linear"] == pytest.approx(0.5)
    assert s.duration == 8.0  # the scenario itself unchanged
    # and back: a scenario set to start at rest again loses the shift
    set_value(thesis, "plant.start", "equilibrium", "--set")
    assert thesis.duration == 8.0 and thesis.inputs_at(1.7)["joystick.linear"] == pytest.approx(0.5)
    assert load_scenario("turn_loaded").load_mass == 400.0
    assert load_scenario("step").terrain_planes[1][1] == pytest.approx(0.05)


@pytest.mark.parametrize("text, line, message", [
    ('duration = "14 s"\nspeed = 3\n', 2, "unknown key 'speed'"),
    ('duration = "14 kg"\n', 1, "wrong unit 'kg'"),
    ('duration = "14 s"\n[joystick]\ninstants = [0, 1]\nvalues = [0, 1]\naccelerator = 2.0\n', 5, "accelerator must stay within"),
    ('duration = -1\n', 1, "duration must be positive"),
    ('duration = 5\n[arm]\nreference = "30 m"\n', 3, "wrong unit 'm'"),
    ('duration = 5\n[joystick]\ninstants = [0, 2, 1]\nvalues = [0, 1, 1]\n', 3, "instants must increase"),
    ('duration = 5\n[load]\nmass = "-3 kg"\n', 3, "load mass must be >= 0"),
])
def test_scenario_errors_name_file_and_line(tmp_path, text, line, message):
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError, match=message) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}:{line}:")


def _short(name="straight", duration=3.0):
    s = load_scenario(name)
    s.duration = duration
    s.joystick["linear"] = (np.array([0.0, 0.5, 0.9, 10.0]), np.array([0.0, 0.0, 1.0, 1.0]))
    return s


def test_master_streams_results(fmu_dir, tmp_path):
    res = experiment.run_scenario(_short(), tmp_path, fmu_dir, progress=False)
    data = regress.read_csv(res.csv)
    assert data["time"][0] == 0.0 and data["time"][-1] == pytest.approx(3.0)
    assert np.all(np.diff(data["time"]) > 0) and len(data) == 601
    v = data["plant.base.velocity_world.x"]
    assert v[-1] > 0.5  # it drives
    assert (tmp_path / "run.json").exists() and (tmp_path / "scenario.toml").exists()
    lines = res.csv.read_text(encoding="utf-8").splitlines()
    assert lines[0].startswith('"time","joystick.accelerator"')
    assert {len(line.split(",")) for line in lines} == {len(lines[0].split(","))}
    # numbers carry 12 significant digits: the inputs come back as the scenario gave them
    np.testing.assert_allclose(data["arm.reference"], np.radians(-30.0), rtol=1e-11, atol=0)
    assert np.all(data["joystick.accelerator"] == 0.3)


def test_failure_keeps_results_up_to_the_failure(fmu_dir, tmp_path):
    s = _short(duration=2.0)
    inputs_on = s.inputs_on

    def broken(times):  # the terrain normal becomes zero at t = 1 s: the plant refuses the step
        u = inputs_on(times)
        u["terrain.normal.z"] = np.where(times >= 1.0 - 1e-12, 0.0, u["terrain.normal.z"])
        return u

    s.inputs_on = broken
    with pytest.raises(RunError, match="plant failed at t = 1.0000 s.*terrain.normal") as info:
        experiment.run_scenario(s, tmp_path, fmu_dir, progress=False)
    assert info.value.t_failed == pytest.approx(1.0)
    data = regress.read_csv(tmp_path / "results.csv")
    assert data["time"][-1] == pytest.approx(1.0)


def test_communication_step_convergence(fmu_dir, tmp_path):
    s = _short(duration=3.0)
    a = regress.read_csv(experiment.run_scenario(s, tmp_path / "a", fmu_dir, step=1e-3, progress=False).csv)
    b = regress.read_csv(experiment.run_scenario(s, tmp_path / "b", fmu_dir, step=5e-4, progress=False).csv)
    keys = [k for k in regress.KEY_SIGNALS]
    ref = np.array(list(zip(b["time"], *(b[k] for k in keys))), dtype=[("time", float)] + [(k, float) for k in keys])
    assert [row for row in regress.compare(a, ref) if row[1] > 0] == []


def test_fmu_outputs_match_the_references(fmu_dir, tmp_path):
    """`ssmm regress` with no arguments: the thesis scenarios against tests/reference (see
    harness/studies/regress.py), exit 0, a passed JUnit case for each scenario and key signal."""
    import xml.etree.ElementTree as ET

    from harness.cli import main

    assert regress.REFERENCE_DIR.is_dir(), "no references: run `ssmm regress --update`"
    assert main(["regress", "--fmus", str(fmu_dir), "--junit", str(tmp_path / "regress.xml")]) == 0
    cases = ET.parse(tmp_path / "regress.xml").getroot().findall(".//testcase")
    assert len(cases) == len(regress.SCENARIOS) * len(regress.KEY_SIGNALS)
    assert not [c for c in cases if c.find("failure") is not None]


def test_cli_help_and_list():
    out = subprocess.run([sys.executable, "-m", "harness.cli", "--help"], capture_output=True, text=True, check=True)
    for command in ("build", "run", "list", "report", "regress", "validate"):
        assert command in out.stdout
    out = subprocess.run([sys.executable, "-m", "harness.cli", "list"], capture_output=True, text=True, check=True)
    assert "straight" in out.stdout and "thesis example 1" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "harness.cli", "run", "no_such_scenario"], capture_output=True, text=True)
    assert bad.returncode != 0 and "no scenario 'no_such_scenario'" in bad.stderr


def test_piecewise_terrain_scenario_runs_through_the_fmus(fmu_dir, tmp_path):
    """The step scenario passes its terrain to the plant as text (the String parameter
    ``terrain``, one serialisation: ssmm_core.engine.contact.terrain_text), no file."""
    s = load_scenario("step")
    s.duration = 0.5
    res = experiment.run_scenario(s, tmp_path, fmu_dir, progress=False)
    assert not (tmp_path / "terrain.toml").exists()
    text = json.loads((tmp_path / "run.json").read_text(encoding="utf-8"))["components"]["plant"]["parameters"]["terrain"]
    planes = parse_terrain(text).planes
    assert len(planes) == len(s.terrain_planes) and planes[1, 3] == pytest.approx(0.05)  # offset 5 cm
    data = regress.read_csv(res.csv)
    assert data["plant.contact.total_normal_force"][-1] > 0


def test_integrator_parameter(fmu_dir, tmp_path):
    """The plant's integrator parameter reaches the FMU: RK4 and the default (Euler) differ,
    by less than the integrators' accuracy study allows."""
    s = _short(duration=2.0)
    s.plant["integrator"] = "rk4"
    a = regress.read_csv(experiment.run_scenario(s, tmp_path / "rk4", fmu_dir, progress=False).csv)
    s.plant["integrator"] = "euler"
    b = regress.read_csv(experiment.run_scenario(s, tmp_path / "euler", fmu_dir, progress=False).csv)
    assert np.abs(a["plant.base.position.x"] - b["plant.base.position.x"]).max() < 5e-3
    assert not np.array_equal(a["plant.base.position.x"], b["plant.base.position.x"])


def test_calibration_settings_are_parsed_or_refused():
    from harness.studies import calibrate
    assert calibrate.parse_setting("Kt=1e5, Dt=1.2e4,T=2,turn_gain=0.6") == {
        "plant": {"contact.Kt": 1e5, "contact.Dt": 1.2e4}, "pid": {"dead_time": 2.0},
        "drivetrain": {"turn_gain": 0.6}}
    assert calibrate.parse_setting("") == {"plant": {}, "pid": {}, "drivetrain": {}}
    for bad, message in (("Kx=1", "KEY one of"), ("mu", "KEY=VALUE"), ("mu=high", "not a number")):
        with pytest.raises(ValueError, match=message):
            calibrate.parse_setting(bad)


@pytest.mark.slow
def test_calibrated_contact_reproduces_the_thesis_turn_rates():
    """The parameter file's mu, Kt, Dt give the thesis's in-place turn rates, 37 +- 2 deg/s
    unloaded and 27 +- 2 deg/s with 400 kg (§4.1), with ssmm_core alone; with the stiff
    spatial_v2 default (Kt = K, Dt = D) and mu = 0.8 the loaded machine stalls."""
    from harness.studies import calibrate
    rows = {r.what: r for r in calibrate.scan_rows(calibrate.parse_setting(""))}
    unloaded, loaded = rows["in-place turn rate, unloaded"], rows["in-place turn rate, 400 kg"]
    assert unloaded.simulated == pytest.approx(37.0, abs=2.0)
    assert loaded.simulated == pytest.approx(27.0, abs=2.0)
    stiff = {r.what: r for r in calibrate.scan_rows(calibrate.parse_setting("mu=0.8,Kt=1e6,Dt=1000"))}
    assert stiff["in-place turn rate, 400 kg"].simulated < 5.0


# ---- issue #25: the same machine at any communication step ---------------------------------------
#: the steps the three-FMU system must run at and agree with the 1 ms run (docs/coupling.md)
STEPS_AGAINST_1MS = (5e-4, 2e-3, 5e-3, 1e-2)


def _cli_run(name, step, out, fmu_dir):
    from harness import cli

    code = cli.main(["run", name, "--step", f"{step * 1e3:g} ms", "--out", str(out), "--fmus", str(fmu_dir),
                     "--no-plots"])
    return code, regress.read_csv(out / "results.csv")


def _end_x_and_heading(data):
    return data["plant.base.position.x"][-1], np.unwrap(data["plant.base.yaw"])[-1]


@pytest.mark.parametrize("name", ["straight", "turn"])
def test_runs_at_every_step_agree_with_the_1ms_run(name, fmu_dir, tmp_path):
    """Convergence (numerical, against the fine-step run): ``ssmm run`` exits 0 at 0.5, 2, 5 and
    10 ms and the end x (straight) or heading (turn, yaw unwrapped: more than a revolution) is
    within 3 % of the 1 ms run's. The other is checked absolutely: the straight does not yaw,
    the in-place turn does not travel."""
    code, ref = _cli_run(name, 1e-3, tmp_path / "1ms", fmu_dir)
    assert code == 0
    x_ref, heading_ref = _end_x_and_heading(ref)
    for step in STEPS_AGAINST_1MS:
        code, data = _cli_run(name, step, tmp_path / f"{step:g}", fmu_dir)
        assert code == 0, step
        x, heading = _end_x_and_heading(data)
        # the last row: the last multiple of the record interval used (6 ms at a 2 ms step)
        assert ref["time"][-1] - 6e-3 <= data["time"][-1] <= ref["time"][-1]
        if name == "straight":
            assert abs(x - x_ref) <= 0.03 * abs(x_ref), (step, x, x_ref)
            assert abs(heading) < 1e-6
        else:
            assert abs(heading - heading_ref) <= 0.03 * abs(heading_ref), (step, heading, heading_ref)
            assert abs(x - x_ref) < 0.05  # m: turning in place


@pytest.mark.parametrize("step, interval, used", [(1e-3, 5e-3, 5e-3), (2e-3, 5e-3, 6e-3), (1e-2, 5e-3, 1e-2),
                                                  (3e-4, 1e-3, 1.2e-3), (2.5e-4, 5e-3, 5e-3)])
def test_rows_at_exact_multiples_of_the_record_interval(step, interval, used, fmu_dir, tmp_path):
    """Row times are k * (the interval used) to 1e-12 s (not accumulated), the interval used is
    a whole number of steps (the step itself when it is longer than the one asked for), and
    run.json says what was done."""
    s = _short(duration=0.5)
    s.record_interval = interval
    res = experiment.run_scenario(s, tmp_path, fmu_dir, step=step, progress=False)
    t = regress.read_csv(res.csv)["time"]
    k = np.arange(len(t))
    assert np.abs(t - k * used).max() <= 1e-12
    assert t[-1] == pytest.approx(0.5, abs=used)
    meta = json.loads((tmp_path / "run.json").read_text(encoding="utf-8"))
    assert meta["record_interval"] == pytest.approx(used, rel=1e-12)
    assert meta["requested_record_interval"] == interval and meta["communication_step"] == step
    assert meta["recording"].startswith(f"rows at t = k * {used:g} s")
