"""The units the project knows, declared once: read by the scenario parser
(``harness.scenarios.to_si``: ``"-30 deg"`` -> rad) and the FMU model-description writer
(``fmu_src/_model_description.py``, given the FMU's bundled copy as ``SsmmSlave.UNITS``:
``<Unit>``, ``<BaseUnit>``, ``<DisplayUnit>``).

Names are Modelica-style (``N.m``, ``rad/s``, ``m/s2``, ``1`` for dimensionless), the spelling
FMI 2.0 tools expect. Every quantity in the code is in one of the :data:`SI` units; the
:data:`SCALED` units are accepted from users and, where marked, offered as FMI display units.
"""
from __future__ import annotations

import math

#: SI unit -> integer exponents of the FMI base units (kg, m, s, A, K, mol, cd, rad); None for a
#: unit FMI 2.0 can only name (m^1.5 has no integer exponent: a ``<Unit>`` without ``<BaseUnit>``)
SI: dict[str, dict | None] = {
    "1": {},
    "s": {"s": 1},
    "m": {"m": 1},
    "kg": {"kg": 1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "rad.s": {"rad": 1, "s": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "N.m/(rad.s)": {"kg": 1, "m": 2, "s": -3, "rad": -1},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "kg.m2": {"kg": 1, "m": 2},
    "kg/m3": {"kg": 1, "m": -3},
    "W": {"kg": 1, "m": 2, "s": -3},
    "Hz": {"s": -1},
    # compliant-contact constants of eq. 2.9
    "N/m1.5": None,
    "N.s/m1.5": None,
}

_DEG = math.pi / 180

#: other unit -> (its SI unit, factor to SI, shown as an FMI DisplayUnit of the SI unit)
SCALED: dict[str, tuple[str, float, bool]] = {
    "ms": ("s", 1e-3, False), "min": ("s", 60.0, False),
    "deg": ("rad", _DEG, True), "deg/s": ("rad/s", _DEG, True), "deg/s2": ("rad/s2", _DEG, True),
    "t": ("kg", 1000.0, False),
    "cm": ("m", 1e-2, False), "mm": ("m", 1e-3, False),
    "km/h": ("m/s", 1 / 3.6, False),
    "kN.m": ("N.m", 1e3, False),
    "kN/m1.5": ("N/m1.5", 1e3, False),
}


def to_si_factor(unit: str) -> tuple[str, float]:
    """``(SI unit, factor to SI)`` of a known unit; KeyError for an unknown one."""
    if unit in SI:
        return unit, 1.0
    si, factor, _ = SCALED[unit]
    return si, factor


def display_units(si: str) -> dict[str, float]:
    """FMI display units of ``si``: name -> factor (display value = factor * SI value)."""
    return {u: 1.0 / factor for u, (base, factor, shown) in SCALED.items() if base == si and shown}
