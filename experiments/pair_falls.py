"""Per-robot paired fall differences between robustness sweeps of different policies.

    python experiments/pair_falls.py BASE_DIR OTHER_DIR [MORE_DIR ...] [--pool 0.1 0.15 0.2]

Each DIR is the `--out` of `p2p-mjx eval robustness` (its `trajectories.npz`) or a folder holding its
slim copy `fell.npz` (`fell`, `sweep_index`, `mu`; `--write-fell` writes one beside each
`trajectories.npz`). With the same seed, n and sweep every policy meets the same robots and moves, so
each OTHER is paired against BASE robot by robot: the fall-rate difference per swept value and pooled
over the `--pool` values, each with its standard error (of the per-robot differences).
"""
from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np


def load(d: str) -> dict:
    """fell (bool per robot), sweep_index (which swept row), mu (the friction, NaN where not swept)."""
    p = pathlib.Path(d)
    for name in ("fell.npz", "trajectories.npz"):
        f = p / name
        if f.is_file():
            a = np.load(f)
            try:
                fell = a["fell"] if name == "fell.npz" else a["score_fell"][:, 0]
                return {"fell": fell.astype(bool), "sweep_index": a["sweep_index"], "mu": a["mu"]}
            except KeyError as e:
                raise ValueError(f"{f}: no {e} (expected p2p-mjx eval robustness output)") from None
    raise ValueError(f"{d}: neither fell.npz nor trajectories.npz (expected a p2p-mjx eval robustness --out)")


def paired(d: np.ndarray) -> tuple[float, float]:
    """Mean difference and its standard error (NaN with fewer than two pairs)."""
    return float(d.mean()), float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("base", help="robustness --out (or fell.npz folder) every other is paired against")
    ap.add_argument("others", nargs="*", help="robustness --out folders of the same sweep and seed")
    ap.add_argument("--pool", type=float, nargs="+", default=[0.1, 0.15, 0.2],
                    help="friction values pooled into one difference (default 0.1 0.15 0.2)")
    ap.add_argument("--write-fell", action="store_true",
                    help="write DIR/fell.npz (a few kB) beside each DIR/trajectories.npz")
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
                  f"{100 * m:+.1f} ({100 * se:.1f}) [{m / se if se > 0 else float('nan'):+.1f} se]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
