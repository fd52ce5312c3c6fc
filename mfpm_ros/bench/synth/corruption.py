"""Detector-like corruption of clean keypoints: self-occlusion, noise, outliers, misses, swaps."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from mfpm_ros.geometry import Camera

from .config import CorruptionConfig


def _torso_occlusion(kp2d: np.ndarray, depth: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """(K,) bool: limb points behind the torso (deeper than it and inside its 2D outline)."""
    ids = [names.index(n) for n in ("left_shoulder", "right_shoulder", "right_hip", "left_hip")]
    quad = kp2d[ids]
    if not np.isfinite(quad).all():
        return np.zeros(len(names), bool)
    centre = quad.mean(axis=0)
    quad = centre + 1.15 * (quad - centre)               # a body is wider than its joints
    tdepth = depth[ids].mean()
    inside = np.ones(len(names), bool)
    # Inside a convex quad: same side of all four edges (either orientation).
    signs = []
    for a in range(4):
        p, q = quad[a], quad[(a + 1) % 4]
        signs.append((q[0] - p[0]) * (kp2d[:, 1] - p[1]) - (q[1] - p[1]) * (kp2d[:, 0] - p[0]))
    signs = np.stack(signs, 1)
    inside = (signs >= 0).all(1) | (signs <= 0).all(1)
    behind = depth > tdepth + 0.06
    torso = np.isin(np.arange(len(names)), ids)
    return inside & behind & ~torso


def _head_occlusion(names: Sequence[str], head_fwd: np.ndarray, head_left: np.ndarray,
                    to_cam: np.ndarray) -> np.ndarray:
    """(K,) bool: face points on the far side of the head from the camera."""
    occ = np.zeros(len(names), bool)
    facing = float(head_fwd @ to_cam)
    side = float(head_left @ to_cam)
    for i, n in enumerate(names):
        if n in ("nose", "left_eye", "right_eye"):
            # Eyes and nose vanish once the face turns more than ~100 deg away.
            occ[i] = facing < -0.17 or (n == "left_eye" and side < -0.8) or (n == "right_eye" and side > 0.8)
        elif n == "left_ear":
            occ[i] = side < -0.25
        elif n == "right_ear":
            occ[i] = side > 0.25
    return occ


_SWAP_GROUPS = (("shoulder", "elbow", "wrist"), ("hip", "knee", "ankle", "big_toe", "small_toe", "heel"),
                ("eye", "ear"))


def corrupt(clean: np.ndarray, occluded: np.ndarray, camera: Camera, names: Sequence[str],
            rng: np.random.Generator, cfg: CorruptionConfig) -> np.ndarray:
    """Detector-like corruption of one person's clean keypoints.

    clean (K,3) px (confidence 1, 0 behind the camera); occluded (K,) bool; returns (K,3).
    Noise scales with the image height (``noise_px`` is at 1000 px). Confidence falls as the
    point's noise grows, like a detector's heatmap peak does. Points outside the image are
    missing (0, 0, 0), as OpenPose reports them.
    """
    K = len(names)
    out = clean.copy()
    if not cfg.enabled:
        out[~(camera.inside(out) & (out[:, 2] > 0))] = 0.0
        return out
    scale = camera.height / 1000.0
    sigma = cfg.noise_px * scale
    difficulty = rng.beta(2.0, 5.0, K)                  # most points easy, a tail of hard ones
    sd = sigma * (0.6 + 1.6 * difficulty)
    conf = np.clip(0.95 - 0.6 * difficulty + rng.normal(0.0, 0.03, K), 0.05, 1.0)
    if cfg.occlusion:
        sd = np.where(occluded, 2.0 * sd, sd)
        conf = np.where(occluded, 0.4 * conf, conf)
    out[:, :2] += rng.normal(0.0, 1.0, (K, 2)) * sd[:, None]
    jump = rng.random(K) < cfg.outlier_prob
    if jump.any():
        ang = rng.uniform(0, 2 * np.pi, K)
        mag = rng.uniform(*cfg.outlier_px, K) * scale
        out[jump, 0] += (mag * np.cos(ang))[jump]
        out[jump, 1] += (mag * np.sin(ang))[jump]
        conf = np.where(jump, np.minimum(conf, rng.uniform(0.2, 0.6, K)), conf)
    out[:, 2] = conf
    # A detector sees neither a point outside the image nor one behind the camera.
    seen = camera.inside(clean) & (clean[:, 2] > 0)
    drop = rng.random(K) < cfg.drop_prob
    if cfg.occlusion:
        drop |= occluded & (rng.random(K) < cfg.occluded_drop_prob)
    if rng.random() < cfg.swap_prob:
        # Left/right confusion of one limb group (the whole group, as detectors do).
        group = _SWAP_GROUPS[rng.integers(len(_SWAP_GROUPS))]
        for part in group:
            if f"left_{part}" in names and f"right_{part}" in names:
                a, b = names.index(f"left_{part}"), names.index(f"right_{part}")
                out[[a, b]] = out[[b, a]]
                drop[[a, b]] = drop[[b, a]]
                seen[[a, b]] = seen[[b, a]]
    out[drop | ~camera.inside(out) | ~seen] = 0.0
    return out


def detect(points: np.ndarray, nose: np.ndarray, head_fwd: np.ndarray, head_left: np.ndarray,
           camera: Camera, names: Sequence[str], rng: np.random.Generator,
           cfg: CorruptionConfig, min_visible: int) -> tuple[np.ndarray, np.ndarray] | None:
    """What a detector reports for one person in one frame: points (K,3) in the camera frame
    (the layout's keypoints), nose (3,) and the head's forward / left unit vectors (camera
    frame) for the face's self-occlusion. Returns (detections (K,3), clean (K,3)), or None when
    fewer than ``min_visible`` points are inside the image (the detector misses the person)."""
    in_front = camera.in_front(points)          # behind the camera: missing, xy 0
    uv = np.where(in_front[:, None], camera.project(points), 0.0)
    clean = np.concatenate([uv, in_front[:, None].astype(float)], 1)
    occ = (_head_occlusion(names, head_fwd, head_left, -nose / np.linalg.norm(nose))
           | _torso_occlusion(uv, points[:, 2], names))
    det = corrupt(clean, occ, camera, names, rng, cfg)
    inside = camera.inside(clean) & in_front
    if inside.sum() < min_visible:
        return None
    return det, clean
