"""Entry points on packed buffers, one cheap dispatch from Python each: the derivative and the
integrators on (tf, ti, wf, wi), and ``Simulator.advance`` on the two buffers (fb, ib) of
:func:`make_sim_buffers`."""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .buffers import JIT, _view, tree_views, work_sizes, work_views
from .guard import GUARD_OK, GUARD_SIZE, ready as _guard_ready, verdict as _guard_verdict
from .integrators import derivative_full, euler_advance, rk4_advance
from .poses import kinematics_contracted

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
def _held_torques(fb, ib):
    """Hold the torques given (fb) if all finite: True, else False (the held ones unchanged)."""
    nj = ib[4]
    o_tau_in, o_tau = sim_offsets(ib)[2:4]
    for j in range(nj):
        if not math.isfinite(fb[o_tau_in + j]):
            return False
    for j in range(nj):
        fb[o_tau + j] = fb[o_tau_in + j]
    return True


@njit(inline="always", **JIT)
def _sim_views(fb, ib, y, dt):
    """(tree, work, scratch (6, len(y)), held torques, h, steps) of an advance by ``dt`` s in
    ceil(dt/h) equal steps; scratch[5] holds a copy of ``y``, the state advanced."""
    ntf, nti, n, nj = ib[0], ib[1], ib[3], ib[4]
    o_work, o_scratch, o_tau_in, o_tau, o_tail = sim_offsets(ib)
    steps = max(1, math.ceil(dt / fb[o_tail] - 1e-9))
    ti = ib[SIM_HEADER:SIM_HEADER + nti]
    tree = tree_views(fb[:ntf], ti)
    w = work_views(fb[o_work:o_scratch], ib[SIM_HEADER + nti:], ti[0], ti[1])
    s = _view(fb, o_scratch, (6, n))
    yw = s[5]
    for i in range(n):
        yw[i] = y[i]
    return tree, w, s, fb[o_tau:o_tau + nj], dt / steps, steps


@njit(inline="always", **JIT)
def _not_finite(fb, ib, done, steps):
    """SIM_NOT_FINITE, with the steps done and asked written in the tail."""
    o_tail = sim_offsets(ib)[4]
    fb[o_tail + 1], fb[o_tail + 2] = done, steps
    return SIM_NOT_FINITE


@njit(inline="always", **JIT)
def _copy(src, dst):
    """dst = src, element by element (no overlap check, no allocation)."""
    for i in range(src.shape[0]):
        dst[i] = src[i]


@njit(inline="always", **JIT)
def _guard_block(fb, ib):
    """The guard block of ``fb`` (:mod:`.guard`)."""
    o = guard_offset(ib)
    return fb[o:o + GUARD_SIZE]


# Each entry below inlines the parts of an advance (hold the torques given if all finite,
# advance a copy of y, write it back only if it stayed finite and within the guard's bounds)
# itself, the guard's check (:func:`.guard.check`) among them, rather than one inlined advance of
# both integrators: numba's inlining copies a callee once per block of it (and again at each
# level it is inlined through), and that one large body cost ~7 s of each entry's compile. The
# kinematics are a part (:data:`.buffers.PART`): compiled once, spliced in by LLVM.

@njit(**JIT)
def rk4_advance_sim(fb, ib, terrain, y, dt):
    """Simulator.advance with RK4 on the buffers of :func:`make_sim_buffers`: hold the torques
    given (fb) if all finite, advance a copy of ``y`` by ``dt`` s in ceil(dt/h) equal steps and
    write it back only if it stayed finite and within the guard's bounds (:func:`.guard.check`).
    Returns a status code."""
    if not _held_torques(fb, ib):
        return SIM_BAD_TORQUE
    tree, w, s, tau, h, steps = _sim_views(fb, ib, y, dt)
    done = rk4_advance(tree, terrain, s[5], tau, h, steps, w, s[0], s[1], s[2], s[3], s[4])
    if done < steps:
        return _not_finite(fb, ib, done, steps)
    gb = _guard_block(fb, ib)
    if _guard_ready(tree, terrain, y, w, gb):  # guard.check, its parts inlined here
        nj = ib[4]
        kinematics_contracted(tree, s[5][0:13], s[5][13:13 + nj], s[5][13 + nj:13 + 2 * nj], w)
        if _guard_verdict(tree, terrain, y, s[5], tau, w, gb) != GUARD_OK:
            return SIM_DIVERGED
    _copy(s[5], y)
    return SIM_OK


@njit(**JIT)
def euler_advance_sim(fb, ib, terrain, y, dt):
    """Simulator.advance with semi-implicit Euler on the buffers of :func:`make_sim_buffers`
    (as :func:`rk4_advance_sim`)."""
    if not _held_torques(fb, ib):
        return SIM_BAD_TORQUE
    tree, w, s, tau, h, steps = _sim_views(fb, ib, y, dt)
    done = euler_advance(tree, terrain, s[5], tau, h, steps, w, s[0])
    if done < steps:
        return _not_finite(fb, ib, done, steps)
    gb = _guard_block(fb, ib)
    if _guard_ready(tree, terrain, y, w, gb):  # guard.check, its parts inlined here
        nj = ib[4]
        kinematics_contracted(tree, s[5][0:13], s[5][13:13 + nj], s[5][13 + nj:13 + 2 * nj], w)
        if _guard_verdict(tree, terrain, y, s[5], tau, w, gb) != GUARD_OK:
            return SIM_DIVERGED
    _copy(s[5], y)
    return SIM_OK


@njit(inline="always", **JIT)
def _advance_sim(fb, ib, terrain, y, dt, rk4):
    """:func:`rk4_advance_sim` (``rk4``) or :func:`euler_advance_sim`, for compiled callers that
    choose the integrator at run time (the harness's benchmark of the step)."""
    if rk4:
        return rk4_advance_sim(fb, ib, terrain, y, dt)
    return euler_advance_sim(fb, ib, terrain, y, dt)
