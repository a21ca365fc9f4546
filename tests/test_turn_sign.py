"""The sign of the joystick's ``turn`` (docs/conventions.md, docs/using.md): ``turn > 0`` drives
the left wheels forward and the right wheels back, and the machine turns clockwise seen from
above (z up): its yaw decreases, a right turn, the opposite of ROS REP 103's ``angular.z``.
Behaviour of the FMU-free runner on the shipped in-place turn, shortened; the docs' statement
is checked against it, not against a recorded output."""
import dataclasses

import numpy as np
import pytest

from harness.cosim import core_run
from harness.scenarios import load_scenario

#: seconds of the in-place turn run: the command is full from 1.9 s (turn.toml, offset 1 s)
DURATION = 3.0


@pytest.mark.parametrize("turn", [1.0, -1.0])
def test_positive_turn_is_clockwise_seen_from_above(turn):
    """Behaviour: turn = +1 and -1 in the in-place turn: the left wheels turn with the sign of
    turn, the right ones against it, and the yaw rate has the opposite sign of turn."""
    scenario = load_scenario("turn")
    instants, values = scenario.joystick["turn"]
    scenario = dataclasses.replace(scenario, duration=DURATION,
                                   joystick={**scenario.joystick, "turn": (instants, turn * values)})
    d, _ = core_run.run_core(scenario)
    late = d["time"] > DURATION - 0.5
    left = np.mean([d[f"plant.wheel[{k}].rate"][late] for k in (3, 4)])  # Cat 262C: 3, 4 left
    right = np.mean([d[f"plant.wheel[{k}].rate"][late] for k in (1, 2)])
    assert np.sign(left) == np.sign(turn) == -np.sign(right)
    yaw_rate = np.gradient(d["plant.base.yaw"][late], d["time"][late])
    assert np.all(np.sign(yaw_rate) == -np.sign(turn))  # turn > 0: yaw decreasing, clockwise
    assert abs(d["plant.base.yaw"][-1]) > np.radians(10)  # it did turn (about 37 deg/s at full turn)
