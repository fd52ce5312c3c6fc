"""Detector-like corruption of clean keypoints: self-occlusion, noise, outliers, misses, swaps.

Every function works on a batch of people (``torso_occlusion``, ``head_occlusion``,
``corrupt_batch``: the lifter's training data corrupts hundreds of people per step); the
one-person forms (``_torso_occlusion``, ``_head_occlusion``, ``corrupt``) that the sequence
generator calls are the batch of one and draw the same random numbers as before batching.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from mfpm_ros.geometry import Camera

from .config import CorruptionConfig

_TORSO = ("left_shoulder", "right_shoulder", "right_hip", "left_hip")


def torso_occlusion(kp2d: np.ndarray, depth: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """(B,K) bool: limb points behind the torso (deeper than it and inside its 2D outline).
    kp2d (B,K,2) px, depth (B,K) m; a person whose torso points are not finite has none."""
    ids = [names.index(n) for n in _TORSO]
    quad = kp2d[:, ids]                                  # (B,4,2)
    finite = np.isfinite(quad).all((1, 2))
    centre = quad.mean(axis=1, keepdims=True)
    quad = centre + 1.15 * (quad - centre)               # a body is wider than its joints
    tdepth = depth[:, ids].mean(1)
    # Inside a convex quad: same side of all four edges (either orientation).
    p, q = quad, np.roll(quad, -1, axis=1)               # edges a -> a+1
    with np.errstate(invalid="ignore"):
        signs = ((q[:, :, None, 0] - p[:, :, None, 0]) * (kp2d[:, None, :, 1] - p[:, :, None, 1])
                 - (q[:, :, None, 1] - p[:, :, None, 1]) * (kp2d[:, None, :, 0] - p[:, :, None, 0]))
        inside = (signs >= 0).all(1) | (signs <= 0).all(1)          # (B,K)
        behind = depth > tdepth[:, None] + 0.06
    torso = np.isin(np.arange(len(names)), ids)
    return inside & behind & ~torso & finite[:, None]


def _torso_occlusion(kp2d: np.ndarray, depth: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """(K,) bool: :func:`torso_occlusion` of one person."""
    return torso_occlusion(np.asarray(kp2d)[None], np.asarray(depth)[None], names)[0]


def head_occlusion(names: Sequence[str], head_fwd: np.ndarray, head_left: np.ndarray,
                   to_cam: np.ndarray) -> np.ndarray:
    """(B,K) bool: face points on the far side of the head from the camera. head_fwd,
    head_left, to_cam (B,3) unit vectors (the face's forward and left, towards the camera)."""
    facing = (head_fwd * to_cam).sum(-1)[:, None]
    side = (head_left * to_cam).sum(-1)[:, None]
    name = np.array(names)[None]
    # Eyes and nose vanish once the face turns more than ~100 deg away.
    face = np.isin(name, ("nose", "left_eye", "right_eye")) & (
        (facing < -0.17) | ((name == "left_eye") & (side < -0.8))
        | ((name == "right_eye") & (side > 0.8)))
    return face | ((name == "left_ear") & (side < -0.25)) | ((name == "right_ear") & (side > 0.25))


def _head_occlusion(names: Sequence[str], head_fwd: np.ndarray, head_left: np.ndarray,
                    to_cam: np.ndarray) -> np.ndarray:
    """(K,) bool: :func:`head_occlusion` of one person."""
    return head_occlusion(names, np.asarray(head_fwd)[None], np.asarray(head_left)[None],
                          np.asarray(to_cam)[None])[0]


_SWAP_GROUPS = (("shoulder", "elbow", "wrist"), ("hip", "knee", "ankle", "big_toe", "small_toe", "heel"),
                ("eye", "ear"))


def corrupt_batch(clean: np.ndarray, occluded: np.ndarray, image_size: np.ndarray,
                  names: Sequence[str], rng: np.random.Generator, cfg: CorruptionConfig,
                  noise_px: np.ndarray | None = None, drop_prob: np.ndarray | None = None
                  ) -> np.ndarray:
    """Detector-like corruption of B people's clean keypoints.

    clean (B,K,3) px (confidence 1, 0 behind the camera); occluded (B,K) bool; image_size (B,2)
    width, height px; ``noise_px`` / ``drop_prob`` (B,) per person instead of ``cfg``'s.
    Returns (B,K,3). Noise scales with the image height (``noise_px`` is at 1000 px).
    Confidence falls as the point's noise grows, like a detector's heatmap peak does. Points
    outside the image are missing (0, 0, 0), as OpenPose reports them.
    """
    out = np.array(clean, dtype=np.float64)
    B, K = out.shape[:2]
    width = np.asarray(image_size, dtype=np.float64)[:, 0:1]
    height = np.asarray(image_size, dtype=np.float64)[:, 1:2]

    def in_image(points: np.ndarray) -> np.ndarray:
        return ((points[..., 0] >= 0) & (points[..., 0] < width) & (points[..., 1] >= 0)
                & (points[..., 1] < height))

    if not cfg.enabled:
        out[~(in_image(out) & (out[..., 2] > 0))] = 0.0
        return out
    scale = height / 1000.0                                                   # (B,1)
    sigma = (cfg.noise_px if noise_px is None else np.asarray(noise_px)[:, None]) * scale
    difficulty = rng.beta(2.0, 5.0, (B, K))             # most points easy, a tail of hard ones
    sd = sigma * (0.6 + 1.6 * difficulty)
    conf = np.clip(0.95 - 0.6 * difficulty + rng.normal(0.0, 0.03, (B, K)), 0.05, 1.0)
    if cfg.occlusion:
        sd = np.where(occluded, 2.0 * sd, sd)
        conf = np.where(occluded, 0.4 * conf, conf)
    out[..., :2] += rng.normal(0.0, 1.0, (B, K, 2)) * sd[..., None]
    jump = rng.random((B, K)) < cfg.outlier_prob
    if jump.any():
        ang = rng.uniform(0, 2 * np.pi, (B, K))
        mag = rng.uniform(*cfg.outlier_px, (B, K)) * scale
        out[..., 0] += np.where(jump, mag * np.cos(ang), 0.0)
        out[..., 1] += np.where(jump, mag * np.sin(ang), 0.0)
        conf = np.where(jump, np.minimum(conf, rng.uniform(0.2, 0.6, (B, K))), conf)
    out[..., 2] = conf
    # A detector sees neither a point outside the image nor one behind the camera.
    seen = in_image(clean) & (clean[..., 2] > 0)
    drop = rng.random((B, K)) < (cfg.drop_prob if drop_prob is None
                                 else np.asarray(drop_prob)[:, None])
    if cfg.occlusion:
        drop |= occluded & (rng.random((B, K)) < cfg.occluded_drop_prob)
    for b in np.flatnonzero(rng.random(B) < cfg.swap_prob):
        # Left/right confusion of one limb group (the whole group, as detectors do).
        group = _SWAP_GROUPS[rng.integers(len(_SWAP_GROUPS))]
        for part in group:
            if f"left_{part}" in names and f"right_{part}" in names:
                pair = [names.index(f"left_{part}"), names.index(f"right_{part}")]
                for array in (out, drop, seen):
                    array[b, pair] = array[b, pair[::-1]]
    out[drop | ~in_image(out) | ~seen] = 0.0
    return out


def corrupt(clean: np.ndarray, occluded: np.ndarray, camera: Camera, names: Sequence[str],
            rng: np.random.Generator, cfg: CorruptionConfig) -> np.ndarray:
    """Detector-like corruption of one person's clean keypoints (K,3) -> (K,3): the batch of
    one of :func:`corrupt_batch`."""
    return corrupt_batch(np.asarray(clean)[None], np.asarray(occluded)[None],
                         np.array([[camera.width, camera.height]]), names, rng, cfg)[0]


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
