"""The master's communication steps as one compiled loop that calls the FMUs' fmi2 functions.

:func:`harness.cosim.master.run_system` sets a run up in Python (instances, ports, the results
file); the steps themselves run here, a chunk of steps per call, without Python between the fmi2
calls: nine calls a step from a Python loop cost more than the three FMUs' own work (about 3 µs
each through ctypes). The fmi2 functions are called through their addresses in the FMUs' shared
libraries, so any FMI 2.0 co-simulation FMU works, not only ours.

A run is described by flat arrays (built by :class:`Plan`):

- ``fns`` (n_components, 4) int64: the fmi2Component and the addresses of fmi2DoStep,
  fmi2GetReal, fmi2SetReal of each component, in update order;
- ``ports`` (n_ports, 3) int64: component index, first slot, number of variables of each port (a
  list of Real variables of one component, read or written with one call); ``vr`` (uint32) and
  ``val`` (float64) hold every port's value references and values at its slots, ``addr`` their
  two addresses;
- the port lists ``feeds`` (system inputs), ``sources`` and ``targets`` (connections) and
  ``recorded`` (results columns), with per-slot maps: ``feed_col`` (input column of a feed slot),
  ``conn_src`` (slot of each connection value), ``target_pick`` (connection value of a target
  slot), ``record_src`` (slot of each recorded column).

The step order and the values are those of the master's documented scheme (Jacobi exchange, the
settling at t = 0, inputs set only where they change, a set skipped when its values are exactly
the last ones set), so a run's results do not depend on how fast it runs.
"""
from __future__ import annotations

import ctypes

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

#: error kinds in ``err[0]`` after a chunk: which call failed
CALL_NAMES = {1: "fmi2GetReal", 2: "fmi2SetReal", 3: "fmi2DoStep"}
_GET, _SET, _DO_STEP = 1, 2, 3
_I8P, _I32, _F64 = ir.IntType(8).as_pointer(), ir.IntType(32), ir.DoubleType()


@intrinsic
def _fmi2_do_step(typingctx, fn, component, t, h):
    """fmi2DoStep(component, t, h, noSetFMUStatePriorToCurrentPoint = fmi2True) at address ``fn``."""
    def codegen(context, builder, sig, args):
        fnty = ir.FunctionType(_I32, [_I8P, _F64, _F64, _I32])
        call = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(call, [builder.inttoptr(args[1], _I8P), args[2], args[3], ir.Constant(_I32, 1)])
    return types.int32(types.int64, types.int64, types.float64, types.float64), codegen


@intrinsic
def _fmi2_real_values(typingctx, fn, component, vr, n, values):
    """fmi2GetReal or fmi2SetReal(component, vr, n, values) at address ``fn`` (same signature)."""
    def codegen(context, builder, sig, args):
        i64 = ir.IntType(64)
        fnty = ir.FunctionType(_I32, [_I8P, ir.IntType(32).as_pointer(), i64, _F64.as_pointer()])
        call = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(call, [builder.inttoptr(args[1], _I8P), builder.inttoptr(args[2], _I32.as_pointer()),
                                   args[3], builder.inttoptr(args[4], _F64.as_pointer())])
    return types.int32(types.int64, types.int64, types.int64, types.int64, types.int64), codegen


JIT = dict(cache=True, nogil=True)  # nogil: other threads (a Dask worker's) run meanwhile


@njit(inline="always", **JIT)
def _port_call(fns, ports, addr, p, which):
    """One fmi2GetReal (which = 2) or fmi2SetReal (which = 3) of port ``p``; the fmi2Status.
    addr: the addresses of ``vr`` and ``val`` (int64: numba's uintp arithmetic would go float)."""
    c, s, n = ports[p, 0], ports[p, 1], ports[p, 2]
    return _fmi2_real_values(fns[c, which], fns[c, 0], addr[0] + 4 * s, n, addr[1] + 8 * s)


@njit(inline="always", **JIT)
def _set_port(fns, ports, addr, val, last, has_last, p):
    """fmi2SetReal of port ``p`` unless its values are exactly the last ones set (NaN never is)."""
    s, n = ports[p, 1], ports[p, 2]
    if has_last[p]:
        same = True
        for j in range(s, s + n):
            if not val[j] == last[j]:
                same = False
                break
        if same:
            return 0
    status = _port_call(fns, ports, addr, p, 3)
    if status <= 1:
        for j in range(s, s + n):  # element loops: a slice assignment compiles numba's shape messages
            last[j] = val[j]
        has_last[p] = 1
    return status


@njit(inline="always", **JIT)
def _same(a, b):
    """Whether ``a`` and ``b`` hold the same values (NaN differs from everything)."""
    for i in range(a.size):
        if not a[i] == b[i]:
            return False
    return True


@njit(inline="always", **JIT)
def _fail(err, kind, component, status, k):
    err[0], err[1], err[2], err[3] = kind, component, status, k


@njit(**JIT)
def _exchange(fns, ports, addr, val, last, has_last, sources, conn_src, targets, target_pick, conn, err, k):
    """Every connection's source value at t to its target: all gets, then the sets. False on error."""
    for p in sources:
        status = _port_call(fns, ports, addr, p, 2)
        if status > 1:
            _fail(err, _GET, ports[p, 0], status, k)
            return False
    for i in range(conn_src.size):
        conn[i] = val[conn_src[i]]
    for p in targets:
        s, n = ports[p, 1], ports[p, 2]
        for j in range(s, s + n):
            val[j] = conn[target_pick[j]]
        status = _set_port(fns, ports, addr, val, last, has_last, p)
        if status > 1:
            _fail(err, _SET, ports[p, 0], status, k)
            return False
    return True


@njit(**JIT)
def record_row(fns, ports, addr, val, recorded, record_src, times, inputs, k, row, err):
    """``row`` = time, system inputs and recorded outputs at communication point ``k``
    (one fmi2GetReal per recorded port). False on error."""
    for p in recorded:
        status = _port_call(fns, ports, addr, p, 2)
        if status > 1:
            _fail(err, _GET, ports[p, 0], status, k)
            return False
    row[0] = times[k]
    n_in = inputs.shape[1]
    for j in range(n_in):
        row[1 + j] = inputs[k, j]
    for i in range(record_src.size):
        row[1 + n_in + i] = val[record_src[i]]
    return True


@njit(**JIT)
def run_steps(k0, k1, step, every, settle_rounds, times, inputs, changed, fns, ports, addr, val, last, has_last,
              feeds, feed_col, sources, conn_src, targets, target_pick, recorded, record_src, conn, before,
              rows, err):
    """Communication steps ``k0 .. k1 - 1`` (from ``times[k]`` over ``step`` s). Writes a row to
    ``rows`` at every ``every``-th point (and at point 0) and returns how many; on a failed call
    stops there with ``err`` = (kind, component, fmi2Status, k) (``err[0]`` 0: no error)."""
    n_rows = 0
    for k in range(k0, k1):
        if changed[k]:  # the scenario's inputs are piecewise: set only where they change
            for p in feeds:
                s, n = ports[p, 1], ports[p, 2]
                for j in range(s, s + n):
                    val[j] = inputs[k, feed_col[j]]
                status = _set_port(fns, ports, addr, val, last, has_last, p)
                if status > 1:
                    _fail(err, _SET, ports[p, 0], status, k)
                    return n_rows
        if not _exchange(fns, ports, addr, val, last, has_last, sources, conn_src, targets, target_pick, conn, err, k):
            return n_rows
        if k == 0:
            # consistent initial values: an output with direct feedthrough (the PID torque) must
            # see the other components' initial outputs, not the inputs' start values
            for _ in range(settle_rounds):
                for i in range(conn.size):
                    before[i] = conn[i]
                if not _exchange(fns, ports, addr, val, last, has_last, sources, conn_src, targets, target_pick,
                                 conn, err, k):
                    return n_rows
                if _same(conn, before):
                    break
            # k, not 0: a literal 0 compiles record_row a second time (numba specialises on literals)
            if not record_row(fns, ports, addr, val, recorded, record_src, times, inputs, k, rows[n_rows], err):
                return n_rows
            n_rows += 1
        for c in range(fns.shape[0]):
            status = _fmi2_do_step(fns[c, 1], fns[c, 0], times[k], step)
            if status > 1:  # fmi2Warning is no failure
                _fail(err, _DO_STEP, c, status, k)
                return n_rows
        if (k + 1) % every == 0:
            if not record_row(fns, ports, addr, val, recorded, record_src, times, inputs, k + 1, rows[n_rows], err):
                return n_rows
            n_rows += 1
    return n_rows


#: the functions of a row of ``fns`` per FMI version: an SSMM FMI 3.0 FMU's native loader exports
#: fmi3DoStep / fmi3GetFloat64 / fmi3SetFloat64 with the FMI 2.0 argument lists (fmu_src/native/fmi3_loader.c)
STEP_FUNCTIONS = {2: ("fmi2DoStep", "fmi2GetReal", "fmi2SetReal"),
                  3: ("ssmm_loop_do_step", "ssmm_loop_get_float64", "ssmm_loop_set_float64")}


def function_addresses(dll, component, fmi: int = 2) -> list:
    """[component, fmi2DoStep, fmi2GetReal, fmi2SetReal] of an FMU's loaded shared library, as
    integers (one row of ``fns``); for FMI 3.0 (``fmi`` = 3) their FMI 2.0-shaped equivalents of
    an SSMM FMU (:data:`STEP_FUNCTIONS`)."""
    try:
        return [component] + [ctypes.cast(dll[name], ctypes.c_void_p).value for name in STEP_FUNCTIONS[fmi]]
    except AttributeError:
        raise ValueError(f"the FMI {fmi} FMU's binary lacks {', '.join(STEP_FUNCTIONS[fmi])}: the compiled "
                         "steps run only SSMM FMI 3.0 FMUs (ssmm build --fmi 3)") from None


class Plan:
    """The arrays of a run (see the module's docstring) from the master's port lists.

    components: names in update order; fns: their :func:`function_addresses` rows; port_groups:
    ``{"feeds" | "sources" | "targets" | "recorded": [(component, [value references])]}``.
    Per-slot maps are given per port group as flat lists in port order (``feed_col``,
    ``target_pick``); ``conn_src`` and ``record_src`` index the concatenated slots of the
    sources / recorded ports (a permutation for ``record_src``)."""

    def __init__(self, components, fns, port_groups, feed_col, target_pick, record_order):
        index = {name: i for i, name in enumerate(components)}
        self.fns = np.array(fns, dtype=np.int64).reshape(len(components), 4)
        ports, vrs, lists = [], [], {}
        for group in ("feeds", "sources", "targets", "recorded"):
            lists[group] = []
            for comp, refs in port_groups[group]:
                lists[group].append(len(ports))
                ports.append((index[comp], len(vrs), len(refs)))
                vrs += refs
        self.ports = np.array(ports, dtype=np.int64).reshape(len(ports), 3)
        self.vr = np.array(vrs, dtype=np.uint32)
        self.val = np.zeros(len(vrs))
        self.addr = np.array([self.vr.ctypes.data, self.val.ctypes.data], dtype=np.int64)
        self.last = np.zeros(len(vrs))
        self.has_last = np.zeros(len(ports), dtype=np.uint8)
        for group, ids in lists.items():
            setattr(self, group, np.array(ids, dtype=np.int64))
        self.feed_col = self._per_slot(self.feeds, feed_col)
        self.target_pick = self._per_slot(self.targets, target_pick)
        self.conn_src = self._slots(self.sources)
        self.record_src = self._slots(self.recorded)[np.asarray(record_order, dtype=np.int64)]
        self.conn, self.before = np.zeros(self.conn_src.size), np.zeros(self.conn_src.size)
        self.err = np.zeros(4, dtype=np.int64)

    def _slots(self, port_ids):
        """The value slots of some ports, concatenated in port order."""
        return np.array([s for p in port_ids for s in range(self.ports[p, 1], self.ports[p, 1] + self.ports[p, 2])],
                        dtype=np.int64)

    def _per_slot(self, port_ids, values):
        """A slot-indexed map holding ``values`` at the slots of ``port_ids`` (-1 elsewhere)."""
        out = np.full(self.vr.size, -1, dtype=np.int64)
        out[self._slots(port_ids)] = np.asarray(values, dtype=np.int64)
        return out

    def port_arrays(self):
        """The arguments of :func:`run_steps` after ``changed`` (everything but the chunk's)."""
        return (self.fns, self.ports, self.addr, self.val, self.last, self.has_last, self.feeds, self.feed_col,
                self.sources, self.conn_src, self.targets, self.target_pick, self.recorded, self.record_src,
                self.conn, self.before)

    def record(self, times, inputs, k, row) -> bool:
        """:func:`record_row` at point ``k`` into ``row``."""
        return record_row(self.fns, self.ports, self.addr, self.val, self.recorded, self.record_src, times, inputs,
                          k, row, self.err)
