"""The drivetrain models' declarations (:class:`DriveModel`, :func:`register`, :data:`MODELS`) and
what is derived from them: a machine's drivetrain FMU ports and parameters, the machine file's
``[drivetrain]`` keys, and a drivetrain from FMU parameter values."""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

from numba import cfunc

from ..cabi import STEP_SIGNATURE
from ..ports import NONNEG, POSITIVE, FromFile, Port, tables
from .common import DEFAULT_MODEL, JIT, JOYSTICK, JOYSTICK_RANGES


# -- the models' declarations ------------------------------------------------------------------
def Parameter(unit, description, lo=-math.inf, hi=math.inf, open="", key=None, fallback=None) -> Port:
    """A drivetrain FMU parameter (a :class:`~ssmm_core.components.ports.Port`, named by its
    model's ``parameters`` key): its unit, description and range (``lo``..``hi``; ``open``
    names the excluded ends, "lo", "hi" or "both"; an end may be a function of the machine, as
    :data:`WITHIN_T_MAX`). Its default is the machine file's
    ``[drivetrain] key``, else ``fallback``: a number or a function of the machine (a key
    without a fallback is required)."""
    start = fallback if key is None else FromFile("drivetrain", key, fallback)
    return Port("", "parameter", unit, description, "Real", start, lo=lo, hi=hi, open=open)


@dataclasses.dataclass(frozen=True)
class DriveModel:
    """A drivetrain model, declared once (:func:`register`): the machine file's ``[drivetrain]
    model = name`` selects it.

    * ``parameters``: its FMU parameters, name -> :class:`Parameter` (a port); ``per_wheel``: those of
      one per wheel, ``name[k]`` for wheel k = 1..n, whose description's ``{wheel}`` is the
      wheel's name. A name two models share has one declaration (:data:`COMMON`).
    * ``build(values, sides, axles)``: the drive (a :class:`KernelDrive`, which packs its
      parameter array and gives its initial state) for the values of its parameters (a
      per-wheel one a list in wheel order) and the machine's wheel sides and axles.
    * ``advance(p, state, inputs, h, torques) -> status``: its kernel (numba), the step in place
      on the packed parameters ``p`` (:meth:`KernelDrive.advance`).
    * ``entry``: its FMU step ``entry(ctx_ptr, t, h)``, a module-level function ``return
      fmu_step(ctx_ptr, h, advance)`` (:func:`fmu_step`), compiled by :attr:`step_address`.
    """

    name: str
    description: str
    parameters: dict
    build: Callable
    advance: Callable
    entry: Callable
    per_wheel: dict = dataclasses.field(default_factory=dict)

    @property
    def step_address(self) -> int:
        """The C address of the FMU step, a numba ``cfunc`` of :data:`STEP_SIGNATURE` compiled
        (or loaded from numba's cache) at the first call: only the FMUs that run the model pay."""
        return _compiled(self.entry).address


@functools.lru_cache(maxsize=None)
def _compiled(entry):
    # a module-level function, not a closure: numba caches it across processes
    return cfunc(STEP_SIGNATURE, **JIT)(entry)


#: the registered drivetrain models: name -> :class:`DriveModel` (:func:`register`)
#:
#: :meta hide-value:
MODELS = {}


def register(model: DriveModel) -> DriveModel:
    """Add a drivetrain model to :data:`MODELS`: its parameters join the drivetrain FMU's
    (:func:`fmu_parameters`) and the scenarios' ranges. ValueError for a name taken or a
    parameter declared otherwise by another model."""
    if model.name in MODELS:
        raise ValueError(f"drivetrain model {model.name!r} is already registered")
    known = _declarations()
    for name, p in {**model.parameters, **model.per_wheel}.items():
        if known.get(name, p) != p:
            raise ValueError(f"parameter {name!r} of model {model.name!r} differs from its other declaration")
    MODELS[model.name] = model
    return model


def _declarations() -> dict:
    """Every registered model's parameter declarations, per-wheel ones by their base name."""
    return {name: p for m in MODELS.values() for name, p in {**m.parameters, **m.per_wheel}.items()}


def declarations(wheel_names) -> dict:
    """The drivetrain FMU's parameters for wheels named ``wheel_names``: name -> :class:`Parameter`
    (a port named so; a per-wheel one's description naming its wheel), every registered model's
    in order."""
    out = {}
    for m in MODELS.values():
        out.update({name: dataclasses.replace(p, name=name) for name, p in m.parameters.items()})
        for base, p in m.per_wheel.items():
            out.update({name: dataclasses.replace(p, name=name, description=p.description.format(wheel=w.replace("_", "-")))
                        for name, w in zip(wheel_parameter_names(base, len(wheel_names)), wheel_names)})
    return out


def ports(machine) -> list:
    """Every variable of the drivetrain FMU of ``machine`` (its ``[wheels] names`` and
    ``[drivetrain]``), declared once: the joystick and wheel-rate inputs, the wheel torque
    outputs (no feedthrough), the String ``model`` and the parameters of every registered model
    (:func:`declarations`; their defaults functions of the machine: :meth:`Port.evaluate`)."""
    names = tables(machine)["wheels"]["names"]
    labels = [w.replace("_", "-") for w in names]
    torque, rate = _nominals(tables(machine))
    out = [Port(name, "input", "1", descr, start=0.0, **JOYSTICK_RANGES[name]) for name, descr in JOYSTICK.items()]
    out += [Port(f"wheel[{k}].rate", "input", "rad/s", f"Angular velocity of the {label} wheel joint (the plant's "
                 "output; hydrostatic model)", start=0.0, nominal=rate) for k, label in enumerate(labels, 1)]
    out += [Port(f"wheel[{k}].torque", "output", "N.m", f"Drive torque of the {label} wheel", start=0.0,
                 nominal=torque) for k, label in enumerate(labels, 1)]
    out.append(Port("model", "parameter", None, "Drivetrain model: " + "; ".join(
        f"{k}: {m.description}" for k, m in MODELS.items()), "String", FromFile("drivetrain", "model", DEFAULT_MODEL),
        choices=tuple(MODELS)))
    return out + list(declarations(names).values())


def _nominals(params) -> tuple:
    """``(torque, rate)``: the nominal wheel torque (N m, the file's ``t_max``) and wheel rate (rad/s,
    ``top_speed`` / wheel radius) of a machine's tables, None where the file has no value."""
    drive, radius = params.get("drivetrain", {}), params["wheels"].get("radius")
    t_max, speed = drive.get("t_max"), drive.get("top_speed")
    return (float(t_max) if t_max else None), (float(speed) / radius if speed and radius else None)


def _minus_t_max(machine) -> float:
    """-t_max of the machine file (N m): the lower end of a torque within the drive's limit."""
    return -float(tables(machine)["drivetrain"]["t_max"])


#: a torque within the drive's limit, +-``[drivetrain] t_max`` (:meth:`Port.evaluate` reads it)
WITHIN_T_MAX = dict(lo=_minus_t_max, hi=FromFile("drivetrain", "t_max"))


def per_wheel_parameters() -> dict:
    """The per-wheel parameters of the registered models: base name (``initial_torque``) -> :class:`Parameter`."""
    return {base: p for m in MODELS.values() for base, p in m.per_wheel.items()}


def wheel_parameter_names(base: str, n_wheels: int) -> tuple:
    """The FMU parameters ``base[1]`` .. ``base[n]`` of a per-wheel parameter, in wheel order."""
    return tuple(f"{base}[{k}]" for k in range(1, n_wheels + 1))


def file_parameters() -> dict:
    """The ``[drivetrain]`` keys the registered models read: key -> :class:`Parameter`."""
    return {p.key: p for p in _declarations().values() if p.key is not None}


def file_keys() -> dict:
    """The ``[drivetrain]`` keys the registered models read: key -> whether it is required."""
    return {key: p.start.required for key, p in file_parameters().items()}


class KernelDrive:
    """A drivetrain whose step is its model's kernel on the parameter array it packs once
    (``_params``): ``model`` names its :class:`DriveModel`; ``n_wheels``, ``initial_state()``
    and ``torques(state)`` are the subclass's."""

    model = ""

    @property
    def declaration(self) -> DriveModel:
        return MODELS[self.model]

    def advance(self, state, inputs, dt, torques) -> int:
        """The step in place, allocation-free: ``state`` and ``torques`` (n_wheels,, N m) float64
        arrays, updated; ``inputs`` float64 (3 + n_wheels,) as :func:`input_names`; dt in s.
        Returns 0, or the status of a refused step (:func:`status_message`), ``state`` and
        ``torques`` unchanged."""
        return self.declaration.advance(self._params, state, inputs, dt, torques)




# -- the two models ------------------------------------------------------------------------------
_POSITIVE, _NONNEG = POSITIVE, NONNEG


#: the parameters both models have
COMMON = {
    "t_max": Parameter("N.m", "Maximum torque per wheel Tmax; also the torque ramp's full scale", key="t_max",
                       **_POSITIVE),
    "rise_time": Parameter("s", "Ramp time from 0 to full scale while the magnitude grows (thesis 0.2 s)",
                           key="rise_time", **_POSITIVE),
    "fall_time": Parameter("s", "Ramp time from full scale to 0 while the magnitude shrinks (thesis 0.1 s)",
                           key="fall_time", **_POSITIVE),
}


# -- a machine's drivetrain ----------------------------------------------------------------------
def fmu_parameters(machine) -> dict:
    """The drivetrain FMU's Real parameters for a machine (a Machine, or its parameter dictionary:
    its ``[drivetrain]`` and ``[wheels]``): name -> (unit, default, description), those of every
    model (:func:`declarations`); the String parameter ``model`` (:data:`MODELS`, default
    ``[drivetrain] model``) selects the model."""
    return {name: (p.unit, p.default(machine), p.description)
            for name, p in declarations(tables(machine)["wheels"]["names"]).items()}


def drivetrain_from_parameters(values: dict, sides, axles, defaults: dict, default_model: str):
    """The drivetrain of FMU parameter values (names of :func:`fmu_parameters` and ``model``;
    missing ones take their default: ``defaults``, a machine's :func:`fmu_parameters`, and
    ``default_model``, its ``[drivetrain] model``) for wheels on ``sides`` on ``axles`` (a
    machine's: ``ssmm_core.parsers.machine.Machine.drivetrain`` passes them); ValueError naming
    an unknown model or a bad value."""
    name = values.get("model") or default_model
    if name not in MODELS:
        raise ValueError(f"drivetrain model must be one of {', '.join(map(repr, MODELS))}, got {name!r}")
    model = MODELS[name]
    v = {k: values.get(k, spec[1]) for k, spec in defaults.items()}
    n = len(sides)
    own = {k: v[k] for k in model.parameters}
    own.update({base: [v[k] for k in wheel_parameter_names(base, n)] for base in model.per_wheel})
    return model.build(own, sides, axles)
