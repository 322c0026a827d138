"""Falls and position errors of single point-to-point evaluations, by each robot's ground friction.

    python experiments/falls_by_friction.py RUN METRICS.json [METRICS.json ...] [--edges 0.1 0.3 1 3]
        [--friction-per-foot]

METRICS are `metrics.json` files with per-robot lists (`sweep.evaluate_export` written by
`evaluate.write`), all of one seed and size. RUN is a run directory whose env config the evaluations
drew their robots from (its randomization ranges). Robot i of the protocol resets with
`evaluate.robot_keys(evaluate.sim_seed(k_sim), n)[i]`, the keys `evaluate.simulate` uses, so its ground
friction is recomputed here from the seed alone: the rollout is not run again. (Under
`RandomizationConfig.friction_per_foot` that is the two feet's mean; `--friction-per-foot` says the
evaluations ran with it on RUN's config, and bands the robots by their lower foot's friction.)
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np


def robot_friction(env_cfg, seed: int, n: int, lowest_foot: bool = False) -> np.ndarray:
    """Ground friction of each of the single protocol's n robots (groups in order, as `evaluate.single`);
    lowest_foot: the lower of its two feet's values (under friction_per_foot; else the same value)."""
    from p2p_mjx import evaluate
    from p2p_mjx.robot import robot_spec

    if not lowest_foot:
        return np.asarray(evaluate.single_robot_params(env_cfg, seed, n, lambda p: p.ground_friction))
    feet = list(robot_spec().foot_geom_ids)
    return np.asarray(evaluate.single_robot_params(env_cfg, seed, n, lambda p: p.geom_friction[feet, 0].min()))


def per_robot(res: dict, label: str) -> tuple[np.ndarray, np.ndarray]:
    """(fell, pos_err) over all groups in order; ValueError naming `label` without per-robot lists."""
    try:
        groups = [res["groups"][k] for k in res["groups"]]
        fell = np.concatenate([np.asarray(g["fell"], bool) for g in groups])
        pos = np.concatenate([np.asarray(g["pos_err"], float) for g in groups])
    except (KeyError, TypeError) as e:
        raise ValueError(f"{label}: no per-robot lists ({e}); expected the metrics.json of "
                         "sweep.evaluate_export written by evaluate.write") from None
    return fell, pos


def band_table(mu: np.ndarray, fell: np.ndarray, pos: np.ndarray, edges) -> list[tuple]:
    """Per friction band [lo, hi) (the last one closed): (lo, hi, robots, falls, mean position error
    of the robots that stood, NaN if none did)."""
    rows = []
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        inside = (mu >= lo) & ((mu <= hi) if i == len(edges) - 2 else (mu < hi))
        ok = inside & ~fell
        rows.append((lo, hi, int(inside.sum()), int((inside & fell).sum()),
                     float(pos[ok].mean()) if ok.any() else float("nan")))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("run", help="run directory (config.json) whose env config the evaluations used")
    ap.add_argument("metrics", nargs="+", help="metrics.json files with per-robot lists")
    ap.add_argument("--edges", type=float, nargs="+", default=[0.1, 0.2, 0.3, 0.5, 1.0, 3.0],
                    help="friction band edges (default 0.1 0.2 0.3 0.5 1 3)")
    ap.add_argument("--friction-per-foot", action="store_true",
                    help="the evaluations ran with RandomizationConfig.friction_per_foot=True on RUN's config: "
                         "rebuild the robots so and band them by the lower of their two feet's frictions")
    args = ap.parse_args(argv)
    if len(args.edges) < 2 or any(b <= a for a, b in zip(args.edges, args.edges[1:])):
        print(f"--edges {args.edges}: expected at least two increasing values", file=sys.stderr)
        return 2
    evals = {}
    for p in args.metrics:
        try:
            res = json.loads(pathlib.Path(p).read_text())
            evals[p] = (res, *per_robot(res, p))
        except (OSError, json.JSONDecodeError, ValueError) as e:
            print(f"{p}: {e}", file=sys.stderr)
            return 2
    sizes = {(r.get("seed"), r.get("n_per_group"), tuple(r.get("durations", ()))) for r, _, _ in evals.values()}
    if len(sizes) != 1:
        print(f"the files differ in (seed, n_per_group, durations): {sorted(sizes)}", file=sys.stderr)
        return 2
    from p2p_mjx.checkpoint import load_config
    try:
        env_cfg = load_config(args.run)[0]
    except Exception as e:  # noqa: BLE001 - any unreadable run is one clear line
        print(f"{args.run}: cannot read its config ({e})", file=sys.stderr)
        return 2
    if args.friction_per_foot:
        import dataclasses
        env_cfg = dataclasses.replace(env_cfg, randomization=dataclasses.replace(env_cfg.randomization,
                                                                                 friction_per_foot=True))
    (seed, n_per_group, durations), = sizes
    mu = robot_friction(env_cfg, seed, n_per_group * len(durations), lowest_foot=args.friction_per_foot)
    for p, (_, fell, pos) in evals.items():
        if len(fell) != len(mu):
            print(f"{p}: {len(fell)} robots, expected {len(mu)}", file=sys.stderr)
            return 2
        print(p)
        print("  friction band | robots | falls | mean position error of those standing (m)")
        for lo, hi, n, f, e in band_table(mu, fell, pos, args.edges):
            print(f"  [{lo:g}, {hi:g}{']' if hi == args.edges[-1] else ')'} | {n} | {f} | {e:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
