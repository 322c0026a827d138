"""Tables, figures and reports of the evaluation protocols (numpy + matplotlib Agg; no JAX).

Each protocol folder gets metrics.json, table.md, trajectories.npz and PNGs; `eval all` adds
report.md (our numbers beside the paper's, REFERENCE.md §10) and an index metrics.json.
`write_results_md` turns an `eval all` folder into docs/RESULTS.md with figures under docs/figures/.
"""
from __future__ import annotations

import json
import os
import pathlib
import re
import shutil

import numpy as np

from p2p_mjx import eval_metrics as M
from p2p_mjx.errors import UserError
from p2p_mjx.fileio import write_text_atomic

DPI = 80
FIGURES = {"single": ("fig4_single.png",), "continuous": ("fig5_tracking.png",),
           "hardware": ("fig6_hardware.png",),
           "robustness": tuple(f"robustness_{k}.png" for k in ("push", "friction", "payload", "gain"))}


def _f(v, nd=3):
    return "-" if v is None else f"{v:.{nd}f}"


def _ms(m, s, nd=3):
    return "-" if m is None else f"{m:.{nd}f} ({_f(s, nd)})"


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    _plt().close(fig)


# ---------------------------------------------------------------------------------- tables
def table(res: dict) -> str:
    return {"single": _table_single, "continuous": _table_continuous, "hardware": _table_hardware,
            "robustness": _table_robustness}[res["protocol"]](res)


def _table_single(res):
    p = M.PAPER["single"]
    rows = ["| T_c (s) | n | pos err mean (std) m | heading err mean (std) rad | falls | covered (gain x, y, yaw) | "
            "steps (min, sched) | settle s (settled) | SPARC |", "|---|---|---|---|---|---|---|---|---|"]
    for g in res["groups"].values():
        rows.append(f"| {g['duration_s']:.1f} | {g['n']} | {_ms(g['pos_err_mean'], g['pos_err_std'])} | "
                    f"{_ms(g['heading_err_mean'], g['heading_err_std'])} | {g['fall_rate']:.3f} | "
                    f"{_f(g.get('covered'), 2)} ({_f(g.get('gain_x'), 2)}, {_f(g.get('gain_y'), 2)}, "
                    f"{_f(g.get('gain_heading'), 2)}) | "
                    f"{_f(g['steps_mean'], 1)} ({_f(g['min_steps_mean'], 1)}, {_f(g['scheduled_steps_mean'], 0)}) | "
                    f"{_f(g['settle_time_mean'], 2)} ({_f(g['settled_frac'], 2)}) | {_f(g['sparc_mean'], 2)} |")
    rows.append(f"| paper | 1000 | < {p['pos_mean_max']} (< {p['pos_std_max']}) | < {p['heading_mean_max']} "
                f"(< {p['heading_std_max']}) | - | - | - | - | - |")
    return "\n".join(rows)


def _table_continuous(res):
    rows = ["| command | x err mean (std) m | y err mean (std) m | heading err mean (std) rad | falls | "
            "steps (min) | SPARC |", "|---|---|---|---|---|---|---|"]
    for c in res["commands"]:
        rows.append(f"| {c['index']} | {_ms(c['x_mean'], c['x_std'])} | {_ms(c['y_mean'], c['y_std'])} | "
                    f"{_ms(c['heading_mean'], c['heading_std'])} | {c['fall_rate']:.3f} | "
                    f"{_f(c['steps_mean'], 1)} ({_f(c['min_steps_mean'], 1)}) | {_f(c['sparc_mean'], 2)} |")
    p = M.PAPER["continuous"]
    rows.append(f"| largest abs mean | {_f(res['largest_abs_mean_x'])} | {_f(res['largest_abs_mean_y'])} | "
                f"{_f(res['largest_abs_mean_heading'])} | {res['fall_rate']:.3f} | - | - |")
    rows.append(f"| paper, largest | {p['x_max']} | {p['y_max']} | {p['heading_max']} | - | - | - |")
    return "\n".join(rows)


def _table_hardware(res):
    rows = ["| T_c (s) | n | abs x err mean (std) m | abs y err mean (std) m | abs heading err mean (std) rad | "
            "falls | steps (min) |", "|---|---|---|---|---|---|---|"]
    for k, r in res["by_duration"].items():
        rows.append(f"| {k} | {r['n']} | {_ms(r['x_abs_mean'], r['x_abs_std'])} | {_ms(r['y_abs_mean'], r['y_abs_std'])} | "
                    f"{_ms(r['heading_abs_mean'], r['heading_abs_std'])} | {r['fall_rate']:.3f} | "
                    f"{_f(r['steps_mean'], 1)} ({_f(r['min_steps_mean'], 1)}) |")
    for k, p in M.PAPER["hardware"].items():
        rows.append(f"| paper (real robot) {k} | 10 | {p['x'][0]} ({p['x'][1]}) | {p['y'][0]} ({p['y'][1]}) | "
                    f"{p['heading'][0]} ({p['heading'][1]}) | - | - |")
    return "\n".join(rows)


def _table_robustness(res):
    rows = ["| sweep | value | n | falls | pos err mean (std) m | heading err mean (std) rad |", "|---|---|---|---|---|---|"]
    for name, sw in res["sweeps"].items():
        for p in sw["points"]:
            rows.append(f"| {name} | {p['value']:g} {sw['unit']} | {p['n']} | {p['fall_rate']:.3f} | "
                        f"{_ms(p['pos_err_mean'], p['pos_err_std'])} | {_ms(p['heading_err_mean'], p['heading_err_std'])} |")
    return "\n".join(rows)


# ---------------------------------------------------------------------------------- figures
def figures(res: dict, arrays: dict, out: pathlib.Path) -> list[str]:
    fn = {"single": _fig_single, "continuous": _fig_continuous, "hardware": _fig_hardware,
          "robustness": _fig_robustness}[res["protocol"]]
    return fn(res, arrays, out)


def _fig_single(res, a, out):
    """Fig. 4: errors vs commanded displacement, one column per duration."""
    plt = _plt()
    Ts = a["Ts"][:, 0]
    xi = a["xis"][:, 0]
    err = a["score_err_rest"][:, 0]
    fell = a["score_fell"][:, 0]
    groups = res["durations"]
    fig, axes = plt.subplots(2, len(groups), figsize=(3.2 * len(groups), 5.6), squeeze=False)
    for j, T in enumerate(groups):
        g = np.isclose(Ts, T) & ~fell
        ax, bx = axes[0, j], axes[1, j]
        sc = ax.scatter(xi[g, 0], xi[g, 1], c=np.linalg.norm(err[g, :2], axis=-1), s=6, cmap="viridis", vmin=0)
        fig.colorbar(sc, ax=ax, label="|pos err| m")
        ax.set_title(f"T_c = {T:.1f} s ({g.sum()} robots)", fontsize=9)
        ax.set_xlabel("commanded dx m")
        ax.set_ylabel("commanded dy m")
        bx.scatter(xi[g, 2], np.abs(err[g, 2]), s=5, color="C1")
        bx.set_xlabel("commanded dyaw rad")
        bx.set_ylabel("|heading err| rad")
    fig.suptitle("single point-to-point: error vs commanded displacement", fontsize=10)
    p = out / FIGURES["single"][0]
    _save(fig, p)
    return [p.name]


def _fig_continuous(res, a, out):
    """Fig. 5: one robot's base x, y, heading vs the env's targets over time."""
    plt = _plt()
    i = 0
    dt = float(a["dt"])
    P, ph, thh = a["traj_pose"][i], a["traj_p_hat"][i], a["traj_th_hat"][i]
    pe, the = a["traj_p_end"][i], a["traj_th_end"][i]
    t = (np.arange(len(P)) + 1) * dt
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for ax, y, ref, end, lab in ((axes[0], P[:, 0], ph[:, 0], pe[:, 0], "x m"), (axes[1], P[:, 1], ph[:, 1], pe[:, 1], "y m"),
                                 (axes[2], P[:, 2], thh, the, "heading rad")):
        ax.plot(t, y, color="C0", lw=1.5, label="base")
        ax.plot(t, ref, color="C2", lw=1, ls="--", label="reference (p_hat)")
        ax.plot(t, end, color="C3", lw=1, ls=":", label="command target (p_end)")
        ax.set_ylabel(lab)
        for s in a["schedule"][i][:-1]:
            ax.axvline(s * dt, color="0.8", lw=0.6)
    fell = np.nonzero(a["traj_fell"][i] > 0.5)[0]
    if len(fell):
        for ax in axes:
            ax.axvline(t[fell[0]], color="r", lw=1.2)
    axes[0].legend(fontsize=7, ncol=3)
    axes[2].set_xlabel("t s")
    fig.suptitle("continuous point-to-point: robot 0 (grey lines: command starts"
                 + (f"; red: FELL at {t[fell[0]]:.2f} s)" if len(fell) else ")"), fontsize=10)
    p = out / FIGURES["continuous"][0]
    _save(fig, p)
    return [p.name]


def _fig_hardware(res, a, out):
    """Fig. 6: base paths of each group from its start, with targets; abs errors per axis."""
    plt = _plt()
    durs = res["durations"]
    fig, axes = plt.subplots(1, len(durs) + 1, figsize=(4 * (len(durs) + 1), 4), squeeze=False)
    axes = axes[0]
    for j, T in enumerate(durs):
        ax = axes[j]
        for i in np.nonzero(np.isclose(a["T"], T))[0]:
            n = int(a["trace_len"][i])
            x, y, yaw, cmd = (a[f"trace_{k}"][i, :n] for k in ("x", "y", "yaw", "cmd"))
            st = np.nonzero(cmd == 0)[0]
            if len(st) == 0:
                continue
            s0 = np.array([x[st[0]], y[st[0]], yaw[st[0]]])
            c, s = np.cos(s0[2]), np.sin(s0[2])
            rel = np.stack([c * (x - s0[0]) + s * (y - s0[1]), -s * (x - s0[0]) + c * (y - s0[1])], -1)[st[0]:]
            ln, = ax.plot(rel[:, 0], rel[:, 1], lw=1, color="r" if a["fell"][i] else None)
            ax.plot(a["xi"][i, 0], a["xi"][i, 1], "x", color=ln.get_color(), ms=7)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"T_c = {T:.1f} s (x: targets; start frame)", fontsize=9)
        ax.set_xlabel("x m")
        ax.set_ylabel("y m")
    bx = axes[-1]
    w = 0.8 / len(durs)
    for j, T in enumerate(durs):
        r = res["by_duration"][f"{T:.1f}"]
        vals = [r[f"{k}_abs_mean"] or 0.0 for k in ("x", "y", "heading")]
        errs = [r[f"{k}_abs_std"] or 0.0 for k in ("x", "y", "heading")]
        bx.bar(np.arange(3) + j * w, vals, w, yerr=errs, label=f"ours {T:.1f} s", alpha=0.8)
        pp = M.PAPER["hardware"].get(f"{T:.1f}")
        if pp:
            bx.plot(np.arange(3) + j * w, [pp[k][0] for k in ("x", "y", "heading")], "k_", ms=14, mew=2)
    bx.plot([], [], "k_", ms=14, mew=2, label="paper (real robot)")
    bx.set_xticks(np.arange(3) + w * (len(durs) - 1) / 2, ["|x| m", "|y| m", "|heading| rad"])
    bx.legend(fontsize=7)
    bx.set_title("mean (std) abs error", fontsize=9)
    fig.suptitle("hardware-style sim2sim (1 kHz, noise + delay)", fontsize=10)
    p = out / FIGURES["hardware"][0]
    _save(fig, p)
    return [p.name]


def _fig_robustness(res, a, out):
    plt = _plt()
    names = []
    for name, sw in res["sweeps"].items():
        pts = sw["points"]
        v = np.array([p["value"] for p in pts])
        m = np.array([np.nan if p["pos_err_mean"] is None else p["pos_err_mean"] for p in pts])
        s = np.array([np.nan if p["pos_err_std"] is None else p["pos_err_std"] for p in pts])
        fr = np.array([p["fall_rate"] for p in pts])
        fig, ax = plt.subplots(figsize=(5, 3.4))
        ax.errorbar(v, m, yerr=s, marker="o", color="C0", capsize=3)
        ax.set_xlabel(f"{name} ({sw['unit']})" if sw["unit"] else name)
        ax.set_ylabel("pos err at rest m (non-fallen)", color="C0")
        bx = ax.twinx()
        bx.plot(v, fr, "s--", color="C3")
        bx.set_ylim(-0.02, 1.02)
        bx.set_ylabel("fall rate", color="C3")
        ax.set_title(f"robustness: {name}", fontsize=10)
        p = out / f"robustness_{name}.png"
        _save(fig, p)
        names.append(p.name)
    return names


# ---------------------------------------------------------------------------------- outputs
def write_protocol(res: dict, arrays: dict, out_dir) -> dict:
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / "trajectories.npz", **arrays)
    res = {**res, "figures": figures(res, arrays, out)}
    (out / "metrics.json").write_text(json.dumps(M.clean(res), indent=1))
    (out / "table.md").write_text(table(res) + "\n")
    return res


DEFINITIONS = """\
Definitions (p2p_mjx/eval_metrics.py):

- **Error**: final pose minus target, x/y in the frame of the command's start pose, heading unwrapped;
  target = start pose + commanded displacement. *single*, *hardware*, *robustness*: read at rest, `settle` s
  after the command's period ends (the robot stands meanwhile); *continuous*: read at each command's period
  end (the next command's start), signed. Fallen robots are excluded from error statistics and counted in
  the fall rate (fall = the training termination: base below 0.6 m, tilt over 1 rad or a leg link near the
  ground, any time up to the reading).
- **Steps taken**: foot touch-downs = rising edges of the per-foot contact flag, both feet, from the command's
  start to the reading. **Minimum steps** = ceil(max(|dx|/s_x, |dy|/s_y, |dyaw|/s_yaw)) with s_* the largest
  per-step displacement training asks for, velocity-range bound x T_g/2 (s_x: forward or backward bound by
  the sign of dx). **Scheduled** = 2 T_c / T_g (the gait clock's steps).
- **Time to settle**: after the period end, the time until the last sample with base horizontal speed >=
  {speed} m/s, within the settle window; "settled" = fraction that got below it within the window.
- **Smoothness**: SPARC (spectral arc length) of the base horizontal speed over the command (to the reading),
  fc = 10 Hz, amplitude threshold 0.05; closer to 0 is smoother.
"""


def render_report(index: dict, results: dict, link) -> str:
    """Markdown report; `link(protocol, png_name)` gives the relative path of a figure."""
    lines = ["## Setup", "", f"- policy: `{index.get('policy')}`", f"- command: `{index.get('command')}`",
             f"- commit: `{index.get('commit')}`, device: {index.get('device')}, date: {index.get('date')}",
             *([f"- versions: {index['versions']}"] if index.get("versions") else []),
             f"- env config: {index.get('env_config_source')}", ""]
    titles = {"single": "Single point-to-point (paper Fig. 4, Section V)",
              "continuous": "Continuous point-to-point (paper Table II, Fig. 5)",
              "hardware": "Hardware-style sim2sim (paper Table III, Fig. 6)",
              "robustness": "Robustness sweeps (not in the paper)"}
    for proto in ("single", "continuous", "hardware", "robustness"):
        if proto not in results:
            continue
        r = results[proto]
        lines += [f"## {titles[proto]}", ""]
        if proto == "single":
            lines.append(f"{r['n_per_group']} robots per duration group; errors {r['settle_s']} s after the move; "
                         f"randomization {'on' if r['randomization'] else 'off'}, noise {'on' if r['noise'] else 'off'}. "
                         "Paper: mean < 0.11 m and < 0.036 rad, std < 0.065 m and < 0.025 rad.")
        elif proto == "continuous":
            lines.append(f"{r['n']} robots, {r['n_cmds']} consecutive random displacements each (durations from "
                         f"{r['durations']}); signed errors at each period end in that command's start frame; "
                         f"final rest abs error x {_f(r['final_rest']['x'])} m, y {_f(r['final_rest']['y'])} m, "
                         f"heading {_f(r['final_rest']['heading'])} rad.")
        elif proto == "hardware":
            lines.append(f"CPU MuJoCo 1 kHz through the deploy controller; {r['groups']} command groups x "
                         f"{r['reps']} repeats per duration; sensor noise on (level "
                         f"{r['noise_level'] if r['noise_level'] is not None else 'default'}), delay {r['delay_ms']} ms; "
                         f"errors {r['settle_s']} s after the move. The paper's numbers are from the real robot.")
        else:
            lines.append(f"{r['n_per_value']} robots per value, one random displacement at {r['duration_s']} s; "
                         "push = base velocity change (random direction) mid-move; friction on feet and floor; "
                         "payload added to the nominal base mass; gain scales kp and kd. Others as the env samples them.")
        lines += ["", table(r), ""]
        for png in r.get("figures", []):
            lines += [f"![{proto} {png}]({link(proto, png)})", ""]
    lines += [DEFINITIONS.format(speed=M.SETTLE_SPEED)]
    return "\n".join(lines)


def write_all(index: dict, results: dict, out_dir) -> pathlib.Path:
    out = pathlib.Path(out_dir)
    (out / "metrics.json").write_text(json.dumps(M.clean({**index, "protocols": results}), indent=1))
    text = "# Evaluation report\n\n" + render_report(index, results, lambda proto, png: f"{proto}/{png}")
    p = out / "report.md"
    p.write_text(text)
    return p


def write_results_md(eval_dir=None, results_md="docs/RESULTS.md", fig_dir=None, ablation_dir=None,
                     gap_dir=None, note: str | None = None) -> pathlib.Path:
    """docs/RESULTS.md from an `eval all` folder: header (command, commit, device, date), the report
    with links to copies of its PNGs under docs/figures/ (relative to RESULTS.md); then, with
    `gap_dir` (a `p2p-mjx sim2sim --mjx` folder), its gap.md with gap.png copied as
    figures/sim2sim_gap.png; then, with `ablation_dir` (a `p2p-mjx sweep-report` folder), that report
    with its PNGs copied as figures/ablation_<png>. Any may be missing, not all; `note` is a paragraph
    under the header. Nothing is computed here: every number comes from the folders' files."""
    if eval_dir is None and ablation_dir is None and gap_dir is None:
        raise UserError("results: give an `eval all` folder (--from), a sweep-report folder (--ablation) or a "
                        "`sim2sim --mjx` folder (--gap)")
    md = pathlib.Path(results_md)
    figs = pathlib.Path(fig_dir) if fig_dir else md.parent / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    figrel = pathlib.Path(os.path.relpath(figs.resolve(), md.parent.resolve())).as_posix()
    head = ["# Results", "", "Generated by `p2p_mjx.eval_report.write_results_md` (`p2p-mjx eval results`); "
            "do not edit by hand.", ""]
    if note:
        head += [note.strip(), ""]
    body = []
    if eval_dir is not None:
        src = pathlib.Path(eval_dir)
        idx_path = src / "metrics.json"
        if not idx_path.is_file():
            raise UserError(f"{src}: no metrics.json (not the output folder of `p2p-mjx eval all`)")
        index = json.loads(idx_path.read_text())
        if index.get("protocol") != "all" or "protocols" not in index:
            raise UserError(f"{idx_path}: not written by `p2p-mjx eval all` (protocol {index.get('protocol')!r})")
        results = index.pop("protocols")
        for proto, r in results.items():
            for png in r.get("figures", []):
                f = src / proto / png
                if not f.is_file():
                    raise UserError(f"{f}: figure listed in metrics.json is missing")
                shutil.copyfile(f, figs / f"{proto}_{png}")
        head += [f"- command: `{index.get('command')}`", f"- commit: `{index.get('commit')}`",
                 f"- device: {index.get('device')}", f"- date: {index.get('date')}",
                 *([f"- versions: {index['versions']}"] if index.get("versions") else []), ""]
        body.append(render_report(index, results, lambda proto, png: f"{figrel}/{proto}_{png}"))
    else:
        head += ["No evaluation of a default policy yet (`p2p-mjx eval all` of one, then `--from` its folder).", ""]
    if gap_dir is not None:
        body.append(_gap_section(pathlib.Path(gap_dir), figs, figrel))
    if ablation_dir is not None:
        body.append(_ablation_section(pathlib.Path(ablation_dir), figs, figrel))
    md.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(md, "\n".join(head) + "\n" + "\n".join(body))
    return md


def _gap_section(src: pathlib.Path, figs: pathlib.Path, figrel: str) -> str:
    """A `sim2sim --mjx` folder's gap.md one heading level down, with gap.png as figures/sim2sim_gap.png."""
    md = src / "gap.md"
    if not md.is_file():
        raise UserError(f"{src}: no gap.md (not the output folder of `p2p-mjx sim2sim --mjx`)")
    text = re.sub(r"^#", "##", md.read_text(), flags=re.M)
    if (src / "gap.png").is_file():
        shutil.copyfile(src / "gap.png", figs / "sim2sim_gap.png")
        text += f"\n![sim-to-sim gap]({figrel}/sim2sim_gap.png)\n"
    return text + "\n"


def _ablation_section(src: pathlib.Path, figs: pathlib.Path, figrel: str) -> str:
    """A sweep-report folder's report.md one heading level down, its PNGs copied as figures/ablation_*."""
    rep = src / "report.md"
    if not rep.is_file():
        raise UserError(f"{src}: no report.md (not the output folder of `p2p-mjx sweep-report`)")
    text = rep.read_text()
    for png in re.findall(r"\]\(([^)/]+\.png)\)", text):
        f = src / png
        if not f.is_file():
            raise UserError(f"{f}: figure linked from {rep} is missing")
        shutil.copyfile(f, figs / f"ablation_{png}")
        text = text.replace(f"]({png})", f"]({figrel}/ablation_{png})")
    return re.sub(r"^#", "##", text, flags=re.M) + "\n"
