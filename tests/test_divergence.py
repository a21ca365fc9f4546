"""The divergence guard (#33): a run that leaves the physics stops as "diverged", never "complete".

Each diverging case of the issue is a test: a 1e308 deg arm reference, a 10 m terrain step, a
10 m cliff (core runs here, FMU runs through ``ssmm run`` in the slow tests), a torque of 1e30 N m
given to the plant (the Simulator here; the plant FMU in fmpy and fmusim), a machine built by
hand on ground too soft to hold it, and a communication step of 2 s (refused before the run).
Every test checks behaviour or physics; none compares with numbers the code under test produced.
"""
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fmu_helpers import fmu_dir, fmus, fmusim, Instance  # noqa: F401 - session fixtures
from harness.cosim import core_run
from harness.cosim.master import Diverged
from harness.scenarios import checks
from harness.scenarios.loader import list_scenarios, load_scenario
from harness.scenarios.schema import ScenarioError
from ssmm_core.engine import guard, simulator
from ssmm_core.engine.model import ContactParams
from ssmm_core.parsers import machine as machines

MACHINES = ("cat262c", "husky_a200", "six_wheel_loader")
SCENARIOS = Path(__file__).resolve().parents[1] / "harness" / "scenarios"


def _case(tmp_path, name, base, *replace):
    """A shipped scenario file with lines replaced (old, new), written to tmp_path."""
    text = (SCENARIOS / f"{base}.toml").read_text(encoding="utf-8")
    for old, new in replace:
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


CASES = {  # name: (shipped scenario, replacements)
    "arm_reference_1e308": ("straight", ('reference = "-30 deg"', 'reference = "1e308 deg"')),
    "terrain_step_10m": ("step", ('offset = "5 cm"', 'offset = "10 m"')),
    "cliff_10m": ("step", ('offset = "5 cm"', 'offset = "-10 m"')),
}


@pytest.mark.parametrize("name", CASES)
def test_core_run_of_a_diverging_case_says_diverged(name, tmp_path):
    """Behaviour: the core run (no FMUs) of each diverging case stops with Diverged, its reason
    one of the guard's, and a last good state that is finite and within reach of the start
    (the machine cannot have gone 100 m in a 10 s run)."""
    base, *replace = CASES[name]
    scenario = load_scenario(_case(tmp_path, name, base, *replace))
    with pytest.raises(Diverged) as info:
        core_run.run_core(scenario)
    exc = info.value
    assert exc.status == "diverged" and "diverged at t = " in str(exc)
    assert any(word in exc.reason for word in ("deep in the ground", "energy", "speed", "spinning", "non-finite"))
    state = exc.last_good
    assert set(state) == {"t", "x", "y", "z", "speed", "spin"}
    assert all(math.isfinite(v) for v in state.values())
    assert abs(state["x"]) < 100 and abs(state["z"]) < 20 and state["t"] <= exc.t_diverged <= scenario.duration


@pytest.mark.parametrize("machine", MACHINES)
def test_guard_never_fires_on_a_shipped_scenario(machine):
    """Behaviour: every shipped scenario the machine accepts runs to its end on every shipped
    machine with the guard on (the core run: the plant's compiled step, as in the FMU)."""
    ran = 0
    for name in list_scenarios():
        try:
            scenario = load_scenario(name, machine=machine)
        except ScenarioError:
            continue  # refused before the run (a load the machine cannot hold): not a run
        data, _ = core_run.run_core(scenario, machine=machine)
        assert data["time"][-1] == pytest.approx(scenario.duration)
        ran += 1
    assert ran >= 6


def test_torque_of_1e30_is_refused_at_the_first_step(cat):
    """Physics: 1e30 N m on a wheel of the machine at rest spins it beyond anything the drive can
    give within the first 1 ms step; the step is refused with the reason, the state kept."""
    m = machines.load("cat262c")
    model = m.build(32, 0.0)
    sim = simulator.Simulator(model, h=1e-3)
    sim.set_guard(guard.bounds(model, guard.machine_drive_speed(model, m.params)))
    y0 = sim.y.copy()
    with pytest.raises(simulator.DivergenceError) as info:
        sim.advance(1e-3, [1e30, 0.0, 0.0, 0.0, 0.0])
    assert np.array_equal(sim.y, y0) and sim.t == 0.0
    assert "spinning" in info.value.reason or "speed" in info.value.reason or "energy" in info.value.reason
    assert info.value.t == 0.0


def test_hand_built_model_on_ground_too_soft_sinks_and_is_stopped(cat):
    """Physics: on ground of K = 1 N/m^1.5 (a rim point carrying a wheel's share of the weight,
    9 kN, would sink (F/K)^(2/3) = 430 m) a machine built by hand in Python sinks; the guard of
    its Model (no drive known) stops it when a contact point is a wheel radius deep."""
    model = cat.replace(contact=ContactParams(K=1.0, D=1.0, mu=0.5, Kt=1.0, Dt=1.0))
    sim = simulator.Simulator(model, h=1e-3)
    depth_bound = guard.PENETRATION_FRACTION * model.wheel_radius
    z_start = sim.y[6]
    with pytest.raises(simulator.DivergenceError) as info:
        for _ in range(5000):
            sim.advance(1e-3, np.zeros(model.n_joints))
    assert "deep in the ground" in info.value.reason
    assert z_start - sim.y[6] > 0.5 * depth_bound  # it did sink before it was stopped
    assert np.all(np.isfinite(sim.y))


def test_energy_from_nowhere_is_caught():
    """Physics: a state given a spin of the base far beyond its energy at the start, with no
    input, breaks the energy bound (the machine's energy may not grow without work put in)."""
    m = machines.load("cat262c")
    model = m.build(32, 0.0)
    sim = simulator.Simulator(model, h=1e-3)
    sim.advance(1e-3, np.zeros(model.n_joints))  # the guard's references: this state
    y = sim.y.copy()
    y[10] = 50.0  # 50 m/s forward, from nothing: ~4.5 MJ the torques never put in
    sim.y[:] = y  # in place, as a faulty integrator would (set_state would reset the guard)
    with pytest.raises(simulator.DivergenceError, match="energy"):
        sim.advance(1e-3, np.zeros(model.n_joints))


def test_drive_speed_is_the_larger_of_top_speed_and_tmax_over_friction():
    """Physics: the Cat 262C's free wheel under Tmax = 1976.4 N m against c = 250 N m s/rad turns
    at 7.9 rad/s, 3.56 m/s at R = 0.45 m, above its top speed of 3.33 m/s (machine file)."""
    m = machines.load("cat262c")
    model = m.build(32, 0.0)
    assert guard.machine_drive_speed(model, m.params) == pytest.approx(1976.4 / 250.0 * 0.45)
    assert guard.drive_speed(model, None, 5.0) == 5.0 and guard.drive_speed(model, None) is None


def test_sampled_step_limit_is_where_the_sampled_rate_loop_turns_unstable():
    """Physics: the rate feedback G sampled one step late on J dw/dt = T - c w (exact over a step)
    decays at 0.95 h_max and grows at 1.05 h_max (the recurrence iterated, not the formula)."""
    J, c, G = 3760.0, 500.0, 16740.0
    h_max = checks.sampled_step_limit(J, c, G)

    def growth(h):
        a = math.exp(-c * h / J)
        b = (1 - a) / c
        w_prev, w = 1.0, 1.0
        for _ in range(2000):
            w_prev, w = w, a * w - G * b * w_prev
        return abs(w) + abs(w_prev)

    assert growth(0.95 * h_max) < 1e-3 and growth(1.05 * h_max) > 1e3


def test_a_communication_step_of_2_s_is_refused_before_the_run(tmp_path):
    """Behaviour: ssmm run with step = "2 s" (the arm loop is unstable above 0.18 s on the Cat)
    exits 2 before anything runs, with one line naming the file, the arm loop and h_max."""
    path = _case(tmp_path, "step_2s", "straight", ('duration = "8 s"', 'duration = "8 s"\nstep = "2 s"'))
    run = subprocess.run([sys.executable, "-m", "harness.cli", "run", str(path), "--out", str(tmp_path / "out"),
                          "--no-plots"], capture_output=True, text=True, encoding="utf-8")
    assert run.returncode == 2, run.stderr
    line = run.stderr.strip()
    assert "\n" not in line and "step_2s.toml" in line and "unstable" in line and "h_max" in line
    assert not (tmp_path / "out" / "results.csv").exists()
    for step in ("1 ms", "20 ms", "0.15 s"):  # below 0.8 h_max = 0.18 s: accepted
        load_scenario(_case(tmp_path, "ok", "straight", ('duration = "8 s"', f'duration = "8 s"\nstep = "{step}"')))


# -- through the FMUs (slow: they are built for the session) -----------------------------------

@pytest.mark.parametrize("name", CASES)
def test_ssmm_run_of_a_diverging_case_exits_3_with_run_json_diverged(name, tmp_path, fmu_dir):  # noqa: F811
    """Behaviour: ssmm run of each diverging case exits 3; run.json says "diverged" with the
    reason, the time and the last good state; results.csv holds only finite rows at or before
    the last good state, within reach of the start."""
    base, *replace = CASES[name]
    path = _case(tmp_path, name, base, *replace)
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "harness.cli", "run", str(path), "--out", str(out), "--no-plots",
                          "--fmus", str(fmu_dir)], capture_output=True, text=True, encoding="utf-8")
    assert run.returncode == 3, run.stderr
    assert "diverged at t = " in run.stderr
    meta = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert meta["status"] == "diverged" and meta["reason"] and meta["t_diverged"] >= meta["t_failed"]
    last = meta["last_good_state"]
    assert last["t"] == pytest.approx(meta["t_failed"])
    with open(out / "results.csv", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    header, values = rows[0], np.array(rows[1:], dtype=float)
    assert np.all(np.isfinite(values))
    assert values[-1, 0] <= last["t"] + 1e-9
    x = values[:, header.index("plant.base.position.x")]
    assert np.abs(x).max() < 100


def test_plant_fmu_refuses_a_torque_of_1e30_with_the_reason_in_its_log(fmus):  # noqa: F811
    """Behaviour: the plant FMU in fmpy, given 1e30 N m on a wheel, returns fmi2Error for the
    first step with "diverged" and the reason in its log, and keeps its state."""
    inst = Instance(fmus["dynamics"], "plant_1e30")
    before = inst.get("base.position.x", "wheel[1].rate")
    inst.set("wheel[1].torque", 1e30)
    from fmpy.fmi1 import FMICallException
    with pytest.raises(FMICallException, match=r"status 3 \(error\)"):  # fmi2Error
        inst.step(1e-3)
    log = " ".join(inst.errors())
    assert "diverged at t = " in log and ("spinning" in log or "speed" in log or "energy" in log)
    assert inst.get("base.position.x", "wheel[1].rate") == before
    inst.close()


def test_fmusim_sees_the_plant_fmu_diverge(fmus, fmusim, tmp_path):  # noqa: F811
    """Behaviour: the reference C host fmusim, feeding 1e30 N m to a wheel from 0.1 s, exits
    non-zero, its log (--logging-on) has the plant's reason, and no output row has |x| > 100 m."""
    (tmp_path / "in.csv").write_text('"time","wheel[1].torque"\n0,0\n0.0999,0\n0.1,1e30\n0.3,1e30\n',
                                     encoding="utf-8")
    run = subprocess.run([fmusim, "--interface-type", "cs", "--stop-time", "0.3", "--output-interval", "0.01",
                          "--input-file", str(tmp_path / "in.csv"), "--output-file", str(tmp_path / "out.csv"),
                          "--logging-on", str(fmus["dynamics"]["path"])], capture_output=True, text=True)
    assert run.returncode != 0
    assert "diverged at t = " in run.stdout + run.stderr
    if (tmp_path / "out.csv").exists():
        with open(tmp_path / "out.csv", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
        if len(rows) > 1:
            x = np.array([r[rows[0].index("base.position.x")] for r in rows[1:]], dtype=float)
            assert np.all(np.isfinite(x)) and np.abs(x).max() < 100
