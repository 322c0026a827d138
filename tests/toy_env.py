"""A tiny point-mass task with P2PEnv's exact contract, so the trainer is testable in seconds.

A 2-D point mass must reach a random target; the first two action entries push it, the other ten
only cost effort. Observations are a dict like the real env's ("state" for the actor, a larger
"privileged_state" for the critic). Episodes end at time-out (truncation) or when the mass leaves
the arena (a "fall").
"""
from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

ACTION_SIZE = 12
STATE_DIM, PRIV_DIM = 16, 20


@flax.struct.dataclass
class ToyState:
    pos: jax.Array
    vel: jax.Array
    target: jax.Array
    t: jax.Array
    key: jax.Array
    obs: dict
    reward: jax.Array
    done: jax.Array
    metrics: dict
    info: dict


class ToyEnv:
    action_size = ACTION_SIZE
    observation_size = {"state": STATE_DIM, "privileged_state": PRIV_DIM}

    def __init__(self, episode_steps: int = 50, dt: float = 0.1, arena: float = 3.0):
        self.episode_steps, self.dt, self.arena = episode_steps, dt, arena

    def default_weights(self):
        return {"position": jnp.float32(1.0), "effort": jnp.float32(-0.01)}

    def _obs(self, pos, vel, target):
        d = target - pos
        state = jnp.concatenate([d, vel, jnp.zeros(STATE_DIM - 4)])
        priv = jnp.concatenate([d, vel, pos, target, jnp.zeros(PRIV_DIM - 8)])
        return {"state": state, "privileged_state": priv}

    def reset(self, key):
        key, k1, k2 = jax.random.split(key, 3)
        pos = jax.random.uniform(k1, (2,), minval=-1.0, maxval=1.0)
        target = jax.random.uniform(k2, (2,), minval=-1.0, maxval=1.0)
        vel = jnp.zeros(2)
        z = jnp.float32(0.0)
        metrics = {"reward/position": z, "reward/effort": z, "err/position": jnp.linalg.norm(target - pos),
                   "err/heading": z}
        return ToyState(pos, vel, target, jnp.int32(0), key, self._obs(pos, vel, target), z, z, metrics,
                        {"truncation": z})

    def step(self, s: ToyState, action, w):
        a = jnp.clip(action, -3.0, 3.0)
        vel = 0.8 * s.vel + self.dt * a[:2]
        pos = s.pos + self.dt * vel
        err = jnp.linalg.norm(s.target - pos)
        terms = {"position": jnp.exp(-2.0 * err), "effort": jnp.sum(jnp.square(a))}
        weighted = {k: w[k] * v for k, v in terms.items()}
        t = s.t + 1
        fell = jnp.any(jnp.abs(pos) > self.arena)
        timeout = t >= self.episode_steps
        done = jnp.float32(fell | timeout)
        metrics = {**{f"reward/{k}": v for k, v in weighted.items()}, "err/position": err,
                   "err/heading": jnp.float32(0.0)}
        return s.replace(pos=pos, vel=vel, t=t, obs=self._obs(pos, vel, s.target),
                         reward=sum(weighted.values()), done=done, metrics=metrics,
                         info={"truncation": jnp.float32(timeout & ~fell)})

    def random_episode_start(self, s: ToyState, key):
        return s.replace(t=jax.random.randint(key, (), 0, self.episode_steps, dtype=s.t.dtype))

    def auto_reset(self, s: ToyState):
        fresh = self.reset(jax.random.fold_in(s.key, 1))
        return jax.tree.map(lambda a, b: jnp.where(s.done > 0, a, b), fresh, s)
