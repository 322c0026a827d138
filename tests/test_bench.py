"""`p2p-mjx bench env`: rows per size, streamed one at a time, physics = substeps x policy steps."""
from __future__ import annotations

import types

import jax.numpy as jnp
import pytest

from p2p_mjx import bench
from toy_env import ToyEnv


class _BenchToy(ToyEnv):
    """The toy task plus the three things the benchmark reads from a P2PEnv."""
    cfg = types.SimpleNamespace(substeps=5)
    mj_model = types.SimpleNamespace(opt=types.SimpleNamespace(iterations=2, ls_iterations=5))

    def step(self, s, action, w):
        s = super().step(s, action, w)
        return s.replace(info={**s.info, "fell": jnp.float32(0.0)})

    def reset(self, key):
        s = super().reset(key)
        return s.replace(info={**s.info, "fell": jnp.float32(0.0)})


def test_bench_env_streams_one_row_per_size():
    rows = bench.bench_env([3, 5], steps=4, env=_BenchToy())
    first = next(rows)  # measured before the second size is compiled
    assert first["num_envs"] == 3
    rest = list(rows)
    assert [r["num_envs"] for r in rest] == [5]
    for r in (first, *rest):
        assert r["policy_steps_per_s"] > 0
        assert abs(r["physics_steps_per_s"] - 5 * r["policy_steps_per_s"]) <= 5  # both rounded
        assert (r["iterations"], r["ls_iterations"]) == (2, 5)
        assert r["fell_fraction"] == 0.0 and r["compile_s"] >= 0


def test_bench_rejects_non_positive_sizes():
    from p2p_mjx.errors import UserError
    args = types.SimpleNamespace(what="env", gin=[], gin_param=[], num_envs=[8, 0], steps=2, out=None, stds=[])
    with pytest.raises(UserError, match="--num-envs"):
        bench.run(args)
