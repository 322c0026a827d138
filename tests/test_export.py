"""Export round trip: numpy policy == Flax policy; the loader refuses malformed or foreign files."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from p2p_mjx import cli, ppo, robot
from p2p_mjx.checkpoint import Checkpointer, load_config
from p2p_mjx.policy_np import FORMAT_VERSION, NumpyPolicy, PolicyFormatError
from p2p_mjx.train import train
from train_fixtures import ROOT, smoke_cfgs, smoke_env, tmpdir


@pytest.fixture(scope="module")
def exported():
    env_cfg, ppo_cfg = smoke_cfgs()
    run = tmpdir("export")
    r = train(run, env_cfg, ppo_cfg, num_updates=2, env=smoke_env(), progress=False, tensorboard=False,
              return_state=True)
    out = run / "policy.npz"
    assert cli.main(["export", str(run), "--out", str(out)]) == 0
    return run, out, r.state


def test_numpy_policy_matches_flax(exported):
    run, out, ts = exported
    _, ppo_cfg, d = load_config(run)
    pol = NumpyPolicy.load(out, expect_joint_names=robot.robot_spec().joint_names, expect_robot=robot.ROBOT_NAME)
    n = d["observation_size"]["state"]
    assert pol.obs_size == n == 945 and pol.action_size == 12
    act = ppo.make_deterministic_policy((d["observation_size"], d["action_size"]), ppo_cfg)
    rng = np.random.default_rng(0)
    mean = np.asarray(ts.normalizer.mean["state"])
    obs = (mean + rng.normal(size=(64, n)) * np.maximum(np.asarray(ts.normalizer.std["state"]), 0.1)).astype(np.float32)
    ref = np.asarray(act(ts.params.policy, ts.normalizer, obs))
    got = np.stack([pol(o) for o in obs])
    np.testing.assert_allclose(got, ref, atol=1e-5, rtol=0)
    np.testing.assert_allclose(pol(obs), ref, atol=1e-5, rtol=0)  # batched call too
    np.testing.assert_allclose(pol.obs_std, np.asarray(ts.normalizer.std["state"]))  # incl. the std floor


def test_export_contents(exported):
    run, out, _ = exported
    with np.load(out, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    spec = robot.robot_spec()
    assert int(a["format_version"]) == FORMAT_VERSION and str(a["robot_name"]) == robot.ROBOT_NAME
    assert tuple(a["joint_names"]) == spec.joint_names
    np.testing.assert_allclose(a["default_qpos"], spec.default_qpos)
    env_cfg, _, d = load_config(run)
    assert float(a["action_scale"]) == env_cfg.action_scale and str(a["config_hash"]) == d["config_hash"]
    assert int(a["obs_layout_sizes"].sum()) * int(a["obs_frames"]) == 945
    assert int(a["checkpoint_update"]) == Checkpointer(run).latest_step() == 2
    assert not list(out.parent.glob(".policy.npz.*"))  # no temp file left behind


def test_loader_needs_no_jax(exported):
    _, out, _ = exported
    code = (f"import sys; from p2p_mjx.policy_np import NumpyPolicy; p = NumpyPolicy.load({str(out)!r}); "
            "import numpy as np; p(np.zeros(p.obs_size)); assert 'jax' not in sys.modules, 'jax imported'")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def _variant(out, tmp_path, name, edit):
    with np.load(out, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    edit(a)
    p = tmp_path / f"{name}.npz"
    np.savez(p, **a)
    return p


@pytest.mark.parametrize("name,edit,match", [
    ("missing", lambda a: a.pop("obs_std"), "missing key 'obs_std'"),
    ("shape", lambda a: a.__setitem__("obs_mean", a["obs_mean"][:-1]), "'obs_mean' has shape"),
    ("layer", lambda a: a.__setitem__("w1", a["w1"][:-1]), "do not chain"),
    ("version", lambda a: a.__setitem__("format_version", np.int64(FORMAT_VERSION + 1)), "format_version"),
    ("nan", lambda a: a["w0"].__setitem__((0, 0), np.nan), "NaN"),
    ("pickle", lambda a: a.__setitem__("joint_names", np.array(list(a["joint_names"]), dtype=object)),
     "not a readable policy"),
])
def test_loader_rejects_malformed(exported, tmp_path, name, edit, match):
    p = _variant(exported[1], tmp_path, name, edit)
    with pytest.raises(PolicyFormatError, match=match) as e:
        NumpyPolicy.load(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_loader_rejects_other_joint_order_and_robot(exported):
    out = exported[1]
    names = robot.robot_spec().joint_names
    with pytest.raises(PolicyFormatError, match="joint order differs .* index 0"):
        NumpyPolicy.load(out, expect_joint_names=robot.JOINT_ORDER_REFERENCE[::-1])
    with pytest.raises(PolicyFormatError, match="joint order differs .* index 1"):
        NumpyPolicy.load(out, expect_joint_names=robot.JOINT_ORDER_REFERENCE)  # breadth-first order
    with pytest.raises(PolicyFormatError, match="robot 'azureloong', expected 'g1'"):
        NumpyPolicy.load(out, expect_robot="g1")
    NumpyPolicy.load(out, expect_joint_names=names)


def test_not_an_npz_and_missing_file(tmp_path, capsys):
    p = tmp_path / "junk.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(PolicyFormatError, match="not a readable policy"):
        NumpyPolicy.load(p)
    with pytest.raises(FileNotFoundError, match="policy file not found"):
        NumpyPolicy.load(tmp_path / "absent.npz")


def test_plot(exported):
    run = exported[0]
    assert cli.main(["plot", str(run)]) == 0
    assert (run / "learning_curves.png").stat().st_size > 10_000


def test_export_without_observation_normalization(exported):
    # fast_reflike.gin trains with PPOConfig.normalize_observations=False: the export then carries an
    # identity normalizer and no clip, and numpy still equals Flax on raw observations. The fixture's
    # run, its config switched (export reads params by key path; the normalizer is then ignored).
    import json
    import shutil
    run, _, ts = exported
    other = tmpdir("export_nonorm")
    shutil.rmtree(other, ignore_errors=True)
    shutil.copytree(run, other)
    cfg = json.loads((other / "config.json").read_text())
    cfg["ppo"]["normalize_observations"] = False
    (other / "config.json").write_text(json.dumps(cfg))
    out = other / "policy_nonorm.npz"
    assert cli.main(["export", str(other), "--out", str(out)]) == 0
    pol = NumpyPolicy.load(out)
    np.testing.assert_array_equal(pol.obs_mean, 0.0)
    np.testing.assert_array_equal(pol.obs_std, 1.0)
    _, ppo_cfg, d = load_config(other)
    assert not ppo_cfg.normalize_observations
    act = ppo.make_deterministic_policy((d["observation_size"], d["action_size"]), ppo_cfg)
    obs = (np.random.default_rng(1).normal(size=(16, 945)) * 3).astype(np.float32)  # beyond any clip of 5
    ref = np.asarray(act(ts.params.policy, ts.normalizer, obs))
    np.testing.assert_allclose(pol(obs), ref, atol=1e-5, rtol=0)


def test_every_checkpoint_kept_and_several_exported_in_one_call(tmp_path, capsys):
    """`keep_checkpoints=0` keeps every checkpoint where the default keeps the newest two, and `export
    --steps` writes OUT/policy_u<U>.npz per update, each the same file a single `--step U` export
    writes; a missing update or a file for OUT is refused by name before anything is written."""
    import dataclasses
    env_cfg, ppo_cfg = smoke_cfgs()
    cfg = dataclasses.replace(ppo_cfg, checkpoint_every=1)  # the compiled step is shared with the fixture's
    runs = {}
    for keep in (0, 2):
        runs[keep] = tmp_path / f"keep{keep}"
        train(runs[keep], env_cfg, cfg, num_updates=3, env=smoke_env(), progress=False, tensorboard=False,
              keep_checkpoints=keep)
    assert Checkpointer(runs[0], read_only=True).all_steps() == [1, 2, 3]
    assert Checkpointer(runs[2], read_only=True).all_steps() == [2, 3]
    run, out = runs[0], tmp_path / "exports"
    assert cli.main(["export", str(run), "--out", str(out), "--steps", "3", "1"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["policy_u1.npz", "policy_u3.npz"]
    assert cli.main(["export", str(run), "--out", str(tmp_path / "one.npz"), "--step", "1"]) == 0
    with np.load(out / "policy_u1.npz") as a, np.load(tmp_path / "one.npz") as b, np.load(out / "policy_u3.npz") as c:
        assert sorted(a.files) == sorted(b.files) and all(np.array_equal(a[k], b[k]) for k in a.files)
        assert int(a["checkpoint_update"]) == 1 and int(c["checkpoint_update"]) == 3
        assert not np.array_equal(a["w0"], c["w0"])  # two updates apart: other weights
    capsys.readouterr()
    for argv, why in (([str(tmp_path / "none"), "--steps", "2", "9"], "no checkpoint at update [9] (have [1, 2, 3])"),
                      ([str(tmp_path / "x.npz"), "--steps", "2"], "with --steps, a folder"),
                      ([str(tmp_path / "y"), "--steps", "2", "--step", "2"], "--step and --steps: give one")):
        assert cli.main(["export", str(run), "--out", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert why in err and "\n" not in err, err
    assert not (tmp_path / "none").exists() and not (tmp_path / "y").exists()
    with pytest.raises(Exception, match="--keep_checkpoints: expected N >= 0"):
        train(tmp_path / "neg", env_cfg, cfg, num_updates=1, env=smoke_env(), progress=False, keep_checkpoints=-1)
