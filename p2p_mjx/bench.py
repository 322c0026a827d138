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


def bench_env(sizes, steps: int, env_cfg=None) -> list[dict]:
    """Compile the step for every size concurrently (XLA compiles in parallel threads), then time
    each size in turn. Returns one dict per size."""
    import concurrent.futures

    import jax
    import jax.numpy as jnp

    from p2p_mjx.config import EnvConfig
    from p2p_mjx.env import P2PEnv

    env = P2PEnv(env_cfg or EnvConfig())
    w = env.default_weights()

    def one(s, a, w):
        return env.auto_reset(env.step(s, a, w))

    key = jax.random.PRNGKey(0)
    reset = jax.jit(jax.vmap(env.reset))

    def compile_size(n):
        t0 = time.perf_counter()
        s = jax.eval_shape(reset, jax.random.split(key, n))
        a = jax.ShapeDtypeStruct((n, env.action_size), jnp.float32)
        step = jax.jit(jax.vmap(one, in_axes=(0, 0, None))).lower(s, a, w).compile()
        r = jax.jit(jax.vmap(env.reset)).lower(jax.random.split(key, n)).compile()
        return step, r, time.perf_counter() - t0

    with concurrent.futures.ThreadPoolExecutor(max_workers=len(sizes)) as ex:
        compiled = list(ex.map(compile_size, sizes))
    out = []
    for n, (step, rst, compile_s) in zip(sizes, compiled):
        s = rst(jax.random.split(key, n))
        acts = 0.3 * jax.random.normal(key, (steps, n, env.action_size))  # small exploratory actions
        s = step(s, acts[0], w)
        jax.block_until_ready(s)
        t0 = time.perf_counter()
        for i in range(steps):
            s = step(s, acts[i], w)
        jax.block_until_ready(s)
        dt = time.perf_counter() - t0
        sps = n * steps / dt
        out.append({"num_envs": n, "policy_steps_per_s": round(sps), "physics_steps_per_s": round(sps * env.cfg.substeps),
                    "compile_s": round(compile_s, 1), "device": str(jax.devices()[0].device_kind),
                    "iterations": int(env.mj_model.opt.iterations), "ls_iterations": int(env.mj_model.opt.ls_iterations),
                    "fell_fraction": round(float(jnp.mean(s.info["fell"])), 3)})
    return out


def run(args):
    from p2p_mjx.config import load_gin

    env_cfg, _ = load_gin(args.gin, args.gin_param)
    if any(n <= 0 for n in args.num_envs):
        from p2p_mjx.errors import UserError
        raise UserError(f"--num-envs: expected positive sizes, got {args.num_envs}")
    for r in bench_env(args.num_envs, args.steps, env_cfg):
        line = json.dumps(r)
        print(line, flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(line + "\n")
