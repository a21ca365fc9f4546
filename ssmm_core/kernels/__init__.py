"""Compiled hot path (numba ``njit``, allocation-free), one module per concept:

* :mod:`.buffers` — the buffer ABI: the model as a :class:`TreeArrays` namedtuple, scratch
  space as a :class:`Work` namedtuple, and their packed form (views into one float and one int
  buffer) that the entry points take; the only numba internals of the package are here and in
  :mod:`.inliner` (numba's inliner copying a callee's scope once: a compile-time fix);
* :mod:`.poses` — :func:`tree_kinematics` (body poses and velocities);
* :mod:`.articulated` — :func:`aba_blocks` (the block-form ABA) and :func:`aba_dense` (its dense
  reference), with the spatial transform and inertia helpers;
* :mod:`.laws` — the contact laws' normal forces and their dispatch by the law's number (the
  laws' schema: :mod:`ssmm_core.engine.contact_laws`);
* :mod:`.contact` — the contact law :func:`contact_law` (every point) and
  :func:`contact_law_bounded` (points near the ground only), :func:`select_plane`, :func:`surface_plane` (the ground under a point: planes or heightfield);
* :mod:`.integrators` — :func:`derivative`, :func:`derivative_full`, :func:`rk4_advance`,
  :func:`euler_advance`;
* :mod:`.implicit` — :func:`implicit_euler_advance` (linearly implicit Euler, the contact and
  joint friction implicit) and its ``Simulator.advance`` entry :func:`implicit_euler_advance_sim`;
* :mod:`.guard` — the divergence guard: a step's end state against physical bounds;
* :mod:`.entry` — entry points on packed buffers (``*_packed``, ``Simulator.advance``'s
  ``*_advance_sim``);
* :mod:`.data_entry` — entry points on the buffers of a ``dynamics.Data`` (ABA, RNEA, CRBA,
  kinematics, contact), and :data:`INTERPRETED`, the same entries run by the interpreter
  (:func:`interpreted`: nothing compiled, for a one-off caller such as the start solve).
* :mod:`.readings` — :func:`plant_readings`, the plant outputs read from a derivative's work;
* :mod:`.ahead` — parts compiled ahead in another process for a compile that runs beside it
  (``ssmm build``: the plant's ABA, the guard's energy, the contact record, the outputs' readings).

The kernel names differ from those of the public API (``ssmm_core.aba`` and the others take a
Model and a Data; the kernels take namedtuples or buffers). Transforms are kept as (E, r)
pairs, ``X = rot(E) xlt(r)``, as in :mod:`ssmm_core.engine.spatial`, whose numpy functions are the
readable reference for each formula.

Full state layout ``y`` (docs/conventions.md, "State layout"; ``simulator.StateLayout`` names the
slices for Python code, the kernels index them directly):
    y[0:4]   base quaternion p (scalar first, E = rq(p) maps F0 to F1 coordinates)
    y[4:7]   position of the F1 origin in F0 (m)
    y[7:10]  base angular velocity in F1 (rad/s)
    y[10:13] linear velocity of the F1 origin in F1 (m/s)
    y[13:13+nj]        joint positions q (wheels, then arm; rad or m)
    y[13+nj:13+2nj]    joint velocities qd
    y[13+2nj:]         tangential ground deformation u, 3 per contact point, F0 coordinates (m)
"""
from __future__ import annotations

from .buffers import (JIT, MAX_PLANES, TreeArrays, Work, _numpy_views, _view, contact_groups,
                      interpreted, make_packed_work, make_work, pack_tree, packed_tree_views,
                      packed_work_views, tree_sizes, tree_views, work_sizes, work_views)
from .poses import rq_into, tree_kinematics
from .articulated import _add_congruence, aba_blocks, aba_dense
from . import laws
from .contact import contact_law, contact_law_bounded, select_plane, surface_plane
from .integrators import TINY, _derivative, derivative, derivative_full, euler_advance, rk4_advance
from . import guard
from .entry import (SIM_BAD_TORQUE, SIM_DIVERGED, SIM_HEADER, SIM_NOT_FINITE, SIM_OK, _advance_sim,
                    derivative_packed, euler_advance_packed, euler_advance_sim, guard_offset,
                    make_sim_buffers, rk4_advance_packed, rk4_advance_sim, sim_offsets)
from .implicit import (forget_contact, implicit_euler_advance, implicit_euler_advance_sim, implicit_scratch_size,
                       make_implicit_sim_buffers, remember_contact)
from .data_entry import INTERPRETED, aba_data, contact_data, crba_data, kinematics_data, rnea_data

__all__ = [
    "JIT", "MAX_PLANES", "TreeArrays", "Work", "contact_groups", "make_packed_work", "make_work",
    "pack_tree", "packed_tree_views", "packed_work_views", "interpreted", "tree_sizes", "tree_views", "work_sizes", "work_views",
    "rq_into", "tree_kinematics", "aba_blocks", "aba_dense", "contact_law", "contact_law_bounded",
    "select_plane", "surface_plane", "TINY", "derivative", "derivative_full", "euler_advance", "rk4_advance",
    "SIM_BAD_TORQUE", "SIM_DIVERGED", "SIM_HEADER", "SIM_NOT_FINITE", "SIM_OK", "derivative_packed",
    "euler_advance_packed", "euler_advance_sim", "make_sim_buffers", "rk4_advance_packed",
    "rk4_advance_sim", "sim_offsets", "aba_data", "contact_data", "crba_data", "kinematics_data", "INTERPRETED",
    "rnea_data", "laws", "guard", "guard_offset", "implicit_euler_advance", "implicit_euler_advance_sim",
    "implicit_scratch_size", "make_implicit_sim_buffers", "remember_contact", "forget_contact",
]
