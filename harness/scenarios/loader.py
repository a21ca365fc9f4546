"""Scenario files: reading one (:func:`load_scenario`, errors with ``file:line``), finding and
listing the shipped ones."""
from __future__ import annotations

import difflib
import re
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

from ssmm_core.components.ports import Port
from .schema import COMPONENTS, Param, SETTINGS, ScenarioError, _NONNEG, _POSITIVE, check_value, joint_pid, parameter
from .scenario import Scenario, apply_settling
from .checks import check_scenario


SCENARIO_DIR = Path(str(resources.files("harness.scenarios")))

#: key -> SI unit of the quantity ("1": dimensionless, plain numbers only)
_TOP = {"name": str, "description": str, "duration": "s", "step": "s", "record_interval": "s"}
_JOYSTICK = {"instants": "s", "offset": "s", "values": "1", "accelerator": "1", "linear": "1", "turn": "1"}
_CHANNEL = {"instants": "s", "values": "1"}
_TABLES = {"joystick", "arm", "load", "terrain", "start", "plant", "pid", "drivetrain"}


class _Reader:
    """Reads values from the parsed TOML and reports errors with file and line."""

    def __init__(self, path: Path, text: str):
        self.path, self.lines = path, text.splitlines()
        self.nth = {}  # array of tables -> the entry being read ([[terrain.plane]] k)

    def line_of(self, table, key=None):
        """Line of ``key`` in ``[table]`` (or of the table header); 1 if not found. A dotted
        key (``contact.mu``) matches quoted or not."""
        in_table = table is None
        key_re = r'"?\s*\.\s*"?'.join(re.escape(part) for part in key.split(".")) if key else None
        headers = 0
        for n, line in enumerate(self.lines, 1):
            stripped = line.split("#")[0].strip()
            if stripped.startswith("["):
                in_table = stripped.strip("[]").strip() == table
                if in_table:
                    headers += 1
                    in_table = headers == self.nth.get(table, 0) + 1
                if in_table and key is None:
                    return n
            elif in_table and key and re.match(rf'"?{key_re}"?\s*=', stripped):
                return n
        if table and "." in table:  # an inline table: point at its key in the parent table
            parent, _, child = table.rpartition(".")
            return self.line_of(parent, child)
        return 1 if key is None or table is None else self.line_of(table)

    def where(self, table, key):
        return f"{self.path}:{self.line_of(table, key)}"

    def fail(self, table, key, message):
        raise ScenarioError(f"{self.where(table, key)}: {message}")

    def check_keys(self, table, data, allowed):
        if not isinstance(data, dict):
            self.fail(None, table, f"{table} must be a table ([{table}]), got {data!r}")
        for key in data:
            if key not in allowed:
                where = f"[{table}]" if table else "the top level"
                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                self.fail(table, key, f"unknown key {key!r} in {where}{hint} (allowed: {', '.join(sorted(allowed))})")

    def checked(self, table, key, value, p: Port, label=None):
        """``value`` through :func:`check_value`, errors at the key's line."""
        try:
            return check_value(label or (f"{table}.{key}" if table else key), value, p, self.path.parent)
        except ValueError as exc:
            self.fail(table, key, str(exc))

    def quantity(self, table, key, value, unit):
        """A number in SI ``unit`` from a number or a "value unit" string."""
        return self.checked(table, key, value, Param(unit=unit))

    def array(self, table, key, value, unit):
        if not isinstance(value, list) or not value:
            self.fail(table, key, f"{table}.{key} must be a non-empty list, got {value!r}")
        return np.array([self.quantity(table, key, v, unit) for v in value])

    def normal(self, table, key, value, label):
        """A terrain normal: 3 finite numbers, not all zero, the ground facing up (z > 0)."""
        if not isinstance(value, list) or len(value) != 3:
            self.fail(table, key, f"{label} must be a list of 3 numbers [x, y, z], got {value!r}")
        n = tuple(self.quantity(table, key, v, "1") for v in value)
        self.require(np.linalg.norm(n) > 0, table, key, f"{label} must not be zero, got {value!r}")
        self.require(n[2] > 0, table, key, f"{label} must point up out of the ground (z > 0), got {value!r}")
        return n

    def require(self, cond, table, key, message):
        if not cond:
            self.fail(table, key, message)


def _profile(r, table, data, offset):
    for key in ("instants", "values"):
        r.require(key in data, table, None, f"[{table}] needs both instants and values (missing {key})")
    instants = r.array(table, "instants", data["instants"], "s") + offset
    values = r.array(table, "values", data["values"], "1")
    r.require(len(instants) == len(values), table, "values",
              f"[{table}] instants and values need the same length ({len(instants)} vs {len(values)})")
    r.require(np.all(np.diff(instants) > 0), table, "instants", f"[{table}] instants must increase")
    return instants, values


def _flatten(data, prefix=""):
    """``{"contact": {"mu": 0.7}}`` (an unquoted dotted key) -> ``{"contact.mu": 0.7}``."""
    out = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _read(path: Path) -> tuple[str, dict]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read the scenario file: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(exc))
        line = m.group(1) if m else len(text.splitlines()) or 1
        message = re.sub(r"\s*\(at .*\)$", "", str(exc))
        raise ScenarioError(f"{path}:{line}: not valid TOML: {message}"
                            + (f" (column {m.group(2)})" if m else " (at the end of the file)")) from None
    if not data:
        raise ScenarioError(f"{path}:1: the scenario file is empty (see 'ssmm list' for examples)")
    return text, data


def load_scenario(path, machine=None) -> Scenario:
    """Load and validate a scenario file: every key, unit and range, and the checks across
    values (:func:`harness.scenarios.check_scenario`).

    Parameters
    ----------
    path : str or path-like
        A scenario's TOML file, or the name of a shipped scenario (:func:`list_scenarios`).
    machine : str or path-like, optional
        What it runs on, for the checks that depend on it: a shipped machine's name or a
        machine file (None: the default).

    Returns
    -------
    Scenario
        The scenario, in SI units (s, rad, kg, m).

    Raises
    ------
    ScenarioError
        A bad key or value, in one line naming the file and line and the allowed range.
    """
    path = find_scenario(path)
    text, data = _read(path)
    r = _Reader(path, text)
    r.check_keys(None, data, set(_TOP) | _TABLES | {key for key in data if joint_pid(key)})
    for key, kind in _TOP.items():
        if kind is str and key in data and not isinstance(data[key], str):
            r.fail(None, key, f"{key} must be a string, got {data[key]!r}")
    settings = {key: r.checked(None, key, data.get(key, default), SETTINGS[key])
                for key, default in (("duration", 10.0), ("step", 1e-3), ("record_interval", 5e-3))}
    where = {key: r.where(None, key) for key in settings if key in data}

    js = data.get("joystick", {})
    r.check_keys("joystick", js, set(_JOYSTICK) | {"accelerator", "linear", "turn"})
    offset = r.quantity("joystick", "offset", js.get("offset", 0.0), "s")
    base = _profile(r, "joystick", js, offset) if "instants" in js or "values" in js else \
        (np.array([0.0]), np.array([1.0]))
    joystick = {}
    for ch, lo in (("accelerator", 0.0), ("linear", -1.0), ("turn", -1.0)):
        spec = js.get(ch, 0.0)
        if isinstance(spec, dict):  # a custom profile of this channel
            r.check_keys(f"joystick.{ch}", spec, set(_CHANNEL))
            joystick[ch] = _profile(r, f"joystick.{ch}", spec, offset)
        else:
            scale = r.quantity("joystick", ch, spec, "1")
            # the thesis scales the profile for linear and turn; the accelerator is constant
            joystick[ch] = (base[0], base[1] * scale) if ch != "accelerator" else (np.array([0.0]), np.array([scale]))
        vals = joystick[ch][1]
        r.require(np.all((vals >= lo) & (vals <= 1.0)), "joystick", ch,
                  f"joystick {ch} must stay within [{lo:g}, 1], got {vals.min():g} .. {vals.max():g}")
    # linear and turn default to 0: a profile that neither scales would drive nothing, silently
    r.require("instants" not in js or any(ch in js for ch in ("linear", "turn")), "joystick", "values",
              "[joystick] instants and values are a profile that linear and turn scale, and neither is "
              "given (both default to 0: the machine would not move); add linear = 1.0 or turn = ...")

    arm = data.get("arm", {})
    r.check_keys("arm", arm, {"reference"})
    arm_reference = r.quantity("arm", "reference", arm.get("reference", "-30 deg"), "rad")
    load = data.get("load", {})
    r.check_keys("load", load, {"mass"})
    load_mass = r.checked("load", "mass", load.get("mass", 0.0), SETTINGS["load_mass"], "load mass")
    if "mass" in load:
        where["load_mass"] = r.where("load", "mass")

    terrain = data.get("terrain", {})
    r.check_keys("terrain", terrain, {"normal", "offset", "plane", *_GRID_KEYS})
    normal = r.normal("terrain", "normal", terrain.get("normal", [0.0, 0.0, 1.0]), "terrain normal")
    t_offset = r.quantity("terrain", "offset", terrain.get("offset", 0.0), "m")
    planes = _planes(r, terrain["plane"]) if "plane" in terrain else None
    grid = _heightfield(r, terrain, path)
    start = data.get("start", {})
    r.check_keys("start", start, {"position", "heading", "settling"})
    position = start.get("position", [0.0, 0.0])
    r.require(isinstance(position, list) and len(position) == 2, "start", "position",
              f"start position = [x, y] (two lengths), got {position!r}")
    start_position = tuple(r.quantity("start", "position", v, "m") for v in position)
    start_heading = r.quantity("start", "heading", start.get("heading", 0.0), "rad")
    settling = r.checked("start", "settling", start.get("settling", 0.0), Param(unit="s", **_NONNEG))

    sections = {}
    for table in (*COMPONENTS, *(key for key in data if joint_pid(key))):
        params = data.get(table, {})
        r.check_keys(table, params, set(params))  # a table, not a value
        sections[table] = {}
        for key, value in _flatten(params).items():
            try:
                p = parameter(table, key, machine)
            except ValueError as exc:
                r.fail(table, key, str(exc))
            sections[table][key] = r.checked(table, key, value, p)
            where[f"{table}.{key}"] = r.where(table, key)
    sections["joint_pids"] = {table: sections.pop(table) for table in list(sections) if joint_pid(table)}
    scenario = Scenario(name=data.get("name", path.stem), description=data.get("description", ""),
                        joystick=joystick, arm_reference=arm_reference, load_mass=load_mass,
                        terrain_normal=normal, terrain_offset=t_offset, terrain_planes=planes, terrain_heightfield=grid, source=path,
                        where=where, text=text, start_position=start_position, start_heading=start_heading,
                        settling=settling, machine=machine, **settings, **sections)
    apply_settling(scenario)
    check_scenario(scenario)
    return scenario


#: the [terrain] keys of a heightfield (a file, or an ISO 8608 road generated)
_GRID_KEYS = {"heightfield", "iso8608", "length", "width", "cell", "seed", "tracks", "track", "origin"}


def _heightfield(r, terrain, path) -> dict | None:
    """The [terrain] heightfield keys, checked, as the spec :func:`scenario_heightfield` makes
    the grid from: ``{"file", "cell", "origin"}`` or ``{"iso8608", "length", "width", "cell",
    "seed", "tracks", "track", "origin"}`` (lengths in m; origin None: centred on x = y = 0)."""
    from ssmm_core.engine import heightfield as hf

    given = _GRID_KEYS & set(terrain)
    if not given:
        return None
    kind = [k for k in ("heightfield", "iso8608") if k in terrain]
    r.require(len(kind) == 1, "terrain", sorted(given)[0],
              "[terrain] heightfield keys need exactly one of heightfield = FILE or iso8608 = CLASS")
    allowed = {"heightfield", "cell", "origin"} if kind == ["heightfield"] else _GRID_KEYS - {"heightfield"}
    for key in sorted(given - allowed):
        r.fail("terrain", key, f"[terrain] {key} does not go with {kind[0]} (allowed: {', '.join(sorted(allowed))})")
    r.require("cell" in terrain, "terrain", kind[0], f"[terrain] {kind[0]} needs cell (the node spacing)")
    spec = {"cell": r.checked("terrain", "cell", terrain["cell"], Param(unit="m", **_POSITIVE))}
    origin = terrain.get("origin")
    if origin is not None:
        r.require(isinstance(origin, list) and len(origin) == 2, "terrain", "origin",
                  f"[terrain] origin = [x0, y0] (two lengths), got {origin!r}")
        origin = tuple(r.quantity("terrain", "origin", v, "m") for v in origin)
    spec["origin"] = origin
    if kind == ["heightfield"]:
        file = terrain["heightfield"]
        r.require(isinstance(file, str) and file, "terrain", "heightfield", "[terrain] heightfield = FILE (.npy or .csv)")
        spec["file"] = str((path.parent / file) if not Path(file).is_absolute() else Path(file))
        try:
            hf.load_heightfield(spec["file"], spec["cell"], origin)
        except ValueError as exc:
            r.fail("terrain", "heightfield", str(exc))
        return spec
    road = terrain["iso8608"]
    try:
        hf.iso8608_level(road if isinstance(road, str) else float(road))
    except (ValueError, TypeError) as exc:
        r.fail("terrain", "iso8608", str(exc))
    for key in ("length", "width"):
        r.require(key in terrain, "terrain", "iso8608", f"[terrain] iso8608 needs {key}")
        spec[key] = r.checked("terrain", key, terrain[key], Param(unit="m", **_POSITIVE))
    seed = terrain.get("seed", 0)
    r.require(isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0, "terrain", "seed",
              f"[terrain] seed must be a non-negative integer, got {seed!r}")
    tracks = terrain.get("tracks", "correlated")
    r.require(tracks in hf.TRACKS, "terrain", "tracks", f"[terrain] tracks must be one of {', '.join(hf.TRACKS)}, got {tracks!r}")
    track = terrain.get("track")
    spec.update(iso8608=road, seed=seed, tracks=tracks,
                track=None if track is None else r.checked("terrain", "track", track, Param(unit="m", **_POSITIVE)))
    try:
        scenario_heightfield(spec)
    except ValueError as exc:
        r.fail("terrain", "iso8608", str(exc))
    return spec


def scenario_heightfield(spec):
    """The Heightfield of a scenario's heightfield spec (:func:`_heightfield`)."""
    from ssmm_core.engine import heightfield as hf

    if "file" in spec:
        return hf.load_heightfield(spec["file"], spec["cell"], spec["origin"])
    return hf.iso8608_heightfield(spec["iso8608"], spec["length"], spec["width"], spec["cell"], spec["seed"],
                                  spec["tracks"], spec["track"], spec["origin"])


def _planes(r, tables) -> list:
    """The [[terrain.plane]] tables: [(normal, offset, region or None), ...]."""
    if not isinstance(tables, list) or not tables or not all(isinstance(p, dict) for p in tables):
        r.fail("terrain", "plane", "terrain.plane must be [[terrain.plane]] tables (normal, offset, region)")
    planes = []
    for k, p in enumerate(tables):
        r.nth["terrain.plane"] = k
        r.check_keys("terrain.plane", p, {"normal", "offset", "region"})
        n = r.normal("terrain.plane", "normal", p.get("normal", [0, 0, 1]), f"terrain plane {k + 1}: normal")
        region = p.get("region")
        r.require((region is None) == (k == 0), "terrain.plane", "region",
                  f"terrain plane {k + 1}: the first plane is the default (no region), later ones need a region")
        if region is not None:
            r.require(isinstance(region, list) and len(region) == 4, "terrain.plane", "region",
                      f"terrain plane {k + 1}: region = [xmin, xmax, ymin, ymax], got {region!r}")
            region = [r.quantity("terrain.plane", "region", v, "m") for v in region]
            r.require(region[0] < region[1] and region[2] < region[3], "terrain.plane", "region",
                      f"terrain plane {k + 1}: region = [xmin, xmax, ymin, ymax] needs xmin < xmax and ymin < ymax")
        planes.append((n, r.quantity("terrain.plane", "offset", p.get("offset", 0.0), "m"), region))
    return planes


def find_scenario(name_or_path) -> Path:
    """The file of a scenario given as a path or as the name of a shipped scenario.

    Parameters
    ----------
    name_or_path : str or path-like
        A ``.toml`` file, or a shipped scenario's name (``"straight"``).

    Returns
    -------
    Path
        The scenario's file.

    Raises
    ------
    ScenarioError
        No such file or shipped scenario (the message lists the shipped ones).
    """
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.is_file():
        return p
    if p.suffix == ".toml" and p.exists():
        raise ScenarioError(f"{p}: not a file")
    shipped = SCENARIO_DIR / f"{name_or_path}.toml"
    if p.suffix != ".toml" and shipped.exists():
        return shipped
    if p.suffix == ".toml":
        raise ScenarioError(f"no scenario {str(name_or_path)!r}: no such file "
                            f"(shipped scenarios: {', '.join(list_scenarios())})")
    raise ScenarioError(unknown_name("scenario", str(name_or_path), list_scenarios(), "not a file, and not"))


def unknown_name(what: str, name: str, known, verb: str = "not") -> str:
    """'no <what> <name>: did you mean X? <verb> one of ...' for a name that is not known."""
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"no {what} {name!r}{hint}: {verb} one of {', '.join(known)}"


def list_scenarios() -> list[str]:
    """The shipped scenarios.

    Returns
    -------
    list of str
        Their names (``harness/scenarios/*.toml`` without the suffix), sorted.
    """
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
