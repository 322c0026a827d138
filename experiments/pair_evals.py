"""Per-robot paired differences between single-protocol evaluations of different runs.

    python experiments/pair_evals.py BASE/metrics.json OTHER/metrics.json [MORE/metrics.json ...]

Each file is the `metrics.json` that `p2p-mjx sweep-report --evaluate N` (or `sweep.evaluate_sweep`)
writes per variant, with the per-robot lists (displacement, pos_err, heading_err, fell). Every OTHER is
paired against BASE, group by group, by `sweep_report.paired_vs_base`: only groups with the same
commanded displacements (same seed and n), over the robots that stood in both; then pooled over those
groups (`sweep_report.paired_pooled`), with the paired difference in falls over every paired robot.
`sweep-report` pairs within one sweep only; this pairs across sweeps, e.g. a variant against an earlier
run's row. `--by-turn 0 0.5 1 1.5 inf` also splits the pooled differences by the commanded turn |dyaw|
(rad) into those bands (`sweep_report.paired_by_turn`). Where both files name the host that ran them
(`device`, recorded since 2026-12-25) and the hosts differ, a note says so: MJX's rollouts of one policy
differ per robot between CPU models, so the per-robot differences then hold the hosts' part too (the
paired standard error takes it in; on the default policy it shifted neither pooled mean,
docs/BENCHMARKS.md, "Where the default policy's error is").
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

from p2p_mjx.eval_metrics import in_se
from p2p_mjx.sweep_report import check_turn_edges, paired_by_turn, paired_pooled, paired_vs_base


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("base", help="the eval_single metrics.json every other is paired against")
    ap.add_argument("others", nargs="+", help="eval_single metrics.json files to pair against BASE")
    ap.add_argument("--by-turn", nargs="+", type=float, metavar="EDGE",
                    help="also split the pooled differences by commanded |dyaw| into these bands (rad)")
    args = ap.parse_args(argv)
    if args.by_turn is not None:
        try:
            check_turn_edges(args.by_turn)
        except ValueError as e:
            print(f"--by-turn: {e}", file=sys.stderr)
            return 2
    argv = [args.base, *args.others]
    evals = {}
    for p in argv:
        path = pathlib.Path(p)
        if not path.is_file():
            print(f"{p}: no such file (expected an eval_single metrics.json)", file=sys.stderr)
            return 2
        try:
            evals[p] = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            print(f"{p}: not JSON ({e}); expected an eval_single metrics.json", file=sys.stderr)
            return 2
    base = argv[0]
    pairs, pooled = paired_vs_base(evals, base), paired_pooled(evals, base)
    turns = paired_by_turn(evals, base, args.by_turn) if args.by_turn is not None else {}
    print(f"paired against {base} (difference = other - base; standard error in brackets)")
    for name in argv[1:]:
        rows = pairs.get(name)
        if not rows:
            print(f"{name}: nothing paired (different seed, n or displacements, or no per-robot lists)")
            continue
        print(name)
        hosts = evals[base].get("device"), evals[name].get("device")
        if all(hosts) and hosts[0] != hosts[1]:
            print(f"  note: BASE ran on {hosts[0]!r}, this on {hosts[1]!r}; the per-robot differences hold the hosts' too")
        for t, (n, dp, sp, dh, sh) in rows.items():
            print(f"  {t} s: {n} robots, position {dp:+.3f} ({sp:.3f}) m [{in_se(dp, sp):+.1f} se], "
                  f"heading {dh:+.3f} ({sh:.3f}) rad [{in_se(dh, sh):+.1f} se]")
        p = pooled[name]
        (dp, sp), (dh, sh), (df, sf) = p["pos"], p["heading"], p["falls"]
        k = len(p["groups"])
        print(f"  pooled over {k} group{'s' * (k != 1)}: {p['n_stood']} robots, position {dp:+.4f} ({sp:.4f}) m "
              f"[{in_se(dp, sp):+.1f} se], heading {dh:+.4f} ({sh:.4f}) rad [{in_se(dh, sh):+.1f} se]; "
              f"falls {p['fell']} against {p['fell_base']} of {p['n']}, {df:+.0f} ({sf:.1f}) [{in_se(df, sf):+.1f} se]")
        for lo, hi, n, (dp, sp), (dh, sh) in turns.get(name, []):
            print(f"  |dyaw| {lo:g}-{hi:g} rad: {n} robots, position {dp:+.4f} ({sp:.4f}) m, "
                  f"heading {dh:+.4f} ({sh:.4f}) rad [{in_se(dh, sh):+.1f} se]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
