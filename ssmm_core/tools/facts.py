"""What a machine file makes: its facts, without running anything (``ssmm machines FILE``).

:func:`facts` lists, for a validated :class:`~ssmm_core.parsers.machine.Machine`: the masses (total,
base, wheels, arm), the base's centre of mass and inertia tensor, the wheels (count, per side,
radius, width, track, wheelbase, spin inertia), the arm's joints, the IMU site and, with
``loads``, the static wheel loads at rest on flat ground (:func:`static_loads`: the start's
equilibrium, ``ssmm_core.engine.equilibrium.solve``; the compiled contact kernels, about a second once
compiled).
"""
from __future__ import annotations

import numpy as np

from ..engine import inertia as _inertia
from ..engine.equilibrium import centre_of_mass


def static_loads(model) -> tuple:
    """(per-wheel normal loads (N), the machine's weight (N), the equilibrium) at rest on flat
    ground, the arm at its initial angles."""
    from ..engine import dynamics as dyn, equilibrium
    from ..engine.contact import Terrain, contact_forces
    from ..engine.simulator import StateLayout

    eq = equilibrium.solve(model)
    s = StateLayout(model)
    contacts, _, _ = contact_forces(model, dyn.Data(model), eq.y[s.base], eq.y[s.q], np.zeros(model.n_joints),
                                    eq.y[s.deformation], Terrain.flat())
    loads = np.array([contacts.set_normal_force(f"wheel[{k}]") for k in range(1, len(model.wheel_bodies) + 1)])
    return loads, model.total_mass * float(np.linalg.norm(model.gravity)), eq


def _fmt(v, digits=6):
    return "[" + ", ".join(f"{x:.{digits}g}" for x in v) + "]"


def facts(machine, loads=True) -> list:
    """(label, text) pairs describing ``machine`` (module docstring)."""
    m, p = machine.model, machine.params
    masses = [float(I[3, 3]) for I in m.inertia]
    wheel_mass = sum(masses[b] for b in m.wheel_bodies)
    arm_mass = sum(masses[b] for b in m.arm_bodies)
    base = p["base"]
    Ic = m.inertia[0][:3, :3] - masses[0] * _skew2(np.asarray(base["com"], float))
    w = p["wheels"]
    pos = np.array(w["positions"], float)
    right, left = machine.side_wheels("right"), machine.side_wheels("left")
    track = float(pos[[k - 1 for k in left], 1].mean() - pos[[k - 1 for k in right], 1].mean())
    wheelbase = float(pos[:, 0].max() - pos[:, 0].min())
    spin = _inertia.wheel_spin_inertia(w)
    com = centre_of_mass(m, np.r_[1.0, np.zeros(12)], m.q0)  # the base at the F0 origin, level: in F1
    out = [("machine", f"{machine.name} ({machine.ref})"),
           ("mass", f"{m.total_mass:.6g} kg: base {masses[0]:.6g}, wheels {wheel_mass:.6g} "
                    f"({len(m.wheel_bodies)} x {wheel_mass / len(m.wheel_bodies):.6g}), arm {arm_mass:.6g}"),
           ("centre of mass", f"{_fmt(com)} m in F1 (the whole machine, arm at its initial angles); base "
                              f"{_fmt(base['com'])}"),
           ("base inertia", f"{_fmt(_inertia.six(Ic))} kg m^2 [ixx, iyy, izz, ixy, ixz, iyz] about its centre of mass"
                            + ("" if "inertia" in base else " (uniform box of [base] size)")),
           ("wheels", f"{len(m.wheel_bodies)}: {len(right)} right + {len(left)} left, axles "
                      f"{len(set(machine.axles))}; {', '.join(machine.wheel_names)}"),
           ("wheel", f"radius {m.wheel_radius:g} m, width {float(w['width']):g} m, spin inertia {spin:.6g} kg m^2"
                     + ("" if "inertia" in w else " (solid cylinder)")),
           ("track, wheelbase", f"{track:.6g} m, {wheelbase:.6g} m"),
           ("arm joints", f"{len(m.arm_bodies)}: " + ", ".join(
               f"{ax} {l:g} m {mass:g} kg" for ax, l, mass in zip(p["arm"]["axes"], p["arm"]["lengths"],
                                                                  p["arm"]["masses"]))),
           ("imu", f"{_fmt(machine.imu_position)} m on the base"),
           ("contact", f"{m.contact.law}, K {m.contact.K:.6g}, D {m.contact.D:.6g}, mu {m.contact.mu:g}, "
                       f"{machine.contact_points} points per rim"),
           ("drivetrain", machine.drivetrain_model)]
    if loads:
        wheel_loads, weight, eq = static_loads(m)
        share = ", ".join(f"{machine.wheel_names[k]} {f:.6g} N ({100 * f / weight:.1f} %)"
                          for k, f in enumerate(wheel_loads))
        out.append(("static wheel loads", f"{share}; sum {wheel_loads.sum():.6g} N against the weight {weight:.6g} N "
                                          f"(flat ground, at rest{'' if eq.found else ': ' + eq.message})"))
        out.append(("right / left", f"{100 * wheel_loads[[k - 1 for k in right]].sum() / weight:.1f} % / "
                                    f"{100 * wheel_loads[[k - 1 for k in left]].sum() / weight:.1f} % of the weight"))
    return out


def _skew2(c):
    """m (|c|^2 1 - c c^T) / m: the parallel-axis term of a unit mass at c."""
    return c @ c * np.eye(3) - np.outer(c, c)
