"""
The plant FMU alone in fmpy
===========================

Each FMU is an ordinary FMI 2.0 co-simulation FMU: any host runs it (docs/fmu-guide.md). Here
fmpy runs the plant (``SsmmDynamics.fmu``) alone, without the drivetrain and PID FMUs: its
inputs are the joint torques, given as a table; 593 N m on every wheel from 0.5 s (a wheel's
torque at the thesis's straight run) and the arm held at its start by its static holding
torque (:func:`harness.cosim.experiment.arm_holding_torque`, RNEA at rest). The FMUs are built into
the checkout's ``build/`` when they are missing (:func:`harness.cosim.experiment.ensure_fmus`).
"""
import matplotlib.pyplot as plt
import numpy as np
from fmpy import read_model_description, simulate_fmu

from harness.cosim.experiment import arm_holding_torque, ensure_fmus

fmu = ensure_fmus() / "SsmmDynamics.fmu"
md = read_model_description(str(fmu))
inputs = [v for v in md.modelVariables if v.causality == "input"]
print(f"{md.modelName}: FMI {md.fmiVersion}, {len(inputs)} inputs:",
      ", ".join(f"{v.name} [{v.unit or '1'}]" for v in inputs))

# %%
# The input table: one row per instant, linear in between (fmpy interpolates continuous
# inputs); the terrain is the plane normal . p = offset: flat ground, z = 0.
hold = arm_holding_torque()  # N m
flat = (0.0, 0.0, 1.0, 0.0)  # terrain.normal.x, .y, .z, terrain.offset (m)
table = np.array([(0.0, 0, 0, 0, 0, hold, *flat), (0.5, 0, 0, 0, 0, hold, *flat),
                  (0.6, *[593.0] * 4, hold, *flat), (2.0, *[593.0] * 4, hold, *flat)],
                 dtype=[("time", float)] + [(v.name, float) for v in inputs])
result = simulate_fmu(str(fmu), stop_time=2.0, step_size=1e-3, output_interval=0.01, input=table,
                      output=["base.position.x", "base.velocity.x", "wheel[1].normal_force", "wheel[2].normal_force"])
print(f"after {result['time'][-1]:.1f} s: x = {result['base.position.x'][-1]:.2f} m, "
      f"v = {result['base.velocity.x'][-1]:.2f} m/s")
for t in (0.4, 1.5):
    k = np.searchsorted(result["time"], t)
    print(f"t = {t} s: front right wheel {result['wheel[1].normal_force'][k]:.0f} N, "
          f"rear right {result['wheel[2].normal_force'][k]:.0f} N")

# %%
# With a torque and no speed loop the machine accelerates as long as the torque lasts. When the
# torque comes on it pitches back: the wheels push at the ground, below the centre of mass, so
# the front wheels carry less and the rear ones more, and it rocks on its tyres after that.
fig, (speed, load) = plt.subplots(1, 2, figsize=(9, 3.4), layout="constrained")
speed.plot(result["time"], result["base.velocity.x"])
speed.set(xlabel="time (s)", ylabel="base.velocity.x (m/s)", title="forward speed")
load.plot(result["time"], result["wheel[1].normal_force"] / 1e3, label="front right (wheel[1])")
load.plot(result["time"], result["wheel[2].normal_force"] / 1e3, label="rear right (wheel[2])")
load.set(xlabel="time (s)", ylabel="normal force (kN)", title="wheel loads")
load.legend()
plt.show()
