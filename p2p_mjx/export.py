"""`p2p-mjx export RUN_DIR --out policy.npz`: a run's actor as a standalone, versioned .npz.

The file holds everything the deploy side needs and nothing it must re-derive: actor layers, the
observation normalizer (Brax's running-statistics mean and std exactly as `normalize` uses them:
std already includes std_eps and the [1e-6, 1e6] clip, no value clipping), action scale/clip,
default pose, joint order, robot name, the actor observation layout (observations.ACTOR_LAYOUT,
frames newest first) with its scales, and the config (json + hash). Only numeric and unicode arrays,
so `np.load(..., allow_pickle=False)` reads it; written to a temp file and renamed into place.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import tempfile

import numpy as np

from p2p_mjx.policy_np import FORMAT_VERSION, NumpyPolicy


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", help="training run directory (with config.json and checkpoints/)")
    p.add_argument("--out", required=True, help="output .npz path (with --steps: a folder)")
    p.add_argument("--step", type=int, help="checkpoint update to export (default: the latest)")
    p.add_argument("--steps", type=int, nargs="+", metavar="U",
                   help="export each of these checkpoint updates, as OUT/policy_u<U>.npz (one process, one JAX start)")


def run(args) -> int:
    from p2p_mjx.errors import UserError
    if args.steps is None:
        print(f"wrote {export_policy(args.run_dir, args.out, step=args.step)}")
        return 0
    if args.step is not None:
        raise UserError("--step and --steps: give one")
    folder = pathlib.Path(args.out)
    if folder.suffix == ".npz" or folder.is_file():
        raise UserError(f"--out {folder}: with --steps, a folder for policy_u<U>.npz files")
    from p2p_mjx.checkpoint import Checkpointer, load_config
    load_config(args.run_dir)  # a missing run or config is named as for one export
    have = Checkpointer(args.run_dir, read_only=True).all_steps()
    missing = [u for u in args.steps if u not in have]
    if missing:  # refused before any file is written (each file itself is written atomically)
        raise UserError(f"{args.run_dir}: no checkpoint at update {missing} (have {have})")
    folder.mkdir(parents=True, exist_ok=True)
    for u in dict.fromkeys(args.steps):
        print(f"wrote {export_policy(args.run_dir, folder / f'policy_u{u}.npz', step=u)}")
    return 0


def policy_arrays(run_dir, step: int | None = None) -> dict:
    """The .npz contents for checkpoint `step` (default latest) of `run_dir`."""
    import jax

    from p2p_mjx import observations, ppo, robot
    from p2p_mjx.checkpoint import Checkpointer, load_config
    from p2p_mjx.cli import UserError
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import losses as ppo_losses

    env_cfg, ppo_cfg, d = load_config(run_dir)
    obs_size, action_size = d.get("observation_size"), d.get("action_size")
    if not obs_size or not action_size:
        raise UserError(f"{run_dir}/config.json: no observation_size/action_size (not written by train.py?)")
    # a template with the saved key paths of params and normalizer; nothing else is read
    nets = ppo.make_networks(obs_size, action_size, ppo_cfg)
    k = jax.random.PRNGKey(0)
    template = ppo.TrainState(
        params=ppo_losses.PPONetworkParams(policy=nets.policy_network.init(k), value=nets.value_network.init(k)),
        opt_state=None, normalizer=running_statistics.init_state(
            {key: np.zeros((n,), np.float32) for key, n in obs_size.items()}),
        env_state=None, ep_return=None, ep_length=None, key=None, update=None)
    template = jax.tree.map(jax.numpy.asarray, template)  # the dtypes training saw (float32 std_eps)
    # read-only: a writable manager may prune checkpoints beyond its max_to_keep
    ts, meta = Checkpointer(run_dir, read_only=True).restore(template, step=step, prefixes=(".params", ".normalizer"))

    p = ts.params.policy["params"]
    mlp = p["MLP_0"]
    layers = [mlp[f"hidden_{i}"] for i in range(len(mlp))] + ([p["Dense_0"]] if "Dense_0" in p else [])
    spec = robot.robot_spec()
    if len(spec.joint_names) != action_size:
        raise UserError(f"{run_dir}: the run acts on {action_size} joints, robot {robot.ROBOT_NAME} has "
                        f"{len(spec.joint_names)}")
    n_in = obs_size[ppo.POLICY_OBS]
    if ppo_cfg.normalize_observations:
        mean = np.asarray(ts.normalizer.mean[ppo.POLICY_OBS], np.float32)
        std = np.asarray(ts.normalizer.std[ppo.POLICY_OBS], np.float32)
    else:
        mean, std = np.zeros(n_in, np.float32), np.ones(n_in, np.float32)
    lay = observations.ACTOR_LAYOUT
    out = {
        "format_version": np.int64(FORMAT_VERSION),
        "robot_name": np.str_(robot.ROBOT_NAME),
        "joint_names": np.asarray(spec.joint_names, dtype=np.str_),
        "default_qpos": np.asarray(spec.default_qpos, np.float64),
        "kp": np.asarray(spec.kp, np.float64), "kd": np.asarray(spec.kd, np.float64),
        "action_scale": np.float64(env_cfg.action_scale),
        "action_clip": np.float64(env_cfg.action_clip),
        "pd_target_lowpass": np.float64(env_cfg.pd_target_lowpass),
        "policy_dt": np.float64(env_cfg.dt),
        "obs_mean": mean, "obs_std": std,
        "obs_clip": np.float64(ppo_cfg.obs_clip if ppo_cfg.normalize_observations else 0.0),
        "obs_frames": np.int64(observations.ACTOR_FRAMES),
        "obs_layout_names": np.asarray([n for n, _, _ in lay], dtype=np.str_),
        "obs_layout_sizes": np.asarray([s for _, s, _ in lay], np.int64),
        "obs_layout_scales": np.asarray([c for _, _, c in lay], np.float64),
        "command_obs_scale": np.asarray(env_cfg.commands.obs_scale, np.float64),
        "gait_period": np.float64(env_cfg.commands.gait_period),
        "num_layers": np.int64(len(layers)),
        "activation": np.str_("elu"),
        "distribution": np.str_(ppo.DISTRIBUTION),
        "config_hash": np.str_(d.get("config_hash", "")),
        "config_json": np.str_(json.dumps({"env": d["env"], "ppo": d["ppo"]}, sort_keys=True)),
        "checkpoint_update": np.int64(meta.get("update", -1)),
        "checkpoint_env_steps": np.int64(meta.get("env_steps", -1)),
    }
    if "std_logparam" in p:
        out["action_std"] = np.exp(np.asarray(p["std_logparam"]["log_value"], np.float64))
    for i, layer in enumerate(layers):
        out[f"w{i}"] = np.asarray(layer["kernel"], np.float32)
        out[f"b{i}"] = np.asarray(layer["bias"], np.float32)
    return out


def export_policy(run_dir, out_path, step: int | None = None) -> pathlib.Path:
    """Write run_dir's actor to out_path atomically; the file is validated by loading it first."""
    return write_policy(policy_arrays(run_dir, step), out_path, source=f"export of {run_dir}")


def write_policy(arrays: dict, out_path, source: str) -> pathlib.Path:
    """Validate `arrays` as the loader would (errors name `source`), then write them to out_path
    atomically (a temp file beside it, fsynced, renamed into place)."""
    NumpyPolicy(arrays, source=source)  # refuse to write what the loader would refuse
    out = pathlib.Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, out)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise
    return out
