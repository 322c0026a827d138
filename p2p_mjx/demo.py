"""`p2p-mjx demo`: the shipped default policy walking a built-in command script in CPU MuJoCo at
1 kHz (the sim2sim controller, no noise): stand, forward, lateral, turn, diagonal, a continuous
sequence, stop. Prints the per-command error table and writes the trajectory plot and JSON."""
from __future__ import annotations

import pathlib

from p2p_mjx.deploy import DEFAULT_POLICY, load_policy, policy_env_config
from p2p_mjx.sim2sim import SimOptions, format_table, parse_script, run_sim2sim, write_outputs

DEMO_SCRIPT = {
    "commands": [
        {"stand": 0.9},
        {"name": "forward", "dx": 0.6, "duration": 1.8},
        {"stand": 0.9},
        {"name": "lateral", "dy": 0.4, "duration": 1.8},
        {"stand": 0.9},
        {"name": "turn", "dyaw": 0.9, "duration": 1.8},
        {"stand": 0.9},
        {"name": "diagonal", "dx": 0.5, "dy": -0.3, "duration": 1.8},
        {"stand": 0.9},
        {"name": "seq1", "dx": 0.5, "dyaw": 0.4, "duration": 1.8},
        {"name": "seq2", "dx": 0.4, "dy": 0.25, "duration": 1.8},
        {"name": "seq3", "dx": -0.3, "dyaw": -0.5, "duration": 1.8},
        {"name": "stop", "stand": 1.8},
    ],
    "settle": 0.5,
}


def add_arguments(p):
    p.add_argument("--policy", default=str(DEFAULT_POLICY), help="exported .npz policy (default: the shipped one)")
    p.add_argument("--out", default="runs/demo", help="output folder (sim2sim.json, sim2sim.png)")
    p.add_argument("--video", action="store_true", help="also write an MP4 (needs an offscreen GL context)")
    p.add_argument("--no-plot", action="store_true")


def run(args) -> int:
    policy = load_policy(args.policy)
    cfg = policy_env_config(policy)
    script = parse_script(DEMO_SCRIPT, "<demo script>", cfg)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = run_sim2sim(policy, script, cfg, opts=SimOptions(video=str(out / "sim2sim.mp4") if args.video else None))
    paths = write_outputs(result, out, plot=not args.no_plot)
    print(f"policy {args.policy}: built-in script, CPU MuJoCo at 1 kHz (PD) / 100 Hz (policy)")
    print(format_table(result))
    if "video" in result:
        v = result["video"]
        print(f"video: {v['path']}" if v["path"] else f"video: {v['note']}")
    print("wrote " + ", ".join(paths.values()))
    return 1 if result["summary"]["fell"] else 0
