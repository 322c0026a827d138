"""Multi-process training (`jax.distributed`) on CPU: two processes on loopback equal one process.

Two processes x 2 forced host devices (4 devices, robots sharded over both processes, gloo
all-reduces between them) train the toy env 2 updates, checkpoint, resume and train 2 more; a single
process with 4 forced host devices does the same with the same config and seed. The final params,
the checkpoints (env states gathered across processes included) and the logs must agree, and only
process 0 may have written files.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from p2p_mjx import distributed
from p2p_mjx.checkpoint import Checkpointer
from p2p_mjx.errors import UserError
from train_fixtures import ROOT, TOY_CFG, tmpdir

TIMEOUT_S = 240  # whole test; it normally takes well under a minute

_WORKER = r"""
import json, sys
sys.path.insert(0, {tests!r})
mode, run_dir, out = sys.argv[1:4]
from p2p_mjx import distributed
if mode == "dist":
    distributed.initialize(timeout_s=60)  # JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID
import jax, numpy as np
from train_fixtures import TOY_CFG, toy_env
from p2p_mjx.config import EnvConfig
from p2p_mjx.train import train
kw = dict(env=toy_env(), progress=False, tensorboard=False)
train(run_dir, EnvConfig(), TOY_CFG, num_updates=2, **kw)
r = train(run_dir, resume=True, num_updates=4, return_state=True, **kw)  # every process restores
params = jax.tree.leaves(distributed.to_host(r.state.params))
np.savez(out, *params)
print(json.dumps({{"process": jax.process_index(), "processes": jax.process_count(), "devices": jax.device_count(),
                  "local_robots": sum(s.data.shape[0] for s in r.state.ep_return.addressable_shards),
                  "updates": [row["update"] for row in r.history],
                  "loss": [row["loss/total_loss"] for row in r.history]}}))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(mode, run_dir, out, devices, extra_env):
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}",
           **extra_env}
    for k in ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID", "JAX_PROCESS_COUNT",
              "JAX_PROCESS_INDEX"):
        if k not in extra_env:
            env.pop(k, None)
    return subprocess.Popen([sys.executable, "-c", _WORKER.format(tests=str(ROOT / "tests")), mode, str(run_dir),
                             str(out)], env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_all(procs, timeout_s):
    """(returncode, stdout, stderr) of each; kills every process still running at the deadline."""
    deadline = time.monotonic() + timeout_s
    results = []
    try:
        for p in procs:
            out, err = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
            results.append((p.returncode, out, err))
    except subprocess.TimeoutExpired:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for p in procs:
            p.communicate()
        pytest.fail(f"multi-process training did not finish within {timeout_s} s")
    return results


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def test_two_processes_equal_one_process():
    work = tmpdir("dist")
    dist_run, single_run = work / "dist_run", work / "single_run"
    coord = {"JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{_free_port()}", "JAX_NUM_PROCESSES": "2"}
    procs = [_launch("dist", dist_run, work / f"dist{i}.npz", 2, {**coord, "JAX_PROCESS_ID": str(i)})
             for i in range(2)]
    procs.append(_launch("single", single_run, work / "single.npz", 4, {}))
    results = _wait_all(procs, TIMEOUT_S)
    for i, (rc, _, err) in enumerate(results):
        assert rc == 0, f"worker {i} failed:\n{err[-3000:]}"
    info = [_last_json(out) for _, out, _ in results]

    for i in range(2):  # the 32 robots are split over 2 processes x 2 devices, 8 per device
        assert info[i]["process"] == i and info[i]["processes"] == 2 and info[i]["devices"] == 4
        assert info[i]["local_robots"] == TOY_CFG.num_envs // 2
    assert info[2]["processes"] == 1 and info[2]["devices"] == 4 and info[2]["local_robots"] == TOY_CFG.num_envs
    assert info[0]["updates"] == info[1]["updates"] == [3, 4]
    assert info[0]["loss"] == info[1]["loss"]  # metrics are replicated: bitwise the same on both processes
    np.testing.assert_allclose(info[0]["loss"], info[2]["loss"], rtol=1e-4, atol=1e-6)

    p0, p1, single = (np.load(work / f) for f in ("dist0.npz", "dist1.npz", "single.npz"))
    assert len(p0.files) == len(single.files) > 0
    for k in single.files:
        np.testing.assert_array_equal(p0[k], p1[k])  # the replicas of both processes are identical
        np.testing.assert_allclose(p0[k], single[k], rtol=1e-4, atol=1e-6)  # and equal the 1-process run

    # process 0 wrote one set of files: config, one log row per update, checkpoints at 2 and 4
    # (complete: the env states gathered from both processes match the single-process checkpoint)
    assert (dist_run / "config.json").is_file()
    rows = (dist_run / "metrics.csv").read_text().strip().splitlines()
    assert [int(r.split(",")[0]) for r in rows[1:]] == [1, 2, 3, 4]
    ck_d, ck_s = Checkpointer(dist_run, read_only=True), Checkpointer(single_run, read_only=True)
    assert ck_d.all_steps() == ck_s.all_steps() == [2, 4]
    a_d, meta_d = ck_d.read_arrays(4)
    a_s, _ = ck_s.read_arrays(4)
    assert a_d.keys() == a_s.keys() and meta_d["update"] == 4
    env_keys = [k for k in a_s if k.startswith(".env_state") and a_s[k] is not None]
    assert env_keys
    for k, v in a_s.items():
        if v is None:
            assert a_d[k] is None
        elif v.dtype.kind in "iub":  # counters, PRNG keys, flags
            np.testing.assert_array_equal(a_d[k], v, err_msg=k)
        else:
            np.testing.assert_allclose(a_d[k], v, rtol=1e-4, atol=1e-5, err_msg=k)


def test_resolve_flags_then_env_vars():
    env = {"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234", "JAX_PROCESS_COUNT": "4", "JAX_PROCESS_INDEX": "3"}
    assert distributed.resolve(environ=env) == {"coordinator_address": "10.0.0.1:1234", "num_processes": 4,
                                                "process_id": 3}
    env["JAX_NUM_PROCESSES"], env["JAX_PROCESS_ID"] = "8", "5"  # preferred spellings win
    assert distributed.resolve(environ=env)["num_processes"] == 8
    got = distributed.resolve("h:1", 2, 1, environ=env)  # flags win over everything
    assert got == {"coordinator_address": "h:1", "num_processes": 2, "process_id": 1}
    assert distributed.resolve(environ={}) == {"coordinator_address": None, "num_processes": None,
                                               "process_id": None}  # left to JAX's cluster detection
    for bad in ({"JAX_NUM_PROCESSES": "two"}, {"JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "2"},
                {"JAX_COORDINATOR_ADDRESS": "nohostport"}):
        with pytest.raises(UserError):
            distributed.resolve(environ=bad)


def test_cli_rejects_process_flags_without_distributed():
    from p2p_mjx.cli import build_parser
    from p2p_mjx.train_cli import run
    args = build_parser("train").parse_args(["train", "--run_dir", str(tmpdir("cli")), "--gin_param",
                                             "PPOConfig.num_envs=8", "--coordinator", "127.0.0.1:1"])
    with pytest.raises(UserError, match="only with --distributed"):
        run(args)
