"""Domain randomization (REFERENCE.md §8): ranges, per-robot variety, and determinism when off."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from p2p_mjx import randomization
from p2p_mjx.config import RandomizationConfig
from p2p_mjx.robot import load_model, robot_spec


def _check(p, cfg, m, spec, n):
    b = spec.base_body_id
    for k, rng in (("kp_scale", cfg.kp_scale), ("kd_scale", cfg.kd_scale)):
        x = np.asarray(getattr(p, k))
        assert x.shape == (n, 12) and np.all((x >= rng[0]) & (x <= rng[1])), k
        assert len(np.unique(x)) == x.size, k  # every robot and joint different
    # base mass = nominal * link scale + U[0, 5] kg
    mb, (lo, hi) = np.asarray(p.base_mass), cfg.link_mass_scale
    assert np.all((mb >= m.body_mass[b] * lo - 1e-4) & (mb <= m.body_mass[b] * hi + 5 + 1e-4))
    assert len(np.unique(mb)) == n
    com = np.asarray(p.com_offset)
    assert np.all(np.abs(com) <= cfg.base_com_offset) and len(np.unique(com)) == com.size
    np.testing.assert_allclose(np.asarray(p.body_ipos)[:, b], m.body_ipos[b] + com, atol=1e-6)
    mu = np.asarray(p.ground_friction)
    assert np.all((mu >= 0.1) & (mu <= 3.0)) and len(np.unique(mu)) == n
    gf = np.asarray(p.geom_friction)
    for g in (*spec.foot_geom_ids, spec.floor_geom_id):  # max-combination: floor and feet carry mu
        np.testing.assert_allclose(gf[:, g, 0], mu)
    fl = np.asarray(p.dof_frictionloss)[:, 6:] / 0.02  # frictionloss 0.02 x U[0.1, 2.0]
    assert np.all((fl >= 0.1 - 1e-5) & (fl <= 2.0 + 1e-5))
    np.testing.assert_array_equal(np.asarray(p.dof_frictionloss)[:, :6], 0.0)
    d = np.asarray(p.pd_delay)
    assert d.dtype == np.int32 and np.all((d >= 0) & (d <= 20))
    link = np.asarray(p.body_mass) / np.maximum(m.body_mass, 1e-12)
    others = [i for i in range(m.nbody) if i != b and m.body_mass[i] > 0]
    assert np.all((link[:, others] >= cfg.link_mass_scale[0] - 1e-5) & (link[:, others] <= cfg.link_mass_scale[1] + 1e-5))
    return link[:, others]


def test_env_reset_params_stage1(env_default):
    ce = env_default
    p = ce.reset(ce.keys(21)).params
    m = load_model()
    link = _check(p, ce.env.cfg.randomization, m, robot_spec(), 8)
    add = np.asarray(p.base_mass) - m.body_mass[robot_spec().base_body_id]
    assert np.all((add >= -1e-4) & (add <= 5 + 1e-4))  # stage 1: + U[0, 5] kg
    np.testing.assert_allclose(link, 1.0, atol=1e-6)  # stage 1: link masses nominal
    # delays over more robots: several distinct values of 0..20
    delays = np.concatenate([np.asarray(ce.reset(ce.keys(s)).params.pd_delay)
                             for s in range(30, 33)])
    assert len(np.unique(delays)) >= 8


def test_sample_stage2_ranges():
    m, spec = load_model(), robot_spec()
    from mujoco import mjx
    mx = mjx.put_model(m)
    cfg = RandomizationConfig(kp_scale=(0.5, 1.5), kd_scale=(0.5, 1.5), link_mass_scale=(0.9, 1.1), base_com_offset=0.05)
    f = jax.jit(jax.vmap(lambda k: randomization.sample(k, mx, cfg, spec.base_body_id, spec.foot_geom_ids,
                                                       spec.floor_geom_id)))
    p = f(jax.random.split(jax.random.PRNGKey(0), 256))
    link = _check(p, cfg, m, spec, 256)
    assert link.min() < 0.92 and link.max() > 1.08  # the range is used
    assert np.abs(np.asarray(p.com_offset)).max() > 0.045
    assert set(np.unique(np.asarray(p.pd_delay))) == set(range(21))  # 256 draws hit all 21 values


def test_sample_disabled_is_nominal():
    m, spec = load_model(), robot_spec()
    from mujoco import mjx
    mx = mjx.put_model(m)
    p = randomization.sample(jax.random.PRNGKey(0), mx, RandomizationConfig(enabled=False), spec.base_body_id,
                             spec.foot_geom_ids, spec.floor_geom_id)
    np.testing.assert_array_equal(p.kp_scale, 1.0)
    np.testing.assert_array_equal(p.com_offset, 0.0)
    assert int(p.pd_delay) == 0 and float(p.base_mass) == pytest.approx(m.body_mass[spec.base_body_id])
    np.testing.assert_allclose(p.body_mass, m.body_mass, rtol=1e-6)


def test_deterministic_when_off(env_det):
    ce = env_det
    a = 0.3 * jnp.sin(jnp.arange(8 * 12, dtype=jnp.float32).reshape(8, 12))

    def run():
        st = ce.reset(ce.keys(42))
        for _ in range(4):
            st = ce.step(st, a, ce.weights)
        return st

    s1, s2 = run(), run()
    l1, l2 = jax.tree.leaves(s1), jax.tree.leaves(s2)
    assert len(l1) == len(l2) > 50
    for x, y in zip(l1, l2):
        np.testing.assert_array_equal(np.asarray(jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x),
                                      np.asarray(jax.random.key_data(y) if jnp.issubdtype(y.dtype, jax.dtypes.prng_key) else y))
    # and the robots differ from each other only through their commands: the same physics for all
    np.testing.assert_array_equal(np.asarray(s1.params.kp_scale), 1.0)
    for path, x in jax.tree_util.tree_flatten_with_path(s1.params)[0]:
        x = np.asarray(x)
        np.testing.assert_array_equal(x, np.broadcast_to(x[0], x.shape), err_msg=jax.tree_util.keystr(path))


def test_friction_per_foot_draws_each_foot_its_own():
    """RandomizationConfig.friction_per_foot: each foot geom its own U[0.1, 3.0] value, the floor the
    range's low end, so MuJoCo's max-combination gives each foot-floor contact that foot's value (read
    back from a CPU MuJoCo contact); the critic's one value is the feet's mean."""
    import mujoco
    from mujoco import mjx
    m, spec = load_model(), robot_spec()
    mx = mjx.put_model(m)
    cfg = RandomizationConfig(friction_per_foot=True)
    f = jax.jit(jax.vmap(lambda k: randomization.sample(k, mx, cfg, spec.base_body_id, spec.foot_geom_ids,
                                                       spec.floor_geom_id)))
    p = f(jax.random.split(jax.random.PRNGKey(0), 64))
    gf = np.asarray(p.geom_friction)[:, :, 0]
    left, right = gf[:, spec.foot_geom_ids[0]], gf[:, spec.foot_geom_ids[1]]
    for mu in (left, right):
        assert np.all((mu >= 0.1) & (mu <= 3.0)) and len(np.unique(mu)) == 64
    assert np.all(left != right)
    np.testing.assert_allclose(gf[:, spec.floor_geom_id], 0.1)
    np.testing.assert_allclose(np.asarray(p.ground_friction), (left + right) / 2, rtol=1e-6)
    # robot 0 standing 2 cm into the floor: every contact is a foot on the floor, with that foot's friction
    m.geom_friction[:, 0] = gf[0]
    d = mujoco.MjData(m)
    d.qpos[:] = spec.default_qpos_full()
    d.qpos[2] -= 0.02
    mujoco.mj_forward(m, d)
    assert d.ncon >= 2
    want = {int(spec.foot_geom_ids[0]): left[0], int(spec.foot_geom_ids[1]): right[0]}
    seen = set()
    for c in d.contact[:d.ncon]:
        foot = ({int(c.geom1), int(c.geom2)} - {spec.floor_geom_id}).pop()
        assert c.friction[0] == pytest.approx(want[foot], rel=1e-6)
        seen.add(foot)
    assert seen == set(want)


def test_low_friction_fraction_draws_that_share_from_the_low_range_and_evaluation_resets_it():
    """RandomizationConfig.low_friction_fraction = 0.5: about half the robots get a friction in
    low_friction = [0.1, 0.3], the rest exactly the paper's draw of the same key (so 0 changes nothing
    anywhere); per foot, each foot chooses on its own. The evaluation protocols' config sets it to 0."""
    import dataclasses
    from mujoco import mjx
    from p2p_mjx import evaluate
    from p2p_mjx.config import ConfigError, EnvConfig
    m, spec = load_model(), robot_spec()
    mx = mjx.put_model(m)
    keys = jax.random.split(jax.random.PRNGKey(3), 2000)

    def draw(cfg):
        f = jax.jit(jax.vmap(lambda k: randomization.sample(k, mx, cfg, spec.base_body_id, spec.foot_geom_ids,
                                                           spec.floor_geom_id)))
        return f(keys)

    base, mixed = draw(RandomizationConfig()), draw(RandomizationConfig(low_friction_fraction=0.5))
    mu0, mu = np.asarray(base.ground_friction), np.asarray(mixed.ground_friction)
    kept = np.isclose(mu, mu0, rtol=1e-6, atol=0)  # the same draw, up to XLA's rounding per program
    assert 0.45 < 1 - kept.mean() < 0.55  # binomial(2000, 0.5): 5 standard deviations each side
    assert np.all((mu[~kept] >= 0.1) & (mu[~kept] <= 0.3))
    # the paper's draw puts 0.2 / 2.9 = 7 % below 0.3; the mix about 0.5 + 0.5 x 7 %
    assert np.mean(mu0 < 0.3) < 0.1 and 0.5 < np.mean(mu < 0.3) < 0.6
    gf = np.asarray(mixed.geom_friction)[:, :, 0]
    np.testing.assert_allclose(gf[:, spec.floor_geom_id], mu)  # floor and feet still carry mu
    np.testing.assert_allclose(gf[:, spec.foot_geom_ids[0]], mu)
    for f in ("kp_scale", "base_mass", "pd_delay", "dof_frictionloss"):  # nothing else moves
        np.testing.assert_allclose(np.asarray(getattr(mixed, f)), np.asarray(getattr(base, f)), rtol=1e-6, err_msg=f)
    # per foot: each foot decides on its own, so some robots have exactly one foot from the low range
    pf0 = np.asarray(draw(RandomizationConfig(friction_per_foot=True)).geom_friction)[:, spec.foot_geom_ids, 0]
    pf = np.asarray(draw(RandomizationConfig(friction_per_foot=True, low_friction_fraction=0.5))
                    .geom_friction)[:, spec.foot_geom_ids, 0]
    swapped = ~np.isclose(pf, pf0, rtol=1e-6, atol=0)
    assert 0.45 < swapped.mean() < 0.55 and 0.4 < (swapped.sum(1) == 1).mean() < 0.6
    assert np.all((pf[swapped] >= 0.1) & (pf[swapped] <= 0.3))
    # a low range below the full one: the floor goes down with it, so a foot's low draw still acts
    lower = draw(RandomizationConfig(friction_per_foot=True, low_friction_fraction=0.5, low_friction=(0.05, 0.1)))
    np.testing.assert_allclose(np.asarray(lower.geom_friction)[:, spec.floor_geom_id, 0], 0.05)
    env_cfg = EnvConfig(randomization=RandomizationConfig(low_friction_fraction=0.5))
    assert evaluate.protocol_config(env_cfg).randomization == RandomizationConfig()
    with pytest.raises(ConfigError, match="low_friction_fraction.*1.5"):
        RandomizationConfig(low_friction_fraction=1.5)
    with pytest.raises(ConfigError, match="low_friction"):
        RandomizationConfig(low_friction=(0.3, 0.1))
    assert dataclasses.replace(env_cfg.randomization, low_friction_fraction=0.0) == RandomizationConfig()
