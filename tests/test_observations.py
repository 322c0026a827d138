"""Observation layout (REFERENCE.md §6): every slice of the 63-dim actor frame and the 123-dim critic
frame against quantities recomputed independently with CPU MuJoCo from the state's qpos/qvel; history
order (newest first) and its shift; the noise std and its exact absence when disabled."""
from __future__ import annotations

import jax
import mujoco
import numpy as np
import pytest

from conftest import N_ROBOTS
from p2p_mjx.observations import ACTOR_DIM, ACTOR_LAYOUT, CRITIC_DIM, CRITIC_LAYOUT, layout_slices
from p2p_mjx.robot import FEET_DEFAULT_POS_IN_BASE, load_model, robot_spec

AS, CS = layout_slices(ACTOR_LAYOUT), layout_slices(CRITIC_LAYOUT)


def test_layout_sizes():
    assert ACTOR_DIM == 63 and CRITIC_DIM == 123
    assert [(k, s.start, s.stop) for k, s in AS.items()] == [
        ("command", 0, 10), ("q", 10, 22), ("dq", 22, 34), ("action", 34, 46), ("omega", 46, 49),
        ("roll_pitch", 49, 51), ("foot_pos", 51, 57), ("foot_rpy", 57, 63)]
    assert CS["rpy"] == slice(49, 52) and CS["pd_lag"] == slice(64, 76) and CS["com_offset"] == slice(120, 123)


def _rpy(R):
    return np.array([np.arctan2(R[2, 1], R[2, 2]), np.arcsin(-R[2, 0]), np.arctan2(R[1, 0], R[0, 0])])


@pytest.fixture(scope="module")
def two_steps(env_det):
    ce = env_det
    st0 = ce.reset(ce.keys(11))
    a1 = 0.4 * jax.random.normal(jax.random.PRNGKey(3), (N_ROBOTS, 12))
    st1 = ce.step(st0, a1, ce.weights)
    a2 = 0.4 * jax.random.normal(jax.random.PRNGKey(4), (N_ROBOTS, 12))
    st2 = ce.step(st1, a2, ce.weights)
    return st1, st2, np.asarray(a2)


def test_actor_and_critic_slices(env_det, two_steps):
    _, st, a = two_steps
    spec, m = robot_spec(), load_model()
    d = mujoco.MjData(m)
    q0 = spec.default_qpos
    for i in range(2):
        d.qpos[:], d.qvel[:] = np.asarray(st.data.qpos[i]), np.asarray(st.data.qvel[i])
        mujoco.mj_forward(m, d)
        act, crit = np.asarray(st.actor_hist[i, 0]), np.asarray(st.critic_hist[i, 0])
        np.testing.assert_array_equal(np.asarray(st.obs["state"][i, :63]), act)  # flat obs = row 0 first
        R = d.xmat[spec.base_body_id].reshape(3, 3)
        # command u: clocks from the integer counters; scale (2, 2, 0.2)
        c = st.cmd
        n, ng = round(float(c.T0[i]) / 0.01), 90
        phi, phi_g = int(c.k_move[i]) / n, (int(c.k_move[i]) % ng) / ng
        s = np.array([2, 2, 0.2])
        u = np.r_[np.sin(2 * np.pi * phi), np.cos(2 * np.pi * phi), np.sin(2 * np.pi * phi_g),
                  np.cos(2 * np.pi * phi_g), s * np.asarray(c.xi0[i]), s * np.asarray(c.xi1[i])]
        exp = {
            "command": u, "q": d.qpos[7:] - q0, "dq": 0.05 * d.qvel[6:], "action": a[i],
            "omega": 0.2 * d.qvel[3:6], "roll_pitch": _rpy(R)[:2],
            "foot_pos": np.concatenate([R.T @ (d.xpos[b] - d.qpos[:3]) - FEET_DEFAULT_POS_IN_BASE[k]
                                        for k, b in enumerate(spec.foot_body_ids)]),
            "foot_rpy": np.concatenate([_rpy(R.T @ d.xmat[b].reshape(3, 3)) for b in spec.foot_body_ids]),
        }
        for k, v in exp.items():
            np.testing.assert_allclose(act[AS[k]], v, atol=2e-4, err_msg=k)
            if k != "roll_pitch":
                np.testing.assert_allclose(crit[CS[k]], v, atol=2e-4, err_msg=k)
        np.testing.assert_allclose(crit[CS["rpy"]], [*_rpy(R)[:2], float(st.yaw[i])], atol=2e-4)
        np.testing.assert_allclose(st.yaw[i], _rpy(R)[2], atol=1e-5)  # no turn yet: unwrapped = wrapped
        crit_exp = {
            "pd_lag": (np.asarray(st.ctrl.q_used[i]) - q0) / 0.25 - a[i],
            "pos_err": 2 * (np.asarray(st.targets.p_hat[i]) - d.qpos[:2]),
            "vel_err": 2 * (np.asarray(c.v_f[i]) - d.qvel[:2]),
            "start_yaw": 0.2 * np.asarray(c.start_yaw[i])[None], "v_base": 2 * R.T @ d.qvel[:3],
            "mass": [m.body_mass[spec.base_body_id] / 60],  # randomization off: nominal 22.447 kg
            "kp_ratio": np.ones(12), "kd_ratio": np.ones(12), "friction": [1.0], "com_offset": np.zeros(3),
            # reset drops the robot from 0.04 m: free fall takes sqrt(2*0.04/9.81) = 0.09 s > 0.02 s,
            # so both feet are still in the air: no contact, zero force
            "contact": [0.0, 0.0], "foot_force": np.zeros(6),
        }
        for k, v in crit_exp.items():
            np.testing.assert_allclose(crit[CS[k]], v, atol=2e-4, err_msg=k)
        # reset period is standing -> scheduled stance on both feet
        np.testing.assert_array_equal(crit[CS["sched"]], [1.0, 1.0])


def test_contact_and_force_slices_after_landing(env_det):
    """After 30 steps (0.3 s) the robot stands on both feet: flags 1 and the summed normal force /2000
    near m g / 2000 = 77.35 * 9.81 / 2000 = 0.379 (allow the landing transient: 0.2 .. 0.8)."""
    ce = env_det
    st = ce.reset(ce.keys(12))
    for _ in range(30):
        st = ce.step(st, ce.zeros(), ce.weights)
    crit = np.asarray(st.critic_hist[:, 0])
    np.testing.assert_array_equal(crit[:, CS["contact"]], 1.0)
    f = crit[:, CS["foot_force"]].reshape(-1, 2, 3)
    assert np.all(f[:, :, 2] > 0) and np.all((f[:, :, 2].sum(1) > 0.2) & (f[:, :, 2].sum(1) < 0.8))


def test_history_newest_first_and_shift(two_steps):
    st1, st2, _ = two_steps
    for h in ("actor_hist", "critic_hist"):
        h1, h2 = np.asarray(getattr(st1, h)), np.asarray(getattr(st2, h))
        np.testing.assert_array_equal(h2[:, 1:], h1[:, :-1])  # older frames move down by one row
        assert not np.array_equal(h2[:, 0], h1[:, 0])  # row 0 is the new frame
    # at reset only row 0 is filled; after two steps rows 0..2, the rest still zero
    assert np.all(np.asarray(st2.actor_hist[:, 3:]) == 0) and np.any(np.asarray(st2.actor_hist[:, 2]) != 0)
    np.testing.assert_array_equal(np.asarray(st2.obs["privileged_state"]).reshape(N_ROBOTS, 5, 123),
                                  np.asarray(st2.critic_hist))


def _clean_actor(crit):
    """The actor frame without noise, rebuilt from the (noise-free) critic frame."""
    parts = [crit[..., CS[k]] for k in ("command", "q", "dq", "action", "omega")]
    parts += [crit[..., CS["rpy"]][..., :2], crit[..., CS["foot_pos"]], crit[..., CS["foot_rpy"]]]
    return np.concatenate(parts, axis=-1)


def test_noise_off_exactly(two_steps):
    _, st, _ = two_steps
    np.testing.assert_array_equal(np.asarray(st.actor_hist[:, 0]), _clean_actor(np.asarray(st.critic_hist[:, 0])))


def test_noise_std(env_default):
    ce = env_default
    noise = np.concatenate([
        (lambda s: np.asarray(s.actor_hist[:, 0]) - _clean_actor(np.asarray(s.critic_hist[:, 0])))(ce.reset(ce.keys(100 + j)))
        for j in range(12)])  # 96 frames
    level, f = 0.5, np.array([1, 1, 1, 1, 3, 3] * 2)  # stage 1; x3 on the ankles
    std = {"command": 0, "action": 0, "q": 0.03 * f, "dq": 0.01 * f, "omega": 0.03, "roll_pitch": 0.015,
           "foot_pos": 0.01, "foot_rpy": 0.01}
    for k, s in std.items():
        x = noise[:, AS[k]]
        if np.all(np.asarray(s) == 0):
            np.testing.assert_array_equal(x, 0.0, err_msg=k)  # none on u and a
            continue
        z = x / (level * np.broadcast_to(s, x.shape[1:]))  # normalized: std 1
        # ankles and the other joints apart, so a lost x3 (ankle std 1/3 of the expected) cannot hide in a
        # pooled std; n samples -> std of the sample std ~ 1/sqrt(2n): allow 4 of those (0.10-0.20)
        groups = {"ankle": f == 3, "other": f == 1} if z.shape[1] == 12 else {"all": np.ones(z.shape[1], bool)}
        for g, cols in groups.items():
            zg = z[:, cols]
            tol = 4.0 / np.sqrt(2 * zg.size)
            assert abs(zg.std() - 1.0) < tol, (k, g, zg.std(), tol)
            assert abs(zg.mean()) < 0.3, (k, g)
