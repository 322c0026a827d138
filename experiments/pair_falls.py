"""Per-robot paired fall differences between robustness sweeps of different policies.

    python experiments/pair_falls.py BASE_DIR OTHER_DIR [MORE_DIR ...] [--pool 0.1 0.15 0.2]
    python experiments/pair_falls.py DIR [MORE_DIR ...] --by-move

Each DIR is the `--out` of `p2p-mjx eval robustness` (its `trajectories.npz`) or a folder holding its
slim copy `fell.npz` (`fell`, `sweep_index`, `mu`, `xi`: the move; `--write-fell` writes one beside
each `trajectories.npz`). With the same seed, n and sweep every policy meets the same robots and moves,
so each OTHER is paired against BASE robot by robot: the fall-rate difference per swept value and
pooled over the `--pool` values, each with its standard error (of the per-robot differences).
`--by-move` prints, for each DIR, the fall rate per friction by the move: the thirds of its xy
distance (cut at BASE's tertiles), forward against backward, and the halves of its |yaw|.
"""
from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

from p2p_mjx.eval_metrics import in_se
from p2p_mjx.eval_metrics import paired_diff as paired


def load(d: str) -> dict:
    """fell (bool per robot), sweep_index (which swept row), mu (the friction, NaN where not swept) and
    xi (the move: dx, dy, dyaw)."""
    p = pathlib.Path(d)
    for name in ("trajectories.npz", "fell.npz"):
        f = p / name
        if f.is_file():
            a = np.load(f)
            try:
                fell = a["fell"] if name == "fell.npz" else a["score_fell"][:, 0]
                xi = a["xi"] if name == "fell.npz" else a["xis"][:, 0]
                return {"fell": fell.astype(bool), "sweep_index": a["sweep_index"], "mu": a["mu"], "xi": xi}
            except KeyError as e:
                raise ValueError(f"{f}: no {e} (expected p2p-mjx eval robustness output)") from None
    raise ValueError(f"{d}: neither fell.npz nor trajectories.npz (expected a p2p-mjx eval robustness --out)")


def by_move(runs: dict, base: str, values: np.ndarray) -> None:
    """Fall rate per friction value: by the move's xy-distance thirds (tertiles of BASE's moves at that
    value), forward (dx >= 0) against backward, and |yaw| below / above its median."""
    xi = runs[base]["xi"]
    dist, yaw = np.hypot(xi[:, 0], xi[:, 1]), np.abs(xi[:, 2])
    for d, r in runs.items():
        if not np.array_equal(r["xi"], xi):
            print(f"{d}: not the same moves as {base}; skipped", file=sys.stderr)
            continue
        print(f"{d}: fall rate by the move (robots in brackets)")
        for v in sorted(set(values[np.isfinite(values)])):
            g = values == v
            cut = np.quantile(dist[g], [1 / 3, 2 / 3])
            third = np.digitize(dist, cut)
            half = yaw > np.median(yaw[g])
            cells = [(f"xy {lab}", g & (third == k)) for k, lab in
                     enumerate((f"< {cut[0]:.2f} m", f"{cut[0]:.2f}-{cut[1]:.2f} m", f">= {cut[1]:.2f} m"))]
            cells += [("forward", g & (xi[:, 0] >= 0)), ("backward", g & (xi[:, 0] < 0)),
                      ("|yaw| low", g & ~half), ("|yaw| high", g & half)]
            print(f"  friction {v:g}: " + ", ".join(f"{lab} {r['fell'][m].mean():.2f} ({int(m.sum())})"
                                                for lab, m in cells if m.any()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("base", help="robustness --out (or fell.npz folder) every other is paired against")
    ap.add_argument("others", nargs="*", help="robustness --out folders of the same sweep and seed")
    ap.add_argument("--pool", type=float, nargs="+", default=[0.1, 0.15, 0.2],
                    help="friction values pooled into one difference (default 0.1 0.15 0.2)")
    ap.add_argument("--by-move", action="store_true",
                    help="fall rate per friction by the move's distance, direction and turn, per DIR")
    ap.add_argument("--write-fell", action="store_true",
                    help="write DIR/fell.npz (~12 kB for 1000 robots) beside each DIR/trajectories.npz")
    args = ap.parse_args(argv)
    dirs = [args.base, *args.others]
    try:
        runs = {d: load(d) for d in dirs}
    except (OSError, ValueError) as e:
        print(e, file=sys.stderr)
        return 2
    if args.write_fell:
        for d, r in runs.items():
            np.savez_compressed(pathlib.Path(d) / "fell.npz", **r)
    b = runs[args.base]
    values = np.round(b["mu"].astype(np.float64), 6)  # float32 on disk: 0.15 is not 0.15
    pool = np.isin(values, np.round(args.pool, 6))
    if args.by_move:
        by_move(runs, args.base, values)
    if args.others:
        print(f"paired against {args.base} (difference = other - base, fall rate in percentage points;"
              " standard error in brackets)")
    for d in args.others:
        r = runs[d]
        if r["fell"].shape != b["fell"].shape or not np.array_equal(r["sweep_index"], b["sweep_index"]) \
                or not np.allclose(r["mu"], b["mu"], equal_nan=True):
            print(f"{d}: not the same robots as {args.base} (other n, sweep or values)", file=sys.stderr)
            return 2
        diff = r["fell"].astype(float) - b["fell"].astype(float)
        print(d)
        for v in sorted(set(values[np.isfinite(values)])):
            g = values == v
            m, se = paired(diff[g])
            print(f"  friction {v:g}: {int(g.sum())} robots, fell {int(r['fell'][g].sum())} against "
                  f"{int(b['fell'][g].sum())}, {100 * m:+.1f} ({100 * se:.1f})")
        if pool.any():
            m, se = paired(diff[pool])
            print(f"  pooled {' '.join(f'{v:g}' for v in args.pool)}: {int(pool.sum())} robots, fell "
                  f"{int(r['fell'][pool].sum())} against {int(b['fell'][pool].sum())}, "
                  f"{100 * m:+.1f} ({100 * se:.1f}) [{in_se(m, se):+.1f} se]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
