"""Sweeps: K reward-weight variants trained in one vmapped program equal K separate runs.

Toy env (seconds) and the real env on experiments/configs/smoke.gin (one compile of the vmapped
step, one of the single-run step, shared with test_ppo's smoke run through the per-env jit cache)."""
from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np
import pytest

from p2p_mjx import ppo, sweep
from p2p_mjx.config import ConfigError, EnvConfig, RewardWeights
from p2p_mjx.train import train
from train_fixtures import SMOKE_GIN, TOY_CFG, smoke_cfgs, smoke_env, tmpdir, toy_env


def test_parse_vary_and_grid():
    assert sweep.parse_vary("position=0,4") == ("position", [0.0, 4.0])
    assert sweep.parse_vary("RewardWeights.stop=1.5") == ("stop", [1.5])
    with pytest.raises(ConfigError, match="posiiton.*not a RewardWeights field"):
        sweep.parse_vary("posiiton=1")
    with pytest.raises(ConfigError, match="numbers"):
        sweep.parse_vary("stop=a,b")
    base = RewardWeights()
    g = sweep.grid(base, [("stop", [0, 5]), ("velocity", [1, 2, 3])])  # product, first name slowest
    assert [lab for lab, _ in g][:2] == ["stop=0_velocity=1", "stop=0_velocity=2"] and len(g) == 6
    assert g[4][1].stop == 5.0 and g[4][1].velocity == 2.0 and g[4][1].heading == base.heading
    z = sweep.grid(base, [("stop", [0, 5]), ("velocity", [1, 2])], mode="zip")
    assert [(w.stop, w.velocity) for _, w in z] == [(0.0, 1.0), (5.0, 2.0)]
    with pytest.raises(ConfigError, match="same length"):
        sweep.grid(base, [("stop", [0, 5]), ("velocity", [1])], mode="zip")
    a = sweep.ablation_settings(base, ["position_log", "stop"])
    assert [lab for lab, _ in a] == ["base", "no_position_log", "no_stop"] and a[1][1].position_log == 0.0
    with pytest.raises(ConfigError, match="'position_coarse' already has weight 0"):  # off by default
        sweep.ablation_settings(base, ["stop", "position_coarse"])


def _max_diff(a, b):
    return max(float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) for x, y in
               zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def _check_equal_to_single_runs(r, env, env_cfg, ppo_cfg, ws, seeds, n, weights_fn, init_from=None, atol=1e-5,
                                rel_to_moved=None):
    """Variant k's parameters equal the single run's within atol, or, with rel_to_moved, within that
    fraction of how far the single run moved them from their initial values (a fresh run's); likewise
    the observation normalizer's mean (within atol, or that fraction of each observation's std)."""
    for k, (w, s) in enumerate(zip(ws, seeds)):
        single = train(tmpdir("single"), env_cfg, dataclasses.replace(ppo_cfg, seed=s), num_updates=n, env=env,
                       weights=weights_fn(w), progress=False, tensorboard=False, return_state=True,
                       init_from=init_from)
        assert jax.tree.structure(single.state.params) == jax.tree.structure(r.params(k))
        d = _max_diff(single.state.params, r.params(k))
        if rel_to_moved is None:
            assert d < atol, (k, d)
        else:
            start = ppo.init_train_state(env, dataclasses.replace(ppo_cfg, seed=s), ppo.make_mesh()).params
            moved = _max_diff(single.state.params, start)
            assert d < rel_to_moved * moved, (k, d, moved)
        m1 = np.asarray(single.state.normalizer.mean["state"])
        m2 = np.asarray(sweep.unstack(r.state.normalizer, k).mean["state"])
        if rel_to_moved is None:
            np.testing.assert_allclose(m1, m2, atol=1e-5)
        else:  # later rollouts start from those rounding-apart parameters: observation means within the
            # same fraction of each observation's spread
            std = np.asarray(single.state.normalizer.std["state"])
            worst = float(np.max(np.abs(m1 - m2) / (std + 1e-6)))
            print(f"variant {k}: params {d:.2e} of {moved:.2e} moved; obs mean {worst:.2e} of its std")
            assert worst < rel_to_moved, (k, worst)
        # the logged metrics: the first update rolls out the same parameters (rounding only); the last one
        # rolls out parameters that are apart by the fraction above, within that fraction too
        checks = [(-1, 1e-4)] if rel_to_moved is None else [(0, 1e-4), (-1, rel_to_moved)]
        for i, rel in checks:
            h1, h2 = single.history[i], r.variants[k].history[i]
            for key in ("reward/total", "loss/total_loss", "episode/length"):
                assert h2[key] == pytest.approx(h1[key], rel=rel, abs=1e-5), (i, key, h1[key], h2[key])
    # variants really differ (own seed / weights): not one run copied K times
    assert _max_diff(r.params(0), r.params(1)) > 1e-4


def test_toy_sweep_equals_single_runs():
    env = toy_env()
    ws = [{"position": 1.0, "effort": -0.01}, {"position": 2.0, "effort": -0.05}]
    seeds = [0, 3]
    out = tmpdir("toy_sweep")
    r = sweep.train_sweep(EnvConfig(), TOY_CFG, ws, num_updates=6, seeds=seeds, env=env, progress=False,
                          return_state=True, run_dir=out)
    _check_equal_to_single_runs(r, env, EnvConfig(), TOY_CFG, ws, seeds, 6, sweep.as_weights)
    man = json.loads((out / "sweep.json").read_text())
    assert [v["name"] for v in man["variants"]] == ["v0", "v1"] and man["update"] == 6
    for k, v in enumerate(man["variants"]):
        d = out / v["dir"]
        cfg = json.loads((d / "config.json").read_text())
        assert cfg["ppo"]["seed"] == seeds[k] and (d / "metrics.csv").is_file()
        assert sorted(p.name for p in (d / "checkpoints").iterdir()) == ["4", "6"]


def test_toy_sweep_from_a_trained_run_equals_single_runs_from_it():
    """--init_from: every variant starts from the source run's weights and Adam moments, exactly as
    `train(..., init_from=src)` of each variant alone."""
    env = toy_env()
    src = tmpdir("toy_src")
    trained = train(src, EnvConfig(), TOY_CFG, num_updates=5, env=env, progress=False, tensorboard=False,
                    return_state=True)
    ws = [{"position": 1.0, "effort": -0.01}, {"position": 2.0, "effort": -0.05}]
    out = tmpdir("toy_sweep_init")
    r0 = sweep.train_sweep(EnvConfig(), TOY_CFG, ws, num_updates=0, seeds=[0, 3], env=env, progress=False,
                           return_state=True, init_from=src)
    for k in range(2):  # before any update: the source's weights and Adam moments in every row, a fresh counter
        assert _max_diff(r0.params(k), trained.state.params) == 0.0
        assert _max_diff(sweep.unstack(r0.state.opt_state, k).inner_state, trained.state.opt_state.inner_state) == 0.0
        lr = sweep.unstack(r0.state.opt_state, k).hyperparams["learning_rate"]
        assert float(lr) == pytest.approx(TOY_CFG.learning_rate)  # the sweep's rate, not the source's adapted one
    assert np.asarray(r0.state.update).tolist() == [0, 0]
    r = sweep.train_sweep(EnvConfig(), TOY_CFG, ws, num_updates=3, seeds=[0, 3], env=env, progress=False,
                          return_state=True, run_dir=out, init_from=src)
    _check_equal_to_single_runs(r, env, EnvConfig(), TOY_CFG, ws, [0, 3], 3, sweep.as_weights, init_from=src)
    assert json.loads((out / "v1" / "config.json").read_text())["init_from"] == str(src)
    with pytest.raises(Exception, match="run directory not found"):
        sweep.train_sweep(EnvConfig(), TOY_CFG, ws, num_updates=1, env=env, progress=False,
                          init_from=tmpdir("toy_src_missing") / "nope")


def test_train_sweep_refuses_a_variant_that_repeats_another():
    """Same seed and same weights, or weights that differ only in a term that is 0 by construction
    (action_filter under pd_target_lowpass = 0), would train one run twice: refused before the env
    is built or anything is written."""
    env = toy_env()
    w = {"position": 1.0, "effort": -0.01}
    out = tmpdir("toy_dup")
    with pytest.raises(ConfigError, match="'a' and 'b' have the same seed 0 and would train the same run$"):
        sweep.train_sweep(EnvConfig(), TOY_CFG, [w, dict(w)], num_updates=1, seeds=[0, 0], env=env,
                          progress=False, run_dir=out, names=["a", "b"])
    assert not out.exists() or not any(out.iterdir())
    base = EnvConfig().rewards
    ws = [base, dataclasses.replace(base, action_filter=0.0)]
    with pytest.raises(ConfigError, match=r"differ only in action_filter; action_filter: EnvConfig.pd_target_lowpass = 0"):
        sweep.train_sweep(EnvConfig(pd_target_lowpass=0.0), TOY_CFG, ws, num_updates=1, env=env, progress=False)
    # Under the spec's low-pass the same two settings differ, and so do the same weights under two seeds:
    # both get past the check (to the toy env's term check, which these RewardWeights fail).
    with pytest.raises(ConfigError, match="differ from the env's terms"):
        sweep.train_sweep(EnvConfig(pd_target_lowpass=0.9), TOY_CFG, ws, num_updates=1, env=env, progress=False)
    with pytest.raises(ConfigError, match="differ from the env's terms"):
        sweep.train_sweep(EnvConfig(pd_target_lowpass=0.0), TOY_CFG, [base, base], seeds=[0, 1], num_updates=1,
                          env=env, progress=False)


def test_toy_sweep_marks_a_diverged_variant_and_continues():
    env = toy_env()
    ws = [{"position": 1.0, "effort": -0.01}, {"position": float("nan"), "effort": -0.01}]
    out = tmpdir("toy_nan")
    r = sweep.train_sweep(EnvConfig(), TOY_CFG, ws, num_updates=4, env=env, progress=False, run_dir=out)
    assert r.variants[0].diverged_at is None and r.variants[1].diverged_at == 1
    assert len(r.variants[0].history) == 4 and r.variants[1].history == []
    assert not (out / "v1" / "checkpoints").exists() or not any((out / "v1" / "checkpoints").iterdir())
    assert json.loads((out / "sweep.json").read_text())["variants"][1]["diverged_at"] == 1


@pytest.fixture(scope="module")
def smoke_sweep():
    env_cfg, ppo_cfg = smoke_cfgs()
    base = env_cfg.rewards
    ws = [base, dataclasses.replace(base, position_log=0.0, stop=1.0)]
    seeds = [0, 1]
    out = tmpdir("smoke_sweep")
    r = sweep.train_sweep(env_cfg, ppo_cfg, ws, num_updates=2, seeds=seeds, env=smoke_env(), progress=False,
                          return_state=True, run_dir=out, names=["base", "no_position_log"])
    return r, ws, seeds


@pytest.mark.slow
def test_smoke_sweep_equals_single_runs(smoke_sweep):
    r, ws, seeds = smoke_sweep
    env_cfg, ppo_cfg = smoke_cfgs()
    # The vmapped and the single program round differently (batched vs unbatched reductions); over 2
    # updates of 16 Adam steps (smoke.gin) the contact dynamics and Adam carry that into the parameters,
    # by an amount that depends on the CPU's code generation: 4.0e-5 / 1.0e-4 for variants 0 / 1 (0.2-0.6 %
    # of the 1.7e-2 that training moved them) in one checkout, 5.0e-5 / 1.2e-3 (0.3 / 7.4 %) in another
    # (2-core CPUs, 2026-12-17; printed with -s), the variants 0.61 apart (earlier 2 x 4 steps: < 1e-5). The
    # bound is loose; what pins the variants to their own weights and seeds is the first update's logged
    # reward and loss, which must agree to 1e-4 (same parameters rolled out), and the toy sweep's 1e-5.
    _check_equal_to_single_runs(r, smoke_env(), env_cfg, ppo_cfg, ws, seeds, 2, sweep.as_weights, rel_to_moved=0.25)


@pytest.mark.slow
def test_smoke_sweep_variants_export_and_cli(smoke_sweep, capsys):
    from p2p_mjx.checkpoint import load_config
    from p2p_mjx.cli import main
    from p2p_mjx.export import export_policy
    from p2p_mjx.policy_np import NumpyPolicy

    r, ws, _ = smoke_sweep
    env_cfg, _, _ = load_config(r.variants[1].run_dir)
    assert env_cfg.rewards == ws[1]  # the variant's resolved config holds its weights
    pol = NumpyPolicy.load(export_policy(r.variants[1].run_dir, r.run_dir / "no_position_log.npz"))
    assert pol.action_size == 12

    out = tmpdir("smoke_cli")
    rc = main(["sweep", "--gin", str(SMOKE_GIN), "--vary", "RewardWeights.position_log=0,4", "--run_dir", str(out),
               "--num_updates", "1", "--no_progress"])  # K = 2: the compiled program of the fixture
    assert rc == 0
    man = sweep.read_sweep(out)
    assert [v["name"] for v in man["variants"]] == ["position_log=0", "position_log=4"]
    assert man["variants"][0]["changed"] == {"position_log": 0.0} and man["variants"][1]["changed"] == {}
    assert "2 variants in one program" in capsys.readouterr().out
    assert main(["sweep", "--gin", str(SMOKE_GIN), "--vary", "nope=1", "--run_dir", str(out / "x")]) == 2


@pytest.mark.slow
def test_evaluate_sweep_reads_handed_back_exports(smoke_sweep, tmp_path, monkeypatch):
    """A sweep handed back from the GPU machine holds sweep.json and per variant config.json and
    policy.npz, no checkpoints: evaluate_sweep evaluates those exports and skips a variant with none."""
    import shutil

    from p2p_mjx import evaluate
    from p2p_mjx.config import RewardWeights
    from p2p_mjx.export import export_policy

    r, _, _ = smoke_sweep
    back = tmp_path / "back"
    for v in r.variants:
        (back / v.name).mkdir(parents=True)
        shutil.copy(v.run_dir / "config.json", back / v.name)
    shutil.copy(r.run_dir / "sweep.json", back)
    export_policy(r.variants[0].run_dir, back / "base" / "policy.npz")  # no_position_log: config only
    seen = []
    monkeypatch.setattr(evaluate, "single_p2p", lambda pol, env_cfg, **kw: seen.append((pol, env_cfg, kw)) or {"ok": 1})
    out = sweep.evaluate_sweep(back, n_per_group=3, durations=(0.9,), write=False)
    assert out == {"base": {"ok": 1}} and len(seen) == 1
    pol, env_cfg, kw = seen[0]
    assert pol.policy.source == str(back / "base" / "policy.npz")  # the handed-back file, not a new export
    assert env_cfg.rewards == RewardWeights() and kw["n_per_group"] == 3 and kw["durations"] == (0.9,)
    assert not (back / "base" / "checkpoints").exists()
    (back / "base" / "eval_single").mkdir()
    (back / "base" / "eval_single" / "metrics.json").write_text("{}")
    assert sweep.evaluate_sweep(back, n_per_group=3, write=False, skip_evaluated=True) == {} and len(seen) == 1


_MULTI = r"""
import dataclasses, json, sys, jax, numpy as np
sys.path.insert(0, {tests!r})
from train_fixtures import TOY_CFG, tmpdir, toy_env
from p2p_mjx import ppo, sweep
from p2p_mjx.config import EnvConfig
from p2p_mjx.train import train
assert jax.device_count() == 2
env = toy_env()
ws = [{{"position": 1.0, "effort": -0.01}}, {{"position": 2.0, "effort": -0.05}}]
r = sweep.train_sweep(EnvConfig(), TOY_CFG, ws, num_updates=4, seeds=[0, 3], env=env, progress=False, return_state=True)
shards = [s.data.shape for s in r.state.ep_return.addressable_shards]
diffs = []
for k, s in enumerate([0, 3]):
    one = train(tmpdir("m"), EnvConfig(), dataclasses.replace(TOY_CFG, seed=s), num_updates=4, env=env,
                weights=sweep.as_weights(ws[k]), progress=False, tensorboard=False, return_state=True)
    diffs.append(max(float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) for a, b in
                     zip(jax.tree.leaves(one.state.params), jax.tree.leaves(r.params(k)))))
print(json.dumps({{"shards": shards, "diffs": diffs}}))
"""


def test_toy_sweep_on_two_devices_equals_single_runs():
    import os
    import subprocess
    import sys

    from train_fixtures import ROOT
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", _MULTI.format(tests=str(ROOT / "tests"))], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["shards"] == [[2, TOY_CFG.num_envs // 2]] * 2  # variants x robots, robots split over devices
    assert max(res["diffs"]) < 1e-5, res["diffs"]


def test_toy_sweep_stops_at_the_time_limit_and_resumes():
    env = toy_env()
    ws = [{"position": 1.0, "effort": -0.01}, {"position": 2.0, "effort": -0.05}]
    out = tmpdir("toy_resume")
    # a limit already passed: stop after the first update, every variant checkpointed
    r1 = sweep.train_sweep(EnvConfig(), TOY_CFG, ws, num_updates=4, seeds=[0, 3], env=env, progress=False,
                           run_dir=out, max_minutes=1e-9, return_state=True)
    assert r1.stopped == "time" and r1.update == 1
    assert json.loads((out / "sweep.json").read_text())["update"] == 1
    for v in ("v0", "v1"):
        assert sorted(p.name for p in (out / v / "checkpoints").iterdir()) == ["1"]
    a = sweep.resume_args(out)
    assert a["names"] == ["v0", "v1"] and a["seeds"] == [0, 3] and a["num_updates"] == 4
    assert a["weight_list"] == ws and a["diverged"] == [None, None]
    a.pop("num_updates")
    # resuming to the saved update runs nothing and gives back exactly the saved train state
    r0 = sweep.train_sweep(num_updates=1, run_dir=out, env=env, progress=False, resume=True, return_state=True, **a)
    assert r0.update == 1 and _max_diff(r0.state.params, r1.state.params) == 0.0
    assert _max_diff(r0.state.opt_state, r1.state.opt_state) == 0.0
    # ... and on to the target, appending to each variant's metrics.csv
    r2 = sweep.train_sweep(num_updates=4, run_dir=out, env=env, progress=False, resume=True, **a)
    assert r2.stopped == "done" and r2.update == 4
    for v in ("v0", "v1"):
        rows = (out / v / "metrics.csv").read_text().splitlines()[1:]
        assert [int(float(x.split(",")[0])) for x in rows] == [1, 2, 3, 4]
        assert "4" in [p.name for p in (out / v / "checkpoints").iterdir()]
    with pytest.raises(Exception, match="no checkpoint|not a sweep"):
        sweep.resume_args(tmpdir("toy_resume_empty"))


def test_sweep_cli_resume_errors(capsys):
    from p2p_mjx import cli
    d = str(tmpdir("cli_resume_bad"))
    assert cli.main(["sweep", "--resume", "--run_dir", d, "--vary", "stop=1"]) == 2
    assert "drop --gin/--gin_param/--vary/--drop/--seeds/--init_from" in capsys.readouterr().err
    assert cli.main(["sweep", "--resume", "--run_dir", d, "--init_from", d]) == 2
    assert "continues the sweep's saved variants" in capsys.readouterr().err
    assert cli.main(["sweep", "--resume", "--run_dir", d]) == 2
    assert "not a sweep directory" in capsys.readouterr().err
    assert cli.main(["sweep", "--resume", "--run_dir", d, "--max_minutes", "0"]) == 2
    assert "--max_minutes: expected > 0" in capsys.readouterr().err


def test_sweep_cli_drop_variants():
    from p2p_mjx.sweep_cli import variants
    base = EnvConfig()
    names, ws, seeds = variants(base, [], "product", None, 7, drop="position_log, RewardWeights.stop")
    assert names == ["base", "no_position_log", "no_stop"] and seeds == [7, 7, 7]
    assert ws[0] == base.rewards and ws[1].position_log == 0.0 and ws[2].stop == 0.0
    assert ws[1].stop == base.rewards.stop and ws[2].position_log == base.rewards.position_log
    with pytest.raises(ConfigError, match="one or the other"):
        variants(base, ["stop=1"], "product", None, 0, drop="stop")
    with pytest.raises(ConfigError, match="not a RewardWeights field"):
        variants(base, [], "product", None, 0, drop="stopp")
    # with the PD target low-pass off q_used = q_cmd: the action-filter term is 0, its variants identical
    names, _, _ = variants(base, [], "product", None, 0, drop="action_filter")
    assert names == ["base", "no_action_filter"]  # low-pass 0.9 (REFERENCE.md): a real ablation
    no_filter = dataclasses.replace(base, pd_target_lowpass=0.0)
    with pytest.raises(ConfigError, match="--drop action_filter: EnvConfig.pd_target_lowpass = 0"):
        variants(no_filter, [], "product", None, 0, drop="stop,action_filter")
    with pytest.raises(ConfigError, match="--vary action_filter: EnvConfig.pd_target_lowpass = 0"):
        variants(no_filter, ["action_filter=-4,-8"], "product", None, 0)
    assert variants(no_filter, ["stop=1,2"], "product", None, 0)[0] == ["stop=1", "stop=2"]


def test_resume_args_fill_terms_added_since_the_sweep_started(tmp_path):
    """A sweep.json written before the optional reward terms existed resumes with them at weight 0."""
    import json
    from p2p_mjx.checkpoint import save_config
    from p2p_mjx.config import EnvConfig, PPOConfig, RewardWeights
    optional = ("velocity_coarse", "position_coarse", "rest_position")
    old = {k: v for k, v in RewardWeights(stop=0.0).as_dict().items() if k not in optional}
    (tmp_path / "v0").mkdir()
    save_config(tmp_path / "v0", EnvConfig(), PPOConfig())
    (tmp_path / "sweep.json").write_text(json.dumps({"num_updates": 3, "variants": [
        {"name": "v0", "dir": "v0", "seed": 0, "weights": old}]}))
    w = sweep.resume_args(tmp_path)["weight_list"][0]
    assert w == {**old, **dict.fromkeys(optional, 0.0)} and w["stop"] == 0.0
