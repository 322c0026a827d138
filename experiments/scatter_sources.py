"""How much of a single evaluation's scatter the robots' randomized dynamics explain.

    python experiments/scatter_sources.py RUN EVAL/metrics.json [--out FILE]

EVAL is an `eval_single*` folder with the signed rest errors (`error`, written since 2026-12-25),
RUN the run directory whose env config the evaluation drew its robots from (as for
`experiments/falls_by_friction.py`: robot i of the protocol is rebuilt from the seed alone, its
rollout is not run again). Per duration group, over the robots that stood, the error's affine residual
(`experiments/error_split.py`: what no affine map of the commands explains) is regressed on each
robot's randomized parameters: mean kp and kd scale, PD delay, base mass, base COM offset (x, y, z),
log ground friction and mean joint friction, each also times the commanded displacement on that axis
(a drift that grows with the walk), beside the command itself. Every fit is scored on robots it did not see (two folds: even and
odd robots), so fitting noise does not pass for explanation; a held-out R2 within a few hundredths of 0,
either side, is what no relation gives (the residual and the features' z-scores use both folds, a small
leak in its favour):

- `cv R2 x / y / heading`: the held-out share of each residual component's variance the parameters
  explain together;
- `left`: the mean position and heading error once those held-out predictions are subtracted from the
  residual: an optimistic, linear bound on the error of a policy that compensated these parameters
  perfectly (against `affine removed`, the error with no compensation);
- `top`: the three parameters that explain most of the position residual alone (held-out R2 of
  x and y pooled);
- `cubic in the command`: the same held-out R2 and what is left, for a fit on every monomial of the
  commanded (x, y, heading) up to degree 3 instead (20 terms): how much of the residual is a
  deterministic but non-affine function of the move, a bias a policy could learn away, rather than
  noise.

A parameter that does not vary in the config (its range a point) is left out.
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
HERE = pathlib.Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from error_split import affine_residual  # noqa: E402

FEATURES = ("kp_scale", "kd_scale", "pd_delay", "base_mass", "com_x", "com_y", "com_z", "log_friction",
            "joint_friction")


def robot_features(env_cfg, seed: int, n: int) -> dict[str, np.ndarray]:
    """FEATURES of each of the single protocol's n robots (groups in order, as `evaluate.single`)."""
    import jax

    from p2p_mjx import evaluate

    def one(p):
        return {"kp_scale": p.kp_scale.mean(), "kd_scale": p.kd_scale.mean(), "pd_delay": p.pd_delay.astype(float),
                "base_mass": p.base_mass, "com_x": p.com_offset[0], "com_y": p.com_offset[1],
                "com_z": p.com_offset[2], "log_friction": jax.numpy.log(p.ground_friction),
                "joint_friction": p.dof_frictionloss[6:].mean()}  # the 12 actuated joints (6 free-joint dofs first)

    return {k: np.asarray(v, np.float64) for k, v in evaluate.single_robot_params(env_cfg, seed, n, one).items()}


def _design(F: np.ndarray, xi: np.ndarray, c: int) -> np.ndarray:
    """[1, xi, features, features x the commanded displacement on axis c], features z-scored (xi: the
    residual is orthogonal to it over all robots, not within each fold)."""
    z = (F - F.mean(0)) / F.std(0)
    return np.concatenate([np.ones((len(F), 1)), xi, z, z * xi[:, c:c + 1]], axis=1)


def cv_predict(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Two-fold (even / odd rows) held-out least-squares predictions of y from X."""
    pred = np.empty_like(y)
    idx = np.arange(len(y))
    for fit, test in ((idx % 2 == 0, idx % 2 == 1), (idx % 2 == 1, idx % 2 == 0)):
        coef, *_ = np.linalg.lstsq(X[fit], y[fit], rcond=None)
        pred[test] = X[test] @ coef
    return pred


def cubic(xi: np.ndarray) -> np.ndarray:
    """Every monomial of the three commanded axes up to degree 3 (1, x, y, h, x^2, xy, ..., h^3: 20)."""
    cols = [np.ones(len(xi))]
    for d in (1, 2, 3):
        for a in range(3):
            for b in range(a, 3) if d > 1 else (None,):
                for c in range(b, 3) if d > 2 else (None,):
                    cols.append(xi[:, a] * (xi[:, b] if b is not None else 1) * (xi[:, c] if c is not None else 1))
    return np.stack(cols, axis=1)


def r2(y, pred) -> float:
    """Share of y's variance that pred explains (NaN for a y with none)."""
    tot = float(np.sum((y - y.mean()) ** 2))
    return float(1.0 - np.sum((y - pred) ** 2) / tot) if tot > 0 else float("nan")


def explain_group(xi, err, F: np.ndarray, names) -> dict:
    """xi, err (n, 3) of the robots that stood, F (n, k) their features."""
    res = affine_residual(xi, err)
    preds = np.stack([cv_predict(_design(F, xi, c), res[:, c]) for c in range(3)], axis=1)
    left = res - preds
    single = []
    for j, name in enumerate(names):
        p = np.stack([cv_predict(_design(F[:, [j]], xi, c), res[:, c]) for c in range(2)], axis=1)
        single.append((r2(res[:, :2].ravel(), p.ravel()), name))
    Xc = cubic(xi)
    pc = np.stack([cv_predict(Xc, res[:, c]) for c in range(3)], axis=1)
    lc = res - pc
    return {"n": len(res), "cv_r2": [r2(res[:, c], preds[:, c]) for c in range(3)],
            "cubic_r2": [r2(res[:, c], pc[:, c]) for c in range(3)],
            "cubic_left": (float(np.linalg.norm(lc[:, :2], axis=-1).mean()), float(np.abs(lc[:, 2]).mean())),
            "affine": (float(np.linalg.norm(res[:, :2], axis=-1).mean()), float(np.abs(res[:, 2]).mean())),
            "left": (float(np.linalg.norm(left[:, :2], axis=-1).mean()), float(np.abs(left[:, 2]).mean())),
            "top": sorted(single, reverse=True)[:3]}


def explain(res: dict, feats: dict[str, np.ndarray], source: str = "metrics.json") -> dict:
    """Duration group -> explain_group; ValueError naming `source` where the lists are missing or short."""
    names = [k for k in FEATURES if np.std(feats[k]) > 0]
    F_all = np.stack([feats[k] for k in names], axis=1)
    out, i0 = {}, 0
    for t, g in res.get("groups", {}).items():
        if "error" not in g or "fell" not in g:
            raise ValueError(f"{source}: group {t} has no per-robot `error` / `fell` lists (written before "
                             "2026-12-25?); rerun it with evaluate.single_p2p")
        n = len(g["error"])
        if i0 + n > len(F_all):
            raise ValueError(f"{source}: more robots than the {len(F_all)} rebuilt from RUN's config and seed")
        ok = ~(np.asarray(g["fell"], float) > 0)
        out[t] = explain_group(np.asarray(g["displacement"], float)[ok], np.asarray(g["error"], float)[ok],
                               F_all[i0:i0 + n][ok], names)
        i0 += n
    return out


def table(s: dict) -> str:
    rows = ["| T_c (s) | n | parameters: cv R2 x / y / heading | position m: affine removed, left | "
            "heading rad: affine removed, left | top (position, cv R2) | cubic in the command: cv R2 x / y / "
            "heading; left position m, heading rad |", "|---|---|---|---|---|---|---|"]
    for t, r in s.items():
        top = ", ".join(f"{name} {v:.3f}" for v, name in r["top"])
        rows.append(f"| {t} | {r['n']} | {' / '.join(f'{v:.3f}' for v in r['cv_r2'])} | "
                    f"{r['affine'][0]:.3f}, {r['left'][0]:.3f} | {r['affine'][1]:.3f}, {r['left'][1]:.3f} | {top} | "
                    f"{' / '.join(f'{v:.3f}' for v in r['cubic_r2'])}; {r['cubic_left'][0]:.3f}, {r['cubic_left'][1]:.3f} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("run", help="run directory (config.json) whose env config the evaluation used")
    ap.add_argument("metrics", help="an eval_single metrics.json with per-robot `error` lists")
    ap.add_argument("--out", help="also write the table (markdown) here")
    args = ap.parse_args(argv)
    path = pathlib.Path(args.metrics)
    try:
        res = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        print(f"{path}: {e}", file=sys.stderr)
        return 2
    from p2p_mjx.checkpoint import load_config
    try:
        env_cfg = load_config(args.run)[0]
    except Exception as e:  # noqa: BLE001 - any unreadable run is one clear line
        print(f"{args.run}: cannot read its config ({e})", file=sys.stderr)
        return 2
    n = int(res.get("n_per_group", 0)) * len(res.get("durations", ()))
    try:
        s = explain(res, robot_features(env_cfg, int(res.get("seed", 0)), n), str(path))
    except ValueError as e:
        print(e, file=sys.stderr)
        return 2
    md = table(s)
    print(md)
    if args.out:
        from p2p_mjx.fileio import write_text_atomic
        write_text_atomic(pathlib.Path(args.out), md + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
