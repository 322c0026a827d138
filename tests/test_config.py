"""Gin configs (issue 2, Deliver 5): the three files load, bad bindings name file and field, and the
stage values equal REFERENCE.md's."""
from __future__ import annotations

import pathlib

import gin
import pytest

from p2p_mjx.config import ConfigError, EnvConfig, RewardWeights, load_gin

CONFIGS = pathlib.Path(__file__).resolve().parent.parent / "experiments" / "configs"


@pytest.fixture(autouse=True)
def _clear_gin():
    yield
    gin.clear_config()


@pytest.mark.parametrize("name", sorted(p.stem for p in CONFIGS.glob("*.gin")))
def test_gin_files_load(name):
    env, ppo = load_gin([CONFIGS / f"{name}.gin"])
    assert isinstance(env, EnvConfig)
    if name == "smoke":
        assert ppo.num_envs == 32 and env.episode_length_s == 2.0 and env.episode_steps == 200
        assert ppo.policy_init_scale == 0.01 and ppo.entropy_coef == 0.0  # what makes it learn (test_ppo)
    else:
        assert ppo.policy_init_scale == 1.0  # Brax's init: the recorded runs' configs are unchanged
    w = env.rewards
    coarse = name.startswith("fast_coarse")
    if name in ("fast_prior", "fast_reflike_prior") or coarse:
        assert env.gait_prior_amp == 0.25 and env.commands.reset_moving and ppo.num_envs == 8192
    else:
        assert env.gait_prior_amp == 0.0  # the published method everywhere else
    if name in ("fast_reflike", "fast_reflike_prior") or coarse:
        assert env.pd_target_lowpass == 0.0 and ppo.init_action_std == 1.0 and not ppo.normalize_observations
    if coarse:
        assert (w.velocity_coarse, w.position_coarse) == (6.0, 4.0) and w.velocity == 6.0
    else:
        assert w.velocity_coarse == 0.0 and w.position_coarse == 0.0  # not in the paper: off
    assert w.swing_vxy == (0.0 if name == "fast_coarse_free_swing" else 1.5)


def test_stage1_equals_defaults():
    env, ppo = load_gin([CONFIGS / "stage1.gin"])
    assert env == EnvConfig() and ppo.learning_rate == 1e-4


def test_stage2_values_equal_reference():
    env, ppo = load_gin([CONFIGS / "stage2.gin"])
    r, w = env.randomization, env.rewards
    # REFERENCE.md §8 S2 column
    assert r.kp_scale == (0.5, 1.5) and r.kd_scale == (0.5, 1.5)
    assert r.base_mass_add == (0.0, 5.0) and r.link_mass_scale == (0.9, 1.1)
    assert r.joint_friction_scale == (0.1, 2.0) and r.ground_friction == (0.1, 3.0)
    assert r.base_com_offset == 0.05 and r.pd_delay_max == 20
    assert r.push_velocity == 0.2 and r.push_interval_s == 6.0
    # §2 yaw-rate range, §6 noise level, §9 learning rate
    assert env.commands.wz_range == (-0.8, 0.8) and env.noise.level == 1.0 and ppo.learning_rate == 1e-5
    # §7 S2 weights (the second number of each [S1; S2] pair); the others are shared with S1
    s2 = dict(position=5, position_log=5, velocity=7, heading=6, yaw_rate=6, touchdown_speed=-1, upright=4, flat_base=-8,
              base_acc=0.3)
    for k, v in RewardWeights().as_dict().items():
        assert getattr(w, k) == pytest.approx(s2.get(k, v)), k
    assert w.vleg_symmetry == 55 and w.stop == 5 and w.action_filter == -4


def _write(tmp_path, text):
    p = tmp_path / "bad.gin"
    p.write_text(text)
    return p


def test_unknown_field_names_file_and_field(tmp_path):
    p = _write(tmp_path, "RewardWeights.positon = 5.0\n")
    with pytest.raises(ConfigError) as ei:
        load_gin([p])
    msg = str(ei.value)
    assert str(p) in msg and "positon" in msg


def test_unknown_configurable_names_file(tmp_path):
    p = _write(tmp_path, "NoSuchConfig.x = 1\n")
    with pytest.raises(ConfigError) as ei:
        load_gin([p])
    assert str(p) in str(ei.value) and "NoSuchConfig" in str(ei.value)


@pytest.mark.parametrize("binding,field", [
    ("RewardWeights.position = 'five'", "RewardWeights.position"),
    ("EnvConfig.substeps = 5.5", "EnvConfig.substeps"),
    ("NoiseConfig.enabled = 1", "NoiseConfig.enabled"),
    ("RandomizationConfig.kp_scale = 0.9", "RandomizationConfig.kp_scale"),
])
def test_wrong_type_names_file_and_field(tmp_path, binding, field):
    p = _write(tmp_path, binding + "\n")
    with pytest.raises(ConfigError) as ei:
        load_gin([p])
    msg = str(ei.value)
    assert str(p) in msg and field in msg


def test_bad_range_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="kp_scale"):
        load_gin([_write(tmp_path, "RandomizationConfig.kp_scale = (1.5, 0.5)\n")])
    with pytest.raises(ConfigError, match="nope.gin"):
        load_gin([tmp_path / "nope.gin"])
    # P2PEnv.reset is kinematic (no contact forces): the feet must start in the air
    for bad in ("0.0", "-0.01"):
        with pytest.raises(ConfigError, match="EnvConfig.reset_height_offset") as ei:
            load_gin([_write(tmp_path, f"EnvConfig.reset_height_offset = {bad}\n")])
        assert str(tmp_path / "bad.gin") in str(ei.value)
    assert EnvConfig(reset_height_offset=0.01).reset_height_offset == 0.01


def test_physics_dt_is_checked_and_sets_the_model_timestep(tmp_path):
    for bad in ("0.0", "0.02"):
        with pytest.raises(ConfigError, match="EnvConfig.physics_dt") as ei:
            load_gin([_write(tmp_path, f"EnvConfig.physics_dt = {bad}\n")])
        assert str(tmp_path / "bad.gin") in str(ei.value)
    with pytest.raises(ConfigError, match="EnvConfig.substeps"):
        EnvConfig(substeps=0)
    from p2p_mjx.env import P2PEnv  # the XML says 0.002 s; the config must win, on CPU and in MJX
    env = P2PEnv(EnvConfig(physics_dt=0.001, substeps=10))
    assert env.mj_model.opt.timestep == 0.001
    assert float(env.mx.opt.timestep) == pytest.approx(0.001)
    assert env.cfg.dt == pytest.approx(0.01)
