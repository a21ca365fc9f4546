"""The normal-force kernels of the contact laws (their schema: :mod:`ssmm_core.engine.contact_laws`).

A law gives the normal force ``N`` of a contact point at depth ``δ < 0`` (m) and depth rate
``δ̇`` (m/s) and the depth factor ``g`` that scales the point's tangential spring-damper,
``f_t = -g (Kt u + Dt u̇)``; the friction cone ``|f_t| <= μ N`` and the deformation state are
the same for every law (thesis §2.3.1, spatial_v2 semantics). The contact loop
(:func:`~.contact.contact_law`) calls :func:`_normal_force`, which branches on the law number
packed with the constants (``TreeArrays.law``). A law's kernel has the law's name.
"""
from __future__ import annotations

import math

from numba import njit

from .buffers import JIT


@njit(inline="always", **JIT)
def hunt_crossley(delta, ddelta, K, D):
    """The thesis law (§2.3.1, eq. 2.9): ``N = sqrt(-δ) (-K δ - D δ̇)``, g = sqrt(-δ): a
    nonlinear Hunt-Crossley-type law, ``N = K (-δ)^1.5`` at rest (K in N/m^1.5, D in N s/m^1.5)."""
    g = math.sqrt(-delta)
    return g * (-K * delta - D * ddelta), g


@njit(inline="always", **JIT)
def kelvin_voigt(delta, ddelta, K, D):
    """The linear Kelvin-Voigt spring-damper: ``N = -K δ - D δ̇``, g = 1 (K in N/m, D in N s/m);
    the contact loop keeps N only where it pushes, N = max(0, -K δ - D δ̇)."""
    return -K * delta - D * ddelta, 1.0


@njit(inline="always", **JIT)
def _normal_force(law, delta, ddelta, K, D):
    """(N, g) of law number ``law`` (its index in ``contact_laws.LAWS``) at depth δ < 0."""
    if law == 1:
        return kelvin_voigt(delta, ddelta, K, D)
    return hunt_crossley(delta, ddelta, K, D)
