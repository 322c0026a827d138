"""Hardware-style protocol (Table III): CPU MuJoCo at 1 kHz through the deploy controller
(p2p_mjx.sim2sim.run_sim2sim), sensor noise and an observation latency on. No JAX.

Command groups: `groups` velocity vectors v_g drawn uniformly in the training velocity ranges
(seeded); group g at duration T commands the displacement v_g x T. Each (group, duration, repeat)
is one rollout: stand one gait period, the move, then stand `settle` s; its error is the rest error
of sim2sim (final pose at the end of the settle stand vs start pose + displacement, x/y in the start
frame). Rollouts run in parallel CPU processes (spawned, one BLAS thread each).
"""
from __future__ import annotations

import contextlib
import multiprocessing as mp
import os

import numpy as np

from p2p_mjx import eval_metrics as M

DURATIONS = (1.8, 3.6)
_POLICY = None


def group_velocities(groups: int, cmd_cfg, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo = np.array([cmd_cfg.vx_range[0], cmd_cfg.vy_range[0], cmd_cfg.wz_range[0]])
    hi = np.array([cmd_cfg.vx_range[1], cmd_cfg.vy_range[1], cmd_cfg.wz_range[1]])
    return rng.uniform(lo, hi, size=(groups, 3))


def _init(policy):
    global _POLICY
    _POLICY = policy


def _job(job):
    from p2p_mjx import sim2sim
    xi, T, settle, seed, delay, level, cfg = job
    script = sim2sim.parse_script({"commands": [{"dx": float(xi[0]), "dy": float(xi[1]), "dyaw": float(xi[2]),
                                                 "duration": float(T)}], "settle": float(settle)}, "<hardware>", cfg)
    r = sim2sim.run_sim2sim(_POLICY, script, cfg, sim2sim.SimOptions(noise=True, noise_level=level,
                                                                     delay_ms=delay, seed=seed))
    c = r["commands"][0]
    return {"error": c.get("error"), "steps": c["steps"], "fell": r["summary"]["fell"], "trace": r["trace"],
            "start": c.get("start"), "wall_s": r["summary"]["wall_time_s"]}


@contextlib.contextmanager
def _one_blas_thread():
    names = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "JAX_PLATFORMS")
    old = {k: os.environ.get(k) for k in names}
    for k in names[:3]:
        os.environ[k] = "1"
    os.environ["JAX_PLATFORMS"] = "cpu"
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def hardware(policy, cfg, groups: int = 10, durations=DURATIONS, reps: int = 1, settle_s: float = 1.0,
             delay_ms: int = 10, noise_level: float | None = None, seed: int = 0, workers: int | None = None):
    """Returns (metrics, arrays). `policy` must pickle (NumpyPolicy does)."""
    vel = group_velocities(groups, cfg.commands, seed)
    jobs, meta = [], []
    for T in durations:
        for g in range(groups):
            for r in range(reps):
                j = len(jobs)
                jobs.append((vel[g] * T, T, settle_s, seed * 100003 + j, delay_ms, noise_level, cfg))
                meta.append((float(T), g, r))
    workers = os.cpu_count() if workers is None else workers
    workers = max(1, min(workers, len(jobs)))
    if workers == 1:
        _init(policy)
        out = [_job(j) for j in jobs]
    else:
        with _one_blas_thread():
            ctx = mp.get_context("spawn")  # JAX may be loaded in this process: never fork it
            with ctx.Pool(workers, initializer=_init, initargs=(policy,)) as pool:
                out = pool.map(_job, jobs, chunksize=1)
    n = len(jobs)
    err = np.full((n, 3), np.nan)
    for i, o in enumerate(out):
        if o["error"] is not None and not o["fell"]:
            err[i] = [o["error"]["x"], o["error"]["y"], o["error"]["heading"]]
    fell = np.array([o["fell"] for o in out])
    Td = np.array([m[0] for m in meta])
    res = {"protocol": "hardware", "groups": groups, "reps": reps, "durations": list(map(float, durations)),
           "settle_s": settle_s, "delay_ms": delay_ms, "noise": True, "noise_level": noise_level, "seed": seed,
           "workers": workers, "velocities": vel.tolist(), "by_duration": {},
           "wall_s_per_rollout_mean": float(np.mean([o["wall_s"] for o in out]))}
    for T in durations:
        g = np.isclose(Td, T)
        ok = g & ~fell
        row = {"duration_s": float(T), "n": int(g.sum()), "fall_rate": float(fell[g].mean()),
               "steps_mean": M.stats(np.array([o["steps"] for o in out], float), ok)["mean"],
               "min_steps_mean": M.stats(M.min_steps(np.array([j[0] for j in jobs]), cfg.commands).astype(float), ok)["mean"]}
        for a, name in enumerate(("x", "y", "heading")):
            st = M.stats(np.abs(err[:, a]), ok)
            row[f"{name}_abs_mean"], row[f"{name}_abs_std"] = st["mean"], st["std"]
        res["by_duration"][f"{T:.1f}"] = row
    L = max(len(o["trace"]["t"]) for o in out)
    tr = {k: np.full((n, L), np.nan) for k in ("t", "x", "y", "yaw", "cmd")}
    for i, o in enumerate(out):
        for k in tr:
            tr[k][i, :len(o["trace"][k])] = o["trace"][k]
    arrays = {"xi": np.array([j[0] for j in jobs]), "T": Td, "group": np.array([m[1] for m in meta]),
              "rep": np.array([m[2] for m in meta]), "fell": fell, "error": err,
              "trace_len": np.array([len(o["trace"]["t"]) for o in out]),
              **{f"trace_{k}": v for k, v in tr.items()}}
    return res, arrays
