"""Sim-to-sim gap: one command script in the MJX training env and in the CPU 1 kHz rollout.

`p2p-mjx sim2sim --policy P.npz --commands SCRIPT --mjx` runs the script twice: in CPU MuJoCo
through the deploy controller (p2p_mjx.sim2sim, sensors only, 1 ms PD) and in the MJX env that
trained the policy (one robot, 2 ms physics x decimation, PD on the env's low-passed targets), the
env driven by the same (xi, T) sequence (`P2PEnv.set_script`) with observation/action noise,
randomization and pushes off: the nominal robot in both. Both start at the default pose above the
floor, stand one gait period, then follow the script; each move is scored the same way
(`sim2sim._errors`: final - target in the start pose's frame; final = the end of the standing
periods that follow the move, or its period end when another move follows; after the last command,
`settle` seconds later). The gap per command is CPU - MJX, per axis and in |position| / |heading|.

What differs between the two is what the gap measures: physics step (1 ms vs the env's dt /
substeps), PD rate (1 kHz with the per-tick low-pass vs per physics step), foot postures by
forward kinematics on the controller's own model vs the env's, and float64 numpy vs float32 JAX.
"""
from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import numpy as np

from p2p_mjx.config import EnvConfig
from p2p_mjx.fileio import write_text_atomic
from p2p_mjx.sim2sim import CommandScript, _errors, move_means, rest_entry, target_xy, top_view_axes

AXES = ("x", "y", "heading")


def mjx_config(cfg: EnvConfig) -> EnvConfig:
    """The policy's env config with noise, randomization and pushes off (the nominal robot)."""
    return dataclasses.replace(cfg, noise=dataclasses.replace(cfg.noise, enabled=False),
                               randomization=dataclasses.replace(cfg.randomization, enabled=False, push_velocity=0.0))


def script_arrays(script: CommandScript):
    """(1, K, 3) xi and (1, K) durations of the script's commands, stands as xi = 0."""
    xis = np.array([[c.xi for c in script.commands]], np.float32)
    Ts = np.array([[c.duration for c in script.commands]], np.float32)
    return xis, Ts


def score_poses(script: CommandScript, pose, schedule, fell, contact=None) -> list[dict]:
    """Per command, from one robot's logged poses (T, 3) = (x, y, unwrapped yaw): the record of a
    sim2sim command (error, error_at_period_end, position_error, heading_error, steps, fell), with its
    rules: a command is scored when its period ended before a fall; its rest pose is the end of the
    standing periods after it that ended before the fall (after the last command: the settle time).
    Log index t is the state after t + 1 policy steps; entry k starts at log index schedule[k] - 1, its
    period ends at schedule[k + 1] - 1, and the last log index is the state after the settle time."""
    from p2p_mjx import eval_metrics as M
    n, T_len = len(script.commands), len(pose)
    schedule, pose = [int(v) for v in schedule], np.asarray(pose, np.float64)
    fell = np.asarray(fell) > 0.5
    f = int(np.argmax(fell)) if fell.any() else T_len  # first fallen log index
    end = lambda k: T_len - 1 if k == n else schedule[k + 1] - 1  # noqa: E731 (k = n: after the settle)
    out = []
    for i, c in enumerate(script.commands):
        s, e = schedule[i] - 1, end(i)
        r = {"index": i, "name": c.name, "dx": c.xi[0], "dy": c.xi[1], "dyaw": c.xi[2], "duration": c.duration,
             "standing": c.standing, "steps": M.touchdowns(contact, s, min(e, f)) if contact is not None else None,
             "fell": bool(s < f <= e), "completed": bool(e < f)}
        if s < f:
            r["start"] = [float(v) for v in pose[s]]
        if r["completed"]:
            rest = end(rest_entry(script, i, lambda k: end(k) < f))
            r["error"] = _errors(pose[s], c.xi, pose[rest])
            r["error_at_period_end"] = _errors(pose[s], c.xi, pose[e])
            r["position_error"] = float(math.hypot(r["error"]["x"], r["error"]["y"]))
            r["heading_error"] = abs(r["error"]["heading"])
        out.append(r)
    return out


def run_mjx_script(policy, script: CommandScript, cfg: EnvConfig, seed: int = 0) -> dict:
    """The script in the MJX env (one robot, mjx_config(cfg)): per-command records and a 100 Hz trace."""
    from p2p_mjx import evaluate as E
    cfg = mjx_config(cfg)
    xis, Ts = script_arrays(script)
    dt = cfg.dt
    stand = cfg.commands.gait_period
    sched = E.schedule(Ts, stand, dt)[0]
    n_steps = int(sched[-1] + (E.steps_of(script.settle, dt) if script.settle > 0 else 0))
    moving = np.linalg.norm(xis[0], axis=-1) >= cfg.commands.standing_threshold
    last = int(np.nonzero(moving)[0].max()) if moving.any() else -1
    covered = int(sched[min(last + 2, len(sched) - 1)])  # what simulate() rolls before its tail
    sim = E.simulate(policy, cfg, xis, Ts, seed=seed, stand_s=stand, tail_s=(n_steps - covered) * dt, batch=1)
    assert sim["n_steps"] == n_steps, (sim["n_steps"], n_steps)
    L = {k: v[0] for k, v in sim["logs"].items()}
    cmds = score_poses(script, L["pose"], sched, L["fell"], L["contact"])
    moves = [r for r in cmds if not r["standing"] and "error" in r]
    fell = bool(np.any(L["fell"] > 0.5))
    summary = {"fell": fell, "fell_at_s": (float((np.argmax(L["fell"] > 0.5) + 1) * dt) if fell else None),
               "commands": len(cmds), "moves_scored": len(moves), **move_means(moves)}
    trace = {"t": [float(v) for v in (np.arange(n_steps) + 1) * dt], "x": L["pose"][:, 0].tolist(),
             "y": L["pose"][:, 1].tolist(), "yaw": L["pose"][:, 2].tolist()}
    return {"script": script.source, "summary": summary, "commands": cmds, "trace": trace,
            "options": {"dt": dt, "physics_dt": cfg.physics_dt, "substeps": cfg.substeps, "noise": False,
                        "randomization": False, "seed": seed}}


def compare(cpu: dict, mjx: dict) -> dict:
    """Per command and on average: both errors and CPU - MJX. Means are over the moves both scored."""
    rows = []
    for c, m in zip(cpu["commands"], mjx["commands"]):
        if c["standing"]:
            continue
        row = {"index": c["index"], "name": c["name"], "dx": c["dx"], "dy": c["dy"], "dyaw": c["dyaw"],
               "duration": c["duration"], "cpu": c.get("error"), "mjx": m.get("error"),
               "cpu_steps": c.get("steps"), "mjx_steps": m.get("steps")}
        if c.get("error") and m.get("error"):
            row["gap"] = {a: c["error"][a] - m["error"][a] for a in AXES}
            row["gap_position_error"] = c["position_error"] - m["position_error"]
            row["gap_heading_error"] = c["heading_error"] - m["heading_error"]
        rows.append(row)
    both = [r for r in rows if "gap" in r]
    summ = {"moves": len(rows), "moves_both": len(both), "cpu_fell": cpu["summary"]["fell"],
            "mjx_fell": mjx["summary"]["fell"]}
    if both:
        for side in ("cpu", "mjx"):
            summ[side] = {**{f"abs_{a}": float(np.mean([abs(r[side][a]) for r in both])) for a in AXES},
                          "position": float(np.mean([math.hypot(r[side]["x"], r[side]["y"]) for r in both]))}
        summ["gap"] = {k: summ["cpu"][k] - summ["mjx"][k] for k in summ["cpu"]}
        summ["mean_signed_gap"] = {a: float(np.mean([r["gap"][a] for r in both])) for a in AXES}
    return {"summary": summ, "commands": rows}


def format_gap(g: dict) -> str:
    """Markdown: per-move errors in both simulators and the CPU - MJX difference, then the means."""
    lines = ["| # | name | dx | dy | dyaw | T (s) | MJX x / y / heading | CPU x / y / heading | CPU - MJX x / y / heading |",
             "|---|---|---|---|---|---|---|---|---|"]
    f3 = lambda e: " / ".join(f"{e[a]:+.3f}" for a in AXES) if e else "-"  # noqa: E731
    for r in g["commands"]:
        lines.append(f"| {r['index']} | {r['name']} | {r['dx']:.2f} | {r['dy']:.2f} | {r['dyaw']:.2f} | {r['duration']:.1f} "
                     f"| {f3(r['mjx'])} | {f3(r['cpu'])} | {f3(r.get('gap'))} |")
    s = g["summary"]
    lines.append("")
    if "gap" in s:
        def row(name, d):
            return (f"| {name} | {d['position']:.3f} | {d['abs_x']:.3f} | {d['abs_y']:.3f} | {d['abs_heading']:.3f} |")
        lines += [f"Means over the {s['moves_both']} moves scored in both (of {s['moves']}):", "",
                  "| | position error (m) | abs x (m) | abs y (m) | abs heading (rad) |", "|---|---|---|---|---|",
                  row("MJX (training env, no noise)", s["mjx"]), row("CPU MuJoCo 1 kHz (deploy controller)", s["cpu"]),
                  row("gap (CPU - MJX)", s["gap"]), ""]
    lines.append(f"falls: MJX {'yes' if s['mjx_fell'] else 'no'}, CPU {'yes' if s['cpu_fell'] else 'no'}")
    return "\n".join(lines)


def write_gap_plot(cpu: dict, mjx: dict, path) -> str:
    """Both base trajectories (top view) against the targets, and heading vs time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5))
    for res, lab, col in ((mjx, "MJX env (2 ms, no noise)", "C1"), (cpu, "CPU MuJoCo 1 kHz", "C0")):
        tr = res["trace"]
        ax.plot(tr["x"], tr["y"], "-", color=col, lw=1.3, label=lab)
        bx.plot(tr["t"], tr["yaw"], "-", color=col, lw=1.3, label=lab)
    for r in mjx["commands"]:  # targets from the MJX run's start poses (the CPU run's are in its own plot)
        if r["standing"]:
            continue
        ax.plot(*target_xy(r["start"], r["dx"], r["dy"]), "x", color="C3", ms=7, mew=2)
    ax.plot([], [], "x", color="C3", label="target (from the MJX start pose)")
    top_view_axes(ax)
    bx.set_xlabel("t [s]")
    bx.set_ylabel("yaw [rad] (unwrapped)")
    bx.legend(fontsize=8)
    bx.set_title("heading")
    fig.tight_layout()
    tmp = pathlib.Path(str(path) + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)
    return str(path)


def write_gap(cpu: dict, mjx: dict, out_dir, meta: dict | None = None, plot: bool = True) -> dict:
    """gap.json (the comparison, meta, both runs' per-command records and the MJX run's 100 Hz trace; the
    CPU trace is in sim2sim.json), gap.md and gap.png; atomic writes."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    g = compare(cpu, mjx)
    doc = {"meta": meta or {}, "comparison": g,
           "mjx": mjx,
           "cpu": {k: v for k, v in cpu.items() if k not in ("trace", "outputs")}}
    paths = {}
    for name, text in (("gap.json", json.dumps(doc, indent=1)),
                       ("gap.md", "# Sim-to-sim gap: MJX env vs CPU MuJoCo 1 kHz\n\n" + _meta_md(meta) + format_gap(g) + "\n")):
        write_text_atomic(out / name, text)
        paths[name] = str(out / name)
    if plot:
        paths["gap.png"] = write_gap_plot(cpu, mjx, out / "gap.png")
    return paths


def _meta_md(meta) -> str:
    if not meta:
        return ""
    return "".join(f"- {k}: `{v}`\n" for k, v in meta.items()) + "\n"
