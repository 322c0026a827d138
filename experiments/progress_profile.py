"""How a policy's moves unfold in time, from the trajectories of `p2p-mjx eval single`:

    python experiments/progress_profile.py DIR/eval_single/trajectories.npz [--fractions 0.25 0.5 0.75 1]

Per duration group: the progress along the commanded displacement (the travelled base path
projected on the straight line from the start to p_end; summed over the group's moves and divided
by their summed lengths, as the trainer's move_end/progress, so short moves' sway does not dominate)
at the given fractions of the move's period and at rest (where the protocol scores), so a robot that
walks too slowly all along (0.2/0.4/0.6/0.8) is told apart from one that starts late or stops short.
Then, over all moves, the signed final error per axis against the command (slope and offset of a
least-squares line: slope -0.2 = 20 % of the command short). Robots that fell are left out, as
`eval single` leaves them out of its errors.
"""
from __future__ import annotations

import argparse

import numpy as np


def profile(traj: dict, fractions=(0.25, 0.5, 0.75, 1.0)) -> dict:
    """{T_c: {"n", "length", "progress": [at each fraction], "rest"}} over the moving periods (without a
    fall) of the robots whose trajectories were kept (`eval single` keeps the first `traj_robots`;
    scores are of all); progress is length-weighted (sum of projections / sum of lengths)."""
    pose, p_end = traj["traj_pose"], traj["traj_p_end"]
    kept = pose.shape[0]
    moving = (traj["score_moving"] & ~traj["score_fell"])[:kept]
    Ts = traj["Ts"][:kept]
    i0, i1, ir = (traj[k][:kept] for k in ("score_i_start", "score_i_end", "score_i_rest"))
    last = pose.shape[1] - 1
    rows = []
    for r, j in zip(*np.nonzero(moving)):
        s, e = int(i0[r, j]), int(i1[r, j])
        p0 = pose[r, s, :2]
        d = p_end[r, e - 1] - p0  # the period's end point, read before the next period resets it
        length = float(np.linalg.norm(d))
        if length < 1e-6:
            continue
        u = d / length

        def along(k):  # metres travelled along the commanded direction
            return float(np.dot(pose[r, min(k, last), :2] - p0, u))
        prog = [along(s + int(round(f * (e - s)))) for f in fractions]
        rows.append((round(float(Ts[r, j]), 3), length, prog, along(int(ir[r, j]))))
    out = {}
    for T in sorted({t for t, *_ in rows}):
        g = [x for x in rows if x[0] == T]
        total = sum(x[1] for x in g)
        out[T] = {"n": len(g), "length": total / len(g),
                  "progress": (np.sum([x[2] for x in g], axis=0) / total).tolist(),
                  "rest": sum(x[3] for x in g) / total}
    return out


def error_slopes(traj: dict) -> dict:
    """{axis: (slope, offset)} of the signed final error (score_err_rest) against the command, over
    every scored move without a fall; (nan, mean error) on an axis whose commands are all the same."""
    m = traj["score_moving"] & ~traj["score_fell"]
    xi, err = traj["xis"][m], traj["score_err_rest"][m]
    out = {}
    for k, name in enumerate(("x", "y", "heading")):
        if np.ptp(xi[:, k]) < 1e-9:
            out[name] = (float("nan"), float(np.mean(err[:, k])))
        else:
            out[name] = tuple(float(c) for c in np.polyfit(xi[:, k], err[:, k], 1))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("trajectories", help="trajectories.npz written by `p2p-mjx eval single --out DIR`")
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.25, 0.5, 0.75, 1.0],
                    help="fractions of the move's period at which to read the progress")
    a = ap.parse_args(argv)
    try:
        traj = dict(np.load(a.trajectories, allow_pickle=False))
    except (OSError, ValueError) as e:
        raise SystemExit(f"{a.trajectories}: cannot read ({e})")
    need = {"traj_pose", "traj_p_end", "score_moving", "score_fell", "Ts", "xis", "score_i_start",
            "score_i_end", "score_i_rest", "score_err_rest"}
    if need - set(traj):
        raise SystemExit(f"{a.trajectories}: not an `eval single` trajectories file (missing {sorted(need - set(traj))})")
    ok = traj["score_moving"] & ~traj["score_fell"]
    print(f"{traj['traj_pose'].shape[0]} robots' trajectories; {int(ok.sum())} scored moves without a fall "
          f"({int((traj['score_moving'] & traj['score_fell']).sum())} fell)")
    print("T_c (s) | n | mean length m | progress at " + " / ".join(f"{f:g}" for f in a.fractions)
          + " of T_c | at rest")
    for T, g in profile(traj, a.fractions).items():
        print(f"{T:g} | {g['n']} | {g['length']:.2f} | " + " / ".join(f"{p:.2f}" for p in g["progress"])
              + f" | {g['rest']:.2f}")
    means = traj["score_err_rest"][ok].mean(axis=0)
    for k, (ax, (slope, off)) in enumerate(error_slopes(traj).items()):
        print(f"signed error {ax}: mean {means[k]:+.3f}; fit {slope:+.3f} x command {off:+.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
