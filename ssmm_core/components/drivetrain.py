"""Hydrostatic drivetrain of the Cat 262C (thesis §3.2.1, fig. 3.2): two models.

No FMI. Each model's step is one compiled kernel (numba, no fastmath: IEEE results, the same
operations in the same order as the readable Python they replaced), reached either through
``step`` (checks every argument, returns a new state) or through ``advance`` (in place,
for the FMU's steps). The models (``[drivetrain] model`` in ``data/cat262c.toml``):

* ``"hydrostatic"`` (default), :class:`HydrostaticDrive`: the joystick sets each side's wheel
  speed (:func:`side_fractions`, scaled by the accelerator and the top speed), ramped at the
  measured 0.2 s up / 0.1 s down of §3.2.1; each wheel's hydraulic motor tracks it with a
  speed loop (proportional + integral, torque limited to Tmax). It reaches its speed in about
  0.2 s, stops in 0.1-0.2 s and holds the machine on a slope at neutral, as the real drive does.
  A step runs that loop internally on a model of the wheels corrected by the measured rates, so
  that it couples stably to the plant at any communication step (docs/coupling.md).
* ``"torque"``, :class:`Drivetrain`: the thesis's torque model. :func:`joystick_torques` maps the
  joystick to the torque of the right and left wheel pairs, exactly as the authors' follow-up
  model files do (``docs/conventions.md``, "Reference facts"), and :class:`TorqueRamp`
  rate-limits each wheel's torque; the viscous c of eq. 3.1 is the plant's wheel friction.
  At neutral the torque is zero: the machine coasts, and rolls down a slope.

Each model is declared once (:class:`DriveModel`, :func:`register`; the two at the end of this
file): its parameters (ports, ``ssmm_core.components.ports``) with their units, defaults and
ranges, its kernel and its FMU step; the drivetrain FMU's variables (:func:`ports`),
:func:`drivetrain_from_parameters` and the scenarios' ranges read :data:`MODELS`. No machine
file is read here: the defaults are functions of the machine the caller passes (a
``ssmm_core.parsers.machine.Machine``, or its parameter dictionary), and the classes take
every value explicitly.

Both have the same interface: ``initial_state()``, ``step(state, accelerator, linear, turn,
dt, wheel_rates)`` (a new state; the wheel rates at the start of the step, rad/s, are used by
the hydrostatic drive only) and ``torques(state)`` (one torque per wheel, N m). The state is a plain
numpy array that callers own, save and restore. ``advance(state, inputs, dt, torques)`` is the
same step in place: ``inputs`` is a float64 array ordered as :func:`input_names`, ``torques`` a
float64 array (n_wheels,) it writes; it returns a status (0: done; see :func:`status_message`). The
models are immutable after construction: their parameters are packed once into a float64 array
for the kernels.

Wheel order: the machine file's (the Cat 262C's front-right, rear-right, front-left,
rear-left). The wheels on the right side get ``T_right``, those on the left ``T_left``.

Input policy (chosen and fixed): a non-finite input raises :class:`ValueError` naming the
variable (``advance`` refuses the step instead, with a status naming it); finite inputs outside
their range are *saturated* like a physical joystick: ``accelerator`` is clipped to [0, 1],
``linear`` and ``turn`` to [-1, 1]. Clipping (rather than raising) keeps interpolated or slightly
noisy co-simulation inputs (1.0000000001) usable.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import numpy as np
from numba import carray, cfunc, njit

from .cabi import STEP_SIGNATURE, f64_pointer
from .ports import NONNEG, POSITIVE, FromFile, Port, tables
from ..engine.checks import finite as _finite, finite_all, positive as _positive


def _wheel_model(wheels) -> dict:
    """The plant's wheel as the hydrostatic drive models it: radius (m), inertia about its axle
    (kg m^2: the file's ``[wheels] inertia`` iyy or ``mass``, else a solid cylinder of its radius,
    width and density) and joint friction."""
    if "inertia" in wheels or "mass" in wheels:
        from ..engine.inertia import wheel_spin_inertia

        return {"wheel_radius": float(wheels["radius"]), "wheel_inertia": wheel_spin_inertia(wheels),
                "wheel_friction": float(wheels["viscous_friction"])}
    r, width, density = (float(wheels[k]) for k in ("radius", "width", "density"))
    mass = math.pi * r * r * width * density
    return {"wheel_radius": r, "wheel_inertia": 0.5 * mass * r * r,
            "wheel_friction": float(wheels["viscous_friction"])}


#: turn gain of the joystick torque map (85/30), authors' follow-up model files
TURN_GAIN = 85.0 / 30.0
#: the model of a machine file whose ``[drivetrain]`` names none
DEFAULT_MODEL = "hydrostatic"
#: the drivetrain's joystick inputs (unit 1): name -> description
JOYSTICK = {
    "joystick.accelerator": "Accelerator (throttle) of the joystick, 0..1, scales the torque or speed",
    "joystick.linear": "Forward/backward joystick deflection, -1..1 (positive forward)",
    "joystick.turn": "Turn joystick deflection, -1..1 (positive: left wheels forward, right backward)",
}


def side_order(sides, axles=None) -> tuple[tuple, tuple]:
    """``(right, left)``: the wheel indices of each side, front to rear (by axle, then by index);
    ValueError for a side other than "right"/"left" or a side without wheels."""
    sides = tuple(sides)
    axles = tuple(range(1, len(sides) + 1)) if axles is None else tuple(axles)
    if len(axles) != len(sides):
        raise ValueError(f"axles has {len(axles)} entries for {len(sides)} wheels")
    for k, side in enumerate(sides):
        if side not in ("right", "left"):
            raise ValueError(f"sides[{k}] = {side!r}: expected 'right' or 'left'")
    order = []
    for name in ("right", "left"):
        wheels = sorted((k for k, side in enumerate(sides) if side == name), key=lambda k: (axles[k], k))
        if not wheels:
            raise ValueError(f"no wheel on the {name} side: each side's motor needs at least one")
        order.append(tuple(wheels))
    return order[0], order[1]


def input_names(n_wheels: int) -> tuple:
    """The entries of ``advance``'s ``inputs`` array for ``n_wheels`` wheels, in order."""
    return ("accelerator", "linear", "turn") + tuple(f"wheel_rates[{k}]" for k in range(n_wheels))


#: numba options of every kernel here: those of ``kernels.JIT`` (a test checks they agree), not
#: imported from there because the drivetrain FMU does not need the dynamics kernels' import
JIT = dict(cache=True, error_model="numpy")
#: ``advance`` statuses other than 0 (done) and k + 1 (``inputs[k]`` is not finite)
BAD_DT, BAD_STATE, BAD_SHAPE = -1, -2, -3


def status_message(status: int, n_wheels: int) -> str:
    """What a nonzero status of ``advance`` for ``n_wheels`` wheels means, naming the input
    (:func:`input_names`: status k + 1 names entry k)."""
    names = input_names(n_wheels)
    if 1 <= status <= len(names):
        return f"input {names[status - 1]} is not finite"
    return {BAD_DT: "dt must be finite and non-negative", BAD_STATE: "the state is not finite",
            BAD_SHAPE: f"state, inputs ({len(names)},) or torques ({n_wheels},) has the wrong shape",
            0: "done"}.get(status, f"unknown status {status}")


@njit(**JIT)
def _clip(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


@njit(**JIT)
def _joystick(acc, lin, trn, t_max):
    """(T_right, T_left) of :func:`joystick_torques` for finite inputs and t_max > 0."""
    acc = _clip(acc, 0.0, 1.0)
    lin = _clip(lin, -1.0, 1.0)
    trn = _clip(trn, -1.0, 1.0)
    s = abs(lin) + abs(trn)
    if s > 1.0:
        lin /= s
        trn /= s
    t_lin = t_max * acc * lin
    t_turn = t_max * acc * TURN_GAIN * trn
    cap = t_max * abs(trn)
    if abs(t_turn) > cap:
        t_turn = math.copysign(cap, t_turn)
    total = abs(t_lin) + abs(t_turn)
    if total > t_max:
        k = t_max / total
        t_lin *= k
        t_turn *= k
    return t_lin - t_turn, t_lin + t_turn


def joystick_torques(accelerator, linear, turn, t_max) -> tuple[float, float]:
    """Joystick to wheel-pair torque command ``(T_right, T_left)`` in N m.

    The rule (authors' follow-up model files, docs/conventions.md):

    1. saturate: accelerator to [0, 1]; linear, turn to [-1, 1] (module docstring);
    2. if ``|linear| + |turn| > 1`` both are divided by that sum;
    3. ``T_lin = t_max * accelerator * linear``;
       ``T_turn = t_max * accelerator * (85/30) * turn``, its magnitude capped at
       ``t_max * |turn|`` (sign kept);
    4. if ``|T_lin| + |T_turn| > t_max`` both are scaled so the sum is ``t_max``;
    5. right wheels ``T_lin - T_turn``, left wheels ``T_lin + T_turn``.

    Positive ``turn`` drives the left pair harder than the right pair: with wheel axes along +y
    and positive torque driving forward, the machine turns right (clockwise seen from above).
    Raises ValueError for a non-finite input or a non-positive ``t_max``.
    """
    acc, lin = _finite("accelerator", accelerator), _finite("linear", linear)
    trn, t_max = _finite("turn", turn), _positive("t_max", t_max)
    return _joystick(acc, lin, trn, t_max)


def wheel_commands(accelerator, linear, turn, t_max, sides) -> np.ndarray:
    """The wheel torque commands (N m) in wheel order: T_right on the wheels whose side is
    "right", T_left on the others (``sides``: each wheel's, a machine's ``[wheels] sides``)."""
    t_right, t_left = joystick_torques(accelerator, linear, turn, t_max)
    return np.array([t_right if side == "right" else t_left for side in sides], dtype=float)


@njit(**JIT)
def _ramp(y, u, dt, rise_rate, fall_rate):
    """:func:`ramp_scalar`, compiled."""
    if y == u or dt <= 0.0:
        return u if y == u else y
    if y * u < 0.0 or abs(u) < abs(y):
        # magnitude falls: toward u (same sign) or toward zero first (sign reversal)
        target = u if y * u >= 0.0 else 0.0
        t_fall = abs(y - target) / fall_rate
        if dt < t_fall:
            return y - math.copysign(fall_rate * dt, y)
        dt -= t_fall
        y = target
        if y == u:
            return u
    # magnitude rises: from y (zero or same sign as u, |y| < |u|) toward u
    t_rise = abs(u - y) / rise_rate
    if dt < t_rise:
        return y + math.copysign(rise_rate * dt, u - y)
    return u


def ramp_scalar(y: float, u: float, dt: float, rise_rate: float, fall_rate: float) -> float:
    """Exact rate-limited move of one torque ``y`` toward the command ``u`` over ``dt`` seconds.

    The path is piecewise linear: while ``|y|`` decreases (moving toward zero, including the part
    of a sign reversal before zero) the slope is ``fall_rate``; while ``|y|`` increases (away from
    zero) it is ``rise_rate`` (both N m/s, positive). ``u`` is held constant during ``dt``.
    """
    return _ramp(float(y), float(u), float(dt), float(rise_rate), float(fall_rate))


@njit(**JIT)
def _ramp_in_place(y, u, dt, rise_rate, fall_rate):
    """Every entry of ``y`` ramped toward the same entry of ``u`` (:meth:`TorqueRamp.step`)."""
    for k in range(y.shape[0]):
        y[k] = _ramp(y[k], u[k], dt, rise_rate, fall_rate)


class TorqueRamp:
    """Rate limiter of the wheel torque commands (thesis §3.2.1), exact for any step ``dt``.

    Definition (chosen, fixed): the ramped torque ``y`` of each wheel follows its command ``u``
    with a constant slope,

    * ``rise_rate = full_scale / rise_time`` (the Cat 262C's 1976.4 N m / 0.2 s = 9882 N m/s) while
      the torque magnitude ``|y|`` grows (y moves away from zero),
    * ``fall_rate = full_scale / fall_time`` (the Cat 262C's 1976.4 N m / 0.1 s = 19764 N m/s) while
      ``|y|`` shrinks (y moves toward zero; a sign reversal first falls to zero, then rises).

    So a step from 0 to the full-scale torque ``Tmax`` takes exactly 0.2 s, from ``Tmax`` back to
    0 exactly 0.1 s, and a smaller step proportionally less (a slope limit, not a fixed ramp
    time). The thesis measured its 0.2 s / 0.1 s periods on the machine's speed; the follow-up
    model files apply the ramp before the drivetrain, so the slope is referred to the full joystick
    scale. Callers who prefer "every step takes 0.2 s" at a given accelerator can pass
    ``full_scale = Tmax * accelerator``.

    The command is held constant over each step (zero-order hold) and the ramp is piecewise
    linear, so ``step(s, u, a + b) == step(step(s, u, a), u, b)`` up to rounding: no
    integration error, any ``dt``.

    State: a plain float array of the current ramped torques, one entry per wheel
    (:meth:`initial_state`); :meth:`step` returns a new array and never mutates its input.
    """

    def __init__(self, full_scale, rise_time, fall_time):
        self.full_scale = _positive("full_scale", full_scale)
        self.rise_time = _positive("rise_time", rise_time)
        self.fall_time = _positive("fall_time", fall_time)
        self.rise_rate = self.full_scale / self.rise_time
        self.fall_rate = self.full_scale / self.fall_time

    def initial_state(self, n: int, value=0.0) -> np.ndarray:
        """State of ``n`` wheels all at torque ``value`` (default 0: machine at rest)."""
        return np.full(int(n), _finite("value", value), dtype=float)

    def step(self, state, command, dt) -> np.ndarray:
        """Ramped torques after ``dt`` seconds of constant ``command`` (same shape as state).

        Raises ValueError for non-finite state/command entries, a shape mismatch or ``dt < 0``
        (``dt == 0`` returns a copy of the state).
        """
        y, u = _finite_list("state", state), _finite_list("command", command)
        if len(u) != len(y):
            raise ValueError(f"command shape ({len(u)},) does not match state shape ({len(y)},)")
        dt = _finite("dt", dt)
        if dt < 0.0:
            raise ValueError(f"dt must be non-negative, got {dt!r}")
        out = np.array(y, dtype=float)
        _ramp_in_place(out, np.array(u, dtype=float), dt, self.rise_rate, self.fall_rate)
        return out


def _finite_list(name, values) -> list:
    """``values`` (1-D) as a list of floats; ValueError naming the first non-finite entry.
    Python floats, not numpy: the ramp runs every communication step on four scalars (one sum
    checks them all; the entries are looked at one by one only when it is not finite)."""
    try:
        out = values.tolist() if values.__class__ is np.ndarray else [float(v) for v in values]
        total = sum(out)
    except TypeError:
        raise ValueError(f"{name} must be a one-dimensional sequence of numbers, "
                         f"got shape {np.shape(values)}") from None
    if not math.isfinite(total):  # a non-finite entry, or finite ones whose sum overflows
        for i, v in enumerate(out):
            if not math.isfinite(v):
                raise ValueError(f"{name}[{i}] must be finite, got {v!r}")
    return out


def _copy(state, entries) -> np.ndarray:
    """A new float64 array of a checked state (``entries``: its values as a list)."""
    return state.copy() if state.__class__ is np.ndarray and state.dtype is _FLOAT64 else np.array(entries)


_FLOAT64 = np.dtype(float)


@njit(**JIT)
def _refusal(state, n_state, inputs, dt, torques, n_wheels):
    """The status ``advance`` refuses a step with (0: none): shapes, inputs, dt, then state."""
    if state.shape[0] != n_state or inputs.shape[0] != 3 + n_wheels or torques.shape[0] != n_wheels:
        return BAD_SHAPE
    for k in range(3 + n_wheels):
        if not math.isfinite(inputs[k]):
            return k + 1
    if not (math.isfinite(dt) and dt >= 0.0):
        return BAD_DT
    for k in range(n_state):
        if not math.isfinite(state[k]):
            return BAD_STATE
    return 0


# -- the models' declarations ------------------------------------------------------------------
def Parameter(unit, description, lo=-math.inf, hi=math.inf, open="", key=None, fallback=None) -> Port:
    """A drivetrain FMU parameter (a :class:`~ssmm_core.components.ports.Port`, named by its
    model's ``parameters`` key): its unit, description and range (``lo``..``hi``; ``open``
    names the excluded ends, "lo", "hi" or "both"). Its default is the machine file's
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
    out = [Port(name, "input", "1", descr, start=0.0) for name, descr in JOYSTICK.items()]
    out += [Port(f"wheel[{k}].rate", "input", "rad/s", f"Angular velocity of the {label} wheel joint (the plant's "
                 "output; hydrostatic model)", start=0.0) for k, label in enumerate(labels, 1)]
    out += [Port(f"wheel[{k}].torque", "output", "N.m", f"Drive torque of the {label} wheel", start=0.0)
            for k, label in enumerate(labels, 1)]
    out.append(Port("model", "parameter", None, "Drivetrain model: " + "; ".join(
        f"{k}: {m.description}" for k, m in MODELS.items()), "String", FromFile("drivetrain", "model", DEFAULT_MODEL),
        choices=tuple(MODELS)))
    return out + list(declarations(names).values())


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


#: ctx entries of a model's FMU step (``native_step.drivetrain_context``): the reals and stale
#: arrays, the first of the 3 + n input slots (accelerator, linear, turn, n wheel rates), the
#: first of the n torque slots, the model's state and parameter arrays (with their lengths) and n,
#: the wheels: arrays only, so that one ctx layout serves every model
(DT_REALS, DT_N_REALS, DT_STALE, DT_IN_SLOT, DT_OUT_SLOT, DT_STATE, DT_N_STATE, DT_PARAMS, DT_N_PARAMS,
 DT_N_WHEELS, DT_CTX_SIZE) = range(11)


@njit(inline="always", **JIT)
def fmu_step(ctx_ptr, h, advance):
    """A model's FMU step (``DriveModel.entry``): its kernel ``advance`` over ``h`` s on the
    buffers the ctx points at, state and torques in place; refused (-1) unless 0 < h < inf,
    else the kernel's status (nonzero: refused, nothing changed)."""
    ctx = carray(ctx_ptr, (DT_CTX_SIZE,))
    if not (h > 0.0 and h < math.inf):
        return -1
    reals = carray(f64_pointer(ctx[DT_REALS]), (ctx[DT_N_REALS],))
    p = carray(f64_pointer(ctx[DT_PARAMS]), (ctx[DT_N_PARAMS],))
    state = carray(f64_pointer(ctx[DT_STATE]), (ctx[DT_N_STATE],))
    inputs = reals[ctx[DT_IN_SLOT]:ctx[DT_IN_SLOT] + 3 + ctx[DT_N_WHEELS]]
    torques = reals[ctx[DT_OUT_SLOT]:ctx[DT_OUT_SLOT] + ctx[DT_N_WHEELS]]
    return advance(p, state, inputs, h, torques)


# the torque model's parameter array: then n_wheels and each wheel's side (0 right, 1 left)
_TM_T_MAX, _TM_RISE, _TM_FALL, _TM_N = 0, 1, 2, 3


def _side_codes(sides) -> list:
    return [0.0 if side == "right" else 1.0 for side in sides]


@njit(**JIT)
def _torque_step(p, x, acc, lin, trn, dt):
    """The torque model's step, state ``x`` (n_wheels,) in place: joystick map, then the ramp
    (T_right on the right side's wheels, T_left on the left side's)."""
    t_right, t_left = _joystick(acc, lin, trn, p[_TM_T_MAX])
    rise, fall = p[_TM_RISE], p[_TM_FALL]
    for k in range(int(p[_TM_N])):
        x[k] = _ramp(x[k], t_right if p[_TM_N + 1 + k] == 0.0 else t_left, dt, rise, fall)


@njit(**JIT)
def _torque_advance(p, x, inputs, dt, torques):
    """:meth:`Drivetrain.advance`: status, ``x`` (n_wheels,) and ``torques`` (n_wheels,) in place."""
    n = int(p[_TM_N])
    status = _refusal(x, n, inputs, dt, torques, n)
    if status == 0:
        _torque_step(p, x, inputs[0], inputs[1], inputs[2], dt)
        for k in range(n):
            torques[k] = x[k]
    return status


class Drivetrain(KernelDrive):
    """The thesis's torque model: joystick map followed by the torque ramp.

    ``step(state, accelerator, linear, turn, dt)`` returns the new ramped wheel torques
    (state = the ramp state, a plain array of one torque per wheel in wheel order).
    ``sides``: the side ("right"/"left") of each wheel (a machine's ``[wheels] sides``).
    ``advance`` ignores the wheel rates, but they must be finite, as every input of the FMU.
    """

    model = "torque"

    def __init__(self, t_max, rise_time, fall_time, full_scale=None, *, sides):
        self.t_max = _positive("t_max", t_max)
        self.ramp = TorqueRamp(self.t_max if full_scale is None else full_scale, rise_time, fall_time)
        self.sides = tuple(sides)
        side_order(self.sides)  # ValueError for a bad side or a side without wheels
        self.n_wheels = len(self.sides)
        self._params = _frozen([self.t_max, self.ramp.rise_rate, self.ramp.fall_rate, self.n_wheels,
                                *_side_codes(self.sides)])

    def initial_state(self) -> np.ndarray:
        return self.ramp.initial_state(self.n_wheels)

    def command(self, accelerator, linear, turn) -> np.ndarray:
        return wheel_commands(accelerator, linear, turn, self.t_max, self.sides)

    def step(self, state, accelerator, linear, turn, dt, wheel_rates=None) -> np.ndarray:
        """The ramped torques after ``dt`` (``wheel_rates`` unused: a torque source).
        ValueError naming a non-finite input or state entry, a state not of one entry per wheel, dt < 0."""
        acc, lin, trn = finite_all(("accelerator", "linear", "turn"), accelerator, linear, turn)
        x = _finite_list("state", state)
        if len(x) != self.n_wheels:
            raise ValueError(f"command shape ({self.n_wheels},) does not match state shape ({len(x)},)")
        dt = _finite("dt", dt)
        if dt < 0.0:
            raise ValueError(f"dt must be non-negative, got {dt!r}")
        out = _copy(state, x)
        _torque_step(self._params, out, acc, lin, trn, dt)
        return out

    def torques(self, state) -> np.ndarray:
        """The wheel torques (N m) of a state: the ramp state itself."""
        return np.asarray(state, dtype=float)


@njit(**JIT)
def _side_fractions(lin, trn, turn_gain):
    """:func:`side_fractions` of finite inputs."""
    lin = _clip(lin, -1.0, 1.0)
    trn = _clip(trn, -1.0, 1.0)
    s = abs(lin) + abs(trn)
    if s > 1.0:
        lin, trn = lin / s, trn / s
    right, left = lin - turn_gain * trn, lin + turn_gain * trn
    m = max(abs(right), abs(left))
    return (right / m, left / m) if m > 1.0 else (right, left)


def side_fractions(linear, turn, turn_gain) -> tuple[float, float]:
    """Joystick to the speed fractions ``(right, left)`` of the hydrostatic drive, in [-1, 1].

    linear, turn saturated to [-1, 1] and divided by ``|linear| + |turn|`` if that exceeds 1 (as
    :func:`joystick_torques`); right = linear - turn_gain * turn, left = linear + turn_gain * turn,
    both divided by the larger magnitude if it exceeds 1 (the pump's full stroke). Positive turn
    drives the left side faster: a right turn, as in the torque map.
    """
    lin, trn = _finite("linear", linear), _finite("turn", turn)
    return _side_fractions(lin, trn, float(turn_gain))


@njit(**JIT)
def _speed_scale(top_speed, wheel_radius, acc):
    """Wheel speed command (rad/s) per unit speed fraction at accelerator ``acc``."""
    return top_speed / wheel_radius * _clip(acc, 0.0, 1.0)


# the hydrostatic drive's parameter array
(_HD_T_MAX, _HD_RISE, _HD_FALL, _HD_TOP_SPEED, _HD_RADIUS, _HD_TURN_GAIN, _HD_SPEED_GAIN,
 _HD_INTEGRAL_GAIN, _HD_CHAIN_GAIN, _HD_CHAIN_STIFFNESS, _HD_WHEEL_INERTIA, _HD_WHEEL_FRICTION,
 _HD_INTERNAL_STEP, _HD_LOAD_FILTER_STEPS, _HD_LOAD_FILTER_FROM, _HD_INTEGRAL_BAND) = range(16)
# then the wheel layout: n_wheels, the right side's wheels front to rear, the left side's, and
# the number of right wheels (HydrostaticDrive._params)
_HD_N = 16


def hd_state_layout(n_wheels: int) -> dict:
    """The hydrostatic drive's state layout for ``n_wheels`` wheels: where each part starts and
    the length ("size"): fractions (2), integrals (2), chain springs (one per pair of neighbouring
    wheels of a side: n - 2), torques, torques of the step before, measured rates of the step
    before, load estimates (n each), stopping flags (2), the step before (1)."""
    n = int(n_wheels)
    return {"torque": n + 2, "torque_prev": 2 * n + 2, "rate_prev": 3 * n + 2, "load": 4 * n + 2,
            "stopping": 5 * n + 2, "step_prev": 5 * n + 4, "size": 5 * n + 5}




@njit(**JIT)
def _hd_n(p):
    return int(p[_HD_N])


@njit(**JIT)
def _motor(p, integral, stopping, e, w, dt):
    """One side's motor: (new integral, stopping, side torque) for the speed error ``e``
    (rad/s) of its wheels' mean rate ``w``. ``stopping`` (1.0: set while the ramp slows the
    side, toward neutral or a lower speed) lasts until the wheels have slowed to within ``integral_band`` of
    their command; meanwhile the integral (the oil's hold) does not integrate the lag of the
    torque-limited wheels behind the stop ramp: it is held, and one that drives the wheels on
    (a cruise's, against rolling resistance) discharges to 0 at most. So the drive holds the
    wheels where they stop, not where the ramp went."""
    t_max = p[_HD_T_MAX]
    limit = 2.0 * t_max
    if stopping != 0.0 and e * w < 0.0 and abs(e) > p[_HD_INTEGRAL_BAND]:
        i_new = integral
        if integral * e < 0.0:
            i_new = integral + p[_HD_INTEGRAL_GAIN] * e * dt
            if i_new * integral < 0.0:
                i_new = 0.0
    else:
        stopping = 0.0
        i_new = _clip(integral + p[_HD_INTEGRAL_GAIN] * e * dt, -t_max, t_max)
    u = 2.0 * (p[_HD_SPEED_GAIN] * e + i_new)
    if abs(u) > limit and (u > 0) == (e > 0):  # saturated: do not wind up further
        i_new = integral
        u = 2.0 * (p[_HD_SPEED_GAIN] * e + i_new)
    return i_new, stopping, _clip(u, -limit, limit)


@njit(**JIT)
def _side(p, x, i_integral, i_stopping, i_spring, command, w, first, m, dt, t_out):
    """One side's motor and chains: its wheels ``p[first:first + m]`` (front to rear); the
    integral ``x[i_integral]``, the stopping flag ``x[i_stopping]`` and the springs
    ``x[i_spring:i_spring + m - 1]`` (one per pair of
    neighbouring wheels) in place, the wheels' torques into ``t_out``. The motor drives the mean
    rate of the side's wheels; its torque (m times a wheel's share, :func:`_motor` gives it for
    two) is shared equally, and each chain moves torque from the faster wheel of its pair to the
    slower (for two wheels: front T_side / 2 + chain, rear T_side / 2 - chain)."""
    mean = w[int(p[first])]
    for k in range(1, m):
        mean += w[int(p[first + k])]
    w_mean = (1.0 / m) * mean
    integral, stopping, t_side = _motor(p, x[i_integral], x[i_stopping], command - w_mean, w_mean, dt)
    x[i_integral], x[i_stopping] = integral, stopping
    if m != 2:
        t_side *= 0.5 * m  # _motor's torque and limit are for a side of two wheels
    share = (1.0 / m) * t_side
    for k in range(m):
        t_out[int(p[first + k])] = share
    t_max = p[_HD_T_MAX]
    for k in range(m - 1):
        front, rear = int(p[first + k]), int(p[first + k + 1])
        slip = w[rear] - w[front]
        spring = _clip(x[i_spring + k] + p[_HD_CHAIN_STIFFNESS] * slip * dt, -2 * t_max, 2 * t_max)
        x[i_spring + k] = spring
        chain = p[_HD_CHAIN_GAIN] * slip + spring
        t_out[front] += chain
        t_out[rear] -= chain


#: relative slack when a step is cut into internal steps: 1 ms / 0.25 ms is 4 steps, not 5
_STEP_SLACK = 1e-9


@njit(**JIT)
def internal_steps(dt, internal_step):
    """How many equal internal steps of at most ``internal_step`` make up a step ``dt`` > 0."""
    return max(1, int(math.ceil(dt / internal_step * (1.0 - _STEP_SLACK))))


@njit(**JIT)
def load_filter_steps(steps, from_step, dt):
    """The load filter's time constant in steps at the step ``dt``: ``steps`` from ``from_step``
    on, proportionally fewer below (the filter is needed at long steps only, docs/coupling.md)."""
    return steps * min(1.0, dt / from_step) if from_step > 0.0 else steps


@njit(**JIT)
def _wheel_response(p, dt):
    """(decay, gain) of the wheel model ``J dw/dt = T - c w - L`` over ``dt`` with T and L held:
    ``w(dt) = decay * w(0) + gain * (T - L)`` (exact; gain -> dt / J as c -> 0)."""
    j, c = p[_HD_WHEEL_INERTIA], p[_HD_WHEEL_FRICTION]
    if c == 0.0:
        return 1.0, dt / j
    return math.exp(-c * dt / j), -math.expm1(-c * dt / j) / c


@njit(**JIT)
def _observe_loads(p, x, w, dt):
    """Correct each wheel's load estimate (``x[load:]``, N m) with the measured rates ``w``:
    the load that makes the wheel model go from the last measured rate to ``w`` under the torque
    applied over the last step, low-pass filtered over ``load_filter_steps`` steps; then predict the
    rates at the end of this step (the plant applies ``x[torque:]`` over it) into ``w``."""
    n = _hd_n(p)
    torque, torque_prev, rate_prev, load, step_prev = n + 2, 2 * n + 2, 3 * n + 2, 4 * n + 2, 5 * n + 4
    h_prev = x[step_prev]
    if h_prev > 0.0:
        decay, gain = _wheel_response(p, h_prev)
        steps = load_filter_steps(p[_HD_LOAD_FILTER_STEPS], p[_HD_LOAD_FILTER_FROM], dt)
        blend = -math.expm1(-1.0 / steps) if steps > 0.0 else 1.0
        for k in range(n):
            raw = x[torque_prev + k] - (w[k] - decay * x[rate_prev + k]) / gain
            x[load + k] += blend * (raw - x[load + k])
    decay, gain = _wheel_response(p, dt)
    for k in range(n):
        x[rate_prev + k] = w[k]
        w[k] = decay * w[k] + gain * (x[torque + k] - x[load + k])
    x[step_prev] = dt


@njit(**JIT)
def _loop_substep(p, x, w, acc, lin, trn, dt, total, t):
    """One internal step of the motors' loop on the wheel model: ramp, motors and chains on the
    model rates ``w`` (torques held over ``dt``, into the scratch ``t``), the model rates
    advanced, the torques added to ``total``."""
    n = _hd_n(p)
    n_right = int(p[_HD_N + 1 + n])
    stopping = 5 * n + 2
    right, left = _side_fractions(lin, trn, p[_HD_TURN_GAIN])
    for side, target in ((0, right), (1, left)):  # a stop: the ramp slows the side (the motor ends it)
        if x[side] != 0.0 and (target * x[side] < 0.0 or abs(target) < abs(x[side])):
            x[stopping + side] = 1.0
    x[0] = _ramp(x[0], right, dt, p[_HD_RISE], p[_HD_FALL])
    x[1] = _ramp(x[1], left, dt, p[_HD_RISE], p[_HD_FALL])
    scale = _speed_scale(p[_HD_TOP_SPEED], p[_HD_RADIUS], acc)
    _side(p, x, 2, stopping, 4, x[0] * scale, w, _HD_N + 1, n_right, dt, t)
    _side(p, x, 3, stopping + 1, 4 + n_right - 1, x[1] * scale, w, _HD_N + 1 + n_right, n - n_right, dt, t)
    decay, gain = _wheel_response(p, dt)
    load = 4 * n + 2
    for k in range(n):
        w[k] = decay * w[k] + gain * (t[k] - x[load + k])
        total[k] += t[k]


@njit(**JIT)
def _hydro_step(p, x, acc, lin, trn, rates, dt):
    """The hydrostatic drive's step, state ``x`` (:func:`hd_state_layout` size,) in place, the
    measured ``rates`` (n_wheels,) at its start (HydrostaticDrive)."""
    if dt == 0.0:
        return
    n_w = _hd_n(p)
    w = np.empty(n_w)
    for k in range(n_w):
        w[k] = rates[k]
    _observe_loads(p, x, w, dt)
    n = internal_steps(dt, p[_HD_INTERNAL_STEP])
    total = np.zeros(n_w)
    t = np.zeros(n_w)
    for _ in range(n):
        _loop_substep(p, x, w, acc, lin, trn, dt / n, total, t)
    torque, torque_prev = n_w + 2, 2 * n_w + 2
    for k in range(n_w):  # the mean torque of the internal steps: what the plant holds next step
        x[torque_prev + k] = x[torque + k]
        x[torque + k] = total[k] / n


@njit(**JIT)
def _hydro_advance(p, x, inputs, dt, torques):
    """:meth:`HydrostaticDrive.advance`: status, ``x`` (state size,) and ``torques`` (n_wheels,) in place."""
    n = _hd_n(p)
    status = _refusal(x, 5 * n + 5, inputs, dt, torques, n)
    if status == 0:
        _hydro_step(p, x, inputs[0], inputs[1], inputs[2], inputs[3:], dt)
        for k in range(n):
            torques[k] = x[n + 2 + k]
    return status


class HydrostaticDrive(KernelDrive):
    """Speed-controlled hydraulic motors (thesis fig. 3.2: engine, pump, servovalves, motors),
    one per side, each driving its side's two wheels through chains (as on the Cat 262C).

    Any number of wheels: ``sides`` gives each wheel's side ("right"/"left") and ``axles`` its
    axle (1 = front-most; default: 1, 2, ... in wheel order), a machine's ``[wheels]``. A side of m wheels: its motor
    tracks their mean rate with m times a wheel's torque and limit (the formulas below are for
    m = 2), shared equally, and a chain couples each pair of neighbouring wheels (front to rear)
    as below; for m = 2 it is exactly the two-wheel drive described here.

    Per side, the joystick sets a speed fraction (:func:`side_fractions`) that the pump's stroke
    follows at a limited rate: 0 to full in ``rise_time``, full to 0 in ``fall_time`` (the
    velocity ramping of §3.2.1). The wheel speed command is ``w_cmd = top_speed / wheel_radius *
    accelerator * fraction`` (rad/s). The side's motor tracks it on the mean rate of its wheels,

        T_side = clip(2 (speed_gain * e + integral), -2 t_max, 2 t_max),  e = w_cmd - mean(w),
        d(integral)/dt = integral_gain * e  (held while T_side saturates in e's direction, and
        in a stop: from the ramp slowing the side until its wheels, running ahead of the command,
        have slowed to within integral_band of it, held, and discharged to 0 at most if it drives them on;
        so the drive holds the wheels where they stop, as a hydrostatic motor at neutral holds
        its wheel on the oil's stiffness, not where the stop ramp went),

    and the chain shares it between the wheels as a stiff, damped coupling of their rates,
    ``chain = chain_gain * (w_rear - w_front) + chain_spring``, ``d(chain_spring)/dt =
    chain_stiffness * (w_rear - w_front)``: front ``T_side / 2 + chain``, rear ``T_side / 2 - chain``.
    In a co-simulation the plant holds each step's torques constant and the drive sees the
    wheel rates only at the communication points, one step late: sampled that way the loop is
    stable only for ``speed_gain * step / J < 1`` (J the wheel inertia; 2.4 ms here) and the
    chain's ``2 chain_gain * step / J < 1``. So a step does not sample the loop: it runs it
    (docs/coupling.md). Each wheel is modelled as ``J dw/dt = T - c w - L`` (``wheel_inertia``,
    ``wheel_friction``: the plant's wheel joint; L its load torque from the ground, held over a
    step). A step from t to t + h, given the measured rates w(t):

    1. the load estimate of each wheel is corrected: the load that takes the model from the
       last measured rate to w(t) under the torque applied meanwhile, low-pass filtered with a
       time constant of ``load_filter_steps`` steps at steps from ``load_filter_from`` on,
       proportionally fewer below (:func:`load_filter_steps`);
    2. the rates at t + h are predicted from w(t) under the torques the plant holds over this
       step (the drive's current outputs);
    3. ramp, motors and chains run in internal steps of at most ``internal_step`` on the model
       rates from t + h to t + 2 h, and the new outputs are their mean torques, which the plant
       holds over the next step.

    With an exact model the plant's wheels then follow the internally integrated loop, whatever
    the step; docs/coupling.md derives the bounds and checks the mismatched cases (wheels on
    the ground) numerically.

    State (plain array, ``hd_state_layout(n)["size"]`` entries): [fraction right, fraction left, integral
    right, integral left (N m), chain spring right, chain spring left (N m), torque x 4 (N m,
    the outputs), torque of the step before x 4 (N m), measured rate of the step before x 4
    (rad/s), load estimate x 4 (N m), stopping right, stopping left (1.0 from the ramp slowing
    the side until its wheels have slowed to within integral_band of the command; else 0.0),
    the step before (s; 0 before the first)], wheels in the
    order front-right, rear-right, front-left, rear-left; for n wheels :func:`hd_state_layout`
    (n - 2 chain springs, the right side's first, and n entries of each per-wheel part).
    """

    model = "hydrostatic"

    def __init__(self, t_max, rise_time, fall_time, top_speed, wheel_radius, turn_gain, speed_gain,
                 integral_gain, chain_gain, chain_stiffness, wheel_inertia, wheel_friction, internal_step,
                 load_filter_steps, load_filter_from, integral_band, initial_torque=None, *, sides, axles=None):
        self.sides = tuple(sides)
        self.axles = tuple(range(1, len(self.sides) + 1)) if axles is None else tuple(int(a) for a in axles)
        right, left = side_order(self.sides, self.axles)  # ValueError for a bad side
        self.n_wheels = len(self.sides)
        self.layout = hd_state_layout(self.n_wheels)
        self.t_max = _positive("t_max", t_max)
        self.rise_rate = 1.0 / _positive("rise_time", rise_time)
        self.fall_rate = 1.0 / _positive("fall_time", fall_time)
        self.top_speed = _positive("top_speed", top_speed)
        self.wheel_radius = _positive("wheel_radius", wheel_radius)
        self.turn_gain = _nonnegative("turn_gain", turn_gain)
        self.speed_gain = _nonnegative("speed_gain", speed_gain)
        self.integral_gain = _nonnegative("integral_gain", integral_gain)
        self.chain_gain = _nonnegative("chain_gain", chain_gain)
        self.chain_stiffness = _nonnegative("chain_stiffness", chain_stiffness)
        self.wheel_inertia = _positive("wheel_inertia", wheel_inertia)
        self.wheel_friction = _nonnegative("wheel_friction", wheel_friction)
        self.internal_step = _positive("internal_step", internal_step)
        self.load_filter_steps = _nonnegative("load_filter_steps", load_filter_steps)
        self.load_filter_from = _nonnegative("load_filter_from", load_filter_from)
        self.integral_band = _nonnegative("integral_band", integral_band)
        n = self.n_wheels
        tau = [0.0] * n if initial_torque is None else _finite_list("initial_torque", initial_torque)
        if len(tau) != n or max(abs(v) for v in tau) > self.t_max:
            raise ValueError(f"initial_torque must be {n} torques within +-t_max, got {tau!r}")
        self.initial_torque = tuple(tau)
        self._sides_order = (right, left)
        self._params = _frozen([self.t_max, self.rise_rate, self.fall_rate, self.top_speed,
                                self.wheel_radius, self.turn_gain, self.speed_gain,
                                self.integral_gain, self.chain_gain, self.chain_stiffness,
                                self.wheel_inertia, self.wheel_friction, self.internal_step,
                                self.load_filter_steps, self.load_filter_from, self.integral_band,
                                self.n_wheels, *right, *left, len(right)])

    def initial_state(self) -> np.ndarray:
        """At rest, holding ``initial_torque`` (the equilibrium's wheel holding torques; zeros by
        default): each side's integral the mean of its wheels' torques, its chain springs what
        moves each wheel's share to its torque (for two wheels: half their difference), so that
        the outputs are those torques at zero speed error; the torques of the step before and
        the load estimates equal to them (a wheel at rest under its load)."""
        lay = self.layout
        x = np.zeros(lay["size"])
        t = self.initial_torque
        spring = 4
        for side, wheels in enumerate(self._sides_order):
            if len(wheels) == 2:
                front, rear = wheels
                x[2 + side], x[spring] = 0.5 * (t[front] + t[rear]), 0.5 * (t[front] - t[rear])
            else:
                x[2 + side] = share = sum(t[k] for k in wheels) / len(wheels)
                moved = 0.0
                for i, k in enumerate(wheels[:-1]):  # chain i moves torque from wheel i + 1 to wheel i
                    moved += t[k] - share
                    x[spring + i] = moved
            spring += len(wheels) - 1
        for k in range(self.n_wheels):
            x[lay["torque"] + k] = x[lay["torque_prev"] + k] = x[lay["load"] + k] = t[k]
        return x

    def torques(self, state) -> np.ndarray:
        start = self.layout["torque"]
        return np.asarray(state, dtype=float)[start:start + self.n_wheels]

    def speed_commands(self, state, accelerator) -> list:
        """Wheel speed commands (rad/s) of a state's ramped fractions at ``accelerator``."""
        scale = _speed_scale(self.top_speed, self.wheel_radius, _finite("accelerator", accelerator))
        f_right, f_left = float(state[0]) * scale, float(state[1]) * scale
        return [f_right if side == "right" else f_left for side in self.sides]

    def step(self, state, accelerator, linear, turn, dt, wheel_rates=None) -> np.ndarray:
        """The state after ``dt`` seconds, given the measured ``wheel_rates`` (rad/s, 4) at its
        start: the loop run internally over the next step (class docstring)."""
        x = _finite_list("state", state)
        if len(x) != self.layout["size"]:
            raise ValueError(f"state must have {self.layout['size']} entries, got {len(x)}")
        if wheel_rates is None:
            raise ValueError("the hydrostatic drive needs the wheel rates (rad/s)")
        w = _finite_list("wheel_rates", wheel_rates)
        if len(w) != self.n_wheels:
            raise ValueError(f"wheel_rates must have {self.n_wheels} entries, got {len(w)}")
        dt = _finite("dt", dt)
        if dt < 0.0:
            raise ValueError(f"dt must be non-negative, got {dt!r}")
        lin, trn, acc = finite_all(("linear", "turn", "accelerator"), linear, turn, accelerator)
        out = _copy(state, x)
        _hydro_step(self._params, out, acc, lin, trn, np.array(w, dtype=float), dt)
        return out


def _frozen(values) -> np.ndarray:
    """A model's parameters as the read-only float64 array its kernels take."""
    p = np.array(values, dtype=float)
    p.setflags(write=False)
    return p


def _nonnegative(name, value) -> float:
    value = _finite(name, value)
    if value < 0.0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return value




# -- the two models ------------------------------------------------------------------------------
_POSITIVE, _NONNEG = POSITIVE, NONNEG
#: the default of ``integral_band`` when the machine file has none (rad/s; the value the shipped
#: machines calibrate, data/cat262c.toml)
INTEGRAL_BAND = 0.1


def _wheel(name) -> Callable:
    """The default of a quantity of the plant's wheel: :func:`_wheel_model` of the machine's ``[wheels]``."""
    return lambda machine: _wheel_model(tables(machine)["wheels"])[name]


#: the parameters both models have
COMMON = {
    "t_max": Parameter("N.m", "Maximum torque per wheel Tmax; also the torque ramp's full scale", key="t_max",
                       **_POSITIVE),
    "rise_time": Parameter("s", "Ramp time from 0 to full scale while the magnitude grows (thesis 0.2 s)",
                           key="rise_time", **_POSITIVE),
    "fall_time": Parameter("s", "Ramp time from full scale to 0 while the magnitude shrinks (thesis 0.1 s)",
                           key="fall_time", **_POSITIVE),
}


def _hydro_entry(ctx_ptr, t, h):  # the FMU step (DriveModel.entry)
    return fmu_step(ctx_ptr, h, _hydro_advance)


register(DriveModel(
    "hydrostatic", "speed-controlled hydraulic motors (joystick -> ramped wheel speed, PI, torque limit)",
    parameters={
        **COMMON,
        "top_speed": Parameter("m/s", "Hydrostatic: ground speed at accelerator 1, straight", key="top_speed",
                               **_POSITIVE),
        "wheel_radius": Parameter("m", "Hydrostatic: wheel radius converting top_speed to a wheel speed",
                                  fallback=_wheel("wheel_radius"), **_POSITIVE),
        "turn_gain": Parameter("1", "Hydrostatic: side speed fraction per unit turn deflection", key="turn_gain",
                               **_NONNEG),
        "speed_gain": Parameter("N.m.s/rad", "Hydrostatic: proportional gain of each motor's speed loop, per wheel",
                                key="speed_gain", **_NONNEG),
        "integral_gain": Parameter("N.m/rad", "Hydrostatic: integral gain of each motor's speed loop",
                                   key="integral_gain", **_NONNEG),
        "chain_gain": Parameter("N.m.s/rad", "Hydrostatic: damping of the chain coupling a side's wheels",
                                key="chain_gain", **_NONNEG),
        "chain_stiffness": Parameter("N.m/rad", "Hydrostatic: stiffness of the chain coupling a side's wheels",
                                     key="chain_stiffness", **_NONNEG),
        "wheel_inertia": Parameter("kg.m2", "Hydrostatic: inertia of a wheel about its axle in the drive's wheel model",
                                   fallback=_wheel("wheel_inertia"), **_POSITIVE),
        "wheel_friction": Parameter("N.m.s/rad", "Hydrostatic: viscous friction of a wheel joint in the drive's "
                                    "wheel model (the plant's)", fallback=_wheel("wheel_friction"), **_NONNEG),
        # 1e-5 s: the scenarios' shortest step (harness.scenarios.MIN_STEP); below, only slower
        "internal_step": Parameter("s", "Hydrostatic: longest internal step of the motors' loop within a "
                                   "communication step", key="internal_step", lo=1e-5),
        "load_filter_steps": Parameter("1", "Hydrostatic: time constant of the low-pass filter of the wheel load "
                                       "estimates, in communication steps (0: none), at steps from load_filter_from on",
                                       key="load_filter_steps", **_NONNEG),
        "load_filter_from": Parameter("s", "Hydrostatic: step from which the load filter spans load_filter_steps "
                                      "steps; below, proportionally fewer (0: always)", key="load_filter_from",
                                      **_NONNEG),
        "integral_band": Parameter("rad/s", "Hydrostatic: the speed loop's integral is held while the motor brakes "
                                   "wheels running ahead of their command by more than this (a stop), so the drive "
                                   "holds them where they stop", key="integral_band",
                                   fallback=INTEGRAL_BAND, **_NONNEG),
    },
    per_wheel={"initial_torque": Parameter("N.m", "Hydrostatic: torque the drive holds the {wheel} wheel with at "
                                           "the start (the equilibrium's holding torque; 0: none)", fallback=0.0)},
    build=lambda v, sides, axles: HydrostaticDrive(**v, sides=sides, axles=axles),
    advance=_hydro_advance, entry=_hydro_entry))


def _torque_entry(ctx_ptr, t, h):  # the FMU step (DriveModel.entry)
    return fmu_step(ctx_ptr, h, _torque_advance)


register(DriveModel(
    "torque", "the thesis's torque model (joystick -> ramped torque; viscous c in the wheel joints)",
    parameters=COMMON, build=lambda v, sides, axles: Drivetrain(**v, sides=sides),
    advance=_torque_advance, entry=_torque_entry))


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
