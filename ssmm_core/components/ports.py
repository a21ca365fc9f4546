"""One declaration type for every variable of every component: :class:`Port`.

Each component declares its FMU's variables in its own module, once, as a list of ports (a
function of the machine where they depend on it: the wheels, the arm joints, the file's
defaults): ``plant.ports``, ``drivetrain.ports`` (per model: ``DriveModel.parameters``),
``arm_pid.ports``, ``signals.ports``. Everything else reads those lists:

* ``ssmm_core.parsers.machine.Machine.plant_ports`` / ``drivetrain_ports`` / ``pid_ports``
  evaluate them for a machine (:meth:`Port.evaluate`: a default that is a function of the
  machine becomes its value);
* the FMU scripts register them as variables, in one loop (``fmu_src/_slave_base.py``,
  ``SsmmSlave.add_ports``), so the model descriptions are the ports;
* ``harness.scenarios.parameters(machine)`` takes the scenario keys and their checks (unit,
  range, choices) from the parameters among them; the SSP parameter sets and a run's provenance
  read the model descriptions.

No FMI and no machine file here: a machine is whatever object the declarations' default
functions are given (``ssmm_core.parsers.machine.Machine``: ``.params``, the file's tables, and
``.model``, its built Model).
"""
from __future__ import annotations

import dataclasses
import math
#: the FMI 2.0 types of a port (``Port.kind``)
KINDS = ("Real", "Integer", "Boolean", "String")
#: the causalities of a port
CAUSALITIES = ("input", "output", "parameter")


@dataclasses.dataclass(frozen=True)
class FromFile:
    """A default read from the machine file: ``[table] key``, else ``fallback`` (a value, or a
    function of the machine); a key without a fallback is required in every machine file."""

    table: str
    key: str
    fallback: object = None

    @property
    def required(self) -> bool:
        return self.fallback is None

    def __call__(self, machine):
        tables = machine.params if hasattr(machine, "params") else machine
        section = tables.get(self.table, {})
        if self.key in section or self.fallback is None:
            return section[self.key]
        return self.fallback(machine) if callable(self.fallback) else self.fallback


@dataclasses.dataclass(frozen=True)
class Port:
    """One variable of a component's FMU, declared once.

    * ``name``; ``causality``: "input", "output" or "parameter"; ``kind``: the FMI type
      (:data:`KINDS`); ``unit``: a Real's unit (a name of ``ssmm_core.engine.units``; "1" for
      a plain number; None for the other types); ``description``;
    * ``start``: the start value (a parameter's default): a value, or a function of the machine
      (:class:`FromFile` for a machine file's key), :meth:`evaluate` turns it into the value;
    * ``depends_on``: an output's inputs at the same instant (direct feedthrough; () for none);
    * the values it admits: ``lo``..``hi`` for a Real or an Integer (an end may be a function of
      the machine, a limit of its file, which :meth:`evaluate` turns into its value), ``open``
      naming the excluded ends ("lo", "hi", "both"); ``choices`` for a String that is one of a list; ``file`` for a
      String naming a file (checked to exist; "" for none). The scenarios check a parameter's,
      the FMUs refuse a set of an input or parameter outside them, and an output's is the range
      its values lie in (an angle's); the model descriptions write them (:func:`fmi_range`);
    * ``nominal``: a Real's typical magnitude (in ``unit``, > 0), for a tool's scaling of a
      state-like output (None: not stated; FMI's default is 1).
    """

    name: str
    causality: str = "parameter"
    unit: str | None = None
    description: str = ""
    kind: str = "Real"
    start: object = None
    depends_on: tuple = ()
    lo: float = -math.inf
    hi: float = math.inf
    open: str = ""
    choices: tuple = ()
    file: bool = False
    nominal: float | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"port {self.name!r}: kind must be one of {KINDS}, got {self.kind!r}")
        if self.causality not in CAUSALITIES:
            raise ValueError(f"port {self.name!r}: causality must be one of {CAUSALITIES}, got {self.causality!r}")
        if self.kind == "Real" and self.unit is None:
            object.__setattr__(self, "unit", "1")
        if self.nominal is not None and not (self.kind == "Real" and math.isfinite(self.nominal) and self.nominal > 0):
            raise ValueError(f"port {self.name!r}: a nominal is a finite positive number of a Real, got {self.nominal!r}")

    # -- the default -----------------------------------------------------------------------
    @property
    def key(self) -> str | None:
        """The machine file's key its default is read from (``[table] key``), or None."""
        return self.start.key if isinstance(self.start, FromFile) else None

    @property
    def fallback(self):
        """The default when the machine file has no :attr:`key` (None: the key is required)."""
        return self.start.fallback if isinstance(self.start, FromFile) else self.start

    def default(self, machine=None):
        """The start value for ``machine`` (a function of it evaluated; a Real as a float)."""
        value = self.start(machine) if callable(self.start) else self.start
        return float(value) if self.kind == "Real" and value is not None else value

    def evaluate(self, machine=None, **changes) -> "Port":
        """This port for ``machine``: its start the value (:meth:`default`), a range end that is a
        function of the machine (a limit of its file: :class:`FromFile`) its value; ``changes``
        replace fields."""
        ends = {k: float(getattr(self, k)(machine)) for k in ("lo", "hi") if callable(getattr(self, k))}
        return dataclasses.replace(self, start=self.default(machine), **{**ends, **changes})

    # -- the values it admits ----------------------------------------------------------------
    @property
    def check(self) -> str:
        """How a scenario's value is checked: "real", "int", "bool", "choice", "file" or "text"."""
        if self.kind == "String":
            return "choice" if self.choices else "file" if self.file else "text"
        return {"Real": "real", "Integer": "int", "Boolean": "bool"}[self.kind]

    def admits(self, value: float) -> bool:
        """Whether a number ``value`` lies in the range (the open ends excluded)."""
        lo_open, hi_open = self.open in ("lo", "both"), self.open in ("hi", "both")
        return (value > self.lo if lo_open else value >= self.lo) and (value < self.hi if hi_open else value <= self.hi)

    @property
    def ranged(self) -> bool:
        """Whether it is a Real or an Integer with a range (a finite end) (:func:`ranged`)."""
        return ranged(self)

    def fmi_range(self) -> tuple:
        """``(min, max, nominal)`` as a model description writes them (:func:`fmi_range`)."""
        return fmi_range(self)

    def set_bounds(self) -> tuple:
        """The closed float64 interval a set admits (:func:`set_bounds`)."""
        return set_bounds(self)

    def range_text(self) -> str:
        """The range in words: "> 0", "in [0, 1]" (the machine file's messages)."""
        lo = f"{'>' if self.open in ('lo', 'both') else '>='} {self.lo:g}"
        hi = f"{'<' if self.open in ('hi', 'both') else '<='} {self.hi:g}"
        return " and ".join(t for t, bound in ((lo, self.lo), (hi, self.hi)) if math.isfinite(bound)) or "finite"


def fmi_range(port: Port) -> tuple:
    """``(min, max, nominal)`` of ``port`` as a model description writes them (FMI 2.0 and 3.0
    attributes; None: not written). An infinite end is not written; an open end is written as
    its closed bound (min = 0 for "> 0": a model description has no strict bounds), and the FMU
    refuses the bound itself at the set (:meth:`Port.admits`). An Integer's bounds are ints and
    it has no nominal; a String or a Boolean has none of them."""
    if port.kind not in ("Real", "Integer"):
        return None, None, None
    number = int if port.kind == "Integer" else float
    lo, hi = (number(b) if math.isfinite(b) else None for b in (port.lo, port.hi))
    return lo, hi, port.nominal if port.kind == "Real" else None


def set_bounds(port: Port) -> tuple:
    """``(lo, hi)``: the closed float64 interval of the values a set of ``port`` admits, the same
    as :meth:`Port.admits` for every float64 (an open end moved to the next float64 inside: "> 0"
    is ">= 5e-324"), for a check without the open flags (the native loader's). NaN is in none."""
    lo_open, hi_open = port.open in ("lo", "both"), port.open in ("hi", "both")
    lo = math.nextafter(port.lo, math.inf) if lo_open else float(port.lo)
    hi = math.nextafter(port.hi, -math.inf) if hi_open else float(port.hi)
    return lo, hi


def ranged(port: Port) -> bool:
    """Whether ``port`` (a Real or an Integer) declares a range (a finite end)."""
    return port.kind in ("Real", "Integer") and (math.isfinite(port.lo) or math.isfinite(port.hi))


POSITIVE = dict(lo=0.0, open="lo")
NONNEG = dict(lo=0.0)


def parameter(name: str, unit: str | None, description: str, start=None, kind: str = "Real", **checks) -> Port:
    """A parameter port (``checks``: ``lo``, ``hi``, ``open``, ``choices``, ``file``)."""
    return Port(name, "parameter", unit, description, kind, start, **checks)


def evaluate(ports, machine=None) -> list:
    """Every port of ``ports`` for ``machine`` (:meth:`Port.evaluate`)."""
    return [p.evaluate(machine) for p in ports]


def table(ports) -> dict:
    """name -> (unit, start, description) of the Real parameters among evaluated ``ports``."""
    return {p.name: (p.unit, p.start, p.description) for p in ports if p.causality == "parameter" and p.kind == "Real"}


def tables(machine) -> dict:
    """The machine file's tables of ``machine`` (a Machine's ``params``, or the dict itself)."""
    return machine.params if hasattr(machine, "params") else machine

