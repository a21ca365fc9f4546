"""What a scenario may set and how each value is checked: the FMU parameters of its machine (the
components' declarations), the settings, units and ranges (:mod:`harness.scenarios`)."""
from __future__ import annotations

import collections.abc
import difflib
import math
import numbers
import re
from pathlib import Path

from ssmm_core.components.plant import MAX_CONTACT_POINTS  # noqa: F401 - per wheel: re-exported
from ssmm_core.components.ports import Port
from ssmm_core.parsers import machine as _machines
from ssmm_core.engine import units


#: unit name -> (SI unit, factor to SI): the registry's units (``ssmm_core.engine.units``); "1" is not
#: one (a dimensionless value is a plain number)
UNITS = {u: units.to_si_factor(u) for u in (*units.SI, *units.SCALED) if u != "1"}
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
