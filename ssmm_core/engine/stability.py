"""Stability on slopes with the compliant tyres, at every heading (issue #40).

The static equilibrium of :mod:`ssmm_core.engine.equilibrium` is continued over the slope
angle theta: from level ground, theta grows in steps of :data:`STEP` (each solve starting from
the last equilibrium), and each limit is bisected to :data:`TOLERANCE`. Along the way:

* **first wheel off**: the slope at which the first wheel's load reaches zero (the machine then
  stands on the others; still an equilibrium);
* **tipping**: the slope beyond which no equilibrium on the wheels exists with sliding held off
  (the continuation on a model with the friction coefficient :data:`MU_HELD`): the centre of
  mass leaves the support of the loaded wheels as the compliant tyres let the machine lean;
* **friction**: the slope beyond which no equilibrium exists with the model's own mu, when that
  comes before tipping (the continuation with the model as it is). For a uniform mu it is
  atan(mu) to the bisection's tolerance, whatever the heading: the normal forces sum to
  W cos theta and the friction they allow to mu W cos theta.

A heading is where the slope rises as seen from the machine, counter-clockwise from its
forward x axis and measured in the slope's plane (deg): 0 facing uphill, 90 the slope rising
to its left, 180 facing downhill, 270 rising to its right (:func:`machine_yaw` gives the yaw
of the z-y-x angles that stands the machine there). The rigid-geometry limit at a heading (:func:`rigid_tip`) is the
cross-check: atan(a / h), a the distance from the centre of mass to the edge of the support
polygon down the slope, h its height; the compliant limits approach it as the tyres stiffen.

Beyond the limits a run starts from the nearest quasi-static state (:func:`quasi_static_start`):
the last equilibrium of the continuation towards the run's terrain, laid onto it with its tyre
deflections, at rest (no drop into undeflected tyres, so no energy injected); where the wheels
stand on different planes, the equilibrium of the normal forces alone (:func:`normal_start`).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import equilibrium
from .contact import Terrain
from .dynamics import Data
from .model import Model, _quat_from_rpy
from .spatial import rpy_from_E, rq

#: continuation step over the slope angle (rad)
STEP = math.radians(2.0)
#: a limit bisected to this (rad)
TOLERANCE = math.radians(0.02)
#: friction coefficient of the tipping continuation: sliding held off (a wall or a kerb would)
MU_HELD = 10.0
#: the friction limit is looked for this far below the tipping limit (rad): nearer, the
#: equilibrium is nearly singular and a failed solve says nothing of sliding
SLIDE_MARGIN = math.radians(0.1)
#: headings of the stability table (deg)
HEADINGS = tuple(range(0, 360, 15))
#: the continuation stops here if nothing has failed (rad)
MAX_SLOPE = math.radians(60.0)


@dataclasses.dataclass(frozen=True)
class HeadingLimits:
    """The limits at one heading (deg; see the module): ``wheel_off`` the slope at which the
    first wheel unloads (None: none does before tipping) and ``wheel`` which (1-based);
    ``tip`` the tipping limit; ``friction`` the sliding limit (None: the machine tips first,
    or within :data:`SLIDE_MARGIN` of it);
    ``rigid`` the rigid-geometry tipping limit."""

    heading: float
    wheel_off: float | None
    wheel: int | None
    tip: float
    friction: float | None
    rigid: float

    @property
    def holds_below(self) -> float:
        """The slope (deg) below which the machine holds on all its wheels."""
        return min(v for v in (self.wheel_off, self.tip, self.friction) if v is not None)


def uphill_terrain(heading, theta, point=(0.0, 0.0, 0.0)) -> Terrain:
    """A plane through ``point`` (m) at slope ``theta`` (rad) rising towards the world direction
    ``heading`` (rad, counter-clockwise from +x)."""
    n = np.array([-math.sin(theta) * math.cos(heading), -math.sin(theta) * math.sin(heading), math.cos(theta)])
    return Terrain.flat(n, float(n @ np.asarray(point, float)))


def held(model: Model) -> Model:
    """The model with sliding held off (mu = :data:`MU_HELD`)."""
    return model.replace(contact=dataclasses.replace(model.contact, mu=MU_HELD))


@dataclasses.dataclass
class _Path:
    """The continuation towards a slope: ``theta`` (rad) the last slope with an equilibrium,
    its ``balance`` and ``problem``; ``found`` whether it reached the target slope."""

    theta: float
    balance: object
    problem: object
    found: bool
    direction: float = 0.0
    point: np.ndarray = None

    def balance_on(self, problem):
        """The balance re-solved on ``problem`` (the same plane as the path's end)."""
        return equilibrium._balance(problem, self.balance.s)


def _attempt(model, q, xy, yaw, terrain, last):
    """``(problem, balance, ok, touch)``: the balance on ``terrain`` solved from the last
    equilibrium ``last = (theta, problem, balance, touch)`` (None: none), its offsets from its
    touchdown pose carried onto the new one (the predictor), else from the touchdown pose
    alone (the solve's own guess); ``ok`` whether it is an equilibrium."""
    problem = equilibrium._Problem(model, terrain, xy, yaw, q)
    touch = equilibrium._touchdown(problem)
    fresh = np.r_[touch[0] - 0.02, touch[1:], 0.0, 0.0, 0.0]
    for guess in (() if last is None else (np.r_[touch + last[2].s[:3] - last[3], last[2].s[3:]],)) + (fresh,):
        b = equilibrium._balance(problem, guess)
        if not b.why(problem):
            return problem, b, True, touch
    return problem, b, False, touch


def _march(model, q, xy, yaw, terrain_at, target, record=None):
    """Continue the equilibrium from theta = 0 towards ``target`` (rad); ``terrain_at(theta)``
    the terrain, ``yaw`` (rad) the machine's, or a function of theta giving it. Returns the
    :class:`_Path` (None if level ground has no equilibrium); ``record(theta, balance, last)``
    is called at every equilibrium found, ``last`` the predictor's tuple of :func:`_attempt`."""

    def attempt(theta, last):
        return _attempt(model, q, xy, yaw(theta) if callable(yaw) else yaw, terrain_at(theta), last)

    problem, b, ok, touch = attempt(0.0, None)
    if not ok:
        return None
    last = (0.0, problem, b, touch)
    if record:
        record(0.0, b, last)
    theta = 0.0
    while theta < target:
        nxt = min(theta + STEP, target)
        problem, b, ok, touch = attempt(nxt, last)
        if not ok:
            lo, hi = theta, nxt  # bisect the end of the branch
            while hi - lo > TOLERANCE:
                mid = 0.5 * (lo + hi)
                problem, b, ok, touch = attempt(mid, last)
                if ok:
                    lo, last = mid, (mid, problem, b, touch)
                    if record:
                        record(mid, b, last)
                else:
                    hi = mid
            return _Path(last[0], last[2], last[1], False)
        theta, last = nxt, (nxt, problem, b, touch)
        if record:
            record(nxt, b, last)
    return _Path(last[0], last[2], last[1], True)


def start(model: Model, terrain: Terrain | None = None, xy=(0.0, 0.0), yaw=0.0, arm_angles=None):
    """The start of a run (arguments as :func:`ssmm_core.engine.equilibrium.solve`): the
    equilibrium that solve finds from the touchdown pose; else the equilibrium continued from
    level ground to the terrain's plane (:func:`continue_to`) if it gets there; else the
    nearest quasi-static state (:func:`quasi_static_start`), its message with the compliant
    limits at the machine's heading. Where the wheels stand on different planes (no
    continuation), :func:`normal_start`."""
    terrain = Terrain.flat() if terrain is None else terrain
    eq = equilibrium.solve(model, terrain, xy, yaw, arm_angles)
    if eq.found:
        return eq
    q = equilibrium._rest_q(model, arm_angles)
    problem = equilibrium._Problem(model, terrain, xy, float(yaw), q)
    path = continue_to(model, terrain, xy, float(yaw), q)
    if path is None:  # wheels on different planes: the message as the solve gave it
        return normal_start(problem, eq.message.removesuffix(equilibrium.UNDEFLECTED))
    slope = equilibrium._slope_text(model, terrain, problem, q)[0]
    if path.found:
        return equilibrium._equilibrium(problem, path.balance_on(problem),
                                        f"static equilibrium on the terrain ({slope})")
    n = terrain.planes[equilibrium.terrain_plane(terrain, *problem.xy), :3]
    try:
        limits = limits_text(heading_limits(model, run_heading(yaw, n), q[[b - 1 for b in model.arm_bodies]]))
    except ValueError:  # no equilibrium held from sliding on level ground: the rigid limits
        limits = equilibrium._slope_text(model, terrain, problem, q)[1]
    touch = equilibrium._touchdown(problem)
    why = "; ".join(equilibrium._balance(problem, np.r_[touch[0] - 0.02, touch[1:], 0.0, 0.0, 0.0]).why(problem, touch))
    return quasi_static_start(problem, path, f"no static equilibrium on the wheels ({slope}; {limits}): {why}")


def continue_to(model: Model, terrain: Terrain, xy, yaw, q):
    """The continuation from level ground to the plane of ``terrain`` under the machine at
    ``xy``: planes through the point of the terrain under ``xy``, rising the same way, at
    growing slope. None when the wheels do not all stand on that one plane."""
    x = np.asarray(xy, float)
    j = equilibrium.terrain_plane(terrain, *x)
    c, s = math.cos(yaw), math.sin(yaw)
    feet = equilibrium._lowest_rim_points(model, np.r_[1.0, 0.0, 0.0, 0.0, np.zeros(9)], q)[:, :2]
    for f in feet:
        w = x + np.array([c * f[0] - s * f[1], s * f[0] + c * f[1]])
        k = equilibrium.terrain_plane(terrain, *w)
        if not np.array_equal(terrain.planes[k, :4], terrain.planes[j, :4]):
            return None
    n = terrain.planes[j, :3]
    theta = math.acos(min(1.0, abs(n[2])))
    direction = math.atan2(-n[1], -n[0]) if theta > 0.0 else 0.0
    point = np.r_[x, equilibrium._height(terrain, *x)]
    path = _march(model, q, x, yaw, lambda t: uphill_terrain(direction, t, point), theta)
    if path is not None:
        path.direction, path.point = direction, point
    return path


def quasi_static_start(problem, path: _Path, text: str) -> equilibrium.Equilibrium:
    """The start beyond the limits: the machine of the path's last equilibrium (slope
    ``path.theta``) turned with its plane onto the terrain's plane about the point under the
    machine, at the same x-y, its tyre deflections kept, then moved along the plane's normal
    until the normal forces carry the weight's normal component; at rest, with the joint
    torques that hold the wheels and the arm there."""
    model, terrain, q = problem.model, problem.terrain, problem.q
    nj = model.n_joints
    j = equilibrium.terrain_plane(terrain, *problem.xy)
    n = terrain.planes[j, :3]
    theta = math.acos(min(1.0, abs(n[2])))
    # the rotation by theta - path.theta about the plane's horizontal line across the slope
    axis = np.array([-math.sin(path.direction), math.cos(path.direction), 0.0])
    R = _rotation(axis, -(theta - path.theta))
    x_last = path.problem.base_state(path.balance.s)
    u_last = equilibrium.stationary_deformation(model, path.problem.terrain, path.balance.contacts)
    Rb = R @ rq(x_last[:4]).T
    p = path.point + R @ (x_last[4:7] - path.point)
    d = problem.xy - p[:2]
    p = p + np.array([d[0], d[1], -(n[0] * d[0] + n[1] * d[1]) / n[2]])
    rpy = rpy_from_E(Rb.T)
    u = (R @ u_last.T).T
    u -= np.outer(u @ n, n)
    how = (f"from the last equilibrium of the continuation over the slope angle ({math.degrees(path.theta):.1f} "
           "deg), laid onto the terrain with its tyre deflections")
    return _at_rest(problem, rpy, p, n, u, f"{text}. The run starts at rest {how} (nothing dropped): it slides or "
                    "tips from there as the physics says")


def normal_start(problem, text: str) -> equilibrium.Equilibrium:
    """The start without equilibrium where no continuation reaches the terrain (the wheels on
    different planes): the undeflected touchdown pose pressed into the ground along the normal
    of the plane under the machine until the normal forces carry the weight's component along
    it (the equilibrium of the normal forces alone), tangential deformations zero, at rest."""
    terrain, touch = problem.terrain, equilibrium._touchdown(problem)
    x = problem.base_state(np.r_[touch, 0.0, 0.0, 0.0])
    n = terrain.planes[equilibrium.terrain_plane(terrain, *problem.xy), :3]
    u = np.zeros((problem.model.n_contact_points, 3))
    return _at_rest(problem, rpy_from_E(rq(x[:4])), x[4:7], n, u,
                    f"{text}. The run starts at rest, its tyres pressed in until they carry the weight (the "
                    "equilibrium of the normal forces alone; nothing dropped): it slides or tips from there")


def _at_rest(problem, rpy, p, n, u, message) -> equilibrium.Equilibrium:
    """The machine at orientation ``rpy`` (rad) and base origin ``p`` (m) moved along the unit
    normal ``n`` until its normal forces sum to the weight's component along n (bisection over
    +-5 cm), tangential deformations ``u`` (NC, 3), at rest, with the joint torques that hold
    the wheels and the arm there."""
    model, terrain, q = problem.model, problem.terrain, problem.q
    nj = model.n_joints
    data, zero = Data(model), np.zeros(nj)
    weight_n = model.total_mass * float(np.linalg.norm(model.gravity)) * abs(n[2])

    def state(offset):
        return np.concatenate([_quat_from_rpy(rpy), p + offset * n, np.zeros(6)])

    def excess(offset):
        contacts, _, _ = equilibrium._contact_forces(model, data, state(offset), q, zero, u, terrain)
        return contacts.total_normal_force - weight_n

    lo, hi = -0.05, 0.05  # excess falls as the machine is lifted along n
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if excess(mid) > 0.0 else (lo, mid)
    x = state(0.5 * (lo + hi))
    contacts, fext, _ = equilibrium._contact_forces(model, data, x, q, zero, u, terrain)
    fext = fext.copy()
    f_base, tau = equilibrium._rnea(model, data, x, q, zero, np.zeros(6), zero, fext)
    y_u = equilibrium.stationary_deformation(model, terrain, contacts)
    nw = len(model.wheel_bodies)
    loads = np.array([contacts.set_normal_force(f"wheel[{k}]") for k in range(1, nw + 1)])
    y = np.concatenate([x, q, zero, y_u.reshape(-1)])
    return equilibrium.Equilibrium(
        y=y, found=False, message=message, wheel_torques=np.asarray(tau[:nw], float).copy(),
        arm_torques=np.asarray(tau[nw:], float).copy(), residual=float(np.abs(f_base).max()),
        normal_force=float(contacts.total_normal_force),
        pose={"z": float(x[6]), "roll": float(rpy[0]), "pitch": float(rpy[1]), "yaw": float(rpy[2])},
        wheel_loads=loads, wheels_off=tuple(int(k) + 1 for k in np.flatnonzero(loads <= 0.0)))


def _rotation(axis, angle) -> np.ndarray:
    """Rotation matrix (active, body to world) by ``angle`` (rad) about unit ``axis``."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K


def rigid_tip(model: Model, heading, q) -> float:
    """The rigid-geometry tipping limit (rad) at ``heading`` (rad, see the module): atan(a / h),
    a the distance from the centre of mass down the slope to the edge of the support polygon
    (the convex hull of the wheels' lowest rim points), h its height above them."""
    x = np.r_[1.0, 0.0, 0.0, 0.0, np.zeros(9)]
    com = equilibrium.centre_of_mass(model, x, q)
    feet = equilibrium._lowest_rim_points(model, x, q)
    h = com[2] - feet[:, 2].mean()
    hull = _hull(feet[:, :2])
    down = -np.array([math.cos(heading), math.sin(heading)])
    a = math.inf
    for p0, p1 in zip(hull, np.roll(hull, -1, axis=0)):
        # com + t down = p0 + s (p1 - p0), t > 0, 0 <= s <= 1
        A = np.column_stack([down, p0 - p1])
        if abs(np.linalg.det(A)) < 1e-12:
            continue
        t, s = np.linalg.solve(A, p0 - com[:2])
        if t >= 0.0 and -1e-9 <= s <= 1.0 + 1e-9:
            a = min(a, t)
    return math.atan2(a, h)


def _turn(a, b, c) -> float:
    """z of (b - a) x (c - a): positive for a counter-clockwise turn."""
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def _hull(points) -> np.ndarray:
    """Convex hull (counter-clockwise) of 2-D points (monotone chain)."""
    pts = sorted(map(tuple, np.asarray(points, float)))

    def half(seq):
        out = []
        for p in seq:
            while len(out) >= 2 and _turn(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(reversed(pts))
    return np.array(lower[:-1] + upper[:-1])


def heading_limits(model: Model, heading_deg: float, arm_angles=None) -> HeadingLimits:
    """The limits of ``model`` (its load built in) at one heading (deg), the arm at
    ``arm_angles`` (rad; default its initial angles): see the module."""
    q = equilibrium._rest_q(model, arm_angles)
    heading = math.radians(heading_deg)
    xy = (0.0, 0.0)
    off = []  # (theta, balance) along the held continuation

    def terrain_at(t):
        return uphill_terrain(0.0, t)

    def yaw(t):
        return machine_yaw(heading, t)

    def record(t, b, last):
        off.append((t, b, last))

    path = _march(held(model), q, xy, yaw, terrain_at, MAX_SLOPE, record)
    if path is None:
        raise ValueError(f"{model.name}: no static equilibrium on level ground")
    tip = path.theta
    wheel_off = wheel = None
    first = next((i for i, (_, b, _) in enumerate(off) if b.wheels_off), None)
    if first is not None and first > 0:
        lo, hi = off[first - 1][0], off[first][0]
        while hi - lo > TOLERANCE:
            mid = 0.5 * (lo + hi)
            _, b, ok, _ = _attempt(held(model), q, xy, yaw(mid), terrain_at(mid), off[first - 1][2])
            lo, hi = (lo, mid) if (b.wheels_off or not ok) else (mid, hi)
        wheel_off = hi
        wheel = off[first][1].wheels_off[0]
    # friction: the model's own mu, bisected below the tipping limit from the held branch
    friction = None
    states = [t for t, _, _ in off]

    def slides(t):
        """No equilibrium with the model's mu at t, and the held one there asks the ground for
        more tangential force than mu times its normal force (not a solve failing for another
        reason: the clipped cones make the balance stiff, above all with stiff tyres)."""
        last = off[max(i for i, s in enumerate(states) if s <= t)][2]
        if _attempt(model, q, xy, yaw(t), terrain_at(t), last)[2]:
            return False
        hp, hb, ok, _ = _attempt(held(model), q, xy, yaw(t), terrain_at(t), last)
        n = hp.terrain.planes[0, :3]
        f = hb.contacts.force.sum(axis=0)
        return ok and bool(np.linalg.norm(f - (f @ n) * n) > model.contact.mu * (f @ n))

    below = tip - SLIDE_MARGIN  # at the fold itself the solve is ill-conditioned
    if below > 0.0 and slides(below):
        lo, hi = 0.0, below
        while hi - lo > TOLERANCE:
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if slides(mid) else (mid, hi)
        friction = lo
    deg = math.degrees
    return HeadingLimits(float(heading_deg), None if wheel_off is None else deg(wheel_off), wheel, deg(tip),
                         None if friction is None else deg(friction), deg(rigid_tip(model, heading, q)))


def stability_table(model: Model, headings=HEADINGS, arm_angles=None) -> list:
    """:func:`heading_limits` at every heading (deg)."""
    return [heading_limits(model, h, arm_angles) for h in headings]


def machine_yaw(heading, theta) -> float:
    """The yaw (rad, z-y-x angles: the heading of the forward axis's horizontal projection,
    from the uphill direction) of a machine standing at ``heading`` (rad, measured in the plane:
    see the module) on a slope ``theta`` (rad). An in-plane angle b between the forward axis and
    the fall line projects to atan2(sin b, cos b cos theta)."""
    return math.atan2(-math.sin(heading), math.cos(heading) * math.cos(theta))


def run_heading(yaw, normal) -> float:
    """The heading (deg, measured in the plane, see the module) of a machine at ``yaw`` (rad)
    on a plane of unit ``normal``: where the plane rises, seen from the machine (0 on level
    ground); the inverse of :func:`machine_yaw`."""
    n = np.asarray(normal, float)
    if math.hypot(n[0], n[1]) < 1e-12:
        return 0.0
    alpha = yaw - math.atan2(-n[1], -n[0])  # forward's horizontal angle from uphill
    return math.degrees(-math.atan2(math.sin(alpha), math.cos(alpha) / abs(n[2]))) % 360.0


def limits_text(limits: HeadingLimits) -> str:
    """One line of the limits at a heading, for messages."""
    off = "none before tipping" if limits.wheel_off is None else f"{limits.wheel_off:.1f} deg (wheel {limits.wheel})"
    fric = "beyond tipping" if limits.friction is None else f"{limits.friction:.1f} deg"
    return (f"compliant limits at heading {limits.heading:.0f} deg: first wheel off {off}, tipping "
            f"{limits.tip:.1f} deg, sliding {fric} (rigid geometry: tipping {limits.rigid:.1f} deg)")
