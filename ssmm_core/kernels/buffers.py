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

def _viewable(buf, shape) -> bool:
    """Whether the numba types ``buf`` (1-d, C-contiguous) and ``shape`` (a tuple of ints) make a
    view (:func:`_as_shape`, :func:`_as_shape_at`)."""
    return (isinstance(buf, types.Array) and buf.ndim == 1 and buf.layout == "C"
            and isinstance(shape, types.BaseTuple) and len(shape) > 0
            and all(isinstance(t, types.Integer) for t in shape))


def _emit_view(context, builder, result, buf_type, buf, shape_type, shape, start=None):
    """The LLVM of a C-order view of type ``result`` on ``buf``'s memory from element ``start``
    (an intp value; None: its first), in ``shape``: no reference to the memory (no meminfo)."""
    src = make_array(buf_type)(context, builder, buf)
    dims = [context.cast(builder, d, t, types.intp) for d, t in zip(cgutils.unpack_tuple(builder, shape), shape_type)]
    strides = [src.itemsize]
    for d in dims[:0:-1]:
        strides.insert(0, builder.mul(strides[0], d))
    data = src.data if start is None else builder.gep(src.data, [start], inbounds=True)
    out = make_array(result)(context, builder)
    populate_array(out, data=data, shape=dims, strides=strides, itemsize=src.itemsize, meminfo=None,
                   parent=src.parent)
    return impl_ret_borrowed(context, builder, result, out._getvalue())


@intrinsic
def _as_shape(typingctx, buf, shape):
    """``buf`` (1-d, C-contiguous) as an array of ``shape`` (a tuple of ints whose product is
    ``len(buf)``; :func:`_view` checks it), without ``reshape``'s run-time call (~60 ns a view,
    2 µs for the views of one packed call) and without a reference to ``buf``'s memory: the
    views and the views taken of them then cost no reference counting (an atomic operation
    each, hundreds per derivative). Such a view is valid while ``buf`` lives: for the duration
    of the compiled call that received ``buf``. Returned to Python, it owns nothing: Python
    code takes its views of the buffers with :func:`_numpy_views`."""
    if not _viewable(buf, shape):
        return None
    result = buf.copy(ndim=len(shape), layout="C")

    def codegen(context, builder, sig, args):
        return _emit_view(context, builder, result, sig.args[0], args[0], sig.args[1], args[1])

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


@intrinsic
def _as_shape_at(typingctx, buf, o, shape):
    """:func:`_as_shape` of ``buf[o:o + prod(shape)]``, without the slice: its bounds' clamping
    (blocks and branches in every entry that inlines the views, ~45 of them a packed call) is
    replaced by one check of the whole layout per buffer pair (:func:`_layout_fits`). Unchecked:
    the caller makes sure the view fits."""
    if not (_viewable(buf, shape) and isinstance(o, types.Integer)):
        return None
    result = buf.copy(ndim=len(shape), layout="C")

    def codegen(context, builder, sig, args):
        start = context.cast(builder, args[1], sig.args[1], types.intp)
        return _emit_view(context, builder, result, sig.args[0], args[0], sig.args[2], args[2], start)

    return result(buf, o, shape), codegen


@njit(**JIT)
def _layout_fits(nf, ni, end_f, end_i, nb, nc):
    """Check that a packed layout for nb >= 1 bodies and nc >= 0 contact points, ending at
    ``end_f`` / ``end_i``, fits float and int buffers of ``nf`` / ``ni`` entries (IndexError
    if not). Called, not inlined (its raise would add blocks to every entry), once per buffer
    pair: the views after it are taken unchecked (:func:`_as_shape_at`)."""
    if nb < 1 or nc < 0 or end_f > nf or end_i > ni:
        raise IndexError("packed views outside their buffers")


@njit(inline="always", **JIT)
def _at(buf, o, n):
    """buf[o:o + n], unchecked (:func:`_layout_fits` checked the layout)."""
    return _as_shape_at(buf, o, (n,))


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
    o_E = 8
    o_r = o_E + 9 * nb
    o_I = o_r + 3 * nb
    o_f = o_I + 36 * nb
    o_p = o_f + nb - 1
    o_s = o_p + 3 * nc
    oi = 3 + 3 * nb
    _layout_fits(tf.shape[0], ti.shape[0], o_s + 4 * nc, oi + 2 * nc, nb, nc)
    return TreeArrays(_at(ti, 3, nb), _at(ti, 3 + nb, nb), _at(ti, 3 + 2 * nb, nb),
                      _as_shape_at(tf, o_E, (nb, 3, 3)), _as_shape_at(tf, o_r, (nb, 3)),
                      _as_shape_at(tf, o_I, (nb, 6, 6)), _at(tf, 5, 3), _at(tf, o_f, nb - 1), _at(ti, oi, nc),
                      _as_shape_at(tf, o_p, (nc, 3)),
                      tf[0], tf[1], tf[2], tf[3], tf[4], _as_shape_at(tf, o_s, (nc, 4)), _at(ti, oi + nc, nc), ti[2])


@njit(inline="always", **JIT)
def work_views(wf, wi, nb, nc):
    """Work of views into the packed workspace buffers."""
    o_Eup = 0
    o_rup = o_Eup + 9 * nb
    o_E0 = o_rup + 3 * nb
    o_p0 = o_E0 + 9 * nb
    o_v = o_p0 + 3 * nb
    o_c = o_v + 6 * nb
    o_IA = o_c + 6 * nb
    o_pA = o_IA + 36 * nb
    o_a = o_pA + 6 * nb
    o_U = o_a + 6 * nb
    o_d = o_U + 6 * nb
    o_u = o_d + nb
    o_fext = o_u + nb
    o_X = o_fext + 6 * nb
    o_cp = o_X + 108
    o_planes = o_cp + 10 * nc
    _layout_fits(wf.shape[0], wi.shape[0], o_planes + 4 * MAX_PLANES, nc, nb, nc)
    return Work(_as_shape_at(wf, o_Eup, (nb, 3, 3)), _as_shape_at(wf, o_rup, (nb, 3)),
                _as_shape_at(wf, o_E0, (nb, 3, 3)), _as_shape_at(wf, o_p0, (nb, 3)),
                _as_shape_at(wf, o_v, (nb, 6)), _as_shape_at(wf, o_c, (nb, 6)), _as_shape_at(wf, o_IA, (nb, 6, 6)),
                _as_shape_at(wf, o_pA, (nb, 6)), _as_shape_at(wf, o_a, (nb, 6)), _as_shape_at(wf, o_U, (nb, 6)),
                _at(wf, o_d, nb), _at(wf, o_u, nb), _as_shape_at(wf, o_fext, (nb, 6)),
                _as_shape_at(wf, o_X, (6, 6)), _as_shape_at(wf, o_X + 36, (6, 6)), _as_shape_at(wf, o_X + 72, (6, 6)),
                _as_shape_at(wf, o_cp, (nc, 3)), _as_shape_at(wf, o_cp + 3 * nc, (nc, 3)),
                _as_shape_at(wf, o_cp + 6 * nc, (nc, 3)), _at(wf, o_cp + 9 * nc, nc), _at(wi, 0, nc),
                _as_shape_at(wf, o_planes, (MAX_PLANES, 4)))


def interpreted(function, overloads=None):
    """The Python function of the compiled ``function`` (an ``njit`` dispatcher) that calls,
    recursively, the interpreted versions of the compiled functions it calls: the same
    operations in the same order, run by the interpreter, so nothing is compiled (numba's
    compile of a call tree costs seconds; a one-off caller such as the start solve makes a
    few hundred calls of ~2 ms each: docs/benchmarks.md, "The first run's CPU").

    ``overloads`` maps a compiled-only stub (an ``@overload`` target) to its overload
    function, which is asked for the implementation of the arguments' numba types at each
    call. :func:`_as_shape` and :func:`_as_shape_at` become numpy reshapes (views of the same memory). The results
    equal the compiled ones bit for bit where numba compiles plain IEEE operations (no
    ``fastmath``: the data entries and the views; tests/test_start_interpreted.py)."""
    return _Interpreter(overloads or {}).convert(function)


class _Interpreter:
    """The conversion of :func:`interpreted`, memoised per compiled function."""

    def __init__(self, overloads):
        self.overloads, self.memo = overloads, {id(_as_shape): _reshaped, id(_as_shape_at): _reshaped_at}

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


def _reshaped_at(buf, o, shape):
    """:func:`_as_shape_at` in Python: a numpy view of ``buf[o:]`` in ``shape``."""
    n = 1
    for d in shape:
        n *= int(d)
    return buf[o:o + n].reshape(shape)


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
