"""Physical fidelity of the default machine: left/right symmetry, a drive that ramps, stops and
holds, no spring-back after a turn (issue: "Physical fidelity").

Kinds of check:
* symmetry: independent (a machine symmetric about its x-z plane must load and move symmetrically,
  whatever the code does); the thesis-script layout is shown to break it, so the check can fail;
* the hydrostatic drive's unit tests: analytic (ramp slopes, saturation, anti-windup by hand);
* the drive's step response, stop, slope hold and spring-back: physical requirements of a
  hydrostatic drive (thresholds from the issue and from the machine's torque limit, explained
  where they differ), on FMU-free runs of the same system the FMUs run (harness.cosim.core_run).
"""
import numpy as np
import pytest

from harness.cosim.core_run import run_core
from harness.scenarios import load_scenario
from model_helpers import cat262c as cat_machine, cat_drive_values, cat_hydrostatic
from ssmm_core.components import drivetrain
from ssmm_core.engine.model import cat262c, load_parameters

STEP_SCENARIO = """
duration = "{duration} s"
record_interval = "1 ms"
[joystick]
instants = [0, {on}, {on_end}, {off}, {off_end}]
values = [0, 0, 1, 1, 0]
accelerator = 0.3
linear = {linear}
turn = {turn}
[arm]
reference = "-30 deg"
{extra}
"""
SLOPE = '[terrain]\nnormal = [-0.0871557, 0.0, 0.9961947]\noffset = "0 m"\n'  # 5 deg, rising to +x


def _step_run(tmp_path, linear=1.0, turn=0.0, on=1.0, off=6.5, duration=8.0, extra="", drivetrain_model=None):
    """A joystick step (1 ms edges) at ``on``, back to neutral at ``off``; FMU-free run."""
    text = STEP_SCENARIO.format(duration=duration, on=on, on_end=on + 1e-3, off=off, off_end=off + 1e-3,
                                linear=linear, turn=turn, extra=extra)
    path = tmp_path / f"step_{linear}_{turn}_{len(extra)}.toml"
    path.write_text(text, encoding="utf-8")
    sc = load_scenario(path)
    if drivetrain_model:
        sc.drivetrain["model"] = drivetrain_model
    data, _ = run_core(sc)
    return data


def _rest_loads(tmp_path, contact_layout):
    """Mean wheel normal forces (N) at t = 3-4 s of a run at rest (the arm PID holding the arm)."""
    extra = f'[plant]\ncontact_layout = "{contact_layout}"\n'
    d = _step_run(tmp_path, linear=0.0, duration=4.0, extra=extra)
    sel = d["time"] > 3.0
    return np.array([np.mean(d[f"plant.wheel[{k}].normal_force"][sel]) for k in range(1, 5)])


@pytest.mark.slow
def test_rest_loads_symmetric_by_default(tmp_path):
    """At rest on flat ground the left wheels carry what the right ones do (within 0.1 %); the
    appendix script's layout (every rim point at y = +w/2) loads the right side more."""
    fr, rr, fl, rl = _rest_loads(tmp_path, "mid-plane")
    assert abs(fl - fr) <= 1e-3 * fr and abs(rl - rr) <= 1e-3 * rr
    assert (fl + rl + fr + rr) == pytest.approx(cat262c().total_mass * 9.81, rel=1e-3)
    fr, rr, fl, rl = _rest_loads(tmp_path, "thesis-script")
    assert (fr + rr) / (fl + rl) > 1.2  # the artefact the default layout removes (58 % right)


def test_contact_layouts():
    """The two layouts differ only in the rim points' y in the wheel frame: 0 or +w/2."""
    w = load_parameters()["wheels"]["width"]
    mid, script = cat262c(), cat262c(contact_layout="thesis-script")
    rim = mid.contact_sets["wheel[1]"][:-1]
    assert np.all(mid.contact_points[rim, 1] == 0.0)
    assert np.all(script.contact_points[rim, 1] == pytest.approx(w / 2))
    assert np.array_equal(np.delete(mid.contact_points, 1, axis=1), np.delete(script.contact_points, 1, axis=1))
    with pytest.raises(ValueError, match="contact_layout must be one of"):
        cat262c(contact_layout="left")


# -- the hydrostatic drive, by hand ---------------------------------------------------------------

def test_side_fractions():
    """Straight, in place and combined deflections (analytic)."""
    assert drivetrain.side_fractions(1.0, 0.0, 0.85) == (1.0, 1.0)
    assert drivetrain.side_fractions(0.0, 1.0, 0.85) == pytest.approx((-0.85, 0.85))
    assert drivetrain.side_fractions(0.0, -1.0, 0.85) == pytest.approx((0.85, -0.85))
    right, left = drivetrain.side_fractions(0.5, 0.5, 1.0)  # |lin| + |turn| = 1: 0 and 1
    assert (right, left) == pytest.approx((0.0, 1.0))
    assert max(map(abs, drivetrain.side_fractions(1.0, 1.0, 2.0))) == pytest.approx(1.0)


def test_hydrostatic_ramp_and_speed_command():
    """The speed fraction rises at 1/rise_time and falls at 1/fall_time; the wheel speed command
    is top_speed / r * accelerator * fraction (no acceleration limit: test_drivetrain.py has it)."""
    drive = cat_hydrostatic(top_speed=3.0, wheel_radius=0.5, speed_gain=0.0, integral_gain=0.0,
                            acceleration_limit=0.0)
    s = drive.initial_state()
    for _ in range(100):  # 0.1 s of full forward at accelerator 0.5
        s = drive.step(s, 0.5, 1.0, 0.0, 1e-3, [0.0] * 4)
    assert s[:2] == pytest.approx([0.5, 0.5])  # rise 0.2 s
    assert drive.speed_commands(s, 0.5) == pytest.approx([1.5] * 4)  # 3 / 0.5 * 0.5 * 0.5
    for _ in range(25):
        s = drive.step(s, 0.5, 0.0, 0.0, 1e-3, [0.0] * 4)
    assert s[:2] == pytest.approx([0.25, 0.25])  # fall 0.1 s: 0.25 in 25 ms


#: a drive whose wheel model does not move under its torques, in one internal step a step: each
#: step then is the control law on the given rates (the drive predicts no change of them); the PI
#: law alone (the command's acceleration limit and feedforward: tests/test_drivetrain.py)
_HELD_WHEELS = dict(wheel_inertia=1e15, internal_step=1e-3, acceleration_limit=0.0, acceleration_feedforward=0.0)


def test_hydrostatic_loop_saturation_and_windup():
    """Equal wheel rates (no chain torque): each wheel gets clip(Kp e + I, +-t_max); I integrates
    Ki e but not while the side's torque saturates in e's direction; wheels at their command keep
    the integral's torque (hold a load)."""
    drive = cat_hydrostatic(t_max=1000.0, top_speed=2.0, wheel_radius=0.5, speed_gain=100.0,
                                        integral_gain=1000.0, rise_time=1e-3, **_HELD_WHEELS)
    s = drive.initial_state()
    s = drive.step(s, 1.0, 1.0, 0.0, 1e-3, [0.0] * 4)  # fraction 1 in one step: command 4 rad/s
    assert drive.torques(s) == pytest.approx([100 * 4 + 1000 * 4 * 1e-3] * 4)
    for _ in range(1000):  # stalled wheels: I grows until Kp e + I reaches t_max, then stops
        s = drive.step(s, 1.0, 1.0, 0.0, 1e-3, [0.0] * 4)
    assert drive.torques(s) == pytest.approx([1000.0] * 4)
    assert s[2:4] == pytest.approx([600.0] * 2, abs=5.0)  # 1000 - 100 * 4, not wound up
    s[drive.layout["step_prev"]] = 0.0  # the step before forgotten: no load estimated from the jump of the rates to 4
    s = drive.step(s, 1.0, 1.0, 0.0, 1e-3, [4.0] * 4)  # at the command: e = 0
    assert drive.torques(s) == pytest.approx([s[2], s[2], s[3], s[3]])
    with pytest.raises(ValueError, match="wheel rates"):
        drive.step(s, 1.0, 1.0, 0.0, 1e-3)


def test_hydrostatic_chain_moves_torque_to_the_slower_wheel():
    """A side's two wheels at different rates: the chain torque Kc (w_rear - w_front) + spring
    goes to the slower wheel; the side's total is the motor's alone (analytic)."""
    drive = cat_hydrostatic(t_max=1000.0, top_speed=2.0, wheel_radius=0.5, speed_gain=100.0,
                                        integral_gain=0.0, chain_gain=50.0, chain_stiffness=2000.0, rise_time=1e-3,
                                        **_HELD_WHEELS)
    s = drive.initial_state()
    rates = [1.0, 3.0, 2.0, 2.0]  # right: front slower than rear; left: equal
    s = drive.step(s, 1.0, 1.0, 0.0, 1e-3, rates)  # command 4 rad/s on both sides
    front, rear, fl, rl = drive.torques(s)
    chain = 50.0 * (3.0 - 1.0) + 2000.0 * 2.0 * 1e-3
    assert front + rear == pytest.approx(2 * 100.0 * (4.0 - 2.0))  # motor on the mean rate
    assert front - rear == pytest.approx(2 * chain)
    assert fl == rl == pytest.approx(100.0 * 2.0)


def test_drivetrain_models_selected_by_parameter():
    assert isinstance(cat_machine().drivetrain({}), drivetrain.HydrostaticDrive)
    assert isinstance(cat_machine().drivetrain({"model": "torque"}), drivetrain.Drivetrain)
    with pytest.raises(ValueError, match="drivetrain model must be one of"):
        cat_machine().drivetrain({"model": "electric"})


# -- whole-machine behaviour (FMU-free runs of the co-simulated system) -----------------------------

def _speed_metrics(d, on, off):
    t, vx, x = d["time"], d["plant.base.velocity_world.x"], d["plant.base.position.x"]
    v_ss = float(np.mean(vx[(t > off - 1.0) & (t < off)]))
    moving = (t > on) & (vx >= 0.9 * v_ss)
    t90 = float(t[np.argmax(moving)] - on)
    surface = 0.45 * np.mean([d[f"plant.wheel[{k}].rate"] for k in range(1, 5)], axis=0)
    late = t >= off + 0.3
    return v_ss, t90, surface, late, x


@pytest.mark.slow
def test_straight_run_goes_straight_ramps_and_stops(tmp_path):
    """Default machine, straight at accelerator 0.3 for 5.5 s: < 1 cm sideways and < 0.1 deg of
    yaw over more than 4 m; 90 % of the steady speed within 0.15 s of the speed command's own time
    to it at the drive's acceleration limit (0.9 v / 0.7 m/s^2 = 1.26 s; measured 1.35 s); after neutral
    the wheels stopped (mean surface speed r q̇ < 0.02 m/s) within 0.5 s, less than 0.25 m
    travelled (at 1 m/s the torque model coasts 0.75 m), and the machine does not roll away: its
    mean position over the last second within 10 cm of where the wheels stopped.

    Why not the 0.2 s of §3.2.1 (measured 0.4 s before issue #35): 1 m/s in 0.2 s is 5 m/s^2,
    above the 2.7 m/s^2 at which the rear-heavy machine lifts its front wheels on flat ground; the
    drive's acceleration limit keeps them loaded and the arm's sag within the validation's 1 deg
    (docs/linear-models.md, the worked example); the acceleration feedforward keeps the machine
    on the command (0.15 s: the loop's lag and the contact's slip).
    Why the wheels' stop within 0.5 s and not the earlier 0.3 s (a trade-off, issue #24): in a
    stop the speed loop's integral is now held (integral_band) instead of integrating the wheels'
    lag behind the 0.1 s stop ramp, so only the proportional term brakes the wheels the sliding
    machine drives on; they stop after 0.48 s here (0.30 s without the hold, 0.45 s with it and the
    earlier gains 2000 / 2e4). Without the hold the charged integral drove the machine 10 cm back
    and it rocked for seconds: with it the base is below 1 cm/s from 1.04 s after neutral (2.47 s
    with the earlier gains), see tests/test_stop.py and the scan in ssmm_core/data/cat262c.toml."""
    on, off = 1.0, 6.5
    d = _step_run(tmp_path, on=on, off=off, duration=9.0)
    v_ss, t90, surface, _, x = _speed_metrics(d, on, off)
    t = d["time"]
    assert x[-1] - x[0] > 4.0
    assert abs(d["plant.base.position.y"][-1]) < 0.01
    assert abs(np.degrees(d["plant.base.yaw"][-1])) < 0.1
    assert 0.9 < v_ss < 1.1  # fig. 4.2: about 1 m/s
    assert t90 <= 0.9 * v_ss / cat_drive_values()["acceleration_limit"] + 0.15
    after = t >= off
    t_stop = t[after][np.argmax(np.abs(surface[after]) < 0.02)] - off
    assert t_stop <= 0.5
    stopped_at = x[np.searchsorted(t, off + t_stop)]
    assert stopped_at - x[np.searchsorted(t, off)] < 0.25
    assert abs(np.mean(x[t >= t[-1] - 1.0]) - stopped_at) < 0.10


@pytest.mark.slow
def test_torque_model_coasts(tmp_path):
    """The thesis's torque model, same joystick: the machine still rolls 1.5 s after neutral
    (the behaviour the hydrostatic default removes) — shows the stop check above can fail."""
    on, off = 1.0, 4.0
    d = _step_run(tmp_path, on=on, off=off, duration=5.5, drivetrain_model="torque")
    _, _, surface, _, _ = _speed_metrics(d, on, off)
    assert surface[-1] > 0.05


@pytest.mark.slow
def test_slope_hold_at_neutral(tmp_path):
    """On a 5 deg slope with the joystick at neutral the hydrostatic drive holds the machine
    (creep < 1 cm/s between t = 3 and 5 s); the torque model rolls down."""
    creep = {}
    for model in ("hydrostatic", "torque"):
        d = _step_run(tmp_path, linear=0.0, duration=5.0, extra=SLOPE, drivetrain_model=model)
        t, x = d["time"], d["plant.base.position.x"]
        i3 = np.searchsorted(t, 3.0)
        creep[model] = (x[-1] - x[i3]) / (t[-1] - t[i3])
    assert abs(creep["hydrostatic"]) < 0.01
    assert creep["torque"] < -0.1


@pytest.mark.slow
def test_in_place_turns_symmetric_without_spring_back(tmp_path):
    """Left and right in-place turns at accelerator 0.3 reach the same rate within 1 %, near the
    thesis's 37 +- 2 deg/s, and when the joystick returns to neutral the machine turns back less
    than 1 deg."""
    rate, spring = {}, {}
    for turn in (1.0, -1.0):
        d = _step_run(tmp_path, linear=0.0, turn=turn, on=1.0, off=4.0, duration=6.0)
        t, yaw = d["time"], np.degrees(d["plant.base.yaw"])
        yr = np.degrees(d["plant.base.omega_world.z"])
        rate[turn] = float(np.mean(yr[(t > 3.0) & (t < 4.0)]))
        after = yaw[t > 4.0]
        extreme = after.max() if rate[turn] > 0 else after.min()
        spring[turn] = abs(extreme - after[-1])
    assert rate[1.0] < 0 < rate[-1.0]  # positive turn: right (clockwise)
    assert abs(abs(rate[1.0]) - abs(rate[-1.0])) <= 0.01 * abs(rate[1.0])
    assert 35.0 <= abs(rate[1.0]) <= 39.0
    assert max(spring.values()) < 1.0
