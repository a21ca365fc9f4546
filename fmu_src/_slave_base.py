"""Common base of the SSMM pythonfmu slaves: safe FMI calls, checked steps, full FMU state.

Bundled next to each FMU script in the FMU's ``resources`` folder (pythonfmu puts that folder
on ``sys.path``). What it guarantees for every SSMM FMU:

* No Python exception reaches pythonfmu's C++ wrapper (it would turn into fmi2Fatal and leave
  a dead instance): getters, setters, initialisation and steps catch and log an error (status
  fmi2Error) naming the variable. A failed ``do_step`` returns fmi2Discard: the state and the
  outputs of the previous step are kept. pythonfmu 0.7 has no non-fatal error status for the
  get/set calls, so those return fmi2OK after logging; a failed getter reads NaN.
* ``get_real`` / ``set_real`` take a fast path (a read plan per list of value references, one
  dict lookup per value) and run each ``on_set`` hook once per call, after all its values are in.
* ``canGetAndSetFMUstate`` / ``canSerializeFMUstate`` cover the whole internal state: the
  subclass's :meth:`internal_state` / :meth:`restore_internal_state` (JSON-able data; Python's
  float repr round-trips exactly, so a restored FMU continues bit-identically).
* The FMU's environment and its own bundled ``ssmm_core`` are set up before this module is
  imported (``_fmu_bundle``).
* Each variable declares its unit and, for an output, the inputs it depends on where it is
  registered (:meth:`SsmmSlave.add`); :meth:`SsmmSlave.to_xml`, which pythonfmu calls when it
  builds the FMU, writes them into modelDescription.xml (``_model_description``).
"""
from __future__ import annotations

import json
import math
import traceback

from pythonfmu import (Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer,
                       Real, String)
from pythonfmu.enums import Fmi2Status

_INTERNAL = "__ssmm_internal_state__"


class SsmmSlave(Fmi2Slave):
    """Base class: variables live in ``self.values`` (name -> value); subclasses register them
    with :meth:`add`, implement :meth:`initialise` and :meth:`step`, and expose their internal
    state through :meth:`internal_state` / :meth:`restore_internal_state`."""

    #: capability flags beyond pythonfmu's defaults (``harness.fmu.build`` passes them to pythonfmu)
    FMI_OPTIONS = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}
    #: this FMU's ``ssmm_core.units`` (the unit registry), set by ``_fmu_bundle.Bundle.slave_base``
    UNITS = None
    # model-description attributes pythonfmu's to_xml reads from the class
    author = "SSMM co-simulation developers"
    license = "BSD-3-Clause"
    copyright = "Copyright (c) SSMM co-simulation developers"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.values: dict = {}
        self._declared: dict = {}  # name -> (unit, depends_on, initial_depends_on), for to_xml
        self.failure: str | None = None  # set when initialisation failed: steps are refused
        # fast paths of get_real / set_real (called every communication step): value reference
        # -> the name in self.values (plain variables) or the getter, and -> (name, on_set) for
        # the settable Real variables; read plans per list of references asked for
        self._real_getters: dict = {}
        self._real_setters: dict = {}
        self._read_plans: dict = {}

    # -- variables ---------------------------------------------------------------------------
    def add(self, name, causality, description, start=0.0, kind=Real, variability=None, on_set=None,
            getter=None, unit=None, depends_on=None, initial_depends_on=None):
        """Register a variable stored in ``self.values[name]`` and return its value reference;
        ``on_set()`` runs after each set (e.g. to mark an output with direct feedthrough out of
        date); ``getter`` replaces the plain read of ``self.values[name]`` (e.g. an output
        computed only when asked for).

        For the model description: ``unit`` (every Real; a name of ``ssmm_core.units``),
        ``depends_on`` (every output: the inputs it depends on at the same instant, [] for
        none) and ``initial_depends_on`` (an initial unknown: the inputs and parameters its
        initial value depends on; None: all of them)."""
        self._declared[name] = (unit, None if depends_on is None else tuple(depends_on),
                                None if initial_depends_on is None else tuple(initial_depends_on))
        self.values[name] = start
        if variability is None:
            variability = {Fmi2Causality.parameter: Fmi2Variability.fixed}.get(
                causality, Fmi2Variability.continuous if kind is Real else Fmi2Variability.discrete)
        setter = None if causality == Fmi2Causality.output else self._setter(name, kind, on_set)
        read = getter or name  # a plain variable is read from self.values by name
        var = kind(name, causality=causality, variability=variability, description=description,
                   getter=getter or (lambda: self.values[name]), setter=setter)
        self.register_variable(var, nested=False)
        if kind is Real:
            self._real_getters[var.value_reference] = read
            if setter is not None:
                self._real_setters[var.value_reference] = (name, on_set)
        return var.value_reference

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
                           md.manifest(self.resources))

    def _setter(self, name, kind, on_set):
        convert = {Real: float, Integer: int, Boolean: bool, String: str}[kind]

        def set_(value):
            self.values[name] = convert(value)
            if on_set:
                on_set()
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
                plan = [self._real_getters[vr] for vr in vrs]
                if len(self._read_plans) < 64:  # a master asks for the same few lists every step
                    self._read_plans[key] = plan
            values = self.values
            return [values[r] if r.__class__ is str else float(r()) for r in plan]  # stored as floats
        except Exception:  # noqa: BLE001 - the checked path below names the problem
            return self._guard("get_real", lambda: super(SsmmSlave, self).get_real(vrs), [math.nan] * len(vrs))

    def get_integer(self, vrs):
        return self._guard("get_integer", lambda: super(SsmmSlave, self).get_integer(vrs), [0] * len(vrs))

    def get_boolean(self, vrs):
        return self._guard("get_boolean", lambda: super(SsmmSlave, self).get_boolean(vrs), [False] * len(vrs))

    def get_string(self, vrs):
        return self._guard("get_string", lambda: super(SsmmSlave, self).get_string(vrs), [""] * len(vrs))

    def set_real(self, vrs, values):
        try:
            targets = [self._real_setters[vr] for vr in vrs]
        except (KeyError, TypeError):  # not a settable Real: the checked path names it
            self._guard("set_real", lambda: super(SsmmSlave, self).set_real(vrs, values), None)
            return
        callbacks = []  # each on_set once, after all the values are in (e.g. a PID's angle and rate)
        for (name, on_set), value in zip(targets, values):
            self.values[name] = float(value)
            if on_set is not None and on_set not in callbacks:
                callbacks.append(on_set)
        for on_set in callbacks:
            self._guard("set_real", on_set, None)

    def set_integer(self, vrs, values):
        self._guard("set_integer", lambda: super(SsmmSlave, self).set_integer(vrs, values), None)

    def set_boolean(self, vrs, values):
        self._guard("set_boolean", lambda: super(SsmmSlave, self).set_boolean(vrs, values), None)

    def set_string(self, vrs, values):
        self._guard("set_string", lambda: super(SsmmSlave, self).set_string(vrs, values), None)

    def finite_inputs(self, names):
        """The message naming the first non-finite variable among ``names``, or None."""
        for name in names:
            value = self.values[name]
            if not math.isfinite(value):
                return f"input '{name}' is not finite ({value!r})"
        return None

    # -- life cycle --------------------------------------------------------------------------
    def exit_initialization_mode(self):
        try:
            self.initialise()
            self.failure = None
        except Exception as exc:  # noqa: BLE001
            self.failure = f"initialisation failed: {exc}"
            self.error(f"{self.failure}; every step will be refused until the FMU is reset")

    def do_step(self, current_time, step_size):
        try:
            if self.failure:
                self.error(f"do_step(t={current_time!r}) refused: {self.failure}")
                return False
            if not (math.isfinite(step_size) and step_size > 0):
                self.error(f"do_step(t={current_time!r}): communication step size must be positive "
                           f"and finite, got {step_size!r}; step discarded, state kept")
                return False
            problem = self.step(current_time, step_size)
            if problem:
                self.error(f"do_step(t={current_time!r}): {problem}; step discarded, state kept")
                return False
            return True
        except Exception as exc:  # noqa: BLE001
            self.error(f"do_step(t={current_time!r}) failed: {exc}\n{traceback.format_exc()}")
            return False

    def terminate(self):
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
    def refresh(self):
        """Bring ``self.values`` up to date (outputs computed lazily) before a state is saved."""

    def _get_fmu_state(self):
        self._guard("refresh before saving the FMU state", self.refresh, None)
        return self._guard("get FMU state", lambda: {
            "values": dict(self.values), "failure": self.failure, _INTERNAL: self.internal_state()}, {})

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
        self._guard("set FMU state (state unchanged)", restore, None)

    @staticmethod
    def _fmu_state_to_bytes(state):
        return json.dumps(state).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(state):
        return json.loads(state.decode("utf-8"))
