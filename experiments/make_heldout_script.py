"""Write a fresh held-out command script for `p2p-mjx sim2sim`: point-to-point moves, as many per duration,
in a seeded random order, each followed by a stand.

    python experiments/make_heldout_script.py --seed 20241 --per-duration 10 \
        --out experiments/commands/heldout_p2p40_s20241.json

Each move's velocities are drawn uniformly over the trained command ranges (`CommandConfig.vx_range`,
`vy_range`, `wz_range` of the default env config) and multiplied by its duration; displacements are cut
towards zero to 3 decimals, which keeps every move inside the trained range for its duration (each
range holds zero). A script drawn after a policy has been picked on another one estimates that
policy's error without the selection's bias. The file is validated by `sim2sim.parse_script` (no
warnings: trained durations and ranges only) before it is written, atomically; an existing file is
kept unless `--force`.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

from p2p_mjx.config import EnvConfig
from p2p_mjx.errors import UserError
from p2p_mjx.fileio import write_text_atomic
from p2p_mjx.sim2sim import TRAINED_DURATIONS, parse_script


def cut3(x: float) -> float:
    """x cut towards zero to 3 decimals (0.30033 -> 0.3, -0.18009 -> -0.18)."""
    return float(np.trunc(x * 1000.0) / 1000.0)


def make_script(seed: int, per_duration: int = 5, durations=TRAINED_DURATIONS, stand: float = 1.8,
                cfg: EnvConfig = EnvConfig()) -> dict:
    """The script document: `per_duration` moves for each duration, shuffled, each followed by a stand."""
    if per_duration < 1:
        raise UserError(f"per_duration: expected >= 1, got {per_duration}")
    untrained = [T for T in durations if not any(abs(T - d) < 1e-6 for d in TRAINED_DURATIONS)]
    if untrained:
        raise UserError(f"durations: expected some of the trained {', '.join(map(str, TRAINED_DURATIONS))} s, "
                        f"got {', '.join(map(str, untrained))}")
    cc = cfg.commands
    rng = np.random.default_rng(seed)
    order = rng.permutation(np.repeat(np.asarray(durations, float), per_duration))
    ranges = np.array([cc.vx_range, cc.vy_range, cc.wz_range])
    cmds = []
    for i, T in enumerate(order):
        v = rng.uniform(ranges[:, 0], ranges[:, 1])
        dx, dy, dyaw = (cut3(x) for x in v * T)
        cmds += [{"name": f"p2p{i:02d}", "dx": dx, "dy": dy, "dyaw": dyaw, "duration": float(T)},
                 {"stand": float(stand)}]
    doc = {"commands": cmds}
    script = parse_script(doc, f"make_script(seed={seed})", cfg)
    if script.warnings:  # a bug, not bad input: durations and velocity draws are inside the trained set
        raise AssertionError("; ".join(script.warnings))
    return doc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("--seed", type=int, required=True, help="the draw's seed (name it beside every result)")
    ap.add_argument("--per-duration", type=int, default=5, help="moves per duration (default 5)")
    ap.add_argument("--durations", type=float, nargs="+", default=list(TRAINED_DURATIONS),
                    help=f"move durations in s (default the trained {' '.join(map(str, TRAINED_DURATIONS))})")
    ap.add_argument("--stand", type=float, default=1.8, help="stand after each move, s (default 1.8)")
    ap.add_argument("--out", type=pathlib.Path, required=True, help="the JSON script to write")
    ap.add_argument("--force", action="store_true", help="replace an existing --out")
    args = ap.parse_args(argv)
    if args.out.exists() and not args.force:
        print(f"{args.out}: exists (pass --force to replace it)", file=sys.stderr)
        return 2
    if not args.out.parent.is_dir():
        print(f"{args.out.parent}: no such directory", file=sys.stderr)
        return 2
    try:
        doc = make_script(args.seed, args.per_duration, tuple(args.durations), args.stand)
    except UserError as e:  # an untrained duration, a bad stand, no moves
        print(e, file=sys.stderr)
        return 2
    write_text_atomic(args.out, json.dumps(doc, indent=1) + "\n")  # no half-written script
    n = len(doc["commands"]) // 2
    print(f"wrote {args.out}: {n} moves ({args.per_duration} per duration), seed {args.seed}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
