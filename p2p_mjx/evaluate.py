"""Evaluation protocols of REFERENCE.md §10 on the MJX env (jit + vmap over robots).

Every MJX protocol is one kind of rollout (`Rollout`): each robot resets, stands `stand_s`, then
follows a per-robot script of SCRIPT_LEN (xi, T) entries carried in the state (`P2PEnv.set_script`;
unused entries are stands), optionally with its robot parameters overridden (ground friction,
payload on the base, PD gain scale) and one base push. Robots run in batches of a fixed size and
the scan runs in fixed chunks of CHUNK policy steps, so one compile (per env config and batch size)
serves every protocol and every duration. The policy's weights are an argument, not a constant.

Logs (per robot, per policy step, index t = the state after t + 1 steps): base xy, z, unwrapped yaw,
world xy velocity, world yaw rate, contact flags, fell, and the env's targets (p_end, th_end,
p_hat, th_hat). Command k of a robot starts after start_step[k] = stand + sum_{j<k} steps(T_j)
steps, i.e. its start pose is log index start_step[k] - 1 (the env sets the period start pose
there too), and its period ends at log index start_step[k + 1] - 1.

Scores (p2p_mjx.eval_metrics): errors at the period end and at rest (`settle_s` after the period
end when a stand follows), steps taken vs the minimum, time to settle, SPARC smoothness, falls.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from p2p_mjx import eval_metrics as M
from p2p_mjx.config import EnvConfig
from p2p_mjx.env import P2PEnv
from p2p_mjx.fileio import write_text_atomic
from p2p_mjx.geometry import quat_to_mat
from p2p_mjx.policy_np import NumpyPolicy

DURATIONS = (0.9, 1.8, 2.7, 3.6)
PAPER_SINGLE = {"pos_mean": 0.11, "heading_mean": 0.036, "pos_std": 0.065, "heading_std": 0.025}
SCRIPT_LEN = 6  # continuous: five moves + the final stand
CHUNK = 20  # policy steps per compiled scan
SWEEPS = {  # robustness: name -> (unit, default values)
    "push": ("m/s", (0.0, 0.25, 0.5, 0.75, 1.0, 1.5)),
    "friction": ("", (0.1, 0.2, 0.3, 0.5, 1.0, 2.0, 3.0)),
    "payload": ("kg", (0.0, 5.0, 10.0, 15.0, 20.0, 30.0)),
    "gain": ("x", (0.5, 0.7, 0.9, 1.0, 1.1, 1.3, 1.5)),
}


# ---------------------------------------------------------------------------------- policy
def policy_params(pol: NumpyPolicy) -> dict:
    return {"w": [jnp.asarray(w, jnp.float32) for w in pol.weights],
            "b": [jnp.asarray(b, jnp.float32) for b in pol.biases],
            "mean": jnp.asarray(pol.obs_mean, jnp.float32), "std": jnp.asarray(pol.obs_std, jnp.float32),
            "clip": jnp.float32(pol.obs_clip if pol.obs_clip > 0 else jnp.inf)}


def _apply(params, obs, n: int, tanh: bool):
    x = jnp.clip((obs - params["mean"]) / params["std"], -params["clip"], params["clip"])
    k = len(params["w"])
    for i, (w, b) in enumerate(zip(params["w"], params["b"])):
        x = x @ w + b
        if i < k - 1:
            x = jax.nn.elu(x)
    return jnp.tanh(x[..., :n]) if tanh else x


class JaxPolicy:
    """Callable obs -> action: the NumpyPolicy's deterministic forward pass in jax.numpy (float32).
    `.policy` is the NumpyPolicy (the protocols pass its weights as an argument of one compile)."""

    def __init__(self, pol: NumpyPolicy):
        self.policy, self.params = pol, policy_params(pol)
        self._n, self._tanh = pol.action_size, pol.distribution == "tanh_normal"

    def __call__(self, obs):
        return _apply(self.params, obs, self._n, self._tanh)


def jax_policy(pol: NumpyPolicy) -> JaxPolicy:
    return JaxPolicy(pol)


def _as_numpy_policy(pol) -> NumpyPolicy:
    if isinstance(pol, JaxPolicy):
        return pol.policy
    if isinstance(pol, NumpyPolicy):
        return pol
    raise TypeError(f"expected a NumpyPolicy or evaluate.jax_policy(...), got {type(pol).__name__}")


# ---------------------------------------------------------------------------------- rollouts
def steps_of(T, dt) -> np.ndarray:
    """commands.steps_of in numpy (same float32 arithmetic)."""
    return np.maximum(np.round(np.asarray(T, np.float32) / np.float32(dt)), 1).astype(int)


def schedule(Ts, stand_s: float, dt: float) -> np.ndarray:
    """(n, K+1) start step of each script entry (last column: the end of the script)."""
    n0 = int(steps_of(stand_s, dt))
    return n0 + np.concatenate([np.zeros((len(Ts), 1), int), np.cumsum(steps_of(Ts, dt), axis=1)], axis=1)


class Rollout:
    """Compiled init + chunk functions for one env config, batch size and policy architecture."""

    def __init__(self, env_cfg: EnvConfig, batch: int, n_act: int, tanh: bool, script_len: int = SCRIPT_LEN):
        self.env = env = P2PEnv(env_cfg, script_len=script_len)
        self.batch, self.dt = batch, env.dt
        spec = env.spec
        base, feet, floor = spec.base_body_id, jnp.asarray(spec.foot_geom_ids), spec.floor_geom_id
        nominal_mass = env.mx.body_mass[base]
        weights = env.default_weights()

        def init_one(key, xis, Ts, mu, payload, gain, stand_s):
            s = env.reset(key)
            cmd = s.cmd.replace(xi0=jnp.zeros(3), T0=stand_s, k_timer=jnp.int32(0),
                                k_move=jnp.int32(0), first_leg=jnp.bool_(False))  # also under reset_moving
            s = env.set_script(s.replace(cmd=cmd), xis, Ts)
            p = s.params
            gf = p.geom_friction.at[feet, 0].set(mu).at[floor, 0].set(mu)
            m_new = nominal_mass + payload
            mass = p.body_mass.at[base].set(m_new)
            inertia = p.body_inertia.at[base].multiply(m_new / p.body_mass[base])
            keep_mu, keep_m, keep_g = jnp.isnan(mu), jnp.isnan(payload), jnp.isnan(gain)
            p = p.replace(
                geom_friction=jnp.where(keep_mu, p.geom_friction, gf),
                ground_friction=jnp.where(keep_mu, p.ground_friction, mu),
                body_mass=jnp.where(keep_m, p.body_mass, mass), body_inertia=jnp.where(keep_m, p.body_inertia, inertia),
                base_mass=jnp.where(keep_m, p.base_mass, m_new),
                kp_scale=jnp.where(keep_g, p.kp_scale, jnp.full_like(p.kp_scale, gain)),
                kd_scale=jnp.where(keep_g, p.kd_scale, jnp.full_like(p.kd_scale, gain)))
            return s.replace(params=p)

        def chunk_one(s, push, push_step, t0, pparams):
            def body(s, i):
                dv = jnp.where(t0 + i == push_step, push, 0.0)
                s = s.replace(data=s.data.replace(qvel=s.data.qvel.at[:2].add(dv)))
                s = env.step(s, _apply(pparams, s.obs["state"], n_act, tanh), weights)
                d = s.data
                wz = (quat_to_mat(d.qpos[3:7], jnp) @ d.qvel[3:6])[2]
                log = {"xy": d.qpos[:2], "z": d.qpos[2], "yaw": s.yaw, "vxy": d.qvel[:2], "wz": wz,
                       "contact": s.gait.contact, "fell": s.info["fell"], "p_end": s.targets.p_end,
                       "th_end": s.targets.th_end, "p_hat": s.targets.p_hat, "th_hat": s.targets.th_hat}
                return s, log

            return jax.lax.scan(body, s, jnp.arange(CHUNK, dtype=jnp.int32))

        self.init = jax.jit(jax.vmap(init_one, in_axes=(0, 0, 0, 0, 0, 0, None)))
        self.chunk = jax.jit(jax.vmap(chunk_one, in_axes=(0, 0, 0, None, None)))

    def run(self, pparams, keys, xis, Ts, mu, payload, gain, push, push_step, n_steps: int, stand_s: float,
            on_chunk=None) -> dict:
        """One batch (exactly `batch` robots): numpy logs (batch, n_steps, ...); on_chunk() after each chunk."""
        s = self.init(keys, jnp.asarray(xis, jnp.float32), jnp.asarray(Ts, jnp.float32),
                      jnp.asarray(mu, jnp.float32), jnp.asarray(payload, jnp.float32), jnp.asarray(gain, jnp.float32),
                      jnp.float32(stand_s))
        push, push_step = jnp.asarray(push, jnp.float32), jnp.asarray(push_step, jnp.int32)
        logs = []
        for c in range(math.ceil(n_steps / CHUNK)):
            s, log = self.chunk(s, push, push_step, jnp.int32(c * CHUNK), pparams)
            logs.append(jax.device_get(log))
            if on_chunk is not None:
                on_chunk()
        return {k: np.concatenate([l[k] for l in logs], axis=1)[:, :n_steps] for k in logs[0]}


_ROLLOUTS: dict = {}


def protocol_config(env_cfg: EnvConfig) -> EnvConfig:
    """env_cfg with the default episode length: the protocols never auto-reset and read `fell`, not the
    truncation flag (the episode length's only use), so configs that differ only in it (smoke.gin's 2 s
    episodes) share one compiled rollout. Training-only skews of the randomization are reset too
    (`low_friction_fraction` to 0): every protocol draws the ground friction from its full range."""
    rnd = dataclasses.replace(env_cfg.randomization, low_friction_fraction=0.0)
    return dataclasses.replace(env_cfg, episode_length_s=EnvConfig.episode_length_s, randomization=rnd)


def get_rollout(env_cfg: EnvConfig, batch: int, pol: NumpyPolicy, script_len: int = SCRIPT_LEN) -> Rollout:
    env_cfg = protocol_config(env_cfg)
    key = (env_cfg, batch, pol.action_size, pol.distribution == "tanh_normal", script_len)
    if key not in _ROLLOUTS:
        _ROLLOUTS[key] = Rollout(env_cfg, batch, pol.action_size, pol.distribution == "tanh_normal", script_len)
    return _ROLLOUTS[key]


def sim_seed(k_sim) -> int:
    """The rollout seed a protocol derives from its key (simulate's `seed`)."""
    return int(jax.random.randint(k_sim, (), 0, 2**30))


def single_keys(seed: int):
    """(k_xi, k_sim) of the single point-to-point protocol: its displacements, then its rollout."""
    return jax.random.split(jax.random.PRNGKey(seed))


def robot_keys(seed: int, n: int) -> np.ndarray:
    """The reset key of each of simulate's n robots: robot i is `env.reset(robot_keys(seed, n)[i])`,
    so its randomized parameters can be recomputed after the fact (experiments/falls_by_friction.py)."""
    return np.asarray(jax.random.split(jax.random.PRNGKey(seed), n))


def single_robot_params(env_cfg: EnvConfig, seed: int, n: int, fn):
    """`fn(params)` of each of the single protocol's n robots (groups in order, as `single`), vmapped:
    the robots rebuilt from the seed alone (`robot_keys` of its rollout seed), their rollout not run."""
    _, k_sim = single_keys(seed)
    env = P2PEnv(protocol_config(env_cfg))
    return jax.jit(jax.vmap(lambda k: fn(env.reset(k).params)))(robot_keys(sim_seed(k_sim), n))


def simulate(pol: NumpyPolicy, env_cfg: EnvConfig, xis, Ts, *, seed: int = 0, stand_s: float = 0.9,
             tail_s: float = 1.0, batch: int = 4096, mu=None, payload=None, gain=None, push=None,
             push_step=None, progress: bool | None = None) -> dict:
    """All robots (n = len(xis)) in batches of min(batch, n): logs (n, n_steps, ...) plus the schedule.
    n_steps covers every robot's moves, the stand after its last move and `tail_s` more. Scripts of
    K = xis.shape[1] entries (SCRIPT_LEN for the protocols; another K compiles another rollout).
    progress: a bar on stderr over the batches' chunks (None: only when stderr is a terminal; the single
    protocol at 1000 robots per group took 18 minutes on a 2-core CPU, docs/BENCHMARKS.md)."""
    xis, Ts = np.asarray(xis, np.float32), np.asarray(Ts, np.float32)
    n = len(xis)
    K = xis.shape[1] if xis.ndim == 3 else -1
    if K < 1 or xis.shape != (n, K, 3) or Ts.shape != (n, K):
        raise ValueError(f"simulate: expected xis (n, K, 3) and Ts (n, K), got {xis.shape} and {Ts.shape}")
    nan = np.full(n, np.nan, np.float32)
    mu = nan if mu is None else np.asarray(mu, np.float32)
    payload = nan if payload is None else np.asarray(payload, np.float32)
    gain = nan if gain is None else np.asarray(gain, np.float32)
    push = np.zeros((n, 2), np.float32) if push is None else np.asarray(push, np.float32)
    push_step = np.full(n, -1, np.int32) if push_step is None else np.asarray(push_step, np.int32)
    B = min(batch, n)
    r = get_rollout(env_cfg, B, pol, K)
    sched = schedule(Ts, stand_s, r.dt)
    # up to the end of the stand after each robot's last move (where its rest error is read)
    moving = np.linalg.norm(xis, axis=-1) >= env_cfg.commands.standing_threshold
    last = np.where(moving.any(1), K - 1 - np.argmax(moving[:, ::-1], axis=1), -1)
    n_steps = int(sched[np.arange(n), np.minimum(last + 2, K)].max() + (steps_of(tail_s, r.dt) if tail_s > 0 else 0))
    keys = robot_keys(seed, n)
    pp = policy_params(pol)
    from tqdm.auto import tqdm
    bar = tqdm(total=math.ceil(n / B) * math.ceil(n_steps / CHUNK), unit="chunk", dynamic_ncols=True,
               desc=f"rollout: {n} robots x {n_steps} steps", disable=None if progress is None else not progress)
    out = []
    for b0 in range(0, n, B):
        idx = np.arange(b0, b0 + B) % n if b0 + B > n else np.arange(b0, b0 + B)  # pad the last batch
        out.append(r.run(pp, keys[idx], xis[idx], Ts[idx], mu[idx], payload[idx], gain[idx], push[idx],
                         push_step[idx], n_steps, stand_s, on_chunk=bar.update))
    bar.close()
    logs = {k: np.concatenate([o[k] for o in out])[:n] for k in out[0]}
    logs["pose"] = np.concatenate([logs["xy"], logs["yaw"][..., None]], axis=-1)
    return {"logs": logs, "schedule": sched, "xis": xis, "Ts": Ts, "dt": r.dt, "n_steps": n_steps}


def score_commands(sim: dict, settle_s: float, cmd_cfg) -> dict:
    """Per robot and script entry (n, K): errors at period end and at rest, steps, settle, SPARC, falls.
    Rest = `settle_s` after the period end when the next entry is a stand (or the script ends), else
    the period end. Entries that are stands get NaN errors."""
    L, sched, xis, Ts, dt = sim["logs"], sim["schedule"], sim["xis"], sim["Ts"], sim["dt"]
    n, K = Ts.shape
    n_settle = int(steps_of(settle_s, dt)) if settle_s > 0 else 0
    moving = np.linalg.norm(xis, axis=-1) >= cmd_cfg.standing_threshold
    speed = np.linalg.norm(L["vxy"], axis=-1)
    fell_cum = np.maximum.accumulate(L["fell"] > 0.5, axis=1)
    T_len = L["pose"].shape[1]
    out = {k: np.full((n, K), np.nan) for k in ("steps", "settle_time", "sparc")}
    out["err_end"] = np.full((n, K, 3), np.nan)
    out["err_rest"] = np.full((n, K, 3), np.nan)
    out["fell"] = np.zeros((n, K), bool)
    out["i_start"], out["i_end"], out["i_rest"] = (np.zeros((n, K), int) for _ in range(3))
    for i in range(n):
        for k in range(K):
            s, e = sched[i, k] - 1, sched[i, k + 1] - 1
            nxt_stand = k + 1 >= K or not moving[i, k + 1]
            r = min(e + (n_settle if nxt_stand else 0), T_len - 1)
            out["i_start"][i, k], out["i_end"][i, k], out["i_rest"][i, k] = s, e, r
            out["fell"][i, k] = fell_cum[i, r]
            if not moving[i, k]:
                continue
            P = L["pose"][i]
            out["err_end"][i, k] = M.start_frame_error(P[s], xis[i, k], P[e])
            out["err_rest"][i, k] = M.start_frame_error(P[s], xis[i, k], P[r])
            out["steps"][i, k] = M.touchdowns(L["contact"][i], s, r)
            out["settle_time"][i, k] = M.settle_time(speed[i], e, r, dt) if r > e else np.nan
            out["sparc"][i, k] = M.sparc(speed[i, s + 1:r + 1], dt)
    out["min_steps"] = np.where(moving, M.min_steps(xis, cmd_cfg), 0)
    out["scheduled_steps"] = np.where(moving, np.round(2 * Ts / cmd_cfg.gait_period), 0)
    out["moving"] = moving
    return out


def _extra(sc, mask) -> dict:
    """Steps / settle / smoothness summaries of the entries under mask (non-fallen moves)."""
    ratio = sc["steps"] / np.maximum(sc["min_steps"], 1)
    w = mask & (sc["i_rest"] > sc["i_end"])  # entries with a settle window
    return {"steps_mean": M.stats(sc["steps"], mask)["mean"], "min_steps_mean": M.stats(sc["min_steps"], mask)["mean"],
            "scheduled_steps_mean": M.stats(sc["scheduled_steps"], mask)["mean"],
            "steps_over_min_mean": M.stats(ratio, mask)["mean"],
            "settle_time_mean": M.stats(sc["settle_time"], mask)["mean"],
            "settled_frac": (float(np.isfinite(sc["settle_time"][w]).mean()) if w.any() else None),
            "sparc_mean": M.stats(sc["sparc"], mask)["mean"]}


def _traj(sim, sc, n_save: int) -> dict:
    L = sim["logs"]
    m = len(sim["xis"]) if n_save <= 0 else min(n_save, len(sim["xis"]))
    t = {f"traj_{k}": L[k][:m] for k in ("pose", "z", "vxy", "wz", "contact", "fell", "p_end", "th_end", "p_hat", "th_hat")}
    t.update({"xis": sim["xis"], "Ts": sim["Ts"], "schedule": sim["schedule"], "dt": np.float64(sim["dt"]),
              "traj_robots": np.int64(m)})
    t.update({f"score_{k}": v for k, v in sc.items()})
    return t


def _common(env_cfg, stand_s, settle_s, seed, batch):
    return {"stand_s": stand_s, "settle_s": settle_s, "seed": seed, "batch": batch, "dt": env_cfg.dt,
            "randomization": env_cfg.randomization.enabled, "noise": env_cfg.noise.enabled,
            "definitions": {"settle_speed_mps": M.SETTLE_SPEED, "per_step_limits": M.per_step_limits(env_cfg.commands),
                            "sparc": {"fc_hz": M.SPARC_FC, "amp_threshold": M.SPARC_AMP, "pad": M.SPARC_PAD}}}


def sample_displacements(key, n: int, T, cfg: EnvConfig) -> jax.Array:
    c = cfg.commands
    lo = jnp.array([c.vx_range[0], c.vy_range[0], c.wz_range[0]])
    hi = jnp.array([c.vx_range[1], c.vy_range[1], c.wz_range[1]])
    return jax.random.uniform(key, (n, 3), minval=lo, maxval=hi) * jnp.reshape(jnp.asarray(T, jnp.float32), (-1, 1))


def _script(xi_moves, T_moves, cmd_cfg, tail_T):
    """(n, SCRIPT_LEN, 3) / (n, SCRIPT_LEN): the moves, then stands (the first of tail_T)."""
    n, k = xi_moves.shape[:2]
    xis = np.zeros((n, SCRIPT_LEN, 3), np.float32)
    Ts = np.full((n, SCRIPT_LEN), cmd_cfg.gait_period, np.float32)
    xis[:, :k], Ts[:, :k] = xi_moves, T_moves
    if k < SCRIPT_LEN:  # the stand in which the rest error is read: exactly the settle time
        Ts[:, k] = tail_T if tail_T > 0 else cmd_cfg.gait_period
    return xis, Ts


# ---------------------------------------------------------------------------------- protocols
def single_p2p(policy, env_cfg: EnvConfig, n_per_group: int = 1000, durations=DURATIONS, stand_s: float = 0.9,
               settle_s: float = 1.0, seed: int = 0, batch: int = 4096) -> dict:
    """`single` as a metrics dict only, in the earlier format (NaN where no robot is left, plus the
    per-robot lists displacement / pos_err / heading_err / fell per group, and `error`: the signed
    rest error (x, y, heading) in the move's start frame, from which a reader can split an error into
    undershoot and scatter; like pos_err it is there for fallen robots too, and `fell` marks them;
    `error_end` the same at the period end, before the settle), and `device`: the host that rolled it out (MJX's rollouts of one policy differ per robot between
    CPU models). `policy`: a NumpyPolicy or jax_policy(NumpyPolicy)."""
    res, sim, sc = single(_as_numpy_policy(policy), env_cfg, n_per_group, durations, stand_s, settle_s, seed, batch)
    Ts = sim["Ts"][:, 0]
    pos = np.linalg.norm(sc["err_rest"][:, 0, :2], axis=-1)
    for T in durations:
        g = np.isclose(Ts, T)
        grp = res["groups"][f"{T:.1f}"]
        for k, v in grp.items():
            if v is None:
                grp[k] = float("nan")
        grp.update(displacement=sim["xis"][g, 0].tolist(), pos_err=pos[g].tolist(),
                   heading_err=np.abs(sc["err_rest"][g, 0, 2]).tolist(), fell=sc["fell"][g, 0].astype(float).tolist(),
                   error=sc["err_rest"][g, 0].tolist(), error_end=sc["err_end"][g, 0].tolist())
    from p2p_mjx.eval_cli import _jax_device  # eval_cli imports this module lazily: no cycle at import
    res["device"] = _jax_device()
    return res


def summary_table(res: dict) -> str:
    from p2p_mjx.eval_report import table
    return table(res)


def write(res: dict, out_dir) -> None:
    """metrics.json + table.md (no figures; `eval_report.write_protocol` writes the full set)."""
    import json
    import pathlib
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "metrics.json", json.dumps(M.clean(res)))
    write_text_atomic(out / "table.md", summary_table(res) + "\n")


def single(pol: NumpyPolicy, env_cfg: EnvConfig, n_per_group: int = 1000, durations=DURATIONS,
           stand_s: float = 0.9, settle_s: float = 1.0, seed: int = 0, batch: int = 4096):
    """Single point-to-point: per duration group, one random displacement within the training
    ranges (velocity range x T_c), then stand; errors `settle_s` after the period end.
    Returns (metrics, sim, scores)."""
    pol = _as_numpy_policy(pol)
    k_xi, k_sim = single_keys(seed)
    Ts = np.repeat(np.asarray(durations, np.float32), n_per_group)
    xi = np.asarray(jnp.concatenate([sample_displacements(k, n_per_group, T, env_cfg)
                                     for k, T in zip(jax.random.split(k_xi, len(durations)), durations)]))
    xis, Tsc = _script(xi[:, None], Ts[:, None], env_cfg.commands, settle_s)
    sim = simulate(pol, env_cfg, xis, Tsc, seed=sim_seed(k_sim), stand_s=stand_s,
                   tail_s=0.0, batch=batch)
    sc = score_commands(sim, settle_s, env_cfg.commands)
    pos = np.linalg.norm(sc["err_rest"][:, 0, :2], axis=-1)
    head = np.abs(sc["err_rest"][:, 0, 2])
    fell = sc["fell"][:, 0]
    res = {"protocol": "single", "n_per_group": n_per_group, "durations": list(map(float, durations)),
           **_common(env_cfg, stand_s, settle_s, seed, batch), "groups": {}}
    for T in durations:
        g = np.isclose(Ts, T)
        ok = g & ~fell
        ps, hs = M.stats(pos, ok), M.stats(head, ok)
        sub = {k: v[:, :1] for k, v in sc.items()}
        res["groups"][f"{T:.1f}"] = {
            "duration_s": float(T), "n": int(g.sum()), "fall_rate": float(fell[g].mean()),
            "pos_err_mean": ps["mean"], "pos_err_std": ps["std"], "heading_err_mean": hs["mean"],
            "heading_err_std": hs["std"], **M.response(xi, sc["err_rest"][:, 0], ok), **_extra(sub, ok[:, None])}
    all_ok = ~fell
    res["overall"] = {"fall_rate": float(fell.mean()), "pos_err_mean": M.stats(pos, all_ok)["mean"],
                      "heading_err_mean": M.stats(head, all_ok)["mean"], **M.response(xi, sc["err_rest"][:, 0], all_ok),
                      **_extra({k: v[:, :1] for k, v in sc.items()}, all_ok[:, None])}
    return res, sim, sc


def continuous(pol: NumpyPolicy, env_cfg: EnvConfig, n: int = 1000, n_cmds: int = 5, durations=DURATIONS,
               stand_s: float = 0.9, settle_s: float = 1.0, seed: int = 0, batch: int = 4096):
    """Five consecutive displacements per robot (durations drawn from `durations`), then stand.
    Signed errors per command at its period end, in the frame of its start pose (Table II)."""
    if not 1 <= n_cmds < SCRIPT_LEN:
        raise ValueError(f"continuous: n_cmds must be in 1..{SCRIPT_LEN - 1}")
    key = jax.random.PRNGKey(seed)
    k_T, k_xi, k_sim = jax.random.split(key, 3)
    Ts = np.asarray(durations, np.float32)[np.asarray(jax.random.randint(k_T, (n, n_cmds), 0, len(durations)))]
    xi = np.asarray(sample_displacements(k_xi, n * n_cmds, Ts.reshape(-1), env_cfg)).reshape(n, n_cmds, 3)
    xis, Tsc = _script(xi, Ts, env_cfg.commands, settle_s)
    sim = simulate(pol, env_cfg, xis, Tsc, seed=sim_seed(k_sim), stand_s=stand_s,
                   tail_s=0.0, batch=batch)
    sc = score_commands(sim, settle_s, env_cfg.commands)
    res = {"protocol": "continuous", "n": n, "n_cmds": n_cmds, "durations": list(map(float, durations)),
           **_common(env_cfg, stand_s, settle_s, seed, batch), "commands": []}
    for k in range(n_cmds):
        ok = ~sc["fell"][:, k]
        e = sc["err_end"][:, k]
        row = {"index": k + 1, "n": n, "fall_rate": float(sc["fell"][:, k].mean())}
        for a, name in enumerate(("x", "y", "heading")):
            st = M.stats(e[:, a], ok)
            row[f"{name}_mean"], row[f"{name}_std"] = st["mean"], st["std"]
            row[f"{name}_abs_mean"] = M.stats(np.abs(e[:, a]), ok)["mean"]
        sub = {kk: v[:, k:k + 1] for kk, v in sc.items()}
        row.update(_extra(sub, ok[:, None]))
        res["commands"].append(row)
    last = n_cmds - 1
    ok = ~sc["fell"][:, last]
    res["final_rest"] = {a: M.stats(np.abs(sc["err_rest"][:, last, i]), ok)["mean"] for i, a in enumerate(("x", "y", "heading"))}
    res["final_rest"]["settle_time_mean"] = M.stats(sc["settle_time"][:, last], ok)["mean"]
    res["fall_rate"] = float(sc["fell"][:, last].mean())
    moves = np.zeros_like(sc["fell"])
    moves[:, :n_cmds] = True
    res["overall"] = _extra(sc, moves & ~sc["fell"])
    for a in ("x", "y", "heading"):
        vals = [abs(c[f"{a}_mean"]) for c in res["commands"] if c[f"{a}_mean"] is not None]
        res[f"largest_abs_mean_{a}"] = max(vals) if vals else None
    return res, sim, sc


def robustness(pol: NumpyPolicy, env_cfg: EnvConfig, n: int = 200, sweeps: dict | None = None,
               duration: float = 1.8, stand_s: float = 0.9, settle_s: float = 1.0, seed: int = 0,
               batch: int = 4096):
    """Error and fall rate vs push magnitude (base velocity change, random horizontal direction, at
    the middle of the move), ground friction (feet and floor), payload (base mass = nominal +
    payload) and PD gain scale (kp and kd). Everything not swept stays as the env config samples it.
    Each robot: one random displacement at `duration`, errors at rest."""
    sweeps = {k: v[1] for k, v in SWEEPS.items()} if sweeps is None else sweeps
    rows = [(name, float(v)) for name, vals in sweeps.items() for v in vals]
    N = n * len(rows)
    key = jax.random.PRNGKey(seed)
    k_xi, k_dir, k_sim = jax.random.split(key, 3)
    xi = np.asarray(sample_displacements(k_xi, N, duration, env_cfg))
    xis, Ts = _script(xi[:, None], np.full((N, 1), duration, np.float32), env_cfg.commands, settle_s)
    mu, payload, gain = (np.full(N, np.nan, np.float32) for _ in range(3))
    push, push_step = np.zeros((N, 2), np.float32), np.full(N, -1, np.int32)
    ang = np.asarray(jax.random.uniform(k_dir, (N,), maxval=2 * np.pi))
    t_push = int(steps_of(stand_s, env_cfg.dt) + steps_of(duration, env_cfg.dt) // 2)
    which = np.repeat(np.arange(len(rows)), n)
    for j, (name, v) in enumerate(rows):
        g = which == j
        if name == "push":
            push[g] = v * np.stack([np.cos(ang[g]), np.sin(ang[g])], -1)
            push_step[g] = t_push
        elif name == "friction":
            mu[g] = v
        elif name == "payload":
            payload[g] = v
        elif name == "gain":
            gain[g] = v
        else:
            raise ValueError(f"robustness: unknown sweep {name!r} (expected {', '.join(SWEEPS)})")
    sim = simulate(pol, env_cfg, xis, Ts, seed=sim_seed(k_sim), stand_s=stand_s,
                   tail_s=0.0, batch=batch, mu=mu, payload=payload, gain=gain, push=push, push_step=push_step)
    sc = score_commands(sim, settle_s, env_cfg.commands)
    pos = np.linalg.norm(sc["err_rest"][:, 0, :2], axis=-1)
    head = np.abs(sc["err_rest"][:, 0, 2])
    fell = sc["fell"][:, 0]
    res = {"protocol": "robustness", "n_per_value": n, "duration_s": duration, "push_step": t_push,
           **_common(env_cfg, stand_s, settle_s, seed, batch), "sweeps": {}}
    for j, (name, v) in enumerate(rows):
        g = which == j
        ok = g & ~fell
        ps, hs = M.stats(pos, ok), M.stats(head, ok)
        res["sweeps"].setdefault(name, {"unit": SWEEPS[name][0], "points": []})["points"].append(
            {"value": v, "n": int(g.sum()), "fall_rate": float(fell[g].mean()), "pos_err_mean": ps["mean"],
             "pos_err_std": ps["std"], "heading_err_mean": hs["mean"], "heading_err_std": hs["std"]})
    sim["sweep_index"] = which
    sim["sweep_rows"] = rows
    sim["push"], sim["push_step"], sim["mu"], sim["payload"], sim["gain"] = push, push_step, mu, payload, gain
    return res, sim, sc


def trajectories(sim: dict, sc: dict, n_save: int) -> dict:
    """The arrays saved next to metrics.json (trajectories.npz)."""
    t = _traj(sim, sc, n_save)
    for k in ("sweep_index", "push", "push_step", "mu", "payload", "gain"):
        if k in sim:
            t[k] = np.asarray(sim[k])
    if "sweep_rows" in sim:
        t["sweep_names"] = np.asarray([r[0] for r in sim["sweep_rows"]], dtype=np.str_)
        t["sweep_values"] = np.asarray([r[1] for r in sim["sweep_rows"]], np.float64)
    return t
