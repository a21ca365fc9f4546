"""Stop and hold after a hard stop (issue #24, item 3), on the shipped straight scenarios.

The criteria are the issue's, from §3.2.1 (the machine stops within about 0.1 s): base speed
below 1 cm/s from 1 s after the joystick reaches neutral, pitch oscillation below 0.5 deg
peak-to-peak from 1.5 s after it, no roll-back beyond 2 cm behind where the wheels stopped.
Kind: physical requirements on FMU-free runs of the system the FMUs run (harness.cosim.core_run).

The tyres meet theirs: with the normal damping of the parameter file (D = 5000, a 4.4 %
damped bounce) the pitch settles. The speed and roll-back criteria fail because of the
drivetrain. Its speed loop's integral (and the chain spring) charge while the wheels lag
the stop ramp: -1350 N m per side when the wheels stop. They then drive the machine 10-11 cm
back (at up to 0.17 m/s unloaded, 0.13 m/s loaded), and a lightly damped 1.4 Hz fore-aft mode follows. With integral_gain = 0 it
stops within 3 mm. Those tests are expected failures until the drivetrain (issue #25's
files) changes.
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


def _stop_run(name):
    s = load_scenario(name)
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
            "rollback": float(x[k_stop] - x[after].min())}


@pytest.mark.parametrize("name", ["straight", "straight_loaded"])
def test_pitch_settles_after_a_stop(name):
    """Pitch oscillation below 0.5 deg peak-to-peak from 1.5 s after neutral (measured 0.45 deg
    unloaded, 0.40 deg loaded; with the follow-up files' D = 1000: 0.60 / 0.51 deg)."""
    assert _stop_run(name)["pitch_pp_after_1.5s"] < 0.5


@pytest.mark.xfail(strict=True, reason="the drive's integrators, charged during the stop, drive the machine "
                   "back about 10 cm at up to 0.17 m/s (ssmm_core/drivetrain.py, reworked for issue #25)")
@pytest.mark.parametrize("name", ["straight", "straight_loaded"])
def test_stops_and_holds(name):
    """Base speed below 1 cm/s from 1 s after neutral and no roll-back beyond 2 cm."""
    m = _stop_run(name)
    assert m["speed_after_1s"] < 0.01 and m["rollback"] < 0.02
