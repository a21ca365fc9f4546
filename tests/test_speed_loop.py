"""The drive's speed loop on the shipped straight runs (issue #35, item 5): the base follows the
commanded trapezoid ("a trapezoidal velocity profile", thesis §4.4) without overshoot and keeps
its front wheels on the ground (the thesis describes no front-wheel lift), and still stops and
holds as tests/test_stop.py requires; the thesis's rise_time 0.2 s and the loop's gains kept.

Criteria: speed overshoot at most 5 % of the steady speed; each front wheel's normal force never
below FRONT_SHARE of its static value (its value at the equilibrium start); the stop criteria of
tests/test_stop.py. FRONT_SHARE = 30 %: the front tyres keep traction and the skid-steer turn's
scrub (mu N), with a margin over the contact bumping's ripple (about 2 % of the weight). The
design (an acceleration-limited speed command and an acceleration feedforward) is in
docs/linear-models.md ("Worked example: the drive's speed loop"), the scan in
ssmm_core/data/cat262c.toml ([drivetrain]).
Kind: physical requirements, on the three-FMU co-simulation (slow: the FMUs are built once per
session); to show the checks can fail, the same checks on an FMU-free run of the drive before
(no limit, no feedforward); and a property of the design on the linear model (its poles).
"""
import dataclasses

import numpy as np
import pytest

from fmu_helpers import fmu_dir, fmus  # noqa: F401 - session fixtures (FMUs built once)
from harness.cosim import experiment
from harness.cosim.core_run import run_core
from harness.scenarios import load_scenario
from harness.studies import regress

R = 0.45                 # wheel radius (m)
OVERSHOOT = 0.05         # the limit: of the steady speed
FRONT_SHARE = 0.30       # least front-wheel normal force / its static value
STEADY_WINDOW = 1.5      # s: the steady speed is the mean over the plateau's last 1.5 s
FRONT_WHEELS = (1, 3)    # front_right, front_left ([wheels] names of cat262c.toml)
STOP = {"speed": 0.01, "pitch_pp": 0.5, "rollback": 0.02}  # m/s, deg, m (tests/test_stop.py)
BEFORE = {"acceleration_limit": 0.0, "acceleration_feedforward": 0.0}  # the drive before issue #35


def _plateau(scenario):
    """(start, end) of the linear command's plateau (s): its first and last instant at its top."""
    t, v = scenario.joystick["linear"]
    top = int(np.argmax(v))
    return float(t[top]), float(t[top + np.argmax(v[top:] < v[top]) - 1])


def _neutral_time(scenario):
    """When the linear command returns to 0 after its plateau (s)."""
    t, v = scenario.joystick["linear"]
    top = int(np.argmax(v))
    return float(t[top + np.argmax(v[top:] == 0.0)])


def _scenario(name, drivetrain=None):
    """The shipped scenario, run on to 2.5 s after neutral (the stop criteria's windows)."""
    s = load_scenario(name)
    s.drivetrain.update(drivetrain or {})
    return dataclasses.replace(s, duration=_neutral_time(s) + 2.5)


def metrics(scenario, d):
    """Overshoot (of the steady speed), the front wheels' least normal-force share and the stop
    criteria's figures (tests/test_stop.py) of the run ``d`` (output name -> array)."""
    t, v = d["time"], d["plant.base.velocity_world.x"]
    _, end = _plateau(scenario)
    steady = float(v[(t > end - STEADY_WINDOW) & (t <= end)].mean())
    share = min(float(d[f"plant.wheel[{k}].normal_force"].min() / d[f"plant.wheel[{k}].normal_force"][0])
                for k in FRONT_WHEELS)
    t_n = _neutral_time(scenario)
    x = d["plant.base.position.x"]
    surface = R * np.mean([d[f"plant.wheel[{k}].rate"] for k in range(1, 5)], axis=0)
    k_stop = int(np.argmax((t >= t_n) & (np.abs(surface) < 0.01)))
    return {"steady": steady, "overshoot": (float(v[t <= end].max()) - steady) / steady, "front_share": share,
            "speed": float(np.abs(v[t >= t_n + 1.0]).max()),
            "pitch_pp": float(np.degrees(np.ptp(d["plant.base.pitch"][t >= t_n + 1.5]))),
            "rollback": float(x[k_stop] - x[k_stop:].min())}


_RUNS = {}


@pytest.fixture
def fmu_run(fmu_dir, tmp_path_factory):  # noqa: F811 - the session fixture
    """name -> (scenario, metrics) of its three-FMU co-simulation, each run once per session."""
    def run(name):
        if name not in _RUNS:
            s = _scenario(name)
            res = experiment.run_scenario(s, tmp_path_factory.mktemp(f"speed_{name}"), fmu_dir, progress=False)
            _RUNS[name] = (s, metrics(s, regress.read_csv(res.csv)))
        return _RUNS[name]
    return run


@pytest.mark.parametrize("name", ["straight", "straight_loaded"])
def test_speed_follows_the_trapezoid(fmu_run, name):
    """Speed overshoot at most 5 % of the steady speed (measured 0.2 / 0.2 % on FMU-free runs;
    24 % before), and the steady speed still about 1 m/s (fig. 4.2)."""
    _, m = fmu_run(name)
    assert m["overshoot"] <= OVERSHOOT
    assert 0.9 < m["steady"] < 1.1


@pytest.mark.parametrize("name", ["straight", "straight_loaded"])
def test_front_wheels_keep_their_load(fmu_run, name):
    """Each front wheel keeps at least 30 % of its static normal force (measured 62 / 74 % on
    FMU-free runs; 0 N before)."""
    _, m = fmu_run(name)
    assert m["front_share"] >= FRONT_SHARE


@pytest.mark.parametrize("name", ["straight", "straight_loaded"])
def test_stops_and_holds_as_before(fmu_run, name):
    """tests/test_stop.py's criteria on the co-simulation: base below 1 cm/s from 1 s after
    neutral, pitch below 0.5 deg peak-to-peak from 1.5 s after it, roll-back below 2 cm."""
    _, m = fmu_run(name)
    assert m["speed"] < STOP["speed"] and m["pitch_pp"] < STOP["pitch_pp"] and m["rollback"] < STOP["rollback"]


def test_the_drive_before_fails_the_checks():
    """The drive before issue #35 (no acceleration limit, no feedforward; FMU-free run) overshoots
    by about 24 % and lifts the front wheels: both checks can fail."""
    s = _scenario("straight", BEFORE)
    d, _ = run_core(s)
    m = metrics(s, d)
    assert m["overshoot"] > 2 * OVERSHOOT and m["front_share"] < FRONT_SHARE


@pytest.mark.parametrize("part", [{"acceleration_limit": 0.0}, {"acceleration_feedforward": 0.0}])
def test_each_part_is_needed(part):
    """Without the acceleration limit the front wheels lift (the joystick's 0.4 s flank asks
    2.45 m/s^2, the lift acceleration is 2.7 m/s^2 on flat ground before the pitch's dynamics);
    without the feedforward the integral's payback overshoots by more than half the 5 % allowed,
    more than ten times the design's 0.2 % (FMU-free runs: 1 % front share with the feedforward
    alone; 4.5 % overshoot with the limit and its approach zone alone, 5.5 % without the zone)."""
    s = _scenario("straight", part)
    d, _ = run_core(s)
    m = metrics(s, d)
    assert m["front_share"] < FRONT_SHARE if "acceleration_limit" in part else m["overshoot"] > 0.5 * OVERSHOOT


@pytest.mark.slow
def test_the_design_leaves_the_closed_loops_poles():
    """Physics of the design, on the linear model (``ssmm linearize straight --at 4``'s closed
    loop): the feedforward and the command's limit act on the command path only: the stroke
    (the two fraction states) does not depend on the rest of the state, and the eigenvalues of
    the rest with the drive before are the same at the same operating point (1e-7 of their unit
    circle: finite differences, the entries agree to 1e-10 of their scale), the fore-aft pair on
    the drive among them; the hold on a slope and the disturbance rejection (the loop's poles and
    its integral) are as they were. The stroke's own two modes differ: the new one sits in its
    approach zone, the old one at its rate limiter's target, where the linearization sees a kink."""
    from harness.studies import linearize as lin
    from ssmm_core.components.drivetrain import HydrostaticDrive

    op = lin.operating_point(load_scenario("straight"), at=4.0)
    plant = lin.plant_model(op)
    after = lin.closed_loop_model(op, plant)
    d = op.parts.drive
    assert d.acceleration_limit > 0.0 and d.acceleration_feedforward > 0.0
    values = {k: getattr(d, k) for k in ("t_max", "top_speed", "wheel_radius", "turn_gain", "speed_gain",
                                         "integral_gain", "chain_gain", "chain_stiffness", "wheel_inertia",
                                         "wheel_friction", "internal_step", "load_filter_steps",
                                         "load_filter_from", "integral_band", "initial_torque")}
    op.parts.drive = HydrostaticDrive(**values, rise_time=1.0 / d.rise_rate, fall_time=1.0 / d.fall_rate,
                                      sides=d.sides, axles=d.axles)
    before = lin.closed_loop_model(op, plant)
    stroke = [after.states.index(f"drivetrain.fraction.{side}") for side in ("right", "left")]
    rest = [k for k in range(len(after.states)) if k not in stroke]
    assert list(before.states) == list(after.states)
    for m in (after, before):
        assert not np.asarray(m.A)[np.ix_(stroke, rest)].any()  # the command path only
    z_after, z_before = (np.sort_complex(np.linalg.eigvals(np.asarray(m.A)[np.ix_(rest, rest)]))
                         for m in (after, before))
    assert np.abs(z_after - z_before).max() < 1e-7
    assert any(m.name == "fore-aft on the drive" and m.s.imag != 0.0 for m in lin.modes(after))
