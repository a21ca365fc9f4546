"""Bad input is refused before anything runs, with a message naming the place (file:line or the
flag) and exit status 2, and no results folder claims success (harness.scenarios's one validation
path, through ``ssmm`` = harness.cli.main).

Each case is an independent check: the expected place and wording come from the issue's cases
and the allowed ranges of harness.scenarios, not from running the code. The contact-point bound
is checked against the polygon/sinkage arithmetic done here by hand.
"""
import json
import math
import subprocess
import sys

import pytest

from harness import cli, scenarios as scenario
from harness.scenarios import ScenarioError, load_scenario, min_contact_points
from fmu_helpers import fmu_dir, fmus  # noqa: F401 - session fixtures (FMUs built once)

GOOD = 'duration = "2 s"\n[joystick]\ninstants = [0, 1]\nvalues = [0, 1]\nlinear = 1.0\n'


def _main(argv, capsys):
    code = cli.main([str(a) for a in argv])
    return code, capsys.readouterr().err


def _no_success(out):
    """The results folder does not exist, or its run.json does not say complete."""
    meta = out / "run.json"
    return not out.exists() or not meta.exists() or json.loads(meta.read_text(encoding="utf-8")).get("status") != "complete"


#: scenario text -> (line the error names, words of the message); each run as `ssmm run FILE`
FILE_CASES = {
    "unknown plant parameter": (GOOD + "[plant]\nbogus_param = 3\n", 7, "plant has no parameter 'bogus_param'"),
    "units where none are": (GOOD + '[plant]\n"contact.mu" = "0.7 kg"\n', 7, "wrong unit 'kg'"),
    "negative friction coefficient": (GOOD + '[plant]\n"contact.mu" = -1\n', 7, "contact.mu must be in [0, 2]"),
    "unknown integrator": (GOOD + '[plant]\nintegrator = "rk5"\n', 7, "one of 'rk4', 'euler'"),
    "triangular wheels": (GOOD + "[plant]\ncontact_points_per_wheel = 3\n", 7, "contact points per wheel must be in [8,"),
    "no contact points": (GOOD + "[plant]\ncontact_points_per_wheel = 0\n", 7, "must be in [3, 4096]"),
    "fractional contact points": (GOOD + "[plant]\ncontact_points_per_wheel = 32.5\n", 7, "whole number"),
    "unquoted dotted key": (GOOD + "[plant]\ncontact.mu = -1\n", 7, "contact.mu must be in [0, 2]"),
    "zero ground stiffness": (GOOD + '[plant]\n"contact.K" = 0\n', 7, "contact.K must be positive"),
    "unknown contact law": (GOOD + '[plant]\ncontact_law = "linear"\n', 7, "one of 'hunt_crossley', 'kelvin_voigt'"),
    "linear stiffness in the thesis law's unit": (GOOD + '[plant]\n"contact.kelvin_voigt.K" = "1e6 N/m1.5"\n', 7,
                                                  "wrong unit"),
    "tilted beyond 90 deg": (GOOD + '[plant]\n"initial.pitch" = "100 deg"\n', 7, "(-90 to 90 deg)"),
    "missing parameter file": (GOOD + '[plant]\nparameter_file = "no_such_machine.toml"\n', 7, "no such file"),
    "zero normal in a terrain text": (GOOD + '[plant]\nterrain = """\n[[plane]]\nnormal = [0, 0, 0]\noffset = 0\n"""\n', 7,
                                     "plant.terrain: "),
    "zero dead time": (GOOD + '[pid]\ndead_time = "0 s"\n', 7, "dead_time must be positive"),
    "boolean as text": (GOOD + '[pid]\nuse_thesis_gains = "yes"\n', 7, "must be true or false"),
    "negative torque": (GOOD + '[drivetrain]\nt_max = "-5 N.m"\n', 7, "t_max must be positive"),
    "unknown drivetrain parameter": (GOOD + "[drivetrain]\nrise = 0.2\n", 7, "did you mean rise_time"),
    "nan duration": ("duration = nan\n", 1, "duration must be finite"),
    "infinite step": ('duration = 5\nstep = inf\n', 2, "step must be finite"),
    "step longer than the duration": ('duration = "2 s"\nstep = "3 s"\n', 2, "at most the duration"),
    # the plant's own limit (ssmm_core.engine.simulator): refused before running, not when the plant starts
    "plant internal step above its limit": (GOOD + '[plant]\ninternal_step = "6 ms"\n', 7,
                                            "plant.internal_step: internal step h = 0.006 s is too large"),
    "internal step above the limit of a soft ground": (
        GOOD + '[plant]\ninternal_step = "2 ms"\n"contact.Dt" = 1000\n', 7, "use h <= 0.0009 s"),
    "wrong unit of a time": ('duration = "5 kg"\n', 1, "wrong unit 'kg'"),
    "a word for a number": ('duration = "five s"\n', 1, "expected a number or 'value unit'"),
    "boolean duration": ("duration = true\n", 1, "must be a number"),
    "list duration": ("duration = [1, 2]\n", 1, "must be a number"),
    "number as name": ("duration = 5\nname = 3\n", 2, "name must be a string"),
    "unknown top-level key": ("duration = 5\ndurration = 4\n", 2, "did you mean 'duration'"),
    "wrong unit of a mass": ("duration = 5\n[load]\nmass = \"400 m\"\n", 3, "wrong unit 'm'"),
    "zero terrain normal": ("duration = 5\n[terrain]\nnormal = [0, 0, 0]\n", 3, "terrain normal must not be zero"),
    "two-number normal": ("duration = 5\n[terrain]\nnormal = [0, 1]\n", 3, "list of 3 numbers"),
    "text in a normal": ('duration = 5\n[terrain]\nnormal = ["up", 0, 1]\n', 3, "expected a number"),
    "ground facing down": ("duration = 5\n[terrain]\nnormal = [0, 0, -1]\n", 3, "point up"),
    "zero normal of a plane": ('duration = 5\n[[terrain.plane]]\nnormal = [0, 0, 1]\n[[terrain.plane]]\n'
                               'normal = [0, 0, 0]\nregion = [0, 1, 0, 1]\n', 5, "normal must not be zero"),
    "profile without instants": ("duration = 5\n[joystick.linear]\nvalues = [0, 1]\n", 2, "needs both instants and values"),
    "profile that nothing scales": ("duration = 5\n[joystick]\ninstants = [0, 1]\nvalues = [0, 1]\n"
                                    "accelerator = 0.4\n", 4, "neither is given"),
    "joystick out of range": ("duration = 5\n[joystick]\naccelerator = 2.0\n", 3, "accelerator must stay within"),
    "joystick table as a number": ("duration = 5\njoystick = 3\n", 2, "joystick must be a table"),
    "TOML syntax: no value": ("duration = 5\nstep =\n", 2, "not valid TOML"),
    "TOML syntax: open table": ("duration = 5\n[plant\n", 2, "not valid TOML"),
    "empty file": ("", 1, "empty"),
    "only comments": ("# nothing yet\n", 1, "empty"),
}


@pytest.mark.parametrize("case", FILE_CASES)
def test_bad_scenario_file(case, tmp_path, capsys):
    text, line, words = FILE_CASES[case]
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    out = tmp_path / "out"
    code, err = _main(["run", path, "--out", out, "--fmus", tmp_path / "no_fmus"], capsys)
    assert code == 2, err
    assert f"{path}:{line}: " in err and words in err, err
    assert "Traceback" not in err and _no_success(out)


def test_zero_normal_plane_in_a_terrain_file(tmp_path, capsys):
    terrain = tmp_path / "ground.toml"
    terrain.write_text("[[plane]]\nnormal = [0, 0, 0]\noffset = 0\n", encoding="utf-8")
    path = tmp_path / "bad.toml"
    path.write_text(GOOD + '[plant]\nterrain_file = "ground.toml"\n', encoding="utf-8")  # relative to the scenario's folder
    code, err = _main(["run", path, "--out", tmp_path / "out", "--fmus", tmp_path], capsys)
    assert code == 2 and f"{path}:7: plant.terrain_file: {terrain}" in err, err


def test_non_utf8_and_missing_files(tmp_path, capsys):
    path = tmp_path / "latin1.toml"
    path.write_bytes('description = "pr\xe9"\n'.encode("latin-1"))
    code, err = _main(["run", path], capsys)
    assert code == 2 and f"{path}: cannot read" in err
    code, err = _main(["run", tmp_path / "missing.toml"], capsys)
    assert code == 2 and "missing.toml" in err and "no such file" in err


#: command lines (after "ssmm") -> (the place named, words of the message)
FLAG_CASES = {
    "negative step": (["run", "straight", "--step", "-1"], "--step -1", "step must be >= 1e-05 s"),
    "step longer than the scenario": (["run", "straight", "--step", "20"], "--step 20", "at most the duration"),
    "zero step": (["run", "straight", "--step", "0"], "--step 0", "step must be >="),
    "step with a wrong unit": (["run", "straight", "--step", "5 kg"], "--step 5 kg", "wrong unit 'kg'"),
    "nan step": (["run", "straight", "--step", "nan"], "--step nan", "finite"),
    "no contact points": (["run", "straight", "--contact-points", "0"], "--contact-points 0", "[3, 4096]"),
    "triangular wheels": (["run", "straight", "--contact-points", "3"], "--contact-points 3", "rocks from point"),
    "too many contact points": (["run", "straight", "--contact-points", "5000"], "--contact-points 5000",
                                "[3, 4096]"),
    "fractional contact points": (["run", "straight", "--contact-points", "2.5"], "--contact-points 2.5",
                                  "whole number"),
    "unknown scenario": (["run", "no_such_scenario"], "no scenario 'no_such_scenario'", "straight"),
    "sweep: unknown name": (["sweep", "straight", "--set", "plant.bogus=1,2"], "--set plant.bogus",
                            "no parameter 'bogus'"),
    "sweep: unknown component": (["sweep", "straight", "--set", "arm.friction=1"], "--set arm.friction",
                                 "component one of"),
    "sweep: no equals sign": (["sweep", "straight", "--set", "plant.contact.mu"], "--set 'plant.contact.mu'",
                              "NAME=VALUE"),
    "sweep: out of range": (["sweep", "straight", "--set", "plant.contact.mu=0.5,-1"], "--set plant.contact.mu=-1",
                            "in [0, 2]"),
    "sweep: wrong unit": (["sweep", "straight", "--set", "pid.dead_time=5 kg"], "--set pid.dead_time=5 kg",
                          "wrong unit"),
    "sweep: negative load": (["sweep", "straight", "--set", "load_mass=-5"], "--set load_mass=-5", ">= 0"),
    "sweep: negative duration": (["sweep", "straight", "--set", "load_mass=0", "--duration", "-1"],
                                 "--duration -1", "positive"),
    "sweep: zero workers": (["sweep", "straight", "--set", "load_mass=0", "--workers", "0"], "--workers 0",
                            "at least 1"),
    "sweep: same name twice": (["sweep", "straight", "--set", "load_mass=0", "--set", "load_mass=400"],
                               "--set load_mass", "given twice"),
}


@pytest.mark.parametrize("case", FLAG_CASES)
def test_bad_flag(case, tmp_path, capsys):
    argv, place, words = FLAG_CASES[case]
    out = tmp_path / "out"
    code, err = _main([*argv, "--out", out, "--fmus", tmp_path / "no_fmus"], capsys)
    assert code == 2, err
    assert f"error: {place}" in err and words in err, err
    assert "Traceback" not in err and not out.exists()  # refused before a folder, a build or a cluster


def test_report_of_an_empty_or_missing_folder(tmp_path, capsys):
    code, err = _main(["report", tmp_path], capsys)
    assert code == 2 and f"{tmp_path}: no runs" in err
    assert not (tmp_path / "report.html").exists()
    code, err = _main(["report", tmp_path / "nope"], capsys)
    assert code == 2 and "no such folder" in err


def test_exit_status_and_no_traceback_in_a_real_process(tmp_path):
    """The same refusals through the installed entry point: exit status 2, one line."""
    for argv in (["run", "straight", "--step", "-1"], ["report", str(tmp_path)]):
        proc = subprocess.run([sys.executable, "-m", "harness.cli", *argv], capture_output=True, text=True)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: ")
    proc = subprocess.run([sys.executable, "-m", "harness.cli", "--version"], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.startswith("ssmm ")


def test_a_missing_extra_is_named_with_its_install_command(tmp_path, monkeypatch, capsys):
    """Installed without [harness] (pythonfmu missing here: None in sys.modules), `ssmm build`
    says which extra to install, in one line with exit status 2, not a traceback; the extra comes
    from the package metadata (pyproject.toml's optional-dependencies)."""
    for name in ("pythonfmu", "pythonfmu.builder"):
        monkeypatch.setitem(sys.modules, name, None)
    assert cli.main(["build", "--out", str(tmp_path / "fmus"), "--no-validate"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: this command needs pythonfmu") and "pip install 'ssmm[harness]'" in err
    assert err.count("\n") == 1
    assert cli._extra_of("sympy") == "symbolic" and cli._extra_of("pinocchio") == "bench"


def test_every_subcommand_has_a_description():
    sub = next(a for a in cli.parser()._actions if a.dest == "command")
    for name, p in sub.choices.items():
        assert p.description, name


def test_contact_point_bound_by_hand():
    """Analytic: Cat 262C, 3613.85 kg, g = 9.81 -> a wheel's share 8862.9 N; one rim point of
    K = 1e6 N/m^1.5 sinks (8862.9/1e6)^(2/3) = 42.8 mm; the sag 0.45 (1 - cos(pi/N)) is
    64.3 mm at N = 7 and 34.3 mm at N = 8: the bound is 8."""
    n, sink = min_contact_points(1e6, 3613.85 * 9.81, 0.45)
    assert n == 8 and sink == pytest.approx(0.04283, abs=1e-5)
    assert 0.45 * (1 - math.cos(math.pi / 7)) > sink > 0.45 * (1 - math.cos(math.pi / 8))
    # a stiffer ground sinks less and needs more points: K = 1e7 -> 9.2 mm -> N >= 16
    assert min_contact_points(1e7, 3613.85 * 9.81, 0.45)[0] == 16
    # the linear law: one point sinks F/K = 8862.9 / 2e5 = 44.3 mm -> N >= 8; K = 1e6 N/m: 8.9 mm -> 16
    n, sink = min_contact_points(2e5, 3613.85 * 9.81, 0.45, law="kelvin_voigt")
    assert n == 8 and sink == pytest.approx(0.044314, abs=1e-5)
    assert min_contact_points(1e6, 3613.85 * 9.81, 0.45, law="kelvin_voigt")[0] == 16


def test_contact_point_bound_shares_the_weight_among_the_wheels():
    """Analytic: the six-wheel loader's wheels each carry a sixth of its weight (the bound of
    min_contact_points uses weight / n_wheels): 4343.7 kg * 9.81 / 6 = 7101.9 N sinks one rim
    point (7101.9/1e6)^(2/3) = 36.9 mm, the sag at N = 8 is 34.3 mm: the bound is 8, where a
    quarter of the weight (48.4 mm) would allow 7."""
    six = 4343.68 * 9.81
    n, sink = min_contact_points(1e6, six, 0.45, n_wheels=6)
    assert n == 8 and sink == pytest.approx((six / 6 / 1e6) ** (2 / 3))
    assert min_contact_points(1e6, six, 0.45)[0] == 7


def test_scenario_checks_use_the_machine_it_runs_on(tmp_path):
    """A per-wheel or per-joint value is checked against the machine the scenario runs on (its
    file and line named); the contact-point bound is that machine's."""
    path = tmp_path / "six.toml"
    path.write_text(GOOD + '[drivetrain]\n"initial_torque[6]" = 10.0\n[plant]\n"initial.arm[2].angle" = 0.1\n',
                    encoding="utf-8")
    s = load_scenario(path, "six_wheel_loader")
    assert s.drivetrain == {"initial_torque[6]": 10.0} and s.machine == "six_wheel_loader"
    with pytest.raises(ScenarioError, match=r"six.toml:9: plant.initial.arm\[2\].angle: the machine Cat 262C "
                                            r"has 1 arm joint \(1 to 1\), got arm joint 2"):
        load_scenario(path)
    path.write_text(GOOD + '[drivetrain]\n"initial_torque[6]" = 10.0\n', encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"six.toml:7: drivetrain.initial_torque\[6\]: the machine Cat 262C "
                                            r"has 4 wheels \(1 to 4\), got wheel 6"):
        load_scenario(path)
    husky = load_scenario(_good(tmp_path), "husky_a200")
    scenario.set_value(husky, "plant.initial.arm[3].angle", 0.1, "--set plant.initial.arm[3].angle=0.1")
    with pytest.raises(ScenarioError, match=r"^--set plant.initial.arm\[3\].angle=0.1: .* has 2 arm joints"):
        scenario.check_scenario(husky)
    with pytest.raises(ValueError, match="no parameter 'initial_torque\\[0\\]'"):
        scenario.parameter("drivetrain", "initial_torque[0]")


def test_further_arm_joints_have_their_own_pid_tables(tmp_path):
    """[pid] is arm joint 1's PID and [pid2] joint 2's (the system's component names): each
    reaches its own PID in the system, and a table for a joint the machine lacks is refused
    with its file and line."""
    from harness.cosim.experiment import system_for

    path = tmp_path / "two.toml"
    path.write_text(GOOD + "[pid]\ndead_time = 1.2\n[pid2]\nuse_thesis_gains = false\nKp = 5000.0\n", encoding="utf-8")
    s = load_scenario(path, "six_wheel_loader")
    assert s.pid == {"dead_time": 1.2} and s.joint_pids == {"pid2": {"use_thesis_gains": False, "Kp": 5000.0}}
    scenario.set_value(s, "pid2.Kd", 10.0, "--set pid2.Kd=10")
    pids = {c.name: c.parameters for c in system_for(s, tmp_path, machine="six_wheel_loader").components
            if c.name.startswith("pid")}
    assert pids["pid"]["dead_time"] == 1.2 and "Kp" not in pids["pid"]
    assert (pids["pid2"]["Kp"], pids["pid2"]["Kd"], pids["pid2"]["use_thesis_gains"]) == (5000.0, 10.0, False)
    assert pids["pid2"]["dead_time"] != 1.2  # joint 2's own, from the machine file
    with pytest.raises(ScenarioError, match=r"two.toml:\d+: \[pid2\] is the PID of arm joint 2, but the machine "
                                            r"Cat 262C has 1 arm joint$"):
        load_scenario(path)
    with pytest.raises(ScenarioError, match="unknown component 'pid1'"):
        scenario.set_value(s, "pid1.Kd", 1.0, "--set pid1.Kd=1")


def _good(tmp_path):
    path = tmp_path / "good.toml"
    path.write_text(GOOD, encoding="utf-8")
    return path


def test_good_values_with_units_are_accepted(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text(GOOD + '[plant]\n"contact.mu" = 0.7\ncontact.K = "1000 kN/m1.5"\ncontact_points_per_wheel = 8\n'
                    '[pid]\ndead_time = "1500 ms"\nuse_thesis_gains = true\n', encoding="utf-8")
    s = load_scenario(path)
    assert s.plant == {"contact.mu": 0.7, "contact.K": 1e6, "contact_points_per_wheel": 8}
    assert s.pid == {"dead_time": 1.5, "use_thesis_gains": True}
    scenario.set_value(s, "step", "0.5 ms", "--step 0.5 ms")
    assert s.step == 5e-4 and s.where["step"] == "--step 0.5 ms"
    with pytest.raises(ScenarioError, match=r"^--step 20 s: step must be in \[1e-05, 2\] s"):
        scenario.set_value(s, "step", "20 s", "--step 20 s")
        scenario.check_scenario(s)


def test_parameter_table_matches_the_fmus(fmu_dir):
    """Change-detector against the FMUs: every parameter of each model description is in
    harness.scenarios.PARAMETERS (the components' declared ports) with the same unit and FMI type,
    checked as that type, and nothing else is."""
    from fmpy import read_model_description

    from harness.cosim.system import FMU_FILES

    kinds = {"Real": "real", "Integer": "int", "Boolean": "bool", "String": ("choice", "file", "text")}
    for component in scenario.COMPONENTS:
        md = read_model_description(str(fmu_dir / FMU_FILES[component]))
        params = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
        table = scenario.PARAMETERS[component]
        assert set(params) == set(table), component
        for name, v in params.items():
            assert table[name].kind == v.type and table[name].check in kinds[v.type], (component, name)
            if v.type == "Real":
                assert (v.unit or "1") == table[name].unit, (component, name, v.unit)
