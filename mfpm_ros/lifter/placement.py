"""Placing a lifted body in the camera frame: the translation that best projects its keypoints
onto the detected ones, by linear least squares.

For a body posed at the origin (``transl = 0``) with keypoints ``X_k`` in the camera frame, a
translation ``t`` projects keypoint k to ``((X + t)_x / (X + t)_z, (X + t)_y / (X + t)_z)`` in
normalised image coordinates; asking it to equal the detection ``(x_k, y_k)`` and multiplying
out the depth gives two equations linear in t (the usual perspective-n-point translation step,
as in SPIN's ``estimate_translation``)::

    t_x - x_k t_z = x_k Z_k - X_k,      t_y - y_k t_z = y_k Z_k - Y_k

weighted by the keypoint confidences. Their residuals are image errors times depth, which for a
body a few metres away weights every keypoint nearly alike. A weak prior on ``t_z`` (the
similar-triangles depth from the spread of the points, 3D against 2D) keeps the system solvable
when the visible points are nearly collinear or only two.
"""
from __future__ import annotations

import numpy as np
import torch

__all__ = ["solve_translation", "lifted_params"]

_DEPTH_PRIOR_WEIGHT = 1e-6     # [ours] per unit of confidence: only decides what the points
                               # cannot (1e-4 already biased exact data by 3 cm)
_MIN_DEPTH_M = 0.3             # [ours] a body nearer than this is not a person in view


def solve_translation(points: np.ndarray, uv: np.ndarray, weight: np.ndarray,
                      intrinsics: np.ndarray) -> np.ndarray:
    """points (P,N,3) m (body at transl 0, camera frame), uv (P,N,2) px, weight (P,N) >= 0,
    intrinsics (P,4) fx, fy, cx, cy -> transl (P,3)."""
    f = np.asarray(intrinsics, dtype=np.float64)
    x = (uv[..., 0] - f[:, None, 2]) / f[:, None, 0]
    y = (uv[..., 1] - f[:, None, 3]) / f[:, None, 1]
    X, Y, Z = points[..., 0], points[..., 1], points[..., 2]
    w = np.where(np.isfinite(x) & np.isfinite(y), np.maximum(weight, 0.0), 0.0)
    x, y = np.nan_to_num(x), np.nan_to_num(y)
    # normal equations of the 2N rows [1 0 -x | xZ - X] and [0 1 -y | yZ - Y]
    sw = w.sum(1)
    a = np.zeros((len(f), 3, 3))
    a[:, 0, 0] = a[:, 1, 1] = sw
    a[:, 0, 2] = a[:, 2, 0] = -(w * x).sum(1)
    a[:, 1, 2] = a[:, 2, 1] = -(w * y).sum(1)
    a[:, 2, 2] = (w * (x * x + y * y)).sum(1)
    bx, by = x * Z - X, y * Z - Y
    b = np.stack([(w * bx).sum(1), (w * by).sum(1), -(w * (x * bx + y * by)).sum(1)], 1)
    # depth prior: similar triangles between the 3D and the 2D spread of the weighted points
    norm = np.maximum(sw, 1e-9)[:, None]
    spread3 = np.sqrt((w * ((X - (w * X).sum(1, keepdims=True) / norm) ** 2
                            + (Y - (w * Y).sum(1, keepdims=True) / norm) ** 2)).sum(1) / norm[:, 0])
    spread2 = np.sqrt((w * ((x - (w * x).sum(1, keepdims=True) / norm) ** 2
                            + (y - (w * y).sum(1, keepdims=True) / norm) ** 2)).sum(1) / norm[:, 0])
    depth = np.clip(np.nan_to_num(spread3 / np.maximum(spread2, 1e-6), nan=3.0), _MIN_DEPTH_M, 1e4)
    tz = depth - (w * Z).sum(1) / norm[:, 0]
    prior = _DEPTH_PRIOR_WEIGHT * np.maximum(sw, 1.0)
    a[:, 2, 2] += prior
    b[:, 2] += prior * tz
    a[:, :2, :2] += prior[:, None, None] * np.eye(2)         # no point at all: straight ahead
    t = np.linalg.solve(a, b[..., None])[..., 0]
    return np.where(np.isfinite(t), t, np.stack([np.zeros_like(tz), np.zeros_like(tz), tz], 1))


def lifted_params(lift, forward, regressor: torch.Tensor, target: np.ndarray, weight: np.ndarray,
                  intrinsics: np.ndarray, use_betas: bool = True) -> np.ndarray:
    """Full parameter vectors (P,H,85) = betas, global_orient, body_pose, transl of every lifted
    hypothesis, placed by :func:`solve_translation` on the detections ``target`` (P,K,2) px with
    ``weight`` (P,K). ``forward``: the fitter's ``KeypointForward``; ``regressor`` (K,24+L) the
    layout's keypoint regressor on it. ``use_betas`` False: the mean shape (a model whose shape
    space is not the open model's, where the lifter's betas mean nothing)."""
    people, hyps = lift.body_pose.shape[:2]
    num_betas = forward.num_betas
    betas = np.zeros((people, num_betas))
    if use_betas:
        n = min(num_betas, lift.betas.shape[1])
        betas[:, :n] = lift.betas[:, :n]
    betas_h = np.repeat(betas, hyps, 0)
    orient = lift.global_orient.reshape(-1, 3)
    pose = lift.body_pose.reshape(-1, 69)
    dtype = regressor.dtype
    as_t = lambda a: torch.as_tensor(a, dtype=dtype)  # noqa: E731
    with torch.no_grad():
        out = forward(as_t(betas_h), as_t(orient), as_t(pose), torch.zeros(len(pose), 3, dtype=dtype))
        points = (regressor @ torch.cat([out.joints, out.landmarks], 1)).double().numpy()
    transl = solve_translation(points, np.repeat(target, hyps, 0), np.repeat(weight, hyps, 0),
                               np.repeat(intrinsics, hyps, 0))
    params = np.concatenate([betas_h, orient, pose, transl], 1)
    return params.reshape(people, hyps, -1)
