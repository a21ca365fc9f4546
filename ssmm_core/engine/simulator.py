"""Fixed-step integration of the full SSMM state (thesis §3.3 flowchart): semi-implicit Euler
(the default, :data:`DEFAULT_INTEGRATOR`: one derivative evaluation a step, first order),
classical RK4 (four evaluations a step; for speed, see ``python -m ssmm_core.tools.bench``) or
the linearly implicit Euler ``"implicit_euler"`` (:mod:`ssmm_core.kernels.implicit`: one
evaluation and an implicit solve of the contact's stiff part a step; first order, steps to
10 ms on the compliant contact).

:class:`Simulator` owns a model (never mutated), a terrain and the state array ``y`` (layout in
:mod:`ssmm_core.kernels`). ``advance(dt, tau)`` integrates with zero-order-hold torques over
``dt`` in equal internal steps no longer than ``h``: a ``dt`` that is not a multiple of ``h`` is
split into ``ceil(dt/h)`` equal steps. The whole loop runs compiled, in one call on two
buffers (:func:`kernels.make_sim_buffers`); ``y`` is updated in place, and only if the new
state is finite and within the bounds of the divergence guard (:mod:`ssmm_core.engine.guard`;
else :class:`DivergenceError`).
"""
from __future__ import annotations

import collections
import math
import struct

import numpy as np

from .. import kernels
from . import contact_laws, guard
from .contact import ContactState, Terrain, contact_state_from_work
from .dynamics import check_base_state, check_vector, packed_tree
from .model import Model
from .spatial import rpy_from_E, rq


#: The default integrator, chosen on accuracy against cost (``ssmm bench --integrators``, the
#: "Choosing the integrator" in ``docs/benchmarks.md``): at a 1 ms step semi-implicit Euler stays within 8e-4 m and 1e-3 rad
#: of a converged RK4 (0.125 ms) on every thesis scenario, far inside the regression band, with
#: a quarter of RK4's derivative evaluations; the thesis's validation rows agree to 3 digits.
DEFAULT_INTEGRATOR = "euler"


#: What compiled code that evaluates at a simulator's state reads (``Simulator.packed``, views):
#: the packed tree (tree_f, tree_i) and workspace (work_f, work_i) of ``kernels``, the held
#: torques ``tau`` (N m), the last derivative ``ydot`` (an implicit advance writes only its
#: deformation rates there: its step takes ``M nu'`` from the RNEA, not ``nu'``) and the
#: workspace as a ``kernels.Work``.
PackedBuffers = collections.namedtuple("PackedBuffers", "tree_f tree_i work_f work_i tau ydot work")


#: an internal step may reach this fraction of an integrator's stability limit on a linearised
#: contact mode (room for the nonlinear contact around it; 0.9 keeps Euler's limit on the
#: tangential relaxation at 1.8 Dt/Kt, the bound checked since the contact model was written)
STABILITY_MARGIN = 0.9


def _one_step(integrator: str, A: np.ndarray, h: float) -> np.ndarray:
    """The map of one internal step of ``integrator`` on the linear mode ``ẋ = A x``: RK4's
    4th-order Taylor polynomial of ``h A``; Euler as :func:`kernels.euler_advance` takes it, a
    1-state mode (a ground deformation) explicitly, a 2-state (position, velocity) one
    semi-implicitly (the velocity first, the position with the new velocity)."""
    n = len(A)
    if integrator == "implicit_euler":  # kernels.implicit: damping implicit, stiffness explicit
        if n == 1:
            return np.eye(1) / (1.0 - h * A)
        (_, _), (a, b) = A
        v = np.array([h * a, 1.0]) / (1.0 - h * b)
        return np.array([np.array([1.0, 0.0]) + h * v, v])
    if integrator == "rk4":
        hA, term, step = h * A, np.eye(n), np.eye(n)
        for k in range(1, 5):
            term = term @ hA / k
            step = step + term
        return step
    if n == 1:
        return np.eye(1) + h * A
    (_, _), (a, b) = A  # x' = v, v' = a x + b v
    v = np.array([h * a, 1.0 + h * b])
    return np.array([np.array([1.0, 0.0]) + h * v, v])


def _mode_limit(integrator: str, A: np.ndarray) -> float:
    """The longest step (s) at which ``integrator`` keeps the mode ``ẋ = A x`` from growing
    (spectral radius of :func:`_one_step` at most 1), bisected past the first growing step of
    a doubling scan from a tenth of the mode's time constant; inf for a mode that never grows."""
    rate = max(abs(np.linalg.eigvals(A)))
    grows = lambda h: max(abs(np.linalg.eigvals(_one_step(integrator, A, h)))) > 1.0 + 1e-12
    lo = 0.1 / rate
    if grows(lo):
        raise ValueError(f"mode {A.tolist()!r} grows at every step")
    for _ in range(60):
        hi = 2.0 * lo
        if grows(hi):
            break
        lo = hi
    else:
        return math.inf
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if grows(mid) else (mid, hi)
    return lo


def contact_modes(model: Model) -> list:
    """[(what, A)]: the linearised modes of the compliant contact of ``model`` that limit an
    explicit step, from its constants and masses alone (no Jacobian): the tangential relaxation
    of a point's ground deformation out of contact or sliding, ``u' = -(Kt/Dt) u`` (1/s), and a
    wheel's vertical bounce on one contact point carrying its share of the weight (the law's
    tangent stiffness and damping at that point's static sinkage; the machine's mass over its
    wheels)."""
    c, law = model.contact, contact_laws.law(model.contact.law)
    modes = [(f"the ground's tangential relaxation rate Kt/Dt = {c.Kt / c.Dt:g} 1/s", np.array([[-c.Kt / c.Dt]]))]
    n_wheels = len(model.wheel_bodies)
    if n_wheels:
        mass = model.total_mass / n_wheels
        depth = law.sinkage(mass * float(np.linalg.norm(model.gravity)), c.K)
        if depth > 0.0:
            eps = 1e-6 * depth
            force = lambda d, dd: law.kernel(-d, -dd, c.K, c.D)[0]
            k = (force(depth + eps, 0.0) - force(depth - eps, 0.0)) / (2 * eps)  # N/m
            damping = (force(depth, eps) - force(depth, -eps)) / (2 * eps)  # N s/m
            modes.append((f"a wheel's bounce on one contact point ({k:.3g} N/m, {damping:.3g} N s/m under "
                          f"{mass:.4g} kg)", np.array([[0.0, 1.0], [-k / mass, -damping / mass]])))
    return modes


def step_limit(model: Model, integrator: str = DEFAULT_INTEGRATOR) -> tuple[float, str]:
    """(h_max s, the mode that sets it): the longest internal step ``integrator`` may take on
    ``model``, :data:`STABILITY_MARGIN` of its stability limit on the stiffest of
    :func:`contact_modes` (computed from the integrator's step map, :func:`_one_step`); inf and
    "" without contact points."""
    if integrator not in Simulator.INTEGRATORS:
        raise ValueError(f"integrator must be one of {sorted(Simulator.INTEGRATORS)}, got {integrator!r}")
    if not model.n_contact_points:
        return math.inf, ""
    h, what = min((_mode_limit(integrator, A), what) for what, A in contact_modes(model))
    return STABILITY_MARGIN * float(h), what


def contact_event_step(model: Model, speed: float | None) -> float:
    """The longest internal step (s) that resolves the contact bumping of wheels rolling at
    ``speed`` (m/s): a rim contact point reaches the ground every 2 pi R / (N v) s (the bumping
    frequency v N / (2 pi R), thesis §4.2; N rim points per wheel, one more at its centre), and
    two steps per passage put that frequency at the step's Nyquist frequency 1 / (2 h):
    ``h <= pi R / (N v)``. An integrator whose stability allows longer steps
    (``"implicit_euler"``) no longer resolves the bumping beyond it (``ssmm bench --steps
    --plant-integrator implicit_euler``); inf without wheels or speed."""
    if not speed or not model.wheel_bodies:
        return math.inf
    rim = min(int(np.count_nonzero(model.contact_body == b)) for b in model.wheel_bodies) - 1
    return math.pi * model.wheel_radius / (rim * speed) if rim > 0 else math.inf


class SimulationError(RuntimeError):
    """The state became non-finite; the simulator keeps the state from before the call."""


class DivergenceError(SimulationError):
    """A step diverged: its state broke a bound of the guard (:mod:`ssmm_core.engine.guard`) or
    became non-finite; the simulator keeps the last good state. ``reason`` says which bound,
    ``t`` (s) is the last good state's time, ``state`` its summary (``guard.state_summary``)."""

    def __init__(self, message, reason, t, state):
        super().__init__(message)
        self.reason, self.t, self.state = reason, t, state


def _step_size(dt) -> float:
    """``dt`` as a float number of seconds; ValueError unless a positive finite number."""
    if not (isinstance(dt, (float, int, np.floating, np.integer)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"step size must be a positive number of seconds, got {dt!r}")
    return float(dt)


class StateLayout:
    """Where each quantity sits in the full state ``y`` of a model (docs/conventions.md, "State
    layout"; the compiled kernels use the same layout): slices ``quaternion`` (4, scalar first),
    ``position`` (3, m, F0), ``omega`` (3, rad/s, F1), ``velocity`` (3, m/s, F1), ``base`` (all 13),
    ``q`` and ``qd`` (n_joints each), ``deformation`` (3 per contact point, m, F0); ``size``."""

    quaternion, position, omega, velocity, base = slice(0, 4), slice(4, 7), slice(7, 10), slice(10, 13), slice(0, 13)

    def __init__(self, model: Model):
        nj, nc = model.n_joints, model.n_contact_points
        self.q, self.qd = slice(13, 13 + nj), slice(13 + nj, 13 + 2 * nj)
        self.deformation = slice(13 + 2 * nj, 13 + 2 * nj + 3 * nc)
        self.size = 13 + 2 * nj + 3 * nc

    def joint(self, body: int) -> int:
        """Index in y of the position of the joint of ``body`` (1, 2, ...; 0 is the base)."""
        return self.q.start + body - 1

    def joint_rate(self, body: int) -> int:
        """Index in y of the velocity of the joint of ``body``."""
        return self.qd.start + body - 1


def state_size(model: Model) -> int:
    """Length of the full state: 13 + 2 n_joints + 3 n_contact_points."""
    return StateLayout(model).size


def initial_state(model: Model, x=None, q=None, qd=None) -> np.ndarray:
    """Full state from base state and joint positions/velocities (defaults: the model's
    ``x0``/``q0``, joints at rest), with zero ground deformation."""
    nj = model.n_joints
    x = check_base_state(model.x0 if x is None else x)
    q = check_vector("q", model.q0 if q is None else q, nj)
    qd = check_vector("qd", np.zeros(nj) if qd is None else qd, nj)
    return np.concatenate([x, q, qd, np.zeros(3 * model.n_contact_points)])


class Simulator:
    """Integrates one machine on one terrain, the full state (docs/conventions.md, "State
    layout") in fixed internal steps.

    Parameters
    ----------
    model : Model
        The machine.
    terrain : Terrain, optional
        The ground (default: flat, z = 0).
    h : float, optional
        The internal step (s); ValueError unless positive and at most :func:`step_limit` of
        the integrator (Euler and RK4: the ground's tangential relaxation, h Kt/Dt below 1.8 and
        2.5; implicit_euler: a wheel's bounce).
    y0 : array_like, shape (n,), optional
        The initial full state (default: the model's ``x0``, ``q0``, at rest, no ground
        deformation; :func:`initial_state`).
    integrator : str, optional
        ``"euler"`` (semi-implicit Euler, the default), ``"rk4"`` or ``"implicit_euler"``
        (:attr:`INTEGRATORS`).

    Attributes
    ----------
    t : float
        The time (s).
    y : ndarray, shape (n,)
        The full state, updated in place by :meth:`advance`: read it, copy it to keep it, set it
        through :meth:`set_state`; ``layout`` (a :class:`StateLayout`) says where what is.
    h : float
        The internal step (s).
    packed : PackedBuffers
        The packed buffers, for compiled code evaluating at the state (the plant outputs).
    """

    #: integrators: name -> (compiled advance on packed buffers, derivative evaluations per step):
    #: ``"rk4"`` (4 per step), ``"euler"`` (1) and ``"implicit_euler"`` (1, and a solve in the
    #: generalized velocities; its scratch after the guard: ``kernels.make_implicit_sim_buffers``)
    #:
    #: :meta hide-value:
    INTEGRATORS = {"rk4": (kernels.rk4_advance_sim, 4), "euler": (kernels.euler_advance_sim, 1),
                   "implicit_euler": (kernels.implicit_euler_advance_sim, 1)}

    def __init__(self, model: Model, terrain: Terrain | None = None, h: float = 1e-3, y0=None,
                 integrator: str = DEFAULT_INTEGRATOR):
        if integrator not in self.INTEGRATORS:
            raise ValueError(f"integrator must be one of {sorted(self.INTEGRATORS)}, got {integrator!r}")
        self.integrator = integrator
        self._advance = self.INTEGRATORS[integrator][0]
        if not (np.isfinite(h) and h > 0):
            raise ValueError(f"internal step h must be a positive number of seconds, got {h!r}")
        limit, mode = step_limit(model, integrator)
        if h > limit:
            raise ValueError(f"internal step h = {h:g} s is too large for {integrator} on {mode}: "
                             f"use h <= {limit:.3g} s ({STABILITY_MARGIN:g} of its stability limit on that mode)")
        self.model = model
        self.h = float(h)
        self.terrain = Terrain.flat() if terrain is None else terrain
        self.layout = StateLayout(model)
        n, nj, nb, nc = self.layout.size, model.n_joints, model.n_bodies, model.n_contact_points
        tf, ti, _ = packed_tree(model)
        make = kernels.make_implicit_sim_buffers if integrator == "implicit_euler" else kernels.make_sim_buffers
        self._fb, self._ib = make(tf, ti, nb, nc, n, self.h)
        # plain numpy views of the buffers, for the Python side and the other kernels
        work, scratch, tau_in, tau, _ = kernels.sim_offsets(self._ib)
        self._tf, self._wf = self._fb[:len(tf)], self._fb[work:scratch]
        ints = kernels.SIM_HEADER + len(ti)
        self._ti, self._wi = self._ib[kernels.SIM_HEADER:ints], self._ib[ints:]
        self._tree = kernels.packed_tree_views(self._tf, self._ti)
        self._work = kernels.packed_work_views(self._wf, self._wi, nb, nc)
        self._tau_in, self._tau = self._fb[tau_in:tau_in + nj], self._fb[tau:tau + nj]
        self._pack_tau = struct.Struct(f"{nj}d").pack_into
        # implicit: the advance's own derivative row, where the outputs' evaluation leaves the
        # contact its next step starts from (kernels.implicit, "The contact at the step's start")
        self._ydot = self._fb[scratch:scratch + n] if integrator == "implicit_euler" else np.zeros(n)
        self.packed = PackedBuffers(self._tf, self._ti, self._wf, self._wi, self._tau, self._ydot, self._work)
        self._guard = self._fb[kernels.guard_offset(self._ib):]
        self.set_guard(guard.bounds(model))
        self.t = 0.0
        self.y = initial_state(model) if y0 is None else check_vector("y0", y0, n).copy()

    # -- state --------------------------------------------------------------------------
    def get_state(self):
        """A copy of everything needed to continue bit-identically.

        Returns
        -------
        t : float
            The time (s).
        y : ndarray, shape (n,)
            A copy of the full state.
        terrain : Terrain
            The ground (immutable, so not copied).
        """
        return self.t, self.y.copy(), self.terrain

    def set_state(self, state):
        """Continue from a state of :meth:`get_state`; the guard's energy and height references
        become this state's.

        Parameters
        ----------
        state : tuple
            ``(t, y, terrain)``: time (s), full state (n,) (copied; ValueError for another
            length), ground.
        """
        t, y, terrain = state
        self.t, self.y, self.terrain = float(t), check_vector("y", y, len(self.y)).copy(), terrain
        self._guard[kernels.guard.G_SET] = 0.0  # the guard's energy and height references: this state

    def set_guard(self, bounds: guard.Bounds) -> None:
        """Check every step against ``bounds``, from the next step's start state on.

        Parameters
        ----------
        bounds : guard.Bounds
            The bounds, from :func:`ssmm_core.engine.guard.bounds` (the default: the model's,
            without a speed bound; with the drive's top speed, also the speed bounds).
        """
        bounds.write(self._guard)

    def set_terrain(self, terrain: Terrain):
        """Continue on another ground, from the current state.

        Parameters
        ----------
        terrain : Terrain
            The new ground.
        """
        self.terrain = terrain

    def native_buffers(self):
        """The packed buffers the compiled integrators advance ``y`` on, for compiled callers
        (``ssmm_core.components.native_step``).

        Returns
        -------
        fb : ndarray of float
            The float buffer (tree, workspace, torques, guard) of
            :func:`ssmm_core.kernels.euler_advance_sim` and :func:`ssmm_core.kernels.rk4_advance_sim`.
        ib : ndarray of int64
            The integer buffer (header, tree indices, workspace).
        """
        return self._fb, self._ib

    # -- integration --------------------------------------------------------------------
    def advance(self, dt: float, tau) -> None:
        """Integrate ``dt`` seconds with the joint torques held constant; ``y`` is updated in
        place (copy it to keep a state), ``t`` advanced.

        Parameters
        ----------
        dt : float
            The time to advance (s), positive: ``ceil(dt / h)`` equal internal steps.
        tau : list or array_like, shape (nj,)
            One torque per joint, wheels then arm (N m, or N for a prismatic joint).

        Raises
        ------
        ValueError
            A bad step or torque (the state and the held torques unchanged).
        DivergenceError
            The state broke a bound of the guard or became non-finite (the state from before
            the call kept; a :class:`SimulationError`).

        Notes
        -----
        The fast path (a float ``dt``, a list or array ``tau`` of finite numbers) is one
        compiled call; the checks with messages run only when it refuses its inputs.
        """
        if type(dt) is not float or not 0.0 < dt < math.inf:
            dt = _step_size(dt)
        try:
            if type(tau) is list:
                self._pack_tau(self._tau_in, 0, *tau)  # the cheapest copy of a list of floats
            elif len(tau) == len(self._tau_in):
                self._tau_in[:] = tau
            else:
                raise ValueError
        except (struct.error, TypeError, ValueError, OverflowError):
            self._tau_in[:] = check_vector("tau", tau, self.model.n_joints)
        status = self._advance(self._fb, self._ib, self.terrain.kernel_terrain, self.y, dt)
        if status:
            self._refused(status, dt, tau)
        self.t += dt

    def _refused(self, status, dt, tau):
        """Raise the error for a status of the compiled entry point (kernels.SIM_*)."""
        if status == kernels.SIM_BAD_TORQUE:
            check_vector("tau", tau, self.model.n_joints)  # raises, naming the entry
            raise ValueError(f"tau must be finite, got {tau!r}")
        if status == kernels.SIM_DIVERGED:
            why = guard.reason(self._guard, self.model)
            t_failed = self.t + dt
        else:
            done, steps = self._fb[kernels.sim_offsets(self._ib)[4] + 1:][:2]
            t_failed = self.t + done * dt / steps
            why = f"state became non-finite (internal step {dt / steps:.3g} s: reduce the step or check the inputs)"
        summary = guard.state_summary(self.t, self.y)
        raise DivergenceError(guard.message(why, t_failed, summary), why, self.t, summary)

    def derivative(self, tau=None, y=None) -> np.ndarray:
        """The derivative of the full state; also refreshes :meth:`contacts`.

        Parameters
        ----------
        tau : array_like, shape (nj,), optional
            Joint torques (N m or N; default: those held by the last :meth:`advance`).
        y : array_like, shape (n,), optional
            The full state (default: the current one).

        Returns
        -------
        ydot : ndarray, shape (n,)
            A copy of dy/dt, in the layout of ``y`` (quaternion rate, velocities, accelerations,
            deformation rates).
        """
        tau = self._tau if tau is None else check_vector("tau", tau, self.model.n_joints)
        y = self.y if y is None else check_vector("y", y, len(self.y))
        kernels.derivative_packed(self._tf, self._ti, self.terrain.kernel_terrain, y, tau, self._wf, self._wi,
                                  self._ydot)
        if self.integrator == "implicit_euler":  # the work is no longer the outputs' (kernels.implicit)
            kernels.forget_contact(self._fb, self._ib)
        return self._ydot.copy()

    # -- outputs ------------------------------------------------------------------------
    def contacts(self, refresh: bool = True) -> ContactState:
        """Contact forces at the current state.

        Parameters
        ----------
        refresh : bool, optional
            Evaluate the derivative once at the current state (default); False: the forces of
            the last :meth:`derivative` or step.

        Returns
        -------
        ContactState
            Each contact point's position, force and flags (copies, F0).
        """
        if refresh:
            self.derivative()
        return contact_state_from_work(self.model, self._work)

    @property
    def x(self):
        """ndarray, shape (13,): the base state, a view of ``y`` (quaternion, F1 origin in F0 (m),
        angular velocity (rad/s) and velocity (m/s) in F1)."""
        return self.y[self.layout.base]

    @property
    def q(self):
        """ndarray, shape (nj,): the joint positions (rad or m), a view of ``y``."""
        return self.y[self.layout.q]

    @property
    def qd(self):
        """ndarray, shape (nj,): the joint velocities (rad/s or m/s), a view of ``y``."""
        return self.y[self.layout.qd]

    def base_pose(self):
        """The base's pose.

        Returns
        -------
        E : ndarray, shape (3, 3)
            The rotation from F0 (world) to F1 (base) coordinates.
        position : ndarray, shape (3,)
            The F1 origin in F0 (m), a copy.
        rpy : ndarray, shape (3,)
            Roll, pitch and yaw (rad).
        """
        E = rq(self.y[self.layout.quaternion])
        return E, self.y[self.layout.position].copy(), rpy_from_E(E)


def run(model: Model, t_end: float, torques, dt_out: float = 0.01, h: float = 1e-3,
        terrain: Terrain | None = None, y0=None, integrator: str = DEFAULT_INTEGRATOR):
    """Simulate ``t_end`` seconds; ``torques(t, sim)`` gives the joint torques held over each
    output interval ``dt_out``. Returns ``(t, Y)``: output times and states (rows)."""
    sim = Simulator(model, terrain, h, y0, integrator)
    n_out = int(round(t_end / dt_out))
    ts, ys = [0.0], [sim.y.copy()]
    for k in range(n_out):
        sim.advance(dt_out, torques(sim.t, sim))
        ts.append(sim.t)
        ys.append(sim.y.copy())
    return np.array(ts), np.array(ys)


def convergence(model: Model, t_end: float, torques, h: float = 1e-3, dt_out: float = 0.01,
                terrain: Terrain | None = None, y0=None, integrator: str = DEFAULT_INTEGRATOR):
    """Step-size convergence check: run with ``h`` and ``h/2`` and return the largest absolute
    difference of base position (m) and of joint positions (rad) over the run."""
    _, ya = run(model, t_end, torques, dt_out, h, terrain, y0, integrator)
    _, yb = run(model, t_end, torques, dt_out, h / 2, terrain, y0, integrator)
    s = StateLayout(model)
    return {"position": float(np.abs(ya[:, s.position] - yb[:, s.position]).max()),
            "joints": float(np.abs(ya[:, s.q] - yb[:, s.q]).max())}
