"""Drivetrain and arm-PID FMUs: build, validate, simulate, multi-instance, FMU state, bad input."""
import json
import math
import os
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")

from fmpy import extract, read_model_description, simulate_fmu  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from fmu_helpers import Instance, fmus  # noqa: E402,F401 (fixture)
from harness.fmu import build  # noqa: E402
from model_helpers import cat262c, cat_torque_model  # noqa: E402
from ssmm_core.components import arm_pid, drivetrain  # noqa: E402

TMAX = 1976.4
UP, DOWN = TMAX / 0.2, TMAX / 0.1
WHEELS = [f"wheel[{k}].torque" for k in range(1, 5)]
KP, KD, KI = arm_pid.pid_gains(3.3, 1034.0, 0.0, 2.0, 9.81)  # the FMU default: the Cat 262C's dead time, g


# ---- model description ------------------------------------------------------------------
def test_validate_fmu_reports_no_problems(fmus):
    for key in ("drivetrain", "pid"):
        assert validate_fmu(str(fmus[key]["path"])) == []


def test_model_description_complete(fmus):
    for key in ("drivetrain", "pid"):
        md = fmus[key]["md"]
        units = {u.name for u in md.unitDefinitions}
        for v in md.modelVariables:
            assert v.description, v.name
            if v.type == "Real":
                assert v.unit in units, v.name
        assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
        assert md.author and md.version and md.license and md.copyright
        assert "harness.fmu.build" in md.generationTool
        assert md.defaultExperiment is not None and md.defaultExperiment.stepSize
        assert md.initialUnknowns
        with zipfile.ZipFile(fmus[key]["path"]) as zf:
            names = set(zf.namelist())
            assert "documentation/index.html" in names
            assert "resources/ssmm_core/components/drivetrain/hydrostatic.py" in names
            assert "resources/ssmm_core/components/arm_pid.py" in names
            assert not any(n.endswith(".pyc") for n in names)  # compiled code: numba's, shipped by the build
            assert all(n.startswith("resources/ssmm_compiled/") for n in names if n.endswith((".nbi", ".nbc")))
            assert "resources/ssmm_compiled/ssmm_compiled.json" in names
            req = zf.read("resources/requirements.txt").decode().split()
            assert {r.split(">")[0] for r in req} == {"numpy", "scipy", "numba"}
    nm = {u.name: u for u in fmus["pid"]["md"].unitDefinitions}
    torque = nm["N.m"].baseUnit
    assert (torque.kg, torque.m, torque.s) == (1, 2, -2)
    # true dependencies: the ramp has no direct feedthrough, the PID torque has
    dt_out = {u.variable.name: u.dependencies for u in fmus["drivetrain"]["md"].outputs}
    assert set(dt_out) == set(WHEELS) and all(d == [] for d in dt_out.values())
    (pid_out,) = fmus["pid"]["md"].outputs
    assert pid_out.variable.name == "torque"
    assert sorted(v.name for v in pid_out.dependencies) == ["angle", "rate", "reference"]


# ---- simulate_fmu, each FMU alone -------------------------------------------------------
def test_simulate_drivetrain_ramp_and_map(fmus):
    # accelerator 0.3 straight from t = 0; in-place turn from t = 1.0 (switch between samples)
    names = ["time", "joystick.accelerator", "joystick.linear", "joystick.turn"]
    rows = [(0.0, 0.3, 1.0, 0.0), (0.995, 0.3, 1.0, 0.0), (0.995, 0.3, 0.0, 1.0), (2.0, 0.3, 0.0, 1.0)]
    signals = np.array(rows, dtype=[(n, float) for n in names])
    res = simulate_fmu(str(fmus["drivetrain"]["path"]), start_time=0.0, stop_time=1.5,
                       output_interval=0.01, input=signals, output=WHEELS, start_values={"model": "torque"})

    def at(t, name):
        i = int(np.argmin(np.abs(res["time"] - t)))
        assert abs(res["time"][i] - t) < 1e-9
        return res[name][i]

    assert at(0.0, "wheel[1].torque") == 0.0
    assert at(0.03, "wheel[1].torque") == pytest.approx(0.03 * UP, rel=1e-9)   # 296.46
    for t in (0.06, 0.5, 0.99):
        for w in WHEELS:
            assert at(t, w) == pytest.approx(592.92, rel=1e-12)
    t_turn = 1976.4 * 0.3 * 85 / 30                                              # 1679.94
    # fmpy steps to the input event at t0 = 0.995 (variable communication step), so the
    # turn ramp starts there, between output samples
    t0 = 0.995
    # right pair: falls 592.92 -> 0 at 19764 N m/s (0.03 s), then rises to -1679.94 (0.17 s)
    assert at(1.01, "wheel[1].torque") == pytest.approx(592.92 - (1.01 - t0) * DOWN, rel=1e-9)
    assert at(1.13, "wheel[1].torque") == pytest.approx(-(1.13 - t0 - 0.03) * UP, rel=1e-9)
    assert at(1.19, "wheel[2].torque") > -t_turn
    assert at(1.2, "wheel[2].torque") == pytest.approx(-t_turn, rel=1e-12)
    # left pair: rises 592.92 -> 1679.94 at 9882 N m/s (0.11 s)
    assert at(1.05, "wheel[3].torque") == pytest.approx(592.92 + (1.05 - t0) * UP, rel=1e-9)
    assert at(1.10, "wheel[4].torque") < t_turn
    assert at(1.11, "wheel[4].torque") == pytest.approx(t_turn, rel=1e-12)
    assert at(1.5, "wheel[3].torque") == pytest.approx(t_turn, rel=1e-12)


def test_simulate_pid_alone(fmus):
    names = ["time", "reference", "angle", "rate"]
    signals = np.array([(0.0, 0.1, 0.0, 0.0), (2.0, 0.1, 0.0, 0.0)], dtype=[(n, float) for n in names])
    res = simulate_fmu(str(fmus["pid"]["path"]), start_time=0.0, stop_time=1.0,
                       output_interval=0.01, input=signals, output=["torque"])
    # e = 0.1 held: tau(t) = Kp e + Ki e t (the integral of the held error is exact)
    np.testing.assert_allclose(res["torque"], KP * 0.1 + KI * 0.1 * res["time"], rtol=1e-9)
    # loaded, with the derivative term: tau = Kp e - Kd rate + Ki e t
    kp, kd, ki = arm_pid.pid_gains(3.3, 1034.0, 400.0, 0.5, 9.81)
    signals = np.array([(0.0, 0.0, -0.05, 0.2), (2.0, 0.0, -0.05, 0.2)], dtype=[(n, float) for n in names])
    res = simulate_fmu(str(fmus["pid"]["path"]), start_time=0.0, stop_time=0.5, output_interval=0.05,
                       input=signals, output=["torque"],
                       start_values={"load_mass": 400.0, "dead_time": 0.5})
    np.testing.assert_allclose(res["torque"], kp * 0.05 - kd * 0.2 + ki * 0.05 * res["time"], rtol=1e-9)


# ---- several instances in one process ----------------------------------------------------
def test_both_fmus_and_two_instances_side_by_side(fmus):
    torque = {"model": "torque"}
    a = Instance(fmus["drivetrain"], "drive_a", strings=torque)
    b = Instance(fmus["drivetrain"], "drive_b", params={"rise_time": 0.4}, strings=torque)
    p = Instance(fmus["pid"], "pid")
    try:
        a.set("joystick.accelerator", 0.3); a.set("joystick.linear", 1.0)
        b.set("joystick.accelerator", 0.4); b.set("joystick.turn", -1.0)
        p.set("reference", 0.2)
        core_a = cat_torque_model()
        core_b = cat_torque_model(rise_time=0.4)
        sa, sb = core_a.initial_state(), core_b.initial_state()
        for _ in range(30):
            a.step(0.005); b.step(0.005); p.step(0.005)
            sa = core_a.step(sa, 0.3, 1.0, 0.0, 0.005)
            sb = core_b.step(sb, 0.4, 0.0, -1.0, 0.005)
            np.testing.assert_allclose(a.get(*WHEELS), sa, rtol=1e-12)
            np.testing.assert_allclose(b.get(*WHEELS), sb, rtol=1e-12)
        assert p.get("torque")[0] == pytest.approx(KP * 0.2 + KI * 0.2 * 0.15, rel=1e-9)
        assert sb[0] > 0 > sb[2]   # b turns: right pair forward, left pair backward
    finally:
        for inst in (a, b, p):
            inst.close()


def test_hydrostatic_drivetrain_fmu_matches_core(fmus):
    """The default (hydrostatic) model: the FMU's torques after each step equal those of
    ssmm_core.components.drivetrain.HydrostaticDrive fed the same joystick and wheel rates (self-consistency:
    one code path with and without FMI); the outputs are the state after the step (no direct
    feedthrough: setting the rates changes nothing until the next step)."""
    inst = Instance(fmus["drivetrain"], "drive_hydro")
    core = cat262c().drivetrain({})
    assert isinstance(core, drivetrain.HydrostaticDrive)
    state = core.initial_state()
    rates = [0.0] * 4
    try:
        inst.set("joystick.accelerator", 0.3); inst.set("joystick.linear", 1.0)
        for k in range(200):
            rates = [0.9 * r + 0.01 * k for r in rates]  # some plant
            for j, r in enumerate(rates, 1):
                inst.set(f"wheel[{j}].rate", r)
            before = inst.get(*WHEELS)
            assert before == pytest.approx(core.torques(state).tolist(), rel=1e-12, abs=1e-9)
            inst.step(0.001)
            state = core.step(state, 0.3, 1.0, 0.0, 0.001, rates)
        np.testing.assert_allclose(inst.get(*WHEELS), core.torques(state), rtol=1e-12)
        assert inst.errors() == []
    finally:
        inst.close()
    bad = Instance(fmus["drivetrain"], "drive_badmodel", strings={"model": "electric"})
    try:
        assert any("drivetrain model must be one of" in m for m in bad.errors())
    finally:
        bad.close()


# ---- FMU state -----------------------------------------------------------------------------
def _drive_profile(inst, n0):
    out = []
    for k in range(25):
        inst.set("joystick.linear", math.sin(0.3 * (n0 + k)))
        inst.set("joystick.turn", 0.5 * math.cos(0.2 * (n0 + k)))
        inst.step(0.013)
        out.append(inst.get(*WHEELS))
    return out


def _pid_profile(inst, n0):
    out = []
    for k in range(25):
        inst.set("angle", 0.1 * math.sin(0.3 * (n0 + k)))
        inst.set("rate", 0.05 * math.cos(0.3 * (n0 + k)))
        inst.step(0.02)
        out.append(inst.get("torque"))
    return out


@pytest.mark.parametrize("key, profile, setup", [
    ("drivetrain", _drive_profile, {"joystick.accelerator": 0.4}),
    ("pid", _pid_profile, {"reference": -0.25}),
])
def test_get_set_and_serialize_state(fmus, key, profile, setup):
    inst = Instance(fmus[key], f"{key}_state")
    other = Instance(fmus[key], f"{key}_other")
    try:
        for k, v in setup.items():
            inst.set(k, v)
        profile(inst, 0)
        t_saved = inst.t
        state = inst.f.getFMUstate()
        blob = inst.f.serializeFMUstate(state)
        json.loads(blob.decode("utf-8"))  # serialised state is plain JSON
        first = profile(inst, 100)

        inst.f.setFMUstate(state)          # restore and repeat
        inst.t = t_saved
        assert profile(inst, 100) == first

        restored = inst.f.deSerializeFMUstate(blob)   # deserialise into the same instance
        inst.f.setFMUstate(restored)
        inst.t = t_saved
        assert profile(inst, 100) == first
        inst.f.freeFMUstate(restored)

        restored = other.f.deSerializeFMUstate(blob)  # ... and into another instance
        other.f.setFMUstate(restored)
        other.t = t_saved
        assert profile(other, 100) == first
        other.f.freeFMUstate(restored)
        inst.f.freeFMUstate(state)
        assert inst.errors() == [] and other.errors() == []
    finally:
        inst.close()
        other.close()


# ---- bad input -------------------------------------------------------------------------------
def _expect_rejected(inst, h, word):
    before = inst.errors()
    with pytest.raises(FMICallException) as exc:
        inst.f.doStep(currentCommunicationPoint=inst.t, communicationStepSize=h)
    assert exc.value.status in (2, 3)  # fmi2Discard / fmi2Error, never fmi2Fatal
    new = inst.errors()[len(before):]
    assert new and word in new[-1], new


class RefusingInstance(Instance):
    """An Instance whose parameter sets are all expected to be refused (fmi2Error: outside the
    port's range, docs/fmu-guide.md "Ranges"); the FMU then keeps its default."""

    def set(self, name, value):
        with pytest.raises(FMICallException) as exc:
            super().set(name, value)
        assert exc.value.status == 3, exc.value.status


def _expect_refused_set(inst, name, value):
    """A set outside the input's range: fmi2Error, one line naming it, the value kept."""
    before, kept = inst.errors(), inst.get(name)
    with pytest.raises(FMICallException) as exc:
        inst.set(name, value)
    assert exc.value.status == 3
    new = inst.errors()[len(before):]
    assert len(new) == 1 and f"'{name}' must be" in new[0], new
    assert inst.get(name) == kept


def test_bad_inputs_drivetrain(fmus):
    inst = Instance(fmus["drivetrain"], "drive_bad", strings={"model": "torque"})
    try:
        inst.set("joystick.accelerator", 0.3); inst.set("joystick.linear", 1.0)
        inst.step(0.01)
        good = inst.get(*WHEELS)
        _expect_refused_set(inst, "joystick.turn", math.nan)  # outside [-1, 1]: refused at the set
        assert inst.get(*WHEELS) == good
        _expect_refused_set(inst, "joystick.turn", math.inf)
        inst.set("joystick.turn", 0.0)
        _expect_rejected(inst, 0.0, "step size")
        _expect_rejected(inst, -0.01, "step size")
        assert inst.get(*WHEELS) == good
        inst.step(0.01)                                   # recovers with valid input
        assert inst.get("wheel[1].torque")[0] == pytest.approx(0.02 * UP)
    finally:
        inst.close()
    bad = RefusingInstance(fmus["drivetrain"], "drive_badparam", params={"fall_time": -0.1})
    try:
        assert any("'fall_time' must be > 0" in m for m in bad.errors())   # refused at the set
        bad.step(0.01)                                                      # with the file's fall_time
        assert bad.get(*WHEELS) == [0.0] * 4
    finally:
        bad.close()


def test_bad_inputs_pid(fmus):
    inst = Instance(fmus["pid"], "pid_bad")
    try:
        inst.set("reference", 0.1)
        inst.step(0.1)
        good = inst.get("torque")
        inst.set("angle", math.nan)
        _expect_rejected(inst, 0.1, "angle")
        assert inst.get("torque") == good                # output of the last valid step kept
        inst.set("angle", 0.0)
        assert inst.get("torque") == good
        _expect_rejected(inst, 0.0, "step size")
        _expect_rejected(inst, -1.0, "step size")
        inst.step(0.1)
        assert inst.get("torque")[0] == pytest.approx(KP * 0.1 + KI * 0.1 * 0.2, rel=1e-9)
    finally:
        inst.close()
    bad = RefusingInstance(fmus["pid"], "pid_badparam", params={"dead_time": -0.5})
    try:
        assert any("'dead_time' must be > 0" in m for m in bad.errors())   # refused at the set
        Instance.set(bad, "reference", 0.1)
        bad.step(0.01)                                                      # with the file's dead time
        assert math.isfinite(bad.get("torque")[0])
    finally:
        bad.close()
    # the process is alive and FMUs still work after all of the above
    ok = Instance(fmus["pid"], "pid_after")
    try:
        ok.set("reference", 0.1)
        ok.step(0.5)
        assert ok.get("torque")[0] == pytest.approx(KP * 0.1 + KI * 0.1 * 0.5, rel=1e-9)
    finally:
        ok.close()


def test_pid_inputs_set_together_and_wrong_references(fmus):
    """One fmi2SetReal of several inputs gives the torque of all of them (the direct feedthrough
    is recomputed after the last value); setting an output or reading an unknown reference logs
    an error naming it (pythonfmu 0.7 can only fail such a call as fmi2Fatal, which would kill
    the instance), reads NaN, and the instance keeps working."""
    inst = Instance(fmus["pid"], "pid_batch")
    try:
        vr = inst.vr
        inst.f.setReal([vr["reference"], vr["angle"], vr["rate"]], [0.3, 0.1, -0.05])
        expected = KP * 0.2 + KD * 0.05  # e = 0.2 rad, de/dt = 0.05 rad/s, integral 0
        assert inst.get("torque")[0] == pytest.approx(expected, rel=1e-12)
        inst.f.setReal([vr["torque"]], [1.0])
        assert any("set_real" in m for m in inst.errors())
        assert math.isnan(inst.f.getReal([10_000])[0])
        assert any("get_real" in m and "10000" in m for m in inst.errors())
        assert inst.get("torque")[0] == pytest.approx(expected, rel=1e-12)
        inst.step(0.1)
        assert inst.get("torque")[0] == pytest.approx(expected + KI * 0.2 * 0.1, rel=1e-12)
    finally:
        inst.close()


# ---- the FMU carries its own ssmm_core -------------------------------------------------------
def test_fmu_uses_bundled_ssmm_core_in_fresh_process(fmus, tmp_path):
    script = textwrap.dedent(f"""
        import sys, numpy as np
        from fmpy import simulate_fmu
        assert "ssmm_core" not in sys.modules
        res = simulate_fmu({str(fmus["drivetrain"]["path"])!r}, stop_time=0.1, output_interval=0.01,
                           start_values={{"joystick.accelerator": 0.3, "joystick.linear": 1.0, "model": "torque"}})
        assert "ssmm_core" not in sys.modules  # the FMU's core has a private name (_fmu_bundle)
        print([m for n, m in sys.modules.items() if n.startswith("ssmm_core_")][0].__file__)
        print(res["wheel[1].torque"][-1], flush=True)
    """)
    # the bundled core is imported from its per-user cache copy (_fmu_bundle)
    cache = tmp_path / "cache"
    run = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True,
                         text=True, timeout=60, env=dict(os.environ, SSMM_CACHE_DIR=str(cache)))
    assert run.returncode == 0, run.stderr
    core_file, torque = run.stdout.split()[-2:]
    assert core_file.startswith(str(cache)) and not core_file.startswith(str(build.REPO))
    assert float(torque) == pytest.approx(592.92)


# ---- build errors ----------------------------------------------------------------------------
def test_build_errors_are_clear(tmp_path):
    """Bad-input checks: a missing or broken script, a class that is not an SsmmSlave and every
    kind of incomplete declaration each give a BuildError naming the script and the variable."""
    with pytest.raises(build.BuildError, match="ssmm_nonexistent"):
        build.find_scripts(["nonexistent"])
    broken = tmp_path / "ssmm_broken.py"
    broken.write_text("import this_module_does_not_exist\n", encoding="utf-8")
    with pytest.raises(build.BuildError, match="ssmm_broken.py.*this_module_does_not_exist"):
        build.build_fmu(broken, tmp_path)
    empty = tmp_path / "ssmm_empty.py"
    empty.write_text("x = 1\n", encoding="utf-8")
    with pytest.raises(build.BuildError, match="Fmi2Slave"):
        build.build_fmu(empty, tmp_path)
    plain = tmp_path / "ssmm_plain.py"
    plain.write_text(textwrap.dedent('''
        from pythonfmu import Fmi2Slave

        class SsmmPlain(Fmi2Slave):
            def do_step(self, t, h):
                return True
    '''), encoding="utf-8")
    with pytest.raises(build.BuildError, match="SsmmPlain does not derive from SsmmSlave"):
        build.build_fmu(plain, tmp_path)
    # what the variables declare at registration (SsmmSlave.add) is checked by SsmmSlave.to_xml
    _copy_slave_helpers(tmp_path)
    undeclared = tmp_path / "ssmm_undeclared.py"
    undeclared.write_text(textwrap.dedent('''
        import os
        import sys

        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from _fmu_bundle import Bundle
        SsmmSlave = Bundle(__file__).slave_base().SsmmSlave
        from pythonfmu import Fmi2Causality

        class SsmmUndeclared(SsmmSlave):
            def __init__(self, **kwargs):
                super().__init__(**kwargs)
                self.add("u", Fmi2Causality.input, "an input in an unknown unit", unit="furlong")
                self.add("y", Fmi2Causality.output, "no unit", depends_on=["z"])
                self.add("w", Fmi2Causality.output, "no dependencies", unit="s")
                self.add("k", Fmi2Causality.parameter, "a parameter", unit="s", depends_on=["u"])

            def step(self, t, h):
                return None
    '''), encoding="utf-8")
    with pytest.raises(build.BuildError) as err:
        build.build_fmu(undeclared, tmp_path)
    message = str(err.value)
    for problem in ("ssmm_undeclared.py", "unit 'furlong' of 'u'", "Real variable 'y' has no unit",
                    "output 'y' depends on 'z', which is not an input",
                    "output 'w' declares no dependencies", "'k' declares depends_on but is not an output"):
        assert problem in message
    assert not (tmp_path / "SsmmUndeclared.fmu").exists()


def _copy_slave_helpers(folder):
    """The helper modules of fmu_src (SsmmSlave and the start-up) copied into ``folder``."""
    for helper in build.helper_modules(build.FMU_SRC / "ssmm_signals.py"):
        (folder / helper.name).write_bytes(helper.read_bytes())


def test_helper_modules_next_to_script_are_bundled(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    _copy_slave_helpers(src)
    (src / "_ssmm_test_base.py").write_text(textwrap.dedent('''
        def advance(y, h):
            return y + h
    '''), encoding="utf-8")
    (src / "ssmm_helper_user.py").write_text(textwrap.dedent('''
        import os
        import sys

        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from _fmu_bundle import Bundle
        SsmmSlave = Bundle(__file__).slave_base().SsmmSlave
        from pythonfmu import Fmi2Causality
        from _ssmm_test_base import advance

        class SsmmHelperUser(SsmmSlave):
            def __init__(self, **kwargs):
                super().__init__(**kwargs)
                self.add("y", Fmi2Causality.output, "elapsed time", unit="s", depends_on=[])

            def step(self, t, h):
                self.values["y"] = advance(self.values["y"], h)
    '''), encoding="utf-8")
    fmu = build.build_fmu(src / "ssmm_helper_user.py", tmp_path / "out")
    with zipfile.ZipFile(fmu) as zf:
        assert "resources/_ssmm_test_base.py" in zf.namelist()
    assert "_ssmm_test_base" not in sys.modules      # the build left no stray module behind
    res = simulate_fmu(str(fmu), stop_time=0.5, output_interval=0.1)
    assert res["y"][-1] == pytest.approx(0.5)
    assert "/resources/" in sys.modules["_ssmm_test_base"].__file__
