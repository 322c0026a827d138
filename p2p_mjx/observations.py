"""Observation frames (REFERENCE.md §6): layouts, scales, noise, and the frame builders.

Frames are assembled from named pieces in the order of ACTOR_LAYOUT / CRITIC_LAYOUT; the exporter
writes ACTOR_LAYOUT into the .npz so the deploy side never re-derives it. Histories are (frames, dim)
arrays with the NEWEST frame first (row 0); the flat observation is that array reshaped row-major,
i.e. [frame_t, frame_t-1, ..., frame_t-14].
"""
from __future__ import annotations

import numpy as np

ACTOR_FRAMES = 15
CRITIC_FRAMES = 5

# (name, size, scale): frame slice = scale * quantity; "command" is pre-scaled u (commands.command_obs)
ACTOR_LAYOUT = (
    ("command", 10, 1.0),
    ("q", 12, 1.0),  # q - q_default
    ("dq", 12, 0.05),
    ("action", 12, 1.0),  # previous action (the one applied in the last step)
    ("omega", 3, 0.2),  # base angular velocity, base frame
    ("roll_pitch", 2, 1.0),
    ("foot_pos", 6, 1.0),  # left, right ankle position in the base frame minus its default
    ("foot_rpy", 6, 1.0),  # left, right foot roll/pitch/yaw relative to the base
)
CRITIC_LAYOUT = (
    ("command", 10, 1.0),
    ("q", 12, 1.0),
    ("dq", 12, 0.05),
    ("action", 12, 1.0),
    ("omega", 3, 0.2),
    ("rpy", 3, 1.0),  # roll, pitch, unwrapped yaw
    ("foot_pos", 6, 1.0),
    ("foot_rpy", 6, 1.0),
    ("pd_lag", 12, 1.0),  # (q_used - q_default) / action_scale - a
    ("pos_err", 2, 2.0),  # p_hat - p
    ("vel_err", 2, 2.0),  # v_f - v_world,xy
    ("start_yaw", 1, 0.2),
    ("v_base", 3, 2.0),  # base linear velocity, base frame
    ("mass", 1, 1 / 60),  # base mass
    ("sched", 2, 1.0),  # scheduled stance
    ("contact", 2, 1.0),
    ("foot_force", 6, 1 / 2000),  # world contact force per foot
    ("kp_ratio", 12, 1.0),
    ("kd_ratio", 12, 1.0),
    ("friction", 1, 1.0),  # ground friction
    ("com_offset", 3, 1.0),
)


def layout_slices(layout) -> dict[str, slice]:
    out, i = {}, 0
    for name, n, _ in layout:
        out[name] = slice(i, i + n)
        i += n
    return out


def layout_size(layout) -> int:
    return sum(n for _, n, _ in layout)


ACTOR_DIM = layout_size(ACTOR_LAYOUT)  # 63
CRITIC_DIM = layout_size(CRITIC_LAYOUT)  # 123


def build_frame(layout, pieces: dict, xp=np):
    """Concatenate `scale * pieces[name]` in layout order (pieces hold unscaled quantities)."""
    parts = []
    for name, n, scale in layout:
        v = xp.reshape(xp.asarray(pieces[name], dtype=xp.float32), (-1,))
        if v.shape[0] != n:
            raise ValueError(f"observation piece {name!r}: expected {n} values, got {v.shape[0]}")
        parts.append(v * scale)
    return xp.concatenate(parts)


def actor_noise_std(noise_cfg, joint_factor) -> np.ndarray:
    """Per-element std of the actor frame's noise (on the scaled frame values); 0 when disabled."""
    std = np.zeros(ACTOR_DIM, np.float32)
    if not noise_cfg.enabled:
        return std
    sl = layout_slices(ACTOR_LAYOUT)
    std[sl["q"]] = noise_cfg.q * joint_factor
    std[sl["dq"]] = noise_cfg.dq * joint_factor
    std[sl["omega"]] = noise_cfg.omega
    std[sl["roll_pitch"]] = noise_cfg.roll_pitch
    std[sl["foot_pos"]] = noise_cfg.foot_pos
    std[sl["foot_rpy"]] = noise_cfg.foot_angle
    return std * noise_cfg.level


def push_history(hist, frame, xp=np):
    """Newest first: drop the oldest row, put `frame` in row 0."""
    return xp.concatenate([frame[None], hist[:-1]], axis=0)
