"""ssmm_core.components.native_step: the C-callable steps give, bit for bit, what the Python API gives
(they run the same kernels: these tests guard the plumbing, the buffers and slots, not the
physics, which test_simulator, test_drivetrain and test_arm_pid check), and refuse what they
must, changing nothing."""
import ctypes

import numpy as np
import pytest

from ssmm_core.components import arm_pid, drivetrain, native_step, plant
from ssmm_core.engine.model import cat262c
from ssmm_core.parsers import machine as machines

pytestmark = pytest.mark.slow  # compiles the cfuncs on a cold cache

STEP = ctypes.CFUNCTYPE(ctypes.c_int32, ctypes.c_void_p, ctypes.c_double, ctypes.c_double)
REFRESH = ctypes.CFUNCTYPE(ctypes.c_int32, ctypes.c_void_p)


def _plant(sim):
    """A plant laid out as the FMU lays it out: reals = [5 torques, 4 terrain inputs, joints
    (5 angles + 5 rates), other outputs]."""
    outputs = plant.PlantOutputs(sim)
    joints = plant.state_outputs(sim.model)
    lazy = [o for o in outputs.table if o.name not in joints]
    reals = np.zeros(9 + len(joints) + len(lazy))
    reals[5:9] = 0.0, 0.0, 1.0, 0.0
    joint_slots = np.arange(9, 9 + len(joints), dtype=np.int64)
    out_slots = np.arange(9 + len(joints), len(reals), dtype=np.int64)
    arrays = dict(stale=np.zeros(1, dtype=np.int32), plane=np.array([0.0, 0.0, 1.0, 0.0]), clock=np.zeros(1),
                  joint_slots=joint_slots, joint_y=np.array(list(joints.values()), dtype=np.int64),
                  out_slots=out_slots, out_index=np.array([o.slot for o in lazy], dtype=np.int64),
                  out_integer=np.array([o.kind == "Integer" for o in lazy], dtype=np.int64))
    ctx = native_step.plant_context(sim, outputs, arrays["out_slots"], arrays["out_index"], arrays["out_integer"],
                                    reals=reals, stale=arrays["stale"], tau_slot=0, joint_slots=joint_slots,
                                    joint_y=arrays["joint_y"], terrain_slot=5, plane=arrays["plane"],
                                    clock=arrays["clock"])
    return reals, ctx, arrays, outputs, lazy


@pytest.mark.parametrize("integrator", ["euler", "rk4", "implicit_euler"])
def test_simulator_step_and_outputs_equal_the_python_api(integrator):
    a = plant.build_simulator(plant.PlantParameters(integrator=integrator), machines.load("cat262c"))
    b = plant.build_simulator(plant.PlantParameters(integrator=integrator), machines.load("cat262c"))
    reals, ctx, arrays, outputs, lazy = _plant(a)
    step = STEP(native_step.simulator_step(integrator).address)
    refresh = REFRESH(native_step.plant_outputs_refresh().address)
    tau = [900.0, 900.0, 400.0, 400.0, 0.0]
    reals[:5] = tau
    for k in range(300):
        assert step(ctx.ctypes.data, k * 1e-3, 1e-3) == 0
        b.advance(1e-3, tau)
    assert a.y.tobytes() == b.y.tobytes() and arrays["stale"][0] == 1
    assert arrays["clock"][0] == pytest.approx(0.3, abs=1e-12)
    assert reals[arrays["joint_slots"]].tolist() == b.y[arrays["joint_y"]].tolist()
    assert refresh(ctx.ctypes.data) == 0
    expected = plant.PlantOutputs(b).values()
    assert reals[arrays["out_slots"]].tolist() == [
        float(int(expected[o.slot])) if o.kind == "Integer" else expected[o.slot] for o in lazy]


def test_simulator_step_refusals_change_nothing():
    sim = plant.build_simulator(plant.PlantParameters(), machines.load("cat262c"))
    reals, ctx, arrays, _, _ = _plant(sim)
    step = STEP(native_step.simulator_step(sim.integrator).address)
    y0 = sim.y.copy()
    reals[1] = np.inf
    assert step(ctx.ctypes.data, 0.0, 1e-3) == 3  # a non-finite torque
    reals[1] = 0.0
    assert step(ctx.ctypes.data, 0.0, 0.0) == 1 and step(ctx.ctypes.data, 0.0, np.nan) == 1
    reals[8] = -0.1  # the terrain inputs give another plane than the simulator's terrain
    assert step(ctx.ctypes.data, 0.0, 1e-3) == 2
    assert REFRESH(native_step.plant_outputs_refresh().address)(ctx.ctypes.data) == 2
    assert sim.y.tobytes() == y0.tobytes() and arrays["stale"][0] == 0 and arrays["clock"][0] == 0.0


def test_pid_step_and_output_equal_the_python_api():
    ctrl, state = arm_pid.pid_from_parameters({"initial_torque": 2000.0}, machines.load(None).pid_parameters(1))
    mine = state.copy()
    reals, stale = np.zeros(4), np.zeros(1, dtype=np.int32)
    ctx = native_step.pid_context(ctrl, mine, reals, stale, in_slot=0, out_slot=3)
    step, refresh = STEP(native_step.pid_step().address), REFRESH(native_step.pid_refresh().address)
    for k in range(200):
        inputs = (0.2, 0.2 - 1e-3 * k, 0.02)
        reals[:3] = inputs
        assert refresh(ctx.ctypes.data) == 0 and reals[3] == ctrl.torque(state, *inputs)
        assert step(ctx.ctypes.data, 0.0, 1e-3) == 0
        state = ctrl.step(state, *inputs, 1e-3)[1]
        assert mine.tobytes() == state.tobytes()
    reals[1] = np.nan
    assert step(ctx.ctypes.data, 0.0, 1e-3) == 2 and refresh(ctx.ctypes.data) == 1
    assert mine.tobytes() == state.tobytes()


@pytest.mark.parametrize("model", ["hydrostatic", "torque"])
def test_drivetrain_step_equals_the_python_api(model):
    drive = machines.load(None).drivetrain({"model": model})
    state = drive.initial_state()
    mine = state.copy()
    reals, stale = np.zeros(11), np.zeros(1, dtype=np.int32)
    ctx = native_step.drivetrain_context(drive, mine, reals, stale, in_slot=0, out_slot=7)
    step = STEP(drive.declaration.step_address)
    for k in range(300):
        inputs = [0.6, 0.8, -0.3 if k > 150 else 0.2, 0.05 * k, 0.05 * k, 0.04 * k, 0.04 * k]
        reals[:7] = inputs
        h = (1e-3, 1e-2, 2e-2, 2.5e-4, 1e-4)[k % 5]  # the communication steps of issue #25
        assert step(ctx.ctypes.data, 0.0, h) == 0
        state = drive.step(state, *inputs[:3], h, inputs[3:])
        assert mine.tobytes() == state.tobytes() and reals[7:].tolist() == drive.torques(state).tolist()
    reals[4] = np.inf
    assert step(ctx.ctypes.data, 0.0, 1e-3) == 5 and mine.tobytes() == state.tobytes()


def test_signals_step_equals_signals_at():
    """Breakpoints with a jump (a repeated time), a single point, a ramp: np.interp compiled
    and in numpy agree at and between the breakpoints."""
    from ssmm_core.components.signals import Signals

    sig = Signals({"a": [[0, 0], [2, 0], [2, 1], [2.4, -0.5]], "b": [[0, 0.3]], "c": [[1, 1], [3, 5]]})
    reals, stale = np.zeros(5), np.zeros(1, dtype=np.int32)
    slots = np.array([4, 0, 2], dtype=np.int64)
    packed = sig.packed()
    ctx = native_step.signals_context(packed, slots, reals, stale)
    step = STEP(native_step.signals_step().address)
    for t in np.r_[np.arange(0.0, 4.0, 0.0123), 1.999, 2.0, 2.4]:
        assert step(ctx.ctypes.data, t - 1e-3, 1e-3) == 0  # evaluates at (t - 1e-3) + 1e-3
        assert reals[slots].tolist() == list(sig.at((t - 1e-3) + 1e-3).values()), t
    assert step(ctx.ctypes.data, 0.0, -1.0) != 0
