"""A machine file is the whole machine: the interface object (``ssmm_core.parsers.machine.Machine``) of
each shipped machine, and of a synthetic six-wheel one, is the one source of the FMUs' model
descriptions, the results.csv header and the outputs kernel's slots; machine-file errors name
the file and line. The model descriptions are produced in this process the way pythonfmu does
when ``ssmm build`` builds the FMUs (no FMU is built here)."""
import re
from xml.etree import ElementTree as ET

import numpy as np
import pytest

pytest.importorskip("pythonfmu")
pytest.importorskip("fmpy")

from fmpy import read_model_description  # noqa: E402
from pythonfmu.builder import get_model_description  # noqa: E402

from harness import cli  # noqa: E402
from harness.cosim import master  # noqa: E402
from harness.cosim.system import ssmm_system  # noqa: E402
from harness.fmu import build  # noqa: E402
from model_helpers import cat_hydrostatic, cat_torque_model  # noqa: E402
from ssmm_core.components import drivetrain, plant  # noqa: E402
from ssmm_core.parsers import machine as machines
from ssmm_core.engine.simulator import Simulator  # noqa: E402

SCRIPTS = {"plant": "ssmm_dynamics.py", "drivetrain": "ssmm_drivetrain.py", "pid": "ssmm_arm_pid.py"}


def six_wheel_text(sides='["right", "right", "right", "left", "left", "left"]'):
    """The Cat 262C's file with three wheels a side (a middle axle at x = 0.4 m)."""
    text = machines.load("cat262c").text.replace('name = "Cat 262C"', 'name = "Six-wheel test machine"')
    start, end = text.index('names = ["front_right"'), text.index("axles = [1, 2, 1, 2]") + len("axles = [1, 2, 1, 2]")
    wheels = f'''names = ["front_right", "middle_right", "rear_right", "front_left", "middle_left", "rear_left"]
positions = [
    [1.0, -0.7375, -0.5],
    [0.4, -0.7375, -0.5],
    [-0.2, -0.7375, -0.5],
    [1.0, 0.7375, -0.5],
    [0.4, 0.7375, -0.5],
    [-0.2, 0.7375, -0.5],
]
sides = {sides}
axles = [1, 2, 3, 1, 2, 3]'''
    return text[:start] + wheels + text[end:]


@pytest.fixture(scope="module")
def six_wheel(tmp_path_factory):
    path = tmp_path_factory.mktemp("machines") / "six_wheel.toml"
    path.write_text(six_wheel_text(), encoding="utf-8")
    return machines.load(path)


def _descriptions(machine, monkeypatch, tmp_path):
    """The model description of each FMU kind for ``machine`` (its interface object swapped in
    where the FMU scripts read the machine of their resources)."""
    monkeypatch.setattr(machines, "in_resources", lambda resources: machine)
    out = {}
    for kind, script_name in SCRIPTS.items():
        script = build.FMU_SRC / script_name
        cls, _ = build.load_slave_class(script)
        _, xml = get_model_description(script, f"_ssmm_md_{machine.key}_{kind}", cls.__name__)
        path = tmp_path / f"{machine.key}_{kind}.xml"
        path.write_bytes(ET.tostring(xml, encoding="utf-8"))
        out[kind] = read_model_description(str(path))
    return out


def _check_description(md, ports):
    """The model description's variables are the ports: names, causality, units, types, start
    values and (outputs) dependencies."""
    variables = [v for v in md.modelVariables if v.causality in ("input", "output", "parameter")]
    assert [v.name for v in variables] == [p.name for p in ports]
    by_name = {v.name: v for v in variables}
    for p in ports:
        v = by_name[p.name]
        assert v.causality == p.causality and v.type == p.kind, p.name
        if p.kind == "Real":
            assert v.unit == p.unit, p.name
        if p.causality != "output" and p.start is not None and p.kind in ("Real", "Integer"):
            assert float(v.start) == pytest.approx(float(p.start), rel=1e-12), p.name
    unknowns = {u.variable.name: [d.name for d in (u.dependencies or [])] for u in md.outputs}
    for p in ports:
        if p.causality == "output":
            assert unknowns[p.name] == list(p.depends_on), p.name


@pytest.mark.parametrize("name", sorted(machines.shipped()))
def test_shipped_machine_builds_everything_from_one_object(name, monkeypatch, tmp_path):
    """Model descriptions, CSV header and kernel slots of each shipped machine, all from its
    one interface object."""
    m = machines.load(name)
    descriptions = _descriptions(m, monkeypatch, tmp_path)
    _check_description(descriptions["plant"], m.plant_ports())
    _check_description(descriptions["drivetrain"], m.drivetrain_ports())
    _check_description(descriptions["pid"], m.pid_ports(1))
    system = ssmm_system(machine=m)
    by_component = {c.name: descriptions["pid" if c.name.startswith("pid") else c.name] for c in system.components}
    _, header = master.csv_columns(system, by_component)
    assert header == m.csv_columns()
    outputs = plant.PlantOutputs(Simulator(m.model))
    assert dict(zip(plant._KERNEL_GROUPS, outputs._starts)) == m.kernel_slots()
    assert outputs.names == [p.name for p in m.plant_ports() if p.causality == "output"]


def test_cat262c_interface_keeps_the_names_and_numbers():
    """The Cat 262C's interface: four wheels right, right, left, left on axles 1, 2, 1, 2; one
    arm joint and its PID named as before; the PID gains from the file's arm and [arm_pid]."""
    m = machines.load(None)
    assert (m.key, m.n_wheels, m.n_arm) == ("cat262c", 4, 1)
    assert m.sides == ("right", "right", "left", "left") and m.axles == (1, 2, 1, 2)
    assert m.plant_torque_inputs() == [f"wheel[{k}].torque" for k in (1, 2, 3, 4)] + ["arm[1].torque"]
    assert list(m.components()) == ["drivetrain", "pid", "plant"]
    assert (("pid", "torque"), ("plant", "arm[1].torque")) in m.connections()
    pid = m.pid_parameters(1)
    assert (pid["arm_length"][1], pid["arm_mass"][1], pid["dead_time"][1], pid["g"][1],
            pid["torque_limit"][1]) == (3.3, 1034.0, 2.0, 9.81, 50000.0)
    assert m.state_layout()["arm[1].angle"] == (13 + 4, 13 + 5)
    assert m.contact_points == 32


def test_six_wheel_machine_ports(six_wheel, monkeypatch, tmp_path):
    """A six-wheel machine: the plant has six wheel-torque inputs and six wheel-load outputs,
    the drivetrain six rates in and six torques out; each side's motor drives its three wheels."""
    m = six_wheel
    descriptions = _descriptions(m, monkeypatch, tmp_path)
    plant_vars = {v.name: v for v in descriptions["plant"].modelVariables}
    wheel = re.compile(r"wheel\[(\d)\]\.")
    assert sorted(n for n, v in plant_vars.items() if v.causality == "input" and n.endswith(".torque")
                  and wheel.match(n)) == [f"wheel[{k}].torque" for k in range(1, 7)]
    assert [n for n, v in plant_vars.items() if v.causality == "output" and n.endswith(".normal_force")] == [
        f"wheel[{k}].normal_force" for k in range(1, 7)]
    dt_vars = descriptions["drivetrain"].modelVariables
    assert [v.name for v in dt_vars if v.causality == "input" and v.name.endswith(".rate")] == [
        f"wheel[{k}].rate" for k in range(1, 7)]
    assert [v.name for v in dt_vars if v.causality == "output"] == [f"wheel[{k}].torque" for k in range(1, 7)]
    assert m.side_wheels("right") == (1, 2, 3) and m.side_wheels("left") == (4, 5, 6)
    _check_description(descriptions["plant"], m.plant_ports())
    _check_description(descriptions["drivetrain"], m.drivetrain_ports())
    system = ssmm_system(machine=m)
    assert len(system.connections) == 2 * 6 + 3


def test_six_wheel_drive_drives_each_side():
    """The hydrostatic drive of six wheels: straight ahead every wheel gets the same torque; in a
    turn the left side's three wheels get more than the right side's."""
    sides = ("right",) * 3 + ("left",) * 3
    drive = cat_hydrostatic(sides=sides, axles=(1, 2, 3, 1, 2, 3))
    state = drive.initial_state()
    assert len(state) == drivetrain.hd_state_layout(6)["size"] == 47  # 7 n + 5: per wheel 7 parts
    inputs, torques = np.zeros(9), np.zeros(6)
    inputs[:3] = 0.5, 1.0, 0.0
    for _ in range(50):
        assert drive.advance(state, inputs, 1e-3, torques) == 0
    assert np.allclose(torques, torques[0]) and torques[0] > 0
    state, inputs[1:3] = drive.initial_state(), (0.0, 1.0)
    for _ in range(50):
        assert drive.advance(state, inputs, 1e-3, torques) == 0
    assert np.all(torques[3:] > 0) and np.all(torques[:3] < 0)
    torque_model = cat_torque_model(sides=sides)
    assert torque_model.command(0.5, 0.0, 1.0).tolist()[:3] == [torque_model.command(0.5, 0.0, 1.0)[0]] * 3


def test_machine_file_errors_name_file_and_line(tmp_path):
    """`sides` of the wrong length, a bad side, an unknown machine, broken TOML: errors name
    the file and line (or the flag)."""
    text = six_wheel_text(sides='["right", "right", "left", "left"]')
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    line = next(i for i, s in enumerate(text.splitlines(), 1) if s.startswith("sides ="))
    with pytest.raises(machines.MachineError, match=rf"bad\.toml:{line}: \[wheels\] sides: must list one side per wheel"):
        machines.load(path)
    path.write_text(six_wheel_text(sides='["right", "right", "right", "left", "left", "up"]'), encoding="utf-8")
    with pytest.raises(machines.MachineError, match=rf"bad\.toml:{line}: .*'up'"):
        machines.load(path)
    path.write_text("name = 'x'\n[wheels\n", encoding="utf-8")
    with pytest.raises(machines.MachineError, match=r"bad\.toml:2: not valid TOML"):
        machines.load(path)
    with pytest.raises(machines.MachineError, match=r"^unknown machine 'nope'; shipped: .*cat262c"):
        machines.load("nope")


#: a change to the Cat's machine file -> (the line the error must name, a pattern of its message)
_BAD_ENTRIES = {
    "misspelt key": (("\nt_max =", "\nt_maxx ="), "t_maxx =", r"\[drivetrain\] t_maxx: unknown key; did you mean 't_max'\?"),
    "misspelt table": (("[imu]", "[imus]"), "[imus]", r"imus: unknown table; did you mean 'imu'\?"),
    "text for a number": (("\nmu = 0.55", '\nmu = "0.55"'), "mu =", r"\[contact\] mu: must be a number >= 0, got '0.55'"),
    "negative arm radius": (("\nradius = 0.15", "\nradius = -0.15"), "radius = -0.15",
                            r"\[arm\] radius: must be a positive number, got -0.15"),
    "drivetrain range": (("\nt_max = 1976.4", "\nt_max = -1.0"), "t_max =", r"\[drivetrain\] t_max: must be > 0, got -1.0"),
    "start mode": (('start = "equilibrium"', 'start = "drop"'), "start =", r"\[initial\] start: one of 'equilibrium'"),
    "a law's dotted key": (("\nK = 1.0e6", "\nkelvin_voigt.K = -3e5\nK = 1.0e6"), "kelvin_voigt.K",
                           r"\[contact.kelvin_voigt\] K: must be a positive number"),
    "a law's sub-table key": (("[imu]", "[contact.kelvin_voigt]\nKk = 1.0\n\n[imu]"), "Kk =",
                              r"\[contact.kelvin_voigt\] Kk: unknown key; did you mean 'K'\?"),
}


@pytest.mark.parametrize("case", _BAD_ENTRIES)
def test_machine_file_entries_are_checked(case, tmp_path):
    """A key no table has (a typo would leave its default in force), a value of the wrong kind
    or out of its range: MachineError naming the file, the entry's line and the key."""
    (old, new), marker, message = _BAD_ENTRIES[case]
    text = machines.resolve("cat262c").read_text(encoding="utf-8")
    assert text.count(old) == 1
    text = text.replace(old, new)
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    line = next(i for i, s in enumerate(text.splitlines(), 1) if s.lstrip().startswith(marker))
    with pytest.raises(machines.MachineError, match=rf"bad\.toml:{line}: {message}"):
        machines.load(path)


def _with_contact_law(lines: str) -> str:
    """The Cat's machine file with ``lines`` at the top of its [contact] table."""
    text = machines.resolve("cat262c").read_text(encoding="utf-8")
    return text.replace("[contact]", "[contact]\n" + lines, 1)


def test_contact_law_of_the_machine_file(tmp_path):
    """``[contact] law`` selects the law (its constants from ``[contact.NAME]``, in its units):
    the model's contact and the plant FMU's defaults follow; an unknown law names file and line."""
    path = tmp_path / "linear.toml"
    path.write_text(_with_contact_law('law = "kelvin_voigt"\nkelvin_voigt.K = 3e5\n'), encoding="utf-8")
    m = machines.load(path)
    c = m.model.contact
    assert (c.law, c.K, c.D, c.Kt) == ("kelvin_voigt", 3e5, 150.0, 3e5)
    ports = {p.name: p for p in m.plant_ports()}
    assert ports["contact_law"].start == "kelvin_voigt" and ports["contact_law"].kind == "String"
    assert (ports["contact.kelvin_voigt.K"].start, ports["contact.kelvin_voigt.K"].unit) == (3e5, "N/m")
    assert (ports["contact.K"].start, ports["contact.K"].unit) == (1e6, "N/m1.5")  # the thesis law's defaults
    cat = machines.load("cat262c")
    assert cat.model.contact.law == "hunt_crossley"
    # the plant's String parameter switches the law; the constants are that law's parameters
    values = {p.name: p.start for p in cat.plant_ports() if p.causality == "parameter"}
    values.update({"contact_law": "kelvin_voigt", "contact.kelvin_voigt.D": 400.0})
    c = plant.build_model(plant.parameters_from_values(values, cat.model), cat).contact
    assert (c.law, c.K, c.D, c.mu) == ("kelvin_voigt", 2e5, 400.0, cat.model.contact.mu)
    path.write_text(_with_contact_law('law = "linear"\n'), encoding="utf-8")
    line = next(i for i, s in enumerate(path.read_text(encoding="utf-8").splitlines(), 1) if s.startswith("law ="))
    with pytest.raises(machines.MachineError,
                       match=rf"linear\.toml:{line}: \[contact\] law: unknown contact law 'linear'; one of hunt_crossley"):
        machines.load(path)


def test_cli_refuses_a_bad_machine(capsys):
    """``ssmm run --machine`` with an unknown machine: exit 2 and a one-line error naming the
    flag, before anything is built."""
    assert cli.main(["run", "straight", "--machine", "nope", "--no-plots"]) == 2
    assert "--machine: unknown machine 'nope'" in capsys.readouterr().err


def test_ssmm_machines_lists_the_shipped_files(capsys):
    assert cli.main(["machines"]) == 0
    out = capsys.readouterr().out
    for name in machines.shipped():
        assert re.search(rf"^{name}\s+\d+\s+\d+\+\d+\s+\d+\s+[\d.]+\s+\S", out, re.M)


def test_imu_site_off_the_origin():
    """``[imu] position`` off the F1 origin: the specific force there is the origin's plus
    alpha x r + omega x (omega x r) (rigid base); yaw rate, roll and pitch are the base's."""
    m = machines.load("husky_a200")
    r = np.array(m.imu_position)
    assert np.any(r)
    sim = Simulator(m.model)
    sim.y[7:10] = [0.3, -0.2, 0.5]
    at_origin = dict(zip(plant.PlantOutputs(sim).names, plant.PlantOutputs(sim).values().copy()))
    outputs = m.plant_outputs_of(sim)
    at_site = dict(zip(outputs.names, outputs.values().copy()))
    alpha, omega = sim.packed.ydot[7:10], sim.y[7:10]
    expected = np.cross(alpha, r) + np.cross(omega, np.cross(omega, r))
    got = np.array([at_site[f"imu.specific_force.{a}"] - at_origin[f"imu.specific_force.{a}"] for a in "xyz"])
    assert got == pytest.approx(expected, abs=1e-9)
    for name in ("imu.yaw_rate", "imu.roll", "imu.pitch"):
        assert at_site[name] == at_origin[name]


def test_six_wheel_drive_holds_its_initial_torques():
    """Started with holding torques, the six-wheel drive outputs them at rest and keeps them
    (each side's integral the mean, its two chain springs what moves the shares to them)."""
    tau = [300.0, 700.0, 1100.0, 250.0, 650.0, 1050.0]
    drive = cat_hydrostatic(sides=("right",) * 3 + ("left",) * 3, axles=(1, 2, 3, 1, 2, 3), initial_torque=tau)
    x = drive.initial_state()
    assert drive.torques(x).tolist() == tau
    for _ in range(200):
        x = drive.step(x, 0.3, 0.0, 0.0, 1e-3, [0.0] * 6)
    assert np.allclose(drive.torques(x), tau, rtol=0, atol=1e-9)
