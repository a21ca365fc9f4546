"""A URDF is a machine source: ``ssmm import-urdf FILE.urdf|FILE.xacro -o machine.toml``.

:func:`import_urdf` reads a URDF (a ``.xacro`` is expanded without ROS, by ``xacrodoc``; parsed
by ``yourdfpy``: the optional extra ``urdf``) and writes a machine file (docs/machines.md, "A
machine from a URDF") that :func:`ssmm_core.parsers.machine.load` accepts:

* **base**: the root link with every link fixed to it (fixed joints, recursively) merged into
  it: masses added, centres of mass averaged, inertia tensors moved to the common centre of
  mass by the parallel-axis theorem (:func:`ssmm_core.engine.inertia.combine`), all in the root link's
  frame, which is the machine's F1. The contact corners and ``size`` are the bounding box of
  the base's collision boxes. A link fixed to the base whose name holds ``imu`` is the IMU site;
* **wheels**: the continuous or revolute joints on the base whose child (with its fixed
  children) carries a cylinder (collision, else visual) about the joint's axis; radius and
  width from that cylinder, mass and inertia tensor from the inertials, side from the sign of y
  (negative: right), axles numbered front to rear by x, the order right side first, front to
  rear (the Cat's). A wheel's axis must be the base's y (either sign);
* **arm**: the remaining revolute/continuous joints, one serial chain from the base (``--arm
  JOINT`` picks the chain that starts at JOINT when there are several). The machine schema's
  arm (ssmm_core.engine.model): joint 1 at ``roty(joint_pitch) xlt(joint_position)``, joint k + 1 at
  ``xlt([lengths[k], 0, 0])`` of link k, each axis x, y or z of its frame; the chain must fit
  that (:class:`UrdfError` says where it does not). The last link's length is the x of a frame
  fixed to it on its x axis (a tool or tip link), else the far end of its collision geometry.
  When the URDF has no arm, ``--arm MACHINE`` (a shipped name or a machine file) appends that
  machine's ``[arm]`` (with its ``[initial] arm_angles`` and ``[arm_pid]``): the schema needs
  at least one arm joint;
* the tables a URDF cannot give (``[contact]``, ``[drivetrain]``, ``[arm_pid]``, ``[initial]``,
  wheel friction) are **scaled from a template machine** (``--template``, default ``cat262c``;
  the rules of :func:`scaled_tables`, the numbers written in the file's comments);
* the header cites the source: its file name, its git commit (``--commit``, or found when the
  file is in a git work tree), its sha256, a free citation (``--cite``) and the command.
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
import math
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from ..engine import inertia as _inertia

#: the suffixes stripped from a wheel joint's name to name the wheel ("front_right_wheel" -> "front_right")
WHEEL_SUFFIXES = ("_wheel_joint", "_wheel", "_joint")
#: how close (relative) two axes or two wheels' radii must be to count as the same
TOLERANCE = 1e-4
#: tables filled from the template
TEMPLATE_TABLES = ("contact", "drivetrain", "arm_pid", "initial")
#: drivetrain keys that scale with the wheel's spin inertia (the loop's time constants stay the template's)
_PER_INERTIA = ("speed_gain", "integral_gain", "chain_gain", "chain_stiffness", "wheel_inertia")


class UrdfError(ValueError):
    """A URDF that cannot be made into a machine file; the message says which link or joint."""


# ------------------------------------------------------------------------------ reading

def _need(module):
    try:
        return __import__(module)
    except ImportError:
        raise UrdfError(f"reading a URDF needs the package {module!r}: python -m pip install 'ssmm[urdf]'") from None


def expand(path, xacro_args=None, stub_missing=True) -> tuple:
    """(URDF text, stubbed packages) of a URDF or xacro file. A xacro is expanded by xacrodoc
    with ``xacro_args`` (name -> value: its ``<xacro:arg>``s); packages it includes that are
    not found (``$(find PKG)``) are, with ``stub_missing``, replaced by empty stubs: their
    macros are then undefined, so a part the file really uses still fails (xacro: unknown
    macro), while includes behind a false ``xacro:if`` expand to nothing."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    if not path.name.endswith(".xacro") and not re.search(r"xmlns:xacro|<xacro:", text):
        return text, ()
    _need("xacrodoc")
    from xacrodoc import XacroDoc, packages

    stubs, root = [], None
    try:
        return _expand(path, xacro_args, stub_missing, XacroDoc, packages, stubs, root_holder := [])
    finally:
        for folder in root_holder:
            shutil.rmtree(folder, ignore_errors=True)


def _expand(path, xacro_args, stub_missing, XacroDoc, packages, stubs, root_holder):
    root = None
    for _ in range(200):
        try:
            doc = XacroDoc.from_file(str(path), resolve_packages=False, subargs=dict(xacro_args or {}))
            return doc.to_urdf_string(), tuple(stubs)
        except Exception as exc:  # xacro wraps everything into XacroException
            message = str(exc)
            missing = re.search(r"Package not found: (\S+)", message)
            absent = re.search(r"No such file or directory: (\S+)", message)
            if stub_missing and missing:
                if root is None:
                    root = Path(tempfile.mkdtemp(prefix="ssmm-xacro-stubs-"))
                    root_holder.append(root)
                pkg = root / missing.group(1)
                pkg.mkdir(parents=True, exist_ok=True)
                (pkg / "package.xml").write_text(f"<package><name>{missing.group(1)}</name></package>")
                packages.look_in([str(root)], priority=0)
                stubs.append(missing.group(1))
                continue
            if stub_missing and absent and root and absent.group(1).startswith(str(root)):
                stub = Path(absent.group(1))
                stub.parent.mkdir(parents=True, exist_ok=True)
                stub.write_text('<robot xmlns:xacro="http://www.ros.org/wiki/xacro"/>', encoding="utf-8")
                continue
            raise UrdfError(f"{path.name}: xacro expansion failed: {message.splitlines()[0] if message else exc}") from None
    raise UrdfError(f"{path.name}: xacro expansion did not settle")


def parse(text):
    """The yourdfpy URDF of a URDF text (no meshes loaded)."""
    yourdfpy = _need("yourdfpy")
    try:
        return yourdfpy.URDF.load(io.StringIO(text), load_meshes=False, build_scene_graph=False,
                                  load_collision_meshes=False, build_collision_scene_graph=False)
    except Exception as exc:
        raise UrdfError(f"not a valid URDF: {exc}") from None


# ------------------------------------------------------------------------------ the tree

def _T(origin):
    return np.eye(4) if origin is None else np.asarray(origin, float)


@dataclasses.dataclass
class Body:
    """A rigid group: a link and the links fixed to it. mass (kg), com (m) and inertia (3x3
    about the com) in the group frame; ``links``: name -> 4x4 pose in the group frame."""

    link: str
    joint: object = None  # the movable joint whose child it is (None: the root)
    links: dict = dataclasses.field(default_factory=dict)
    mass: float = 0.0
    com: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((3, 3)))
    children: list = dataclasses.field(default_factory=list)  # movable joints out of the group


def _geometries(link, kinds=("collisions", "visuals")):
    for kind in kinds:
        items = getattr(link, kind) or []
        if items:
            return items
    return []


def root_link(robot) -> str:
    """The URDF's root link: the one no joint has as its child."""
    children = {j.child for j in robot.robot.joints}
    roots = [link.name for link in robot.robot.links if link.name not in children]
    if len(roots) != 1:
        raise UrdfError(f"a URDF is one tree with one root link, found {len(roots)}: {', '.join(roots)}")
    return roots[0]


def bodies(robot) -> dict:
    """The rigid groups of a URDF, keyed by their first link (the root's is :func:`root_link`)."""
    joints_of = {}
    for j in robot.robot.joints:
        joints_of.setdefault(j.parent, []).append(j)
    out = {}

    def grow(body, link, pose):
        body.links[link] = pose
        for j in joints_of.get(link, []):
            if j.type == "fixed":
                grow(body, j.child, pose @ _T(j.origin))
            elif j.type in ("revolute", "continuous", "prismatic", "floating", "planar"):
                body.children.append((j, pose))
                child = Body(j.child, j)
                out[j.child] = child
                grow(child, j.child, np.eye(4))
            else:
                raise UrdfError(f"joint {j.name}: unknown type {j.type!r}")

    name = root_link(robot)
    root = Body(name)
    out[name] = root
    grow(root, name, np.eye(4))
    for body in out.values():
        parts = []
        for name, pose in body.links.items():
            inertial = robot.link_map[name].inertial
            if inertial is None or not inertial.mass:
                continue
            T = pose @ _T(inertial.origin)
            R = T[:3, :3]
            parts.append((float(inertial.mass), T[:3, 3], R @ np.asarray(inertial.inertia, float) @ R.T))
        if parts:
            body.mass, body.com, body.inertia = _inertia.combine(parts)
    return out


@dataclasses.dataclass
class Wheel:
    name: str
    joint: str
    position: np.ndarray
    radius: float
    width: float
    mass: float
    inertia: np.ndarray  # about the centre, base-aligned axes
    flipped: bool  # the URDF's axis is -y: its angle is minus ours
    side: str = ""
    axle: int = 0


@dataclasses.dataclass
class ArmLink:
    joint: str
    axis: str
    length: float
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    origin: np.ndarray  # 4x4 in the parent body's frame
    radius: float | None = None


@dataclasses.dataclass
class Robot:
    """What a URDF gives a machine file."""

    name: str
    root: str
    base: Body
    wheels: list
    arm: list
    box: tuple | None  # (lo, hi) of the base's collision boxes, in F1
    imu: tuple | None  # (link name, position in F1)
    merged: tuple  # the links merged into the base


def _cylinder_on_axis(body: Body, robot, axis):
    """(radius, length) of a cylinder of the body (collision, else visual) about ``axis`` through
    the body frame's origin, or None."""
    for name, pose in body.links.items():
        for geom in _geometries(robot.link_map[name]):
            cyl = geom.geometry.cylinder if geom.geometry is not None else None
            if cyl is None:
                continue
            T = pose @ _T(geom.origin)
            along = T[:3, 2]
            if np.linalg.norm(np.cross(along, axis)) < TOLERANCE and \
                    np.linalg.norm(np.cross(T[:3, 3], axis)) < TOLERANCE * max(1.0, cyl.radius):
                return float(cyl.radius), float(cyl.length)
    return None


def _box_bounds(body: Body, robot):
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for name, pose in body.links.items():
        for geom in getattr(robot.link_map[name], "collisions", None) or []:
            box = geom.geometry.box if geom.geometry is not None else None
            if box is None:
                continue
            T = pose @ _T(geom.origin)
            half = np.asarray(box.size, float) / 2
            for corner in np.array(np.meshgrid(*[[-1, 1]] * 3)).T.reshape(-1, 3) * half:
                p = T[:3, :3] @ corner + T[:3, 3]
                lo, hi = np.minimum(lo, p), np.maximum(hi, p)
    return (lo, hi) if np.all(np.isfinite(lo)) else None


def _axis_letter(axis, where):
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis)
    for k, letter in enumerate("xyz"):
        if abs(axis[k] - 1) < 1e-12:
            return letter
    raise UrdfError(f"{where}: axis {axis.tolist()} is not x, y or z of its frame (the machine schema's arm axes)")


def _tip_length(body: Body, robot):
    """The x of a frame fixed to the body on its x axis, else the far end of its geometry along x."""
    on_axis = [pose[0, 3] for name, pose in body.links.items() if name != body.link
               and np.linalg.norm(pose[1:3, 3]) < 1e-9 and pose[0, 3] > 0]
    if on_axis:
        return float(max(on_axis))
    far = 0.0
    for name, pose in body.links.items():
        for geom in _geometries(robot.link_map[name]):
            g = geom.geometry
            if g is None:
                continue
            T = pose @ _T(geom.origin)
            if g.box is not None:
                half = np.abs(T[:3, :3]) @ (np.asarray(g.box.size, float) / 2)
                far = max(far, T[0, 3] + half[0])
            elif g.cylinder is not None:
                half = np.abs(T[:3, :3]) @ np.array([g.cylinder.radius, g.cylinder.radius, g.cylinder.length / 2])
                far = max(far, T[0, 3] + half[0])
    return far if far > 0 else None


def analyse(robot, arm_joint=None) -> Robot:
    """The machine's parts of a parsed URDF (module docstring); UrdfError where it does not fit."""
    groups = bodies(robot)
    root = root_link(robot)
    base = groups[root]
    if base.mass <= 0:
        raise UrdfError(f"the root link {root} and the links fixed to it have no mass")
    wheels, others = [], []
    for j, pose in base.children:
        child = groups[j.child]
        R = pose[:3, :3] @ _T(j.origin)[:3, :3]
        axis = np.asarray(j.axis if j.axis is not None else [1.0, 0.0, 0.0], float)
        axis = axis / np.linalg.norm(axis)
        cyl = _cylinder_on_axis(child, robot, axis) if j.type in ("continuous", "revolute") else None
        if cyl is None or child.children:
            others.append((j, pose))
            continue
        spin = R @ axis
        if abs(abs(spin[1]) - 1) > TOLERANCE:
            raise UrdfError(f"wheel joint {j.name}: its axis in {root} is {spin.round(6).tolist()}, "
                            "not y (the machine schema's wheels turn about the base's y)")
        if np.linalg.norm(child.com) > 1e-9 * max(1.0, cyl[0]):
            raise UrdfError(f"wheel {j.child}: its centre of mass {child.com.tolist()} is off its axle")
        if child.mass <= 0:
            raise UrdfError(f"wheel {j.child}: no mass")
        name = j.name
        for suffix in WHEEL_SUFFIXES:
            if name.endswith(suffix) and len(name) > len(suffix):
                name = name[: -len(suffix)]
                break
        wheels.append(Wheel(name, j.name, (pose @ _T(j.origin))[:3, 3], cyl[0], cyl[1], child.mass,
                            R @ child.inertia @ R.T, bool(spin[1] < 0)))
    if len(wheels) < 2:
        raise UrdfError(f"found {len(wheels)} wheel(s): a wheel is a continuous or revolute joint on "
                        f"{root} whose child link has a cylinder about the joint's axis")
    for w in wheels[1:]:
        if abs(w.radius - wheels[0].radius) > 1e-9 * w.radius or abs(w.width - wheels[0].width) > 1e-9 * w.width:
            raise UrdfError(f"wheel {w.name}: radius/width {w.radius}/{w.width} differ from {wheels[0].name}'s "
                            f"{wheels[0].radius}/{wheels[0].width}: the machine schema has one wheel size")
    xs = sorted({round(float(w.position[0]), 9) for w in wheels}, reverse=True)
    for w in wheels:
        w.side = "right" if w.position[1] < 0 else "left"
        w.axle = xs.index(round(float(w.position[0]), 9)) + 1
    wheels.sort(key=lambda w: (w.side != "right", w.axle, w.name))
    starts = [(j, pose) for j, pose in others if arm_joint in (None, j.name)]
    if arm_joint is not None and not starts:
        raise UrdfError(f"--arm {arm_joint}: no movable joint of that name on {root}: "
                        f"{', '.join(j.name for j, _ in others) or 'none'}")
    if len(starts) > 1:
        raise UrdfError("several arms start on the base: " + ", ".join(j.name for j, _ in starts) +
                        " (choose one with --arm JOINT)")
    arm = _arm_chain(starts[0], groups, robot) if starts else []
    chain = {link.joint for link in arm}
    left = [j.name for j, _ in others if j.name not in chain]
    for body in groups.values():
        if body is not base and body.joint is not None and body.joint.name not in chain | {w.joint for w in wheels}:
            left.append(body.joint.name)
    if left:
        raise UrdfError("movable joints that are neither wheels nor the arm (their masses would be lost): "
                        + ", ".join(sorted(set(left))))
    imu = next(((name, pose[:3, 3]) for name, pose in base.links.items() if "imu" in name.lower()), None)
    return Robot(robot.robot.name or "robot", root, base, wheels, arm, _box_bounds(base, robot),
                 imu, tuple(n for n in base.links if n != base.link))


def _arm_chain(start, groups, robot) -> list:
    links, (j, pose) = [], start
    while True:
        if j.type not in ("revolute", "continuous"):
            raise UrdfError(f"arm joint {j.name}: type {j.type!r}; the machine schema's arm joints are revolute")
        body = groups[j.child]
        T = pose @ _T(j.origin)
        link = ArmLink(j.name, _axis_letter(j.axis if j.axis is not None else [1, 0, 0], f"arm joint {j.name}"),
                       0.0, body.mass, body.com, body.inertia, T)
        if body.mass <= 0:
            raise UrdfError(f"arm link {j.child}: no mass")
        cyl = _cylinder_on_axis(body, robot, np.array([1.0, 0.0, 0.0]))
        link.radius = cyl[0] if cyl else None
        links.append(link)
        if len(body.children) > 1:
            raise UrdfError(f"arm link {j.child}: {len(body.children)} movable joints out of it; the arm is a serial chain")
        if not body.children:
            tip = _tip_length(body, robot)
            if not tip:
                raise UrdfError(f"arm link {j.child}: no tip (add a frame fixed to it on its x axis, or a collision "
                                "box or cylinder along x): the last length is the tip's contact point")
            link.length = tip
            break
        j, pose = body.children[0]
        T = pose @ _T(j.origin)
        if np.abs(T[:3, :3] - np.eye(3)).max() > 1e-12 or np.abs(T[1:3, 3]).max() > 1e-12 or T[0, 3] <= 0:
            raise UrdfError(f"arm joint {j.name}: origin {T[:3, 3].tolist()} with a rotation; the machine schema's "
                            "arm puts joint k + 1 at xlt([length_k, 0, 0]) of link k (no rotation)")
        link.length = float(T[0, 3])
    first = links[0].origin
    R = first[:3, :3]
    pitch = math.atan2(R[0, 2], R[0, 0])
    if np.abs(R - np.array([[math.cos(pitch), 0, math.sin(pitch)], [0, 1, 0],
                            [-math.sin(pitch), 0, math.cos(pitch)]])).max() > 1e-12:
        raise UrdfError(f"arm joint {links[0].joint}: its origin's rotation is not a pitch about y (the machine "
                        "schema's joint_pitch)")
    return links


# ------------------------------------------------------------------------------ the template

def _arm_inertia_about_joint1(arm: dict) -> tuple:
    """(J about joint 1's axis with the arm straight (kg m^2), gain-rule Kp = (L/2) M g / g) of an
    ``[arm]`` table: the arm's time scale is sqrt(J / Kp)."""
    from ..engine.model import cylinder_inertia

    e = np.eye(3)["xyz".index(arm["axes"][0])]
    J, x = 0.0, 0.0
    for k, (l, m) in enumerate(zip(arm["lengths"], arm["masses"])):
        com = np.asarray(arm["coms"][k] if "coms" in arm else [l / 2, 0.0, 0.0], float) + [x, 0.0, 0.0]
        Ic = _inertia.tensor(arm["inertias"][k]) if "inertias" in arm else cylinder_inertia(m, arm["radius"], l, 0)
        J += e @ Ic @ e + m * (com @ com - (com @ e) ** 2)
        x += l
    return J, sum(arm["lengths"]) / 2 * sum(arm["masses"])


def scaled_tables(template, total_mass, n_wheels, radius, spin_inertia, arm=None) -> tuple:
    """(tables, notes): ``[contact]``, ``[drivetrain]``, wheel friction and, for an arm of the
    URDF (``arm``: its [arm] table), ``[arm_pid]`` and the arm's friction, scaled from the
    template :class:`~ssmm_core.parsers.machine.Machine`:

    * contact: the tyres deflect by the template's fraction of their radius, K = K_t (W / W_t)
      (r_t / r)^e (W the mean static wheel load, e the law's exponent), the bounce has the
      template's damping ratio, D = D_t sqrt(K m / (K_t m_t)) (r_t / r)^((e - 1) / 2); Kt, Dt
      in the template's ratios to K; mu and the law the template's;
    * drivetrain: t_max per wheel in the template's ratio to wheel load x radius; the loop gains
      times J / J_t (the wheels' spin inertia: the loop's time constants stay the template's);
      the acceleration feedforward times (m r^2 / n + J) / (m_t r_t^2 / n_t + J_t) (the machine's
      inertia referred to a wheel); the rest (top speed, ramps, turn gain, acceleration limit,
      steps) the template's, as they are;
    * wheel viscous friction: c_t t_max r / (t_max_t r_t) (the same free-rolling top speed);
    * arm (when the URDF gives it): the PID's dead time in the template arm's ratio to its time
      scale sqrt(J / Kp), the torque limit in its ratio to Kp, the joint friction times J / J_t.
    """
    from ..engine import contact_laws

    tp = template.params
    g = float(np.linalg.norm(tp["gravity"]))
    m_t, n_t, r_t = template.mass, template.n_wheels, float(tp["wheels"]["radius"])
    W, W_t = total_mass * g / n_wheels, m_t * g / n_t
    J_t = _inertia.wheel_spin_inertia(tp["wheels"])
    law = contact_laws.law(tp["contact"].get("law", contact_laws.DEFAULT_LAW))
    e = law.exponent
    notes = {}
    contact = {k: v for k, v in tp["contact"].items() if not isinstance(v, dict)}
    src = tp["contact"].get(law.table, {}) if law.table else tp["contact"]
    K_t, D_t = float(src["K"]), float(src["D"])
    K = K_t * (W / W_t) * (r_t / radius) ** e
    D = D_t * math.sqrt(K * total_mass / (K_t * m_t)) * (r_t / radius) ** ((e - 1) / 2)
    consts = {"K": K, "D": D}
    if src.get("Kt"):
        consts["Kt"] = K * float(src["Kt"]) / K_t
    if src.get("Dt"):
        consts["Dt"] = consts.get("Kt", K) * float(src["Dt"]) / float(src.get("Kt") or K_t)
    if law.table:
        contact[law.table] = consts
    else:
        contact.update(consts)
    notes["contact"] = (f"K = K_t (W / W_t) (r_t / r)^{e:g} with the mean wheel load W = {W:.6g} N (template "
                        f"{W_t:.6g} N) and r = {radius:g} m (template {r_t:g}); D = D_t sqrt(K m / (K_t m_t)) "
                        f"(r_t / r)^{(e - 1) / 2:g} with m = {total_mass:.6g} kg (template {m_t:.6g}); Kt, Dt in the "
                        "template's ratios to K; mu, the law and the contact points the template's")
    drive = dict(tp["drivetrain"])
    ratio_t = W * radius / (W_t * r_t)
    if "t_max" in drive:
        drive["t_max"] = float(drive["t_max"]) * ratio_t
    for key in _PER_INERTIA:
        if key in drive:
            drive[key] = float(drive[key]) * spin_inertia / J_t
    if "acceleration_feedforward" in drive:  # the machine's inertia referred to a wheel
        drive["acceleration_feedforward"] = float(drive["acceleration_feedforward"]) * (
            total_mass * radius ** 2 / n_wheels + spin_inertia) / (m_t * r_t ** 2 / n_t + J_t)
    notes["drivetrain"] = (f"t_max x (W r) / (W_t r_t) = x {ratio_t:.6g}; {', '.join(k for k in _PER_INERTIA if k in drive)} "
                           f"x J / J_t = x {spin_inertia / J_t:.6g} (wheel spin inertia {spin_inertia:.6g} against "
                           f"{J_t:.6g} kg m^2); acceleration_feedforward x (m r^2 / n + J) / (m_t r_t^2 / n_t + J_t); "
                           "the rest (top_speed, ramps, turn_gain, acceleration_limit, approach_time, steps) the template's as they are: "
                           "check them against the machine's own figures")
    wheel_friction = float(tp["wheels"]["viscous_friction"]) * ratio_t
    out = {"contact": contact, "drivetrain": drive, "wheel_friction": wheel_friction}
    if arm is not None:
        J, Kp = _arm_inertia_about_joint1(arm)
        J_a, Kp_a = _arm_inertia_about_joint1(tp["arm"])
        pid = {}
        for key, value in tp.get("arm_pid", {}).items():
            value = value[0] if isinstance(value, list) else value
            if key == "dead_time":
                pid[key] = float(value) * math.sqrt((J / Kp) / (J_a / Kp_a))
            elif key == "torque_limit":
                pid[key] = float(value) * Kp / Kp_a
        out["arm_pid"], out["arm_friction"] = pid, float(tp["arm"]["viscous_friction"]) * J / J_a
        notes["arm_pid"] = (f"dead_time x sqrt((J / Kp) / (J_t / Kp_t)), torque_limit x Kp / Kp_t, the arm's friction "
                            f"x J / J_t: J = {J:.6g} kg m^2 about joint 1 (template {J_a:.6g}), Kp = (L / 2) M = "
                            f"{Kp:.6g} kg m (template {Kp_a:.6g})")
    return _rounded(out), notes


def _rounded(value, digits=6):
    """Scaled numbers to ``digits`` significant digits (they are estimates: 74400, not 74400.0013)."""
    if isinstance(value, dict):
        return {k: _rounded(v, digits) for k, v in value.items()}
    if isinstance(value, float):
        return float(f"{value:.{digits}g}")
    return value


# ------------------------------------------------------------------------------ writing

def _num(v) -> str:
    v = float(v)
    return "0.0" if v == 0 else repr(v)


def _vec(v) -> str:
    return "[" + ", ".join(_num(x) for x in v) + "]"


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if isinstance(v, int) else _num(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r}")


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _value(k)


def _table(name, values: dict, comments=None) -> list:
    lines = [f"[{name}]"]
    subtables = []
    for key, value in values.items():
        if isinstance(value, dict):
            subtables.append((key, value))
            continue
        note = (comments or {}).get(key)
        lines.append(f"{_key(key)} = {_value(value)}" + (f"  # {note}" if note else ""))
    for key, value in subtables:
        lines += ["", *_table(f"{name}.{key}", value)]
    return lines


def _wrap(text, width=96, prefix="# ") -> list:
    words, lines, line = text.split(), [], prefix
    for word in words:
        if len(line) + len(word) + 1 > width and line.strip() != prefix.strip():
            lines.append(line.rstrip())
            line = prefix
        line += word + " "
    if line.strip() != prefix.strip():
        lines.append(line.rstrip())
    return lines


def source_facts(path, commit=None) -> dict:
    """The file name, sha256 and git commit (``commit``, or that of the file's last change when
    it is in a clean git work tree) of a source file."""
    path = Path(path)
    facts = {"file": path.name, "sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "commit": commit}
    if commit is None:
        try:
            run = dict(cwd=path.parent, capture_output=True, text=True, timeout=20)
            rel = subprocess.run(["git", "ls-files", "--full-name", path.name], **run).stdout.strip()
            head = subprocess.run(["git", "rev-parse", "HEAD"], **run).stdout.strip()
            dirty = subprocess.run(["git", "status", "--porcelain", path.name], **run).stdout.strip()
            if rel and head:
                facts.update(file=rel, commit=head + (" (with local changes)" if dirty else ""))
        except (OSError, subprocess.SubprocessError):
            pass
    return facts


def machine_text(robot: Robot, *, source: dict, template="cat262c", arm_from=None, name=None,
                 base_com=None, cite=None, command=None, stubs=()) -> str:
    """The machine file (TOML text) of an analysed URDF (:func:`import_urdf`)."""
    from . import machine as machines

    tmpl = machines.load(template)
    tp = tmpl.params
    base, wheels = robot.base, robot.wheels
    com = np.asarray(base.com if base_com is None else base_com, float)
    r, width = wheels[0].radius, wheels[0].width
    same_wheel = all(np.allclose(w.inertia, wheels[0].inertia, rtol=0, atol=0) and w.mass == wheels[0].mass
                     for w in wheels)
    spin = float(np.mean([w.inertia[1, 1] for w in wheels]))
    if robot.arm:
        arm_src = None
        first = robot.arm[0]
        arm = {"joint_position": first.origin[:3, 3].tolist(),
               "joint_pitch": math.degrees(math.atan2(first.origin[0, 2], first.origin[0, 0])),
               "radius": first.radius or 0.1 * sum(l.length for l in robot.arm),
               "lengths": [l.length for l in robot.arm], "masses": [l.mass for l in robot.arm],
               "axes": [l.axis for l in robot.arm], "viscous_friction": 0.0,
               "inertias": [_inertia.six(l.inertia) for l in robot.arm], "coms": [l.com.tolist() for l in robot.arm]}
        angles, pid = [0.0] * len(robot.arm), None
    else:
        if arm_from is None:
            raise UrdfError("the URDF has no arm (no serial chain of revolute joints on the base besides the wheels) "
                            "and the machine schema needs one: --arm MACHINE appends a machine file's [arm]")
        arm_src = machines.load(arm_from)
        arm = dict(arm_src.params["arm"])
        angles = list(arm_src.params["initial"]["arm_angles"])
        pid = dict(arm_src.params.get("arm_pid", {}))
    arm_mass = float(sum(arm["masses"]))
    total = base.mass + sum(w.mass for w in wheels) + arm_mass
    scaled, notes = scaled_tables(tmpl, total, len(wheels), r, spin, arm if robot.arm else None)
    if robot.arm:
        arm["viscous_friction"] = scaled["arm_friction"]
        pid = scaled["arm_pid"]
    z_joint = float(np.mean([w.position[2] for w in wheels]))

    L = []
    L += [f"# {name or robot.name}: a machine file imported from a URDF by ssmm import-urdf (ssmm_core.parsers.urdf;",
          "# docs/machines.md, \"A machine from a URDF\"). Same schema, frames and units as cat262c.toml: SI,",
          "# angles in degrees in this file only.", "#", "# Source:"]
    if cite:
        L += _wrap(cite, prefix="#   ")
    L += [f"#   file {source['file']}" + (f", commit {source['commit']}" if source.get("commit") else ""),
          f"#   sha256 {source['sha256']}"]
    if source.get("expanded_sha256"):
        L += [f"#   expanded by xacrodoc to a URDF of sha256 {source['expanded_sha256']}"]
    if stubs:
        L += _wrap("xacro includes of packages not present, replaced by empty stubs (their parts are not in the "
                   f"machine; none is used by the expanded file): {', '.join(stubs)}", prefix="#   ")
    if command:
        L += _wrap(f"command: {command}", prefix="#   ")
    L += ["#", f"# F1 is the URDF's root link {robot.root}, x forward, y left, z up."]
    L += _wrap(f"From the URDF: [base] (the root link with the links fixed to it merged: "
               f"{', '.join(robot.merged) or 'none'}; masses, centres of mass and inertia tensors combined by the "
               "parallel-axis theorem), [wheels] geometry, positions, masses and inertia tensors"
               + (", [arm] (its joints, lengths, masses, centres of mass, inertia tensors)" if robot.arm else "")
               + (f", [imu] position ({robot.imu[0]})" if robot.imu else "") + ".")
    if arm_src is not None:
        L += _wrap(f"Not in the URDF: [arm], [initial] arm_angles and [arm_pid] are those of {arm_src.ref} "
                   f"({arm_src.name}), copied (--arm).")
    L += _wrap(f"Not in the URDF: [contact], [drivetrain], the wheels' viscous friction"
               + (", [arm_pid] and the arm's friction" if robot.arm else "")
               + f" are scaled from the template {tmpl.ref} ({tmpl.name}; --template), by the rules the tables' "
               "comments give; [initial] starts at rest with undeflected tyres on flat ground. They are not "
               "calibrated for this machine.")
    L += ["", f"name = {_value(name or robot.name)}", f"gravity = {_vec(tp['gravity'])}  # the template's", ""]

    lo, hi = (np.array([float(f"{v:.12g}") for v in b]) for b in robot.box) if robot.box is not None else (None, None)
    I = base.inertia
    if lo is None:  # no collision boxes: the box of the tensor's principal diagonal, about the centre of mass
        d = np.diag(I)
        size = np.sqrt(np.maximum(6.0 / base.mass * (d.sum() - 2 * d), 1e-12))
        lo, hi = com - size / 2, com + size / 2
    base_lines = [f"mass = {_num(base.mass)}  # kg",
                  f"com = {_vec(com)}  # m in F1" + ("" if base_com is None else
                                                    f": --base-com; the URDF's merged value is {_vec(base.com)}"),
                  f"inertia = {_vec(_inertia.six(I))}  # [ixx, iyy, izz, ixy, ixz, iyz] kg m^2 about com",
                  f"size = {_vec([float(f'{v:.12g}') for v in hi - lo])}  # m: the bounding box of the contact corners (drawing only)",
                  f"contact_x = {_vec([lo[0], hi[0]])}  # the bounding box of the base's collision boxes" if robot.box
                  else f"contact_x = {_vec([lo[0], hi[0]])}  # no collision boxes: the inertia-equivalent box",
                  f"contact_y = {_vec([lo[1], hi[1]])}", f"contact_z = {_vec([lo[2], hi[2]])}"]
    L += ["[base]", *base_lines, ""]

    L += ["[wheels]", f"radius = {_num(r)}  # m, the wheels' cylinder", f"width = {_num(width)}  # m"]
    if same_wheel:
        L += [f"mass = {_num(wheels[0].mass)}  # kg",
              f"inertia = {_vec(_inertia.six(wheels[0].inertia))}  # kg m^2 about the centre (iyy: the spin)"]
    else:
        L += [f"mass = {_vec([w.mass for w in wheels])}  # kg, one per wheel",
              "inertia = [  # kg m^2 about each centre, one per wheel",
              *[f"    {_vec(_inertia.six(w.inertia))}," for w in wheels], "]"]
    L += [f"names = {_value([w.name for w in wheels])}  # from the joints " + ", ".join(w.joint for w in wheels),
          "positions = [", *[f"    {_vec(w.position)}," for w in wheels], "]",
          f"sides = {_value([w.side for w in wheels])}  # from the sign of y",
          f"axles = {_value([w.axle for w in wheels])}  # 1 = front-most, from x",
          f"contact_layout = {_value(tp['wheels'].get('contact_layout', 'mid-plane'))}",
          f"viscous_friction = {_num(scaled['wheel_friction'])}  # N m s/rad: the template's x t_max r / (t_max_t r_t)"]
    flipped = [w.name for w in wheels if w.flipped]
    if flipped:
        L += _wrap(f"The URDF's axis of {', '.join(flipped)} is -y: their angle here is minus the URDF's.")
    L += [""]

    L += ["[arm]"]
    if arm_src is not None:
        L += [f"# {arm_src.name}'s arm ({arm_src.ref}), copied"]
    for key, value in arm.items():
        if key in ("inertias", "coms"):
            L += [f"{key} = [", *[f"    {_vec(v)}," for v in value], "]"]
        else:
            L += [f"{key} = {_value(value)}"]
    L += [""]

    if pid:
        L += [*_table("arm_pid", pid), *(_wrap(notes["arm_pid"]) if robot.arm else
                                        [f"# {arm_src.name}'s, copied with its arm"]), ""]
    imu = robot.imu[1] if robot.imu else np.zeros(3)
    L += ["[imu]", 'body = "base"', f"position = {_vec(imu)}  # m in F1" +
          (f": {robot.imu[0]}" if robot.imu else ": the F1 origin (no imu link)"), ""]
    L += [*_wrap("Scaled from the template: " + notes["contact"]), *_table("contact", scaled["contact"]), ""]
    init = tp["initial"]
    L += ["[initial]", f"start = {_value(init.get('start', 'equilibrium'))}",
          f"base_position = {_vec([0.0, 0.0, r - z_joint])}  # m: tyres touching flat ground (radius - wheel joint z)",
          "base_rpy = [0.0, 0.0, 0.0]  # deg", f"arm_angles = {_vec(angles)}  # deg", ""]
    L += [*_wrap("Scaled from the template: " + notes["drivetrain"]), *_table("drivetrain", scaled["drivetrain"]), ""]
    return "\n".join(L)


def import_urdf(path, out=None, *, arm=None, template="cat262c", name=None, base_com=None, cite=None,
                commit=None, xacro_args=None, command=None) -> tuple:
    """Read a URDF or xacro file and write its machine file to ``out`` (None: only return it).

    arm: a URDF joint (the first of the arm's chain) or, when the URDF has no arm, a machine (a
    shipped name or a file) whose [arm] is appended; template: the machine the tables a URDF
    cannot give are scaled from; base_com: replaces the base's merged centre of mass (a
    correction of the source, said so in the file); cite, commit: the source's citation and git
    commit for the header. Returns (text, Machine): the text is checked by
    :func:`ssmm_core.parsers.machine.from_text` before it is written."""
    from . import machine as machines

    path = Path(path)
    text, stubs = expand(path, xacro_args)
    robot = parse(text)
    arm_joint = arm if arm and any(j.name == arm for j in robot.robot.joints) else None
    parts = analyse(robot, arm_joint)
    source = source_facts(path, commit)
    if text != path.read_text(encoding="utf-8"):
        source["expanded_sha256"] = hashlib.sha256(text.encode()).hexdigest()
    toml = machine_text(parts, source=source, template=template, arm_from=None if arm_joint else arm, name=name,
                        base_com=base_com, cite=cite, command=command, stubs=stubs)
    try:
        checked = machines.from_text(toml, out or "<imported>")
    except machines.MachineError as exc:
        raise UrdfError(f"the imported machine file is not valid: {exc}") from None
    if out is not None:
        Path(out).write_text(toml, encoding="utf-8")
        checked = machines.load(out)
    return toml, checked
