"""Multi-process (multi-host / one-process-per-GPU) training on JAX's own distributed runtime.

`p2p-mjx train --distributed` calls `initialize()` before any JAX computation; after it,
`jax.devices()` lists the devices of every process and the trainer's mesh (`ppo.make_mesh()`) spans
them all. Every process runs the same program (SPMD, multi-controller): the same config, the same
seed, the same number of updates. What differs per process is only which robots it steps: the robot
axis of the env states is sharded over all devices of all processes (each process holds the shards
of its local devices), while params, optimizer state, normalizer, PRNG key and update counter are
replicated on every device. The gradient / normalizer / metric averages of `ppo.make_train_step`
are `pmean`/`psum` over the whole mesh, so they cross processes (NCCL on GPU, gloo on CPU).

File writes (config.json, checkpoints, metrics.csv, TensorBoard, the progress bar) happen on
process 0 only (`is_writer()`). Checkpoints: the replicated state is already on every process; the
sharded env states are gathered to host on every process with `multihost_utils.process_allgather`
(a collective: all processes call `to_host` at the same update), and process 0 alone writes the
numpy tree with the ordinary `checkpoint.Checkpointer`, whose orbax manager is restricted to its own
process (see checkpoint.py), so no orbax barrier waits for processes that do not save. On resume
every process reads the same checkpoint (the run directory must be visible to all processes, e.g.
a shared filesystem) and puts its own shards on its devices (`ppo.place`).

Where the coordinator, process count and process id come from, first found wins:
  1. the flags (`--coordinator HOST:PORT --num_processes N --process_id I`);
  2. environment variables: JAX_COORDINATOR_ADDRESS (read by JAX itself), JAX_NUM_PROCESSES or
     JAX_PROCESS_COUNT, JAX_PROCESS_ID or JAX_PROCESS_INDEX;
  3. JAX's cluster auto-detection for whatever is still unset (SLURM, Open MPI, Kubernetes, TPU pods).
"""
from __future__ import annotations

import os

import numpy as np

from p2p_mjx.errors import UserError

COORDINATOR_VARS = ("JAX_COORDINATOR_ADDRESS",)
NUM_PROCESSES_VARS = ("JAX_NUM_PROCESSES", "JAX_PROCESS_COUNT")
PROCESS_ID_VARS = ("JAX_PROCESS_ID", "JAX_PROCESS_INDEX")


def _first_env(names, environ):
    for n in names:
        v = environ.get(n)
        if v not in (None, ""):
            return n, v
    return None, None


def _as_int(value, where: str) -> int:
    try:
        return int(value)
    except (TypeError, ValueError):
        raise UserError(f"{where}={value!r}: not an integer") from None


def resolve(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
            environ=None) -> dict:
    """{coordinator_address, num_processes, process_id} from flags, then env vars; None = JAX detects."""
    environ = os.environ if environ is None else environ
    if coordinator is None:
        coordinator = _first_env(COORDINATOR_VARS, environ)[1]
    if num_processes is None:
        n, v = _first_env(NUM_PROCESSES_VARS, environ)
        num_processes = None if n is None else _as_int(v, n)
    if process_id is None:
        n, v = _first_env(PROCESS_ID_VARS, environ)
        process_id = None if n is None else _as_int(v, n)
    if num_processes is not None and num_processes < 1:
        raise UserError(f"number of processes {num_processes}: must be >= 1")
    if process_id is not None and num_processes is not None and not 0 <= process_id < num_processes:
        raise UserError(f"process id {process_id}: must be in [0, {num_processes})")
    if coordinator is not None and ":" not in coordinator:
        raise UserError(f"coordinator {coordinator!r}: expected HOST:PORT")
    return {"coordinator_address": coordinator, "num_processes": num_processes, "process_id": process_id}


def initialize(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
               timeout_s: int = 300) -> None:
    """`jax.distributed.initialize` with the resolved settings; call before any JAX computation.

    Idempotent (a second call in the same process does nothing). On CPU the cross-process
    collectives need an implementation: gloo (JAX's default since 0.4.3x) unless one is configured.
    """
    import jax

    if jax.distributed.is_initialized():
        return
    kw = resolve(coordinator, num_processes, process_id)
    try:  # the option exists in jax 0.4.27 .. 0.11; "none" would make CPU all-reduces fail across processes
        if jax.config.values.get("jax_cpu_collectives_implementation") in (None, "none"):
            jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except (AttributeError, KeyError, ValueError):
        pass
    try:
        jax.distributed.initialize(**kw, initialization_timeout=int(timeout_s))
    except (ValueError, TypeError) as e:  # nothing set and no cluster detected, bad types
        got = ", ".join(f"{k}={v}" for k, v in kw.items())
        raise UserError(f"--distributed: cannot initialize jax.distributed ({got}): {' '.join(str(e).split())}; "
                        f"give --coordinator HOST:PORT --num_processes N --process_id I or set "
                        f"JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID") from None


def multi_process() -> bool:
    import jax
    return jax.process_count() > 1


def is_writer() -> bool:
    """Process 0 writes every file of a run; the others only read (resume, --init_from)."""
    import jax
    return jax.process_index() == 0


def to_host(tree):
    """The pytree as numpy arrays holding the global values, on every process.

    Arrays held whole by this process (replicated ones, or everything in a single-process run) are
    copied from a local shard; arrays sharded across processes are gathered with
    `multihost_utils.process_allgather` -- a collective, so every process must call this at the same
    point with the same tree structure. None leaves stay None (no leaf).
    """
    import jax
    from jax.experimental import multihost_utils

    def is_global(x):  # sharded across processes: this process holds only some of its values
        return isinstance(x, jax.Array) and not x.is_fully_addressable and not x.is_fully_replicated

    # work on the flat leaves: rebuilding some nodes (brax's UInt64 normalizer count) turns numpy
    # leaves back into jax arrays
    leaves, treedef = jax.tree.flatten(tree)
    # typed PRNG keys as their raw uint32 data, as checkpoint.py stores them
    leaves = [jax.random.key_data(x) if _is_key(x) else x for x in leaves]
    out = [x if is_global(x) else np.asarray(x) for x in leaves]  # replicated: the local copy
    idx = [i for i, x in enumerate(leaves) if is_global(x)]
    if idx:
        for i, g in zip(idx, multihost_utils.process_allgather([leaves[i] for i in idx], tiled=True)):
            out[i] = np.asarray(g)
    return jax.tree.unflatten(treedef, out)


def _is_key(x) -> bool:
    import jax
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def agree(flag: bool) -> bool:
    """Process 0's value of `flag` on every process (a collective when multi-process): decisions
    taken from local clocks (the --max_minutes deadline) must be the same everywhere, or one process
    would stop while the others wait in the next update's all-reduce."""
    if not multi_process():
        return bool(flag)
    from jax.experimental import multihost_utils
    return bool(multihost_utils.broadcast_one_to_all(np.asarray(bool(flag))))
