"""Kernel parts compiled ahead, in a process of their own, for a compile that runs beside it.

``ssmm build`` compiles the plant's steps in one worker process, a chain of ~25 s on one core
(docs/benchmarks.md, "The first run's CPU"). A part named here is compiled at the same time in
another worker, with the argument types its compiled callers pass, into the same numba cache:
when the plant's compile reaches it, numba loads it instead of compiling it. A cached part
carries the bitcode numba links into its callers (``serialize_using_object_code``), the same
as that of a part compiled in the caller's process: the callers' machine code, and so the
results, are the same bit for bit (tests/test_ahead.py).

A part is listed here only if the plant's compile reaches it late enough for the other worker
to have compiled it first (the ABA after the kinematics and the contact law; the guard's energy
after the derivative; the contact record and the outputs' readings after the whole step). Where the other worker is late,
the plant compiles the part itself: the same code, only the time is not saved. So the
kinematics, which the plant reaches ~4 s into its compile, is not listed (tried: the other
worker ended it 0.3 s after the plant had started on it), though :data:`PARTS` has it.
"""
from __future__ import annotations

import numpy as np
from numba import typeof

from .articulated import aba_blocked_contracted
from .buffers import make_packed_work, packed_tree_views, tree_sizes
from .guard import energy
from .implicit import remember_contact
from .poses import kinematics_contracted
from .readings import READING_GROUPS, plant_readings

# the smallest tree: the types do not depend on the sizes
_NB, _NC = 2, 1


def _views():
    """The packed views of a tree and of its work, as the entry points make them."""
    tf, ti = np.zeros(tree_sizes(_NB, _NC)[0]), np.zeros(tree_sizes(_NB, _NC)[1], dtype=np.int64)
    ti[0], ti[1] = _NB, _NC
    return packed_tree_views(tf, ti), make_packed_work(_NB, _NC)[2]


def _aba_arguments():
    """:func:`aba_blocked_contracted`'s arguments as :func:`.integrators.derivative` passes them:
    the views, and slices of the state rate."""
    (tree, work), nj = _views(), _NB - 1
    ydot = np.zeros(13 + 2 * nj + 3 * _NC)
    return tree, ydot[13:13 + nj], work, ydot[13 + nj:13 + 2 * nj], ydot[7:13]


def _kinematics_arguments():
    """:func:`kinematics_contracted`'s arguments as :func:`.integrators.derivative` passes them:
    the tree's views, slices of the state (base, joint positions, joint rates), the work."""
    (tree, work), nj = _views(), _NB - 1
    y = np.zeros(13 + 2 * nj + 3 * _NC)
    return tree, y[0:13], y[13:13 + nj], y[13 + nj:13 + 2 * nj], work


def _energy_arguments():
    """:func:`.guard.energy`'s arguments as the guard's start passes them: the views, gravity."""
    tree, work = _views()
    return tree, work, tree.gravity


def _remember_arguments():
    """:func:`remember_contact`'s arguments as ``plant.PlantOutputs`` and the compiled outputs
    refresh (``native_step``) pass them: the simulator's buffers, the terrain's planes read-only
    (``Terrain.kernel_terrain``), the state and its rate."""
    planes = np.zeros((1, 8))
    planes.flags.writeable = False
    y = np.zeros(13 + 3)
    return np.zeros(4), np.zeros(4, dtype=np.int64), planes, y, np.zeros_like(y)


def _readings_arguments():
    """:func:`.readings.plant_readings`'s arguments as the plant's outputs kernel passes them:
    the views, the state and its rate, the joints' indices (int64), the wheel count, the
    contact sets' ranges, the IMU site, the groups' first slots (a tuple of ints), the outputs."""
    (tree, work), nj = _views(), _NB - 1
    y = np.zeros(13 + 2 * nj + 3 * _NC)
    index = np.zeros(nj, dtype=np.int64)
    return (tree, work, y, np.zeros_like(y), index, index.copy(), 1, np.zeros((3, 2), dtype=np.int64),
            np.zeros(3), tuple(range(len(READING_GROUPS))), np.zeros(len(READING_GROUPS)))


#: name -> (the compiled function, its arguments as its compiled callers type them)
PARTS = {"kinematics_contracted": (kinematics_contracted, _kinematics_arguments),
         "aba_blocked_contracted": (aba_blocked_contracted, _aba_arguments),
         "energy": (energy, _energy_arguments),
         "remember_contact": (remember_contact, _remember_arguments),
         "plant_readings": (plant_readings, _readings_arguments)}


def compile_ahead(names) -> None:
    """Compile the parts ``names`` (keys of :data:`PARTS`) into numba's cache, or load them from
    it; KeyError naming the known parts for another name."""
    unknown = [n for n in names if n not in PARTS]
    if unknown:
        raise KeyError(f"no kernel part {unknown[0]!r} to compile ahead; the parts: {sorted(PARTS)}")
    for name in names:
        function, arguments = PARTS[name]
        function.compile(tuple(typeof(a) for a in arguments()))
