"""Where a cold fit starts: the learned lifter (``init="lifter"``, the default) or the torso's
closed form (``init="torso"``, ``stages.torso_init``).

The paper starts MFPM from HMR's pose and camera; the lifter (``mfpm_ros.lifter``) plays that
role from the keypoints alone. :func:`lifted_start` turns its output into the fitter's start
parameters: every facing hypothesis of every person, posed with the lifted rotations (and, on
the open body model, the lifted shape), placed by the least-squares translation that projects
its keypoints onto the detections (``mfpm_ros.lifter.placement``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

INIT_CHOICES: tuple[str, ...] = ("lifter", "torso")

__all__ = ["INIT_CHOICES", "LiftedStart", "lifted_start", "facing_angle_deg"]


@dataclass
class LiftedStart:
    """Start parameters of P people with H hypotheses each, most likely first."""
    params: np.ndarray           # (P,H,85) betas, global_orient, body_pose, transl
    probability: np.ndarray      # (P,H)
    facing_deg: np.ndarray       # (P,) angle between the facings of hypotheses 0 and 1 (0 if H=1)


def facing_angle_deg(orient_a: np.ndarray, orient_b: np.ndarray) -> np.ndarray:
    """Angle (deg) between the facings (the model's +z) of two body orientations (...,3,3),
    both taken perpendicular to the first body's own up axis (its turn about the vertical)."""
    up = orient_a[..., :, 1]

    def facing(r):
        f = r[..., :, 2]
        f = f - (f * up).sum(-1, keepdims=True) * up
        return f / np.maximum(np.linalg.norm(f, axis=-1, keepdims=True), 1e-9)
    cos = (facing(orient_a) * facing(orient_b)).sum(-1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def lifted_start(lifter, forward, regressor, target: np.ndarray, weight: np.ndarray, camera,
                 layout: str, use_betas: bool) -> LiftedStart:
    """The lifter's start for people with detections ``target`` (P,K,2) px and ``weight``
    (P,K) (the fitter's cleaned keypoints: 0 = unusable); ``forward`` / ``regressor`` the
    fitter's model forward and the layout's keypoint regressor on it; ``use_betas``: the model
    is the open model the lifter was trained on (otherwise the mean shape)."""
    from mfpm_ros.lifter.features import intrinsics_of
    from mfpm_ros.lifter.placement import lifted_params

    keypoints = np.concatenate([target, weight[..., None]], -1)
    lift = lifter.lift(keypoints, layout, camera)
    params = lifted_params(lift, forward, regressor, target, weight,
                           intrinsics_of(camera, len(target)), use_betas=use_betas)
    hyps = lift.orient_matrix.shape[1]
    facing = facing_angle_deg(lift.orient_matrix[:, 0], lift.orient_matrix[:, 1]) if hyps > 1 \
        else np.zeros(len(target))
    return LiftedStart(params, lift.probability, facing)
