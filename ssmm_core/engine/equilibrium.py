"""Static equilibrium of a machine on its terrain, and its static limits (issue #24).

:func:`solve` finds the state at rest of a machine standing on its wheels at a given x-y
position and heading on a terrain (piecewise planar, or a heightfield: the plane under a
point is then the bilinear patch's tangent plane there): the base height, roll and pitch, the
tyre deflections (normal penetration of every rim point and the tangential deformation ``u`` of
the contact law), with the joints at their given angles, and returns it with the joint torques
that hold it (the drive's holding torque at each wheel, the arm's holding torque). Every run
starts from it unless the start is "given" (the thesis's drop from 0.95 m, the thesis-script
configuration).

The unknowns are the base height z, roll and pitch and a rigid tangential displacement of the
tyres from where they touched down, ``u_j = d + psi z x (P_j - c)`` (d in the x-y plane, psi a
twist about the vertical), projected by the contact law onto the tangent plane at each point:
six unknowns for the six equations of the base's force and moment balance (RNEA at zero
velocity and acceleration with the contact forces as external forces), solved by
Levenberg-Marquardt least squares (:func:`_least_squares`). The joint torques are then what
the same RNEA gives for the wheel and arm joints. A point past the friction cone carries the
cone's force (the contact law's clipping) and its deformation is stored on the cone, so the
state is stationary: ``u_dot = 0`` everywhere.

Why not ``scipy.optimize.least_squares``: the plant FMU solves its start at initialisation.
Importing ``scipy.optimize`` inside the FMU makes a C++ host, the ecos CLI of tests/test_ssp.py,
crash with a segmentation fault when it exits after a complete run. The FMUs of a "given"
start plus a bare ``import scipy.optimize`` crashed in 3 runs of 3, and with
``import scipy.linalg`` instead none of 3 crashed. The same solve with
``scipy.optimize.least_squares`` gave the same states to 2e-16 on flat ground, 10 deg, the
rear step and a 20 deg side slope. This LM on numpy keeps the FMU's imports as before.

An equilibrium in which some wheels carry no load is one (a stance on three or two wheels,
the centre of mass over the support of the loaded ones): the balance decides, and
``wheels_off`` names them. No equilibrium on the wheels exists beyond the friction limit
(tan theta = mu) or the tipping limits (the rigid ones: :func:`static_limits`; with the
compliant tyres, at every heading: :mod:`ssmm_core.engine.stability`); :func:`solve` then
reports why and holds the machine placed on the terrain with its tyres undeflected, at zero
velocity. A run's start is :func:`ssmm_core.engine.stability.start`: there, beyond the limits,
the nearest quasi-static state instead (nothing dropped).
"""
from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np

from .. import kernels
from . import contact_laws
from .contact import Terrain, contact_state_from_work
from .dynamics import Data
from .model import Model, _quat_from_rpy

#: accepted force/moment imbalance of the equilibrium, as a fraction of the weight (and of the
#: weight times 1 m): 1e-7 W is 3.5 mN on the Cat 262C, far below anything a step resolves
RESIDUAL_TOLERANCE = 1e-7
#: how the message of :func:`solve` without equilibrium ends
UNDEFLECTED = ". The run starts with the machine placed on the terrain, tyres undeflected, at rest"
#: the kernel calls of a process that run interpreted (``kernels.INTERPRETED``: the same
#: operations, bit-identical results, ~2 ms a contact evaluation of the Cat 262C); the later
#: ones run compiled. A run's start solve makes ~170 (~0.3 s), numba's compile of the same
#: kernels costs ~10-15 CPU s (and loading it from the cache ~0.4 s), so a run's start compiles
#: nothing; a study of many solves (:mod:`ssmm_core.engine.stability`) compiles once these are spent
INTERPRETED_CALLS = 600
_calls = 0


def _entries():
    """The kernels' entries for the next call: interpreted for the first
    :data:`INTERPRETED_CALLS` of the process, compiled after."""
    global _calls
    _calls += 1
    return kernels.INTERPRETED if _calls <= INTERPRETED_CALLS else kernels


def _contact_forces(model: Model, data: Data, x, q, qd, u, terrain: Terrain):
    """:func:`ssmm_core.engine.contact.contact_forces` through :func:`_entries` (arguments
    of the right sizes)."""
    x, q, qd, u = (np.ascontiguousarray(np.reshape(a, -1), dtype=float) for a in (x, q, qd, u))
    if not _entries().contact_data(data.fb, data.ib, terrain.kernel_terrain, x, q, qd, u, data.u_dot):
        raise ValueError("x[0:4] (base quaternion) is zero")
    return contact_state_from_work(model, data.work), data.work.fext, data.u_dot


def _rnea(model: Model, data: Data, x, q, qd, a_base, qdd, f_ext):
    """:func:`ssmm_core.engine.dynamics.rnea` through :func:`_entries`: (f_base, tau), views."""
    x, q, qd, a_base, qdd = (np.ascontiguousarray(a, dtype=float) for a in (x, q, qd, a_base, qdd))
    if not _entries().rnea_data(data.fb, data.ib, x, q, qd, a_base, qdd, f_ext, data.id_out):
        raise ValueError("x[0:4] (base quaternion) is zero")
    return data.f_base, data.tau


def _plane_at(terrain: Terrain, x, y):
    """:meth:`Terrain.plane_at` through :func:`_entries`: (n (3,), rho)."""
    n0, n1, n2, rho = _entries().surface_plane(terrain.kernel_terrain, float(x), float(y))
    return np.array([n0, n1, n2]), float(rho)


def _height(terrain: Terrain, x, y) -> float:
    """:meth:`Terrain.height` through :func:`_entries` (m)."""
    (nx, ny, nz), rho = _plane_at(terrain, x, y)
    return (rho - nx * x - ny * y) / nz


@dataclasses.dataclass(frozen=True)
class Equilibrium:
    """The start of a run. ``y``: full state (docs/conventions.md "State layout"); ``found``:
    whether it is a static equilibrium on the wheels; ``message``: what it is (for the run's
    log and run.json); ``wheel_torques`` (N m, one per wheel) and ``arm_torques`` (N m, one per
    arm joint): the joint torques that hold it; ``residual``: the largest base force (N) or
    moment (N m) imbalance left; ``normal_force``: total contact normal force (N);
    ``wheel_loads``: each wheel's normal force (N; zeros for the undeflected touchdown without
    equilibrium); ``pose``:
    {"z" (m), "roll", "pitch", "yaw" (rad)}; ``wheels_off``: the wheels (1-based) that carry no
    load."""

    y: np.ndarray
    found: bool
    message: str
    wheel_torques: np.ndarray
    arm_torques: np.ndarray
    residual: float
    normal_force: float
    pose: dict
    wheel_loads: np.ndarray = None
    wheels_off: tuple = ()

    def summary(self) -> dict:
        """JSON-ready description (run.json's ``initial_state``)."""
        return {"equilibrium": self.found, "message": self.message,
                "base_z": self.pose["z"], "roll_deg": math.degrees(self.pose["roll"]),
                "pitch_deg": math.degrees(self.pose["pitch"]), "yaw_deg": math.degrees(self.pose["yaw"]),
                "total_normal_force": self.normal_force, "residual": self.residual,
                "wheel_holding_torques": self.wheel_torques.tolist(),
                "wheel_loads": [] if self.wheel_loads is None else self.wheel_loads.tolist(),
                "wheels_off": list(self.wheels_off),
                "arm_holding_torques": self.arm_torques.tolist()}


@dataclasses.dataclass(frozen=True)
class StaticLimits:
    """Static limits of a machine at rest on a uniform slope (rad): ``friction`` = atan(mu)
    (sliding); tipping over the rear axle facing uphill (``tip_backward``), over the front axle
    facing downhill (``tip_forward``) and over the downhill wheels standing across the slope
    (``tip_sideways``, the weaker side); ``com`` (3,) the centre of mass in the base frame and
    ``com_height`` its height above the ground under undeflected tyres (m)."""

    friction: float
    tip_backward: float
    tip_forward: float
    tip_sideways: float
    com: np.ndarray
    com_height: float

    def degrees(self) -> dict:
        return {k: math.degrees(getattr(self, k)) for k in ("friction", "tip_backward", "tip_forward", "tip_sideways")}


def _rest_q(model: Model, arm_angles):
    q = model.q0.copy()
    q[:len(model.wheel_bodies)] = 0.0
    if arm_angles is not None:
        arm = [b - 1 for b in model.arm_bodies]
        if len(arm_angles) != len(arm):
            raise ValueError(f"arm_angles needs {len(arm)} entries, got {len(arm_angles)}")
        q[arm] = arm_angles
    return q


def centre_of_mass(model: Model, x, q) -> np.ndarray:
    """The machine's centre of mass in F0 (m) at base state ``x`` and joint angles ``q``."""
    data, x, q = Data(model), np.ascontiguousarray(x, float), np.ascontiguousarray(q, float)
    if not _entries().kinematics_data(data.fb, data.ib, x, q, np.zeros(model.n_joints)):
        raise ValueError("x[0:4] (base quaternion) is zero")
    E0, p0 = data.work.E0, data.work.p0
    total, moment = 0.0, np.zeros(3)
    for i, I in enumerate(model.inertia):
        m = I[3, 3]
        # mcI: the upper-right block is m cx(c), c the body's centre of mass in its frame
        c = np.array([I[2, 4], I[0, 5], I[1, 3]]) / m
        moment += m * (p0[i] + E0[i].T @ c)
        total += m
    return moment / total


def _lowest_rim_points(model: Model, x, q) -> np.ndarray:
    """(n_wheels, 3): each wheel's lowest contact point in F0 at the state."""
    contacts, _, _ = _contact_forces(model, Data(model), x, q, np.zeros(model.n_joints),
                                     np.zeros(3 * model.n_contact_points), Terrain.flat(offset=-1e3))
    out = []
    for k in range(1, len(model.wheel_bodies) + 1):
        pts = contacts.position[model.contact_sets[f"wheel[{k}]"]]
        out.append(pts[np.argmin(pts[:, 2])])
    return np.array(out)


def static_limits(model: Model, arm_angles=None) -> StaticLimits:
    """The friction limit atan(mu) and the static tipping angles of ``model`` (the arm at
    ``arm_angles``, default its initial angles), from its mass properties: the tipping angle
    over an edge of the support polygon (the lines through the wheels' lowest rim points) is
    atan(a / h), a the horizontal distance of the centre of mass from the edge and h its height
    above the ground, the tyres undeflected (their static sinkage, a few cm, raises the angles
    by well under a degree)."""
    q = _rest_q(model, arm_angles)
    x = np.r_[1.0, 0.0, 0.0, 0.0, np.zeros(9)]
    com = centre_of_mass(model, x, q)
    feet = _lowest_rim_points(model, x, q)
    h = com[2] - feet[:, 2].mean()
    xs, ys = feet[:, 0], feet[:, 1]
    return StaticLimits(
        friction=math.atan(model.contact.mu),
        tip_backward=math.atan2(com[0] - xs.min(), h), tip_forward=math.atan2(xs.max() - com[0], h),
        tip_sideways=math.atan2(min(ys.max() - com[1], com[1] - ys.min()), h), com=com, com_height=float(h))


def _least_squares(fun, x0, scale, max_iter=100):
    """Levenberg-Marquardt on ``fun`` (a residual vector of the unknowns) from ``x0``, the
    unknowns measured in units of ``scale``; forward-difference Jacobian. Returns the unknowns
    with the smallest sum of squares found (converged when a step no longer lowers it)."""
    x = np.asarray(x0, float).copy()
    scale = np.asarray(scale, float)
    r = fun(x)
    cost, lam = r @ r, 1e-3
    for _ in range(max_iter):
        J = np.empty((len(r), len(x)))
        for k in range(len(x)):
            xp = x.copy()
            xp[k] += 1e-6 * scale[k]
            J[:, k] = (fun(xp) - r) / 1e-6  # per unit of scale
        A, g = J.T @ J, J.T @ r
        improved = False
        while lam < 1e12:
            step = -np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-30), g)
            xn = x + step * scale
            rn = fun(xn)
            if rn @ rn < cost:
                x, r, cost, lam, improved = xn, rn, rn @ rn, max(lam / 4.0, 1e-12), True
                break
            lam *= 4.0
        if not improved or np.abs(step).max() < 1e-12:
            break
    return x, r


class _Problem:
    """The residual of the base's balance for the unknowns s = [z, roll, pitch, dx, dy, psi]."""

    def __init__(self, model: Model, terrain: Terrain, xy, yaw, q):
        self.model, self.terrain, self.xy, self.yaw, self.q = model, terrain, np.asarray(xy, float), yaw, q
        self.data = Data(model)
        self.qd = np.zeros(model.n_joints)
        self.zero6, self.zero_nj = np.zeros(6), np.zeros(model.n_joints)
        self.u = np.zeros(3 * model.n_contact_points)
        weight = model.total_mass * float(np.linalg.norm(model.gravity))
        self.weight = weight
        self.scale = np.full(6, weight)  # moments over W x 1 m, forces over W

    def base_state(self, s):
        z, roll, pitch = s[:3]
        return np.concatenate([_quat_from_rpy([roll, pitch, self.yaw]), [*self.xy, z], np.zeros(6)])

    def deformation(self, s, x):
        """u of every point for the rigid tangential displacement (d, psi) at pose x."""
        contacts, _, _ = _contact_forces(self.model, self.data, x, self.q, self.qd, self.zero_u(), self.terrain)
        r = contacts.position - x[4:7]
        d = np.array([s[3], s[4], 0.0])
        u = d + s[5] * np.column_stack([-r[:, 1], r[:, 0], np.zeros(len(r))])
        return u.reshape(-1)

    def zero_u(self):
        self.u[:] = 0.0
        return self.u

    def evaluate(self, s):
        """(residual / scale, contacts, f_ext, u) at the unknowns."""
        x = self.base_state(s)
        u = self.deformation(s, x)
        contacts, fext, _ = _contact_forces(self.model, self.data, x, self.q, self.qd, u, self.terrain)
        fext = fext.copy()
        f_base, _ = _rnea(self.model, self.data, x, self.q, self.qd, self.zero6, self.zero_nj, fext)
        return f_base / self.scale, contacts, fext, u

    def residual(self, s):
        return self.evaluate(s)[0]

    def torques(self, s):
        _, _, fext, _ = self.evaluate(s)
        x = self.base_state(s)
        f_base, tau = _rnea(self.model, self.data, x, self.q, self.qd, self.zero6, self.zero_nj, fext)
        return f_base.copy(), tau.copy()


def _touchdown(problem: _Problem):
    """[z, roll, pitch] of the pose with every wheel centre one radius from the terrain plane
    under it (least squares over the wheels): the tyres just touch, undeflected."""
    model, terrain = problem.model, problem.terrain
    centres = [model.contact_sets[f"wheel[{k}]"][-1] for k in range(1, len(model.wheel_bodies) + 1)]
    lowest = [model.contact_sets[f"wheel[{k}]"] for k in range(1, len(model.wheel_bodies) + 1)]
    far = Terrain.flat(offset=-1e3)

    def gap(p):
        x = problem.base_state(np.r_[p, 0.0, 0.0, 0.0])
        contacts, _, _ = _contact_forces(model, problem.data, x, problem.q, problem.qd, problem.zero_u(), far)
        out = []
        for c, rim in zip(centres, lowest):
            hub = contacts.position[c]
            n, rho = _plane_at(terrain, hub[0], hub[1])  # a heightfield's tangent plane there
            # the rim point deepest along n, from the wheel's own points
            out.append(np.min(contacts.position[rim] @ n) - rho)
        return np.array(out)

    h0 = _height(terrain, *problem.xy)
    guess = np.array([h0 + model.wheel_radius + 0.5, 0.0, 0.0])
    return _least_squares(gap, guess, [0.1, 0.05, 0.05])[0]


def terrain_plane(terrain: Terrain, x, y) -> int:
    """The row of the plane under (x, y) among the terrain's planes (a heightfield's grid
    aside: :meth:`Terrain.plane_at` gives the ground there)."""
    return int(_entries().select_plane(terrain.planes, float(x), float(y)))


def _balance(problem: _Problem, guess) -> "_Balance":
    """The base's balance solved from ``guess`` (s = [z, roll, pitch, dx, dy, psi]), with what
    it leaves: the residual (N, N m), each wheel's load (N), the load on the body and the arm."""
    model = problem.model
    solution, _ = _least_squares(problem.residual, guess, [0.01, 0.01, 0.01, 1e-3, 1e-3, 1e-3])
    res, contacts, _, _ = problem.evaluate(solution)
    loads = np.array([contacts.set_normal_force(f"wheel[{k}]") for k in range(1, len(model.wheel_bodies) + 1)])
    others = sum(contacts.set_normal_force(n) for n in model.contact_sets if not n.startswith("wheel["))
    return _Balance(solution, float(np.abs(res).max() * problem.weight), loads, float(others), contacts)


@dataclasses.dataclass(frozen=True)
class _Balance:
    s: np.ndarray
    residual: float
    loads: np.ndarray
    others: float
    contacts: object

    def why(self, problem: _Problem, touch=None) -> list:
        """Why this is not a static equilibrium on the wheels (empty: it is one). A wheel that
        carries no load is no reason: the machine stands on the others while its centre of mass
        is over their support (the balance says so)."""
        out = []
        if self.residual > RESIDUAL_TOLERANCE * problem.weight:
            out.append(f"the base's balance leaves {self.residual:.3g} N (N m) unbalanced")
        if self.others > 0.0:
            out.append(f"the base or the arm touches the ground ({self.others:.0f} N)")
        if np.count_nonzero(self.loads > 0.0) < 2:
            out.append("fewer than two wheels carry load")
        if touch is not None and (abs(self.s[1] - touch[1]) > 0.1 or abs(self.s[2] - touch[2]) > 0.1):
            out.append("the base turns away from the terrain under its wheels")
        return out

    @property
    def wheels_off(self) -> tuple:
        """The wheels (1-based) that carry no load."""
        return tuple(int(k) + 1 for k in np.flatnonzero(self.loads <= 0.0))


def solve(model: Model, terrain: Terrain | None = None, xy=(0.0, 0.0), yaw=0.0, arm_angles=None) -> Equilibrium:
    """The machine at rest on ``terrain`` (default flat z = 0) with its base frame's x-y origin
    at ``xy`` (m), heading ``yaw`` (rad) and the arm at ``arm_angles`` (rad; default the model's
    q0), solved from the touchdown pose: see the module's description. An equilibrium in which
    some wheels carry no load (a stance on three or two wheels) is one; ``wheels_off`` names
    them. Never raises for a slope without equilibrium: the result says so (``found`` False)
    and holds the undeflected touchdown pose at rest. A run's start is
    :func:`ssmm_core.engine.stability.start`: this solve, else the continuation over the slope
    angle and, beyond the limits, the nearest quasi-static state."""
    sys.audit("ssmm.equilibrium.solve", __name__, model.name)  # counted by tests (sys.addaudithook)
    terrain = Terrain.flat() if terrain is None else terrain
    q = _rest_q(model, arm_angles)
    problem = _Problem(model, terrain, xy, float(yaw), q)
    touch = _touchdown(problem)
    balance = _balance(problem, np.r_[touch[0] - 0.02, touch[1:], 0.0, 0.0, 0.0])
    why = balance.why(problem, touch)
    slope, limits = _slope_text(model, terrain, problem, q)
    if not why:
        return _equilibrium(problem, balance, f"static equilibrium on the terrain ({slope})")
    s = np.r_[touch, 0.0, 0.0, 0.0]
    y = np.concatenate([problem.base_state(s), q, np.zeros(model.n_joints), np.zeros(3 * model.n_contact_points)])
    nw = len(model.wheel_bodies)
    return Equilibrium(y=y, found=False, message=f"no static equilibrium on the wheels ({slope}; {limits}): "
                       + "; ".join(why) + UNDEFLECTED, wheel_torques=np.zeros(nw), arm_torques=np.zeros(model.n_joints - nw),
                       residual=balance.residual, normal_force=0.0,
                       pose={"z": float(s[0]), "roll": float(s[1]), "pitch": float(s[2]), "yaw": float(yaw)},
                       wheel_loads=np.zeros(nw))


def _equilibrium(problem: _Problem, balance: _Balance, where: str, found=True, message=None) -> Equilibrium:
    """The Equilibrium of a solved balance: the state with every contact point's deformation
    the one that gives its force (stationary), the holding torques, the loads."""
    model, s, contacts = problem.model, balance.s, balance.contacts
    x = problem.base_state(s)
    y_u = stationary_deformation(model, problem.terrain, contacts)
    _, tau = problem.torques(s)
    off = balance.wheels_off
    stance = "" if not off else (f" on {len(balance.loads) - len(off)} wheels (wheel{'s' * (len(off) > 1)} "
                                 f"{', '.join(map(str, off))} off the ground)")
    text = message or (f"{where}{stance}: base z {s[0]:.4f} m, roll {math.degrees(s[1]):.3f} deg, pitch "
                       f"{math.degrees(s[2]):.3f} deg, normal force {contacts.total_normal_force:.0f} N")
    q = problem.q
    y = np.concatenate([x, q, np.zeros(model.n_joints), y_u.reshape(-1)])
    nw = len(model.wheel_bodies)
    rpy = _rpy_of(x)
    return Equilibrium(y=y, found=found, message=text, wheel_torques=np.asarray(tau[:nw], float),
                       arm_torques=np.asarray(tau[nw:], float), residual=balance.residual,
                       normal_force=float(contacts.total_normal_force),
                       pose={"z": float(x[6]), "roll": float(rpy[0]), "pitch": float(rpy[1]), "yaw": float(rpy[2])},
                       wheel_loads=np.asarray(balance.loads, float), wheels_off=off)


def _rpy_of(x) -> np.ndarray:
    from .spatial import rpy_from_E, rq

    return rpy_from_E(rq(x[:4]))


def stationary_deformation(model: Model, terrain: Terrain, contacts) -> np.ndarray:
    """(NC, 3): each point in contact, the tangential deformation that gives exactly its force
    (on the cone for a clipped point); the others undeformed (u_dot = 0 everywhere)."""
    y_u = np.zeros((model.n_contact_points, 3))
    for j in np.flatnonzero(contacts.in_contact):
        n, rho = _plane_at(terrain, *contacts.position[j, :2])
        depth = rho - n @ contacts.position[j]
        y_u[j] = -contacts.force[j] / (_depth_factor(model, depth) * model.contact.Kt)
        y_u[j] -= (y_u[j] @ n) * n
    return y_u


def _depth_factor(model: Model, depth: float) -> float:
    """The factor g of the tangential spring-damper -g (Kt u + Dt u') of the model's contact
    law at ``depth`` (m, positive; sqrt(depth) for the thesis law)."""
    c = model.contact
    return _LAW_KERNELS[contact_laws.law(c.law).name](-depth, 0.0, c.K, c.D)[1]


#: each contact law's kernel, interpreted (a few calls per solve)
_LAW_KERNELS = {name: kernels.interpreted(law.kernel) for name, law in contact_laws.LAWS.items()}


def _slope_text(model, terrain, problem, q):
    """A description of the ground under the machine and of its limits, for the messages."""
    n = _plane_at(terrain, *problem.xy)[0]
    theta = math.degrees(math.acos(min(1.0, abs(n[2]))))
    limits = static_limits(model, q[[b - 1 for b in model.arm_bodies]]).degrees()
    return (f"ground slope {theta:.1f} deg under the base",
            f"limits: friction {limits['friction']:.1f} deg, tipping backward {limits['tip_backward']:.1f}, "
            f"forward {limits['tip_forward']:.1f}, sideways {limits['tip_sideways']:.1f} deg")
