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
