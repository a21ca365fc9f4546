"""Rigid-body inertia tensors as a machine file writes them, and their arithmetic.

A machine file gives a body's rotational inertia about its centre of mass, in the body's frame,
as six numbers ``[ixx, iyy, izz, ixy, ixz, iyz]`` (kg m^2; the order and the signs of URDF's
``<inertia>``: the products are the tensor's off-diagonal entries, ``I = [[ixx, ixy, ixz],
[ixy, iyy, iyz], [ixz, iyz, izz]]``). The keys (docs/machines.md): ``[base] inertia``,
``[wheels] inertia`` (one for every wheel, or a list of one per wheel) and ``[wheels] mass``
(else the mass of ``density``),
``[arm] inertias`` and ``[arm] coms`` (one per link). Missing keys keep the derived values of
:mod:`ssmm_core.engine.model` (a uniform box, solid cylinders), bit for bit.

Here: :func:`tensor` / :func:`six` (the two forms), :func:`problem` (why six numbers are not an
inertia tensor: symmetric positive definite with principal moments obeying the triangle
inequality), :func:`combine` (masses, centres of mass and tensors of rigidly joined parts,
parallel-axis theorem) and the wheels' mass and inertia of a ``[wheels]`` table.
"""
from __future__ import annotations

import math

import numpy as np

#: the order of the six numbers
KEYS = ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")
#: relative tolerance of the triangle inequality (a thin rod or a flat plate sits on its edge)
TRIANGLE_TOLERANCE = 1e-9


def tensor(values) -> np.ndarray:
    """The symmetric 3x3 tensor of ``[ixx, iyy, izz, ixy, ixz, iyz]``."""
    ixx, iyy, izz, ixy, ixz, iyz = (float(v) for v in values)
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def six(I) -> list:
    """``[ixx, iyy, izz, ixy, ixz, iyz]`` of a 3x3 tensor (symmetrised)."""
    I = 0.5 * (np.asarray(I, float) + np.asarray(I, float).T)
    return [float(I[0, 0]), float(I[1, 1]), float(I[2, 2]), float(I[0, 1]), float(I[0, 2]), float(I[1, 2])]


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def problem(values) -> str | None:
    """Why ``values`` is not an inertia tensor about a centre of mass (None if it is): six
    finite numbers, positive definite, each principal moment at most the sum of the other two."""
    if not (isinstance(values, (list, tuple)) and len(values) == 6 and all(map(_is_number, values))):
        return f"must be 6 numbers [{', '.join(KEYS)}] (kg m^2), got {values!r}"
    eig = np.linalg.eigvalsh(tensor(values))
    if eig[0] <= 0:
        return (f"not positive definite (principal moments {', '.join(f'{e:.6g}' for e in eig)} kg m^2), "
                f"got {list(values)!r}")
    if eig[2] > (eig[0] + eig[1]) * (1 + TRIANGLE_TOLERANCE):
        return (f"violates the triangle inequality: the largest principal moment {eig[2]:.6g} exceeds the sum "
                f"of the other two, {eig[0] + eig[1]:.6g} kg m^2 (no rigid body has it), got {list(values)!r}")
    return None


def combine(parts):
    """(mass, centre of mass, tensor about it) of rigidly joined parts, each ``(m, c, Ic)`` with
    c and Ic in one frame (Ic about the part's own centre of mass): the masses add, the centre
    of mass is their mean, the tensors move to it by the parallel-axis theorem
    ``I = Ic + m (|d|^2 1 - d d^T)``."""
    parts = [(float(m), np.asarray(c, float), np.asarray(I, float)) for m, c, I in parts if m > 0]
    if not parts:
        raise ValueError("no part has a mass")
    if len(parts) == 1:  # one part: its numbers as they are
        return parts[0]
    mass = sum(m for m, _, _ in parts)
    com = sum(m * c for m, c, _ in parts) / mass
    I = np.zeros((3, 3))
    for m, c, Ic in parts:
        d = c - com
        I += Ic + m * (d @ d * np.eye(3) - np.outer(d, d))
    return mass, com, I


def _per_wheel(value, k):
    """The entry of wheel k of a value given once for all wheels or as one per wheel."""
    return value[k] if isinstance(value, list) and value and isinstance(value[0], list) else value


def wheel_masses(wheels: dict) -> list:
    """The mass (kg) of each wheel of a ``[wheels]`` table: ``mass`` (a number, or one per
    wheel), else the solid cylinder ``pi r^2 w density``."""
    n = len(wheels["positions"])
    if "mass" in wheels:
        m = wheels["mass"]
        return [float(m[k]) for k in range(n)] if isinstance(m, list) else [float(m)] * n
    r, w, rho = (float(wheels[key]) for key in ("radius", "width", "density"))
    return [math.pi * r * r * w * rho] * n


def wheel_tensor(wheels: dict, k: int, mass: float, cylinder) -> np.ndarray:
    """Wheel k's tensor about its centre (in its frame): ``[wheels] inertia`` (once for every
    wheel, or one per wheel), else ``cylinder(mass)`` (the solid cylinder of the model)."""
    if "inertia" in wheels:
        return tensor(_per_wheel(wheels["inertia"], k))
    return cylinder(mass)


def wheel_spin_inertia(wheels: dict) -> float:
    """The wheels' inertia about their axle (y; kg m^2), the mean over the wheels: the
    ``[wheels] inertia``'s iyy, else the solid cylinder's ``m r^2 / 2``."""
    masses = wheel_masses(wheels)
    if "inertia" in wheels:
        return float(np.mean([tensor(_per_wheel(wheels["inertia"], k))[1, 1] for k in range(len(masses))]))
    r = float(wheels["radius"])
    if len(set(masses)) == 1:
        return 0.5 * masses[0] * r * r
    return float(np.mean([0.5 * m * r * r for m in masses]))
