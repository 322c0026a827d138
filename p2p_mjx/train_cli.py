"""`p2p-mjx train`: gin-configured PPO training into a run directory (resumable, time-limited).

`--distributed`: one process per host (or per GPU), all started with the same arguments; see
docs/DISTRIBUTED.md and p2p_mjx/distributed.py."""
from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gin", action="extend", nargs="+", default=[], metavar="FILE",
                   help="gin config file(s), e.g. experiments/configs/stage1.gin (several, or the flag repeated)")
    p.add_argument("--gin_param", action="extend", nargs="+", default=[], metavar="K=V",
                   help="extra gin bindings, e.g. PPOConfig.num_envs=1024 (several per flag, or the flag repeated)")
    p.add_argument("--run_dir", required=True, help="where checkpoints, config.json and logs go")
    p.add_argument("--resume", action="store_true", help="continue RUN_DIR from its last checkpoint")
    p.add_argument("--init_from", metavar="DIR", help="start from another run's params, normalizer and Adam moments, with this config (stage 2)")
    p.add_argument("--max_minutes", type=float, help="stop cleanly (with a checkpoint) after this wall-clock")
    p.add_argument("--num_updates", type=int, help="total updates to reach (default: PPOConfig.num_updates)")
    p.add_argument("--no_progress", action="store_true", help="no progress bar")
    p.add_argument("--keep_checkpoints", type=int, default=2, metavar="N",
                   help="keep the newest N checkpoints on disk (0: every one; default 2)")
    g = p.add_argument_group("multi-process (multi-host / multi-GPU) training")
    g.add_argument("--distributed", action="store_true",
                   help="initialize jax.distributed and train over the devices of all processes; "
                        "start every process with the same arguments (process 0 writes all files)")
    g.add_argument("--coordinator", metavar="HOST:PORT",
                   help="process 0's address (default: $JAX_COORDINATOR_ADDRESS or cluster detection)")
    g.add_argument("--num_processes", type=int, metavar="N",
                   help="number of processes (default: $JAX_NUM_PROCESSES / $JAX_PROCESS_COUNT or cluster detection)")
    g.add_argument("--process_id", type=int, metavar="I",
                   help="this process's index, 0..N-1 (default: $JAX_PROCESS_ID / $JAX_PROCESS_INDEX or cluster detection)")
    g.add_argument("--init_timeout", type=int, default=300, metavar="S",
                   help="seconds to wait for all processes to connect (default 300)")


def run(args) -> int:
    from p2p_mjx.cli import UserError
    from p2p_mjx.config import load_gin

    if args.resume and (args.gin or args.gin_param or args.init_from):
        raise UserError("--resume continues with the run's saved config; drop --gin/--gin_param/--init_from")
    if not args.resume and not args.gin and not args.gin_param:
        raise UserError("give a config: --gin experiments/configs/stage1.gin (or --gin_param K=V)")
    given = [f for f in ("coordinator", "num_processes", "process_id") if getattr(args, f, None) is not None]
    if given and not args.distributed:
        raise UserError(f"--{' --'.join(given)}: only with --distributed")
    if args.distributed:  # before any JAX computation: afterwards jax.devices() spans all processes
        from p2p_mjx import distributed
        distributed.initialize(args.coordinator, args.num_processes, args.process_id, timeout_s=args.init_timeout)
    env_cfg = ppo_cfg = None
    if not args.resume:
        env_cfg, ppo_cfg = load_gin(args.gin, args.gin_param)

    import jax

    from p2p_mjx.train import train  # jax import after argument checks: bad input fails fast
    r = train(args.run_dir, env_cfg, ppo_cfg, resume=args.resume, init_from=args.init_from,
              max_minutes=args.max_minutes, num_updates=args.num_updates, progress=not args.no_progress,
              keep_checkpoints=args.keep_checkpoints)
    if jax.process_index() != 0:
        return 0
    last = r.history[-1] if r.history else {}
    msg = "stopped at the time limit; continue with --resume" if r.stopped == "time" else "finished"
    tail = (f"reward/step {last['reward/total']:.4g}" if "reward/total" in last
            else "no update to do (raise --num_updates to continue)")
    print(f"{r.run_dir}: {msg} at update {r.update} ({r.env_steps:.3g} env steps); {tail}")
    return 0
