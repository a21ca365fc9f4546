"""FMI calls that no FMU may crash or hang on (issue #33, item 3): behaviour tests.

Each case runs in a fresh fmpy process (``CHILD``) that makes the low-level fmi2 calls itself
and keeps the FMU's library loaded throughout, as a C host that loaded it once does (fmpy's
``freeInstance()`` would also unload it, after which any call is the host's own fault). Checked
for each of the four FMUs where the case applies:

* the process exits normally (no signal: a negative return code would be one) within
  ``PROCESS_TIMEOUT``, and no call it times takes longer than ``CALL_BOUND``;
* a call on a freed or unknown instance returns fmi2Error, a second fmi2FreeInstance is ignored
  with a line on stderr;
* fmi2DoStep refuses (fmi2Error, one log line) a step longer than the FMU's bound (the plant and
  the drivetrain, which sub-step: ``SsmmSlave.MAX_INTERNAL_STEPS``), a communication point that
  is not the FMU's current time, and a call before initialisation or after fmi2Terminate;
* a fixed parameter set after initialisation returns fmi2Error and leaves the value;
* a parameter outside its port's range is refused at its set (fmi2Error), before anything is
  allocated;
* the log's note on the compiled code shipped with the FMU tells what is used.
"""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from fmu_helpers import fmus  # noqa: F401 - session fixture

OK, DISCARD, ERROR = 0, 2, 3  # fmi2Status
#: s: the longest any single call may take here. The slowest is the plant's
#: fmi2ExitInitializationMode (it solves the start equilibrium): about 1 s alone, 10 s on a loaded
#: 2-core machine; a step of h = 1e6 s took hours before it was refused
CALL_BOUND = 30.0
#: s: a whole child process (start, instantiation, initialisation, the calls)
PROCESS_TIMEOUT = 240
KEYS = ("dynamics", "drivetrain", "pid", "signals")
#: a fixed parameter of each FMU and a value to set after initialisation (setter, value)
FIXED = {"dynamics": ("contact.mu", "Real", 0.9), "drivetrain": ("t_max", "Real", 1000.0),
         "pid": ("Kp", "Real", 1.0), "signals": ("signals", "String", '{"joystick.linear": [[0, 1]]}')}
#: a parameter value outside its port's range (the signals FMU has no numeric parameter)
OUT_OF_RANGE = {"dynamics": ("contact_points_per_wheel", "Integer", 2**31 - 1),
                "drivetrain": ("internal_step", "Real", 1e-9), "pid": ("dead_time", "Real", 0.0)}
SUB_STEPPING = {"dynamics", "drivetrain"}  # the FMUs whose step cost grows with h

CHILD = r'''
import ctypes, json, resource, sys, time
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2True
from harness.cosim.master import capturing_callbacks

unzip, case, arg = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
md = read_model_description(unzip)
vr = {v.name: v.valueReference for v in md.modelVariables}
messages, out, slowest = [], {}, [0.0, ""]
cb = capturing_callbacks(messages)
f = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="calls")
raw = f._functions  # the library's fmi2 functions (fmpy's own wrappers raise on fmi2Error)
C = ctypes.c_void_p


def call(name, *args):
    started = time.perf_counter()
    status = raw[name](*args)
    took = time.perf_counter() - started
    if took > slowest[0]:
        slowest[:] = [took, name]
    return status


def step(t, h, component=None):
    return call("fmi2DoStep", f.component if component is None else component, t, h, fmi2True)


def set_one(name, kind, value, component=None):
    array = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "String": ctypes.c_char_p}[kind]
    v = value.encode("utf-8") if kind == "String" else value
    return call(f"fmi2Set{kind}", f.component if component is None else component,
                (ctypes.c_uint * 1)(vr[name]), 1, (array * 1)(v))


def get_one(name, kind):
    array = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "String": ctypes.c_char_p}[kind]
    v = (array * 1)()
    call(f"fmi2Get{kind}", f.component, (ctypes.c_uint * 1)(vr[name]), 1, v)
    return v[0].decode("utf-8") if kind == "String" else v[0]


def initialise(*sets):
    f.instantiate(callbacks=cb, loggingOn=True)
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    out["sets"] = [set_one(*s) for s in sets]
    out["exit"] = call("fmi2ExitInitializationMode", f.component)


if case == "freed":
    initialise()
    out["step"] = step(0.0, 0.01)
    f.terminate()
    call("fmi2FreeInstance", f.component)
    call("fmi2FreeInstance", f.component)  # the second: ignored
    out["after_free"] = {"fmi2DoStep": step(0.01, 0.01), "fmi2SetReal": set_one(arg["real"], "Real", 0.0),
                         "fmi2Terminate": call("fmi2Terminate", f.component),
                         "fmi2Reset": call("fmi2Reset", f.component)}
    unknown = C(0x1000)  # never an instance
    out["unknown"] = {"fmi2DoStep": step(0.0, 0.01, unknown), "fmi2SetReal": set_one(arg["real"], "Real", 0.0, unknown)}
    call("fmi2FreeInstance", unknown)
elif case == "huge_step":
    initialise()
    out["huge"] = step(0.0, 1e6)
    out["then"] = step(0.0, 0.01)  # the instance is where it was
elif case == "order":
    f.instantiate(callbacks=cb, loggingOn=True)
    out["instantiated"] = step(0.0, 0.01)
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    out["initialization_mode"] = step(0.0, 0.01)
    f.exitInitializationMode()
    out["initialized"] = step(0.0, 0.01)
    f.terminate()
    out["terminated"] = step(0.01, 0.01)
    out["terminate_again"] = call("fmi2Terminate", f.component)
elif case == "time":
    initialise()
    out["first"] = step(0.0, 0.01)
    out["forward_5s"] = step(5.01, 0.01)
    out["back_50ms"] = step(-0.03, 0.01)
    out["current"] = step(0.01, 0.01)  # 0.02 s now
    state = C()
    call("fmi2GetFMUstate", f.component, ctypes.byref(state))
    out["on"] = step(0.02, 0.01)
    call("fmi2SetFMUstate", f.component, state)
    out["rolled_back"] = step(0.02, 0.01)  # the saved state's time
elif case == "fixed":
    initialise()
    name, kind, value = arg["fixed"]
    before = get_one(name, kind)
    out["set"] = set_one(name, kind, value)
    out["unchanged"] = get_one(name, kind) == before
    out["step"] = step(0.0, 0.01)
elif case == "range":
    initialise(arg["bad"])
    out["step"] = step(0.0, 0.01)
    out["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
elif case == "note":
    f.instantiate(callbacks=cb, loggingOn=True)
    f.setupExperiment(startTime=0.0)  # pythonfmu passes the log of fmi2Instantiate on with the next call
out["slowest_call"] = slowest
out["messages"] = [[s, m] for s, m in messages]
print(json.dumps(out))
sys.stdout.flush()
'''


def _run(fmu, case, env=None, **arg):
    """The child's result for ``case`` (``arg``: its JSON argument) and its stderr; asserts it
    exited normally (returncode 0: neither a signal nor an exception) in time."""
    run = subprocess.run([sys.executable, "-c", CHILD, str(fmu["dir"]), case, json.dumps(arg)],
                         capture_output=True, text=True, encoding="utf-8", timeout=PROCESS_TIMEOUT, env=env)
    assert run.returncode == 0, f"exit {run.returncode} (negative: a signal)\n{run.stderr[-3000:]}"
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["slowest_call"][0] < CALL_BOUND, out["slowest_call"]
    return out, run.stderr


def _errors(out):
    return [m for s, m in out["messages"] if s >= ERROR]


def _one_line_each(messages):
    for m in messages:
        assert "\n" not in m.strip() and "Traceback" not in m and "NoneType" not in m, m


def _a_real_input(fmu):
    return next(v.name for v in fmu["md"].modelVariables if v.causality == "input" and v.type == "Real") \
        if any(v.causality == "input" for v in fmu["md"].modelVariables) else \
        next(v.name for v in fmu["md"].modelVariables if v.type == "Real")


@pytest.mark.parametrize("key", KEYS)
def test_calls_on_a_freed_or_unknown_instance(fmus, key):  # noqa: F811
    """Behaviour: with the library loaded, fmi2FreeInstance twice and calls on the freed (or a
    never instantiated) instance neither crash nor act: each returns fmi2Error, the second free
    is ignored; both are said on stderr (the host's logger belonged to the freed instance)."""
    out, stderr = _run(fmus[key], "freed", real=_a_real_input(fmus[key]))
    assert out["step"] == OK
    assert set(out["after_free"].values()) == {ERROR}, out["after_free"]
    assert set(out["unknown"].values()) == {ERROR}, out["unknown"]
    assert "fmi2FreeInstance on an instance that fmi2FreeInstance freed: ignored" in stderr, stderr
    assert "fmi2DoStep on an instance that fmi2FreeInstance freed: refused" in stderr, stderr
    assert "which is not an instance of this FMU" in stderr, stderr


@pytest.mark.parametrize("key", KEYS)
def test_a_huge_step_does_not_block(fmus, key):  # noqa: F811
    """Behaviour: fmi2DoStep with h = 1e6 s returns within CALL_BOUND. The plant and the
    drivetrain (whose cost grows with h: 1e9 internal steps of the plant's 1 ms) refuse it with
    fmi2Error and one log line naming their bound, and then step from where they were; the PID
    and the signals (a step's cost independent of h) take it."""
    out, _ = _run(fmus[key], "huge_step")
    if key in SUB_STEPPING:
        assert out["huge"] == ERROR and out["then"] == OK, out
        refusals = [m for m in _errors(out) if "at most" in m and "internal steps" in m]
        assert len(refusals) == 1, _errors(out)
        _one_line_each(_errors(out))
    else:
        assert out["huge"] == OK and out["then"] == ERROR, out  # t = 0 is no longer its time


@pytest.mark.parametrize("key", KEYS)
def test_steps_out_of_order_are_refused(fmus, key):  # noqa: F811
    """Behaviour (FMI 2.0 co-simulation state machine): fmi2DoStep before
    fmi2EnterInitializationMode, in initialization mode and after fmi2Terminate, and a second
    fmi2Terminate, return fmi2Error with one log line each and no traceback; a step once
    initialised is taken."""
    out, _ = _run(fmus[key], "order")
    assert (out["instantiated"], out["initialization_mode"], out["initialized"], out["terminated"],
            out["terminate_again"]) == (ERROR, ERROR, OK, ERROR, ERROR), out
    errors = _errors(out)
    assert len([m for m in errors if "fmi2DoStep refused" in m]) == 3, errors
    _one_line_each(errors)


@pytest.mark.parametrize("key", KEYS)
def test_a_step_starts_at_the_current_time(fmus, key):  # noqa: F811
    """Behaviour (FMI 2.0 §4.2.2): a communication point 5 s ahead of the FMU's time, or 0.05 s
    behind it, is refused with fmi2Error (one line naming both times) and changes nothing: the
    step from the current time is then taken; after fmi2SetFMUstate the state's time is current."""
    out, _ = _run(fmus[key], "time")
    assert (out["first"], out["forward_5s"], out["back_50ms"], out["current"], out["on"],
            out["rolled_back"]) == (OK, ERROR, ERROR, OK, OK, OK), out
    errors = _errors(out)
    assert len([m for m in errors if "current time is 0.01" in m]) == 2, errors
    _one_line_each(errors)


@pytest.mark.parametrize("key", KEYS)
def test_a_fixed_parameter_set_after_initialisation(fmus, key):  # noqa: F811
    """Behaviour: setting a fixed parameter once initialised returns fmi2Error with a line
    naming it and leaves its value (the model was built from the old one); stepping goes on."""
    out, _ = _run(fmus[key], "fixed", fixed=FIXED[key])
    assert out["set"] == ERROR and out["unchanged"] and out["step"] == OK, out
    name = FIXED[key][0]
    assert any(f"'{name}' is a fixed parameter" in m for m in _errors(out)), _errors(out)
    _one_line_each(_errors(out))


@pytest.mark.parametrize("key", sorted(OUT_OF_RANGE))
def test_a_parameter_out_of_range_is_refused_before_allocation(fmus, key):  # noqa: F811
    """Behaviour: a parameter outside its port's range (contact_points_per_wheel = 2**31 - 1,
    which once allocated 22 GB) is refused at its set with fmi2Error, naming it; nothing is built
    from it (the process stays under 2 GB), and the FMU initialises and steps with its default."""
    name, kind, value = OUT_OF_RANGE[key]
    out, _ = _run(fmus[key], "range", bad=OUT_OF_RANGE[key])
    assert out["sets"] == [ERROR] and out["exit"] == OK and out["step"] == OK, out
    assert any(f"'{name}' must be" in m and "refused" in m for m in _errors(out)), _errors(out)
    assert out["max_rss_mb"] < 2048, out["max_rss_mb"]
    _one_line_each(_errors(out))


def test_the_compiled_code_note_tells_the_truth(fmus, tmp_path):  # noqa: F811
    """Behaviour: the plant ships compiled code; with a fresh per-user cache the log says it is
    loaded. A per-user copy of the code made before the code was shipped (as ``ssmm build``'s own
    first instantiation makes it: no ssmm_compiled.json beside the cache) made the log say "no
    compiled code shipped with this FMU": now the copy is completed and the log says loaded."""
    import os

    env = {**os.environ, "SSMM_CACHE_DIR": str(tmp_path / "cache")}
    assert (Path(fmus["dynamics"]["dir"]) / "resources" / "ssmm_compiled" / "ssmm_compiled.json").is_file()
    note = lambda out: next(m for s, m in out["messages"] if "compiled code" in m)  # noqa: E731
    first = note(_run(fmus["dynamics"], "note", env=env)[0])
    assert "compiled code shipped for this CPU" in first and "loaded, not compiled" in first, first
    placed = list((tmp_path / "cache").glob("core-*/ssmm_core/__pycache__/ssmm_compiled.json"))
    assert len(placed) == 1
    placed[0].unlink()  # the copy as the build's first instantiation leaves it
    again = note(_run(fmus["dynamics"], "note", env=env)[0])
    assert "no compiled code shipped" not in again and "loaded, not compiled" in again, again
