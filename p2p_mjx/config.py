"""Configs are data: frozen dataclasses whose defaults are REFERENCE.md's stage-1 values.

Gin files under experiments/configs/ override fields (`RewardWeights.position = 5.0`); `load_gin`
parses them and turns gin's and our own validation errors into one message naming the file and field.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import pathlib
import typing

import gin


class ConfigError(ValueError):
    """A bad config file or field; the message names the file and the field."""


def _check_types(obj) -> None:
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        v, t = getattr(obj, f.name), hints[f.name]
        origin = typing.get_origin(t)
        ok = True
        if t is float:
            ok = isinstance(v, (int, float)) and not isinstance(v, bool)
            if ok:
                object.__setattr__(obj, f.name, float(v))
        elif t is int:
            ok = isinstance(v, int) and not isinstance(v, bool)
        elif t is bool:
            ok = isinstance(v, bool)
        elif t is str:
            ok = isinstance(v, str)
        elif origin is tuple:
            ok = isinstance(v, (tuple, list)) and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
            if ok:
                object.__setattr__(obj, f.name, tuple(float(x) if typing.get_args(t)[0] is float else x for x in v))
        elif dataclasses.is_dataclass(t):
            ok = isinstance(v, t)
        if not ok:
            raise ConfigError(f"{type(obj).__name__}.{f.name}: expected {getattr(t, '__name__', t)}, "
                              f"got {type(v).__name__} {v!r}")


class _Validated:
    def __post_init__(self):
        _check_types(self)
        self.validate()

    def validate(self) -> None:  # subclasses add range checks
        pass


def _range(name, lo_hi):
    lo, hi = lo_hi
    if not lo <= hi:
        raise ConfigError(f"{name}: expected (low, high) with low <= high, got {lo_hi}")


@gin.configurable
@dataclasses.dataclass(frozen=True)
class CommandConfig(_Validated):
    """Displacement-command sampler and clocks (REFERENCE.md §1-2)."""
    vx_range: tuple[float, float] = (-0.4, 0.6)
    vy_range: tuple[float, float] = (-0.4, 0.4)
    wz_range: tuple[float, float] = (-0.6, 0.6)
    duration_range: tuple[float, float] = (0.45, 4.05)  # rounded to the nearest multiple of gait_period
    gait_period: float = 0.9
    standing_prob: float = 0.2  # reference code; the paper's text reads as 0.8
    obs_scale: tuple[float, float, float] = (2.0, 2.0, 0.2)
    standing_threshold: float = 1e-3
    first_leg_threshold: float = -0.01
    swing_height: float = 0.10
    double_support_band: float = 0.01
    pos_correction_clip: float = 0.4
    yaw_correction_gain: float = 1.0
    yaw_rate_clip: float = 2.0
    # Where v_des and w_des correct toward (REFERENCE.md §4): "moving" (the reference code) the moving
    # point p_hat, th_hat; "end" (the paper's eq. 9-10) the period's end target p_end, th_end; not in
    # either, "end_no_overrun": as "end", with the pace term d_w / T0 (th0 / T0) asked only while the
    # robot is behind the schedule (docs/METHOD.md); "time_to_go": the pace plus the lag behind the
    # schedule over the time left (at least time_to_go_floor s), i.e. the rate that reaches p_end,
    # th_end at the period's end (per axis between a stop and the pace, pos_correction_clip beyond).
    # The clips above apply to all four (yaw_correction_gain not to "time_to_go"); the paper writes
    # none (bind them large to read it literally).
    correction_target: str = "moving"
    time_to_go_floor: float = 0.45  # s, half a gait period: a lag is asked back over at least one footstep
    target_lowpass: float = 0.55  # v_f <- a v_f + (1 - a) v_des
    # False: a reset starts with a standing period (REFERENCE.md §8). True: with a sampled moving command,
    # as the public reference code does; while early episodes are shorter than a standing period (~2 s)
    # the standing start means a learner sees almost no move commands.
    reset_moving: bool = False
    # Not in the paper (False = the method as published): a standing period that follows a move keeps
    # that move's end pose as its target (its start pose, hence p_hat = p_end and th_hat = th_end), not
    # the pose the robot stopped at; a stand after a stand keeps the same one. The protocols score the
    # pose at rest against the move's target, which the published targets forget at the move's end:
    # the heading term, the critic's 2 (p_hat - p) and RewardWeights.rest_position then see it.
    hold_move_target: bool = False
    # Not in the paper (0 = uniform, as published): the share of sampled move commands whose three
    # velocities are drawn from the arcsine distribution (Beta(1/2, 1/2)) over their ranges instead,
    # which puts 41 % of them in the outer fifth of each range where uniform puts 20 %. The default
    # policy's largest errors are at the range edges (docs/BENCHMARKS.md, "Where the default policy's
    # error is"). Training only: the protocols draw their moves uniformly whatever this is.
    edge_fraction: float = 0.0
    # What u carries of the two commands (REFERENCE.md §2): "displacement" (the paper) s * xi0, s * xi1;
    # "rate" (not in the paper) s * xi * rate_obs_period / T, each command's mean rate over its own
    # period, in units of rate_obs_period so the values stay in the displacements' range; the actor then
    # need not infer T_c from the clock's speed (why: docs/METHOD.md).
    observed_command: str = "displacement"
    rate_obs_period: float = 1.8  # s

    def validate(self):
        for n in ("vx_range", "vy_range", "wz_range", "duration_range"):
            _range(f"CommandConfig.{n}", getattr(self, n))
        if not 0.0 <= self.edge_fraction <= 1.0:
            raise ConfigError(f"CommandConfig.edge_fraction: expected a share in [0, 1], got {self.edge_fraction}")
        if not 0.0 <= self.standing_prob <= 1.0:
            raise ConfigError(f"CommandConfig.standing_prob: expected a probability, got {self.standing_prob}")
        if self.correction_target not in ("moving", "end", "end_no_overrun", "time_to_go"):
            raise ConfigError("CommandConfig.correction_target: expected 'moving', 'end', 'end_no_overrun' or "
                              f"'time_to_go', got {self.correction_target!r}")
        if self.observed_command not in ("displacement", "rate"):
            raise ConfigError("CommandConfig.observed_command: expected 'displacement' or 'rate', "
                              f"got {self.observed_command!r}")
        if not (math.isfinite(self.rate_obs_period) and self.rate_obs_period > 0):
            raise ConfigError(f"CommandConfig.rate_obs_period: expected a time > 0 s, got {self.rate_obs_period!r}")
        if not (math.isfinite(self.time_to_go_floor) and self.time_to_go_floor > 0):
            raise ConfigError(f"CommandConfig.time_to_go_floor: expected a time > 0 s, got {self.time_to_go_floor!r}")
        if self.gait_period <= 0 or self.duration_range[1] < self.gait_period / 2:
            raise ConfigError("CommandConfig.duration_range: must allow at least one gait period")


@gin.configurable
@dataclasses.dataclass(frozen=True)
class NoiseConfig(_Validated):
    """Observation and action noise (REFERENCE.md §5-6). Observation std = scale x level."""
    enabled: bool = True
    level: float = 0.5
    q: float = 0.03
    dq: float = 0.01  # on the scaled 0.05*dq
    omega: float = 0.03  # on the scaled 0.2*omega
    roll_pitch: float = 0.015
    foot_pos: float = 0.01
    foot_angle: float = 0.01
    ankle_factor: float = 3.0
    action_noise: float = 0.02  # a_n = a * (1 + U(0,1) * action_noise)


@gin.configurable
@dataclasses.dataclass(frozen=True)
class RandomizationConfig(_Validated):
    """Per-robot domain randomization (REFERENCE.md §8), sampled at every reset."""
    enabled: bool = True
    kp_scale: tuple[float, float] = (0.9, 1.1)
    kd_scale: tuple[float, float] = (0.9, 1.1)
    base_mass_add: tuple[float, float] = (0.0, 5.0)
    link_mass_scale: tuple[float, float] = (1.0, 1.0)
    joint_friction_scale: tuple[float, float] = (0.1, 2.0)
    ground_friction: tuple[float, float] = (0.1, 3.0)
    # True: each foot draws its own ground friction, as the reference code draws one per collision
    # shape; False: one value per robot for both feet (REFERENCE.md §8's table)
    friction_per_foot: bool = False
    # training only (the evaluation protocols reset it to 0, evaluate.protocol_config): this share of
    # the friction draws (per robot, or per foot with friction_per_foot) comes from low_friction
    # instead, more exposure to the slippery floors every evaluated fall was on; 0 = the paper's draw
    low_friction_fraction: float = 0.0
    low_friction: tuple[float, float] = (0.1, 0.3)
    base_com_offset: float = 0.025  # each axis U[-x, x] m
    pd_delay_max: int = 20  # physics steps, U{0..max}
    foot_force: float = 1.5  # U(-x, x) N per axis on each foot, every physics step
    push_velocity: float = 0.0  # base xy velocity += U(-x, x) m/s ...
    push_interval_s: float = 6.0  # ... every this many seconds (0 velocity = off)

    def validate(self):
        for n in ("kp_scale", "kd_scale", "base_mass_add", "link_mass_scale", "joint_friction_scale",
                  "ground_friction", "low_friction"):
            _range(f"RandomizationConfig.{n}", getattr(self, n))
        if not 0.0 <= self.low_friction_fraction <= 1.0:
            raise ConfigError(f"RandomizationConfig.low_friction_fraction: expected a share in [0, 1], "
                              f"got {self.low_friction_fraction}")
        if self.pd_delay_max < 0:
            raise ConfigError("RandomizationConfig.pd_delay_max: expected >= 0")


@gin.configurable
@dataclasses.dataclass(frozen=True)
class RewardWeights(_Validated):
    """Reward coefficients w_i of REFERENCE.md §7 (stage-1 values). Total = dt * sum w_i r_i, >= 0."""
    position: float = 4.0
    position_log: float = 4.0  # the log term of §7's position reward, split out (= position's weight)
    velocity: float = 6.0
    heading: float = 5.0
    yaw_rate: float = 5.0
    stop: float = 5.0
    contact_pattern: float = 3.0
    swing_height: float = 10.0
    swing_vz: float = 3.0
    swing_vxy: float = 1.5
    vleg_symmetry: float = 55.0
    vleg_progress: float = 1.2
    foot_flat: float = 2.5
    foot_slip: float = -0.1
    contact_force: float = -0.005
    touchdown_speed: float = 0.0
    upright: float = 3.0
    flat_base: float = -6.0
    base_rate: float = -2.0
    base_height: float = 4.0
    base_acc: float = 0.2
    hip_default: float = 4.0
    action_rate: float = -0.2
    action_size: float = -0.02
    action_filter: float = -4.0
    ankle_torque: float = -0.15
    torque: float = -5e-7
    joint_speed: float = -5e-4
    joint_power: float = -2.5e-6
    joint_acc: float = -3e-8
    base_collision: float = -1.0
    # Not in the paper (0 = off): broad-kernel tracking terms that keep a gradient at large errors
    # (rewards.velocity_coarse / position_coarse; experiments/configs/fast_coarse.gin).
    velocity_coarse: float = 0.0
    position_coarse: float = 0.0
    # Not in the paper (0 = off): position_log's kernel on |p_end - p| while standing
    # (rewards.rest_position); with CommandConfig.hold_move_target it scores the pose at rest.
    rest_position: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


@gin.configurable
@dataclasses.dataclass(frozen=True)
class EnvConfig(_Validated):
    """Timing, action/PD and termination (REFERENCE.md §1, §5, §8) plus the nested configs."""
    physics_dt: float = 0.002
    substeps: int = 5
    episode_length_s: float = 25.0
    action_clip: float = 18.0
    action_scale: float = 0.25
    pd_target_lowpass: float = 0.9  # q_used <- a q_used + (1 - a) q_cmd, every physics step
    # Optional gait prior, not in REFERENCE.md (0 = off, the method as published): each scheduled swing
    # leg's target gets sin(pi h) x (hip pitch +amp, knee -2 amp, ankle pitch +amp) rad on top of the
    # policy's, so stepping is the starting behaviour rather than something to discover
    # (gait.swing_prior; the deploy controller adds the same from the policy's exported config).
    gait_prior_amp: float = 0.0
    reset_height_offset: float = 0.04
    contact_force_threshold: float = 5.0
    # Termination: a non-foot body touching the ground is detected geometrically (no such body has a
    # collision geom): base below min_base_height, or tilted past max_tilt, or any FALL_BODIES origin
    # below fall_body_height. Each of these precedes such a contact.
    min_base_height: float = 0.6
    max_tilt: float = 1.0  # rad between the base z-axis and the world z-axis
    fall_body_height: float = 0.12
    nominal_height: float = 1.11
    # Solver overrides of robot_xml's <option> (0 = keep the XML's): benchmarked in docs/BENCHMARKS.md
    solver_iterations: int = 0
    ls_iterations: int = 0
    cone: str = ""  # "" = the XML's (elliptic), or "pyramidal" / "elliptic"
    commands: CommandConfig = dataclasses.field(default_factory=lambda: CommandConfig())
    noise: NoiseConfig = dataclasses.field(default_factory=lambda: NoiseConfig())
    randomization: RandomizationConfig = dataclasses.field(default_factory=lambda: RandomizationConfig())
    rewards: RewardWeights = dataclasses.field(default_factory=lambda: RewardWeights())

    def validate(self):
        if not 0.0 < self.physics_dt <= 0.01:
            raise ConfigError(f"EnvConfig.physics_dt: expected 0 < dt <= 0.01 s, got {self.physics_dt}")
        if self.substeps < 1:
            raise ConfigError(f"EnvConfig.substeps: expected an integer >= 1, got {self.substeps}")
        if self.cone not in ("", "pyramidal", "elliptic"):
            raise ConfigError(f"EnvConfig.cone: expected '', 'pyramidal' or 'elliptic', got {self.cone!r}")
        if not 0.0 <= self.gait_prior_amp <= 0.5:
            raise ConfigError(f"EnvConfig.gait_prior_amp: expected 0..0.5 rad, got {self.gait_prior_amp}")
        if not 0.0 < self.reset_height_offset <= 0.2:  # P2PEnv.reset computes no contact forces
            raise ConfigError(f"EnvConfig.reset_height_offset: expected 0 < offset <= 0.2 m (the feet start in "
                              f"the air), got {self.reset_height_offset}")

    @property
    def dt(self) -> float:
        return self.physics_dt * self.substeps

    @property
    def episode_steps(self) -> int:
        return int(round(self.episode_length_s / self.dt))


@gin.configurable
@dataclasses.dataclass(frozen=True)
class PPOConfig(_Validated):
    """Asymmetric PPO (REFERENCE.md §9 values where they are given; see docs for what we changed)."""
    num_envs: int = 4096
    unroll_length: int = 40
    num_minibatches: int = 4
    num_epochs: int = 5
    num_updates: int = 8000
    policy_hidden: tuple[int, ...] = (512, 256, 128)
    value_hidden: tuple[int, ...] = (512, 256, 128)
    init_action_std: float = 1.0
    # The policy's output layer starts with its Brax-initialized kernel x this (its bias is 0). 1.0 =
    # Brax's init, which the recorded GPU runs used. Under a data-fitted observation normalizer that init
    # gives mean |actions| ~0.5 (x 0.25 rad of PD-target offset) that vary with the observation: the robot
    # flails and an 80-update smoke run gets worse (docs/BENCHMARKS.md, "The smoke run learns"). A small
    # scale (0.01; Andrychowicz et al. 2021 recommend 100x smaller output weights) starts at the PD stand.
    policy_init_scale: float = 1.0
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    entropy_coef: float = 0.01
    value_coef: float = 1.0
    max_grad_norm: float = 1.0
    learning_rate: float = 1e-4
    desired_kl: float = 0.01  # adaptive-KL learning rate (RSL-RL schedule); 0 = fixed rate
    min_lr: float = 1e-5
    max_lr: float = 1e-2
    normalize_observations: bool = True
    # |normalized observation| <= obs_clip (0 = no clip). Zero-filled history frames right after a
    # reset give entries with a floor std; once they move, unclipped they reach ~1e2 and the first
    # updates' KL explodes (seen on smoke runs). The exported policy applies the same clip.
    obs_clip: float = 5.0
    seed: int = 0
    checkpoint_every: int = 100  # updates
    # False: checkpoints hold params, optimizer, normalizer, counters and keys but not the robots'
    # env states (MBs instead of 100s of MBs at 8192 robots); a resume then starts fresh episodes,
    # so it continues the run without being bit-identical to an uninterrupted one
    checkpoint_env_state: bool = True
    log_every: int = 10
    # True: robots start at a random policy step of their first episode (RSL-RL's init_at_random_ep_len)
    # with a standing first period of random length, so their time-outs and gait clocks are spread out
    # instead of in phase across the batch (P2PEnv.random_episode_start; docs/METHOD.md, "Learning").
    # False keeps the runs recorded so far reproducible.
    random_episode_start: bool = False

    def validate(self):
        if self.num_envs <= 0 or self.unroll_length <= 0 or self.num_minibatches <= 0:
            raise ConfigError("PPOConfig: num_envs, unroll_length and num_minibatches must be > 0")
        if not self.policy_init_scale > 0:
            raise ConfigError(f"PPOConfig.policy_init_scale: must be > 0, got {self.policy_init_scale}")
        if (self.num_envs * self.unroll_length) % self.num_minibatches:
            raise ConfigError("PPOConfig.num_minibatches: must divide num_envs * unroll_length")


def to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def config_hash(*cfgs) -> str:
    blob = json.dumps([to_dict(c) for c in cfgs], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def from_dict(cls, d: dict):
    """Rebuild a (nested) config dataclass from `to_dict` output, e.g. a saved resolved config."""
    hints = typing.get_type_hints(cls)
    kw = {}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            continue
        v = d[f.name]
        t = hints[f.name]
        if dataclasses.is_dataclass(t):
            v = from_dict(t, v)
        elif typing.get_origin(t) is tuple:
            v = tuple(v)
        kw[f.name] = v
    unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown fields {sorted(unknown)}")
    return cls(**kw)


def load_gin(files=(), params=()) -> tuple[EnvConfig, PPOConfig]:
    """Parse gin files and `K=V` bindings, then build the configs; errors name the file and field.
    The bindings are cleared again afterwards, so a later plain `EnvConfig()` means the defaults."""
    gin.clear_config()
    try:
        return _build_from_gin(files, params)
    finally:
        gin.clear_config()


def _build_from_gin(files, params) -> tuple[EnvConfig, PPOConfig]:
    for f in files:
        p = pathlib.Path(f)
        if not p.is_file():
            raise ConfigError(f"{f}: gin file not found")
        try:
            gin.parse_config_file(str(p))
        except Exception as e:  # gin raises ValueError/KeyError/SyntaxError kinds
            raise ConfigError(f"{f}: {_gin_message(e)}") from None
    for b in params:
        try:
            gin.parse_config(b)
        except Exception as e:
            raise ConfigError(f"--gin_param {b!r}: {_gin_message(e)}") from None
    where = ", ".join(map(str, files)) or "defaults"
    try:
        return EnvConfig(), PPOConfig()
    except (ConfigError, TypeError) as e:  # gin appends "In call to configurable ..." lines
        raise ConfigError(f"{where}: {str(e).splitlines()[0]}") from None


def _gin_message(e: Exception) -> str:
    return " ".join(str(e).split())
