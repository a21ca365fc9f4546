"""The speed-ups of the compiled derivative give the results of the plain paths.

The block-form ABA is checked against the dense one (and, in test_dynamics, against
Pinocchio). The bounded contact (:func:`kernels.contact_law_bounded`, used by :func:`kernels.derivative`)
is checked against the path that evaluates the contact law at every point
(:func:`kernels.derivative_full`), on states with wheels in, out of and just at contact, on
flat and piecewise terrain."""
from pathlib import Path

import numpy as np
import pytest

from ssmm_core import kernels
from ssmm_core.engine import simulator, spatial
from ssmm_core.engine import model as M
from ssmm_core.engine.contact import Terrain
from ssmm_core.engine.dynamics import packed_tree
from model_helpers import block_model, random_state

RAMP = Terrain.piecewise(((0, 0, 1), 0.0), [((1.5, 6.0, -5.0, 5.0), (-np.sin(0.2), 0, np.cos(0.2)), -0.3),
                                            ((-4.0, -0.5, -5.0, 0.0), (0, 0, 1), 0.12)])
# more planes near one group of points than the bound handles (kernels.MAX_PLANES): all evaluated
STRIPS = Terrain.piecewise(((0, 0, 1), 0.0), [((x, x + 0.4, -5.0, 5.0), (0, 0, 1), 0.01 * (k % 3))
                                              for k, x in enumerate(np.arange(-3.0, 3.0, 0.04))])


def _both(model, terrain, y, tau=None):
    """(ydot, per-point outputs, points left unevaluated) of the bounded and of the full
    derivative at y; world positions are pre-set to NaN to see which points were skipped."""
    tf, ti, tree = packed_tree(model)
    tau = np.zeros(model.n_joints) if tau is None else tau
    out = []
    for fn in (kernels.derivative, kernels.derivative_full):
        _, _, w = kernels.make_packed_work(model.n_bodies, model.n_contact_points)
        w.cp_pos_world[:] = np.nan
        ydot = np.zeros_like(y)
        fn(tree, terrain.planes, y, tau, w, ydot)
        skipped = np.isnan(w.cp_pos_world[:, 0])
        out.append((ydot, w.cp_force.copy(), w.cp_normal.copy(), w.cp_state.copy(), skipped))
    return out


def _assert_same(bounded, full):
    """Equal to round-off: kernels.derivative contracts multiply-adds (fused, one rounding
    instead of two), derivative_full does not."""
    yb, fb, nb, sb, _ = bounded
    yf, ff, nf, sf, skipped_full = full
    assert not skipped_full.any()
    scale = max(1.0, np.abs(yf).max())
    np.testing.assert_allclose(yb, yf, rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_array_equal(sb, sf)
    np.testing.assert_allclose(nb, nf, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(nf).max()))
    np.testing.assert_allclose(fb, ff, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(ff).max()))


def _state(model, rng, height, tilt, u_scale=1e-3):
    """A state of the machine at a given base height (m) and random tilt (rad), random
    velocities, joint angles and ground deformations."""
    p = rng.normal(scale=tilt, size=4)
    p[0] = 1.0
    p /= np.linalg.norm(p)
    x = np.concatenate([p, [rng.normal(), rng.normal(), height], rng.normal(scale=0.5, size=6)])
    q = np.r_[rng.uniform(-np.pi, np.pi, 4), model.q0[4:] + rng.normal(scale=0.2, size=model.n_joints - 4)]
    qd = rng.normal(size=model.n_joints)
    y = simulator.initial_state(model, x, q, qd)
    y[simulator.StateLayout(model).size - 3 * model.n_contact_points:] = rng.normal(
        scale=u_scale, size=3 * model.n_contact_points)
    return y


@pytest.mark.parametrize("ncp", [32, 128])
@pytest.mark.parametrize("terrain", [Terrain.flat(), Terrain.flat((0.1, -0.2, 1.0), 0.05, normalise=True), RAMP,
                                     STRIPS], ids=["flat", "tilted", "piecewise", "many planes"])
def test_bounded_derivative_equals_the_full_one(ncp, terrain):
    """Independent reference: the full path (every point evaluated). Random states from
    lifted (every wheel free) to sunk (most points in contact), with non-zero deformations on
    free points (their relaxation rate is the one output a skipped point still computes)."""
    model = M.cat262c(n_contact_points=ncp)
    rng = np.random.default_rng(ncp)
    seen = {"skipped": 0, "in contact": 0}
    for height in (3.0, 1.2, 0.95, 0.92, 0.9, 0.85, 0.6):
        for _ in range(3):
            y = _state(model, rng, height, tilt=0.15)
            bounded, full = _both(model, terrain, y, rng.normal(scale=500.0, size=model.n_joints))
            _assert_same(bounded, full)
            seen["skipped"] += bounded[4].sum()
            seen["in contact"] += (full[3] > 0).sum()
            assert not (bounded[4] & (full[3] > 0)).any()  # no point in contact was skipped
    assert seen["skipped"] > 0 and seen["in contact"] > 0  # both kinds of state were visited


def test_a_lifted_machine_evaluates_no_point_and_a_grazing_point_is_evaluated():
    """Change-detector of the bound itself: lifted, every point is skipped; lowered until its
    lowest rim point is 1e-12 m in the ground, that point is in contact in both paths."""
    model = M.cat262c()
    y = simulator.initial_state(model, np.r_[1.0, 0, 0, 0, 0, 0, 3.0, np.zeros(6)])
    bounded, full = _both(model, Terrain.flat(), y)
    _assert_same(bounded, full)
    assert bounded[4].all()
    tf, ti, tree = packed_tree(model)
    _, _, w = kernels.make_packed_work(model.n_bodies, model.n_contact_points)
    kernels.derivative_full(tree, Terrain.flat().planes, y, np.zeros(model.n_joints), w, np.zeros_like(y))
    for gap in (-1e-12, 1e-12):
        yg = y.copy()
        yg[6] -= w.cp_pos_world[:, 2].min() - gap
        bounded, full = _both(model, Terrain.flat(), yg)
        _assert_same(bounded, full)
        assert (full[3] > 0).any() == (gap < 0)


def test_bounded_path_in_a_run_matches_the_full_path():
    """Independent reference: the full derivative driven by the same RK4 loop in Python, over
    a drop onto the ground and a drive-off (contacts made and broken)."""
    model = M.cat262c()
    sim = simulator.Simulator(model, integrator="rk4")
    tau = np.r_[[593.0] * 4, 0.0]
    y = sim.y.copy()
    h = 1e-3
    for step in range(300):
        sim.advance(h, tau)
        k = []
        for c, base in ((0.0, None), (0.5, 0), (0.5, 1), (1.0, 2)):
            yi = y if base is None else y + c * h * k[base]
            k.append(sim.derivative(tau, yi))
        y = y + h / 6 * (k[0] + 2 * k[1] + 2 * k[2] + k[3])
        y[:4] /= np.linalg.norm(y[:4])
    np.testing.assert_allclose(sim.y, y, rtol=1e-9, atol=1e-10)


def test_contact_groups_hold_their_points():
    """Analytic: every group is a run of consecutive points on one body, and its sphere holds
    each of them."""
    for model in (M.cat262c(), M.cat262c(n_contact_points=256), block_model()):
        tree = packed_tree(model)[2]
        j = 0
        while j < model.n_contact_points:
            end = tree.cp_group_end[j]
            assert j < end <= model.n_contact_points
            assert np.all(tree.cp_body[j:end] == tree.cp_body[j])
            assert np.all(tree.cp_group_end[j:end] == end)
            centre, radius = tree.cp_sphere[j, :3], tree.cp_sphere[j, 3]
            assert np.all(tree.cp_sphere[j:end] == tree.cp_sphere[j])
            assert np.all(np.linalg.norm(tree.cp_pos[j:end] - centre, axis=1) <= radius + 1e-15)
            j = end


@pytest.mark.parametrize("machine", [M.cat262c, M.three_link_arm_machine])
def test_block_form_aba_equals_the_dense_one(machine):
    """Independent reference: the ABA with dense 6x6 transform products (aba_dense), and
    X^T I X itself against numpy, on random states with random external forces."""
    model = machine()
    tree = packed_tree(model)[2]
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, q, qd = random_state(model, rng, scale=2.0)
        tau = rng.normal(scale=100.0, size=model.n_joints)
        results = []
        for aba in (kernels.aba_blocks, kernels.aba_dense):
            w = kernels.make_work(model.n_bodies, 0)
            kernels.tree_kinematics(tree, x, q, qd, w)
            w.fext[:] = rng.normal(scale=50.0, size=(model.n_bodies, 6)) if not results else fext
            fext = w.fext.copy()
            qdd, a_base = np.zeros(model.n_joints), np.zeros(6)
            aba(tree, tau, w, qdd, a_base)
            results.append(np.r_[a_base, qdd])
        np.testing.assert_allclose(results[0], results[1], rtol=1e-11, atol=1e-11 * np.abs(results[1]).max())
    E, r = rng.normal(size=(3, 3)), rng.normal(size=3)
    E = np.linalg.qr(E)[0]
    A = rng.normal(size=(6, 6))
    I, IP = A @ A.T, rng.normal(size=(6, 6))
    expected = IP + spatial.plux(E, r).T @ I @ spatial.plux(E, r)
    kernels._add_congruence(E, r, I, np.zeros((6, 6)), np.zeros((6, 6)), IP)
    np.testing.assert_allclose(IP, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_simulator_entry_equals_the_packed_entry_points(integrator):
    """Independent reference: the packed entry points of separate buffers
    (rk4_advance_packed / euler_advance_packed), driven from Python with a copy of y, give bit
    for bit the states of Simulator.advance on its single float and int buffers."""
    model = M.cat262c()
    sim = simulator.Simulator(model, integrator=integrator)
    tf, ti, _ = packed_tree(model)
    wf, wi, _ = kernels.make_packed_work(model.n_bodies, model.n_contact_points)
    scratch = np.zeros((5, len(sim.y)))
    entry = {"rk4": kernels.rk4_advance_packed, "euler": kernels.euler_advance_packed}[integrator]
    y = sim.y.copy()
    for step in range(200):
        tau = np.r_[[593.0] * 4, 8000.0 + step]
        sim.advance(2.5e-3, tau)  # three internal steps of 2.5/3 ms
        assert entry(tf, ti, sim.terrain.planes, y, tau, 2.5e-3 / 3, 3, wf, wi, scratch) == 3
        assert np.array_equal(sim.y, y)


def test_packed_views_are_the_reshaped_slices():
    """Independent reference: numpy's reshape of the same slices; a view that would reach past
    its buffer is refused."""
    buf = np.arange(40.0)
    for o, shape in ((0, (40,)), (3, (2, 3, 4)), (10, (5, 6)), (40, (0, 3))):
        view = kernels._view(buf, o, shape)
        np.testing.assert_array_equal(view, buf[o:o + int(np.prod(shape))].reshape(shape))
    with pytest.raises(IndexError):
        kernels._view(buf, 30, (3, 4))


@pytest.mark.parametrize("short", ["tf", "ti", "wf", "wi"])
def test_packed_calls_refuse_buffers_shorter_than_their_layout(short):
    """Behaviour: the compiled tree and workspace views (taken unchecked at their offsets after
    one check of each buffer pair's layout) refuse a buffer one entry shorter than the layout
    of its body and point counts, with IndexError, instead of reading past it; the full
    buffers give, bit for bit, the derivative on the tree's own views (numpy views of the same
    buffers)."""
    model = M.cat262c(n_contact_points=4)
    tf, ti, tree = packed_tree(model)
    wf, wi, w = kernels.make_packed_work(model.n_bodies, model.n_contact_points)
    y, tau = simulator.initial_state(model), np.zeros(model.n_joints)
    ydot, expected = np.zeros_like(y), np.zeros_like(y)
    kernels.derivative_full(tree, Terrain.flat().planes, y, tau, w, expected)
    kernels.derivative_packed(tf, ti, Terrain.flat().planes, y, tau, wf, wi, ydot)
    np.testing.assert_array_equal(ydot, expected)
    buffers = {"tf": tf, "ti": ti, "wf": wf, "wi": wi}
    buffers[short] = buffers[short][:-1].copy()
    with pytest.raises(IndexError, match="outside their buffers"):
        kernels.derivative_packed(buffers["tf"], buffers["ti"], Terrain.flat().planes, y, tau, buffers["wf"],
                                  buffers["wi"], ydot)


def test_plain_and_full_paths_are_bit_for_bit_those_before_the_speed_ups():
    """Guards against change only: the plain path (every point, dense ABA) and
    derivative_full give bit for bit the ydot that the kernels of commit 982523e (before the
    scalar rewrite of kinematics, contact and ABA) gave at the same states
    (tests/kernel_reference.npz: a Cat 262C with 16 points per wheel at rest, cruising and
    turning, and perturbed states, on a tilted plane)."""
    ref = np.load(Path(__file__).with_name("kernel_reference.npz"))
    # the ground constants the reference was recorded with (the parameter file's D is now 5000)
    model = M.cat262c(n_contact_points=16, contact=M.ContactParams(K=1.0e6, D=1000.0, mu=0.55, Kt=2.0e6, Dt=5.0e3))
    tree = packed_tree(model)[2]
    in_contact = 0
    for y, tau, plain, full in zip(ref["y"], ref["tau"], ref["plain"], ref["full"]):
        for expected, blocked in ((plain, False), (full, True)):
            _, _, w = kernels.make_packed_work(model.n_bodies, model.n_contact_points)
            ydot = np.zeros_like(y)
            if blocked:
                kernels.derivative_full(tree, ref["terrain"], y, tau, w, ydot)
            else:
                kernels._derivative(tree, ref["terrain"], y, tau, w, ydot, False, False)
            assert np.array_equal(ydot, expected)
        in_contact += (w.cp_normal > 0).sum()
    assert in_contact > 0


@pytest.mark.parametrize("terrain", [Terrain.flat(), RAMP], ids=["flat", "piecewise"])
def test_default_derivative_equals_the_full_one_along_runs(terrain):
    """Independent reference: derivative_full (every point, no contracted multiply-adds) at
    the states of runs at rest, driving straight and turning, and of those states perturbed
    (points pushed in and out of contact): relative difference of ydot below 1e-12."""
    model = M.cat262c()
    tree = packed_tree(model)[2]
    rng = np.random.default_rng(7)
    worst, n = 0.0, 0
    for tau in (np.r_[[0.0] * 4, 9000.0], np.r_[[593.0] * 4, 9000.0], np.r_[800.0, 800.0, -400.0, -400.0, 9000.0]):
        sim = simulator.Simulator(model, terrain=terrain)
        for step in range(8):
            sim.advance(0.1, tau)
            for k in range(3):
                y = sim.y.copy()
                if k:
                    y[6] += rng.normal(scale=0.02)
                    y[7:13] += rng.normal(scale=0.5, size=6)
                    y[23:] += rng.normal(scale=1e-3, size=len(y) - 23)
                bounded, full = _both(model, terrain, y, tau)
                _assert_same(bounded, full)
                worst = max(worst, np.abs(bounded[0] - full[0]).max() / np.abs(full[0]).max())
                n += (full[3] > 0).sum()
    assert worst < 1e-12 and n > 0


PARTS = {"tree_kinematics": False, "contact_law": False, "contact_law_bounded": False, "aba_blocks": False,
         "aba_dense": False, "kinematics_contracted": True, "contact_bounded_contracted": True,
         "aba_blocked_contracted": True}


@pytest.mark.parametrize("name", sorted(PARTS))
def test_parts_are_spliced_by_llvm_with_flags_of_their_own(name):
    """Guards against change only (docs/benchmarks.md, "One compile per part"): each large part
    is compiled once and inlined by LLVM (numba's ``forceinline``), and sets its fastmath itself:
    a called numba function without flags takes those of whichever caller compiles it first, so
    the full derivative's bits (test above) would depend on the order of the first calls."""
    import ssmm_core.kernels.articulated, ssmm_core.kernels.contact, ssmm_core.kernels.poses  # noqa: E401
    modules = (ssmm_core.kernels.poses, ssmm_core.kernels.contact, ssmm_core.kernels.articulated)
    part = next(getattr(m, name) for m in modules if hasattr(m, name))
    options = part.targetoptions
    assert options.get("forceinline") is True and "fastmath" in options
    assert (options["fastmath"] == {"contract"}) == PARTS[name]
