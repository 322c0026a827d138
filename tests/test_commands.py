"""Commands and clocks (REFERENCE.md §2, §4): shift timing, the sampler's statistics, first leg,
frozen clocks while standing, processed targets by hand, and scripted commands through the env."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from p2p_mjx import command_math, commands, gait
from p2p_mjx.config import CommandConfig, ConfigError

CFG = CommandConfig()
DT = 0.01


def _cmd(xi0=(0.0, 0.0, 0.0), xi1=(0.5, 0.2, 0.3), T0=1.8, T1=2.7):
    c = commands.initial_command(jax.random.PRNGKey(0), jnp.zeros(2), jnp.float32(0.0), CFG)
    return c.replace(xi0=jnp.asarray(xi0, jnp.float32), xi1=jnp.asarray(xi1, jnp.float32),
                     T0=jnp.float32(T0), T1=jnp.float32(T1))


@pytest.mark.parametrize("reset_moving", [False, True])
def test_reset_period_standing_or_moving(reset_moving):
    cfg = dataclasses.replace(CFG, reset_moving=reset_moving)
    for seed in range(20):
        c = commands.initial_command(jax.random.PRNGKey(seed), jnp.zeros(2), jnp.float32(0.0), cfg)
        assert bool(commands.is_standing(c.xi0, cfg)) != reset_moving  # a moving start never stands
        n = float(c.T0) / CFG.gait_period
        assert n == pytest.approx(round(n)) and round(n) >= 1
        if reset_moving:  # displacement = velocity x T within the sampler's ranges
            v = np.asarray(c.xi0) / float(c.T0)
            assert CFG.vx_range[0] <= v[0] <= CFG.vx_range[1] and CFG.vy_range[0] <= v[1] <= CFG.vy_range[1]
            assert CFG.wz_range[0] <= v[2] <= CFG.wz_range[1]
            assert bool(c.first_leg) == (float(c.xi0[1]) <= CFG.first_leg_threshold)


advance = jax.jit(lambda c, k, xy, yaw: commands.advance(c, k, xy, yaw, CFG, DT))
clocks = jax.jit(lambda c: commands.clocks(c, CFG, DT))


@pytest.mark.parametrize("xi0", [(0.3, 0.0, 0.0), (0.0, 0.0, 0.0)])  # moving and standing periods
def test_shift_exactly_when_timer_reaches_one(xi0):
    c = _cmd(xi0=xi0, T0=1.8)  # N = round(1.8 / 0.01) = 180 steps
    key, xy, yaw = jax.random.PRNGKey(1), jnp.array([0.4, -0.2]), jnp.float32(0.7)
    for k in range(1, 180):
        c, done = advance(c, key, xy, yaw)
        assert not bool(done) and int(c.k_timer) == k
    assert float(clocks(c)[2]) == pytest.approx(179 / 180)
    c, done = advance(c, key, xy, yaw)  # step 180: tau = 1 -> shift
    assert bool(done)
    np.testing.assert_allclose(c.xi0, [0.5, 0.2, 0.3])  # xi1 moved into xi0, T1 into T0
    assert float(c.T0) == pytest.approx(2.7)
    assert int(c.k_timer) == 0 and int(c.k_move) == 0
    np.testing.assert_allclose(c.start_xy, [0.4, -0.2])  # the start pose is the current pose
    assert float(c.start_yaw) == pytest.approx(0.7)
    assert np.min(np.abs(float(c.T1) - np.array([0.9, 1.8, 2.7, 3.6]))) < 1e-5  # a fresh sample


HOLD = dataclasses.replace(CFG, hold_move_target=True)
advance_hold = jax.jit(lambda c, k, xy, yaw: commands.advance(c, k, xy, yaw, HOLD, DT))


def _end_period(c, adv, xy, yaw):
    """Advance to the step whose clock shift ends the current period; returns the shifted command."""
    c = c.replace(k_timer=jnp.int32(int(round(float(c.T0) / DT)) - 1))
    c, done = adv(c, jax.random.PRNGKey(2), xy, yaw)
    assert bool(done)
    return c


def test_hold_move_target_keeps_the_move_end_pose_through_the_stands_after_it():
    """A move from (1, 2) at yaw pi/2 by (0.3, 0.1, 0.2) ends at (1 - 0.1, 2 + 0.3) = (0.9, 2.3), yaw
    pi/2 + 0.2; the robot stopped short at (0.95, 2.1), yaw 1.6. With hold_move_target the stand after
    it starts at the move's end pose, so its targets (p_hat = p_end, th_hat = th_end) are that pose; a
    stand after the stand keeps it; the next move starts from where the robot is. Off: the robot's pose."""
    xy, yaw = jnp.array([0.95, 2.1]), jnp.float32(1.6)
    move = _cmd(xi0=(0.3, 0.1, 0.2), xi1=(0.0, 0.0, 0.0), T0=0.9).replace(
        start_xy=jnp.array([1.0, 2.0]), start_yaw=jnp.float32(np.pi / 2))
    off = _end_period(move, advance, xy, yaw)
    np.testing.assert_allclose(off.start_xy, [0.95, 2.1])
    assert float(off.start_yaw) == pytest.approx(1.6)
    held = _end_period(move, advance_hold, xy, yaw)
    assert bool(commands.is_standing(held.xi0, HOLD))
    np.testing.assert_allclose(held.start_xy, [0.9, 2.3], atol=1e-6)
    assert float(held.start_yaw) == pytest.approx(np.pi / 2 + 0.2, abs=1e-6)
    p_hat, p_end, th_hat, th_end, *_ = targets(held.xi0, held.T0, jnp.float32(0.0), held.start_xy, held.start_yaw,
                                               xy, yaw, jnp.zeros(2), jnp.float32(0.0))
    np.testing.assert_allclose(p_hat, [0.9, 2.3], atol=1e-6)
    np.testing.assert_allclose(p_end, [0.9, 2.3], atol=1e-6)
    assert float(th_hat) == pytest.approx(np.pi / 2 + 0.2, abs=1e-6) and float(th_end) == float(th_hat)
    # the stand ends into another stand: the target stays (the robot drifted to (0.97, 2.15))
    again = _end_period(held.replace(xi1=jnp.zeros(3)), advance_hold, jnp.array([0.97, 2.15]), jnp.float32(1.7))
    np.testing.assert_allclose(again.start_xy, [0.9, 2.3], atol=1e-6)
    assert float(again.start_yaw) == pytest.approx(np.pi / 2 + 0.2, abs=1e-6)
    # ... and then into a move: its displacement is in the frame of the pose the robot is at
    nxt = _end_period(again.replace(xi1=jnp.array([0.2, 0.0, 0.0])), advance_hold, jnp.array([0.96, 2.2]),
                      jnp.float32(1.65))
    np.testing.assert_allclose(nxt.start_xy, [0.96, 2.2], atol=1e-6)
    assert float(nxt.start_yaw) == pytest.approx(1.65)


def test_hold_move_target_leaves_a_move_after_a_move_at_the_robots_pose():
    xy, yaw = jnp.array([0.95, 2.1]), jnp.float32(1.6)
    move = _cmd(xi0=(0.3, 0.1, 0.2), xi1=(0.2, 0.0, 0.1), T0=0.9).replace(
        start_xy=jnp.array([1.0, 2.0]), start_yaw=jnp.float32(np.pi / 2))
    c = _end_period(move, advance_hold, xy, yaw)
    np.testing.assert_allclose(c.xi0, [0.2, 0.0, 0.1])
    np.testing.assert_allclose(c.start_xy, [0.95, 2.1])
    assert float(c.start_yaw) == pytest.approx(1.6)


def test_clocks_freeze_while_standing_and_run_when_moving():
    key, xy, yaw = jax.random.PRNGKey(1), jnp.zeros(2), jnp.float32(0.0)
    stand, move = _cmd(xi0=(0.0, 0.0, 0.0), T0=3.6), _cmd(xi0=(0.2, 0.0, 0.0), T0=3.6)
    for _ in range(120):
        stand, _ = advance(stand, key, xy, yaw)
        move, _ = advance(move, key, xy, yaw)
    phi, phi_g, tau = (float(x) for x in clocks(stand))
    assert phi == 0.0 and phi_g == 0.0 and tau == pytest.approx(120 / 360)  # the timer still advances
    phi, phi_g, tau = (float(x) for x in clocks(move))
    # moving: phi = 120/360, phi_g = (120 mod 90)/90 = 1/3, tau = 1/3
    assert phi == pytest.approx(1 / 3) and phi_g == pytest.approx(30 / 90) and tau == pytest.approx(1 / 3)


@pytest.mark.parametrize("py0,right_first", [(-0.02, True), (-0.01, True), (-0.005, False), (0.0, False),
                                            (0.3, False)])
def test_first_leg_follows_sign_of_py0(py0, right_first):
    c = _cmd(xi0=(0.0, 0.0, 0.0), xi1=(0.2, py0, 0.0), T0=0.9)
    for _ in range(90):
        c, _ = advance(c, jax.random.PRNGKey(2), jnp.zeros(2), jnp.float32(0.0))
    assert bool(c.first_leg) == right_first
    # a quarter gait period in: s_g = sin(pi/2) = 1 > 0; the swing leg has scheduled stance 0
    sched = np.asarray(gait.stance_schedule(jnp.float32(0.25), c.first_leg, jnp.bool_(False), 0.01, jnp))
    np.testing.assert_array_equal(sched, [1, 0] if right_first else [0, 1])


def test_sample_command_statistics():
    n = 40000
    xi, T = jax.jit(jax.vmap(lambda k: commands.sample_command(k, CFG)))(jax.random.split(jax.random.PRNGKey(3), n))
    xi, T = np.asarray(xi), np.asarray(T)
    stand = np.linalg.norm(xi, axis=1) < 1e-3
    # standing probability 0.2: binomial std sqrt(0.2*0.8/n) = 0.002 -> 4 sigma = 0.008
    assert abs(stand.mean() - 0.2) < 4 * np.sqrt(0.2 * 0.8 / n)
    # durations: U[0.45, 4.05]/0.9 = U[0.5, 4.5] rounds to 1..4 -> {0.9, 1.8, 2.7, 3.6}, 1/4 each
    vals, counts = np.unique(np.round(T, 5), return_counts=True)
    np.testing.assert_allclose(vals, [0.9, 1.8, 2.7, 3.6])
    np.testing.assert_allclose(counts / n, 0.25, atol=4 * np.sqrt(0.25 * 0.75 / n))
    np.testing.assert_allclose(T, np.round(T / 0.9) * 0.9, atol=1e-6)
    # velocities = displacement / T lie in their ranges; means near the centres (0.1, 0, 0);
    # uniform std = width / sqrt(12): 0.289, 0.231, 0.346 -> 4 sigma of the mean over m samples
    v = xi[~stand] / T[~stand, None]
    lo, hi = np.array([-0.4, -0.4, -0.6]), np.array([0.6, 0.4, 0.6])
    assert np.all(v >= lo - 1e-6) and np.all(v <= hi + 1e-6)
    assert np.all(v.min(0) < lo + 0.01) and np.all(v.max(0) > hi - 0.01)  # the whole range is used
    m = len(v)
    np.testing.assert_array_less(np.abs(v.mean(0) - (lo + hi) / 2), 4 * (hi - lo) / np.sqrt(12) / np.sqrt(m))


def test_edge_fraction_puts_more_commands_near_the_range_edges():
    """edge_fraction=1: every velocity from the arcsine law over its range, whose outer fifth (a tenth at
    each end) holds 2 x (2/pi) asin(sqrt(0.1)) = 0.410 of the draws (uniform: 0.2); 0.5: half-way,
    0.305; 0 is the uniform sampler as it was before the option, draw for draw. Ranges are respected; a share outside [0, 1] is
    refused by name."""
    keys = jax.random.split(jax.random.PRNGKey(5), 20000)
    lo, hi = np.array([-0.4, -0.4, -0.6]), np.array([0.6, 0.4, 0.6])

    def outer(frac):
        cfg = CommandConfig(edge_fraction=frac, standing_prob=0.0)
        xi, T = jax.jit(jax.vmap(lambda k: commands.sample_command(k, cfg)))(keys)
        u = (np.asarray(xi) / np.asarray(T)[:, None] - lo) / (hi - lo)
        assert np.all(u >= -1e-5) and np.all(u <= 1 + 1e-5)
        return float(np.mean((u < 0.1) | (u > 0.9))), np.asarray(xi)

    full = 2 * (2 / np.pi) * np.arcsin(np.sqrt(0.1))
    se = np.sqrt(0.41 * 0.59 / (3 * len(keys)))  # 60000 axis draws (not independent across a triple's axes)
    assert abs(outer(1.0)[0] - full) < 6 * se and abs(outer(0.5)[0] - (full + 0.2) / 2) < 6 * se

    def uniform_sampler(key):  # sample_command as it was before edge_fraction (its key use included)
        kv, kt, ks = jax.random.split(key, 3)
        vel = jax.random.uniform(kv, (3,), minval=jnp.array([-0.4, -0.4, -0.6]), maxval=jnp.array([0.6, 0.4, 0.6]))
        t = jax.random.uniform(kt, (), minval=0.45, maxval=4.05)
        T = jnp.maximum(jnp.round(t / 0.9), 1.0) * 0.9
        return vel * T

    xi0 = np.asarray(jax.jit(jax.vmap(uniform_sampler))(keys))
    share0, xi_zero = outer(0.0)
    assert abs(share0 - 0.2) < 6 * se and np.array_equal(xi_zero, xi0)
    for bad in (-0.1, 1.5):
        with pytest.raises(ConfigError, match="CommandConfig.edge_fraction"):
            CommandConfig(edge_fraction=bad)


def test_standing_prob_configurable():
    cfg = CommandConfig(standing_prob=0.8)
    xi, _ = jax.vmap(lambda k: commands.sample_command(k, cfg))(jax.random.split(jax.random.PRNGKey(4), 10000))
    assert abs((np.linalg.norm(np.asarray(xi), axis=1) < 1e-3).mean() - 0.8) < 4 * np.sqrt(0.16 / 10000)


targets = jax.jit(lambda *a: commands.processed_targets(*a, CFG, DT, jnp))


def test_processed_targets_hand_case():
    # start yaw pi/2, xi0 = (1, 0.5, 0.6), T0 = 1.8, phi = 0.5, start (1, 2), robot at (1, 1.5), yaw 1.0
    out = targets(jnp.array([1.0, 0.5, 0.6]), jnp.float32(1.8), jnp.float32(0.5), jnp.array([1.0, 2.0]),
                  jnp.float32(np.pi / 2), jnp.array([1.0, 1.5]), jnp.float32(1.0), jnp.array([0.2, -0.1]),
                  jnp.float32(0.1))
    p_hat, p_end, th_hat, th_end, v_des, w_des, v_f, w_f, standing = (np.asarray(x) for x in out)
    ph = 0.5 + 0.01 / 1.8  # one step ahead: 0.505556
    # d_w = Rz(pi/2) (1, 0.5) = (-0.5, 1.0)
    np.testing.assert_allclose(p_hat, [1 - 0.5 * ph, 2 + ph], atol=1e-5)  # (0.747222, 2.505556)
    np.testing.assert_allclose(p_end, [0.5, 3.0], atol=1e-5)
    # p_hat - p = (-0.252778, 1.005556) -> clip 0.4 on y; + d_w / T0 = (-0.277778, 0.555556)
    np.testing.assert_allclose(v_des, [-0.277778 - 0.252778, 0.555556 + 0.4], atol=1e-5)
    np.testing.assert_allclose(v_f, 0.55 * np.array([0.2, -0.1]) + 0.45 * v_des, atol=1e-6)  # (-0.12875, 0.375)
    np.testing.assert_allclose(v_f, [-0.12875, 0.375], atol=1e-5)
    assert th_hat == pytest.approx(np.pi / 2 + 0.6 * ph, abs=1e-5)  # 1.874130
    assert th_end == pytest.approx(np.pi / 2 + 0.6, abs=1e-5)
    assert w_des == pytest.approx(0.6 / 1.8 + (1.874130 - 1.0), abs=1e-5)  # 1.207463, inside +-2
    assert w_f == pytest.approx(0.55 * 0.1 + 0.45 * 1.207463, abs=1e-5)  # 0.598358
    assert not standing


def test_processed_targets_correct_toward_the_end_target_in_the_papers_form():
    # the hand case above with CommandConfig.correction_target = "end" (the paper's eq. 9-10)
    cfg = dataclasses.replace(CFG, correction_target="end")
    out = commands.processed_targets(jnp.array([1.0, 0.5, 0.6]), jnp.float32(1.8), jnp.float32(0.5),
                                     jnp.array([1.0, 2.0]), jnp.float32(np.pi / 2), jnp.array([1.0, 1.5]),
                                     jnp.float32(1.0), jnp.array([0.2, -0.1]), jnp.float32(0.1), cfg, DT, jnp)
    p_hat, p_end, th_hat, th_end, v_des, w_des, v_f, w_f, standing = (np.asarray(x) for x in out)
    np.testing.assert_allclose(p_hat, [0.747222, 2.505556], atol=1e-5)  # the targets themselves unchanged
    # p_end - p = (-0.5, 1.5) -> clip 0.4 on both; + d_w / T0 = (-0.277778, 0.555556)
    np.testing.assert_allclose(v_des, [-0.677778, 0.955556], atol=1e-5)
    # th_end - yaw = pi/2 + 0.6 - 1 = 1.170796; + 0.6 / 1.8 = 1.504130, inside +-2
    assert w_des == pytest.approx(1.504130, abs=1e-5)
    assert w_f == pytest.approx(0.55 * 0.1 + 0.45 * 1.504130, abs=1e-5)
    # and zero while standing, as in the reference form
    out = commands.processed_targets(jnp.zeros(3), jnp.float32(1.8), jnp.float32(0.0), jnp.array([1.0, 2.0]),
                                     jnp.float32(0.3), jnp.array([3.0, -1.0]), jnp.float32(-0.5), jnp.zeros(2),
                                     jnp.float32(0.0), cfg, DT, jnp)
    np.testing.assert_allclose(np.asarray(out[4]), 0.0)
    assert float(out[5]) == 0.0


@pytest.mark.parametrize("xp", [np, jnp], ids=["numpy", "jax"])
def test_end_no_overrun_asks_the_pace_only_while_behind(xp):
    """The hand case's move (start (1, 2), yaw pi/2, d_w = (-0.5, 1.0), th0 = 0.6, T0 = 1.8, phi 0.5:
    0.494444 of the period to go) under "end_no_overrun", in the deploy controller's numpy and in jax."""
    cfg = dataclasses.replace(CFG, correction_target="end_no_overrun")
    pace, pace_yaw = np.array([-0.277778, 0.555556]), 0.6 / 1.8

    def run(frac_xy, frac_yaw):  # the robot at this share of the path and of the turn
        xy = np.array([1.0, 2.0]) + frac_xy * np.array([-0.5, 1.0])
        out = commands.processed_targets(xp.asarray([1.0, 0.5, 0.6]), xp.float32(1.8), xp.float32(0.5),
                                         xp.asarray([1.0, 2.0]), xp.float32(np.pi / 2), xp.asarray(xy),
                                         xp.float32(np.pi / 2 + 0.6 * frac_yaw), xp.zeros(2), xp.float32(0.0),
                                         cfg, DT, xp)
        return np.asarray(out[4]), float(out[5])

    # behind (the hand case's robot, 1.4 of the path and 1.95 of the turn to go > 0.494): as "end"
    v, w = run(-0.4, 1.0 - 1.170796 / 0.6)
    np.testing.assert_allclose(v, [-0.677778, 0.955556], atol=1e-5)
    assert w == pytest.approx(1.504130, abs=1e-5)
    # ahead, at 0.8 of both: 0.2 to go, pace scaled by 0.2 / 0.494444 = 0.404494; p_end - p = (-0.1, 0.2)
    # and th_end - yaw = 0.12 inside the clips
    v, w = run(0.8, 0.8)
    np.testing.assert_allclose(v, 0.404494 * pace + np.array([-0.1, 0.2]), atol=1e-5)  # (-0.212360, 0.424719)
    assert w == pytest.approx(0.404494 * pace_yaw + 0.12, abs=1e-5)  # 0.254831
    # arrived early: asked to stand ("end" would ask the pace, (-0.277778, 0.555556) and 0.333333)
    v, w = run(1.0, 1.0)
    np.testing.assert_allclose(v, 0.0, atol=1e-5)
    assert w == pytest.approx(0.0, abs=1e-5)
    # past the end (1.1): pulled back, p_end - p = (0.05, -0.1), th_end - yaw = -0.06
    v, w = run(1.1, 1.1)
    np.testing.assert_allclose(v, [0.05, -0.1], atol=1e-5)
    assert w == pytest.approx(-0.06, abs=1e-5)


def test_end_no_overrun_a_pure_turn_and_a_pure_walk():
    """No division by a zero displacement or turn: a turn in place asks no velocity beyond the pull
    to p_end, a straight walk no yaw rate beyond the pull to th_end."""
    cfg = dataclasses.replace(CFG, correction_target="end_no_overrun")
    f = jax.jit(lambda xi, xy, yaw: commands.processed_targets(xi, jnp.float32(1.8), jnp.float32(0.5),
                                                                jnp.zeros(2), jnp.float32(0.0), xy, yaw,
                                                                jnp.zeros(2), jnp.float32(0.0), cfg, DT, jnp))
    out = f(jnp.array([0.0, 0.0, 0.6]), jnp.array([0.1, 0.0]), jnp.float32(0.3))  # half the turn done
    np.testing.assert_allclose(np.asarray(out[4]), [-0.1, 0.0], atol=1e-6)
    # 0.3 of 0.6 to go over 0.494444 of the period to go: pace factor 1; 0.333333 + 0.3
    assert float(out[5]) == pytest.approx(0.6 / 1.8 + 0.3, abs=1e-5)
    out = f(jnp.array([0.9, 0.0, 0.0]), jnp.array([0.45, 0.0]), jnp.float32(0.05))
    assert float(out[5]) == pytest.approx(-0.05, abs=1e-6)
    np.testing.assert_allclose(np.asarray(out[4]), [0.9 / 1.8 + 0.4, 0.0], atol=1e-6)  # behind: pace + clip


@pytest.mark.parametrize("xp", [np, jnp], ids=["numpy", "jax"])
def test_time_to_go_asks_what_lands_on_the_end_target_at_the_period_end(xp):
    """The hand case's move (start (1, 2), yaw pi/2, d_w = (-0.5, 1.0), th0 = 0.6, T0 = 1.8, phi 0.5:
    0.9 s to go, this step included) under "time_to_go"."""
    cfg = dataclasses.replace(CFG, correction_target="time_to_go")
    pace, pace_yaw = np.array([-0.277778, 0.555556]), 0.6 / 1.8

    def run(xy, yaw, phi=0.5, xi=(1.0, 0.5, 0.6)):
        out = commands.processed_targets(xp.asarray(xi), xp.float32(1.8), xp.float32(phi), xp.asarray([1.0, 2.0]),
                                         xp.float32(np.pi / 2), xp.asarray(xy), xp.float32(yaw), xp.zeros(2),
                                         xp.float32(0.0), cfg, DT, xp)
        return np.asarray(out[4]), float(out[5]), out

    # the hand case's robot at (1, 1.5), yaw 1.0: the pace + (start + d_w phi - p) / 0.9 = (p_end - p) / 0.9
    # = (-0.555556, 1.666667), inside [-0.677778, 0.4] on x, clipped to the pace + 0.4 = 0.955556 on y;
    # th_end - yaw = 1.170796 over 0.9 s
    v, w, out = run([1.0, 1.5], 1.0)
    np.testing.assert_allclose(v, [-0.555556, 0.955556], atol=1e-5)
    assert w == pytest.approx(1.300884, abs=1e-5)
    np.testing.assert_allclose(np.asarray(out[0]), [0.747222, 2.505556], atol=1e-5)  # p_hat unchanged
    # on the schedule now (at start + d_w phi, yaw_s + th0 phi): exactly the pace
    v, w, _ = run([0.75, 2.5], np.pi / 2 + 0.3)
    np.testing.assert_allclose(v, pace, atol=1e-5)
    assert w == pytest.approx(pace_yaw, abs=1e-5)
    # ahead of it, at the end target half-way: asked to stand there ("end" would ask the pace on)
    v, w, _ = run([0.5, 3.0], np.pi / 2 + 0.6)
    np.testing.assert_allclose(v, 0.0, atol=1e-5)
    assert w == pytest.approx(0.0, abs=1e-5)
    # near the period's end (phi 0.9: 0.18 s to go) the time left is floored at 0.45 s: 0.09 m and 0.09
    # rad short of the end, the robot is 0.111803 - 0.09 = 0.021803 m ahead of the schedule along
    # d_w / |d_w| and 0.09 - 0.06 = 0.03 rad behind it: the pace 0.621130 m/s less 0.021803 / 0.45, and
    # 0.333333 + 0.03 / 0.45 (not 0.09 / 0.18 = 0.5 each, the leap the floor bounds)
    u = np.array([-0.5, 1.0]) / np.sqrt(1.25)
    v, w, _ = run(np.array([0.5, 3.0]) - 0.09 * u, np.pi / 2 + 0.6 - 0.09, phi=0.9)
    np.testing.assert_allclose(v, (0.621130 - 0.021803 / 0.45) * u, atol=1e-5)  # 0.572678 along u
    assert w == pytest.approx(0.333333 + 0.03 / 0.45, abs=1e-5)  # 0.4
    # past the end target by 0.5 on x and 1 on y (0.9 s to go): back at most 0.4 beyond a stop
    v, w, _ = run([0.0, 4.0], np.pi / 2 + 0.6 - 0.1)
    np.testing.assert_allclose(v, [0.4, -0.4], atol=1e-5)  # raw (0.555556, -1.111111)
    assert w == pytest.approx(0.1 / 0.9, abs=1e-5)
    # standing: zero, whatever the pose
    v, w, _ = run([3.0, -1.0], -0.5, xi=(0.0, 0.0, 0.0))
    np.testing.assert_allclose(v, 0.0)
    assert w == 0.0


@pytest.mark.parametrize("T0", [0.9, 3.6])
def test_time_to_go_followed_lands_on_the_end_target(T0):
    """A robot that moves at the asked rate, v_des and w_des, lands on the end target: from the start
    (on the schedule throughout: the pace, to the end and through the floored last 0.45 s), and after
    standing still for the first quarter of the period (the lag, spread over the time left, shrinks
    with it to 0.25 x 0.45 / (0.75 T0) of the move at 0.45 s to go, and the floored last 0.45 s leave
    e^-1 of that: 6.1 % at 0.9 s, 1.5 % at 3.6 s), where the "end" form, followed from the start,
    walks on past it."""
    xi, start = np.array([0.6, -0.3, 0.5]), np.array([0.2, -0.1])

    def follow(cfg, idle_until=0.0):
        n = int(round(T0 / DT))
        xy, yaw = start.copy(), 0.3
        for k in range(n):
            out = commands.processed_targets(xi, np.float32(T0), np.float32(k / n), start, np.float32(0.3), xy,
                                             np.float32(yaw), np.zeros(2), np.float32(0.0), cfg, DT, np)
            if k / n >= idle_until:
                xy, yaw = xy + DT * np.asarray(out[4]), yaw + DT * float(out[5])
        p_end, th_end = np.asarray(out[1]), float(out[3])
        return np.linalg.norm(xy - p_end) / np.linalg.norm(xi[:2]), abs(yaw - th_end) / xi[2]

    ttg = dataclasses.replace(CFG, correction_target="time_to_go")
    pos, head = follow(ttg)
    assert pos < 1e-4 and head < 1e-4
    pos, head = follow(ttg, idle_until=0.25)
    bound = 0.25 * 0.45 / (0.75 * T0) * np.exp(-1.0) * 1.1  # 10 % for the steps' discreteness
    assert pos < bound and head < bound, (pos, head, bound)
    pos, head = follow(dataclasses.replace(CFG, correction_target="end"))
    assert pos > 0.05 and head > 0.05


def test_time_to_go_floor_names_the_field_on_a_bad_value():
    with pytest.raises(ConfigError, match=r"CommandConfig.time_to_go_floor: expected a time > 0 s, got 0.0"):
        CommandConfig(time_to_go_floor=0.0)


def test_correction_target_names_the_field_on_a_bad_value():
    with pytest.raises(ConfigError, match="CommandConfig.correction_target: expected 'moving', 'end', "
                                          "'end_no_overrun' or 'time_to_go', got 'final'"):
        CommandConfig(correction_target="final")


def test_processed_targets_yaw_rate_clip():
    # yaw -1.0: 0.333333 + (1.874130 + 1.0) = 3.207463 -> clipped to 2
    out = targets(jnp.array([1.0, 0.5, 0.6]), jnp.float32(1.8), jnp.float32(0.5), jnp.array([1.0, 2.0]),
                  jnp.float32(np.pi / 2), jnp.array([1.0, 1.5]), jnp.float32(-1.0), jnp.zeros(2), jnp.float32(0.0))
    assert float(out[5]) == pytest.approx(2.0)
    assert float(out[7]) == pytest.approx(0.9)  # w_f = 0.45 * 2


def test_processed_targets_zero_while_standing():
    out = targets(jnp.zeros(3), jnp.float32(1.8), jnp.float32(0.0), jnp.array([1.0, 2.0]), jnp.float32(0.3),
                  jnp.array([3.0, -1.0]), jnp.float32(-0.5), jnp.array([0.2, -0.1]), jnp.float32(0.4))
    p_hat, p_end, th_hat, th_end, v_des, w_des, v_f, w_f, standing = (np.asarray(x) for x in out)
    assert standing
    np.testing.assert_allclose(p_hat, [1.0, 2.0])
    np.testing.assert_allclose(p_end, [1.0, 2.0])
    np.testing.assert_allclose(v_des, 0.0)
    np.testing.assert_allclose(w_des, 0.0)
    assert th_hat == pytest.approx(0.3) and th_end == pytest.approx(0.3)
    np.testing.assert_allclose(v_f, [0.11, -0.055], atol=1e-6)  # only the low-pass decay 0.55
    assert w_f == pytest.approx(0.22)


def test_command_obs_scale():
    # the durations do not enter the paper's u
    u = np.asarray(commands.command_obs(jnp.float32(0.25), jnp.float32(0.125), jnp.array([0.5, -0.2, 1.0]),
                                        jnp.array([0.1, 0.3, -2.0]), jnp.float32(0.9), jnp.float32(3.6), CFG))
    np.testing.assert_allclose(u, [1, 0, np.sqrt(0.5), np.sqrt(0.5), 1.0, -0.4, 0.2, 0.2, 0.6, -0.4], atol=1e-6)


@pytest.mark.parametrize("xp", [np, jnp])
def test_command_obs_rate(xp):
    """observed_command "rate": each command over its own period, in units of rate_obs_period (1.8 s):
    xi0 over 0.9 s -> 2 xi0, xi1 over 3.6 s -> xi1 / 2, then the scale (2, 2, 0.2)."""
    cfg = dataclasses.replace(CFG, observed_command="rate")
    u = np.asarray(command_math.command_obs(xp.float32(0.25), xp.float32(0.125), xp.asarray([0.5, -0.2, 1.0]),
                                            xp.asarray([0.1, 0.3, -2.0]), xp.float32(0.9), xp.float32(3.6), cfg, xp))
    np.testing.assert_allclose(u, [1, 0, np.sqrt(0.5), np.sqrt(0.5), 2.0, -0.8, 0.4, 0.1, 0.3, -0.2], atol=1e-6)
    # a standing command observes zero whatever its duration
    u0 = np.asarray(command_math.command_obs(xp.float32(0.0), xp.float32(0.0), xp.zeros(3), xp.zeros(3),
                                             xp.float32(0.9), xp.float32(2.7), cfg, xp))
    np.testing.assert_array_equal(u0[4:], 0.0)


def test_observed_command_validated():
    with pytest.raises(ConfigError, match="observed_command"):
        CommandConfig(observed_command="velocity")
    with pytest.raises(ConfigError, match="rate_obs_period"):
        CommandConfig(rate_obs_period=0.0)


def test_scripted_commands_via_env(env_det):
    ce = env_det
    env = ce.env
    st = ce.reset(ce.keys(5))
    one = jax.tree.map(lambda x: x[0], st)
    one = env.set_script(one, [[0.4, -0.1, 0.2]], [1.8])  # script_len 1
    with pytest.raises(ValueError):
        env.set_script(one, [[0.4, -0.1, 0.2], [0.0, 0.0, 0.0]], [1.8, 0.9])
    np.testing.assert_allclose(one.cmd.xi1, [0.4, -0.1, 0.2])
    # force the period end at the next step: k_timer = N - 1
    n = int(round(float(one.cmd.T0) / DT))
    one = one.replace(cmd=one.cmd.replace(k_timer=jnp.int32(n - 1)))
    batch = jax.tree.map(lambda x: jnp.stack([x] * 8), one)
    batch = ce.step(batch, ce.zeros(), ce.weights)
    np.testing.assert_allclose(batch.cmd.xi0[0], [0.4, -0.1, 0.2], atol=1e-6)
    assert float(batch.cmd.T0[0]) == pytest.approx(1.8)
    assert bool(batch.cmd.first_leg[0])  # py0 = -0.1 <= -0.01: right leg first
    # past the script's end: stand for one gait period at a time
    np.testing.assert_allclose(batch.cmd.xi1[0], 0.0)
    np.testing.assert_allclose(batch.cmd.T1[0], 0.9)
    assert not bool(batch.targets.standing[0])
    # p_end = start + Rz(start_yaw) (0.4, -0.1)
    R = np.array([[np.cos(batch.cmd.start_yaw[0]), -np.sin(batch.cmd.start_yaw[0])],
                  [np.sin(batch.cmd.start_yaw[0]), np.cos(batch.cmd.start_yaw[0])]])
    np.testing.assert_allclose(batch.targets.p_end[0], batch.cmd.start_xy[0] + R @ np.array([0.4, -0.1]), atol=1e-5)


def _scripted_move_started(ce):
    """8 robots whose standing first period has just ended into the scripted move (0.3, 0.1, -0.2)
    of 0.9 s, with nothing after it in the script (so a standing period follows)."""
    one = jax.tree.map(lambda x: x[0], ce.reset(ce.keys(6)))
    one = ce.env.set_script(one, [[0.3, 0.1, -0.2]], [0.9])
    n0 = int(round(float(one.cmd.T0) / DT))
    one = one.replace(cmd=one.cmd.replace(k_timer=jnp.int32(n0 - 1)))  # the standing period ends next
    return ce.step(jax.tree.map(lambda x: jnp.stack([x] * 8), one), ce.zeros(), ce.weights)


def test_move_end_metrics_only_on_the_step_that_ends_a_move(env_det):
    """move_end/count is 1 on the step whose clock shift ends a moving period (0 when a standing
    period ends, 0 mid-period), and move_end/position|heading are then the distance and heading error
    to that period's end pose, p_end and th_end as they were before the step; move_end/distance the
    commanded distance |(px0, py0)|."""
    ce = env_det
    st = _scripted_move_started(ce)
    assert not bool(st.targets.standing[0])  # the scripted move is running now
    np.testing.assert_array_equal(st.metrics["move_end/count"], 0.0)  # a standing period ended
    st = ce.step(st, ce.zeros(), ce.weights)
    np.testing.assert_array_equal(st.metrics["move_end/count"], 0.0)  # mid-move
    n1 = int(round(0.9 / DT))
    before = st.replace(cmd=st.cmd.replace(k_timer=jnp.full_like(st.cmd.k_timer, n1 - 1)))
    after = ce.step(before, ce.zeros(), ce.weights)
    np.testing.assert_array_equal(after.metrics["move_end/count"], 1.0)
    e_pos = np.linalg.norm(np.asarray(before.targets.p_end) - np.asarray(after.data.qpos[:, :2]), axis=1)
    e_yaw = np.abs(np.asarray(before.targets.th_end) - np.asarray(after.yaw))
    np.testing.assert_allclose(after.metrics["move_end/position"], e_pos, rtol=1e-5)
    np.testing.assert_allclose(after.metrics["move_end/heading"], e_yaw, rtol=1e-5, atol=1e-7)
    assert np.all(e_pos > 0.2)  # zero actions: the robot is still near the start, 0.32 m from the end pose
    np.testing.assert_allclose(after.metrics["move_end/distance"], np.hypot(0.3, 0.1), rtol=1e-6)  # |xi0_xy|
    np.testing.assert_array_equal(st.metrics["move_end/distance"], 0.0)  # mid-move
    # the script is over, so a standing period follows this move: it is also a stop_end event
    np.testing.assert_array_equal(after.metrics["stop_end/count"], 1.0)
    np.testing.assert_allclose(after.metrics["stop_end/position"], e_pos, rtol=1e-5)
    np.testing.assert_allclose(after.metrics["stop_end/heading"], e_yaw, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(after.metrics["stop_end/distance"], np.hypot(0.3, 0.1), rtol=1e-6)
    np.testing.assert_array_equal(st.metrics["stop_end/count"], 0.0)  # mid-move


def test_stop_end_metrics_leave_out_a_move_that_a_move_follows(env_det):
    """The same move's end with another move queued as xi1: a move_end event, not a stop_end one."""
    ce = env_det
    st = _scripted_move_started(ce)
    n1 = int(round(0.9 / DT))
    nxt = jnp.broadcast_to(jnp.array([0.2, 0.0, 0.1]), st.cmd.xi1.shape)
    before = st.replace(cmd=st.cmd.replace(k_timer=jnp.full_like(st.cmd.k_timer, n1 - 1), xi1=nxt))
    after = ce.step(before, ce.zeros(), ce.weights)
    np.testing.assert_array_equal(after.metrics["move_end/count"], 1.0)
    np.testing.assert_array_equal(after.metrics["stop_end/count"], 0.0)
    np.testing.assert_array_equal(after.metrics["stop_end/position"], 0.0)
    np.testing.assert_array_equal(after.metrics["stop_end/distance"], 0.0)
    np.testing.assert_allclose(after.cmd.xi0, nxt)  # the queued move runs now
