"""Scenario files: the thesis's experiments (appendix A.3 examples 1-5) and user scenarios.

A scenario is a TOML file (see ``harness/scenarios/*.toml`` and README "Writing a scenario").
Quantities are a number in SI units or a string ``"value unit"`` (``"-30 deg"``, ``"5 ms"``).
Every error (unknown key, wrong unit, impossible value) raises :class:`ScenarioError` naming the
file and the line.
"""
from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

SCENARIO_DIR = Path(str(resources.files("harness").joinpath("scenarios")))

#: unit name -> (SI unit, factor to SI)
UNITS = {"s": ("s", 1.0), "ms": ("s", 1e-3), "min": ("s", 60.0),
         "rad": ("rad", 1.0), "deg": ("rad", math.pi / 180),
         "kg": ("kg", 1.0), "t": ("kg", 1000.0),
         "m": ("m", 1.0), "cm": ("m", 1e-2), "mm": ("m", 1e-3),
         "N.m": ("N.m", 1.0), "N.m.s/rad": ("N.m.s/rad", 1.0)}

#: key -> SI unit of the quantity ("1": dimensionless, plain numbers only)
_TOP = {"name": str, "description": str, "duration": "s", "step": "s", "record_interval": "s"}
_JOYSTICK = {"instants": "s", "offset": "s", "values": "1", "accelerator": "1", "linear": "1", "turn": "1"}
_CHANNEL = {"instants": "s", "values": "1"}
_TABLES = {"joystick", "arm", "load", "terrain", "plant", "pid", "drivetrain"}


class ScenarioError(ValueError):
    """A scenario file is invalid; ``str()`` is ``file:line: message``."""


@dataclasses.dataclass
class Scenario:
    """A loaded scenario. Times in s, angles in rad, masses in kg, lengths in m.

    joystick: channel ("accelerator", "linear", "turn") -> (instants, values) breakpoints of a
    piecewise-linear signal (held constant outside). terrain_planes: None for one plane
    (terrain_normal, terrain_offset), else ``[(normal, offset, region or None), ...]``.
    plant, pid, drivetrain: FMU parameter overrides (variable name -> value).
    """

    name: str
    description: str
    duration: float
    step: float
    record_interval: float
    joystick: dict
    arm_reference: float
    load_mass: float
    terrain_normal: tuple
    terrain_offset: float
    terrain_planes: list | None
    plant: dict
    pid: dict
    drivetrain: dict
    source: Path | None = None

    def inputs_at(self, t: float) -> dict:
        """System input values (harness.system.SSMM_INPUTS names) at time t."""
        return {name: float(values[0]) for name, values in self.inputs_on(np.array([t])).items()}

    def inputs_on(self, times) -> dict:
        """System input values at an array of times: name -> array (one interpolation per
        signal for a whole run, instead of one per step)."""
        times = np.asarray(times, dtype=float)
        out = {f"joystick.{ch}": np.interp(times, *self.joystick[ch]) for ch in ("accelerator", "linear", "turn")}
        out["arm.reference"] = np.full(times.shape, self.arm_reference)
        for axis, value in zip("xyz", self.terrain_normal):
            out[f"terrain.normal.{axis}"] = np.full(times.shape, float(value))
        out["terrain.offset"] = np.full(times.shape, self.terrain_offset)
        return out


class _Reader:
    """Reads values from the parsed TOML and reports errors with file and line."""

    def __init__(self, path: Path, text: str):
        self.path, self.lines = path, text.splitlines()

    def line_of(self, table, key=None):
        """Line of ``key`` in ``[table]`` (or of the table header); 1 if not found."""
        in_table = table is None
        for n, line in enumerate(self.lines, 1):
            stripped = line.strip()
            if stripped.startswith("["):
                in_table = stripped.strip("[]").strip() == table
                if in_table and key is None:
                    return n
            elif in_table and key and re.match(rf"{re.escape(key)}\s*=", stripped):
                return n
        if table and "." in table:  # an inline table: point at its key in the parent table
            parent, _, child = table.rpartition(".")
            return self.line_of(parent, child)
        return 1 if key is None or table is None else self.line_of(table)

    def fail(self, table, key, message):
        raise ScenarioError(f"{self.path}:{self.line_of(table, key)}: {message}")

    def check_keys(self, table, data, allowed):
        for key in data:
            if key not in allowed:
                where = f"[{table}]" if table else "the top level"
                self.fail(table, key, f"unknown key {key!r} in {where} (allowed: {', '.join(sorted(allowed))})")

    def quantity(self, table, key, value, unit):
        """A number in SI ``unit`` from a number or a "value unit" string."""
        label = f"{table}.{key}" if table else key
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            self.fail(table, key, f"{label} must be a number or a 'value unit' string, got {value!r}")
        if isinstance(value, str):
            m = re.fullmatch(r"\s*([-+0-9.eE]+)\s*([A-Za-z./0-9]+)\s*", value)
            if not m:
                self.fail(table, key, f"{label} = {value!r}: expected 'value unit', e.g. '14 s'")
            number, given = m.groups()
            if given not in UNITS or UNITS[given][0] != unit:
                ok = [u for u, (si, _) in UNITS.items() if si == unit] or ["none (a plain number)"]
                self.fail(table, key, f"{label} = {value!r}: wrong unit {given!r}, expected one of {', '.join(ok)}")
            try:
                value = float(number) * UNITS[given][1]
            except ValueError:
                self.fail(table, key, f"{label} = {value!r}: {number!r} is not a number")
        value = float(value)
        if not math.isfinite(value):
            self.fail(table, key, f"{label} must be finite, got {value!r}")
        return value

    def array(self, table, key, value, unit):
        if not isinstance(value, list) or not value:
            self.fail(table, key, f"{table}.{key} must be a non-empty list")
        return np.array([self.quantity(table, key, v, unit) for v in value])

    def require(self, cond, table, key, message):
        if not cond:
            self.fail(table, key, message)


def _profile(r, table, data, offset):
    instants = r.array(table, "instants", data["instants"], "s") + offset
    values = r.array(table, "values", data["values"], "1")
    r.require(len(instants) == len(values), table, "values",
              f"[{table}] instants and values need the same length ({len(instants)} vs {len(values)})")
    r.require(np.all(np.diff(instants) > 0), table, "instants", f"[{table}] instants must increase")
    return instants, values


def load_scenario(path) -> Scenario:
    """Load and validate a scenario file (a path, or the name of a shipped scenario)."""
    path = find_scenario(path)
    text = path.read_text()
    r = _Reader(path, text)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    r.check_keys(None, data, set(_TOP) | _TABLES)
    for key, kind in _TOP.items():
        if kind is str and key in data and not isinstance(data[key], str):
            r.fail(None, key, f"{key} must be a string")
    duration = r.quantity(None, "duration", data.get("duration", 10.0), "s")
    step = r.quantity(None, "step", data.get("step", 1e-3), "s")
    record = r.quantity(None, "record_interval", data.get("record_interval", 5e-3), "s")
    r.require(duration > 0, None, "duration", f"duration must be positive, got {duration} s")
    r.require(0 < step <= duration, None, "step", f"step must be in (0, duration], got {step} s")
    r.require(record >= step, None, "record_interval", f"record_interval ({record} s) must be >= step ({step} s)")

    js = data.get("joystick", {})
    r.check_keys("joystick", js, set(_JOYSTICK) | {"accelerator", "linear", "turn"})
    offset = r.quantity("joystick", "offset", js.get("offset", 0.0), "s")
    base = _profile(r, "joystick", js, offset) if "instants" in js else (np.array([0.0]), np.array([1.0]))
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

    arm = data.get("arm", {})
    r.check_keys("arm", arm, {"reference"})
    arm_reference = r.quantity("arm", "reference", arm.get("reference", "-30 deg"), "rad")
    load = data.get("load", {})
    r.check_keys("load", load, {"mass"})
    load_mass = r.quantity("load", "mass", load.get("mass", 0.0), "kg")
    r.require(load_mass >= 0, "load", "mass", f"load mass must be >= 0, got {load_mass} kg")

    terrain = data.get("terrain", {})
    r.check_keys("terrain", terrain, {"normal", "offset", "plane"})
    normal = tuple(float(v) for v in terrain.get("normal", (0.0, 0.0, 1.0)))
    r.require(len(normal) == 3 and np.linalg.norm(normal) > 0, "terrain", "normal",
              f"terrain normal must be 3 numbers, not all zero, got {terrain.get('normal')!r}")
    t_offset = r.quantity("terrain", "offset", terrain.get("offset", 0.0), "m")
    planes = None
    if "plane" in terrain:
        planes = []
        for k, p in enumerate(terrain["plane"]):
            r.check_keys("terrain.plane", p, {"normal", "offset", "region"})
            n = tuple(float(v) for v in p.get("normal", (0, 0, 1)))
            r.require(len(n) == 3 and np.linalg.norm(n) > 0, "terrain.plane", "normal",
                      f"terrain plane {k + 1}: normal must be 3 numbers, not all zero")
            region = p.get("region")
            r.require((region is None) == (k == 0), "terrain.plane", "region",
                      f"terrain plane {k + 1}: the first plane is the default (no region), later ones need a region")
            if region is not None:
                region = [r.quantity("terrain.plane", "region", v, "m") for v in region]
                r.require(len(region) == 4 and region[0] < region[1] and region[2] < region[3],
                          "terrain.plane", "region", f"terrain plane {k + 1}: region = [xmin, xmax, ymin, ymax]")
            planes.append((n, r.quantity("terrain.plane", "offset", p.get("offset", 0.0), "m"), region))

    sections = {}
    for table in ("plant", "pid", "drivetrain"):
        params = data.get(table, {})
        for key, value in params.items():
            r.require(isinstance(value, (int, float, str, bool)), table, key,
                      f"{table}.{key} must be a number, string or boolean")
        sections[table] = dict(params)
    return Scenario(name=data.get("name", path.stem), description=data.get("description", ""),
                    duration=duration, step=step, record_interval=record, joystick=joystick,
                    arm_reference=arm_reference, load_mass=load_mass, terrain_normal=normal,
                    terrain_offset=t_offset, terrain_planes=planes, source=path, **sections)


def find_scenario(name_or_path) -> Path:
    """The file of a scenario given as a path or as the name of a shipped scenario."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return p
    shipped = SCENARIO_DIR / f"{name_or_path}.toml"
    if shipped.exists():
        return shipped
    raise ScenarioError(f"no scenario {name_or_path!r}: not a file, and not one of {', '.join(list_scenarios())}")


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
