"""Gait clock quantities (REFERENCE.md §3) and the virtual-leg event reward (§7), against hand values."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from p2p_mjx import gait, rewards
from tests.reward_ctx import neutral_ctx

TG = 0.9


def test_swing_reference_values():
    z = lambda h: float(gait.swing_height_ref(np.float64(h), 0.10))  # noqa: E731
    assert z(0.0) == 0.0 and z(1.0) == pytest.approx(0.0, abs=1e-12)
    assert z(0.5) == pytest.approx(0.10)  # u = 1: 0.1 * (3 - 2)
    assert z(0.25) == pytest.approx(0.05)  # u = 0.5: 0.1 * (0.75 - 0.25)
    assert z(0.75) == pytest.approx(0.05)  # mirror image
    assert z(0.1) == pytest.approx(0.1 * (3 * 0.2 ** 2 - 2 * 0.2 ** 3))  # u = 0.2 -> 0.0104
    h = np.linspace(0, 1, 1001)
    assert gait.swing_height_ref(h).max() == pytest.approx(0.10) and h[np.argmax(gait.swing_height_ref(h))] == 0.5


@pytest.mark.parametrize("h0", [0.0, 0.5, 1.0])
def test_swing_reference_zero_slope(h0):
    eps = 1e-4  # one-sided differences at the ends: slope O(eps) -> |dz/dh| ~ 0.1*12*eps = 1.2e-4
    left = (gait.swing_height_ref(h0) - gait.swing_height_ref(h0 - eps)) / eps if h0 > 0 else 0.0
    right = (gait.swing_height_ref(h0 + eps) - gait.swing_height_ref(h0)) / eps if h0 < 1 else 0.0
    assert abs(left) < 2e-3 and abs(right) < 2e-3
    assert abs(gait.swing_height_rate_ref(np.float64(h0), TG)) < 1e-12


def test_swing_rate_is_derivative_times_2_over_Tg():
    h = np.array([0.1, 0.2, 0.3, 0.4, 0.6, 0.7, 0.8, 0.9])
    eps = 1e-6
    num = (gait.swing_height_ref(h + eps) - gait.swing_height_ref(h - eps)) / (2 * eps) * 2 / TG
    np.testing.assert_allclose(gait.swing_height_rate_ref(h, TG), num, rtol=1e-6)
    # hand value at h = 0.25: dz/dh = 0.1 * (6u - 6u^2) * 2 = 0.3 at u = 0.5; * 2/0.9 -> 0.6667 m/s
    assert float(gait.swing_height_rate_ref(np.float64(0.25), TG)) == pytest.approx(0.3 * 2 / 0.9)
    assert float(gait.swing_height_rate_ref(np.float64(0.75), TG)) == pytest.approx(-0.3 * 2 / 0.9)


def test_half_cycle_phase():
    np.testing.assert_allclose(gait.half_cycle_phase(np.array([0.0, 0.2, 0.5, 0.7, 0.99])),
                               [0.0, 0.4, 0.0, 0.4, 0.98], atol=1e-12)


@pytest.mark.parametrize("xp", [np, jnp])
def test_stance_schedule(xp):
    S = lambda phi_g, first, standing=False: np.asarray(gait.stance_schedule(  # noqa: E731
        xp.asarray(phi_g), xp.asarray(first), xp.asarray(standing), 0.01, xp))
    # first_leg (py0 <= -0.01, right target): s_g >= 0 -> left stands, right swings first
    np.testing.assert_array_equal(S(0.25, True), [1, 0])
    np.testing.assert_array_equal(S(0.75, True), [0, 1])
    np.testing.assert_array_equal(S(0.25, False), [0, 1])  # mirrored: left swings first
    np.testing.assert_array_equal(S(0.75, False), [1, 0])
    # double support where |sin 2 pi phi_g| < 0.01: phi_g = 0.001 -> sin = 0.00628; 0.0015 and 0.5015 -> 0.00942 inside,
    # 0.002 -> 0.01257 outside
    for p in (0.0, 0.001, 0.0015, 0.5, 0.5015, 0.999):
        np.testing.assert_array_equal(S(p, True), [1, 1])
    np.testing.assert_array_equal(S(0.002, True), [1, 0])
    np.testing.assert_array_equal(S(0.502, False), [1, 0])
    # standing: both feet at any phase
    np.testing.assert_array_equal(S(0.25, True, True), [1, 1])
    np.testing.assert_array_equal(S(0.75, False, True), [1, 1])


@pytest.mark.parametrize("xp", [np, jnp])
def test_swing_prior(xp):
    # joints 0..5 left, 6..11 right (hip pitch 2/8, knee 3/9, ankle pitch 4/10 as in RobotSpec)
    m = gait.swing_prior_matrix([2, 8], [3, 9], [4, 10], 12, 0.25)
    want_left = np.zeros(12)
    want_left[[2, 3, 4]] = [0.25, -0.5, 0.25]
    np.testing.assert_array_equal(m[0], want_left)
    np.testing.assert_array_equal(m[1], np.roll(want_left, 6))
    P = lambda phi_g, sched: np.asarray(gait.swing_prior(xp.asarray(phi_g), xp.asarray(sched), xp.asarray(m), xp))  # noqa: E731
    # phi_g 0.2 -> h 0.4, sin(0.4 pi) = 0.951057; only the swing foot (right here) gets its row
    np.testing.assert_allclose(P(0.2, [1.0, 0.0]), 0.951057 * m[1], atol=1e-6)
    np.testing.assert_allclose(P(0.7, [0.0, 1.0]), 0.951057 * m[0], atol=1e-6)
    # mid-swing (h 0.5) the full offset; zero at lift-off (h 0) and in stance or standing
    np.testing.assert_allclose(P(0.25, [1.0, 0.0]), m[1], atol=1e-6)
    np.testing.assert_allclose(P(0.0, [1.0, 0.0]), 0.0, atol=1e-6)
    np.testing.assert_array_equal(P(0.2, [1.0, 1.0]), np.zeros(12))


def test_foot_height_targets():
    sched = np.array([1.0, 0.0])  # left stance, right swing at phi_g = 0.125 -> h = 0.25
    z, dz = gait.foot_height_targets(np.float64(0.125), sched, False, 0.07, 0.10, TG)
    np.testing.assert_allclose(z, [0.07, 0.07 + 0.05])
    np.testing.assert_allclose(dz, [0.0, 0.3 * 2 / 0.9])


def test_vleg_symmetry_hand_driven_sequence():
    """A stride by hand: foot L lifts off, mid-stride, touches down; then R lifts off. The reward
    function sees the event flags and the stored virtual-leg x the env would carry."""
    f = jax.jit(rewards.vleg_symmetry)
    base = neutral_ctx()
    # 1) lift-off of L with x_LO = -0.10, last touch-down of L at x_TD = +0.12:
    #    exp(-10 |-0.10 + 0.12|) = exp(-0.2) = 0.81873
    c = base.replace(lift_off=jnp.array([1.0, 0.0]), vleg_x=jnp.array([-0.10, 0.05]),
                     x_td_prev=jnp.array([0.12, -0.08]))
    assert float(f(c)) == pytest.approx(np.exp(-0.2), rel=1e-5)
    # 2) no event mid-swing: 0
    assert float(f(base.replace(vleg_x=jnp.array([0.3, -0.3])))) == 0.0
    # 3) touch-down of L at x_TD,L = 0.11 with x_mid,L = 0.02, R's last touch-down at -0.08:
    #    2 exp(-30*0.02) + 3 exp(-10 |0.11 - (-0.08)|) = 2*0.548812 + 3*0.149569 = 1.545330
    c = base.replace(touch_down=jnp.array([1.0, 0.0]), vleg_x=jnp.array([0.11, -0.05]),
                     x_mid=jnp.array([0.02, 0.3]), x_td_prev=jnp.array([0.12, -0.08]))
    assert float(f(c)) == pytest.approx(2 * np.exp(-0.6) + 3 * np.exp(-1.9), rel=1e-5)
    # 4) symmetric steps score the maximum: lift-off at -x_TD -> 1; touch-down with x_mid = 0 and
    #    equal x_TD -> 2 + 3 = 5
    assert float(f(base.replace(lift_off=jnp.array([0.0, 1.0]), vleg_x=jnp.array([0.0, -0.1]),
                                x_td_prev=jnp.array([0.0, 0.1])))) == pytest.approx(1.0)
    assert float(f(base.replace(touch_down=jnp.array([0.0, 1.0]), vleg_x=jnp.array([0.0, 0.1]),
                                x_mid=jnp.zeros(2), x_td_prev=jnp.array([0.1, 0.0])))) == pytest.approx(5.0)
