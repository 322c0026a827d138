"""`p2p-mjx train`: gin-configured PPO training into a run directory (resumable, time-limited)."""
from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gin", action="append", default=[], metavar="FILE",
                   help="gin config file(s), e.g. experiments/configs/stage1.gin (repeatable)")
    p.add_argument("--gin_param", action="append", default=[], metavar="K=V",
                   help="extra gin binding, e.g. PPOConfig.num_envs=1024 (repeatable)")
    p.add_argument("--run_dir", required=True, help="where checkpoints, config.json and logs go")
    p.add_argument("--resume", action="store_true", help="continue RUN_DIR from its last checkpoint")
    p.add_argument("--init_from", metavar="DIR", help="start from another run's params + normalizer (stage 2)")
    p.add_argument("--max_minutes", type=float, help="stop cleanly (with a checkpoint) after this wall-clock")
    p.add_argument("--num_updates", type=int, help="total updates to reach (default: PPOConfig.num_updates)")
    p.add_argument("--no_progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from p2p_mjx.cli import UserError
    from p2p_mjx.config import load_gin

    if args.resume and (args.gin or args.gin_param or args.init_from):
        raise UserError("--resume continues with the run's saved config; drop --gin/--gin_param/--init_from")
    env_cfg = ppo_cfg = None
    if not args.resume:
        if not args.gin and not args.gin_param:
            raise UserError("give a config: --gin experiments/configs/stage1.gin (or --gin_param K=V)")
        env_cfg, ppo_cfg = load_gin(args.gin, args.gin_param)

    from p2p_mjx.train import train  # jax import after argument checks: bad input fails fast
    r = train(args.run_dir, env_cfg, ppo_cfg, resume=args.resume, init_from=args.init_from,
              max_minutes=args.max_minutes, num_updates=args.num_updates, progress=not args.no_progress)
    last = r.history[-1] if r.history else {}
    msg = "stopped at the time limit; continue with --resume" if r.stopped == "time" else "finished"
    print(f"{r.run_dir}: {msg} at update {r.update} ({r.env_steps:.3g} env steps); "
          f"reward/step {last.get('reward/total', float('nan')):.4g}")
    return 0
