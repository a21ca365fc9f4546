"""
A machine file of your own
==========================

A machine is one TOML file (docs/machines.md, "The file"): the base, the wheels (any even
number, any number per side), the arm's joints, the ground contact, the start and the drive.
Here a small skid-steer robot with a two-link arm, written into a temporary folder, checked
when it is loaded (:func:`ssmm_core.load_machine`: every key, range and the statics: it must
stand on its wheels and hold its arm), then driven straight with the shipped ``straight``
scenario in the core alone (:func:`harness.cosim.core_run.run_core`: the same components as
the FMUs, no FMI), as ``ssmm run straight --machine my_robot.toml`` runs it through the FMUs.
Keys left out take the defaults of docs/machines.md: the base a uniform box, each wheel a solid
cylinder of ``density``, each arm link a cylinder of ``radius``.
"""
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from harness.cosim.core_run import run_core
from harness.scenarios import find_scenario, load_scenario, set_value
from ssmm_core import load_machine

MACHINE = '''
name = "My robot"
gravity = [0.0, 0.0, -9.81]

[base]
size = [0.9, 0.56, 0.22]        # m: a box, uniform
mass = 50.0                     # kg
com = [0.0, 0.0, 0.06]          # m in F1
contact_x = [-0.45, 0.45]
contact_y = [-0.28, 0.28]
contact_z = [0.0, 0.22]

[wheels]
radius = 0.165                  # m
width = 0.11
density = 300.0                 # kg/m^3: solid cylinders
viscous_friction = 1.0          # N m s/rad
contact_layout = "mid-plane"
names = ["front_right", "rear_right", "front_left", "rear_left"]
positions = [[0.26, -0.29, 0.03], [-0.26, -0.29, 0.03], [0.26, 0.29, 0.03], [-0.26, 0.29, 0.03]]
sides = ["right", "right", "left", "left"]
axles = [1, 2, 1, 2]

[arm]
joint_position = [0.2, 0.0, 0.25]
joint_pitch = 0.0
radius = 0.03
lengths = [0.3, 0.25]
masses = [2.0, 1.2]
axes = ["y", "y"]
viscous_friction = 0.04

[arm_pid]
dead_time = 0.8
torque_limit = 24.0

[contact]
K = 74400.0
D = 225.0
Kt = 149000.0
Dt = 372.0
mu = 0.55
contact_points_per_wheel = 32

[initial]
start = "equilibrium"
base_position = [0.0, 0.0, 0.135]
base_rpy = [0.0, 0.0, 0.0]
arm_angles = [-30.0, 30.0]

[drivetrain]
model = "hydrostatic"            # one motor a side, a PI loop on its wheels' rate
t_max = 12.0                    # N m per wheel
top_speed = 1.0                 # m/s at accelerator 1
rise_time = 0.33                # s, 0 to full speed command
fall_time = 0.33
turn_gain = 1.0
speed_gain = 10.9576            # the PI loop's gains, N m s/rad and N m/rad
integral_gain = 45.6568
integral_band = 0.1
chain_gain = 13.697             # the chain coupling a side's wheels
chain_stiffness = 1369.7
internal_step = 0.00025         # s
load_filter_steps = 10.0
load_filter_from = 0.01
'''
folder = Path(tempfile.mkdtemp(prefix="ssmm-gallery-machine-"))
path = folder / "my_robot.toml"
path.write_text(MACHINE, encoding="utf-8")
model = load_machine(path)
print(f"{model.name}: {model.n_bodies} bodies, {len(model.wheel_bodies)} wheels, {model.n_joints} joints, "
      f"{model.total_mass:.1f} kg")

# %%
# A wrong value is refused when the file is loaded, in one line naming the file, the line and
# the key (here the wheels' sides listed for two wheels of four).
bad = folder / "bad_robot.toml"
bad.write_text(MACHINE.replace('sides = ["right", "right", "left", "left"]', 'sides = ["right", "left"]'),
               encoding="utf-8")
try:
    load_machine(bad)
except ValueError as exc:
    print(f"{bad.name}: refused: {str(exc).replace(str(folder) + '/', '')}")

# %%
# The shipped ``straight`` scenario on this machine, 4 s, in the core alone: from 1.5 s the
# joystick asks for accelerator 0.3 of the drive's ``top_speed`` (1 m/s), and the speed loop
# holds the wheels there: 0.3 m/s.
scenario = load_scenario(find_scenario("straight"), machine=str(path))
set_value(scenario, "duration", "4 s", "machine_file.py")  # checked as the file's values are
outputs, extra = run_core(scenario, machine=str(path))
t, x = outputs["time"], outputs["plant.base.position.x"]
print(f"after {t[-1]:.1f} s: x = {x[-1]:.2f} m (simulated in {extra['wall_time']:.1f} s)")

fig, ax = plt.subplots(figsize=(6, 3.4), layout="constrained")
ax.plot(t, outputs["plant.base.velocity_world.x"])
ax.set(xlabel="time (s)", ylabel="forward speed (m/s)", title=f"{model.name}: the straight scenario")
plt.show()
