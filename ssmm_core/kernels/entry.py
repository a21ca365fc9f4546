"""Entry points on packed buffers, one cheap dispatch from Python each: the derivative and the
integrators on (tf, ti, wf, wi), and ``Simulator.advance`` on the two buffers (fb, ib) of
:func:`make_sim_buffers`."""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .buffers import JIT, _view, tree_views, work_sizes, work_views
from .guard import GUARD_OK, GUARD_SIZE, check as _guard_check
from .integrators import derivative_full, euler_advance, rk4_advance

@njit(**JIT)
def derivative_packed(tf, ti, terrain, y, tau, wf, wi, ydot):
    """:func:`derivative_full` on packed buffers (one cheap dispatch from Python): a call from
    Python refreshes every per-point output, positions and velocities included."""
    tree = tree_views(tf, ti)
    derivative_full(tree, terrain, y, tau, work_views(wf, wi, ti[0], ti[1]), ydot)


@njit(**JIT)
def rk4_advance_packed(tf, ti, terrain, y, tau, h, n_steps, wf, wi, scratch):
    """:func:`rk4_advance` on packed buffers; ``scratch`` is (5, len(y))."""
    tree = tree_views(tf, ti)
    w = work_views(wf, wi, ti[0], ti[1])
    return rk4_advance(tree, terrain, y, tau, h, n_steps, w, scratch[0], scratch[1], scratch[2],
                       scratch[3], scratch[4])


@njit(**JIT)
def euler_advance_packed(tf, ti, terrain, y, tau, h, n_steps, wf, wi, scratch):
    """:func:`euler_advance` on packed buffers."""
    tree = tree_views(tf, ti)
    w = work_views(wf, wi, ti[0], ti[1])
    return euler_advance(tree, terrain, y, tau, h, n_steps, w, scratch[0])


# ----------------------------------------------------------------------------- Simulator entry

# One Simulator.advance call from Python is one dispatch of four arrays and a float: the
# packed tree, the workspace, the integrator's scratch, the torques and the step length all
# live in one float buffer ``fb`` and one int buffer ``ib`` (layout: :func:`sim_offsets`), so
# the dispatch unboxes two arrays for them, not ten.

#: ib = [len(tree floats), len(tree ints), len(work floats), len(y), n_joints, tree ints, work ints]
SIM_HEADER = 5
#: status codes of :func:`rk4_advance_sim` / :func:`euler_advance_sim` (SIM_DIVERGED: the end
#: state broke a bound of the guard, :mod:`.guard`; its verdict is in the guard block)
SIM_OK, SIM_BAD_TORQUE, SIM_NOT_FINITE, SIM_DIVERGED = 0, 1, 2, 3


@njit(**JIT)
def sim_offsets(ib):
    """Offsets in ``fb`` of (work floats, scratch (6, len(y)), torques given, torques held,
    [h, steps done, steps asked]); the tree floats start at 0."""
    ntf, nwf, n, nj = ib[0], ib[2], ib[3], ib[4]
    work = ntf
    scratch = work + nwf
    tau_in = scratch + 6 * n
    tau = tau_in + nj
    return work, scratch, tau_in, tau, tau + nj


@njit(**JIT)
def guard_offset(ib):
    """Offset in ``fb`` of the guard block (:mod:`.guard`), after the tail's three entries."""
    return sim_offsets(ib)[4] + 3


def make_sim_buffers(tf, ti, nb: int, nc: int, n: int, h: float):
    """(fb, ib) of a Simulator: the packed tree (tf, ti) copied in, zeroed work and scratch, the
    internal step ``h`` (s) stored; ``n`` is the state size."""
    nwf, nwi = work_sizes(nb, nc)
    ib = np.zeros(SIM_HEADER + len(ti) + nwi, dtype=np.int64)
    ib[:SIM_HEADER] = len(tf), len(ti), nwf, n, nb - 1
    ib[SIM_HEADER:SIM_HEADER + len(ti)] = ti
    fb = np.zeros(guard_offset(ib) + GUARD_SIZE)
    fb[:len(tf)] = tf
    fb[sim_offsets(ib)[4]] = h
    return fb, ib


@njit(inline="always", **JIT)
def _advance_sim(fb, ib, terrain, y, dt, rk4):
    """Hold the torques given (fb) if all finite, advance a copy of ``y`` by ``dt`` s in
    ceil(dt/h) equal steps and write it back only if it stayed finite and within the guard's
    bounds (:func:`.guard.check`). Returns a status code."""
    ntf, nti, n, nj = ib[0], ib[1], ib[3], ib[4]
    o_work, o_scratch, o_tau_in, o_tau, o_tail = sim_offsets(ib)
    for j in range(nj):
        if not math.isfinite(fb[o_tau_in + j]):
            return SIM_BAD_TORQUE
    tau = fb[o_tau:o_tau + nj]
    for j in range(nj):
        tau[j] = fb[o_tau_in + j]
    steps = max(1, math.ceil(dt / fb[o_tail] - 1e-9))
    h = dt / steps
    ti = ib[SIM_HEADER:SIM_HEADER + nti]
    tree = tree_views(fb[:ntf], ti)
    w = work_views(fb[o_work:o_scratch], ib[SIM_HEADER + nti:], ti[0], ti[1])
    s = _view(fb, o_scratch, (6, n))
    yw = s[5]
    for i in range(n):
        yw[i] = y[i]
    if rk4:
        done = rk4_advance(tree, terrain, yw, tau, h, steps, w, s[0], s[1], s[2], s[3], s[4])
    else:
        done = euler_advance(tree, terrain, yw, tau, h, steps, w, s[0])
    if done < steps:
        fb[o_tail + 1], fb[o_tail + 2] = done, steps
        return SIM_NOT_FINITE
    if _guard_check(tree, terrain, y, yw, tau, w, fb[o_tail + 3:o_tail + 3 + GUARD_SIZE]) != GUARD_OK:
        return SIM_DIVERGED
    for i in range(n):
        y[i] = yw[i]
    return SIM_OK


@njit(**JIT)
def rk4_advance_sim(fb, ib, terrain, y, dt):
    """Simulator.advance with RK4 on the buffers of :func:`make_sim_buffers`."""
    return _advance_sim(fb, ib, terrain, y, dt, True)


@njit(**JIT)
def euler_advance_sim(fb, ib, terrain, y, dt):
    """Simulator.advance with semi-implicit Euler on the buffers of :func:`make_sim_buffers`."""
    return _advance_sim(fb, ib, terrain, y, dt, False)
