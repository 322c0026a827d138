"""Per-move paired differences between held-out rollouts of different policies on one command script.

    python experiments/pair_heldout.py BASE/gap_summary.json OTHER/gap_summary.json [MORE ...] [--prefix]

Each file is the `gap.json` (or `gap_summary.json`, the same without trajectories) of `p2p-mjx sim2sim
--commands SCRIPT --mjx`, or the `sim2sim.json` of any run (or a copy without its `trace`). Every OTHER
is paired against BASE move by move on the CPU rollout's final position error (|(x, y)|) and heading
error, over the whole script and per duration; the files must hold the same moves (name, displacement,
duration) in the same order, so a rollout that fell (its later moves unscored) pairs only with one that
fell at the same move. With `--prefix`, a rollout that fell is paired with the other on the moves both
scored (the shorter list of moves must begin the longer one, the shorter rollout must have fallen, and
at least two moves must be in common): a fallen policy's tracking, compared on the moves before its
fall, and said so in the output.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

from p2p_mjx.eval_metrics import paired_diff as paired


def move_errors(gap: dict, label: str) -> tuple[list, np.ndarray, np.ndarray]:
    """(moves as (name, dx, dy, dyaw, duration), CPU position errors, CPU heading errors)."""
    try:
        if "comparison" in gap:  # gap.json: the moves scored in both rollouts, CPU errors under "cpu"
            cmds = gap["comparison"]["commands"]
            err = [(c["cpu"]["x"], c["cpu"]["y"], c["cpu"]["heading"]) for c in cmds]
        else:  # sim2sim.json: every command, stands and moves left unscored by a fall included
            cmds = [c for c in gap["commands"] if not c["standing"] and "error" in c]  # the scored moves
            err = [(c["error"]["x"], c["error"]["y"], c["error"]["heading"]) for c in cmds]
        moves = [(c["name"], c["dx"], c["dy"], c["dyaw"], c["duration"]) for c in cmds]
        pos = np.array([np.hypot(x, y) for x, y, _ in err])
        head = np.array([abs(h) for _, _, h in err])
    except (KeyError, TypeError) as e:
        raise ValueError(f"{label}: not a sim2sim.json or a sim2sim --mjx gap.json ({e})") from None
    return moves, pos, head


def fell_flag(gap: dict) -> bool:
    """Whether the file's CPU rollout fell (gap.json: comparison.summary.cpu_fell; sim2sim.json: summary.fell)."""
    summary = gap["comparison"].get("summary", {}) if "comparison" in gap else gap.get("summary", {})
    return bool(summary.get("cpu_fell", summary.get("fell", False)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("base", help="gap.json / gap_summary.json / sim2sim.json every other is paired against")
    ap.add_argument("others", nargs="+", help="files of the same script (either kind)")
    ap.add_argument("--prefix", action="store_true",
                    help="pair on the moves both scored when one rollout fell (one list must begin the other)")
    args = ap.parse_args(argv)
    try:
        docs = {p: json.loads(pathlib.Path(p).read_text()) for p in [args.base, *args.others]}
        runs = {p: move_errors(d, p) for p, d in docs.items()}
        fell = {p: fell_flag(d) for p, d in docs.items()}
    except (OSError, json.JSONDecodeError, ValueError) as e:
        print(e, file=sys.stderr)
        return 2
    moves, pos0, head0 = runs[args.base]
    dur = np.array([m[4] for m in moves])
    print(f"paired against {args.base} (difference = other - base, CPU rollout; standard error in brackets)")
    for p in args.others:
        m, pos, head = runs[p]
        n = min(len(m), len(moves))
        if m[:n] != moves[:n] or (len(m) != len(moves) and not args.prefix):
            print(f"{p}: not the same moves as {args.base}", file=sys.stderr)
            return 2
        if len(m) != len(moves):  # --prefix: the shorter list must end at its rollout's fall
            short = p if len(m) < len(moves) else args.base
            if not fell[short]:
                print(f"{short}: scored fewer moves but did not fall: not the same script", file=sys.stderr)
                return 2
            if n < 2:
                print(f"{short}: fell with {n} move(s) scored; --prefix needs at least 2 to pair", file=sys.stderr)
                return 2
        scope = f"all {n} moves" if len(m) == len(moves) else f"first {n} moves (of {max(len(m), len(moves))})"
        dp_all, dh_all = pos[:n] - pos0[:n], head[:n] - head0[:n]
        (dp, sp), (dh, sh) = paired(dp_all), paired(dh_all)
        print(f"{p}\n  {scope}: position {dp:+.3f} ({sp:.3f}) m, heading {dh:+.3f} ({sh:.3f}) rad")
        for T in sorted(set(dur[:n])):
            g = dur[:n] == T
            print(f"  {T:.1f} s, {int(g.sum())} moves: position {paired(dp_all[g])[0]:+.3f} m, "
                  f"heading {paired(dh_all[g])[0]:+.3f} rad")
    return 0


if __name__ == "__main__":
    sys.exit(main())
