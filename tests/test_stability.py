"""Stability on slopes with the compliant tyres (issue #40).

Kinds of check (each test's docstring says which):
* physics (runs): FMU-free runs of the system the FMUs run (harness.cosim.core_run) on slopes
  placed by the computed limits (never hard-coded angles), with the issue's thresholds;
* analytic: against a figure computed by hand (atan(mu), g (sin theta - mu cos theta), the
  rigid-geometry limits of ssmm_core.engine.equilibrium.static_limits, tested against the
  parameter file by hand in tests/test_equilibrium.py);
* behaviour: the command line writes what it says.
"""
import dataclasses
import math

import numpy as np
import pytest

from fmu_helpers import fmu_dir, fmus  # noqa: F401 - session fixtures (FMUs built once)
from harness import cli
from harness.cosim.core_run import run_core
from harness.results import stability as table
from harness.scenarios import load_scenario
from ssmm_core.engine import equilibrium, stability
from ssmm_core.engine.model import cat262c
from ssmm_core.parsers import machine as machines

MODEL = cat262c()
G = 9.81
#: side slope rising to the left, facing uphill, a diagonal (rising to the front left)
HEADINGS = (90.0, 0.0, 45.0)
_LIMITS = {}


def limits(heading, model=MODEL):
    key = (heading, model.contact.mu)
    if key not in _LIMITS:
        _LIMITS[key] = stability.heading_limits(model, heading)
    return _LIMITS[key]


def _scenario(tmp_path, theta_deg, heading_deg, duration, mu=None):
    """The Cat on a plane through the origin at ``theta_deg`` rising towards +x, turned so that
    the slope rises at ``heading_deg`` seen from it (measured in the plane), neutral joystick."""
    t = math.radians(theta_deg)
    n = [-math.sin(t), 0.0, math.cos(t)]
    yaw = math.degrees(stability.machine_yaw(math.radians(heading_deg), t))
    text = (f'duration = "{duration} s"\n[arm]\nreference = "-30 deg"\n[start]\nheading = "{yaw!r} deg"\n'
            f'[terrain]\nnormal = [{n[0]!r}, {n[1]!r}, {n[2]!r}]\noffset = "0 m"\n')
    if mu is not None:
        text += f'[plant]\n"contact.mu" = {mu!r}\n'
    path = tmp_path / f"slope-{theta_deg:.3f}-{heading_deg:g}.toml"
    path.write_text(text, encoding="utf-8")
    return load_scenario(path)


DOWNHILL = np.array([-1.0, 0.0])  # the fall line of _scenario's planes, world x-y


def _speed_along(d, direction):
    return d["plant.base.velocity_world.x"] * direction[0] + d["plant.base.velocity_world.y"] * direction[1]


def _creep(d, t0=0.0):
    """The base's largest horizontal speed after t0 (m/s)."""
    sel = d["time"] >= t0
    return float(np.hypot(d["plant.base.velocity_world.x"][sel], d["plant.base.velocity_world.y"][sel]).max())


def _com_height(d, k, start):
    """z (m) of the machine's centre of mass at record k (the base pose recorded, the joints at
    the start's angles)."""
    from ssmm_core.engine.model import _quat_from_rpy

    rpy = [d[f"plant.base.{a}"][k] for a in ("roll", "pitch", "yaw")]
    x = np.r_[_quat_from_rpy(rpy), [d[f"plant.base.position.{a}"][k] for a in "xyz"], np.zeros(6)]
    nj = MODEL.n_joints
    return equilibrium.centre_of_mass(MODEL, x, start.y[13:13 + nj])[2]


# -- the solve on the loaded wheels -----------------------------------------------------------------

def test_three_wheel_equilibrium_is_accepted_and_stationary():
    """Physics (stationarity): on the side slope between the first-wheel-off and the sliding
    limits an equilibrium exists on three wheels, the off wheel named; the state is at rest
    (ydot = 0 to 1e-6 under its holding torques) and the normal forces sum to W cos theta."""
    from ssmm_core.engine.simulator import Simulator

    L = limits(90.0)
    theta = math.radians(0.5 * (L.wheel_off + min(L.friction, L.tip)))
    terrain, yaw = stability.uphill_terrain(0.0, theta), stability.machine_yaw(math.pi / 2, theta)
    start = equilibrium.solve(MODEL, terrain, yaw=yaw)
    assert start.found, start.message
    assert stability.start(MODEL, terrain, yaw=yaw).y.tolist() == start.y.tolist()
    assert start.wheels_off == (L.wheel,) and start.wheel_loads[L.wheel - 1] == 0.0
    assert f"wheel {L.wheel} off the ground" in start.message
    sim = Simulator(MODEL, terrain, 1e-3, start.y)
    assert np.abs(sim.derivative(np.r_[start.wheel_torques, start.arm_torques])).max() < 1e-6
    assert sim.contacts(refresh=False).total_normal_force == pytest.approx(
        MODEL.total_mass * G * math.cos(theta), rel=1e-6)


def test_start_beyond_the_limits_is_the_quasi_static_state():
    """Physics: beyond the tipping limit facing uphill the solve finds no equilibrium (and
    equilibrium.solve alone still gives the undeflected touchdown); the run's start is at rest
    with its tyres deflected, the normal forces carrying W cos theta within 2 %, the message
    giving the compliant limits at the heading."""
    L = limits(0.0)
    theta = math.radians(L.tip + 2.0)
    terrain = stability.uphill_terrain(0.0, theta)
    bare = equilibrium.solve(MODEL, terrain)
    assert not bare.found and bare.normal_force == 0.0
    start = stability.start(MODEL, terrain)
    assert not start.found and np.all(start.y[7:13] == 0.0)
    nj = MODEL.n_joints
    assert np.all(start.y[13 + nj:13 + 2 * nj] == 0.0) and np.abs(start.y[13 + 2 * nj:]).max() > 0.0
    assert start.normal_force == pytest.approx(MODEL.total_mass * G * math.cos(theta), rel=0.02)
    assert f"tipping {L.tip:.1f} deg" in start.message and "nothing dropped" in start.message


def test_start_on_two_planes_beyond_the_limits_is_not_dropped(tmp_path):
    """Physics: across a slope 3 deg beyond the sideways tipping limit, the rear axle on a
    parallel plane 1 cm higher (no continuation: the wheels stand on two planes), the start
    is the equilibrium of the normal forces alone: at rest, the normal forces carrying
    W cos theta within 2 %; in a run from it the centre of mass never rises in the first 0.2 s."""
    L = limits(90.0)
    t = math.radians(L.tip + 3.0)
    n = [-math.sin(t), 0.0, math.cos(t)]
    yaw = stability.machine_yaw(math.pi / 2, t)  # forward towards -y: the rear axle at y > 0
    text = (f'duration = "0.3 s"\n[arm]\nreference = "-30 deg"\n[start]\nheading = "{math.degrees(yaw)!r} deg"\n'
            f'[[terrain.plane]]\nnormal = [{n[0]!r}, 0.0, {n[2]!r}]\noffset = "0 m"\n'
            f'[[terrain.plane]]\nnormal = [{n[0]!r}, 0.0, {n[2]!r}]\noffset = "1 cm"\n'
            'region = ["-1000 m", "1000 m", "0.1 m", "1000 m"]\n')
    path = tmp_path / "two_planes.toml"
    path.write_text(text, encoding="utf-8")
    d, extra = run_core(load_scenario(path))
    start = extra["start"]
    assert not start.found and "normal forces alone" in start.message and np.all(start.y[7:13] == 0.0)
    assert start.normal_force == pytest.approx(MODEL.total_mass * G * math.cos(t), rel=0.02)
    early = np.flatnonzero(d["time"] <= 0.2)
    assert max(_com_height(d, k, start) for k in early) <= _com_height(d, 0, start) + 1e-9


def test_friction_limit_by_continuation_is_atan_mu():
    """Analytic: where sliding comes before tipping, the continuation's sliding limit is
    atan(mu) (the normal forces sum to W cos theta) within 0.05 deg."""
    L = limits(90.0)
    assert L.friction is not None and L.friction == pytest.approx(math.degrees(math.atan(MODEL.contact.mu)), abs=0.05)


def test_compliant_limits_approach_the_rigid_ones():
    """Analytic (cross-check): the compliant tipping limits lie below the rigid-geometry ones
    (the tyres let the machine lean) and, with the tyres 100x stiffer (K and Kt), come within
    0.2 deg of them facing uphill, downhill and across the slope (the rigid ones being
    static_limits', hand-checked in test_equilibrium). At the diagonal, where the machine
    tips from a stance on three wheels, 100x closes most of the gap and 1000x brings it within
    0.2 deg of stability.rigid_tip (over the support polygon)."""
    c = MODEL.contact

    def stiff(factor):
        return MODEL.replace(contact=dataclasses.replace(c, K=factor * c.K, Kt=factor * c.Kt))

    rigid = equilibrium.static_limits(MODEL).degrees()
    for heading, key in ((0.0, "tip_backward"), (180.0, "tip_forward"), (90.0, "tip_sideways")):
        soft = limits(heading)
        assert soft.rigid == pytest.approx(rigid[key], abs=1e-9)
        assert soft.tip < rigid[key]
        hard = stability.heading_limits(stiff(100.0), heading)
        assert abs(hard.tip - rigid[key]) < 0.2, (heading, hard.tip, rigid[key])
    soft = limits(45.0)
    gaps = [soft.rigid - stability.heading_limits(stiff(f), 45.0).tip for f in (1.0, 100.0, 1000.0)]
    assert gaps[0] > gaps[1] > gaps[2] >= 0.0 and gaps[2] < 0.2, gaps


# -- runs on the slopes (core, neutral joystick) -------------------------------------------------

@pytest.mark.parametrize("heading", HEADINGS)
def test_holds_below_the_first_limit(tmp_path, heading):
    """Physics (runs): 1 deg below the lowest compliant limit at the heading the machine holds:
    creep < 1 cm/s over 5 s, roll and pitch within 0.2 deg of the equilibrium's."""
    L = limits(heading)
    d, extra = run_core(_scenario(tmp_path, L.holds_below - 1.0, heading, 5.0))
    start = extra["start"]
    assert start.found and start.wheels_off == ()
    assert _creep(d) < 0.01
    for k in ("roll", "pitch"):
        assert np.abs(np.degrees(d[f"plant.base.{k}"] - start.pose[k])).max() < 0.2


@pytest.mark.parametrize("heading", (90.0, 45.0))
def test_stands_on_three_wheels_between_wheel_off_and_tipping(tmp_path, heading):
    """Physics (runs): half-way between the first-wheel-off angle and the lower of the sliding
    and tipping limits the machine starts in an equilibrium on three wheels and stays there:
    the off wheel carries nothing over 2 s, the others carry load, creep < 1 cm/s."""
    L = limits(heading)
    assert L.wheel_off is not None
    theta = 0.5 * (L.wheel_off + min(v for v in (L.friction, L.tip) if v is not None))
    d, extra = run_core(_scenario(tmp_path, theta, heading, 2.0))
    assert extra["start"].found and extra["start"].wheels_off == (L.wheel,)
    assert d[f"plant.wheel[{L.wheel}].normal_force"].max() == 0.0
    for k in range(1, 5):
        if k != L.wheel:
            assert d[f"plant.wheel[{k}].normal_force"].min() > 0.0
    assert _creep(d) < 0.01


def test_facing_uphill_no_wheel_lifts_alone():
    """Physics (symmetry): facing uphill the front wheels share the load equally, so none
    lifts before the machine tips backward (no three-wheel window)."""
    assert limits(0.0).wheel_off is None


@pytest.mark.parametrize("heading", HEADINGS)
def test_slides_above_the_friction_limit(tmp_path, heading):
    """Physics (runs), analytic: with mu = tan(tip / 2) (friction well below the heading's
    tipping limit, which mu does not change), at 3/4 of the tipping limit there is no
    equilibrium, and the machine slides down the fall line with a = g (sin theta - mu cos theta)
    within 15 % (fitted over t = 1-2.5 s), on its wheels (roll and pitch within 5 deg of the
    start)."""
    tip = limits(heading).tip
    mu = math.tan(math.radians(tip / 2))
    theta = 0.75 * tip
    d, extra = run_core(_scenario(tmp_path, theta, heading, 2.5, mu=mu))
    assert not extra["start"].found
    t, v = d["time"], _speed_along(d, DOWNHILL)
    sel = (t >= 1.0) & (t <= 2.5)
    a = np.polyfit(t[sel], v[sel], 1)[0]
    th = math.radians(theta)
    assert a == pytest.approx(G * (math.sin(th) - mu * math.cos(th)), rel=0.15)
    for k in ("roll", "pitch"):
        assert np.abs(np.degrees(d[f"plant.base.{k}"] - d[f"plant.base.{k}"][0])).max() < 5.0


@pytest.mark.parametrize("heading", HEADINGS)
def test_tips_above_the_tipping_limit_and_never_rises(tmp_path, heading):
    """Physics (runs): 3 deg above the heading's tipping limit, on ground that holds the
    machine from sliding (mu = 1.5), there is no equilibrium; the start is the quasi-static
    state (at rest, tyres deflected: N(0) within 5 % of W cos theta), the machine's centre of
    mass never rises above its start in the first 0.2 s (the base frame's origin by less than
    1 mm: it turns about the downhill edge), and within 1.5 s the base has turned more than 10 deg further
    and the uphill wheels (those loaded least at the start) carry nothing."""
    L = limits(heading)
    theta = L.tip + 3.0
    d, extra = run_core(_scenario(tmp_path, theta, heading, 1.5, mu=1.5))
    start = extra["start"]
    assert not start.found and "nothing dropped" in start.message
    assert np.all(start.y[7:13] == 0.0)
    normal = d["plant.contact.total_normal_force"]
    assert normal[0] == pytest.approx(MODEL.total_mass * G * math.cos(math.radians(theta)), rel=0.05)
    # nothing dropped: the centre of mass never rises in the first 0.2 s, and the base frame's
    # origin (above the downhill wheels' edge it turns about) by less than 1 mm (the drop start
    # rose 0.59 m)
    t, z = d["time"], d["plant.base.position.z"]
    early = np.flatnonzero(t <= 0.2)
    assert z[early].max() - z[0] < 1e-3
    assert max(_com_height(d, k, start) for k in early) <= _com_height(d, 0, start) + 1e-9
    turn = max(np.abs(np.degrees(d[f"plant.base.{k}"][-1] - d[f"plant.base.{k}"][0])) for k in ("roll", "pitch"))
    assert turn > 10.0
    uphill = np.argsort(start.wheel_loads)[:2] + 1
    assert all(d[f"plant.wheel[{k}].normal_force"][-1] == 0.0 for k in uphill)


# -- ssmm stability ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(machines.shipped()))
def test_ssmm_stability_writes_the_table_and_the_figure(tmp_path, capsys, name):
    """Behaviour: `ssmm stability` for every shipped machine (4 headings) prints the table and
    writes stability.csv (its rows those of heading_limits: the tipping limit below or near the
    rigid one, the first wheel off below the tipping limit) and a PNG figure."""
    out = tmp_path / name
    assert cli.main(["stability", "--machine", name, "--heading-step", "90", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "heading" in text and "stability.png" in text
    rows = table.read_table(out / "stability.csv")
    assert [r["heading_deg"] for r in rows] == [0.0, 90.0, 180.0, 270.0]
    for r in rows:
        assert 0.0 < r["tip_deg"] <= r["rigid_tip_deg"] + 1.5
        assert r["first_wheel_off_deg"] is None or r["first_wheel_off_deg"] <= r["tip_deg"]
        assert r["slide_deg"] is None or r["slide_deg"] <= r["tip_deg"]
    png = (out / "stability.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_ssmm_stability_refuses_a_bad_load(tmp_path, capsys):
    """Behaviour: a negative --load is one line on stderr, exit 2."""
    assert cli.main(["stability", "--load", "-5", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --load") and len(err.strip().splitlines()) == 1


def test_slope_run_report_marks_the_run_on_the_diagram(fmu_dir, tmp_path, capsys):
    """Behaviour (three-FMU run): `ssmm run` on the side slope between the first-wheel-off and
    the sliding limits starts on three wheels (run.json's wheels_off) and its report shows the
    stability diagram with the run's slope and heading, in the region "stands with a wheel
    off"."""
    import json

    L = limits(90.0)
    theta = 0.5 * (L.wheel_off + L.friction)
    scenario = _scenario(tmp_path, theta, 90.0, 0.5)
    out = tmp_path / "run"
    assert cli.main(["run", str(scenario.source), "--out", str(out), "--fmus", str(fmu_dir)]) == 0
    info = json.loads((out / "run.json").read_text(encoding="utf-8"))["initial_state"]
    assert info["equilibrium"] is True and info["wheels_off"] == [L.wheel]
    page = (out / "report.html").read_text(encoding="utf-8")
    assert f"starts on a {theta:.1f}° slope at heading 90°" in page and "stands with a wheel off" in page
    assert (out / "stability.png").read_bytes()[:4] == b"\x89PNG"
