"""Checkpoints: bit-for-bit resume, atomic saves, keep-2, max_minutes, init_from, bad inputs."""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from p2p_mjx import cli, ppo
from p2p_mjx.checkpoint import Checkpointer, load_config
from p2p_mjx.cli import UserError
from p2p_mjx.config import EnvConfig
from p2p_mjx.train import train
from train_fixtures import ROOT, SMOKE_GIN, TOY_CFG, smoke_cfgs, smoke_env, tmpdir, toy_env

Q = dict(progress=False, tensorboard=False)


def _max_diff(a, b):
    d = jax.tree.map(lambda x, y: float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64)))), a, b)
    return max(jax.tree.leaves(d))


def _resume_equivalence(env, env_cfg, ppo_cfg, k):
    a = train(tmpdir("one_go"), env_cfg, ppo_cfg, num_updates=k, env=env, return_state=True, **Q)
    run = tmpdir("halves")
    train(run, env_cfg, ppo_cfg, num_updates=k // 2, env=env, **Q)
    b = train(run, resume=True, num_updates=k, env=env, return_state=True, **Q)
    assert a.update == b.update == k
    return a, b


def test_toy_resume_is_bit_for_bit():
    a, b = _resume_equivalence(toy_env(), EnvConfig(), TOY_CFG, 8)
    assert _max_diff(a.state.params, b.state.params) == 0.0
    assert _max_diff(a.state.opt_state, b.state.opt_state) == 0.0  # incl. the adapted learning rate
    assert _max_diff(a.state.normalizer, b.state.normalizer) == 0.0
    # the resumed run's metrics.csv continues the first half's rows
    rows = (b.run_dir / "metrics.csv").read_text().strip().splitlines()
    assert [int(r.split(",")[0]) for r in rows[1:]] == list(range(1, 9))


def test_compact_checkpoint_resumes_training_state_without_env_states():
    # checkpoint_env_state=False (the GPU jobs' setting): the checkpoint restores params, optimizer
    # (with its adapted lr), normalizer, key and counter exactly; the robots start fresh episodes
    cfg = dataclasses.replace(TOY_CFG, checkpoint_env_state=False)
    run = tmpdir("compact")
    first = train(run, EnvConfig(), cfg, num_updates=4, env=toy_env(), return_state=True, **Q)
    step, meta = Checkpointer(run).read_meta()
    assert step == 4 and meta["env_state"] is False
    assert not any(p.startswith(".env_state") for p in meta["paths"])  # robots' states not written
    ts0 = ppo.init_train_state(toy_env(), cfg, ppo.make_mesh())
    restored, _ = Checkpointer(run).restore(ts0, prefixes=(".params", ".opt_state", ".normalizer", ".key", ".update"))
    assert _max_diff(restored.params, first.state.params) == 0.0
    assert _max_diff(restored.opt_state, first.state.opt_state) == 0.0
    assert int(restored.update) == 4
    resumed = train(run, resume=True, num_updates=6, env=toy_env(), return_state=True, **Q)
    assert resumed.update == 6 and np.all(np.isfinite(np.asarray(jax.tree.leaves(resumed.state.params)[0])))


@pytest.mark.slow
def test_smoke_resume_equals_one_go():
    env_cfg, ppo_cfg = smoke_cfgs()
    a, b = _resume_equivalence(smoke_env(), env_cfg, ppo_cfg, 4)  # 4 vs 2 + 2 (smoke.gin's 80 would take minutes)
    assert _max_diff(a.state.params, b.state.params) <= 1e-6


def test_keeps_last_two_and_saves_config():
    run = tmpdir("keep")
    cfg = TOY_CFG.__class__(**{**TOY_CFG.__dict__, "checkpoint_every": 2})
    train(run, EnvConfig(), cfg, num_updates=8, env=toy_env(), **Q)
    assert Checkpointer(run).all_steps() == [6, 8]
    env_cfg, ppo_cfg, d = load_config(run)
    assert ppo_cfg == cfg and env_cfg == EnvConfig() and d["observation_size"] == toy_env().observation_size


def test_max_minutes_stops_with_a_checkpoint():
    run = tmpdir("time")
    r = train(run, EnvConfig(), TOY_CFG, num_updates=1000, max_minutes=1e-9, env=toy_env(), **Q)
    assert r.stopped == "time" and r.update == 1 and Checkpointer(run).latest_step() == 1
    r = train(run, resume=True, num_updates=3, env=toy_env(), **Q)
    assert r.stopped == "done" and r.update == 3


_INTERRUPT = r"""
import os, sys
sys.path.insert(0, {tests!r})
from orbax.checkpoint._src.path import atomicity
from train_fixtures import toy_env
from p2p_mjx.train import train

async def die(self, *a, **k):  # the process dies after writing, before the rename that commits
    os._exit(17)

atomicity.AtomicRenameTemporaryPath.finalize = die
train({run!r}, resume=True, num_updates=8, env=toy_env(), progress=False, tensorboard=False)
"""


def test_interrupted_save_leaves_previous_checkpoint_loadable():
    run = tmpdir("interrupt")
    train(run, EnvConfig(), TOY_CFG, num_updates=4, env=toy_env(), **Q)
    out = subprocess.run([sys.executable, "-c", _INTERRUPT.format(tests=str(ROOT / "tests"), run=str(run))],
                         cwd=ROOT, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert out.returncode == 17, out.stderr[-2000:]
    assert any("tmp" in p.name for p in (run / "checkpoints").iterdir())  # the half-written update 8
    ck = Checkpointer(run)
    assert ck.all_steps() == [4]
    r = train(run, resume=True, num_updates=8, env=toy_env(), **Q)  # resumes from 4
    assert r.update == 8 and Checkpointer(run).all_steps() == [4, 8]


def test_init_from_takes_params_normalizer_and_adam_moments_with_its_own_rate():
    src = tmpdir("stage1")
    a = train(src, EnvConfig(), TOY_CFG, num_updates=4, env=toy_env(), return_state=True, **Q)
    cfg2 = TOY_CFG.__class__(**{**TOY_CFG.__dict__, "learning_rate": 1e-5})
    b = train(tmpdir("stage2"), EnvConfig(), cfg2, num_updates=0, env=toy_env(), init_from=src,
              return_state=True, **Q)
    assert _max_diff(a.state.params, b.state.params) == 0.0
    assert _max_diff(a.state.normalizer, b.state.normalizer) == 0.0
    adam_a, adam_b = a.state.opt_state.inner_state[1][0], b.state.opt_state.inner_state[1][0]
    assert int(adam_a.count) > 0 and int(adam_b.count) == int(adam_a.count)
    assert _max_diff(adam_a.mu, adam_b.mu) == 0.0 and _max_diff(adam_a.nu, adam_b.nu) == 0.0
    assert _max_diff(adam_a.nu, jax.tree.map(np.zeros_like, adam_a.nu)) > 0  # not a fresh Adam
    assert int(b.state.update) == 0 and np.isclose(float(b.state.opt_state.hyperparams["learning_rate"]), 1e-5)
    with pytest.raises(UserError, match="network sizes"):
        bad = TOY_CFG.__class__(**{**TOY_CFG.__dict__, "policy_hidden": (8,)})
        train(tmpdir("stage2b"), EnvConfig(), bad, num_updates=0, env=toy_env(), init_from=src, **Q)


# ------------------------------------------------------------------------------ bad inputs


def _cli_error(capsys, argv) -> str:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err, err
    return err


def test_cli_bad_inputs_one_line_each(capsys, tmp_path):
    missing = str(tmp_path / "nope")
    assert "not found" in _cli_error(capsys, ["train", "--resume", "--run_dir", missing])
    assert "nope_key" in _cli_error(capsys, ["train", "--gin", str(SMOKE_GIN), "--gin_param", "PPOConfig.nope_key=1",
                                             "--run_dir", str(tmp_path / "r")])
    assert "gin file not found" in _cli_error(capsys, ["train", "--gin", missing + ".gin", "--run_dir", missing])
    assert "--keep_checkpoints: expected N >= 0" in _cli_error(
        capsys, ["train", "--gin", str(SMOKE_GIN), "--run_dir", str(tmp_path / "k"), "--keep_checkpoints", "-1"])
    assert not (tmp_path / "k").exists()  # refused before the run directory is made
    assert "no config.json" in _cli_error(capsys, ["export", missing, "--out", str(tmp_path / "p.npz")])
    assert "nope" in _cli_error(capsys, ["plot", missing])


def test_corrupt_checkpoint_is_one_clear_error(capsys):
    run = tmpdir("corrupt")
    train(run, EnvConfig(), TOY_CFG, num_updates=4, env=toy_env(), **Q)
    for p in (run / "checkpoints" / "4" / "state").rglob("*"):
        if p.is_file():
            p.write_bytes(b"garbage")
    with pytest.raises(UserError, match="corrupt or unreadable checkpoint") as e:
        train(run, resume=True, num_updates=8, env=toy_env(), **Q)
    assert "\n" not in str(e.value)
    assert "corrupt" in _cli_error(capsys, ["export", str(run), "--out", str(run / "p.npz")])
    with pytest.raises(UserError, match="already holds checkpoints"):
        train(run, EnvConfig(), TOY_CFG, num_updates=4, env=toy_env(), **Q)


def test_cli_gin_params_several_per_flag_or_repeated():
    """`--gin_param A=1 B=2 --gin_param C=3` binds all three (train, sweep, bench and eval alike)."""
    argv = ["--gin", "a.gin", "b.gin", "--gin_param", "A=1", "B=2", "--gin_param", "C=3"]
    for head in (["train", "--run_dir", "r"], ["sweep", "--run_dir", "r"], ["bench", "env"],
                 ["eval", "single", "--out", "o"]):
        args = cli.build_parser(head[0]).parse_args(head + argv)
        assert args.gin == ["a.gin", "b.gin"] and args.gin_param == ["A=1", "B=2", "C=3"], head


def test_restore_takes_a_metric_added_since_the_save_from_the_template():
    """Checkpoints saved before a per-step metric existed still resume (the metric is recomputed every
    step); any other missing array is an error naming it."""
    run = tmpdir("metric_added")
    old = {"params": np.arange(3.0, dtype=np.float32), "env_state": {"metrics": {"a": np.ones(2, np.float32)}}}
    Checkpointer(run).save(1, old, {})
    new = {"params": np.zeros(3, np.float32),
           "env_state": {"metrics": {"a": np.zeros(2, np.float32), "b": np.full(2, 7.0, np.float32)}}}
    got, _ = Checkpointer(run, read_only=True).restore(new)
    np.testing.assert_array_equal(got["params"], [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(got["env_state"]["metrics"]["a"], [1.0, 1.0])  # from the checkpoint
    np.testing.assert_array_equal(got["env_state"]["metrics"]["b"], [7.0, 7.0])  # from the template
    with pytest.raises(UserError, match=r"\['extra'\] is missing"):
        Checkpointer(run, read_only=True).restore({**new, "extra": np.zeros(1, np.float32)})
