"""``ssmm linearize`` (harness.studies.linearize): the files it writes, the plant's Jacobians
against the mass matrix, the quaternion's reduction, the closed loop's assembly against the
co-simulation's step, and the modes against the nonlinear machine and the arm PID's own model."""
import math
import subprocess
import sys

import numpy as np
import pytest

from harness.results import plots
from harness.scenarios import load_scenario
from harness.studies import linearize as L
from ssmm_core.engine.dynamics import Data, crba, kinematics
from ssmm_core.engine.simulator import Simulator
from ssmm_core.engine.spatial import rpy_from_E, rq


@pytest.fixture(scope="module")
def rest():
    """The Cat 262C at the static equilibrium of ``straight``: operating point, both models and
    their modes."""
    op = L.operating_point(load_scenario("straight"))
    plant = L.plant_model(op)
    closed = L.closed_loop_model(op, plant)
    return op, plant, closed, L.modes(plant), L.modes(closed)


def _one(found, name):
    """The one oscillatory mode named ``name``."""
    hits = L.named(found, name)
    assert len(hits) == 1, f"{name}: {[(m.frequency, m.shares) for m in hits]}"
    return hits[0]


def test_linearize_writes_files_numpy_and_matlab_read_back(tmp_path):
    """Behaviour: `ssmm linearize straight --at 3` writes .npz and .mat files that numpy.load and
    scipy.io.loadmat read back, each matrix with as many named rows and columns as it has, the
    same numbers in both, and prints the eigen tables naming bounce and pitch."""
    from scipy.io import loadmat

    done = subprocess.run([sys.executable, "-m", "harness.cli", "linearize", "straight", "--at", "3 s",
                           "--out", str(tmp_path)], capture_output=True, text=True, encoding="utf-8", timeout=900)
    assert done.returncode == 0, done.stderr
    assert "bounce" in done.stdout and "pitch" in done.stdout and "closed loop" in done.stdout
    npz = np.load(tmp_path / "linear_straight_t3.npz")
    mat = loadmat(tmp_path / "linear_straight_t3.mat")
    for prefix, (a, b, c, d) in (("", "ABCD"), ("closed_", ("Ad", "Bd", "Cd", "Dd"))):
        states, inputs, outputs = (list(npz[prefix + k]) for k in ("states", "inputs", "outputs"))
        assert npz[a].shape == (len(states), len(states)) and npz[b].shape == (len(states), len(inputs))
        assert npz[c].shape == (len(outputs), len(states)) and npz[d].shape == (len(outputs), len(inputs))
        assert len(set(states)) == len(states) and len(set(outputs)) == len(outputs)
        for key in (a, b, c, d):
            np.testing.assert_array_equal(mat[key], npz[key])
        names = [str(np.squeeze(v)) for v in np.squeeze(mat[prefix + "states"])]
        assert names == states
    assert {"base.position.z", "base.rotation.y", "arm[1].angle", "wheel[1].rate"} <= set(npz["states"])
    assert list(npz["inputs"])[:5] == ["wheel[1].torque", "wheel[2].torque", "wheel[3].torque", "wheel[4].torque",
                                       "arm[1].torque"]
    assert "terrain.offset" in list(npz["inputs"]) and "base.pitch" in list(npz["outputs"])
    assert {"joystick.accelerator", "pid.reference"} <= set(npz["closed_inputs"])
    assert float(npz["t"]) == pytest.approx(3.0) and float(npz["dt"]) > 0


def test_at_outside_the_scenario_is_one_line(tmp_path):
    """Behaviour: --at beyond the scenario's end is refused in one line, exit 2, nothing written."""
    done = subprocess.run([sys.executable, "-m", "harness.cli", "linearize", "straight", "--at", "99",
                           "--out", str(tmp_path)], capture_output=True, text=True, encoding="utf-8", timeout=900)
    assert done.returncode == 2 and done.stderr.strip().count("\n") == 0, done.stderr
    assert "--at 99 s is outside" in done.stderr and not list(tmp_path.iterdir())


def test_torque_columns_are_the_inverse_mass_matrix(rest):
    """Physics: the accelerations' derivative by the joint torques is the inverse of the joint-space
    inertia matrix (CRBA, computed independently): ∂(a_base, q̈)/∂τ = M⁻¹[:, joints] (the contact
    forces do not depend on τ)."""
    op, *_ = rest
    model = op.model
    A, B = L.derivative_jacobians(model, Data(model), op.y, op.tau, op.parts.sim.terrain)
    nj = model.n_joints
    Minv = np.linalg.inv(crba(model, Data(model), op.y[13:13 + nj]))
    acc = np.r_[7:13, 13 + nj:13 + 2 * nj]
    np.testing.assert_allclose(B[acc], Minv[:, 6:], rtol=1e-5, atol=1e-9 * np.abs(Minv).max())
    assert A.shape == (len(op.y), len(op.y))


def test_quaternion_reduced_to_three_rotation_increments(rest):
    """Behaviour: the tangent maps are inverse (T P = I), P's rotation columns are tangent to the
    unit quaternion (p · dp = 0), and the reduced plant has one state fewer than y and no
    eigenvalue for the norm direction: every mode of the reduced A is one of the full A's."""
    op, plant, *_ = rest
    P, T = L.tangent_maps(op.y)
    np.testing.assert_allclose(T @ P, np.eye(len(op.y) - 1), atol=1e-14)
    np.testing.assert_allclose(op.y[:4] @ P[:4, :3], 0.0, atol=1e-14)
    assert plant.A.shape == (len(op.y) - 1,) * 2
    model = op.model
    A_y, _ = L.derivative_jacobians(model, Data(model), op.y, op.tau, op.parts.sim.terrain)
    full = np.linalg.eigvals(A_y)
    for s in L.named(L.modes(plant), "bounce") + L.named(L.modes(plant), "pitch"):
        assert np.min(np.abs(full - s.s)) < 1e-6 * abs(s.s)


def test_closed_loop_predicts_one_cosimulation_step(rest):
    """Behaviour: the discrete closed loop predicts the change that one nonlinear communication
    step (the core run's update order) makes to a small disturbance of the wheel rates, the arm
    angle, the drive's integrals and the PID's integral: its rows and columns are where the
    co-simulation's couplings are. The plant's part is the exact step of its linearization, the
    nonlinear plant takes one semi-implicit Euler step: within 2 % of the change."""
    op, plant, closed, *_ = rest
    names = closed.states
    kick = {"wheel[1].rate": 1e-4, "wheel[4].rate": -1e-4, "arm[1].angle": 1e-5, "drivetrain.integral.right": 0.1,
            "pid.integral": 1e-4}
    dz = np.zeros(len(names))
    for name, value in kick.items():
        dz[names.index(name)] = value

    def stepped(delta):
        state = L.OperatingPoint(op.parts, op.machine, op.t, op.y.copy(), op.tau, op.drive.copy(),
                                 [s.copy() for s in op.pids], op.inputs)
        d_names, d_idx = L.drive_state_names(op.parts.drive)
        n_p = len(plant.states)
        state.y[4:] += delta[3:n_p]  # no rotation in the kick: the quaternion is unchanged
        state.drive[d_idx] += delta[n_p:n_p + len(d_idx)]
        state.drive[op.parts.drive.layout["step_prev"]] = op.step
        state.pids[0] += delta[n_p + len(d_idx):]
        L._cosim_step(state, op.inputs)
        return np.concatenate([state.y[4:], state.drive[d_idx], state.pids[0]])

    change = stepped(dz) - stepped(np.zeros_like(dz))
    n_p = len(plant.states)
    predicted = (closed.A @ dz)[np.r_[3:len(names)]]
    for name in ("wheel[1].rate", "wheel[4].rate", "arm[1].rate", "drivetrain.integral.right",
                 "drivetrain.wheel[1].torque", "pid.integral", "pid.angle_seen", "pid.rate_seen"):
        i = names.index(name) - 3
        assert predicted[i] == pytest.approx(change[i], rel=0.02, abs=1e-12), name
    assert n_p + len(L.drive_state_names(op.parts.drive)[1]) + 3 == len(names)


def _free_response(op, index, kick, signal, t_end=2.0, dt=0.002):
    """(times, signal) of the nonlinear plant (core Simulator, holding torques) after ``kick`` is
    added to state entry ``index``; a cubic trend removed (the slow drift of the open loop's
    unstable modes under constant torques: the arm above horizontal, the wheel on a rim vertex)."""
    y0 = op.y.copy()
    y0[index] += kick
    sim = Simulator(op.model, op.parts.sim.terrain, 1e-3, y0)
    t, x = [], []
    for _ in range(int(round(t_end / dt))):
        sim.advance(dt, op.tau)
        t.append(sim.t)
        x.append(signal(sim.y))
    t, x = np.array(t), np.array(x)
    return t, x - np.polyval(np.polyfit(t, x, 3), t)


def test_bounce_and_pitch_agree_with_the_free_response(rest):
    """Physics: the linear plant's bounce and pitch frequencies are the nonlinear machine's free
    response at rest (FFT peak, 0.5-20 Hz, of the base height after a 1 mm drop of the base, and
    of the pitch after a 0.01 rad/s pitch rate) within 5 %; the response is independent of the
    linearization (the core Simulator, the torques held)."""
    op, plant, _, found, _ = rest
    height = _free_response(op, 6, 1e-3, lambda y: y[6])
    pitch = _free_response(op, 8, 1e-2, lambda y: rpy_from_E(rq(y[:4]))[1])
    for name, (t, x) in (("bounce", height), ("pitch", pitch)):
        freq, amp = plots.spectrum(t, x)
        peak = plots.peak_frequency(freq, amp, (0.5, 20.0))
        assert _one(found, name).frequency == pytest.approx(peak, rel=0.05), name


def test_modes_named_for_the_cat262c(rest):
    """Behaviour: the eigen tables of the Cat 262C name one bounce and one pitch mode between
    1 and 10 Hz, lightly damped on the tyres, each carried mostly by its own states; the closed
    loop also names the arm and the fore-aft mode on the drive, and has no unstable mode."""
    _, plant, closed, found, closed_modes = rest
    for modes in (found, closed_modes):
        bounce, pitch = _one(modes, "bounce"), _one(modes, "pitch")
        assert 1.0 < pitch.frequency < bounce.frequency < 10.0
        assert bounce.shares["bounce"] > 0.5 and pitch.shares["pitch"] > 0.5
        assert 0 < bounce.damping < 0.3
    names = {m.name for m in closed_modes}
    assert {"arm", "fore-aft on the drive", "roll", "yaw", "contact deformation"} <= names
    assert max(m.s.real for m in closed_modes) < L.NEUTRAL
    text = L.format_table(closed_modes, "closed loop")
    assert "contact deformation (" in text and text.count("\n") < 40


def test_arm_modes_are_the_rigid_arm_pid_loop(rest):
    """Physics: the closed loop's arm modes are those of the arm PID on a rigid arm on a fixed
    base (arm_pid's module docstring): J s³ + (Kd + c) s² + (Kp − k_g) s + Ki = 0, J the arm's
    inertia about its joint, c the joint friction, k_g = m g (l/2) sin(−θ) the gravity's negative
    stiffness at the arm's angle θ above horizontal: the slow pair's natural frequency within 5 %
    (the base recoils little at 0.09 Hz). No arm mode lies in 1-5 Hz: the 1-5 Hz peak `ssmm
    validate` reports is not the arm's (docs/linear-models.md)."""
    op, _, _, _, closed_modes = rest
    model, params, pid = op.model, op.machine.pid_parameters(1), op.parts.pids[0][0]
    arm = model.arm_bodies[0]
    mass, length = params["arm_mass"][1], params["arm_length"][1]
    J = model.inertia[arm][1, 1]  # about the joint's axis y, at the joint
    nj = model.n_joints
    E0, _, _ = kinematics(model, Data(model), op.y[:13], op.y[13:13 + nj], op.y[13 + nj:13 + 2 * nj])
    theta = math.asin(E0[arm][0, 2])  # the arm's x axis above horizontal
    k_g = mass * np.linalg.norm(model.gravity) * length / 2 * math.sin(theta)
    c = model.joint_friction[arm - 1] + pid.c
    roots = np.roots([J, pid.Kd + c, pid.Kp - k_g, pid.Ki])
    pair = roots[np.argmax(roots.imag)]
    arm_modes = [s for s in closed_modes if s.name == "arm"]
    slow = min((s for s in arm_modes if s.frequency > 0), key=lambda s: abs(s.s))
    assert abs(slow.s) == pytest.approx(abs(pair), rel=0.05)
    assert not [s for s in closed_modes if s.name == "arm" and 1.0 <= s.frequency <= 5.0]


def test_report_shows_the_eigen_tables(rest, tmp_path):
    """Behaviour: a run folder's report shows the eigen tables of the linear models written into
    it (``linear_*.npz``), none when there are none; a time with a decimal point stays in the
    file's name."""
    from harness.results import report

    op, plant, closed, found, closed_found = rest
    assert report.linear_section(tmp_path) == ""
    texts = L.tables("straight", 2.5, found, closed_found, closed.dt)
    files = L.save(tmp_path / "linear_straight_t2.5", plant, closed, op, found, closed_found, texts)
    assert [f.name for f in files] == ["linear_straight_t2.5.npz", "linear_straight_t2.5.mat"]
    section = report.linear_section(tmp_path)
    assert "<h2>Linear models</h2>" in section and "linear_straight_t2.5.npz" in section
    assert section.count("bounce") >= 2 and "t = 2.5 s" in section
    lin = np.load(files[0])
    assert set(lin["modes_name"]) >= {"bounce", "pitch"} and lin["closed_modes_s"].dtype == complex
