"""One plant output table (``ssmm_core.components.plant.output_table``) behind the plant FMU's model
description, the results.csv header of a master run and the compiled output kernel.

Kinds of check: the kernel tests are analytic (the expected values follow from the state set or
from statics, not from the code under test); the FMU and CSV tests are consistency checks
between the three places (they fail when one of them stops taking its outputs from the table);
the three-link test is a change-detector of what the table expands.
"""
import csv
import math
from xml.etree import ElementTree as ET

import numpy as np
import pytest

pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")

from fmpy import read_model_description  # noqa: E402
from pythonfmu.builder import get_model_description  # noqa: E402

from fmu_helpers import fmu_dir, fmus  # noqa: E402,F401 (fixtures)
from harness.fmu import build  # noqa: E402
from harness.cosim import experiment, master  # noqa: E402
from harness.results import read_csv  # noqa: E402
from harness.scenarios import load_scenario  # noqa: E402
from harness.cosim.system import ssmm_system  # noqa: E402
from ssmm_core.parsers import machine as machines  # noqa: E402
from ssmm_core.engine import model as core_model, reference, units
from ssmm_core.components import plant
from ssmm_core.engine.model import cat262c, three_link_arm_machine  # noqa: E402
from ssmm_core.engine.spatial import rq  # noqa: E402
from ssmm_core.engine.simulator import Simulator, initial_state  # noqa: E402

G = 9.81
TABLE = plant.output_table(cat262c())


def _by_name(table):
    return {o.name: o for o in table}


def _plant_columns(table):
    return ["plant." + o.name for o in table if o.kind == "Real"]


def _fmu_outputs(md):
    return [v for v in md.modelVariables if v.causality == "output"]


def test_table_is_well_formed():
    """Structural: unique names, slots 0..n-1 in order, every unit in the unit registry, the one
    Integer output a count."""
    assert len({o.name for o in TABLE}) == len(TABLE)
    assert [o.slot for o in TABLE] == list(range(len(TABLE)))
    assert all(o.unit in units.SI and o.description for o in TABLE)
    assert [o.name for o in TABLE if o.kind == "Integer"] == ["contact.active_points"]
    assert {o.kind for o in TABLE} == {"Real", "Integer"}


def test_fmu_model_description_is_the_table(fmus):  # noqa: F811
    """Consistency: the built plant FMU's outputs are the table's, in slot order, with its
    units (as written in modelDescription.xml, each defined there), descriptions and types."""
    md = fmus["dynamics"]["md"]
    outputs = _fmu_outputs(md)
    assert [v.name for v in outputs] == [o.name for o in TABLE]
    defined = {u.name for u in md.unitDefinitions}
    for v, o in zip(outputs, TABLE):
        assert (v.type, v.description) == (o.kind, o.description), o.name
        if o.kind == "Real":
            assert v.unit == o.unit and v.unit in defined, o.name
        else:
            assert v.unit is None, o.name  # FMI 2.0: an Integer has no unit


def test_results_csv_header_is_the_table(fmu_dir, tmp_path):  # noqa: F811
    """Consistency: a short three-FMU run's results.csv names its plant columns
    ``plant.<name>`` for each Real output of the table, in slot order; the reader gives the same
    names. The first row holds the initial base position: (0, 0) and the height of the
    equilibrium on flat ground (ssmm_core.engine.equilibrium, the default start)."""
    scenario = load_scenario("straight")
    scenario.duration = 0.05
    result = experiment.run_scenario(scenario, tmp_path, fmu_dir, progress=False)
    with open(result.csv, newline="") as fh:
        header = next(csv.reader(fh))
    assert [c for c in header if c.startswith("plant.")] == _plant_columns(TABLE)
    data = read_csv(result.csv)
    assert list(data.dtype.names) == header
    first = [data[f"plant.base.position.{a}"][0] for a in "xyz"]
    from ssmm_core.engine import equilibrium

    assert first == pytest.approx([0.0, 0.0, equilibrium.solve(cat262c()).pose["z"]], abs=1e-12)


def _outputs_at(sim):
    """The kernel's output array at the simulator's state (filled with NaN first: every slot
    must be written) and its values by name."""
    outputs = plant.PlantOutputs(sim)
    outputs._out[:] = np.nan
    values = outputs.values()
    assert not np.isnan(values).any(), [o.name for o in outputs.table if np.isnan(values[o.slot])]
    assert len(values) == len(outputs.table)
    return {o.name: values[o.slot] for o in outputs.table}


def test_kernel_slots_hold_the_state_they_name():
    """Analytic: a base in the air at a known position, yaw, body rates and wheel rates; each
    slot named in the table holds what the state says (rotations by rotz(yaw) by hand)."""
    yaw, wz, vx = 0.7, 0.3, 2.0
    sim = plant.build_simulator(plant.PlantParameters(initial_position=(1.5, -2.0, 3.0),
                                                      initial_rpy=(0.0, 0.0, yaw), start="given"), machines.load("cat262c"))
    t, y, terrain = sim.get_state()
    y = y.copy()
    y[sim.layout.omega] = (0.0, 0.0, wz)
    y[sim.layout.velocity] = (vx, 0.0, 0.0)
    for k, body in enumerate(sim.model.wheel_bodies, 1):
        y[sim.layout.joint_rate(body)] = float(k)
    sim.set_state((t, y, terrain))
    out = _outputs_at(sim)
    assert [out[f"base.quaternion[{i}]"] for i in range(1, 5)] == y[sim.layout.quaternion].tolist()
    assert [out[f"base.position.{a}"] for a in "xyz"] == [1.5, -2.0, 3.0]
    assert [out["base.roll"], out["base.pitch"], out["base.yaw"]] == pytest.approx([0.0, 0.0, yaw], abs=1e-12)
    assert [out[f"base.omega_world.{a}"] for a in "xyz"] == pytest.approx([0.0, 0.0, wz], abs=1e-12)
    assert [out[f"base.velocity.{a}"] for a in "xyz"] == [vx, 0.0, 0.0]
    assert [out[f"base.velocity_world.{a}"] for a in "xyz"] == pytest.approx(
        [vx * math.cos(yaw), vx * math.sin(yaw), 0.0], abs=1e-12)
    assert [out[f"wheel[{k}].rate"] for k in range(1, 5)] == [1.0, 2.0, 3.0, 4.0]
    assert [out[f"wheel[{k}].angle"] for k in range(1, 5)] == [0.0] * 4
    assert out["arm[1].angle"] == pytest.approx(math.radians(-30.0), abs=1e-12)
    assert out["imu.yaw_rate"] == wz and out["imu.roll"] == out["base.roll"]
    assert out["contact.total_normal_force"] == 0.0 and out["contact.active_points"] == 0  # in the air


def test_kernel_contact_slots_at_rest():
    """Analytic (statics): settled on flat ground the total normal force is the weight m g
    (within 1 %), the wheels carry all of it, the base corners and the arm tip nothing, and the
    accelerometer reads +g along z of the level base. A damping D far above the file's makes it
    settle in 1.5 s; the static equilibrium does not depend on D."""
    machine = cat262c()
    _, hold = reference.inverse_dynamics(machine, machine.x0, machine.q0, np.zeros(5), np.zeros(6), np.zeros(5))
    sim = plant.build_simulator(plant.PlantParameters(D=6e4, arm_friction=1e6), machines.load("cat262c"))
    for _ in range(1500):
        sim.advance(1e-3, [0.0, 0.0, 0.0, 0.0, float(hold[4])])
    out = _outputs_at(sim)
    weight = machine.total_mass * G
    assert out["contact.total_normal_force"] == pytest.approx(weight, rel=0.01)
    wheels = sum(out[f"wheel[{k}].normal_force"] for k in range(1, 5))
    assert wheels == pytest.approx(out["contact.total_normal_force"], rel=1e-12)
    assert all(out[f"{part}.force.{a}"] == 0.0 for part in ("base_corners", "arm_tip") for a in "xyz")
    assert out["imu.specific_force.z"] == pytest.approx(G, rel=0.01)
    assert 4 <= out["contact.active_points"] <= 4 * 34


def _three_link_fmu_description(monkeypatch, tmp_path):
    """The plant FMU's model description for the three-link machine, produced in this process
    the way pythonfmu does when ``harness.fmu.build`` builds the FMU (its ``get_model_description``
    of the FMU class: ``SsmmSlave.to_xml``) with the FMU script's machine swapped: the shipped FMU
    is built for the one-link Cat 262C (its machine interface object swapped for the three-link one's)."""
    three = machines.from_dict(core_model.three_link_arm_parameters(), "three_link.toml")
    monkeypatch.setattr(machines, "in_resources", lambda resources: three)
    script = build.FMU_SRC / "ssmm_dynamics.py"
    cls, _ = build.load_slave_class(script)
    _, xml = get_model_description(script, "_ssmm_three_link_dynamics", cls.__name__)
    path = tmp_path / "modelDescription.xml"
    path.write_bytes(ET.tostring(xml, encoding="utf-8"))
    return read_model_description(str(path))


def test_more_arm_links_change_only_what_the_table_expands(fmus, monkeypatch, tmp_path):  # noqa: F811
    """Change-detector: the three-link arm adds arm[2..3] angle and rate, and nothing else, to
    the table, the kernel's array (holding the initial joint angles, analytic), the FMU's
    outputs and the results.csv header; more contact points change nothing."""
    three = plant.output_table(three_link_arm_machine())
    added = {f"arm[{k}].{q}" for k in (2, 3) for q in ("angle", "rate")}
    assert {o.name for o in three} - {o.name for o in TABLE} == added
    one, more = _by_name(TABLE), _by_name(three)
    assert all((more[n].unit, more[n].description, more[n].kind) == (o.unit, o.description, o.kind)
               for n, o in one.items())
    assert plant.output_table(cat262c(n_contact_points=64)) == TABLE

    machine = three_link_arm_machine()
    out = _outputs_at(Simulator(machine, None, 1e-3, initial_state(machine)))
    assert [out[f"arm[{k}].angle"] for k in (1, 2, 3)] == pytest.approx(np.radians([-30.0, 10.0, 5.0]), abs=1e-12)

    md = _three_link_fmu_description(monkeypatch, tmp_path)
    assert [v.name for v in _fmu_outputs(md)] == [o.name for o in three]
    assert {v.name: v.unit for v in _fmu_outputs(md) if v.type == "Real"} == {
        o.name: o.unit for o in three if o.kind == "Real"}
    descriptions = {"plant": md, "drivetrain": fmus["drivetrain"]["md"], "pid": fmus["pid"]["md"]}
    _, header = master.csv_columns(ssmm_system(), descriptions)
    assert [c for c in header if c.startswith("plant.")] == _plant_columns(three)


def test_kernel_forces_and_imu_are_the_derivatives_at_the_state():
    """Behaviour (the outputs' meaning, recomputed in numpy): driving, at an IMU site off the F1
    origin, each wheel's summed normal force and its force along the base's x and y axes, the
    total normal force and active points are those of ``Simulator.contacts`` at the state, and
    the specific force is the IMU site's acceleration minus gravity from ``Simulator.derivative``
    with the held torques, to 1e-12 relative (the kernel inlines the derivative's parts)."""
    sim = plant.build_simulator(plant.PlantParameters(), machines.load("cat262c"))
    tau = [3000.0, 3000.0, 2500.0, 2500.0, 0.0]
    for _ in range(400):
        sim.advance(1e-3, tau)
    r = np.array([0.4, -0.2, 0.3])
    outputs = plant.PlantOutputs(sim, imu_position=r)
    out = {o.name: v for o, v in zip(outputs.table, outputs.values().copy())}
    ydot = sim.derivative(tau)
    c = sim.contacts(refresh=False)  # of that derivative
    y = sim.y
    E = rq(y[sim.layout.quaternion])  # F0 to F1
    scale = max(abs(c.normal_force).max(), 1.0)
    for k in range(1, 5):
        idx = c.sets[f"wheel[{k}]"]
        f = c.force[idx].sum(axis=0)
        assert abs(out[f"wheel[{k}].normal_force"] - c.normal_force[idx].sum()) <= 1e-12 * scale * len(idx)
        assert abs(out[f"wheel[{k}].longitudinal_force"] - (E @ f)[0]) <= 1e-12 * scale * len(idx)
        assert abs(out[f"wheel[{k}].lateral_force"] - (E @ f)[1]) <= 1e-12 * scale * len(idx)
    assert out["contact.total_normal_force"] == pytest.approx(c.normal_force.sum(), rel=1e-12)
    assert out["contact.active_points"] == c.in_contact.sum() > 0
    omega, v = y[sim.layout.omega], y[sim.layout.velocity]
    alpha, a = ydot[sim.layout.omega], ydot[sim.layout.velocity]
    accel = a + np.cross(omega, v) + np.cross(alpha, r) + np.cross(omega, np.cross(omega, r))
    specific = accel - E @ sim.model.gravity
    for k, axis in enumerate("xyz"):
        assert out[f"imu.specific_force.{axis}"] == pytest.approx(specific[k], rel=1e-12, abs=1e-9)
