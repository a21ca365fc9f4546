"""``ssmm linearize``: the linear models of a scenario's machine at an operating point, and its
modes named (docs/linear-models.md, "Linearizing a run").

Two models, both about the operating point (deviation variables):

* the **plant**, continuous-time: ``dx/dt = A x + B u``, ``y = C x + D u``, with inputs the plant
  FMU's (wheel torques, arm torques, terrain) and outputs the plant FMU's outputs. Its states are
  the plant's state ``y`` (docs/conventions.md, "State layout") with the quaternion's 4 entries
  replaced by 3 rotation increments (below);
* the **closed loop** of the three-FMU system as the co-simulation runs it: one communication
  step ``dt`` of the plant (its A, B held over the step: zero-order hold, exact), the drivetrain
  and every arm PID (each controller sees the plant one step late, Jacobi, as
  :mod:`harness.cosim.core_run`), discrete-time: ``x[k+1] = A x[k] + B u[k]``, inputs the system
  inputs (joystick, arm references, terrain). Its eigenvalues z are reported as s = ln(z) / dt.

The quaternion's tangent space: the orientation is perturbed as ``p = p0 ⊗ (1, δθ/2)`` (δθ a
rotation increment in F1, rad, the frame of ω), so ``dp = ½ G(p0) δθ`` with ``G`` the map of the
quaternion rate ``dp/dt = ½ G(p) ω`` (``ssmm_core.kernels``' derivative). The full Jacobian A_y
(quaternion as 4 entries) is reduced to ``A = T A_y P`` with ``P = diag(½ G(p0), I)`` and ``T =
diag(2 G(p0)ᵀ, I)`` (``Gᵀ G = I``, ``Gᵀ p0 = 0`` for a unit p0): the norm direction, along which
the derivative's norm stabilisation would add a spurious mode, is dropped; to first order this
is the exponential map's chart (``ṗ`` along it gives ``δθ̇ = ω + ½ δθ × ω``).

The plant's Jacobians come from ``ssmm_core.derivative_jacobians`` (exact; another branch of
issue 35); until it is there, :func:`_jacobians_fd` (central differences of the compiled
derivative) stands in. The outputs' C and D, the terrain columns of B, and the drivetrain's and
the PIDs' steps are central differences of their compiled functions (small and smooth: a first
version). At a non-smooth point (a rate limiter at its target, a contact point at the surface)
the differences give one side's slope or the mean of both: the ramp of the hydrostatic drive at
its target follows small changes of the joystick at once.

Each mode is named by its dominant states, through the participation factors ``|l_k r_k|`` of
its left and right eigenvectors (independent of the states' units), summed per group of
:data:`GROUPS`.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

import ssmm_core
from ssmm_core.components import arm_pid, drivetrain
from ssmm_core.components import plant as plant_component
from ssmm_core.engine.contact import Terrain
from ssmm_core.engine.dynamics import Data
from ssmm_core.engine.simulator import DivergenceError, Simulator, StateLayout
from ssmm_core.parsers import machine as machines

#: central-difference step of a quantity x: ``FD_STEP * max(scale, abs(x))`` in its own unit (m, rad,
#: m/s, ...; scale 1, and TORQUE_SCALE for a torque); the contact law is smooth at this scale
#: away from the surface (docs/linear-models.md)
FD_STEP = 1e-6
#: the scale of a torque's difference step (N m): the derivative is affine in the torques, so a
#: larger step only lowers the round-off
TORQUE_SCALE = 1e3
#: an eigenvalue below this magnitude (1/s) is neutral (rolling, heading, a deformation's drift)
NEUTRAL = 1e-4
#: a discrete eigenvalue below this magnitude is an instant one (a pure delay of the co-simulation)
INSTANT = 1e-12
#: participation of the drive's states above which a fore-aft mode is named "on the drive"
ON_DRIVE = 0.1
#: the groups the modes are named after: name -> the state names' prefixes that belong to it
GROUPS = {
    "bounce": ("base.position.z", "base.velocity.z"),
    "pitch": ("base.rotation.y", "base.omega.y"),
    "roll": ("base.rotation.x", "base.omega.x"),
    "yaw": ("base.rotation.z", "base.omega.z"),
    "fore-aft": ("base.position.x", "base.velocity.x"),
    "lateral": ("base.position.y", "base.velocity.y"),
    "wheels": ("wheel[",),
    "arm": ("arm[",),
    "contact deformation": ("contact.",),
    "drive": ("drivetrain.",),
    "arm PID": ("pid",),
}
#: the groups that are motions of the machine (the others: its contact deformation, controllers)
MOTIONS = ("bounce", "pitch", "roll", "yaw", "fore-aft", "lateral", "wheels", "arm")
#: the share of the motions from which a mode is named after the largest of them (:func:`_name`)
MOTION_SHARE = 0.4
#: modes faster than this (1/s; 60 Hz, the top of the runs' spectra in the report) are listed
#: as one line per name: the drive's internal loop, the contact's relaxations
FAST = 2 * math.pi * 60.0
#: groups whose modes the eigen table lists as one line each (there are hundreds of them)
GROUPED = ("contact deformation", "neutral", "instant")
#: the terrain inputs of the plant FMU, in order (plant.TERRAIN_INPUTS)
TERRAIN = tuple(plant_component.TERRAIN_INPUTS)


def _jacobians_fd(model, data, y, tau, terrain):
    """Stand-in for ``ssmm_core.derivative_jacobians`` (the exact Jacobians of issue 35, item 1,
    written on another branch; at the merge ``getattr`` in :func:`derivative_jacobians` picks
    that one and this goes unused): ``(A, B)``, A = ∂ẏ/∂y (n, n; the quaternion as 4 entries),
    B = ∂ẏ/∂τ (n, n_joints), by central differences of the compiled derivative (:func:`_central`;
    a torque's step at the scale :data:`TORQUE_SCALE`). ``data`` is unused (the exact one works
    in it)."""
    sim = _simulator(model, terrain, y)
    return (_central(lambda v: sim.derivative(tau, v), y),
            _central(lambda v: sim.derivative(v, y), tau, scale=TORQUE_SCALE))


def derivative_jacobians(model, data, y, tau, terrain):
    """(A, B) of the compiled state derivative at (y, tau) on ``terrain``: the core's exact
    ``ssmm_core.derivative_jacobians`` where it exists, else :func:`_jacobians_fd`."""
    return getattr(ssmm_core, "derivative_jacobians", _jacobians_fd)(model, data, y, tau, terrain)


def _simulator(model, terrain, y):
    """A simulator of ``model`` at state ``y`` (its internal step unused: it only evaluates)."""
    return Simulator(model, terrain, h=1e-6, y0=y)


def _central(f, x0, directions=None, scale=1.0):
    """Jacobian of ``f`` (array -> array) at ``x0`` by central differences: along the unit
    vectors (None; step ``FD_STEP * max(scale, abs(x[i]))`` along unit vector i) or the columns of
    ``directions`` (step FD_STEP)."""
    x0 = np.asarray(x0, dtype=float)
    n = x0.size if directions is None else directions.shape[1]
    cols = []
    for i in range(n):
        if directions is None:
            h = FD_STEP * max(scale, abs(x0[i]))
            d = np.zeros_like(x0)
            d[i] = h
        else:
            h, d = FD_STEP, FD_STEP * directions[:, i]
        cols.append((np.array(f(x0 + d), dtype=float) - np.array(f(x0 - d), dtype=float)) / (2.0 * h))
    return np.column_stack(cols) if cols else np.zeros((np.size(f(x0)), 0))


def quaternion_rate_map(p) -> np.ndarray:
    """G(p) (4, 3): the quaternion rate is ½ G(p) ω, ω in F1 (the kernels' derivative)."""
    p0, p1, p2, p3 = p
    return np.array([[-p1, -p2, -p3], [p0, -p3, p2], [p3, p0, -p1], [-p2, p1, p0]])


def tangent_maps(y) -> tuple[np.ndarray, np.ndarray]:
    """(P, T): dy = P dξ and dξ = T dy between the state y and its minimal coordinates ξ (the
    quaternion's 4 entries replaced by the rotation increment δθ, rad, F1; module docstring)."""
    n = len(y)
    P, T = np.zeros((n, n - 1)), np.zeros((n - 1, n))
    G = quaternion_rate_map(np.asarray(y[:4]) / np.linalg.norm(y[:4]))
    P[:4, :3], T[:3, :4] = 0.5 * G, 2.0 * G.T
    P[4:, 3:], T[3:, 4:] = np.eye(n - 4), np.eye(n - 4)
    return P, T


# -- operating point ----------------------------------------------------------------------


@dataclasses.dataclass
class OperatingPoint:
    """The three-FMU system at time ``t`` (s) of a scenario: the core components ``parts``
    (:func:`harness.cosim.core_run.core_components`), the plant state ``y``, the joint torques
    ``tau`` (N m) the plant holds over the step from ``t``, the drivetrain's state, each arm
    PID's ``[integral, angle seen, rate seen]`` (the arm state it was last given: one step late)
    and the system inputs at ``t`` (name -> value: joystick, arm references, terrain)."""

    parts: object
    machine: object
    t: float
    y: np.ndarray
    tau: np.ndarray
    drive: np.ndarray
    pids: list
    inputs: dict

    @property
    def model(self):
        return self.parts.sim.model

    @property
    def step(self) -> float:
        return self.parts.system.step

    def acceleration(self) -> float:
        """The largest acceleration of the plant at the operating point (m/s², rad/s²: the base's
        spatial acceleration and the joints'); about 0 at an equilibrium."""
        ydot = _simulator(self.model, self.parts.sim.terrain, self.y).derivative(self.tau, self.y)
        nj = self.model.n_joints
        return float(np.abs(np.r_[ydot[7:13], ydot[13 + nj:13 + 2 * nj]]).max())


def operating_point(scenario, at=None, machine=None, contact_points=None) -> OperatingPoint:
    """The system at ``at`` seconds into ``scenario`` (None: at its start, the static equilibrium
    under the holding torques), reached with the core run's update order (Jacobi)."""
    from harness.cosim.core_run import core_components

    c = core_components(scenario, contact_points, None, machine)
    m = machines.load(machine)
    model = c.sim.model
    drive = np.array(c.drive_state, dtype=float)
    pids = []
    for j, (pid, state) in zip(m.arm_joints, c.pids):
        body = model.arm_bodies[j - 1]
        lay = c.sim.layout
        pids.append(np.array([float(state[0]), c.sim.y[lay.joint(body)], c.sim.y[lay.joint_rate(body)]]))
    op = OperatingPoint(c, m, 0.0, c.sim.y.copy(), np.zeros(model.n_joints), drive, pids, {})
    n_steps = 0 if at is None else int(round(float(at) / op.step))
    if at is not None and (not math.isfinite(float(at)) or at < 0 or n_steps * op.step > scenario.duration + 1e-9):
        raise ValueError(f"--at {at:g} s is outside the scenario's 0 .. {scenario.duration:g} s")
    table = scenario.inputs_on(np.arange(n_steps + 1) * op.step)
    for k in range(n_steps):
        _cosim_step(op, {name: float(v[k]) for name, v in table.items()})
    op.inputs = {name: float(v[n_steps]) for name, v in table.items()}
    op.tau = _torques(op, op.drive, op.pids, op.inputs)
    return op


def _references(op, inputs) -> list:
    """The reference angle (rad) of each arm PID: the system's arm reference for joint 1, the
    component's fixed parameter for the others (core_run)."""
    refs = []
    for j in op.machine.arm_joints:
        name = op.machine.pid_name(j)
        refs.append(inputs["arm.reference"] if j == 1 else
                    float(op.parts.system.component(name).parameters["reference"]))
    return refs


def _torques(op, drive, pids, inputs) -> np.ndarray:
    """The joint torques held over the step from a state of the controllers (N m)."""
    model = op.model
    tau = np.zeros(model.n_joints)
    tau[:len(model.wheel_bodies)] = op.parts.drive.torques(drive)
    for (pid, _), s, ref, body in zip(op.parts.pids, pids, _references(op, inputs), model.arm_bodies):
        tau[body - 1] = pid.output(np.array([s[0]]), np.array([ref, s[1], s[2]]))
    return tau


def _cosim_step(op, inputs):
    """One communication step of the system, in place (core_run's order: the torques of the
    controllers' states, then each controller advanced on the plant's state at t, then the plant)."""
    model, sim, step = op.model, op.parts.sim, op.step
    tau = _torques(op, op.drive, op.pids, inputs)
    y = op.y
    for (pid, _), s, ref, body in zip(op.parts.pids, op.pids, _references(op, inputs), model.arm_bodies):
        q, qd = y[sim.layout.joint(body)], y[sim.layout.joint_rate(body)]
        integral = np.array([s[0]])
        status = pid.advance(integral, np.array([ref, q, qd]), step)
        if status:
            raise ValueError(f"t = {op.t:.4f} s: the arm PID refused its step: {arm_pid.status_message(status)}")
        s[:] = integral[0], q, qd
    rates = y[[sim.layout.joint_rate(b) for b in model.wheel_bodies]]
    drive_in = np.array([inputs["joystick.accelerator"], inputs["joystick.linear"], inputs["joystick.turn"], *rates])
    torques = np.zeros(len(model.wheel_bodies))
    status = op.parts.drive.advance(op.drive, drive_in, step, torques)
    if status:
        raise ValueError(f"t = {op.t:.4f} s: the drivetrain refused its step: "
                         f"{drivetrain.status_message(status, len(torques))}")
    sim.set_state((op.t, y, sim.terrain))
    try:
        sim.advance(step, tau)
    except DivergenceError as exc:  # as the run would: Diverged, one line, exit 3
        from harness.cosim.master import diverged_or_failed
        raise diverged_or_failed("plant", str(exc), op.t, [str(exc)]) from None
    op.y, op.t = sim.y.copy(), op.t + step


# -- names --------------------------------------------------------------------------------


def plant_state_names(model) -> list[str]:
    """The plant's minimal coordinates ξ (module docstring), named after the state layout."""
    joints = [None] * model.n_joints
    for k, b in enumerate(model.wheel_bodies, 1):
        joints[b - 1] = f"wheel[{k}]"
    for j, b in enumerate(model.arm_bodies, 1):
        joints[b - 1] = f"arm[{j}]"
    joints = [name or f"joint[{i + 1}]" for i, name in enumerate(joints)]
    names = [f"base.{part}.{a}" for part in ("rotation", "position", "omega", "velocity") for a in "xyz"]
    names += [f"{j}.angle" for j in joints] + [f"{j}.rate" for j in joints]
    point = [None] * model.n_contact_points
    for set_name, idx in model.contact_sets.items():
        for i, c in enumerate(idx, 1):
            point[c] = f"{set_name}.point[{i}]"
    names += [f"contact.{point[c] or c}.u.{a}" for c in range(model.n_contact_points) for a in "xyz"]
    return names


def plant_input_names(model) -> list[str]:
    """The plant FMU's inputs: the joint torques (wheel[k].torque, arm[j].torque), then the terrain."""
    return [n.replace(".angle", ".torque") for n in plant_state_names(model)[12:12 + model.n_joints]] + list(TERRAIN)


def drive_state_names(drive) -> tuple[list[str], list[int]]:
    """(names, indices) of the drivetrain's states in the linear model: the hydrostatic drive's
    (hydrostatic.hd_state_layout) without its stopping flags and the step before (a mode and a
    constant, not states of the dynamics); another model's state entries by index."""
    lay = getattr(drive, "layout", None)
    n = getattr(drive, "n_wheels", 0)
    size = len(drive.initial_state())
    if not lay or "stopping" not in lay:
        return [f"drivetrain.state[{i}]" for i in range(size)], list(range(size))
    names = {0: "fraction.right", 1: "fraction.left", 2: "integral.right", 3: "integral.left"}
    for i in range(4, lay["torque"]):
        names[i] = f"chain_spring[{i - 3}]"
    for part in ("torque", "torque_prev", "rate_prev", "load"):
        for k in range(n):
            names[lay[part] + k] = f"wheel[{k + 1}].{part}"
    idx = sorted(names)
    return [f"drivetrain.{names[i]}" for i in idx], idx


# -- the linear models --------------------------------------------------------------------


@dataclasses.dataclass
class LinearModel:
    """``A, B, C, D`` with their rows' and columns' names (``states``, ``inputs``, ``outputs``);
    ``dt`` (s) the sampling step of a discrete-time model, None for a continuous one."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    states: list
    inputs: list
    outputs: list
    dt: float | None = None


def _terrain_of(values, planes) -> Terrain:
    """The terrain with its default plane (row 0) from the terrain inputs ``values`` (normal
    x, y, z, offset; normalised as the plant FMU does), its other planes kept."""
    base = plant_component.terrain_from_inputs(values[:3], values[3]).planes[0]
    rows = np.array(planes, dtype=float)
    rows[0, :4] = base[:4]
    return Terrain(rows)


def plant_model(op: OperatingPoint) -> LinearModel:
    """The plant's continuous-time linear model at the operating point (module docstring)."""
    model, y, tau = op.model, op.y, op.tau
    terrain = op.parts.sim.terrain
    A_y, B_y = derivative_jacobians(model, Data(model), y, tau, terrain)
    P, T = tangent_maps(y)
    sim = _simulator(model, terrain, y)
    outputs = op.machine.plant_outputs_of(sim)
    t0 = np.array([*terrain.planes[0, :3], terrain.planes[0, 3]])

    def out(yy=y, tt=tau, tv=t0):
        sim.y[:] = yy
        sim.packed.tau[:] = tt
        sim.set_terrain(_terrain_of(tv, terrain.planes))
        return outputs.values().copy()

    def ydot_terrain(tv):
        sim.set_terrain(_terrain_of(tv, terrain.planes))
        return sim.derivative(tau, y)

    B_terrain = _central(ydot_terrain, t0)
    C = _central(lambda v: out(yy=v), y, P)
    D = np.hstack([_central(lambda v: out(tt=v), tau, scale=TORQUE_SCALE), _central(lambda v: out(tv=v), t0)])
    return LinearModel(T @ A_y @ P, T @ np.hstack([B_y, B_terrain]), C, D, plant_state_names(model),
                       plant_input_names(model), list(outputs.names))


def _zoh(A, B, dt):
    """(Φ, Γ) of dx/dt = A x + B u with u held over ``dt``: exact (one matrix exponential)."""
    from scipy.linalg import expm

    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * dt, B * dt
    E = expm(M)
    return E[:n, :n], E[:n, n:]


def _running_drive(op) -> np.ndarray:
    """The drivetrain's state at the operating point, as after a step (the hydrostatic drive's
    "step before" set: at the start it has not stepped yet, and its first step differs)."""
    ctrl = op.drive.copy()
    at = getattr(op.parts.drive, "layout", {}).get("step_prev")
    if at is not None and ctrl[at] == 0.0:
        ctrl[at] = op.step
    return ctrl


def _torque_jacobians(op, ctrl, d_idx, n_p, n, n_u):
    """(∂τ/∂z, ∂τ/∂u): the joint torques held over a step as the controllers' states z (the
    drive's entries ``d_idx`` at ``n_p``, each PID's three after them) and the references give them."""
    model, drive = op.model, op.parts.drive
    n_j, n_w, n_d = model.n_joints, len(model.wheel_bodies), len(d_idx)
    tau_z, tau_u = np.zeros((n_j, n)), np.zeros((n_j, n_u))
    sel = np.zeros((len(ctrl), n_d))
    sel[d_idx, np.arange(n_d)] = 1.0
    tau_z[:n_w, n_p:n_p + n_d] = _central(lambda v: drive.torques(ctrl + sel @ (v - ctrl[d_idx])).copy(),
                                          ctrl[d_idx])
    for j, ((pid, _), s, ref, body) in enumerate(zip(op.parts.pids, op.pids, _references(op, op.inputs),
                                                     model.arm_bodies)):
        def torque(v, pid=pid):
            return [pid.output(np.array([v[0]]), np.array([v[3], v[1], v[2]]))]

        J = _central(torque, np.array([s[0], s[1], s[2], ref]))
        col = n_p + n_d + 3 * j
        tau_z[body - 1, col:col + 3], tau_u[body - 1, 3 + j] = J[0, :3], J[0, 3]
    return tau_z, tau_u


def _drive_step_jacobian(op, ctrl, d_idx) -> np.ndarray:
    """∂x_d[k+1]/∂(x_d, joystick accelerator, linear, turn, wheel rates at t) of the drivetrain's
    step, over its states ``d_idx``."""
    drive, n_d, n_w = op.parts.drive, len(d_idx), len(op.model.wheel_bodies)

    def step(v):
        x = ctrl.copy()
        x[d_idx] = v[:n_d]
        status = drive.advance(x, np.array(v[n_d:]), op.step, np.zeros(n_w))
        if status:
            raise ValueError(f"the drivetrain refused a step of its linearization: "
                             f"{drivetrain.status_message(status, n_w)}")
        return x[d_idx]

    lay = op.parts.sim.layout
    rates = op.y[[lay.joint_rate(b) for b in op.model.wheel_bodies]]
    joy = [op.inputs[f"joystick.{ch}"] for ch in ("accelerator", "linear", "turn")]
    return _central(step, np.concatenate([ctrl[d_idx], joy, rates]))


def _pid_step_jacobian(op, j) -> np.ndarray:
    """∂integral[k+1]/∂(integral, arm angle, arm rate at t, reference) of arm PID ``j`` (0-based)."""
    (pid, _), s = op.parts.pids[j], op.pids[j]
    lay, body = op.parts.sim.layout, op.model.arm_bodies[j]

    def step(v):
        integral = np.array([v[0]])
        pid.advance(integral, np.array([v[3], v[1], v[2]]), op.step)
        return integral

    ref = _references(op, op.inputs)[j]
    return _central(step, np.array([s[0], op.y[lay.joint(body)], op.y[lay.joint_rate(body)], ref]))[0]


def closed_loop_model(op: OperatingPoint, plant: LinearModel) -> LinearModel:
    """The discrete-time closed loop of one communication step (module docstring): states the
    plant's, the drivetrain's (:func:`drive_state_names`) and each arm PID's integral and the
    arm angle and rate it last saw; inputs the system inputs; outputs the plant's and the torques."""
    model, lay = op.model, StateLayout(op.model)
    n_p, n_j, n_t = len(plant.states), model.n_joints, len(TERRAIN)
    ctrl = _running_drive(op)
    d_names, d_idx = drive_state_names(op.parts.drive)
    n_d = len(d_idx)
    n = n_p + n_d + 3 * len(op.pids)
    inputs = ["joystick.accelerator", "joystick.linear", "joystick.turn"]
    inputs += [f"{op.machine.pid_name(j)}.reference" for j in op.machine.arm_joints] + list(TERRAIN)
    n_u = len(inputs)
    A, B = np.zeros((n, n)), np.zeros((n, n_u))
    tau_z, tau_u = _torque_jacobians(op, ctrl, d_idx, n_p, n, n_u)
    # the plant over the step, the torques held: Φ, Γ (torques, terrain)
    Phi, Gamma = _zoh(plant.A, plant.B, op.step)
    A[:n_p, :n_p] = Phi
    A[:n_p] += Gamma[:, :n_j] @ tau_z
    B[:n_p] += Gamma[:, :n_j] @ tau_u
    B[:n_p, n_u - n_t:] += Gamma[:, n_j:]
    # the drivetrain's step on the wheel rates at t (their indices in ξ: one fewer than in y)
    J = _drive_step_jacobian(op, ctrl, d_idx)
    rows = slice(n_p, n_p + n_d)
    A[rows, n_p:n_p + n_d], B[rows, :3] = J[:, :n_d], J[:, n_d:n_d + 3]
    A[rows, [lay.joint_rate(b) - 1 for b in model.wheel_bodies]] = J[:, n_d + 3:]
    # each PID's step: its integral on the arm state at t; the arm state it sees next step
    for j, body in enumerate(model.arm_bodies[:len(op.pids)]):
        r, q, qd = n_p + n_d + 3 * j, lay.joint(body) - 1, lay.joint_rate(body) - 1
        A[r, r], A[r, q], A[r, qd], B[r, 3 + j] = _pid_step_jacobian(op, j)
        A[r + 1, q], A[r + 2, qd] = 1.0, 1.0
    pid_names = [f"{op.machine.pid_name(j)}.{part}" for j in op.machine.arm_joints
                 for part in ("integral", "angle_seen", "rate_seen")]
    # outputs: the plant's (its torque feedthrough through the controllers), then the torques
    C = np.vstack([np.hstack([plant.C, np.zeros((len(plant.outputs), n - n_p))]) + plant.D[:, :n_j] @ tau_z,
                   tau_z])
    D = np.vstack([plant.D[:, :n_j] @ tau_u, tau_u])
    D[:len(plant.outputs), n_u - n_t:] += plant.D[:, n_j:]
    return LinearModel(A, B, C, D, plant.states + d_names + pid_names, inputs,
                       plant.outputs + plant.inputs[:n_j], op.step)


# -- modes --------------------------------------------------------------------------------


@dataclasses.dataclass
class Mode:
    """A mode: eigenvalue ``s`` (1/s; for a discrete model ln(z)/dt), damped frequency
    ``frequency`` (Hz, ``abs(s.imag) / 2π``), ``damping`` ratio (``-s.real / abs(s)``), ``name`` (the dominant
    group, :data:`GROUPS`), ``shares`` (group -> participation, summing to 1), ``count`` (the
    modes a grouped line stands for) and ``fastest`` (1/s: the largest ``abs(s)`` among them)."""

    s: complex
    frequency: float
    damping: float
    name: str
    shares: dict
    count: int = 1
    fastest: float = 0.0


def _group_of(state) -> str:
    for group, prefixes in GROUPS.items():
        if state.startswith(prefixes):
            return group
    return "other"


def _name(shares) -> str:
    """A mode's name from its groups' participations: the dominant motion of the machine
    (:data:`MOTIONS`) where those carry at least :data:`MOTION_SHARE` (a body mode, even when
    the contact deformation or a controller's states that move with it are the larger group),
    else the dominant group; a fore-aft or wheel mode in which the drive's states carry more than
    :data:`ON_DRIVE` is "fore-aft on the drive"."""
    if not shares:
        return "other"
    motion = {g: shares.get(g, 0.0) for g in MOTIONS}
    if sum(motion.values()) >= MOTION_SHARE:
        name = max(motion, key=motion.get)
        if name in ("fore-aft", "wheels") and shares.get("drive", 0.0) > ON_DRIVE:
            return "fore-aft on the drive"
        return name
    return max(shares, key=shares.get)


def modes(lin: LinearModel) -> list[Mode]:
    """Every mode of ``lin`` (one of each complex pair, Im s ≥ 0), slowest first, named."""
    from scipy.linalg import eig

    values, left, right = eig(lin.A, left=True, right=True)
    groups = [_group_of(s) for s in lin.states]
    names = list(dict.fromkeys(groups))
    found = []
    for i, lam in enumerate(values):
        if lam.imag < 0:
            continue
        if lin.dt is not None:
            if abs(lam) < INSTANT:
                found.append(Mode(complex(-math.inf, 0.0), 0.0, 1.0, "instant", {}))
                continue
            lam = np.log(lam) / lin.dt
        part = np.abs(left[:, i].conj() * right[:, i])
        total = part.sum()
        shares = {g: float(sum(p for p, gg in zip(part, groups) if gg == g) / total) for g in names} if total else {}
        mag = abs(lam)
        name = "neutral" if mag < NEUTRAL else _name(shares)
        found.append(Mode(complex(lam), abs(lam.imag) / (2 * math.pi), -lam.real / mag if mag else 0.0,
                          name, shares))
    return sorted(found, key=lambda m: abs(m.s) if math.isfinite(m.s.real) else math.inf)


def mode_table(found: list[Mode]) -> list[Mode]:
    """The modes as the table lists them: each of :data:`GROUPED`, and the modes of each name
    faster than :data:`FAST`, as one line (its count; its slowest member's eigenvalue), every
    other mode on its own."""
    rows, seen = [], {}
    for m in found:
        key = m.name if m.name in GROUPED else (f"{m.name}, faster than 60 Hz" if abs(m.s) > FAST else None)
        if key is not None:
            if key in seen:
                seen[key].count += 1
                seen[key].fastest = max(seen[key].fastest, abs(m.s))
                continue
            seen[key] = m = dataclasses.replace(m, name=key, count=1, fastest=abs(m.s))
        rows.append(m)
    return rows


def format_table(found: list[Mode], title: str) -> str:
    """The eigen table as text: eigenvalue, frequency, damping ratio, name, leading shares."""
    lines = [title, f"{'Re s (1/s)':>12} {'Im s (1/s)':>11} {'f (Hz)':>8} {'damping':>8}  mode"]
    for m in mode_table(found):
        lead = ", ".join(f"{g} {100 * v:.0f} %" for g, v in sorted(m.shares.items(), key=lambda kv: -kv[1])[:2]
                         if v >= 0.05)
        what = m.name
        if m.count > 1:
            span = (f", to |s| = {m.fastest:.3g} 1/s" if m.name != "neutral" and math.isfinite(m.fastest)
                    and m.fastest > abs(m.s) else "")
            what = f"{m.name} ({m.count} modes{span})"
        re = "-inf" if not math.isfinite(m.s.real) else f"{m.s.real:.4g}"
        lines.append(f"{re:>12} {m.s.imag:11.4g} {m.frequency:8.3f} {m.damping:8.3f}  {what}"
                     + (f"  [{lead}]" if lead and m.count == 1 else ""))
    return "\n".join(lines)


def named(found: list[Mode], name: str) -> list[Mode]:
    """The oscillatory modes (f > 0) named ``name``, slowest first."""
    return [m for m in found if m.name == name and m.frequency > 0]


# -- files ------------------------------------------------------------------------------


#: the largest acceleration (m/s², rad/s²) at which the start is called an equilibrium
AT_REST = 1e-3


def tables(name, at, plant_modes, closed_modes, dt, acceleration=0.0) -> tuple[str, str]:
    """The eigen tables (:func:`format_table`) of the plant and of the closed loop, titled with
    the scenario ``name``, the time ``at`` (s; None: the start), the communication step (s) and,
    for a start that is not at rest (``acceleration`` above :data:`AT_REST`: a dropped start),
    that it is not."""
    where = "the static equilibrium at the start" if at is None else f"t = {at:g} s"
    if at is None and acceleration > AT_REST:
        where = (f"the start, not at rest (acceleration up to {acceleration:.3g}: a dropped start; "
                 "use --at after the settling)")
    return (format_table(plant_modes, f"{name} at {where}: plant (open loop, holding torques)"),
            format_table(closed_modes, f"{name} at {where}: closed loop (drivetrain and arm PID, "
                                       f"communication step {dt * 1e3:g} ms)"))


def _mode_arrays(prefix, found) -> dict:
    """Every mode as arrays: eigenvalue s (1/s), frequency (Hz), damping ratio, name."""
    return {f"{prefix}modes_s": np.array([m.s for m in found], dtype=complex),
            f"{prefix}modes_frequency": np.array([m.frequency for m in found]),
            f"{prefix}modes_damping": np.array([m.damping for m in found]),
            f"{prefix}modes_name": np.array([m.name for m in found])}


def save(stem: Path, plant: LinearModel, closed: LinearModel, op: OperatingPoint, found=(), closed_found=(),
         texts=("", "")) -> list[Path]:
    """Write both models to ``stem.npz`` and ``stem.mat`` (MATLAB, scipy.io.savemat): A, B, C, D
    (plant) and Ad, Bd, Cd, Dd, dt (closed loop), with their rows' and columns' names
    (``states``, ``inputs``, ``outputs``; ``closed_states``, ``closed_inputs``,
    ``closed_outputs``), the time ``t``, the operating point (``y``, ``tau``), the modes
    (``modes_s``, ``modes_frequency``, ``modes_damping``, ``modes_name``; ``closed_modes_*``) and
    the eigen tables as text (``plant_table``, ``closed_table``: what a run's report shows)."""
    from scipy.io import savemat

    arrays = {"A": plant.A, "B": plant.B, "C": plant.C, "D": plant.D,
              "states": np.array(plant.states), "inputs": np.array(plant.inputs),
              "outputs": np.array(plant.outputs),
              "Ad": closed.A, "Bd": closed.B, "Cd": closed.C, "Dd": closed.D, "dt": np.float64(closed.dt),
              "closed_states": np.array(closed.states), "closed_inputs": np.array(closed.inputs),
              "closed_outputs": np.array(closed.outputs),
              "t": np.float64(op.t), "y": op.y, "tau": op.tau,
              **_mode_arrays("", found), **_mode_arrays("closed_", closed_found),
              "plant_table": np.array(texts[0]), "closed_table": np.array(texts[1])}
    stem.parent.mkdir(parents=True, exist_ok=True)
    npz, mat = stem.parent / f"{stem.name}.npz", stem.parent / f"{stem.name}.mat"
    np.savez(npz, **arrays)
    savemat(mat, {k: (np.array(v, dtype=object) if v.dtype.kind == "U" and v.ndim else v)
                  for k, v in arrays.items()}, do_compression=True)
    return [npz, mat]


def linearize(scenario, at=None, out=None, machine=None, contact_points=None):
    """Linearize ``scenario`` at ``at`` s (None: its static equilibrium start); write the files
    to ``out`` (a folder; None: none). Returns (plant, closed loop, the two eigen tables, files)."""
    op = operating_point(scenario, at, machine, contact_points)
    plant = plant_model(op)
    closed = closed_loop_model(op, plant)
    found, closed_found = modes(plant), modes(closed)
    texts = tables(scenario.name, at, found, closed_found, closed.dt, op.acceleration())
    files = []
    if out is not None:
        stem = Path(out) / (f"linear_{scenario.name}" + ("" if at is None else f"_t{at:g}"))
        files = save(stem, plant, closed, op, found, closed_found, texts)
    return plant, closed, texts, files
