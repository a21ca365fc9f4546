"""harness.results.plots and harness.results.report on synthetic run folders whose analytic values are known."""
import csv
import html
import json
import math
from pathlib import Path

import numpy as np
import pytest

from harness.results import plots, report
from ssmm_core.engine.model import cat262c
from ssmm_core.components.plant import output_table

DT = 0.005
G = 9.81
R_WHEEL = 0.45
DEG = math.pi / 180

# the columns of results.csv as harness.cosim.master writes them
INPUTS = ["joystick.accelerator", "joystick.linear", "joystick.turn", "arm.reference",
          "terrain.normal.x", "terrain.normal.y", "terrain.normal.z", "terrain.offset"]
PLANT = [o.name for o in output_table(cat262c()) if o.kind == "Real"]  # the one output table
COLUMNS = (["time"] + INPUTS + [f"drivetrain.wheel[{k}].torque" for k in range(1, 5)] + ["pid.torque"]
           + ["plant." + c for c in PLANT])


def weight(load=0.0):
    return plots.machine(load)["weight"]


def bump(n_cp, v=1.0):
    return v * n_cp / (2 * math.pi * R_WHEEL)


def ramp(t, t0, t1, t2, t3):
    """0 before t0, linear to 1 at t1, 1 until t2, linear to 0 at t3."""
    return np.interp(t, [t0, t1, t2, t3], [0.0, 1.0, 1.0, 0.0])


def write_run(run_dir, duration, values, scenario, n_cp=None, load=0.0, contacts=False):
    """A run folder: results.csv (every column, zero unless given in ``values``: name -> f(t)) and run.json."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True)
    t = np.round(np.arange(0.0, duration + DT / 2, DT), 9)
    data = np.zeros((len(t), len(COLUMNS)))
    data[:, 0] = t
    defaults = {"joystick.accelerator": 0.3, "terrain.normal.z": 1.0, "arm.reference": -30 * DEG,
                "plant.arm[1].angle": -30 * DEG, "plant.base.quaternion[1]": 1.0, "plant.base.position.z": 0.95,
                "pid.torque": -0.5 * 3.3 * math.cos(15 * DEG) * 1034 * G}
    for name, f in {**defaults, **values}.items():
        data[:, COLUMNS.index(name)] = f(t) if callable(f) else f
    with open(run_dir / "results.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, quoting=csv.QUOTE_NONNUMERIC)
        w.writerow(COLUMNS)
        w.writerows(data.tolist())
    plant = {"load_mass": load} if n_cp is None else {"load_mass": load, "contact_points_per_wheel": n_cp}
    meta = {"scenario": scenario, "description": f"synthetic {scenario}", "duration": duration,
            "communication_step": 1e-3, "record_interval": DT, "load_mass": load,
            "components": {"plant": {"fmu": "SsmmDynamics.fmu", "parameters": plant},
                           "pid": {"fmu": "SsmmArmPid.fmu", "parameters": {}},
                           "drivetrain": {"fmu": "SsmmDrivetrain.fmu", "parameters": {}}},
            "wall_time": 1.0, "real_time_factor": duration / 1.0}
    (run_dir / "run.json").write_text(json.dumps(meta), encoding="utf-8")
    if contacts:
        n = 32 if n_cp is None else n_cp
        cp = np.zeros((len(t), 4, n + 1))
        cp[:, :, 0] = np.maximum(0, np.sin(2 * math.pi * t))[:, None] * 1000.0
        np.savez_compressed(run_dir / "contact_points.npz", time=t, normal_force=cp)
    return run_dir


def straight_values(n_cp=32, amplitude=300.0):
    """Joystick full 7.6-11.7 s; v ramps 0 -> 1 m/s over 7.5-8.0 s, holds 1 m/s until 11.75 s and
    stops: 4.0 m travelled. Total normal force = weight + a sine at the bumping frequency; rear
    wheels carry twice the front; the arm sags 0.5° during the speed ramp."""
    def v(t):
        return np.where(t <= 11.75, np.clip((t - 7.5) / 0.5, 0, 1), 0.0)

    def x(t):
        return np.where(t < 8.0, np.clip(t - 7.5, 0, None) ** 2, np.minimum(0.25 + (t - 8.0), 4.0))

    W = weight()
    return {"joystick.linear": lambda t: ramp(t, 7.5, 7.6, 11.7, 11.8),
            "plant.base.velocity_world.x": v, "plant.base.velocity.x": v, "plant.base.position.x": x,
            "plant.contact.total_normal_force": lambda t: W + amplitude * np.sin(2 * math.pi * bump(n_cp) * t),
            "plant.wheel[1].normal_force": W / 6, "plant.wheel[3].normal_force": W / 6,
            "plant.wheel[2].normal_force": W / 3, "plant.wheel[4].normal_force": W / 3,
            "plant.arm[1].angle": lambda t: -30 * DEG + 0.5 * DEG * np.sin(math.pi * np.clip((t - 7.5) / 0.45, 0, 1))}


def turn_values(rate_deg, load=0.0):
    """In-place turn: joystick.turn full 1.9-11.9 s, yaw rate rate_deg (deg/s) on 1.9-11.9 s; the
    left wheels carry as much as the right ones at rest and 1.2 × as much while turning."""
    W = weight(load)
    w = lambda t: np.where((t >= 1.9) & (t <= 11.9), rate_deg * DEG, 0.0)  # noqa: E731
    return {"joystick.turn": lambda t: ramp(t, 1.5, 1.9, 11.9, 12.1),
            "plant.base.omega.z": w, "plant.base.omega_world.z": w, "plant.imu.yaw_rate": w,
            "plant.base.velocity.y": lambda t: 0.01 * np.sin(t),
            "plant.base.omega.x": lambda t: 0.02 * np.cos(3 * t),
            "plant.wheel[1].normal_force": W / 4.4, "plant.wheel[2].normal_force": W / 4.4,
            "plant.wheel[3].normal_force": lambda t: np.where((t >= 1.9) & (t <= 11.9), 1.2, 1.0) * W / 4.4,
            "plant.wheel[4].normal_force": lambda t: np.where((t >= 1.9) & (t <= 11.9), 1.2, 1.0) * W / 4.4,
            # right wheels backward, left forward, equal on each side (eq. 2.24)
            "plant.wheel[1].rate": lambda t: -2.0 * ramp(t, 1.5, 1.9, 11.9, 12.1),
            "plant.wheel[2].rate": lambda t: -2.0 * ramp(t, 1.5, 1.9, 11.9, 12.1),
            "plant.wheel[3].rate": lambda t: 2.0 * ramp(t, 1.5, 1.9, 11.9, 12.1),
            "plant.wheel[4].rate": lambda t: 2.0 * ramp(t, 1.5, 1.9, 11.9, 12.1)}


@pytest.fixture(scope="module")
def full_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("validation")
    write_run(root / "straight", 14.0, straight_values(32, 300.0), "straight", contacts=True)
    write_run(root / "straight_cp64", 14.0, straight_values(64, 150.0), "straight", n_cp=64)
    write_run(root / "straight_cp128", 14.0, straight_values(128, 75.0), "straight", n_cp=128)
    write_run(root / "turn", 13.0, turn_values(-37.0), "turn")
    write_run(root / "turn_loaded", 13.0, turn_values(-27.0, 400.0), "turn_loaded", load=400.0)
    write_run(root / "circle", 13.0, turn_values(-30.0), "circle")  # an arc: judged for load transfer
    return root


def by_what(rows):
    return {r.what: r for r in rows}


def find(rows, text):
    hits = [r for r in rows if text in r.what]
    assert hits, f"no row containing {text!r}"
    return hits[0]


def test_steady_window_and_segments():
    t = np.round(np.arange(0, 10, DT), 9)
    x = ramp(t, 2.0, 2.5, 8.0, 8.5)
    assert plots.held_segments(t, x, 1.0) == [(2.5, 8.0)]
    run = {"time": t, "joystick.linear": x, "joystick.turn": 0 * t}
    assert plots.steady_window(run) == (3.5, 8.0)
    assert plots.motion_start(run) == pytest.approx(2.005)
    assert plots.steady_window({"time": t, "joystick.linear": 0 * t}) is None


def test_spectrum_recovers_a_sine():
    t = np.arange(0, 3.2, DT)
    f, a = plots.spectrum(t, 5.0 + 200.0 * np.sin(2 * math.pi * 11.32 * t))
    assert plots.peak_frequency(f, a, (5, 60)) == pytest.approx(11.32, abs=0.05)
    assert a.max() == pytest.approx(200.0, rel=0.03)
    assert plots.bump_frequency(1.0, 32) == pytest.approx(11.318, abs=1e-3)


def test_wheel_centre_velocities_rigid_body():
    r = plots.machine()["r_wheels"]
    assert r[0] == pytest.approx([1.0, -0.7375, -0.5])  # front right
    run = {f"plant.base.{q}.{a}": np.zeros(2) for q in ("velocity", "omega") for a in "xyz"}
    run["plant.base.omega.z"] = np.ones(2)
    run["plant.base.velocity.x"] = np.full(2, 0.5)
    vel = plots.wheel_centre_velocities(run)
    assert vel.shape == (2, 4, 3)
    np.testing.assert_allclose(vel[0, :, 0], 0.5 - r[:, 1])  # v + ω × r: x = vx − ωz·ry
    np.testing.assert_allclose(vel[0, :, 1], r[:, 0])        # y = ωz·rx


def test_rows_recover_synthetic_values(full_set):
    rows = report.validation_rows(full_set)
    assert all(r.simulated is not None for r in rows), [r for r in rows if r.simulated is None]
    assert find(rows, "unloaded: steady speed").simulated == pytest.approx(1.0, abs=1e-12)
    dist = find(rows, "distance travelled")
    assert dist.simulated == pytest.approx(4.0, abs=1e-3) and dist.ok
    assert find(rows, "turn rate, unloaded").simulated == pytest.approx(37.0, abs=1e-9)
    assert find(rows, "turn rate, 400 kg").simulated == pytest.approx(27.0, abs=1e-9)
    change = find(rows, "turn rate change")
    assert change.simulated == pytest.approx(-10.0, abs=1e-9) and change.ok
    for n_cp in (32, 64, 128):
        nf = find(rows, f"{n_cp} CPs: mean vs weight")
        assert abs(nf.simulated - weight()) / weight() < 2e-4 and nf.ok
        peak = find(rows, f"frequency, {n_cp} CPs")
        assert peak.simulated == pytest.approx(bump(n_cp), abs=0.1) and peak.ok
    assert find(rows, "ripple (std), 32").simulated == pytest.approx(300 / math.sqrt(2), rel=0.03)
    assert find(rows, "ripple (std), 64").ok and find(rows, "ripple (std), 128").ok
    rf = find(rows, "rear / front")
    assert rf.simulated == pytest.approx(2.0, rel=1e-12) and rf.ok
    oi = find(rows, "turning (circle): outer / inner")
    assert oi.simulated == pytest.approx(1.2, rel=1e-12) and oi.ok and "left" in oi.note
    in_place = find(rows, "turning (turn): outer / inner")  # no centrifugal load: shown, not judged
    assert in_place.simulated == pytest.approx(1.2, rel=1e-12) and in_place.ok is None
    sag = find(rows, "arm sag")
    assert sag.simulated == pytest.approx(0.5, abs=1e-9) and sag.ok
    tau = find(rows, "holding torque")
    assert tau.simulated == pytest.approx(0.5 * 3.3 * math.cos(15 * DEG) * 1034 * G / 1e3, rel=1e-9) and tau.ok
    kin = find(rows, "wheel surface speed")
    assert kin.simulated < 1e-12 and kin.ok
    centre = find(rows, "wheel-centre velocities")  # true by construction: shown, not judged
    assert centre.ok is None


def test_wheel_kinematics_row_fails_on_wrong_wheel_speeds(tmp_path):
    """A deliberately broken run (the rear-right wheel 10 % slower than the front-right one in the
    turn) fails the wheel-kinematics row: the row can fail."""
    values = turn_values(-37.0)
    values["plant.wheel[2].rate"] = lambda t: -1.8 * ramp(t, 1.5, 1.9, 11.9, 12.1)
    write_run(tmp_path / "turn", 13.0, values, "turn")
    kin = find(report.validation_rows(tmp_path), "wheel surface speed")
    assert kin.simulated == pytest.approx(0.45 * 0.2, rel=1e-6) and kin.ok is False


def test_missing_runs_give_empty_rows(tmp_path):
    write_run(tmp_path / "straight", 14.0, straight_values(), "straight")
    rows = report.validation_rows(tmp_path)
    turn = find(rows, "turn rate, unloaded")
    assert turn.simulated is None and turn.ok is None and "run not present" in turn.note and "'turn'" in turn.note
    assert find(rows, "128 CPs: mean vs weight").simulated is None
    assert "straight_cp128" in find(rows, "128 CPs: mean vs weight").note
    assert find(rows, "unloaded: steady speed").simulated == pytest.approx(1.0)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert all(r.simulated is None for r in report.validation_rows(empty))


@pytest.mark.slow
def test_plot_run_writes_figures(full_set, tmp_path):
    paths = plots.plot_run(full_set / "straight", tmp_path / "p")
    names = {p.name for p in paths}
    assert {"fig4_2_position_velocity.png", "fig4_8_contact_points.png", "fig4_9_wheel_normal_forces.png",
            "fig4_10_11_total_normal_force.png", "fig4_12_13_wheel_velocities.png", "fig4_14_arm.png"} <= names
    assert "fig4_3_turn_rate.png" not in names
    assert all(p.exists() and p.stat().st_size > 1000 for p in paths)
    turn = {p.name for p in plots.plot_run(full_set / "turn", tmp_path / "t")}
    assert "fig4_3_turn_rate.png" in turn and "fig4_8_contact_points.png" not in turn
    assert "fig4_9_left_turn_contact_points.png" not in turn


@pytest.mark.slow
def test_left_turn_contact_points_figure(tmp_path):
    """ssmm validate records the turn mirrored to the left (validation.left_turn) with per-point
    forces; a run folder with that file gets the per-contact-point fig. 4.9."""
    from harness.studies import validation
    from harness.scenarios import load_scenario

    turn = load_scenario("turn")
    left = validation.left_turn(turn)
    assert np.array_equal(left.joystick["turn"][1], -turn.joystick["turn"][1])
    assert np.array_equal(left.joystick["linear"][1], turn.joystick["linear"][1])
    run = write_run(tmp_path / "turn", 13.0, turn_values(37.0), "turn")
    t = np.arange(1, 100) * DT
    np.savez_compressed(run / "contact_points_left_turn.npz", time=t, normal_force=np.ones((len(t), 4, 33)))
    names = {p.name for p in plots.plot_run(run, tmp_path / "p")}
    assert "fig4_9_left_turn_contact_points.png" in names


@pytest.mark.slow
def test_write_report_html(tmp_path):
    write_run(tmp_path / "straight", 14.0, straight_values(), "straight", contacts=True)
    write_run(tmp_path / "turn", 13.0, turn_values(-37.0), "turn")
    out = report.write_report(tmp_path)
    assert out == tmp_path / "report.html"
    text = out.read_text(encoding="utf-8")
    for row in report.validation_rows(tmp_path):
        assert f"<td>{html.escape(row.what)}</td>" in text
    assert "run not present" in text and "straight_cp64" in text and "real-time factor" in text
    srcs = [s.split('"')[0] for s in text.split('<img src="')[1:]]
    assert any(s.startswith("plots/straight/") for s in srcs) and any("compare" in s for s in srcs)
    assert all((tmp_path / s).exists() for s in srcs)


def test_report_single_run(tmp_path):
    run_dir = write_run(tmp_path / "r", 13.0, turn_values(-37.0), "turn")
    out = report.report_single_run(run_dir)
    text = out.read_text(encoding="utf-8")
    assert out == run_dir / "report.html"
    assert "in-place turn rate, unloaded" in text and "run not present" not in text
    assert '<img src="fig4_3_turn_rate.png"' in text and (run_dir / "fig4_3_turn_rate.png").exists()


def test_static_rear_front_is_the_lever_rule():
    # appendix A.3 by hand: base 2389 kg at x = 0; arm 1034 kg, its centre 1.65 m from the joint
    # at x = -1.2 m, the arm 15° off horizontal at q = -30° (Xtree pitch 15°); axles at x = 1.0
    # (front) and -0.2 (rear); each wheel's 47.7 kg on its own axle
    wheel = math.pi * 0.45 ** 2 * 0.25 * 300.0
    x_arm = -1.2 + 1.65 * math.cos(math.radians(15.0))
    front = 2389.0 * 0.2 / 1.2 + 1034.0 * (x_arm + 0.2) / 1.2 + 2 * wheel
    rear = 2389.0 + 1034.0 + 4 * wheel - front
    assert plots.static_rear_front(math.radians(-30.0)) == pytest.approx(rear / front, rel=1e-9)
    # 400 kg at the tip (3.3 m along the arm) moves load to the front axle
    assert plots.static_rear_front(math.radians(-30.0), 400.0) < 0.6 * (rear / front)
