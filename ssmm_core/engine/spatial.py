"""Featherstone spatial vector algebra (thesis §2.1, tables 2.1, 2.4, 2.5 and 5.1).

One small function per concept, in the manner of spatial_v2. Spatial motion vectors are
``[angular; linear]`` and spatial force vectors ``[moment; force]`` (Plücker coordinates).
A Plücker transform ``X = rot(E) @ xlt(r)`` maps motion coordinates from frame A to frame B, where
``E`` rotates A coordinates into B coordinates and ``r`` is the origin of B expressed in A (m).

These are plain numpy functions for model building, tests and readable reference code; the
compiled hot path (``ssmm_core.kernels``) uses the same formulas on (E, r) pairs without
forming 6x6 matrices.
"""
from __future__ import annotations

import numpy as np


def skew(v):
    """3x3 matrix ``v×`` with ``skew(v) @ u == cross(v, u)``."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def crm(v):
    """Spatial cross-product operator for motion vectors, ``v×`` (6x6)."""
    w, lin = skew(v[:3]), skew(v[3:])
    return np.block([[w, np.zeros((3, 3))], [lin, w]])


def crf(v):
    """Spatial cross-product operator for force vectors, ``v×* = -crm(v).T`` (6x6)."""
    return -crm(v).T


def rotx(theta):
    """Coordinate rotation about x by ``theta`` (rad) as a Plücker transform (thesis E_x)."""
    return plux(_ex(theta), np.zeros(3))


def roty(theta):
    """Coordinate rotation about y by ``theta`` (rad) as a Plücker transform (thesis E_y)."""
    return plux(_ey(theta), np.zeros(3))


def rotz(theta):
    """Coordinate rotation about z by ``theta`` (rad) as a Plücker transform (thesis E_z)."""
    return plux(_ez(theta), np.zeros(3))


def _ex(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def _ey(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def _ez(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


#: 3x3 coordinate rotations about x, y, z, indexed by axis number.
AXIS_ROTATIONS = (_ex, _ey, _ez)


def xlt(r):
    """Plücker translation: frame B is frame A shifted by ``r`` (m, A coordinates)."""
    return plux(np.eye(3), r)


def plux(E, r):
    """Plücker transform ``rot(E) xlt(r) = [[E, 0], [-E r×, E]]``."""
    E = np.asarray(E, dtype=float)
    X = np.zeros((6, 6))
    X[:3, :3] = E
    X[3:, 3:] = E
    X[3:, :3] = -E @ skew(r)
    return X


def plux_parts(X):
    """Inverse of :func:`plux`: the (E, r) with ``plux(E, r) == X``."""
    E = X[:3, :3]
    rx = -E.T @ X[3:, :3]
    return E.copy(), np.array([rx[2, 1], rx[0, 2], rx[1, 0]])


def inv_motion(X):
    """Motion transform from B to A, ``AX_B = BX_A^-1`` (table 2.4)."""
    E, r = plux_parts(X)
    return plux(E.T, -E @ r)


def force_transform(X):
    """Force transform from A to B, ``BX_A* = BX_A^-T`` (table 2.4)."""
    return inv_motion(X).T


def inv_force(X):
    """Force transform from B to A, ``AX_B* = BX_A^T`` (table 2.4)."""
    return X.T


def mcI(m, c, Icom):
    """Spatial inertia of a body of mass ``m`` (kg), centre of mass ``c`` (m) and rotational
    inertia ``Icom`` about the centre of mass (kg m^2), in the body frame (parallel-axis form)."""
    C = skew(c)
    Icom = np.asarray(Icom, dtype=float)
    return np.block([[Icom + m * C @ C.T, m * C], [m * C.T, m * np.eye(3)]])


def rq(p):
    """Rotation matrix E of the unit quaternion ``p = [p0 p1 p2 p3]`` (scalar first) that maps
    world (F0) coordinates to body (F1) coordinates, thesis eq. 2.4."""
    p0, p1, p2, p3 = p
    return 2.0 * np.array(
        [
            [p0 * p0 + p1 * p1 - 0.5, p1 * p2 + p0 * p3, p1 * p3 - p0 * p2],
            [p1 * p2 - p0 * p3, p0 * p0 + p2 * p2 - 0.5, p2 * p3 + p0 * p1],
            [p1 * p3 + p0 * p2, p2 * p3 - p0 * p1, p0 * p0 + p3 * p3 - 0.5],
        ]
    )


def quat_from_axis_angle(axis, angle):
    """Unit quaternion (scalar first) of a rotation by ``angle`` (rad) about unit ``axis``;
    ``rq`` of it is the coordinate rotation of table 2.5 (E_u)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


#: gain (1/s per rad/s of ``|ω|``) of the quaternion norm stabilisation in :func:`quat_rate`.
QUAT_STABILISATION = 0.1


def quat_rate(p, w):
    """Time derivative of the quaternion ``p`` for angular velocity ``w`` (rad/s, body
    coordinates), with spatial_v2's norm stabilisation term that pulls ``|p|`` back to 1."""
    p0, p1, p2, p3 = p
    G = np.array([[-p1, -p2, -p3], [p0, -p3, p2], [p3, p0, -p1], [-p2, p1, p0]])
    stab = QUAT_STABILISATION * np.linalg.norm(w) * (1.0 - np.dot(p, p))
    return 0.5 * G @ np.asarray(w) + stab * np.asarray(p)


def rpy_from_E(E):
    """Roll, pitch, yaw (rad; z-y-x Tait-Bryan angles of the body in the world) of the
    world-to-body rotation ``E``."""
    R = E.T  # body-to-world
    roll = np.arctan2(R[2, 1], R[2, 2])
    pitch = -np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])
