"""`p2p-mjx eval PROTOCOL --policy P.npz|RUN_DIR --out DIR`: the paper's evaluation protocols.

    single      MJX: per duration group, one random displacement then stand (paper Fig. 4)
    continuous  MJX: five consecutive displacements per robot (Table II, Fig. 5)
    hardware    CPU MuJoCo 1 kHz via the deploy controller, noise + delay (Table III, Fig. 6)
    robustness  MJX: error and fall rate vs push, friction, payload, PD gain scale
    all         all four into DIR/<protocol>/ plus DIR/report.md (ours beside the paper's)
    results     `--from EVAL_ALL_DIR`, `--ablation SWEEP_REPORT_DIR` and/or `--gap SIM2SIM_MJX_DIR`:
                regenerate docs/RESULTS.md (no simulation)

Each protocol writes metrics.json, table.md, trajectories.npz and PNG figures into DIR.
"""
from __future__ import annotations

import datetime
import json
import os
import pathlib
import shlex
import subprocess
import sys
import tempfile
import time

from p2p_mjx.errors import UserError

PROTOCOLS = ("single", "continuous", "hardware", "robustness", "all", "results")
SIMULATED = ("single", "continuous", "hardware", "robustness")


def add_arguments(p):
    p.add_argument("protocol", help=f"one of {', '.join(PROTOCOLS)}")
    p.add_argument("--policy", default=None, help="exported .npz policy, or a training run dir (exported on the fly)")
    p.add_argument("--out", default=None, help="output folder")
    p.add_argument("--from", dest="from_dir", default=None, help="results: the `eval all` folder to read")
    p.add_argument("--ablation", default=None, help="results: a `p2p-mjx sweep-report` folder to append")
    p.add_argument("--gap", default=None, help="results: a `p2p-mjx sim2sim --mjx` output folder (gap.md) to append")
    p.add_argument("--note", default=None, help="results: a paragraph under the header (e.g. which policy this is)")
    p.add_argument("--results-md", default="docs/RESULTS.md", help="results: the markdown file to write")
    p.add_argument("--n", type=int, default=1000,
                   help="robots per duration group (single), robots (continuous), robots per value (robustness)")
    p.add_argument("--durations", type=float, nargs="+", default=[0.9, 1.8, 2.7, 3.6],
                   help="single: the groups; continuous: durations drawn per command")
    p.add_argument("--n-cmds", type=int, default=5, help="continuous: consecutive commands per robot (1..5)")
    p.add_argument("--settle", type=float, default=1.0, help="standing time before the rest error is read, s")
    p.add_argument("--stand", type=float, default=0.9, help="initial standing time, s")
    p.add_argument("--batch", type=int, default=4096, help="MJX robots per compiled batch")
    p.add_argument("--traj-robots", type=int, default=200, help="robots whose trajectories are saved (0 = all)")
    p.add_argument("--hw-groups", type=int, default=10, help="hardware: command groups")
    p.add_argument("--hw-durations", type=float, nargs="+", default=[1.8, 3.6], help="hardware: durations")
    p.add_argument("--hw-reps", type=int, default=1, help="hardware: repeats per group and duration")
    p.add_argument("--delay-ms", type=int, default=10,
                   help="hardware: latency of the policy's observations, ms (the PD reads the newest encoders)")
    p.add_argument("--noise-level", type=float, default=None, help="hardware: sensor noise level (default: training's)")
    p.add_argument("--workers", type=int, default=None, help="hardware: CPU processes (default: os.cpu_count())")
    p.add_argument("--robust-duration", type=float, default=1.8, help="robustness: move duration, s")
    for name in ("push", "friction", "payload", "gain"):
        p.add_argument(f"--{name}", type=float, nargs="+", default=None, help=f"robustness: {name} values")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--gin", action="extend", nargs="+", default=[], help="env gin files (default: the policy's own env config)")
    p.add_argument("--gin_param", action="extend", nargs="+", default=[], metavar="K=V")


def _check_args(a):
    if a.protocol not in PROTOCOLS:
        raise UserError(f"unknown protocol {a.protocol!r}; expected one of {', '.join(PROTOCOLS)}")
    if a.protocol == "results":
        if not a.from_dir and not a.ablation and not a.gap:
            raise UserError("results: --from EVAL_ALL_DIR (the output folder of `p2p-mjx eval all`), "
                            "--ablation SWEEP_REPORT_DIR (of `p2p-mjx sweep-report`) or --gap DIR (of "
                            "`p2p-mjx sim2sim --mjx`) is required")
        return
    if a.policy is None:
        raise UserError("--policy is required (an exported .npz, or a training run directory)")
    if a.out is None:
        raise UserError("--out is required (the output folder)")
    for name in ("n", "batch", "hw_groups", "hw_reps", "n_cmds"):
        v = getattr(a, name)
        if v <= 0:
            raise UserError(f"--{name.replace('_', '-')} must be > 0, got {v}")
    if a.n_cmds > 5:
        raise UserError(f"--n-cmds must be at most 5, got {a.n_cmds}")
    if a.traj_robots < 0:
        raise UserError(f"--traj-robots must be >= 0, got {a.traj_robots}")
    if a.workers is not None and a.workers <= 0:
        raise UserError(f"--workers must be > 0, got {a.workers}")
    if a.delay_ms < 0:
        raise UserError(f"--delay-ms must be >= 0, got {a.delay_ms}")
    if a.settle < 0 or a.stand <= 0:
        raise UserError(f"--settle must be >= 0 and --stand > 0 (got {a.settle}, {a.stand})")
    for name in ("durations", "hw_durations"):
        if any(d <= 0 for d in getattr(a, name)):
            raise UserError(f"--{name.replace('_', '-')} must all be > 0, got {getattr(a, name)}")
    if a.robust_duration <= 0:
        raise UserError(f"--robust-duration must be > 0, got {a.robust_duration}")
    gp = 0.9
    bad = [d for d in a.hw_durations if abs(round(d / gp) * gp - d) > 1e-6]
    if bad:
        raise UserError(f"--hw-durations must be multiples of the gait period {gp} s, got {bad}")
    if a.friction and any(v <= 0 for v in a.friction):
        raise UserError(f"--friction values must be > 0, got {a.friction}")
    if a.gain and any(v <= 0 for v in a.gain):
        raise UserError(f"--gain values must be > 0, got {a.gain}")
    if a.push and any(v < 0 for v in a.push):
        raise UserError(f"--push values must be >= 0, got {a.push}")


def load_policy(path, tmpdir: str | None = None):
    """(NumpyPolicy, source): an .npz, or a run dir exported to a temp file; checked against this robot."""
    from p2p_mjx import deploy
    from p2p_mjx.robot import ROBOT_NAME, robot_spec
    p = pathlib.Path(path)
    if p.is_dir():
        if not (p / "config.json").is_file():
            raise UserError(f"{p}: a directory without config.json (expected an exported .npz or a training run dir)")
        from p2p_mjx.export import export_policy
        tmp = pathlib.Path(tmpdir or tempfile.mkdtemp(prefix="p2p_eval_")) / "policy.npz"
        export_policy(p, tmp)
        p = tmp
    pol = deploy.load_policy(p)  # missing file, bad format, other joint order / layout: one UserError
    if pol.robot_name != ROBOT_NAME:
        raise UserError(f"{path}: policy is for robot {pol.robot_name!r}, this evaluation runs {ROBOT_NAME!r}")
    if pol.joint_names != robot_spec().joint_names:
        raise UserError(f"{path}: policy joint order differs from robot {ROBOT_NAME}'s")
    return pol


def _git_commit(here=None) -> str | None:
    """HEAD of the checkout this package runs from (or of `here`), "+dirty" when tracked files differ
    from it, so a result computed with uncommitted code does not claim a commit it did not run."""
    here = pathlib.Path(__file__).resolve().parent if here is None else here
    try:
        git = lambda *a: subprocess.run(["git", *a], capture_output=True, text=True, timeout=10, cwd=here).stdout.strip()
        commit = git("rev-parse", "HEAD") or None
        if commit and git("status", "--porcelain", "--untracked-files=no"):
            commit += "+dirty"
        return commit
    except Exception:
        return None


def _meta(args, env_source: str, device: str) -> dict:
    commit = _git_commit()
    return {"policy": str(args.policy), "command": "p2p-mjx " + shlex.join(getattr(args, "_argv", None) or sys.argv[1:]),
            "commit": commit, "device": device, "versions": software_versions(), "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "env_config_source": env_source}


def host_cpu() -> str:
    """The processor model, its widest vector unit and its core count, for report headers (JAX calls
    every CPU just "cpu"). The vector unit matters: XLA compiles for it, and AVX2 and AVX-512 builds of
    the same rollout can round differently, enough to move a fall or the third decimal of an error."""
    import platform
    model, flags = "", set()
    try:
        with open("/proc/cpuinfo") as f:
            for ln in f:
                if ln.startswith("model name") and not model:
                    model = ln.split(":", 1)[1].strip()
                elif ln.startswith("flags") and not flags:
                    flags = set(ln.split(":", 1)[1].split())
    except OSError:
        pass
    isa = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else ""
    name = model or platform.processor() or platform.machine()
    return f"{name}{f' ({isa})' if isa else ''}, {os.cpu_count()} cores"


def software_versions() -> str:
    """The versions that decide a rollout's numbers, for report headers."""
    from importlib import metadata
    out = []
    for dist in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy"):
        try:
            out.append(f"{dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            out.append(f"{dist} (not installed)")
    return ", ".join(out)


def _jax_device():
    import jax
    d = jax.devices()[0]
    return f"cpu: {host_cpu()}" if d.platform == "cpu" else f"{d.platform}: {d.device_kind}"


def run(args):
    _check_args(args)
    from p2p_mjx import eval_report
    if args.protocol == "results":
        md = eval_report.write_results_md(args.from_dir, args.results_md, ablation_dir=args.ablation,
                                           gap_dir=args.gap, note=args.note)
        print(f"wrote {md}")
        return 0
    pol = load_policy(args.policy)
    from p2p_mjx.deploy import policy_env_config
    if args.gin or args.gin_param:
        from p2p_mjx.config import load_gin
        env_cfg, _ = load_gin(args.gin, args.gin_param)
        env_source = f"gin {args.gin} {args.gin_param}"
        from p2p_mjx.deploy import _check_policy
        from p2p_mjx.robot import robot_spec
        _check_policy(pol, robot_spec(), env_cfg)  # the action pipeline (scales, timing, gait prior) must match
    else:
        env_cfg = policy_env_config(pol)
        env_source = "the policy's own (config_json['env'])" if isinstance(getattr(pol, "config", None), dict) and \
            "env" in pol.config else "EnvConfig defaults"
    out = pathlib.Path(args.out)
    protos = SIMULATED if args.protocol == "all" else (args.protocol,)
    mjx = any(p != "hardware" for p in protos)
    device = _jax_device() if mjx else f"cpu: {host_cpu()} (CPU MuJoCo)"
    meta = _meta(args, env_source, device)
    results = {}
    for proto in protos:
        t0 = time.time()
        res, arrays = _run_protocol(proto, args, pol, env_cfg)
        res.update(meta)
        res["wall_s"] = round(time.time() - t0, 1)
        d = out / proto if args.protocol == "all" else out
        res = eval_report.write_protocol(res, arrays, d)
        results[proto] = res
        print(f"## {proto}\n{eval_report.table(res)}")
        print(json.dumps({"protocol": proto, "wall_s": res["wall_s"], "out": str(d)}))
    if args.protocol == "all":
        p = eval_report.write_all({**meta, "protocol": "all"}, results, out)
        print(f"wrote {p}")
    return 0


def _run_protocol(proto, args, pol, env_cfg):
    if proto == "hardware":
        from p2p_mjx.eval_hardware import hardware
        return hardware(pol, env_cfg, groups=args.hw_groups, durations=tuple(args.hw_durations), reps=args.hw_reps,
                        settle_s=args.settle, delay_ms=args.delay_ms, noise_level=args.noise_level, seed=args.seed,
                        workers=args.workers)
    from p2p_mjx import evaluate as E
    common = dict(stand_s=args.stand, settle_s=args.settle, seed=args.seed, batch=args.batch)
    if proto == "single":
        res, sim, sc = E.single(pol, env_cfg, args.n, tuple(args.durations), **common)
    elif proto == "continuous":
        res, sim, sc = E.continuous(pol, env_cfg, args.n, args.n_cmds, tuple(args.durations), **common)
    else:
        given = {k: getattr(args, k) for k in E.SWEEPS if getattr(args, k) is not None}
        sweeps = given or {k: v[1] for k, v in E.SWEEPS.items()}
        res, sim, sc = E.robustness(pol, env_cfg, args.n, sweeps, args.robust_duration, **common)
    return res, E.trajectories(sim, sc, args.traj_robots)
