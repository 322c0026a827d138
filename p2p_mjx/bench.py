"""`p2p-mjx bench env|reward|sweep|contact`: throughput of the full environment step (physics + commands
+ rewards + observations + auto-reset), vmapped over N robots, after one compile; the reward signal of
random actions; K variants in one program vs K runs; the contact model's sink per cone and friction."""
from __future__ import annotations

import json
import math
import time


def add_arguments(p):
    p.add_argument("what", choices=["env", "reward", "sweep", "contact"],
                   help="env: step throughput; reward: mean reward per step under random actions of --stds; "
                        "sweep: K --vary variants in one program vs the same K runs one after another; "
                        "contact: how deep a standing robot's feet sink into the floor per cone type and --mu")
    p.add_argument("--stds", type=float, nargs="+", default=[1.0, 0.5, 0.3], help="(reward) action stds")
    p.add_argument("--num-envs", "--num_envs", type=int, nargs="+", default=[4096], dest="num_envs")
    p.add_argument("--steps", type=int, default=50, help="timed policy steps per size (after compile)")
    p.add_argument("--gin", action="extend", nargs="+", default=[], help="gin files (default: stage-1 defaults)")
    p.add_argument("--gin_param", action="extend", nargs="+", default=[], metavar="K=V")
    p.add_argument("--out", default=None, help="append JSON lines here")
    p.add_argument("--vary", action="append", default=[], metavar="NAME=v1,v2,...",
                   help="(sweep) a RewardWeights field and its values, as `p2p-mjx sweep` (repeatable)")
    p.add_argument("--num_updates", type=int, default=10, help="(sweep) updates per variant")
    p.add_argument("--run_dir", default=None, help="(sweep) where both trainings write (default: a temp dir)")
    p.add_argument("--mu", type=float, nargs="+", default=[0.1, 1.0, 3.0], help="(contact) ground frictions")


def bench_env(sizes, steps: int, env_cfg=None, env=None):
    """Yield one dict per size as soon as it is measured: compile that size's step (and reset),
    then time `steps` policy steps, each one jitted call from Python, as MuJoCo Playground's harness
    does. Sizes are done one after another, so a job killed by its time limit keeps the rows already
    printed (compiling several sizes in parallel threads was no faster on the GPU machine)."""
    import jax
    import jax.numpy as jnp

    from p2p_mjx.config import EnvConfig
    from p2p_mjx.env import P2PEnv
    from p2p_mjx.robot import cone_name

    if env is None:  # `env`: one with P2PEnv's contract (tests)
        env = P2PEnv(env_cfg or EnvConfig())
    w = env.default_weights()

    def one(s, a, w):
        return env.auto_reset(env.step(s, a, w))

    key = jax.random.PRNGKey(0)
    for n in sizes:
        t0 = time.perf_counter()
        keys = jax.random.split(key, n)
        rst = jax.jit(jax.vmap(env.reset)).lower(keys).compile()
        s = rst(keys)
        a = jax.ShapeDtypeStruct((n, env.action_size), jnp.float32)
        step = jax.jit(jax.vmap(one, in_axes=(0, 0, None))).lower(s, a, w).compile()
        compile_s = time.perf_counter() - t0
        acts = 0.3 * jax.random.normal(key, (steps, n, env.action_size))  # small exploratory actions
        s = step(s, acts[0], w)
        jax.block_until_ready(s)
        t0 = time.perf_counter()
        for i in range(steps):
            s = step(s, acts[i], w)
        jax.block_until_ready(s)
        dt = time.perf_counter() - t0
        sps = n * steps / dt
        yield {"num_envs": n, "policy_steps_per_s": round(sps), "physics_steps_per_s": round(sps * env.cfg.substeps),
               "compile_s": round(compile_s, 1), "device": str(jax.devices()[0].device_kind),
               "iterations": int(env.mj_model.opt.iterations), "ls_iterations": int(env.mj_model.opt.ls_iterations),
               "cone": cone_name(env.mj_model),
               "fell_fraction": round(float(jnp.mean(s.info["fell"])), 3)}


def stand_penetration_mm(mu: float, cone: str | None = None, seconds: float = 3.0, kp_scale: float = 3.0) -> dict:
    """CPU MuJoCo: the robot starts at the default pose on the floor and a joint PD (the data sheet's
    gains with kp x kp_scale, which can hold the pose) keeps it there, with foot and floor friction
    set to `mu` as the randomization does. Returns the deepest foot-floor penetration (mm) over the
    run and its mean over all but the first second (the steady sink), plus the final base height."""
    import mujoco
    import numpy as np

    from p2p_mjx.robot import CONES, cone_name, hold_pd, load_model, robot_spec
    spec, m = robot_spec(), load_model()
    if cone is not None:
        m.opt.cone = CONES[cone]
    m.geom_friction[list(spec.foot_geom_ids) + [spec.floor_geom_id], 0] = mu
    d = mujoco.MjData(m)
    d.qpos[:] = spec.default_qpos_full()
    depth, n = [], int(round(seconds / m.opt.timestep))
    for _ in range(n):
        d.ctrl[:] = hold_pd(spec, d.qpos[7:], d.qvel[6:], kp_scale)
        mujoco.mj_step(m, d)
        depth.append(max([-d.contact[i].dist for i in range(d.ncon)] + [0.0]))
    skip = int(round(1.0 / m.opt.timestep))
    return {"cone": cone_name(m), "mu": mu,
            "max_mm": round(1000 * max(depth), 2), "steady_mm": round(1000 * float(np.mean(depth[skip:])), 2),
            "base_z_end": round(float(d.qpos[2]), 4)}


def reward_signal(stds, num_envs: int = 64, steps: int = 60, env_cfg=None) -> list[dict]:
    """Mean total reward per policy step (and the largest penalties) under Gaussian random actions:
    how much learning signal an initial policy of that action std gets from the clipped total."""
    import jax
    import jax.numpy as jnp

    from p2p_mjx.config import EnvConfig
    from p2p_mjx.env import P2PEnv

    env = P2PEnv(env_cfg or EnvConfig())
    w = env.default_weights()
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(lambda s, a, w: env.auto_reset(env.step(s, a, w)), in_axes=(0, 0, None)))
    out = []
    for sd in stds:
        s = reset(jax.random.split(jax.random.PRNGKey(0), num_envs))
        k = jax.random.PRNGKey(1)
        tot, terms = 0.0, {}
        for _ in range(steps):
            k, kk = jax.random.split(k)
            s = step(s, sd * jax.random.normal(kk, (num_envs, env.action_size)), w)
            tot += float(jnp.mean(s.reward))
            for t in ("action_filter", "action_rate"):
                terms[t] = terms.get(t, 0.0) + float(jnp.mean(s.metrics[f"reward/{t}"]))
        out.append({"action_std": sd, "reward_per_step": round(tot / steps, 4),
                    **{f"reward/{t}": round(v / steps, 4) for t, v in terms.items()}, "num_envs": num_envs})
    return out


def _rate(x: float) -> int | None:
    """Rounded steps/s; None where none was measured (a run of one update has only the compiling one)."""
    return None if not math.isfinite(x) else round(x)


def bench_sweep(env_cfg, ppo_cfg, names, weight_list, seeds, num_updates: int, run_dir, env=None) -> dict:
    """Wall-clock of K reward-weight variants trained in one vmapped program (`sweep.train_sweep`)
    vs the same K runs trained one after another with `train` in the same process. The sequential
    runs share one compilation (weights are data), so the comparison is not inflated by K compiles;
    both totals include their compiles, and the first update's time (compile + 1 update) is given too.
    The steady rates (env steps/s from the first update to the last, the final checkpoint excluded) say
    what a long sweep gains; at a few updates the totals are mostly compile and checkpoint writing."""
    import dataclasses
    import pathlib

    import jax

    from p2p_mjx import sweep
    from p2p_mjx.train import make_env, train

    ws = list(weight_list)
    run_dir = pathlib.Path(run_dir)
    env = env if env is not None else make_env(env_cfg)  # `env`: one with P2PEnv's contract (tests)
    t0 = time.perf_counter()
    res = sweep.train_sweep(env_cfg, ppo_cfg, ws, num_updates, seeds=seeds, run_dir=run_dir / "one_program",
                            names=names, env=env, progress=False)
    one = time.perf_counter() - t0
    first_seq, rate_seq, t0 = [], [], time.perf_counter()
    for n, w, sd in zip(names, ws, seeds):
        r = train(run_dir / "sequential" / n, env_cfg, dataclasses.replace(ppo_cfg, seed=sd), num_updates=num_updates,
                  env=env, weights=sweep.as_weights(w), progress=False, tensorboard=False)
        first_seq.append(r.history[0]["wall_s"])
        rate_seq.append(r.history[-1]["env_steps_per_s"])
    seq = time.perf_counter() - t0
    return {"K": len(names), "variants": names, "num_envs_per_variant": ppo_cfg.num_envs, "num_updates": num_updates,
            "one_program_s": round(one, 2), "sequential_s": round(seq, 2), "speedup": round(seq / one, 2),
            "one_program_first_update_s": round(res.variants[0].history[0]["wall_s"], 1),
            "sequential_first_update_s": [round(x, 1) for x in first_seq],
            "one_program_steady_steps_per_s": _rate(res.variants[0].history[-1]["env_steps_per_s"]),
            "sequential_steady_steps_per_s": [_rate(x) for x in rate_seq],
            "device": str(jax.devices()[0].device_kind)}


def _emit(row: dict, out) -> None:
    """Print one JSON line and append it to `out` (when given)."""
    line = json.dumps(row)
    print(line, flush=True)
    if out:
        with open(out, "a") as f:
            f.write(line + "\n")


def run(args):
    from p2p_mjx.config import load_gin

    env_cfg, ppo_cfg = load_gin(args.gin, args.gin_param)
    if args.what == "sweep":
        import tempfile

        from p2p_mjx.errors import UserError
        if not args.vary:
            raise UserError("bench sweep: give at least one --vary NAME=v1,v2,...")
        if args.num_updates <= 0:
            raise UserError(f"--num_updates: expected > 0, got {args.num_updates}")
        from p2p_mjx.sweep_cli import variants
        names, ws, seeds = variants(env_cfg, args.vary, "product", None, ppo_cfg.seed)
        with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
            r = bench_sweep(env_cfg, ppo_cfg, names, ws, seeds, args.num_updates, args.run_dir or tmp)
        _emit(r, args.out)
        return
    if args.what == "contact":
        for cone in ("elliptic", "pyramidal"):
            for mu in args.mu:
                _emit(stand_penetration_mm(mu, cone), args.out)
        return
    if args.what == "reward":
        for r in reward_signal(args.stds, env_cfg=env_cfg):
            print(json.dumps(r), flush=True)
        return
    if any(n <= 0 for n in args.num_envs):
        from p2p_mjx.errors import UserError
        raise UserError(f"--num-envs: expected positive sizes, got {args.num_envs}")
    for r in bench_env(args.num_envs, args.steps, env_cfg):
        _emit(r, args.out)
