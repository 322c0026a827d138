"""Training driver: configs -> env -> jitted PPO updates -> checkpoints, logs and progress.

`train(...)` is the library entry (the CLI, tests and notebooks call it). A run directory holds
everything needed to continue it bit for bit (`resume=True`): the resolved config, the last two
checkpoints (params, optimizer state incl. the adaptive learning rate, normalizer, env states, PRNG
key, update counter) and the logs. Time-limited jobs use `max_minutes`: the run stops after the update
that crosses the limit and checkpoints. A NaN/inf in the loss or the parameters stops the run before
anything is written, so the last checkpoint on disk stays the last good state.

Multi-process runs (`p2p-mjx train --distributed`, distributed.py) call the same `train(...)` in
every process: robots are sharded over all processes' devices, everything else is replicated, and
only process 0 writes files (config, checkpoints, metrics.csv, TensorBoard, progress bar).
Checkpoints gather the sharded env states to host on every process (a collective) and process 0
saves them; on resume every process reads the checkpoint (the run directory must be readable by
all processes).
"""
from __future__ import annotations

import csv
import dataclasses
import functools
import math
import os
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from p2p_mjx import distributed, ppo
from p2p_mjx.checkpoint import Checkpointer, load_config, save_config
from p2p_mjx.cli import UserError
from p2p_mjx.config import EnvConfig, PPOConfig, config_hash

METRICS_CSV = "metrics.csv"
# what the progress bar shows (when the env reports it)
_BAR = {"reward/total": "rew", "episode/return": "ep_ret", "err/position": "e_pos", "err/heading": "e_yaw",
        "err/position_track": "e_pos", "err/heading_track": "e_yaw", "move_end/position": "e_end",
        "stop_end/position": "e_stop", "move_end/progress": "prog", "lr": "lr"}


class TrainingDiverged(UserError):
    """NaN/inf in the loss or the parameters; the run stopped without writing the bad state."""


@dataclasses.dataclass
class TrainResult:
    run_dir: pathlib.Path
    update: int
    env_steps: int
    stopped: str  # "done" | "time"
    history: list[dict]  # one row per logged update (the rows of metrics.csv written by this call)
    state: ppo.TrainState | None = None


@functools.lru_cache(maxsize=2)  # one env object per config: its jitted functions are cached on it
def make_env(env_cfg: EnvConfig):
    from p2p_mjx.env import P2PEnv  # heavy (MJX model); imported only when a real run starts
    return P2PEnv(env_cfg)


def _weights(env):
    # strong float32 leaves: python floats would be weak-typed and change the step's signature
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), env.default_weights())


class _Logs:
    """metrics.csv (one row per logged update) + TensorBoard scalars against env steps."""

    def __init__(self, run_dir: pathlib.Path, start_update: int, start_env_steps: int, tensorboard: bool):
        self.path = run_dir / METRICS_CSV
        self.fields = None
        if self.path.exists():  # resume: drop rows past the checkpoint (written after it, then lost)
            rows = self._read()
            if rows:
                self.fields = list(rows[0].keys())
            self._rewrite([r for r in rows if int(r["update"]) <= start_update])
        self.tb = None
        if tensorboard:
            try:
                from tensorboardX import SummaryWriter
                self.tb = SummaryWriter(str(run_dir / "tb"), purge_step=start_env_steps or None)
            except ImportError:
                pass

    def _read(self) -> list[dict]:
        with self.path.open() as f:
            return list(csv.DictReader(f))

    def _rewrite(self, rows: list[dict]) -> None:
        """Replace the file by self.fields' header and `rows`, atomically (a crash keeps the old file)."""
        tmp = self.path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            if self.fields:
                w = csv.DictWriter(f, self.fields)
                w.writeheader()
                w.writerows(rows)
        os.replace(tmp, self.path)

    def write(self, row: dict) -> None:
        new = self.fields is None
        if new:
            self.fields = ["update", "env_steps", "wall_s"] + sorted(k for k in row if k not in
                                                                     ("update", "env_steps", "wall_s"))
        elif any(k not in self.fields for k in row):  # a resumed run logs a column its old rows lack:
            rows = self._read()                         # widen the header, old rows get empty cells
            self.fields = self.fields + sorted(k for k in row if k not in self.fields)
            self._rewrite(rows)
        with self.path.open("a", newline="") as f:
            w = csv.DictWriter(f, self.fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)
        if self.tb is not None:
            for k, v in row.items():
                if k not in ("update", "env_steps") and math.isfinite(v):
                    self.tb.add_scalar(k, v, row["env_steps"])

    def close(self):
        if self.tb is not None:
            self.tb.close()


def train(run_dir, env_cfg: EnvConfig | None = None, ppo_cfg: PPOConfig | None = None, *,
          resume: bool = False, init_from=None, max_minutes: float | None = None,
          num_updates: int | None = None, env=None, weights=None, progress: bool = True,
          tensorboard: bool = True, return_state: bool = False, keep_checkpoints: int = 2) -> TrainResult:
    """Train (or continue) the run in `run_dir`; returns where it stopped and the logged rows.

    resume: continue from run_dir's last checkpoint with run_dir's saved config (env_cfg/ppo_cfg
      must then be None). init_from: a finished run whose params, normalizer and Adam moments start
      this one (this run's config and learning rate, a fresh update counter). num_updates: total
      updates to reach (default PPOConfig.num_updates).
    env / weights: inject an env with P2PEnv's contract (tests) and reward weights (default: the env's).
    keep_checkpoints: how many of the newest checkpoints stay on disk (0: every one, e.g. to export
      several points of one job's stretch of training for a weight average); not part of the config.
    """
    if keep_checkpoints < 0:
        raise UserError(f"--keep_checkpoints: expected N >= 0 (0 keeps every checkpoint), got {keep_checkpoints}")
    run_dir = pathlib.Path(run_dir)
    ckpt_root = run_dir / "checkpoints"
    writer = distributed.is_writer()  # process 0 (always, in a single-process run)
    if resume:
        if env_cfg is not None or ppo_cfg is not None:
            raise UserError("--resume continues with the run's saved config; drop --gin/--gin_param")
        if not run_dir.is_dir():
            raise UserError(f"{run_dir}: run directory not found (nothing to resume)")
        env_cfg, ppo_cfg, _ = load_config(run_dir)
    else:
        env_cfg, ppo_cfg = env_cfg or EnvConfig(), ppo_cfg or PPOConfig()
        if ckpt_root.is_dir() and any(ckpt_root.iterdir()):
            raise UserError(f"{run_dir}: already holds checkpoints; pass --resume to continue it or use a new --run_dir")
        if writer:
            run_dir.mkdir(parents=True, exist_ok=True)
    target = int(num_updates if num_updates is not None else ppo_cfg.num_updates)
    env = env if env is not None else make_env(env_cfg)
    weights = _weights(env) if weights is None else weights
    mesh = ppo.make_mesh()
    ppo.check_batch(ppo_cfg, mesh.size)
    steps_per_update = ppo_cfg.num_envs * ppo_cfg.unroll_length

    ts = ppo.init_train_state(env, ppo_cfg, mesh)
    # the other processes of a multi-process run never write; they read the checkpoint to resume
    ckpt = Checkpointer(run_dir, max_to_keep=keep_checkpoints or None) if writer else (Checkpointer(run_dir, read_only=True) if resume else None)
    wall0 = 0.0
    if resume:
        if ckpt.latest_step() is None:
            raise UserError(f"{run_dir}: no checkpoint to resume from")
        _, meta = ckpt.read_meta()
        whole = meta.get("env_state", True)
        ts, meta = ckpt.restore(ts, prefixes=("",) if whole else (".params", ".opt_state", ".normalizer", ".key", ".update"))
        ts = ppo.place(ts, mesh)
        wall0 = float(meta.get("wall_s", 0.0))
    else:
        if writer:
            save_config(run_dir, env_cfg, ppo_cfg, observation_size=dict(env.observation_size),
                        action_size=int(env.action_size), init_from=str(init_from) if init_from else None)
        if init_from is not None:
            ts = _init_from(ts, pathlib.Path(init_from), env, ppo_cfg, mesh)
    update = int(ts.update)

    step_fn = ppo.make_train_step(env, ppo_cfg, mesh)
    logs = _Logs(run_dir, update, update * steps_per_update, tensorboard) if writer else None
    bar = None
    if progress and writer:
        from tqdm.auto import tqdm
        bar = tqdm(total=target, initial=update, unit="upd", dynamic_ncols=True)
    t_start = time.monotonic()
    deadline = t_start + 60.0 * max_minutes if max_minutes else math.inf
    history, stopped = [], "done"
    t_last, u_last = None, update  # steps/s measured after the first (compiling) update
    check_deadline = bool(max_minutes)

    def save(u):
        tree = ts if ppo_cfg.checkpoint_env_state else ts.replace(env_state=None, ep_return=None, ep_length=None)
        # every process: the sharded env states are gathered across processes (a collective)
        tree = distributed.to_host(tree)
        if not writer:
            return
        ckpt.save(u, tree, {"env_state": ppo_cfg.checkpoint_env_state, "update": u, "env_steps": u * steps_per_update, "config_hash": config_hash(env_cfg, ppo_cfg),
                          "wall_s": wall0 + time.monotonic() - t_start})

    try:
        while update < target:
            ts, m = step_fn(ts, weights)
            m = jax.device_get(m)
            update += 1
            if not m["finite"] > 0:  # replicated: every process stops at the same update
                last = ckpt.latest_step() if ckpt is not None else None
                where = f"last good checkpoint: {ckpt.dir / str(last)}" if last is not None else "no checkpoint written"
                raise TrainingDiverged(
                    f"NaN/inf in the loss or parameters at update {update} of {run_dir}; stopped without saving "
                    f"it ({where}). Lower PPOConfig.learning_rate/max_lr or check the reward weights.")
            now = time.monotonic()
            if t_last is None:
                t_last, u_last, sps = now, update, float("nan")
            else:
                sps = (update - u_last) * steps_per_update / max(now - t_last, 1e-9)
            # one decision for all processes (process 0's clock), else one would stop and the rest hang
            timed_out = distributed.agree(now >= deadline) if check_deadline else False
            if update % ppo_cfg.log_every == 0 or update == target or timed_out or update == 1:
                row = {"update": update, "env_steps": update * steps_per_update,
                       "wall_s": round(wall0 + now - t_start, 3), "env_steps_per_s": sps,
                       **{k: float(v) for k, v in m.items() if k != "finite"}}
                if logs is not None:
                    logs.write(row)
                history.append(row)
                if bar is not None:
                    bar.set_postfix({"sps": f"{sps:.3g}", **{n: f"{row[k]:.3g}" for k, n in _BAR.items() if k in row}},
                                    refresh=False)
            if bar is not None:
                bar.update(1)
            if update % ppo_cfg.checkpoint_every == 0 or update == target or timed_out:
                save(update)
            if timed_out and update < target:
                stopped = "time"
                break
    finally:
        if bar is not None:
            bar.close()
        if logs is not None:
            logs.close()
    return TrainResult(run_dir, update, update * steps_per_update, stopped, history, ts if return_state else None)


def _init_from(ts: ppo.TrainState, src: pathlib.Path, env, ppo_cfg: PPOConfig, mesh) -> ppo.TrainState:
    """Params, normalizer and Adam moments of run `src` (e.g. stage 1), with this config's learning
    rate; env states, the update counter and key stay fresh (Adam's own step count comes along with
    its moments, for its bias correction). The moments come along (as RSL-RL's resume loads
    the optimizer) because a fresh Adam's first steps move every weight by the full rate whatever the
    gradient: from a trained policy that first update had a KL of 12.5 and the reward per step fell
    from 0.27 to 0.15 (docs/BENCHMARKS.md, "Starting from a trained run")."""
    if not src.is_dir():
        raise UserError(f"--init_from {src}: run directory not found")
    _, src_ppo, d = load_config(src)
    if tuple(src_ppo.policy_hidden) != tuple(ppo_cfg.policy_hidden) or \
            tuple(src_ppo.value_hidden) != tuple(ppo_cfg.value_hidden):
        raise UserError(f"--init_from {src}: network sizes {src_ppo.policy_hidden}/{src_ppo.value_hidden} differ "
                        f"from this config's {ppo_cfg.policy_hidden}/{ppo_cfg.value_hidden}")
    if d.get("observation_size") not in (None, dict(env.observation_size)):
        raise UserError(f"--init_from {src}: observation sizes {d['observation_size']} differ from the env's "
                        f"{dict(env.observation_size)}")
    restored, _ = Checkpointer(src, read_only=True).restore(ts, prefixes=(".params", ".normalizer", ".opt_state"))
    opt = restored.opt_state
    lr_dtype = np.asarray(opt.hyperparams["learning_rate"]).dtype
    hp = dict(opt.hyperparams, learning_rate=np.asarray(ppo_cfg.learning_rate, lr_dtype))
    ts = ts.replace(params=jax.tree.map(np.asarray, restored.params), normalizer=restored.normalizer,
                    opt_state=opt._replace(hyperparams=hp))
    return ppo.place(ts, mesh)
