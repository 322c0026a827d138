"""Does the reward prefer the robot that reaches its target? Over-command the policy and score it
against the real target (MJX, CPU or GPU).

    python experiments/command_gain_probe.py --policy P.npz [--gains 1.0 1.3 1.6] [--heading_gain 1.0]
        [--n 16] [--seed 0] [--rescore position=8,position_log=8 velocity=12 ...]

A policy that covers a fraction f < 1 of each commanded displacement can be made to cover more by
showing it g x the displacement (the xy parts of its command observations xi0, xi1 scaled by g in
every history frame, their heading parts by --heading_gain) while the env keeps the true command:
targets, rewards and errors stay those of the true move. For each g this prints the error when the
move's period ends, the progress along the commanded displacement, and the mean reward per moving
step: in total, by group of terms, and per duration group over that group's moving steps (`r`: one
gain that brings the short moves closer may carry the long ones past their targets). If a gain lowers
the error *and* raises the reward, the weights alone do not explain the short stride; if it lowers
the error but also the reward, the weights themselves favour it. `--rescore` scores the same rollouts
under other reward weights (each a comma-separated list of NAME=VALUE changes to the policy's own
weights; no new rollouts) and prints each gain's reward relative to the first gain's, in total and
per duration group: which weights would make arriving pay? A diagnostic only: an over-commanded
policy is not the policy's accuracy.

Moves: n per duration group (0.9, 1.8, 2.7, 3.6 s), velocities drawn from the training ranges (the
policy's own command config), seed-fixed; noise and randomization off (analysis.deterministic).
"""
from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from p2p_mjx import analysis, geometry, rewards
from p2p_mjx import observations as obs_lib  # the actor frame layout
from p2p_mjx.config import EnvConfig
from p2p_mjx.deploy import load_policy, policy_env_config
from p2p_mjx.env import P2PEnv
from p2p_mjx.evaluate import DURATIONS as GROUPS, jax_policy

TRACKING = ("position", "position_log", "position_coarse", "velocity", "velocity_coarse", "heading", "yaw_rate")
GAIT = ("contact_pattern", "swing_height", "swing_vz", "swing_vxy", "vleg_symmetry", "vleg_progress", "hip_default")
# s*xi0 = frame[4:7], s*xi1 = frame[7:10] (observations.ACTOR_LAYOUT: u = 4 clocks, xi0, xi1; (px, py, th))
XY, TH = np.array([4, 5, 7, 8]), np.array([6, 9])


def sample_moves(cfg: EnvConfig, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    c, rng = cfg.commands, np.random.default_rng(seed)
    T = np.repeat(np.asarray(GROUPS, np.float32), n)
    v = np.stack([rng.uniform(*c.vx_range, T.size), rng.uniform(*c.vy_range, T.size),
                  rng.uniform(*c.wz_range, T.size)], axis=1)
    return (v * T[:, None]).astype(np.float32), T


def make_run(env: P2PEnv, pol, n_steps: int, stand_s: float = 0.9):
    """jit(vmap(run(key, xi, T, g_xy, g_heading))) over robots (gains shared): stand, one move, stand;
    per-step logs, the reward context included (for rescoring)."""
    f, w = jax_policy(pol), {k: jnp.float32(v) for k, v in dict(env.default_weights()).items()}

    def run(key, xi, T, g, g_th):
        s = analysis.scripted_start(env, key, jnp.stack([xi, jnp.zeros(3)]), jnp.stack([T, jnp.float32(0.9)]), stand_s)

        def body(s, _):
            o = s.obs["state"].reshape(obs_lib.ACTOR_FRAMES, obs_lib.ACTOR_DIM)
            a = f(o.at[:, XY].multiply(g).at[:, TH].multiply(g_th).reshape(-1))
            s, ctx = env.step_with_context(s, a, w)
            out = {k: s.metrics[k] for k in ("move_end/count", "move_end/position", "move_end/heading",
                                              "standing", "fell")}
            out["terms"] = {k: s.metrics[f"reward/{k}"] for k in rewards.REWARDS}
            out["total"], out["pos"], out["quat"] = s.reward, s.data.qpos[:2], s.data.qpos[3:7]
            out["ctx"] = ctx
            return s, out

        return jax.lax.scan(body, s, None, length=n_steps)[1]

    return jax.jit(jax.vmap(run, in_axes=(0, 0, 0, None, None)))


def parse_rescore(spec: str, base: dict) -> dict:
    """'a=1,b=2' -> base with a, b replaced; unknown names and bad values are errors."""
    w = dict(base)
    for kv in spec.split(","):
        name, sep, val = kv.partition("=")
        try:
            if not sep or name not in base:
                raise ValueError
            w[name] = float(val)
        except ValueError:
            raise ValueError(f"--rescore {spec!r}: expected NAME=VALUE pairs of reward terms and numbers, "
                             f"got {kv!r}") from None
    return w


# analysis.recompute's function (over steps) vmapped over robots: weights are data, one compile
_rescore = jax.jit(jax.vmap(analysis.recompute_fn(), (0, None, None)))


def summarize(L: dict, xis: np.ndarray, T: np.ndarray, stand_steps: int) -> dict:
    end = np.argmax(L["move_end/count"] > 0.5, axis=1)  # the step the move's period ended
    i = np.arange(len(T))
    pos_err, head_err = L["move_end/position"][i, end], L["move_end/heading"][i, end]
    start, stop = L["pos"][i, stand_steps - 1], L["pos"][i, end]
    yaw0 = geometry.yaw_of_mat(geometry.quat_to_mat(L["quat"][i, stand_steps - 1]))  # the command's frame
    d_cmd = np.einsum("nij,nj->ni", geometry.rot_z(yaw0)[:, :2, :2], xis[:, :2])  # world frame
    dist = np.linalg.norm(d_cmd, axis=1)
    progress = np.sum((stop - start) * d_cmd, axis=1) / np.maximum(dist, 1e-6) ** 2
    moving = (L["standing"] < 0.5) & (np.arange(L["total"].shape[1])[None] <= end[:, None])

    def per_step(x, rows=True):  # rows: (n, 1) bool, which robots (default all)
        return float(np.sum(x * moving * rows) / np.sum(moving * rows))

    groups = {"tracking": TRACKING, "gait": GAIT}
    out = {"fell": float(np.mean(L["fell"].max(axis=1) > 0.5)), "reward_total": per_step(L["total"]),
           **{f"reward_{g}": per_step(sum(L["terms"][k] for k in ks if k in L["terms"])) for g, ks in groups.items()}}
    out["reward_other"] = per_step(sum(v for k, v in L["terms"].items()
                                       if k not in TRACKING + GAIT))
    for Tg in GROUPS:
        m = np.isclose(T, Tg)
        if not m.any():
            out[f"{Tg}"] = {"position": np.nan, "heading": np.nan, "progress": np.nan, "reward": np.nan}
            continue
        out[f"{Tg}"] = {"position": float(pos_err[m].mean()), "heading": float(head_err[m].mean()),
                        "progress": float(np.sum(progress[m] * dist[m]) / np.sum(dist[m])),
                        "reward": per_step(L["total"], m[:, None])}  # this group's moving steps only
    return out


def _relative(rows: list, pick) -> str:
    """'gain g value (+x %)' for each (gain, summary) row, relative to the first gain's value."""
    r0 = pick(rows[0][1])
    return "  ".join(f"gain {g:.2f} {pick(v):.4f} ({100 * (pick(v) / r0 - 1):+.1f} %)" for g, v in rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True)
    p.add_argument("--gains", type=float, nargs="+", default=[1.0, 1.3, 1.6])
    p.add_argument("--heading_gain", type=float, default=1.0, help="the same for the heading command")
    p.add_argument("--n", type=int, default=16, help="moves per duration group")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rescore", nargs="*", default=[], metavar="NAME=V,..",
                   help="other reward weights to score the same rollouts with")
    a = p.parse_args(argv)
    if a.n <= 0 or a.heading_gain <= 0 or any(g <= 0 for g in a.gains):
        p.error("--n, --heading_gain and every --gains value must be > 0")
    pol = load_policy(a.policy)
    cfg = analysis.deterministic(policy_env_config(pol))
    env = P2PEnv(cfg, script_len=2)
    base = {k: float(v) for k, v in dict(env.default_weights()).items()}
    try:
        alt = {r: parse_rescore(r, base) for r in a.rescore}
    except ValueError as e:
        p.error(str(e))
    rescored = {r: [] for r in alt}
    xis, T = sample_moves(cfg, a.n, a.seed)
    stand = int(round(0.9 / env.dt))
    run = make_run(env, pol, n_steps=stand + int(round(max(GROUPS) / env.dt)) + 10)
    keys = jax.random.split(jax.random.PRNGKey(a.seed), len(T))
    print(f"{len(T)} moves, xy gains {a.gains}, heading gain {a.heading_gain}; error / progress when the "
          "period ends; reward per moving step")
    for g in a.gains:
        out = run(keys, jnp.asarray(xis), jnp.asarray(T), jnp.float32(g), jnp.float32(a.heading_gain))
        ctx = out.pop("ctx")
        L = jax.device_get(out)
        s = summarize(L, xis, T, stand)
        for r, w in alt.items():  # scored by summarize, as the trained weights are
            L2 = {**L, "total": np.asarray(_rescore(ctx, {k: jnp.float32(v) for k, v in w.items()},
                                                    jnp.float32(env.dt))[0])}
            rescored[r].append((g, summarize(L2, xis, T, stand)))
        per = "  ".join(f"{Tg}s {s[str(Tg)]['position']:.3f} m {s[str(Tg)]['heading']:.3f} rad "
                        f"prog {s[str(Tg)]['progress']:.2f} r {s[str(Tg)]['reward']:.4f}" for Tg in GROUPS)
        print(f"gain {g:.2f}: {per} | reward {s['reward_total']:.4f} (tracking {s['reward_tracking']:.4f}, "
              f"gait {s['reward_gait']:.4f}, other {s['reward_other']:.4f}) | fell {s['fell']:.2f}")
    for r, rows in rescored.items():
        print(f"rescored {r}: " + _relative(rows, lambda v: v["reward_total"]))
        for Tg in GROUPS:
            print(f"  {Tg} s moves: " + _relative(rows, lambda v: v[str(Tg)]["reward"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
