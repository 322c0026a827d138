"""A training run's learning curve as numbers: block means of logged scalars and their trend.

    python experiments/curve_blocks.py RUN_DIR [RUN_DIR ...] [--keys stop_end/position fell ...]
        [--block 300]

For each run (a directory with `metrics.csv`, as `p2p-mjx train` writes it) and each key: the mean
over consecutive blocks of `--block` updates (counted from the run's first logged update, so an
`--init_from` run starts at 0), then the least-squares slope per 1000 updates fitted to those block
means at the blocks' nominal centres, with its standard error from the scatter of the blocks about the
line, and the rows' min, median, max and share at the min (how often a learning rate sat at its floor).
Block means rather than single rows, because the logged rows are noisy and correlated from one update
to the next; a slope within two standard errors of zero is no trend. A block holding fewer than half
the rows of the median block (a run's last few updates, most often) is printed with a `*` and left out
of the fit, where it would weigh as much as a full one. What the trainer logs is the training
distribution (randomization, noise, pushes where the config has them), not a protocol's error: use it
to see whether a run is still moving, and the evaluations to compare runs.
"""
from __future__ import annotations

import argparse
import math
import sys

import numpy as np

KEYS = ("stop_end/position", "move_end/position", "stop_end/heading", "fell")


def block_means(update: np.ndarray, value: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(block start updates relative to the first row, mean of the finite values in each block, how many
    finite values each holds); blocks with no finite value are dropped."""
    if block < 1:
        raise ValueError(f"block must be >= 1 update, got {block}")
    rel = update - update.min()
    idx = (rel // block).astype(int)
    starts, means, rows = [], [], []
    for i in np.unique(idx):
        v = value[(idx == i) & np.isfinite(value)]
        if v.size:
            starts.append(i * block)
            means.append(v.mean())
            rows.append(v.size)
    return np.asarray(starts, float), np.asarray(means, float), np.asarray(rows, int)


def sparse(rows: np.ndarray) -> np.ndarray:
    """Blocks with fewer than half the median block's rows (left out of the fit)."""
    return rows < 0.5 * np.median(rows) if rows.size else np.zeros(0, bool)


def trend(starts: np.ndarray, means: np.ndarray, block: int) -> tuple[float, float]:
    """(slope per 1000 updates, its standard error) of the block means against the blocks' centres;
    nan where fewer than three blocks leave no scatter to estimate it from."""
    if starts.size < 3:
        return math.nan, math.nan
    x = (starts + block / 2) / 1000.0
    X = np.stack([np.ones_like(x), x], axis=1)
    coef, *_ = np.linalg.lstsq(X, means, rcond=None)
    resid = means - X @ coef
    s2 = float(resid @ resid) / (x.size - 2)
    se = math.sqrt(s2 / float(((x - x.mean()) ** 2).sum()))
    return float(coef[1]), se


def row_summary(value: np.ndarray) -> str:
    """The logged rows themselves: min, median, max and the share of rows at the minimum (within 1e-6
    of it, relative: e.g. how often a learning rate sat at its floor)."""
    v = value[np.isfinite(value)]
    if not v.size:
        return "    rows: no finite value"
    lo = v.min()
    at_min = np.isclose(v, lo, rtol=1e-6, atol=0.0).mean()
    return f"    rows: min {lo:.4g}, median {np.median(v):.4g}, max {v.max():.4g}; {100 * at_min:.1f} % at the min"


def report(run_dir: str, keys, block: int) -> list[str]:
    from p2p_mjx.errors import UserError
    from p2p_mjx.plotting import read_metrics
    cols = read_metrics(run_dir)
    if "update" not in cols:
        raise UserError(f"{run_dir}/metrics.csv: no 'update' column (not written by p2p-mjx train?)")
    update = np.asarray(cols["update"])
    lines = [f"{run_dir}: updates {int(update.min())}-{int(update.max())}, blocks of {block}"]
    for k in keys:
        if k not in cols:
            raise UserError(f"{run_dir}/metrics.csv: no column {k!r} (have e.g. {', '.join(list(cols)[:6])}, ...)")
        value = np.asarray(cols[k])
        s, m, n = block_means(update, value, block)
        few = sparse(n)
        slope, se = trend(s[~few], m[~few], block)
        blocks = " ".join(f"{int(a)}:{b:.4g}{'*' if f else ''}" for a, b, f in zip(s, m, few))
        lines.append(f"  {k}: {blocks}")
        left_out = ", ".join(f"{int(a)}: {c} row" + ("s" if c != 1 else "") for a, c in zip(s[few], n[few]))
        fit = f" (* {left_out}; left out)" if few.any() else ""
        lines.append((f"    slope {slope:+.3g} per 1000 updates (SE {se:.2g})" if math.isfinite(slope)
                      else "    slope: fewer than 3 blocks") + fit)
        lines.append(row_summary(value))
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dirs", nargs="+", help="training run directories (each with metrics.csv)")
    p.add_argument("--keys", nargs="+", default=list(KEYS), help=f"metrics.csv columns (default: {' '.join(KEYS)})")
    p.add_argument("--block", type=int, default=300, help="updates per block (default 300)")
    a = p.parse_args(argv)
    if a.block < 1:
        p.error(f"--block must be >= 1, got {a.block}")
    from p2p_mjx.errors import UserError
    for d in a.run_dirs:
        try:
            print("\n".join(report(d, a.keys, a.block)))
        except UserError as e:  # no metrics.csv, an empty one, or a missing column: one line, no traceback
            raise SystemExit(str(e)) from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
