"""Common base of the SSMM pythonfmu slaves: safe FMI calls, checked steps, full FMU state.

Bundled next to each FMU script in the FMU's ``resources`` folder (pythonfmu puts that folder
on ``sys.path``). What it guarantees for every SSMM FMU:

* No Python exception reaches pythonfmu's C++ wrapper (it would turn into fmi2Fatal and leave
  a dead instance): getters, setters, initialisation and steps catch and log an error (status
  fmi2Error) naming the variable. A failed ``do_step`` returns fmi2Discard: the state and the
  outputs of the previous step are kept. pythonfmu 0.7 has no non-fatal error status for the
  get/set calls, so those return fmi2OK after logging; a failed getter reads NaN.
* No call can crash or hang the host (docs/fmu-guide.md, "Calls refused"): a set of a parameter
  or input outside its port's range is refused (:meth:`SsmmSlave.range_problem`, fmi2Error, nothing
  set; the native loader checks a ranged input's fast-path set against the same range, an open
  end one float64 inside), and every parameter is checked again before
  :meth:`SsmmSlave.initialise` builds anything (:meth:`SsmmSlave.parameter_problem`: a host
  without the loader, whose sets cannot fail); a step longer than :meth:`SsmmSlave.max_step` (the FMUs
  that sub-step: :data:`SsmmSlave.MAX_INTERNAL_STEPS`), a step before initialisation or after
  terminate and a fixed parameter set once initialised are refused with one log line and, through
  the native loader (:meth:`SsmmSlave.refuse`), fmi2Error. The loader itself checks the instance,
  the FMI 2.0 state machine and the communication point before a call reaches Python.
* The Real (and Integer) variables live in one float64 buffer (:class:`Values`), which the FMU's native loader
  (``native/fmi2_loader.c``) reads and writes without entering Python: once the slave has
  registered it (:meth:`SsmmSlave.share_buffers`, at initialisation), an fmi2GetReal of values
  that are up to date and an fmi2SetReal of inputs cost a memory copy. An input declared
  ``marks_stale`` marks the ``lazy`` outputs out of date; those are recomputed by
  :meth:`SsmmSlave.update_outputs` in Python when first read. ``get_real`` / ``set_real``
  (pythonfmu's path, e.g. in a host without the loader) read and write the same buffer.
* ``canGetAndSetFMUstate`` / ``canSerializeFMUstate`` cover the whole internal state: the
  subclass's :meth:`internal_state` / :meth:`restore_internal_state` (JSON-able data; Python's
  float repr round-trips exactly, so a restored FMU continues bit-identically).
* The FMU's environment and its own bundled ``ssmm_core`` are set up before this module is
  imported (``_fmu_bundle``).
* The variables are the component's ports (``ssmm_core.components.ports.Port``: name,
  causality, FMI type, unit, start, dependencies), declared once in the component's module and
  registered here in one loop (:meth:`SsmmSlave.add_ports`; a script adds only what is its own:
  :meth:`SsmmSlave.port_options`), with their ranges and nominals (``Port.fmi_range``). Each variable declares its unit and, for an output, the
  inputs it depends on where it is registered (:meth:`SsmmSlave.add`); :meth:`SsmmSlave.to_xml`,
  which pythonfmu calls when it builds the FMU, writes them into modelDescription.xml
  (``_model_description``).
"""
from __future__ import annotations

import ctypes
import json
import math
import weakref
from collections.abc import MutableMapping
from pathlib import Path

import numpy as np

from pythonfmu import (Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer,
                       Real, String)
from pythonfmu.enums import Fmi2Status

_INTERNAL = "__ssmm_internal_state__"
#: the mode bits of the native loader's table, per value reference (``fmi2_loader.c``: FAST_*)
FAST_GET, FAST_SET, FAST_MARKS_STALE, FAST_LAZY, FAST_RANGED = 1, 2, 4, 8, 16


_LOADERS: dict = {}  # FMU binary path -> its ctypes handle (one dlopen a process, not one an instance)


class Values(MutableMapping):
    """The variables' values by name. The Real and Integer ones live in ``reals`` (one float64
    slot each, in the order they were declared, an Integer exactly as long as |value| < 2**53;
    a list while variables are declared, a numpy array from :meth:`freeze` on, so that its
    address stays fixed for the native loader and compiled code); the others in a dict.
    ``slot[name]`` is a variable's index in ``reals``."""

    def __init__(self):
        self.slot: dict = {}
        self.reals = []
        self._integers: set = set()
        self._other: dict = {}

    def declare(self, name, value, kind):
        """Declare a variable of ``kind`` "real", "integer" or "other" with its start value."""
        if name in self.slot or name in self._other:
            raise ValueError(f"variable {name!r} is declared twice")
        if kind == "other":
            self._other[name] = value
            return
        if isinstance(self.reals, np.ndarray):
            raise RuntimeError(f"variable {name!r} declared after the buffer was shared")
        self.slot[name] = len(self.reals)
        self.reals.append(float(value))
        if kind == "integer":
            self._integers.add(name)

    def freeze(self):
        """Make ``reals`` a numpy array (idempotent); no Real can be declared afterwards."""
        if not isinstance(self.reals, np.ndarray):
            self.reals = np.array(self.reals, dtype=np.float64)
        return self.reals

    def view(self, names):
        """The slice of ``reals`` (a numpy view, after :meth:`freeze`) holding the Reals
        ``names``, which must have been declared one after the other."""
        slots = [self.slot[n] for n in names]
        if slots != list(range(slots[0], slots[0] + len(slots))):
            raise ValueError(f"variables {list(names)} are not declared one after the other")
        return self.freeze()[slots[0]:slots[0] + len(slots)]

    def __getitem__(self, name):
        slot = self.slot.get(name)
        if slot is None:
            return self._other[name]
        return int(self.reals[slot]) if name in self._integers else float(self.reals[slot])

    def __setitem__(self, name, value):
        slot = self.slot.get(name)
        if slot is None:
            self._other[name] = value
        else:
            self.reals[slot] = float(value)

    def __delitem__(self, name):
        raise TypeError("variables cannot be removed")

    def __iter__(self):
        yield from self.slot
        yield from self._other

    def __len__(self):
        return len(self.slot) + len(self._other)


class SsmmSlave(Fmi2Slave):
    """Base class: variables live in ``self.values`` (:class:`Values`, name -> value); subclasses
    register them with :meth:`add`, implement :meth:`initialise`, :meth:`step` and, if they have
    ``lazy`` outputs, :meth:`update_outputs`, and expose their internal state through
    :meth:`internal_state` / :meth:`restore_internal_state`."""

    #: capability flags beyond pythonfmu's defaults (``harness.fmu.build`` passes them to pythonfmu)
    FMI_OPTIONS = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}
    #: this FMU's ``ssmm_core.engine.units`` (the unit registry), set by ``_fmu_bundle.Bundle.slave_base``
    UNITS = None
    #: which Python, packages and compiled code this FMU runs with, and why (``_fmu_bundle``)
    ENVIRONMENT_NOTES: tuple = ()
    _notes_logged = False
    # model-description attributes pythonfmu's to_xml reads from the class
    author = "SSMM co-simulation developers"
    license = "BSD-3-Clause"
    copyright = "Copyright (c) SSMM co-simulation developers"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)
    #: the most internal steps one fmi2DoStep may take (the FMUs that sub-step: :meth:`max_step`).
    #: The plant takes 2-11 us an internal step here, so a call lasts at most about a second; a
    #: step of h = 1e6 s at 1 ms (1e9 internal steps, hours) is refused instead of blocking the host
    MAX_INTERNAL_STEPS = 100_000

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.values = Values()
        self._declared: dict = {}  # name -> (unit, depends_on, initial_depends_on), for to_xml
        self.failure: str | None = None  # set when initialisation failed: steps are refused
        self._modes: dict = {}  # value reference of a Real -> (slot, FAST_* bits)
        self._setters: dict = {}  # value reference of a settable Real -> (slot, on_set or None)
        self._lazy_vrs: set = set()  # value references of the outputs update_outputs computes
        self._stale = np.ones(1, dtype=np.int32)  # [0] nonzero: the lazy outputs are out of date
        self._read_plans: dict = {}
        self._shared = None  # the arrays registered with the native loader, kept alive
        self._native = None  # the compiled model registered with it, kept alive
        self._parameter_ports: list = []  # the parameter ports (add_ports): their ranges, checked
        self._ranges: dict = {}  # value reference of a settable Real or Integer with a range -> its port
        self._bounds: dict = {}  # name -> (min, max, nominal) of the model description (Port.fmi_range)
        self._fixed: dict = {}  # value reference of a fixed parameter -> its name
        self._initialised = self._terminated = False  # fmi2ExitInitializationMode, fmi2Terminate called
        if self.ENVIRONMENT_NOTES and not SsmmSlave._notes_logged:
            # once a process, in one message: pythonfmu 0.7 passes on only the first message of
            # __init__, and keeps every message's text alive (a leak at each instantiation)
            SsmmSlave._notes_logged = True
            self.log("; ".join(self.ENVIRONMENT_NOTES))

    # -- variables ---------------------------------------------------------------------------
    _KINDS = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
    _CAUSALITIES = {"input": Fmi2Causality.input, "output": Fmi2Causality.output,
                    "parameter": Fmi2Causality.parameter}

    def add_ports(self, ports):
        """Register every port of ``ports`` (``ssmm_core.components.ports.Port``, evaluated for
        the machine) as a variable, in their order: name, causality, description, start, FMI type,
        unit (Reals) and, for an output, ``depends_on``; :meth:`port_options` adds what the FMU
        does with each (``lazy``, ``marks_stale``, ``initial_depends_on``, ``on_set``). Returns
        the ports."""
        self._parameter_ports += [p for p in ports if p.causality == "parameter"]
        for port in ports:
            options = {"unit": port.unit if port.kind == "Real" else None}
            if port.causality == "output":
                options["depends_on"] = list(port.depends_on)
            options.update(self.port_options(port))
            vr = self.add(port.name, self._CAUSALITIES[port.causality], port.description,
                          0.0 if port.start is None else port.start, self._KINDS[port.kind], **options)
            self._add_range(vr, port)
        return ports

    def _add_range(self, vr, port):
        """Record ``port``'s range: for the model description (:meth:`to_xml`) and, for a settable
        variable that has one, for the checks at each set (:meth:`range_problem`; an input's also in
        the native loader's table: ``FAST_RANGED``)."""
        self._bounds[port.name] = port.fmi_range()
        if not port.ranged or port.causality == "output":
            return
        self._ranges[vr] = port
        if vr in self._modes:
            slot, mode = self._modes[vr]
            self._modes[vr] = (slot, mode | FAST_RANGED)

    def range_problem(self, call, vrs, values):
        """The message refusing ``call`` (fmi2SetReal, fmi2SetInteger) if a value is outside the range
        of its variable (``Port.admits``: open ends excluded, NaN in no range), else None."""
        if not self._ranges:
            return None
        try:
            pairs = [(self._ranges.get(vr), value) for vr, value in zip(vrs, values)]
        except TypeError:  # not value references: the checked path names the problem
            return None
        for port, value in pairs:
            if port is not None and not port.admits(value):
                return (f"{call} refused: '{port.name}' must be {port.range_text()}, got {value!r} "
                        "(the range of its modelDescription.xml min/max); nothing set")
        return None

    def port_options(self, port) -> dict:
        """This FMU's options of :meth:`add` for ``port`` beyond its declaration (none by default)."""
        return {}

    def add(self, name, causality, description, start=0.0, kind=Real, variability=None, on_set=None,
            lazy=False, marks_stale=False, unit=None, depends_on=None, initial_depends_on=None):
        """Register a variable stored in ``self.values[name]`` and return its value reference.

        ``lazy`` (an output): computed by :meth:`update_outputs` when read while out of date;
        ``marks_stale`` (an input): setting it puts the lazy outputs out of date (e.g. an output
        with direct feedthrough); ``on_set()`` runs after each set through Python (such an input
        is set through Python only).

        For the model description: ``unit`` (every Real; a name of ``ssmm_core.engine.units``),
        ``depends_on`` (every output: the inputs it depends on at the same instant, [] for
        none) and ``initial_depends_on`` (an initial unknown: the inputs and parameters its
        initial value depends on; None: all of them)."""
        self._declared[name] = (unit, None if depends_on is None else tuple(depends_on),
                                None if initial_depends_on is None else tuple(initial_depends_on))
        self.values.declare(name, start, {Real: "real", Integer: "integer"}.get(kind, "other"))
        if variability is None:
            variability = {Fmi2Causality.parameter: Fmi2Variability.fixed}.get(
                causality, Fmi2Variability.continuous if kind is Real else Fmi2Variability.discrete)
        setter = None if causality == Fmi2Causality.output else self._setter(name, kind, on_set, marks_stale)
        values = self.values  # the getters and setters hold no reference to self (see _setter)
        getter = self._lazy_getter(name) if lazy else (lambda: values[name])
        var = kind(name, causality=causality, variability=variability, description=description,
                   getter=getter, setter=setter)
        self.register_variable(var, nested=False)
        vr = var.value_reference
        if variability == Fmi2Variability.fixed:
            self._fixed[vr] = name
        if lazy:
            self._lazy_vrs.add(vr)
        if kind is Real:
            slot = self.values.slot[name]
            mode = FAST_GET | (FAST_LAZY if lazy else 0) | (FAST_MARKS_STALE if marks_stale else 0)
            if causality == Fmi2Causality.input and on_set is None:
                mode |= FAST_SET  # parameters go through Python (checked at initialisation)
            self._modes[vr] = (slot, mode)
            if setter is not None:
                self._setters[vr] = (slot, on_set, marks_stale)
        return vr

    def _lazy_getter(self, name):
        slave = weakref.ref(self)

        def get():
            slave().refresh()
            return slave().values[name]
        return get

    def _loader(self):
        """This instance's FMU binary (binaries/linux64/<model>.so beside its resources folder:
        already loaded by the host, so ctypes gets the same library), or None (no FMU, or
        another platform). Per instance: FMUs in one process share this module."""
        if self.resources is None:
            return None
        path = str(Path(self.resources).parent / "binaries" / "linux64" / f"{type(self).__name__}.so")
        if path not in _LOADERS:
            try:
                _LOADERS[path] = ctypes.CDLL(path) if Path(path).is_file() else None
            except OSError:
                _LOADERS[path] = None
        return _LOADERS[path]

    def share_buffers(self):
        """Register the Real buffer with the native loader (its fast path; a no-op without a
        loader or outside a loader's call that accepts it). Called at initialisation, when every
        variable is declared."""
        reals = self.values.freeze()
        if self._shared is not None or self._loader() is None:
            return
        n_vr = max(self._modes, default=-1) + 1
        slot = np.full(n_vr, -1, dtype=np.int32)
        mode = np.zeros(n_vr, dtype=np.uint8)
        for vr, (s, m) in self._modes.items():
            slot[vr], mode[vr] = s, m
        try:
            register = self._loader().ssmm_fast_register
        except AttributeError:
            return  # an FMU without the loader's fast path: pythonfmu's path only
        register.restype = ctypes.c_int
        register.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_size_t]
        ranges = self._range_table(n_vr, mode)
        if register(reals.ctypes.data, slot.ctypes.data, mode.ctypes.data, self._stale.ctypes.data, n_vr):
            self._shared = (reals, slot, mode, self._stale, ranges)
            if ranges is not None:
                self._loader().ssmm_fast_ranges(ranges[0].ctypes.data_as(ctypes.c_void_p),
                                                ranges[1].ctypes.data_as(ctypes.c_void_p))

    def _range_table(self, n_vr, mode):
        """``(lo, hi)``: float64 arrays by value reference of the closed ranges the native loader
        checks a FAST_RANGED input's set against (an open end one float64 inside: ``v > 0`` is
        ``v >= 5e-324``, so the check is the same as ``Port.admits``); None if no input has one.
        A loader without ``ssmm_fast_ranges`` gets those inputs out of its fast path instead."""
        ranged = [vr for vr in self._ranges if vr < n_vr and mode[vr] & FAST_RANGED]
        if not ranged:
            return None
        if not hasattr(self._loader(), "ssmm_fast_ranges"):
            mode[ranged] &= ~np.uint8(FAST_SET | FAST_RANGED)
            return None
        lo, hi = np.full(n_vr, -np.inf), np.full(n_vr, np.inf)
        for vr in ranged:
            lo[vr], hi[vr] = self._ranges[vr].set_bounds()
        return lo, hi

    def _loader_function(self, name, restype, argtypes):
        """The native loader's function ``name`` (ctypes, typed), or None (no loader, or one
        without it)."""
        loader = self._loader()
        function = getattr(loader, name, None) if loader is not None else None
        if function is not None:
            function.restype, function.argtypes = restype, argtypes
        return function

    def refuse(self, message):
        """Log ``message`` (one line) and make the FMI call being served return fmi2Error (through
        the native loader's ``ssmm_refuse``: pythonfmu 0.7 has no non-fatal error status; without
        the loader the call returns what pythonfmu returns: fmi2OK for a set, fmi2Discard for a step)."""
        self.error(message)
        refuse = self._loader_function("ssmm_refuse", None, [])
        if refuse is not None:
            refuse()

    def max_step(self):
        """``(seconds, why)``: the longest communication step one fmi2DoStep may take and where
        that bound comes from, or None (no bound: a step costs the same whatever its length).
        Read once initialised."""
        return None

    def internal_step_bound(self, internal_step: float):
        """:meth:`max_step` of an FMU that takes internal steps of ``internal_step`` s:
        :data:`MAX_INTERNAL_STEPS` of them."""
        return (self.MAX_INTERNAL_STEPS * internal_step,
                f"{self.MAX_INTERNAL_STEPS} internal steps of internal_step = {internal_step:g} s")

    def share_step_bound(self):
        """Give :meth:`max_step` to the native loader, which refuses longer steps before they
        reach Python or the compiled step (a no-op without the loader)."""
        bound = self.max_step()
        publish = self._loader_function("ssmm_step_bound", ctypes.c_int, [ctypes.c_double, ctypes.c_char_p])
        if bound is not None and publish is not None:
            publish(bound[0], bound[1].encode("utf-8"))

    def parameter_problem(self):
        """The first numeric parameter whose value its port does not admit, as a message naming
        it, or None: a Real or Integer finite and in the port's range (``Port.lo`` .. ``hi``).
        Checked before :meth:`initialise` builds anything (contact_points_per_wheel = 2**31 - 1
        would allocate 22 GB); the Strings' choices are the component's to check (they size nothing)."""
        for port in self._parameter_ports:
            value = self.values[port.name]
            if port.kind in ("Real", "Integer") and not (math.isfinite(value) and port.admits(value)):
                return f"parameter '{port.name}' must be {port.range_text()}, got {value!r}"
        return None

    def native_model(self):
        """``(step, refresh, ctx)``: compiled code the native loader may run instead of Python
        (``ssmm_core.components.native_step``): the addresses of a numba cfunc for fmi2DoStep and of one
        that recomputes the lazy outputs (0: none) and the int64 context array both take, which
        the subclass keeps alive and up to date; or None (every call through Python)."""
        return None

    def share_native_model(self):
        """Register :meth:`native_model` with the native loader (after a successful
        initialisation; a no-op without the loader's fast path)."""
        model = self.native_model() if self._shared is not None else None
        if model is None:
            return
        step, refresh, ctx = model
        register = self._loader().ssmm_native_register
        register.restype = ctypes.c_int
        register.argtypes = [ctypes.c_void_p] * 3
        if register(step or None, refresh or None, ctx.ctypes.data):
            self._native = model

    @property
    def stale(self) -> bool:
        """Whether the lazy outputs are out of date."""
        return bool(self._stale[0])

    def mark_stale(self):
        self._stale[0] = 1

    def refresh(self):
        """Bring the lazy outputs up to date (:meth:`update_outputs`) if they are out of date."""
        if self._stale[0]:
            self.update_outputs()
            self._stale[0] = 0

    def update_outputs(self):
        """Compute the lazy outputs into ``self.values`` (subclasses that declare some)."""

    def to_xml(self, model_options=None):
        """pythonfmu's model description completed from the declarations of :meth:`add` (units,
        unit definitions, output and initial dependencies) and the FMU manifest (version,
        generation tool); DescriptionError names every incomplete variable."""
        import _model_description as md  # only when building: never imported by a running FMU

        if self.UNITS is None:
            raise md.DescriptionError(f"{type(self).__name__}: no unit registry (SsmmSlave.UNITS is "
                                      "set by _fmu_bundle.Bundle.slave_base)")
        root = super().to_xml({**self.FMI_OPTIONS, **(model_options or {})})
        return md.complete(root, self._declared, md.unit_definitions(self.UNITS),
                           md.manifest(self.resources), self._bounds)

    def _setter(self, name, kind, on_set, marks_stale):
        """A variable's setter. It holds no strong reference to the slave (nor do the getters):
        the variables the slave holds would otherwise make a reference cycle, and an instance
        would be freed only by Python's cyclic collector, long after fmi2FreeInstance (a host
        that re-instantiates would pile up instances)."""
        convert = {Real: float, Integer: int, Boolean: bool, String: str}[kind]
        values, stale = self.values, self._stale
        on_set = weakref.WeakMethod(on_set) if getattr(on_set, "__self__", None) is self else (
            on_set and (lambda f=on_set: f))

        def set_(value):
            values[name] = convert(value)
            if marks_stale:
                stale[0] = 1
            if on_set:
                on_set()()
        return set_

    def error(self, message):
        self.log(f"{self.instance_name}: {message}", Fmi2Status.error)

    def _guard(self, what, call, fallback):
        try:
            return call()
        except Exception as exc:  # noqa: BLE001 - nothing may reach the C++ wrapper
            self.error(f"{what}: {exc}")
            return fallback

    def get_real(self, vrs):
        try:
            key = tuple(vrs)
            plan = self._read_plans.get(key)
            if plan is None:
                plan = (np.array([self._modes[vr][0] for vr in vrs], dtype=np.intp),
                        not self._lazy_vrs.isdisjoint(vrs))
                if len(self._read_plans) < 64:  # a master asks for the same few lists every step
                    self._read_plans[key] = plan
            slots, lazy = plan
            if lazy and self._stale[0]:
                self._guard("computing the outputs", self.refresh, None)
            return np.asarray(self.values.reals)[slots].tolist()
        except Exception:  # noqa: BLE001 - the checked path below names the problem
            return self._guard("get_real", lambda: super(SsmmSlave, self).get_real(vrs), [math.nan] * len(vrs))

    def get_integer(self, vrs):
        if not self._lazy_vrs.isdisjoint(vrs):
            self._guard("computing the outputs", self.refresh, None)
        return self._guard("get_integer", lambda: super(SsmmSlave, self).get_integer(vrs), [0] * len(vrs))

    def get_boolean(self, vrs):
        return self._guard("get_boolean", lambda: super(SsmmSlave, self).get_boolean(vrs), [False] * len(vrs))

    def get_string(self, vrs):
        return self._guard("get_string", lambda: super(SsmmSlave, self).get_string(vrs), [""] * len(vrs))

    def _fixed_set(self, vrs, call) -> bool:
        """Refuse (True) a set of fixed parameters once initialised (FMI 2.0: a fixed parameter is
        set before fmi2ExitInitializationMode); nothing is set then."""
        if not self._initialised:
            return False
        try:
            names = [self._fixed[vr] for vr in vrs if vr in self._fixed]
        except TypeError:  # not value references: the checked path names the problem
            return False
        if names:
            self.refuse(f"{call} refused: {', '.join(map(repr, names))} {'is a' if len(names) == 1 else 'are'} "
                        f"fixed parameter{'s' * (len(names) > 1)}, set before fmi2ExitInitializationMode "
                        "(fmi2Reset starts over); nothing set")
        return bool(names)

    def set_real(self, vrs, values):
        if self._fixed_set(vrs, "fmi2SetReal"):
            return
        problem = self.range_problem("fmi2SetReal", vrs, values)
        if problem:
            self.refuse(problem)
            return
        try:
            targets = [self._setters[vr] for vr in vrs]
        except (KeyError, TypeError):  # not a settable Real: the checked path names it
            self._guard("set_real", lambda: super(SsmmSlave, self).set_real(vrs, values), None)
            return
        reals = self.values.reals
        callbacks = []  # each on_set once, after all the values are in (e.g. a PID's angle and rate)
        for (slot, on_set, marks_stale), value in zip(targets, values):
            reals[slot] = float(value)
            if marks_stale:
                self._stale[0] = 1
            if on_set is not None and on_set not in callbacks:
                callbacks.append(on_set)
        for on_set in callbacks:
            self._guard("set_real", on_set, None)

    def set_integer(self, vrs, values):
        if self._fixed_set(vrs, "fmi2SetInteger"):
            return
        problem = self.range_problem("fmi2SetInteger", vrs, values)  # before anything is sized from it
        if problem:
            self.refuse(problem)
            return
        self._guard("set_integer", lambda: super(SsmmSlave, self).set_integer(vrs, values), None)

    def set_boolean(self, vrs, values):
        if self._fixed_set(vrs, "fmi2SetBoolean"):
            return
        self._guard("set_boolean", lambda: super(SsmmSlave, self).set_boolean(vrs, values), None)

    def set_string(self, vrs, values):
        if self._fixed_set(vrs, "fmi2SetString"):
            return
        self._guard("set_string", lambda: super(SsmmSlave, self).set_string(vrs, values), None)

    def finite_inputs(self, names):
        """The message naming the first non-finite variable among ``names``, or None."""
        for name in names:
            value = self.values[name]
            if not math.isfinite(value):
                return f"input '{name}' is not finite ({value!r})"
        return None

    # -- life cycle --------------------------------------------------------------------------
    def enter_initialization_mode(self):
        self._guard("sharing the variables with the native loader", self.share_buffers, None)

    def exit_initialization_mode(self):
        self._guard("sharing the variables with the native loader", self.share_buffers, None)
        self._initialised = True
        try:
            problem = self.parameter_problem()  # before anything is built from the parameters
            if problem:
                raise ValueError(problem)
            self.initialise()
            self.failure = None
            self._guard("sharing the compiled model with the native loader", self.share_native_model, None)
            self._guard("sharing the step bound with the native loader", self.share_step_bound, None)
        except Exception as exc:  # noqa: BLE001
            self.failure = f"initialisation failed: {exc}"
            self.error(f"{self.failure}; every step will be refused until the FMU is reset")

    def do_step(self, current_time, step_size):
        try:
            if self._terminated or not self._initialised:  # the native loader refuses these first
                self.refuse(f"do_step(t={current_time!r}) refused: the instance is "
                            f"{'terminated' if self._terminated else 'not initialised'}; FMI 2.0 allows "
                            "fmi2DoStep between fmi2ExitInitializationMode and fmi2Terminate")
                return False
            if self.failure:
                self.error(f"do_step(t={current_time!r}) refused: {self.failure}")
                return False
            if not (math.isfinite(step_size) and step_size > 0):
                self.error(f"do_step(t={current_time!r}): communication step size must be positive "
                           f"and finite, got {step_size!r}; step discarded, state kept")
                return False
            bound = self.max_step()
            if bound is not None and step_size > bound[0]:
                self.refuse(f"do_step(t={current_time!r}, h={step_size!r}) refused: a communication step of "
                            f"this FMU is at most {bound[0]:g} s ({bound[1]}); take shorter steps")
                return False
            problem = self.step(current_time, step_size)
            if problem:
                self.error(f"do_step(t={current_time!r}): {problem}; step discarded, state kept")
                return False
            return True
        except Exception as exc:  # noqa: BLE001 - one line: the host's log is no debugger
            self.error(f"do_step(t={current_time!r}) failed: {type(exc).__name__}: {exc}; step discarded")
            return False

    def terminate(self):
        self._terminated = True
        self._guard("terminate", self.release, None)

    def release(self):
        """Drop large internal objects at fmi2Terminate (the instance itself may be kept alive
        by reference cycles until the host's interpreter shuts down)."""

    def initialise(self):
        """Build the internal state from the parameters (raise ValueError naming a bad one)."""

    def step(self, current_time, step_size):
        """Advance; return None on success or a message naming the offending variable."""
        raise NotImplementedError

    def internal_state(self):
        """JSON-able internal state beyond the variables."""
        return None

    def restore_internal_state(self, state):
        pass

    # -- FMU state ---------------------------------------------------------------------------
    def _get_fmu_state(self):
        self._guard("refresh before saving the FMU state", self.refresh, None)
        return self._guard("get FMU state", lambda: {
            "values": dict(self.values), "stale": self.stale, "failure": self.failure, "time": self._loader_time(),
            _INTERNAL: self.internal_state()}, {})

    def _loader_time(self):
        """The FMU's current time as the native loader keeps it (s), or None (no loader)."""
        time = self._loader_function("ssmm_time", ctypes.c_double, [])
        t = time() if time is not None else math.nan
        return t if math.isfinite(t) else None

    def _set_fmu_state(self, state):
        def restore():
            values = state["values"]
            missing = set(self.values) - set(values)
            if missing:
                raise ValueError(f"state lacks variables {sorted(missing)}")
            old = dict(self.values)
            self.values.update(values)  # first: restore_internal_state may rebuild from parameters
            try:
                self.restore_internal_state(state[_INTERNAL])
            except Exception:
                self.values.update(old)
                raise
            self.failure = state["failure"]
            self._stale[0] = state.get("stale", True)
            set_time = self._loader_function("ssmm_set_time", ctypes.c_int, [ctypes.c_double])
            if set_time is not None and state.get("time") is not None:
                set_time(state["time"])  # the next step starts at the state's time
        self._guard("set FMU state (state unchanged)", restore, None)

    @staticmethod
    def _fmu_state_to_bytes(state):
        return json.dumps(state).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(state):
        return json.loads(state.decode("utf-8"))
