"""Variable ranges and nominals of the FMI 2.0 and FMI 3.0 FMUs, and the platforms they declare
(issue #34, items 2 and 3).

* Every variable of every FMU carries its port's range and nominal in modelDescription.xml
  (``Port.fmi_range``), and the physical limits are the ones stated independently here
  (non-negative stiffness, damping and mass; 0 <= mu <= MAX_MU; the kernel's contact points; the
  machine file's torque limits, read from the file itself).
* A set outside a declared range returns fmi2Error / fmi3Error with one log line naming the
  variable, and leaves every value as it was: parameters (through Python) and inputs (the native
  loader's fast path, once initialised), a test per component and FMI version, through fmpy's
  low-level FMU2Slave / FMU3Slave.
* contact_points_per_wheel above MAX_CONTACT_POINTS is refused at fmi2SetInteger /
  fmi3SetInt32, before anything is allocated.
* The archive holds only the binaries of the tested platforms; fmpy.validate_fmu is clean.

The first block needs no FMU (the range arithmetic); the rest use the session's freshly built FMUs.
"""
import math
import resource
import tomllib
import zipfile
from pathlib import Path

import fmpy
from fmpy.validation import validate_fmu
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from fmu_helpers import REPO, fmu_dir, fmus, fmus3  # noqa: F401 - session fixtures
from harness.cosim.master import capturing_callbacks
from harness.fmu import build
from ssmm_core.components import plant, signals
from ssmm_core.components.ports import Port, fmi_range
from ssmm_core.parsers import machine as machines

ERROR = 3  # fmi2Error, fmi3Error
VERSIONS = ("fmus", "fmus3")  # the session fixture of each FMI version's FMUs
REAL, INTEGER = {"Real", "Float64"}, {"Integer", "Int32"}  # the variable types of FMI 2.0 and 3.0
MACHINE_FILE = REPO / "ssmm_core" / "data" / "cat262c.toml"  # the FMUs' default machine


def _ports(key):
    m = machines.load("cat262c")
    return {"dynamics": m.plant_ports, "drivetrain": m.drivetrain_ports, "pid": lambda: m.pid_ports(1),
            "signals": signals.ports}[key]()


# -- the range arithmetic (no FMU) ---------------------------------------------------------------
def test_an_open_end_is_written_closed_and_refused_at_the_set():
    """Behaviour: "> 0" is min = 0 in the description; the set check (``set_bounds``, the native
    loader's closed interval) agrees with ``Port.admits`` on the bound, its neighbours and NaN."""
    p = Port("k", "parameter", "N/m", "stiffness", lo=0.0, open="lo", start=1.0)
    assert fmi_range(p) == (0.0, None, None)
    lo, hi = p.set_bounds()
    for v in (0.0, -0.0, 5e-324, 1e-300, -5e-324, math.inf, -math.inf, math.nan):
        assert (lo <= v <= hi) == p.admits(v), v
    n = Port("n", "parameter", None, "count", "Integer", 8, lo=3, hi=plant.MAX_CONTACT_POINTS)
    assert fmi_range(n) == (3, plant.MAX_CONTACT_POINTS, None) and all(type(x) is int for x in fmi_range(n)[:2])


def test_a_machine_limit_is_evaluated_for_the_machine():
    """Behaviour: a range end read from the machine file (the drive's t_max) is the file's value
    once the ports are evaluated for the machine."""
    t_max = tomllib.loads(MACHINE_FILE.read_text(encoding="utf-8"))["drivetrain"]["t_max"]
    torque = {p.name: p for p in _ports("drivetrain")}["initial_torque[1]"]
    assert (torque.lo, torque.hi) == (-t_max, t_max)


def test_only_tested_platforms_are_kept():
    """Behaviour: the archive filter keeps linux64 and everything outside binaries/, drops win64."""
    assert build.TESTED_PLATFORMS == ("linux64",)
    keep = [n for n in ("binaries/linux64/A.so", "binaries/win64/A.dll", "binaries/darwin64/A.dylib",
                        "resources/x.py", "modelDescription.xml") if build._tested_platform(n)]
    assert keep == ["binaries/linux64/A.so", "resources/x.py", "modelDescription.xml"]


# -- the model descriptions ----------------------------------------------------------------------
KEYS = ("dynamics", "drivetrain", "pid", "signals")


def _xml_range(variable):
    return (variable.min, variable.max, variable.nominal)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("key", KEYS)
def test_every_variable_has_its_declared_range(fmus, fmus3, version, key):  # noqa: F811
    """Behaviour: each variable's min/max/nominal in modelDescription.xml are its port's (none
    where the port declares none), and each start value lies in its range, in both FMI versions
    (FMI 3.0's independent variable ``time`` has no port)."""
    ports = {p.name: p for p in _ports(key)}
    variables = {v.name: v for v in {"fmus": fmus, "fmus3": fmus3}[version][key]["md"].modelVariables
                 if v.causality != "independent"}
    assert set(variables) == set(ports)
    for name, v in variables.items():
        expected = tuple(None if x is None else str(x) if ports[name].kind == "Integer" else repr(x)
                         for x in fmi_range(ports[name]))
        written = tuple(None if x is None else str(x) for x in _xml_range(v))
        assert written == expected, name
        if v.start is not None and v.type in REAL | INTEGER:
            assert ports[name].admits(float(v.start)), (name, v.start)


@pytest.mark.parametrize("version", VERSIONS)
def test_the_physical_limits_are_declared(fmus, fmus3, version):  # noqa: F811
    """Physics, in both FMI versions: stiffness, damping, mass and friction are non-negative, 0 <= mu <= MAX_MU, the
    contact points per wheel within the kernel's range [3, MAX_CONTACT_POINTS], the joystick
    within its travel, the tilt angles and the attitude outputs within their angle ranges, the
    drive's torque presets within the machine file's t_max, the torques' nominals the file's
    limits (read here from the file)."""
    file = tomllib.loads(MACHINE_FILE.read_text(encoding="utf-8"))
    t_max, arm_limit = file["drivetrain"]["t_max"], file["arm_pid"]["torque_limit"]
    fmus = {"fmus": fmus, "fmus3": fmus3}[version]
    v = {k: {x.name: x for x in fmus[k]["md"].modelVariables} for k in KEYS}
    lower = lambda k, n: float(v[k][n].min)  # noqa: E731
    for name in ("contact.K", "contact.D", "contact.Kt", "contact.Dt", "load_mass", "wheel.friction",
                 "arm.friction"):
        assert lower("dynamics", name) == 0.0, name
    for name in ("arm_mass", "load_mass", "Kp", "Kd", "Ki", "friction", "torque_limit"):
        assert lower("pid", name) == 0.0, name
    for name in ("t_max", "wheel_inertia", "chain_stiffness", "chain_gain"):
        assert lower("drivetrain", name) == 0.0, name
    mu = v["dynamics"]["contact.mu"]
    assert (float(mu.min), float(mu.max)) == (0.0, plant.MAX_MU) and 1.0 <= plant.MAX_MU <= 2.0
    n = v["dynamics"]["contact_points_per_wheel"]
    assert (int(n.min), int(n.max)) == (3, plant.MAX_CONTACT_POINTS)
    for k in ("drivetrain", "signals"):
        assert (float(v[k]["joystick.accelerator"].min), float(v[k]["joystick.accelerator"].max)) == (0, 1)
        assert (float(v[k]["joystick.turn"].min), float(v[k]["joystick.turn"].max)) == (-1, 1)
    for name, bound in (("initial.pitch", math.pi / 2), ("base.pitch", math.pi / 2), ("base.yaw", math.pi)):
        assert (float(v["dynamics"][name].min), float(v["dynamics"][name].max)) == (-bound, bound), name
    assert float(v["drivetrain"]["initial_torque[1]"].max) == t_max
    assert v["pid"]["initial_torque"].max is None  # a preset beyond the limit saturates: no range
    assert float(v["pid"]["torque"].nominal) == arm_limit
    assert float(v["drivetrain"]["wheel[1].torque"].nominal) == t_max
    assert float(v["dynamics"]["wheel[1].rate"].nominal) == pytest.approx(
        file["drivetrain"]["top_speed"] / file["wheels"]["radius"])


@pytest.mark.parametrize("key", KEYS)
def test_validate_fmu_is_clean(fmus, key):  # noqa: F811
    """Behaviour: fmpy's validation finds nothing wrong with the ranges (start within, types)."""
    assert validate_fmu(str(fmus[key]["path"])) == []


@pytest.mark.parametrize("key", KEYS)
def test_only_tested_platforms_are_declared(fmus, key):  # noqa: F811
    """Behaviour: the FMU's binaries (what tools read as its platforms) are the tested ones only."""
    path = str(fmus[key]["path"])
    assert fmpy.supported_platforms(path) == list(build.TESTED_PLATFORMS)
    with zipfile.ZipFile(path) as zf:
        folders = {n.split("/")[1] for n in zf.namelist() if n.startswith("binaries/") and n.count("/") >= 2}
    assert folders == set(build.TESTED_PLATFORMS)


# -- a set out of range --------------------------------------------------------------------------
class Raw:
    """An instantiated FMU2Slave or FMU3Slave (by the FMU's version) with a capturing logger, left
    in initialization mode; ``get_real``/``set_real``/``get_int``/``set_int`` are the version's
    fmi2GetReal/fmi3GetFloat64, fmi2GetInteger/fmi3GetInt32 and their setters."""

    def __init__(self, fmu, name):
        self.md = fmu["md"]
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.messages = []
        args = dict(guid=self.md.guid, unzipDirectory=fmu["dir"],
                    modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        if self.md.fmiVersion.startswith("3"):
            self._cb = lambda env, status, category, message: self.messages.append(
                (status, message.decode("utf-8", "replace")))
            self.f = FMU3Slave(**args)
            self.f.instantiate(loggingOn=True, logMessage=self._cb)
            self.f.enterInitializationMode(startTime=0.0)
            f = self.f
            self.get_real, self.set_real, self.get_int, self.set_int = (
                f.getFloat64, f.setFloat64, f.getInt32, f.setInt32)
        else:
            self._cb = capturing_callbacks(self.messages)
            self.f = FMU2Slave(**args)
            self.f.instantiate(callbacks=self._cb, loggingOn=True)
            self.f.setupExperiment(startTime=0.0)
            self.f.enterInitializationMode()
            f = self.f
            self.get_real, self.set_real, self.get_int, self.set_int = (
                f.getReal, f.setReal, f.getInteger, f.setInteger)
        self.initialised = False

    def initialise(self):
        self.f.exitInitializationMode()
        self.initialised = True

    def values(self):
        """Every Real and Integer variable's value (the FMU's state as a host sees it; before
        initialisation the inputs and parameters: the outputs are not computed yet), as reprs
        (NaN equal to NaN)."""
        shown = [v for v in self.md.modelVariables if self.initialised or v.causality != "output"]
        reals = [v.valueReference for v in shown if v.type in REAL]
        ints = [v.valueReference for v in shown if v.type in INTEGER]
        return [repr(x) for x in self.get_real(reals)], self.get_int(ints)

    def refused(self, name, value):
        """Set ``name`` to ``value``: assert fmi2Error / fmi3Error, one new log line naming it,
        nothing changed."""
        v, before, logged = self.vars[name], self.values(), len(self.messages)
        setter = self.set_int if v.type in INTEGER else self.set_real
        with pytest.raises(FMICallException) as exc:
            setter([v.valueReference], [value])
        assert exc.value.status == ERROR
        new = [m for s, m in self.messages[logged:] if s >= ERROR]
        assert len(new) == 1 and f"'{name}' must be" in new[0] and "\n" not in new[0], new
        assert self.values() == before, name

    def close(self):
        self.f.terminate()
        self.f.freeInstance()


def _outside(v):
    """Values just outside the declared range of a variable (an open end: the bound itself)."""
    lo, hi = (None if x is None else float(x) for x in (v.min, v.max))
    integer = v.type in INTEGER
    out = [] if lo is None else [lo - 1 if integer else math.nextafter(lo, -math.inf)]
    out += [] if hi is None else [hi + 1 if integer else math.nextafter(hi, math.inf)]
    return [int(x) if integer else x for x in out]


def _check_component(fmu, key, open_parameter, extra_parameter_sets=()):
    ports = {p.name: p for p in _ports(key)}
    inst = Raw(fmu, f"ranges_{key}")
    try:
        ranged = [n for n, p in ports.items() if p.ranged and p.causality != "output"]
        assert ranged
        for name in ranged:
            for value in _outside(inst.vars[name]):
                inst.refused(name, value)
        inst.refused(open_parameter, 0.0)  # "> 0": min = 0 in the description, 0 itself refused
        for name, value in extra_parameter_sets:
            inst.refused(name, value)
        inst.initialise()
        assert not [m for s, m in inst.messages if s >= ERROR and "initialisation failed" in m]
        inputs = [n for n in ranged if ports[n].causality == "input"]
        for name in inputs:  # once initialised: the native loader's fast path
            for value in _outside(inst.vars[name]) + [math.nan]:
                inst.refused(name, value)
            inst.set_real([inst.vars[name].valueReference], [ports[name].hi])  # in range: taken
            assert inst.get_real([inst.vars[name].valueReference]) == [ports[name].hi]
        return inputs
    finally:
        inst.close()


@pytest.fixture(params=VERSIONS)
def both(request, fmus, fmus3):  # noqa: F811
    """The session's FMUs of each FMI version in turn (2.0, then 3.0)."""
    return {"fmus": fmus, "fmus3": fmus3}[request.param]


def test_out_of_range_refused_plant(both):
    """Behaviour: the plant refuses mu above MAX_MU, a negative stiffness, a tilt of 90 deg and
    too many contact points at the set, each with fmi2Error / fmi3Error and nothing changed."""
    _check_component(both["dynamics"], "dynamics", "contact.K",
                     [("contact.mu", 10.0), ("initial.pitch", math.pi / 2)])


def test_out_of_range_refused_drivetrain(both):
    """Behaviour: the drivetrain refuses joystick values outside their travel (before and after
    initialisation, also NaN) and parameters outside their ranges (t_max = 0, a preset torque
    beyond t_max), with fmi2Error / fmi3Error and nothing changed."""
    inputs = _check_component(both["drivetrain"], "drivetrain", "t_max", [("initial_torque[2]", 1e6)])
    assert set(inputs) == {"joystick.accelerator", "joystick.linear", "joystick.turn"}


def test_out_of_range_refused_arm_pid(both):
    """Behaviour: the arm PID refuses a dead time of 0, negative gains and a negative mass, with
    fmi2Error / fmi3Error and nothing changed."""
    _check_component(both["pid"], "pid", "dead_time", [("Kp", -1.0), ("arm_mass", -5.0)])


def test_out_of_range_refused_signals(both):
    """Behaviour: the signals FMU has no numeric input or parameter; a joystick breakpoint outside
    the output's range is refused at initialisation (named), so the outputs stay in range."""
    inst = Raw(both["signals"], "ranges_signals")
    try:
        v = inst.vars["signals"]
        inst.f.setString([v.valueReference], ['{"joystick.accelerator": [[0, 0], [1, 2.0]]}'])
        inst.initialise()
        errors = [m for s, m in inst.messages if s >= ERROR]
        assert any("signal 'joystick.accelerator' must be >= 0 and <= 1, got 2.0" in m for m in errors), errors
    finally:
        inst.close()


def test_contact_points_too_large_refused_before_allocation(both):
    """Behaviour: contact_points_per_wheel = 2**31 - 1 (once 16-22 GB) and MAX_CONTACT_POINTS + 1
    are refused at fmi2SetInteger / fmi3SetInt32; the plant then initialises with its own value
    and steps, and the process's peak memory grows by far less than one such allocation."""
    inst = Raw(both["dynamics"], "ranges_ncp")
    try:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB
        inst.refused("contact_points_per_wheel", 2**31 - 1)
        inst.refused("contact_points_per_wheel", plant.MAX_CONTACT_POINTS + 1)
        vr = inst.vars["contact_points_per_wheel"].valueReference
        assert inst.get_int([vr]) == [int(inst.vars["contact_points_per_wheel"].start)]
        inst.initialise()
        inst.f.doStep(0.0, 1e-3)
        grown_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak) / 1024
        assert grown_mib < 1024, grown_mib
    finally:
        inst.close()
