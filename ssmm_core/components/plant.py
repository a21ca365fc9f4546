"""The SSMM plant as the dynamics FMU exposes it: parameters -> simulator, state -> outputs.

Everything the dynamics FMU computes is here, so a direct ``ssmm_core`` run and the FMU give
the same numbers. :class:`PlantParameters` holds the FMU parameters; :func:`build_simulator`
turns them into a :class:`~ssmm_core.engine.simulator.Simulator`; :func:`output_table` declares the
outputs (name, unit, description, slot, FMI type: the FMU's output variables and the results.csv
columns) and :class:`PlantOutputs` computes them from the simulator's current state.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

from .. import kernels
from .ports import NONNEG, POSITIVE, Port, parameter
from ..engine import contact_laws, guard

from ..engine.contact import Terrain
from ..engine.derivatives import contact_force_jacobians, plane_jacobians
from ..engine.dynamics import Data
from ..engine.model import (CONTACT_LAYOUTS, DEFAULT_CONTACT_POINTS, ContactParams, _quat_from_rpy,
                            contact_from_table, law_constants)
from ..engine.spatial import rpy_from_E, rq
from ..engine.simulator import DEFAULT_INTEGRATOR, Simulator, StateLayout, initial_state
from ..kernels.readings import READING_GROUPS, plant_readings


@dataclasses.dataclass
class PlantParameters:
    """Parameters of the plant; None: the machine's (its file's) value.

    n_contact_points: per wheel rim (>= 3; None: the machine file's). load_mass: bucket load (kg).
    contact_law: the contact law (``contact_laws.LAWS``; None: the parameter file's).
    K, D, mu (-), Kt, Dt: ground contact, K, D, Kt, Dt in the law's units (hunt_crossley:
    N/m^1.5, N s/m^1.5; kelvin_voigt: N/m, N s/m) (None: the parameter file's value; Kt or
    Dt = 0: equal to K or D, the spatial_v2 convention).
    wheel_friction, arm_friction: viscous joint friction (N m s/rad; None: from the file).
    step: internal integration step (s); integrator: "euler" (semi-implicit, one derivative
    evaluation a step; the default, ``simulator.DEFAULT_INTEGRATOR``), "rk4" or "implicit_euler"
    (``ssmm_core.kernels.implicit``). initial_position (m),
    initial_rpy (rad), initial_arm_angles (rad, one per arm joint; None: the file's ``[initial]``).
    parameter_file: another machine file than the plant's (None: the machine the plant is built
    for; the caller resolves it, :func:`build_plant` takes the machine).
    contact_layout: "mid-plane" or "thesis-script" (``model.CONTACT_LAYOUTS``; None: the file's).
    start: "equilibrium" (the machine at rest on the terrain under it at initial_position's x-y
    and initial_rpy's yaw, ``ssmm_core.engine.stability.start``: height, roll, pitch and the tyre deflections
    solved, beyond the limits the nearest quasi-static state; initial_position's z and
    initial_rpy's roll and pitch unused) or "given" (the pose as given, tyres undeflected: the
    thesis's drop from z = 0.95 m for the Cat 262C); None: the file's ``[initial] start``.
    """

    n_contact_points: int | None = None
    load_mass: float = 0.0
    contact_law: str | None = None
    K: float | None = None
    D: float | None = None
    mu: float | None = None
    Kt: float | None = None
    Dt: float | None = None
    wheel_friction: float | None = None
    arm_friction: float | None = None
    step: float = 1e-3
    integrator: str = DEFAULT_INTEGRATOR
    initial_position: tuple | None = None
    initial_rpy: tuple | None = None
    initial_arm_angles: tuple | None = None
    parameter_file: str | None = None
    contact_layout: str | None = None
    start: str | None = None


#: the plant's start modes (PlantParameters.start)
START_MODES = ("equilibrium", "given")


#: the terrain inputs and their start values
TERRAIN_INPUTS = {"terrain.normal.x": 0.0, "terrain.normal.y": 0.0, "terrain.normal.z": 1.0, "terrain.offset": 0.0}
#: the output groups that depend on the terrain inputs at the same instant (the contact forces
#: and the specific force they cause): direct feedthrough from the terrain inputs
TERRAIN_FEEDTHROUGH = frozenset({"wheel_force", "contact", "base_force", "tip_force", "imu_force"})
#: the shortest internal step a scenario may set (s; harness.scenarios.MIN_STEP)
MIN_STEP = 1e-5
#: the most contact points per wheel rim: the contact cost (time and memory) of a step grows with
#: N; the thesis uses 32-128 (checked, with the minimum 3, before a model is built)
MAX_CONTACT_POINTS = 4096
#: the PlantParameters field of each Real parameter that is one (the others: :func:`parameters_from_values`)
FIELDS = {"load_mass": "load_mass", "wheel.friction": "wheel_friction", "arm.friction": "arm_friction",
          "internal_step": "step"}
_TILT = dict(lo=-math.pi / 2, hi=math.pi / 2, open="both")  # roll-pitch-yaw is singular at +-90 deg
#: the largest Coulomb friction coefficient ``contact.mu`` admits: tyre on dry ground is 0.6-1.0,
#: racing rubber on asphalt about 1.7; above 2 a value is a typo (10 for 1.0), not a ground
MAX_MU = 2.0
#: the plant outputs with a range (rad): the roll-pitch-yaw angles' (atan2, and asin for a pitch)
OUTPUT_RANGES = {name: dict(lo=-bound, hi=bound) for names, bound in (
    (("base.roll", "base.yaw", "imu.roll"), math.pi), (("base.pitch", "imu.pitch"), math.pi / 2)) for name in names}


def real_parameters(model, file_contact: dict | None = None) -> list:
    """The plant FMU's Real parameters for the Model ``model`` (ports with its defaults). Every
    contact law's constants are parameters of their own (their units differ;
    :func:`contact_fields` takes those of the law selected): the model's law's from
    ``model.contact``, another law's from the machine file's ``[contact]`` table
    ``file_contact`` (default: the law's defaults)."""
    c = model.contact
    position, rpy = initial_pose(model)
    out = [parameter("load_mass", "kg", "Bucket load at the arm tip (thesis: 0 or 400 kg)", 0.0, **NONNEG)]
    for law in contact_laws.LAWS.values():
        values = vars(c) if law.name == c.law else law_constants(file_contact or {}, law)
        out += [parameter(law.parameter(k.key), k.unit, f"{k.description} ({law.name} law)", float(values[k.key]),
                          **(POSITIVE if k.positive else NONNEG)) for k in law.constants]
    out += [
        parameter("contact.mu", "1", "Coulomb friction coefficient of the ground", c.mu, lo=0.0, hi=MAX_MU),
        parameter("wheel.friction", "N.m.s/rad", "Viscous friction c of the wheel joints (eq. 3.1)",
                  float(model.joint_friction[0]), **NONNEG),
        parameter("arm.friction", "N.m.s/rad", "Viscous friction of the arm joints", float(model.joint_friction[-1]),
                  **NONNEG),
        parameter("internal_step", "s", "Internal fixed step of the plant's integrator", 1e-3, lo=MIN_STEP),
        parameter("initial.position.x", "m", "Initial x of the base frame F1 origin in F0", position[0]),
        parameter("initial.position.y", "m", "Initial y of the base frame F1 origin in F0", position[1]),
        parameter("initial.position.z", "m", "Initial z of the base frame F1 origin in F0 (start = given only; the "
                  "machine file's [initial] base_position)", position[2]),
        parameter("initial.roll", "rad", "Initial roll of the base (start = given only)", rpy[0], **_TILT),
        parameter("initial.pitch", "rad", "Initial pitch of the base (start = given only)", rpy[1], **_TILT),
        parameter("initial.yaw", "rad", "Initial yaw of the base", rpy[2]),
    ]
    out += [parameter(f"initial.arm[{k}].angle", "rad", f"Initial angle of arm joint {k}", float(model.q0[b - 1]))
            for k, b in enumerate(model.arm_bodies, 1)]
    return out


#: the plant FMU's String parameters after ``contact_law``: (name, description, default, checks)
STRINGS = (
    ("integrator", "Internal integrator: euler (semi-implicit Euler, 1 evaluation a step, first order; the "
     "default), rk4 (classical Runge-Kutta, 4 evaluations a step) or implicit_euler (linearly implicit "
     "Euler, the contact damping and tangential spring implicit: steps to 10 ms)", DEFAULT_INTEGRATOR,
     dict(choices=tuple(Simulator.INTEGRATORS))),
    ("parameter_file", "Machine parameter file (TOML); empty: the machine the FMU was built for", "", dict(file=True)),
    ("contact_layout", "Rim contact points across the tyre: mid-plane (y = 0, left/right symmetric) or "
     "thesis-script (y = +w/2 on every wheel, as appendix A.3 writes it); empty: the parameter file's", "",
     dict(choices=tuple(CONTACT_LAYOUTS))),
    ("start", "Initial state: equilibrium (at rest on the terrain under the machine at initial.position.x/y "
     "and initial.yaw, solved at initialisation: height, roll, pitch, tyre deflections) or given "
     "(the initial.* pose with undeflected tyres: the thesis's drop from 0.95 m); empty: the "
     "parameter file's", "", dict(choices=START_MODES)),
    ("start_state", "Initial state y (values separated by spaces, the layout of docs/conventions.md, 'State "
     "layout'), solved by the host before the run (ssmm run solves the start once and hands it on); "
     "empty: solved at initialisation as start says", "", {}),
    ("terrain_file", "Piecewise terrain file (TOML [[plane]] tables); empty: the terrain inputs", "", dict(file=True)),
    ("terrain", "Piecewise terrain as text, the terrain_file format (TOML [[plane]] tables); "
     "takes precedence over terrain_file; empty: terrain_file or the terrain inputs", "", {}),
)


def ports(machine) -> list:
    """Every variable of the plant FMU of ``machine`` (a Machine: its ``model``, the Model of its
    file, and ``params``, its tables), declared once, in this order: the torque inputs (one per
    wheel, one per arm joint), the terrain inputs, the parameters (the Integer
    ``contact_points_per_wheel``, the Reals of :func:`real_parameters`, the Strings
    ``contact_law`` and :data:`STRINGS`), the outputs (:func:`output_table`; those of
    :data:`TERRAIN_FEEDTHROUGH` depend on the terrain inputs)."""
    model, params = machine.model, machine.params
    torques = [f"wheel[{k}].torque" for k in range(1, len(model.wheel_bodies) + 1)]
    torques += [f"arm[{j}].torque" for j in range(1, len(model.arm_bodies) + 1)]
    nominal = nominals(params)
    out = [Port(name, "input", "N.m", f"Applied torque of joint {name.split('.')[0]}", start=0.0,
                nominal=nominal.get(name.split("[")[0] + ".torque")) for name in torques]
    for name, start in TERRAIN_INPUTS.items():
        what = "offset rho of the ground plane n.P = rho" if name.endswith("offset") else \
            f"{name[-1]} component of the ground plane normal (normalised if not unit, zero refused)"
        out.append(Port(name, "input", "m" if name.endswith("offset") else "1", f"Terrain: {what}", start=start))
    out.append(parameter("contact_points_per_wheel", None, "Contact points on each wheel rim N_cp (>= 3), plus one at "
                         "the centre", int(params["contact"].get("contact_points_per_wheel", DEFAULT_CONTACT_POINTS)),
                         "Integer", lo=3, hi=MAX_CONTACT_POINTS))
    out += real_parameters(model, params["contact"])
    out.append(parameter("contact_law", None, "Contact law (its constants: contact.K, ... for hunt_crossley, "
                         "contact.NAME.K, ... for another): " + "; ".join(
                             f"{k}: {v.description}" for k, v in contact_laws.LAWS.items()), model.contact.law,
                         "String", choices=tuple(contact_laws.LAWS)))
    out += [parameter(name, None, descr, start, "String", **checks) for name, descr, start, checks in STRINGS]
    terrain = tuple(TERRAIN_INPUTS)
    out += [Port(o.name, "output", o.unit if o.kind == "Real" else None, o.description, o.kind,
                 0.0 if o.kind == "Real" else 0, terrain if o.group in TERRAIN_FEEDTHROUGH else (),
                 **OUTPUT_RANGES.get(o.name, dict(lo=0) if o.kind == "Integer" else {}),
                 nominal=nominal.get(o.group + o.name[o.name.rfind("."):]) if o.kind == "Real" else None)
            for o in output_table(model)]
    return out


def nominals(params) -> dict:
    """The nominal magnitudes of the plant's state-like variables from a machine's tables (the
    drive's and the arm's limits; a key the file lacks: none): "<output group>.<quantity>" ->
    value, "wheel.torque" and "arm.torque" for the torque inputs. Ground speed (m/s) is the
    hydrostatic drive's ``top_speed``, a wheel's rate ``top_speed`` / wheel radius (rad/s), a
    torque the drive's ``t_max`` or the arm PID's ``torque_limit`` (N m)."""
    drive, arm = params.get("drivetrain", {}), params.get("arm_pid", {})
    speed, radius = drive.get("top_speed"), params.get("wheels", {}).get("radius")
    limit = arm.get("torque_limit")
    out = {"wheel.torque": drive.get("t_max"), "arm.torque": max(limit) if isinstance(limit, list) else limit}
    if speed:
        out.update({f"{group}.{a}": speed for group in ("velocity", "velocity_world") for a in "xyz"})
        if radius:
            out["wheel_joint.rate"] = speed / radius
    return {k: float(v) for k, v in out.items() if v}


def fmu_parameters(machine, file_contact: dict | None = None) -> dict:
    """The plant FMU's Real parameters of the Model ``machine`` (:func:`real_parameters`): name ->
    (unit, default, description, PlantParameters field or None)."""
    return {p.name: (p.unit, p.start, p.description, FIELDS.get(p.name)) for p in real_parameters(machine, file_contact)}


def initial_pose(model) -> tuple:
    """``(position, rpy)``: the base's initial position (m) and roll, pitch, yaw (rad) of a
    model (its ``x0``: the machine file's ``[initial] base_position`` and ``base_rpy``)."""
    position = tuple(float(v) for v in model.x0[4:7])
    rpy = tuple(0.0 if abs(a) < 1e-15 else float(a) for a in rpy_from_E(rq(model.x0[:4])))
    return position, rpy


def contact_fields(values: dict, default_law: str) -> dict:
    """The PlantParameters fields of the contact parameters in ``values`` (plant FMU parameter
    name -> value): ``contact_law`` (empty or missing: ``default_law``), ``mu`` and the constants
    of that law (K, D, Kt, Dt) that ``values`` holds."""
    law = contact_laws.law(values.get("contact_law") or default_law)
    fields = {k.key: values[law.parameter(k.key)] for k in law.constants if law.parameter(k.key) in values}
    if "contact.mu" in values:
        fields["mu"] = values["contact.mu"]
    return {"contact_law": law.name, **fields}


def contact_from_values(file_contact: dict, values: dict) -> ContactParams:
    """The contact law and constants of plant FMU parameter values (name -> value; those
    missing: the machine file's ``[contact]`` table ``file_contact``)."""
    fields = contact_fields(values, file_contact.get("law", contact_laws.DEFAULT_LAW))
    return contact_parameters(file_contact, PlantParameters(**fields))


def default_contact_points(machine) -> int:
    """The contact points per wheel rim of a model (the parameter file's, when it was built
    without a choice): the points of wheel 1's rim set, less the one at its centre."""
    return len(machine.contact_sets["wheel[1]"]) - 1 if machine.wheel_bodies else DEFAULT_CONTACT_POINTS


def parameters_from_values(values: dict, machine) -> PlantParameters:
    """The PlantParameters of plant FMU parameter values (missing ones take the defaults of
    :func:`fmu_parameters` for the Model ``machine``; an empty ``parameter_file`` is None: the
    machine the plant is built for)."""
    table = fmu_parameters(machine)
    v = {name: values.get(name, spec[1]) for name, spec in table.items()}
    return PlantParameters(
        n_contact_points=int(values.get("contact_points_per_wheel", default_contact_points(machine))),
        **{spec[3]: v[name] for name, spec in table.items() if spec[3]},
        **contact_fields({**v, "contact_law": values.get("contact_law")}, machine.contact.law),
        initial_position=tuple(v[f"initial.position.{a}"] for a in "xyz"),
        initial_rpy=(v["initial.roll"], v["initial.pitch"], v["initial.yaw"]),
        initial_arm_angles=tuple(v[f"initial.arm[{k}].angle"] for k in range(1, len(machine.arm_bodies) + 1)),
        parameter_file=values.get("parameter_file") or None, integrator=values.get("integrator", DEFAULT_INTEGRATOR),
        contact_layout=values.get("contact_layout") or None, start=values.get("start") or None)


def terrain_from_values(values: dict) -> Terrain | None:
    """The piecewise terrain the plant FMU parameters give (``terrain`` text, else
    ``terrain_file``), or None: the terrain inputs then define the plane."""
    from ..engine.contact import load_terrain, parse_terrain

    if values.get("terrain"):
        return parse_terrain(values["terrain"], "parameter 'terrain'")
    if values.get("terrain_file"):
        return load_terrain(values["terrain_file"])
    return None


def build_model(p: PlantParameters, machine):
    """The Model of the parameters for ``machine`` (a :class:`ssmm_core.parsers.machine.Machine`:
    its ``params`` and its ``build``, which builds each set of options once); ValueError naming a
    bad parameter."""
    contact = contact_parameters(machine.params["contact"], p)
    return machine.build(p.n_contact_points, p.load_mass, contact=contact, wheel_friction=p.wheel_friction,
                         arm_friction=p.arm_friction, contact_layout=p.contact_layout)


def start_mode(p: PlantParameters, machine) -> str:
    """The start of the parameters: ``p.start``, else the machine file's ``[initial] start``."""
    mode = p.start or machine.params["initial"].get("start", "equilibrium")
    if mode not in START_MODES:
        raise ValueError(f"start must be one of {', '.join(map(repr, START_MODES))}, got {mode!r}")
    return mode


def initial_conditions(p: PlantParameters, model, machine, terrain: Terrain | None = None):
    """``(y0, start)``: the initial state of the plant and, for the "equilibrium" start, the
    :class:`ssmm_core.engine.equilibrium.Equilibrium` it comes from (None for "given")."""
    q = model.q0.copy()
    if p.initial_arm_angles is not None:
        arm = [b - 1 for b in model.arm_bodies]
        if len(p.initial_arm_angles) != len(arm):
            raise ValueError(f"initial_arm_angles needs {len(arm)} entries, got {len(p.initial_arm_angles)}")
        q[arm] = p.initial_arm_angles
    position, rpy = initial_pose(model)
    position = position if p.initial_position is None else p.initial_position
    rpy = rpy if p.initial_rpy is None else p.initial_rpy
    if start_mode(p, machine) == "given":
        x = np.concatenate([_quat_from_rpy(np.asarray(rpy, float)), np.asarray(position, float), np.zeros(6)])
        return initial_state(model, x, q), None
    from ..engine import stability

    start = stability.start(model, terrain, position[:2], rpy[2], q[[b - 1 for b in model.arm_bodies]])
    return start.y.copy(), start


def build_plant(p: PlantParameters, machine, terrain: Terrain | None = None, start_state=None):
    """``(simulator, start)``: the simulator of the parameters for ``machine``, started as
    :func:`initial_conditions` says, and the equilibrium it starts from (None for start =
    "given"); or, given ``start_state`` (a state y solved before, by the host: the start is not
    solved again), started there with start None."""
    model = build_model(p, machine)
    if start_state is None:
        y0, start = initial_conditions(p, model, machine, terrain)
    else:
        y0, start = check_start_state(start_state, model), None
    sim = Simulator(model, terrain, p.step, y0, p.integrator)
    speed = guard.machine_drive_speed(model, machine.params)
    sim.set_guard(guard.bounds(model, speed))  # docs/using.md
    _warn_unresolved_bumping(model, p.step, speed)
    return sim, start


def _warn_unresolved_bumping(model, step: float, speed: float | None) -> None:
    """Warn (one line) when the internal step is too long to resolve the contact bumping at the
    drive's top speed (``simulator.contact_event_step``): only an implicit integrator's
    stability allows such steps."""
    from ..engine.simulator import contact_event_step

    limit = contact_event_step(model, speed)
    if step > limit:
        import warnings

        warnings.warn(f"internal_step {step:g} s does not resolve the contact bumping at the drive's top speed "
                      f"{speed:.3g} m/s (needs <= {limit:.3g} s: two steps per rim contact point)", stacklevel=3)


def format_start_state(y) -> str:
    """A state as the plant FMU's ``start_state`` String parameter: its values separated by
    spaces, each as Python's shortest exact text (read back bit for bit)."""
    return " ".join(repr(float(v)) for v in y)


def parse_start_state(text: str):
    """The state of a ``start_state`` parameter (None for an empty one); ValueError naming a
    value that is not a number."""
    if not text or not text.strip():
        return None
    try:
        return np.array([float(v) for v in text.split()])
    except ValueError as exc:
        raise ValueError(f"start_state: {exc}") from None


def check_start_state(y, model) -> np.ndarray:
    """``y`` as the state of ``model`` (float64, its size, finite); ValueError saying what is wrong."""
    y = np.asarray(y, dtype=float)
    size = StateLayout(model).size
    if y.shape != (size,):
        raise ValueError(f"start_state has {y.size} values; this plant's state has {size} "
                         "(docs/conventions.md, 'State layout')")
    if not np.all(np.isfinite(y)):
        raise ValueError("start_state has a value that is not finite")
    return y.copy()


def build_simulator(p: PlantParameters, machine, terrain: Terrain | None = None) -> Simulator:
    """A simulator for the parameters (:func:`build_plant`); ValueError naming the parameter if
    one is invalid."""
    return build_plant(p, machine, terrain)[0]


def contact_parameters(file_contact: dict, p: PlantParameters) -> ContactParams:
    """The contact law and constants: those set in ``p``, the others from the parameter file's
    ``[contact]`` table (:func:`ssmm_core.engine.model.contact_from_table`)."""
    return contact_from_table(file_contact, p.contact_law, **{k: getattr(p, k) for k in ("K", "D", "mu", "Kt", "Dt")})


@dataclasses.dataclass(frozen=True)
class Output:
    """One plant output: FMU variable ``name``, ``unit`` (``ssmm_core.engine.units``; an FMI 2.0 Integer
    carries none), ``description``, ``slot`` (its index in :meth:`PlantOutputs.values`), ``kind``
    (FMI type, "Real" or "Integer") and ``group`` (the :data:`OUTPUT_GROUPS` row it comes from)."""

    name: str
    unit: str
    description: str
    slot: int
    kind: str = "Real"
    group: str = ""


#: The plant outputs, declared once: (group, what ``{i}`` runs over, rows of (name pattern, unit,
#: description[, FMI type])). Placeholders: ``{i}`` the 1-based index, ``{a}`` the axis,
#: ``{wheel}`` the wheel's position. A group expands index-major (wheel[1].angle, wheel[1].rate,
#: wheel[2].angle ...) into consecutive slots, the groups in this order. The FMU's variables,
#: the results.csv columns and the kernel's slots all come from :func:`output_table`; the kernel
#: finds each group's first slot by the group's name, so rows can be reordered freely.
OUTPUT_GROUPS = (
    ("quaternion", "quaternion", [
        ("base.quaternion[{i}]", "1",
         "Base orientation quaternion p (scalar first; E = rq(p) maps F0 to F1), component {i}")]),
    ("position", "axis", [("base.position.{a}", "m", "{a} of the base frame F1 origin in F0")]),
    ("rpy", None, [("base.roll", "rad", "Roll of the base (F1 to F0 rotation rotz(yaw) roty(pitch) rotx(roll))"),
                   ("base.pitch", "rad", "Pitch of the base"),
                   ("base.yaw", "rad", "Yaw (heading) of the base")]),
    ("omega", "axis", [("base.omega.{a}", "rad/s", "{a} component of the base angular velocity, in F1")]),
    ("velocity", "axis", [("base.velocity.{a}", "m/s", "{a} component of the F1 origin's velocity, in F1")]),
    ("omega_world", "axis", [("base.omega_world.{a}", "rad/s", "{a} component of the base angular velocity, in F0")]),
    ("velocity_world", "axis", [
        ("base.velocity_world.{a}", "m/s", "{a} component of the F1 origin's velocity, in F0")]),
    ("wheel_joint", "wheel", [("wheel[{i}].angle", "rad", "Joint angle of the {wheel} wheel"),
                              ("wheel[{i}].rate", "rad/s", "Joint rate of the {wheel} wheel")]),
    ("arm_joint", "arm", [("arm[{i}].angle", "rad", "Angle of arm joint {i}"),
                          ("arm[{i}].rate", "rad/s", "Rate of arm joint {i}")]),
    ("wheel_force", "wheel", [
        ("wheel[{i}].normal_force", "N", "Summed contact normal force of the {wheel} wheel"),
        ("wheel[{i}].longitudinal_force", "N", "Summed contact force of the {wheel} wheel along the base's x axis"),
        ("wheel[{i}].lateral_force", "N", "Summed contact force of the {wheel} wheel along the base's y axis")]),
    ("contact", None, [("contact.total_normal_force", "N", "Sum of the normal forces of all contact points"),
                       ("contact.active_points", "1", "Number of contact points in contact", "Integer")]),
    ("base_force", "axis", [
        ("base_corners.force.{a}", "N", "{a} of the summed contact force on the base box corners, in F0")]),
    ("tip_force", "axis", [("arm_tip.force.{a}", "N", "{a} of the contact force at the arm tip, in F0")]),
    ("imu_force", "axis", [("imu.specific_force.{a}", "m/s2",
                            "IMU specific force (acceleration minus gravity) at the IMU site, {a} in F1")]),
    ("imu", None, [("imu.yaw_rate", "rad/s", "IMU yaw rate: base angular velocity about the z axis of F1"),
                   ("imu.roll", "rad", "IMU roll (equal to base.roll)"),
                   ("imu.pitch", "rad", "IMU pitch (equal to base.pitch)")]),
)


def output_table(model) -> list[Output]:
    """The plant outputs of ``model``: :data:`OUTPUT_GROUPS` expanded over its wheels and arm
    joints, in slot order."""
    n_wheels, n_arm = len(model.wheel_bodies), len(model.arm_bodies)
    over = {None: [{}], "quaternion": [{"i": i + 1} for i in range(4)], "axis": [{"a": a} for a in "xyz"],
            "wheel": [{"i": k, "wheel": _wheel_position(model, k)} for k in range(1, n_wheels + 1)],
            "arm": [{"i": k} for k in range(1, n_arm + 1)]}
    table = []
    for group, index, rows in OUTPUT_GROUPS:
        for fields in over[index]:
            for name, unit, description, *kind in rows:
                table.append(Output(name.format(**fields), unit, description.format(**fields), len(table),
                                    *kind, group=group))
    return table


def _wheel_position(model, k):
    """The readable name of wheel k (1-based): its body's name less "wheel_" ("front-right")."""
    name = model.body_names[model.wheel_bodies[k - 1]]
    return name.removeprefix("wheel_").replace("_", "-")


def output_names(model) -> list[str]:
    """Names of the plant outputs of a model, in slot order (:func:`output_table`)."""
    return [o.name for o in output_table(model)]


def state_outputs(model) -> dict[str, int]:
    """The outputs that are entries of the state y (joint angles and rates): name -> index in y
    (the FMU reads them without the kernel)."""
    layout, table, found = StateLayout(model), output_table(model), {}
    for group, bodies in (("wheel_joint", model.wheel_bodies), ("arm_joint", model.arm_bodies)):
        names = [o.name for o in table if o.group == group]
        for angle, rate, body in zip(names[0::2], names[1::2], bodies):
            found[angle], found[rate] = layout.joint(body), layout.joint_rate(body)
    return found


#: the table groups :func:`_outputs_kernel` writes, in the order of its ``starts`` argument
_KERNEL_GROUPS = READING_GROUPS


class PlantOutputs:
    """Computes the plant outputs of a simulator into one array (one compiled call, mostly a
    derivative evaluation for the forces and the IMU): ``values()``
    after each step; ``table`` (:func:`output_table`) gives each slot's name, unit and meaning.
    IMU channels as the thesis's sensor (Crossbow IMU, §4), at ``imu_position`` (m, in F1: the
    machine file's ``[imu] position``; default the F1 origin). Per-wheel longitudinal and lateral
    forces are the wheel's summed contact force along the base's x and y axes."""

    def __init__(self, sim: Simulator, imu_position=(0.0, 0.0, 0.0)):
        model = sim.model
        self.sim = sim
        self.table = output_table(model)
        self.names = [o.name for o in self.table]
        starts = {}
        for o in self.table:
            starts.setdefault(o.group, o.slot)
        if set(starts) != set(_KERNEL_GROUPS):
            raise ValueError(f"output groups {sorted(set(starts) ^ set(_KERNEL_GROUPS))} are in the table "
                             "or in the kernel, not in both")
        self._starts = tuple(starts[g] for g in _KERNEL_GROUPS)
        self._starts_array = np.array(self._starts, dtype=np.int64)
        self._integers = [o.name for o in self.table if o.kind == "Integer"]
        sets = [model.contact_sets[f"wheel[{n}]"] for n in range(1, len(model.wheel_bodies) + 1)]
        sets += [model.contact_sets["base"], model.contact_sets["arm_tip"]]
        for idx in sets:
            if len(idx) and not np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
                raise ValueError("contact sets must be contiguous ranges of contact points")
        self._ranges = np.array([[i[0], i[-1] + 1] if len(i) else [0, 0] for i in sets], dtype=np.int64)
        bodies = model.wheel_bodies + model.arm_bodies
        self._q = np.array([sim.layout.joint(b) for b in bodies], dtype=np.int64)
        self._qd = np.array([sim.layout.joint_rate(b) for b in bodies], dtype=np.int64)
        self._n_wheels = len(model.wheel_bodies)
        self._out = np.zeros(len(self.table))
        self._imu = np.array(imu_position, dtype=float).reshape(3)
        if not np.all(np.isfinite(self._imu)):
            raise ValueError(f"imu_position must be 3 finite numbers, got {imu_position!r}")

    def kernel_arrays(self) -> dict:
        """The arrays the compiled outputs kernel takes besides the simulator's packed buffers
        (for compiled callers, ``native_step``): joint indices, contact-set ranges, the
        groups' first slots (int64) and the scratch ``out``; kept alive by this object."""
        return {"q_index": self._q, "qd_index": self._qd, "n_wheels": self._n_wheels, "ranges": self._ranges,
                "imu": self._imu,
                "starts": self._starts_array, "out": self._out}

    def values(self) -> np.ndarray:
        """Outputs at the simulator's current state, in slot order (a view)."""
        sim, b = self.sim, self.sim.packed
        _outputs_kernel(b.tree_f, b.tree_i, sim.terrain.kernel_terrain, sim.y, b.tau, b.work_f, b.work_i,
                        b.ydot, self._q, self._qd, self._n_wheels, self._ranges, self._imu, self._starts, self._out)
        if sim.integrator == "implicit_euler":  # the next step starts from this contact (kernels.implicit)
            kernels.remember_contact(*sim.native_buffers(), sim.terrain.kernel_terrain, sim.y, b.ydot)
        return self._out

    def update(self, target: dict) -> dict:
        """Write the outputs into ``target`` (name -> float; Integer outputs as int)."""
        target.update(zip(self.names, self.values().tolist()))
        for name in self._integers:
            target[name] = int(target[name])
        return target

    def as_dict(self) -> dict:
        return self.update({})


def plant_outputs(sim: Simulator) -> dict:
    """The named plant outputs at the simulator's current state (see :class:`PlantOutputs`)."""
    return PlantOutputs(sim).as_dict()


@njit(**kernels.JIT)
def _outputs_kernel(tf, ti, terrain, y, tau, wf, wi, ydot, q_index, qd_index, n_wheels, ranges, imu_site, starts, out):
    """The plant outputs at ``y`` into ``out``: a derivative evaluation, then the readings of its
    work (:func:`ssmm_core.kernels.readings.plant_readings`, compiled once and spliced in at
    link time, so ``ssmm build`` compiles it ahead: ``ssmm_core.kernels.ahead``)."""
    tree = kernels.tree_views(tf, ti)
    work = kernels.work_views(wf, wi, ti[0], ti[1])
    kernels.derivative(tree, terrain, y, tau, work, ydot)
    plant_readings(tree, work, y, ydot, q_index, qd_index, n_wheels, ranges, imu_site, starts, out)


def terrain_from_inputs(normal, offset) -> Terrain:
    """A flat terrain from the FMU's terrain inputs: a non-unit normal is normalised (with its
    offset, so the plane stays the same), a zero or non-finite one raises ValueError."""
    return Terrain.flat(normal, offset, normalise=True)


# -- the outputs' Jacobians (docs/linear-models.md, "C and D"; the FMU's directional derivatives) --

def output_jacobians(outputs: PlantOutputs, scale: float = 1.0, states: bool = True):
    """(C, D) of the plant outputs ``outputs.values()`` at its simulator's state y, held torques
    tau (``sim.packed.tau``, N m) and terrain: C = d out/d y (n_out, len(y); None unless
    ``states``), D = d out/d [tau, terrain inputs] (n_out, nj + 4; the terrain inputs
    :data:`TERRAIN_INPUTS`, the normal of length ``scale``: :func:`terrain_from_inputs`).

    Exact: closed form, and the core's exact A, B, :func:`plane_jacobians` and
    :func:`contact_force_jacobians`. The Integer output's rows are zero."""
    sim = outputs.sim
    model, y, tau = sim.model, sim.y.copy(), sim.packed.tau.copy()
    data = getattr(outputs, "_jacobian_data", None)
    if data is None:
        data = outputs._jacobian_data = Data(model)
    ydot_plane, force_plane, normal_plane = plane_jacobians(model, data, y, tau, sim.terrain, scale)
    A, B = data.A, data.B  # d ydot/d y, d ydot/d tau at (y, tau): plane_jacobians computed them
    slots = {}
    for o in outputs.table:
        slots.setdefault(o.group, o.slot)
    D = np.zeros((len(outputs.table), model.n_joints + 4))
    _force_rows(outputs, slots, D[:, model.n_joints:], force_plane, normal_plane, rq(y[0:4]))
    r = outputs._imu
    rows = slice(slots["imu_force"], slots["imu_force"] + 3)
    D[rows] = np.hstack([B[10:13] + np.cross(B[7:10].T, r).T,
                         ydot_plane[10:13] + np.cross(ydot_plane[7:10].T, r).T])  # v_dot + omega_dot x r
    if not states:
        return None, D
    return _state_jacobian(outputs, slots, A, y, tau, data), D


def _force_rows(outputs, slots, D, force_plane, normal_plane, E):
    """The contact outputs' rows of D's terrain columns: sums of the points' derivatives."""
    n_wheels = outputs._n_wheels
    for s, (c0, c1) in enumerate(outputs._ranges):
        dF, dN = force_plane[c0:c1].sum(axis=0), normal_plane[c0:c1].sum(axis=0)
        if s < n_wheels:
            i = slots["wheel_force"] + 3 * s
            D[i], D[i + 1:i + 3] = dN, (E @ dF)[:2]
        else:
            i = slots["base_force"] if s == n_wheels else slots["tip_force"]
            D[i:i + 3] = dF
    D[slots["contact"]] = normal_plane.sum(axis=0)


def _rotation_derivatives(p):
    """dE/dp_k (4, 3, 3) of E = rq(p): exact by polarization (E is a quadratic polynomial of
    p, so the central difference with a unit step is its derivative)."""
    return np.array([(rq(p + e) - rq(p - e)) / 2.0 for e in np.eye(4)])


def _rpy_rows(E, dE):
    """d(roll, pitch, yaw)/dp (3, 4) of the outputs kernel's roll-pitch-yaw of E."""
    roll = (E[2, 2] * dE[:, 1, 2] - E[1, 2] * dE[:, 2, 2]) / (E[1, 2] ** 2 + E[2, 2] ** 2)
    pitch = -dE[:, 0, 2] / math.sqrt(max(1.0 - E[0, 2] ** 2, 1e-300))
    yaw = (E[0, 0] * dE[:, 0, 1] - E[0, 1] * dE[:, 0, 0]) / (E[0, 0] ** 2 + E[0, 1] ** 2)
    return np.array([roll, pitch, yaw])


def _skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _state_jacobian(outputs, slots, A, y, tau, data):
    """C = d out/d y: closed form for the pose, velocity and joint outputs, the specific force from
    A, the contact outputs from the points' exact force derivatives (:func:`_force_state_rows`)."""
    C = np.zeros((len(outputs.table), len(y)))
    p, w, v = y[0:4], y[7:10], y[10:13]
    E, dE = rq(p), _rotation_derivatives(p)
    eye3 = np.eye(3)
    C[slots["quaternion"]:slots["quaternion"] + 4, 0:4] = np.eye(4)
    for group, col in (("position", 4), ("omega", 7), ("velocity", 10)):
        C[slots[group]:slots[group] + 3, col:col + 3] = eye3
    for group, vec, col in (("omega_world", w, 7), ("velocity_world", v, 10)):  # E^T w, E^T v
        C[slots[group]:slots[group] + 3, 0:4] = np.einsum("kba,b->ak", dE, vec)
        C[slots[group]:slots[group] + 3, col:col + 3] = E.T
    rpy = _rpy_rows(E, dE)
    C[slots["rpy"]:slots["rpy"] + 3, 0:4] = rpy
    C[slots["imu"], 9] = 1.0  # yaw rate: omega z
    C[slots["imu"] + 1:slots["imu"] + 3, 0:4] = rpy[:2]
    for n, (qi, qdi) in enumerate(zip(outputs._q, outputs._qd)):
        i = slots["wheel_joint"] + 2 * n if n < outputs._n_wheels else slots["arm_joint"] + 2 * (n - outputs._n_wheels)
        C[i, qi], C[i + 1, qdi] = 1.0, 1.0
    # specific force: v_dot + w x v + w_dot x r + w x (w x r) - E g
    r, g = outputs._imu, outputs.sim.model.gravity
    rows = slice(slots["imu_force"], slots["imu_force"] + 3)
    C[rows] = A[10:13] - _skew(r) @ A[7:10]
    C[rows, 7:10] += -_skew(v) + np.outer(w, r) + (w @ r) * eye3 - 2.0 * np.outer(r, w)
    C[rows, 10:13] += _skew(w)
    C[rows, 0:4] -= np.einsum("kab,b->ak", dE, g)
    _force_state_rows(outputs, slots, C, y, tau, data, E, dE)
    return C


def _force_state_rows(outputs, slots, C, y, tau, data, E, dE):
    """The contact outputs' rows of C: sums of the points' d F_j/d y and d N_j/d y
    (:func:`contact_force_jacobians`); a wheel's tangential force E f is in F1, so its
    quaternion columns add dE/dp_k f."""
    model = outputs.sim.model
    dF, dN = contact_force_jacobians(model, data, y, tau, outputs.sim.terrain)
    forces = data.work.cp_force  # at (y, tau): the call above evaluated them
    n_wheels = outputs._n_wheels
    for s, (c0, c1) in enumerate(outputs._ranges):
        dF_sum = dF[c0:c1].sum(axis=0)
        if s < n_wheels:
            i = slots["wheel_force"] + 3 * s
            f = forces[c0:c1].sum(axis=0)
            C[i] = dN[c0:c1].sum(axis=0)
            C[i + 1:i + 3] = (E @ dF_sum)[:2]
            C[i + 1:i + 3, 0:4] += np.einsum("kab,b->ak", dE, f)[:2]
        else:
            i = slots["base_force"] if s == n_wheels else slots["tip_force"]
            C[i:i + 3] = dF_sum
    C[slots["contact"]] = dN.sum(axis=0)
