"""The dynamics (plant) FMU: model description, settling on the ground, FMU state, bad input,
equality with a direct ssmm_core run, several instances, start-up from a cached core."""
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")

from fmpy import simulate_fmu  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from fmu_helpers import Instance, fmus  # noqa: E402,F401 (fixture)
from ssmm_core.components import plant  # noqa: E402
from ssmm_core.engine import reference
from ssmm_core.engine.model import cat262c  # noqa: E402
from ssmm_core.parsers import machine as machines

MODEL = cat262c()
WEIGHT = MODEL.total_mass * 9.81
_, _HOLD = reference.inverse_dynamics(MODEL, MODEL.x0, MODEL.q0, np.zeros(5), np.zeros(6), np.zeros(5))
ARM_HOLD = float(_HOLD[4])  # static arm-holding torque at the initial angle (N m)
REAL_OUTPUTS = [n for n in plant.output_names(MODEL) if n != "contact.active_points"]
TORQUES = ["wheel[1].torque", "wheel[2].torque", "wheel[3].torque", "wheel[4].torque", "arm[1].torque"]


def test_model_description(fmus):
    md = fmus["dynamics"]["md"]
    assert validate_fmu(str(fmus["dynamics"]["path"])) == []
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit in units, v.name
    names = {v.name for v in md.modelVariables}
    for expected in TORQUES + ["terrain.normal.z", "terrain.offset", "contact.K", "load_mass",
                               "wheel[3].normal_force", "imu.specific_force.z", "base.velocity_world.x"]:
        assert expected in names
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert [o.variable.name for o in md.outputs] == plant.output_names(MODEL)
    # outputs are step results; the contact forces (and the specific force) at an instant also
    # depend on the terrain plane given for it
    terrain = ["terrain.normal.x", "terrain.normal.y", "terrain.normal.z", "terrain.offset"]
    deps = {o.variable.name: sorted(v.name for v in o.dependencies) for o in md.outputs}
    assert deps["wheel[3].normal_force"] == deps["contact.total_normal_force"] == sorted(terrain)
    assert deps["imu.specific_force.z"] == sorted(terrain)
    assert deps["base.position.x"] == deps["wheel[1].rate"] == deps["imu.yaw_rate"] == []


def test_settles_on_flat_ground_with_weight_as_normal_force(fmus):
    """Dropped from z = 0.95 m (start = given, the thesis's start), the plant settles with the
    weight as its normal force."""
    signals = np.array([(0.0, ARM_HOLD), (10.0, ARM_HOLD)], dtype=[("time", float), ("arm[1].torque", float)])
    # the arm is locked by a large joint friction and held by its static torque
    res = simulate_fmu(str(fmus["dynamics"]["path"]), stop_time=10.0, step_size=1e-3, output_interval=0.01,
                       input=signals, start_values={"arm.friction": 1e6, "start": "given"},
                       output=["contact.total_normal_force", "base.position.z", "contact.active_points"])
    t, normal = res["time"], res["contact.total_normal_force"]
    late, early = normal[t >= 8.0], normal[(t >= 2.0) & (t < 4.0)]
    # the contact's damping leaves a decaying ripple around the weight
    assert late.mean() == pytest.approx(WEIGHT, rel=3e-3)
    assert np.abs(late - WEIGHT).max() < 0.5 * np.abs(early - WEIGHT).max()
    assert 0.90 < res["base.position.z"][-1] < 0.95 and res["contact.active_points"][-1] >= 4


def _drive(inst, steps, h=1e-3, torques=(900.0, 900.0, 400.0, 400.0, ARM_HOLD)):
    for name, value in zip(TORQUES, torques):
        inst.set(name, value)
    for _ in range(steps):
        inst.step(h)


def test_outputs_equal_a_direct_core_run(fmus):
    inst = Instance(fmus["dynamics"], "plant_direct", params={"load_mass": 400.0, "contact.mu": 0.7})
    _drive(inst, 300)
    got = inst.get(*REAL_OUTPUTS)
    inst.close()
    sim = plant.build_simulator(plant.PlantParameters(load_mass=400.0, mu=0.7), machines.load("cat262c"))
    for _ in range(300):
        sim.advance(1e-3, [900.0, 900.0, 400.0, 400.0, ARM_HOLD])
    expected = plant.plant_outputs(sim)
    expected.pop("contact.active_points")
    assert got == list(expected.values())  # the adapter adds nothing: bit-identical


def test_contact_law_parameter_selects_the_law(fmus):
    """contact_law = kelvin_voigt with its own constants (N/m): the FMU's outputs equal a core
    run of that law, bit for bit; an unknown law refuses every step, naming the laws."""
    inst = Instance(fmus["dynamics"], "plant_linear", params={"contact.kelvin_voigt.K": 3e5,
                                                              "contact.kelvin_voigt.D": 300.0},
                    strings={"contact_law": "kelvin_voigt"})
    _drive(inst, 300)
    got = inst.get(*REAL_OUTPUTS)
    inst.close()
    sim = plant.build_simulator(plant.PlantParameters(contact_law="kelvin_voigt", K=3e5, D=300.0), machines.load("cat262c"))
    assert sim.model.contact.law == "kelvin_voigt" and sim.model.contact.Kt == 3e5
    for _ in range(300):
        sim.advance(1e-3, [900.0, 900.0, 400.0, 400.0, ARM_HOLD])
    expected = plant.plant_outputs(sim)
    expected.pop("contact.active_points")
    assert got == list(expected.values())
    inst = Instance(fmus["dynamics"], "plant_law", strings={"contact_law": "linear"})
    assert _status_of_step(inst) != "ok"
    assert any("'hunt_crossley', 'kelvin_voigt'" in m for m in inst.errors())
    inst.close()


def test_state_save_restore_and_serialise(fmus):
    a = Instance(fmus["dynamics"], "plant_a")
    _drive(a, 100)
    state = a.f.getFMUstate()
    blob = a.f.serializeFMUstate(state)
    _drive(a, 50, torques=(-500.0, -500.0, 800.0, 800.0, ARM_HOLD))
    first = a.get(*REAL_OUTPUTS)
    a.f.setFMUstate(state)
    a.t = 0.1
    _drive(a, 50, torques=(-500.0, -500.0, 800.0, 800.0, ARM_HOLD))
    again = a.get(*REAL_OUTPUTS)
    assert again == first  # bit-identical
    b = Instance(fmus["dynamics"], "plant_b")
    b.f.setFMUstate(b.f.deSerializeFMUstate(blob))
    b.t = 0.1
    _drive(b, 50, torques=(-500.0, -500.0, 800.0, 800.0, ARM_HOLD))
    assert b.get(*REAL_OUTPUTS) == first
    a.f.freeFMUstate(state)
    a.close()
    b.close()


def _status_of_step(inst, h=1e-3):
    from fmpy.fmi1 import FMICallException
    try:
        inst.step(h)
        return "ok"
    except FMICallException as exc:  # refused: the FMU is still at inst.t, where the next step starts
        return str(exc)


@pytest.mark.parametrize("name, value, message", [
    ("arm[1].torque", float("nan"), "arm[1].torque"),
    ("wheel[2].torque", float("inf"), "wheel[2].torque"),
    ("terrain.normal.x", float("nan"), "terrain.normal.x"),
])
def test_non_finite_inputs_are_refused(fmus, name, value, message):
    inst = Instance(fmus["dynamics"], "plant_bad")
    _drive(inst, 20)
    before = inst.get("base.position.x", "base.position.z")
    inst.set(name, value)
    assert _status_of_step(inst) != "ok"
    assert any(message in m for m in inst.errors())
    assert inst.get("base.position.x", "base.position.z") == before
    inst.set(name, 0.0 if "torque" in name else 0.0)
    assert _status_of_step(inst) == "ok"  # recovers once the input is valid again
    inst.close()


def test_terrain_normal_zero_refused_non_unit_normalised(fmus):
    inst = Instance(fmus["dynamics"], "plant_terrain")
    for comp, value in zip(("x", "y", "z"), (0.0, 0.0, 0.0)):
        inst.set(f"terrain.normal.{comp}", value)
    assert _status_of_step(inst) != "ok"
    assert any("terrain.normal" in m and "zero" in m for m in inst.errors())
    inst.close()
    a = Instance(fmus["dynamics"], "plant_unit")
    b = Instance(fmus["dynamics"], "plant_scaled")
    b.set("terrain.normal.z", 3.0)
    b.set("terrain.offset", 0.0)
    _drive(a, 50)
    _drive(b, 50)
    assert a.get("base.position.z", "contact.total_normal_force") == b.get("base.position.z", "contact.total_normal_force")
    a.close()
    b.close()


def _refused_then_default(fmu, name, value, integer=False):
    """Set parameter ``name`` to ``value`` before initialisation: assert fmi2Error (outside its
    port's range, refused at the set), then that the plant initialises and steps with its
    default; the error lines logged."""
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave
    from harness.cosim.master import capturing_callbacks

    md, messages = fmu["md"], []
    cb = capturing_callbacks(messages)
    f = FMU2Slave(guid=md.guid, unzipDirectory=fmu["dir"], modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=f"plant_{name}")
    f.instantiate(callbacks=cb, loggingOn=True)
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    with pytest.raises(FMICallException) as exc:
        (f.setInteger if integer else f.setReal)([fmu["vr"][name]], [value])
    assert exc.value.status == 3  # fmi2Error
    f.exitInitializationMode()
    f.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)  # raises unless fmi2OK
    f.terminate()
    f.freeInstance()
    return [m for s, m in messages if s >= 2]


@pytest.mark.parametrize("name, value", [("contact.K", -1.0), ("load_mass", -10.0), ("internal_step", 0.0)])
def test_absurd_parameters_are_refused_at_the_set(fmus, name, value):
    """Behaviour: a parameter outside its range is refused when set (fmi2Error, named); the plant
    keeps its default and runs."""
    errors = _refused_then_default(fmus["dynamics"], name, value)
    assert len(errors) == 1 and f"'{name}' must be" in errors[0], errors


def test_too_few_contact_points_refused(fmus):
    """Behaviour: fewer than 3 contact points per wheel are refused at fmi2SetInteger."""
    errors = _refused_then_default(fmus["dynamics"], "contact_points_per_wheel", 2, integer=True)
    assert len(errors) == 1 and "'contact_points_per_wheel' must be >= 3" in errors[0], errors


def test_non_positive_step_and_blow_up(fmus):
    inst = Instance(fmus["dynamics"], "plant_step")
    _drive(inst, 10)
    before = inst.get("base.position.z")
    assert _status_of_step(inst, 0.0) != "ok" and _status_of_step(inst, -1e-3) != "ok"
    inst.set("arm[1].torque", 1e300)  # finite but absurd: the state overflows within a few steps
    for _ in range(3):  # (one RK4 step overflows; Euler's first step is still finite)
        before = inst.get("base.position.z")
        status = _status_of_step(inst)
        if status != "ok":
            break
    assert status != "ok"
    assert any("diverged" in m for m in inst.errors())  # the guard's verdict, or a non-finite state
    assert inst.get("base.position.z") == before  # the refused step kept the state
    inst.close()


def test_communication_step_not_a_multiple_of_the_internal_step(fmus):
    a = Instance(fmus["dynamics"], "plant_25")
    _drive(a, 40, h=2.5e-3)
    b = Instance(fmus["dynamics"], "plant_10")
    _drive(b, 100, h=1e-3)
    za, zb = a.get("base.position.z")[0], b.get("base.position.z")[0]
    assert abs(za - zb) < 1e-3
    a.close()
    b.close()


def test_three_fmus_and_two_plants_in_one_process(fmus):
    plants = [Instance(fmus["dynamics"], f"plant_{k}", params={"load_mass": 400.0 * k}) for k in range(2)]
    drive = Instance(fmus["drivetrain"], "drive")
    pid = Instance(fmus["pid"], "pid")
    for inst in plants:
        _drive(inst, 100)
    drive.step(1e-3)
    pid.step(1e-3)
    z0, z1 = (p.get("base.position.z")[0] for p in plants)
    assert z0 != z1  # independent instances with their own parameters
    for inst in plants + [drive, pid]:
        inst.close()


def test_fresh_process_imports_the_core_from_the_per_user_cache(fmus, tmp_path):
    cache = tmp_path / "cache"
    code = textwrap.dedent(f"""
        import json, sys
        from fmpy import simulate_fmu
        simulate_fmu({str(fmus["dynamics"]["path"])!r}, stop_time=0.01, step_size=1e-3)
        core = [m for name, m in sys.modules.items() if name.startswith("ssmm_core_")]
        print(json.dumps(core[0].__file__), flush=True)  # the FMU's own copy, under its private name
    """)
    env = dict(os.environ, SSMM_CACHE_DIR=str(cache))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    core_file = json.loads(out.stdout.strip().splitlines()[-1])
    assert core_file.startswith(str(cache))
    core = Path(core_file).parent  # numba's caches are in each (sub)package's __pycache__
    assert list(core.rglob("__pycache__/*.nbi")) and (core / "__pycache__" / "ssmm_compiled.json").is_file(), \
        "the copied core lacks the compiled code the FMU ships"
