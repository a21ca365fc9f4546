"""The divergence guard: the bounds a simulated state must keep, derived from the machine.

After every step the simulator checks its end state (compiled, :mod:`ssmm_core.kernels.guard`,
the same code in the FMU's compiled step and in ``Simulator.advance``); a step that breaks a
bound is refused like a non-finite one (``simulator.DivergenceError``, the state kept at the last
good one). The bounds (docs/using.md, "When a run diverges"):

- **penetration**: no contact point in contact deeper than ``PENETRATION_FRACTION`` of the
  wheel radius (the static sinkage a machine file may have is at most a quarter of it);
- **speed**: the base no faster than ``SPEED_MULTIPLE`` times what the drive can give (its top
  speed, or the free wheel's rate under its torque limit against its joint friction, Tmax / c,
  times the radius: the larger) plus what falling from the highest point reached gives,
  ``sqrt(2 |g| dz)``; **spin**: the base's angular speed and every revolute joint's rate no more
  than that speed over the wheel radius (a prismatic joint's rate: the speed). Checked only
  when the drive is known (the plant: the machine file's ``[drivetrain]``);
- **energy**: the kinetic plus gravitational energy no more than at the start plus the work
  the joint torques put in (tau times the joint's travel over each step, the torque held) plus
  ``ENERGY_MARGIN_RADII`` times the weight times the wheel radius plus ``ENERGY_WORK_FRACTION``
  of the gross work plus ``ENERGY_RELATIVE`` of the energy (the integrator's error and the
  springs' energy at the start): joint
  friction, contact damping and Coulomb friction only take energy out;
- **finite**: every state value finite (the integrators' own check).

The energy and height references are taken at the first step's start, and again after
``Simulator.set_state`` (an FMU state restored): the guard never changes an accepted state, so
a restored run continues bit-identically.
"""
from __future__ import annotations

import dataclasses
import math
import re

import numpy as np

from ..kernels import guard as _k

#: deepest a contact point may be in the ground, as a fraction of the wheel radius (1: a wheel
#: sunk to its hub)
PENETRATION_FRACTION = 1.0
#: fastest the base may go, as a multiple of what the drive can give (plus the fall's speed)
SPEED_MULTIPLE = 3.0
#: energy the guard allows beyond the start's and the work put in, in weight x wheel radii
ENERGY_MARGIN_RADII = 1.0
#: and as a fraction of the gross work put in (``|tau dq|`` summed)
ENERGY_WORK_FRACTION = 0.25
#: and as a fraction of the energy's magnitude (the integrators' round-off and drift where there
#: is no weight: a free-floating body)
ENERGY_RELATIVE = 0.01
#: the word a refused step's message starts its verdict with (the harness looks for it)
DIVERGED = "diverged"


@dataclasses.dataclass(frozen=True)
class Bounds:
    """The guard's bounds: ``depth`` (m), ``speed`` (m/s, what the drive can give times
    SPEED_MULTIPLE; inf: speed and spin not checked), ``margin`` (J), ``work_fraction`` (-),
    ``radius`` (m), ``gravity`` (m/s^2, F0), ``relative`` (-, of the energy); ``enabled``
    False: nothing checked."""

    depth: float
    speed: float
    margin: float
    work_fraction: float
    radius: float
    gravity: tuple
    relative: float = ENERGY_RELATIVE
    enabled: bool = True

    def write(self, block: np.ndarray) -> None:
        """Into a simulator's guard block (the sums reset: the next step takes its references)."""
        block[:] = 0.0
        g = np.asarray(self.gravity, dtype=float)
        norm = float(np.linalg.norm(g))
        block[_k.G_ENABLED] = 1.0 if self.enabled else 0.0
        block[_k.G_DEPTH], block[_k.G_SPEED], block[_k.G_MARGIN] = self.depth, self.speed, self.margin
        block[_k.G_WORK_FRACTION], block[_k.G_RADIUS], block[_k.G_GRAVITY] = self.work_fraction, self.radius, norm
        block[_k.G_UP:_k.G_UP + 3] = -g / norm if norm > 0 else (0.0, 0.0, 1.0)
        block[_k.G_RELATIVE] = self.relative


def drive_speed(model, t_max: float | None, top_speed: float | None = None) -> float | None:
    """What the drive can give (m/s): the larger of its top speed and the free wheel's terminal
    rim speed under its torque limit, t_max / c * R (c the wheels' joint friction); None when
    neither is known."""
    speeds = [float(top_speed)] if top_speed else []
    friction = [model.joint_friction[b - 1] for b in model.wheel_bodies]
    if t_max and friction and min(friction) > 0:
        speeds.append(float(t_max) / min(friction) * model.wheel_radius)
    return max(speeds) if speeds else None


def bounds(model, drive: float | None = None) -> Bounds:
    """The bounds of ``model`` (a Model) with a drive that can give ``drive`` m/s
    (:func:`drive_speed`; None: speed and spin not checked). A model without wheels is not
    guarded (the bounds are in wheel radii) beyond the finite check."""
    radius = float(model.wheel_radius)
    g = tuple(float(v) for v in model.gravity)
    weight = model.total_mass * float(np.linalg.norm(g))
    speed = SPEED_MULTIPLE * drive if drive else math.inf
    return Bounds(PENETRATION_FRACTION * radius, speed, ENERGY_MARGIN_RADII * weight * radius, ENERGY_WORK_FRACTION,
                  radius, g, enabled=radius > 0)


def machine_drive_speed(model, params: dict) -> float | None:
    """:func:`drive_speed` of a machine file's ``[drivetrain]`` table (``t_max``, ``top_speed``)."""
    table = params.get("drivetrain", {})
    return drive_speed(model, table.get("t_max"), table.get("top_speed"))


def reason(block: np.ndarray, model) -> str:
    """The verdict of a guard block (after a refused step) in words."""
    code, value, bound, where = (block[_k.G_CODE], block[_k.G_VALUE], block[_k.G_BOUND], int(block[_k.G_WHERE]))
    if code == _k.GUARD_DEPTH:
        body = model.body_names[model.contact_body[where]]
        return (f"contact point {where} (on {body}) {value:.3g} m deep in the ground, beyond {bound:.3g} m "
                f"({PENETRATION_FRACTION:g} of the wheel radius)")
    if code == _k.GUARD_SPEED:
        return (f"base speed {value:.3g} m/s beyond {bound:.3g} m/s ({SPEED_MULTIPLE:g} x what the drive can give, "
                "plus the speed of a fall from the highest point reached)")
    if code == _k.GUARD_SPIN:
        what = "the base" if where == 0 else f"joint of {model.body_names[where]}"
        return (f"{what} spinning at {value:.3g} rad/s (or m/s) beyond {bound:.3g} (the speed bound over the "
                "wheel radius)")
    if code == _k.GUARD_ENERGY:
        return (f"mechanical energy grew by {value:.3g} J more than the joint torques put in, beyond the margin "
                f"{bound:.3g} J")
    return "state became non-finite"


def state_summary(t: float, y: np.ndarray) -> str:
    """The last good state in one line: time, base position, speed and angular speed."""
    with np.errstate(all="ignore"):  # a state at the edge of overflow is still summarised
        speed, spin = float(np.linalg.norm(y[10:13])), float(np.linalg.norm(y[7:10]))
    return (f"t = {t:.6g} s, x = {y[4]:.6g} m, y = {y[5]:.6g} m, z = {y[6]:.6g} m, speed = {speed:.6g} m/s, "
            f"spin = {spin:.6g} rad/s")


_SUMMARY = re.compile(r"(t|x|y|z|speed|spin) = (-?[0-9.eE+-]+|nan|inf|-inf) (?:s|m|m/s|rad/s)\b")


def parse_summary(text: str) -> dict:
    """The values of a :func:`state_summary` found in ``text`` (after 'last good state'), in SI units."""
    tail = text.split("last good state", 1)[-1]
    return {name: float(value) for name, value in _SUMMARY.findall(tail)}


def message(reason_text: str, t_failed: float, summary: str) -> str:
    """The one-line message of a refused step."""
    return f"{DIVERGED} at t = {t_failed:.6g} s: {reason_text}; last good state {summary}"


_MESSAGE = re.compile(DIVERGED + r" at t = ([^ ]+) s: (.*?); last good state ")


def parse_message(text: str):
    """``(reason, t, last_good, summary)`` of the first :func:`message` in ``text`` (an FMU's
    log line): the reason, the time (s) the bound was broken, the last good state as a dict of
    :func:`state_summary`'s values and as its text; None if ``text`` holds none."""
    found = _MESSAGE.search(text)
    if found is None:
        return None
    summary = text[found.end():].split(";", 1)[0].strip()
    return found.group(2), float(found.group(1)), parse_summary("last good state " + summary), summary
