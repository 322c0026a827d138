"""Scoring math of the evaluation protocols, plain numpy (no JAX): shared by the MJX protocols
(p2p_mjx.evaluate), the CPU-MuJoCo hardware protocol (p2p_mjx.eval_hardware) and the report.

Definitions (restated in every report):

- Error of a command: final pose minus target, x/y in the frame of the command's start pose, heading
  unwrapped; target = start pose + the displacement (dx, dy in the start frame, dyaw).
- Steps taken: foot touch-downs = rising edges of the per-foot contact flag (env: normal force >
  contact_force_threshold in any of the last 3 physics steps), summed over both feet, from the
  command's start until its error is read.
- Minimum steps a command needs: ceil(max(|dx|/s_x, |dy|/s_y, |dyaw|/s_yaw)), s_* = the largest
  per-step displacement training could ask for = the velocity-range bound x T_g / 2 (one step is half
  a gait cycle); s_x uses the forward bound for dx > 0 and the backward one for dx < 0. 0 for a stand.
  (Scheduled steps = 2 T_c / T_g, what the gait clock asks for; minimum <= scheduled always.)
- Time to settle: from the end of the command's period, the time until the last sample whose base
  horizontal speed is >= SETTLE_SPEED (m/s); 0 if none, NaN if the speed is still above at the end
  of the window (not settled within it).
- Smoothness: spectral arc length (SPARC, Balasubramanian et al. 2015) of the base horizontal speed
  profile over the command (fc = 10 Hz, amplitude threshold 0.05, zero padding 2^(ceil log2 n + 4));
  closer to 0 is smoother (a single bell-shaped profile is about -1.6; step-by-step oscillation
  makes it more negative).
"""
from __future__ import annotations

import math

import numpy as np

SETTLE_SPEED = 0.05  # m/s
SPARC_FC, SPARC_AMP, SPARC_PAD = 10.0, 0.05, 4

# REFERENCE.md §10 (the paper's Section V)
PAPER = {
    "single": {"pos_mean_max": 0.11, "heading_mean_max": 0.036, "pos_std_max": 0.065, "heading_std_max": 0.025},
    "continuous": {"x_max": 0.080, "y_max": 0.0715, "heading_max": 0.0445},
    "hardware": {"1.8": {"x": (0.064, 0.060), "y": (0.059, 0.047), "heading": (0.103, 0.054)},
                 "3.6": {"x": (0.141, 0.090), "y": (0.080, 0.065), "heading": (0.100, 0.062)}},
}


def start_frame_error(start, xi, pose):
    """Signed (ex, ey, eheading) = final - target; start/pose (..., 3) = (x, y, unwrapped yaw)."""
    start, xi, pose = np.asarray(start, np.float64), np.asarray(xi, np.float64), np.asarray(pose, np.float64)
    c, s = np.cos(start[..., 2]), np.sin(start[..., 2])
    tx = start[..., 0] + c * xi[..., 0] - s * xi[..., 1]
    ty = start[..., 1] + s * xi[..., 0] + c * xi[..., 1]
    dx, dy = pose[..., 0] - tx, pose[..., 1] - ty
    return np.stack([c * dx + s * dy, -s * dx + c * dy, pose[..., 2] - (start[..., 2] + xi[..., 2])], axis=-1)


def per_step_limits(cmd_cfg) -> dict:
    h = cmd_cfg.gait_period / 2
    return {"x_fwd": cmd_cfg.vx_range[1] * h, "x_back": -cmd_cfg.vx_range[0] * h,
            "y": max(abs(cmd_cfg.vy_range[0]), abs(cmd_cfg.vy_range[1])) * h,
            "yaw": max(abs(cmd_cfg.wz_range[0]), abs(cmd_cfg.wz_range[1])) * h}


def min_steps(xi, cmd_cfg) -> np.ndarray:
    xi = np.asarray(xi, np.float64)
    lim = per_step_limits(cmd_cfg)
    sx = np.where(xi[..., 0] >= 0, lim["x_fwd"], lim["x_back"])
    r = np.maximum.reduce([np.abs(xi[..., 0]) / sx, np.abs(xi[..., 1]) / lim["y"], np.abs(xi[..., 2]) / lim["yaw"]])
    return np.ceil(r - 1e-9).astype(int)


def touchdowns(contact, lo: int, hi: int) -> int:
    """Rising edges of contact (T, 2) at samples lo+1..hi (inclusive), both feet."""
    c = np.asarray(contact) > 0.5
    hi = min(hi, len(c) - 1)
    if hi <= lo:
        return 0
    return int((c[lo + 1:hi + 1] & ~c[lo:hi]).sum())


def settle_time(speed, lo: int, hi: int, dt: float, thr: float = SETTLE_SPEED) -> float:
    """Over samples lo+1..hi (sample lo = the period end): see the module doc."""
    w = np.asarray(speed)[lo + 1:hi + 1]
    if len(w) == 0:
        return math.nan
    bad = np.nonzero(w >= thr)[0]
    if len(bad) == 0:
        return 0.0
    if bad[-1] == len(w) - 1:
        return math.nan
    return float((bad[-1] + 1) * dt)


def sparc(speed, dt: float, fc: float = SPARC_FC, amp_th: float = SPARC_AMP, pad: int = SPARC_PAD) -> float:
    v = np.asarray(speed, np.float64)
    if len(v) < 4 or not np.all(np.isfinite(v)) or np.max(np.abs(v)) <= 0:
        return math.nan
    nfft = int(2 ** (math.ceil(math.log2(len(v))) + pad))
    f = np.arange(nfft) / (nfft * dt)
    mag = np.abs(np.fft.fft(v, nfft))
    mag = mag / mag.max()
    keep = f <= fc
    f, mag = f[keep], mag[keep]
    above = np.nonzero(mag >= amp_th)[0]
    f, mag = f[above[0]:above[-1] + 1], mag[above[0]:above[-1] + 1]
    if len(f) < 2:
        return 0.0
    return float(-np.sum(np.sqrt((np.diff(f) / (f[-1] - f[0])) ** 2 + np.diff(mag) ** 2)))


def response(xi, err, mask=None) -> dict:
    """How much of the commanded motion happened, over the robots under mask: `covered` =
    1 - sum |e_xy| / sum |xi_xy| (1 on target, 0 for a robot that stood still, < 0 further away than
    at the start), and per axis the least-squares gain of achieved on commanded displacement,
    gain_k = sum(a_k xi_k) / sum(xi_k^2) with a = xi + e (1 = tracks, 0 = ignores the command,
    < 0 = moves the other way). xi, err (n, 3) = (x, y, heading) in the start frame; None where the
    commands under mask have no extent. A pure turn adds its position drift to the error sum and
    nothing to the distance, so turns pull `covered` down a little."""
    xi, err = np.asarray(xi, np.float64), np.asarray(err, np.float64)
    m = np.all(np.isfinite(err), axis=-1) if mask is None else (np.asarray(mask, bool) & np.all(np.isfinite(err), axis=-1))
    xi, a = xi[m], xi[m] + err[m]
    d = np.linalg.norm(xi[:, :2], axis=-1).sum()
    out = {"covered": float(1.0 - np.linalg.norm(err[m][:, :2], axis=-1).sum() / d) if d > 0 else None}
    for k, name in enumerate(("x", "y", "heading")):
        c2 = float(np.sum(xi[:, k] ** 2))
        out[f"gain_{name}"] = float(np.sum(a[:, k] * xi[:, k]) / c2) if c2 > 0 else None
    return out


def paired_diff(d) -> tuple[float, float]:
    """Mean of paired differences and its standard error (sample std / sqrt(n)); NaN se below 2 pairs."""
    d = np.asarray(d, np.float64)
    return float(d.mean()), float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")


def in_se(d: float, se: float) -> float:
    """d in standard errors (NaN where every pair had the same difference: se = 0)."""
    return d / se if se > 0 else float("nan")


def stats(x, mask=None) -> dict:
    """mean/std/max of finite entries (under mask); None when there are none."""
    x = np.asarray(x, np.float64)
    m = np.isfinite(x) if mask is None else (np.asarray(mask, bool) & np.isfinite(x))
    if not m.any():
        return {"mean": None, "std": None, "max": None, "n": 0}
    v = x[m]
    return {"mean": float(v.mean()), "std": float(v.std()), "max": float(v.max()), "n": int(m.sum())}


def clean(o):
    """JSON-safe: NaN/inf -> None, numpy scalars/arrays -> Python."""
    if isinstance(o, dict):
        return {str(k): clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return clean(o.tolist())
    if isinstance(o, (np.floating, float)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o
