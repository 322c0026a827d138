"""`p2p-mjx eval PROTOCOL --policy P.npz --out DIR`: the paper's evaluation protocols."""
from __future__ import annotations

import json
import time

from p2p_mjx.errors import UserError

PROTOCOLS = ("single",)


def add_arguments(p):
    p.add_argument("protocol", help=f"one of {', '.join(PROTOCOLS)}")
    p.add_argument("--policy", required=True, help="exported .npz policy")
    p.add_argument("--out", required=True, help="output folder (metrics.json, table.md)")
    p.add_argument("--n", type=int, default=1000, help="robots per duration group")
    p.add_argument("--settle", type=float, default=1.0, help="standing time before the error is read, s")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--gin", nargs="*", default=[], help="env gin files (default: stage-1 defaults)")
    p.add_argument("--gin_param", nargs="*", default=[])


def run(args):
    if args.protocol not in PROTOCOLS:
        raise UserError(f"unknown protocol {args.protocol!r}; expected one of {', '.join(PROTOCOLS)}")
    if args.n <= 0 or args.settle < 0:
        raise UserError(f"--n must be > 0 and --settle >= 0 (got {args.n}, {args.settle})")
    from p2p_mjx import evaluate
    from p2p_mjx.config import load_gin
    from p2p_mjx.policy_np import NumpyPolicy
    from p2p_mjx.robot import ROBOT_NAME, robot_spec

    pol = NumpyPolicy.load(args.policy, expect_joint_names=robot_spec().joint_names, expect_robot=ROBOT_NAME)
    env_cfg, _ = load_gin(args.gin, args.gin_param)
    t0 = time.time()
    res = evaluate.single_p2p(evaluate.jax_policy(pol), env_cfg, args.n, settle_s=args.settle, seed=args.seed)
    res["policy"] = str(args.policy)
    res["wall_s"] = round(time.time() - t0, 1)
    evaluate.write(res, args.out)
    print(evaluate.summary_table(res))
    print(json.dumps({"wall_s": res["wall_s"], "out": args.out}))
