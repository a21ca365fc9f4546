"""Conversion to Pinocchio (``pip install pin``), the independent implementation used by the
tests as a cross-check and by the benchmark as the baseline. Pinocchio is optional: it is
imported only when these functions are called.

Conventions mapped here: Pinocchio's free-flyer configuration is ``[position; quaternion
(x, y, z, w)]`` with the quaternion rotating body to world (our ``E = rq(p)`` transposed, i.e.
the same quaternion reordered), velocities and accelerations are ``[linear; angular]`` in the
body frame, and forces likewise ``[linear; angular]``.
"""
from __future__ import annotations

import numpy as np

from ..engine.model import JOINT_TYPES, Model
from ..engine.simulator import StateLayout
from ..engine.spatial import plux_parts


def to_pinocchio(model: Model):
    """A ``pinocchio.Model`` of the same kinematic tree (no contact points)."""
    import pinocchio as pin

    pm = pin.Model()
    pm.gravity = pin.Motion(np.asarray(model.gravity, float), np.zeros(3))
    joint_ids = []
    for i in range(model.n_bodies):
        E, r = plux_parts(model.Xtree[i])
        placement = pin.SE3(E.T.copy(), r.copy())
        if i == 0:
            joint, parent = pin.JointModelFreeFlyer(), 0
        else:
            kind, axis = JOINT_TYPES[model.joint_type[i]]
            joint = [[pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ],
                     [pin.JointModelPX, pin.JointModelPY, pin.JointModelPZ]][kind][axis]()
            parent = joint_ids[model.parent[i]]
        jid = pm.addJoint(parent, joint, placement, model.body_names[i])
        I = model.inertia[i]
        mass = I[3, 3]
        com = np.array([I[2, 4], I[0, 5], I[1, 3]]) / mass  # from the m c× block of mcI
        C = np.array([[0, -com[2], com[1]], [com[2], 0, -com[0]], [-com[1], com[0], 0]])
        Icom = I[:3, :3] - mass * C @ C.T
        pm.appendBodyToJoint(jid, pin.Inertia(mass, com, Icom), pin.SE3.Identity())
        joint_ids.append(jid)
    return pm


def pinocchio_state(x, q, qd):
    """(q_pin, v_pin) for our base state ``x`` (13) and joint positions/velocities."""
    s = StateLayout
    p = np.asarray(x[s.quaternion]) / np.linalg.norm(x[s.quaternion])
    q_pin = np.concatenate([x[s.position], p[1:4], p[:1], q])
    v_pin = np.concatenate([x[s.velocity], x[s.omega], qd])
    return q_pin, v_pin


def pinocchio_forces(f_ext):
    """Pinocchio ``StdVec_Force`` (one per joint, universe first) from our (NB, 6) forces."""
    import pinocchio as pin

    forces = pin.StdVec_Force()
    forces.append(pin.Force.Zero())
    for f in np.asarray(f_ext, float):
        forces.append(pin.Force(f[3:6].copy(), f[0:3].copy()))
    return forces


def from_pinocchio_acceleration(ddq):
    """(a_base, qdd) in our layout from Pinocchio's ``aba`` result."""
    return np.concatenate([ddq[3:6], ddq[0:3]]), np.asarray(ddq[6:])
