"""A URDF is a machine source (ssmm_core.parsers.urdf, ``ssmm import-urdf``; ``ssmm machines FILE``).

The fixture tests/data/husky_a200.urdf is a hand transcription of the Husky A200's kinematic and
inertial elements (husky_description, commit dff7c81; its comment says which files). The
dynamics are checked against Pinocchio reading the same URDF, the static loads against the
weight, the schema's new inertia keys against bad tensors.
"""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ssmm_core
from ssmm_core.parsers import machine as machines

pytest.importorskip("yourdfpy")
from ssmm_core.parsers import urdf  # noqa: E402

HERE = Path(__file__).resolve().parent
HUSKY_URDF = HERE / "data" / "husky_a200.urdf"
ROOT = HERE.parent


@pytest.fixture(scope="module")
def husky(tmp_path_factory):
    """The Husky fixture imported with the shipped Husky's arm appended (--arm husky_a200)."""
    out = tmp_path_factory.mktemp("urdf") / "husky.toml"
    urdf.import_urdf(HUSKY_URDF, out, arm="husky_a200")
    return machines.load(out)


# ----------------------------------------------------------------------------- Pinocchio

def _cylinder(m, r, l):
    """A solid cylinder along x about its centre (written here from the formula, not ssmm_core)."""
    side = m * (3 * r * r + l * l) / 12
    return np.diag([m * r * r / 2, side, side])


def _append_arm(pin, pm, arm):
    """Append a machine file's [arm] to a Pinocchio model as the schema defines it (docs/machines.md:
    joint 1 at roty(joint_pitch) xlt(joint_position) of the base, joint k + 1 at [l_k, 0, 0] of link
    k, centre of mass [l/2, 0, 0] and a solid cylinder unless [arm] coms/inertias say otherwise)."""
    parent = 1  # the free flyer
    axes = {"x": pin.JointModelRX, "y": pin.JointModelRY, "z": pin.JointModelRZ}
    for k, (l, m, ax) in enumerate(zip(arm["lengths"], arm["masses"], arm["axes"])):
        if k == 0:
            R = pin.rpy.rpyToMatrix(0.0, math.radians(arm["joint_pitch"]), 0.0)
            placement = pin.SE3(R, np.array(arm["joint_position"], float))
        else:
            placement = pin.SE3(np.eye(3), np.array([arm["lengths"][k - 1], 0.0, 0.0]))
        parent = pm.addJoint(parent, axes[ax](), placement, f"arm{k + 1}")
        com = np.array(arm["coms"][k] if "coms" in arm else [l / 2, 0, 0], float)
        if "inertias" in arm:
            ixx, iyy, izz, ixy, ixz, iyz = arm["inertias"][k]
            Ic = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        else:
            Ic = _cylinder(m, arm["radius"], l)
        pm.appendBodyToJoint(parent, pin.Inertia(m, com, Ic), pin.SE3.Identity())
    return pm


def _pinocchio_layout(pm, machine, joint_of):
    """For each of our joints (wheels, then arm), Pinocchio's (idx_q, nq, idx_v) by joint name."""
    names = list(pm.names)
    ours = [joint_of(n) for n in machine.wheel_names] + [f"arm{j}" for j in machine.arm_joints]
    layout = []
    for name in ours:
        jid = names.index(name)
        jm = pm.joints[jid]
        layout.append((jm.idx_q, jm.nq, jm.idx_v))
    assert len(ours) == pm.njoints - 2  # universe and the free flyer
    return layout


def _compare_aba(machine, pm, pin, layout, seed):
    from ssmm_core.tools import interop
    from model_helpers import random_state

    model, data, pd = machine.model, ssmm_core.Data(machine.model), pm.createData()
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(8):
        x, q, qd = random_state(model, rng)
        tau = 5 * rng.normal(size=model.n_joints)
        fext = 50 * rng.normal(size=(model.n_bodies, 6))
        a_base, qdd = (v.copy() for v in ssmm_core.aba(model, data, x, q, qd, tau, fext))
        q_base, v_base = interop.pinocchio_state(x, np.zeros(0), np.zeros(0))
        q_pin, v_pin, t_pin = np.zeros(pm.nq), np.zeros(pm.nv), np.zeros(pm.nv)
        q_pin[:7], v_pin[:6] = q_base, v_base
        forces = pin.StdVec_Force()
        forces.append(pin.Force.Zero())
        f_pin = [None] * pm.njoints
        f_pin[1] = fext[0]
        for k, (iq, nq, iv) in enumerate(layout):
            q_pin[iq:iq + nq] = [math.cos(q[k]), math.sin(q[k])] if nq == 2 else [q[k]]
            v_pin[iv], t_pin[iv] = qd[k], tau[k]
            f_pin[next(j for j in range(2, pm.njoints) if pm.joints[j].idx_v == iv)] = fext[k + 1]
        for j in range(1, pm.njoints):  # our forces are in body coordinates, [moment; force]
            forces.append(pin.Force(f_pin[j][3:6].copy(), f_pin[j][0:3].copy()))
        ddq = pin.aba(pm, pd, q_pin, v_pin, t_pin, forces)
        a_pin, _ = interop.from_pinocchio_acceleration(ddq)
        qdd_pin = np.array([ddq[iv] for _, _, iv in layout])
        scale = max(1.0, np.abs(ddq).max())
        worst = max(worst, np.abs(a_base - a_pin).max() / scale, np.abs(qdd - qdd_pin).max() / scale)
    return worst


def test_imported_husky_aba_matches_pinocchio(husky):
    """Independent reference: the ABA of the imported Husky equals Pinocchio's ABA of the same
    URDF (buildModelFromUrdf with a free flyer; its continuous wheel joints as cos/sin; the
    appended arm added to Pinocchio from the machine file's [arm] as the schema defines it), with
    random states, torques and external forces on every body: 1e-12 relative. Pinocchio merges the
    fixed links itself, so this also checks the importer's merge."""
    pin = pytest.importorskip("pinocchio")
    pm = pin.buildModelFromUrdf(str(HUSKY_URDF), pin.JointModelFreeFlyer())
    pm = _append_arm(pin, pm, husky.params["arm"])
    layout = _pinocchio_layout(pm, husky, lambda n: f"{n}_wheel")
    worst = _compare_aba(husky, pm, pin, layout, seed=32)
    print(f"\nimported Husky: ABA against Pinocchio, max relative difference {worst:.2e}")
    assert worst < 1e-12


SYNTHETIC = """<?xml version="1.0"?>
<robot name="probe">
  <link name="chassis">
    <inertial><origin xyz="0.1 -0.02 0.15" rpy="0.1 0.2 -0.3"/><mass value="80"/>
      <inertia ixx="3" ixy="0.1" ixz="-0.2" iyy="5" iyz="0.05" izz="6"/></inertial>
    <collision><origin xyz="0 0 0.2"/><geometry><box size="1.2 0.7 0.4"/></geometry></collision>
  </link>
  <link name="battery">
    <inertial><origin xyz="0.02 0 0.01"/><mass value="20"/>
      <inertia ixx="0.2" ixy="0" ixz="0" iyy="0.3" iyz="0" izz="0.4"/></inertial>
  </link>
  <joint name="battery_mount" type="fixed"><parent link="chassis"/><child link="battery"/>
    <origin xyz="-0.3 0.05 0.1" rpy="0 0 0.7"/></joint>
  WHEELS
  <link name="shoulder">
    <inertial><origin xyz="0.2 0.01 0.02"/><mass value="6"/>
      <inertia ixx="0.02" ixy="0.001" ixz="0" iyy="0.15" iyz="0.002" izz="0.16"/></inertial>
  </link>
  <joint name="shoulder_pitch" type="revolute"><parent link="chassis"/><child link="shoulder"/>
    <origin xyz="0.3 0 0.45" rpy="0 0.25 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="100" velocity="2"/></joint>
  <link name="forearm">
    <inertial><origin xyz="0.15 0 -0.01"/><mass value="3"/>
      <inertia ixx="0.01" ixy="0" ixz="0.001" iyy="0.05" iyz="0" izz="0.05"/></inertial>
  </link>
  <joint name="elbow" type="revolute"><parent link="shoulder"/><child link="forearm"/>
    <origin xyz="0.45 0 0"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="100" velocity="2"/></joint>
  <link name="tool"/>
  <joint name="tool_mount" type="fixed"><parent link="forearm"/><child link="tool"/><origin xyz="0.35 0 0"/></joint>
</robot>
"""
WHEEL = """
  <link name="{n}_tyre">
    <inertial><mass value="4"/><inertia ixx="0.05" ixy="0" ixz="0" iyy="0.08" iyz="0" izz="0.05"/></inertial>
    <collision><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder length="0.15" radius="0.2"/></geometry></collision>
  </link>
  <joint name="{n}_wheel" type="continuous"><parent link="chassis"/><child link="{n}_tyre"/>
    <origin xyz="{x} {y} 0.05"/><axis xyz="0 1 0"/></joint>"""


def test_urdf_arm_and_merged_base_match_pinocchio(tmp_path):
    """Independent reference: a URDF written here with a base of two links (a fixed battery
    offset and rotated, inertial frames rotated: the merge by the parallel-axis theorem), four
    wheels and a two-joint arm (pitched first joint, a z joint, a tool frame for the tip) imports
    ([arm] inertias and coms) to a model whose ABA equals Pinocchio's on the same URDF (1e-12)."""
    pin = pytest.importorskip("pinocchio")
    wheels = "".join(WHEEL.format(n=n, x=x, y=y) for n, x, y in
                     (("fl", 0.4, 0.4), ("fr", 0.4, -0.4), ("rl", -0.4, 0.4), ("rr", -0.4, -0.4)))
    path = tmp_path / "probe.urdf"
    path.write_text(SYNTHETIC.replace("WHEELS", wheels))
    _, machine = urdf.import_urdf(path, tmp_path / "probe.toml")
    arm = machine.params["arm"]
    assert arm["axes"] == ["y", "z"] and arm["lengths"] == [0.45, 0.35]
    assert arm["joint_pitch"] == pytest.approx(math.degrees(0.25), abs=1e-12)
    assert machine.model.total_mass == pytest.approx(80 + 20 + 4 * 4 + 6 + 3, rel=1e-14)
    pm = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
    names = {"shoulder_pitch": "arm1", "elbow": "arm2"}
    for jid, name in enumerate(pm.names):
        if name in names:
            pm.names[jid] = names[name]
    layout = _pinocchio_layout(pm, machine, lambda n: f"{n}_wheel")
    worst = _compare_aba(machine, pm, pin, layout, seed=33)
    print(f"\nURDF with an arm and a merged base: ABA against Pinocchio, max relative difference {worst:.2e}")
    assert worst < 1e-12


# ----------------------------------------------------------------------------- statics

@pytest.mark.slow
def test_static_wheel_loads_sum_to_the_weight(husky):
    """Independent reference (force and moment balance): at rest on flat ground the wheels'
    normal loads of the imported Husky sum to its weight (1e-6), and their centre of pressure lies
    under the machine's centre of mass (within 2 mm: the tyres' contact patches sit under the wheel
    centres up to their deflection)."""
    from ssmm_core.tools import facts
    from ssmm_core.engine.equilibrium import centre_of_mass

    loads, weight, eq = facts.static_loads(husky.model)
    assert eq.found
    assert loads.sum() == pytest.approx(weight, rel=1e-6)
    pos = np.array(husky.params["wheels"]["positions"])
    cop = (loads[:, None] * pos[:, :2]).sum(0) / loads.sum()
    com = centre_of_mass(husky.model, np.r_[1.0, np.zeros(12)], eq.y[13:13 + husky.model.n_joints])
    assert np.abs(cop - com[:2]).max() < 2e-3


# ----------------------------------------------------------------------------- the schema

BAD = [  # (table, key, its bad value, a key of the table to delete, the message)
    ("base", "inertia", "[1.0, 1.0, 1.0, 2.0, 0.0, 0.0]", None, "not positive definite"),
    ("base", "inertia", "[0.1, 0.1, 1.0, 0.0, 0.0, 0.0]", None, "triangle inequality"),
    ("base", "inertia", "[1.0, 1.0, 1.0]", None, "must be 6 numbers"),
    ("wheels", "inertia", "[[0.1, 0.2, 0.1, 0, 0, 0], [0.1, 0.2, 0.1, 0, 0, 0]]", None, "one per wheel (4)"),
    ("wheels", "mass", "[2.0, 2.0]", None, "one positive mass (kg) per wheel (4)"),
    ("wheels", "inertia", "[0.1, 0.2, 0.1, 0.0, 0.0, 0.0]", "mass", "must be a number"),  # nor density
    ("arm", "inertias", "[[0.1, 0.1, 0.1, 0, 0, 0]]", None, "one entry per arm joint"),
    ("arm", "inertias", "[[0.1, 0.1, 0.1, 0, 0, 0], [0.1, 0.1, 0.3, 0, 0, 0]]", None, "link 2: violates the triangle"),
]


def _with(text, table, key, value, delete=None):
    """The machine file's text with ``key = value`` in ``[table]`` (replacing the key's line if
    it is there) and the key ``delete`` of that table removed; (text, the key's line number)."""
    lines = text.splitlines()
    head = lines.index(f"[{table}]")
    stop = next((i for i in range(head + 1, len(lines)) if lines[i].startswith("[")), len(lines))
    body = [row for row in lines[head + 1:stop] if not (delete and row.startswith(f"{delete} ="))]
    at = next((i for i, row in enumerate(body) if row.startswith(f"{key} =")), None)
    if at is None:
        body.insert(0, f"{key} = {value}")
        at = 0
    else:
        body[at] = f"{key} = {value}"
    lines = lines[:head + 1] + body + lines[stop:]
    return "\n".join(lines) + "\n", head + 2 + at


@pytest.mark.parametrize("table, key, value, delete, message", BAD)
def test_bad_inertia_is_refused_with_file_and_line(husky, tmp_path, table, key, value, delete, message):
    """Change guard of the schema: a bad inertia key (not positive definite, against the
    triangle inequality, the wrong length, a tensor without its mass) is a MachineError naming
    the file, the key's line and the key."""
    text, line = _with(husky.path.read_text(encoding="utf-8"), table, key, value, delete)
    bad = tmp_path / "bad.toml"
    bad.write_text(text, encoding="utf-8")
    with pytest.raises(machines.MachineError) as info:
        machines.load(bad)
    where = f"[{table}] density" if delete == "mass" else f"[{table}] {key}"  # no mass: density needed
    assert f"bad.toml:{line if delete is None else ''}" in str(info.value) and f"{where}: " in str(info.value)
    assert message in str(info.value)


def test_triangle_inequality_and_parallel_axis_by_hand():
    """Independent reference (analytic): two unit point masses at x = +-1 combine to 2 kg at the
    origin with I = diag(0, 2, 2) (the parallel-axis theorem); a thin rod's tensor diag(0+, I, I)
    sits on the triangle inequality's edge and passes, diag(1, 1, 3) does not."""
    from ssmm_core.engine import inertia

    m, c, I = inertia.combine([(1.0, [1, 0, 0], np.zeros((3, 3))), (1.0, [-1, 0, 0], np.zeros((3, 3)))])
    assert m == 2 and np.allclose(c, 0) and np.allclose(I, np.diag([0, 2, 2]))
    assert inertia.problem([1e-9, 1.0, 1.0, 0, 0, 0]) is None
    assert "triangle" in inertia.problem([1.0, 1.0, 3.0, 0, 0, 0])


# ----------------------------------------------------------------------------- the CLI

@pytest.mark.slow
def test_cli_import_urdf_and_machines_file(tmp_path):
    """Change guard of the commands: ``ssmm import-urdf`` writes a file machine.load accepts,
    with the URDF's masses (base 46.034 kg, 4 x 2.637 kg) and the source's sha256 in its header;
    ``ssmm machines FILE`` prints its facts (mass, wheels, static loads summing to the weight)."""
    import hashlib

    out = tmp_path / "husky.toml"
    cmd = [sys.executable, "-m", "harness.cli", "import-urdf", str(HUSKY_URDF), "--arm", "husky_a200", "-o", str(out)]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    machine = machines.load(out)
    assert machine.mass == pytest.approx(46.034 + 4 * 2.637 + 3.2, rel=1e-12)
    assert hashlib.sha256(HUSKY_URDF.read_bytes()).hexdigest() in machine.text
    assert str(ROOT) not in machine.text  # no paths of this machine
    done = subprocess.run([sys.executable, "-m", "harness.cli", "machines", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    for fact in ("mass:", "59.782 kg", "wheels:", "2 right + 2 left", "spin inertia 0.04411", "static wheel loads:",
                 "arm joints:"):
        assert fact in done.stdout
    bad = subprocess.run([sys.executable, "-m", "harness.cli", "import-urdf", str(tmp_path / "none.urdf"), "-o",
                          str(tmp_path / "x.toml")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "import-urdf" in bad.stderr


def test_shipped_husky_is_the_fixtures_import():
    """Change guard: the shipped husky_a200.toml's URDF-given values (base mass, inertia tensor,
    contact box, wheels' mass, inertia, radius, width, positions, IMU) are those the importer
    reads from the transcribed fixture; its base centre of mass is the URDF's with x and y
    swapped (docs/machines.md says why)."""
    text, imported = urdf.import_urdf(HUSKY_URDF, None, arm="husky_a200")
    shipped = machines.load("husky_a200").params
    got = imported.params
    for table, keys in (("base", ("mass", "inertia", "contact_x", "contact_y", "contact_z")),
                        ("wheels", ("mass", "inertia", "radius", "width", "positions", "names", "sides", "axles")),
                        ("imu", ("position",))):
        for key in keys:
            assert shipped[table][key] == got[table][key], (table, key)
    x, y, z = got["base"]["com"]
    assert shipped["base"]["com"] == [y, x, z]
