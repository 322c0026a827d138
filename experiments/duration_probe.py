"""Does the policy's response depend on the commanded duration T? Pure moves at fixed velocities over
each duration, in CPU MuJoCo (`p2p-mjx sim2sim`'s rollout, no noise):

    python experiments/duration_probe.py [--policy NPZ] [--out DIR] [--durations 0.9 1.8 2.7 3.6]
        [--yaw-rates 0.15 0.3 0.45] [--x-rates 0.2 0.4] [--y-rates 0.1 0.2] [--stand 1.8]

The actor perceives T only through the rate of its movement clock phi (0 -> 1 over the period), so
the same velocity asked over 0.9 s and over 3.6 s differs to it only in how fast phi runs. For each
duration T, each yaw rate w gives the move (0, 0, w T), each x rate v (v T, 0, 0), each y rate v
(0, v T, 0) (displacements rounded to 4 decimals); every move is followed by a `--stand` s stand.
Durations must be multiples of the gait period (0.9 s), rates nonzero and inside the training ranges
(CommandConfig.vx_range, vy_range, wz_range).

Table (markdown, printed; with --out also DIR/duration_probe.md and DIR/duration_probe.json, the
rows), sorted by axis, rate, T so that the durations of one velocity sit together:
  move         the move's name in the script (axis, rate, T)
  axis         x, y (m, in the robot's frame at the move's start) or yaw (rad, unwrapped)
  T            commanded duration, s
  rate         commanded velocity, m/s or rad/s (displacement / T)
  disp         commanded displacement along the axis
  phi .25-1    progress: the achieved displacement along the axis / the commanded one, at phi = 0.25,
               0.5, 0.75 and 1 (the period's end) of the move's period
  stand        progress after the following stand (the robot at rest; where sim2sim scores)
  mean rate    the achieved displacement at phi = 1 / T, against `rate`
A policy that perceives T tracks the rate: progress near phi at every phase and every T. One that
answers the displacement alone moves alike for one displacement over any T, so it falls short on short
periods and overshoots (or idles) on long ones.

A second table pairs the moves of one axis and one displacement at different durations (the default
rates give such pairs on every axis) and reads how the mean rate follows the duration, rate ~ T^-k:
k = ln(rate_a / rate_b) / ln(T_b / T_a). k = 1: the rate is the displacement over T, the duration
perceived; k = 0: the same response to the displacement whatever T.
"""
from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import math
import pathlib
import shlex
import sys

import numpy as np

from p2p_mjx.config import EnvConfig
from p2p_mjx.errors import UserError

PHASES = (0.25, 0.5, 0.75, 1.0)
AXES = ("x", "y", "yaw")


def _check_rates(flag: str, rates, lo: float, hi: float, unit: str) -> None:
    bad = [v for v in rates if not (math.isfinite(v) and v != 0 and lo <= v <= hi)]
    if bad:
        raise UserError(f"{flag}: expected nonzero rates in the training range [{lo}, {hi}] {unit}, "
                        f"got {', '.join(map(str, bad))}")


def make_script(durations, yaw_rates, x_rates, y_rates, stand: float = 1.8,
                cfg: EnvConfig = EnvConfig()) -> tuple[dict, list[dict]]:
    """(the script document, the moves: {"index" in the script, "name", "axis", "T", "rate", "target"}).
    Raises UserError naming the flag for a duration off the gait period's multiples, a rate outside
    the training range (or zero: a standing command, progress undefined) or a bad stand."""
    cc = cfg.commands
    P = cc.gait_period
    bad = [T for T in durations
           if not (math.isfinite(T) and T > 0 and round(T / P) >= 1 and abs(round(T / P) * P - T) <= 1e-6)]
    if bad or not durations:
        raise UserError(f"--durations: expected positive multiples of the gait period {P} s (e.g. "
                        f"{P:g} {2 * P:g} {3 * P:g} {4 * P:g}), got {', '.join(map(str, bad)) or 'none'}")
    _check_rates("--yaw-rates", yaw_rates, *cc.wz_range, "rad/s")
    _check_rates("--x-rates", x_rates, *cc.vx_range, "m/s")
    _check_rates("--y-rates", y_rates, *cc.vy_range, "m/s")
    if not (yaw_rates or x_rates or y_rates):
        raise UserError("--yaw-rates/--x-rates/--y-rates: expected at least one rate in all")
    if not (math.isfinite(stand) and stand >= cfg.dt):
        raise UserError(f"--stand: expected a stand of >= {cfg.dt} s (the robot comes to rest there), got {stand}")
    cmds, moves = [], []
    for T in durations:
        T = round(round(T / P) * P, 6)  # 2.7000000000000006 -> 2.7, so names and the JSON read clean
        for axis, rates in ((2, yaw_rates), (0, x_rates), (1, y_rates)):
            for v in rates:
                target = round(v * T, 4)
                xi = [0.0, 0.0, 0.0]
                xi[axis] = target
                name = f"{AXES[axis]}{v:+g}_T{T:g}"
                moves.append({"index": len(cmds), "name": name, "axis": axis, "T": T, "rate": float(v),
                              "target": target})
                cmds += [{"name": name, "dx": xi[0], "dy": xi[1], "dyaw": xi[2], "duration": T},
                         {"stand": float(stand)}]
    return {"commands": cmds}, moves


def progress(trace, index: int, duration: float, axis: int, target: float, fractions=PHASES) -> dict:
    """Progress of script command `index` along `axis` (0 x, 1 y: in the frame of the pose at the
    command's first sample; 2 yaw, unwrapped) over the trace's plain arrays t, x, y, yaw, cmd:
    {"achieved": [displacement at each fraction f of the period, f T after its first sample],
     "progress": [achieved / target], "rest": the displacement at the last sample of command index+1
     (the following stand), "rest_progress", "rate": achieved at the last fraction / duration}.
    NaN where the trace does not reach (a fall, or no such command)."""
    t = np.asarray(trace["t"], float)
    cmd = np.asarray(trace["cmd"], int)
    x, y = np.asarray(trace["x"], float), np.asarray(trace["y"], float)
    yaw = np.unwrap(np.asarray(trace["yaw"], float))  # over the whole trace: a heading crossing +-pi stays continuous
    nan = float("nan")
    sel = np.flatnonzero(cmd == index)
    if sel.size == 0:
        n = len(fractions)
        return {"achieved": [nan] * n, "progress": [nan] * n, "rest": nan, "rest_progress": nan, "rate": nan}
    i0 = sel[0]
    c, s = math.cos(yaw[i0]), math.sin(yaw[i0])
    dx, dy = x - x[i0], y - y[i0]
    along = (c * dx + s * dy, -s * dx + c * dy, yaw - yaw[i0])[axis]  # world -> start frame: rotate by -yaw0

    # The period's end state (phi = 1) is the next command's first sample (sim2sim traces the state at
    # each tick before its step, a command's first tick at its start pose), so the move's samples are
    # taken with the one after them.
    span = np.arange(i0, min(sel[-1] + 2, t.size))
    tt = t[span] - t[i0]
    achieved = []
    for f in fractions:
        q = f * duration
        achieved.append(float(np.interp(q, tt, along[span])) if q <= tt[-1] + 1e-6 else nan)
    nxt = np.flatnonzero(cmd == index + 1)
    rest = float(along[nxt[-1]]) if nxt.size else nan
    return {"achieved": achieved, "progress": [a / target for a in achieved], "rest": rest,
            "rest_progress": rest / target, "rate": achieved[-1] / duration}


def probe_rows(result: dict, moves: list[dict]) -> list[dict]:
    """One row per move, from run_sim2sim's result, sorted by axis, rate, T."""
    rows = []
    for m in moves:
        p = progress(result["trace"], m["index"], m["T"], m["axis"], m["target"])
        rows.append({"move": m["name"], "axis": AXES[m["axis"]], "T": m["T"], "rate": m["rate"], "target": m["target"],
                     "progress": p["progress"], "rest_progress": p["rest_progress"], "mean_rate": p["rate"],
                     "achieved": p["achieved"], "rest": p["rest"],
                     "fell": bool(result["commands"][m["index"]].get("fell"))})
    return sorted(rows, key=lambda r: (AXES.index(r["axis"]), r["rate"], r["T"]))


def duration_sensitivity(rows: list[dict]) -> list[dict]:
    """Pairs of rows with one axis and one displacement (1e-6) at two durations: {"axis", "target",
    "T": (T_a, T_b) with T_a < T_b, "mean_rate": (a, b), "k": ln(a / b) / ln(T_b / T_a)} (NaN where a
    rate is missing or the rates differ in sign)."""
    out = []
    for i, a in enumerate(rows):
        for b in rows[i + 1:]:
            if a["axis"] != b["axis"] or abs(a["target"] - b["target"]) > 1e-6 or a["T"] == b["T"]:
                continue
            a_, b_ = (a, b) if a["T"] < b["T"] else (b, a)
            ra, rb = a_["mean_rate"], b_["mean_rate"]
            ok = math.isfinite(ra) and math.isfinite(rb) and ra * rb > 0
            k = math.log(ra / rb) / math.log(b_["T"] / a_["T"]) if ok else float("nan")
            out.append({"axis": a["axis"], "target": a["target"], "T": (a_["T"], b_["T"]),
                        "mean_rate": (ra, rb), "k": k})
    return sorted(out, key=lambda r: (AXES.index(r["axis"]), abs(r["target"]), r["T"]))


def format_sensitivity(pairs: list[dict]) -> str:
    lines = ["| axis | disp | T a, b (s) | mean rate a, b | k (1: rate = disp / T; 0: T ignored) |",
             "|---|---:|---|---|---:|"]
    for r in pairs:
        k = "-" if not math.isfinite(r["k"]) else f"{r['k']:.2f}"
        lines.append(f"| {r['axis']} | {r['target']:+.3f} | {r['T'][0]:g}, {r['T'][1]:g} | "
                     f"{r['mean_rate'][0]:+.3f}, {r['mean_rate'][1]:+.3f} | {k} |")
    return "\n".join(lines)


def format_table(rows: list[dict]) -> str:
    def f(v, fmt):
        return "-" if v is None or not math.isfinite(v) else format(v, fmt)
    lines = ["| move | axis | T (s) | rate | disp | phi .25 | phi .5 | phi .75 | phi 1 | stand | mean rate |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        prog = " | ".join(f(p, ".2f") for p in r["progress"])
        lines.append(f"| {r['move']}{' (FELL)' if r['fell'] else ''} | {r['axis']} | {r['T']:g} | {r['rate']:+.3f} | "
                     f"{r['target']:+.3f} | {prog} | {f(r['rest_progress'], '.2f')} | {f(r['mean_rate'], '+.3f')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default=None, help="exported .npz policy (default: sim2sim's DEFAULT_POLICY)")
    ap.add_argument("--out", type=pathlib.Path, default=None,
                    help="write DIR/duration_probe.md and .json (default: print only)")
    ap.add_argument("--durations", type=float, nargs="+", default=[0.9, 1.8, 2.7, 3.6], help="move durations, s")
    ap.add_argument("--yaw-rates", type=float, nargs="*", default=[0.15, 0.3, 0.45], help="yaw rates, rad/s")
    ap.add_argument("--x-rates", type=float, nargs="*", default=[0.2, 0.4], help="forward rates, m/s")
    ap.add_argument("--y-rates", type=float, nargs="*", default=[0.1, 0.2], help="lateral rates, m/s")
    ap.add_argument("--stand", type=float, default=1.8, help="stand after each move, s")
    a = ap.parse_args(argv)
    try:
        from p2p_mjx.sim2sim import DEFAULT_POLICY, load_policy, parse_script, policy_env_config, run_sim2sim
        doc, moves = make_script(a.durations, a.yaw_rates, a.x_rates, a.y_rates, a.stand)
        policy_path = pathlib.Path(a.policy) if a.policy else DEFAULT_POLICY
        policy = load_policy(policy_path)
        cfg = policy_env_config(policy)  # the policy's own clocks and scales, as `p2p-mjx sim2sim`
        script = parse_script(doc, source="duration_probe", cfg=cfg)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for w in script.warnings:  # e.g. a duration outside the trained 0.9-3.6 s: asked for, so only noted
        print(f"warning: {w}")
    result = run_sim2sim(policy, script, cfg)
    rows = probe_rows(result, moves)
    s = result["summary"]
    pairs = duration_sensitivity(rows)
    table = format_table(rows) + ("\n\n" + format_sensitivity(pairs) if pairs else "")
    print(table)
    print(f"{'FELL at %.2f s' % s['fell_at_s'] if s['fell'] else 'no fall'}; {s['sim_time_s']:.1f} s simulated "
          f"in {s['wall_time_s']:.1f} s")
    if a.out is not None:
        from p2p_mjx.eval_cli import host_cpu
        from p2p_mjx.eval_metrics import clean  # NaN (a fall cut a move short) -> null
        from p2p_mjx.fileio import repo_relative, write_text_atomic
        sha = hashlib.sha256(policy_path.read_bytes()).hexdigest()[:12]
        meta = {"command": "python experiments/duration_probe.py " + shlex.join(sys.argv[1:] if argv is None else argv),
                "policy": repo_relative(policy_path), "policy_sha256": sha, "host_cpu": host_cpu(),
                "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "fell_at_s": s["fell_at_s"]}
        header = (f"`{meta['command']}`; policy {meta['policy']} (sha256 {sha}); host CPU {meta['host_cpu']}; "
                  f"{meta['date']}")
        a.out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(a.out / "duration_probe.md", header + "\n\n" + table + "\n")
        write_text_atomic(a.out / "duration_probe.json", json.dumps(clean({"meta": meta, "rows": rows, "pairs": pairs}), indent=1) + "\n")
        print(f"wrote {a.out / 'duration_probe.md'}, {a.out / 'duration_probe.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
