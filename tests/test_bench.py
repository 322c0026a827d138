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
    mj_model = types.SimpleNamespace(opt=types.SimpleNamespace(iterations=2, ls_iterations=5, cone=1))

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
        assert (r["iterations"], r["ls_iterations"], r["cone"]) == (2, 5, "elliptic")
        assert r["fell_fraction"] == 0.0 and r["compile_s"] >= 0


def test_bench_rejects_non_positive_sizes():
    from p2p_mjx.errors import UserError
    args = types.SimpleNamespace(what="env", gin=[], gin_param=[], num_envs=[8, 0], steps=2, out=None, stds=[])
    with pytest.raises(UserError, match="--num-envs"):
        bench.run(args)


def test_bench_sweep_times_one_program_and_sequential_runs(tmp_path):
    """Both trainings run K variants to the same update and leave one run directory per variant."""
    from p2p_mjx.config import EnvConfig
    from train_fixtures import TOY_CFG
    ws = [{"position": 1.0, "effort": -0.01}, {"position": 2.0, "effort": -0.01}]
    r = bench.bench_sweep(EnvConfig(), TOY_CFG, ["a", "b"], ws, [0, 1], 2, tmp_path, env=ToyEnv())
    assert r["K"] == 2 and r["variants"] == ["a", "b"] and r["num_updates"] == 2
    assert r["one_program_s"] > 0 and r["sequential_s"] > 0 and len(r["sequential_first_update_s"]) == 2
    assert r["speedup"] == pytest.approx(r["sequential_s"] / r["one_program_s"], rel=0.05)
    # steady rates: update 2 over update 1, all K variants in one program, one variant per sequential run
    assert r["one_program_steady_steps_per_s"] > 0 and len(r["sequential_steady_steps_per_s"]) == 2
    assert all(x > 0 for x in r["sequential_steady_steps_per_s"])
    for part in ("one_program", "sequential"):
        for name in ("a", "b"):
            rows = (tmp_path / part / name / "metrics.csv").read_text().splitlines()
            assert rows[-1].split(",")[0] == "2", (part, name)  # trained to update 2


def test_bench_sweep_rate_is_none_where_nothing_was_measured():
    assert bench._rate(float("nan")) is None and bench._rate(1234.6) == 1235


def test_bench_sweep_needs_a_vary():
    from p2p_mjx.errors import UserError
    args = types.SimpleNamespace(what="sweep", gin=[], gin_param=[], vary=[], num_updates=2, run_dir=None, out=None)
    with pytest.raises(UserError, match="--vary"):
        bench.run(args)
