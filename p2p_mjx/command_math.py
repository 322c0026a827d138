"""The command math of REFERENCE.md §2 and §4 that both sides run, written against an array namespace
`xp` (numpy or jax.numpy) and importing neither JAX nor Flax, so the deploy controller (numpy +
mujoco only) calls the very functions the MJX env calls. `p2p_mjx.commands` re-exports them with
`xp=jax.numpy` as the default; the JAX-only parts (CommandState, sampler, shift/advance) stay there.
"""
from __future__ import annotations

import numpy as np

from p2p_mjx.config import CommandConfig
from p2p_mjx.geometry import rot_z


def steps_of(T, dt) -> int:
    """Steps of a period of T seconds (>= 1): the integer clock's length, as commands.steps_of."""
    return max(int(np.round(T / dt)), 1)


def gait_steps(cfg: CommandConfig, dt: float) -> int:
    return int(round(cfg.gait_period / dt))


def is_standing(xi, cfg: CommandConfig, xp=np):
    return xp.linalg.norm(xi, axis=-1) < cfg.standing_threshold


def world_displacement(xi0, start_yaw, cfg: CommandConfig, xp=np):
    """(d_w (2,), th0): the period's displacement in the world frame and its turn, both 0 while
    standing; p_end = start_xy + d_w and th_end = start_yaw + th0."""
    moving = 1.0 - xp.asarray(is_standing(xi0, cfg, xp), dtype=xp.float32)
    d_w = (rot_z(start_yaw, xp) @ xp.stack([xi0[0], xi0[1], 0.0 * xi0[0]]))[:2] * moving
    return d_w, xi0[2] * moving


def processed_targets(xi0, T0, phi, start_xy, start_yaw, xy, yaw, v_f, w_f, cfg: CommandConfig, dt: float,
                      xp=np):
    """§4 targets. Returns (p_hat, p_end, th_hat, th_end, v_des, w_des, v_f_new, w_f_new, standing).

    The moving targets look one step ahead (phi + dphi, dphi = dt / T0): they are where the robot
    should be after the action taken on this observation.
    """
    standing = is_standing(xi0, cfg, xp)
    moving = 1.0 - xp.asarray(standing, dtype=xp.float32)
    d_w, th0 = world_displacement(xi0, start_yaw, cfg, xp)
    ph = phi + dt / T0
    p_hat = start_xy + d_w * ph
    p_end = start_xy + d_w
    th_hat = start_yaw + th0 * ph
    th_end = start_yaw + th0
    c = cfg.pos_correction_clip
    to_end = cfg.correction_target != "moving"  # static choices: no trace-time branch on data
    pace_xy, pace_yaw = 1.0, 1.0
    if cfg.correction_target == "end_no_overrun":
        # the pace term only while the robot is behind the schedule: scaled by the share of the path
        # (of the turn) still to go over the share of the period still to go, clipped to [0, 1], so an
        # early arrival is asked to stop at the end target instead of walking on past it at the pace
        left = xp.maximum(1.0 - ph, 1e-6)
        path = xp.sum((p_end - xy) * d_w, axis=-1) / xp.maximum(xp.sum(d_w * d_w, axis=-1), 1e-12)
        turn = (th_end - yaw) * th0 / xp.maximum(th0 * th0, 1e-12)
        pace_xy, pace_yaw = xp.clip(path / left, 0.0, 1.0), xp.clip(turn / left, 0.0, 1.0)
    if cfg.correction_target == "time_to_go":
        # the pace plus the lag behind the schedule's point now (phi, not the one-step-ahead p_hat)
        # over the time left, this step included: (p_end - p) / t_left, the rate that lands on the end
        # target at the period's end, while t_left is above the floor; the floor bounds the gain in
        # the last steps, and on the schedule it stays the pace to the end. Per axis anything from a
        # stop to the pace, and at most the other forms' clip beyond that
        rem = xp.maximum(T0 * (1.0 - phi), cfg.time_to_go_floor)
        pace = d_w / T0
        lag_xy, lag_yaw = start_xy + d_w * phi - xy, start_yaw + th0 * phi - yaw
        v_des = xp.clip(pace + lag_xy / rem, xp.minimum(pace, 0.0) - c, xp.maximum(pace, 0.0) + c) * moving
        w_des = xp.clip(th0 / T0 + lag_yaw / rem, -cfg.yaw_rate_clip, cfg.yaw_rate_clip) * moving
    else:
        v_des = (pace_xy * d_w / T0 + xp.clip((p_end if to_end else p_hat) - xy, -c, c)) * moving
        w_des = xp.clip(pace_yaw * th0 / T0 + cfg.yaw_correction_gain * ((th_end if to_end else th_hat) - yaw),
                        -cfg.yaw_rate_clip, cfg.yaw_rate_clip) * moving
    a = cfg.target_lowpass
    v_f_new = a * v_f + (1 - a) * v_des
    w_f_new = a * w_f + (1 - a) * w_des
    return p_hat, p_end, th_hat, th_end, v_des, w_des, v_f_new, w_f_new, standing


def command_obs(phi, phi_g, xi0, xi1, T0, T1, cfg: CommandConfig, xp=np):
    """u = [sin 2pi phi, cos 2pi phi, sin 2pi phi_g, cos 2pi phi_g, s xi0, s xi1] (10,); with
    cfg.observed_command "rate", xi0 and xi1 are scaled by rate_obs_period / T0 and / T1 (each over
    its own period; durations are >= one gait period, so never 0)."""
    s = xp.asarray(cfg.obs_scale, dtype=xp.float32)
    two_pi = 2 * np.pi
    clk = xp.stack([xp.sin(two_pi * phi), xp.cos(two_pi * phi), xp.sin(two_pi * phi_g), xp.cos(two_pi * phi_g)])
    if cfg.observed_command == "rate":  # a static choice: the default traces as before
        xi0 = xp.asarray(xi0) * (cfg.rate_obs_period / xp.asarray(T0))
        xi1 = xp.asarray(xi1) * (cfg.rate_obs_period / xp.asarray(T1))
    return xp.concatenate([clk, s * xi0, s * xi1]).astype(xp.float32)
