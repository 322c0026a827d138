"""Shared test setup: CPU JAX with a persistent compilation cache, session-wide compiled envs, and
the grouping of test files onto pytest-xdist workers.

MJX compiles take ~30 s each on CPU, so the env variants and their jitted reset/step are built once
per test session here and shared by every file (`env_default`, `env_det`); under pytest-xdist
(`.ci/run`: two workers, `--dist loadgroup`) once per worker, the persistent cache shared.
"""
from __future__ import annotations

import os
import pathlib

_CACHE = pathlib.Path(__file__).resolve().parent.parent / ".jax_cache"  # git-ignored (/.jax_cache/)
# Set in the environment, so that the subprocesses of tests (multi-process and multi-device runs, an
# interrupted save, notebook kernels) inherit the CPU platform and the persistent cache too.
for _k, _v in {"JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": str(_CACHE),
               "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}.items():
    os.environ.setdefault(_k, _v)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402

# jax reads these variables when first imported; set them again in case something imported it before
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
jax.config.update("jax_persistent_cache_min_entry_size_bytes", int(os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"]))

from p2p_mjx.config import CommandConfig, EnvConfig, NoiseConfig, RandomizationConfig  # noqa: E402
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


@pytest.fixture(scope="session")
def env_det_rate():
    """env_det with CommandConfig.observed_command "rate"."""
    return Compiled(EnvConfig(episode_length_s=0.05, noise=NoiseConfig(enabled=False),
                              randomization=RandomizationConfig(enabled=False),
                              commands=CommandConfig(observed_command="rate")))


# `--dist loadgroup` keeps each group of tests on one worker. Every file is a group of its own (whole
# files per worker, so module fixtures are built once), except the files that train smoke.gin on the real
# env (train_fixtures.smoke_env): they share its ~2-minute compiled training step through the per-env
# jit cache, which only helps within one process. On two workers they compiled it twice, concurrently.
SHARED_PROGRAM_GROUPS = {"smoke_training": ("test_checkpoint.py", "test_export.py", "test_ppo.py", "test_sweep.py")}


def pytest_collection_modifyitems(config, items):
    by_file = {f: g for g, files in SHARED_PROGRAM_GROUPS.items() for f in files}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(by_file.get(item.path.name, item.path.name)))
