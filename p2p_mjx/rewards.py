"""Reward terms of REFERENCE.md §7: one small pure function per term over a read-only context.

`REWARDS` maps each term name to its function; the weights are a pytree (dict name -> scalar) passed
into the jitted step, so changing a coefficient never recompiles. Adding a term = one function here
+ one field in `config.RewardWeights`. Each function returns the UNWEIGHTED r_i; `total_reward`
applies dt * sum_i w_i r_i, clipped below at 0.
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class RewardContext:
    """Everything the terms read, measured after the physics of this step (base frame = _b)."""
    standing: jax.Array  # () 1.0 while the current command is a standing period
    p: jax.Array  # (2,) world base xy
    th: jax.Array  # () unwrapped yaw
    p_hat: jax.Array
    p_end: jax.Array
    th_hat: jax.Array
    th_end: jax.Array
    w_f: jax.Array  # () low-passed desired yaw rate
    vdes_hist: jax.Array  # (3, 2) desired world xy velocity (v_f), newest first
    vmeas_hist: jax.Array  # (3, 2) measured world xy base velocity
    v_b: jax.Array  # (3,)
    omega_b: jax.Array  # (3,)
    omega_z_world: jax.Array  # ()
    roll: jax.Array
    pitch: jax.Array
    g_b: jax.Array  # (3,) gravity direction in the base frame
    height: jax.Array  # () base height
    q_err: jax.Array  # (12,) q - q_default
    dq: jax.Array  # (12,)
    dq_prev: jax.Array  # (12,) joint velocity one policy step earlier
    tau: jax.Array  # (12,) applied joint torques (last physics step)
    action: jax.Array  # (12,) a_t
    action_prev: jax.Array  # a_t-1
    action_prev2: jax.Array  # a_t-2
    q_cmd: jax.Array  # (12,)
    q_used: jax.Array  # (12,) low-passed target
    contact: jax.Array  # (2,) contact flags {0, 1}
    contact_prev: jax.Array  # (2,)
    sched: jax.Array  # (2,) scheduled stance {0, 1}
    foot_z: jax.Array  # (2,) ankle heights
    foot_vz: jax.Array  # (2,)
    z_target: jax.Array  # (2,) ankle height targets (swing reference + 0.07, or 0.07)
    dz_target: jax.Array  # (2,)
    foot_vel_b: jax.Array  # (2, 3) foot linear velocity in the base frame
    foot_vel: jax.Array  # (2, 3) world linear velocity
    foot_angvel: jax.Array  # (2, 3)
    foot_vel_prev: jax.Array  # (2, 3) world linear velocity one step earlier
    foot_R: jax.Array  # (2, 3, 3) foot orientation (world)
    foot_force: jax.Array  # (2, 3) world contact force
    h: jax.Array  # () half-cycle phase frac(2 phi_g)
    vleg_x: jax.Array  # (2,) virtual-leg x (hip yaw -> ankle roll, base frame)
    lift_off: jax.Array  # (2,) scheduled stance -> swing this step
    touch_down: jax.Array  # (2,) scheduled swing -> stance this step
    x_td_prev: jax.Array  # (2,) virtual-leg x at each foot's last touch-down (before this step)
    x_mid: jax.Array  # (2,) virtual-leg x at the last mid-stride (this step's if it happened)
    base_vel6: jax.Array  # (6,) (v_b, omega_b)
    base_vel6_prev: jax.Array
    ankle_pitch_idx: jax.Array  # (2,) int
    ankle_roll_idx: jax.Array
    hip_roll_idx: jax.Array
    hip_yaw_idx: jax.Array
    effort_weight: jax.Array  # (12,) c_j = (1/effort_j) / sum_k (1/effort_k)
    fall_contacts: jax.Array  # () number of non-foot bodies at the ground
    nominal_height: jax.Array
    dt: jax.Array  # policy step


REWARDS: dict[str, Callable[[RewardContext], jax.Array]] = {}


def term(fn):
    REWARDS[fn.__name__] = fn
    return fn


def _n(x):
    return jnp.linalg.norm(x)


def _moving(c):
    return 1.0 - c.standing


def _lag(c):
    """e = |p_hat - p|: how far the robot trails the moving target (position terms)."""
    return _n(c.p_hat - c.p)


def _velocity_mismatch(c):
    """m = mean over the 3-step history of |v_des,xy - v_xy| (velocity terms)."""
    return jnp.mean(jnp.linalg.norm(c.vdes_hist - c.vmeas_hist, axis=-1))


@term
def position(c):
    """Tracking of the moving target p_hat. REFERENCE.md's position reward is this + `position_log`
    (same weight by default); the log term has its own weight so it can be ablated alone."""
    e = _lag(c)
    return (jnp.exp(-10 * e) - 0.5 * e) * _moving(c)


def _end_log(c):
    """-1.3 log(clip(2 |p_end - p|, 1e-3, 1) + 1e-5): >= 0, 0 beyond 0.5 m, 8.967 at the end point."""
    return -1.3 * jnp.log(jnp.clip(2 * _n(c.p_end - c.p), 1e-3, 1.0) + 1e-5)


@term
def position_log(c):
    """The log term of the position reward: -1.3 log(clip(2 |p_end - p|, 1e-3, 1) + 1e-5), >= 0, grows
    sharply within 0.5 m of the period's end point (pulls the final pose onto it)."""
    return _end_log(c) * _moving(c)


@term
def rest_position(c):
    """Not in the paper (weight 0 by default): position_log's kernel while standing. With
    CommandConfig.hold_move_target, p_end in the stand after a move is that move's end point, so this
    scores the pose the robot comes to rest at, where the protocols measure; without it, p_end is where
    the stand began (a drift penalty)."""
    return _end_log(c) * c.standing


@term
def velocity(c):
    m = _velocity_mismatch(c)
    return jnp.exp(-20 * m) - 0.7 * m


@term
def velocity_coarse(c):
    """Not in the paper (weight 0 by default): a broad kernel exp(-2 m) over velocity's m, so that a
    robot far from the desired velocity (one stepping in place through a 0.22 m/s command with the
    measured 0.1 m/s sway has m ~ 0.25, docs/METHOD.md) still feels a gradient where the paper's
    exp(-20 m) is flat; the optimum (m = 0) is the same."""
    return jnp.exp(-2 * _velocity_mismatch(c))


@term
def position_coarse(c):
    """Not in the paper (weight 0 by default): exp(-2 e), e = |p_hat - p|, the broad counterpart of
    position's exp(-10 e) for lags of tenths of a metre and more; 0 while standing."""
    return jnp.exp(-2 * _lag(c)) * _moving(c)


@term
def heading(c):
    e = jnp.abs(c.th - c.th_hat)
    e_end = jnp.abs(c.th_end - c.th)
    return jnp.exp(-10 * e) - 1.5 * e + 0.5 * jnp.exp(-10 * e_end)


@term
def yaw_rate(c):
    e = jnp.abs(c.w_f - c.omega_z_world)
    return jnp.exp(-20 * e) - 0.5 * e


@term
def stop(c):
    r = (0.5 * (jnp.exp(-20 * _n(c.v_b)) + jnp.exp(-20 * _n(c.omega_b))) + jnp.exp(-10 * _n(c.q_err))
         + 1.5 * jnp.exp(-40 * _n(c.g_b[:2])))
    return c.standing * r


@term
def contact_pattern(c):
    return jnp.mean(jnp.where(c.contact == c.sched, 2.0, -0.3))


@term
def swing_height(c):
    e = c.foot_z - c.z_target
    return jnp.sum((1.0 - c.sched) * (jnp.exp(-80 * jnp.abs(e)) - 20 * e ** 2))


@term
def swing_vz(c):
    e = c.dz_target - c.foot_vz
    return jnp.sum(jnp.exp(-5 * jnp.abs(e)) - 0.1 * e ** 2)


@term
def swing_vxy(c):
    e = jnp.sum(c.foot_vel_b[:, :2] ** 2, axis=-1) * (1.0 - c.contact)
    return jnp.exp(-20 * jnp.sum(e))


@term
def vleg_symmetry(c):
    """Event reward: at a lift-off of foot i, exp(-10 |x_LO,i + x_TD,i|) (the step is symmetric about
    the hip); at a touch-down, 2 exp(-30 |x_mid,i|) + 3 exp(-10 |x_TD,L - x_TD,R|)."""
    lo = c.lift_off * jnp.exp(-10 * jnp.abs(c.vleg_x + c.x_td_prev))
    x_td = jnp.where(c.touch_down > 0, c.vleg_x, c.x_td_prev)  # this step's touch-downs included
    td = c.touch_down * (2 * jnp.exp(-30 * jnp.abs(c.x_mid)) + 3 * jnp.exp(-10 * jnp.abs(x_td[0] - x_td[1])))
    return jnp.sum(lo + td)


@term
def vleg_progress(c):
    swing = 1.0 - c.sched
    first_half = c.h < 0.5
    bad = jnp.where(first_half, c.vleg_x > 0, c.vleg_x < 0)
    return -jnp.sum(swing * bad)


@term
def foot_flat(c):
    pts = jnp.array([[0.5, 0, 0], [-0.5, 0, 0], [0, 0.5, 0], [0, -0.5, 0]])
    z = jnp.einsum("fj,pj->fp", c.foot_R[:, 2, :], pts)  # world z of each rotated point
    e = jnp.linalg.norm(z, axis=-1)
    return jnp.sum((jnp.exp(-50 * e) - 5 * e ** 2) * jnp.where(c.contact > 0, 0.3, 1.5))


@term
def foot_slip(c):
    v = jnp.concatenate([c.foot_vel, c.foot_angvel], axis=-1)
    return jnp.sum(c.contact * jnp.sqrt(jnp.linalg.norm(v, axis=-1)))


@term
def contact_force(c):
    return jnp.sum(jnp.clip(jnp.linalg.norm(c.foot_force, axis=-1) - 900.0, 0.0, 2000.0))


@term
def touchdown_speed(c):
    rising = c.contact * (1.0 - c.contact_prev)
    return jnp.sum(rising * jnp.linalg.norm(c.foot_vel_prev, axis=-1))


@term
def upright(c):
    return 0.5 * (jnp.exp(-30 * (jnp.abs(c.roll) + jnp.abs(c.pitch))) + jnp.exp(-40 * _n(c.g_b[:2])))


@term
def flat_base(c):
    return jnp.sum(c.g_b[:2] ** 2)


@term
def base_rate(c):
    return c.v_b[2] ** 2 + jnp.sum((-jnp.stack([c.roll, c.pitch]) - c.omega_b[:2]) ** 2)


@term
def base_height(c):
    e = c.height - c.nominal_height
    return jnp.exp(-20 * jnp.abs(e)) - 15 * e ** 2


@term
def base_acc(c):
    return jnp.exp(-6 * _n(c.base_vel6 - c.base_vel6_prev))


@term
def hip_default(c):
    dev = (_n(c.q_err[jnp.array([c.hip_roll_idx[0], c.hip_yaw_idx[0]])])
           + _n(c.q_err[jnp.array([c.hip_roll_idx[1], c.hip_yaw_idx[1]])]))
    return jnp.exp(-100 * jnp.clip(dev - 0.1 - 0.2 * jnp.tanh(10 * jnp.abs(c.w_f)), 0.0, 50.0))


@term
def action_rate(c):
    return (jnp.sum((c.action - c.action_prev) ** 2)
            + 0.1 * jnp.sum((c.action - 2 * c.action_prev + c.action_prev2) ** 2))


@term
def action_size(c):
    return 0.05 * jnp.sum(jnp.abs(c.action))


@term
def action_filter(c):
    return 10.0 * jnp.sum((c.q_cmd - c.q_used) ** 2)


@term
def ankle_torque(c):
    t = jnp.abs(c.tau)
    r = jnp.sum(jnp.maximum(t[c.ankle_pitch_idx] - 50.0, 0.0)) + jnp.sum(jnp.maximum(t[c.ankle_roll_idx] - 40.0, 0.0))
    return r * _moving(c)


@term
def torque(c):
    return jnp.sum(c.tau ** 2)


@term
def joint_speed(c):
    return jnp.sum(c.dq ** 2)


@term
def joint_power(c):
    return jnp.sum((c.dq * c.tau) ** 2)


@term
def joint_acc(c):
    return jnp.sum(c.effort_weight * ((c.dq_prev - c.dq) / c.dt) ** 2)


@term
def base_collision(c):
    return c.fall_contacts


def compute(ctx: RewardContext, weights: dict, dt) -> tuple[jax.Array, dict]:
    """(total, per-term weighted values). Total = max(dt * sum_i w_i r_i, 0)."""
    missing = set(REWARDS) - set(weights)
    if missing:
        raise KeyError(f"reward weights lack terms {sorted(missing)}")
    terms = {k: dt * weights[k] * fn(ctx) for k, fn in REWARDS.items()}
    total = jnp.maximum(sum(terms.values()), 0.0)
    return total, terms
