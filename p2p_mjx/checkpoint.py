"""Orbax checkpoints of a whole training state, plus the run's resolved config (config.json).

Layout of a run directory:
    config.json              resolved EnvConfig + PPOConfig (+ hash, observation/action sizes)
    checkpoints/<update>/    orbax: "state" (every array of the TrainState) and "meta" (json)
    metrics.csv, tb/         written by train.py

A checkpoint stores the TrainState as a flat {index: array} dict and, in "meta", the key path of each
array (`jax.tree_util.keystr`). Restoring matches arrays to a template by key path, so a caller can
restore the whole state (resume) or only some subtrees (params, normalizer and optimizer for
--init_from; params + normalizer for export) without rebuilding the other run's env states. Orbax writes into a temporary directory and
renames it when complete, so an interrupted save never replaces the previous good checkpoint; we
write synchronously (a save is small next to an update) and keep the last two.
"""
from __future__ import annotations

import json
import logging
import math
import pathlib

import jax
import numpy as np

from p2p_mjx.cli import UserError
from p2p_mjx.config import EnvConfig, PPOConfig, config_hash, from_dict, to_dict
from p2p_mjx.fileio import write_text_atomic

CONFIG_FILE = "config.json"
CKPT_DIR = "checkpoints"
logging.getLogger("absl").setLevel(logging.WARNING)  # orbax logs every file it writes


def _ocp():
    import orbax.checkpoint as ocp  # slow import; only where checkpoints are touched
    return ocp


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _to_numpy(x) -> np.ndarray:
    # typed PRNG keys (jax.random.key) are stored as their raw uint32 data
    return np.asarray(jax.device_get(jax.random.key_data(x) if _is_key(x) else x))


def _shape_dtype(x) -> tuple[tuple, np.dtype]:
    """What `_to_numpy(x)` would give, without fetching: a template leaf may be a global array
    sharded across processes (multi-process resume), whose values this process cannot read."""
    if _is_key(x):
        x = jax.eval_shape(jax.random.key_data, x)
    if not hasattr(x, "shape"):
        x = np.asarray(x)
    return tuple(x.shape), np.dtype(x.dtype)


def save_config(run_dir, env_cfg: EnvConfig, ppo_cfg: PPOConfig, **extra) -> None:
    d = {"env": to_dict(env_cfg), "ppo": to_dict(ppo_cfg), "config_hash": config_hash(env_cfg, ppo_cfg), **extra}
    p = pathlib.Path(run_dir) / CONFIG_FILE
    write_text_atomic(p, json.dumps(d, indent=2, sort_keys=True, default=str))


def load_config(run_dir) -> tuple[EnvConfig, PPOConfig, dict]:
    """(EnvConfig, PPOConfig, the whole json) of a run directory; UserError if absent or unreadable."""
    p = pathlib.Path(run_dir) / CONFIG_FILE
    if not p.is_file():
        raise UserError(f"{run_dir}: not a training run directory (no {CONFIG_FILE})")
    try:
        d = json.loads(p.read_text())
        return from_dict(EnvConfig, d["env"]), from_dict(PPOConfig, d["ppo"]), d
    except (ValueError, KeyError, TypeError) as e:
        raise UserError(f"{p}: unreadable run config ({' '.join(str(e).split())})") from None


class Checkpointer:
    """Save / restore numpy trees of one run directory.

    Multi-process runs (`jax.process_count() > 1`, see distributed.py): each process's manager is
    local to that process (orbax `MultiprocessingOptions(primary_host=this process,
    active_processes={this process})`), so orbax's cross-process barriers are skipped. Only
    process 0 saves (the trainer gathers the state to host first, so the tree is plain numpy and
    complete); the others open the directory `read_only=True` to restore on resume. Orbax's own
    multi-process save (every process writing its shards) is not used: it would need every process
    to call `save` and a filesystem shared by all of them for writing.
    """

    def __init__(self, run_dir, max_to_keep: int = 2, read_only: bool = False):
        ocp = _ocp()
        self.dir = pathlib.Path(run_dir).absolute() / CKPT_DIR
        kw = {}
        if jax.process_count() > 1:
            me = jax.process_index()
            kw["multiprocessing_options"] = ocp.options.MultiprocessingOptions(
                primary_host=me, active_processes={me}, barrier_sync_key_prefix=f"p2p_mjx_process{me}")
        self.read_only = read_only
        if read_only:  # orbax warns about every option a read-only manager ignores, and that it is read-only
            opts = ocp.CheckpointManagerOptions(read_only=True, create=False, max_to_keep=None, save_interval_steps=0,
                                                enable_async_checkpointing=False, **kw)
            absl = logging.getLogger("absl")
            level = absl.level
            absl.setLevel(logging.ERROR)
            try:
                self._mngr = ocp.CheckpointManager(self.dir, options=opts)
            finally:
                absl.setLevel(level)
        else:
            self._mngr = ocp.CheckpointManager(self.dir, options=ocp.CheckpointManagerOptions(
                max_to_keep=max_to_keep, create=True, enable_async_checkpointing=False, **kw))

    def latest_step(self) -> int | None:
        return self._mngr.latest_step()

    def all_steps(self) -> list[int]:
        return sorted(self._mngr.all_steps())

    def save(self, step: int, tree, meta: dict) -> None:
        ocp = _ocp()
        if self.read_only:
            raise RuntimeError(f"{self.dir}: opened read-only (not the writing process)")
        flat, _ = jax.tree_util.tree_flatten_with_path(tree)
        arrays = {f"a{i:05d}": _to_numpy(x) for i, (_, x) in enumerate(flat)}
        # orbax refuses zero-size arrays (MJX data has some); their shape is all there is to restore,
        # and the template has it
        arrays = {k: v for k, v in arrays.items() if v.size}
        meta = {**meta, "paths": [jax.tree_util.keystr(p) for p, _ in flat]}
        self._mngr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(arrays),
                                                      meta=ocp.args.JsonSave(meta)), force=True)
        self._mngr.wait_until_finished()

    def read_meta(self, step: int | None = None) -> tuple[int, dict]:
        ocp = _ocp()
        step = self._step(step)
        try:
            r = self._mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
        except Exception as e:  # orbax raises many kinds for damaged files
            raise UserError(f"{self.dir / str(step)}: corrupt or unreadable checkpoint ({_first_line(e)})") from None
        return step, r.meta

    def read_arrays(self, step: int | None = None) -> tuple[dict, dict]:
        """({key path: numpy array, or None for a zero-size one}, meta) of checkpoint `step`
        (default: latest); meta["_step"] is the step read."""
        ocp = _ocp()
        step, meta = self.read_meta(step)
        try:
            state = self._mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore())).state
        except Exception as e:
            raise UserError(f"{self.dir / str(step)}: corrupt or unreadable checkpoint ({_first_line(e)})") from None
        saved = {p: state.get(f"a{i:05d}") for i, p in enumerate(meta.get("paths", []))}  # None: empty
        return saved, {**meta, "_step": step}

    def restore(self, template, step: int | None = None, prefixes: tuple[str, ...] = ("",)):
        """Arrays of checkpoint `step` (default: latest) in the structure of `template`.

        Only template leaves whose key path starts with one of `prefixes` are read (e.g. (".params",
        ".normalizer")); others keep the template's value. Returns (tree of numpy arrays, meta).
        """
        saved, meta = self.read_arrays(step)
        step = meta.pop("_step")
        flat, treedef = jax.tree_util.tree_flatten_with_path(template)
        out = []
        for path, leaf in flat:
            k = jax.tree_util.keystr(path)
            if not k.startswith(prefixes):
                out.append(leaf)
                continue
            want_shape, want_dtype = _shape_dtype(leaf)
            if math.prod(want_shape) == 0 and k in saved:
                out.append(leaf)
                continue
            got = saved.get(k)
            # a per-step metric added since the save: recomputed every step, the template's value will do
            if got is None and (".metrics[" in k or "['metrics'][" in k):
                out.append(leaf)
                continue
            if got is None or got.shape != want_shape or got.dtype != want_dtype:
                found = "missing" if got is None else f"{got.dtype}{list(got.shape)}"
                raise UserError(f"{self.dir / str(step)}: array {k} is {found}, this config expects "
                                f"{want_dtype}{list(want_shape)} (different network sizes, num_envs or env?)")
            out.append(jax.random.wrap_key_data(got) if _is_key(leaf) else got)
        return jax.tree_util.tree_unflatten(treedef, out), meta

    def _step(self, step):
        step = self.latest_step() if step is None else step
        if step is None:
            raise UserError(f"{self.dir}: no checkpoint to restore")
        if step not in self._mngr.all_steps():
            raise UserError(f"{self.dir}: no checkpoint at update {step} (have {sorted(self._mngr.all_steps())})")
        return step


def _first_line(e: Exception) -> str:
    s = " ".join(str(e).split())
    return f"{type(e).__name__}: {s[:200]}"
