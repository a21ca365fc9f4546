"""
The core API: dynamics functions and a simulation
=================================================

ssmm_core from Python, without FMUs (docs/python.md): the Model/Data functions
:func:`ssmm_core.rnea`, :func:`ssmm_core.aba` and :func:`ssmm_core.crba`, then a
:class:`ssmm_core.Simulator` (``python examples/core_api.py``; ``tests/test_examples.py`` checks
what it prints). It prints the forward and inverse dynamics of the Cat 262C at rest, then drives
it straight for three seconds on flat ground and prints where it went and what the wheels carry.
"""
import numpy as np

from ssmm_core import Data, Simulator, Terrain, aba, crba, load_machine, rnea

# -- the model: built once, never mutated; Data holds the workspace and the results
model = load_machine("cat262c", n_contact_points=32)  # wheels 1-4 (front right, rear right, front left, rear left), arm 5
data = Data(model)
x, q, qd = model.x0, model.q0, np.zeros(model.n_joints)  # base state (13), joints (5), rates (5)

# -- inverse dynamics (RNEA) at rest, the base held (zero acceleration; a_base includes gravity):
#    the force that holds the base (its weight) and the arm torque that holds the arm
f_base, tau_hold = (v.copy() for v in rnea(model, data, x, q, qd, np.zeros(6), np.zeros(model.n_joints)))
print(f"RNEA at rest: base support force {f_base[5]:.0f} N (F1 z), arm holding torque {tau_hold[4]:.0f} N m")

# -- forward dynamics (ABA) with those torques and the support force as an external force on
#    the base (f_ext: one spatial force per body, body coordinates): nothing accelerates
f_ext = np.zeros((model.n_bodies, 6))
f_ext[0] = f_base
a_base, qdd = aba(model, data, x, q, qd, tau_hold, f_ext)
print(f"ABA with them: largest acceleration {np.abs(np.r_[a_base, qdd]).max():.1e}")

# -- the joint-space inertia matrix (CRBA), for [a_base (F1); qdd]
M = crba(model, data, q)
print(f"CRBA: M is {M.shape[0]}x{M.shape[1]}, total mass {M[3, 3]:.1f} kg")

# -- a simulation: 593 N m on every wheel, the arm held by gravity compensation (RNEA at rest)
sim = Simulator(model, Terrain.flat(), h=1e-3)
n_wheels = len(model.wheel_bodies)
hold = tau_hold[n_wheels:]  # the arm joints' holding torques
loads = []
for k in range(3000):  # 3 s of 1 ms steps; the wheel loads averaged over the last second
    wheels = 593.0 if k >= 500 else 0.0
    sim.advance(1e-3, [wheels] * n_wheels + list(hold))
    if k >= 2000:
        contacts = sim.contacts()  # per contact point, at the current state
        loads.append([contacts.set_normal_force(f"wheel[{n}]") for n in range(1, n_wheels + 1)])
E, position, rpy = sim.base_pose()
loads = np.mean(loads, axis=0)
print(f"after {sim.t:.1f} s: x = {position[0]:.2f} m, yaw = {np.degrees(rpy[2]):.2f} deg; "
      f"mean wheel loads over the last second {np.round(loads).tolist()} N, "
      f"sum {loads.sum():.0f} N against the weight {model.total_mass * 9.81:.0f} N")
