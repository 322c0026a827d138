"""Evaluation protocols of REFERENCE.md §10 on the MJX env (jit + vmap over robots).

`single_p2p`: per duration group, each robot stands, receives one random displacement within the
training ranges (velocity range x T_c), then stands again; the error is the final pose against the
target after `settle_s` of standing. The policy is the exported .npz run through JAX (`jax_policy`),
so what is evaluated is exactly what is deployed.
"""
from __future__ import annotations

import dataclasses
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from p2p_mjx.config import EnvConfig
from p2p_mjx.env import P2PEnv
from p2p_mjx.policy_np import NumpyPolicy

DURATIONS = (0.9, 1.8, 2.7, 3.6)
PAPER_SINGLE = {"pos_mean": 0.11, "heading_mean": 0.036, "pos_std": 0.065, "heading_std": 0.025}


def jax_policy(pol: NumpyPolicy):
    """The NumpyPolicy's deterministic forward pass in jax.numpy (float32)."""
    ws = [jnp.asarray(w, jnp.float32) for w in pol.weights]
    bs = [jnp.asarray(b, jnp.float32) for b in pol.biases]
    mean, std = jnp.asarray(pol.obs_mean, jnp.float32), jnp.asarray(pol.obs_std, jnp.float32)
    n, tanh = pol.action_size, pol.distribution == "tanh_normal"

    def f(obs):
        x = (obs - mean) / std
        for i, (w, b) in enumerate(zip(ws, bs)):
            x = x @ w + b
            if i < len(ws) - 1:
                x = jax.nn.elu(x)
        return jnp.tanh(x[..., :n]) if tanh else x

    return f


def _start_scripted(env: P2PEnv, state, xi, T, stand_s: float, tail_T: float):
    """Stand `stand_s`, then move by xi in T, then stand (tail periods of tail_T)."""
    cmd = state.cmd.replace(xi0=jnp.zeros(3), T0=jnp.float32(stand_s), k_timer=jnp.int32(0), k_move=jnp.int32(0))
    state = state.replace(cmd=cmd)
    xis = jnp.stack([xi, jnp.zeros(3)])
    return env.set_script(state, xis, jnp.stack([T, jnp.float32(tail_T)]))


def sample_displacements(key, n: int, T: float, cfg: EnvConfig) -> jax.Array:
    c = cfg.commands
    lo = jnp.array([c.vx_range[0], c.vy_range[0], c.wz_range[0]])
    hi = jnp.array([c.vx_range[1], c.vy_range[1], c.wz_range[1]])
    return jax.random.uniform(key, (n, 3), minval=lo, maxval=hi) * T


def single_p2p(policy_fn, env_cfg: EnvConfig, n_per_group: int = 1000, durations=DURATIONS, stand_s: float = 0.9,
               settle_s: float = 1.0, seed: int = 0) -> dict:
    """Run the single point-to-point protocol; returns per-group summaries and per-robot arrays.

    All groups run in one vmapped rollout (one compile): each robot's pose is read `settle_s` after
    its own move ends, from the logged trajectory."""
    env = P2PEnv(env_cfg, script_len=2)
    w = env.default_weights()
    dt = env.dt
    key = jax.random.PRNGKey(seed)
    k_xi, k_reset = jax.random.split(key)
    Ts = np.repeat(np.asarray(durations, np.float32), n_per_group)
    xis = jnp.concatenate([sample_displacements(k, n_per_group, T, env_cfg)
                           for k, T in zip(jax.random.split(k_xi, len(durations)), durations)])
    k_end = np.round((stand_s + Ts + settle_s) / dt).astype(int)  # pose read after this many steps
    n_steps = int(k_end.max())
    k_start = int(round(stand_s / dt))  # after this many steps the move's targets are set

    @jax.jit
    def rollout(xis, Ts, keys):
        def one(xi, T, k):
            s = _start_scripted(env, env.reset(k), xi, T, stand_s, 3.6)

            def body(s, _):
                s = env.step(s, policy_fn(s.obs["state"]), w)
                return s, (s.data.qpos[:2], s.yaw, s.targets.p_end, s.targets.th_end, s.info["fell"], s.gait.contact)

            _, traj = jax.lax.scan(body, s, None, length=n_steps)
            return traj

        return jax.vmap(one)(xis, Ts, keys)

    xy, yaw, p_end, th_end, fell, contact = jax.device_get(
        rollout(xis, jnp.asarray(Ts), jax.random.split(k_reset, len(Ts))))
    idx = np.arange(len(Ts))
    pos_err = np.linalg.norm(xy[idx, k_end - 1] - p_end[:, k_start - 1], axis=-1)
    head_err = np.abs(yaw[idx, k_end - 1] - th_end[:, k_start - 1])
    fell_any = np.array([fell[i, :k_end[i]].max() for i in idx])
    steps = np.array([np.clip(np.diff(contact[i, :k_end[i]], axis=0), 0, None).sum() for i in idx])  # touch-downs
    out = {"protocol": "single", "n_per_group": n_per_group, "settle_s": settle_s, "stand_s": stand_s, "groups": {}}
    for T in durations:
        g = np.isclose(Ts, T)
        ok = g & (fell_any < 0.5)
        f = (lambda a, fn: float(fn(a[ok])) if ok.any() else float("nan"))
        out["groups"][f"{T:.1f}"] = {
            "duration_s": float(T), "n": int(g.sum()), "fall_rate": float(1 - ok.sum() / g.sum()),
            "pos_err_mean": f(pos_err, np.mean), "pos_err_std": f(pos_err, np.std),
            "heading_err_mean": f(head_err, np.mean), "heading_err_std": f(head_err, np.std),
            "steps_mean": f(steps, np.mean),
            "displacement": np.asarray(xis)[g].tolist(), "pos_err": pos_err[g].tolist(),
            "heading_err": head_err[g].tolist(), "fell": fell_any[g].tolist(),
        }
    return out


def summary_table(res: dict) -> str:
    rows = ["| T_c (s) | pos err mean (m) | pos err std | heading err mean (rad) | heading err std | falls | steps |",
            "|---|---|---|---|---|---|---|"]
    for g in res["groups"].values():
        rows.append(f"| {g['duration_s']:.1f} | {g['pos_err_mean']:.4f} | {g['pos_err_std']:.4f} | "
                    f"{g['heading_err_mean']:.4f} | {g['heading_err_std']:.4f} | {g['fall_rate']:.3f} | {g['steps_mean']:.1f} |")
    return "\n".join(rows)


def write(res: dict, out_dir) -> None:
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(res))
    (out / "table.md").write_text(summary_table(res) + "\n")
