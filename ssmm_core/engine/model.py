"""Kinematic-tree model of a skid-steer mobile manipulator (thesis ch. 2.2, table 2.5).

A :class:`Model` is data, built once and never mutated while simulating (the Model/Data split
of Pinocchio): parent array, joint types, joint-location transforms ``Xtree``, spatial
inertias, contact point sets, joint friction and contact parameters.

Body numbering is 0-based: body 0 is the floating base (thesis body 1), bodies 1-4 the wheels
front-right, rear-right, front-left, rear-left (thesis bodies 2-5), then the arm links (thesis
body 6 on). ``parent[i]`` is the 0-based parent of body i, ``-1`` for the base (thesis λ(i) - 1).
Joint j (j = 0 .. n_joints-1) is the joint of body j + 1.
"""
from __future__ import annotations

import dataclasses
import sys
import tomllib
from importlib import resources
from pathlib import Path
from types import MappingProxyType

import numpy as np

from . import checks, contact_laws, inertia as _inertia, spatial

#: joint type names accepted in ``Model.joint_type`` for non-base bodies -> (kind, axis)
JOINT_TYPES = {
    "Rx": (0, 0), "Ry": (0, 1), "Rz": (0, 2),
    "Px": (1, 0), "Py": (1, 1), "Pz": (1, 2),
}


@dataclasses.dataclass(frozen=True)
class ContactParams:
    """Compliant-ground constants (thesis §2.3.1, eq. 2.9 and 2.12) of the contact law ``law``
    (:data:`~ssmm_core.engine.contact_laws.LAWS`; default the thesis's, ``hunt_crossley``).

    K: normal stiffness; D: normal damping; Kt, Dt: tangential stiffness and damping (default K
    and D, as spatial_v2), in the law's units (hunt_crossley: N/m^1.5 and N s/m^1.5;
    kelvin_voigt: N/m and N s/m); mu: Coulomb friction (-).
    """

    K: float = 1.0e6
    D: float = 1000.0
    mu: float = 0.8
    Kt: float | None = None
    Dt: float | None = None
    law: str = contact_laws.DEFAULT_LAW

    def __post_init__(self):
        contact_laws.law(self.law)
        for name in ("K", "D", "mu", "Kt", "Dt"):
            value = getattr(self, name)
            if value is None:
                continue
            _check_finite(name, value)
            if value < 0 or (value == 0 and name != "mu"):
                kind = "non-negative" if name == "mu" else "positive"
                raise ValueError(f"contact parameter {name} must be {kind}, got {value!r}")
        object.__setattr__(self, "Kt", self.K if self.Kt is None else float(self.Kt))
        object.__setattr__(self, "Dt", self.D if self.Dt is None else float(self.Dt))


@dataclasses.dataclass(frozen=True, eq=False)
class Model:
    """A kinematic tree with a floating base and contact points, of NB bodies (NB - 1 joints)
    and NC contact points: built by :func:`ssmm_core.load_machine`, validated, never changed
    (its arrays are read-only; :meth:`replace` makes another).

    Attributes
    ----------
    name : str
        The machine's name.
    body_names : tuple of str, length NB
        The bodies' names, base first.
    parent : ndarray of int, shape (NB,)
        Each body's 0-based parent body, -1 for the base.
    joint_type : tuple of str, length NB
        ``"floating"`` for body 0, one of ``JOINT_TYPES`` otherwise.
    Xtree : ndarray, shape (NB, 6, 6)
        Joint-location Plücker transforms X_T(i) from the parent's to the joint's frame.
    inertia : ndarray, shape (NB, 6, 6)
        Spatial inertias in body coordinates (kg, kg m, kg m^2).
    gravity : ndarray, shape (3,)
        Gravitational acceleration in F0 (m/s^2).
    joint_friction : ndarray, shape (NB - 1,)
        Viscous friction c of eq. 3.1 per joint (N m s/rad, or N s/m for a prismatic joint).
    contact_body : ndarray of int, shape (NC,)
        The body of each contact point.
    contact_points : ndarray, shape (NC, 3)
        Contact point positions in their body's coordinates (m).
    contact_sets : mapping
        Contact set name (``"base"``, ``"wheel[1]"``, ...) -> index array into the contact points.
    contact : ContactParams
        The contact law and its constants.
    wheel_bodies : tuple of int
        Body indices of the wheels, in joint order.
    wheel_radius : float
        The wheels' radius (m).
    arm_bodies : tuple of int
        Body indices of the arm links.
    x0 : ndarray, shape (13,)
        Default initial base state (docs/conventions.md, "State layout").
    q0 : ndarray, shape (NB - 1,)
        Default initial joint positions (rad, or m for a prismatic joint).
    """

    name: str
    body_names: tuple
    parent: np.ndarray
    joint_type: tuple
    Xtree: np.ndarray
    inertia: np.ndarray
    gravity: np.ndarray
    joint_friction: np.ndarray
    contact_body: np.ndarray
    contact_points: np.ndarray
    contact_sets: MappingProxyType
    contact: ContactParams
    wheel_bodies: tuple = ()
    wheel_radius: float = 0.0
    arm_bodies: tuple = ()
    x0: np.ndarray = None
    q0: np.ndarray = None

    def __post_init__(self):
        _validate(self)
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, np.ndarray):
                value.setflags(write=False)

    @property
    def n_bodies(self) -> int:
        """int: NB, the number of bodies (the base included)."""
        return len(self.parent)

    @property
    def n_joints(self) -> int:
        """int: NB - 1, the number of joints (wheels, then arm)."""
        return len(self.parent) - 1

    @property
    def n_contact_points(self) -> int:
        """int: NC, the number of contact points (of every body)."""
        return len(self.contact_body)

    @property
    def total_mass(self) -> float:
        """float: the summed mass of every body (kg)."""
        return float(sum(I[3, 3] for I in self.inertia))

    def replace(self, **changes) -> "Model":
        """A new validated model with some fields changed (the model itself is immutable).

        Parameters
        ----------
        **changes
            Field name -> new value (the attributes above); ValueError if the result is not a
            valid model.

        Returns
        -------
        Model
            The new model.
        """
        return dataclasses.replace(self, **changes)


def _check_finite(name, value):
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        what = repr(value) if arr.size <= 3 else f"{np.count_nonzero(~np.isfinite(arr))} of its {arr.size} values are not"
        raise ValueError(f"{name} must be finite, got {what}")


def _validate(m: Model):
    nb = len(m.parent)
    if nb < 1:
        raise ValueError("a model needs at least the floating base")
    if m.joint_type[0] != "floating" or m.parent[0] != -1:
        raise ValueError("body 0 must be the floating base with parent -1")
    for i in range(1, nb):
        if not 0 <= m.parent[i] < i:
            raise ValueError(
                f"parent[{i}] = {m.parent[i]}: parents must be numbered before their children")
        if m.joint_type[i] not in JOINT_TYPES:
            raise ValueError(f"joint_type[{i}] = {m.joint_type[i]!r}: expected one of {sorted(JOINT_TYPES)}")
    shapes = {"Xtree": (nb, 6, 6), "inertia": (nb, 6, 6), "gravity": (3,),
              "joint_friction": (nb - 1,), "contact_points": (len(m.contact_body), 3)}
    for name, shape in shapes.items():
        value = getattr(m, name)
        if value.shape != shape:
            raise ValueError(f"{name} has shape {value.shape}, expected {shape}")
        _check_finite(name, value)
    for i in range(nb):
        I = m.inertia[i]
        if not np.allclose(I, I.T, atol=1e-9 * max(1.0, np.abs(I).max())):
            raise ValueError(f"inertia of body {i} ({m.body_names[i]}) is not symmetric")
        if I[3, 3] <= 0:
            raise ValueError(f"mass of body {i} ({m.body_names[i]}) must be positive, got {I[3, 3]!r}")
        if np.linalg.eigvalsh(I).min() <= 0:
            raise ValueError(f"inertia of body {i} ({m.body_names[i]}) is not positive definite")
        E = m.Xtree[i, :3, :3]
        if not np.allclose(E @ E.T, np.eye(3), atol=1e-9):
            raise ValueError(f"Xtree[{i}] does not hold a rotation")
    if np.any(m.joint_friction < 0):
        j = int(np.argmin(m.joint_friction))
        raise ValueError(f"joint_friction[{j}] = {m.joint_friction[j]!r} must be >= 0")
    if len(m.contact_body) and (m.contact_body.min() < 0 or m.contact_body.max() >= nb):
        raise ValueError("contact_body refers to a body that does not exist")
    if m.x0 is not None and m.x0.shape != (13,):
        raise ValueError(f"x0 has shape {m.x0.shape}, expected (13,)")
    if m.q0 is not None and m.q0.shape != (nb - 1,):
        raise ValueError(f"q0 has shape {m.q0.shape}, expected ({nb - 1},)")


# --------------------------------------------------------------------------- machine builders

def load_parameters(path=None) -> dict:
    """The parameter dictionary of a machine file (TOML); default: the shipped Cat 262C file.
    Not validated, not cached: :func:`ssmm_core.parsers.machine.load` is the machine's loader."""
    sys.audit("ssmm.machine.parse", __name__, str(path or "data/cat262c.toml"))  # counted by tests
    if path is None:
        text = resources.files(__package__.rpartition(".")[0]).joinpath("data/cat262c.toml").read_text(encoding="utf-8")
    else:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    return tomllib.loads(text)


def cylinder_inertia(mass, radius, length, axis):
    """Rotational inertia (kg m^2) of a solid cylinder about its centre, symmetry axis ``axis``."""
    I = np.full(3, mass * (3 * radius**2 + length**2) / 12.0)
    I[axis] = mass * radius**2 / 2.0
    return np.diag(I)


#: where the rim contact points lie across the tyre: layout name -> y in the wheel frame as a
#: fraction of the wheel width (data/cat262c.toml explains the choice)
CONTACT_LAYOUTS = {"mid-plane": 0.0, "thesis-script": 0.5}


def rim_offset(layout: str, width: float) -> float:
    """y (m) of the rim contact points in the wheel frame for a contact layout; ValueError
    listing the layouts for an unknown name."""
    if layout not in CONTACT_LAYOUTS:
        raise ValueError(f"contact_layout must be one of {', '.join(map(repr, CONTACT_LAYOUTS))}, got {layout!r}")
    return CONTACT_LAYOUTS[layout] * width


#: contact points per wheel rim when a machine file does not say (``[contact] contact_points_per_wheel``)
DEFAULT_CONTACT_POINTS = 32


def from_parameters(params: dict, n_contact_points=None, load_mass=0.0, *,
                    contact=None, wheel_friction=None, arm_friction=None, contact_layout=None) -> Model:
    """Build a machine from a parameter dictionary (the layout of ``data/cat262c.toml``).

    n_contact_points: N_cp on each wheel rim (>= 3; default from the file).
    load_mass: bucket load (kg) as a point mass at the arm tip, inertia included.
    contact: ContactParams overriding the file; wheel_friction, arm_friction (N m s/rad).
    contact_layout: "mid-plane" or "thesis-script" (:data:`CONTACT_LAYOUTS`; None: the file's).
    """
    base, wheels, arm, cpar, init = (params[k] for k in ("base", "wheels", "arm", "contact", "initial"))
    ncp = cpar.get("contact_points_per_wheel", DEFAULT_CONTACT_POINTS) if n_contact_points is None else n_contact_points
    if int(ncp) != ncp or ncp < 3:
        raise ValueError(f"n_contact_points must be an integer >= 3, got {ncp!r}")
    ncp = int(ncp)
    _check_finite("load_mass", load_mass)
    if load_mass < 0:
        raise ValueError(f"load_mass must be >= 0, got {load_mass!r}")

    names, parent, jtype, Xtree, inertia = ["base"], [-1], ["floating"], [np.eye(6)], []
    a, b, c = base["size"]
    m1 = checks.positive("base.mass", base["mass"])
    if "inertia" in base:  # the full tensor about the centre of mass (ssmm_core.engine.inertia)
        inertia.append(spatial.mcI(m1, base["com"], _inertia.tensor(base["inertia"])))
    else:
        inertia.append(spatial.mcI(m1, base["com"], m1 * np.diag([b*b + c*c, a*a + c*c, a*a + b*b]) / 12.0))

    R = checks.positive("wheels.radius", wheels["radius"])
    w = checks.positive("wheels.width", wheels["width"])
    given = "mass" in wheels or "inertia" in wheels  # [wheels] mass / inertia (ssmm_core.engine.inertia)
    if not given:
        mw = np.pi * R**2 * w * checks.positive("wheels.density", wheels["density"])
    for k, (wname, pos) in enumerate(zip(wheels["names"], wheels["positions"])):
        names.append(f"wheel_{wname}")
        parent.append(0)
        jtype.append("Ry")
        Xtree.append(spatial.xlt(pos))
        if given:
            mw = checks.positive(f"wheels.mass[{k}]", _inertia.wheel_masses(wheels)[k])
            Iw = _inertia.wheel_tensor(wheels, k, mw, lambda m: cylinder_inertia(m, R, w, axis=1))
            inertia.append(spatial.mcI(mw, np.zeros(3), Iw))
        else:
            inertia.append(spatial.mcI(mw, np.zeros(3), cylinder_inertia(mw, R, w, axis=1)))

    sigma = checks.positive("arm.radius", arm["radius"])
    lengths, masses, axes = arm["lengths"], arm["masses"], arm["axes"]
    if not len(lengths) == len(masses) == len(axes) == len(init["arm_angles"]):
        raise ValueError("arm.lengths, arm.masses, arm.axes and initial.arm_angles must have one entry per link")
    for k, (l, m, ax) in enumerate(zip(lengths, masses, axes)):
        l, m = checks.positive(f"arm.lengths[{k}]", l), checks.positive(f"arm.masses[{k}]", m)
        names.append(f"arm_link{k + 1}")
        parent.append(0 if k == 0 else len(parent) - 1)
        jtype.append("R" + ax)
        if k == 0:
            Xtree.append(spatial.roty(np.radians(arm["joint_pitch"])) @ spatial.xlt(arm["joint_position"]))
        else:
            Xtree.append(spatial.xlt([lengths[k - 1], 0.0, 0.0]))
        com = arm["coms"][k] if "coms" in arm else [l / 2, 0.0, 0.0]  # [arm] coms / inertias
        Ic = _inertia.tensor(arm["inertias"][k]) if "inertias" in arm else cylinder_inertia(m, sigma, l, axis=0)
        I = spatial.mcI(m, com, Ic)
        if k == len(lengths) - 1 and load_mass > 0:
            I = I + spatial.mcI(load_mass, [l, 0.0, 0.0], np.zeros((3, 3)))
        inertia.append(I)

    n_wheels, nb = len(wheels["positions"]), len(parent)
    cp_body, cp_pts, sets = [], [], {}

    def add_set(set_name, body, pts):
        start = len(cp_body)
        cp_body.extend([body] * len(pts))
        cp_pts.extend(pts)
        sets[set_name] = np.arange(start, len(cp_body))

    add_set("base", 0, [[x, y, z] for z in base["contact_z"] for y in base["contact_y"] for x in base["contact_x"]])
    ang = np.arange(ncp) * 2 * np.pi / ncp
    layout = wheels.get("contact_layout", "mid-plane") if contact_layout is None else contact_layout
    rim = np.column_stack([R * np.sin(ang), np.full(ncp, rim_offset(layout, w)), R * np.cos(ang)])
    for k in range(n_wheels):
        add_set(f"wheel[{k + 1}]", 1 + k, np.vstack([rim, np.zeros((1, 3))]))
    add_set("arm_tip", nb - 1, [[lengths[-1], 0.0, 0.0]])

    wf = wheels["viscous_friction"] if wheel_friction is None else wheel_friction
    af = arm["viscous_friction"] if arm_friction is None else arm_friction
    friction = np.array([wf] * n_wheels + [af] * len(lengths), dtype=float)

    rpy = np.radians(init["base_rpy"])
    p = _quat_from_rpy(rpy)
    x0 = np.concatenate([p, init["base_position"], np.zeros(6)])
    q0 = np.concatenate([np.zeros(n_wheels), np.radians(init["arm_angles"])])

    if contact is None:
        contact = contact_from_table(cpar)
    # every Model build, with its resolved options (tests count them: sys.addaudithook)
    sys.audit("ssmm.model.build", __name__, params.get("name", "machine"),
              (ncp, float(load_mass), contact, float(wf), float(af), layout))
    return Model(
        name=params.get("name", "machine"),
        body_names=tuple(names), parent=np.array(parent, dtype=np.int64), joint_type=tuple(jtype),
        Xtree=np.array(Xtree), inertia=np.array(inertia), gravity=np.array(params["gravity"], dtype=float),
        joint_friction=friction, contact_body=np.array(cp_body, dtype=np.int64),
        contact_points=np.array(cp_pts, dtype=float).reshape(-1, 3),
        contact_sets=MappingProxyType(sets), contact=contact,
        wheel_bodies=tuple(range(1, 1 + n_wheels)), wheel_radius=R,
        arm_bodies=tuple(range(1 + n_wheels, nb)), x0=x0, q0=q0,
    )


def law_constants(cpar: dict, law: contact_laws.ContactLaw) -> dict:
    """Key -> value of the constants of ``law`` in a machine file's ``[contact]`` table (its
    sub-table ``[contact.NAME]`` for a law with one), the law's defaults for those missing."""
    table = cpar.get(law.table, {}) if law.table else cpar
    return {c.key: table.get(c.key, c.default) for c in law.constants}


def contact_from_table(cpar: dict, law: str | None = None, **given) -> ContactParams:
    """The ContactParams of a machine file's ``[contact]`` table: the law ``law`` (None: the
    table's ``law``, else the thesis's), ``mu`` and the law's constants (:func:`law_constants`),
    those of ``given`` (K=..., mu=...; None: not given) replacing the table's. A tangential
    constant of 0 means "equal to the normal one"."""
    spec = contact_laws.law(law or cpar.get("law", contact_laws.DEFAULT_LAW))
    values = {"mu": cpar["mu"], **law_constants(cpar, spec)}
    values.update((k, v) for k, v in given.items() if v is not None)
    return ContactParams(values["K"], values["D"], values["mu"], values["Kt"] or None, values["Dt"] or None,
                         spec.name)


def _quat_from_rpy(rpy):
    """Quaternion (scalar first, world-to-body E = rq(p)) of z-y-x roll, pitch, yaw (rad)."""
    r, p, y = rpy
    qz = spatial.quat_from_axis_angle([0, 0, 1], y)
    qy = spatial.quat_from_axis_angle([0, 1, 0], p)
    qx = spatial.quat_from_axis_angle([1, 0, 0], r)
    return _quat_mul(_quat_mul(qz, qy), qx)


def _quat_mul(a, b):
    a0, av, b0, bv = a[0], a[1:], b[0], b[1:]
    return np.concatenate([[a0 * b0 - av @ bv], a0 * bv + b0 * av + np.cross(av, bv)])


def cat262c(n_contact_points=None, load_mass=0.0, **overrides) -> Model:
    """The Cat 262C of thesis table 3.1 / appendix A.3 (parameters in ``data/cat262c.toml``).

    n_contact_points: contact points on each wheel rim (32, 64, 128 ...), plus one at the centre
    (None: the file's, 32).
    load_mass: bucket load (kg) at the arm tip (the thesis's loaded case is 400 kg).
    overrides: ``contact=ContactParams(...)``, ``wheel_friction=``, ``arm_friction=`` (N m s/rad),
    ``contact_layout="thesis-script"`` (the appendix script's rim points at y = +w/2).
    """
    return from_parameters(load_parameters(), n_contact_points, load_mass, **overrides)


def three_link_arm_machine(n_contact_points=None, load_mass=0.0, **overrides) -> Model:
    """The Cat 262C base with its 3.3 m arm split into three revolute-y links (table 2.5's N-DOF
    arm): shows that nothing in the core assumes a one-link arm."""
    return from_parameters(three_link_arm_parameters(), n_contact_points, load_mass, **overrides)


def three_link_arm_parameters() -> dict:
    """The parameter dictionary of :func:`three_link_arm_machine`."""
    params = load_parameters()
    arm = dict(params["arm"])
    arm.update(lengths=[1.5, 1.1, 0.7], masses=[470.0, 345.0, 219.0], axes=["y", "y", "y"])
    params = dict(params, arm=arm, initial=dict(params["initial"], arm_angles=[-30.0, 10.0, 5.0]))
    params["name"] = "Cat 262C base, 3-link arm"
    return params

