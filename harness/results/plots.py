"""Figures of a run and of a validation set, after the thesis's chapter 4 (figs. 4.2-4.14).

``plot_run(run_dir)`` draws what fits one run folder (written by ``harness.cosim.experiment.run_scenario``);
``plot_validation(set_dir, out_dir)`` overlays runs of a validation folder (``ssmm validate``).
The analysis helpers here (windows of steady motion, wheel-centre velocities, spectra) are shared
with :mod:`harness.results.report`, so the figures and the validation table use the same numbers.
"""
from __future__ import annotations

import contextlib
import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from harness.results import read_csv
from ssmm_core.parsers import machine as _machines

P = "plant."  #: prefix of the plant outputs in results.csv


def _contact_points(plant: dict, ref) -> int:
    """The run's contact points per wheel: run.json's plant parameter, else its machine file's
    (``ref``: run.json's machine; None: the default)."""
    if "contact_points_per_wheel" in plant:
        return int(plant["contact_points_per_wheel"])
    try:
        return _machines.load(ref).contact_points
    except ValueError:  # a machine file that has gone: the default machine's
        return _machines.load(None).contact_points


# ---------------------------------------------------------------------------------------------
# loading and analysis

def load_run(run_dir) -> dict:
    """One run folder as a dict: every results.csv column by its name (``"time"``,
    ``"plant.base.position.x"``...) plus ``"meta"`` (run.json, {} if absent), ``"dir"``, ``"name"``
    (the folder name), ``"n_cp"`` (contact points per wheel), ``"load_mass"`` and ``"contacts"``
    (contact_points.npz as ``{"time", "normal_force"}`` or None), ``"contacts_left_turn"`` (the
    same of contact_points_left_turn.npz, the mirrored turn ``ssmm validate`` records, or None) and
    ``"machine"`` (the machine file the run used: the plant's ``parameter_file`` when the run
    set one, else run.json's machine; None: the default; :func:`machine` describes it)."""
    run_dir = Path(run_dir)
    data = read_csv(run_dir / "results.csv")
    run = {name: data[name] for name in data.dtype.names}
    meta_path = run_dir / "run.json"
    meta = json.loads(meta_path.read_text(encoding="utf-8")) if meta_path.exists() else {}
    plant = meta.get("components", {}).get("plant", {}).get("parameters", {})
    run.update(meta=meta, dir=run_dir, name=run_dir.name,
               n_cp=_contact_points(plant, meta.get("machine") or None),
               load_mass=float(meta.get("load_mass", plant.get("load_mass", 0.0)) or 0.0),
               machine=plant.get("parameter_file") or meta.get("machine") or None)
    for key, file in (("contacts", "contact_points.npz"), ("contacts_left_turn", "contact_points_left_turn.npz")):
        run[key] = None
        if (run_dir / file).exists():
            with np.load(run_dir / file) as z:
                n = min(len(z["time"]), len(z["normal_force"]))
                run[key] = {"time": z["time"][:n], "normal_force": z["normal_force"][:n]}
    return run


#: the file of a run's heightfield in its folder (``harness.cosim.experiment.HEIGHTFIELD_FILE``)
HEIGHTFIELD_FILE = "heightfield.npy"


def run_terrain(run):
    """The run's terrain (:class:`ssmm_core.engine.contact.Terrain`): the plant's ``terrain``
    text (run.json) or ``terrain_file``, else a terrain.toml beside the results (runs of earlier
    versions), else the plane of the terrain inputs in results.csv (first row), else level
    ground z = 0. A heightfield the text names by a path that has gone (a moved folder, a sweep
    point run in a worker's temporary folder) is the run folder's :data:`HEIGHTFIELD_FILE`."""
    from ssmm_core.engine.contact import Terrain, load_terrain, parse_terrain

    plant = run.get("meta", {}).get("components", {}).get("plant", {}).get("parameters", {})
    if plant.get("terrain"):
        return _terrain_of_text(plant["terrain"], run["dir"], f"{run['dir'] / 'run.json'}: plant parameter 'terrain'")
    path = Path(plant["terrain_file"]) if plant.get("terrain_file") else run["dir"] / "terrain.toml"
    if path.exists():
        return load_terrain(path)
    normal = [run.get(f"terrain.normal.{a}") for a in "xyz"]
    if all(n is not None for n in normal) and "terrain.offset" in run:
        return Terrain.flat([float(n[0]) for n in normal], float(run["terrain.offset"][0]), normalise=True)
    return Terrain.flat()


def _terrain_of_text(text, run_dir, source):
    """:func:`ssmm_core.engine.contact.parse_terrain` of a run's terrain text, its heightfield
    file looked for in ``run_dir`` when the path named has gone."""
    import tomllib

    from ssmm_core.engine.contact import parse_terrain, terrain_text
    from ssmm_core.engine.heightfield import load_heightfield

    grid = tomllib.loads(text).get("heightfield")
    here = Path(run_dir) / HEIGHTFIELD_FILE
    if not grid or Path(grid.get("file", "")).exists() or not here.exists():
        return parse_terrain(text, source)
    tables = tomllib.loads(text).get("plane") or [{"normal": [0.0, 0.0, 1.0], "offset": 0.0}]
    planes = [(t["normal"], t["offset"], t.get("region")) for t in tables]
    origin = grid.get("origin")
    return parse_terrain(terrain_text(planes), source).with_heightfield(
        load_heightfield(here, float(grid["cell"]), None if origin is None else tuple(origin)))


@lru_cache(maxsize=8)
def machine(load_mass=0.0, ref=None) -> dict:
    """Geometry of a machine (``ref``: a shipped name or file, None: the default Cat 262C) from
    its interface object (``ssmm_core.parsers.machine``): wheel joint positions in F1 (n, 3), wheel
    radius, total mass, g, weight, the arm's links ("arm_lengths", "arm_masses", "arm_axes",
    one per joint; "arm_length" and "arm_mass" of the first link), its joint pitch ("arm_pitch",
    rad), the arm joints ("arm_joints": 1 .. N; "arm_columns": their results.csv prefixes
    "arm[j]"; "pid_columns": their PID torque columns "pid.torque", "pid2.torque" ...), the
    wheel numbers ("wheels") and their names ("wheel_names", "front right"), the results.csv
    prefix of the first arm joint ("arm": "arm[1]"), the machine's "key", "name", "path" and
    whether it is the thesis's Cat 262C ("thesis": :func:`is_thesis_machine`)."""
    from ssmm_core.parsers import machine as machines
    from ssmm_core.engine import spatial

    mach = machines.load(ref)
    m = mach.model_with(load_mass=load_mass)
    params = mach.params
    g = float(np.linalg.norm(params["gravity"]))
    r_wheels = np.array([spatial.plux_parts(m.Xtree[b])[1] for b in m.wheel_bodies])
    arm = params["arm"]
    return {"r_wheels": r_wheels, "wheel_radius": float(m.wheel_radius), "total_mass": float(m.total_mass),
            "g": g, "weight": float(m.total_mass) * g, "arm_length": float(arm["lengths"][0]),
            "arm_mass": float(arm["masses"][0]), "arm_pitch": np.radians(arm["joint_pitch"]),
            "arm_lengths": tuple(float(v) for v in arm["lengths"]),
            "arm_masses": tuple(float(v) for v in arm["masses"]), "arm_axes": tuple(arm["axes"]),
            "arm_joints": mach.arm_joints, "arm_columns": tuple(f"arm[{j}]" for j in mach.arm_joints),
            "pid_columns": tuple(f"{mach.pid_name(j)}.torque" for j in mach.arm_joints),
            "wheels": mach.wheels, "wheel_names": tuple(mach.wheel_label(k).replace("-", " ") for k in mach.wheels),
            "arm": f"arm[{mach.arm_joints[0]}]", "ref": ref, "sides": mach.sides, "axles": mach.axles,
            "key": mach.key, "name": mach.name, "path": str(mach.path), "thesis": is_thesis_machine(mach),
            "side_wheels": {side: tuple(sorted(mach.side_wheels(side), key=lambda k: mach.axles[k - 1]))
                            for side in ("right", "left")}}


#: the shipped machine file the thesis's numbers are about (Aguilera-Marinovic 2014: the Cat 262C)
THESIS_MACHINE = "cat262c"
#: the tables of a machine file that make the machine's body (masses, geometry, wheels, arm):
#: a file whose body tables equal the thesis machine's, value for value, is the Cat 262C (its
#: ground, drive or PID tables may differ: a configuration of the same machine)
BODY_TABLES = ("gravity", "base", "wheels", "arm")


def is_thesis_machine(ref=None) -> bool:
    """Whether ``ref`` (a shipped name, a file or a :class:`ssmm_core.parsers.machine.Machine`; None: the
    default) is the thesis's Cat 262C: its body (:data:`BODY_TABLES`: gravity, base, wheels,
    arm) equals that of the shipped ``cat262c.toml``, whatever the file's name, path or ``name``
    key. A copy of the Cat's file with other masses, another wheel radius or another arm is
    another machine; a copy with only its comments (or its ground, drive, PID tables) changed is
    the Cat."""
    from ssmm_core.parsers import machine as machines

    mach, cat = machines.load(ref), machines.load(THESIS_MACHINE)
    return all(_same(mach.params.get(t), cat.params.get(t)) for t in BODY_TABLES)


def _same(a, b) -> bool:
    """Equal values of TOML data (numbers compared as floats: 3 and 3.0 are the same length)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    number = (int, float)
    if isinstance(a, number) and isinstance(b, number) and not isinstance(a, bool) and not isinstance(b, bool):
        return float(a) == float(b)
    return type(a) is type(b) and a == b


def machine_of(run) -> dict:
    """:func:`machine` of a loaded run (its load and machine)."""
    return machine(run.get("load_mass", 0.0), run.get("machine"))


def static_rear_front(arm_angle, load_mass=0.0, ref=None):
    """Rear / front axle load ratio of the Cat 262C at rest by statics, independent of the
    simulation: the lever rule on the centres of mass (in F1) of the base and the arm (at
    ``arm_angle`` rad, with ``load_mass`` kg at its tip) between the front and rear wheel
    axles, plus each wheel's own weight on its axle."""
    from ssmm_core.parsers import machine as machines
    from ssmm_core.engine import spatial
    from ssmm_core.engine.reference import link_transforms

    m = machines.load(ref).model_with(load_mass=load_mass)
    q = m.q0.copy()
    q[m.arm_bodies[0] - 1] = arm_angle
    Xup = link_transforms(m, np.r_[1.0, np.zeros(12)], q)
    X1 = [np.eye(6)] + [None] * (m.n_bodies - 1)  # F1 -> body i
    axle_x = sorted({float(spatial.plux_parts(m.Xtree[b])[1][0]) for b in m.wheel_bodies})
    x_rear, x_front = axle_x[0], axle_x[-1]
    front = rear = 0.0
    for i in range(m.n_bodies):
        if i:
            X1[i] = Xup[i] @ X1[m.parent[i]]
        I = m.inertia[i]
        mass = I[5, 5]
        C = I[:3, 3:] / mass  # skew(c), c the centre of mass in body coordinates
        E, r = spatial.plux_parts(X1[i])
        x = float((r + E.T @ np.array([C[2, 1], C[0, 2], C[1, 0]]))[0])
        share = (x - x_rear) / (x_front - x_rear)
        front += mass * share
        rear += mass * (1.0 - share)
    return rear / front


def static_arm_torques(ref=None, load_mass=0.0, arm_angles=None, quaternion=(1.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """The static gravity torque (N m) that holds each arm joint of machine ``ref`` at rest, from
    its masses and geometry alone (no dynamics, no controller): for joint j, the moment about its
    axis of the weights of every body it carries (each link's own mass at its centre, the load
    at the tip), ``|a_j . sum_i (c_i - o_j) x m_i g|``; the arm at ``arm_angles`` (rad, one per
    joint; default the machine's initial angles), the base at ``quaternion`` (scalar first,
    world to body, as ``plant.base.quaternion[*]``). For a planar arm of revolute-y links this is
    g sum_i m_i x_i, x_i the horizontal distance of body i's centre of mass from the joint."""
    from ssmm_core.parsers import machine as machines

    m = machines.load(ref).model_with(load_mass=load_mass)
    q = m.q0.copy()
    arm = [b - 1 for b in m.arm_bodies]
    if arm_angles is not None:
        q[arm] = arm_angles
    p = np.asarray(quaternion, float)
    x = np.r_[p / np.linalg.norm(p), np.zeros(9)]
    E0, p0 = _world_poses(m, x, q)
    mass = m.inertia[:, 3, 3]
    # mcI: the upper-right block is m cx(c), c the body's centre of mass in its frame
    com = np.array([p0[i] + E0[i].T @ (np.array([I[2, 4], I[0, 5], I[1, 3]]) / I[3, 3])
                    for i, I in enumerate(m.inertia)])
    weight = mass[:, None] * np.asarray(m.gravity, float)[None, :]
    out = []
    for b in m.arm_bodies:
        carried = [i for i in range(m.n_bodies) if _descends(m.parent, i, b)]
        axis = E0[b].T @ np.eye(3)["xyz".index(m.joint_type[b - 1][-1])]
        moment = sum(np.cross(com[i] - p0[b], weight[i]) for i in carried)
        out.append(abs(float(axis @ moment)))
    return np.array(out)


def _world_poses(model, x, q):
    """(E0, p0): each body's rotation (nb, 3, 3; F0 to body coordinates) and origin in F0 (nb, 3;
    m) at base pose ``x`` and joint angles ``q``, as the compiled forward kinematics gives them,
    from the numpy reference's link transforms (``ssmm_core.engine.reference``): a report needs
    one pose, not a compile of the kinematics (several CPU seconds at a first run)."""
    from ssmm_core.engine import reference, spatial

    X0 = []
    for i, Xup in enumerate(reference.link_transforms(model, x, q)):
        X0.append(Xup if model.parent[i] < 0 else Xup @ X0[int(model.parent[i])])
    parts = [spatial.plux_parts(X) for X in X0]
    return np.array([E for E, _ in parts]), np.array([r for _, r in parts])


def _descends(parent, i, b) -> bool:
    """Whether body i is body b or one of its descendants."""
    while i > b:
        i = int(parent[i])
    return i == b


def run_rest_arm(run):
    """(arm angles (rad, one per joint), base quaternion) of a run, their means over its rest
    window (:func:`rest_window`)."""
    sel = in_window(run, rest_window(run))
    angles = [float(np.mean(run[P + f"{c}.angle"][sel])) for c in machine_of(run)["arm_columns"]]
    quat = [float(np.mean(run[P + f"base.quaternion[{k}]"][sel])) if P + f"base.quaternion[{k}]" in run
            else (1.0 if k == 1 else 0.0) for k in range(1, 5)]
    return np.array(angles), np.array(quat)


def held_segments(t, x, min_hold=0.0):
    """(t_start, t_end) of the stretches where ``x`` is constant and nonzero for > min_hold s."""
    x = np.asarray(x)
    breaks = np.flatnonzero(np.abs(np.diff(x)) > 1e-9) + 1
    starts, ends = np.r_[0, breaks], np.r_[breaks, len(x)] - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends)
            if abs(x[a]) > 1e-12 and t[b] - t[a] > min_hold]


def steady_window(run, channels=("joystick.linear", "joystick.turn"), settle=1.0):
    """The longest stretch with a joystick command held constant and nonzero, minus its first
    ``settle`` seconds (the machine reaching its speed); None if there is none longer than settle."""
    segs = [s for c in channels if c in run for s in held_segments(run["time"], run[c], settle)]
    if not segs:
        return None
    t0, t1 = max(segs, key=lambda s: s[1] - s[0])
    return (t0 + settle, t1)


def motion_start(run, channels=("joystick.linear", "joystick.turn")):
    """First time a joystick command is nonzero (None if never)."""
    t = run["time"]
    on = np.zeros(len(t), bool)
    for c in channels:
        if c in run:
            on |= np.abs(run[c]) > 1e-12
    return float(t[np.argmax(on)]) if on.any() else None


def rest_window(run, length=2.0):
    """The last ``length`` s of the settling period before the joystick moves (at most its later half)."""
    t_on = motion_start(run)
    t_end = float(run["time"][-1]) if t_on is None else t_on
    return (max(t_end - length, 0.5 * t_end), t_end)


def in_window(run, window):
    t = run["time"]
    return (t >= window[0]) & (t <= window[1])


def yaw_rate(run):
    """Turning rate about the world vertical (rad/s)."""
    for name in (P + "base.omega_world.z", P + "imu.yaw_rate", P + "base.omega.z"):
        if name in run:
            return run[name]
    raise KeyError("no yaw-rate column")


def speed(run):
    """Horizontal speed of the F1 origin (m/s)."""
    return np.hypot(run[P + "base.velocity_world.x"], run[P + "base.velocity_world.y"])


#: parts of the machine other than its wheels that carry contact points: results.csv prefix, name
BODY_CONTACTS = (("base_corners", "base box corners"), ("arm_tip", "arm tip"))


def body_contact(run, fraction=0.01):
    """Where the machine stood on something other than its wheels (tipped over, bottomed out, the
    arm tip on the ground): ``{part name: (first time (s), largest force (N))}`` of each part whose
    contact force exceeded ``fraction`` of the machine's weight; empty if none did."""
    limit = fraction * machine_of(run)["weight"]
    out = {}
    for prefix, name in BODY_CONTACTS:
        axes = [f"{P}{prefix}.force.{a}" for a in "xyz"]
        if not all(a in run for a in axes):
            continue
        force = np.sqrt(sum(run[a] ** 2 for a in axes))
        hit = np.nonzero(force > limit)[0]
        if len(hit):
            out[name] = (float(run["time"][hit[0]]), float(force.max()))
    return out


def body_contact_text(run) -> str:
    """One sentence on :func:`body_contact`, or "" when the machine stood on its wheels only."""
    parts = body_contact(run)
    if not parts:
        return ""
    weight = machine_of(run)["weight"]
    said = "; ".join(f"the {name} from t = {t:.2f} s (up to {f / 1e3:.3g} kN, {100 * f / weight:.0f} % of "
                     f"the weight)" for name, (t, f) in parts.items())
    return f"the machine touched the ground with more than its wheels: {said}. It tipped, bottomed " \
           "out or put its arm down: that is what the model does, not a failed run."


def wheel_centre_velocities(run, r_wheels=None):
    """Velocity (n, wheels, 3) of each wheel centre in F1 from rigid-body kinematics, v + ω × r_k
    (thesis eqs. 2.24-2.25), from ``plant.base.velocity.*`` and ``plant.base.omega.*``."""
    r = machine_of(run)["r_wheels"] if r_wheels is None else np.asarray(r_wheels)
    v = np.stack([run[P + f"base.velocity.{a}"] for a in "xyz"], axis=1)
    w = np.stack([run[P + f"base.omega.{a}"] for a in "xyz"], axis=1)
    return v[:, None, :] + np.cross(w[:, None, :], r[None, :, :])


def spectrum(t, x):
    """Single-sided amplitude spectrum of x (mean removed, Hann window, zero-padded 8x):
    (frequency in Hz, amplitude in the unit of x; a sine of amplitude A shows a peak ≈ A)."""
    x = np.asarray(x, float) - np.mean(x)
    n = len(x)
    if n < 4:
        return np.zeros(1), np.zeros(1)
    dt = (t[-1] - t[0]) / (n - 1)
    w = np.hanning(n)
    nfft = 1 << int(np.ceil(np.log2(8 * n)))
    amp = 2.0 * np.abs(np.fft.rfft(x * w, nfft)) / w.sum()
    return np.fft.rfftfreq(nfft, dt), amp


def peak_frequency(freq, amp, band):
    """Frequency (Hz) of the largest amplitude within band = (f_lo, f_hi)."""
    sel = (freq >= band[0]) & (freq <= band[1])
    return float(freq[sel][np.argmax(amp[sel])]) if sel.any() else None


def bump_frequency(v, n_cp, radius=None):
    """Contact-point bumping frequency v·N_cp/(2πr) (Hz) of a wheel of radius ``radius`` (m)
    rolling at v (thesis §4.2); the report and the figures pass the run's machine's radius
    (None: the default machine's, the Cat 262C's 0.45 m)."""
    return v * n_cp / (2 * np.pi * (machine()["wheel_radius"] if radius is None else radius))


# ---------------------------------------------------------------------------------------------
# figures

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


#: the vector formats a figure can be written in too (beside its PNG, which the report embeds)
VECTOR_FORMATS = ("svg", "pdf")
_also = ()  # the formats the figures being drawn are written in besides PNG (:func:`also_writing`)


@contextlib.contextmanager
def also_writing(formats=()):
    """While inside: every figure is written also as ``<name>.<format>`` for each of ``formats``
    (of VECTOR_FORMATS), beside its PNG. ValueError for another format."""
    global _also
    bad = [f for f in formats if f not in VECTOR_FORMATS]
    if bad:
        raise ValueError(f"figure format {bad[0]!r}: not one of {', '.join(VECTOR_FORMATS)} (PNG is always written)")
    before, _also = _also, tuple(formats)
    try:
        yield
    finally:
        _also = before


def _save(fig, out_dir, name, paths):
    path = Path(out_dir) / name
    fig.tight_layout()
    fig.savefig(path, dpi=90, bbox_inches="tight")  # "tight": a legend beside the axes is kept whole
    for fmt in _also:
        fig.savefig(path.with_suffix(f".{fmt}"), format=fmt, bbox_inches="tight")
    _plt().close(fig)
    paths.append(path)


def _loaded(run):
    return run["load_mass"] > 0


def _command_time(run, t=None):
    """(t - t_command, x label) of the run's times (or of ``t``, s, on the run's clock): every
    time axis of a run's figures counts from the joystick command, as the thesis's figures start
    at the manoeuvre (t < 0: the settling before it); plain time if the run has no command."""
    t = run["time"] if t is None else t
    t0 = motion_start(run)
    if t0 is None:
        return t, "time (s)"
    return t - t0, f"time from the joystick command (s; command at t = {t0:.2f} s)"


#: the smallest span of a velocity axis, as a fraction of the run's largest speed (m/s): noise
#: at round-off (a symmetric machine's sideways drift, 1e-15 m/s) stays a flat line, not a signal
MIN_SPAN_OF_SPEED = 0.05
#: the smallest span of a velocity axis of a run that does not move (m/s)
MIN_SPAN_VELOCITY = 0.01


def _min_span(ax, span):
    """Widen ``ax``'s y range to at least ``span`` about its middle (its data's units)."""
    lo, hi = ax.get_ylim()
    if hi - lo < span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - span / 2, mid + span / 2)


def _overlaps(series, rel=1e-3):
    """{k: j} for each series k equal to an earlier series j within ``rel`` of the largest value:
    the lines that hide each other (the left/right wheel pairs of a symmetric straight run)."""
    scale = max((float(np.max(np.abs(x))) for x in series.values()), default=0.0) or 1.0
    same, keys = {}, list(series)
    for n, k in enumerate(keys):
        j = next((j for j in keys[:n] if j not in same and np.max(np.abs(series[k] - series[j])) <= rel * scale), None)
        if j is not None:
            same[k] = j
    return same


def _wheel_label(k, run=None):
    """Wheel k = 1..n as the legends and the report name it (thesis body k + 1)."""
    names = (machine() if run is None else machine_of(run))["wheel_names"]
    return f"wheel {k} ({names[k - 1]}, body {k + 1})"


def _fig_position(run, out, paths):
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    t, xlabel = _command_time(run)
    a1.plot(t, run[P + "base.position.x"], "r")
    a1.set_ylabel("position x (m)")
    a2.plot(t, run[P + "base.velocity_world.x"], "r")
    a2.set_ylabel("velocity x (m/s)")
    a2.set_xlabel(xlabel)
    a1.set_title(f"{'Fig. 4.4' if _loaded(run) else 'Fig. 4.2'}: straight-line motion ({run['name']})")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    _save(fig, out, "fig4_2_position_velocity.png", paths)


def _fig_turn_rate(run, out, paths):
    fig, (a1, a2) = _plt().subplots(2, 1, sharex=True, figsize=(7, 5))
    t, xlabel = _command_time(run)
    a1.plot(t, np.degrees(np.unwrap(run[P + "base.yaw"])), "r")
    a1.set(ylabel="heading (yaw, deg)",
           title=f"{'Fig. 4.5' if _loaded(run) else 'Fig. 4.3'}: heading and turning rate ({run['name']})")
    a2.plot(t, np.degrees(yaw_rate(run)), "r")
    a2.set(xlabel=xlabel, ylabel="turning rate (deg/s)")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    _save(fig, out, "fig4_3_turn_rate.png", paths)


def _fig_wheel_normals(run, out, paths):
    fig, ax = _plt().subplots(figsize=(9, 4))
    t, xlabel = _command_time(run)
    forces = {k: run[P + f"wheel[{k}].normal_force"] for k in machine_of(run)["wheels"]}
    same = _overlaps(forces)
    for k, f in forces.items():
        hidden = f" = wheel {same[k]} (overlaps it, dashed)" if k in same else ""
        ax.plot(t, f, label=_wheel_label(k, run) + hidden, lw=0.8, ls="--" if k in same else "-")
    ax.set(xlabel=xlabel, ylabel="normal force (N)", title=f"Fig. 4.9: wheel normal forces ({run['name']})")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)  # off the data
    ax.grid(True, alpha=0.3)
    _save(fig, out, "fig4_9_wheel_normal_forces.png", paths)


def _fig_left_turn_contacts(run, out, paths):
    """Fig. 4.9 as the thesis draws it: the normal force of every contact point of each wheel
    while the machine turns left in place (the mirrored turn, recorded with ssmm_core)."""
    c = run["contacts_left_turn"]
    f = c["normal_force"]
    t, xlabel = _command_time(run, c["time"])  # the mirrored turn has the run's joystick timing
    sides = machine_of(run)["side_wheels"]  # each side's wheels, front to rear
    rows = max(len(sides["left"]), len(sides["right"]))
    fig, axes = _plt().subplots(rows, 2, sharex=True, sharey=True, figsize=(9, 3 * rows), squeeze=False)
    for col, side in enumerate(("left", "right")):  # left wheels (the inner ones here) in the left column
        for row in range(rows):
            ax = axes[row, col]
            if row >= len(sides[side]):
                ax.set_visible(False)
                continue
            k = sides[side][row]
            ax.plot(t, f[:, k - 1, :-1], lw=0.5)
            ax.set_title(_wheel_label(k, run), fontsize=9)
            ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel(xlabel)
    for ax in axes[:, 0]:
        ax.set_ylabel("contact point normal force (N)")
    fig.suptitle(f"Fig. 4.9: contact-point normal forces, in-place turn to the left ({f.shape[2] - 1} CPs/wheel)")
    _save(fig, out, "fig4_9_left_turn_contact_points.png", paths)


def _fig_contact_points(run, out, paths):
    c = run["contacts"]
    t, f = c["time"], c["normal_force"][:, 0, :]  # wheel 1 (the Cat 262C's front right)
    win = steady_window(run)
    if win is not None:  # a 1 s segment of the steady motion, as in fig. 4.8
        sel = (t >= win[0]) & (t <= min(win[1], win[0] + 1.0))
        t, f = t[sel], f[sel]
    fig, ax = _plt().subplots(figsize=(7, 4))
    t, xlabel = _command_time(run, t)
    ax.plot(t, f[:, :-1], lw=0.7)
    ax.plot(t, f[:, -1], "k--", lw=0.8, label="wheel centre point")
    ax.set(xlabel=xlabel, ylabel="contact point normal force (N)",
           title=f"Fig. 4.8: contact points of the {machine_of(run)['wheel_names'][0]} wheel ({f.shape[1] - 1} CPs, "
                 f"{run['name']})")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    _save(fig, out, "fig4_8_contact_points.png", paths)


def _normal_force_axes(runs, window_of):
    """Total normal force (fig. 4.10) and its FFT (fig. 4.11) of several runs, overlaid."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6.5))
    for run in runs:
        sel = in_window(run, window_of(run))
        t, f = run["time"][sel], run[P + "contact.total_normal_force"][sel]
        label = f"{run['n_cp']} CPs"
        t_axis, xlabel = _command_time(run, t)
        a1.plot(t_axis, f, lw=0.8, label=label)
        freq, amp = spectrum(t, f)
        line, = a2.plot(freq, amp, lw=0.8, label=label)
        v, what = float(np.mean(speed(run)[sel])), "v"
        if v < 0.05:  # turning in place: the wheels roll at their rim speed, not the base speed
            v, what = float(np.mean([np.abs(run[P + f"wheel[{k}].rate"][sel]) for k in machine_of(run)["wheels"]])
                            * machine_of(run)["wheel_radius"]), "r·|q̇|"
        fb = bump_frequency(v, run["n_cp"], machine_of(run)["wheel_radius"])
        a2.axvline(fb, color=line.get_color(), ls=":", lw=1)
        a2.annotate(f"{what}·N/(2πr) = {fb:.1f} Hz", (fb, 0.9), xycoords=("data", "axes fraction"), fontsize=7,
                    rotation=90, ha="right", va="top", color=line.get_color())
    a1.axhline(machine_of(runs[0])["weight"], color="k", ls="--", lw=1, label="weight m·g")
    if len({motion_start(r) for r in runs}) > 1:  # commands at different instants: each from its own
        xlabel = "time from each run's joystick command (s)"
    a1.set(xlabel=xlabel, ylabel="total normal force (N)", title="Fig. 4.10: total normal force (steady motion)")
    a2.set(xlabel="frequency (Hz)", ylabel="amplitude (N)", xlim=(0, 60), title="Fig. 4.11: total normal force FFT")
    for a in (a1, a2):
        a.legend(fontsize=8)
        a.grid(True, alpha=0.3)
    return fig


def _fig_total_normal(run, out, paths):
    fig = _normal_force_axes([run], steady_window)
    _save(fig, out, "fig4_10_11_total_normal_force.png", paths)


def _fig_wheel_velocities(run, out, paths):
    plt = _plt()
    vel = wheel_centre_velocities(run)
    r = machine_of(run)["wheel_radius"]
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    t, xlabel = _command_time(run)
    for k in range(len(machine_of(run)["wheels"])):
        line, = a1.plot(t, vel[:, k, 0], lw=1, label=f"{_wheel_label(k + 1, run)}: centre")
        a1.plot(t, r * run[P + f"wheel[{k + 1}].rate"], ls=":", lw=0.8, color=line.get_color())
        a2.plot(t, vel[:, k, 1], lw=1, label=_wheel_label(k + 1, run))
    a1.plot([], [], "k:", label="rim speed r·q̇ (dotted)")
    a1.set(ylabel="longitudinal velocity (m/s)", title=f"Fig. 4.12: wheel longitudinal velocities in F1 ({run['name']})")
    a2.set(xlabel=xlabel, ylabel="lateral velocity (m/s)", title="Fig. 4.13: wheel lateral velocities in F1")
    speed_scale = float(np.max(np.abs(vel))) if vel.size else 0.0
    for a in (a1, a2):  # noise is not stretched into a signal: each axis spans a share of the speed
        _min_span(a, max(MIN_SPAN_OF_SPEED * speed_scale, MIN_SPAN_VELOCITY))
        a.legend(fontsize=7, ncol=2)
        a.grid(True, alpha=0.3)
    _save(fig, out, "fig4_12_13_wheel_velocities.png", paths)


def arm_figure(run):
    """Fig. 4.14 of a run (a matplotlib figure): the base velocity; each arm joint's angle, with
    joint 1's elevation above the horizon (its angle + the machine's joint pitch + base pitch: the
    thesis's -14 -> -14.5 deg on the Cat 262C) and its reference; each joint's rate; each joint's
    PID torque; from the joystick command. One line per arm joint in each of the last three
    panels, labelled with the joint's number (and, for the joint-angle lines, ``joint j angle``)."""
    plt = _plt()
    t, xlabel = _command_time(run)
    mach = machine_of(run)
    pitch, columns = mach["arm_pitch"], mach["arm_columns"]
    joints = [(j, c, pid) for j, c, pid in zip(mach["arm_joints"], columns, mach["pid_columns"]) if P + f"{c}.angle" in run]
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(7, 9))
    axes[0].plot(t, run[P + "base.velocity_world.x"], "r")
    axes[0].set_ylabel("base velocity x (m/s)")
    q1 = run[P + f"{columns[0]}.angle"]
    elevation = q1 + pitch + run.get(P + "base.pitch", 0.0)
    q_name = "q" if len(joints) == 1 else "q1"
    axes[1].plot(t, np.degrees(elevation), "r",
                 label=f"joint 1 elevation above the horizon ({q_name} + {np.degrees(pitch):g}° + base pitch)")
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n, (j, c, _) in enumerate(joints):
        axes[1].plot(t, np.degrees(run[P + f"{c}.angle"]), color=colours[n % len(colours)], lw=0.8,
                     label=f"joint {j} angle q{j}" if len(joints) > 1 else "joint 1 angle q")
    if "arm.reference" in run:
        axes[1].plot(t, np.degrees(run["arm.reference"]), "k--", lw=0.8, label="joint 1 reference")
    axes[1].set_ylabel("arm (deg)")
    axes[1].legend(fontsize=7)
    for n, (j, c, _) in enumerate(joints):
        if P + f"{c}.rate" in run:
            axes[2].plot(t, np.degrees(run[P + f"{c}.rate"]), color=colours[n % len(colours)], label=f"joint {j}")
    axes[2].set_ylabel("arm rate (deg/s)")
    torques = [(j, pid) for j, _, pid in joints if pid in run]
    big = max((float(np.max(np.abs(run[pid]))) for _, pid in torques), default=0.0) >= 1e3
    scale, unit = (1e3, "kN·m") if big else (1.0, "N·m")
    for n, (j, pid) in enumerate(torques):
        axes[3].plot(t, run[pid] / scale, color=colours[n % len(colours)], label=f"joint {j} ({pid})")
    axes[3].set(ylabel=f"arm torque ({unit})", xlabel=xlabel)
    if len(joints) > 1:
        axes[2].legend(fontsize=7)
        axes[3].legend(fontsize=7)
    axes[0].set_title(f"Fig. 4.14: arm closed-loop response ({run['name']}, {len(joints)} arm "
                      f"joint{'s' if len(joints) != 1 else ''})")
    for a in axes:
        a.grid(True, alpha=0.3)
    return fig


def _fig_arm(run, out, paths):
    """Fig. 4.14 (:func:`arm_figure`) into ``out/fig4_14_arm.png``."""
    _save(arm_figure(run), out, "fig4_14_arm.png", paths)


def _fig_trajectory(run, out, paths):
    """The path of the base frame origin over the ground (m), start and end marked, the heading
    (base yaw) drawn once a second."""
    x, y = run[P + "base.position.x"], run[P + "base.position.y"]
    fig, ax = _plt().subplots(figsize=(6, 5))
    ax.plot(x, y, "b", lw=1.2, label="base (F1 origin)")
    ax.plot(x[0], y[0], "go", label=f"start, t = {run['time'][0]:g} s")
    ax.plot(x[-1], y[-1], "rs", label=f"end, t = {run['time'][-1]:g} s")
    if P + "base.yaw" in run:
        every = np.searchsorted(run["time"], np.arange(run["time"][0], run["time"][-1], 1.0))
        yaw = run[P + "base.yaw"][every]
        ax.quiver(x[every], y[every], np.cos(yaw), np.sin(yaw), color="0.4", width=0.004, label="heading, every 1 s")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"x–y trajectory ({run['name']})")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    _save(fig, out, "trajectory_xy.png", paths)


# ---------------------------------------------------------------------------------------------
# a run on a heightfield: the ground under the wheel tracks, the ride's spectra

def wheel_tracks(run):
    """``(s, xy, ground)`` of a run: the distance the base's origin has travelled over the ground
    (m, (n,)), each wheel centre's x-y in F0 (m, (n, wheels, 2): the base pose carrying the
    wheel joint's position in F1) and the ground's height under it (m, (n, wheels):
    :meth:`ssmm_core.engine.contact.Terrain.height`, the heightfield's bilinear height on its grid)."""
    from ssmm_core.engine import spatial

    terrain = run_terrain(run)
    r = machine_of(run)["r_wheels"]
    quat = np.stack([run[P + f"base.quaternion[{k}]"] for k in range(1, 5)], axis=1)
    p = np.stack([run[P + f"base.position.{a}"] for a in "xyz"], axis=1)
    centres = np.array([p[i] + r @ spatial.rq(quat[i]) for i in range(len(p))])  # r E: F1 to F0
    ground = np.array([[terrain.height(x, y) for x, y in row[:, :2]] for row in centres])
    s = np.r_[0.0, np.cumsum(np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1])))]
    return s, centres[:, :, :2], ground


def _fig_track_profiles(run, out, paths):
    """The ground's height under each wheel along the path (one panel per side: left, right
    track), against the distance the base has travelled."""
    s, _, ground = wheel_tracks(run)
    mach = machine_of(run)
    fig, axes = _plt().subplots(2, 1, sharex=True, sharey=True, figsize=(8, 5))
    for ax, side in zip(axes, ("left", "right")):
        for k in mach["side_wheels"][side]:
            ax.plot(s, 1e3 * ground[:, k - 1], lw=1, label=_wheel_label(k, run))
        ax.set(ylabel="ground height (mm)", title=f"{side} track")
        ax.legend(fontsize=7)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("distance travelled by the base (m)")
    fig.suptitle(f"Terrain profile under the wheel tracks ({run['name']})")
    _save(fig, out, "track_profiles.png", paths)


#: the IMU's vertical specific force (F1 z, m/s²): about its mean, the base's vertical
#: acceleration as an accelerometer on the base measures it
VERTICAL_ACCELERATION = P + "imu.specific_force.z"


def ride_window(run):
    """The stretch of a run the ride's figures and metrics cover: its steady driving
    (:func:`steady_window`), else the whole run."""
    window = steady_window(run)
    return window if window is not None else (float(run["time"][0]), float(run["time"][-1]))


#: the ride's RMS values (:func:`ride_rms`): key -> (what, unit)
RIDE_RMS = {"rms_vertical_acceleration": ("base vertical acceleration (IMU specific force z about its mean)", "m/s²"),
            "rms_pitch_rate": ("base pitch rate (omega y, F1)", "deg/s"),
            "rms_arm_angle_error": ("arm joint 1 angle error (reference - angle)", "deg")}


def ride_rms(run) -> dict:
    """The RMS values of :data:`RIDE_RMS` over the ride's window (:func:`ride_window`), the mean
    horizontal speed there (``"mean_speed"``, m/s) and the arm error's mean (its static part,
    ``"mean_arm_angle_error"``, deg); NaN for a column the run lacks. ``run``:
    a loaded run, or any mapping of results.csv columns by name."""
    t = run["time"]
    window = ride_window(run)
    sel = (t >= window[0]) & (t <= window[1])
    rms = lambda x: float(np.sqrt(np.mean(np.square(x[sel]))))  # noqa: E731
    has = lambda *names: all(n in run for n in names)  # noqa: E731
    arm = P + f"{machine_of(run)['arm']}.angle" if "meta" in run else P + "arm[1].angle"
    out = {"rms_vertical_acceleration": (rms(run[VERTICAL_ACCELERATION] - np.mean(run[VERTICAL_ACCELERATION][sel]))
                                         if has(VERTICAL_ACCELERATION) else np.nan),
           "rms_pitch_rate": rms(np.degrees(run[P + "base.omega.y"])) if has(P + "base.omega.y") else np.nan,
           "rms_arm_angle_error": rms(np.degrees(run["arm.reference"] - run[arm])) if has("arm.reference", arm) else np.nan,
           "mean_speed": float(np.mean(speed(run)[sel])) if has(P + "base.velocity_world.x") else np.nan,
           "mean_arm_angle_error": (float(np.degrees(np.mean((run["arm.reference"] - run[arm])[sel])))
                                    if has("arm.reference", arm) else np.nan)}
    return out


def welch_psd(t, x, segment=2.56):
    """``(f, psd)``: Welch's estimate (``scipy.signal.welch``, Hann segments of ``segment`` s or
    the whole record if shorter, half overlapping, mean removed) of the one-sided PSD of x
    sampled at the times t (s): f in Hz, psd in x's unit² per Hz."""
    from scipy.signal import welch

    fs = (len(t) - 1) / (t[-1] - t[0])
    return welch(np.asarray(x, float), fs=fs, nperseg=min(len(x), int(round(segment * fs))), detrend="constant")


PSD_MAX_FREQUENCY = 50.0  #: Hz, the PSD figure's range: the body modes and the contact bumping at 1-2 m/s


def _fig_ride_psd(run, out, paths):
    """The PSDs of the base's vertical acceleration (:data:`VERTICAL_ACCELERATION`) and of arm
    joint 1's angle over the ride's window (:func:`ride_window`)."""
    sel = in_window(run, ride_window(run))
    t = run["time"][sel]
    arm = P + f"{machine_of(run)['arm']}.angle"
    panels = [(VERTICAL_ACCELERATION, 1.0, "base vertical acceleration ((m/s²)²/Hz)"),
              (arm, np.degrees(1.0), "arm joint 1 angle (deg²/Hz)")]
    panels = [pn for pn in panels if pn[0] in run]
    fig, axes = _plt().subplots(len(panels), 1, sharex=True, figsize=(7, 2.5 + 2 * len(panels)), squeeze=False)
    for ax, (column, scale, label) in zip(axes[:, 0], panels):
        f, psd = welch_psd(t, scale * run[column][sel])
        ax.semilogy(f[1:], psd[1:], "r", lw=1)
        ax.set(ylabel=label, xlim=(0, min(PSD_MAX_FREQUENCY, f[-1])))
        ax.grid(True, which="both", alpha=0.3)
    axes[-1, 0].set_xlabel("frequency (Hz)")
    axes[0, 0].set_title(f"PSD (Welch) from t = {t[0]:.2f} to {t[-1]:.2f} s ({run['name']})")
    _save(fig, out, "ride_psd.png", paths)


def on_heightfield(run) -> bool:
    """Whether the run's terrain has a heightfield."""
    return run_terrain(run).heightfield is not None


def plot_run(run_dir, out_dir=None) -> list[Path]:
    """Write the PNG figures that fit one run into out_dir (default: the run folder)."""
    run = load_run(run_dir)
    out = Path(out_dir) if out_dir is not None else Path(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    _fig_trajectory(run, out, paths)
    moves = lambda c: c in run and np.any(np.abs(run[c]) > 1e-12)  # noqa: E731
    if moves("joystick.linear") or not moves("joystick.turn"):
        _fig_position(run, out, paths)
    if moves("joystick.turn"):
        _fig_turn_rate(run, out, paths)
    _fig_wheel_normals(run, out, paths)
    if run["contacts"] is not None:
        _fig_contact_points(run, out, paths)
    if run["contacts_left_turn"] is not None:
        _fig_left_turn_contacts(run, out, paths)
    if steady_window(run) is not None:
        _fig_total_normal(run, out, paths)
    _fig_wheel_velocities(run, out, paths)
    if P + f"{machine_of(run)['arm']}.angle" in run:
        _fig_arm(run, out, paths)
    if on_heightfield(run):  # a plane run's ground and spectra say nothing new
        _fig_track_profiles(run, out, paths)
        _fig_ride_psd(run, out, paths)
    return paths


def _runs_present(set_dir, names):
    return [load_run(Path(set_dir) / n) for n in names if (Path(set_dir) / n / "results.csv").exists()]


def _fig_compare(runs, column, scale, ylabel, title, out, name, paths):
    fig, ax = _plt().subplots(figsize=(7, 3.5))
    xlabel = "time (s)"
    for run in runs:
        t, xlabel = _command_time(run)
        ax.plot(t, scale(run[column] if isinstance(column, str) else column(run)), lw=1,
                label=f"{run['name']} ({run['load_mass']:g} kg)")
    if len({motion_start(r) for r in runs}) > 1:  # commands at different instants: each from its own
        xlabel = "time from each run's joystick command (s)"
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    _save(fig, out, name, paths)


def plot_validation(set_dir, out_dir) -> list[Path]:
    """Figures comparing the runs of a validation folder: total normal force and its FFT for
    32/64/128 contact points (figs. 4.10/4.11), and unloaded vs loaded position and turn rate."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    cps = [r for r in _runs_present(set_dir, ("straight", "straight_cp64", "straight_cp128"))
           if steady_window(r) is not None]
    if cps:
        fig = _normal_force_axes(cps, steady_window)
        _save(fig, out, "fig4_10_11_contact_points_compare.png", paths)
    straight = _runs_present(set_dir, ("straight", "straight_loaded"))
    if straight:
        _fig_compare(straight, P + "base.position.x", lambda x: x, "position x (m)",
                     "Figs. 4.2/4.4: straight line, unloaded vs 400 kg", out, "fig4_2_4_compare.png", paths)
    turns = _runs_present(set_dir, ("turn", "turn_loaded"))
    if turns:
        _fig_compare(turns, yaw_rate, np.degrees, "turning rate (deg/s)",
                     "Figs. 4.3/4.5: in-place turn, unloaded vs 400 kg", out, "fig4_3_5_compare.png", paths)
    return paths
