"""`p2p-mjx sweep`: train K reward-weight variants of one config in one vmapped program.

  p2p-mjx sweep --gin experiments/configs/smoke.gin --vary position_log=0,4 --vary stop=0,5 \
      --run_dir runs/sweep1 [--mode product|zip] [--seeds 0,1] [--num_updates N] [--max_minutes M]
  p2p-mjx sweep --gin experiments/configs/fast.gin --drop position_log,velocity,stop,action_filter --run_dir runs/abl
  p2p-mjx sweep --gin experiments/configs/fast_coarse_free_swing.gin --init_from runs/freeswing \
      --vary position_log=4,8 --run_dir runs/finetune   # every variant starts from a trained run
  p2p-mjx sweep --resume --run_dir runs/sweep1 [--num_updates N] [--max_minutes M]

K = (settings of --vary: cartesian product, or zip) x (seeds). Each variant is written as an
ordinary run directory RUN_DIR/<name>/ (export, plot, evaluate it like any run); RUN_DIR/sweep.json
lists the variants. See p2p_mjx/sweep.py and docs/SWEEPS.md.
"""
from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gin", action="extend", nargs="+", default=[], metavar="FILE",
                   help="gin config file(s), e.g. experiments/configs/stage1.gin (several, or the flag repeated)")
    p.add_argument("--gin_param", action="extend", nargs="+", default=[], metavar="K=V",
                   help="extra gin bindings, e.g. PPOConfig.num_envs=1024 (several per flag, or the flag repeated)")
    p.add_argument("--vary", action="append", default=[], metavar="NAME=v1,v2,...",
                   help="a RewardWeights field (position or RewardWeights.position) and its values (repeatable)")
    p.add_argument("--drop", metavar="NAME,NAME,...",
                   help="ablation: the config's weights plus one variant per NAME with that weight set to 0 "
                        "(instead of --vary)")
    p.add_argument("--mode", choices=("product", "zip"), default="product",
                   help="combine several --vary lists as a cartesian product (default) or side by side")
    p.add_argument("--seeds", metavar="S1,S2,...",
                   help="run every setting once per seed (default: PPOConfig.seed only)")
    p.add_argument("--run_dir", required=True, help="sweep directory: sweep.json + one run directory per variant")
    p.add_argument("--num_updates", type=int, help="updates per variant (default: PPOConfig.num_updates)")
    p.add_argument("--max_minutes", type=float, help="stop cleanly after this many minutes, every variant checkpointed")
    p.add_argument("--init_from", metavar="RUN_DIR",
                   help="every variant starts from this finished run's params, normalizer and Adam moments "
                        "(as `train --init_from`; a fresh sweep's config and learning rate)")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep in --run_dir (its saved variants and configs; no --gin/--vary)")
    p.add_argument("--no_progress", action="store_true", help="no progress bar")


def variants(env_cfg, vary_specs, mode: str, seeds_arg: str | None, default_seed: int, drop: str | None = None):
    """(names, RewardWeights list, seeds) of the CLI's variants (settings x seeds, seed fastest).
    drop: 'a,b' -> the base weights and one variant per term with its weight zeroed (no --vary)."""
    from p2p_mjx import sweep
    from p2p_mjx.config import ConfigError
    if drop is not None:
        if vary_specs:
            raise ConfigError("--drop and --vary: give one or the other")
        terms = [t.strip().removeprefix("RewardWeights.") for t in drop.split(",") if t.strip()]
        if not terms:
            raise ConfigError(f"--drop {drop!r}: expected reward term names separated by commas")
        settings = sweep.ablation_settings(env_cfg.rewards, terms)
    else:
        vary = [sweep.parse_vary(s) for s in vary_specs]
        settings = sweep.grid(env_cfg.rewards, vary, mode)
        terms = [n for n, _ in vary]
    inert = sweep.inert_terms(env_cfg)
    for t in terms:
        if t in inert:
            raise ConfigError(f"{'--drop' if drop is not None else '--vary'} {t}: {inert[t]}")
    if seeds_arg:
        try:
            seeds = [int(s) for s in seeds_arg.split(",") if s.strip()]
        except ValueError:
            raise ConfigError(f"--seeds {seeds_arg!r}: expected integers separated by commas") from None
    else:
        seeds = [default_seed]
    names, ws, ss = [], [], []
    for label, w in settings:
        for s in seeds:
            names.append(label if len(seeds) == 1 else f"{label}_seed={s}")
            ws.append(w)
            ss.append(s)
    return names, ws, ss


def _report(r) -> None:
    for v in r.variants:
        last = v.history[-1] if v.history else {}
        state = f"diverged at update {v.diverged_at}" if v.diverged_at else "ok"
        print(f"  {v.run_dir}: {state}; reward/step {last.get('reward/total', float('nan')):.4g}")
    tail = "; stopped at the time limit, continue with --resume" if r.stopped == "time" else ""
    print(f"{r.run_dir}: {r.update} updates x {len(r.variants)} variants in {r.wall_s:.1f} s{tail}")


def run(args) -> int:
    from p2p_mjx.cli import UserError
    from p2p_mjx.config import load_gin

    if args.max_minutes is not None and args.max_minutes <= 0:
        raise UserError(f"--max_minutes: expected > 0, got {args.max_minutes}")
    if args.resume:
        if args.gin or args.gin_param or args.vary or args.seeds or args.drop or args.init_from:
            raise UserError("--resume continues the sweep's saved variants; "
                            "drop --gin/--gin_param/--vary/--drop/--seeds/--init_from")
        from p2p_mjx.sweep import resume_args, train_sweep
        a = resume_args(args.run_dir)
        saved = a.pop("num_updates")
        target = args.num_updates if args.num_updates is not None else saved
        print(f"sweep: resuming {len(a['names'])} variants in one program: {', '.join(a['names'])}")
        r = train_sweep(num_updates=target, run_dir=args.run_dir, progress=not args.no_progress, resume=True,
                        max_minutes=args.max_minutes, **a)
        _report(r)
        return 0
    if not args.gin and not args.gin_param:
        raise UserError("give a config: --gin experiments/configs/stage1.gin (or --gin_param K=V)")
    if not args.vary and not args.drop:
        raise UserError("give at least one --vary NAME=v1,v2,... (NAME a RewardWeights field), or --drop NAME,...")
    env_cfg, ppo_cfg = load_gin(args.gin, args.gin_param)
    names, ws, seeds = variants(env_cfg, args.vary, args.mode, args.seeds, ppo_cfg.seed, args.drop)
    print(f"sweep: {len(names)} variants in one program: {', '.join(names)}")

    from p2p_mjx.sweep import train_sweep  # jax import after argument checks: bad input fails fast
    r = train_sweep(env_cfg, ppo_cfg, ws, args.num_updates, seeds, run_dir=args.run_dir, names=names,
                    progress=not args.no_progress, max_minutes=args.max_minutes, init_from=args.init_from)
    _report(r)
    return 0
