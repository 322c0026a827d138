"""`p2p-mjx bench env`: throughput of the full environment step (physics + commands + rewards +
observations + auto-reset), vmapped over N robots, after one compile."""
from __future__ import annotations

import json
import time


def add_arguments(p):
    p.add_argument("what", choices=["env"], help="what to benchmark")
    p.add_argument("--num-envs", "--num_envs", type=int, nargs="+", default=[4096], dest="num_envs")
    p.add_argument("--steps", type=int, default=50, help="timed policy steps per size (after compile)")
    p.add_argument("--gin", nargs="*", default=[], help="gin files (default: stage-1 defaults)")
    p.add_argument("--gin_param", nargs="*", default=[])
    p.add_argument("--out", default=None, help="append JSON lines here")


def bench_env(num_envs: int, steps: int, env_cfg=None) -> dict:
    import jax
    import jax.numpy as jnp

    from p2p_mjx.config import EnvConfig
    from p2p_mjx.env import P2PEnv

    env = P2PEnv(env_cfg or EnvConfig())
    w = env.default_weights()

    def one(s, a, w):
        return env.auto_reset(env.step(s, a, w))

    step = jax.jit(jax.vmap(one, in_axes=(0, 0, None)))
    reset = jax.jit(jax.vmap(env.reset))
    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    s = reset(jax.random.split(key, num_envs))
    acts = 0.3 * jax.random.normal(key, (steps, num_envs, env.action_size))  # small exploratory actions
    s = step(s, acts[0], w)
    jax.block_until_ready(s)
    compile_s = time.perf_counter() - t0
    s = step(s, acts[1], w)
    jax.block_until_ready(s)
    t0 = time.perf_counter()
    for i in range(steps):
        s = step(s, acts[i], w)
    jax.block_until_ready(s)
    dt = time.perf_counter() - t0
    sps = num_envs * steps / dt
    return {"num_envs": num_envs, "policy_steps_per_s": round(sps), "physics_steps_per_s": round(sps * env.cfg.substeps),
            "compile_s": round(compile_s, 1), "device": str(jax.devices()[0].device_kind),
            "fell_fraction": round(float(jnp.mean(s.info["fell"])), 3)}


def run(args):
    from p2p_mjx.config import load_gin

    env_cfg, _ = load_gin(args.gin, args.gin_param)
    for n in args.num_envs:
        if n <= 0:
            from p2p_mjx.errors import UserError
            raise UserError(f"--num-envs: expected positive sizes, got {n}")
        r = bench_env(n, args.steps, env_cfg)
        line = json.dumps(r)
        print(line, flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(line + "\n")
