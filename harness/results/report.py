"""Validation report: the thesis's chapter-4 numbers against numbers computed from the runs.

``validation_rows(set_dir)`` computes the table (docs/conventions.md, "Validation targets") from the run
folders in ``set_dir`` (``straight``, ``straight_cp64``, ``straight_cp128``, ``turn``,
``turn_loaded``, ``straight_loaded``, ``circle``); ``write_report(set_dir)`` writes it as HTML with
the figures of :mod:`harness.results.plots`; ``report_single_run(run_dir)`` does the same for one run.
Every simulated number is computed here from results.csv; only the thesis values are constants.
"""
from __future__ import annotations

import dataclasses
import html
from pathlib import Path

import numpy as np

from harness.results import plots
from harness.results.plots import P

#: Thesis values (Aguilera-Marinovic 2014, chapter 4; docs/conventions.md, "Validation targets"):
#: key -> (text shown in the report, number compared against or None, unit).
THESIS = {
    "speed": ("≈ 1 m/s (§4.1, fig. 4.2)", 1.0, "m/s"),
    "distance": ("≈ 4 m (§4.1, fig. 4.2)", 4.0, "m"),
    "turn": ("37 ± 2 °/s (§4.1, fig. 4.3)", 37.0, "deg/s"),
    "turn_loaded": ("27 ± 2 °/s (§4.1, fig. 4.5)", 27.0, "deg/s"),
    "turn_change": ("≈ −10 °/s (37 → 27, §4.1)", -10.0, "deg/s"),
    "weight": ("35451.4 N; mean 35429.1 N (§4.2, fig. 4.10)", 35451.4, "N"),
    "normal_bound": {32: 0.3, 64: 0.3, 128: 0.1},  # % off the weight (§4.2: < 0.3 % n=32, < 0.1 % n=128)
    "bump": ("v·N/(2πr): 11.32 / 22.64 / 45.28 Hz at 1 m/s; FFT peaks 11.7 / 23.4 / 46.8 Hz (§4.2, fig. 4.11)",
             None, "Hz"),
    "arm_mode": ("≈ 3 Hz arm-controller mode (§4.2, fig. 4.11)", 3.0, "Hz"),
    "rear_front": ("rear ≈ 2 × front (§4.2, fig. 4.9)", 2.0, "-"),
    "outer_inner": ("outer wheels higher when turning (§4.2, fig. 4.9)", 1.0, "-"),
    "sag": ("≈ 0.5° (−14° → −14.5°, §4.4, fig. 4.14)", 0.5, "deg"),
    "arm_torque": ("(l/2)·cos θ·m·g ≈ 16.16 kN·m at −14.5°; simulated 16.14 kN·m (§4.4)", 16.16, "kN·m"),
    "kinematics": ("equal on each side (eq. 2.24, fig. 4.12, §4.3)", 0.0, "m/s"),
}

#: Acceptance bands used for the ok column (the thesis gives ± only for the turn rates). Distance:
#: ±25 %, because §4.1 puts the mismatch of the final displacements down to a ±1 s difference in
#: the manually issued stop command (±1 m at 1 m/s over ≈ 4 m).
TOLERANCE = {"speed": 0.10, "distance": 0.25, "turn": 2.0, "turn_change": 4.0, "bump": 0.10,
             "rear_front": (1.6, 2.4), "sag": (0.25, 1.0), "arm_torque": 0.02, "kinematics": 0.05}

#: how to produce a missing run (validation folder name -> command)
PRODUCE = {"straight": "ssmm run straight", "straight_cp64": "ssmm run straight --contact-points 64",
           "straight_cp128": "ssmm run straight --contact-points 128", "turn": "ssmm run turn",
           "turn_loaded": "ssmm run turn_loaded", "straight_loaded": "ssmm run straight_loaded",
           "circle": "ssmm run circle"}
CP_RUNS = {32: "straight", 64: "straight_cp64", 128: "straight_cp128"}


@dataclasses.dataclass
class Row:
    what: str
    thesis: str
    simulated: float | None
    unit: str
    difference: object = ""
    ok: bool | None = None
    note: str = ""
    why: str = ""  # why the row fails, when it does (the report shows it beside the row)
    kind: str = "thesis"  # "thesis": against the thesis's number; "facts": against the run's own machine file
    expected: float | None = None  # facts: the machine file's value (formula, statics) in ``unit``
    section: str = ""  # facts: the machine (and run) the row is about, the heading of its table


def _missing(what, key, unit, *runs):
    names = ", ".join(f"'{r}' ({PRODUCE.get(r, 'ssmm run ' + r)} --out <set>/{r})" for r in runs)
    return Row(what, THESIS[key][0], None, unit, "", None, f"run not present: {names}")


def _within(value, ref, rel):
    return bool(abs(value - ref) <= rel * abs(ref))


# ---------------------------------------------------------------------------------------------
# the rows (each takes {run name: loaded run})

def _straight_rows(runs):
    if "straight" not in runs:
        return [_missing("straight line, unloaded: steady speed", "speed", "m/s", "straight"),
                _missing("straight line, unloaded: distance travelled", "distance", "m", "straight")]
    run = runs["straight"]
    win = plots.steady_window(run, ("joystick.linear",))
    v = float(np.mean(run[P + "base.velocity_world.x"][plots.in_window(run, win)]))
    t_on = plots.motion_start(run, ("joystick.linear",))
    x = run[P + "base.position.x"]
    d = float(x[-1] - x[np.searchsorted(run["time"], t_on)])
    rows = [Row("straight line, unloaded: steady speed", THESIS["speed"][0], v, "m/s", v - 1.0,
                _within(v, 1.0, TOLERANCE["speed"]), f"mean base.velocity_world.x, t = {win[0]:.2f}-{win[1]:.2f} s"),
            Row("straight line, unloaded: distance travelled", THESIS["distance"][0], d, "m", d - 4.0,
                _within(d, 4.0, TOLERANCE["distance"]),
                f"final x minus x at joystick start (t = {t_on:.2f} s); band ±25 %: the thesis ascribes "
                f"±1 s of the stop command (±1 m) to manual triggering (§4.1)")]
    if "straight_loaded" in runs:
        lr = runs["straight_loaded"]
        lw = plots.steady_window(lr, ("joystick.linear",))
        vl = float(np.mean(lr[P + "base.velocity_world.x"][plots.in_window(lr, lw)]))
        rows.append(Row("straight line, 400 kg: steady speed", "slightly below unloaded (fig. 4.4)", vl, "m/s",
                        vl - v, bool(vl <= v), "difference: loaded − unloaded"))
    return rows


def _turn_rate(run):
    win = plots.steady_window(run, ("joystick.turn",), settle=1.5)
    w = plots.yaw_rate(run)[plots.in_window(run, win)]
    return float(np.degrees(np.mean(np.abs(w)))), win


def _turn_rows(runs):
    rows, rates = [], {}
    for name, key, label in (("turn", "turn", "unloaded"), ("turn_loaded", "turn_loaded", "400 kg")):
        what = f"in-place turn rate, {label}"
        if name not in runs:
            rows.append(_missing(what, key, "deg/s", name))
            continue
        rates[name], win = _turn_rate(runs[name])
        ref = THESIS[key][1]
        rows.append(Row(what, THESIS[key][0], rates[name], "deg/s", rates[name] - ref,
                        bool(abs(rates[name] - ref) <= TOLERANCE["turn"]),
                        f"mean |yaw rate|, t = {win[0]:.2f}-{win[1]:.2f} s"))
    what = "turn rate change with 400 kg (loaded − unloaded)"
    if len(rates) < 2:
        rows.append(_missing(what, "turn_change", "deg/s", *[n for n in ("turn", "turn_loaded") if n not in rates]))
    else:
        dd = rates["turn_loaded"] - rates["turn"]
        rows.append(Row(what, THESIS["turn_change"][0], dd, "deg/s", dd + 10.0,
                        bool(abs(dd + 10.0) <= TOLERANCE["turn_change"])))
    return rows


def _steady_force(run):
    win = plots.steady_window(run, ("joystick.linear",))
    sel = plots.in_window(run, win)
    return run["time"][sel], run[P + "contact.total_normal_force"][sel], float(np.mean(plots.speed(run)[sel]))


def _normal_force_rows(runs):
    rows, ripple = [], {}
    for n_cp, name in CP_RUNS.items():
        what = f"total normal force in motion, {n_cp} CPs: mean vs weight"
        bound = THESIS["normal_bound"][n_cp]
        if name not in runs:
            rows.append(dataclasses.replace(_missing(what, "weight", "N", name),
                                            thesis=f"{THESIS['weight'][0]}; < {bound} % off"))
            continue
        _, f, _ = _steady_force(runs[name])
        weight = plots.machine_of(runs[name])["weight"]
        rel = 100.0 * (np.mean(f) - weight) / weight
        ripple[n_cp] = float(np.std(f))
        rows.append(Row(what, f"{THESIS['weight'][0]}; < {bound} % off", float(np.mean(f)), "N",
                        f"{rel:+.3f} %", bool(abs(rel) < bound),
                        f"weight m·g = {weight:.1f} N (ssmm_core model); ripple std {ripple[n_cp]:.0f} N"
                        + ("; thesis gives no bound for 64 CPs, the 32-CP bound is used" if n_cp == 64 else "")))
    prev = None
    for n_cp in CP_RUNS:
        if n_cp in ripple:
            ok = None if prev is None else bool(ripple[n_cp] < ripple[prev])
            rows.append(Row(f"total normal force ripple (std), {n_cp} CPs", "falls as CPs rise (fig. 4.10)",
                            ripple[n_cp], "N", "" if prev is None else ripple[n_cp] - ripple[prev], ok,
                            "" if prev is None else f"difference to {prev} CPs"))
            prev = n_cp
    return rows


def _bump_rows(runs):
    rows = []
    for n_cp, name in CP_RUNS.items():
        what = f"contact bumping frequency, {n_cp} CPs: FFT peak (5-60 Hz)"
        if name not in runs:
            rows.append(_missing(what, "bump", "Hz", name))
            continue
        t, f, v = _steady_force(runs[name])
        n = runs[name]["n_cp"]
        freq, amp = plots.spectrum(t, f)
        peak = plots.peak_frequency(freq, amp, (5.0, 60.0))
        r = plots.machine_of(runs[name])["wheel_radius"]
        expected = plots.bump_frequency(v, n, r)
        rows.append(Row(what, THESIS["bump"][0], peak, "Hz", f"{peak - expected:+.2f} Hz vs v·N/(2πr) = {expected:.2f} Hz",
                        _within(peak, expected, TOLERANCE["bump"]),
                        f"v = {v:.3f} m/s (mean in window), N = {n}, r = {r:g} m"))
        if n_cp == 32:
            low = plots.peak_frequency(freq, amp, (1.0, 5.0))
            rows.append(Row("total normal force: low-frequency (arm) peak, 1-5 Hz", THESIS["arm_mode"][0], low,
                            "Hz", low - 3.0, None, "informational"))
    return rows


def _load_rows(runs):
    rows = []
    if "straight" not in runs:
        rows.append(_missing("load distribution at rest: rear / front normal force", "rear_front", "-", "straight"))
    else:
        run = runs["straight"]
        win = plots.rest_window(run)
        sel = plots.in_window(run, win)
        mach = plots.machine_of(run)
        nf = {k: float(np.mean(run[P + f"wheel[{k}].normal_force"][sel])) for k in mach["wheels"]}
        front_axle, rear_axle = min(mach["axles"]), max(mach["axles"])
        rear = sum(nf[k] for k in mach["wheels"] if mach["axles"][k - 1] == rear_axle)
        ratio = rear / sum(nf[k] for k in mach["wheels"] if mach["axles"][k - 1] == front_axle)
        lo, hi = TOLERANCE["rear_front"]
        statics = plots.static_rear_front(float(np.mean(run[P + f"{mach['arm']}.angle"][sel])), run["load_mass"],
                                          run.get("machine"))
        rows.append(Row("load distribution at rest: rear / front normal force", THESIS["rear_front"][0], ratio, "-",
                        ratio - 2.0, bool(lo <= ratio <= hi),
                        f"(N2 + N4)/(N1 + N3), straight run, t = {win[0]:.2f}-{win[1]:.2f} s; statics of the "
                        f"appendix A.3 masses and positions on rigid ground give {statics:.2f}",
                        f"the thesis's own masses and positions (appendix A.3) give {statics:.2f} on rigid "
                        f"ground: its figure's ≈ 2 is not what its model's mass distribution gives; the "
                        f"compliant contact adds {ratio - statics:+.2f}"))
    for name in ("circle", "turn"):
        what = f"load transfer when turning ({name}): outer / inner side normal force"
        if name not in runs:
            if name == "circle":
                rows.append(_missing(what, "outer_inner", "-", name))
            continue
        run = runs[name]
        win = plots.steady_window(run, settle=1.5)
        clockwise = np.mean(plots.yaw_rate(run)[plots.in_window(run, win)]) < 0  # turning right: left is outer
        sides = plots.machine(ref=run.get("machine"))["side_wheels"]

        def outer_over_inner(window):
            sel = plots.in_window(run, window)
            right, left = (np.mean(sum(run[P + f"wheel[{k}].normal_force"][sel] for k in sides[side]))
                           for side in ("right", "left"))
            return float(left / right if clockwise else right / left)

        # judged in absolute terms (a symmetric machine has outer/inner = 1 at rest); the ratio
        # to rest is shown too, for a machine that is not (the thesis-script contact layout)
        turning, rest = outer_over_inner(win), outer_over_inner(plots.rest_window(run))
        # the thesis's claim is the centrifugal roll of a turn along an arc (fig. 4.9); an in-place
        # turn has no centrifugal acceleration, so that row is shown, not judged
        arc = name == "circle"
        why = (f"the machine is not left/right symmetric: at rest the outer side carries {rest:.2f} of the "
               f"inner side's load (the thesis-script contact layout loads the right side); the turn moves "
               f"{100 * (turning / rest - 1):+.1f} % of it to the outer side" if arc and turning <= 1.0 else "")
        rows.append(Row(what.replace(", relative to rest", ""),
                        THESIS["outer_inner"][0] if arc else "— (in-place: no centrifugal load transfer)",
                        turning, "-", turning - 1.0, bool(turning > 1.0) if arc else None,
                        f"outer/inner turning {turning:.4f}, at rest {rest:.4f} (ratio {turning / rest:.4f}); turning "
                        f"{'right' if clockwise else 'left'}: outer = "
                        f"{'left' if clockwise else 'right'} (wheels "
                        f"{', '.join(map(str, sides['left' if clockwise else 'right']))}), t = {win[0]:.2f}-{win[1]:.2f} s",
                        why))
    return rows


def _arm_rows(runs):
    if "straight" not in runs:
        return [_missing("arm sag while the base accelerates", "sag", "deg", "straight"),
                _missing("arm holding torque at rest", "arm_torque", "kN·m", "straight")]
    run = runs["straight"]
    t, q, ref = run["time"], run[P + f"{plots.machine_of(run)['arm']}.angle"], run["arm.reference"]
    t_on = plots.motion_start(run, ("joystick.linear",))
    win = plots.steady_window(run, ("joystick.linear",))
    v = run[P + "base.velocity_world.x"]
    v_ss = float(np.mean(v[plots.in_window(run, win)]))
    after = (t >= t_on) & (v >= 0.95 * v_ss)
    t_reach = float(t[np.argmax(after)]) if after.any() else win[0]
    acc = (t >= t_on) & (t <= t_reach)
    sag = float(np.degrees(np.max(np.abs(q[acc] - ref[acc]))))
    lo, hi = TOLERANCE["sag"]
    rows = [Row("arm sag while the base accelerates", THESIS["sag"][0], sag, "deg", sag - 0.5, bool(lo <= sag <= hi),
                f"max |q − q_ref|, t = {t_on:.2f}-{t_reach:.2f} s (until 95 % of the steady speed)")]
    mach = plots.machine_of(run)
    for j, (expected, tau, theta) in enumerate(_holding_torques(run), 1):
        if tau is None:
            continue
        label = "mean |pid.torque|" if j == 1 else f"mean |{mach['pid_columns'][j - 1]}|, joint {j}"
        rows.append(Row(f"arm holding torque at rest, {label}", THESIS["arm_torque"][0], tau / 1e3, "kN·m",
                        f"{100 * (tau - expected) / expected:+.2f} % vs formula",
                        _within(tau, expected, TOLERANCE["arm_torque"]),
                        f"formula (static gravity torque of the arm's masses and geometry) at the run's elevation "
                        f"θ = {np.degrees(theta):.2f}°: {expected / 1e3:.2f} kN·m"))
    return rows


def _holding_torques(run) -> list:
    """(static gravity torque (N m), simulated mean ``|PID torque|`` (N m, None without the column),
    joint elevation above the horizon (rad)) of each arm joint over the run's rest window: the
    statics of the run's machine (:func:`harness.results.plots.static_arm_torques`: every link's
    mass and geometry, the load, the run's mean joint angles and base attitude at rest)."""
    mach = plots.machine_of(run)
    rest = plots.in_window(run, plots.rest_window(run))
    angles, quat = plots.run_rest_arm(run)
    statics = plots.static_arm_torques(run.get("machine"), run["load_mass"], angles, quat)
    pitch = float(np.mean(run[P + "base.pitch"][rest])) if P + "base.pitch" in run else 0.0
    out = []
    for j, (expected, column) in enumerate(zip(statics, mach["pid_columns"])):
        tau = float(np.mean(np.abs(run[column][rest]))) if column in run else None
        theta = -(mach["arm_pitch"] + pitch + float(np.sum(angles[:j + 1])))
        out.append((float(expected), tau, theta))
    return out


def _kinematics_rows(runs):
    """Eq. 2.24 and fig. 4.12: the wheels of one side roll at the same longitudinal speed. The
    wheel surface speeds r·q̇ come from the plant's wheel rates (the plant integrates them from the
    contact forces: nothing forces them equal), compared front against rear on each side while
    the machine turns steadily. The wheel-centre velocities v + ω × r are equal by construction
    (rigid base) and shown, not judged."""
    what = "wheel surface speed r·q̇ in the turn, front vs rear per side: max |r(q̇1 − q̇2)|, |r(q̇3 − q̇4)|"
    if "turn" not in runs:
        return [_missing(what, "kinematics", "m/s", "turn")]
    run = runs["turn"]
    mach = plots.machine_of(run)
    r = mach["wheel_radius"]
    sel = plots.in_window(run, plots.steady_window(run, ("joystick.turn",), settle=1.5))
    rate = {k: run[P + f"wheel[{k}].rate"][sel] for k in mach["wheels"]}
    dev = float(r * max(np.max(np.abs(rate[front] - rate[rear])) for side in ("right", "left")
                        for front, rear in zip(mach["side_wheels"][side], mach["side_wheels"][side][1:])))
    surface = float(r * np.mean([np.mean(np.abs(rate[k])) for k in rate]))
    band = TOLERANCE["kinematics"] * surface
    rows = [Row(what, THESIS["kinematics"][0], dev, "m/s", dev, bool(dev <= band),
                f"steady turn; band {100 * TOLERANCE['kinematics']:.0f} % of the mean surface speed {surface:.3f} m/s",
                "nothing couples the wheels of a side: the torque model drives each wheel with its own "
                "ramped torque (the hydrostatic default's chain case ties them, as on the machine)")]
    vel = plots.wheel_centre_velocities(run)
    centre = max(np.max(np.abs(vel[:, 0, 0] - vel[:, 1, 0])), np.max(np.abs(vel[:, 2, 0] - vel[:, 3, 0])),
                 np.max(np.abs(vel[:, 0, 1] - vel[:, 2, 1])), np.max(np.abs(vel[:, 1, 1] - vel[:, 3, 1])))
    rows.append(Row("wheel-centre velocities v + ω × r (eqs. 2.24-2.25)", "equal (rigid base)", float(centre), "m/s",
                    float(centre), None, "true by construction of a rigid base: shown, not judged"))
    return rows


ROW_GROUPS = (_straight_rows, _turn_rows, _normal_force_rows, _bump_rows, _load_rows, _arm_rows, _kinematics_rows)


# ---------------------------------------------------------------------------------------------
# another machine: its own facts (from its machine file), not judged against the thesis

def _fact(section, what, expected, simulated, unit, note="", relative=True) -> Row:
    """A facts row: the machine file's value, the run's, their difference (in % when ``relative``)."""
    if expected is None or simulated is None:
        difference = ""
    elif relative and expected:
        difference = f"{100 * (simulated - expected) / abs(expected):+.2f} %"
    else:
        difference = simulated - expected
    return Row(what, "", simulated, unit, difference, None, note, kind="facts", expected=expected, section=section)


def _run_values(run, component) -> dict:
    """A component's parameter values in a run: run.json's provenance (every parameter, defaults
    included) under what the system gave (``components``)."""
    meta = run["meta"]
    values = dict(meta.get("provenance", {}).get("components", {}).get(component, {}).get("parameters", {}) or {})
    values.update(meta.get("components", {}).get(component, {}).get("parameters", {}) or {})
    return values


def _section(run) -> str:
    try:
        mach = plots.machine_of(run)
    except (ValueError, OSError) as exc:  # the machine file is gone or broken: say which it was
        return f"{run.get('machine')} (cannot be loaded: {exc}), run {run['name']}"
    where = f"shipped ssmm_core/data/{Path(mach['path']).name}" if mach["ref"] in (None, mach["key"]) \
        else f"file {mach['path']}"
    return f"{mach['name']} ({where}), run {run['name']}"


def facts_rows(run) -> list[Row]:
    """The facts of a run of a machine other than the thesis's Cat 262C, each computed from the
    run's own machine file and compared with the run (no band: nothing here is the thesis's):
    weight and static wheel loads (``ssmm_core.engine.equilibrium.solve`` on the run's terrain), the
    static limits (``ssmm_core.engine.equilibrium.static_limits``), the top speed and the commanded
    speed, the contact bumping frequency v·N/(2πr) with the machine's wheel radius against the
    FFT peak, and the holding torque of every arm joint (static gravity torque of the machine's
    masses and geometry against the mean ``|PID torque|`` at rest)."""
    rows = []
    for group in (_weight_facts, _limit_facts, _speed_facts, _bump_facts, _holding_facts):
        try:
            rows += group(run)
        except (KeyError, ValueError, TypeError, IndexError) as exc:
            name = group.__name__.strip("_").replace("_facts", "")
            rows.append(Row(f"{name} facts", "", None, "", "", None, f"could not compute: {type(exc).__name__}: {exc}",
                            kind="facts", section=_section(run)))
    return rows


def _run_model(run):
    from harness.results.animate import run_model

    return run_model(run["meta"])[1]


def _weight_facts(run):
    section, mach = _section(run), plots.machine_of(run)
    win = plots.rest_window(run)
    sel = plots.in_window(run, win)
    at_rest = f"mean over the rest window t = {win[0]:.2f}-{win[1]:.2f} s"
    rows = [_fact(section, "weight m·g vs total normal force at rest", mach["weight"],
                  float(np.mean(run[P + "contact.total_normal_force"][sel])), "N",
                  f"m = {mach['total_mass']:.2f} kg (with {run['load_mass']:g} kg load), g = {mach['g']:g} m/s²; "
                  f"simulated: {at_rest}")]
    loads, how = _static_wheel_loads(run)
    for k in mach["wheels"]:
        column = P + f"wheel[{k}].normal_force"
        rows.append(_fact(section, f"static wheel load, wheel {k} ({mach['wheel_names'][k - 1]})",
                          None if loads is None else float(loads[k - 1]),
                          float(np.mean(run[column][sel])) if column in run else None, "N",
                          f"{how}; simulated: {at_rest}"))
    return rows


def _static_wheel_loads(run):
    """``(loads, how)``: each wheel's static load (N; None without an equilibrium) and where it
    comes from: the run's start as run.json records it (the equilibrium solved once, before the
    run), else (a run recorded before the start carried its wheel loads) solved here on the run's
    terrain with the arm at its mean angles at rest."""
    from ssmm_core.engine import equilibrium
    from ssmm_core.engine.contact import contact_forces
    from ssmm_core.engine.dynamics import Data
    from harness.results.animate import run_terrain

    start = run["meta"].get("initial_state", {})
    if start.get("equilibrium") and start.get("wheel_loads"):
        return start["wheel_loads"], ("the run's start: its static equilibrium on the run's terrain "
                                      "(ssmm_core.engine.equilibrium.solve: the compliant tyres share the load)")
    if start.get("start") == "equilibrium" and start.get("equilibrium") is False:
        return None, f"no static equilibrium: {start.get('message', '')}"
    model, terrain = _run_model(run), run_terrain(run)
    plant = _run_values(run, "plant")
    angles, _ = plots.run_rest_arm(run)
    eq = equilibrium.solve(model, terrain, (float(plant.get("initial.position.x", 0.0)),
                                            float(plant.get("initial.position.y", 0.0))),
                           float(plant.get("initial.yaw", 0.0)), angles)
    if not eq.found:
        return None, f"no static equilibrium: {eq.message}"
    nj = model.n_joints
    y = eq.y
    contacts, _, _ = contact_forces(model, Data(model), y[:13], y[13:13 + nj], np.zeros(nj), y[13 + 2 * nj:], terrain)
    loads = [float(contacts.set_normal_force(f"wheel[{k}]")) for k in range(1, len(model.wheel_bodies) + 1)]
    return loads, ("static equilibrium on the run's terrain (ssmm_core.engine.equilibrium.solve: the compliant "
                   "tyres share the load), arm at its mean angles at rest")


def _limit_facts(run):
    from ssmm_core.engine import equilibrium

    section = _section(run)
    angles, _ = plots.run_rest_arm(run)
    limits = equilibrium.static_limits(_run_model(run), angles).degrees()
    what = {"friction": "static limit: sliding, atan(μ)", "tip_backward": "static limit: tipping backward (facing uphill)",
            "tip_forward": "static limit: tipping forward (facing downhill)",
            "tip_sideways": "static limit: tipping sideways (across the slope)"}
    return [_fact(section, what[k], float(v), None, "deg",
                  "ssmm_core.engine.equilibrium.static_limits: the slope angle at which the machine at rest slides or "
                  "tips (mass properties, arm at its mean angles at rest, the run's μ)") for k, v in limits.items()]


def _speed_facts(run):
    from ssmm_core.parsers import machine as machines

    section = _section(run)
    m = machines.load(run.get("machine"))
    drive = {name: spec[1] for name, spec in m.drivetrain_parameters().items()}
    drive.update({k: v for k, v in _run_values(run, "drivetrain").items() if v is not None})
    model = str(drive.get("model") or m.drivetrain_model)
    if model != "hydrostatic" or drive.get("top_speed") is None:
        return [_fact(section, "top speed", None, None, "m/s", f"the {model} drivetrain sets torques, not a speed")]
    top = float(drive["top_speed"])
    rows = [_fact(section, "top speed (drivetrain top_speed, accelerator 1)", top, None, "m/s",
                  "[drivetrain] top_speed of the machine file (or the run's override)")]
    win = plots.steady_window(run, ("joystick.linear",))
    if win is not None:
        sel = plots.in_window(run, win)
        acc = float(np.mean(run["joystick.accelerator"][sel])) if "joystick.accelerator" in run else 1.0
        lin = float(np.mean(np.abs(run["joystick.linear"][sel])))
        v = float(np.mean(plots.speed(run)[sel]))
        rows.append(_fact(section, "steady speed vs top_speed × accelerator × |linear|", top * acc * lin, v, "m/s",
                          f"accelerator {acc:g}, linear {lin:g}; simulated: mean horizontal speed, t = "
                          f"{win[0]:.2f}-{win[1]:.2f} s"))
    return rows


def bump_window(run):
    """(window, speed v (m/s), what v is) of a run's steady motion for the bumping frequency: the
    held linear command (v the mean base speed), else a held turn (v the wheels' mean rim speed
    ``r·|q̇|``); None without either."""
    mach = plots.machine_of(run)
    win = plots.steady_window(run, ("joystick.linear",))
    if win is not None:
        return win, float(np.mean(plots.speed(run)[plots.in_window(run, win)])), "v"
    win = plots.steady_window(run, ("joystick.turn",), settle=1.5)
    if win is None:
        return None
    sel = plots.in_window(run, win)
    rim = float(np.mean([np.mean(np.abs(run[P + f"wheel[{k}].rate"][sel])) for k in mach["wheels"]]))
    return win, rim * mach["wheel_radius"], "r·|q̇|"


def _bump_facts(run):
    section, mach = _section(run), plots.machine_of(run)
    found = bump_window(run)
    r, n = mach["wheel_radius"], run["n_cp"]
    if found is None or found[1] < 0.05:
        return [_fact(section, "contact bumping frequency v·N/(2πr)", None, None, "Hz",
                      f"no steady motion in this run (r = {r:g} m, N = {n})")]
    win, v, what = found
    sel = plots.in_window(run, win)
    t, f = run["time"][sel], run[P + "contact.total_normal_force"][sel]
    expected = plots.bump_frequency(v, n, r)
    nyquist = 0.5 / float(np.median(np.diff(t)))
    band = (0.5 * expected, min(1.9 * expected, nyquist))
    freq, amp = plots.spectrum(t, f)
    peak = plots.peak_frequency(freq, amp, band) if band[0] < band[1] else None
    return [_fact(section, f"contact bumping frequency, {n} CPs: FFT peak vs {what}·N/(2πr)", expected, peak, "Hz",
                  f"{what} = {v:.3f} m/s (mean, t = {win[0]:.2f}-{win[1]:.2f} s), N = {n}, r = {r:g} m (the machine "
                  f"file's wheel radius); FFT of the total normal force, peak in {band[0]:.1f}-{band[1]:.1f} Hz")]


def _holding_facts(run):
    section, mach = _section(run), plots.machine_of(run)
    torques = _holding_torques(run)
    big = max(e for e, _, _ in torques) >= 1e3
    scale, unit = (1e3, "kN·m") if big else (1.0, "N·m")
    rows = []
    for j, (expected, tau, theta) in enumerate(torques, 1):
        rows.append(_fact(section, f"arm joint {j} holding torque at rest: mean |{mach['pid_columns'][j - 1]}| vs "
                          f"static gravity torque", expected / scale, None if tau is None else tau / scale, unit,
                          f"static torque of {'link' if j == len(torques) else 'links'} "
                          f"{j if j == len(torques) else f'{j}-{len(torques)}'} (masses "
                          f"{', '.join(f'{v:g}' for v in mach['arm_masses'][j - 1:])} kg, lengths "
                          f"{', '.join(f'{v:g}' for v in mach['arm_lengths'][j - 1:])} m) and the "
                          f"{run['load_mass']:g} kg load about joint {j}, at the run's mean angles and base attitude "
                          f"at rest (link {j} elevation θ = {np.degrees(theta):.2f}°)"))
    return rows


def load_set(set_dir) -> dict:
    """{folder name: loaded run} for every run folder (with results.csv) in set_dir."""
    set_dir = Path(set_dir)
    return {d.name: plots.load_run(d) for d in sorted(set_dir.iterdir()) if (d / "results.csv").exists()}


def is_thesis_run(run) -> bool:
    """Whether a loaded run is of the thesis's Cat 262C (:func:`harness.results.plots.is_thesis_machine`);
    False when its machine file cannot be loaded (its facts rows then say why)."""
    try:
        return plots.machine_of(run)["thesis"]
    except (ValueError, OSError):
        return False


def rows_for(runs) -> list[Row]:
    """The table rows for {validation name: loaded run}: the thesis's rows (``kind`` "thesis")
    from the runs of the thesis's Cat 262C (all of them, "run not present", when there is no run
    at all), and the facts rows (``kind`` "facts", :func:`facts_rows`) of every run of another
    machine. A group that cannot be computed from its runs (a run cut short, no steady motion)
    gives one row saying why."""
    thesis = {name: run for name, run in runs.items() if is_thesis_run(run)}
    rows = []
    if thesis or not runs:
        for group in ROW_GROUPS:
            try:
                rows += group(thesis)
            except (KeyError, ValueError, TypeError, IndexError) as exc:
                name = group.__name__.strip("_").replace("_rows", "")
                rows.append(Row(f"{name} rows", "", None, "", "", None, f"could not compute: {type(exc).__name__}: {exc}"))
    for name, run in runs.items():
        if name not in thesis:
            rows += facts_rows(run)
    return rows


def validation_rows(set_dir) -> list[Row]:
    """The validation table, computed from the run folders in set_dir."""
    return rows_for(load_set(set_dir))


# ---------------------------------------------------------------------------------------------
# HTML

def _fmt(x):
    if x is None:
        return "—"
    if isinstance(x, float):  # six digits: a 20 N difference on a 35 kN force must show
        return f"{x:.6g}" if abs(x) < 1e5 else f"{x:.1f}"
    return html.escape(str(x))


def _fmt_difference(r):
    """A difference with its unit: numbers take the row's unit, text carries its own."""
    if isinstance(r.difference, (int, float)) and not isinstance(r.difference, bool):
        unit = "" if r.unit in ("-", "") else f" {r.unit}"
        return html.escape(f"{r.difference:+.4g}{unit}")
    return _fmt(r.difference)


def _table(rows):
    ok = {True: '<td class="ok">✓</td>', False: '<td class="bad">✗</td>', None: "<td>–</td>"}
    lines = ["<table><tr><th>what</th><th>thesis</th><th>simulated</th><th>unit</th><th>difference</th>"
             "<th>ok</th><th>note</th></tr>"]
    for r in rows:
        lines.append(f"<tr><td>{html.escape(r.what)}</td><td>{html.escape(r.thesis)}</td><td>{_fmt(r.simulated)}</td>"
                     f"<td>{html.escape(r.unit)}</td><td>{_fmt_difference(r)}</td>{ok[r.ok]}"
                     f"<td>{html.escape(_note(r))}</td></tr>")
    return "\n".join(lines + ["</table>"])


def _note(r) -> str:
    """A row's note, with why it fails when it does."""
    return f"{r.note}; why it fails: {r.why}" if r.ok is False and r.why else r.note


def _meta_table(runs):
    lines = ["<table><tr><th>run</th><th>scenario</th><th>description</th><th>contact points</th>"
             "<th>load (kg)</th><th>duration (s)</th><th>wall time (s)</th><th>real-time factor</th></tr>"]
    for name, run in runs.items():
        m = run["meta"]
        lines.append(f"<tr><td>{html.escape(name)}</td><td>{_fmt(m.get('scenario'))}</td><td>{_fmt(m.get('description'))}</td>"
                     f"<td>{run['n_cp']}</td><td>{run['load_mass']:g}</td><td>{_fmt(m.get('duration'))}</td>"
                     f"<td>{_fmt(m.get('wall_time'))}</td><td>{_fmt(m.get('real_time_factor'))}</td></tr>")
    return "\n".join(lines + ["</table>"])


STYLE = ("body{font-family:sans-serif;max-width:1200px;margin:auto}table{border-collapse:collapse;margin:1em 0}"
         "td,th{border:1px solid #bbb;padding:3px 6px;font-size:90%}.ok{color:green}.bad{color:#c00}"
         "img{max-width:48%;margin:2px}")


def _facts_table(rows):
    lines = ["<table><tr><th>what</th><th>from the machine file</th><th>simulated</th><th>unit</th>"
             "<th>difference</th><th>note</th></tr>"]
    for r in rows:
        lines.append(f"<tr><td>{html.escape(r.what)}</td><td>{_fmt(r.expected)}</td><td>{_fmt(r.simulated)}</td>"
                     f"<td>{html.escape(r.unit)}</td><td>{_fmt_difference(r)}</td><td>{html.escape(r.note)}</td></tr>")
    return "\n".join(lines + ["</table>"])


def _facts_sections(rows) -> str:
    """One "Machine facts" section per machine and run (the facts rows, grouped by ``section``)."""
    out = []
    for section in dict.fromkeys(r.section for r in rows):
        out.append(f"<h2>Machine facts: {html.escape(section)}</h2><p>This machine is not the thesis's Cat 262C "
                   "(its body, the masses and geometry of its machine file, differs), so the run is not judged "
                   "against the thesis's chapter-4 numbers. Each row compares the run with what its own machine "
                   "file gives: its weight and static wheel loads, its static limits, its top speed, the contact "
                   "bumping frequency from its wheel radius and the static holding torque of each of its arm "
                   "joints. The rows are facts, not pass/fail judgements.</p>"
                   + _facts_table([r for r in rows if r.section == section]))
    return "".join(out)


def _html(title, rows, runs, images, base, extra=""):
    imgs = "\n".join(f'<img src="{html.escape(Path(p).relative_to(base).as_posix())}" alt="{html.escape(Path(p).stem)}">'
                     for p in images)
    thesis = [r for r in rows if r.kind == "thesis"]
    facts = [r for r in rows if r.kind == "facts"]
    n_ok = sum(r.ok is True for r in thesis)
    n_judged = sum(r.ok is not None for r in thesis)
    intro = ("<p>Every simulated number is computed from the results.csv of the runs in this folder "
             "(<code>harness.results.report</code>)")
    if thesis or not facts:
        intro += ("; the thesis column quotes Aguilera-Marinovic (2014), chapter 4, on the Cat 262C. "
                  f"{n_ok} of {n_judged} judged rows within the bands of <code>harness.results.report.TOLERANCE</code>.</p>"
                  f"<h2>Thesis values and simulation</h2>{_table(thesis)}")
    else:
        intro += "; the machine's values are computed from its own machine file.</p>"
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{STYLE}</style></head><body><h1>{html.escape(title)}</h1>{intro}{_facts_sections(facts)}"
            f"<h2>Runs</h2>{_meta_table(runs)}{extra}<h2>Figures</h2>{imgs}</body></html>")


def write_report(set_dir, out=None, figure_formats=()) -> Path:
    """Write the validation report of a folder of runs (default: set_dir/report.html), with the
    figures in set_dir/plots/ (PNG, and also each of ``figure_formats``: svg, pdf). Works with any
    subset of the runs."""
    set_dir = Path(set_dir)
    out = Path(out) if out is not None else set_dir / "report.html"
    runs = load_set(set_dir)
    if not runs:  # a report of nothing would read "0 of 0 judged rows" as if it were one
        from harness.scenarios import ScenarioError
        raise ScenarioError(f"{set_dir}: no runs in this folder (no results.csv in it or in its sub-folders); "
                            "give a folder written by 'ssmm run' or 'ssmm validate'")
    plot_dir = set_dir / "plots"
    with plots.also_writing(figure_formats):
        images = plots.plot_validation(set_dir, plot_dir) if runs else []
        for name in runs:
            images += plots.plot_run(set_dir / name, plot_dir / name)
    base = out.parent.resolve()
    images = [Path(p).resolve() for p in images]
    rows = rows_for(runs)
    title = ("SSMM validation against the thesis (chapter 4)" if any(r.kind == "thesis" for r in rows)
             else "SSMM runs: machine facts")
    out.write_text(_html(title, rows, runs, images, base,
                         _configurations_section(set_dir, rows)), encoding="utf-8")
    return out


def _configurations_section(set_dir, rows) -> str:
    """The rows of every configuration folder (``set_dir/<configuration>/<run>``, as ``ssmm
    validate`` writes them) beside the default's; "" if there is none."""
    others = {d.name: [r for r in rows_for(load_set(d)) if r.kind == "thesis"] for d in sorted(Path(set_dir).iterdir())
              if d.is_dir() and any((d / run / "results.csv").exists() for run in PRODUCE)}
    rows = [r for r in rows if r.kind == "thesis"]
    if not others or not rows:
        return ""
    ok = {True: "✓", False: "✗", None: "–"}
    head = "".join(f"<th>{html.escape(n)}</th><th>ok</th>" for n in others)
    lines = ["<h2>Configurations side by side</h2><p>default: the parameter file (mid-plane contact points, "
             "hydrostatic drive); the others: <code>[configurations.*]</code> of the parameter file.</p>",
             f"<table><tr><th>what</th><th>thesis</th><th>unit</th><th>default</th><th>ok</th>{head}</tr>"]
    for i, r in enumerate(rows):
        cells = "".join(f"<td>{_fmt(o[i].simulated)}</td><td>{ok[o[i].ok]}</td>" if i < len(o) and o[i].what == r.what
                        else "<td>—</td><td>–</td>" for o in others.values())
        lines.append(f"<tr><td>{html.escape(r.what)}</td><td>{html.escape(r.thesis)}</td><td>{html.escape(r.unit)}</td>"
                     f"<td>{_fmt(r.simulated)}</td><td>{ok[r.ok]}</td>{cells}</tr>")
    failed = [(name, r) for name, o in (("default", rows), *others.items()) for r in o if r.ok is False]
    why = [f"<li><b>{html.escape(r.what)}</b> ({html.escape(name)}): {html.escape(r.why or r.note)}</li>"
           for name, r in failed]
    return "\n".join(lines + ["</table>"] + (["<p>Why the failed rows fail:</p><ul>", *why, "</ul>"] if why else []))


def _validation_name(run) -> str:
    """The validation-folder name a single run stands for (e.g. straight with 64 CPs -> straight_cp64)."""
    name = run["meta"].get("scenario", run["name"])
    return f"{name}_cp{run['n_cp']}" if name == "straight" and run["n_cp"] != 32 else name


def summary_lines(run) -> list[str]:
    """What ``ssmm run`` prints about a loaded run's machine and its numbers: for the thesis's
    Cat 262C the thesis rows the run supports (how many within the bands); for another machine
    its key facts (:func:`facts_rows`): steady speed, bumping frequency from its wheel radius,
    holding torque of every arm joint."""
    mach = plots.machine_of(run)
    where = f"shipped {mach['key']}" if mach["ref"] in (None, mach["key"]) else f"file {mach['path']}"
    rows = rows_for({_validation_name(run): run})
    if mach["thesis"]:
        judged = [r for r in rows if r.ok is not None]
        return [f"machine: {mach['name']} ({where}), the thesis's machine: {sum(r.ok for r in judged)} of "
                f"{len(judged)} thesis rows this run supports within the bands (report.html)"]
    lines = [f"machine: {mach['name']} ({where}), not the thesis's Cat 262C: its facts from its machine file "
             "(report.html), not judged against the thesis"]
    for r in rows:
        if r.expected is not None and r.simulated is not None and (
                r.what.startswith(("contact bumping", "steady speed", "arm joint"))):
            lines.append(f"  {r.what}: {r.simulated:.4g} {r.unit} (machine file: {r.expected:.4g} {r.unit}, "
                         f"{_fmt_difference(r)})")
    return lines


def linear_section(run_dir) -> str:
    """The eigen tables of the linear models ``ssmm linearize`` wrote into ``run_dir``
    (``linear_*.npz``; docs/linear-models.md), or "" when there are none."""
    parts = []
    for path in sorted(Path(run_dir).glob("linear_*.npz")):
        with np.load(path) as lin:
            if "plant_table" not in lin:
                continue
            texts = [str(lin[k]) for k in ("plant_table", "closed_table")]
        parts.append(f"<h3>{html.escape(path.name)}</h3>"
                     + "".join(f"<pre>{html.escape(t)}</pre>" for t in texts))
    if not parts:
        return ""
    return ("<h2>Linear models</h2><p>The modes of the linear models <code>ssmm linearize</code> wrote into "
            "this folder (from the scenario, at their operating points; docs/linear-models.md).</p>" + "".join(parts))


def ride_section(run) -> str:
    """For a run on a heightfield: its grid and the ride's RMS values over the ride's window
    (:func:`harness.results.plots.ride_rms`); "" for a run on planes."""
    grid = plots.run_terrain(run).heightfield
    if grid is None:
        return ""
    ny, nx = grid.shape
    x0, x1, y0, y1 = grid.extent
    window = plots.ride_window(run)
    values = plots.ride_rms(run)
    rows = "".join(f"<tr><td>RMS {html.escape(what)}</td><td>{_fmt(values[key])}</td><td>{html.escape(unit)}</td></tr>"
                   for key, (what, unit) in plots.RIDE_RMS.items())
    return (f"<h2>Ride on the heightfield</h2><p>The ground is a heightfield of {nx} × {ny} nodes every "
            f"{grid.cell:g} m over x = {x0:g} … {x1:g} m, y = {y0:g} … {y1:g} m (heights {1e3 * grid.heights.min():.1f} "
            f"… {1e3 * grid.heights.max():.1f} mm; the planes off it). From t = {window[0]:.2f} to {window[1]:.2f} s "
            f"(steady driving, mean speed {_fmt(values['mean_speed'])} m/s; figures track_profiles.png and "
            f"ride_psd.png):</p><table><tr><th>what</th><th>value</th><th>unit</th></tr>{rows}</table>")


def report_single_run(run_dir, figure_formats=(), images=None) -> Path:
    """Write run_dir/report.html for one run: its figures (PNG, and also each of
    ``figure_formats``: svg, pdf) and the table rows it supports. ``images``: the PNG figures
    :func:`harness.results.plots.plot_run` has just written for it (None: draw them here)."""
    run_dir = Path(run_dir)
    run = plots.load_run(run_dir)
    runs = {_validation_name(run): run}
    rows = [r for r in rows_for(runs) if r.simulated is not None or r.kind == "facts"]
    if images is None:
        with plots.also_writing(figure_formats):
            images = plots.plot_run(run_dir)
    images = [Path(p).resolve() for p in images]
    out = run_dir / "report.html"
    from harness.results.animate import report_section
    from harness.results.stability import run_section

    touched = plots.body_contact_text(run)
    note = f"<p><b>Note:</b> {html.escape(touched)}</p>\n" if touched else ""
    out.write_text(_html(f"SSMM run {run['name']}: {run['meta'].get('description', '')}", rows, {run["name"]: run},
                         images, run_dir.resolve(), note + run_section(run, run_dir) + ride_section(run)
                         + report_section(run_dir)
                         + linear_section(run_dir)),
                   encoding="utf-8")
    return out
