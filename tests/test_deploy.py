"""The deploy controller (numpy + mujoco) against the training side: same clocks as commands.py,
same actor observation as the MJX env for the same physical state, PD law and limits, no JAX."""
from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from p2p_mjx import commands
from p2p_mjx.config import CommandConfig, EnvConfig
from p2p_mjx.deploy import P2PController, Sensors, StandInPolicy
from p2p_mjx.errors import UserError
from p2p_mjx.robot import robot_spec


class Replay:
    """A stand-in policy returning preset actions in order (and recording what it saw)."""

    def __init__(self, actions):
        self.actions = list(actions)
        self.seen = []

    def __call__(self, obs):
        self.seen.append(np.array(obs))
        return self.actions[len(self.seen) - 1]


def standing_sensors(spec=None):
    spec = spec or robot_spec()
    return Sensors(spec.default_qpos.copy(), np.zeros(12), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))


# ------------------------------------------------------------------------------------- no JAX
def test_deploy_modules_import_without_jax():
    code = ("import sys\n"
            "for m in ('jax', 'jaxlib', 'flax', 'brax', 'optax', 'orbax'): sys.modules[m] = None\n"
            "import p2p_mjx.deploy, p2p_mjx.sim2sim, p2p_mjx.demo, p2p_mjx.command_math, p2p_mjx.policy_np\n"
            "from p2p_mjx.cli import build_parser\n"
            "build_parser('sim2sim'); build_parser('demo')\n"
            "c = p2p_mjx.deploy.P2PController(p2p_mjx.deploy.StandInPolicy(scale=0.0))\n"
            "import numpy as np\n"
            "c.tick((c.q_default, np.zeros(12), np.array([1.0, 0, 0, 0]), np.zeros(3)))\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('jax', 'flax') and sys.modules[m] is not None]\n"
            "assert not bad, bad\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


# ------------------------------------------------------------------------------------- clocks
SCRIPT = [((0.5, 0.0, 0.0), 1.8), ((0.0, 0.0, 0.0), 0.9), ((0.3, -0.2, 0.4), 0.9),
          ((0.4, 0.3, -0.5), 2.7), ((-0.6, -0.005, 0.0), 3.6), ((0.0, 0.0, 0.0), 1.8), ((0.1, -0.3, 0.0), 0.9)]


def test_clocks_match_commands_py():
    cfg = CommandConfig()
    dt = EnvConfig().dt
    xis = jnp.asarray([x for x, _ in SCRIPT], jnp.float32)
    Ts = jnp.asarray([t for _, t in SCRIPT], jnp.float32)
    cmd = commands.initial_command(jax.random.PRNGKey(0), jnp.zeros(2), jnp.float32(0.0), cfg, len(SCRIPT))
    cmd = cmd.replace(T0=jnp.float32(0.9), script_xi=xis, script_T=Ts, scripted=jnp.bool_(True),
                      script_idx=jnp.int32(1), xi1=xis[0], T1=Ts[0])  # as P2PEnv.set_script
    adv = jax.jit(lambda c: commands.advance(c, jax.random.PRNGKey(1), jnp.zeros(2), jnp.float32(0.0), cfg, dt))
    clk = jax.jit(lambda c: commands.clocks(c, cfg, dt))

    ctrl = P2PController(StandInPolicy(scale=0.0))
    ctrl.reset(stand_duration=0.9)
    ctrl.queue_commands(SCRIPT)
    n = int(round((0.9 + sum(t for _, t in SCRIPT) + 2 * 0.9) / dt))
    shifts = 0
    for i in range(n):
        if i > 0:
            cmd, done = adv(cmd)
            shifted = ctrl._advance()
            assert bool(done) == shifted, i
            shifts += shifted
        c = ctrl.clock
        np.testing.assert_allclose(c.xi0, cmd.xi0, atol=1e-6, err_msg=f"xi0 step {i}")
        np.testing.assert_allclose(c.xi1, cmd.xi1, atol=1e-6, err_msg=f"xi1 step {i}")
        assert (c.k_timer, c.k_move, c.first_leg) == (int(cmd.k_timer), int(cmd.k_move), bool(cmd.first_leg)), i
        assert abs(c.T0 - float(cmd.T0)) < 1e-6 and abs(c.T1 - float(cmd.T1)) < 1e-6, i
        phi, phi_g, _ = clk(cmd)
        np.testing.assert_allclose(ctrl.clocks(), (phi, phi_g), atol=1e-6, err_msg=f"clocks step {i}")
    assert shifts == len(SCRIPT) + 2


def test_set_command_replaces_pending():
    ctrl = P2PController(StandInPolicy(scale=0.0))
    ctrl.queue_commands([((0.5, 0, 0), 1.8), ((0.2, 0, 0), 0.9)])
    assert ctrl.pending == 2
    ctrl.set_command((0.0, 0.3, 0.0), 0.9)
    assert ctrl.pending == 1 and np.allclose(ctrl.clock.xi1, (0, 0.3, 0))
    with pytest.raises(ValueError, match="duration"):
        ctrl.set_command((0.1, 0, 0), 0.0)
    with pytest.raises(ValueError, match="displacement"):
        ctrl.queue_commands([((0.1, 0), 0.9)])


# ------------------------------------------------------------------------------------- PD
def test_lowpass_per_tick_matches_training_per_physics_step():
    cfg = EnvConfig()
    a = np.full(12, 2.0, np.float32)
    ctrl = P2PController(Replay([a] * 10))
    s = standing_sensors(ctrl.spec)
    for _ in range(ctrl.decimation):  # one policy step = 10 ticks at 1 kHz
        ctrl.tick(s)
    q_cmd = ctrl.q_default + cfg.action_scale * a
    want = ctrl.q_default.copy()
    for _ in range(cfg.substeps):  # = 5 physics steps at 2 ms in training
        want = cfg.pd_target_lowpass * want + (1 - cfg.pd_target_lowpass) * q_cmd
    np.testing.assert_allclose(ctrl.q_used, want, rtol=0, atol=1e-12)


def test_pd_torque_and_clipping():
    spec = robot_spec()
    ctrl = P2PController(Replay([np.full(12, 18.0, np.float32)] + [np.full(12, 100.0, np.float32)] * 5))
    s = standing_sensors(spec)
    tau = ctrl.tick(s)
    a = ctrl.lowpass
    q_used = a * spec.default_qpos + (1 - a) * (spec.default_qpos + 0.25 * 18.0)
    want = np.clip(spec.kp * (q_used - spec.default_qpos), -spec.effort_limit, spec.effort_limit)
    np.testing.assert_allclose(tau, want, rtol=1e-12)
    far = Sensors(spec.default_qpos - 3.0, np.full(12, -50.0), s.quat, s.gyro)
    for _ in range(30):
        tau = ctrl.tick(far)
    np.testing.assert_array_equal(tau, spec.effort_limit)
    far = Sensors(spec.default_qpos + 8.0, np.full(12, 50.0), s.quat, s.gyro)
    np.testing.assert_array_equal(ctrl.tick(far), -spec.effort_limit)
    assert np.all(ctrl.last_action == 18.0)  # actions are clipped to +-18 like in training


def test_policy_sees_the_delayed_sensors_and_the_pd_the_newest():
    spec = robot_spec()
    pol = Replay([np.zeros(12, np.float32)])
    ctrl = P2PController(pol)
    s = standing_sensors(spec)
    old = Sensors(spec.default_qpos + 0.1, np.zeros(12), s.quat, s.gyro)
    tau = ctrl.tick(s, policy_sensors=old)
    np.testing.assert_allclose(pol.seen[0][10:22], 0.1, rtol=1e-6)  # frame slice "q" = q - q_default of `old`
    # zero action: the target stays the default pose, so a PD on the newest encoders (at the default
    # pose, at rest) gives no torque; on `old` it would be -kp x 0.1
    np.testing.assert_allclose(tau, 0.0, atol=1e-12)


# ------------------------------------------------------------------------------------- vs MJX
def _sensors_of(data, r):
    qpos, qvel = np.asarray(data.qpos[r], np.float64), np.asarray(data.qvel[r], np.float64)
    return Sensors(qpos[7:], qvel[6:], qpos[3:7], qvel[3:6])


def test_actor_observation_matches_mjx_env(env_det):
    """Lockstep: the env and the controller see the same physical states, commands and actions; the
    controller's whole 15-frame history equals the env's actor history at every policy step."""
    _lockstep(env_det)


def test_actor_observation_matches_mjx_env_rate_command(env_det_rate):
    """The same with CommandConfig.observed_command "rate" (u holds xi0 / T0 and xi1 / T1, scaled)."""
    assert env_det_rate.env.cfg.commands.observed_command == "rate"
    _lockstep(env_det_rate)


def _lockstep(c):
    env = c.env
    n_rob = 2
    xi = np.array([[0.45, -0.15, 0.3], [-0.3, 0.2, -0.4]], np.float32)
    T = np.array([0.9, 1.8], np.float32)
    state = c.reset(c.keys(3))
    k = state.cmd.xi0.shape[0]
    # a short first standing period (0.1 s), then one scripted command (as set_script), then standing
    cmd = state.cmd.replace(T0=jnp.full((k,), 0.1, jnp.float32), scripted=jnp.ones((k,), bool),
                            script_xi=jnp.asarray(np.resize(xi, (k, 1, 3))), script_T=jnp.asarray(np.resize(T, (k, 1))),
                            script_idx=jnp.ones((k,), jnp.int32), xi1=jnp.asarray(np.resize(xi, (k, 3))),
                            T1=jnp.asarray(np.resize(T, (k,))))
    # the reset frame was built with the sampled xi1: rebuild its command part with the env's own functions
    cc, dt = env.cfg.commands, env.dt
    u = jax.vmap(lambda m: commands.command_obs(*commands.clocks(m, cc, dt)[:2], m.xi0, m.xi1, m.T0, m.T1, cc))(cmd)
    state = state.replace(cmd=cmd, actor_hist=state.actor_hist.at[:, 0, :10].set(u))
    rng = np.random.default_rng(0)
    n_steps = 30
    actions = (0.6 * rng.standard_normal((n_steps, k, 12))).astype(np.float32)
    actions[3] *= 40.0  # some beyond the clip
    ctrls = []
    for r in range(n_rob):
        ct = P2PController(Replay(actions[:, r]), cfg=env.cfg)
        ct.reset(stand_duration=0.1)
        ct.queue_commands([(xi[r], T[r])])
        ctrls.append(ct)
    worst = 0.0
    for i in range(n_steps):
        for r, ct in enumerate(ctrls):
            ct.policy_step(_sensors_of(state.data, r))
            want = np.asarray(state.actor_hist[r])
            err = np.abs(ct.hist - want)
            worst = max(worst, float(err.max()))
            assert err.max() < 1e-5, (i, r, np.unravel_index(err.argmax(), err.shape), err.max())
        state = c.step(state, jnp.asarray(actions[i]), c.weights)
    assert ctrls[0].clock.shifts == 1 and not ctrls[0].standing()  # the command clocks ran
    assert float(np.max(np.abs(ctrls[0].hist[:, :4] - ctrls[0].hist[-1, :4]))) > 0.1  # u changed
    print(f"max |obs_deploy - obs_mjx| = {worst:.2e}")


def test_gait_prior_same_in_env_and_controller():
    """With EnvConfig.gait_prior_amp > 0 the controller's q_cmd equals P2PEnv.joint_command at the
    same clocks over a whole gait cycle; hand value at phi_g 0.2 (right foot mid-rise)."""
    from p2p_mjx.env import P2PEnv

    cfg = EnvConfig(gait_prior_amp=0.25)
    env = P2PEnv(cfg)
    spec = env.spec
    xi = np.array([0.4, -0.1, 0.3])  # py0 <= -0.01: the right leg swings first
    a = np.linspace(-1, 1, 12).astype(np.float32)
    cmd0 = commands.initial_command(jax.random.PRNGKey(0), jnp.zeros(2), jnp.float32(0.0), cfg.commands)
    for k in range(0, 90, 3):
        cmd = cmd0.replace(xi0=jnp.asarray(xi, jnp.float32), T0=jnp.float32(1.8), k_move=jnp.int32(k),
                           k_timer=jnp.int32(k), first_leg=jnp.bool_(True))
        want = np.asarray(env.joint_command(jnp.asarray(a), cmd, jnp.bool_(False)))
        ctrl = P2PController(Replay([a]), cfg=cfg)
        c = ctrl.clock
        c.xi0, c.T0, c.k_move, c.k_timer, c.first_leg = xi, 1.8, k, k, True
        ctrl.policy_step(standing_sensors(spec))  # the first step after reset: no clock advance
        np.testing.assert_allclose(ctrl.q_cmd, want, atol=1e-6, err_msg=f"k_move {k}")
        if k == 18:  # phi_g 0.2, h 0.4: right hip pitch / knee / ankle pitch + 0.25 sin(0.4 pi) (1, -2, 1)
            off = want - (spec.default_qpos + 0.25 * a)
            r = [spec.indices(n)[1] for n in ("hip_pitch", "knee_pitch", "ankle_pitch")]
            np.testing.assert_allclose(off[r], 0.25 * 0.951057 * np.array([1, -2, 1]), atol=1e-6)
            np.testing.assert_allclose(np.delete(off, r), 0.0, atol=1e-6)
    # a controller built for a prior-free config refuses a policy trained with the prior
    pol = Replay([a])
    pol.config = {"env": {"gait_prior_amp": 0.25}}
    with pytest.raises(UserError, match="gait_prior_amp 0.25"):
        P2PController(pol, cfg=EnvConfig())


def test_fast_frame_equals_shared_builders():
    """The controller's 100 Hz frame (slices, scalar roll/pitch, FK without base rotation) equals
    the shared numpy/jnp code path: geometry.quat_to_mat/rpy_of_mat + observations.build_frame;
    the in-place history shift moves every row down by one (push_history)."""
    import mujoco
    from p2p_mjx import command_math, observations as obs_lib
    from p2p_mjx.geometry import quat_to_mat, rpy_of_mat
    from p2p_mjx.robot import FEET_DEFAULT_POS_IN_BASE

    ctrl = P2PController(StandInPolicy(scale=0.1))
    ctrl.queue_commands([((0.4, -0.1, 0.3), 1.8)])
    spec, rng = ctrl.spec, np.random.default_rng(3)
    m = mujoco.MjModel.from_xml_path(str(spec.xml_path))
    d = mujoco.MjData(m)
    for k in range(6):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        s = Sensors(spec.default_qpos + rng.normal(0, 0.3, 12), rng.normal(0, 2, 12), quat, rng.normal(0, 1, 3))
        # reference: full FK with the base rotation, then the shared builders
        d.qpos[:] = 0
        d.qpos[3] = 1
        d.qpos[7:] = s.q
        mujoco.mj_kinematics(m, d)
        b, feet = m.body("base_link").id, [m.body("Link_ankle_l_roll").id, m.body("Link_ankle_r_roll").id]
        Rb = d.xmat[b].reshape(3, 3)
        fpos = (d.xpos[feet] - d.xpos[b]) @ Rb - FEET_DEFAULT_POS_IN_BASE
        frpy = rpy_of_mat(np.einsum("ji,fjk->fik", Rb, d.xmat[feet].reshape(2, 3, 3)), np)
        phi, phi_g = ctrl.clocks()
        u = command_math.command_obs(phi, phi_g, ctrl.clock.xi0, ctrl.clock.xi1, ctrl.clock.T0, ctrl.clock.T1,
                                     ctrl.cfg.commands, xp=np)
        rp = rpy_of_mat(quat_to_mat(quat, np), np)[:2]
        ref = obs_lib.build_frame(obs_lib.ACTOR_LAYOUT, dict(
            command=u, q=s.q - spec.default_qpos, dq=s.dq, action=ctrl.last_action, omega=s.gyro,
            roll_pitch=rp, foot_pos=fpos, foot_rpy=frpy), xp=np)
        got = ctrl.frame(s)
        assert got.dtype == np.float32 and got.shape == (63,)
        np.testing.assert_allclose(got, ref, atol=2e-7, rtol=0)
        assert np.abs(ref[50:]).max() > 0.01  # foot angles and positions are exercised, not all zero
        prev = ctrl.hist.copy()
        ctrl.policy_step(s)  # advances the clocks (after step 0), pushes a new frame in row 0
        np.testing.assert_array_equal(ctrl.hist[1:], prev[:-1])
        assert np.abs(ctrl.hist[0] - prev[0]).max() > 0
        np.testing.assert_array_equal(ctrl.last_obs, ctrl.hist.reshape(-1))
