"""The contact laws, declared once (:data:`LAWS`): each law's name, description, constants
(unit, default, range, description), where its constants live in the machine file and the plant
FMU, and its static sinkage. Each law's normal-force kernel is the function of its name in
:mod:`ssmm_core.kernels.laws` (looked up when needed: the modules that only read machine files,
the drivetrain's and the arm PID's FMUs among them, import no kernels). Adding a law: its kernel,
its branch in ``kernels.laws._normal_force``, its entry here (docs/machines.md, "Adding a
contact law").
"""
from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Constant:
    """One constant of a law: its key (``K``), FMI unit, default (0 for Kt, Dt: equal to K,
    D), description and range (``positive``: > 0, else >= 0)."""

    key: str
    unit: str
    default: float
    description: str
    positive: bool = False


@dataclasses.dataclass(frozen=True)
class ContactLaw:
    """A contact law: ``name`` (the machine file's ``[contact] law``), ``description``,
    ``constants`` (K, D, Kt, Dt in its units),
    ``table``: where its constants live, the machine file's ``[contact]`` table ("") or its
    sub-table ``[contact.NAME]``, the plant FMU parameters ``contact.K`` or ``contact.NAME.K``
    (a law of other units has parameters of its own: an FMU parameter has one unit), and
    ``exponent``: at rest ``N = K (-δ)^exponent``, so one point carrying F sinks by
    ``(F / K)^(1 / exponent)``."""

    name: str
    description: str
    constants: tuple
    table: str
    exponent: float

    @property
    def kernel(self):
        """The law's normal-force kernel, ``(N, g) = kernel(δ, δ̇, K, D)`` (compiled, callable
        from Python)."""
        from ..kernels import laws

        return getattr(laws, self.name)

    @property
    def number(self) -> int:
        """The law's number in the packed tree (its branch in ``kernels.laws._normal_force``)."""
        return list(LAWS).index(self.name)

    def parameter(self, key: str) -> str:
        """The plant FMU parameter of constant ``key``: ``contact.K``, ``contact.kelvin_voigt.K``."""
        return ".".join(["contact", *filter(None, [self.table]), key])

    def sinkage(self, force: float, K: float) -> float:
        """Static depth (m) of one point carrying ``force`` (N) on ground of stiffness K."""
        return (force / K) ** (1.0 / self.exponent)


def _constants(unit, what, K, D):
    """K, D (defaults), Kt, Dt of a law whose stiffness is in N/``unit`` (``what``: its equation)."""
    return (Constant("K", f"N/{unit}", K, f"Ground normal stiffness K of {what}", True),
            Constant("D", f"N.s/{unit}", D, f"Ground normal damping D of {what}"),
            Constant("Kt", f"N/{unit}", 0.0, "Tangential stiffness Kt of eq. 2.12 (0: equal to K)"),
            Constant("Dt", f"N.s/{unit}", 0.0, "Tangential damping Dt of eq. 2.12 (0: equal to D)"))


#: the contact laws by name, the default first (its number is its index)
LAWS = {law.name: law for law in (
    ContactLaw("hunt_crossley", "the thesis's nonlinear law N = sqrt(-d)(-K d - D d') (eq. 2.9; "
               "Hunt-Crossley type: N = K (-d)^1.5 at rest), tangential force scaled by sqrt(-d)",
               _constants("m1.5", "eq. 2.9", 1.0e6, 1000.0), "", 1.5),
    # defaults: the thesis law's tangent stiffness 1.5 K sqrt(d) and damping D sqrt(d) at the
    # Cat's static sinkage of about 2 cm
    ContactLaw("kelvin_voigt", "the linear spring-damper N = -K d - D d', tangential force unscaled",
               _constants("m", "the linear law N = -K d - D d'", 2.0e5, 150.0),
               "kelvin_voigt", 1.0),
)}
#: the law of a machine file without ``[contact] law``
DEFAULT_LAW = "hunt_crossley"


def law(name: str) -> ContactLaw:
    """The law called ``name``; ValueError listing the laws otherwise."""
    if name not in LAWS:
        raise ValueError(f"contact law must be one of {', '.join(map(repr, LAWS))}, got {name!r}")
    return LAWS[name]
