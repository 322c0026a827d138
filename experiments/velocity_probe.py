"""Base velocity of a policy under a few fixed commands (MJX, CPU or GPU): the mean over the move
(what tracking asks for) and the standard deviation (mostly the gait's sway), per axis.

    python experiments/velocity_probe.py --policy P.npz [--T 2.7] [--n 4] [--v 0.22 [0.44 ...]] [--clean]

Commands: forward, backward, left, right (the displacement of v m/s for T s; default 0.22, several
speeds one after another) and a stand-in-place move (0, 0, 0.3 rad). Prints one line per command;
the robots see the training config's noise and randomization (the policy's own env config), or
neither with --clean (is a bias the policy's, or the randomization's?), n robots per command.
"""
from __future__ import annotations

import argparse

import numpy as np

from p2p_mjx import evaluate as E
from p2p_mjx.analysis import deterministic
from p2p_mjx.deploy import policy_env_config
from p2p_mjx.policy_np import NumpyPolicy


def probe(pol, T: float, n: int, seed: int = 0, v: float = 0.22, clean: bool = False) -> list[dict]:
    cfg = policy_env_config(pol)
    if clean:
        cfg = deterministic(cfg)
    cmds = [(v * T, 0, 0), (-v * T, 0, 0), (0, v * T, 0), (0, -v * T, 0), (0, 0, 0.3)]
    k = len(cmds) * n
    xis = np.zeros((k, E.SCRIPT_LEN, 3), np.float32)
    Ts = np.full((k, E.SCRIPT_LEN), cfg.commands.gait_period, np.float32)
    for i, c in enumerate(cmds):
        xis[i * n:(i + 1) * n, 0], Ts[i * n:(i + 1) * n, 0] = c, T
    sim = E.simulate(pol, cfg, xis, Ts, seed=seed, batch=k)
    L, s = sim["logs"], sim["schedule"]
    rows = []
    for i, c in enumerate(cmds):
        idx = range(i * n, (i + 1) * n)
        seg = np.stack([L["vxy"][j, s[j, 0]:s[j, 1]] for j in idx])  # (n, steps, 2) world xy velocity
        fell = float(np.mean([L["fell"][j, :s[j, 1]].max() > 0.5 for j in idx]))
        rows.append({"command": c, "v_cmd": (c[0] / T, c[1] / T), "v_mean": seg.mean(axis=(0, 1)).tolist(),
                     "v_std": seg.std(axis=1).mean(axis=0).tolist(), "fell": fell})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True)
    p.add_argument("--T", type=float, default=2.7, help="move duration, s (a multiple of the gait period)")
    p.add_argument("--n", type=int, default=4, help="robots per command")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--v", type=float, nargs="+", default=[0.22], help="commanded speed(s), m/s")
    p.add_argument("--clean", action="store_true", help="observation/action noise and randomization off")
    a = p.parse_args(argv)
    if any(v <= 0 for v in a.v):
        p.error(f"--v: speeds must be > 0, got {a.v}")
    pol = NumpyPolicy.load(a.policy)
    rows = [r for v in a.v for r in probe(pol, a.T, a.n, a.seed, v, a.clean)]
    for r in rows:
        print(f"command {tuple(round(x, 3) for x in r['command'])}: commanded v ({r['v_cmd'][0]:+.3f}, "
              f"{r['v_cmd'][1]:+.3f}) m/s, mean v ({r['v_mean'][0]:+.3f}, {r['v_mean'][1]:+.3f}), "
              f"std ({r['v_std'][0]:.3f}, {r['v_std'][1]:.3f}), falls {r['fell']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
