"""Joint motion of the synthetic people: splines, anatomical ranges, the per-person
joint angles of an action and its ground-plane path."""
from __future__ import annotations

import numpy as np

from mfpm_ros.model.skeleton import JOINT_INDEX as _JIDX, SMPL_JOINT_NAMES as SMPL_JOINTS

from .actions import Action, expand_keys
from .config import SynthConfig


# ---------------------------------------------------------------------------------------------
# Splines


def catmull_rom(knots: np.ndarray, values: np.ndarray, t: np.ndarray, *, period: float | None) -> np.ndarray:
    """Catmull-Rom (cardinal Hermite, tangent = central difference over the knot spacing).

    knots (n,) increasing; values (n,D); t (T,) query -> (T,D). With ``period`` the curve is
    closed (knots in [0, period), t wrapped); without it the ends are clamped.
    C1-continuous, passes through every knot: smooth joint trajectories without overshooting
    the keyframe values by more than a few degrees.
    """
    k = np.asarray(knots, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    n = len(k)
    if n == 1:
        return np.repeat(v, len(t), axis=0)
    if period is not None:
        kk = np.concatenate([k[-2:] - period, k, k[:2] + period])
        vv = np.concatenate([v[-2:], v, v[:2]])
        tq = np.mod(t - k[0], period) + k[0]
    else:
        kk = np.concatenate([[2 * k[0] - k[1]], k, [2 * k[-1] - k[-2]]])
        vv = np.concatenate([v[:1], v, v[-1:]])
        tq = np.clip(t, k[0], k[-1])
    # Segment index i such that kk[i] <= tq < kk[i+1], among the interior knots.
    # Segment i needs kk[i-1] .. kk[i+2]; the queried range is covered by i in [lo, len-3].
    lo = 1 if period is None else 2
    i = np.clip(np.searchsorted(kk, tq, side="right") - 1, lo, len(kk) - 3)
    t0, t1 = kk[i], kk[i + 1]
    h = np.where(t1 - t0 > 0, t1 - t0, 1.0)
    u = ((tq - t0) / h)[:, None]
    m0 = (vv[i + 1] - vv[i - 1]) / (kk[i + 1] - kk[i - 1])[:, None] * h[:, None]
    m1 = (vv[i + 2] - vv[i]) / (kk[i + 2] - kk[i])[:, None] * h[:, None]
    u2, u3 = u * u, u * u * u
    return ((2 * u3 - 3 * u2 + 1) * vv[i] + (u3 - 2 * u2 + u) * m0
            + (-2 * u3 + 3 * u2) * vv[i + 1] + (u3 - u2) * m1)


# ---------------------------------------------------------------------------------------------
# Anatomy

# Normal active ranges of motion, in the Euler convention of the joint angles (intrinsic XYZ,
# R = Rx Ry Rz; degrees, per axis
# (x, y, z) = (flexion/extension, twist or horizontal swing, ab/adduction)), left side; the right
# side is the mirror image (x, -y, -z). Values follow the AAOS / Norkin & White normal joint
# ranges (e.g. hip flexion 120, extension 30, abduction 45, adduction 30, rotation 45; knee
# flexion 135-140; shoulder flexion 180, extension 60; elbow flexion 145; cervical rotation
# 70-80, flexion 45-50, extension 45-60) split over the joints that share them (spine1-3; neck +
# head), narrowed a little where the SMPL T-pose rest makes the full range self-penetrating.
JOINT_RANGES_DEG: dict[str, tuple[tuple[float, float], ...]] = {
    # the hip flexes with negative x (thigh forward) in SMPL's frame
    "left_hip": ((-120, 30), (-40, 40), (-25, 45)),
    "left_knee": ((0, 140), (-5, 5), (-5, 5)),
    "left_ankle": ((-20, 45), (-15, 15), (-20, 20)),
    "left_foot": ((-30, 15), (-5, 5), (-5, 5)),
    "spine1": ((-15, 35), (-15, 15), (-15, 15)),
    "spine2": ((-10, 25), (-15, 15), (-12, 12)),
    "spine3": ((-10, 25), (-15, 15), (-12, 12)),
    "neck": ((-25, 25), (-35, 35), (-20, 20)),
    "head": ((-25, 30), (-45, 45), (-20, 20)),
    "left_collar": ((-10, 10), (-15, 15), (-10, 25)),
    # shoulder from the T-pose: z < 0 lowers the arm, y < 0 swings it forward, x < 0 raises a
    # hanging arm forward
    "left_shoulder": ((-120, 50), (-110, 35), (-85, 70)),
    "left_elbow": ((-60, 60), (-145, 0), (-5, 5)),
    "left_wrist": ((-30, 30), (-30, 30), (-40, 40)),
    "left_hand": ((-10, 10), (-10, 10), (-10, 10)),
}
_ROOT_RANGE = ((-60, 60), (-180, 180), (-30, 30))


def joint_range(name: str) -> np.ndarray:
    """(3,2) [lo, hi] degrees per Euler axis for an SMPL joint name (right side mirrored)."""
    if name in JOINT_RANGES_DEG:
        return np.array(JOINT_RANGES_DEG[name], dtype=np.float64)
    if name.startswith("right_"):
        r = np.array(JOINT_RANGES_DEG["left_" + name[6:]], dtype=np.float64)
        r[1:] = -r[1:, ::-1]
        return r
    raise KeyError(name)


def _smooth_noise(rng: np.random.Generator, t: np.ndarray, dims: int, sd: float,
                  every_s: float) -> np.ndarray:
    """A slow random curve: Catmull-Rom through N(0, sd) keys every ``every_s``. -> (T,dims)."""
    t0, t1 = float(t.min()), float(t.max())
    n = max(2, int(np.ceil((t1 - t0) / every_s)) + 2)
    knots = t0 + every_s * (np.arange(n) - 0.5)
    return catmull_rom(knots, rng.normal(0.0, sd, (n, dims)), t, period=None)


def action_pose(action: Action, t: np.ndarray, rng: np.random.Generator,
                cfg: SynthConfig, variation: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles of one person doing ``action`` at times t (T,) s.

    Returns (euler (T,24,3) deg, anatomically clipped, index 0 = root lean/yaw added to the
    heading, and head_turn (T,2) yaw, pitch deg of the independent head motion).
    """
    keys = expand_keys(action)
    T = len(t)
    tempo = rng.uniform(0.9, 1.1) if variation else 1.0
    amp = rng.uniform(0.85, 1.15) if variation else 1.0
    phase0 = rng.uniform(0, 1) if variation else 0.0
    phase = (t / (action.period_s / tempo) + phase0)
    euler = np.zeros((T, 24, 3))
    for j, (knots, vals) in keys.items():
        idx = 0 if j == "root" else _JIDX[j]
        if action.cyclic:
            euler[:, idx] = catmull_rom(knots, vals, phase, period=1.0)
        else:
            euler[:, idx] = catmull_rom(knots, vals, np.clip(phase, 0, 1), period=None)
    euler *= amp
    if variation:
        # A constant personal style plus a slow wobble: no two people move alike, and the
        # motion never repeats exactly (a fitter cannot memorise it).
        euler[:, 1:] += rng.normal(0.0, 3.0, (1, 23, 3))
        euler[:, 1:] += _smooth_noise(rng, t, 23 * 3, 2.5, 1.2).reshape(T, 23, 3)
    # Head turns independent of the torso (what the head term must recover): yaw and pitch keys every ~1.5 s, 40 % of
    # it in the neck and 60 % in the head, as the cervical spine shares a turn.
    if variation:
        yaw = _smooth_noise(rng, t, 1, cfg.head_yaw_deg * action.head_scale * 0.6, 1.5)[:, 0]
        pitch = _smooth_noise(rng, t, 1, cfg.head_pitch_deg * 0.6, 1.7)[:, 0]
    else:
        yaw = pitch = np.zeros(T)
    yaw = np.clip(yaw, -75, 75)
    pitch = np.clip(pitch, -35, 35)
    euler[:, _JIDX["neck"], 1] += 0.4 * yaw
    euler[:, _JIDX["head"], 1] += 0.6 * yaw
    euler[:, _JIDX["neck"], 0] += 0.4 * pitch
    euler[:, _JIDX["head"], 0] += 0.6 * pitch
    for j in range(1, 24):
        r = joint_range(SMPL_JOINTS[j])
        euler[:, j] = np.clip(euler[:, j], r[:, 0], r[:, 1])
    rr = np.array(_ROOT_RANGE, dtype=np.float64)
    euler[:, 0] = np.clip(euler[:, 0], rr[:, 0], rr[:, 1])
    return euler, np.stack([yaw, pitch], 1)


def _path(action: Action, t: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Ground-plane trajectory. Returns (heading (T,) deg, offset (T,2) metres x, z) relative to
    the person's start heading 0 (facing +z) and its action centre."""
    T = len(t)
    if action.locomotion == "circle":
        # Constant speed v on a circle of radius r, turning one way: heading psi = sign w t,
        # position = integral of v (sin psi, cos psi) dt, re-centred on the circle's centre so
        # the camera aims at the middle of the walk. Every viewpoint occurs once per lap.
        radius = rng.uniform(1.2, 1.8)
        sign = float(rng.choice([-1.0, 1.0]))
        w = action.speed_mps / radius
        psi = sign * w * t
        pos = np.stack([sign * radius * (1.0 - np.cos(w * t)), radius * np.sin(w * t)], 1)
        return np.degrees(psi), pos - np.array([sign * radius, 0.0])
    if action.locomotion == "turn":
        rate = action.turn_dps * rng.uniform(0.8, 1.2)
        return rate * t, np.zeros((T, 2))
    if action.locomotion == "forward":
        period = action.period_s
        step = action.speed_mps * np.sin(2 * np.pi * t / period) ** 2
        return np.zeros(T), np.stack([np.zeros(T), step], 1)
    return np.zeros(T), np.zeros((T, 2))
