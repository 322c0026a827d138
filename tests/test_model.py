"""The AzureLoong model (issue 2, acceptance "The model"): mass, default-pose geometry, collision
filtering, RobotSpec consistency, and standing 5 s under a joint PD in CPU MuJoCo and in MJX.

Standing needs stiffer gains than the data sheet's: a fixed-target PD can only hold the robot upright
if the summed ankle-pitch stiffness exceeds the gravitational toppling stiffness m g h about the
ankles (h = COM height above the ankle axes). Here m g h = 77.35 * 9.81 * 0.947 = 719 N m/rad and the
data sheet gives 2 x 200 = 400 N m/rad, so with those gains the robot slowly tips over (the trained
policy balances it by moving its targets). `test_datasheet_pd_cannot_hold_a_fixed_pose` pins that
fact; the stand tests use the data sheet's PD with kp x 3 (1200 N m/rad at the ankles) to check the
model itself (masses, contacts, friction, solver) holds a pose without drift."""
from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from p2p_mjx.bench import stand_penetration_mm
from p2p_mjx.robot import (ACTUATORS, DEFAULT_JOINT_POS, FEET_DEFAULT_POS_IN_BASE, NOMINAL_BASE_HEIGHT,
                           joint_kind, load_model, robot_spec)

STAND_S = 5.0


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.fixture(scope="module")
def spec():
    return robot_spec()


@pytest.fixture(scope="module")
def default_data(model, spec):
    d = mujoco.MjData(model)
    d.qpos[:] = spec.default_qpos_full()  # base at 1.11 m, identity orientation
    mujoco.mj_forward(model, d)
    return d


def lowest_corner_z(model, d, g):
    R, c, half = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g], model.geom_size[g]
    return min((c + R @ (half * np.array(s)))[2] for s in itertools.product((-1, 1), repeat=3))


def test_total_mass(model, spec):
    # data sheet: 77.35 kg in all (lumped upper body + two legs)
    assert abs(model.body_mass.sum() - 77.35) <= 0.05
    assert spec.total_mass == pytest.approx(model.body_mass.sum())


def test_default_pose_soles_on_floor_and_ankles_at_default(model, spec, default_data):
    d = default_data
    assert d.qpos[2] == pytest.approx(NOMINAL_BASE_HEIGHT)
    for g in spec.foot_geom_ids:  # the lowest corner of each foot box is at the floor (z = 0) +- 2 mm
        assert abs(lowest_corner_z(model, d, g)) <= 2e-3
    base = d.xpos[spec.base_body_id]
    R = d.xmat[spec.base_body_id].reshape(3, 3)
    for i, b in enumerate(spec.foot_body_ids):  # ankle-roll body origins in the base frame
        p_b = R.T @ (d.xpos[b] - base)
        np.testing.assert_allclose(p_b, FEET_DEFAULT_POS_IN_BASE[i], atol=2e-3)
    # left foot on +y, right foot on -y
    assert FEET_DEFAULT_POS_IN_BASE[0, 1] > 0 > FEET_DEFAULT_POS_IN_BASE[1, 1]


def test_only_foot_geoms_collide(model, spec):
    colliding = {i for i in range(model.ngeom) if model.geom_contype[i] or model.geom_conaffinity[i]}
    assert colliding == {*spec.foot_geom_ids.tolist(), spec.floor_geom_id}
    f, (l, r) = spec.floor_geom_id, spec.foot_geom_ids
    pairs = lambda a, b: bool(model.geom_contype[a] & model.geom_conaffinity[b]  # noqa: E731
                              or model.geom_contype[b] & model.geom_conaffinity[a])
    assert pairs(f, l) and pairs(f, r)
    assert not pairs(l, r)  # feet do not collide with each other
    assert model.npair == 0 and model.nexclude == 0  # no explicit pairs bypass the bitmasks


def test_robot_spec_consistent_with_model(model, spec):
    assert spec.num_joints == 12 == model.nu and model.nq == 19 and model.nv == 18
    assert model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    for j, name in enumerate(spec.joint_names):
        jid = model.joint(name).id
        assert model.jnt_qposadr[jid] == 7 + j and model.jnt_dofadr[jid] == 6 + j
        assert model.actuator_trnid[j, 0] == jid
        kind = joint_kind(name)
        assert (spec.kp[j], spec.kd[j], spec.effort_limit[j], spec.velocity_limit[j]) == ACTUATORS[kind]
        assert spec.default_qpos[j] == DEFAULT_JOINT_POS[kind]
        lo, hi = model.jnt_range[jid]
        assert lo <= spec.default_qpos[j] <= hi
    assert spec.joint_names[:6] == tuple(f"J_{k}" for k in ("hip_l_roll", "hip_l_yaw", "hip_l_pitch",
                                                            "knee_l_pitch", "ankle_l_pitch", "ankle_l_roll"))
    assert spec.index("J_knee_r_pitch") == 9
    np.testing.assert_array_equal(spec.indices("ankle_pitch"), [4, 10])
    np.testing.assert_array_equal(spec.indices("hip_yaw"), [1, 7])
    assert model.body(spec.base_body_id).name == "base_link"
    # the legs are mirror images: roll joints about +x have mirrored ranges (the sheet's right hip roll
    # does not, see robot_xml/generate.py), pitch and yaw ranges are equal
    for k in ("hip_roll", "ankle_roll"):
        (l_lo, l_hi), (r_lo, r_hi) = (model.jnt_range[model.joint(f"J_{k.replace('_', s + '_', 1)}").id]
                                      for s in ("_l", "_r"))
        assert (r_lo, r_hi) == pytest.approx((-l_hi, -l_lo))
    for k in ("hip_yaw", "hip_pitch", "knee_pitch", "ankle_pitch"):
        np.testing.assert_array_equal(model.jnt_range[model.joint(f"J_{k.replace('_', '_l_', 1)}").id],
                                      model.jnt_range[model.joint(f"J_{k.replace('_', '_r_', 1)}").id])
    np.testing.assert_allclose(model.jnt_range[model.joint("J_hip_r_roll").id], [-0.43633, 0.17453])
    assert [model.body(b).name for b in spec.foot_body_ids] == ["Link_ankle_l_roll", "Link_ankle_r_roll"]
    assert [model.body(b).name for b in spec.hip_yaw_body_ids] == ["Link_hip_l_yaw", "Link_hip_r_yaw"]
    assert [model.geom_bodyid[g] for g in spec.foot_geom_ids] == spec.foot_body_ids.tolist()
    assert model.geom(spec.floor_geom_id).name == "floor" and model.site(spec.imu_site_id).name == "imu"
    # x3 observation-noise factor exactly on the 4 ankle joints
    np.testing.assert_array_equal(spec.obs_noise_joint_factor, [1, 1, 1, 1, 3, 3] * 2)


HOLD_KP_SCALE = 3.0  # smallest integer scale with ankle stiffness > m g h (see the module doc)


@pytest.mark.parametrize("amp, lift_cm", [(0.10, 2.5), (0.17, 4.6), (0.25, 7.5), (0.30, 9.6)])
def test_swing_prior_lifts_the_ankle_with_the_sole_flat(model, spec, amp, lift_cm):
    # the numbers docs/METHOD.md ("Optional gait prior") quotes: forward kinematics, base fixed at the
    # origin, the left leg's full mid-swing offset (spec.swing_prior_matrix row 0) on the default pose
    d = mujoco.MjData(model)
    d.qpos[:] = spec.default_qpos_full()
    d.qpos[:3] = 0.0
    mujoco.mj_kinematics(model, d)
    z0 = d.xpos[spec.foot_body_ids[0], 2]
    d.qpos[7:] += spec.swing_prior_matrix(amp)[0]
    mujoco.mj_kinematics(model, d)
    foot = spec.foot_body_ids[0]
    assert 100 * (d.xpos[foot, 2] - z0) == pytest.approx(lift_cm, abs=0.1)
    np.testing.assert_allclose(d.xmat[foot].reshape(3, 3)[:, 2], [0, 0, 1], atol=1e-6)  # sole parallel to the base
    assert d.xpos[spec.foot_body_ids[1], 2] == pytest.approx(z0, abs=1e-9)  # the other leg untouched


def _pd(spec, q, dq, kp_scale=HOLD_KP_SCALE):
    return np.clip(kp_scale * spec.kp * (spec.default_qpos - q) - spec.kd * dq, -spec.effort_limit, spec.effort_limit)


def test_datasheet_pd_cannot_hold_a_fixed_pose(model, spec, default_data):
    # toppling stiffness about the ankle axes vs the summed ankle-pitch kp (hand numbers in the doc)
    com = default_data.subtree_com[spec.base_body_id]
    h = com[2] - default_data.xpos[spec.foot_body_ids, 2].mean()
    mgh = model.body_mass.sum() * 9.81 * h
    assert 0.94 < h < 0.96 and 710 < mgh < 730
    assert spec.kp[spec.indices("ankle_pitch")].sum() == 400.0 < mgh < HOLD_KP_SCALE * 400.0
    d = mujoco.MjData(model)
    d.qpos[:] = spec.default_qpos_full()
    for _ in range(int(STAND_S / model.opt.timestep)):
        d.ctrl[:] = _pd(spec, d.qpos[7:], d.qvel[6:], kp_scale=1.0)
        mujoco.mj_step(model, d)
    assert d.qpos[2] < 0.9  # it fell: the data-sheet PD alone is not a standing controller


def _assert_stood(spec, qpos_end):
    # no fall and no drift: base xy within 2 cm of the start (0, 0), height within 2 cm of 1.11 m
    assert np.linalg.norm(qpos_end[:2]) <= 0.02
    assert abs(qpos_end[2] - NOMINAL_BASE_HEIGHT) <= 0.02


def test_stands_5s_cpu_mujoco(model, spec):
    assert model.opt.timestep == 0.002
    d = mujoco.MjData(model)
    d.qpos[:] = spec.default_qpos_full()
    for _ in range(int(STAND_S / model.opt.timestep)):  # 2500 steps
        d.ctrl[:] = _pd(spec, d.qpos[7:], d.qvel[6:])
        mujoco.mj_step(model, d)
    assert np.all(np.isfinite(d.qpos))
    _assert_stood(spec, d.qpos)


def test_stands_5s_mjx(model, spec):
    mx = mjx.put_model(model)
    kp, kd, eff, q0 = (jnp.asarray(x) for x in (HOLD_KP_SCALE * spec.kp, spec.kd, spec.effort_limit, spec.default_qpos))

    def body(d, _):
        tau = jnp.clip(kp * (q0 - d.qpos[7:]) - kd * d.qvel[6:], -eff, eff)
        d = mjx.step(mx, d.replace(ctrl=tau))
        return d, d.qpos[:3]

    @jax.jit
    def run(d):
        return jax.lax.scan(body, d, None, length=int(STAND_S / model.opt.timestep))

    d0 = mjx.make_data(mx).replace(qpos=jnp.asarray(spec.default_qpos_full(), jnp.float32))
    d, traj = run(d0)
    traj = np.asarray(traj)
    assert np.all(np.isfinite(traj))
    _assert_stood(spec, np.asarray(d.qpos))
    assert traj[:, 2].min() > NOMINAL_BASE_HEIGHT - 0.02  # never sank/fell on the way


@pytest.mark.parametrize("mu", [1.0, 3.0])
def test_feet_do_not_sink(model, spec, mu):
    # Over the whole randomized friction range U[0.1, 3] the floor stays hard: the shipped elliptic
    # cones keep a standing robot's soles within 3 mm of the surface ...
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    r = stand_penetration_mm(mu)
    assert r["cone"] == "elliptic" and r["steady_mm"] < 3.0 and r["max_mm"] < 10.0
    assert abs(r["base_z_end"] - NOMINAL_BASE_HEIGHT) < 0.02


def test_pyramidal_cones_sink_at_high_friction(model, spec):
    # ... while pyramidal cones (regularization ~ mu^2) let them sink centimetres at mu = 3: the
    # reason the model is elliptic (the first trained policies stood in 4-7 cm of floor).
    assert stand_penetration_mm(3.0, "pyramidal")["steady_mm"] > 20.0


def test_feet_do_not_sink_in_mjx_env(env_default):
    # The training env (the session's compiled stage-1 env, 8 robots) with every robot's ground
    # friction set to 3, the top of the randomized range, and no PD delay; zero actions (data-sheet
    # PD at the default pose, so the robots rock on their sole edges). The ankles (nominally 0.07 m
    # above the sole) stay within 2.5 cm of that at the deepest and 1 cm on average after the reset's
    # 4 cm drop has landed. Pyramidal cones gave 0.005-0.05 m here.
    c = env_default
    s = c.reset(c.keys(3))
    ids = jnp.asarray(list(c.env.spec.foot_geom_ids) + [c.env.spec.floor_geom_id])
    par = s.params.replace(ground_friction=jnp.full_like(s.params.ground_friction, 3.0),
                           geom_friction=s.params.geom_friction.at[:, ids, 0].set(3.0),
                           pd_delay=jnp.zeros_like(s.params.pd_delay))
    s = s.replace(params=par)
    feet = np.asarray(c.env.spec.foot_body_ids)
    z = []
    for _ in range(60):
        s = c.step(s, c.zeros(), c.weights)
        z.append(np.asarray(s.data.xpos[:, feet, 2]))
    z = np.stack(z)[20:]
    assert z.min() > 0.045 and z.mean() > 0.06, (z.min(), z.mean())
