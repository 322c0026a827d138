"""Split a single-protocol evaluation's rest errors into what follows the command and what scatters.

    python experiments/error_split.py EVAL/metrics.json [--out FILE] [--plot PNG]

EVAL is an `eval_single*` folder written since 2026-12-25 (`evaluate.single_p2p` keeps the signed rest
error per robot, `error` = (x, y, heading) in the move's start frame; older folders hold only the
unsigned lists and are refused by name). Per duration group, over the robots that stood (`fell` 0), as
the protocol's own means:

- `mean |e|`: the protocol's position error |e_xy| and heading error |e_h|;
- `gain removed`: the same after adding back each axis' undershoot, e + (1 - g_k) xi_k with the
  group's least-squares gain g_k (`eval_metrics.response`, the report's `gain_x/y/heading`);
- `affine removed`: the residual of the least-squares fit e ~ B [xi, 1] (every error axis on every
  commanded axis and an offset), fitted on the same robots. What is left is the part of the error
  that no affine map of the commands explains: an in-sample, optimistic bound on what rescaling or
  offsetting the commands could remove, were the policy's response linear in them;
- `mean e`: the signed means (x, y, heading) with standard errors: a bias common to every move;

and a second table: the affine residual's mean position and heading error per quarter of the group's
robots by commanded distance |xi_xy| (does the scatter grow with the walk, as a drift would?); and,
where the file has `error_end` (the same error at the period end, before the settle), a third: the
mean errors at the period end and at rest, the mean per-robot change over the settle with its standard
error, and the shares of robots whose position error fell or rose by more than 1 cm over it (does the
stand after a move correct it?); and a fourth: the share of the group's summed position error that its
robots with the 10 % largest and 10 % smallest commanded x carry, and of its summed heading error those
with the extreme 20 % of commanded heading carry (a fifth of the robots each; do the range edges hold
more than their share?). `--plot`: the signed x and heading errors against the commanded x
and heading, per group, with their means in ten bins of the command (is the response non-linear?).
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from p2p_mjx.eval_metrics import response  # noqa: E402


def affine_residual(xi, e) -> np.ndarray:
    """e (n, 3) less its least-squares fit on [xi, 1]: the part no affine map of the commands explains."""
    X = np.concatenate([xi, np.ones((len(xi), 1))], axis=1)
    coef, *_ = np.linalg.lstsq(X, e, rcond=None)
    return e - X @ coef


def settle_change(err_end, err_rest) -> dict:
    """Period end vs rest over the same robots (n, 3 each): mean errors, mean change, shares moved."""
    pe, pr = np.linalg.norm(err_end[:, :2], axis=-1), np.linalg.norm(err_rest[:, :2], axis=-1)
    he, hr = np.abs(err_end[:, 2]), np.abs(err_rest[:, 2])
    d, dh = pr - pe, hr - he
    n = len(d)
    return {"end": (float(pe.mean()), float(he.mean())), "rest": (float(pr.mean()), float(hr.mean())),
            "change": (float(d.mean()), float(d.std(ddof=1) / np.sqrt(n)), float(dh.mean()), float(dh.std(ddof=1) / np.sqrt(n))),
            "closer_1cm": float(np.mean(d < -0.01)), "further_1cm": float(np.mean(d > 0.01))}


def split_group(xi, err, fell=None, err_end=None) -> dict:
    """The split of one group: xi, err (n, 3); fallen robots (`fell` > 0) and NaN rows are dropped.
    err_end (n, 3), optional: the errors at the period end, for `settle_change` (over the robots whose
    both errors are finite; the other tables do not depend on it)."""
    xi, err = np.asarray(xi, np.float64), np.asarray(err, np.float64)
    ok = np.all(np.isfinite(err), axis=-1)
    if fell is not None:
        ok &= ~(np.asarray(fell, np.float64) > 0)
    end_ok = np.all(np.isfinite(np.asarray(err_end, np.float64)), axis=-1)[ok] if err_end is not None else None
    xi, e = xi[ok], err[ok]
    n = len(e)
    if n < 5:  # the affine fit has 4 coefficients per axis
        return {"n": n}
    g = response(xi, e)
    gains = np.array([g[f"gain_{k}"] if g[f"gain_{k}"] is not None else 1.0 for k in ("x", "y", "heading")])
    e_gain = e + (1.0 - gains) * xi
    e_aff = affine_residual(xi, e)

    def means(a):
        return float(np.linalg.norm(a[:, :2], axis=-1).mean()), float(np.abs(a[:, 2]).mean())

    dist = np.linalg.norm(xi[:, :2], axis=-1)
    edges = np.quantile(dist, [0.0, 0.25, 0.5, 0.75, 1.0])
    quarter = np.clip(np.searchsorted(edges, dist, side="right") - 1, 0, 3)  # the largest in the last
    by_distance = [(float(edges[q]), float(edges[q + 1]),
                    *(means(e_aff[quarter == q]) if np.any(quarter == q) else (float("nan"), float("nan"))))
                   for q in range(4)]  # a quarter emptied by ties stays in its column, as NaN
    pos, head = np.linalg.norm(e[:, :2], axis=-1), np.abs(e[:, 2])

    def edge_share(v, err):  # the robots in the outer fifth of v by rank (10 % at each end)
        lo, hi = np.quantile(v, [0.1, 0.9])
        return float(err[(v < lo) | (v > hi)].sum() / err.sum()) if err.sum() > 0 else float("nan")

    out = {"n": n, "edge_share": (edge_share(xi[:, 0], pos), edge_share(xi[:, 2], head)),
           "gains": gains.tolist(), "raw": means(e), "gain_removed": means(e_gain),
           "affine_removed": means(e_aff), "mean_e": e.mean(0).tolist(),
           "se_e": (e.std(0, ddof=1) / np.sqrt(n)).tolist(), "by_distance": by_distance}
    if err_end is not None and end_ok.sum() >= 2:  # over the robots with both errors
        out["settle"] = settle_change(np.asarray(err_end, np.float64)[ok][end_ok], e[end_ok])
    return out


def split(res: dict, source: str = "metrics.json") -> dict:
    """Duration group -> split_group, for an evaluation dict with per-robot `displacement` and `error`."""
    out = {}
    for t, g in res.get("groups", {}).items():
        if "error" not in g or "displacement" not in g:
            raise ValueError(f"{source}: group {t} has no per-robot `error` list (an evaluation written "
                             "before 2026-12-25, or without per-robot lists); rerun it with evaluate.single_p2p")
        out[t] = split_group(g["displacement"], g["error"], g.get("fell"), g.get("error_end"))
    if not out:
        raise ValueError(f"{source}: no duration groups")
    return out


def table(s: dict) -> str:
    rows = ["| T_c (s) | n | gains x / y / heading | position m: mean abs, gain removed, affine removed | "
            "heading rad: mean abs, gain removed, affine removed | mean e x / y m, heading rad (se) |",
            "|---|---|---|---|---|---|"]
    for t, r in s.items():
        if "raw" not in r:
            rows.append(f"| {t} | {r['n']} | too few robots | | | |")
            continue
        me = " / ".join(f"{m:+.3f} ({se:.3f})" for m, se in zip(r["mean_e"], r["se_e"]))
        rows.append(f"| {t} | {r['n']} | {' / '.join(f'{x:.3f}' for x in r['gains'])} | "
                    f"{r['raw'][0]:.3f}, {r['gain_removed'][0]:.3f}, {r['affine_removed'][0]:.3f} | "
                    f"{r['raw'][1]:.3f}, {r['gain_removed'][1]:.3f}, {r['affine_removed'][1]:.3f} | {me} |")
    rows += ["", "Affine residual by commanded distance (quarters of each group's robots): position m / heading rad",
             "", "| T_c (s) | first | second | third | fourth |", "|---|---|---|---|---|"]
    for t, r in s.items():
        if "by_distance" in r:
            rows.append(f"| {t} | " + " | ".join(f"{lo:.2f}-{hi:.2f} m: {p:.3f} / {h:.3f}"
                                                  for lo, hi, p, h in r["by_distance"]) + " |")
    rows += ["", "Share of the summed error carried by the fifth of the robots at the command's extremes "
             "(10 % at each end; a fifth if the edges held their share):", "",
             "| T_c (s) | position, by commanded x | heading, by commanded heading |", "|---|---|---|"]
    for t, r in s.items():
        if "edge_share" in r:
            rows.append(f"| {t} | {r['edge_share'][0]:.1%} | {r['edge_share'][1]:.1%} |")
    if any("settle" in r for r in s.values()):
        rows += ["", "Over the settle (period end -> rest, the same robots):", "",
                 "| T_c (s) | position m: end, rest, change (se) | heading rad: end, rest, change (se) | "
                 "closer / further by > 1 cm |", "|---|---|---|---|"]
        for t, r in s.items():
            if "settle" in r:
                c = r["settle"]
                rows.append(f"| {t} | {c['end'][0]:.3f}, {c['rest'][0]:.3f}, {c['change'][0]:+.4f} ({c['change'][1]:.4f}) | "
                            f"{c['end'][1]:.3f}, {c['rest'][1]:.3f}, {c['change'][2]:+.4f} ({c['change'][3]:.4f}) | "
                            f"{c['closer_1cm']:.1%} / {c['further_1cm']:.1%} |")
    return "\n".join(rows)


def plot(res: dict, path: pathlib.Path) -> pathlib.Path:
    """Signed rest error against the command (x, heading) per group, robots that stood; binned means."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    groups = list(res["groups"].items())
    fig, axes = plt.subplots(2, len(groups), figsize=(3.2 * len(groups), 5.6), squeeze=False)
    for j, (t, g) in enumerate(groups):
        ok = ~(np.asarray(g.get("fell", np.zeros(len(g["error"]))), float) > 0)
        xi, e = np.asarray(g["displacement"], float)[ok], np.asarray(g["error"], float)[ok]
        for i, (k, unit) in enumerate(((0, "m"), (2, "rad"))):
            ax = axes[i, j]
            ax.scatter(xi[:, k], e[:, k], s=2, alpha=0.25, color="tab:blue")
            edges = np.quantile(xi[:, k], np.linspace(0, 1, 11))
            b = np.clip(np.searchsorted(edges, xi[:, k], side="right") - 1, 0, 9)
            cx = [xi[b == q, k].mean() for q in range(10) if np.any(b == q)]
            cy = [e[b == q, k].mean() for q in range(10) if np.any(b == q)]
            ax.plot(cx, cy, "o-", color="tab:red", ms=3, label="mean in 10 bins")
            ax.axhline(0, color="k", lw=0.6)
            ax.set_xlabel(f"commanded {'x' if k == 0 else 'heading'} ({unit})")
            if j == 0:
                ax.set_ylabel(f"signed rest error {'x' if k == 0 else 'heading'} ({unit})")
            if i == 0:
                ax.set_title(f"T_c = {t} s ({len(e)} robots)")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)  # written whole, then renamed into place
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("metrics", help="an eval_single metrics.json with per-robot `error` lists")
    ap.add_argument("--out", help="also write the table (markdown) here")
    ap.add_argument("--plot", help="also draw the signed errors against the commands into this PNG")
    args = ap.parse_args(argv)
    path = pathlib.Path(args.metrics)
    try:
        res = json.loads(path.read_text())
        s = split(res, str(path))
    except FileNotFoundError:
        print(f"{path}: no such file (expected an eval_single metrics.json)", file=sys.stderr)
        return 2
    except (json.JSONDecodeError, ValueError) as e:
        print(f"{path}: {e}" if isinstance(e, json.JSONDecodeError) else str(e), file=sys.stderr)
        return 2
    md = table(s)
    print(md)
    if args.out:
        from p2p_mjx.fileio import write_text_atomic
        write_text_atomic(pathlib.Path(args.out), md + "\n")
    if args.plot:
        print(f"wrote {plot(res, pathlib.Path(args.plot))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
