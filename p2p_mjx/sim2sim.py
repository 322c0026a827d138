"""`p2p-mjx sim2sim`: hardware-style CPU MuJoCo rollout of an exported policy (no JAX).

The simulator runs at 1 ms (a copy of the training model with opt.timestep = 0.001, everything else
as in robot_xml) and hands the P2PController (p2p_mjx.deploy) sensors only: joint encoders, IMU
orientation and gyro (read from qpos/qvel; the imu site sits at the base origin, unrotated), with
optional Gaussian noise and a latency of the policy's observations (the 1 kHz PD reads the newest
encoders, as a motor driver's loop would). Ground truth (base pose, contacts) is read only here, by
the evaluator, to score each command.

Command script (JSON, or YAML when PyYAML is installed):

    {"commands": [
        {"stand": 0.9},                                              # stand still 0.9 s
        {"dx": 0.6, "dy": 0.0, "dyaw": 0.0, "duration": 1.8},      # one displacement
        {"dx": 0.4, "dyaw": 0.5, "duration": 2.7, "name": "arc"},  # omitted dx/dy/dyaw = 0
        ...],
     "settle": 1.0}                                                   # optional, s (default 1.0)

A top-level list is accepted as the "commands" list. dx, dy (m) and dyaw (rad) are the displacement
in the robot's frame at the start of that command; duration (s) must be a positive multiple of the
gait period (0.9 s; training used 0.9, 1.8, 2.7, 3.6). Consecutive moves run in continuous mode.
The robot first stands one gait period; after the script it stands `settle` s.

Scoring, per command: target = start pose (the ground-truth base pose when the controller starts
that command) + its displacement. The final pose is taken at the end of the command's period, or,
when standing periods follow it (or it is the last command), at the end of those (the robot has come
to rest). Errors (x, y in the start pose's frame, heading) = final - target; also reported at the end
of the period itself. Steps = foot touch-downs (rising edges of foot-floor normal force > 5 N after at
least 20 ms in the air, sampled every 2 ms) during the command's period. A fall (base below 0.6 m, tilt over 1 rad, or a
leg link near the ground, as in training) ends the rollout.

Trace (result["trace"]): at every policy tick the state the controller saw at that tick (time t =
k ms, before the tick's physics step; at a command's first tick this is its start pose), then one
last entry with the final state (the rest pose of the last command, or the state at a fall).

`--mjx` also runs the script in the MJX training env and writes the sim-to-sim gap (p2p_mjx.sim_gap;
that part imports JAX).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import shutil
import subprocess
import time

import mujoco
import numpy as np

from p2p_mjx.config import EnvConfig, NoiseConfig
from p2p_mjx.deploy import (DEFAULT_POLICY, TICK_DT, P2PController, Sensors, StandInPolicy, benchmark_tick, load_policy,
                            policy_env_config)
from p2p_mjx.errors import UserError
from p2p_mjx.fileio import write_text_atomic
from p2p_mjx.geometry import rot_z
from p2p_mjx.robot import hold_pd, load_model, robot_spec

TRAINED_DURATIONS = (0.9, 1.8, 2.7, 3.6)
_MOVE_KEYS = {"dx", "dy", "dyaw", "duration", "name"}
_STAND_KEYS = {"stand", "name"}


# ---------------------------------------------------------------------------------- the script
@dataclasses.dataclass(frozen=True)
class Command:
    xi: tuple[float, float, float]
    duration: float
    name: str = ""

    @property
    def standing(self) -> bool:
        return float(np.linalg.norm(self.xi)) < 1e-3


@dataclasses.dataclass(frozen=True)
class CommandScript:
    commands: tuple[Command, ...]
    settle: float = 1.0
    source: str = "<script>"
    warnings: tuple[str, ...] = ()

    @property
    def duration(self) -> float:
        return sum(c.duration for c in self.commands)


def _num(v, where):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise UserError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def parse_script(doc, source: str = "<script>", cfg: EnvConfig = EnvConfig()) -> CommandScript:
    """Validate a parsed script document; every error names the source, the index and the field."""
    cc = cfg.commands
    if isinstance(doc, list):
        doc = {"commands": doc}
    if not isinstance(doc, dict):
        raise UserError(f"{source}: expected an object with a \"commands\" list, got {type(doc).__name__}")
    unknown = set(doc) - {"commands", "settle"}
    if unknown:
        raise UserError(f"{source}: unknown top-level keys {sorted(unknown)} (expected \"commands\", \"settle\")")
    if "commands" not in doc:
        raise UserError(f"{source}: missing \"commands\" (a list of moves and stands)")
    items = doc["commands"]
    if not isinstance(items, list) or not items:
        raise UserError(f"{source}: \"commands\" must be a non-empty list")
    settle = _num(doc.get("settle", 1.0), f"{source}: settle")
    if settle < 0:
        raise UserError(f"{source}: settle: expected >= 0 s, got {settle}")
    out, warns = [], []
    for i, it in enumerate(items):
        at = f"{source}: commands[{i}]"
        if not isinstance(it, dict):
            raise UserError(f"{at}: expected an object like {{\"dx\": 0.5, \"duration\": 1.8}} or {{\"stand\": 0.9}}, got {it!r}")
        name = it.get("name", "")
        if not isinstance(name, str):
            raise UserError(f"{at}.name: expected a string, got {name!r}")
        if "stand" in it:
            extra = set(it) - _STAND_KEYS
            if extra:
                raise UserError(f"{at}: a stand takes only \"stand\" (seconds) and \"name\", got also {sorted(extra)}")
            T = _num(it["stand"], f"{at}.stand")
            if T < cfg.dt:
                raise UserError(f"{at}.stand: expected a duration >= {cfg.dt} s, got {T}")
            out.append(Command((0.0, 0.0, 0.0), T, name or "stand"))
            continue
        extra = set(it) - _MOVE_KEYS
        if extra:
            raise UserError(f"{at}: unknown keys {sorted(extra)} (a move has dx, dy, dyaw, duration, name; "
                            f"a stand has stand)")
        if "duration" not in it:
            raise UserError(f"{at}.duration: missing (seconds, a multiple of {cc.gait_period})")
        T = _num(it["duration"], f"{at}.duration")
        k = round(T / cc.gait_period)
        if T <= 0 or k < 1 or abs(k * cc.gait_period - T) > 1e-6:
            raise UserError(f"{at}.duration: expected a positive multiple of the gait period {cc.gait_period} s "
                            f"(trained: {', '.join(map(str, TRAINED_DURATIONS))}), got {T}")
        xi = tuple(_num(it.get(f, 0.0), f"{at}.{f}") for f in ("dx", "dy", "dyaw"))
        if not any(abs(T - d) < 1e-6 for d in TRAINED_DURATIONS):
            warns.append(f"commands[{i}]: duration {T} s is outside the trained set {TRAINED_DURATIONS}")
        for f, v, (lo, hi) in zip(("dx", "dy", "dyaw"), xi, (cc.vx_range, cc.vy_range, cc.wz_range)):
            if not lo * T - 1e-9 <= v <= hi * T + 1e-9:
                warns.append(f"commands[{i}].{f}: {v} is outside the trained range [{lo * T:.3g}, {hi * T:.3g}] "
                             f"for {T} s")
        out.append(Command(xi, T, name or f"move{i}"))
    return CommandScript(tuple(out), settle, source, tuple(warns))


def load_script(path, cfg: EnvConfig = EnvConfig()) -> CommandScript:
    p = pathlib.Path(path)
    if not p.is_file():
        raise UserError(f"{p}: command script not found")
    text = p.read_text()
    if p.suffix.lower() in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise UserError(f"{p}: YAML scripts need PyYAML (pip install pyyaml), or write the script as JSON") from None
        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise UserError(f"{p}: not valid YAML ({' '.join(str(e).split())})") from None
    else:
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as e:
            raise UserError(f"{p}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    return parse_script(doc, str(p), cfg)


# ---------------------------------------------------------------------------------- the simulator
@dataclasses.dataclass(frozen=True)
class SimOptions:
    noise: bool = False
    noise_level: float | None = None  # None: cfg.noise.level
    delay_ms: int = 0  # sensor -> controller latency, whole ticks
    seed: int = 0
    video: str | None = None  # MP4 path
    video_fps: int = 30


class SensorModel:
    """Encoders and IMU from the simulator state, with the training observation noise (std = scale x
    level, in physical units: q 0.03 rad, dq 0.01/0.05 rad/s, gyro 0.03/0.2 rad/s, x3 on the ankles,
    roll/pitch 0.015 rad as a small tilt of the IMU quaternion) and a delay of whole ticks."""

    def __init__(self, noise_cfg: NoiseConfig, enabled: bool, level: float | None, delay: int, seed: int):
        spec = robot_spec()
        lv = noise_cfg.level if level is None else level
        f = spec.obs_noise_joint_factor
        self.std_q = noise_cfg.q * lv * f
        self.std_dq = noise_cfg.dq / 0.05 * lv * f
        self.std_w = noise_cfg.omega / 0.2 * lv
        self.std_rp = noise_cfg.roll_pitch * lv
        self.enabled = enabled
        self.rng = np.random.default_rng(seed)
        self.buf = []
        self.delay = int(delay)

    def read(self, d: mujoco.MjData) -> tuple[Sensors, Sensors]:
        """(newest, `delay` ticks older) readings, the same noisy sample buffered: the PD acts on the
        first, the policy sees the second."""
        if not self.enabled and self.delay <= 0:  # the controller does not keep the arrays: views do
            s = Sensors(d.qpos[7:], d.qvel[6:], d.qpos[3:7], d.qvel[3:6])
            return s, s
        q, dq = d.qpos[7:].copy(), d.qvel[6:].copy()
        quat, w = d.qpos[3:7].copy(), d.qvel[3:6].copy()
        if self.enabled:
            r = self.rng
            q += r.normal(0, 1, 12) * self.std_q
            dq += r.normal(0, 1, 12) * self.std_dq
            w += r.normal(0, 1, 3) * self.std_w
            rr, pp = r.normal(0, self.std_rp, 2)
            tilt = np.array([1.0, 0.5 * rr, 0.5 * pp, 0.0])
            tilt /= np.linalg.norm(tilt)
            out = np.empty(4)
            mujoco.mju_mulQuat(out, quat, tilt)
            quat = out
        s = Sensors(q, dq, quat, w)
        if self.delay <= 0:
            return s, s
        self.buf.append(s)
        if len(self.buf) > self.delay + 1:
            self.buf.pop(0)
        return s, self.buf[0]


class GroundTruth:
    """What the evaluator reads from the simulator: base pose with unwrapped yaw, falls, foot contacts."""

    def __init__(self, m: mujoco.MjModel, cfg: EnvConfig):
        spec = robot_spec()
        self.m, self.cfg = m, cfg
        self.feet = [int(g) for g in spec.foot_geom_ids]
        self.floor = int(spec.floor_geom_id)
        self.fall_bodies = spec.fall_body_ids
        self.yaw = 0.0
        self._f = np.zeros(6)
        self.air_ticks = [0, 0]
        self.in_contact = [False, False]

    def update_yaw(self, d):
        w, x, y, z = d.qpos[3:7]
        dy = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) - self.yaw
        self.yaw += math.atan2(math.sin(dy), math.cos(dy))
        return self.yaw

    def fell(self, d) -> bool:
        c = self.cfg
        w, x, y, z = d.qpos[3:7]
        tilt = math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y))))  # angle of the base z-axis to world z
        low = d.xpos[self.fall_bodies, 2].min() < c.fall_body_height
        return bool(d.qpos[2] < c.min_base_height or tilt > c.max_tilt or low)

    def foot_forces(self, d) -> np.ndarray:
        f = [0.0, 0.0]
        n = d.ncon
        if n:
            geom = d.contact.geom[:n]
            for i in range(n):
                g1, g2 = int(geom[i, 0]), int(geom[i, 1])
                if g1 != self.floor and g2 != self.floor:
                    continue
                other = g2 if g1 == self.floor else g1
                if other in self.feet:
                    mujoco.mj_contactForce(self.m, d, i, self._f)
                    f[self.feet.index(other)] += self._f[0]
        return f

    def touchdowns(self, d, min_air_samples: int = 10) -> int:
        """Touch-downs since the last call (called every 2 ms): contact rising edges (normal force >
        threshold) after >= min_air_samples calls (20 ms) in the air, summed over the feet."""
        f = self.foot_forces(d)
        n = 0
        for k in (0, 1):
            c = f[k] > self.cfg.contact_force_threshold
            if c and not self.in_contact[k] and self.air_ticks[k] >= min_air_samples:
                n += 1
            self.air_ticks[k] = 0 if c else self.air_ticks[k] + 1
            self.in_contact[k] = c
        return n


def make_model(cfg: EnvConfig = EnvConfig()) -> mujoco.MjModel:
    m = load_model()
    m.opt.timestep = TICK_DT
    return m


def initial_data(m, cfg: EnvConfig) -> mujoco.MjData:
    d = mujoco.MjData(m)
    d.qpos[:] = robot_spec().default_qpos_full()
    d.qpos[2] += cfg.reset_height_offset  # as the training reset
    mujoco.mj_forward(m, d)
    return d


def _pose(d, gt: GroundTruth):
    return np.array([d.qpos[0], d.qpos[1], gt.yaw])


def _errors(start, target_xi, pose):
    """Final - target, x/y in the start pose's frame, heading unwrapped."""
    R = rot_z(start[2])[:2, :2]
    target_xy = start[:2] + R @ np.asarray(target_xi[:2])
    e = R.T @ (pose[:2] - target_xy)
    return {"x": float(e[0]), "y": float(e[1]), "heading": float(pose[2] - (start[2] + target_xi[2]))}


def run_sim2sim(policy, script: CommandScript, cfg: EnvConfig = EnvConfig(), opts: SimOptions = SimOptions(),
                log=None) -> dict:
    """Roll the controller through the script in CPU MuJoCo at 1 kHz; per-command errors and a trace."""
    m = make_model(cfg)
    d = initial_data(m, cfg)
    ctrl = P2PController(policy, cfg=cfg)
    ctrl.reset(stand_duration=cfg.commands.gait_period)
    ctrl.queue_commands([(c.xi, c.duration) for c in script.commands])
    sensors = SensorModel(cfg.noise, opts.noise, opts.noise_level, opts.delay_ms, opts.seed)
    gt = GroundTruth(m, cfg)
    renderer, frames, video_note = _open_video(m, opts)

    n_cmd = len(script.commands)
    total = cfg.commands.gait_period + script.duration + script.settle
    n_ticks = int(round(total / TICK_DT))
    starts = [None] * n_cmd  # ground-truth pose when command i starts
    ends = [None] * n_cmd  # ... when its period ends
    steps = np.zeros(n_cmd, int)
    trace = {"t": [], "x": [], "y": [], "yaw": [], "cmd": []}
    fell_at, fell_cmd = None, None
    wall0 = time.perf_counter()
    cur = -1  # index of the running script command (-1: the initial stand, n_cmd: after the script)
    frame_every = max(int(round(1.0 / (opts.video_fps * TICK_DT))), 1)
    dec = ctrl.decimation
    for k in range(n_ticks):
        policy_tick = k % dec == 0
        if policy_tick:  # shifts happen only here; 10 ms is ample for unwrapping the yaw
            gt.update_yaw(d)
            shifts_before = ctrl.clock.shifts
        newest, seen = sensors.read(d)
        tau = ctrl.tick(newest, policy_sensors=seen)
        if policy_tick and ctrl.clock.shifts != shifts_before:  # a new period starts at this state
            pose = _pose(d, gt)
            if 0 <= cur < n_cmd:
                ends[cur] = pose
            cur += 1
            if cur < n_cmd:
                starts[cur] = pose
        if policy_tick:  # the state at time k * TICK_DT, which the controller just saw (= starts[cur] at a shift)
            trace["t"].append(k * TICK_DT)
            trace["x"].append(float(d.qpos[0]))
            trace["y"].append(float(d.qpos[1]))
            trace["yaw"].append(gt.yaw)
            trace["cmd"].append(cur)
        d.ctrl[:] = tau
        mujoco.mj_step(m, d)
        if k % 2 == 1 and gt.touchdowns(d) and 0 <= cur < n_cmd:  # contacts every 2 ms, as in training
            steps[cur] += 1
        if policy_tick:
            if gt.fell(d):
                fell_at, fell_cmd = (k + 1) * TICK_DT, cur
                break
        if renderer is not None and k % frame_every == 0:
            frames.append(_render(renderer, d))
    wall = time.perf_counter() - wall0
    n_policy = len(trace["t"])
    gt.update_yaw(d)
    final_pose = _pose(d, gt)
    for key, v in zip(("t", "x", "y", "yaw", "cmd"), ((k + 1) * TICK_DT, *final_pose.tolist(), cur)):
        trace[key].append(v)  # the trace ends with the final (rest) state
    if fell_at is None and 0 <= cur < n_cmd and ends[cur] is None:
        ends[cur] = final_pose

    results = []
    for i, c in enumerate(script.commands):
        r = {"index": i, "name": c.name, "dx": c.xi[0], "dy": c.xi[1], "dyaw": c.xi[2], "duration": c.duration,
             "standing": c.standing, "steps": int(steps[i]), "fell": fell_cmd == i,
             "completed": ends[i] is not None and not (fell_at is not None and fell_cmd is not None and fell_cmd <= i)}
        if starts[i] is not None:
            r["start"] = starts[i].tolist()
        if starts[i] is not None and r["completed"]:
            # rest pose: the end of the following standing periods (the settle stand after the last)
            j = rest_entry(script, i, lambda k: fell_at is None if k == n_cmd else ends[k] is not None)
            rest = final_pose if j == n_cmd else ends[j]
            r["error"] = _errors(starts[i], c.xi, rest)
            r["error_at_period_end"] = _errors(starts[i], c.xi, ends[i])
            e = r["error"]
            r["position_error"] = float(math.hypot(e["x"], e["y"]))
            r["heading_error"] = abs(e["heading"])
        results.append(r)
    moves = [r for r in results if not r["standing"] and "error" in r]
    summary = {
        "fell": fell_at is not None, "fell_at_s": fell_at, "commands": n_cmd, "moves_scored": len(moves),
        **move_means(moves),
        "sim_time_s": n_policy * ctrl.dt, "wall_time_s": wall,
        "real_time_factor": (n_policy * ctrl.dt) / wall if wall > 0 else None,
    }
    out = {"script": script.source, "warnings": list(script.warnings), "summary": summary, "commands": results,
           "trace": trace, "options": {**dataclasses.asdict(opts), "timestep": TICK_DT,
                                       "pd_lowpass_per_tick": ctrl.lowpass}}
    if opts.video:
        out["video"] = _close_video(renderer, frames, opts, video_note)
    return out


# ---------------------------------------------------------------------------------- outputs
def _open_video(m, opts: SimOptions):
    if not opts.video:
        return None, None, None
    try:  # MUJOCO_GL=egl (set by the CLI for --video) or osmesa picks an offscreen context
        r = mujoco.Renderer(m, 480, 640)
    except Exception as e:  # no GL context: skip with a note
        msg = " ".join(f"{type(e).__name__}: {e}".split())[:200]
        return None, None, f"skipped: no offscreen GL context (MUJOCO_GL={os.environ.get('MUJOCO_GL', 'unset')}; {msg})"
    return r, [], None


def _render(r, d):
    cam = mujoco.MjvCamera()
    cam.lookat[:] = [d.qpos[0], d.qpos[1], 0.8]
    cam.distance, cam.azimuth, cam.elevation = 3.5, 135.0, -15.0
    r.update_scene(d, cam)
    return r.render().copy()


def _close_video(renderer, frames, opts: SimOptions, note):
    if renderer is None:
        return {"path": None, "note": note}
    renderer.close()
    path = pathlib.Path(opts.video)
    try:
        import imageio.v2 as iio  # imageio + imageio-ffmpeg when installed
        iio.mimwrite(path, frames, fps=opts.video_fps)
        return {"path": str(path), "frames": len(frames)}
    except ImportError:
        pass
    except Exception as e:
        return {"path": None, "note": f"skipped: imageio failed ({e})"}
    ff = shutil.which("ffmpeg")
    if ff is None:
        return {"path": None, "note": "skipped: rendered, but no MP4 encoder (install imageio[ffmpeg] or ffmpeg)"}
    h, w = frames[0].shape[:2]
    cmd = [ff, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r",
           str(opts.video_fps), "-i", "-", "-pix_fmt", "yuv420p", str(path)]
    p = subprocess.run(cmd, input=b"".join(f.tobytes() for f in frames), capture_output=True)
    if p.returncode:
        return {"path": None, "note": f"skipped: ffmpeg failed ({p.stderr.decode()[-200:]})"}
    return {"path": str(path), "frames": len(frames)}


def rest_entry(script: CommandScript, i: int, done=None) -> int:
    """The script entry whose end is command i's rest pose: i, or the last of the stands right after it
    that completed (`done(j)`, default all); len(commands) = past the script, after the settle time
    (when `done(len(commands))`)."""
    j, n = i, len(script.commands)
    done = done or (lambda j: True)
    while j + 1 < n and script.commands[j + 1].standing and done(j + 1):
        j += 1
    return n if j == n - 1 and done(n) else j


def move_means(moves) -> dict:
    """Mean |error| per axis and mean |position| error over scored moves (None without any)."""
    if not moves:
        return {"mean_abs_error": None, "mean_position_error": None}
    return {"mean_abs_error": {a: float(np.mean([abs(r["error"][a]) for r in moves])) for a in ("x", "y", "heading")},
            "mean_position_error": float(np.mean([r["position_error"] for r in moves]))}


def target_xy(start, dx, dy) -> np.ndarray:
    """World xy of a displacement (dx, dy) given in the frame of the start pose (x, y, yaw)."""
    s = np.asarray(start, float)
    return s[:2] + rot_z(s[2])[:2, :2] @ np.array([dx, dy])


def top_view_axes(ax) -> None:
    """Equal-aspect top view of the base trajectory, labelled (shared with sim_gap's plot)."""
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=8)
    ax.set_title("base trajectory")


def write_plot(result: dict, path) -> str:
    """Base trajectory vs the commanded targets (top view) and heading vs time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = result["trace"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5))
    ax.plot(tr["x"], tr["y"], "-", color="C0", lw=1.5, label="base (ground truth)")
    for r in result["commands"]:
        if "start" not in r or r["standing"]:
            continue
        s = np.array(r["start"])
        tgt = target_xy(s, r["dx"], r["dy"])
        th = s[2] + r["dyaw"]
        ax.plot(*s[:2], "o", color="C2", ms=4)
        ax.plot(*tgt, "x", color="C3", ms=9, mew=2)
        ax.annotate("", xy=tgt + 0.12 * np.array([math.cos(th), math.sin(th)]), xytext=tgt,
                    arrowprops=dict(arrowstyle="->", color="C3"))
        ax.annotate(r["name"], tgt, fontsize=7, xytext=(4, 4), textcoords="offset points")
    ax.plot([], [], "o", color="C2", label="command start")
    ax.plot([], [], "x", color="C3", label="target (arrow: heading)")
    top_view_axes(ax)
    t = np.array(tr["t"])
    bx.plot(t, tr["yaw"], color="C0", label="heading (unwrapped)")
    tgt_th = np.full(len(t), np.nan)
    cmd_idx = np.array(tr["cmd"])
    for r in result["commands"]:
        if "start" in r:
            tgt_th[cmd_idx == r["index"]] = r["start"][2] + r["dyaw"]
    bx.step(t, tgt_th, where="post", color="C3", ls="--", label="commanded final heading")
    bx.set_xlabel("t [s]")
    bx.set_ylabel("yaw [rad]")
    bx.legend(fontsize=8)
    bx.set_title("heading")
    if result["summary"]["fell"]:
        fig.suptitle(f"FELL at {result['summary']['fell_at_s']:.2f} s", color="red")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def format_table(result: dict) -> str:
    rows = [f"{'#':>2} {'name':<12} {'dx':>6} {'dy':>6} {'dyaw':>6} {'T':>4} | {'ex':>7} {'ey':>7} {'eyaw':>7} "
            f"{'steps':>5} fell"]
    for r in result["commands"]:
        e = r.get("error")
        errs = f"{e['x']:+7.3f} {e['y']:+7.3f} {e['heading']:+7.3f}" if e else f"{'-':>7} {'-':>7} {'-':>7}"
        rows.append(f"{r['index']:>2} {r['name'][:12]:<12} {r['dx']:6.2f} {r['dy']:6.2f} {r['dyaw']:6.2f} "
                    f"{r['duration']:4.1f} | {errs} {r['steps']:>5} {'YES' if r['fell'] else 'no'}")
    s = result["summary"]
    if s["mean_abs_error"]:
        m = s["mean_abs_error"]
        rows.append(f"mean |error| over {s['moves_scored']} moves: x {m['x']:.3f} m, y {m['y']:.3f} m, "
                    f"heading {m['heading']:.3f} rad; |position| {s['mean_position_error']:.3f} m")
    rows.append(f"{'FELL at %.2f s' % s['fell_at_s'] if s['fell'] else 'no fall'}; {s['sim_time_s']:.1f} s simulated "
                f"in {s['wall_time_s']:.1f} s ({s['real_time_factor']:.1f}x real time)")
    return "\n".join(rows)


def write_outputs(result: dict, out_dir, plot: bool = True) -> dict:
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": str(out / "sim2sim.json")}
    if plot:
        paths["plot"] = write_plot(result, out / "sim2sim.png")
    result = {**result, "outputs": paths}
    write_text_atomic(out / "sim2sim.json", json.dumps(result, indent=1))
    return paths


# ---------------------------------------------------------------------------------- CLI
def add_arguments(p):
    p.add_argument("--policy", default=None, help=f"exported .npz policy (default: {DEFAULT_POLICY})")
    p.add_argument("--commands", default=None, help="command script, JSON (or YAML with PyYAML); see the module doc")
    p.add_argument("--out", default="runs/sim2sim", help="output folder for sim2sim.json / .png / .mp4")
    p.add_argument("--noise", action="store_true", help="add the training observation noise to the sensors")
    p.add_argument("--noise-level", type=float, default=None, help="noise level (default: NoiseConfig.level)")
    p.add_argument("--delay-ms", type=int, default=0,
                   help="latency of the policy's observations, ms (whole 1 kHz ticks); the PD reads the newest encoders")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--video", action="store_true", help="also write sim2sim.mp4 (needs an offscreen GL context)")
    p.add_argument("--no-plot", action="store_true")
    p.add_argument("--mjx", action="store_true",
                   help="also run the script in the MJX training env (nominal robot, no noise) and write the "
                        "sim-to-sim gap (gap.json / gap.md / gap.png; needs JAX)")
    p.add_argument("--bench", action="store_true",
                   help="time the controller's tick (policy and PD-only ticks) and a rollout's real-time factor")
    p.add_argument("--bench-ticks", type=int, default=20000)


def bench_sim_step(n_ticks: int = 2000, cfg: EnvConfig = EnvConfig()) -> float:
    """Microseconds per bare `mj_step` of the 1 ms simulator model, the robot held at its default pose
    by the data-sheet PD with kp x 3 (so it stays standing): the floor under the rollout's cost."""
    m = make_model(cfg)
    d = initial_data(m, cfg)
    spec = robot_spec()
    t0 = time.perf_counter()
    for _ in range(n_ticks):
        d.ctrl[:] = hold_pd(spec, d.qpos[7:], d.qvel[6:])
        mujoco.mj_step(m, d)
    return (time.perf_counter() - t0) / n_ticks * 1e6


def bench(policy, n_ticks: int, cfg: EnvConfig = EnvConfig()) -> dict:
    tick = benchmark_tick(policy, n_ticks, cfg)
    tick["sim_step_us"] = bench_sim_step(min(n_ticks, 5000), cfg)
    script = parse_script({"commands": [{"dx": 0.5, "duration": 1.8}, {"dy": 0.3, "duration": 1.8},
                                        {"dyaw": 0.6, "duration": 1.8}], "settle": 0.0}, "<bench>", cfg)
    r = run_sim2sim(policy, script, cfg)
    return {**tick, "rollout_real_time_factor": r["summary"]["real_time_factor"],
            "rollout_sim_time_s": r["summary"]["sim_time_s"], "rollout_fell": r["summary"]["fell"]}


def run(args) -> int:
    if args.delay_ms < 0:
        raise UserError(f"--delay-ms: expected >= 0, got {args.delay_ms}")
    if args.bench:
        if args.policy is None and not DEFAULT_POLICY.is_file():
            print(f"note: no --policy and no {DEFAULT_POLICY}: timing a random-weight stand-in MLP of the same size")
            policy = StandInPolicy()
        else:
            policy = load_policy(args.policy or DEFAULT_POLICY)
        b = bench(policy, args.bench_ticks, policy_env_config(policy))
        print(f"controller tick: policy ticks {b['policy_tick_us']:.0f} us (p99 {b['policy_tick_p99_us']:.0f}), "
              f"PD-only ticks {b['pd_tick_us']:.1f} us, mean {b['mean_tick_us']:.1f} us "
              f"({b['controller_real_time_factor']:.1f}x real time for the controller alone)")
        print(f"simulator alone: {b['sim_step_us']:.1f} us per 1 ms mj_step (at most {1000 / b['sim_step_us']:.0f}x real "
              "time for any rollout on this CPU)")
        print(f"rollout (controller + CPU MuJoCo at 1 kHz): {b['rollout_real_time_factor']:.1f}x real time"
              + (" (the policy fell; timing still valid)" if b["rollout_fell"] else ""))
        print(json.dumps(b))
        return 0
    if args.commands is None:
        raise UserError("--commands: a command script is required (or use --bench, or `p2p-mjx demo`)")
    script = load_script(args.commands)
    policy = load_policy(args.policy or DEFAULT_POLICY)
    cfg = policy_env_config(policy)  # the policy's own timing, scales and filters (exporter's config_json)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    opts = SimOptions(noise=args.noise, noise_level=args.noise_level, delay_ms=args.delay_ms, seed=args.seed,
                      video=str(out / "sim2sim.mp4") if args.video else None)
    for w in script.warnings:
        print(f"warning: {w}")
    result = run_sim2sim(policy, script, cfg, opts=opts)
    paths = write_outputs(result, out, plot=not args.no_plot)
    print(format_table(result))
    if args.mjx:
        from p2p_mjx import sim_gap  # imports JAX; the CPU rollout above does not
        if args.noise or args.delay_ms:
            print("note: the CPU rollout has sensor noise / delay on; the MJX run has none")
        mjx = sim_gap.run_mjx_script(policy, script, cfg, seed=args.seed)
        from p2p_mjx.eval_cli import _jax_device, _meta, host_cpu  # the reports' header: command, commit, device, date
        device = f"CPU rollout: {host_cpu()}; MJX: {_jax_device()}"
        own = isinstance(getattr(policy, "config", None), dict) and "env" in policy.config
        meta = {**_meta(args, "the policy's own (config_json['env'])" if own else "EnvConfig defaults", device),
                "policy": str(args.policy or DEFAULT_POLICY), "script": str(args.commands),
                "cpu options": f"noise {args.noise}, delay {args.delay_ms} ms", "seed": args.seed}
        gap = sim_gap.write_gap(result, mjx, out, meta=meta, plot=not args.no_plot)
        print(sim_gap.format_gap(sim_gap.compare(result, mjx)))
        paths.update(gap)
    if "video" in result:
        v = result["video"]
        print(f"video: {v['path']}" if v["path"] else f"video: {v['note']}")
    print("wrote " + ", ".join(paths.values()))
    return 0
