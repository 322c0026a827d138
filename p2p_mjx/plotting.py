"""`p2p-mjx plot RUN_DIR`: PNG learning curves from the run's metrics.csv (no JAX needed)."""
from __future__ import annotations

import argparse
import csv
import math
import pathlib

# panels: (title, metric-name prefixes or names); a panel is drawn when any of its columns exist
PANELS = (
    ("reward per step", ("reward/total",)),
    ("episode return", ("episode/return",)),
    ("episode length (steps)", ("episode/length",)),
    ("tracking errors", ("err/",)),
    ("error when a move's period ends", ("move_end/position", "move_end/heading", "stop_end/position",
                                         "stop_end/heading")),
    ("share of the commanded distance covered", ("move_end/progress", "stop_end/progress")),
    ("reward terms (weighted)", ("reward/",)),
    ("losses", ("loss/policy_loss", "loss/v_loss", "loss/entropy_loss")),
    ("KL and learning rate", ("loss/kl_mean", "lr")),
    ("action std", ("loss/policy_dist_mean_std",)),
    ("env steps / s", ("env_steps_per_s",)),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", help="training run directory (with metrics.csv)")
    p.add_argument("--out", help="output PNG (default RUN_DIR/learning_curves.png)")
    p.add_argument("--x", choices=("env_steps", "wall_s", "update"), default="env_steps", help="x axis")


def run(args) -> int:
    out = plot_run(args.run_dir, args.out, x=args.x)
    print(f"wrote {out}")
    return 0


def read_metrics(run_dir) -> dict[str, list[float]]:
    from p2p_mjx.cli import UserError
    p = pathlib.Path(run_dir) / "metrics.csv"
    if not p.is_file():
        raise UserError(f"{run_dir}: no metrics.csv (not a training run, or nothing logged yet)")
    with p.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise UserError(f"{p}: no rows logged yet")
    cols = {}
    for k in rows[0]:
        try:
            cols[k] = [float(r[k]) if r[k] not in ("", None) else math.nan for r in rows]
        except ValueError:
            continue
    return cols


def plot_run(run_dir, out=None, x: str = "env_steps") -> pathlib.Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = read_metrics(run_dir)
    xs = cols[x]
    panels = []
    for title, keys in PANELS:
        names = [k for k in cols if k != "reward/total" or keys == ("reward/total",)]
        names = [k for k in names if any(k == q or (q.endswith("/") and k.startswith(q)) for q in keys)]
        if title == "reward terms (weighted)":
            names = [k for k in names if k != "reward/total"]
        if names:
            panels.append((title, names))
    ncol = 3
    nrow = math.ceil(len(panels) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5 * ncol, 3.4 * nrow), squeeze=False)
    for ax, (title, names) in zip(axes.flat, panels):
        mixed = len({k.split("/", 1)[0] for k in names}) > 1  # e.g. move_end/ and stop_end/: full names
        for k in names:
            ax.plot(xs, cols[k], label=(k if mixed else k.split("/", 1)[-1]) if len(names) > 1 else None, lw=1)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(x)
        ax.grid(alpha=0.3)
        if len(names) > 1:
            ax.legend(fontsize=6, ncol=2 if len(names) > 8 else 1)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.suptitle(str(run_dir), fontsize=10)
    fig.tight_layout()
    out = pathlib.Path(out) if out else pathlib.Path(run_dir) / "learning_curves.png"
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
