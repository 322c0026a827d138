"""Reward-term analysis: roll a policy out in MJX, log every step's RewardContext, and re-score the
same rollout under other coefficients without recompiling; plus the plots the notebooks show.

  policy_fn, what = load_policy(path)           # the .npz policy, or a random stand-in if absent
  ro = rollout(env, policy_fn, xis, durations, weights, key)   # jitted scan, one compile per env
  total, terms = recompute(ro.ctx, new_weights, env.dt)        # jitted, vmapped over time; weights are data
  plot_terms(ro.t, terms)

The weighted per-term rewards of a rollout are `rewards.compute` of its logged RewardContext (the
same function the env calls inside `step`), so `recompute(ro.ctx, ro.weights, dt)` reproduces the
rewards the env reported during the rollout (`ro.terms`, from state.metrics['reward/<term>']).
"""
from __future__ import annotations

import dataclasses
import pathlib
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from p2p_mjx import rewards
from p2p_mjx.config import PPOConfig
from p2p_mjx.fileio import REPO_ROOT


# ---------------------------------------------------------------------------------- policies
def default_policy_path() -> pathlib.Path:
    from p2p_mjx.deploy import DEFAULT_POLICY
    return DEFAULT_POLICY


def load_policy(path=None, *, env=None, ppo_cfg: PPOConfig | None = None, seed: int = 0
                ) -> tuple[Callable, str]:
    """(policy_fn(obs_state) -> action in jax.numpy, description).

    `path` (default: the shipped policy experiments/policies/azureloong_p2p.npz) if that file exists,
    run through `evaluate.jax_policy` (exactly what is deployed); otherwise `stand_in_policy`."""
    p = pathlib.Path(path) if path is not None else default_policy_path()
    if p.is_file():
        from p2p_mjx.deploy import load_policy as load_np
        from p2p_mjx.evaluate import jax_policy
        return jax_policy(load_np(p)), f"policy {p}"
    if env is None:
        raise FileNotFoundError(f"{p}: policy file not found and no env given for a stand-in policy")
    return stand_in_policy(env, ppo_cfg, seed), f"random stand-in policy (seed {seed}; {p} not found)"


def stand_in_policy(env, ppo_cfg: PPOConfig | None = None, seed: int = 0) -> Callable:
    """An untrained actor: PPOConfig's network freshly initialised with PRNGKey(seed) and an identity
    normalizer, its deterministic (mean) action. For plumbing and plots when no trained policy exists;
    its rewards say nothing about a trained walker."""
    from brax.training.acme import running_statistics

    from p2p_mjx import ppo
    cfg = ppo_cfg or PPOConfig()
    nets = ppo.make_networks(env.observation_size, env.action_size, cfg)
    params = nets.policy_network.init(jax.random.PRNGKey(seed))
    norm = running_statistics.init_state({k: jnp.zeros((n,), jnp.float32) for k, n in env.observation_size.items()})
    dist = nets.parametric_action_distribution

    def f(obs_state):
        return dist.mode(nets.policy_network.apply(norm, params, {ppo.POLICY_OBS: obs_state}))

    return f


# ---------------------------------------------------------------------------------- rollouts
@dataclasses.dataclass
class Rollout:
    t: np.ndarray  # (T,) seconds at the end of each policy step
    ctx: rewards.RewardContext  # every leaf with a leading time axis (device arrays)
    terms: dict  # name -> (T,) weighted per-term reward the env reported (state.metrics['reward/<name>'])
    total: np.ndarray  # (T,) state.reward
    weights: dict  # the weights the rollout was scored with
    standing: np.ndarray  # (T,) 1 while the command is a standing period
    fell: np.ndarray  # (T,) 1 where the fall condition holds (the rollout is not reset)
    pos: np.ndarray  # (T, 2) base xy
    p_end: np.ndarray  # (T, 2) the current period's end point

    @property
    def first_fall(self) -> int | None:
        i = np.flatnonzero(self.fell > 0.5)
        return int(i[0]) if i.size else None


def script(moves: Sequence[Sequence[float]], durations: Sequence[float], length: int):
    """(xis (length, 3), durations (length,)): `moves` padded with standing periods of 0.9 s."""
    xs = np.zeros((length, 3), np.float32)
    ts = np.full((length,), 0.9, np.float32)
    if len(moves) > length or len(moves) != len(durations):
        raise ValueError(f"script: {len(moves)} moves / {len(durations)} durations for script_len {length}")
    xs[:len(moves)] = np.asarray(moves, np.float32).reshape(-1, 3)
    ts[:len(moves)] = np.asarray(durations, np.float32)
    return xs, ts


def scripted_start(env, key, xis, durations, stand_s: float = 0.9):
    """A reset robot that stands `stand_s` (its first period, clocks at 0), then walks the script."""
    s = env.reset(key)
    cmd = s.cmd.replace(xi0=jnp.zeros(3), T0=jnp.float32(stand_s), k_timer=jnp.int32(0), k_move=jnp.int32(0))
    return env.set_script(s.replace(cmd=cmd), xis, durations)


def make_rollout(env, policy_fn: Callable, n_steps: int, stand_s: float = 0.9):
    """Jitted `f(key, xis, durations, weights) -> per-step logs`: the robot stands `stand_s`, then
    walks the script (env.set_script), no resets. One compile per (env, policy_fn, n_steps)."""

    def run(key, xis, durations, weights):
        s = scripted_start(env, key, xis, durations, stand_s)

        def body(s, _):
            s, ctx = env.step_with_context(s, policy_fn(s.obs["state"]), weights)
            out = {"ctx": ctx, "terms": {k: s.metrics[f"reward/{k}"] for k in rewards.REWARDS},
                   "total": s.reward, "standing": s.metrics["standing"], "fell": s.info["fell"],
                   "pos": s.data.qpos[:2], "p_end": s.targets.p_end}
            return s, out

        return jax.lax.scan(body, s, None, length=n_steps)[1]

    return jax.jit(run)


_ROLLOUTS: dict = {}


def rollout(env, policy_fn: Callable, xis, durations, weights=None, key=None, seconds: float | None = None,
            stand_s: float = 0.9) -> Rollout:
    """Roll `policy_fn` out on one robot for a command script (see `make_rollout`); `seconds` default:
    stand_s + the script's durations + 1 s. Rollouts of the same env, policy and length share a compile."""
    xis, durations = np.asarray(xis, np.float32), np.asarray(durations, np.float32)
    weights = _f32(weights if weights is not None else env.default_weights())
    seconds = seconds if seconds is not None else stand_s + float(durations.sum()) + 1.0
    n = int(round(seconds / env.dt))
    k = (id(env), id(policy_fn), n, stand_s)
    if k not in _ROLLOUTS:
        _ROLLOUTS[k] = (env, policy_fn, make_rollout(env, policy_fn, n, stand_s))  # keep env/policy alive
    f = _ROLLOUTS[k][2]
    out = f(jax.random.PRNGKey(0) if key is None else key, xis, durations, weights)
    host = jax.device_get({k: v for k, v in out.items() if k != "ctx"})
    return Rollout(t=env.dt * np.arange(1, n + 1), ctx=out["ctx"], terms=host["terms"], total=host["total"],
                   weights=weights, standing=host["standing"], fell=host["fell"], pos=host["pos"],
                   p_end=host["p_end"])


def _f32(w) -> dict:
    d = w.as_dict() if hasattr(w, "as_dict") else dict(w)
    return {k: jnp.asarray(v, jnp.float32) for k, v in d.items()}


# vmapped over time; weights and dt are traced data: new coefficients never recompile
_recompute = jax.jit(jax.vmap(rewards.compute, in_axes=(0, None, None)))


def recompute(ctx: rewards.RewardContext, weights, dt) -> tuple[np.ndarray, dict]:
    """(total (T,), {term: (T,)}) of a logged rollout under `weights` (RewardWeights or dict)."""
    total, terms = _recompute(ctx, _f32(weights), jnp.float32(dt))
    return np.asarray(total), {k: np.asarray(v) for k, v in terms.items()}


def recompute_fn():
    """The jitted function `recompute` calls (inspect `recompute_fn()._cache_size()`)."""
    return _recompute


# ---------------------------------------------------------------------------------- plots
def top_terms(terms: dict, n: int = 8) -> list[str]:
    """The n terms with the largest mean |weighted reward| (the rest are summed as 'other' in plots)."""
    return sorted(terms, key=lambda k: -float(np.mean(np.abs(terms[k]))))[:n]


def plot_terms(t, terms: dict, total=None, n_top: int = 8, ax=None, title: str = "", standing=None,
               first_fall: int | None = None):
    """Each term's weighted contribution per step (n_top largest by mean |value|, the rest summed)."""
    import matplotlib.pyplot as plt
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 4))
    keep = top_terms(terms, n_top)
    for k in keep:
        ax.plot(t, terms[k], lw=1, label=k)
    rest = [k for k in terms if k not in keep]
    if rest:
        ax.plot(t, np.sum([terms[k] for k in rest], axis=0), lw=1, ls=":", c="gray", label=f"other ({len(rest)})")
    if total is not None:
        ax.plot(t, total, lw=2, c="k", label="total (clipped at 0)")
    if standing is not None:
        ax.fill_between(t, 0, 1, where=np.asarray(standing) > 0.5, color="0.9", transform=ax.get_xaxis_transform(),
                        label="standing command")
    if first_fall is not None:
        ax.axvline(t[first_fall], c="r", ls="--", label="fall")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("dt * w_i * r_i")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    return ax


def plot_term_totals(terms_by_label: dict, ax=None, n_top: int = 12, until: int | None = None):
    """Bar chart: each term's summed weighted reward over the rollout (its first `until` steps, e.g.
    up to the first fall), one bar group per label."""
    terms_by_label = {lab: {k: np.asarray(v)[:until] for k, v in t.items()} for lab, t in terms_by_label.items()}
    import matplotlib.pyplot as plt
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 4))
    first = next(iter(terms_by_label.values()))
    keep = top_terms(first, n_top)
    x = np.arange(len(keep))
    w = 0.8 / len(terms_by_label)
    for i, (lab, terms) in enumerate(terms_by_label.items()):
        ax.bar(x + i * w, [float(np.sum(terms[k])) for k in keep], w, label=lab)
    ax.set_xticks(x + 0.4 - w / 2, keep, rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("sum over the rollout" if until is None else f"sum over the first {until} steps")
    ax.legend(fontsize=8)
    return ax


def learning_curves(histories: dict, keys: Sequence[str] = ("reward/total", "episode/return",
                                                          "err/position_track", "err/heading_track"),
                    axes=None):
    """One panel per metric, one line per variant; histories: label -> list of metrics.csv rows."""
    import matplotlib.pyplot as plt
    keys = [k for k in keys if any(k in (h[0] if h else {}) for h in histories.values())]
    if axes is None:
        _, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.2), squeeze=False)
        axes = axes[0]
    for ax, k in zip(axes, keys):
        for lab, h in histories.items():
            ax.plot([r["env_steps"] for r in h], [r[k] for r in h], label=lab)
        ax.set_title(k, fontsize=9)
        ax.set_xlabel("env steps per variant")
    axes[0].legend(fontsize=7)
    return axes


def final_errors(evals: dict, axes=None):
    """Bars of the single-p2p final position / heading error (mean +- std per duration group) per
    variant; evals: label -> `evaluate.single_p2p` result."""
    import matplotlib.pyplot as plt
    if axes is None:
        _, axes = plt.subplots(1, 3, figsize=(13, 3.2))
    labels = list(evals)
    groups = list(next(iter(evals.values()))["groups"])
    w = 0.8 / len(labels)
    x = np.arange(len(groups))
    for i, lab in enumerate(labels):
        g = evals[lab]["groups"]
        for ax, (m, s) in zip(axes, (("pos_err_mean", "pos_err_std"), ("heading_err_mean", "heading_err_std"),
                                     ("fall_rate", None))):
            ax.bar(x + i * w, [g[k][m] for k in groups], w, yerr=None if s is None else [g[k][s] for k in groups],
                   label=lab, capsize=2)
    for ax, name in zip(axes, ("final position error (m)", "final heading error (rad)", "fall rate")):
        ax.set_xticks(x + 0.4 - w / 2, [f"T={k}s" for k in groups])
        ax.set_title(name, fontsize=9)
    axes[0].legend(fontsize=7)
    return axes


def results_table(evals: dict) -> str:
    """Markdown: one row per (variant, duration group) of single-p2p results."""
    rows = ["| variant | T_c (s) | n | pos err mean (m) | pos err std | heading err mean (rad) | heading err std | falls |",
            "|---|---|---|---|---|---|---|---|"]
    for lab, res in evals.items():
        for g in res["groups"].values():
            rows.append(f"| {lab} | {g['duration_s']:.1f} | {g['n']} | {g['pos_err_mean']:.4f} | {g['pos_err_std']:.4f} | "
                        f"{g['heading_err_mean']:.4f} | {g['heading_err_std']:.4f} | {g['fall_rate']:.3f} |")
    return "\n".join(rows)


# ---------------------------------------------------------------------------------- configs
def repo_root() -> pathlib.Path:
    """The checkout this package runs from (experiments/ and robot_xml/ live there)."""
    return REPO_ROOT


def deterministic(env_cfg):
    """env_cfg with observation/action noise and domain randomization off (rollouts for analysis)."""
    return dataclasses.replace(env_cfg, noise=dataclasses.replace(env_cfg.noise, enabled=False),
                               randomization=dataclasses.replace(env_cfg.randomization, enabled=False))


def policy_config(path, default):
    """The EnvConfig an exported policy was trained with, else `default` (deploy.policy_env_config)."""
    p = pathlib.Path(path) if path is not None else default_policy_path()
    if not p.is_file():
        return default
    from p2p_mjx.deploy import load_policy as load_np, policy_env_config
    return policy_env_config(load_np(p), default)
