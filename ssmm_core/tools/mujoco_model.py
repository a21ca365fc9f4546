"""The machine as a MuJoCo model (MJCF text), for side-by-side benchmarks and cross-checks.

:func:`mjcf` writes the kinematic tree of a :class:`~ssmm_core.engine.model.Model` built from a
parameter file (``data/cat262c.toml`` by default): the same bodies, joint locations and axes,
masses and rotational inertias, viscous joint friction (as MuJoCo joint damping) and gravity;
collision shapes from the file: the base box spanned by its contact corners, the wheels as
cylinders of the file's radius and width, the arm links as cylinders that do not collide.
MuJoCo's own soft contact replaces the compliant point contact (``solref``/``solimp``), with
the file's Coulomb coefficient. One motor per joint (gear 1, N m), in joint order, and a
keyframe ``initial`` holding the model's initial state.

Only text is produced here: MuJoCo is imported by the code that loads it (``ssmm_core.tools.bench
--peers``, the tests), never by ``import ssmm_core``.
"""
from __future__ import annotations

from xml.sax.saxutils import quoteattr

import numpy as np

from ..engine.model import JOINT_TYPES, Model, from_parameters, load_parameters
from ..engine.spatial import plux_parts


def _num(values) -> str:
    return " ".join(f"{float(v):.17g}" for v in np.atleast_1d(values))


def _quat_of(R) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the rotation matrix R (body axes in parent coordinates)."""
    w = np.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def _inertial(I) -> str:
    """<inertial> of a 6x6 spatial inertia: mass, centre of mass, inertia about it."""
    mass = I[3, 3]
    com = np.array([I[2, 4], I[0, 5], I[1, 3]]) / mass  # from the m c× block of mcI
    C = np.array([[0, -com[2], com[1]], [com[2], 0, -com[0]], [-com[1], com[0], 0]])
    Ic = I[:3, :3] - mass * C @ C.T
    full = [Ic[0, 0], Ic[1, 1], Ic[2, 2], Ic[0, 1], Ic[0, 2], Ic[1, 2]]
    return f'<inertial pos="{_num(com)}" mass="{mass:.17g}" fullinertia="{_num(full)}"/>'


def mjcf(params: dict | None = None, model: Model | None = None, solref=(0.01, 1.0),
         solimp=(0.9, 0.95, 0.001), timestep: float = 1e-3) -> str:
    """MJCF XML of the machine of ``params`` (a parameter dictionary, default the shipped Cat
    262C file). ``model``: the Model to take the tree, inertias and friction from (default
    ``from_parameters(params)``; it must come from the same file, whose geometry the collision
    shapes use). ``solref``, ``solimp``: MuJoCo's contact softness; ``timestep`` in s."""
    params = load_parameters() if params is None else params
    model = from_parameters(params) if model is None else model
    base, wheels, arm = params["base"], params["wheels"], params["arm"]
    n_wheels = len(wheels["positions"])
    if model.wheel_bodies != tuple(range(1, 1 + n_wheels)) or len(model.arm_bodies) != len(arm["lengths"]):
        raise ValueError("model does not have the wheels and arm links of params")
    mu = model.contact.mu
    corners = np.array([base["contact_x"], base["contact_y"], base["contact_z"]], dtype=float)
    box_centre = corners.mean(axis=1)
    box_half = (corners.max(axis=1) - corners.min(axis=1)) / 2

    def geom(i) -> str:
        name = quoteattr(model.body_names[i])
        if i == 0:
            return f'<geom name={name} type="box" pos="{_num(box_centre)}" size="{_num(box_half)}"/>'
        if i in model.wheel_bodies:
            return (f'<geom name={name} type="cylinder" zaxis="0 1 0" '
                    f'size="{model.wheel_radius:.17g} {wheels["width"] / 2:.17g}"/>')
        k = model.arm_bodies.index(i)
        return (f'<geom name={name} type="cylinder" fromto="0 0 0 {arm["lengths"][k]:.17g} 0 0" '
                f'size="{arm["radius"]:.17g}" contype="0" conaffinity="0"/>')

    def body(i, depth) -> list[str]:
        pad = "  " * depth
        E, r = plux_parts(model.Xtree[i])
        if i == 0:
            head, joint = f'<body name={quoteattr(model.body_names[0])}>', "<freejoint/>"
        else:
            kind, axis = JOINT_TYPES[model.joint_type[i]]
            head = f'<body name={quoteattr(model.body_names[i])} pos="{_num(r)}" quat="{_num(_quat_of(E.T))}">'
            joint = (f'<joint name={quoteattr(model.body_names[i])} type="{("hinge", "slide")[kind]}" '
                     f'axis="{_num(np.eye(3)[axis])}" damping="{model.joint_friction[i - 1]:.17g}"/>')
        lines = [pad + head, pad + "  " + joint, pad + "  " + _inertial(model.inertia[i]), pad + "  " + geom(i)]
        for child in range(i + 1, model.n_bodies):
            if model.parent[child] == i:
                lines += body(child, depth + 1)
        return lines + [pad + "</body>"]

    motors = [f'    <motor name={quoteattr(model.body_names[i])} joint={quoteattr(model.body_names[i])} gear="1"/>'
              for i in range(1, model.n_bodies)]
    x0, q0 = model.x0, model.q0
    qpos0 = np.concatenate([x0[4:7], x0[0:4] / np.linalg.norm(x0[0:4]), q0])  # MuJoCo quat = ours
    return "\n".join([
        f'<mujoco model={quoteattr(model.name)}>',
        f'  <option timestep="{timestep:.17g}" gravity="{_num(model.gravity)}"/>',
        '  <compiler angle="radian" inertiafromgeom="false"/>',
        f'  <default><geom friction="{mu:.17g} 0.005 0.0001" solref="{_num(solref)}" '
        f'solimp="{_num(solimp)}"/></default>',
        '  <worldbody>',
        '    <geom name="ground" type="plane" size="0 0 1"/>',
        *body(0, 2),
        '  </worldbody>',
        '  <actuator>', *motors, '  </actuator>',
        f'  <keyframe><key name="initial" qpos="{_num(qpos0)}"/></keyframe>',
        '</mujoco>',
    ])
