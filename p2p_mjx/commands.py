"""Displacement commands (REFERENCE.md §2, §4): the sampler, the clocks and the processed targets.

Clocks are integer step counters, so the command shift happens exactly when tau = k_timer / N reaches 1
(N = T_c / dt steps) instead of whenever accumulated float increments cross 1. phi, phi_g and tau are
derived from them. The target math (`processed_targets`) is written against an array namespace so the
deploy controller runs the same equations in numpy: the array-namespace parts live in
`command_math` (no JAX import) and are re-exported here with jax.numpy as the default.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from p2p_mjx import command_math
from p2p_mjx.config import CommandConfig


@struct.dataclass
class CommandState:
    xi0: jax.Array  # (3,) current displacement (px, py, th) in the body frame at the period start
    xi1: jax.Array  # (3,) next displacement
    T0: jax.Array  # () current period duration, s
    T1: jax.Array  # () next period duration
    k_timer: jax.Array  # () int32 steps since the period began (always counts)
    k_move: jax.Array  # () int32 steps the movement clock ran (frozen while standing)
    start_xy: jax.Array  # (2,) world base position at the period start
    start_yaw: jax.Array  # () unwrapped base yaw at the period start
    first_leg: jax.Array  # () bool: py0 <= -0.01 -> the right leg swings first
    v_f: jax.Array  # (2,) low-passed desired world velocity
    w_f: jax.Array  # () low-passed desired yaw rate
    vdes_hist: jax.Array  # (3, 2) last 3 v_f, newest first
    vmeas_hist: jax.Array  # (3, 2) last 3 measured world base xy velocities, newest first
    # Scripted commands (evaluation): when `scripted`, each shift takes the next (xi, T) from the
    # script instead of the sampler; past its end the robot stands for one gait period at a time.
    script_xi: jax.Array  # (K, 3)
    script_T: jax.Array  # (K,)
    script_idx: jax.Array  # () int32 next script entry to load into xi1
    scripted: jax.Array  # () bool


@struct.dataclass
class Targets:
    """Processed ("hat") quantities of §4 for the current step; rewards compare the robot to them."""
    standing: jax.Array  # () bool
    p_hat: jax.Array  # (2,)
    p_end: jax.Array  # (2,)
    th_hat: jax.Array  # ()
    th_end: jax.Array  # ()
    v_des: jax.Array  # (2,) before the low-pass
    w_des: jax.Array  # ()


def steps_of(T, dt):
    return jnp.maximum(jnp.round(T / dt), 1.0).astype(jnp.int32)


def clocks(cmd: CommandState, cfg: CommandConfig, dt: float):
    """(phi, phi_g, tau) of the current step."""
    n = steps_of(cmd.T0, dt)
    ng = int(round(cfg.gait_period / dt))
    phi = cmd.k_move / n
    phi_g = jnp.mod(cmd.k_move, ng) / ng
    tau = cmd.k_timer / n
    return phi.astype(jnp.float32), phi_g.astype(jnp.float32), tau.astype(jnp.float32)


def is_standing(xi, cfg: CommandConfig, xp=jnp):
    return command_math.is_standing(xi, cfg, xp)


def sample_command(key, cfg: CommandConfig, standing_prob: float | None = None):
    """One (xi, T): velocities uniform in their ranges, T uniform then rounded to a multiple of T_g,
    displacement = velocity * T; zeroed (a standing period) with probability standing_prob (default:
    cfg's). With cfg.edge_fraction > 0 that share of the velocity triples is drawn from the arcsine
    distribution over the ranges instead (at 0 the draws, keys included, are the uniform sampler's)."""
    kv, kt, ks = jax.random.split(key, 3)
    lo = jnp.array([cfg.vx_range[0], cfg.vy_range[0], cfg.wz_range[0]])
    hi = jnp.array([cfg.vx_range[1], cfg.vy_range[1], cfg.wz_range[1]])
    if cfg.edge_fraction > 0:  # a static choice: the default keeps its key stream
        kv, ke, kb = jax.random.split(kv, 3)
        u = jnp.where(jax.random.uniform(ke) < cfg.edge_fraction, jax.random.beta(kb, 0.5, 0.5, (3,)),
                      jax.random.uniform(kv, (3,)))
        vel = lo + u * (hi - lo)
    else:
        vel = jax.random.uniform(kv, (3,), minval=lo, maxval=hi)
    t = jax.random.uniform(kt, (), minval=cfg.duration_range[0], maxval=cfg.duration_range[1])
    T = jnp.maximum(jnp.round(t / cfg.gait_period), 1.0) * cfg.gait_period
    stand = jax.random.uniform(ks) < (cfg.standing_prob if standing_prob is None else standing_prob)
    return jnp.where(stand, 0.0, vel * T), T


def _next_command(cmd: CommandState, key, cfg: CommandConfig):
    xi_s, T_s = sample_command(key, cfg)
    k = cmd.script_xi.shape[0]
    in_script = cmd.script_idx < k
    i = jnp.minimum(cmd.script_idx, k - 1)
    xi_q = jnp.where(in_script, cmd.script_xi[i], 0.0)
    T_q = jnp.where(in_script, cmd.script_T[i], cfg.gait_period)
    xi = jnp.where(cmd.scripted, xi_q, xi_s)
    T = jnp.where(cmd.scripted, T_q, T_s)
    return xi, T, cmd.script_idx + cmd.scripted.astype(jnp.int32)


def shift(cmd: CommandState, key, xy, yaw, cfg: CommandConfig) -> CommandState:
    """Period end: xi0 <- xi1, T0 <- T1, a new xi1/T1; clocks to 0; the start pose is the current pose
    (with cfg.hold_move_target, a standing period's start pose is the ending period's end pose)."""
    xi, T, idx = _next_command(cmd, key, cfg)
    if cfg.hold_move_target:  # static: the published method's code path is unchanged when off
        d_w, th0 = command_math.world_displacement(cmd.xi0, cmd.start_yaw, cfg, jnp)  # p_end, th_end of §4
        stand_next = is_standing(cmd.xi1, cfg)
        xy = jnp.where(stand_next, cmd.start_xy + d_w, xy)
        yaw = jnp.where(stand_next, cmd.start_yaw + th0, yaw)
    return cmd.replace(xi0=cmd.xi1, T0=cmd.T1, xi1=xi, T1=T, script_idx=idx,
                       k_timer=jnp.zeros_like(cmd.k_timer), k_move=jnp.zeros_like(cmd.k_move),
                       start_xy=xy, start_yaw=yaw, first_leg=cmd.xi1[1] <= cfg.first_leg_threshold)


def advance(cmd: CommandState, key, xy, yaw, cfg: CommandConfig, dt: float) -> tuple[CommandState, jax.Array]:
    """One policy step of the clocks; shifts the command when the timer reaches 1. Returns (cmd, shifted)."""
    standing = is_standing(cmd.xi0, cfg)
    cmd = cmd.replace(k_timer=cmd.k_timer + 1, k_move=cmd.k_move + jnp.where(standing, 0, 1).astype(jnp.int32))
    done = cmd.k_timer >= steps_of(cmd.T0, dt)
    shifted = shift(cmd, key, xy, yaw, cfg)
    return jax.tree.map(lambda a, b: jnp.where(done, a, b), shifted, cmd), done


def initial_command(key, xy, yaw, cfg: CommandConfig, script_len: int = 1) -> CommandState:
    """A reset starts a new period exactly as a period end does, from a standing current period (or, with
    cfg.reset_moving, a sampled moving one)."""
    k1, k2 = jax.random.split(key)
    xi1, T1 = sample_command(k1, cfg)
    xi0, T0 = sample_command(k2, cfg, standing_prob=0.0)
    if not cfg.reset_moving:
        xi0 = jnp.zeros(3)
    z2 = jnp.zeros(2)
    return CommandState(
        xi0=xi0, xi1=xi1, T0=T0, T1=T1, k_timer=jnp.int32(0), k_move=jnp.int32(0),
        start_xy=xy, start_yaw=yaw, first_leg=xi0[1] <= cfg.first_leg_threshold, v_f=z2, w_f=jnp.float32(0.0),
        vdes_hist=jnp.zeros((3, 2)), vmeas_hist=jnp.zeros((3, 2)),
        script_xi=jnp.zeros((script_len, 3)), script_T=jnp.full((script_len,), cfg.gait_period, jnp.float32),
        script_idx=jnp.int32(0), scripted=jnp.bool_(False))


def processed_targets(xi0, T0, phi, start_xy, start_yaw, xy, yaw, v_f, w_f, cfg: CommandConfig, dt: float,
                      xp=jnp):
    """§4 targets (see command_math.processed_targets, JAX-free so numpy code can call it too)."""
    return command_math.processed_targets(xi0, T0, phi, start_xy, start_yaw, xy, yaw, v_f, w_f, cfg, dt, xp)


def command_obs(phi, phi_g, xi0, xi1, T0, T1, cfg: CommandConfig, xp=jnp):
    """u (10,) (see command_math.command_obs)."""
    return command_math.command_obs(phi, phi_g, xi0, xi1, T0, T1, cfg, xp)
