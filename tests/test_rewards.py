"""Every reward term of REFERENCE.md §7, jitted, at a constructed context with a hand-computed value.

Joint indices (RobotSpec, qpos order): left 0 hip_roll, 1 hip_yaw, 2 hip_pitch, 3 knee, 4 ankle_pitch,
5 ankle_roll; right 6..11 in the same order. The neutral context (tests/reward_ctx.py) is a robot at
rest, upright at 1.11 m, both feet in contact and scheduled stance, moving command, zero errors.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from p2p_mjx import rewards
from p2p_mjx.config import RewardWeights
from reward_ctx import neutral_ctx, vec12

e = np.exp
A = jnp.array
# 1/effort per leg: 1/320 + 1/160 + 2/396 + 2/58.5 = 0.0486136; both legs 0.0972272 -> c_0 = 0.032141
C0 = (1 / 320) / (2 * (1 / 320 + 1 / 160 + 2 / 396 + 2 / 58.5))

CASES = {  # term: [(overrides, expected, hand computation)]
    "position": [  # REFERENCE.md's position reward = position + position_log (equal weights)
        (dict(p_hat=A([0.1, 0.0]), p_end=A([0.3, 0.4])), e(-1.0) - 0.05),  # e = 0.1
        (dict(), 1.0),
        (dict(p_hat=A([0.1, 0.0]), standing=1.0), 0.0)],  # gated off while standing
    "position_log": [
        (dict(p_hat=A([0.1, 0.0]), p_end=A([0.3, 0.4])), -1.3 * np.log(1.0 + 1e-5)),  # e_end = 0.5 -> clip(1.0)
        (dict(p_end=A([0.1, 0.0])), -1.3 * np.log(0.2 + 1e-5)),  # e_end = 0.1 -> 2 e_end = 0.2
        (dict(), -1.3 * np.log(1e-3 + 1e-5)),  # at the end point: clip(0) -> 1e-3: 8.96715
        (dict(p_end=A([0.1, 0.0]), standing=1.0), 0.0)],  # gated off while standing
    "rest_position": [  # position_log's kernel, only while standing
        (dict(p_end=A([0.06, 0.08]), standing=1.0), -1.3 * np.log(0.2 + 1e-5)),  # e_end = 0.1
        (dict(p_end=A([0.3, 0.4]), standing=1.0), -1.3 * np.log(1.0 + 1e-5)),  # e_end = 0.5 -> clip(1.0)
        (dict(standing=1.0), -1.3 * np.log(1e-3 + 1e-5)),  # at rest on the target: 8.96715
        (dict(p_end=A([0.1, 0.0])), 0.0)],  # 0 while moving
    "velocity": [  # norms of the 3 rows: 0.3, 0.4, 0 -> m = 0.7 / 3
        (dict(vdes_hist=A([[0.5, 0.0]] * 3), vmeas_hist=A([[0.2, 0.0], [0.5, 0.4], [0.5, 0.0]])),
         e(-20 * 0.7 / 3) - 0.7 * 0.7 / 3),
        (dict(), 1.0)],
    "velocity_coarse": [  # m = 0.7 / 3 as above
        (dict(vdes_hist=A([[0.5, 0.0]] * 3), vmeas_hist=A([[0.2, 0.0], [0.5, 0.4], [0.5, 0.0]])), e(-2 * 0.7 / 3)),
        (dict(), 1.0)],
    "position_coarse": [  # e = 0.5
        (dict(p_hat=A([0.3, 0.4])), e(-1.0)), (dict(), 1.0), (dict(p_hat=A([0.3, 0.4]), standing=1.0), 0.0)],
    "heading": [(dict(th=0.1, th_hat=0.3, th_end=0.5), e(-2.0) - 0.3 + 0.5 * e(-4.0))],  # e 0.2, e_end 0.4
    "yaw_rate": [(dict(w_f=0.5, omega_z_world=0.3), e(-4.0) - 0.1)],  # e = 0.2
    "stop": [  # |v_b| 0.05, |omega_b| 0.1, |q_err| 0.1, |g_xy| 0.01
        (dict(standing=1.0, v_b=A([0.03, 0.04, 0.0]), omega_b=A([0.0, 0.0, 0.1]), q_err=vec12(i0=0.06, i6=0.08),
              g_b=A([0.01, 0.0, -0.99995])),
         0.5 * (e(-1.0) + e(-2.0)) + e(-1.0) + 1.5 * e(-0.4)),
        (dict(standing=0.0), 0.0)],  # only while standing
    "contact_pattern": [(dict(contact=A([1.0, 0.0])), (2.0 - 0.3) / 2), (dict(), 2.0)],
    "swing_height": [  # right swings (sched 0): e = 0.15 - 0.17 = -0.02; the stance left foot is ignored
        (dict(sched=A([1.0, 0.0]), foot_z=A([0.2, 0.15]), z_target=A([0.07, 0.17])), e(-1.6) - 20 * 0.02 ** 2),
        (dict(), 0.0)],
    "swing_vz": [  # e = dz_target - vz = (-0.1, 0.2), both feet
        (dict(dz_target=A([0.0, 0.5]), foot_vz=A([0.1, 0.3])), e(-0.5) - 0.1 * 0.01 + e(-1.0) - 0.1 * 0.04)],
    "swing_vxy": [  # only the airborne right foot counts, xy only: 0.1^2 + 0.2^2 = 0.05
        (dict(contact=A([1.0, 0.0]), foot_vel_b=A([[1.0, 1.0, 1.0], [0.1, 0.2, 5.0]])), e(-1.0))],
    "vleg_symmetry": [  # touch-down of L: 2 exp(-30*0.02) + 3 exp(-10 |0.11 + 0.08|)
        (dict(touch_down=A([1.0, 0.0]), vleg_x=A([0.11, -0.05]), x_mid=A([0.02, 0.3]), x_td_prev=A([0.12, -0.08])),
         2 * e(-0.6) + 3 * e(-1.9)),
        (dict(), 0.0)],
    "vleg_progress": [
        (dict(sched=A([0.0, 0.0]), h=0.3, vleg_x=A([0.1, 0.2])), -2.0),  # both ahead in the first half
        (dict(sched=A([1.0, 0.0]), h=0.7, vleg_x=A([-0.1, -0.2])), -1.0),  # right behind in the 2nd half
        (dict(sched=A([1.0, 0.0]), h=0.7, vleg_x=A([-0.1, 0.2])), 0.0)],
    "foot_flat": [
        (dict(), 2 * 0.3),  # flat feet in contact: e = 0 -> (1 - 0) * 0.3 each
        # left rolled by 0.1 rad and in the air: points (0, +-0.5, 0) at z = +-0.5 sin 0.1 -> e = sqrt(2)*0.5*sin 0.1
        (dict(contact=A([0.0, 1.0]), foot_R=A([[[1, 0, 0], [0, np.cos(0.1), -np.sin(0.1)], [0, np.sin(0.1), np.cos(0.1)]],
                                                np.eye(3)])),
         (e(-50 * 0.0705929) - 5 * 0.0705929 ** 2) * 1.5 + 0.3)],
    "foot_slip": [  # left in contact: |(0.3, 0, 0, 0, 0.4, 0)| = 0.5 -> sqrt = 0.707107; right airborne ignored
        (dict(contact=A([1.0, 0.0]), foot_vel=A([[0.3, 0, 0], [5, 5, 5]]), foot_angvel=A([[0, 0.4, 0], [5, 5, 5]])),
         np.sqrt(0.5))],
    "contact_force": [  # |F| = 1000 -> 100; 3500 -> clip(2600) = 2000
        (dict(foot_force=A([[600.0, 0.0, 800.0], [0.0, 0.0, 3500.0]])), 2100.0), (dict(), 0.0)],
    "touchdown_speed": [  # left's rising edge, |v_prev| = 1; right stays in contact (no edge)
        (dict(contact_prev=A([0.0, 1.0]), foot_vel_prev=A([[0.0, 0.6, -0.8], [3.0, 0.0, 0.0]])), 1.0)],
    "upright": [  # |roll| + |pitch| = 0.03; |g_xy| = 0.05
        (dict(roll=0.01, pitch=-0.02, g_b=A([0.03, 0.04, -0.9987])), 0.5 * (e(-0.9) + e(-2.0))), (dict(), 1.0)],
    "flat_base": [(dict(g_b=A([0.03, 0.04, -0.9987])), 0.0025)],
    "base_rate": [  # 0.1^2 + (-0.1 - 0.2)^2 + (0 - 0.3)^2 = 0.01 + 0.09 + 0.09
        (dict(v_b=A([0.0, 0.0, 0.1]), roll=0.1, omega_b=A([0.2, 0.3, 9.0])), 0.19)],
    "base_height": [(dict(height=1.16), e(-1.0) - 15 * 0.0025), (dict(height=1.06), e(-1.0) - 15 * 0.0025)],
    "base_acc": [(dict(base_vel6=A([0.3, 0, 0, 0, 0.4, 0])), e(-3.0))],  # |change| = 0.5
    "hip_default": [  # |(0.06, 0.08)| + |(0.03, 0.04)| = 0.15 -> clip(0.15 - 0.1) = 0.05; hip pitch ignored
        (dict(q_err=vec12(i0=0.06, i1=0.08, i6=0.03, i7=0.04, i2=1.0)), e(-5.0)),
        # w_f = 0.1: allowance 0.1 + 0.2 tanh(1) = 0.252 > 0.15 -> 1
        (dict(q_err=vec12(i0=0.06, i1=0.08, i6=0.03, i7=0.04), w_f=0.1), 1.0)],
    "action_rate": [  # j0: 0.5^2 + 0.1 (1 - 1 + 0.5)^2 = 0.275; j3: 1 + 0.1 * 1 = 1.1
        (dict(action=vec12(i0=1.0, i3=-1.0), action_prev=vec12(i0=0.5), action_prev2=vec12(i0=0.5)), 1.375)],
    "action_size": [(dict(action=vec12(i0=1.0, i1=-2.0, i11=0.5)), 0.05 * 3.5)],
    "action_filter": [(dict(q_cmd=vec12(i0=0.1, i5=0.2), q_used=vec12(i5=0.1)), 10 * (0.01 + 0.01))],
    "ankle_torque": [  # L pitch 60 -> 10, R pitch 45 -> 0, L roll 50 -> 10, R roll 30 -> 0; knee ignored
        (dict(tau=vec12(i4=60.0, i10=-45.0, i5=-50.0, i11=30.0, i3=300.0)), 20.0),
        (dict(tau=vec12(i4=60.0), standing=1.0), 0.0)],  # gated off while standing
    "torque": [(dict(tau=vec12(i0=3.0, i7=-4.0)), 25.0)],
    "joint_speed": [(dict(dq=vec12(i0=3.0, i11=-4.0)), 25.0)],
    "joint_power": [(dict(dq=vec12(i0=2.0), tau=vec12(i0=3.0, i1=100.0)), 36.0)],
    "joint_acc": [(dict(dq_prev=vec12(i0=0.1)), C0 * (0.1 / 0.01) ** 2)],  # 100 * 0.032141 = 3.2141
    "base_collision": [(dict(fall_contacts=2.0), 2.0), (dict(), 0.0)],
}

JITTED = {k: jax.jit(fn) for k, fn in rewards.REWARDS.items()}


def test_every_term_has_a_case():
    assert set(CASES) == set(rewards.REWARDS)


@pytest.mark.parametrize("name,i", [(k, i) for k, v in CASES.items() for i in range(len(v))])
def test_term(name, i):
    overrides, expected = CASES[name][i]
    got = float(JITTED[name](neutral_ctx(**overrides)))
    assert got == pytest.approx(expected, rel=1e-4, abs=1e-6)


def test_registry_matches_weights():
    assert set(rewards.REWARDS) == {f.name for f in dataclasses.fields(RewardWeights)}
    # REFERENCE.md's 30, the position reward split in two, 2 coarse and rest_position (off by default)
    assert len(rewards.REWARDS) == 34


def test_weight_signs_stage1():
    # REFERENCE.md §7: penalties carry negative weights (their r_i >= 0), the rest positive
    w = RewardWeights()
    neg = {"foot_slip", "contact_force", "flat_base", "base_rate", "action_rate", "action_size", "action_filter",
           "ankle_torque", "torque", "joint_speed", "joint_power", "joint_acc", "base_collision"}
    for k, v in w.as_dict().items():
        assert (v < 0) if k in neg else (v >= 0), k
    assert w.touchdown_speed == 0.0 and w.vleg_symmetry == 55.0 and w.joint_acc == -3e-8


@pytest.fixture(scope="module")
def compute():
    return jax.jit(lambda c, w: rewards.compute(c, w, 0.01))


def _weights(**over):
    return {k: jnp.float32(v) for k, v in {**RewardWeights().as_dict(), **over}.items()}


def test_total_is_dt_weighted_sum(compute):
    w = _weights()
    c = neutral_ctx(p_hat=A([0.1, 0.0]), tau=vec12(i0=100.0))
    total, terms = compute(c, w)
    r = {k: float(fn(c)) for k, fn in JITTED.items()}
    for k in r:
        assert float(terms[k]) == pytest.approx(0.01 * float(w[k]) * r[k], rel=1e-5, abs=1e-9)
    expected = 0.01 * sum(float(w[k]) * r[k] for k in r)
    assert expected > 0 and float(total) == pytest.approx(expected, rel=1e-5)
    # hand check of one term: torque 100^2 * -5e-7 * 0.01 = -5e-5
    assert float(terms["torque"]) == pytest.approx(-5e-5)


def test_total_clipped_at_zero(compute):
    # 1000 fallen bodies: 0.01 * -1 * 1000 = -10 outweighs every positive term (sum of w_i r_i ~ 100)
    total, terms = compute(neutral_ctx(fall_contacts=1000.0), _weights())
    assert float(sum(terms.values())) < -5.0
    assert float(total) == 0.0


def test_missing_weight_raises():
    w = _weights()
    del w["torque"]
    with pytest.raises(KeyError, match="torque"):
        rewards.compute(neutral_ctx(), w, 0.01)
