"""`p2p-mjx sweep-report SWEEP_DIR --out DIR`: one sweep's variants side by side, from its files only.

Writes DIR/report.md (what each variant changed, its training-time tracking metrics averaged over the
last `--last` logged updates, and its single point-to-point evaluation where `<variant>/eval_single/
metrics.json` exists: `p2p-mjx eval single` of the variant's export, or `sweep.evaluate_sweep`; with
it, each variant's per-robot errors paired against the base variant's on the same commands),
DIR/curves.png (learning curves, one line per variant) and, with evaluations, DIR/errors.png. Nothing
is simulated here. Reward totals are not compared: every variant scores with its own weights.
"""
from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from p2p_mjx.errors import UserError
from p2p_mjx.eval_metrics import paired_diff
from p2p_mjx.fileio import write_text_atomic

# training-time metrics that mean the same under any reward weights (metrics.csv columns)
TRACKING = (("move_end/position", "period-end position error (m)"),
            ("move_end/heading", "period-end heading error (rad)"),
            ("stop_end/position", "period-end position error, moves a stop follows (m)"),
            ("move_end/progress", "share of the commanded distance covered"),
            ("fell", "falls per robot-step"))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sweep_dir", help="a `p2p-mjx sweep` directory (sweep.json + one folder per variant)")
    p.add_argument("--out", required=True, help="folder for report.md, curves.png and errors.png")
    p.add_argument("--last", type=int, default=5, help="training metrics: mean over this many last logged updates")
    p.add_argument("--smooth", type=int, default=5, help="curves: trailing mean over this many logged updates (1 = raw)")
    p.add_argument("--title", default="Reward ablation", help="report.md's heading")
    p.add_argument("--note", default=None, help="a paragraph under the heading (e.g. the sweep's command, card and date)")
    p.add_argument("--evaluate", type=int, default=0, metavar="N",
                   help="first run `eval single` (N robots per duration group, seed 0, one process) of every "
                        "variant without <variant>/eval_single/metrics.json: its checkpoint's export, or the "
                        "policy.npz a GPU job handed back (default 0: report only what is there)")


def run(args) -> int:
    if args.evaluate < 0:
        raise UserError(f"--evaluate: expected N >= 0 robots per duration group, got {args.evaluate}")
    if args.last < 1 or args.smooth < 1:  # before minutes of evaluation, not after
        raise UserError(f"--last and --smooth must be >= 1 (got {args.last}, {args.smooth})")
    if args.evaluate:
        from p2p_mjx import sweep
        sweep.read_sweep(args.sweep_dir)  # a clear error before any compile
        done = sweep.evaluate_sweep(args.sweep_dir, n_per_group=args.evaluate, skip_evaluated=True)
        print(f"evaluated {', '.join(done) or 'nothing (every variant had eval_single/metrics.json)'}")
    md = write_report(args.sweep_dir, args.out, last=args.last, title=args.title, smooth=args.smooth, note=args.note)
    print(f"wrote {md}")
    return 0


def _fmt(x) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.4g}"


def smoothed(rows: list[dict], keys, k: int) -> list[dict]:
    """rows with each key replaced by its trailing mean over up to k rows (NaNs skipped)."""
    out = []
    for i, r in enumerate(rows):
        w = rows[max(0, i - k + 1): i + 1]
        m = {}
        for key in keys:
            vals = [x[key] for x in w if key in x and np.isfinite(x[key])]
            m[key] = float(np.mean(vals)) if vals else float("nan")
        out.append({**r, **m})
    return out


def training_summary(histories: dict, last: int = 5) -> dict:
    """name -> {updates, env_steps, and each TRACKING metric's mean over the last `last` rows}."""
    if last < 1:
        raise UserError(f"--last must be >= 1 (got {last})")
    out = {}
    for name, rows in histories.items():
        tail = rows[-last:]
        s = {"updates": rows[-1]["update"] if rows else None, "env_steps": rows[-1]["env_steps"] if rows else None}
        for k, _ in TRACKING:
            vals = [r[k] for r in tail if k in r and np.isfinite(r[k])]
            s[k] = float(np.mean(vals)) if vals else None
        out[name] = s
    return out


def read_evals(sweep: dict) -> dict:
    """name -> the variant's eval_single/metrics.json (variants without one are left out)."""
    out = {}
    for v in sweep["variants"]:
        p = pathlib.Path(v["dir"]) / "eval_single" / "metrics.json"
        if p.is_file():
            out[v["name"]] = json.loads(p.read_text())
    return out


_PER_ROBOT = ("displacement", "pos_err", "heading_err", "fell")


def _matched_groups(e: dict, bg: dict):
    """(duration, other's arrays, base's arrays) for each group of e whose commanded displacements equal
    base's (same seed and n) and which both carry the per-robot lists."""
    for t, g in e.get("groups", {}).items():
        b = bg.get(t)
        if b is None or any(k not in g or k not in b for k in _PER_ROBOT):
            continue
        g, b = ({k: np.asarray(x[k], float) for k in _PER_ROBOT} for x in (g, b))
        if g["displacement"].shape != b["displacement"].shape or not np.allclose(g["displacement"], b["displacement"]):
            continue
        yield t, g, b


def paired_vs_base(evals: dict, base: str) -> dict:
    """name -> {duration: (n, pos diff mean, its standard error, heading diff mean, its standard error)}:
    each variant's per-robot errors minus base's, over the robots that stood in both. Only groups whose
    commanded displacements equal base's (same seed and n) are paired; pairing removes the spread
    between commands, which dominates the groups' own std."""
    out = {}
    bg = evals.get(base, {}).get("groups", {})
    for name, e in evals.items():
        if name == base:
            continue
        rows = {}
        for t, g, b in _matched_groups(e, bg):
            stood = (g["fell"] == 0) & (b["fell"] == 0)
            n = int(stood.sum())
            if n < 2:
                continue
            dp, dh = ((g[k] - b[k])[stood] for k in ("pos_err", "heading_err"))
            rows[t] = (n, *paired_diff(dp), *paired_diff(dh))
        if rows:
            out[name] = rows
    return out


def _pooled(evals: dict, base: str):
    """(name, its groups matched with base's, {key: (other's, base's) arrays concatenated over them}) for
    pos_err, heading_err and fell, each variant with at least one matched group."""
    bg = evals.get(base, {}).get("groups", {})
    for name, e in evals.items():
        if name == base:
            continue
        matched = list(_matched_groups(e, bg))
        if matched:
            yield name, matched, {k: (np.concatenate([g[k] for _, g, _ in matched]),
                                      np.concatenate([b[k] for _, _, b in matched]))
                                  for k in ("pos_err", "heading_err", "fell")}


def check_turn_edges(edges) -> list[float]:
    """The turn bands' edges as floats; ValueError unless at least two, increasing."""
    edges = [float(e) for e in edges]
    if len(edges) < 2 or any(b <= a for a, b in zip(edges, edges[1:])):
        raise ValueError(f"expected at least two increasing edges (rad), got {edges}")
    return edges


def paired_pooled(evals: dict, base: str) -> dict:
    """name -> the paired differences pooled over every group paired with base (as `paired_vs_base`):
    {"groups", "n_stood", "pos": (mean, se), "heading": (mean, se)} over the robots that stood in both,
    and {"n", "fell", "fell_base", "falls": (other's falls - base's, its standard error)} over every
    paired robot, the standard error of a sum of per-robot differences being sample std x sqrt(n)."""
    out = {}
    for name, matched, cat in _pooled(evals, base):
        fo, fb = cat["fell"]
        stood = (fo == 0) & (fb == 0)
        dfell = fo - fb
        m, se = paired_diff(dfell)  # the sum's mean and standard error, each n times the mean's
        diff = {k: paired_diff((cat[k][0] - cat[k][1])[stood]) if stood.any() else (float("nan"), float("nan"))
                for k in ("pos_err", "heading_err")}  # no robot stood in both: nothing to average
        out[name] = {
            "groups": [t for t, _, _ in matched], "n_stood": int(stood.sum()),
            "pos": diff["pos_err"], "heading": diff["heading_err"],
            "n": int(len(dfell)), "fell": int(fo.sum()), "fell_base": int(fb.sum()),
            "falls": (m * len(dfell), se * len(dfell))}
    return out


def paired_by_turn(evals: dict, base: str, edges) -> dict:
    """name -> [(lo, hi, n, (pos diff mean, se), (heading diff mean, se)), ...]: the paired differences
    of `paired_pooled` (every matched group, the robots that stood in both) split by the commanded turn
    |dyaw| into the bands [edges[i], edges[i+1]) (the last one closed; `inf` takes every larger turn;
    robots outside [edges[0], edges[-1]] are left out), e.g. to see where along the turns a heading is
    lost (the turn grows with the move's duration, so a band mixes durations unevenly). A band with
    fewer than 2 robots gets NaNs."""
    edges = check_turn_edges(edges)
    out = {}
    nan = (float("nan"), float("nan"))
    for name, matched, cat in _pooled(evals, base):
        turn = np.abs(np.concatenate([g["displacement"][:, 2] for _, g, _ in matched]))
        stood = (cat["fell"][0] == 0) & (cat["fell"][1] == 0)
        rows = []
        for i, (lo, hi) in enumerate(zip(edges, edges[1:])):
            inside = (turn >= lo) & ((turn <= hi) if i == len(edges) - 2 else (turn < hi))
            m = stood & inside
            n = int(m.sum())
            dp, dh = (paired_diff((cat[k][0] - cat[k][1])[m]) if n >= 2 else nan for k in ("pos_err", "heading_err"))
            rows.append((lo, hi, n, dp, dh))
        out[name] = rows
    return out


def write_report(sweep_dir, out_dir, last: int = 5, title: str = "Reward ablation", smooth: int = 5,
                 note: str | None = None) -> pathlib.Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from p2p_mjx import analysis, sweep
    if smooth < 1:
        raise UserError(f"--smooth must be >= 1 (got {smooth})")
    d = sweep.read_sweep(sweep_dir)
    hist = sweep.read_histories(sweep_dir)
    summ = training_summary(hist, last)
    evals = read_evals(d)
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    lines = [f"# {title}", "", *([note.strip(), ""] if note and note.strip() else []),
             f"Sweep `{sweep_dir}`: {len(d['variants'])} variants trained in one program, "
             f"update {d['update']} of {d['num_updates']}.", "",
             f"Training-time tracking (mean of the last {last} logged updates; the same measures under every "
             "variant's weights):", "",
             "| variant | changed | seed | updates | env steps | " + " | ".join(k for k, _ in TRACKING) + " |",
             "|---|---|---|---|---|" + "---|" * len(TRACKING)]
    for v in d["variants"]:
        s = summ.get(v["name"], {})
        changed = ", ".join(f"{k}={x:g}" for k, x in (v.get("changed") or {}).items()) or "(base)"
        if v.get("diverged_at") is not None:
            changed += f" (diverged at update {v['diverged_at']})"
        lines.append(f"| {v['name']} | {changed} | {v['seed']} | {_fmt(s.get('updates'))} | {_fmt(s.get('env_steps'))} | "
                     + " | ".join(_fmt(s.get(k)) for k, _ in TRACKING) + " |")
    keys = [k for k, _ in TRACKING if any(r and k in r[0] for r in hist.values())]
    lines += ["", "Learning curves" + (f" (trailing mean of {smooth} logged updates)" if smooth > 1 else "") + ":", "",
              "![learning curves](curves.png)", ""]
    axes = analysis.learning_curves({n: smoothed(h, keys, smooth) for n, h in hist.items() if h}, keys=keys)
    for ax, k in zip(axes, keys):
        ax.set_title(dict(TRACKING)[k], fontsize=9)
    plt.gcf().tight_layout()
    plt.gcf().savefig(out / "curves.png", dpi=110)
    plt.close("all")
    if evals:
        n = {e.get("n_per_group") for e in evals.values()}
        lines += [f"Single point-to-point evaluation of each variant's export ({'/'.join(map(str, sorted(n)))} "
                  "robots per duration group; one seed, so the same displacements for every variant):", "",
                  analysis.results_table(evals), "", "![final errors](errors.png)", ""]
        base = next((v["name"] for v in d["variants"] if not v.get("changed") and v["name"] in evals), None)
        diffs = paired_vs_base(evals, base) if base is not None else {}
        if diffs:
            lines += [f"Paired against {base} (each robot's error minus {base}'s on the same command, robots "
                      "that stood in both; mean and standard error, negative = better than base):", "",
                      "| variant | T_c (s) | n | pos err diff (m) | heading err diff (rad) |", "|---|---|---|---|---|"]
            for name, rows in diffs.items():
                for t, (cnt, dp, sp, dh, sh) in sorted(rows.items(), key=lambda kv: float(kv[0])):
                    lines.append(f"| {name} | {t} | {cnt} | {dp:+.4f} ({sp:.4f}) | {dh:+.4f} ({sh:.4f}) |")
            lines.append("")
        analysis.final_errors(evals)
        plt.gcf().tight_layout()
        plt.gcf().savefig(out / "errors.png", dpi=110)
        plt.close("all")
    else:
        lines += ["No variant has an evaluation yet (`<variant>/eval_single/metrics.json`).", ""]
    return write_text_atomic(out / "report.md", "\n".join(lines))
