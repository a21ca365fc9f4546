"""Time signals given by breakpoints: what a scenario feeds the machine (joystick, arm reference,
terrain plane), played by the scenario-signal FMU.

A signal is a list of ``(t, value)`` breakpoints with increasing (or repeated) t: linear in
between, constant before the first and after the last, as ``numpy.interp`` evaluates it (so the
FMU and a run without it give the same numbers). A set of named signals serialises to one JSON
text, the FMU's ``signals`` parameter::

    {"joystick.linear": [[0, 0], [2, 0], [2.4, 1]], "arm.reference": [[0, -0.5236]]}
"""
from __future__ import annotations

import json
import math

import numpy as np

from .drivetrain.common import JOYSTICK_RANGES as _JOYSTICK
from .ports import Port, parameter

#: the signal FMU's outputs (no inputs): what a scenario feeds the machine. The joystick's have
#: the drive's input ranges: breakpoints outside them are refused (:meth:`Signals.check`), so
#: the outputs, linear in between, stay inside
OUTPUTS = (
    Port("joystick.accelerator", "output", "1", "Accelerator (throttle) of the joystick, 0..1", start=0.0,
         **_JOYSTICK["joystick.accelerator"]),
    Port("joystick.linear", "output", "1", "Forward/backward joystick deflection, -1..1", start=0.0,
         **_JOYSTICK["joystick.linear"]),
    Port("joystick.turn", "output", "1", "Turn joystick deflection, -1..1 (positive: left wheels forward, a clockwise turn seen from above)", start=0.0,
         **_JOYSTICK["joystick.turn"]),
    Port("arm.reference", "output", "rad", "Reference angle of the arm joint", start=0.0),
    Port("terrain.normal.x", "output", "1", "x component of the ground plane normal", start=0.0),
    Port("terrain.normal.y", "output", "1", "y component of the ground plane normal", start=0.0),
    Port("terrain.normal.z", "output", "1", "z component of the ground plane normal", start=1.0),
    Port("terrain.offset", "output", "m", "Offset rho of the ground plane n.P = rho", start=0.0),
)


def ports(machine=None) -> list:
    """Every variable of the signal FMU (the same for every machine): the :data:`OUTPUTS` and
    the String parameter ``signals``."""
    return [*OUTPUTS, parameter("signals", None, 'Breakpoints of each output, JSON {"name": [[t, value], ...]} '
                                "(s, output unit); linear in between, constant outside", "{}", "String")]


class Signals:
    """Named breakpoint signals; ``at(t)`` gives every value at time t (s)."""

    def __init__(self, signals: dict):
        self._tables = {}
        for name, points in signals.items():
            t, v = _breakpoints(name, points)
            self._tables[name] = (t, v)

    @property
    def names(self) -> list:
        return list(self._tables)

    def check(self, ports) -> None:
        """ValueError naming the first signal with a breakpoint value outside the range of its
        port among ``ports`` (:data:`OUTPUTS`): the values between breakpoints then stay inside."""
        by_name = {p.name: p for p in ports}
        for name, (_, values) in self._tables.items():
            port = by_name.get(name)
            bad = [v for v in values if port is not None and not port.admits(v)]
            if bad:
                raise ValueError(f"signal {name!r} must be {port.range_text()}, got {float(bad[0])!r}")

    def at(self, t: float) -> dict:
        return {name: float(np.interp(t, tv[0], tv[1])) for name, tv in self._tables.items()}

    def packed(self):
        """``(times, values, offsets)``: every signal's breakpoints end to end (float64; signal k
        is ``times[offsets[k]:offsets[k + 1]]``), in the order of :attr:`names`, for compiled
        code (``native_step.signals_step``, which evaluates them with ``np.interp`` too)."""
        tables = list(self._tables.values())
        offsets = np.cumsum([0] + [len(t) for t, _ in tables]).astype(np.int64)
        if not tables:
            return np.zeros(0), np.zeros(0), offsets
        return np.concatenate([t for t, _ in tables]), np.concatenate([v for _, v in tables]), offsets

    def to_json(self) -> str:
        return json.dumps({n: [[float(a), float(b)] for a, b in zip(*tv)] for n, tv in self._tables.items()})

    @classmethod
    def from_json(cls, text: str) -> "Signals":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"signals: not JSON ({exc})") from exc
        if not isinstance(data, dict):
            raise ValueError("signals: expected a JSON object {name: [[t, value], ...]}")
        return cls(data)


def _breakpoints(name, points):
    try:
        array = np.array(points, dtype=float).reshape(-1, 2)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"signal {name!r}: expected [[t, value], ...], got {points!r}") from exc
    if len(array) == 0:
        raise ValueError(f"signal {name!r} has no breakpoints")
    if not all(math.isfinite(x) for x in array.ravel()):
        raise ValueError(f"signal {name!r}: breakpoints must be finite numbers")
    if np.any(np.diff(array[:, 0]) < 0):
        raise ValueError(f"signal {name!r}: breakpoint times must not decrease")
    return array[:, 0].copy(), array[:, 1].copy()
