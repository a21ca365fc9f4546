"""Scenario files (the thesis's experiments, appendix A.3 examples 1-5, and user scenarios) and
the one validation path of every value a user gives.

A scenario is a TOML file (see ``harness/scenarios/*.toml`` and "Writing a scenario" in ``docs/using.md``).
Quantities are a number in SI units or a string ``"value unit"`` (``"-30 deg"``, ``"5 ms"``).

Every value from a user goes through the same checks, before anything runs: scenario keys and
``[plant]`` / ``[pid]`` / ``[drivetrain]`` parameters (:func:`load_scenario`), command-line flags
(``ssmm run --step``, ``--contact-points``, ``ssmm sweep --duration``) and sweep grid values
(``--set``), through :func:`set_value`. Units are read by :func:`to_si`; the type and range of
each value come from :data:`SETTINGS` and :func:`parameters` (the FMU parameters of the
scenario's machine: the components' own declarations, ``ssmm_core.components.ports.Port``, with
their units, ranges and choices; ``tests/test_bad_input.py`` checks them against the FMUs' model
descriptions); the checks
that involve several values (step within the duration, enough contact points per wheel) are
:func:`check_scenario`. Every error raises :class:`ScenarioError` ``"where: message"``, where is
``file:line`` or the flag, and the message gives the allowed range.
"""
from __future__ import annotations

import collections.abc
import dataclasses
import difflib
import math
import numbers
import re
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

from ssmm_core.components.ports import Port
from ssmm_core.parsers import machine as _machines
from ssmm_core.engine import units
from ssmm_core.engine.contact_laws import LAWS as CONTACT_LAWS
from ssmm_core.engine.simulator import Simulator

SCENARIO_DIR = Path(str(resources.files("harness.scenarios")))

#: unit name -> (SI unit, factor to SI): the registry's units (``ssmm_core.engine.units``); "1" is not
#: one (a dimensionless value is a plain number)
UNITS = {u: units.to_si_factor(u) for u in (*units.SI, *units.SCALED) if u != "1"}

#: key -> SI unit of the quantity ("1": dimensionless, plain numbers only)
_TOP = {"name": str, "description": str, "duration": "s", "step": "s", "record_interval": "s"}
_JOYSTICK = {"instants": "s", "offset": "s", "values": "1", "accelerator": "1", "linear": "1", "turn": "1"}
_CHANNEL = {"instants": "s", "values": "1"}
_TABLES = {"joystick", "arm", "load", "terrain", "start", "plant", "pid", "drivetrain"}
#: the system components whose FMU parameters a scenario sets ([plant], [pid]: arm joint 1's
#: PID, [drivetrain]); the PIDs of further arm joints are ``pid2``, ``pid3`` ... (:func:`joint_pid`)
COMPONENTS = ("plant", "pid", "drivetrain")
_JOINT_PID = re.compile(r"pid([2-9]|[1-9]\d+)")


def joint_pid(component: str) -> int | None:
    """The arm joint (2, 3 ...) of a further joint's PID component (``"pid2"``), else None."""
    m = _JOINT_PID.fullmatch(component)
    return int(m.group(1)) if m else None


def component_values(scenario, component: str) -> dict:
    """The scenario's FMU parameter values of a component (its table; ``pid<j>``: that joint's)."""
    if joint_pid(component):
        return scenario.joint_pids.setdefault(component, {})
    return getattr(scenario, component)

MIN_STEP = 1e-5  # s: below, a run is only slower (the plant integrates internally at 1 ms)
MAX_STEPS = 10_000_000  # communication steps of one run (the master tabulates the inputs)
MAX_CONTACT_POINTS = 4096  # per wheel: the contact cost grows with N; the thesis uses 32-128


class ScenarioError(ValueError):
    """A value the user gave is invalid (a scenario file, a flag, a sweep grid);
    ``str()`` is ``where: message`` (where: ``file:line`` or the flag)."""


def Param(kind: str = "real", unit: str = "1", lo: float = -math.inf, hi: float = math.inf, open: str = "",
          choices: tuple = ()) -> Port:
    """What a scenario setting may be, as the port that declares it (the FMU parameters'
    are the components' own ports, :func:`parameters`). kind: "real" (a quantity in SI ``unit``;
    "1": a plain number), "int", "bool", "choice" (one of ``choices``), "file" (an existing
    file; "" for none) or "text" (a string, checked by :func:`check_scenario` where it has a
    format) (``Port.check``). Reals and ints lie within ``lo``..``hi``; ``open`` names the
    excluded ends ("lo", "hi", "both")."""
    fmi = {"real": "Real", "int": "Integer", "bool": "Boolean"}.get(kind, "String")
    return Port("", "parameter", unit if fmi == "Real" else None, "", fmi, lo=lo, hi=hi, open=open,
                choices=tuple(choices), file=kind == "file")


_POSITIVE = dict(lo=0.0, open="lo")
_NONNEG = dict(lo=0.0)

#: scenario settings that flags and sweeps can override (Scenario field -> Param)
SETTINGS = {"duration": Param(unit="s", **_POSITIVE), "step": Param(unit="s", lo=MIN_STEP),
            "record_interval": Param(unit="s", **_POSITIVE), "load_mass": Param(unit="kg", **_NONNEG)}


def parameters(machine=None) -> dict:
    """The FMU parameters a scenario's [plant], [pid] (and [pid2] ...), [drivetrain] tables may
    set on ``machine`` (a shipped machine's name, a machine file or a Machine; None: the
    default): component -> name -> :class:`~ssmm_core.components.ports.Port`, the parameters
    among the ports the components declare (``Machine.plant_ports``, ``pid_ports(1)``,
    ``drivetrain_ports``: the drivetrain models registered now), with their units, ranges and
    choices. A machine that cannot be loaded gives the default machine's (:func:`check_scenario`
    reports it). contact_points_per_wheel's range depends on the machine and the ground
    (:func:`check_scenario`)."""
    try:
        m = _machines.load(machine)
    except ValueError:
        m = _machines.load(None)
    ports = {"plant": m.plant_ports(), "pid": m.pid_ports(1), "drivetrain": m.drivetrain_ports()}
    return {c: {p.name: p for p in table if p.causality == "parameter"} for c, table in ports.items()}


class _DefaultParameters(collections.abc.Mapping):
    """:data:`PARAMETERS`: :func:`parameters` of the default machine, read at each look-up (a
    drivetrain model registered after this import is in)."""

    def __getitem__(self, component):
        return parameters(None)[component]

    def __iter__(self):
        return iter(COMPONENTS)

    def __len__(self):
        return len(COMPONENTS)


#: the FMU parameters of the default machine (:func:`parameters`); a scenario's are those of its machine
PARAMETERS = _DefaultParameters()


def to_si(value, unit: str, label: str) -> float:
    """A finite number in SI ``unit`` from a number or a ``"value unit"`` string (a plain number
    string is SI); ValueError naming ``label`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, str)):
        raise ValueError(f"{label} must be a number or a 'value unit' string, got {value!r}")
    if isinstance(value, str):
        m = re.fullmatch(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?inf(?:inity)?|nan)\s*(\S*)\s*",
                         value, re.IGNORECASE)
        if not m:
            raise ValueError(f"{label} = {value!r}: expected a number or 'value unit', e.g. '14 s'")
        number, given = m.groups()
        factor = 1.0
        if given:
            if given not in UNITS or UNITS[given][0] != unit:
                ok = [u for u, (si, _) in UNITS.items() if si == unit] or ["none (a plain number)"]
                raise ValueError(f"{label} = {value!r}: wrong unit {given!r}, expected one of {', '.join(ok)}")
            factor = UNITS[given][1]
        value = float(number) * factor
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{label} must be finite, got {value!r}")
    return value


def _num(x) -> str:
    return f"{x:.6g}"


def range_text(p: Port) -> str:
    """The allowed range of a real or int parameter, in words ("positive", "in [0, 1] m")."""
    unit = "" if p.unit == "1" or p.check != "real" else f" {p.unit}"
    lo_open, hi_open = p.open in ("lo", "both"), p.open in ("hi", "both")
    if math.isinf(p.hi):
        if math.isinf(p.lo):
            return "finite"
        if p.lo == 0:
            return "positive" if lo_open else ">= 0"
        return f"{'>' if lo_open else '>='} {_num(p.lo)}{unit}"
    text = f"in {'(' if lo_open else '['}{_num(p.lo)}, {_num(p.hi)}{')' if hi_open else ']'}{unit}"
    if p.unit == "rad":
        text += f" ({_num(math.degrees(p.lo))} to {_num(math.degrees(p.hi))} deg)"
    return text


def check_value(label: str, value, p: Port, base: Path | None = None):
    """``value`` converted as the port ``p`` says (``Port.check``: float, int, bool, str);
    ValueError naming ``label`` and the allowed values otherwise. base: the folder relative file
    names are looked up in first (the scenario file's)."""
    if p.check == "bool":
        if isinstance(value, str) and value.strip().lower() in ("true", "false"):
            return value.strip().lower() == "true"
        if not isinstance(value, bool):
            raise ValueError(f"{label} must be true or false, got {value!r}")
        return value
    if p.check == "choice":
        if value not in p.choices:
            raise ValueError(f"{label} must be one of {', '.join(map(repr, p.choices))}, got {value!r}")
        return value
    if p.check == "file":
        return _existing_file(label, value, base)
    if p.check == "text":
        if not isinstance(value, str):
            raise ValueError(f"{label} must be a string, got {value!r}")
        return value
    x = to_si(value, p.unit or "1", label)
    if p.check == "int":
        if x != int(x):
            raise ValueError(f"{label} must be a whole number, got {value!r}")
        x = int(x)
    lo_open, hi_open = p.open in ("lo", "both"), p.open in ("hi", "both")
    if x < p.lo or x > p.hi or (lo_open and x == p.lo) or (hi_open and x == p.hi):
        unit = "" if p.unit == "1" or p.check != "real" else f" {p.unit}"
        raise ValueError(f"{label} must be {range_text(p)}, got {_num(x)}{unit}")
    return x


def _existing_file(label, value, base):
    if not isinstance(value, str):
        raise ValueError(f"{label} must be a file name (a string), got {value!r}")
    if value == "":
        return ""
    path = Path(value).expanduser()
    if not path.is_absolute() and base is not None and (base / path).exists():
        path = base / path
    if not path.is_file():
        raise ValueError(f"{label} = {value!r}: no such file")
    return str(path.resolve())


#: the parameters of a machine's arm joints and wheels, one per joint or wheel (``name[k]``):
#: component -> (what the index counts, the Machine property that counts them); their range of
#: indices is the scenario's machine's (:func:`check_scenario`)
INDEXED = {"plant": ("arm joint", "n_arm"), "drivetrain": ("wheel", "n_wheels")}
_INDEX = re.compile(r"(.+)\[(\d+)\](.*)")


def _indexed(component: str, variable: str, machine=None):
    """(index, Port) if ``variable`` is a per-joint plant parameter (``initial.arm[j].angle``) or
    a per-wheel drivetrain parameter (``initial_torque[k]``): the parameter of index 1 with its
    name (:func:`parameters` of ``machine``), for any index >= 1; else None."""
    m = _INDEX.fullmatch(variable) if component in INDEXED else None
    if m is None or int(m.group(2)) < 1:
        return None
    first = parameters(machine)[component].get(f"{m.group(1)}[1]{m.group(3)}")
    return None if first is None else (int(m.group(2)), first)


def parameter(component: str, variable: str, machine=None) -> Port:
    """The declared port of ``component.variable`` on ``machine`` (None: the default;
    :func:`parameters`); ValueError naming the allowed names otherwise. A per-joint or per-wheel
    parameter (:data:`INDEXED`) is accepted for any index here and checked against the machine's
    joints and wheels by :func:`check_scenario`."""
    if component not in COMPONENTS and not joint_pid(component):
        raise ValueError(f"unknown component {component!r} (one of {', '.join(COMPONENTS)}, "
                         "or pid2, pid3 ... for the PIDs of further arm joints)")
    table = parameters(machine)["pid" if joint_pid(component) else component]
    if variable not in table and (found := _indexed(component, variable, machine)):
        return found[1]
    if variable not in table:
        close = difflib.get_close_matches(variable, table, n=3)
        hint = f" (did you mean {' or '.join(close)}?)" if close else ""
        raise ValueError(f"{component} has no parameter {variable!r}{hint}; its parameters: {', '.join(table)}")
    return table[variable]


def set_value(scenario, name: str, value, where: str):
    """Check one value given for a loaded scenario and set it: a :data:`SETTINGS` name
    (duration, step, record_interval, load_mass) or ``component.variable`` (plant.contact.mu).
    ``where`` names the place in errors ("--step", "--set plant.contact.mu=0.7"); the cross
    checks of :func:`check_scenario` are left to the caller (once every value is in)."""
    try:
        if name in SETTINGS:
            setattr(scenario, name, check_value(name, value, SETTINGS[name]))
        else:
            component, dot, variable = name.partition(".")
            if not dot:
                raise ValueError(f"unknown setting {name!r}: expected component.variable with component one of "
                                 f"{', '.join(COMPONENTS)} (e.g. plant.contact.mu), or one of {', '.join(SETTINGS)}")
            component_values(scenario, component)[variable] = check_value(
                name, value, parameter(component, variable, scenario.machine))
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    scenario.where[name] = where
    if name == "plant.start":
        apply_settling(scenario)
    return scenario


def default_start(machine=None) -> str:
    """How a run of ``machine`` (a shipped name or a file; None: the default) starts when neither
    the scenario nor a configuration sets plant.start: its file's ``[initial] start``."""
    return _machines.load(machine).params["initial"].get("start", "equilibrium")


def apply_settling(scenario):
    """Shift the manoeuvre by the scenario's ``settling`` (and lengthen the run by it) when the
    machine starts dropped (plant ``start = "given"``: it needs that time to land and settle, as
    the thesis's examples do); undo the shift when it starts at rest again. Idempotent; returns
    the scenario (changed in place)."""
    start = scenario.plant.get("start") or default_start(scenario.plant.get("parameter_file") or scenario.machine)
    dropped = start == "given"
    if dropped != scenario.settled and scenario.settling > 0.0:
        shift = scenario.settling if dropped else -scenario.settling
        scenario.joystick = {ch: (t + shift, v) for ch, (t, v) in scenario.joystick.items()}
        scenario.duration += shift
    scenario.settled = dropped
    return scenario


def min_contact_points(K: float, weight: float, radius: float, n_wheels: int = 4,
                       law: str = "hunt_crossley") -> tuple[int, float]:
    """Fewest rim points per wheel (and the static sinkage, m) for which the polygonal wheel
    still rolls like a wheel: between two points the hub drops by the polygon's sag
    R (1 - cos(pi/N)); that must not exceed the static sinkage of one rim point carrying a
    wheel's share F = weight / n_wheels under the contact law (the thesis's: d = (F/K)^(2/3),
    eq. 2.9 at rest), or the machine rocks from point to point instead of rolling (N = 3 sits on
    an edge, the base 0.26 m low, and does not move)."""
    sink = CONTACT_LAWS[law].sinkage(weight / n_wheels, K)
    if sink >= radius:
        return 3, sink
    return max(3, math.ceil(math.pi / math.acos(1.0 - sink / radius) - 1e-9)), sink


@dataclasses.dataclass
class Scenario:
    """A loaded scenario. Times in s, angles in rad, masses in kg, lengths in m.

    joystick: channel ("accelerator", "linear", "turn") -> (instants, values) breakpoints of a
    piecewise-linear signal (held constant outside). terrain_planes: None for one plane
    (terrain_normal, terrain_offset), else ``[(normal, offset, region or None), ...]``.
    plant, pid, drivetrain: FMU parameter overrides (variable name -> value, checked); pid is
    arm joint 1's PID, joint_pids those of further joints (``"pid2"`` -> values, ``[pid2]``).
    where: value name ("step", "plant.contact.mu") -> where it was given ("file:line", "--step"),
    for the errors of :func:`check_scenario`. text: the scenario file's text.
    start_position (x, y in m) and start_heading (rad): where the machine starts on the terrain
    (``[start]``; the plant solves its height, roll and pitch there, ``ssmm_core.engine.equilibrium``).
    settling (s, ``[start] settling``): the extra time at rest a dropped start (plant ``start =
    "given"``, the thesis-script configuration) needs before the manoeuvre; ``settled`` says
    whether the joystick instants and the duration include it now (:func:`apply_settling`).
    machine: what it runs on, a shipped machine's name or a machine file (None: the default),
    for the checks that depend on it (``harness.cosim.experiment.with_configuration`` sets it).
    """

    name: str
    description: str
    duration: float
    step: float
    record_interval: float
    joystick: dict
    arm_reference: float
    load_mass: float
    terrain_normal: tuple
    terrain_offset: float
    terrain_planes: list | None
    plant: dict
    pid: dict
    drivetrain: dict
    source: Path | None = None
    where: dict = dataclasses.field(default_factory=dict)
    text: str = ""
    start_position: tuple = (0.0, 0.0)
    start_heading: float = 0.0
    settling: float = 0.0
    settled: bool = False
    machine: str | None = None
    joint_pids: dict = dataclasses.field(default_factory=dict)

    def inputs_at(self, t: float) -> dict:
        """System input values (the names of ``Machine.system_inputs``) at time t."""
        return {name: float(values[0]) for name, values in self.inputs_on(np.array([t])).items()}

    def inputs_on(self, times) -> dict:
        """System input values at an array of times: name -> array (one interpolation per
        signal for a whole run, instead of one per step)."""
        times = np.asarray(times, dtype=float)
        out = {f"joystick.{ch}": np.interp(times, *self.joystick[ch]) for ch in ("accelerator", "linear", "turn")}
        out["arm.reference"] = np.full(times.shape, self.arm_reference)
        for axis, value in zip("xyz", self.terrain_normal):
            out[f"terrain.normal.{axis}"] = np.full(times.shape, float(value))
        out["terrain.offset"] = np.full(times.shape, self.terrain_offset)
        return out


def _blame(scenario, *names) -> str:
    """Where the first of ``names`` given on the command line, else in the file, was set."""
    given = [scenario.where[n] for n in names if n in scenario.where]
    flags = [w for w in given if w.startswith("--")]
    return (flags or given or [str(scenario.source or "scenario")])[0]


def check_scenario(scenario) -> None:
    """The checks that involve several values of a scenario (with its command-line and sweep
    values set): the step within the duration and the record interval, the number of steps,
    the machine and terrain files, and enough contact points per wheel (:func:`min_contact_points`).
    ScenarioError naming where the offending value was given."""
    s = scenario

    def require(cond, names, message):
        if not cond:
            raise ScenarioError(f"{_blame(s, *names)}: {message}")

    require(s.step <= s.duration, ("step", "duration"),
            f"step must be in [{_num(MIN_STEP)}, {_num(s.duration)}] s (at most the duration), got {_num(s.step)} s")
    require(s.record_interval <= s.duration, ("record_interval", "duration"),
            f"record_interval must be at most the duration ({_num(s.duration)} s), got {_num(s.record_interval)} s")
    require(s.duration / s.step <= MAX_STEPS, ("step", "duration"),
            f"duration / step = {s.duration / s.step:.3g} communication steps; at most {MAX_STEPS:.0e} per run")
    for component in (*COMPONENTS, *s.joint_pids):  # again: a scenario may have been changed in code since
        for key, value in component_values(s, component).items():
            name = f"{component}.{key}"
            try:
                check_value(name, value, parameter(component, key, s.machine))
            except ValueError as exc:
                require(False, (name,), str(exc))
    machine = _machine(s, require)
    _check_indices(s, machine["machine"], require)
    n = s.plant.get("contact_points_per_wheel", machine["n_cp"])
    n_wheels, ground = machine["machine"].n_wheels, machine["ground"]
    n_min, sink = min_contact_points(ground.K, machine["weight"], machine["radius"], n_wheels, ground.law)
    drop = f", {1e3 * machine['radius'] * (1 - math.cos(math.pi / n)):.0f} mm at N = {n}" if n >= 3 else ""
    require(n_min <= n <= MAX_CONTACT_POINTS, ("plant.contact_points_per_wheel",),
            f"contact points per wheel must be in [{n_min}, {MAX_CONTACT_POINTS}], got {n}: a wheel of N rim "
            f"points is a polygon whose hub drops by R(1 - cos(pi/N)) between points (R = {machine['radius']:g} m"
            f"{drop}); below N = {n_min} that exceeds the static sinkage of the ground under one wheel "
            f"({1e3 * sink:.0f} mm: weight/{n_wheels} = {machine['weight'] / n_wheels:.0f} N on one point, "
            f"K = {ground.K:g} {CONTACT_LAWS[ground.law].constants[0].unit}, {ground.law} law), and the machine "
            "rocks from point to point instead of rolling"
            if n < n_min else f"contact points per wheel must be at most {MAX_CONTACT_POINTS} (the cost of a "
            f"step grows with N; the thesis uses 32-128), got {n}")
    _check_internal_step(s, machine, require)
    from ssmm_core.engine import contact

    for key, parse in (("terrain_file", contact.load_terrain), ("terrain", contact.parse_terrain)):
        if s.plant.get(key):
            try:
                parse(s.plant[key])
            except (OSError, ValueError, tomllib.TOMLDecodeError) as exc:
                require(False, (f"plant.{key}",), f"plant.{key}: {exc}")


def _check_internal_step(s, machine, require) -> None:
    """The plant's internal step within its integrator's limit for the scenario's ground (the
    tangential relaxation rate Kt/Dt, :class:`ssmm_core.engine.simulator.Simulator`): a step above it
    cannot run (the plant refuses it when it starts), so it is refused before anything runs."""
    from ssmm_core.components.plant import PlantParameters
    from ssmm_core.engine.simulator import DEFAULT_INTEGRATOR

    try:
        Simulator(machine["machine"].build(machine["n_cp"], machine["load_mass"], contact=machine["ground"]),
                  h=s.plant.get("internal_step", PlantParameters().step),
                  integrator=s.plant.get("integrator", DEFAULT_INTEGRATOR))
    except ValueError as exc:
        require(False, ("plant.internal_step", "plant.contact.Kt", "plant.contact.Dt"), f"plant.internal_step: {exc}")


def _check_indices(s, machine, require) -> None:
    """Every per-joint and per-wheel parameter (:data:`INDEXED`) and every further joint's PID
    table names a joint or wheel of the machine."""
    n_arm = machine.n_arm
    for component, values in s.joint_pids.items():
        for key in values:
            require(joint_pid(component) <= n_arm, (f"{component}.{key}",),
                    f"[{component}] is the PID of arm joint {joint_pid(component)}, but the machine "
                    f"{machine.name} has {n_arm} arm joint{'s' * (n_arm != 1)}")
    for component, (what, count) in INDEXED.items():
        n = getattr(machine, count)
        for key in getattr(s, component):
            index = (_indexed(component, key, s.machine) or (0,))[0]
            require(index <= n, (f"{component}.{key}",),
                    f"{component}.{key}: the machine {machine.name} has {n} {what}{'s' * (n != 1)} (1 to {n}), "
                    f"got {what} {index}")


def _machine(s, require) -> dict:
    """The scenario's machine (:class:`ssmm_core.parsers.machine.Machine`: plant.parameter_file, else the
    one it runs on, ``Scenario.machine``) with its weight (N, plus the load), wheel radius (m),
    ground (the ContactParams of the file and the scenario's contact parameters) and default
    contact points."""
    from ssmm_core.components.plant import contact_from_values

    try:
        m = _machines.load(s.plant.get("parameter_file") or s.machine)
        load_mass = s.plant.get("load_mass", s.load_mass)
        model = m.build(m.contact_points, load_mass)
    except (OSError, ValueError, KeyError, TypeError, tomllib.TOMLDecodeError) as exc:
        where = "plant.parameter_file" if s.plant.get("parameter_file") else "machine"
        require(False, ("plant.parameter_file",), f"{where}: not a usable machine file: {exc}")
    g = float(np.linalg.norm(m.params.get("gravity", (0.0, 0.0, -9.81))))
    return {"machine": m, "weight": model.total_mass * g, "radius": model.wheel_radius, "model": model,
            "load_mass": load_mass,
            "ground": contact_from_values(m.params["contact"], s.plant), "n_cp": m.contact_points}


class _Reader:
    """Reads values from the parsed TOML and reports errors with file and line."""

    def __init__(self, path: Path, text: str):
        self.path, self.lines = path, text.splitlines()
        self.nth = {}  # array of tables -> the entry being read ([[terrain.plane]] k)

    def line_of(self, table, key=None):
        """Line of ``key`` in ``[table]`` (or of the table header); 1 if not found. A dotted
        key (``contact.mu``) matches quoted or not."""
        in_table = table is None
        key_re = r'"?\s*\.\s*"?'.join(re.escape(part) for part in key.split(".")) if key else None
        headers = 0
        for n, line in enumerate(self.lines, 1):
            stripped = line.split("#")[0].strip()
            if stripped.startswith("["):
                in_table = stripped.strip("[]").strip() == table
                if in_table:
                    headers += 1
                    in_table = headers == self.nth.get(table, 0) + 1
                if in_table and key is None:
                    return n
            elif in_table and key and re.match(rf'"?{key_re}"?\s*=', stripped):
                return n
        if table and "." in table:  # an inline table: point at its key in the parent table
            parent, _, child = table.rpartition(".")
            return self.line_of(parent, child)
        return 1 if key is None or table is None else self.line_of(table)

    def where(self, table, key):
        return f"{self.path}:{self.line_of(table, key)}"

    def fail(self, table, key, message):
        raise ScenarioError(f"{self.where(table, key)}: {message}")

    def check_keys(self, table, data, allowed):
        if not isinstance(data, dict):
            self.fail(None, table, f"{table} must be a table ([{table}]), got {data!r}")
        for key in data:
            if key not in allowed:
                where = f"[{table}]" if table else "the top level"
                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                self.fail(table, key, f"unknown key {key!r} in {where}{hint} (allowed: {', '.join(sorted(allowed))})")

    def checked(self, table, key, value, p: Port, label=None):
        """``value`` through :func:`check_value`, errors at the key's line."""
        try:
            return check_value(label or (f"{table}.{key}" if table else key), value, p, self.path.parent)
        except ValueError as exc:
            self.fail(table, key, str(exc))

    def quantity(self, table, key, value, unit):
        """A number in SI ``unit`` from a number or a "value unit" string."""
        return self.checked(table, key, value, Param(unit=unit))

    def array(self, table, key, value, unit):
        if not isinstance(value, list) or not value:
            self.fail(table, key, f"{table}.{key} must be a non-empty list, got {value!r}")
        return np.array([self.quantity(table, key, v, unit) for v in value])

    def normal(self, table, key, value, label):
        """A terrain normal: 3 finite numbers, not all zero, the ground facing up (z > 0)."""
        if not isinstance(value, list) or len(value) != 3:
            self.fail(table, key, f"{label} must be a list of 3 numbers [x, y, z], got {value!r}")
        n = tuple(self.quantity(table, key, v, "1") for v in value)
        self.require(np.linalg.norm(n) > 0, table, key, f"{label} must not be zero, got {value!r}")
        self.require(n[2] > 0, table, key, f"{label} must point up out of the ground (z > 0), got {value!r}")
        return n

    def require(self, cond, table, key, message):
        if not cond:
            self.fail(table, key, message)


def _profile(r, table, data, offset):
    for key in ("instants", "values"):
        r.require(key in data, table, None, f"[{table}] needs both instants and values (missing {key})")
    instants = r.array(table, "instants", data["instants"], "s") + offset
    values = r.array(table, "values", data["values"], "1")
    r.require(len(instants) == len(values), table, "values",
              f"[{table}] instants and values need the same length ({len(instants)} vs {len(values)})")
    r.require(np.all(np.diff(instants) > 0), table, "instants", f"[{table}] instants must increase")
    return instants, values


def _flatten(data, prefix=""):
    """``{"contact": {"mu": 0.7}}`` (an unquoted dotted key) -> ``{"contact.mu": 0.7}``."""
    out = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _read(path: Path) -> tuple[str, dict]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read the scenario file: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(exc))
        line = m.group(1) if m else len(text.splitlines()) or 1
        message = re.sub(r"\s*\(at .*\)$", "", str(exc))
        raise ScenarioError(f"{path}:{line}: not valid TOML: {message}"
                            + (f" (column {m.group(2)})" if m else " (at the end of the file)")) from None
    if not data:
        raise ScenarioError(f"{path}:1: the scenario file is empty (see 'ssmm list' for examples)")
    return text, data


def load_scenario(path, machine=None) -> Scenario:
    """Load and validate a scenario file (a path, or the name of a shipped scenario) for
    ``machine`` (a shipped machine's name or a machine file; None: the default)."""
    path = find_scenario(path)
    text, data = _read(path)
    r = _Reader(path, text)
    r.check_keys(None, data, set(_TOP) | _TABLES | {key for key in data if joint_pid(key)})
    for key, kind in _TOP.items():
        if kind is str and key in data and not isinstance(data[key], str):
            r.fail(None, key, f"{key} must be a string, got {data[key]!r}")
    settings = {key: r.checked(None, key, data.get(key, default), SETTINGS[key])
                for key, default in (("duration", 10.0), ("step", 1e-3), ("record_interval", 5e-3))}
    where = {key: r.where(None, key) for key in settings if key in data}

    js = data.get("joystick", {})
    r.check_keys("joystick", js, set(_JOYSTICK) | {"accelerator", "linear", "turn"})
    offset = r.quantity("joystick", "offset", js.get("offset", 0.0), "s")
    base = _profile(r, "joystick", js, offset) if "instants" in js or "values" in js else \
        (np.array([0.0]), np.array([1.0]))
    joystick = {}
    for ch, lo in (("accelerator", 0.0), ("linear", -1.0), ("turn", -1.0)):
        spec = js.get(ch, 0.0)
        if isinstance(spec, dict):  # a custom profile of this channel
            r.check_keys(f"joystick.{ch}", spec, set(_CHANNEL))
            joystick[ch] = _profile(r, f"joystick.{ch}", spec, offset)
        else:
            scale = r.quantity("joystick", ch, spec, "1")
            # the thesis scales the profile for linear and turn; the accelerator is constant
            joystick[ch] = (base[0], base[1] * scale) if ch != "accelerator" else (np.array([0.0]), np.array([scale]))
        vals = joystick[ch][1]
        r.require(np.all((vals >= lo) & (vals <= 1.0)), "joystick", ch,
                  f"joystick {ch} must stay within [{lo:g}, 1], got {vals.min():g} .. {vals.max():g}")
    # linear and turn default to 0: a profile that neither scales would drive nothing, silently
    r.require("instants" not in js or any(ch in js for ch in ("linear", "turn")), "joystick", "values",
              "[joystick] instants and values are a profile that linear and turn scale, and neither is "
              "given (both default to 0: the machine would not move); add linear = 1.0 or turn = ...")

    arm = data.get("arm", {})
    r.check_keys("arm", arm, {"reference"})
    arm_reference = r.quantity("arm", "reference", arm.get("reference", "-30 deg"), "rad")
    load = data.get("load", {})
    r.check_keys("load", load, {"mass"})
    load_mass = r.checked("load", "mass", load.get("mass", 0.0), SETTINGS["load_mass"], "load mass")
    if "mass" in load:
        where["load_mass"] = r.where("load", "mass")

    terrain = data.get("terrain", {})
    r.check_keys("terrain", terrain, {"normal", "offset", "plane"})
    normal = r.normal("terrain", "normal", terrain.get("normal", [0.0, 0.0, 1.0]), "terrain normal")
    t_offset = r.quantity("terrain", "offset", terrain.get("offset", 0.0), "m")
    planes = _planes(r, terrain["plane"]) if "plane" in terrain else None
    start = data.get("start", {})
    r.check_keys("start", start, {"position", "heading", "settling"})
    position = start.get("position", [0.0, 0.0])
    r.require(isinstance(position, list) and len(position) == 2, "start", "position",
              f"start position = [x, y] (two lengths), got {position!r}")
    start_position = tuple(r.quantity("start", "position", v, "m") for v in position)
    start_heading = r.quantity("start", "heading", start.get("heading", 0.0), "rad")
    settling = r.checked("start", "settling", start.get("settling", 0.0), Param(unit="s", **_NONNEG))

    sections = {}
    for table in (*COMPONENTS, *(key for key in data if joint_pid(key))):
        params = data.get(table, {})
        r.check_keys(table, params, set(params))  # a table, not a value
        sections[table] = {}
        for key, value in _flatten(params).items():
            try:
                p = parameter(table, key, machine)
            except ValueError as exc:
                r.fail(table, key, str(exc))
            sections[table][key] = r.checked(table, key, value, p)
            where[f"{table}.{key}"] = r.where(table, key)
    sections["joint_pids"] = {table: sections.pop(table) for table in list(sections) if joint_pid(table)}
    scenario = Scenario(name=data.get("name", path.stem), description=data.get("description", ""),
                        joystick=joystick, arm_reference=arm_reference, load_mass=load_mass,
                        terrain_normal=normal, terrain_offset=t_offset, terrain_planes=planes, source=path,
                        where=where, text=text, start_position=start_position, start_heading=start_heading,
                        settling=settling, machine=machine, **settings, **sections)
    apply_settling(scenario)
    check_scenario(scenario)
    return scenario


def _planes(r, tables) -> list:
    """The [[terrain.plane]] tables: [(normal, offset, region or None), ...]."""
    if not isinstance(tables, list) or not tables or not all(isinstance(p, dict) for p in tables):
        r.fail("terrain", "plane", "terrain.plane must be [[terrain.plane]] tables (normal, offset, region)")
    planes = []
    for k, p in enumerate(tables):
        r.nth["terrain.plane"] = k
        r.check_keys("terrain.plane", p, {"normal", "offset", "region"})
        n = r.normal("terrain.plane", "normal", p.get("normal", [0, 0, 1]), f"terrain plane {k + 1}: normal")
        region = p.get("region")
        r.require((region is None) == (k == 0), "terrain.plane", "region",
                  f"terrain plane {k + 1}: the first plane is the default (no region), later ones need a region")
        if region is not None:
            r.require(isinstance(region, list) and len(region) == 4, "terrain.plane", "region",
                      f"terrain plane {k + 1}: region = [xmin, xmax, ymin, ymax], got {region!r}")
            region = [r.quantity("terrain.plane", "region", v, "m") for v in region]
            r.require(region[0] < region[1] and region[2] < region[3], "terrain.plane", "region",
                      f"terrain plane {k + 1}: region = [xmin, xmax, ymin, ymax] needs xmin < xmax and ymin < ymax")
        planes.append((n, r.quantity("terrain.plane", "offset", p.get("offset", 0.0), "m"), region))
    return planes


def find_scenario(name_or_path) -> Path:
    """The file of a scenario given as a path or as the name of a shipped scenario."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.is_file():
        return p
    if p.suffix == ".toml" and p.exists():
        raise ScenarioError(f"{p}: not a file")
    shipped = SCENARIO_DIR / f"{name_or_path}.toml"
    if p.suffix != ".toml" and shipped.exists():
        return shipped
    if p.suffix == ".toml":
        raise ScenarioError(f"no scenario {str(name_or_path)!r}: no such file "
                            f"(shipped scenarios: {', '.join(list_scenarios())})")
    raise ScenarioError(unknown_name("scenario", str(name_or_path), list_scenarios(), "not a file, and not"))


def unknown_name(what: str, name: str, known, verb: str = "not") -> str:
    """'no <what> <name>: did you mean X? <verb> one of ...' for a name that is not known."""
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"no {what} {name!r}{hint}: {verb} one of {', '.join(known)}"


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
