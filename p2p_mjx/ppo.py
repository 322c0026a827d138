"""Asymmetric-actor-critic PPO, one jitted update, built from Brax's PPO parts.

Brax 0.14's `ppo.train` cannot run on JAX 0.11 (it calls the removed `jax.device_put_replicated`) and
its checkpoints drop the optimizer state, so the loop is ours; the pieces are Brax's:
`ppo.networks.make_ppo_networks` (policy on obs["state"], value on obs["privileged_state"]),
`ppo.losses.compute_ppo_loss` (GAE, clipped surrogate, clipped value loss, entropy, KL metric) and
`acme.running_statistics` (the observation normalizer, shared by both networks, one entry per key).

One update, top to bottom (`make_train_step`):
  1. rollout: `lax.scan` over unroll_length of (sample action -> env.step -> env.auto_reset);
  2. normalizer update with every observation of the rollout (both keys);
  3. num_epochs x num_minibatches SGD steps (`lax.scan`), minibatches are random sets of whole
     env trajectories (Brax's layout); before each step the learning rate is adapted to the measured
     KL (RSL-RL's rule), the gradient is clipped to max_grad_norm and Adam applies it.

Action distribution. Brax's default `tanh_normal` makes the std a state-dependent softplus output,
so its initial value cannot be set, and squashes actions to [-1, 1] (0.25 rad with action_scale
0.25). We use Brax's `normal` distribution with a state-independent learned std stored as log-std
(`noise_std_type="log"`, std = exp(param) > 0 always), initialised to exactly
PPOConfig.init_action_std — RSL-RL's Gaussian policy, which the reference trains; the env clips
actions at EnvConfig.action_clip. The deterministic action is the mean (Brax's `mode`; identity
post-processing for `normal`).

Data parallelism. `jax.shard_map` over a 1-D mesh of all devices (axis "d"; all processes' devices in
a multi-process run, distributed.py): each device steps
num_envs / D robots, minibatches are formed from its own robots (num_envs / (D * num_minibatches)
trajectories each), gradients, the KL that drives the learning rate, the normalizer statistics and
all metrics are averaged over devices, so every replica of the parameters stays identical and the
global minibatch is num_envs * unroll_length / num_minibatches samples whatever D is. (Per-device
shuffling and per-device advantage normalisation make D devices a different random draw of the
same algorithm, not a bitwise copy of the 1-device run.)

Reward weights are an argument of the step, never a closure constant: new weights don't recompile,
and a stack of weight pytrees can be vmapped later.
"""
from __future__ import annotations

import dataclasses
import functools
import weakref
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from brax.training import types
from brax.training.acme import running_statistics
from brax.training.agents.ppo import losses as ppo_losses
from brax.training.agents.ppo import networks as ppo_networks
from flax import linen
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from p2p_mjx.config import ConfigError, PPOConfig

AXIS = "d"
POLICY_OBS, VALUE_OBS = "state", "privileged_state"
DISTRIBUTION = "normal"  # see the module docstring; export.py writes it into the .npz
# Floor of the normalizer's std (Brax's default 1e-6). An observation entry that was constant so far
# (history frames still zero-filled during the first short unrolls, a flag never set yet) would get
# std 1e-6 and blow up to ~1e5 once it moves, sending the KL to ~1e5 and the learning rate to min_lr.
# 1e-2 is RSL-RL's normalizer epsilon. The exported std includes the floor, so export stays exact.
NORM_STD_MIN = 1e-2


# Jitted functions per env object: a resumed or repeated run in the same process (tests, notebooks)
# reuses them instead of re-tracing MJX (tens of seconds on CPU).
_JIT_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _cached(env, key, factory):
    per_env = _JIT_CACHE.setdefault(env, {})
    if key not in per_env:
        per_env[key] = factory()
    return per_env[key]


@flax.struct.dataclass
class TrainState:
    params: ppo_losses.PPONetworkParams  # replicated
    opt_state: Any  # optax.inject_hyperparams state: holds the adaptive learning rate
    normalizer: running_statistics.RunningStatisticsState  # replicated
    env_state: Any  # sharded over robots
    ep_return: jax.Array  # (num_envs,) running return of the current episode, sharded
    ep_length: jax.Array  # (num_envs,)
    key: jax.Array  # replicated raw uint32 key; devices fold in their index
    update: jax.Array  # int32: number of updates done


def make_networks(observation_size, action_size: int, cfg: PPOConfig) -> ppo_networks.PPONetworks:
    pre = (functools.partial(running_statistics.normalize, max_abs_value=cfg.obs_clip or None)
           if cfg.normalize_observations else types.identity_observation_preprocessor)
    return ppo_networks.make_ppo_networks(
        observation_size, action_size, preprocess_observations_fn=pre,
        policy_hidden_layer_sizes=tuple(cfg.policy_hidden), value_hidden_layer_sizes=tuple(cfg.value_hidden),
        activation=linen.elu, policy_obs_key=POLICY_OBS, value_obs_key=VALUE_OBS,
        distribution_type=DISTRIBUTION, noise_std_type="log", init_noise_std=cfg.init_action_std)


def make_optimizer(cfg: PPOConfig) -> optax.GradientTransformation:
    # inject_hyperparams keeps the learning rate in the optimizer state: it is data (adapted inside the
    # jitted step, checkpointed, restored on resume), not a compile-time constant.
    return optax.inject_hyperparams(
        lambda learning_rate: optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                                          optax.adam(learning_rate)))(learning_rate=cfg.learning_rate)


def adapt_learning_rate(lr, kl, cfg: PPOConfig):
    """RSL-RL's adaptive-KL schedule: /1.5 above 2x the target KL, x1.5 below half of it."""
    if cfg.desired_kl <= 0:
        return lr
    lr = jnp.where(kl > 2.0 * cfg.desired_kl, lr / 1.5, jnp.where(kl < 0.5 * cfg.desired_kl, lr * 1.5, lr))
    return jnp.clip(lr, cfg.min_lr, cfg.max_lr)


def make_mesh(devices=None) -> Mesh:
    """1-D mesh over `devices`, default all devices of all processes (`jax.devices()`: the local ones
    in a single-process run; every process's after `jax.distributed.initialize`, see distributed.py)."""
    return Mesh(np.asarray(devices if devices is not None else jax.devices()), (AXIS,))


def check_batch(cfg: PPOConfig, num_devices: int) -> int:
    """Robots per device; minibatches are whole trajectories, so they must split each device's share."""
    if cfg.num_envs % num_devices or (cfg.num_envs // num_devices) % cfg.num_minibatches:
        raise ConfigError(f"PPOConfig.num_envs={cfg.num_envs}: must be a multiple of devices ({num_devices}) "
                          f"x num_minibatches ({cfg.num_minibatches})")
    return cfg.num_envs // num_devices


def _specs(sharded):
    """TrainState-shaped PartitionSpec prefix: robots split over devices, everything else replicated."""
    r = P(AXIS) if sharded else P()
    return TrainState(params=P(), opt_state=P(), normalizer=P(), env_state=r, ep_return=r, ep_length=r,
                      key=P(), update=P())


def state_shardings(mesh: Mesh, ts: TrainState):
    """NamedSharding pytree matching `ts` (used for device_put after init or checkpoint restore)."""
    spec = _specs(True)
    return jax.tree.map(lambda s, sub: jax.tree.map(lambda _: NamedSharding(mesh, s), sub),
                        spec, ts, is_leaf=lambda x: isinstance(x, P))


def scale_policy_output(policy_params, scale: float):
    """Brax's policy MLP for a state-independent std: hidden layers under "MLP_0", the mean-action layer
    "Dense_0", the log std "std_logparam". The mean layer's kernel is multiplied by `scale`."""
    if scale == 1.0:
        return policy_params
    p = policy_params["params"]
    if "Dense_0" not in p or "kernel" not in p["Dense_0"]:
        raise ValueError(f"policy params: no output layer Dense_0 to scale (layers: {sorted(p)})")
    out = {**p["Dense_0"], "kernel": p["Dense_0"]["kernel"] * scale}
    return {**policy_params, "params": {**p, "Dense_0": out}}


def init_train_state(env, cfg: PPOConfig, mesh: Mesh, key=None) -> TrainState:
    """Fresh networks, optimizer and normalizer; num_envs robots reset and spread over the mesh."""
    check_batch(cfg, mesh.size)
    key = jax.random.PRNGKey(cfg.seed) if key is None else key
    key, k_pol, k_val, k_env = jax.random.split(key, 4)
    nets = make_networks(env.observation_size, env.action_size, cfg)
    params = ppo_losses.PPONetworkParams(
        policy=scale_policy_output(nets.policy_network.init(k_pol), cfg.policy_init_scale),
        value=nets.value_network.init(k_val))
    normalizer = running_statistics.init_state(
        {k: jnp.zeros((n,), jnp.float32) for k, n in env.observation_size.items()})
    robots = NamedSharding(mesh, P(AXIS))

    def reset_all(keys):  # each device resets only its own robots; two distinct zero buffers (donated)
        s = jax.vmap(env.reset)(keys)
        if cfg.random_episode_start:
            s = jax.vmap(env.random_episode_start)(s, jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys))
        return s, jnp.zeros(keys.shape[0]), jnp.zeros(keys.shape[0])

    reset = _cached(env, ("reset", mesh, cfg.random_episode_start), lambda: jax.jit(reset_all, out_shardings=robots))
    # host keys: the same input on every process of a multi-process run (the jit's replicated input)
    env_state, ep_return, ep_length = reset(np.asarray(jax.random.split(k_env, cfg.num_envs)))
    ts = TrainState(params=params, opt_state=make_optimizer(cfg).init(params), normalizer=normalizer,
                    env_state=env_state, ep_return=ep_return, ep_length=ep_length, key=key,
                    update=jnp.int32(0))
    return place(ts, mesh)


def place(ts: TrainState, mesh: Mesh) -> TrainState:
    """Put a (fresh or restored, numpy or jax) state on the mesh with strong dtypes, so the step's
    input signature equals its output's and the step compiles once.

    Multi-process: arrays already global (sharded over all processes' devices) are resharded by
    `device_put` if needed; host / process-local values -- which every process holds in full and
    identical (same seed, or the same checkpoint read by every process) -- become global arrays
    with `jax.make_array_from_callback`, each process filling only its own devices' shards."""
    if jax.process_count() == 1:
        ts = jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.asarray(x).dtype), ts)
        return jax.device_put(ts, state_shardings(mesh, ts))

    def put(x, sharding):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return x if x.sharding == sharding else jax.device_put(x, sharding)
        host = np.asarray(jnp.asarray(x))  # canonical (x64-off) strong dtype, values on host
        return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])

    return jax.tree.map(put, ts, state_shardings(mesh, ts))


def event_means(m: dict, axis_name=None) -> dict:
    """The env's move-end metrics as means over events, not steps: "move_end/count" is 1 on the step
    that ends a moving period, "move_end/position|heading" the error there and "move_end/distance" the
    commanded distance (else 0). Returns the number of moves that ended (over all robots and steps of
    the rollout), the mean error and distance over them (NaN when none ended), and "move_end/progress"
    = 1 - sum(error) / sum(distance): the share of the commanded distance covered (0 for a robot that
    stands still; unlike the mean error it does not favour the short moves that end in short
    episodes; a pure turn adds its drift to the error and nothing to the distance). The same for every
    other event the env counts as "<event>/count" (P2PEnv's "stop_end/...": the moves a standing period
    follows). `axis_name`: also sum over the devices of that shard_map axis."""
    total = (lambda x: jax.lax.psum(jnp.sum(x), axis_name)) if axis_name else jnp.sum
    out = {}
    for ev in sorted(k[:-len("/count")] for k in m if k.endswith("/count")):
        n = total(m[f"{ev}/count"])
        out[f"{ev}/count"] = n
        for k in (f"{ev}/position", f"{ev}/heading", f"{ev}/distance"):
            if k in m:
                out[k] = jnp.where(n > 0, total(m[k]) / jnp.maximum(n, 1.0), jnp.nan)
        if f"{ev}/distance" in m:  # share of the commanded distance covered: 1 = on target, 0 = stood still
            d = total(m[f"{ev}/distance"])
            out[f"{ev}/progress"] = jnp.where(d > 0, 1.0 - total(m[f"{ev}/position"]) / jnp.maximum(d, 1e-9), jnp.nan)
    return out


def make_rollout(env, nets, unroll_length: int):
    """`rollout(params, normalizer, (env_state, ep_return, ep_length), key, weights)` -> (carry, (Transition,
    stats)), each leaf (unroll_length, n, ...): the sampled policy acts on the vmapped env, which resets
    robots that are done. A transition's discount is 1 - done and its `truncation` the env's time-out flag,
    from which Brax's loss bootstraps time-outs but not falls."""
    dist = nets.parametric_action_distribution
    v_step = jax.vmap(env.step, in_axes=(0, 0, None))
    v_reset = jax.vmap(env.auto_reset)

    def rollout(params, normalizer, carry, key, weights):
        def one_step(c, k):
            s, ep_ret, ep_len = c
            obs = s.obs
            logits = nets.policy_network.apply(normalizer, params.policy, obs)
            raw = dist.sample_no_postprocessing(logits, k)
            value = nets.value_network.apply(normalizer, params.value, obs)
            s = v_step(s, dist.postprocess(raw), weights)
            ep_ret, ep_len = ep_ret + s.reward, ep_len + 1
            done = s.done
            tr = types.Transition(
                observation=obs, action=raw, reward=s.reward, discount=1.0 - done, next_observation=(),
                extras={"policy_extras": {"log_prob": dist.log_prob(logits, raw), "raw_action": raw,
                                          "distribution_params": logits, "value": value},
                        "state_extras": {"truncation": s.info["truncation"]}})
            stats = {"metrics": s.metrics, "reward": s.reward,
                     "episodes": done, "ep_return": done * ep_ret, "ep_length": done * ep_len}
            s = v_reset(s)
            return (s, ep_ret * (1 - done), ep_len * (1 - done)), (tr, stats)

        return jax.lax.scan(one_step, carry, jax.random.split(key, unroll_length))

    return rollout


def make_train_step(env, cfg: PPOConfig, mesh: Mesh):
    """Returns `step(ts, weights) -> (ts, metrics)`, jitted, ts donated; metrics are replicated scalars."""
    # fields that don't enter the step: runs differing only in them share one compilation
    step_cfg = dataclasses.replace(cfg, num_updates=0, seed=0, checkpoint_every=1, log_every=1)
    return _cached(env, ("step", step_cfg, mesh), lambda: _make_train_step(env, step_cfg, mesh))


def _make_train_step(env, cfg: PPOConfig, mesh: Mesh):
    n_local = check_batch(cfg, mesh.size)
    nets = make_networks(env.observation_size, env.action_size, cfg)
    optimizer = make_optimizer(cfg)
    pmean = functools.partial(jax.lax.pmean, axis_name=AXIS)
    loss_fn = functools.partial(
        ppo_losses.compute_ppo_loss, ppo_network=nets, entropy_cost=cfg.entropy_coef, discounting=cfg.gamma,
        gae_lambda=cfg.gae_lambda, clipping_epsilon=cfg.clip_eps, normalize_advantage=True,
        # Brax's value loss is 0.5 * vf_coefficient * mean(max(err^2, clipped^2)); RSL-RL's (the reference)
        # has no 0.5, so 2x keeps PPOConfig.value_coef meaning what REFERENCE.md §9 means.
        vf_coefficient=2.0 * cfg.value_coef, clipping_epsilon_value=cfg.clip_eps)

    rollout = make_rollout(env, nets, cfg.unroll_length)

    def sgd_step(carry, xs):
        params, opt_state, normalizer = carry
        mb, key = xs
        (_, m), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, normalizer, mb, key)
        grads, m = pmean(grads), pmean(m)
        # The KL was measured with the pre-step parameters against the rollout policy (RSL-RL order):
        # adapt the rate first, then take the step with it.
        lr = adapt_learning_rate(opt_state.hyperparams["learning_rate"], m["kl_mean"], cfg)
        opt_state = opt_state._replace(hyperparams={**opt_state.hyperparams, "learning_rate": lr})
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state, normalizer), m

    def local_step(ts: TrainState, weights):
        key, k_roll, k_sgd = jax.random.split(ts.key, 3)
        k_roll = jax.random.fold_in(k_roll, jax.lax.axis_index(AXIS))  # each device its own robots' noise
        k_sgd = jax.random.fold_in(k_sgd, jax.lax.axis_index(AXIS))
        (env_state, ep_ret, ep_len), (data, stats) = rollout(
            ts.params, ts.normalizer, (ts.env_state, ts.ep_return, ts.ep_length), k_roll, weights)
        # (T, n) -> (n, T): Brax's loss takes whole trajectories with the batch axis first. It only reads
        # next_observation[-1] (the bootstrap value), so we keep that one step, shaped (n, 1, dim).
        data = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), data)
        data = data._replace(next_observation=jax.tree.map(lambda x: x[:, None], env_state.obs))

        normalizer = ts.normalizer
        if cfg.normalize_observations:
            normalizer = running_statistics.update(normalizer, data.observation, std_min_value=NORM_STD_MIN,
                                                    pmap_axis_name=AXIS)

        def epoch(carry, k):
            k_perm, k_mb = jax.random.split(k)
            perm = jax.random.permutation(k_perm, n_local)
            mbs = jax.tree.map(lambda x: x[perm].reshape(cfg.num_minibatches, -1, *x.shape[1:]), data)
            return jax.lax.scan(sgd_step, carry, (mbs, jax.random.split(k_mb, cfg.num_minibatches)))

        (params, opt_state, _), loss_m = jax.lax.scan(
            epoch, (ts.params, ts.opt_state, normalizer), jax.random.split(k_sgd, cfg.num_epochs))

        metrics = {f"loss/{k}": v.mean() for k, v in loss_m.items()}
        metrics["loss/kl_last"] = loss_m["kl_mean"][-1, -1]
        metrics.update({k: pmean(v.mean()) for k, v in stats["metrics"].items()})
        metrics.update(event_means(stats["metrics"], AXIS))
        metrics["reward/total"] = pmean(stats["reward"].mean())  # per policy step
        n_ep = jax.lax.psum(stats["episodes"].sum(), AXIS)
        metrics["episode/count"] = n_ep
        metrics["episode/return"] = jax.lax.psum(stats["ep_return"].sum(), AXIS) / jnp.maximum(n_ep, 1)
        metrics["episode/length"] = jax.lax.psum(stats["ep_length"].sum(), AXIS) / jnp.maximum(n_ep, 1)
        metrics["lr"] = opt_state.hyperparams["learning_rate"]
        leaves = jax.tree.leaves(params) + [metrics["loss/total_loss"]]
        metrics["finite"] = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])).astype(jnp.float32)
        ts = ts.replace(params=params, opt_state=opt_state, normalizer=normalizer, env_state=env_state,
                        ep_return=ep_ret, ep_length=ep_len, key=key, update=ts.update + 1)
        return ts, metrics

    # check_vma=False: MJX's solver is not written for shard_map's replication typing (its lax.cond
    # branches differ in varying-ness). It also means gradients of the replicated params are the
    # local ones (no implicit psum), so the explicit pmean above is the whole cross-device reduction;
    # every P() output is replicated by construction (pmean/psum'd or computed from replicated inputs).
    step = jax.shard_map(local_step, mesh=mesh, in_specs=(_specs(True), P()), out_specs=(_specs(True), P()),
                         check_vma=False)
    return jax.jit(step, donate_argnums=0)


def make_episode_returns(env, cfg: PPOConfig, num_robots: int, max_steps: int):
    """`returns(params, normalizer, key, weights) -> (num_robots,)`: robots reset from `key`, each runs one
    episode of at most `max_steps` policy steps with the sampled policy (as in training), summing its
    reward up to and including its first done. The same key gives the same resets and action noise, so
    two policies compared on one key differ only by what they learned (common random numbers)."""
    nets = make_networks(env.observation_size, env.action_size, cfg)
    dist = nets.parametric_action_distribution
    v_step = jax.vmap(env.step, in_axes=(0, 0, None))

    def returns(params, normalizer, key, weights):
        k_reset, k_act = jax.random.split(key)
        s = jax.vmap(env.reset)(jax.random.split(k_reset, num_robots))

        def one_step(c, k):
            s, ret, alive = c
            a = dist.sample(nets.policy_network.apply(normalizer, params.policy, s.obs), k)
            s = v_step(s, a, weights)
            return (s, ret + alive * s.reward, alive * (1.0 - s.done)), None

        init = (s, jnp.zeros(num_robots), jnp.ones(num_robots))
        # step t's noise is fold_in(k_act, t): the same for every max_steps, so a longer rollout only adds steps
        keys = jax.vmap(lambda t: jax.random.fold_in(k_act, t))(jnp.arange(max_steps))
        (_, ret, _), _ = jax.lax.scan(one_step, init, keys)
        return ret

    jitted = jax.jit(returns)

    def call(params, normalizer, key, weights):
        # a training state's arrays carry the mesh's sharding and host copies do not; jit keys its cache on
        # sharding, so taking both as host arrays compiles the MJX rollout once, not once per kind (~1 min)
        params, normalizer = jax.tree.map(np.asarray, (params, normalizer))
        return jitted(params, normalizer, key, weights)

    call.jitted = jitted
    return call


def make_deterministic_policy(env_or_sizes, cfg: PPOConfig):
    """`act(params_policy, normalizer, obs_state_batch) -> action`: the mean action, as Brax's mode."""
    obs_size, action_size = env_or_sizes
    nets = make_networks(obs_size, action_size, cfg)

    def act(policy_params, normalizer, obs_state):
        logits = nets.policy_network.apply(normalizer, policy_params, {POLICY_OBS: obs_state})
        return nets.parametric_action_distribution.mode(logits)

    return jax.jit(act)
