"""A drivetrain model is one declaration (issue #26): a toy model declared in this file and
registered through ``drivetrain.register``, with nothing else changed, is built from FMU
parameters and from a machine file, listed among the drivetrain FMU's parameters and the
machine's ports, range-checked by the scenarios, and stepped by its compiled FMU step as by
its Python ``advance``."""
import ctypes

import numpy as np
import pytest
from numba import njit

from harness import scenarios
from harness.scenarios import ScenarioError, load_scenario
from ssmm_core.components import drivetrain, native_step
from ssmm_core.parsers import machine

STEP = ctypes.CFUNCTYPE(ctypes.c_int32, ctypes.c_void_p, ctypes.c_double, ctypes.c_double)

# the toy's parameter array: t_max, gain, n_wheels, then each wheel's side (0 right, 1 left),
# then each wheel's share
_T_MAX, _GAIN, _N = 0, 1, 2


@njit(**drivetrain.JIT)
def _direct_advance(p, x, inputs, dt, torques):
    """Each wheel's torque is its share * gain * t_max * accelerator * its side's speed fraction
    (no ramp, no loop); the state is the torques."""
    n = int(p[_N])
    status = drivetrain._refusal(x, n, inputs, dt, torques, n)
    if status == 0:
        right, left = drivetrain._side_fractions(inputs[1], inputs[2], 1.0)
        scale = p[_GAIN] * p[_T_MAX] * drivetrain._clip(inputs[0], 0.0, 1.0)
        for k in range(n):
            x[k] = p[_N + 1 + n + k] * scale * (right if p[_N + 1 + k] == 0.0 else left)
            torques[k] = x[k]
    return status


def _direct_entry(ctx_ptr, t, h):
    return drivetrain.fmu_step(ctx_ptr, h, _direct_advance)


class DirectDrive(drivetrain.KernelDrive):
    model = "direct"

    def __init__(self, t_max, direct_gain, wheel_share, sides):
        self.sides = tuple(sides)
        self.n_wheels = len(self.sides)
        self._params = np.array([t_max, direct_gain, self.n_wheels,
                                 *(0.0 if side == "right" else 1.0 for side in self.sides), *wheel_share])

    def initial_state(self):
        return np.zeros(self.n_wheels)

    def torques(self, state):
        return np.asarray(state, dtype=float)


DIRECT = drivetrain.DriveModel(
    "direct", "each side's torque t_max * accelerator * its speed fraction, unramped",
    parameters={"t_max": drivetrain.COMMON["t_max"],
                "direct_gain": drivetrain.Parameter("1", "Direct: share of t_max at full deflection",
                                                    lo=0.0, hi=1.0, key="direct_gain", fallback=1.0)},
    per_wheel={"wheel_share": drivetrain.Parameter("1", "Direct: share of the torque the {wheel} wheel gets",
                                                   lo=0.0, hi=1.0, fallback=1.0)},
    build=lambda v, sides, axles: DirectDrive(**v, sides=sides), advance=_direct_advance, entry=_direct_entry)


@pytest.fixture
def direct():
    drivetrain.register(DIRECT)
    yield DIRECT
    del drivetrain.MODELS["direct"]


def _machine_file(tmp_path, extra):
    """The Cat 262C's machine file with the direct model selected and ``extra`` in [drivetrain]."""
    text = machine.resolve(None).read_text(encoding="utf-8")
    path = tmp_path / "direct.toml"
    path.write_text(text.replace('model = "hydrostatic"', f'model = "direct"\n{extra}', 1), encoding="utf-8")
    return path


def test_built_from_fmu_parameters_and_from_a_machine_file(direct, tmp_path):
    cat = machine.load(None)
    drive = cat.drivetrain({"model": "direct", "direct_gain": 0.5})
    assert isinstance(drive, DirectDrive) and drive.declaration is direct
    assert drive._params[:2].tolist() == [cat.params["drivetrain"]["t_max"], 0.5]
    m = machine.load(_machine_file(tmp_path, "direct_gain = 0.25"))
    assert m.drivetrain_model == "direct" and m.drivetrain({})._params[_GAIN] == 0.25
    assert m.drivetrain({"model": "torque"}).declaration is drivetrain.MODELS["torque"]
    with pytest.raises(machine.MachineError, match="direct_gain"):
        machine.load(_machine_file(tmp_path, 'direct_gain = "high"'))


def test_listed_among_the_fmu_parameters_and_ports(direct):
    m = machine.load(None)
    assert m.drivetrain_parameters()["direct_gain"] == ("1", 1.0, "Direct: share of t_max at full deflection")
    ports = {p.name: p for p in m.drivetrain_ports()}
    assert ports["direct_gain"].start == 1.0 and ports["direct_gain"].unit == "1"
    assert "direct: each side's torque" in ports["model"].description


def test_unregistered_the_tables_are_the_two_models():
    names = list(drivetrain.fmu_parameters(machine.load(None)))
    assert "direct_gain" not in names and names[:4] == ["t_max", "rise_time", "fall_time", "top_speed"]
    assert list(drivetrain.MODELS) == ["hydrostatic", "torque"]


def test_scenario_checks_its_parameters_by_range(direct, tmp_path):
    assert scenarios.parameter("drivetrain", "direct_gain").hi == 1.0
    good = 'duration = "2 s"\n[joystick]\ninstants = [0, 1]\nvalues = [0, 1]\nlinear = 1.0\n'
    path = tmp_path / "s.toml"
    path.write_text(good + '[drivetrain]\nmodel = "direct"\ndirect_gain = 0.5\n', encoding="utf-8")
    assert load_scenario(path).drivetrain == {"model": "direct", "direct_gain": 0.5}
    path.write_text(good + "[drivetrain]\ndirect_gain = 1.5\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"s.toml:7: drivetrain.direct_gain must be in \[0, 1\], got 1.5"):
        load_scenario(path)
    # its per-wheel parameter: by range, and for the wheels of the machine the scenario runs on
    path.write_text(good + '[drivetrain]\n"wheel_share[6]" = 0.5\n', encoding="utf-8")
    assert load_scenario(path, "six_wheel_loader").drivetrain == {"wheel_share[6]": 0.5}
    with pytest.raises(ScenarioError, match=r"s.toml:7: drivetrain.wheel_share\[6\]: the machine Cat 262C has 4 wheels"):
        load_scenario(path)
    path.write_text(good + '[drivetrain]\n"wheel_share[2]" = 2.0\n', encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"s.toml:7: drivetrain.wheel_share\[2\] must be in \[0, 1\], got 2"):
        load_scenario(path)


def test_scenario_ranges_are_the_declared_ones():
    table = scenarios.PARAMETERS["drivetrain"]
    assert table["internal_step"].lo == scenarios.MIN_STEP
    assert table["model"].choices == ("hydrostatic", "torque")
    assert [name for name in table if name.startswith("initial_torque")] == [
        f"initial_torque[{k}]" for k in machine.load(None).wheels]


def test_compiled_step_equals_its_advance(direct):
    drive = machine.load(None).drivetrain({"model": "direct", "direct_gain": 0.8, "wheel_share[3]": 0.5})
    assert drive._params[-4:].tolist() == [1.0, 1.0, 0.5, 1.0]
    state, mine = drive.initial_state(), drive.initial_state()
    torques = np.zeros(4)
    reals, stale = np.zeros(11), np.zeros(1, dtype=np.int32)
    ctx = native_step.drivetrain_context(drive, mine, reals, stale, in_slot=0, out_slot=7)
    step = STEP(direct.step_address)
    rng = np.random.default_rng(26)
    for _ in range(50):
        reals[:7] = inputs = rng.uniform(-1.2, 1.2, 7)
        assert step(ctx.ctypes.data, 0.0, 1e-3) == 0 and drive.advance(state, inputs, 1e-3, torques) == 0
        assert reals[7:].tolist() == torques.tolist() and mine.tolist() == state.tolist()
    assert np.any(torques != 0.0)
    reals[2] = np.nan
    assert step(ctx.ctypes.data, 0.0, 1e-3) == 3 and step(ctx.ctypes.data, 0.0, 0.0) == -1


def test_register_refuses_a_taken_name_and_a_parameter_declared_otherwise(direct):
    with pytest.raises(ValueError, match="already registered"):
        drivetrain.register(direct)
    other = drivetrain.Parameter("N.m", "another t_max", key="t_max")
    with pytest.raises(ValueError, match="'t_max' of model 'other' differs"):
        drivetrain.register(drivetrain.DriveModel("other", "", {"t_max": other}, DirectDrive, _direct_advance,
                                                  _direct_entry))
    assert "other" not in drivetrain.MODELS
