"""A neutral RewardContext for reward tests: a robot at rest, upright at 1.11 m, on both feet, moving
command (standing = 0) with every tracking error zero. Tests override fields with `.replace(...)`."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from p2p_mjx.rewards import RewardContext
from p2p_mjx.robot import robot_spec


def neutral_ctx(**overrides) -> RewardContext:
    s = robot_spec()
    z, z2, z3, z12 = jnp.float32(0.0), jnp.zeros(2), jnp.zeros(3), jnp.zeros(12)
    inv = 1.0 / s.effort_limit
    c = RewardContext(
        standing=z, p=z2, th=z, p_hat=z2, p_end=z2, th_hat=z, th_end=z, w_f=z,
        vdes_hist=jnp.zeros((3, 2)), vmeas_hist=jnp.zeros((3, 2)), v_b=z3, omega_b=z3, omega_z_world=z,
        roll=z, pitch=z, g_b=jnp.array([0.0, 0.0, -1.0]), height=jnp.float32(1.11),
        q_err=z12, dq=z12, dq_prev=z12, tau=z12, action=z12, action_prev=z12, action_prev2=z12,
        q_cmd=z12, q_used=z12, contact=jnp.ones(2), contact_prev=jnp.ones(2), sched=jnp.ones(2),
        foot_z=jnp.full(2, 0.07), foot_vz=z2, z_target=jnp.full(2, 0.07), dz_target=z2,
        foot_vel_b=jnp.zeros((2, 3)), foot_vel=jnp.zeros((2, 3)), foot_angvel=jnp.zeros((2, 3)),
        foot_vel_prev=jnp.zeros((2, 3)), foot_R=jnp.tile(jnp.eye(3), (2, 1, 1)), foot_force=jnp.zeros((2, 3)),
        h=z, vleg_x=z2, lift_off=z2, touch_down=z2, x_td_prev=z2, x_mid=z2,
        base_vel6=jnp.zeros(6), base_vel6_prev=jnp.zeros(6),
        ankle_pitch_idx=jnp.asarray(s.indices("ankle_pitch")), ankle_roll_idx=jnp.asarray(s.indices("ankle_roll")),
        hip_roll_idx=jnp.asarray(s.indices("hip_roll")), hip_yaw_idx=jnp.asarray(s.indices("hip_yaw")),
        effort_weight=jnp.asarray(inv / inv.sum(), jnp.float32), fall_contacts=z,
        nominal_height=jnp.float32(1.11), dt=jnp.float32(0.01))
    return c.replace(**{k: jnp.asarray(v, jnp.float32) if not isinstance(v, jnp.ndarray) else v
                        for k, v in overrides.items()})


def vec12(**by_index) -> jnp.ndarray:
    """A (12,) array, zero except the given joint indices: vec12(i4=1.0)."""
    v = np.zeros(12, np.float32)
    for k, x in by_index.items():
        v[int(k[1:])] = x
    return jnp.asarray(v)
