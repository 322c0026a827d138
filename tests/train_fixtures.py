"""Training runs shared by test_ppo / test_checkpoint / test_export (each built once per session).

`toy_*`: the point-mass ToyEnv (compiles in seconds). `smoke_*`: the real P2PEnv with
experiments/configs/smoke.gin (one MJX compile, reused by every smoke run through the per-env jit
cache in p2p_mjx.ppo).
"""
from __future__ import annotations

import functools
import pathlib
import tempfile

from p2p_mjx.config import EnvConfig, PPOConfig, load_gin

ROOT = pathlib.Path(__file__).resolve().parent.parent
SMOKE_GIN = ROOT / "experiments" / "configs" / "smoke.gin"
TOY_CFG = PPOConfig(num_envs=32, unroll_length=16, num_minibatches=4, num_epochs=4, policy_hidden=(32, 32),
                    value_hidden=(32, 32), learning_rate=1e-3, checkpoint_every=4, log_every=1, num_updates=8)


@functools.lru_cache(maxsize=None)
def toy_env():
    from toy_env import ToyEnv
    return ToyEnv()


def tmpdir(name: str) -> pathlib.Path:
    return pathlib.Path(tempfile.mkdtemp(prefix=f"p2p_{name}_"))


@functools.lru_cache(maxsize=None)
def smoke_cfgs() -> tuple[EnvConfig, PPOConfig]:
    return load_gin([SMOKE_GIN])


@functools.lru_cache(maxsize=None)
def smoke_env():
    from p2p_mjx.train import make_env
    return make_env(smoke_cfgs()[0])
