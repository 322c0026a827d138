"""Gait clock quantities (REFERENCE.md §3): stance schedule, swing-height reference, half-cycle phase.

Written against an array namespace `xp` so the deploy controller shares them.
"""
from __future__ import annotations

import numpy as np


def stance_schedule(phi_g, first_leg, standing, band=0.01, xp=np):
    """Scheduled stance (left, right) as floats in {0, 1}.

    With s_g = sin(2 pi phi_g): if first_leg, the left foot stands while s_g >= 0 and the right while
    s_g < 0 (so the right, i.e. the leg toward a rightward target, swings first); otherwise mirrored.
    Both feet stand where |s_g| < band (double support) and whenever the robot is standing.
    """
    s = xp.sin(2 * np.pi * phi_g)
    pos = (s >= 0).astype(xp.float32)
    neg = 1.0 - pos
    left = xp.where(first_leg, pos, neg)
    right = xp.where(first_leg, neg, pos)
    both = (xp.abs(s) < band) | standing
    return xp.stack([xp.where(both, 1.0, left), xp.where(both, 1.0, right)], axis=-1)


def half_cycle_phase(phi_g, xp=np):
    """h = frac(2 phi_g) in [0, 1): progress of the current swing."""
    x = 2.0 * phi_g
    return x - xp.floor(x)


def swing_height_ref(h, z_max=0.10, xp=np):
    """Two cubic pieces: 0 -> z_max at h = 0.5 -> 0 at h = 1, zero slope at both ends and the apex."""
    u = xp.where(h <= 0.5, h / 0.5, (1.0 - h) / 0.5)
    return z_max * (3 * u ** 2 - 2 * u ** 3)


def swing_height_rate_ref(h, gait_period=0.9, z_max=0.10, xp=np):
    """d z_ref / dt = d z_ref / dh * dh/dt with dh/dt = 2 / T_g."""
    u = xp.where(h <= 0.5, h / 0.5, (1.0 - h) / 0.5)
    du_dh = xp.where(h <= 0.5, 2.0, -2.0)
    return z_max * (6 * u - 6 * u ** 2) * du_dh * (2.0 / gait_period)


def foot_height_targets(phi_g, sched_stance, standing, ankle_height=0.07, z_max=0.10, gait_period=0.9,
                        xp=np):
    """Ankle height and vertical-speed targets per foot: swing feet follow the reference, stance
    feet stay at the ankle height above the sole. Frozen clock (standing) -> all stance."""
    h = half_cycle_phase(phi_g, xp)
    swing = 1.0 - sched_stance
    z = ankle_height + swing * swing_height_ref(h, z_max, xp)[..., None]
    dz = swing * swing_height_rate_ref(h, gait_period, z_max, xp)[..., None]
    return z, dz


def swing_prior_matrix(hip_pitch_idx, knee_idx, ankle_pitch_idx, n_joints: int, amp: float) -> np.ndarray:
    """(2, n_joints) joint offsets of each leg (left, right) at the peak of its swing: hip pitch +amp,
    knee -2 amp, ankle pitch +amp. The three sum to zero, so the sole stays parallel to the base while
    the leg shortens (amp 0.25 rad lifts the ankle ~7.5 cm at the default pose; tests/test_model.py)."""
    m = np.zeros((2, n_joints), np.float32)
    for leg in range(2):
        m[leg, hip_pitch_idx[leg]] = amp
        m[leg, knee_idx[leg]] = -2.0 * amp
        m[leg, ankle_pitch_idx[leg]] = amp
    return m


def swing_prior(phi_g, sched_stance, matrix, xp=np):
    """Feed-forward joint offsets (n_joints,) of the optional gait prior (EnvConfig.gait_prior_amp):
    each scheduled swing foot gets sin(pi h) times its row of `matrix` (0 at lift-off and
    touch-down, the full offset mid-swing); stance feet, double support and standing get none."""
    s = (1.0 - sched_stance) * xp.sin(np.pi * half_cycle_phase(phi_g, xp))
    return s @ matrix
