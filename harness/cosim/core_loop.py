"""The FMU-free run's communication steps (:func:`harness.cosim.core_run.run_core`) as one
compiled loop over the components' compiled steps.

The plant, the drivetrain and each arm PID are stepped by the same numba ``cfunc``s the FMUs'
native loader calls for fmi2DoStep (``ssmm_core.components.native_step``: the simulator's
advance, the drive model's step, the PID's step and torque update, the plant outputs'
update), called through their addresses as :mod:`harness.cosim.loop` calls the FMUs' fmi2
functions: the same kernels on the same buffers as ``run_core``'s Python loop, so the same
results to the bit, without the ~10 Python calls a step.

The values the steps exchange live in one float64 array ``reals`` (:class:`Slots`): the joint
torques (the plant's inputs, each PID writes its joint's), the drive's inputs and its torques,
each PID's inputs (reference, angle, rate). A step that a component refuses (a non-finite
value, a diverged plant) ends the loop at that step with ``err`` = (component, status, k): the
caller repeats that component's call in Python for its message (:data:`PLANT`, :data:`DRIVE`,
:data:`PID_TORQUE`, :data:`PID_STEP`).
"""
from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

#: ``err[0]`` after a refused step: the call that refused it (``err[1]``: which PID, 0-based;
#: ``err[2]``: the status; ``err[3]``: the step)
PLANT, DRIVE, PID_TORQUE, PID_STEP, OUTPUTS = 1, 2, 3, 4, 5
_I64P, _I32, _F64 = ir.IntType(64).as_pointer(), ir.IntType(32), ir.DoubleType()

JIT = dict(cache=True, nogil=True)  # nogil: other threads (a Dask worker's) run meanwhile


@intrinsic
def _step(typingctx, fn, ctx, t, h):
    """``step(ctx, t, h)`` of ``native_step``'s C signature at address ``fn`` (ctx: an address)."""
    def codegen(context, builder, sig, args):
        fnty = ir.FunctionType(_I32, [_I64P, _F64, _F64])
        call = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(call, [builder.inttoptr(args[1], _I64P), args[2], args[3]])
    return types.int32(types.int64, types.int64, types.float64, types.float64), codegen


@intrinsic
def _refresh(typingctx, fn, ctx):
    """``refresh(ctx)`` of ``native_step``'s C signature at address ``fn`` (ctx: an address)."""
    def codegen(context, builder, sig, args):
        fnty = ir.FunctionType(_I32, [_I64P])
        return builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [builder.inttoptr(args[1], _I64P)])
    return types.int32(types.int64, types.int64), codegen


class Slots:
    """The layout of ``reals`` for ``nj`` joints, ``nw`` wheels and ``n_pid`` arm PIDs: the
    torques first (joint order, the plant's ``tau_slot`` 0), then the drive's 3 + nw inputs,
    its nw torques, each PID's 3 inputs and the plant's 4 terrain inputs (unused: the run's
    terrain is fixed)."""

    def __init__(self, nj: int, nw: int, n_pid: int):
        self.tau, self.drive_in = 0, nj
        self.drive_out = self.drive_in + 3 + nw
        self.pid_in = [self.drive_out + nw + 3 * j for j in range(n_pid)]
        self.terrain = self.drive_out + nw + 3 * n_pid
        self.size = self.terrain + 4


@njit(**JIT)
def _fail(err, which, index, status, k):
    err[0], err[1], err[2], err[3] = which, index, status, k


@njit(**JIT)
def run_steps(n_steps, step, every, inputs, y, reals, slots, fns, ctxs, pids, wheel_rates, outputs, rows, torques,
              err):
    """Communication steps 0 .. n_steps - 1 in run_core's order: the drive's last torques to
    the plant; each PID's torque on the arm state it was last given, then its step on the arm
    state now; the drive's step on the inputs and the wheel rates now; the plant's step; the
    outputs at every ``every``-th point into ``rows[1:]`` (row 0: the caller's).

    inputs (n_steps, 4): reference, accelerator, linear, turn per step; slots: tau, drive_in,
    drive_out, nw; fns (5,): addresses of the plant's step and outputs update, the drive's step,
    the PID's step and torque update; ctxs: addresses of the plant's, the drive's and each
    PID's ctx; pids (n_pid, 5): its first input slot, torque slot, reference column (-1: its
    fixed reference in ``reals`` is kept), angle and rate indices in y; outputs: the plant
    outputs' array the update writes; torques (n_records, n_pid): each PID's torque at the
    record points. Returns the steps done (all, or the refused one's index, with ``err``)."""
    tau, drive_in, drive_out, nw = slots[0], slots[1], slots[2], slots[3]
    n_rows = 1
    for k in range(n_steps):
        t = k * step
        for i in range(nw):  # computed by the last step: held over this one
            reals[tau + i] = reals[drive_out + i]
        for j in range(pids.shape[0]):
            pin = pids[j, 0]
            if pids[j, 2] >= 0:
                reals[pin] = inputs[k, pids[j, 2]]
            status = _refresh(fns[4], ctxs[2 + j])  # on the arm state of the last step (Jacobi)
            if status:
                _fail(err, PID_TORQUE, j, status, k)
                return k
            reals[pin + 1], reals[pin + 2] = y[pids[j, 3]], y[pids[j, 4]]
            status = _step(fns[3], ctxs[2 + j], t, step)
            if status:
                _fail(err, PID_STEP, j, status, k)
                return k
            if k % every == 0:
                torques[k // every, j] = reals[pids[j, 1]]
        for i in range(3):
            reals[drive_in + i] = inputs[k, 1 + i]
        for i in range(nw):
            reals[drive_in + 3 + i] = y[wheel_rates[i]]
        status = _step(fns[2], ctxs[1], t, step)
        if status:
            _fail(err, DRIVE, 0, status, k)
            return k
        status = _step(fns[0], ctxs[0], t, step)
        if status:
            _fail(err, PLANT, 0, status, k)
            return k
        if (k + 1) % every == 0:
            status = _refresh(fns[1], ctxs[0])
            if status:
                _fail(err, OUTPUTS, 0, status, k)
                return k
            rows[n_rows, :] = outputs
            n_rows += 1
    return n_steps


def addresses(*arrays) -> np.ndarray:
    """The data addresses of C-contiguous arrays, as int64 (the loop's ``ctxs``)."""
    return np.array([a.ctypes.data for a in arrays], dtype=np.int64)
