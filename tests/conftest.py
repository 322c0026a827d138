"""Shared test setup: CPU JAX with a persistent compilation cache, and session-wide compiled envs.

MJX compiles take ~30 s each on CPU, so the env variants and their jitted reset/step are built once
per test session here and shared by every file (`env_default`, `env_det`); under pytest-xdist
(`.ci/run`: two workers, whole files per worker) once per worker, the persistent cache shared.
"""
from __future__ import annotations

import os
import pathlib

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402

_CACHE = pathlib.Path(__file__).resolve().parent.parent / ".jax_cache"  # git-ignored (/.jax_cache/)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

from p2p_mjx.config import EnvConfig, NoiseConfig, RandomizationConfig  # noqa: E402
from p2p_mjx.env import P2PEnv  # noqa: E402

N_ROBOTS = 8


class Compiled:
    """An env with vmapped+jitted reset/step/auto_reset (weights are a traced, unbatched pytree)."""

    def __init__(self, cfg: EnvConfig):
        self.env = P2PEnv(cfg)
        self.weights = self.env.default_weights()
        self.reset = jax.jit(jax.vmap(self.env.reset))
        self.step = jax.jit(jax.vmap(self.env.step, in_axes=(0, 0, None)))
        self.auto_reset = jax.jit(jax.vmap(self.env.auto_reset))

    def keys(self, seed=0, n=N_ROBOTS):
        return jax.random.split(jax.random.PRNGKey(seed), n)

    def zeros(self, n=N_ROBOTS):
        return jnp.zeros((n, self.env.action_size))


@pytest.fixture(scope="session")
def env_default():
    """REFERENCE.md stage-1 defaults: randomization and noise on."""
    return Compiled(EnvConfig())


@pytest.fixture(scope="session")
def env_det():
    """Randomization and noise off (deterministic) and a 0.05 s episode (5 policy steps)."""
    return Compiled(EnvConfig(episode_length_s=0.05, noise=NoiseConfig(enabled=False),
                              randomization=RandomizationConfig(enabled=False)))
