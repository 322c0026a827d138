"""Does a config learn? Untrained vs trained mean episode return on the real env, per seed (CPU-sized).

    python experiments/smoke_learning.py [--gin experiments/configs/smoke.gin] [--gin_param K=V ...]
        [--seeds 0,1,2] [--eval_keys 7,8] [--robots 64] [--out FILE.json]

For each seed: train the config (PPOConfig.num_updates updates, seed replaced), then run `robots` robots
for one episode each with the untrained and with the trained policy on the same resets and action noise
(`ppo.make_episode_returns`, one PRNG key per eval key) and print both means, their ratio and the paired
difference with its standard error, and the PPO KL of the first three updates (the normalizer's first fits
move an untrained Brax-initialized policy's output far: KL >> desired_kl). The compiled train step and evaluation are shared by all seeds.
tests/test_ppo.py::test_smoke_config_learns_on_the_real_env is seed 2, eval key 7 of the default call.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import tempfile
import time

import jax
import numpy as np

from p2p_mjx import ppo
from p2p_mjx.config import load_gin
from p2p_mjx.eval_cli import host_cpu
from p2p_mjx.eval_metrics import paired_diff
from p2p_mjx.fileio import repo_relative, write_text_atomic
from p2p_mjx.train import make_env, train

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _ints(s: str) -> list[int]:
    try:
        return [int(x) for x in s.split(",") if x]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {s!r}") from None


def _term_changes(history: list[dict], min_change: float = 0.005) -> dict[str, tuple[float, float]]:
    """Training-log means over updates 6-20 and the last 15 of the action std, the standing share and
    every reward term (per policy step, before the total's clip) that moved by more than min_change."""
    def mean(k, rows):
        return float(np.mean([float(x[k]) for x in rows]))
    early, late = history[5:20], history[-15:]
    out = {k: (mean(k, early), mean(k, late)) for k in ("loss/policy_dist_mean_std", "standing") if k in history[0]}
    for k in sorted(k for k in history[0] if k.startswith("reward/")):
        a, b = mean(k, early), mean(k, late)
        if abs(b - a) > min_change:
            out[k] = (a, b)
    return out


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gin", nargs="+", default=[str(ROOT / "experiments/configs/smoke.gin")])
    ap.add_argument("--gin_param", nargs="+", action="extend", default=[])
    ap.add_argument("--seeds", type=_ints, default=[0, 1, 2])
    ap.add_argument("--eval_keys", type=_ints, default=[7, 8])
    ap.add_argument("--robots", type=int, default=64)
    ap.add_argument("--out", type=pathlib.Path)
    a = ap.parse_args(argv)
    env_cfg, ppo_cfg = load_gin(a.gin, a.gin_param)
    env, mesh = make_env(env_cfg), ppo.make_mesh()
    steps = env_cfg.episode_steps
    returns = ppo.make_episode_returns(env, ppo_cfg, a.robots, steps)
    w = env.default_weights()
    act = ppo.make_deterministic_policy((env.observation_size, env.action_size), ppo_cfg)  # seed-independent
    rows, t0 = [], time.time()
    for seed in a.seeds:
        cfg = dataclasses.replace(ppo_cfg, seed=seed)
        start = ppo.init_train_state(env, cfg, mesh)  # what train() starts from
        untrained = jax.tree.map(np.array, (start.params, start.normalizer))
        r = train(tempfile.mkdtemp(prefix=f"smoke_learning_s{seed}_"), env_cfg, cfg, env=env, progress=False,
                  tensorboard=False, return_state=True)
        # the untrained network's mean action on the run's last observations, through the normalizer the
        # run fitted (what it would output once the normalizer has seen data) and through its initial one
        obs = r.state.env_state.obs[ppo.POLICY_OBS]
        a_fit = float(np.mean(np.abs(act(untrained[0].policy, r.state.normalizer, obs))))
        a_init = float(np.mean(np.abs(act(untrained[0].policy, untrained[1], obs))))
        print(f"seed {seed}: untrained mean |action| {a_fit:.3f} with the fitted normalizer, {a_init:.3f} with "
              f"the initial one (x {env_cfg.action_scale} rad)", flush=True)
        terms = _term_changes(r.history)
        print(f"seed {seed}: training log, updates 6-20 -> last 15: " +
              "; ".join(f"{k} {v[0]:.3f} -> {v[1]:.3f}" for k, v in terms.items()), flush=True)
        for k in a.eval_keys:
            key = jax.random.PRNGKey(k)
            before = np.asarray(returns(*untrained, key, w))
            after = np.asarray(returns(r.state.params, r.state.normalizer, key, w))
            d_mean, d_se = paired_diff(after - before)
            row = {"seed": seed, "eval_key": k, "updates": r.update, "untrained": float(before.mean()),
                   "kl_first_updates": [float(x["loss/kl_mean"]) for x in r.history[:3]], "log_changes": terms,
                   "untrained_abs_action": {"fitted_normalizer": a_fit, "initial_normalizer": a_init},
                   "trained": float(after.mean()), "ratio": float(after.mean() / before.mean()),
                   "paired_diff": d_mean, "paired_se": d_se}
            rows.append(row)
            print(f"seed {seed} key {k}: untrained {row['untrained']:.3f} trained {row['trained']:.3f} "
                  f"ratio {row['ratio']:.3f} diff {row['paired_diff']:+.3f} +- {row['paired_se']:.3f} "
                  f"| KL of updates 1-3 {' '.join(f'{x:.3g}' for x in row['kl_first_updates'])} "
                  f"({time.time() - t0:.0f} s)", flush=True)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        meta = {"gin": [repo_relative(g) for g in a.gin], "gin_param": a.gin_param, "robots": a.robots, "episode_steps": steps,
                "jax_backend": jax.default_backend(), "cpu": host_cpu(),  # XLA's CPU codegen moves the result
                "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
        write_text_atomic(a.out, json.dumps({"meta": meta, "rows": rows}, indent=1))
    return rows


if __name__ == "__main__":
    main()
