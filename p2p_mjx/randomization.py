"""Per-robot domain randomization (REFERENCE.md §8), sampled at every reset and carried in the state.

Model parameters (masses, inertias, COM offset, joint friction, ground friction) are stored as full
per-robot copies of the few mjx.Model fields they touch; `apply` swaps them into the shared model
inside the step, so under `jax.vmap` each robot simulates its own model — the same effect as
vmapping over an `mjx.Model` with per-field in_axes, without a second pytree to thread around.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from p2p_mjx.config import RandomizationConfig


@struct.dataclass
class RobotParams:
    kp_scale: jax.Array  # (12,)
    kd_scale: jax.Array  # (12,)
    pd_delay: jax.Array  # () int32 physics steps
    base_mass: jax.Array  # () kg (after randomization)
    com_offset: jax.Array  # (3,)
    ground_friction: jax.Array  # ()
    body_mass: jax.Array  # (nbody,)
    body_inertia: jax.Array  # (nbody, 3)
    body_ipos: jax.Array  # (nbody, 3)
    dof_frictionloss: jax.Array  # (nv,)
    geom_friction: jax.Array  # (ngeom, 3)


def _u(key, shape, lo_hi):
    return jax.random.uniform(key, shape, minval=lo_hi[0], maxval=lo_hi[1])


def _friction(key, shape, cfg: RandomizationConfig):
    """Ground friction draws of `shape`: U[ground_friction], each replaced with probability
    cfg.low_friction_fraction by a U[low_friction] draw (none when the share is 0: the same keys give
    the same values as without the option)."""
    mu = _u(key, shape, cfg.ground_friction)
    if cfg.low_friction_fraction == 0.0:
        return mu
    k_use, k_low = jax.random.split(jax.random.fold_in(key, 1))
    use = jax.random.uniform(k_use, shape) < cfg.low_friction_fraction
    return jnp.where(use, _u(k_low, shape, cfg.low_friction), mu)


def sample(key, mx, cfg: RandomizationConfig, base_body: int, foot_geoms, floor_geom: int,
           njoints: int = 12) -> RobotParams:
    """Draw one robot's parameters; with cfg.enabled False, the nominal ones (deterministic)."""
    nbody = mx.body_mass.shape[0]
    if not cfg.enabled:
        return RobotParams(
            kp_scale=jnp.ones(njoints), kd_scale=jnp.ones(njoints), pd_delay=jnp.int32(0),
            base_mass=mx.body_mass[base_body], com_offset=jnp.zeros(3),
            ground_friction=mx.geom_friction[floor_geom, 0],
            body_mass=mx.body_mass, body_inertia=mx.body_inertia, body_ipos=mx.body_ipos,
            dof_frictionloss=mx.dof_frictionloss, geom_friction=mx.geom_friction)
    k = jax.random.split(key, 8)
    link = _u(k[0], (nbody,), cfg.link_mass_scale)
    mass = mx.body_mass * link
    inertia = mx.body_inertia * link[:, None]  # same shape, scaled density
    add = _u(k[1], (), cfg.base_mass_add)
    mass = mass.at[base_body].add(add)
    inertia = inertia.at[base_body].multiply((mass[base_body]) / (mass[base_body] - add))
    com = jax.random.uniform(k[2], (3,), minval=-cfg.base_com_offset, maxval=cfg.base_com_offset)
    ipos = mx.body_ipos.at[base_body].add(com)
    fl = mx.dof_frictionloss.at[6:].multiply(_u(k[3], (njoints,), cfg.joint_friction_scale))
    feet = jnp.asarray(foot_geoms)
    if cfg.friction_per_foot:
        mu_feet = _friction(k[4], feet.shape, cfg)
        # MuJoCo combines two geoms' friction by max: a floor at the lowest value a foot can draw lets
        # each foot's own value act; the critic's one friction value is the feet's mean
        floor = min(cfg.ground_friction[0], cfg.low_friction[0]) if cfg.low_friction_fraction \
            else cfg.ground_friction[0]
        gf = mx.geom_friction.at[feet, 0].set(mu_feet).at[floor_geom, 0].set(floor)
        mu = mu_feet.mean()
    else:
        mu = _friction(k[4], (), cfg)
        # MuJoCo combines two geoms' friction by max: set floor and feet alike so `mu` is what acts
        gf = mx.geom_friction.at[feet, 0].set(mu).at[floor_geom, 0].set(mu)
    return RobotParams(
        kp_scale=_u(k[5], (njoints,), cfg.kp_scale), kd_scale=_u(k[6], (njoints,), cfg.kd_scale),
        pd_delay=jax.random.randint(k[7], (), 0, cfg.pd_delay_max + 1),
        base_mass=mass[base_body], com_offset=com, ground_friction=mu,
        body_mass=mass, body_inertia=inertia, body_ipos=ipos, dof_frictionloss=fl, geom_friction=gf)


def apply(mx, p: RobotParams):
    """The shared model with this robot's parameters swapped in."""
    return mx.replace(body_mass=p.body_mass, body_inertia=p.body_inertia, body_ipos=p.body_ipos,
                      dof_frictionloss=p.dof_frictionloss, geom_friction=p.geom_friction)
