"""Small models and random states the physics tests share (a plain module: tests import it)."""
import numpy as np

from ssmm_core.engine import model as M
from ssmm_core.engine.spatial import mcI


def random_state(model, rng, scale=1.0):
    """A random but valid (x, q, qd) of a model."""
    p = rng.normal(size=4)
    p /= np.linalg.norm(p)
    x = np.concatenate([p, rng.normal(size=3), scale * rng.normal(size=6)])
    nj = model.n_joints
    return x, rng.uniform(-np.pi, np.pi, nj), scale * rng.normal(size=nj)


def free_model(model, gravity=(0.0, 0.0, 0.0)):
    """The same tree without contact points or joint friction."""
    return model.replace(gravity=np.asarray(gravity, float), contact_body=np.zeros(0, np.int64),
                         contact_points=np.zeros((0, 3)), contact_sets={},
                         joint_friction=np.zeros(model.n_joints))


def block_model(mass=100.0, size=(1.0, 0.6, 0.4), contact=None):
    """A free box with its 4 bottom corners as contact points (sliding-block tests)."""
    a, b, c = size
    corners = np.array([[sx * a / 2, sy * b / 2, -c / 2] for sx in (-1, 1) for sy in (-1, 1)])
    return M.Model(
        name="block", body_names=("block",), parent=np.array([-1]), joint_type=("floating",),
        Xtree=np.eye(6)[None], inertia=mcI(mass, np.zeros(3), mass * np.diag([b*b + c*c, a*a + c*c, a*a + b*b]) / 12)[None],
        gravity=np.array([0.0, 0.0, -9.81]), joint_friction=np.zeros(0),
        contact_body=np.zeros(4, np.int64), contact_points=corners, contact_sets={"base": np.arange(4)},
        contact=contact or M.ContactParams(), x0=np.r_[1.0, 0, 0, 0, 0, 0, c / 2, np.zeros(6)], q0=np.zeros(0))


# -- the Cat 262C's component values (the components have no defaults of their own) ------------
def cat262c():
    """The Cat 262C's interface object (its machine file, ``data/cat262c.toml``)."""
    from ssmm_core.parsers import machine

    return machine.load("cat262c")


def cat_pid_values(joint=1, **changes) -> dict:
    """The gain rule's values of the Cat 262C's arm joint PID as ``ArmPid.from_thesis`` takes them
    (its machine file's, ``Machine.pid_parameters``; no load), with ``changes``."""
    p = cat262c().pid_parameters(joint)
    values = {k: p[k][1] for k in ("arm_length", "arm_mass", "dead_time", "g", "torque_limit")}
    return {**values, "load_mass": 0.0, **changes}


def cat_pid(**changes):
    """``ArmPid.from_thesis`` of :func:`cat_pid_values` (the Cat 262C's thesis-rule PID)."""
    from ssmm_core.components.arm_pid import ArmPid

    return ArmPid.from_thesis(**cat_pid_values(**changes))


def cat_drive_values(model="hydrostatic", **changes) -> dict:
    """The Cat 262C's parameters of drivetrain ``model`` as its class takes them (its machine
    file's, ``Machine.drivetrain_parameters``), its wheels' ``sides`` (and ``axles`` for the
    hydrostatic drive), with ``changes``."""
    from ssmm_core.components import drivetrain

    m = cat262c()
    table = m.drivetrain_parameters()
    values = {k: table[k][1] for k in drivetrain.MODELS[model].parameters}
    values["sides"] = m.sides
    if model == "hydrostatic":
        values["axles"] = m.axles
    return {**values, **changes}


def cat_hydrostatic(**changes):
    """The Cat 262C's hydrostatic drive (:func:`cat_drive_values`) with ``changes``."""
    from ssmm_core.components.drivetrain import HydrostaticDrive

    return HydrostaticDrive(**cat_drive_values("hydrostatic", **changes))


def cat_torque_model(**changes):
    """The Cat 262C's torque-model drivetrain (:func:`cat_drive_values`) with ``changes``."""
    from ssmm_core.components.drivetrain import Drivetrain

    return Drivetrain(**cat_drive_values("torque", **changes))


def cat_ramp():
    """The Cat 262C's torque ramp: full scale its t_max, its rise and fall times."""
    from ssmm_core.components.drivetrain import TorqueRamp

    v = cat_drive_values("torque")
    return TorqueRamp(v["t_max"], v["rise_time"], v["fall_time"])
