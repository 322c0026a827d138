"""Deployment controller (numpy + mujoco only, no JAX): what a robot driver calls at 1 kHz.

    ctrl = P2PController(NumpyPolicy.load("policy.npz"))
    ctrl.reset()
    ctrl.queue_commands([((0.6, 0.0, 0.0), 1.8), ((0.0, 0.0, 0.0), 0.9)])
    while running:                                   # every 1 ms
        tau = ctrl.tick(Sensors(q, dq, imu_quat_wxyz, imu_gyro))
        robot.set_torques(tau)

The policy runs on every `decimation`-th tick (10: 100 Hz); the PD law runs on every tick. The
controller sees only joint encoders and the IMU; it never needs base position or velocity:

- The actor frame (observations.ACTOR_LAYOUT) is u | q - q0 | 0.05 dq | previous action |
  0.2 omega | roll, pitch | foot positions | foot angles. Its command part u needs the clocks
  (phi, phi_g) and xi0, xi1 only (and their durations T0, T1 under CommandConfig.observed_command
  "rate"), so the §4 processed targets (p_hat, v_des, ... which need the base
  position) and the period start pose are critic/reward quantities and are not computed here.
- The clocks are the integer step counters of p2p_mjx.commands (shift when k_timer >=
  steps_of(T0, dt), the movement clock frozen while standing, first_leg from the incoming py0);
  `tests/test_deploy.py` pins them to commands.advance on a command sequence.
- u is built by command_math.command_obs (the function the MJX env calls through
  commands.command_obs). The frame, the roll/pitch and the foot angles follow
  observations.build_frame / push_history and geometry.rpy_of_mat, written out for one robot and
  Python scalars because they run at 100 Hz; `tests/test_deploy.py` pins them to those functions.
- Foot postures come from forward kinematics of the joint encoders on the controller's own MjModel:
  base at the origin with identity orientation, mj_kinematics, then the ankle-roll bodies' positions
  and orientations relative to the base body.

Target low-pass: training filters q_used <- 0.9 q_used + 0.1 q_cmd once per 2 ms physics step. At
a tick of dt_tick the controller uses the coefficient with the same time constant,
a_tick = 0.9 ** (dt_tick / 0.002) = 0.9 ** 0.5 = 0.9487 at 1 kHz. PD: tau = clip(kp (q_used - q)
- kd dq, +-effort), with RobotSpec's gains and limits (REFERENCE.md §5). No action noise and no PD
delay are added here (those are training-time disturbances). With a gait prior
(EnvConfig.gait_prior_amp > 0) q_cmd also gets gait.swing_prior of the step's clocks, as in
P2PEnv.joint_command.
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
import time
from collections import deque
from typing import Iterable, Mapping, NamedTuple

import mujoco
import numpy as np

from p2p_mjx import command_math, gait, observations as obs_lib
from p2p_mjx.config import EnvConfig
from p2p_mjx.errors import UserError
from p2p_mjx.robot import FEET_DEFAULT_POS_IN_BASE, robot_spec

DEFAULT_POLICY = pathlib.Path(__file__).resolve().parent.parent / "experiments" / "policies" / "azureloong_p2p.npz"
TICK_DT = 0.001


def _roll_pitch(r21, r22, r20):
    """geometry.rpy_of_mat's roll and pitch from the matrix entries R[2,1], R[2,2], R[2,0]."""
    return math.atan2(r21, r22), math.asin(min(max(-r20, -1.0), 1.0))


def _rpy_of_rowmajor(r):
    """geometry.rpy_of_mat for one row-major (9,) rotation matrix (MjData.xmat), as Python floats."""
    roll, pitch = _roll_pitch(r[7], r[8], r[6])
    return roll, pitch, math.atan2(r[3], r[0])


class Sensors(NamedTuple):
    """One reading of the robot's sensors. q, dq: (12,) in RobotSpec joint order (MuJoCo qpos order);
    quat: (4,) IMU orientation (w, x, y, z) of the base (its yaw is never used); gyro: (3,) base
    angular velocity in the base frame, rad/s."""
    q: np.ndarray
    dq: np.ndarray
    quat: np.ndarray
    gyro: np.ndarray


def as_sensors(s) -> Sensors:
    if isinstance(s, Sensors):
        return s
    if isinstance(s, Mapping):
        try:
            return Sensors(s["q"], s["dq"], s["quat"], s["gyro"])
        except KeyError as e:
            raise ValueError(f"sensors: missing key {e.args[0]!r} (expected q, dq, quat, gyro)") from None
    return Sensors(*s)


@dataclasses.dataclass
class ClockState:
    """The command clocks of p2p_mjx.commands.CommandState, in plain Python/numpy."""
    xi0: np.ndarray
    xi1: np.ndarray
    T0: float
    T1: float
    k_timer: int = 0
    k_move: int = 0
    first_leg: bool = False
    xi1_from_user: bool = False  # False: xi1 is the automatic stand that fills an empty queue
    shifts: int = 0  # period shifts since reset (period index of the current period)


def _check_xi(xi, duration, where="command"):
    xi = np.asarray(xi, dtype=np.float64).reshape(-1)
    if xi.shape != (3,) or not np.all(np.isfinite(xi)):
        raise ValueError(f"{where}: expected a finite displacement (px, py, th), got {xi!r}")
    d = float(duration)
    if not np.isfinite(d) or d <= 0:
        raise ValueError(f"{where}: expected a duration > 0 s, got {duration!r}")
    return xi, d


class P2PController:
    """Point-to-point walking controller for one robot: command clocks, 15-frame actor history,
    policy at 100 Hz, target low-pass and PD at every tick.

    policy: callable obs (945,) float32 -> action (12,) (e.g. p2p_mjx.policy_np.NumpyPolicy).
    model_xml: robot MJCF used for forward kinematics (default: the training robot's scene).
    cfg: the EnvConfig the policy was trained with (default: the one its export carries, else the
    defaults); the timing, scales, target low-pass and gait prior come from it.
    """

    def __init__(self, policy, model_xml=None, cfg: EnvConfig | None = None, tick_dt: float = TICK_DT):
        self.policy = policy
        self.cfg = cfg = policy_env_config(policy) if cfg is None else cfg
        self.spec = spec = robot_spec()
        self.dt = cfg.dt  # policy step, 0.01 s
        self.tick_dt = float(tick_dt)
        self.decimation = int(round(self.dt / self.tick_dt))
        if self.decimation < 1 or abs(self.decimation * self.tick_dt - self.dt) > 1e-9:
            raise ValueError(f"tick_dt {tick_dt} must divide the policy step {self.dt}")
        self.lowpass = cfg.pd_target_lowpass ** (self.tick_dt / cfg.physics_dt)  # 0.9 ** 0.5 at 1 kHz
        self.q_default = spec.default_qpos.astype(np.float64)
        self.kp, self.kd, self.effort = spec.kp.copy(), spec.kd.copy(), spec.effort_limit.copy()
        self._neg_effort = -self.effort
        self._one_minus_lowpass = 1.0 - self.lowpass
        self._ng = command_math.gait_steps(cfg.commands, self.dt)
        self._prior = spec.swing_prior_matrix(cfg.gait_prior_amp).astype(np.float64) if cfg.gait_prior_amp > 0 else None
        self._init_fk(model_xml)
        self._slices = obs_lib.layout_slices(obs_lib.ACTOR_LAYOUT)
        self._scales = np.concatenate([np.full(n, sc, np.float32) for _, n, sc in obs_lib.ACTOR_LAYOUT])
        _check_policy(policy, spec, cfg)
        self.reset()

    # ------------------------------------------------------------------------------ kinematics
    def _init_fk(self, model_xml):
        path = pathlib.Path(model_xml) if model_xml is not None else self.spec.xml_path
        try:
            m = mujoco.MjModel.from_xml_path(str(path))
        except Exception as e:  # mujoco raises ValueError with the parser's message
            raise UserError(f"{path}: cannot load the robot model ({e})") from None
        hinges = [m.joint(j).name for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        if tuple(hinges) != self.spec.joint_names or m.nq != 7 + len(hinges):
            raise UserError(f"{path}: expected a floating base and the joints {self.spec.joint_names} in "
                            f"this order, got {tuple(hinges)}")
        self._m, self._d = m, mujoco.MjData(m)
        self._base = m.body("base_link").id
        self._feet = np.array([m.body("Link_ankle_l_roll").id, m.body("Link_ankle_r_roll").id])
        self._qpos = np.zeros(m.nq)
        self._qpos[3] = 1.0

    def foot_postures(self, q):
        """(foot_pos (2, 3) in the base frame minus the default, foot rpy (2, 3) relative to the base)
        by forward kinematics of the joint angles q (12,)."""
        d = self._d
        self._qpos[7:] = q
        d.qpos[:] = self._qpos
        mujoco.mj_kinematics(self._m, d)
        # the FK model's base sits at the origin with identity orientation, so base-frame quantities
        # are the world ones: no rotation by the base needed
        pos = d.xpos[self._feet] - d.xpos[self._base] - FEET_DEFAULT_POS_IN_BASE
        r = d.xmat[self._feet]  # (2, 9) row-major rotation matrices
        rpy = np.array([_rpy_of_rowmajor(r[0]), _rpy_of_rowmajor(r[1])])
        return pos, rpy

    # ------------------------------------------------------------------------------ commands
    def reset(self, stand_duration: float | None = None):
        """Start over: a standing period of `stand_duration` (default one gait period), empty command
        queue, zero history and last action, PD targets at the default pose."""
        T = self.cfg.commands.gait_period if stand_duration is None else float(stand_duration)
        self.clock = ClockState(xi0=np.zeros(3), xi1=np.zeros(3), T0=T, T1=self.cfg.commands.gait_period)
        self.queue: deque = deque()
        self.hist = np.zeros((obs_lib.ACTOR_FRAMES, obs_lib.ACTOR_DIM), np.float32)
        self.last_action = np.zeros(self.spec.num_joints, np.float32)
        self.q_cmd = self.q_default.copy()
        self.q_used = self.q_default.copy()
        self.ticks = 0
        self.policy_steps = 0
        self.last_obs = None
        self.last_torque = np.zeros(self.spec.num_joints)

    def set_command(self, xi, duration: float):
        """Replace the pending commands with one: displacement xi = (px, py, th) in the body frame
        at the start of its period, to be done in `duration` s (training used 0.9/1.8/2.7/3.6).
        It becomes the next command (xi1, seen by the policy at once) and starts at the end of the
        current period; xi = 0 is a standing period of `duration`."""
        xi, d = _check_xi(xi, duration)
        self.queue.clear()
        c = self.clock
        c.xi1, c.T1, c.xi1_from_user = xi, d, True

    def queue_commands(self, cmds: Iterable):
        """Append [(xi, T), ...] after the pending commands (continuous mode when consecutive)."""
        items = [_check_xi(xi, T, f"command {i}") for i, (xi, T) in enumerate(cmds)]
        for xi, d in items:
            if not self.clock.xi1_from_user:
                self.clock.xi1, self.clock.T1, self.clock.xi1_from_user = xi, d, True
            else:
                self.queue.append((xi, d))

    @property
    def pending(self) -> int:
        """User commands not started yet (xi1 included)."""
        return len(self.queue) + int(self.clock.xi1_from_user)

    def _next(self):
        if self.queue:
            xi, T = self.queue.popleft()
            return xi, T, True
        return np.zeros(3), self.cfg.commands.gait_period, False  # as commands.py past a script's end

    def standing(self) -> bool:
        return bool(command_math.is_standing(self.clock.xi0, self.cfg.commands, np))

    def _advance(self) -> bool:
        """One policy step of the clocks (commands.advance). Returns True when the command shifted."""
        c, cc = self.clock, self.cfg.commands
        standing = self.standing()
        c.k_timer += 1
        c.k_move += 0 if standing else 1
        if c.k_timer < command_math.steps_of(c.T0, self.dt):
            return False
        c.first_leg = bool(c.xi1[1] <= cc.first_leg_threshold)
        c.xi0, c.T0 = c.xi1, c.T1
        c.xi1, c.T1, c.xi1_from_user = self._next()
        c.k_timer = c.k_move = 0
        c.shifts += 1
        return True

    def clocks(self):
        """(phi, phi_g) of the current policy step, as commands.clocks (float32)."""
        c = self.clock
        n = command_math.steps_of(c.T0, self.dt)
        return np.float32(c.k_move / n), np.float32((c.k_move % self._ng) / self._ng)

    def scheduled_stance(self) -> np.ndarray:
        """Scheduled stance (left, right) of the current step (diagnostics; gait.stance_schedule)."""
        _, phi_g = self.clocks()
        return gait.stance_schedule(phi_g, self.clock.first_leg, self.standing(),
                                    self.cfg.commands.double_support_band, xp=np)

    # ------------------------------------------------------------------------------ observation
    def frame(self, sensors) -> np.ndarray:
        """The actor frame (63,) for these sensors and the current clocks and last action: the
        pieces of observations.ACTOR_LAYOUT, each cast to float32 and scaled, as build_frame does
        (written into slices here because this runs at 100 Hz; tests pin it to build_frame)."""
        s = as_sensors(sensors)
        q = np.asarray(s.q, np.float64)
        phi, phi_g = self.clocks()
        u = command_math.command_obs(phi, phi_g, self.clock.xi0, self.clock.xi1, self.clock.T0, self.clock.T1,
                                     self.cfg.commands, xp=np)
        w, x, y, z = (float(v) for v in s.quat)
        foot_pos, foot_rpy = self.foot_postures(q)
        out = np.empty(obs_lib.ACTOR_DIM, np.float32)
        sl = self._slices
        out[sl["command"]] = u
        out[sl["q"]] = q - self.q_default
        out[sl["dq"]] = s.dq
        out[sl["action"]] = self.last_action
        out[sl["omega"]] = s.gyro
        # roll, pitch of the IMU quaternion: geometry.quat_to_mat + rpy_of_mat written out for scalars
        out[sl["roll_pitch"]] = _roll_pitch(2 * (y * z + w * x), 1 - 2 * (x * x + y * y), 2 * (x * z - w * y))
        out[sl["foot_pos"]] = foot_pos.reshape(-1)
        out[sl["foot_rpy"]] = foot_rpy.reshape(-1)
        out *= self._scales
        return out

    def policy_step(self, sensors) -> np.ndarray:
        """Advance the clocks (except on the first step after reset), push the frame, run the policy,
        set the new PD target. Returns the (clipped) action."""
        if self.policy_steps > 0:
            self._advance()
        f = self.frame(sensors)
        if not np.all(np.isfinite(f)):
            raise ValueError(f"non-finite observation from the sensors: {sensors!r}")
        self.hist[1:] = self.hist[:-1]  # obs_lib.push_history in place: newest frame in row 0
        self.hist[0] = f
        self.last_obs = self.hist.reshape(-1).copy()
        a = np.asarray(self.policy(self.last_obs), np.float32).reshape(-1)
        if a.shape != (self.spec.num_joints,) or not np.all(np.isfinite(a)):
            raise ValueError(f"policy returned {a.shape} values (finite: {np.all(np.isfinite(a))}), "
                             f"expected {self.spec.num_joints} finite values")
        a = np.clip(a, -self.cfg.action_clip, self.cfg.action_clip)
        self.last_action = a
        self.q_cmd = self.q_default + self.cfg.action_scale * a.astype(np.float64)
        if self._prior is not None:  # the env's joint_command: the gait prior of this step's clocks
            self.q_cmd += gait.swing_prior(self.clocks()[1], self.scheduled_stance(), self._prior, np)
        self.policy_steps += 1
        return a

    # ------------------------------------------------------------------------------ 1 kHz loop
    def pd(self, q, dq) -> np.ndarray:
        """One PD tick: low-pass the target, then the clipped PD torque."""
        q_used = self.q_used
        q_used *= self.lowpass
        q_used += self._one_minus_lowpass * self.q_cmd
        tau = self.kp * (q_used - q)
        tau -= self.kd * dq
        return np.minimum(np.maximum(tau, self._neg_effort, out=tau), self.effort, out=tau)

    def tick(self, sensors, policy_sensors=None) -> np.ndarray:
        """One control tick: the policy on every `decimation`-th tick, PD always. Returns torques (12,).
        `policy_sensors` (default: `sensors`): older readings for the policy's observation, to model a
        latency of the observation path while the 1 kHz PD acts on the newest encoders."""
        s = as_sensors(sensors)
        if self.ticks % self.decimation == 0:
            self.policy_step(s if policy_sensors is None else as_sensors(policy_sensors))
        self.ticks += 1
        self.last_torque = self.pd(np.asarray(s.q, np.float64), np.asarray(s.dq, np.float64))
        return self.last_torque


# ---------------------------------------------------------------------------------- policies
def _check_policy(policy, spec, cfg: EnvConfig = EnvConfig()):
    """Duck-typed checks of what an exported policy says about itself (p2p_mjx.policy_np.NumpyPolicy
    carries the exporter's joint order, observation layout and scales) against this controller."""
    if not callable(policy):
        raise UserError(f"policy: expected a callable obs -> action, got {type(policy).__name__}")
    names = getattr(policy, "joint_names", None)
    if names is not None and tuple(names) != tuple(spec.joint_names):
        raise UserError(f"policy: trained for joint order {tuple(names)}, this robot has {spec.joint_names}")
    n_obs = obs_lib.ACTOR_DIM * obs_lib.ACTOR_FRAMES
    v = getattr(policy, "obs_size", None)
    if isinstance(v, (int, np.integer)) and v != n_obs:
        raise UserError(f"policy: expects {v} observation values, the controller provides {n_obs} "
                        f"({obs_lib.ACTOR_FRAMES} frames x {obs_lib.ACTOR_DIM})")
    lay = getattr(policy, "obs_layout", None)
    if lay is not None:
        want = [(n, int(k), float(c)) for n, k, c in obs_lib.ACTOR_LAYOUT]
        got = [(str(n), int(k), float(c)) for n, k, c in lay]
        if got != want:
            raise UserError(f"policy: observation layout {got} differs from this controller's {want}")
    checks = (("obs_frames", obs_lib.ACTOR_FRAMES), ("action_scale", cfg.action_scale),
              ("action_clip", cfg.action_clip), ("policy_dt", cfg.dt),
              ("command_obs_scale", cfg.commands.obs_scale), ("default_qpos", spec.default_qpos))
    trained = getattr(policy, "config", None)
    if isinstance(trained, dict) and isinstance(trained.get("env"), dict):
        amp = float(trained["env"].get("gait_prior_amp", 0.0))
        if amp != cfg.gait_prior_amp:
            raise UserError(f"policy: trained with gait_prior_amp {amp}, the given EnvConfig has "
                            f"{cfg.gait_prior_amp} (build it with cfg=policy_env_config(policy))")
    for attr, want in checks:
        got = getattr(policy, attr, None)
        if got is not None and (np.shape(got) != np.shape(want) or not np.allclose(got, want, rtol=1e-6, atol=1e-9)):
            raise UserError(f"policy: {attr} is {np.asarray(got).tolist()}, this controller uses "
                            f"{np.asarray(want).tolist()}")


def policy_env_config(policy, default: EnvConfig = EnvConfig()) -> EnvConfig:
    """The EnvConfig a policy was trained with (NumpyPolicy.config["env"], written by the exporter),
    else `default`; the controller then uses the policy's own timing, scales and filters."""
    from p2p_mjx.config import ConfigError, from_dict
    d = getattr(policy, "config", None)
    if not isinstance(d, dict) or "env" not in d:
        return default
    try:
        return from_dict(EnvConfig, d["env"])
    except (ConfigError, TypeError) as e:
        raise UserError(f"{getattr(policy, 'source', 'policy')}: config_json['env'] is not an EnvConfig of "
                        f"this version ({e})") from None


def load_policy(path):
    """NumpyPolicy.load(path) with every problem (missing file, bad format, wrong sizes) turned into
    one UserError naming the file."""
    p = pathlib.Path(path)
    if not p.is_file():
        hint = (" (the shipped default policy: train and export one with `p2p-mjx train` and "
                "`p2p-mjx export`, or pass --policy)") if p.resolve() == DEFAULT_POLICY else ""
        raise UserError(f"{p}: policy file not found{hint}")
    try:
        from p2p_mjx.policy_np import NumpyPolicy, PolicyFormatError
    except ImportError as e:
        raise UserError(f"{p}: cannot load policies: p2p_mjx.policy_np is unavailable ({e})") from None
    try:
        pol = NumpyPolicy.load(p)
    except PolicyFormatError as e:
        msg = str(e)
        raise UserError(msg if str(p) in msg else f"{p}: {msg}") from None
    except (OSError, ValueError, KeyError, EOFError) as e:  # not an .npz at all, truncated, ...
        raise UserError(f"{p}: not a valid policy file ({type(e).__name__}: {e})") from None
    try:
        _check_policy(pol, robot_spec(), policy_env_config(pol))
        n_obs = obs_lib.ACTOR_DIM * obs_lib.ACTOR_FRAMES
        a = np.asarray(pol(np.zeros(n_obs, np.float32))).reshape(-1)
    except UserError as e:
        raise UserError(f"{p}: {e}") from None
    except Exception as e:
        raise UserError(f"{p}: the policy fails on a {n_obs}-value observation ({type(e).__name__}: {e})") from None
    if a.shape != (robot_spec().num_joints,):
        raise UserError(f"{p}: the policy returns {a.shape[0]} actions, expected {robot_spec().num_joints}")
    return pol


class StandInPolicy:
    """A random-weight ELU MLP with the actor's sizes (945 -> hidden -> 12): same call signature as
    NumpyPolicy; for tests and timing before a trained policy exists. `scale` shrinks the output."""

    def __init__(self, hidden=(512, 256, 128), seed=0, scale=1.0):
        rng = np.random.default_rng(seed)
        sizes = (obs_lib.ACTOR_DIM * obs_lib.ACTOR_FRAMES, *hidden, robot_spec().num_joints)
        # stored transposed (out, in), as NumpyPolicy's one-observation path, so timings match it
        self.layers = [(rng.normal(0, 1 / np.sqrt(i), (o, i)).astype(np.float32), np.zeros(o, np.float32))
                       for i, o in zip(sizes[:-1], sizes[1:])]
        self.scale = np.float32(scale)
        self.joint_names = robot_spec().joint_names

    def __call__(self, obs):
        x = np.asarray(obs, np.float32)
        for i, (wt, b) in enumerate(self.layers):
            x = x @ wt.T + b if x.ndim > 1 else wt @ x + b
            if i < len(self.layers) - 1:
                x = np.where(x > 0, x, np.expm1(np.minimum(x, 0)))
        return x * self.scale


# ---------------------------------------------------------------------------------- benchmark
def benchmark_tick(policy, n: int = 20000, cfg: EnvConfig = EnvConfig()) -> dict:
    """Mean wall time of P2PController.tick over n ticks on a fixed standing sensor reading,
    separately for policy ticks (clocks + FK + frame + MLP + PD) and PD-only ticks."""
    ctrl = P2PController(policy, cfg=cfg)
    ctrl.queue_commands([((0.5, 0.1, 0.2), 1.8)] * (n // 1800 + 2))
    spec = ctrl.spec
    s = Sensors(spec.default_qpos.copy(), np.zeros(12), np.array([1.0, 0, 0, 0]), np.zeros(3))
    pol_t, pd_t = [], []
    clock = time.perf_counter
    for i in range(n):
        t0 = clock()
        ctrl.tick(s)
        dt = clock() - t0
        (pol_t if i % ctrl.decimation == 0 else pd_t).append(dt)
    pol, pdt = float(np.mean(pol_t)), float(np.mean(pd_t)) if pd_t else 0.0
    mean = (pol + (ctrl.decimation - 1) * pdt) / ctrl.decimation
    return {"ticks": n, "policy_tick_us": pol * 1e6, "pd_tick_us": pdt * 1e6, "mean_tick_us": mean * 1e6,
            "policy_tick_p99_us": float(np.percentile(pol_t, 99)) * 1e6,
            "controller_real_time_factor": ctrl.tick_dt / mean}
