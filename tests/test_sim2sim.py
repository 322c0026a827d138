"""sim2sim / demo: command-script validation, policy-file errors, the CLI, the scoring math.
Uses stand-in policies (random-weight MLP / zero actions) where the weights do not matter; the shipped policy: test_default_policy.py."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from p2p_mjx import cli, sim2sim
from p2p_mjx.config import NoiseConfig
from p2p_mjx.deploy import StandInPolicy, load_policy
from p2p_mjx.errors import UserError
from p2p_mjx.sim2sim import parse_script


# ------------------------------------------------------------------------------ command scripts
@pytest.mark.parametrize("doc, match", [
    ({"commands": []}, r"non-empty list"),
    ({"cmds": [{"stand": 1}]}, r"unknown top-level keys \['cmds'\]"),
    ({"commands": [{"dx": 0.5}]}, r"commands\[0\]\.duration: missing"),
    ({"commands": [{"stand": 0.9}, {"dx": 0.5, "duration": 1.7}]}, r"commands\[1\]\.duration: expected a positive multiple"),
    ({"commands": [{"dx": "0.5", "duration": 1.8}]}, r"commands\[0\]\.dx: expected a finite number"),
    ({"commands": [{"dx": 0.5, "dz": 1, "duration": 1.8}]}, r"commands\[0\]: unknown keys \['dz'\]"),
    ({"commands": [{"stand": -1}]}, r"commands\[0\]\.stand: expected a duration"),
    ({"commands": [{"stand": 0.9, "dx": 1}]}, r"commands\[0\]: a stand takes only"),
    ({"commands": [3]}, r"commands\[0\]: expected an object"),
    ({"commands": [{"stand": 0.9}], "settle": -2}, r"settle: expected >= 0"),
])
def test_bad_scripts_give_one_clear_error(doc, match):
    with pytest.raises(UserError, match=match):
        parse_script(doc, "s.json")


def test_script_files(tmp_path):
    with pytest.raises(UserError, match="command script not found"):
        sim2sim.load_script(tmp_path / "nope.json")
    p = tmp_path / "bad.json"
    p.write_text('{"commands": [ {"dx": 0.5,, } ]}')
    with pytest.raises(UserError, match=r"bad.json: not valid JSON \(line 1"):
        sim2sim.load_script(p)
    p = tmp_path / "ok.json"
    p.write_text(json.dumps([{"stand": 0.9}, {"dx": 2.0, "duration": 1.8, "name": "far"}]))
    s = sim2sim.load_script(p)
    assert [c.name for c in s.commands] == ["stand", "far"] and s.commands[1].xi == (2.0, 0.0, 0.0)
    assert any("outside the trained range" in w for w in s.warnings)
    y = tmp_path / "ok.yaml"
    y.write_text("commands:\n  - {dy: 0.2, duration: 0.9}\nsettle: 0.5\n")
    try:
        import yaml  # noqa: F401
    except ImportError:
        with pytest.raises(UserError, match="PyYAML"):
            sim2sim.load_script(y)
    else:
        s = sim2sim.load_script(y)
        assert s.commands[0].xi == (0.0, 0.2, 0.0) and s.settle == 0.5


# ------------------------------------------------------------------------------ policy files
def write_stand_in_npz(path, scale=0.0, hidden=(512, 256, 128), **override):
    """An .npz in the exporter's format (p2p_mjx/export.py keys) holding a StandInPolicy's weights."""
    from p2p_mjx import observations
    from p2p_mjx.config import EnvConfig, to_dict
    from p2p_mjx.policy_np import FORMAT_VERSION
    from p2p_mjx.robot import ROBOT_NAME, robot_spec
    spec, cfg, lay = robot_spec(), EnvConfig(), observations.ACTOR_LAYOUT
    pol = StandInPolicy(hidden=hidden, scale=1.0)
    a = {"format_version": np.int64(FORMAT_VERSION), "robot_name": np.str_(ROBOT_NAME),
         "joint_names": np.asarray(spec.joint_names, dtype=np.str_), "default_qpos": spec.default_qpos,
         "action_scale": np.float64(cfg.action_scale), "action_clip": np.float64(cfg.action_clip),
         "policy_dt": np.float64(cfg.dt), "obs_mean": np.zeros(945, np.float32), "obs_std": np.ones(945, np.float32), "obs_clip": np.float64(5.0),
         "obs_frames": np.int64(15), "obs_layout_names": np.asarray([n for n, _, _ in lay], dtype=np.str_),
         "obs_layout_sizes": np.asarray([k for _, k, _ in lay], np.int64),
         "obs_layout_scales": np.asarray([c for _, _, c in lay], np.float64),
         "command_obs_scale": np.asarray(cfg.commands.obs_scale), "num_layers": np.int64(len(pol.layers)),
         "activation": np.str_("elu"), "distribution": np.str_("normal"), "config_hash": np.str_("test"),
         "config_json": np.str_(json.dumps({"env": to_dict(cfg), "ppo": {}}))}
    for i, (w, b) in enumerate(pol.layers):
        a[f"w{i}"], a[f"b{i}"] = w.T * (scale if i == len(pol.layers) - 1 else 1.0), b
    a.update(override)
    np.savez(path, **a)
    return path


def test_stand_in_npz_loads_and_mismatches_are_named(tmp_path):
    pol = load_policy(write_stand_in_npz(tmp_path / "ok.npz", scale=0.01))
    assert pol(np.zeros(945, np.float32)).shape == (12,)
    with pytest.raises(UserError, match=r"lay.npz: policy: observation layout"):
        load_policy(write_stand_in_npz(tmp_path / "lay.npz", obs_layout_scales=np.ones(8)))
    with pytest.raises(UserError, match=r"scale.npz: policy: action_scale is 0.5"):
        load_policy(write_stand_in_npz(tmp_path / "scale.npz", action_scale=np.float64(0.5)))
    with pytest.raises(UserError, match=r"joints.npz: .*joint"):
        names = np.asarray(list(reversed(StandInPolicy().joint_names)), dtype=np.str_)
        load_policy(write_stand_in_npz(tmp_path / "joints.npz", joint_names=names))


def test_bad_policy_files_give_one_clear_error(tmp_path):
    with pytest.raises(UserError, match=r"missing.npz: policy file not found"):
        load_policy(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"this is not an npz")
    with pytest.raises(UserError, match="junk.npz"):
        load_policy(junk)
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, w=np.zeros((3, 3)))
    with pytest.raises(UserError, match="wrong.npz"):
        load_policy(wrong)


def test_cli_prints_one_error_line(tmp_path, capsys):
    spec = tmp_path / "s.json"
    spec.write_text('{"commands": [{"dx": 0.5, "duration": 1.0}]}')
    rc = cli.main(["sim2sim", "--policy", str(tmp_path / "p.npz"), "--commands", str(spec), "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: ") and "commands[0].duration" in err[0]
    rc = cli.main(["demo", "--policy", str(tmp_path / "none.npz"), "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "none.npz: policy file not found" in err[0]


# ------------------------------------------------------------------------------ rollout + scoring
def test_errors_in_start_frame():
    start = np.array([1.0, 2.0, math.pi / 2])  # facing +y
    e = sim2sim._errors(start, (0.5, 0.0, 0.3), np.array([1.1, 2.45, math.pi / 2 + 0.25]))
    # target is (1.0, 2.5); the robot is 0.05 short along its x (= world +y) and 0.1 to its right
    assert e["x"] == pytest.approx(-0.05) and e["y"] == pytest.approx(-0.1) and e["heading"] == pytest.approx(-0.05)


def test_sim2sim_cli_with_stand_in_policy(tmp_path, capsys):
    pol = write_stand_in_npz(tmp_path / "zero.npz", scale=0.0)  # zero actions: PD holds the default pose
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps({"commands": [{"dx": 0.3, "duration": 0.9}, {"stand": 0.9}], "settle": 0.2}))
    rc = cli.main(["sim2sim", "--policy", str(pol), "--commands", str(spec), "--out", str(tmp_path / "o"),
                   "--noise", "--delay-ms", "2", "--video"])
    assert rc == 0
    out = json.loads((tmp_path / "o" / "sim2sim.json").read_text())
    assert (tmp_path / "o" / "sim2sim.png").stat().st_size > 1000
    assert len(out["commands"]) == 2 and out["commands"][0]["start"] is not None
    assert {"x", "y", "heading"} <= set(out["commands"][0]["error"])
    assert out["options"]["delay_ms"] == 2 and out["options"]["noise"]
    assert "video" in out and (out["video"]["path"] or out["video"]["note"].startswith("skipped"))
    text = capsys.readouterr().out
    assert "move0" in text and "real time" in text


def test_bench_runs():
    b = sim2sim.bench(StandInPolicy(scale=0.0), 200)
    assert b["policy_tick_us"] > b["pd_tick_us"] > 0 and b["rollout_real_time_factor"] > 0
    assert 0 < b["sim_step_us"] < 1000  # a 1 ms step of this model is far below real time


def test_sensor_model_delays_by_whole_ticks():
    m = type("D", (), {})()
    sm = sim2sim.SensorModel(NoiseConfig(), enabled=False, level=None, delay=2, seed=0)
    got = []
    for k in range(4):
        m.qpos, m.qvel = np.full(19, float(k)), np.zeros(18)
        got.append(sm.read(m))
    assert [g[0].q[0] for g in got] == [0, 1, 2, 3]  # newest
    assert [g[1].q[0] for g in got] == [0, 0, 0, 1]  # two ticks older (the first reading until then)
