"""The jitted, vmapped env (issue 2 acceptance): 300 NaN-free steps over 8 robots, identical pytree
structure for reset/step/auto_reset, no recompilation (also when the reward weights change),
observation shapes, non-negative reward, falls ending episodes that auto-reset restarts, time-out truncation."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import N_ROBOTS


def _sig(tree):
    """Structure, shapes, dtypes and weak types: what jit keys its compiled programs on."""
    leaves, treedef = jax.tree.flatten(tree)
    return treedef, [(x.shape, x.dtype, getattr(x, "weak_type", False)) for x in leaves]


@pytest.fixture(scope="module")
def rollout(env_default):
    ce = env_default
    st = ce.reset(ce.keys(0))
    s0 = st
    key = jax.random.PRNGKey(1)
    bad, rmin, dones, stepped, restarted = [], np.inf, 0, None, []
    for t in range(300):
        key, k = jax.random.split(key)
        st = ce.step(st, 0.5 * jax.random.normal(k, (N_ROBOTS, 12)), ce.weights)
        stepped = stepped or st
        for name, x in (("state", st.obs["state"]), ("privileged_state", st.obs["privileged_state"]),
                        ("reward", st.reward), ("qpos", st.data.qpos)):
            if not np.all(np.isfinite(np.asarray(x))):
                bad.append((t, name))
        rmin = min(rmin, float(st.reward.min()))
        done = np.asarray(st.done) > 0
        dones += int(done.sum())
        st = ce.auto_reset(st)
        if done.any():  # the episodes that ended start over: step count 0, base back at the reset height
            restarted.append(bool(np.all(np.asarray(st.info["steps"])[done] == 0)
                                  and np.allclose(np.asarray(st.data.qpos)[done, 2], np.asarray(s0.data.qpos)[0, 2])))
    return dict(reset=s0, stepped=stepped, final=st, bad=bad, rmin=rmin, dones=dones, restarted=restarted)


def test_300_steps_no_nan(rollout):
    assert rollout["bad"] == []


def test_falls_end_episodes_and_auto_reset_restarts_them(rollout):
    # random actions (std 0.5) topple robots well inside 3 s; each one that ends starts a fresh episode
    assert rollout["dones"] > 0
    assert len(rollout["restarted"]) > 0 and all(rollout["restarted"])


def test_total_reward_nonnegative(rollout):
    assert rollout["rmin"] >= 0.0


def test_obs_shapes(env_default, rollout):
    st = rollout["reset"]
    assert {k: v.shape[1:] for k, v in st.obs.items()} == {"state": (945,), "privileged_state": (615,)}
    assert env_default.env.observation_size == {"state": 945, "privileged_state": 615}
    assert env_default.env.action_size == 12


def test_reset_step_autoreset_same_structure(env_default, rollout):
    r, s = _sig(rollout["reset"]), _sig(rollout["stepped"])
    assert r[0] == s[0]
    assert r[1] == s[1]
    a = env_default.auto_reset(rollout["stepped"])
    assert _sig(a) == s


def test_reset_state_has_no_weak_types_and_scripts_keep_the_signature(env_det):
    """No weak-typed leaf after reset: script_T used to be weak-typed (filled from a Python float), so a
    state whose script was set (set_script, evaluators, tests) had another signature and recompiled
    the ~30 s env step."""
    ce = env_det
    st = ce.reset(ce.keys(4))
    assert not [x for x in jax.tree.leaves(st) if getattr(x, "weak_type", False)]
    one = ce.env.set_script(jax.tree.map(lambda x: x[0], st), [[0.4, -0.1, 0.2]], [1.8])
    assert _sig(jax.tree.map(lambda x: jax.numpy.stack([x] * N_ROBOTS), one)) == _sig(st)


def test_kinematic_reset_measures_and_steps_as_a_forward_reset(env_default):
    """P2PEnv.reset computes kinematics only, not mjx.forward: with every robot's randomized model, a
    full forward of the reset data measures the same (poses, foot Jacobians, contact forces: zero, the
    soles start in the air) and three steps from it give the same states, observations and rewards."""
    from mujoco import mjx
    from p2p_mjx import randomization
    ce = env_default
    env = ce.env
    s = ce.reset(ce.keys(11))

    @jax.jit
    @jax.vmap
    def forward_too(st):
        d = mjx.forward(randomization.apply(env.mx, st.params), st.data)
        # same leaf dtypes, no weak types: the compiled step takes it as it takes the reset state
        d = jax.tree.map(lambda ref, x: jax.lax.convert_element_type(x, ref.dtype), st.data, d)
        m = lambda dd: env._measure(dd, st.gait.force_hist, st.yaw)
        g = jnp.asarray(env.spec.foot_geom_ids)  # each foot box's lowest corner: centre - sum |R_zj| size_j
        lowest = jnp.min(d.geom_xpos[g, 2] - jnp.sum(jnp.abs(d.geom_xmat[g, 2, :]) * env.mx.geom_size[g], axis=-1))
        return st.replace(data=d), m(st.data), m(d), lowest

    full, meas_light, meas_full, lowest = forward_too(s)
    assert float(lowest.min()) > 0.02  # the soles start in the air (reset_height_offset 0.04 m)
    for k in meas_light:
        np.testing.assert_allclose(np.asarray(meas_light[k]), np.asarray(meas_full[k]), atol=1e-5, err_msg=k)
    assert np.abs(np.asarray(meas_full["foot_force"])).max() == 0.0
    key = jax.random.PRNGKey(12)
    for i in range(3):
        key, k = jax.random.split(key)
        a = 0.5 * jax.random.normal(k, (N_ROBOTS, 12))
        s = ce.step(s, a, ce.weights)
        if i == 0:
            n = ce.step._cache_size()  # compiled by now, here or by an earlier test
        full = ce.step(full, a, ce.weights)
        for name, x, y in (("qpos", s.data.qpos, full.data.qpos), ("qvel", s.data.qvel, full.data.qvel),
                           ("reward", s.reward, full.reward), ("state", s.obs["state"], full.obs["state"]),
                           ("privileged", s.obs["privileged_state"], full.obs["privileged_state"])):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-4, rtol=1e-5, err_msg=name)
    assert ce.step._cache_size() == n  # the forward-reset state did not recompile the step


def test_no_recompilation_and_weights_are_traced(env_default, rollout):
    ce = env_default
    st = rollout["final"]
    n_step, n_reset = ce.step._cache_size(), ce.reset._cache_size()
    assert n_step == 1 and n_reset == 1  # 300 calls so far, one compile
    w2 = {k: v * 2.0 + 1.0 for k, v in ce.weights.items()}
    st2 = ce.step(st, ce.zeros(), w2)
    ce.reset(ce.keys(7))
    assert ce.step._cache_size() == 1 and ce.reset._cache_size() == 1
    # the new weights took effect: terms are dt * w * r, so the torque term with w2 = 2 w + 1
    st1 = ce.step(st, ce.zeros(), ce.weights)
    t1, t2 = st1.metrics["reward/torque"], st2.metrics["reward/torque"]
    w = float(ce.weights["torque"])
    np.testing.assert_allclose(np.asarray(t2), np.asarray(t1) * (2 * w + 1) / w, rtol=1e-4)
    assert ce.step._cache_size() == 1


def test_metrics_carry_every_term(rollout):
    from p2p_mjx import rewards
    m = rollout["stepped"].metrics
    assert {f"reward/{k}" for k in rewards.REWARDS} <= set(m)
    assert {"err/position_track", "err/heading_track", "err/position_final", "err/heading_final"} <= set(m)


def test_time_out_sets_truncation(env_det):
    ce = env_det  # episode_length_s 0.05 -> episode_steps = 5
    assert ce.env.cfg.episode_steps == 5
    st = ce.reset(ce.keys(2))
    for t in range(1, 6):
        st = ce.step(st, ce.zeros(), ce.weights)
        np.testing.assert_array_equal(st.info["steps"], t)
        expect = 1.0 if t == 5 else 0.0
        np.testing.assert_array_equal(st.info["truncation"], expect)
        np.testing.assert_array_equal(st.done, expect)
        assert not np.any(np.asarray(st.info["fell"]))
    st = ce.auto_reset(st)  # a fresh episode where done
    np.testing.assert_array_equal(st.info["steps"], 0)
    np.testing.assert_allclose(st.data.qpos[:, 2], 1.11 + 0.04, atol=1e-6)  # reset 0.04 m above nominal


def test_random_episode_start_shortens_only_the_first_episode(env_det):
    ce = env_det  # 5 policy steps per episode
    st = ce.reset(ce.keys(3))
    # as if the reset had drawn a moving first period (EnvConfig.reset_moving): its targets must not survive
    t = st.targets
    st = st.replace(targets=t.replace(standing=jnp.zeros_like(t.standing), v_des=jnp.ones_like(t.v_des),
                                      p_hat=t.p_hat + 0.3, th_hat=t.th_hat + 0.2),
                    cmd=st.cmd.replace(v_f=jnp.ones_like(st.cmd.v_f)))
    late = jax.vmap(ce.env.random_episode_start)(st, ce.keys(4))
    steps = np.asarray(late.info["steps"])
    assert steps.dtype == np.int32 and steps.min() >= 0 and steps.max() <= 4 and len(set(steps)) > 1
    # a standing first period of 1..90 policy steps (one 0.9 s gait period), so gait clocks desync
    np.testing.assert_array_equal(late.cmd.xi0, 0.0)
    T0 = np.asarray(late.cmd.T0)
    assert T0.min() >= 0.01 - 1e-6 and T0.max() <= 0.9 + 1e-6 and len(set(np.round(T0 / 0.01))) > 1
    np.testing.assert_allclose(T0 / 0.01, np.round(T0 / 0.01), atol=1e-4)
    np.testing.assert_array_equal(late.data.qpos, st.data.qpos)  # the robot itself is as reset
    # the first step is scored against the standing period: hold the start pose, no velocity target
    np.testing.assert_array_equal(late.targets.standing, True)
    np.testing.assert_allclose(late.targets.p_hat, late.cmd.start_xy, atol=1e-6)
    np.testing.assert_allclose(late.targets.th_hat, late.cmd.start_yaw, atol=1e-6)
    np.testing.assert_array_equal(late.targets.v_des, 0.0)
    np.testing.assert_array_equal(late.cmd.v_f, 0.0)
    nxt = ce.step(late, ce.zeros(), ce.weights)  # the compiled step: same signature
    np.testing.assert_array_equal(nxt.done, (steps == 4).astype(np.float32))  # 5th step -> time-out
    np.testing.assert_array_equal(ce.auto_reset(nxt).info["steps"], np.where(steps == 4, 0, steps + 1))
