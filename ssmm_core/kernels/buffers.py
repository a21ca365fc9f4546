"""The buffer ABI of the compiled kernels: the model as a :class:`TreeArrays` namedtuple, the
scratch space as a :class:`Work` namedtuple, and their packed form (one float and one int
buffer each, :func:`tree_views`, :func:`work_views`) that the entry points take.

With :mod:`.inliner` (installed here, before anything compiles), the only module of the
kernels that uses numba internals (:func:`_as_shape`, an ``intrinsic`` on
``numba.np.arrayobj.make_array``/``populate_array``; README, "Upgrading numba").
"""
from __future__ import annotations

import collections
import types as pytypes

import numpy as np
from numba import njit, typeof
from numba.core import cgutils, types
from numba.core.imputils import impl_ret_borrowed
from numba.core.registry import CPUDispatcher
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array

from .inliner import install as _install_inliner

_install_inliner()  # before anything compiles

JIT = dict(cache=True, error_model="numpy")  # no nogil: releasing the GIL costs inside FMU hosts
#: a part of the kernels (kinematics, contact law, ABA) that numba types and lowers once and LLVM
#: splices into each compiled caller at link time (``forceinline``: no call at run time, where
#: ``inline="always"`` would make numba retype each copy: docs/benchmarks.md, "One compile per
#: part"); its fastmath set, since a called function takes the caller's flags when it has none
PART = dict(JIT, fastmath=False, forceinline=True)
#: a part with contracted multiply-adds (fused, one rounding instead of two): the derivative's
CONTRACTED = dict(PART, fastmath={"contract"})

_TreeFields = collections.namedtuple(
    "TreeArrays",
    "parent jkind jaxis Etree rtree inertia gravity friction cp_body cp_pos K D mu Kt Dt "
    "cp_sphere cp_group_end law",
)


class TreeArrays(_TreeFields):
    """Model data in numba-friendly form (see ssmm_core.engine.dynamics.tree_arrays).
    jkind: -1 floating base, 0 revolute, 1 prismatic; jaxis: 0/1/2 for x/y/z.
    K, D, mu, Kt, Dt: the constants of contact law number ``law`` (:mod:`.laws`; 0 the thesis's).
    cp_sphere (NC, 4), cp_group_end (NC,): the contact points in groups of consecutive points
    on one body; for point j, the sphere (centre in body coordinates, radius; m) that holds its
    group and the index after the group's last point (the bound of
    :func:`contact_law_bounded`). Derived from cp_body and cp_pos when not given."""

    __slots__ = ()

    def __new__(cls, parent, jkind, jaxis, Etree, rtree, inertia, gravity, friction, cp_body, cp_pos,
                K, D, mu, Kt, Dt, cp_sphere=None, cp_group_end=None, law=0):
        if cp_sphere is None or cp_group_end is None:
            cp_sphere, cp_group_end = contact_groups(cp_body, cp_pos)
        return super().__new__(cls, parent, jkind, jaxis, Etree, rtree, inertia, gravity, friction,
                               cp_body, cp_pos, K, D, mu, Kt, Dt, cp_sphere, cp_group_end, law)


def contact_groups(cp_body, cp_pos):
    """(cp_sphere, cp_group_end) of :class:`TreeArrays`. Each run of consecutive points on one
    body (n points) is cut into groups of about sqrt(n) (at least 4), so that the bound costs
    O(sqrt(n)) per body and only the groups near the ground are tested point by point; the
    sphere is centred on the bounding box of the group's points (consecutive rim points are
    neighbours on the rim, so the groups of a wheel are arcs)."""
    cp_body = np.asarray(cp_body)
    cp_pos = np.asarray(cp_pos, dtype=float).reshape(-1, 3)
    nc = len(cp_body)
    sphere, end = np.zeros((nc, 4)), np.zeros(nc, dtype=np.int64)
    cuts = [0] + [j for j in range(1, nc) if cp_body[j] != cp_body[j - 1]] + [nc]
    for start, stop in zip(cuts[:-1], cuts[1:]):
        size = max(4, int(round(np.sqrt(stop - start))))
        for g in range(start, stop, size):
            pts = cp_pos[g:min(g + size, stop)]
            centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
            sphere[g:g + len(pts), :3] = centre
            sphere[g:g + len(pts), 3] = np.sqrt(((pts - centre) ** 2).sum(axis=1)).max()
            end[g:g + len(pts)] = g + len(pts)
    return sphere, end


Work = collections.namedtuple(
    "Work",
    "Eup rup E0 p0 v c IA pA a U d u fext X T L "
    "cp_pos_world cp_vel_world cp_force cp_normal cp_state planes",
)
Work.__doc__ = """Per-evaluation scratch and results of the last derivative evaluation:
cp_pos_world/cp_vel_world/cp_force (NC,3) in F0, cp_normal (NC,) N, cp_state (NC,) int:
0 free, 1 sticking, 2 slipping. cp_force, cp_normal and cp_state are complete after every
evaluation; cp_pos_world and cp_vel_world only after :func:`contact_law` (and
:func:`derivative_full`): :func:`derivative` leaves them unchanged for points it proved clear
of the ground. planes: (MAX_PLANES, 4) scratch of :func:`contact_law_bounded`."""

#: most terrain planes near one body that the contact bound handles (more: every point evaluated)
MAX_PLANES = 8


# Packing. numba's dispatch cost grows with the number of arrays a call unboxes (~0.2 µs each:
# ~7 µs for a TreeArrays plus a Work). Entry points called once per step from Python therefore
# take the model as one float and one int array (tf, ti) and the workspace likewise (wf, wi),
# and rebuild the namedtuples of views inside compiled code (inlined, with :func:`_view`: free).
# The view functions below are the single definition of both layouts; Python fills and reads
# the buffers through the same views, made plain numpy views by :func:`_numpy_views`.

@intrinsic
def _as_shape(typingctx, buf, shape):
    """``buf`` (1-d, C-contiguous) as an array of ``shape`` (a tuple of ints whose product is
    ``len(buf)``; :func:`_view` checks it), without ``reshape``'s run-time call (~60 ns a view,
    2 µs for the views of one packed call) and without a reference to ``buf``'s memory: the
    views and the views taken of them then cost no reference counting (an atomic operation
    each, hundreds per derivative). Such a view is valid while ``buf`` lives: for the duration
    of the compiled call that received ``buf``. Returned to Python, it owns nothing: Python
    code takes its views of the buffers with :func:`_numpy_views`."""
    if not (isinstance(buf, types.Array) and buf.ndim == 1 and buf.layout == "C"
            and isinstance(shape, types.BaseTuple) and len(shape) > 0
            and all(isinstance(t, types.Integer) for t in shape)):
        return None
    result = buf.copy(ndim=len(shape), layout="C")

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, args[0])
        dims = [context.cast(builder, d, t, types.intp)
                for d, t in zip(cgutils.unpack_tuple(builder, args[1]), sig.args[1])]
        strides = [src.itemsize]
        for d in dims[:0:-1]:
            strides.insert(0, builder.mul(strides[0], d))
        out = make_array(result)(context, builder)
        populate_array(out, data=src.data, shape=dims, strides=strides, itemsize=src.itemsize,
                       meminfo=None, parent=src.parent)
        return impl_ret_borrowed(context, builder, result, out._getvalue())

    return result(buf, shape), codegen


@njit(**JIT)
def _view_size(length, o, shape):
    """prod(shape), checked to fit in a buffer of ``length`` from offset ``o`` (IndexError if not).
    Called, not inlined: its loop and raise would add blocks to every entry that inlines the
    views, and numba's inlining copies a callee once per block (compile time ~ blocks x variables)."""
    n = 1
    for s in shape:
        n *= s
    if o < 0 or o + n > length:
        raise IndexError("packed view outside its buffer")
    return n


@njit(inline="always", **JIT)
def _view(buf, o, shape):
    """buf[o:o + prod(shape)] as an array of ``shape`` (C order)."""
    return _as_shape(buf[o:o + _view_size(buf.shape[0], o, shape)], shape)


def tree_sizes(nb: int, nc: int):
    """(float, int) buffer lengths of a packed tree with nb bodies and nc contact points."""
    return 8 + nb * 48 + (nb - 1) + nc * 7, 3 + 3 * nb + 2 * nc


def work_sizes(nb: int, nc: int):
    """(float, int) buffer lengths of a packed workspace."""
    return nb * 98 + 3 * 36 + nc * 10 + 4 * MAX_PLANES, nc


@njit(inline="always", **JIT)  # inlined: the views then cost no reference counting
def tree_views(tf, ti):
    """TreeArrays of views into the packed buffers (layout: ti = [nb, nc, law, parent, jkind,
    jaxis, cp_body, cp_group_end]; tf = [K, D, mu, Kt, Dt, gravity(3), Etree, rtree, inertia,
    friction, cp_pos, cp_sphere])."""
    nb, nc = ti[0], ti[1]
    o = 8
    Etree = _view(tf, o, (nb, 3, 3))
    o += 9 * nb
    rtree = _view(tf, o, (nb, 3))
    o += 3 * nb
    inertia = _view(tf, o, (nb, 6, 6))
    o += 36 * nb
    friction = tf[o:o + nb - 1]
    o += nb - 1
    cp_pos = _view(tf, o, (nc, 3))
    o += 3 * nc
    cp_sphere = _view(tf, o, (nc, 4))
    oi = 3 + 3 * nb
    return TreeArrays(ti[3:3 + nb], ti[3 + nb:3 + 2 * nb], ti[3 + 2 * nb:oi], Etree, rtree,
                      inertia, tf[5:8], friction, ti[oi:oi + nc], cp_pos,
                      tf[0], tf[1], tf[2], tf[3], tf[4], cp_sphere, ti[oi + nc:oi + 2 * nc], ti[2])


@njit(inline="always", **JIT)
def work_views(wf, wi, nb, nc):
    """Work of views into the packed workspace buffers."""
    o = 0
    Eup = _view(wf, o, (nb, 3, 3))
    o += 9 * nb
    rup = _view(wf, o, (nb, 3))
    o += 3 * nb
    E0 = _view(wf, o, (nb, 3, 3))
    o += 9 * nb
    p0 = _view(wf, o, (nb, 3))
    o += 3 * nb
    v = _view(wf, o, (nb, 6))
    o += 6 * nb
    c = _view(wf, o, (nb, 6))
    o += 6 * nb
    IA = _view(wf, o, (nb, 6, 6))
    o += 36 * nb
    pA = _view(wf, o, (nb, 6))
    o += 6 * nb
    a = _view(wf, o, (nb, 6))
    o += 6 * nb
    U = _view(wf, o, (nb, 6))
    o += 6 * nb
    d = wf[o:o + nb]
    o += nb
    u = wf[o:o + nb]
    o += nb
    fext = _view(wf, o, (nb, 6))
    o += 6 * nb
    X = _view(wf, o, (6, 6))
    T = _view(wf, o + 36, (6, 6))
    L = _view(wf, o + 72, (6, 6))
    o += 108
    cp_pos_world = _view(wf, o, (nc, 3))
    cp_vel_world = _view(wf, o + 3 * nc, (nc, 3))
    cp_force = _view(wf, o + 6 * nc, (nc, 3))
    cp_normal = wf[o + 9 * nc:o + 10 * nc]
    o += 10 * nc
    planes = _view(wf, o, (MAX_PLANES, 4))
    return Work(Eup, rup, E0, p0, v, c, IA, pA, a, U, d, u, fext, X, T, L,
                cp_pos_world, cp_vel_world, cp_force, cp_normal, wi[:nc], planes)


def interpreted(function, overloads=None):
    """The Python function of the compiled ``function`` (an ``njit`` dispatcher) that calls,
    recursively, the interpreted versions of the compiled functions it calls: the same
    operations in the same order, run by the interpreter, so nothing is compiled (numba's
    compile of a call tree costs seconds; a one-off caller such as the start solve makes a
    few hundred calls of ~2 ms each: docs/benchmarks.md, "The first run's CPU").

    ``overloads`` maps a compiled-only stub (an ``@overload`` target) to its overload
    function, which is asked for the implementation of the arguments' numba types at each
    call. :func:`_as_shape` becomes a numpy reshape (a view of the same memory). The results
    equal the compiled ones bit for bit where numba compiles plain IEEE operations (no
    ``fastmath``: the data entries and the views; tests/test_start_interpreted.py)."""
    return _Interpreter(overloads or {}).convert(function)


class _Interpreter:
    """The conversion of :func:`interpreted`, memoised per compiled function."""

    def __init__(self, overloads):
        self.overloads, self.memo = overloads, {id(_as_shape): _reshaped}

    def convert(self, obj):
        """``obj`` as the interpreted code calls it: a compiled function as its interpreted
        version, an overload's stub as its resolver, anything else as it is."""
        key = id(obj)
        if key not in self.memo:
            if isinstance(obj, CPUDispatcher):
                self._function(obj.py_func, key)
            elif any(obj is stub for stub in self.overloads):
                self.memo[key] = self._resolver(self.overloads[obj])
            else:
                return obj
        return self.memo[key]

    def _function(self, py, key=None):
        """``py`` with its globals and closure converted (memoised under ``key`` first: a callee
        that calls back finds it)."""
        scope = dict(py.__globals__)
        cells = py.__closure__ and tuple(pytypes.CellType(self.convert(c.cell_contents)) for c in py.__closure__)
        out = pytypes.FunctionType(py.__code__, scope, py.__name__, py.__defaults__, cells)
        if key is not None:
            self.memo[key] = out
        for name in py.__code__.co_names:
            if name in scope:
                scope[name] = self.convert(scope[name])
        return out

    def _resolver(self, overload):
        """A stub's stand-in: the interpreted implementation ``overload`` gives for the numba
        types of the arguments (converted once per types; not memoised by ``id``: each is a new
        function, whose ``id`` a later one may reuse)."""
        implementations = {}

        def call(*args):
            kinds = tuple(typeof(a) for a in args)
            f = implementations.get(kinds)
            if f is None:
                f = implementations[kinds] = self._function(overload(*kinds))
            return f(*args)

        return call


def _reshaped(buf, shape):
    """:func:`_as_shape` in Python: a numpy view of ``buf`` in ``shape``."""
    return buf.reshape(shape)


def _numpy_views(views, buffers):
    """The same views as plain numpy views of ``buffers``.

    Arrays returned by compiled code are owned by numba's runtime (or, made by :func:`_view`,
    by nothing); such arrays held by an object that lives until interpreter shutdown (an FMU
    instance in a reference cycle) were seen to corrupt the heap at exit. So Python keeps plain
    numpy views, located by address."""
    out = []
    for view in views:
        if not isinstance(view, np.ndarray):
            out.append(view)
            continue
        for buf in buffers:
            start = view.ctypes.data - buf.ctypes.data
            if view.dtype == buf.dtype and 0 <= start <= buf.nbytes - view.nbytes:
                n = start // buf.itemsize
                out.append(buf[n:n + view.size].reshape(view.shape))
                break
        else:
            raise AssertionError("a view outside its buffers")
    return type(views)(*out)


def make_packed_work(nb: int, nc: int):
    """(wf, wi, work): zeroed workspace buffers and the Work of views into them."""
    nf, ni = work_sizes(nb, nc)
    wf, wi = np.zeros(nf), np.zeros(ni, dtype=np.int64)
    return wf, wi, packed_work_views(wf, wi, nb, nc)


def make_work(nb: int, nc: int) -> Work:
    """Scratch space for a tree of ``nb`` bodies and ``nc`` contact points."""
    return make_packed_work(nb, nc)[2]


def pack_tree(tree: TreeArrays):
    """(tf, ti): the packed form of a TreeArrays (see :func:`tree_views`)."""
    nb, nc = tree.parent.shape[0], tree.cp_body.shape[0]
    nf, ni = tree_sizes(nb, nc)
    tf, ti = np.zeros(nf), np.zeros(ni, dtype=np.int64)
    ti[0], ti[1], ti[2] = nb, nc, tree.law
    tf[0:5] = tree.K, tree.D, tree.mu, tree.Kt, tree.Dt
    for name, view in zip(TreeArrays._fields, packed_tree_views(tf, ti)):
        if isinstance(view, np.ndarray):
            view[...] = getattr(tree, name)
    return tf, ti


def packed_tree_views(tf, ti) -> TreeArrays:
    """TreeArrays of plain numpy views into packed tree buffers: :func:`tree_views` interpreted
    (the one layout; nothing compiled in a process that only makes buffers)."""
    return _python_scalars(_TREE_VIEWS(tf, ti))


def packed_work_views(wf, wi, nb: int, nc: int) -> Work:
    """Work of plain numpy views into packed workspace buffers (:func:`work_views` interpreted)."""
    return _WORK_VIEWS(wf, wi, nb, nc)


def _python_scalars(views):
    """``views`` with numpy scalars as Python's, as the compiled views return them."""
    return type(views)(*(v.item() if isinstance(v, np.generic) else v for v in views))


_TREE_VIEWS, _WORK_VIEWS = interpreted(tree_views), interpreted(work_views)
