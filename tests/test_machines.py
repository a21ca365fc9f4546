"""The shipped machine files (issue #26 item 2): ssmm_core/data/six_wheel_loader.toml and
husky_a200.toml, beside the Cat 262C's cat262c.toml.

Kinds of check (each test's docstring says which):
* independent reference: a figure obtained without the code under test: Pinocchio's ABA on a
  tree this module builds itself from the TOML (its own parsing, Pinocchio's own inertia and
  placement constructors), the static balance of a rigid body (wheel loads sum to the weight and
  their centre of pressure lies under the centre of mass), and the Husky's published figures and
  its URDF's numbers (husky/husky, husky_description, commit dff7c81);
* self-consistency: the file against itself or the model built from it (schema entries one per
  wheel, masses the loader must reproduce, the symmetry a symmetric machine must show).

Run with ``-s`` to see the figures the tests print (loads, axle shares, Husky figures).
"""
import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from ssmm_core.engine import dynamics as dyn
from ssmm_core.engine import equilibrium
from ssmm_core.engine.contact import Terrain, contact_forces
from ssmm_core.engine.model import from_parameters, load_parameters
from ssmm_core.engine.simulator import Simulator, StateLayout

DATA = resources.files("ssmm_core").joinpath("data")
FILES = ["cat262c.toml", "six_wheel_loader.toml", "husky_a200.toml"]
NEW_FILES = ["six_wheel_loader.toml", "husky_a200.toml"]
G = 9.81

# The Husky's published figures (Clearpath A200 specification) and its URDF's numbers
# (husky/husky @ dff7c81a277e916d6169f118ab33809b429d0acf, husky_description/urdf)
HUSKY_PUBLISHED = {"mass": 50.0, "top_speed": 1.0, "length": 0.990, "width": 0.670, "payload": 75.0}
HUSKY_URDF = {"base_mass": 46.034, "wheel_mass": 2.637, "wheel_radius": 0.1651, "wheel_length": 0.1143,
              "track": 0.5708, "wheelbase": 0.5120, "base_x_size": 0.9874, "base_y_size": 0.5709}


def _path(name):
    return str(DATA.joinpath(name))


def _raw(name):
    """The TOML as parsed here, independently of ssmm_core.engine.model.load_parameters."""
    with open(_path(name), "rb") as fh:
        return tomllib.load(fh)


def _machine(name):
    return from_parameters(load_parameters(_path(name)))


def _rest(model):
    """(equilibrium, per-wheel normal loads (N), contact state) at rest on flat ground."""
    eq = equilibrium.solve(model)
    nj = model.n_joints
    s = StateLayout(model)
    contacts, _, _ = contact_forces(model, dyn.Data(model), eq.y[s.base], eq.y[s.q], np.zeros(nj),
                                    eq.y[s.deformation], Terrain.flat())
    loads = np.array([contacts.set_normal_force(f"wheel[{k}]") for k in range(1, len(model.wheel_bodies) + 1)])
    return eq, loads, contacts


# ----------------------------------------------------------------------------------- building

@pytest.mark.parametrize("name", FILES)
def test_machine_file_builds_and_validates(name):
    """Self-consistency: from_parameters(load_parameters(path)) builds a validated Model (the
    Model's own checks: tree order, symmetric positive-definite inertias, rotations), with one
    body per wheel and arm link of the file and the file's total mass (base + n pi r^2 w rho +
    arm links, summed here from the raw TOML)."""
    raw = _raw(name)
    model = _machine(name)
    w, arm = raw["wheels"], raw["arm"]
    n_wheels, n_links = len(w["positions"]), len(arm["lengths"])
    assert model.n_bodies == 1 + n_wheels + n_links
    assert len(model.wheel_bodies) == n_wheels == len(w["names"])
    assert len(model.arm_bodies) == n_links == len(arm["masses"]) == len(arm["axes"])
    mass = raw["base"]["mass"] + n_wheels * _wheel_mass(w) + sum(arm["masses"])
    assert model.total_mass == pytest.approx(mass, rel=1e-12)
    assert model.wheel_radius == w["radius"]
    eq = equilibrium.solve(model)
    assert eq.found, eq.message


@pytest.mark.parametrize("name", NEW_FILES)
def test_new_schema_entries(name):
    """Self-consistency: the schema additions of issue #26 are complete in the new files:
    [wheels] sides ("right"/"left") and axles (1 = front-most, numbered front to rear by the
    wheels' x) one per wheel, both sides on every axle; [arm_pid] dead_time and torque_limit
    positive; [imu] on the base with a 3-vector position inside the base's contact box; every
    [drivetrain] key of the Cat's file present and finite."""
    raw, cat = _raw(name), _raw("cat262c.toml")
    w = raw["wheels"]
    n = len(w["positions"])
    assert len(w["sides"]) == len(w["axles"]) == n
    assert set(w["sides"]) == {"right", "left"}
    for side, pos in zip(w["sides"], w["positions"]):
        assert (pos[1] < 0) == (side == "right")
    axles = sorted(set(w["axles"]))
    assert axles == list(range(1, len(axles) + 1))
    x_of_axle = {a: {p[0] for p, b in zip(w["positions"], w["axles"]) if b == a} for a in axles}
    assert all(len(xs) == 1 for xs in x_of_axle.values())
    xs = [x_of_axle[a].pop() for a in axles]
    assert xs == sorted(xs, reverse=True)
    for a in axles:
        assert sorted(s for s, b in zip(w["sides"], w["axles"]) if b == a) == ["left", "right"]
    assert raw["arm_pid"]["dead_time"] > 0 and raw["arm_pid"]["torque_limit"] > 0
    imu, base = raw["imu"], raw["base"]
    assert imu["body"] == "base" and len(imu["position"]) == 3
    for k, key in enumerate(("contact_x", "contact_y", "contact_z")):
        assert min(base[key]) <= imu["position"][k] <= max(base[key])
    for key, value in cat["drivetrain"].items():
        assert key in raw["drivetrain"], key
        if not isinstance(value, str):
            assert math.isfinite(raw["drivetrain"][key]) and raw["drivetrain"][key] >= 0, key


def _wheel_mass(w):
    """A wheel's mass from the raw [wheels]: ``mass`` when given (one for all), else pi r^2 w rho."""
    return w["mass"] if "mass" in w else math.pi * w["radius"] ** 2 * w["width"] * w["density"]


def _tensor(six):
    """The 3x3 tensor of a machine file's [ixx, iyy, izz, ixy, ixz, iyz] (URDF's order)."""
    ixx, iyy, izz, ixy, ixz, iyz = six
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], float)


# ------------------------------------------------------------------------------ ABA vs Pinocchio

def _pinocchio_tree(raw, pin):
    """A pinocchio.Model of the machine built from the raw TOML, not from ssmm_core.engine.model: a
    free-flyer base (uniform box inertia about its centre of mass), revolute-y wheels (solid
    cylinders: pin.Inertia.FromCylinder, axis turned from z to y) and the arm's revolute links
    (cylinders along x: axis turned from z to x, centre at l/2), with the file's placements (the
    arm's first joint pitched by joint_pitch about y at joint_position)."""
    pm = pin.Model()
    pm.gravity = pin.Motion(np.array(raw["gravity"], float), np.zeros(3))
    base = raw["base"]
    a, b, c = base["size"]
    m = base["mass"]
    root = pm.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    box = np.diag([b * b + c * c, a * a + c * c, a * a + b * b]) * m / 12.0
    if "inertia" in base:  # the file's full tensor about com
        box = _tensor(base["inertia"])
    pm.appendBodyToJoint(root, pin.Inertia(m, np.array(base["com"], float), box), pin.SE3.Identity())
    w = raw["wheels"]
    r, width = w["radius"], w["width"]
    mw = _wheel_mass(w)
    z_to_y = pin.SE3(pin.utils.rotate("x", math.pi / 2), np.zeros(3))
    wheel_inertia = z_to_y.act(pin.Inertia.FromCylinder(mw, r, width))
    if "inertia" in w:  # the file's tensor (one for all wheels)
        wheel_inertia = pin.Inertia(mw, np.zeros(3), _tensor(w["inertia"]))
    for name, pos in zip(w["names"], w["positions"]):
        jid = pm.addJoint(root, pin.JointModelRY(), pin.SE3(np.eye(3), np.array(pos, float)), name)
        pm.appendBodyToJoint(jid, wheel_inertia, pin.SE3.Identity())
    arm = raw["arm"]
    joint = {"x": pin.JointModelRX, "y": pin.JointModelRY, "z": pin.JointModelRZ}
    parent = root
    placement = pin.SE3(pin.utils.rotate("y", math.radians(arm["joint_pitch"])), np.array(arm["joint_position"], float))
    for k, (l, ml, ax) in enumerate(zip(arm["lengths"], arm["masses"], arm["axes"])):
        parent = pm.addJoint(parent, joint[ax](), placement, f"link{k + 1}")
        z_to_x = pin.SE3(pin.utils.rotate("y", math.pi / 2), np.array([l / 2, 0.0, 0.0]))
        pm.appendBodyToJoint(parent, z_to_x.act(pin.Inertia.FromCylinder(ml, arm["radius"], l)), pin.SE3.Identity())
        placement = pin.SE3(np.eye(3), np.array([l, 0.0, 0.0]))
    return pm


@pytest.mark.parametrize("name", FILES)
def test_aba_matches_pinocchio_built_from_the_toml(name):
    """Independent reference: ssmm_core's ABA (the public aba, floating base, gravity) equals
    Pinocchio's aba on a tree built here from the same TOML by another path (see
    _pinocchio_tree), at 20 random states, joint torques and base poses, to 1e-9 relative."""
    pin = pytest.importorskip("pinocchio")
    raw = _raw(name)
    model = _machine(name)
    pm = _pinocchio_tree(raw, pin)
    pd = pm.createData()
    assert pm.nv == 6 + model.n_joints
    rng = np.random.default_rng(26)
    data = dyn.Data(model)
    worst = 0.0
    for _ in range(20):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        pos, omega, vel = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        q = rng.uniform(-np.pi, np.pi, model.n_joints)
        qd = rng.normal(size=model.n_joints)
        tau = model.total_mass * rng.normal(size=model.n_joints)
        # our base state: quaternion (scalar first, world-to-body E = rq(p)), position (F0),
        # omega and velocity (F1); Pinocchio's: position, quaternion (x, y, z, w) of the same
        # rotation (body to world: E transposed), then [linear; angular] body velocity
        x = np.concatenate([quat, pos, omega, vel])
        q_pin = np.concatenate([pos, quat[1:], quat[:1], q])
        v_pin = np.concatenate([vel, omega, qd])
        ddq = pin.aba(pm, pd, q_pin, v_pin, np.concatenate([np.zeros(6), tau]))
        a_base, qdd = dyn.aba(model, data, x, q, qd, tau)
        ours = np.concatenate([a_base[3:], a_base[:3], qdd])
        err = np.abs(ours - ddq).max() / max(1.0, np.abs(ddq).max())
        worst = max(worst, err)
        assert err < 1e-9
    print(f"\n{model.name}: ABA vs Pinocchio, largest relative difference {worst:.2e}")


# -------------------------------------------------------------------------------- at rest

@pytest.mark.parametrize("name", FILES)
def test_wheel_loads_at_rest_balance_the_weight(name):
    """Independent reference (the statics of a body at rest): on flat ground the wheels' normal
    loads (from the equilibrium state, the contact law evaluated afresh) sum to the weight
    m g within 0.1 % (nothing else touches the ground), every wheel carries a positive load, and
    their centre of pressure lies under the machine's centre of mass within 1 mm."""
    model = _machine(name)
    eq, loads, contacts = _rest(model)
    weight = model.total_mass * G
    assert eq.found, eq.message
    assert abs(loads.sum() - weight) < 1e-3 * weight
    assert loads.min() > 0.0
    wheel_points = np.concatenate([model.contact_sets[f"wheel[{k}]"] for k in range(1, len(model.wheel_bodies) + 1)])
    assert abs(contacts.force[wheel_points, 2].sum() - contacts.total_normal_force) < 1e-9 * weight
    fz = contacts.force[wheel_points, 2]
    cop = (fz[:, None] * contacts.position[wheel_points, :2]).sum(axis=0) / fz.sum()
    s = StateLayout(model)
    com = equilibrium.centre_of_mass(model, eq.y[s.base], eq.y[s.q])
    assert np.abs(cop - com[:2]).max() < 1e-3
    print(f"\n{model.name}: weight {weight:.2f} N, wheel loads sum {loads.sum():.2f} N "
          f"({loads.sum() / weight - 1:+.1e}); loads " + ", ".join(f"{v:.1f}" for v in loads)
          + f" N; centre of pressure - centre of mass {np.abs(cop - com[:2]).max() * 1e3:.3f} mm")


def test_six_wheel_axle_load_sharing():
    """Self-consistency (reported, not a reference): the three axles' shares of the weight at
    rest on flat ground. A rigid body on three axles is statically indeterminate (two equations,
    vertical force and pitch moment, for three axle loads); here the tyres' compliance decides.
    Checked: every axle carries load, left and right wheels of an axle the same (the machine is
    left/right symmetric), the shares sum to 1, and the axle loads' moment about the centre of
    mass vanishes (the pitch balance: the one relation between the shares the statics fixes)."""
    name = "six_wheel_loader.toml"
    raw, model = _raw(name), _machine(name)
    eq, loads, _ = _rest(model)
    axles = np.array(raw["wheels"]["axles"])
    sides = np.array(raw["wheels"]["sides"])
    xs = np.array([p[0] for p in raw["wheels"]["positions"]])
    per_axle = np.array([loads[axles == a].sum() for a in (1, 2, 3)])
    for a in (1, 2, 3):
        right, left = loads[(axles == a) & (sides == "right")], loads[(axles == a) & (sides == "left")]
        assert right.sum() == pytest.approx(left.sum(), rel=1e-6)
    shares = per_axle / loads.sum()
    assert shares.min() > 0.0 and shares.sum() == pytest.approx(1.0)
    s = StateLayout(model)
    com = equilibrium.centre_of_mass(model, eq.y[s.base], eq.y[s.q])
    x_axle = np.array([xs[axles == a][0] for a in (1, 2, 3)])
    pitch = math.cos(eq.pose["pitch"])
    moment = (per_axle * (x_axle * pitch + eq.y[4] - com[0])).sum()
    assert abs(moment) < 2e-3 * loads.sum() * 1.0  # 2 mm of lever (rim points lie off the axle's x)
    print(f"\n{model.name}: axle loads front/middle/rear " + " / ".join(f"{v:.0f}" for v in per_axle)
          + " N, shares " + " / ".join(f"{100 * v:.1f} %" for v in shares)
          + f"; centre of mass x = {com[0] - eq.y[4]:.4f} m in F1 (axles at " + ", ".join(f"{v:g}" for v in x_axle) + ")")


# ------------------------------------------------------------------------------------ Husky

def test_husky_against_its_urdf_and_published_figures():
    """Independent reference: the Husky file against the URDF's numbers (husky_description @
    dff7c81: inertial_link mass 46.034, wheel mass 2.637, wheel_radius, wheel_length, track,
    wheelbase, base_x/y_size) and the published A200 figures.

    * mass: base + wheels equal the URDF's own total, 56.582 kg, exactly; that is 13.2 % above the
      published 50 kg (the URDF's figure is kept), so the check against 50 kg is only that it is
      within 15 %; the assumed arm adds 3.2 kg;
    * footprint: the external width 670 mm against the outer faces of the tyres, track + tyre
      width (0.5708 + 0.1143 = 0.685 m), within 3 %; the external length 990 mm against the base
      box's length (base_x_size 0.9874 m: the bumpers, not the wheels, make the length; the wheels
      span only wheelbase + 2 r = 0.842 m), within 1 %;
    * top speed: the drive's top_speed is the published 1.0 m/s (also husky_control's max_velocity).
    """
    raw, model = _raw("husky_a200.toml"), _machine("husky_a200.toml")
    u, pub = HUSKY_URDF, HUSKY_PUBLISHED
    w = raw["wheels"]
    assert raw["base"]["mass"] == u["base_mass"]
    assert w["radius"] == u["wheel_radius"] and w["width"] == u["wheel_length"]
    masses = [I[3, 3] for I in model.inertia]
    for b in model.wheel_bodies:
        assert masses[b] == pytest.approx(u["wheel_mass"], rel=1e-6)
    urdf_total = u["base_mass"] + 4 * u["wheel_mass"]
    vehicle = masses[0] + sum(masses[b] for b in model.wheel_bodies)
    assert vehicle == pytest.approx(urdf_total, rel=1e-6)
    assert abs(vehicle - pub["mass"]) / pub["mass"] < 0.15
    ys = sorted({p[1] for p in w["positions"]})
    xs = sorted({p[0] for p in w["positions"]})
    track, wheelbase = ys[-1] - ys[0], xs[-1] - xs[0]
    assert track == pytest.approx(u["track"]) and wheelbase == pytest.approx(u["wheelbase"])
    width = track + w["width"]
    length = max(raw["base"]["contact_x"]) - min(raw["base"]["contact_x"])
    assert length == pytest.approx(u["base_x_size"])
    assert abs(width - pub["width"]) / pub["width"] < 0.03
    assert abs(length - pub["length"]) / pub["length"] < 0.01
    assert wheelbase + 2 * w["radius"] < length
    assert raw["drivetrain"]["top_speed"] == pub["top_speed"]
    _, loads, _ = _rest(model)
    right = loads[[s == "right" for s in w["sides"]]].sum() / loads.sum()
    print(f"\nHusky A200: URDF total {urdf_total:.3f} kg (model base + wheels {vehicle:.3f} kg, "
          f"{100 * (vehicle / pub['mass'] - 1):+.1f} % against the published {pub['mass']:g} kg), with the "
          f"arm {model.total_mass:.3f} kg; width track + tyre {width:.4f} m against {pub['width']} m "
          f"({100 * (width / pub['width'] - 1):+.1f} %), length {length:.4f} m against {pub['length']} m "
          f"({100 * (length / pub['length'] - 1):+.2f} %); top speed {raw['drivetrain']['top_speed']} m/s; "
          f"right wheels carry {100 * right:.1f} % (the base's centre of mass on the centreline: docs/machines.md)")


def test_husky_contact_scaling():
    """Self-consistency of the contact scaling the Husky file explains: at rest its tyres deflect
    by the same fraction of the radius as the Cat's (largest deflection / r within 25 % of the
    Cat's) and the bounce on the tyres has a damping ratio D sum(sqrt d) / (2 sqrt(1.5 K sum(sqrt d)
    m)) within 25 % of the Cat's."""
    figures = {}
    for name in ("cat262c.toml", "husky_a200.toml"):
        model = _machine(name)
        _, _, contacts = _rest(model)
        d = -contacts.position[contacts.in_contact, 2]
        ssd = np.sqrt(d).sum()
        K, D, m = model.contact.K, model.contact.D, model.total_mass
        zeta = D * ssd / (2 * math.sqrt(1.5 * K * ssd * m))
        figures[name] = (d.max() / model.wheel_radius, zeta, math.sqrt(1.5 * K * ssd / m) / (2 * math.pi), d.min(), d.max())
    (cat_d, cat_z, *_), (hus_d, hus_z, *_) = figures.values()
    assert abs(hus_d / cat_d - 1) < 0.25
    assert abs(hus_z / cat_z - 1) < 0.25
    for name, (dr, z, f, dmin, dmax) in figures.items():
        print(f"\n{name}: deflections {dmin * 1e3:.1f}-{dmax * 1e3:.1f} mm (max {100 * dr:.1f} % of r), "
              f"bounce {f:.2f} Hz, damping ratio {100 * z:.1f} %")


# ------------------------------------------------------------------------------- straight run

def _equal_torque_run(name, drive, kp, kd, dt, t_end=20.0, distance=4.0):
    """The machine of a file started at rest on flat ground and driven by the core simulator
    alone (no drivetrain): ``drive`` N m on every wheel, the arm held by a PD (kp, kd, updated
    every ``dt`` s) about its rest angles on top of the equilibrium's holding torques, until it
    has covered ``distance`` m. Returns (model, simulator, yaw in rad)."""
    model = _machine(name)
    eq = equilibrium.solve(model)
    s = StateLayout(model)
    sim = Simulator(model, Terrain.flat(), h=1e-3, y0=eq.y)
    nw = len(model.wheel_bodies)
    arm = [b - 1 for b in model.arm_bodies]
    q_rest = eq.y[s.q][arm]
    while sim.y[4] < distance and sim.t < t_end:
        q, qd = sim.y[s.q][arm], sim.y[s.qd][arm]
        sim.advance(dt, np.concatenate([np.full(nw, drive), eq.arm_torques + kp * (q_rest - q) - kd * qd]))
    assert sim.y[4] >= distance
    return model, sim, sim.base_pose()[2][2]


RUNS = {
    # name: (N m per wheel, arm PD kp, kd, its update interval (s), drift limit (m), yaw limit (deg))
    # 1200 N m / 250 N m s/rad = 4.8 rad/s, 2.2 m/s free-rolling; 6 N m / 1.85: 0.53 m/s
    "six_wheel_loader.toml": (1200.0, 2e5, 2e4, 0.01, 0.01, 0.1),
    "husky_a200.toml": (6.0, 20.0, 1.0, 0.002, 0.02, 0.5),
}


@pytest.mark.parametrize("name", RUNS)
def test_equal_wheel_torques_drive_straight(name):
    """Self-consistency: the same constant torque on every wheel and the arm held
    (_equal_torque_run) drive a machine 4 m nearly straight. The six-wheel machine is left/right
    symmetric: less than 1 cm of lateral drift and 0.1 deg of yaw (symmetry). The Husky's base
    centre of mass lies 0.65 mm right of the centreline (the URDF's 8.5 cm lateral offset is read
    as an x/y swap: docs/machines.md) and its inertia has products: reported, with the looser
    < 2 cm and < 0.5 deg."""
    drive, kp, kd, dt, drift, yaw_limit = RUNS[name]
    model, sim, yaw = _equal_torque_run(name, drive, kp, kd, dt)
    assert abs(sim.y[5]) < drift
    assert abs(math.degrees(yaw)) < yaw_limit
    print(f"\n{model.name}: equal wheel torques, x {sim.y[4]:.3f} m in {sim.t:.2f} s, lateral drift "
          f"{sim.y[5] * 1e3:.3g} mm, yaw {math.degrees(yaw):.3g} deg")
