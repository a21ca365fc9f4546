"""
A scenario of your own, run through the three FMUs
===================================================

A scenario is a TOML file (docs/using.md, "Writing a scenario"): here a left-hand arc, written
into a temporary folder, loaded and checked by :func:`harness.scenarios.load_scenario` (every
value with its unit), then run through the plant, drivetrain and arm-PID FMUs by
:func:`harness.cosim.experiment.run_scenario`, as ``ssmm run my_arc.toml`` runs it. The FMUs are
built into the checkout's ``build/`` when they are missing (:func:`harness.cosim.experiment.ensure_fmus`;
seconds when the compiled core is in the per-user cache, minutes the first time).

The run's ``results.csv`` has a column per FMU variable; the figure shows the path of the base
with the heading and the yaw rate it turned at.
"""
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from harness.cosim.experiment import ensure_fmus, run_scenario
from harness.results.read import read_csv
from harness.scenarios import load_scenario

# %%
# The scenario: 1 m/s forward from 0.5 s, with a left turn (``turn`` < 0: the right wheels
# faster; positive ``turn`` turns right, clockwise seen from above), for 3 s.
work = Path(tempfile.mkdtemp(prefix="ssmm-gallery-"))
(work / "my_arc.toml").write_text('''
description = "Forward on a left-hand arc"
duration = "3 s"

[joystick]
instants = [0, 0.5, 0.7, 3]
values = [0, 0, 1, 1]
accelerator = 0.3
linear = 1.0
turn = -0.5

[arm]
reference = "-30 deg"
''', encoding="utf-8")
scenario = load_scenario(work / "my_arc.toml")
print(f"{scenario.name}: {scenario.description}, {scenario.duration:g} s in steps of {scenario.step * 1e3:g} ms")

# %%
# The run: results.csv, run.json and scenario.toml in ``work/my_arc``.
result = run_scenario(scenario, work / "my_arc", ensure_fmus(), progress=False)
data = read_csv(work / "my_arc" / "results.csv")
t, x, y = data["time"], data["plant.base.position.x"], data["plant.base.position.y"]
yaw = np.unwrap(data["plant.base.yaw"])
print(f"after {t[-1]:.1f} s: x = {x[-1]:.2f} m, y = {y[-1]:.2f} m, heading {np.degrees(yaw[-1]):.1f} deg "
      f"(positive: turned left)")

# %%
# The path seen from above (x forward at the start, y to the left) and the yaw rate.
fig, (top, rate) = plt.subplots(1, 2, figsize=(9, 3.6), layout="constrained")
top.plot(x, y)
top.set(xlabel="x (m)", ylabel="y (m)", aspect="equal", title="path of the base")
rate.plot(t, np.degrees(data["plant.base.omega_world.z"]))
rate.set(xlabel="time (s)", ylabel="yaw rate (deg/s)", title="turning")
plt.show()
