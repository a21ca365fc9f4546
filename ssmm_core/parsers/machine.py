"""A machine file is the whole machine: the one interface object everything above the core reads.

A machine is one TOML file (``data/<name>.toml`` for the shipped ones, or any path; the layout of
``data/cat262c.toml``, docs/machines.md): body tree, wheels with their side and axle, the arm's
joints, contact, the drivetrain (one motor per side), the arm PID, the IMU site. :func:`load`
reads and validates it (:class:`MachineError` naming ``file:line``) and returns a
:class:`Machine`: the built :class:`~ssmm_core.engine.model.Model` and everything derived from it that
the FMUs' model descriptions, the system wiring, the SSP, the FMU-free run, the results.csv
header, the plots, the report and the animation need:

* the wheels (names, sides, axles) and the arm joints;
* the state layout (:meth:`Machine.state_layout`);
* the IMU site of the plant's ``imu.*`` outputs (:attr:`Machine.imu_position`, on the base);
* the ports of each FMU (:class:`~ssmm_core.components.ports.Port`: name, causality, unit,
  description, feedthrough, range) and its parameters with their defaults from the file
  (:meth:`Machine.plant_ports`, :meth:`Machine.drivetrain_ports`, :meth:`Machine.pid_ports`:
  the declarations of the components, ``plant.ports``, ``drivetrain.ports``, ``arm_pid.ports``,
  evaluated for the machine);
* the system: components, connections and system inputs (:meth:`Machine.components`,
  :meth:`Machine.connections`, :meth:`Machine.system_inputs`) and the results.csv columns
  (:meth:`Machine.csv_columns`).

No FMI here: the FMU scripts (``fmu_src``) and the harness turn these into variables. The
wheels are ``wheel[k]`` (k = 1 .. n, the file's order), the arm joints ``arm[j]``; the PID of arm
joint 1 is the component ``pid``, that of joint j > 1 ``pid<j>`` (it holds the joint at its
initial angle: the scenarios give one arm reference).
"""
from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import re
import sys
import tomllib
from pathlib import Path

import numpy as np

from ..components import arm_pid, drivetrain, plant, ports as _ports
from ..engine import contact_laws, inertia, spatial
from ..engine.model import CONTACT_LAYOUTS, DEFAULT_CONTACT_POINTS, Model, contact_from_table, from_parameters
from ..engine.simulator import DEFAULT_INTEGRATOR, StateLayout

#: the folder of the shipped machine files
DATA = Path(__file__).resolve().parents[1] / "data"
#: the machine used when none is named
DEFAULT = "cat262c"
#: where a built FMU records the machine file it was built from (in its resources folder)
RESOURCE_NAME = "ssmm_machine.toml"
#: the plant's terrain inputs and their start values (declared with the plant)
TERRAIN_INPUTS = plant.TERRAIN_INPUTS
#: the drivetrain's joystick inputs (unit 1): name -> description (declared with the drivetrain)
JOYSTICK = drivetrain.JOYSTICK
#: one FMU variable (the components declare theirs: ``ssmm_core.components.ports``)
Port = _ports.Port


class MachineError(ValueError):
    """A machine file that cannot be used; the message names the file and line."""


# --------------------------------------------------------------------------- finding files

def shipped() -> dict:
    """The shipped machine files: name (file stem) -> path, sorted by name."""
    return {p.stem: p for p in sorted(DATA.glob("*.toml"))}


def resolve(machine=None) -> Path:
    """The file of ``machine``: None (the default), a shipped name, or a path to a TOML file;
    MachineError listing the shipped names for anything else."""
    if machine is None or machine == "":
        machine = DEFAULT
    if isinstance(machine, Machine):
        return machine.path
    text = str(machine)
    names = shipped()
    if text in names:
        return names[text]
    path = Path(text).expanduser()
    if path.is_file():
        return path.resolve()
    if text.endswith(".toml") or "/" in text or "\\" in text:
        raise MachineError(f"no machine file {text}")
    raise MachineError(f"unknown machine {text!r}; shipped: {', '.join(names)} (or a path to a TOML file)")


def load(machine=None) -> "Machine":
    """The :class:`Machine` of ``machine`` (see :func:`resolve`), validated; one per file and
    content in a process (the file's text is read each time: an edited file is parsed again)."""
    if isinstance(machine, Machine):
        return machine
    path = resolve(machine)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise MachineError(f"{path}: cannot read the machine file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise MachineError(f"{path}: not a text file (UTF-8): byte {exc.start} is 0x{exc.object[exc.start]:02x}") from None
    return _load(str(path), text)


def load_machine(name_or_path=None, **options) -> Model:
    """The Model of a machine file, checked when it is loaded (:func:`load`).

    Parameters
    ----------
    name_or_path : str or path-like, optional
        A shipped machine's name (``"cat262c"``: ``ssmm_core/data/cat262c.toml``; ``ssmm
        machines`` lists them) or the path of a TOML file of that layout (docs/machines.md);
        None: the default, the Cat 262C.
    **options
        Those of :meth:`Machine.build`: ``n_contact_points`` (per wheel rim; default the
        file's), ``load_mass`` (kg at the arm tip), and the model overrides.

    Returns
    -------
    Model
        The machine's model, built once per file and set of options in a process and shared
        (a Model is never changed).

    Raises
    ------
    MachineError
        A file that is missing, malformed or describes a machine that cannot stand, in one
        line naming the file, the line and the key (a ValueError).
    """
    return load(name_or_path).build(**options)


def from_text(text: str, path="<machine>") -> "Machine":
    """The :class:`Machine` of a machine file's text (errors name ``path``)."""
    return _load(str(path), text)


def from_dict(params: dict, path="<machine>") -> "Machine":
    """The :class:`Machine` of a parameter dictionary (a machine file's tables; errors name
    ``path``, without lines). Not cached: each call compiles the machine again."""
    return Machine(key=Path(path).stem, path=Path(path), text="", compiled=_compile(str(path), "", params))


@functools.lru_cache(maxsize=16)
def _load(path: str, text: str) -> "Machine":
    """The Machine of a file's path and text: its compiled part (:func:`_compiled`) is shared by
    every path with the same text, so a machine file is parsed and built once per process (per
    copy of this code: each FMU runs its own) however many FMUs or routes name it."""
    return Machine(key=Path(path).stem, path=Path(path), text=text, compiled=_compiled(path, text))


#: machine file text -> its :class:`_Compiled` (bounded: the oldest is dropped past 16)
_COMPILED: dict = {}


def _compiled(path: str, text: str) -> "_Compiled":
    hit = _COMPILED.get(text)
    if hit is None:
        sys.audit("ssmm.machine.parse", __name__, path)  # counted by tests (sys.addaudithook)
        try:
            params = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            line = re.search(r"line (\d+)", str(exc))
            raise MachineError(f"{path}:{line.group(1) if line else 1}: not valid TOML: {exc}") from None
        hit = _compile(path, text, params)
        if len(_COMPILED) >= 16:
            _COMPILED.pop(next(iter(_COMPILED)))
        _COMPILED[text] = hit
    return hit


@dataclasses.dataclass(frozen=True, eq=False)
class _Compiled:
    """What a machine file compiles to, shared by every :class:`Machine` of the same text: its
    parsed tables, the wheels' sides and axles, and its Models, one per set of build options."""

    params: dict
    sides: tuple
    axles: tuple
    models: dict = dataclasses.field(default_factory=dict)  # build options -> Model


def _compile(path: str, text: str, params: dict) -> _Compiled:
    sides, axles = validate(params, path, text)
    compiled = _Compiled(params, sides, axles)
    where = _Where(path, text)
    try:
        model = _build_model(compiled, _options(params))
    except (ValueError, KeyError, TypeError, IndexError) as exc:
        raise MachineError(f"{path}:{where.line('wheels')}: the machine cannot be built: {exc}") from None
    check_physics(params, model, where)
    return compiled


#: the largest static sinkage of one rim point carrying a wheel's share of the weight, as a
#: fraction of the wheel radius (the shipped machines: 8 to 10 %)
MAX_SINKAGE = 0.25
#: how far the lowest wheel of a given start ([initial] start = "given") may be from the ground
#: z = 0: below it, by MAX_SINKAGE of the radius; above it, by one radius (the drop it lands from)
MAX_DROP = 1.0


def check_physics(params: dict, model: Model, where) -> None:
    """MachineError (``file:line``, one line) for a machine that parses but cannot stand
    (:func:`physics_problem`)."""
    problem = physics_problem(params, model)
    if problem is not None:
        raise where.error(*problem)


def physics_problem(params: dict, model: Model):
    """``(section, key, message)`` of the first reason a machine (its file's tables and a Model
    of it, with a load or not) cannot stand, or None: gravity not pointing down; a wheel above
    the base's centre of mass; an arm joint whose static holding torque exceeds its PID's torque
    limit; tyres so soft (or a machine so heavy) that one rim point carrying a wheel's share of
    the weight sinks more than :data:`MAX_SINKAGE` of the radius; a given start whose lowest
    wheel is far from the ground."""
    g = np.asarray(params["gravity"], dtype=float)
    norm = float(np.linalg.norm(g))
    if not norm > 0.0 or not g[2] < -norm / math.sqrt(2.0):
        return (None, "gravity", f"must point down (z negative, within 45 deg of -z; a slope is the terrain's, "
                f"not gravity's) and be non-zero, got {params['gravity']!r}")
    base_com_z = float(params["base"]["com"][2])
    for k, (name, pos) in enumerate(zip(params["wheels"]["names"], params["wheels"]["positions"]), 1):
        if not float(pos[2]) < base_com_z:
            return ("wheels", "positions", f"wheel {k} ({name}) is at z = {pos[2]:g} m, not below the base's "
                    f"centre of mass (z = {base_com_z:g} m in F1): the machine would stand on its head")
    problem = _holding_torque_problem(params, model)
    if problem is not None:
        return problem
    radius, n_wheels = model.wheel_radius, len(model.wheel_bodies)
    weight = model.total_mass * norm
    law = contact_laws.law(model.contact.law)
    sink = law.sinkage(weight / n_wheels, model.contact.K)
    if not sink <= MAX_SINKAGE * radius:
        return ("contact" if not law.table else f"contact.{law.table}", "K",
                f"one rim point carrying a wheel's share of the weight ({weight / n_wheels:.4g} N of the machine's "
                f"{model.total_mass:.4g} kg) sinks {sink:.3g} m under K = {model.contact.K:g} ({law.name}), more "
                f"than {MAX_SINKAGE:g} of the wheel radius {radius:g} m: stiffer ground, or lighter wheels and body")
    if params["initial"].get("start") == "given":
        x0 = model.x0
        E = spatial.rq(x0[:4])
        heights = [float(x0[6] + (E.T @ np.asarray(pos, float))[2]) - radius for pos in params["wheels"]["positions"]]
        low = min(heights)
        if not -MAX_SINKAGE * radius <= low <= MAX_DROP * radius:
            return ("initial", "base_position", f"the given start puts the lowest wheel's rim at z = {low:.4g} m; "
                    f"it must be within {-MAX_SINKAGE * radius:.3g} .. {MAX_DROP * radius:.3g} m of the ground "
                    "z = 0 (the wheels touch it at rest)")
    return None


def _holding_torque_problem(params: dict, model: Model):
    """Each arm joint's static holding torque at its initial angle (RNEA at rest on level ground,
    the model's load included) within its PID's torque limit (``[arm_pid] torque_limit``, else
    the PID's default)."""
    from ..engine import reference

    n = model.n_joints
    _, tau = reference.inverse_dynamics(model, model.x0, model.q0, np.zeros(n), np.zeros(6), np.zeros(n))
    given = "torque_limit" in params.get("arm_pid", {})
    limit = params["arm_pid"]["torque_limit"] if given else arm_pid.FILE_DEFAULTS["torque_limit"]
    blame = ("arm_pid", "torque_limit") if given else ("arm", "masses")  # the line to point at
    for j, b in enumerate(model.arm_bodies):
        lim = float(limit[j] if isinstance(limit, list) else limit)
        if abs(tau[b - 1]) > lim:
            return (*blame, f"arm joint {j + 1} needs {abs(tau[b - 1]):.4g} N.m to hold its initial angle at rest, "
                    f"more than its PID's torque limit {lim:.4g} N.m: the arm would fall")
    return None


def _options(params: dict, n_contact_points=None, load_mass=0.0, contact=None, wheel_friction=None,
             arm_friction=None, contact_layout=None) -> tuple:
    """The build options with every None replaced by the file's value: the key of one Model."""
    wheels, arm = params["wheels"], params["arm"]
    ncp = params["contact"].get("contact_points_per_wheel", DEFAULT_CONTACT_POINTS) \
        if n_contact_points is None else n_contact_points
    return (("n_contact_points", ncp), ("load_mass", float(load_mass)),
            ("contact", contact_from_table(params["contact"]) if contact is None else contact),
            ("wheel_friction", float(wheels["viscous_friction"] if wheel_friction is None else wheel_friction)),
            ("arm_friction", float(arm["viscous_friction"] if arm_friction is None else arm_friction)),
            ("contact_layout", wheels.get("contact_layout", "mid-plane") if contact_layout is None else contact_layout))


#: Models kept per machine (a sweep over loads or contact points builds one per point: the
#: oldest is dropped past this, and built again if asked for)
MODELS_KEPT = 32


def _build_model(compiled: _Compiled, options: tuple) -> Model:
    model = compiled.models.get(options)
    if model is None:
        model = from_parameters(compiled.params, **dict(options))
        if len(compiled.models) >= MODELS_KEPT:
            compiled.models.pop(next(iter(compiled.models)))
        compiled.models[options] = model
    return model


# --------------------------------------------------------------------------- validation

class _Where:
    """Line numbers of tables and keys in a TOML text (tomllib keeps none)."""

    def __init__(self, path, text):
        self.path, self.lines = path, text.splitlines()

    def line(self, section=None, key=None) -> int:
        start = 0
        if section:
            header = re.compile(r"^\s*\[\s*" + re.escape(section) + r"\s*\]")
            for i, line in enumerate(self.lines):
                if header.match(line):
                    start = i
                    break
            else:  # a sub-table written as dotted keys of its parent ([contact] kelvin_voigt.K = ...)
                if "." not in section:
                    return 1
                parent, sub = section.rsplit(".", 1)
                return self.line(parent, sub if key is None else f"{sub}.{key}")
        if key is None:
            return start + 1
        if not section:  # a table's header, or a key above the first table
            table = re.compile(r"^\s*\[+\s*" + re.escape(key) + r"\s*[\].]")
            first = next((i for i, line in enumerate(self.lines) if re.match(r"^\s*\[", line)), len(self.lines))
            value = re.compile(r"^\s*" + re.escape(key) + r"\s*=")
            return next((i + 1 for i, line in enumerate(self.lines)
                         if table.match(line) or (i < first and value.match(line))), 1)
        pattern = re.compile(r"^\s*" + re.escape(key) + r"\s*=")
        for i in range(start + (1 if section else 0), len(self.lines)):
            if section and i > start and re.match(r"^\[+\s*[A-Za-z_\"]", self.lines[i]):  # the next table
                break
            if pattern.match(self.lines[i]):
                return i + 1
        return start + 1

    def error(self, section, key, message) -> MachineError:
        what = f"[{section}] {key}" if section and key else (f"[{section}]" if section else key)
        return MachineError(f"{self.path}:{self.line(section, key)}: {what}: {message}")


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def validate(params: dict, path="<machine>", text="") -> tuple:
    """Check a machine file's structure; ``(sides, axles)`` of its wheels (``sides`` inferred
    from the sign of y when the file has none: negative is right). MachineError naming
    ``path:line`` and the key for the first problem."""
    w = _Where(path, text)
    for section in ("base", "wheels", "arm", "contact", "initial", "drivetrain"):
        if not isinstance(params.get(section), dict):
            raise w.error(None, section, f"the machine file needs a [{section}] table")
    _check_schema(params, w)
    g = params.get("gravity")
    if not (isinstance(g, list) and len(g) == 3 and all(map(_number, g))):
        raise w.error(None, "gravity", "must be a list of 3 numbers (m/s^2)")
    wheels = params["wheels"]
    names, positions = wheels.get("names"), wheels.get("positions")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise w.error("wheels", "names", "must be a non-empty list of names")
    if len(set(names)) != len(names):
        raise w.error("wheels", "names", "the names must differ")
    if not isinstance(positions, list) or len(positions) != len(names) or not all(
            isinstance(p, list) and len(p) == 3 and all(map(_number, p)) for p in positions):
        raise w.error("wheels", "positions", f"must list one [x, y, z] (m) per wheel: {len(names)}")
    n = len(names)
    if n % 2:
        raise w.error("wheels", "names", f"a skid-steer machine has an even number of wheels, got {n}")
    sides = wheels.get("sides")
    if sides is None:
        sides = ["right" if p[1] < 0 else "left" for p in positions]
    elif not isinstance(sides, list) or len(sides) != n:
        raise w.error("wheels", "sides", f"must list one side per wheel ({n} wheels), got "
                      f"{len(sides) if isinstance(sides, list) else repr(sides)}")
    for k, side in enumerate(sides):
        if side not in ("right", "left"):
            raise w.error("wheels", "sides", f"entry {k + 1} is {side!r}: expected \"right\" or \"left\"")
    for side in ("right", "left"):
        if side not in sides:
            raise w.error("wheels", "sides", f"no wheel on the {side} side: each side's motor needs one")
    axles = wheels.get("axles")
    if axles is None:
        order = {s: iter(range(1, n + 1)) for s in ("right", "left")}
        axles = [next(order[s]) for s in sides]
    elif not isinstance(axles, list) or len(axles) != n or not all(
            isinstance(a, int) and not isinstance(a, bool) and a >= 1 for a in axles):
        raise w.error("wheels", "axles", f"must list one axle number >= 1 per wheel ({n} wheels)")
    for key in ("radius", "width", "density", "viscous_friction"):
        if key == "density" and "mass" in wheels and key not in wheels:
            continue  # [wheels] mass given: no density needed
        if not _number(wheels.get(key)):
            raise w.error("wheels", key, "must be a number")
    arm = params["arm"]
    lengths = arm.get("lengths")
    if not isinstance(lengths, list) or not lengths:
        raise w.error("arm", "lengths", "must list the length of each arm link (at least one)")
    for key in ("lengths", "masses", "axes"):
        value = arm.get(key)
        if not isinstance(value, list) or len(value) != len(lengths):
            raise w.error("arm", key, f"must have one entry per arm joint ({len(lengths)})")
    for k, ax in enumerate(arm["axes"]):
        if ax not in ("x", "y", "z"):
            raise w.error("arm", "axes", f"entry {k + 1} is {ax!r}: expected \"x\", \"y\" or \"z\"")
    _check_inertias(params, n, w)
    angles = params["initial"].get("arm_angles")
    if not isinstance(angles, list) or len(angles) != len(lengths) or not all(map(_number, angles)):
        raise w.error("initial", "arm_angles", f"must give one angle (deg) per arm joint ({len(lengths)})")
    pid = params.get("arm_pid", {})
    if not isinstance(pid, dict):
        raise w.error(None, "arm_pid", "must be a table")
    for key, value in pid.items():
        values = value if isinstance(value, list) else [value]
        if isinstance(value, list) and len(value) != len(lengths):
            raise w.error("arm_pid", key, f"a list needs one entry per arm joint ({len(lengths)})")
        if key not in _PID_FILE_KEYS:
            raise w.error("arm_pid", key, f"unknown key; one of {', '.join(_PID_FILE_KEYS)}")
        if not all(map(_number, values)):
            raise w.error("arm_pid", key, "must be a number or a list of numbers")
    imu = params.get("imu", {"body": "base", "position": [0.0, 0.0, 0.0]})
    if imu.get("body", "base") != "base":
        raise w.error("imu", "body", f"{imu.get('body')!r}: the plant reports an IMU on the base only")
    pos = imu.get("position", [0.0, 0.0, 0.0])
    if not (isinstance(pos, list) and len(pos) == 3 and all(map(_number, pos))):
        raise w.error("imu", "position", "must be [x, y, z] (m, in the body frame)")
    drive = params["drivetrain"]
    for key, required in drivetrain.file_keys().items():
        if (required or key in drive) and not _number(drive.get(key)):
            raise w.error("drivetrain", key, "must be a number")
    if drive.get("model", drivetrain.DEFAULT_MODEL) not in drivetrain.MODELS:
        raise w.error("drivetrain", "model", f"one of {', '.join(drivetrain.MODELS)}")
    law = params["contact"].get("law", contact_laws.DEFAULT_LAW)
    if law not in contact_laws.LAWS:
        raise w.error("contact", "law", f"unknown contact law {law!r}; one of {', '.join(contact_laws.LAWS)}")
    return tuple(sides), tuple(axles)


def _check_inertias(params: dict, n_wheels: int, w: "_Where"):
    """The optional mass-property keys (ssmm_core.engine.inertia): ``[base] inertia``, ``[wheels] mass``
    and ``inertia`` (once, or one per wheel), ``[arm] inertias`` and ``coms`` (one per link): each
    tensor symmetric positive definite with the triangle inequality; MachineError naming the key."""
    base, wheels, arm = params["base"], params["wheels"], params["arm"]
    if "inertia" in base and (why := inertia.problem(base["inertia"])):
        raise w.error("base", "inertia", why)
    if "mass" in wheels:
        m = wheels["mass"]
        if isinstance(m, list):
            if len(m) != n_wheels or not all(_number(v) and v > 0 for v in m):
                raise w.error("wheels", "mass", f"a list needs one positive mass (kg) per wheel ({n_wheels})")
        elif not (_number(m) and m > 0):
            raise w.error("wheels", "mass", f"must be a positive number (kg) or one per wheel, got {m!r}")
    if "inertia" in wheels:
        value = wheels["inertia"]
        per_wheel = isinstance(value, list) and bool(value) and isinstance(value[0], list)
        if per_wheel and len(value) != n_wheels:
            raise w.error("wheels", "inertia", f"a list of tensors needs one per wheel ({n_wheels}), got {len(value)}")
        for k, entry in enumerate(value if per_wheel else [value]):
            if why := inertia.problem(entry):
                raise w.error("wheels", "inertia", f"wheel {k + 1}: {why}" if per_wheel else why)
    links = len(arm.get("lengths", []))
    for key, check in (("inertias", inertia.problem),
                       ("coms", lambda v: None if isinstance(v, list) and len(v) == 3 and all(map(_number, v))
                        else f"must be [x, y, z] (m, in the link's frame), got {v!r}")):
        if key not in arm:
            continue
        if not isinstance(arm[key], list) or len(arm[key]) != links:
            raise w.error("arm", key, f"must have one entry per arm joint ({links})")
        for k, entry in enumerate(arm[key]):
            if why := check(entry):
                raise w.error("arm", key, f"link {k + 1}: {why}")


#: the keys an ``[arm_pid]`` table may set (each a number or one per joint; declared with the PID)
_PID_FILE_KEYS = tuple(arm_pid.FILE_DEFAULTS)


# What each table of a machine file may hold: key -> kind (:data:`_KINDS`); "any" for the keys
# :func:`validate` checks itself. A key not listed is an error (a misspelt key would otherwise
# leave its default in force without a word).
_POSITIVE, _NONNEG = "positive", "non-negative"
_KINDS = {
    "any": (lambda v: True, ""),
    "text": (lambda v: isinstance(v, str), "must be a string"),
    "number": (_number, "must be a number"),
    _POSITIVE: (lambda v: _number(v) and v > 0, "must be a positive number"),
    _NONNEG: (lambda v: _number(v) and v >= 0, "must be a number >= 0"),
    "xyz": (lambda v: isinstance(v, list) and len(v) == 3 and all(map(_number, v)), "must be [x, y, z] (numbers)"),
    "sizes": (lambda v: isinstance(v, list) and len(v) == 3 and all(_number(x) and x > 0 for x in v),
              "must be 3 positive numbers"),
    "numbers": (lambda v: isinstance(v, list) and v and all(map(_number, v)), "must be a non-empty list of numbers"),
    "positives": (lambda v: isinstance(v, list) and all(_number(x) and x > 0 for x in v),
                  "must list positive numbers"),
    "table": (lambda v: isinstance(v, dict), "must be a table"),
}


def _schema() -> dict:
    """Table (None: the top level) -> key -> kind, from the declarations of the laws, the
    drivetrain models and the contact layouts."""
    constants = {law.name: {c.key: _POSITIVE if c.positive else _NONNEG for c in law.constants}
                 for law in contact_laws.LAWS.values()}
    contact = {"law": "any", "mu": _NONNEG, "contact_points_per_wheel": "any"}
    for law in contact_laws.LAWS.values():
        if law.table:
            contact[law.table] = "table"
        else:
            contact.update(constants[law.name])
    tables = {
        None: {"name": "text", "gravity": "any", "base": "table", "wheels": "table", "arm": "table",
               "arm_pid": "table", "imu": "table", "contact": "table", "initial": "table", "drivetrain": "table",
               "configurations": "table"},
        "base": {"size": "sizes", "mass": _POSITIVE, "com": "xyz", "contact_x": "numbers", "contact_y": "numbers",
                 "contact_z": "numbers", "inertia": "any"},
        "wheels": {**dict.fromkeys(("names", "positions", "sides", "axles"), "any"), "radius": _POSITIVE,
                   "width": _POSITIVE, "density": _POSITIVE, "viscous_friction": _NONNEG, "contact_layout": "text",
                   "mass": "any", "inertia": "any"},
        "arm": {"joint_position": "xyz", "joint_pitch": "number", "radius": _POSITIVE, "lengths": "positives",
                "masses": "positives", "axes": "any", "viscous_friction": _NONNEG, "inertias": "any", "coms": "any"},
        "contact": contact,
        "initial": {"start": "text", "base_position": "xyz", "base_rpy": "xyz", "arm_angles": "any"},
        "drivetrain": {"model": "any", **dict.fromkeys(drivetrain.file_keys(), "number")},
        "arm_pid": dict.fromkeys(_PID_FILE_KEYS, "any"),
        "imu": {"body": "any", "position": "any"},
    }
    tables.update({f"contact.{law.table}": constants[law.name] for law in contact_laws.LAWS.values() if law.table})
    return tables


def _check_schema(params: dict, w: _Where):
    """MachineError for a key no table has, a value of the wrong kind, a contact layout, start
    mode or drivetrain parameter out of its range."""
    schema = _schema()
    for section, keys in schema.items():
        table = params if section is None else params.get(section.split(".")[0], {})
        if section and "." in section:
            table = table.get(section.split(".", 1)[1], {})
        if not isinstance(table, dict):
            continue
        for key, value in table.items():
            if key not in keys:
                close = difflib.get_close_matches(key, keys, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else f"; one of {', '.join(keys)}"
                raise w.error(section, key, f"unknown {'table' if isinstance(value, dict) else 'key'}{hint}")
            ok, message = _KINDS[keys[key]]
            if not ok(value):
                raise w.error(section, key, f"{message}, got {value!r}")
    layout, start = params["wheels"].get("contact_layout"), params["initial"].get("start")
    if layout is not None and layout not in CONTACT_LAYOUTS:
        raise w.error("wheels", "contact_layout", f"one of {', '.join(map(repr, CONTACT_LAYOUTS))}, got {layout!r}")
    if start is not None and start not in plant.START_MODES:
        raise w.error("initial", "start", f"one of {', '.join(map(repr, plant.START_MODES))}, got {start!r}")
    ncp = params["contact"].get("contact_points_per_wheel", DEFAULT_CONTACT_POINTS)
    if not (isinstance(ncp, int) and not isinstance(ncp, bool) and ncp >= 3):
        raise w.error("contact", "contact_points_per_wheel", f"must be a whole number >= 3, got {ncp!r}")
    declared = drivetrain.file_parameters()
    for key, value in params["drivetrain"].items():
        if key in declared and not declared[key].admits(value):
            raise w.error("drivetrain", key, f"must be {declared[key].range_text()}, got {value!r}")


# --------------------------------------------------------------------------- the interface

@dataclasses.dataclass(frozen=True, eq=False)
class Machine:
    """A validated machine file and everything derived from it (module docstring).

    key: the file's stem (``cat262c``); path, text: the file; compiled: what the text compiles
    to (shared by every Machine of the same text). :attr:`params`: its parsed tables;
    :attr:`model`: the :class:`~ssmm_core.engine.model.Model` it builds (the file's contact
    points, no load); :meth:`build`: the Model with other options; :attr:`sides`,
    :attr:`axles`: of each wheel."""

    key: str
    path: Path
    text: str
    compiled: _Compiled = dataclasses.field(repr=False)

    @property
    def params(self) -> dict:
        return self.compiled.params

    @property
    def sides(self) -> tuple:
        return self.compiled.sides

    @property
    def axles(self) -> tuple:
        return self.compiled.axles

    @property
    def model(self) -> Model:
        """The machine as its file gives it: the file's contact points and constants, no load."""
        return self.build()

    def build(self, n_contact_points=None, load_mass=0.0, **overrides) -> Model:
        """The Model of this machine with ``n_contact_points`` per wheel rim (None: the file's),
        a bucket load ``load_mass`` (kg) and the overrides of
        :func:`~ssmm_core.engine.model.from_parameters` (``contact``, ``wheel_friction``,
        ``arm_friction``, ``contact_layout``; None: the file's): built once per set of options in
        a process, then shared (a Model is not changed after it is built)."""
        return _build_model(self.compiled, _options(self.params, n_contact_points, load_mass, **overrides))

    # -- what the machine is -----------------------------------------------------------------
    @property
    def name(self) -> str:
        return str(self.params.get("name", self.key))

    @property
    def ref(self) -> str:
        """How to name this machine again (:func:`load`): its key if it is a shipped file, else its path."""
        return self.key if shipped().get(self.key) == self.path else str(self.path)

    @property
    def wheel_names(self) -> tuple:
        return tuple(self.params["wheels"]["names"])

    @property
    def n_wheels(self) -> int:
        return len(self.model.wheel_bodies)

    @property
    def n_arm(self) -> int:
        return len(self.model.arm_bodies)

    @property
    def wheels(self) -> tuple:
        """The wheel numbers 1 .. n (the ``k`` of ``wheel[k]``)."""
        return tuple(range(1, self.n_wheels + 1))

    @property
    def arm_joints(self) -> tuple:
        """The arm joint numbers 1 .. N (the ``j`` of ``arm[j]``)."""
        return tuple(range(1, self.n_arm + 1))

    def side_wheels(self, side: str) -> tuple:
        """The wheel numbers (1-based) on ``side`` ("right" or "left"), in file order."""
        return tuple(k for k, s in zip(self.wheels, self.sides) if s == side)

    def wheel_label(self, k: int) -> str:
        """The readable name of wheel ``k`` (1-based): "front-right" for ``front_right``."""
        return self.wheel_names[k - 1].replace("_", "-")

    @property
    def contact_points(self) -> int:
        """The file's contact points per wheel rim (``[contact] contact_points_per_wheel``)."""
        return int(self.params["contact"].get("contact_points_per_wheel", DEFAULT_CONTACT_POINTS))

    @property
    def imu_position(self) -> tuple:
        """The IMU site (m, in F1: ``[imu] position``; the F1 origin when the file has no [imu])."""
        return tuple(float(v) for v in self.params.get("imu", {}).get("position", (0.0, 0.0, 0.0)))

    def plant_machine(self, values: dict) -> "Machine":
        """The machine a plant of this machine with FMU parameter ``values`` runs: the file its
        ``parameter_file`` names (loaded once per process, :func:`load`), else this one."""
        other = values.get("parameter_file")
        return load(other) if other else self

    def plant_outputs_of(self, sim):
        """The :class:`~ssmm_core.components.plant.PlantOutputs` of a simulator of this machine (its IMU site)."""
        return plant.PlantOutputs(sim, self.imu_position)

    @property
    def mass(self) -> float:
        return self.model.total_mass

    def model_with(self, n_contact_points=None, load_mass=0.0, **overrides) -> Model:
        """:meth:`build` (the name the harness used before it)."""
        return self.build(n_contact_points, load_mass, **overrides)

    def state_layout(self) -> dict:
        """Where each part of the plant's state y starts and ends: name -> (start, stop), with
        ``wheel[k].angle``/``.rate`` and ``arm[j].angle``/``.rate`` indices as (i, i + 1)."""
        lay, m = StateLayout(self.model), self.model
        out = {name: (s.start, s.stop) for name, s in (
            ("quaternion", lay.quaternion), ("position", lay.position), ("omega", lay.omega),
            ("velocity", lay.velocity), ("q", lay.q), ("qd", lay.qd), ("deformation", lay.deformation))}
        for kind, bodies in (("wheel", m.wheel_bodies), ("arm", m.arm_bodies)):
            for k, b in enumerate(bodies, 1):
                out[f"{kind}[{k}].angle"] = (lay.joint(b), lay.joint(b) + 1)
                out[f"{kind}[{k}].rate"] = (lay.joint_rate(b), lay.joint_rate(b) + 1)
        out["size"] = (0, lay.size)
        return out

    # -- the plant FMU -----------------------------------------------------------------------
    def plant_outputs(self) -> list:
        """The plant's outputs (:func:`ssmm_core.components.plant.output_table`)."""
        return plant.output_table(self.model)

    def kernel_slots(self) -> dict:
        """The first output slot of each group the outputs kernel fills (``plant._KERNEL_GROUPS``)."""
        starts = {}
        for o in self.plant_outputs():
            starts.setdefault(o.group, o.slot)
        return {g: starts[g] for g in plant._KERNEL_GROUPS}

    def plant_torque_inputs(self) -> list:
        return [f"wheel[{k}].torque" for k in self.wheels] + [f"arm[{j}].torque" for j in self.arm_joints]

    def plant_parameters(self) -> dict:
        """The plant FMU's Real parameters: name -> (unit, default, description, field)
        (:func:`ssmm_core.components.plant.fmu_parameters`, the defaults from the file)."""
        return plant.fmu_parameters(self.model, self.params["contact"])

    def plant_ports(self) -> list:
        """Every variable of the plant FMU (:class:`Port`), in declaration order: the torque
        inputs, the terrain inputs, the parameters, the outputs (:func:`ssmm_core.components.plant.ports`)."""
        return _ports.evaluate(plant.ports(self), self)

    # -- the drivetrain FMU ------------------------------------------------------------------
    def drivetrain_parameters(self) -> dict:
        """The drivetrain FMU's Real parameters: name -> (unit, default, description)."""
        return drivetrain.fmu_parameters(self)

    @property
    def drivetrain_model(self) -> str:
        return str(self.params["drivetrain"].get("model", drivetrain.DEFAULT_MODEL))

    def drivetrain_ports(self) -> list:
        """Every variable of the drivetrain FMU: the joystick and wheel-rate inputs, the wheel
        torque outputs (no feedthrough), the parameters (:func:`ssmm_core.components.drivetrain.ports`)."""
        return _ports.evaluate(drivetrain.ports(self), self)

    def drivetrain(self, values: dict):
        """The drivetrain of FMU parameter values (missing ones: the file's)."""
        return drivetrain.drivetrain_from_parameters(values, self.sides, self.axles,
                                                     self.drivetrain_parameters(), self.drivetrain_model)

    # -- the arm PID FMU ---------------------------------------------------------------------
    def pid_name(self, joint: int) -> str:
        """The system component of the PID of arm joint ``joint`` (1-based)."""
        return "pid" if joint == 1 else f"pid{joint}"

    def pid_parameters(self, joint: int = 1) -> dict:
        """The PID FMU's Real parameters for arm joint ``joint``: name -> (unit, default,
        description) (:meth:`pid_ports`)."""
        return _ports.table(self.pid_ports(joint))

    def pid_ports(self, joint: int = 1) -> list:
        """Every variable of the PID FMU of arm joint ``joint``: inputs, the torque output
        (direct feedthrough from the inputs), the parameters (:func:`ssmm_core.components.arm_pid.ports`:
        the gain rule's link length and mass those the joint carries, the links from it to the
        tip; dead time, torque limit and g from the file's ``[arm_pid]``)."""
        return _ports.evaluate(arm_pid.ports(self, joint), self)

    # -- the system --------------------------------------------------------------------------
    def components(self) -> dict:
        """The system's components in update order: name -> FMU kind ("drivetrain", "pid",
        "plant"); one PID per arm joint."""
        return {"drivetrain": "drivetrain", **{self.pid_name(j): "pid" for j in self.arm_joints},
                "plant": "plant"}

    def connections(self) -> list:
        """The system's connections: ((component, output), (component, input)) pairs."""
        out = [(("drivetrain", f"wheel[{k}].torque"), ("plant", f"wheel[{k}].torque")) for k in self.wheels]
        out += [(("plant", f"wheel[{k}].rate"), ("drivetrain", f"wheel[{k}].rate")) for k in self.wheels]
        for j in self.arm_joints:
            pid = self.pid_name(j)
            out += [((pid, "torque"), ("plant", f"arm[{j}].torque")),
                    (("plant", f"arm[{j}].angle"), (pid, "angle")),
                    (("plant", f"arm[{j}].rate"), (pid, "rate"))]
        return out

    def system_inputs(self) -> dict:
        """The system inputs: name -> (unit, [(component, input), ...]): the joystick, the
        arm reference (joint 1's PID) and the terrain plane."""
        out = {name: ("1", [("drivetrain", name)]) for name in JOYSTICK}
        out["arm.reference"] = ("rad", [(self.pid_name(1), "reference")])
        out.update({name: ("m" if name.endswith("offset") else "1", [("plant", name)]) for name in TERRAIN_INPUTS})
        return out

    def fmu_ports(self, kind: str) -> list:
        """The ports of an FMU kind: "plant", "drivetrain" or "pid" (joint 1's)."""
        return {"plant": self.plant_ports, "drivetrain": self.drivetrain_ports, "pid": self.pid_ports}[kind]()

    def csv_columns(self) -> list:
        """The results.csv header of a run of this machine: "time", the system inputs, then
        "component.output" of every Real output of each component, in update order."""
        cols = ["time", *self.system_inputs()]
        for name, kind in self.components().items():
            cols += [f"{name}.{p.name}" for p in self.fmu_ports(kind) if p.causality == "output" and p.kind == "Real"]
        return cols

    def summary(self) -> dict:
        """Name, wheels, arm joints and mass, for ``ssmm machines``."""
        return {"key": self.key, "name": self.name, "wheels": self.n_wheels,
                "per_side": (len(self.side_wheels("right")), len(self.side_wheels("left"))),
                "arm_joints": self.n_arm, "mass": self.mass, "path": str(self.path)}


def in_resources(resources) -> "Machine":
    """The machine an FMU was built for: ``resources/ssmm_machine.toml`` (written by ``ssmm
    build``), else the default machine."""
    path = Path(resources) / RESOURCE_NAME if resources else None
    if path is not None and path.is_file():
        return from_text(path.read_text(encoding="utf-8"), path)
    return load(None)
