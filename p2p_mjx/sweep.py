"""Reward-weight sweeps: K variants trained in ONE jitted program (vmap over train state and weights).

Reward weights are data (a dict of scalars passed into `ppo.make_train_step`'s step), so K weight
settings are K rows of one stacked pytree, and `jax.vmap(step)` over (stacked TrainState, stacked
weights) trains all K at once: one compilation, one program per update, whatever K is.

Each variant k is exactly the single run `train(..., weights=weight_list[k])` with
`PPOConfig.seed = seeds[k]` (and `init_from` passed on, when the sweep starts from a trained run): its TrainState is `ppo.init_train_state` with `PRNGKey(seeds[k])` (own
networks, robots and key stream), and vmap does not mix rows (tests/test_sweep.py pins this to float
tolerance).

Variants (`grid`):
  * mode "product" (default): the cartesian product of the `--vary` lists, first name slowest;
  * mode "zip": the lists are read side by side (equal lengths), variant i takes the i-th value of each;
  then each setting is repeated for every seed in `seeds` (seed fastest), K = settings x seeds.

Output (`train_sweep(..., run_dir=DIR)`): DIR/sweep.json (variants: name, weights that changed, seed,
directory, state) and one ordinary run directory per variant, DIR/<name>/: config.json (the resolved
config, its RewardWeights = the variant's weights, its seed = the variant's), metrics.csv (train.py's
columns) and checkpoints/<update>/ with params, optimizer and normalizer but no env states (like
PPOConfig.checkpoint_env_state=False). So `p2p-mjx export DIR/<name> --out x.npz`, `p2p-mjx plot` and
`p2p-mjx train --resume --run_dir DIR/<name>` (continues that variant alone, fresh episodes) work on
it unchanged, and `evaluate.single_p2p` evaluates the export.

A variant whose loss or parameters turn NaN/inf is marked diverged at that update: its last good
checkpoint stays, it writes nothing more, and the others continue.
"""
from __future__ import annotations

import dataclasses
import itertools
import json
import math
import pathlib
import re
import time
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from p2p_mjx.config import ConfigError, EnvConfig, PPOConfig, RewardWeights, config_hash
from p2p_mjx.fileio import write_text_atomic

SWEEP_JSON = "sweep.json"
_FIELDS = tuple(f.name for f in dataclasses.fields(RewardWeights))


# ------------------------------------------------------------------------------ weight settings
def parse_vary(spec: str) -> tuple[str, list[float]]:
    """'position=0,4' or 'RewardWeights.position=0,4' -> ('position', [0.0, 4.0])."""
    if "=" not in spec:
        raise ConfigError(f"--vary {spec!r}: expected NAME=v1,v2,... (NAME a RewardWeights field)")
    name, vals = spec.split("=", 1)
    name = name.strip()
    if name.startswith("RewardWeights."):
        name = name[len("RewardWeights."):]
    if name not in _FIELDS:
        close = [f for f in _FIELDS if f.startswith(name[:3])] if name else []
        raise ConfigError(f"--vary {spec!r}: {name!r} is not a RewardWeights field"
                          + (f" (did you mean {', '.join(close)}?)" if close else f"; fields: {', '.join(_FIELDS)}"))
    try:
        values = [float(v) for v in vals.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--vary {spec!r}: values must be numbers separated by commas") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"--vary {spec!r}: give at least one finite value")
    return name, values


def grid(base: RewardWeights, vary: Sequence[tuple[str, Sequence[float]]], mode: str = "product"
         ) -> list[tuple[str, RewardWeights]]:
    """(label, RewardWeights) per setting: `base` with the varied fields replaced (see module doc)."""
    names = [n for n, _ in vary]
    if len(set(names)) != len(names):
        raise ConfigError(f"--vary: a field is given twice ({names})")
    lists = [list(v) for _, v in vary]
    if mode == "product":
        combos = list(itertools.product(*lists))
    elif mode == "zip":
        if len({len(v) for v in lists}) > 1:
            raise ConfigError(f"--mode zip: every --vary list needs the same length, got "
                              f"{dict(zip(names, map(len, lists)))}")
        combos = list(zip(*lists))
    else:
        raise ConfigError(f"--mode {mode!r}: expected 'product' or 'zip'")
    out = []
    for c in combos:
        changes = dict(zip(names, c))
        label = "_".join(f"{n}={v:g}" for n, v in changes.items()) or "base"
        out.append((label, dataclasses.replace(base, **changes)))
    return out


def as_weights(w) -> dict:
    """RewardWeights or dict -> {name: float32 scalar} (strong dtypes: the step compiles once)."""
    d = w.as_dict() if isinstance(w, RewardWeights) else dict(w)
    return {k: jnp.asarray(v, jnp.float32) for k, v in d.items()}


def stack(trees: Sequence):
    """K pytrees of the same structure -> one pytree with a leading K axis, strong dtypes (a weak-typed
    leaf, e.g. from a python float, would give the jitted step another signature and a recompile)."""
    def one(*xs):
        x = jnp.stack([jnp.asarray(x) for x in xs])
        return jnp.asarray(x, dtype=x.dtype)

    return jax.tree.map(one, *trees)


def unstack(tree, k: int):
    """Row k of a stacked pytree (None leaves stay None)."""
    return jax.tree.map(lambda x: x[k], tree)


# ------------------------------------------------------------------------------ the program
def _stacked_shardings(mesh, ts):
    """As ppo.state_shardings with a leading (unsharded) variant axis: robots P(None, d)."""
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    from p2p_mjx import ppo
    spec = ppo._specs(True)

    def to_stacked(s):
        return P(None, *s)
    return jax.tree.map(lambda s, sub: jax.tree.map(lambda _: NamedSharding(mesh, to_stacked(s)), sub),
                        spec, ts, is_leaf=lambda x: isinstance(x, P))


def init_stacked(env, cfg: PPOConfig, mesh, seeds: Sequence[int], init_from=None):
    """K fresh TrainStates (variant k: `ppo.init_train_state` with PRNGKey(seeds[k])), stacked.
    init_from: a run directory whose params, normalizer and Adam moments every variant starts from,
    as `train(..., init_from=...)` does for one run (own robots and key stream per variant still)."""
    from p2p_mjx import ppo
    from p2p_mjx.train import _init_from
    states = [ppo.init_train_state(env, cfg, mesh, key=jax.random.PRNGKey(int(s))) for s in seeds]
    if init_from is not None:  # read the source once; every row takes its params, normalizer and Adam state
        src = _init_from(states[0], pathlib.Path(init_from), env, cfg, mesh)
        states = [s.replace(params=src.params, normalizer=src.normalizer, opt_state=src.opt_state) for s in states]
    ts = stack([jax.device_get(s) for s in states])
    return jax.device_put(ts, _stacked_shardings(mesh, ts))


def make_sweep_step(env, cfg: PPOConfig, mesh):
    """`step(stacked_ts, stacked_weights) -> (stacked_ts, metrics of shape (K,))`, jitted, ts donated.

    It is `jax.vmap` of `ppo.make_train_step`'s step: the same update, batched over variants."""
    from p2p_mjx import ppo
    single = ppo.make_train_step(env, cfg, mesh)
    step_cfg = dataclasses.replace(cfg, num_updates=0, seed=0, checkpoint_every=1, log_every=1)
    return ppo._cached(env, ("sweep_step", step_cfg, mesh),
                       lambda: jax.jit(jax.vmap(single), donate_argnums=0))


# ------------------------------------------------------------------------------ training
@dataclasses.dataclass
class Variant:
    name: str
    weights: dict  # RewardWeights.as_dict() of this variant
    seed: int
    run_dir: pathlib.Path | None
    history: list = dataclasses.field(default_factory=list)  # logged rows (metrics.csv rows)
    diverged_at: int | None = None


@dataclasses.dataclass
class SweepResult:
    run_dir: pathlib.Path | None
    update: int
    env_steps: int  # per variant
    wall_s: float  # whole sweep, compile included
    variants: list[Variant]
    state: object | None = None  # stacked TrainState (return_state=True)
    stopped: str = "done"  # "done" (reached num_updates or all diverged) or "time" (max_minutes)

    def params(self, k: int):
        """Variant k's PPONetworkParams (needs return_state=True)."""
        return unstack(self.state.params, k)


def _labels(weight_list, names):
    if names is not None:
        if len(names) != len(weight_list):
            raise ConfigError(f"train_sweep: {len(names)} names for {len(weight_list)} variants")
        names = list(names)
    else:
        names = [f"v{k}" for k in range(len(weight_list))]
    bad = [n for n in names if not re.fullmatch(r"[A-Za-z0-9_.=+-]+", n)]
    if bad or len(set(names)) != len(names):
        raise ConfigError(f"train_sweep: variant names must be unique and file-name safe, got {names}")
    return names


def resume_args(run_dir) -> dict:
    """The arguments that continue the sweep in `run_dir` (its sweep.json and the variants' saved
    configs): env_cfg, ppo_cfg (variant 0's, seed aside), weight_list, seeds, names, diverged and
    num_updates (the sweep's target; pass another to go further)."""
    from p2p_mjx.checkpoint import load_config
    from p2p_mjx.cli import UserError
    d = read_sweep(run_dir)
    if not d["variants"]:
        raise UserError(f"{run_dir}: {SWEEP_JSON} lists no variants")
    cfgs = [load_config(v["dir"])[:2] for v in d["variants"]]
    return {"env_cfg": cfgs[0][0], "ppo_cfg": cfgs[0][1],
            "weight_list": [_with_new_terms(v.get("weights")) or e.rewards for v, (e, _) in zip(d["variants"], cfgs)],
            "seeds": [int(v["seed"]) for v in d["variants"]], "names": [v["name"] for v in d["variants"]],
            "diverged": [v.get("diverged_at") for v in d["variants"]], "num_updates": int(d["num_updates"])}


def _with_new_terms(w: dict | None) -> dict | None:
    """P2P reward weights saved before a term existed get that term at its default weight (0 for the
    optional ones); other envs' weight dicts (names outside RewardWeights) are returned as saved."""
    if not w or not set(w) <= set(_FIELDS):
        return w
    return {**RewardWeights().as_dict(), **w}


def _restore_stacked(ts, variants, mesh):
    """The stacked fresh state `ts` with every variant's params, optimizer, normalizer, key and update
    counter read from its latest checkpoint (env states stay fresh: sweeps do not save them)."""
    from p2p_mjx.checkpoint import Checkpointer
    from p2p_mjx.cli import UserError
    host = jax.device_get(ts)
    rows, updates, walls = [], [], []
    for k, v in enumerate(variants):
        ck = Checkpointer(v.run_dir, read_only=True) if (v.run_dir / "checkpoints").is_dir() else None
        if ck is None or ck.latest_step() is None:
            if v.diverged_at is not None:  # diverged before its first checkpoint: stays dead, fresh row
                rows.append(unstack(host, k))
                updates.append(0)
                walls.append(0.0)
                continue
            raise UserError(f"{v.run_dir}: no checkpoint to resume from")
        r, meta = ck.restore(unstack(host, k), prefixes=(".params", ".opt_state", ".normalizer", ".key", ".update"))
        rows.append(r)
        updates.append(int(meta["update"]))
        walls.append(float(meta.get("wall_s", 0.0)))
    alive = [u for u, v in zip(updates, variants) if v.diverged_at is None]
    if len(set(alive)) > 1:
        raise UserError(f"sweep variants were saved at different updates {sorted(set(alive))}; "
                        "continue them one by one with `p2p-mjx train --resume --run_dir DIR/<name>`")
    ts = stack(rows)
    start = alive[0] if alive else max(updates)
    return jax.device_put(ts, _stacked_shardings(mesh, ts)), start, max(walls)


def train_sweep(env_cfg: EnvConfig, ppo_cfg: PPOConfig, weight_list: Sequence, num_updates: int | None = None,
                seeds: Sequence[int] | None = None, *, run_dir=None, names: Sequence[str] | None = None,
                env=None, progress: bool = True, return_state: bool = False, resume: bool = False,
                max_minutes: float | None = None, diverged: Sequence | None = None,
                init_from=None) -> SweepResult:
    """Train K = len(weight_list) variants in one vmapped program; see the module docstring.

    weight_list: RewardWeights (or complete {term: value} dicts), one per variant. seeds: one int per
    variant (default: PPOConfig.seed for all: common random numbers, variants differ only in weights).
    run_dir: where per-variant run directories go (None: nothing is written; histories returned).
    env: inject an env with P2PEnv's contract (tests); default `train.make_env(env_cfg)`.
    resume: continue the sweep already in run_dir from its variants' last checkpoints (pass
      `**resume_args(run_dir)`); fresh episodes, as a resumed run without saved env states.
    max_minutes: stop after the update that crosses this wall-clock, with a checkpoint of every
      variant (so a sweep spans several time-limited jobs).
    diverged: per variant, the update it diverged at (None: alive), as read back by resume_args.
    init_from: a finished run whose params, normalizer and Adam moments start every variant (a fresh
      sweep only), e.g. to compare reward changes for fine-tuning a trained policy.
    """
    from p2p_mjx import ppo
    from p2p_mjx.checkpoint import Checkpointer, save_config
    from p2p_mjx.cli import UserError
    from p2p_mjx.train import _Logs, make_env

    K = len(weight_list)
    if K == 0:
        raise ConfigError("train_sweep: no variants")
    seeds = [int(ppo_cfg.seed)] * K if seeds is None else [int(s) for s in seeds]
    if len(seeds) != K:
        raise ConfigError(f"train_sweep: {len(seeds)} seeds for {K} variants")
    names = _labels(weight_list, names)
    target = int(num_updates if num_updates is not None else ppo_cfg.num_updates)
    wdicts = [w.as_dict() if isinstance(w, RewardWeights) else {k: float(v) for k, v in dict(w).items()}
              for w in weight_list]
    if not resume:  # before the env is built: a wasted variant fails fast
        _refuse_identical(names, wdicts, seeds, inert_terms(env_cfg))
    env = env if env is not None else make_env(env_cfg)
    keys = set(env.default_weights())
    for n, w in zip(names, wdicts):
        if set(w) != keys:
            raise ConfigError(f"train_sweep: variant {n}: weights {sorted(set(w) ^ keys)} differ from the env's terms")
    weights = jax.device_put(stack([as_weights(w) for w in wdicts]))

    mesh = ppo.make_mesh()
    ppo.check_batch(ppo_cfg, mesh.size)
    steps_per_update = ppo_cfg.num_envs * ppo_cfg.unroll_length
    run_dir = pathlib.Path(run_dir) if run_dir is not None else None
    variants = []
    for k, (n, w, s) in enumerate(zip(names, wdicts, seeds)):
        vdir = run_dir / n if run_dir is not None else None
        variants.append(Variant(n, w, s, vdir, diverged_at=None if diverged is None else diverged[k]))
    if resume and run_dir is None:
        raise ConfigError("train_sweep: resume needs the sweep's run_dir")
    if resume and init_from is not None:
        raise ConfigError("train_sweep: init_from starts a fresh sweep; a resumed one continues its checkpoints")
    ts = init_stacked(env, ppo_cfg, mesh, seeds, init_from)
    update, wall0 = 0, 0.0
    if resume:
        ts, update, wall0 = _restore_stacked(ts, variants, mesh)
    logs, ckpts, cfgs = [], [], []
    if run_dir is not None:
        if not resume:
            for v in variants:
                if (v.run_dir / "checkpoints").is_dir() and any((v.run_dir / "checkpoints").iterdir()):
                    raise UserError(f"{v.run_dir}: already holds checkpoints; use a new --run_dir (or --resume)")
        run_dir.mkdir(parents=True, exist_ok=True)
        for v in variants:
            v.run_dir.mkdir(parents=True, exist_ok=True)
            ecfg = dataclasses.replace(env_cfg, rewards=RewardWeights(**v.weights)) if set(v.weights) == set(_FIELDS) else env_cfg
            pcfg = dataclasses.replace(ppo_cfg, seed=v.seed, checkpoint_env_state=False)
            cfgs.append((ecfg, pcfg))
            if not resume:
                save_config(v.run_dir, ecfg, pcfg, observation_size=dict(env.observation_size),
                            action_size=int(env.action_size), sweep=str(run_dir),
                            init_from=str(init_from) if init_from is not None else None)
            logs.append(_Logs(v.run_dir, update, update * steps_per_update, tensorboard=False))
            ckpts.append(Checkpointer(v.run_dir))
        _write_manifest(run_dir, env_cfg, ppo_cfg, variants, update, target)

    step_fn = make_sweep_step(env, ppo_cfg, mesh)
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=target, initial=update, unit="upd", dynamic_ncols=True, desc=f"sweep K={K}")
    t0 = time.monotonic()
    deadline = t0 + 60.0 * max_minutes if max_minutes else math.inf
    t_last = u_last = None
    stopped = "done"

    def save(u):
        host = jax.device_get(ts.replace(env_state=None, ep_return=None, ep_length=None))
        for k, v in enumerate(variants):
            if v.diverged_at is not None or not ckpts:
                continue
            ecfg, pcfg = cfgs[k]
            ckpts[k].save(u, unstack(host, k), {"env_state": False, "update": u, "env_steps": u * steps_per_update,
                                                "config_hash": config_hash(ecfg, pcfg),
                                                "wall_s": wall0 + time.monotonic() - t0, "sweep_variant": k})

    try:
        while update < target:
            ts, m = step_fn(ts, weights)
            m = jax.device_get(m)
            update += 1
            now = time.monotonic()
            if t_last is None:
                t_last, u_last, sps = now, update, float("nan")
            else:
                sps = K * (update - u_last) * steps_per_update / max(now - t_last, 1e-9)
            finite = np.asarray(m["finite"]) > 0
            newly = [k for k, v in enumerate(variants) if v.diverged_at is None and not finite[k]]
            for k in newly:
                variants[k].diverged_at = update
            timed_out = now >= deadline and update < target
            log = update % ppo_cfg.log_every == 0 or update == target or update == 1 or timed_out
            if log:
                for k, v in enumerate(variants):
                    if v.diverged_at is not None:
                        continue
                    row = {"update": update, "env_steps": update * steps_per_update, "wall_s": round(wall0 + now - t0, 3),
                           "env_steps_per_s": sps,  # all K variants together
                           **{n: float(x[k]) for n, x in m.items() if n != "finite"}}
                    v.history.append(row)
                    if logs:
                        logs[k].write(row)
            if update % ppo_cfg.checkpoint_every == 0 or update == target or timed_out:
                save(update)
            if run_dir is not None and (newly or update == target or timed_out):
                _write_manifest(run_dir, env_cfg, ppo_cfg, variants, update, target)
            if bar is not None:
                bar.update(1)
                alive = [k for k, v in enumerate(variants) if v.diverged_at is None]
                if "reward/total" in m and alive:
                    bar.set_postfix({"sps": f"{sps:.3g}", "rew": " ".join(f"{m['reward/total'][k]:.3g}" for k in alive)},
                                    refresh=False)
            if all(v.diverged_at is not None for v in variants):
                break
            if timed_out:
                stopped = "time"
                break
    finally:
        if bar is not None:
            bar.close()
        for lg in logs:
            lg.close()
    return SweepResult(run_dir, update, update * steps_per_update, time.monotonic() - t0, variants,
                       ts if return_state else None, stopped)


def _write_manifest(run_dir: pathlib.Path, env_cfg, ppo_cfg, variants, update, target):
    base = env_cfg.rewards.as_dict()
    old = {}  # a resumed sweep keeps what each variant changed against the original base config
    if (run_dir / SWEEP_JSON).is_file():
        old = {v["name"]: v.get("changed") for v in json.loads((run_dir / SWEEP_JSON).read_text())["variants"]}
    d = {"update": update, "num_updates": target, "config_hash": config_hash(env_cfg, ppo_cfg),
         "variants": [{"name": v.name, "dir": v.name, "seed": v.seed,
                       "changed": old.get(v.name) or {k: x for k, x in v.weights.items() if base.get(k) != x},
                       "weights": v.weights,
                       "diverged_at": v.diverged_at} for v in variants]}
    write_text_atomic(run_dir / SWEEP_JSON, json.dumps(d, indent=2))


def read_sweep(run_dir) -> dict:
    """sweep.json of a sweep directory, each variant's `dir` made absolute."""
    from p2p_mjx.cli import UserError
    p = pathlib.Path(run_dir) / SWEEP_JSON
    if not p.is_file():
        raise UserError(f"{run_dir}: not a sweep directory (no {SWEEP_JSON})")
    d = json.loads(p.read_text())
    for v in d["variants"]:
        v["dir"] = str(pathlib.Path(run_dir) / v["dir"])
    return d


def ablation_settings(base: RewardWeights, drop: Sequence[str], include_base: bool = True
                      ) -> list[tuple[str, RewardWeights]]:
    """(label, weights): the base setting and one setting per term in `drop` with that weight set to 0.
    A term whose base weight is already 0 is an error: its variant would be the base run again."""
    out = [("base", base)] if include_base else []
    for n in drop:
        if n not in _FIELDS:
            raise ConfigError(f"ablation: {n!r} is not a RewardWeights field")
        if getattr(base, n) == 0.0:
            raise ConfigError(f"ablation: {n!r} already has weight 0 in the base config, so dropping it "
                              "would train the base again")
        out.append((f"no_{n}", dataclasses.replace(base, **{n: 0.0})))
    return out


def inert_terms(env_cfg) -> dict[str, str]:
    """Reward terms that are 0 by construction under `env_cfg` (name -> why): varying their weight
    changes nothing, so a sweep over them would train identical variants. `p2p-mjx sweep` refuses
    a --drop/--vary of them (`sweep_cli.variants`); `train_sweep` refuses two variants that differ
    only in them (`_refuse_identical`)."""
    out = {}
    if env_cfg.pd_target_lowpass == 0.0:
        out["action_filter"] = ("EnvConfig.pd_target_lowpass = 0 makes q_used = q_cmd, so the term "
                                "10 |q_cmd - q_used|^2 is 0; bind EnvConfig.pd_target_lowpass (REFERENCE.md: 0.9)")
    return out


def _refuse_identical(names, wdicts, seeds, inert: dict[str, str]) -> None:
    """ConfigError if two variants have the same seed and the same weights once the inert terms are
    set aside: the vmapped rows would be the same run twice (weights are data, so nothing else differs)."""
    seen = {}
    for n, w, s in zip(names, wdicts, seeds):
        key = (s, tuple(sorted((k, v) for k, v in w.items() if k not in inert)))
        if key in seen:
            first, w0 = seen[key]
            differ = sorted(k for k in w if w[k] != w0.get(k))
            why = "".join(f"; {k}: {inert[k]}" for k in differ)
            raise ConfigError(f"train_sweep: variants {first!r} and {n!r} have the same seed {s} and would "
                              f"train the same run{' (they differ only in ' + ', '.join(differ) + why + ')' if differ else ''}")
        seen[key] = (n, w)


# ------------------------------------------------------------------------------ reading back
def read_histories(run_dir) -> dict[str, list[dict]]:
    """name -> metrics.csv rows (floats) of every variant of a sweep directory."""
    import csv
    out = {}
    for v in read_sweep(run_dir)["variants"]:
        p = pathlib.Path(v["dir"]) / "metrics.csv"
        rows = []
        if p.is_file():
            with p.open() as f:
                rows = [{k: float(x) for k, x in r.items()} for r in csv.DictReader(f)]
        out[v["name"]] = rows
    return out


def evaluate_export(run_dir, npz, n_per_group: int = 1000, durations=None, seed: int = 0) -> dict:
    """`evaluate.single_p2p` (with its per-robot lists) of the export `npz` under run_dir's env config,
    its reward weights reset to the defaults (rewards do not enter the protocol's errors). What
    evaluate_sweep runs per variant; for a single run, e.g. to pair it with a sweep's variants."""
    from p2p_mjx import evaluate
    from p2p_mjx.checkpoint import load_config
    from p2p_mjx.policy_np import NumpyPolicy

    env_cfg = dataclasses.replace(load_config(run_dir)[0], rewards=RewardWeights())
    return evaluate.single_p2p(evaluate.jax_policy(NumpyPolicy.load(npz)), env_cfg, n_per_group=n_per_group,
                               durations=tuple(durations) if durations is not None else evaluate.DURATIONS,
                               seed=seed)


def evaluate_sweep(run_dir, n_per_group: int = 1000, durations=None, seed: int = 0, write: bool = True,
                   skip_evaluated: bool = False) -> dict:
    """name -> `evaluate.single_p2p` result of each variant's exported policy (DIR/<name>/policy.npz).

    Each variant is exported (as `p2p-mjx export`) and evaluated with the same seed (same
    displacements and robots) under one env config: the variants' resolved config with its reward
    weights reset to the defaults (rewards do not enter the protocol's errors; one config lets
    evaluate's compiled rollout, cached per env config, serve every variant). Variants without a
    checkpoint (diverged before the first) are skipped, unless DIR/<name>/policy.npz exists: a sweep
    handed back from the GPU machine without its checkpoints (`ABLATION=1` of experiments/gpu_job.sh)
    is evaluated from those exports.
    write: also evaluate.write(result, DIR/<name>/eval_single). skip_evaluated: leave out variants that
    already have DIR/<name>/eval_single/metrics.json."""
    from p2p_mjx import evaluate
    from p2p_mjx.checkpoint import Checkpointer
    from p2p_mjx.export import export_policy

    out = {}
    for v in read_sweep(run_dir)["variants"]:
        d = pathlib.Path(v["dir"])
        if skip_evaluated and (d / "eval_single" / "metrics.json").is_file():
            continue
        if (d / "checkpoints").is_dir() and Checkpointer(d).latest_step() is not None:
            npz = export_policy(d, d / "policy.npz")
        elif (d / "policy.npz").is_file():
            npz = d / "policy.npz"
        else:
            continue
        res = evaluate_export(d, npz, n_per_group=n_per_group, durations=durations, seed=seed)
        if write:
            evaluate.write(res, d / "eval_single")
        out[v["name"]] = res
    return out
