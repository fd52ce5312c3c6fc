"""The lifter's input: 2D keypoints of any layout -> one fixed-size vector per person.

Steps, all batched over people (numpy):

1. **Slots.** BODY_25, COCO-17 and COCO-18 keypoints go into the 25 BODY_25 slots (a layout
   without a point, e.g. COCO-17's neck, mid-hip and feet, leaves its slot empty) with a
   visibility mask: a point is visible when its coordinates are finite and its confidence is
   above ``MIN_CONFIDENCE`` (the fitter's own threshold).
2. **Ray frame.** Pixels become viewing rays through the intrinsics; the rays are rotated so
   that the ray through the person's centre (the mean of its visible points) is the optical
   axis, and projected again. A person at the image border is then seen as a camera turned
   towards it would see it: perspective foreshortening of an off-centre person is undone, and
   the same person anywhere in the image gives (nearly) the same input. The network predicts
   the body's orientation in this ray frame; :func:`to_camera` turns it back.
3. **Centre and scale.** The points are centred on their mean and divided by their RMS radius
   (both over the visible points): image size, focal length and distance drop out.

The vector (``FEATURES`` = 103 values): 25 x (x, y) normalised coordinates, 25 confidences, 25
visibility flags (missing points are zeros in the first three blocks) and a one-hot of the
layout (COCO-17's "no neck" is a property of the layout, not an occlusion).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mfpm_ros.model.keypoints import LAYOUTS

__all__ = ["FEATURES", "LAYOUT_ORDER", "MIN_CONFIDENCE", "Features", "body25_slots",
           "keypoint_features", "to_camera", "mirror_keypoints", "mirror_features", "intrinsics_of"]

LAYOUT_ORDER: tuple[str, ...] = ("body25", "coco17", "coco18")
BODY25 = LAYOUTS["body25"]
NUM_SLOTS = len(BODY25)
FEATURES = NUM_SLOTS * 4 + len(LAYOUT_ORDER)
MIN_CONFIDENCE = 0.05      # as FitConfig.min_confidence: OpenPose's display threshold
_MIN_SCALE = 1e-4          # RMS radius floor (ray units): one visible point, or all at one spot

# per layout: the BODY_25 slot of each of its keypoints
_SLOTS = {layout: np.array([BODY25.index(n) for n in names]) for layout, names in LAYOUTS.items()}
# per layout: the index of each keypoint's left/right counterpart (itself on the midline)
_MIRROR = {layout: np.array([names.index(n.replace("left_", "@").replace("right_", "left_")
                                         .replace("@", "right_")) for n in names])
           for layout, names in LAYOUTS.items()}


class Features(NamedTuple):
    vector: np.ndarray       # (P, FEATURES) float32
    ray_rotation: np.ndarray  # (P,3,3) ray frame -> camera frame
    visible: np.ndarray      # (P,25) bool, BODY_25 slots
    scale: np.ndarray        # (P,) RMS radius of the visible points, ray units (~ size / depth)


def intrinsics_of(camera, people: int) -> np.ndarray:
    """(P,4) fx, fy, cx, cy from anything with those attributes (fitting's Camera, the
    geometry.Camera), repeated for P people."""
    row = np.array([camera.fx, camera.fy, camera.cx, camera.cy], dtype=np.float64)
    return np.repeat(row[None], people, axis=0)


def body25_slots(keypoints: np.ndarray, layout: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """keypoints (P,K,3) of ``layout`` -> xy (P,25,2) px, confidence (P,25), visible (P,25)."""
    if layout not in _SLOTS:
        raise ValueError(f"unknown keypoint layout {layout!r}; known: {list(LAYOUT_ORDER)}")
    kp = np.asarray(keypoints, dtype=np.float64)
    slots = _SLOTS[layout]
    if kp.ndim != 3 or kp.shape[1:] != (len(slots), 3):
        raise ValueError(f"keypoints of layout {layout!r} must be (P, {len(slots)}, 3), "
                         f"got {kp.shape}")
    people = kp.shape[0]
    xy = np.zeros((people, NUM_SLOTS, 2))
    conf = np.zeros((people, NUM_SLOTS))
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(kp).all(-1) & (kp[..., 2] > MIN_CONFIDENCE)
    xy[:, slots] = np.where(ok[..., None], kp[..., :2], 0.0)
    conf[:, slots] = np.where(ok, np.minimum(kp[..., 2], 1.0), 0.0)
    visible = np.zeros((people, NUM_SLOTS), bool)
    visible[:, slots] = ok
    return xy, conf, visible


def _rotation_to(direction: np.ndarray) -> np.ndarray:
    """(P,3) unit vectors -> (P,3,3) the smallest rotation taking +z to each (Rodrigues about
    z x d; d is never opposite +z: it points into the camera's half space)."""
    d = direction
    axis = np.stack([-d[:, 1], d[:, 0], np.zeros(len(d))], 1)       # z x d, |.| = sin
    c = d[:, 2]
    k = np.zeros((len(d), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = axis[:, 2], -axis[:, 1], axis[:, 0]
    return np.eye(3) + k + (k @ k) / (1.0 + c)[:, None, None]


def _visible_mean(values: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """(P,25,D), (P,25) -> (P,D) mean over visible slots (0 when none is)."""
    count = visible.sum(1, keepdims=True)
    return (values * visible[..., None]).sum(1) / np.maximum(count, 1)


def keypoint_features(keypoints: np.ndarray, layout: str, intrinsics: np.ndarray) -> Features:
    """keypoints (P,K,3) px of ``layout``, intrinsics (P,4) fx, fy, cx, cy -> :class:`Features`
    (the module docstring describes every step)."""
    xy, conf, visible = body25_slots(keypoints, layout)
    people = xy.shape[0]
    f = np.asarray(intrinsics, dtype=np.float64).reshape(people, 4)
    rays = np.concatenate([(xy - f[:, None, 2:]) / f[:, None, :2], np.ones((people, NUM_SLOTS, 1))], -1)
    centre = _visible_mean(rays[..., :2], visible)                            # (P,2)
    direction = np.concatenate([centre, np.ones((people, 1))], 1)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    rotation = _rotation_to(direction)                                        # ray -> camera
    local = np.einsum("pji,pkj->pki", rotation, rays)                         # R^T ray
    plane = local[..., :2] / local[..., 2:3]
    centre = _visible_mean(plane, visible)
    offset = (plane - centre[:, None]) * visible[..., None]
    count = np.maximum(visible.sum(1), 1)
    scale = np.sqrt((offset ** 2).sum((1, 2)) / count)
    scale = np.maximum(np.nan_to_num(scale, nan=_MIN_SCALE), _MIN_SCALE)
    normalised = offset / scale[:, None, None]
    onehot = np.zeros((people, len(LAYOUT_ORDER)))
    onehot[:, LAYOUT_ORDER.index(layout)] = 1.0
    vector = np.concatenate([normalised.reshape(people, 2 * NUM_SLOTS), conf, visible.astype(np.float64),
                             onehot], 1)
    return Features(vector.astype(np.float32), rotation, visible, scale)


def to_camera(ray_rotation: np.ndarray, orientation: np.ndarray) -> np.ndarray:
    """Body orientations (P,...,3,3) in the ray frame -> camera frame."""
    r = ray_rotation.reshape(ray_rotation.shape[:1] + (1,) * (orientation.ndim - 3) + (3, 3))
    return r @ orientation


def mirror_keypoints(keypoints: np.ndarray, layout: str, cx: float) -> np.ndarray:
    """The left/right mirror image of (P,K,3) keypoints: x reflected about the principal point's
    column ``cx``, left and right keypoints exchanged (what a mirrored person looks like)."""
    out = np.array(keypoints, dtype=np.float64)[:, _MIRROR[layout]]
    out[..., 0] = 2.0 * cx - out[..., 0]
    return out


def mirror_features(vector: np.ndarray) -> np.ndarray:
    """The feature vectors (P, FEATURES) of the mirrored people (:func:`mirror_keypoints` of the
    same keypoints, about the principal point): in the ray frame the mirror is x -> -x, so the
    features follow without recomputing them."""
    v = np.asarray(vector)
    swap = _MIRROR["body25"]
    xy = v[:, :2 * NUM_SLOTS].reshape(len(v), NUM_SLOTS, 2)[:, swap] * np.array([-1.0, 1.0], v.dtype)
    conf = v[:, 2 * NUM_SLOTS:3 * NUM_SLOTS][:, swap]
    seen = v[:, 3 * NUM_SLOTS:4 * NUM_SLOTS][:, swap]
    return np.concatenate([xy.reshape(len(v), 2 * NUM_SLOTS), conf, seen, v[:, 4 * NUM_SLOTS:]], 1).astype(v.dtype)
