"""The shipped default policy (experiments/policies/azureloong_p2p.npz) in CPU MuJoCo at 1 kHz through the
deploy controller: it loads and validates, `p2p-mjx demo` runs on it, and a short piece of the held-out
script stays within regression bounds.

The bounds are the shipped policy's measured errors on these few moves plus a margin (issue 4's line,
<= 0.15 m and <= 0.11 rad, is over a whole held-out script: experiments/policies/README.md). They fail if
the file, the controller, the observation layout or the simulator model drifts; tighten them when a better
policy ships."""
from __future__ import annotations

import json

import numpy as np
import pytest

from p2p_mjx import cli
from p2p_mjx.deploy import DEFAULT_POLICY, load_policy, policy_env_config
from p2p_mjx.robot import robot_spec
from p2p_mjx.sim2sim import load_script, parse_script, run_sim2sim

HELDOUT = DEFAULT_POLICY.parent.parent / "commands" / "heldout_p2p20.json"


@pytest.fixture(scope="module")
def policy():
    return load_policy(DEFAULT_POLICY)


def test_default_policy_is_for_this_robot(policy):
    spec = robot_spec()
    assert policy.robot_name == "azureloong" and policy.joint_names == spec.joint_names
    np.testing.assert_allclose(policy.default_qpos, spec.default_qpos, atol=1e-6)
    assert policy.obs_size == 63 * 15 and policy.obs_frames == 15  # the actor's 15 x 63 history
    a = policy(np.zeros(policy.obs_size, np.float32))
    assert a.shape == (12,) and np.all(np.isfinite(a))


def test_demo_walks_on_the_default_policy(tmp_path, capsys):
    rc = cli.main(["demo", "--out", str(tmp_path), "--no-plot"])
    out = json.loads((tmp_path / "sim2sim.json").read_text())["summary"]
    assert rc == 0 and not out["fell"] and out["moves_scored"] == 7
    # measured 2026-12-25 (CPU, the soup of the policy before it and edge50 686): x 0.045 m, y 0.036 m, heading 0.047 rad,
    # position 0.063 m
    assert out["mean_position_error"] < 0.10
    assert out["mean_abs_error"]["heading"] < 0.10
    assert "mean |error| over 7 moves" in capsys.readouterr().out


def test_heldout_moves_one_per_duration_within_bounds(policy):
    cfg = policy_env_config(policy)
    full = json.loads(HELDOUT.read_text())["commands"]
    picked = ["p2p05", "p2p02", "p2p09", "p2p07"]  # 0.9, 1.8, 2.7, 3.6 s; forward and backward, with sideways parts and turns
    cmds = []
    for name in picked:
        i = next(k for k, c in enumerate(full) if c.get("name") == name)
        cmds += [full[i], full[i + 1]]  # the move and its 1.8 s stand
    script = parse_script({"commands": cmds}, "held-out subset", cfg)
    assert len(load_script(HELDOUT, cfg).commands) == 40  # the subset's source is the 20-move held-out script
    res = run_sim2sim(policy, script, cfg)
    moves = [c for c in res["commands"] if not c["standing"]]
    assert [c["name"] for c in moves] == picked and not res["summary"]["fell"]
    pos = np.array([c["position_error"] for c in moves])
    head = np.array([abs(c["heading_error"]) for c in moves])
    # measured 2026-12-25 (this subset, CPU, the soup of the policy before it and edge50 686): position
    # 0.066 / 0.230 / 0.259 / 0.053 m (mean 0.152), heading 0.024 / 0.033 / 0.050 / 0.014 rad (mean
    # 0.030); in the whole 20-move script 0.106 m / 0.066 rad
    assert pos.mean() < 0.22 and pos.max() < 0.33
    assert head.mean() < 0.07 and head.max() < 0.12
