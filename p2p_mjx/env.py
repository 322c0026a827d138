"""The point-to-point MJX environment: one State pytree, pure `reset` and `step`, jit + vmap.

One policy step (`P2PEnv.step`), top to bottom:
  1. action -> clip, multiplicative noise -> q_cmd = q_default + 0.25 a_n (+ gait prior) (§5)
  2. 5 physics steps: low-pass q_used, delayed PD with torque limits, foot forces, mjx.step (§5)
  3. kinematics of the new physical state (base, feet, virtual legs, contacts)       (`_measure`)
  4. rewards against the targets of the step the action answered                       (§7)
  5. termination; clocks advance and the command shifts at the period end            (§2, §8)
  6. new processed targets and observation frames into the history buffers           (§4, §6)
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx
from mujoco.mjx._src import support

from p2p_mjx import commands, gait, observations as obs_lib, randomization, rewards
from p2p_mjx.commands import CommandState, Targets
from p2p_mjx.config import EnvConfig
from p2p_mjx.geometry import quat_to_mat, rpy_of_mat, wrap_angle
from p2p_mjx.randomization import RobotParams
from p2p_mjx.robot import ANKLE_HEIGHT_ABOVE_SOLE, CONES, FEET_DEFAULT_POS_IN_BASE, load_model, robot_spec


@struct.dataclass
class ControlState:
    q_used: jax.Array  # (12,) low-passed joint target
    delay_buf: jax.Array  # (D+1, 12) past q_used, newest first; the PD reads row `pd_delay`
    action: jax.Array  # (12,) a_t-1 (the last applied action)
    action_prev: jax.Array  # a_t-2
    dq: jax.Array  # (12,) joint velocity at the end of the last step
    base_vel6: jax.Array  # (6,) (v_b, omega_b) at the end of the last step
    tau: jax.Array  # (12,) last applied torque


@struct.dataclass
class GaitMemory:
    sched: jax.Array  # (2,) scheduled stance of the last step
    h: jax.Array  # () half-cycle phase of the last step
    x_lo: jax.Array  # (2,) virtual-leg x at lift-off / touch-down / mid-stride
    x_td: jax.Array
    x_mid: jax.Array
    contact: jax.Array  # (2,) contact flags of the last step
    foot_vel: jax.Array  # (2, 3) world foot velocity of the last step
    force_hist: jax.Array  # (3, 2) foot normal forces of the last 3 physics steps


@struct.dataclass
class State:
    data: mjx.Data
    obs: dict
    reward: jax.Array
    done: jax.Array
    metrics: dict
    info: dict  # "truncation" (time-out), "steps" (policy steps this episode), "fell"
    cmd: CommandState
    targets: Targets
    ctrl: ControlState
    gait: GaitMemory
    params: RobotParams
    actor_hist: jax.Array  # (15, 63) newest first
    critic_hist: jax.Array  # (5, 123) newest first
    yaw: jax.Array  # () unwrapped base yaw
    key: jax.Array


# Per-step metrics that are nonzero only at the end of a moving period (see P2PEnv._error_metrics):
# every move's ("move_end/") and those of the moves a standing period follows ("stop_end/").
MOVE_END_METRICS = tuple(f"{ev}/{k}" for ev in ("move_end", "stop_end")
                         for k in ("count", "position", "heading", "distance"))


class P2PEnv:
    """AzureLoong point-to-point walking. `reset(key)` and `step(state, action, weights)` are pure."""

    def __init__(self, cfg: EnvConfig = EnvConfig(), script_len: int = 1):
        self.cfg = cfg
        self.spec = robot_spec()
        self.mj_model = load_model()
        self.mj_model.opt.timestep = cfg.physics_dt  # the config, not the XML, sets the physics step
        if cfg.solver_iterations:
            self.mj_model.opt.iterations = cfg.solver_iterations
        if cfg.ls_iterations:
            self.mj_model.opt.ls_iterations = cfg.ls_iterations
        if cfg.cone:
            self.mj_model.opt.cone = CONES[cfg.cone]
        # MJX's default device is jax.devices()[0]: another process's device in a multi-process run
        self.mx = mjx.put_model(self.mj_model, device=jax.local_devices()[0])
        self.script_len = script_len
        s = self.spec
        self.q_default = jnp.asarray(s.default_qpos, jnp.float32)
        self.kp, self.kd = jnp.asarray(s.kp), jnp.asarray(s.kd)
        self.effort = jnp.asarray(s.effort_limit)
        inv = 1.0 / s.effort_limit
        self.effort_weight = jnp.asarray(inv / inv.sum())
        self.noise_std = jnp.asarray(obs_lib.actor_noise_std(cfg.noise, s.obs_noise_joint_factor))
        self._foot_contacts = self._contacts_by_foot()
        self.prior_matrix = jnp.asarray(s.swing_prior_matrix(cfg.gait_prior_amp))
        self.action_size = s.num_joints
        self.observation_size = {"state": obs_lib.ACTOR_DIM * obs_lib.ACTOR_FRAMES,
                                 "privileged_state": obs_lib.CRITIC_DIM * obs_lib.CRITIC_FRAMES}

    def default_weights(self) -> dict:
        return {k: jnp.float32(v) for k, v in self.cfg.rewards.as_dict().items()}

    @property
    def dt(self) -> float:
        return self.cfg.dt

    def _contacts_by_foot(self):
        """Which contact slots belong to which foot (MJX's contact list has a static layout, so collision
        detection alone at any pose gives it, at a small fraction of mjx.forward's compile time)."""
        d = jax.jit(mjx.collision)(self.mx, mjx.make_data(self.mx, device=jax.local_devices()[0]))
        geoms = np.asarray(d._impl.contact.geom)
        feet = self.spec.foot_geom_ids
        ids = [np.nonzero((geoms == f).any(axis=1))[0] for f in feet]
        if any(len(i) == 0 for i in ids):
            raise ValueError(f"{self.spec.xml_path}: no contact slots found for the foot geoms")
        return ids

    # ----------------------------------------------------------------------------------- reset
    def reset(self, key) -> State:
        cfg, s = self.cfg, self.spec
        k_par, k_cmd, k_next = jax.random.split(key, 3)
        params = randomization.sample(k_par, self.mx, cfg.randomization, s.base_body_id, s.foot_geom_ids,
                                      s.floor_geom_id, s.num_joints)
        qpos = jnp.asarray(s.default_qpos_full(), jnp.float32).at[2].add(cfg.reset_height_offset)
        data = mjx.make_data(self.mx).replace(qpos=qpos)
        # Kinematics only, what _measure reads (as after every step below), not mjx.forward: the feet start
        # in the air (EnvConfig.reset_height_offset > 0), so there is no contact force to read, and the first
        # mjx.step recomputes everything else from qpos/qvel (warm start 0 either way). Same observations and
        # trajectory (tests/test_env.py pins it); it spares the forward pass in every auto-reset of training
        # and a third of `p2p-mjx bench env`'s compile time on the CPU (docs/BENCHMARKS.md).
        data = mjx.com_pos(self.mx, mjx.kinematics(self.mx, data))
        nj = s.num_joints
        z = jnp.zeros(nj)
        ctrl = ControlState(q_used=self.q_default, delay_buf=jnp.tile(self.q_default, (cfg.randomization.pd_delay_max + 1, 1)),
                            action=z, action_prev=z, dq=z, base_vel6=jnp.zeros(6), tau=z)
        z2 = jnp.zeros(2)
        gm = GaitMemory(sched=jnp.ones(2), h=jnp.float32(0.0), x_lo=z2, x_td=z2, x_mid=z2, contact=z2,
                        foot_vel=jnp.zeros((2, 3)), force_hist=jnp.zeros((3, 2)))
        yaw = jnp.float32(0.0)
        cmd = commands.initial_command(k_cmd, qpos[:2], yaw, cfg.commands, self.script_len)
        state = State(
            data=data, obs={}, reward=jnp.float32(0.0), done=jnp.float32(0.0), metrics={},
            info={"truncation": jnp.float32(0.0), "steps": jnp.int32(0), "fell": jnp.float32(0.0)},
            cmd=cmd, targets=None, ctrl=ctrl, gait=gm, params=params,
            actor_hist=jnp.zeros((obs_lib.ACTOR_FRAMES, obs_lib.ACTOR_DIM)),
            critic_hist=jnp.zeros((obs_lib.CRITIC_FRAMES, obs_lib.CRITIC_DIM)), yaw=yaw, key=k_next)
        meas = self._measure(state.data, gm.force_hist, yaw)
        state = self._update_targets(state, meas)
        state = self._observe(state, meas, jax.random.fold_in(k_next, 1))
        metrics = {f"reward/{k}": jnp.float32(0.0) for k in rewards.REWARDS}
        metrics.update({k: jnp.float32(0.0) for k in self._error_metric_names()})
        return state.replace(metrics=metrics)

    def auto_reset(self, state: State) -> State:
        """Where done, a fresh episode (its key drawn from the state's); elsewhere unchanged."""
        k_reset, k_keep = jax.random.split(state.key)
        fresh = self.reset(k_reset)
        fresh = fresh.replace(metrics=state.metrics, reward=state.reward, done=state.done,
                              info={**fresh.info, "truncation": state.info["truncation"], "fell": state.info["fell"]})
        kept = state.replace(key=k_keep)
        return jax.tree.map(lambda a, b: jnp.where(state.done > 0, a, b), fresh, kept)

    def random_episode_start(self, state: State, key) -> State:
        """A reset state desynchronized from its batch (PPOConfig.random_episode_start): it counts as
        already U{0..episode_steps-1} policy steps into its episode (times out that much earlier) and
        its first period is a standing one of U{1..steps per gait period} steps. Command periods last
        multiples of the gait period, so robots reset together keep their gait clocks in phase until
        they fall; a 20-step update would then see every robot at the same gait phase. Its processed
        targets (what the first step is scored against) are the standing period's; its observation still
        shows the reset's command for that first step, the next one is current."""
        k_steps, k_stand = jax.random.split(key)
        steps = jax.random.randint(k_steps, (), 0, self.cfg.episode_steps, dtype=state.info["steps"].dtype)
        n_gait = max(int(round(self.cfg.commands.gait_period / self.dt)), 1)
        n = jax.random.randint(k_stand, (), 1, n_gait + 1)
        cmd = state.cmd.replace(xi0=jnp.zeros_like(state.cmd.xi0), T0=n.astype(state.cmd.T0.dtype) * self.dt,
                                k_timer=jnp.zeros_like(state.cmd.k_timer), k_move=jnp.zeros_like(state.cmd.k_move),
                                v_f=jnp.zeros_like(state.cmd.v_f), w_f=jnp.zeros_like(state.cmd.w_f))
        state = state.replace(cmd=cmd, info={**state.info, "steps": steps})
        return self._update_targets(state, self._measure(state.data, state.gait.force_hist, state.yaw))

    # ------------------------------------------------------------------------------------ step
    def step(self, state: State, action: jax.Array, weights: dict) -> State:
        return self.step_with_context(state, action, weights)[0]

    def step_with_context(self, state: State, action: jax.Array, weights: dict) -> tuple[State, rewards.RewardContext]:
        """`step`, also returning the step's RewardContext (what every reward term read): log it
        over a rollout and `rewards.compute(ctx, other_weights, dt)` re-scores the same rollout under
        other coefficients (p2p_mjx.analysis, notebooks/reward_terms.ipynb)."""
        cfg, s = self.cfg, self.spec
        key, k_act, k_frc, k_push, k_cmd, k_obs = jax.random.split(state.key, 6)
        a = jnp.clip(action, -cfg.action_clip, cfg.action_clip)
        a_n = a * (1.0 + jax.random.uniform(k_act, a.shape) * cfg.noise.action_noise) if cfg.noise.enabled else a
        q_cmd = self.joint_command(a_n, state.cmd, state.targets.standing)
        data = self._push(state, k_push)
        data, ctrl, force_hist = self._physics(data, state.ctrl, state.params, q_cmd, k_frc, state.gait.force_hist)
        # mjx.step leaves xpos/xmat/xanchor/cdof at the qpos *before* its integration: recompute them
        # for the new qpos so observations (foot postures) and rewards read one consistent state, as
        # forward kinematics of the encoders does on the robot (tests/test_deploy.py pins this)
        data = mjx.com_pos(self.mx, mjx.kinematics(self.mx, data))
        ctrl = ctrl.replace(action=a, action_prev=state.ctrl.action)

        yaw_meas = rpy_of_mat(quat_to_mat(data.qpos[3:7], jnp), jnp)[2]
        yaw = state.yaw + wrap_angle(yaw_meas - state.yaw, jnp)
        meas = self._measure(data, force_hist, yaw)

        # -- rewards: the robot now vs the targets its action answered (clocks not yet advanced)
        cmd = state.cmd.replace(vdes_hist=obs_lib.push_history(state.cmd.vdes_hist, state.cmd.v_f, jnp),
                                vmeas_hist=obs_lib.push_history(state.cmd.vmeas_hist, meas["v_world"][:2], jnp))
        phi, phi_g, _ = commands.clocks(cmd, cfg.commands, self.dt)
        standing = state.targets.standing
        sched = gait.stance_schedule(phi_g, cmd.first_leg, standing, cfg.commands.double_support_band, jnp)
        h = gait.half_cycle_phase(phi_g, jnp)
        z_t, dz_t = gait.foot_height_targets(phi_g, sched, standing, ANKLE_HEIGHT_ABOVE_SOLE,
                                             cfg.commands.swing_height, cfg.commands.gait_period, jnp)
        gm = state.gait
        lift_off = gm.sched * (1.0 - sched)
        touch_down = (1.0 - gm.sched) * sched
        mid = (gm.h < 0.5) & (h >= 0.5) & ~standing
        x_mid = jnp.where(mid, meas["vleg_x"], gm.x_mid)
        ctx = rewards.RewardContext(
            standing=standing.astype(jnp.float32), p=meas["pos"][:2], th=yaw,
            p_hat=state.targets.p_hat, p_end=state.targets.p_end, th_hat=state.targets.th_hat,
            th_end=state.targets.th_end, w_f=cmd.w_f, vdes_hist=cmd.vdes_hist, vmeas_hist=cmd.vmeas_hist,
            v_b=meas["v_b"], omega_b=meas["omega_b"], omega_z_world=meas["omega_world"][2],
            roll=meas["rpy"][0], pitch=meas["rpy"][1], g_b=meas["g_b"], height=meas["pos"][2],
            q_err=meas["q"] - self.q_default, dq=meas["dq"], dq_prev=state.ctrl.dq, tau=ctrl.tau,
            action=a, action_prev=state.ctrl.action, action_prev2=state.ctrl.action_prev, q_cmd=q_cmd,
            q_used=ctrl.q_used, contact=meas["contact"], contact_prev=gm.contact, sched=sched,
            foot_z=meas["foot_pos"][:, 2], foot_vz=meas["foot_vel"][:, 2], z_target=z_t, dz_target=dz_t,
            foot_vel_b=meas["foot_vel_b"], foot_vel=meas["foot_vel"], foot_angvel=meas["foot_angvel"],
            foot_vel_prev=gm.foot_vel, foot_R=meas["foot_R"], foot_force=meas["foot_force"], h=h,
            vleg_x=meas["vleg_x"], lift_off=lift_off, touch_down=touch_down, x_td_prev=gm.x_td, x_mid=x_mid,
            base_vel6=meas["base_vel6"], base_vel6_prev=state.ctrl.base_vel6,
            ankle_pitch_idx=jnp.asarray(s.indices("ankle_pitch")), ankle_roll_idx=jnp.asarray(s.indices("ankle_roll")),
            hip_roll_idx=jnp.asarray(s.indices("hip_roll")), hip_yaw_idx=jnp.asarray(s.indices("hip_yaw")),
            effort_weight=self.effort_weight, fall_contacts=meas["fall_contacts"],
            nominal_height=jnp.float32(cfg.nominal_height), dt=jnp.float32(self.dt))
        reward, terms = rewards.compute(ctx, weights, self.dt)

        gm = gm.replace(sched=sched, h=h, contact=meas["contact"], foot_vel=meas["foot_vel"], force_hist=force_hist,
                        x_lo=jnp.where(lift_off > 0, meas["vleg_x"], gm.x_lo),
                        x_td=jnp.where(touch_down > 0, meas["vleg_x"], gm.x_td), x_mid=x_mid)
        ctrl = ctrl.replace(dq=meas["dq"], base_vel6=meas["base_vel6"])

        # -- termination, then the clocks of the next step
        fell = self._fell(meas)
        steps = state.info["steps"] + 1
        truncation = (steps >= cfg.episode_steps) & ~fell
        done = fell | truncation
        cmd, shifted = commands.advance(cmd, k_cmd, meas["pos"][:2], yaw, cfg.commands, self.dt)
        metrics = {f"reward/{k}": v for k, v in terms.items()}
        metrics.update(self._error_metrics(state.targets, meas, yaw, shifted & ~standing, state.cmd.xi0,
                                           commands.is_standing(state.cmd.xi1, cfg.commands)))
        new = state.replace(data=data, cmd=cmd, ctrl=ctrl, gait=gm, yaw=yaw, key=key, reward=reward,
                            done=done.astype(jnp.float32), metrics=metrics,
                            info={"truncation": truncation.astype(jnp.float32), "steps": steps,
                                  "fell": fell.astype(jnp.float32)})
        new = self._update_targets(new, meas)
        return self._observe(new, meas, k_obs), ctx

    def joint_command(self, a_n, cmd: commands.CommandState, standing) -> jax.Array:
        """PD target q_cmd of §5 for the (noisy) action, plus the gait prior of the step's clocks when
        EnvConfig.gait_prior_amp > 0 (the deploy controller computes the same, tests/test_deploy.py)."""
        cfg = self.cfg
        q_cmd = self.q_default + cfg.action_scale * a_n
        if cfg.gait_prior_amp > 0:  # static: no cost when off
            _, phi_g, _ = commands.clocks(cmd, cfg.commands, self.dt)
            sched = gait.stance_schedule(phi_g, cmd.first_leg, standing, cfg.commands.double_support_band, jnp)
            q_cmd = q_cmd + gait.swing_prior(phi_g, sched, self.prior_matrix, jnp)
        return q_cmd

    # ------------------------------------------------------------------------------- physics
    def _push(self, state: State, key):
        rc = self.cfg.randomization
        if rc.push_velocity <= 0:
            return state.data
        every = max(int(round(rc.push_interval_s / self.dt)), 1)
        do = (state.info["steps"] > 0) & (jnp.mod(state.info["steps"], every) == 0)
        dv = jax.random.uniform(key, (2,), minval=-rc.push_velocity, maxval=rc.push_velocity)
        return state.data.replace(qvel=state.data.qvel.at[:2].add(jnp.where(do, dv, 0.0)))

    def _physics(self, data, ctrl: ControlState, params: RobotParams, q_cmd, key, force_hist):
        cfg = self.cfg
        model = randomization.apply(self.mx, params)
        kp, kd = self.kp * params.kp_scale, self.kd * params.kd_scale
        a = cfg.pd_target_lowpass
        f = cfg.randomization.foot_force if cfg.randomization.enabled else 0.0
        forces = jax.random.uniform(key, (cfg.substeps, 2, 3), minval=-f, maxval=f)
        feet = jnp.asarray(self.spec.foot_body_ids)

        def sub(carry, frc):
            d, q_used, buf, fh = carry
            q_used = a * q_used + (1 - a) * q_cmd
            buf = jnp.concatenate([q_used[None], buf[:-1]], axis=0)
            target = buf[params.pd_delay]
            q, dq = d.qpos[7:], d.qvel[6:]
            tau = jnp.clip(kp * (target - q) - kd * dq, -self.effort, self.effort)
            xfrc = d.xfrc_applied.at[feet, :3].set(frc)
            d = mjx.step(model, d.replace(ctrl=tau, xfrc_applied=xfrc))
            fh = jnp.concatenate([self._foot_forces(model, d)[0][None], fh[:-1]], axis=0)
            return (d, q_used, buf, fh), tau

        (data, q_used, buf, force_hist), taus = jax.lax.scan(
            sub, (data, ctrl.q_used, ctrl.delay_buf, force_hist), forces)
        return data, ctrl.replace(q_used=q_used, delay_buf=buf, tau=taus[-1]), force_hist

    def _foot_forces(self, model, d):
        """(normal force per foot (2,), world force vector per foot (2, 3)), summed over its contacts."""
        normals, worlds = [], []
        frame = d._impl.contact.frame
        for ids in self._foot_contacts:
            fs = jnp.stack([support.contact_force(model, d, int(i), False) for i in ids])  # contact frame
            normals.append(jnp.sum(fs[:, 0]))
            worlds.append(jnp.einsum("ci,cij->j", fs[:, :3], frame[jnp.asarray(ids)]))
        return jnp.stack(normals), jnp.stack(worlds)

    # ----------------------------------------------------------------------------- measuring
    def _measure(self, d, force_hist, yaw) -> dict:
        """Kinematic and contact quantities of a physical state (what rewards and observations read)."""
        s = self.spec
        R = quat_to_mat(d.qpos[3:7], jnp)
        pos = d.qpos[:3]
        v_world = d.qvel[:3]
        omega_b = d.qvel[3:6]  # free joint: angular velocity in the body frame
        v_b = R.T @ v_world
        feet = s.foot_body_ids
        foot_pos = d.xpos[feet]
        foot_R = d.xmat[feet]
        jac = [mjx.jac(self.mx, d, d.xpos[b], b) for b in feet]  # kinematic Jacobians (model-independent)
        foot_vel = jnp.stack([jp.T @ d.qvel for jp, _ in jac])
        foot_angvel = jnp.stack([jr.T @ d.qvel for _, jr in jac])
        hip = d.xanchor[jnp.asarray([self.mj_model.body_jntadr[b] for b in s.hip_yaw_body_ids])]
        normal, force_w = self._foot_forces(self.mx, d)  # decoding reads only the (shared) cone type
        contact = (jnp.max(force_hist, axis=0) > self.cfg.contact_force_threshold).astype(jnp.float32)
        rpy = rpy_of_mat(R, jnp)
        foot_rel = jnp.einsum("ji,fjk->fik", R, foot_R)  # R_base^T R_foot
        return dict(
            pos=pos, R=R, rpy=rpy, v_world=v_world, v_b=v_b, omega_b=omega_b, omega_world=R @ omega_b,
            g_b=R.T @ jnp.array([0.0, 0.0, -1.0]), q=d.qpos[7:], dq=d.qvel[6:],
            foot_pos=foot_pos, foot_R=foot_R, foot_vel=foot_vel, foot_angvel=foot_angvel,
            foot_vel_b=jnp.einsum("ji,fj->fi", R, foot_vel),
            foot_pos_b=jnp.einsum("ji,fj->fi", R, foot_pos - pos) - jnp.asarray(FEET_DEFAULT_POS_IN_BASE),
            foot_rpy=rpy_of_mat(foot_rel, jnp), vleg_x=jnp.einsum("ji,fj->fi", R, foot_pos - hip)[:, 0],
            contact=contact, foot_normal=normal, foot_force=force_w,
            base_vel6=jnp.concatenate([v_b, omega_b]),
            fall_contacts=jnp.sum(d.xpos[jnp.asarray(s.fall_body_ids), 2] < self.cfg.fall_body_height).astype(jnp.float32),
        )

    def _fell(self, meas):
        c = self.cfg
        tilt = jnp.arccos(jnp.clip(-meas["g_b"][2], -1.0, 1.0))
        return (meas["pos"][2] < c.min_base_height) | (tilt > c.max_tilt) | (meas["fall_contacts"] > 0)

    # ------------------------------------------------------------------------ targets and obs
    def _update_targets(self, state: State, meas) -> State:
        cfg, cmd = self.cfg, state.cmd
        phi, _, _ = commands.clocks(cmd, cfg.commands, self.dt)
        p_hat, p_end, th_hat, th_end, v_des, w_des, v_f, w_f, standing = commands.processed_targets(
            cmd.xi0, cmd.T0, phi, cmd.start_xy, cmd.start_yaw, meas["pos"][:2], state.yaw, cmd.v_f, cmd.w_f,
            cfg.commands, self.dt, jnp)
        t = Targets(standing=standing, p_hat=p_hat, p_end=p_end, th_hat=th_hat, th_end=th_end, v_des=v_des, w_des=w_des)
        return state.replace(targets=t, cmd=cmd.replace(v_f=v_f, w_f=w_f))

    def _observe(self, state: State, meas, key) -> State:
        cfg, cmd, p = self.cfg, state.cmd, state.params
        phi, phi_g, _ = commands.clocks(cmd, cfg.commands, self.dt)
        u = commands.command_obs(phi, phi_g, cmd.xi0, cmd.xi1, cmd.T0, cmd.T1, cfg.commands, jnp)
        sched = gait.stance_schedule(phi_g, cmd.first_leg, state.targets.standing, cfg.commands.double_support_band, jnp)
        common = dict(command=u, q=meas["q"] - self.q_default, dq=meas["dq"], action=state.ctrl.action,
                      omega=meas["omega_b"], foot_pos=meas["foot_pos_b"], foot_rpy=meas["foot_rpy"])
        clean = obs_lib.build_frame(obs_lib.ACTOR_LAYOUT, {**common, "roll_pitch": meas["rpy"][:2]}, jnp)
        actor = clean + self.noise_std * jax.random.normal(key, clean.shape)
        critic = obs_lib.build_frame(obs_lib.CRITIC_LAYOUT, {
            **common, "rpy": jnp.stack([meas["rpy"][0], meas["rpy"][1], state.yaw]),
            "pd_lag": (state.ctrl.q_used - self.q_default) / cfg.action_scale - state.ctrl.action,
            "pos_err": state.targets.p_hat - meas["pos"][:2], "vel_err": cmd.v_f - meas["v_world"][:2],
            "start_yaw": cmd.start_yaw, "v_base": meas["v_b"], "mass": p.base_mass, "sched": sched,
            "contact": meas["contact"], "foot_force": meas["foot_force"], "kp_ratio": p.kp_scale,
            "kd_ratio": p.kd_scale, "friction": p.ground_friction, "com_offset": p.com_offset}, jnp)
        ah = obs_lib.push_history(state.actor_hist, actor, jnp)
        ch = obs_lib.push_history(state.critic_hist, critic, jnp)
        return state.replace(actor_hist=ah, critic_hist=ch,
                             obs={"state": ah.reshape(-1), "privileged_state": ch.reshape(-1)})

    # ------------------------------------------------------------------------------ metrics
    @staticmethod
    def _error_metric_names():
        return ("err/position_track", "err/heading_track", "err/position_final", "err/heading_final",
                "standing", "fell", *MOVE_END_METRICS)

    def _error_metrics(self, t: Targets, meas, yaw, move_end, xi0, stop_next) -> dict:
        e_pos = jnp.linalg.norm(t.p_end - meas["pos"][:2])
        e_yaw = jnp.abs(t.th_end - yaw)
        dist = jnp.linalg.norm(xi0[:2])
        m = move_end.astype(jnp.float32)  # this step ended a moving period (the clock shifted)
        s = m * stop_next.astype(jnp.float32)  # ... and a standing period follows it
        return {"err/position_track": jnp.linalg.norm(t.p_hat - meas["pos"][:2]),
                "err/heading_track": jnp.abs(t.th_hat - yaw),
                "err/position_final": e_pos, "err/heading_final": e_yaw,
                "standing": t.standing.astype(jnp.float32), "fell": self._fell(meas).astype(jnp.float32),
                # event-weighted: the trainer logs sum(position) / sum(count) (ppo.event_means), i.e. the
                # mean error to the commanded end pose at the moment each move's period ends
                "move_end/count": m, "move_end/position": m * e_pos, "move_end/heading": m * e_yaw,
                # the commanded distance of that move (= its position error had the robot stood still)
                "move_end/distance": m * dist,
                # the same over the moves a stop follows, the protocols' case (stand, move, stand): a
                # lag there stays as error, while a move that a move follows starts from wherever it is
                "stop_end/count": s, "stop_end/position": s * e_pos, "stop_end/heading": s * e_yaw,
                "stop_end/distance": s * dist}

    # ------------------------------------------------------------------------ scripted commands
    def set_script(self, state: State, xis, durations) -> State:
        """Drive the commands from outside: from the next period shift on, xi1 takes the script's
        entries in order (then standing). `xis` (K, 3), `durations` (K,) with K = script_len."""
        xis = jnp.asarray(xis, jnp.float32)
        durations = jnp.asarray(durations, jnp.float32)
        if xis.shape != (self.script_len, 3) or durations.shape != (self.script_len,):
            raise ValueError(f"set_script: expected xis ({self.script_len}, 3) and durations ({self.script_len},), "
                             f"got {xis.shape} and {durations.shape}")
        cmd = state.cmd.replace(script_xi=xis, script_T=durations, scripted=jnp.bool_(True),
                                script_idx=jnp.int32(1), xi1=xis[0], T1=durations[0])
        return state.replace(cmd=cmd)
