"""Arm joint PID controller of the thesis (§3.2.3, eq. 3.2). No FMI: one compiled kernel per
update (numba, no fastmath: IEEE results, the operations of the readable Python it replaced).

Control law (eq. 3.2), with e = q_ref - q::

    tau = Kp e + Kd de/dt + Ki integral(e dt) - c qd

* ``de/dt = -qd``: the reference is held constant between controller updates (zero-order
  hold), so the error rate is minus the measured joint rate. Using the measured rate (not a
  finite difference of e) also avoids the derivative kick of a reference step.
* ``c`` is the arm viscous-friction term of eq. 3.2. Its default is 0 because the plant
  (ssmm_core's arm joint) already models the joint friction; set it only for a plant without it.
* Thesis gains: ``Kp = (l/2) m_arm g + l m_load g`` (the torque that holds the loaded arm
  horizontal), ``Kd = 0.5 Kp T``, ``Ki = Kp / (2 T)`` (Ziegler-Nichols style), T the dead time.

Default dead time ``T = 2.0 s`` (the thesis gives no number), calibrated on the arm sag of thesis
fig. 4.14 (≈ 0.5° while the base accelerates in the straight run): ``ssmm calibrate
T=1 T=1.5 T=2 T=3`` measures 1.29°, 1.04°, 0.87°, 0.69° (the larger Kd = 0.5 Kp T holds the arm
stiffer against the base's acceleration). T = 2 s is the shortest in the report's 0.25-1° band;
longer ones sag less but make Ki = Kp/(2T) so small that a reference step takes tens of seconds.
Stability bounds T from below: for the rigid arm, ``J qdd = tau - c_joint qd - gravity``, the
closed loop ``J s^3 + (Kd + c) s^2 + Kp s + Ki`` is stable only if ``(Kd + c) Kp > J Ki``; with
the thesis gains and c = 0 that is ``Kp T^2 > J``, i.e. ``T > sqrt(J / Kp)`` ≈ 0.47 s unloaded
(J ≈ 3760 kg m^2 about the joint, Kp ≈ 16.7 kN m/rad) and ≈ 0.52 s with 400 kg at the tip
(J ≈ 8120, Kp ≈ 29.7 kN m/rad). T = 0.1 s is unstable (closed-loop poles at +1.0 ± 2.9j even with
the 500 N m s/rad joint friction); T = 1 s is underdamped (damping ratio ≈ 0.46 unloaded, 0.37
loaded); T = 2 s has real poles (-3.4, -0.83, -0.40 1/s unloaded; -2.3, -1.0, -0.39 loaded).

Saturation and anti-windup: the output is clipped to ``±torque_limit``. Anti-windup is
conditional integration (clamping): over a step the integral is frozen when the unclipped output
is beyond the limit and the error would push it further out (``sign(e) == sign(excess)``, valid
because Ki ≥ 0); in addition ``|Ki * integral|`` is clamped to ``torque_limit``.

State: a plain float array ``[integral]`` (rad s), created by :meth:`ArmPid.initial_state`;
:meth:`ArmPid.step` returns a new array and never mutates its input. The FMU's allocation-free
entry points are :meth:`ArmPid.advance` (the state in place; a status instead of an exception)
and :meth:`ArmPid.output` (the torque; NaN for a non-finite input), on a float64 ``inputs``
array ordered as :data:`INPUT_NAMES`.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

from .ports import NONNEG, POSITIVE, Port, parameter, tables
from ..engine.checks import finite as _finite, finite_all, nonneg as _nonneg, positive as _positive

#: the ``[arm_pid]`` keys of a machine file (each a number, or a list of one per joint) and
#: their defaults when the file leaves them out (the dead time: see the module docstring; the
#: Cat 262C's torque limit; no friction term; g: None, the file's gravity)
FILE_DEFAULTS = {"dead_time": 2.0, "torque_limit": 50_000.0, "friction": 0.0, "g": None}
#: numba options of the kernels: those of ``kernels.JIT`` (a test checks they agree), not
#: imported from there because the PID FMU does not need the dynamics kernels' import
JIT = dict(cache=True, error_model="numpy")
#: the entries of the ``inputs`` array of :meth:`ArmPid.advance` and :meth:`ArmPid.output`:
#: reference angle, measured angle (rad), measured rate (rad/s); status k + 1 names entry k
INPUT_NAMES = ("q_ref", "q", "qd")
#: :meth:`ArmPid.advance` statuses other than 0 (done) and k + 1 (``inputs[k]`` is not finite)
BAD_DT, BAD_STATE, BAD_SHAPE = -1, -2, -3
# the parameter array of the kernels
_I_KP, _I_KD, _I_KI, _I_C, _I_LIMIT = range(5)
_FLOAT64 = np.dtype(float)


def status_message(status: int) -> str:
    """What a nonzero status of :meth:`ArmPid.advance` means, naming the input."""
    if 1 <= status <= len(INPUT_NAMES):
        return f"input {INPUT_NAMES[status - 1]} is not finite"
    return {BAD_DT: "dt must be finite and non-negative", BAD_STATE: "the state is not finite",
            BAD_SHAPE: f"state (1,) or inputs ({len(INPUT_NAMES)},) has the wrong shape",
            0: "done"}.get(status, f"unknown status {status}")


def pid_gains(arm_length, arm_mass, load_mass, dead_time, g):
    """Thesis gains ``(Kp, Kd, Ki)`` of §3.2.3.

    ``Kp = (l/2) m_arm g + l m_load g`` (N m/rad), ``Kd = 0.5 Kp T`` (N m s/rad),
    ``Ki = Kp / (2 T)`` (N m/(rad s)). Raises ValueError naming the offending argument for
    non-finite values, ``arm_length <= 0``, negative masses, zero total mass, ``dead_time <= 0``
    or ``g <= 0``.
    """
    l = _positive("arm_length", arm_length)
    m_arm = _nonneg("arm_mass", arm_mass)
    m_load = _nonneg("load_mass", load_mass)
    T = _positive("dead_time", dead_time)
    g = _positive("g", g)
    if m_arm + m_load <= 0.0:
        raise ValueError("arm_mass + load_mass must be positive (Kp would be zero)")
    kp = 0.5 * l * m_arm * g + l * m_load * g
    return kp, 0.5 * kp * T, kp / (2.0 * T)


@njit(**JIT)
def _saturate(u, lim):
    """``min(max(u, -lim), lim)`` with Python's comparisons (the same result for NaN)."""
    v = -lim if -lim > u else u
    return lim if lim < v else v


@njit(**JIT)
def _law(p, integral, q_ref, q, qd):
    """(error, unclipped torque) of eq. 3.2."""
    e = q_ref - q
    return e, p[_I_KP] * e - (p[_I_KD] + p[_I_C]) * qd + p[_I_KI] * integral


@njit(**JIT)
def _torque(p, integral, q_ref, q, qd):
    """Saturated torque (N m) of :meth:`ArmPid.torque`."""
    return _saturate(_law(p, integral, q_ref, q, qd)[1], p[_I_LIMIT])


@njit(**JIT)
def _update(p, integral, q_ref, q, qd, dt):
    """(torque at the start of the step, integral at its end): see :meth:`ArmPid.step`."""
    e, u = _law(p, integral, q_ref, q, qd)
    lim = p[_I_LIMIT]
    tau = _saturate(u, lim)
    winding = (u > lim and e > 0.0) or (u < -lim and e < 0.0)
    if not winding and p[_I_KI] > 0.0:
        integral += e * dt
        integral = _saturate(integral, lim / p[_I_KI])
    return tau, integral


@njit(**JIT)
def _refusal(state, inputs, dt):
    """The status ``advance`` refuses a step with (0: none): shapes, inputs, dt, then state."""
    if state.shape[0] != 1 or inputs.shape[0] != 3:
        return BAD_SHAPE
    for k in range(3):
        if not math.isfinite(inputs[k]):
            return k + 1
    if not (math.isfinite(dt) and dt >= 0.0):
        return BAD_DT
    if not math.isfinite(state[0]):
        return BAD_STATE
    return 0


@njit(**JIT)
def _advance(p, state, inputs, dt):
    """:meth:`ArmPid.advance`: status, ``state`` (1,) in place."""
    status = _refusal(state, inputs, dt)
    if status == 0:
        state[0] = _update(p, state[0], inputs[0], inputs[1], inputs[2], dt)[1]
    return status


@njit(**JIT)
def _output(p, state, inputs):
    """:meth:`ArmPid.output`: the torque (N m), NaN where ``advance`` would refuse the step."""
    if _refusal(state, inputs, 0.0) != 0:
        return math.nan
    return _torque(p, state[0], inputs[0], inputs[1], inputs[2])


@dataclasses.dataclass(frozen=True)
class ArmPid:
    """PID of eq. 3.2 with output saturation and conditional-integration anti-windup.

    Kp (N m/rad), Kd (N m s/rad), Ki (N m/(rad s)), c (N m s/rad, eq. 3.2 friction term, default
    0: see module docstring), torque_limit (keyword; N m, symmetric, > 0, ``math.inf`` for none).
    """

    Kp: float
    Kd: float
    Ki: float
    c: float = 0.0
    torque_limit: float = dataclasses.field(kw_only=True)
    #: the gains and limit as the read-only float64 array of the kernels (derived: not compared)
    _params: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self):
        for name in ("Kp", "Kd", "Ki", "c"):
            object.__setattr__(self, name, _nonneg(name, getattr(self, name)))
        lim = float(self.torque_limit)
        if math.isnan(lim) or lim <= 0.0:
            raise ValueError(f"torque_limit must be positive, got {lim!r}")
        object.__setattr__(self, "torque_limit", lim)
        params = np.array([self.Kp, self.Kd, self.Ki, self.c, lim])
        params.setflags(write=False)
        object.__setattr__(self, "_params", params)

    @classmethod
    def from_thesis(cls, arm_length, arm_mass, load_mass, dead_time, g, c=0.0, *, torque_limit) -> "ArmPid":
        """Controller with the thesis gains :func:`pid_gains`."""
        kp, kd, ki = pid_gains(arm_length, arm_mass, load_mass, dead_time, g)
        return cls(kp, kd, ki, c, torque_limit=torque_limit)

    def initial_state(self, torque=0.0) -> np.ndarray:
        """State ``[integral]`` whose integral term alone gives ``torque`` (bumpless start).

        With Ki = 0 the integral is 0 whatever ``torque``.
        """
        tau0 = _finite("torque", torque)
        if abs(tau0) > self.torque_limit:
            raise ValueError(f"initial torque {tau0!r} exceeds torque_limit {self.torque_limit!r}")
        return np.array([tau0 / self.Ki if self.Ki > 0.0 else 0.0])

    def torque(self, state, q_ref, q, qd) -> float:
        """Saturated output torque (N m) for the current state and inputs (direct feedthrough)."""
        integral = self._check_state(state)
        q_ref, q, qd = finite_all(("q_ref", "q", "qd"), q_ref, q, qd)
        return _torque(self._params, integral, q_ref, q, qd)

    def step(self, state, q_ref, q, qd, dt):
        """One controller update over ``dt`` seconds with inputs held constant.

        Returns ``(tau, new_state)``: ``tau`` is the saturated torque for the inputs at the
        start of the step (to be applied over the step), ``new_state`` the state at its end
        (integral advanced by ``e dt`` unless anti-windup freezes it). Raises ValueError for
        non-finite inputs/state or ``dt < 0``.
        """
        integral = self._check_state(state)
        q_ref, q, qd, dt = finite_all(("q_ref", "q", "qd", "dt"), q_ref, q, qd, dt)
        if dt < 0.0:
            raise ValueError(f"dt must be non-negative, got {dt!r}")
        tau, integral = _update(self._params, integral, q_ref, q, qd, dt)
        return tau, np.array([integral])

    def advance(self, state, inputs, dt) -> int:
        """:meth:`step` in place, allocation-free: ``state`` float64 (1,) (the integral) updated,
        ``inputs`` float64 (3,) as :data:`INPUT_NAMES`, dt in s. Returns 0, or the status of a
        refused step (:func:`status_message`) with ``state`` unchanged. The torque of the step
        is :meth:`output` of the state and inputs before it."""
        return _advance(self._params, state, inputs, dt)

    def output(self, state, inputs) -> float:
        """:meth:`torque` (N m) of ``state`` (1,) and ``inputs`` (3,) float64 arrays as
        :meth:`advance` takes them; NaN (no exception) when an input or the state is not
        finite or a shape is wrong, the status :meth:`advance` would refuse the step with."""
        return _output(self._params, state, inputs)

    @staticmethod
    def _check_state(state) -> float:
        if state.__class__ is np.ndarray and state.shape == (1,) and state.dtype is _FLOAT64:
            return _finite("state[0] (integral)", state.item())  # the usual state, quickly
        try:
            (integral,) = state  # a 1-entry array or sequence (no numpy call: runs every step)
        except (TypeError, ValueError):
            integral = None
        if integral is None or isinstance(integral, (np.ndarray, list, tuple)):
            raise ValueError(f"PID state must have shape (1,), got {np.shape(state)}")
        return _finite("state[0] (integral)", integral)


#: the PID's inputs, in the order of :data:`INPUT_NAMES` (the FMU reads them as one array)
INPUTS = (
    Port("reference", "input", "rad", "Reference angle of the arm joint", start=0.0),
    Port("angle", "input", "rad", "Measured angle of the arm joint", start=0.0),
    Port("rate", "input", "rad/s", "Measured angular rate of the arm joint", start=0.0),
)


def ports(machine, joint: int = 1) -> list:
    """Every variable of the PID FMU of arm joint ``joint`` (1-based) of ``machine`` (a Machine or
    its parameter dictionary), declared once: the inputs, the torque output (direct feedthrough
    from the inputs), the Boolean ``use_thesis_gains`` and the Real parameters. The defaults are
    the machine's: the gain rule's length and mass those of the links the joint carries (from it
    to the tip), dead time, torque limit, friction and g from its ``[arm_pid]`` (a number, or a
    list with one value per joint; g: the file's gravity, dead time, torque limit and friction:
    :data:`FILE_DEFAULTS` when the file has none); Kp, Kd, Ki the thesis rule's unloaded gains."""
    params = tables(machine)
    arm, cfg = params["arm"], params.get("arm_pid", {})
    j = joint - 1

    def pick(key):
        default = FILE_DEFAULTS[key]
        value = cfg.get(key, float(np.linalg.norm(params["gravity"])) if key == "g" else default)
        return float(value[j] if isinstance(value, list) else value)

    arm_length, arm_mass = float(sum(arm["lengths"][j:])), float(sum(arm["masses"][j:]))
    dead_time, g = pick("dead_time"), pick("g")
    kp, kd, ki = pid_gains(arm_length, arm_mass, 0.0, dead_time, g)
    limit = pick("torque_limit")
    return [
        *INPUTS,
        Port("torque", "output", "N.m", "Arm joint torque command (saturated PID output)", start=0.0,
             depends_on=tuple(p.name for p in INPUTS), nominal=limit),
        parameter("use_thesis_gains", None, "Compute Kp, Kd, Ki from the thesis rule (true) or use the Kp, Kd, Ki "
                  "parameters", True, "Boolean"),
        parameter("arm_length", "m", "Arm length l (thesis gain rule)", arm_length, **POSITIVE),
        parameter("arm_mass", "kg", "Arm mass m_arm (thesis gain rule)", arm_mass, **POSITIVE),
        parameter("load_mass", "kg", "Load mass at the arm tip m_load (thesis gain rule; 400 kg in the loaded tests)",
                  0.0, **NONNEG),
        parameter("dead_time", "s", "Dead time T of the gain rule Kd = 0.5 Kp T, Ki = Kp/(2T); must be positive",
                  dead_time, **POSITIVE),
        parameter("g", "m/s2", "Gravitational acceleration (thesis gain rule)", g, **POSITIVE),
        parameter("Kp", "N.m/rad", "Proportional gain, used only when use_thesis_gains is false", kp, **NONNEG),
        parameter("Kd", "N.m.s/rad", "Derivative gain, used only when use_thesis_gains is false", kd, **NONNEG),
        parameter("Ki", "N.m/(rad.s)", "Integral gain, used only when use_thesis_gains is false", ki, **NONNEG),
        parameter("friction", "N.m.s/rad", "Viscous friction term c of eq. 3.2 (0: the plant models joint friction)",
                  pick("friction"), **NONNEG),
        parameter("torque_limit", "N.m", "Symmetric limit of the output torque", limit, **POSITIVE),
        parameter("initial_torque", "N.m", "Torque the integral term holds at the start (integral preset)", 0.0),
    ]


def pid_from_parameters(values: dict, defaults: dict):
    """``(ArmPid, initial state)`` of FMU parameter values (the Real parameters of :func:`ports`
    and ``use_thesis_gains``; missing ones take their default: ``defaults``, name -> (unit,
    default, description) of a machine's joint, ``Machine.pid_parameters``); ValueError naming a
    bad one."""
    v = {name: values.get(name, default) for name, (_, default, _) in defaults.items()}
    for name, value in v.items():  # also those the chosen gain rule ignores
        if not math.isfinite(value):
            raise ValueError(f"parameter '{name}' must be finite, got {value!r}")
    if v["dead_time"] <= 0.0:
        raise ValueError(f"parameter 'dead_time' must be positive, got {v['dead_time']!r}")
    if values.get("use_thesis_gains", True):
        ctrl = ArmPid.from_thesis(v["arm_length"], v["arm_mass"], v["load_mass"], v["dead_time"], v["g"],
                                  c=v["friction"], torque_limit=v["torque_limit"])
    else:
        ctrl = ArmPid(v["Kp"], v["Kd"], v["Ki"], v["friction"], torque_limit=v["torque_limit"])
    return ctrl, ctrl.initial_state(v["initial_torque"])
