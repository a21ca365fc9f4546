"""The native loader's fast path (fmu_src/native/fmi2_loader.c): which FMI calls it serves
without entering Python, and that it gives what the Python path gives.

The FMUs run in this process (fmpy), so their Python classes are at hand: each test counts the
calls that reach the slave's Python methods. Physics is not checked here: the outputs' equality
with a direct ssmm_core run (test_fmu_dynamics, test_fmu_drivetrain_pid) and the independent
hosts (test_fmu_hosts) run through the same fast path."""
import math
import sys
from pathlib import Path

import pytest

pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")

from fmpy.fmi1 import FMICallException  # noqa: E402

from fmu_helpers import Instance, fmus  # noqa: E402,F401 (fixture)

TORQUES = ["wheel[1].torque", "wheel[2].torque", "wheel[3].torque", "wheel[4].torque", "arm[1].torque"]
RATES = ["wheel[1].rate", "wheel[2].rate", "wheel[3].rate", "wheel[4].rate", "arm[1].angle", "arm[1].rate"]


def _slave_class(fmu, name):
    """The FMU's slave class as pythonfmu imported it in this process: from the resources folder
    of the first copy of the FMU loaded (one module per process, shared by every copy); not the
    FMI 3.0 FMU's (its own modules, named ..._fmi3)."""
    for module in [m for m in list(sys.modules.values()) if not getattr(m, "__name__", "").endswith("_fmi3")]:
        cls = getattr(module, name, None)
        path = getattr(module, "__file__", None)
        if isinstance(cls, type) and path and Path(path).parent.name == "resources":
            return cls
    raise LookupError(f"{name} is not imported")


class _Counter:
    """Counts the calls of some methods of a class (monkeypatched for one test)."""

    def __init__(self, monkeypatch, cls, names):
        self.calls = dict.fromkeys(names, 0)
        for name in names:
            original = getattr(cls, name)

            def counted(self_, *args, _original=original, _name=name):
                self.calls[_name] += 1
                return _original(self_, *args)
            monkeypatch.setattr(cls, name, counted)

    def reset(self):
        self.calls = dict.fromkeys(self.calls, 0)


def test_plant_steps_sets_and_reads_joints_without_python(fmus, monkeypatch):
    inst = Instance(fmus["dynamics"], "plant_fast")
    count = _Counter(monkeypatch, _slave_class(fmus["dynamics"], "SsmmDynamics"),
                     ["step", "get_real", "set_real", "update_outputs"])
    for k in range(50):
        for name, value in zip(TORQUES, (900.0, 900.0, 400.0 + k, 400.0, 0.0)):
            inst.set(name, value)
        inst.step(1e-3)
        rates = inst.get(*RATES)
    assert count.calls == {"step": 0, "get_real": 0, "set_real": 0, "update_outputs": 0}
    assert all(math.isfinite(r) for r in rates) and rates[0] != 0.0
    # the outputs computed on demand after a step (contact forces, IMU, the Integer count of
    # active points) are computed by compiled code at the first read, Integer ones included
    for _ in range(400):  # on the ground
        inst.step(1e-3)
    forces = inst.get("wheel[1].normal_force", "contact.total_normal_force")
    active = inst.f.getInteger([inst.vr["contact.active_points"]])
    assert count.calls["update_outputs"] == 0 and forces[1] > 0.0 and active[0] > 0
    inst.set("terrain.offset", 0.0)  # the same plane again: out of date, recomputed by Python
    assert inst.f.getInteger([inst.vr["contact.active_points"]]) == active
    assert inst.get("wheel[1].normal_force", "contact.total_normal_force") == forces
    assert count.calls["update_outputs"] == 1
    # a new terrain plane: that step runs in Python (it builds the terrain), the next ones not
    inst.set("terrain.offset", -0.01)
    count.reset()
    for _ in range(3):
        inst.step(1e-3)
    assert count.calls["step"] == 1
    # a non-finite input: the compiled step refuses, Python's names the input
    inst.set("wheel[2].torque", float("inf"))
    with pytest.raises(FMICallException):
        inst.step(1e-3)
    assert count.calls["step"] == 2
    assert any("wheel[2].torque" in m for m in inst.errors())
    inst.close()


def test_a_parameter_is_set_through_python(fmus, monkeypatch):
    """Only inputs take the fast path: a parameter's set reaches the slave (the loader refuses
    it, so pythonfmu's path applies FMI's rules and ours)."""
    count = _Counter(monkeypatch, _slave_class(fmus["dynamics"], "SsmmDynamics"), ["set_real"])
    inst = Instance(fmus["dynamics"], "plant_param", params={"load_mass": 100.0})
    assert count.calls["set_real"] == 1
    assert inst.get("load_mass") == [100.0]
    inst.close()


def test_reset_registers_the_new_slave(fmus, monkeypatch):
    """fmi2Reset makes pythonfmu build a new Python slave: the loader drops the old one's buffer
    (freed with it) and takes the new one's at its initialisation."""
    inst = Instance(fmus["dynamics"], "plant_reset")
    inst.set("wheel[1].torque", 700.0)
    for _ in range(20):
        inst.step(1e-3)
    moved = inst.get("wheel[1].rate")[0]
    inst.f.reset()
    count = _Counter(monkeypatch, _slave_class(fmus["dynamics"], "SsmmDynamics"), ["step", "get_real"])
    assert inst.get("wheel[1].rate") == [0.0]  # before its initialisation: through Python
    assert count.calls["get_real"] == 1
    inst.f.setupExperiment(startTime=0.0)
    inst.f.enterInitializationMode()
    inst.f.exitInitializationMode()
    inst.t = 0.0
    inst.set("wheel[1].torque", 700.0)
    for _ in range(20):
        inst.step(1e-3)
    assert inst.get("wheel[1].rate") == [moved]  # the same run again, bit for bit
    assert count.calls == {"step": 0, "get_real": 1}
    inst.close()


def test_pid_torque_and_step_without_python(fmus, monkeypatch):
    """The torque has direct feedthrough: read after its inputs were set, it is recomputed by the
    compiled output update; the step is compiled too. Both agree with ssmm_core's ArmPid."""
    from ssmm_core.components import arm_pid

    inst = Instance(fmus["pid"], "pid_fast", params={"initial_torque": 1000.0})
    count = _Counter(monkeypatch, _slave_class(fmus["pid"], "SsmmArmPid"),
                     ["step", "get_real", "set_real", "update_outputs"])
    from ssmm_core.parsers import machine

    ctrl, state = arm_pid.pid_from_parameters({"initial_torque": 1000.0}, machine.load(None).pid_parameters(1))
    for k in range(30):
        inputs = (0.1, 0.1 - 0.002 * k, 0.01 * k)
        for name, value in zip(("reference", "angle", "rate"), inputs):
            inst.set(name, value)
        assert inst.get("torque") == [ctrl.torque(state, *inputs)]
        inst.step(1e-3)
        state = ctrl.step(state, *inputs, 1e-3)[1]
    assert count.calls == {"step": 0, "get_real": 0, "set_real": 0, "update_outputs": 0}
    # a non-finite input: the compiled update refuses, Python keeps the last torque
    last = inst.get("torque")
    inst.set("angle", float("nan"))
    assert inst.get("torque") == last and count.calls["update_outputs"] == 1
    inst.close()


def test_drivetrain_steps_without_python(fmus, monkeypatch):
    from ssmm_core.components import drivetrain

    inst = Instance(fmus["drivetrain"], "drive_fast")
    count = _Counter(monkeypatch, _slave_class(fmus["drivetrain"], "SsmmDrivetrain"), ["step", "get_real", "set_real"])
    from ssmm_core.parsers import machine

    drive = machine.load(None).drivetrain({})
    state = drive.initial_state()
    names = ["joystick.accelerator", "joystick.linear", "joystick.turn"] + [f"wheel[{k}].rate" for k in range(1, 5)]
    for k in range(40):
        inputs = [0.5, 1.0, 0.2, 0.1 * k, 0.1 * k, 0.12 * k, 0.12 * k]
        for name, value in zip(names, inputs):
            inst.set(name, value)
        inst.step(1e-3)
        state = drive.step(state, *inputs[:3], 1e-3, inputs[3:])
        assert inst.get(*[f"wheel[{j}].torque" for j in range(1, 5)]) == drive.torques(state).tolist()
    assert count.calls == {"step": 0, "get_real": 0, "set_real": 0}
    inst.close()


def test_a_second_copy_of_an_fmu_in_the_process_takes_the_fast_path(fmus, monkeypatch, tmp_path):
    """The FMUs' Python modules are imported once per process and shared by every copy of an FMU
    (a master extracts each run's FMUs anew): each slave registers with its own copy's binary."""
    import shutil

    from fmpy import extract

    for k in range(2):
        folder = extract(str(fmus["dynamics"]["path"]), unzipdir=str(tmp_path / f"copy{k}"))
        inst = Instance({**fmus["dynamics"], "dir": folder}, f"plant_copy{k}")
        count = _Counter(monkeypatch, _slave_class(fmus["dynamics"], "SsmmDynamics"), ["step"])
        inst.set("wheel[1].torque", 500.0)
        for _ in range(5):
            inst.step(1e-3)
        assert count.calls["step"] == 0, f"copy {k}"
        inst.close()
        shutil.rmtree(folder)


def test_outputs_after_terminate(fmus):
    """FMI 2.0 allows reading values after fmi2Terminate, when the plant has released its
    simulator: the loader drops the compiled model there, and the values read are the last."""
    inst = Instance(fmus["dynamics"], "plant_terminated")
    inst.set("wheel[1].torque", 500.0)
    for _ in range(10):
        inst.step(1e-3)
    rate = inst.get("wheel[1].rate")
    inst.f.terminate()
    assert inst.get("wheel[1].rate") == rate
    assert all(math.isfinite(v) for v in inst.get("contact.total_normal_force", "imu.specific_force.z"))
    inst.f.freeInstance()


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_each_integrator_steps_compiled_as_the_core_steps(fmus, monkeypatch, integrator):
    """The plant's compiled step is the one of its integrator (one cfunc each): no step reaches
    Python, and the joint rates equal a direct ssmm_core run's with that integrator, bit for bit
    (a wrong integrator's step would differ from the first step on)."""
    import numpy as np

    from ssmm_core.components import plant
    from ssmm_core.parsers import machine as machines

    inst = Instance(fmus["dynamics"], f"plant_{integrator}", strings={"integrator": integrator})
    count = _Counter(monkeypatch, _slave_class(fmus["dynamics"], "SsmmDynamics"), ["step"])
    sim = plant.build_simulator(plant.PlantParameters(integrator=integrator), machines.load("cat262c"))
    tau = [900.0, 900.0, 400.0, 400.0, 0.0]
    for name, value in zip(TORQUES, tau):
        inst.set(name, value)
    for _ in range(100):
        inst.step(1e-3)
        sim.advance(1e-3, tau)
    assert count.calls["step"] == 0
    joints = sim.qd
    assert inst.get(*RATES[:4]) == joints[:4].tolist() and np.all(joints[:4] != 0.0)
    inst.close()
