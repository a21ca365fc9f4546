"""The SSMM plant as the dynamics FMU exposes it: parameters -> simulator, state -> outputs.

Everything the dynamics FMU computes is here, so a direct ``ssmm_core`` run and the FMU give
the same numbers. :class:`PlantParameters` holds the FMU parameters; :func:`build_simulator`
turns them into a :class:`~ssmm_core.simulator.Simulator`; :func:`plant_outputs` computes the
named outputs (the FMU's output variables) from the simulator's current state.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

from . import kernels

from .contact import Terrain
from .model import ContactParams, _quat_from_rpy, from_parameters, load_parameters
from .simulator import Simulator, initial_state
from .spatial import rpy_from_E, rq


@dataclasses.dataclass
class PlantParameters:
    """Parameters of the plant (defaults: the Cat 262C of ``data/cat262c.toml``).

    n_contact_points: per wheel rim (>= 3). load_mass: bucket load (kg).
    K (N/m^1.5), D (N s/m^1.5), mu (-), Kt, Dt: ground contact (None: the parameter file's
    value; Kt or Dt = 0: equal to K or D, the spatial_v2 convention).
    wheel_friction, arm_friction: viscous joint friction (N m s/rad; None: from the file).
    step: internal integration step (s); integrator: "rk4" or "euler" (semi-implicit, one
    derivative evaluation a step). initial_position (m), initial_rpy (rad), initial_arm_angles
    (rad, one per arm joint; None: from the file). parameter_file: machine TOML (None: built-in).
    """

    n_contact_points: int = 32
    load_mass: float = 0.0
    K: float | None = None
    D: float | None = None
    mu: float | None = None
    Kt: float | None = None
    Dt: float | None = None
    wheel_friction: float | None = None
    arm_friction: float | None = None
    step: float = 1e-3
    integrator: str = "rk4"
    initial_position: tuple = (0.0, 0.0, 0.95)
    initial_rpy: tuple = (0.0, 0.0, 0.0)
    initial_arm_angles: tuple | None = None
    parameter_file: str | None = None


def fmu_parameters(machine) -> dict:
    """The plant FMU's Real parameters for ``machine`` (its defaults), declared once:
    name -> (unit, default, description, PlantParameters field or None). The Integer
    ``contact_points_per_wheel`` and the Strings ``integrator``, ``parameter_file``,
    ``terrain_file``, ``terrain`` complete them (see :func:`parameters_from_values`)."""
    c = machine.contact
    table = {
        "load_mass": ("kg", 0.0, "Bucket load at the arm tip (thesis: 0 or 400 kg)", "load_mass"),
        "contact.K": ("N/m1.5", c.K, "Ground normal stiffness K of eq. 2.9", "K"),
        "contact.D": ("N.s/m1.5", c.D, "Ground normal damping D of eq. 2.9", "D"),
        "contact.mu": ("1", c.mu, "Coulomb friction coefficient of the ground", "mu"),
        "contact.Kt": ("N/m1.5", c.Kt, "Tangential stiffness Kt of eq. 2.12 (0: equal to K)", "Kt"),
        "contact.Dt": ("N.s/m1.5", c.Dt, "Tangential damping Dt of eq. 2.12 (0: equal to D)", "Dt"),
        "wheel.friction": ("N.m.s/rad", float(machine.joint_friction[0]),
                           "Viscous friction c of the wheel joints (eq. 3.1)", "wheel_friction"),
        "arm.friction": ("N.m.s/rad", float(machine.joint_friction[-1]),
                         "Viscous friction of the arm joints", "arm_friction"),
        "internal_step": ("s", 1e-3, "Internal fixed RK4 step of the plant", "step"),
        "initial.position.x": ("m", 0.0, "Initial x of the base frame F1 origin in F0", None),
        "initial.position.y": ("m", 0.0, "Initial y of the base frame F1 origin in F0", None),
        "initial.position.z": ("m", 0.95, "Initial z of the base frame F1 origin in F0 (wheels touch at 0.95)", None),
        "initial.roll": ("rad", 0.0, "Initial roll of the base", None),
        "initial.pitch": ("rad", 0.0, "Initial pitch of the base", None),
        "initial.yaw": ("rad", 0.0, "Initial yaw of the base", None),
    }
    for k, b in enumerate(machine.arm_bodies, 1):
        table[f"initial.arm[{k}].angle"] = ("rad", float(machine.q0[b - 1]), f"Initial angle of arm joint {k}", None)
    return table


def parameters_from_values(values: dict, machine) -> PlantParameters:
    """The PlantParameters of plant FMU parameter values (missing ones take the defaults of
    :func:`fmu_parameters` for ``machine``)."""
    table = fmu_parameters(machine)
    v = {name: values.get(name, spec[1]) for name, spec in table.items()}
    return PlantParameters(
        n_contact_points=int(values.get("contact_points_per_wheel", 32)),
        **{spec[3]: v[name] for name, spec in table.items() if spec[3]},
        initial_position=tuple(v[f"initial.position.{a}"] for a in "xyz"),
        initial_rpy=(v["initial.roll"], v["initial.pitch"], v["initial.yaw"]),
        initial_arm_angles=tuple(v[f"initial.arm[{k}].angle"] for k in range(1, len(machine.arm_bodies) + 1)),
        parameter_file=values.get("parameter_file") or None, integrator=values.get("integrator", "rk4"))


def terrain_from_values(values: dict) -> Terrain | None:
    """The piecewise terrain the plant FMU parameters give (``terrain`` text, else
    ``terrain_file``), or None: the terrain inputs then define the plane."""
    from .contact import load_terrain, parse_terrain

    if values.get("terrain"):
        return parse_terrain(values["terrain"], "parameter 'terrain'")
    if values.get("terrain_file"):
        return load_terrain(values["terrain_file"])
    return None


def build_simulator(p: PlantParameters, terrain: Terrain | None = None) -> Simulator:
    """A simulator for the parameters; ValueError naming the parameter if one is invalid."""
    params = load_parameters(p.parameter_file or None)
    contact = contact_parameters(params["contact"], p)
    model = from_parameters(params, p.n_contact_points, p.load_mass, contact=contact,
                            wheel_friction=p.wheel_friction, arm_friction=p.arm_friction)
    x = np.concatenate([_quat_from_rpy(np.asarray(p.initial_rpy, float)),
                        np.asarray(p.initial_position, float), np.zeros(6)])
    q = model.q0.copy()
    if p.initial_arm_angles is not None:
        arm = [b - 1 for b in model.arm_bodies]
        if len(p.initial_arm_angles) != len(arm):
            raise ValueError(f"initial_arm_angles needs {len(arm)} entries, got {len(p.initial_arm_angles)}")
        q[arm] = p.initial_arm_angles
    return Simulator(model, terrain, p.step, initial_state(model, x, q), p.integrator)


def contact_parameters(file_contact: dict, p: PlantParameters) -> ContactParams:
    """The contact constants: those set in ``p``, the others from the parameter file's
    ``[contact]`` table; a tangential constant of 0 means "equal to the normal one"."""
    def pick(name):
        value = getattr(p, name)
        return file_contact.get(name) if value is None else value
    K, D, mu, Kt, Dt = (pick(n) for n in ("K", "D", "mu", "Kt", "Dt"))
    return ContactParams(K, D, mu, Kt or None, Dt or None)


def output_names(model) -> list[str]:
    """Names of the plant outputs of a model, in the order of :func:`plant_outputs`."""
    names = [f"base.quaternion[{k}]" for k in range(1, 5)]
    names += [f"base.position.{a}" for a in "xyz"] + ["base.roll", "base.pitch", "base.yaw"]
    for quantity in ("omega", "velocity", "omega_world", "velocity_world"):
        names += [f"base.{quantity}.{a}" for a in "xyz"]
    for group, bodies in (("wheel", model.wheel_bodies), ("arm", model.arm_bodies)):
        for n in range(1, len(bodies) + 1):
            names += [f"{group}[{n}].angle", f"{group}[{n}].rate"]
    for n in range(1, len(model.wheel_bodies) + 1):
        names += [f"wheel[{n}].normal_force", f"wheel[{n}].longitudinal_force", f"wheel[{n}].lateral_force"]
    names += ["contact.total_normal_force", "contact.active_points"]
    names += [f"{label}.force.{a}" for label in ("base_corners", "arm_tip") for a in "xyz"]
    names += [f"imu.specific_force.{a}" for a in "xyz"] + ["imu.yaw_rate", "imu.roll", "imu.pitch"]
    return names


#: output name fragment -> unit, first match wins (``None``: an Integer output)
_UNIT_RULES = (("quaternion", "1"), ("position", "m"), ("omega", "rad/s"), ("velocity", "m/s"),
               ("yaw_rate", "rad/s"), ("rate", "rad/s"), ("angle", "rad"), ("roll", "rad"),
               ("pitch", "rad"), ("yaw", "rad"), ("specific_force", "m/s2"), ("force", "N"),
               ("active_points", None))


def output_unit(name: str):
    """Unit of a plant output (Modelica-style unit string, None for a count)."""
    for fragment, unit in _UNIT_RULES:
        if fragment in name:
            return unit
    raise KeyError(f"no unit rule for output {name!r}")


class PlantOutputs:
    """Computes the plant outputs of a simulator into one array (compiled, ~1 µs): ``values()``
    after each step; ``names`` gives the order. Units: quaternion (1), m, rad, rad/s, m/s, N;
    IMU channels as the thesis's sensor (Crossbow IMU, §4): specific force at the base origin in
    F1 (m/s^2), yaw rate (rad/s), roll and pitch (rad). Per-wheel longitudinal and lateral
    forces are the wheel's summed contact force along the base's x and y axes."""

    def __init__(self, sim: Simulator):
        model = sim.model
        self.sim = sim
        self.names = output_names(model)
        sets = [model.contact_sets[f"wheel[{n}]"] for n in range(1, len(model.wheel_bodies) + 1)]
        sets += [model.contact_sets["base"], model.contact_sets["arm_tip"]]
        for idx in sets:
            if len(idx) and not np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
                raise ValueError("contact sets must be contiguous ranges of contact points")
        self._ranges = np.array([[i[0], i[-1] + 1] if len(i) else [0, 0] for i in sets], dtype=np.int64)
        self._joints = np.array([b - 1 for b in model.wheel_bodies + model.arm_bodies], dtype=np.int64)
        self._n_wheels = len(model.wheel_bodies)
        self._out = np.zeros(len(self.names))

    def values(self) -> np.ndarray:
        """Outputs at the simulator's current state, in the order of ``names`` (a view)."""
        sim = self.sim
        _outputs_kernel(sim._tf, sim._ti, sim.terrain.planes, sim.y, sim._tau, sim._wf, sim._wi,
                        sim._ydot, self._joints, self._n_wheels, self._ranges, self._out)
        return self._out

    def update(self, target: dict) -> dict:
        """Write the outputs into ``target`` (name -> float; the active-point count as int)."""
        target.update(zip(self.names, self.values().tolist()))
        target["contact.active_points"] = int(target["contact.active_points"])
        return target

    def as_dict(self) -> dict:
        return self.update({})


def plant_outputs(sim: Simulator) -> dict:
    """The named plant outputs at the simulator's current state (see :class:`PlantOutputs`)."""
    return PlantOutputs(sim).as_dict()


@njit(**kernels.JIT)
def _rotate(E, v, transpose, k):
    if transpose:
        return E[0, k] * v[0] + E[1, k] * v[1] + E[2, k] * v[2]
    return E[k, 0] * v[0] + E[k, 1] * v[1] + E[k, 2] * v[2]


@njit(**kernels.JIT)
def _outputs_kernel(tf, ti, terrain, y, tau, wf, wi, ydot, joints, n_wheels, ranges, out):
    tree = kernels.tree_views(tf, ti)
    work = kernels.work_views(wf, wi, ti[0], ti[1])
    kernels.derivative(tree, terrain, y, tau, work, ydot)
    gravity, nj = tree.gravity, tree.parent.shape[0] - 1
    E = work.E0[0]
    omega, vel = y[7:10], y[10:13]
    for k in range(7):
        out[k] = y[k]
    # roll-pitch-yaw of the body-to-world rotation R = E^T (spatial.rpy_from_E)
    out[7] = math.atan2(E[1, 2], E[2, 2])
    out[8] = -math.asin(min(1.0, max(-1.0, E[0, 2])))
    out[9] = math.atan2(E[0, 1], E[0, 0])
    for k in range(3):
        out[10 + k] = omega[k]
        out[13 + k] = vel[k]
        out[16 + k] = _rotate(E, omega, True, k)
        out[19 + k] = _rotate(E, vel, True, k)
    i = 22
    for j in joints:
        out[i] = y[13 + j]
        out[i + 1] = y[13 + nj + j]
        i += 2
    total, active = 0.0, 0
    for c in range(work.cp_normal.shape[0]):
        total += work.cp_normal[c]
        active += work.cp_state[c] > 0
    f = np.zeros(3)
    for s in range(ranges.shape[0]):
        f[:] = 0.0
        normal = 0.0
        for c in range(ranges[s, 0], ranges[s, 1]):
            normal += work.cp_normal[c]
            for k in range(3):
                f[k] += work.cp_force[c, k]
        if s < n_wheels:
            out[i] = normal
            out[i + 1] = _rotate(E, f, False, 0)
            out[i + 2] = _rotate(E, f, False, 1)
            i += 3
        else:
            if s == n_wheels:
                out[i] = total
                out[i + 1] = active
                i += 2
            for k in range(3):
                out[i + k] = f[k]
            i += 3
    # accelerometer: classical acceleration of the F1 origin minus gravity, in F1
    c0 = omega[1] * vel[2] - omega[2] * vel[1]
    c1 = omega[2] * vel[0] - omega[0] * vel[2]
    c2 = omega[0] * vel[1] - omega[1] * vel[0]
    out[i] = ydot[10] + c0 - _rotate(E, gravity, False, 0)
    out[i + 1] = ydot[11] + c1 - _rotate(E, gravity, False, 1)
    out[i + 2] = ydot[12] + c2 - _rotate(E, gravity, False, 2)
    out[i + 3] = omega[2]
    out[i + 4] = out[7]
    out[i + 5] = out[8]


def terrain_from_inputs(normal, offset) -> Terrain:
    """A flat terrain from the FMU's terrain inputs: a non-unit normal is normalised (with its
    offset, so the plane stays the same), a zero or non-finite one raises ValueError."""
    return Terrain.flat(normal, offset, normalise=True)


def is_finite_state(sim: Simulator) -> bool:
    return bool(np.all(np.isfinite(sim.y))) and math.isfinite(sim.t)
