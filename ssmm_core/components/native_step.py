"""Steps callable from C: the simulator's advance as a numba ``cfunc`` over caller-owned buffers.

The FMUs' native loader (``fmu_src/native/fmi2_loader.c``) calls these for fmi2DoStep without
entering Python. The protocol, one C signature for every model::

    int step(int64_t *ctx, double t, double h)

and, for outputs computed on demand, ``int refresh(int64_t *ctx)`` (0: the outputs written).
``ctx`` is an int64 array the caller owns and keeps up to date (addresses of numpy arrays and
sizes, the ``CTX_*`` entries of each step below). A step reads its inputs from slots of a
float64 array of values (``reals``), advances the model's state in place, writes its outputs to
slots of ``reals`` and sets ``stale[0] = 1`` (the caller's outputs computed on demand are out of
date). It returns 0, or nonzero having changed nothing (a non-finite input, a step size that is
not positive, a state that would blow up or break a bound of the divergence guard,
``ssmm_core.engine.guard``, inputs the compiled path does not handle): the caller then takes its
Python path, which does the same step with checks that say what is wrong.

The compiled step is the same code as the Python API's (:func:`kernels.euler_advance_sim` and
:func:`kernels.rk4_advance_sim` are ``Simulator.advance``): both paths give bit-identical states.
"""
from __future__ import annotations

import functools
import math

import numpy as np
from numba import carray, cfunc, njit, types
from numba.core.imputils import impl_ret_borrowed
from numba.extending import intrinsic

from .. import kernels
from . import arm_pid, drivetrain, plant
from .cabi import REFRESH_SIGNATURE, STEP_SIGNATURE, f64_pointer as _f64_pointer, i32_pointer as _i32_pointer, \
    i64_pointer as _i64_pointer


@intrinsic
def _readonly(typingctx, array):
    """The same array typed read-only. The terrain planes reach the kernels read-only from
    Python (``Terrain`` freezes them); typed so here too, the compiled steps call the kernels'
    existing specialisations instead of compiling each again (the derivative takes a minute)."""
    if not isinstance(array, types.Array):
        return None

    def codegen(context, builder, sig, args):
        return impl_ret_borrowed(context, builder, sig.return_type, args[0])
    return array.copy(readonly=True)(array), codegen


def address(array: np.ndarray) -> int:
    """The address of a C-contiguous array's data, for a ``ctx`` entry."""
    if not array.flags.c_contiguous:
        raise ValueError("a step's buffers must be C-contiguous")
    return array.ctypes.data


# -- the simulator ------------------------------------------------------------------------------
#: ctx entries of :func:`simulator_step`
(CTX_REALS, CTX_N_REALS, CTX_STALE, CTX_FB, CTX_N_FB, CTX_IB, CTX_N_IB, CTX_PLANES, CTX_N_PLANES,
 CTX_Y, CTX_N_Y, CTX_TAU_SLOT, CTX_N_TAU, CTX_JOINT_SLOTS, CTX_JOINT_Y, CTX_N_JOINTS,
 CTX_TERRAIN_SLOT, CTX_PLANE, CTX_CLOCK, CTX_GRID, CTX_N_GRID, SIMULATOR_CTX_SIZE) = range(22)


@njit(**kernels.JIT)
def _planes_terrain(ctx):
    """(the terrain of a ctx without a heightfield, as the kernels take it:
    ``Terrain.kernel_terrain``; whether the ctx has none)."""
    return _readonly(carray(_f64_pointer(ctx[CTX_PLANES]), (ctx[CTX_N_PLANES], 8))), ctx[CTX_GRID] == 0


@njit(**kernels.JIT)
def _grid_terrain(ctx):
    """(the terrain of a ctx with a heightfield, ``(planes, grid)``; whether the ctx has one)."""
    planes = _readonly(carray(_f64_pointer(ctx[CTX_PLANES]), (ctx[CTX_N_PLANES], 8)))
    return (planes, _readonly(carray(_f64_pointer(ctx[CTX_GRID]), (max(ctx[CTX_N_GRID], 1), 8)))), ctx[CTX_GRID] != 0


@njit(inline="always", **kernels.JIT)
def _terrain_follows_inputs(ctx, reals):
    """Whether the simulator's terrain is the one the terrain inputs give (or follows none)."""
    if ctx[CTX_PLANE] != 0:
        plane = carray(_f64_pointer(ctx[CTX_PLANE]), (4,))
        for k in range(4):
            if not reals[ctx[CTX_TERRAIN_SLOT] + k] == plane[k]:  # NaN differs from everything
                return False
    return True


def simulator_step(integrator: str, heightfield: bool = False):
    """The compiled step of a Simulator whose integrator is ``integrator`` ("euler", "rk4" or
    "implicit_euler"), on a terrain with a heightfield or without (``heightfield``: the
    kernels' other specialisation; each step refuses (2) a ctx of the other kind),
    compiled (or loaded from numba's cache) at the first call: only the FMUs that use it pay for
    it, and only for their integrator. Its ``address`` is the C function."""
    steps = {"euler": (_euler_step, _euler_grid_step), "rk4": (_rk4_step, _rk4_grid_step),
             "implicit_euler": (_implicit_euler_step, _implicit_euler_grid_step)}
    if integrator not in steps:
        raise ValueError(f"integrator must be one of {sorted(steps)}, got {integrator!r}")
    return steps[integrator][bool(heightfield)]()


@njit(inline="always", **kernels.JIT)
def _simulator_step(ctx_ptr, t, h, advance, terrain_of):
    """Advance a Simulator's state by ``h`` s with ``advance`` (the kernel Simulator.advance
    calls, given as a function so that each integrator's step compiles only its own), the
    torques in ``reals[tau_slot:tau_slot + nj]`` and the terrain it was last given; copy the
    joint outputs ``reals[joint_slots] = y[joint_y]``; add ``h`` to ``clock[0]``. Refused (1)
    unless 0 < h < inf, (2) if the terrain inputs ``reals[terrain_slot:terrain_slot + 4]``
    differ from the plane the terrain was built from (``CTX_PLANE``, 0: a terrain that does
    not follow inputs) or the ctx's terrain is not of ``terrain_of``'s kind (a heightfield's or
    planes only, :func:`_grid_terrain`, :func:`_planes_terrain`), (3) if a torque is not
    finite, the state would blow up or break a bound of the guard (the state and the guard's
    sums unchanged)."""
    ctx = carray(ctx_ptr, (SIMULATOR_CTX_SIZE,))
    if not (h > 0.0 and h < math.inf):
        return 1
    reals = carray(_f64_pointer(ctx[CTX_REALS]), (ctx[CTX_N_REALS],))
    if not _terrain_follows_inputs(ctx, reals) or not terrain_of(ctx)[1]:
        return 2
    fb = carray(_f64_pointer(ctx[CTX_FB]), (ctx[CTX_N_FB],))
    ib = carray(_i64_pointer(ctx[CTX_IB]), (ctx[CTX_N_IB],))
    terrain = terrain_of(ctx)[0]
    y = carray(_f64_pointer(ctx[CTX_Y]), (ctx[CTX_N_Y],))
    tau_in = kernels.sim_offsets(ib)[2]
    for j in range(ctx[CTX_N_TAU]):
        fb[tau_in + j] = reals[ctx[CTX_TAU_SLOT] + j]
    if advance(fb, ib, terrain, y, h) != kernels.SIM_OK:  # the argument types of Simulator.advance
        return 3
    joint_slots = carray(_i64_pointer(ctx[CTX_JOINT_SLOTS]), (ctx[CTX_N_JOINTS],))
    joint_y = carray(_i64_pointer(ctx[CTX_JOINT_Y]), (ctx[CTX_N_JOINTS],))
    for k in range(ctx[CTX_N_JOINTS]):
        reals[joint_slots[k]] = y[joint_y[k]]
    clock = carray(_f64_pointer(ctx[CTX_CLOCK]), (1,))
    clock[0] += h
    stale = carray(_i32_pointer(ctx[CTX_STALE]), (1,))
    stale[0] = 1
    return 0


# one cfunc per integrator, each defined in a function of its own: numba caches a cfunc by
# the name of the function that defines it
@functools.lru_cache(maxsize=None)
def _euler_step():
    @cfunc(STEP_SIGNATURE, cache=True, error_model="numpy")
    def step(ctx_ptr, t, h):
        return _simulator_step(ctx_ptr, t, h, kernels.euler_advance_sim, _planes_terrain)
    return step


@functools.lru_cache(maxsize=None)
def _euler_grid_step():
    @cfunc(STEP_SIGNATURE, cache=True, error_model="numpy")
    def step(ctx_ptr, t, h):
        return _simulator_step(ctx_ptr, t, h, kernels.euler_advance_sim, _grid_terrain)
    return step


@functools.lru_cache(maxsize=None)
def _rk4_step():
    @cfunc(STEP_SIGNATURE, cache=True, error_model="numpy")
    def step(ctx_ptr, t, h):
        return _simulator_step(ctx_ptr, t, h, kernels.rk4_advance_sim, _planes_terrain)
    return step


@functools.lru_cache(maxsize=None)
def _rk4_grid_step():
    @cfunc(STEP_SIGNATURE, cache=True, error_model="numpy")
    def step(ctx_ptr, t, h):
        return _simulator_step(ctx_ptr, t, h, kernels.rk4_advance_sim, _grid_terrain)
    return step


@functools.lru_cache(maxsize=None)
def _implicit_euler_step():
    @cfunc(STEP_SIGNATURE, cache=True, error_model="numpy")
    def step(ctx_ptr, t, h):
        return _simulator_step(ctx_ptr, t, h, kernels.implicit_euler_advance_sim, _planes_terrain)
    return step


@functools.lru_cache(maxsize=None)
def _implicit_euler_grid_step():
    @cfunc(STEP_SIGNATURE, cache=True, error_model="numpy")
    def step(ctx_ptr, t, h):
        return _simulator_step(ctx_ptr, t, h, kernels.implicit_euler_advance_sim, _grid_terrain)
    return step


# -- the plant's outputs ------------------------------------------------------------------------
#: ctx entries of :func:`plant_outputs_refresh`, after those of :func:`simulator_step` (one ctx
#: serves both): the packed buffers of ``plant.PlantOutputs``' kernel, its scratch ``values``,
#: and where each output goes in ``reals`` (slots, indices in values, 1 for an Integer)
(OUT_TF, OUT_N_TF, OUT_TI, OUT_N_TI, OUT_WF, OUT_N_WF, OUT_WI, OUT_N_WI, OUT_TAU, OUT_N_TAU, OUT_YDOT,
 OUT_Q, OUT_QD, OUT_N_Q, OUT_N_WHEELS, OUT_RANGES, OUT_N_RANGES, OUT_STARTS, OUT_VALUES, OUT_N_VALUES,
 OUT_SLOTS, OUT_INDEX, OUT_INTEGER, OUT_N_OUT, OUT_IMU, PLANT_CTX_SIZE) = range(SIMULATOR_CTX_SIZE, SIMULATOR_CTX_SIZE + 26)


#: the output groups the outputs kernel fills (``plant._KERNEL_GROUPS``; the kernel takes their
#: first slots as a tuple of that many entries, spelled out in the call below)
N_OUTPUT_GROUPS = len(plant._KERNEL_GROUPS)


def plant_outputs_refresh(heightfield: bool = False):
    """The compiled update of the plant outputs (``plant.PlantOutputs.values``, one derivative
    evaluation at the state) into ``reals``, on a terrain with a heightfield or without (as
    :func:`simulator_step`); refused (2) if the terrain inputs changed since the terrain was
    built (Python builds it) or the ctx's terrain is of the other kind."""
    return (_grid_refresh if heightfield else _planes_refresh)()


@functools.lru_cache(maxsize=None)
def _planes_refresh():
    @cfunc(REFRESH_SIGNATURE, cache=True, error_model="numpy")
    def refresh(ctx_ptr):
        return _plant_refresh(ctx_ptr, _planes_terrain)
    return refresh


@functools.lru_cache(maxsize=None)
def _grid_refresh():
    @cfunc(REFRESH_SIGNATURE, cache=True, error_model="numpy")
    def refresh(ctx_ptr):
        return _plant_refresh(ctx_ptr, _grid_terrain)
    return refresh


@njit(inline="always", **kernels.JIT)
def _plant_refresh(ctx_ptr, terrain_of):
    """The body of :func:`plant_outputs_refresh`'s cfuncs (``terrain_of``: the ctx's terrain)."""
    ctx = carray(ctx_ptr, (PLANT_CTX_SIZE,))
    reals = carray(_f64_pointer(ctx[CTX_REALS]), (ctx[CTX_N_REALS],))
    if not _terrain_follows_inputs(ctx, reals) or not terrain_of(ctx)[1]:
        return 2
    s = carray(_i64_pointer(ctx[OUT_STARTS]), (N_OUTPUT_GROUPS,))
    out = carray(_f64_pointer(ctx[OUT_VALUES]), (ctx[OUT_N_VALUES],))
    plant._outputs_kernel(
        carray(_f64_pointer(ctx[OUT_TF]), (ctx[OUT_N_TF],)), carray(_i64_pointer(ctx[OUT_TI]), (ctx[OUT_N_TI],)),
        terrain_of(ctx)[0],
        carray(_f64_pointer(ctx[CTX_Y]), (ctx[CTX_N_Y],)),
        carray(_f64_pointer(ctx[OUT_TAU]), (ctx[OUT_N_TAU],)),
        carray(_f64_pointer(ctx[OUT_WF]), (ctx[OUT_N_WF],)), carray(_i64_pointer(ctx[OUT_WI]), (ctx[OUT_N_WI],)),
        carray(_f64_pointer(ctx[OUT_YDOT]), (ctx[CTX_N_Y],)),
        carray(_i64_pointer(ctx[OUT_Q]), (ctx[OUT_N_Q],)), carray(_i64_pointer(ctx[OUT_QD]), (ctx[OUT_N_Q],)),
        ctx[OUT_N_WHEELS], carray(_i64_pointer(ctx[OUT_RANGES]), (ctx[OUT_N_RANGES], 2)),
        carray(_f64_pointer(ctx[OUT_IMU]), (3,)),  # writable, as PlantOutputs passes it: one specialisation
        (s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12], s[13], s[14]), out)
    # the next implicit step starts from this contact (kernels.implicit; nothing for the others)
    kernels.remember_contact(carray(_f64_pointer(ctx[CTX_FB]), (ctx[CTX_N_FB],)),
                             carray(_i64_pointer(ctx[CTX_IB]), (ctx[CTX_N_IB],)), terrain_of(ctx)[0],
                             carray(_f64_pointer(ctx[CTX_Y]), (ctx[CTX_N_Y],)),
                             carray(_f64_pointer(ctx[OUT_YDOT]), (ctx[CTX_N_Y],)))
    slots = carray(_i64_pointer(ctx[OUT_SLOTS]), (ctx[OUT_N_OUT],))
    index = carray(_i64_pointer(ctx[OUT_INDEX]), (ctx[OUT_N_OUT],))
    integer = carray(_i64_pointer(ctx[OUT_INTEGER]), (ctx[OUT_N_OUT],))
    for k in range(ctx[OUT_N_OUT]):
        v = out[index[k]]
        reals[slots[k]] = float(int(v)) if integer[k] else v
    return 0


def plant_context(sim, outputs, out_slots, out_index, out_integer, **simulator):
    """The ctx of :func:`simulator_step` (``simulator``: the arguments of
    :func:`simulator_context`) extended for :func:`plant_outputs_refresh`: ``outputs`` (the
    ``plant.PlantOutputs`` of ``sim``) computes into its scratch array, entry ``out_index[k]``
    of which goes to ``reals[out_slots[k]]`` (truncated to an integer where ``out_integer[k]``);
    int64 arrays the caller keeps alive."""
    _check_dtypes((out_slots, np.int64), (out_index, np.int64), (out_integer, np.int64))
    if not len(out_slots) == len(out_index) == len(out_integer):
        raise ValueError("out_slots, out_index and out_integer differ in length")
    base = simulator_context(sim, **simulator)
    ctx = np.zeros(PLANT_CTX_SIZE, dtype=np.int64)
    ctx[:SIMULATOR_CTX_SIZE] = base
    b, k = sim.packed, outputs.kernel_arrays()
    for entry, count, arr in ((OUT_TF, OUT_N_TF, b.tree_f), (OUT_TI, OUT_N_TI, b.tree_i),
                              (OUT_WF, OUT_N_WF, b.work_f), (OUT_WI, OUT_N_WI, b.work_i), (OUT_TAU, OUT_N_TAU, b.tau),
                              (OUT_Q, OUT_N_Q, k["q_index"]), (OUT_RANGES, OUT_N_RANGES, k["ranges"]),
                              (OUT_VALUES, OUT_N_VALUES, k["out"]), (OUT_SLOTS, OUT_N_OUT, out_slots)):
        ctx[entry], ctx[count] = address(arr), len(arr)
    ctx[OUT_YDOT], ctx[OUT_QD], ctx[OUT_N_WHEELS] = address(b.ydot), address(k["qd_index"]), k["n_wheels"]
    ctx[OUT_STARTS], ctx[OUT_INDEX], ctx[OUT_INTEGER] = address(k["starts"]), address(out_index), address(out_integer)
    ctx[OUT_IMU] = address(k["imu"])
    if len(k["qd_index"]) != len(k["q_index"]):
        raise ValueError("q_index and qd_index differ in length")
    _check_dtypes((b.tree_i, np.int64), (b.work_i, np.int64), (k["q_index"], np.int64), (k["qd_index"], np.int64),
                  (k["ranges"], np.int64), (k["starts"], np.int64), (k["out"], np.float64), (k["imu"], np.float64))
    if len(b.ydot) != len(sim.y) or len(k["starts"]) != N_OUTPUT_GROUPS or max(out_index, default=-1) >= len(k["out"]) \
            or k["imu"].shape != (3,):
        raise ValueError("the plant outputs' buffers do not match the simulator")
    return ctx


def simulator_context(sim, reals, stale, tau_slot, joint_slots, joint_y, terrain_slot, plane, clock):
    """The ctx of :func:`simulator_step` for ``sim`` (a Simulator) and the caller's arrays:
    ``reals`` (float64 values), ``stale`` (int32 (1,)), the first slot of the torques in
    ``reals`` (one per joint, in joint order), ``joint_slots`` / ``joint_y`` (int64 arrays: the
    slots of ``reals`` that receive ``y[joint_y]``), the first of the four terrain input slots
    (nx, ny, nz, rho), ``plane`` (float64 (4,): the plane the simulator's terrain was built
    from; None: a terrain that does not follow the inputs) and ``clock`` (float64 (1,), s).
    The caller keeps every array alive and calls :func:`point_at_simulator` after replacing
    the simulator's state or terrain."""
    fb, ib = sim.native_buffers()
    ctx = np.zeros(SIMULATOR_CTX_SIZE, dtype=np.int64)
    _check_dtypes((reals, np.float64), (stale, np.int32), (joint_slots, np.int64), (joint_y, np.int64),
                  (clock, np.float64))
    if len(joint_slots) != len(joint_y):
        raise ValueError("joint_slots and joint_y differ in length")
    _point_at_values(ctx, (CTX_REALS, CTX_N_REALS, CTX_STALE), reals, stale)
    ctx[CTX_FB], ctx[CTX_N_FB], ctx[CTX_IB], ctx[CTX_N_IB] = address(fb), len(fb), address(ib), len(ib)
    ctx[CTX_TAU_SLOT], ctx[CTX_N_TAU] = tau_slot, sim.model.n_joints
    ctx[CTX_JOINT_SLOTS], ctx[CTX_JOINT_Y], ctx[CTX_N_JOINTS] = address(joint_slots), address(joint_y), len(joint_y)
    ctx[CTX_TERRAIN_SLOT] = terrain_slot
    ctx[CTX_PLANE] = 0 if plane is None else address(plane)
    ctx[CTX_CLOCK] = address(clock)
    if max(tau_slot + sim.model.n_joints, terrain_slot + 4, *(joint_slots + 1)) > len(reals):
        raise ValueError("a slot of the step lies outside reals")
    point_at_simulator(ctx, sim)
    return ctx


def point_at_simulator(ctx, sim):
    """Point ``ctx`` at the simulator's current state and terrain arrays (they are replaced by
    ``set_state`` and ``set_terrain``)."""
    planes, grid = sim.terrain.planes, sim.terrain.grid
    ctx[CTX_PLANES], ctx[CTX_N_PLANES] = address(planes), len(planes)
    ctx[CTX_GRID], ctx[CTX_N_GRID] = (0, 0) if grid is None else (address(grid), len(grid))
    ctx[CTX_Y], ctx[CTX_N_Y] = address(sim.y), len(sim.y)


# -- the arm PID -------------------------------------------------------------------------------
#: ctx entries of :func:`pid_step` and :func:`pid_refresh`: the reals and stale arrays, the first
#: of the three input slots (reference, angle, rate), the torque's slot, the state (float64 (1,))
#: and the controller's parameter array (``ArmPid``'s, with its length)
(PID_REALS, PID_N_REALS, PID_STALE, PID_IN_SLOT, PID_OUT_SLOT, PID_STATE, PID_PARAMS, PID_N_PARAMS,
 PID_CTX_SIZE) = range(9)


@functools.lru_cache(maxsize=None)
def pid_step():
    """The compiled step of an :class:`arm_pid.ArmPid` (``ArmPid.advance``): the integral over
    ``h`` with the inputs held; refused (nonzero) unless 0 < h < inf and the inputs are finite."""

    @cfunc(STEP_SIGNATURE, cache=True, error_model="numpy")
    def step(ctx_ptr, t, h):
        ctx = carray(ctx_ptr, (PID_CTX_SIZE,))
        if not (h > 0.0 and h < math.inf):
            return -1
        reals = carray(_f64_pointer(ctx[PID_REALS]), (ctx[PID_N_REALS],))
        p = carray(_f64_pointer(ctx[PID_PARAMS]), (ctx[PID_N_PARAMS],))
        state = carray(_f64_pointer(ctx[PID_STATE]), (1,))
        status = arm_pid._advance(p, state, reals[ctx[PID_IN_SLOT]:ctx[PID_IN_SLOT] + 3], h)
        if status == 0:
            carray(_i32_pointer(ctx[PID_STALE]), (1,))[0] = 1
        return status
    return step


@functools.lru_cache(maxsize=None)
def pid_refresh():
    """The compiled output update of an ArmPid (``ArmPid.output``, direct feedthrough):
    ``reals[out_slot]`` = the torque of the state and the inputs; refused (1) for a non-finite
    input (the caller keeps the last torque)."""

    @cfunc(REFRESH_SIGNATURE, cache=True, error_model="numpy")
    def refresh(ctx_ptr):
        ctx = carray(ctx_ptr, (PID_CTX_SIZE,))
        reals = carray(_f64_pointer(ctx[PID_REALS]), (ctx[PID_N_REALS],))
        p = carray(_f64_pointer(ctx[PID_PARAMS]), (ctx[PID_N_PARAMS],))
        state = carray(_f64_pointer(ctx[PID_STATE]), (1,))
        torque = arm_pid._output(p, state, reals[ctx[PID_IN_SLOT]:ctx[PID_IN_SLOT] + 3])
        if not math.isfinite(torque):
            return 1
        reals[ctx[PID_OUT_SLOT]] = torque
        return 0
    return refresh


def pid_context(ctrl, state, reals, stale, in_slot, out_slot):
    """The ctx of :func:`pid_step` / :func:`pid_refresh` for the ArmPid ``ctrl``, its state
    (float64 (1,), advanced in place) and the caller's ``reals`` / ``stale`` arrays (the caller
    keeps all of them alive)."""
    _check_dtypes((state, np.float64), (reals, np.float64), (stale, np.int32))
    if state.shape != (1,) or max(in_slot + 3, out_slot + 1) > len(reals):
        raise ValueError("a PID state has shape (1,) and its slots lie inside reals")
    ctx = np.zeros(PID_CTX_SIZE, dtype=np.int64)
    _point_at_values(ctx, (PID_REALS, PID_N_REALS, PID_STALE), reals, stale)
    ctx[PID_IN_SLOT], ctx[PID_OUT_SLOT], ctx[PID_STATE] = in_slot, out_slot, address(state)
    ctx[PID_PARAMS], ctx[PID_N_PARAMS] = address(ctrl._params), len(ctrl._params)
    return ctx


def _point_at_values(ctx, entries, reals, stale):
    """Every step's first three ctx entries: the caller's ``reals`` (address, length) and ``stale``."""
    ctx[entries[0]], ctx[entries[1]], ctx[entries[2]] = address(reals), len(reals), address(stale)


def _check_dtypes(*pairs):
    for arr, dtype in pairs:
        if arr.dtype != dtype:
            raise TypeError(f"a step buffer has dtype {arr.dtype}, expected {np.dtype(dtype)}")


# -- the drivetrain ----------------------------------------------------------------------------
def drivetrain_context(drive, state, reals, stale, in_slot, out_slot):
    """The ctx of a drivetrain's FMU step (``drive.declaration.step_address``, the ``drivetrain.DT_*``
    entries) for the drivetrain, its state (advanced in place) and the caller's ``reals`` /
    ``stale`` arrays (the caller keeps all of them alive)."""
    _check_dtypes((state, np.float64), (reals, np.float64), (stale, np.int32))
    n = drive.n_wheels
    if max(in_slot + 3 + n, out_slot + n) > len(reals) or not state.flags.c_contiguous:
        raise ValueError("a drivetrain's slots lie inside reals and its state is contiguous")
    d = drivetrain
    ctx = np.zeros(d.DT_CTX_SIZE, dtype=np.int64)
    _point_at_values(ctx, (d.DT_REALS, d.DT_N_REALS, d.DT_STALE), reals, stale)
    ctx[d.DT_IN_SLOT], ctx[d.DT_OUT_SLOT] = in_slot, out_slot
    ctx[d.DT_STATE], ctx[d.DT_N_STATE] = address(state), len(state)
    ctx[d.DT_PARAMS], ctx[d.DT_N_PARAMS] = address(drive._params), len(drive._params)
    ctx[d.DT_N_WHEELS] = n
    return ctx


# -- the scenario signals ----------------------------------------------------------------------
#: ctx entries of :func:`signals_step`: the reals and stale arrays, the breakpoints of
#: ``signals.Signals.packed`` and each signal's slot in reals
(SIG_REALS, SIG_N_REALS, SIG_STALE, SIG_TIMES, SIG_VALUES, SIG_OFFSETS, SIG_SLOTS, SIG_N, SIG_CTX_SIZE) = range(9)


@functools.lru_cache(maxsize=None)
def signals_step():
    """The compiled step of scenario signals (``Signals.at(t + h)`` into their slots, with
    ``np.interp`` as the Python side); refused unless 0 < h < inf."""

    @cfunc(STEP_SIGNATURE, cache=True, error_model="numpy")
    def step(ctx_ptr, t, h):
        ctx = carray(ctx_ptr, (SIG_CTX_SIZE,))
        if not (h > 0.0 and h < math.inf):
            return -1
        reals = carray(_f64_pointer(ctx[SIG_REALS]), (ctx[SIG_N_REALS],))
        offsets = carray(_i64_pointer(ctx[SIG_OFFSETS]), (ctx[SIG_N] + 1,))
        n_points = offsets[ctx[SIG_N]]
        times = carray(_f64_pointer(ctx[SIG_TIMES]), (n_points,))
        values = carray(_f64_pointer(ctx[SIG_VALUES]), (n_points,))
        slots = carray(_i64_pointer(ctx[SIG_SLOTS]), (ctx[SIG_N],))
        for k in range(ctx[SIG_N]):
            a, b = offsets[k], offsets[k + 1]
            reals[slots[k]] = np.interp(t + h, times[a:b], values[a:b])
        carray(_i32_pointer(ctx[SIG_STALE]), (1,))[0] = 1
        return 0
    return step


def signals_context(packed, slots, reals, stale):
    """The ctx of :func:`signals_step` for ``Signals.packed()`` and the int64 slots of the
    signals in ``reals`` (the caller keeps every array alive)."""
    times, values, offsets = packed
    _check_dtypes((times, np.float64), (values, np.float64), (offsets, np.int64), (slots, np.int64),
                  (reals, np.float64), (stale, np.int32))
    if len(offsets) != len(slots) + 1 or (len(slots) and max(slots) >= len(reals)):
        raise ValueError("one slot in reals per signal")
    ctx = np.zeros(SIG_CTX_SIZE, dtype=np.int64)
    _point_at_values(ctx, (SIG_REALS, SIG_N_REALS, SIG_STALE), reals, stale)
    ctx[SIG_TIMES], ctx[SIG_VALUES], ctx[SIG_OFFSETS] = address(times), address(values), address(offsets)
    ctx[SIG_SLOTS], ctx[SIG_N] = address(slots), len(slots)
    return ctx
