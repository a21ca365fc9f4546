"""Stop and hold after a hard stop (issue #24, item 3), on the shipped straight scenarios.

The criteria are the issue's, from §3.2.1 (the machine stops within about 0.1 s): base speed
below 1 cm/s from 1 s after the joystick reaches neutral, pitch oscillation below 0.5 deg
peak-to-peak from 1.5 s after it, no roll-back beyond 2 cm behind where the wheels stopped.
Kind: physical requirements on FMU-free runs of the system the FMUs run (harness.cosim.core_run).

Measured with the parameter file's drive (speed_gain 1200, integral_gain 5e3, the anti-windup
of integral_band, the acceleration limit, feedforward and approach_time of issue #35; the scan is
in ssmm_core/data/cat262c.toml, [drivetrain]): unloaded / loaded 0.27 / 0.62 cm/s, 0.002 / 0.007
deg, roll-back 0.4 / 0.5 cm (0.24 / 0.54 cm/s, 0.002 / 0.003 deg, 0.8 / 0.8 cm before #35). Before (2000, 2e4, no anti-windup):
16.7 / 13.2 cm/s, 0.42 / 0.40 deg, 10.3 / 11.1 cm: the speed loop's integral, charged while the
wheels lagged the stop ramp, drove the machine back, and a 1.3 Hz fore-aft mode on the drive's
hold followed. The same checks on that drive fail (test_the_old_drive_fails_the_checks), which
shows they can.
"""
import numpy as np
import pytest

from harness.cosim.core_run import run_core
from harness.scenarios import load_scenario

R = 0.45  # wheel radius (m)


def _neutral_time(scenario):
    """When the linear command returns to 0 after its plateau (s)."""
    t, v = scenario.joystick["linear"]
    top = int(np.argmax(v))
    return float(t[top + np.argmax(v[top:] == 0.0)])


def _stop_run(name, drivetrain=None):
    s = load_scenario(name)
    s.drivetrain.update(drivetrain or {})
    t_n = _neutral_time(s)
    s.duration = t_n + 2.5
    d, _ = run_core(s)
    t = d["time"]
    x, v = d["plant.base.position.x"], d["plant.base.velocity_world.x"]
    surface = R * np.mean([d[f"plant.wheel[{k}].rate"] for k in range(1, 5)], axis=0)
    after = t >= t_n
    k_stop = int(np.argmax(after & (np.abs(surface) < 0.01)))
    return {"speed_after_1s": float(np.abs(v[t >= t_n + 1.0]).max()),
            "pitch_pp_after_1.5s": float(np.degrees(np.ptp(d["plant.base.pitch"][t >= t_n + 1.5]))),
            "rollback": float(x[k_stop] - x[k_stop:].min())}


@pytest.mark.parametrize("name", ["straight", "straight_loaded"])
def test_pitch_settles_after_a_stop(name):
    """Pitch oscillation below 0.5 deg peak-to-peak from 1.5 s after neutral (measured 0.002 deg
    unloaded, 0.007 deg loaded; 0.44 / 0.40 deg before the drive's anti-windup)."""
    assert _stop_run(name)["pitch_pp_after_1.5s"] < 0.5


@pytest.mark.parametrize("name", ["straight", "straight_loaded"])
def test_stops_and_holds(name):
    """Base speed below 1 cm/s from 1 s after neutral and no roll-back beyond 2 cm."""
    m = _stop_run(name)
    assert m["speed_after_1s"] < 0.01 and m["rollback"] < 0.02


def test_the_old_drive_fails_the_checks():
    """The drive before issue #24 (speed_gain 2000, integral_gain 2e4, the integral never held
    in a stop) rolls back about 10 cm: the roll-back check can fail."""
    m = _stop_run("straight", {"speed_gain": 2000.0, "integral_gain": 2.0e4, "integral_band": 1e9})
    assert m["rollback"] > 0.05 and m["speed_after_1s"] > 0.05
