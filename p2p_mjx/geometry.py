"""Rotation helpers written against an array namespace `xp` (numpy or jax.numpy), so training (MJX)
and deployment (CPU MuJoCo) use the same equations. Quaternions are (w, x, y, z)."""
from __future__ import annotations

import numpy as np


def quat_to_mat(q, xp=np):
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = xp.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1)
    return r.reshape(q.shape[:-1] + (3, 3))


def yaw_of_mat(r, xp=np):
    return xp.arctan2(r[..., 1, 0], r[..., 0, 0])


def rpy_of_mat(r, xp=np):
    """Roll, pitch, yaw of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll = xp.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = xp.arcsin(xp.clip(-r[..., 2, 0], -1.0, 1.0))
    yaw = xp.arctan2(r[..., 1, 0], r[..., 0, 0])
    return xp.stack([roll, pitch, yaw], axis=-1)


def wrap_angle(a, xp=np):
    return xp.arctan2(xp.sin(a), xp.cos(a))


def rot_z(yaw, xp=np):
    c, s = xp.cos(yaw), xp.sin(yaw)
    z, o = xp.zeros_like(c), xp.ones_like(c)
    return xp.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(xp.shape(yaw) + (3, 3))
