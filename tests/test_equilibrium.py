"""The start at rest on the terrain (issue #24, item 1) and the static limits (item 2).

Kinds of check (each test's docstring says which):
* analytic: against a figure computed by hand from the parameter file, independently of the
  code under test (W cos theta, W sin theta, g (sin theta - mu cos theta), the pitch the step's
  geometry gives, the centre of mass and tipping angles from the bodies' masses and positions);
* stationarity: the state the solve returns has ydot = 0 under the holding torques (the
  simulator's own derivative, a different code path from the solve's RNEA);
* runs: FMU-free runs of the system the FMUs run (harness.cosim.core_run) and, for flat ground,
  the three-FMU co-simulation, with thresholds from the issue.
"""
import json
import math

import numpy as np
import pytest

from fmu_helpers import fmu_dir, fmus  # noqa: F401 - session fixtures (FMUs built once)
from harness.cosim import core_run, experiment
from harness.cosim.core_run import run_core
from harness.results import plots
from harness.scenarios import load_scenario
from ssmm_core.engine import equilibrium
from ssmm_core.components import plant
from ssmm_core.engine.contact import Terrain
from ssmm_core.engine.model import ContactParams, cat262c, load_parameters
from ssmm_core.engine.simulator import Simulator
from ssmm_core.parsers import machine as machines

MODEL = cat262c()
G = 9.81
WEIGHT = MODEL.total_mass * G
LIMITS = equilibrium.static_limits(MODEL)
PARAMS = load_parameters()
WHEELBASE = PARAMS["wheels"]["positions"][0][0] - PARAMS["wheels"]["positions"][1][0]  # 1.2 m

SCENARIO = """
duration = "{duration} s"
[arm]
reference = "-30 deg"
[start]
heading = "{heading} deg"
{terrain}
"""


def _slope(theta_deg, across=False):
    """A plane through the origin rising at theta towards +x (or +y, ``across``)."""
    t = math.radians(theta_deg)
    n = [0.0, -math.sin(t), math.cos(t)] if across else [-math.sin(t), 0.0, math.cos(t)]
    return f'[terrain]\nnormal = [{n[0]!r}, {n[1]!r}, {n[2]!r}]\noffset = "0 m"\n'


STEP_REAR = """
[[terrain.plane]]
normal = [0, 0, 1]
offset = "0 m"
[[terrain.plane]]   # 5 cm higher behind x = 0.4 m: under the rear axle (x = -0.2 m), not the front (1 m)
normal = [0, 0, 1]
offset = "5 cm"
region = ["-1000 m", "0.4 m", "-1000 m", "1000 m"]
"""


def _scenario(tmp_path, terrain="", duration=1.0, heading=0.0, name="s", extra=""):
    path = tmp_path / f"{name}.toml"
    path.write_text(SCENARIO.format(duration=duration, heading=heading, terrain=terrain) + extra, encoding="utf-8")
    return load_scenario(path)


def _speed(d):
    return np.sqrt(sum(d[f"plant.base.velocity_world.{a}"] ** 2 for a in "xyz"))


# -- the solve ------------------------------------------------------------------------------------

def test_centre_of_mass_and_tipping_angles_by_hand():
    """Analytic: the centre of mass from the parameter file's masses and positions (base at its
    centre, wheels at their joints, arm at half its length along its axis after roty(15 deg)
    and the joint's -30 deg), and the tipping angles atan(a / h) over the wheels' contact lines,
    h above the wheels' lowest points; friction limit atan(mu)."""
    b, w, a = PARAMS["base"], PARAMS["wheels"], PARAMS["arm"]
    mw = math.pi * w["radius"] ** 2 * w["width"] * w["density"]
    # the arm's axis in F1: Xtree = roty(15 deg) xlt(p), then the joint's roty(q); a frame rotated
    # by roty(phi) (Featherstone's coordinate transform E) has its x axis at E^T e_x = (cos phi, 0,
    # -sin phi) in the parent
    phi = math.radians(a["joint_pitch"] + PARAMS["initial"]["arm_angles"][0])
    arm_com = np.array(a["joint_position"]) + a["lengths"][0] / 2 * np.array([math.cos(phi), 0.0, -math.sin(phi)])
    masses = [b["mass"]] + [mw] * 4 + [a["masses"][0]]
    points = [np.array(b["com"])] + [np.array(p) for p in w["positions"]] + [arm_com]
    com = sum(m * p for m, p in zip(masses, points)) / sum(masses)
    assert LIMITS.com == pytest.approx(com, abs=1e-9)
    h = com[2] - (w["positions"][0][2] - w["radius"])
    xs = [p[0] for p in w["positions"]]
    ys = [p[1] for p in w["positions"]]
    assert LIMITS.com_height == pytest.approx(h)
    assert LIMITS.tip_backward == pytest.approx(math.atan((com[0] - min(xs)) / h))
    assert LIMITS.tip_forward == pytest.approx(math.atan((max(xs) - com[0]) / h))
    assert LIMITS.tip_sideways == pytest.approx(math.atan((max(ys) - abs(com[1])) / h))
    assert LIMITS.friction == pytest.approx(math.atan(PARAMS["contact"]["mu"]))
    # the Cat 262C's figures (docs/conventions.md): tips backward first, slides before it tips
    # forward or sideways
    deg = LIMITS.degrees()
    assert deg["tip_backward"] < deg["friction"] < min(deg["tip_forward"], deg["tip_sideways"])


@pytest.mark.parametrize("theta", [0.0, 10.0])
def test_equilibrium_on_a_slope_carries_the_weight(theta):
    """Analytic and stationarity: facing up a slope of theta, the contact normal forces sum to
    W cos theta and the tangential ones to W sin theta up the slope (to 1e-6 W); the state is at
    rest (ydot = 0 to 1e-6 under the holding torques) and on its wheels only."""
    t = math.radians(theta)
    n = np.array([-math.sin(t), 0.0, math.cos(t)])
    terrain = Terrain.flat(n, 0.0)
    start = equilibrium.solve(MODEL, terrain)
    assert start.found, start.message
    sim = Simulator(MODEL, terrain, 1e-3, start.y)
    tau = np.r_[start.wheel_torques, start.arm_torques]
    ydot = sim.derivative(tau)
    assert np.abs(ydot).max() < 1e-6
    c = sim.contacts(refresh=False)
    assert c.total_normal_force == pytest.approx(WEIGHT * math.cos(t), rel=1e-6)
    force = c.force.sum(axis=0)
    uphill = np.array([math.cos(t), 0.0, math.sin(t)])
    assert force @ uphill == pytest.approx(WEIGHT * math.sin(t), abs=1e-6 * WEIGHT)
    assert force @ n == pytest.approx(WEIGHT * math.cos(t), rel=1e-6)
    assert c.set_normal_force("base") == 0.0 and c.set_normal_force("arm_tip") == 0.0
    assert all(c.set_normal_force(f"wheel[{k}]") > 0 for k in range(1, 5))


def test_step_under_the_rear_axle_pitches_as_the_geometry_says():
    """Analytic (geometry): with the rear axle on a 5 cm step the base pitches nose down by
    asin(0.05 m / wheelbase) more than on flat ground (the tyres' deflections, set by the loads,
    are nearly the same), within 0.2 deg."""
    flat = equilibrium.solve(MODEL, Terrain.flat())
    step = equilibrium.solve(MODEL, Terrain.piecewise(((0, 0, 1), 0.0), [((-1e3, 0.4, -1e3, 1e3), (0, 0, 1), 0.05)]))
    assert flat.found and step.found
    expected = math.degrees(math.asin(0.05 / WHEELBASE))
    assert math.degrees(step.pose["pitch"] - flat.pose["pitch"]) == pytest.approx(expected, abs=0.2)


def test_no_equilibrium_beyond_the_limits():
    """Analytic limits: an equilibrium on the wheels exists below min(friction, tipping) for the
    heading and none above the friction limit or the backward tipping limit; the message says
    so and the start is the undeflected machine at rest on the terrain."""
    below = 0.8 * min(LIMITS.friction, LIMITS.tip_backward)
    tip = 0.5 * (LIMITS.tip_backward + LIMITS.friction)  # above tipping, below friction
    slide = LIMITS.friction + math.radians(1.0)  # sideways: above friction, below tipping
    assert slide < LIMITS.tip_sideways
    for theta, across, found in ((below, False, True), (tip, False, False), (slide, True, False)):
        n = [0.0, -math.sin(theta), math.cos(theta)] if across else [-math.sin(theta), 0.0, math.cos(theta)]
        start = equilibrium.solve(MODEL, Terrain.flat(n, 0.0))
        assert start.found is found, (math.degrees(theta), start.message)
        if not found:
            assert start.message.startswith("no static equilibrium")
            assert np.all(start.y[MODEL.n_joints * 2 + 13:] == 0.0) and np.all(start.y[7:13] == 0.0)


def test_start_modes_and_the_thesis_script_drop():
    """The default start is the equilibrium; start = "given" (the thesis-script configuration)
    keeps the script's initial condition, z = 0.95 m with undeflected tyres."""
    y, start = plant.initial_conditions(plant.PlantParameters(), MODEL, machines.load("cat262c"))
    assert start is not None and start.found and y[6] == pytest.approx(start.pose["z"])
    y, start = plant.initial_conditions(plant.PlantParameters(start="given"), MODEL, machines.load("cat262c"))
    assert start is None and y[6] == 0.95
    assert experiment.configurations()["thesis-script"]["plant"]["start"] == "given"
    with pytest.raises(ValueError, match="start must be one of"):
        plant.start_mode(plant.PlantParameters(start="dropped"), machines.load("cat262c"))


def test_given_start_is_the_machine_files_initial_pose():
    """A machine file of the user's own (the Cat's file with another [initial] pose): start =
    "given" starts the base at that file's base_position and base_rpy, in the core and in the
    plant FMU's declared defaults (the values the test wrote, read back; not the Cat's 0.95 m)."""
    text = (machines.DATA / "cat262c.toml").read_text(encoding="utf-8")
    old = "base_position = [0.0, 0.0, 0.95]"
    assert old in text and "base_rpy = [0.0, 0.0, 0.0]" in text
    text = text.replace(old, "base_position = [1.5, -2.0, 0.4]").replace(
        "base_rpy = [0.0, 0.0, 0.0]", "base_rpy = [0.0, 0.0, 30.0]")
    mine = machines.from_text(text, "my_robot.toml")
    y, start = plant.initial_conditions(plant.PlantParameters(start="given"), mine.model, mine)
    assert start is None
    assert y[4:7].tolist() == [1.5, -2.0, 0.4]
    half = math.radians(30.0) / 2  # a yaw of 30 deg: q = (cos, 0, 0, sin) of half the angle (world to body)
    assert np.allclose(np.abs(y[:4]), [math.cos(half), 0.0, 0.0, math.sin(half)], atol=1e-15)
    defaults = {p.name: p.start for p in mine.plant_ports() if p.causality == "parameter"}
    assert [defaults[f"initial.position.{a}"] for a in "xyz"] == [1.5, -2.0, 0.4]
    assert defaults["initial.yaw"] == pytest.approx(math.radians(30.0), abs=1e-15)
    assert defaults["initial.roll"] == 0.0 and defaults["initial.pitch"] == 0.0
    # the equilibrium start keeps the file's x, y and heading
    y, start = plant.initial_conditions(plant.PlantParameters(), mine.model, mine)
    assert start.found and y[4:6] == pytest.approx([1.5, -2.0], abs=1e-9)
    assert start.pose["yaw"] == pytest.approx(math.radians(30.0), abs=1e-9)


def test_start_keys_reach_the_plant(tmp_path):
    """[start] position and heading are the plant's initial x, y and yaw; the equilibrium keeps
    them."""
    text = SCENARIO.format(duration=1.0, heading=90.0, terrain="").replace(
        "[start]", '[start]\nposition = ["2 m", "-50 cm"]')
    path = tmp_path / "start.toml"
    path.write_text(text, encoding="utf-8")
    s = load_scenario(path)
    c = core_run.core_components(s)
    assert c.sim.y[4:6] == pytest.approx([2.0, -0.5])
    assert c.start.pose["yaw"] == pytest.approx(math.pi / 2)
    assert plant.plant_outputs(c.sim)["base.yaw"] == pytest.approx(math.pi / 2)


def test_run_json_says_when_there_is_no_equilibrium(tmp_path, capsys):
    """run.json's initial_state and the run's log (stderr) name a start without equilibrium."""
    theta = math.degrees(0.5 * (LIMITS.tip_backward + LIMITS.friction))
    s = _scenario(tmp_path, _slope(theta))
    system = experiment.system_for(s, tmp_path)
    (tmp_path / "run.json").write_text(json.dumps({"status": "complete"}), encoding="utf-8")
    experiment.note_start(tmp_path, system, s)
    info = json.loads((tmp_path / "run.json").read_text(encoding="utf-8"))["initial_state"]
    assert info["start"] == "equilibrium" and info["equilibrium"] is False
    assert "no static equilibrium" in info["message"] and "no static equilibrium" in capsys.readouterr().err


# -- runs from the start --------------------------------------------------------------------------

def _check_rest(d, theta, speed_limit=0.01):
    """The issue's start criteria: N(0) within 2 % of W cos theta, within 5 % over the first
    second, base speed below ``speed_limit`` throughout, the base never rising (0.1 mm: the
    integration's round-off level motion)."""
    t, normal = d["time"], d["plant.contact.total_normal_force"]
    w = WEIGHT * math.cos(math.radians(theta))
    assert normal[0] == pytest.approx(w, rel=0.02)
    assert np.abs(normal[t <= 1.0] / w - 1.0).max() < 0.05
    assert _speed(d).max() < speed_limit
    z = d["plant.base.position.z"]
    assert z.max() - z[0] < 1e-4


def test_core_run_starts_at_rest_on_flat_ground(tmp_path):
    """Runs (issue's figures): flat ground, neutral joystick, 1.5 s."""
    d, extra = run_core(_scenario(tmp_path, duration=1.5))
    assert extra["start"].found
    _check_rest(d, 0.0)


def test_core_run_starts_at_rest_on_the_rear_step(tmp_path):
    """Runs and geometry: the rear axle on a 5 cm step at t = 0: the run starts pitched as the
    solve says (asin(0.05 / wheelbase) above the flat pitch, test above) and stays at rest."""
    d, extra = run_core(_scenario(tmp_path, STEP_REAR, duration=1.0))
    flat = equilibrium.solve(MODEL)
    pitch = np.degrees(d["plant.base.pitch"] - flat.pose["pitch"])
    assert pitch[0] == pytest.approx(math.degrees(math.asin(0.05 / WHEELBASE)), abs=0.2)
    assert _speed(d).max() < 0.01
    assert np.ptp(pitch) < 0.05


def test_core_run_holds_on_a_10_degree_slope(tmp_path):
    """Runs and stationarity: 10 deg, facing uphill, neutral joystick, the drive starting with
    the equilibrium's wheel holding torques (``initial_torque[k]``, set by
    harness.cosim.experiment.system_for): nothing moves (base speed < 1 mm/s; the drive started
    at zero torque rolled back about 2 cm at up to 6 cm/s)."""
    s = _scenario(tmp_path, _slope(10.0), duration=1.5)
    c = core_run.core_components(s)
    assert np.allclose(c.drive.torques(c.drive_state), c.start.wheel_torques, rtol=0, atol=0)
    d, _ = run_core(s)
    _check_rest(d, 10.0, speed_limit=1e-3)


def test_fmu_run_holds_on_a_10_degree_slope(fmu_dir, tmp_path):
    """Runs (three-FMU co-simulation): 10 deg, facing uphill, neutral: the drivetrain FMU is
    given the equilibrium's holding torques as parameters and the run equals the core run."""
    from harness.studies import regress

    s = _scenario(tmp_path, _slope(10.0), duration=1.0)
    res = experiment.run_scenario(s, tmp_path / "fmu", fmu_dir, progress=False)
    d = regress.read_csv(res.csv)
    _check_rest(d, 10.0, speed_limit=1e-3)
    core, _ = run_core(s)
    for name in ("plant.base.position.x", "plant.base.pitch", "plant.contact.total_normal_force"):
        assert np.allclose(d[name], core[name], rtol=1e-9, atol=1e-9), name


def _check_start(d, theta):
    """Start criteria on a slope: N(0) within 2 % of W cos theta, the base rising less than 1 mm
    and no faster than 10 cm/s (the drop start rose 0.59 m and moved at 3.7 m/s on 10 deg)."""
    normal, z = d["plant.contact.total_normal_force"], d["plant.base.position.z"]
    assert normal[0] == pytest.approx(WEIGHT * math.cos(math.radians(theta)), rel=0.02)
    assert z.max() - z[0] < 1e-3 and _speed(d).max() < 0.1


def test_core_run_10_degree_slope_start(tmp_path):
    """Runs, analytic: on 10 deg, facing uphill, the start criteria."""
    d, _ = run_core(_scenario(tmp_path, _slope(10.0), duration=1.0))
    _check_start(d, 10.0)


def test_fmu_run_starts_at_rest_on_flat_ground(fmu_dir, tmp_path):
    """Runs (three-FMU co-simulation): flat ground, the issue's criteria, and the FMU run equal
    to the core run (the plant FMU solves the same equilibrium at initialisation)."""
    from harness.studies import regress

    s = _scenario(tmp_path, duration=1.0)
    res = experiment.run_scenario(s, tmp_path / "fmu", fmu_dir, progress=False)
    d = regress.read_csv(res.csv)
    _check_rest(d, 0.0)
    core, _ = run_core(s)
    for name in ("plant.base.position.z", "plant.base.pitch", "plant.contact.total_normal_force"):
        assert np.allclose(d[name], core[name], rtol=1e-9, atol=1e-9), name
    info = json.loads((tmp_path / "fmu" / "run.json").read_text(encoding="utf-8"))["initial_state"]
    assert info["equilibrium"] is True


def test_fmu_run_on_a_10_degree_slope(fmu_dir, tmp_path):
    """Runs (three-FMU co-simulation), analytic: the plant FMU solves its start on the slope it
    is given (the terrain parameter): N(0) = W cos theta within 2 %."""
    from harness.studies import regress

    s = _scenario(tmp_path, _slope(10.0), duration=0.5)
    d = regress.read_csv(experiment.run_scenario(s, tmp_path / "fmu", fmu_dir, progress=False).csv)
    _check_start(d, 10.0)
    core, _ = run_core(s)
    assert np.allclose(d["plant.base.position.x"], core["plant.base.position.x"], rtol=1e-9, atol=1e-9)


# -- the regimes on a slope (item 2): angles from the computed limits ---------------------------

def test_holds_below_both_limits(tmp_path):
    """Runs, limits: facing uphill on half the lower of the friction and backward tipping limits
    (7.7 deg), neutral joystick: an equilibrium exists and the machine holds (creep < 1 cm/s
    over t = 2-3 s, after the drive's integral has taken up the hold)."""
    theta = math.degrees(0.5 * min(LIMITS.friction, LIMITS.tip_backward))
    d, extra = run_core(_scenario(tmp_path, _slope(theta), duration=3.0))
    assert extra["start"].found
    t, x = d["time"], d["plant.base.position.x"]
    late = t >= 2.0
    assert abs(np.polyfit(t[late], x[late], 1)[0]) < 0.01
    assert plots.body_contact({**d, "load_mass": 0.0, "machine": None}) == {}  # on its wheels only


def test_tips_above_the_tipping_limit(tmp_path):
    """Runs, limits: facing uphill half-way between the backward tipping limit and the friction
    limit (22 deg: it cannot slide, but its centre of mass is behind the rear axle): no
    equilibrium, and within 1 s the front wheels carry nothing and the base has turned more
    than 20 deg further nose-up, onto its rear corners."""
    theta = math.degrees(0.5 * (LIMITS.tip_backward + LIMITS.friction))
    d, extra = run_core(_scenario(tmp_path, _slope(theta), duration=1.0))
    assert not extra["start"].found
    pitch = np.degrees(d["plant.base.pitch"])
    front = d["plant.wheel[1].normal_force"] + d["plant.wheel[3].normal_force"]
    assert pitch[-1] - pitch[0] < -20.0 and front[-1] == 0.0
    assert d["plant.base_corners.force.z"][-1] > 0.0
    touched = plots.body_contact({**d, "load_mass": 0.0, "machine": None})  # what ssmm run then says
    assert list(touched) == ["base box corners"] and touched["base box corners"][0] < 1.0


def test_ssmm_run_says_when_the_machine_stands_on_its_body(fmu_dir, tmp_path, capsys):
    """Runs (three-FMU co-simulation), limits: beyond the backward tipping limit `ssmm run`
    says that the base box corners touched the ground, and its report says it too; on the
    shipped 5 deg slope scenario (below every limit, a gentle ramp) it says nothing."""
    from harness import cli

    theta = math.degrees(0.5 * (LIMITS.tip_backward + LIMITS.friction))
    path = tmp_path / "tip.toml"
    path.write_text(SCENARIO.format(duration=1.0, heading=0.0, terrain=_slope(theta)), encoding="utf-8")
    assert cli.main(["run", str(path), "--out", str(tmp_path / "tip"), "--fmus", str(fmu_dir)]) == 0
    out = capsys.readouterr().out
    assert "touched the ground with more than its wheels: the base box corners from t = " in out
    assert "touched the ground with more than its wheels" in (tmp_path / "tip" / "report.html").read_text(encoding="utf-8")
    assert cli.main(["run", "slope", "--out", str(tmp_path / "slope"), "--no-plots", "--fmus", str(fmu_dir)]) == 0
    assert "touched the ground" not in capsys.readouterr().out


def test_slides_above_the_friction_limit_with_coulomb_acceleration(tmp_path):
    """Runs, analytic: standing across a slope half-way between the friction limit and the
    sideways tipping limit, the machine slides down with a = g (sin theta - mu cos theta)
    (within 15 %, fitted over t = 1-2.5 s). With mu = 0.55 the Cat 262C's window is 2.4 deg
    wide (28.8-31.2 deg) and, started undeflected, the machine rolls over in it (sliding, the
    friction at the ground tips it over the downhill wheels once mu h exceeds the half-track
    minus the load transfer of the start); so the ground here is slipperier, mu = 0.3 (limit
    16.7 deg; sideways tipping 31.2 deg, independent of mu)."""
    mu = 0.3
    c = MODEL.contact
    limits = equilibrium.static_limits(cat262c(contact=ContactParams(c.K, c.D, mu, c.Kt, c.Dt)))
    assert limits.friction == pytest.approx(math.atan(mu)) and limits.tip_sideways == LIMITS.tip_sideways
    theta = 0.5 * (limits.friction + limits.tip_sideways)
    s = _scenario(tmp_path, _slope(math.degrees(theta), across=True), duration=2.5,
                  extra=f'[plant]\n"contact.mu" = {mu}\n')
    d, extra = run_core(s)
    assert not extra["start"].found
    t, v = d["time"], d["plant.base.velocity_world.y"]  # the slope falls towards -y
    sel = (t >= 1.0) & (t <= 2.5)
    a = -np.polyfit(t[sel], v[sel], 1)[0]
    assert a == pytest.approx(G * (math.sin(theta) - mu * math.cos(theta)), rel=0.15)
    assert abs(np.degrees(d["plant.base.roll"][-1])) < 30.0  # on its wheels, not rolled over


def test_fmu_run_without_equilibrium_says_so(fmu_dir, tmp_path, capsys):
    """Runs (three-FMU co-simulation): beyond the backward tipping limit the run starts on the
    terrain at rest, warns on stderr and records it in run.json."""
    theta = math.degrees(0.5 * (LIMITS.tip_backward + LIMITS.friction))
    s = _scenario(tmp_path, _slope(theta), duration=0.05)
    experiment.run_scenario(s, tmp_path / "fmu", fmu_dir, progress=False)
    info = json.loads((tmp_path / "fmu" / "run.json").read_text(encoding="utf-8"))
    assert info["status"] == "complete"
    assert info["initial_state"]["equilibrium"] is False
    assert "no static equilibrium" in info["initial_state"]["message"]
    assert "no static equilibrium" in capsys.readouterr().err
